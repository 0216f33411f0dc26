//! `cangate stats LOG|MCAP|--bus IFACE... [--dbc F...] [--bitrate B] [--data-bitrate D]
//! [--duration S] [--json]`: per (bus, ID) count, message name, period p50/p99, jitter, gaps,
//! DLC changes and the measured bus load, from a candump log, a cangate MCAP recording or live
//! SocketCAN interfaces (for `--duration S`, or until Ctrl-C, SIGTERM, SIGHUP or SIGQUIT).
//!
//! The figures are those of [`crate::can::traffic`]: the jitter is p99 − p50 of the period,
//! a gap is a period longer than twice the median, and the load is the frames' time on the
//! wire (classic frames at their exact stuffed length, FD frames at their worst case) over the
//! time span: the first to the last frame of the bus for a file, the listening time live.
//!
//! Exit: 0; 2 for bad usage, a DBC that does not load, or an input that is not a log or MCAP;
//! 1 for a damaged input (each bad line or record is reported as `error: LOG: line N: what`,
//! and the figures of what could be read are still printed) or a bus that cannot be opened
//! or fails.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Duration;

use serde_json::{Value, json};

use super::convert::input_err;
use super::usage;
use crate::can::socketcan::{SocketCanBus, SocketCanOptions};
use crate::can::traffic::{IdTraffic, Traffic, TrafficOptions};
use crate::can::{BusEvent, CanBus};
use crate::clock::{Clock, SystemClock};
use crate::dbc::{Database, LoadOptions};
use crate::exit;
use crate::record::logfile::{ReadError, ReadReport, read_frames};

#[derive(clap::Args, Debug)]
pub struct StatsArgs {
    /// A candump log (`candump -l`) or a cangate MCAP recording.
    #[arg(
        value_name = "LOG|MCAP",
        required_unless_present = "bus",
        conflicts_with = "bus"
    )]
    pub input: Option<PathBuf>,
    /// Listen on these SocketCAN interfaces instead (repeatable).
    #[arg(long, value_name = "IFACE")]
    pub bus: Vec<String>,
    /// DBC files: the message names.
    #[arg(long, value_name = "F")]
    pub dbc: Vec<PathBuf>,
    /// The nominal bit rate, for the load (bit/s).
    #[arg(long, default_value_t = 1_000_000)]
    pub bitrate: u32,
    /// The data-phase bit rate of CAN FD frames with BRS (bit/s; default: --bitrate).
    #[arg(long)]
    pub data_bitrate: Option<u32>,
    /// With --bus: listen this many seconds (default: until Ctrl-C).
    #[arg(long, value_name = "S", requires = "bus")]
    pub duration: Option<f64>,
    /// One JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &StatsArgs) -> anyhow::Result<u8> {
    let opts = traffic_options(args.bitrate, args.data_bitrate)?;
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
    let db = load_dbc(&args.dbc)?;
    let mut traffic = Traffic::new(opts);
    let (source, spans, code) = match &args.input {
        Some(path) => {
            let report = read_into(path, &mut traffic)?;
            let damaged = report_errors(path, &report);
            let spans = traffic.buses.iter().map(|b| b.span_ns(b.last_ns)).collect();
            let code = if damaged { exit::RUNTIME } else { exit::OK };
            (path.display().to_string(), spans, code)
        }
        None => {
            let (span, err) = listen(&args.bus, args.duration, &mut traffic)?;
            if let Some(e) = &err {
                eprintln!("error: {e}");
            }
            let spans = vec![span; traffic.buses.len()];
            let code = if err.is_some() {
                exit::RUNTIME
            } else {
                exit::OK
            };
            (args.bus.join(","), spans, code)
        }
    };
    let text = if args.json {
        let mut s = serde_json::to_string(&to_json(&source, &traffic, &spans, db.as_ref()))?;
        s.push('\n');
        s
    } else {
        to_table(&traffic, &spans, db.as_ref())
    };
    super::emit(&text)?;
    Ok(code)
}

/// `--bitrate` and `--data-bitrate` checked.
pub(crate) fn traffic_options(
    bitrate: u32,
    data_bitrate: Option<u32>,
) -> anyhow::Result<TrafficOptions> {
    if bitrate == 0 {
        return Err(usage("--bitrate must be at least 1 bit/s"));
    }
    if data_bitrate == Some(0) {
        return Err(usage("--data-bitrate must be at least 1 bit/s"));
    }
    Ok(TrafficOptions {
        bitrate,
        data_bitrate: data_bitrate.unwrap_or(bitrate),
        period_window: None,
    })
}

/// The DBC files, merged (none: no names); a DBC that does not load is bad usage.
pub(crate) fn load_dbc(paths: &[PathBuf]) -> anyhow::Result<Option<Database>> {
    if paths.is_empty() {
        return Ok(None);
    }
    let db = Database::load(paths, &LoadOptions::default()).map_err(|e| usage(e.to_string()))?;
    Ok(Some(db))
}

/// Reads every event of a log or MCAP file into `traffic`.
fn read_into(path: &std::path::Path, traffic: &mut Traffic) -> anyhow::Result<ReadReport> {
    read_frames(path, |bus, ev, t| {
        traffic.push(bus, &stamped(ev, t));
        Ok::<(), std::convert::Infallible>(())
    })
    .map_err(|e| match e {
        ReadError::Input(i) => input_err(i),
        ReadError::Stopped { source, .. } => match source {},
    })
}

/// The event with `t_ns` as its timestamp when it has none of its own.
pub(crate) fn stamped(ev: &BusEvent, t_ns: u64) -> BusEvent {
    if ev.t_rx_ns() != 0 {
        return *ev;
    }
    match ev {
        BusEvent::Frame(f) => BusEvent::Frame(f.with_timestamp(t_ns)),
        BusEvent::Error(e) => BusEvent::Error(e.with_timestamp(t_ns)),
    }
}

/// Reports each problem of a read on stderr as `error: FILE: line N: what`; whether any.
pub(crate) fn report_errors(path: &std::path::Path, report: &ReadReport) -> bool {
    for d in &report.damage {
        eprintln!("error: {}: {d}", path.display());
    }
    let more = report.damage_count - report.damage.len() as u64;
    if more > 0 {
        eprintln!("error: {}: {more} more problems not shown", path.display());
    }
    report.damage_count > 0
}

/// Opens a SocketCAN interface for listening (error frames on): as CAN FD, or classic when
/// the interface is classic. A missing interface or SocketCAN is a runtime failure (exit 1).
pub(crate) fn open_bus(name: &str) -> anyhow::Result<SocketCanBus> {
    let fd = SocketCanOptions {
        fd: true,
        ..SocketCanOptions::default()
    };
    match SocketCanBus::open(name, &fd) {
        Ok(b) => Ok(b),
        Err(crate::can::BusIoError::Io { .. }) => {
            Ok(SocketCanBus::open(name, &SocketCanOptions::default())?)
        }
        Err(e) => Err(e.into()),
    }
}

/// Spawns one receive task per bus, each sending `(bus index, event)` (stamped with the wall
/// clock when the kernel gave no time) into `tx`; a task ends with its bus's error.
pub(crate) fn spawn_receivers(
    buses: Vec<SocketCanBus>,
    tx: &tokio::sync::mpsc::UnboundedSender<(usize, BusEvent)>,
) -> tokio::task::JoinSet<String> {
    let mut tasks = tokio::task::JoinSet::new();
    for (i, mut bus) in buses.into_iter().enumerate() {
        let tx = tx.clone();
        tasks.spawn(async move {
            loop {
                match bus.recv().await {
                    Ok(ev) => {
                        if tx.send((i, stamped(&ev, SystemClock.now_ns()))).is_err() {
                            return String::new();
                        }
                    }
                    Err(e) => return format!("{}: {e}", bus.name()),
                }
            }
        });
    }
    tasks
}

/// Listens on `names` until `duration` or a stop signal; the time listened (ns) and the
/// error of a bus that failed.
fn listen(
    names: &[String],
    duration: Option<f64>,
    traffic: &mut Traffic,
) -> anyhow::Result<(u64, Option<String>)> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let mut buses = Vec::new();
        for n in names {
            traffic.bus_index(n);
            buses.push(open_bus(n)?);
        }
        let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
        let mut tasks = spawn_receivers(buses, &tx);
        drop(tx);
        let t0 = SystemClock.now_ns();
        let sleep = async {
            match duration {
                Some(d) => tokio::time::sleep(Duration::from_secs_f64(d)).await,
                None => std::future::pending::<()>().await,
            }
        };
        tokio::pin!(sleep);
        let signal = super::shutdown_signal();
        tokio::pin!(signal);
        let err = loop {
            tokio::select! {
                Some((i, ev)) = rx.recv() => traffic.push_at(i, &ev),
                () = &mut sleep => break None,
                _ = &mut signal => break None,
                Some(r) = tasks.join_next() => break r.ok().filter(|e| !e.is_empty()),
            }
        };
        let span = SystemClock.now_ns().saturating_sub(t0);
        tasks.abort_all();
        while let Ok((i, ev)) = rx.try_recv() {
            traffic.push_at(i, &ev);
        }
        Ok((span, err))
    })
}

fn pct(wire_ns: f64, span_ns: u64) -> f64 {
    if span_ns == 0 {
        0.0
    } else {
        100.0 * wire_ns / span_ns as f64
    }
}

/// The message name of the ID, from the DBC.
fn name_of<'a>(db: Option<&'a Database>, e: &IdTraffic) -> Option<&'a str> {
    db.and_then(|d| d.message_by_id(e.id))
        .map(|m| m.name.as_str())
}

/// Rounds to 3 decimals (JSON figures in µs and %).
fn r3(x: f64) -> f64 {
    (x * 1e3).round() / 1e3
}

fn id_json(e: &IdTraffic, span: u64, db: Option<&Database>) -> Value {
    let period = e.period_stats().map(|p| {
        json!({"n": p.n, "min": r3(p.min_us), "p50": r3(p.p50_us), "p99": r3(p.p99_us),
               "max": r3(p.max_us)})
    });
    let p = e.period_stats();
    json!({
        "id": e.id.raw(),
        "id_hex": e.id.to_string(),
        "ext": e.id.is_extended(),
        "name": name_of(db, e),
        "count": e.count,
        "rate_hz": r3(e.rate_hz()),
        "dlc": e.len,
        "dlc_changes": e.dlc_changes,
        "period_us": period,
        "jitter_us": p.map(|p| r3(p.jitter_us)),
        "gaps": p.map_or(0, |p| p.gaps),
        "out_of_order": e.out_of_order,
        "wire_bits": e.wire_bits,
        "load_pct": r3(pct(e.wire_ns, span)),
    })
}

/// The `--json` object.
pub fn to_json(source: &str, t: &Traffic, spans: &[u64], db: Option<&Database>) -> Value {
    let buses: Vec<Value> = t
        .buses
        .iter()
        .zip(spans)
        .map(|(b, &span)| {
            let ids: Vec<Value> = b.ids.values().map(|e| id_json(e, span, db)).collect();
            json!({
                "bus": b.name,
                "frames": b.frames,
                "error_frames": b.error_frames,
                "span_s": span as f64 / 1e9,
                "load_pct": r3(pct(b.wire_ns, span)),
                "ids": ids,
            })
        })
        .collect();
    json!({
        "source": source,
        "bitrate": t.opts.bitrate,
        "data_bitrate": t.opts.data_bitrate,
        "jitter": "p99 - p50 of the period",
        "buses": buses,
    })
}

/// The plain-text table.
pub fn to_table(t: &Traffic, spans: &[u64], db: Option<&Database>) -> String {
    let mut s = String::new();
    for (b, &span) in t.buses.iter().zip(spans) {
        let _ = writeln!(
            s,
            "{}: {} frames, {} error frames over {:.3} s; load {:.2} % at {} bit/s",
            b.name,
            b.frames,
            b.error_frames,
            span as f64 / 1e9,
            pct(b.wire_ns, span),
            t.opts.bitrate
        );
        let _ = writeln!(
            s,
            "  {:>8} {:<24} {:>8} {:>9} {:>10} {:>10} {:>10} {:>5} {:>4} {:>4} {:>7}",
            "ID",
            "NAME",
            "COUNT",
            "RATE Hz",
            "P50 µs",
            "P99 µs",
            "JITTER µs",
            "GAPS",
            "DLC",
            "DLC±",
            "LOAD %"
        );
        for e in b.ids.values() {
            let p = e.period_stats();
            let f = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{v:.1}"));
            let _ = writeln!(
                s,
                "  {:>8} {:<24} {:>8} {:>9.2} {:>10} {:>10} {:>10} {:>5} {:>4} {:>4} {:>7.3}",
                e.id.to_string(),
                name_of(db, e).unwrap_or("-"),
                e.count,
                e.rate_hz(),
                f(p.map(|p| p.p50_us)),
                f(p.map(|p| p.p99_us)),
                f(p.map(|p| p.jitter_us)),
                p.map_or(0, |p| p.gaps),
                e.len,
                e.dlc_changes,
                pct(e.wire_ns, span)
            );
        }
    }
    s.push_str("jitter: p99 − p50 of the period; a gap: a period over twice the median\n");
    s
}
