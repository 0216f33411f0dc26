//! The gateway's core: pure, single-threaded, no clock, no sockets, no per-tick allocation.
//!
//! Everything enters through [`Gateway::handle`] as one [`Input`] with the `now_ns` it happens
//! at, and everything to send leaves in an [`Outbox`] that the driver flushes onto the buses
//! after each input (`docs/ARCHITECTURE.md`, "One frame, one tick"). A frame the bus refuses
//! comes back as [`Input::TxRefused`].
//!
//! - `estimate`: device events into joint state; the supervisor's per-tick input.
//! - `sequence`: start-up, approach, trajectory, end of run, stops and their reaction.
//! - `commands`: enable/disable, motion commands through the gate, heartbeat, allowlist.
//! - [`metrics`]: counters, deterministic (wall-clock figures are the driver's).
//! - [`describe`]: stop causes with names (joints, buses, streams) for the summary and the
//!   recording.
//!
//! Per frame: decode (device layer), estimate, and run the safety supervisor on it; a stop
//! decided on a frame is in the outbox of that frame, not the next tick's. Per tick: sample
//! the trajectory, step the controller, run the supervisor's tick, then hand out what its
//! action allows: motion commands (clamped by the supervisor's gate), the ramp or hold of a
//! stop, or disable frames.

mod accel;
mod commands;
mod controllers;
pub mod describe;
mod estimate;
pub mod imu;
pub mod input;
pub mod metrics;
pub mod outbox;
mod sequence;
pub mod ssm;
#[cfg(test)]
mod tests;
mod wrench;

use std::sync::Arc;

use crate::can::{BusEvent, CanId};
use crate::config::{Config, ControllerSpec, TrajectorySpec};
use crate::control::joint::{
    InverseDynamicsController, InverseDynamicsGains, PdController, PdGains, PdGravityController,
};
use crate::control::trajectory::ViaPoints;
use crate::control::{ControlError, Controller, Reference, Trajectory};
use crate::dbc::Database;
use crate::devices::profile::Setup;
use crate::devices::{DeviceError, DeviceLayer, DriveState, StreamId, StreamKind};
use crate::fusion::encoder::{EncoderConfigError, JointEncoder};
use crate::joints::{JointCommand, MAX_JOINTS};
use crate::model::RobotModel;
use crate::safety::config::SafetyError;
use crate::safety::supervisor::{ResetRefused, Supervisor};
use crate::safety::{FaultClass, MAX_STREAMS, SafetyInput, StopRecord, StreamClass};

pub use input::{Input, Op, TxErrorKind};
pub use metrics::{BusCounters, Metrics};
pub use outbox::Outbox;
pub use wrench::WrenchStatus;

use commands::Repeats;
use estimate::Estimate;
use sequence::Plan;

/// Why the gateway could not be built.
#[derive(Debug, thiserror::Error)]
pub enum GatewayError {
    #[error("the model has {model} joints, the config {config} (1 to {MAX_JOINTS} are supported)")]
    Joints { model: usize, config: usize },
    #[error("{0}")]
    Device(#[from] DeviceError),
    #[error("joint {joint}: {source}")]
    Encoder {
        joint: String,
        source: EncoderConfigError,
    },
    #[error("controller: {0}")]
    Controller(ControlError),
    #[error("trajectory: {0}")]
    Trajectory(ControlError),
    #[error("{0}")]
    Safety(#[from] SafetyError),
    /// Validation counts the streams first ([`crate::config::validate`]); this is the
    /// backstop for a device layer that counts differently.
    #[error(
        "the config has {streams} input streams; the safety supervisor watches at most {MAX_STREAMS}"
    )]
    TooManyStreams { streams: usize },
    /// The IMU's filter or `base_imu` cannot be built.
    #[error("{0}")]
    Imu(String),
    #[error("ft: {0}")]
    Ft(#[from] crate::fusion::wrench::FtConfigError),
}

/// Where the run is.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case", tag = "phase")]
pub enum Phase {
    /// Waiting for every stream to be fresh (drives disabled).
    WaitStreams,
    /// A reset was accepted; waiting out the healthy interval.
    Resetting,
    /// Enabling the drives (holding position) until every one reports Enabled.
    Enabling { since_ns: u64 },
    /// Following the trajectory.
    Running { since_ns: u64 },
    /// The trajectory is done (or a shutdown was asked for): holding, then disabling.
    Finishing { since_ns: u64 },
    /// A safety stop ended the run; the drives are disabled or holding.
    Stopped { since_ns: u64 },
    /// Done: drives disabled, nothing more to send.
    Done,
}

impl Phase {
    /// One word for the phase (stable: written into recordings).
    pub fn name(self) -> &'static str {
        match self {
            Phase::WaitStreams => "waiting",
            Phase::Resetting => "resetting",
            Phase::Enabling { .. } => "enabling",
            Phase::Running { .. } => "running",
            Phase::Finishing { .. } => "finishing",
            Phase::Stopped { .. } => "stopped",
            Phase::Done => "done",
        }
    }
}

/// Why the start-up was abandoned before the drives were enabled: a fault during the reset's
/// healthy interval that must not restart the robot by itself (an E-stop, say).
/// Or a drive whose start-up configuration answered what the config cannot run with.
#[derive(Clone, Debug, PartialEq)]
pub struct StartupAbort {
    /// The fault that cancelled the reset, if the supervisor knows it.
    pub cause: Option<FaultClass>,
    /// The drive that refused the start-up, and why.
    pub drive: Option<String>,
}

impl std::fmt::Display for StartupAbort {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if let Some(d) = &self.drive {
            return f.write_str(d);
        }
        let why = self.cause.map_or("a fault", |c| c.name());
        write!(f, "a fault during the start-up's healthy interval: {why}")
    }
}

/// The gateway core.
pub struct Gateway {
    n: usize,
    period_s: f64,
    dev: DeviceLayer,
    /// The TX allowlist (sorted), and the allowed IDs that vary in masked bits.
    allow: Vec<CanId>,
    allow_masked: Vec<(CanId, u32)>,
    est: Estimate,
    model: Arc<dyn RobotModel>,
    /// The controller the config asks for (rebuilt on a base IMU's gravity).
    controller_spec: ControllerSpec,
    ctrl: Box<dyn Controller>,
    hold: Box<dyn Controller>,
    plan: Plan,
    sup: Supervisor,
    phase: Phase,
    repeats: Repeats,
    heartbeat_period_ns: Option<u64>,
    reference: Reference,
    cmd: JointCommand,
    /// The drives' own impedance gains sent in every command (0: torque mode).
    drive_kp: [f64; MAX_JOINTS],
    drive_kd: [f64; MAX_JOINTS],
    /// Stops (the supervisor's log length) already reacted to.
    stops_seen: usize,
    shutdown: bool,
    /// The lateness the next tick runs with ([`Input::Late`]), ns.
    late_ns: u64,
    /// After a stop, stay stopped waiting for an operator reset instead of ending the run.
    wait_for_reset: bool,
    startup_abort: Option<StartupAbort>,
    /// Per joint: a motion command went out this tick (else a profile drive that answers only
    /// when asked is polled).
    commanded: [bool; MAX_JOINTS],
    /// The run reached its end through a stop (not reset since).
    ended_by_stop: bool,
    /// The length of the supervisor's stop log at the last accepted operator reset.
    stops_at_reset: usize,
    /// The speed override of speed and separation monitoring.
    ovr: ssm::SpeedOverride,
    /// Per joint, the acceleration limit, rad/s² (the override's rate bound).
    acc_limit: Vec<f64>,
    metrics: Metrics,
}

/// Per-joint gains from a validated per-joint list (the rest zeros).
fn gains(v: &[f64]) -> [f64; MAX_JOINTS] {
    let mut g = [0.0; MAX_JOINTS];
    for (d, s) in g.iter_mut().zip(v) {
        *d = *s;
    }
    g
}

/// The motion controller and the controller that holds and tracks stop ramps.
type ControllerPair = (Box<dyn Controller>, Box<dyn Controller>);

/// The controller and the stop/hold controller of a config.
///
/// Stops track their ramp, and the end of a run holds, with the configured control law when
/// it is model-based and with PD + gravity otherwise: an inverse-dynamics config's gains act
/// on accelerations, and no fixed joint-torque PD suits every pose of a geared arm.
fn controllers(
    spec: &ControllerSpec,
    n: usize,
    model: &Arc<dyn RobotModel>,
) -> Result<ControllerPair, ControlError> {
    let pd = |kp: &[f64], kd: &[f64], tau_max: &[f64]| PdGains {
        kp_nm_rad: kp.to_vec(),
        kd_nm_s_rad: kd.to_vec(),
        tau_max_nm: tau_max.to_vec(),
        velocity_reference: true,
    };
    let pd_gravity = |g: &PdGains| PdGravityController::new(model.clone(), g);
    match spec {
        ControllerSpec::Pd {
            kp_nm_rad,
            kd_nm_s_rad,
            tau_max_nm,
        } => {
            let g = pd(kp_nm_rad, kd_nm_s_rad, tau_max_nm);
            Ok((
                Box::new(PdController::new(n, &g)?),
                Box::new(pd_gravity(&g)?),
            ))
        }
        ControllerSpec::PdGravity {
            kp_nm_rad,
            kd_nm_s_rad,
            tau_max_nm,
        } => {
            let g = pd(kp_nm_rad, kd_nm_s_rad, tau_max_nm);
            Ok((Box::new(pd_gravity(&g)?), Box::new(pd_gravity(&g)?)))
        }
        ControllerSpec::InverseDynamics {
            kp_1_s2,
            kd_1_s,
            tau_max_nm,
        } => {
            let g = InverseDynamicsGains {
                kp_1_s2: kp_1_s2.clone(),
                kd_1_s: kd_1_s.clone(),
                tau_max_nm: tau_max_nm.clone(),
            };
            let id = || InverseDynamicsController::new(model.clone(), &g);
            Ok((Box::new(id()?), Box::new(id()?)))
        }
        ControllerSpec::TaskSpace {
            kp_1_s2,
            kd_1_s,
            tau_max_nm,
        } => controllers::task_space(model, *kp_1_s2, *kd_1_s, tau_max_nm),
        ControllerSpec::Admittance {
            kp_1_s2,
            kd_1_s,
            mass_kg,
            damping_n_s_m,
            deadband_n,
            tau_max_nm,
        } => controllers::admittance(
            model,
            crate::control::AdmittanceGains {
                kp_1_s2: *kp_1_s2,
                kd_1_s: *kd_1_s,
                mass_kg: *mass_kg,
                damping_n_s_m: *damping_n_s_m,
                deadband_n: *deadband_n,
                tau_max_nm: tau_max_nm.clone(),
            },
        ),
    }
}

/// The motion plan of a config.
fn plan(cfg: &Config) -> Result<Plan, GatewayError> {
    let (traj, total_s, start_q): (Option<Box<dyn Trajectory>>, f64, Vec<f64>) =
        match &cfg.trajectory {
            // Hold where the drives were enabled until told to stop (--duration, Ctrl-C).
            TrajectorySpec::Hold => (None, f64::INFINITY, Vec::new()),
            TrajectorySpec::ViaPoints {
                points_rad,
                times_s,
                blend_acceleration_rad_s2,
                repeat,
            } => {
                let pts: Vec<&[f64]> = points_rad.iter().map(Vec::as_slice).collect();
                let v = ViaPoints::new(&pts, times_s, blend_acceleration_rad_s2)
                    .map_err(GatewayError::Trajectory)?;
                let d = v.duration_s();
                let start = points_rad.first().cloned().unwrap_or_default();
                (Some(Box::new(v)), d * f64::from((*repeat).max(1)), start)
            }
        };
    Ok(Plan {
        traj,
        total_s,
        approach: None,
        start_q,
        vel_limit: cfg
            .file
            .joints
            .iter()
            .map(|j| j.limits.velocity_rad_s)
            .collect(),
    })
}

/// The safety supervisor of a config (its parameters merged once, in validation).
fn supervisor(cfg: &Config) -> Result<Supervisor, SafetyError> {
    let limits: Vec<_> = cfg.file.joints.iter().map(|j| j.limits.clone()).collect();
    Supervisor::new(
        &cfg.safety,
        &limits,
        cfg.stop_ramp_ms,
        cfg.healthy_interval_ms,
    )
}

/// The safety streams of a device layer (the supervisor's order), with their kinds.
fn safety_streams(dev: &DeviceLayer) -> Result<Vec<(StreamId, StreamClass)>, GatewayError> {
    let streams: Vec<_> = dev
        .streams()
        .map(|id| {
            let kind = match dev.stream_info(id).map(|i| i.kind) {
                Some(StreamKind::Heartbeat { .. }) => StreamClass::Heartbeat,
                _ => StreamClass::Sensor,
            };
            (id, kind)
        })
        .collect();
    if streams.len() > MAX_STREAMS {
        return Err(GatewayError::TooManyStreams {
            streams: streams.len(),
        });
    }
    Ok(streams)
}

impl Gateway {
    /// Builds the gateway for the validated `cfg` with its DBC and model.
    pub fn new(
        cfg: &Config,
        db: &Database,
        model: Arc<dyn RobotModel>,
    ) -> Result<Self, GatewayError> {
        let n = cfg.dof();
        if model.dof() != n || n == 0 || n > MAX_JOINTS {
            return Err(GatewayError::Joints {
                model: model.dof(),
                config: n,
            });
        }
        let dev = DeviceLayer::new(&cfg.roles, db)?;
        let mut enc = Vec::with_capacity(n);
        for j in &cfg.file.joints {
            // No encoder: the joint's profile drive reports its position.
            enc.push(
                j.encoder
                    .as_ref()
                    .map(|e| JointEncoder::new(&e.sensor))
                    .transpose()
                    .map_err(|source| GatewayError::Encoder {
                        joint: j.name.clone(),
                        source,
                    })?,
            );
        }
        let (ctrl, hold) =
            controllers(&cfg.controller, n, &model).map_err(GatewayError::Controller)?;
        let plan = plan(cfg)?;
        let acc_limit: Vec<f64> = (cfg.file.joints.iter())
            .map(|j| j.limits.acceleration_rad_s2)
            .collect();
        let ovr = ssm::SpeedOverride::new(&cfg.safety, plan.traj.as_deref(), &acc_limit);
        let sup = supervisor(cfg)?;
        let mut torque_sensor = [false; MAX_JOINTS];
        for (j, t) in torque_sensor.iter_mut().enumerate().take(n) {
            *t = dev.stream(StreamKind::JointTorque { joint: j }).is_some();
        }
        let mut est =
            Estimate::new(enc, safety_streams(&dev)?, torque_sensor).with_wrench(cfg, &model)?;
        est.imu = imu::GatewayImu::new(cfg, &model)?;
        let metrics = Metrics::new(
            cfg.buses
                .iter()
                .map(|b| (b.bitrate, b.data_bitrate.unwrap_or(b.bitrate))),
        );
        Ok(Gateway {
            n,
            period_s: 1.0 / cfg.control_rate_hz,
            allow: dev.tx_allowlist().to_vec(),
            allow_masked: dev.tx_masked(),
            heartbeat_period_ns: dev.heartbeat_period_ns(),
            dev,
            est,
            model,
            controller_spec: cfg.controller.clone(),
            ctrl,
            hold,
            plan,
            sup,
            phase: Phase::WaitStreams,
            repeats: Repeats::default(),
            reference: Reference::zeros(n).map_err(GatewayError::Controller)?,
            cmd: JointCommand::zeros(n),
            drive_kp: gains(&cfg.drive_gains.kp_nm_rad),
            drive_kd: gains(&cfg.drive_gains.kd_nm_s_rad),
            stops_seen: 0,
            shutdown: false,
            late_ns: 0,
            wait_for_reset: false,
            startup_abort: None,
            commanded: [false; MAX_JOINTS],
            ended_by_stop: false,
            stops_at_reset: 0,
            ovr,
            acc_limit,
            metrics,
        })
    }

    /// Handles one input at `now_ns`; what it makes the gateway send is pushed into `out`
    /// (which the driver flushes before the next input). Returns why an operator reset was
    /// refused; every other input is always taken.
    pub fn handle(
        &mut self,
        input: &Input,
        now_ns: u64,
        out: &mut Outbox,
    ) -> Result<(), ResetRefused> {
        match input {
            Input::Frame { bus, event } => self.on_event(*bus, event, now_ns, out),
            Input::Tick => self.tick(now_ns, out),
            Input::Late { late_ns } => self.late_ns = self.late_ns.max(*late_ns),
            Input::Shutdown => self.shutdown = true,
            Input::Reset => return self.reset(now_ns),
            Input::TxRefused { bus, frame, kind } => {
                self.metrics.refused(*bus, frame);
                if kind.is_congestion() {
                    let inp = SafetyInput::TxQueueFull {
                        bus: u8::try_from(*bus).unwrap_or(u8::MAX),
                        t_ns: now_ns,
                    };
                    self.sup.on_frame_event(&inp, now_ns);
                    self.react(None, now_ns, out);
                }
            }
        }
        Ok(())
    }

    fn on_event(&mut self, bus: usize, ev: &BusEvent, now_ns: u64, out: &mut Outbox) {
        let t_rx = ev.t_rx_ns().max(1);
        match ev {
            BusEvent::Error(e) => {
                self.metrics.error_frame(bus);
                let b = u8::try_from(bus).unwrap_or(u8::MAX);
                if let Some(inp) = SafetyInput::from_bus_error(b, e) {
                    self.sup.on_frame_event(&inp, now_ns);
                }
            }
            BusEvent::Frame(f) => {
                self.metrics.received(bus, f);
                // Freshness counts from when the frame reached the bus (its receive stamp),
                // not from when this thread got to it; a stamp from the future (or none) is
                // taken as now.
                let t_dev = match ev.t_rx_ns() {
                    t @ 1.. if t <= now_ns => t,
                    _ => now_ns,
                };
                let Some(dev_ev) = self.dev.on_frame(bus, f, t_dev) else {
                    return;
                };
                let (a, b) =
                    self.est
                        .on_device_event(&dev_ev, t_rx, self.period_s, &mut self.metrics);
                for inp in [a, b].into_iter().flatten() {
                    self.sup.on_frame_event(&inp, now_ns);
                }
            }
        }
        // A frame stamped with the gateway's own now (the lockstep harness) has no separate
        // receive time: its stop's latency is the supervisor's own measure.
        self.react(Some(t_rx).filter(|&t| t != now_ns), now_ns, out);
    }

    /// The operator's reset. Accepted only when the supervisor is stopped or holding with no
    /// fault active; then, after the healthy interval, the drives are enabled again and the
    /// trajectory starts over from an approach move.
    fn reset(&mut self, now_ns: u64) -> Result<(), ResetRefused> {
        self.sup.reset(now_ns)?;
        if matches!(self.phase, Phase::Stopped { .. }) {
            self.phase = Phase::Resetting;
            self.ended_by_stop = false;
            self.startup_abort = None;
            self.stops_at_reset = self.sup.stops().len();
        }
        Ok(())
    }

    /// After a stop, wait for an [`Input::Reset`] (or a shutdown) instead of ending the run.
    pub fn set_wait_for_reset(&mut self, wait: bool) {
        self.wait_for_reset = wait;
    }

    /// Whether the gateway waits for an operator reset after a stop.
    pub fn waits_for_reset(&self) -> bool {
        self.wait_for_reset
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    pub fn supervisor(&self) -> &Supervisor {
        &self.sup
    }

    pub fn devices(&self) -> &DeviceLayer {
        &self.dev
    }

    pub fn metrics(&self) -> &Metrics {
        &self.metrics
    }

    /// The speed override of speed and separation monitoring.
    pub fn speed_override(&self) -> &ssm::SpeedOverride {
        &self.ovr
    }

    pub fn dof(&self) -> usize {
        self.n
    }

    /// Joint positions as fused, rad.
    pub fn q(&self) -> &[f64] {
        &self.est.q[..self.n]
    }

    /// Joint velocities as fused, rad/s.
    pub fn qd(&self) -> &[f64] {
        &self.est.qd[..self.n]
    }

    /// The current reference positions, rad.
    pub fn q_ref(&self) -> &[f64] {
        &self.reference.q[..self.n]
    }

    /// The current reference velocities, rad/s.
    pub fn qd_ref(&self) -> &[f64] {
        &self.reference.qd[..self.n]
    }

    /// The last torque command computed (sent only when the supervisor allowed it), N·m.
    pub fn tau_cmd(&self) -> &[f64] {
        &self.cmd.tau_nm[..self.n]
    }

    /// What the task-space or admittance controller measured (`None` for joint-space laws).
    pub fn control_report(&self) -> Option<crate::control::ControlReport> {
        self.ctrl.report()
    }

    /// The robot model.
    pub fn model(&self) -> &Arc<dyn RobotModel> {
        &self.model
    }

    /// The stops decided since the last accepted operator reset (all of them if none was).
    pub fn stops_since_reset(&self) -> &[StopRecord] {
        self.sup.stops().get(self.stops_at_reset..).unwrap_or(&[])
    }

    /// Why the start-up was abandoned before the drives were enabled, if it was.
    pub fn startup_abort(&self) -> Option<StartupAbort> {
        self.startup_abort.clone()
    }

    /// Whether the run ended (or is waiting) in a stop rather than at the trajectory's end.
    pub fn ended_by_stop(&self) -> bool {
        self.ended_by_stop || matches!(self.phase, Phase::Stopped { .. })
    }

    /// Why the drives are not enabled yet, for a start-up that takes too long: the streams that
    /// are not fresh, the fault that keeps the supervisor stopped, or the drives that do not
    /// report Enabled. `None` once the trajectory runs. (Allocates: for error messages only.)
    pub fn startup_blocker(&self, now_ns: u64) -> Option<String> {
        let stale: Vec<String> = self
            .dev
            .stale(now_ns)
            .filter_map(|(id, s)| {
                self.dev
                    .stream_info(id)
                    .map(|i| format!("{} ({s:?})", i.key))
            })
            .collect();
        match self.phase {
            Phase::WaitStreams | Phase::Resetting => {
                let unconfigured: Vec<String> = (0..self.n)
                    .filter(|&j| self.dev.drive_setup(j) != Setup::Done)
                    .map(|j| {
                        let what = self.dev.drive_profile(j).map(|p| p.0).unwrap_or_default();
                        format!("joint {} ({what})", j + 1)
                    })
                    .collect();
                if !stale.is_empty() {
                    Some(format!("inputs not fresh: {}", stale.join(", ")))
                } else if !unconfigured.is_empty() {
                    Some(format!(
                        "drives did not answer their start-up configuration: {}",
                        unconfigured.join(", ")
                    ))
                } else if let Some(c) = self.sup.active_fault() {
                    Some(format!(
                        "a fault is active, so the supervisor refuses the reset: {}",
                        c.name()
                    ))
                } else {
                    Some(format!("the supervisor is {}", self.sup.state().name()))
                }
            }
            Phase::Enabling { .. } => {
                let off: Vec<String> = (0..self.n)
                    .filter(|&j| self.est.drive[j] != DriveState::Enabled)
                    .map(|j| format!("joint {} ({:?})", j + 1, self.est.drive[j]))
                    .collect();
                Some(format!("drives did not report Enabled: {}", off.join(", ")))
            }
            _ => None,
        }
    }
}
