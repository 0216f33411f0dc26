//! `[sim]`: the built-in simulated robot's start pose, seed, noise, physics rate and the
//! human-distance sensor's far distance, validated, with the defaults filled in
//! ([`SimSetup`]). Every key is optional; each refusal names its key.

use crate::config::{ConfigFile, Problems, SimSetup};
use crate::joints::Num;
use crate::sim::{MAX_BASE_TILT_RAD, SimOptions};

/// The physics rates the simulated robot accepts, Hz (as [`SimOptions::physics_hz`] says).
const PHYSICS_HZ: std::ops::RangeInclusive<f64> = 1000.0..=100_000.0;

/// Validates `[sim]`, adding every problem to `p`; the setup with the defaults for what is not
/// given (and for what is refused, so that the other checks still run).
pub(super) fn sim(f: &ConfigFile, p: &mut Problems) -> SimSetup {
    let s = &f.sim;
    let d = SimOptions::default();
    let seed = match s.seed {
        None => 1,
        Some(x) => u64::try_from(x).unwrap_or_else(|_| {
            p.add("sim.seed", format!("a seed is 0 to {}, not {x}", i64::MAX));
            1
        }),
    };
    let noise_scale = s.noise_scale.unwrap_or(d.noise_scale);
    p.require(
        noise_scale.is_finite() && noise_scale >= 0.0,
        "sim.noise_scale",
        format!(
            "must be finite and ≥ 0 (1: the simulator's own noise, 0: none), not {}",
            Num(noise_scale)
        ),
    );
    let physics_hz = s.physics_hz.unwrap_or(d.physics_hz);
    p.require(
        physics_hz.is_finite() && PHYSICS_HZ.contains(&physics_hz),
        "sim.physics_hz",
        format!("must be in [1000, 100000] Hz, not {}", Num(physics_hz)),
    );
    let far = s.far_distance_m.unwrap_or(d.far_distance_m);
    if let Some(v) = s.far_distance_m {
        p.require(
            v.is_finite() && v >= 0.0,
            "sim.far_distance_m",
            format!("must be finite and ≥ 0 m, not {}", Num(v)),
        );
        // A key that is accepted is used, or it is an error.
        p.require(
            f.distance.is_some(),
            "sim.far_distance_m",
            "the config has no [distance] sensor for it to set",
        );
    }
    let tilt = base_tilt(f, p);
    let q0_rad = match &s.start_rad {
        Some(q) => start_pose(f, q, p).then(|| q.clone()),
        // As the robot always started: at rest at the trajectory's first point.
        None => f.trajectory.points_rad.first().cloned(),
    };
    let ok = |x: f64, good: bool, default: f64| if good { x } else { default };
    SimSetup {
        options: SimOptions {
            physics_hz: ok(physics_hz, PHYSICS_HZ.contains(&physics_hz), d.physics_hz),
            q0_rad,
            noise_scale: ok(noise_scale, noise_scale >= 0.0, d.noise_scale),
            far_distance_m: ok(far, far >= 0.0, d.far_distance_m),
            base_tilt_rad: tilt,
        },
        seed,
    }
}

/// `sim.base_tilt_rad`: each angle finite and within ±[`MAX_BASE_TILT_RAD`], on a model whose
/// gravity can turn (a URDF chain; the planar two-link arm's gravity lies in its plane). Level
/// when refused.
fn base_tilt(f: &ConfigFile, p: &mut Problems) -> [f64; 2] {
    let Some(t) = f.sim.base_tilt_rad else {
        return [0.0, 0.0];
    };
    let fine = t
        .iter()
        .all(|a| a.is_finite() && a.abs() <= MAX_BASE_TILT_RAD);
    p.require(
        fine,
        "sim.base_tilt_rad",
        format!(
            "each angle must be finite and within ±{MAX_BASE_TILT_RAD} rad, not [{}, {}]",
            Num(t[0]),
            Num(t[1])
        ),
    );
    let urdf = matches!(f.model, crate::model::ModelConfig::Urdf(_));
    p.require(
        urdf,
        "sim.base_tilt_rad",
        "a tilted base needs a URDF model (the two-link arm's gravity lies in its plane)",
    );
    if fine && urdf { t } else { [0.0, 0.0] }
}

/// `sim.start_rad`: one finite value per joint, each within its joint's soft position limits
/// (outside them the supervisor faults on the first encoder frame and the demo never
/// starts). Whether it passed.
fn start_pose(f: &ConfigFile, q: &[f64], p: &mut Problems) -> bool {
    let n = f.joints.len();
    if q.len() != n {
        p.add(
            "sim.start_rad",
            format!("expected {n} values (one per joint), got {}", q.len()),
        );
        return false;
    }
    let before = p.list.len();
    for (i, (&x, j)) in q.iter().zip(&f.joints).enumerate() {
        let key = format!("sim.start_rad[{i}] ({})", j.name);
        let [lo, hi] = j.limits.soft_position_rad;
        if !x.is_finite() {
            p.add(key, format!("must be finite, not {}", Num(x)));
        } else if !(lo..=hi).contains(&x) {
            p.add(
                key,
                format!(
                    "{} rad is outside the joint's soft position limits [{}, {}] rad: the \
                     safety supervisor would stop the robot before it starts",
                    Num(x),
                    Num(lo),
                    Num(hi)
                ),
            );
        }
    }
    p.list.len() == before
}
