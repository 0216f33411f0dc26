//! The validation of `[controller]` and `[trajectory]` into [`ControllerSpec`],
//! [`DriveGains`] and [`TrajectorySpec`]: the gain keys carry their units, and a key that the
//! kind does not use is refused (docs/ARCHITECTURE.md, "Conventions").

use super::validate::positive;
use crate::config::{
    ConfigFile, ControllerConfig, ControllerSpec, DriveGains, Problems, TrajectorySpec,
};
use crate::control::trajectory::ViaPoints;
use crate::joints::Num;

/// A per-joint list: one finite value ≥ 0 per joint.
fn per_joint(p: &mut Problems, key: &str, v: &[f64], n: usize) {
    p.require(
        v.len() == n,
        key,
        format!("needs one value per joint ({n}), got {}", v.len()),
    );
    p.require(
        v.iter().all(|x| x.is_finite() && *x >= 0.0),
        key,
        "values must be finite and ≥ 0",
    );
}

/// The old, unit-less gain names, each refused with the key to use for this kind.
fn renamed(c: &ControllerConfig, p: &mut Problems) {
    let (kp_new, kd_new) = match c.kind.as_str() {
        "inverse_dynamics" => ("kp_1_s2", "kd_1_s"),
        _ => ("kp_nm_rad", "kd_nm_s_rad"),
    };
    for (old, new, given) in [
        ("kp", kp_new, c.kp.is_some()),
        ("kd", kd_new, c.kd.is_some()),
        ("drive_kp", "drive_kp_nm_rad", c.drive_kp.is_some()),
        ("drive_kd", "drive_kd_nm_s_rad", c.drive_kd.is_some()),
    ] {
        if given {
            p.add(
                format!("controller.{old}"),
                format!("renamed (units in the key name): use controller.{new}"),
            );
        }
    }
}

/// The gain keys of the other laws: a key that does not fit the kind (false: an unknown kind).
fn wrong_units(c: &ControllerConfig, p: &mut Problems) -> bool {
    let (wrong, want): (&[(&str, bool)], _) = match c.kind.as_str() {
        "pd" | "pd_gravity" => (
            &[
                ("kp_1_s2", c.kp_1_s2.is_some()),
                ("kd_1_s", c.kd_1_s.is_some()),
            ],
            "kp_nm_rad, kd_nm_s_rad",
        ),
        "inverse_dynamics" => (
            &[
                ("kp_nm_rad", c.kp_nm_rad.is_some()),
                ("kd_nm_s_rad", c.kd_nm_s_rad.is_some()),
            ],
            "kp_1_s2, kd_1_s",
        ),
        "task_space" | "admittance" => (
            &[
                ("kp_nm_rad", c.kp_nm_rad.is_some()),
                ("kd_nm_s_rad", c.kd_nm_s_rad.is_some()),
                ("kp_1_s2", c.kp_1_s2.is_some()),
                ("kd_1_s", c.kd_1_s.is_some()),
            ],
            "task_kp_1_s2, task_kd_1_s (per task axis)",
        ),
        other => {
            p.add(
                "controller.kind",
                format!(
                    "'{other}' is not pd, pd_gravity, inverse_dynamics, task_space or admittance"
                ),
            );
            return false;
        }
    };
    for (key, given) in wrong {
        if *given {
            p.add(
                format!("controller.{key}"),
                format!("does not fit kind = \"{}\", whose gains are {want}", c.kind),
            );
        }
    }
    true
}

pub(super) fn controller(f: &ConfigFile, p: &mut Problems) -> Option<ControllerSpec> {
    let c = &f.controller;
    let n = f.joints.len();
    renamed(c, p);
    if !wrong_units(c, p) {
        return None;
    }
    super::motion_task::refuse_task_keys(c, p);
    let gain = |p: &mut Problems, key: &str, v: &Option<Vec<f64>>| match v {
        Some(v) => {
            per_joint(p, &format!("controller.{key}"), v, n);
            Some(v.clone())
        }
        None => {
            p.add(
                format!("controller.{key}"),
                format!("is needed for kind = \"{}\"", c.kind),
            );
            None
        }
    };
    // By default the controller saturates 5 % below the torque limit the supervisor enforces,
    // so a saturated command with sensor noise on it is not a limit violation.
    let tau_max_nm = match &c.tau_max_nm {
        Some(t) => {
            per_joint(p, "controller.tau_max_nm", t, n);
            // The controllers saturate at ±tau_max: 0 would leave no torque at all.
            p.require(
                t.iter().all(|x| *x != 0.0),
                "controller.tau_max_nm",
                "values must be > 0",
            );
            t.clone()
        }
        None => f.joints.iter().map(|j| 0.95 * j.limits.torque_nm).collect(),
    };
    if super::motion_task::is_task_kind(&c.kind) {
        return super::motion_task::controller(f, tau_max_nm, p);
    }
    Some(match c.kind.as_str() {
        "inverse_dynamics" => ControllerSpec::InverseDynamics {
            kp_1_s2: gain(p, "kp_1_s2", &c.kp_1_s2)?,
            kd_1_s: gain(p, "kd_1_s", &c.kd_1_s)?,
            tau_max_nm,
        },
        "pd" => ControllerSpec::Pd {
            kp_nm_rad: gain(p, "kp_nm_rad", &c.kp_nm_rad)?,
            kd_nm_s_rad: gain(p, "kd_nm_s_rad", &c.kd_nm_s_rad)?,
            tau_max_nm,
        },
        _ => ControllerSpec::PdGravity {
            kp_nm_rad: gain(p, "kp_nm_rad", &c.kp_nm_rad)?,
            kd_nm_s_rad: gain(p, "kd_nm_s_rad", &c.kd_nm_s_rad)?,
            tau_max_nm,
        },
    })
}

pub(super) fn drive_gains(f: &ConfigFile, p: &mut Problems) -> DriveGains {
    let c = &f.controller;
    let n = f.joints.len();
    let mut list = |key: &str, v: &Option<Vec<f64>>| match v {
        Some(v) => {
            per_joint(p, &format!("controller.{key}"), v, n);
            v.clone()
        }
        None => vec![0.0; n],
    };
    DriveGains {
        kp_nm_rad: list("drive_kp_nm_rad", &c.drive_kp_nm_rad),
        kd_nm_s_rad: list("drive_kd_nm_s_rad", &c.drive_kd_nm_s_rad),
    }
}

pub(super) fn trajectory(f: &ConfigFile, p: &mut Problems) -> Option<TrajectorySpec> {
    let t = &f.trajectory;
    let repeat = t.repeat.unwrap_or(1);
    p.require(repeat >= 1, "trajectory.repeat", "must be at least 1");
    match t.kind.as_str() {
        "hold" => {
            for (key, given) in [
                ("points_rad", !t.points_rad.is_empty()),
                ("times_s", !t.times_s.is_empty()),
                (
                    "blend_acceleration_rad_s2",
                    !t.blend_acceleration_rad_s2.is_empty(),
                ),
                ("repeat", t.repeat.is_some()),
            ] {
                if given {
                    p.add(
                        format!("trajectory.{key}"),
                        "is not used by kind = \"hold\"",
                    );
                }
            }
            Some(TrajectorySpec::Hold)
        }
        "via_points" | "trapezoid" => {
            via_points(f, p).map(|(points_rad, acc)| TrajectorySpec::ViaPoints {
                points_rad,
                times_s: t.times_s.clone(),
                blend_acceleration_rad_s2: acc,
                repeat,
            })
        }
        other => {
            p.add(
                "trajectory.kind",
                format!("'{other}' is not hold, trapezoid or via_points"),
            );
            None
        }
    }
}

/// The points and blend accelerations of `via_points`, or of `trapezoid`: its alias with
/// exactly two points (start → end) and the blend acceleration defaulting to each joint's
/// limit (book §9.1: two via points give the symmetric trapezoid).
fn via_points(f: &ConfigFile, p: &mut Problems) -> Option<(Vec<Vec<f64>>, Vec<f64>)> {
    let t = &f.trajectory;
    let n = f.joints.len();
    let pts = &t.points_rad;
    let trapezoid = t.kind == "trapezoid";
    if trapezoid {
        p.require(
            pts.len() == 2,
            "trajectory.points_rad",
            format!(
                "kind = \"trapezoid\" goes from a start to an end: 2 points, not {}",
                pts.len()
            ),
        );
    } else {
        p.require(
            pts.len() >= 2,
            "trajectory.points_rad",
            "needs at least 2 points",
        );
    }
    p.require(
        t.times_s.len() == pts.len(),
        "trajectory.times_s",
        format!(
            "needs one time per point ({}), got {}",
            pts.len(),
            t.times_s.len()
        ),
    );
    p.require(
        t.times_s.windows(2).all(|w| w[1] > w[0]) && t.times_s.first().is_none_or(|&t0| t0 == 0.0),
        "trajectory.times_s",
        "must start at 0 and increase",
    );
    for (i, pt) in pts.iter().enumerate() {
        p.require(
            pt.len() == n,
            format!("trajectory.points_rad[{i}]"),
            format!("needs one value per joint ({n}), got {}", pt.len()),
        );
        for (jn, (q, j)) in pt.iter().zip(&f.joints).enumerate() {
            let [slo, shi] = j.limits.soft_position_rad;
            p.require(
                q.is_finite() && *q >= slo && *q <= shi,
                format!("trajectory.points_rad[{i}][{jn}]"),
                format!(
                    "{} rad is outside joint '{}''s soft limits [{}, {}]",
                    Num(*q),
                    j.name,
                    Num(slo),
                    Num(shi)
                ),
            );
        }
    }
    let acc = if trapezoid && t.blend_acceleration_rad_s2.is_empty() {
        f.joints
            .iter()
            .map(|j| j.limits.acceleration_rad_s2)
            .collect()
    } else {
        t.blend_acceleration_rad_s2.clone()
    };
    p.require(
        acc.len() == n,
        "trajectory.blend_acceleration_rad_s2",
        format!("needs one value per joint ({n})"),
    );
    for (a, j) in acc.iter().zip(&f.joints) {
        p.require(
            positive(*a) && *a <= j.limits.acceleration_rad_s2,
            "trajectory.blend_acceleration_rad_s2",
            format!(
                "{} rad/s² must be > 0 and within joint '{}''s limit {}",
                Num(*a),
                j.name,
                Num(j.limits.acceleration_rad_s2)
            ),
        );
    }
    // The plan the gateway makes of it: a blend acceleration too low for a segment has no
    // solution (book eq. 9.36/9.40).
    if p.list.is_empty() {
        let rows: Vec<&[f64]> = pts.iter().map(Vec::as_slice).collect();
        if let Err(e) = ViaPoints::new(&rows, &t.times_s, &acc) {
            p.add("trajectory", e.to_string());
        }
    }
    Some((pts.clone(), acc))
}
