//! The candump log format, as `candump -l` writes it and `canplayer` reads it:
//!
//! ```text
//! (1700000000.123456) can0 123#DEADBEEF        classic data frame, 11-bit ID
//! (1700000000.123457) can0 12345678#01         classic data frame, 29-bit ID (8 hex digits)
//! (1700000000.123458) can0 123#R               remote frame (optionally R0..R8: requested length)
//! (1700000000.123459) can0 123##7DEADBEEF      CAN FD frame; the digit is the flags (1 BRS, 2 ESI, 4 FDF)
//! (1700000000.123460) can0 20000040#0000000000000000   error frame (CAN_ERR_FLAG in the ID)
//! ```
//!
//! A line may end in ` R` or ` T` (receive/transmit, `candump -x`). Data bytes may be separated
//! by dots (`11.22.33`), as `cansend` accepts. Lines in the canonical form that candump writes
//! (upper-case hex, no dots, FD flags with FDF as Linux ≥ 5.14 reports them) read and write back
//! byte for byte.
//!
//! The reader does not allocate per line: [`Reader::next_record`] lends a [`Record`] that borrows
//! the interface name from its line buffer. A line longer than [`MAX_LINE`] bytes is reported
//! and skipped without being stored, so memory stays bounded whatever the input (1 GB without
//! a newline included). A timestamp must fit in a `u64` of ns (up to 18446744073.709551615 s);
//! a later one is refused, not clamped.

use std::borrow::Cow;
use std::fmt::Write as _;
use std::io::{self, BufRead, Write};

use super::BusEvent;
use super::error::{BusError, CAN_ERR_FLAG};
use super::frame::{CAN_MAX_LEN, CanId, Frame, FrameError, is_valid_fd_len};

/// The longest line read, in bytes without its newline. The longest line candump writes is
/// about 170 bytes (an FD frame with 64 bytes, a 29-bit ID and a 16-character interface
/// name); with the longest timestamp this reader accepts (20.18 digits), dots between the data
/// bytes and a direction marker it is under 300. 4 KiB leaves room for odd spacing and is
/// still small enough to hold a line in a buffer that is reused.
pub const MAX_LINE: usize = 4096;

/// How much of an input token an error message shows: longer ones are cut.
const TOKEN_SHOWN: usize = 40;

/// `s` as an error message shows it: whole if short, else its first 40 characters and
/// `… (N bytes)`.
pub fn shorten(s: &str) -> Cow<'_, str> {
    match s.char_indices().nth(TOKEN_SHOWN) {
        None => Cow::Borrowed(s),
        Some((cut, _)) => Cow::Owned(format!("{}… ({} bytes)", &s[..cut], s.len())),
    }
}

fn token(s: &str) -> String {
    shorten(s).into_owned()
}

/// What is wrong with a log line. Tokens quoted from the line are cut ([`shorten`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LineError {
    #[error("expected '(' and a timestamp at the start of the line")]
    MissingTimestamp,
    #[error("bad timestamp '{0}': expected (SECONDS.FRACTION)")]
    BadTimestamp(String),
    #[error(
        "timestamp {0} is too late: times after 18446744073.709551615 s (2^64-1 ns) \
         cannot be represented"
    )]
    TimestampTooLarge(String),
    #[error("line too long (more than {0} bytes)")]
    TooLong(usize),
    #[error("missing interface name after the timestamp")]
    MissingInterface,
    #[error("missing frame after the interface name")]
    MissingFrame,
    #[error("bad CAN ID '{0}': expected 3 hex digits (11-bit) or 8 hex digits (29-bit)")]
    BadId(String),
    #[error("missing '#' between the CAN ID and the data")]
    MissingHash,
    #[error("bad data '{0}': expected pairs of hex digits")]
    BadData(String),
    #[error("bad FD flags '{0}': expected one hex digit after '##'")]
    BadFdFlags(String),
    #[error("bad remote frame length '{0}': expected R or R0..R8")]
    BadRemoteLength(String),
    #[error("CAN XL frames ('###') are not supported")]
    CanXl,
    #[error("the _DLC suffix for classic frames with DLC 9..15 is not supported")]
    Len8Dlc,
    #[error("unexpected text after the frame: '{0}'")]
    Trailing(String),
    #[error("{0}")]
    Frame(#[from] FrameError),
    #[error("an error frame carries at most 8 data bytes, not {0}")]
    ErrorFrameTooLong(usize),
}

/// A malformed line, with its 1-based line number.
#[derive(Debug, thiserror::Error)]
pub enum CandumpError {
    #[error("line {line}: {kind}")]
    Line { line: usize, kind: LineError },
    #[error("line {line}: the line is not valid UTF-8")]
    NotUtf8 { line: usize },
    #[error("reading the log: {0}")]
    Io(#[from] io::Error),
}

impl CandumpError {
    /// The 1-based line number, when the error is about a line.
    pub fn line(&self) -> Option<usize> {
        match self {
            CandumpError::Line { line, .. } | CandumpError::NotUtf8 { line } => Some(*line),
            CandumpError::Io(_) => None,
        }
    }
}

/// A log timestamp, kept as written so that it writes back identically.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Hash)]
pub struct Timestamp {
    /// Whole seconds.
    pub secs: u64,
    /// The fractional part as an integer of `frac_digits` digits.
    pub frac: u64,
    /// Digits after the point (candump writes 6).
    pub frac_digits: u8,
    /// Digits before the point, including leading zeros (candump writes 10).
    pub secs_digits: u8,
}

impl Timestamp {
    /// A candump-style timestamp (10.6 digits) for a time in ns, truncated to µs.
    pub fn from_ns(t_ns: u64) -> Self {
        Timestamp {
            secs: t_ns / 1_000_000_000,
            frac: (t_ns % 1_000_000_000) / 1000,
            frac_digits: 6,
            secs_digits: 10,
        }
    }

    /// The time in ns (digits past the ninth are cut off), `None` when it does not fit in a
    /// `u64`.
    pub fn checked_ns(&self) -> Option<u64> {
        let d = u32::from(self.frac_digits);
        const POW10: [u64; 10] = [
            1,
            10,
            100,
            1_000,
            10_000,
            100_000,
            1_000_000,
            10_000_000,
            100_000_000,
            1_000_000_000,
        ];
        let frac_ns = if d <= 9 {
            self.frac.checked_mul(POW10[(9 - d) as usize])?
        } else {
            self.frac / 10u64.checked_pow(d - 9)?
        };
        self.secs.checked_mul(1_000_000_000)?.checked_add(frac_ns)
    }

    /// The time in ns (digits past the ninth are cut off). Every timestamp the reader accepts
    /// fits; one built by hand that does not is clamped to `u64::MAX`.
    pub fn as_ns(&self) -> u64 {
        self.checked_ns().unwrap_or(u64::MAX)
    }

    /// The time in seconds as a float.
    pub fn as_secs_f64(&self) -> f64 {
        self.secs as f64 + self.frac as f64 / 10f64.powi(i32::from(self.frac_digits))
    }

    /// Writes `SECS.FRAC` with the digits as read.
    pub fn write_to(&self, out: &mut impl io::Write) -> io::Result<()> {
        write!(
            out,
            "{:0sw$}.{:0fw$}",
            self.secs,
            self.frac,
            sw = usize::from(self.secs_digits),
            fw = usize::from(self.frac_digits)
        )
    }
}

impl std::fmt::Display for Timestamp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:0sw$}.{:0fw$}",
            self.secs,
            self.frac,
            sw = usize::from(self.secs_digits),
            fw = usize::from(self.frac_digits)
        )
    }
}

/// Direction marker of `candump -x` logs.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum CandumpDirection {
    Rx,
    Tx,
}

/// One log line.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub struct Record<'a> {
    pub timestamp: Timestamp,
    pub iface: &'a str,
    /// The frame or error frame; its receive timestamp is the line's timestamp in ns.
    pub event: BusEvent,
    pub direction: Option<CandumpDirection>,
}

/// The value of each byte as a hex digit, 0xFF for bytes that are not one.
const HEX_VAL: [u8; 256] = {
    let mut t = [0xFFu8; 256];
    let mut i = 0u8;
    while i < 10 {
        t[(b'0' + i) as usize] = i;
        i += 1;
    }
    let mut i = 0u8;
    while i < 6 {
        t[(b'a' + i) as usize] = 10 + i;
        t[(b'A' + i) as usize] = 10 + i;
        i += 1;
    }
    t
};

#[inline]
fn hex_val(b: u8) -> Option<u8> {
    let v = HEX_VAL[usize::from(b)];
    (v != 0xFF).then_some(v)
}

fn parse_timestamp(s: &str) -> Result<Timestamp, LineError> {
    let bad = || LineError::BadTimestamp(token(s));
    let dot = memchr::memchr(b'.', s.as_bytes()).ok_or_else(bad)?;
    let (secs, frac) = (&s[..dot], &s[dot + 1..]);
    if secs.is_empty() || secs.len() > 20 || frac.is_empty() || frac.len() > 18 {
        return Err(bad());
    }
    let digits = |t: &str| -> Result<u64, LineError> {
        let mut v: u64 = 0;
        for b in t.bytes() {
            if !b.is_ascii_digit() {
                return Err(bad());
            }
            v = v
                .checked_mul(10)
                .and_then(|v| v.checked_add(u64::from(b - b'0')))
                .ok_or_else(|| LineError::TimestampTooLarge(token(s)))?;
        }
        Ok(v)
    };
    let t = Timestamp {
        secs: digits(secs)?,
        frac: digits(frac)?,
        frac_digits: frac.len() as u8,
        secs_digits: secs.len() as u8,
    };
    if t.checked_ns().is_none() {
        return Err(LineError::TimestampTooLarge(token(s)));
    }
    Ok(t)
}

/// Parses hex data with optional '.' separators into `out`; returns the byte count, which may
/// be more than the 64 bytes stored (the caller says which length rule is broken).
fn parse_hex_data(s: &str, out: &mut [u8; 64]) -> Result<usize, LineError> {
    let b = s.as_bytes();
    // The usual form, pairs of hex digits and no dots, a table lookup per digit; anything
    // else (dots, an odd digit, a bad character) goes the general way below.
    if b.len() <= 2 * out.len() && b.len().is_multiple_of(2) {
        let mut bad = 0u8;
        for (pair, slot) in b.chunks_exact(2).zip(out.iter_mut()) {
            let (h, l) = (HEX_VAL[usize::from(pair[0])], HEX_VAL[usize::from(pair[1])]);
            bad |= h | l;
            *slot = (h << 4) | (l & 0xF);
        }
        if bad & 0xF0 == 0 {
            return Ok(b.len() / 2);
        }
    }
    let mut n = 0;
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'.' {
            i += 1;
            continue;
        }
        let hi = hex_val(b[i]);
        let lo = b.get(i + 1).copied().and_then(hex_val);
        match (hi, lo) {
            (Some(h), Some(l)) => {
                if let Some(slot) = out.get_mut(n) {
                    *slot = (h << 4) | l;
                }
                n += 1;
                i += 2;
            }
            _ => return Err(LineError::BadData(token(s))),
        }
    }
    Ok(n)
}

/// Whether `s` holds a `_` (the `len8_dlc` notation this reader refuses).
fn has_underscore(s: &str) -> bool {
    memchr::memchr(b'_', s.as_bytes()).is_some()
}

/// Parses the frame part of a line (`123#DEADBEEF`), stamping it with `t_ns`.
pub fn parse_frame(s: &str, t_ns: u64) -> Result<BusEvent, LineError> {
    let hash = memchr::memchr(b'#', s.as_bytes()).ok_or(LineError::MissingHash)?;
    let (id_s, rest) = (&s[..hash], &s[hash + 1..]);
    let mut id_v: u32 = 0;
    for c in id_s.bytes() {
        id_v = (id_v << 4) | u32::from(hex_val(c).ok_or_else(|| LineError::BadId(token(id_s)))?);
    }
    let id = match id_s.len() {
        3 => CanId::standard(id_v)?,
        8 if id_v & CAN_ERR_FLAG != 0 => {
            let mut data = [0u8; 64];
            if rest.starts_with('#') {
                return Err(LineError::BadData(token(rest)));
            }
            if has_underscore(rest) {
                return Err(LineError::Len8Dlc);
            }
            let n = parse_hex_data(rest, &mut data)?;
            if n > 8 {
                return Err(LineError::ErrorFrameTooLong(n));
            }
            return Ok(BusEvent::Error(
                BusError::from_raw(id_v, &data[..n]).with_timestamp(t_ns),
            ));
        }
        8 => CanId::extended(id_v)?,
        _ => return Err(LineError::BadId(token(id_s))),
    };
    let mut data = [0u8; 64];
    let frame = if let Some(fd) = rest.strip_prefix('#') {
        if fd.starts_with('#') {
            return Err(LineError::CanXl);
        }
        let flags_c = fd
            .bytes()
            .next()
            .ok_or_else(|| LineError::BadFdFlags(token(fd)))?;
        let flags = hex_val(flags_c).ok_or_else(|| LineError::BadFdFlags(token(fd)))?;
        let n = parse_hex_data(&fd[1..], &mut data)?;
        if !is_valid_fd_len(n) {
            return Err(FrameError::InvalidFdLength(n).into());
        }
        Frame::new_fd(id, &data[..n], flags & 1 != 0, flags & 2 != 0)?
    } else if let Some(r) = rest.strip_prefix(['R', 'r']) {
        if has_underscore(r) {
            return Err(LineError::Len8Dlc);
        }
        let len = match r.as_bytes() {
            [] => 0,
            [d @ b'0'..=b'8'] => usize::from(d - b'0'),
            _ => return Err(LineError::BadRemoteLength(token(r))),
        };
        Frame::new_remote(id, len)?
    } else {
        if has_underscore(rest) {
            return Err(LineError::Len8Dlc);
        }
        let n = parse_hex_data(rest, &mut data)?;
        if n > data.len() {
            return Err(FrameError::ClassicTooLong(n).into());
        }
        Frame::new(id, &data[..n])?
    };
    Ok(BusEvent::Frame(frame.with_timestamp(t_ns)))
}

/// Parses one line (without its newline). Returns `Ok(None)` for a blank line.
pub fn parse_line(line: &str) -> Result<Option<Record<'_>>, LineError> {
    match parse_plain(line.as_bytes(), &mut "") {
        Some(r) => Ok(Some(r)),
        None => parse_general(line),
    }
}

/// [`parse_line`] of any line, token by token.
fn parse_general(line: &str) -> Result<Option<Record<'_>>, LineError> {
    let line = line.trim_end_matches(['\r', '\n']);
    let trimmed = line.trim_start();
    if trimmed.trim_end().is_empty() {
        return Ok(None);
    }
    let rest = trimmed
        .strip_prefix('(')
        .ok_or(LineError::MissingTimestamp)?;
    let close = memchr::memchr(b')', rest.as_bytes()).ok_or(LineError::MissingTimestamp)?;
    let timestamp = parse_timestamp(&rest[..close])?;
    let mut parts = rest[close + 1..].split_ascii_whitespace();
    let iface = parts.next().ok_or(LineError::MissingInterface)?;
    let frame_s = parts.next().ok_or(LineError::MissingFrame)?;
    let direction = match parts.next() {
        None => None,
        Some("R") => Some(CandumpDirection::Rx),
        Some("T") => Some(CandumpDirection::Tx),
        Some(other) => return Err(LineError::Trailing(token(other))),
    };
    if let Some(other) = parts.next() {
        return Err(LineError::Trailing(token(other)));
    }
    let event = parse_frame(frame_s, timestamp.as_ns())?;
    Ok(Some(Record {
        timestamp,
        iface,
        event,
        direction,
    }))
}

/// [`parse_line`] of a line in the form candump writes, `(SECS.FRAC) IFACE ID#DATA` with
/// single spaces, an optional ` R` or ` T`, at most 19 digits of seconds and 18 of fraction, a
/// classic data frame with a 3- or 8-digit ID and data as pairs of hex digits, read in one pass;
/// `None` for any other line (other whitespace, remote, FD and error frames, dots, a timestamp
/// out of range, any error), which the general path reads. A line taken here gives the
/// record the general path gives (a test checks it on random lines).
#[inline]
///
/// `iface` is the interface of the line before, if any: a line on the same one borrows it
/// (the UTF-8 check of its name is then not made again); else it becomes this line's.
fn parse_plain<'a>(b: &'a [u8], iface: &mut &'a str) -> Option<Record<'a>> {
    if b.first() != Some(&b'(') {
        return None;
    }
    let close = memchr::memchr(b')', b)?;
    let ts = b.get(1..close)?;
    let dot = ts.iter().position(|&c| c == b'.')?;
    let (secs_s, frac_s) = (&ts[..dot], &ts[dot + 1..]);
    if !(1..=19).contains(&secs_s.len()) || !(1..=18).contains(&frac_s.len()) {
        return None;
    }
    let timestamp = Timestamp {
        secs: decimal(secs_s)?,
        frac: decimal(frac_s)?,
        frac_digits: frac_s.len() as u8,
        secs_digits: secs_s.len() as u8,
    };
    let t_ns = timestamp.checked_ns()?;
    // ` IFACE ID#DATA`, then nothing or ` R` / ` T`.
    let rest = b.get(close + 1..)?;
    let (rest, direction) = match rest {
        [r @ .., b' ', b'R'] => (r, Some(CandumpDirection::Rx)),
        [r @ .., b' ', b'T'] => (r, Some(CandumpDirection::Tx)),
        r => (r, None),
    };
    let [b' ', after @ ..] = rest else {
        return None;
    };
    let iface_len = after.iter().position(|&c| c <= b' ')?;
    if iface_len == 0 || after[iface_len] != b' ' {
        return None;
    }
    let body = &after[iface_len + 1..];
    // 3 or 8 hex digits of ID, `#`, pairs of hex digits; whitespace anywhere is not hex.
    let hash = body.iter().take(9).position(|&c| c == b'#')?;
    let (id_s, data_s) = (&body[..hash], &body[hash + 1..]);
    let id = hex_u32(id_s)?;
    let id = match hash {
        3 => CanId::standard(id).ok()?,
        8 if id & CAN_ERR_FLAG == 0 => CanId::extended(id).ok()?,
        _ => return None,
    };
    if data_s.len() > 2 * CAN_MAX_LEN || !data_s.len().is_multiple_of(2) {
        return None;
    }
    let mut data = [0u8; CAN_MAX_LEN];
    let mut bad = 0u8;
    for (pair, slot) in data_s.chunks_exact(2).zip(data.iter_mut()) {
        let (h, l) = (HEX_VAL[usize::from(pair[0])], HEX_VAL[usize::from(pair[1])]);
        bad |= h | l;
        *slot = (h << 4) | (l & 0xF);
    }
    if bad > 0xF {
        return None;
    }
    let frame = Frame::new(id, &data[..data_s.len() / 2]).ok()?;
    let iface_at = close + 2;
    let name = b.get(iface_at..iface_at + iface_len)?;
    if name != iface.as_bytes() {
        // The rest of the line is ASCII; a line whose interface is not UTF-8 is refused as
        // not UTF-8 by the general path.
        *iface = std::str::from_utf8(name).ok()?;
    }
    Some(Record {
        timestamp,
        iface,
        event: BusEvent::Frame(frame.with_timestamp(t_ns)),
        direction,
    })
}

/// The value of 1 to 19 decimal digits (no overflow), `None` if one is not a digit.
#[inline]
fn decimal(s: &[u8]) -> Option<u64> {
    let mut v = 0u64;
    let mut bad = false;
    for &c in s {
        let d = c.wrapping_sub(b'0');
        bad |= d > 9;
        v = v.wrapping_mul(10).wrapping_add(u64::from(d));
    }
    (!bad).then_some(v)
}

/// The value of up to 8 hex digits, `None` if one is not a hex digit.
#[inline]
fn hex_u32(s: &[u8]) -> Option<u32> {
    let mut v = 0u32;
    let mut bad = 0u8;
    for &c in s {
        let h = HEX_VAL[usize::from(c)];
        bad |= h;
        v = (v << 4) | u32::from(h & 0xF);
    }
    (bad <= 0xF).then_some(v)
}

/// The ASCII characters `char::is_whitespace` accepts (`u8::is_ascii_whitespace` leaves out
/// the vertical tab).
fn is_ascii_space(b: u8) -> bool {
    matches!(b, b'\t' | b'\n' | 0x0B | 0x0C | b'\r' | b' ')
}

/// Reads a candump log line by line, reusing one buffer.
pub struct Reader<R> {
    inner: R,
    bytes: Vec<u8>,
    line: usize,
    consumed: u64,
}

impl<R: BufRead> Reader<R> {
    pub fn new(inner: R) -> Self {
        Reader {
            inner,
            bytes: Vec::with_capacity(256),
            line: 0,
            consumed: 0,
        }
    }

    /// The number of the line read last (1-based).
    pub fn line_number(&self) -> usize {
        self.line
    }

    /// Bytes of input consumed so far (for progress bars).
    pub fn bytes_read(&self) -> u64 {
        self.consumed
    }

    /// The next record, skipping blank lines; `Ok(None)` at the end of the log. A line
    /// longer than [`MAX_LINE`] is an error ([`LineError::TooLong`]); the next call goes on
    /// with the line after it.
    #[allow(clippy::should_implement_trait)]
    pub fn next_record(&mut self) -> Result<Option<Record<'_>>, CandumpError> {
        loop {
            let Some(too_long) = self.read_line()? else {
                return Ok(None);
            };
            self.line += 1;
            let line = self.line;
            if too_long {
                return Err(CandumpError::Line {
                    line,
                    kind: LineError::TooLong(MAX_LINE),
                });
            }
            // Blank (only whitespace, as `str::trim` sees it)? The first byte that is not
            // ASCII whitespace answers when it is ASCII; else the line is decoded to tell.
            let first = self.bytes.iter().find(|&&b| !is_ascii_space(b));
            match first {
                None => continue,
                Some(b) if b.is_ascii() => break,
                Some(_) => {
                    let s = std::str::from_utf8(&self.bytes)
                        .map_err(|_| CandumpError::NotUtf8 { line })?;
                    if s.trim().is_empty() {
                        continue;
                    }
                    break;
                }
            }
        }
        let line = self.line;
        // Decoded here, after the loop: a line lent out of the loop would hold `bytes`
        // borrowed across the next `read_line` (and copying it costs more than this check).
        let s = std::str::from_utf8(&self.bytes).map_err(|_| CandumpError::NotUtf8 { line })?;
        match parse_line(s) {
            Ok(Some(r)) => Ok(Some(r)),
            Ok(None) => Ok(None),
            Err(kind) => Err(CandumpError::Line { line, kind }),
        }
    }

    /// Reads one line into `bytes` (without its newline), storing at most [`MAX_LINE`]
    /// bytes: the rest of a longer line is read and dropped. `None` at the end of the input,
    /// else whether the line was too long.
    fn read_line(&mut self) -> io::Result<Option<bool>> {
        self.bytes.clear();
        let mut len = 0usize;
        let mut consumed = 0usize;
        loop {
            let avail = match self.inner.fill_buf() {
                Ok(b) => b,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e),
            };
            if avail.is_empty() {
                break;
            }
            let newline = memchr::memchr(b'\n', avail);
            let part = &avail[..newline.unwrap_or(avail.len())];
            len = len.saturating_add(part.len());
            if len <= MAX_LINE {
                self.bytes.extend_from_slice(part);
            }
            let used = part.len() + usize::from(newline.is_some());
            self.inner.consume(used);
            consumed = consumed.saturating_add(used);
            self.consumed += used as u64;
            if newline.is_some() {
                break;
            }
        }
        Ok((consumed > 0).then_some(len > MAX_LINE))
    }
}

/// [`Reader`] over lines already in memory: the same records, errors and line numbers, each
/// line read where it lies instead of being copied into a buffer first.
pub struct SliceReader<'a> {
    rest: &'a [u8],
    line: usize,
    /// The interface of the last line read in candump's own form.
    iface: &'a str,
}

impl<'a> SliceReader<'a> {
    pub fn new(bytes: &'a [u8]) -> Self {
        SliceReader {
            rest: bytes,
            line: 0,
            iface: "",
        }
    }

    /// The number of the line read last (1-based).
    pub fn line_number(&self) -> usize {
        self.line
    }

    /// As [`Reader::next_record`].
    #[allow(clippy::should_implement_trait)]
    pub fn next_record(&mut self) -> Result<Option<Record<'a>>, CandumpError> {
        loop {
            if self.rest.is_empty() {
                return Ok(None);
            }
            let (bytes, rest) = match memchr::memchr(b'\n', self.rest) {
                Some(i) => (&self.rest[..i], &self.rest[i + 1..]),
                None => (self.rest, &[][..]),
            };
            self.rest = rest;
            self.line += 1;
            let line = self.line;
            if bytes.len() > MAX_LINE {
                return Err(CandumpError::Line {
                    line,
                    kind: LineError::TooLong(MAX_LINE),
                });
            }
            if let Some(r) = parse_plain(bytes, &mut self.iface) {
                return Ok(Some(r));
            }
            let s = std::str::from_utf8(bytes).map_err(|_| CandumpError::NotUtf8 { line })?;
            // Blank (only whitespace, as `str::trim` sees it, as `Reader` decides)?
            if !bytes.starts_with(b"(") && s.trim().is_empty() {
                continue;
            }
            return match parse_line(s) {
                Ok(Some(r)) => Ok(Some(r)),
                Ok(None) => Ok(None),
                Err(kind) => Err(CandumpError::Line { line, kind }),
            };
        }
    }
}

const HEX: &[u8; 16] = b"0123456789ABCDEF";

/// The flags nibble candump writes after `##`: BRS (1), ESI (2) and FDF (4). Linux ≥ 5.14
/// sets FDF on every received FD frame and candump prints it, so we write it too; a line
/// without it (older candump) reads the same and writes back with it.
pub fn fd_flags(f: &Frame) -> u8 {
    u8::from(f.brs()) | (u8::from(f.esi()) << 1) | 4
}

/// Appends the candump notation of `event` (without timestamp and interface) to `out`.
pub fn format_event(event: &BusEvent, out: &mut Vec<u8>) {
    let push_hex = |out: &mut Vec<u8>, data: &[u8]| {
        for b in data {
            out.push(HEX[usize::from(b >> 4)]);
            out.push(HEX[usize::from(b & 0xF)]);
        }
    };
    match event {
        BusEvent::Error(e) => {
            let id = e.class() | CAN_ERR_FLAG;
            let mut s = String::with_capacity(8);
            let _ = write!(s, "{id:08X}");
            out.extend_from_slice(s.as_bytes());
            out.push(b'#');
            push_hex(out, e.data());
        }
        BusEvent::Frame(f) => {
            match f.id() {
                CanId::Standard(id) => {
                    for shift in [8u32, 4, 0] {
                        out.push(HEX[usize::from((id >> shift) & 0xF)]);
                    }
                }
                CanId::Extended(id) => {
                    for shift in (0..8).rev() {
                        out.push(HEX[((id >> (shift * 4)) & 0xF) as usize]);
                    }
                }
            }
            out.push(b'#');
            if f.is_remote() {
                out.push(b'R');
                if !f.is_empty() {
                    out.push(b'0' + f.len() as u8);
                }
            } else {
                if f.is_fd() {
                    out.push(b'#');
                    out.push(HEX[usize::from(fd_flags(f))]);
                }
                push_hex(out, f.data());
            }
        }
    }
}

/// Appends one whole log line (with newline) to `out`.
pub fn format_line(
    timestamp: &Timestamp,
    iface: &str,
    event: &BusEvent,
    direction: Option<CandumpDirection>,
    out: &mut Vec<u8>,
) {
    out.push(b'(');
    let _ = timestamp.write_to(out);
    out.extend_from_slice(b") ");
    out.extend_from_slice(iface.as_bytes());
    out.push(b' ');
    format_event(event, out);
    match direction {
        Some(CandumpDirection::Rx) => out.extend_from_slice(b" R"),
        Some(CandumpDirection::Tx) => out.extend_from_slice(b" T"),
        None => {}
    }
    out.push(b'\n');
}

/// Writes candump log lines.
pub struct Writer<W: Write> {
    inner: W,
    line: Vec<u8>,
}

impl<W: Write> Writer<W> {
    pub fn new(inner: W) -> Self {
        Writer {
            inner,
            line: Vec::with_capacity(256),
        }
    }

    /// Writes one record.
    pub fn write_record(&mut self, r: &Record<'_>) -> io::Result<()> {
        self.write(&r.timestamp, r.iface, &r.event, r.direction)
    }

    /// Writes one event with an explicit timestamp.
    pub fn write(
        &mut self,
        t: &Timestamp,
        iface: &str,
        event: &BusEvent,
        direction: Option<CandumpDirection>,
    ) -> io::Result<()> {
        self.line.clear();
        format_line(t, iface, event, direction, &mut self.line);
        self.inner.write_all(&self.line)
    }

    /// Writes an event stamped with its own receive time (µs resolution, as candump).
    pub fn write_event(&mut self, iface: &str, event: &BusEvent) -> io::Result<()> {
        self.write(&Timestamp::from_ns(event.t_rx_ns()), iface, event, None)
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }

    pub fn into_inner(self) -> W {
        self.inner
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Lines near the form [`parse_plain`] takes: canonical lines with bytes changed,
    /// inserted or removed (UTF-8 or not).
    fn near_plain_lines() -> Vec<Vec<u8>> {
        let base = [
            "(1700000000.000136) can0 101#8B16976C",
            "(0001.5) vcan1 12345678#0011223344556677 R",
            "(1.0) can0 123# T",
            "(18446744073.709551615) x 7FF#00",
        ];
        let alphabet = b" \t\r.#()RT_0129aAfFgG\x0b\xc3\xa9";
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut next = |m: usize| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x % m as u64) as usize
        };
        let mut out = Vec::new();
        for _ in 0..60_000 {
            let mut b = base[next(base.len())].as_bytes().to_vec();
            for _ in 0..1 + next(3) {
                let at = next(b.len() + 1);
                let c = alphabet[next(alphabet.len())];
                match next(3) {
                    0 if at < b.len() => b[at] = c,
                    1 => b.insert(at, c),
                    _ if at < b.len() => {
                        b.remove(at);
                    }
                    _ => {}
                }
            }
            out.push(b);
        }
        out
    }

    #[test]
    fn the_plain_path_gives_what_the_general_path_gives() {
        let mut taken = 0;
        for line in near_plain_lines() {
            let Ok(line) = String::from_utf8(line) else {
                continue;
            };
            if let Some(r) = parse_plain(line.as_bytes(), &mut "") {
                taken += 1;
                assert_eq!(parse_general(&line), Ok(Some(r)), "{line:?}");
            }
        }
        // Most mutations leave a line the plain path takes (a changed digit, say).
        assert!(taken > 5_000, "only {taken} lines took the plain path");
    }

    #[test]
    fn a_slice_reader_reads_as_the_reader_does() {
        let mut bytes = near_plain_lines().join(&b'\n');
        bytes.extend_from_slice("\n\n   \n\u{2003}\n".as_bytes());
        bytes.extend_from_slice("9".repeat(MAX_LINE + 1).as_bytes());
        bytes.extend_from_slice("\n(1.0) can0 123#00\n\u{ff}".as_bytes());
        bytes.extend_from_slice(b"\n(2.0) can0 123#\xff\n(3.0) can0 123#01");
        let mut a = Reader::new(&bytes[..]);
        let mut b = SliceReader::new(&bytes);
        let mut records = 0;
        loop {
            // As text: `Reader` lends its records out of its buffer.
            let text = |r: Result<Option<Record<'_>>, CandumpError>| match r {
                Ok(r) => Ok(r.map(|r| format!("{r:?}"))),
                Err(e) => Err(e.to_string()),
            };
            let (ra, rb) = (text(a.next_record()), text(b.next_record()));
            let line = a.line_number();
            assert_eq!(line, b.line_number());
            assert_eq!(ra, rb, "line {line}");
            match ra {
                Ok(None) => break,
                Ok(Some(_)) => records += 1,
                Err(_) => {}
            }
        }
        assert!(records > 5_000 && a.line_number() > 50_000);
    }

    fn frame_of(line: &str) -> Frame {
        match parse_line(line).expect("parses").expect("not blank").event {
            BusEvent::Frame(f) => f,
            BusEvent::Error(e) => panic!("expected a frame, got {e:?}"),
        }
    }

    fn roundtrip(line: &str) {
        let r = parse_line(line).expect("parses").expect("not blank");
        let mut out = Vec::new();
        format_line(&r.timestamp, r.iface, &r.event, r.direction, &mut out);
        assert_eq!(String::from_utf8(out).expect("utf8"), format!("{line}\n"));
    }

    #[test]
    fn classic_extended_remote_fd_and_error_lines() {
        let f = frame_of("(1700000000.123456) can0 123#DEADBEEF");
        assert_eq!(f.id(), CanId::Standard(0x123));
        assert_eq!(f.data(), &[0xDE, 0xAD, 0xBE, 0xEF]);
        assert_eq!(f.t_rx_ns(), 1_700_000_000_123_456_000);

        let e = frame_of("(1.000000) vcan0 00000123#");
        assert_eq!(e.id(), CanId::Extended(0x123));
        assert!(e.data().is_empty());

        let r = frame_of("(1.000000) vcan0 7FF#R3");
        assert!(r.is_remote());
        assert_eq!(r.len(), 3);

        let fd = frame_of("(1.000000) vcan1 1ABCDEF0##3000102030405060708090A0B");
        assert!(fd.is_fd() && fd.brs() && fd.esi());
        assert_eq!(fd.len(), 12);

        let rec = parse_line("(1.000000) can0 20000040#0000000000000000")
            .expect("ok")
            .expect("line");
        match rec.event {
            BusEvent::Error(err) => assert!(err.is_bus_off()),
            BusEvent::Frame(f) => panic!("expected an error frame, got {f:?}"),
        }
    }

    #[test]
    fn canonical_lines_round_trip_byte_for_byte() {
        for line in [
            "(1700000000.123456) can0 123#DEADBEEF",
            "(0000000001.000001) can1 1FFFFFFF#0011223344556677",
            "(1700000000.000000) can0 000#",
            "(1700000000.000000) can0 123#R",
            "(1700000000.000000) can0 123#R8",
            "(1700000000.000000) can0 00000001##4",
            "(1700000000.000000) can0 001##5000102030405060708090A0B0C0D0E0F",
            "(1700000000.000000) can0 20000004#0004000000000000",
            "(1700000000.000000) can0 123#11 T",
            "(1700000000.123456789) can0 123#11 R",
        ] {
            roundtrip(line);
        }
    }

    #[test]
    fn dots_between_bytes_are_accepted() {
        let f = frame_of("(1.5) can0 123#11.22.33");
        assert_eq!(f.data(), &[0x11, 0x22, 0x33]);
        assert_eq!(f.t_rx_ns(), 1_500_000_000);
    }

    #[test]
    fn malformed_lines_say_what_is_wrong() {
        let cases: &[(&str, LineError)] = &[
            ("1.0 can0 123#00", LineError::MissingTimestamp),
            ("(1.x) can0 123#00", LineError::BadTimestamp("1.x".into())),
            ("(1.0)", LineError::MissingInterface),
            ("(1.0) can0", LineError::MissingFrame),
            ("(1.0) can0 1234#00", LineError::BadId("1234".into())),
            (
                "(1.0) can0 800#00",
                LineError::Frame(FrameError::StandardIdTooLarge(0x800)),
            ),
            ("(1.0) can0 123", LineError::MissingHash),
            ("(1.0) can0 123#0", LineError::BadData("0".into())),
            (
                "(1.0) can0 123#000102030405060708",
                LineError::Frame(FrameError::ClassicTooLong(9)),
            ),
            (
                "(1.0) can0 123##1000102030405060708",
                LineError::Frame(FrameError::InvalidFdLength(9)),
            ),
            ("(1.0) can0 123##G00", LineError::BadFdFlags("G00".into())),
            ("(1.0) can0 123#R9", LineError::BadRemoteLength("9".into())),
            ("(1.0) can0 123###00", LineError::CanXl),
            ("(1.0) can0 123#00 X", LineError::Trailing("X".into())),
            ("(1.0) can0 123#0011223344556677_9", LineError::Len8Dlc),
        ];
        for (line, want) in cases {
            assert_eq!(parse_line(line).as_ref().map(|_| ()), Err(want), "{line}");
        }
    }

    #[test]
    fn reader_numbers_lines_and_skips_blank_ones() {
        let log = "(1.0) can0 123#00\n\n(2.0) can0 124#01\n(3.0) can0 XYZ#00\n";
        let mut r = Reader::new(log.as_bytes());
        assert!(r.next_record().expect("line 1").is_some());
        let second = r.next_record().expect("line 3").expect("record");
        assert_eq!(second.timestamp.secs, 2);
        let err = r.next_record().expect_err("line 4 is bad");
        assert_eq!(err.line(), Some(4));
        assert!(
            err.to_string().starts_with("line 4: bad CAN ID 'XYZ'"),
            "{err}"
        );
    }
}
