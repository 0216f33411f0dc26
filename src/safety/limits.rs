//! [`JointLimits`]: the per-joint limits the supervisor enforces, as the config's
//! `[joint.limits]` table writes them (serde, unknown keys refused). Owned here so that the
//! config embeds the safety type, not the other way round.

use serde::Deserialize;

/// `[joint.limits]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimits {
    /// Hard position limits [min, max], rad (or m for a prismatic joint).
    #[serde(deserialize_with = "crate::joints::exact_array")]
    pub position_rad: [f64; 2],
    /// Soft limits inside the hard ones, where motion is slowed and stopped before the hard limit.
    #[serde(deserialize_with = "crate::joints::exact_array")]
    pub soft_position_rad: [f64; 2],
    pub velocity_rad_s: f64,
    pub acceleration_rad_s2: f64,
    pub torque_nm: f64,
}
