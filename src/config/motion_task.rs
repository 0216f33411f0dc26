//! The validation of `[controller]` for the task-space kinds, `task_space` (book §10.2.4) and
//! `admittance` (§10.3.2, hand-guiding): gains per task axis [x, y, z, rx, ry, rz] in
//! `task_kp_1_s2` and `task_kd_1_s`, and the admittance's virtual mass, damping and deadband.

use crate::config::{ConfigFile, ControllerConfig, ControllerSpec, Problems};

/// Whether `kind` is one of these.
pub(super) fn is_task_kind(kind: &str) -> bool {
    matches!(kind, "task_space" | "admittance")
}

/// The keys only these kinds use, refused for the others.
pub(super) fn refuse_task_keys(c: &ControllerConfig, p: &mut Problems) {
    for (key, given) in [
        ("task_kp_1_s2", c.task_kp_1_s2.is_some()),
        ("task_kd_1_s", c.task_kd_1_s.is_some()),
        ("admittance_mass_kg", c.admittance_mass_kg.is_some()),
        (
            "admittance_damping_n_s_m",
            c.admittance_damping_n_s_m.is_some(),
        ),
        ("admittance_deadband_n", c.admittance_deadband_n.is_some()),
    ] {
        let fits = is_task_kind(&c.kind) && (c.kind == "admittance" || !key.starts_with("adm"));
        if given && !fits {
            p.add(
                format!("controller.{key}"),
                format!("is not used by kind = \"{}\"", c.kind),
            );
        }
    }
}

/// Six finite values ≥ 0, one per task axis.
fn axes(p: &mut Problems, key: &str, v: &Option<Vec<f64>>) -> Option<[f64; 6]> {
    let key = format!("controller.{key}");
    let Some(v) = v else {
        p.add(
            key,
            "is needed: one gain per task axis [x, y, z, rx, ry, rz]",
        );
        return None;
    };
    let ok = v.iter().all(|x| x.is_finite() && *x >= 0.0);
    p.require(ok, &key, "values must be finite and ≥ 0");
    match <[f64; 6]>::try_from(v.as_slice()) {
        Ok(a) if ok => Some(a),
        Ok(_) => None,
        Err(_) => {
            p.add(
                key,
                format!("needs 6 values [x, y, z, rx, ry, rz], got {}", v.len()),
            );
            None
        }
    }
}

/// A value > 0 (`required`), or ≥ 0 with a default of 0.
fn scalar(p: &mut Problems, key: &str, v: Option<f64>, required: bool) -> Option<f64> {
    let key = format!("controller.{key}");
    match v {
        None if required => {
            p.add(key, "is needed for kind = \"admittance\"");
            None
        }
        None => Some(0.0),
        Some(x) if x.is_finite() && (x > 0.0 || (!required && x >= 0.0)) => Some(x),
        Some(x) => {
            let what = if required { "> 0" } else { "≥ 0" };
            p.add(key, format!("must be finite and {what}, got {x}"));
            None
        }
    }
}

/// The spec of a task-space kind (the caller has checked the kind and the joint gains).
pub(super) fn controller(
    f: &ConfigFile,
    tau_max_nm: Vec<f64>,
    p: &mut Problems,
) -> Option<ControllerSpec> {
    let c = &f.controller;
    // The task-space loop solves with J square (book §10.2.4: J must be square).
    p.require(
        f.joints.len() == 6,
        "controller.kind",
        format!(
            "kind = \"{}\" needs 6 joints (a square Jacobian, book §10.2.4), the config has {}",
            c.kind,
            f.joints.len()
        ),
    );
    let kp = axes(p, "task_kp_1_s2", &c.task_kp_1_s2);
    let kd = axes(p, "task_kd_1_s", &c.task_kd_1_s);
    if c.kind == "task_space" {
        return Some(ControllerSpec::TaskSpace {
            kp_1_s2: kp?,
            kd_1_s: kd?,
            tau_max_nm,
        });
    }
    let mass = scalar(p, "admittance_mass_kg", c.admittance_mass_kg, true);
    let damping = scalar(
        p,
        "admittance_damping_n_s_m",
        c.admittance_damping_n_s_m,
        true,
    );
    let deadband = scalar(p, "admittance_deadband_n", c.admittance_deadband_n, false);
    p.require(
        f.ft.is_some(),
        "controller.kind",
        "kind = \"admittance\" needs the tool's force/torque sensor: add [ft]",
    );
    Some(ControllerSpec::Admittance {
        kp_1_s2: kp?,
        kd_1_s: kd?,
        mass_kg: mass?,
        damping_n_s_m: damping?,
        deadband_n: deadband?,
        tau_max_nm,
    })
}
