//! The recorder: an MCAP writer on its own thread, fed through a bounded queue, so that the
//! bus tasks never wait on the disk.
//!
//! Live senders never block: when the queue is full the message is counted in
//! [`Recorder::dropped`] and reported at the end (never lost silently). Offline producers
//! (resim, the lockstep harness) ask for a lossless recorder instead, whose senders wait for
//! room, so a recording made faster than real time is complete and deterministic. The writer
//! closes a chunk every second, so a crash loses at most about a second of data.
//!
//! The file is written as a [`crate::files::Output`]: a temporary file beside the target,
//! renamed onto it by [`Recorder::finish`] once the recording is complete, so an existing file
//! at that path survives a failed recording (a target that is a device or a FIFO, such as
//! `/dev/null`, is written in place). When a write fails (a full disk), the writer stops, the
//! hook given to [`Recorder::start_watched`] hears of it at once, and later messages are
//! counted as dropped; the senders never notice. [`Recorder::finish_keeping_partial`] then
//! keeps what was written under the temporary name: every chunk closed before the failure is
//! readable.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::mcap_sink::{McapSink, SinkError};
use super::raw_json::Direction;
use crate::can::BusEvent;
use crate::dbc::Database;
use crate::files::Output;

/// Messages for the writer thread.
#[derive(Clone)]
pub enum RecMsg {
    Frame {
        bus: Arc<str>,
        event: BusEvent,
        dir: Direction,
        log_time_ns: u64,
    },
    Json {
        topic: Arc<str>,
        schema_name: &'static str,
        schema: &'static str,
        log_time_ns: u64,
        publish_time_ns: u64,
        json: Vec<u8>,
        /// Where the writer hands `json` back once it is written, for the sender to fill
        /// again ([`BufferPool`]); `None`: it is dropped.
        recycle: Option<SyncSender<Vec<u8>>>,
    },
}

/// Buffers lent to the recorder with the messages they hold and handed back by the writer
/// once written, so that a steady sender (the journal, once per tick) allocates nothing: a
/// buffer is taken, filled and sent; the writer clears it and returns it through a bounded
/// queue. Only when every buffer is still queued (the writer has fallen behind) is a new one
/// allocated, sized for what this pool's messages have needed so far.
pub struct BufferPool {
    back: SyncSender<Vec<u8>>,
    free: Receiver<Vec<u8>>,
    /// The capacity a new buffer gets: twice the longest message so far.
    hint: usize,
}

/// How long the writer sleeps when its queue is empty: at the journal's rate of some 30 000
/// messages a second, about 60 messages of the 65 536 the queue holds.
const POLL: Duration = Duration::from_millis(2);

/// The writer keeps no buffer larger than this for reuse (a rare large message is dropped).
const MAX_POOLED: usize = 1 << 16;

impl BufferPool {
    /// A pool that holds at most `slots` free buffers.
    pub fn new(slots: usize) -> BufferPool {
        let (back, free) = sync_channel(slots.max(1));
        BufferPool {
            back,
            free,
            hint: 256,
        }
    }

    /// An empty buffer with room for this pool's messages.
    pub fn take(&mut self) -> Vec<u8> {
        match self.free.try_recv() {
            Ok(mut b) => {
                b.clear();
                b
            }
            Err(_) => Vec::with_capacity(self.hint),
        }
    }

    /// Notes the length of a message written into a taken buffer (sizes new buffers).
    pub fn note_len(&mut self, len: usize) {
        self.hint = self.hint.max(len.saturating_mul(2)).min(MAX_POOLED);
    }

    /// The sender the writer returns this pool's buffers through.
    pub fn returner(&self) -> SyncSender<Vec<u8>> {
        self.back.clone()
    }
}

/// What the writer did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RecordStats {
    pub messages: u64,
    pub frames: u64,
    /// Messages refused because the queue was full.
    pub dropped: u64,
}

/// Why a recording could not be made. Each failure names the file; an I/O failure keeps its
/// cause as the [`source`](std::error::Error::source) (a full disk stays visible as
/// [`std::io::ErrorKind::StorageFull`] at the end of the chain).
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be created.
    #[error("{}: {source}", path.display())]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    /// Writing the header, an attachment, a message or the end metadata failed.
    #[error("{}: {source}", path.display())]
    Write { path: PathBuf, source: SinkError },
    /// Closing a chunk (the once-a-second flush) failed.
    #[error("{}: {source}", path.display())]
    Flush { path: PathBuf, source: SinkError },
    /// Writing the summary and the index failed.
    #[error("{}: {source}", path.display())]
    Finish { path: PathBuf, source: SinkError },
    /// The last flush of the file's buffer failed.
    #[error("{}: {source}", path.display())]
    FinalFlush {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The complete recording could not be renamed onto its target.
    #[error("{}: putting the recording in place: {source}", path.display())]
    Commit {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The writer thread could not be started.
    #[error("starting the recorder thread: {0}")]
    Spawn(#[source] std::io::Error),
    /// The writer thread panicked.
    #[error("the recorder thread panicked")]
    Panicked,
    /// The recorder was finished, or its writer thread had ended, before this.
    #[error("{}: the recorder closed", path.display())]
    Closed { path: PathBuf },
    /// [`Recorder::finish`] was called twice.
    #[error("the recorder was already finished")]
    AlreadyFinished,
}

impl RecordError {
    /// The recording's path, when the error is about the file.
    pub fn path(&self) -> Option<&Path> {
        match self {
            RecordError::Create { path, .. }
            | RecordError::Write { path, .. }
            | RecordError::Flush { path, .. }
            | RecordError::Finish { path, .. }
            | RecordError::FinalFlush { path, .. }
            | RecordError::Commit { path, .. }
            | RecordError::Closed { path } => Some(path),
            RecordError::Spawn(_) | RecordError::Panicked | RecordError::AlreadyFinished => None,
        }
    }

    /// The I/O error behind it, if any (a full disk: [`std::io::ErrorKind::StorageFull`]).
    pub fn io(&self) -> Option<&std::io::Error> {
        match self {
            RecordError::Create { source, .. }
            | RecordError::FinalFlush { source, .. }
            | RecordError::Commit { source, .. }
            | RecordError::Spawn(source) => Some(source),
            RecordError::Write { source, .. }
            | RecordError::Flush { source, .. }
            | RecordError::Finish { source, .. } => source.io(),
            RecordError::Panicked | RecordError::Closed { .. } | RecordError::AlreadyFinished => {
                None
            }
        }
    }
}

/// A recording that failed: why, and where the part written before the failure was kept.
#[derive(Debug)]
pub struct Failed {
    pub error: RecordError,
    /// The temporary file holding what was written (its closed chunks are readable); `None`
    /// when nothing could be kept (a device target, or the file could not be kept).
    pub partial: Option<PathBuf>,
}

/// Called on the writer thread when a write fails while recording (once).
pub type FailureHook = Box<dyn Fn(&RecordError) + Send>;

/// A recording in progress.
pub struct Recorder {
    tx: Option<SyncSender<RecMsg>>,
    lossless: bool,
    dropped: Arc<AtomicU64>,
    backlog: Arc<Backlog>,
    thread: Option<JoinHandle<Result<RecordStats, RecordError>>>,
    path: PathBuf,
    /// The temporary file until the commit (`None`: the target is written in place).
    output: Option<Output>,
    failed: Arc<AtomicBool>,
}

/// A cheap handle for the tasks that feed the recorder.
#[derive(Clone)]
pub struct RecorderHandle {
    /// `None`: no file, only the tee (a run with `--no-record --live`).
    tx: Option<SyncSender<RecMsg>>,
    dropped: Arc<AtomicU64>,
    backlog: Arc<Backlog>,
    lossless: bool,
    tee: Option<Arc<dyn Tee>>,
}

/// Messages queued and messages the writer is done with (written, or refused by a failed
/// writer), so that a sender can tell whether the writer keeps up.
#[derive(Default)]
struct Backlog {
    queued: AtomicU64,
    done: AtomicU64,
}

/// A second consumer of every message the recorder is handed (the live view,
/// `record/live_sink.rs`). `offer` is called on the sender's thread and must never block: it
/// queues a copy or counts it as dropped.
pub trait Tee: Send + Sync {
    fn offer(&self, msg: &RecMsg);
}

impl RecorderHandle {
    /// A handle that writes no file and hands every message to `tee` only.
    pub fn tee_only(tee: Arc<dyn Tee>) -> RecorderHandle {
        RecorderHandle {
            tx: None,
            dropped: Arc::new(AtomicU64::new(0)),
            backlog: Arc::default(),
            lossless: false,
            tee: Some(tee),
        }
    }

    /// This handle, also handing every message to `tee`.
    pub fn with_tee(mut self, tee: Arc<dyn Tee>) -> RecorderHandle {
        self.tee = Some(tee);
        self
    }

    /// Queues a message. A live recorder never blocks: a full queue counts the message as
    /// dropped. A lossless one waits for room.
    pub fn send(&self, msg: RecMsg) {
        if let Some(t) = &self.tee {
            t.offer(&msg);
        }
        let Some(tx) = &self.tx else { return };
        if self.lossless {
            match tx.send(msg) {
                Ok(()) => {
                    self.backlog.queued.fetch_add(1, Ordering::Relaxed);
                }
                Err(_) => {
                    self.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
            return;
        }
        match tx.try_send(msg) {
            Ok(()) => {
                self.backlog.queued.fetch_add(1, Ordering::Relaxed);
            }
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Messages this recorder was handed (through any handle) that its writer has not yet
    /// written: 0 when it keeps up.
    pub fn backlog(&self) -> u64 {
        let done = self.backlog.done.load(Ordering::Acquire);
        self.backlog
            .queued
            .load(Ordering::Acquire)
            .saturating_sub(done)
    }

    /// Queues a received frame of `bus`.
    pub fn frame(&self, bus: &Arc<str>, event: &BusEvent, log_time_ns: u64) {
        self.frame_dir(bus, event, Direction::Rx, log_time_ns);
    }

    /// Queues a frame of `bus` with its direction.
    pub fn frame_dir(&self, bus: &Arc<str>, event: &BusEvent, dir: Direction, log_time_ns: u64) {
        self.send(RecMsg::Frame {
            bus: bus.clone(),
            event: *event,
            dir,
            log_time_ns,
        });
    }

    /// Queues a JSON message on `topic` (publish time = log time).
    pub fn json(&self, topic: &Arc<str>, schema: &'static Schema, log_time_ns: u64, json: Vec<u8>) {
        self.json_recycled(topic, schema, log_time_ns, json, None);
    }

    /// Queues a JSON message on `topic` written into a buffer taken from `pool`, which the
    /// writer hands back to it once written.
    pub fn json_pooled(
        &self,
        topic: &Arc<str>,
        schema: &'static Schema,
        log_time_ns: u64,
        json: Vec<u8>,
        pool: &BufferPool,
    ) {
        self.json_recycled(topic, schema, log_time_ns, json, Some(pool.returner()));
    }

    fn json_recycled(
        &self,
        topic: &Arc<str>,
        schema: &'static Schema,
        log_time_ns: u64,
        json: Vec<u8>,
        recycle: Option<SyncSender<Vec<u8>>>,
    ) {
        self.send(RecMsg::Json {
            topic: topic.clone(),
            schema_name: schema.name,
            schema: schema.text,
            log_time_ns,
            publish_time_ns: log_time_ns,
            json,
            recycle,
        });
    }
}

/// A JSON schema of a channel: its name (Foxglove matches `foxglove.*` names) and text.
pub struct Schema {
    pub name: &'static str,
    pub text: &'static str,
}

/// How to record.
pub struct RecorderOptions {
    /// Stored under the metadata record "cangate".
    pub metadata: BTreeMap<String, String>,
    pub attachments: Vec<AttachmentFile>,
    /// Queue length, messages.
    pub queue: usize,
    /// Time stamp of the attachments, ns.
    pub t0_ns: u64,
    /// Senders wait for room instead of dropping (offline producers).
    pub lossless: bool,
    /// Also write decoded signals of the frames this database describes.
    pub database: Option<Arc<Database>>,
}

/// A file to store inside the recording.
pub struct AttachmentFile {
    pub name: String,
    pub media_type: String,
    pub data: Vec<u8>,
}

impl Recorder {
    /// Creates `path` and starts the writer thread. `queue` is the queue length in messages.
    pub fn start(
        path: &Path,
        metadata: BTreeMap<String, String>,
        attachments: Vec<AttachmentFile>,
        queue: usize,
        t0_ns: u64,
    ) -> Result<Self, RecordError> {
        Self::start_with(
            path,
            RecorderOptions {
                metadata,
                attachments,
                queue,
                t0_ns,
                lossless: false,
                database: None,
            },
        )
    }

    /// Creates `path` and starts the writer thread.
    pub fn start_with(path: &Path, o: RecorderOptions) -> Result<Self, RecordError> {
        Self::start_watched(path, o, None)
    }

    /// As [`Recorder::start_with`], with `on_failure` called (on the writer thread) as soon as
    /// a write fails while recording.
    pub fn start_watched(
        path: &Path,
        o: RecorderOptions,
        on_failure: Option<FailureHook>,
    ) -> Result<Self, RecordError> {
        let (file, output) = open_target(path)?;
        let mut rec =
            Self::on_writer(BufWriter::with_capacity(1 << 20, file), path, o, on_failure)?;
        rec.output = output;
        Ok(rec)
    }

    /// Starts the writer thread on `w` (which stands for `path` in errors).
    fn on_writer<W: Write + Seek + Send + 'static>(
        w: W,
        path: &Path,
        o: RecorderOptions,
        on_failure: Option<FailureHook>,
    ) -> Result<Self, RecordError> {
        let write_err = |source| RecordError::Write {
            path: path.to_path_buf(),
            source,
        };
        let mut sink = McapSink::create(w, &o.metadata).map_err(write_err)?;
        for a in &o.attachments {
            sink.attach(&a.name, &a.media_type, &a.data, o.t0_ns)
                .map_err(write_err)?;
        }
        if let Some(db) = o.database {
            sink.decode_with(db);
        }
        let lossless = o.lossless;
        let (tx, rx) = sync_channel(o.queue.max(1));
        let dropped = Arc::new(AtomicU64::new(0));
        let backlog = Arc::new(Backlog::default());
        let failed = Arc::new(AtomicBool::new(false));
        let p = path.to_path_buf();
        let thread = std::thread::Builder::new()
            .name("recorder".into())
            .spawn({
                let dropped = dropped.clone();
                let backlog = backlog.clone();
                let failed = failed.clone();
                move || {
                    let mut w = Writing {
                        sink,
                        path: p,
                        stats: RecordStats::default(),
                        backlog,
                    };
                    if let Err(e) = w.receive(&rx) {
                        failed.store(true, Ordering::Relaxed);
                        if let Some(hook) = on_failure {
                            hook(&e);
                        }
                        return Err(e);
                    }
                    w.close(&dropped)
                }
            })
            .map_err(RecordError::Spawn)?;
        Ok(Recorder {
            tx: Some(tx),
            lossless,
            dropped,
            backlog,
            thread: Some(thread),
            path: path.to_path_buf(),
            output: None,
            failed,
        })
    }

    /// A handle to feed the recorder from other tasks.
    pub fn handle(&self) -> Option<RecorderHandle> {
        self.tx.as_ref().map(|tx| RecorderHandle {
            tx: Some(tx.clone()),
            dropped: self.dropped.clone(),
            backlog: self.backlog.clone(),
            lossless: self.lossless,
            tee: None,
        })
    }

    /// Messages dropped so far because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether a write has failed (the recording goes on no further).
    pub fn failed(&self) -> bool {
        self.failed.load(Ordering::Relaxed)
    }

    /// Stops taking messages, writes what is queued, the summary and the index, and renames
    /// the file onto its target. Every handle must be dropped first, or this waits for them.
    /// On a failure the temporary file is removed and the target is left as it was.
    pub fn finish(self) -> Result<RecordStats, RecordError> {
        self.close(false).map_err(|f| f.error)
    }

    /// As [`Recorder::finish`], but on a failure the part written so far is kept under its
    /// temporary name (see [`Failed::partial`]); the target is still left as it was.
    pub fn finish_keeping_partial(self) -> Result<RecordStats, Failed> {
        self.close(true)
    }

    fn close(mut self, keep: bool) -> Result<RecordStats, Failed> {
        self.tx = None;
        let joined = match self.thread.take() {
            Some(t) => t.join().unwrap_or(Err(RecordError::Panicked)),
            None => Err(RecordError::AlreadyFinished),
        };
        let output = self.output.take();
        let error = match joined {
            Ok(mut stats) => {
                stats.dropped = self.dropped();
                let Some(out) = output else {
                    return Ok(stats);
                };
                match out.commit() {
                    Ok(()) => return Ok(stats),
                    // The temporary file is gone with the failed commit's handle.
                    Err(source) => {
                        return Err(Failed {
                            error: RecordError::Commit {
                                path: self.path.clone(),
                                source,
                            },
                            partial: None,
                        });
                    }
                }
            }
            Err(e) => e,
        };
        let partial = match output {
            Some(out) if keep => out.keep_partial().ok(),
            _ => None,
        };
        Err(Failed { error, partial })
    }
}

/// Opens the file the recording is written to ([`Output`]: a temporary file beside `path`, or
/// `path` itself when it is a device or a FIFO, which a rename would replace).
fn open_target(path: &Path) -> Result<(File, Option<Output>), RecordError> {
    let create = |source| RecordError::Create {
        path: path.to_path_buf(),
        source,
    };
    let out = Output::create(path).map_err(create)?;
    let f = out.try_clone().map_err(create)?;
    Ok((f, Some(out)))
}

/// Name of the metadata record written at the end: `{"dropped": N}`, the messages the queue
/// had no room for (a resim of a recording with drops cannot be exact).
pub const END_METADATA: &str = "cangate.recorder";

/// The writer thread's state.
struct Writing<W: Write + Seek> {
    sink: McapSink<W>,
    path: PathBuf,
    stats: RecordStats,
    backlog: Arc<Backlog>,
}

impl<W: Write + Seek> Writing<W> {
    /// Writes every message until the last sender is gone, closing a chunk every second.
    ///
    /// The writer polls its queue (a short sleep when it is empty) instead of waiting on it:
    /// a waiting receiver makes every send wake it through a lock inside the channel, and this
    /// thread, which runs at normal priority, can be preempted holding that lock, so that the
    /// real-time control thread sending a record would wait for it behind every other process
    /// on the machine (a priority inversion; 10-25 ms stalls of the loop were seen under CPU
    /// load). A polled queue's senders take no lock.
    fn receive(&mut self, rx: &Receiver<RecMsg>) -> Result<(), RecordError> {
        let mut last_flush = Instant::now();
        loop {
            match rx.try_recv() {
                Ok(msg) => {
                    let written = self.write(msg);
                    self.backlog.done.fetch_add(1, Ordering::Release);
                    written.map_err(|source| RecordError::Write {
                        path: self.path.clone(),
                        source,
                    })?
                }
                Err(TryRecvError::Empty) => std::thread::sleep(POLL),
                Err(TryRecvError::Disconnected) => return Ok(()),
            }
            if last_flush.elapsed() >= Duration::from_secs(1) {
                self.sink.flush().map_err(|source| RecordError::Flush {
                    path: self.path.clone(),
                    source,
                })?;
                last_flush = Instant::now();
            }
        }
    }

    fn write(&mut self, msg: RecMsg) -> Result<(), SinkError> {
        match msg {
            RecMsg::Frame {
                bus,
                event,
                dir,
                log_time_ns,
            } => {
                self.sink.write_frame_dir(&bus, &event, dir, log_time_ns)?;
                self.stats.frames += 1;
            }
            RecMsg::Json {
                topic,
                schema_name,
                schema,
                log_time_ns,
                publish_time_ns,
                json,
                recycle,
            } => {
                self.sink.write_json(
                    &topic,
                    schema_name,
                    schema,
                    log_time_ns,
                    publish_time_ns,
                    &json,
                )?;
                if let Some(back) = recycle
                    && json.capacity() <= MAX_POOLED
                {
                    // A full or closed pool: the buffer is dropped here, on this thread.
                    let _ = back.try_send(json);
                }
            }
        }
        Ok(())
    }

    /// The end metadata, the summary and the index, and the last flush.
    fn close(mut self, dropped: &AtomicU64) -> Result<RecordStats, RecordError> {
        let path = self.path;
        self.stats.messages = self.sink.messages();
        let mut end = BTreeMap::new();
        end.insert(
            "dropped".to_string(),
            dropped.load(Ordering::Relaxed).to_string(),
        );
        self.sink
            .metadata(END_METADATA, &end)
            .map_err(|source| RecordError::Write {
                path: path.clone(),
                source,
            })?;
        let mut w = self.sink.finish().map_err(|source| RecordError::Finish {
            path: path.clone(),
            source,
        })?;
        w.flush()
            .map_err(|source| RecordError::FinalFlush { path, source })?;
        Ok(self.stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::error::Error as _;

    #[test]
    fn an_existing_file_is_replaced_only_by_a_complete_recording() {
        let d = tempfile::tempdir().expect("tempdir");
        let path = d.path().join("rec.mcap");
        std::fs::write(&path, b"old").expect("write");
        let rec = Recorder::start(&path, BTreeMap::new(), Vec::new(), 16, 0).expect("start");
        rec.handle()
            .expect("handle")
            .frame(&Arc::from("robot"), &BusEvent::Frame(frame(1)), 1);
        assert_eq!(
            std::fs::read(&path).expect("read"),
            b"old",
            "replaced early"
        );
        rec.finish().expect("finish");
        let buf = std::fs::read(&path).expect("read");
        assert!(mcap::Summary::read(&buf).expect("summary").is_some());
        // Only the recording is left in the directory.
        assert_eq!(std::fs::read_dir(d.path()).expect("dir").count(), 1);
    }

    #[test]
    fn a_file_that_cannot_be_created_is_named_with_its_io_cause() {
        let path = std::env::temp_dir()
            .join(format!("cangate-no-such-dir-{}", std::process::id()))
            .join("out.mcap");
        let Err(e) = Recorder::start(&path, BTreeMap::new(), Vec::new(), 16, 0) else {
            panic!("created a file in a missing directory");
        };
        assert!(matches!(e, RecordError::Create { .. }), "{e:?}");
        assert!(
            e.to_string().starts_with(&format!("{}: ", path.display())),
            "{e}"
        );
        assert_eq!(e.path(), Some(path.as_path()));
        let io = e
            .source()
            .and_then(|s| s.downcast_ref::<std::io::Error>())
            .expect("the io error is the source");
        assert_eq!(io.kind(), std::io::ErrorKind::NotFound);
        // Named once, by the target: not by the temporary file's name.
        assert!(!e.to_string().contains(".partial"), "{e}");
    }

    #[test]
    fn a_full_disk_stays_visible_at_the_end_of_the_chain() {
        // /dev/full takes the file's creation and refuses every write with ENOSPC.
        let path = Path::new("/dev/full");
        if !path.exists() {
            return;
        }
        // The header may already be flushed at the start; else the end fails.
        let e = match Recorder::start(path, BTreeMap::new(), Vec::new(), 16, 0) {
            Err(e) => e,
            Ok(rec) => rec.finish().expect_err("/dev/full refuses the data"),
        };
        assert!(e.to_string().starts_with("/dev/full: "), "{e}");
        let mut chain: Option<&(dyn std::error::Error + 'static)> = Some(&e);
        let mut full = false;
        while let Some(c) = chain {
            full |= c
                .downcast_ref::<std::io::Error>()
                .is_some_and(|io| io.kind() == std::io::ErrorKind::StorageFull);
            chain = c.source();
        }
        assert!(full, "no StorageFull in the chain of {e:?}");
    }

    #[test]
    fn the_thread_errors_are_their_own_variants() {
        assert_eq!(
            RecordError::Panicked.to_string(),
            "the recorder thread panicked"
        );
        assert_eq!(
            RecordError::AlreadyFinished.to_string(),
            "the recorder was already finished"
        );
        let closed = RecordError::Closed {
            path: PathBuf::from("out.mcap"),
        };
        assert_eq!(closed.to_string(), "out.mcap: the recorder closed");
        assert!(closed.source().is_none());
    }

    /// A file that takes `room` bytes and then refuses every write with ENOSPC.
    struct FullAfter {
        data: std::io::Cursor<Vec<u8>>,
        room: usize,
    }

    impl Write for FullAfter {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            let left = self.room.saturating_sub(self.data.get_ref().len());
            if left == 0 {
                return Err(std::io::Error::from_raw_os_error(libc::ENOSPC));
            }
            self.data.write(&buf[..buf.len().min(left)])
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Seek for FullAfter {
        fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
            self.data.seek(pos)
        }
    }

    fn frame_msg(i: u64) -> RecMsg {
        RecMsg::Frame {
            bus: Arc::from("robot"),
            event: BusEvent::Frame(frame(i)),
            dir: Direction::Rx,
            log_time_ns: i,
        }
    }

    #[test]
    fn a_disk_that_fills_up_is_reported_at_once_with_enospc_and_senders_go_on() {
        let (tx, rx) = std::sync::mpsc::channel::<String>();
        let hook: FailureHook = Box::new(move |e: &RecordError| {
            let _ = tx.send(format!("{e}|{:?}", e.io().map(std::io::Error::kind)));
        });
        let o = RecorderOptions {
            metadata: BTreeMap::new(),
            attachments: vec![AttachmentFile {
                name: "a.txt".into(),
                media_type: "text/plain".into(),
                data: vec![b'x'; 2000],
            }],
            queue: 1024,
            t0_ns: 0,
            lossless: false,
            database: None,
        };
        // Room for the header and the attachment, not for the first chunk of frames.
        let w = FullAfter {
            data: std::io::Cursor::new(Vec::new()),
            room: 3000,
        };
        let rec = Recorder::on_writer(w, Path::new("small/rec.mcap"), o, Some(hook))
            .expect("the start is buffered");
        let h = rec.handle().expect("handle");
        // The chunk closes after a second: keep sending until the writer has failed.
        let started = Instant::now();
        let mut i = 0;
        while !rec.failed() && started.elapsed() < Duration::from_secs(10) {
            h.frame_dir(
                &Arc::from("robot"),
                &BusEvent::Frame(frame(i)),
                Direction::Rx,
                i,
            );
            i += 1;
            std::thread::sleep(Duration::from_millis(2));
        }
        assert!(rec.failed(), "the writer never failed");
        let told = rx
            .recv_timeout(Duration::from_secs(1))
            .expect("the hook heard of the failure");
        assert!(
            told.starts_with("small/rec.mcap: writing MCAP: No space left on device (os error 28)"),
            "{told}"
        );
        assert!(told.ends_with("|Some(StorageFull)"), "{told}");
        // Senders never block or fail after the failure: the messages are counted as dropped.
        for k in 0..100 {
            h.send(frame_msg(k));
        }
        assert!(rec.dropped() >= 100, "{}", rec.dropped());
        drop(h);
        let e = rec
            .finish_keeping_partial()
            .expect_err("the recording failed");
        assert!(
            matches!(e.error, RecordError::Flush { .. }),
            "{:?}",
            e.error
        );
        assert!(
            e.partial.is_none(),
            "no temporary file behind a plain writer"
        );
        assert!(rx.try_recv().is_err(), "the hook is called once");
    }

    fn frame(i: u64) -> crate::can::Frame {
        crate::can::Frame::new(crate::can::CanId::standard(0x101).expect("id"), &[7; 8])
            .expect("frame")
            .with_timestamp(i)
    }
}
