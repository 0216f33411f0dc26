//! Admittance control for hand-guiding (book §10.3.2 with f_r = 0, §12.3.2): the measured
//! force on the tool drives a virtual mass–damper, B_c x_c'' + F_c x_c' = f~ (10.48), with
//! f~ = f_r − f = −f (10.47), f the force the robot exerts on the environment (10.41), so a
//! push moves the reference along the push. Its pose x_r = x_d + x_c (10.50), x_d the tool pose
//! where the drives were enabled, is tracked by the inner inverse-dynamics loop u = B̂ y + n̂ +
//! Jᵀ f (10.46) with y from (10.40) ([`ForceController`]). The orientation is held.
//!
//! Under a constant push F the reference velocity tends to F/F_c with the time constant
//! B_c/F_c; released, x_c' decays with the same time constant and x_c stays where it came to
//! rest (there is no spring). Forces below a deadband f_0 are ignored by the mass–damper, so
//! sensor noise does not integrate into drift: (10.48) is driven by f·max(|f| − f_0, 0)/|f|,
//! and the steady speed is (|F| − f_0)/F_c. The inner loop's Jᵀ f keeps the whole measured force.

use std::sync::Arc;

use serde::Serialize;

use super::{ControlError, Controller, ForceController, ForceGains, JointState, Reference};
use crate::joints::JointCommand;
use crate::model::RobotModel;

/// What a task-space or admittance controller measured during the run (the summary's line).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ControlReport {
    /// Tool position error |p_r − p| while tracking, mm.
    TaskSpace {
        tool_error_max_mm: f64,
        tool_error_rms_mm: f64,
        /// Control steps measured.
        steps: u64,
    },
    /// Hand-guiding.
    Admittance {
        /// The largest measured force on the tool (the force error, f_r = 0), N.
        force_max_n: f64,
        /// How far the reference moved from where the drives were enabled, mm.
        moved_mm: f64,
        /// The largest reference speed |x_c'|, mm/s.
        speed_max_mm_s: f64,
        /// The reference speed at the last step, mm/s.
        speed_end_mm_s: f64,
        /// From the last release (force back inside the deadband) to |x_c'| < 1 mm/s, s;
        /// `None`: never pushed, or still moving.
        settle_s: Option<f64>,
        /// The largest tool position error |p_r − p| against the admittance's reference, mm.
        tool_error_max_mm: f64,
    },
}

/// The admittance's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct AdmittanceGains {
    /// Inner-loop K_p per task axis, 1/s².
    pub kp_1_s2: [f64; 6],
    /// Inner-loop K_d per task axis, 1/s.
    pub kd_1_s: [f64; 6],
    /// Virtual mass B_c on x, y, z, kg.
    pub mass_kg: f64,
    /// Virtual damping F_c on x, y, z, N·s/m.
    pub damping_n_s_m: f64,
    /// Forces up to this magnitude are ignored, N.
    pub deadband_n: f64,
    /// Output saturation per joint, N·m.
    pub tau_max_nm: Vec<f64>,
}

/// The reference speed below which the guided tool counts as at rest, m/s.
const REST_SPEED_M_S: f64 = 1e-3;

/// Hand-guiding by admittance. Needs the measured wrench in `state.wrench` (the robot on the
/// environment, base frame); without one (no F/T reading yet) it holds.
pub struct AdmittanceController {
    inner: ForceController,
    model: Arc<dyn RobotModel>,
    deadband_n: f64,
    t_s: f64,
    pushed: bool,
    released_at_s: Option<f64>,
    settle_s: Option<f64>,
    force_max_n: f64,
    speed_max: f64,
    speed_end: f64,
    moved: f64,
    err_max_m: f64,
}

impl AdmittanceController {
    /// Build for `model` (six joints: J square).
    pub fn new(model: Arc<dyn RobotModel>, g: &AdmittanceGains) -> Result<Self, ControlError> {
        for (field, v) in [("mass_kg", g.mass_kg), ("damping_n_s_m", g.damping_n_s_m)] {
            if !(v > 0.0) || !v.is_finite() {
                return Err(ControlError::InvalidParam {
                    field: field.to_string(),
                    reason: format!("must be finite and > 0, got {v}"),
                });
            }
        }
        if !(g.deadband_n >= 0.0) || !g.deadband_n.is_finite() {
            return Err(ControlError::InvalidParam {
                field: "deadband_n".to_string(),
                reason: format!("must be finite and ≥ 0, got {}", g.deadband_n),
            });
        }
        let t = [true, true, true, false, false, false];
        let gains = ForceGains {
            axes: [true; 6],
            force_axes: t,
            kp_1_s2: g.kp_1_s2,
            kd_1_s: g.kd_1_s,
            bc_kg: t.map(|on| if on { g.mass_kg } else { 0.0 }),
            fc_n_s_m: t.map(|on| if on { g.damping_n_s_m } else { 0.0 }),
            min_pivot: 1e-4,
            tau_max_nm: g.tau_max_nm.clone(),
        };
        let mut inner = ForceController::new(model.clone(), gains)?;
        inner.set_deadband(g.deadband_n);
        Ok(Self {
            inner,
            model,
            deadband_n: g.deadband_n,
            t_s: 0.0,
            pushed: false,
            released_at_s: None,
            settle_s: None,
            force_max_n: 0.0,
            speed_max: 0.0,
            speed_end: 0.0,
            moved: 0.0,
            err_max_m: 0.0,
        })
    }

    /// The force the admittance uses (moments dropped: the orientation is held; no reading:
    /// none), its magnitude, and whether it is outside the deadband (pushing).
    fn force(&self, w: Option<[f64; 6]>) -> ([f64; 6], f64, bool) {
        let Some(w) = w else {
            return ([0.0; 6], 0.0, false);
        };
        let m = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
        if !m.is_finite() {
            return ([0.0; 6], 0.0, false);
        }
        ([w[0], w[1], w[2], 0.0, 0.0, 0.0], m, m > self.deadband_n)
    }

    /// Records the motion of this step: speeds, distance, release and settle times.
    fn observe(&mut self, s: &JointState, pushing: bool) -> Result<(), ControlError> {
        let xc = self.inner.offset();
        let v = self.inner.offset_velocity();
        let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        self.speed_max = self.speed_max.max(speed);
        self.speed_end = speed;
        self.moved = (xc[0] * xc[0] + xc[1] * xc[1] + xc[2] * xc[2]).sqrt();
        if pushing {
            self.pushed = true;
            self.released_at_s = None;
            self.settle_s = None;
        } else if self.pushed {
            let t0 = *self.released_at_s.get_or_insert(self.t_s);
            if self.settle_s.is_none() && speed < REST_SPEED_M_S {
                self.settle_s = Some(self.t_s - t0);
            }
        }
        if let Some(h) = self.inner.held_pose() {
            let x = self.model.forward_kinematics(s.q())?;
            let p_r = h.translation.vector + nalgebra::Vector3::new(xc[0], xc[1], xc[2]);
            self.err_max_m = self.err_max_m.max((p_r - x.translation.vector).norm());
        }
        Ok(())
    }
}

impl Controller for AdmittanceController {
    fn dof(&self) -> usize {
        self.inner.dof()
    }

    fn step(
        &mut self,
        s: &JointState,
        r: &Reference,
        dt_s: f64,
        out: &mut JointCommand,
    ) -> Result<(), ControlError> {
        let (f, measured, pushing) = self.force(s.wrench);
        self.force_max_n = self.force_max_n.max(measured);
        let mut st = *s;
        st.wrench = Some(f);
        let mut rt = *r;
        rt.task = None;
        rt.wrench = None;
        self.inner.step(&st, &rt, dt_s, out)?;
        self.t_s += dt_s;
        if let Err(e) = self.observe(s, pushing) {
            *out = JointCommand::zeros(self.inner.dof());
            return Err(e);
        }
        Ok(())
    }

    fn report(&self) -> Option<ControlReport> {
        Some(ControlReport::Admittance {
            force_max_n: self.force_max_n,
            moved_mm: self.moved * 1e3,
            speed_max_mm_s: self.speed_max * 1e3,
            speed_end_mm_s: self.speed_end * 1e3,
            settle_s: self.settle_s,
            tool_error_max_mm: self.err_max_m * 1e3,
        })
    }

    /// A new start holds where the robot stands now: a reference left from before a stop
    /// would pull the tool back.
    fn restart(&mut self) {
        self.inner.reset();
    }
}

#[cfg(test)]
mod tests;
