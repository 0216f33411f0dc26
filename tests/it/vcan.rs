//! The vcan tier: tests against real kernel SocketCAN.
//!
//! Every test here is `#[ignore]`d and named `vcan_*`, so a plain `cargo test` lists them as
//! ignored, by name, on a host without vcan. `tests/vm/run` runs them (`--include-ignored vcan_`)
//! on a host whose kernel has vcan, or else in a QEMU VM with Debian's stock kernel; there a
//! missing interface is a failure, not a skip. The interfaces (set up by `tests/vm/inside`):
//!
//! - `vcan0`: classic CAN (MTU 16);
//! - `vcan1`: CAN FD (MTU 72);
//! - `vcan2`: classic, behind a tiny `tbf` qdisc, so that a burst fills its TX queue (ENOBUFS);
//! - `vcan3`: classic, for tests that take the link down and up (`ip`, as root).
//!
//! vcan is one broadcast medium per interface, so the tests take a process-wide lock
//! ([`serial`]) and never see each other's frames. The can-utils tools (`candump`, `cansend`,
//! `cangen`, `canplayer`) are those of the host, run in the same kernel.
//!
//! [`peer`] is a small reusable helper for tests that need a second process on the bus: it
//! re-executes this test binary to run one named role (today: answer each frame with ID + 1).
//! [`Background`] runs any other process beside a test (SIGTERM and collect its output at the
//! end, killed on drop), and [`wait_for_listener`] waits until such a process has its CAN
//! sockets open. [`cli`] (`vcan_cli.rs`) runs the `cangate` binary itself on vcan.

use std::io::{BufRead, BufReader, Cursor, Read};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use cangate::can::candump::{Reader, Timestamp, Writer};
use cangate::can::socketcan::{SocketCanBus, SocketCanOptions};
use cangate::can::{BusError, BusEvent, BusIoError, CanBus, CanId, ErrorState, Filter, Frame};

#[path = "vcan_cli.rs"]
mod cli;
#[path = "vcan_faults.rs"]
mod faults;
#[path = "vcan_live.rs"]
mod live;
#[path = "vcan_profiles.rs"]
mod profiles;
#[path = "vcan_replay_timing.rs"]
mod replay_timing;
#[path = "vcan_sim.rs"]
mod sim;
#[path = "vcan_stats.rs"]
mod stats;

/// How long any single expected event may take (TCG is slow, but not this slow).
const WAIT: Duration = Duration::from_secs(5);
/// How long to listen to conclude that nothing more arrives.
const QUIET: Duration = Duration::from_millis(300);

// ---------------------------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------------------------

/// Serializes the tests of this module: they share the vcan interfaces. (An async mutex: the
/// guard is held across awaits; it does not poison when a test fails.)
static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

async fn serial() -> tokio::sync::MutexGuard<'static, ()> {
    SERIAL.lock().await
}

fn opts() -> SocketCanOptions {
    SocketCanOptions::default()
}

fn fd_opts() -> SocketCanOptions {
    SocketCanOptions {
        fd: true,
        ..SocketCanOptions::default()
    }
}

/// Opens `iface`; failing to is a test failure (this tier runs where vcan exists).
fn open(iface: &str, o: &SocketCanOptions) -> SocketCanBus {
    match SocketCanBus::open(iface, o) {
        Ok(b) => b,
        Err(e) => panic!("cannot open {iface} ({e}); the vcan tests run under tests/vm/run"),
    }
}

fn sid(id: u32) -> CanId {
    CanId::standard(id).expect("valid 11-bit ID")
}

fn eid(id: u32) -> CanId {
    CanId::extended(id).expect("valid 29-bit ID")
}

fn data(id: CanId, bytes: &[u8]) -> Frame {
    Frame::new(id, bytes).expect("valid classic frame")
}

fn fd(id: CanId, bytes: &[u8], brs: bool, esi: bool) -> Frame {
    Frame::new_fd(id, bytes, brs, esi).expect("valid FD frame")
}

fn remote(id: CanId, len: usize) -> Frame {
    Frame::new_remote(id, len).expect("valid remote frame")
}

/// What is on the wire: the frame without its receive timestamp.
fn wire(f: &Frame) -> Frame {
    f.with_timestamp(0)
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// The next event within `within`, or `None`.
async fn recv_within(bus: &mut SocketCanBus, within: Duration) -> Option<BusEvent> {
    match tokio::time::timeout(within, bus.recv()).await {
        Ok(r) => Some(r.unwrap_or_else(|e| panic!("recv on {}: {e}", bus.name()))),
        Err(_) => None,
    }
}

/// The next data frame (an error frame here is a failure).
async fn recv_frame(bus: &mut SocketCanBus) -> Frame {
    match recv_within(bus, WAIT).await {
        Some(BusEvent::Frame(f)) => f,
        Some(BusEvent::Error(e)) => panic!("{}: expected a frame, got {e:?}", bus.name()),
        None => panic!("{}: no frame within {WAIT:?}", bus.name()),
    }
}

/// Everything that arrives until the bus is quiet for [`QUIET`].
async fn drain(bus: &mut SocketCanBus) -> Vec<BusEvent> {
    let mut out = Vec::new();
    while let Some(ev) = recv_within(bus, QUIET).await {
        out.push(ev);
    }
    out
}

fn frames_only(events: &[BusEvent]) -> Vec<Frame> {
    events
        .iter()
        .map(|e| match e {
            BusEvent::Frame(f) => wire(f),
            BusEvent::Error(e) => panic!("unexpected error frame {e:?}"),
        })
        .collect()
}

/// Runs a can-utils tool to completion; a non-zero exit is a failure.
fn run_tool(tool: &str, args: &[&str]) {
    let out = Command::new(tool)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {tool} (install can-utils): {e}"));
    assert!(
        out.status.success(),
        "{tool} {args:?} failed ({}): {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The events of a candump log (timestamps in the third field only), with their interface
/// names, read by our [`Reader`].
fn read_events(text: &str) -> Vec<(String, BusEvent, Timestamp)> {
    let mut reader = Reader::new(Cursor::new(text.as_bytes()));
    let mut out = Vec::new();
    while let Some(r) = reader
        .next_record()
        .unwrap_or_else(|e| panic!("our reader rejects candump's output: {e}\n{text}"))
    {
        let ev = match r.event {
            BusEvent::Frame(f) => BusEvent::Frame(wire(&f)),
            BusEvent::Error(e) => BusEvent::Error(e.with_timestamp(0)),
        };
        out.push((r.iface.to_string(), ev, r.timestamp));
    }
    out
}

/// The frames of a candump log, with their interface names (an error frame is a failure).
fn read_log(text: &str) -> Vec<(String, Frame, Timestamp)> {
    read_events(text)
        .into_iter()
        .map(|(i, ev, t)| match ev {
            BusEvent::Frame(f) => (i, f, t),
            BusEvent::Error(e) => panic!("unexpected error frame {e:?} in\n{text}"),
        })
        .collect()
}

/// Log records in the order of their (kernel) timestamps. candump reads one frame per socket
/// per round, so with several interfaces its line order may interleave; the times do not.
fn by_time(mut records: Vec<(String, Frame, Timestamp)>) -> Vec<(String, Frame, Timestamp)> {
    records.sort_by_key(|(_, _, t)| t.as_ns());
    records
}

/// The next frame that is not a [`Candump`] marker.
async fn recv_non_marker(bus: &mut SocketCanBus) -> Frame {
    loop {
        let f = recv_frame(bus).await;
        if f.id() != eid(MARKER_ID) {
            return f;
        }
    }
}

/// How many CAN_RAW sockets listen for data frames on `iface` (from the kernel's receive lists
/// in /proc/net/can). Lets a test wait until another process has opened its sockets.
pub fn raw_listeners(iface: &str) -> usize {
    ["rcvlist_all", "rcvlist_fil"]
        .iter()
        .map(|f| {
            let path = format!("/proc/net/can/{f}");
            let text = std::fs::read_to_string(&path)
                .unwrap_or_else(|e| panic!("read {path}: {e} (the can module makes it)"));
            text.lines()
                .filter(|l| {
                    let mut w = l.split_whitespace();
                    w.next() == Some(iface) && w.next_back() == Some("raw")
                })
                .count()
        })
        .sum()
}

/// Waits until `iface` has more than `before` raw listeners.
pub fn wait_for_listener(iface: &str, before: usize, within: Duration) {
    let deadline = Instant::now() + within;
    while raw_listeners(iface) <= before {
        assert!(
            Instant::now() < deadline,
            "no new listener on {iface} within {within:?}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// A process running beside a test (a `cangate` command, a tool): its output is collected by
/// threads (so it never blocks on a full pipe), and it is killed if the test ends first.
pub struct Background {
    child: Child,
    what: String,
    out: Option<std::thread::JoinHandle<String>>,
    err: Option<std::thread::JoinHandle<String>>,
}

impl Background {
    pub fn spawn(cmd: &mut Command) -> Background {
        let what = format!("{cmd:?}");
        let mut child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {what}: {e}"));
        let collect = |r: Box<dyn std::io::Read + Send>| {
            std::thread::spawn(move || {
                let mut s = String::new();
                let _ = BufReader::new(r).read_to_string(&mut s);
                s
            })
        };
        let out = child.stdout.take().map(|o| collect(Box::new(o)));
        let err = child.stderr.take().map(|e| collect(Box::new(e)));
        Background {
            child,
            what,
            out,
            err,
        }
    }

    pub fn is_running(&mut self) -> bool {
        self.child.try_wait().expect("poll the process").is_none()
    }

    /// Sends SIGTERM and waits (at most `within`) for the process to end: its status, stdout
    /// and stderr.
    pub fn terminate(self, within: Duration) -> (std::process::ExitStatus, String, String) {
        let st = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .expect("run kill");
        assert!(st.success(), "kill -TERM {}", self.what);
        self.wait_for_end(within, " of SIGTERM")
    }

    /// Waits (at most `within`) for the process to end by itself: its status, stdout and
    /// stderr. A process still running after `within` fails the test (and is killed).
    pub fn wait(self, within: Duration) -> (std::process::ExitStatus, String, String) {
        self.wait_for_end(within, "")
    }

    /// `kill -9`: SIGKILL, no chance to clean up. Returns once the process is gone.
    pub fn kill_hard(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    fn wait_for_end(
        mut self,
        within: Duration,
        after: &str,
    ) -> (std::process::ExitStatus, String, String) {
        let deadline = Instant::now() + within;
        let status = loop {
            if let Some(s) = self.child.try_wait().expect("wait for the process") {
                break s;
            }
            assert!(
                Instant::now() < deadline,
                "{} did not stop within {within:?}{after}",
                self.what
            );
            std::thread::sleep(Duration::from_millis(20));
        };
        let take = |h: &mut Option<std::thread::JoinHandle<String>>| {
            h.take()
                .map(|h| h.join().unwrap_or_default())
                .unwrap_or_default()
        };
        let (out, err) = (take(&mut self.out), take(&mut self.err));
        (status, out, err)
    }
}

impl Drop for Background {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Lines of a child's stdout, forwarded by a thread (so reads can time out).
fn line_channel(child: &mut Child) -> mpsc::Receiver<String> {
    let stdout = child.stdout.take().expect("piped stdout");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

/// `candump -L` on some interfaces, bracketed by marker frames so that the capture holds
/// exactly what was sent between [`Candump::start`] and [`Candump::finish`].
struct Candump {
    child: Child,
    lines: mpsc::Receiver<String>,
    /// The marker frames go out on the last interface (candump binds it last).
    marker_bus: SocketCanBus,
    seq: u8,
}

/// Marker frames: an extended ID no test uses.
const MARKER_ID: u32 = 0x1ABC_DEF0;
const MARKER_TEXT: &str = "1ABCDEF0#";

impl Candump {
    /// `ifaces` are candump's interface arguments, filters allowed (`vcan0,#1FFFFFFF`).
    async fn start(ifaces: &[&str]) -> Candump {
        let last = ifaces.last().expect("at least one interface");
        let last = last.split(',').next().unwrap_or(last);
        let marker_bus = open(last, &opts());
        let mut child = Command::new("candump")
            .arg("-L")
            .args(ifaces)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot run candump (install can-utils): {e}"));
        let lines = line_channel(&mut child);
        let mut c = Candump {
            child,
            lines,
            marker_bus,
            seq: 0,
        };
        // candump is ready once it prints a marker sent after it bound its sockets.
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            assert!(Instant::now() < deadline, "candump never started listening");
            c.send_marker().await;
            if c.wait_marker(Duration::from_millis(200)).is_some() {
                break;
            }
        }
        c
    }

    async fn send_marker(&mut self) {
        self.seq = self.seq.wrapping_add(1);
        let m = data(eid(MARKER_ID), &[0xCA, 0xFE, self.seq]);
        self.marker_bus.send(&m).await.expect("send marker");
    }

    /// Waits for the current marker; returns the non-marker lines seen before it.
    fn wait_marker(&mut self, within: Duration) -> Option<Vec<String>> {
        let want = format!("{MARKER_TEXT}CAFE{:02X}", self.seq);
        let deadline = Instant::now() + within;
        let mut before = Vec::new();
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let line = self.lines.recv_timeout(left).ok()?;
            if line.contains(&want) {
                return Some(before);
            }
            if !line.contains(MARKER_TEXT) {
                before.push(line);
            }
        }
    }

    /// Ends the capture: the log lines between the start and end markers.
    async fn finish(mut self) -> String {
        self.send_marker().await;
        let lines = self
            .wait_marker(WAIT * 2)
            .expect("candump did not print the end marker");
        let mut text = lines.join("\n");
        text.push('\n');
        text
    }
}

impl Drop for Candump {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

// ---------------------------------------------------------------------------------------------
// Second process on the bus
// ---------------------------------------------------------------------------------------------

/// A second process on the bus: this test binary re-executed to run one role.
///
/// `Peer::spawn("echo_plus_one", &["vcan0", "20"])` starts a process that opens vcan0 and
/// answers each of the next 20 frames with the same frame at ID + 1. Roles are dispatched in
/// [`peer::run_role`]; add more there (a simulated robot, a gateway). The peer prints
/// [`peer::READY`] once its bus is open; [`Peer::spawn`] returns after that, so frames sent
/// then are not missed. Dropping a `Peer` kills it.
pub mod peer {
    use super::*;

    /// The variable that tells the re-executed binary which role to run: `ROLE ARG...`.
    pub const ENV: &str = "CANGATE_VCAN_PEER";
    /// What a peer prints on stdout once it is listening.
    pub const READY: &str = "CANGATE-PEER-READY";
    /// The test (in this module) that runs a role when [`ENV`] is set.
    const ENTRY: &str = "vcan_peer_process";

    pub struct Peer {
        child: Child,
        lines: mpsc::Receiver<String>,
        role: String,
    }

    impl Peer {
        pub fn spawn(role: &str, args: &[&str]) -> Peer {
            let exe = std::env::current_exe().expect("current_exe");
            // Test names are module paths without the crate: `vcan::vcan_peer_process`.
            let module = module_path!()
                .split_once("::")
                .map_or("", |(_, rest)| rest)
                .trim_end_matches("::peer");
            let name = format!("{module}::{ENTRY}");
            let spec = std::iter::once(role)
                .chain(args.iter().copied())
                .collect::<Vec<_>>()
                .join(" ");
            let mut child = Command::new(exe)
                .args(["--exact", &name, "--include-ignored", "--nocapture"])
                .args(["--test-threads", "1"])
                .env(ENV, &spec)
                .stdout(Stdio::piped())
                .stderr(Stdio::inherit())
                .spawn()
                .expect("spawn the peer process");
            let lines = line_channel(&mut child);
            let mut p = Peer {
                child,
                lines,
                role: spec,
            };
            p.wait_for_line(READY, Duration::from_secs(30));
            p
        }

        /// Waits for a stdout line containing `what`; panics (with the output) if none comes.
        pub fn wait_for_line(&mut self, what: &str, within: Duration) {
            let deadline = Instant::now() + within;
            let mut seen = Vec::new();
            loop {
                let left = deadline.saturating_duration_since(Instant::now());
                match self.lines.recv_timeout(left) {
                    Ok(l) if l.contains(what) => return,
                    Ok(l) => seen.push(l),
                    Err(_) => panic!(
                        "peer '{}' did not print '{what}' within {within:?}; its output:\n{}",
                        self.role,
                        seen.join("\n")
                    ),
                }
            }
        }

        /// Waits for the peer to exit and checks that its role succeeded.
        pub fn wait_success(mut self, within: Duration) {
            let deadline = Instant::now() + within;
            loop {
                if let Some(status) = self.child.try_wait().expect("wait for peer") {
                    let rest: Vec<String> = self.lines.try_iter().collect();
                    assert!(
                        status.success(),
                        "peer '{}' failed ({status}):\n{}",
                        self.role,
                        rest.join("\n")
                    );
                    return;
                }
                assert!(
                    Instant::now() < deadline,
                    "peer '{}' still running after {within:?}",
                    self.role
                );
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }

    impl Drop for Peer {
        fn drop(&mut self) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }

    /// Runs the role named in `spec` (inside the peer process).
    pub async fn run_role(spec: &str) {
        let mut words = spec.split_whitespace();
        let role = words.next().unwrap_or("");
        let args: Vec<&str> = words.collect();
        match role {
            "echo_plus_one" => echo_plus_one(&args).await,
            other => panic!("unknown peer role '{other}'"),
        }
    }

    /// `echo_plus_one IFACE COUNT`: answers COUNT frames, each with the same frame at ID + 1.
    async fn echo_plus_one(args: &[&str]) {
        let [iface, count] = args else {
            panic!("echo_plus_one IFACE COUNT, not {args:?}")
        };
        let count: usize = count.parse().expect("COUNT");
        let mut bus = open(iface, &opts());
        println!("{READY}");
        for _ in 0..count {
            let f = match recv_within(&mut bus, Duration::from_secs(30)).await {
                Some(BusEvent::Frame(f)) => f,
                Some(BusEvent::Error(e)) => panic!("peer got an error frame {e:?}"),
                None => panic!("peer: no frame within 30 s"),
            };
            let id = match f.id() {
                CanId::Standard(v) => sid(u32::from(v) + 1),
                CanId::Extended(v) => eid(v + 1),
            };
            let reply = if f.is_remote() {
                remote(id, f.len())
            } else if f.is_fd() {
                fd(id, f.data(), f.brs(), f.esi())
            } else {
                data(id, f.data())
            };
            bus.send(&reply).await.expect("peer send");
        }
    }
}

/// The entry point of [`peer`] processes; does nothing in an ordinary run.
#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_peer_process() {
    let Ok(spec) = std::env::var(peer::ENV) else {
        return;
    };
    peer::run_role(&spec).await;
}

// ---------------------------------------------------------------------------------------------
// The SocketCAN backend against the kernel
// ---------------------------------------------------------------------------------------------

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_classic_and_extended_frames_round_trip() {
    let _g = serial().await;
    let mut tx = open("vcan0", &opts());
    let mut rx = open("vcan0", &opts());
    let mut sent = Vec::new();
    for len in 0..=8u8 {
        let bytes: Vec<u8> = (0..len).map(|i| 0xA0 + i).collect();
        sent.push(data(sid(0x100 + u32::from(len)), &bytes));
    }
    sent.extend([
        data(sid(0x000), &[0]),
        data(sid(0x7FF), &[0xFF; 8]),
        data(eid(0x0000_0000), &[1]),
        data(eid(0x0000_0123), &[2, 3]),
        data(eid(0x1FFF_FFFF), &[0xDE, 0xAD, 0xBE, 0xEF]),
        remote(sid(0x321), 0),
        remote(sid(0x321), 4),
        remote(eid(0x1234_5678), 8),
    ]);
    for f in &sent {
        tx.send(f).await.expect("send");
    }
    let mut got = Vec::new();
    for _ in &sent {
        got.push(wire(&recv_frame(&mut rx).await));
    }
    assert_eq!(got, sent);
    assert!(drain(&mut rx).await.is_empty(), "nothing else arrives");

    // The non-blocking path carries the same frames.
    tx.try_send(&sent[3]).expect("try_send");
    assert_eq!(wire(&recv_frame(&mut rx).await), sent[3]);
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_fd_frames_round_trip_on_vcan1() {
    let _g = serial().await;
    let mut tx = open("vcan1", &fd_opts());
    let mut rx = open("vcan1", &fd_opts());
    let mut sent = Vec::new();
    for (i, len) in [0usize, 1, 7, 8, 12, 16, 20, 24, 32, 48, 64]
        .into_iter()
        .enumerate()
    {
        let bytes: Vec<u8> = (0..len)
            .map(|b| (b as u8).wrapping_mul(7) ^ i as u8)
            .collect();
        let (brs, esi) = (i % 2 == 1, i % 3 == 2);
        let id = if i % 2 == 0 {
            sid(0x200 + i as u32)
        } else {
            eid(0x1800_0000 + i as u32)
        };
        sent.push(fd(id, &bytes, brs, esi));
    }
    // Classic frames share an FD bus.
    sent.push(data(sid(0x2FF), &[1, 2, 3]));
    sent.push(remote(eid(0x0ABC_DEF0), 2));
    for f in &sent {
        tx.send(f).await.expect("send");
    }
    let mut got = Vec::new();
    for _ in &sent {
        got.push(wire(&recv_frame(&mut rx).await));
    }
    assert_eq!(got, sent);
    for (g, s) in got.iter().zip(&sent) {
        assert_eq!(
            (g.is_fd(), g.brs(), g.esi()),
            (s.is_fd(), s.brs(), s.esi()),
            "{s}"
        );
    }

    // A classic-only bus refuses FD frames with a typed error, and nothing goes out.
    let classic = open("vcan1", &opts());
    let err = classic
        .try_send(&fd(sid(0x201), &[0; 12], false, false))
        .expect_err("FD on a classic bus");
    assert!(matches!(err, BusIoError::FdNotEnabled(_)), "{err:?}");
    assert!(
        drain(&mut rx).await.is_empty(),
        "the refused FD frame was not sent"
    );

    // FD needs MTU 72: vcan0 has 16.
    let err = SocketCanBus::open("vcan0", &fd_opts()).expect_err("FD on an MTU-16 interface");
    assert!(err.to_string().contains("MTU"), "{err}");
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_filters_match_what_filter_matches_says() {
    let _g = serial().await;
    let f = |id, mask, extended, inverted| Filter {
        id,
        mask,
        extended,
        inverted,
    };
    let cases: Vec<(&str, Vec<Filter>)> = vec![
        ("one standard ID", vec![f(0x123, 0x7FF, false, false)]),
        ("a standard range", vec![f(0x120, 0x7F0, false, false)]),
        (
            "one extended ID",
            vec![f(0x0000_0123, 0x1FFF_FFFF, true, false)],
        ),
        (
            "an extended range",
            vec![f(0x1800_0000, 0x1F00_0000, true, false)],
        ),
        ("inverted standard ID", vec![f(0x123, 0x7FF, false, true)]),
        (
            "inverted extended range",
            vec![f(0x1800_0000, 0x1F00_0000, true, true)],
        ),
        (
            "two filters, OR-ed",
            vec![
                f(0x123, 0x7FF, false, false),
                f(0x1800_0000, 0x1F00_0000, true, false),
            ],
        ),
    ];
    let ids = [
        sid(0x123),
        sid(0x124),
        sid(0x12F),
        sid(0x130),
        sid(0x000),
        sid(0x7FF),
        eid(0x0000_0123),
        eid(0x1800_0001),
        eid(0x18FF_FFFF),
        eid(0x1900_0000),
        eid(0x1FFF_FFFF),
    ];
    let mut tx = open("vcan0", &opts());
    for (what, filters) in &cases {
        let o = SocketCanOptions {
            filters: filters.clone(),
            ..opts()
        };
        let mut rx = open("vcan0", &o);
        let mut witness = open("vcan0", &opts());
        let mut sent = Vec::new();
        for (i, id) in ids.iter().enumerate() {
            let fr = data(*id, &[i as u8]);
            tx.send(&fr).await.expect("send");
            sent.push(fr);
            // A remote frame passes the same filters as a data frame.
            let r = remote(*id, 1);
            tx.send(&r).await.expect("send");
            sent.push(r);
        }
        // Once an unfiltered socket has everything, the filtered one has had its chance.
        for _ in &sent {
            recv_frame(&mut witness).await;
        }
        let want: Vec<Frame> = sent
            .iter()
            .filter(|fr| Filter::any_matches(filters, fr.id()))
            .copied()
            .collect();
        let got = frames_only(&drain(&mut rx).await);
        assert_eq!(got, want, "filter case '{what}': {filters:?}");
        assert!(
            !want.is_empty() && want.len() < sent.len(),
            "case '{what}' tests something"
        );
    }
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_echo_of_own_frames_on_and_off() {
    let _g = serial().await;
    let echo = SocketCanOptions {
        echo_own: true,
        ..opts()
    };
    let mut a = open("vcan0", &echo);
    let mut b = open("vcan0", &opts());
    let mut listener = open("vcan0", &opts());

    let fa = data(sid(0x301), &[0xA]);
    a.send(&fa).await.expect("send");
    assert_eq!(wire(&recv_frame(&mut listener).await), fa);
    assert_eq!(
        wire(&recv_frame(&mut a).await),
        fa,
        "echo_own: A hears itself"
    );
    assert_eq!(wire(&recv_frame(&mut b).await), fa, "B hears A");

    let fb = data(sid(0x302), &[0xB]);
    b.send(&fb).await.expect("send");
    assert_eq!(wire(&recv_frame(&mut listener).await), fb);
    assert_eq!(wire(&recv_frame(&mut a).await), fb, "A hears B");
    assert!(
        drain(&mut b).await.is_empty(),
        "no echo_own: B does not hear itself"
    );
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_kernel_timestamps_are_wall_clock() {
    let _g = serial().await;
    let mut tx = open("vcan0", &opts());
    let mut rx = open("vcan0", &opts());
    let mut last = 0;
    for i in 0..5u8 {
        let before = now_ns();
        tx.send(&data(sid(0x400), &[i])).await.expect("send");
        let f = recv_frame(&mut rx).await;
        let after = now_ns();
        let t = f.t_rx_ns();
        assert_ne!(t, 0, "a kernel timestamp");
        // The kernel stamps on receive, between our send and our read (1 ms slack for clocks).
        assert!(
            t + 1_000_000 >= before && t <= after + 1_000_000,
            "t_rx_ns {t} not within [{before}, {after}]"
        );
        assert!(t >= last, "timestamps do not go back");
        last = t;
    }
    // Frames queued before the read keep their receive time: the kernel's, not the reader's.
    tx.send(&data(sid(0x401), &[])).await.expect("send");
    let sent_at = now_ns();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let f = recv_frame(&mut rx).await;
    let read_at = now_ns();
    assert!(
        f.t_rx_ns() <= sent_at + 1_000_000 && read_at - f.t_rx_ns() >= 250_000_000,
        "t_rx_ns {} is the kernel's receive time (sent {sent_at}, read {read_at})",
        f.t_rx_ns()
    );

    // Without kernel timestamps, frames are stamped when read.
    let no_ts = SocketCanOptions {
        timestamps: false,
        ..opts()
    };
    let mut rx2 = open("vcan0", &no_ts);
    let before = now_ns();
    tx.send(&data(sid(0x402), &[])).await.expect("send");
    let f = recv_frame(&mut rx2).await;
    assert!(
        f.t_rx_ns() >= before && f.t_rx_ns() <= now_ns(),
        "read time {}",
        f.t_rx_ns()
    );
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_injected_error_frames_are_decoded() {
    let _g = serial().await;
    let injector = open("vcan0", &opts());
    let mut rx = open("vcan0", &opts());
    let no_errors = SocketCanOptions {
        error_frames: false,
        ..opts()
    };
    let mut deaf = open("vcan0", &no_errors);
    // Data filters do not hide error frames.
    let only_0x123 = SocketCanOptions {
        filters: vec![Filter {
            id: 0x123,
            mask: 0x7FF,
            extended: false,
            inverted: false,
        }],
        ..opts()
    };
    let mut filtered = open("vcan0", &only_0x123);

    let passive = BusError::with_counters(130, 20);
    let warning = BusError::with_counters(100, 5);
    let protocol = BusError::from_raw(0x0008 | 0x0080, &[0, 0, 0x04 | 0x80, 0x0A, 0, 0, 0, 0]);
    let before = now_ns();
    for e in [BusError::bus_off(), passive, warning, protocol] {
        injector.send_error_frame(&e).expect("inject error frame");
    }
    let mut got = Vec::new();
    for _ in 0..4 {
        match recv_within(&mut rx, WAIT).await {
            Some(BusEvent::Error(e)) => got.push(e),
            other => panic!("expected an error frame, got {other:?}"),
        }
    }
    let [off, pas, warn, prot] = got[..] else {
        unreachable!()
    };
    assert!(off.is_bus_off(), "{off:?}");
    assert_eq!(off.state(), Some(ErrorState::BusOff));
    assert_eq!(pas.state(), Some(ErrorState::Passive), "{pas:?}");
    assert_eq!(pas.counters(), Some((130, 20)));
    assert!(!pas.is_bus_off());
    assert_eq!(warn.state(), Some(ErrorState::Warning), "{warn:?}");
    assert_eq!(warn.counters(), Some((100, 5)));
    assert_eq!(prot.protocol_violation(), Some((0x84, 0x0A)), "{prot:?}");
    assert!(prot.is_bus_error());
    // Bit for bit what was injected, with a kernel timestamp.
    for (g, s) in got
        .iter()
        .zip([BusError::bus_off(), passive, warning, protocol])
    {
        assert_eq!((g.class(), g.data()), (s.class(), s.data()));
        assert!(
            g.t_rx_ns() + 1_000_000 >= before,
            "timestamped: {}",
            g.t_rx_ns()
        );
    }

    // A socket without error frames hears none of them, but does hear data.
    injector
        .try_send(&data(sid(0x500), &[5]))
        .expect("send data");
    assert_eq!(wire(&recv_frame(&mut rx).await), data(sid(0x500), &[5]));
    let heard = drain(&mut deaf).await;
    assert_eq!(frames_only(&heard), vec![data(sid(0x500), &[5])]);
    let heard: Vec<BusEvent> = drain(&mut filtered)
        .await
        .into_iter()
        .map(|ev| match ev {
            BusEvent::Error(e) => BusEvent::Error(e.with_timestamp(0)),
            other => panic!("the filter admits no data frame here: {other:?}"),
        })
        .collect();
    let want: Vec<BusEvent> = [BusError::bus_off(), passive, warning, protocol]
        .into_iter()
        .map(BusEvent::Error)
        .collect();
    assert_eq!(
        heard, want,
        "a filtered socket still gets every error frame"
    );
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_full_tx_queue_is_tx_queue_full_never_a_silent_drop() {
    let _g = serial().await;
    // vcan2 sits behind `tbf rate 8kbit burst 128 limit 128`: a few frames fill its queue.
    let mut tx = open("vcan2", &opts());
    let mut rx = open("vcan2", &opts());
    let mut ok = 0u32;
    let mut full = None;
    for seq in 0..10_000u32 {
        match tx.try_send(&data(sid(0x600), &seq.to_be_bytes())) {
            Ok(()) => ok += 1,
            Err(e) => {
                full = Some(e);
                break;
            }
        }
    }
    let err = full.expect("10 000 frames in a burst never filled the TX queue");
    assert!(
        matches!(err, BusIoError::TxQueueFull(ref i) if i == "vcan2"),
        "{err:?}"
    );
    assert!(err.to_string().contains("ENOBUFS"), "{err}");
    assert!(ok > 0, "some frames fit before the queue was full");
    // The async send reports it too, at once, instead of waiting or dropping. The queue
    // passes a 16-byte frame every 16 ms (8 kbit/s), so after a stall of the emulator between
    // the two loops a send can fit again: it carries the next sequence number and is an
    // accepted frame like the others, and after a few the queue is full again.
    let mut refused = None;
    for _ in 0..1000 {
        let t0 = Instant::now();
        let sent = tx.send(&data(sid(0x600), &ok.to_be_bytes())).await;
        assert!(t0.elapsed() < Duration::from_secs(1), "send did not block");
        match sent {
            Ok(()) => ok += 1,
            Err(e) => {
                refused = Some(e);
                break;
            }
        }
    }
    let err = refused.expect("1000 sends in a burst never met the full queue again");
    assert!(matches!(err, BusIoError::TxQueueFull(_)), "{err:?}");

    // Every accepted frame arrives, in order; no refused one does.
    let mut got = Vec::new();
    for _ in 0..ok {
        got.push(wire(&recv_frame(&mut rx).await));
    }
    got.extend(frames_only(&drain(&mut rx).await));
    let seqs: Vec<u32> = got
        .iter()
        .map(|f| u32::from_be_bytes(f.data().try_into().expect("4 bytes")))
        .collect();
    assert_eq!(seqs, (0..ok).collect::<Vec<_>>(), "accepted {ok} frames");

    // Once the queue drains, sending works again.
    tokio::time::sleep(Duration::from_millis(500)).await;
    tx.send(&data(sid(0x601), &[1]))
        .await
        .expect("send after drain");
    assert_eq!(wire(&recv_frame(&mut rx).await), data(sid(0x601), &[1]));
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_missing_interface_is_no_such_interface() {
    let _g = serial().await;
    // Only a kernel with CAN can tell "no such interface" from "no CAN at all".
    assert!(cangate::can::socketcan::kernel_has_socketcan());
    let err = SocketCanBus::open("vcan99", &opts()).expect_err("there is no vcan99");
    assert!(
        matches!(err, BusIoError::NoSuchInterface(ref i) if i == "vcan99"),
        "{err:?}"
    );
    assert!(
        err.to_string().contains("ip link add dev vcan99 type vcan"),
        "{err}"
    );
}

/// Runs `ip link set dev IFACE up|down`.
fn link(iface: &str, state: &str) {
    let st = Command::new("ip")
        .args(["link", "set", "dev", iface, state])
        .status()
        .expect("run ip");
    assert!(st.success(), "ip link set dev {iface} {state}: {st}");
}

/// Brings the interface back up however the test ends.
struct LinkUp(&'static str);

impl Drop for LinkUp {
    fn drop(&mut self) {
        let _ = Command::new("ip")
            .args(["link", "set", "dev", self.0, "up"])
            .status();
    }
}

fn is_link_down(e: &BusIoError) -> bool {
    matches!(e, BusIoError::LinkDown(name) if name == "vcan3")
}

/// A link going down wakes a reader that is already waiting, with `LinkDown` (the kernel
/// signals it as a socket error, once); sends fail with `LinkDown` while it is down, never as
/// a full queue or a silent drop; after the link comes back, frames flow again.
#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_link_down_wakes_readers_and_refuses_sends() {
    let _g = serial().await;
    let _up = LinkUp("vcan3");
    let mut tx = open("vcan3", &opts());
    let mut rx = open("vcan3", &opts());
    tx.send(&data(sid(0x700), &[1])).await.expect("send");
    assert_eq!(wire(&recv_frame(&mut rx).await), data(sid(0x700), &[1]));

    // The reader waits first; the link goes down while it waits.
    let waiting = tokio::spawn(async move {
        let r = tokio::time::timeout(WAIT, rx.recv()).await;
        (r, rx)
    });
    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    link("vcan3", "down");
    let (woke, mut rx) = waiting.await.expect("reader task");
    match woke {
        Ok(Err(e)) => assert!(is_link_down(&e), "{e:?}"),
        other => panic!("a waiting reader must wake with LinkDown, got {other:?}"),
    }
    for _ in 0..2 {
        let err = tx
            .send(&data(sid(0x701), &[2]))
            .await
            .expect_err("vcan3 is down");
        assert!(is_link_down(&err), "{err:?}");
        assert!(err.to_string().contains("vcan3"), "{err}");
    }

    link("vcan3", "up");
    tx.send(&data(sid(0x702), &[3]))
        .await
        .expect("send after up");
    assert_eq!(wire(&recv_frame(&mut rx).await), data(sid(0x702), &[3]));
    assert!(drain(&mut rx).await.is_empty());
}

// ---------------------------------------------------------------------------------------------
// Two processes on the bus
// ---------------------------------------------------------------------------------------------

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_second_process_answers_each_frame_with_id_plus_one() {
    let _g = serial().await;
    let mut bus = open("vcan0", &opts());
    let sent: Vec<Frame> = (0..10u32)
        .map(|i| data(sid(0x200 + 2 * i), &[i as u8, 0x55]))
        .chain([
            data(eid(0x1000_0000), &[1, 2, 3, 4, 5, 6, 7, 8]),
            remote(sid(0x2A0), 3),
            data(sid(0x2B0), &[]),
        ])
        .collect();
    let peer = peer::Peer::spawn("echo_plus_one", &["vcan0", &sent.len().to_string()]);
    for f in &sent {
        bus.send(f).await.expect("send");
        let reply = recv_frame(&mut bus).await;
        let want_id = match f.id() {
            CanId::Standard(v) => sid(u32::from(v) + 1),
            CanId::Extended(v) => eid(v + 1),
        };
        assert_eq!(reply.id(), want_id, "reply to {f}");
        assert_eq!(
            (reply.data(), reply.len(), reply.is_remote()),
            (f.data(), f.len(), f.is_remote()),
            "reply to {f}"
        );
        assert!(reply.t_rx_ns() > 0);
    }
    peer.wait_success(WAIT * 2);
    assert!(drain(&mut bus).await.is_empty(), "one answer per frame");
}

// ---------------------------------------------------------------------------------------------
// The candump reader and writer against can-utils
// ---------------------------------------------------------------------------------------------

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_candump_log_of_cansend_reads_back_exactly() {
    let _g = serial().await;
    let long_fd = format!("1BCDEF01##3{}", "A5".repeat(64));
    let cases: Vec<(&str, &str, Frame)> = vec![
        (
            "vcan0",
            "123#DEADBEEF",
            data(sid(0x123), &[0xDE, 0xAD, 0xBE, 0xEF]),
        ),
        ("vcan0", "000#", data(sid(0), &[])),
        (
            "vcan0",
            "7FF#0102030405060708",
            data(sid(0x7FF), &[1, 2, 3, 4, 5, 6, 7, 8]),
        ),
        (
            "vcan0",
            "5A1#11.2233.44",
            data(sid(0x5A1), &[0x11, 0x22, 0x33, 0x44]),
        ),
        ("vcan0", "12345678#AA", data(eid(0x1234_5678), &[0xAA])),
        ("vcan0", "00000001#", data(eid(1), &[])),
        (
            "vcan0",
            "1FFFFFFF#FFEE",
            data(eid(0x1FFF_FFFF), &[0xFF, 0xEE]),
        ),
        ("vcan0", "456#R", remote(sid(0x456), 0)),
        ("vcan0", "00000123#R3", remote(eid(0x123), 3)),
        ("vcan1", "321##0", fd(sid(0x321), &[], false, false)),
        ("vcan1", "322##1112233445566778899AABBCC", {
            fd(
                sid(0x322),
                &[
                    0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77, 0x88, 0x99, 0xAA, 0xBB, 0xCC,
                ],
                true,
                false,
            )
        }),
        (
            "vcan1",
            &long_fd,
            fd(eid(0x1BCD_EF01), &[0xA5; 64], true, true),
        ),
        (
            "vcan1",
            "323##2C0FFEE",
            fd(sid(0x323), &[0xC0, 0xFF, 0xEE], false, true),
        ),
        ("vcan1", "324#0102", data(sid(0x324), &[1, 2])),
    ];
    let cap = Candump::start(&["vcan0", "vcan1"]).await;
    let before = now_ns();
    for (iface, arg, _) in &cases {
        run_tool("cansend", &[iface, arg]);
    }
    let log = cap.finish().await;
    let got = read_log(&log);
    let got_sorted = by_time(got.clone());
    let want: Vec<(String, Frame)> = cases.iter().map(|(i, _, f)| (i.to_string(), *f)).collect();
    let got_frames: Vec<(String, Frame)> =
        got_sorted.iter().map(|(i, f, _)| (i.clone(), *f)).collect();
    assert_eq!(got_frames, want, "candump -L printed:\n{log}");
    for (_, _, t) in &got {
        assert!(
            t.as_ns() + 1_000_000 >= before && t.as_ns() <= now_ns(),
            "timestamp {t}"
        );
    }
    // Our writer gives back candump's lines byte for byte, FD flags included: this kernel sets
    // CANFD_FDF (0x04) on every FD frame and candump prints it (`321##4`); so do we.
    let mut w = Writer::new(Vec::new());
    for (iface, f, t) in &got {
        w.write(t, iface, &BusEvent::Frame(*f), None)
            .expect("write");
    }
    assert_eq!(String::from_utf8(w.into_inner()).expect("utf-8"), log);
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_candump_log_of_cangen_matches_our_bus() {
    let _g = serial().await;
    const N: usize = 60;
    for (iface, mix) in [
        ("vcan0", &["-e"][..]),
        ("vcan0", &["-R"][..]),
        ("vcan1", &["-m"][..]),
    ] {
        let o = if iface == "vcan1" { fd_opts() } else { opts() };
        let mut ours = open(iface, &o);
        let cap = Candump::start(&[iface]).await;
        let n = N.to_string();
        let mut args = vec![iface, "-n", &n, "-g", "1"];
        args.extend_from_slice(mix);
        run_tool("cangen", &args);
        let log = cap.finish().await;
        let logged = read_log(&log);
        let mut heard = Vec::new();
        for _ in 0..N {
            heard.push((iface.to_string(), wire(&recv_non_marker(&mut ours).await)));
        }
        let logged: Vec<(String, Frame)> = logged.into_iter().map(|(i, f, _)| (i, f)).collect();
        assert_eq!(logged.len(), N, "cangen {args:?}; candump printed:\n{log}");
        assert_eq!(
            logged, heard,
            "cangen {args:?}: candump's log and our bus agree"
        );
        if iface == "vcan1" {
            assert!(
                heard.iter().any(|(_, f)| f.is_fd()),
                "-m mixes in FD frames"
            );
            assert!(
                heard.iter().any(|(_, f)| !f.is_fd()),
                "-m mixes in classic frames"
            );
        }
    }
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_candump_logs_injected_error_frames_as_we_read_them() {
    let _g = serial().await;
    let injector = open("vcan0", &opts());
    let errors = [
        BusError::bus_off(),
        BusError::with_counters(130, 20),
        BusError::with_counters(100, 5),
        BusError::from_raw(0x0008 | 0x0080, &[0, 0, 0x04 | 0x80, 0x0A, 0, 0, 0, 0]),
        BusError::from_raw(0x0100, &[0; 8]),
    ];
    // `#1FFFFFFF`: candump's error mask, all classes.
    let cap = Candump::start(&["vcan0,#1FFFFFFF"]).await;
    for e in &errors {
        injector.send_error_frame(e).expect("inject");
    }
    injector.try_send(&data(sid(0x501), &[1])).expect("send");
    let log = cap.finish().await;
    let got: Vec<BusEvent> = read_events(&log).into_iter().map(|(_, ev, _)| ev).collect();
    let mut want: Vec<BusEvent> = errors.iter().map(|e| BusEvent::Error(*e)).collect();
    want.push(BusEvent::Frame(data(sid(0x501), &[1])));
    assert_eq!(got, want, "candump -L printed:\n{log}");
    let BusEvent::Error(passive) = got[1] else {
        unreachable!()
    };
    assert_eq!(passive.state(), Some(ErrorState::Passive));
    assert_eq!(passive.counters(), Some((130, 20)));
    // And our writer prints them as candump does.
    let mut w = Writer::new(Vec::new());
    for (iface, ev, t) in read_events(&log) {
        w.write(&t, &iface, &ev, None).expect("write");
    }
    assert_eq!(String::from_utf8(w.into_inner()).expect("utf-8"), log);
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_writer_log_replays_with_canplayer() {
    let _g = serial().await;
    let frames: Vec<(&str, Frame)> = vec![
        ("vcan0", data(sid(0x111), &[1, 2, 3])),
        ("vcan0", data(eid(0x0ABC_DEF1), &[0xFF; 8])),
        ("vcan0", data(sid(0x112), &[])),
        ("vcan0", remote(sid(0x113), 0)),
        ("vcan0", remote(eid(0x0000_0114), 6)),
        ("vcan1", fd(sid(0x115), &[7; 12], true, false)),
        (
            "vcan1",
            fd(eid(0x1000_0116), &(0..64).collect::<Vec<u8>>(), false, true),
        ),
        ("vcan1", fd(sid(0x117), &[], true, true)),
        ("vcan1", data(sid(0x118), &[8])),
        ("vcan0", data(sid(0x7FF), &[0x80])),
    ];
    let path = std::env::temp_dir().join(format!("cangate-vcan-replay-{}.log", std::process::id()));
    let mut w = Writer::new(Vec::new());
    let t0 = 1_700_000_000_000_000_000u64;
    for (i, (iface, f)) in frames.iter().enumerate() {
        let ev = BusEvent::Frame(f.with_timestamp(t0 + i as u64 * 1_000_000));
        w.write_event(iface, &ev).expect("write");
    }
    let text = String::from_utf8(w.into_inner()).expect("utf-8");
    std::fs::write(&path, &text).expect("write the log");

    let cap = Candump::start(&["vcan0", "vcan1"]).await;
    run_tool("canplayer", &["-I", path.to_str().expect("utf-8 path")]);
    let log = cap.finish().await;
    let _ = std::fs::remove_file(&path);
    let got: Vec<(String, Frame)> = by_time(read_log(&log))
        .into_iter()
        .map(|(i, f, _)| (i, f))
        .collect();
    let want: Vec<(String, Frame)> = frames.iter().map(|(i, f)| (i.to_string(), *f)).collect();
    assert_eq!(got, want, "our log:\n{text}\ncandump saw:\n{log}");
}
