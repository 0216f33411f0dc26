//! Speed and separation monitoring: the protective separation distance of book eq. 12.1
//! (§12.3.3), in the constant-speed form of ISO/TS 15066 §5.5.4 (docs/ARCHITECTURE.md, "Facts
//! we rely on"):
//!
//! ```text
//! S_p = S_h + S_r + S_s + C + Z_d + Z_r
//! S_h = v_h (T_r + T_s)     the person's approach during reaction and stopping
//! S_r = v_r T_r             robot travel toward the person during the reaction time
//! S_s = S_0 + v_r T_s / 2    robot stopping distance: a constant deceleration from v_r over
//!                           T_s (the ∫ v_s dt of ISO/TS 15066 §5.5.4), plus a fixed part S_0
//! C, Z_d, Z_r               intrusion distance, human and robot position uncertainty
//! ```
//!
//! Trigger (book §12.3.3): the measured separation < S_p while the robot moves. The gateway's
//! speed override (`gateway/ssm.rs`) slows the robot so that it does not happen, and holds it
//! at S_p; the book allows resuming at separation ≥ S_p, which the override does by itself
//! (with a hysteresis). A stop the supervisor decides still latches (docs/ARCHITECTURE.md,
//! "Safety model").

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
    let s_s = p.stopping_distance_m + v_r * t_s / 2.0;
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

/// The largest robot speed toward the person, m/s, for which S_p + `margin_m` stays within
/// the separation `distance_m`: eq. 12.1 solved for v_r, with the stopping time
/// `max(T_s, stop_time_s)` (the time the caller's own stop takes, if longer). Negative when even
/// a robot at standstill is too close (then it must not move). A non-finite input gives
/// −∞ (fail safe).
pub fn allowed_robot_speed(
    p: &SsmParams,
    distance_m: f64,
    v_h_m_s: Option<f64>,
    margin_m: f64,
    stop_time_s: f64,
) -> f64 {
    let at_rest = protective_separation(p, 0.0, v_h_m_s).s_p_m;
    let t_s = (p.stopping_time_ms * 1e-3).max(stop_time_s);
    let per_speed = p.reaction_time_ms * 1e-3 + t_s / 2.0;
    let v = (distance_m - margin_m - at_rest) / per_speed;
    if v.is_finite() {
        v
    } else if v == f64::INFINITY && per_speed == 0.0 && distance_m - margin_m >= at_rest {
        f64::MAX
    } else {
        f64::NEG_INFINITY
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

    /// Solved for v_r, then put back into S_p: the same separation.
    #[test]
    fn allowed_speed_inverts_the_distance() {
        let p = SsmParams::default();
        for (d, v_h) in [
            (1.06, Some(1.6)),
            (1.2, None),
            (0.5, Some(0.0)),
            (2.0, Some(0.7)),
        ] {
            let v = allowed_robot_speed(&p, d, v_h, 0.0, 0.0);
            let back = protective_separation(&p, v, v_h).s_p_m;
            assert!(
                (back - d).abs() < 1e-12,
                "{d} m, {v_h:?}: v {v}, S_p {back}"
            );
        }
        // The digest vector: 1.06 m at v_h 1.6 allows exactly 1 m/s.
        assert!((allowed_robot_speed(&p, 1.06, Some(1.6), 0.0, 0.0) - 1.0).abs() < 1e-12);
        // Too close even at rest: negative. A longer own stop allows less.
        assert!(allowed_robot_speed(&p, 0.5, Some(1.6), 0.0, 0.0) < 0.0);
        assert!(
            allowed_robot_speed(&p, 1.06, Some(1.6), 0.0, 0.5)
                < allowed_robot_speed(&p, 1.06, Some(1.6), 0.0, 0.0)
        );
        assert_eq!(
            allowed_robot_speed(&p, f64::NAN, None, 0.0, 0.0),
            f64::NEG_INFINITY
        );
    }
}
