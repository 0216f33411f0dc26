//! Stability margins of a joint loop, linearised: the phase margin of the open loop with the
//! loop's real delay, the velocity observer and the range of inertia the joint sees
//! (docs/ARCHITECTURE.md, "Control loop margins").
//!
//! Per joint, with the plant 1/(I s²) (book eq. 10.9, one joint, the others free or held):
//!
//! - the gateway's law, acting through its delay T (transport, the wait for the next tick and
//!   the zero-order hold, plus a host stall): position on the encoder's sample, velocity on the
//!   α-β observer's estimate, whose transfer from position is s·H(s) with
//!   H(s) = (2ω s + ω²)/(s + ω)² (book §7.2.5, both poles at −ω);
//!   - PD (+ gravity): `(kp + kd s H) e^{−sT} / (I s²)`;
//!   - inverse dynamics: `B̂ (Kp + Kd s H) e^{−sT}`, so with the model's inertia the loop is
//!     `(Kp + Kd s H) e^{−sT} / s²` whatever the pose;
//! - the drive's own impedance (MIT kp/kd), through the drive's cycle T_d on its own sensors:
//!   `(kp_d + kd_d s) e^{−sT_d} / (I s²)`.
//!
//! The open loop is their sum; the phase margin is 180° plus its phase where its gain crosses
//! 1 (the smallest over every crossing), for the smallest and the largest inertia the joint sees.

use nalgebra::Complex;

/// What the gateway does in one joint's loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GatewayLaw {
    /// Torque from the joint error: kp N·m/rad, kd N·m·s/rad (PD, PD + gravity).
    Torque { kp: f64, kd: f64 },
    /// Acceleration from the joint error, times the model's inertia: Kp 1/s², Kd 1/s.
    Acceleration { kp: f64, kd: f64 },
}

/// One joint's loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLoop {
    pub law: GatewayLaw,
    /// The drive's own impedance: N·m/rad, N·m·s/rad (0, 0: torque mode).
    pub drive_kp: f64,
    pub drive_kd: f64,
    /// The gateway's loop delay, s.
    pub delay_s: f64,
    /// The drive's cycle, s.
    pub drive_delay_s: f64,
    /// The velocity observer's bandwidth, Hz.
    pub observer_hz: f64,
}

/// The margin found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Margin {
    /// Where the loop gain crosses 1, rad/s.
    pub crossover_rad_s: f64,
    /// 180° plus the open loop's phase there, degrees.
    pub phase_margin_deg: f64,
}

impl JointLoop {
    /// The open loop L(jω) with inertia `inertia` (kg·m²).
    pub fn open_loop(&self, omega: f64, inertia: f64) -> Complex<f64> {
        let s = Complex::new(0.0, omega);
        let wn = std::f64::consts::TAU * self.observer_hz;
        let h = (s * 2.0 * wn + wn * wn) / ((s + wn) * (s + wn));
        let delay = (-s * self.delay_s).exp();
        let plant = Complex::new(1.0, 0.0) / (s * s * inertia);
        let gateway = match self.law {
            GatewayLaw::Torque { kp, kd } => (s * h * kd + kp) * delay * plant,
            GatewayLaw::Acceleration { kp, kd } => (s * h * kd + kp) * delay / (s * s),
        };
        let drive = (s * self.drive_kd + self.drive_kp) * (-s * self.drive_delay_s).exp() * plant;
        gateway + drive
    }

    /// The phase margin with inertia `inertia`: the smallest over every crossover in
    /// [0.01, 10⁶] rad/s; `None` when the gain never crosses 1 (no loop at all).
    pub fn margin(&self, inertia: f64) -> Option<Margin> {
        const N: usize = 6000;
        let w = |k: usize| 10f64.powf(-2.0 + 8.0 * k as f64 / N as f64);
        let gain = |om: f64| self.open_loop(om, inertia).norm() - 1.0;
        let mut best: Option<Margin> = None;
        let mut prev = gain(w(0));
        for k in 1..=N {
            let g = gain(w(k));
            if g.is_finite() && prev.is_finite() && (g <= 0.0) != (prev <= 0.0) {
                // Bisection on log ω between the two grid points.
                let (mut lo, mut hi) = (w(k - 1).ln(), w(k).ln());
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    if (gain(mid.exp()) <= 0.0) == (prev <= 0.0) {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                let om = (0.5 * (lo + hi)).exp();
                let phase = self.open_loop(om, inertia).arg().to_degrees();
                let pm = 180.0 + phase;
                let pm = if pm > 180.0 { pm - 360.0 } else { pm };
                if best.is_none_or(|b| pm < b.phase_margin_deg) {
                    best = Some(Margin {
                        crossover_rad_s: om,
                        phase_margin_deg: pm,
                    });
                }
            }
            prev = g;
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pd(kp: f64, kd: f64, delay_s: f64) -> JointLoop {
        JointLoop {
            law: GatewayLaw::Torque { kp, kd },
            drive_kp: 0.0,
            drive_kd: 0.0,
            delay_s,
            drive_delay_s: 0.0,
            observer_hz: 1e6,
        }
    }

    /// A PD on 1/(I s²) without delay and with an ideal observer: the crossover and margin of
    /// the second-order loop in closed form, ω_c² = (kd² + √(kd⁴ + 4 kp² I²)) / (2 I²) and
    /// PM = atan(kd ω_c / kp).
    #[test]
    fn a_pd_loop_without_delay_matches_the_closed_form() {
        let (kp, kd, i) = (400.0, 40.0, 0.5);
        let m = pd(kp, kd, 0.0).margin(i).expect("a crossover");
        let wc = ((kd * kd + (kd.powi(4) + 4.0 * kp * kp * i * i).sqrt()) / (2.0 * i * i)).sqrt();
        assert!((m.crossover_rad_s - wc).abs() < 1e-3 * wc, "{m:?} vs {wc}");
        let pm = (kd * wc / kp).atan().to_degrees();
        assert!((m.phase_margin_deg - pm).abs() < 0.05, "{m:?} vs {pm}");
    }

    /// A pure delay costs ω_c·T of phase at the same crossover.
    #[test]
    fn delay_costs_omega_t() {
        let (kp, kd, i) = (400.0, 40.0, 0.5);
        let a = pd(kp, kd, 0.0).margin(i).expect("m");
        let b = pd(kp, kd, 0.002).margin(i).expect("m");
        assert!((a.crossover_rad_s - b.crossover_rad_s).abs() < 1e-6 * a.crossover_rad_s);
        let lost = (a.crossover_rad_s * 0.002).to_degrees();
        assert!((a.phase_margin_deg - b.phase_margin_deg - lost).abs() < 0.05);
    }

    /// The old default (PD + g, elbow kd 20 N·m·s/rad) with the arm stretched out (elbow
    /// inertia 0.025 kg·m² with the shoulder free) and 1.5 ms of delay is unstable, and the
    /// inverse-dynamics gains that replaced it keep 45° with 4.5 ms.
    #[test]
    fn the_old_elbow_loop_had_no_margin_and_the_new_one_has() {
        let mut old = pd(200.0, 20.0, 0.0015);
        old.observer_hz = 150.0;
        assert!(old.margin(0.025).expect("m").phase_margin_deg < 0.0);
        let new = JointLoop {
            law: GatewayLaw::Acceleration {
                kp: 1600.0,
                kd: 80.0,
            },
            delay_s: 0.0045,
            observer_hz: 150.0,
            ..old
        };
        let m = new.margin(0.025).expect("m");
        assert!(m.phase_margin_deg > 45.0, "{m:?}");
        assert_eq!(new.margin(0.025), new.margin(2.5), "pose-independent");
    }
}
