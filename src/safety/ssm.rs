//! Speed and separation monitoring: the protective separation distance of book eq. 12.1
//! (§12.3.3), in the constant-speed form of ISO/TS 15066 §5.5.4 (docs/ARCHITECTURE.md, "Facts
//! we rely on"):
//!
//! ```text
//! S_p = S_h + S_r + S_s + C + Z_d + Z_r
//! S_h = v_h (T_r + T_s)     the person's approach during reaction and stopping
//! S_r = v_r T_r             robot travel toward the person during the reaction time
//! S_s                       robot stopping distance
//! C, Z_d, Z_r               intrusion distance, human and robot position uncertainty
//! ```
//!
//! Trigger (book §12.3.3): the measured separation < S_p. The book allows resuming at
//! separation ≥ S_p; the supervisor still latches (docs/ARCHITECTURE.md, "Safety model").

use super::config::SsmParams;

/// The terms of eq. 12.1, m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Separation {
    /// S_h, m.
    pub s_h_m: f64,
    /// S_r, m.
    pub s_r_m: f64,
    /// S_s, m.
    pub s_s_m: f64,
    /// C + Z_d + Z_r, m.
    pub margins_m: f64,
    /// S_p, the sum, m.
    pub s_p_m: f64,
}

/// S_p for a robot moving toward the person at `v_r_m_s` (negative values, moving away, count
/// as 0) and a person at `v_h_m_s` (`None`: the ISO 13855 value from the parameters).
/// A non-finite speed yields an infinite S_p, so the check fails safe.
pub fn protective_separation(p: &SsmParams, v_r_m_s: f64, v_h_m_s: Option<f64>) -> Separation {
    let t_r = p.reaction_time_ms * 1e-3;
    let t_s = p.stopping_time_ms * 1e-3;
    let v_h = v_h_m_s.unwrap_or(p.human_speed_m_s).max(0.0);
    let v_r = v_r_m_s.max(0.0);
    let s_h = v_h * (t_r + t_s);
    let s_r = v_r * t_r;
    let s_s = p.stopping_distance_m;
    let margins = p.intrusion_m + p.human_uncertainty_m + p.robot_uncertainty_m;
    let mut s_p = s_h + s_r + s_s + margins;
    if !s_p.is_finite() || v_r_m_s.is_nan() || v_h_m_s.is_some_and(f64::is_nan) {
        s_p = f64::INFINITY;
    }
    Separation {
        s_h_m: s_h,
        s_r_m: s_r,
        s_s_m: s_s,
        margins_m: margins,
        s_p_m: s_p,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The illustrative test vector (docs/ARCHITECTURE.md, "Facts we rely on"): v_h 1.6,
    /// T_r 0.1, T_s 0.3, v_r 1.0, S_s 0.15, C 0.05, Z_d 0.10, Z_r 0.02 → S_h 0.64, S_r 0.10,
    /// S_p 1.06 m.
    #[test]
    fn digest_vector() {
        let s = protective_separation(&SsmParams::default(), 1.0, Some(1.6));
        assert!((s.s_h_m - 0.64).abs() < 1e-12);
        assert!((s.s_r_m - 0.10).abs() < 1e-12);
        assert!((s.s_p_m - 1.06).abs() < 1e-12);
        let d = protective_separation(&SsmParams::default(), 1.0, None);
        assert_eq!(d, s);
        assert!(
            protective_separation(&SsmParams::default(), f64::NAN, None)
                .s_p_m
                .is_infinite()
        );
    }
}
