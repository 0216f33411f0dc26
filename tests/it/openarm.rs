//! `config/examples/openarm.toml`, Enactic's OpenArm v1.0 (7 joints and the gripper on eight
//! Damiao motors, one CAN FD bus, the URDF from Enactic's xacro): `check` passes within the
//! 70 % bus budget with the loop margins kept, the demo runs on the simulated Damiao drives
//! with no stop, a drive fault stops naming the Damiao drive and its fault, and `run` without
//! `--sim` is refused cleanly when can0 does not exist.

use std::path::{Path, PathBuf};
use std::process::Command;

use super::profiles::first_stop;
use cangate::config::check::check;
use cangate::config::{self, Loaded};
use cangate::gateway::Phase;
use cangate::harness::lockstep::Lockstep;

const CONFIG: &str = "config/examples/openarm.toml";

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

fn load() -> Loaded {
    config::load(&repo(CONFIG)).expect("openarm.toml")
}

#[test]
fn check_passes_within_the_bus_budget_with_the_margins_kept() {
    let loaded = load();
    let r = check(&loaded);
    assert!(r.ok(), "{:?}", r.problems);
    assert_eq!(r.loads.len(), 1);
    let bus = &r.loads[0];
    // Eight motors, each a command and a reply per cycle at 500 Hz: 16 FD frames of 8 bytes.
    assert_eq!(bus.items.len(), 16);
    for (k, item) in bus.items.iter().enumerate() {
        let id = k / 2 + 1;
        let model = [
            "DM8009", "DM8009", "DM4340", "DM4340", "DM4310", "DM4310", "DM4310",
        ]
        .get(k / 2)
        .copied()
        .unwrap_or("DM4310");
        let what = if k % 2 == 0 { "command" } else { "reply" };
        assert_eq!(
            item.message,
            format!("damiao {model} id 0x{id:02x} {what}"),
            "{:?}",
            bus.items
        );
        assert!((item.frames_per_s - 500.0).abs() < 1e-9);
    }
    // The FD frame of 8 bytes with bit-rate switch, worst-case stuffing: 44.6 % for 8000/s.
    assert!(bus.load > 0.40 && bus.load <= 0.70, "{}", bus.load);
    // At 1 kHz (the digest's 77-89 %) and at 800 Hz it does not fit.
    for rate in ["1000.0", "800.0"] {
        let text = std::fs::read_to_string(repo(CONFIG))
            .expect("read")
            .replace(
                "control_rate_hz = 500.0",
                &format!("control_rate_hz = {rate}"),
            );
        let r = check(&config::parse(&text, &repo(CONFIG)).expect("config"));
        let all: Vec<String> = r.problems.iter().map(ToString::to_string).collect();
        assert!(
            all.iter().any(|p| p.contains("above the 70 % budget")),
            "{rate} Hz: {all:?}"
        );
    }
    let cfg = config::validate(&loaded).expect("valid");
    use cangate::app::check::{MIN_PHASE_MARGIN_DEG, loop_margins};
    let m = loop_margins(&loaded, &cfg).expect("margins");
    assert_eq!(m.len(), 8);
    for j in &m {
        let w = j.worst_deg().expect("a loop");
        assert!(w >= MIN_PHASE_MARGIN_DEG, "{j:?}");
    }
}

#[test]
fn the_demo_runs_on_the_simulated_damiao_drives_with_no_stop() {
    let cfg = load();
    let mut b = Lockstep::new(&cfg, 5, &[]).expect("lockstep");
    assert!(b.run_until_running(3.0), "the drives never enabled");
    b.run(8.0);
    assert_eq!(b.gw().phase(), Phase::Done);
    assert!(
        b.gw().supervisor().stops().is_empty(),
        "{:?}",
        b.gw().supervisor().stops()
    );
    let m = b.gw().metrics();
    // 6 s of demo at 500 Hz.
    assert!(m.tracking_n >= 2900, "{}", m.tracking_n);
    for (j, e) in m.tracking_max.iter().take(8).enumerate() {
        eprintln!("joint {j}: max tracking error {e:.2e} rad");
        assert!(*e < 0.01, "joint {j}: {e}");
    }
}

#[test]
fn an_over_current_on_joint3_stops_naming_the_damiao_drive() {
    let t = first_stop(&load(), 5, &["drivefault:joint3:OverCurrent@2"], 3.0);
    assert!(t.starts_with("drive_fault: openarm_joint3: "), "{t}");
    assert!(t.contains("damiao DM4340 id 0x03"), "{t}");
    assert!(t.contains("\"over-current\" (code 0xa)"), "{t}");
    // The gripper's drive, the eighth.
    let t = first_stop(&load(), 5, &["drivefault:joint8:OverCurrent@2"], 3.0);
    assert!(t.contains("damiao DM4310 id 0x08"), "{t}");
}

#[test]
fn a_push_on_the_hand_is_a_collision_seen_in_the_motors_torque() {
    // No joint torque sensors on OpenArm: the momentum observer integrates the torque each
    // Damiao motor reports. 15 N on the hand, about half a metre out, is over the
    // shoulder's 8 N·m threshold.
    // The light wrist is accelerated past its acceleration limit first (a stop too): the
    // limits are raised here, since the collision is under test.
    let text = std::fs::read_to_string(repo(CONFIG)).expect("openarm.toml");
    let text = text.replace("acceleration_rad_s2 = 30.0", "acceleration_rad_s2 = 3000.0");
    let cfg = config::parse(&text, &repo(CONFIG)).expect("config");
    let t = first_stop(&cfg, 5, &["contact:15@2"], 3.0);
    assert!(t.starts_with("collision: "), "{t}");
}

/// Without `--sim` the config needs its can0: absent, `run` is refused before anything is
/// sent, naming the bus and the interface.
#[test]
fn run_without_can0_is_refused_naming_the_interface() {
    let present = Path::new("/sys/class/net/can0").exists();
    if present {
        eprintln!("can0 exists here: not run");
        return;
    }
    let out = Command::new(env!("CARGO_BIN_EXE_cangate"))
        .args(["run", "--config", CONFIG, "--no-record"])
        .current_dir(repo("."))
        .output()
        .expect("cangate runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    // A kernel with SocketCAN names the missing interface; one without says so.
    assert!(
        err.contains("bus arm: ")
            && (err.contains("no CAN interface named 'can0'")
                || err.contains("no SocketCAN support")),
        "{err}"
    );
}
