//! The safety supervisor (issue 6): a pure, latched state machine run on every received
//! frame ([`Supervisor::on_frame_event`]) and every control tick ([`Supervisor::on_tick`]).
//!
//! * [`config`]: [`SafetyParams`] (stop category per fault class, thresholds, SSM terms).
//! * [`limits`]: [`JointLimits`], the per-joint limits (`[joint.limits]` of the config).
//! * [`ssm`]: protective separation distance, book eq. 12.1 (§12.3.3).
//! * [`pfl`]: body-region limits, book Table 12.3 and eq. 12.2 (§12.3.4).
//! * [`supervisor`]: the state machine, the reactions, the command gate and the stop log.
//!
//! Stop categories follow IEC 60204-1 (docs/ARCHITECTURE.md, "Facts we rely on"):
//! 0 = disable the drives now; 1 = ramp to standstill within `stop_ramp_ms`, then disable
//! (escalating to 0 if standstill is late); 2 = ramp, then hold position under power with
//! standstill monitored (leaving it escalates to 0). A stop latches until [`Supervisor::reset`]
//! and then `healthy_interval_ms` with no active fault. The supervisor starts stopped
//! (fail-safe start, docs/ARCHITECTURE.md, "Safety model").
//!
//! Nothing here allocates, locks, reads a clock or panics after construction; time comes in
//! as ns on a monotonic clock.

use crate::can::error::{BusError, ErrorState};
use crate::joints::MAX_JOINTS;

mod cause;
mod class;
pub mod config;
pub mod limits;
pub mod pfl;
pub mod ssm;
pub mod supervisor;

pub use cause::{Cause, E2eKind, FaultDetail, Quantity, decimals_for_step, round_to};
pub use class::FaultClass;
pub use config::{Categories, SafetyError, SafetyParams, SsmParams};
pub use limits::JointLimits;
pub use pfl::BodyRegion;
pub use supervisor::{CommandKind, ResetRefused, Supervisor};

/// Streams a tick can report on (encoders, sensors, heartbeats).
pub const MAX_STREAMS: usize = 32;
/// Buses a frame event can name.
pub const MAX_BUSES: usize = 8;
/// Stop records kept; when full the oldest is dropped (and counted).
pub const STOP_LOG_LEN: usize = 64;

/// IEC 60204-1 stop category; serialised as its number (0, 1, 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum StopCategory {
    /// Remove drive power now.
    Cat0,
    /// Controlled ramp to standstill, then remove power.
    Cat1,
    /// Controlled stop, then hold under power with standstill monitored.
    Cat2,
}

impl StopCategory {
    /// 0, 1 or 2.
    pub fn number(self) -> u8 {
        match self {
            StopCategory::Cat0 => 0,
            StopCategory::Cat1 => 1,
            StopCategory::Cat2 => 2,
        }
    }

    /// The category of a [`number`](Self::number).
    pub fn from_number(n: u8) -> Option<Self> {
        match n {
            0 => Some(StopCategory::Cat0),
            1 => Some(StopCategory::Cat1),
            2 => Some(StopCategory::Cat2),
            _ => None,
        }
    }
}

/// The robot state when a stop was decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Snapshot {
    /// Joints in use.
    pub n: usize,
    /// Last known joint positions, rad.
    pub q_rad: [f64; MAX_JOINTS],
    /// Last known joint velocities, rad/s.
    pub qd_rad_s: [f64; MAX_JOINTS],
    /// Last known tool speed, m/s.
    pub tool_speed_m_s: Option<f64>,
    /// Last known human separation, m.
    pub separation_m: Option<f64>,
}

/// One stop decision (a new stop or an escalation of one).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopRecord {
    /// When the supervisor decided, ns.
    pub t_ns: u64,
    /// Why.
    pub cause: Cause,
    /// The category it started (or escalated to).
    pub category: StopCategory,
    /// From the violating frame's receive timestamp (or the deadline a stream missed) to the
    /// decision, ns; the runtime adds the frame hand-off time.
    pub latency_ns: u64,
    /// The state at the decision.
    pub snapshot: Snapshot,
}

/// The supervisor's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SupervisorState {
    /// Motion allowed.
    Running,
    /// Ramping to standstill (category 1 or 2).
    Stopping {
        /// Cat1 or Cat2.
        category: StopCategory,
    },
    /// Drives disabled (after a category 0 stop, or a category 1 stop at standstill; also the
    /// fail-safe start state, as category 0).
    Stopped {
        /// The stop that brought it here.
        category: StopCategory,
    },
    /// Category 2 at standstill: holding under power, standstill monitored.
    Holding,
    /// A reset was accepted; waiting out the healthy interval (still disabled or holding).
    ResetPending,
}

impl SupervisorState {
    /// A stable name for the state (written into recordings and shown to the operator).
    pub fn name(self) -> &'static str {
        use StopCategory as C;
        match self {
            SupervisorState::Running => "running",
            SupervisorState::Stopping { category: C::Cat0 } => "stopping_cat0",
            SupervisorState::Stopping { category: C::Cat1 } => "stopping_cat1",
            SupervisorState::Stopping { category: C::Cat2 } => "stopping_cat2",
            SupervisorState::Stopped { category: C::Cat0 } => "stopped_cat0",
            SupervisorState::Stopped { category: C::Cat1 } => "stopped_cat1",
            SupervisorState::Stopped { category: C::Cat2 } => "stopped_cat2",
            SupervisorState::Holding => "holding",
            SupervisorState::ResetPending => "reset_pending",
        }
    }
}

/// What the runtime must do this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// Normal operation: pass motion commands through [`Supervisor::gate`].
    Run,
    /// Track this velocity ramp (and its integrated positions) toward standstill.
    Ramp {
        /// Joints in use.
        n: usize,
        /// Position reference, rad.
        q_ref_rad: [f64; MAX_JOINTS],
        /// Velocity reference, rad/s (ramped to 0 at the acceleration limits).
        qd_ref_rad_s: [f64; MAX_JOINTS],
    },
    /// Hold these positions under power (zero-velocity hold).
    Hold {
        /// Joints in use.
        n: usize,
        /// Position to hold, rad.
        q_hold_rad: [f64; MAX_JOINTS],
    },
    /// Send the disable / STO command to every drive.
    Disable,
}

/// Per-frame input, decided as its frame arrives. Timestamps are receive times, ns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SafetyInput {
    /// An encoder (or fused) joint sample.
    Joint {
        /// Joint index.
        joint: usize,
        /// Position, rad.
        q_rad: f64,
        /// Velocity, rad/s.
        qd_rad_s: f64,
        /// Receive time, ns.
        t_rx_ns: u64,
    },
    /// A measured joint torque.
    JointTorque {
        /// Joint index.
        joint: usize,
        /// Torque, N·m.
        tau_nm: f64,
        /// Receive time, ns.
        t_rx_ns: u64,
    },
    /// An assembled F/T force (tool frame or base, only the magnitude is used), N.
    Wrench {
        /// Force [Fx, Fy, Fz], N.
        force_n: [f64; 3],
        /// Receive time, ns.
        t_rx_ns: u64,
    },
    /// The E-stop input.
    EStop {
        /// The button is pressed (or its circuit open).
        pressed: bool,
        /// Receive time, ns.
        t_rx_ns: u64,
    },
    /// A drive's status; `fault_code: Some` while the drive reports a fault.
    DriveStatus {
        /// Joint index.
        joint: usize,
        /// Fault code, if faulted.
        fault_code: Option<u32>,
        /// Receive time, ns.
        t_rx_ns: u64,
    },
    /// An E2E check failed on a frame.
    E2eFault {
        /// Stream index.
        stream: u8,
        /// Which check.
        kind: E2eKind,
        /// Receive time, ns.
        t_rx_ns: u64,
    },
    /// The device layer refused a frame for the value of one of its signals (not finite,
    /// outside the DBC range, or an enumeration value with no meaning): `non_finite` or
    /// `out_of_range`, not an E2E failure.
    BadValue {
        /// Stream index.
        stream: u8,
        /// The signal, an index into the stream's DBC message's signals.
        signal: u16,
        /// The decoded value (NaN when the signal is absent from the frame).
        value: f64,
        /// Receive time, ns.
        t_rx_ns: u64,
    },
    /// A bus's fault-confinement state changed.
    Bus {
        /// Bus index (< [`MAX_BUSES`]).
        bus: u8,
        /// The new state.
        state: ErrorState,
        /// Receive time of the error frame, ns.
        t_rx_ns: u64,
    },
    /// The IMU disagrees with the encoders (a plausibility fault; the detail is
    /// [`FaultDetail::Imu`]).
    ImuDisagrees {
        /// What disagrees.
        detail: FaultDetail,
        /// Receive time of the IMU sample that decided it, ns.
        t_rx_ns: u64,
    },
    /// The TX queue of a bus refused a frame (ENOBUFS).
    TxQueueFull {
        /// Bus index.
        bus: u8,
        /// When it was seen, ns.
        t_ns: u64,
    },
}

impl SafetyInput {
    /// The bus-state event an error frame tells of, if any.
    pub fn from_bus_error(bus: u8, e: &BusError) -> Option<Self> {
        e.state().map(|state| SafetyInput::Bus {
            bus,
            state,
            t_rx_ns: e.t_rx_ns(),
        })
    }
}

/// What a stream is, for the fault class its staleness maps to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamClass {
    /// A sensor or encoder stream (stale → [`FaultClass::Stale`]).
    Sensor,
    /// A node heartbeat (missing → [`FaultClass::Heartbeat`]).
    Heartbeat,
}

/// Freshness of one stream, filled by the device layer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamStatus {
    /// What it is.
    pub kind: StreamClass,
    /// Receive time of its newest good frame, ns; `None`: never received.
    pub last_rx_ns: Option<u64>,
    /// Maximum age, ns (the stream's freshness bound, see `devices::roles::Freshness`).
    pub max_age_ns: u64,
}

impl StreamStatus {
    /// An unused slot.
    pub const UNUSED: Self = Self {
        kind: StreamClass::Sensor,
        last_rx_ns: None,
        max_age_ns: 0,
    };
}

/// What a drive last reported of its joint (its status frame), for plausibility against the
/// joint's encoder.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveReport {
    /// Position, rad.
    pub q_rad: f64,
    /// Velocity, rad/s.
    pub qd_rad_s: f64,
}

/// A person seen by the separation sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HumanInput {
    /// Separation from the nearest hazardous robot part, m.
    pub distance_m: f64,
    /// The person's speed toward the robot, m/s; `None`: not measured (ISO 13855 value).
    pub speed_m_s: Option<f64>,
    /// The robot's speed toward the person, m/s; `None`: the tool speed is used.
    pub robot_speed_toward_m_s: Option<f64>,
}

/// A classified contact on a body region (PFL).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactInput {
    /// The region touched.
    pub region: BodyRegion,
    /// Contact force, N.
    pub force_n: f64,
    /// Contact pressure if the area is known, N/cm².
    pub pressure_n_cm2: Option<f64>,
    /// Transient (< 50 ms, no clamping) rather than quasi-static.
    pub transient: bool,
}

/// Per-tick input: the fused state and the health the runtime knows. Plain data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickInput {
    /// Joints in use (must equal the supervisor's).
    pub n: usize,
    /// Joint positions, rad.
    pub q_rad: [f64; MAX_JOINTS],
    /// Joint velocities, rad/s.
    pub qd_rad_s: [f64; MAX_JOINTS],
    /// Joint accelerations, rad/s², if estimated.
    pub qdd_rad_s2: Option<[f64; MAX_JOINTS]>,
    /// Measured joint torques, N·m.
    pub tau_measured_nm: Option<[f64; MAX_JOINTS]>,
    /// External torque estimate (fusion), N·m.
    pub tau_ext_nm: Option<[f64; MAX_JOINTS]>,
    /// The velocity the controller is commanding, rad/s (frozen-encoder detection).
    pub qd_cmd_rad_s: [f64; MAX_JOINTS],
    /// What each drive last reported (`None`: no status yet), for the plausibility of the
    /// encoders.
    pub drive: [Option<DriveReport>; MAX_JOINTS],
    /// Receive time of the newest frame the state was built from, ns (for latency).
    pub t_sample_ns: u64,
    /// Tool (TCP) speed, m/s.
    pub tool_speed_m_s: Option<f64>,
    /// The nearest person, if one is seen.
    pub human: Option<HumanInput>,
    /// A contact, if one is classified.
    pub contact: Option<ContactInput>,
    /// Freshness of the streams in use (`n_streams` of them).
    pub streams: [StreamStatus; MAX_STREAMS],
    /// Streams in use.
    pub n_streams: usize,
    /// How late this tick runs: the first deadline its loop missed was this long ago, ns (0:
    /// on time). Stream ages are judged at that deadline, and the lateness itself against
    /// the overrun tolerance.
    pub late_ns: u64,
}

impl TickInput {
    /// `n` joints at rest at `q_rad`, no optional data, no streams.
    pub fn at_rest(q_rad: &[f64]) -> Self {
        let n = q_rad.len().min(MAX_JOINTS);
        let mut q = [0.0; MAX_JOINTS];
        q[..n].copy_from_slice(&q_rad[..n]);
        Self {
            n,
            q_rad: q,
            qd_rad_s: [0.0; MAX_JOINTS],
            qdd_rad_s2: None,
            tau_measured_nm: None,
            tau_ext_nm: None,
            qd_cmd_rad_s: [0.0; MAX_JOINTS],
            drive: [None; MAX_JOINTS],
            t_sample_ns: 0,
            tool_speed_m_s: None,
            human: None,
            contact: None,
            streams: [StreamStatus::UNUSED; MAX_STREAMS],
            n_streams: 0,
            late_ns: 0,
        }
    }
}
