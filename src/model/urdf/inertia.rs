//! Link inertias merged onto a body, and URDF origins as isometries.

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};

use super::super::ModelError;
use super::super::chain::{Body, finite3};

/// A URDF origin (rpy/xyz, R = Rz(y) Ry(p) Rx(r)) as an isometry; non-finite values are refused.
pub(super) fn pose_to_iso(what: &str, p: &urdf_rs::Pose) -> Result<Isometry3<f64>, ModelError> {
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
pub(super) struct Accum {
    mass: f64,
    first_moment: Vector3<f64>,
    i_origin: Matrix3<f64>,
}

impl Accum {
    pub(super) fn zero() -> Self {
        Self {
            mass: 0.0,
            first_moment: Vector3::zeros(),
            i_origin: Matrix3::zeros(),
        }
    }

    /// Add a link inertial given in the link frame, whose pose in the body frame is `t`.
    pub(super) fn add(
        &mut self,
        link: &urdf_rs::Link,
        t: &Isometry3<f64>,
    ) -> Result<(), ModelError> {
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

/// Fill in each body's mass, centre of mass and inertia about it.
pub(super) fn set_inertias(bodies: &mut [Body], accums: &[Accum]) {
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
    }
}
