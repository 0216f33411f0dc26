//! Linear segments with parabolic blends through via points (book §9.2, eqs. 9.14–9.40).

use super::{ControlError, Trajectory, Trapezoid, bad, check_out};
use crate::control::{check_n, check_vec};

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
        check_n("times_s", np, times_s.len())?;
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
        check_vec("acc_abs", acc_abs, n, true)?;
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

/// Two points: the symmetric trapezoid of §9.1 (9.9–9.13).
fn plan_two_points(q: &[f64], t: &[f64], a: f64) -> Result<ViaPlan, ControlError> {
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
    Ok(ViaPlan {
        pieces,
        q_end: q[1],
    })
}

/// The first and last segments with the book's end corrections (9.30–9.40).
struct EndSegments {
    /// q''_1, signed (9.32).
    a1: f64,
    /// Δt_1 (9.36).
    dt1: f64,
    /// Velocity of the first segment (9.30).
    v_first: f64,
    /// q''_n, signed (9.39).
    an: f64,
    /// Δt_n (9.40).
    dtn: f64,
    /// Velocity of the last segment (9.37).
    v_last: f64,
}

impl EndSegments {
    fn new(q: &[f64], t: &[f64], a: f64) -> Result<Self, ControlError> {
        let last = q.len() - 1;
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
        Ok(Self {
            a1,
            dt1,
            v_first,
            an,
            dtn,
            v_last,
        })
    }

    /// Segment velocity v[k] between points k and k+1 (9.15 inside).
    fn seg_v(&self, q: &[f64], t: &[f64], k: usize) -> f64 {
        let last = q.len() - 1;
        if k == 0 {
            self.v_first
        } else if k == last - 1 {
            self.v_last
        } else {
            (q[k + 1] - q[k]) / (t[k + 1] - t[k])
        }
    }
}

/// The linear segments into and the blends at the inner points 1..n−1, appended to `pieces`;
/// returns the end time of the last inner blend.
fn inner_blends(
    q: &[f64],
    t: &[f64],
    a: f64,
    ends: &EndSegments,
    pieces: &mut Vec<Piece>,
) -> Result<f64, ControlError> {
    let last = q.len() - 1;
    let mut prev_end = t[0] + ends.dt1;
    for k in 1..last {
        let v_in = ends.seg_v(q, t, k - 1);
        let v_out = ends.seg_v(q, t, k);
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
    Ok(prev_end)
}

fn plan_joint(q: &[f64], t: &[f64], a: f64) -> Result<ViaPlan, ControlError> {
    let np = q.len();
    let last = np - 1;
    if np == 2 {
        return plan_two_points(q, t, a);
    }
    let ends = EndSegments::new(q, t, a)?;
    let mut pieces = Vec::with_capacity(2 * np);
    pieces.push(Piece {
        t_start: t[0],
        t_ref: t[0],
        c0: q[0],
        c1: 0.0,
        c2: 0.5 * ends.a1,
    });
    let prev_end = inner_blends(q, t, a, &ends, &mut pieces)?;
    let last_start = t[last] - ends.dtn;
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
        c1: ends.v_last,
        c2: 0.0,
    });
    pieces.push(Piece {
        t_start: last_start,
        t_ref: t[last],
        c0: q[last],
        c1: 0.0,
        c2: 0.5 * ends.an,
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
