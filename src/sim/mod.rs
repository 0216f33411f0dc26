//! The simulated robot: dynamics, emulated drives and sensors, fault injection.
//!
//! [`SimRobot`] is the device side of the robot as a pure, steppable core: no I/O and no clock
//! reads. [`SimRobot::on_frame`] takes the frames the gateway sends (drive commands and control
//! frames); [`SimRobot::step_events`] (or [`SimRobot::step`] for frames only) advances the
//! physics to a given time and emits every frame and bus error due by then. [`runner`] drives
//! it in real time from a bus with a [`crate::clock::Clock`]. The gateway's frames are decoded
//! by the device layer's [`crate::devices::sim_side::CommandDecoder`]; sensor frames are
//! encoded here (Database::encode, then the CRC), because fault injection works on each
//! signal's raw value (invalid raw patterns, stuck values, saturation).
//!
//! - **Dynamics**: the configured [`RobotModel`] integrated with classic RK4 at
//!   [`SimOptions::physics_hz`] (default 4 kHz), the drive torques (and any contact force) held
//!   constant over each step, from q = 0 or [`SimOptions::q0_rad`].
//! - **Drives** (robot.dbc `DriveCmd_Jn`, `DriveCtrl_Jn`, `DriveStatus_Jn`): disabled at start;
//!   `Enable` enables a drive that is not faulted, `Disable` disables it, `ClearFault` clears a
//!   fault (to disabled). An enabled drive applies the MIT law
//!   τ = kp (p* − p) + kd (v* − v) + τff (joint side, N·m) clamped to `torque_limit_nm`, using
//!   the last command (zero until one arrives); a disabled or faulted drive applies 0. Only
//!   motion commands feed the watchdog: no command for `watchdog_ms` while enabled latches
//!   fault CommandTimeout (3) until `ClearFault`. The status frame reports state, fault,
//!   position, velocity, phase current τ / (kt · gear) and 30 °C.
//! - **Sensors**, at the role's `rate_hz` or else the message's DBC cycle time, quantised by
//!   the DBC scaling, with seeded noise and bias ([`rng::SplitMix64`]; both scaled by
//!   [`SimOptions::noise_scale`]), alive counters
//!   advancing by one per frame and CRC-8 by [`crate::devices::e2e::frame_crc`]:
//!   encoders (counts = round(q / rad_per_count) + zero_offset_counts, wrapped to the counter
//!   width: motor side, ×4, so q · gear · 4 · lines / 2π), joint torque sensors (the drive's
//!   torque, σ 0.02 N·m, bias ≤ 0.05 N·m), the IMU on its link (accelerometer: the specific
//!   force Rᵀ (a_p − g) of the mount point, i.e. gravity plus centripetal and tangential
//!   acceleration, book §7.2.6 (7.9)–(7.11), reading +g upwards at rest; bias ≤ 0.05 m/s²,
//!   σ 0.02 m/s²; gyro: the link's angular velocity Rᵀ ω in the link frame, bias ≤ 5 mrad/s,
//!   σ 2 mrad/s; magnetometer, when configured: [`EARTH_FIELD_UT`] in the link frame, σ 0.3 µT),
//!   the F/T sensor at the tool (the force the environment exerts on the tool,
//!   in the tool frame, plus the tool's weight; σ 0.05 N, 2 mN·m), drive heartbeats
//!   (Operational), the E-stop node (released) and the human-distance sensor (5 m).
//! - **Environment**: an optional spring wall ([`Wall`], [`SimRobot::set_wall`]) and the
//!   faults of [`fault`] (contact force, a person approaching, E-stop, ...).
//!
//! Nothing here panics on any input; frames that cannot be decoded are counted in
//! [`SimStats`]. Frames emitted by the core are stamped with their emission time; buses
//! restamp them on send.
//!
//! The core is split by concern: `build` constructs the robot from the config, `physics`
//! integrates a step, `drives` emulates the drives (commands, watchdog, MIT law, injected
//! drive and bus faults), `sensors` samples the streams and emits their frames; `stream`
//! holds the stream definitions and frame encoding.

// Joint loops index several per-joint arrays at once.
#![allow(clippy::needless_range_loop)]

mod build;
mod drives;
pub mod fault;
mod physics;
pub mod rng;
pub mod runner;
mod sensors;
mod stream;

use nalgebra::{Matrix6xX, Unit, Vector3};

use crate::can::{BusEvent, CanId, Frame};
use crate::dbc::Database;
use crate::devices::DriveFaultCode;
use crate::devices::Roles;
use crate::devices::sim_side::CommandDecoder;
use crate::joints::MAX_JOINTS;
use crate::model::{ModelConfig, ModelError, RobotModel};

use drives::Drive;
pub use fault::{Fault, FaultSpecError, InjectedFault, SimStream, SimStreamError};

/// What the simulated robot is built from: the device layer's roles (the frames it sends and
/// the commands it obeys, each drive's watchdog and torque limit, each encoder's conversion)
/// and the robot model's parameters (for the direction of gravity). `config` builds it.
#[derive(Debug, Clone)]
pub struct SimSpec {
    /// The roles, as the device layer resolves them.
    pub roles: Roles,
    /// The `[model]` section.
    pub model: ModelConfig,
}
use rng::SplitMix64;
use sensors::{FtMount, Imu};
use stream::Stream;

/// Why a simulated robot could not be built, or a fault not added.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// The config or DBC does not fit: the config key and what is wrong.
    #[error("{key}: {what}")]
    Config { key: String, what: String },
    /// A fault names something the robot does not have.
    #[error("fault {fault}: {what}")]
    Fault { fault: String, what: String },
    /// The model refused.
    #[error("model: {0}")]
    Model(#[from] ModelError),
}

fn cfg_err(key: impl Into<String>, what: impl Into<String>) -> SimError {
    SimError::Config {
        key: key.into(),
        what: what.into(),
    }
}

/// Options of the simulation beyond the config file.
#[derive(Clone, Debug, PartialEq)]
pub struct SimOptions {
    /// Physics rate, Hz, in [1000, 100000]; default 4000 (RK4).
    pub physics_hz: f64,
    /// Initial joint positions, rad; default all zero.
    pub q0_rad: Option<Vec<f64>>,
    /// Scale of every sensor's noise σ and bias bound, finite and ≥ 0: 1 (the default) is the
    /// noise the module docs give, 0 none at all (the readings are the quantised truth, and no
    /// random number is drawn). Quantisation is always there.
    pub noise_scale: f64,
    /// Distance of the human-distance sensor's person when no fault brings one closer, m
    /// (finite and ≥ 0; default 5).
    pub far_distance_m: f64,
    /// The base's tilt, rad: a rotation about its x axis (roll), then about its y axis (pitch),
    /// each within ±[`MAX_BASE_TILT_RAD`]; default level. Gravity in the base frame becomes
    /// R⁻¹ g for R = Rx(roll)·Ry(pitch) (the base's orientation in the world), in the physics
    /// and in what the IMU and the F/T sensor read: an arm on a slope or a mobile base. It
    /// needs a model whose gravity vector can be set (a URDF chain).
    pub base_tilt_rad: [f64; 2],
}

/// The largest base tilt [`SimOptions::base_tilt_rad`] takes, rad (about 29°).
pub const MAX_BASE_TILT_RAD: f64 = 0.5;

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            physics_hz: 4000.0,
            q0_rad: None,
            noise_scale: 1.0,
            far_distance_m: 5.0,
            base_tilt_rad: [0.0, 0.0],
        }
    }
}

/// Deceleration of a joint's holding brake, rad/s².
pub const BRAKE_DECEL_RAD_S2: f64 = 40.0;

/// The Earth's magnetic field the magnetometer sees, base frame, µT (a mid-latitude field).
pub const EARTH_FIELD_UT: Vector3<f64> = Vector3::new(20.0, 0.0, -44.0);

/// Walking speed of the simulated person, m/s (ISO 13855's 1.6 m/s).
pub const HUMAN_SPEED_M_S: f64 = 1.6;

/// Drive states as the status frame's `State_Jn` reports them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SimDriveState {
    Disabled = 0,
    Enabled = 1,
    Fault = 2,
}

/// A flat spring wall: the half-space `(p − point) · normal < 0` is solid. A tool point inside
/// it feels `normal · (k · depth − c · (v · normal))`, never pulling.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wall {
    /// A point of the surface, base frame, m.
    pub point_m: Vector3<f64>,
    /// Unit normal pointing out of the wall, base frame.
    pub normal: Unit<Vector3<f64>>,
    /// Stiffness, N/m.
    pub stiffness_n_m: f64,
    /// Damping, N·s/m.
    pub damping_n_s_m: f64,
}

/// Counters of what the simulation did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SimStats {
    /// Physics steps taken.
    pub steps: u64,
    /// Frames emitted (after drop, delay and bus-off).
    pub frames: u64,
    /// Bus error events emitted.
    pub bus_errors: u64,
    /// Command or control frames received and used.
    pub commands: u64,
    /// Received frames of our command IDs that did not decode (wrong length).
    pub rx_errors: u64,
    /// Frames that could not be encoded (should stay 0).
    pub encode_errors: u64,
    /// Physics steps where the model failed (the state was held).
    pub model_errors: u64,
    /// Delayed frames lost because too many were waiting.
    pub delay_overflows: u64,
}

/// The simulated robot (see the module docs).
pub struct SimRobot {
    model: std::sync::Arc<dyn RobotModel>,
    n: usize,
    dt_ns: u64,
    t0_ns: Option<u64>,
    t_ns: u64,
    q: [f64; MAX_JOINTS],
    qd: [f64; MAX_JOINTS],
    /// Total joint torque of the last step (drives plus contact), N·m.
    tau_total: [f64; MAX_JOINTS],
    gravity: Vector3<f64>,
    drives: Vec<Drive>,
    /// The gateway's frames, decoded by the device layer's sim-side decoder.
    commands: CommandDecoder,
    /// Index into `cfg.buses` of the bus the robot is on (its first joint's).
    bus: usize,
    rx_ids: Vec<CanId>,
    streams: Vec<Stream>,
    faults: Vec<Fault>,
    was_active: Vec<bool>,
    next_error_ns: u64,
    rng: SplitMix64,
    /// [`SimOptions::noise_scale`].
    noise: f64,
    imu: Option<Imu>,
    /// The F/T sensor's mounting, the tool it carries and its bias.
    ft: FtMount,
    wall: Option<Wall>,
    /// Force on the tool from the environment, base frame, N.
    f_ext: Vector3<f64>,
    jac: Matrix6xX<f64>,
    far_m: f64,
    human_m: f64,
    human_speed: f64,
    delayed: Vec<(u64, Frame)>,
    /// Profile drives' frames to send, in order: (due, joint, frame).
    replies: Vec<(u64, usize, Frame)>,
    stats: SimStats,
}

impl std::fmt::Debug for SimRobot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimRobot")
            .field("dof", &self.n)
            .field("t_ns", &self.t_ns)
            .field("streams", &self.streams.len())
            .finish_non_exhaustive()
    }
}

impl SimRobot {
    /// A robot for `spec` with the default [`SimOptions`]; `seed` fixes all noise and biases.
    pub fn new(
        spec: &SimSpec,
        model: Box<dyn RobotModel>,
        db: &Database,
        seed: u64,
    ) -> Result<Self, SimError> {
        Self::with_options(spec, model, db, seed, SimOptions::default())
    }

    /// Adds a fault; refused when it names a joint or stream the robot does not have.
    pub fn add_fault(&mut self, f: Fault) -> Result<(), SimError> {
        let bad = |what: String| SimError::Fault {
            fault: format!("{:?}", f.kind),
            what,
        };
        let profile_status = |s: SimStream| match s {
            SimStream::Status(j) => self.drives.get(j).is_some_and(|d| d.profile.is_some()),
            _ => false,
        };
        if let Some(s) = f.stream()
            && !self.streams.iter().any(|x| x.id == s)
            && !profile_status(s)
        {
            return Err(bad(format!("this robot has no stream {s}")));
        }
        match f.kind {
            InjectedFault::DriveFault { joint, .. } if joint >= self.n => {
                return Err(bad(format!("this robot has joints 1..={}", self.n)));
            }
            InjectedFault::Human { distance_m } if !distance_m.is_finite() || distance_m < 0.0 => {
                return Err(bad("the distance must be finite and ≥ 0".into()));
            }
            InjectedFault::Contact { force_n } if !force_n.is_finite() => {
                return Err(bad("the force must be finite".into()));
            }
            InjectedFault::Slip { joint, .. }
                if !self
                    .streams
                    .iter()
                    .any(|x| x.id == SimStream::Encoder(joint)) =>
            {
                return Err(bad(format!(
                    "this robot has no stream encoder{}",
                    joint + 1
                )));
            }
            InjectedFault::StuckGyro if self.imu.is_none() => {
                return Err(bad("this robot has no IMU".into()));
            }
            _ => {}
        }
        self.faults.push(f);
        self.was_active.push(false);
        Ok(())
    }

    /// Parses a `--fault` SPEC and adds it.
    pub fn add_fault_spec(&mut self, spec: &str) -> Result<(), SimError> {
        let f = fault::parse(spec).map_err(|e| SimError::Fault {
            fault: spec.to_string(),
            what: format!("{}: {}", e.part, e.what),
        })?;
        self.add_fault(f).map_err(|e| match e {
            SimError::Fault { what, .. } => SimError::Fault {
                fault: spec.to_string(),
                what,
            },
            other => other,
        })
    }

    /// Puts a spring wall in front of the tool (or removes it).
    pub fn set_wall(&mut self, wall: Option<Wall>) {
        self.wall = wall;
    }

    /// Joint positions, rad.
    pub fn q(&self) -> &[f64] {
        &self.q[..self.n]
    }

    /// Joint velocities, rad/s.
    pub fn qd(&self) -> &[f64] {
        &self.qd[..self.n]
    }

    /// Physics time, ns (the clock's time of the last step).
    pub fn time_ns(&self) -> u64 {
        self.t_ns
    }

    /// Physics step, ns.
    pub fn dt_ns(&self) -> u64 {
        self.dt_ns
    }

    /// State and fault code of drive `joint` (0-based).
    pub fn drive(&self, joint: usize) -> Option<(SimDriveState, DriveFaultCode)> {
        self.drives.get(joint).map(|d| (d.state, d.fault))
    }

    /// The torque drive `joint` applied in the last step, N·m.
    pub fn drive_torque_nm(&self, joint: usize) -> Option<f64> {
        self.drives.get(joint).map(|d| d.tau_nm)
    }

    /// The force of the environment on the tool in the last step, base frame, N.
    pub fn contact_force_n(&self) -> Vector3<f64> {
        self.f_ext
    }

    /// The simulated person's distance, m.
    pub fn human_distance_m(&self) -> f64 {
        self.human_m
    }

    /// What happened so far.
    pub fn stats(&self) -> SimStats {
        self.stats
    }

    /// The CAN IDs the robot listens to (drive commands and control frames).
    pub fn rx_ids(&self) -> impl Iterator<Item = CanId> + '_ {
        self.rx_ids.iter().copied()
    }

    /// When the next frame is due, ns (for a runner's sleep).
    pub fn next_due_ns(&self) -> u64 {
        let s = self
            .streams
            .iter()
            .map(|s| s.next_ns)
            .min()
            .unwrap_or(u64::MAX);
        let d = self.delayed.iter().map(|d| d.0).min().unwrap_or(u64::MAX);
        let r = self.replies.first().map_or(u64::MAX, |r| r.0);
        let next_step = self.t_ns.saturating_add(self.dt_ns);
        // Profile drives answer on the next step and keep their watchdog and streams on
        // every step: a robot made of them is due every step.
        let profiles = if self.drives.iter().any(|d| d.profile.is_some()) {
            next_step
        } else {
            u64::MAX
        };
        let base = self.t0_ns.unwrap_or(0);
        s.saturating_add(base)
            .min(d)
            .min(r)
            .min(profiles)
            .max(next_step)
    }

    fn start(&mut self, now_ns: u64) {
        if self.t0_ns.is_none() {
            self.t0_ns = Some(now_ns);
            self.t_ns = now_ns;
            self.next_error_ns = 0;
        }
    }

    /// Takes a frame the gateway sent, received at `now_ns` on the robot's bus, or, for a
    /// robot whose config buses share one link (the in-process bus), on the bus that expects
    /// its ID. Frames of other IDs, and the gateway's heartbeat, are ignored.
    pub fn on_frame(&mut self, frame: &Frame, now_ns: u64) {
        self.start(now_ns);
        if self.profile_frame(None, frame, now_ns) {
            return;
        }
        let bus = self.commands.bus_of(frame.id()).unwrap_or(self.bus);
        self.on_frame_on(bus, frame, now_ns);
    }

    /// The acceptance filters of every frame the robot listens to: its DBC drives' command and
    /// control IDs, and what its profile drives accept.
    pub fn rx_filters(&self) -> Vec<crate::can::Filter> {
        let exact = self.rx_ids.iter().map(|&id| (id, u32::MAX));
        let profiles = self
            .drives
            .iter()
            .filter_map(|d| d.profile.as_ref())
            .flat_map(|p| p.drive.rx_ids());
        exact
            .chain(profiles)
            .map(|(id, mask)| crate::can::Filter {
                id: id.raw(),
                mask: mask & if id.is_extended() { 0x1FFF_FFFF } else { 0x7FF },
                extended: id.is_extended(),
                inverted: false,
            })
            .collect()
    }

    /// [`SimRobot::on_frame`] for a frame received on bus `bus` (an index into `cfg.buses`),
    /// for a robot wired to several buses at once (the lockstep pair).
    pub fn on_frame_on(&mut self, bus: usize, frame: &Frame, now_ns: u64) {
        self.start(now_ns);
        if self.profile_frame(Some(bus), frame, now_ns) {
            return;
        }
        let cmd = match self.commands.decode(bus, frame) {
            None => return,
            Some(Err(_)) => {
                self.stats.rx_errors += 1;
                return;
            }
            Some(Ok(c)) => c,
        };
        self.take_command(cmd, now_ns);
    }

    /// Advances to `now_ns` and hands every frame due to `out`. Bus error events (from the
    /// `errors`, `passive` and `busoff` faults) are left out: use [`SimRobot::step_events`]
    /// to get them too.
    pub fn step(&mut self, now_ns: u64, out: &mut impl FnMut(Frame)) {
        self.step_events(now_ns, &mut |ev| {
            if let BusEvent::Frame(f) = ev {
                out(f);
            }
        });
    }

    /// Advances the physics to `now_ns` in fixed steps and hands every frame and bus error
    /// due by then to `out`, in time order. The first call (or the first `on_frame`) sets
    /// the start time that fault times count from.
    pub fn step_events(&mut self, now_ns: u64, out: &mut impl FnMut(BusEvent)) {
        self.start(now_ns);
        while self.t_ns.saturating_add(self.dt_ns) <= now_ns {
            self.t_ns += self.dt_ns;
            let t = self.t_ns;
            let rel = t - self.t0_ns.unwrap_or(t);
            self.update_faults(rel, t, out);
            self.physics(t, rel);
            self.emit(t, rel, out);
        }
    }

    fn active(&self, rel: u64, pred: impl Fn(&InjectedFault) -> bool) -> bool {
        self.faults.iter().any(|f| f.active(rel) && pred(&f.kind))
    }
}

#[cfg(test)]
mod tests;
