//! Quintic point-to-point moves (zero velocity and acceleration at both ends).

use super::{ControlError, Trajectory, bad, check_out};
use crate::control::{check_n, check_vec};

/// Quintic point-to-point move q = q_i + Δq (10τ³ − 15τ⁴ + 6τ⁵), τ = t/t_f, with zero
/// velocity and acceleration at both ends. Not in the 2019 edition (its ch. 9 uses only
/// linear and parabolic segments); peak velocity 15Δq/(8 t_f), peak acceleration
/// 10Δq/(√3 t_f²).
#[derive(Debug, Clone, PartialEq)]
pub struct Quintic {
    q_i: Vec<f64>,
    dq: Vec<f64>,
    t_f: f64,
}

impl Quintic {
    /// From `q_i` to `q_f` in `t_f_s`.
    pub fn new(q_i: &[f64], q_f: &[f64], t_f_s: f64) -> Result<Self, ControlError> {
        check_n("q_f", q_i.len(), q_f.len())?;
        if !t_f_s.is_finite() || t_f_s <= 0.0 {
            return Err(bad("t_f_s", format!("must be finite and > 0, got {t_f_s}")));
        }
        if q_i.iter().chain(q_f).any(|x| !x.is_finite()) {
            return Err(bad("q", "must be finite"));
        }
        Ok(Self {
            q_i: q_i.to_vec(),
            dq: q_i.iter().zip(q_f).map(|(a, b)| b - a).collect(),
            t_f: t_f_s,
        })
    }

    /// The shortest duration that keeps every joint within `v_max` and `a_max`.
    pub fn with_limits(
        q_i: &[f64],
        q_f: &[f64],
        v_max: &[f64],
        a_max: &[f64],
    ) -> Result<Self, ControlError> {
        let n = q_i.len();
        check_vec("v_max", v_max, n, true)?;
        check_vec("a_max", a_max, n, true)?;
        check_n("q_f", n, q_f.len())?;
        let mut t: f64 = 0.0;
        for j in 0..n {
            let d = (q_f[j] - q_i[j]).abs();
            t = t
                .max(15.0 * d / (8.0 * v_max[j]))
                .max((10.0 * d / (3f64.sqrt() * a_max[j])).sqrt());
        }
        if t == 0.0 {
            t = 1e-3;
        }
        Self::new(q_i, q_f, t)
    }
}

impl Trajectory for Quintic {
    fn dof(&self) -> usize {
        self.q_i.len()
    }

    fn duration_s(&self) -> f64 {
        self.t_f
    }

    fn sample(
        &self,
        t_s: f64,
        q: &mut [f64],
        qd: &mut [f64],
        qdd: &mut [f64],
    ) -> Result<(), ControlError> {
        check_out(self.q_i.len(), q, qd, qdd)?;
        let tau = if t_s > 0.0 {
            (t_s / self.t_f).min(1.0)
        } else {
            0.0
        };
        let (t2, t3) = (tau * tau, tau * tau * tau);
        let s = t3 * (10.0 - 15.0 * tau + 6.0 * t2);
        let sd = 30.0 * t2 * (1.0 - 2.0 * tau + t2) / self.t_f;
        let sdd = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2) / (self.t_f * self.t_f);
        for j in 0..self.q_i.len() {
            q[j] = self.q_i[j] + self.dq[j] * s;
            qd[j] = self.dq[j] * sd;
            qdd[j] = self.dq[j] * sdd;
        }
        Ok(())
    }
}
