//! Reading recorded traffic from either format: candump `.log` or cangate `.mcap`.
//!
//! Both readers recover what they can: a malformed candump line, or a truncated or corrupt
//! MCAP file, ends up as a [`Damage`] entry in the [`ReadReport`] (with the line number or
//! byte offset), and every frame that could be read is still delivered. MCAP files are walked
//! by [`super::mcap_read`], which skips damaged records and chunks and checks the file's end.
//!
//! An input is refused before it is read when it is not a regular file (a directory,
//! `/dev/zero`, a FIFO), when an `.mcap` file is empty (what a full disk leaves), or when it
//! is named `.mcap` but holds neither MCAP nor candump text ([`Format::detect`]).
//!
//! **Direction.** Each frame comes with its direction when the file says: a candump line's
//! ` T`/` R` (`candump -x`), an MCAP frame's `"tx": true`. MCAP has no "received" marker of its
//! own (a frame without `tx` is received), so a log whose first frame line carries a marker is
//! converted with [`RX_MARKER_KEY`] in the MCAP's "cangate" metadata, and frames read back from
//! such a file are marked ` R` when received.
//!
//! **Bus names.** A bus name that a candump line cannot hold (empty, or with whitespace or a
//! control character, as in a foreign file's topic `/can//raw` or `/can/a b/raw`) is damage
//! naming the topic; that channel's frames are skipped.

use std::collections::HashMap;
use std::io::{BufReader, Read};
use std::path::Path;

use super::mcap_read::{self, Item, MAGIC, shown};
use super::mcap_sink::bus_of_raw_topic;
use super::raw_json::{self, Direction};
use crate::can::BusEvent;
use crate::can::candump::{CandumpDirection, CandumpError, Reader};

/// Key in an MCAP file's "cangate" metadata: "true" when the candump log it was converted
/// from marked its frames' direction (` R`/` T`), so a conversion back marks received frames.
pub const RX_MARKER_KEY: &str = "candump_direction_markers";

/// File formats of recorded traffic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Candump,
    Mcap,
}

impl Format {
    /// The format a path names by its extension (`.mcap`, else candump): for outputs.
    pub fn of_name(path: &Path) -> Format {
        match path.extension().and_then(|e| e.to_str()) {
            Some("mcap") => Format::Mcap,
            _ => Format::Candump,
        }
    }

    /// The format of an existing input file, by content: the MCAP magic, else a candump log.
    /// Refuses what is not a regular file, an empty `.mcap` file, and an `.mcap` file that
    /// is neither MCAP nor candump text.
    pub fn detect(path: &Path) -> Result<Format, InputError> {
        let (file, size) = crate::files::open_regular(path)?;
        let mut head = Vec::with_capacity(8);
        file.take(8)
            .read_to_end(&mut head)
            .map_err(|source| crate::files::ReadError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        if head.starts_with(MAGIC) || (!head.is_empty() && MAGIC.starts_with(&head)) {
            return Ok(Format::Mcap);
        }
        if Format::of_name(path) == Format::Candump {
            return Ok(Format::Candump);
        }
        if size == 0 {
            return Err(InputError::Empty {
                path: path.display().to_string(),
            });
        }
        // A candump log named .mcap: its lines start with the timestamp.
        match head.iter().find(|b| !b.is_ascii_whitespace()) {
            Some(b'(') => Ok(Format::Candump),
            _ => Err(InputError::NotMcap {
                path: path.display().to_string(),
                what: "it does not start with the MCAP magic, and it is not a candump log".into(),
            }),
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

/// Why an input was not read at all.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    /// Missing, unreadable, or not a regular file.
    #[error(transparent)]
    File(#[from] crate::files::ReadError),
    /// An empty `.mcap` file.
    #[error(
        "{path}: the file is empty (0 bytes), not an MCAP recording (a write cut short, as by \
         a full disk, leaves such a file)"
    )]
    Empty { path: String },
    #[error("{path}: not an MCAP file: {what}")]
    NotMcap { path: String, what: String },
}

impl InputError {
    /// Whether the input is a damaged recording (exit 1), rather than the wrong file (exit 2).
    pub fn is_damage(&self) -> bool {
        matches!(self, InputError::Empty { .. })
    }
}

/// Errors that stop a read: before it starts, or the caller's own error `E` (which stays the
/// [`source`](std::error::Error::source), so a full disk behind it is still visible).
#[derive(Debug, thiserror::Error)]
pub enum ReadError<E = std::convert::Infallible> {
    #[error(transparent)]
    Input(#[from] InputError),
    #[error("{path}: stopped by the caller: {source}")]
    Stopped { path: String, source: E },
}

/// One frame as read.
#[derive(Debug, Clone, Copy)]
pub struct FrameRead<'a> {
    pub bus: &'a str,
    pub event: &'a BusEvent,
    pub log_time_ns: u64,
    /// The direction, when the file marks it.
    pub direction: Option<CandumpDirection>,
}

/// Reads an MCAP file into memory, refusing what is not a regular file.
pub fn read_file(path: &Path) -> Result<Vec<u8>, InputError> {
    let (mut file, size) = crate::files::open_regular(path)?;
    let mut buf = Vec::with_capacity(usize::try_from(size).unwrap_or(0));
    file.read_to_end(&mut buf)
        .map_err(|source| crate::files::ReadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    Ok(buf)
}

/// Calls `f(bus, event, log_time_ns)` for every frame in the file, in file order.
/// `f` returning `Err` stops the read.
pub fn read_frames<E>(
    path: &Path,
    f: impl FnMut(&str, &BusEvent, u64) -> Result<(), E>,
) -> Result<ReadReport, ReadError<E>> {
    read_frames_with_progress(path, f, &mut |_, _| {})
}

/// As [`read_frames`], calling `progress(done, total)` now and then (bytes of the file).
pub fn read_frames_with_progress<E>(
    path: &Path,
    mut f: impl FnMut(&str, &BusEvent, u64) -> Result<(), E>,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<ReadReport, ReadError<E>> {
    read_records(path, &mut |r| f(r.bus, r.event, r.log_time_ns), progress)
}

/// As [`read_frames_with_progress`], with each frame's direction.
pub fn read_records<E>(
    path: &Path,
    f: &mut dyn FnMut(&FrameRead<'_>) -> Result<(), E>,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<ReadReport, ReadError<E>> {
    let p = path.display().to_string();
    match Format::detect(path)? {
        Format::Candump => {
            let (file, total) = crate::files::open_regular(path).map_err(InputError::from)?;
            read_candump_records(
                BufReader::with_capacity(1 << 16, file),
                &p,
                f,
                total,
                progress,
            )
        }
        Format::Mcap => read_mcap_records(&read_file(path)?, &p, f, progress),
    }
}

/// Whether the first frame line of a candump log marks its direction (` R`/` T`), as
/// `candump -x` marks every line.
pub fn candump_marks_direction(path: &Path) -> bool {
    let Ok((file, _)) = crate::files::open_regular(path) else {
        return false;
    };
    let mut reader = Reader::new(BufReader::new(file.take(1 << 16)));
    loop {
        match reader.next_record() {
            Ok(Some(rec)) => return rec.direction.is_some(),
            Ok(None) | Err(CandumpError::Io(_)) => return false,
            Err(_) => {}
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
    read_candump_records(
        input,
        path,
        &mut |r| f(r.bus, r.event, r.log_time_ns),
        total_bytes,
        progress,
    )
}

/// The text of a line's error without its "line N: " (the location says it).
fn line_error(e: &CandumpError, line: usize) -> String {
    if let CandumpError::Line { kind, .. } = e {
        return kind.to_string();
    }
    let text = e.to_string();
    match text.strip_prefix(&format!("line {line}: ")) {
        Some(rest) => rest.to_string(),
        None => text,
    }
}

fn read_candump_records<E>(
    input: impl std::io::BufRead,
    path: &str,
    f: &mut dyn FnMut(&FrameRead<'_>) -> Result<(), E>,
    total_bytes: u64,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<ReadReport, ReadError<E>> {
    let mut report = ReadReport::default();
    let mut reader = Reader::new(input);
    loop {
        match reader.next_record() {
            Ok(Some(rec)) => {
                let read = FrameRead {
                    bus: rec.iface,
                    event: &rec.event,
                    log_time_ns: rec.timestamp.as_ns(),
                    direction: rec.direction,
                };
                f(&read).map_err(|source| ReadError::Stopped {
                    path: path.to_string(),
                    source,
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
                report.damaged(format!("line {line}"), line_error(&e, line));
            }
        }
    }
    Ok(report)
}

/// Reads the raw-frame channels of an MCAP file held in memory, recovering every record that
/// damage leaves readable.
pub fn read_mcap<E>(
    buf: &[u8],
    path: &str,
    f: &mut impl FnMut(&str, &BusEvent, u64) -> Result<(), E>,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<ReadReport, ReadError<E>> {
    read_mcap_records(
        buf,
        path,
        &mut |r| f(r.bus, r.event, r.log_time_ns),
        progress,
    )
}

/// Why a bus name cannot be written as a candump interface, if it cannot.
fn bad_bus_name(bus: &str) -> Option<&'static str> {
    if bus.is_empty() {
        Some("is empty")
    } else if bus.chars().any(|c| c.is_whitespace() || c.is_control()) {
        Some("holds whitespace or a control character")
    } else {
        None
    }
}

/// What a channel of an MCAP file is to the frame reader.
enum RawChan {
    Bus(String),
    /// Ours, but with a bus name a log cannot hold: (topic, why), frames skipped.
    BadBus(String, &'static str, u64),
    Other,
}

fn raw_chan(topic: &str, schema: &str) -> RawChan {
    if schema != raw_json::SCHEMA_NAME {
        return RawChan::Other;
    }
    match bus_of_raw_topic(topic) {
        Some(bus) => match bad_bus_name(bus) {
            None => RawChan::Bus(bus.to_string()),
            Some(why) => RawChan::BadBus(topic.to_string(), why, 0),
        },
        None => RawChan::Other,
    }
}

/// The frame reader's view of an MCAP file's channels, as it goes.
#[derive(Default)]
struct RawChans {
    chans: HashMap<u16, RawChan>,
    /// The file notes that its log marked directions ([`RX_MARKER_KEY`]).
    rx_marker: bool,
}

impl RawChans {
    /// Hands the frame of one message to `f`; `Err` is `f`'s.
    fn take<E>(
        &mut self,
        item: Item<'_>,
        report: &mut ReadReport,
        f: &mut dyn FnMut(&FrameRead<'_>) -> Result<(), E>,
    ) -> Result<(), E> {
        let (topic, schema, header, data) = match item {
            Item::Message {
                topic,
                schema,
                header,
                data,
            } => (topic, schema, header, data),
            Item::Metadata { name, entries } => {
                self.rx_marker |=
                    name == "cangate" && entries.get(RX_MARKER_KEY).is_some_and(|v| v == "true");
                return Ok(());
            }
            Item::Attachment { .. } => return Ok(()),
        };
        let chan = self
            .chans
            .entry(header.channel_id)
            .or_insert_with(|| raw_chan(topic, schema));
        let bus = match chan {
            RawChan::Bus(b) => b,
            RawChan::BadBus(_, _, n) => {
                *n += 1;
                return Ok(());
            }
            RawChan::Other => {
                report.other_messages += 1;
                return Ok(());
            }
        };
        match raw_json::decode_dir(data) {
            Ok((event, dir)) => {
                let direction = match dir {
                    Direction::Tx => Some(CandumpDirection::Tx),
                    _ if self.rx_marker => Some(CandumpDirection::Rx),
                    _ => None,
                };
                f(&FrameRead {
                    bus,
                    event: &event,
                    log_time_ns: header.log_time,
                    direction,
                })?;
                report.frames += 1;
            }
            Err(e) => report.damaged(
                format!("{} message {}", bus, header.sequence),
                e.to_string(),
            ),
        }
        Ok(())
    }

    /// Reports the channels whose bus name a log cannot hold.
    fn report_bad_buses(&self, report: &mut ReadReport) {
        let mut ids: Vec<_> = self.chans.iter().collect();
        ids.sort_by_key(|(id, _)| **id);
        for (id, chan) in ids {
            if let RawChan::BadBus(topic, why, n) = chan {
                report.damaged(
                    format!("channel {id}"),
                    format!(
                        "topic {} names a bus that {why}, which a candump log cannot hold; its \
                         {n} frames are skipped",
                        shown(topic)
                    ),
                );
            }
        }
    }
}

/// As [`read_mcap`], with each frame's direction.
pub fn read_mcap_records<E>(
    buf: &[u8],
    path: &str,
    f: &mut dyn FnMut(&FrameRead<'_>) -> Result<(), E>,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<ReadReport, ReadError<E>> {
    check_magic(buf, path)?;
    let mut report = ReadReport::default();
    if buf.len() < MAGIC.len() {
        report.damaged(
            format!("byte {}", buf.len()),
            "the file ends inside the MCAP magic: it was cut short".into(),
        );
        return Ok(report);
    }
    let mut chans = RawChans::default();
    let walked = mcap_read::walk(buf, &mut |item| chans.take(item, &mut report, f), progress)
        .map_err(|source| ReadError::Stopped {
            path: path.to_string(),
            source,
        })?;
    for d in walked.damage.list.iter().cloned() {
        report.damaged(d.location, d.what);
    }
    report.damage_count += walked.damage.count - walked.damage.list.len() as u64;
    chans.report_bad_buses(&mut report);
    if report.frames == 0 && !chans.chans.is_empty() && report.damage_count == 0 {
        report.damaged(
            "file".into(),
            "no cangate.CanFrame channels (/can/<bus>/raw) in this MCAP file".into(),
        );
    }
    Ok(report)
}

/// Refuses a buffer that is empty or does not start with the MCAP magic (a buffer that is
/// only a start of the magic is a cut file).
fn check_magic<E>(buf: &[u8], path: &str) -> Result<(), ReadError<E>> {
    if buf.is_empty() {
        return Err(InputError::Empty {
            path: path.to_string(),
        }
        .into());
    }
    if !buf.starts_with(MAGIC) && !MAGIC.starts_with(buf) {
        return Err(InputError::NotMcap {
            path: path.to_string(),
            what: "the file does not start with the MCAP magic".into(),
        }
        .into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::error::Error as _;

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
