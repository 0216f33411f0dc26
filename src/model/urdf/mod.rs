//! Building a [`ChainModel`] from a URDF: parsing, tree checks, selecting the chain from the
//! root to the tool link.
//!
//! * Structure: several roots, loops, missing links, NaN and unsupported joint types on the
//!   chain are refused with an error naming the link or joint.
//! * The chain: the joints from the root to the tool link (`--tool`, `[model] tool_link`, or
//!   the tree's one tip when all its moving joints lie on one root-to-leaf path).
//! * Fixed joints are merged into the moving body they hang from (their links' inertias are
//!   added to it); links before the first moving joint belong to the (immobile) base.
//! * Side branches (frames, sensors, grippers, fingers) are merged into the body of the chain
//!   link they hang from; their moving joints are locked at a given position (default 0; a
//!   mimic joint follows the joint it mimics) and reported as [`super::LockedJoint`]s.
//! * Frames: URDF convention, origin rpy/xyz with R = Rz(y) Ry(p) Rx(r).

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::Vector3;

use super::ModelError;
use super::chain::ChainModel;

mod inertia;
mod tree;
mod walk;

#[cfg(test)]
mod tests;

fn structure(s: String) -> ModelError {
    ModelError::UrdfStructure(s)
}

/// How a URDF tree becomes a chain.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct UrdfOptions {
    /// The tool link; `None`: the tree's one tip.
    pub tool_link: Option<String>,
    /// Positions of side-branch joints, rad or m, by joint name; the others are locked at 0.
    pub locked_positions: BTreeMap<String, f64>,
}

impl UrdfOptions {
    /// Options with only a tool link.
    pub fn tool(tool: Option<&str>) -> Self {
        Self {
            tool_link: tool.map(str::to_string),
            ..Self::default()
        }
    }
}

impl ChainModel {
    /// Load a URDF file. `tool`: the tool link; `None` means the tree's one tip. The file must
    /// be a regular file of at most [`crate::files::URDF_MAX`] bytes.
    pub fn from_urdf_file(path: &Path, tool: Option<&str>) -> Result<Self, ModelError> {
        Self::from_urdf_file_with(path, &UrdfOptions::tool(tool))
    }

    /// Load a URDF file with the tool link and the locked positions of `opts`.
    pub fn from_urdf_file_with(path: &Path, opts: &UrdfOptions) -> Result<Self, ModelError> {
        let shown = path.display().to_string();
        let text = crate::files::read_text_capped(path, crate::files::URDF_MAX, "URDF file")
            .map_err(|e| {
                // The error names the file once: the reader's text starts with the path.
                let text = e.to_string();
                let prefix = format!("{shown}: ");
                ModelError::UrdfParse {
                    path: shown.clone(),
                    reason: text.strip_prefix(&prefix).unwrap_or(&text).to_string(),
                }
            })?;
        Self::from_urdf_str_named(&text, opts, &shown)
    }

    /// Parse a URDF document held in a string.
    pub fn from_urdf_str(text: &str, tool: Option<&str>) -> Result<Self, ModelError> {
        Self::from_urdf_str_named(text, &UrdfOptions::tool(tool), "<string>")
    }

    /// Parse a URDF document held in a string, with `opts`.
    pub fn from_urdf_str_with(text: &str, opts: &UrdfOptions) -> Result<Self, ModelError> {
        Self::from_urdf_str_named(text, opts, "<string>")
    }

    fn from_urdf_str_named(text: &str, opts: &UrdfOptions, name: &str) -> Result<Self, ModelError> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| ModelError::UrdfParse {
            path: name.to_string(),
            reason: e.to_string(),
        })?;
        Self::from_urdf_with(&robot, opts)
    }

    /// Build from a parsed URDF.
    pub fn from_urdf(robot: &urdf_rs::Robot, tool: Option<&str>) -> Result<Self, ModelError> {
        Self::from_urdf_with(robot, &UrdfOptions::tool(tool))
    }

    /// Build from a parsed URDF with `opts`.
    pub fn from_urdf_with(robot: &urdf_rs::Robot, opts: &UrdfOptions) -> Result<Self, ModelError> {
        let tree = tree::Tree::new(robot)?;
        let tool = tree.tool_link(opts.tool_link.as_deref())?;
        let chain = tree.path_to(tool);
        let walk::Walk {
            mut bodies,
            joint_names,
            accums,
            link_frames,
            locked,
        } = walk::Walker::new(&tree, &chain, &opts.locked_positions).walk(&chain)?;
        if bodies.is_empty() {
            return Err(structure(format!(
                "the chain from {} to the tool link {tool} has no moving joints",
                tree.root
            )));
        }
        inertia::set_inertias(&mut bodies, &accums);
        let (tool_link, tool_body, tool_offset) = link_frames
            .last()
            .cloned()
            .ok_or_else(|| structure("empty chain".to_string()))?;
        let has_friction = bodies
            .iter()
            .any(|b| b.friction.viscous_nm_s_rad != 0.0 || b.friction.coulomb_nm != 0.0);
        Ok(Self {
            bodies,
            joint_names,
            tool_body,
            tool_offset,
            tool_link,
            gravity_m_s2: Vector3::new(0.0, 0.0, -9.81),
            has_friction,
            locked,
        })
    }
}
