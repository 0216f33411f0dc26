//! A serial chain of rigid bodies: its kinematics and dynamics (the chain is built from a URDF
//! in `model/urdf/`).
//!
//! * Joints: revolute, continuous (= revolute without limits), prismatic, fixed. Fixed joints
//!   are merged into the moving body they hang from (their links' inertias are added to it);
//!   links before the first moving joint belong to the (immobile) base.
//! * Kinematics: joint frame i is `origin_i` (rpy/xyz, URDF convention R = Rz(y) Ry(p) Rx(r))
//!   followed by the joint motion about/along the unit `axis` (given in the joint frame).
//! * Dynamics: recursive Newton–Euler (RNEA) for τ(q, q̇, q̈), g(q) and C(q, q̇) q̇; the
//!   composite-rigid-body algorithm (CRBA, spatial 6-vectors, Featherstone ordering
//!   [angular; linear]) for B(q). Both correspond to the book's τ = B q̈ + C q̇ + g (5.56).
//! * Armature: each joint's reflected rotor inertia (I_rotor N²) adds to the diagonal of B(q),
//!   so to τ as armature · q̈, as Pinocchio's `model.armature` does.
//!
//! No method of the [`RobotModel`] implementation allocates: scratch space is stack arrays of
//! [`MAX_JOINTS`] entries.

use nalgebra::{
    DMatrix, Isometry3, Matrix3, Matrix6xX, Rotation3, Translation3, UnitQuaternion, Vector3,
};

use super::{
    Friction, LockedJoint, ModelError, RobotModel, check_len, check_nonneg, cholesky_solve_in_place,
};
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
pub(super) struct Body {
    pub(super) kind: JointKind,
    /// Unit joint axis in the joint frame.
    pub(super) axis: Vector3<f64>,
    /// Rotation of the joint frame at q = 0 relative to the parent body frame.
    pub(super) r_tree: Matrix3<f64>,
    /// Origin of the joint frame in the parent body frame, m.
    pub(super) p_tree: Vector3<f64>,
    pub(super) mass_kg: f64,
    /// Centre of mass in the body frame, m.
    pub(super) com_m: Vector3<f64>,
    /// Rotational inertia about the centre of mass, body axes, kg·m².
    pub(super) i_com: Matrix3<f64>,
    /// `r_tree` K and `r_tree` K², K = [axis]×: with them the joint rotation is Rodrigues'
    /// formula without a matrix product, `r_tree` Rot(axis, q) = `r_tree` + sin q `r_k` +
    /// (1 − cos q) `r_k2` (computed once by [`Body::joint_constants`]).
    pub(super) r_k: Matrix3<f64>,
    pub(super) r_k2: Matrix3<f64>,
    /// The joint axis in the parent body frame, `r_tree` axis.
    pub(super) axis_parent: Vector3<f64>,
    pub(super) friction: Friction,
    /// Armature (reflected rotor inertia) of the joint, kg·m² (kg for prismatic joints).
    pub(super) armature_kg_m2: f64,
}

impl Body {
    /// Rotation and translation of this body's frame relative to its parent at joint value q.
    #[inline]
    fn pose(&self, q: f64) -> (Matrix3<f64>, Vector3<f64>) {
        match self.kind {
            JointKind::Revolute => {
                let (s, c) = q.sin_cos();
                (
                    self.r_tree + self.r_k * s + self.r_k2 * (1.0 - c),
                    self.p_tree,
                )
            }
            JointKind::Prismatic => (self.r_tree, self.p_tree + self.axis_parent * q),
        }
    }

    /// Set the constants [`Body::pose`] uses from `r_tree` and the unit `axis`.
    pub(super) fn joint_constants(&mut self) {
        let k = skew(&self.axis);
        self.r_k = self.r_tree * k;
        self.r_k2 = self.r_k * k;
        self.axis_parent = self.r_tree * self.axis;
    }
}

/// Serial-chain robot model from a URDF.
#[derive(Debug, Clone)]
pub struct ChainModel {
    pub(super) bodies: Vec<Body>,
    pub(super) joint_names: Vec<String>,
    /// Body the tool is rigidly attached to (`None`: the base).
    pub(super) tool_body: Option<usize>,
    /// Tool frame relative to that body's frame.
    pub(super) tool_offset: Isometry3<f64>,
    pub(super) tool_link: String,
    pub(super) gravity_m_s2: Vector3<f64>,
    pub(super) has_friction: bool,
    /// Side-branch joints the loader locked.
    pub(super) locked: Vec<LockedJoint>,
}

pub(super) fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

pub(super) fn finite3(what: &str, v: &[f64; 3]) -> Result<(), ModelError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(ModelError::InvalidParam {
            field: what.to_string(),
            reason: format!("must be finite, got {v:?}"),
        })
    }
}

impl ChainModel {
    /// Replace the gravity vector (base frame, m/s²; default (0, 0, −9.81)).
    pub fn with_gravity(mut self, g_m_s2: Vector3<f64>) -> Result<Self, ModelError> {
        finite3("gravity_m_s2", &[g_m_s2.x, g_m_s2.y, g_m_s2.z])?;
        self.gravity_m_s2 = g_m_s2;
        Ok(self)
    }

    /// Set each joint's armature (reflected rotor inertia I_rotor N², kg·m²), in joint order;
    /// it adds to the diagonal of B(q). Refuses a wrong length and negative or non-finite
    /// values, naming `field`.
    pub fn with_armature(mut self, armature: &[f64], field: &str) -> Result<Self, ModelError> {
        if armature.len() != self.bodies.len() {
            return Err(ModelError::InvalidParam {
                field: field.to_string(),
                reason: format!(
                    "expected {} values (one per model joint: {}), got {}",
                    self.bodies.len(),
                    self.joint_names.join(", "),
                    armature.len()
                ),
            });
        }
        for (i, (b, a)) in self.bodies.iter_mut().zip(armature).enumerate() {
            check_nonneg(&format!("{field}[{i}]"), *a)?;
            b.armature_kg_m2 = *a;
        }
        Ok(self)
    }

    /// Each joint's armature, kg·m², in joint order.
    pub fn armature(&self) -> impl Iterator<Item = f64> + '_ {
        self.bodies.iter().map(|b| b.armature_kg_m2)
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

    /// Recursive Newton–Euler: joint forces for (q, q̇, q̈) under gravity `grav`, armature
    /// included (no friction).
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
            } + b.armature_kg_m2 * qdd[i];
            f_next = fi;
            n_next = ni;
        }
    }

    /// B(q) of the book's (5.56) by Featherstone's composite-rigid-body algorithm, into
    /// `h[..n * n]`, row-major (B is symmetric, so column-major too).
    ///
    /// Every spatial quantity is in the base frame, about its origin ([angular; linear]): the
    /// joint motion vectors s_i (revolute: (z_i, p_i × z_i); prismatic: (0, z_i)), and each
    /// composite inertia I^c_j, the sum of the inertias of bodies j..n, kept as mass m, first
    /// moment h = m c and rotational inertia Ī about the origin, so that adding inertias is
    /// adding numbers and I^c_j s = (Ī ω + h × v, m v − h × ω). Then B_ij = s_iᵀ I^c_j s_j for
    /// i ≤ j: one 6-vector I^c_j s_j per joint and a dot product per entry, no 6x6 products.
    fn crba(&self, q: &[f64], h: &mut [f64]) {
        let n = self.bodies.len();
        let mut ang = [Vector3::<f64>::zeros(); MAX_JOINTS];
        let mut lin = [Vector3::<f64>::zeros(); MAX_JOINTS];
        let mut first = [Vector3::<f64>::zeros(); MAX_JOINTS];
        let mut rot_in = [Matrix3::<f64>::zeros(); MAX_JOINTS];
        let mut r_w = Matrix3::identity();
        let mut p_w = Vector3::zeros();
        for (i, b) in self.bodies.iter().enumerate() {
            let z = r_w * b.axis_parent;
            let (r, p) = b.pose(q[i]);
            p_w += r_w * p;
            r_w *= r;
            (ang[i], lin[i]) = match b.kind {
                JointKind::Revolute => (z, p_w.cross(&z)),
                JointKind::Prismatic => (Vector3::zeros(), z),
            };
            // The body's inertia about the base origin: parallel axes from its centre of mass.
            let c = r_w * b.com_m + p_w;
            let m = b.mass_kg;
            let about_com = r_w * b.i_com * r_w.transpose();
            rot_in[i] = about_com
                + (Matrix3::from_diagonal_element(c.norm_squared()) - c * c.transpose()) * m;
            first[i] = c * m;
        }
        let mut m_c = 0.0;
        let mut h_c = Vector3::zeros();
        let mut i_c = Matrix3::zeros();
        for j in (0..n).rev() {
            m_c += self.bodies[j].mass_kg;
            h_c += first[j];
            i_c += rot_in[j];
            let (w, v) = (ang[j], lin[j]);
            let f_ang = i_c * w + h_c.cross(&v);
            let f_lin = v * m_c - h_c.cross(&w);
            for i in 0..j {
                let b_ij = ang[i].dot(&f_ang) + lin[i].dot(&f_lin);
                h[i * n + j] = b_ij;
                h[j * n + i] = b_ij;
            }
            h[j * n + j] = w.dot(&f_ang) + v.dot(&f_lin) + self.bodies[j].armature_kg_m2;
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
    fn gravity_vector(&self) -> Option<Vector3<f64>> {
        Some(self.gravity_m_s2)
    }

    fn with_gravity_vector(
        &self,
        g_m_s2: Vector3<f64>,
    ) -> Result<std::sync::Arc<dyn RobotModel>, ModelError> {
        Ok(std::sync::Arc::new(self.clone().with_gravity(g_m_s2)?))
    }

    fn dof(&self) -> usize {
        self.bodies.len()
    }

    fn joint_names(&self) -> &[String] {
        &self.joint_names
    }

    fn locked(&self) -> &[LockedJoint] {
        &self.locked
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
        // B is symmetric: the row-major result is the column-major storage as well.
        self.crba(q, b.as_mut_slice());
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
    use std::path::Path;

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
        // The rigid-body τ leaves friction out; the physical robot needs τ + friction.
        let mut fr = [0.0; 2];
        m.friction(&qd, &mut fr).expect("ok");
        assert!((fr[0] - (0.2 * 1.5 + 0.1 * (1.5f64 / 0.01).tanh())).abs() < 1e-12);
        assert_eq!(fr[1], 0.0);
        tau[0] += fr[0];
        let mut back = [0.0; 2];
        m.forward_dynamics(&q, &qd, &tau, &mut back).expect("ok");
        assert!((back[0] - qdd[0]).abs() < 1e-10 && (back[1] - qdd[1]).abs() < 1e-10);
        let mut j = Matrix6xX::zeros(2);
        m.jacobian(&q, &mut j).expect("ok");
        // Prismatic column: pure linear velocity.
        assert!(j[(3, 1)].abs() + j[(4, 1)].abs() + j[(5, 1)].abs() < 1e-12);
    }
}
