//! Time scaling of a planned trajectory (book ch. 9: a trajectory is a path q(τ) with a timing;
//! scaling the timing keeps the path). A speed override s ∈ [0, 1] advances the path time τ at
//! dτ/dt = s, so the reference is
//!
//! ```text
//! q_r(t)   = q(τ)
//! q_r'(t)  = s · q'(τ)
//! q_r''(t) = s² · q''(τ) + ṡ · q'(τ)
//! ```
//!
//! s changes at a bounded rate |ṡ| ≤ ṡ_max, so q_r and q_r' have no step (q_r'' steps by at
//! most ṡ_max·|q'|). [`rate_bound`] derives ṡ_max from the joints' acceleration limits: with
//! s ≤ 1, |q_r''| ≤ |q''| + |ṡ|·|q'| stays within a_max when
//! |ṡ| ≤ (a_max − max|q''|) / max|q'|, of which half is used, leaving the rest to tracking.

use crate::joints::MAX_JOINTS;

use super::{ControlError, Trajectory};

/// The rate bound used when no joint moves at all, 1/s (any rate keeps q_r'' = 0 then).
const STILL_RATE: f64 = 100.0;

/// Of the acceleration left by the trajectory, the share the override's ṡ term may use.
const RATE_SHARE: f64 = 0.5;

/// s rises at this share of ṡ_max: a slow-down must be quick, a speed-up need not be, and a
/// quick one makes the tracking overshoot the scaled velocity (measured: 15 % at the full
/// rate on the default config).
pub const RISE_SHARE: f64 = 0.25;

/// Samples per trajectory when finding its peak velocity and acceleration.
const PEAK_SAMPLES: usize = 2000;

/// The speed override's state: s, ṡ and the path time τ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeScale {
    tau_s: f64,
    s: f64,
    sdot: f64,
    sdot_max: f64,
}

impl TimeScale {
    /// At τ = 0, full speed, ṡ_max = 1/s: for a rate that [`TimeScale::new`] refuses.
    pub const SLOW: TimeScale = TimeScale {
        tau_s: 0.0,
        s: 1.0,
        sdot: 0.0,
        sdot_max: 1.0,
    };

    /// At τ = 0, full speed (s = 1), changing s by at most `sdot_max` per second.
    pub fn new(sdot_max: f64) -> Result<Self, ControlError> {
        if !(sdot_max.is_finite() && sdot_max > 0.0) {
            return Err(ControlError::InvalidParam {
                field: "sdot_max".into(),
                reason: format!("{sdot_max} 1/s must be finite and > 0"),
            });
        }
        Ok(Self {
            tau_s: 0.0,
            s: 1.0,
            sdot: 0.0,
            sdot_max,
        })
    }

    /// Back to τ = 0 at full speed (a new motion).
    pub fn restart(&mut self) {
        self.tau_s = 0.0;
        self.s = 1.0;
        self.sdot = 0.0;
    }

    /// The path time τ, s.
    pub fn tau_s(&self) -> f64 {
        self.tau_s
    }

    /// The override s ∈ [0, 1].
    pub fn s(&self) -> f64 {
        self.s
    }

    /// ds/dt of the last step, 1/s.
    pub fn sdot(&self) -> f64 {
        self.sdot
    }

    /// The rate bound, 1/s.
    pub fn sdot_max(&self) -> f64 {
        self.sdot_max
    }

    /// Lowers the rate bound to `sdot_max` if that is smaller (a second trajectory, the
    /// approach, with less room).
    pub fn limit_rate(&mut self, sdot_max: f64) {
        if sdot_max.is_finite() && sdot_max > 0.0 {
            self.sdot_max = self.sdot_max.min(sdot_max);
        }
    }

    /// One step of `dt_s`: s moves toward `target` (clamped to [0, 1]; NaN counts as 0) by at
    /// most ṡ_max·dt down and [`RISE_SHARE`]·ṡ_max·dt up, and τ advances by the mean s over the
    /// step. Returns the new τ.
    pub fn step(&mut self, target: f64, dt_s: f64) -> f64 {
        let target = if target.is_nan() {
            0.0
        } else {
            target.clamp(0.0, 1.0)
        };
        if !(dt_s.is_finite() && dt_s > 0.0) {
            self.sdot = 0.0;
            return self.tau_s;
        }
        let max = self.sdot_max * dt_s;
        let s_new = self.s + (target - self.s).clamp(-max, RISE_SHARE * max);
        self.sdot = (s_new - self.s) / dt_s;
        self.tau_s += 0.5 * (self.s + s_new) * dt_s;
        self.s = s_new;
        self.tau_s
    }

    /// Scales the path's velocity and acceleration at τ (as sampled) into the reference's:
    /// q_r' = s·q', q_r'' = s²·q'' + ṡ·q'.
    pub fn scale(&self, qd: &mut [f64], qdd: &mut [f64]) {
        for (v, a) in qd.iter_mut().zip(qdd.iter_mut()) {
            *a = self.s * self.s * *a + self.sdot * *v;
            *v *= self.s;
        }
    }
}

/// The rate bound of the module doc: half of min over joints of (a_max − max|q''|) / max|q'|,
/// the peaks taken over 2000 samples of `traj`. A joint that never moves does not
/// bound it. `None` when a joint's trajectory already needs all of its acceleration limit (no
/// room for a time scaling), or the counts disagree.
pub fn rate_bound(traj: &dyn Trajectory, acc_limit_rad_s2: &[f64]) -> Option<f64> {
    let n = traj.dof();
    if n != acc_limit_rad_s2.len() || n > MAX_JOINTS {
        return None;
    }
    let (mut q, mut qd, mut qdd) = ([0.0; MAX_JOINTS], [0.0; MAX_JOINTS], [0.0; MAX_JOINTS]);
    let (mut v_max, mut a_max) = ([0.0f64; MAX_JOINTS], [0.0f64; MAX_JOINTS]);
    let d = traj.duration_s();
    for k in 0..=PEAK_SAMPLES {
        let t = d * k as f64 / PEAK_SAMPLES as f64;
        traj.sample(t, &mut q[..n], &mut qd[..n], &mut qdd[..n])
            .ok()?;
        for j in 0..n {
            v_max[j] = v_max[j].max(qd[j].abs());
            a_max[j] = a_max[j].max(qdd[j].abs());
        }
    }
    let mut bound = STILL_RATE;
    for j in 0..n {
        if v_max[j] < 1e-9 {
            continue;
        }
        let room = acc_limit_rad_s2[j] - a_max[j];
        if !(room > 0.0) {
            return None;
        }
        bound = bound.min(RATE_SHARE * room / v_max[j]);
    }
    Some(bound)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::trajectory::Quintic;

    #[test]
    fn rate_limited_and_tau_integrates_s() {
        let mut ts = TimeScale::new(10.0).expect("valid");
        // Full speed: τ follows t.
        for _ in 0..100 {
            ts.step(1.0, 1e-3);
        }
        assert!((ts.tau_s() - 0.1).abs() < 1e-12);
        // Up again: four times slower than down.
        let mut up = ts;
        up.s = 0.0;
        for _ in 0..10 {
            up.step(1.0, 1e-3);
        }
        assert!(
            (up.s() - 10.0 * RISE_SHARE * 1e-2).abs() < 1e-12,
            "{}",
            up.s()
        );
        assert!((ts.tau_s() - 0.1).abs() < 1e-12);
        // Down to 0 takes 1/ṡ_max = 0.1 s; τ gains the ramp's mean, 0.05 s.
        for _ in 0..100 {
            ts.step(0.0, 1e-3);
            assert!(ts.sdot().abs() <= 10.0 + 1e-9);
        }
        assert!(ts.s().abs() < 1e-12);
        assert!((ts.tau_s() - 0.15).abs() < 1e-9, "{}", ts.tau_s());
        // Held: τ stands still.
        ts.step(0.0, 1e-3);
        assert!((ts.tau_s() - 0.15).abs() < 1e-9);
        // Out-of-range and NaN targets are clamped; a bad dt does nothing.
        ts.step(f64::NAN, 1e-3);
        assert_eq!(ts.s(), 0.0);
        ts.step(5.0, f64::NAN);
        assert_eq!(ts.s(), 0.0);
        assert!(TimeScale::new(0.0).is_err() && TimeScale::new(f64::NAN).is_err());
    }

    /// q_r' and q_r'' are the time derivatives of q(τ(t)): finite differences of the scaled
    /// reference against its formula, while s ramps.
    #[test]
    fn scaled_reference_is_the_derivative_of_the_path() {
        let traj = Quintic::new(&[0.0, 1.0], &[1.0, -0.5], 2.0).expect("plan");
        let mut ts = TimeScale::new(4.0).expect("valid");
        let dt = 1e-4;
        let mut prev: Option<(f64, f64, f64)> = None;
        let (mut q, mut qd, mut qdd) = ([0.0; 2], [0.0; 2], [0.0; 2]);
        for k in 0..8000 {
            let target = if k < 3000 { 0.3 } else { 0.9 };
            let tau = ts.step(target, dt);
            traj.sample(tau, &mut q, &mut qd, &mut qdd).expect("sample");
            ts.scale(&mut qd, &mut qdd);
            if let Some((q0, v0, sdot0)) = prev {
                let fd_v = (q[0] - q0) / dt;
                assert!((fd_v - qd[0]).abs() < 2e-3, "k {k}: {fd_v} vs {}", qd[0]);
                // The acceleration steps only where ṡ does.
                if sdot0 == ts.sdot() {
                    let fd_a = (qd[0] - v0) / dt;
                    assert!((fd_a - qdd[0]).abs() < 0.01, "k {k}: {fd_a} vs {}", qdd[0]);
                }
            }
            prev = Some((q[0], qd[0], ts.sdot()));
        }
    }

    #[test]
    fn rate_bound_from_the_acceleration_limits() {
        // A quintic over Δ = 1 in 2 s peaks at 1.875 Δ/T = 0.9375 rad/s and
        // 10/√3 Δ/T² = 1.4434 rad/s².
        let traj = Quintic::new(&[0.0, 0.0], &[1.0, 0.0], 2.0).expect("plan");
        let b = rate_bound(&traj, &[10.0, 1.0]).expect("room");
        let expect = 0.5 * (10.0 - 10.0 / 3f64.sqrt() / 4.0) / 0.9375;
        assert!((b - expect).abs() < 1e-3, "{b} vs {expect}");
        // The second joint does not move: it bounds nothing. No room: None.
        assert!(rate_bound(&traj, &[1.4, 1.0]).is_none());
        assert!(rate_bound(&traj, &[10.0]).is_none());
    }
}
