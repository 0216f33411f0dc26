//! `cangate record --bus IFACE... [-o F.mcap] [--dbc F...] [--duration S]`: every frame of the
//! given SocketCAN buses into an MCAP file, without running the gateway. Stops at
//! `--duration`, Ctrl-C, SIGTERM, SIGHUP or SIGQUIT, and always closes the file properly
//! (summary and index). On a terminal, stderr shows the progress (to `--duration`, else a
//! spinner) and the frames recorded so far.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use super::usage;
use crate::can::CanBus;
use crate::can::socketcan::{SocketCanBus, SocketCanOptions};
use crate::clock::{Clock, SystemClock};
use crate::exit;
use crate::record::recorder::{AttachmentFile, Recorder, RecorderHandle, RecorderOptions};

#[derive(clap::Args, Debug)]
pub struct RecordArgs {
    /// SocketCAN interfaces to record (repeatable), e.g. --bus can0 --bus can1.
    #[arg(long, required = true)]
    pub bus: Vec<String>,
    /// Output file (default: `cangate-<unix time>.mcap`).
    #[arg(short = 'o', long)]
    pub output: Option<PathBuf>,
    /// DBC files: frames they describe are also written decoded (`/can/<bus>/<Message>`), and
    /// the files are stored in the recording as attachments.
    #[arg(long)]
    pub dbc: Vec<PathBuf>,
    /// Stop after this many seconds.
    #[arg(long)]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub live: super::live::LiveArgs,
}

pub fn run(args: &RecordArgs) -> anyhow::Result<u8> {
    if let Some(d) = args.duration
        && (!d.is_finite() || d <= 0.0)
    {
        return Err(usage(format!(
            "--duration must be a positive number of seconds, not {d}"
        )));
    }
    for b in &args.bus {
        super::check_bus_name(b)?;
    }
    super::live::checked_addr(&args.live)?;
    let (attachments, database) = load_dbc(&args.dbc)?;
    let t0 = SystemClock.now_ns();
    let output = args
        .output
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("cangate-{}.mcap", t0 / 1_000_000_000)));
    // The live view's runtime is its own: started, and stopped, outside this one.
    let live = super::live::Live::start(&args.live, database.clone(), None, &[])?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let code = rt.block_on(async {
        let buses = open_buses(&args.bus)?;
        let mut meta = BTreeMap::new();
        meta.insert("version".to_string(), env!("CARGO_PKG_VERSION").to_string());
        meta.insert("buses".to_string(), args.bus.join(","));
        meta.insert("command".to_string(), "record".to_string());
        let options = RecorderOptions {
            metadata: meta,
            attachments,
            queue: 1 << 16,
            t0_ns: t0,
            lossless: false,
            database: database.clone(),
        };
        let on_failure = Box::new(|e: &crate::record::recorder::RecordError| {
            eprintln!("error: recording failed: {e}; recording stops");
        });
        let recorder = match Recorder::start_watched(&output, options, Some(on_failure)) {
            Ok(r) => r,
            // A file that cannot be created is bad usage (nothing was recorded).
            Err(e @ crate::record::recorder::RecordError::Create { .. }) => {
                return Err(usage(format!("-o {e}")));
            }
            Err(e) => return Err(e.into()),
        };
        let handle = recorder
            .handle()
            .ok_or_else(|| anyhow::anyhow!("recorder closed"))?;
        let frames = Arc::new(AtomicU64::new(0));
        let handle = super::live::handle(
            Some(handle),
            live.as_ref().map(super::live::Live::tee).as_ref(),
        )
        .ok_or_else(|| anyhow::anyhow!("recorder closed"))?;
        let mut tasks = spawn_readers(buses, &handle, &frames);
        drop(handle);
        let bar = progress(
            args.duration,
            std::io::IsTerminal::is_terminal(&std::io::stderr()),
        );
        let shown = tokio::spawn(show_progress(bar.clone(), frames));
        let stop = async {
            let dur = async {
                match args.duration {
                    Some(d) => tokio::time::sleep(Duration::from_secs_f64(d)).await,
                    None => std::future::pending::<()>().await,
                }
            };
            let failed = async {
                while !recorder.failed() {
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            };
            tokio::select! {
                _ = super::shutdown_signal() => None,
                () = dur => None,
                () = failed => None,
                r = tasks.join_next() => r.and_then(|r| r.ok()).and_then(|r| r.err()),
            }
        };
        let bus_error = stop.await;
        shown.abort();
        bar.finish_and_clear();
        tasks.abort_all();
        while tasks.join_next().await.is_some() {}
        Ok::<u8, anyhow::Error>(report(recorder, &output, bus_error))
    })?;
    if let Some(l) = live {
        println!("{}", l.finish().line());
    }
    Ok(code)
}

/// The progress shown on stderr while recording, drawn only when stderr is a `terminal`: a
/// bar to `--duration` (in ms), else a spinner; the message counts the frames.
fn progress(duration: Option<f64>, terminal: bool) -> ProgressBar {
    let pb = match duration {
        Some(d) => super::progress_bar((d * 1000.0) as u64, "recording"),
        None => {
            let pb = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr());
            if let Ok(style) =
                ProgressStyle::with_template("recording {spinner} {elapsed} {msg} (Ctrl-C stops)")
            {
                pb.set_style(style);
            }
            pb
        }
    };
    if !terminal {
        pb.set_draw_target(ProgressDrawTarget::hidden());
    }
    pb
}

/// Updates `bar` five times a second: the time recorded and the frames so far.
async fn show_progress(bar: ProgressBar, frames: Arc<AtomicU64>) {
    let start = std::time::Instant::now();
    loop {
        bar.set_position(u64::try_from(start.elapsed().as_millis()).unwrap_or(u64::MAX));
        bar.set_message(format!("{} frames", frames.load(Ordering::Relaxed)));
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// Closes the recording and says what it holds; the exit code.
fn report(recorder: Recorder, output: &std::path::Path, bus_error: Option<String>) -> u8 {
    let stats = match recorder.finish_keeping_partial() {
        Ok(stats) => stats,
        Err(f) => {
            let kept = f.partial.map_or_else(String::new, |p| {
                format!(
                    "; the part recorded before it is kept in {} (its complete chunks are readable)",
                    p.display()
                )
            });
            eprintln!("error: {}{kept}", f.error);
            return exit::RUNTIME;
        }
    };
    eprintln!(
        "recorded {} frames into {} ({} dropped because the writer fell behind)",
        stats.frames,
        output.display(),
        stats.dropped
    );
    if let Some(e) = bus_error {
        eprintln!("error: {e}");
        return exit::RUNTIME;
    }
    if stats.dropped > 0 {
        exit::RUNTIME
    } else {
        exit::OK
    }
}

/// The DBC files `paths`, as recording attachments and loaded (none: no database).
pub(super) fn load_dbc(
    paths: &[PathBuf],
) -> anyhow::Result<(Vec<AttachmentFile>, Option<Arc<crate::dbc::Database>>)> {
    let mut attachments = Vec::new();
    for p in paths {
        let data = crate::files::read_capped(p, crate::files::DBC_MAX, "DBC file")
            .map_err(|e| usage(e.to_string()))?;
        let name = p.file_name().map_or_else(
            || p.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        attachments.push(AttachmentFile {
            name,
            media_type: "text/x-dbc".into(),
            data,
        });
    }
    let database = if paths.is_empty() {
        None
    } else {
        let db = crate::dbc::Database::load(paths, &crate::dbc::LoadOptions::default())
            .map_err(|e| usage(e.to_string()))?;
        Some(Arc::new(db))
    };
    Ok((attachments, database))
}

/// Opens each interface as CAN FD, or as classic when it is a classic interface (inside the
/// runtime). An interface that cannot be opened (none of that name, no SocketCAN in the
/// kernel) is a runtime failure (exit 1), as for `run` and `sim`.
fn open_buses(names: &[String]) -> anyhow::Result<Vec<SocketCanBus>> {
    let mut buses = Vec::new();
    for name in names {
        let opts = SocketCanOptions {
            fd: true,
            ..SocketCanOptions::default()
        };
        let bus = match SocketCanBus::open(name, &opts) {
            Ok(b) => b,
            // A classic interface (MTU 16) is recorded as classic.
            Err(crate::can::BusIoError::Io { .. }) => {
                SocketCanBus::open(name, &SocketCanOptions::default())?
            }
            Err(e) => return Err(e.into()),
        };
        buses.push(bus);
    }
    Ok(buses)
}

/// One task per bus, each handing every frame to the recorder; a task ends with its bus's
/// error.
fn spawn_readers(
    buses: Vec<SocketCanBus>,
    handle: &RecorderHandle,
    frames: &Arc<AtomicU64>,
) -> tokio::task::JoinSet<Result<(), String>> {
    let mut tasks: tokio::task::JoinSet<Result<(), String>> = tokio::task::JoinSet::new();
    for mut bus in buses {
        let h = handle.clone();
        let name: Arc<str> = Arc::from(bus.name());
        let frames = Arc::clone(frames);
        tasks.spawn(async move {
            loop {
                match bus.recv().await {
                    Ok(ev) => {
                        frames.fetch_add(1, Ordering::Relaxed);
                        h.frame(&name, &ev, SystemClock.now_ns());
                    }
                    Err(e) => return Err(e.to_string()),
                }
            }
        });
    }
    tasks
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_progress_is_hidden_when_stderr_is_not_a_terminal() {
        assert!(progress(Some(2.0), false).is_hidden());
        assert!(progress(None, false).is_hidden());
        assert_eq!(progress(Some(2.5), false).length(), Some(2500));
        assert_eq!(progress(None, false).length(), None);
    }
}
