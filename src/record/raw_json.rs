//! The JSON form of a raw CAN frame on an MCAP `/can/<bus>/raw` channel.
//!
//! `{"t_ns":1700000000123456000,"id":291,"extended":false,"rtr":false,"fd":false,"brs":false,
//! "esi":false,"err":false,"len":4,"data":"3q2+7w=="}`: the payload is base64, with
//! `"contentEncoding": "base64"` in the schema, as Foxglove expects binary data in JSON. For an
//! error frame, `err` is true, `id` holds the error-class bits and `data` the 8 detail bytes.
//! Written by hand into a reused buffer (no allocation per frame); read with serde.

use serde::Deserialize;

use crate::can::{BusError, BusEvent, CanId, Frame, FrameError};
use crate::dbc::json::push_u64;

/// Schema name of raw frame channels.
pub const SCHEMA_NAME: &str = "cangate.CanFrame";

/// JSON schema of raw frame messages.
pub const SCHEMA: &str = r#"{
  "title": "cangate.CanFrame",
  "description": "One CAN frame as received or sent on a bus",
  "type": "object",
  "properties": {
    "t_ns": {"type": "integer", "description": "bus (kernel) receive timestamp, ns since the Unix epoch"},
    "id": {"type": "integer", "description": "CAN identifier without flag bits; error-class bits for error frames"},
    "extended": {"type": "boolean", "description": "29-bit identifier"},
    "rtr": {"type": "boolean", "description": "remote transmission request"},
    "fd": {"type": "boolean", "description": "CAN FD frame"},
    "brs": {"type": "boolean", "description": "CAN FD bit rate switch"},
    "esi": {"type": "boolean", "description": "CAN FD error state indicator"},
    "err": {"type": "boolean", "description": "SocketCAN error frame"},
    "len": {"type": "integer", "description": "payload length in bytes (requested length for remote frames)"},
    "data": {"type": "string", "contentEncoding": "base64", "description": "payload"},
    "tx": {"type": "boolean", "description": "sent by cangate (absent or false: received)"},
    "dropped": {"type": "boolean", "description": "received, but the gateway's input queue was full, so the gateway never saw it"}
  },
  "required": ["t_ns", "id", "extended", "rtr", "fd", "brs", "esi", "err", "len", "data"]
}"#;

const B64: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

/// Appends standard base64 (with padding) of `data` to `out`.
pub fn base64_encode(data: &[u8], out: &mut Vec<u8>) {
    for chunk in data.chunks(3) {
        let b = [
            chunk[0],
            *chunk.get(1).unwrap_or(&0),
            *chunk.get(2).unwrap_or(&0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        out.push(B64[(n >> 18) as usize & 63]);
        out.push(B64[(n >> 12) as usize & 63]);
        out.push(if chunk.len() > 1 {
            B64[(n >> 6) as usize & 63]
        } else {
            b'='
        });
        out.push(if chunk.len() > 2 {
            B64[n as usize & 63]
        } else {
            b'='
        });
    }
}

/// Why a base64 string does not decode.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Base64Error {
    #[error("'{0}' is not a base64 character")]
    BadCharacter(char),
    #[error("base64 length {0} is not a multiple of 4")]
    Length(usize),
    #[error("bad base64 padding")]
    Padding,
    /// The decoded bytes do not fit the output (its length).
    #[error("payload longer than {0} bytes")]
    TooLong(usize),
}

/// Why a message is not a `cangate.CanFrame`; names the JSON field that is wrong.
#[derive(Debug, thiserror::Error)]
pub enum RawJsonError {
    /// Not JSON of this schema (serde's message names the missing or mistyped field).
    #[error("not a cangate.CanFrame message: {0}")]
    NotCanFrame(#[source] serde_json::Error),
    /// `tx` and `dropped` are both true.
    #[error("a frame cannot be both sent (tx) and dropped")]
    TxAndDropped,
    /// `data` is not base64 of at most 64 bytes.
    #[error("data: {0}")]
    Data(#[source] Base64Error),
    /// `id` does not fit its `extended` flag.
    #[error("id: {0}")]
    Id(#[source] FrameError),
    /// `field` (`len` of a remote frame, `data` of others) is no valid frame length.
    #[error("{field}: {source}")]
    Frame {
        field: &'static str,
        source: FrameError,
    },
    /// `len` disagrees with the bytes in `data`.
    #[error("len is {len} but data holds {data} bytes")]
    Len { len: usize, data: usize },
}

impl RawJsonError {
    /// The JSON field that is wrong, when one is.
    pub fn field(&self) -> Option<&'static str> {
        match self {
            RawJsonError::NotCanFrame(_) => None,
            RawJsonError::TxAndDropped => Some("tx"),
            RawJsonError::Data(_) => Some("data"),
            RawJsonError::Id(_) => Some("id"),
            RawJsonError::Frame { field, .. } => Some(field),
            RawJsonError::Len { .. } => Some("len"),
        }
    }
}

/// Decodes standard base64 into `out` (at most `out.len()` bytes); returns the byte count.
pub fn base64_decode(s: &str, out: &mut [u8]) -> Result<usize, Base64Error> {
    let val = |c: u8| -> Result<u32, Base64Error> {
        Ok(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return Err(Base64Error::BadCharacter(char::from(c))),
        }
        .into())
    };
    let b = s.as_bytes();
    if !b.len().is_multiple_of(4) {
        return Err(Base64Error::Length(b.len()));
    }
    let mut n = 0;
    for quad in b.chunks(4) {
        let pad = quad.iter().rev().take_while(|&&c| c == b'=').count();
        if pad > 2 {
            return Err(Base64Error::Padding);
        }
        let mut acc = 0u32;
        for (i, &c) in quad.iter().enumerate() {
            acc <<= 6;
            if i < 4 - pad {
                acc |= val(c)?;
            }
        }
        for k in 0..3 - pad {
            if n >= out.len() {
                return Err(Base64Error::TooLong(out.len()));
            }
            out[n] = (acc >> (16 - 8 * k)) as u8;
            n += 1;
        }
    }
    Ok(n)
}

fn push_bool(out: &mut Vec<u8>, key: &[u8], v: bool) {
    out.extend_from_slice(key);
    out.extend_from_slice(if v { b"true" } else { b"false" });
}

/// How a frame came to be on the bus, as far as cangate knows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Direction {
    /// Received (and, in a gateway recording, handed to the gateway).
    #[default]
    Rx,
    /// Sent by cangate.
    Tx,
    /// Received, but the gateway's input queue was full: the gateway never saw it.
    RxDropped,
}

/// Writes the JSON of a received `event` into `out` (cleared first).
pub fn encode(event: &BusEvent, out: &mut Vec<u8>) {
    encode_dir(event, Direction::Rx, out);
}

/// Writes the JSON of `event` into `out` (cleared first), with its direction.
pub fn encode_dir(event: &BusEvent, dir: Direction, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(b"{\"t_ns\":");
    push_u64(event.t_rx_ns(), out);
    out.extend_from_slice(b",\"id\":");
    match event {
        BusEvent::Frame(f) => {
            push_u64(u64::from(f.id().raw()), out);
            push_bool(out, b",\"extended\":", f.id().is_extended());
            push_bool(out, b",\"rtr\":", f.is_remote());
            push_bool(out, b",\"fd\":", f.is_fd());
            push_bool(out, b",\"brs\":", f.brs());
            push_bool(out, b",\"esi\":", f.esi());
            out.extend_from_slice(b",\"err\":false,\"len\":");
            push_u64(f.len() as u64, out);
            out.extend_from_slice(b",\"data\":\"");
            base64_encode(f.data(), out);
        }
        BusEvent::Error(e) => {
            push_u64(u64::from(e.class()), out);
            out.extend_from_slice(
                b",\"extended\":false,\"rtr\":false,\"fd\":false,\"brs\":false,\"esi\":false,\"err\":true,\"len\":",
            );
            push_u64(e.data().len() as u64, out);
            out.extend_from_slice(b",\"data\":\"");
            base64_encode(e.data(), out);
        }
    }
    out.extend_from_slice(match dir {
        Direction::Rx => b"\"}",
        Direction::Tx => b"\",\"tx\":true}",
        Direction::RxDropped => b"\",\"dropped\":true}",
    });
}

#[derive(Deserialize)]
struct RawJson<'a> {
    t_ns: u64,
    id: u32,
    extended: bool,
    rtr: bool,
    fd: bool,
    #[serde(default)]
    brs: bool,
    #[serde(default)]
    esi: bool,
    #[serde(default)]
    err: bool,
    len: usize,
    #[serde(borrow)]
    data: std::borrow::Cow<'a, str>,
    #[serde(default)]
    tx: bool,
    #[serde(default)]
    dropped: bool,
}

/// Parses the JSON of a raw frame message; the error says what is wrong.
pub fn decode(json: &[u8]) -> Result<BusEvent, RawJsonError> {
    decode_dir(json).map(|(ev, _)| ev)
}

/// Parses the JSON of a raw frame message with its direction.
pub fn decode_dir(json: &[u8]) -> Result<(BusEvent, Direction), RawJsonError> {
    let r: RawJson<'_> = serde_json::from_slice(json).map_err(RawJsonError::NotCanFrame)?;
    let dir = match (r.tx, r.dropped) {
        (false, false) => Direction::Rx,
        (true, false) => Direction::Tx,
        (false, true) => Direction::RxDropped,
        (true, true) => return Err(RawJsonError::TxAndDropped),
    };
    let mut data = [0u8; 64];
    let n = base64_decode(&r.data, &mut data).map_err(RawJsonError::Data)?;
    if r.err {
        return Ok((
            BusEvent::Error(BusError::from_raw(r.id, &data[..n.min(8)]).with_timestamp(r.t_ns)),
            dir,
        ));
    }
    let id = if r.extended {
        CanId::extended(r.id)
    } else {
        CanId::standard(r.id)
    }
    .map_err(RawJsonError::Id)?;
    let frame = if r.rtr {
        Frame::new_remote(id, r.len)
    } else if r.fd {
        Frame::new_fd(id, &data[..n], r.brs, r.esi)
    } else {
        Frame::new(id, &data[..n])
    }
    .map_err(|source| RawJsonError::Frame {
        field: if r.rtr { "len" } else { "data" },
        source,
    })?;
    if !r.rtr && frame.len() != r.len {
        return Err(RawJsonError::Len {
            len: r.len,
            data: n,
        });
    }
    Ok((BusEvent::Frame(frame.with_timestamp(r.t_ns)), dir))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_the_rfc_vectors() {
        for (plain, enc) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foobar", "Zm9vYmFy"),
        ] {
            let mut out = Vec::new();
            base64_encode(plain.as_bytes(), &mut out);
            assert_eq!(out, enc.as_bytes());
            let mut back = [0u8; 64];
            let n = base64_decode(enc, &mut back).expect("valid");
            assert_eq!(&back[..n], plain.as_bytes());
        }
        assert!(base64_decode("Zg=", &mut [0; 8]).is_err());
        assert!(base64_decode("Z!==", &mut [0; 8]).is_err());
    }

    #[test]
    fn frames_and_errors_survive_json() {
        let f = Frame::new_fd(CanId::Extended(0x1ABC), &[7; 12], true, false)
            .expect("valid")
            .with_timestamp(99);
        let events = [
            BusEvent::Frame(f),
            BusEvent::Frame(Frame::new_remote(CanId::Standard(0x12), 3).expect("valid")),
            BusEvent::Frame(Frame::new(CanId::Standard(0x7FF), &[0xDE, 0xAD]).expect("valid")),
            BusEvent::Error(BusError::with_counters(130, 2).with_timestamp(5)),
        ];
        let mut buf = Vec::new();
        for ev in events {
            encode(&ev, &mut buf);
            let v: serde_json::Value = serde_json::from_slice(&buf).expect("valid JSON");
            assert!(v.is_object());
            assert_eq!(decode(&buf).expect("decodes"), ev);
            for dir in [Direction::Rx, Direction::Tx, Direction::RxDropped] {
                encode_dir(&ev, dir, &mut buf);
                assert_eq!(decode_dir(&buf).expect("decodes"), (ev, dir));
            }
        }
    }

    #[test]
    fn foreign_json_is_refused_with_a_reason() {
        assert!(
            decode(b"{\"x\":1}")
                .expect_err("foreign")
                .to_string()
                .contains("not a cangate.CanFrame")
        );
        let bad_len =
            br#"{"t_ns":0,"id":1,"extended":false,"rtr":false,"fd":false,"len":3,"data":"AA=="}"#;
        assert!(
            decode(bad_len)
                .expect_err("bad len")
                .to_string()
                .contains("len is 3")
        );
    }

    #[test]
    fn errors_name_the_field_that_is_wrong() {
        use std::error::Error as _;
        let bad_data =
            br#"{"t_ns":0,"id":1,"extended":false,"rtr":false,"fd":false,"len":1,"data":"A!=="}"#;
        let e = decode(bad_data).expect_err("bad base64");
        assert_eq!(e.field(), Some("data"));
        assert_eq!(e.to_string(), "data: '!' is not a base64 character");
        assert_eq!(
            e.source()
                .and_then(|s| s.downcast_ref::<Base64Error>())
                .cloned(),
            Some(Base64Error::BadCharacter('!'))
        );

        let bad_id =
            br#"{"t_ns":0,"id":2048,"extended":false,"rtr":false,"fd":false,"len":1,"data":"AA=="}"#;
        let e = decode(bad_id).expect_err("bad id");
        assert_eq!(e.field(), Some("id"));
        assert!(
            e.to_string().starts_with("id: standard CAN ID 0x800"),
            "{e}"
        );

        let long_remote =
            br#"{"t_ns":0,"id":1,"extended":false,"rtr":true,"fd":false,"len":9,"data":""}"#;
        let e = decode(long_remote).expect_err("long remote");
        assert_eq!(e.field(), Some("len"));
        assert!(e.to_string().starts_with("len: "), "{e}");

        let both = br#"{"t_ns":0,"id":1,"extended":false,"rtr":false,"fd":false,"len":1,"data":"AA==","tx":true,"dropped":true}"#;
        let e = decode(both).expect_err("tx and dropped");
        assert_eq!(e.field(), Some("tx"));
        assert!(e.to_string().contains("(tx) and dropped"), "{e}");

        let e = decode(br#"{"t_ns":0}"#).expect_err("missing fields");
        assert!(e.to_string().contains("missing field `id`"), "{e}");
        assert!(
            e.source()
                .is_some_and(|s| s.downcast_ref::<serde_json::Error>().is_some())
        );
    }
}
