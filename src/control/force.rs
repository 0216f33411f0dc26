//! Contact force control (book §10.3) with an inner inverse-dynamics loop in task space.
//!
//! Outer loop (10.47)–(10.49): the force error f~ = f_r − f drives a virtual mass–damper,
//! B_c x_c'' + F_c x_c' = f~, integrated each step (semi-implicit Euler) into x_c', x_c.
//! Composition (10.50): x_r = x_d + x_c (and derivatives); on axes without force control
//! x_c = 0, so they are pure pose control.
//! Inner loop (10.40), (10.46): y = J⁻¹ (x_r'' + K_d (x_r' − J q') + K_p x~ − J' q'),
//! u = B̂ y + n̂ + Jᵀ f, with B̂ y + n̂ evaluated as the model's inverse dynamics at (q, q', y).
//! J' q' is computed by a finite difference of the Jacobian along q' (buffers preallocated).
//!
//! With no force axes this is inverse-dynamics control in external coordinates (§10.2.4).
//!
//! Sign convention (10.41): f is the wrench the robot exerts **on** the environment, so
//! pushing on a wall gives a positive force along the push direction.

use std::sync::Arc;

use nalgebra::{Isometry3, Matrix6xX};
use serde::Deserialize;

use super::{
    ControlError, Controller, JointState, Reference, TaskTarget, check_io, check_vec, fail,
    pose_error, saturate, selected_axes, solve_selected,
};
use crate::joints::{JointCommand, MAX_JOINTS};
use crate::model::RobotModel;

fn default_min_pivot() -> f64 {
    1e-4
}

/// Gains of the force controller.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForceGains {
    /// Task axes of the inner inverse-dynamics loop; their count must equal the dof.
    pub axes: [bool; 6],
    /// Axes (a subset of `axes`) whose reference is driven by the force error.
    pub force_axes: [bool; 6],
    /// Inner-loop position gains K_p, 1/s², per task axis.
    pub kp_1_s2: [f64; 6],
    /// Inner-loop velocity gains K_d, 1/s, per task axis.
    pub kd_1_s: [f64; 6],
    /// Virtual inertia B_c of (10.48), kg (kg·m² on rotations), per task axis; > 0 on force axes.
    pub bc_kg: [f64; 6],
    /// Virtual damping F_c of (10.48), N·s/m (N·m·s/rad), per task axis.
    pub fc_n_s_m: [f64; 6],
    /// Singularity guard on the selected J.
    #[serde(default = "default_min_pivot")]
    pub min_pivot: f64,
    /// Output saturation per joint, N·m.
    pub tau_max_nm: Vec<f64>,
}

/// Force control with inner inverse-dynamics loop (§10.3.1, §10.3.2, parallel composition).
/// Needs the measured wrench in `state.wrench` when it has force axes. The pose target x_d is `reference.task`, or,
/// when absent, the tool pose at the first step (held).
pub struct ForceController {
    n: usize,
    gains: ForceGains,
    tau_max: [f64; MAX_JOINTS],
    model: Arc<dyn RobotModel>,
    jac: Matrix6xX<f64>,
    jac_ahead: Matrix6xX<f64>,
    xc: [f64; 6],
    xcd: [f64; 6],
    hold: Option<TaskTarget>,
    deadband_n: f64,
}

/// Step of the finite difference for J' q', s.
const JDOT_H_S: f64 = 1e-6;

impl ForceController {
    /// Build for `model`.
    pub fn new(model: Arc<dyn RobotModel>, gains: ForceGains) -> Result<Self, ControlError> {
        let n = model.dof();
        let (_, m) = selected_axes(&gains.axes);
        if m != n {
            return Err(ControlError::InvalidParam {
                field: "axes".to_string(),
                reason: format!("{m} task axes selected for {n} joints: J must be square"),
            });
        }
        for k in 0..6 {
            if gains.force_axes[k] && !gains.axes[k] {
                return Err(ControlError::InvalidParam {
                    field: format!("force_axes[{k}]"),
                    reason: "a force axis must also be a controlled axis".to_string(),
                });
            }
            if gains.force_axes[k] && !(gains.bc_kg[k] > 0.0) {
                return Err(ControlError::InvalidParam {
                    field: format!("bc_kg[{k}]"),
                    reason: "must be > 0 on a force axis".to_string(),
                });
            }
        }
        check_vec("kp_1_s2", &gains.kp_1_s2, 6, false)?;
        check_vec("kd_1_s", &gains.kd_1_s, 6, false)?;
        check_vec("bc_kg", &gains.bc_kg, 6, false)?;
        check_vec("fc_n_s_m", &gains.fc_n_s_m, 6, false)?;
        check_vec("tau_max_nm", &gains.tau_max_nm, n, true)?;
        if !(gains.min_pivot > 0.0) || !gains.min_pivot.is_finite() {
            return Err(ControlError::InvalidParam {
                field: "min_pivot".to_string(),
                reason: "must be finite and > 0".to_string(),
            });
        }
        let mut tau_max = [0.0; MAX_JOINTS];
        tau_max[..n].copy_from_slice(&gains.tau_max_nm);
        Ok(Self {
            n,
            gains,
            tau_max,
            model,
            jac: Matrix6xX::zeros(n),
            jac_ahead: Matrix6xX::zeros(n),
            xc: [0.0; 6],
            xcd: [0.0; 6],
            hold: None,
            deadband_n: 0.0,
        })
    }

    /// Ignore force errors up to `f0` N in the outer loop (10.48): the force on the translational
    /// force axes is shrunk by f0 in magnitude (f·max(|f| − f0, 0)/|f|), so sensor noise does not
    /// integrate into motion. The inner loop's Jᵀ f (10.46) keeps the whole measured force.
    pub fn set_deadband(&mut self, f0: f64) {
        self.deadband_n = if f0.is_finite() { f0.max(0.0) } else { 0.0 };
    }

    /// Reset the force loop's integrators and the held pose.
    pub fn reset(&mut self) {
        self.xc = [0.0; 6];
        self.xcd = [0.0; 6];
        self.hold = None;
    }

    /// Current compliance offset x_c (m, rad) of the outer loop.
    pub fn offset(&self) -> [f64; 6] {
        self.xc
    }

    /// Current compliance velocity x_c' (m/s, rad/s) of the outer loop.
    pub fn offset_velocity(&self) -> [f64; 6] {
        self.xcd
    }

    /// The held pose target x_d (set at the first step without a task reference).
    pub fn held_pose(&self) -> Option<Isometry3<f64>> {
        self.hold.map(|h| h.pose)
    }

    fn compute(
        &mut self,
        s: &JointState,
        r: &Reference,
        dt_s: f64,
        out: &mut JointCommand,
    ) -> Result<(), ControlError> {
        let n = self.n;
        check_io(n, s, r)?;
        if !(dt_s > 0.0) || !dt_s.is_finite() {
            return Err(ControlError::InvalidParam {
                field: "dt_s".to_string(),
                reason: "must be > 0".to_string(),
            });
        }
        // Without force axes (§10.2.4) no wrench is needed: the Jᵀ f of (10.46) is then zero.
        let f = match s.wrench {
            Some(f) => f,
            None if !self.gains.force_axes.contains(&true) => [0.0; 6],
            None => return Err(ControlError::MissingInput("state.wrench")),
        };
        let f_r = r.wrench.unwrap_or([0.0; 6]);
        let x = self.model.forward_kinematics(s.q())?;
        let xd_target = self.pose_target(r, x);
        let xcdd = self.outer_loop(&f_r, &self.outer_force(&f), dt_s);
        let q = s.q();
        let qd = s.qd();
        self.jacobians(q, qd)?;
        let a = self.task_accel(&xd_target, &x, qd, &xcdd);
        // y = J⁻¹ (...) (10.40).
        let (rows, m) = selected_axes(&self.gains.axes);
        let mut y = [0.0; 6];
        solve_selected(&self.jac, &rows[..m], &a, self.gains.min_pivot, &mut y[..n])?;
        out.n = n;
        self.model
            .inverse_dynamics(q, qd, &y[..n], &mut out.tau_nm[..n])?;
        // n̂ includes the model's joint friction (10.5), which the rigid-body τ leaves out.
        let mut fr = [0.0; MAX_JOINTS];
        self.model.friction(qd, &mut fr[..n])?;
        // + Jᵀ f (10.46).
        for j in 0..n {
            out.tau_nm[j] += fr[j];
            let mut t = 0.0;
            for k in 0..6 {
                t += self.jac[(k, j)] * f[k];
            }
            out.tau_nm[j] += t;
        }
        Ok(())
    }

    /// The pose target x_d: the reference's, else the held one (the pose `x` at the first
    /// step without a reference).
    fn pose_target(&mut self, r: &Reference, x: Isometry3<f64>) -> TaskTarget {
        match (r.task, self.hold) {
            (Some(t), _) => t,
            (None, Some(h)) => h,
            (None, None) => {
                let h = TaskTarget::at(x);
                self.hold = Some(h);
                h
            }
        }
    }

    /// The measured force as the outer loop sees it: shrunk by the deadband on the
    /// translational force axes.
    fn outer_force(&self, f: &[f64; 6]) -> [f64; 6] {
        let mut g = *f;
        if self.deadband_n > 0.0 {
            let on = |k: usize| self.gains.force_axes[k];
            let m = (0..3)
                .filter(|&k| on(k))
                .map(|k| f[k] * f[k])
                .sum::<f64>()
                .sqrt();
            let k_m = if m > self.deadband_n {
                (m - self.deadband_n) / m
            } else {
                0.0
            };
            for k in (0..3).filter(|&k| on(k)) {
                g[k] = f[k] * k_m;
            }
        }
        g
    }

    /// Outer loop (10.47)–(10.49): integrates x_c', x_c on the force axes; returns x_c''.
    fn outer_loop(&mut self, f_r: &[f64; 6], f: &[f64; 6], dt_s: f64) -> [f64; 6] {
        let mut xcdd = [0.0; 6];
        for k in 0..6 {
            if self.gains.force_axes[k] {
                let fe = f_r[k] - f[k];
                xcdd[k] = (fe - self.gains.fc_n_s_m[k] * self.xcd[k]) / self.gains.bc_kg[k];
                self.xcd[k] += xcdd[k] * dt_s;
                self.xc[k] += self.xcd[k] * dt_s;
            }
        }
        xcdd
    }

    /// J at q and J at q + q'·h, for J' q' by a finite difference along q'.
    fn jacobians(&mut self, q: &[f64], qd: &[f64]) -> Result<(), ControlError> {
        let n = self.n;
        self.model.jacobian(q, &mut self.jac)?;
        let mut q_ahead = [0.0; MAX_JOINTS];
        for j in 0..n {
            q_ahead[j] = q[j] + qd[j] * JDOT_H_S;
        }
        self.model.jacobian(&q_ahead[..n], &mut self.jac_ahead)?;
        Ok(())
    }

    /// The task-space acceleration x_r'' + K_d (x_r' − J q') + K_p x~ − J' q' of (10.40) on the
    /// controlled axes, with x_r = x_d + x_c (10.50).
    fn task_accel(
        &self,
        xd_target: &TaskTarget,
        x: &Isometry3<f64>,
        qd: &[f64],
        xcdd: &[f64; 6],
    ) -> [f64; 6] {
        let n = self.n;
        // x~ for x_r = x_d + x_c (10.50): the pose error to x_d plus the offset.
        let e = pose_error(&xd_target.pose, x);
        let mut a = [0.0; 6];
        for k in 0..6 {
            if !self.gains.axes[k] {
                continue;
            }
            let mut xdot = 0.0;
            let mut jdot_qd = 0.0;
            for j in 0..n {
                xdot += self.jac[(k, j)] * qd[j];
                jdot_qd += (self.jac_ahead[(k, j)] - self.jac[(k, j)]) / JDOT_H_S * qd[j];
            }
            let xr_d = xd_target.twist[k] + self.xcd[k];
            let xr_dd = xd_target.accel[k] + xcdd[k];
            let ex = e[k] + self.xc[k];
            a[k] =
                xr_dd + self.gains.kd_1_s[k] * (xr_d - xdot) + self.gains.kp_1_s2[k] * ex - jdot_qd;
        }
        a
    }
}

impl Controller for ForceController {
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
            Ok(()) => saturate(out, n, &self.tau_max[..n]),
            Err(e) => fail(out, n, e),
        }
    }
}
