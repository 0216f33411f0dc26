//! What `cangate decode` writes again and again, kept as text: the seconds of the timestamp
//! (they change once a second of log), what a message's JSON line holds before its signals
//! (its interface, ID and name), and the value text of short signals, by their raw bits.
//!
//! A signal's text (its name, and its number as the output format writes it, with its unit in
//! plain text, or its choice name) depends only on the signal and its raw bits, so a signal of
//! at most [`CACHED_BITS`] bits keeps the text of each raw value it has met, when it is at most
//! [`SLOT`] bytes long, in a table of `2^len` fixed-size slots (copying a slot of known size
//! is a few moves, where a slice of any length is a call of `memcpy`). The tables take at most
//! [`CACHE_BUDGET`] bytes together; past that, and for longer texts, signals are formatted
//! each time. Either way the bytes written are the same.

use crate::dbc::json::{push_present_signals, push_u64_padded};
use crate::dbc::{Database, Decoded, Message, Signal, SignalValue};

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
    /// Per signal of every message, message after message: its table, once made.
    values: Vec<Option<SignalTexts>>,
    /// Per message (by index in the database): where its signals start in `values`, and how
    /// many it has.
    first: Vec<(usize, usize)>,
    used: usize,
    /// The seconds last written: (secs, width, text).
    secs: Option<(u64, u8, Vec<u8>)>,
    /// Per message: the interface it was last seen on, and the text written for it before
    /// its signals (empty until then).
    prefixes: Vec<(Vec<u8>, Vec<u8>)>,
}

impl Cache {
    /// Empty caches for the messages of `db`.
    pub(super) fn new(db: &Database) -> Self {
        let mut first = Vec::with_capacity(db.messages().len());
        let mut total = 0;
        for m in db.messages() {
            first.push((total, m.signals().len()));
            total += m.signals().len();
        }
        Cache {
            values: (0..total).map(|_| None).collect(),
            first,
            used: 0,
            secs: None,
            prefixes: vec![(Vec::new(), Vec::new()); db.messages().len()],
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

    /// Appends what is written for message `msg` on `iface` before its signals: kept from the
    /// last frame of that message on that interface, else written by `render` (and kept).
    #[inline]
    pub(super) fn push_prefix(
        &mut self,
        msg: usize,
        iface: &str,
        out: &mut Vec<u8>,
        render: impl FnOnce(&mut Vec<u8>),
    ) {
        let Some((seen, text)) = self.prefixes.get_mut(msg) else {
            return render(out);
        };
        if !text.is_empty() && seen.as_slice() == iface.as_bytes() {
            out.extend_from_slice(text);
            return;
        }
        let at = out.len();
        render(out);
        seen.clear();
        seen.extend_from_slice(iface.as_bytes());
        text.clear();
        text.extend_from_slice(&out[at..]);
    }

    /// Appends, for each present signal of message `msg` (`m`, decoded in `d`) in order, its
    /// text with `sep` between two: from the signal's table when its raw value was seen
    /// before, else written by `render` (given the signal's index, the signal and its value)
    /// and kept when it fits. The bytes are those of [`push_present_signals`] with `render`.
    #[inline]
    pub(super) fn push_signals(
        &mut self,
        msg: usize,
        m: &Message,
        d: &Decoded,
        sep: &[u8],
        out: &mut Vec<u8>,
        mut render: impl FnMut(usize, &Signal, &SignalValue, &mut Vec<u8>),
    ) {
        let Some(&(first, n)) = self.first.get(msg) else {
            return push_present_signals(m, d, sep, out, render);
        };
        let Cache { values, used, .. } = self;
        let Some(tables) = values.get_mut(first..first + n) else {
            return push_present_signals(m, d, sep, out, render);
        };
        let start = out.len();
        for (j, ((s, v), table)) in m.signals().iter().zip(d.values()).zip(tables).enumerate() {
            if !v.present {
                continue;
            }
            match texts(table, used, s.len) {
                None => render(j, s, v, out),
                Some(t) => {
                    // The table has 2^len slots and the raw value len bits.
                    let key = (v.raw as usize) & (t.slots.len() - 1);
                    match t.slots.get_mut(key) {
                        Some(slot) if slot.len > 0 => {
                            out.extend_from_slice(&slot.text);
                            out.truncate(out.len() - SLOT + usize::from(slot.len));
                        }
                        Some(slot) => {
                            let at = out.len();
                            render(j, s, v, out);
                            let new = &out[at..];
                            if !new.is_empty() && new.len() <= SLOT {
                                slot.text[..new.len()].copy_from_slice(new);
                                slot.len = new.len() as u8;
                            }
                        }
                        None => render(j, s, v, out),
                    }
                }
            }
            out.extend_from_slice(sep);
        }
        if out.len() > start {
            out.truncate(out.len() - sep.len());
        }
    }
}

/// The table of a signal of `bits` bits (`table`, made on first use, its bytes counted in
/// `used`); `None` for a signal too long or when the budget is spent.
#[inline]
fn texts<'t>(
    table: &'t mut Option<SignalTexts>,
    used: &mut usize,
    bits: u32,
) -> Option<&'t mut SignalTexts> {
    if bits > CACHED_BITS {
        return None;
    }
    if table.is_none() {
        let entries = 1usize << bits;
        let bytes = entries * std::mem::size_of::<Slot>();
        if *used + bytes > CACHE_BUDGET {
            return None;
        }
        *used += bytes;
        let empty = Slot {
            len: 0,
            text: [0; SLOT],
        };
        *table = Some(SignalTexts {
            slots: vec![empty; entries],
        });
    }
    table.as_mut()
}
