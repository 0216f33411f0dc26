//! Joint trajectories (book ch. 9). Each is planned once (allocating at most at construction)
//! and sampled at any time t in s without allocating. Before t = 0 a trajectory holds its
//! start, after its duration it holds its end (velocity and acceleration zero).

use super::ControlError;

/// A planned joint trajectory.
pub trait Trajectory: Send + Sync {
    /// Number of joints.
    fn dof(&self) -> usize;
    /// Duration in s.
    fn duration_s(&self) -> f64;
    /// Position (rad or m), velocity and acceleration of every joint at `t_s`.
    fn sample(
        &self,
        t_s: f64,
        q: &mut [f64],
        qd: &mut [f64],
        qdd: &mut [f64],
    ) -> Result<(), ControlError>;
}

fn bad(field: impl Into<String>, reason: impl Into<String>) -> ControlError {
    ControlError::InvalidParam {
        field: field.into(),
        reason: reason.into(),
    }
}

fn check_out(n: usize, q: &[f64], qd: &[f64], qdd: &[f64]) -> Result<(), ControlError> {
    super::check_n("q", n, q.len())?;
    super::check_n("qd", n, qd.len())?;
    super::check_n("qdd", n, qdd.len())
}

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
    acc: f64,
    t_c: f64,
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
        super::check_n("q_f", n, q_f.len())?;
        super::check_vec("v_max", v_max, n, true)?;
        super::check_vec("a_max", a_max, n, true)?;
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

/// A parabola q = c0 + c1 (t − t_ref) + c2 (t − t_ref)², valid from `t_start`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Piece {
    t_start: f64,
    t_ref: f64,
    c0: f64,
    c1: f64,
    c2: f64,
}

/// One joint's via-point plan: pieces in time order.
#[derive(Debug, Clone, PartialEq)]
struct ViaPlan {
    pieces: Vec<Piece>,
    q_end: f64,
}

impl ViaPlan {
    fn sample(&self, t: f64, t_end: f64) -> (f64, f64, f64) {
        let first = self.pieces.first();
        match first {
            None => return (self.q_end, 0.0, 0.0),
            Some(p) if !(t > p.t_start) => {
                return (
                    p.c0 + p.c1 * (p.t_start - p.t_ref) + p.c2 * (p.t_start - p.t_ref).powi(2),
                    0.0,
                    0.0,
                );
            }
            _ => {}
        }
        if t >= t_end {
            return (self.q_end, 0.0, 0.0);
        }
        let k = self
            .pieces
            .partition_point(|p| p.t_start <= t)
            .saturating_sub(1);
        let p = &self.pieces[k.min(self.pieces.len() - 1)];
        let d = t - p.t_ref;
        (
            p.c0 + p.c1 * d + p.c2 * d * d,
            p.c1 + 2.0 * p.c2 * d,
            2.0 * p.c2,
        )
    }
}

/// Linear segments with parabolic blends through via points (§9.2, eqs. 9.14–9.40), with the
/// book's start/end corrections (9.30–9.40) so the trajectory starts at q_1 and ends at q_n
/// exactly with zero velocity. Inner points are passed near, not through: q(t_k) = q_k − e_k
/// (9.29). All joints share the point times.
#[derive(Debug, Clone, PartialEq)]
pub struct ViaPoints {
    plans: Vec<ViaPlan>,
    t_0: f64,
    t_end: f64,
}

impl ViaPoints {
    /// `points[k]` is the joint vector at time `times_s[k]` (strictly increasing, ≥ 2 points);
    /// `acc_abs[j]` is joint j's blend acceleration magnitude |q''_k|. Rejects imaginary roots
    /// of (9.36)/(9.40) and overlapping blends.
    pub fn new(points: &[&[f64]], times_s: &[f64], acc_abs: &[f64]) -> Result<Self, ControlError> {
        let np = points.len();
        if np < 2 {
            return Err(bad("points", format!("need at least 2 points, got {np}")));
        }
        super::check_n("times_s", np, times_s.len())?;
        let n = points[0].len();
        for (k, p) in points.iter().enumerate() {
            if p.len() != n {
                return Err(bad(
                    format!("points[{k}]"),
                    format!("expected {n} joints, got {}", p.len()),
                ));
            }
            if p.iter().any(|x| !x.is_finite()) {
                return Err(bad(format!("points[{k}]"), "must be finite"));
            }
        }
        super::check_vec("acc_abs", acc_abs, n, true)?;
        for k in 0..np {
            if !times_s[k].is_finite() || (k > 0 && times_s[k] <= times_s[k - 1]) {
                return Err(bad(
                    format!("times_s[{k}]"),
                    "times must be finite and strictly increasing",
                ));
            }
        }
        let mut plans = Vec::with_capacity(n);
        let mut col = vec![0.0; np];
        for j in 0..n {
            for k in 0..np {
                col[k] = points[k][j];
            }
            plans.push(plan_joint(&col, times_s, acc_abs[j]).map_err(|e| match e {
                ControlError::Infeasible(m) => ControlError::Infeasible(format!("joint {j}: {m}")),
                other => other,
            })?);
        }
        Ok(Self {
            plans,
            t_0: times_s[0],
            t_end: times_s[np - 1],
        })
    }
}

fn sgn(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// End blend duration, (9.36)/(9.40): Δt = T − sqrt(T² − 2|Δq|/|a|).
fn end_blend(dq: f64, t_seg: f64, a: f64, which: &str) -> Result<f64, ControlError> {
    let disc = t_seg * t_seg - 2.0 * dq.abs() / a;
    if disc < 0.0 {
        return Err(ControlError::Infeasible(format!(
            "{which} segment needs |q''| >= {} (eq. 9.36/9.40), got {a}",
            2.0 * dq.abs() / (t_seg * t_seg)
        )));
    }
    Ok(t_seg - disc.sqrt())
}

fn plan_joint(q: &[f64], t: &[f64], a: f64) -> Result<ViaPlan, ControlError> {
    let np = q.len();
    let last = np - 1;
    if np == 2 {
        // Two points: the symmetric trapezoid of §9.1 (9.9–9.13).
        let tr = Trapezoid::new(q[0], q[1], t[1] - t[0], a)?;
        let (acc, tc) = (tr.acc, tr.t_c);
        let tm = 0.5 * (t[0] + t[1]);
        let pieces = vec![
            Piece {
                t_start: t[0],
                t_ref: t[0],
                c0: q[0],
                c1: 0.0,
                c2: 0.5 * acc,
            },
            Piece {
                t_start: t[0] + tc,
                t_ref: tm,
                c0: 0.5 * (q[0] + q[1]),
                c1: acc * tc,
                c2: 0.0,
            },
            Piece {
                t_start: t[1] - tc,
                t_ref: t[1],
                c0: q[1],
                c1: 0.0,
                c2: -0.5 * acc,
            },
        ];
        return Ok(ViaPlan {
            pieces,
            q_end: q[1],
        });
    }
    // (1) First segment: Δt_1 from (9.36), q''_1 from (9.32), velocity from (9.30).
    let a1 = sgn(q[1] - q[0]) * a;
    let dt1 = end_blend(q[1] - q[0], t[1] - t[0], a, "first")?;
    let v_first = if a1 == 0.0 {
        0.0
    } else {
        (q[1] - q[0]) / (t[1] - t[0] - 0.5 * dt1)
    };
    // (2) Last segment: (9.39), (9.40), (9.37).
    let an = sgn(q[last - 1] - q[last]) * a;
    let dtn = end_blend(q[last] - q[last - 1], t[last] - t[last - 1], a, "last")?;
    let v_last = if an == 0.0 {
        0.0
    } else {
        (q[last] - q[last - 1]) / (t[last] - t[last - 1] - 0.5 * dtn)
    };
    // Segment velocities v[k] between points k and k+1 (9.15 inside).
    let seg_v = |k: usize| -> f64 {
        if k == 0 {
            v_first
        } else if k == last - 1 {
            v_last
        } else {
            (q[k + 1] - q[k]) / (t[k + 1] - t[k])
        }
    };
    let mut pieces = Vec::with_capacity(2 * np);
    pieces.push(Piece {
        t_start: t[0],
        t_ref: t[0],
        c0: q[0],
        c1: 0.0,
        c2: 0.5 * a1,
    });
    let mut prev_end = t[0] + dt1;
    for k in 1..last {
        let v_in = seg_v(k - 1);
        let v_out = seg_v(k);
        // (9.20), (9.21): sign and duration; no blend when the velocities are equal.
        let ak = sgn(v_out - v_in) * a;
        let dtk = if ak == 0.0 { 0.0 } else { (v_out - v_in) / ak };
        let start = t[k] - 0.5 * dtk;
        if start < prev_end - 1e-12 {
            return Err(ControlError::Infeasible(format!(
                "blend at point {k} overlaps the previous one (raise |q''|)"
            )));
        }
        // Linear segment into point k: anchored at (t_1, q_1) for the first (0-based 1),
        // else at its own start point k−1 (a_{0,k} = q_k, 9.17).
        let (t_anchor, q_anchor) = if k == 1 {
            (t[1], q[1])
        } else {
            (t[k - 1], q[k - 1])
        };
        pieces.push(Piece {
            t_start: prev_end,
            t_ref: t_anchor,
            c0: q_anchor,
            c1: v_in,
            c2: 0.0,
        });
        // Blend (9.24), (9.25), (9.28).
        let b1 = 0.5 * (v_out + v_in);
        let b2 = 0.5 * ak;
        let b0 = q[k] + (v_out - v_in) * dtk / 8.0;
        pieces.push(Piece {
            t_start: start,
            t_ref: t[k],
            c0: b0,
            c1: b1,
            c2: b2,
        });
        prev_end = t[k] + 0.5 * dtk;
    }
    let last_start = t[last] - dtn;
    if last_start < prev_end - 1e-12 {
        return Err(ControlError::Infeasible(
            "the last blend overlaps the previous one (raise |q''|)".to_string(),
        ));
    }
    // Last linear segment, through (t_{n−1}, q_{n−1}).
    pieces.push(Piece {
        t_start: prev_end,
        t_ref: t[last - 1],
        c0: q[last - 1],
        c1: v_last,
        c2: 0.0,
    });
    pieces.push(Piece {
        t_start: last_start,
        t_ref: t[last],
        c0: q[last],
        c1: 0.0,
        c2: 0.5 * an,
    });
    Ok(ViaPlan {
        pieces,
        q_end: q[last],
    })
}

impl Trajectory for ViaPoints {
    fn dof(&self) -> usize {
        self.plans.len()
    }

    fn duration_s(&self) -> f64 {
        self.t_end - self.t_0
    }

    /// `t_s` is absolute (the time base of `times_s`).
    fn sample(
        &self,
        t_s: f64,
        q: &mut [f64],
        qd: &mut [f64],
        qdd: &mut [f64],
    ) -> Result<(), ControlError> {
        check_out(self.plans.len(), q, qd, qdd)?;
        for (j, p) in self.plans.iter().enumerate() {
            (q[j], qd[j], qdd[j]) = p.sample(t_s, self.t_end);
        }
        Ok(())
    }
}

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
        super::check_n("q_f", q_i.len(), q_f.len())?;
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
        super::check_vec("v_max", v_max, n, true)?;
        super::check_vec("a_max", a_max, n, true)?;
        super::check_n("q_f", n, q_f.len())?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn trapezoid_table_rows() {
        // Computed from eqs. (9.9)–(9.13) (the book prints no numbers):
        // (q_i, q_f, t_f, |q''_c|) -> t_c, q'_c, q(t_c), q(t_f/2), q(t_f − t_c).
        let rows = [
            (
                0.0, 1.0, 2.0, 2.0, 0.292893, 0.585786, 0.085786, 0.5, 0.914214,
            ),
            (0.0, 1.0, 2.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5),
            (
                1.0, -0.5, 3.0, 1.0, 0.633975, -0.633975, 0.799038, 0.25, -0.299038,
            ),
            (0.0, 90.0, 4.0, 30.0, 1.0, 30.0, 15.0, 45.0, 75.0),
        ];
        for (qi, qf, tf, a, tc, vc, qtc, qm, qtftc) in rows {
            let p = Trapezoid::new(qi, qf, tf, a).expect("feasible");
            assert!(close(p.t_c_s(), tc, 1e-6), "t_c {}", p.t_c_s());
            assert!(close(p.cruise_velocity(), vc, 1e-6));
            assert!(close(p.sample(tc).0, qtc, 1e-6));
            assert!(close(p.sample(tf / 2.0).0, qm, 1e-9));
            assert!(close(p.sample(tf - tc).0, qtftc, 1e-6));
            assert_eq!(p.sample(0.0), (qi, 0.0, 0.0));
            assert_eq!(p.sample(tf), (qf, 0.0, 0.0));
            // Continuity at the phase boundaries.
            for tb in [tc, tf - tc] {
                let (a0, v0, _) = p.sample(tb - 1e-9);
                let (a1, v1, _) = p.sample(tb + 1e-9);
                assert!(close(a0, a1, 1e-7) && close(v0, v1, 1e-6));
            }
        }
        assert!(matches!(
            Trapezoid::new(0.0, 1.0, 2.0, 0.9),
            Err(ControlError::Infeasible(_))
        ));
        assert!(Trapezoid::new(0.0, 1.0, 0.0, 1.0).is_err());
        assert!(Trapezoid::new(0.0, 1.0, 2.0, f64::NAN).is_err());
        let still = Trapezoid::new(0.3, 0.3, 1.0, 1.0).expect("degenerate");
        assert_eq!(still.sample(0.5), (0.3, 0.0, 0.0));
    }

    #[test]
    fn sync_trapezoid_arrives_together_and_honours_limits() {
        let p = SyncTrapezoid::new(
            &[0.0, 1.0, 0.0],
            &[2.0, 0.5, 0.0],
            &[1.0, 2.0, 1.0],
            &[2.0, 1.0, 1.0],
            None,
        )
        .expect("plan");
        // Joint 0: Δ = 2 ≥ v²/a = 0.5 → 2/1 + 1/2 = 2.5 s. Joint 1: Δ = .5 < 4 → 2√.5 = 1.414 s.
        assert!(close(p.duration_s(), 2.5, 1e-12));
        let (mut q, mut qd, mut qdd) = ([0.0; 3], [0.0; 3], [0.0; 3]);
        p.sample(2.5, &mut q, &mut qd, &mut qdd).expect("sample");
        assert_eq!(q, [2.0, 0.5, 0.0]);
        p.sample(1.25, &mut q, &mut qd, &mut qdd).expect("sample");
        assert!(
            close(qd[0], 1.0, 1e-12),
            "slowest joint cruises at its limit"
        );
        assert!(matches!(
            SyncTrapezoid::new(&[0.0], &[2.0], &[1.0], &[2.0], Some(2.0)),
            Err(ControlError::Infeasible(_))
        ));
        assert!(SyncTrapezoid::new(&[0.0], &[2.0], &[0.0], &[2.0], None).is_err());
        // Triangular: Δ = 0.25 < v²/a → t = 2 sqrt(0.25/1) = 1, peak 0.5.
        let tri = SyncTrapezoid::new(&[0.0], &[0.25], &[1.0], &[1.0], None).expect("plan");
        assert!(close(tri.duration_s(), 1.0, 1e-12));
        tri.sample(0.5, &mut q[..1], &mut qd[..1], &mut qdd[..1])
            .expect("sample");
        assert!(close(qd[0], 0.5, 1e-9));
        let none = SyncTrapezoid::new(&[0.3], &[0.3], &[1.0], &[1.0], None).expect("plan");
        none.sample(0.1, &mut q[..1], &mut qd[..1], &mut qdd[..1])
            .expect("sample");
        assert_eq!(q[0], 0.3);
    }

    #[test]
    fn via_points_test_vector() {
        // Computed from eqs. (9.14)–(9.40), end corrections included: q = [0, 1, 3, 2],
        // t = [0, 2, 4, 6], |q''| = 4.
        let pts: [&[f64]; 4] = [&[0.0], &[1.0], &[3.0], &[2.0]];
        let v = ViaPoints::new(&pts, &[0.0, 2.0, 4.0, 6.0], &[4.0]).expect("plan");
        let want = [
            (0.0, 0.0),
            (0.1, 0.02),
            (1.0, 0.483315),
            (2.0, 1.0073),
            (3.0, 2.0),
            (4.0, 2.928115),
            (5.0, 2.483315),
            (5.9, 2.02),
            (6.0, 2.0),
        ];
        let (mut q, mut qd, mut qdd) = ([0.0], [0.0], [0.0]);
        for (t, qw) in want {
            v.sample(t, &mut q, &mut qd, &mut qdd).expect("sample");
            assert!(close(q[0], qw, 1e-6), "q({t}) = {} want {qw}", q[0]);
        }
        v.sample(1.0, &mut q, &mut qd, &mut qdd).expect("sample");
        assert!(close(qd[0], 0.516685, 1e-6));
        v.sample(3.0, &mut q, &mut qd, &mut qdd).expect("sample");
        assert!(close(qd[0], 1.0, 1e-12));
        // Continuity of q and qd everywhere.
        let mut prev = (0.0, 0.0);
        for i in 0..=60000 {
            let t = i as f64 * 1e-4;
            v.sample(t, &mut q, &mut qd, &mut qdd).expect("sample");
            if i > 0 {
                assert!(
                    (q[0] - prev.0).abs() < 1e-3 && (qd[0] - prev.1).abs() < 4.0 * 1e-4 + 1e-9,
                    "t {t}"
                );
            }
            assert!(qdd[0].abs() <= 4.0 + 1e-12);
            prev = (q[0], qd[0]);
        }
        // Infeasible: too small an acceleration.
        assert!(matches!(
            ViaPoints::new(&pts, &[0.0, 2.0, 4.0, 6.0], &[0.1]),
            Err(ControlError::Infeasible(_))
        ));
        assert!(ViaPoints::new(&pts, &[0.0, 2.0, 2.0, 6.0], &[4.0]).is_err());
        // Two points fall back to the §9.1 trapezoid.
        let two = ViaPoints::new(&[&[0.0], &[1.0]], &[0.0, 2.0], &[2.0]).expect("plan");
        two.sample(0.292893, &mut q, &mut qd, &mut qdd)
            .expect("sample");
        assert!(close(q[0], 0.085786, 1e-6));
        two.sample(1.0, &mut q, &mut qd, &mut qdd).expect("sample");
        assert!(close(q[0], 0.5, 1e-9));
    }

    #[test]
    fn quintic_ends_and_limits() {
        let p = Quintic::with_limits(&[0.0, 1.0], &[1.0, -1.0], &[1.0, 1.0], &[2.0, 2.0])
            .expect("plan");
        let (mut q, mut qd, mut qdd) = ([0.0; 2], [0.0; 2], [0.0; 2]);
        p.sample(p.duration_s(), &mut q, &mut qd, &mut qdd)
            .expect("sample");
        assert!(close(q[0], 1.0, 1e-12) && close(q[1], -1.0, 1e-12) && qd[0].abs() < 1e-12);
        p.sample(p.duration_s() / 2.0, &mut q, &mut qd, &mut qdd)
            .expect("sample");
        assert!(qd[1].abs() <= 1.0 + 1e-12 && close(q[1], 0.0, 1e-12));
        for i in 0..1000 {
            p.sample(
                i as f64 * p.duration_s() / 1000.0,
                &mut q,
                &mut qd,
                &mut qdd,
            )
            .expect("sample");
            assert!(
                qd.iter().all(|v| v.abs() <= 1.0 + 1e-9)
                    && qdd.iter().all(|a| a.abs() <= 2.0 + 1e-9)
            );
        }
    }

    proptest! {
        #[test]
        fn sync_trapezoid_never_exceeds_limits(
            qi in prop::collection::vec(-3.0f64..3.0, 3),
            qf in prop::collection::vec(-3.0f64..3.0, 3),
            v in prop::collection::vec(0.1f64..5.0, 3),
            a in prop::collection::vec(0.1f64..10.0, 3),
            stretch in 1.0f64..2.0,
        ) {
            let p0 = SyncTrapezoid::new(&qi, &qf, &v, &a, None).expect("plan");
            let p = SyncTrapezoid::new(&qi, &qf, &v, &a, Some(p0.duration_s() * stretch)).expect("plan");
            let (mut q, mut qd, mut qdd) = ([0.0; 3], [0.0; 3], [0.0; 3]);
            let tf = p.duration_s();
            for i in 0..=200 {
                let t = tf * i as f64 / 200.0;
                p.sample(t, &mut q, &mut qd, &mut qdd).expect("sample");
                for j in 0..3 {
                    prop_assert!(qd[j].abs() <= v[j] * (1.0 + 1e-9), "v {} > {}", qd[j], v[j]);
                    prop_assert!(qdd[j].abs() <= a[j] * (1.0 + 1e-12));
                    let lo = qi[j].min(qf[j]) - 1e-9;
                    let hi = qi[j].max(qf[j]) + 1e-9;
                    prop_assert!(q[j] >= lo && q[j] <= hi);
                }
            }
            p.sample(tf, &mut q, &mut qd, &mut qdd).expect("sample");
            for j in 0..3 {
                prop_assert!((q[j] - qf[j]).abs() < 1e-9);
            }
        }
    }
}
