//! Drive profiles over real SocketCAN: the gateway (`cangate run`) and the simulated robot
//! (`cangate sim`) as two processes on one interface, speaking a real motor's protocol, with
//! candump as the witness of every frame between them. (A submodule of `vcan`: its helpers,
//! its lock.)
//!
//! - The Damiao pair on vcan1 (CAN FD): the run completes with no stop, and the capture shows
//!   each motor's start-up exactly as docs/drives.md says: the TIMEOUT and CTRL_MODE writes and
//!   the PMAX/VMAX/TMAX reads on 0x7FF, polls while disabled, then `FF … FC` before the first
//!   MIT command, the motor's status nibble 1 after it, and `FF … FD` after the last command.
//! - `kill -9` of the gateway leaves the motors to their watchdog: asked afterwards (with
//!   polls, which do not feed it), each answers with status 0xD, communication lost.
//!
//! The configs run at a rate an emulated CPU keeps up with
//! (tests/fixtures/profiles/damiao-two-link-vcan.toml says what differs and why); the gateway
//! holds position for 8 s (`--duration`).

use std::path::{Path, PathBuf};
use std::process::ExitStatus;

use super::*;

#[path = "vcan_drives.rs"]
mod drives;

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");
/// How long one gateway run may take in all.
const RUN_LIMIT: Duration = Duration::from_secs(60);

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// A config written to the temp directory (the VM shares the checkout read-only), its
/// relative paths made absolute; removed on drop.
struct TempConfig(PathBuf);

impl TempConfig {
    /// `src` with each `(from, to)` made (each `from` must occur).
    fn new(src: &str, edits: &[(&str, &str)]) -> TempConfig {
        let src = repo(src);
        let mut text = std::fs::read_to_string(&src).expect("config");
        for (from, to) in edits {
            assert!(text.contains(from), "{} has no `{from}`", src.display());
            text = text.replace(from, to);
        }
        let dir = src.parent().expect("a directory").display().to_string();
        text = text.replace("\"../", &format!("\"{dir}/../"));
        let name = format!(
            "cangate-vcan-{}-{}",
            std::process::id(),
            src.file_name().and_then(|n| n.to_str()).unwrap_or("config")
        );
        let path = std::env::temp_dir().join(name);
        std::fs::write(&path, text).expect("write the config");
        TempConfig(path)
    }
}

impl Drop for TempConfig {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// The Damiao pair on vcan1, gentle enough for an emulated CPU (the fixture says how).
fn damiao() -> TempConfig {
    TempConfig::new("tests/fixtures/profiles/damiao-two-link-vcan.toml", &[])
}

/// `cangate run` on `cfg` for `secs` s, first on the bus; once it listens, `cangate sim` on it.
fn start_pair(cfg: &Path, iface: &str, secs: u32) -> (Background, Background) {
    let mut gw = Command::new(CANGATE);
    gw.arg("run")
        .arg("--config")
        .arg(cfg)
        .args(["--duration", &secs.to_string(), "--no-record"]);
    let gw = listening(iface, &mut gw);
    let mut sim = Command::new(CANGATE);
    sim.arg("sim").arg("--config").arg(cfg);
    let sim = listening(iface, &mut sim);
    (gw, sim)
}

/// Starts `cmd` and waits until it has a socket on `iface`; a process that ends first fails
/// the test with its output.
fn listening(iface: &str, cmd: &mut Command) -> Background {
    let before = raw_listeners(iface);
    let mut p = Background::spawn(cmd);
    let deadline = Instant::now() + Duration::from_secs(20);
    while raw_listeners(iface) <= before {
        if !p.is_running() {
            let (st, out, err) = p.wait(WAIT);
            panic!("{cmd:?} ended ({st}) before listening on {iface}:\n{out}\n{err}");
        }
        assert!(Instant::now() < deadline, "{cmd:?}: no listener on {iface}");
        std::thread::sleep(Duration::from_millis(10));
    }
    p
}

fn is_special(f: &Frame, code: u8) -> bool {
    f.data() == [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, code]
}

fn first(seen: &[Frame], pred: impl Fn(&Frame) -> bool) -> Option<usize> {
    seen.iter().position(pred)
}

fn last(seen: &[Frame], pred: impl Fn(&Frame) -> bool) -> Option<usize> {
    seen.iter().rposition(pred)
}

/// What the capture shows of motor `id` (send ID `id`, master ID `id + 0x10`).
fn check_motor_sequence(seen: &[Frame], id: u8) {
    let cmd = CanId::Standard(u16::from(id));
    let master = CanId::Standard(u16::from(id) + 0x10);
    let param = CanId::Standard(0x7FF);
    let to_param = |op: u8, rid: u8| {
        move |f: &Frame| f.id() == param && f.data().len() == 8 && f.data()[..4] == [id, 0, op, rid]
    };
    // TIMEOUT = 3000 ms / 50 µs = 60000 = 0xEA60; CTRL_MODE = 1 (MIT).
    let timeout = first(seen, |f| {
        f.id() == param && f.data() == [id, 0, 0x55, 0x09, 0x60, 0xEA, 0, 0]
    })
    .unwrap_or_else(|| panic!("motor {id}: no TIMEOUT write"));
    let mode = first(seen, |f| {
        f.id() == param && f.data() == [id, 0, 0x55, 0x0A, 1, 0, 0, 0]
    })
    .unwrap_or_else(|| panic!("motor {id}: no CTRL_MODE write"));
    for rid in [0x15, 0x16, 0x17] {
        assert!(
            first(seen, to_param(0x33, rid)).is_some(),
            "motor {id}: RID {rid:#x} never read"
        );
    }
    let ack = first(seen, |f| {
        f.id() == master && f.data() == [id, 0, 0x55, 0x09, 0x60, 0xEA, 0, 0]
    })
    .unwrap_or_else(|| panic!("motor {id}: the TIMEOUT write was not acknowledged"));
    let poll = first(seen, to_param(0xCC, 0)).unwrap_or_else(|| panic!("motor {id}: no poll"));
    let enable = first(seen, |f| f.id() == cmd && is_special(f, 0xFC))
        .unwrap_or_else(|| panic!("motor {id}: never enabled"));
    let is_mit = |f: &Frame| f.id() == cmd && f.data().len() == 8 && f.data()[..7] != [0xFF; 7];
    let first_cmd = first(seen, is_mit).unwrap_or_else(|| panic!("motor {id}: no command"));
    let last_cmd = last(seen, is_mit).expect("a command");
    let enabled = first(seen, |f| f.id() == master && f.data()[0] == 0x10 | id)
        .unwrap_or_else(|| panic!("motor {id}: never reported status 1"));
    let disable = last(seen, |f| f.id() == cmd && is_special(f, 0xFD))
        .unwrap_or_else(|| panic!("motor {id}: never disabled"));
    assert!(
        timeout < ack && mode < enable && ack < enable && poll < enable,
        "motor {id}: enabled before its configuration was answered \
         (timeout {timeout}, ack {ack}, mode {mode}, poll {poll}, enable {enable})"
    );
    assert!(
        enable < enabled && enabled < last_cmd,
        "motor {id}: status 1 out of order"
    );
    // Commands hold position while enabling; the first may precede the enable frame's answer,
    // never the configuration.
    assert!(ack < first_cmd, "motor {id}: commanded before configured");
    assert!(
        last_cmd < disable,
        "motor {id}: a command after the last disable"
    );
}

/// Frames per ID, and the first and last 30 frames: what the capture shows, for a failure.
fn summary(seen: &[Frame]) -> String {
    let mut ids: std::collections::BTreeMap<u32, usize> = std::collections::BTreeMap::new();
    for f in seen {
        *ids.entry(f.id().raw()).or_default() += 1;
    }
    let head: Vec<String> = seen.iter().take(30).map(|f| format!("{f:?}")).collect();
    let tail: Vec<String> = seen
        .iter()
        .rev()
        .take(30)
        .map(|f| format!("{f:?}"))
        .collect();
    format!(
        "{} frames, per ID {ids:x?}\nfirst:\n{}\nlast:\n{}",
        seen.len(),
        head.join("\n"),
        tail.join("\n")
    )
}

async fn capture_pair(
    cfg: &TempConfig,
    iface: &str,
    secs: u32,
) -> (ExitStatus, String, Vec<Frame>) {
    let cap = Candump::start(&["-d", "-r", "8388608", iface]).await;
    let (gw, sim) = start_pair(&cfg.0, iface, secs);
    let (status, out, err) = gw.wait(RUN_LIMIT);
    let (st, o, e) = sim.terminate(Duration::from_secs(20));
    let sim_out = format!("the simulated robot ({st}):\n{o}\n{e}");
    let text = cap.finish().await;
    assert!(!text.contains("DROPCOUNT"), "candump lost frames:\n{text}");
    let seen = read_log(&text).into_iter().map(|(_, f, _)| f).collect();
    (status, format!("{out}\n{err}\n{sim_out}"), seen)
}

/// A two-process run of `cfg` on `iface` for `secs` s that must end with no stop: candump's
/// capture.
async fn run_checked(cfg: &TempConfig, iface: &str, secs: u32) -> Vec<Frame> {
    let (status, out, seen) = capture_pair(cfg, iface, secs).await;
    assert!(
        status.success(),
        "the run failed ({status}):\n{out}\n{}",
        summary(&seen)
    );
    assert!(out.contains("no stops"), "{out}\n{}", summary(&seen));
    seen
}

/// `config/examples/openarm.toml` made gentle for qemu TCG (damiao-two-link-vcan.toml says
/// why each differs): vcan1, real-time off, 50 Hz, 3 s motor watchdogs, streams stale after
/// 2 s, 25 late ticks or a 2 s stall for an overrun stop, physics at 1 kHz; and at 50 Hz the
/// example's gains (kp 400 1/s², kd 40 1/s: phase margin below 0, `cangate check` says) give
/// way to the damiao fixture's: the position loop closed in the motors, low gateway gains.
fn openarm() -> TempConfig {
    let eight = |x: &str| format!("[{}]", [x; 8].join(", "));
    let gains_from = format!("kp_1_s2 = {}\nkd_1_s = {}", eight("400.0"), eight("40.0"));
    let gains_to = format!(
        "kp_1_s2 = {}\nkd_1_s = {}\n\
         drive_kp_nm_rad = [40.0, 40.0, 20.0, 20.0, 5.0, 5.0, 5.0, 2.0]\n\
         drive_kd_nm_s_rad = [4.0, 4.0, 2.0, 2.0, 0.5, 0.5, 0.5, 0.2]",
        eight("25.0"),
        eight("10.0")
    );
    TempConfig::new(
        "config/examples/openarm.toml",
        &[
            ("interface = \"can0\"", "interface = \"vcan1\""),
            (
                "control_rate_hz = 500.0",
                "control_rate_hz = 50.0\n\n[gateway.realtime]\nenabled = false",
            ),
            ("watchdog_ms = 50.0", "watchdog_ms = 3000.0"),
            (gains_from.as_str(), gains_to.as_str()),
            (
                "healthy_interval_ms = 500.0",
                "healthy_interval_ms = 500.0\nfreshness_factor = 3.0\n\
                 freshness_floor_ms = 2000.0\nfreshness_ceiling_ms = 4000.0",
            ),
            (
                "[sim]",
                "[safety.supervisor]\noverrun_count = 25\noverrun_tolerance_ms = 2000.0\n\n[sim]",
            ),
            ("physics_hz = 4000.0", "physics_hz = 1000.0"),
        ],
    )
}

/// Not in the vcan tier (its name lacks `vcan_`): under qemu TCG, `cangate sim`'s URDF physics
/// of the eight joints does not keep real time at 1 kHz (iterations of 4-7 s, 1000-1700
/// physics steps in a 9 s run), so the run never starts. Where the CPU keeps up (a host with
/// vcan, KVM): `tests/vm/run openarm_example`.
#[tokio::test]
#[ignore = "needs vcan1 and a CPU that keeps the simulated OpenArm in time: tests/vm/run openarm_example"]
async fn openarm_example_runs_and_candump_shows_each_motor_sequence() {
    let _g = serial().await;
    let cfg = openarm();
    // The demo takes 6 s after the enable.
    let seen = run_checked(&cfg, "vcan1", 9).await;
    assert!(
        seen.iter().all(|f| f.is_fd() && f.brs()),
        "a frame without FD and bit-rate switch on the FD bus"
    );
    for id in 1..=8 {
        check_motor_sequence(&seen, id);
    }
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_profiles_damiao_pair_runs_and_candump_shows_each_sequence() {
    let _g = serial().await;
    let cfg = damiao();
    let seen = run_checked(&cfg, "vcan1", 8).await;
    assert!(
        seen.iter().all(|f| f.is_fd()),
        "a classic frame on the FD bus"
    );
    for id in [1, 2] {
        check_motor_sequence(&seen, id);
    }
    drives::check_damiao_frames(&seen, 1, 40.0, 4.0);
    drives::check_damiao_frames(&seen, 2, 20.0, 2.0);
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_profiles_damiao_watchdog_disables_the_motors_of_a_killed_gateway() {
    let _g = serial().await;
    let cfg = damiao();
    let mut bus = open("vcan1", &SocketCanOptions { fd: true, ..opts() });
    let (mut gw, sim) = start_pair(&cfg.0, "vcan1", 8);
    // Wait until motor 1 reports status 1 (enabled), then kill the gateway.
    let end = Instant::now() + Duration::from_secs(30);
    loop {
        if Instant::now() > end {
            let (st, out, err) = gw.terminate(WAIT);
            panic!("motor 1 never reported enabled; the gateway ({st}):\n{out}\n{err}");
        }
        if let Ok(Ok(BusEvent::Frame(f))) = tokio::time::timeout(WAIT, bus.recv()).await
            && f.id() == CanId::Standard(0x011)
            && f.data().first() == Some(&0x11)
        {
            break;
        }
    }
    gw.kill_hard();
    // The motors' watchdog is 3 s; the exact timing is the scripted exchange's to check
    // (devices::profile::damiao). Here: every motor ends in "communication lost", asked with
    // polls (which do not feed the watchdog) until it says so, within 20 s of emulated time.
    for id in [1u8, 2] {
        let master = CanId::Standard(0x10 + u16::from(id));
        let end = Instant::now() + Duration::from_secs(20);
        let mut last = None;
        while Instant::now() < end && last != Some(0xD) {
            tokio::time::sleep(Duration::from_millis(500)).await;
            // What the socket holds is old (it has listened all along): read it away first.
            while let Ok(Ok(_)) = tokio::time::timeout(Duration::from_millis(50), bus.recv()).await
            {
            }
            let poll = fd(sid(0x7FF), &[id, 0, 0xCC, 0, 0, 0, 0, 0], true, false);
            bus.send(&poll).await.expect("send a poll");
            let t_end = Instant::now() + WAIT;
            while let Some(left) = t_end.checked_duration_since(Instant::now()) {
                match tokio::time::timeout(left, bus.recv()).await {
                    Ok(Ok(BusEvent::Frame(f))) if f.id() == master => {
                        assert_eq!(f.data()[0] & 0x0F, id, "motor {id}'s ID nibble");
                        last = Some(f.data()[0] >> 4);
                        break;
                    }
                    Ok(Ok(_)) => {}
                    other => panic!("motor {id} did not answer the poll: {other:?}"),
                }
            }
        }
        assert_eq!(
            last,
            Some(0xD),
            "motor {id}: status {last:?}, not 0xD (communication lost)"
        );
    }
    let mut sim = sim;
    sim.kill_hard();
}
