//! The F/T sensor in the product (issue 16, items 2 and 5): the simulated sensor carries the
//! tool's weight, its own bias and noise; the gateway tares it at start-up and removes the
//! tool's weight at every pose, so the contact wrench it reports (base frame, at the tool
//! point) is the force the environment applies, checked here against a model computed in this
//! file from the config; contacts stop at the body region's limit of book Table 12.3,
//! quasi-static or transient (§12.3.4, eq. 12.2); every shipped config with an F/T sensor runs
//! its demo without a stop; and the acceleration limits trip on a joint shoved too fast.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use cangate::config::{self, Loaded};
use cangate::gateway::Phase;
use cangate::harness::lockstep::Lockstep;
use cangate::model::RobotModel;
use cangate::safety::{BodyRegion, FaultClass, FaultDetail};

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// The config at `path` with `edits` made to its text (each `from` must occur).
fn edited(path: &str, edits: &[(&str, &str)]) -> Loaded {
    let mut text = std::fs::read_to_string(repo(path)).expect("config");
    for (from, to) in edits {
        assert!(text.contains(from), "{path} has no `{from}`");
        text = text.replacen(from, to, 1);
    }
    config::parse(&text, &repo(path)).expect("config")
}

/// The tool's weight as the sensor sees it at `q`, sensor frame, computed here from the config
/// and its `model` (statics, not the product's code): R_s = R_tool · R_mount, f = R_sᵀ m g,
/// μ = c × f.
fn weight_in_sensor(
    cfg: &Loaded,
    model: &dyn RobotModel,
    q: &[f64],
) -> (Vector3<f64>, Vector3<f64>) {
    let ft = cfg.file.ft.as_ref().expect("[ft]");
    let tool = model.forward_kinematics(q).expect("fk");
    let [r, p, y] = ft.sensor_rpy_rad;
    let [x, yy, z] = ft.sensor_xyz_m;
    let mount = Isometry3::from_parts(
        Translation3::new(x, yy, z),
        UnitQuaternion::from_euler_angles(r, p, y),
    );
    let rs = (tool * mount).rotation;
    let g = Vector3::from(cfg.file.model.gravity_vector_m_s2());
    let f = rs.inverse() * (g * ft.tool_mass_kg);
    (f, Vector3::from(ft.tool_com_m).cross(&f))
}

/// What a nominal run saw of the compensated wrench: per new sample, the joint positions
/// and the contact force and moment (base axes, about the tool point).
struct Seen {
    q: Vec<Vec<f64>>,
    force_n: Vec<Vector3<f64>>,
    moment_nm: Vec<Vector3<f64>>,
    tare_q: Vec<f64>,
}

fn watch(cfg: &Loaded, seed: u64, faults: &[&str], secs: f64) -> (Lockstep, Seen) {
    let mut b = Lockstep::new(cfg, seed, faults).expect("lockstep");
    assert!(b.gw().wrench().is_none() && b.gw().tool_wrench_base().is_none());
    let mut seen = Seen {
        q: Vec::new(),
        force_n: Vec::new(),
        moment_nm: Vec::new(),
        tare_q: Vec::new(),
    };
    let mut last = 0;
    let steps = (secs * 4000.0) as usize;
    for _ in 0..steps {
        if !b.step() {
            continue;
        }
        if seen.tare_q.is_empty() && b.gw().tool_wrench_base().is_some() {
            seen.tare_q = b.gw().q().to_vec();
        }
        if let Some(w) = b.gw().wrench().filter(|w| w.sample != last) {
            last = w.sample;
            let tw = b.gw().tool_wrench_base().expect("tared");
            assert_eq!(tw.force_n, Vector3::from(w.force_base_n));
            seen.q.push(b.gw().q().to_vec());
            seen.force_n.push(tw.force_n);
            seen.moment_nm.push(tw.torque_nm);
        }
        if b.gw().phase() == Phase::Done {
            break;
        }
    }
    (b, seen)
}

/// Compensation across the demo's poses, against the model: after the tare and the weight
/// removal the contact force stays within the sensor's noise (σ 0.05 N) at every pose, and
/// the moment about the tool point too; the weight's change since the tare pose, which an
/// uncompensated (tare-only) reading would keep, is several newtons.
#[test]
fn the_compensated_wrench_is_near_zero_at_every_pose_and_the_weight_is_not() {
    for path in ["config/examples/arm6-classic.toml", "config/gateway.toml"] {
        let cfg = edited(path, &[]);
        let (b, seen) = watch(&cfg, 3, &[], 12.0);
        assert!(b.gw().supervisor().stops().is_empty(), "{path}");
        assert!(
            seen.force_n.len() > 500,
            "{path}: {} samples",
            seen.force_n.len()
        );
        let worst_f = seen.force_n.iter().map(|f| f.norm()).fold(0.0, f64::max);
        let worst_m = seen.moment_nm.iter().map(|m| m.norm()).fold(0.0, f64::max);
        assert!(worst_f < 0.5, "{path}: residual force {worst_f:.3} N");
        assert!(worst_m < 0.05, "{path}: residual moment {worst_m:.4} N·m");
        // Without the weight removal the residual would be the weight's change since the
        // tare, in the sensor frame.
        let model = cfg.file.model.build(cfg.base_dir()).expect("model");
        let (w0, m0) = weight_in_sensor(&cfg, model.as_ref(), &seen.tare_q);
        let (mut uf, mut um) = (0.0f64, 0.0f64);
        for q in &seen.q {
            let (w, m) = weight_in_sensor(&cfg, model.as_ref(), q);
            uf = uf.max((w - w0).norm());
            um = um.max((m - m0).norm());
        }
        assert!(uf > 4.0, "{path}: the weight changes by {uf:.2} N only");
        assert!(
            um > 0.05,
            "{path}: the weight's moment changes by {um:.3} N·m only"
        );
        let worst = b.gw().worst_contact_force_n().expect("tared");
        assert!((worst - worst_f).abs() < 1e-9, "{worst} vs {worst_f}");
    }
}

/// The two-link arm held stretched out along x: a push along −x (the `contact:` fault) loads
/// the links, not the joints, so only the F/T sensor's contact check can act on it.
fn held_stretched(extra: &[(&str, &str)]) -> Loaded {
    let mut edits = vec![
        (
            "kind = \"via_points\"\npoints_rad = [[0.0, 0.0], [0.6, 0.8], [1.2, -0.4], [0.3, 1.0], [0.0, 0.0]]\ntimes_s = [0.0, 1.5, 3.0, 4.5, 6.0]\nblend_acceleration_rad_s2 = [4.0, 4.0]\nrepeat = 1",
            "kind = \"hold\"",
        ),
        ("# start_rad = [0.3, -0.5]", "start_rad = [0.0, 0.0]"),
    ];
    edits.extend_from_slice(extra);
    edited("config/gateway.toml", &edits)
}

/// The first stop of a held run with `fault` (or none), and the compensated contact force seen
/// while the push lasted.
fn contact_run(cfg: &Loaded, fault: &str) -> (Option<cangate::safety::StopRecord>, Vector3<f64>) {
    let (b, seen) = watch(cfg, 2, &[fault], 4.5);
    let push = seen
        .force_n
        .iter()
        .copied()
        .max_by(|a, c| a.norm().total_cmp(&c.norm()))
        .unwrap_or_default();
    (b.gw().supervisor().stops().first().copied(), push)
}

/// A contact on the palm (Table 12.3: 140 N quasi-static, 280 N transient by eq. 12.2), the
/// transient window 50 ms (§12.3.4): 200 N for 30 ms passes, 200 N that lasts stops once it
/// is 50 ms old with the quasi-static limit, 300 N stops at once with the transient limit,
/// 130 N for 0.3 s passes. The cause names the region, the force and the limit.
#[test]
fn a_contact_stops_at_the_palms_quasi_static_or_transient_limit() {
    let cfg = held_stretched(&[]);
    // (fault, the limit it stops at: None = no stop)
    let cases: &[(&str, Option<f64>)] = &[
        ("contact:200@3+0.03", None),
        ("contact:200@3", Some(140.0)),
        ("contact:300@3+0.03", Some(280.0)),
        // Lasting 0.3 s (quasi-static): held for 0.5 s, the pushed stretched arm buckles.
        ("contact:130@3+0.3", None),
    ];
    for &(fault, limit) in cases {
        let (stop, push) = contact_run(&cfg, fault);
        let want: f64 = fault[8..11].parse().expect("force");
        // The compensated force is the push, along −x of the base, to within 1 %.
        assert!(
            (push.x + want).abs() < 0.01 * want && push.y.abs() < 2.0,
            "{fault}: compensated {push:?}"
        );
        match (limit, stop) {
            (None, None) => {}
            (Some(l), Some(s)) => {
                assert_eq!(s.cause.class, FaultClass::Pfl, "{fault}: {}", s.cause);
                let FaultDetail::Region {
                    region,
                    value,
                    limit,
                    pressure,
                } = s.cause.detail
                else {
                    panic!("{fault}: {:?}", s.cause.detail);
                };
                assert_eq!((region, limit, pressure), (BodyRegion::Palm, l, false));
                assert!((value - want).abs() < 0.01 * want, "{fault}: {value}");
                // Stopped after the 50 ms window (quasi-static) or at the first sample over
                // the transient limit (within the sensor's 10 ms period); the fault starts at
                // 3 s of simulated time, 4 s on the lockstep clock.
                let t = s.t_ns as f64 * 1e-9 - 1.0 - 3.0;
                let (lo, hi) = if l == 140.0 {
                    (0.05, 0.075)
                } else {
                    (0.0, 0.015)
                };
                assert!(
                    (lo..hi).contains(&t),
                    "{fault}: stopped {t:.4} s after the push"
                );
            }
            (l, s) => panic!("{fault}: expected a stop at {l:?}, got {s:?}"),
        }
    }
}

/// An explicit `force_limit_n` caps every sample (`contact_force`), within the region's
/// limits; one above the region's quasi-static limit is refused, naming the key.
#[test]
fn an_explicit_cap_stops_sooner_and_one_above_the_region_is_refused() {
    let cfg = held_stretched(&[(
        "body_region = \"palm\"",
        "body_region = \"palm\"\nforce_limit_n = 100.0",
    )]);
    let (stop, _) = contact_run(&cfg, "contact:120@3+0.03");
    let s = stop.expect("a stop");
    assert_eq!(s.cause.class, FaultClass::ContactForce, "{}", s.cause);
    let text = std::fs::read_to_string(repo("config/gateway.toml")).expect("config");
    let palm = "body_region = \"palm\"\n";
    for (to, names) in [
        (
            "body_region = \"palm\"\nforce_limit_n = 150.0\n",
            "ft.force_limit_n",
        ),
        ("body_region = \"elbow\"\n", "elbow"),
        ("", "ft.body_region"),
    ] {
        let t = text.replacen(palm, to, 1);
        let err = match config::parse(&t, &repo("config/gateway.toml")) {
            Err(e) => e.to_string(),
            Ok(l) => match config::validate(&l) {
                Err(es) => es
                    .iter()
                    .map(ToString::to_string)
                    .collect::<Vec<_>>()
                    .join("; "),
                Ok(_) => String::new(),
            },
        };
        assert!(err.contains(names), "{to:?}: {err}");
    }
}

/// Every shipped config with an F/T sensor runs its demo to the end, several seeds, with no
/// stop: the tare and the weight removal leave no contact, and the measured acceleration stays
/// under its limits.
#[test]
fn shipped_configs_with_an_ft_sensor_complete_nominal_runs() {
    for (path, seeds) in [
        ("config/gateway.toml", &[1u64, 2, 3][..]),
        ("config/examples/arm6-classic.toml", &[1, 2][..]),
        ("config/examples/arm6-fd.toml", &[1, 2][..]),
    ] {
        let cfg = edited(path, &[]);
        assert!(cfg.file.ft.is_some(), "{path}");
        for &seed in seeds {
            let mut b = Lockstep::new(&cfg, seed, &[]).expect("lockstep");
            b.run(15.0);
            let stops = b.gw().supervisor().stops();
            assert!(stops.is_empty(), "{path} seed {seed}: {}", stops[0].cause);
            assert_eq!(b.gw().phase(), Phase::Done, "{path} seed {seed}");
            let worst = b.gw().worst_contact_force_n().expect("tared");
            assert!(worst < 1.0, "{path} seed {seed}: contact {worst:.2} N");
            let acc = b.gw().acceleration_max_rad_s2();
            assert!(acc.iter().all(|a| *a > 0.0), "{path}: {acc:?}");
        }
    }
}

/// The two-link arm held upright (q1 = 90°): a 150 N push along −x is across the links,
/// 300 N·m at the shoulder against a 40 N·m drive, and the joint accelerates beyond its
/// 30 rad/s² (× 1.25) limit before it is over its speed limit: `acceleration_limit`. The
/// collision thresholds are raised out of the way, since the momentum observer would see the
/// push first.
#[test]
fn the_acceleration_limit_trips_on_a_joint_shoved_too_fast() {
    let cfg = held_stretched(&[
        ("start_rad = [0.0, 0.0]", "start_rad = [1.5707963, 0.0]"),
        (
            "collision_threshold_nm = [12.0, 8.0]",
            "collision_threshold_nm = [5000.0, 5000.0]",
        ),
    ]);
    let mut b = Lockstep::new(&cfg, 1, &["contact:150@3"]).expect("lockstep");
    b.run(4.5);
    let s = *b.gw().supervisor().stops().first().expect("a stop");
    assert_eq!(s.cause.class, FaultClass::AccelerationLimit, "{}", s.cause);
    let FaultDetail::Joint {
        joint,
        value,
        limit,
    } = s.cause.detail
    else {
        panic!("{:?}", s.cause.detail);
    };
    // The elbow, lighter, accelerates first.
    assert_eq!((joint, limit), (1, 37.5), "{value}");
    assert!(value.abs() > limit, "{value}");
    let t = s.t_ns as f64 * 1e-9 - 4.0;
    assert!((0.0..0.05).contains(&t), "stopped {t:.4} s after the push");
    // Without the push the same hold runs on.
    let mut b = Lockstep::new(&cfg, 1, &[]).expect("lockstep");
    b.run(4.5);
    assert!(b.gw().supervisor().stops().is_empty());
}
