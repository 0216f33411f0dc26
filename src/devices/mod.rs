//! The device layer: DBC messages ↔ typed samples and commands, freshness, E2E checks,
//! multi-frame assembly.
//!
//! - [`e2e`]: CRC-8 SAE J1850 with a data ID, shared by receiver and simulated sender.
//! - [`DeviceLayer`] (in `layer.rs`): the gateway side. Built once from the config and the
//!   DBC (every message and signal index resolved up front), then [`DeviceLayer::on_frame`]
//!   turns each received frame into at most one [`DeviceEvent`] without allocating, and the
//!   command methods turn typed commands into frames.
//! - [`sim_side`]: the reverse direction for the simulated robot:
//!   [`sim_side::CommandDecoder`] (drive command, control and heartbeat frames → typed values).
//!   (The sensor side for tests, typed values → frames, is the test harness's `SensorEncoder`.)
//!
//! # Streams
//!
//! Every role message the gateway receives is a *stream* ([`StreamId`], [`StreamKind`]): one
//! per joint encoder, drive status and joint torque sensor, one per IMU part (accel, gyro,
//! mag), one per F/T half, the e-stop, the distance sensor and one per watched heartbeat.
//! Stream ids are assigned in that order and are the same in [`DeviceLayer`] and the test
//! harness's `SensorEncoder` built from the same config and DBC.
//!
//! # Checks, in the order they are made on each frame
//!
//! 1. The frame is on a stream's bus and ID (else it is ignored and counted,
//!    [`DeviceLayer::ignored`]; remote frames are ignored too).
//! 2. Its length is the DBC message's ([`FaultKind::WrongLength`]).
//! 3. CRC, where the role names one: the CRC-8 of [`e2e::frame_crc`] over the data ID
//!    (`id & 0xFF`) and every other payload byte must equal the CRC byte, whose position is
//!    taken from the DBC ([`FaultKind::Corrupted`]).
//! 4. Alive counter, where the role names one (for heartbeats: their `counter`): it must advance
//!    by exactly one modulo 2^bits. With `d = (new − last) mod 2^bits`: `d = 0` is
//!    [`FaultKind::Repeated`]; `2 ≤ d ≤ 2^(bits−1)` is [`FaultKind::Skipped`] (frames were
//!    lost); a larger `d` (a step backwards) is [`FaultKind::Reordered`] — unless the stream is
//!    stale at that moment, when it is reported as `Skipped` (a gap, not a reordering). The first
//!    frame of a stream sets the reference. The reference follows OK and Skipped frames, not
//!    Repeated, Reordered or Corrupted ones, so a late old frame does not break the sequence that
//!    follows it and after a loss the sequence resumes at the next frame.
//! 5. Physical values: every signal the role uses must be finite and inside its DBC range
//!    (`Decoded`'s `out_of_range`, [`FaultKind::OutOfRange`]); enumerations must have a known
//!    value ([`FaultKind::InvalidValue`]); the e-stop channels must disagree
//!    ([`FaultKind::EStopChannelsDisagree`]).
//! 6. Assembly (F/T wrench, IMU), see below.
//!
//! A frame failing any check delivers **no values** and does not refresh its stream's age:
//! following AUTOSAR E2E, data of REPEATED, WRONGSEQUENCE (skipped, reordered) and ERROR
//! (corrupted) frames is not used. Each fault is counted per stream ([`E2eCounts`],
//! [`DeviceLayer::e2e_counts`]) and reported once as [`DeviceEvent::Fault`].
//!
//! # Freshness
//!
//! Each sensor stream has a bound = clamp(cycle × `safety.freshness_factor`,
//! `safety.freshness_floor_ms`, max(`safety.freshness_ceiling_ms`, 2 cycles)) (defaults 20
//! cycles, 20 ms, 50 ms: [`Freshness`](roles::Freshness)), and each heartbeat cycle × `safety.heartbeat_factor`
//! (default 3), at least the floor, where the cycle is `1000 / rate_hz` ms when the role sets
//! `rate_hz`, else the DBC's `GenMsgCycleTime`; a heartbeat with `timeout_ms` uses that as its
//! bound. A stream with neither rate nor cycle time is an error at construction. The age is the
//! time since the last frame that passed every check; a stream never received is reported
//! as [`Staleness::NeverReceived`] (fail-safe start), an old one as [`Staleness::Stale`].
//!
//! Frozen data — a sender repeating a stuck value with a correctly advancing alive counter and
//! CRC — cannot be detected here in general: the frame is well-formed. Judging values that
//! stop changing when they should change is left to the safety supervisor.
//!
//! # Multi-frame samples
//!
//! - F/T: a [`WrenchSample`] is assembled only from a force frame followed by a torque frame
//!   with the same sample counter. A second force frame before its torque frame, or a torque
//!   frame whose counter differs from the pending force frame's, is [`FaultKind::Incomplete`]
//!   (reported on the stream of the frame that revealed it) and nothing mixed is ever delivered.
//!   A torque frame with no pending force frame is `Incomplete` too, except before the first
//!   force frame ever received (start-up in the middle of a sample). The force stream's age is
//!   refreshed by every good force frame, the torque stream's only by a completed wrench.
//! - IMU: accel and gyro come in separate frames. A good accel (or mag) frame is stored and
//!   delivers nothing; a good gyro frame delivers an [`ImuSample`] with the stored accel,
//!   provided that accel is fresh (within its stream's bound), and the stored mag if the mag
//!   stream is configured and fresh (else `mag_ut` is `None`). A gyro frame with no fresh
//!   accel delivers nothing (the accel stream shows up in [`DeviceLayer::stale`]).
//!
//! # Time
//!
//! Nothing here reads a clock: `now_ns` is passed in, and every sample's `t_ns` is the
//! `now_ns` of the frame that completed it (the runtime passes the frame's receive timestamp
//! there when it has one; what matters is that one clock is used throughout).
//!
//! # The e-stop
//!
//! [`EStop`] is delivered only when `pressed` and `pressed_inv` disagree (when the role has
//! both channels). Agreement is [`FaultKind::EStopChannelsDisagree`] — named after the
//! requirement that they disagree. **Callers must treat that fault, and a stale or never
//! received e-stop stream, as pressed.**

pub mod e2e;
pub(crate) mod layer;
pub mod profile;
pub(crate) mod resolve;
pub mod roles;
pub mod sim_side;

#[cfg(test)]
mod tests;

pub use layer::DeviceLayer;
pub use roles::Roles;

use crate::can::{CanId, FrameError};
use crate::dbc::EncodeError;

/// A received stream (one role message), an index assigned at construction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct StreamId(pub u16);

/// What a stream carries. Joint and node numbers are indices into `cfg.joints` and
/// `cfg.heartbeats` (0-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum StreamKind {
    Encoder { joint: usize },
    DriveStatus { joint: usize },
    JointTorque { joint: usize },
    ImuAccel,
    ImuGyro,
    ImuMag,
    FtForce,
    FtTorque,
    EStop,
    Distance,
    Heartbeat { node: usize },
}

/// The role name of a stream, as `--fault` targets name the simulated robot's streams:
/// `encoderN`, `statusN` (drive status), `torqueN` (joint torque sensor), N the joint from 1;
/// `imu` (accel, gyro and mag parts), `ft` (both halves), `estop`, `distance`; `heartbeatN`, N
/// the `[[heartbeat]]` entry from 1. Parts of one sensor share its name; the DBC message tells
/// them apart.
impl std::fmt::Display for StreamKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            StreamKind::Encoder { joint } => write!(f, "encoder{}", joint + 1),
            StreamKind::DriveStatus { joint } => write!(f, "status{}", joint + 1),
            StreamKind::JointTorque { joint } => write!(f, "torque{}", joint + 1),
            StreamKind::ImuAccel | StreamKind::ImuGyro | StreamKind::ImuMag => f.write_str("imu"),
            StreamKind::FtForce | StreamKind::FtTorque => f.write_str("ft"),
            StreamKind::EStop => f.write_str("estop"),
            StreamKind::Distance => f.write_str("distance"),
            StreamKind::Heartbeat { node } => write!(f, "heartbeat{}", node + 1),
        }
    }
}

impl StreamKind {
    /// The joint (index into `cfg.joints`) the stream belongs to, if any.
    pub fn joint(self) -> Option<usize> {
        match self {
            StreamKind::Encoder { joint }
            | StreamKind::DriveStatus { joint }
            | StreamKind::JointTorque { joint } => Some(joint),
            _ => None,
        }
    }
}

/// A joint encoder reading: the raw counter as on the wire (wraps; the fusion layer unwraps it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EncoderSample {
    /// Index into `cfg.joints`.
    pub joint: usize,
    /// The raw counter bits.
    pub counts: u32,
    /// Time of the frame, ns.
    pub t_ns: u64,
}

/// An IMU sample, assembled from the accel and gyro frames (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuSample {
    /// Specific force, m/s², sensor frame.
    pub accel_m_s2: [f64; 3],
    /// Angular rate, rad/s, sensor frame.
    pub gyro_rad_s: [f64; 3],
    /// Magnetic field, µT, when a magnetometer is configured and fresh.
    pub mag_ut: Option<[f64; 3]>,
    /// Time of the gyro frame, ns.
    pub t_ns: u64,
}

/// A force-torque sample, assembled from one force and one torque frame of the same counter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WrenchSample {
    /// Force, N, sensor frame.
    pub force_n: [f64; 3],
    /// Torque, N·m, sensor frame.
    pub torque_nm: [f64; 3],
    /// The sample counter both frames carried (its low 8 bits).
    pub sample: u8,
    /// Time of the torque frame, ns.
    pub t_ns: u64,
}

/// A joint torque sensor reading.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointTorqueSample {
    /// Index into `cfg.joints`.
    pub joint: usize,
    /// Torque, N·m.
    pub torque_nm: f64,
    /// Time of the frame, ns.
    pub t_ns: u64,
}

/// The drive's power state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DriveState {
    Disabled,
    Enabled,
    Fault,
}

/// Expands the drive fault-code table below: the enum, its numbers and its names.
macro_rules! drive_fault_codes {
    ($( $(#[$doc:meta])* $Code:ident = $number:literal, )*) => {
        /// The drive's fault code, by the DBC's `VAL_` names (the variant names); the numbers
        /// are those of the shipped DBC's `Fault_Jn` (`dbc/robot.dbc`), which the simulated
        /// drives send.
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        pub enum DriveFaultCode {
            $( $(#[$doc])* $Code, )*
            /// A raw value with none of the names above.
            Unknown(u32),
        }

        impl DriveFaultCode {
            /// Every named code, in number order.
            pub const NAMED: [DriveFaultCode; [$($number,)*].len()] =
                [$(DriveFaultCode::$Code,)*];

            /// The raw value of the DBC's `Fault_Jn` signal.
            pub fn number(self) -> u32 {
                match self {
                    $( DriveFaultCode::$Code => $number, )*
                    DriveFaultCode::Unknown(n) => n,
                }
            }

            /// The code of a raw value (`Unknown` for a value with no name).
            pub fn from_number(n: u32) -> Self {
                match n {
                    $( $number => DriveFaultCode::$Code, )*
                    n => DriveFaultCode::Unknown(n),
                }
            }

            /// The DBC's `VAL_` name; `None` for `Unknown`.
            pub fn name(self) -> Option<&'static str> {
                match self {
                    $( DriveFaultCode::$Code => Some(stringify!($Code)), )*
                    DriveFaultCode::Unknown(_) => None,
                }
            }

            /// The code named `name` in a DBC's `VAL_` list.
            pub fn from_name(name: &str) -> Option<Self> {
                match name {
                    $( stringify!($Code) => Some(DriveFaultCode::$Code), )*
                    _ => None,
                }
            }
        }
    };
}

drive_fault_codes! {
    /// No fault.
    None = 0,
    OverCurrent = 1,
    OverTemperature = 2,
    /// The drive's command watchdog expired.
    CommandTimeout = 3,
    EncoderFault = 4,
    UnderVoltage = 5,
    TorqueLimit = 6,
    OverVoltage = 7,
    /// The power stage, its gate driver or the drive's own hardware or calibration.
    DriverFault = 8,
}

/// A drive's status frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriveStatus {
    /// Index into `cfg.joints`.
    pub joint: usize,
    pub state: DriveState,
    pub fault: DriveFaultCode,
    /// Position as the drive reports it, rad.
    pub position_rad: f64,
    /// Velocity, rad/s.
    pub velocity_rad_s: f64,
    /// Phase current, A, when the drive reports it.
    pub current_a: Option<f64>,
    /// Output torque, N·m, when the drive reports it (a profile drive).
    pub torque_nm: Option<f64>,
    /// The vendor's own fault code and name (a profile drive).
    pub vendor_fault: Option<profile::VendorFault>,
    /// Drive temperature, °C, when the role names the signal.
    pub temperature_c: Option<f64>,
    /// Time of the frame, ns.
    pub t_ns: u64,
}

/// A CANopen NMT state (CiA 301 heartbeat values).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum NmtState {
    /// 0.
    BootUp,
    /// 4.
    Stopped,
    /// 5.
    Operational,
    /// 127.
    PreOperational,
    /// Any other value.
    Unknown(u8),
}

impl NmtState {
    /// From the raw value.
    pub fn from_raw(raw: u8) -> Self {
        match raw {
            0 => NmtState::BootUp,
            4 => NmtState::Stopped,
            5 => NmtState::Operational,
            127 => NmtState::PreOperational,
            n => NmtState::Unknown(n),
        }
    }

    /// The raw value.
    pub fn raw(self) -> u8 {
        match self {
            NmtState::BootUp => 0,
            NmtState::Stopped => 4,
            NmtState::Operational => 5,
            NmtState::PreOperational => 127,
            NmtState::Unknown(n) => n,
        }
    }
}

/// A heartbeat of a watched node.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Heartbeat {
    /// Index into `cfg.heartbeats`.
    pub node: usize,
    pub state: NmtState,
    /// The heartbeat counter, when the role names it (it is checked as an alive counter).
    pub counter: Option<u32>,
    /// Time of the frame, ns.
    pub t_ns: u64,
}

/// The emergency-stop button. Only delivered when its two channels are consistent; see the
/// module docs: a [`FaultKind::EStopChannelsDisagree`] fault or a stale stream must be treated
/// as pressed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EStop {
    pub pressed: bool,
    /// Time of the frame, ns.
    pub t_ns: u64,
}

/// The human-distance sensor (speed and separation monitoring).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Distance {
    /// Distance to the nearest person, m.
    pub distance_m: f64,
    /// Their approach speed (positive when approaching), m/s, when the role names the signal.
    pub approach_speed_m_s: Option<f64>,
    /// The sensor's valid flag; `true` when the role names no valid signal.
    pub valid: bool,
    /// Time of the frame, ns.
    pub t_ns: u64,
}

/// What went wrong with a frame (or with assembling a sample).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FaultKind {
    /// The alive counter did not advance (AUTOSAR REPEATED).
    Repeated,
    /// The alive counter jumped forward by more than one: frames were lost (WRONGSEQUENCE).
    Skipped,
    /// The alive counter went backwards: an old frame arrived late (WRONGSEQUENCE).
    Reordered,
    /// The CRC does not match (ERROR).
    Corrupted,
    /// The payload length is not the DBC message's, bytes.
    WrongLength { expected: u8, got: u8 },
    /// A signal (index into the DBC message's signals) is NaN, infinite or outside its range.
    OutOfRange { signal: usize },
    /// An enumerated signal (index into the DBC message's signals) has a value with no meaning.
    InvalidValue { signal: usize },
    /// The e-stop's `pressed` and `pressed_inv` agree. Treat as pressed.
    EStopChannelsDisagree,
    /// A multi-frame sample could not be assembled (F/T halves of different samples, or one
    /// half missing).
    Incomplete,
}

/// A fault on a stream.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DeviceFault {
    pub stream: StreamId,
    pub kind: FaultKind,
    /// When it was seen, ns.
    pub t_ns: u64,
    /// For [`FaultKind::OutOfRange`] and [`FaultKind::InvalidValue`]: the signal's decoded
    /// value, when the frame carries the signal.
    pub value: Option<f64>,
}

/// What one received frame produced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DeviceEvent {
    Encoder(EncoderSample),
    Imu(ImuSample),
    Wrench(WrenchSample),
    JointTorque(JointTorqueSample),
    DriveStatus(DriveStatus),
    Heartbeat(Heartbeat),
    EStop(EStop),
    Distance(Distance),
    Fault(DeviceFault),
}

/// Counts per stream: frames accepted, and each kind of fault.
///
/// `incomplete` counts assembly faults, which may be reported on a frame that was itself good
/// (a second F/T force frame is good and pending, the one before it is incomplete): such a
/// frame is counted in `ok` too.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct E2eCounts {
    /// Frames that passed every check.
    pub ok: u64,
    pub repeated: u64,
    pub skipped: u64,
    pub reordered: u64,
    pub corrupted: u64,
    pub wrong_length: u64,
    pub out_of_range: u64,
    pub invalid_value: u64,
    pub estop_disagree: u64,
    pub incomplete: u64,
}

impl E2eCounts {
    fn count(&mut self, kind: FaultKind) {
        let c = match kind {
            FaultKind::Repeated => &mut self.repeated,
            FaultKind::Skipped => &mut self.skipped,
            FaultKind::Reordered => &mut self.reordered,
            FaultKind::Corrupted => &mut self.corrupted,
            FaultKind::WrongLength { .. } => &mut self.wrong_length,
            FaultKind::OutOfRange { .. } => &mut self.out_of_range,
            FaultKind::InvalidValue { .. } => &mut self.invalid_value,
            FaultKind::EStopChannelsDisagree => &mut self.estop_disagree,
            FaultKind::Incomplete => &mut self.incomplete,
        };
        *c = c.saturating_add(1);
    }
}

/// Why a stream is not fresh.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Staleness {
    /// No good frame ever arrived (fail-safe start: not fresh).
    NeverReceived,
    /// The last good frame is older than the bound; its age, ns.
    Stale { age_ns: u64 },
}

/// A drive control command.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DriveCtrl {
    Enable,
    Disable,
    ClearFault,
}

/// What a stream is, for diagnostics and tests.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StreamInfo<'a> {
    pub kind: StreamKind,
    /// The config key of the role, e.g. `joint[0].encoder` or `imu.accel`.
    pub key: &'a str,
    /// Index into `cfg.buses`.
    pub bus: usize,
    pub id: CanId,
    /// The DBC message name.
    pub message: &'a str,
    /// The freshness bound, ns.
    pub bound_ns: u64,
    /// The alive counter: index into the message's signals and its width in bits.
    pub alive: Option<(usize, u32)>,
    /// The CRC: index into the message's signals and its payload byte.
    pub crc: Option<(usize, usize)>,
}

/// Errors of building the device layer and of encoding commands.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DeviceError {
    #[error("{key}: no message '{message}' in the DBC")]
    MissingMessage { key: String, message: String },
    #[error("{key}: message {message} has no signal '{signal}'")]
    MissingSignal {
        key: String,
        message: String,
        signal: String,
    },
    #[error("{key}: no [[bus]] named '{bus}'")]
    UnknownBus { key: String, bus: String },
    #[error(
        "{key}: message {message} has neither rate_hz in the config nor GenMsgCycleTime in the \
         DBC, so its freshness cannot be judged"
    )]
    NoCycle { key: String, message: String },
    #[error("{key}: {what}")]
    BadFreshness { key: String, what: String },
    #[error("{key}: signal {signal}: {what}")]
    BadSignal {
        key: String,
        signal: String,
        what: String,
    },
    #[error("{key}: message {message} on bus {bus} is already used by {other}")]
    DuplicateStream {
        key: String,
        other: String,
        message: String,
        bus: String,
    },
    #[error("{key}: signal {signal} has no choice named '{choice}'")]
    MissingChoice {
        key: String,
        signal: String,
        choice: String,
    },
    #[error("{key}: {what}")]
    Profile { key: String, what: String },
    #[error("joint {joint}'s drive: {source}")]
    ProfileCommand {
        joint: usize,
        source: profile::ProfileError,
    },
    #[error("no joint {0}")]
    NoSuchJoint(usize),
    #[error(
        "joint {0}'s drive is described by a DBC, which has no set-zero message (a drive profile has one)"
    )]
    NoSetZero(usize),
    #[error("no heartbeat node {0}")]
    NoSuchNode(usize),
    #[error("the config has no [gateway] heartbeat")]
    NoHeartbeat,
    #[error("this stream is not of the kind the call needs")]
    WrongStream,
    #[error("{field} = {value} is not a finite number")]
    NotFinite { field: &'static str, value: f64 },
    #[error(
        "joint {joint}: {field} = {value} is outside the signal's range [{min}, {max}]; refused"
    )]
    CommandOutOfRange {
        joint: usize,
        field: &'static str,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error(transparent)]
    Encode(#[from] EncodeError),
    #[error(transparent)]
    Frame(#[from] FrameError),
}
