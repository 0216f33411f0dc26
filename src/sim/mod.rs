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
//!   the DBC scaling, with seeded noise and bias ([`rng::SplitMix64`]), alive counters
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

// Joint loops index several per-joint arrays at once.
#![allow(clippy::needless_range_loop)]

pub mod fault;
pub mod rng;
pub mod runner;
mod stream;

use nalgebra::{Isometry3, Matrix6xX, Point3, Unit, UnitQuaternion, Vector3};

use crate::can::error::{class, ctrl, prot};
use crate::can::{BusError, BusEvent, CanId, Frame};
use crate::config::ConfigFile;
use crate::dbc::Database;
use crate::devices::sim_side::{CommandDecoder, DecodedCommand};
use crate::devices::{DriveCtrl, DriveFaultCode};
use crate::fusion::encoder::EncoderKind;
use crate::joints::MAX_JOINTS;
use crate::model::{ModelConfig, ModelError, RobotModel};

pub use fault::{Fault, FaultSpecError, InjectedFault, SimStream, SimStreamError};
use rng::SplitMix64;
use stream::{
    Source, Stream, alive_of, beyond_range, crc_byte, dbc_bounds, invalid_value, msg, opt_sig,
    period_ns, sig,
};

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
    /// Sensor noise and bias (quantisation is always there); default on.
    pub noise: bool,
    /// Distance of the human-distance sensor's person when no fault brings one closer, m.
    pub far_distance_m: f64,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            physics_hz: 4000.0,
            q0_rad: None,
            noise: true,
            far_distance_m: 5.0,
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

/// A drive's last motion command: the terms of the MIT law.
#[derive(Clone, Copy, Debug, Default)]
struct MitCommand {
    p_rad: f64,
    v_rad_s: f64,
    kp: f64,
    kd: f64,
    tff_nm: f64,
}

#[derive(Clone, Debug)]
struct Drive {
    state: SimDriveState,
    fault: DriveFaultCode,
    cmd: MitCommand,
    last_cmd_ns: u64,
    watchdog_ns: u64,
    limit_nm: f64,
    /// Joint N·m per phase A: kt · gear.
    nm_per_a: f64,
    tau_nm: f64,
}

#[derive(Clone, Debug)]
struct Imu {
    link: usize,
    pos_m: Vector3<f64>,
    accel_bias: Vector3<f64>,
    gyro_bias: Vector3<f64>,
}

/// The simulated robot (see the module docs).
pub struct SimRobot {
    model: Box<dyn RobotModel>,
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
    noise: bool,
    imu: Option<Imu>,
    tool_mass_kg: f64,
    wall: Option<Wall>,
    /// Force on the tool from the environment, base frame, N.
    f_ext: Vector3<f64>,
    jac: Matrix6xX<f64>,
    far_m: f64,
    human_m: f64,
    human_speed: f64,
    delayed: Vec<(u64, Frame)>,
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
    /// A robot for `cfg` with the default [`SimOptions`]; `seed` fixes all noise and biases.
    pub fn new(
        cfg: &ConfigFile,
        model: Box<dyn RobotModel>,
        db: &Database,
        seed: u64,
    ) -> Result<Self, SimError> {
        Self::with_options(cfg, model, db, seed, SimOptions::default())
    }

    /// A robot for `cfg` with `opts`.
    pub fn with_options(
        cfg: &ConfigFile,
        model: Box<dyn RobotModel>,
        db: &Database,
        seed: u64,
        opts: SimOptions,
    ) -> Result<Self, SimError> {
        let n = model.dof();
        if n != cfg.joints.len() || n == 0 || n > MAX_JOINTS {
            return Err(cfg_err(
                "joint",
                format!("the model has {n} joints, the config {}", cfg.joints.len()),
            ));
        }
        if !(opts.physics_hz.is_finite() && (1000.0..=100_000.0).contains(&opts.physics_hz)) {
            return Err(cfg_err(
                "physics_hz",
                format!("{} Hz is not in [1000, 100000]", opts.physics_hz),
            ));
        }
        let mut q = [0.0; MAX_JOINTS];
        if let Some(q0) = &opts.q0_rad {
            if q0.len() != n || q0.iter().any(|x| !x.is_finite()) {
                return Err(cfg_err("q0_rad", format!("needs {n} finite values")));
            }
            q[..n].copy_from_slice(q0);
        }
        let dt_ns = (1e9 / opts.physics_hz).round() as u64;
        let mut rng = SplitMix64::new(seed);
        let noise = opts.noise;
        let mut bias = |a: f64| if noise { rng.symmetric(a) } else { 0.0 };
        let mut drives = Vec::with_capacity(n);
        let mut rx_ids = Vec::new();
        let mut streams = Vec::new();
        for (j, jc) in cfg.joints.iter().enumerate() {
            let k = format!("joint[{j}] ({})", jc.name);
            let d = &jc.drive;
            let wd = d.watchdog_ms;
            let limit = d.torque_limit_nm;
            if !(wd.is_finite() && wd > 0.0 && limit.is_finite() && limit > 0.0) {
                return Err(cfg_err(
                    format!("{k}.drive"),
                    "watchdog_ms and torque_limit_nm must be finite and > 0",
                ));
            }
            drives.push(Drive {
                state: SimDriveState::Disabled,
                fault: DriveFaultCode::None,
                cmd: MitCommand::default(),
                last_cmd_ns: 0,
                watchdog_ns: (wd * 1e6).round() as u64,
                limit_nm: d.torque_limit_nm,
                nm_per_a: d.torque_constant_nm_a * d.gear_ratio,
                tau_nm: 0.0,
            });
            for (ck, name) in [
                (format!("{k}.drive.command"), &d.command.message),
                (format!("{k}.drive.control"), &d.control.message),
            ] {
                rx_ids.push(msg(db, &ck, name)?.id);
            }
            // Encoder.
            let e = &jc.encoder;
            let ek = format!("{k}.encoder");
            let params = e
                .sensor
                .validate()
                .map_err(|err| cfg_err(&ek, err.to_string()))?;
            let m = msg(db, &ek, &e.message)?;
            let counts = sig(m, &ek, &e.counts)?;
            let bits = match e.sensor.kind {
                EncoderKind::Incremental => e.sensor.counter_bits.unwrap_or(32),
                EncoderKind::Absolute => e.sensor.bits.unwrap_or(32),
            }
            .clamp(1, 32);
            streams.push(Stream::new(
                SimStream::Encoder(j),
                Source::Encoder {
                    j,
                    counts,
                    rad_per_count: params.rad_per_count(),
                    offset: e.sensor.zero_offset_counts,
                    bits: u32::from(bits),
                    gray: e.sensor.kind == EncoderKind::Absolute && e.sensor.gray,
                },
                m,
                period_ns(e.rate_hz, m, &ek)?,
                alive_of(m, &ek, e.alive.as_ref())?,
                crc_byte(m, &ek, e.crc.as_ref())?,
                vec![counts],
            ));
            // Drive status.
            let s = &d.status;
            let sk = format!("{k}.drive.status");
            let m = msg(db, &sk, &s.message)?;
            let (state, fault, pos, vel, cur) = (
                sig(m, &sk, &s.state)?,
                sig(m, &sk, &s.fault)?,
                sig(m, &sk, &s.position)?,
                sig(m, &sk, &s.velocity)?,
                sig(m, &sk, &s.current)?,
            );
            let temp = opt_sig(m, &sk, s.temperature.as_ref())?;
            streams.push(Stream::new(
                SimStream::Status(j),
                Source::Status {
                    j,
                    state,
                    fault,
                    pos,
                    vel,
                    cur,
                    temp,
                },
                m,
                period_ns(s.rate_hz, m, &sk)?,
                None,
                None,
                vec![pos, vel, cur],
            ));
            if let Some(ts) = &jc.torque_sensor {
                let tk = format!("{k}.torque_sensor");
                let m = msg(db, &tk, &ts.message)?;
                let torque = sig(m, &tk, &ts.torque)?;
                streams.push(Stream::new(
                    SimStream::Torque(j),
                    Source::Torque {
                        j,
                        torque,
                        bias: bias(0.05),
                    },
                    m,
                    period_ns(ts.rate_hz, m, &tk)?,
                    alive_of(m, &tk, ts.alive.as_ref())?,
                    crc_byte(m, &tk, ts.crc.as_ref())?,
                    vec![torque],
                ));
            }
        }
        let mut imu = None;
        if let Some(ic) = &cfg.imu {
            let [x, y, z] = ic.position_m;
            imu = Some(Imu {
                link: ic.link,
                pos_m: Vector3::new(x, y, z),
                accel_bias: Vector3::new(bias(0.05), bias(0.05), bias(0.05)),
                gyro_bias: Vector3::new(bias(0.005), bias(0.005), bias(0.005)),
            });
            model
                .link_pose(&q[..n], ic.link)
                .map_err(|e| cfg_err("imu.link", e.to_string()))?;
            let parts = [
                Some(("imu.accel", &ic.accel, 0)),
                Some(("imu.gyro", &ic.gyro, 1)),
                ic.mag.as_ref().map(|m| ("imu.mag", m, 2)),
            ];
            for (part, v3, which) in parts.into_iter().flatten() {
                let m = msg(db, part, &v3.message)?;
                let xyz = [
                    sig(m, part, &v3.x)?,
                    sig(m, part, &v3.y)?,
                    sig(m, part, &v3.z)?,
                ];
                streams.push(Stream::new(
                    SimStream::Imu,
                    match which {
                        0 => Source::Accel(xyz),
                        1 => Source::Gyro(xyz),
                        _ => Source::Mag(xyz),
                    },
                    m,
                    period_ns(v3.rate_hz, m, part)?,
                    alive_of(m, part, v3.alive.as_ref())?,
                    crc_byte(m, part, v3.crc.as_ref())?,
                    xyz.to_vec(),
                ));
            }
        }
        let mut tool_mass_kg = 0.0;
        if let Some(ft) = &cfg.ft {
            tool_mass_kg = ft.tool_mass_kg;
            for (part, p, is_force) in [
                ("ft.force", &ft.force, true),
                ("ft.torque", &ft.torque, false),
            ] {
                let m = msg(db, part, &p.message)?;
                let xyz = [
                    sig(m, part, &p.x)?,
                    sig(m, part, &p.y)?,
                    sig(m, part, &p.z)?,
                ];
                streams.push(Stream::new(
                    SimStream::Ft,
                    if is_force {
                        Source::FtForce(xyz)
                    } else {
                        Source::FtTorque(xyz)
                    },
                    m,
                    period_ns(p.rate_hz, m, part)?,
                    alive_of(m, part, Some(&p.counter))?,
                    None,
                    xyz.to_vec(),
                ));
            }
        }
        if let Some(es) = &cfg.estop {
            let m = msg(db, "estop", &es.message)?;
            let pressed = sig(m, "estop", &es.pressed)?;
            let inv = opt_sig(m, "estop", es.pressed_inv.as_ref())?;
            let mut data = vec![pressed];
            data.extend(inv);
            streams.push(Stream::new(
                SimStream::EStop,
                Source::EStop { pressed, inv },
                m,
                period_ns(es.rate_hz, m, "estop")?,
                alive_of(m, "estop", es.alive.as_ref())?,
                crc_byte(m, "estop", es.crc.as_ref())?,
                data,
            ));
        }
        if let Some(ds) = &cfg.distance {
            let m = msg(db, "distance", &ds.message)?;
            let dist = sig(m, "distance", &ds.distance)?;
            let speed = opt_sig(m, "distance", ds.approach_speed.as_ref())?;
            let valid = opt_sig(m, "distance", ds.valid.as_ref())?;
            let mut data = vec![dist];
            data.extend(speed);
            streams.push(Stream::new(
                SimStream::Distance,
                Source::Distance { dist, speed, valid },
                m,
                period_ns(ds.rate_hz, m, "distance")?,
                alive_of(m, "distance", ds.alive.as_ref())?,
                crc_byte(m, "distance", ds.crc.as_ref())?,
                data,
            ));
        }
        for (i, hb) in cfg.heartbeats.iter().enumerate() {
            let hk = format!("heartbeat[{i}]");
            let m = msg(db, &hk, &hb.message)?;
            let state = sig(m, &hk, &hb.state)?;
            streams.push(Stream::new(
                SimStream::Heartbeat(i),
                Source::Heartbeat { state },
                m,
                period_ns(None, m, &hk)?,
                alive_of(m, &hk, hb.counter.as_ref())?,
                None,
                vec![state],
            ));
        }
        // Phases: stream i starts i physics steps after the start, so frames spread out.
        for (i, s) in streams.iter_mut().enumerate() {
            s.next_ns = (i as u64 * dt_ns) % s.period_ns.max(1);
        }
        let commands =
            CommandDecoder::new(cfg, db).map_err(|e| cfg_err("joint.drive", e.to_string()))?;
        let bus_name = cfg.joints.first().map(|j| j.bus.as_str()).unwrap_or("");
        let bus = cfg
            .buses
            .iter()
            .position(|b| b.name == bus_name)
            .ok_or_else(|| cfg_err("joint[0].bus", format!("no [[bus]] named '{bus_name}'")))?;
        let gravity = match &cfg.model {
            ModelConfig::TwoLink(p) => Vector3::new(0.0, -p.gravity_m_s2, 0.0),
            ModelConfig::Urdf(u) => {
                let [x, y, z] = u.gravity_m_s2.unwrap_or([0.0, 0.0, -9.81]);
                Vector3::new(x, y, z)
            }
        };
        let far = if opts.far_distance_m.is_finite() && opts.far_distance_m >= 0.0 {
            opts.far_distance_m
        } else {
            5.0
        };
        Ok(SimRobot {
            n,
            dt_ns,
            t0_ns: None,
            t_ns: 0,
            q,
            qd: [0.0; MAX_JOINTS],
            tau_total: [0.0; MAX_JOINTS],
            gravity,
            drives,
            commands,
            bus,
            rx_ids,
            streams,
            faults: Vec::new(),
            was_active: Vec::new(),
            next_error_ns: 0,
            rng,
            noise,
            imu,
            tool_mass_kg,
            wall: None,
            f_ext: Vector3::zeros(),
            jac: Matrix6xX::zeros(n),
            far_m: far,
            human_m: far,
            human_speed: 0.0,
            delayed: Vec::with_capacity(256),
            stats: SimStats::default(),
            model,
        })
    }

    /// Adds a fault; refused when it names a joint or stream the robot does not have.
    pub fn add_fault(&mut self, f: Fault) -> Result<(), SimError> {
        let bad = |what: String| SimError::Fault {
            fault: format!("{:?}", f.kind),
            what,
        };
        if let Some(s) = f.stream()
            && !self.streams.iter().any(|x| x.id == s)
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
        let base = self.t0_ns.unwrap_or(0);
        s.saturating_add(base)
            .min(d)
            .max(self.t_ns.saturating_add(self.dt_ns))
    }

    fn start(&mut self, now_ns: u64) {
        if self.t0_ns.is_none() {
            self.t0_ns = Some(now_ns);
            self.t_ns = now_ns;
            self.next_error_ns = 0;
        }
    }

    /// Takes a frame the gateway sent, received at `now_ns` (on the robot's bus). Frames of
    /// other IDs, and the gateway's heartbeat, are ignored.
    pub fn on_frame(&mut self, frame: &Frame, now_ns: u64) {
        self.on_frame_on(self.bus, frame, now_ns);
    }

    /// [`SimRobot::on_frame`] for a frame received on bus `bus` (an index into `cfg.buses`),
    /// for a robot wired to several buses at once (the lockstep pair).
    pub fn on_frame_on(&mut self, bus: usize, frame: &Frame, now_ns: u64) {
        self.start(now_ns);
        let cmd = match self.commands.decode(bus, frame) {
            None => return,
            Some(Err(_)) => {
                self.stats.rx_errors += 1;
                return;
            }
            Some(Ok(c)) => c,
        };
        match cmd {
            DecodedCommand::Drive {
                joint,
                pos_rad,
                vel_rad_s,
                kp,
                kd,
                torque_nm,
            } => {
                let Some(d) = self.drives.get_mut(joint) else {
                    return;
                };
                self.stats.commands += 1;
                let c = MitCommand {
                    p_rad: pos_rad,
                    v_rad_s: vel_rad_s,
                    kp,
                    kd,
                    tff_nm: torque_nm,
                };
                if [c.p_rad, c.v_rad_s, c.kp, c.kd, c.tff_nm]
                    .iter()
                    .all(|x| x.is_finite())
                {
                    d.cmd = c;
                    d.last_cmd_ns = now_ns;
                }
            }
            DecodedCommand::Control { joint, ctrl, .. } => {
                let Some(d) = self.drives.get_mut(joint) else {
                    return;
                };
                self.stats.commands += 1;
                match ctrl {
                    Some(DriveCtrl::Enable) if d.state == SimDriveState::Disabled => {
                        d.state = SimDriveState::Enabled;
                        d.cmd = MitCommand::default();
                        d.last_cmd_ns = now_ns;
                    }
                    Some(DriveCtrl::Disable) if d.state == SimDriveState::Enabled => {
                        d.state = SimDriveState::Disabled;
                    }
                    Some(DriveCtrl::ClearFault) if d.state == SimDriveState::Fault => {
                        d.state = SimDriveState::Disabled;
                        d.fault = DriveFaultCode::None;
                    }
                    _ => {}
                }
            }
            DecodedCommand::GatewayHeartbeat { .. } => {}
        }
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

    fn update_faults(&mut self, rel: u64, t: u64, out: &mut impl FnMut(BusEvent)) {
        let mut events: [Option<BusError>; 4] = [None; 4];
        let mut k = 0;
        let mut push = |e: BusError| {
            if k < events.len() {
                events[k] = Some(e);
                k += 1;
            }
        };
        let mut errors_active = false;
        for (i, f) in self.faults.iter().enumerate() {
            let now = f.active(rel);
            let was = self.was_active[i];
            match f.kind {
                InjectedFault::BusOff if now && !was => push(BusError::bus_off()),
                InjectedFault::BusOff if !now && was => {
                    push(BusError::from_raw(class::RESTARTED, &[0; 8]));
                }
                InjectedFault::ErrorPassive if now && !was => push(BusError::with_counters(128, 0)),
                InjectedFault::ErrorPassive | InjectedFault::BusErrors if !now && was => {
                    push(BusError::with_counters(0, 0));
                }
                InjectedFault::BusErrors if now => errors_active = true,
                InjectedFault::DriveFault { joint, code } if now => {
                    if let Some(d) = self.drives.get_mut(joint) {
                        d.state = SimDriveState::Fault;
                        d.fault = DriveFaultCode::from_number(u32::from(code));
                    }
                }
                _ => {}
            }
            self.was_active[i] = now;
        }
        if errors_active && rel >= self.next_error_ns {
            push(BusError::from_raw(
                class::PROTOCOL | class::BUS_ERROR | class::CONTROLLER | class::COUNTERS,
                &[0, ctrl::TX_WARNING, prot::FORM, 0, 0, 0, 100, 0],
            ));
            self.next_error_ns = rel + 10_000_000;
        }
        for e in events.into_iter().flatten() {
            self.stats.bus_errors += 1;
            out(BusEvent::Error(e.with_timestamp(t)));
        }
    }

    /// The holding brakes: every joint whose drive is not enabled is braked, decelerating at
    /// [`BRAKE_DECEL_RAD_S2`] to standstill and held there, as a robot's spring-applied brakes
    /// do when power is off (safe brake control; without brakes a disabled arm would fall).
    /// The braked joint's motion replaces the free motion the integrator gave it.
    fn apply_brakes(
        &self,
        q0: &[f64; MAX_JOINTS],
        v0: &[f64; MAX_JOINTS],
        nq: &mut [f64; MAX_JOINTS],
        nv: &mut [f64; MAX_JOINTS],
        dt: f64,
    ) {
        for j in 0..self.n {
            if self.drives[j].state == SimDriveState::Enabled {
                continue;
            }
            let v = v0[j];
            let slowed = v.signum() * (v.abs() - BRAKE_DECEL_RAD_S2 * dt).max(0.0);
            nv[j] = slowed;
            nq[j] = q0[j] + 0.5 * (v + slowed) * dt;
        }
    }

    fn physics(&mut self, t: u64, rel: u64) {
        let n = self.n;
        // Drives: MIT law on the state at the start of the step, watchdog.
        for (j, d) in self.drives.iter_mut().enumerate() {
            if d.state == SimDriveState::Enabled && t.saturating_sub(d.last_cmd_ns) > d.watchdog_ns
            {
                d.state = SimDriveState::Fault;
                d.fault = DriveFaultCode::CommandTimeout;
            }
            d.tau_nm = if d.state == SimDriveState::Enabled {
                let c = &d.cmd;
                let tau = c.kp * (c.p_rad - self.q[j]) + c.kd * (c.v_rad_s - self.qd[j]) + c.tff_nm;
                if tau.is_finite() {
                    tau.clamp(-d.limit_nm, d.limit_nm)
                } else {
                    0.0
                }
            } else {
                0.0
            };
        }
        // The person.
        let target = self
            .faults
            .iter()
            .filter(|f| f.active(rel))
            .filter_map(|f| match f.kind {
                InjectedFault::Human { distance_m } => Some(distance_m),
                _ => None,
            })
            .fold(self.far_m, f64::min);
        let dt = self.dt_ns as f64 * 1e-9;
        let step = HUMAN_SPEED_M_S * dt;
        let diff = target - self.human_m;
        if diff.abs() <= step {
            self.human_speed = 0.0;
            self.human_m = target;
        } else {
            self.human_speed = -HUMAN_SPEED_M_S * diff.signum();
            self.human_m += step * diff.signum();
        }
        // Environment force on the tool.
        let push: f64 = self
            .faults
            .iter()
            .filter(|f| f.active(rel))
            .filter_map(|f| match f.kind {
                InjectedFault::Contact { force_n } => Some(force_n),
                _ => None,
            })
            .sum();
        let mut tau = [0.0; MAX_JOINTS];
        for j in 0..n {
            tau[j] = self.drives[j].tau_nm;
        }
        self.f_ext = Vector3::zeros();
        if push != 0.0 || self.wall.is_some() {
            let q = &self.q[..n];
            if let (Ok(tool), Ok(())) = (
                self.model.forward_kinematics(q),
                self.model.jacobian(q, &mut self.jac),
            ) {
                let mut f = Vector3::new(-push, 0.0, 0.0);
                if let Some(w) = &self.wall {
                    let p = tool.translation.vector;
                    let depth = -(p - w.point_m).dot(&w.normal);
                    if depth > 0.0 {
                        let mut v = Vector3::zeros();
                        for j in 0..n {
                            for r in 0..3 {
                                v[r] += self.jac[(r, j)] * self.qd[j];
                            }
                        }
                        let fn_ =
                            (w.stiffness_n_m * depth - w.damping_n_s_m * v.dot(&w.normal)).max(0.0);
                        f += w.normal.into_inner() * fn_;
                    }
                }
                if f.iter().all(|x| x.is_finite()) {
                    self.f_ext = f;
                    for j in 0..n {
                        tau[j] += (0..3).map(|r| self.jac[(r, j)] * f[r]).sum::<f64>();
                    }
                }
            }
        }
        self.tau_total = tau;
        // RK4 on (q, q̇) with τ held.
        let (q0, v0) = (self.q, self.qd);
        let mut k_q = [[0.0; MAX_JOINTS]; 4];
        let mut k_v = [[0.0; MAX_JOINTS]; 4];
        let mut ok = true;
        for s in 0..4 {
            let h = match s {
                0 => 0.0,
                1 | 2 => 0.5 * dt,
                _ => dt,
            };
            let mut qs = [0.0; MAX_JOINTS];
            let mut vs = [0.0; MAX_JOINTS];
            for j in 0..n {
                let (pq, pv) = if s == 0 {
                    (0.0, 0.0)
                } else {
                    (k_q[s - 1][j], k_v[s - 1][j])
                };
                qs[j] = q0[j] + h * pq;
                vs[j] = v0[j] + h * pv;
            }
            k_q[s] = vs;
            if self
                .model
                .forward_dynamics(&qs[..n], &vs[..n], &tau[..n], &mut k_v[s][..n])
                .is_err()
            {
                ok = false;
                break;
            }
        }
        self.stats.steps += 1;
        if ok {
            let mut nq = q0;
            let mut nv = v0;
            for j in 0..n {
                nq[j] += dt / 6.0 * (k_q[0][j] + 2.0 * k_q[1][j] + 2.0 * k_q[2][j] + k_q[3][j]);
                nv[j] += dt / 6.0 * (k_v[0][j] + 2.0 * k_v[1][j] + 2.0 * k_v[2][j] + k_v[3][j]);
            }
            if nq[..n].iter().chain(&nv[..n]).all(|x| x.is_finite()) {
                self.apply_brakes(&q0, &v0, &mut nq, &mut nv, dt);
                self.q = nq;
                self.qd = nv;
                return;
            }
        }
        self.stats.model_errors += 1;
        self.qd = [0.0; MAX_JOINTS];
    }

    fn emit(&mut self, t: u64, rel: u64, out: &mut impl FnMut(BusEvent)) {
        let bus_off = self.active(rel, |k| *k == InjectedFault::BusOff);
        // Delayed frames whose time has come.
        let mut i = 0;
        while i < self.delayed.len() {
            if self.delayed[i].0 <= t {
                let (_, f) = self.delayed.swap_remove(i);
                if !bus_off {
                    self.stats.frames += 1;
                    out(BusEvent::Frame(f.with_timestamp(t)));
                }
            } else {
                i += 1;
            }
        }
        for si in 0..self.streams.len() {
            if self.streams[si].next_ns > rel {
                continue;
            }
            let st = &mut self.streams[si];
            st.next_ns = if st.next_ns + st.period_ns <= rel {
                rel + st.period_ns
            } else {
                st.next_ns + st.period_ns
            };
            let id = st.id;
            let mut drop = false;
            let mut delay = 0u64;
            let (mut freeze, mut nan, mut range, mut counter, mut crc) =
                (false, false, false, false, false);
            for f in self
                .faults
                .iter()
                .filter(|f| f.active(rel) && f.stream() == Some(id))
            {
                match f.kind {
                    InjectedFault::Drop(_) => drop = true,
                    InjectedFault::Delay(_, d) => delay = delay.max(d),
                    InjectedFault::Freeze(_) => freeze = true,
                    InjectedFault::Nan(_) => nan = true,
                    InjectedFault::Range(_) => range = true,
                    InjectedFault::Counter(_) => counter = true,
                    InjectedFault::Crc(_) => crc = true,
                    _ => {}
                }
            }
            if drop {
                continue;
            }
            self.sample(si, rel);
            let st = &mut self.streams[si];
            if freeze {
                match &st.frozen {
                    Some(fz) => {
                        for &d in &st.data {
                            st.vals[d] = fz[d];
                        }
                    }
                    None => st.frozen = Some(st.vals.clone()),
                }
            } else {
                st.frozen = None;
            }
            let sigs = st.msg.signals();
            for &d in &st.data {
                if nan {
                    st.vals[d] = invalid_value(&sigs[d]);
                } else if range {
                    st.vals[d] = beyond_range(&sigs[d]);
                }
            }
            if let Some((a, modulus)) = st.alive {
                st.vals[a] = st.alive_val as f64;
                st.alive_val = (st.alive_val + if counter { 2 } else { 1 }) % modulus;
            }
            let Some(mut frame) = st.build(crc) else {
                self.stats.encode_errors += 1;
                continue;
            };
            frame.set_timestamp(t);
            if delay > 0 {
                if self.delayed.len() < 4096 {
                    self.delayed.push((t + delay, frame));
                } else {
                    self.stats.delay_overflows += 1;
                }
            } else if !bus_off {
                self.stats.frames += 1;
                out(BusEvent::Frame(frame));
            }
        }
    }

    /// Fills the stream's values from the current state.
    fn sample(&mut self, si: usize, rel: u64) {
        let noise = self.noise;
        let n = self.n;
        let src = self.streams[si].src.clone();
        let mut nrm = |s: f64| if noise { self.rng.normal(s) } else { 0.0 };
        let mut set: [(usize, f64); 6] = [(usize::MAX, 0.0); 6];
        match src {
            Source::Encoder {
                j,
                counts,
                rad_per_count,
                offset,
                bits,
                gray,
            } => {
                let c = self.q[j] / rad_per_count;
                let c = if c.is_finite() {
                    c.round().clamp(-9e18, 9e18) as i64
                } else {
                    0
                };
                let mask = if bits >= 32 {
                    u64::from(u32::MAX)
                } else {
                    (1u64 << bits) - 1
                };
                let mut raw = (c.wrapping_add(offset) as u64) & mask;
                if gray {
                    raw ^= raw >> 1;
                }
                set[0] = (counts, raw as f64);
            }
            Source::Torque { j, torque, bias } => {
                set[0] = (torque, self.drives[j].tau_nm + bias + nrm(0.02));
            }
            Source::Status {
                j,
                state,
                fault,
                pos,
                vel,
                cur,
                temp,
            } => {
                let d = &self.drives[j];
                set[0] = (state, f64::from(d.state as u8));
                set[1] = (fault, f64::from(d.fault.number()));
                set[2] = (pos, self.q[j]);
                set[3] = (vel, self.qd[j]);
                set[4] = (
                    cur,
                    if d.nm_per_a != 0.0 {
                        d.tau_nm / d.nm_per_a
                    } else {
                        0.0
                    },
                );
                if let Some(t) = temp {
                    set[5] = (t, 30.0);
                }
            }
            Source::Accel(xyz) | Source::Gyro(xyz) => {
                let is_accel = matches!(src, Source::Accel(_));
                if let Some((acc, gyro)) = self.imu_truth() {
                    let (v, b, s) = match (is_accel, &self.imu) {
                        (true, Some(i)) => (acc, i.accel_bias, 0.02),
                        (false, Some(i)) => (gyro, i.gyro_bias, 0.002),
                        _ => (Vector3::zeros(), Vector3::zeros(), 0.0),
                    };
                    for k in 0..3 {
                        let e = if noise {
                            b[k] + self.rng.normal(s)
                        } else {
                            0.0
                        };
                        set[k] = (xyz[k], v[k] + e);
                    }
                }
            }
            Source::Mag(xyz) => {
                if let Some(imu) = &self.imu {
                    let rot = self
                        .model
                        .link_pose(&self.q[..n], imu.link)
                        .map(|p| p.rotation)
                        .unwrap_or_else(|_| UnitQuaternion::identity());
                    let m = rot.inverse() * EARTH_FIELD_UT;
                    for k in 0..3 {
                        set[k] = (xyz[k], m[k] + nrm(0.3));
                    }
                }
            }
            Source::FtForce(xyz) | Source::FtTorque(xyz) => {
                let force = matches!(src, Source::FtForce(_));
                let rot = self
                    .model
                    .forward_kinematics(&self.q[..n])
                    .map(|p| p.rotation)
                    .unwrap_or_else(|_| UnitQuaternion::identity());
                let f = rot.inverse() * (self.f_ext + self.gravity * self.tool_mass_kg);
                for k in 0..3 {
                    let v = if force { f[k] + nrm(0.05) } else { nrm(0.002) };
                    set[k] = (xyz[k], v);
                }
            }
            Source::EStop { pressed, inv } => {
                let p = self.active(rel, |k| *k == InjectedFault::EStop);
                set[0] = (pressed, f64::from(u8::from(p)));
                if let Some(i) = inv {
                    set[1] = (i, f64::from(u8::from(!p)));
                }
            }
            Source::Distance { dist, speed, valid } => {
                set[0] = (dist, (self.human_m + nrm(0.002)).max(0.0));
                if let Some(s) = speed {
                    set[1] = (s, self.human_speed);
                }
                if let Some(v) = valid {
                    set[2] = (v, 1.0);
                }
            }
            Source::Heartbeat { state } => set[0] = (state, 5.0),
        }
        let st = &mut self.streams[si];
        let sigs = st.msg.signals();
        for (i, v) in set {
            if let (Some(slot), Some(s)) = (st.vals.get_mut(i), sigs.get(i)) {
                // A sensor saturates at the end of its range.
                let (lo, hi) = dbc_bounds(s);
                *slot = if v.is_nan() { 0.0 } else { v.clamp(lo, hi) };
            }
        }
    }

    /// The IMU's specific force and angular velocity in the link frame (no noise), or `None`.
    fn imu_truth(&self) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let imu = self.imu.as_ref()?;
        let n = self.n;
        let mut qdd = [0.0; MAX_JOINTS];
        self.model
            .forward_dynamics(
                &self.q[..n],
                &self.qd[..n],
                &self.tau_total[..n],
                &mut qdd[..n],
            )
            .ok()?;
        // Central differences along q(t ± h) = q ± q̇ h + q̈ h²/2: exact to O(h²) for the
        // acceleration of the mount point, which depends on (q, q̇, q̈) only.
        let h = 1e-4;
        let mut qp = [0.0; MAX_JOINTS];
        let mut qm = [0.0; MAX_JOINTS];
        for j in 0..n {
            qp[j] = self.q[j] + self.qd[j] * h + 0.5 * qdd[j] * h * h;
            qm[j] = self.q[j] - self.qd[j] * h + 0.5 * qdd[j] * h * h;
        }
        let pose = |q: &[f64]| -> Option<Isometry3<f64>> { self.model.link_pose(q, imu.link).ok() };
        let (p0, pp, pm) = (pose(&self.q[..n])?, pose(&qp[..n])?, pose(&qm[..n])?);
        let at = |p: &Isometry3<f64>| (p * Point3::from(imu.pos_m)).coords;
        let a = (at(&pp) - 2.0 * at(&p0) + at(&pm)) / (h * h);
        let w = (pp.rotation * pm.rotation.inverse()).scaled_axis() / (2.0 * h);
        let r_inv = p0.rotation.inverse();
        Some((r_inv * (a - self.gravity), r_inv * w))
    }
}

#[cfg(test)]
mod tests;
