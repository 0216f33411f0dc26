//! The compiled database types, [`Message`] and [`Signal`] with their values, and their
//! accessors (decoding is in `decode.rs`, encoding in `encode.rs`).

use crate::can::CanId;

use super::codec::{BitLayout, ByteOrder, sign_extend};
use super::decode::Decoded;

/// A physical value.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Value {
    /// An integer signal with integral factor and offset.
    Int(i64),
    /// Everything else.
    Float(f64),
}

impl Value {
    /// The value as a float.
    pub fn as_f64(self) -> f64 {
        match self {
            Value::Int(i) => i as f64,
            Value::Float(f) => f,
        }
    }
}

impl Default for Value {
    fn default() -> Self {
        Value::Int(0)
    }
}

impl std::fmt::Display for Value {
    /// Integers as integers; floats in their shortest round-trip form (`1.0`, `0.25`, `1e-7`).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Value::Int(i) => write!(f, "{i}"),
            Value::Float(x) => write!(f, "{x:?}"),
        }
    }
}

/// How the raw bits of a signal are to be read.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ValueType {
    Unsigned,
    /// Two's complement over the signal's length.
    Signed,
    /// IEEE 754 single precision (the signal is 32 bits).
    Float32,
    /// IEEE 754 double precision (the signal is 64 bits).
    Float64,
}

/// One entry of a value table (`VAL_`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Choice {
    /// The raw value.
    pub value: i64,
    /// Its name.
    pub name: String,
}

/// The condition under which a multiplexed signal is present.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MuxCondition {
    /// Index (in [`Message::signals`]) of the multiplexor.
    pub multiplexor: usize,
    /// Raw multiplexor values (inclusive ranges) that select the signal.
    pub ranges: Vec<(u64, u64)>,
}

impl MuxCondition {
    pub(super) fn matches(&self, key: Option<u64>) -> bool {
        key.is_some_and(|k| self.ranges.iter().any(|&(lo, hi)| lo <= k && k <= hi))
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Conversion {
    Identity,
    Int { factor: i64, offset: i64 },
    Linear { factor: f64, offset: f64 },
}

/// A signal of a message.
#[derive(Clone, Debug)]
pub struct Signal {
    /// The name everything prints: the Vector long name (`SystemSignalLongSymbol`) when the
    /// DBC gives one, else the name on the `SG_` line.
    pub name: String,
    /// The name on the `SG_` line (at most 32 characters in files Vector tools write); equal
    /// to `name` when there is no long name. Lookups accept it as an alias.
    pub(super) short_name: String,
    /// Unit text (may be empty).
    pub unit: String,
    /// Physical minimum, `None` when the DBC gives no range (`[0|0]`).
    pub min: Option<f64>,
    /// Physical maximum, `None` when the DBC gives no range.
    pub max: Option<f64>,
    /// The DBC start bit (LSB for Intel, MSB in sawtooth numbering for Motorola).
    pub start_bit: u64,
    /// Length in bits (1..=64).
    pub len: u32,
    pub byte_order: ByteOrder,
    pub value_type: ValueType,
    pub factor: f64,
    pub offset: f64,
    /// Value table, sorted by raw value.
    pub choices: Vec<Choice>,
    /// When the signal is multiplexed: which multiplexor value(s) select it.
    pub mux: Option<MuxCondition>,
    /// Whether other signals are multiplexed by this one.
    pub is_multiplexor: bool,
    pub(super) layout: BitLayout,
    pub(super) conv: Conversion,
}

impl Signal {
    /// The name on the `SG_` line; [`Signal::name`] when the DBC gives no long name.
    pub fn short_name(&self) -> &str {
        &self.short_name
    }

    /// Whether `name` is this signal's name or its short name.
    pub fn is_called(&self, name: &str) -> bool {
        self.name == name || self.short_name == name
    }

    /// The raw bits as an integer: sign-extended for signed signals, else zero-extended.
    pub fn raw_as_i128(&self, raw: u64) -> i128 {
        match self.value_type {
            ValueType::Signed => i128::from(sign_extend(raw, self.len)),
            _ => i128::from(raw),
        }
    }

    /// The raw bits as a multiplexor key (negative values select nothing).
    pub(super) fn mux_key(&self, raw: u64) -> Option<u64> {
        match self.value_type {
            ValueType::Signed => u64::try_from(sign_extend(raw, self.len)).ok(),
            _ => Some(raw),
        }
    }

    /// The name of the choice at `index` in [`Signal::choices`].
    pub fn choice_name(&self, index: u32) -> Option<&str> {
        self.choices.get(index as usize).map(|c| c.name.as_str())
    }
}

/// A message of the database.
#[derive(Clone, Debug)]
pub struct Message {
    /// The name everything prints: the Vector long name (`SystemMessageLongSymbol`) when the
    /// DBC gives one, else the name on the `BO_` line.
    pub name: String,
    /// The name on the `BO_` line; equal to `name` when there is no long name. Lookups
    /// ([`super::Database::message_by_name`]) accept it as an alias.
    pub(super) short_name: String,
    pub id: CanId,
    /// The DBC length in bytes.
    pub len: usize,
    /// The length of frames carrying it (differs from `len` only for FD messages whose DBC
    /// length is not a valid FD length).
    pub frame_len: usize,
    /// Sent as CAN FD (`VFrameFormat` says so, or longer than 8 bytes).
    pub is_fd: bool,
    /// `GenMsgCycleTime` in ms (with the attribute default); `None` when absent or 0.
    pub cycle_time_ms: Option<u32>,
    /// Sending node, if named (by its `SystemNodeLongSymbol` long name when it has one).
    pub transmitter: Option<String>,
    pub(super) signals: Vec<Signal>,
    /// Signal indices, multiplexors before the signals they select.
    pub(super) order: Vec<usize>,
    /// Every signal lies in the payload's first 8 bytes (decoded and encoded through one
    /// [`Word`](super::codec::Word)).
    pub(super) in_word: bool,
    /// Some signal is multiplexed.
    pub(super) has_mux: bool,
    /// The file the message came from.
    pub(super) source: String,
}

impl Message {
    /// A message with no signals that no DBC defines: a frame a codec of its own reads (a
    /// drive profile's feedback), named `name`, so that it can be a stream like the others.
    pub fn without_signals(name: String, id: CanId, len: usize, is_fd: bool) -> Message {
        Message {
            short_name: name.clone(),
            name,
            id,
            len,
            frame_len: len,
            is_fd,
            cycle_time_ms: None,
            transmitter: None,
            signals: Vec::new(),
            order: Vec::new(),
            in_word: true,
            has_mux: false,
            source: String::new(),
        }
    }

    /// The name on the `BO_` line; [`Message::name`] when the DBC gives no long name.
    pub fn short_name(&self) -> &str {
        &self.short_name
    }

    /// The signals, in DBC order.
    pub fn signals(&self) -> &[Signal] {
        &self.signals
    }

    /// The index of the signal called `name` (its long or its short name; the loader makes
    /// sure no two signals of a message share one).
    pub fn signal_index(&self, name: &str) -> Option<usize> {
        self.signals.iter().position(|s| s.is_called(name))
    }

    /// The signal called `name` (its long or its short name).
    pub fn signal(&self, name: &str) -> Option<&Signal> {
        self.signals.iter().find(|s| s.is_called(name))
    }

    /// The file the message was defined in.
    pub fn source(&self) -> &str {
        &self.source
    }

    /// A [`Decoded`] with room for this message.
    pub fn new_decoded(&self) -> Decoded {
        Decoded::with_capacity(self.signals.len())
    }
}
