//! Drive profiles: the CAN protocols of real motors, as first-class drives.
//!
//! A joint's drive is either described by DBC messages (`[joint.drive] command/control/status`,
//! the simulated robot's own `dbc/robot.dbc` drives) or by a **profile**
//! (`[joint.drive] profile = "damiao"`, `model = "DM4310"`, its CAN IDs): a protocol this
//! module knows. Each profile owns, in one file:
//!
//! - its frames (a codec written from the vendor's documented layout; the facts and the test
//!   vectors are in docs/drives.md),
//! - its enable / disable / clear-fault / set-zero frames and the states it waits for,
//! - its feedback decoding, the vendor's fault and status codes mapped to the supervisor's
//!   drive-fault classes ([`DriveFaultCode`]) with the vendor's own names ([`VendorFault`]),
//! - its drive-side watchdog, configured at start-up ([`DriveCodec::configure`]), or a
//!   statement that the drive has none cangate can set ([`Watchdog`]),
//! - and its simulated counterpart ([`SimDrive`]): the same protocol answered by the same
//!   state machine and watchdog, for `cangate run --sim` and the tests.
//!
//! The gateway side is [`DriveCodec`]; [`build`] makes one from the config's
//! [`ProfileRole`], [`build_sim`] its simulated drive. Neither side allocates per frame.

pub mod cia402;
pub mod cubemars;
pub mod damiao;
pub mod mit;
pub mod moteus;
pub mod myactuator;
pub mod odrive;
pub mod robstride;

use serde::Deserialize;

use crate::can::{CanId, Frame};

use super::{DriveCtrl, DriveFaultCode, DriveState};

/// A motion command in joint units: the terms of the law τ = kp·(q* − q) + kd·(q̇* − q̇) + τ_ff
/// that impedance drives (MIT-style) apply themselves. Profiles whose drive has no such law
/// use what their protocol carries (a position drive: `q_rad` and the feed-forwards).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Motion {
    pub q_rad: f64,
    pub qd_rad_s: f64,
    /// N·m/rad.
    pub kp: f64,
    /// N·m·s/rad.
    pub kd: f64,
    /// Feed-forward torque, N·m.
    pub tau_nm: f64,
}

/// A vendor's fault code, its name as the vendor writes it, and the supervisor's class.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct VendorFault {
    /// The raw code (a number, or a bit of a bit field).
    pub code: u32,
    /// The vendor's name, e.g. `"over-voltage"`, `"WATCHDOG_TIMER_EXPIRED"`.
    pub name: &'static str,
    pub class: DriveFaultCode,
}

/// What a drive reports about itself (one feedback frame, or a profile's frames put together).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Feedback {
    pub state: DriveState,
    /// The fault, when `state` is `Fault` (or a warning the drive raises while enabled).
    pub fault: Option<VendorFault>,
    /// Output-shaft position, rad.
    pub position_rad: f64,
    /// Output-shaft velocity, rad/s.
    pub velocity_rad_s: f64,
    /// Output torque the drive reports (measured or commanded), N·m; NaN while the drive has
    /// not said (an ODrive before its first Get_Torques).
    pub torque_nm: f64,
    /// Drive (or motor) temperature, °C.
    pub temperature_c: Option<f64>,
}

/// What a drive has acknowledged (a parameter write, a mode change).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ack {
    /// The drive-side watchdog was set.
    Watchdog,
    /// The control mode was set.
    Mode,
    /// Another parameter or request was acknowledged.
    Other,
}

/// A received frame, as a profile reads it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Decode {
    /// Not this drive's frame.
    NotMine,
    /// This drive's frame, with nothing to deliver yet (a part kept for the next feedback).
    Kept,
    /// A complete feedback sample.
    Feedback(Feedback),
    /// An acknowledgement.
    Ack(Ack),
    /// This drive's frame, but malformed: the length, or a field with no meaning.
    Bad(BadFrame),
}

/// Why a frame from a drive was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BadFrame {
    WrongLength {
        expected: usize,
        got: usize,
    },
    /// A field with a value the protocol does not define.
    InvalidValue,
}

/// Where a drive's start-up configuration stands.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Setup {
    /// Requests are unanswered.
    Pending,
    /// Everything was acknowledged and agrees with the config.
    Done,
    /// The drive answered something the config cannot run with: why, for the operator.
    Failed(String),
}

/// The drive-side command watchdog: what the profile can do about it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Watchdog {
    /// Set by [`DriveCodec::configure`] at start-up to this timeout.
    Configured { timeout_ms: f64 },
    /// The drive has one, but cangate cannot set it over this protocol: how to set it.
    External { how: &'static str },
    /// The drive has none over this protocol: a silent host leaves it on its last command.
    None { why: &'static str },
}

/// The range of each command term the protocol can carry (for `cangate check`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CommandRanges {
    pub position_rad: (f64, f64),
    pub velocity_rad_s: (f64, f64),
    pub kp: (f64, f64),
    pub kd: (f64, f64),
    pub torque_nm: (f64, f64),
}

/// One frame of a profile's traffic, for the bus-load budget.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameShape {
    pub len: usize,
    pub extended: bool,
    pub fd: bool,
}

/// A profile's traffic per control cycle: the frames sent and the frames received. Drives that
/// stream their status at their own rate give those frames with the rate.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Traffic {
    /// Sent every control cycle.
    pub per_cycle_tx: Vec<FrameShape>,
    /// Received every control cycle (replies).
    pub per_cycle_rx: Vec<FrameShape>,
    /// Received at their own rate, Hz.
    pub streamed_rx: Vec<(FrameShape, f64)>,
}

impl Traffic {
    /// One command per cycle, answered by one reply of the same shape.
    pub fn request_reply(shape: FrameShape) -> Traffic {
        Traffic {
            per_cycle_tx: vec![shape],
            per_cycle_rx: vec![shape],
            streamed_rx: Vec::new(),
        }
    }
}

/// What a protocol needs once per bus rather than once per drive (CANopen's SYNC and the
/// gateway's heartbeat): the device layer sends it, once per bus whatever the number of drives
/// that ask for it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BusService {
    /// A SYNC (`0x080`, no data) at the end of every control cycle, after the commands.
    pub sync: bool,
    /// The gateway's CANopen node: its heartbeat `0x700 + node`, Operational, every
    /// `heartbeat_period_ns`.
    pub heartbeat_node: u8,
    pub heartbeat_period_ns: u64,
}

/// Why a command cannot be encoded.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ProfileError {
    #[error("{term} = {value} is not finite")]
    NotFinite { term: &'static str, value: f64 },
    #[error("{0}")]
    Frame(#[from] crate::can::FrameError),
}

/// Why a profile cannot be built from the config.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ProfileConfigError {
    #[error("model '{model}' is not a {profile} model; known: {known}")]
    UnknownModel {
        profile: &'static str,
        model: String,
        known: String,
    },
    #[error("{key}: {what}")]
    Bad { key: &'static str, what: String },
}

/// The gateway's side of one drive's protocol.
///
/// Frames go to `out`; a method that sends nothing leaves it untouched. Methods do not
/// allocate and do not panic on any input.
pub trait DriveCodec: std::fmt::Debug + Send {
    /// `damiao DM4310 id 0x01`: the profile, model and address, for messages.
    fn describe(&self) -> String;
    /// Every ID this drive's frames are sent on (the TX allowlist).
    fn tx_ids(&self) -> Vec<CanId>;
    /// IDs sent on that vary in some bits, as `(id, mask)` (RobStride carries the torque in
    /// its motion frame's ID): allowed when they agree with `id` on the mask's bits.
    fn tx_masked(&self) -> Vec<(CanId, u32)> {
        Vec::new()
    }
    /// The IDs its feedback arrives on, as `(id, mask)`: a frame is this drive's when
    /// `frame_id & mask == id & mask` (a mask of all ones but for bits the drive varies).
    fn rx_ids(&self) -> Vec<(CanId, u32)>;
    /// The frames that set the drive up before it is enabled: the drive-side watchdog, the
    /// control mode, and the read-back of what must match the config. Sent (by the caller,
    /// repeatedly) while [`DriveCodec::setup`] is `Pending`; only what is still unanswered.
    fn configure(&mut self, out: &mut dyn FnMut(Frame));
    /// Where the start-up configuration stands (`Done` at once for drives that need none or do
    /// not acknowledge).
    fn setup(&self) -> Setup;
    /// One motion command.
    fn command(&mut self, m: &Motion, out: &mut dyn FnMut(Frame)) -> Result<(), ProfileError>;
    /// Enable, disable or clear a fault.
    fn control(&mut self, c: DriveCtrl, out: &mut dyn FnMut(Frame));
    /// Make the present position the drive's zero.
    fn set_zero(&mut self, out: &mut dyn FnMut(Frame));
    /// A status request, for drives that report only when asked: sent each control cycle in
    /// which no command went out. Nothing for drives that stream their status.
    fn poll(&mut self, out: &mut dyn FnMut(Frame));
    /// Reads a received frame.
    fn decode(&mut self, f: &Frame) -> Decode;
    /// The range of each command term.
    fn ranges(&self) -> CommandRanges;
    /// The drive-side watchdog.
    fn watchdog(&self) -> Watchdog;
    /// The traffic of one control cycle, for the bus-load budget.
    fn traffic(&self) -> Traffic;
    /// Frames sent once per bus whatever the number of drives on it, for the bus-load
    /// budget: (name, shape, rate in Hz, `None` for the control rate). The same name on one
    /// bus counts once.
    fn bus_traffic(&self) -> Vec<(&'static str, FrameShape, Option<f64>)> {
        Vec::new()
    }
    /// What it needs sent once per bus ([`BusService`]); `None` for most protocols.
    fn bus_service(&self) -> Option<BusService> {
        None
    }
    /// The time, ns: called by the device layer with each received frame of this drive and at
    /// the end of each control cycle, for protocols with timeouts of their own (CANopen's SDO
    /// and heartbeat consumer).
    fn clock(&mut self, _now_ns: u64) {}
    /// A copy of this codec, in its present state.
    fn clone_box(&self) -> Box<dyn DriveCodec>;
}

impl Clone for Box<dyn DriveCodec> {
    fn clone(&self) -> Self {
        self.clone_box()
    }
}

/// The simulated counterpart of a profile: the drive as the gateway meets it on the bus.
pub trait SimDrive: std::fmt::Debug + Send {
    /// Whether `id` is addressed to this drive.
    fn accepts(&self, id: CanId) -> bool;
    /// A frame from the gateway, received at `now_ns`, with the joint at `q`, `qd`; replies
    /// go to `out`.
    fn on_frame(&mut self, f: &Frame, now_ns: u64, q: f64, qd: f64, out: &mut dyn FnMut(Frame));
    /// The start of a physics step at `now_ns`: the watchdog, then the joint torque the drive
    /// applies (N·m, 0 when disabled or faulted).
    fn step(&mut self, now_ns: u64, q: f64, qd: f64) -> f64;
    /// Frames the drive sends on its own schedule (streamed status), due by `now_ns`.
    fn periodic(&mut self, now_ns: u64, q: f64, qd: f64, out: &mut dyn FnMut(Frame));
    /// An injected fault of `class`: the drive faults as the real one does.
    fn inject_fault(&mut self, class: DriveFaultCode);
    /// State and fault class now.
    fn state(&self) -> (DriveState, DriveFaultCode);
    /// The watchdog timeout the gateway set, ms (`None`: off).
    fn watchdog_ms(&self) -> Option<f64>;
    /// The IDs it listens to, as `(id, mask)` (see [`DriveCodec::rx_ids`]), for the kernel's
    /// acceptance filters.
    fn rx_ids(&self) -> Vec<(CanId, u32)>;
}

/// The profiles.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ProfileKind {
    /// Damiao DM-J (MIT-style; OpenArm's motors).
    Damiao,
    /// MyActuator RMD-X, protocol V4 motion (MIT) mode.
    Myactuator,
    /// RobStride RS00-RS06, private protocol (29-bit IDs), MIT mode.
    Robstride,
    /// ODrive CANSimple (firmware 0.5 / 0.6).
    Odrive,
    /// CubeMars AK (MIT mode, V1/V2 or V3 firmware).
    Cubemars,
    /// mjbots moteus (CAN FD register protocol).
    Moteus,
    /// CANopen CiA 402 drives (CSP, CSV, CST).
    Cia402,
}

impl ProfileKind {
    pub fn name(self) -> &'static str {
        match self {
            ProfileKind::Damiao => "damiao",
            ProfileKind::Myactuator => "myactuator",
            ProfileKind::Robstride => "robstride",
            ProfileKind::Odrive => "odrive",
            ProfileKind::Moteus => "moteus",
            ProfileKind::Cubemars => "cubemars",
            ProfileKind::Cia402 => "cia402",
        }
    }
}

/// `[joint.drive]` of a profile drive.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ProfileRole {
    pub profile: ProfileKind,
    /// The vendor's model name, e.g. `DM4310`; it gives the default ranges.
    pub model: String,
    /// The drive's CAN ID (node ID, motor ID).
    pub id: u32,
    /// Where its feedback comes from, when the protocol has a separate ID for it (Damiao's
    /// master ID; default per profile).
    pub feedback_id: Option<u32>,
    /// The host's ID, for protocols that carry one (RobStride: bits 15-8 of the requests'
    /// identifier and bits 7-0 of the replies'; default 0xFF as the vendor's SDK).
    pub host_id: Option<u32>,
    /// The firmware generation, for protocols that changed (ODrive `0.5` / `0.6`, CubeMars
    /// `v2` / `v3`, MyActuator `v4.3` / `v4.4`).
    pub firmware: Option<String>,
    /// The drive-side watchdog, ms: no command for this long and the drive disables itself.
    pub watchdog_ms: f64,
    /// For a drive whose watchdog cangate cannot set: the operator's statement of what they
    /// did about it (`cangate check` refuses the config without one).
    pub watchdog_acknowledged: Option<String>,
    /// The drive's own torque limit, N·m (default: the model's range).
    pub torque_limit_nm: Option<f64>,
    /// Ranges, when the drive's are not the model's defaults (they must match the drive).
    pub position_range_rad: Option<f64>,
    pub velocity_range_rad_s: Option<f64>,
    pub torque_range_nm: Option<f64>,
    pub kp_max: Option<f64>,
    pub kd_max: Option<f64>,
    /// How often a drive that streams its status sends it, Hz.
    pub feedback_rate_hz: Option<f64>,
    /// Motor turns per output turn, for protocols that report the motor side (ODrive; default
    /// 1).
    pub gear_ratio: Option<f64>,
    /// The drive's control mode, for protocols with a choice (ODrive `position`, the default,
    /// or `torque`).
    pub control_mode: Option<String>,
    /// For a drive that scales its own configured gains (moteus): its position-loop kp as
    /// configured in the drive, in the drive's units (moteus `servo.pid_position.kp`,
    /// N·m/rev). A command's kp is sent as a fraction of it, so it must match the drive.
    pub drive_kp: Option<f64>,
    /// Its kd likewise (moteus `servo.pid_position.kd`, N·m·s/rev).
    pub drive_kd: Option<f64>,
    /// CiA 402: encoder increments per motor turn (position units of 0x6064 / 0x607A).
    pub encoder_increments: Option<u32>,
    /// CiA 402: the motor's rated torque, mN·m (0x6076, read back at start-up); torques are
    /// per mille of it.
    pub rated_torque_mnm: Option<u32>,
    /// CiA 402: the drive's heartbeat period (0x1017), ms (default 100).
    pub heartbeat_ms: Option<u32>,
    /// CiA 402: the gateway's own node ID, whose heartbeat the drive watches (default 0x7F).
    pub gateway_node: Option<u8>,
    /// CiA 402: the objects of RPDO1, by name (default: controlword and the mode's target).
    pub rpdo: Option<Vec<String>>,
    /// CiA 402: the objects of TPDO1, by name (default: statusword, position_actual).
    pub tpdo: Option<Vec<String>>,
}

impl ProfileRole {
    /// `profile`'s drive `model` at `id` with watchdog `watchdog_ms` and every optional key
    /// unset (as a config that gives only those would).
    pub fn new(profile: ProfileKind, model: &str, id: u32, watchdog_ms: f64) -> ProfileRole {
        ProfileRole {
            profile,
            model: model.to_string(),
            id,
            watchdog_ms,
            feedback_id: None,
            host_id: None,
            firmware: None,
            watchdog_acknowledged: None,
            torque_limit_nm: None,
            position_range_rad: None,
            velocity_range_rad_s: None,
            torque_range_nm: None,
            kp_max: None,
            kd_max: None,
            feedback_rate_hz: None,
            gear_ratio: None,
            control_mode: None,
            drive_kp: None,
            drive_kd: None,
            encoder_increments: None,
            rated_torque_mnm: None,
            heartbeat_ms: None,
            gateway_node: None,
            rpdo: None,
            tpdo: None,
        }
    }
    /// A range override, checked positive and finite.
    fn range(&self, key: &'static str, v: Option<f64>) -> Result<Option<f64>, ProfileConfigError> {
        match v {
            Some(x) if !(x.is_finite() && x > 0.0) => Err(ProfileConfigError::Bad {
                key,
                what: format!("{x} must be positive and finite"),
            }),
            v => Ok(v),
        }
    }
}

/// The gateway-side codec of `role`, on a bus that is CAN FD when `fd`, at a control rate of
/// 1 kHz (the profiles' tests; only CiA 402 depends on the rate).
pub fn build(role: &ProfileRole, fd: bool) -> Result<Box<dyn DriveCodec>, ProfileConfigError> {
    build_at(role, fd, 1000.0)
}

/// The gateway-side codec of `role`, on a bus that is CAN FD when `fd`, for a gateway
/// running at `control_rate_hz` (CiA 402's interpolation period).
pub fn build_at(
    role: &ProfileRole,
    fd: bool,
    control_rate_hz: f64,
) -> Result<Box<dyn DriveCodec>, ProfileConfigError> {
    check_common(role)?;
    match role.profile {
        ProfileKind::Damiao => Ok(Box::new(damiao::Codec::new(role, fd)?)),
        ProfileKind::Myactuator => Ok(Box::new(myactuator::Codec::new(role, fd)?)),
        ProfileKind::Robstride => Ok(Box::new(robstride::Codec::new(role, fd)?)),
        ProfileKind::Odrive => Ok(Box::new(odrive::Codec::new(role, fd)?)),
        ProfileKind::Moteus => Ok(Box::new(moteus::Codec::new(role, fd)?)),
        ProfileKind::Cubemars => Ok(Box::new(cubemars::Codec::new(role, fd)?)),
        ProfileKind::Cia402 => {
            no_fd(role, fd)?;
            Ok(Box::new(cia402::Codec::new(role, control_rate_hz)?))
        }
    }
}

/// CiA 402 here is classic CAN (CANopen FD is another protocol).
fn no_fd(role: &ProfileRole, fd: bool) -> Result<(), ProfileConfigError> {
    if fd {
        return Err(ProfileConfigError::Bad {
            key: "profile",
            what: format!(
                "{} speaks classic CAN: put it on a bus with fd = false",
                role.model
            ),
        });
    }
    Ok(())
}

/// The simulated drive of `role`, on a bus that is CAN FD when `fd`.
pub fn build_sim(role: &ProfileRole, fd: bool) -> Result<Box<dyn SimDrive>, ProfileConfigError> {
    check_common(role)?;
    match role.profile {
        ProfileKind::Damiao => Ok(Box::new(damiao::Sim::new(role, fd)?)),
        ProfileKind::Myactuator => Ok(Box::new(myactuator::Sim::new(role, fd)?)),
        ProfileKind::Robstride => Ok(Box::new(robstride::Sim::new(role, fd)?)),
        ProfileKind::Odrive => Ok(Box::new(odrive::Sim::new(role, fd)?)),
        ProfileKind::Moteus => Ok(Box::new(moteus::Sim::new(role, fd)?)),
        ProfileKind::Cubemars => Ok(Box::new(cubemars::Sim::new(role, fd)?)),
        ProfileKind::Cia402 => {
            no_fd(role, fd)?;
            Ok(Box::new(cia402::Sim::new(role)?))
        }
    }
}

fn check_common(role: &ProfileRole) -> Result<(), ProfileConfigError> {
    if !(role.watchdog_ms.is_finite() && role.watchdog_ms > 0.0) {
        return Err(ProfileConfigError::Bad {
            key: "watchdog_ms",
            what: format!("{} must be positive", role.watchdog_ms),
        });
    }
    for (key, v) in [
        ("position_range_rad", role.position_range_rad),
        ("velocity_range_rad_s", role.velocity_range_rad_s),
        ("torque_range_nm", role.torque_range_nm),
        ("kp_max", role.kp_max),
        ("kd_max", role.kd_max),
        ("torque_limit_nm", role.torque_limit_nm),
        ("feedback_rate_hz", role.feedback_rate_hz),
    ] {
        role.range(key, v)?;
    }
    Ok(())
}

/// The frames of one call (a command, a control request, the start-up configuration), kept
/// without allocating. More than [`FrameBuf::CAPACITY`] is a programming error of a profile:
/// the excess is counted in `dropped`, never sent half-way silently.
#[derive(Clone, Copy)]
pub struct FrameBuf {
    frames: [Option<Frame>; FrameBuf::CAPACITY],
    n: usize,
    /// Frames that did not fit.
    pub dropped: usize,
}

impl FrameBuf {
    pub const CAPACITY: usize = 8;

    pub fn new() -> FrameBuf {
        FrameBuf {
            frames: [None; FrameBuf::CAPACITY],
            n: 0,
            dropped: 0,
        }
    }

    pub fn push(&mut self, f: Frame) {
        if let Some(slot) = self.frames.get_mut(self.n) {
            *slot = Some(f);
            self.n += 1;
        } else {
            self.dropped += 1;
        }
    }

    pub fn iter(&self) -> impl Iterator<Item = &Frame> {
        self.frames[..self.n].iter().flatten()
    }

    pub fn len(&self) -> usize {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }
}

impl Default for FrameBuf {
    fn default() -> Self {
        FrameBuf::new()
    }
}

impl std::fmt::Debug for FrameBuf {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.iter()).finish()
    }
}

/// Checks that every term of `m` is finite.
pub fn finite(m: &Motion) -> Result<(), ProfileError> {
    for (term, value) in [
        ("position", m.q_rad),
        ("velocity", m.qd_rad_s),
        ("kp", m.kp),
        ("kd", m.kd),
        ("torque", m.tau_nm),
    ] {
        if !value.is_finite() {
            return Err(ProfileError::NotFinite { term, value });
        }
    }
    Ok(())
}

/// A classic frame, or an FD one (with bit-rate switch) on an FD bus; `data` is at most 8
/// bytes for classic and a valid FD length otherwise, which every caller here guarantees.
pub(crate) fn frame(id: CanId, data: &[u8], fd: bool) -> Result<Frame, crate::can::FrameError> {
    if fd {
        Frame::new_fd(id, data, true, false)
    } else {
        Frame::new(id, data)
    }
}

#[cfg(test)]
pub(crate) mod script;
