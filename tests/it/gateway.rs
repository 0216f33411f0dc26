//! The gateway and the simulated robot wired frame to frame with a simulated clock: the demo
//! runs through, and injected faults end in the right stop.

use std::path::Path;

use cangate::config::load;
use cangate::gateway::{Input, Phase};
use cangate::harness::lockstep::Lockstep;
use cangate::safety::{FaultClass, StopCategory};

fn bench(faults: &[&str]) -> Lockstep {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    let cfg = load(&path).expect("config");
    let mut ls = Lockstep::new(&cfg, 7, faults).expect("lockstep");
    ls.keep_sent = true;
    ls
}

/// Motion commands (DriveCmd IDs) the gateway sent after its first stop was decided.
fn motion_after_first_stop(b: &Lockstep) -> usize {
    let Some(t) = b.gw().supervisor().stops().first().map(|s| s.t_ns) else {
        return 0;
    };
    b.sent
        .iter()
        .filter(|f| f.t_rx_ns() > t && (0x101..=0x106).contains(&f.id().raw()))
        .count()
}

/// Runs the demo to its end: no stop, and more than `min_ticks` ticks of motion.
fn run_through(b: &mut Lockstep, min_ticks: u64) {
    b.run(12.0);
    assert_eq!(b.gw().phase(), Phase::Done, "the run should end by itself");
    assert!(
        b.gw().supervisor().stops().is_empty(),
        "{:?}",
        b.gw().supervisor().stops()
    );
    let n = b.gw().metrics().tracking_n;
    assert!(n > min_ticks, "ran {n} ticks of motion");
}

#[test]
fn the_demo_runs_through_without_a_stop_and_tracks() {
    let mut b = bench(&[]);
    run_through(&mut b, 5000);
    let m = &b.gw().metrics();
    for j in 0..2 {
        let rms = (m.tracking_sq_sum[j] / m.tracking_n as f64).sqrt();
        assert!(rms < 0.05, "joint {j}: RMS tracking error {rms} rad");
    }
    assert_eq!(m.tx_not_allowed, 0);
    assert_eq!(m.stale_events, 0, "no input went stale");
}

/// Each fault of the simulated robot ends the demo in a stop of the expected class and
/// category, in time, and nothing but stop frames leaves after it.
#[test]
fn each_injected_fault_reaches_its_stop() {
    use FaultClass as F;
    // (fault, expected class, allowed categories)
    let cases: &[(&str, &[FaultClass], &[u8])] = &[
        ("estop@3", &[F::EStop], &[0, 1]),
        ("drop:encoder1@3", &[F::Stale], &[0, 1, 2]),
        // The drive reports the motion the frozen encoder does not: plausibility, not a
        // collision read off the encoder's collapsing velocity.
        ("freeze:encoder2@3", &[F::Plausibility], &[0, 1, 2]),
        ("crc:encoder1@3", &[F::E2e], &[0, 1, 2]),
        ("counter:torque2@3", &[F::E2e], &[0, 1, 2]),
        // robot.dbc's IMU signals are integers: the invalid raw pattern is out of their range.
        ("nan:imu@3", &[F::OutOfRange], &[0, 1, 2]),
        ("busoff@3", &[F::BusOff], &[0, 1]),
        ("passive@3", &[F::BusErrorPassive], &[0, 1, 2]),
        ("drivefault:joint1@3", &[F::DriveFault], &[0, 1]),
        ("drop:heartbeat2@3", &[F::Heartbeat], &[0, 1, 2]),
        ("drop:estop@3", &[F::Stale], &[0, 1]),
        // A person (`human:…`) no longer stops the demo: the SSM speed override slows and
        // holds it (tests/it/ssm.rs).
        (
            "contact:400@3",
            &[F::ContactForce, F::Collision, F::Pfl, F::AccelerationLimit],
            &[0, 1, 2],
        ),
    ];
    let mut failures = Vec::new();
    for (spec, classes, cats) in cases {
        let mut b = bench(&[spec]);
        b.run(9.0);
        let stops = b.gw().supervisor().stops();
        match stops.first() {
            None => failures.push(format!("{spec}: no stop")),
            Some(s) => {
                if !classes.contains(&s.cause.class) || !cats.contains(&s.category.number()) {
                    failures.push(format!(
                        "{spec}: stopped for {} (category {})",
                        s.cause,
                        s.category.number()
                    ));
                }
                // The fault starts at 3 s of simulated time (the sim starts at 1 s on the bench
                // clock); the stop follows within its bound (the slowest: a heartbeat's 300 ms
                // freshness bound, or a person walking in from 5 m at 1.6 m/s).
                let t = s.t_ns as f64 / 1e9 - 1.0;
                if !(3.0..6.5).contains(&t) {
                    failures.push(format!("{spec}: stop at {t:.3} s"));
                }
            }
        }
        assert!(
            b.gw().phase() == Phase::Done || matches!(b.gw().phase(), Phase::Stopped { .. }),
            "{spec}: {:?}",
            b.gw().phase()
        );
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn a_category_0_stop_sends_no_motion_command_after_it() {
    let mut b = bench(&["busoff@3"]);
    b.run(6.0);
    let stops = b.gw().supervisor().stops();
    assert_eq!(
        stops.first().map(|s| s.category),
        Some(StopCategory::Cat0),
        "{stops:?}"
    );
    assert_eq!(
        motion_after_first_stop(&b),
        0,
        "motion commands after a category-0 stop"
    );
}

/// A stop latches: the robot stays stopped (no motion command) until an operator reset is
/// accepted, a reset is refused while the fault is active, and after an accepted reset and the
/// healthy interval the drives are enabled again and the demo runs to its end.
#[test]
fn after_a_stop_motion_resumes_only_after_an_accepted_reset() {
    let mut b = bench(&["estop@3+0.5"]);
    b.engine.gw.set_wait_for_reset(true);
    assert!(b.run_until_running(5.0), "the demo starts");
    let mut waited = 0;
    while b.gw().supervisor().stops().is_empty() && waited < 40_000 {
        b.step();
        waited += 1;
    }
    assert_eq!(
        b.gw().supervisor().stops().len(),
        1,
        "the E-stop stops the run"
    );
    assert!(
        b.feed(&Input::Reset).is_err(),
        "refused while the E-stop is pressed"
    );
    // The category 1 ramp ends within its bound; from then on, and two seconds later (the
    // button was released after 0.5 s), it stays stopped: not one drive command.
    b.run(1.0);
    b.sent.clear();
    b.run(2.0);
    assert!(
        matches!(b.gw().phase(), Phase::Stopped { .. }),
        "{:?}",
        b.gw().phase()
    );
    let cmds = b
        .sent
        .iter()
        .filter(|f| (0x101..=0x106).contains(&f.id().raw()))
        .count();
    assert_eq!(cmds, 0, "no motion without a reset");
    let t_reset = b.t_ns;
    b.feed(&Input::Reset)
        .expect("accepted once no fault is active");
    b.run(20.0);
    assert_eq!(b.gw().phase(), Phase::Done);
    assert!(
        !b.gw().ended_by_stop(),
        "the demo ran to its end after the reset"
    );
    assert!(b.gw().stops_since_reset().is_empty());
    // Motion resumed, and only after the reset's healthy interval (500 ms in the config).
    let motion: Vec<u64> = b
        .sent
        .iter()
        .filter(|f| (0x101..=0x106).contains(&f.id().raw()))
        .map(|f| f.t_rx_ns())
        .collect();
    assert!(
        motion.len() > 5000,
        "{} motion commands after the reset",
        motion.len()
    );
    assert!(
        motion[0] >= t_reset + 500_000_000,
        "first motion {} ms after the reset",
        (motion[0] - t_reset) as f64 / 1e6
    );
}

/// Start-up: an E-stop pressed during the reset's healthy interval (before the drives were ever
/// enabled) abandons the start-up; releasing it does not start the robot by itself. A frame
/// gap there only restarts the wait for fresh streams, and the demo then runs.
#[test]
fn a_fault_during_start_up_aborts_on_an_e_stop_and_retries_on_a_gap() {
    let mut b = bench(&["estop@0.3+0.2"]);
    b.run(5.0);
    assert_eq!(b.gw().phase(), Phase::Done);
    let why = b.gw().startup_abort().expect("the start-up was abandoned");
    assert_eq!(why.cause, Some(FaultClass::EStop), "{why}");
    assert!(why.to_string().contains("estop"), "{why}");
    assert_eq!(b.gw().metrics().tracking_n, 0, "never moved");
    let cmds = b
        .sent
        .iter()
        .filter(|f| (0x101..=0x106).contains(&f.id().raw()))
        .count();
    assert_eq!(cmds, 0, "no drive command was ever sent");

    let mut b = bench(&["drop:encoder1@0.3+0.05"]);
    b.run(15.0);
    assert_eq!(b.gw().phase(), Phase::Done);
    assert!(b.gw().startup_abort().is_none());
    assert!(b.gw().metrics().tracking_n > 5000, "the demo ran");
    assert_eq!(b.gw().metrics().stale_events, 1, "the gap was counted once");
    assert!(!b.gw().ended_by_stop(), "{:?}", b.gw().supervisor().stops());
}

/// `controller.drive_kp_nm_rad`/`drive_kd_nm_s_rad` go out in every drive command (the drive's own impedance
/// on top of the feed-forward torque), and the demo still runs through.
#[test]
fn drive_impedance_gains_are_sent_in_every_command() {
    use cangate::dbc::Value;
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    let base = load(&path).expect("config");
    let text = base.text.replace(
        "kd_1_s = [80.0, 80.0]\n",
        "kd_1_s = [80.0, 80.0]\ndrive_kp_nm_rad = [50.0, 20.0]\ndrive_kd_nm_s_rad = [2.0, 1.0]\n",
    );
    assert_ne!(
        text, base.text,
        "the controller's gains moved; update this test"
    );
    let cfg = cangate::config::parse(&text, &path).expect("config");
    let db = cfg.database().expect("dbc");
    let mut b = Lockstep::new(&cfg, 7, &[]).expect("lockstep");
    b.keep_sent = true;
    b.run(12.0);
    assert_eq!(b.gw().phase(), Phase::Done);
    assert!(
        b.gw().supervisor().stops().is_empty(),
        "{:?}",
        b.gw().supervisor().stops()
    );
    let m = db.message_by_name("DriveCmd_J1").expect("DriveCmd_J1");
    let (kp, kd) = (
        m.signal_index("Kp_J1").expect("kp"),
        m.signal_index("Kd_J1").expect("kd"),
    );
    let mut d = m.new_decoded();
    let mut n = 0;
    for f in b.sent.iter().filter(|f| f.id() == m.id) {
        m.decode(f.data(), &mut d).expect("decodes");
        let v = |i: usize| d.get(i).map_or(f64::NAN, |s| Value::as_f64(s.value));
        assert!((v(kp) - 50.0).abs() < 0.2, "Kp {}", v(kp));
        assert!((v(kd) - 2.0).abs() < 0.01, "Kd {}", v(kd));
        n += 1;
    }
    assert!(n > 5000, "{n} commands");
}

/// The measured bus load of a run (every frame's worst-case wire time over the run's time) is
/// what `cangate check` predicts for the config, from below: check assumes every message at its
/// cycle, the run starts with the drives not yet commanded.
#[test]
fn the_measured_bus_load_agrees_with_the_checked_worst_case() {
    let mut b = bench(&[]);
    let t0 = b.t_ns;
    b.run(4.0);
    let secs = (b.t_ns - t0) as f64 / 1e9;
    let measured = b.gw().metrics().buses[0].wire_us / (secs * 1e6);
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    let report = cangate::config::check::check(&load(&path).expect("config"));
    let predicted = report.loads[0].load;
    assert!(
        measured <= predicted * 1.001 && measured >= predicted * 0.85,
        "measured {measured:.4}, check's worst case {predicted:.4}"
    );
}

/// The 6-joint URDF arm of `config/examples/arm6-fd.toml` on its two buses, the simulated arm
/// standing at the trajectory's first point (stretched out at q = 0, its shoulder would need
/// more than the 58 N·m limit to lift it).
fn arm6(faults: &[&str]) -> Lockstep {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/examples/arm6-fd.toml");
    let cfg = load(&path).expect("config");
    let q0 = cfg.file.trajectory.points_rad[0].clone();
    let opts = cangate::sim::SimOptions {
        q0_rad: Some(q0),
        ..Default::default()
    };
    let mut ls = Lockstep::with_options(&cfg, 7, faults, opts).expect("lockstep");
    ls.keep_sent = true;
    ls
}

/// The 6-joint arm runs its demo, with the wrists' loops closed in the drives, and holds still
/// at the end. (Holding with PD gains scaled by B(0), the stretched-out pose, made its base
/// 15 times too stiff for the folded-up end pose: the hold oscillated at the torque limits.)
#[test]
fn the_6_joint_arm_runs_its_demo_and_holds_still_at_the_end() {
    let mut b = arm6(&[]);
    run_through(&mut b, 5500);
    let m = &b.gw().metrics();
    // Five joints within 5 mrad; wrist 3's drive sees a ±0.015 N·m feed-forward (half a
    // TorqueFf step: 0 N·m has no raw value) against 1 N·m/rad.
    for j in 0..6 {
        let bound = if j < 5 { 0.005 } else { 0.025 };
        assert!(
            m.tracking_max[j] < bound,
            "joint {j}: max tracking error {} rad",
            m.tracking_max[j]
        );
    }
    // Both buses carried their share.
    assert!(m.buses.iter().all(|b| b.rx > 10_000), "{:?}", m.buses);
    // It ended where it was told to, and 100 ms after the drives went off the brakes hold it.
    for _ in 0..400 {
        b.step();
    }
    let q = b.gw().q().to_vec();
    let qr = b.gw().q_ref().to_vec();
    for j in 0..6 {
        assert!(
            (q[j] - qr[j]).abs() < 0.02,
            "joint {j} ended at {} vs {}",
            q[j],
            qr[j]
        );
    }
    assert!(
        b.sim.qd().iter().all(|v| v.abs() < 1e-9),
        "{:?}",
        b.sim.qd()
    );
}

/// An E-stop mid-motion: category 1 ramps the 6-joint arm to standstill within the stop
/// ramp, with no escalation.
#[test]
fn the_6_joint_arm_ramps_to_standstill_on_an_e_stop() {
    let mut b = arm6(&["estop@4"]);
    b.run(8.0);
    let m = &b.gw().metrics();
    assert!(m.tracking_n > 2000, "ran {} ticks of motion", m.tracking_n);
    let stops = b.gw().supervisor().stops();
    assert_eq!(stops.len(), 1, "{stops:?}");
    assert_eq!(stops[0].cause.class, FaultClass::EStop);
    assert_eq!(stops[0].category, StopCategory::Cat1);
    assert_eq!(b.gw().phase(), Phase::Done);
    for _ in 0..400 {
        b.step();
    }
    assert!(
        b.sim.qd().iter().all(|v| v.abs() < 1e-9),
        "{:?}",
        b.sim.qd()
    );
}
