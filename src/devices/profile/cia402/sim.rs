//! The simulated CiA 402 drive: NMT states, an object dictionary with its SDO server
//! (expedited and segmented, with the standard aborts), the PDO mapping as written over SDO,
//! RPDO1 latched at SYNC and TPDO1 sent after it, the power state machine, the heartbeat
//! producer and its consumer of the gateway's heartbeat (EMCY 0x8130 and the 0x6007 reaction
//! on its loss), and the position / velocity / torque loops of the mode.
//!
//! Injected faults: [`SimDrive::inject_fault`] (EMCY with the class's code, then Fault);
//! [`Sim::stop_heartbeat`], [`Sim::refuse_enable`] and [`Sim::abort_next`] for the tests.

use crate::can::{CanId, Frame};
use crate::devices::{DriveFaultCode, DriveState};

use super::super::{ProfileConfigError, ProfileRole, SimDrive};
use super::emcy::Emcy;
use super::nmt::{self, NmtCommand, NodeState};
use super::od::{self, Mode, Object, PowerState};
use super::sdo::{self, Address, SDO_MAX};
use super::setting::{GATEWAY_NODE, HEARTBEAT_MS};

/// The drive's position loop (1/s) and velocity loop (N·m per rad/s of motor speed): the
/// joint sees `VEL_GAIN · gear²` N·m·s/rad and `POS_GAIN` times that per rad.
pub const POS_GAIN: f64 = 40.0;
pub const VEL_GAIN: f64 = 0.0025;
/// The device name (0x1008), long enough for a segmented upload.
pub const DEVICE_NAME: &str = "cangate simulated CiA 402 drive";

mod sdo_server;

/// One object of the dictionary.
#[derive(Clone, Copy, Debug)]
struct Entry {
    at: Address,
    /// Value bytes (little-endian), `len` of them.
    data: [u8; SDO_MAX],
    len: usize,
    /// Strings: any length up to `SDO_MAX` may be written.
    variable: bool,
    writable: bool,
}

impl Entry {
    fn new(index: u16, sub: u8, len: usize, writable: bool, value: u32) -> Entry {
        let mut data = [0; SDO_MAX];
        data[..4].copy_from_slice(&value.to_le_bytes());
        Entry {
            at: Address { index, sub },
            data,
            len,
            variable: false,
            writable,
        }
    }

    fn u32(&self) -> u32 {
        u32::from_le_bytes([self.data[0], self.data[1], self.data[2], self.data[3]])
    }
}

/// A segmented transfer in progress.
#[derive(Clone, Copy, Debug)]
enum Transfer {
    None,
    Upload {
        at: Address,
        sent: usize,
        toggle: bool,
    },
    Download {
        at: Address,
        got: usize,
        toggle: bool,
        buf: [u8; SDO_MAX],
    },
}

/// The simulated CiA 402 drive.
#[derive(Clone, Debug)]
pub struct Sim {
    node: u8,
    gear: f64,
    inc_per_rad: f64,
    od: Vec<Entry>,
    nmt: NodeState,
    booted: bool,
    state: PowerState,
    last_cw: u16,
    fault: DriveFaultCode,
    transfer: Transfer,
    /// RPDO1's data, latched at the next SYNC.
    rpdo: Option<([u8; 8], usize)>,
    /// The set-points latched at the last SYNC, and the position one before it.
    target_pos: i64,
    prev_target_pos: i64,
    target_vel: i64,
    target_tq: i64,
    vel_offset: i64,
    tq_offset: i64,
    sync_ns: Option<(u64, u64)>,
    next_heartbeat_ns: u64,
    gateway_seen_ns: Option<u64>,
    /// Whether the gateway's heartbeat loss was reacted to (once per loss).
    lost: bool,
    tau_nm: f64,
    /// Injected: no heartbeat from this drive.
    silent: bool,
    refuse: bool,
    abort_next: Option<(Address, u32)>,
    pending_emcy: Option<Emcy>,
}

impl Sim {
    pub fn new(role: &ProfileRole) -> Result<Sim, ProfileConfigError> {
        // The sim needs the same keys as the codec (the control rate does not matter to it).
        let s = super::Setting::new(role, 1000.0)?;
        let n = u32::from(s.node);
        let mut od = vec![
            Entry::new(0x1000, 0, 4, false, 0x0002_0192),
            Entry::new(0x1001, 0, 1, false, 0),
            Entry::new(0x1016, 0, 1, false, 1),
            Entry::new(0x1016, 1, 4, true, 0),
            Entry::new(0x1017, 0, 2, true, 0),
            Entry::new(0x1400, 1, 4, true, 0x200 + n),
            Entry::new(0x1400, 2, 1, true, 0xFF),
            Entry::new(0x1600, 0, 1, true, 0),
            Entry::new(0x1800, 1, 4, true, 0x180 + n),
            Entry::new(0x1800, 2, 1, true, 0xFF),
            Entry::new(0x1A00, 0, 1, true, 0),
            Entry::new(od::ABORT_CONNECTION, 0, 2, true, 1),
            Entry::new(0x603F, 0, 2, false, 0),
            Entry::new(0x6040, 0, 2, true, 0),
            Entry::new(0x6041, 0, 2, false, 0),
            Entry::new(0x605A, 0, 2, true, 2),
            Entry::new(od::MODES_OF_OPERATION, 0, 1, true, 0),
            Entry::new(od::MODES_DISPLAY, 0, 1, false, 0),
            Entry::new(0x6064, 0, 4, false, 0),
            Entry::new(0x606C, 0, 4, false, 0),
            Entry::new(0x6071, 0, 2, true, 0),
            Entry::new(od::RATED_TORQUE, 0, 4, false, s.rated_mnm),
            Entry::new(0x6077, 0, 2, false, 0),
            Entry::new(0x607A, 0, 4, true, 0),
            Entry::new(0x60B1, 0, 4, true, 0),
            Entry::new(0x60B2, 0, 2, true, 0),
            Entry::new(0x60C2, 1, 1, true, 1),
            Entry::new(0x60C2, 2, 1, true, (-3i8) as u8 as u32),
            Entry::new(0x60FF, 0, 4, true, 0),
            Entry::new(0x6502, 0, 4, false, (1 << 7) | (1 << 8) | (1 << 9)),
        ];
        for sub in 1..=8 {
            od.push(Entry::new(0x1600, sub, 4, true, 0));
            od.push(Entry::new(0x1A00, sub, 4, true, 0));
        }
        let mut name = Entry::new(0x1008, 0, DEVICE_NAME.len(), false, 0);
        name.data[..DEVICE_NAME.len()].copy_from_slice(DEVICE_NAME.as_bytes());
        name.variable = true;
        od.push(name);
        // A vendor string the client may write (segmented downloads).
        let mut user = Entry::new(0x2100, 0, 0, true, 0);
        user.variable = true;
        od.push(user);
        Ok(Sim {
            node: s.node,
            gear: s.gear,
            inc_per_rad: s.inc_per_rad(),
            od,
            nmt: NodeState::PreOperational,
            booted: false,
            state: PowerState::SwitchOnDisabled,
            last_cw: 0,
            fault: DriveFaultCode::None,
            transfer: Transfer::None,
            rpdo: None,
            target_pos: 0,
            prev_target_pos: 0,
            target_vel: 0,
            target_tq: 0,
            vel_offset: 0,
            tq_offset: 0,
            sync_ns: None,
            next_heartbeat_ns: 0,
            gateway_seen_ns: None,
            lost: false,
            tau_nm: 0.0,
            silent: false,
            refuse: false,
            abort_next: None,
            pending_emcy: None,
        })
    }

    /// Injected: the drive stops sending its heartbeat (and resumes with `false`).
    pub fn stop_heartbeat(&mut self, silent: bool) {
        self.silent = silent;
    }

    /// Injected: the drive stays in Switched on when asked to enable operation.
    pub fn refuse_enable(&mut self, refuse: bool) {
        self.refuse = refuse;
    }

    /// Injected: the next SDO request to `at` is aborted with `code`.
    pub fn abort_next(&mut self, at: Address, code: u32) {
        self.abort_next = Some((at, code));
    }

    pub fn power_state(&self) -> PowerState {
        self.state
    }

    pub fn nmt_state(&self) -> NodeState {
        self.nmt
    }

    /// The bytes of object `at`.
    pub fn object(&self, at: Address) -> Option<&[u8]> {
        self.entry(at).map(|e| &e.data[..e.len])
    }

    fn entry(&self, at: Address) -> Option<&Entry> {
        self.od.iter().find(|e| e.at == at)
    }

    fn value(&self, index: u16, sub: u8) -> u32 {
        self.entry(Address { index, sub }).map_or(0, Entry::u32)
    }

    fn set(&mut self, index: u16, sub: u8, v: u32) {
        if let Some(e) = self.od.iter_mut().find(|e| e.at == Address { index, sub }) {
            e.data[..4].copy_from_slice(&v.to_le_bytes());
        }
    }

    fn mode(&self) -> Option<Mode> {
        match self.value(od::MODES_DISPLAY, 0) as u8 as i8 {
            8 => Some(Mode::Csp),
            9 => Some(Mode::Csv),
            10 => Some(Mode::Cst),
            _ => None,
        }
    }

    /// The objects mapped into a PDO (map index 0x1600 / 0x1A00).
    fn mapping(&self, map: u16) -> ([Option<Object>; 8], usize) {
        let mut v = [None; 8];
        let n = (self.value(map, 0) as usize).min(8);
        for (k, slot) in v.iter_mut().enumerate().take(n) {
            *slot = Object::of_entry(self.value(map, k as u8 + 1));
        }
        (v, n)
    }

    fn emcy(&mut self, code: u16, register: u8, class: DriveFaultCode) {
        self.state = PowerState::Fault;
        self.fault = class;
        self.set(0x603F, 0, u32::from(code));
        self.set(0x1001, 0, u32::from(register));
        self.pending_emcy = Some(Emcy {
            code,
            register,
            vendor: [0; 5],
        });
    }

    /// The gateway's heartbeat was lost: EMCY 0x8130 and the reaction of 0x6007.
    fn gateway_lost(&mut self) {
        let enabled = matches!(
            self.state,
            PowerState::OperationEnabled | PowerState::QuickStopActive
        );
        match self.value(od::ABORT_CONNECTION, 0) as u16 as i16 {
            1 => self.emcy(0x8130, 0x11, DriveFaultCode::CommandTimeout),
            2 if enabled => self.state = PowerState::SwitchOnDisabled,
            3 if enabled => self.state = PowerState::QuickStopActive,
            _ => {}
        }
    }

    /// Controlword `w` (CiA 402 command patterns, fault reset on bit 7's rising edge).
    fn controlword(&mut self, w: u16) {
        let rising = w & 0x80 != 0 && self.last_cw & 0x80 == 0;
        self.last_cw = w;
        self.set(0x6040, 0, u32::from(w));
        use PowerState as S;
        if matches!(self.state, S::Fault) {
            if rising {
                self.state = S::SwitchOnDisabled;
                self.fault = DriveFaultCode::None;
                self.set(0x603F, 0, 0);
                self.set(0x1001, 0, 0);
                self.pending_emcy = Some(Emcy {
                    code: 0,
                    register: 0,
                    vendor: [0; 5],
                });
            }
            return;
        }
        if w & 0x80 != 0 {
            return;
        }
        let (so, ev, qs, eo) = (w & 1 != 0, w & 2 != 0, w & 4 != 0, w & 8 != 0);
        self.state = match (self.state, ev, qs) {
            (_, false, _) => S::SwitchOnDisabled,
            (S::OperationEnabled, true, false) => S::QuickStopActive,
            (S::QuickStopActive, true, false) => S::QuickStopActive,
            (_, true, false) => S::SwitchOnDisabled,
            (S::SwitchOnDisabled | S::SwitchedOn | S::OperationEnabled, true, true) if !so => {
                S::ReadyToSwitchOn
            }
            (S::ReadyToSwitchOn, true, true) if so && !eo => S::SwitchedOn,
            (S::OperationEnabled, true, true) if so && !eo => S::SwitchedOn,
            (S::SwitchedOn | S::QuickStopActive, true, true) if so && eo => {
                if self.refuse || self.mode().is_none() {
                    self.state
                } else {
                    S::OperationEnabled
                }
            }
            (s, _, _) => s,
        };
    }

    /// SYNC: RPDO1 latched, then TPDO1 sent.
    fn sync(&mut self, now_ns: u64, q: f64, qd: f64, out: &mut dyn FnMut(Frame)) {
        if self.nmt != NodeState::Operational {
            return;
        }
        self.sync_ns = Some((now_ns, self.sync_ns.map_or(0, |s| s.0)));
        self.prev_target_pos = self.target_pos;
        let was_enabled = self.state == PowerState::OperationEnabled;
        if let Some((d, len)) = self.rpdo.take() {
            let (map, n) = self.mapping(0x1600);
            let want: usize = map.iter().flatten().map(Object::bytes).sum();
            if n > 0 && len == want {
                let mut at = 0;
                for o in map.iter().flatten() {
                    let v = o.read(&d[at..len]).unwrap_or(0);
                    at += o.bytes();
                    match *o {
                        od::CONTROLWORD => self.controlword(v as u16),
                        od::TARGET_POSITION => self.target_pos = v,
                        od::TARGET_VELOCITY => self.target_vel = v,
                        od::TARGET_TORQUE => self.target_tq = v,
                        od::VELOCITY_OFFSET => self.vel_offset = v,
                        od::TORQUE_OFFSET => self.tq_offset = v,
                        _ => {}
                    }
                }
            }
        }
        if !was_enabled {
            // The first set-point of an enable has no speed of its own: the targets sent
            // while disabled (0, or a stale one) are not a path to interpolate from.
            self.prev_target_pos = self.target_pos;
        }
        self.update_actuals(q, qd);
        if self.value(0x1800, 1) & od::PDO_INVALID != 0 {
            return;
        }
        let (map, _) = self.mapping(0x1A00);
        let mut d = [0u8; 8];
        let mut at = 0;
        for o in map.iter().flatten() {
            let v = self
                .entry(Address {
                    index: o.index,
                    sub: 0,
                })
                .map_or(0, |e| o.read(&e.data).unwrap_or(0));
            o.write(v, &mut d[at..]);
            at += o.bytes();
        }
        if let Some(f) = nmt::classic(0x180 + u16::from(self.node), &d[..at]) {
            out(f);
        }
    }

    fn update_actuals(&mut self, q: f64, qd: f64) {
        self.set(0x6041, 0, u32::from(self.state.word()));
        self.set(0x6064, 0, ((q * self.inc_per_rad).round() as i64) as u32);
        self.set(0x606C, 0, ((qd * self.inc_per_rad).round() as i64) as u32);
        let per_mille =
            self.tau_nm / (f64::from(self.value(od::RATED_TORQUE, 0)) * 1e-6 * self.gear);
        self.set(
            0x6077,
            0,
            (per_mille.round().clamp(-32768.0, 32767.0) as i64 as i16) as u16 as u32,
        );
    }

    fn nmt_command(&mut self, c: NmtCommand) {
        match c {
            NmtCommand::Start => self.nmt = NodeState::Operational,
            NmtCommand::Stop => self.nmt = NodeState::Stopped,
            NmtCommand::PreOperational => self.nmt = NodeState::PreOperational,
            NmtCommand::ResetNode | NmtCommand::ResetCommunication => {
                self.nmt = NodeState::PreOperational;
                self.booted = false;
                self.gateway_seen_ns = None;
            }
        }
        if self.nmt != NodeState::Operational
            && matches!(
                self.state,
                PowerState::OperationEnabled | PowerState::QuickStopActive
            )
        {
            // PDOs stop: as for the loss of the gateway.
            self.gateway_lost();
        }
    }
}

impl SimDrive for Sim {
    fn accepts(&self, id: CanId) -> bool {
        let n = u16::from(self.node);
        matches!(id, CanId::Standard(i) if i == nmt::NMT_ID || i == nmt::SYNC_ID
            || i == 0x200 + n || i == sdo::RX_BASE + n
            || i == nmt::HEARTBEAT_BASE + u16::from(self.gateway_node()))
    }

    fn on_frame(&mut self, f: &Frame, now_ns: u64, q: f64, qd: f64, out: &mut dyn FnMut(Frame)) {
        let CanId::Standard(id) = f.id() else {
            return;
        };
        if f.is_remote() {
            return;
        }
        let n = u16::from(self.node);
        if id == nmt::NMT_ID {
            if let Some((c, node)) = nmt::decode_nmt(f)
                && (node == 0 || node == self.node)
            {
                self.nmt_command(c);
            }
        } else if id == nmt::SYNC_ID {
            self.sync(now_ns, q, qd, out);
        } else if id == 0x200 + n {
            if self.nmt == NodeState::Operational {
                let mut d = [0u8; 8];
                let len = f.data().len().min(8);
                d[..len].copy_from_slice(&f.data()[..len]);
                self.rpdo = Some((d, len));
            }
        } else if id == sdo::RX_BASE + n {
            if self.nmt != NodeState::Stopped
                && let Ok(d) = <[u8; 8]>::try_from(f.data())
            {
                self.sdo_reply(&d, out);
            }
        } else if f
            .data()
            .first()
            .and_then(|b| NodeState::from_byte(*b))
            .is_some()
        {
            self.gateway_seen_ns = Some(now_ns);
            self.lost = false;
        }
    }

    fn step(&mut self, now_ns: u64, q: f64, qd: f64) -> f64 {
        let consumer = self.value(0x1016, 1);
        let (node, ms) = ((consumer >> 16) as u8, u64::from(consumer & 0xFFFF));
        if ms > 0
            && node == self.gateway_node()
            && !self.lost
            && let Some(t) = self.gateway_seen_ns
            && now_ns.saturating_sub(t) > ms * 1_000_000
        {
            self.lost = true;
            self.gateway_lost();
        }
        self.tau_nm = match (self.state, self.mode()) {
            (PowerState::OperationEnabled, Some(mode)) => self.law(mode, q, qd),
            (PowerState::QuickStopActive, _) => -VEL_GAIN * self.gear * self.gear * qd,
            _ => 0.0,
        };
        self.tau_nm
    }

    fn periodic(&mut self, now_ns: u64, q: f64, qd: f64, out: &mut dyn FnMut(Frame)) {
        if let Some(e) = self.pending_emcy.take()
            && let Some(f) = nmt::classic(nmt::EMCY_BASE + u16::from(self.node), &e.encode())
        {
            out(f);
        }
        if !self.booted {
            self.booted = true;
            if let Some(f) = nmt::heartbeat_frame(self.node, NodeState::BootUp) {
                out(f);
            }
            self.next_heartbeat_ns = now_ns;
            return;
        }
        let hb = u64::from(self.value(0x1017, 0) & 0xFFFF);
        if hb > 0 && now_ns >= self.next_heartbeat_ns {
            self.next_heartbeat_ns = now_ns + hb * 1_000_000;
            if !self.silent
                && let Some(f) = nmt::heartbeat_frame(self.node, self.nmt)
            {
                out(f);
            }
        }
        self.update_actuals(q, qd);
    }

    fn inject_fault(&mut self, class: DriveFaultCode) {
        if self.state == PowerState::Fault && self.fault == class {
            return;
        }
        let (code, register) = match class {
            DriveFaultCode::OverCurrent => (0x2310, 0x03),
            DriveFaultCode::OverVoltage => (0x3210, 0x05),
            DriveFaultCode::UnderVoltage => (0x3220, 0x05),
            DriveFaultCode::OverTemperature => (0x4310, 0x09),
            DriveFaultCode::EncoderFault => (0x7305, 0x01),
            DriveFaultCode::TorqueLimit => (0x7121, 0x01),
            DriveFaultCode::CommandTimeout => (0x8130, 0x11),
            _ => (0x5000, 0x01),
        };
        self.emcy(code, register, class);
    }

    fn state(&self) -> (DriveState, DriveFaultCode) {
        match self.state {
            PowerState::Fault | PowerState::FaultReactionActive => (DriveState::Fault, self.fault),
            PowerState::OperationEnabled => (DriveState::Enabled, DriveFaultCode::None),
            _ => (DriveState::Disabled, DriveFaultCode::None),
        }
    }

    fn watchdog_ms(&self) -> Option<f64> {
        let ms = self.value(0x1016, 1) & 0xFFFF;
        (ms > 0).then_some(f64::from(ms))
    }

    fn rx_ids(&self) -> Vec<(CanId, u32)> {
        let n = u16::from(self.node);
        [
            nmt::NMT_ID,
            nmt::SYNC_ID,
            0x200 + n,
            sdo::RX_BASE + n,
            nmt::HEARTBEAT_BASE + u16::from(self.gateway_node()),
        ]
        .map(|i| (CanId::Standard(i), 0x7FF))
        .to_vec()
    }
}

impl Sim {
    /// The node whose heartbeat it consumes: 0x1016:01's, else the default gateway's.
    fn gateway_node(&self) -> u8 {
        match (self.value(0x1016, 1) >> 16) as u8 {
            0 => GATEWAY_NODE,
            n => n,
        }
    }

    /// The joint torque of the mode's loop (the drive's own gains), N·m.
    fn law(&self, mode: Mode, q: f64, qd: f64) -> f64 {
        let g2 = self.gear * self.gear;
        let nm_per_mille = f64::from(self.value(od::RATED_TORQUE, 0)) * 1e-6 * self.gear;
        let k = self.inc_per_rad;
        let period_s = match self.sync_ns {
            Some((t, t0)) if t > t0 && t0 > 0 => (t - t0) as f64 * 1e-9,
            _ => f64::from(HEARTBEAT_MS) * 1e-5,
        };
        let tau_ff = self.tq_offset as f64 * nm_per_mille;
        match mode {
            Mode::Csp => {
                // The set-point's own speed (interpolated between SYNCs) plus the offset.
                let v_ff = (self.target_pos - self.prev_target_pos) as f64 / k / period_s
                    + self.vel_offset as f64 / k;
                let v_des = POS_GAIN * (self.target_pos as f64 / k - q) + v_ff;
                VEL_GAIN * g2 * (v_des - qd) + tau_ff
            }
            Mode::Csv => VEL_GAIN * g2 * (self.target_vel as f64 / k - qd) + tau_ff,
            Mode::Cst => self.target_tq as f64 * nm_per_mille,
        }
    }
}
