//! External joint torque by a generalized-momentum observer (De Luca et al.; the residual
//! τ_meas − τ_model of book §7.3.4 and §12.2 without the joint accelerations).
//!
//! With p = B(q) q̇, the dynamics give ṗ = τ − τ_f(q̇) + Cᵀ(q, q̇) q̇ − g(q) + τ_ext, with the
//! model's joint friction τ_f (book eq. 10.5; zero when the model has none). The residual
//! r = K_O (p − p(0) − ∫ (τ − τ_f + Cᵀq̇ − g + r) dt) obeys ṙ = K_O (τ_ext − r): a first-order
//! low-pass estimate of τ_ext that needs no q̈ (differentiated velocities are noise, and the
//! reference acceleration is not the actual one while a controller tracks it).
//! Cᵀq̇ is computed as Ḃ q̇ − C q̇ (Ḃ = C + Cᵀ for the Christoffel factorisation; C q̇ is the
//! same for any factorisation), with Ḃ from the change of B over the step.

use nalgebra::DMatrix;

use crate::joints::MAX_JOINTS;
use crate::model::RobotModel;

/// The momentum observer. Preallocates its matrices; `update` does not allocate.
pub struct MomentumObserver {
    n: usize,
    gain: f64,
    b: DMatrix<f64>,
    b_prev: DMatrix<f64>,
    integral: [f64; MAX_JOINTS],
    p0: [f64; MAX_JOINTS],
    r: [f64; MAX_JOINTS],
    started: bool,
}

impl MomentumObserver {
    /// An observer for `n` joints with gain K_O (1/s, > 0): the estimate's bandwidth.
    pub fn new(n: usize, gain_1_s: f64) -> Self {
        MomentumObserver {
            n: n.min(MAX_JOINTS),
            gain: if gain_1_s.is_finite() && gain_1_s > 0.0 {
                gain_1_s
            } else {
                50.0
            },
            b: DMatrix::zeros(n, n),
            b_prev: DMatrix::zeros(n, n),
            integral: [0.0; MAX_JOINTS],
            p0: [0.0; MAX_JOINTS],
            r: [0.0; MAX_JOINTS],
            started: false,
        }
    }

    /// Starts over (after a gap in the data, or when the drives are re-powered).
    pub fn reset(&mut self) {
        self.started = false;
        self.r = [0.0; MAX_JOINTS];
    }

    /// The current estimate of τ_ext, N·m.
    pub fn residual(&self) -> &[f64] {
        &self.r[..self.n]
    }

    /// One step of `dt_s` with the joint state and the torque the joints transmit (measured,
    /// N·m). Returns the new estimate, or `None` when the model fails (the estimate is kept).
    pub fn update(
        &mut self,
        model: &dyn RobotModel,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        dt_s: f64,
    ) -> Option<&[f64]> {
        let n = self.n;
        // (`dt_s > 0` is false for NaN too.)
        if q.len() < n || qd.len() < n || tau.len() < n || dt_s.is_nan() || dt_s <= 0.0 {
            return None;
        }
        model.mass_matrix(&q[..n], &mut self.b).ok()?;
        let mut p = [0.0; MAX_JOINTS];
        for (i, pi) in p.iter_mut().enumerate().take(n) {
            *pi = (0..n).map(|k| self.b[(i, k)] * qd[k]).sum();
        }
        if !self.started {
            self.p0 = p;
            self.integral = [0.0; MAX_JOINTS];
            self.r = [0.0; MAX_JOINTS];
            self.b_prev.copy_from(&self.b);
            self.started = true;
            return Some(&self.r[..n]);
        }
        let mut cqd = [0.0; MAX_JOINTS];
        let mut g = [0.0; MAX_JOINTS];
        let mut fr = [0.0; MAX_JOINTS];
        model.coriolis(&q[..n], &qd[..n], &mut cqd[..n]).ok()?;
        model.gravity(&q[..n], &mut g[..n]).ok()?;
        model.friction(&qd[..n], &mut fr[..n]).ok()?;
        for i in 0..n {
            // (Ḃ q̇)_i with Ḃ ≈ (B − B_prev) / dt.
            let bdot_qd: f64 = (0..n)
                .map(|k| (self.b[(i, k)] - self.b_prev[(i, k)]) / dt_s * qd[k])
                .sum();
            let ct_qd = bdot_qd - cqd[i];
            self.integral[i] += (tau[i] - fr[i] + ct_qd - g[i] + self.r[i]) * dt_s;
            self.r[i] = self.gain * (p[i] - self.p0[i] - self.integral[i]);
        }
        self.b_prev.copy_from(&self.b);
        if self.r[..n].iter().all(|x| x.is_finite()) {
            Some(&self.r[..n])
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::two_link::{TwoLinkArm, TwoLinkParams};

    fn arm() -> TwoLinkArm {
        arm_with("")
    }

    fn arm_with(extra: &str) -> TwoLinkArm {
        let p: TwoLinkParams = toml::from_str(&format!(
            "l1_m = 1.0\nl2_m = 1.0\nm1_kg = 1.0\nm2_kg = 1.0\nr1_m = 0.5\nr2_m = 0.5\n{extra}"
        ))
        .expect("params");
        TwoLinkArm::new(p).expect("arm")
    }

    /// With joint friction in the model (and in the motion), the residual still reads ~0
    /// without contact: friction is the model's, not an external torque.
    #[test]
    fn friction_in_the_model_is_not_an_external_torque() {
        let arm = arm_with(
            "friction = [{ viscous_nm_s_rad = 0.8, coulomb_nm = 1.5, smoothing_rad_s = 0.01 }, \
             { viscous_nm_s_rad = 0.4, coulomb_nm = 0.7, smoothing_rad_s = 0.01 }]",
        );
        let mut obs = MomentumObserver::new(2, 50.0);
        let (mut q, mut qd) = ([0.3, -0.5], [0.0, 0.0]);
        let dt = 1e-4;
        let mut worst: f64 = 0.0;
        for k in 0..20_000 {
            let t = k as f64 * dt;
            let mut g = [0.0; 2];
            arm.gravity(&q, &mut g).expect("g");
            let tau = [g[0] + 5.0 * (7.0 * t).sin(), g[1] + 2.0 * (11.0 * t).cos()];
            let mut qdd = [0.0; 2];
            arm.forward_dynamics(&q, &qd, &tau, &mut qdd).expect("fd");
            for j in 0..2 {
                qd[j] += qdd[j] * dt;
                q[j] += qd[j] * dt;
            }
            let r = obs.update(&arm, &q, &qd, &tau, dt).expect("update");
            if k > 2000 {
                worst = r.iter().fold(worst, |w, x| w.max(x.abs()));
            }
        }
        assert!(worst < 0.1, "residual up to {worst} N·m with no contact");
    }

    /// Integrates the arm under a torque (and an external torque) and checks the residual:
    /// ~0 without contact however fast it moves, and → τ_ext with one.
    #[test]
    fn the_residual_finds_external_torque_and_only_that() {
        let arm = arm();
        for ext in [[0.0, 0.0], [3.0, -2.0]] {
            let mut obs = MomentumObserver::new(2, 50.0);
            let (mut q, mut qd) = ([0.3, -0.5], [0.0, 0.0]);
            let dt = 1e-4;
            for k in 0..20_000 {
                let t = k as f64 * dt;
                // A lively motion: torque = gravity + a swinging component.
                let mut g = [0.0; 2];
                arm.gravity(&q, &mut g).expect("g");
                let tau = [g[0] + 5.0 * (7.0 * t).sin(), g[1] + 2.0 * (11.0 * t).cos()];
                let total = [tau[0] + ext[0], tau[1] + ext[1]];
                let mut qdd = [0.0; 2];
                arm.forward_dynamics(&q, &qd, &total, &mut qdd).expect("fd");
                for j in 0..2 {
                    qd[j] += qdd[j] * dt;
                    q[j] += qd[j] * dt;
                }
                obs.update(&arm, &q, &qd, &tau, dt).expect("update");
            }
            let r = obs.residual();
            for j in 0..2 {
                assert!(
                    (r[j] - ext[j]).abs() < 0.1 * ext[j].abs() + 0.05,
                    "ext {ext:?}: residual {r:?}"
                );
            }
        }
    }
}
