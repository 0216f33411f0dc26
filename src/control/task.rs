//! Task-space (external-coordinate) controllers (book §10.2). The pose error is the 6-vector
//! of [`super::pose_error`]; `axes` selects which task rows are controlled (e.g. x and y only
//! for the planar two-link arm).

use std::sync::Arc;

use nalgebra::Matrix6xX;
use serde::Deserialize;

use super::{
    ControlError, Controller, JointState, Reference, check_io, check_vec, fail, pose_error,
    saturate, selected_axes, solve_selected,
};
use crate::joints::{JointCommand, MAX_JOINTS};
use crate::model::RobotModel;

fn all_axes() -> [bool; 6] {
    [true; 6]
}

/// Gains of the Jacobian-transpose controller (§10.2.1, §10.2.3).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskGains {
    /// Virtual spring K_p per task axis: N/m for x, y, z; N·m/rad for the rotations.
    pub kp_task: [f64; 6],
    /// Virtual damper K_d per task axis: N·s/m, N·m·s/rad (10.29); zeros give plain 10.22.
    #[serde(default)]
    pub kd_task: [f64; 6],
    /// Which task axes are controlled (others get zero force); default all six.
    #[serde(default = "all_axes")]
    pub axes: [bool; 6],
    /// Add ĝ(q) (10.30).
    #[serde(default)]
    pub gravity_compensation: bool,
    /// Output saturation per joint, N·m.
    pub tau_max_nm: Vec<f64>,
}

/// Control by the transposed Jacobian: f = K_p x~ − K_d J q' (10.22, 10.29), u = Jᵀ f (+ ĝ)
/// (10.23, 10.30). Needs `reference.task`.
pub struct JacobianTransposeController {
    gains: TaskGains,
    tau_max: [f64; MAX_JOINTS],
    model: Arc<dyn RobotModel>,
    jac: Matrix6xX<f64>,
}

impl JacobianTransposeController {
    /// Build for `model`.
    pub fn new(model: Arc<dyn RobotModel>, gains: TaskGains) -> Result<Self, ControlError> {
        let n = model.dof();
        if n > MAX_JOINTS {
            return Err(ControlError::Dimension {
                what: "model",
                expected: MAX_JOINTS,
                got: n,
            });
        }
        check_vec("kp_task", &gains.kp_task, 6, false)?;
        check_vec("kd_task", &gains.kd_task, 6, false)?;
        check_vec("tau_max_nm", &gains.tau_max_nm, n, true)?;
        let mut tau_max = [0.0; MAX_JOINTS];
        tau_max[..n].copy_from_slice(&gains.tau_max_nm);
        Ok(Self {
            gains,
            tau_max,
            model,
            jac: Matrix6xX::zeros(n),
        })
    }

    fn compute(
        &mut self,
        s: &JointState,
        r: &Reference,
        out: &mut JointCommand,
    ) -> Result<(), ControlError> {
        let n = self.model.dof();
        check_io(n, s, r)?;
        let target = r.task.ok_or(ControlError::MissingInput("reference.task"))?;
        let x = self.model.forward_kinematics(s.q())?;
        self.model.jacobian(s.q(), &mut self.jac)?;
        let e = pose_error(&target.pose, &x);
        let mut f = [0.0; 6];
        for k in 0..6 {
            if !self.gains.axes[k] {
                continue;
            }
            let mut xd = 0.0;
            for j in 0..n {
                xd += self.jac[(k, j)] * s.qd[j];
            }
            f[k] = self.gains.kp_task[k] * e[k] - self.gains.kd_task[k] * xd;
        }
        for j in 0..n {
            let mut t = 0.0;
            for k in 0..6 {
                t += self.jac[(k, j)] * f[k];
            }
            out.tau_nm[j] = t;
        }
        if self.gains.gravity_compensation {
            let mut g = [0.0; MAX_JOINTS];
            self.model.gravity(s.q(), &mut g[..n])?;
            for j in 0..n {
                out.tau_nm[j] += g[j];
            }
        }
        Ok(())
    }
}

impl Controller for JacobianTransposeController {
    fn dof(&self) -> usize {
        self.model.dof()
    }

    fn step(
        &mut self,
        s: &JointState,
        r: &Reference,
        _dt_s: f64,
        out: &mut JointCommand,
    ) -> Result<(), ControlError> {
        let n = self.model.dof();
        match self.compute(s, r, out) {
            Ok(()) => saturate(out, n, &self.tau_max[..n]),
            Err(e) => fail(out, n, e),
        }
    }
}

fn default_min_pivot() -> f64 {
    1e-4
}

/// Gains of the inverse-Jacobian controller (§10.2.2).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InverseJacobianGains {
    /// Joint-space spring K_p, N·m/rad per joint (10.27).
    pub kp_nm_rad: Vec<f64>,
    /// Joint damping K_d, N·m·s/rad per joint: u gets −K_d q' (not in 10.27, which has no
    /// damping; default zeros).
    #[serde(default)]
    pub kd_nm_s_rad: Vec<f64>,
    /// Task axes used; their count must equal the number of joints (square J).
    #[serde(default = "all_axes")]
    pub axes: [bool; 6],
    /// Add ĝ(q) (not in 10.27; default false).
    #[serde(default)]
    pub gravity_compensation: bool,
    /// Smallest acceptable pivot of the selected J (singularity guard, book ch. 5).
    #[serde(default = "default_min_pivot")]
    pub min_pivot: f64,
    /// Output saturation per joint, N·m.
    pub tau_max_nm: Vec<f64>,
}

/// Control by the inverse Jacobian: q~ = J⁻¹(q) x~ (10.26), u = K_p q~ (10.27) (− K_d q' + ĝ
/// when configured). Near a singularity it refuses ([`ControlError::SingularJacobian`], zero
/// output) instead of sending huge torques.
pub struct InverseJacobianController {
    n: usize,
    kp: [f64; MAX_JOINTS],
    kd: [f64; MAX_JOINTS],
    tau_max: [f64; MAX_JOINTS],
    axes: [bool; 6],
    gravity_compensation: bool,
    min_pivot: f64,
    model: Arc<dyn RobotModel>,
    jac: Matrix6xX<f64>,
}

impl InverseJacobianController {
    /// Build for `model`; the number of selected axes must equal its dof.
    pub fn new(
        model: Arc<dyn RobotModel>,
        gains: &InverseJacobianGains,
    ) -> Result<Self, ControlError> {
        let n = model.dof();
        let (_, m) = selected_axes(&gains.axes);
        if m != n {
            return Err(ControlError::InvalidParam {
                field: "axes".to_string(),
                reason: format!("{m} task axes selected for {n} joints: J must be square"),
            });
        }
        check_vec("kp_nm_rad", &gains.kp_nm_rad, n, false)?;
        let kd = if gains.kd_nm_s_rad.is_empty() {
            vec![0.0; n]
        } else {
            gains.kd_nm_s_rad.clone()
        };
        check_vec("kd_nm_s_rad", &kd, n, false)?;
        check_vec("tau_max_nm", &gains.tau_max_nm, n, true)?;
        if !(gains.min_pivot > 0.0) || !gains.min_pivot.is_finite() {
            return Err(ControlError::InvalidParam {
                field: "min_pivot".to_string(),
                reason: "must be finite and > 0".to_string(),
            });
        }
        let mut c = Self {
            n,
            kp: [0.0; MAX_JOINTS],
            kd: [0.0; MAX_JOINTS],
            tau_max: [0.0; MAX_JOINTS],
            axes: gains.axes,
            gravity_compensation: gains.gravity_compensation,
            min_pivot: gains.min_pivot,
            model,
            jac: Matrix6xX::zeros(n),
        };
        c.kp[..n].copy_from_slice(&gains.kp_nm_rad);
        c.kd[..n].copy_from_slice(&kd);
        c.tau_max[..n].copy_from_slice(&gains.tau_max_nm);
        Ok(c)
    }

    fn compute(
        &mut self,
        s: &JointState,
        r: &Reference,
        out: &mut JointCommand,
    ) -> Result<(), ControlError> {
        let n = self.n;
        check_io(n, s, r)?;
        let target = r.task.ok_or(ControlError::MissingInput("reference.task"))?;
        let x = self.model.forward_kinematics(s.q())?;
        self.model.jacobian(s.q(), &mut self.jac)?;
        let e = pose_error(&target.pose, &x);
        let (rows, m) = selected_axes(&self.axes);
        let mut dq = [0.0; 6];
        solve_selected(&self.jac, &rows[..m], &e, self.min_pivot, &mut dq[..n])?;
        for j in 0..n {
            out.tau_nm[j] = self.kp[j] * dq[j] - self.kd[j] * s.qd[j];
        }
        if self.gravity_compensation {
            let mut g = [0.0; MAX_JOINTS];
            self.model.gravity(s.q(), &mut g[..n])?;
            for j in 0..n {
                out.tau_nm[j] += g[j];
            }
        }
        Ok(())
    }
}

impl Controller for InverseJacobianController {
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
        match self.compute(s, r, out) {
            Ok(()) => saturate(out, n, &self.tau_max[..n]),
            Err(e) => fail(out, n, e),
        }
    }
}

/// Task-space tracking of a joint trajectory mapped through the kinematics: the reference is
/// x_r = k(q_r), x_r' = J(q_r) q_r' (10.33) and x_r'' = J(q_r) q_r'' + J'(q_r, q_r') q_r'
/// (10.34), tracked by inverse-dynamics control in external coordinates, u = B̂ y + n̂ (10.31)
/// with y from (10.40) (the [`super::ForceController`] with no force axes). With an exact
/// model the tool's pose error obeys x~'' + K_d x~' + K_p x~ = 0 (10.38) on every axis.
///
/// It measures the tool position error |p_r − p| at every step ([`super::ControlReport::TaskSpace`]).
pub struct TaskSpaceTracker {
    n: usize,
    inner: super::ForceController,
    model: Arc<dyn RobotModel>,
    jac: Matrix6xX<f64>,
    jac_ahead: Matrix6xX<f64>,
    err_max_m: f64,
    err_sq_sum_m2: f64,
    steps: u64,
}

/// Step of the finite difference for J'(q_r, q_r') q_r', s.
const JDOT_H_S: f64 = 1e-6;

impl TaskSpaceTracker {
    /// Build for `model` (J must be square: six joints) with the inner loop's gains K_p (1/s²)
    /// and K_d (1/s) per task axis [x, y, z, rx, ry, rz].
    pub fn new(
        model: Arc<dyn RobotModel>,
        kp_1_s2: [f64; 6],
        kd_1_s: [f64; 6],
        tau_max_nm: &[f64],
    ) -> Result<Self, ControlError> {
        let n = model.dof();
        let gains = super::ForceGains {
            axes: [true; 6],
            force_axes: [false; 6],
            kp_1_s2,
            kd_1_s,
            bc_kg: [0.0; 6],
            fc_n_s_m: [0.0; 6],
            min_pivot: default_min_pivot(),
            tau_max_nm: tau_max_nm.to_vec(),
        };
        let inner = super::ForceController::new(model.clone(), gains)?;
        Ok(Self {
            n,
            inner,
            model,
            jac: Matrix6xX::zeros(n),
            jac_ahead: Matrix6xX::zeros(n),
            err_max_m: 0.0,
            err_sq_sum_m2: 0.0,
            steps: 0,
        })
    }

    /// The task target of the joint reference `r` (10.33, 10.34).
    fn target(&mut self, r: &Reference) -> Result<super::TaskTarget, ControlError> {
        let n = self.n;
        let (q, qd, qdd) = (&r.q[..n], &r.qd[..n], &r.qdd[..n]);
        let pose = self.model.forward_kinematics(q)?;
        self.model.jacobian(q, &mut self.jac)?;
        let mut ahead = [0.0; MAX_JOINTS];
        for j in 0..n {
            ahead[j] = q[j] + qd[j] * JDOT_H_S;
        }
        self.model.jacobian(&ahead[..n], &mut self.jac_ahead)?;
        let mut t = super::TaskTarget::at(pose);
        for k in 0..6 {
            for j in 0..n {
                let jd = (self.jac_ahead[(k, j)] - self.jac[(k, j)]) / JDOT_H_S;
                t.twist[k] += self.jac[(k, j)] * qd[j];
                t.accel[k] += self.jac[(k, j)] * qdd[j] + jd * qd[j];
            }
        }
        Ok(t)
    }

    fn compute(
        &mut self,
        s: &JointState,
        r: &Reference,
        dt_s: f64,
        out: &mut JointCommand,
    ) -> Result<(), ControlError> {
        check_io(self.n, s, r)?;
        let mut rt = *r;
        rt.task = Some(self.target(r)?);
        rt.wrench = None;
        let mut st = *s;
        st.wrench = None;
        self.inner.step(&st, &rt, dt_s, out)?;
        if let Some(t) = rt.task {
            let x = self.model.forward_kinematics(s.q())?;
            let e = (t.pose.translation.vector - x.translation.vector).norm();
            self.err_max_m = self.err_max_m.max(e);
            self.err_sq_sum_m2 += e * e;
            self.steps += 1;
        }
        Ok(())
    }
}

impl Controller for TaskSpaceTracker {
    fn dof(&self) -> usize {
        self.n
    }

    fn step(
        &mut self,
        s: &JointState,
        r: &Reference,
        dt_s: f64,
        out: &mut JointCommand,
    ) -> Result<(), ControlError> {
        let n = self.n;
        match self.compute(s, r, dt_s, out) {
            Ok(()) => Ok(()),
            Err(e) => fail(out, n, e),
        }
    }

    fn report(&self) -> Option<super::ControlReport> {
        let rms = if self.steps > 0 {
            (self.err_sq_sum_m2 / self.steps as f64).sqrt()
        } else {
            0.0
        };
        Some(super::ControlReport::TaskSpace {
            tool_error_max_mm: self.err_max_m * 1e3,
            tool_error_rms_mm: rms * 1e3,
            steps: self.steps,
        })
    }

    fn restart(&mut self) {
        self.inner.reset();
    }
}
