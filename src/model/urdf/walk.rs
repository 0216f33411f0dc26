//! Walking the chain from the root to the tool link: moving joints become bodies, fixed joints
//! and side branches merge into the body they hang from, moving side-branch joints are locked.

use std::collections::{BTreeMap, HashSet};

use nalgebra::{Isometry3, Matrix3, Translation3, Unit, UnitQuaternion, Vector3};

use super::super::chain::{Body, JointKind, finite3};
use super::super::{Friction, LockedJoint, ModelError};
use super::inertia::{Accum, pose_to_iso};
use super::structure;
use super::tree::{Tree, moves};
use crate::joints::MAX_JOINTS;

/// A link of the chain: its name, the moving body owning it (`None`: the base) and the pose of
/// the link frame in that body's frame.
pub(super) type LinkFrame = (String, Option<usize>, Isometry3<f64>);

/// The chain walked from the root: moving bodies (inertia not yet filled in), their joint
/// names and accumulated inertias, every chain link's frame in chain order, and the locked
/// side-branch joints.
pub(super) struct Walk {
    pub(super) bodies: Vec<Body>,
    pub(super) joint_names: Vec<String>,
    pub(super) accums: Vec<Accum>,
    pub(super) link_frames: Vec<LinkFrame>,
    pub(super) locked: Vec<LockedJoint>,
}

/// The moving kind of a chain joint (`None`: fixed); other joint types are refused.
fn joint_kind(j: &urdf_rs::Joint, what: &str) -> Result<Option<JointKind>, ModelError> {
    Ok(match j.joint_type {
        urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => Some(JointKind::Revolute),
        urdf_rs::JointType::Prismatic => Some(JointKind::Prismatic),
        urdf_rs::JointType::Fixed => None,
        ref other => {
            return Err(structure(format!(
                "{what}: joint type {other:?} is not supported on the chain to the tool \
                 (revolute, continuous, prismatic, fixed)"
            )));
        }
    })
}

/// The unit axis of a joint; a zero or non-finite axis is refused.
fn unit_axis(j: &urdf_rs::Joint, what: &str) -> Result<Vector3<f64>, ModelError> {
    finite3(&format!("{what}: axis"), &j.axis.xyz.0)?;
    let [ax, ay, az] = j.axis.xyz.0;
    let axis = Vector3::new(ax, ay, az);
    let norm = axis.norm();
    if norm < 1e-9 {
        return Err(ModelError::InvalidParam {
            field: format!("{what}: axis"),
            reason: "must be a non-zero vector".to_string(),
        });
    }
    Ok(axis / norm)
}

/// The body moved by joint `j`, whose frame at q = 0 is `t_tree` in the parent body frame.
fn moving_body(
    j: &urdf_rs::Joint,
    what: &str,
    kind: JointKind,
    t_tree: Isometry3<f64>,
) -> Result<Body, ModelError> {
    let axis = unit_axis(j, what)?;
    let mut friction = Friction::default();
    if let Some(d) = &j.dynamics {
        friction.viscous_nm_s_rad = d.damping;
        friction.coulomb_nm = d.friction;
        friction.validate(&format!("{what}: dynamics"))?;
    }
    let mut body = Body {
        kind,
        axis,
        r_tree: *t_tree.rotation.to_rotation_matrix().matrix(),
        p_tree: t_tree.translation.vector,
        mass_kg: 0.0,
        com_m: Vector3::zeros(),
        i_com: Matrix3::zeros(),
        r_k: Matrix3::zeros(),
        r_k2: Matrix3::zeros(),
        axis_parent: Vector3::zeros(),
        friction,
        armature_kg_m2: 0.0,
    };
    body.joint_constants();
    Ok(body)
}

/// Walks the chain and the side branches hanging off it.
pub(super) struct Walker<'t, 'a> {
    tree: &'t Tree<'a>,
    /// Positions the caller gave for side-branch joints, by joint name.
    positions: &'t BTreeMap<String, f64>,
    /// Joint names on the chain.
    on_chain: HashSet<&'a str>,
}

impl<'t, 'a> Walker<'t, 'a> {
    pub(super) fn new(
        tree: &'t Tree<'a>,
        chain: &[&'a urdf_rs::Joint],
        positions: &'t BTreeMap<String, f64>,
    ) -> Self {
        Self {
            tree,
            positions,
            on_chain: chain.iter().map(|j| j.name.as_str()).collect(),
        }
    }

    /// Walk `chain` (the joints from the root to the tool link) from the root.
    pub(super) fn walk(&self, chain: &[&'a urdf_rs::Joint]) -> Result<Walk, ModelError> {
        let mut w = Walk {
            bodies: Vec::new(),
            joint_names: Vec::new(),
            accums: Vec::new(),
            link_frames: Vec::new(),
            locked: Vec::new(),
        };
        let mut base_acc = Accum::zero();
        let mut cur: &str = self.tree.root;
        let mut t_acc = Isometry3::identity();
        for k in 0..=chain.len() {
            let acc = w.accums.last_mut().unwrap_or(&mut base_acc);
            acc.add(self.tree.links[cur], &t_acc)?;
            let next = chain.get(k).copied();
            for j in self.tree.children.get(cur).into_iter().flatten() {
                if next.is_none_or(|n| n.name != j.name) {
                    self.merge_branch(j, cur, &t_acc, acc, &mut w.locked)?;
                }
            }
            w.link_frames
                .push((cur.to_string(), w.bodies.len().checked_sub(1), t_acc));
            let Some(j) = next else { break };
            let what = format!("joint {}", j.name);
            if j.mimic.is_some() {
                return Err(structure(format!(
                    "{what}: a mimic joint on the chain to the tool is not supported"
                )));
            }
            let origin = pose_to_iso(&what, &j.origin)?;
            match joint_kind(j, &what)? {
                None => t_acc *= origin,
                Some(kind) => {
                    w.bodies.push(moving_body(j, &what, kind, t_acc * origin)?);
                    w.joint_names.push(j.name.clone());
                    w.accums.push(Accum::zero());
                    t_acc = Isometry3::identity();
                    if w.bodies.len() > MAX_JOINTS {
                        return Err(ModelError::TooManyJoints(w.bodies.len()));
                    }
                }
            }
            cur = j.child.link.as_str();
        }
        self.check_positions(&w.locked)?;
        Ok(w)
    }

    /// Merge the subtree behind joint `first` (a side branch off chain link `off`, whose frame
    /// is `t_off` in the body frame) into `acc`, its moving joints locked.
    fn merge_branch(
        &self,
        first: &'a urdf_rs::Joint,
        off: &str,
        t_off: &Isometry3<f64>,
        acc: &mut Accum,
        locked: &mut Vec<LockedJoint>,
    ) -> Result<(), ModelError> {
        // An explicit stack: a deep branch must not overflow the thread's stack.
        let mut stack = vec![(first, *t_off)];
        while let Some((j, t_parent)) = stack.pop() {
            let what = format!("joint {}", j.name);
            let origin = pose_to_iso(&what, &j.origin)?;
            let motion = if moves(j) {
                let q = self.locked_position(j)?;
                locked.push(LockedJoint {
                    joint: j.name.clone(),
                    position: q,
                    off_link: off.to_string(),
                });
                self.locked_motion(j, &what, q)?
            } else {
                Isometry3::identity()
            };
            let t_child = t_parent * origin * motion;
            let child = j.child.link.as_str();
            acc.add(self.tree.links[child], &t_child)?;
            for c in self.tree.children.get(child).into_iter().flatten().rev() {
                stack.push((c, t_child));
            }
        }
        Ok(())
    }

    /// The position a side-branch joint is locked at: the caller's, else for a mimic joint
    /// `multiplier · q + offset` of the joint it mimics, else 0.
    fn locked_position(&self, j: &urdf_rs::Joint) -> Result<f64, ModelError> {
        if let Some(q) = self.positions.get(&j.name) {
            return Ok(*q);
        }
        let Some(m) = &j.mimic else { return Ok(0.0) };
        if self.on_chain.contains(m.joint.as_str()) {
            return Err(structure(format!(
                "joint {} mimics joint {} of the chain to the tool: a side branch that moves \
                 with the chain is not supported (give it a locked position)",
                j.name, m.joint
            )));
        }
        let q = self.positions.get(&m.joint).copied().unwrap_or(0.0);
        let v = m.multiplier.unwrap_or(1.0) * q + m.offset.unwrap_or(0.0);
        if !v.is_finite() {
            return Err(ModelError::InvalidParam {
                field: format!("joint {}: mimic", j.name),
                reason: format!("multiplier and offset must be finite, got {v}"),
            });
        }
        Ok(v)
    }

    /// The motion of a locked joint at position `q`.
    fn locked_motion(
        &self,
        j: &urdf_rs::Joint,
        what: &str,
        q: f64,
    ) -> Result<Isometry3<f64>, ModelError> {
        Ok(match j.joint_type {
            urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                let axis = Unit::new_unchecked(unit_axis(j, what)?);
                Isometry3::from_parts(
                    Translation3::identity(),
                    UnitQuaternion::from_axis_angle(&axis, q),
                )
            }
            urdf_rs::JointType::Prismatic => Isometry3::from_parts(
                Translation3::from(unit_axis(j, what)? * q),
                UnitQuaternion::identity(),
            ),
            // Floating, planar, spherical: one number cannot say where; their zero pose.
            _ if q == 0.0 => Isometry3::identity(),
            ref other => {
                return Err(ModelError::InvalidParam {
                    field: format!("locked_positions.{}", j.name),
                    reason: format!(
                        "a {other:?} joint can only be locked at its zero pose, got {q}"
                    ),
                });
            }
        })
    }

    /// Every position the caller gave names a joint that was locked, and is finite.
    fn check_positions(&self, locked: &[LockedJoint]) -> Result<(), ModelError> {
        for (name, q) in self.positions {
            let field = format!("locked_positions.{name}");
            let why = if !q.is_finite() {
                format!("must be finite, got {q}")
            } else if locked.iter().any(|l| &l.joint == name) {
                continue;
            } else if self
                .tree
                .parent_of
                .values()
                .any(|j| &j.name == name && !moves(j))
            {
                format!("joint {name} is fixed")
            } else if self.on_chain.contains(name.as_str()) {
                format!(
                    "joint {name} is on the chain to the tool: only side-branch joints are locked"
                )
            } else {
                format!("the URDF has no joint {name}")
            };
            return Err(ModelError::InvalidParam { field, reason: why });
        }
        Ok(())
    }
}
