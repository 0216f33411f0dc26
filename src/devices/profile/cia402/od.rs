//! The CiA 402 objects an arm gateway maps into PDOs, the PDO mapping entries, the power
//! state machine's statusword states and the modes of operation (docs/drives.md, "CiA 402").

/// A PDO-mappable object.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Object {
    /// The config's name for it (`rpdo = ["controlword", "target_position"]`).
    pub name: &'static str,
    pub index: u16,
    pub sub: u8,
    /// Its length, bits (8, 16 or 32).
    pub bits: u8,
    pub signed: bool,
}

impl Object {
    const fn new(name: &'static str, index: u16, bits: u8, signed: bool) -> Object {
        Object {
            name,
            index,
            sub: 0,
            bits,
            signed,
        }
    }

    /// Its PDO mapping entry, `index << 16 | sub << 8 | bits`.
    pub fn entry(&self) -> u32 {
        (u32::from(self.index) << 16) | (u32::from(self.sub) << 8) | u32::from(self.bits)
    }

    pub fn bytes(&self) -> usize {
        usize::from(self.bits / 8)
    }

    /// The object of mapping entry `e`.
    pub fn of_entry(e: u32) -> Option<Object> {
        OBJECTS.iter().copied().find(|o| o.entry() == e)
    }

    pub fn named(name: &str) -> Option<Object> {
        OBJECTS.iter().copied().find(|o| o.name == name)
    }

    /// Reads its value from `d` (little-endian, its own length), sign-extended.
    pub fn read(&self, d: &[u8]) -> Option<i64> {
        let b = d.get(..self.bytes())?;
        let mut w = [0u8; 8];
        w[..b.len()].copy_from_slice(b);
        let u = u64::from_le_bytes(w);
        Some(match (self.bits, self.signed) {
            (8, true) => i64::from(u as u8 as i8),
            (16, true) => i64::from(u as u16 as i16),
            (32, true) => i64::from(u as u32 as i32),
            _ => u as i64,
        })
    }

    /// Writes `v` into `d` (its own length, truncated to it).
    pub fn write(&self, v: i64, d: &mut [u8]) {
        let b = v.to_le_bytes();
        for (x, y) in d.iter_mut().zip(&b[..self.bytes()]) {
            *x = *y;
        }
    }
}

pub const CONTROLWORD: Object = Object::new("controlword", 0x6040, 16, false);
pub const STATUSWORD: Object = Object::new("statusword", 0x6041, 16, false);
pub const TARGET_POSITION: Object = Object::new("target_position", 0x607A, 32, true);
pub const TARGET_VELOCITY: Object = Object::new("target_velocity", 0x60FF, 32, true);
pub const TARGET_TORQUE: Object = Object::new("target_torque", 0x6071, 16, true);
pub const POSITION_ACTUAL: Object = Object::new("position_actual", 0x6064, 32, true);
pub const VELOCITY_ACTUAL: Object = Object::new("velocity_actual", 0x606C, 32, true);
pub const TORQUE_ACTUAL: Object = Object::new("torque_actual", 0x6077, 16, true);
pub const VELOCITY_OFFSET: Object = Object::new("velocity_offset", 0x60B1, 32, true);
pub const TORQUE_OFFSET: Object = Object::new("torque_offset", 0x60B2, 16, true);
pub const ERROR_CODE: Object = Object::new("error_code", 0x603F, 16, false);

/// The objects a PDO of this gateway can carry.
pub const OBJECTS: [Object; 11] = [
    CONTROLWORD,
    STATUSWORD,
    TARGET_POSITION,
    TARGET_VELOCITY,
    TARGET_TORQUE,
    POSITION_ACTUAL,
    VELOCITY_ACTUAL,
    TORQUE_ACTUAL,
    VELOCITY_OFFSET,
    TORQUE_OFFSET,
    ERROR_CODE,
];

/// Objects written at start-up and read back.
pub const HEARTBEAT_CONSUMER: u16 = 0x1016;
pub const HEARTBEAT_PRODUCER: u16 = 0x1017;
pub const RPDO1_COMM: u16 = 0x1400;
pub const RPDO1_MAP: u16 = 0x1600;
pub const TPDO1_COMM: u16 = 0x1800;
pub const TPDO1_MAP: u16 = 0x1A00;
pub const ABORT_CONNECTION: u16 = 0x6007;
pub const MODES_OF_OPERATION: u16 = 0x6060;
pub const MODES_DISPLAY: u16 = 0x6061;
pub const RATED_TORQUE: u16 = 0x6076;
pub const INTERPOLATION_PERIOD: u16 = 0x60C2;
/// The COB-ID's "PDO not valid" bit.
pub const PDO_INVALID: u32 = 1 << 31;
/// Transmission type 1: act on (RPDO) / send after (TPDO) every SYNC.
pub const TRANSMISSION_SYNC: u8 = 1;
/// The most bytes a classic PDO carries.
pub const PDO_MAX_BYTES: usize = 8;

/// The modes of operation this profile runs (0x6060 / 0x6061, i8).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// 8: cyclic synchronous position.
    Csp,
    /// 9: cyclic synchronous velocity.
    Csv,
    /// 10: cyclic synchronous torque.
    Cst,
}

impl Mode {
    pub fn number(self) -> i8 {
        match self {
            Mode::Csp => 8,
            Mode::Csv => 9,
            Mode::Cst => 10,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Mode::Csp => "csp",
            Mode::Csv => "csv",
            Mode::Cst => "cst",
        }
    }

    pub fn parse(s: &str) -> Option<Mode> {
        match s {
            "csp" => Some(Mode::Csp),
            "csv" => Some(Mode::Csv),
            "cst" => Some(Mode::Cst),
            _ => None,
        }
    }

    /// The object the mode's set-point is written to.
    pub fn target(self) -> Object {
        match self {
            Mode::Csp => TARGET_POSITION,
            Mode::Csv => TARGET_VELOCITY,
            Mode::Cst => TARGET_TORQUE,
        }
    }
}

/// The power state machine's states, from the statusword (mask, value).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PowerState {
    NotReadyToSwitchOn,
    SwitchOnDisabled,
    ReadyToSwitchOn,
    SwitchedOn,
    OperationEnabled,
    QuickStopActive,
    FaultReactionActive,
    Fault,
}

/// Each state's statusword mask and value.
pub const STATES: [(PowerState, u16, u16); 8] = [
    (PowerState::NotReadyToSwitchOn, 0x4F, 0x00),
    (PowerState::SwitchOnDisabled, 0x4F, 0x40),
    (PowerState::ReadyToSwitchOn, 0x6F, 0x21),
    (PowerState::SwitchedOn, 0x6F, 0x23),
    (PowerState::OperationEnabled, 0x6F, 0x27),
    (PowerState::QuickStopActive, 0x6F, 0x07),
    (PowerState::FaultReactionActive, 0x4F, 0x0F),
    (PowerState::Fault, 0x4F, 0x08),
];

impl PowerState {
    /// The state of statusword `sw`; `None` for a word no state has.
    pub fn of(sw: u16) -> Option<PowerState> {
        STATES
            .iter()
            .find(|(_, mask, value)| sw & mask == *value)
            .map(|s| s.0)
    }

    /// A statusword in this state (the "typical word" of docs/drives.md, with bit 9 remote).
    pub fn word(self) -> u16 {
        match self {
            PowerState::NotReadyToSwitchOn => 0x0200,
            PowerState::SwitchOnDisabled => 0x0250,
            PowerState::ReadyToSwitchOn => 0x0231,
            PowerState::SwitchedOn => 0x0233,
            PowerState::OperationEnabled => 0x0237,
            PowerState::QuickStopActive => 0x0217,
            PowerState::FaultReactionActive => 0x021F,
            PowerState::Fault => 0x0218,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            PowerState::NotReadyToSwitchOn => "Not ready to switch on",
            PowerState::SwitchOnDisabled => "Switch on disabled",
            PowerState::ReadyToSwitchOn => "Ready to switch on",
            PowerState::SwitchedOn => "Switched on",
            PowerState::OperationEnabled => "Operation enabled",
            PowerState::QuickStopActive => "Quick stop active",
            PowerState::FaultReactionActive => "Fault reaction active",
            PowerState::Fault => "Fault",
        }
    }
}

/// Controlword commands (low byte).
pub mod cw {
    pub const DISABLE_VOLTAGE: u16 = 0x00;
    pub const QUICK_STOP: u16 = 0x02;
    pub const SHUTDOWN: u16 = 0x06;
    pub const SWITCH_ON: u16 = 0x07;
    pub const ENABLE_OPERATION: u16 = 0x0F;
    pub const FAULT_RESET: u16 = 0x80;
}
