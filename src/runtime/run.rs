//! `run`: the gateway wired to real buses, threads and a clock.
//!
//! - One tokio task per bus receives (`recv_shared`) and hands every event, stamped, to the
//!   control thread through a bounded channel (`try_send`: a full channel is counted, never
//!   waited on, and the frame recorded as dropped).
//! - When recording, the control thread calls the gateway through a [`Journal`], so the
//!   recording holds the gateway's inputs and outputs in the order they happened (what resim
//!   re-runs), and once a second the loop's wall-clock timing.
//! - The control thread (the caller's) owns the [`Gateway`]. Between deadlines it blocks on the
//!   channel, so a frame is decoded and checked by the safety supervisor as it arrives and a stop
//!   goes out at once; at each absolute deadline ([`Periodic`]) it ticks. Frames are sent from
//!   this thread without waiting (`try_send` on SocketCAN, `send_now` on the in-process bus).
//! - With `interface = "sim"` the simulated robot runs on a thread of its own on the in-process
//!   bus.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{RecvTimeoutError, TrySendError, sync_channel};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail};
use serde::Serialize;

use super::gateway::{Gateway, Phase, Tx};
use super::histogram::Histogram;
use super::journal::{Journal, WAIT_FOR_RESET_KEY, recording_options};
use super::periodic::Periodic;
use crate::can::socketcan::{SocketCanBus, SocketCanOptions};
use crate::can::virtual_bus::{NodeOptions, VirtualBus, VirtualNode};
use crate::can::{BusEvent, BusIoError, Frame};
use crate::clock::{Clock, SystemClock};
use crate::config::{Interface, Loaded};
use crate::record::raw_json::Direction;
use crate::record::recorder::Recorder;
use crate::safety::FaultClass;
use crate::sim::SimRobot;
use crate::sim::runner::{VirtualPort, run_realtime};

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Stop after this long (controlled stop), s; default: when the trajectory is done.
    pub duration_s: Option<f64>,
    /// Faults for the simulated robot (DESIGN.md's SPEC grammar).
    pub faults: Vec<String>,
    /// Record every frame into this MCAP file.
    pub record: Option<PathBuf>,
    /// The control loop spins this long before each deadline, µs.
    pub spin_us: u64,
    /// Seed of the simulated robot's noise.
    pub seed: u64,
    /// Print a live status line to stderr.
    pub status_line: bool,
    /// Give up when the robot has not started moving this long after start, s.
    pub startup_timeout_s: f64,
    /// After a stop, wait for an operator reset (a line `r` on stdin) instead of ending.
    pub wait_for_reset: bool,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            duration_s: None,
            faults: Vec::new(),
            record: None,
            spin_us: 200,
            seed: 1,
            status_line: false,
            startup_timeout_s: 5.0,
            wait_for_reset: false,
        }
    }
}

/// Jitter figures, µs.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Jitter {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// Frames of one bus.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct BusFrames {
    pub rx: u64,
    pub tx: u64,
    pub tx_full: u64,
    pub errors: u64,
    /// Received frames the control thread could not take in time (channel full).
    pub rx_dropped: u64,
    /// Frames per second, received and sent, over the run.
    pub frames_per_s: f64,
    /// Bus load of those frames, % of the bit rate (worst-case bit stuffing).
    pub load_pct: f64,
}

/// One stop.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StopSummary {
    pub t_s: f64,
    pub cause: String,
    pub category: u8,
    /// From the violating frame's receive time to the first stop frame handed to the bus, µs.
    pub latency_us: f64,
}

/// What `cangate run` prints at the end (and writes with `--summary-json`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Summary {
    pub duration_s: f64,
    pub tracking_rms_rad: Vec<f64>,
    pub tracking_max_rad: Vec<f64>,
    /// Lateness of each control tick past its deadline.
    pub jitter_us: Jitter,
    /// Control step compute time.
    pub compute_us: Jitter,
    pub overruns: u64,
    pub frames: BTreeMap<String, BusFrames>,
    pub stops: Vec<StopSummary>,
    /// E2E and plausibility faults the device layer reported.
    pub device_faults: u64,
    /// Times an input stream went stale.
    pub stale_events: u64,
    /// `completed`, `protective_stop`, `emergency_stop`, or `not_started` (ended before the
    /// drives were enabled).
    pub result: String,
}

impl Summary {
    /// The exit code DESIGN.md gives this outcome: 0, 3 (protective stop) or 4 (emergency).
    pub fn exit_code(&self) -> u8 {
        match self.result.as_str() {
            "emergency_stop" => crate::exit::EMERGENCY_STOP,
            "protective_stop" => crate::exit::PROTECTIVE_STOP,
            "not_started" => crate::exit::RUNTIME,
            _ => crate::exit::OK,
        }
    }
}

fn jitter(h: &Histogram) -> Jitter {
    let us = |ns: u64| ns as f64 / 1e3;
    Jitter {
        p50: us(h.quantile_ns(0.5)),
        p99: us(h.quantile_ns(0.99)),
        max: us(h.max_ns()),
    }
}

/// Where the control thread's frames go.
struct Out {
    virt: Option<Arc<VirtualNode>>,
    sockets: Vec<Option<Arc<SocketCanBus>>>,
}

impl Tx for Out {
    fn send(&mut self, bus: usize, frame: &Frame) -> Result<(), BusIoError> {
        match (&self.virt, self.sockets.get(bus).and_then(Option::as_ref)) {
            (_, Some(s)) => s.try_send(frame),
            (Some(v), None) => v.send_now(frame),
            (None, None) => Err(BusIoError::Closed(format!("bus {bus}"))),
        }
    }
}

/// The gateway, called through its journal when recording.
struct Driven {
    gw: Gateway,
    journal: Option<Journal>,
}

impl Driven {
    fn on_event(&mut self, bus: usize, ev: &BusEvent, now: u64, tx: &mut Out) {
        match &mut self.journal {
            Some(j) => j.on_event(&mut self.gw, bus, ev, now, tx),
            None => self.gw.on_event(bus, ev, now, tx),
        }
    }

    fn tick(&mut self, now: u64, tx: &mut Out) {
        match &mut self.journal {
            Some(j) => j.tick(&mut self.gw, now, tx),
            None => self.gw.tick(now, tx),
        }
    }

    fn set_overrun(&mut self, now: u64) {
        match &mut self.journal {
            Some(j) => j.set_overrun(&mut self.gw, now),
            None => self.gw.set_overrun(),
        }
    }

    fn reset(&mut self, now: u64) -> Result<(), String> {
        match &mut self.journal {
            Some(j) => j.reset(&mut self.gw, now),
            None => self.gw.reset(now),
        }
    }

    fn request_shutdown(&mut self, now: u64) {
        match &mut self.journal {
            Some(j) => j.request_shutdown(&mut self.gw, now),
            None => self.gw.request_shutdown(),
        }
    }
}

/// Runs the gateway for `loaded` until the trajectory is done, `duration_s` passes, a stop
/// ends the run, or `stop` is set (Ctrl-C: a controlled stop).
pub fn run(loaded: &Loaded, opts: &RunOptions, stop: Arc<AtomicBool>) -> anyhow::Result<Summary> {
    let cfg = &loaded.file;
    let db = Arc::new(loaded.database()?);
    let model: Arc<dyn crate::model::RobotModel> = Arc::from(cfg.model.build(loaded.base_dir())?);
    let mut gw = Gateway::new(cfg, &db, model)?;
    gw.set_wait_for_reset(opts.wait_for_reset);
    // The operator's reset key: a line `r` (or `reset`) on stdin.
    let reset_asked = Arc::new(AtomicBool::new(false));
    if opts.wait_for_reset {
        let r = reset_asked.clone();
        std::thread::Builder::new()
            .name("reset-key".into())
            .spawn(move || {
                let mut line = String::new();
                while std::io::stdin().read_line(&mut line).is_ok_and(|n| n > 0) {
                    if matches!(line.trim(), "r" | "reset") {
                        r.store(true, Ordering::Relaxed);
                    }
                    line.clear();
                }
            })?;
    }

    let interfaces: Vec<Interface> = cfg
        .buses
        .iter()
        .map(|b| b.interface().map_err(|e| anyhow!("bus {}: {e}", b.name)))
        .collect::<Result<_, _>>()?;
    let sim_buses = interfaces.iter().filter(|i| **i == Interface::Sim).count();
    if sim_buses != 0 && sim_buses != interfaces.len() {
        bail!("either every bus is `sim` (the built-in robot) or none is");
    }
    if sim_buses == 0 && !opts.faults.is_empty() {
        bail!(
            "--fault is for the built-in simulated robot; on real buses, pass it to `cangate sim`"
        );
    }

    let t0 = SystemClock.now_ns();
    let recorder = match &opts.record {
        Some(path) => {
            let mut o =
                recording_options(loaded, "run", t0, db.clone(), false).map_err(|e| anyhow!(e))?;
            // What resim must set up the same way.
            o.metadata.insert(
                WAIT_FOR_RESET_KEY.to_string(),
                opts.wait_for_reset.to_string(),
            );
            Some(Recorder::start_with(path, o).map_err(|e| anyhow!(e))?)
        }
        None => None,
    };
    let rec = recorder.as_ref().and_then(Recorder::handle);
    let bus_names: Vec<String> = cfg.buses.iter().map(|b| b.name.clone()).collect();
    let joint_names: Vec<String> = cfg.joints.iter().map(|j| j.name.clone()).collect();
    let mut driven = Driven {
        gw,
        journal: rec
            .clone()
            .map(|r| Journal::new(r, &bus_names, &joint_names)),
    };

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let (ftx, frx) = sync_channel::<(usize, BusEvent)>(1 << 14);
    let dropped: Vec<Arc<AtomicU64>> = (0..cfg.buses.len())
        .map(|_| Arc::new(AtomicU64::new(0)))
        .collect();
    let names: Vec<Arc<str>> = cfg
        .buses
        .iter()
        .map(|b| Arc::from(b.name.as_str()))
        .collect();
    let mut out = Out {
        virt: None,
        sockets: vec![None; cfg.buses.len()],
    };

    let sim_stop = Arc::new(AtomicBool::new(false));
    let mut sim_thread = None;
    if sim_buses > 0 {
        let vbus = VirtualBus::new("sim");
        let node = Arc::new(vbus.node(NodeOptions {
            capacity: 1 << 14,
            ..NodeOptions::default()
        }));
        let mut sim = SimRobot::new(cfg, cfg.model.build(loaded.base_dir())?, &db, opts.seed)?;
        for f in &opts.faults {
            sim.add_fault_spec(f)
                .map_err(|e| anyhow!("--fault {f}: {e}"))?;
        }
        let mut port = VirtualPort::attach(&vbus);
        let st = sim_stop.clone();
        sim_thread = Some(
            std::thread::Builder::new()
                .name("sim".into())
                .spawn(move || {
                    let r = run_realtime(&mut sim, &mut port, &SystemClock, &st, None);
                    r.map(|_| ()).map_err(|e| e.to_string())
                })?,
        );
        // Every sim bus is the one in-process bus.
        for (i, _) in cfg.buses.iter().enumerate() {
            let n = node.clone();
            let tx = ftx.clone();
            let d = dropped[i].clone();
            let rec = rec.clone();
            let name = names[i].clone();
            if i == 0 {
                rt.spawn(async move {
                    while let Ok(ev) = n.recv_shared().await {
                        if let Err(TrySendError::Full((_, ev))) = tx.try_send((0, ev)) {
                            d.fetch_add(1, Ordering::Relaxed);
                            if let Some(r) = &rec {
                                r.frame_dir(&name, &ev, Direction::RxDropped, SystemClock.now_ns());
                            }
                        }
                    }
                });
            }
        }
        out.virt = Some(node);
    } else {
        // Sockets register with the runtime's reactor when they open.
        let _g = rt.enter();
        for (i, b) in cfg.buses.iter().enumerate() {
            let o = SocketCanOptions {
                fd: b.fd,
                ..SocketCanOptions::default()
            };
            let sock = Arc::new(
                SocketCanBus::open(&b.interface, &o).map_err(|e| anyhow!("bus {}: {e}", b.name))?,
            );
            let s = sock.clone();
            let tx = ftx.clone();
            let d = dropped[i].clone();
            let rec = rec.clone();
            let name = names[i].clone();
            rt.spawn(async move {
                loop {
                    match s.recv_shared().await {
                        Ok(ev) => {
                            if let Err(TrySendError::Full((_, ev))) = tx.try_send((i, ev)) {
                                d.fetch_add(1, Ordering::Relaxed);
                                if let Some(r) = &rec {
                                    r.frame_dir(
                                        &name,
                                        &ev,
                                        Direction::RxDropped,
                                        SystemClock.now_ns(),
                                    );
                                }
                            }
                        }
                        // A bus that went down is a bus-off for the supervisor.
                        Err(BusIoError::LinkDown(_)) => {
                            let e = crate::can::BusError::bus_off()
                                .with_timestamp(SystemClock.now_ns());
                            let _ = tx.try_send((i, BusEvent::Error(e)));
                            tokio::time::sleep(Duration::from_millis(100)).await;
                        }
                        Err(_) => tokio::time::sleep(Duration::from_millis(10)).await,
                    }
                }
            });
            out.sockets[i] = Some(sock);
        }
    }
    drop(ftx);
    drop(rec);

    // The control loop.
    let period = Duration::from_secs_f64(1.0 / cfg.gateway.control_rate_hz);
    let spin = Duration::from_micros(opts.spin_us);
    let mut periodic = Periodic::new(period, spin);
    let mut lateness = Histogram::new();
    let mut overruns = 0u64;
    let started = Instant::now();
    let mut last_status = Instant::now();
    let mut last_timing = Instant::now();
    let mut stop_asked = false;
    let result: anyhow::Result<()> = loop {
        let deadline = periodic.next_deadline();
        loop {
            let now = Instant::now();
            if now + spin >= deadline {
                break;
            }
            match frx.recv_timeout(deadline - spin - now) {
                Ok((bus, ev)) => driven.on_event(bus, &ev, SystemClock.now_ns(), &mut out),
                Err(RecvTimeoutError::Timeout) => break,
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        let tick = periodic.wait();
        while let Ok((bus, ev)) = frx.try_recv() {
            driven.on_event(bus, &ev, SystemClock.now_ns(), &mut out);
        }
        lateness.record(tick.lateness_ns);
        if tick.missed > 0 {
            overruns += tick.missed;
            driven.set_overrun(SystemClock.now_ns());
        }
        driven.tick(SystemClock.now_ns(), &mut out);
        if periodic.time_left().is_zero() {
            overruns += 1;
            driven.set_overrun(SystemClock.now_ns());
        }
        if reset_asked.swap(false, Ordering::Relaxed) {
            match driven.reset(SystemClock.now_ns()) {
                Ok(()) => eprintln!(
                    "\nreset accepted: the drives are enabled again after the healthy interval"
                ),
                Err(e) => eprintln!("\nreset refused: {e}"),
            }
        }
        if let Some(j) = &driven.journal {
            if last_timing.elapsed() >= Duration::from_secs(1) {
                last_timing = Instant::now();
                let json = serde_json::json!({
                    "t_ns": SystemClock.now_ns(),
                    "lateness_us": jitter(&lateness),
                    "compute_us": jitter(&driven.gw.metrics.compute),
                    "overruns": overruns,
                    "rx_dropped": dropped.iter().map(|d| d.load(Ordering::Relaxed)).sum::<u64>(),
                });
                j.timing(SystemClock.now_ns(), json.to_string().into_bytes());
            }
        }

        let elapsed = started.elapsed().as_secs_f64();
        if !stop_asked
            && (stop.load(Ordering::Relaxed) || opts.duration_s.is_some_and(|d| elapsed >= d))
        {
            driven.request_shutdown(SystemClock.now_ns());
            stop_asked = true;
        }
        let gw = &driven.gw;
        if gw.phase() == Phase::Done {
            if let (Some(why), 0) = (gw.startup_abort(), gw.metrics.tracking_n) {
                break Err(anyhow!(
                    "the robot did not start: {why}; the drives stay disabled"
                ));
            }
            break Ok(());
        }
        // With an operator at the reset key, the run waits for them instead.
        if elapsed > opts.startup_timeout_s
            && gw.metrics.tracking_n == 0
            && !stop_asked
            && !opts.wait_for_reset
        {
            if let Some(why) = gw.startup_blocker(SystemClock.now_ns()) {
                break Err(anyhow!(
                    "the robot did not start within {} s; drives stay disabled; {why}",
                    opts.startup_timeout_s
                ));
            }
        }
        if let Some(t) = &sim_thread {
            if t.is_finished() {
                break Err(anyhow!("the simulated robot stopped unexpectedly"));
            }
        }
        if opts.status_line && last_status.elapsed() >= Duration::from_millis(100) {
            last_status = Instant::now();
            let err = gw
                .q()
                .iter()
                .zip(gw.q_ref())
                .map(|(q, r)| (q - r).abs())
                .fold(0.0, f64::max);
            let hint = if opts.wait_for_reset && matches!(gw.phase(), Phase::Stopped { .. }) {
                "  (r + Enter: reset)"
            } else {
                ""
            };
            eprint!(
                "\rt={elapsed:6.2} s  {:<12}  max error {err:.4} rad  lateness p99 {:6.1} µs  safety {:?}{hint}      ",
                gw.phase().name(),
                lateness.quantile_ns(0.99) as f64 / 1e3,
                gw.supervisor().state()
            );
        }
    };
    if opts.status_line {
        eprintln!();
    }
    let duration_s = started.elapsed().as_secs_f64();
    sim_stop.store(true, Ordering::Relaxed);
    rt.shutdown_timeout(Duration::from_millis(200));
    drop(out);
    // The recorder finishes once every handle is gone.
    driven.journal = None;
    if let Some(t) = sim_thread {
        let _ = t.join();
    }
    if let Some(rec) = recorder {
        let stats = rec.finish().map_err(|e| anyhow!(e))?;
        if stats.dropped > 0 {
            tracing::warn!(
                dropped = stats.dropped,
                "the recorder fell behind: frames are missing from the recording"
            );
        }
    }
    result?;
    Ok(summarize(
        &driven.gw, cfg, &lateness, overruns, duration_s, t0, &dropped,
    ))
}

/// The summary of a finished gateway.
pub fn summarize(
    gw: &Gateway,
    cfg: &crate::config::ConfigFile,
    lateness: &Histogram,
    overruns: u64,
    duration_s: f64,
    t0_ns: u64,
    dropped: &[Arc<AtomicU64>],
) -> Summary {
    let m = &gw.metrics;
    let n = gw.dof();
    let rms: Vec<f64> = (0..n)
        .map(|j| {
            if m.tracking_n > 0 {
                (m.tracking_sq_sum[j] / m.tracking_n as f64).sqrt()
            } else {
                0.0
            }
        })
        .collect();
    let max: Vec<f64> = m.tracking_max[..n].to_vec();
    let mut frames = BTreeMap::new();
    for (i, b) in cfg.buses.iter().enumerate() {
        frames.insert(
            b.name.clone(),
            BusFrames {
                rx: m.rx_frames[i],
                tx: m.tx_frames[i],
                tx_full: m.tx_full[i],
                errors: m.rx_errors[i],
                rx_dropped: dropped.get(i).map_or(0, |d| d.load(Ordering::Relaxed)),
                frames_per_s: if duration_s > 0.0 {
                    (m.rx_frames[i] + m.tx_frames[i]) as f64 / duration_s
                } else {
                    0.0
                },
                load_pct: if duration_s > 0.0 {
                    m.wire_us.get(i).copied().unwrap_or(0.0) / (duration_s * 1e6) * 100.0
                } else {
                    0.0
                },
            },
        );
    }
    let stops: Vec<StopSummary> = gw
        .supervisor()
        .stops()
        .iter()
        .enumerate()
        .map(|(i, s)| StopSummary {
            t_s: s.t_ns.saturating_sub(t0_ns) as f64 / 1e9,
            cause: s.cause.to_string(),
            category: s.category.number(),
            latency_us: m.stop_latency_ns.get(i).copied().unwrap_or(s.latency_ns) as f64 / 1e3,
        })
        .collect();
    // What ended the run: the stops since the last operator reset (an E-stop dominates).
    let estop = gw
        .stops_since_reset()
        .iter()
        .any(|s| s.cause.class == FaultClass::EStop);
    let result = if gw.ended_by_stop() && estop {
        "emergency_stop"
    } else if gw.ended_by_stop() && !stops.is_empty() {
        "protective_stop"
    } else if m.tracking_n == 0 {
        // Stopped (Ctrl-C, --duration) before the drives were ever enabled.
        "not_started"
    } else {
        "completed"
    };
    Summary {
        duration_s,
        tracking_rms_rad: rms,
        tracking_max_rad: max,
        jitter_us: jitter(lateness),
        compute_us: jitter(&m.compute),
        overruns,
        frames,
        stops,
        device_faults: m.device_faults,
        stale_events: m.stale_events,
        result: result.to_string(),
    }
}

/// Prints the summary for a person.
pub fn print_summary(s: &Summary, joint_names: &[String]) {
    println!(
        "run {} after {:.2} s",
        s.result.replace('_', " "),
        s.duration_s
    );
    for (j, name) in joint_names.iter().enumerate() {
        println!(
            "  {name:<12} tracking error RMS {:.5} rad, max {:.5} rad",
            s.tracking_rms_rad.get(j).copied().unwrap_or(0.0),
            s.tracking_max_rad.get(j).copied().unwrap_or(0.0)
        );
    }
    println!(
        "  control loop: lateness p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs; compute p50 {:.1} µs, p99 {:.1} µs; overruns {}",
        s.jitter_us.p50,
        s.jitter_us.p99,
        s.jitter_us.max,
        s.compute_us.p50,
        s.compute_us.p99,
        s.overruns
    );
    for (bus, f) in &s.frames {
        println!(
            "  bus {bus}: {} frames in, {} out ({:.0} frames/s, load {:.1} %), {} TX-full, {} error frames, {} dropped in",
            f.rx, f.tx, f.frames_per_s, f.load_pct, f.tx_full, f.errors, f.rx_dropped
        );
    }
    if s.device_faults > 0 {
        println!("  device faults (E2E, plausibility): {}", s.device_faults);
    }
    if s.stale_events > 0 {
        println!("  inputs gone stale: {} times", s.stale_events);
    }
    if s.stops.is_empty() {
        println!("  no stops");
    }
    for st in &s.stops {
        println!(
            "  stop at {:.3} s: category {} — {} (violating frame or missed deadline → stop frame: {:.0} µs)",
            st.t_s, st.category, st.cause, st.latency_us
        );
    }
}
