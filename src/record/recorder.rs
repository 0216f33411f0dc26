//! The recorder: an MCAP writer on its own thread, fed through a bounded queue, so that the
//! bus tasks never wait on the disk.
//!
//! Live senders never block: when the queue is full the message is counted in
//! [`Recorder::dropped`] and reported at the end (never lost silently). Offline producers
//! (resim, the lockstep harness) ask for a lossless recorder instead, whose senders wait for
//! room, so a recording made faster than real time is complete and deterministic. The writer
//! closes a chunk every second, so a crash loses at most about a second of data.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::mcap_sink::{McapSink, SinkError};
use super::raw_json::Direction;
use crate::can::BusEvent;
use crate::dbc::Database;

/// Messages for the writer thread.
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
    },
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
            | RecordError::Closed { path } => Some(path),
            RecordError::Spawn(_) | RecordError::Panicked | RecordError::AlreadyFinished => None,
        }
    }
}

/// A recording in progress.
pub struct Recorder {
    tx: Option<SyncSender<RecMsg>>,
    lossless: bool,
    dropped: Arc<AtomicU64>,
    thread: Option<JoinHandle<Result<RecordStats, RecordError>>>,
    path: PathBuf,
}

/// A cheap handle for the tasks that feed the recorder.
#[derive(Clone)]
pub struct RecorderHandle {
    tx: SyncSender<RecMsg>,
    dropped: Arc<AtomicU64>,
    lossless: bool,
}

impl RecorderHandle {
    /// Queues a message. A live recorder never blocks: a full queue counts the message as
    /// dropped. A lossless one waits for room.
    pub fn send(&self, msg: RecMsg) {
        if self.lossless {
            if self.tx.send(msg).is_err() {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
            return;
        }
        match self.tx.try_send(msg) {
            Ok(()) => {}
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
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
        self.send(RecMsg::Json {
            topic: topic.clone(),
            schema_name: schema.name,
            schema: schema.text,
            log_time_ns,
            publish_time_ns: log_time_ns,
            json,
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
        let write_err = |source| RecordError::Write {
            path: path.to_path_buf(),
            source,
        };
        let file = File::create(path).map_err(|source| RecordError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let mut sink = McapSink::create(BufWriter::with_capacity(1 << 20, file), &o.metadata)
            .map_err(write_err)?;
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
        let p = path.to_path_buf();
        let thread = std::thread::Builder::new()
            .name("recorder".into())
            .spawn({
                let dropped = dropped.clone();
                move || write_loop(sink, rx, &dropped, p)
            })
            .map_err(RecordError::Spawn)?;
        Ok(Recorder {
            tx: Some(tx),
            lossless,
            dropped,
            thread: Some(thread),
            path: path.to_path_buf(),
        })
    }

    /// A handle to feed the recorder from other tasks.
    pub fn handle(&self) -> Option<RecorderHandle> {
        self.tx.as_ref().map(|tx| RecorderHandle {
            tx: tx.clone(),
            dropped: self.dropped.clone(),
            lossless: self.lossless,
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

    /// Stops taking messages, writes what is queued, the summary and the index.
    /// Every handle must be dropped first, or this waits for them.
    pub fn finish(mut self) -> Result<RecordStats, RecordError> {
        self.tx = None;
        let t = self.thread.take().ok_or(RecordError::AlreadyFinished)?;
        let mut stats = t.join().map_err(|_| RecordError::Panicked)??;
        stats.dropped = self.dropped();
        Ok(stats)
    }
}

/// Name of the metadata record written at the end: `{"dropped": N}`, the messages the queue
/// had no room for (a resim of a recording with drops cannot be exact).
pub const END_METADATA: &str = "cangate.recorder";

fn write_loop(
    mut sink: McapSink<BufWriter<File>>,
    rx: Receiver<RecMsg>,
    dropped: &AtomicU64,
    path: PathBuf,
) -> Result<RecordStats, RecordError> {
    let write_err = |source| RecordError::Write {
        path: path.clone(),
        source,
    };
    let mut stats = RecordStats::default();
    let mut last_flush = Instant::now();
    loop {
        match rx.recv_timeout(Duration::from_millis(200)) {
            Ok(RecMsg::Frame {
                bus,
                event,
                dir,
                log_time_ns,
            }) => {
                sink.write_frame_dir(&bus, &event, dir, log_time_ns)
                    .map_err(write_err)?;
                stats.frames += 1;
            }
            Ok(RecMsg::Json {
                topic,
                schema_name,
                schema,
                log_time_ns,
                publish_time_ns,
                json,
            }) => {
                sink.write_json(
                    &topic,
                    schema_name,
                    schema,
                    log_time_ns,
                    publish_time_ns,
                    &json,
                )
                .map_err(write_err)?;
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if last_flush.elapsed() >= Duration::from_secs(1) {
            sink.flush().map_err(|source| RecordError::Flush {
                path: path.clone(),
                source,
            })?;
            last_flush = Instant::now();
        }
    }
    stats.messages = sink.messages();
    let mut end = BTreeMap::new();
    end.insert(
        "dropped".to_string(),
        dropped.load(Ordering::Relaxed).to_string(),
    );
    sink.metadata(END_METADATA, &end).map_err(write_err)?;
    let mut w = sink.finish().map_err(|source| RecordError::Finish {
        path: path.clone(),
        source,
    })?;
    std::io::Write::flush(&mut w).map_err(|source| RecordError::FinalFlush { path, source })?;
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::error::Error as _;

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
}
