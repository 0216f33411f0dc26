//! External joint torque and a simple collision detector.
//!
//! Book references:
//! - §7.3.4: joint torque sensors let the robot react to forces anywhere on the mechanism; with
//!   the dynamic model (5.56), τ_ext = τ_meas − (B(q)q̈ + C(q, q̇)q̇ + g(q)). The model torque is
//!   computed by the caller (`model/`) and passed in as a slice.
//! - §7.2.1: an ideal reducer multiplies the motor torque by kr, so without a torque sensor the
//!   joint torque is estimated from the motor current as τ = kr·k_t·i (friction and gear
//!   efficiency are not modelled, as in the book).
//!
//! Slices in, fixed-capacity state ([`MAX_JOINTS`]), no allocation per update, no panic. A
//! non-finite input is an error naming the joint; the detector's state is then unchanged and the
//! caller (the safety supervisor) treats the error as a fault.

use serde::{Deserialize, Serialize};

use crate::joints::MAX_JOINTS;

/// Errors of the external-torque functions and the collision detector.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum ExternalTorqueError {
    /// Two slices that must be as long as each other are not.
    #[error("`{what}` has {got} entries, expected {expected}")]
    LengthMismatch {
        /// Which argument.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The length required.
        expected: usize,
    },
    /// An input was NaN or infinite.
    #[error("`{what}` for joint {joint} is not finite")]
    NonFinite {
        /// Which argument.
        what: &'static str,
        /// Joint index.
        joint: usize,
    },
    /// `dt_s` was NaN, infinite, zero or negative.
    #[error("sample interval dt_s = {dt_s} s is not finite and > 0")]
    InvalidDt {
        /// The value received.
        dt_s: f64,
    },
}

fn same_len(what: &'static str, got: usize, expected: usize) -> Result<(), ExternalTorqueError> {
    if got == expected {
        Ok(())
    } else {
        Err(ExternalTorqueError::LengthMismatch {
            what,
            got,
            expected,
        })
    }
}

fn all_finite(what: &'static str, xs: &[f64]) -> Result<(), ExternalTorqueError> {
    match xs.iter().position(|x| !x.is_finite()) {
        Some(joint) => Err(ExternalTorqueError::NonFinite { what, joint }),
        None => Ok(()),
    }
}

/// Joint torque from motor current: τ = kr·k_t·i (§7.2.1, τ_joint = kr·τ_m with τ_m = k_t·i).
/// Units: A, N·m/A → N·m at the joint. Ideal gear (no friction, efficiency 1).
pub fn motor_current_to_joint_torque(
    current_a: f64,
    torque_constant_nm_per_a: f64,
    gear_ratio: f64,
) -> f64 {
    gear_ratio * torque_constant_nm_per_a * current_a
}

/// [`motor_current_to_joint_torque`] for every joint: `out[i] = kr[i]·kt[i]·current[i]`. All
/// slices must have the same length; on error `out` is untouched.
pub fn motor_currents_to_joint_torques(
    current_a: &[f64],
    torque_constant_nm_per_a: &[f64],
    gear_ratio: &[f64],
    out_nm: &mut [f64],
) -> Result<(), ExternalTorqueError> {
    let n = current_a.len();
    same_len(
        "torque_constant_nm_per_a",
        torque_constant_nm_per_a.len(),
        n,
    )?;
    same_len("gear_ratio", gear_ratio.len(), n)?;
    same_len("out_nm", out_nm.len(), n)?;
    all_finite("current_a", current_a)?;
    all_finite("torque_constant_nm_per_a", torque_constant_nm_per_a)?;
    all_finite("gear_ratio", gear_ratio)?;
    for i in 0..n {
        let tau =
            motor_current_to_joint_torque(current_a[i], torque_constant_nm_per_a[i], gear_ratio[i]);
        if !tau.is_finite() {
            return Err(ExternalTorqueError::NonFinite {
                what: "joint torque (overflow)",
                joint: i,
            });
        }
        out_nm[i] = tau;
    }
    Ok(())
}

/// External joint torque τ_ext = τ_meas − τ_model(q, q̇, q̈) (§7.3.4), N·m per joint. The model
/// torque is the caller's inverse dynamics at the measured state. All slices must have the same
/// length; on error `out_nm` is untouched.
pub fn external_torque(
    measured_nm: &[f64],
    model_nm: &[f64],
    out_nm: &mut [f64],
) -> Result<(), ExternalTorqueError> {
    let n = measured_nm.len();
    same_len("model_nm", model_nm.len(), n)?;
    same_len("out_nm", out_nm.len(), n)?;
    all_finite("measured_nm", measured_nm)?;
    all_finite("model_nm", model_nm)?;
    for i in 0..n {
        let d = measured_nm[i] - model_nm[i];
        if !d.is_finite() {
            return Err(ExternalTorqueError::NonFinite {
                what: "external torque (overflow)",
                joint: i,
            });
        }
        out_nm[i] = d;
    }
    Ok(())
}

/// A set of joints (bit i = joint i).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct JointMask(pub u16);

// One bit per joint.
const _: () = assert!(MAX_JOINTS <= u16::BITS as usize);

impl JointMask {
    /// No joint.
    pub const NONE: JointMask = JointMask(0);

    /// True if joint `i` is in the set.
    pub fn contains(self, i: usize) -> bool {
        i < MAX_JOINTS && self.0 & (1 << i) != 0
    }
    /// True if any joint is in the set.
    pub fn any(self) -> bool {
        self.0 != 0
    }
    /// Number of joints in the set.
    pub fn count(self) -> u32 {
        self.0.count_ones()
    }
    /// The joint indices in the set, ascending.
    pub fn iter(self) -> impl Iterator<Item = usize> {
        (0..MAX_JOINTS).filter(move |&i| self.contains(i))
    }
    fn insert(&mut self, i: usize) {
        if i < MAX_JOINTS {
            self.0 |= 1 << i;
        }
    }
}

fn d_debounce() -> u32 {
    1
}

/// Collision detector configuration (serde; unknown fields are rejected).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollisionConfig {
    /// Per-joint threshold on |τ_ext| (after the filter), N·m, each finite and > 0. Its length
    /// is the number of joints, 1..=[`MAX_JOINTS`].
    pub thresholds_nm: Vec<f64>,
    /// Cut-off of a first-order low-pass on τ_ext, Hz (> 0); none for no filter.
    #[serde(default)]
    pub lowpass_cutoff_hz: Option<f64>,
    /// Consecutive samples over the threshold before a joint counts as collided (≥ 1).
    #[serde(default = "d_debounce")]
    pub debounce_samples: u32,
}

/// A config value that failed validation; names the field (and the joint, for thresholds).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("collision config: `{field}`{}: {reason}", .joint.map(|j| format!("[{j}]")).unwrap_or_default())]
pub struct CollisionConfigError {
    /// The offending field, as spelled in the config file.
    pub field: &'static str,
    /// The joint index, for per-joint fields.
    pub joint: Option<usize>,
    /// What is wrong with it.
    pub reason: &'static str,
}

/// The detector's verdict on one sample.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CollisionStatus {
    /// Joints whose filtered |τ_ext| is over the threshold on this sample.
    pub exceeded: JointMask,
    /// Joints over the threshold for at least `debounce_samples` consecutive samples.
    pub collided: JointMask,
}

impl CollisionStatus {
    /// True if any joint has collided (debounced).
    pub fn collision(&self) -> bool {
        self.collided.any()
    }
}

/// Per-joint threshold collision detector with optional low-pass filter and debounce.
/// Not latching: a joint leaves `collided` when it falls below the threshold (the safety
/// supervisor latches the stop).
#[derive(Clone, Debug)]
pub struct CollisionDetector {
    n: usize,
    thresholds_nm: [f64; MAX_JOINTS],
    omega_c_rad_s: Option<f64>,
    debounce: u32,
    filtered_nm: [f64; MAX_JOINTS],
    over_count: [u32; MAX_JOINTS],
    primed: bool,
}

impl CollisionDetector {
    /// Validates `cfg` and builds the detector.
    pub fn new(cfg: &CollisionConfig) -> Result<Self, CollisionConfigError> {
        let n = cfg.thresholds_nm.len();
        if n == 0 || n > MAX_JOINTS {
            return Err(CollisionConfigError {
                field: "thresholds_nm",
                joint: None,
                reason: "needs 1..=16 entries (MAX_JOINTS)",
            });
        }
        let mut thresholds_nm = [f64::INFINITY; MAX_JOINTS];
        for (j, &t) in cfg.thresholds_nm.iter().enumerate() {
            if !(t.is_finite() && t > 0.0) {
                return Err(CollisionConfigError {
                    field: "thresholds_nm",
                    joint: Some(j),
                    reason: "must be finite and > 0",
                });
            }
            thresholds_nm[j] = t;
        }
        if cfg
            .lowpass_cutoff_hz
            .is_some_and(|f| !(f.is_finite() && f > 0.0))
        {
            return Err(CollisionConfigError {
                field: "lowpass_cutoff_hz",
                joint: None,
                reason: "must be finite and > 0",
            });
        }
        if cfg.debounce_samples == 0 {
            return Err(CollisionConfigError {
                field: "debounce_samples",
                joint: None,
                reason: "must be >= 1",
            });
        }
        Ok(Self {
            n,
            thresholds_nm,
            omega_c_rad_s: cfg.lowpass_cutoff_hz.map(|f| std::f64::consts::TAU * f),
            debounce: cfg.debounce_samples,
            filtered_nm: [0.0; MAX_JOINTS],
            over_count: [0; MAX_JOINTS],
            primed: false,
        })
    }

    /// Number of joints.
    pub fn joints(&self) -> usize {
        self.n
    }

    /// The filtered external torque of the last sample, N·m.
    pub fn filtered_nm(&self) -> &[f64] {
        &self.filtered_nm[..self.n]
    }

    /// Forgets the filter state and the debounce counts.
    pub fn reset(&mut self) {
        self.filtered_nm = [0.0; MAX_JOINTS];
        self.over_count = [0; MAX_JOINTS];
        self.primed = false;
    }

    /// Feeds τ_ext (N·m, one per joint) taken `dt_s` after the previous sample. The filter is
    /// y += α(x − y) with α = 1 − e^{−ω_c·dt}, exact for any dt; the first sample (and the first
    /// after [`CollisionDetector::reset`]) initialises it to the input. A long gap makes α → 1,
    /// i.e. the filter follows the new sample, so it cannot blow up.
    pub fn update(
        &mut self,
        tau_ext_nm: &[f64],
        dt_s: f64,
    ) -> Result<CollisionStatus, ExternalTorqueError> {
        same_len("tau_ext_nm", tau_ext_nm.len(), self.n)?;
        all_finite("tau_ext_nm", tau_ext_nm)?;
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(ExternalTorqueError::InvalidDt { dt_s });
        }
        let alpha = match (self.omega_c_rad_s, self.primed) {
            (Some(w), true) => -(-w * dt_s).exp_m1(),
            _ => 1.0,
        };
        self.primed = true;
        let mut status = CollisionStatus::default();
        for (j, &x) in tau_ext_nm.iter().enumerate() {
            let y = self.filtered_nm[j] + alpha * (x - self.filtered_nm[j]);
            self.filtered_nm[j] = y;
            if y.abs() > self.thresholds_nm[j] {
                status.exceeded.insert(j);
                self.over_count[j] = self.over_count[j].saturating_add(1);
                if self.over_count[j] >= self.debounce {
                    status.collided.insert(j);
                }
            } else {
                self.over_count[j] = 0;
            }
        }
        Ok(status)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn cfg(th: &[f64], fc: Option<f64>, debounce: u32) -> CollisionConfig {
        CollisionConfig {
            thresholds_nm: th.to_vec(),
            lowpass_cutoff_hz: fc,
            debounce_samples: debounce,
        }
    }

    #[test]
    fn current_to_torque_through_the_gear() {
        // k_t = 0.1 N·m/A, kr = 100, 2 A → 20 N·m at the joint (§7.2.1: τ_joint = kr·τ_m).
        assert!((motor_current_to_joint_torque(2.0, 0.1, 100.0) - 20.0).abs() < 1e-12);
        let mut out = [0.0; 3];
        motor_currents_to_joint_torques(
            &[1.0, -2.0, 0.5],
            &[0.1, 0.2, 0.05],
            &[100.0, 50.0, 10.0],
            &mut out,
        )
        .expect("ok");
        assert_eq!(out, [10.0, -20.0, 0.25]);
        assert_eq!(
            motor_currents_to_joint_torques(&[1.0], &[0.1, 0.2], &[1.0], &mut [0.0]),
            Err(ExternalTorqueError::LengthMismatch {
                what: "torque_constant_nm_per_a",
                got: 2,
                expected: 1
            })
        );
    }

    #[test]
    fn external_torque_subtracts_the_model() {
        // Quasi-static two-link arm: τ_meas = g(q) + contact; the model torque is g(q).
        let model = [12.5, 3.2];
        let measured = [14.0, 2.7];
        let mut out = [0.0; 2];
        external_torque(&measured, &model, &mut out).expect("ok");
        assert!((out[0] - 1.5).abs() < 1e-12 && (out[1] + 0.5).abs() < 1e-12);
        let mut out = [7.0; 2];
        assert_eq!(
            external_torque(&[1.0, f64::NAN], &model, &mut out),
            Err(ExternalTorqueError::NonFinite {
                what: "measured_nm",
                joint: 1
            })
        );
        assert_eq!(out, [7.0; 2], "untouched on error");
        assert!(matches!(
            external_torque(&[1.0], &model, &mut [0.0]),
            Err(ExternalTorqueError::LengthMismatch { .. })
        ));
    }

    #[test]
    fn debounce_needs_consecutive_samples() {
        let mut d = CollisionDetector::new(&cfg(&[5.0, 5.0, 5.0], None, 3)).expect("cfg");
        let over = [0.0, 6.0, -7.0];
        let s = d.update(&over, 1e-3).expect("ok");
        assert_eq!(s.exceeded, JointMask(0b110));
        assert!(!s.collision());
        d.update(&over, 1e-3).expect("ok");
        // A dip below the threshold on joint 2 restarts its count.
        d.update(&[0.0, 6.0, 1.0], 1e-3).expect("ok");
        let s = d.update(&over, 1e-3).expect("ok");
        assert_eq!(s.collided, JointMask(0b010));
        assert_eq!(s.collided.iter().collect::<Vec<_>>(), vec![1]);
        d.update(&over, 1e-3).expect("ok");
        let s = d.update(&over, 1e-3).expect("ok");
        assert_eq!(s.collided, JointMask(0b110));
        // Not latching.
        let s = d.update(&[0.0; 3], 1e-3).expect("ok");
        assert!(!s.collision() && !s.exceeded.any());
    }

    #[test]
    fn lowpass_rejects_a_short_spike_but_not_a_sustained_contact() {
        // 10 Hz cut-off at 1 kHz: a 2-sample 20 N·m spike rises to ≈ 20·(1 − e^{−0.126}) ≈ 2.4 N·m.
        let mut d = CollisionDetector::new(&cfg(&[5.0], Some(10.0), 1)).expect("cfg");
        d.update(&[0.0], 1e-3).expect("ok");
        let mut hit = false;
        for k in 0..100 {
            let x = if (10..12).contains(&k) { 20.0 } else { 0.0 };
            hit |= d.update(&[x], 1e-3).expect("ok").collision();
        }
        assert!(!hit, "spike filtered out");
        // Sustained 8 N·m: the filter reaches 5 N·m after ln(8/3)/ω_c ≈ 15.6 ms.
        let mut first = None;
        for k in 0..100 {
            if d.update(&[8.0], 1e-3).expect("ok").collision() && first.is_none() {
                first = Some(k);
            }
        }
        let first = first.expect("detected");
        assert!((14..=17).contains(&first), "detected after {first} ms");
    }

    #[test]
    fn bad_input_is_an_error_and_keeps_state() {
        let mut d = CollisionDetector::new(&cfg(&[1.0, 1.0], Some(5.0), 1)).expect("cfg");
        d.update(&[0.5, 0.2], 1e-3).expect("ok");
        assert_eq!(
            d.update(&[0.5, f64::INFINITY], 1e-3),
            Err(ExternalTorqueError::NonFinite {
                what: "tau_ext_nm",
                joint: 1
            })
        );
        assert!(matches!(
            d.update(&[0.5, 0.2], -1.0),
            Err(ExternalTorqueError::InvalidDt { .. })
        ));
        assert!(matches!(
            d.update(&[0.5], 1e-3),
            Err(ExternalTorqueError::LengthMismatch { .. })
        ));
        assert_eq!(d.filtered_nm(), &[0.5, 0.2]);
    }

    #[test]
    fn config_validation_names_field_and_joint() {
        let e = CollisionDetector::new(&cfg(&[1.0, 0.0], None, 1)).expect_err("err");
        assert_eq!((e.field, e.joint), ("thresholds_nm", Some(1)));
        assert!(e.to_string().contains("thresholds_nm`[1]"), "{e}");
        assert_eq!(
            CollisionDetector::new(&cfg(&[], None, 1))
                .err()
                .map(|e| e.field),
            Some("thresholds_nm")
        );
        assert_eq!(
            CollisionDetector::new(&cfg(&[1.0; 17], None, 1))
                .err()
                .map(|e| e.field),
            Some("thresholds_nm")
        );
        assert_eq!(
            CollisionDetector::new(&cfg(&[1.0], Some(f64::NAN), 1))
                .err()
                .map(|e| e.field),
            Some("lowpass_cutoff_hz")
        );
        assert_eq!(
            CollisionDetector::new(&cfg(&[1.0], None, 0))
                .err()
                .map(|e| e.field),
            Some("debounce_samples")
        );
        let c: CollisionConfig = toml::from_str(
            "thresholds_nm = [20.0, 20.0, 10.0]\nlowpass_cutoff_hz = 15.0\ndebounce_samples = 3\n",
        )
        .expect("parses");
        assert_eq!(CollisionDetector::new(&c).expect("ok").joints(), 3);
        assert!(
            toml::from_str::<CollisionConfig>("thresholds_nm = [1.0]\ndebounce = 3\n").is_err()
        );
    }

    proptest! {
        /// Any input: no panic; with debounce 1 and no filter, `collided` is exactly the set of
        /// joints with |τ_ext| over the threshold.
        #[test]
        fn unfiltered_detector_matches_thresholds(
            taus in prop::collection::vec(prop::collection::vec(-50.0f64..50.0, 6), 1..50),
            th in prop::collection::vec(0.1f64..40.0, 6),
        ) {
            let mut d = CollisionDetector::new(&cfg(&th, None, 1)).expect("cfg");
            for t in taus {
                let s = d.update(&t, 1e-3).expect("ok");
                for j in 0..6 {
                    prop_assert_eq!(s.collided.contains(j), t[j].abs() > th[j]);
                }
            }
        }

        #[test]
        fn never_panics(xs in prop::collection::vec(any::<f64>(), 0..20), dt in any::<f64>()) {
            let mut d = CollisionDetector::new(&cfg(&[1.0; 4], Some(3.0), 2)).expect("cfg");
            let _ = d.update(&xs, dt);
            let mut out = [0.0; 20];
            let n = xs.len();
            let _ = external_torque(&xs, &xs, &mut out[..n]);
        }
    }
}
