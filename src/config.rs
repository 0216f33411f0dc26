//! The TOML configuration: the raw file, its one validation, and the typed [`Config`].
//!
//! [`raw::ConfigFile`] is what the file says (serde, unknown keys refused); [`load`] reads and
//! parses it. [`validate`] checks everything that does not need the DBC (units, ranges, finite
//! and positive timeouts, cross-references between sections, capacities, conflicting
//! duplicates) and builds the typed [`Config`] once; consumers take `&Config` and never
//! re-validate (docs/ARCHITECTURE.md, "Layers"). Checks against the DBC (every message and
//! signal exists and fits) and the bus-load budget live in [`check`], which runs [`validate`]
//! first. Every error names the file and the key.
//!
//! Sections (see `config/gateway.toml` for a commented example):
//! `[gateway]` (with `[gateway.realtime]`), `[[bus]]`, `[model]`, `[[joint]]` (with
//! `encoder`, `drive`, `torque_sensor`, `limits`), `[imu]`, `[ft]`, `[estop]`, `[distance]`,
//! `[[heartbeat]]`, `[controller]`, `[trajectory]`, `[safety]`, `[sim]`, `[zenoh]`
//! ([`zenoh_table`]).

pub mod check;
mod motion;
mod motion_task;
pub mod raw;
#[cfg(test)]
mod realtime_tests;
mod sim_table;
#[cfg(test)]
mod tests;
mod validate;
pub mod zenoh_table;

use std::path::{Path, PathBuf};

pub use raw::*;

use crate::devices::Roles;
use crate::safety::config::SafetyParams;
use crate::sim::{SimOptions, SimSpec};

/// A config problem: the file, the key (dotted path) and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {key}: {what}")]
pub struct ConfigError {
    pub file: String,
    pub key: String,
    pub what: String,
}

/// The validated config: built once by [`validate`], typed, no kind strings.
#[derive(Debug, Clone)]
pub struct Config {
    /// The file as written.
    pub file: ConfigFile,
    /// The device layer's input (the roles of every joint, sensor and heartbeat, and the
    /// freshness rule), owned by `devices`.
    pub roles: Roles,
    /// The control loop rate, Hz.
    pub control_rate_hz: f64,
    /// The buses, in the file's order (a bus index is a position here).
    pub buses: Vec<Bus>,
    /// The joint controller and its gains.
    pub controller: ControllerSpec,
    /// The drives' own impedance, sent in every motion command.
    pub drive_gains: DriveGains,
    /// The motion to run.
    pub trajectory: TrajectorySpec,
    /// The safety supervisor's parameters, each key resolved from the one section that set
    /// it (or its default).
    pub safety: SafetyParams,
    /// Category-1 stops ramp to standstill within this, ms.
    pub stop_ramp_ms: f64,
    /// After a reset, inputs stay healthy this long before motion resumes, ms.
    pub healthy_interval_ms: f64,
    /// How the threads that keep time are scheduled (`[gateway.realtime]`); `None` when
    /// `enabled = false`: nothing is applied.
    pub realtime: Option<Realtime>,
    /// How the built-in simulated robot starts (`[sim]`).
    pub sim: SimSetup,
}

/// `[sim]`, validated, defaults filled in: what every command that builds the simulated robot
/// from the config (`run`, also with `--sim`, `sim`, `check`, the lockstep harness) builds it
/// with.
#[derive(Debug, Clone, PartialEq)]
pub struct SimSetup {
    /// The robot's options; `q0_rad` is `[sim].start_rad`, else the trajectory's first point
    /// (`None` for `hold`: q = 0).
    pub options: SimOptions,
    /// Seed of the noise and biases (`[sim].seed`, default 1; `--seed` overrides it).
    pub seed: u64,
}

impl SimSetup {
    /// The seed: `given` (a command line's `--seed`) when there is one, else the config's.
    pub fn seed_or(&self, given: Option<u64>) -> u64 {
        given.unwrap_or(self.seed)
    }
}

/// `[gateway.realtime]`, validated, defaults filled in (docs/ARCHITECTURE.md, "Threads").
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Realtime {
    /// SCHED_FIFO priority of the control thread and of the simulated robot's thread, 1..=99.
    pub priority: u8,
    /// SCHED_FIFO priority of the bus receive thread, 1..=99.
    pub rx_priority: u8,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` for the process.
    pub lock_memory: bool,
    /// The CPUs the real-time threads run on (sorted, no duplicates); `None`: where the
    /// process may run.
    pub cpus: Option<Vec<usize>>,
    /// A setting that could not be applied ends the run before anything is sent.
    pub required: bool,
}

impl Realtime {
    /// The default SCHED_FIFO priority: the one ros2_control's controller manager uses.
    pub const DEFAULT_PRIORITY: u8 = 50;
    /// The highest CPU number a CPU set can hold, plus one (glibc's `CPU_SETSIZE`).
    pub const MAX_CPUS: usize = 1024;
}

impl Config {
    /// The number of joints.
    pub fn dof(&self) -> usize {
        self.file.joints.len()
    }

    /// The simulated robot's input: the roles and the `[model]` section.
    pub fn sim_spec(&self) -> SimSpec {
        SimSpec {
            roles: self.roles.clone(),
            model: self.file.model.clone(),
        }
    }
}

/// Where a bus is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Interface {
    /// The built-in simulated robot on the in-process bus.
    Sim,
    /// A SocketCAN interface (`vcanN` or `canN`).
    SocketCan(String),
}

impl Interface {
    /// `sim`, `vcanN` or `canN`; anything else is refused with what was found.
    pub fn parse(text: &str) -> Result<Interface, BadInterface> {
        if text == "sim" {
            return Ok(Interface::Sim);
        }
        let num = text
            .strip_prefix("vcan")
            .or_else(|| text.strip_prefix("can"));
        match num {
            Some(n) if !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) => {
                Ok(Interface::SocketCan(text.to_string()))
            }
            _ => Err(BadInterface(text.to_string())),
        }
    }
}

/// An interface name that is none of `sim`, `vcanN`, `canN`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("'{0}' is not sim, vcanN or canN")]
pub struct BadInterface(pub String);

/// One `[[bus]]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct Bus {
    pub name: String,
    pub interface: Interface,
    /// CAN FD (else classic).
    pub fd: bool,
    /// Nominal bit rate, bit/s.
    pub bitrate: u32,
    /// FD data-phase bit rate, bit/s (FD with bit-rate switch only).
    pub data_bitrate: Option<u32>,
}

/// The joint controller (book ch. 10), one gain per joint, with the units of its law.
#[derive(Debug, Clone, PartialEq)]
pub enum ControllerSpec {
    /// PD on the joint error (book §10.1.1).
    Pd {
        kp_nm_rad: Vec<f64>,
        kd_nm_s_rad: Vec<f64>,
        tau_max_nm: Vec<f64>,
    },
    /// PD with gravity compensation (book §10.1.2).
    PdGravity {
        kp_nm_rad: Vec<f64>,
        kd_nm_s_rad: Vec<f64>,
        tau_max_nm: Vec<f64>,
    },
    /// Inverse dynamics (computed torque, book §10.1.3): the gains act on accelerations.
    InverseDynamics {
        kp_1_s2: Vec<f64>,
        kd_1_s: Vec<f64>,
        tau_max_nm: Vec<f64>,
    },
    /// Inverse dynamics in task space (book §10.2.4), the joint trajectory mapped through the
    /// kinematics: gains per task axis [x, y, z, rx, ry, rz].
    TaskSpace {
        kp_1_s2: [f64; 6],
        kd_1_s: [f64; 6],
        tau_max_nm: Vec<f64>,
    },
    /// Admittance (hand-guiding, book §10.3.2 with f_r = 0) over the task-space loop.
    Admittance {
        kp_1_s2: [f64; 6],
        kd_1_s: [f64; 6],
        mass_kg: f64,
        damping_n_s_m: f64,
        deadband_n: f64,
        tau_max_nm: Vec<f64>,
    },
}

impl ControllerSpec {
    /// The TOML `kind` of this controller.
    pub fn kind(&self) -> &'static str {
        match self {
            ControllerSpec::Pd { .. } => "pd",
            ControllerSpec::PdGravity { .. } => "pd_gravity",
            ControllerSpec::InverseDynamics { .. } => "inverse_dynamics",
            ControllerSpec::TaskSpace { .. } => "task_space",
            ControllerSpec::Admittance { .. } => "admittance",
        }
    }

    /// The torque each joint's command is saturated to, N·m.
    pub fn tau_max_nm(&self) -> &[f64] {
        match self {
            ControllerSpec::Pd { tau_max_nm, .. }
            | ControllerSpec::PdGravity { tau_max_nm, .. }
            | ControllerSpec::InverseDynamics { tau_max_nm, .. }
            | ControllerSpec::TaskSpace { tau_max_nm, .. }
            | ControllerSpec::Admittance { tau_max_nm, .. } => tau_max_nm,
        }
    }
}

/// The MIT-style impedance the drives add to the feed-forward torque, per joint (all zeros:
/// torque mode).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DriveGains {
    pub kp_nm_rad: Vec<f64>,
    pub kd_nm_s_rad: Vec<f64>,
}

/// The motion to run after the approach.
#[derive(Debug, Clone, PartialEq)]
pub enum TrajectorySpec {
    /// Hold where the drives were enabled until told to stop.
    Hold,
    /// Linear segments with parabolic blends through via points (book §9.2). `kind =
    /// "trapezoid"` is this with exactly two points: the symmetric trapezoid of book §9.1,
    /// with the blend acceleration defaulting to each joint's limit.
    ViaPoints {
        points_rad: Vec<Vec<f64>>,
        times_s: Vec<f64>,
        blend_acceleration_rad_s2: Vec<f64>,
        /// Run it this many times (≥ 1).
        repeat: u32,
    },
}

/// Checks `loaded` once, without its DBC: every problem found, or the typed [`Config`].
pub fn validate(loaded: &Loaded) -> Result<Config, Vec<ConfigError>> {
    let mut p = Problems::new(&loaded.path.display().to_string());
    match validate::build(&loaded.file, &mut p) {
        Some(cfg) if p.list.is_empty() => Ok(cfg),
        _ => Err(p.list),
    }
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

    /// A DBC path, resolved (below a built-in config's directory, with `..` taken out:
    /// `<built-in>/dbc/robot.dbc`, see [`crate::files::embedded`]).
    pub fn resolve(&self, p: &Path) -> PathBuf {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            crate::files::embedded::normalize(&self.base_dir().join(p))
        }
    }
}

/// Reads and parses `path`: a regular file of at most [`crate::files::CONFIG_MAX`] bytes
/// (`/dev/zero` or a FIFO is refused before anything is read). Syntax errors, wrong types and
/// unknown keys come with the line and the key.
pub fn load(path: &Path) -> Result<Loaded, ConfigError> {
    let file = path.display().to_string();
    let text = crate::files::read_text_capped(path, crate::files::CONFIG_MAX, "config file")
        .map_err(|e| ConfigError {
            file: file.clone(),
            key: "(file)".into(),
            what: read_cause(path, &e),
        })?;
    parse(&text, path)
}

/// Why a file was not read, without its path (the error names the file once: the reader's
/// text starts with it).
pub(crate) fn read_cause(path: &Path, e: &crate::files::ReadError) -> String {
    let text = e.to_string();
    let prefix = format!("{}: ", path.display());
    text.strip_prefix(&prefix).unwrap_or(&text).to_string()
}

/// Parses config text as if read from `path`.
pub fn parse(text: &str, path: &Path) -> Result<Loaded, ConfigError> {
    let file = path.display().to_string();
    let parsed: ConfigFile = toml::from_str(text).map_err(|e| parse_error(&file, text, &e))?;
    Ok(Loaded {
        path: path.to_path_buf(),
        file: parsed,
        text: text.to_string(),
    })
}

/// A TOML error as `FILE: line N: KEY: what` (the key when the reader knows it: a wrong
/// value; a syntax error has none).
fn parse_error(file: &str, text: &str, e: &toml::de::Error) -> ConfigError {
    let mut key = match e.span() {
        Some(span) => {
            let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
            format!("line {line}")
        }
        None => "(file)".into(),
    };
    // The reader names the key only when it has no text to quote: without it, its message
    // ends in "in `joint.limits.position_rad`".
    let mut bare = e.clone();
    bare.set_input(None);
    let shown = bare.to_string();
    if let Some(path) = shown
        .trim_end()
        .rsplit_once("\nin `")
        .and_then(|(_, k)| k.strip_suffix('`'))
    {
        key = format!("{key}: {path}");
    }
    ConfigError {
        file: file.to_string(),
        key,
        what: e.message().trim_end().to_string(),
    }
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
