//! The TOML configuration: the raw file (serde, unknown keys refused) and its validation.
//!
//! [`ConfigFile`] is what the file says; [`load`] reads and parses it, and
//! [`ConfigFile::validate`] checks everything that does not need the DBC (units, ranges,
//! finite and positive timeouts, cross-references between sections). Checks against the DBC
//! (every message and signal exists and fits) and the bus-load budget live in [`check`].
//! Every error names the file and the key.
//!
//! Sections (see `config/gateway.toml` for a commented example):
//! `[gateway]`, `[[bus]]`, `[model]`, `[[joint]]` (with `encoder`, `drive`, `torque_sensor`,
//! `limits`), `[imu]`, `[ft]`, `[estop]`, `[distance]`, `[[heartbeat]]`, `[controller]`,
//! `[trajectory]`, `[safety]`.

pub mod check;

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::fusion::encoder::EncoderConfig;
use crate::fusion::imu::ImuConfig;
use crate::model::ModelConfig;
// `[joint.limits]` is the safety supervisor's type; re-exported for the paths through `config`.
use crate::safety::limits::JointLimits;

/// A config problem: the file, the key (dotted path) and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {key}: {what}")]
pub struct ConfigError {
    pub file: String,
    pub key: String,
    pub what: String,
}

/// The whole file, as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigFile {
    pub gateway: GatewaySection,
    #[serde(rename = "bus")]
    pub buses: Vec<BusConfig>,
    pub model: ModelConfig,
    #[serde(rename = "joint")]
    pub joints: Vec<JointConfig>,
    #[serde(default)]
    pub imu: Option<ImuRole>,
    #[serde(default)]
    pub ft: Option<FtRole>,
    #[serde(default)]
    pub estop: Option<EStopRole>,
    #[serde(default)]
    pub distance: Option<DistanceRole>,
    #[serde(default, rename = "heartbeat")]
    pub heartbeats: Vec<HeartbeatRole>,
    pub controller: ControllerConfig,
    pub trajectory: TrajectoryConfig,
    pub safety: SafetyConfig,
}

/// `[gateway]`: DBC files and the control rate.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GatewaySection {
    /// DBC files, relative to the config file.
    pub dbc: Vec<PathBuf>,
    /// Load DBC files with semantic problems as warnings.
    #[serde(default)]
    pub lenient_dbc: bool,
    /// Control loop rate, Hz.
    pub control_rate_hz: f64,
    /// The gateway's own heartbeat to the drives (sent at its DBC cycle time).
    #[serde(default)]
    pub heartbeat: Option<GatewayHeartbeat>,
}

/// The heartbeat the gateway sends.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GatewayHeartbeat {
    pub bus: String,
    pub message: String,
    pub state: String,
    pub counter: String,
    /// Period, ms; default: the message's cycle time in the DBC.
    #[serde(default)]
    pub period_ms: Option<f64>,
}

/// Where a bus is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Interface {
    /// The built-in simulated robot on the in-process bus.
    Sim,
    /// A SocketCAN interface (`vcanN` or `canN`).
    SocketCan(String),
}

/// `[[bus]]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusConfig {
    pub name: String,
    /// `sim`, `vcanN` or `canN`.
    pub interface: String,
    /// CAN FD (else classic).
    #[serde(default)]
    pub fd: bool,
    /// Nominal bit rate, bit/s (for the load budget).
    pub bitrate: u32,
    /// FD data-phase bit rate, bit/s (FD with bit-rate switch only).
    #[serde(default)]
    pub data_bitrate: Option<u32>,
}

impl BusConfig {
    /// The interface, parsed.
    pub fn interface(&self) -> Result<Interface, String> {
        let i = self.interface.as_str();
        if i == "sim" {
            return Ok(Interface::Sim);
        }
        let num = i.strip_prefix("vcan").or_else(|| i.strip_prefix("can"));
        match num {
            Some(n) if !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) => {
                Ok(Interface::SocketCan(i.to_string()))
            }
            _ => Err(format!("'{i}' is not sim, vcanN or canN")),
        }
    }
}

/// A signal reference: a message and one of its signals.
pub type SignalName = String;

/// `[joint.encoder]`: the encoder frame and how counts become an angle.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderRole {
    pub message: String,
    pub counts: SignalName,
    /// Alive counter signal (E2E), if the frame has one.
    #[serde(default)]
    pub alive: Option<SignalName>,
    /// CRC-8 signal (E2E), if the frame has one.
    #[serde(default)]
    pub crc: Option<SignalName>,
    /// Stream rate, Hz; default: the message's cycle time in the DBC.
    #[serde(default)]
    pub rate_hz: Option<f64>,
    /// The conversion (see [`EncoderConfig`]).
    #[serde(flatten)]
    pub sensor: EncoderConfig,
}

/// The MIT-style command frame's signals.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveCommandSignals {
    pub message: String,
    pub position: SignalName,
    pub velocity: SignalName,
    pub kp: SignalName,
    pub kd: SignalName,
    pub torque: SignalName,
}

/// The drive's control frame (enable, disable, clear fault).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveControlSignals {
    pub message: String,
    pub command: SignalName,
    #[serde(default)]
    pub counter: Option<SignalName>,
}

/// The drive's status frame.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveStatusSignals {
    pub message: String,
    pub state: SignalName,
    pub fault: SignalName,
    pub position: SignalName,
    pub velocity: SignalName,
    pub current: SignalName,
    #[serde(default)]
    pub temperature: Option<SignalName>,
    #[serde(default)]
    pub rate_hz: Option<f64>,
}

/// `[joint.drive]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveRole {
    pub command: DriveCommandSignals,
    pub control: DriveControlSignals,
    pub status: DriveStatusSignals,
    /// The drive's own torque limit, N·m (> 0).
    pub torque_limit_nm: f64,
    /// The drive disables itself when no command arrives for this long, ms (> 0).
    pub watchdog_ms: f64,
    /// Motor torque constant, N·m/A (> 0), for torque from current.
    pub torque_constant_nm_a: f64,
    /// Gear ratio between motor and joint (torque at the joint = kt · i · ratio).
    #[serde(default = "one")]
    pub gear_ratio: f64,
}

fn one() -> f64 {
    1.0
}

/// `[joint.torque_sensor]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TorqueSensorRole {
    pub message: String,
    pub torque: SignalName,
    #[serde(default)]
    pub alive: Option<SignalName>,
    #[serde(default)]
    pub crc: Option<SignalName>,
    #[serde(default)]
    pub rate_hz: Option<f64>,
}

/// `[[joint]]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointConfig {
    pub name: String,
    pub bus: String,
    pub encoder: EncoderRole,
    pub drive: DriveRole,
    #[serde(default)]
    pub torque_sensor: Option<TorqueSensorRole>,
    pub limits: JointLimits,
}

/// Three signals of one vector-valued frame.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vector3Signals {
    pub message: String,
    pub x: SignalName,
    pub y: SignalName,
    pub z: SignalName,
    #[serde(default)]
    pub alive: Option<SignalName>,
    #[serde(default)]
    pub crc: Option<SignalName>,
    #[serde(default)]
    pub rate_hz: Option<f64>,
}

/// `[imu]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuRole {
    pub bus: String,
    /// The link it is mounted on (1 = the link after joint 1).
    pub link: usize,
    /// Position on the link, in the link frame, m.
    #[serde(default)]
    pub position_m: [f64; 3],
    pub accel: Vector3Signals,
    pub gyro: Vector3Signals,
    #[serde(default)]
    pub mag: Option<Vector3Signals>,
    #[serde(default)]
    pub filter: Option<ImuConfig>,
}

/// Half of a force-torque sample.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FtPart {
    pub message: String,
    /// The sample counter that joins the two halves.
    pub counter: SignalName,
    pub x: SignalName,
    pub y: SignalName,
    pub z: SignalName,
    #[serde(default)]
    pub rate_hz: Option<f64>,
}

/// `[ft]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FtRole {
    pub bus: String,
    pub force: FtPart,
    pub torque: FtPart,
    /// Contact force limit (magnitude), N (> 0).
    pub force_limit_n: f64,
    /// Mass of the tool below the sensor, kg (≥ 0), for weight compensation.
    #[serde(default)]
    pub tool_mass_kg: f64,
}

/// `[estop]`: two channels, the second inverted.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EStopRole {
    pub bus: String,
    pub message: String,
    pub pressed: SignalName,
    #[serde(default)]
    pub pressed_inv: Option<SignalName>,
    #[serde(default)]
    pub alive: Option<SignalName>,
    #[serde(default)]
    pub crc: Option<SignalName>,
    #[serde(default)]
    pub rate_hz: Option<f64>,
}

/// `[distance]`: the human-distance sensor for speed and separation monitoring.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DistanceRole {
    pub bus: String,
    pub message: String,
    pub distance: SignalName,
    #[serde(default)]
    pub approach_speed: Option<SignalName>,
    #[serde(default)]
    pub valid: Option<SignalName>,
    #[serde(default)]
    pub alive: Option<SignalName>,
    #[serde(default)]
    pub crc: Option<SignalName>,
    #[serde(default)]
    pub rate_hz: Option<f64>,
}

/// `[[heartbeat]]`: a node whose heartbeat the gateway watches.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeartbeatRole {
    pub bus: String,
    pub node: String,
    pub message: String,
    pub state: SignalName,
    #[serde(default)]
    pub counter: Option<SignalName>,
    /// Missing for longer than this is a fault, ms (> 0); default: freshness rule.
    #[serde(default)]
    pub timeout_ms: Option<f64>,
}

/// `[controller]`: which controller and its gains (one entry per joint).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// `pd`, `pd_gravity` or `inverse_dynamics`.
    pub kind: String,
    pub kp: Vec<f64>,
    pub kd: Vec<f64>,
    /// Output saturation per joint, N·m; default: the joints' torque limits.
    #[serde(default)]
    pub tau_max_nm: Option<Vec<f64>>,
    /// Send the MIT impedance gains to the drives as well (kp, kd in the command frame).
    #[serde(default)]
    pub drive_kp: Option<Vec<f64>>,
    #[serde(default)]
    pub drive_kd: Option<Vec<f64>>,
}

/// `[trajectory]`: the motion to run.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryConfig {
    /// `via_points` (parabolic blends), `trapezoid` (start → end) or `hold`.
    pub kind: String,
    /// Points, one row per point with one value per joint, rad.
    #[serde(default)]
    pub points_rad: Vec<Vec<f64>>,
    /// Time of each point, s (first 0, increasing).
    #[serde(default)]
    pub times_s: Vec<f64>,
    /// Blend acceleration per joint, rad/s² (via points).
    #[serde(default)]
    pub blend_acceleration_rad_s2: Vec<f64>,
    /// Repeat the trajectory this many times (1 = once).
    #[serde(default = "one_u32")]
    pub repeat: u32,
}

fn one_u32() -> u32 {
    1
}

/// `[safety]`: freshness, watchdogs and stop behaviour.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// A stream is stale when older than `cycle × freshness_factor` (≥ 1).
    pub freshness_factor: f64,
    /// ... but never before this, ms (> 0).
    pub freshness_floor_ms: f64,
    /// Category-1 stops ramp to standstill within this, ms (> 0).
    pub stop_ramp_ms: f64,
    /// After a reset, inputs must stay healthy this long before motion resumes, ms (> 0).
    pub healthy_interval_ms: f64,
    /// Tool speed limit in reduced-speed mode (a person near), m/s (book §11.1: 0.25).
    #[serde(default = "reduced_speed")]
    pub reduced_speed_m_s: f64,
    /// Collision detection threshold on external torque, per joint, N·m.
    #[serde(default)]
    pub collision_threshold_nm: Vec<f64>,
    /// The supervisor's stop categories, thresholds and SSM terms (`[safety.supervisor]`;
    /// every key has a default a safety engineer would choose: see `safety::config`).
    #[serde(default)]
    pub supervisor: crate::safety::config::SafetyParams,
}

fn reduced_speed() -> f64 {
    0.25
}

/// A loaded config with where it came from.
#[derive(Debug, Clone)]
pub struct Loaded {
    pub path: PathBuf,
    pub file: ConfigFile,
    /// The text, for the recording's attachment and hash.
    pub text: String,
}

impl Loaded {
    /// The directory relative paths are resolved against.
    pub fn base_dir(&self) -> &Path {
        self.path.parent().unwrap_or(Path::new("."))
    }

    /// The config's DBC files, resolved against its directory.
    pub fn dbc_paths(&self) -> Vec<PathBuf> {
        self.file
            .gateway
            .dbc
            .iter()
            .map(|d| self.resolve(d))
            .collect()
    }

    /// The config's DBC files, loaded (leniently when `gateway.lenient_dbc` says so).
    pub fn database(&self) -> Result<crate::dbc::Database, crate::dbc::DbcError> {
        crate::dbc::Database::load(
            &self.dbc_paths(),
            &crate::dbc::LoadOptions {
                lenient: self.file.gateway.lenient_dbc,
            },
        )
    }

    /// A DBC path, resolved.
    pub fn resolve(&self, p: &Path) -> PathBuf {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.base_dir().join(p)
        }
    }
}

/// Reads and parses `path`. Syntax errors and unknown keys come with line and column.
pub fn load(path: &Path) -> Result<Loaded, ConfigError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
        file: file.clone(),
        key: "(file)".into(),
        what: e.to_string(),
    })?;
    parse(&text, path)
}

/// Parses config text as if read from `path`.
pub fn parse(text: &str, path: &Path) -> Result<Loaded, ConfigError> {
    let file = path.display().to_string();
    let parsed: ConfigFile = toml::from_str(text).map_err(|e| {
        let key = match e.span() {
            Some(span) => {
                let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
                format!("line {line}")
            }
            None => "(file)".into(),
        };
        ConfigError {
            file: file.clone(),
            key,
            what: e.message().to_string(),
        }
    })?;
    Ok(Loaded {
        path: path.to_path_buf(),
        file: parsed,
        text: text.to_string(),
    })
}

/// Collects problems while validating.
pub struct Problems {
    file: String,
    pub list: Vec<ConfigError>,
}

impl Problems {
    pub fn new(file: &str) -> Self {
        Problems {
            file: file.to_string(),
            list: Vec::new(),
        }
    }

    pub fn add(&mut self, key: impl Into<String>, what: impl Into<String>) {
        self.list.push(ConfigError {
            file: self.file.clone(),
            key: key.into(),
            what: what.into(),
        });
    }

    /// Records a problem unless `ok`.
    pub fn require(&mut self, ok: bool, key: impl Into<String>, what: impl Into<String>) {
        if !ok {
            self.add(key, what);
        }
    }
}

fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

impl ConfigFile {
    /// Checks that do not need the DBC. Every problem is collected, not just the first.
    pub fn validate(&self, p: &mut Problems) {
        let g = &self.gateway;
        p.require(
            positive(g.control_rate_hz) && g.control_rate_hz <= 10_000.0,
            "gateway.control_rate_hz",
            format!("must be in (0, 10000] Hz, not {}", g.control_rate_hz),
        );
        p.require(
            !g.dbc.is_empty(),
            "gateway.dbc",
            "at least one DBC file is needed",
        );
        if let Some(hb) = &g.heartbeat {
            if let Some(ms) = hb.period_ms {
                p.require(
                    positive(ms),
                    "gateway.heartbeat.period_ms",
                    format!("must be finite and > 0, not {ms}"),
                );
            }
            self.check_bus_ref(p, "gateway.heartbeat.bus", &hb.bus);
        }

        p.require(
            !self.buses.is_empty(),
            "bus",
            "at least one [[bus]] is needed",
        );
        for (i, b) in self.buses.iter().enumerate() {
            let k = format!("bus[{i}]");
            if let Err(e) = b.interface() {
                p.add(format!("{k}.interface"), e);
            }
            p.require(
                b.bitrate >= 10_000 && b.bitrate <= 1_000_000,
                format!("{k}.bitrate"),
                format!(
                    "a nominal CAN bit rate is 10 kbit/s to 1 Mbit/s, not {}",
                    b.bitrate
                ),
            );
            match (b.fd, b.data_bitrate) {
                (false, Some(_)) => p.add(
                    format!("{k}.data_bitrate"),
                    "only an FD bus (fd = true) has a data bit rate",
                ),
                (true, Some(d)) => p.require(
                    d >= b.bitrate && d <= 12_000_000,
                    format!("{k}.data_bitrate"),
                    format!("must be between the nominal rate and 12 Mbit/s, not {d}"),
                ),
                _ => {}
            }
            if self.buses.iter().filter(|o| o.name == b.name).count() > 1 {
                p.add(
                    format!("{k}.name"),
                    format!("bus '{}' is defined twice", b.name),
                );
            }
        }

        let n = self.joints.len();
        p.require(
            (1..=crate::joints::MAX_JOINTS).contains(&n),
            "joint",
            format!("1 to {} joints, not {n}", crate::joints::MAX_JOINTS),
        );
        for (i, j) in self.joints.iter().enumerate() {
            let k = format!("joint[{i}] ({})", j.name);
            self.check_bus_ref(p, &format!("{k}.bus"), &j.bus);
            if let Err(e) = j.encoder.sensor.validate() {
                p.add(format!("{k}.encoder"), e.to_string());
            }
            check_rate(p, &format!("{k}.encoder.rate_hz"), j.encoder.rate_hz);
            check_rate(
                p,
                &format!("{k}.drive.status.rate_hz"),
                j.drive.status.rate_hz,
            );
            let d = &j.drive;
            p.require(
                positive(d.torque_limit_nm),
                format!("{k}.drive.torque_limit_nm"),
                format!("must be finite and > 0, not {}", d.torque_limit_nm),
            );
            p.require(
                positive(d.watchdog_ms),
                format!("{k}.drive.watchdog_ms"),
                format!(
                    "a watchdog must be finite and > 0 ms, not {}",
                    d.watchdog_ms
                ),
            );
            p.require(
                positive(d.torque_constant_nm_a),
                format!("{k}.drive.torque_constant_nm_a"),
                format!("must be finite and > 0, not {}", d.torque_constant_nm_a),
            );
            p.require(
                d.gear_ratio.is_finite() && d.gear_ratio != 0.0,
                format!("{k}.drive.gear_ratio"),
                format!("must be finite and non-zero, not {}", d.gear_ratio),
            );
            if let Some(ts) = &j.torque_sensor {
                check_rate(p, &format!("{k}.torque_sensor.rate_hz"), ts.rate_hz);
            }
            let l = &j.limits;
            let [lo, hi] = l.position_rad;
            let [slo, shi] = l.soft_position_rad;
            p.require(
                lo.is_finite() && hi.is_finite() && lo < hi,
                format!("{k}.limits.position_rad"),
                format!("needs min < max, got [{lo}, {hi}]"),
            );
            p.require(
                slo.is_finite() && shi.is_finite() && lo <= slo && slo < shi && shi <= hi,
                format!("{k}.limits.soft_position_rad"),
                format!("[{slo}, {shi}] must lie inside the hard limits [{lo}, {hi}]"),
            );
            for (name, v) in [
                ("velocity_rad_s", l.velocity_rad_s),
                ("acceleration_rad_s2", l.acceleration_rad_s2),
                ("torque_nm", l.torque_nm),
            ] {
                p.require(
                    positive(v),
                    format!("{k}.limits.{name}"),
                    format!("must be finite and > 0, not {v}"),
                );
            }
            p.require(
                l.torque_nm <= d.torque_limit_nm,
                format!("{k}.limits.torque_nm"),
                format!(
                    "{} N·m is above the drive's own limit of {} N·m",
                    l.torque_nm, d.torque_limit_nm
                ),
            );
            if self.joints.iter().filter(|o| o.name == j.name).count() > 1 {
                p.add(
                    format!("{k}.name"),
                    format!("joint '{}' is defined twice", j.name),
                );
            }
        }

        if let Some(imu) = &self.imu {
            self.check_bus_ref(p, "imu.bus", &imu.bus);
            p.require(
                (1..=n.max(1)).contains(&imu.link),
                "imu.link",
                format!("must name a link 1..={n}, not {}", imu.link),
            );
            check_rate(p, "imu.accel.rate_hz", imu.accel.rate_hz);
            check_rate(p, "imu.gyro.rate_hz", imu.gyro.rate_hz);
            if let Some(f) = &imu.filter
                && let Err(e) = f.validate()
            {
                p.add("imu.filter", e.to_string());
            }
        }
        if let Some(ft) = &self.ft {
            self.check_bus_ref(p, "ft.bus", &ft.bus);
            p.require(
                positive(ft.force_limit_n),
                "ft.force_limit_n",
                format!("must be finite and > 0, not {}", ft.force_limit_n),
            );
            p.require(
                ft.tool_mass_kg.is_finite() && ft.tool_mass_kg >= 0.0,
                "ft.tool_mass_kg",
                format!("must be finite and ≥ 0, not {}", ft.tool_mass_kg),
            );
            check_rate(p, "ft.force.rate_hz", ft.force.rate_hz);
            check_rate(p, "ft.torque.rate_hz", ft.torque.rate_hz);
        }
        if let Some(e) = &self.estop {
            self.check_bus_ref(p, "estop.bus", &e.bus);
            check_rate(p, "estop.rate_hz", e.rate_hz);
        }
        if let Some(d) = &self.distance {
            self.check_bus_ref(p, "distance.bus", &d.bus);
            check_rate(p, "distance.rate_hz", d.rate_hz);
        }
        for (i, h) in self.heartbeats.iter().enumerate() {
            self.check_bus_ref(p, &format!("heartbeat[{i}].bus"), &h.bus);
            if let Some(t) = h.timeout_ms {
                p.require(
                    positive(t),
                    format!("heartbeat[{i}].timeout_ms"),
                    format!("a timeout must be finite and > 0 ms, not {t}"),
                );
            }
        }

        let c = &self.controller;
        p.require(
            ["pd", "pd_gravity", "inverse_dynamics"].contains(&c.kind.as_str()),
            "controller.kind",
            format!("'{}' is not pd, pd_gravity or inverse_dynamics", c.kind),
        );
        for (name, v) in [
            ("kp", Some(&c.kp)),
            ("kd", Some(&c.kd)),
            ("tau_max_nm", c.tau_max_nm.as_ref()),
            ("drive_kp", c.drive_kp.as_ref()),
            ("drive_kd", c.drive_kd.as_ref()),
        ] {
            if let Some(v) = v {
                p.require(
                    v.len() == n,
                    format!("controller.{name}"),
                    format!("needs one value per joint ({n}), got {}", v.len()),
                );
                p.require(
                    v.iter().all(|x| x.is_finite() && *x >= 0.0),
                    format!("controller.{name}"),
                    "values must be finite and ≥ 0",
                );
            }
        }

        let t = &self.trajectory;
        match t.kind.as_str() {
            "hold" => {}
            "trapezoid" | "via_points" => {
                let pts = &t.points_rad;
                // A trapezoid goes from its first point to its second; via points need two too.
                let need = 2;
                p.require(
                    pts.len() >= need,
                    "trajectory.points_rad",
                    format!("needs at least {need} points"),
                );
                p.require(
                    t.times_s.len() == pts.len(),
                    "trajectory.times_s",
                    format!(
                        "needs one time per point ({}), got {}",
                        pts.len(),
                        t.times_s.len()
                    ),
                );
                p.require(
                    t.times_s.windows(2).all(|w| w[1] > w[0])
                        && t.times_s.first().is_none_or(|&t0| t0 == 0.0),
                    "trajectory.times_s",
                    "must start at 0 and increase",
                );
                for (i, pt) in pts.iter().enumerate() {
                    p.require(
                        pt.len() == n,
                        format!("trajectory.points_rad[{i}]"),
                        format!("needs one value per joint ({n}), got {}", pt.len()),
                    );
                    for (jn, (q, j)) in pt.iter().zip(&self.joints).enumerate() {
                        let [slo, shi] = j.limits.soft_position_rad;
                        p.require(
                            q.is_finite() && *q >= slo && *q <= shi,
                            format!("trajectory.points_rad[{i}][{jn}]"),
                            format!(
                                "{q} rad is outside joint '{}''s soft limits [{slo}, {shi}]",
                                j.name
                            ),
                        );
                    }
                }
                if t.kind == "via_points" {
                    p.require(
                        t.blend_acceleration_rad_s2.len() == n,
                        "trajectory.blend_acceleration_rad_s2",
                        format!("needs one value per joint ({n})"),
                    );
                    for (a, j) in t.blend_acceleration_rad_s2.iter().zip(&self.joints) {
                        p.require(
                            positive(*a) && *a <= j.limits.acceleration_rad_s2,
                            "trajectory.blend_acceleration_rad_s2",
                            format!(
                                "{a} rad/s² must be > 0 and within joint '{}''s limit {}",
                                j.name, j.limits.acceleration_rad_s2
                            ),
                        );
                    }
                }
            }
            other => p.add(
                "trajectory.kind",
                format!("'{other}' is not hold, trapezoid or via_points"),
            ),
        }
        p.require(t.repeat >= 1, "trajectory.repeat", "must be at least 1");

        let s = &self.safety;
        p.require(
            s.freshness_factor.is_finite() && s.freshness_factor >= 1.0,
            "safety.freshness_factor",
            format!("must be finite and ≥ 1, not {}", s.freshness_factor),
        );
        for (name, v) in [
            ("freshness_floor_ms", s.freshness_floor_ms),
            ("stop_ramp_ms", s.stop_ramp_ms),
            ("healthy_interval_ms", s.healthy_interval_ms),
            ("reduced_speed_m_s", s.reduced_speed_m_s),
        ] {
            p.require(
                positive(v),
                format!("safety.{name}"),
                format!("must be finite and > 0, not {v}"),
            );
        }
        if !s.collision_threshold_nm.is_empty() {
            p.require(
                s.collision_threshold_nm.len() == n
                    && s.collision_threshold_nm.iter().all(|x| positive(*x)),
                "safety.collision_threshold_nm",
                format!("needs one finite value > 0 per joint ({n})"),
            );
        }
    }

    fn check_bus_ref(&self, p: &mut Problems, key: &str, bus: &str) {
        if !self.buses.iter().any(|b| b.name == bus) {
            let names: Vec<&str> = self.buses.iter().map(|b| b.name.as_str()).collect();
            p.add(
                key,
                format!("no [[bus]] named '{bus}' (buses: {})", names.join(", ")),
            );
        }
    }
}

fn check_rate(p: &mut Problems, key: &str, rate: Option<f64>) {
    if let Some(r) = rate {
        p.require(
            positive(r) && r <= 100_000.0,
            key,
            format!("must be in (0, 100000] Hz, not {r}"),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped(name: &str) -> Loaded {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config")
            .join(name);
        load(&path).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn the_default_config_is_valid() {
        let cfg = shipped("gateway.toml");
        let mut p = Problems::new("gateway.toml");
        cfg.file.validate(&mut p);
        assert!(p.list.is_empty(), "{:#?}", p.list);
        assert_eq!(cfg.file.joints.len(), 2);
        assert_eq!(cfg.file.buses[0].interface(), Ok(Interface::Sim));
    }

    #[test]
    fn unknown_keys_and_bad_values_are_named() {
        let cfg = shipped("gateway.toml");
        let bad = cfg
            .text
            .replace("watchdog_ms = 50.0", "watchdog_ms = nan")
            .replace("freshness_factor = 3.0", "freshness_factor = 0.5");
        let l = parse(&bad, Path::new("bad.toml")).expect("parses");
        let mut p = Problems::new("bad.toml");
        l.file.validate(&mut p);
        let text: Vec<String> = p.list.iter().map(ToString::to_string).collect();
        assert!(
            text.iter().any(|t| t.starts_with(
                "bad.toml: joint[0] (shoulder).drive.watchdog_ms: a watchdog must be finite"
            )),
            "{text:#?}"
        );
        assert!(
            text.iter().any(|t| t.contains("safety.freshness_factor")),
            "{text:#?}"
        );
        let typo = cfg.text.replace(
            "torque_limit_nm = 50.0\nwatchdog",
            "torque_limt_nm = 50.0\nwatchdog",
        );
        let err = parse(&typo, Path::new("typo.toml")).expect_err("unknown key");
        assert!(err.to_string().starts_with("typo.toml: line "), "{err}");
        assert!(err.to_string().contains("torque_limt_nm"), "{err}");
        let zero = cfg.text.replace("watchdog_ms = 50.0", "watchdog_ms = 0.0");
        let l = parse(&zero, Path::new("zero.toml")).expect("parses");
        let mut p = Problems::new("zero.toml");
        l.file.validate(&mut p);
        assert!(
            p.list.iter().any(|e| e.key.ends_with("watchdog_ms")),
            "{:#?}",
            p.list
        );
    }
}
