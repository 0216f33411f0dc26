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

use std::path::{Path, PathBuf};

use nalgebra::{DMatrix, Isometry3, Matrix6xX};
use serde::Deserialize;

use crate::joints::MAX_JOINTS;

pub mod chain;
pub mod two_link;
mod urdf;

#[cfg(test)]
mod proptests;

pub use chain::ChainModel;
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

/// A joint's armature from the `[model]` keys of either kind: `armature_kg_m2` (one per model
/// joint), or `rotor_inertia_kg_m2` with `gear_ratio` (armature = I_rotor N²). `None`: no
/// key given. Errors name the key: both forms at once, one half of the second form, a wrong
/// length, negative or non-finite values (and a gear ratio that is not > 0).
pub fn armature_from_keys(
    armature_kg_m2: Option<&[f64]>,
    rotor_inertia_kg_m2: Option<&[f64]>,
    gear_ratio: Option<&[f64]>,
    joint_names: &[String],
) -> Result<Option<Vec<f64>>, ModelError> {
    let n = joint_names.len();
    let sized = |key: &str, v: &[f64]| -> Result<(), ModelError> {
        if v.len() == n {
            return Ok(());
        }
        Err(ModelError::InvalidParam {
            field: key.to_string(),
            reason: format!(
                "expected {n} values (one per model joint: {}), got {}",
                joint_names.join(", "),
                v.len()
            ),
        })
    };
    let each = |key: &str, v: &[f64], check: fn(&str, f64) -> Result<(), ModelError>| {
        sized(key, v)?;
        v.iter()
            .enumerate()
            .try_for_each(|(i, x)| check(&format!("{key}[{i}]"), *x))
    };
    match (armature_kg_m2, rotor_inertia_kg_m2, gear_ratio) {
        (None, None, None) => Ok(None),
        (Some(_), Some(_), _) | (Some(_), _, Some(_)) => Err(ModelError::InvalidParam {
            field: "armature_kg_m2".into(),
            reason: "give either armature_kg_m2 or rotor_inertia_kg_m2 with gear_ratio, not both"
                .into(),
        }),
        (Some(a), None, None) => {
            each("armature_kg_m2", a, check_nonneg)?;
            Ok(Some(a.to_vec()))
        }
        (None, Some(_), None) => Err(ModelError::InvalidParam {
            field: "gear_ratio".into(),
            reason: "rotor_inertia_kg_m2 needs gear_ratio (armature = I_rotor N²)".into(),
        }),
        (None, None, Some(_)) => Err(ModelError::InvalidParam {
            field: "rotor_inertia_kg_m2".into(),
            reason: "gear_ratio needs rotor_inertia_kg_m2 (armature = I_rotor N²)".into(),
        }),
        (None, Some(r), Some(g)) => {
            each("rotor_inertia_kg_m2", r, check_nonneg)?;
            each("gear_ratio", g, check_positive)?;
            Ok(Some(r.iter().zip(g).map(|(i, n)| i * n * n).collect()))
        }
    }
}

/// The `[model]` table of a config file, tagged by `kind`.
///
/// ```toml
/// [model]
/// kind = "two_link"
/// l1_m = 1.0
/// # ... the other TwoLinkParams fields
/// ```
/// or
/// ```toml
/// [model]
/// kind = "urdf"
/// path = "arm6.urdf"   # relative to the config file
/// tool_link = "tool0"  # optional (alias `tool`), default: the tree's one tip
/// locked_positions = { finger_joint1 = 0.04 }   # side-branch joints, default 0
/// armature_kg_m2 = [0.3, 0.3, 0.2, 0.1, 0.1, 0.1]   # or rotor_inertia_kg_m2 + gear_ratio
/// ```
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ModelConfig {
    /// The book's planar two-link arm (ch. 5).
    TwoLink(TwoLinkParams),
    /// A serial chain from a URDF file.
    Urdf(UrdfModelConfig),
}

/// The URDF variant of [`ModelConfig`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UrdfModelConfig {
    /// Path to the URDF, relative to the config file's directory unless absolute.
    pub path: PathBuf,
    /// Tool link name (key `tool_link`, or `tool`): the chain runs from the root to it.
    /// Default: the tree's one tip (an error lists the candidates when there are several).
    #[serde(default, alias = "tool")]
    pub tool_link: Option<String>,
    /// Gravity vector in the base frame, m/s²; default (0, 0, −9.81).
    #[serde(default, deserialize_with = "crate::joints::exact_array_opt")]
    pub gravity_m_s2: Option<[f64; 3]>,
    /// Positions (rad or m) at which moving side-branch joints (fingers, gripper jaws) are
    /// locked, by joint name; default 0 (a mimic joint follows the joint it mimics).
    #[serde(default)]
    pub locked_positions: std::collections::BTreeMap<String, f64>,
    /// Armature per model joint (reflected rotor inertia), kg·m², in model joint order.
    #[serde(default)]
    pub armature_kg_m2: Option<Vec<f64>>,
    /// Rotor inertia per model joint, kg·m² (with `gear_ratio`: armature = I_rotor N²).
    #[serde(default)]
    pub rotor_inertia_kg_m2: Option<Vec<f64>>,
    /// Gear ratio N per model joint (with `rotor_inertia_kg_m2`).
    #[serde(default)]
    pub gear_ratio: Option<Vec<f64>>,
}

impl UrdfModelConfig {
    /// Build the chain: `path` is the URDF's resolved path.
    pub fn build_chain(&self, path: &Path) -> Result<ChainModel, ModelError> {
        let opts = UrdfOptions {
            tool_link: self.tool_link.clone(),
            locked_positions: self.locked_positions.clone(),
        };
        let mut chain = ChainModel::from_urdf_file_with(path, &opts)?;
        if let Some(g) = self.gravity_m_s2 {
            chain = chain.with_gravity(nalgebra::Vector3::new(g[0], g[1], g[2]))?;
        }
        let armature = armature_from_keys(
            self.armature_kg_m2.as_deref(),
            self.rotor_inertia_kg_m2.as_deref(),
            self.gear_ratio.as_deref(),
            chain.joint_names(),
        )?;
        match armature {
            Some(a) => chain.with_armature(&a, "armature_kg_m2"),
            None => Ok(chain),
        }
    }
}

impl ModelConfig {
    /// Build the model. `base_dir` is the directory relative paths are resolved against
    /// (normally the config file's directory).
    pub fn build(&self, base_dir: &Path) -> Result<Box<dyn RobotModel>, ModelError> {
        match self {
            ModelConfig::TwoLink(p) => Ok(Box::new(TwoLinkArm::new(p.clone())?)),
            ModelConfig::Urdf(u) => {
                let path = if u.path.is_absolute() {
                    u.path.clone()
                } else {
                    base_dir.join(&u.path)
                };
                Ok(Box::new(u.build_chain(&path)?))
            }
        }
    }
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
    fn armature_keys_are_checked_by_name() {
        let names = ["a".to_string(), "b".to_string()];
        let f = |a: Option<&[f64]>, r: Option<&[f64]>, g: Option<&[f64]>| {
            armature_from_keys(a, r, g, &names)
        };
        assert_eq!(f(None, None, None), Ok(None));
        assert_eq!(f(Some(&[0.1, 0.2]), None, None), Ok(Some(vec![0.1, 0.2])));
        let a = f(None, Some(&[2e-5, 1e-5]), Some(&[100.0, 160.0])).expect("ok");
        let a = a.expect("some");
        assert!(
            (a[0] - 0.2).abs() < 1e-12 && (a[1] - 0.256).abs() < 1e-12,
            "{a:?}"
        );
        let field = |r: Result<Option<Vec<f64>>, ModelError>| match r {
            Err(ModelError::InvalidParam { field, .. }) => field,
            other => format!("{other:?}"),
        };
        assert_eq!(
            field(f(Some(&[0.1, 0.2]), Some(&[1.0, 1.0]), None)),
            "armature_kg_m2"
        );
        assert_eq!(field(f(Some(&[0.1]), None, None)), "armature_kg_m2");
        assert_eq!(
            field(f(Some(&[0.1, -0.2]), None, None)),
            "armature_kg_m2[1]"
        );
        assert_eq!(
            field(f(Some(&[f64::NAN, 0.2]), None, None)),
            "armature_kg_m2[0]"
        );
        assert_eq!(field(f(None, Some(&[1e-5, 1e-5]), None)), "gear_ratio");
        assert_eq!(
            field(f(None, None, Some(&[1.0, 1.0]))),
            "rotor_inertia_kg_m2"
        );
        assert_eq!(
            field(f(None, Some(&[1e-5]), Some(&[1.0, 1.0]))),
            "rotor_inertia_kg_m2"
        );
        assert_eq!(
            field(f(None, Some(&[1e-5, 1e-5]), Some(&[1.0, 0.0]))),
            "gear_ratio[1]"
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

    #[test]
    fn model_config_parses_both_kinds() {
        let t: toml::Table =
            toml::from_str("[model]\nkind = \"urdf\"\npath = \"a.urdf\"\ntool = \"tool0\"\n")
                .expect("toml");
        let m: ModelConfig = t["model"].clone().try_into().expect("model");
        assert!(matches!(m, ModelConfig::Urdf(ref u) if u.tool_link.as_deref() == Some("tool0")));
        let t: toml::Table = toml::from_str(
            "[model]\nkind = \"urdf\"\npath = \"a.urdf\"\ntool_link = \"hand\"\n\
             locked_positions = { f1 = 0.04 }\narmature_kg_m2 = [0.1]\n",
        )
        .expect("toml");
        let m: ModelConfig = t["model"].clone().try_into().expect("model");
        let ModelConfig::Urdf(u) = m else {
            panic!("urdf")
        };
        assert_eq!(u.tool_link.as_deref(), Some("hand"));
        assert_eq!(u.locked_positions.get("f1"), Some(&0.04));
        let both: Result<ModelConfig, _> =
            toml::from_str("kind = \"urdf\"\npath = \"a.urdf\"\ntool = \"a\"\ntool_link = \"b\"\n");
        assert!(both.is_err());
        let bad: Result<ModelConfig, _> =
            toml::from_str("kind = \"urdf\"\npath = \"a.urdf\"\nbogus = 1\n");
        assert!(bad.is_err());
    }
}
