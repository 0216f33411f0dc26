//! A serial chain of rigid bodies loaded from a URDF.
//!
//! * Joints: revolute, continuous (= revolute without limits), prismatic, fixed. Fixed joints
//!   are merged into the moving body they hang from (their links' inertias are added to it);
//!   links before the first moving joint belong to the (immobile) base.
//! * Kinematics: joint frame i is `origin_i` (rpy/xyz, URDF convention R = Rz(y) Ry(p) Rx(r))
//!   followed by the joint motion about/along the unit `axis` (given in the joint frame).
//! * Dynamics: recursive Newton–Euler (RNEA) for τ(q, q̇, q̈), g(q) and C(q, q̇) q̇; the
//!   composite-rigid-body algorithm (CRBA, spatial 6-vectors, Featherstone ordering
//!   [angular; linear]) for B(q). Both correspond to the book's τ = B q̈ + C q̇ + g (5.56).
//! * Structure: anything but a single unbranched chain is refused with an error naming the
//!   link or joint (branches, several roots, loops, missing links, NaN, unsupported joints).
//!
//! No method of the [`RobotModel`] implementation allocates: scratch space is stack arrays of
//! [`MAX_JOINTS`] entries.

use std::path::Path;

use nalgebra::{
    DMatrix, Isometry3, Matrix3, Matrix6, Matrix6xX, Rotation3, Translation3, Unit, UnitQuaternion,
    Vector3, Vector6,
};

use super::{Friction, ModelError, RobotModel, check_len, cholesky_solve_in_place};
use crate::joints::MAX_JOINTS;

/// Kind of a moving joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis, q in rad.
    Revolute,
    /// Translation along the axis, q in m.
    Prismatic,
}

/// One moving body: the joint that moves it and its (merged) inertia, in its joint frame.
#[derive(Debug, Clone)]
struct Body {
    kind: JointKind,
    /// Unit joint axis in the joint frame.
    axis: Vector3<f64>,
    /// Rotation of the joint frame at q = 0 relative to the parent body frame.
    r_tree: Matrix3<f64>,
    /// Origin of the joint frame in the parent body frame, m.
    p_tree: Vector3<f64>,
    mass_kg: f64,
    /// Centre of mass in the body frame, m.
    com_m: Vector3<f64>,
    /// Rotational inertia about the centre of mass, body axes, kg·m².
    i_com: Matrix3<f64>,
    /// Spatial inertia at the body origin (Featherstone ordering).
    spatial_inertia: Matrix6<f64>,
    friction: Friction,
}

impl Body {
    /// Rotation and translation of this body's frame relative to its parent at joint value q.
    #[inline]
    fn pose(&self, q: f64) -> (Matrix3<f64>, Vector3<f64>) {
        match self.kind {
            JointKind::Revolute => {
                let rot = Rotation3::from_axis_angle(&Unit::new_unchecked(self.axis), q);
                (self.r_tree * rot.matrix(), self.p_tree)
            }
            JointKind::Prismatic => (self.r_tree, self.p_tree + self.r_tree * self.axis * q),
        }
    }

    /// Motion subspace S (spatial).
    #[inline]
    fn motion_subspace(&self) -> Vector6<f64> {
        match self.kind {
            JointKind::Revolute => {
                Vector6::new(self.axis.x, self.axis.y, self.axis.z, 0.0, 0.0, 0.0)
            }
            JointKind::Prismatic => {
                Vector6::new(0.0, 0.0, 0.0, self.axis.x, self.axis.y, self.axis.z)
            }
        }
    }
}

/// Serial-chain robot model from a URDF.
#[derive(Debug, Clone)]
pub struct ChainModel {
    bodies: Vec<Body>,
    joint_names: Vec<String>,
    /// Body the tool is rigidly attached to (`None`: the base).
    tool_body: Option<usize>,
    /// Tool frame relative to that body's frame.
    tool_offset: Isometry3<f64>,
    tool_link: String,
    gravity_m_s2: Vector3<f64>,
    has_friction: bool,
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

fn finite3(what: &str, v: &[f64; 3]) -> Result<(), ModelError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(ModelError::InvalidParam {
            field: what.to_string(),
            reason: format!("must be finite, got {v:?}"),
        })
    }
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

impl ChainModel {
    /// Load a URDF file. `tool`: the tool link; `None` means the last link of the chain.
    pub fn from_urdf_file(path: &Path, tool: Option<&str>) -> Result<Self, ModelError> {
        let text = std::fs::read_to_string(path).map_err(|e| ModelError::UrdfParse {
            path: path.display().to_string(),
            reason: e.to_string(),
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
        use std::collections::HashMap;
        let structure = |s: String| ModelError::UrdfStructure(s);

        let mut links: HashMap<&str, &urdf_rs::Link> = HashMap::new();
        for l in &robot.links {
            if links.insert(l.name.as_str(), l).is_some() {
                return Err(structure(format!("link {} is defined twice", l.name)));
            }
        }
        if links.is_empty() {
            return Err(structure("the URDF has no links".to_string()));
        }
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
        let roots: Vec<&str> = robot
            .links
            .iter()
            .map(|l| l.name.as_str())
            .filter(|n| !parent_of.contains_key(n))
            .collect();
        let root = match roots.as_slice() {
            [r] => *r,
            [] => {
                return Err(structure(
                    "no root link: the joints form a loop".to_string(),
                ));
            }
            many => {
                return Err(structure(format!(
                    "several root links ({}): the URDF is not one connected chain",
                    many.join(", ")
                )));
            }
        };

        let mut bodies: Vec<Body> = Vec::new();
        let mut joint_names = Vec::new();
        let mut accums: Vec<Accum> = Vec::new();
        // Per link in chain order: (owning body, pose of the link frame in that body's frame).
        let mut link_frames: Vec<(String, Option<usize>, Isometry3<f64>)> = Vec::new();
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
            match accums.last_mut() {
                Some(a) => a.add(link, &t_acc)?,
                None => base_acc.add(link, &t_acc)?,
            }
            link_frames.push((cur.to_string(), bodies.len().checked_sub(1), t_acc));
            let Some(j) = child_of.get(cur) else { break };
            let what = format!("joint {}", j.name);
            if j.mimic.is_some() {
                return Err(structure(format!("{what}: mimic joints are not supported")));
            }
            let origin = pose_to_iso(&what, &j.origin)?;
            let kind = match j.joint_type {
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                    Some(JointKind::Revolute)
                }
                urdf_rs::JointType::Prismatic => Some(JointKind::Prismatic),
                urdf_rs::JointType::Fixed => None,
                ref other => {
                    return Err(structure(format!(
                        "{what}: joint type {other:?} is not supported (revolute, continuous, prismatic, fixed)"
                    )));
                }
            };
            match kind {
                None => t_acc *= origin,
                Some(kind) => {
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
                    let t_tree = t_acc * origin;
                    bodies.push(Body {
                        kind,
                        axis: axis / norm,
                        r_tree: *t_tree.rotation.to_rotation_matrix().matrix(),
                        p_tree: t_tree.translation.vector,
                        mass_kg: 0.0,
                        com_m: Vector3::zeros(),
                        i_com: Matrix3::zeros(),
                        spatial_inertia: Matrix6::zeros(),
                        friction,
                    });
                    joint_names.push(j.name.clone());
                    accums.push(Accum::zero());
                    t_acc = Isometry3::identity();
                    if bodies.len() > MAX_JOINTS {
                        return Err(ModelError::TooManyJoints(bodies.len()));
                    }
                }
            }
            cur = j.child.link.as_str();
        }
        if visited != robot.links.len() {
            let on_chain: std::collections::HashSet<&str> =
                link_frames.iter().map(|(n, _, _)| n.as_str()).collect();
            let off: Vec<&str> = robot
                .links
                .iter()
                .map(|l| l.name.as_str())
                .filter(|n| !on_chain.contains(n))
                .collect();
            return Err(structure(format!(
                "links not connected to the root {root} (joint loop?): {}",
                off.join(", ")
            )));
        }
        if bodies.is_empty() {
            return Err(structure("the chain has no moving joints".to_string()));
        }
        for (b, a) in bodies.iter_mut().zip(&accums) {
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
        let (tool_link, tool_body, tool_offset) = match tool {
            None => link_frames
                .last()
                .cloned()
                .ok_or_else(|| structure("empty chain".to_string()))?,
            Some(name) => link_frames
                .iter()
                .find(|(n, _, _)| n == name)
                .cloned()
                .ok_or_else(|| structure(format!("tool link {name} is not a link of the chain")))?,
        };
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

    /// Replace the gravity vector (base frame, m/s²; default (0, 0, −9.81)).
    pub fn with_gravity(mut self, g_m_s2: Vector3<f64>) -> Result<Self, ModelError> {
        finite3("gravity_m_s2", &[g_m_s2.x, g_m_s2.y, g_m_s2.z])?;
        self.gravity_m_s2 = g_m_s2;
        Ok(self)
    }

    /// The tool link's name.
    pub fn tool_link(&self) -> &str {
        &self.tool_link
    }

    /// Kind of each moving joint.
    pub fn joint_kind(&self, i: usize) -> Option<JointKind> {
        self.bodies.get(i).map(|b| b.kind)
    }

    /// Total mass of the moving bodies in kg.
    pub fn moving_mass_kg(&self) -> f64 {
        self.bodies.iter().map(|b| b.mass_kg).sum()
    }

    fn check_q(&self, what: &'static str, s: &[f64]) -> Result<(), ModelError> {
        check_len(what, self.bodies.len(), s.len())
    }

    /// Recursive Newton–Euler: joint forces for (q, q̇, q̈) under gravity `grav` (no friction).
    /// Sizes are checked by the callers.
    fn rnea(&self, q: &[f64], qd: &[f64], qdd: &[f64], grav: &Vector3<f64>, tau: &mut [f64]) {
        let n = self.bodies.len();
        let mut rot = [Matrix3::<f64>::identity(); MAX_JOINTS];
        let mut pos = [Vector3::<f64>::zeros(); MAX_JOINTS];
        let mut force = [Vector3::<f64>::zeros(); MAX_JOINTS];
        let mut moment = [Vector3::<f64>::zeros(); MAX_JOINTS];
        // Gravity enters as an upward acceleration of the base.
        let mut w = Vector3::zeros();
        let mut wd = Vector3::zeros();
        let mut a = -grav;
        for (i, b) in self.bodies.iter().enumerate() {
            let (r, p) = b.pose(q[i]);
            let rt = r.transpose();
            let a_origin = a + wd.cross(&p) + w.cross(&w.cross(&p));
            let w_in = rt * w;
            let wd_in = rt * wd;
            a = rt * a_origin;
            let s_qd = b.axis * qd[i];
            match b.kind {
                JointKind::Revolute => {
                    w = w_in + s_qd;
                    wd = wd_in + b.axis * qdd[i] + w_in.cross(&s_qd);
                }
                JointKind::Prismatic => {
                    w = w_in;
                    wd = wd_in;
                    a += b.axis * qdd[i] + w.cross(&s_qd) * 2.0;
                }
            }
            let c = b.com_m;
            let a_com = a + wd.cross(&c) + w.cross(&w.cross(&c));
            let f = a_com * b.mass_kg;
            let iw = b.i_com * w;
            moment[i] = b.i_com * wd + w.cross(&iw) + c.cross(&f);
            force[i] = f;
            rot[i] = r;
            pos[i] = p;
        }
        let mut f_next = Vector3::zeros();
        let mut n_next = Vector3::zeros();
        for i in (0..n).rev() {
            let (fi, ni) = if i + 1 < n {
                let fr = rot[i + 1] * f_next;
                (
                    force[i] + fr,
                    moment[i] + rot[i + 1] * n_next + pos[i + 1].cross(&fr),
                )
            } else {
                (force[i], moment[i])
            };
            let b = &self.bodies[i];
            tau[i] = match b.kind {
                JointKind::Revolute => ni.dot(&b.axis),
                JointKind::Prismatic => fi.dot(&b.axis),
            };
            f_next = fi;
            n_next = ni;
        }
    }

    /// CRBA into a row-major n x n stack buffer.
    fn crba(&self, q: &[f64], h: &mut [f64; MAX_JOINTS * MAX_JOINTS]) {
        let n = self.bodies.len();
        let mut xf = [Matrix6::<f64>::zeros(); MAX_JOINTS];
        let mut ic = [Matrix6::<f64>::zeros(); MAX_JOINTS];
        for (i, b) in self.bodies.iter().enumerate() {
            let (r, p) = b.pose(q[i]);
            // Motion transform parent -> i: [[E, 0], [-E p×, E]], E = Rᵀ.
            let e = r.transpose();
            let mut x = Matrix6::zeros();
            x.fixed_view_mut::<3, 3>(0, 0).copy_from(&e);
            x.fixed_view_mut::<3, 3>(3, 3).copy_from(&e);
            x.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-e * skew(&p)));
            xf[i] = x;
            ic[i] = b.spatial_inertia;
        }
        for i in (0..n).rev() {
            if i > 0 {
                let add = xf[i].transpose() * ic[i] * xf[i];
                ic[i - 1] += add;
            }
            let si = self.bodies[i].motion_subspace();
            let mut f = ic[i] * si;
            h[i * n + i] = si.dot(&f);
            let mut j = i;
            while j > 0 {
                f = xf[j].transpose() * f;
                j -= 1;
                let v = f.dot(&self.bodies[j].motion_subspace());
                h[i * n + j] = v;
                h[j * n + i] = v;
            }
        }
    }

    fn friction_into(&self, qd: &[f64], out: &mut [f64]) {
        for (i, b) in self.bodies.iter().enumerate() {
            out[i] = if self.has_friction {
                b.friction.torque_nm(qd[i])
            } else {
                0.0
            };
        }
    }

    /// World pose of each body frame, written to `frames[..dof]`; returns the tool pose.
    fn frames(
        &self,
        q: &[f64],
        frames: &mut [(Matrix3<f64>, Vector3<f64>); MAX_JOINTS],
    ) -> Isometry3<f64> {
        let mut r_w = Matrix3::identity();
        let mut p_w = Vector3::zeros();
        for (i, b) in self.bodies.iter().enumerate() {
            let (r, p) = b.pose(q[i]);
            p_w += r_w * p;
            r_w *= r;
            frames[i] = (r_w, p_w);
        }
        let body = match self.tool_body {
            Some(k) => {
                let (r, p) = frames[k];
                Isometry3::from_parts(
                    Translation3::from(p),
                    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
                )
            }
            None => Isometry3::identity(),
        };
        body * self.tool_offset
    }
}

impl RobotModel for ChainModel {
    fn dof(&self) -> usize {
        self.bodies.len()
    }

    fn joint_names(&self) -> &[String] {
        &self.joint_names
    }

    fn forward_kinematics(&self, q: &[f64]) -> Result<Isometry3<f64>, ModelError> {
        self.check_q("q", q)?;
        let mut frames = [(Matrix3::identity(), Vector3::zeros()); MAX_JOINTS];
        Ok(self.frames(q, &mut frames))
    }

    fn jacobian(&self, q: &[f64], jac: &mut Matrix6xX<f64>) -> Result<(), ModelError> {
        self.check_q("q", q)?;
        check_len("jacobian columns", self.bodies.len(), jac.ncols())?;
        let mut frames = [(Matrix3::identity(), Vector3::zeros()); MAX_JOINTS];
        let tool = self.frames(q, &mut frames);
        let pt = tool.translation.vector;
        jac.fill(0.0);
        let last = match self.tool_body {
            Some(k) => k + 1,
            None => 0,
        };
        for (i, b) in self.bodies.iter().enumerate().take(last) {
            let (r, p) = frames[i];
            let z = r * b.axis;
            let (lin, ang) = match b.kind {
                JointKind::Revolute => (z.cross(&(pt - p)), z),
                JointKind::Prismatic => (z, Vector3::zeros()),
            };
            for k in 0..3 {
                jac[(k, i)] = lin[k];
                jac[(k + 3, i)] = ang[k];
            }
        }
        Ok(())
    }

    fn mass_matrix(&self, q: &[f64], b: &mut DMatrix<f64>) -> Result<(), ModelError> {
        self.check_q("q", q)?;
        let n = self.bodies.len();
        check_len("mass matrix rows", n, b.nrows())?;
        check_len("mass matrix columns", n, b.ncols())?;
        let mut h = [0.0; MAX_JOINTS * MAX_JOINTS];
        self.crba(q, &mut h);
        for r in 0..n {
            for c in 0..n {
                b[(r, c)] = h[r * n + c];
            }
        }
        Ok(())
    }

    fn coriolis(&self, q: &[f64], qd: &[f64], out: &mut [f64]) -> Result<(), ModelError> {
        self.check_q("q", q)?;
        self.check_q("qd", qd)?;
        self.check_q("out", out)?;
        let zeros = [0.0; MAX_JOINTS];
        self.rnea(q, qd, &zeros[..q.len()], &Vector3::zeros(), out);
        Ok(())
    }

    fn gravity(&self, q: &[f64], out: &mut [f64]) -> Result<(), ModelError> {
        self.check_q("q", q)?;
        self.check_q("out", out)?;
        let zeros = [0.0; MAX_JOINTS];
        let z = &zeros[..q.len()];
        self.rnea(q, z, z, &self.gravity_m_s2, out);
        Ok(())
    }

    fn friction(&self, qd: &[f64], out: &mut [f64]) -> Result<(), ModelError> {
        self.check_q("qd", qd)?;
        self.check_q("out", out)?;
        self.friction_into(qd, out);
        Ok(())
    }

    fn inverse_dynamics(
        &self,
        q: &[f64],
        qd: &[f64],
        qdd: &[f64],
        tau: &mut [f64],
    ) -> Result<(), ModelError> {
        self.check_q("q", q)?;
        self.check_q("qd", qd)?;
        self.check_q("qdd", qdd)?;
        self.check_q("tau", tau)?;
        self.rnea(q, qd, qdd, &self.gravity_m_s2, tau);
        if self.has_friction {
            for (i, b) in self.bodies.iter().enumerate() {
                tau[i] += b.friction.torque_nm(qd[i]);
            }
        }
        Ok(())
    }

    fn forward_dynamics(
        &self,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        qdd: &mut [f64],
    ) -> Result<(), ModelError> {
        self.check_q("q", q)?;
        self.check_q("qd", qd)?;
        self.check_q("tau", tau)?;
        self.check_q("qdd", qdd)?;
        let n = self.bodies.len();
        let zeros = [0.0; MAX_JOINTS];
        // n(q, q̇) = C q̇ + g (+ friction), then q̈ = B⁻¹ (τ − n) (book 10.9).
        self.rnea(q, qd, &zeros[..n], &self.gravity_m_s2, qdd);
        let mut fr = [0.0; MAX_JOINTS];
        self.friction_into(qd, &mut fr[..n]);
        for i in 0..n {
            qdd[i] = tau[i] - qdd[i] - fr[i];
        }
        let mut h = [0.0; MAX_JOINTS * MAX_JOINTS];
        self.crba(q, &mut h);
        cholesky_solve_in_place(&mut h[..n * n], n, qdd)
    }

    /// Link k is the frame of moving body k (at its joint); fixed links are merged into it.
    fn link_pose(&self, q: &[f64], link: usize) -> Result<Isometry3<f64>, ModelError> {
        self.check_q("q", q)?;
        if link == 0 {
            return Ok(Isometry3::identity());
        }
        if link > self.bodies.len() {
            return Err(ModelError::Dimension {
                what: "link",
                expected: self.bodies.len(),
                got: link,
            });
        }
        let mut frames = [(Matrix3::identity(), Vector3::zeros()); MAX_JOINTS];
        self.frames(q, &mut frames);
        let (r, p) = frames[link - 1];
        Ok(Isometry3::from_parts(
            Translation3::from(p),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{TwoLinkArm, TwoLinkParams};

    fn fixture(name: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/urdf")
            .join(name)
    }

    fn two_link_pair() -> (ChainModel, TwoLinkArm) {
        let chain = ChainModel::from_urdf_file(&fixture("two_link.urdf"), None)
            .expect("fixture")
            .with_gravity(Vector3::new(0.0, -9.81, 0.0))
            .expect("finite");
        // The fixture: l1 = 1.0, l2 = 0.8, m1 = 2.0, m2 = 1.5, com at mid-segment,
        // izz 0.05 / 0.03 about the com.
        let mut p = TwoLinkParams::book(1.0, 0.8, 2.0, 1.5, 9.81);
        p.i1_kg_m2 = 0.05;
        p.i2_kg_m2 = 0.03;
        (chain, TwoLinkArm::new(p).expect("valid"))
    }

    #[test]
    fn link_poses_match_the_two_link_arm() {
        let (chain, arm) = two_link_pair();
        let q = [0.4, -1.1];
        for link in 0..=2 {
            let a = chain.link_pose(&q, link).expect("chain");
            let b = arm.link_pose(&q, link).expect("arm");
            assert!(
                (a.translation.vector - b.translation.vector).norm() < 1e-9,
                "{link}"
            );
            assert!(a.rotation.angle_to(&b.rotation) < 1e-9, "{link}");
        }
        assert!(chain.link_pose(&q, 3).is_err());
    }

    #[test]
    fn chain_matches_two_link_closed_form() {
        let (chain, arm) = two_link_pair();
        assert_eq!(chain.dof(), 2);
        assert_eq!(chain.tool_link(), "tool");
        let states = [
            ([0.0, 0.0], [0.0, 0.0], [0.0, 0.0]),
            (
                [0.5235987755982988, 1.0471975511965976],
                [1.0, 2.0],
                [0.5, -1.0],
            ),
            ([-1.2, 2.3], [-0.7, 3.1], [4.0, 0.2]),
            ([2.9, -0.4], [5.0, -5.0], [-3.0, 1.0]),
        ];
        for (q, qd, qdd) in states {
            let mut a = [0.0; 2];
            let mut b = [0.0; 2];
            for (which, f) in [("tau", 0), ("gravity", 1), ("coriolis", 2)] {
                match f {
                    0 => {
                        chain.inverse_dynamics(&q, &qd, &qdd, &mut a).expect("ok");
                        arm.inverse_dynamics(&q, &qd, &qdd, &mut b).expect("ok");
                    }
                    1 => {
                        chain.gravity(&q, &mut a).expect("ok");
                        arm.gravity(&q, &mut b).expect("ok");
                    }
                    _ => {
                        chain.coriolis(&q, &qd, &mut a).expect("ok");
                        arm.coriolis(&q, &qd, &mut b).expect("ok");
                    }
                }
                for k in 0..2 {
                    assert!(
                        (a[k] - b[k]).abs() < 1e-9,
                        "{which}[{k}] at {q:?}: {} vs {}",
                        a[k],
                        b[k]
                    );
                }
            }
            let mut bc = DMatrix::zeros(2, 2);
            let mut ba = DMatrix::zeros(2, 2);
            chain.mass_matrix(&q, &mut bc).expect("ok");
            arm.mass_matrix(&q, &mut ba).expect("ok");
            assert!((bc - ba).abs().max() < 1e-9);
            let tc = chain.forward_kinematics(&q).expect("ok");
            let ta = arm.forward_kinematics(&q).expect("ok");
            assert!((tc.to_homogeneous() - ta.to_homogeneous()).abs().max() < 1e-9);
            let mut jc = Matrix6xX::zeros(2);
            let mut ja = Matrix6xX::zeros(2);
            chain.jacobian(&q, &mut jc).expect("ok");
            arm.jacobian(&q, &mut ja).expect("ok");
            assert!((jc - ja).abs().max() < 1e-9);
            let tau = [3.0, -1.0];
            chain.forward_dynamics(&q, &qd, &tau, &mut a).expect("ok");
            arm.forward_dynamics(&q, &qd, &tau, &mut b).expect("ok");
            assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
        }
    }

    #[test]
    fn crba_matches_columnwise_rnea_on_arm6() {
        let m = ChainModel::from_urdf_file(&fixture("arm6.urdf"), None).expect("fixture");
        let n = m.dof();
        assert_eq!(n, 6);
        let q = [0.3, -1.1, 0.7, 2.0, -0.4, 1.3];
        let mut b = DMatrix::zeros(n, n);
        m.mass_matrix(&q, &mut b).expect("ok");
        let z = [0.0; 6];
        for j in 0..n {
            let mut e = [0.0; 6];
            e[j] = 1.0;
            let mut col = [0.0; 6];
            m.rnea(&q, &z, &e, &Vector3::zeros(), &mut col);
            for i in 0..n {
                assert!((b[(i, j)] - col[i]).abs() < 1e-12, "B[{i},{j}]");
            }
        }
    }

    #[test]
    fn jacobian_matches_finite_difference_arm6() {
        let m = ChainModel::from_urdf_file(&fixture("arm6.urdf"), None).expect("fixture");
        let q = [0.3, -1.1, 0.7, 2.0, -0.4, 1.3];
        let mut j = Matrix6xX::zeros(6);
        m.jacobian(&q, &mut j).expect("ok");
        let h = 1e-6;
        let t0 = m.forward_kinematics(&q).expect("ok");
        for k in 0..6 {
            let mut qp = q;
            qp[k] += h;
            let t1 = m.forward_kinematics(&qp).expect("ok");
            let dp = (t1.translation.vector - t0.translation.vector) / h;
            let dr = (t1.rotation * t0.rotation.inverse()).scaled_axis() / h;
            for r in 0..3 {
                assert!((dp[r] - j[(r, k)]).abs() < 1e-5);
                assert!((dr[r] - j[(r + 3, k)]).abs() < 1e-5);
            }
        }
    }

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

    #[test]
    fn massless_chain_forward_dynamics_is_an_error_not_a_panic() {
        let xml = r#"<robot name="m"><link name="a"/><link name="b"/><link name="c"/>
          <joint name="j1" type="revolute"><axis xyz="0 0 1"/><parent link="a"/><child link="b"/></joint>
          <joint name="j2" type="revolute"><origin xyz="1 0 0"/><axis xyz="0 0 1"/><parent link="b"/><child link="c"/></joint></robot>"#;
        let m = ChainModel::from_urdf_str(xml, None).expect("valid");
        let mut qdd = [0.0; 2];
        assert!(matches!(
            m.forward_dynamics(&[0.1, 0.2], &[0.0, 0.0], &[1.0, 1.0], &mut qdd),
            Err(ModelError::SingularMassMatrix(_))
        ));
        assert!(matches!(
            m.forward_dynamics(&[0.1], &[0.0, 0.0], &[1.0, 1.0], &mut qdd),
            Err(ModelError::Dimension { what: "q", .. })
        ));
        assert!(m.forward_kinematics(&[f64::NAN, 0.0]).is_ok());
    }

    #[test]
    fn prismatic_and_friction_consistent() {
        // A revolute + prismatic chain with masses and friction: forward(inverse) is identity.
        let xml = r#"<robot name="rp">
          <link name="base"/>
          <link name="l1"><inertial><origin xyz="0.2 0 0" rpy="0.1 0.2 0.3"/><mass value="2"/>
            <inertia ixx="0.02" ixy="0.001" ixz="0" iyy="0.03" iyz="0" izz="0.04"/></inertial></link>
          <link name="l2"><inertial><origin xyz="0 0.1 0.05"/><mass value="1"/>
            <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
          <link name="tip"/>
          <joint name="j1" type="continuous"><axis xyz="0 0 1"/><parent link="base"/><child link="l1"/>
            <dynamics damping="0.2" friction="0.1"/></joint>
          <joint name="j2" type="prismatic"><origin xyz="0.4 0 0" rpy="0 1.5707963 0"/><axis xyz="0 0 1"/>
            <parent link="l1"/><child link="l2"/></joint>
          <joint name="tipj" type="fixed"><origin xyz="0 0 0.3"/><parent link="l2"/><child link="tip"/></joint>
        </robot>"#;
        let m = ChainModel::from_urdf_str(xml, None).expect("valid");
        assert_eq!(m.joint_kind(1), Some(JointKind::Prismatic));
        let (q, qd, qdd) = ([0.4, 0.12], [1.5, -0.3], [0.7, 2.0]);
        let mut tau = [0.0; 2];
        m.inverse_dynamics(&q, &qd, &qdd, &mut tau).expect("ok");
        let mut back = [0.0; 2];
        m.forward_dynamics(&q, &qd, &tau, &mut back).expect("ok");
        assert!((back[0] - qdd[0]).abs() < 1e-10 && (back[1] - qdd[1]).abs() < 1e-10);
        let mut j = Matrix6xX::zeros(2);
        m.jacobian(&q, &mut j).expect("ok");
        // Prismatic column: pure linear velocity.
        assert!(j[(3, 1)].abs() + j[(4, 1)].abs() + j[(5, 1)].abs() < 1e-12);
    }
}
