//! `cangate replay F.mcap|F.log [--bus IFACE | --map A=B...] [--rate X] [--loop N]
//! [--filter ID:MASK]... [--start S] [--end S]`: recorded frames onto SocketCAN buses, at
//! their recorded times scaled by `--rate`, scheduled on absolute deadlines.

use std::path::PathBuf;
use std::sync::Arc;

use super::convert::{input_err, report_damage};
use super::{parse_filter, progress_bar, usage};
use crate::can::socketcan::{SocketCanBus, SocketCanOptions};
use crate::can::{BusIoError, Frame};
use crate::exit;
use crate::record::logfile::{ReadError, read_frames};
use crate::record::replay::{Recording, ReplayOptions, ReplaySink, ReplaySummary, replay};

#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// The recording: a candump log or an MCAP file.
    pub input: PathBuf,
    /// Send every recorded bus's frames onto this interface.
    #[arg(long, conflicts_with = "map")]
    pub bus: Option<String>,
    /// Send recorded bus A's frames onto interface B (repeatable); unmapped buses are skipped.
    /// Without --bus or --map, each bus goes to the interface of the same name.
    #[arg(long, value_name = "A=B")]
    pub map: Vec<String>,
    /// Speed factor: 2 plays twice as fast, 0.5 half as fast, 0 as fast as possible.
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// Play the recording this many times.
    #[arg(long = "loop", default_value_t = 1)]
    pub loops: u32,
    /// Only frames passing ID:MASK (hex; repeatable; `~ID:MASK` inverts).
    #[arg(long, value_name = "ID:MASK")]
    pub filter: Vec<String>,
    /// Start this many seconds after the first frame.
    #[arg(long)]
    pub start: Option<f64>,
    /// Stop this many seconds after the first frame.
    #[arg(long)]
    pub end: Option<f64>,
    /// DBC files: the live view (--live) also serves the frames they describe decoded.
    #[arg(long, requires = "live")]
    pub dbc: Vec<PathBuf>,
    #[command(flatten)]
    pub live: super::live::LiveArgs,
}

/// Recorded bus index → open interface.
struct Buses {
    route: Vec<Option<usize>>,
    out: Vec<SocketCanBus>,
    /// The live view's feed and the recorded buses' names (`--live`).
    live: Option<(crate::record::recorder::RecorderHandle, Vec<Arc<str>>)>,
}

impl ReplaySink for Buses {
    fn send(&mut self, bus: u16, frame: &Frame) -> Result<bool, BusIoError> {
        match self.route.get(usize::from(bus)).copied().flatten() {
            Some(i) => {
                self.out[i].try_send(frame)?;
                if let Some((h, names)) = &self.live
                    && let Some(name) = names.get(usize::from(bus))
                {
                    use crate::clock::Clock as _;
                    let now = crate::clock::SystemClock.now_ns();
                    let ev = crate::can::BusEvent::Frame(frame.with_timestamp(now));
                    h.frame_dir(name, &ev, crate::record::raw_json::Direction::Tx, now);
                }
                Ok(true)
            }
            None => Ok(false),
        }
    }
}

/// Prints a replay summary.
pub fn print_summary(s: &ReplaySummary) {
    println!(
        "replayed {} frames in {:.3} s (scheduled {:.3} s); skipped {}; error frames not sent {}; TX-full retries {}",
        s.sent, s.wall_s, s.scheduled_s, s.skipped, s.error_frames, s.tx_full_retries
    );
    println!(
        "timing error p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs; end-of-log drift {:.1} µs (median of the last 100 frames; the last frame {:.1} µs)",
        s.error_p50_us, s.error_p99_us, s.error_max_us, s.end_drift_us, s.last_frame_us
    );
}

pub fn run(args: &ReplayArgs) -> anyhow::Result<u8> {
    if !args.rate.is_finite() || args.rate < 0.0 {
        return Err(usage(format!(
            "--rate must be a finite number ≥ 0, not {}",
            args.rate
        )));
    }
    if args.loops == 0 {
        return Err(usage("--loop must be at least 1"));
    }
    if let (Some(s), Some(e)) = (args.start, args.end)
        && e <= s
    {
        return Err(usage(format!("--end {e} is not after --start {s}")));
    }
    let filters = args
        .filter
        .iter()
        .map(|f| parse_filter(f))
        .collect::<Result<Vec<_>, _>>()
        .map_err(usage)?;
    let maps = parse_maps(&args.map)?;
    super::live::checked_addr(&args.live)?;
    let (_, database) = super::record::load_dbc(&args.dbc)?;
    let mut rec = Recording::default();
    let report = read_frames(&args.input, |bus, ev, t| {
        rec.push(bus, ev, t);
        Ok::<(), std::convert::Infallible>(())
    })
    .map_err(|e| match e {
        ReadError::Input(i) => input_err(i),
        ReadError::Stopped { source, .. } => match source {},
    })?;
    let damaged = report_damage(&args.input, &report);

    // The live view's runtime is its own: started, and stopped, outside this one.
    let live = super::live::Live::start(&args.live, database, None, &[])?;
    // Route each recorded bus to an interface, opening each interface once.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let guard = rt.enter();
    let mut sink = open_routes(args, &maps, &rec)?;
    sink.live = live.as_ref().and_then(|l| {
        let h = super::live::handle(None, Some(&l.tee()))?;
        Some((h, rec.buses.iter().map(|b| Arc::from(b.as_str())).collect()))
    });
    let opts = ReplayOptions {
        rate: args.rate,
        loops: args.loops,
        start_s: args.start,
        end_s: args.end,
        filters,
    };
    let pb = progress_bar(0, "replaying");
    let summary = replay(&rec, &opts, &mut sink, |done, total| {
        pb.set_length(total);
        pb.set_position(done);
    })?;
    pb.finish_and_clear();
    print_summary(&summary);
    drop(sink);
    drop(guard);
    if let Some(l) = live {
        println!("{}", l.finish().line());
    }
    Ok(if damaged { exit::RUNTIME } else { exit::OK })
}

/// The `--map A=B` pairs.
fn parse_maps(map: &[String]) -> anyhow::Result<Vec<(String, String)>> {
    let mut maps = Vec::new();
    for m in map {
        let (a, b) = m
            .split_once('=')
            .ok_or_else(|| usage(format!("--map '{m}': expected RECORDED=IFACE")))?;
        maps.push((a.to_string(), b.to_string()));
    }
    Ok(maps)
}

/// Routes each recorded bus to an interface (`--bus`, `--map` or its own name), opening each
/// interface once, as CAN FD when an FD frame is routed to it (inside the runtime).
fn open_routes(
    args: &ReplayArgs,
    maps: &[(String, String)],
    rec: &Recording,
) -> anyhow::Result<Buses> {
    let mut names: Vec<String> = Vec::new();
    let mut route = Vec::new();
    for (idx, recorded) in rec.buses.iter().enumerate() {
        let target = match (&args.bus, maps.is_empty()) {
            (Some(b), _) => Some(b.clone()),
            (None, true) => Some(recorded.clone()),
            (None, false) => maps
                .iter()
                .find(|(a, _)| a == recorded)
                .map(|(_, b)| b.clone()),
        };
        route.push(target.map(|t| match names.iter().position(|n| *n == t) {
            Some(i) => i,
            None => {
                names.push(t);
                names.len() - 1
            }
        }));
        let _ = idx;
    }
    let mut out = Vec::new();
    for (i, name) in names.iter().enumerate() {
        let fd = rec
            .items
            .iter()
            .any(|it| route[usize::from(it.bus)] == Some(i) && it.frame.is_fd());
        let opts = SocketCanOptions {
            fd,
            error_frames: false,
            ..SocketCanOptions::default()
        };
        out.push(SocketCanBus::open(name, &opts)?);
    }
    Ok(Buses {
        route,
        out,
        live: None,
    })
}
