//! The α-β tracking observer for velocity from a quantised position (book §7.2.5).

use std::f64::consts::TAU;

// ---------------------------------------------------------------------------------------------
// Velocity observer (§7.2.5)
// ---------------------------------------------------------------------------------------------

/// What the observer did on an update.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObserverEvent {
    /// A normal tracking step.
    Tracked,
    /// First sample: position taken as is, velocity 0.
    Initialised,
    /// The gap was longer than `max_dt_s`: position taken as is, velocity set to the mean
    /// velocity over the gap (Δθ/dt), observer restarted.
    Reinitialised,
}

/// Second-order tracking observer (an α-β filter, the sampled form of a type-2 PLL) for
/// velocity from a quantised position, with a per-update interval `dt_s`.
///
/// Per step: predict θp = θ̂ + ω̂·dt, residual r = θ − θp, θ̂ = θp + α·r, ω̂ += (β/dt)·r.
/// The gains put both closed-loop poles at z = e^{−ω_n·dt} (critically damped, ω_n = 2π·f_bw):
/// α = 1 − p², β = (1 − p)². Since 0 < p < 1 for every dt > 0 the loop is stable for any
/// sample interval, so irregular sampling is handled exactly. Constant velocity is tracked with
/// zero steady-state error (type 2); a constant acceleration a gives a velocity lag of about
/// 2a/ω_n (the continuous loop's value).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VelocityObserver {
    omega_n_rad_s: f64,
    max_dt_s: f64,
    state: Option<(f64, f64)>,
}

impl VelocityObserver {
    /// `bandwidth_hz` and `max_dt_s` must be finite and > 0 (checked by
    /// [`EncoderConfig::validate`](super::EncoderConfig::validate)); other values are replaced by 1 Hz and 0.1 s.
    pub fn new(bandwidth_hz: f64, max_dt_s: f64) -> Self {
        let bw = if bandwidth_hz.is_finite() && bandwidth_hz > 0.0 {
            bandwidth_hz
        } else {
            1.0
        };
        let max_dt = if max_dt_s.is_finite() && max_dt_s > 0.0 {
            max_dt_s
        } else {
            0.1
        };
        Self {
            omega_n_rad_s: TAU * bw,
            max_dt_s: max_dt,
            state: None,
        }
    }

    /// Forgets the state; the next update initialises.
    pub fn reset(&mut self) {
        self.state = None;
    }

    /// Estimated position (rad) and velocity (rad/s), if initialised.
    pub fn estimate(&self) -> Option<(f64, f64)> {
        self.state
    }

    /// Feeds a position sample `q_rad` taken `dt_s` after the previous one. `dt_s` is ignored
    /// on the first sample. The caller guarantees finite `q_rad` and finite `dt_s > 0`
    /// ([`JointEncoder`](super::JointEncoder) checks); otherwise the observer reinitialises on this sample.
    pub fn update(&mut self, q_rad: f64, dt_s: f64) -> (f64, ObserverEvent) {
        let Some((x, v)) = self.state else {
            self.state = Some((q_rad, 0.0));
            return (0.0, ObserverEvent::Initialised);
        };
        if !(dt_s.is_finite() && dt_s > 0.0 && q_rad.is_finite()) || dt_s > self.max_dt_s {
            let v_new = if dt_s.is_finite() && dt_s > 0.0 && q_rad.is_finite() {
                (q_rad - x) / dt_s
            } else {
                0.0
            };
            self.state = Some((q_rad, v_new));
            return (v_new, ObserverEvent::Reinitialised);
        }
        let p = (-self.omega_n_rad_s * dt_s).exp();
        let alpha = 1.0 - p * p;
        let beta = (1.0 - p) * (1.0 - p);
        let xp = x + v * dt_s;
        let r = q_rad - xp;
        let x_new = xp + alpha * r;
        let v_new = v + beta / dt_s * r;
        self.state = Some((x_new, v_new));
        (v_new, ObserverEvent::Tracked)
    }
}
