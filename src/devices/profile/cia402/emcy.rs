//! EMCY (`0x080 + node`): `[error code u16 LE] [error register 0x1001] [5 bytes vendor]`, the
//! standard error codes (CiA 301 / 402) by name, mapped to the supervisor's drive-fault
//! classes (docs/drives.md, "CiA 402", EMCY).

use crate::devices::DriveFaultCode;

use super::super::VendorFault;

/// One EMCY message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Emcy {
    pub code: u16,
    /// The error register (object 0x1001).
    pub register: u8,
    pub vendor: [u8; 5],
}

impl Emcy {
    /// An EMCY's payload (at least 3 bytes; the vendor bytes are 0 when short).
    pub fn decode(d: &[u8]) -> Option<Emcy> {
        let (&[lo, hi, register], rest) = d.split_first_chunk::<3>()?;
        let mut vendor = [0; 5];
        for (v, b) in vendor.iter_mut().zip(rest) {
            *v = *b;
        }
        Some(Emcy {
            code: u16::from_le_bytes([lo, hi]),
            register,
            vendor,
        })
    }

    pub fn encode(&self) -> [u8; 8] {
        let c = self.code.to_le_bytes();
        let v = self.vendor;
        [c[0], c[1], self.register, v[0], v[1], v[2], v[3], v[4]]
    }

    /// Code 0x0000: "error reset / no error".
    pub fn is_reset(&self) -> bool {
        self.code == 0
    }

    /// The code's name and class, as the supervisor sees it.
    pub fn fault(&self) -> VendorFault {
        let (name, class) = code_name(self.code);
        VendorFault {
            code: u32::from(self.code),
            name,
            class,
        }
    }
}

/// Exact codes first, then by the code's group (its high byte or nibble).
const CODES: [(u16, &str, DriveFaultCode); 24] = [
    (0x0000, "error reset / no error", DriveFaultCode::None),
    (0x1000, "generic error", DriveFaultCode::DriverFault),
    (
        0x2310,
        "continuous over-current",
        DriveFaultCode::OverCurrent,
    ),
    (0x2320, "short circuit", DriveFaultCode::OverCurrent),
    (0x3210, "DC-link over-voltage", DriveFaultCode::OverVoltage),
    (
        0x3220,
        "DC-link under-voltage",
        DriveFaultCode::UnderVoltage,
    ),
    (
        0x4210,
        "device over-temperature",
        DriveFaultCode::OverTemperature,
    ),
    (
        0x4310,
        "drive over-temperature",
        DriveFaultCode::OverTemperature,
    ),
    (0x7121, "motor blocked", DriveFaultCode::TorqueLimit),
    (
        0x7305,
        "incremental sensor 1 fault",
        DriveFaultCode::EncoderFault,
    ),
    (0x8110, "CAN overrun", DriveFaultCode::CommandTimeout),
    (0x8120, "CAN error passive", DriveFaultCode::CommandTimeout),
    (
        0x8130,
        "life guard / heartbeat error",
        DriveFaultCode::CommandTimeout,
    ),
    (
        0x8140,
        "recovered from bus-off",
        DriveFaultCode::CommandTimeout,
    ),
    (0x8150, "CAN-ID collision", DriveFaultCode::CommandTimeout),
    (
        0x8210,
        "PDO not processed (length)",
        DriveFaultCode::CommandTimeout,
    ),
    (
        0x8220,
        "PDO length exceeded",
        DriveFaultCode::CommandTimeout,
    ),
    (
        0x8240,
        "unexpected SYNC length",
        DriveFaultCode::CommandTimeout,
    ),
    (0x8250, "RPDO timeout", DriveFaultCode::CommandTimeout),
    (0x8611, "following error", DriveFaultCode::DriverFault),
    (0x8612, "reference limit", DriveFaultCode::DriverFault),
    (0x9000, "external error", DriveFaultCode::DriverFault),
    (0x5000, "device hardware", DriveFaultCode::DriverFault),
    (0x6000, "device software", DriveFaultCode::DriverFault),
];

/// The name and class of EMCY code `code`: its own where the standard names it, else its
/// group's (0x2xxx current, 0x3xxx voltage, 0x4xxx temperature, 0x5xxx hardware, 0x6xxx
/// software, 0x7xxx additional modules, 0x81xx communication, 0x8xxx monitoring, 0xFFxx
/// device-specific).
pub fn code_name(code: u16) -> (&'static str, DriveFaultCode) {
    if let Some(&(_, name, class)) = CODES.iter().find(|c| c.0 == code) {
        return (name, class);
    }
    match code >> 8 {
        0x20..=0x2F => ("current", DriveFaultCode::OverCurrent),
        0x32 => ("DC-link voltage", DriveFaultCode::OverVoltage),
        0x30..=0x3F => ("voltage", DriveFaultCode::OverVoltage),
        0x40..=0x4F => ("temperature", DriveFaultCode::OverTemperature),
        0x50..=0x5F => ("device hardware", DriveFaultCode::DriverFault),
        0x60..=0x6F => ("device software", DriveFaultCode::DriverFault),
        0x73 => ("sensor", DriveFaultCode::EncoderFault),
        0x70..=0x7F => ("additional modules", DriveFaultCode::DriverFault),
        0x81 => ("communication", DriveFaultCode::CommandTimeout),
        0x82 => ("protocol error", DriveFaultCode::CommandTimeout),
        0x80..=0x8F => ("monitoring", DriveFaultCode::DriverFault),
        0x90..=0x9F => ("external error", DriveFaultCode::DriverFault),
        0xF0..=0xFE => ("additional functions", DriveFaultCode::DriverFault),
        0xFF => ("device-specific", DriveFaultCode::DriverFault),
        _ => ("generic error", DriveFaultCode::DriverFault),
    }
}

/// The error register's bits (object 0x1001), bit 0 first.
pub const REGISTER_BITS: [(u8, &str); 7] = [
    (0, "generic"),
    (1, "current"),
    (2, "voltage"),
    (3, "temperature"),
    (4, "communication"),
    (5, "device profile"),
    (7, "manufacturer"),
];

/// The names of the bits set in error register `r`.
pub fn register_names(r: u8) -> impl Iterator<Item = &'static str> {
    REGISTER_BITS
        .iter()
        .filter(move |(bit, _)| r & (1 << bit) != 0)
        .map(|(_, name)| *name)
}
