//! Reading an MCAP file record by record, recovering from damage as far as the file allows.
//!
//! Every reader of recordings (convert, replay, resim) walks the file through [`walk`], which
//! hands it the messages (with their topic and schema name), attachments and metadata in file
//! order, and returns what was wrong. The records are parsed by the `mcap` crate
//! ([`mcap::read::parse_record`]); the walk itself is here, so that damage is skipped record by
//! record instead of ending the read:
//!
//! - **The summary first.** When the footer, the summary offset and the summary's CRC hold,
//!   the summary's Schema and Channel records stand in for those of a lost chunk (a damaged
//!   first chunk, which holds every definition, does not lose the chunks after it), and its
//!   chunk, attachment and metadata indexes say where records start: a record whose length
//!   field is damaged is skipped to the next record the index knows, and a chunk the index
//!   knows is read at the length the index gives.
//! - **Any bad record is skipped**, reported, and the walk goes on with the next one: an
//!   attachment whose CRC fails (named when its header still reads), a record that does not
//!   parse, a chunk that does not decompress.
//! - **Chunks are decompressed once** (zstd or lz4, at most [`MAX_CHUNK_BYTES`] each, the
//!   buffer dropped before the next chunk), and their records walked in the decompressed bytes.
//!   A chunk whose CRC or size does not match is reported, and its records are still read as
//!   far as they parse, as other MCAP readers do (they do not check the CRC by default); each
//!   consumer checks each message it takes. Definitions in such a chunk never replace ones
//!   already known.
//! - **The end is checked.** A file that ends without its data end record, summary or footer
//!   (cut by a crash, a kill or a full disk; a file holding only the magic), a footer without
//!   the end magic, bytes after the end magic (two recordings concatenated), and, when nothing
//!   else was found, a data section whose CRC does not match, are all damage.

use std::collections::BTreeMap;

use mcap::records::{MessageHeader, Record, op};

use super::logfile::Damage;

mod layout;
mod parts;

use parts::{Defs, Summary, attachment, attachment_header, decompress, read_summary, record_at};

/// The MCAP magic, at the start and at the end of a file.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Largest uncompressed chunk the reader allocates for.
pub const MAX_CHUNK_BYTES: u64 = 512 << 20;

/// Damage entries kept in full; more are only counted.
const MAX_DAMAGE: usize = 100;

/// What a walk hands its caller, in file order.
pub enum Item<'a> {
    /// A message, with its channel's topic and schema name ("" for none or a lost schema).
    Message {
        topic: &'a str,
        schema: &'a str,
        header: &'a MessageHeader,
        data: &'a [u8],
    },
    /// An attachment whose CRC holds.
    Attachment {
        name: &'a str,
        media_type: &'a str,
        data: &'a [u8],
    },
    /// A metadata record.
    Metadata {
        name: &'a str,
        entries: &'a BTreeMap<String, String>,
    },
}

/// Problems found, in file order: the first 100 in full, then only counted.
#[derive(Debug, Default, Clone)]
pub struct Damages {
    pub list: Vec<Damage>,
    pub count: u64,
}

impl Damages {
    pub fn push(&mut self, location: impl Into<String>, what: impl Into<String>) {
        self.count += 1;
        if self.list.len() < MAX_DAMAGE {
            self.list.push(Damage {
                location: location.into(),
                what: what.into(),
            });
        }
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }
}

/// What a walk found besides the items.
#[derive(Debug, Default)]
pub struct Walked {
    pub damage: Damages,
    /// Attachments lost to damage whose header could still be read: (name, media type).
    pub lost_attachments: Vec<(String, String)>,
    /// Messages handed over.
    pub messages: u64,
}

/// `s` for a message: at most 40 characters, escaped, with the full length when cut.
pub fn shown(s: &str) -> String {
    if s.chars().count() <= 40 {
        format!("{s:?}")
    } else {
        let head: String = s.chars().take(40).collect();
        format!("{head:?}… ({} bytes)", s.len())
    }
}

struct Walker<'b, 'v, E> {
    buf: &'b [u8],
    summary: Option<Summary>,
    defs: Defs,
    out: Walked,
    /// Messages whose channel (or its schema) is unknown, by channel ID.
    unknown: BTreeMap<u16, u64>,
    visit: &'v mut dyn FnMut(Item<'_>) -> Result<(), E>,
}

/// Walks `buf` (an MCAP file held in memory), handing each message, attachment and metadata
/// record to `visit` in file order. `visit` returning `Err` stops the walk with that error.
/// `progress(bytes done, total)` is called now and then.
pub fn walk<E>(
    buf: &[u8],
    visit: &mut dyn FnMut(Item<'_>) -> Result<(), E>,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<Walked, E> {
    let mut late = Damages::default();
    let summary = read_summary(buf, &mut late);
    let mut w = Walker {
        buf,
        summary,
        defs: Defs::default(),
        out: Walked::default(),
        unknown: BTreeMap::new(),
        visit,
    };
    if !buf.starts_with(MAGIC) {
        w.out
            .damage
            .push("byte 0", "the file does not start with the MCAP magic");
        return Ok(w.out);
    }
    w.data_section(progress)?;
    for (id, n) in std::mem::take(&mut w.unknown) {
        w.out.damage.push(
            format!("channel {id}"),
            format!("{n} messages on a channel whose definition was lost; skipped"),
        );
    }
    for d in late.list {
        w.out.damage.push(d.location, d.what);
    }
    progress(buf.len() as u64, buf.len() as u64);
    Ok(w.out)
}

/// How the data section ended.
#[derive(Default)]
struct End {
    header: bool,
    data_end: Option<usize>,
    footer_end: Option<usize>,
    cut: bool,
}

impl<E> Walker<'_, '_, E> {
    /// The first record start the summary's indexes know after `pos`.
    fn next_known(&self, pos: usize) -> Option<usize> {
        let s = self.summary.as_ref()?;
        s.starts
            .range(pos as u64 + 1..)
            .next()
            .and_then(|&p| usize::try_from(p).ok())
            .filter(|&p| p < self.buf.len())
    }

    /// The record at `pos`, trusting the summary's chunk index over a damaged length field.
    fn record(&mut self, pos: usize) -> Result<(u8, usize, usize), String> {
        let buf = self.buf;
        let indexed = self
            .summary
            .as_ref()
            .and_then(|s| s.chunks.get(&(pos as u64)).copied())
            .and_then(|len| usize::try_from(len).ok())
            .and_then(|len| pos.checked_add(len))
            .filter(|&end| end <= buf.len() && end >= pos + 9);
        let found = record_at(buf, pos);
        let agrees = matches!((indexed, &found), (Some(end), Ok((op::CHUNK, _, e))) if *e == end);
        match indexed {
            Some(end) if !agrees => {
                self.out.damage.push(
                    format!("chunk at byte {pos}"),
                    "its record header is damaged; read at the length the summary's index gives",
                );
                Ok((op::CHUNK, pos + 9, end))
            }
            _ => found,
        }
    }

    fn data_section(&mut self, progress: &mut dyn FnMut(u64, u64)) -> Result<(), E> {
        let buf = self.buf;
        let n = buf.len();
        let mut end = End::default();
        let mut in_summary = false;
        let mut pos = MAGIC.len();
        while pos < n {
            let (op, body, rec_end) = match self.record(pos) {
                Ok(r) => r,
                Err(what) => {
                    let next = self.next_known(pos);
                    let tail = match next {
                        Some(p) => format!("; skipped to the record the index puts at byte {p}"),
                        None => " (truncated)".to_string(),
                    };
                    self.out.damage.push(format!("byte {pos}"), what + &tail);
                    match next {
                        Some(p) => {
                            pos = p;
                            continue;
                        }
                        None => {
                            end.cut = true;
                            break;
                        }
                    }
                }
            };
            if let Some(next) = self.next_known(pos).filter(|&p| rec_end > p) {
                self.out.damage.push(
                    format!("byte {pos}"),
                    format!(
                        "record 0x{op:02X} runs over the record the index puts at byte {next}: \
                         its length is damaged; skipped to that record"
                    ),
                );
                pos = next;
                continue;
            }
            let body = &buf[body..rec_end];
            match op {
                op::HEADER if pos == MAGIC.len() => end.header = true,
                op::HEADER => self.out.damage.push(
                    format!("byte {pos}"),
                    "a second header record inside the data section; skipped",
                ),
                op::FOOTER => {
                    end.footer_end = Some(rec_end);
                    break;
                }
                op::DATA_END => {
                    end.data_end = Some(pos);
                    in_summary = true;
                }
                _ if in_summary => {}
                op::CHUNK => {
                    progress(pos as u64, n as u64);
                    self.chunk(pos, body)?;
                }
                op::SCHEMA | op::CHANNEL | op::MESSAGE => {
                    self.plain_record(&format!("byte {pos}"), op, body, false)?;
                }
                op::ATTACHMENT => self.attachment(pos, body)?,
                op::METADATA => match layout::parse(op, body) {
                    Ok(Record::Metadata(m)) => (self.visit)(Item::Metadata {
                        name: &m.name,
                        entries: &m.metadata,
                    })?,
                    Ok(_) => {}
                    Err(e) => self
                        .out
                        .damage
                        .push(format!("metadata at byte {pos}"), format!("{e}; skipped")),
                },
                _ => {}
            }
            pos = rec_end;
        }
        self.check_end(&end);
        Ok(())
    }

    /// Reports a missing header, data end, footer or end magic, and bytes after the end.
    fn check_end(&mut self, end: &End) {
        let buf = self.buf;
        let n = buf.len();
        let d = &mut self.out.damage;
        if !end.header {
            d.push("byte 8", "no header record after the magic");
        }
        match (end.data_end, end.footer_end) {
            (None, None) if !end.cut => d.push(
                format!("byte {n}"),
                "the file ends without its data end record, summary and footer: the recording \
                 was not finished (cut short by a crash, a kill or a full disk)",
            ),
            (None, None) => {}
            (Some(_), None) if !end.cut => d.push(
                format!("byte {n}"),
                "the file ends without its footer: the summary was cut short",
            ),
            (Some(_), None) => {}
            (None, Some(_)) => d.push("footer", "no data end record before the footer"),
            (Some(_), Some(fe)) => {
                if buf.get(fe..fe + 8) != Some(MAGIC) {
                    d.push(
                        format!("byte {fe}"),
                        "the footer is not followed by the end magic",
                    );
                } else if n > fe + 8 {
                    let also = if buf[fe + 8..].starts_with(MAGIC) {
                        " (another MCAP recording appended)"
                    } else {
                        ""
                    };
                    d.push(
                        format!("byte {}", fe + 8),
                        format!(
                            "{} bytes follow the end of the recording{also}; they are not read",
                            n - fe - 8
                        ),
                    );
                }
            }
        }
        if let Some(at) = end.data_end
            && d.is_empty()
            && let Ok((_, body, e)) = record_at(buf, at)
            && let Ok(Record::DataEnd(de)) = layout::parse(op::DATA_END, &buf[body..e])
            && de.data_section_crc != 0
            && crc32fast::hash(&buf[..at]) != de.data_section_crc
        {
            d.push(
                format!("data end at byte {at}"),
                "data section CRC mismatch: bytes outside the chunks are corrupt",
            );
        }
    }

    fn attachment(&mut self, pos: usize, body: &[u8]) -> Result<(), E> {
        match attachment(body) {
            Ok(Record::Attachment { header, data, .. }) => (self.visit)(Item::Attachment {
                name: &header.name,
                media_type: &header.media_type,
                data: &data,
            }),
            Ok(_) => Ok(()),
            Err(e) => {
                let what = match attachment_header(body) {
                    Some((name, media)) => {
                        let w = format!(
                            "attachment {} ({}): {e}; skipped",
                            shown(&name),
                            shown(&media)
                        );
                        self.out.lost_attachments.push((name, media));
                        w
                    }
                    None => format!("attachment: {e}; skipped"),
                };
                self.out
                    .damage
                    .push(format!("attachment at byte {pos}"), what);
                Ok(())
            }
        }
    }

    /// A Schema, Channel or Message record (top level or in a chunk); `suspect`: from a chunk
    /// whose CRC failed, so its definitions do not replace known ones.
    fn plain_record(
        &mut self,
        location: &str,
        op: u8,
        body: &[u8],
        suspect: bool,
    ) -> Result<(), E> {
        match layout::parse(op, body) {
            Ok(Record::Message { header, data }) => self.message(&header, &data),
            Ok(rec) => {
                self.defs.take(rec, suspect);
                Ok(())
            }
            Err(e) => {
                self.out.damage.push(
                    location.to_string(),
                    format!("record 0x{op:02X} does not parse: {e}; skipped"),
                );
                Ok(())
            }
        }
    }

    fn message(&mut self, header: &MessageHeader, data: &[u8]) -> Result<(), E> {
        let id = header.channel_id;
        let summary = self.summary.as_ref().map(|s| &s.defs);
        let chan = self
            .defs
            .channels
            .get(&id)
            .or_else(|| summary.and_then(|s| s.channels.get(&id)));
        let schema = chan.and_then(|c| match c.schema_id {
            0 => Some(""),
            sid => self
                .defs
                .schemas
                .get(&sid)
                .or_else(|| summary.and_then(|s| s.schemas.get(&sid)))
                .map(String::as_str),
        });
        let (Some(chan), Some(schema)) = (chan, schema) else {
            *self.unknown.entry(id).or_default() += 1;
            return Ok(());
        };
        self.out.messages += 1;
        (self.visit)(Item::Message {
            topic: &chan.topic,
            schema,
            header,
            data,
        })
    }

    fn chunk(&mut self, pos: usize, body: &[u8]) -> Result<(), E> {
        let location = format!("chunk at byte {pos}");
        let plain = match decompress(body) {
            Ok(p) => p,
            Err(e) => {
                self.out
                    .damage
                    .push(location, format!("{e}; its messages are lost"));
                return Ok(());
            }
        };
        let before = self.out.messages;
        let bytes: &[u8] = &plain.bytes;
        let mut at = 0;
        let mut cut = None;
        while at < bytes.len() {
            match record_at(bytes, at) {
                Ok((op, b, e)) => {
                    if matches!(op, op::SCHEMA | op::CHANNEL | op::MESSAGE) {
                        let loc = format!("{location}, record at {at}");
                        self.plain_record(&loc, op, &bytes[b..e], plain.suspect.is_some())?;
                    }
                    at = e;
                }
                Err(_) => {
                    cut = Some(at);
                    break;
                }
            }
        }
        let read = self.out.messages - before;
        let rest = match cut {
            Some(at) => format!(
                "; a record at offset {at} inside it does not fit, so the rest of the chunk is lost"
            ),
            None => String::new(),
        };
        match (&plain.suspect, cut) {
            (Some(why), _) => self.out.damage.push(
                location,
                format!("{why}; its {read} messages that could be read are kept as read{rest}"),
            ),
            (None, Some(_)) => self
                .out
                .damage
                .push(location, format!("{read} messages read{rest}")),
            (None, None) => {}
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_names_are_cut_and_escaped() {
        assert_eq!(shown("a b"), "\"a b\"");
        let long = "x".repeat(100);
        assert_eq!(shown(&long), format!("\"{}\"… (100 bytes)", "x".repeat(40)));
    }
}
