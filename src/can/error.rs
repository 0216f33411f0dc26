//! Bus errors, decoded from SocketCAN error frames (`linux/can/error.h`).
//!
//! An error frame carries an error class in its ID (with `CAN_ERR_FLAG` set) and details in its
//! eight data bytes. [`BusError`] keeps the raw bits, so that it round-trips through candump logs
//! exactly, and decodes every cause the bits name: bus-off, error-warning and error-passive
//! with the TX/RX error counters, controller problems, lost arbitration, protocol violations
//! with their location, and transceiver faults.

use std::fmt;

/// `CAN_ERR_FLAG`: the ID bit that marks an error frame.
pub const CAN_ERR_FLAG: u32 = 0x2000_0000;
/// `CAN_ERR_MASK`: the error-class bits of the ID.
pub const CAN_ERR_MASK: u32 = 0x1FFF_FFFF;

/// Error classes (bits of the error frame's ID).
pub mod class {
    pub const TX_TIMEOUT: u32 = 0x0001;
    pub const LOST_ARBITRATION: u32 = 0x0002;
    pub const CONTROLLER: u32 = 0x0004;
    pub const PROTOCOL: u32 = 0x0008;
    pub const TRANSCEIVER: u32 = 0x0010;
    pub const NO_ACK: u32 = 0x0020;
    pub const BUS_OFF: u32 = 0x0040;
    pub const BUS_ERROR: u32 = 0x0080;
    pub const RESTARTED: u32 = 0x0100;
    pub const COUNTERS: u32 = 0x0200;
}

/// Controller problem bits (data byte 1).
pub mod ctrl {
    pub const RX_OVERFLOW: u8 = 0x01;
    pub const TX_OVERFLOW: u8 = 0x02;
    pub const RX_WARNING: u8 = 0x04;
    pub const TX_WARNING: u8 = 0x08;
    pub const RX_PASSIVE: u8 = 0x10;
    pub const TX_PASSIVE: u8 = 0x20;
    pub const ACTIVE: u8 = 0x40;
}

/// Protocol violation bits (data byte 2).
pub mod prot {
    pub const BIT: u8 = 0x01;
    pub const FORM: u8 = 0x02;
    pub const STUFF: u8 = 0x04;
    pub const BIT0: u8 = 0x08;
    pub const BIT1: u8 = 0x10;
    pub const OVERLOAD: u8 = 0x20;
    pub const ACTIVE: u8 = 0x40;
    pub const TX: u8 = 0x80;
}

/// Error counter thresholds (ISO 11898-1 fault confinement).
pub const ERROR_WARNING_THRESHOLD: u8 = 96;
/// At or above this, a node is error-passive.
pub const ERROR_PASSIVE_THRESHOLD: u8 = 128;

/// The fault-confinement state a bus error tells of.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Debug, Hash)]
pub enum ErrorState {
    /// Back to error-active (the controller said so).
    Active,
    /// A counter reached the warning level (96).
    Warning,
    /// A counter reached the passive level (128): the node may no longer send active error flags.
    Passive,
    /// The transmit counter passed 255: the node is off the bus.
    BusOff,
}

impl fmt::Display for ErrorState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ErrorState::Active => "error-active",
            ErrorState::Warning => "error-warning",
            ErrorState::Passive => "error-passive",
            ErrorState::BusOff => "bus-off",
        })
    }
}

/// An error frame from the bus, kept bit for bit, with its receive timestamp.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct BusError {
    class: u32,
    data: [u8; 8],
    len: u8,
    t_rx_ns: u64,
}

impl BusError {
    /// An error frame from its class bits (the ID without `CAN_ERR_FLAG`) and data bytes.
    /// Missing data bytes read as zero; more than eight are ignored.
    pub fn from_raw(class: u32, data: &[u8]) -> Self {
        let mut d = [0u8; 8];
        let n = data.len().min(8);
        d[..n].copy_from_slice(&data[..n]);
        BusError {
            class: class & CAN_ERR_MASK,
            data: d,
            len: n as u8,
            t_rx_ns: 0,
        }
    }

    /// A bus-off error frame, as the kernel sends it.
    pub fn bus_off() -> Self {
        Self::from_raw(class::BUS_OFF, &[0; 8])
    }

    /// An error frame reporting the controller's error counters and the state they imply
    /// (warning at 96, passive at 128), as a CAN driver sends on a state change.
    pub fn with_counters(tx: u8, rx: u8) -> Self {
        let mut c = 0u8;
        if tx >= ERROR_PASSIVE_THRESHOLD {
            c |= ctrl::TX_PASSIVE;
        } else if tx >= ERROR_WARNING_THRESHOLD {
            c |= ctrl::TX_WARNING;
        }
        if rx >= ERROR_PASSIVE_THRESHOLD {
            c |= ctrl::RX_PASSIVE;
        } else if rx >= ERROR_WARNING_THRESHOLD {
            c |= ctrl::RX_WARNING;
        }
        let cls = class::COUNTERS | if c != 0 { class::CONTROLLER } else { 0 };
        Self::from_raw(cls, &[0, c, 0, 0, 0, 0, tx, rx])
    }

    /// The same error with a receive timestamp.
    #[must_use]
    pub fn with_timestamp(mut self, t_rx_ns: u64) -> Self {
        self.t_rx_ns = t_rx_ns;
        self
    }

    /// The error-class bits (without `CAN_ERR_FLAG`).
    pub fn class(&self) -> u32 {
        self.class
    }

    /// The data bytes as received.
    pub fn data(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }

    /// The receive timestamp in ns.
    pub fn t_rx_ns(&self) -> u64 {
        self.t_rx_ns
    }

    fn byte(&self, i: usize) -> u8 {
        self.data[i]
    }

    fn has(&self, bits: u32) -> bool {
        self.class & bits != 0
    }

    /// The controller went bus-off.
    pub fn is_bus_off(&self) -> bool {
        self.has(class::BUS_OFF)
    }

    /// The controller was restarted after bus-off.
    pub fn is_restarted(&self) -> bool {
        self.has(class::RESTARTED)
    }

    /// A transmission timed out.
    pub fn is_tx_timeout(&self) -> bool {
        self.has(class::TX_TIMEOUT)
    }

    /// Nothing acknowledged our frame: no other node on the bus, or a broken bus.
    pub fn is_no_ack(&self) -> bool {
        self.has(class::NO_ACK)
    }

    /// A bus error (usually together with a protocol violation).
    pub fn is_bus_error(&self) -> bool {
        self.has(class::BUS_ERROR)
    }

    /// Arbitration was lost; `Some(bit)` names the bit (0 = unspecified).
    pub fn lost_arbitration_bit(&self) -> Option<u8> {
        self.has(class::LOST_ARBITRATION).then(|| self.byte(0))
    }

    /// Controller problem bits ([`ctrl`]), when the class says there are any.
    pub fn controller_problems(&self) -> Option<u8> {
        self.has(class::CONTROLLER).then(|| self.byte(1))
    }

    /// Protocol violation: the kind bits ([`prot`]) and the location byte.
    pub fn protocol_violation(&self) -> Option<(u8, u8)> {
        self.has(class::PROTOCOL)
            .then(|| (self.byte(2), self.byte(3)))
    }

    /// Transceiver status byte, when the class says there is a fault.
    pub fn transceiver_fault(&self) -> Option<u8> {
        self.has(class::TRANSCEIVER).then(|| self.byte(4))
    }

    /// TX and RX error counters, when the frame carries them.
    pub fn counters(&self) -> Option<(u8, u8)> {
        self.has(class::COUNTERS)
            .then(|| (self.byte(6), self.byte(7)))
    }

    /// The worst fault-confinement state the frame tells of, if it tells of one.
    pub fn state(&self) -> Option<ErrorState> {
        if self.is_bus_off() {
            return Some(ErrorState::BusOff);
        }
        let mut worst = None;
        if let Some(c) = self.controller_problems() {
            if c & (ctrl::RX_PASSIVE | ctrl::TX_PASSIVE) != 0 {
                worst = Some(ErrorState::Passive);
            } else if c & (ctrl::RX_WARNING | ctrl::TX_WARNING) != 0 {
                worst = Some(ErrorState::Warning);
            } else if c & ctrl::ACTIVE != 0 {
                worst = Some(ErrorState::Active);
            }
        }
        if let Some((tx, rx)) = self.counters() {
            let by_count = if tx.max(rx) >= ERROR_PASSIVE_THRESHOLD {
                Some(ErrorState::Passive)
            } else if tx.max(rx) >= ERROR_WARNING_THRESHOLD {
                Some(ErrorState::Warning)
            } else {
                None
            };
            worst = worst.max(by_count);
        }
        worst
    }
}

fn push(out: &mut Vec<String>, s: impl Into<String>) {
    out.push(s.into());
}

/// Words for the controller problem bits.
fn describe_controller(c: u8, out: &mut Vec<String>) {
    let names = [
        (ctrl::RX_OVERFLOW, "RX buffer overflow"),
        (ctrl::TX_OVERFLOW, "TX buffer overflow"),
        (ctrl::RX_WARNING, "RX error-warning"),
        (ctrl::TX_WARNING, "TX error-warning"),
        (ctrl::RX_PASSIVE, "RX error-passive"),
        (ctrl::TX_PASSIVE, "TX error-passive"),
        (ctrl::ACTIVE, "back to error-active"),
    ];
    let before = out.len();
    for (bit, name) in names {
        if c & bit != 0 {
            push(out, format!("controller: {name}"));
        }
    }
    if c & 0x80 != 0 {
        push(out, "controller: problem bit 0x80".to_string());
    }
    if out.len() == before {
        push(out, "controller problem (unspecified)");
    }
}

/// Words for the protocol violation byte and its location.
fn describe_protocol(kind: u8, loc: u8, out: &mut Vec<String>) {
    let names = [
        (prot::BIT, "single bit error"),
        (prot::FORM, "frame format error"),
        (prot::STUFF, "bit stuffing error"),
        (prot::BIT0, "unable to send dominant bit"),
        (prot::BIT1, "unable to send recessive bit"),
        (prot::OVERLOAD, "bus overload"),
        (prot::ACTIVE, "active error announcement"),
        (prot::TX, "error on transmission"),
    ];
    let mut kinds: Vec<&str> = names
        .iter()
        .filter(|(b, _)| kind & b != 0)
        .map(|(_, n)| *n)
        .collect();
    if kinds.is_empty() {
        kinds.push("unspecified");
    }
    push(
        out,
        format!(
            "protocol violation: {} at {}",
            kinds.join(", "),
            location_name(loc)
        ),
    );
}

/// The frame field a protocol violation happened in (data byte 3).
pub fn location_name(loc: u8) -> String {
    let s = match loc {
        0x00 => "unspecified location",
        0x03 => "start of frame",
        0x02 => "ID bits 28-21",
        0x06 => "ID bits 20-18",
        0x04 => "substitute RTR",
        0x05 => "identifier extension",
        0x07 => "ID bits 17-13",
        0x0F => "ID bits 12-5",
        0x0E => "ID bits 4-0",
        0x0C => "RTR bit",
        0x0D => "reserved bit 1",
        0x09 => "reserved bit 0",
        0x0B => "data length code",
        0x0A => "data section",
        0x08 => "CRC sequence",
        0x18 => "CRC delimiter",
        0x19 => "ACK slot",
        0x1B => "ACK delimiter",
        0x1A => "end of frame",
        0x12 => "intermission",
        other => return format!("location 0x{other:02X}"),
    };
    s.to_string()
}

/// Words for the transceiver status byte.
pub fn transceiver_name(t: u8) -> String {
    let canh = match t & 0x0F {
        0x00 => None,
        0x04 => Some("CANH no wire"),
        0x05 => Some("CANH short to BAT"),
        0x06 => Some("CANH short to VCC"),
        0x07 => Some("CANH short to GND"),
        _ => Some("CANH status unknown"),
    };
    let canl = match t & 0xF0 {
        0x00 => None,
        0x40 => Some("CANL no wire"),
        0x50 => Some("CANL short to BAT"),
        0x60 => Some("CANL short to VCC"),
        0x70 => Some("CANL short to GND"),
        0x80 => Some("CANL short to CANH"),
        _ => Some("CANL status unknown"),
    };
    match (canh, canl) {
        (None, None) => "unspecified".to_string(),
        (Some(h), None) => h.to_string(),
        (None, Some(l)) => l.to_string(),
        (Some(h), Some(l)) => format!("{h}, {l}"),
    }
}

impl BusError {
    /// Every cause the frame names, in words.
    pub fn causes(&self) -> Vec<String> {
        let mut out = Vec::new();
        if self.is_tx_timeout() {
            push(&mut out, "TX timeout");
        }
        if let Some(bit) = self.lost_arbitration_bit() {
            if bit == 0 {
                push(&mut out, "lost arbitration");
            } else {
                push(&mut out, format!("lost arbitration at bit {bit}"));
            }
        }
        if let Some(c) = self.controller_problems() {
            describe_controller(c, &mut out);
        }
        if let Some((k, l)) = self.protocol_violation() {
            describe_protocol(k, l, &mut out);
        }
        if let Some(t) = self.transceiver_fault() {
            push(&mut out, format!("transceiver: {}", transceiver_name(t)));
        }
        if self.is_no_ack() {
            push(&mut out, "no ACK on transmission");
        }
        if self.is_bus_off() {
            push(&mut out, "bus-off");
        }
        if self.is_bus_error() {
            push(&mut out, "bus error");
        }
        if self.is_restarted() {
            push(&mut out, "controller restarted");
        }
        if let Some((tx, rx)) = self.counters() {
            push(&mut out, format!("error counters tx={tx} rx={rx}"));
        }
        let known = 0x03FF;
        if self.class & !known != 0 {
            push(
                &mut out,
                format!("error class bits 0x{:X}", self.class & !known),
            );
        }
        if out.is_empty() {
            push(&mut out, "error frame with no class bits");
        }
        out
    }
}

impl fmt::Display for BusError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.causes().join("; "))
    }
}

impl fmt::Debug for BusError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "BusError(0x{:X} {:02X?}: {self})",
            self.class,
            self.data()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bus_off_is_named() {
        let e = BusError::bus_off();
        assert!(e.is_bus_off());
        assert_eq!(e.state(), Some(ErrorState::BusOff));
        assert_eq!(e.to_string(), "bus-off");
    }

    #[test]
    fn counters_imply_the_state() {
        let e = BusError::with_counters(100, 5);
        assert_eq!(e.counters(), Some((100, 5)));
        assert_eq!(e.state(), Some(ErrorState::Warning));
        assert!(e.to_string().contains("TX error-warning"), "{e}");
        let p = BusError::with_counters(20, 130);
        assert_eq!(p.state(), Some(ErrorState::Passive));
        assert!(p.to_string().contains("RX error-passive"), "{p}");
        assert!(p.to_string().contains("tx=20 rx=130"), "{p}");
        assert_eq!(BusError::with_counters(1, 2).state(), None);
    }

    #[test]
    fn protocol_violation_names_kind_and_location() {
        let e = BusError::from_raw(
            class::PROTOCOL | class::BUS_ERROR,
            &[0, 0, prot::STUFF | prot::TX, 0x0A, 0, 0, 0, 0],
        );
        let s = e.to_string();
        assert!(
            s.contains("bit stuffing error, error on transmission at data section"),
            "{s}"
        );
        assert!(s.contains("bus error"), "{s}");
    }

    #[test]
    fn transceiver_lost_arbitration_and_no_ack() {
        let e = BusError::from_raw(
            class::TRANSCEIVER | class::LOST_ARBITRATION | class::NO_ACK,
            &[7, 0, 0, 0, 0x07 | 0x40, 0, 0, 0],
        );
        let s = e.to_string();
        assert!(s.contains("lost arbitration at bit 7"), "{s}");
        assert!(
            s.contains("transceiver: CANH short to GND, CANL no wire"),
            "{s}"
        );
        assert!(s.contains("no ACK"), "{s}");
    }

    #[test]
    fn unknown_class_bits_are_shown_not_hidden() {
        let e = BusError::from_raw(0x4000, &[]);
        assert_eq!(e.to_string(), "error class bits 0x4000");
    }
}
