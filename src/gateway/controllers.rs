//! The task-space controllers of a config (`controller.kind = "task_space"` or
//! `"admittance"`), and the controller that holds and tracks stop ramps for them: the same
//! task-space loop tracking the joint reference through the kinematics (book §10.2.4).

use std::sync::Arc;

use crate::control::task::TaskSpaceTracker;
use crate::control::{AdmittanceController, AdmittanceGains, ControlError, Controller};
use crate::model::RobotModel;

use super::ControllerPair;

/// `task_space`: the joint trajectory mapped through the kinematics, tracked in task space.
pub(super) fn task_space(
    model: &Arc<dyn RobotModel>,
    kp_1_s2: [f64; 6],
    kd_1_s: [f64; 6],
    tau_max_nm: &[f64],
) -> Result<ControllerPair, ControlError> {
    let t = || TaskSpaceTracker::new(model.clone(), kp_1_s2, kd_1_s, tau_max_nm);
    Ok((Box::new(t()?), Box::new(t()?)))
}

/// `admittance`: hand-guiding; stops and the end of the run track the joint reference (where
/// the tool came to rest) with the task-space loop.
pub(super) fn admittance(
    model: &Arc<dyn RobotModel>,
    g: AdmittanceGains,
) -> Result<ControllerPair, ControlError> {
    let hold = TaskSpaceTracker::new(model.clone(), g.kp_1_s2, g.kd_1_s, &g.tau_max_nm)?;
    let ctrl: Box<dyn Controller> = Box::new(AdmittanceController::new(model.clone(), &g)?);
    Ok((ctrl, Box::new(hold)))
}
