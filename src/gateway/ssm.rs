//! The speed override of speed and separation monitoring (book §12.3.3, eq. 12.1; ISO/TS 15066
//! §5.5.4): the reference is time-scaled by s ∈ [0, 1] (`control::time_scale`, the path
//! kept) so that
//!
//! * while a person is in the collaborative zone (`near_distance_m`, entered early enough for
//!   the override to have slowed down when the person arrives), the tool's speed on the path,
//!   s·v_path, stays at [`SPEED_SHARE`] of `reduced_speed_m_s`;
//! * the separation d stays at least S_p(s·v_path) + [`SEPARATION_MARGIN_M`]: s falls to 0 as d
//!   falls toward S_p at standstill, a hold (category 2: drives powered, position held, the
//!   phase still running, the supervisor still watching);
//! * the hold ends by itself once d > S_p + margin + `resume_hysteresis_m` (book §12.3.3: "the
//!   robot may resume motion automatically").
//!
//! v_path is the tool speed |J_v(q) q'(τ)| the unscaled path would have, the largest over a
//! short look-ahead (q' + q''·h, h up to [`LOOKAHEAD_S`]) so that s falls before the path
//! speeds up. The supervisor stops the robot only when the monitored limit is violated anyway
//! (`safety/supervisor/tick.rs`).

use nalgebra::Matrix6xX;

use crate::control::Trajectory;
use crate::control::time_scale::{TimeScale, rate_bound};
use crate::model::RobotModel;
use crate::safety::ssm::{allowed_robot_speed, protective_separation};
use crate::safety::{HumanInput, SafetyParams, SsmParams, TickInput};

/// The share of the reduced speed the override aims for (the rest covers the tracking error
/// and the noise of the tool-speed estimate the supervisor checks).
pub const SPEED_SHARE: f64 = 0.85;

/// The override keeps S_p this much inside the separation, m (the tracking lag and the noise
/// of the tool-speed estimate near the hold).
pub const SEPARATION_MARGIN_M: f64 = 0.02;

/// The lag between the override's choice and the measured tool speed (the controller's
/// tracking and the velocity estimate), s: the person's approach over it is kept too.
pub const LAG_S: f64 = 0.05;

/// The look-ahead on the path, s of path time.
pub const LOOKAHEAD_S: f64 = 0.1;

/// What the override decided at the last tick (recorded per tick).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SsmSample {
    /// The override s.
    pub s: f64,
    /// The s it moves toward.
    pub s_target: f64,
    /// The person's separation, m (`None`: nobody seen).
    pub separation_m: Option<f64>,
    /// The person's measured speed toward the robot, m/s (`None`: not measured).
    pub human_speed_m_s: Option<f64>,
    /// S_p at the override's own speed s·v_path, m.
    pub s_p_m: Option<f64>,
    /// Holding (s driven to 0 by the separation).
    pub held: bool,
}

/// What the override did over the run, for the summary. Times are the gateway's ns.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SsmReport {
    /// When s first fell below 1.
    pub slowed_ns: Option<u64>,
    /// The lowest s, and when.
    pub lowest_s: Option<(f64, u64)>,
    /// Holds begun, the first one's start and the last one's end.
    pub holds: u32,
    pub hold_ns: Option<u64>,
    pub hold_end_ns: Option<u64>,
    /// When s last came back to 1 after a slow-down.
    pub resumed_ns: Option<u64>,
    /// The closest separation seen while running, with the supervisor's S_p (at the measured
    /// tool speed) at that tick, m.
    pub closest: Option<(f64, f64)>,
    /// The largest tool speed measured while a person was within `near_distance_m`, m/s.
    pub zone_tool_speed_m_s: Option<f64>,
    /// The largest tool speed measured while held, m/s.
    pub held_tool_speed_m_s: Option<f64>,
}

/// The speed override (built once; no allocation per tick).
pub struct SpeedOverride {
    ssm: SsmParams,
    reduced_m_s: f64,
    near_m: f64,
    base_rate: f64,
    scale: TimeScale,
    jac: Matrix6xX<f64>,
    /// v_path, m/s (from the last sample).
    path_speed: f64,
    held: bool,
    last_ns: Option<u64>,
    last: SsmSample,
    report: SsmReport,
}

/// The rate bound when the trajectory leaves no acceleration for scaling: a stop from full
/// speed within half the stopping time T_s (or 0.1 s).
fn fallback_rate(ssm: &SsmParams) -> f64 {
    2.0 / (ssm.stopping_time_ms * 1e-3).max(0.1)
}

impl SpeedOverride {
    /// For `n` joints following `traj` (its rate bound from the joints' acceleration limits,
    /// `control::time_scale::rate_bound`).
    pub fn new(p: &SafetyParams, traj: Option<&dyn Trajectory>, acc_limit: &[f64]) -> Self {
        let n = acc_limit.len();
        let base_rate = traj
            .and_then(|t| rate_bound(t, acc_limit))
            .unwrap_or_else(|| fallback_rate(&p.ssm));
        Self {
            ssm: p.ssm.clone(),
            reduced_m_s: p.reduced_speed_m_s,
            near_m: p.near_distance_m,
            base_rate,
            scale: TimeScale::new(base_rate).unwrap_or(TimeScale::SLOW),
            jac: Matrix6xX::zeros(n),
            path_speed: 0.0,
            held: false,
            last_ns: None,
            last: SsmSample {
                s: 1.0,
                s_target: 1.0,
                separation_m: None,
                human_speed_m_s: None,
                s_p_m: None,
                held: false,
            },
            report: SsmReport::default(),
        }
    }

    /// A new motion from τ = 0 (the drives enabled), its approach bounding the rate too.
    pub fn restart(&mut self, approach: Option<&dyn Trajectory>, acc_limit: &[f64], now_ns: u64) {
        let mut rate = self.base_rate;
        if let Some(a) = approach {
            rate = rate.min(rate_bound(a, acc_limit).unwrap_or_else(|| fallback_rate(&self.ssm)));
        }
        if let Ok(ts) = TimeScale::new(rate) {
            self.scale = ts;
        }
        self.scale.restart();
        self.held = false;
        // The path's time counts from the start of the motion (`now_ns`), as it did before
        // the override: the first sample, a tick later, is a period along the path.
        self.last_ns = Some(now_ns);
    }

    /// The rate bound ṡ_max in use, 1/s.
    pub fn rate_bound(&self) -> f64 {
        self.scale.sdot_max()
    }

    /// v_path: the tool speed of the unscaled path at the last sample (with the look-ahead),
    /// m/s.
    pub fn path_speed(&self) -> f64 {
        self.path_speed
    }

    /// The override at the last tick.
    pub fn sample(&self) -> SsmSample {
        self.last
    }

    /// The run's figures.
    pub fn report(&self) -> &SsmReport {
        &self.report
    }

    /// One tick while running: chooses s for the person seen, steps it and returns the path
    /// time τ to sample at.
    pub fn step(&mut self, now_ns: u64, human: Option<HumanInput>) -> f64 {
        let dt = self
            .last_ns
            .map_or(0.0, |t0| now_ns.saturating_sub(t0) as f64 * 1e-9);
        self.last_ns = Some(now_ns);
        let (target, separation) = self.target(human);
        let was_held = self.last.held;
        let s0 = self.scale.s();
        let tau = self.scale.step(target, dt);
        let s = self.scale.s();
        let s_p = separation.map(|_| {
            let v_h = human.and_then(|h| h.speed_m_s);
            protective_separation(&self.ssm, s * self.path_speed, v_h).s_p_m
        });
        self.last = SsmSample {
            s,
            s_target: target,
            separation_m: separation,
            human_speed_m_s: human.and_then(|h| h.speed_m_s),
            s_p_m: s_p,
            held: self.held,
        };
        let r = &mut self.report;
        if s < 1.0 && r.slowed_ns.is_none() {
            r.slowed_ns = Some(now_ns);
        }
        if r.lowest_s.is_none_or(|(l, _)| s < l) && s < 1.0 {
            r.lowest_s = Some((s, now_ns));
        }
        if self.held && !was_held {
            r.holds += 1;
            r.hold_ns.get_or_insert(now_ns);
        } else if !self.held && was_held {
            r.hold_end_ns = Some(now_ns);
        }
        if s >= 1.0 && s0 < 1.0 {
            r.resumed_ns = Some(now_ns);
        }
        tau
    }

    /// The target s for the person seen (the module doc), and the separation.
    fn target(&mut self, human: Option<HumanInput>) -> (f64, Option<f64>) {
        let Some(h) = human else {
            self.held = false;
            return (1.0, None);
        };
        let d = h.distance_m;
        if !d.is_finite() {
            return (0.0, None);
        }
        let v_path = self.path_speed.max(1e-6);
        let stop_t = 1.0 / self.scale.sdot_max();
        let v_h = h.speed_m_s.unwrap_or(self.ssm.human_speed_m_s).max(0.0);
        let lead_m = v_h * (stop_t + self.ssm.reaction_time_ms * 1e-3);
        let mut target: f64 = 1.0;
        if d < self.near_m + lead_m {
            target = target.min(SPEED_SHARE * self.reduced_m_s / v_path);
        }
        let at_rest = protective_separation(&self.ssm, 0.0, h.speed_m_s).s_p_m;
        let margin = SEPARATION_MARGIN_M + v_h * LAG_S;
        let v_allow = allowed_robot_speed(&self.ssm, d, h.speed_m_s, margin, stop_t);
        if self.held {
            self.held = d <= at_rest + margin + self.ssm.resume_hysteresis_m;
        } else {
            self.held = v_allow <= 0.0;
        }
        if self.held {
            target = 0.0;
        } else {
            target = target.min(v_allow / v_path);
        }
        (target, Some(d))
    }

    /// The path at τ as sampled (before scaling): keeps v_path for the next tick's choice.
    pub fn observe_path(&mut self, model: &dyn RobotModel, q: &[f64], qd: &[f64], qdd: &[f64]) {
        let n = q.len().min(self.jac.ncols());
        if model.jacobian(&q[..n], &mut self.jac).is_err() {
            self.path_speed = f64::INFINITY;
            return;
        }
        let mut v_max: f64 = 0.0;
        for h in [0.0, 0.5 * LOOKAHEAD_S, LOOKAHEAD_S] {
            let mut v = [0.0f64; 3];
            for (r, vr) in v.iter_mut().enumerate() {
                *vr = (0..n)
                    .map(|j| self.jac[(r, j)] * (qd[j] + qdd[j] * h))
                    .sum();
            }
            v_max = v_max.max((v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt());
        }
        self.path_speed = if v_max.is_finite() {
            v_max
        } else {
            f64::INFINITY
        };
    }

    /// The reference velocity and acceleration of the sampled path, time-scaled.
    pub fn scale(&self, qd: &mut [f64], qdd: &mut [f64]) {
        self.scale.scale(qd, qdd);
    }

    /// The supervisor's tick input while running: the closest separation against its S_p, and
    /// the tool speed with a person in the zone.
    pub fn observe(&mut self, tick: &TickInput) {
        let (Some(h), Some(v)) = (tick.human, tick.tool_speed_m_s) else {
            return;
        };
        let d = h.distance_m;
        if !(d.is_finite() && v.is_finite()) {
            return;
        }
        let v_r = h.robot_speed_toward_m_s.unwrap_or(v);
        let s_p = protective_separation(&self.ssm, v_r, h.speed_m_s).s_p_m;
        let r = &mut self.report;
        if r.closest.is_none_or(|(c, _)| d < c) {
            r.closest = Some((d, s_p));
        }
        if d < self.near_m {
            let m = r.zone_tool_speed_m_s.get_or_insert(0.0);
            *m = m.max(v);
        }
        if self.held && self.scale.s() == 0.0 {
            let m = r.held_tool_speed_m_s.get_or_insert(0.0);
            *m = m.max(v);
        }
    }
}

/// The override's figures as the run summary shows them (seconds from the run's start, m,
/// m/s); `None` fields did not happen.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SsmSummary {
    /// The rate bound ṡ_max, 1/s.
    pub rate_bound_1_s: f64,
    pub slowed_s: Option<f64>,
    pub lowest_s: Option<f64>,
    pub lowest_at_s: Option<f64>,
    pub holds: u32,
    pub hold_s: Option<f64>,
    pub hold_end_s: Option<f64>,
    pub resumed_s: Option<f64>,
    pub closest_m: Option<f64>,
    /// The supervisor's S_p at the closest separation, m.
    pub s_p_at_closest_m: Option<f64>,
    pub zone_tool_speed_m_s: Option<f64>,
    pub held_tool_speed_m_s: Option<f64>,
}

impl SsmSummary {
    /// The figures of `o`, times from `t0_ns`; `None` when no person was ever seen.
    pub fn of(o: &SpeedOverride, t0_ns: u64) -> Option<Self> {
        let r = o.report();
        r.closest?;
        let t = |ns: u64| ns.saturating_sub(t0_ns) as f64 * 1e-9;
        Some(Self {
            rate_bound_1_s: o.rate_bound(),
            slowed_s: r.slowed_ns.map(t),
            lowest_s: r.lowest_s.map(|l| l.0),
            lowest_at_s: r.lowest_s.map(|l| t(l.1)),
            holds: r.holds,
            hold_s: r.hold_ns.map(t),
            hold_end_s: r.hold_end_ns.map(t),
            resumed_s: r.resumed_ns.map(t),
            closest_m: r.closest.map(|c| c.0),
            s_p_at_closest_m: r.closest.map(|c| c.1),
            zone_tool_speed_m_s: r.zone_tool_speed_m_s,
            held_tool_speed_m_s: r.held_tool_speed_m_s,
        })
    }

    /// One line for a person.
    pub fn line(&self, reduced_speed_m_s: f64) -> String {
        let f = |x: Option<f64>, d: usize| x.map_or("-".to_string(), |v| format!("{v:.d$}"));
        let mut out = match self.slowed_s {
            None => "speed override: never slowed".to_string(),
            Some(t) => format!(
                "speed override: slowed from {t:.2} s, lowest s {} at {} s",
                f(self.lowest_s, 3),
                f(self.lowest_at_s, 2)
            ),
        };
        if self.holds > 0 {
            out += &format!(
                "; held {} time(s) from {} s to {} s",
                self.holds,
                f(self.hold_s, 2),
                f(self.hold_end_s, 2)
            );
        }
        if let Some(t) = self.resumed_s {
            out += &format!("; full speed again at {t:.2} s");
        }
        out += &format!(
            "; closest separation {} m (S_p {} m); tool speed in the zone max {} m/s (reduced {reduced_speed_m_s:.2})",
            f(self.closest_m, 3),
            f(self.s_p_at_closest_m, 3),
            f(self.zone_tool_speed_m_s, 3),
        );
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::two_link::{TwoLinkArm, TwoLinkParams};

    fn person(d: f64, v: f64) -> Option<HumanInput> {
        Some(HumanInput {
            distance_m: d,
            speed_m_s: Some(v),
            robot_speed_toward_m_s: None,
        })
    }

    /// The two-link arm stretched along x with the shoulder turning at 1 rad/s: the tool moves
    /// at 2 m/s (|J_v q'| = l1 + l2).
    fn at_two_m_s(o: &mut SpeedOverride) {
        let m = TwoLinkArm::new(TwoLinkParams::book(1.0, 1.0, 1.0, 1.0, 9.81)).expect("arm");
        o.observe_path(&m, &[0.0, 0.0], &[1.0, 0.0], &[0.0, 0.0]);
        assert!((o.path_speed - 2.0).abs() < 1e-9, "{}", o.path_speed);
    }

    #[test]
    fn target_follows_the_formula() {
        let p = SafetyParams::default();
        let mut o = SpeedOverride::new(&p, None, &[30.0, 30.0]);
        at_two_m_s(&mut o);
        // Nobody: full speed. Far outside the zone: full speed.
        assert_eq!(o.target(None).0, 1.0);
        assert_eq!(o.target(person(4.0, 0.0)).0, 1.0);
        // In the zone, far from S_p: 0.85 × 0.25 / 2.
        let (s, _) = o.target(person(1.5, 0.0));
        assert!((s - 0.85 * 0.25 / 2.0).abs() < 1e-12, "{s}");
        // Close: v_r from eq. 12.1 with the margin, over 2 m/s. T_s is 0.3 s (longer than the
        // override's own stop), so per m/s: T_r + T_s/2 = 0.25 s.
        let (s, _) = o.target(person(0.2, 0.0));
        let expect = (0.2 - 0.02 - 0.17) / 0.25 / 2.0;
        assert!((s - expect).abs() < 1e-12, "{s} vs {expect}");
        // At S_p at rest (+ margin): a hold; it stays until S_p + margin + hysteresis.
        assert_eq!(o.target(person(0.18, 0.0)).0, 0.0);
        assert!(o.held);
        assert_eq!(o.target(person(0.23, 0.0)).0, 0.0);
        assert!(o.target(person(0.2401, 0.0)).0 > 0.0);
        assert!(!o.held);
    }
}
