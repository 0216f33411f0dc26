//! The parts of an MCAP file the walk reads with the `mcap` crate's record parser: the
//! summary section, attachments (checked for room before parsing) and chunks (decompressed
//! once, within their declared size).

use std::borrow::Cow;
use std::collections::{BTreeMap, BTreeSet, HashMap};

use mcap::records::{Record, op};

use super::{Damages, MAGIC, MAX_CHUNK_BYTES, shown};

pub(super) fn le_u64(buf: &[u8], at: usize) -> Option<u64> {
    let b: [u8; 8] = buf.get(at..at.checked_add(8)?)?.try_into().ok()?;
    Some(u64::from_le_bytes(b))
}

pub(super) fn le_u32(buf: &[u8], at: usize) -> Option<u32> {
    let b: [u8; 4] = buf.get(at..at.checked_add(4)?)?.try_into().ok()?;
    Some(u32::from_le_bytes(b))
}

/// The record at `pos` of `buf`: (opcode, body start, end), or why it does not fit.
pub(super) fn record_at(buf: &[u8], pos: usize) -> Result<(u8, usize, usize), String> {
    let op = buf[pos];
    let Some(len) = le_u64(buf, pos + 1) else {
        return Err("the file ends inside a record header".into());
    };
    let body = pos + 9;
    match (body as u64)
        .checked_add(len)
        .filter(|&e| e <= buf.len() as u64)
    {
        Some(end) => Ok((op, body, end as usize)),
        None => Err(format!(
            "record 0x{op:02X} of {len} bytes runs past the end of the file"
        )),
    }
}

#[derive(Default)]
pub(super) struct Chan {
    pub(super) topic: String,
    pub(super) schema_id: u16,
}

/// Schema names and channels by ID.
#[derive(Default)]
pub(super) struct Defs {
    pub(super) schemas: HashMap<u16, String>,
    pub(super) channels: HashMap<u16, Chan>,
}

impl Defs {
    /// Takes a Schema or Channel record; `keep` keeps a definition already known.
    pub(super) fn take(&mut self, rec: Record<'_>, keep: bool) {
        match rec {
            Record::Schema { header, .. } if !(keep && self.schemas.contains_key(&header.id)) => {
                self.schemas.insert(header.id, header.name);
            }
            Record::Channel(c) if !(keep && self.channels.contains_key(&c.id)) => {
                let chan = Chan {
                    topic: c.topic,
                    schema_id: c.schema_id,
                };
                self.channels.insert(c.id, chan);
            }
            _ => {}
        }
    }
}

/// What the summary section says, when it can be trusted.
#[derive(Default)]
pub(super) struct Summary {
    pub(super) defs: Defs,
    /// Chunk start → record length (opcode and length field included).
    pub(super) chunks: BTreeMap<u64, u64>,
    /// Every record start the indexes know (chunks, attachments, metadata).
    pub(super) starts: BTreeSet<u64>,
}

/// The footer's place and its summary start, if the file ends in a footer and the magic.
pub(super) fn footer(buf: &[u8]) -> Option<(usize, u64, u32)> {
    const FOOTER: usize = 1 + 8 + 20;
    let n = buf.len();
    if n < MAGIC.len() * 2 + FOOTER || &buf[n - 8..] != MAGIC {
        return None;
    }
    let at = n - 8 - FOOTER;
    if buf[at] != op::FOOTER || le_u64(buf, at + 1) != Some(20) {
        return None;
    }
    Some((at, le_u64(buf, at + 9)?, le_u32(buf, at + 25)?))
}

/// Reads the summary section; damage to it goes to `late` (reported after the data section).
pub(super) fn read_summary(buf: &[u8], late: &mut Damages) -> Option<Summary> {
    let (at, start, crc) = footer(buf)?;
    if start == 0 {
        return None;
    }
    let Some(start) = usize::try_from(start).ok().filter(|&s| s >= 8 && s <= at) else {
        late.push(
            format!("footer at byte {at}"),
            format!("its summary offset {start} is outside the file; the summary is not used"),
        );
        return None;
    };
    if crc != 0 && crc32fast::hash(&buf[start..at + 25]) != crc {
        late.push(
            format!("summary at byte {start}"),
            "summary CRC mismatch (corrupt, or not this recording's); the summary is not used",
        );
        return None;
    }
    let mut s = Summary::default();
    let section = &buf[..at];
    let mut pos = start;
    while pos < at {
        let Ok((op, body, end)) = record_at(section, pos) else {
            break;
        };
        match super::layout::parse(op, &section[body..end]) {
            Ok(rec @ (Record::Schema { .. } | Record::Channel(_))) => s.defs.take(rec, false),
            Ok(Record::ChunkIndex(ix)) => {
                s.chunks.insert(ix.chunk_start_offset, ix.chunk_length);
                s.starts.insert(ix.chunk_start_offset);
            }
            Ok(Record::AttachmentIndex(ix)) => {
                s.starts.insert(ix.offset);
            }
            Ok(Record::MetadataIndex(ix)) => {
                s.starts.insert(ix.offset);
            }
            _ => {}
        }
        pos = end;
    }
    Some(s)
}

/// The (name, media type) of an attachment whose body does not parse as it is (a CRC
/// mismatch), if its header still reads.
pub(super) fn attachment_header(body: &[u8]) -> Option<(String, String)> {
    let mut copy = body.to_vec();
    let n = copy.len().checked_sub(4)?;
    copy[n..].fill(0);
    match attachment(&copy) {
        Ok(Record::Attachment { header, .. }) => Some((header.name, header.media_type)),
        _ => None,
    }
}

/// Parses an attachment body, after checking that it has room for its CRC (the crate's
/// parser slices without checking).
pub(super) fn attachment(body: &[u8]) -> Result<Record<'_>, String> {
    let name = le_u32(body, 16).ok_or("attachment header is cut short")? as usize;
    let media = le_u32(body, 20 + name).ok_or("attachment header is cut short")? as usize;
    let header_len = 24usize
        .checked_add(name)
        .and_then(|h| h.checked_add(media))
        .and_then(|h| h.checked_add(8 + 4))
        .ok_or("attachment header is cut short")?;
    if body.len() < header_len {
        return Err("attachment is cut short".into());
    }
    super::layout::parse(op::ATTACHMENT, body).map_err(|e| e.to_string())
}

/// Why a chunk's bytes could not be had at all.
#[derive(Debug, thiserror::Error)]
pub(super) enum ChunkError {
    #[error("{0}")]
    Parse(super::layout::ParseError),
    #[error("chunk claims {0} bytes uncompressed, more than the {MAX_CHUNK_BYTES} read")]
    TooLarge(u64),
    #[error("{compression} chunk does not decompress: {source}")]
    Decompress {
        compression: &'static str,
        source: std::io::Error,
    },
    #[error("chunk compression {0} is not supported")]
    Compression(String),
}

/// A chunk's records, decompressed, and what is suspect about them.
pub(super) struct Plain<'a> {
    pub(super) bytes: Cow<'a, [u8]>,
    pub(super) suspect: Option<String>,
}

/// Decompresses a chunk body once, within its declared size.
pub(super) fn decompress(body: &[u8]) -> Result<Plain<'_>, ChunkError> {
    let Record::Chunk { header, data } =
        super::layout::parse(op::CHUNK, body).map_err(ChunkError::Parse)?
    else {
        return Err(ChunkError::Compression("?".into()));
    };
    let size = header.uncompressed_size;
    if size > MAX_CHUNK_BYTES {
        return Err(ChunkError::TooLarge(size));
    }
    let failed = |compression| {
        move |source| ChunkError::Decompress {
            compression,
            source,
        }
    };
    let bytes: Cow<'_, [u8]> = match header.compression.as_str() {
        "" => data,
        "zstd" => Cow::Owned(zstd::bulk::decompress(&data, size as usize).map_err(failed("zstd"))?),
        "lz4" => {
            let mut out = Vec::new();
            let dec = lz4::Decoder::new(&data[..]).map_err(failed("lz4"))?;
            std::io::Read::read_to_end(&mut std::io::Read::take(dec, size + 1), &mut out)
                .map_err(failed("lz4"))?;
            Cow::Owned(out)
        }
        other => return Err(ChunkError::Compression(shown(other))),
    };
    let suspect = if bytes.len() as u64 != size {
        Some(format!(
            "chunk holds {} bytes, not the {size} it declares",
            bytes.len()
        ))
    } else if header.uncompressed_crc != 0 && crc32fast::hash(&bytes) != header.uncompressed_crc {
        Some("chunk CRC mismatch (corrupt data)".to_string())
    } else {
        None
    };
    Ok(Plain { bytes, suspect })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::error::Error as _;

    fn chunk(compression: &[u8], uncompressed: u64, data: &[u8]) -> Vec<u8> {
        let mut b = vec![0u8; 16];
        b.extend_from_slice(&uncompressed.to_le_bytes());
        b.extend_from_slice(&0u32.to_le_bytes());
        b.extend_from_slice(&(compression.len() as u32).to_le_bytes());
        b.extend_from_slice(compression);
        b.extend_from_slice(&(data.len() as u64).to_le_bytes());
        b.extend_from_slice(data);
        b
    }

    #[test]
    fn chunk_errors_say_what_is_wrong_and_keep_the_io_cause() {
        assert!(decompress(&[0; 10]).is_err());
        let e = decompress(&chunk(b"zstd", 4, b"not zstd"))
            .err()
            .expect("not zstd");
        assert!(
            e.to_string()
                .starts_with("zstd chunk does not decompress: "),
            "{e}"
        );
        assert!(
            e.source()
                .is_some_and(|s| s.downcast_ref::<std::io::Error>().is_some()),
            "{e:?}"
        );
        let e = decompress(&chunk(b"brotli", 0, b""))
            .err()
            .expect("unknown");
        assert_eq!(
            e.to_string(),
            "chunk compression \"brotli\" is not supported"
        );
        let e = decompress(&chunk(b"zstd", MAX_CHUNK_BYTES + 1, b""))
            .err()
            .expect("too large");
        assert!(
            e.to_string().starts_with("chunk claims 536870913 bytes"),
            "{e}"
        );
        let short = chunk(b"", 3, b"ab");
        let p = decompress(&short).expect("plain");
        assert_eq!(
            p.suspect.as_deref(),
            Some("chunk holds 2 bytes, not the 3 it declares")
        );
        assert!(
            decompress(&chunk(b"", 0, b""))
                .expect("empty")
                .suspect
                .is_none()
        );
    }

    #[test]
    fn an_attachment_without_room_for_its_crc_is_refused_not_sliced() {
        let mut body = vec![0u8; 16];
        body.extend_from_slice(&1u32.to_le_bytes());
        body.push(b'a');
        body.extend_from_slice(&0u32.to_le_bytes());
        body.extend_from_slice(&0u64.to_le_bytes());
        assert!(attachment(&body).is_err());
        body.extend_from_slice(&0u32.to_le_bytes());
        assert!(attachment(&body).is_ok());
        assert_eq!(
            attachment_header(&body),
            Some(("a".to_string(), String::new()))
        );
    }
}
