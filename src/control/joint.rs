//! Joint-space controllers (book §10.1): PD, PD with gravity compensation, inverse dynamics.

use std::sync::Arc;

use serde::Deserialize;

use super::{ControlError, Controller, JointState, Reference, check_io, check_vec, fail, saturate};
use crate::joints::{JointCommand, MAX_JOINTS};
use crate::model::RobotModel;

/// Gains of the PD controllers (§10.1.1, §10.1.2).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PdGains {
    /// Position gains K_p, N·m/rad (N/m for prismatic joints), one per joint.
    pub kp_nm_rad: Vec<f64>,
    /// Velocity gains K_d, N·m·s/rad, one per joint.
    pub kd_nm_s_rad: Vec<f64>,
    /// Output saturation |τ| ≤ tau_max_nm, N·m, one per joint.
    pub tau_max_nm: Vec<f64>,
    /// `false`: variant A, u = K_p (q_r − q) − K_d q' (10.2, "high damping").
    /// `true`: variant B, u = K_p (q_r − q) + K_d (q_r' − q') (10.4).
    #[serde(default)]
    pub velocity_reference: bool,
}

impl PdGains {
    fn validate(&self, n: usize) -> Result<(), ControlError> {
        check_vec("kp_nm_rad", &self.kp_nm_rad, n, false)?;
        check_vec("kd_nm_s_rad", &self.kd_nm_s_rad, n, false)?;
        check_vec("tau_max_nm", &self.tau_max_nm, n, true)
    }
}

#[derive(Debug, Clone, Copy)]
struct PdArrays {
    n: usize,
    kp: [f64; MAX_JOINTS],
    kd: [f64; MAX_JOINTS],
    tau_max: [f64; MAX_JOINTS],
    velocity_reference: bool,
}

impl PdArrays {
    fn from(g: &PdGains, n: usize) -> Result<Self, ControlError> {
        if n > MAX_JOINTS {
            return Err(ControlError::Dimension {
                what: "gains",
                expected: MAX_JOINTS,
                got: n,
            });
        }
        g.validate(n)?;
        let mut a = Self {
            n,
            kp: [0.0; MAX_JOINTS],
            kd: [0.0; MAX_JOINTS],
            tau_max: [0.0; MAX_JOINTS],
            velocity_reference: g.velocity_reference,
        };
        a.kp[..n].copy_from_slice(&g.kp_nm_rad);
        a.kd[..n].copy_from_slice(&g.kd_nm_s_rad);
        a.tau_max[..n].copy_from_slice(&g.tau_max_nm);
        Ok(a)
    }

    /// PD law into `out` (before saturation), eqs. (10.2) / (10.4).
    fn pd(&self, s: &JointState, r: &Reference, out: &mut JointCommand) {
        for i in 0..self.n {
            let e = r.q[i] - s.q[i];
            let ed = if self.velocity_reference {
                r.qd[i] - s.qd[i]
            } else {
                -s.qd[i]
            };
            out.tau_nm[i] = self.kp[i] * e + self.kd[i] * ed;
        }
    }
}

/// PD position control (§10.1.1): one independent loop per joint, no model. Under gravity it
/// leaves the steady-state error K_p⁻¹ g(q) (eqs. (10.2) and (10.5) at rest; §10.1.2: "the
/// error is in general never zero").
#[derive(Debug, Clone)]
pub struct PdController {
    g: PdArrays,
}

impl PdController {
    /// A PD controller for `n` joints.
    pub fn new(n: usize, gains: &PdGains) -> Result<Self, ControlError> {
        Ok(Self {
            g: PdArrays::from(gains, n)?,
        })
    }
}

impl Controller for PdController {
    fn dof(&self) -> usize {
        self.g.n
    }

    fn step(
        &mut self,
        s: &JointState,
        r: &Reference,
        _dt_s: f64,
        out: &mut JointCommand,
    ) -> Result<(), ControlError> {
        let n = self.g.n;
        if let Err(e) = check_io(n, s, r) {
            return fail(out, n, e);
        }
        self.g.pd(s, r, out);
        saturate(out, n, &self.g.tau_max[..n])
    }
}

/// PD with gravity compensation (§10.1.2, eq. 10.7): u = K_p (q_r − q) − K_d q' + ĝ(q), with ĝ
/// evaluated at the measured q. (With `velocity_reference` the D term is K_d (q_r' − q').)
pub struct PdGravityController {
    g: PdArrays,
    model: Arc<dyn RobotModel>,
}

impl PdGravityController {
    /// `model` supplies ĝ(q); its dof sets the joint count.
    pub fn new(model: Arc<dyn RobotModel>, gains: &PdGains) -> Result<Self, ControlError> {
        Ok(Self {
            g: PdArrays::from(gains, model.dof())?,
            model,
        })
    }
}

impl Controller for PdGravityController {
    fn dof(&self) -> usize {
        self.g.n
    }

    fn step(
        &mut self,
        s: &JointState,
        r: &Reference,
        _dt_s: f64,
        out: &mut JointCommand,
    ) -> Result<(), ControlError> {
        let n = self.g.n;
        if let Err(e) = check_io(n, s, r) {
            return fail(out, n, e);
        }
        let mut grav = [0.0; MAX_JOINTS];
        if let Err(e) = self.model.gravity(s.q(), &mut grav[..n]) {
            return fail(out, n, e.into());
        }
        self.g.pd(s, r, out);
        for i in 0..n {
            out.tau_nm[i] += grav[i];
        }
        saturate(out, n, &self.g.tau_max[..n])
    }
}

/// Gains of the inverse-dynamics controller (§10.1.3). The loop is linearised, so the gains
/// act on accelerations: K_p in 1/s², K_d in 1/s (ω_n = √K_p, critical damping K_d = 2√K_p).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InverseDynamicsGains {
    /// Position gains K_p in 1/s², one per joint.
    pub kp_1_s2: Vec<f64>,
    /// Velocity gains K_d in 1/s, one per joint.
    pub kd_1_s: Vec<f64>,
    /// Output saturation per joint, N·m.
    pub tau_max_nm: Vec<f64>,
}

/// Inverse-dynamics (computed-torque) control in joint coordinates (§10.1.3):
/// y = q_r'' + K_p (q_r − q) + K_d (q_r' − q') (10.18), u = B̂(q) y + n̂(q, q') (10.14),
/// evaluated in one pass as the model's inverse dynamics at (q, q', y). With an exact model the
/// error obeys q~'' + K_d q~' + K_p q~ = 0 (10.19).
pub struct InverseDynamicsController {
    n: usize,
    kp: [f64; MAX_JOINTS],
    kd: [f64; MAX_JOINTS],
    tau_max: [f64; MAX_JOINTS],
    model: Arc<dyn RobotModel>,
}

impl InverseDynamicsController {
    /// `model` is the controller's model B̂, n̂ (it may differ from the real robot).
    pub fn new(
        model: Arc<dyn RobotModel>,
        gains: &InverseDynamicsGains,
    ) -> Result<Self, ControlError> {
        let n = model.dof();
        if n > MAX_JOINTS {
            return Err(ControlError::Dimension {
                what: "model",
                expected: MAX_JOINTS,
                got: n,
            });
        }
        check_vec("kp_1_s2", &gains.kp_1_s2, n, false)?;
        check_vec("kd_1_s", &gains.kd_1_s, n, false)?;
        check_vec("tau_max_nm", &gains.tau_max_nm, n, true)?;
        let mut c = Self {
            n,
            kp: [0.0; MAX_JOINTS],
            kd: [0.0; MAX_JOINTS],
            tau_max: [0.0; MAX_JOINTS],
            model,
        };
        c.kp[..n].copy_from_slice(&gains.kp_1_s2);
        c.kd[..n].copy_from_slice(&gains.kd_1_s);
        c.tau_max[..n].copy_from_slice(&gains.tau_max_nm);
        Ok(c)
    }
}

impl Controller for InverseDynamicsController {
    fn dof(&self) -> usize {
        self.n
    }

    fn step(
        &mut self,
        s: &JointState,
        r: &Reference,
        _dt_s: f64,
        out: &mut JointCommand,
    ) -> Result<(), ControlError> {
        let n = self.n;
        if let Err(e) = check_io(n, s, r) {
            return fail(out, n, e);
        }
        let mut y = [0.0; MAX_JOINTS];
        for i in 0..n {
            y[i] = r.qdd[i] + self.kp[i] * (r.q[i] - s.q[i]) + self.kd[i] * (r.qd[i] - s.qd[i]);
        }
        out.n = n;
        if let Err(e) = self
            .model
            .inverse_dynamics(s.q(), s.qd(), &y[..n], &mut out.tau_nm[..n])
        {
            return fail(out, n, e.into());
        }
        // u = B̂ y + n̂ (10.14), n̂ with the model's joint friction F_v q' (10.5): the rigid-body τ
        // leaves friction out, the controller compensates it.
        let mut fr = [0.0; MAX_JOINTS];
        if let Err(e) = self.model.friction(s.qd(), &mut fr[..n]) {
            return fail(out, n, e.into());
        }
        for i in 0..n {
            out.tau_nm[i] += fr[i];
        }
        saturate(out, n, &self.tau_max[..n])
    }
}

#[cfg(test)]
mod friction_tests {
    //! The model's τ is rigid-body only: the model-compensating controllers add its joint
    //! friction themselves, so their output differs from the frictionless model's by exactly
    //! friction(q̇).
    use super::*;
    use crate::control::{ForceController, ForceGains, TaskTarget};
    use crate::model::{Friction, TwoLinkArm, TwoLinkParams};

    fn arm(friction: bool) -> Arc<dyn RobotModel> {
        let mut p = TwoLinkParams::book(1.0, 0.8, 2.0, 1.0, 9.81);
        if friction {
            p.friction = [
                Friction {
                    viscous_nm_s_rad: 0.7,
                    coulomb_nm: 1.5,
                    smoothing_rad_s: 0.05,
                },
                Friction {
                    viscous_nm_s_rad: 0.2,
                    coulomb_nm: 0.4,
                    smoothing_rad_s: 0.05,
                },
            ];
        }
        Arc::new(TwoLinkArm::new(p).expect("valid"))
    }

    fn friction_at(qd: &[f64]) -> [f64; 2] {
        let mut fr = [0.0; 2];
        arm(true).friction(qd, &mut fr).expect("sizes");
        assert!(fr.iter().all(|f| f.abs() > 0.1), "{fr:?}");
        fr
    }

    #[test]
    fn inverse_dynamics_controller_adds_the_model_friction() {
        let gains = InverseDynamicsGains {
            kp_1_s2: vec![400.0, 400.0],
            kd_1_s: vec![40.0, 40.0],
            tau_max_nm: vec![1000.0, 1000.0],
        };
        let (q, qd) = ([0.3, 0.9], [0.8, -0.6]);
        let s = JointState::new(&q, &qd).expect("state");
        let r = Reference::hold(&[0.35, 0.8]).expect("reference");
        let mut out = [JointCommand::zeros(2), JointCommand::zeros(2)];
        for (k, friction) in [false, true].into_iter().enumerate() {
            let mut c = InverseDynamicsController::new(arm(friction), &gains).expect("gains");
            c.step(&s, &r, 1e-3, &mut out[k]).expect("step");
        }
        let fr = friction_at(&qd);
        for i in 0..2 {
            let d = out[1].tau_nm[i] - out[0].tau_nm[i];
            assert!((d - fr[i]).abs() < 1e-12, "joint {i}: {d} vs {}", fr[i]);
        }
    }

    #[test]
    fn force_controller_adds_the_model_friction() {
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
        let (q, qd) = ([0.3, 0.9], [0.8, -0.6]);
        let mut s = JointState::new(&q, &qd).expect("state");
        s.wrench = Some([5.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let mut r = Reference::hold(&q).expect("reference");
        r.task = Some(TaskTarget::at(
            arm(false).forward_kinematics(&[0.32, 0.85]).expect("fk"),
        ));
        r.wrench = Some([10.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let mut out = [JointCommand::zeros(2), JointCommand::zeros(2)];
        for (k, friction) in [false, true].into_iter().enumerate() {
            let mut c = ForceController::new(arm(friction), gains.clone()).expect("gains");
            c.step(&s, &r, 1e-3, &mut out[k]).expect("step");
        }
        let fr = friction_at(&qd);
        for i in 0..2 {
            let d = out[1].tau_nm[i] - out[0].tau_nm[i];
            assert!((d - fr[i]).abs() < 1e-9, "joint {i}: {d} vs {}", fr[i]);
        }
    }
}
