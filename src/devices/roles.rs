//! The typed role specs of the device layer: which DBC message and signals carry each
//! sensor, drive and heartbeat, as the `[[joint]]`, `[imu]`, `[ft]`, `[estop]`, `[distance]`,
//! `[[heartbeat]]` and `[gateway.heartbeat]` sections of the config file say (serde, unknown
//! keys refused). `config` embeds these sections in its file type and builds a [`Roles`], the
//! one input of [`super::DeviceLayer::new`], [`super::sim_side::CommandDecoder::new`] and the
//! simulated robot.

use serde::Deserialize;

use super::profile::ProfileRole;
use crate::fusion::encoder::EncoderConfig;
use crate::fusion::imu::ImuConfig;
use crate::fusion::imu_check::ImuCheckConfig;

/// Everything the device layer resolves against the DBC: the buses, each joint's roles, the
/// optional sensors, the watched heartbeats, the gateway's own heartbeat and the freshness rule.
#[derive(Debug, Clone)]
pub struct Roles {
    /// The buses, in the file's order (a bus index is a position here).
    pub buses: Vec<BusRole>,
    /// The joints, in order (a joint index is a position here).
    pub joints: Vec<JointRoles>,
    pub imu: Option<ImuRole>,
    pub ft: Option<FtRole>,
    pub estop: Option<EStopRole>,
    pub distance: Option<DistanceRole>,
    /// The nodes whose heartbeat the gateway watches (a node index is a position here).
    pub heartbeats: Vec<HeartbeatRole>,
    /// The heartbeat the gateway sends, if any.
    pub gateway_heartbeat: Option<GatewayHeartbeat>,
    /// When a stream is stale.
    pub freshness: Freshness,
    /// The control loop's rate, Hz: a profile drive that answers every command (and poll)
    /// reports at this rate.
    pub control_rate_hz: f64,
}

/// A bus, as the device layer sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusRole {
    /// The name roles refer to.
    pub name: String,
    /// CAN FD (else classic).
    pub fd: bool,
}

/// One joint's roles.
#[derive(Debug, Clone)]
pub struct JointRoles {
    pub name: String,
    /// The name of the joint's bus.
    pub bus: String,
    /// The joint's encoder; `None` when its drive's feedback is the position (a profile drive).
    pub encoder: Option<EncoderRole>,
    pub drive: DriveSpec,
    pub torque_sensor: Option<TorqueSensorRole>,
}

/// The freshness rule (from `[safety]`): a stream is stale when older than
/// `clamp(cycle × freshness_factor, freshness_floor_ms, max(freshness_ceiling_ms, 2 cycles))`
/// for sensor streams, `cycle × heartbeat_factor` (at least the floor) for heartbeats, unless
/// the heartbeat gives a timeout.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Freshness {
    /// Sensor streams: the tolerance in the stream's own cycles (≥ 1).
    pub freshness_factor: f64,
    /// Sensor streams: never stale sooner than this, ms (> 0).
    pub freshness_floor_ms: f64,
    /// Sensor streams: never later than this, ms, but at least two cycles.
    pub freshness_ceiling_ms: f64,
    /// Heartbeats: the tolerance in their cycles (≥ 1), unless the heartbeat gives a timeout.
    pub heartbeat_factor: f64,
}

impl Default for Freshness {
    /// The defaults (docs/ARCHITECTURE.md, "Safety model"): 20 cycles (Franka's FCI tolerates
    /// about 20 consecutive lost packets at 1 kHz), at least 20 ms, at most 50 ms (the drives'
    /// own command watchdog); heartbeats 3 cycles (a CANopen consumer's usual timeout).
    fn default() -> Self {
        Freshness {
            freshness_factor: 20.0,
            freshness_floor_ms: 20.0,
            freshness_ceiling_ms: 50.0,
            heartbeat_factor: 3.0,
        }
    }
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

/// `[joint.drive]`: a drive described by DBC messages, or a drive profile (the table has
/// `profile = "…"`, see [`super::profile`]).
#[derive(Debug, Clone)]
pub enum DriveSpec {
    Dbc(Box<DriveRole>),
    Profile(Box<ProfileRole>),
}

impl DriveSpec {
    /// The DBC-described drive, if it is one.
    pub fn dbc(&self) -> Option<&DriveRole> {
        match self {
            DriveSpec::Dbc(d) => Some(d),
            DriveSpec::Profile(_) => None,
        }
    }

    /// The profile drive, if it is one.
    pub fn profile(&self) -> Option<&ProfileRole> {
        match self {
            DriveSpec::Profile(p) => Some(p),
            DriveSpec::Dbc(_) => None,
        }
    }

    /// The drive's command watchdog, ms.
    pub fn watchdog_ms(&self) -> f64 {
        match self {
            DriveSpec::Dbc(d) => d.watchdog_ms,
            DriveSpec::Profile(p) => p.watchdog_ms,
        }
    }

    /// The drive's own torque limit, N·m, when the config gives one (a profile drive's
    /// default is its model's range, which the codec knows).
    pub fn torque_limit_nm(&self) -> Option<f64> {
        match self {
            DriveSpec::Dbc(d) => Some(d.torque_limit_nm),
            DriveSpec::Profile(p) => p.torque_limit_nm,
        }
    }
}

impl<'de> Deserialize<'de> for DriveSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let table = toml::Table::deserialize(d)?;
        let profile = table.contains_key("profile");
        let value = toml::Value::Table(table);
        if profile {
            value
                .try_into::<ProfileRole>()
                .map(|p| DriveSpec::Profile(Box::new(p)))
                .map_err(|e| D::Error::custom(e.message()))
        } else {
            value
                .try_into::<DriveRole>()
                .map(|d| DriveSpec::Dbc(Box::new(d)))
                .map_err(|e| D::Error::custom(e.message()))
        }
    }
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
    /// The link it is mounted on (1 = the link after joint 1; 0, the base, with `base_imu`).
    pub link: usize,
    /// The IMU is on the base (`link = 0`): its gravity direction is the model's gravity for
    /// a base that is not level (taken each time the drives are about to be enabled).
    #[serde(default)]
    pub base_imu: bool,
    /// Position on the link, in the link frame, m.
    #[serde(default, deserialize_with = "crate::joints::exact_array")]
    pub position_m: [f64; 3],
    pub accel: Vector3Signals,
    pub gyro: Vector3Signals,
    #[serde(default)]
    pub mag: Option<Vector3Signals>,
    #[serde(default)]
    pub filter: Option<ImuConfig>,
    /// `[imu.check]`: the plausibility check against the encoders (defaults when absent).
    #[serde(default)]
    pub check: Option<ImuCheckConfig>,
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
    /// An explicit cap on the compensated contact force (magnitude, any duration), N (> 0,
    /// at most the body region's quasi-static limit); with no region, the only limit.
    #[serde(default)]
    pub force_limit_n: Option<f64>,
    /// Mass of the tool below the sensor, kg (≥ 0), for weight compensation.
    #[serde(default)]
    pub tool_mass_kg: f64,
    /// The tool's centre of mass in the sensor frame, m.
    #[serde(default, deserialize_with = "crate::joints::exact_array")]
    pub tool_com_m: [f64; 3],
    /// The sensor's origin in the model's tool frame (the frame forward kinematics ends in,
    /// where contacts act), m.
    #[serde(default, deserialize_with = "crate::joints::exact_array")]
    pub sensor_xyz_m: [f64; 3],
    /// The sensor frame's orientation in the tool frame, roll, pitch, yaw (R = Rz·Ry·Rx), rad.
    #[serde(default, deserialize_with = "crate::joints::exact_array")]
    pub sensor_rpy_rad: [f64; 3],
    /// The body region of book Table 12.3 the tool may touch: its contact limits apply.
    #[serde(default)]
    pub body_region: Option<crate::safety::BodyRegion>,
}

impl FtRole {
    /// The contact keys' problems, each with its key: the body region (its Table 12.3 limits
    /// apply to the compensated contact force; required unless an explicit cap is the only
    /// limit), the cap (within the region's quasi-static limit: above it, it would never act
    /// before the region's), the geometry (finite).
    pub fn contact_problems(&self) -> Vec<(&'static str, String)> {
        use crate::joints::Num;
        let mut out = Vec::new();
        if self.body_region.is_none() && self.force_limit_n.is_none() {
            out.push((
                "ft.body_region",
                "missing: the body region of book Table 12.3 the tool may touch (e.g. \"palm\", \
                 \"forearm\", \"sternum\"); its quasi-static and transient force limits apply \
                 to the compensated contact force"
                    .to_string(),
            ));
        }
        if let Some(cap) = self.force_limit_n {
            let qs = self
                .body_region
                .and_then(|r| r.quasi_static())
                .map(|l| l.force_n);
            if !(cap.is_finite() && cap > 0.0 && qs.is_none_or(|q| cap <= q)) {
                let within = qs.map_or(String::new(), |q| format!(" ({} N)", Num(q)));
                out.push((
                    "ft.force_limit_n",
                    format!(
                        "must be finite, > 0 and at most the body region's quasi-static \
                         limit{within}, not {}",
                        Num(cap)
                    ),
                ));
            }
        }
        for (key, v) in [
            ("ft.tool_com_m", self.tool_com_m),
            ("ft.sensor_xyz_m", self.sensor_xyz_m),
            ("ft.sensor_rpy_rad", self.sensor_rpy_rad),
        ] {
            if !v.iter().all(|x| x.is_finite()) {
                let v = v.map(|x| Num(x).to_string()).join(", ");
                out.push((key, format!("must be finite, not [{v}]")));
            }
        }
        out
    }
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
