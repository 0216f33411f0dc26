//! Closed-loop tests: the book's two-link arm (ch. 5) as the plant, integrated by RK4 with the
//! controller output held constant over each 1 ms period (zero-order hold), as a real 1 kHz
//! loop would apply it.

use std::sync::Arc;

use nalgebra::Isometry3;

use super::*;
use crate::model::{RobotModel, TwoLinkArm, TwoLinkParams};

const DT_S: f64 = 1e-3;

fn book_arm() -> TwoLinkArm {
    TwoLinkArm::new(TwoLinkParams::book(1.0, 1.0, 1.0, 1.0, 9.81)).expect("valid")
}

/// External joint torques from the environment at a state (−Jᵀ f, 10.41) and the wrench f the
/// robot exerts on it.
type Contact<'a> = &'a dyn Fn(&TwoLinkArm, [f64; 2]) -> ([f64; 2], [f64; 6]);

fn no_contact(_: &TwoLinkArm, _: [f64; 2]) -> ([f64; 2], [f64; 6]) {
    ([0.0; 2], [0.0; 6])
}

/// q̈ of the plant for applied torque u at (q, q̇).
fn accel(plant: &TwoLinkArm, q: [f64; 2], qd: [f64; 2], u: [f64; 2], contact: Contact) -> [f64; 2] {
    let (ext, _) = contact(plant, q);
    let tau = [u[0] + ext[0], u[1] + ext[1]];
    let mut qdd = [0.0; 2];
    plant
        .forward_dynamics(&q, &qd, &tau, &mut qdd)
        .expect("plant");
    qdd
}

/// One RK4 step of length `dt` with u held constant.
fn rk4(
    plant: &TwoLinkArm,
    q: &mut [f64; 2],
    qd: &mut [f64; 2],
    u: [f64; 2],
    dt: f64,
    contact: Contact,
) {
    let add = |a: [f64; 2], b: [f64; 2], h: f64| [a[0] + h * b[0], a[1] + h * b[1]];
    let k1v = *qd;
    let k1a = accel(plant, *q, *qd, u, contact);
    let k2v = add(*qd, k1a, dt / 2.0);
    let k2a = accel(plant, add(*q, k1v, dt / 2.0), k2v, u, contact);
    let k3v = add(*qd, k2a, dt / 2.0);
    let k3a = accel(plant, add(*q, k2v, dt / 2.0), k3v, u, contact);
    let k4v = add(*qd, k3a, dt);
    let k4a = accel(plant, add(*q, k3v, dt), k4v, u, contact);
    for i in 0..2 {
        q[i] += dt / 6.0 * (k1v[i] + 2.0 * k2v[i] + 2.0 * k3v[i] + k4v[i]);
        qd[i] += dt / 6.0 * (k1a[i] + 2.0 * k2a[i] + 2.0 * k3a[i] + k4a[i]);
    }
}

/// Run `ctrl` for `t_end` s. `reference(t)` gives the reference; returns the final state and
/// the tracking errors q_r − q sampled every step.
fn simulate(
    plant: &TwoLinkArm,
    ctrl: &mut dyn Controller,
    q0: [f64; 2],
    t_end: f64,
    reference: &dyn Fn(f64) -> Reference,
    contact: Contact,
) -> ([f64; 2], [f64; 2], Vec<[f64; 2]>) {
    let (mut q, mut qd) = (q0, [0.0; 2]);
    let mut errors = Vec::new();
    let mut out = JointCommand::zeros(2);
    let steps = (t_end / DT_S).round() as usize;
    for k in 0..steps {
        let t = k as f64 * DT_S;
        let r = reference(t);
        let mut s = JointState::new(&q, &qd).expect("state");
        s.wrench = Some(contact(plant, q).1);
        ctrl.step(&s, &r, DT_S, &mut out).expect("step");
        errors.push([r.q[0] - q[0], r.q[1] - q[1]]);
        rk4(
            plant,
            &mut q,
            &mut qd,
            [out.tau_nm[0], out.tau_nm[1]],
            DT_S,
            contact,
        );
    }
    (q, qd, errors)
}

fn pd_gains(velocity_reference: bool) -> PdGains {
    PdGains {
        kp_nm_rad: vec![300.0, 150.0],
        kd_nm_s_rad: vec![60.0, 30.0],
        tau_max_nm: vec![1000.0, 1000.0],
        velocity_reference,
    }
}

#[test]
fn pd_under_gravity_leaves_g_over_kp() {
    // §10.1.1, eqs. (10.2) and (10.5) at rest: K_p q~ = g(q), so q~_ss = K_p⁻¹ g(q_ss).
    let plant = book_arm();
    let mut c = PdController::new(2, &pd_gains(false)).expect("gains");
    let q_r = [0.4, 0.3];
    let r = Reference::hold(&q_r).expect("ref");
    let (q, qd, _) = simulate(&plant, &mut c, q_r, 20.0, &|_| r, &no_contact);
    assert!(
        qd[0].abs() < 1e-9 && qd[1].abs() < 1e-9,
        "not at rest: {qd:?}"
    );
    let g = plant.g_vector(q);
    let kp = [300.0, 150.0];
    for i in 0..2 {
        let e = q_r[i] - q[i];
        assert!(e.abs() > 1e-3, "PD alone must leave an error");
        assert!(
            (e - g[i] / kp[i]).abs() < 1e-9,
            "joint {i}: e {e} vs g/Kp {}",
            g[i] / kp[i]
        );
    }
}

#[test]
fn pd_with_gravity_compensation_removes_the_error() {
    // §10.1.2 (10.7).
    let plant = book_arm();
    let model: Arc<dyn RobotModel> = Arc::new(book_arm());
    let mut c = PdGravityController::new(model, &pd_gains(false)).expect("gains");
    let q_r = [0.4, 0.3];
    let r = Reference::hold(&q_r).expect("ref");
    let (q, _, _) = simulate(&plant, &mut c, [0.0, 0.0], 20.0, &|_| r, &no_contact);
    assert!(
        (q[0] - q_r[0]).abs() < 1e-8 && (q[1] - q_r[1]).abs() < 1e-8,
        "{q:?}"
    );
}

fn id_gains() -> InverseDynamicsGains {
    InverseDynamicsGains {
        kp_1_s2: vec![400.0, 400.0],
        kd_1_s: vec![40.0, 40.0],
        tau_max_nm: vec![1000.0, 1000.0],
    }
}

fn track(model: TwoLinkArm) -> (f64, f64) {
    let plant = book_arm();
    let traj = SyncTrapezoid::new(&[0.0, 0.0], &[1.2, -0.8], &[1.0, 1.0], &[2.0, 2.0], None)
        .expect("plan");
    let mut c = InverseDynamicsController::new(Arc::new(model), &id_gains()).expect("gains");
    let t_end = traj.duration_s() + 0.5;
    let reference = |t: f64| {
        let mut r = Reference::zeros(2).expect("ref");
        r.sample_from(&traj, t).expect("sample");
        r
    };
    let (_, _, errs) = simulate(&plant, &mut c, [0.0, 0.0], t_end, &reference, &no_contact);
    let sq: f64 = errs.iter().map(|e| e[0] * e[0] + e[1] * e[1]).sum();
    let rms = (sq / (2 * errs.len()) as f64).sqrt();
    let max = errs
        .iter()
        .flat_map(|e| [e[0].abs(), e[1].abs()])
        .fold(0.0, f64::max);
    (rms, max)
}

#[test]
fn inverse_dynamics_tracks_trapezoid_with_exact_model() {
    // §10.1.3: exact model, error dynamics (10.19) start at zero and stay small.
    let (rms, max) = track(book_arm());
    eprintln!("exact model: rms {rms:.3e} rad, max {max:.3e} rad");
    assert!(rms < 1e-3, "rms {rms}");
    assert!(max < 1e-3, "max {max}");
}

#[test]
fn inverse_dynamics_with_20_percent_mass_error_stays_bounded() {
    let mut p = TwoLinkParams::book(1.0, 1.0, 1.2, 1.2, 9.81);
    p.r1_m = 0.5;
    p.r2_m = 0.5;
    let (rms, max) = track(TwoLinkArm::new(p).expect("valid"));
    // Measured: rms ≈ 7.5e-3 rad, max ≈ 1.6e-2 rad. The mismatch enters as the disturbance
    // 0.2 (B q̈ + n), mostly the 20 % gravity error, which the K_p = 400 1/s² loop leaves
    // as an error of order 0.2 g / (B K_p).
    assert!(rms < 1.5e-2 && max < 3e-2, "rms {rms} max {max}");
    eprintln!("20 % mass error: rms {rms:.3e} rad, max {max:.3e} rad");
}

#[test]
fn inverse_dynamics_decouples_joints() {
    // A reference step on joint 1 only must leave joint 2's error at ~0 (§10.1.3: with an
    // exact model, (10.14) + (10.18) make the loop linear and decoupled);
    // what remains (≈ 1.8e-4 rad for a 0.3 rad step) is the 1 ms zero-order hold, not the law.
    let plant = book_arm();
    let mut c = InverseDynamicsController::new(Arc::new(book_arm()), &id_gains()).expect("gains");
    let r = Reference::hold(&[0.3, 0.5]).expect("ref");
    let (_, _, errs) = simulate(&plant, &mut c, [0.0, 0.5], 1.0, &|_| r, &no_contact);
    let max2 = errs.iter().map(|e| e[1].abs()).fold(0.0, f64::max);
    assert!(max2 < 5e-4, "joint 2 disturbed by {max2}");
    assert!(errs.last().map(|e| e[0].abs() < 1e-4).unwrap_or(false));
}

fn task_reference(x: f64, y: f64) -> Reference {
    let mut r = Reference::zeros(2).expect("ref");
    r.task = Some(TaskTarget::at(Isometry3::translation(x, y, 0.0)));
    r
}

#[test]
fn jacobian_transpose_with_gravity_reaches_target() {
    // §10.2.3 (10.29, 10.30).
    let plant = book_arm();
    let model: Arc<dyn RobotModel> = Arc::new(book_arm());
    let gains = TaskGains {
        kp_task: [200.0, 200.0, 0.0, 0.0, 0.0, 0.0],
        kd_task: [30.0, 30.0, 0.0, 0.0, 0.0, 0.0],
        axes: [true, true, false, false, false, false],
        gravity_compensation: true,
        tau_max_nm: vec![500.0, 500.0],
    };
    let mut c = JacobianTransposeController::new(model, gains).expect("gains");
    let r = task_reference(0.8, 1.2);
    let (q, _, _) = simulate(&plant, &mut c, [0.3, 1.2], 15.0, &|_| r, &no_contact);
    let p = plant.fk(q);
    assert!(
        (p[0] - 0.8).abs() < 1e-6 && (p[1] - 1.2).abs() < 1e-6,
        "{p:?}"
    );
}

#[test]
fn inverse_jacobian_reaches_target_and_refuses_singularity() {
    // §10.2.2 (10.26, 10.27) plus damping and ĝ.
    let plant = book_arm();
    let model: Arc<dyn RobotModel> = Arc::new(book_arm());
    let gains = task::InverseJacobianGains {
        kp_nm_rad: vec![200.0, 100.0],
        kd_nm_s_rad: vec![40.0, 20.0],
        axes: [true, true, false, false, false, false],
        gravity_compensation: true,
        min_pivot: 1e-3,
        tau_max_nm: vec![500.0, 500.0],
    };
    let mut c = InverseJacobianController::new(model, &gains).expect("gains");
    let r = task_reference(0.8, 1.2);
    let (q, _, _) = simulate(&plant, &mut c, [0.3, 1.2], 15.0, &|_| r, &no_contact);
    let p = plant.fk(q);
    assert!(
        (p[0] - 0.8).abs() < 1e-6 && (p[1] - 1.2).abs() < 1e-6,
        "{p:?}"
    );
    // Stretched arm (θ2 = 0): singular, refuse with zero output.
    let s = JointState::new(&[0.2, 0.0], &[0.0, 0.0]).expect("state");
    let mut out = JointCommand::zeros(2);
    out.tau_nm[0] = 9.0;
    assert!(matches!(
        c.step(&s, &r, DT_S, &mut out),
        Err(ControlError::SingularJacobian(_))
    ));
    assert_eq!(out.tau(), &[0.0, 0.0]);
}

#[test]
fn force_control_holds_contact_force_against_spring_wall() {
    // §10.3: wall x = 1.2 m, stiffness 5000 N/m; command 20 N along +x; y held at 0.6 m.
    let plant = book_arm();
    let (x_wall, k_wall, f_ref) = (1.2, 5000.0, 20.0);
    let wall = move |arm: &TwoLinkArm, q: [f64; 2]| {
        let p = arm.fk(q);
        let fx = if p[0] > x_wall {
            k_wall * (p[0] - x_wall)
        } else {
            0.0
        };
        // The robot pushes the wall with +fx; the wall pushes back: τ_ext = −Jᵀ f (10.41).
        let t = arm.statics(q, [fx, 0.0]);
        ([-t[0], -t[1]], [fx, 0.0, 0.0, 0.0, 0.0, 0.0])
    };
    let model: Arc<dyn RobotModel> = Arc::new(book_arm());
    let gains = ForceGains {
        axes: [true, true, false, false, false, false],
        force_axes: [true, false, false, false, false, false],
        kp_1_s2: [2500.0, 2500.0, 0.0, 0.0, 0.0, 0.0],
        kd_1_s: [100.0, 100.0, 0.0, 0.0, 0.0, 0.0],
        bc_kg: [50.0, 1.0, 1.0, 1.0, 1.0, 1.0],
        fc_n_s_m: [1000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        min_pivot: 1e-3,
        tau_max_nm: vec![500.0, 500.0],
    };
    let mut c = ForceController::new(model, gains).expect("gains");
    let mut r = task_reference(1.25, 0.6);
    r.wrench = Some([f_ref, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let q0 = plant.ik(1.15, 0.6).expect("reachable").theta2_negative;
    let (q, qd, _) = simulate(&plant, &mut c, q0, 6.0, &|_| r, &wall);
    let (_, f) = wall(&plant, q);
    let p = plant.fk(q);
    assert!((f[0] - f_ref).abs() < 0.01 * f_ref, "force {} N", f[0]);
    assert!((p[1] - 0.6).abs() < 1e-4, "y {}", p[1]);
    assert!(qd[0].abs() < 1e-3 && qd[1].abs() < 1e-3);
    // Without a wrench measurement it refuses.
    let s = JointState::new(&q, &qd).expect("state");
    let mut out = JointCommand::zeros(2);
    assert!(matches!(
        c.step(&s, &r, DT_S, &mut out),
        Err(ControlError::MissingInput(_))
    ));
}

#[test]
fn gains_deserialize_and_validate() {
    let g: PdGains = toml::from_str(
        "kp_nm_rad = [1.0, 2.0]\nkd_nm_s_rad = [0.1, 0.2]\ntau_max_nm = [5.0, 5.0]\n",
    )
    .expect("toml");
    assert!(PdController::new(2, &g).is_ok());
    match PdController::new(3, &g) {
        Err(ControlError::InvalidParam { field, .. }) => assert_eq!(field, "kp_nm_rad"),
        _ => panic!("expected an error"),
    }
    let bad = PdGains {
        kp_nm_rad: vec![1.0, f64::NAN],
        ..g
    };
    match PdController::new(2, &bad) {
        Err(ControlError::InvalidParam { field, .. }) => assert_eq!(field, "kp_nm_rad[1]"),
        _ => panic!("expected an error"),
    }
    assert!(
        toml::from_str::<InverseDynamicsGains>(
            "kp_1_s2 = [1.0]\nkd_1_s = [1.0]\ntau_max_nm = [1.0]\nx = 1\n"
        )
        .is_err()
    );
}

#[test]
fn wrong_sizes_and_nan_give_errors_and_zero_output() {
    let mut c = PdController::new(2, &pd_gains(true)).expect("gains");
    let s = JointState::new(&[0.0; 3], &[0.0; 3]).expect("state");
    let r = Reference::hold(&[0.0, 0.0]).expect("ref");
    let mut out = JointCommand::zeros(2);
    out.tau_nm[0] = 3.0;
    assert!(c.step(&s, &r, DT_S, &mut out).is_err());
    assert_eq!(out.tau(), &[0.0, 0.0]);
    let s = JointState::new(&[f64::NAN, 0.0], &[0.0, 0.0]).expect("state");
    assert!(matches!(
        c.step(&s, &r, DT_S, &mut out),
        Err(ControlError::NonFinite(0))
    ));
    let mut id = InverseDynamicsController::new(Arc::new(book_arm()), &id_gains()).expect("gains");
    assert!(id.step(&s, &r, DT_S, &mut out).is_err());
    // Saturation holds exactly.
    let mut big = PdController::new(
        2,
        &PdGains {
            tau_max_nm: vec![1.5, 2.5],
            ..pd_gains(false)
        },
    )
    .expect("gains");
    let s = JointState::new(&[0.0, 0.0], &[0.0, 0.0]).expect("state");
    let r = Reference::hold(&[10.0, -10.0]).expect("ref");
    big.step(&s, &r, DT_S, &mut out).expect("step");
    assert_eq!(out.tau(), &[1.5, -2.5]);
}

#[test]
fn pd_with_velocity_reference_lags_less_than_high_damping_pd() {
    // §10.1.1: variant B (10.4) has less damping on the move than variant A (10.2). Use the
    // gravity-compensated form so that only the D term differs.
    let plant = book_arm();
    let traj =
        SyncTrapezoid::new(&[0.0, 0.0], &[1.0, 0.5], &[1.0, 1.0], &[2.0, 2.0], None).expect("plan");
    let reference = |t: f64| {
        let mut r = Reference::zeros(2).expect("ref");
        r.sample_from(&traj, t).expect("sample");
        r
    };
    let mut lag = [0.0; 2];
    for (k, vref) in [false, true].into_iter().enumerate() {
        let mut c = PdGravityController::new(Arc::new(book_arm()), &pd_gains(vref)).expect("gains");
        let (_, _, errs) = simulate(
            &plant,
            &mut c,
            [0.0, 0.0],
            traj.duration_s(),
            &reference,
            &no_contact,
        );
        // Error at mid-move (cruise phase) on joint 1.
        lag[k] = errs[errs.len() / 2][0].abs();
    }
    assert!(lag[1] < 0.5 * lag[0], "lag A {} vs B {}", lag[0], lag[1]);
}

#[test]
fn task_space_inverse_dynamics_without_force_axes_reaches_target() {
    // With no force axes the force controller is §10.2.4's inverse-dynamics control in
    // external coordinates (10.31–10.40).
    let plant = book_arm();
    let gains = ForceGains {
        axes: [true, true, false, false, false, false],
        force_axes: [false; 6],
        kp_1_s2: [100.0, 100.0, 0.0, 0.0, 0.0, 0.0],
        kd_1_s: [20.0, 20.0, 0.0, 0.0, 0.0, 0.0],
        bc_kg: [1.0; 6],
        fc_n_s_m: [0.0; 6],
        min_pivot: 1e-3,
        tau_max_nm: vec![500.0, 500.0],
    };
    let mut c = ForceController::new(Arc::new(book_arm()), gains).expect("gains");
    let r = task_reference(0.8, 1.2);
    let (q, _, _) = simulate(&plant, &mut c, [0.3, 1.2], 3.0, &|_| r, &no_contact);
    let p = plant.fk(q);
    assert!(
        (p[0] - 0.8).abs() < 1e-6 && (p[1] - 1.2).abs() < 1e-6,
        "{p:?}"
    );
}
