//! `cangate monitor (--bus IFACE... | LOG | MCAP) [--dbc F...] [--rate X] [--once]`: a live
//! table of the traffic, like `cantools monitor` and python-can's `can.viewer`.
//!
//! One line per (bus, ID): the message name and its decoded signals with their units (from
//! the DBC files), the count, the rate, the period jitter (p99 − p50 of the period, see
//! [`crate::can::traffic`]), the age of the last frame, and its bytes with those that changed
//! in the last frame highlighted. A message whose last frame is older than 3× its median
//! period is flagged `STALE`. The header shows each bus's measured load and its error frames
//! (with the last TX/RX error counters an error frame reported).
//!
//! A log or MCAP file plays at its recorded pace (`--rate X`: X times as fast), and the ages are
//! on the recorded clock; at its end the table stays, marked `END`, until `q`. Keys: `/` edits
//! the filter (a substring of the name or the hex ID, or a glob with `*` and `?`; Enter applies
//! it, Esc drops it), space pauses (the table freezes, `PAUSED`; a file's playback stops too),
//! `c` clears the counts, `q`, Esc or Ctrl-C quits. The screen is restored on every way out
//! (`q`, Ctrl-C, SIGTERM/SIGHUP/SIGQUIT, a failing bus, an error, a panic).
//!
//! The live table needs a terminal on stdout and the `monitor` cargo feature (on by default);
//! `--once` prints one snapshot as text instead, for scripts and tests: the whole file read at
//! once (ages from its last frame), or one second of a bus.

use std::io::IsTerminal as _;
use std::path::PathBuf;
use std::time::Duration;

use super::usage;
use crate::can::BusEvent;
use crate::can::traffic::{IdTraffic, Traffic};
use crate::clock::{Clock, SystemClock};
use crate::dbc::Database;
use crate::exit;
use crate::record::logfile::{ReadError, read_frames};

#[cfg(feature = "monitor")]
mod tui;

/// A message is stale when its last frame is older than this many median periods.
pub const STALE_FACTOR: f64 = 3.0;
/// Periods kept per ID for the live figures.
const PERIOD_WINDOW: usize = 1024;

#[derive(clap::Args, Debug)]
pub struct MonitorArgs {
    /// A candump log or MCAP recording, played at its recorded pace.
    #[arg(
        value_name = "LOG|MCAP",
        required_unless_present = "bus",
        conflicts_with = "bus"
    )]
    pub input: Option<PathBuf>,
    /// Watch these SocketCAN interfaces instead (repeatable).
    #[arg(long, value_name = "IFACE")]
    pub bus: Vec<String>,
    /// DBC files: names and decoded signals.
    #[arg(long, value_name = "F")]
    pub dbc: Vec<PathBuf>,
    /// Play a file this many times as fast as recorded.
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// The nominal bit rate, for the load (bit/s).
    #[arg(long, default_value_t = 1_000_000)]
    pub bitrate: u32,
    /// The data-phase bit rate of CAN FD frames with BRS (bit/s; default: --bitrate).
    #[arg(long)]
    pub data_bitrate: Option<u32>,
    /// Print one snapshot of the table as text and exit (no terminal needed).
    #[arg(long)]
    pub once: bool,
}

/// Where the frames come from.
pub enum Feed {
    /// A file's events in time order, with their bus index, played on the recorded clock.
    File {
        events: Vec<(usize, BusEvent)>,
        next: usize,
        play: Playback,
    },
    /// Live buses: the receive tasks run on `rt` and hand events over `rx`.
    Live {
        rt: tokio::runtime::Runtime,
        rx: tokio::sync::mpsc::UnboundedReceiver<(usize, BusEvent)>,
        tasks: tokio::task::JoinSet<String>,
    },
}

/// The recorded clock of a file being played: `t_first + rate × (wall time not paused)`.
pub struct Playback {
    t_first: u64,
    rate: f64,
    played_ns: f64,
    since: Option<std::time::Instant>,
}

impl Playback {
    fn new(t_first: u64, rate: f64) -> Self {
        Playback {
            t_first,
            rate,
            played_ns: 0.0,
            since: Some(std::time::Instant::now()),
        }
    }

    /// The recorded time now.
    pub fn now_ns(&self) -> u64 {
        let running = self
            .since
            .map_or(0.0, |s| s.elapsed().as_nanos() as f64 * self.rate);
        self.t_first
            .saturating_add((self.played_ns + running).min(u64::MAX as f64) as u64)
    }

    /// Stops or resumes the clock.
    pub fn set_paused(&mut self, paused: bool) {
        match (paused, self.since) {
            (true, Some(s)) => {
                self.played_ns += s.elapsed().as_nanos() as f64 * self.rate;
                self.since = None;
            }
            (false, None) => self.since = Some(std::time::Instant::now()),
            _ => {}
        }
    }
}

/// What a [`Feed::pump`] found.
#[derive(Debug, PartialEq, Eq)]
pub enum Pumped {
    More,
    /// A file played to its end.
    End,
    /// A bus failed (its error).
    Failed(String),
}

impl Feed {
    /// Hands every event due by now to `traffic`; the time "now" for ages.
    pub fn pump(&mut self, traffic: &mut Traffic) -> (u64, Pumped) {
        match self {
            Feed::File { events, next, play } => {
                let now = play.now_ns();
                while let Some((bus, ev)) = events.get(*next) {
                    if ev.t_rx_ns() > now {
                        break;
                    }
                    traffic.push_at(*bus, ev);
                    *next += 1;
                }
                let state = if *next >= events.len() {
                    Pumped::End
                } else {
                    Pumped::More
                };
                (now, state)
            }
            Feed::Live { rt, rx, tasks } => {
                while let Ok((bus, ev)) = rx.try_recv() {
                    traffic.push_at(bus, &ev);
                }
                let failed = rt.block_on(async {
                    tokio::time::timeout(Duration::ZERO, tasks.join_next())
                        .await
                        .ok()
                        .flatten()
                });
                let state = match failed {
                    Some(r) => Pumped::Failed(r.unwrap_or_else(|e| e.to_string())),
                    None => Pumped::More,
                };
                (SystemClock.now_ns(), state)
            }
        }
    }

    /// Pauses a file's clock (live buses keep counting).
    pub fn set_paused(&mut self, paused: bool) {
        if let Feed::File { play, .. } = self {
            play.set_paused(paused);
        }
    }
}

/// What the monitor shows, and how.
pub struct View {
    pub traffic: Traffic,
    pub db: Option<Database>,
    pub source: String,
    pub filter: String,
}

/// One line of the table.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    pub bus: String,
    pub id: String,
    pub name: String,
    pub count: u64,
    pub rate_hz: f64,
    pub jitter_us: Option<f64>,
    pub age_s: f64,
    pub stale: bool,
    /// The bytes in hex, each with whether it changed in the last frame.
    pub data: Vec<(String, bool)>,
    /// `Signal=value unit, ...`
    pub signals: String,
}

/// Whether `text` matches `pattern`: a glob when it holds `*` or `?`, else a substring; both
/// ignore case.
pub fn matches(pattern: &str, text: &str) -> bool {
    let p: Vec<char> = pattern.to_lowercase().chars().collect();
    let t: Vec<char> = text.to_lowercase().chars().collect();
    if !p.iter().any(|&c| c == '*' || c == '?') {
        return text.to_lowercase().contains(&pattern.to_lowercase());
    }
    // Iterative glob with backtracking to the last '*'.
    let (mut i, mut j, mut star, mut mark) = (0, 0, None, 0);
    while j < t.len() {
        if i < p.len() && (p[i] == '?' || p[i] == t[j]) {
            i += 1;
            j += 1;
        } else if i < p.len() && p[i] == '*' {
            star = Some(i);
            mark = j;
            i += 1;
        } else if let Some(s) = star {
            i = s + 1;
            mark += 1;
            j = mark;
        } else {
            return false;
        }
    }
    p[i..].iter().all(|&c| c == '*')
}

impl View {
    /// The rows that pass the filter, at time `now_ns`.
    pub fn rows(&self, now_ns: u64) -> Vec<Row> {
        let mut decoded = self.db.as_ref().map(Database::new_decoded);
        let mut rows = Vec::new();
        for b in &self.traffic.buses {
            for e in b.ids.values() {
                let msg = self.db.as_ref().and_then(|d| d.message_by_id(e.id));
                let name = msg.map_or_else(String::new, |m| m.name.clone());
                let id = e.id.to_string();
                if !self.filter.is_empty()
                    && !matches(&self.filter, &name)
                    && !matches(&self.filter, &id)
                    && !matches(&self.filter, &format!("0x{id}"))
                {
                    continue;
                }
                let signals = match (msg, decoded.as_mut()) {
                    (Some(m), Some(d)) => signals_text(m, e, d),
                    _ => String::new(),
                };
                rows.push(row(&b.name, id, name, e, now_ns, signals));
            }
        }
        rows
    }

    /// The header lines: the source and, per bus, its load and error frames.
    pub fn header(&self, now_ns: u64, state: &str) -> Vec<String> {
        let filter = if self.filter.is_empty() {
            String::new()
        } else {
            format!("  filter: {}", self.filter)
        };
        let mut lines = vec![format!("cangate monitor: {}{state}{filter}", self.source)];
        for b in &self.traffic.buses {
            let counters = b
                .last_counters
                .map_or_else(String::new, |(tx, rx)| format!(", TEC {tx} REC {rx}"));
            let last = b
                .last_error
                .and_then(|e| e.state())
                .map_or_else(String::new, |s| format!(", last {s}"));
            lines.push(format!(
                "{}: load {:.2} % at {} bit/s, {} frames, {} error frames{counters}{last}",
                b.name,
                b.load_pct(now_ns.max(b.last_ns)),
                self.traffic.opts.bitrate,
                b.frames,
                b.error_frames
            ));
        }
        lines
    }
}

fn row(bus: &str, id: String, name: String, e: &IdTraffic, now: u64, signals: String) -> Row {
    let changed = e.changed;
    Row {
        bus: bus.to_string(),
        id,
        name,
        count: e.count,
        rate_hz: e.rate_hz(),
        jitter_us: e.period_stats().map(|p| p.jitter_us),
        age_s: e.age_s(now),
        stale: e.is_stale(now, STALE_FACTOR),
        data: e
            .last_data()
            .iter()
            .enumerate()
            .map(|(i, b)| (format!("{b:02X}"), i < 64 && changed >> i & 1 != 0))
            .collect(),
        signals,
    }
}

/// The decoded signals of the last frame: `Name=value unit`, comma-separated.
fn signals_text(m: &crate::dbc::Message, e: &IdTraffic, d: &mut crate::dbc::Decoded) -> String {
    if let Err(err) = m.decode(e.last_data(), d) {
        return format!("({err})");
    }
    let mut out = Vec::new();
    for (s, v) in m.signals().iter().zip(d.values()) {
        if !v.present {
            continue;
        }
        let unit = if s.unit.is_empty() {
            String::new()
        } else {
            format!(" {}", s.unit)
        };
        out.push(format!("{}={}{unit}", s.name, short(v.value)));
    }
    out.join(", ")
}

/// A value as the table shows it: integers whole, floats to 6 decimals without trailing
/// zeros.
fn short(v: crate::dbc::Value) -> String {
    match v {
        crate::dbc::Value::Int(i) => i.to_string(),
        crate::dbc::Value::Float(x) if x.is_finite() => {
            let t = format!("{x:.6}");
            let t = t.trim_end_matches('0').trim_end_matches('.');
            if t == "-0" { "0".into() } else { t.into() }
        }
        crate::dbc::Value::Float(x) => x.to_string(),
    }
}

/// The column titles of the table.
pub const COLUMNS: &str = "BUS      ID       NAME                  COUNT   RATE Hz  JITTER µs   AGE s FLAG  DATA / SIGNALS";

/// A row's columns before its data, as the table prints them.
pub fn row_prefix(r: &Row) -> String {
    let jitter = r
        .jitter_us
        .map_or_else(|| "-".to_string(), |j| format!("{j:.1}"));
    let mut name = r.name.clone();
    if name.chars().count() > 20 {
        name = name.chars().take(19).collect::<String>() + "…";
    }
    format!(
        "{:<8} {:<8} {:<20} {:>7} {:>9.1} {:>10} {:>7.3} {:<5} ",
        r.bus,
        r.id,
        name,
        r.count,
        r.rate_hz,
        jitter,
        r.age_s,
        if r.stale { "STALE" } else { "" }
    )
}

/// The whole table as plain text (`--once`).
pub fn snapshot(view: &View, now_ns: u64, state: &str) -> String {
    let mut s = view.header(now_ns, state).join("\n");
    s.push('\n');
    s.push_str(COLUMNS);
    s.push('\n');
    for r in view.rows(now_ns) {
        let data: Vec<&str> = r.data.iter().map(|(h, _)| h.as_str()).collect();
        s.push_str(&row_prefix(&r));
        s.push_str(&data.join(" "));
        if !r.signals.is_empty() {
            s.push_str("  ");
            s.push_str(&r.signals);
        }
        s.push('\n');
    }
    s
}

pub fn run(args: &MonitorArgs) -> anyhow::Result<u8> {
    if !args.rate.is_finite() || args.rate <= 0.0 {
        return Err(usage(format!(
            "--rate must be a positive number, not {}",
            args.rate
        )));
    }
    for b in &args.bus {
        super::check_bus_name(b)?;
    }
    let mut opts = super::stats::traffic_options(args.bitrate, args.data_bitrate)?;
    opts.period_window = Some(PERIOD_WINDOW);
    if !args.once && !std::io::stdout().is_terminal() {
        return Err(usage(
            "stdout is not a terminal: cangate monitor draws a live table there; \
             --once prints one snapshot as text instead",
        ));
    }
    if !args.once && !cfg!(feature = "monitor") {
        return Err(usage(
            "this cangate was built without the `monitor` feature, which draws the live table: \
             rebuild with `cargo install --path . --features monitor` (it is on by default), \
             or use --once for one snapshot as text",
        ));
    }
    let db = super::stats::load_dbc(&args.dbc)?;
    let mut traffic = Traffic::new(opts);
    let (feed, damaged) = open_feed(args, &mut traffic)?;
    let source = match &args.input {
        Some(p) => p.display().to_string(),
        None => args.bus.join(","),
    };
    let mut view = View {
        traffic,
        db,
        source,
        filter: String::new(),
    };
    let code = if args.once {
        once(feed, &mut view)?
    } else {
        live_table(feed, &mut view)?
    };
    if let (Some(p), Some(r)) = (&args.input, &damaged)
        && super::stats::report_errors(p, r)
    {
        return Ok(exit::RUNTIME);
    }
    Ok(code)
}

#[cfg(feature = "monitor")]
fn live_table(feed: Feed, view: &mut View) -> anyhow::Result<u8> {
    tui::run(feed, view)
}

#[cfg(not(feature = "monitor"))]
fn live_table(_feed: Feed, _view: &mut View) -> anyhow::Result<u8> {
    Err(usage("built without the `monitor` feature"))
}

/// `--once`: the file read whole, or one second of the buses, printed once.
fn once(mut feed: Feed, view: &mut View) -> anyhow::Result<u8> {
    let (now, code) = match &mut feed {
        Feed::File { events, .. } => {
            for (bus, ev) in events.iter() {
                view.traffic.push_at(*bus, ev);
            }
            (view.traffic.last_ns(), exit::OK)
        }
        Feed::Live { .. } => {
            std::thread::sleep(Duration::from_secs(1));
            match feed.pump(&mut view.traffic) {
                (now, Pumped::Failed(e)) => {
                    eprintln!("error: {e}");
                    (now, exit::RUNTIME)
                }
                (now, _) => (now, exit::OK),
            }
        }
    };
    super::emit(&snapshot(view, now, ""))?;
    Ok(code)
}

/// The feed of `args`: a file read whole into time order (with what it had to skip), or the
/// buses opened with their receive tasks started.
fn open_feed(
    args: &MonitorArgs,
    traffic: &mut Traffic,
) -> anyhow::Result<(Feed, Option<crate::record::logfile::ReadReport>)> {
    if let Some(path) = &args.input {
        let mut events = Vec::new();
        let report = read_frames(path, |bus, ev, t| {
            events.push((traffic.bus_index(bus), super::stats::stamped(ev, t)));
            Ok::<(), std::convert::Infallible>(())
        })
        .map_err(|e| match e {
            ReadError::Input(i) => super::convert::input_err(i),
            ReadError::Stopped { source, .. } => match source {},
        })?;
        events.sort_by_key(|(_, ev)| ev.t_rx_ns());
        let t_first = events.first().map_or(0, |(_, ev)| ev.t_rx_ns());
        let feed = Feed::File {
            events,
            next: 0,
            play: Playback::new(t_first, args.rate),
        };
        return Ok((feed, Some(report)));
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    let tasks = rt.block_on(async {
        let mut buses = Vec::new();
        for n in &args.bus {
            traffic.bus_index(n);
            buses.push(super::stats::open_bus(n)?);
        }
        anyhow::Ok(super::stats::spawn_receivers(buses, &tx))
    })?;
    Ok((Feed::Live { rt, rx, tasks }, None))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filters_are_substrings_or_globs_ignoring_case() {
        assert!(matches("enc", "Encoder_J1"));
        assert!(matches("Encoder_J?", "encoder_j1"));
        assert!(matches("*_J2", "DriveCmd_J2"));
        assert!(!matches("*_J2", "DriveCmd_J3"));
        assert!(matches("2*1", "201"));
        assert!(!matches("enc*x", "Encoder_J1"));
        assert!(matches("", "anything"));
    }

    #[test]
    fn the_playback_clock_stops_while_paused() {
        let mut p = Playback::new(1_000, 1.0);
        p.set_paused(true);
        let a = p.now_ns();
        std::thread::sleep(Duration::from_millis(5));
        assert_eq!(p.now_ns(), a);
        p.set_paused(false);
        std::thread::sleep(Duration::from_millis(2));
        assert!(p.now_ns() > a);
    }
}
