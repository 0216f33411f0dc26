//! `cangate decode`: a candump log → decoded signals, one output line per input frame, in
//! input order.
//!
//! Plain text follows `cantools decode --single-line`: the frame in candump notation, then
//! ` :: Message(Signal: value unit, ...)` (signals in DBC order; floats as Python prints them).
//! Frames the DBC does not describe get ` :: Unknown frame id 291 (0x123)`.
//!
//! `--json` writes exactly one JSON object per input frame:
//!
//! ```text
//! {"t":1700000000.123456,"bus":"can0","id":256,"ext":false,"name":"JointFeedback","signals":{"Position":-43.564,"Mode":0}}
//! ```
//!
//! - `t` is the log's timestamp with its digits as written (leading zeros of the seconds
//!   dropped, as JSON requires).
//! - Unknown IDs: `"name": null, "signals": {}`. Multiplexed messages list only the present
//!   signals. Integer values print as integers, floats in shortest round-trip form (`1.0`,
//!   `1e-7`); a NaN or infinite float prints as `null`.
//! - `--choices`: a signal whose raw value has a `VAL_` name prints the name as a string.
//! - Error frames: `"name": null, "signals": {}, "error": "<BusError text>"`; `id` is the
//!   error frame's ID as logged (with `CAN_ERR_FLAG`), `ext` is true.
//! - A frame whose length is wrong for its message: its name, `"signals": {}` and
//!   `"error": "<why>"`. Remote frames: their name, `"signals": {}` and `"remote": true`.
//!
//! Exit: [`run`] returns `Err` for a DBC that does not load (its message names file:line; the
//! binary maps it to exit 2). A log that cannot be read (a directory or a device such as
//! `/dev/zero` included: only a file, a FIFO or stdin is read) or has a malformed line is
//! reported on stderr as `LOG:LINE: what` and gives `Ok(exit::RUNTIME)`; the lines before it
//! are printed. Writing the output fails with an [`OutputError`](super::OutputError) (exit 1).
//! A closed stdout (`| head`) ends quietly with `Ok(exit::OK)`.
//!
//! Threads: a log read in blocks of at least 32 KiB (a file, or a pipe that keeps up) is
//! decoded on two threads, each taking half of every block; the output and the messages are
//! those of one pass (see [`decode_log`]). A short log, or one that arrives a few lines at a
//! time, is decoded on the calling thread alone.

use std::fs::File;
use std::io::{self, BufRead, BufReader, Read as _, Write};
use std::path::PathBuf;
use std::sync::mpsc;

use crate::can::BusEvent;
use crate::can::candump::{self, CandumpDirection, CandumpError, Reader, Record, SliceReader};
use crate::can::error::CAN_ERR_FLAG;
use crate::dbc::json::{
    JsonNames, json_signal_value, json_string, push_f64_debug, push_i64, push_u64, push_u64_padded,
};
use crate::dbc::{Database, Decoded, LoadOptions, Message, Value};

mod cache;
use crate::exit;
use cache::Cache;

/// Arguments of `cangate decode`.
#[derive(clap::Args, Debug, Clone)]
pub struct DecodeArgs {
    /// DBC file; repeat to merge several.
    #[arg(long = "dbc", value_name = "F", required = true)]
    pub dbc: Vec<PathBuf>,
    /// candump log (`candump -l` format); `-` for stdin.
    #[arg(value_name = "LOG", default_value = "-")]
    pub log: String,
    /// One JSON object per frame.
    #[arg(long)]
    pub json: bool,
    /// Show value-table names instead of numbers.
    #[arg(long)]
    pub choices: bool,
    /// Load the DBC even if it has semantic problems (they become warnings).
    #[arg(long)]
    pub lenient: bool,
}

/// Output options of [`decode_log`].
#[derive(Clone, Copy, Debug, Default)]
pub struct DecodeFormat {
    pub json: bool,
    pub choices: bool,
}

/// Runs `cangate decode` on stdin/stdout/stderr.
pub fn run(args: &DecodeArgs) -> anyhow::Result<u8> {
    let stdout = io::stdout();
    let stderr = io::stderr();
    run_to(args, &mut stdout.lock(), &mut stderr.lock())
}

/// Runs `cangate decode`, writing to `out` and diagnostics to `err`.
pub fn run_to(args: &DecodeArgs, out: &mut impl Write, err: &mut impl Write) -> anyhow::Result<u8> {
    let db = Database::load(
        &args.dbc,
        &LoadOptions {
            lenient: args.lenient,
        },
    )?;
    for w in db.warnings() {
        let _ = writeln!(err, "warning: {w}");
    }
    let fmt = DecodeFormat {
        json: args.json,
        choices: args.choices,
    };
    if args.log == "-" {
        let stdin = io::stdin();
        let lock = stdin.lock();
        decode_log(&db, fmt, lock, "<stdin>", out, err)
    } else {
        match open_log(&args.log) {
            Ok(f) => decode_log(
                &db,
                fmt,
                BufReader::with_capacity(1 << 16, f),
                &args.log,
                out,
                err,
            ),
            Err(e) => {
                let _ = writeln!(err, "{}: {e}", args.log);
                Ok(exit::RUNTIME)
            }
        }
    }
}

/// Opens a log: a regular file or a FIFO (`<(candump -L can0)`); a directory or a device
/// (`/dev/zero` would be read for ever) is refused as a log that cannot be read.
fn open_log(path: &str) -> io::Result<File> {
    use std::os::unix::fs::FileTypeExt;
    let f = File::open(path)?;
    let ft = f.metadata()?.file_type();
    if ft.is_file() || ft.is_fifo() {
        return Ok(f);
    }
    let what = crate::files::kind_of(ft);
    Err(io::Error::new(
        io::ErrorKind::InvalidInput,
        format!("not a candump log ({what}; give a file, a FIFO or - for stdin)"),
    ))
}

/// Decodes a whole log from `input` to `out`. `log_name` names the log in error messages.
/// Returns the exit code (see the module docs).
///
/// The input is read in blocks of up to [`BLOCK`] bytes, cut after their last newline (the
/// rest starts the next block). A block of at least [`SPLIT_MIN`] bytes is cut in two at a
/// line boundary and its halves are decoded at once, the second on a helper thread (started
/// with the first such block, so a short log never starts one); their output is written in
/// input order. Each thread keeps its own caches, which change no byte written. Decoding
/// stops at the first bad line as a single pass would: the lines before it are written, its
/// number counts the lines of the blocks before. A line too long for a block goes the way of
/// a single pass ([`Reader`] over the rest of the input), which reports it.
pub fn decode_log(
    db: &Database,
    fmt: DecodeFormat,
    mut input: impl BufRead,
    log_name: &str,
    out: &mut impl Write,
    err: &mut impl Write,
) -> anyhow::Result<u8> {
    let names = if fmt.json {
        JsonNames::new(db)
    } else {
        JsonNames::default()
    };
    let mut w = Output {
        out,
        buf: Vec::with_capacity(OUTPUT_CHUNK + 4096),
    };
    let mut main = Worker::new(db, &names, fmt);
    std::thread::scope(|scope| {
        let mut helper: Option<Helper> = None;
        // Set when the helper thread could not be started: every block is decoded here.
        let mut no_helper = false;
        let mut block = vec![0u8; BLOCK];
        let mut filled = 0usize;
        // Lines of the blocks decoded so far.
        let mut base = 0usize;
        loop {
            let (eof, io_error) = fill(&mut input, &mut block, &mut filled);
            let cut = if eof {
                filled
            } else {
                memchr::memrchr(b'\n', &block[..filled]).map_or(0, |i| i + 1)
            };
            if cut == 0 && !eof {
                if let Some(e) = io_error {
                    return w.report(CandumpError::Io(e), base, log_name, err);
                }
                if filled == block.len() {
                    // One line fills the block: read on as a single pass does.
                    let mut reader = Reader::new((&block[..filled]).chain(&mut input));
                    let r = main.decode(&mut reader, &mut w.buf);
                    return match r {
                        Ok(()) => w.finish(),
                        Err(e) => w.report(e, base, log_name, err),
                    };
                }
                continue;
            }
            let lines = &block[..cut];
            let split = if lines.len() >= SPLIT_MIN {
                memchr::memchr(b'\n', &lines[lines.len() / 2..])
                    .map(|i| lines.len() / 2 + i + 1)
                    .filter(|&at| at < lines.len())
            } else {
                None
            };
            if split.is_some() && helper.is_none() && !no_helper {
                helper = Helper::start(scope, db, &names, fmt);
                no_helper = helper.is_none();
            }
            match split.zip(helper.as_mut()) {
                None => {
                    let mut reader = SliceReader::new(lines);
                    if let Err(e) = main.decode(&mut reader, &mut w.buf) {
                        return w.report(e, base, log_name, err);
                    }
                    base += reader.line_number();
                    if w.buf.len() >= OUTPUT_CHUNK
                        && let Err(e) = w.write_buf()
                    {
                        return broken_pipe_or(e);
                    }
                }
                Some((at, h)) => {
                    let (first, second) = lines.split_at(at);
                    h.send(second);
                    let mut reader = SliceReader::new(first);
                    let mine = main.decode(&mut reader, &mut w.buf);
                    let first_lines = reader.line_number();
                    let theirs = h.receive();
                    if let Err(e) = mine {
                        return w.report(e, base, log_name, err);
                    }
                    let Some(theirs) = theirs else {
                        anyhow::bail!("the decoding thread stopped");
                    };
                    if let Err(e) = w.append(&h.out) {
                        return broken_pipe_or(e);
                    }
                    if let Err(e) = theirs {
                        return w.report(e, base + first_lines, log_name, err);
                    }
                    base += first_lines + h.lines;
                }
            }
            if let Some(e) = io_error {
                return w.report(CandumpError::Io(e), base, log_name, err);
            }
            if eof {
                return w.finish();
            }
            block.copy_within(cut..filled, 0);
            filled -= cut;
        }
    })
}

/// The most bytes of input read at once (a block ends at its last newline).
pub const BLOCK: usize = 1 << 20;

/// The fewest bytes of lines that are decoded on two threads.
pub const SPLIT_MIN: usize = 32 << 10;

/// Reads into `block[*filled..]` until it is full, the input ends (`.0`), fails (`.1`) or
/// returns less than asked for (a pipe with nothing more yet: what came is decoded now, as
/// a single pass would).
fn fill(
    input: &mut impl BufRead,
    block: &mut [u8],
    filled: &mut usize,
) -> (bool, Option<io::Error>) {
    while *filled < block.len() {
        let asked = block.len() - *filled;
        match input.read(&mut block[*filled..]) {
            Ok(0) => return (true, None),
            Ok(n) => {
                *filled += n.min(asked);
                if n < asked {
                    break;
                }
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return (false, Some(e)),
        }
    }
    (false, None)
}

/// The records of a log: [`Reader`] over the input, or [`SliceReader`] over a block of it.
trait Lines {
    fn next_record(&mut self) -> Result<Option<Record<'_>>, CandumpError>;
}

impl<R: BufRead> Lines for Reader<R> {
    fn next_record(&mut self) -> Result<Option<Record<'_>>, CandumpError> {
        Reader::next_record(self)
    }
}

impl Lines for SliceReader<'_> {
    fn next_record(&mut self) -> Result<Option<Record<'_>>, CandumpError> {
        SliceReader::next_record(self)
    }
}

/// What one thread needs to decode lines: the database, the format, and its own caches.
struct Worker<'d> {
    db: &'d Database,
    names: &'d JsonNames,
    fmt: DecodeFormat,
    cache: Cache,
    decoded: Decoded,
}

impl<'d> Worker<'d> {
    fn new(db: &'d Database, names: &'d JsonNames, fmt: DecodeFormat) -> Self {
        Worker {
            db,
            names,
            fmt,
            cache: Cache::new(db),
            decoded: db.new_decoded(),
        }
    }

    /// Decodes every line of `reader` into `out`, up to the first bad one (its line number
    /// counts from the reader's first line).
    fn decode(&mut self, reader: &mut impl Lines, out: &mut Vec<u8>) -> Result<(), CandumpError> {
        while let Some(rec) = reader.next_record()? {
            if self.fmt.json {
                format_json(
                    self.db,
                    self.names,
                    &mut self.cache,
                    &rec,
                    self.fmt.choices,
                    &mut self.decoded,
                    out,
                );
            } else {
                format_text(
                    self.db,
                    &mut self.cache,
                    &rec,
                    self.fmt.choices,
                    &mut self.decoded,
                    out,
                );
            }
        }
        Ok(())
    }
}

/// Lines for the helper thread, in a buffer that goes back and forth.
struct Job {
    input: Vec<u8>,
    out: Vec<u8>,
}

/// What the helper thread gives back: the buffers, the lines it read, how it ended.
struct Done {
    job: Job,
    lines: usize,
    result: Result<(), CandumpError>,
}

/// The helper thread of [`decode_log`], and the buffers of its last job.
struct Helper {
    jobs: mpsc::SyncSender<Job>,
    done: mpsc::Receiver<Done>,
    /// The input buffer while the helper does not hold it.
    input: Vec<u8>,
    /// The output of the last job.
    out: Vec<u8>,
    /// The lines of the last job.
    lines: usize,
}

impl Helper {
    /// Starts the helper thread in `scope`; `None` when the system refuses a thread.
    fn start<'scope>(
        scope: &'scope std::thread::Scope<'scope, '_>,
        db: &'scope Database,
        names: &'scope JsonNames,
        fmt: DecodeFormat,
    ) -> Option<Self> {
        let (jobs, job_rx) = mpsc::sync_channel::<Job>(1);
        let (done_tx, done) = mpsc::sync_channel::<Done>(1);
        let spawned = std::thread::Builder::new()
            .name("decode".into())
            .spawn_scoped(scope, move || {
                let mut worker = Worker::new(db, names, fmt);
                for mut job in job_rx {
                    job.out.clear();
                    let mut reader = SliceReader::new(&job.input[..]);
                    let result = worker.decode(&mut reader, &mut job.out);
                    let lines = reader.line_number();
                    if done_tx.send(Done { job, lines, result }).is_err() {
                        break;
                    }
                }
            });
        spawned.ok()?;
        Some(Helper {
            jobs,
            done,
            input: Vec::new(),
            out: Vec::new(),
            lines: 0,
        })
    }

    /// Hands `lines` to the helper thread.
    fn send(&mut self, lines: &[u8]) {
        let mut input = std::mem::take(&mut self.input);
        input.clear();
        input.extend_from_slice(lines);
        let out = std::mem::take(&mut self.out);
        // A helper that is gone shows in `receive`.
        let _ = self.jobs.send(Job { input, out });
    }

    /// Waits for the job sent last: how it ended (its output in `out`, its line count in
    /// `lines`), `None` when the thread is gone.
    fn receive(&mut self) -> Option<Result<(), CandumpError>> {
        let done = self.done.recv().ok()?;
        self.input = done.job.input;
        self.out = done.job.out;
        self.lines = done.lines;
        Some(done.result)
    }
}

/// How many bytes of output lines are collected before they are written.
const OUTPUT_CHUNK: usize = 1 << 16;

/// The output: whole lines are formatted straight into `buf`, which goes to `out` in one
/// write once it holds [`OUTPUT_CHUNK`] bytes (a `BufWriter` would copy every line once more).
struct Output<'a, W: Write> {
    out: &'a mut W,
    buf: Vec<u8>,
}

impl<W: Write> Output<'_, W> {
    fn write_buf(&mut self) -> io::Result<()> {
        let r = self.out.write_all(&self.buf);
        self.buf.clear();
        r
    }

    /// Writes `more` after what is collected: copied into `buf` when short, else written
    /// after it.
    fn append(&mut self, more: &[u8]) -> io::Result<()> {
        if self.buf.len() + more.len() < OUTPUT_CHUNK {
            self.buf.extend_from_slice(more);
            return Ok(());
        }
        self.write_buf()?;
        self.out.write_all(more)
    }

    /// Writes what is collected and flushes; `Ok(true)` when the reader went away (broken
    /// pipe).
    fn flush_quietly(&mut self) -> anyhow::Result<bool> {
        match self.write_buf().and_then(|()| self.out.flush()) {
            Ok(()) => Ok(false),
            Err(e) if e.kind() == io::ErrorKind::BrokenPipe => Ok(true),
            Err(e) => Err(super::OutputError(e).into()),
        }
    }

    /// The end of a log read through: what is collected is written.
    fn finish(&mut self) -> anyhow::Result<u8> {
        self.flush_quietly()?;
        Ok(exit::OK)
    }

    /// The end at a bad line or a read error: what is collected is written, then `e` goes to
    /// `err` as `LOG:LINE: what`, its line number counted after the `base` lines before.
    fn report(
        &mut self,
        e: CandumpError,
        base: usize,
        log_name: &str,
        err: &mut impl Write,
    ) -> anyhow::Result<u8> {
        if self.flush_quietly()? {
            return Ok(exit::OK);
        }
        let _ = match &e {
            CandumpError::Line { line, kind } => {
                writeln!(err, "{log_name}:{}: {kind}", base + line)
            }
            CandumpError::NotUtf8 { line } => {
                writeln!(
                    err,
                    "{log_name}:{}: the line is not valid UTF-8",
                    base + line
                )
            }
            CandumpError::Io(io) => writeln!(err, "{log_name}: {io}"),
        };
        Ok(exit::RUNTIME)
    }
}

fn broken_pipe_or(e: io::Error) -> anyhow::Result<u8> {
    if e.kind() == io::ErrorKind::BrokenPipe {
        Ok(exit::OK)
    } else {
        Err(super::OutputError(e).into())
    }
}

/// Appends a float as Python's `repr` writes it (`1e-07`, `1e+16`, `nan`, `inf`).
pub fn python_float(x: f64, out: &mut Vec<u8>) {
    if x.is_nan() {
        out.extend_from_slice(b"nan");
        return;
    }
    if x.is_infinite() {
        out.extend_from_slice(if x > 0.0 { b"inf" } else { b"-inf" });
        return;
    }
    let at = out.len();
    push_f64_debug(x, out);
    // Rust writes `1e-7` and `1e16` where Python writes `1e-07` and `1e+16`.
    if let Some(e) = out[at..].iter().position(|&c| c == b'e') {
        let e = at + e + 1;
        let negative = out.get(e) == Some(&b'-');
        let digits_at = if negative { e + 1 } else { e };
        let digits = out.len() - digits_at;
        if !negative {
            out.insert(e, b'+');
        }
        if digits < 2 {
            let d = if negative { digits_at } else { digits_at + 1 };
            out.insert(d, b'0');
        }
    }
}

/// `SECS.FRAC`, the fraction with its digits as read, the seconds without leading zeros.
fn timestamp_json(rec: &Record<'_>, cache: &mut Cache, out: &mut Vec<u8>) {
    let t = &rec.timestamp;
    cache.push_secs(t.secs, 0, out);
    out.push(b'.');
    push_u64_padded(t.frac, usize::from(t.frac_digits), out);
}

fn format_json(
    db: &Database,
    names: &JsonNames,
    cache: &mut Cache,
    rec: &Record<'_>,
    choices: bool,
    d: &mut Decoded,
    out: &mut Vec<u8>,
) {
    out.extend_from_slice(b"{\"t\":");
    timestamp_json(rec, cache, out);
    match &rec.event {
        BusEvent::Error(e) => {
            out.extend_from_slice(b",\"bus\":");
            json_string(rec.iface, out);
            let _ = write!(
                out,
                ",\"id\":{},\"ext\":true,\"name\":null,\"signals\":{{}},\"error\":",
                e.class() | CAN_ERR_FLAG
            );
            json_string(&e.to_string(), out);
        }
        BusEvent::Frame(f) => {
            let id = f.id();
            // `,"bus":…,"id":…,"ext":…,"name":`
            let head = |out: &mut Vec<u8>| {
                out.extend_from_slice(b",\"bus\":");
                json_string(rec.iface, out);
                out.extend_from_slice(b",\"id\":");
                push_u64(u64::from(id.raw()), out);
                out.extend_from_slice(if id.is_extended() {
                    b",\"ext\":true,\"name\":"
                } else {
                    b",\"ext\":false,\"name\":"
                });
            };
            let found = db
                .message_index(id)
                .and_then(|i| Some((i, db.messages().get(i)?)));
            match found {
                None => {
                    head(out);
                    out.extend_from_slice(b"null,\"signals\":{}");
                }
                Some((i, m)) => {
                    // A message has one ID: what comes before its signals depends on the
                    // interface only.
                    cache.push_prefix(i, rec.iface, out, |out| {
                        head(out);
                        out.extend_from_slice(names.message(i));
                        out.extend_from_slice(b",\"signals\":{");
                    });
                    if f.is_remote() {
                        out.extend_from_slice(b"},\"remote\":true");
                    } else {
                        match m.decode(f.data(), d) {
                            Ok(()) => {
                                json_signals_cached(i, m, names, d, choices, cache, out);
                                out.push(b'}');
                            }
                            Err(e) => {
                                out.extend_from_slice(b"},\"error\":");
                                json_string(&e.to_string(), out);
                            }
                        }
                    }
                }
            }
        }
    }
    out.extend_from_slice(b"}\n");
}

/// The present signals as `"Name":value` pairs, as [`crate::dbc::json::json_signals`]
/// writes them, through the cache.
fn json_signals_cached(
    i: usize,
    m: &Message,
    names: &JsonNames,
    d: &Decoded,
    choices: bool,
    cache: &mut Cache,
    out: &mut Vec<u8>,
) {
    cache.push_signals(i, m, d, b",", out, |j, s, v, out| {
        if let Some(k) = names.signal_keys(i).get(j) {
            out.extend_from_slice(k);
        }
        json_signal_value(s, v, choices, out);
    });
}

fn format_text(
    db: &Database,
    cache: &mut Cache,
    rec: &Record<'_>,
    choices: bool,
    d: &mut Decoded,
    out: &mut Vec<u8>,
) {
    // The frame as `candump::format_line` writes it, the timestamp without `core::fmt`.
    let t = &rec.timestamp;
    out.push(b'(');
    cache.push_secs(t.secs, t.secs_digits, out);
    out.push(b'.');
    push_u64_padded(t.frac, usize::from(t.frac_digits), out);
    out.extend_from_slice(b") ");
    out.extend_from_slice(rec.iface.as_bytes());
    out.push(b' ');
    candump::format_event(&rec.event, out);
    match rec.direction {
        Some(CandumpDirection::Rx) => out.extend_from_slice(b" R"),
        Some(CandumpDirection::Tx) => out.extend_from_slice(b" T"),
        None => {}
    }
    out.extend_from_slice(b" ::");
    let BusEvent::Frame(f) = &rec.event else {
        if let BusEvent::Error(e) = &rec.event {
            let _ = write!(out, " error frame: {e}");
        }
        out.push(b'\n');
        return;
    };
    let found = db
        .message_index(f.id())
        .and_then(|i| Some((i, db.messages().get(i)?)));
    match found {
        None => {
            let raw = f.id().raw();
            let _ = write!(out, " Unknown frame id {raw} (0x{raw:x})");
        }
        Some((_, m)) if f.is_remote() => {
            let _ = write!(out, " {}: remote frame", m.name);
        }
        Some((i, m)) => match m.decode(f.data(), d) {
            Err(e) => {
                let _ = write!(out, " {}: {e}", m.name);
            }
            Ok(()) => text_signals(i, m, d, choices, cache, out),
        },
    }
    out.push(b'\n');
}

/// ` Message(Signal: value unit, ...)`, as `cantools decode --single-line` writes it.
fn text_signals(
    i: usize,
    m: &Message,
    d: &Decoded,
    choices: bool,
    cache: &mut Cache,
    out: &mut Vec<u8>,
) {
    out.push(b' ');
    out.extend_from_slice(m.name.as_bytes());
    out.push(b'(');
    cache.push_signals(i, m, d, b", ", out, |_, s, v, out| {
        out.extend_from_slice(s.name.as_bytes());
        out.extend_from_slice(b": ");
        if let Some(name) = v.choice.and_then(|c| s.choice_name(c)).filter(|_| choices) {
            out.extend_from_slice(name.as_bytes());
            return;
        }
        match v.value {
            Value::Int(i) => push_i64(i, out),
            Value::Float(x) => python_float(x, out),
        }
        if !s.unit.is_empty() {
            out.push(b' ');
            out.extend_from_slice(s.unit.as_bytes());
        }
    });
    out.push(b')');
}

#[cfg(test)]
mod tests {
    use super::*;

    fn py(x: f64) -> String {
        let mut v = Vec::new();
        python_float(x, &mut v);
        String::from_utf8(v).expect("utf8")
    }

    #[test]
    fn floats_print_like_python() {
        assert_eq!(py(1.0), "1.0");
        assert_eq!(py(0.0001), "0.0001");
        assert_eq!(py(0.00001), "1e-05");
        assert_eq!(py(1e16), "1e+16");
        assert_eq!(py(1.5e300), "1.5e+300");
        assert_eq!(py(-2.5e-300), "-2.5e-300");
        assert_eq!(py(123456789012345.6), "123456789012345.6");
        assert_eq!(py(f64::NAN), "nan");
        assert_eq!(py(f64::NEG_INFINITY), "-inf");
    }

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        args: DecodeArgs,
    }

    #[test]
    fn arguments_parse() {
        use clap::{CommandFactory, Parser};
        Cli::command().debug_assert();
        let c = Cli::try_parse_from([
            "decode", "--dbc", "a.dbc", "--dbc", "b.dbc", "x.log", "--json",
        ])
        .expect("parses");
        assert_eq!(c.args.dbc.len(), 2);
        assert_eq!(c.args.log, "x.log");
        assert!(c.args.json && !c.args.choices && !c.args.lenient);
        let c = Cli::try_parse_from(["decode", "--dbc", "a.dbc"]).expect("stdin default");
        assert_eq!(c.args.log, "-");
        assert!(
            Cli::try_parse_from(["decode", "x.log"]).is_err(),
            "--dbc is required"
        );
    }

    #[test]
    fn integers_print_in_decimal() {
        let mut v = Vec::new();
        for n in [0, 7, -7, 1234567890, i64::MIN, i64::MAX] {
            v.clear();
            push_i64(n, &mut v);
            assert_eq!(String::from_utf8(v.clone()).expect("utf8"), n.to_string());
        }
    }

    #[test]
    fn json_strings_are_escaped() {
        let mut v = Vec::new();
        json_string("a\"b\\c\nd\u{1}é", &mut v);
        assert_eq!(
            String::from_utf8(v).expect("utf8"),
            "\"a\\\"b\\\\c\\nd\\u0001é\""
        );
    }
}
