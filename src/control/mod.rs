//! Trajectories (book ch. 9) and controllers (ch. 10), as plain structs with no I/O.
//!
//! * [`trajectory`]: trapezoidal velocity profiles (§9.1, single joint and synchronised
//!   multi-joint), via points with parabolic blends (§9.2), quintic point-to-point.
//! * [`joint`]: PD (§10.1.1), PD with gravity compensation (§10.1.2), inverse dynamics /
//!   computed torque (§10.1.3).
//! * [`task`]: task-space control by Jacobian transpose (§10.2.1, §10.2.3) and inverse
//!   Jacobian (§10.2.2).
//! * [`force`]: contact force control with an inner inverse-dynamics loop (§10.3).
//!
//! The loop types ([`JointState`], [`Reference`], [`JointCommand`]) are fixed-capacity
//! (`MAX_JOINTS` entries, `n` of them used) and `Copy`, so a control step never allocates;
//! controllers preallocate whatever else they need at construction.

// Index loops mirror the book's component formulas; `!(x > 0.0)` is deliberate: it also
// rejects NaN.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use nalgebra::{Isometry3, Matrix6xX};

use crate::model::ModelError;

pub mod admittance;
pub mod force;
pub mod joint;
pub mod margin;
pub mod task;
pub mod time_scale;
pub mod trajectory;

pub use admittance::{AdmittanceController, AdmittanceGains, ControlReport};
pub use force::{ForceController, ForceGains};
pub use joint::{
    InverseDynamicsController, InverseDynamicsGains, PdController, PdGains, PdGravityController,
};
pub use task::{
    InverseJacobianController, InverseJacobianGains, JacobianTransposeController, TaskGains,
};
pub use trajectory::{Quintic, SyncTrapezoid, Trajectory, Trapezoid, ViaPoints};

// The joint capacity and the torque command live in the leaf `joints` (the safety
// supervisor uses them too); re-exported here for the paths that name them through `control`.
use crate::joints::{JointCommand, MAX_JOINTS};

/// Errors of trajectory planning and control steps.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ControlError {
    /// A model evaluation failed.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// Sizes do not agree.
    #[error("{what}: expected {expected} joints, got {got}")]
    Dimension {
        /// Which argument.
        what: &'static str,
        /// Expected count.
        expected: usize,
        /// What was passed.
        got: usize,
    },
    /// A gain, limit or planning parameter is not acceptable.
    #[error("invalid parameter `{field}`: {reason}")]
    InvalidParam {
        /// Field name (with joint index).
        field: String,
        /// Why.
        reason: String,
    },
    /// A trajectory cannot be executed as requested.
    #[error("infeasible trajectory: {0}")]
    Infeasible(String),
    /// The (selected rows of the) Jacobian are singular at this configuration.
    #[error("Jacobian is singular or not square for the selected task axes (pivot {0:e})")]
    SingularJacobian(f64),
    /// An input the controller needs is absent (e.g. a task pose or measured wrench).
    #[error("missing input: {0}")]
    MissingInput(&'static str),
    /// The computed command is not finite (NaN/inf in the state or model).
    #[error("command for joint {0} is not finite")]
    NonFinite(usize),
}

/// Measured robot state: joint positions (rad or m) and velocities (rad/s or m/s), and
/// optionally the measured tool wrench (force the robot exerts **on** the environment,
/// base frame, [Fx, Fy, Fz, Mx, My, Mz] in N and N·m — the sign of book eq. 10.41).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointState {
    /// Number of joints in use.
    pub n: usize,
    /// Joint positions; entries `n..` are unused.
    pub q: [f64; MAX_JOINTS],
    /// Joint velocities; entries `n..` are unused.
    pub qd: [f64; MAX_JOINTS],
    /// Measured tool wrench, if a force/torque sensor is present.
    pub wrench: Option<[f64; 6]>,
}

fn copy_into(
    what: &'static str,
    dst: &mut [f64; MAX_JOINTS],
    src: &[f64],
) -> Result<(), ControlError> {
    if src.len() > MAX_JOINTS {
        return Err(ControlError::Dimension {
            what,
            expected: MAX_JOINTS,
            got: src.len(),
        });
    }
    dst[..src.len()].copy_from_slice(src);
    Ok(())
}

impl JointState {
    /// A state from slices of equal length (≤ [`MAX_JOINTS`]).
    pub fn new(q: &[f64], qd: &[f64]) -> Result<Self, ControlError> {
        check_n("qd", q.len(), qd.len())?;
        let mut s = Self {
            n: q.len(),
            q: [0.0; MAX_JOINTS],
            qd: [0.0; MAX_JOINTS],
            wrench: None,
        };
        copy_into("q", &mut s.q, q)?;
        copy_into("qd", &mut s.qd, qd)?;
        Ok(s)
    }

    /// Joint positions in use.
    pub fn q(&self) -> &[f64] {
        &self.q[..self.n.min(MAX_JOINTS)]
    }

    /// Joint velocities in use.
    pub fn qd(&self) -> &[f64] {
        &self.qd[..self.n.min(MAX_JOINTS)]
    }
}

/// A task-space target: pose, twist and acceleration of the tool in the base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskTarget {
    /// Desired tool pose (translation in m).
    pub pose: Isometry3<f64>,
    /// Desired tool twist [vx, vy, vz, wx, wy, wz] in m/s and rad/s.
    pub twist: [f64; 6],
    /// Desired tool acceleration [ax, ay, az, alpha_x, alpha_y, alpha_z] in m/s² and rad/s².
    pub accel: [f64; 6],
}

impl TaskTarget {
    /// A target at rest at `pose`.
    pub fn at(pose: Isometry3<f64>) -> Self {
        Self {
            pose,
            twist: [0.0; 6],
            accel: [0.0; 6],
        }
    }
}

/// Reference for one control step: joint position, velocity and acceleration (from a
/// [`Trajectory`]), plus optional task-space pose and force targets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    /// Number of joints in use.
    pub n: usize,
    /// Reference joint positions q_r (rad or m).
    pub q: [f64; MAX_JOINTS],
    /// Reference joint velocities q_r' (rad/s or m/s).
    pub qd: [f64; MAX_JOINTS],
    /// Reference joint accelerations q_r'' (rad/s² or m/s²).
    pub qdd: [f64; MAX_JOINTS],
    /// Task-space target for the task-space and force controllers.
    pub task: Option<TaskTarget>,
    /// Reference wrench f_r the tool should exert on the environment (N, N·m), base frame.
    pub wrench: Option<[f64; 6]>,
}

impl Reference {
    /// A joint-space reference at rest at `q`.
    pub fn hold(q: &[f64]) -> Result<Self, ControlError> {
        let mut r = Self::zeros(q.len())?;
        copy_into("q", &mut r.q, q)?;
        Ok(r)
    }

    /// All-zero reference for `n` joints.
    pub fn zeros(n: usize) -> Result<Self, ControlError> {
        if n > MAX_JOINTS {
            return Err(ControlError::Dimension {
                what: "reference",
                expected: MAX_JOINTS,
                got: n,
            });
        }
        Ok(Self {
            n,
            q: [0.0; MAX_JOINTS],
            qd: [0.0; MAX_JOINTS],
            qdd: [0.0; MAX_JOINTS],
            task: None,
            wrench: None,
        })
    }

    /// Fill q, qd, qdd from a trajectory at time `t_s` (no allocation).
    pub fn sample_from(&mut self, traj: &dyn Trajectory, t_s: f64) -> Result<(), ControlError> {
        let n = traj.dof();
        if n > MAX_JOINTS {
            return Err(ControlError::Dimension {
                what: "trajectory",
                expected: MAX_JOINTS,
                got: n,
            });
        }
        self.n = n;
        let (q, rest) = (&mut self.q[..n], (&mut self.qd[..n], &mut self.qdd[..n]));
        traj.sample(t_s, q, rest.0, rest.1)
    }
}

/// A joint-torque controller. `step` computes `out` from the measured state and the
/// reference; `dt_s` is the control period (used by controllers with internal state). On
/// error `out` is set to zero torque for all joints, and the caller should stop safely.
pub trait Controller: Send {
    /// Number of joints.
    fn dof(&self) -> usize;
    /// One control step; never allocates.
    fn step(
        &mut self,
        state: &JointState,
        reference: &Reference,
        dt_s: f64,
        out: &mut JointCommand,
    ) -> Result<(), ControlError>;
    /// What a task-space or admittance controller measured so far (tool error, force, motion);
    /// `None` for the joint-space laws.
    fn report(&self) -> Option<ControlReport> {
        None
    }
    /// The drives were enabled (again): forget held poses and integrator states.
    fn restart(&mut self) {}
}

pub(crate) fn check_n(what: &'static str, expected: usize, got: usize) -> Result<(), ControlError> {
    if expected != got {
        return Err(ControlError::Dimension {
            what,
            expected,
            got,
        });
    }
    Ok(())
}

/// Check that state and reference both have `n` joints.
pub(crate) fn check_io(
    n: usize,
    state: &JointState,
    reference: &Reference,
) -> Result<(), ControlError> {
    check_n("state", n, state.n)?;
    check_n("reference", n, reference.n)
}

/// Validate a per-joint vector of gains or limits: length `n`, finite, ≥ 0 (> 0 if `positive`).
pub(crate) fn check_vec(
    field: &str,
    v: &[f64],
    n: usize,
    positive: bool,
) -> Result<(), ControlError> {
    if v.len() != n {
        return Err(ControlError::InvalidParam {
            field: field.to_string(),
            reason: format!("expected {n} values, got {}", v.len()),
        });
    }
    for (i, x) in v.iter().enumerate() {
        if !x.is_finite() || *x < 0.0 || (positive && *x <= 0.0) {
            return Err(ControlError::InvalidParam {
                field: format!("{field}[{i}]"),
                reason: format!(
                    "must be finite and {} 0, got {x}",
                    if positive { ">" } else { ">=" }
                ),
            });
        }
    }
    Ok(())
}

/// Clamp each torque to ±`max` (output saturation) and refuse non-finite commands.
pub(crate) fn saturate(out: &mut JointCommand, n: usize, max: &[f64]) -> Result<(), ControlError> {
    out.n = n;
    for i in 0..n {
        let t = out.tau_nm[i];
        if !t.is_finite() {
            out.tau_nm = [0.0; MAX_JOINTS];
            return Err(ControlError::NonFinite(i));
        }
        out.tau_nm[i] = t.clamp(-max[i], max[i]);
    }
    for t in out.tau_nm.iter_mut().skip(n) {
        *t = 0.0;
    }
    Ok(())
}

/// Zero the command after an error and pass the error on.
pub(crate) fn fail(out: &mut JointCommand, n: usize, e: ControlError) -> Result<(), ControlError> {
    *out = JointCommand::zeros(n);
    Err(e)
}

/// 6-vector pose error [p_r − p; θ·axis of R_r Rᵀ], base frame (book 10.21 uses a plain
/// difference of RPY angles; the rotation vector is used here because it does not wrap and
/// agrees with it to first order).
pub fn pose_error(target: &Isometry3<f64>, actual: &Isometry3<f64>) -> [f64; 6] {
    let dp = target.translation.vector - actual.translation.vector;
    let dr = (target.rotation * actual.rotation.inverse()).scaled_axis();
    [dp.x, dp.y, dp.z, dr.x, dr.y, dr.z]
}

/// Indices of the selected task axes, in order, and their count.
pub(crate) fn selected_axes(axes: &[bool; 6]) -> ([usize; 6], usize) {
    let mut idx = [0usize; 6];
    let mut m = 0;
    for (k, &on) in axes.iter().enumerate() {
        if on {
            idx[m] = k;
            m += 1;
        }
    }
    (idx, m)
}

/// Solve `J_sel x = rhs` for the rows `rows[..m]` of `jac` (must be square, m == dof) by
/// Gaussian elimination with partial pivoting on the stack. Refuses when the largest pivot is
/// below `min_pivot` (near a singularity, book ch. 5 / §10.2.2).
pub(crate) fn solve_selected(
    jac: &Matrix6xX<f64>,
    rows: &[usize],
    rhs: &[f64; 6],
    min_pivot: f64,
    x: &mut [f64],
) -> Result<(), ControlError> {
    let n = jac.ncols();
    let m = rows.len();
    if m != n || n > 6 || x.len() != n {
        return Err(ControlError::SingularJacobian(0.0));
    }
    let mut a = [[0.0f64; 7]; 6];
    for (r, &row) in rows.iter().enumerate() {
        for c in 0..n {
            a[r][c] = jac[(row, c)];
        }
        a[r][n] = rhs[row];
    }
    for col in 0..n {
        let mut piv = col;
        for r in (col + 1)..n {
            if a[r][col].abs() > a[piv][col].abs() {
                piv = r;
            }
        }
        let p = a[piv][col];
        if !(p.abs() >= min_pivot) {
            return Err(ControlError::SingularJacobian(p.abs()));
        }
        a.swap(piv, col);
        for r in (col + 1)..n {
            let f = a[r][col] / p;
            for c in col..=n {
                a[r][c] -= f * a[col][c];
            }
        }
    }
    for r in (0..n).rev() {
        let mut s = a[r][n];
        for c in (r + 1)..n {
            s -= a[r][c] * x[c];
        }
        x[r] = s / a[r][r];
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saturation_and_nan() {
        let mut out = JointCommand::zeros(2);
        out.tau_nm[0] = 5.0;
        out.tau_nm[1] = -7.0;
        saturate(&mut out, 2, &[3.0, 10.0]).expect("finite");
        assert_eq!(out.tau(), &[3.0, -7.0]);
        out.tau_nm[1] = f64::NAN;
        assert_eq!(
            saturate(&mut out, 2, &[3.0, 10.0]),
            Err(ControlError::NonFinite(1))
        );
        assert_eq!(out.tau(), &[0.0, 0.0]);
    }

    #[test]
    fn solve_selected_rows() {
        let mut j = Matrix6xX::zeros(2);
        j[(0, 0)] = 2.0;
        j[(0, 1)] = 1.0;
        j[(1, 0)] = 1.0;
        j[(1, 1)] = 3.0;
        let mut x = [0.0; 2];
        solve_selected(&j, &[0, 1], &[3.0, 4.0, 0.0, 0.0, 0.0, 0.0], 1e-9, &mut x)
            .expect("regular");
        assert!((x[0] - 1.0).abs() < 1e-12 && (x[1] - 1.0).abs() < 1e-12);
        assert!(solve_selected(&j, &[0, 2], &[0.0; 6], 1e-9, &mut x).is_err());
        assert!(solve_selected(&j, &[0], &[0.0; 6], 1e-9, &mut x).is_err());
    }

    #[test]
    fn state_and_reference_capacity() {
        assert!(JointState::new(&[0.0; 17], &[0.0; 17]).is_err());
        assert!(JointState::new(&[0.0; 2], &[0.0; 3]).is_err());
        let s = JointState::new(&[1.0, 2.0], &[3.0, 4.0]).expect("ok");
        assert_eq!(s.q(), &[1.0, 2.0]);
        assert!(Reference::zeros(20).is_err());
    }
}

#[cfg(test)]
mod closed_loop_tests;
