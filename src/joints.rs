//! The joint vocabulary every layer shares: the joint capacity [`MAX_JOINTS`] and the
//! per-joint torque command [`JointCommand`].
//!
//! A leaf: it imports nothing from the crate, so the model, the controllers, fusion, the
//! safety supervisor and the simulator can all use it without depending on each other.

/// The most joints anything in the crate handles: models (stack scratch space is sized by
/// it), the fixed-capacity loop types, the collision detector, the safety supervisor and
/// the simulator.
pub const MAX_JOINTS: usize = 16;

/// Controller output: one actuator torque (N·m) or force (N) per joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointCommand {
    /// Number of joints in use.
    pub n: usize,
    /// Commanded torques; entries `n..` are zero.
    pub tau_nm: [f64; MAX_JOINTS],
}

impl JointCommand {
    /// A zero command for `n` joints (clamped to [`MAX_JOINTS`]).
    pub fn zeros(n: usize) -> Self {
        Self {
            n: n.min(MAX_JOINTS),
            tau_nm: [0.0; MAX_JOINTS],
        }
    }

    /// Torques in use.
    pub fn tau(&self) -> &[f64] {
        &self.tau_nm[..self.n.min(MAX_JOINTS)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zeros_is_clamped_to_the_capacity() {
        assert_eq!(JointCommand::zeros(3).tau(), &[0.0; 3]);
        assert_eq!(JointCommand::zeros(MAX_JOINTS + 5).n, MAX_JOINTS);
    }
}
