//! The measured joint acceleration the supervisor checks against `acceleration_rad_s2`
//! (`joint.limits`): the estimate's joint velocity differentiated tick to tick and low-passed.
//!
//! The velocity comes from the encoders' α-β observer (`fusion/encoder.rs`), whose estimate
//! moves in steps of its count resolution; a raw difference over one control period turns
//! those steps into spikes of (resolution / period²). A first-order low-pass of time constant
//! [`ACCEL_FILTER_S`] (a filtered derivative) takes them out: its white-noise gain is √(T / 2τ) of the raw difference, and it
//! follows a real acceleration step to 63 % in τ. A gap in the ticks longer than
//! [`ACCEL_MAX_DT_S`] starts it over (no estimate for that tick), so a stall does not read as
//! an acceleration.

use crate::joints::MAX_JOINTS;

use super::Gateway;

/// Time constant of the acceleration filter, s.
pub const ACCEL_FILTER_S: f64 = 0.02;
/// The longest tick interval differentiated over, s.
pub const ACCEL_MAX_DT_S: f64 = 0.05;

/// The filtered acceleration per joint, and the largest seen.
#[derive(Debug, Clone)]
pub(super) struct AccelEstimate {
    prev_qd: [f64; MAX_JOINTS],
    qdd: [f64; MAX_JOINTS],
    primed: bool,
    /// Per joint, the largest |filtered acceleration| so far, rad/s².
    pub max_abs: [f64; MAX_JOINTS],
}

impl Default for AccelEstimate {
    fn default() -> Self {
        Self {
            prev_qd: [0.0; MAX_JOINTS],
            qdd: [0.0; MAX_JOINTS],
            primed: false,
            max_abs: [0.0; MAX_JOINTS],
        }
    }
}

impl AccelEstimate {
    /// One tick with velocities `qd` after `dt_s`: the filtered acceleration, or `None` on
    /// the first tick, after a gap or with a non-finite velocity (which starts it over).
    pub fn update(&mut self, qd: &[f64], dt_s: f64) -> Option<[f64; MAX_JOINTS]> {
        let n = qd.len().min(MAX_JOINTS);
        let usable = dt_s > 0.0 && dt_s <= ACCEL_MAX_DT_S && qd.iter().all(|v| v.is_finite());
        if !(usable && self.primed) {
            self.primed = qd.iter().all(|v| v.is_finite());
            self.prev_qd[..n].copy_from_slice(&qd[..n]);
            self.qdd = [0.0; MAX_JOINTS];
            return None;
        }
        let a = dt_s / (ACCEL_FILTER_S + dt_s);
        for (j, &v) in qd.iter().enumerate().take(n) {
            let raw = (v - self.prev_qd[j]) / dt_s;
            self.qdd[j] += a * (raw - self.qdd[j]);
            self.max_abs[j] = self.max_abs[j].max(self.qdd[j].abs());
        }
        self.prev_qd[..n].copy_from_slice(&qd[..n]);
        Some(self.qdd)
    }
}

impl Gateway {
    /// Per joint, the largest |measured acceleration| of the run so far, rad/s² (what the
    /// supervisor checks against `acceleration_rad_s2` × (1 + `acceleration_tolerance`)).
    pub fn acceleration_max_rad_s2(&self) -> &[f64] {
        &self.est.accel.max_abs[..self.n]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A constant acceleration is followed to within 1 % after 5 τ; one quantisation step of
    /// the velocity reads as step / (τ + T), not step / T.
    #[test]
    fn follows_a_ramp_and_damps_a_step() {
        let dt = 0.001;
        let mut e = AccelEstimate::default();
        assert!(e.update(&[0.0], dt).is_none());
        let mut last = 0.0;
        for k in 1..=(5.0 * ACCEL_FILTER_S / dt) as usize {
            last = e.update(&[2.0 * k as f64 * dt], dt).expect("primed")[0];
        }
        assert!((last - 2.0).abs() < 0.02, "{last}");
        let mut e = AccelEstimate::default();
        e.update(&[0.0], dt);
        let spike = e.update(&[0.01], dt).expect("primed")[0];
        let want = 0.01 / (ACCEL_FILTER_S + dt);
        assert!((spike - want).abs() < 1e-9, "{spike} vs {want}");
        // A gap, or a NaN, starts over.
        assert!(e.update(&[0.01], 0.2).is_none());
        assert!(e.update(&[f64::NAN], dt).is_none());
        assert!(e.update(&[0.0], dt).is_none());
        assert!(e.update(&[0.0], dt).is_some());
    }
}
