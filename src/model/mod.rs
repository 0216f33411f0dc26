//! Robot models: the `RobotModel` trait, the book's two-link arm (ch. 5), serial chains from URDF.
//!
//! All quantities are SI: joint positions in rad (revolute) or m (prismatic), velocities in
//! rad/s or m/s, torques in N·m (or N for prismatic joints), lengths in m, masses in kg.
//!
//! The trait is slice-based: every method writes into caller-provided storage and none of
//! them allocates, so a control loop can call them at 1 kHz. Models support at most
//! [`MAX_JOINTS`] joints so that scratch space can live on the stack.
//!
//! Deviation from the first sketch of the trait: every method returns a `Result`, so a slice
//! of the wrong length is reported as [`ModelError::Dimension`] instead of panicking.

// Index loops mirror the book's component formulas; `!(x > 0.0)` is deliberate: it also
// rejects NaN.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use nalgebra::{DMatrix, Isometry3, Matrix6xX, Vector3};
use serde::Deserialize;

use crate::joints::MAX_JOINTS;

pub mod chain;
mod config;
pub mod two_link;
mod urdf;

#[cfg(test)]
mod proptests;

pub use chain::ChainModel;
pub use config::{ModelConfig, UrdfModelConfig, armature_from_keys};
pub use two_link::{TwoLinkArm, TwoLinkParams};
pub use urdf::UrdfOptions;

/// A moving joint on a side branch of a URDF tree (a finger, a gripper jaw) that the loader
/// locked: its inertia is merged into the body of the chain link it hangs off.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LockedJoint {
    /// The joint's name.
    pub joint: String,
    /// Where it is locked, rad (revolute) or m (prismatic).
    pub position: f64,
    /// The chain link whose side branch it is on.
    pub off_link: String,
}

/// The locked joints in one line, grouped by the chain link they hang off, e.g.
/// `locked: panda_finger_joint1 at 0, panda_finger_joint2 at 0 (side branches off panda_hand)`;
/// `None` when nothing was locked.
pub fn locked_summary(locked: &[LockedJoint]) -> Option<String> {
    let mut groups: Vec<(&str, Vec<String>)> = Vec::new();
    for l in locked {
        let item = format!("{} at {}", l.joint, l.position);
        match groups.iter_mut().find(|(off, _)| *off == l.off_link) {
            Some((_, items)) => items.push(item),
            None => groups.push((&l.off_link, vec![item])),
        }
    }
    if groups.is_empty() {
        return None;
    }
    let parts: Vec<String> = groups
        .iter()
        .map(|(off, items)| {
            let what = if items.len() == 1 {
                "side branch"
            } else {
                "side branches"
            };
            format!("{} ({what} off {off})", items.join(", "))
        })
        .collect();
    Some(format!("locked: {}", parts.join("; ")))
}

/// Errors of model construction and evaluation.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ModelError {
    /// A slice or matrix argument has the wrong size.
    #[error("{what}: expected length {expected}, got {got}")]
    Dimension {
        /// Which argument.
        what: &'static str,
        /// The model's size.
        expected: usize,
        /// What was passed.
        got: usize,
    },
    /// A model parameter is not acceptable.
    #[error("invalid parameter `{field}`: {reason}")]
    InvalidParam {
        /// Field name, e.g. `l1_m` or `joint shoulder: axis`.
        field: String,
        /// Why it was refused.
        reason: String,
    },
    /// The URDF could not be read or parsed.
    #[error("URDF {path}: {reason}")]
    UrdfParse {
        /// File (or `<string>`).
        path: String,
        /// Parser message.
        reason: String,
    },
    /// The URDF's structure is not a single serial chain we can model.
    #[error("URDF structure: {0}")]
    UrdfStructure(String),
    /// More moving joints than [`MAX_JOINTS`].
    #[error("model has {0} moving joints, at most {MAX_JOINTS} are supported")]
    TooManyJoints(usize),
    /// The mass matrix could not be factorised (not positive definite).
    #[error("mass matrix is not positive definite (column {0})")]
    SingularMassMatrix(usize),
    /// A task-space point is outside the workspace.
    #[error(
        "point ({x_m}, {y_m}) m is unreachable: distance {r_m} m not in [{r_min_m}, {r_max_m}] m"
    )]
    Unreachable {
        /// Target x in m.
        x_m: f64,
        /// Target y in m.
        y_m: f64,
        /// Its distance from the base in m.
        r_m: f64,
        /// Inner workspace radius in m.
        r_min_m: f64,
        /// Outer workspace radius in m.
        r_max_m: f64,
    },
    /// The Jacobian is singular (or too close to it) at this configuration.
    #[error("Jacobian is singular (|det| = {0:e})")]
    SingularJacobian(f64),
}

/// Joint friction: viscous plus smoothed Coulomb (book 10.5 has the viscous term F_v q').
///
/// `tau_friction = viscous * qd + coulomb * tanh(qd / smoothing)`. The Coulomb term is smoothed
/// with `tanh` so it is continuous at zero velocity (a pure `sign` would chatter and make the
/// ODE stiff); for |qd| >> `smoothing_rad_s` it equals `coulomb * sign(qd)`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Friction {
    /// Viscous coefficient in N·m·s/rad (N·s/m for prismatic joints).
    #[serde(default)]
    pub viscous_nm_s_rad: f64,
    /// Coulomb friction magnitude in N·m (N for prismatic joints).
    #[serde(default)]
    pub coulomb_nm: f64,
    /// Velocity scale of the tanh smoothing in rad/s (m/s); must be > 0.
    #[serde(default = "default_smoothing")]
    pub smoothing_rad_s: f64,
}

fn default_smoothing() -> f64 {
    1e-2
}

impl Default for Friction {
    fn default() -> Self {
        Self {
            viscous_nm_s_rad: 0.0,
            coulomb_nm: 0.0,
            smoothing_rad_s: default_smoothing(),
        }
    }
}

impl Friction {
    /// Friction torque in N·m opposing the joint velocity `qd` (rad/s). The sign is that of a
    /// torque the actuator must supply, i.e. it is added to the inverse dynamics.
    pub fn torque_nm(&self, qd: f64) -> f64 {
        self.viscous_nm_s_rad * qd + self.coulomb_nm * (qd / self.smoothing_rad_s).tanh()
    }

    /// Validate the coefficients; `field` names the owner in the error.
    pub fn validate(&self, field: &str) -> Result<(), ModelError> {
        check_nonneg(&format!("{field}.viscous_nm_s_rad"), self.viscous_nm_s_rad)?;
        check_nonneg(&format!("{field}.coulomb_nm"), self.coulomb_nm)?;
        check_positive(&format!("{field}.smoothing_rad_s"), self.smoothing_rad_s)
    }
}

pub(crate) fn check_positive(field: &str, v: f64) -> Result<(), ModelError> {
    if !v.is_finite() || v <= 0.0 {
        return Err(ModelError::InvalidParam {
            field: field.to_string(),
            reason: format!("must be finite and > 0, got {v}"),
        });
    }
    Ok(())
}

pub(crate) fn check_nonneg(field: &str, v: f64) -> Result<(), ModelError> {
    if !v.is_finite() || v < 0.0 {
        return Err(ModelError::InvalidParam {
            field: field.to_string(),
            reason: format!("must be finite and >= 0, got {v}"),
        });
    }
    Ok(())
}

pub(crate) fn check_finite(field: &str, v: f64) -> Result<(), ModelError> {
    if !v.is_finite() {
        return Err(ModelError::InvalidParam {
            field: field.to_string(),
            reason: format!("must be finite, got {v}"),
        });
    }
    Ok(())
}

pub(crate) fn check_len(what: &'static str, expected: usize, got: usize) -> Result<(), ModelError> {
    if expected != got {
        return Err(ModelError::Dimension {
            what,
            expected,
            got,
        });
    }
    Ok(())
}

/// A rigid-body robot model (book ch. 5: τ = B(q) q̈ + C(q, q̇) q̇ + g(q), eq. 5.56), with the
/// joint friction of eq. 10.5 kept apart.
///
/// The asymmetry is deliberate: [`RobotModel::inverse_dynamics`] is the rigid-body τ alone
/// (what Pinocchio's `rnea` computes, armature included), and a controller that compensates
/// friction adds [`RobotModel::friction`] itself; [`RobotModel::forward_dynamics`] is the
/// physical robot, τ minus friction drives it (book 10.9), as the simulated robot integrates.
///
/// Slices are indexed by joint, in the order of [`RobotModel::joint_names`]. No method
/// allocates; all return [`ModelError::Dimension`] for slices of the wrong length.
pub trait RobotModel: Send + Sync {
    /// Number of moving joints.
    fn dof(&self) -> usize;
    /// Joint names, `dof()` of them.
    fn joint_names(&self) -> &[String];
    /// Tool pose in the base frame (translation in m).
    fn forward_kinematics(&self, q: &[f64]) -> Result<Isometry3<f64>, ModelError>;
    /// Geometric Jacobian, 6 x dof: rows 0-2 linear velocity of the tool point (m/s per unit
    /// joint rate), rows 3-5 angular velocity (rad/s), both in the base frame. `jac` must be
    /// pre-sized by the caller to 6 x dof.
    fn jacobian(&self, q: &[f64], jac: &mut Matrix6xX<f64>) -> Result<(), ModelError>;
    /// Joint-space mass matrix B(q), dof x dof, in kg·m² (pre-sized by the caller).
    fn mass_matrix(&self, q: &[f64], b: &mut DMatrix<f64>) -> Result<(), ModelError>;
    /// Coriolis and centrifugal torques C(q, q̇) q̇ in N·m.
    fn coriolis(&self, q: &[f64], qd: &[f64], out: &mut [f64]) -> Result<(), ModelError>;
    /// Gravity torques g(q) in N·m (the torques that hold the arm still).
    fn gravity(&self, q: &[f64], out: &mut [f64]) -> Result<(), ModelError>;
    /// Joint friction torques in N·m at joint velocities `qd`; zero when no friction is set.
    fn friction(&self, qd: &[f64], out: &mut [f64]) -> Result<(), ModelError>;
    /// The rigid-body inverse dynamics τ = B(q) q̈ + C(q, q̇) q̇ + g(q), in N·m, B with the
    /// joints' armature on its diagonal; friction is not included (see [`RobotModel::friction`]).
    fn inverse_dynamics(
        &self,
        q: &[f64],
        qd: &[f64],
        qdd: &[f64],
        tau: &mut [f64],
    ) -> Result<(), ModelError>;
    /// q̈ = B⁻¹ (τ − C q̇ − g − friction(q̇)) (book 10.9), in rad/s²: the physical robot, so
    /// unlike [`RobotModel::inverse_dynamics`] it includes friction.
    fn forward_dynamics(
        &self,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        qdd: &mut [f64],
    ) -> Result<(), ModelError>;
    /// The gravity vector in the base frame, m/s² (what [`RobotModel::gravity`] holds
    /// against); `None` for a model that does not say.
    fn gravity_vector(&self) -> Option<Vector3<f64>> {
        None
    }
    /// The same model under another gravity vector (base frame, m/s²): a base that is not
    /// level (the gateway's `base_imu`). Default: [`ModelError::InvalidParam`].
    fn with_gravity_vector(
        &self,
        g_m_s2: Vector3<f64>,
    ) -> Result<std::sync::Arc<dyn RobotModel>, ModelError> {
        let _ = g_m_s2;
        Err(ModelError::InvalidParam {
            field: "gravity_m_s2".into(),
            reason: "this model cannot change its gravity vector".into(),
        })
    }
    /// The side-branch joints the model was built with locked (URDF trees); default none.
    fn locked(&self) -> &[LockedJoint] {
        &[]
    }
    /// Pose of link `link` in the base frame (translation in m): 0 is the base, k the body moved
    /// by joint k (its frame at that joint). For sensors mounted on a link (the simulated IMU).
    /// Default: [`ModelError::InvalidParam`], for models without per-link kinematics.
    fn link_pose(&self, q: &[f64], link: usize) -> Result<Isometry3<f64>, ModelError> {
        let _ = q;
        Err(ModelError::InvalidParam {
            field: format!("link {link}"),
            reason: "this model has no per-link kinematics".into(),
        })
    }
}

/// Solve `a x = rhs` in place for a symmetric positive-definite `n x n` matrix stored
/// row-major in `a` (overwritten by its Cholesky factor). `rhs` becomes `x`. No allocation.
pub(crate) fn cholesky_solve_in_place(
    a: &mut [f64],
    n: usize,
    rhs: &mut [f64],
) -> Result<(), ModelError> {
    check_len("cholesky matrix", n * n, a.len())?;
    check_len("cholesky rhs", n, rhs.len())?;
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        // `!(d > 0)` also catches NaN.
        if !(d > 0.0) || !d.is_finite() {
            return Err(ModelError::SingularMassMatrix(j));
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in (j + 1)..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
    }
    // Forward substitution L y = rhs.
    for i in 0..n {
        let mut s = rhs[i];
        for k in 0..i {
            s -= a[i * n + k] * rhs[k];
        }
        rhs[i] = s / a[i * n + i];
    }
    // Back substitution L^T x = y.
    for i in (0..n).rev() {
        let mut s = rhs[i];
        for k in (i + 1)..n {
            s -= a[k * n + i] * rhs[k];
        }
        rhs[i] = s / a[i * n + i];
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_spd() {
        let mut a = [4.0, 2.0, 2.0, 3.0];
        let mut b = [2.0, 1.0];
        cholesky_solve_in_place(&mut a, 2, &mut b).expect("spd");
        // [4 2; 2 3] x = [2 1] -> x = [0.5, 0]
        assert!((b[0] - 0.5).abs() < 1e-12 && b[1].abs() < 1e-12);
    }

    #[test]
    fn cholesky_refuses_indefinite() {
        let mut a = [1.0, 2.0, 2.0, 1.0];
        let mut b = [1.0, 1.0];
        assert_eq!(
            cholesky_solve_in_place(&mut a, 2, &mut b),
            Err(ModelError::SingularMassMatrix(1))
        );
    }

    #[test]
    fn friction_is_smooth_and_odd() {
        let f = Friction {
            viscous_nm_s_rad: 0.5,
            coulomb_nm: 2.0,
            smoothing_rad_s: 0.01,
        };
        assert_eq!(f.torque_nm(0.0), 0.0);
        assert!((f.torque_nm(1.0) - 2.5).abs() < 1e-9);
        assert!((f.torque_nm(-1.0) + 2.5).abs() < 1e-9);
        assert!(f.validate("friction").is_ok());
        let bad = Friction {
            smoothing_rad_s: 0.0,
            ..f
        };
        assert!(bad.validate("friction[0]").is_err());
    }
}
