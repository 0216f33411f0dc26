//! `controller.kind = "task_space"` and `"admittance"` on the shipped examples
//! (config/examples/task-space.toml, hand-guiding.toml), in process against the simulated robot
//! (lockstep, simulated time).

use std::path::{Path, PathBuf};

use cangate::config::{self, ControllerSpec, Loaded};
use cangate::control::trajectory::ViaPoints;
use cangate::control::{ControlReport, Trajectory};
use cangate::gateway::Phase;
use cangate::harness::lockstep::Lockstep;
use nalgebra::Vector3;

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

fn load(name: &str) -> Loaded {
    config::load(&repo(&format!("config/examples/{name}.toml"))).expect(name)
}

fn tool(b: &Lockstep) -> Vector3<f64> {
    let m = b.gw().model().clone();
    m.forward_kinematics(b.sim.q())
        .expect("fk")
        .translation
        .vector
}

/// The largest tool speed and acceleration along the configured joint path, mapped through
/// the kinematics (sampled every ms, central differences).
fn path_speed_accel(cfg: &Loaded, b: &Lockstep) -> (f64, f64) {
    let t = &cfg.file.trajectory;
    let pts: Vec<&[f64]> = t.points_rad.iter().map(Vec::as_slice).collect();
    let v = ViaPoints::new(&pts, &t.times_s, &t.blend_acceleration_rad_s2).expect("plan");
    let m = b.gw().model().clone();
    let n = v.dof();
    let at = |s: f64| {
        let (mut q, mut qd, mut qdd) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        v.sample(s, &mut q, &mut qd, &mut qdd).expect("sample");
        m.forward_kinematics(&q).expect("fk").translation.vector
    };
    let h = 1e-3;
    let (mut vmax, mut amax) = (0.0f64, 0.0f64);
    let steps = (v.duration_s() / h) as usize;
    for k in 1..steps {
        let s = k as f64 * h;
        let (a, b0, c) = (at(s - h), at(s), at(s + h));
        vmax = vmax.max(((c - a) / (2.0 * h)).norm());
        amax = amax.max(((c - 2.0 * b0 + a) / (h * h)).norm());
    }
    (vmax, amax)
}

/// The task-space loop's error obeys x~'' + K_d x~' + K_p x~ = d (book 10.38 with the
/// disturbance d the loop's delays leave). Critically damped (K_d = 2 sqrt(K_p)), its impulse
/// response t ω² e^(−ωt) is ≥ 0 with integral 1, so |x~| ≤ |d|max / K_p. A measurement that
/// lags by T (1.5 control periods: the sample's age and the zero-order hold, as `cangate check`
/// takes it) feeds back x(t − T): d = K_p x' T + K_d x'' T, and the velocity observer's lag
/// 1/(2π f_v) adds K_d x'' /(2π f_v). So |x~| ≤ T v_max + (K_d/K_p)(T + 1/(2π f_v)) a_max.
#[test]
fn task_space_tracks_the_tool_within_the_bound_of_its_gains() {
    let cfg = load("task-space");
    let ControllerSpec::TaskSpace {
        kp_1_s2, kd_1_s, ..
    } = config::validate(&cfg).expect("valid").controller
    else {
        panic!("task-space.toml is not task_space");
    };
    let (kp, kd) = (kp_1_s2[0], kd_1_s[0]);
    assert!(
        (kd - 2.0 * kp.sqrt()).abs() < 1e-9,
        "the bound needs critical damping"
    );
    let mut b = Lockstep::new(&cfg, 3, &[]).expect("lockstep");
    assert!(b.run_until_running(3.0), "never ran");
    b.run(7.5);
    assert_eq!(b.gw().phase(), Phase::Done);
    assert!(
        b.gw().supervisor().stops().is_empty(),
        "{:?}",
        b.gw().supervisor().stops()
    );
    let (vmax, amax) = path_speed_accel(&cfg, &b);
    let t_delay = 1.5 / cfg.file.gateway.control_rate_hz;
    let f_v = cfg.file.joints[0]
        .encoder
        .as_ref()
        .map(|e| e.sensor.velocity_bandwidth_hz)
        .expect("encoder");
    let t_obs = 1.0 / (2.0 * std::f64::consts::PI * f_v);
    let bound_mm = (t_delay * vmax + kd / kp * (t_delay + t_obs) * amax) * 1e3;
    let Some(ControlReport::TaskSpace {
        tool_error_max_mm,
        tool_error_rms_mm,
        steps,
    }) = b.gw().control_report()
    else {
        panic!("no task-space report: {:?}", b.gw().control_report());
    };
    eprintln!(
        "tool speed max {vmax:.3} m/s, accel max {amax:.2} m/s²: bound {bound_mm:.3} mm; \
         error max {tool_error_max_mm:.3} mm, RMS {tool_error_rms_mm:.3} mm over {steps} steps"
    );
    assert!(steps >= 5900, "{steps}");
    assert!(
        tool_error_max_mm <= bound_mm,
        "{tool_error_max_mm} > {bound_mm}"
    );
    assert!(tool_error_max_mm > 0.0);
}

/// Hand-guiding: pushed along +y with 20 N for 1 s (from 3 s, once running), the tool follows at (|F| − f_0)/F_c along
/// the push (10.48 at steady state); released, its speed falls with the time constant B_c/F_c
/// to rest, and it stays; the run then ends by itself, holding where the tool was left.
#[test]
fn hand_guiding_follows_the_push_and_stops_within_its_time_constant() {
    let cfg = load("hand-guiding");
    let ControllerSpec::Admittance {
        mass_kg,
        damping_n_s_m,
        deadband_n,
        ..
    } = config::validate(&cfg).expect("valid").controller
    else {
        panic!("hand-guiding.toml is not admittance");
    };
    let f = 20.0;
    let mut b = Lockstep::new(&cfg, 3, &["push:0,20,0@3+1"]).expect("lockstep");
    // Fault times count from the simulated robot's first step.
    b.step();
    let t0 = b.sim.time_ns();
    let now = |b: &Lockstep| b.sim.time_ns().saturating_sub(t0) as f64 * 1e-9;
    assert!(b.run_until_running(3.0), "never ran");
    assert!(now(&b) < 2.9, "running only at {} s", now(&b));
    let start = tool(&b);
    // At 3.9 s: 0.9 s into the push, nine time constants.
    b.run(3.9 - now(&b));
    let p0 = tool(&b);
    b.run(0.05);
    let v = (tool(&b) - p0) / 0.05;
    let v_ss = (f - deadband_n) / damping_n_s_m;
    eprintln!("speed under the push {v:?} m/s, formula {v_ss} m/s along +y");
    assert!((v.y - v_ss).abs() < 0.02 * v_ss, "{} vs {v_ss}", v.y);
    assert!(v.x.abs().max(v.z.abs()) < 0.02 * v_ss, "{v:?}");
    // Released at 4 s: x_c' = v_ss e^(−t/τ) from when the controller sees the release, which
    // is up to one F/T period late (robot.dbc's FtForce/FtTorque: GenMsgCycleTime 10 ms), plus
    // the loop's 1.5 control periods. One time constant after the release the speed is
    // between v_ss/e (−2 %) and v_ss e^(−(τ − lag)/τ).
    let tau_s = mass_kg / damping_n_s_m;
    let lag_s = 0.010 + 1.5 / cfg.file.gateway.control_rate_hz;
    b.run(4.0 + tau_s - 0.005 - now(&b));
    let p1 = tool(&b);
    b.run(0.01);
    let v1 = (tool(&b) - p1).norm() / 0.01;
    let (lo, hi) = (
        v_ss * (-1.0f64).exp() * 0.98,
        v_ss * (-(tau_s - lag_s) / tau_s).exp(),
    );
    eprintln!("one τ after the release: {v1} m/s, between {lo} and {hi}");
    assert!(
        v1 >= lo && v1 <= hi,
        "after one τ: {v1} m/s, not in [{lo}, {hi}]"
    );
    // After 8 τ it is at rest, and it stays: 0.5 s later it has moved less than 0.2 mm.
    b.run(7.0 * tau_s);
    let rest = tool(&b);
    b.run(0.5);
    let stay = (tool(&b) - rest).norm();
    assert!(stay < 2e-4, "moved {stay} m after coming to rest");
    // Moved: v_ss for the push's second (the speed-up's lag and the coasting cancel).
    let moved = (rest - start).y;
    assert!((moved - v_ss).abs() < 0.03 * v_ss, "moved {moved} m");
    let Some(ControlReport::Admittance {
        settle_s: Some(settle),
        moved_mm,
        force_max_n,
        ..
    }) = b.gw().control_report()
    else {
        panic!("{:?}", b.gw().control_report());
    };
    // From v_ss to 1 mm/s in τ ln(v_ss / 1 mm/s), in the controller's steps of 1 − Δt/τ.
    let dt = 1.0 / cfg.file.gateway.control_rate_hz;
    let t_settle = ((v_ss / 1e-3).ln() / -(1.0 - dt / tau_s).ln()).ceil() * dt;
    eprintln!(
        "settle {settle} s (formula {t_settle} s), moved {moved_mm} mm, force {force_max_n} N"
    );
    assert!(
        (settle - t_settle).abs() <= 3.0 * dt,
        "settle {settle} s vs {t_settle} s"
    );
    assert!((moved_mm * 1e-3 - moved).abs() < 1e-3);
    assert!((force_max_n - f).abs() < 1.0, "{force_max_n}");
    // The run ends by itself, holding where the tool came to rest: no stop.
    b.run(10.0);
    assert_eq!(b.gw().phase(), Phase::Done);
    assert!(
        b.gw().supervisor().stops().is_empty(),
        "{:?}",
        b.gw().supervisor().stops()
    );
    assert!(
        (tool(&b) - rest).norm() < 1e-3,
        "the end of the run moved the tool"
    );
}

/// No push, no motion: the sensor's noise stays inside the deadband, the tool does not drift;
/// and no stop on the nominal runs of either config, with several seeds.
#[test]
fn no_push_no_motion_and_no_false_stops() {
    for seed in [4, 11] {
        let cfg = load("hand-guiding");
        let mut b = Lockstep::new(&cfg, seed, &[]).expect("lockstep");
        assert!(b.run_until_running(3.0), "never ran");
        let start = tool(&b);
        b.run(2.0);
        let drift = (tool(&b) - start).norm();
        assert!(drift < 1e-4, "seed {seed}: drift {drift} m");
        assert!(b.gw().supervisor().stops().is_empty(), "seed {seed}");
        match b.gw().control_report() {
            Some(ControlReport::Admittance { moved_mm, .. }) => assert_eq!(moved_mm, 0.0),
            other => panic!("{other:?}"),
        }
        let cfg = load("task-space");
        let mut b = Lockstep::new(&cfg, seed, &[]).expect("lockstep");
        assert!(b.run_until_running(3.0), "never ran");
        b.run(2.5);
        assert!(
            b.gw().supervisor().stops().is_empty(),
            "seed {seed}: {:?}",
            b.gw().supervisor().stops()
        );
    }
}

/// The push reaches the simulated physics and the F/T sensor: the environment's force on the
/// tool is the push, in the base frame.
#[test]
fn the_push_fault_acts_on_the_tool() {
    let cfg = load("hand-guiding");
    let mut b = Lockstep::new(&cfg, 3, &["push:3,-4,5@0.1+0.2"]).expect("lockstep");
    b.run(0.2);
    assert_eq!(b.sim.contact_force_n(), Vector3::new(3.0, -4.0, 5.0));
    b.run(0.2);
    assert_eq!(b.sim.contact_force_n(), Vector3::zeros());
}
