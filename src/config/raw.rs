//! The raw TOML file: what it says, as serde reads it (unknown keys refused). Nothing outside
//! `config` should read these types except the device layer and the simulated robot, which are
//! still built from them (docs/ARCHITECTURE.md, "Layers": their typed role specs are a later
//! step of issue 11). [`super::validate`] turns a [`ConfigFile`] into the typed
//! [`super::Config`].

use std::path::PathBuf;

use serde::de::IgnoredAny;
use serde::{Deserialize, Deserializer};

use crate::fusion::encoder::EncoderConfig;
use crate::fusion::imu::ImuConfig;
use crate::model::ModelConfig;
use crate::safety::config::SafetyParams;
// `[joint.limits]` is the safety supervisor's type.
use crate::safety::limits::JointLimits;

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

/// `[controller]`: which controller and its gains (one entry per joint). The gains' units
/// depend on the kind, and so do their key names (docs/ARCHITECTURE.md, "Conventions"):
/// `kp_nm_rad`/`kd_nm_s_rad` for `pd` and `pd_gravity`, `kp_1_s2`/`kd_1_s` for
/// `inverse_dynamics`. Validation refuses a gain key that does not fit the kind.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// `pd`, `pd_gravity` or `inverse_dynamics`.
    pub kind: String,
    /// Position gain, N·m/rad (`pd`, `pd_gravity`).
    #[serde(default)]
    pub kp_nm_rad: Option<Vec<f64>>,
    /// Velocity gain, N·m·s/rad (`pd`, `pd_gravity`).
    #[serde(default)]
    pub kd_nm_s_rad: Option<Vec<f64>>,
    /// Position gain on the acceleration, 1/s² (`inverse_dynamics`).
    #[serde(default)]
    pub kp_1_s2: Option<Vec<f64>>,
    /// Velocity gain on the acceleration, 1/s (`inverse_dynamics`).
    #[serde(default)]
    pub kd_1_s: Option<Vec<f64>>,
    /// Output saturation per joint, N·m; default: 95 % of the joints' torque limits.
    #[serde(default)]
    pub tau_max_nm: Option<Vec<f64>>,
    /// The drives' own MIT impedance, sent in every command (kp in the command frame), N·m/rad.
    #[serde(default)]
    pub drive_kp_nm_rad: Option<Vec<f64>>,
    /// The drives' own MIT damping (kd in the command frame), N·m·s/rad.
    #[serde(default)]
    pub drive_kd_nm_s_rad: Option<Vec<f64>>,
    /// The old, unit-less key names: read only so that validation can name the new key.
    #[serde(default)]
    pub kp: Option<IgnoredAny>,
    #[serde(default)]
    pub kd: Option<IgnoredAny>,
    #[serde(default)]
    pub drive_kp: Option<IgnoredAny>,
    #[serde(default)]
    pub drive_kd: Option<IgnoredAny>,
}

/// `[trajectory]`: the motion to run.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryConfig {
    /// `via_points` (parabolic blends), `trapezoid` (start → end: `via_points` with exactly
    /// two points, blend acceleration defaulting to the joints' limits) or `hold`.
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
    /// Repeat the trajectory this many times (default 1 = once; not for `hold`).
    #[serde(default)]
    pub repeat: Option<u32>,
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
    /// Tool speed limit in reduced-speed mode (a person near), m/s; default: the
    /// supervisor's (book §11.1: 0.25). Also accepted in `[safety.supervisor]`, not both.
    #[serde(default)]
    pub reduced_speed_m_s: Option<f64>,
    /// Collision detection threshold on external torque, per joint, N·m. Also accepted in
    /// `[safety.supervisor]`, not both.
    #[serde(default)]
    pub collision_threshold_nm: Option<Vec<f64>>,
    /// The supervisor's stop categories, thresholds and SSM terms (`[safety.supervisor]`;
    /// every key has a default a safety engineer would choose: see `safety::config`).
    #[serde(default)]
    pub supervisor: SupervisorSection,
}

/// `[safety.supervisor]`: the supervisor's parameters as written, and which of the keys that
/// another section also sets were given here (so that validation can tell "set" from
/// "default").
#[derive(Debug, Clone, Default)]
pub struct SupervisorSection {
    /// The parameters, defaults filled in.
    pub params: SafetyParams,
    /// `reduced_speed_m_s`, when given here.
    pub reduced_speed_m_s: Option<f64>,
    /// `collision_threshold_nm`, when given here.
    pub collision_threshold_nm: Option<Vec<f64>>,
    /// `contact_force_limit_n`, when given here.
    pub contact_force_limit_n: Option<f64>,
}

impl<'de> Deserialize<'de> for SupervisorSection {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let table = toml::Table::deserialize(d)?;
        let given = |key: &str| table.contains_key(key);
        let (speed, collision, force) = (
            given("reduced_speed_m_s"),
            given("collision_threshold_nm"),
            given("contact_force_limit_n"),
        );
        let params: SafetyParams = toml::Value::Table(table)
            .try_into()
            .map_err(|e: toml::de::Error| serde::de::Error::custom(e.message()))?;
        Ok(SupervisorSection {
            reduced_speed_m_s: speed.then_some(params.reduced_speed_m_s),
            collision_threshold_nm: collision.then(|| params.collision_threshold_nm.clone()),
            contact_force_limit_n: force.then_some(params.contact_force_limit_n),
            params,
        })
    }
}
