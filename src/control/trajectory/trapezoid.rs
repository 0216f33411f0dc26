//! Trapezoidal velocity profiles (book §9.1, eqs. 9.1–9.13): one joint, and several joints
//! synchronised to arrive together.

use super::{ControlError, Trajectory, bad, check_out};
use crate::control::{check_n, check_vec};

/// Relative tolerance accepting an acceleration at the triangular limit (9.9 root = 0).
const TRI_TOL: f64 = 1e-12;

/// One joint's trapezoidal velocity profile (§9.1, eqs. 9.1–9.13). Symmetric, zero end
/// velocities, acceleration ±`acc` during `t_c` at both ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoid {
    q_i: f64,
    q_f: f64,
    t_f: f64,
    /// Signed acceleration q''_c (sign of q_f − q_i).
    pub(super) acc: f64,
    pub(super) t_c: f64,
}

impl Trapezoid {
    /// The book's form: from `q_i` to `q_f` in `t_f_s` with acceleration magnitude `acc_abs`.
    /// Rejects (never clamps) `acc_abs < 4 |q_f − q_i| / t_f²`, where eq. (9.9) has no real
    /// root; equality gives the triangular profile.
    pub fn new(q_i: f64, q_f: f64, t_f_s: f64, acc_abs: f64) -> Result<Self, ControlError> {
        if !q_i.is_finite() || !q_f.is_finite() {
            return Err(bad("q", "start and end must be finite"));
        }
        if !t_f_s.is_finite() || t_f_s <= 0.0 {
            return Err(bad("t_f_s", format!("must be finite and > 0, got {t_f_s}")));
        }
        if !acc_abs.is_finite() || acc_abs <= 0.0 {
            return Err(bad("acc", format!("must be finite and > 0, got {acc_abs}")));
        }
        let dq = q_f - q_i;
        let min_acc = 4.0 * dq.abs() / (t_f_s * t_f_s);
        if acc_abs < min_acc * (1.0 - TRI_TOL) {
            return Err(ControlError::Infeasible(format!(
                "acceleration {acc_abs} is below the minimum {min_acc} for a move of {dq} in {t_f_s} s"
            )));
        }
        // (9.9) with q''_c of the sign of dq: t_c = t_f/2 − ½ sqrt((t_f² q''_c − 4 dq)/q''_c).
        let disc = (t_f_s * t_f_s - 4.0 * dq.abs() / acc_abs).max(0.0);
        let t_c = 0.5 * t_f_s - 0.5 * disc.sqrt();
        let acc = if dq < 0.0 { -acc_abs } else { acc_abs };
        Ok(Self {
            q_i,
            q_f,
            t_f: t_f_s,
            acc,
            t_c,
        })
    }

    /// Acceleration-phase duration t_c in s (9.9).
    pub fn t_c_s(&self) -> f64 {
        self.t_c
    }

    /// Cruise velocity q'_c = q''_c t_c (9.3).
    pub fn cruise_velocity(&self) -> f64 {
        self.acc * self.t_c
    }

    /// Duration in s.
    pub fn duration_s(&self) -> f64 {
        self.t_f
    }

    /// (q, q', q'') at `t_s`, eqs. (9.10), (9.12), (9.13) and the per-phase derivatives.
    pub fn sample(&self, t_s: f64) -> (f64, f64, f64) {
        let (a, tc, tf) = (self.acc, self.t_c, self.t_f);
        if !(t_s > 0.0) {
            (self.q_i, 0.0, 0.0)
        } else if t_s >= tf {
            (self.q_f, 0.0, 0.0)
        } else if t_s <= tc {
            (self.q_i + 0.5 * a * t_s * t_s, a * t_s, a)
        } else if t_s <= tf - tc {
            (self.q_i + a * tc * (t_s - 0.5 * tc), a * tc, 0.0)
        } else {
            let d = t_s - tf;
            (self.q_f - 0.5 * a * d * d, -a * d, -a)
        }
    }
}

/// Multi-joint trapezoidal move in which all joints start and arrive together (§9.1: "all
/// joints move over the same interval t_f"). The common duration is the smallest that keeps
/// every joint within its velocity and acceleration limits (or a longer requested one); each
/// joint then uses its full acceleration limit and a cruise velocity from (9.9), which is ≤ its
/// velocity limit. The slowest joint reaches its limit exactly (or the triangular profile).
#[derive(Debug, Clone, PartialEq)]
pub struct SyncTrapezoid {
    joints: Vec<Trapezoid>,
    t_f: f64,
}

impl SyncTrapezoid {
    /// Plan from `q_i` to `q_f` with per-joint limits `v_max` (rad/s) and `a_max` (rad/s²).
    /// `duration_s`: optional requested duration; an error if it is shorter than the limits
    /// allow.
    pub fn new(
        q_i: &[f64],
        q_f: &[f64],
        v_max: &[f64],
        a_max: &[f64],
        duration_s: Option<f64>,
    ) -> Result<Self, ControlError> {
        let n = q_i.len();
        check_n("q_f", n, q_f.len())?;
        check_vec("v_max", v_max, n, true)?;
        check_vec("a_max", a_max, n, true)?;
        if n == 0 {
            return Err(bad("q_i", "no joints"));
        }
        let mut t_min: f64 = 0.0;
        let mut limiting = 0;
        for j in 0..n {
            if !q_i[j].is_finite() || !q_f[j].is_finite() {
                return Err(bad(format!("q[{j}]"), "must be finite"));
            }
            let d = (q_f[j] - q_i[j]).abs();
            let (v, a) = (v_max[j], a_max[j]);
            // Planned from v_max, not t_f (not in the book): t_f = Δq/v + v/a if Δq ≥ v²/a,
            // else 2 sqrt(Δq/a).
            let t = if d >= v * v / a {
                d / v + v / a
            } else {
                2.0 * (d / a).sqrt()
            };
            if t > t_min {
                t_min = t;
                limiting = j;
            }
        }
        let t_f = match duration_s {
            None => t_min,
            Some(t) if !t.is_finite() || t <= 0.0 => {
                return Err(bad(
                    "duration_s",
                    format!("must be finite and > 0, got {t}"),
                ));
            }
            Some(t) if t < t_min * (1.0 - 1e-12) => {
                return Err(ControlError::Infeasible(format!(
                    "duration {t} s is shorter than the {t_min} s joint {limiting} needs within its limits"
                )));
            }
            Some(t) => t.max(t_min),
        };
        if t_f == 0.0 {
            // No joint moves.
            let joints = q_i
                .iter()
                .map(|&q| Trapezoid {
                    q_i: q,
                    q_f: q,
                    t_f: 0.0,
                    acc: 0.0,
                    t_c: 0.0,
                })
                .collect();
            return Ok(Self { joints, t_f });
        }
        let joints = (0..n)
            .map(|j| Trapezoid::new(q_i[j], q_f[j], t_f, a_max[j]))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self { joints, t_f })
    }

    /// The per-joint profiles.
    pub fn joints(&self) -> &[Trapezoid] {
        &self.joints
    }
}

impl Trajectory for SyncTrapezoid {
    fn dof(&self) -> usize {
        self.joints.len()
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
        check_out(self.joints.len(), q, qd, qdd)?;
        for (j, p) in self.joints.iter().enumerate() {
            (q[j], qd[j], qdd[j]) = if self.t_f == 0.0 {
                (p.q_i, 0.0, 0.0)
            } else {
                p.sample(t_s)
            };
        }
        Ok(())
    }
}
