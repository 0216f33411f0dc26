//! Building a [`ChainModel`] from a URDF: parsing, tree checks, selecting the one serial chain.
//!
//! * Structure: anything but a single unbranched chain is refused with an error naming the
//!   link or joint (branches, several roots, loops, missing links, NaN, unsupported joints).
//! * Fixed joints are merged into the moving body they hang from (their links' inertias are
//!   added to it); links before the first moving joint belong to the (immobile) base.
//! * Frames: URDF convention, origin rpy/xyz with R = Rz(y) Ry(p) Rx(r).

use std::collections::{HashMap, HashSet};
use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3};

use super::chain::{Body, ChainModel, JointKind, finite3, skew};
use super::{Friction, ModelError};
use crate::joints::MAX_JOINTS;

fn structure(s: String) -> ModelError {
    ModelError::UrdfStructure(s)
}

fn pose_to_iso(what: &str, p: &urdf_rs::Pose) -> Result<Isometry3<f64>, ModelError> {
    finite3(&format!("{what}: origin xyz"), &p.xyz.0)?;
    finite3(&format!("{what}: origin rpy"), &p.rpy.0)?;
    let [x, y, z] = p.xyz.0;
    let [r, pi, ya] = p.rpy.0;
    Ok(Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, pi, ya),
    ))
}

/// Inertia accumulated on one body: mass, first moment m·c and rotational inertia about the
/// body origin, all in the body frame.
#[derive(Debug, Clone, Copy)]
struct Accum {
    mass: f64,
    first_moment: Vector3<f64>,
    i_origin: Matrix3<f64>,
}

impl Accum {
    fn zero() -> Self {
        Self {
            mass: 0.0,
            first_moment: Vector3::zeros(),
            i_origin: Matrix3::zeros(),
        }
    }

    /// Add a link inertial given in the link frame, whose pose in the body frame is `t`.
    fn add(&mut self, link: &urdf_rs::Link, t: &Isometry3<f64>) -> Result<(), ModelError> {
        let inl = &link.inertial;
        let what = format!("link {}: inertial", link.name);
        let m = inl.mass.value;
        if !m.is_finite() || m < 0.0 {
            return Err(ModelError::InvalidParam {
                field: format!("{what} mass"),
                reason: format!("must be finite and >= 0, got {m}"),
            });
        }
        let i = &inl.inertia;
        let vals = [i.ixx, i.ixy, i.ixz, i.iyy, i.iyz, i.izz];
        if vals.iter().any(|v| !v.is_finite()) || i.ixx < 0.0 || i.iyy < 0.0 || i.izz < 0.0 {
            return Err(ModelError::InvalidParam {
                field: format!("{what} inertia"),
                reason: format!("must be finite with non-negative diagonal, got {vals:?}"),
            });
        }
        principal_moments_ok(&what, i)?;
        let com_pose = pose_to_iso(&what, &inl.origin)?;
        let t_com = t * com_pose;
        let rot = t_com.rotation.to_rotation_matrix();
        let r = rot.matrix();
        let ic_local = Matrix3::new(
            i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz,
        );
        let ic = r * ic_local * r.transpose();
        let c = t_com.translation.vector;
        // Parallel-axis theorem: I_o = I_c + m (|c|² 1 − c cᵀ).
        self.i_origin += ic + (Matrix3::identity() * c.norm_squared() - c * c.transpose()) * m;
        self.first_moment += c * m;
        self.mass += m;
        Ok(())
    }
}

/// A rigid body's inertia about its centre of mass is positive semi-definite, and each of its
/// principal moments is at most the sum of the other two (the triangle inequality: every
/// moment is a sum of two of the body's second moments of mass). A tensor that breaks either
/// is no body's; allowed: rounding of 1e-6 of the trace (CAD exports round).
fn principal_moments_ok(what: &str, i: &urdf_rs::Inertia) -> Result<(), ModelError> {
    let m = Matrix3::new(
        i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz,
    );
    let ev = m.symmetric_eigenvalues();
    let tol = 1e-6 * (i.ixx + i.iyy + i.izz).abs() + f64::MIN_POSITIVE;
    let [a, b, c] = [ev[0], ev[1], ev[2]];
    let bad = if a.min(b).min(c) < -tol {
        Some("is not positive semi-definite (a principal moment is negative)")
    } else if a > b + c + tol || b > a + c + tol || c > a + b + tol {
        Some("breaks the triangle inequality (a principal moment exceeds the sum of the other two)")
    } else {
        None
    };
    match bad {
        Some(why) => Err(ModelError::InvalidParam {
            field: format!("{what} inertia"),
            reason: format!(
                "{why}: ixx {} iyy {} izz {} ixy {} ixz {} iyz {}",
                i.ixx, i.iyy, i.izz, i.ixy, i.ixz, i.iyz
            ),
        }),
        None => Ok(()),
    }
}

/// The links by name; duplicate names and a URDF without links are refused.
fn index_links(robot: &urdf_rs::Robot) -> Result<HashMap<&str, &urdf_rs::Link>, ModelError> {
    let mut links: HashMap<&str, &urdf_rs::Link> = HashMap::new();
    for l in &robot.links {
        if links.insert(l.name.as_str(), l).is_some() {
            return Err(structure(format!("link {} is defined twice", l.name)));
        }
    }
    if links.is_empty() {
        return Err(structure("the URDF has no links".to_string()));
    }
    Ok(links)
}

/// Joints by child link (`parent_of`) and by parent link (`child_of`).
type JointIndex<'a> = (
    HashMap<&'a str, &'a urdf_rs::Joint>,
    HashMap<&'a str, &'a urdf_rs::Joint>,
);

/// Index the joints; refuses duplicates, undefined links, self-loops, two parents of a link
/// and branches.
fn index_joints<'a>(
    robot: &'a urdf_rs::Robot,
    links: &HashMap<&str, &urdf_rs::Link>,
) -> Result<JointIndex<'a>, ModelError> {
    let mut parent_of: HashMap<&str, &urdf_rs::Joint> = HashMap::new();
    let mut child_of: HashMap<&str, &urdf_rs::Joint> = HashMap::new();
    let mut joint_seen: HashMap<&str, ()> = HashMap::new();
    for j in &robot.joints {
        if joint_seen.insert(j.name.as_str(), ()).is_some() {
            return Err(structure(format!("joint {} is defined twice", j.name)));
        }
        for (role, l) in [("parent", &j.parent.link), ("child", &j.child.link)] {
            if !links.contains_key(l.as_str()) {
                return Err(structure(format!(
                    "joint {}: {role} link {l} is not defined",
                    j.name
                )));
            }
        }
        if j.parent.link == j.child.link {
            return Err(structure(format!(
                "joint {}: link {} is its own parent (joint loop)",
                j.name, j.child.link
            )));
        }
        if let Some(other) = parent_of.insert(j.child.link.as_str(), j) {
            return Err(structure(format!(
                "link {} has two parent joints ({} and {}): joint loop or not a tree",
                j.child.link, other.name, j.name
            )));
        }
        if let Some(other) = child_of.insert(j.parent.link.as_str(), j) {
            return Err(structure(format!(
                "link {} has several child joints ({} and {}): branched trees are not supported",
                j.parent.link, other.name, j.name
            )));
        }
    }
    Ok((parent_of, child_of))
}

/// The one link without a parent joint.
fn find_root<'a>(
    robot: &'a urdf_rs::Robot,
    parent_of: &HashMap<&str, &urdf_rs::Joint>,
) -> Result<&'a str, ModelError> {
    let roots: Vec<&str> = robot
        .links
        .iter()
        .map(|l| l.name.as_str())
        .filter(|n| !parent_of.contains_key(n))
        .collect();
    match roots.as_slice() {
        [r] => Ok(*r),
        [] => Err(structure(
            "no root link: the joints form a loop".to_string(),
        )),
        many => Err(structure(format!(
            "several root links ({}): the URDF is not one connected chain",
            many.join(", ")
        ))),
    }
}

/// A link of the chain: its name, the moving body owning it (`None`: the base) and the pose of
/// the link frame in that body's frame.
type LinkFrame = (String, Option<usize>, Isometry3<f64>);

/// The chain walked from the root: moving bodies (inertia not yet filled in), their joint
/// names and accumulated inertias, and every link's frame in chain order.
struct Walk {
    bodies: Vec<Body>,
    joint_names: Vec<String>,
    accums: Vec<Accum>,
    link_frames: Vec<LinkFrame>,
}

/// The moving kind of a joint (`None`: fixed); other joint types are refused.
fn joint_kind(j: &urdf_rs::Joint, what: &str) -> Result<Option<JointKind>, ModelError> {
    Ok(match j.joint_type {
        urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => Some(JointKind::Revolute),
        urdf_rs::JointType::Prismatic => Some(JointKind::Prismatic),
        urdf_rs::JointType::Fixed => None,
        ref other => {
            return Err(structure(format!(
                "{what}: joint type {other:?} is not supported (revolute, continuous, prismatic, fixed)"
            )));
        }
    })
}

/// The body moved by joint `j`, whose frame at q = 0 is `t_tree` in the parent body frame.
fn moving_body(
    j: &urdf_rs::Joint,
    what: &str,
    kind: JointKind,
    t_tree: Isometry3<f64>,
) -> Result<Body, ModelError> {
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
    let mut friction = Friction::default();
    if let Some(d) = &j.dynamics {
        friction.viscous_nm_s_rad = d.damping;
        friction.coulomb_nm = d.friction;
        friction.validate(&format!("{what}: dynamics"))?;
    }
    Ok(Body {
        kind,
        axis: axis / norm,
        r_tree: *t_tree.rotation.to_rotation_matrix().matrix(),
        p_tree: t_tree.translation.vector,
        mass_kg: 0.0,
        com_m: Vector3::zeros(),
        i_com: Matrix3::zeros(),
        spatial_inertia: Matrix6::zeros(),
        friction,
    })
}

/// Walk from `root` along the child joints, merging fixed joints into the body before them.
fn walk_chain(
    robot: &urdf_rs::Robot,
    links: &HashMap<&str, &urdf_rs::Link>,
    child_of: &HashMap<&str, &urdf_rs::Joint>,
    root: &str,
) -> Result<Walk, ModelError> {
    let mut w = Walk {
        bodies: Vec::new(),
        joint_names: Vec::new(),
        accums: Vec::new(),
        link_frames: Vec::new(),
    };
    let mut base_acc = Accum::zero();
    let mut cur: &str = root;
    let mut t_acc = Isometry3::identity();
    let mut visited = 0usize;
    loop {
        visited += 1;
        if visited > robot.links.len() {
            return Err(structure(format!("joint loop through link {cur}")));
        }
        let link = links[cur];
        match w.accums.last_mut() {
            Some(a) => a.add(link, &t_acc)?,
            None => base_acc.add(link, &t_acc)?,
        }
        w.link_frames
            .push((cur.to_string(), w.bodies.len().checked_sub(1), t_acc));
        let Some(j) = child_of.get(cur) else { break };
        let what = format!("joint {}", j.name);
        if j.mimic.is_some() {
            return Err(structure(format!("{what}: mimic joints are not supported")));
        }
        let origin = pose_to_iso(&what, &j.origin)?;
        let kind = joint_kind(j, &what)?;
        match kind {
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
    check_all_on_chain(robot, &w.link_frames, root, visited)?;
    Ok(w)
}

/// Every link must be on the chain from the root.
fn check_all_on_chain(
    robot: &urdf_rs::Robot,
    link_frames: &[LinkFrame],
    root: &str,
    visited: usize,
) -> Result<(), ModelError> {
    if visited == robot.links.len() {
        return Ok(());
    }
    let on_chain: HashSet<&str> = link_frames.iter().map(|(n, _, _)| n.as_str()).collect();
    let off: Vec<&str> = robot
        .links
        .iter()
        .map(|l| l.name.as_str())
        .filter(|n| !on_chain.contains(n))
        .collect();
    Err(structure(format!(
        "links not connected to the root {root} (joint loop?): {}",
        off.join(", ")
    )))
}

/// Fill in each body's mass, centre of mass, inertia about it and spatial inertia.
fn set_inertias(bodies: &mut [Body], accums: &[Accum]) {
    for (b, a) in bodies.iter_mut().zip(accums) {
        b.mass_kg = a.mass;
        b.com_m = if a.mass > 0.0 {
            a.first_moment / a.mass
        } else {
            Vector3::zeros()
        };
        let c = b.com_m;
        b.i_com =
            a.i_origin - (Matrix3::identity() * c.norm_squared() - c * c.transpose()) * a.mass;
        let h = skew(&a.first_moment);
        let mut si = Matrix6::zeros();
        si.fixed_view_mut::<3, 3>(0, 0).copy_from(&a.i_origin);
        si.fixed_view_mut::<3, 3>(0, 3).copy_from(&h);
        si.fixed_view_mut::<3, 3>(3, 0).copy_from(&h.transpose());
        si.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(Matrix3::identity() * a.mass));
        b.spatial_inertia = si;
    }
}

/// The tool link's frame: `tool`, or the last link of the chain.
fn select_tool(link_frames: &[LinkFrame], tool: Option<&str>) -> Result<LinkFrame, ModelError> {
    match tool {
        None => link_frames
            .last()
            .cloned()
            .ok_or_else(|| structure("empty chain".to_string())),
        Some(name) => link_frames
            .iter()
            .find(|(n, _, _)| n == name)
            .cloned()
            .ok_or_else(|| structure(format!("tool link {name} is not a link of the chain"))),
    }
}

impl ChainModel {
    /// Load a URDF file. `tool`: the tool link; `None` means the last link of the chain. The
    /// file must be a regular file of at most [`crate::files::URDF_MAX`] bytes.
    pub fn from_urdf_file(path: &Path, tool: Option<&str>) -> Result<Self, ModelError> {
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
        Self::from_urdf_str_named(&text, tool, &path.display().to_string())
    }

    /// Parse a URDF document held in a string.
    pub fn from_urdf_str(text: &str, tool: Option<&str>) -> Result<Self, ModelError> {
        Self::from_urdf_str_named(text, tool, "<string>")
    }

    fn from_urdf_str_named(text: &str, tool: Option<&str>, name: &str) -> Result<Self, ModelError> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| ModelError::UrdfParse {
            path: name.to_string(),
            reason: e.to_string(),
        })?;
        Self::from_urdf(&robot, tool)
    }

    /// Build from a parsed URDF.
    pub fn from_urdf(robot: &urdf_rs::Robot, tool: Option<&str>) -> Result<Self, ModelError> {
        let links = index_links(robot)?;
        let (parent_of, child_of) = index_joints(robot, &links)?;
        let root = find_root(robot, &parent_of)?;
        let Walk {
            mut bodies,
            joint_names,
            accums,
            link_frames,
        } = walk_chain(robot, &links, &child_of, root)?;
        if bodies.is_empty() {
            return Err(structure("the chain has no moving joints".to_string()));
        }
        set_inertias(&mut bodies, &accums);
        let (tool_link, tool_body, tool_offset) = select_tool(&link_frames, tool)?;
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
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD_HEAD: &str = r#"<robot name="t">
  <link name="a"/><link name="b"/><link name="c"/>"#;

    fn err_of(xml: &str) -> String {
        match ChainModel::from_urdf_str(xml, None) {
            Ok(_) => "ok".to_string(),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn refuses_bad_structures() {
        let branched = format!(
            "{GOOD_HEAD}<joint name=\"j1\" type=\"revolute\"><parent link=\"a\"/><child link=\"b\"/></joint>\
             <joint name=\"j2\" type=\"revolute\"><parent link=\"a\"/><child link=\"c\"/></joint></robot>"
        );
        let e = err_of(&branched);
        assert!(e.contains("branched") && e.contains("link a"), "{e}");
        let missing = format!(
            "{GOOD_HEAD}<joint name=\"j1\" type=\"revolute\"><parent link=\"a\"/><child link=\"zz\"/></joint></robot>"
        );
        let e = err_of(&missing);
        assert!(e.contains("joint j1") && e.contains("zz"), "{e}");
        let lp = format!(
            "{GOOD_HEAD}<joint name=\"j1\" type=\"revolute\"><parent link=\"a\"/><child link=\"b\"/></joint>\
             <joint name=\"j2\" type=\"revolute\"><parent link=\"b\"/><child link=\"c\"/></joint>\
             <joint name=\"j3\" type=\"revolute\"><parent link=\"c\"/><child link=\"a\"/></joint></robot>"
        );
        let e = err_of(&lp);
        assert!(e.contains("loop"), "{e}");
        let two_roots = format!(
            "{GOOD_HEAD}<joint name=\"j1\" type=\"revolute\"><parent link=\"a\"/><child link=\"b\"/></joint></robot>"
        );
        assert!(err_of(&two_roots).contains("several root links"));
        let nan = format!(
            "{GOOD_HEAD}<joint name=\"j1\" type=\"revolute\"><origin xyz=\"0 NaN 0\"/><parent link=\"a\"/><child link=\"b\"/></joint>\
             <joint name=\"j2\" type=\"revolute\"><parent link=\"b\"/><child link=\"c\"/></joint></robot>"
        );
        let e = err_of(&nan);
        assert!(e.contains("joint j1") && e.contains("finite"), "{e}");
        let badmass = r#"<robot name="t"><link name="a"/><link name="b"><inertial><mass value="-1"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
            <joint name="j1" type="revolute"><parent link="a"/><child link="b"/></joint></robot>"#;
        let e = err_of(badmass);
        assert!(e.contains("link b"), "{e}");
        let floating = r#"<robot name="t"><link name="a"/><link name="b"/>
            <joint name="j1" type="floating"><parent link="a"/><child link="b"/></joint></robot>"#;
        assert!(err_of(floating).contains("joint j1"));
        let zero_axis = r#"<robot name="t"><link name="a"/><link name="b"/>
            <joint name="j1" type="revolute"><axis xyz="0 0 0"/><parent link="a"/><child link="b"/></joint></robot>"#;
        assert!(err_of(zero_axis).contains("axis"));
        assert!(err_of("<robot").starts_with("URDF <string>"));
        assert!(err_of("not xml at all").contains("URDF"));
        let good = format!(
            "{GOOD_HEAD}<joint name=\"j1\" type=\"revolute\"><parent link=\"a\"/><child link=\"b\"/></joint>\
             <joint name=\"j2\" type=\"prismatic\"><parent link=\"b\"/><child link=\"c\"/></joint></robot>"
        );
        assert_eq!(err_of(&good), "ok");
        assert!(
            ChainModel::from_urdf_str(&good, Some("nope"))
                .err()
                .map(|e| e.to_string().contains("nope"))
                .unwrap_or(false)
        );
    }

    /// A two-link chain whose moving link has inertia `ixx iyy izz ixy`.
    fn with_inertia(ixx: f64, iyy: f64, izz: f64, ixy: f64) -> String {
        format!(
            r#"<robot name="t"><link name="a"/><link name="b"><inertial><mass value="1"/><inertia ixx="{ixx}" ixy="{ixy}" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/></inertial></link>
            <joint name="j1" type="revolute"><parent link="a"/><child link="b"/></joint></robot>"#
        )
    }

    #[test]
    fn refuses_an_inertia_no_body_has() {
        // izz 3 > ixx 1 + iyy 1: the triangle inequality (the red-team's case).
        let e = err_of(&with_inertia(1.0, 1.0, 3.0, 0.0));
        assert!(
            e.contains("link b") && e.contains("triangle inequality"),
            "{e}"
        );
        // Off-diagonal terms larger than the diagonal allows: a negative principal moment.
        let e = err_of(&with_inertia(1.0, 1.0, 1.0, 2.0));
        assert!(
            e.contains("link b") && e.contains("positive semi-definite"),
            "{e}"
        );
        // A rod (0, I, I), a point mass (0, 0, 0) and a sphere are bodies.
        for (ixx, iyy, izz) in [(0.0, 0.5, 0.5), (0.0, 0.0, 0.0), (0.4, 0.4, 0.4)] {
            assert_eq!(err_of(&with_inertia(ixx, iyy, izz, 0.0)), "ok");
        }
        // A CAD export's rounding just past the edge is allowed.
        assert_eq!(err_of(&with_inertia(0.001, 0.001, 0.0020000001, 0.0)), "ok");
    }

    #[test]
    fn a_urdf_file_is_read_only_when_regular() {
        let e = ChainModel::from_urdf_file(Path::new("/dev/zero"), None)
            .err()
            .map(|e| e.to_string());
        assert_eq!(
            e.as_deref(),
            Some("URDF /dev/zero: not a regular file (a character device)")
        );
    }
}
