//! The admittance closed loop on the 6-joint arm (tests/fixtures/urdf/arm6.urdf): the plant is
//! the same model (exact parameters), integrated by semi-implicit Euler in 0.25 ms substeps
//! with the controller's torque held over each 1 ms period; the push F acts on the tool
//! through Jᵀ F (10.41 with f = −F), and the sensor reads it (the robot-on-environment sign).

use std::sync::Arc;

use super::*;
use crate::model::{ChainModel, RobotModel};

const DT_S: f64 = 1e-3;
const SUB: usize = 4;
/// A pose away from the arm's singularities (elbow bent, wrist 2 off zero).
const Q0: [f64; 6] = [0.0, -1.2, 1.4, -1.5, -1.2, 0.0];

fn arm() -> Arc<dyn RobotModel> {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/urdf/arm6.urdf");
    Arc::new(ChainModel::from_urdf_file(&p, Some("tool0")).expect("fixture"))
}

fn gains(mass: f64, damping: f64, deadband: f64) -> AdmittanceGains {
    AdmittanceGains {
        kp_1_s2: [400.0; 6],
        kd_1_s: [40.0; 6],
        mass_kg: mass,
        damping_n_s_m: damping,
        deadband_n: deadband,
        tau_max_nm: vec![200.0; 6],
    }
}

/// Runs `secs` with the push `push(t)` (N, base frame, on the tool) and a sensor error
/// `noise(t)`; returns the tool position at every step.
fn run(
    c: &mut AdmittanceController,
    model: &Arc<dyn RobotModel>,
    secs: f64,
    push: &dyn Fn(f64) -> [f64; 3],
    noise: &dyn Fn(usize) -> [f64; 3],
) -> Vec<nalgebra::Vector3<f64>> {
    let mut q = Q0;
    let mut qd = [0.0; 6];
    let mut jac = nalgebra::Matrix6xX::zeros(6);
    let r = Reference::hold(&Q0).expect("ref");
    let mut out = JointCommand::zeros(6);
    let mut path = Vec::new();
    let steps = (secs / DT_S).round() as usize;
    for k in 0..steps {
        let t = k as f64 * DT_S;
        let f = push(t);
        let e = noise(k);
        let mut s = JointState::new(&q, &qd).expect("state");
        s.wrench = Some([
            -(f[0] + e[0]),
            -(f[1] + e[1]),
            -(f[2] + e[2]),
            0.0,
            0.0,
            0.0,
        ]);
        c.step(&s, &r, DT_S, &mut out).expect("step");
        let h = DT_S / SUB as f64;
        for _ in 0..SUB {
            model.jacobian(&q, &mut jac).expect("J");
            let mut tau = [0.0; 6];
            for j in 0..6 {
                tau[j] = out.tau_nm[j] + (0..3).map(|r| jac[(r, j)] * f[r]).sum::<f64>();
            }
            let mut qdd = [0.0; 6];
            model.forward_dynamics(&q, &qd, &tau, &mut qdd).expect("fd");
            for j in 0..6 {
                qd[j] += h * qdd[j];
                q[j] += h * qd[j];
            }
        }
        path.push(model.forward_kinematics(&q).expect("fk").translation.vector);
    }
    path
}

fn speed_at(path: &[nalgebra::Vector3<f64>], k: usize) -> nalgebra::Vector3<f64> {
    (path[k + 1] - path[k - 1]) / (2.0 * DT_S)
}

#[test]
fn follows_a_push_at_f_over_d_and_stops_within_m_over_d() {
    let model = arm();
    let (m, d, f0) = (4.0, 100.0, 2.0);
    let mut c = AdmittanceController::new(model.clone(), &gains(m, d, f0)).expect("gains");
    let f = [0.0, 20.0, 10.0];
    let (t_on, t_off) = (0.2, 0.8);
    let push = |t: f64| {
        if (t_on..t_off).contains(&t) {
            f
        } else {
            [0.0; 3]
        }
    };
    let path = run(&mut c, &model, 2.0, &push, &|_| [0.0; 3]);
    let fm = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
    let dir = nalgebra::Vector3::new(f[0], f[1], f[2]) / fm;
    // Steady state (10.48 with x_c'' = 0): x_c' = (|F| − f_0)/F_c along F.
    let v_ss = (fm - f0) / d;
    let tau_s = m / d;
    let k_ss = ((t_off - 0.01) / DT_S) as usize;
    let v = speed_at(&path, k_ss);
    assert!(
        (v.dot(&dir) - v_ss).abs() < 0.02 * v_ss,
        "speed along the push {} m/s, formula {v_ss}",
        v.dot(&dir)
    );
    assert!(
        (v - dir * v.dot(&dir)).norm() < 0.02 * v_ss,
        "sideways {v:?}"
    );
    // Released: x_c' = v_ss e^(−t/τ); one time constant after the release it is ≤ v_ss/e
    // (with 2 % for the inner loop's lag), and after 8 τ below 1 mm/s.
    let k_tau = ((t_off + tau_s) / DT_S) as usize;
    let v_tau = speed_at(&path, k_tau).norm();
    assert!(
        v_tau < v_ss * (-1.0f64).exp() * 1.02,
        "after one τ: {v_tau}"
    );
    let k_rest = ((t_off + 8.0 * tau_s) / DT_S) as usize;
    assert!(speed_at(&path, k_rest).norm() < 1e-3);
    // It stays: from 8 τ to the end (over a second) it moves less than 0.2 mm.
    let stay = (path[path.len() - 1] - path[k_rest]).norm();
    assert!(stay < 2e-4, "moved {stay} m after coming to rest");
    // The distance: v_ss over the push, plus v_ss τ of coasting, less the τ of speeding up.
    let moved = (path[path.len() - 1] - path[0]).dot(&dir);
    let expect = v_ss * (t_off - t_on);
    assert!(
        (moved - expect).abs() < 0.03 * expect,
        "moved {moved}, {expect}"
    );
    let Some(ControlReport::Admittance {
        settle_s: Some(settle),
        moved_mm,
        force_max_n,
        ..
    }) = c.report()
    else {
        panic!("no settle in {:?}", c.report());
    };
    // |x_c'| falls from v_ss to 1 mm/s in τ ln(v_ss / 1 mm/s), in the controller's discrete
    // steps (semi-implicit Euler: x_c' shrinks by 1 − Δt/τ per step).
    let steps = (v_ss / REST_SPEED_M_S).ln() / -(1.0 - DT_S / tau_s).ln();
    let t_settle = steps.ceil() * DT_S;
    assert!(
        (settle - t_settle).abs() < 2.0 * DT_S,
        "settle {settle} s, {t_settle}"
    );
    assert!((moved_mm - expect * 1e3).abs() < 0.03 * expect * 1e3);
    assert!((force_max_n - fm).abs() < 1e-9);
}

#[test]
fn no_push_no_motion_under_sensor_noise_inside_the_deadband() {
    let model = arm();
    let mut c = AdmittanceController::new(model.clone(), &gains(4.0, 100.0, 2.0)).expect("g");
    // ±1.5 N of alternating sensor error on every axis: |e| = 2.6 N would pass a 2 N deadband,
    // so it alternates axis by axis to stay under 2 N in magnitude.
    let noise = |k: usize| {
        let s = if k.is_multiple_of(2) { 1.0 } else { -1.0 };
        [1.1 * s, -1.1 * s, 0.9 * s]
    };
    let path = run(&mut c, &model, 2.0, &|_| [0.0; 3], &noise);
    let drift = (path[path.len() - 1] - path[0]).norm();
    assert!(drift < 1e-5, "drift {drift} m");
    match c.report() {
        Some(ControlReport::Admittance {
            moved_mm, settle_s, ..
        }) => {
            assert_eq!(moved_mm, 0.0);
            assert_eq!(settle_s, None);
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn refuses_bad_parameters() {
    let model = arm();
    for g in [
        gains(0.0, 100.0, 1.0),
        gains(4.0, -1.0, 1.0),
        gains(4.0, 100.0, f64::NAN),
    ] {
        assert!(AdmittanceController::new(model.clone(), &g).is_err());
    }
}
