//! Every length inside a record is checked against the record before the `mcap` crate parses
//! it: the crate reserves a string's or an array's declared length before reading it, so a
//! 103-byte file whose Schema name claims 0xAAAAAAAA bytes would ask for 2.9 GB (found by the
//! `mcap` fuzz target, docs/ARCHITECTURE.md "Fuzzing"). The layouts are those of the MCAP
//! specification's records (opcodes 0x01-0x0F); unknown opcodes are left to the crate.

use mcap::records::{Record, op};

/// A field of a record.
#[derive(Clone, Copy)]
enum F {
    /// A fixed-size integer of this many bytes.
    Fixed(usize),
    /// A u32-length-prefixed string or byte array.
    Len32,
    /// A u64-length-prefixed byte array.
    Len64,
    /// A u32-byte-length-prefixed map of string to string.
    StrMap,
}

use F::{Fixed, Len32, Len64, StrMap};

/// The fields of a record, or `None` for a record left to the crate (a message's data is the
/// rest of the record; unknown opcodes).
fn fields(opcode: u8) -> Option<&'static [F]> {
    Some(match opcode {
        op::HEADER => &[Len32, Len32],
        op::SCHEMA => &[Fixed(2), Len32, Len32, Len32],
        op::CHANNEL => &[Fixed(2), Fixed(2), Len32, Len32, StrMap],
        op::CHUNK => &[Fixed(8), Fixed(8), Fixed(8), Fixed(4), Len32, Len64],
        op::MESSAGE_INDEX => &[Fixed(2), Len32],
        op::CHUNK_INDEX => &[
            Fixed(8),
            Fixed(8),
            Fixed(8),
            Fixed(8),
            Len32,
            Fixed(8),
            Len32,
            Fixed(8),
            Fixed(8),
        ],
        op::ATTACHMENT => &[Fixed(8), Fixed(8), Len32, Len32, Len64, Fixed(4)],
        op::ATTACHMENT_INDEX => &[
            Fixed(8),
            Fixed(8),
            Fixed(8),
            Fixed(8),
            Fixed(8),
            Len32,
            Len32,
        ],
        op::STATISTICS => &[
            Fixed(8),
            Fixed(2),
            Fixed(4),
            Fixed(4),
            Fixed(4),
            Fixed(4),
            Fixed(8),
            Fixed(8),
            Len32,
        ],
        op::METADATA => &[Len32, StrMap],
        op::METADATA_INDEX => &[Fixed(8), Fixed(8), Len32],
        op::SUMMARY_OFFSET => &[Fixed(1), Fixed(8), Fixed(8)],
        op::DATA_END => &[Fixed(4)],
        op::FOOTER => &[Fixed(8), Fixed(8), Fixed(4)],
        op::MESSAGE => &[Fixed(2), Fixed(4), Fixed(8), Fixed(8)],
        _ => return None,
    })
}

/// Takes `n` bytes at `*at` of `body`, or says which field does not fit.
fn take<'a>(body: &'a [u8], at: &mut usize, n: u64, field: usize) -> Result<&'a [u8], String> {
    let left = (body.len() - *at) as u64;
    if n > left {
        return Err(format!(
            "field {field} claims {n} bytes, but only {left} are left in the record"
        ));
    }
    let s = &body[*at..*at + n as usize];
    *at += n as usize;
    Ok(s)
}

fn len_prefix(body: &[u8], at: &mut usize, width: usize, field: usize) -> Result<u64, String> {
    let b = take(body, at, width as u64, field)?;
    Ok(match width {
        4 => u64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        _ => u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
    })
}

/// Checks that every length prefix of a record of `opcode` fits in `body`.
fn check(opcode: u8, body: &[u8]) -> Result<(), String> {
    let Some(fields) = fields(opcode) else {
        return Ok(());
    };
    let mut at = 0;
    for (i, f) in fields.iter().enumerate() {
        let field = i + 1;
        match *f {
            Fixed(n) => {
                take(body, &mut at, n as u64, field)?;
            }
            Len32 | Len64 => {
                let width = if matches!(f, Len32) { 4 } else { 8 };
                let n = len_prefix(body, &mut at, width, field)?;
                take(body, &mut at, n, field)?;
            }
            StrMap => {
                let n = len_prefix(body, &mut at, 4, field)?;
                let map = take(body, &mut at, n, field)?;
                let mut m = 0;
                while m < map.len() {
                    for _ in 0..2 {
                        let k = len_prefix(map, &mut m, 4, field)?;
                        take(map, &mut m, k, field)?;
                    }
                }
            }
        }
    }
    Ok(())
}

/// Why a record did not parse.
#[derive(Debug, thiserror::Error)]
pub(crate) enum ParseError {
    /// A length inside it runs past its end.
    #[error("record 0x{opcode:02X}: {what}")]
    Layout {
        /// The record's opcode.
        opcode: u8,
        /// Which field, and how far past.
        what: String,
    },
    /// The crate's parser refused it.
    #[error("{0}")]
    Mcap(#[from] mcap::McapError),
}

/// [`mcap::read::parse_record`], after checking every length inside the record against it.
pub(crate) fn parse(opcode: u8, body: &[u8]) -> Result<Record<'_>, ParseError> {
    check(opcode, body).map_err(|what| ParseError::Layout { opcode, what })?;
    Ok(mcap::read::parse_record(opcode, body)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn str32(s: &[u8]) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(s);
        v
    }

    #[test]
    fn a_length_past_the_record_is_refused_before_the_crate_reserves_it() {
        // A Schema: id 1, name length 0xAAAAAAAA (the fuzz finding).
        let mut body = 1u16.to_le_bytes().to_vec();
        body.extend_from_slice(&0xAAAA_AAAAu32.to_le_bytes());
        body.extend_from_slice(&[0; 12]);
        let e = parse(op::SCHEMA, &body).expect_err("refused");
        assert_eq!(
            e.to_string(),
            "record 0x03: field 2 claims 2863311530 bytes, but only 12 are left in the record"
        );
    }

    #[test]
    fn well_formed_records_parse_and_a_map_entry_past_its_map_is_refused() {
        let mut schema = 1u16.to_le_bytes().to_vec();
        schema.extend(str32(b"cangate.CanFrame"));
        schema.extend(str32(b"jsonschema"));
        schema.extend(str32(b"{}"));
        assert!(matches!(
            parse(op::SCHEMA, &schema),
            Ok(Record::Schema { .. })
        ));
        let mut meta = str32(b"cangate");
        let mut map = str32(b"version");
        map.extend(str32(b"0.1.0"));
        meta.extend((map.len() as u32).to_le_bytes());
        meta.extend(&map);
        assert!(matches!(
            parse(op::METADATA, &meta),
            Ok(Record::Metadata(_))
        ));
        // The value's length runs past the map (but not past the record).
        let mut bad = str32(b"cangate");
        let mut map = str32(b"version");
        map.extend(40u32.to_le_bytes());
        map.extend(b"0.1.0");
        bad.extend((map.len() as u32).to_le_bytes());
        bad.extend(&map);
        bad.extend([0; 64]);
        assert!(matches!(
            parse(op::METADATA, &bad),
            Err(ParseError::Layout { .. })
        ));
    }
}
