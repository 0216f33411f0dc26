//! Writing decoded signals as JSON, by hand into a reused buffer (no allocation per frame):
//! used by `cangate decode --json` and by the recorder's decoded-signal channels.

use std::io::Write as _;

use super::{Database, Decoded, Message, Signal, SignalValue, Value};

/// Appends `s` as a JSON string (with quotes).
pub fn json_string(s: &str, out: &mut Vec<u8>) {
    out.push(b'"');
    let b = s.as_bytes();
    let mut start = 0;
    for (i, &c) in b.iter().enumerate() {
        let esc: &[u8] = match c {
            b'"' => b"\\\"",
            b'\\' => b"\\\\",
            b'\n' => b"\\n",
            b'\r' => b"\\r",
            b'\t' => b"\\t",
            0..=0x1F => b"",
            _ => continue,
        };
        out.extend_from_slice(&b[start..i]);
        if esc.is_empty() {
            let _ = write!(out, "\\u{c:04x}");
        } else {
            out.extend_from_slice(esc);
        }
        start = i + 1;
    }
    out.extend_from_slice(&b[start..]);
    out.push(b'"');
}

/// Appends the decimal digits of `n`.
#[inline]
pub fn push_u64(n: u64, out: &mut Vec<u8>) {
    out.extend_from_slice(itoa::Buffer::new().format(n).as_bytes());
}

/// Appends the decimal digits of `n`, zero-padded on the left to at least `width` digits (as
/// `format!("{n:0width$}")`).
pub fn push_u64_padded(n: u64, width: usize, out: &mut Vec<u8>) {
    let mut buf = itoa::Buffer::new();
    let digits = buf.format(n).as_bytes();
    out.resize(out.len() + width.saturating_sub(digits.len()), b'0');
    out.extend_from_slice(digits);
}

/// Appends `n` in decimal.
pub fn push_i64(n: i64, out: &mut Vec<u8>) {
    if n < 0 {
        out.push(b'-');
    }
    push_u64(n.unsigned_abs(), out);
}

/// Appends a float exactly as `format!("{x:?}")` writes it (shortest round-trip digits, the
/// closest to `x` of them: `1.0`, `0.25`, `1e-5`, `1.5e300`), through ryu, which finds them
/// several times faster than `core::fmt`. The two differ in where they switch to exponent
/// notation below 1 (Rust's `{:?}` at |x| < 1e-4, ryu at |x| < 1e-5), and when `x` lies
/// exactly halfway between two closest candidates (ryu takes the even digit, Rust the larger
/// magnitude: -1149636667324797.25 is `…797.2` and `…797.3`); those, NaN and infinities go
/// through `core::fmt`.
pub fn push_f64_debug(x: f64, out: &mut Vec<u8>) {
    let a = x.abs();
    if !x.is_finite() || (1e-5..1e-4).contains(&a) {
        let _ = write!(out, "{x:?}");
        return;
    }
    let mut buf = ryu::Buffer::new();
    let s = buf.format_finite(x).as_bytes();
    if x != 0.0 && may_tie(x) && two_adic_valuation(x) == last_digit_exponent(s) - 1 {
        let _ = write!(out, "{x:?}");
        return;
    }
    out.extend_from_slice(s);
}

/// The `v` with `x = odd · 2^v` (`x` finite, not zero). A value halfway between two decimals
/// `D` and `D ± 10^k` (the only case where the closest shortest digits are not unique) is
/// `D ± 5 · 10^(k-1)` with `D` a multiple of `10^k`, so `x / 10^(k-1)` is odd (an odd multiple
/// of 5) and `v` is `k - 1`. Any other `v` rules the tie out.
fn two_adic_valuation(x: f64) -> i32 {
    let bits = x.to_bits();
    let exp = ((bits >> 52) & 0x7FF) as i32;
    let frac = bits & ((1u64 << 52) - 1);
    let (m, e) = if exp == 0 {
        (frac, -1074)
    } else {
        (frac | (1u64 << 52), exp - 1075)
    };
    e + m.trailing_zeros() as i32
}

/// Whether `x` (finite, not zero) can be halfway between two shortest candidates, by its
/// bits alone. A tie needs `v = L - 1` (see [`two_adic_valuation`]), with `L` the power of
/// ten of the last of at most 17 significant digits, so `L ≥ ⌊log10 |x|⌋ - 16`; and
/// `log10 |x| ≥ e · log10 2` for `e = ⌊log2 |x|⌋`. So a tie needs
/// `v ≥ ⌊e · 0.30103⌋ - 18`, one less for safety: most values with a full mantissa
/// (`v ≈ e - 52`) are ruled out without reading their digits.
fn may_tie(x: f64) -> bool {
    let bits = x.to_bits();
    let exp = ((bits >> 52) & 0x7FF) as i32;
    let e = if exp == 0 { -1074 } else { exp - 1023 };
    // ⌊e · log10 2⌋, rounded down (e · 30103 fits an i32 for |e| ≤ 1074).
    let floor_log10 = (e * 30103).div_euclid(100_000);
    two_adic_valuation(x) >= floor_log10 - 19
}

/// The power of ten of the last significant digit of a number as ryu writes it
/// (`123.45` → -2, `1200.0` → 2, `1.5e300` → 299, `0.00012` → -5).
fn last_digit_exponent(s: &[u8]) -> i32 {
    let (mant, exp) = match s.iter().position(|&c| c == b'e') {
        Some(i) => {
            let e = std::str::from_utf8(&s[i + 1..])
                .ok()
                .and_then(|t| t.parse::<i32>().ok())
                .unwrap_or(0);
            (&s[..i], e)
        }
        None => (s, 0),
    };
    let (int, frac) = match mant.iter().position(|&c| c == b'.') {
        Some(i) => (&mant[..i], &mant[i + 1..]),
        None => (mant, &[][..]),
    };
    let frac = if frac == b"0" { &[][..] } else { frac };
    if frac.is_empty() {
        let zeros = int.iter().rev().take_while(|&&c| c == b'0').count() as i32;
        exp + zeros
    } else {
        exp - frac.len() as i32
    }
}

/// Appends a value as a JSON number (`null` for NaN and infinities).
pub fn json_value(v: Value, out: &mut Vec<u8>) {
    match v {
        Value::Int(i) => push_i64(i, out),
        Value::Float(x) if x.is_finite() => push_f64_debug(x, out),
        Value::Float(_) => out.extend_from_slice(b"null"),
    }
}

/// Appends the present signals of `m` as `"Name":value` pairs (no braces); with `choices`, a
/// value with a `VAL_` name is written as that name.
pub fn json_signals(m: &Message, d: &Decoded, choices: bool, out: &mut Vec<u8>) {
    push_present_signals(m, d, b",", out, |_, s, v, out| {
        json_string(&s.name, out);
        out.push(b':');
        json_signal_value(s, v, choices, out);
    });
}

/// Appends, for each present signal of `m` in order, what `write` writes for it (given the
/// signal's index, the signal and its value), with `sep` between two signals: the loop of
/// [`json_signals`] and of `cangate decode`'s JSON and text lines.
pub fn push_present_signals(
    m: &Message,
    d: &Decoded,
    sep: &[u8],
    out: &mut Vec<u8>,
    mut write: impl FnMut(usize, &Signal, &SignalValue, &mut Vec<u8>),
) {
    let mut first = true;
    for (j, (s, v)) in m.signals().iter().zip(d.values()).enumerate() {
        if !v.present {
            continue;
        }
        if !first {
            out.extend_from_slice(sep);
        }
        first = false;
        write(j, s, v, out);
    }
}

/// Appends a signal's value as [`json_signals`] writes it: its choice name as a JSON string
/// when `choices` is set and the raw value has one, else the number.
pub fn json_signal_value(s: &Signal, v: &SignalValue, choices: bool, out: &mut Vec<u8>) {
    match v.choice.and_then(|c| s.choice_name(c)).filter(|_| choices) {
        Some(name) => json_string(name, out),
        None => json_value(v.value, out),
    }
}

/// The JSON text of every message name (`"Name"`) and signal key (`"Name":`) of a
/// database, escaped once so that writing a frame only copies bytes.
#[derive(Clone, Debug, Default)]
pub struct JsonNames {
    /// Per message: its name, and its signals' keys.
    messages: Vec<MessageNames>,
}

type MessageNames = (Box<[u8]>, Vec<Box<[u8]>>);

impl JsonNames {
    /// The names of `db`'s messages, by their index in [`Database::messages`].
    pub fn new(db: &Database) -> Self {
        let escaped = |s: &str, colon: bool| {
            let mut v = Vec::with_capacity(s.len() + 3);
            json_string(s, &mut v);
            if colon {
                v.push(b':');
            }
            v.into_boxed_slice()
        };
        let messages = db
            .messages()
            .iter()
            .map(|m| {
                let keys = m.signals().iter().map(|s| escaped(&s.name, true)).collect();
                (escaped(&m.name, false), keys)
            })
            .collect();
        JsonNames { messages }
    }

    /// Message `index`'s name as a JSON string (empty for an index out of range).
    pub fn message(&self, index: usize) -> &[u8] {
        self.messages.get(index).map_or(&[], |m| &m.0)
    }

    /// Message `index`'s signal keys (`"Name":`), in the order of [`Message::signals`].
    pub fn signal_keys(&self, index: usize) -> &[Box<[u8]>] {
        self.messages.get(index).map_or(&[], |m| &m.1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_print_as_debug_does() {
        let mut vals = vec![0.0, -0.0, 1.0, 0.1, 0.25, 1e-4, 9.999999999999999e-5, 1e-5];
        vals.extend([
            9.99999999999e-6,
            1e16,
            9999999999999998.0,
            1e17,
            1e21,
            1e22,
            5e-324,
        ]);
        vals.extend([
            f64::MAX,
            f64::MIN_POSITIVE,
            333.40000000000003,
            -13015221.17,
            1.5e300,
        ]);
        vals.extend([f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 0.3, 2.0 / 3.0]);
        // Halfway cases: ryu and core::fmt break these ties differently.
        vals.extend([
            -(1149636667324797.0 + 0.25),
            0.125,
            2.5,
            1e23,
            8.41e21,
            5e-324 * 3.0,
        ]);
        for n in 0..4000 {
            let b = 1.125e15 + f64::from(n);
            vals.extend([
                b + 0.25,
                b + 0.75,
                -(b + 0.25),
                (b + 0.75) * 1024.0,
                b / 65536.0,
            ]);
        }
        let mut x: u64 = 0x2545_F491_4F6C_DD1D;
        for i in 0..300_000u64 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            vals.push(f64::from_bits(x));
            // Scaled integers, as decoding makes them, across the decimal ranges.
            let scale = [
                1e-9, 1e-6, 1e-5, 3e-5, 1e-3, 0.1, 0.25, 1.0, 1e3, 1e12, 1e15, 1e17,
            ];
            vals.push((x >> 40) as f64 * scale[(i % 12) as usize] - 7.0);
        }
        let mut out = Vec::new();
        for v in vals {
            out.clear();
            push_f64_debug(v, &mut out);
            assert_eq!(
                std::str::from_utf8(&out).ok(),
                Some(format!("{v:?}").as_str())
            );
        }
    }

    #[test]
    fn padded_integers_print_as_format_does() {
        let mut out = Vec::new();
        let more = [
            5,
            100,
            1005,
            70_000,
            123_456_789,
            999_999_999_999_999_999,
            10u64.pow(19) - 1,
        ];
        for n in [0u64, 1, 9, 10, 99, 123456, 999999, 1_000_000, u64::MAX]
            .into_iter()
            .chain(more)
        {
            for w in 0..24 {
                out.clear();
                push_u64_padded(n, w, &mut out);
                assert_eq!(String::from_utf8_lossy(&out), format!("{n:0w$}"));
            }
        }
    }
}
