//! The vcan tier, part three: replay timing against can-utils' `canplayer`.
//!
//! One generated recording (robot-like traffic at 2.8k frames/s) is written as MCAP with our
//! own writer and exported to a candump log with `cangate convert`. `cangate replay` plays the
//! MCAP file and `canplayer` the export, each onto vcan0, while a listener in this process
//! takes the kernel's receive timestamps. Each frame's timing error is measured against the
//! recorded schedule with the first frame aligned,
//! `error_i = (t_rx_i − t_rx_0) − (t_log_i − t_log_0)`, and both players are reported side by
//! side (`--nocapture` shows the table). The kernel stamps a vcan frame inside the sender's
//! `write()`, so the figures are the players' own send times, not this listener's wake-ups.
//!
//! Asserted: both players deliver every frame, in the recording's order, with its payload;
//! cangate's p99 error and drift stay within bounds generous enough for an emulated CPU (see
//! [`CANGATE_P99_BOUND_US`]). Not asserted: that cangate beats canplayer (a reported figure).
//!
//! The order is checked on the kernel's timestamps, not on the order the listener reads the
//! frames in: on vcan the kernel hands a sent frame to the other sockets through the receive
//! queue of the CPU the sender ran on, so when a player moves to the other vCPU while that
//! queue still holds frames, its next frames can reach the listener first. Their stamps,
//! taken when the sender queued them, keep the order the player wrote them in
//! (docs/ARCHITECTURE.md, "Replay"). The table reports how many frames arrived elsewhere
//! than their place in that order, and on which CPUs the kernel handled the player's frames.
//! A second test plays the export of a recording with ns timestamps, as `cangate record`
//! writes them, with canplayer.
//! (A submodule of `vcan`: it shares its helpers and its lock.)

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use cangate::record::mcap_sink::McapSink;
use cangate::record::replay::quantile;

use super::*;

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");

/// The recorded bus name. It is not an interface here, so both players must map it onto
/// vcan0 (`--bus vcan0`, `vcan0=arm0`).
const LOG_BUS: &str = "arm0";
/// Where the players send.
const IFACE: &str = "vcan0";
/// Length of the generated log.
const LOG_S: u64 = 8;
/// The recording's start; every timestamp is µs-exact, as in a candump log.
const T0_NS: u64 = 1_700_000_000_000_000_000;

/// Bound on cangate's p99 timing error (first frame aligned). Measured under
/// `CANGATE_VM_RELEASE=1 tests/vm/run` (qemu TCG, one vCPU shared by player and listener, on
/// a 2-core host shared with other builds): 2.5-8.0 ms in 10 of 25 runs (canplayer mostly
/// 2.2-6.4 ms then); 12-225 ms in the 15 others, with the host at a load of 4-5 (canplayer
/// up to 240 ms): the emulator simply stops while the host runs something else, and every
/// frame due meanwhile leaves late. Under TCG the first frame also leaves 0.5-5 ms later
/// than the rest, for canplayer too (cold code; see [`warm_up_send_path`]). 1 s still fails
/// a player that ignores the timestamps, takes each deadline from the previous send (the
/// error then grows by every frame's lateness: seconds over 22 480 frames) or is off in rate
/// by 13 % or more; the drift bound is the fine one. The budget (p99 ≤ 100 µs on a real
/// kernel; docs/ARCHITECTURE.md, "Performance budgets") is measured by
/// `cargo bench --bench replay`, not asserted here.
const CANGATE_P99_BOUND_US: f64 = 1_000_000.0;
/// Bound on cangate's drift ([`drift_us`]). Measured in 9 runs: -2.4 to +1.1 ms (canplayer
/// -0.5 to +4.4 ms); a rate off by 0.3 % would be 25 ms.
const CANGATE_DRIFT_BOUND_US: f64 = 25_000.0;

fn temp_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("cangate-vcan-{}-{name}", std::process::id()))
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 temp path")
}

/// Removes a file however the test ends.
struct TempFile(PathBuf);

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// One periodic stream of the recording.
struct Stream {
    id: CanId,
    len: usize,
    period_us: u64,
    /// Offset of its first frame: frames of one 1 ms cycle follow each other on the bus (an
    /// 8-byte frame takes 110-130 µs at 1 Mbit/s), as a drive chain sends them.
    offset_us: u64,
}

/// Two encoders at 1 kHz, an IMU at 500 Hz, two drive status frames and a joint torque frame
/// (29-bit ID) at 100 Hz, a heartbeat at 10 Hz: 2810 frames/s.
fn streams() -> Vec<Stream> {
    let s = |id, len, period_us, offset_us| Stream {
        id,
        len,
        period_us,
        offset_us,
    };
    vec![
        s(sid(0x101), 8, 1_000, 0),
        s(sid(0x102), 8, 1_000, 130),
        s(sid(0x120), 8, 2_000, 260),
        s(sid(0x181), 6, 10_000, 390),
        s(sid(0x182), 6, 10_000, 5_390),
        s(eid(0x18FF_0010), 4, 10_000, 520),
        s(sid(0x701), 1, 100_000, 650),
    ]
}

/// The generated log: frames stamped with their intended (µs-exact) times, in time order.
/// Each frame's first bytes hold its sequence number, so loss and reordering are exact to
/// tell; a deterministic 0-40 µs jitter keeps the gaps irregular, as on a real bus.
fn generate() -> Vec<Frame> {
    let mut timed: Vec<(u64, usize)> = Vec::new();
    for (k, st) in streams().iter().enumerate() {
        let mut t = st.offset_us;
        while t < LOG_S * 1_000_000 {
            timed.push((t, k));
            t += st.period_us;
        }
    }
    timed.sort();
    let streams = streams();
    let mut rng = 0x9E37_79B9_7F4A_7C15u64;
    timed
        .iter()
        .enumerate()
        .map(|(seq, &(t_us, k))| {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            // 0-40 µs late: the 130 µs spacing keeps the order.
            let jitter_us = rng % 41;
            let t_ns = T0_NS + (t_us + jitter_us) * 1_000;
            let st = &streams[k];
            let mut bytes = [0u8; 8];
            bytes[..4].copy_from_slice(&(seq as u32).to_be_bytes());
            bytes[4..].copy_from_slice(&(rng as u32).to_le_bytes());
            // Short frames keep the low bytes of the sequence number.
            let payload = &bytes[4 - st.len.min(4)..4 - st.len.min(4) + st.len];
            data(st.id, payload).with_timestamp(t_ns)
        })
        .collect()
}

fn write_mcap(path: &Path, frames: &[Frame]) {
    let file = std::fs::File::create(path).expect("create the MCAP file");
    let mut meta = BTreeMap::new();
    meta.insert("source".to_string(), "vcan_replay_timing".to_string());
    let mut sink = McapSink::create(std::io::BufWriter::new(file), &meta).expect("start MCAP");
    for f in frames {
        sink.write_frame(LOG_BUS, &BusEvent::Frame(*f), f.t_rx_ns())
            .expect("write a frame");
    }
    sink.finish()
        .expect("finish MCAP")
        .flush()
        .expect("flush MCAP");
}

/// Runs `cangate ARGS`; a non-zero exit is a failure. Returns stdout and stderr.
fn cangate(args: &[&str]) -> (String, String) {
    let out = Command::new(CANGATE)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {CANGATE}: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        out.status.success(),
        "cangate {args:?} failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
    (stdout, stderr)
}

/// A player process: its output collected by threads, killed if the test ends first.
struct Player {
    child: Option<Child>,
    what: String,
    out: Option<std::thread::JoinHandle<String>>,
    err: Option<std::thread::JoinHandle<String>>,
}

impl Player {
    fn spawn(cmd: &mut Command) -> Player {
        let what = format!("{cmd:?}");
        let mut child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {what}: {e}"));
        let collect = |r: Box<dyn Read + Send>| {
            std::thread::spawn(move || {
                let mut s = String::new();
                let _ = BufReader::new(r).read_to_string(&mut s);
                s
            })
        };
        let out = child.stdout.take().map(|o| collect(Box::new(o)));
        let err = child.stderr.take().map(|e| collect(Box::new(e)));
        Player {
            child: Some(child),
            what,
            out,
            err,
        }
    }

    /// Waits (at most `within`) for the player to end by itself: status, stdout, stderr.
    fn wait(mut self, within: Duration) -> (std::process::ExitStatus, String, String) {
        let mut child = self.child.take().expect("a running player");
        let deadline = Instant::now() + within;
        let status = loop {
            if let Some(s) = child.try_wait().expect("wait for the player") {
                break s;
            }
            if Instant::now() >= deadline {
                let _ = child.kill();
                let _ = child.wait();
                panic!("{} did not end within {within:?}", self.what);
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let take = |h: Option<std::thread::JoinHandle<String>>| {
            h.map(|h| h.join().unwrap_or_default()).unwrap_or_default()
        };
        (status, take(self.out.take()), take(self.err.take()))
    }
}

impl Drop for Player {
    fn drop(&mut self) {
        if let Some(c) = self.child.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The listener's receive buffer. The kernel's default (`net.core.rmem_default`, 212 992
/// bytes) holds about 300 frames: when the host stops the emulator for a while, the player
/// catches up with a burst on the vCPU the listener needs, and the kernel drops what does not
/// fit (seen: 4164 of 22 480 frames lost with a loaded host).
const LISTENER_RCVBUF: u64 = 16 << 20;
const RMEM_DEFAULT: &str = "/proc/sys/net/core/rmem_default";

/// Opens the listener on vcan0 with a [`LISTENER_RCVBUF`] receive buffer: a new socket gets
/// `net.core.rmem_default`, which is raised for the open and put back at once (root only, as
/// the VM runs the tests; otherwise the kernel's default stays). Returns the bus and the
/// buffer size it got, if known.
fn open_listener() -> (SocketCanBus, Option<u64>) {
    let old = std::fs::read_to_string(RMEM_DEFAULT)
        .ok()
        .map(|o| o.trim().to_string());
    let raised = old.is_some() && std::fs::write(RMEM_DEFAULT, LISTENER_RCVBUF.to_string()).is_ok();
    let bus = open(IFACE, &opts());
    if let (true, Some(old)) = (raised, &old) {
        std::fs::write(RMEM_DEFAULT, old).expect("put net.core.rmem_default back");
    }
    let size = if raised {
        Some(LISTENER_RCVBUF)
    } else {
        old.and_then(|o| o.parse().ok())
    };
    (bus, size)
}

/// `/proc/net/softnet_stat`, one line per CPU, in hex: the frames its receive softirq took
/// off the CPU's queue (field 1), the frames dropped because that queue was full (field 2)
/// and the times the softirq stopped with frames left for later (field 3, time_squeeze).
/// Empty when the file cannot be read.
fn softnet() -> Vec<[u64; 3]> {
    let text = std::fs::read_to_string("/proc/net/softnet_stat").unwrap_or_default();
    text.lines()
        .filter_map(|l| {
            let f: Vec<u64> = l
                .split_whitespace()
                .map(|x| u64::from_str_radix(x, 16).unwrap_or(0))
                .collect();
            Some([*f.first()?, *f.get(1)?, *f.get(2)?])
        })
        .collect()
}

/// Where the kernel handled a player's frames: per CPU, the frames its receive queue passed
/// on between `before` and `after` (the player's only: nothing else sends meanwhile), the
/// frames it dropped and its time squeezes.
fn softnet_delta(before: &[[u64; 3]], after: &[[u64; 3]]) -> String {
    let per_cpu: Vec<String> = before
        .iter()
        .zip(after)
        .enumerate()
        .map(|(cpu, (b, a))| {
            format!(
                "cpu{cpu} {} frames ({} dropped, {} time squeezes)",
                a[0].wrapping_sub(b[0]),
                a[1].wrapping_sub(b[1]),
                a[2].wrapping_sub(b[2])
            )
        })
        .collect();
    if per_cpu.is_empty() {
        "unknown (no /proc/net/softnet_stat)".into()
    } else {
        per_cpu.join(", ")
    }
}

/// What [`capture`] saw.
struct Capture {
    /// The frames received, with kernel timestamps, in the order the listener read them.
    got: Vec<Frame>,
    /// Frames the listener read that were stamped before the player was started, so not
    /// sent by it (see [`capture`]).
    stale: Vec<Frame>,
    /// The player's stdout.
    stdout: String,
    /// The listener's receive buffer size, if known.
    rcvbuf: Option<u64>,
    /// Where the kernel handled the player's frames ([`softnet_delta`]).
    softnet: String,
}

/// The frames of `frames` that are not in `sent` (compared without timestamps).
fn not_sent(sent: &[Frame], frames: &[Frame]) -> Vec<Frame> {
    type Key = (CanId, Vec<u8>, bool, bool);
    let key = |f: &Frame| -> Key { (f.id(), f.data().to_vec(), f.is_fd(), f.is_remote()) };
    let mut known: Vec<Key> = sent.iter().map(key).collect();
    known.sort();
    frames
        .iter()
        .filter(|f| known.binary_search(&key(f)).is_err())
        .copied()
        .collect()
}

/// Plays with `cmd` while listening on vcan0 and returns what the listener read. Waits for
/// the player to exit successfully; more frames than `sent` holds is a failure. A frame
/// stamped before the player was started cannot be the player's: one still in a CPU's
/// receive queue when the listener opened reaches the listener too (docs/ARCHITECTURE.md,
/// "Replay"). Such frames are kept apart and reported, not counted.
async fn capture(cmd: &mut Command, sent: &[Frame]) -> Capture {
    let n = sent.len();
    let (mut rx, rcvbuf) = open_listener();
    let softnet_before = softnet();
    let t_spawn_ns = now_ns();
    let player = Player::spawn(cmd);
    let what = player.what.clone();
    let mut got = Vec::with_capacity(n);
    let mut stale = Vec::new();
    let mut extra = Vec::new();
    // The first frame may take a while under TCG (the player reads the whole file first).
    let mut within = Duration::from_secs(60);
    loop {
        let ev = match recv_within(&mut rx, within).await {
            Some(ev) => ev,
            None => break,
        };
        let f = match ev {
            BusEvent::Frame(f) => f,
            BusEvent::Error(e) => panic!("{what}: an error frame on {IFACE}: {e:?}"),
        };
        if f.t_rx_ns() < t_spawn_ns {
            stale.push(f);
        } else if got.len() < n {
            got.push(f);
        } else {
            extra.push(f);
        }
        // Once every frame is in, listen until the bus is quiet, for frames beyond them.
        within = if got.len() < n { WAIT } else { QUIET };
    }
    let softnet = softnet_delta(&softnet_before, &softnet());
    let (status, stdout, stderr) = player.wait(Duration::from_secs(60));
    assert!(
        status.success(),
        "{what} failed ({status}):\n{stdout}\n{stderr}"
    );
    if !extra.is_empty() {
        let all: Vec<Frame> = got.iter().chain(&extra).copied().collect();
        let foreign = not_sent(sent, &all);
        panic!(
            "{what}: {} frames more than the log's {n} (after it: {:?}); {} frames read are not \
             in the log: {:?} (the player was started at {t_spawn_ns} ns)",
            extra.len(),
            &extra[..extra.len().min(5)],
            foreign.len(),
            &foreign[..foreign.len().min(10)]
        );
    }
    Capture {
        got,
        stale,
        stdout,
        rcvbuf,
        softnet,
    }
}

/// One player's figures.
struct Timing {
    player: &'static str,
    sent: usize,
    got: usize,
    /// Frames the listener read at another position than their place in send order.
    displaced: usize,
    p50_us: f64,
    p99_us: f64,
    max_us: f64,
    /// The error's trend over the log, from start to end (see [`drift_us`]).
    drift_us: f64,
    /// Signed error of the last frame (end-of-log error, first frame aligned).
    last_us: f64,
    /// Median signed error (negative: the first frame left later than the rest).
    median_signed_us: f64,
    /// The same errors about their median instead of the first frame (the jitter, whatever
    /// the first frame's own lateness): p50, p99, max of |error_i − median|.
    jitter_p50_us: f64,
    jitter_p99_us: f64,
    jitter_max_us: f64,
}

/// Length of the windows whose median errors [`drift_us`] fits a line through.
const DRIFT_WINDOW_NS: i64 = 500_000_000;

/// The drift: the trend of the signed error over the log, as the error it adds from the
/// first frame to the last. Robustly, because a stall of the emulator delays every frame due
/// meanwhile: the Theil-Sen slope (the median of all pairwise slopes) through the median
/// errors of half-second windows, so a few spoiled windows do not move it. A player that
/// runs slow or fast, or whose lateness accumulates, has a steady slope.
fn drift_us(log_ns: &[i64], err_ns: &[i64]) -> f64 {
    let (Some(&first), Some(&last)) = (log_ns.first(), log_ns.last()) else {
        return 0.0;
    };
    let tagged: Vec<(i64, i64)> = log_ns
        .iter()
        .zip(err_ns)
        .map(|(t, e)| ((t - first) / DRIFT_WINDOW_NS, *e))
        .collect();
    // (window centre in s, median error in µs)
    let points: Vec<(f64, f64)> = tagged
        .chunk_by(|a, b| a.0 == b.0)
        .map(|w| {
            let mut e: Vec<i64> = w.iter().map(|x| x.1).collect();
            e.sort_unstable();
            let centre = (w[0].0 as f64 + 0.5) * DRIFT_WINDOW_NS as f64 / 1e9;
            (centre, e[e.len() / 2] as f64 / 1e3)
        })
        .collect();
    let mut slopes: Vec<f64> = Vec::new();
    for (i, a) in points.iter().enumerate() {
        for b in &points[i + 1..] {
            slopes.push((b.1 - a.1) / (b.0 - a.0));
        }
    }
    if slopes.is_empty() {
        return 0.0;
    }
    slopes.sort_by(f64::total_cmp);
    slopes[slopes.len() / 2] * (last - first) as f64 / 1e9
}

/// Where the kernel stamps a vcan frame for its receivers: `1` (the default) when the sender
/// queues it, inside its `write()`; `0` when a receive softirq takes it off that queue.
const TSTAMP_PREQUEUE: &str = "/proc/sys/net/core/netdev_tstamp_prequeue";

/// `got`, as read by the listener, put in the order the player sent it: by the kernel's
/// timestamps (a stable sort), which are taken when the sender queues each frame (see
/// [`TSTAMP_PREQUEUE`]) and so follow its `write()` calls. Returns, for each place in that
/// order, the index at which the listener read the frame.
fn send_order(got: &[Frame]) -> Vec<usize> {
    let prequeue = std::fs::read_to_string(TSTAMP_PREQUEUE)
        .unwrap_or_else(|e| panic!("read {TSTAMP_PREQUEUE}: {e}"));
    assert_eq!(
        prequeue.trim(),
        "1",
        "{TSTAMP_PREQUEUE}: the kernel stamps frames when it delivers them, so the stamps do \
         not tell the order the player sent them in"
    );
    let mut order: Vec<usize> = (0..got.len()).collect();
    order.sort_by_key(|&i| got[i].t_rx_ns());
    order
}

/// Checks that `got` is `sent` (every frame, in the order the player sent them, with its
/// payload; see [`send_order`]) and measures the timing error of each received frame
/// against the recorded schedule.
fn timing(player: &'static str, sent: &[Frame], got: &[Frame]) -> Timing {
    let order = send_order(got);
    let displaced = order.iter().enumerate().filter(|(k, i)| k != *i).count();
    let got: Vec<Frame> = order.iter().map(|&i| got[i]).collect();
    let got = &got[..];
    let first_diff = (0..sent.len().min(got.len())).find(|&i| wire(&got[i]) != wire(&sent[i]));
    assert_eq!(
        got.len(),
        sent.len(),
        "{player}: received {} of {} frames; the first difference is at frame {:?} (a loss \
         with the player exiting 0 is a drop at the listener's socket or in the kernel)",
        got.len(),
        sent.len(),
        first_diff.unwrap_or(got.len())
    );
    if let Some(i) = first_diff {
        panic!(
            "{player}: frame {i} in send order (by kernel timestamp) differs: sent {}, \
             received {} (read as frame {} of {}; {displaced} frames read out of send order)",
            wire(&sent[i]),
            wire(&got[i]),
            order[i],
            got.len()
        );
    }
    let (rx0, log0) = (got[0].t_rx_ns() as i64, sent[0].t_rx_ns() as i64);
    let err: Vec<i64> = sent
        .iter()
        .zip(got)
        .map(|(s, g)| (g.t_rx_ns() as i64 - rx0) - (s.t_rx_ns() as i64 - log0))
        .collect();
    let sorted_abs = |off: i64| -> Vec<u64> {
        let mut v: Vec<u64> = err.iter().map(|e| (e - off).unsigned_abs()).collect();
        v.sort_unstable();
        v
    };
    let abs = sorted_abs(0);
    let median_ns = {
        let mut v = err.clone();
        v.sort_unstable();
        v[v.len() / 2]
    };
    let jitter = sorted_abs(median_ns);
    let log_ns: Vec<i64> = sent.iter().map(|f| f.t_rx_ns() as i64).collect();
    Timing {
        player,
        sent: sent.len(),
        got: got.len(),
        displaced,
        p50_us: quantile(&abs, 0.50) as f64 / 1e3,
        p99_us: quantile(&abs, 0.99) as f64 / 1e3,
        max_us: abs.last().copied().unwrap_or(0) as f64 / 1e3,
        drift_us: drift_us(&log_ns, &err),
        last_us: err.last().copied().unwrap_or(0) as f64 / 1e3,
        median_signed_us: median_ns as f64 / 1e3,
        jitter_p50_us: quantile(&jitter, 0.50) as f64 / 1e3,
        jitter_p99_us: quantile(&jitter, 0.99) as f64 / 1e3,
        jitter_max_us: jitter.last().copied().unwrap_or(0) as f64 / 1e3,
    }
}

/// The warm-up's frames.
const WARM_UP_FRAMES: u32 = 256;

/// Sends a few frames on vcan0 before either player does. Under TCG the kernel's send path
/// is translated the first time it runs, and that cost the first player's first frame
/// milliseconds: cangate played first, and its first frame left 2.7-11 ms after the rest,
/// canplayer's 1.0-1.6 ms (with this warm-up: 0.5-5 ms and 0.4-1.2 ms). The frames are read
/// back, so that none of them is still in a CPU's receive queue when the capture's listener
/// opens (docs/ARCHITECTURE.md, "Replay").
async fn warm_up_send_path() {
    let (mut rx, _) = open_listener();
    let tx = open(IFACE, &opts());
    for i in 0..WARM_UP_FRAMES {
        tx.try_send(&data(sid(0x7F0), &i.to_le_bytes()))
            .expect("warm-up send");
    }
    for back in 0..WARM_UP_FRAMES {
        match recv_within(&mut rx, WAIT).await {
            Some(BusEvent::Frame(f)) if f.id() == sid(0x7F0) => {}
            other => panic!("warm-up: {back} of {WARM_UP_FRAMES} frames came back, then {other:?}"),
        }
    }
}

fn can_utils_version() -> String {
    Command::new("dpkg-query")
        .args(["-W", "-f=${Version}", "can-utils"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
        .unwrap_or_else(|| "unknown".into())
}

fn ratio(a: f64, b: f64) -> String {
    if b > 0.0 {
        format!("{:.1}x", a / b)
    } else {
        "-".into()
    }
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_replay_timing_vs_canplayer() {
    let _g = serial().await;
    let sent = generate();
    let n = sent.len();
    assert_eq!(
        n as u64,
        LOG_S * 2_810,
        "the traffic the doc comment describes"
    );
    let mcap = TempFile(temp_path("timing.mcap"));
    let log = TempFile(temp_path("timing.log"));
    write_mcap(&mcap.0, &sent);

    // The candump export canplayer reads: candump's own format, 6 decimals, bus as recorded.
    cangate(&["convert", path_str(&mcap.0), path_str(&log.0)]);
    let text = std::fs::read_to_string(&log.0).expect("read the export");
    let exported = read_log(&text);
    assert_eq!(exported.len(), n, "convert exported every frame");
    for ((iface, f, t), want) in exported.iter().zip(&sent) {
        assert_eq!(
            (iface.as_str(), *f, t.as_ns()),
            (LOG_BUS, wire(want), want.t_rx_ns())
        );
        assert_eq!(t.frac_digits, 6, "canplayer needs 6 decimals: {t}");
    }

    warm_up_send_path().await;
    let ours = capture(
        Command::new(CANGATE).args(["replay", path_str(&mcap.0), "--bus", IFACE]),
        &sent,
    )
    .await;
    let ours_stdout = &ours.stdout;
    assert!(
        ours_stdout.contains(&format!("replayed {n} frames")),
        "{ours_stdout}"
    );
    let map = format!("{IFACE}={LOG_BUS}");
    let theirs = capture(
        Command::new("canplayer").args(["-I", path_str(&log.0), &map]),
        &sent,
    )
    .await;
    let rcvbuf = ours.rcvbuf;
    for (who, c) in [("cangate replay", &ours), ("canplayer", &theirs)] {
        println!("{who}: the kernel handled its frames on {}", c.softnet);
        if !c.stale.is_empty() {
            println!(
                "{who}: {} frames sent before it started reached the listener (not counted): {:?}",
                c.stale.len(),
                &c.stale[..c.stale.len().min(5)]
            );
        }
    }

    let t_ours = timing("cangate replay (MCAP)", &sent, &ours.got);
    let t_theirs = timing("canplayer (candump export)", &sent, &theirs.got);

    println!();
    println!(
        "replay timing on {IFACE}: {LOG_S} s log, {n} frames ({} frames/s), kernel rx timestamps; \
         canplayer from can-utils {}; listener receive buffer {}",
        n as u64 / LOG_S,
        can_utils_version(),
        rcvbuf.map_or("unknown".to_string(), |b| format!("{b} bytes"))
    );
    println!(
        "{:<28} {:>13} {:>9} | first frame aligned: {:>8} {:>8} {:>8} {:>9} {:>9} | about the median: {:>7} {:>8} {:>8} {:>8}",
        "player",
        "frames rx/tx",
        "reordered",
        "p50 µs",
        "p99 µs",
        "max µs",
        "drift µs",
        "last µs",
        "median",
        "p50 µs",
        "p99 µs",
        "max µs"
    );
    for t in [&t_ours, &t_theirs] {
        println!(
            "{:<28} {:>13} {:>9} |                      {:>8.1} {:>8.1} {:>8.1} {:>+9.1} {:>+9.1} |                   {:>+7.1} {:>8.1} {:>8.1} {:>8.1}",
            t.player,
            format!("{}/{}", t.got, t.sent),
            t.displaced,
            t.p50_us,
            t.p99_us,
            t.max_us,
            t.drift_us,
            t.last_us,
            t.median_signed_us,
            t.jitter_p50_us,
            t.jitter_p99_us,
            t.jitter_max_us
        );
    }
    println!(
        "canplayer / cangate: first frame aligned p50 {}, p99 {}, max {}; about the median p50 {}, p99 {}, max {}",
        ratio(t_theirs.p50_us, t_ours.p50_us),
        ratio(t_theirs.p99_us, t_ours.p99_us),
        ratio(t_theirs.max_us, t_ours.max_us),
        ratio(t_theirs.jitter_p50_us, t_ours.jitter_p50_us),
        ratio(t_theirs.jitter_p99_us, t_ours.jitter_p99_us),
        ratio(t_theirs.jitter_max_us, t_ours.jitter_max_us)
    );
    for line in ours_stdout.lines() {
        println!("cangate replay's own report: {line}");
    }
    println!(
        "(reordered: frames the listener read at another place than their place in send order, \
         by kernel timestamp; errors are |(t_rx_i - t_rx_0) - (t_log_i - t_log_0)|; drift: the error's trend from \
         the first frame to the last (Theil-Sen through half-second medians); last: the last frame's signed error; median: the signed \
         median, negative when the first frame was later than the rest)"
    );

    assert!(
        t_ours.p99_us <= CANGATE_P99_BOUND_US,
        "cangate replay p99 {:.1} µs > {CANGATE_P99_BOUND_US} µs",
        t_ours.p99_us
    );
    assert!(
        t_ours.drift_us.abs() <= CANGATE_DRIFT_BOUND_US,
        "cangate replay drift {:+.1} µs beyond ±{CANGATE_DRIFT_BOUND_US} µs",
        t_ours.drift_us
    );
}

/// A recording's timestamps are ns: `cangate record` stores the kernel's receive times
/// (SO_TIMESTAMPNS) and `cangate run --record` the wall clock. canplayer refuses any log line
/// whose timestamp has other than 6 decimals ("timestamp format in logfile requires 6 decimal
/// places", can-utils 2020.11 and later) and stops there, so the export must cut them to the µs.
#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_canplayer_plays_convert_export_of_ns_recording() {
    let _g = serial().await;
    let sent: Vec<Frame> = (0..50u32)
        .map(|i| {
            data(sid(0x300 + i), &i.to_be_bytes())
                .with_timestamp(T0_NS + u64::from(i) * 1_000_317 + 123)
        })
        .collect();
    let mcap = TempFile(temp_path("ns.mcap"));
    let log = TempFile(temp_path("ns.log"));
    write_mcap(&mcap.0, &sent);
    cangate(&["convert", path_str(&mcap.0), path_str(&log.0)]);
    let text = std::fs::read_to_string(&log.0).expect("read the export");
    let map = format!("{IFACE}={LOG_BUS}");
    let got = capture(
        Command::new("canplayer").args(["-I", path_str(&log.0), &map]),
        &sent,
    )
    .await
    .got;
    let got: Vec<Frame> = send_order(&got).iter().map(|&i| wire(&got[i])).collect();
    let want: Vec<Frame> = sent.iter().map(wire).collect();
    assert_eq!(got, want, "canplayer played our export:\n{text}");
    // The times are the recording's, cut to the µs (as the kernel's SO_TIMESTAMP cuts them).
    let times: Vec<(u8, u64)> = read_log(&text)
        .iter()
        .map(|(_, _, t)| (t.frac_digits, t.as_ns()))
        .collect();
    let want_times: Vec<(u8, u64)> = sent
        .iter()
        .map(|f| (6, f.t_rx_ns() / 1000 * 1000))
        .collect();
    assert_eq!(times, want_times, "{text}");
}
