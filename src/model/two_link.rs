//! The book's planar two-segment arm (Mihelj et al., ch. 5), in closed form.
//!
//! Conventions (book §5.1, §5.4): the arm moves in the **vertical x-y plane**, gravity acts along
//! **−y**, θ1 is measured from the x axis, θ2 relative to segment 1, torques are positive
//! counter-clockwise (about +z).
//!
//! The book uses point masses at the segment mid-points. This model generalises that to a
//! centre of mass at distance `r1_m`/`r2_m` along each segment and a rotational inertia
//! `i1_kg_m2`/`i2_kg_m2` about it (about z); with `r = l/2` and zero inertia it reduces to the
//! book's (5.48), (5.52) and (5.58)–(5.60) exactly (see the tests).

use nalgebra::{
    DMatrix, Isometry3, Matrix2, Matrix6xX, Translation3, UnitQuaternion, Vector2, Vector3,
};
use serde::Deserialize;

use super::{
    Friction, ModelError, RobotModel, armature_from_keys, check_finite, check_len, check_nonneg,
    check_positive,
};

/// Parameters of the two-link arm (all SI). Deserialized from a config's `[model]` table.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TwoLinkParams {
    /// Length of segment 1 in m (joint 1 to joint 2).
    pub l1_m: f64,
    /// Length of segment 2 in m (joint 2 to the tool point).
    pub l2_m: f64,
    /// Mass of segment 1 in kg.
    pub m1_kg: f64,
    /// Mass of segment 2 in kg.
    pub m2_kg: f64,
    /// Distance of segment 1's centre of mass from joint 1, along the segment, in m
    /// (the book's r1 = l1/2).
    pub r1_m: f64,
    /// Distance of segment 2's centre of mass from joint 2, along the segment, in m.
    pub r2_m: f64,
    /// Rotational inertia of segment 1 about its centre of mass (z axis), kg·m²; book: 0.
    #[serde(default)]
    pub i1_kg_m2: f64,
    /// Rotational inertia of segment 2 about its centre of mass (z axis), kg·m²; book: 0.
    #[serde(default)]
    pub i2_kg_m2: f64,
    /// Gravitational acceleration magnitude in m/s², acting along −y; default 9.81.
    #[serde(default = "default_gravity")]
    pub gravity_m_s2: f64,
    /// Joint friction (joint 1, joint 2); default none.
    #[serde(default)]
    pub friction: [Friction; 2],
    /// Armature (reflected rotor inertia) of joints 1 and 2, kg·m²; added to B's diagonal.
    #[serde(default)]
    pub armature_kg_m2: Option<Vec<f64>>,
    /// Rotor inertia of joints 1 and 2, kg·m² (with `gear_ratio`: armature = I_rotor N²).
    #[serde(default)]
    pub rotor_inertia_kg_m2: Option<Vec<f64>>,
    /// Gear ratio N of joints 1 and 2 (with `rotor_inertia_kg_m2`).
    #[serde(default)]
    pub gear_ratio: Option<Vec<f64>>,
}

fn default_gravity() -> f64 {
    9.81
}

impl TwoLinkParams {
    /// The book's point-mass arm: masses at the segment mid-points, no rotational inertia.
    pub fn book(l1_m: f64, l2_m: f64, m1_kg: f64, m2_kg: f64, gravity_m_s2: f64) -> Self {
        Self {
            l1_m,
            l2_m,
            m1_kg,
            m2_kg,
            r1_m: l1_m / 2.0,
            r2_m: l2_m / 2.0,
            i1_kg_m2: 0.0,
            i2_kg_m2: 0.0,
            gravity_m_s2,
            friction: [Friction::default(); 2],
            armature_kg_m2: None,
            rotor_inertia_kg_m2: None,
            gear_ratio: None,
        }
    }

    /// Check every field; the error names the offending field.
    pub fn validate(&self) -> Result<(), ModelError> {
        check_positive("l1_m", self.l1_m)?;
        check_positive("l2_m", self.l2_m)?;
        check_positive("m1_kg", self.m1_kg)?;
        check_positive("m2_kg", self.m2_kg)?;
        check_finite("r1_m", self.r1_m)?;
        check_finite("r2_m", self.r2_m)?;
        check_nonneg("i1_kg_m2", self.i1_kg_m2)?;
        check_nonneg("i2_kg_m2", self.i2_kg_m2)?;
        check_finite("gravity_m_s2", self.gravity_m_s2)?;
        self.friction[0].validate("friction[0]")?;
        self.friction[1].validate("friction[1]")
    }
}

/// Both inverse-kinematics solutions (book §5.1, eqs. (5.12)–(5.13): elbow-up and elbow-down,
/// ±θ2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolutions {
    /// (θ1, θ2) in rad with θ2 ≥ 0.
    pub theta2_positive: [f64; 2],
    /// (θ1, θ2) in rad with θ2 ≤ 0.
    pub theta2_negative: [f64; 2],
}

/// Tolerance on |cos θ2| beyond 1 still accepted as the workspace boundary: the arccos
/// argument of eq. (5.12) is clamped to [−1, 1] only within it, else the point is unreachable.
const IK_COS_TOL: f64 = 1e-9;

/// The two-link arm with validated parameters.
#[derive(Debug, Clone)]
pub struct TwoLinkArm {
    p: TwoLinkParams,
    names: Vec<String>,
    has_friction: bool,
    /// Armature of joints 1 and 2, kg·m².
    armature: [f64; 2],
}

impl TwoLinkArm {
    /// Build from parameters; fails with the name of the first invalid field.
    pub fn new(p: TwoLinkParams) -> Result<Self, ModelError> {
        p.validate()?;
        let has_friction = p
            .friction
            .iter()
            .any(|f| f.viscous_nm_s_rad != 0.0 || f.coulomb_nm != 0.0);
        let names = vec!["joint1".to_string(), "joint2".to_string()];
        let armature = match armature_from_keys(
            p.armature_kg_m2.as_deref(),
            p.rotor_inertia_kg_m2.as_deref(),
            p.gear_ratio.as_deref(),
            &names,
        )? {
            Some(a) => [a[0], a[1]],
            None => [0.0; 2],
        };
        Ok(Self {
            p,
            names,
            has_friction,
            armature,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &TwoLinkParams {
        &self.p
    }

    /// End-point position (x, y) in m, eq. (5.4).
    pub fn fk(&self, q: [f64; 2]) -> [f64; 2] {
        let (l1, l2) = (self.p.l1_m, self.p.l2_m);
        let t12 = q[0] + q[1];
        [
            l1 * q[0].cos() + l2 * t12.cos(),
            l1 * q[0].sin() + l2 * t12.sin(),
        ]
    }

    /// Both inverse-kinematics solutions for the end point (x, y) in m, eqs. (5.12)–(5.13)
    /// with atan2. Outside the annulus |l1 − l2| ≤ r ≤ l1 + l2 it returns
    /// [`ModelError::Unreachable`]. At the degenerate origin (l1 = l2) θ1 is arbitrary and 0
    /// is returned for the angle of the target.
    pub fn ik(&self, x_m: f64, y_m: f64) -> Result<IkSolutions, ModelError> {
        let (l1, l2) = (self.p.l1_m, self.p.l2_m);
        let r2 = x_m * x_m + y_m * y_m;
        let c2 = (r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2);
        if !c2.is_finite() || c2.abs() > 1.0 + IK_COS_TOL {
            return Err(ModelError::Unreachable {
                x_m,
                y_m,
                r_m: r2.sqrt(),
                r_min_m: (l1 - l2).abs(),
                r_max_m: l1 + l2,
            });
        }
        let t2 = c2.clamp(-1.0, 1.0).acos();
        let base = y_m.atan2(x_m);
        let branch = |t2: f64| [base - (l2 * t2.sin()).atan2(l1 + l2 * t2.cos()), t2];
        Ok(IkSolutions {
            theta2_positive: branch(t2),
            theta2_negative: branch(-t2),
        })
    }

    /// Whether (x, y) in m is in the reachable workspace with unlimited joint ranges
    /// (book §5.3: the annulus |l1 − l2| ≤ r ≤ l1 + l2).
    pub fn in_workspace(&self, x_m: f64, y_m: f64) -> bool {
        let r = x_m.hypot(y_m);
        let (l1, l2) = (self.p.l1_m, self.p.l2_m);
        r.is_finite() && r >= (l1 - l2).abs() - 1e-12 && r <= l1 + l2 + 1e-12
    }

    /// Area in m² swept for θ1 over `dtheta1_deg` degrees and θ2 in
    /// [`theta2_min_rad`, `theta2_max_rad`], eqs. (5.29)–(5.30).
    pub fn workspace_area_m2(
        &self,
        dtheta1_deg: f64,
        theta2_min_rad: f64,
        theta2_max_rad: f64,
    ) -> f64 {
        let (l1, l2) = (self.p.l1_m, self.p.l2_m);
        let r1sq = l1 * l1 + l2 * l2 + 2.0 * l1 * l2 * theta2_min_rad.cos();
        let r2sq = l1 * l1 + l2 * l2 + 2.0 * l1 * l2 * theta2_max_rad.cos();
        dtheta1_deg * std::f64::consts::PI / 360.0 * (r1sq - r2sq)
    }

    /// The 2x2 Jacobian of the end point, eq. (5.9).
    pub fn jacobian2(&self, q: [f64; 2]) -> Matrix2<f64> {
        let (l1, l2) = (self.p.l1_m, self.p.l2_m);
        let (s1, c1) = q[0].sin_cos();
        let (s12, c12) = (q[0] + q[1]).sin_cos();
        Matrix2::new(-l1 * s1 - l2 * s12, -l2 * s12, l1 * c1 + l2 * c12, l2 * c12)
    }

    /// det J = l1 l2 sin θ2 (book §5.1, with eq. (5.15)).
    pub fn jacobian_det(&self, q: [f64; 2]) -> f64 {
        self.p.l1_m * self.p.l2_m * q[1].sin()
    }

    /// J⁻¹, eq. (5.15); refuses when |det J| < `min_abs_det` (singular at θ2 = 0, ±π).
    pub fn jacobian_inverse(
        &self,
        q: [f64; 2],
        min_abs_det: f64,
    ) -> Result<Matrix2<f64>, ModelError> {
        let det = self.jacobian_det(q);
        if !(det.abs() >= min_abs_det) || det == 0.0 {
            return Err(ModelError::SingularJacobian(det.abs()));
        }
        let j = self.jacobian2(q);
        Ok(Matrix2::new(j[(1, 1)], -j[(0, 1)], -j[(1, 0)], j[(0, 0)]) / det)
    }

    /// Joint torques (N·m) that balance an end-point force f = (Fx, Fy) in N: τ = Jᵀ f,
    /// eqs. (5.19)–(5.20).
    pub fn statics(&self, q: [f64; 2], f_n: [f64; 2]) -> [f64; 2] {
        let t = self.jacobian2(q).transpose() * Vector2::new(f_n[0], f_n[1]);
        [t[0], t[1]]
    }

    /// Inertia matrix B(q) in kg·m²; with the book's point masses this is eq. (5.58). The
    /// joints' armature adds to its diagonal.
    pub fn b_matrix(&self, q: [f64; 2]) -> Matrix2<f64> {
        let p = &self.p;
        let c2 = q[1].cos();
        let b22 = p.i2_kg_m2 + p.m2_kg * p.r2_m * p.r2_m;
        let b12 = b22 + p.m2_kg * p.l1_m * p.r2_m * c2;
        let b11 = p.i1_kg_m2
            + p.m1_kg * p.r1_m * p.r1_m
            + p.i2_kg_m2
            + p.m2_kg * (p.l1_m * p.l1_m + p.r2_m * p.r2_m + 2.0 * p.l1_m * p.r2_m * c2);
        let [a1, a2] = self.armature;
        Matrix2::new(b11 + a1, b12, b12, b22 + a2)
    }

    /// The book's Coriolis factorisation C(q, q̇), eq. (5.59) generalised with
    /// h = m2 l1 r2 sin θ2: C = [[−2h θ̇2, −h θ̇2], [h θ̇1, 0]]. Not the Christoffel form, so
    /// Ḃ − 2C is not skew-symmetric; C q̇ is correct, and that is what the tests check.
    pub fn c_matrix(&self, q: [f64; 2], qd: [f64; 2]) -> Matrix2<f64> {
        let h = self.p.m2_kg * self.p.l1_m * self.p.r2_m * q[1].sin();
        Matrix2::new(-2.0 * h * qd[1], -h * qd[1], h * qd[0], 0.0)
    }

    /// Gravity torques g(q) in N·m, eq. (5.60) generalised (gravity along −y).
    pub fn g_vector(&self, q: [f64; 2]) -> [f64; 2] {
        let p = &self.p;
        let g = p.gravity_m_s2;
        let c1 = q[0].cos();
        let c12 = (q[0] + q[1]).cos();
        let g2 = p.m2_kg * p.r2_m * g * c12;
        [(p.m1_kg * p.r1_m + p.m2_kg * p.l1_m) * g * c1 + g2, g2]
    }

    /// τ from eqs. (5.48) and (5.52) without friction: B q̈ + C q̇ + g, in N·m.
    pub fn tau(&self, q: [f64; 2], qd: [f64; 2], qdd: [f64; 2]) -> [f64; 2] {
        let b = self.b_matrix(q);
        let cqd = self.c_matrix(q, qd) * Vector2::new(qd[0], qd[1]);
        let g = self.g_vector(q);
        let t = b * Vector2::new(qdd[0], qdd[1]) + cqd;
        [t[0] + g[0], t[1] + g[1]]
    }

    fn friction2(&self, qd: [f64; 2]) -> [f64; 2] {
        if !self.has_friction {
            return [0.0; 2];
        }
        [
            self.p.friction[0].torque_nm(qd[0]),
            self.p.friction[1].torque_nm(qd[1]),
        ]
    }
}

fn arr2(what: &'static str, s: &[f64]) -> Result<[f64; 2], ModelError> {
    check_len(what, 2, s.len())?;
    Ok([s[0], s[1]])
}

impl RobotModel for TwoLinkArm {
    /// Gravity along −y (§5.4).
    fn gravity_vector(&self) -> Option<Vector3<f64>> {
        Some(Vector3::new(0.0, -self.params().gravity_m_s2, 0.0))
    }

    fn dof(&self) -> usize {
        2
    }

    fn joint_names(&self) -> &[String] {
        &self.names
    }

    fn forward_kinematics(&self, q: &[f64]) -> Result<Isometry3<f64>, ModelError> {
        let q = arr2("q", q)?;
        let [x, y] = self.fk(q);
        Ok(Isometry3::from_parts(
            Translation3::new(x, y, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q[0] + q[1]),
        ))
    }

    fn jacobian(&self, q: &[f64], jac: &mut Matrix6xX<f64>) -> Result<(), ModelError> {
        let q = arr2("q", q)?;
        check_len("jacobian columns", 2, jac.ncols())?;
        let j = self.jacobian2(q);
        jac.fill(0.0);
        for c in 0..2 {
            jac[(0, c)] = j[(0, c)];
            jac[(1, c)] = j[(1, c)];
            // Both joints rotate about +z.
            jac[(5, c)] = 1.0;
        }
        Ok(())
    }

    fn mass_matrix(&self, q: &[f64], b: &mut DMatrix<f64>) -> Result<(), ModelError> {
        let q = arr2("q", q)?;
        check_len("mass matrix rows", 2, b.nrows())?;
        check_len("mass matrix columns", 2, b.ncols())?;
        let m = self.b_matrix(q);
        for r in 0..2 {
            for c in 0..2 {
                b[(r, c)] = m[(r, c)];
            }
        }
        Ok(())
    }

    fn coriolis(&self, q: &[f64], qd: &[f64], out: &mut [f64]) -> Result<(), ModelError> {
        let q = arr2("q", q)?;
        let qd = arr2("qd", qd)?;
        check_len("out", 2, out.len())?;
        let v = self.c_matrix(q, qd) * Vector2::new(qd[0], qd[1]);
        out[0] = v[0];
        out[1] = v[1];
        Ok(())
    }

    fn gravity(&self, q: &[f64], out: &mut [f64]) -> Result<(), ModelError> {
        let q = arr2("q", q)?;
        check_len("out", 2, out.len())?;
        out.copy_from_slice(&self.g_vector(q));
        Ok(())
    }

    fn friction(&self, qd: &[f64], out: &mut [f64]) -> Result<(), ModelError> {
        let qd = arr2("qd", qd)?;
        check_len("out", 2, out.len())?;
        out.copy_from_slice(&self.friction2(qd));
        Ok(())
    }

    fn inverse_dynamics(
        &self,
        q: &[f64],
        qd: &[f64],
        qdd: &[f64],
        tau: &mut [f64],
    ) -> Result<(), ModelError> {
        let q = arr2("q", q)?;
        let qd = arr2("qd", qd)?;
        let qdd = arr2("qdd", qdd)?;
        check_len("tau", 2, tau.len())?;
        tau.copy_from_slice(&self.tau(q, qd, qdd));
        Ok(())
    }

    fn forward_dynamics(
        &self,
        q: &[f64],
        qd: &[f64],
        tau: &[f64],
        qdd: &mut [f64],
    ) -> Result<(), ModelError> {
        let q = arr2("q", q)?;
        let qd = arr2("qd", qd)?;
        let tau = arr2("tau", tau)?;
        check_len("qdd", 2, qdd.len())?;
        // eq. (10.9): q̈ = B⁻¹ (u − (C q̇ + F q̇ + g)).
        let n = self.tau(q, qd, [0.0, 0.0]);
        let f = self.friction2(qd);
        let b = self.b_matrix(q);
        let det = b[(0, 0)] * b[(1, 1)] - b[(0, 1)] * b[(1, 0)];
        if !(det > 0.0) || !(b[(0, 0)] > 0.0) {
            return Err(ModelError::SingularMassMatrix(if b[(0, 0)] > 0.0 {
                1
            } else {
                0
            }));
        }
        let r0 = tau[0] - n[0] - f[0];
        let r1 = tau[1] - n[1] - f[1];
        qdd[0] = (b[(1, 1)] * r0 - b[(0, 1)] * r1) / det;
        qdd[1] = (-b[(1, 0)] * r0 + b[(0, 0)] * r1) / det;
        Ok(())
    }

    /// Link 1 has its origin at joint 1 and x along segment 1; link 2 its origin at joint 2
    /// and x along segment 2.
    fn link_pose(&self, q: &[f64], link: usize) -> Result<Isometry3<f64>, ModelError> {
        let q = arr2("q", q)?;
        let z = Vector3::z_axis();
        match link {
            0 => Ok(Isometry3::identity()),
            1 => Ok(Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&z, q[0]),
            )),
            2 => Ok(Isometry3::from_parts(
                Translation3::new(self.p.l1_m * q[0].cos(), self.p.l1_m * q[0].sin(), 0.0),
                UnitQuaternion::from_axis_angle(&z, q[0] + q[1]),
            )),
            _ => Err(ModelError::Dimension {
                what: "link",
                expected: 2,
                got: link,
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const D: f64 = std::f64::consts::PI / 180.0;

    fn book_arm() -> TwoLinkArm {
        TwoLinkArm::new(TwoLinkParams::book(1.0, 1.0, 1.0, 1.0, 9.81)).expect("valid")
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn link_poses_end_where_the_tool_starts() {
        let a = book_arm();
        let q = [0.3, -0.7];
        let l2 = a.link_pose(&q, 2).expect("link 2");
        let tool = a.forward_kinematics(&q).expect("fk");
        let end = l2 * nalgebra::Point3::new(1.0, 0.0, 0.0);
        assert!((end.coords - tool.translation.vector).norm() < 1e-12);
        assert!(l2.rotation.angle_to(&tool.rotation) < 1e-12);
        let l1 = a.link_pose(&q, 1).expect("link 1");
        assert!((l1.rotation.angle() - 0.3).abs() < 1e-12);
        assert!(a.link_pose(&q, 3).is_err() && a.link_pose(&[0.0], 1).is_err());
    }

    #[test]
    fn kinematics_test_vectors() {
        // Computed from book eqs. (5.4), (5.9), (5.12)–(5.15) and (5.20); the book prints none.
        let a = book_arm();
        let q = [30.0 * D, 60.0 * D];
        let [x, y] = a.fk(q);
        assert!(close(x, 0.866025, 1e-6) && close(y, 1.5, 1e-12));
        let ik = a.ik(x, y).expect("reachable");
        assert!(close(ik.theta2_positive[0], 30.0 * D, 1e-9));
        assert!(close(ik.theta2_positive[1], 60.0 * D, 1e-9));
        assert!(close(ik.theta2_negative[0], 90.0 * D, 1e-9));
        assert!(close(ik.theta2_negative[1], -60.0 * D, 1e-9));
        let j = a.jacobian2(q);
        let want = [[-1.5, -1.0], [0.866025, 0.0]];
        for r in 0..2 {
            for c in 0..2 {
                assert!(close(j[(r, c)], want[r][c], 1e-6), "J[{r}{c}]");
            }
        }
        assert!(close(a.jacobian_det(q), 0.866025, 1e-6));
        let ji = a.jacobian_inverse(q, 1e-6).expect("regular");
        let want = [[0.0, 1.154701], [-1.0, -1.732051]];
        for r in 0..2 {
            for c in 0..2 {
                assert!(close(ji[(r, c)], want[r][c], 1e-6), "Jinv[{r}{c}]");
            }
        }
        assert!(a.jacobian_inverse([0.3, 0.0], 1e-6).is_err());
        let t = a.statics(q, [1.0, 0.0]);
        assert!(close(t[0], -1.5, 1e-12) && close(t[1], -1.0, 1e-12));
        let t = a.statics(q, [0.0, 1.0]);
        assert!(close(t[0], 0.866025, 1e-6) && close(t[1], 0.0, 1e-12));
        // The sign of τ = Jᵀ f (eq. (5.20), as in (10.41)): f = (0, Fy) at q = 0 gives
        // (Fy (l1+l2), Fy l2).
        let t = a.statics([0.0, 0.0], [0.0, 2.0]);
        assert!(close(t[0], 4.0, 1e-12) && close(t[1], 2.0, 1e-12));
    }

    #[test]
    fn ik_round_trips_and_refuses_outside() {
        let a = TwoLinkArm::new(TwoLinkParams::book(1.0, 0.6, 1.0, 1.0, 9.81)).expect("valid");
        for &(t1, t2) in &[(0.1, 0.5), (-2.0, 2.5), (3.0, -1.0), (1.0, -0.2)] {
            let p = a.fk([t1, t2]);
            let s = a.ik(p[0], p[1]).expect("reachable");
            for sol in [s.theta2_positive, s.theta2_negative] {
                let back = a.fk(sol);
                assert!(close(back[0], p[0], 1e-9) && close(back[1], p[1], 1e-9));
            }
        }
        assert!(matches!(
            a.ik(2.0, 0.0),
            Err(ModelError::Unreachable { .. })
        ));
        assert!(matches!(
            a.ik(0.1, 0.1),
            Err(ModelError::Unreachable { .. })
        ));
        assert!(a.ik(f64::NAN, 0.0).is_err());
        assert!(a.in_workspace(1.2, 0.5) && !a.in_workspace(0.1, 0.0) && !a.in_workspace(1.7, 0.0));
        // Boundary: fully stretched.
        assert!(a.ik(1.6, 0.0).is_ok());
    }

    #[test]
    fn workspace_area_table() {
        // Book §5.3 test setup, l1 = l2 = 1, Δθ1 = 30°; areas from eqs. (5.29)–(5.30).
        let a = book_arm();
        let want = [0.0701, 0.1917, 0.2618, 0.2618, 0.1917, 0.0701];
        for (k, w) in want.iter().enumerate() {
            let lo = (30.0 * k as f64) * D;
            let area = a.workspace_area_m2(30.0, lo, lo + 30.0 * D);
            assert!(close(area, *w, 1e-4), "row {k}: {area}");
        }
    }

    #[test]
    fn dynamics_test_vectors() {
        let a = book_arm();
        let q = [30.0 * D, 60.0 * D];
        let qd = [1.0, 2.0];
        let qdd = [0.5, -1.0];
        let b = a.b_matrix(q);
        assert!(close(b[(0, 0)], 2.0, 1e-12) && close(b[(0, 1)], 0.5, 1e-12));
        assert!(close(b[(1, 0)], 0.5, 1e-12) && close(b[(1, 1)], 0.25, 1e-12));
        let c = a.c_matrix(q, qd);
        let want = [[-1.732051, -0.866025], [0.433013, 0.0]];
        for r in 0..2 {
            for k in 0..2 {
                assert!(close(c[(r, k)], want[r][k], 1e-6), "C[{r}{k}]");
            }
        }
        let g = a.g_vector(q);
        assert!(close(g[0], 12.743564, 1e-6) && close(g[1], 0.0, 1e-12));
        let t = a.tau(q, qd, qdd);
        assert!(close(t[0], 9.779462, 1e-6) && close(t[1], 0.433013, 1e-6));
        let g0 = a.g_vector([0.0, 0.0]);
        assert!(close(g0[0], 19.62, 1e-12) && close(g0[1], 4.905, 1e-12));
        assert!(close(a.b_matrix([0.0, 0.0])[(0, 0)], 2.5, 1e-12));
        // More gravity vectors from eq. (5.60), m1 = m2 = 1 kg, l = 1 m.
        let g = a.g_vector([90.0 * D, 0.0]);
        assert!(close(g[0], 0.0, 1e-12) && close(g[1], 0.0, 1e-12));
        let g = a.g_vector([0.0, 90.0 * D]);
        assert!(close(g[0], 14.715, 1e-12) && close(g[1], 0.0, 1e-12));
    }

    #[test]
    fn closed_form_matches_book_548_552() {
        // (5.48) and (5.52) written out with r1, r2 (point masses, l = 2r).
        let (m1, m2, r1, r2, g) = (1.3, 0.7, 0.4, 0.25, 9.81);
        let a = TwoLinkArm::new(TwoLinkParams::book(2.0 * r1, 2.0 * r2, m1, m2, g)).expect("valid");
        let (t1, t2, d1, d2, a1, a2): (f64, f64, f64, f64, f64, f64) =
            (0.4, -1.1, 0.8, -1.7, 2.0, 0.3);
        let (s2, c2) = t2.sin_cos();
        let m1_548 = a1
            * (m1 * r1 * r1 + m2 * r2 * r2 + 4.0 * m2 * r1 * r1 + 4.0 * m2 * r1 * r2 * c2)
            + a2 * (m2 * r2 * r2 + 2.0 * m2 * r1 * r2 * c2)
            - d1 * d2 * 4.0 * m2 * r1 * r2 * s2
            - d2 * d2 * 2.0 * m2 * r1 * r2 * s2
            + m1 * g * r1 * t1.cos()
            + 2.0 * m2 * g * r1 * t1.cos()
            + m2 * g * r2 * (t1 + t2).cos();
        let m2_552 = a1 * (m2 * r2 * r2 + 2.0 * m2 * r1 * r2 * c2)
            + a2 * m2 * r2 * r2
            + d1 * d1 * 2.0 * m2 * r1 * r2 * s2
            + m2 * r2 * g * (t1 + t2).cos();
        let t = a.tau([t1, t2], [d1, d2], [a1, a2]);
        assert!(close(t[0], m1_548, 1e-12) && close(t[1], m2_552, 1e-12));
    }

    #[test]
    fn pendulum_case_553() {
        // θ1 = −90°, M2 = 0: m2 r2² θ̈2 = −m2 g r2 sin θ2 (5.53) when joint 1 is held.
        let a = book_arm();
        let q = [-90.0 * D, 0.3];
        let b = a.b_matrix(q);
        let g = a.g_vector(q);
        let qdd2 = -g[1] / b[(1, 1)];
        assert!(close(qdd2, -(9.81 / 0.5) * 0.3_f64.sin(), 1e-12));
    }

    #[test]
    fn trait_methods_and_friction() {
        let mut p = TwoLinkParams::book(1.0, 0.8, 2.0, 1.0, 9.81);
        p.i1_kg_m2 = 0.05;
        p.i2_kg_m2 = 0.02;
        p.friction[0].viscous_nm_s_rad = 0.3;
        p.friction[1].coulomb_nm = 0.5;
        let a = TwoLinkArm::new(p).expect("valid");
        let (q, qd, qdd) = ([0.2, 0.9], [0.5, -0.4], [1.0, -2.0]);
        let mut tau = [0.0; 2];
        a.inverse_dynamics(&q, &qd, &qdd, &mut tau).expect("sizes");
        assert_eq!(tau, a.tau(q, qd, qdd), "τ is the rigid-body part only");
        let mut fr = [0.0; 2];
        a.friction(&qd, &mut fr).expect("sizes");
        assert!(close(fr[0], 0.15, 1e-12) && close(fr[1], -0.5, 1e-9));
        tau[0] += fr[0];
        tau[1] += fr[1];
        let mut back = [0.0; 2];
        a.forward_dynamics(&q, &qd, &tau, &mut back).expect("sizes");
        assert!(close(back[0], qdd[0], 1e-12) && close(back[1], qdd[1], 1e-12));
        let mut bad = [0.0; 3];
        assert!(matches!(
            a.inverse_dynamics(&q, &qd, &qdd, &mut bad),
            Err(ModelError::Dimension { what: "tau", .. })
        ));
        assert!(a.gravity(&[0.0], &mut tau).is_err());
        let mut jac = Matrix6xX::zeros(3);
        assert!(a.jacobian(&q, &mut jac).is_err());
        let mut jac = Matrix6xX::zeros(2);
        a.jacobian(&q, &mut jac).expect("sized");
        assert_eq!(jac[(5, 1)], 1.0);
    }

    #[test]
    fn armature_adds_to_the_diagonal_and_to_tau() {
        let plain = book_arm();
        let mut p = TwoLinkParams::book(1.0, 1.0, 1.0, 1.0, 9.81);
        p.rotor_inertia_kg_m2 = Some(vec![2e-5, 1e-5]);
        p.gear_ratio = Some(vec![100.0, 160.0]);
        let a = TwoLinkArm::new(p).expect("valid");
        let q = [0.4, 1.1];
        let d = a.b_matrix(q) - plain.b_matrix(q);
        assert!(
            close(d[(0, 0)], 0.2, 1e-12) && close(d[(1, 1)], 0.256, 1e-12),
            "{d}"
        );
        assert!(d[(0, 1)] == 0.0 && d[(1, 0)] == 0.0);
        let (qd, qdd) = ([0.3, -0.8], [1.5, -2.0]);
        let (t, t0) = (a.tau(q, qd, qdd), plain.tau(q, qd, qdd));
        assert!(close(t[0] - t0[0], 0.2 * 1.5, 1e-12) && close(t[1] - t0[1], -0.256 * 2.0, 1e-12));
        let mut back = [0.0; 2];
        a.forward_dynamics(&q, &qd, &t, &mut back).expect("sizes");
        assert!(close(back[0], qdd[0], 1e-12) && close(back[1], qdd[1], 1e-12));
        let e = toml::from_str::<TwoLinkParams>(
            "l1_m=1.0\nl2_m=1.0\nm1_kg=1.0\nm2_kg=1.0\nr1_m=0.5\nr2_m=0.5\narmature_kg_m2=[0.1]\n",
        )
        .expect("parses");
        assert!(
            matches!(TwoLinkArm::new(e), Err(ModelError::InvalidParam { field, .. }) if field == "armature_kg_m2")
        );
    }

    #[test]
    fn params_validation_names_field() {
        let mut p = TwoLinkParams::book(1.0, 1.0, 1.0, 1.0, 9.81);
        p.m2_kg = -1.0;
        match TwoLinkArm::new(p.clone()) {
            Err(ModelError::InvalidParam { field, .. }) => assert_eq!(field, "m2_kg"),
            other => panic!("unexpected {other:?}"),
        }
        p.m2_kg = 1.0;
        p.l1_m = f64::NAN;
        assert!(
            matches!(TwoLinkArm::new(p), Err(ModelError::InvalidParam { field, .. }) if field == "l1_m")
        );
        let e = toml::from_str::<TwoLinkParams>(
            "l1_m=1.0\nl2_m=1.0\nm1_kg=1.0\nm2_kg=1.0\nr1_m=0.5\nr2_m=0.5\nmass=3\n",
        );
        assert!(e.is_err());
    }
}
