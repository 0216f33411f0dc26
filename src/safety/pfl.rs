//! Power and force limiting: the body-region limits of book Table 12.3 (§12.3.4,
//! ISO/TS 15066 Table A.2) and eq. 12.2 (transient = 2 × quasi-static).
//!
//! Contact with the face, skull or forehead is not permissible (book §12.3.4): those regions
//! have no allowance, so any contact with them is a fault.

use serde::{Deserialize, Serialize};

/// A body region of Table 12.3, plus the three where no contact is permissible.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
#[allow(missing_docs)]
pub enum BodyRegion {
    SeventhNeckMuscle,
    ShoulderJoint,
    Sternum,
    Abdomen,
    Pelvis,
    Humerus,
    Forearm,
    Palm,
    IndexFingerPad,
    IndexFingerEndJoint,
    BackOfHand,
    Thigh,
    Kneecap,
    Shin,
    Calf,
    /// No contact permissible.
    Face,
    /// No contact permissible.
    Skull,
    /// No contact permissible.
    Forehead,
}

/// Quasi-static limits of one region: pressure p_QS in N/cm² and force F_QS in N.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegionLimits {
    /// p_QS, N/cm².
    pub pressure_n_cm2: f64,
    /// F_QS, N.
    pub force_n: f64,
}

impl BodyRegion {
    /// Table 12.3, values exactly as printed in the book; `None` for face, skull and
    /// forehead (no contact allowed).
    pub fn quasi_static(self) -> Option<RegionLimits> {
        use BodyRegion as B;
        let (p, f) = match self {
            B::SeventhNeckMuscle => (210.0, 150.0),
            B::ShoulderJoint => (160.0, 210.0),
            B::Sternum => (120.0, 140.0),
            B::Abdomen => (140.0, 110.0),
            B::Pelvis => (210.0, 180.0),
            B::Humerus => (220.0, 150.0),
            B::Forearm => (180.0, 160.0),
            B::Palm => (260.0, 140.0),
            B::IndexFingerPad => (300.0, 140.0),
            B::IndexFingerEndJoint => (280.0, 140.0),
            B::BackOfHand => (200.0, 140.0),
            B::Thigh => (250.0, 220.0),
            B::Kneecap => (220.0, 220.0),
            B::Shin => (220.0, 130.0),
            B::Calf => (210.0, 130.0),
            B::Face | B::Skull | B::Forehead => return None,
        };
        Some(RegionLimits {
            pressure_n_cm2: p,
            force_n: f,
        })
    }

    /// The limits for a contact: quasi-static, or transient (< 50 ms, no clamping) at
    /// 2 × quasi-static (eq. 12.2). `None`: no contact permissible.
    pub fn limits(self, transient: bool) -> Option<RegionLimits> {
        let k = if transient { 2.0 } else { 1.0 };
        self.quasi_static().map(|l| RegionLimits {
            pressure_n_cm2: k * l.pressure_n_cm2,
            force_n: k * l.force_n,
        })
    }
}

/// The transient-contact speed limit of ISO/TS 15066 Annex A (docs/ARCHITECTURE.md, "Facts we
/// rely on"; not in the book, values to be verified against the standard): `v = F / sqrt(μ k)`,
/// `μ = (1/m_H + 1/m_R)⁻¹`. `k` in N/mm, masses in kg, result in m/s; NaN if an input is not
/// positive.
pub fn transient_speed_limit_m_s(force_n: f64, k_n_mm: f64, m_h_kg: f64, m_r_kg: f64) -> f64 {
    if !(force_n > 0.0 && k_n_mm > 0.0 && m_h_kg > 0.0 && m_r_kg > 0.0) {
        return f64::NAN;
    }
    let mu = 1.0 / (1.0 / m_h_kg + 1.0 / m_r_kg);
    force_n / (mu * k_n_mm * 1e3).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_12_3_and_eq_12_2() {
        let s = BodyRegion::Sternum.limits(false).expect("allowed");
        assert_eq!((s.pressure_n_cm2, s.force_n), (120.0, 140.0));
        let t = BodyRegion::Sternum.limits(true).expect("allowed");
        assert_eq!((t.pressure_n_cm2, t.force_n), (240.0, 280.0));
        assert_eq!(BodyRegion::Face.limits(true), None);
        assert_eq!(
            BodyRegion::Shin.limits(false).map(|l| l.force_n),
            Some(130.0)
        );
    }

    /// Annex A worked examples (docs/ARCHITECTURE.md, "Facts we rely on"): hand 1.358954 m/s,
    /// chest 0.626099 m/s (m_R = 10 kg).
    #[test]
    fn annex_a_speed() {
        assert!((transient_speed_limit_m_s(280.0, 75.0, 0.6, 10.0) - 1.358954).abs() < 1e-6);
        assert!((transient_speed_limit_m_s(280.0, 25.0, 40.0, 10.0) - 0.626099).abs() < 1e-6);
        assert!(transient_speed_limit_m_s(280.0, 0.0, 40.0, 10.0).is_nan());
    }
}
