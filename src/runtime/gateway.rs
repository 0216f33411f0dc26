//! The gateway's core: one steppable object that takes received frames and control ticks, with
//! time passed in, and hands frames to send to a [`Tx`]. The runtime ([`super::run`]) drives it
//! from threads and a real clock; tests and resim drive it directly.
//!
//! Per frame: decode (device layer), fuse (encoders → joint state), and run the safety
//! supervisor on it; a stop decided on a frame is sent at once, not at the next tick.
//! Per tick: sample the trajectory, step the controller, run the supervisor's tick, then send
//! what its action allows: motion commands (clamped by the supervisor's gate), the ramp or hold
//! of a stop, or disable frames.
//!
//! Start-up is fail-safe: the supervisor starts stopped; the drives stay disabled until every
//! stream is fresh, a reset has been accepted and its healthy interval has passed; only then
//! are the drives enabled, and motion starts once every drive reports Enabled.

use std::sync::Arc;

use crate::can::{BusEvent, BusIoError, CanId, Frame};
use crate::config::ConfigFile;
use crate::control::joint::{
    InverseDynamicsController, InverseDynamicsGains, PdController, PdGains, PdGravityController,
};
use crate::control::trajectory::{Quintic, ViaPoints};
use crate::control::{Controller, JointCommand, JointState, MAX_JOINTS, Reference, Trajectory};
use crate::dbc::Database;
use crate::devices::{
    DeviceEvent, DeviceLayer, DriveCtrl, DriveState, FaultKind, NmtState, Staleness, StreamId,
    StreamKind,
};
use crate::fusion::encoder::JointEncoder;
use crate::fusion::momentum::MomentumObserver;
use crate::model::RobotModel;
use crate::runtime::histogram::Histogram;
use crate::safety::config::SafetyParams;
use crate::safety::supervisor::{CommandKind, Supervisor};
use crate::safety::{
    Action, E2eKind, FaultClass, HumanInput, MAX_STREAMS, SafetyInput, StopCategory,
    StreamKind as SafetyStreamKind, StreamStatus, SupervisorState, TickInput,
};

/// Where the gateway's frames go. `bus` indexes the config's `[[bus]]` list.
pub trait Tx {
    fn send(&mut self, bus: usize, frame: &Frame) -> Result<(), BusIoError>;
}

/// Why the gateway could not be built.
#[derive(Debug, thiserror::Error)]
pub enum GatewayError {
    #[error("{0}")]
    Config(String),
}

fn cfg_err(e: impl std::fmt::Display) -> GatewayError {
    GatewayError::Config(e.to_string())
}

/// Where the run is.
#[derive(Clone, Copy, Debug, PartialEq)]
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
    /// One word for the phase.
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

/// Counters and timings of a run.
#[derive(Debug, Clone)]
pub struct Metrics {
    pub rx_frames: Vec<u64>,
    pub tx_frames: Vec<u64>,
    pub rx_errors: Vec<u64>,
    /// Frames refused by a full TX queue.
    pub tx_full: Vec<u64>,
    /// Wire time of the frames received and sent, worst-case stuffing, µs (for the bus load).
    pub wire_us: Vec<f64>,
    /// Frames the gateway refused to send because their ID is not allowlisted (always 0).
    pub tx_refused: u64,
    /// E2E and plausibility faults reported by the device layer.
    pub device_faults: u64,
    /// Times a stream went stale (older than its freshness bound), seen at the ticks.
    pub stale_events: u64,
    pub tracking_sq_sum: [f64; MAX_JOINTS],
    pub tracking_max: [f64; MAX_JOINTS],
    pub tracking_n: u64,
    /// Control step compute time (tick to commands handed over), ns.
    pub compute: Histogram,
    /// Handing time of each stop: from the violating frame's receive time to the first stop
    /// frame handed to the bus, ns (index matches the supervisor's stop log).
    pub stop_latency_ns: Vec<u64>,
    pub ticks: u64,
}

/// The raw number of a drive fault code (the DBC's value).
fn fault_number(f: crate::devices::DriveFaultCode) -> u32 {
    use crate::devices::DriveFaultCode as F;
    match f {
        F::None => 0,
        F::OverCurrent => 1,
        F::OverTemperature => 2,
        F::CommandTimeout => 3,
        F::EncoderFault => 4,
        F::UnderVoltage => 5,
        F::TorqueLimit => 6,
        F::Unknown(n) => n,
    }
}

/// Per-joint gains from an optional config list (absent: zeros).
fn gains(v: &Option<Vec<f64>>) -> [f64; MAX_JOINTS] {
    let mut g = [0.0; MAX_JOINTS];
    if let Some(v) = v {
        for (d, s) in g.iter_mut().zip(v) {
            *d = *s;
        }
    }
    g
}

/// The gateway core.
pub struct Gateway {
    n: usize,
    period_s: f64,
    dev: DeviceLayer,
    allow: Vec<CanId>,
    enc: Vec<JointEncoder>,
    enc_t: [u64; MAX_JOINTS],
    have_q: [bool; MAX_JOINTS],
    q: [f64; MAX_JOINTS],
    qd: [f64; MAX_JOINTS],
    t_sample_ns: u64,
    tau_meas: [f64; MAX_JOINTS],
    have_tau: [bool; MAX_JOINTS],
    human: Option<HumanInput>,
    drive: [DriveState; MAX_JOINTS],
    model: Arc<dyn RobotModel>,
    ctrl: Box<dyn Controller>,
    hold: Box<dyn Controller>,
    traj: Option<Box<dyn Trajectory>>,
    traj_total_s: f64,
    /// A quintic move from where the robot stands to the trajectory's first point.
    approach: Option<Quintic>,
    /// The trajectory's first point.
    start_q: Vec<f64>,
    /// Per joint, the velocity limit, rad/s (for the approach's duration).
    vel_limit: Vec<f64>,
    sup: Supervisor,
    streams: Vec<(StreamId, SafetyStreamKind)>,
    phase: Phase,
    last_disable_ns: Option<u64>,
    disabling: bool,
    powered_since_ns: Option<u64>,
    last_enable_ns: Option<u64>,
    last_hb_ns: Option<u64>,
    hb_period_ns: Option<u64>,
    reference: Reference,
    cmd: JointCommand,
    jac: nalgebra::Matrix6xX<f64>,
    momentum: MomentumObserver,
    stops_seen: usize,
    shutdown: bool,
    overrun: bool,
    /// After a stop, stay stopped waiting for an operator reset instead of ending the run.
    wait_for_reset: bool,
    /// Per safety stream (the supervisor's order): stale at the last tick.
    was_stale: [bool; MAX_STREAMS],
    /// Per bus: nominal and data bit rates, bit/s.
    bitrates: Vec<(u32, u32)>,
    /// The drives' own impedance gains sent in every command (0: torque mode).
    drive_kp: [f64; MAX_JOINTS],
    drive_kd: [f64; MAX_JOINTS],
    /// Why the start-up was abandoned (a fault during the reset's healthy interval).
    startup_abort: Option<String>,
    /// The run reached its end through a stop (not reset since).
    ended_by_stop: bool,
    /// The length of the supervisor's stop log at the last accepted operator reset.
    stops_at_reset: usize,
    pub metrics: Metrics,
}

/// How long the end of a run holds position before disabling, ns.
const FINISH_HOLD_NS: u64 = 300_000_000;
/// Disable frames are repeated this often while the drives should be off, ns.
const DISABLE_REPEAT_NS: u64 = 100_000_000;
/// The external-torque estimate starts this long after every drive is enabled, ns.
const TORQUE_SETTLE_NS: u64 = 100_000_000;
/// Bandwidth of the external-torque (momentum) observer, 1/s.
const MOMENTUM_GAIN_1_S: f64 = 30.0;
/// Enable frames are repeated this often until the drive reports Enabled, ns.
const ENABLE_REPEAT_NS: u64 = 20_000_000;

impl Gateway {
    /// Builds the gateway for `cfg` with its DBC and model.
    pub fn new(
        cfg: &ConfigFile,
        db: &Database,
        model: Arc<dyn RobotModel>,
    ) -> Result<Self, GatewayError> {
        let n = cfg.joints.len();
        if model.dof() != n || n == 0 || n > MAX_JOINTS {
            return Err(cfg_err(format!(
                "the model has {} joints, the config {n}",
                model.dof()
            )));
        }
        let dev = DeviceLayer::new(cfg, db).map_err(cfg_err)?;
        let allow = dev.tx_allowlist().to_vec();
        let mut enc = Vec::with_capacity(n);
        for j in &cfg.joints {
            enc.push(
                JointEncoder::new(&j.encoder.sensor)
                    .map_err(|e| cfg_err(format!("joint {}: {e}", j.name)))?,
            );
        }
        let c = &cfg.controller;
        // By default the controller saturates 5 % below the torque limit the supervisor
        // enforces, so a saturated command with sensor noise on it is not a limit violation.
        let tau_max: Vec<f64> = c.tau_max_nm.clone().unwrap_or_else(|| {
            cfg.joints
                .iter()
                .map(|j| 0.95 * j.limits.torque_nm)
                .collect()
        });
        let pd = PdGains {
            kp_nm_rad: c.kp.clone(),
            kd_nm_s_rad: c.kd.clone(),
            tau_max_nm: tau_max.clone(),
            velocity_reference: true,
        };
        let inverse_dynamics = || {
            InverseDynamicsController::new(
                model.clone(),
                &InverseDynamicsGains {
                    kp_1_s2: c.kp.clone(),
                    kd_1_s: c.kd.clone(),
                    tau_max_nm: tau_max.clone(),
                },
            )
            .map_err(cfg_err)
        };
        let ctrl: Box<dyn Controller> = match c.kind.as_str() {
            "pd" => Box::new(PdController::new(n, &pd).map_err(cfg_err)?),
            "pd_gravity" => {
                Box::new(PdGravityController::new(model.clone(), &pd).map_err(cfg_err)?)
            }
            "inverse_dynamics" => Box::new(inverse_dynamics()?),
            other => {
                return Err(cfg_err(format!(
                    "controller.kind: '{other}' is not supported"
                )));
            }
        };
        // Stops track their ramp, and the end of a run holds, with the configured control law
        // when it is model-based and with PD + gravity otherwise. (An inverse-dynamics config
        // holds with inverse dynamics: its gains act on accelerations, and no fixed joint-torque
        // PD suits every pose. PD gains scaled by B(0) were 15 times too stiff for the 6-joint
        // arm's base once its arm is folded up, and the hold oscillated at the torque limits.)
        let hold: Box<dyn Controller> = if c.kind == "inverse_dynamics" {
            Box::new(inverse_dynamics()?)
        } else {
            Box::new(PdGravityController::new(model.clone(), &pd).map_err(cfg_err)?)
        };
        let t = &cfg.trajectory;
        let (traj, traj_total_s): (Option<Box<dyn Trajectory>>, f64) = match t.kind.as_str() {
            // Hold where the drives were enabled until told to stop (--duration, Ctrl-C).
            "hold" => (None, f64::INFINITY),
            "via_points" | "trapezoid" => {
                let pts: Vec<&[f64]> = t.points_rad.iter().map(Vec::as_slice).collect();
                let acc: Vec<f64> = if t.blend_acceleration_rad_s2.is_empty() {
                    cfg.joints
                        .iter()
                        .map(|j| j.limits.acceleration_rad_s2)
                        .collect()
                } else {
                    t.blend_acceleration_rad_s2.clone()
                };
                let v = ViaPoints::new(&pts, &t.times_s, &acc)
                    .map_err(|e| cfg_err(format!("trajectory: {e}")))?;
                let d = v.duration_s();
                (Some(Box::new(v)), d * f64::from(t.repeat.max(1)))
            }
            other => {
                return Err(cfg_err(format!(
                    "trajectory.kind: '{other}' is not supported"
                )));
            }
        };
        let mut params: SafetyParams = cfg.safety.supervisor.clone();
        if let Some(ft) = &cfg.ft {
            params.contact_force_limit_n = ft.force_limit_n;
        }
        if !cfg.safety.collision_threshold_nm.is_empty() {
            params.collision_threshold_nm = cfg.safety.collision_threshold_nm.clone();
        }
        params.reduced_speed_m_s = cfg.safety.reduced_speed_m_s;
        let limits: Vec<_> = cfg.joints.iter().map(|j| j.limits.clone()).collect();
        let sup = Supervisor::new(
            &params,
            &limits,
            cfg.safety.stop_ramp_ms,
            cfg.safety.healthy_interval_ms,
        )
        .map_err(cfg_err)?;
        let streams: Vec<(StreamId, SafetyStreamKind)> = dev
            .streams()
            .map(|id| {
                let kind = match dev.stream_info(id).map(|i| i.kind) {
                    Some(StreamKind::Heartbeat { .. }) => SafetyStreamKind::Heartbeat,
                    _ => SafetyStreamKind::Sensor,
                };
                (id, kind)
            })
            .take(MAX_STREAMS)
            .collect();
        let nb = cfg.buses.len();
        let hb_period_ns = dev.heartbeat_period_ns();
        Ok(Gateway {
            n,
            period_s: 1.0 / cfg.gateway.control_rate_hz,
            dev,
            allow,
            enc,
            enc_t: [0; MAX_JOINTS],
            have_q: [false; MAX_JOINTS],
            q: [0.0; MAX_JOINTS],
            qd: [0.0; MAX_JOINTS],
            t_sample_ns: 0,
            tau_meas: [0.0; MAX_JOINTS],
            have_tau: [false; MAX_JOINTS],
            human: None,
            drive: [DriveState::Disabled; MAX_JOINTS],
            model,
            ctrl,
            hold,
            traj,
            traj_total_s,
            approach: None,
            start_q: cfg
                .trajectory
                .points_rad
                .first()
                .cloned()
                .unwrap_or_default(),
            vel_limit: cfg.joints.iter().map(|j| j.limits.velocity_rad_s).collect(),
            sup,
            streams,
            phase: Phase::WaitStreams,
            last_disable_ns: None,
            disabling: false,
            powered_since_ns: None,
            last_enable_ns: None,
            last_hb_ns: None,
            hb_period_ns,
            reference: Reference::zeros(n).map_err(cfg_err)?,
            cmd: JointCommand::zeros(n),
            jac: nalgebra::Matrix6xX::zeros(n),
            momentum: MomentumObserver::new(n, MOMENTUM_GAIN_1_S),
            stops_seen: 0,
            shutdown: false,
            overrun: false,
            wait_for_reset: false,
            was_stale: [false; MAX_STREAMS],
            bitrates: cfg
                .buses
                .iter()
                .map(|b| (b.bitrate, b.data_bitrate.unwrap_or(b.bitrate)))
                .collect(),
            drive_kp: gains(&cfg.controller.drive_kp),
            drive_kd: gains(&cfg.controller.drive_kd),
            startup_abort: None,
            ended_by_stop: false,
            stops_at_reset: 0,
            metrics: Metrics {
                rx_frames: vec![0; nb],
                tx_frames: vec![0; nb],
                rx_errors: vec![0; nb],
                tx_full: vec![0; nb],
                wire_us: vec![0.0; nb],
                tx_refused: 0,
                device_faults: 0,
                stale_events: 0,
                tracking_sq_sum: [0.0; MAX_JOINTS],
                tracking_max: [0.0; MAX_JOINTS],
                tracking_n: 0,
                compute: Histogram::new(),
                stop_latency_ns: Vec::new(),
                ticks: 0,
            },
        })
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

    pub fn dof(&self) -> usize {
        self.n
    }

    /// Joint positions as fused, rad.
    pub fn q(&self) -> &[f64] {
        &self.q[..self.n]
    }

    /// The current reference positions, rad.
    pub fn q_ref(&self) -> &[f64] {
        &self.reference.q[..self.n]
    }

    /// Joint velocities as fused, rad/s.
    pub fn qd(&self) -> &[f64] {
        &self.qd[..self.n]
    }

    /// The current reference velocities, rad/s.
    pub fn qd_ref(&self) -> &[f64] {
        &self.reference.qd[..self.n]
    }

    /// The last torque command computed (sent only when the supervisor allowed it), N·m.
    pub fn tau_cmd(&self) -> &[f64] {
        &self.cmd.tau_nm[..self.n]
    }

    /// The robot model.
    pub fn model(&self) -> &Arc<dyn RobotModel> {
        &self.model
    }

    /// The time the whole trajectory takes (all repeats), s.
    pub fn trajectory_s(&self) -> f64 {
        self.traj_total_s
    }

    /// Why the drives are not enabled yet, for a start-up that takes too long: the streams that
    /// are not fresh, the fault that keeps the supervisor stopped, or the drives that do not
    /// report Enabled. `None` once the trajectory runs.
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
                if !stale.is_empty() {
                    Some(format!("inputs not fresh: {}", stale.join(", ")))
                } else if let Some(c) = self.sup.active_fault() {
                    Some(format!(
                        "a fault is active, so the supervisor refuses the reset: {}",
                        c.name()
                    ))
                } else {
                    Some(format!("the supervisor is {:?}", self.sup.state()))
                }
            }
            Phase::Enabling { .. } => {
                let off: Vec<String> = (0..self.n)
                    .filter(|&j| self.drive[j] != DriveState::Enabled)
                    .map(|j| format!("joint {} ({:?})", j + 1, self.drive[j]))
                    .collect();
                Some(format!("drives did not report Enabled: {}", off.join(", ")))
            }
            _ => None,
        }
    }

    /// Asks for a controlled stop: hold position briefly, then disable the drives.
    pub fn request_shutdown(&mut self) {
        self.shutdown = true;
    }

    /// Tells the next tick that the previous one overran its deadline.
    pub fn set_overrun(&mut self) {
        self.overrun = true;
    }

    /// The operator's reset (a key in `run`, or this call). Accepted only when the supervisor
    /// is stopped or holding with no fault active; then, after the healthy interval, the drives
    /// are enabled again and the trajectory starts over from an approach move. Returns why it
    /// was refused.
    pub fn reset(&mut self, now_ns: u64) -> Result<(), String> {
        self.sup.reset(now_ns).map_err(|e| e.to_string())?;
        if matches!(self.phase, Phase::Stopped { .. }) {
            self.phase = Phase::Resetting;
            self.ended_by_stop = false;
            self.startup_abort = None;
            self.stops_at_reset = self.sup.stops().len();
        }
        Ok(())
    }

    /// The stops decided since the last accepted operator reset (all of them if none was).
    pub fn stops_since_reset(&self) -> &[crate::safety::StopRecord] {
        self.sup.stops().get(self.stops_at_reset..).unwrap_or(&[])
    }

    /// After a stop, wait for [`Gateway::reset`] (or a shutdown) instead of ending the run.
    pub fn set_wait_for_reset(&mut self, wait: bool) {
        self.wait_for_reset = wait;
    }

    /// Why the start-up was abandoned before the drives were enabled, if it was.
    pub fn startup_abort(&self) -> Option<&str> {
        self.startup_abort.as_deref()
    }

    /// Whether the run ended (or is waiting) in a stop rather than at the trajectory's end.
    pub fn ended_by_stop(&self) -> bool {
        self.ended_by_stop || matches!(self.phase, Phase::Stopped { .. })
    }

    fn send(&mut self, tx: &mut impl Tx, bus: usize, frame: &Frame, now_ns: u64) {
        // Nothing but allowlisted IDs ever leaves.
        if !self.allow.contains(&frame.id()) {
            self.metrics.tx_refused += 1;
            return;
        }
        match tx.send(bus, frame) {
            Ok(()) => {
                if let Some(c) = self.metrics.tx_frames.get_mut(bus) {
                    *c += 1;
                }
                self.count_wire(bus, frame);
            }
            Err(BusIoError::TxQueueFull(_) | BusIoError::WouldBlock(_)) => {
                if let Some(c) = self.metrics.tx_full.get_mut(bus) {
                    *c += 1;
                }
                self.sup.on_frame_event(
                    &SafetyInput::TxQueueFull {
                        bus: bus as u8,
                        t_ns: now_ns,
                    },
                    now_ns,
                );
            }
            Err(_) => {
                if let Some(c) = self.metrics.tx_full.get_mut(bus) {
                    *c += 1;
                }
            }
        }
    }

    fn count_wire(&mut self, bus: usize, f: &Frame) {
        if let (Some(w), Some(&(nominal, data))) =
            (self.metrics.wire_us.get_mut(bus), self.bitrates.get(bus))
        {
            *w += crate::can::load::frame_time_us(
                f.id().is_extended(),
                f.is_fd(),
                f.brs(),
                f.len(),
                nominal,
                data,
            );
        }
    }

    fn send_control_all(&mut self, tx: &mut impl Tx, ctrl: DriveCtrl, now_ns: u64) {
        for j in 0..self.n {
            if let (Ok(f), Some(bus)) = (self.dev.drive_control(j, ctrl), self.dev.drive_bus(j)) {
                self.send(tx, bus, &f, now_ns);
            }
        }
    }

    /// Joint `j`'s drive impedance as sent: kp, kd and the velocity reference. Torque mode
    /// (0, 0, 0) unless `controller.drive_kp`/`drive_kd` are set: then the drive adds its own
    /// kp (q_ref − q) + kd (q̇_ref − q̇) to the feed-forward torque (the supervisor's torque
    /// limit applies to the feed-forward part it sees).
    fn drive_impedance(&self, j: usize) -> (f64, f64, f64) {
        let (kp, kd) = (self.drive_kp[j], self.drive_kd[j]);
        let qd_ref = if kd > 0.0 { self.reference.qd[j] } else { 0.0 };
        (kp, kd, qd_ref)
    }

    fn send_commands(&mut self, tx: &mut impl Tx, now_ns: u64) {
        for j in 0..self.n {
            let Some(bus) = self.dev.drive_bus(j) else {
                continue;
            };
            let (kp, kd, qd_ref) = self.drive_impedance(j);
            match self
                .dev
                .drive_command(j, self.reference.q[j], qd_ref, kp, kd, self.cmd.tau_nm[j])
            {
                Ok(f) => self.send(tx, bus, &f, now_ns),
                Err(_) => {
                    // A command the frame cannot carry is not sent; the supervisor sees the
                    // stale result. Disable now rather than leave the drive unfed.
                    self.send_control_all(tx, DriveCtrl::Disable, now_ns);
                    return;
                }
            }
        }
    }

    /// Handles one received event.
    pub fn on_event(&mut self, bus: usize, ev: &BusEvent, now_ns: u64, tx: &mut impl Tx) {
        let t_rx = ev.t_rx_ns().max(1);
        match ev {
            BusEvent::Error(e) => {
                if let Some(c) = self.metrics.rx_errors.get_mut(bus) {
                    *c += 1;
                }
                if let Some(inp) = SafetyInput::from_bus_error(bus as u8, e) {
                    self.sup.on_frame_event(&inp, now_ns);
                }
            }
            BusEvent::Frame(f) => {
                if let Some(c) = self.metrics.rx_frames.get_mut(bus) {
                    *c += 1;
                }
                self.count_wire(bus, f);
                let Some(dev_ev) = self.dev.on_frame(bus, f, now_ns) else {
                    return;
                };
                let input = self.fuse(&dev_ev, t_rx);
                if let Some(inp) = input {
                    self.sup.on_frame_event(&inp, now_ns);
                }
            }
        }
        self.react(t_rx, now_ns, tx);
    }

    /// Turns a device event into state and a supervisor input.
    fn fuse(&mut self, ev: &DeviceEvent, t_rx: u64) -> Option<SafetyInput> {
        match *ev {
            DeviceEvent::Encoder(s) => {
                let j = s.joint;
                let enc = self.enc.get_mut(j)?;
                // Sample intervals from the bus receive timestamps, not from when this thread got
                // to the frame: frames handled in a batch would look microseconds apart and spike
                // the velocity estimate.
                let dt = if self.have_q[j] {
                    (t_rx.saturating_sub(self.enc_t[j])) as f64 * 1e-9
                } else {
                    self.period_s
                };
                match enc.update(s.counts, dt.max(1e-6)) {
                    Ok(st) => {
                        self.q[j] = st.q_rad;
                        self.qd[j] = st.qd_rad_s;
                        self.have_q[j] = true;
                        self.enc_t[j] = t_rx;
                        self.t_sample_ns = self.t_sample_ns.max(t_rx);
                        Some(SafetyInput::Joint {
                            joint: j,
                            q_rad: st.q_rad,
                            qd_rad_s: st.qd_rad_s,
                            t_rx_ns: t_rx,
                        })
                    }
                    Err(_) => None,
                }
            }
            DeviceEvent::JointTorque(s) => {
                if s.joint < self.n {
                    self.tau_meas[s.joint] = s.torque_nm;
                    self.have_tau[s.joint] = true;
                }
                Some(SafetyInput::JointTorque {
                    joint: s.joint,
                    tau_nm: s.torque_nm,
                    t_rx_ns: t_rx,
                })
            }
            DeviceEvent::Wrench(w) => Some(SafetyInput::Wrench {
                force_n: w.force_n,
                t_rx_ns: t_rx,
            }),
            DeviceEvent::EStop(e) => Some(SafetyInput::EStop {
                pressed: e.pressed,
                t_rx_ns: t_rx,
            }),
            DeviceEvent::DriveStatus(d) => {
                if d.joint < self.n {
                    self.drive[d.joint] = d.state;
                }
                let fault_code = (d.state == DriveState::Fault).then_some(fault_number(d.fault));
                Some(SafetyInput::DriveStatus {
                    joint: d.joint,
                    fault_code,
                    t_rx_ns: t_rx,
                })
            }
            DeviceEvent::Distance(d) => {
                self.human = d.valid.then_some(HumanInput {
                    distance_m: d.distance_m,
                    speed_m_s: d.approach_speed_m_s.map(|v| v.max(0.0)),
                    robot_speed_toward_m_s: None,
                });
                None
            }
            DeviceEvent::Imu(_) | DeviceEvent::Heartbeat(_) => None,
            DeviceEvent::Fault(f) => {
                self.metrics.device_faults += 1;
                match f.kind {
                    // The device layer's docs: channels that agree count as pressed.
                    FaultKind::EStopChannelsDisagree => Some(SafetyInput::EStop {
                        pressed: true,
                        t_rx_ns: t_rx,
                    }),
                    FaultKind::Corrupted => Some(SafetyInput::E2eFault {
                        stream: f.stream.0 as u8,
                        kind: E2eKind::Crc,
                        t_rx_ns: t_rx,
                    }),
                    FaultKind::Repeated | FaultKind::Skipped | FaultKind::Reordered => {
                        Some(SafetyInput::E2eFault {
                            stream: f.stream.0 as u8,
                            kind: E2eKind::Counter,
                            t_rx_ns: t_rx,
                        })
                    }
                    // Implausible content (wrong length, out of range, meaningless value, a torn
                    // F/T sample): the frame is refused like one that failed its E2E check.
                    _ => Some(SafetyInput::E2eFault {
                        stream: f.stream.0 as u8,
                        kind: E2eKind::DataId,
                        t_rx_ns: t_rx,
                    }),
                }
            }
        }
    }

    /// Acts at once on a stop decided just now: the first stop frames go out before anything
    /// else, and the time from the violating frame to them is recorded.
    fn react(&mut self, t_violation_ns: u64, now_ns: u64, tx: &mut impl Tx) {
        let stops = self.sup.stops().len();
        if stops == self.stops_seen {
            return;
        }
        let action = self.sup.action(now_ns);
        self.apply_stop_action(&action, now_ns, tx, true);
        for i in self.stops_seen..stops {
            // A stop decided on a frame: from that frame's receive time to now, when its stop
            // frames went out. One decided on a tick (a stream gone stale, a ramp that timed
            // out): the supervisor's own measure, from the missed deadline to the decision.
            let latency = if t_violation_ns == now_ns {
                self.sup.stops().get(i).map_or(0, |r| r.latency_ns)
            } else {
                now_ns.saturating_sub(t_violation_ns)
            };
            self.metrics.stop_latency_ns.push(latency);
        }
        self.stops_seen = stops;
        if !matches!(self.phase, Phase::Stopped { .. } | Phase::Done) {
            self.phase = Phase::Stopped { since_ns: now_ns };
        }
    }

    /// Sends what a stopping or stopped supervisor allows. `now` forces the disable frames.
    fn apply_stop_action(&mut self, action: &Action, now_ns: u64, tx: &mut impl Tx, now: bool) {
        match *action {
            Action::Disable => {
                let due = now
                    || self
                        .last_disable_ns
                        .is_none_or(|t| now_ns.saturating_sub(t) >= DISABLE_REPEAT_NS);
                if due {
                    self.send_control_all(tx, DriveCtrl::Disable, now_ns);
                    self.last_disable_ns = Some(now_ns);
                }
            }
            Action::Ramp {
                n,
                q_ref_rad,
                qd_ref_rad_s,
            } => {
                self.reference.q[..n].copy_from_slice(&q_ref_rad[..n]);
                self.reference.qd[..n].copy_from_slice(&qd_ref_rad_s[..n]);
                self.reference.qdd = [0.0; MAX_JOINTS];
                self.track(CommandKind::StopTracking, now_ns, tx);
            }
            Action::Hold { n, q_hold_rad } => {
                self.disabling = false;
                self.reference.q[..n].copy_from_slice(&q_hold_rad[..n]);
                self.reference.qd = [0.0; MAX_JOINTS];
                self.reference.qdd = [0.0; MAX_JOINTS];
                self.track(CommandKind::StopTracking, now_ns, tx);
            }
            Action::Run => self.disabling = false,
        }
    }

    fn joint_state(&self) -> JointState {
        let mut s =
            JointState::new(&self.q[..self.n], &self.qd[..self.n]).unwrap_or_else(|_| JointState {
                n: self.n,
                q: [0.0; MAX_JOINTS],
                qd: [0.0; MAX_JOINTS],
                wrench: None,
            });
        s.wrench = None;
        s
    }

    /// Steps the hold controller on the current reference and sends it through the gate.
    fn track(&mut self, kind: CommandKind, now_ns: u64, tx: &mut impl Tx) {
        let state = self.joint_state();
        if self
            .hold
            .step(&state, &self.reference, self.period_s, &mut self.cmd)
            .is_err()
        {
            self.send_control_all(tx, DriveCtrl::Disable, now_ns);
            return;
        }
        match self.sup.gate(&self.cmd, kind) {
            Some(c) => {
                self.cmd = c;
                self.send_commands(tx, now_ns);
            }
            None => self.send_control_all(tx, DriveCtrl::Disable, now_ns),
        }
    }

    fn all_fresh(&self, now_ns: u64) -> bool {
        self.dev.stale(now_ns).next().is_none() && self.have_q[..self.n].iter().all(|&h| h)
    }

    fn tick_input(&mut self, now_ns: u64) -> TickInput {
        let mut t = TickInput::at_rest(&self.q[..self.n]);
        t.qd_rad_s[..self.n].copy_from_slice(&self.qd[..self.n]);
        // The external torque estimate means something only while every drive carries its
        // joint: with a drive off, its brake (not the drive) holds the link.
        // Torque samples lag (they come at their own rate), so the estimate starts a settling
        // time after the drives took the load.
        let powered = self.drive[..self.n]
            .iter()
            .all(|d| *d == DriveState::Enabled);
        if !powered {
            self.powered_since_ns = None;
        } else if self.powered_since_ns.is_none() {
            self.powered_since_ns = Some(now_ns);
        }
        let settled = self
            .powered_since_ns
            .is_some_and(|t| now_ns.saturating_sub(t) >= TORQUE_SETTLE_NS);
        if settled && self.have_tau[..self.n].iter().all(|&h| h) {
            t.tau_measured_nm = Some(self.tau_meas);
            // The observer integrates the torque the drives apply: in torque mode, what was
            // commanded last. The joint torque sensors come at only 100 Hz on the default bus,
            // too slowly to integrate between samples while the torque swings.
            let (q, qd, mut tau) = (self.q, self.qd, self.cmd.tau_nm);
            // With `drive_kp`/`drive_kd` the drive adds its own impedance to that torque, on
            // the reference sent with it.
            for j in 0..self.n {
                let (kp, kd, qd_ref) = self.drive_impedance(j);
                if kp > 0.0 || kd > 0.0 {
                    tau[j] += kp * (self.reference.q[j] - q[j]) + kd * (qd_ref - qd[j]);
                }
            }
            if let Some(r) = self.momentum.update(
                self.model.as_ref(),
                &q[..self.n],
                &qd[..self.n],
                &tau[..self.n],
                self.period_s,
            ) {
                let mut ext = [0.0; MAX_JOINTS];
                ext[..self.n].copy_from_slice(r);
                t.tau_ext_nm = Some(ext);
            }
        } else {
            self.momentum.reset();
        }
        t.qd_cmd_rad_s[..self.n].copy_from_slice(&self.reference.qd[..self.n]);
        t.t_sample_ns = self.t_sample_ns;
        if self
            .model
            .jacobian(&self.q[..self.n], &mut self.jac)
            .is_ok()
        {
            let qd = nalgebra::DVector::from_column_slice(&self.qd[..self.n]);
            let v = self.jac.fixed_rows::<3>(0) * qd;
            t.tool_speed_m_s = Some(v.norm());
        }
        t.human = self.human;
        let mut k = 0;
        for &(id, kind) in &self.streams {
            let max_age_ns = self.dev.freshness_bound_ns(id).unwrap_or(u64::MAX);
            let last_rx_ns = match self.dev.staleness(id, now_ns) {
                None => Some(now_ns),
                Some(Staleness::Stale { age_ns }) => Some(now_ns.saturating_sub(age_ns)),
                Some(Staleness::NeverReceived) => None,
            };
            let stale = last_rx_ns.is_some_and(|t| t != now_ns);
            if let Some(was) = self.was_stale.get_mut(k) {
                if stale && !*was {
                    self.metrics.stale_events += 1;
                }
                *was = stale;
            }
            t.streams[k] = StreamStatus {
                kind,
                last_rx_ns,
                max_age_ns,
            };
            k += 1;
        }
        t.n_streams = k;
        t.overrun = std::mem::take(&mut self.overrun);
        t
    }

    /// One control tick at `now_ns`.
    pub fn tick(&mut self, now_ns: u64, tx: &mut impl Tx) {
        self.metrics.ticks += 1;
        if self.phase == Phase::Done {
            return;
        }
        // The reference for this tick.
        if let Phase::Running { since_ns } = self.phase {
            let mut t_s = now_ns.saturating_sub(since_ns) as f64 * 1e-9;
            let n = self.n;
            // First the approach from where the robot is to where the trajectory starts.
            if let Some(a) = &self.approach {
                if t_s < a.duration_s() {
                    let r = &mut self.reference;
                    if a.sample(t_s, &mut r.q[..n], &mut r.qd[..n], &mut r.qdd[..n])
                        .is_err()
                    {
                        r.qd = [0.0; MAX_JOINTS];
                        r.qdd = [0.0; MAX_JOINTS];
                    }
                    t_s = -1.0;
                } else {
                    t_s -= a.duration_s();
                }
            }
            if t_s < 0.0 {
                // Still approaching.
            } else if let Some(traj) = &self.traj {
                let d = traj.duration_s();
                let tt = if d > 0.0 && t_s < self.traj_total_s {
                    t_s % d
                } else {
                    d
                };
                let n = self.n;
                let r = &mut self.reference;
                if traj
                    .sample(tt, &mut r.q[..n], &mut r.qd[..n], &mut r.qdd[..n])
                    .is_err()
                {
                    r.qd = [0.0; MAX_JOINTS];
                    r.qdd = [0.0; MAX_JOINTS];
                }
            }
            if t_s >= self.traj_total_s || self.shutdown {
                self.phase = Phase::Finishing { since_ns: now_ns };
            }
            let _ = n;
        }
        let input = self.tick_input(now_ns);
        let action = self.sup.on_tick(&input, now_ns);
        // A stop decided on the tick (stale data, limits seen on the tick) is handled now.
        self.react(now_ns, now_ns, tx);

        match self.phase {
            Phase::WaitStreams => {
                self.apply_stop_action(&Action::Disable, now_ns, tx, false);
                if self.shutdown {
                    self.phase = Phase::Done;
                } else if self.all_fresh(now_ns) && self.sup.reset(now_ns).is_ok() {
                    self.phase = Phase::Resetting;
                }
            }
            Phase::Resetting => {
                if self.shutdown {
                    self.phase = Phase::Done;
                } else if matches!(self.sup.state(), SupervisorState::Stopped { .. }) {
                    // A fault during the healthy interval cancelled the reset.
                    self.apply_stop_action(&Action::Disable, now_ns, tx, false);
                    let cause = self.sup.reset_cancelled_by();
                    if self.metrics.tracking_n == 0 && cause != Some(FaultClass::EStop) {
                        // At start-up (drives never enabled) a passing fault, such as a late
                        // frame, only restarts the wait for fresh streams (bounded by the
                        // runtime's start-up timeout).
                        self.phase = Phase::WaitStreams;
                    } else {
                        // After a stop, or an E-stop: its clearing must not restart the robot by
                        // itself (a released E-stop is not a reset). Stop, and wait for an
                        // operator reset or end the run.
                        if self.metrics.tracking_n == 0 {
                            let why = cause.map_or("a fault", |c| c.name());
                            self.startup_abort = Some(format!(
                                "a fault during the start-up's healthy interval: {why}"
                            ));
                        }
                        self.phase = Phase::Stopped { since_ns: now_ns };
                    }
                } else if matches!(action, Action::Run) {
                    self.reference.q[..self.n].copy_from_slice(&self.q[..self.n]);
                    self.reference.qd = [0.0; MAX_JOINTS];
                    self.reference.qdd = [0.0; MAX_JOINTS];
                    self.phase = Phase::Enabling { since_ns: now_ns };
                } else {
                    self.apply_stop_action(&action, now_ns, tx, false);
                }
            }
            Phase::Enabling { .. } => {
                if self.shutdown {
                    self.phase = Phase::Finishing { since_ns: now_ns };
                } else {
                    let due = self
                        .last_enable_ns
                        .is_none_or(|t| now_ns.saturating_sub(t) >= ENABLE_REPEAT_NS);
                    if due {
                        for j in 0..self.n {
                            if self.drive[j] != DriveState::Enabled {
                                if let (Ok(f), Some(bus)) = (
                                    self.dev.drive_control(j, DriveCtrl::Enable),
                                    self.dev.drive_bus(j),
                                ) {
                                    self.send(tx, bus, &f, now_ns);
                                }
                            }
                        }
                        self.last_enable_ns = Some(now_ns);
                    }
                    self.track(CommandKind::Motion, now_ns, tx);
                    if self.drive[..self.n]
                        .iter()
                        .all(|d| *d == DriveState::Enabled)
                    {
                        self.approach = self.plan_approach();
                        self.phase = Phase::Running { since_ns: now_ns };
                    }
                }
            }
            Phase::Running { .. } => {
                let t0 = std::time::Instant::now();
                let state = self.joint_state();
                if self
                    .ctrl
                    .step(&state, &self.reference, self.period_s, &mut self.cmd)
                    .is_ok()
                {
                    match self.sup.gate(&self.cmd, CommandKind::Motion) {
                        Some(c) => {
                            self.cmd = c;
                            self.send_commands(tx, now_ns);
                        }
                        None => self.apply_stop_action(&action, now_ns, tx, false),
                    }
                } else {
                    self.send_control_all(tx, DriveCtrl::Disable, now_ns);
                }
                self.metrics.compute.record(t0.elapsed().as_nanos() as u64);
                for j in 0..self.n {
                    let e = (self.reference.q[j] - self.q[j]).abs();
                    self.metrics.tracking_sq_sum[j] += e * e;
                    self.metrics.tracking_max[j] = self.metrics.tracking_max[j].max(e);
                }
                self.metrics.tracking_n += 1;
            }
            Phase::Finishing { since_ns } => {
                if now_ns.saturating_sub(since_ns) < FINISH_HOLD_NS && matches!(action, Action::Run)
                {
                    self.reference.qd = [0.0; MAX_JOINTS];
                    self.reference.qdd = [0.0; MAX_JOINTS];
                    self.track(CommandKind::Motion, now_ns, tx);
                } else {
                    self.send_control_all(tx, DriveCtrl::Disable, now_ns);
                    self.phase = Phase::Done;
                }
            }
            Phase::Stopped { since_ns } => {
                self.apply_stop_action(&action, now_ns, tx, false);
                let settled = matches!(
                    self.sup.state(),
                    SupervisorState::Stopped { .. } | SupervisorState::Holding
                );
                let end = if self.wait_for_reset {
                    self.shutdown
                } else {
                    (settled && now_ns.saturating_sub(since_ns) > FINISH_HOLD_NS) || self.shutdown
                };
                if end {
                    if !matches!(self.sup.state(), SupervisorState::Stopped { .. }) {
                        self.send_control_all(tx, DriveCtrl::Disable, now_ns);
                    }
                    self.ended_by_stop = true;
                    self.phase = Phase::Done;
                }
            }
            Phase::Done => {}
        }
        // The gateway's heartbeat, which the drives watch.
        if let Some(p) = self.hb_period_ns {
            if self
                .last_hb_ns
                .is_none_or(|t| now_ns.saturating_sub(t) >= p)
            {
                let state = if matches!(self.phase, Phase::Running { .. } | Phase::Enabling { .. })
                {
                    NmtState::Operational
                } else {
                    NmtState::PreOperational
                };
                if let (Ok(f), Some(bus)) =
                    (self.dev.gateway_heartbeat(state), self.dev.heartbeat_bus())
                {
                    self.send(tx, bus, &f, now_ns);
                }
                self.last_hb_ns = Some(now_ns);
            }
        }
    }

    /// A quintic from the current position to the trajectory's start, at a quarter of each
    /// joint's velocity limit on average (a quintic peaks at 1.875× its mean speed); none when
    /// the robot is already there.
    fn plan_approach(&self) -> Option<Quintic> {
        if self.start_q.len() != self.n {
            return None;
        }
        let q = &self.q[..self.n];
        let t = (0..self.n)
            .map(|j| (self.start_q[j] - q[j]).abs() / (0.25 * self.vel_limit[j]).max(1e-3))
            .fold(0.0, f64::max);
        if t < 0.02 {
            return None;
        }
        Quintic::new(q, &self.start_q, t.max(0.5)).ok()
    }

    /// The category of the worst stop of the run, if any.
    pub fn worst_stop(&self) -> Option<(StopCategory, bool)> {
        let stops = self.sup.stops();
        let estop = stops
            .iter()
            .any(|s| s.cause.class == crate::safety::FaultClass::EStop);
        stops
            .iter()
            .map(|s| s.category)
            .min_by_key(|c| c.number())
            .map(|c| (c, estop))
    }
}
