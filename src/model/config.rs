//! The `[model]` table of a config file: which model, its URDF options and its armature.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::{
    ChainModel, ModelError, RobotModel, TwoLinkArm, TwoLinkParams, UrdfOptions, check_nonneg,
    check_positive,
};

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
    /// Gravity in the base frame, m/s², as the model applies it (the two-link arm's plane:
    /// along −y; a URDF chain: `gravity_m_s2`, default (0, 0, −9.81)).
    pub fn gravity_vector_m_s2(&self) -> [f64; 3] {
        match self {
            ModelConfig::TwoLink(p) => [0.0, -p.gravity_m_s2, 0.0],
            ModelConfig::Urdf(u) => u.gravity_m_s2.unwrap_or([0.0, 0.0, -9.81]),
        }
    }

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
