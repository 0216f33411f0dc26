//! The IMU in the product (issue 16): the gateway's orientation filter and its plausibility
//! check against the encoders, on the shipped configs with an IMU, run in lockstep against
//! the simulated robot (gateway/imu.rs, fusion/imu_check.rs).

use std::path::{Path, PathBuf};

use cangate::config::{Loaded, load};
use cangate::gateway::Phase;
use cangate::gateway::describe::{Names, describe};
use cangate::gateway::imu::ImuSummary;
use cangate::harness::lockstep::Lockstep;

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// Every shipped config with an `[imu]`.
const WITH_IMU: [&str; 3] = [
    "config/gateway.toml",
    "config/examples/arm6-classic.toml",
    "config/examples/arm6-fd.toml",
];

fn cfg(p: &str) -> Loaded {
    load(&repo(p)).expect("config")
}

/// What a lockstep run found: the IMU summary, the first stop's text, the phase at the end.
struct Ran {
    imu: ImuSummary,
    stop: Option<String>,
    phase: Phase,
}

/// A lockstep run of `cfg` (noise seed `seed`) with `faults`, until the run is done or `secs`.
fn run(cfg: &Loaded, seed: u64, faults: &[String], secs: f64) -> Ran {
    let faults: Vec<&str> = faults.iter().map(String::as_str).collect();
    let mut b = Lockstep::new(cfg, seed, &faults).expect("lockstep");
    let mut t = 0.0;
    // A nominal run ends when its demo is done; a faulted one runs on for `secs`.
    while t < secs && (b.gw().phase() != Phase::Done || !faults.is_empty()) {
        b.run(0.25);
        t += 0.25;
    }
    let gw = b.gw();
    let joints: Vec<String> = cfg.file.joints.iter().map(|j| j.name.clone()).collect();
    let buses: Vec<String> = cfg.file.buses.iter().map(|b| b.name.clone()).collect();
    let names = Names {
        dev: gw.devices(),
        joints: &joints,
        buses: &buses,
    };
    Ran {
        imu: gw.imu().expect("an IMU").summary(&joints),
        stop: gw
            .supervisor()
            .stops()
            .first()
            .map(|s| describe(&s.cause, &names).text),
        phase: gw.phase(),
    }
}

/// Nominal demos (the simulator's noise and IMU biases, drawn per seed) never trip the check,
/// and the residuals stay under half their thresholds (measured: rate ≤ 0.027 rad/s against
/// 0.2, tilt ≤ 0.042 rad against 0.12 on the two-link arm, ≤ 0.010 rad on the 6-joint arm).
#[test]
fn nominal_demos_of_every_shipped_config_with_an_imu_agree() {
    for (p, seeds) in [
        (WITH_IMU[0], &[1u64, 2][..]),
        (WITH_IMU[1], &[1, 2][..]),
        (WITH_IMU[2], &[3][..]),
    ] {
        let c = cfg(p);
        for &seed in seeds {
            let r = run(&c, seed, &[], 12.0);
            assert_eq!(r.stop, None, "{p} seed {seed}: a false stop");
            assert_eq!(r.phase, Phase::Done, "{p} seed {seed}");
            let i = &r.imu;
            assert!(i.samples > 500, "{p} seed {seed}: {i:?}");
            assert!(
                i.rate_fault.is_none() && i.tilt_fault.is_none(),
                "{p} {seed}: {i:?}"
            );
            assert!(
                i.rate_max_rad_s < i.rate_limit_rad_s / 3.0,
                "{p} seed {seed}: {i:?}"
            );
            // A base IMU's tilt is the base's, not checked (arm6-fd: gateway/imu.rs).
            assert!(
                (i.link == 0 || i.tilt_max_rad > 0.0) && i.tilt_max_rad < i.tilt_limit_rad / 2.0,
                "{p} {i:?}"
            );
        }
    }
}

/// An encoder slip of 40 000 counts (0.153 rad) creeping over 200 ms: the robot stops
/// (the collision observer, which sees the model's torque at the wrong pose, or the IMU check,
/// whichever is first), and the IMU check's tilt names shoulder_lift (and elbow, whose axis is
/// parallel: one IMU cannot tell them apart).
#[test]
fn a_creeping_encoder_slip_is_detected_and_names_the_joint() {
    let c = cfg(WITH_IMU[1]);
    let creeping: Vec<String> = (0..40)
        .map(|k| format!("slip:encoder2:1000@{}", 1.5 + 0.005 * f64::from(k)))
        .collect();
    let r = run(&c, 1, &creeping, 3.0);
    assert!(r.stop.is_some(), "no stop");
    let f = r
        .imu
        .tilt_fault
        .clone()
        .unwrap_or_else(|| panic!("{:?} {:?}", r.stop, r.imu));
    assert!(
        f.starts_with("plausibility: the IMU on link 3 disagrees: its tilt"),
        "{f}"
    );
    assert!(f.contains("joint shoulder_lift or elbow"), "{f}");
    assert!(f.ends_with("encoder slip or a broken IMU"), "{f}");
}

/// An abrupt slip is an implausible encoder velocity first (the supervisor's own check names
/// the joint); the IMU check sees it too: the rate predicted at the slipped pose is turned by
/// the slip, so the falling arm's rate disagrees (no single axis explains that).
#[test]
fn an_abrupt_encoder_slip_stops_on_the_encoder_and_the_imu_check_sees_it() {
    let r = run(
        &cfg(WITH_IMU[1]),
        2,
        &["slip:encoder2:40000@1.5".into()],
        3.0,
    );
    let stop = r.stop.expect("a stop");
    assert!(stop.starts_with("out_of_range: shoulder_lift"), "{stop}");
    let f = r
        .imu
        .rate_fault
        .or(r.imu.tilt_fault)
        .expect("the IMU check saw it");
    assert!(f.ends_with("encoder slip or a broken IMU"), "{f}");
}

/// A gyro that repeats its last value while the arm moves: the rate residual trips (the
/// accelerometer stays live, so it is the gyro's frames that lie).
#[test]
fn a_stuck_gyro_is_detected_while_the_arm_moves() {
    for p in [WITH_IMU[0], WITH_IMU[1]] {
        let r = run(&cfg(p), 1, &["stuck:gyro@1.5".into()], 3.0);
        let stop = r.stop.expect("a stop");
        assert!(
            stop.starts_with("plausibility: the IMU on link") && stop.contains("its rate"),
            "{p}: {stop}"
        );
        assert!(stop.ends_with("encoder slip or a broken IMU"), "{stop}");
    }
}

/// A base on a slope: arm6-fd has its IMU on the base (`base_imu`) and its simulated base
/// tilted (`[sim] base_tilt_rad`). Before the drives are enabled the gateway takes gravity's
/// direction from the IMU, within the accelerometer's bias of the sim's tilt, and the demo runs
/// without a stop; the same arm assuming a level base (its IMU on link 3) is never enabled.
#[test]
fn a_base_imu_gives_the_gravity_of_a_tilted_base() {
    let c = cfg(WITH_IMU[2]);
    let [roll, pitch] = c.file.sim.base_tilt_rad.expect("arm6-fd's base is tilted");
    let want = nalgebra::UnitQuaternion::from_euler_angles(roll, pitch, 0.0).inverse()
        * nalgebra::Vector3::new(0.0, 0.0, -1.0);
    for seed in [1, 2] {
        let r = run(&c, seed, &[], 12.0);
        assert_eq!(r.stop, None, "seed {seed}: a false stop");
        assert_eq!(r.phase, Phase::Done, "seed {seed}");
        let g = r.imu.base_gravity_m_s2.expect("the base IMU's gravity");
        let g = nalgebra::Vector3::new(g[0], g[1], g[2]);
        let err = g.normalize().angle(&want);
        // The simulated accelerometer's bias is at most 0.05 m/s² per axis: 0.01 rad.
        assert!(err < 0.01, "seed {seed}: {g} is {err} rad from {want}");
        assert!((g.norm() - 9.81).abs() < 1e-6, "{g}");
    }
    let level = cangate::config::parse(
        &std::fs::read_to_string(repo(WITH_IMU[2]))
            .expect("config")
            .replace("base_imu = true\n", "base_imu = false\n")
            .replace("link = 0\n", "link = 3\n"),
        &repo(WITH_IMU[2]),
    )
    .expect("config");
    // With the IMU on link 3 instead, the model's level gravity disagrees with the tilt it
    // measures: the check faults during the healthy interval, and the drives are never enabled.
    let r = run(&level, 1, &[], 4.0);
    assert_ne!(r.phase, Phase::Done, "{:?}", r.imu);
    let f = r
        .imu
        .tilt_fault
        .clone()
        .unwrap_or_else(|| panic!("{:?}", r.imu));
    assert!(
        f.starts_with("plausibility: the IMU on link 3 disagrees: its tilt"),
        "{f}"
    );
}
