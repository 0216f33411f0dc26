//! [`SafetyParams`]: the supervisor's stop categories, thresholds and times (serde, unknown
//! keys refused), and their validation. Errors name the offending key.
//!
//! The defaults are a starting point for a risk assessment, not its result; each is
//! documented with the reason it was chosen. Category numbers follow IEC 60204-1
//! (docs/ARCHITECTURE.md, "Facts we rely on"): 0 = remove drive power now, 1 = controlled
//! ramp to standstill then remove power, 2 = controlled stop and hold under power.

// `!(x > 0.0)` is deliberate: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use serde::Deserialize;

use crate::joints::{MAX_JOINTS, Num};

use super::limits::JointLimits;
use super::{FaultClass, StopCategory};

// The stop category of each class, one field per configurable class of the table in
// `class.rs` (which also derives its `Deserialize`).
pub use super::class::Categories;

/// A safety configuration or construction argument that cannot be accepted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SafetyError {
    /// A parameter is out of its range; `key` is its TOML path.
    #[error("invalid safety parameter `{key}`: {reason}")]
    Invalid {
        /// The key, e.g. `categories.estop` or `joint[2].acceleration_rad_s2`.
        key: String,
        /// Why it was refused.
        reason: String,
    },
}

fn invalid(key: impl Into<String>, reason: impl Into<String>) -> SafetyError {
    SafetyError::Invalid {
        key: key.into(),
        reason: reason.into(),
    }
}

/// Speed and separation monitoring terms of book eq. 12.1 (§12.3.3) in the constant-speed
/// form of ISO/TS 15066 §5.5.4 (docs/ARCHITECTURE.md, "Facts we rely on"):
/// `S_p = v_h (T_r + T_s) + v_r T_r + S_s + C + Z_d + Z_r`.
///
/// The defaults are an illustrative test vector (S_p = 1.06 m at v_r = 1 m/s); the book prints
/// no SSM numbers. Replace them with measured values: T_r must include sensing, gateway, bus
/// and drive reaction.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SsmParams {
    /// T_r: robot reaction time, ms.
    pub reaction_time_ms: f64,
    /// T_s: robot stopping time, ms.
    pub stopping_time_ms: f64,
    /// A fixed part of S_s, m (default 0): S_s = this + v_r·T_s/2, the distance of a
    /// constant deceleration from the current speed over T_s (src/safety/ssm.rs).
    pub stopping_distance_m: f64,
    /// C: intrusion distance (ISO 13855), m.
    pub intrusion_m: f64,
    /// Z_d: human position uncertainty of the sensing system, m.
    pub human_uncertainty_m: f64,
    /// Z_r: robot position uncertainty, m.
    pub robot_uncertainty_m: f64,
    /// v_h when the person's speed is not measured, m/s (ISO 13855: 1.6 m/s).
    pub human_speed_m_s: f64,
    /// The speed override's hold ends when the separation exceeds S_p by this much, m
    /// (book §12.3.3: resume at ≥ S_p; the hysteresis avoids chattering).
    pub resume_hysteresis_m: f64,
    /// Below this tool speed the robot counts as standing still for the separation check:
    /// a separation under S_p is then not a violation (the override holds), m/s.
    pub standstill_speed_m_s: f64,
}

impl Default for SsmParams {
    fn default() -> Self {
        Self {
            reaction_time_ms: 100.0,
            stopping_time_ms: 300.0,
            stopping_distance_m: 0.0,
            intrusion_m: 0.05,
            human_uncertainty_m: 0.10,
            robot_uncertainty_m: 0.02,
            human_speed_m_s: 1.6,
            resume_hysteresis_m: 0.05,
            standstill_speed_m_s: 0.02,
        }
    }
}

/// The safety supervisor's parameters; every key optional (defaults below). In the config file
/// this is `[safety.supervisor]`; `reduced_speed_m_s` and `collision_threshold_nm` may be
/// given in `[safety]` instead, and `contact_force_limit_n` as `[ft].force_limit_n`: the
/// config's validation merges them once and refuses two different values.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyParams {
    /// Stop category per fault class.
    pub categories: Categories,
    /// SSM terms.
    pub ssm: SsmParams,
    /// Reduced tool speed while a person is within `near_distance_m`, m/s
    /// (book §11.1: 0.25 m/s; ISO 10218-1 reduced speed 250 mm/s).
    pub reduced_speed_m_s: f64,
    /// A person closer than this makes the reduced speed apply, m. Default 2.0 m: about twice
    /// the SSM distance of the default terms at 1 m/s; site-specific.
    pub near_distance_m: f64,
    /// F/T contact-force limit, N. Default 130 N: the lowest quasi-static force of Table 12.3
    /// (shin, calf), safe for any region when the contacted region is unknown.
    pub contact_force_limit_n: f64,
    /// Collision threshold on the external-torque estimate per joint, N·m. Empty: 20 % of each
    /// joint's torque limit (book §12.2 gives no threshold).
    pub collision_threshold_nm: Vec<f64>,
    /// Standstill: every |qd| at or below this, rad/s (or m/s).
    pub standstill_velocity_rad_s: f64,
    /// Category 2 hold: leaving |q − q_hold| ≤ this escalates to 0, rad (default 0.02 rad ≈
    /// 1.1°, well inside the 5° accuracy of UR's joint-position safety function, UR e-Series
    /// manual).
    pub standstill_position_rad: f64,
    /// Velocity fault above `limit × (1 + this)` (measurement noise allowance).
    pub velocity_tolerance: f64,
    /// Acceleration fault above `limit × (1 + this)` (differentiated signals are noisy).
    pub acceleration_tolerance: f64,
    /// |qd| above `limit × this` is implausible data (out of range), not a real speed.
    pub plausible_velocity_factor: f64,
    /// A separation above this is implausible, m.
    pub max_separation_m: f64,
    /// An encoder whose value is bit-identical for more than this many ticks while its
    /// reference speed exceeds `frozen_min_speed_rad_s` is frozen.
    pub frozen_cycles: u32,
    /// Reference speed above which a joint is "commanded to move", rad/s.
    pub frozen_min_speed_rad_s: f64,
    /// This many consecutive late control ticks (each missed at least one deadline) make a
    /// fault: the loop no longer keeps its rate (default 10).
    pub overrun_count: u32,
    /// One stall of the control loop longer than this is a fault, ms (default 20: Franka's
    /// FCI tolerates about 20 lost commands at 1 kHz, and it is well inside the drives' own
    /// 50 ms command watchdog; docs/ARCHITECTURE.md, "Safety model").
    pub overrun_tolerance_ms: f64,
}

impl Default for SafetyParams {
    fn default() -> Self {
        Self {
            categories: Categories::default(),
            ssm: SsmParams::default(),
            reduced_speed_m_s: 0.25,
            near_distance_m: 2.0,
            contact_force_limit_n: 130.0,
            collision_threshold_nm: Vec::new(),
            standstill_velocity_rad_s: 0.01,
            standstill_position_rad: 0.02,
            velocity_tolerance: 0.05,
            acceleration_tolerance: 0.25,
            plausible_velocity_factor: 4.0,
            max_separation_m: 100.0,
            frozen_cycles: 20,
            frozen_min_speed_rad_s: 0.05,
            overrun_count: 10,
            overrun_tolerance_ms: 20.0,
        }
    }
}

/// Collects the problems of one validation, each naming its key.
#[derive(Default)]
struct Found(Vec<SafetyError>);

impl Found {
    fn add(&mut self, key: impl Into<String>, reason: impl Into<String>) {
        self.0.push(invalid(key, reason));
    }

    fn positive(&mut self, key: &str, v: f64) {
        if !(v.is_finite() && v > 0.0) {
            self.add(key, format!("{} must be finite and > 0", Num(v)));
        }
    }

    fn non_negative(&mut self, key: &str, v: f64) {
        if !(v.is_finite() && v >= 0.0) {
            self.add(key, format!("{} must be finite and ≥ 0", Num(v)));
        }
    }

    /// Finite, > 0 and at most an hour, ms.
    fn duration_ms(&mut self, key: &str, v: f64) {
        self.positive(key, v);
        if v.is_finite() && v > HOUR_MS {
            self.add(key, format!("{} ms is more than an hour", Num(v)));
        }
    }

    fn first(self) -> Result<(), SafetyError> {
        self.0.into_iter().next().map_or(Ok(()), Err)
    }
}

/// The longest time the supervisor is given (ramp, healthy interval, overrun tolerance), ms.
const HOUR_MS: f64 = 3.6e6;

impl Categories {
    /// The categories as [`StopCategory`] in [`FaultClass`] order; refuses an E-stop of
    /// category 2. (A number other than 0, 1, 2 is refused when the TOML is read.)
    pub(crate) fn resolve(&self) -> Result<[StopCategory; FaultClass::COUNT], SafetyError> {
        if self.estop == StopCategory::Cat2 {
            return Err(invalid(
                "categories.estop",
                "an emergency stop must be category 0 or 1, never 2 (IEC 60204-1)",
            ));
        }
        Ok(FaultClass::ALL.map(|class| self.get(class)))
    }
}

impl SafetyParams {
    /// Checks every number (and the categories); the first problem, naming its key.
    pub fn validate(&self) -> Result<(), SafetyError> {
        let mut f = Found::default();
        self.check(&mut f);
        f.first()
    }

    /// Every problem [`SafetyParams::validate`] would find, each naming its key under
    /// `[safety.supervisor]` (`overrun_count`, `ssm.human_speed_m_s`, `categories.estop`).
    pub fn problems(&self) -> Vec<SafetyError> {
        let mut f = Found::default();
        self.check(&mut f);
        f.0
    }

    fn check(&self, f: &mut Found) {
        if let Err(e) = self.categories.resolve() {
            f.0.push(e);
        }
        let s = &self.ssm;
        f.non_negative("ssm.reaction_time_ms", s.reaction_time_ms);
        f.non_negative("ssm.stopping_time_ms", s.stopping_time_ms);
        f.non_negative("ssm.stopping_distance_m", s.stopping_distance_m);
        f.non_negative("ssm.intrusion_m", s.intrusion_m);
        f.non_negative("ssm.human_uncertainty_m", s.human_uncertainty_m);
        f.non_negative("ssm.robot_uncertainty_m", s.robot_uncertainty_m);
        f.positive("ssm.human_speed_m_s", s.human_speed_m_s);
        f.non_negative("ssm.resume_hysteresis_m", s.resume_hysteresis_m);
        f.non_negative("ssm.standstill_speed_m_s", s.standstill_speed_m_s);
        f.positive("reduced_speed_m_s", self.reduced_speed_m_s);
        f.non_negative("near_distance_m", self.near_distance_m);
        f.positive("contact_force_limit_n", self.contact_force_limit_n);
        for (i, &t) in self.collision_threshold_nm.iter().enumerate() {
            f.positive(&format!("collision_threshold_nm[{i}]"), t);
        }
        f.positive("standstill_velocity_rad_s", self.standstill_velocity_rad_s);
        f.positive("standstill_position_rad", self.standstill_position_rad);
        f.non_negative("velocity_tolerance", self.velocity_tolerance);
        f.non_negative("acceleration_tolerance", self.acceleration_tolerance);
        let pv = self.plausible_velocity_factor;
        if !(pv >= 1.0 && pv.is_finite()) {
            f.add(
                "plausible_velocity_factor",
                format!("{} must be finite and ≥ 1", Num(pv)),
            );
        }
        f.positive("max_separation_m", self.max_separation_m);
        if self.frozen_cycles == 0 {
            f.add("frozen_cycles", "must be ≥ 1");
        }
        f.positive("frozen_min_speed_rad_s", self.frozen_min_speed_rad_s);
        if self.overrun_count == 0 {
            f.add("overrun_count", "must be ≥ 1");
        }
        f.duration_ms("overrun_tolerance_ms", self.overrun_tolerance_ms);
    }
}

/// Checks the joint limits the supervisor is built with (1 to `MAX_JOINTS` joints; finite;
/// min < max; soft inside hard; positive speed, acceleration and torque): every problem, each
/// keyed `joint[i].limits.KEY`.
pub(crate) fn limit_problems(limits: &[JointLimits]) -> Vec<SafetyError> {
    let mut f = Found::default();
    if limits.is_empty() || limits.len() > MAX_JOINTS {
        f.add(
            "joint",
            format!("{} joints; expected 1 to {MAX_JOINTS}", limits.len()),
        );
    }
    for (i, l) in limits.iter().enumerate() {
        let [lo, hi] = l.position_rad;
        let [slo, shi] = l.soft_position_rad;
        let key = |k: &str| format!("joint[{i}].limits.{k}");
        let hard_ok = lo.is_finite() && hi.is_finite() && lo < hi;
        if !hard_ok {
            f.add(
                key("position_rad"),
                format!("[{}, {}] must be finite with min < max", Num(lo), Num(hi)),
            );
        }
        if !(slo.is_finite()
            && shi.is_finite()
            && slo < shi
            && (!hard_ok || lo <= slo && shi <= hi))
        {
            f.add(
                key("soft_position_rad"),
                format!(
                    "[{}, {}] must lie inside [{}, {}] with min < max",
                    Num(slo),
                    Num(shi),
                    Num(lo),
                    Num(hi)
                ),
            );
        }
        f.positive(&key("velocity_rad_s"), l.velocity_rad_s);
        f.positive(&key("acceleration_rad_s2"), l.acceleration_rad_s2);
        f.positive(&key("torque_nm"), l.torque_nm);
    }
    f.0
}

/// Checks the two times (finite, > 0, at most an hour) and that a category 1 ramp from full
/// speed at each joint's acceleration limit fits in `stop_ramp_ms` (otherwise every fast stop
/// would escalate): every problem, keyed `stop_ramp_ms` or `healthy_interval_ms`.
pub(crate) fn time_problems(
    limits: &[JointLimits],
    stop_ramp_ms: f64,
    healthy_interval_ms: f64,
) -> Vec<SafetyError> {
    let mut f = Found::default();
    f.duration_ms("stop_ramp_ms", stop_ramp_ms);
    f.duration_ms("healthy_interval_ms", healthy_interval_ms);
    for (i, l) in limits.iter().enumerate() {
        let need_ms = l.velocity_rad_s / l.acceleration_rad_s2 * 1e3;
        if need_ms.is_finite() && need_ms > stop_ramp_ms {
            f.add(
                "stop_ramp_ms",
                format!(
                    "{} ms is shorter than joint {i}'s ramp from full speed \
                     ({need_ms:.1} ms = velocity / acceleration limit)",
                    Num(stop_ramp_ms)
                ),
            );
        }
    }
    f.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_estop_is_not_2() {
        assert_eq!(SafetyParams::default().validate(), Ok(()));
        let p: SafetyParams = toml::from_str("[categories]\nestop = 2\n").expect("parses");
        match p.validate() {
            Err(SafetyError::Invalid { key, .. }) => assert_eq!(key, "categories.estop"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn unknown_keys_and_bad_numbers_are_refused_by_name() {
        assert!(toml::from_str::<SafetyParams>("nope = 1\n").is_err());
        // A number that is no stop category is refused as the TOML is read, by key.
        let e = toml::from_str::<SafetyParams>("[categories]\nfrozen = 3\n")
            .expect_err("3 refused")
            .to_string();
        assert!(e.contains("categories.frozen"), "{e}");
        let p: SafetyParams = toml::from_str("[ssm]\nreaction_time_ms = -1.0\n").expect("parses");
        let e = p.validate().expect_err("refused").to_string();
        assert!(e.contains("ssm.reaction_time_ms"), "{e}");
    }
}
