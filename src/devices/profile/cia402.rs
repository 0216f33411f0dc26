//! CANopen CiA 402 drives (docs/drives.md, "CiA 402"): Maxon EPOS4, Elmo, Copley, Nanotec and
//! the other industrial servo drives, in cyclic synchronous position, velocity or torque mode.
//!
//! - CiA 301 in `cia402/`: NMT, SYNC and heartbeat ([`nmt`]), EMCY ([`emcy`]), the SDO client
//!   ([`sdo`]), the objects and the power state machine ([`od`]).
//! - Start-up ([`DriveCodec::configure`]), through SDOs only, one outstanding at a time, never
//!   in the control cycle: NMT pre-operational, the drive's heartbeat (0x1017), its consumer
//!   time of the gateway's heartbeat (0x1016, `watchdog_ms`), the reaction to its loss
//!   (0x6007 = 1, fault), RPDO1 and TPDO1 mapped from the config (disable, sub 0 = 0, the
//!   entries, the count, enable; transmission type 1 = SYNC), 0x60C2 = the control period,
//!   0x6060 = the mode confirmed by reading 0x6061, 0x6076 read back against
//!   `rated_torque_mnm`, then NMT start and the heartbeat saying Operational. A failure names
//!   the object and the abort code's name.
//! - Enable: controlword 0x06 → 0x07 → 0x0F through the RPDO, each step once the statusword
//!   shows the state before it; a step that does not arrive within [`STEP_TIMEOUT_NS`] (or
//!   [`TIMEOUT_PERIODS`] control periods) is a fault naming the state the drive stuck in. Fault reset: bit 7's rising edge (0x00, then
//!   0x80). Disable: 0x00, disable voltage (the drive's brake holds). Quick stop: 0x02.
//! - Command: one RPDO, the controlword and the mode's set-point (and the offsets when
//!   mapped), scaled by `encoder_increments` per motor turn, `gear_ratio` and
//!   `rated_torque_mnm` (per mille). The drive latches it at the next SYNC.
//! - Feedback: TPDO1, sent by the drive after each SYNC: the statusword and the actual values
//!   mapped, scaled back; velocity differenced from the position when not mapped. EMCY and
//!   the drive's heartbeat are decoded; a heartbeat older than three periods, or one that is
//!   not Operational, makes the feedback a communication fault.
//! - SYNC and the gateway's own heartbeat (`0x700 + gateway_node`, Operational, every
//!   `watchdog_ms / 3`) are sent once per bus by the device layer ([`DriveCodec::bus_service`]).
//!
//! Time: the codec reads it from [`DriveCodec::clock`], which the device layer calls with each
//! received frame and each control cycle.

pub mod emcy;
pub mod nmt;
pub mod od;
pub mod sdo;
mod setting;
mod sim;

use crate::can::{CanId, Frame};
use crate::devices::{DriveCtrl, DriveFaultCode, DriveState};

use super::{
    BusService, CommandRanges, Decode, DriveCodec, Feedback, FrameShape, Motion,
    ProfileConfigError, ProfileError, ProfileRole, Setup, Traffic, VendorFault, Watchdog, finite,
};
use emcy::Emcy;
use nmt::NodeState;
use od::{Mode, PowerState, cw};
use sdo::{SdoClient, SdoEvent};
pub use setting::Setting;
use setting::{Check, Step};
pub use sim::Sim;

/// An SDO unanswered this long fails, ns (or [`TIMEOUT_PERIODS`] control periods, whichever is
/// longer).
pub const SDO_TIMEOUT_NS: u64 = 500_000_000;
/// An enable step whose state does not come within this is a fault, ns (or
/// [`TIMEOUT_PERIODS`] control periods, whichever is longer).
pub const STEP_TIMEOUT_NS: u64 = 500_000_000;
/// The timeouts in control periods at the least (a slow loop waits longer).
pub const TIMEOUT_PERIODS: u64 = 50;
/// Reads of 0x6061 before a mode that does not show is a failure.
const MODE_READS: u8 = 10;
/// Times a start-up SDO that timed out is sent again before the start-up fails.
pub const SDO_RETRIES: u8 = 2;
/// The drive's heartbeat is lost after this many of its periods.
const HEARTBEAT_LOST_PERIODS: u64 = 3;

/// The faults the codec itself reports (class and name), with code 0 (no EMCY code).
fn own_fault(name: &'static str, class: DriveFaultCode) -> VendorFault {
    VendorFault {
        code: 0,
        name,
        class,
    }
}

const HEARTBEAT_LOST: VendorFault = VendorFault {
    code: 0x8130,
    name: "heartbeat of the drive lost (consumer timeout)",
    class: DriveFaultCode::CommandTimeout,
};

const NOT_OPERATIONAL: VendorFault = VendorFault {
    code: 0,
    name: "the drive left NMT Operational (its heartbeat says so)",
    class: DriveFaultCode::CommandTimeout,
};

/// The gateway side of one CiA 402 axis.
#[derive(Clone, Debug)]
pub struct Codec {
    s: Setting,
    steps: Vec<Step>,
    step: usize,
    sdo: SdoClient,
    setup: Setup,
    mode_reads: u8,
    /// Timeouts of the present step's SDO so far (see [`SDO_RETRIES`]).
    timeouts: u8,
    /// A segment or abort for the server, sent with the next start-up call.
    pending: Option<Frame>,
    now_ns: u64,
    nmt: Option<NodeState>,
    heartbeat_ns: u64,
    state: Option<PowerState>,
    /// The controlword the RPDO carries.
    cw: u16,
    /// Since when the enable sequence waits for the state after `waiting`.
    waiting: Option<(PowerState, u64)>,
    /// The state an enable stuck in.
    stuck: Option<PowerState>,
    emcy: Option<VendorFault>,
    /// The last set-points, in the drive's units (per RPDO object, by its index in `OBJECTS`).
    target: [i64; od::OBJECTS.len()],
    /// The last position, joint rad, with its time, and the velocity.
    position: Option<(f64, u64)>,
    velocity: f64,
}

impl Codec {
    pub fn new(role: &ProfileRole, rate_hz: f64) -> Result<Codec, ProfileConfigError> {
        let s = Setting::new(role, rate_hz)?;
        Ok(Codec {
            steps: s.steps(),
            step: 0,
            sdo: SdoClient::new(s.node, timeout_ns(&s, SDO_TIMEOUT_NS)),
            setup: Setup::Pending,
            mode_reads: 0,
            timeouts: 0,
            pending: None,
            now_ns: 0,
            nmt: None,
            heartbeat_ns: 0,
            state: None,
            cw: cw::DISABLE_VOLTAGE,
            waiting: None,
            stuck: None,
            emcy: None,
            target: [0; od::OBJECTS.len()],
            position: None,
            velocity: 0.0,
            s,
        })
    }

    fn node_id(&self, base: u16) -> CanId {
        CanId::Standard(base + u16::from(self.s.node))
    }

    /// The RPDO with the present controlword and set-points.
    fn rpdo(&self) -> Option<Frame> {
        let mut d = [0u8; 8];
        let mut at = 0;
        for o in &self.s.rpdo {
            let v = if *o == od::CONTROLWORD {
                i64::from(self.cw)
            } else {
                slot(o).map_or(0, |k| self.target[k])
            };
            o.write(v, &mut d[at..]);
            at += o.bytes();
        }
        nmt::classic(0x200 + u16::from(self.s.node), &d[..at])
    }

    fn set_target(&mut self, o: od::Object, v: f64) {
        if let Some(k) = slot(&o) {
            let (lo, hi) = if o.bits == 16 {
                (f64::from(i16::MIN), f64::from(i16::MAX))
            } else {
                (f64::from(i32::MIN), f64::from(i32::MAX))
            };
            self.target[k] = v.round().clamp(lo, hi) as i64;
        }
    }

    /// Sets the controlword, noting the state it waits to leave.
    fn set_cw(&mut self, word: u16) {
        if word != self.cw {
            self.cw = word;
            self.waiting = self.state.map(|s| (s, self.now_ns));
        }
    }

    /// The start-up's failure, naming the object.
    fn fail(&mut self, why: String) {
        self.setup = Setup::Failed(format!("{}: {why}", self.describe()));
    }

    fn step_failed(&mut self, e: sdo::SdoError) {
        let what = match self.steps.get(self.step) {
            Some(Step::Write { what, .. } | Step::Read { what, .. }) => *what,
            _ => "",
        };
        self.fail(format!("{what}: {e}"));
    }

    /// A transfer done: the read-backs are checked, and the next step follows.
    fn step_done(&mut self, data: &sdo::SdoData) {
        if let Some(Step::Read { check, .. }) = self.steps.get(self.step) {
            match check {
                Check::Mode => {
                    let want = i32::from(self.s.mode.number());
                    if data.i32() != want {
                        self.mode_reads += 1;
                        if self.mode_reads >= MODE_READS {
                            self.fail(format!(
                                "0x6061 modes of operation display reads {} after writing {want} \
                                 ({}) to 0x6060",
                                data.i32(),
                                self.s.mode.name()
                            ));
                        }
                        return; // read again
                    }
                }
                Check::RatedTorque => {
                    if data.u32() != self.s.rated_mnm {
                        self.fail(format!(
                            "0x6076 motor rated torque reads {} mN·m, rated_torque_mnm says {}",
                            data.u32(),
                            self.s.rated_mnm
                        ));
                        return;
                    }
                }
            }
        }
        self.step += 1;
        self.timeouts = 0;
    }

    /// The node booted (again) during the start-up: it lost what it was told, and an SDO sent
    /// before it listened went unheard. The start-up begins anew (CiA 302: a master
    /// configures a node on its boot-up); nothing the node sent before its boot-up can still
    /// come, so the transfer in progress is dropped without an abort.
    fn restart(&mut self) {
        self.sdo.cancel();
        self.pending = None;
        self.step = 0;
        self.mode_reads = 0;
        self.timeouts = 0;
    }

    fn decode_tpdo(&mut self, d: &[u8]) -> Decode {
        let want = self.s.tpdo_bytes();
        if d.len() != want {
            return Decode::Bad(super::BadFrame::WrongLength {
                expected: want,
                got: d.len(),
            });
        }
        let (mut sw, mut pos, mut vel, mut tq) = (0u16, 0i64, None, None);
        let mut at = 0;
        for o in &self.s.tpdo {
            let v = o.read(&d[at..]).unwrap_or(0);
            at += o.bytes();
            match *o {
                od::STATUSWORD => sw = v as u16,
                od::POSITION_ACTUAL => pos = v,
                od::VELOCITY_ACTUAL => vel = Some(v),
                od::TORQUE_ACTUAL => tq = Some(v),
                _ => {}
            }
        }
        let Some(state) = PowerState::of(sw) else {
            return Decode::Bad(super::BadFrame::InvalidValue);
        };
        self.observe(state);
        let q = pos as f64 / self.s.inc_per_rad();
        self.velocity = match (vel, self.position) {
            (Some(v), _) => v as f64 / self.s.inc_per_rad(),
            (None, Some((q0, t0))) if self.now_ns > t0 => {
                // Differenced over whole control periods (one TPDO per SYNC).
                let period = u64::from(self.s.period_us) * 1000;
                let n = ((self.now_ns - t0) as f64 / period as f64).round().max(1.0);
                (q - q0) / (n * period as f64 * 1e-9)
            }
            (None, _) => self.velocity,
        };
        self.position = Some((q, self.now_ns));
        let fault = self.fault(state);
        let drive = match (state, fault) {
            (PowerState::Fault | PowerState::FaultReactionActive, _) => DriveState::Fault,
            (_, Some(_)) => DriveState::Fault,
            (PowerState::OperationEnabled, None) => DriveState::Enabled,
            _ => DriveState::Disabled,
        };
        let fault = match drive {
            DriveState::Fault => Some(fault.unwrap_or(own_fault(
                "fault (no EMCY received)",
                DriveFaultCode::DriverFault,
            ))),
            _ => None,
        };
        Decode::Feedback(Feedback {
            state: drive,
            fault,
            position_rad: q,
            velocity_rad_s: self.velocity,
            torque_nm: tq.map_or(f64::NAN, |t| t as f64 * self.s.nm_per_mille()),
            temperature_c: None,
        })
    }

    /// The statusword's state: the enable step it completes, or how long it has waited.
    fn observe(&mut self, state: PowerState) {
        if self.state != Some(state) {
            self.waiting = None;
        }
        self.state = Some(state);
        if let Some((s, since)) = self.waiting
            && s == state
            && self.now_ns.saturating_sub(since) > timeout_ns(&self.s, STEP_TIMEOUT_NS)
            && self.cw != cw::DISABLE_VOLTAGE
        {
            self.stuck = Some(state);
        }
    }

    /// What is wrong besides the statusword: the heartbeat, a stuck enable, an EMCY.
    fn fault(&self, state: PowerState) -> Option<VendorFault> {
        if self.setup == Setup::Done {
            let lost = u64::from(self.s.heartbeat_ms) * 1_000_000 * HEARTBEAT_LOST_PERIODS;
            if self.now_ns.saturating_sub(self.heartbeat_ns) > lost {
                return Some(HEARTBEAT_LOST);
            }
            if self.nmt != Some(NodeState::Operational) {
                return Some(NOT_OPERATIONAL);
            }
        }
        if let Some(s) = self.stuck {
            return Some(own_fault(stuck_name(s), DriveFaultCode::DriverFault));
        }
        match state {
            PowerState::Fault | PowerState::FaultReactionActive => self.emcy,
            _ => None,
        }
    }

    /// Quick stop (controlword 0x02): the drive decelerates on its quick-stop ramp (0x605A)
    /// and holds in Quick stop active.
    pub fn quick_stop(&mut self, out: &mut dyn FnMut(Frame)) {
        self.set_cw(cw::QUICK_STOP);
        if let Some(f) = self.rpdo() {
            out(f);
        }
    }

    /// The power state the last statusword showed.
    pub fn power_state(&self) -> Option<PowerState> {
        self.state
    }

    /// The bit-7 edge: 0x00 when it is set, 0x80 otherwise.
    fn reset_edge(&self) -> u16 {
        if self.cw & cw::FAULT_RESET != 0 {
            cw::DISABLE_VOLTAGE
        } else {
            cw::FAULT_RESET
        }
    }
}

/// `ns`, or [`TIMEOUT_PERIODS`] control periods when that is longer.
fn timeout_ns(s: &Setting, ns: u64) -> u64 {
    ns.max(TIMEOUT_PERIODS * u64::from(s.period_us) * 1000)
}

/// The enable-timeout message of each state.
fn stuck_name(s: PowerState) -> &'static str {
    match s {
        PowerState::NotReadyToSwitchOn => "enable timed out in Not ready to switch on",
        PowerState::SwitchOnDisabled => "enable timed out in Switch on disabled",
        PowerState::ReadyToSwitchOn => "enable timed out in Ready to switch on",
        PowerState::SwitchedOn => "enable timed out in Switched on",
        PowerState::OperationEnabled => "enable timed out in Operation enabled",
        PowerState::QuickStopActive => "enable timed out in Quick stop active",
        PowerState::FaultReactionActive => "enable timed out in Fault reaction active",
        PowerState::Fault => "enable timed out in Fault (the fault reset did not clear it)",
    }
}

/// The index of object `o` in [`od::OBJECTS`].
fn slot(o: &od::Object) -> Option<usize> {
    od::OBJECTS.iter().position(|x| x == o)
}

impl DriveCodec for Codec {
    fn describe(&self) -> String {
        format!(
            "cia402 {} node {} {}",
            self.s.model,
            self.s.node,
            self.s.mode.name()
        )
    }

    fn tx_ids(&self) -> Vec<CanId> {
        vec![
            CanId::Standard(nmt::NMT_ID),
            CanId::Standard(nmt::SYNC_ID),
            self.node_id(0x200),
            self.node_id(sdo::RX_BASE),
            nmt::heartbeat_id(self.s.gateway_node),
        ]
    }

    fn rx_ids(&self) -> Vec<(CanId, u32)> {
        [0x180, nmt::EMCY_BASE, sdo::TX_BASE, nmt::HEARTBEAT_BASE]
            .map(|b| (self.node_id(b), 0x7FF))
            .to_vec()
    }

    fn clock(&mut self, now_ns: u64) {
        self.now_ns = self.now_ns.max(now_ns);
    }

    fn configure(&mut self, out: &mut dyn FnMut(Frame)) {
        if self.now_ns == 0 {
            // No time yet (the first cycle has not ended): SDO timeouts need one.
            return;
        }
        if let Some(f) = self.pending.take() {
            out(f);
        }
        while self.setup == Setup::Pending {
            if self.sdo.busy() {
                if let SdoEvent::Failed { error, send } = self.sdo.poll(self.now_ns) {
                    if let Some(f) = send {
                        out(f);
                    }
                    if matches!(error, sdo::SdoError::TimedOut { .. })
                        && self.timeouts < SDO_RETRIES
                    {
                        // Unanswered (a lost frame, a node not yet listening): again.
                        self.timeouts += 1;
                        continue;
                    }
                    self.step_failed(error);
                }
                return;
            }
            let started = match self.steps.get(self.step).copied() {
                None => {
                    self.setup = Setup::Done;
                    return;
                }
                Some(Step::Nmt(c)) => {
                    if let Some(f) = nmt::nmt_frame(c, self.s.node) {
                        out(f);
                    }
                    self.step += 1;
                    continue;
                }
                Some(Step::WaitOperational) => {
                    if self.nmt == Some(NodeState::Operational) {
                        self.step += 1;
                        continue;
                    }
                    return;
                }
                Some(Step::Write { at, data, len, .. }) => {
                    self.sdo.download(at, &data[..len], self.now_ns)
                }
                Some(Step::Read { at, .. }) => self.sdo.upload(at, self.now_ns),
            };
            if let Ok(f) = started {
                out(f);
            }
            return;
        }
    }

    fn setup(&self) -> Setup {
        self.setup.clone()
    }

    fn command(&mut self, m: &Motion, out: &mut dyn FnMut(Frame)) -> Result<(), ProfileError> {
        finite(m)?;
        let k = self.s.inc_per_rad();
        let per_mille = 1.0 / self.s.nm_per_mille();
        match self.s.mode {
            Mode::Csp => self.set_target(od::TARGET_POSITION, m.q_rad * k),
            Mode::Csv => self.set_target(od::TARGET_VELOCITY, m.qd_rad_s * k),
            Mode::Cst => {
                let tau = match self.position {
                    Some((q, _)) => {
                        m.kp * (m.q_rad - q) + m.kd * (m.qd_rad_s - self.velocity) + m.tau_nm
                    }
                    None => m.tau_nm,
                };
                let t = self.s.torque_max_nm();
                self.set_target(od::TARGET_TORQUE, tau.clamp(-t, t) * per_mille);
            }
        }
        self.set_target(od::VELOCITY_OFFSET, m.qd_rad_s * k);
        self.set_target(od::TORQUE_OFFSET, m.tau_nm * per_mille);
        if let Some(f) = self.rpdo() {
            out(f);
        }
        Ok(())
    }

    fn control(&mut self, c: DriveCtrl, out: &mut dyn FnMut(Frame)) {
        let word = match c {
            DriveCtrl::Enable => match self.state {
                None | Some(PowerState::NotReadyToSwitchOn | PowerState::SwitchOnDisabled) => {
                    cw::SHUTDOWN
                }
                Some(PowerState::ReadyToSwitchOn) => cw::SWITCH_ON,
                Some(PowerState::SwitchedOn | PowerState::OperationEnabled) => {
                    if self.state == Some(PowerState::SwitchedOn) {
                        // Enabled where it stands: the set-point is the actual position.
                        let q = self.position.map_or(0.0, |p| p.0);
                        self.set_target(od::TARGET_POSITION, q * self.s.inc_per_rad());
                        self.set_target(od::TARGET_VELOCITY, 0.0);
                        self.set_target(od::TARGET_TORQUE, 0.0);
                    }
                    cw::ENABLE_OPERATION
                }
                Some(PowerState::QuickStopActive) => cw::DISABLE_VOLTAGE,
                Some(PowerState::Fault | PowerState::FaultReactionActive) => self.reset_edge(),
            },
            DriveCtrl::Disable => {
                self.stuck = None;
                cw::DISABLE_VOLTAGE
            }
            DriveCtrl::ClearFault => {
                self.stuck = None;
                self.emcy = None;
                self.reset_edge()
            }
        };
        self.set_cw(word);
        if let Some(f) = self.rpdo() {
            out(f);
        }
    }

    fn set_zero(&mut self, _out: &mut dyn FnMut(Frame)) {
        // Homing (mode 6, method 35) is not run by this profile: the zero is the drive's own.
    }

    fn poll(&mut self, _out: &mut dyn FnMut(Frame)) {
        // TPDO1 comes after every SYNC.
    }

    fn decode(&mut self, f: &Frame) -> Decode {
        let CanId::Standard(id) = f.id() else {
            return Decode::NotMine;
        };
        if f.is_remote() || f.is_fd() || id & 0x7F != u16::from(self.s.node) {
            return Decode::NotMine;
        }
        let d = f.data();
        match id & 0x780 {
            0x180 => self.decode_tpdo(d),
            nmt::EMCY_BASE => match Emcy::decode(d) {
                Some(e) if e.is_reset() => {
                    self.emcy = None;
                    Decode::Kept
                }
                Some(e) => {
                    self.emcy = Some(e.fault());
                    Decode::Kept
                }
                None => Decode::Bad(super::BadFrame::WrongLength {
                    expected: 8,
                    got: d.len(),
                }),
            },
            sdo::TX_BASE => match self.sdo.on_frame(f, self.now_ns) {
                SdoEvent::None => Decode::Kept,
                SdoEvent::Send(next) => {
                    self.pending = Some(next);
                    Decode::Kept
                }
                SdoEvent::Done { data, .. } => {
                    self.step_done(&data);
                    Decode::Ack(super::Ack::Other)
                }
                SdoEvent::Failed { error, send } => {
                    self.pending = send;
                    self.step_failed(error);
                    Decode::Kept
                }
            },
            nmt::HEARTBEAT_BASE => match d {
                [b] => match NodeState::from_byte(*b) {
                    Some(s) => {
                        // A boot-up after the start-up: the node restarted, its PDOs are gone
                        // (the feedback says so: `NOT_OPERATIONAL`). During it: again.
                        if s == NodeState::BootUp && self.setup == Setup::Pending {
                            self.restart();
                        }
                        self.nmt = Some(s);
                        self.heartbeat_ns = self.now_ns;
                        Decode::Kept
                    }
                    None => Decode::Bad(super::BadFrame::InvalidValue),
                },
                _ => Decode::Bad(super::BadFrame::WrongLength {
                    expected: 1,
                    got: d.len(),
                }),
            },
            _ => Decode::NotMine,
        }
    }

    fn ranges(&self) -> CommandRanges {
        let p = self.s.i32_max_rad();
        let t = self.s.torque_max_nm();
        let (v, tau) = match self.s.mode {
            // What the set-point carries (the offsets, when mapped, are within these too).
            Mode::Csp | Mode::Csv => (p, t),
            Mode::Cst => (p, t),
        };
        CommandRanges {
            position_rad: (-p, p),
            velocity_rad_s: (-v, v),
            kp: (0.0, self.s.kp_max),
            kd: (0.0, self.s.kd_max),
            torque_nm: (-tau, tau),
        }
    }

    fn watchdog(&self) -> Watchdog {
        Watchdog::Configured {
            timeout_ms: f64::from(self.s.watchdog_ms),
        }
    }

    fn traffic(&self) -> Traffic {
        let shape = |len| FrameShape {
            len,
            extended: false,
            fd: false,
        };
        Traffic {
            per_cycle_tx: vec![shape(self.s.rpdo_bytes())],
            per_cycle_rx: vec![shape(self.s.tpdo_bytes())],
            streamed_rx: vec![(shape(1), 1000.0 / f64::from(self.s.heartbeat_ms))],
        }
    }

    fn bus_traffic(&self) -> Vec<(&'static str, FrameShape, Option<f64>)> {
        let shape = |len| FrameShape {
            len,
            extended: false,
            fd: false,
        };
        vec![
            ("CANopen SYNC", shape(0), None),
            (
                "CANopen gateway heartbeat",
                shape(1),
                Some(1e9 / self.gateway_heartbeat_ns() as f64),
            ),
        ]
    }

    fn bus_service(&self) -> Option<BusService> {
        Some(BusService {
            sync: true,
            heartbeat_node: self.s.gateway_node,
            heartbeat_period_ns: self.gateway_heartbeat_ns(),
        })
    }

    fn clone_box(&self) -> Box<dyn DriveCodec> {
        Box::new(self.clone())
    }
}

impl Codec {
    /// The gateway's heartbeat period: a third of the drive's consumer time.
    fn gateway_heartbeat_ns(&self) -> u64 {
        (u64::from(self.s.watchdog_ms) * 1_000_000 / 3).max(1_000_000)
    }
}

#[cfg(test)]
mod tests;
#[cfg(test)]
mod vectors;
