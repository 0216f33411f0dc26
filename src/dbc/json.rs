//! Writing decoded signals as JSON, by hand into a reused buffer (no allocation per frame):
//! used by `cangate decode --json` and by the recorder's decoded-signal channels.

use std::io::Write as _;

use super::{Decoded, Message, Value};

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
pub fn push_u64(mut n: u64, out: &mut Vec<u8>) {
    let mut buf = [0u8; 20];
    let mut i = buf.len();
    loop {
        i -= 1;
        buf[i] = b'0' + (n % 10) as u8;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    out.extend_from_slice(&buf[i..]);
}

/// Appends `n` in decimal.
pub fn push_i64(n: i64, out: &mut Vec<u8>) {
    if n < 0 {
        out.push(b'-');
    }
    push_u64(n.unsigned_abs(), out);
}

/// Appends a value as a JSON number (`null` for NaN and infinities).
pub fn json_value(v: Value, out: &mut Vec<u8>) {
    match v {
        Value::Int(i) => push_i64(i, out),
        Value::Float(x) if x.is_finite() => {
            let _ = write!(out, "{x:?}");
        }
        Value::Float(_) => out.extend_from_slice(b"null"),
    }
}

/// Appends the present signals of `m` as `"Name":value` pairs (no braces); with `choices`, a
/// value with a `VAL_` name is written as that name.
pub fn json_signals(m: &Message, d: &Decoded, choices: bool, out: &mut Vec<u8>) {
    let mut first = true;
    for (s, v) in m.signals().iter().zip(d.values()) {
        if !v.present {
            continue;
        }
        if !first {
            out.push(b',');
        }
        first = false;
        json_string(&s.name, out);
        out.push(b':');
        match v.choice.and_then(|c| s.choice_name(c)).filter(|_| choices) {
            Some(name) => json_string(name, out),
            None => json_value(v.value, out),
        }
    }
}
