//! Reading recorded traffic from either format: candump `.log` or cangate `.mcap`.
//!
//! Both readers recover what they can: a malformed candump line, or a truncated or corrupt
//! MCAP file, ends up as a [`Damage`] entry in the [`ReadReport`] (with the line number or
//! byte offset), and every frame that could be read is still delivered.

use std::io::BufReader;
use std::path::Path;

use super::mcap_sink::bus_of_raw_topic;
use super::raw_json;
use crate::can::BusEvent;
use crate::can::candump::{CandumpError, Reader};

/// File formats of recorded traffic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Candump,
    Mcap,
}

const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

impl Format {
    /// The format of `path`: by content for existing files (MCAP magic), else by extension.
    pub fn of(path: &Path) -> Format {
        if let Ok(mut f) = std::fs::File::open(path) {
            let mut head = [0u8; 8];
            if std::io::Read::read_exact(&mut f, &mut head).is_ok() && head == MCAP_MAGIC {
                return Format::Mcap;
            }
            return Format::Candump;
        }
        match path.extension().and_then(|e| e.to_str()) {
            Some("mcap") => Format::Mcap,
            _ => Format::Candump,
        }
    }
}

/// Something that was wrong with the input, and where.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Damage {
    /// "line 12" or "byte 4096".
    pub location: String,
    pub what: String,
}

impl std::fmt::Display for Damage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.location, self.what)
    }
}

/// What a read delivered and what it had to skip.
#[derive(Debug, Default, Clone)]
pub struct ReadReport {
    pub frames: u64,
    /// Messages on other channels of an MCAP file (decoded signals, state, foreign topics).
    pub other_messages: u64,
    /// Problems, in file order; reading went on past each of them when it could.
    pub damage: Vec<Damage>,
    /// Damage entries beyond the first 100 are only counted.
    pub damage_count: u64,
}

impl ReadReport {
    fn damaged(&mut self, location: String, what: String) {
        self.damage_count += 1;
        if self.damage.len() < 100 {
            self.damage.push(Damage { location, what });
        }
    }
}

/// Errors that stop a read: before it starts, or the caller's own error `E` (which stays the
/// [`source`](std::error::Error::source), so a full disk behind it is still visible).
#[derive(Debug, thiserror::Error)]
pub enum ReadError<E = std::convert::Infallible> {
    #[error("{path}: {source}")]
    Open {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not an MCAP file: {what}")]
    NotMcap { path: String, what: String },
    #[error("{path}: stopped by the caller: {source}")]
    Stopped { path: String, source: E },
}

/// Calls `f(bus, event, log_time_ns)` for every frame in the file, in file order.
/// `f` returning `Err` stops the read.
pub fn read_frames<E>(
    path: &Path,
    f: impl FnMut(&str, &BusEvent, u64) -> Result<(), E>,
) -> Result<ReadReport, ReadError<E>> {
    read_frames_with_progress(path, f, &mut |_, _| {})
}

/// As [`read_frames`], calling `progress(done, total)` now and then (bytes of a candump log,
/// messages of an MCAP file; `total` is 0 when unknown).
pub fn read_frames_with_progress<E>(
    path: &Path,
    mut f: impl FnMut(&str, &BusEvent, u64) -> Result<(), E>,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<ReadReport, ReadError<E>> {
    let p = path.display().to_string();
    let open_err = |source| ReadError::Open {
        path: p.clone(),
        source,
    };
    match Format::of(path) {
        Format::Candump => {
            let file = std::fs::File::open(path).map_err(open_err)?;
            let total = file.metadata().map_or(0, |m| m.len());
            read_candump(
                BufReader::with_capacity(1 << 16, file),
                &p,
                &mut f,
                total,
                progress,
            )
        }
        Format::Mcap => {
            let buf = std::fs::read(path).map_err(open_err)?;
            read_mcap(&buf, &p, &mut f, progress)
        }
    }
}

/// Reads a candump log, skipping (and reporting) malformed lines.
pub fn read_candump<E>(
    input: impl std::io::BufRead,
    path: &str,
    f: &mut impl FnMut(&str, &BusEvent, u64) -> Result<(), E>,
    total_bytes: u64,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<ReadReport, ReadError<E>> {
    let mut report = ReadReport::default();
    let mut reader = Reader::new(input);
    loop {
        match reader.next_record() {
            Ok(Some(rec)) => {
                f(rec.iface, &rec.event, rec.timestamp.as_ns()).map_err(|source| {
                    ReadError::Stopped {
                        path: path.to_string(),
                        source,
                    }
                })?;
                report.frames += 1;
                if report.frames % 4096 == 0 {
                    progress(reader.bytes_read(), total_bytes);
                }
            }
            Ok(None) => {
                progress(reader.bytes_read(), total_bytes);
                break;
            }
            Err(CandumpError::Io(e)) => {
                report.damaged(
                    format!("line {}", reader.line_number() + 1),
                    format!("read error: {e}"),
                );
                break;
            }
            Err(e) => {
                let line = e.line().unwrap_or(0);
                let what = match e {
                    CandumpError::Line { kind, .. } => kind.to_string(),
                    other => other.to_string(),
                };
                report.damaged(format!("line {line}"), what);
            }
        }
    }
    Ok(report)
}

/// Reads the raw-frame channels of an MCAP file held in memory, recovering every complete
/// record before any damage.
pub fn read_mcap<E>(
    buf: &[u8],
    path: &str,
    f: &mut impl FnMut(&str, &BusEvent, u64) -> Result<(), E>,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<ReadReport, ReadError<E>> {
    check_magic::<E>(buf, path)?;
    let mut report = ReadReport::default();
    let (clean, damage) = prescan(buf);
    let cut = !damage.is_empty();
    for d in damage {
        report.damaged(d.location, d.what);
    }
    let buf: &[u8] = &clean;
    let mut stream = mcap::read::RawMessageStream::new_with_options(
        buf,
        mcap::read::Options::IgnoreEndMagic.into(),
    )
    .map_err(|e| ReadError::NotMcap {
        path: path.to_string(),
        what: e.to_string(),
    })?;
    let total = 0;
    let mut raw_channels: Vec<Option<Option<String>>> = Vec::new();
    let mut saw_any_channel = false;
    loop {
        let msg = match stream.next() {
            None => break,
            Some(Ok(m)) => m,
            // Past a cut the prescan already said where and why the data ends.
            Some(Err(_)) if cut => break,
            Some(Err(e)) => {
                report.damaged(
                    format!("after message {}", report.frames + report.other_messages),
                    format!("{e}; the rest of the file is unreadable"),
                );
                break;
            }
        };
        let seen = report.frames + report.other_messages;
        if seen % 4096 == 0 {
            progress(seen, total);
        }
        let cid = usize::from(msg.header.channel_id);
        if raw_channels.len() <= cid {
            raw_channels.resize(cid + 1, None);
        }
        if raw_channels[cid].is_none() {
            saw_any_channel = true;
            raw_channels[cid] = Some(raw_channel_bus(&stream, msg.header.channel_id));
        }
        let Some(Some(bus)) = &raw_channels[cid] else {
            report.other_messages += 1;
            continue;
        };
        match raw_json::decode(&msg.data) {
            Ok(ev) => {
                f(bus, &ev, msg.header.log_time).map_err(|source| ReadError::Stopped {
                    path: path.to_string(),
                    source,
                })?;
                report.frames += 1;
            }
            Err(e) => report.damaged(
                format!("{} message {}", bus, msg.header.sequence),
                e.to_string(),
            ),
        }
    }
    progress(report.frames + report.other_messages, total);
    if report.frames == 0 && saw_any_channel && report.damage.is_empty() {
        report.damaged(
            "file".into(),
            "no cangate.CanFrame channels (/can/<bus>/raw) in this MCAP file".into(),
        );
    }
    Ok(report)
}

/// Refuses a buffer that does not start with the MCAP magic.
fn check_magic<E>(buf: &[u8], path: &str) -> Result<(), ReadError<E>> {
    if buf.len() < MCAP_MAGIC.len() || &buf[..MCAP_MAGIC.len()] != MCAP_MAGIC {
        return Err(ReadError::NotMcap {
            path: path.to_string(),
            what: "the file does not start with the MCAP magic".into(),
        });
    }
    Ok(())
}

/// The bus of a channel when it is one of ours (a `cangate.CanFrame` channel on
/// `/can/<bus>/raw`), else `None`.
fn raw_channel_bus(stream: &mcap::read::RawMessageStream<'_>, channel_id: u16) -> Option<String> {
    stream.get_channel(channel_id).and_then(|ch| {
        let ours = ch
            .schema
            .as_ref()
            .is_some_and(|s| s.name == raw_json::SCHEMA_NAME);
        if ours {
            bus_of_raw_topic(&ch.topic).map(str::to_string)
        } else {
            None
        }
    })
}

/// Largest uncompressed chunk we let the MCAP reader allocate for.
const MAX_CHUNK_BYTES: u64 = 512 << 20;

fn le_u64(buf: &[u8], at: usize) -> Option<u64> {
    let b: [u8; 8] = buf.get(at..at.checked_add(8)?)?.try_into().ok()?;
    Some(u64::from_le_bytes(b))
}

fn le_u32(buf: &[u8], at: usize) -> Option<u32> {
    let b: [u8; 4] = buf.get(at..at.checked_add(4)?)?.try_into().ok()?;
    Some(u32::from_le_bytes(b))
}

/// What is wrong with a chunk record.
#[derive(Debug, thiserror::Error)]
enum ChunkError {
    #[error("chunk header is cut short")]
    HeaderShort,
    #[error("chunk claims {0} bytes uncompressed")]
    TooLarge(u64),
    #[error("chunk records run past the chunk")]
    RecordsPastChunk,
    #[error("{compression} chunk does not decompress: {source}")]
    Decompress {
        compression: &'static str,
        source: std::io::Error,
    },
    #[error("chunk compression '{0}' is not supported")]
    Compression(String),
    #[error("chunk holds {holds} bytes, not the {declared} it declares")]
    Size { holds: usize, declared: u64 },
    #[error("chunk CRC mismatch (corrupt data)")]
    Crc,
    #[error("a record header inside the chunk is cut short")]
    RecordHeaderShort,
    #[error("a record inside the chunk claims {0} bytes, past the chunk's end")]
    RecordTooLong(u64),
}

/// Checks one chunk record body: decompresses it within its declared size, verifies its CRC
/// and that every record inside fits. Returns what is wrong, if anything.
fn check_chunk(body: &[u8]) -> Option<ChunkError> {
    check_chunk_body(body).err()
}

fn check_chunk_body(body: &[u8]) -> Result<(), ChunkError> {
    const SHORT: ChunkError = ChunkError::HeaderShort;
    let uncompressed = le_u64(body, 16).ok_or(SHORT)?;
    if uncompressed > MAX_CHUNK_BYTES {
        return Err(ChunkError::TooLarge(uncompressed));
    }
    let crc = le_u32(body, 24).ok_or(SHORT)?;
    let clen = le_u32(body, 28).ok_or(SHORT)? as usize;
    let name = body.get(32..32usize.saturating_add(clen)).ok_or(SHORT)?;
    let rlen_at = 32 + clen;
    let rlen = le_u64(body, rlen_at).ok_or(SHORT)?;
    let data_end = (rlen_at as u64 + 8).checked_add(rlen).ok_or(SHORT)?;
    let data = body
        .get(rlen_at + 8..usize::try_from(data_end).map_err(|_| SHORT)?)
        .ok_or(ChunkError::RecordsPastChunk)?;
    let decompress = |compression| {
        move |source| ChunkError::Decompress {
            compression,
            source,
        }
    };
    let plain: std::borrow::Cow<'_, [u8]> = match name {
        b"" => std::borrow::Cow::Borrowed(data),
        b"zstd" => std::borrow::Cow::Owned(
            zstd::bulk::decompress(data, uncompressed as usize).map_err(decompress("zstd"))?,
        ),
        b"lz4" => {
            let mut out = Vec::new();
            let dec = lz4::Decoder::new(data).map_err(decompress("lz4"))?;
            std::io::Read::read_to_end(&mut std::io::Read::take(dec, uncompressed + 1), &mut out)
                .map_err(decompress("lz4"))?;
            std::borrow::Cow::Owned(out)
        }
        other => {
            return Err(ChunkError::Compression(
                String::from_utf8_lossy(other).into_owned(),
            ));
        }
    };
    if plain.len() as u64 != uncompressed {
        return Err(ChunkError::Size {
            holds: plain.len(),
            declared: uncompressed,
        });
    }
    if crc != 0 && crc32fast::hash(&plain) != crc {
        return Err(ChunkError::Crc);
    }
    let mut pos = 0usize;
    while pos < plain.len() {
        let len = le_u64(&plain, pos + 1).ok_or(ChunkError::RecordHeaderShort)?;
        let end = (pos as u64 + 9).saturating_add(len);
        if end > plain.len() as u64 {
            return Err(ChunkError::RecordTooLong(len));
        }
        pos = end as usize;
    }
    Ok(())
}

/// Walks the top-level records of an MCAP file and returns the part that is safe to hand to
/// the MCAP reader, and what was wrong. A record running past the end of the file ends the
/// data (a truncated file); a damaged chunk (bad size, bad CRC, records that do not fit) is
/// left out and reading goes on with the next one. The MCAP reader itself trusts sizes inside
/// chunks and would try to allocate them, so this check comes first.
pub fn prescan(buf: &[u8]) -> (std::borrow::Cow<'_, [u8]>, Vec<Damage>) {
    let mut damage = Vec::new();
    let mut kept: Option<Vec<u8>> = None;
    let mut pos = MCAP_MAGIC.len();
    let mut copied_to = 0;
    let cut = |kept: &mut Option<Vec<u8>>, from: usize, to: usize, copied_to: &mut usize| {
        let k = kept.get_or_insert_with(|| Vec::with_capacity(buf.len()));
        k.extend_from_slice(&buf[*copied_to..from]);
        *copied_to = to;
    };
    while pos < buf.len() {
        let op = buf[pos];
        let Some(len) = le_u64(buf, pos + 1) else {
            damage.push(Damage {
                location: format!("byte {pos}"),
                what: "the file ends inside a record header (truncated)".into(),
            });
            cut(&mut kept, pos, buf.len(), &mut copied_to);
            break;
        };
        let body = pos + 9;
        let Some(end) = (body as u64)
            .checked_add(len)
            .filter(|&e| e <= buf.len() as u64)
        else {
            damage.push(Damage {
                location: format!("byte {pos}"),
                what: format!(
                    "record 0x{op:02X} of {len} bytes runs past the end of the file (truncated)"
                ),
            });
            cut(&mut kept, pos, buf.len(), &mut copied_to);
            break;
        };
        let end = end as usize;
        if op == 0x06
            && let Some(what) = check_chunk(&buf[body..end])
        {
            damage.push(Damage {
                location: format!("chunk at byte {pos}"),
                what: format!("{what}; its messages are lost"),
            });
            cut(&mut kept, pos, end, &mut copied_to);
        }
        if op == 0x02 {
            break;
        }
        pos = end;
    }
    match kept {
        None => (std::borrow::Cow::Borrowed(buf), damage),
        Some(mut k) => {
            k.extend_from_slice(&buf[copied_to..]);
            (std::borrow::Cow::Owned(k), damage)
        }
    }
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
        let e = check_chunk_body(&[0; 10]).expect_err("short");
        assert_eq!(e.to_string(), "chunk header is cut short");
        let e = check_chunk_body(&chunk(b"zstd", 4, b"not zstd")).expect_err("not zstd");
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
        let e = check_chunk_body(&chunk(b"brotli", 0, b"")).expect_err("unknown");
        assert_eq!(e.to_string(), "chunk compression 'brotli' is not supported");
        let e = check_chunk_body(&chunk(b"", 3, b"ab")).expect_err("size");
        assert_eq!(e.to_string(), "chunk holds 2 bytes, not the 3 it declares");
        assert!(check_chunk_body(&chunk(b"", 0, b"")).is_ok());
    }

    #[test]
    fn the_callers_error_stops_the_read_as_the_source() {
        let log = b"(1.000000) can0 123#00\n(2.000000) can0 124#01\n";
        let mut seen = 0;
        let e = read_candump(
            &log[..],
            "in.log",
            &mut |_, _, _| {
                seen += 1;
                Err(std::io::Error::from(std::io::ErrorKind::StorageFull))
            },
            0,
            &mut |_, _| {},
        )
        .expect_err("stopped");
        assert_eq!(seen, 1);
        assert!(
            e.to_string().starts_with("in.log: stopped by the caller: "),
            "{e}"
        );
        let io = e
            .source()
            .and_then(|s| s.downcast_ref::<std::io::Error>())
            .expect("the caller's io error is the source");
        assert_eq!(io.kind(), std::io::ErrorKind::StorageFull);
    }
}
