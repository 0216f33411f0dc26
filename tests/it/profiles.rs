//! Drive profiles in the product: a config of Damiao motors (no DBC, no encoders) passes
//! `check` with its frames in the bus load, runs its demo on the simulated robot's Damiao
//! drives, stops on a drive fault naming the vendor's fault, stops when a drive's answers stop,
//! and refuses to enable a motor whose ranges differ from the config's; bad profile settings
//! are refused naming the key.

use std::path::{Path, PathBuf};

use cangate::config::check::check;
use cangate::config::{self, Loaded};
use cangate::devices::DriveFaultCode;
use cangate::gateway::Phase;
use cangate::gateway::describe::{Names, describe};
use cangate::harness::lockstep::Lockstep;
use cangate::sim::SimDriveState;

const FIXTURE: &str = "tests/fixtures/profiles/damiao-two-link.toml";

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// The fixture with `edits` made to its text (each `from` must occur once at least).
fn edited(edits: &[(&str, &str)]) -> Loaded {
    let mut text = std::fs::read_to_string(repo(FIXTURE)).expect("fixture");
    for (from, to) in edits {
        assert!(text.contains(from), "the fixture has no `{from}`");
        text = text.replacen(from, to, 1);
    }
    config::parse(&text, &repo(FIXTURE)).expect("config")
}

/// The first stop's text of a lockstep run of `cfg` (noise seed `seed`) with `faults`, after
/// `secs` (also for tests/it/openarm.rs).
pub(crate) fn first_stop(cfg: &Loaded, seed: u64, faults: &[&str], secs: f64) -> String {
    let mut b = Lockstep::new(cfg, seed, faults).expect("lockstep");
    b.run(secs);
    let joints: Vec<String> = cfg.file.joints.iter().map(|j| j.name.clone()).collect();
    let buses: Vec<String> = cfg.file.buses.iter().map(|b| b.name.clone()).collect();
    let stop = *b.gw().supervisor().stops().first().expect("a stop");
    let names = Names {
        dev: b.gw().devices(),
        joints: &joints,
        buses: &buses,
    };
    describe(&stop.cause, &names).text
}

#[test]
fn check_passes_and_counts_the_profile_frames_in_the_bus_load() {
    let r = check(&edited(&[]));
    assert!(r.ok(), "{:?}", r.problems);
    let bus = &r.loads[0];
    let names: Vec<&str> = bus.items.iter().map(|i| i.message.as_str()).collect();
    for want in [
        "damiao DM8009 id 0x01 command",
        "damiao DM8009 id 0x01 reply",
        "damiao DM8009 id 0x02 command",
        "damiao DM8009 id 0x02 reply",
    ] {
        assert!(names.contains(&want), "{want} not in {names:?}");
    }
    // Four 8-byte FD frames with bit-rate switch per millisecond: 1000/s each.
    assert!(
        bus.items
            .iter()
            .all(|i| (i.frames_per_s - 1000.0).abs() < 1e-9)
    );
    assert!(bus.load > 0.1 && bus.load < 0.3, "{}", bus.load);
}

#[test]
fn the_demo_runs_on_the_simulated_damiao_drives() {
    let cfg = edited(&[]);
    let mut b = Lockstep::new(&cfg, 3, &[]).expect("lockstep");
    assert!(b.run_until_running(3.0), "the drives never enabled");
    b.run(6.0);
    assert_eq!(b.gw().phase(), Phase::Done);
    assert!(
        b.gw().supervisor().stops().is_empty(),
        "{:?}",
        b.gw().supervisor().stops()
    );
    let m = b.gw().metrics();
    assert!(m.tracking_n > 3000, "{}", m.tracking_n);
    for j in 0..2 {
        // The drives' 16-bit position over ±12.5 rad is 0.38 mrad per step.
        assert!(m.tracking_max[j] < 0.01, "joint {j}: {}", m.tracking_max[j]);
    }
}

#[test]
fn a_drive_fault_stops_and_names_the_vendors_fault() {
    let t = first_stop(&edited(&[]), 3, &["drivefault:joint1:OverCurrent@2"], 4.0);
    assert!(t.starts_with("drive_fault: shoulder: "), "{t}");
    assert!(t.contains("damiao DM8009 id 0x01"), "{t}");
    assert!(t.contains("\"over-current\" (code 0xa)"), "{t}");
}

#[test]
fn a_push_on_the_tool_is_a_collision_seen_in_the_motors_torque() {
    // No joint torque sensors: the momentum observer integrates the torque each motor reports
    // (book §12.2). 40 N on the tool of the 2 m arm is tens of N·m at the joints. On these
    // light links a push first accelerates the elbow past its acceleration limit (a stop too,
    // and the first): the limits are raised here, since the collision is under test.
    let text = std::fs::read_to_string(repo(FIXTURE)).expect("fixture");
    let text = text.replace("acceleration_rad_s2 = 30.0", "acceleration_rad_s2 = 3000.0");
    let cfg = config::parse(&text, &repo(FIXTURE)).expect("config");
    let t = first_stop(&cfg, 3, &["contact:40@2"], 4.0);
    assert!(t.starts_with("collision: "), "{t}");
}

#[test]
fn a_drive_that_stops_answering_is_stale() {
    let t = first_stop(&edited(&[]), 3, &["drop:status2@2"], 4.0);
    assert!(
        t.starts_with("stale: elbow: status2 (damiao DM8009 id 0x02 feedback)"),
        "{t}"
    );
}

#[test]
fn a_motor_whose_ranges_differ_from_the_config_is_never_enabled() {
    // The simulated motor keeps the model's VMAX (45 rad/s); the config says 40.
    let cfg = edited(&[(
        "model = \"DM8009\", id = 1,",
        "model = \"DM8009\", velocity_range_rad_s = 40.0, id = 1,",
    )]);
    let mut b = Lockstep::new(&cfg, 3, &[]).expect("lockstep");
    assert!(!b.run_until_running(2.0), "enabled a mis-scaled motor");
    assert_eq!(b.gw().phase(), Phase::Done);
    assert_eq!(b.gw().metrics().tracking_n, 0);
    let why = b
        .gw()
        .startup_abort()
        .expect("a start-up abort")
        .to_string();
    assert!(
        why.contains("joint 1's drive: the motor's VMAX is 45, the config's range is 40"),
        "{why}"
    );
}

#[test]
fn bad_profile_settings_are_refused_naming_the_key() {
    let cases: [(&str, &str, &str); 4] = [
        (
            "model = \"DM8009\", id = 1,",
            "model = \"DM9009\", id = 1,",
            "joint[0] (shoulder).drive: model 'DM9009' is not a damiao model; known: DM3507",
        ),
        (
            "id = 2, watchdog_ms = 50.0",
            "id = 2, watchdog_ms = 50.0, watchdog_acknowledged = \"set by hand\"",
            "joint[1] (elbow).drive.watchdog_acknowledged: damiao DM8009 id 0x02's watchdog \
             is set by cangate",
        ),
        (
            "position_rad = [-2.8, 2.8], soft",
            "position_rad = [-12.8, 2.8], soft",
            "joint[0] (shoulder).limits.position_rad: [-12.8, 2.8] rad is beyond what damiao \
             DM8009 id 0x01 carries [-12.5, 12.5]",
        ),
        (
            "id = 2, watchdog_ms = 50.0",
            "id = 2, feedback_id = 2, watchdog_ms = 50.0",
            "joint[1] (elbow).drive: feedback_id: 0x2 must be a CAN ID",
        ),
    ];
    for (from, to, want) in cases {
        let r = check(&edited(&[(from, to)]));
        let all: Vec<String> = r.problems.iter().map(ToString::to_string).collect();
        assert!(
            all.iter().any(|p| p.contains(want)),
            "{to}: wanted `{want}` in {all:?}"
        );
    }
}

#[test]
fn a_dbc_is_needed_only_by_roles_that_name_dbc_messages() {
    let r = check(&edited(&[(
        "drive = { profile = \"damiao\", model = \"DM8009\", id = 1,",
        "torque_sensor = { message = \"JointTorque_J1\", torque = \"Torque_J1\" }\n\
         drive = { profile = \"damiao\", model = \"DM8009\", id = 1,",
    )]));
    let all: Vec<String> = r.problems.iter().map(ToString::to_string).collect();
    assert!(
        all.iter()
            .any(|p| p.contains("gateway.dbc: at least one DBC file is needed")),
        "{all:?}"
    );
}

/// A shipped example of profile drives: `check` passes within the bus budget, and its demo
/// runs on the simulated motors with no stop.
fn shipped_example_runs(path: &str, max_load: f64, max_err_rad: f64) {
    let cfg = config::load(&repo(path)).expect("config");
    let r = check(&cfg);
    assert!(r.ok(), "{path}: {:?}", r.problems);
    for b in &r.loads {
        assert!(b.load <= max_load, "{path}: bus {} at {}", b.bus, b.load);
    }
    let mut b = Lockstep::new(&cfg, 3, &[]).expect("lockstep");
    assert!(b.run_until_running(5.0), "{path}: the drives never enabled");
    b.run(15.0);
    assert_eq!(b.gw().phase(), Phase::Done, "{path}");
    assert!(
        b.gw().supervisor().stops().is_empty(),
        "{path}: {:?}",
        b.gw().supervisor().stops()
    );
    let m = b.gw().metrics();
    for (j, e) in m.tracking_max[..cfg.file.joints.len()].iter().enumerate() {
        assert!(*e < max_err_rad, "{path}: joint {j} tracked within {e} rad");
    }
}

#[test]
fn the_myactuator_arm_example_runs_its_demo() {
    shipped_example_runs("config/examples/arm6-myactuator.toml", 0.45, 0.005);
}

#[test]
fn the_odrive_stand_example_runs_its_demo() {
    shipped_example_runs("config/examples/odrive-stand.toml", 0.6, 0.05);
}

#[test]
fn a_silent_gateway_leaves_the_motors_to_their_watchdog() {
    let mut b = Lockstep::new(&edited(&[]), 3, &[]).expect("lockstep");
    assert!(b.run_until_running(3.0), "the drives never enabled");
    b.run(0.5);
    for j in 0..2 {
        assert_eq!(b.sim.drive(j).map(|d| d.0), Some(SimDriveState::Enabled));
    }
    // The gateway goes silent: the robot runs on alone, past the motors' 50 ms watchdog.
    // (It last heard a command within the last control period.)
    let t0 = b.sim.time_ns();
    let mut first_fault_ms = None;
    for k in 1..=60 {
        b.sim.step(t0 + k * 1_000_000, &mut |_| {});
        let faulted = (0..2).all(|j| b.sim.drive(j).map(|d| d.0) == Some(SimDriveState::Fault));
        if faulted && first_fault_ms.is_none() {
            first_fault_ms = Some(k);
        }
    }
    let k = first_fault_ms.expect("the motors never faulted");
    assert!(
        (49..=52).contains(&k),
        "faulted after {k} ms of silence, not 50"
    );
    for j in 0..2 {
        assert_eq!(
            b.sim.drive(j),
            Some((SimDriveState::Fault, DriveFaultCode::CommandTimeout)),
            "motor {j}"
        );
    }
}

#[test]
fn the_moteus_leg_example_runs_its_demo() {
    // The knee's link is light (0.0006-0.006 kg·m²) and moteus' int16 torque steps by
    // 0.01 N·m: it tracks within 15 mrad (the hip within 4.5).
    shipped_example_runs("config/examples/moteus-leg.toml", 0.4, 0.02);
}
