//! DBC files (parsed by can-dbc) compiled into an allocation-free codec.
//!
//! [`Database::load`] reads one or more DBC files with can-dbc 10, checks them (overlapping
//! signals, signals beyond the message, bad lengths, duplicates, broken multiplexing, a factor,
//! offset or range that is not a finite number, a factor of 0, a minimum above the maximum)
//! and compiles every signal into a [`codec::BitLayout`]. Each problem names the file, line
//! and column; a file lists at most 100 problems and counts the rest. Decoding a frame
//! ([`Message::decode`]) then costs a few shifts and masks per signal and allocates nothing:
//! the results go into a reusable [`Decoded`]. [`Message::encode`] is the inverse and rejects
//! values that do not fit.
//!
//! Supported: Intel and Motorola byte order with the DBC start-bit convention, lengths 1..=64 at
//! any position, classic and FD (up to 64-byte) messages, unsigned, two's-complement signed and
//! IEEE float32/float64 (`SIG_VALTYPE_`) signals, factor and offset, min/max, value tables
//! (`VAL_`), simple multiplexing and extended multiplexing (`SG_MUL_VAL_`, with ranges and nested
//! multiplexors), extended IDs (bit 31 of the DBC ID), `GenMsgCycleTime` (with its default) and
//! Vector long names (`SystemMessageLongSymbol`, `SystemSignalLongSymbol`, `SystemNodeLongSymbol`:
//! the long name is the name, the name on the `BO_`/`SG_` line an alias that lookups accept).
//!
//! Physical values follow cantools: a non-float signal whose factor and offset are both
//! integral decodes to [`Value::Int`], everything else to [`Value::Float`].
//!
//! Differences from cantools worth knowing: a multiplexor value that selects no branch is not
//! an error (the multiplexed signals are simply absent); an unsigned 64-bit raw value above
//! `i64::MAX` decodes as a `Float` (Value has no unsigned variant); a range whose minimum is
//! above its maximum (`[100|0]`) is refused (cantools loads it, then refuses every value on
//! encode; lenient loading keeps the signal without a range).

pub mod codec;
mod decode;
mod encode;
mod error;
pub mod json;
mod load;
mod message;

use std::collections::HashMap;
use std::path::Path;

use crate::can::{CanId, Frame};
use crate::files;

pub use codec::ByteOrder;
pub use decode::{Decoded, SignalValue};
pub use encode::{EncodeValue, Encoded, SignalRef};
pub use error::{DbcError, DecodeError, Diagnostic, EncodeError};
pub use message::{Choice, Message, MuxCondition, Signal, Value, ValueType};

/// How strictly to load.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LoadOptions {
    /// Turn semantic problems into warnings ([`Database::warnings`]). Signals that cannot be
    /// decoded at all (bad length, beyond the message, no multiplexor) and the second of two
    /// duplicates are left out; overlapping signals are kept.
    pub lenient: bool,
}

/// A set of DBC files compiled for decoding and encoding.
#[derive(Clone, Debug, Default)]
pub struct Database {
    messages: Vec<Message>,
    /// Standard IDs: message index + 1, 0 for none.
    std_index: Vec<u32>,
    ext_index: HashMap<u32, u32>,
    by_name: HashMap<String, u32>,
    warnings: Vec<Diagnostic>,
    max_signals: usize,
}

impl Database {
    /// Loads and merges DBC files. A message ID or name defined in two files is an error
    /// (a warning when lenient; the first definition wins). Each file must be a regular file
    /// of at most [`files::DBC_MAX`] bytes; a leading UTF-8 byte-order mark is skipped.
    pub fn load(paths: &[impl AsRef<Path>], opts: &LoadOptions) -> Result<Database, DbcError> {
        let mut parts = Vec::with_capacity(paths.len());
        for p in paths {
            let p = p.as_ref();
            let bytes = files::read_capped(p, files::DBC_MAX, "DBC file")?;
            let name = p.display().to_string();
            let text = load::decode_text(&bytes);
            parts.push(load::compile(&text, &name, opts)?);
        }
        load::merge(parts, opts)
    }

    /// Parses one DBC text; `source_name` is used in messages in place of a file name.
    pub fn parse(text: &str, source_name: &str, opts: &LoadOptions) -> Result<Database, DbcError> {
        let part = load::compile(text, source_name, opts)?;
        load::merge(vec![part], opts)
    }

    /// The problems found in lenient mode.
    pub fn warnings(&self) -> &[Diagnostic] {
        &self.warnings
    }

    /// All messages, in file order.
    pub fn messages(&self) -> &[Message] {
        &self.messages
    }

    /// The message with this ID (a table lookup for standard IDs, a hash lookup for extended).
    #[inline]
    pub fn message_by_id(&self, id: CanId) -> Option<&Message> {
        self.messages.get(self.message_index(id)?)
    }

    /// The index in [`Database::messages`] of the message with this ID.
    #[inline]
    pub fn message_index(&self, id: CanId) -> Option<usize> {
        let i = match id {
            CanId::Standard(s) => self.std_index.get(usize::from(s)).copied()?,
            CanId::Extended(e) => self.ext_index.get(&e).copied()?,
        };
        Some(i.checked_sub(1)? as usize)
    }

    /// The message called `name`: its name or, when the DBC gives it a Vector long name, the
    /// short name on its `BO_` line.
    pub fn message_by_name(&self, name: &str) -> Option<&Message> {
        let i = *self.by_name.get(name)?;
        self.messages.get(i as usize)
    }

    /// The largest number of signals of any message.
    pub fn max_signals(&self) -> usize {
        self.max_signals
    }

    /// A [`Decoded`] that fits every message of the database.
    pub fn new_decoded(&self) -> Decoded {
        Decoded::with_capacity(self.max_signals)
    }

    /// Decodes a frame by its ID. Remote frames have no payload to decode and give
    /// [`DecodeError::WrongLength`] unless the message is empty.
    pub fn decode(&self, frame: &Frame, out: &mut Decoded) -> Result<&Message, DecodeError> {
        let m = self
            .message_by_id(frame.id())
            .ok_or(DecodeError::UnknownId)?;
        m.decode(frame.data(), out)?;
        Ok(m)
    }
}

#[cfg(test)]
mod tests;
