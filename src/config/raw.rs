//! The raw TOML file: what it says, as serde reads it (unknown keys refused). The role
//! sections are the device layer's own types ([`crate::devices::roles`]), embedded here;
//! [`ConfigFile::roles`] and [`ConfigFile::sim_spec`] hand them to the device layer and the
//! simulated robot. [`super::validate`] turns a [`ConfigFile`] into the typed
//! [`super::Config`].

use std::path::PathBuf;

use serde::de::IgnoredAny;
use serde::{Deserialize, Deserializer};

// The role sections are the device layer's types, re-exported here.
use crate::devices::roles::{BusRole, DriveSpec, Freshness, JointRoles, Roles};
pub use crate::devices::roles::{
    DistanceRole, DriveCommandSignals, DriveControlSignals, DriveRole, DriveStatusSignals,
    EStopRole, EncoderRole, FtPart, FtRole, GatewayHeartbeat, HeartbeatRole, ImuRole, SignalName,
    TorqueSensorRole, Vector3Signals,
};
use crate::model::ModelConfig;
use crate::safety::config::SafetyParams;
// `[joint.limits]` is the safety supervisor's type.
use crate::safety::limits::JointLimits;
use crate::sim::SimSpec;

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
    /// `[sim]`: how the built-in simulated robot starts (every key has a default; the section
    /// may be left out).
    #[serde(default)]
    pub sim: SimSection,
    /// `[zenoh]`: what `run --zenoh` publishes and how it reaches Zenoh (every key has a
    /// default; the section may be left out).
    #[serde(default)]
    pub zenoh: super::zenoh_table::ZenohSection,
}

impl ConfigFile {
    /// The device layer's input: the buses, the joints' roles, the sensor and heartbeat
    /// roles, the gateway's heartbeat and the freshness rule of `[safety]`.
    pub fn roles(&self) -> Roles {
        Roles {
            buses: self
                .buses
                .iter()
                .map(|b| BusRole {
                    name: b.name.clone(),
                    fd: b.fd,
                })
                .collect(),
            joints: self.joints.iter().map(JointConfig::roles).collect(),
            imu: self.imu.clone(),
            ft: self.ft.clone(),
            estop: self.estop.clone(),
            distance: self.distance.clone(),
            heartbeats: self.heartbeats.clone(),
            gateway_heartbeat: self.gateway.heartbeat.clone(),
            freshness: self.safety.freshness(),
            control_rate_hz: self.gateway.control_rate_hz,
        }
    }

    /// The simulated robot's input: the roles and the `[model]` section.
    pub fn sim_spec(&self) -> SimSpec {
        SimSpec {
            roles: self.roles(),
            model: self.model.clone(),
        }
    }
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
    /// `[gateway.realtime]`: how the threads that keep time are scheduled (every key has a
    /// default; the section may be left out).
    #[serde(default)]
    pub realtime: RealtimeSection,
}

/// `[gateway.realtime]` as written: SCHED_FIFO priorities, memory locking and CPU affinity of
/// the control thread, the bus receive thread and the in-process simulated robot. Numbers are
/// read wide so that validation can name a bad one; the defaults are filled in there
/// ([`super::Realtime`]).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeSection {
    /// Apply the settings below (default true); false applies nothing.
    #[serde(default)]
    pub enabled: Option<bool>,
    /// SCHED_FIFO priority of the control thread (and the simulated robot), 1 to 99 (default
    /// 50).
    #[serde(default)]
    pub priority: Option<i64>,
    /// SCHED_FIFO priority of the bus receive thread, 1 to 99 (default: `priority`).
    #[serde(default)]
    pub rx_priority: Option<i64>,
    /// Lock the process's memory, `mlockall(MCL_CURRENT | MCL_FUTURE)` (default true).
    #[serde(default)]
    pub lock_memory: Option<bool>,
    /// Run the real-time threads on these CPUs only (default: wherever the process may run).
    #[serde(default)]
    pub cpus: Option<Vec<i64>>,
    /// End the run, before anything is sent, when a setting could not be applied (default
    /// false: say so on stderr and go on).
    #[serde(default)]
    pub required: Option<bool>,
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

/// `[[joint]]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointConfig {
    pub name: String,
    pub bus: String,
    /// Required unless the drive is a profile, whose feedback then gives the position.
    pub encoder: Option<EncoderRole>,
    pub drive: DriveSpec,
    #[serde(default)]
    pub torque_sensor: Option<TorqueSensorRole>,
    pub limits: JointLimits,
}

impl JointConfig {
    /// The joint's roles, without its limits (the safety supervisor's).
    pub fn roles(&self) -> JointRoles {
        JointRoles {
            name: self.name.clone(),
            bus: self.bus.clone(),
            encoder: self.encoder.clone(),
            drive: self.drive.clone(),
            torque_sensor: self.torque_sensor.clone(),
        }
    }
}

/// `[controller]`: which controller and its gains (one entry per joint). The gains' units
/// depend on the kind, and so do their key names (docs/ARCHITECTURE.md, "Conventions"):
/// `kp_nm_rad`/`kd_nm_s_rad` for `pd` and `pd_gravity`, `kp_1_s2`/`kd_1_s` for
/// `inverse_dynamics`. Validation refuses a gain key that does not fit the kind.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// `pd`, `pd_gravity`, `inverse_dynamics`, `task_space` or `admittance`.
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
    /// Task-space position gain per axis [x, y, z, rx, ry, rz], 1/s² (`task_space`, `admittance`).
    #[serde(default)]
    pub task_kp_1_s2: Option<Vec<f64>>,
    /// Task-space velocity gain per axis, 1/s (`task_space`, `admittance`).
    #[serde(default)]
    pub task_kd_1_s: Option<Vec<f64>>,
    /// Virtual mass of the admittance on x, y, z, kg (`admittance`).
    #[serde(default)]
    pub admittance_mass_kg: Option<f64>,
    /// Virtual damping of the admittance on x, y, z, N·s/m (`admittance`).
    #[serde(default)]
    pub admittance_damping_n_s_m: Option<f64>,
    /// Forces on the tool up to this magnitude do not move it, N (`admittance`; default 0).
    #[serde(default)]
    pub admittance_deadband_n: Option<f64>,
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
    /// A sensor stream is stale when older than `cycle × freshness_factor` (≥ 1; default 20)
    /// ...
    #[serde(default)]
    pub freshness_factor: Option<f64>,
    /// ... but never before this, ms (> 0; default 20) ...
    #[serde(default)]
    pub freshness_floor_ms: Option<f64>,
    /// ... and never after this, ms, or two cycles if longer (> 0; default 50: the drives'
    /// command watchdog).
    #[serde(default)]
    pub freshness_ceiling_ms: Option<f64>,
    /// A heartbeat is lost when older than `cycle × heartbeat_factor` (≥ 1; default 3).
    #[serde(default)]
    pub heartbeat_factor: Option<f64>,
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

impl SafetyConfig {
    /// The freshness rule, with the defaults for the keys not given.
    pub fn freshness(&self) -> Freshness {
        let d = Freshness::default();
        Freshness {
            freshness_factor: self.freshness_factor.unwrap_or(d.freshness_factor),
            freshness_floor_ms: self.freshness_floor_ms.unwrap_or(d.freshness_floor_ms),
            freshness_ceiling_ms: self.freshness_ceiling_ms.unwrap_or(d.freshness_ceiling_ms),
            heartbeat_factor: self.heartbeat_factor.unwrap_or(d.heartbeat_factor),
        }
    }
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

/// `[sim]` as written: the built-in simulated robot's start pose, seed, noise, physics rate
/// and the human-distance sensor's far distance. Numbers are read wide so that validation can
/// name a bad one; the defaults are filled in there ([`super::SimSetup`]). Used wherever the
/// simulated robot is built from the config: `run` (also `run --sim`), `sim`, `check` and the
/// lockstep harness.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSection {
    /// Joint positions at the start, one per joint, rad, within each joint's soft position
    /// limits (default: the trajectory's first point, or 0 for `hold`).
    #[serde(default)]
    pub start_rad: Option<Vec<f64>>,
    /// Seed of the sensor noise and biases, 0 to 2⁶³ − 1 (default 1; `--seed` overrides it).
    #[serde(default)]
    pub seed: Option<i64>,
    /// Scale of the sensor noise and biases, ≥ 0: 1 (default) the simulator's own, 0 none.
    #[serde(default)]
    pub noise_scale: Option<f64>,
    /// Physics rate, Hz, 1000 to 100000 (default 4000).
    #[serde(default)]
    pub physics_hz: Option<f64>,
    /// The human-distance sensor's reading when no fault brings a person closer, m, ≥ 0
    /// (default 5; only with a `[distance]` sensor).
    #[serde(default)]
    pub far_distance_m: Option<f64>,
    /// The base's tilt `[roll, pitch]`, rad, each within ±0.5 (default level): the simulated
    /// arm stands on a slope (needs a URDF model).
    #[serde(default)]
    pub base_tilt_rad: Option<[f64; 2]>,
}
