//! What `cangate decode` writes again and again, kept as text: the seconds of the timestamp (they change once a second of log), and the value
//! text of short signals, by their raw bits.
//!
//! A signal's text (its name, and its number as the output format writes it, with its unit in
//! plain text, or its choice name) depends only on the signal and its raw bits, so a signal of
//! at most [`CACHED_BITS`] bits keeps the text of each raw value it has met, when it is at most
//! [`SLOT`] bytes long, in a table of `2^len` fixed-size slots (copying a slot of known size
//! is a few moves, where a slice of any length is a call of `memcpy`). The tables take at most
//! [`CACHE_BUDGET`] bytes together; past that, and for longer texts, signals are formatted
//! each time. Either way the bytes written are the same.

use crate::dbc::json::push_u64_padded;
use crate::dbc::{Database, Signal, SignalValue};

/// Signals up to this many bits keep their value texts (a table of 4096 entries at most).
pub(super) const CACHED_BITS: u32 = 12;

/// The most bytes all value tables take together (index entries and text).
pub(super) const CACHE_BUDGET: usize = 32 << 20;

/// The longest text a slot holds.
pub(super) const SLOT: usize = 31;

/// One text: `len` bytes of `text`; a length of 0 means not seen yet (every signal's text
/// has at least one byte).
#[derive(Clone, Copy)]
struct Slot {
    len: u8,
    text: [u8; SLOT],
}

/// One signal's texts, by raw value.
struct SignalTexts {
    slots: Vec<Slot>,
}

/// The text caches of one `cangate decode` run (one output format).
pub(super) struct Cache {
    /// Per message (by index in the database), per signal: its table, once made.
    values: Vec<Vec<Option<SignalTexts>>>,
    used: usize,
    /// The seconds last written: (secs, width, text).
    secs: Option<(u64, u8, Vec<u8>)>,
}

impl Cache {
    /// Empty caches for the messages of `db`.
    pub(super) fn new(db: &Database) -> Self {
        Cache {
            values: db.messages().iter().map(|_| Vec::new()).collect(),
            used: 0,
            secs: None,
        }
    }

    /// Appends the seconds of a timestamp, zero-padded to `width` digits.
    pub(super) fn push_secs(&mut self, secs: u64, width: u8, out: &mut Vec<u8>) {
        match &self.secs {
            Some((s, w, text)) if *s == secs && *w == width => out.extend_from_slice(text),
            _ => {
                let mut text = Vec::with_capacity(20);
                push_u64_padded(secs, usize::from(width), &mut text);
                out.extend_from_slice(&text);
                self.secs = Some((secs, width, text));
            }
        }
    }

    /// Appends the text of signal `sig` of message `msg` (`s`, decoded as `v`): from its
    /// table when it was seen before, else written by `render` (and kept when it fits).
    pub(super) fn push_signal(
        &mut self,
        msg: usize,
        sig: usize,
        s: &Signal,
        v: &SignalValue,
        out: &mut Vec<u8>,
        render: impl FnOnce(&mut Vec<u8>),
    ) {
        let Some(t) = self.table(msg, sig, s.len) else {
            return render(out);
        };
        let key = (v.raw as usize) & (t.slots.len() - 1);
        let Some(slot) = t.slots.get_mut(key) else {
            return render(out);
        };
        let len = usize::from(slot.len);
        if len > 0 {
            out.extend_from_slice(&slot.text);
            out.truncate(out.len() - SLOT + len);
            return;
        }
        let at = out.len();
        render(out);
        let new = &out[at..];
        if !new.is_empty() && new.len() <= SLOT {
            slot.text[..new.len()].copy_from_slice(new);
            slot.len = new.len() as u8;
        }
    }

    /// The table of a signal of `bits` bits, made on first use; `None` for a signal too long
    /// or when the budget is spent.
    fn table(&mut self, msg: usize, sig: usize, bits: u32) -> Option<&mut SignalTexts> {
        if bits > CACHED_BITS {
            return None;
        }
        let per_message = self.values.get_mut(msg)?;
        if per_message.len() <= sig {
            per_message.resize_with(sig + 1, || None);
        }
        let slot = per_message.get_mut(sig)?;
        if slot.is_none() {
            let entries = 1usize << bits;
            let bytes = entries * std::mem::size_of::<Slot>();
            if self.used + bytes > CACHE_BUDGET {
                return None;
            }
            self.used += bytes;
            let empty = Slot {
                len: 0,
                text: [0; SLOT],
            };
            *slot = Some(SignalTexts {
                slots: vec![empty; entries],
            });
        }
        slot.as_mut()
    }
}
