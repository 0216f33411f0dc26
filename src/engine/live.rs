//! The live loop: an [`Engine`] on real buses, threads and a clock.
//!
//! - One tokio task per link receives and hands every event, with its config bus, to the
//!   control thread through a bounded channel (`try_send`: a full channel is counted, never
//!   waited on, and the frame recorded as dropped).
//! - The control thread (the caller's) owns the engine. Between deadlines it blocks on the
//!   channel, so a frame is decoded and checked by the safety supervisor as it arrives and a
//!   stop goes out at once; at each absolute deadline ([`Periodic`]) it ticks. Frames are sent
//!   from this thread without waiting ([`LiveBus::try_send`]).
//! - When recording, the journal observes every input, and once a second the loop writes its
//!   wall-clock timing.
//!
//! The loop knows nothing of the simulated robot: the caller builds the ports, and whatever
//! is on their other end (a real arm, or the simulator on a thread of its own).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::time::{Duration, Instant};

use super::journal::Seq;
use super::periodic::Periodic;
use super::port::{LiveBus, LivePorts, Route};
use super::{Engine, Histogram};
use crate::can::{BusError, BusEvent, BusIoError};
use crate::clock::Clock;
use crate::gateway::{Gateway, Input, Phase};
use crate::record::raw_json::Direction;
use crate::record::recorder::RecorderHandle;
use crate::safety::ResetRefused;

/// How to run.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// The control period.
    pub period: Duration,
    /// Stop after this long (controlled stop), s; default: when the trajectory is done.
    pub duration_s: Option<f64>,
    /// The control loop spins this long before each deadline, µs.
    pub spin_us: u64,
    /// Give up when the robot has not started moving this long after start, s (not while
    /// waiting for an operator reset).
    pub startup_timeout_s: f64,
    /// Bus names, for the recording of dropped frames.
    pub bus_names: Vec<String>,
}

/// The operator's side of the loop: shutdown and reset requests, what the loop reports back,
/// and whether the companion on the other end of the ports (the simulated robot) still runs.
pub trait Operator {
    /// A controlled stop is asked for (Ctrl-C, SIGTERM, SIGHUP, SIGQUIT).
    fn shutdown_asked(&self) -> bool;
    /// An operator reset is asked for (taken: true once per request).
    fn take_reset(&self) -> bool;
    /// The outcome of a reset.
    fn reset_outcome(&mut self, r: Result<(), ResetRefused>);
    /// About ten times a second: where the run is.
    fn status(&mut self, elapsed_s: f64, gw: &Gateway, lateness: &Histogram);
    /// Whether the companion still runs (always true without one).
    fn companion_alive(&self) -> bool;
    /// The trajectory started: the drives are enabled and carry the joints (once per run).
    fn started(&mut self, _elapsed_s: f64) {}
}

/// Why the live loop ended early.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("the robot did not start: {0}; the drives stay disabled")]
    Aborted(String),
    #[error("the robot did not start within {timeout_s} s; drives stay disabled; {why}")]
    StartupTimeout { timeout_s: f64, why: String },
    #[error("the simulated robot stopped unexpectedly")]
    CompanionStopped,
}

/// What the loop measured on the wall clock.
#[derive(Debug, Clone)]
pub struct LiveStats {
    pub duration_s: f64,
    /// Lateness of each control tick past its deadline.
    pub lateness: Histogram,
    /// Compute time of the ticks that followed the trajectory.
    pub compute: Histogram,
    /// Missed deadlines.
    pub overruns: u64,
    /// The stalls: how long past the first deadline it missed each late tick ran.
    pub stall: Histogram,
    /// Per bus: received frames the control thread could not take in time (channel full).
    pub rx_dropped: Vec<u64>,
    /// Why the drives were not enabled yet when the run was asked to stop (`--duration`, a
    /// signal) before the trajectory started; `None` once it had started.
    pub not_started: Option<String>,
}

type Rx = (usize, BusEvent);

/// The receive task of one link.
async fn receive<B: LiveBus>(
    bus: Arc<B>,
    route: Route,
    tx: SyncSender<Rx>,
    dropped: Arc<Vec<AtomicU64>>,
    rec: Option<(RecorderHandle, Vec<Arc<str>>)>,
    clock: Arc<dyn Clock + Send + Sync>,
) {
    loop {
        match bus.recv().await {
            Ok(ev) => {
                let b = route.bus_of(&ev);
                if let Err(TrySendError::Full((_, ev))) = tx.try_send((b, ev)) {
                    if let Some(d) = dropped.get(b) {
                        d.fetch_add(1, Ordering::Relaxed);
                    }
                    if let Some((r, names)) = &rec
                        && let Some(name) = names.get(b)
                    {
                        r.frame_dir(name, &ev, Direction::RxDropped, clock.now_ns());
                    }
                }
            }
            // A bus that went down is a bus-off for the supervisor.
            Err(BusIoError::LinkDown(_)) => {
                let e = BusError::bus_off().with_timestamp(clock.now_ns());
                let b = route.bus_of(&BusEvent::Error(e));
                let _ = tx.try_send((b, BusEvent::Error(e)));
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            Err(BusIoError::Closed(_)) => return,
            Err(_) => tokio::time::sleep(Duration::from_millis(10)).await,
        }
    }
}

/// The state of the control loop between iterations.
struct Loop<'a> {
    engine: &'a mut Engine,
    clock: &'a dyn Clock,
    lateness: Histogram,
    /// The stalls: how late the ticks that missed deadlines ran.
    stall: Histogram,
    overruns: u64,
    stop_asked: bool,
    /// The trajectory has started (the operator was told).
    began: bool,
    /// Why it had not started when a stop was asked for.
    not_started: Option<String>,
    started: Instant,
    last_status: Instant,
    last_timing: Instant,
}

impl Loop<'_> {
    fn feed<B: LiveBus>(
        &mut self,
        input: &Input,
        ports: &mut LivePorts<B>,
    ) -> Result<(), ResetRefused> {
        let now = self.clock.now_ns();
        self.engine.feed(input, now, ports)
    }

    /// Wall-clock figures for the recording, once a second and once more at the end (`last`),
    /// so that the last record counts every tick (never compared by resim).
    fn timing(&mut self, dropped: &[AtomicU64], last: bool) {
        if self.engine.journal.is_none()
            || (!last && self.last_timing.elapsed() < Duration::from_secs(1))
        {
            return;
        }
        self.last_timing = Instant::now();
        // Out of the engine while the record borrows the engine's histograms.
        let Some(mut j) = self.engine.journal.take() else {
            return;
        };
        let now = self.clock.now_ns();
        let msg = TimingMsg {
            compute_hist_us: Seq(self.engine.compute().nonempty_buckets_us()),
            compute_us: Quantiles::of(self.engine.compute()),
            lateness_hist_us: Seq(self.lateness.nonempty_buckets_us()),
            lateness_us: Quantiles::of(&self.lateness),
            overruns: self.overruns,
            rx_dropped: dropped
                .iter()
                .map(|d| d.load(Ordering::Relaxed))
                .sum::<u64>(),
            t_ns: now,
        };
        j.timing(now, &msg);
        drop(msg);
        self.engine.journal = Some(j);
    }

    /// Tells the operator when the trajectory starts, and hands the gateway a shutdown when
    /// one is asked for or the duration is over (noting why the drives were not enabled yet,
    /// if they were not).
    fn start_and_stop<B: LiveBus>(
        &mut self,
        op: &mut dyn Operator,
        opts: &LiveOptions,
        elapsed: f64,
        ports: &mut LivePorts<B>,
    ) {
        if !self.began && self.engine.gw.metrics().tracking_n > 0 {
            self.began = true;
            op.started(elapsed);
        }
        if self.stop_asked
            || !(op.shutdown_asked() || opts.duration_s.is_some_and(|d| elapsed >= d))
        {
            return;
        }
        if !self.began {
            self.not_started = self.engine.gw.startup_blocker(self.clock.now_ns());
        }
        let _ = self.feed(&Input::Shutdown, ports);
        self.stop_asked = true;
    }

    /// Why the run ends here, if it does.
    fn end(
        &self,
        opts: &LiveOptions,
        op: &dyn Operator,
        waits: bool,
    ) -> Option<Result<(), LiveError>> {
        let gw = &self.engine.gw;
        if gw.phase() == Phase::Done {
            if let (Some(why), 0) = (gw.startup_abort(), gw.metrics().tracking_n) {
                return Some(Err(LiveError::Aborted(why.to_string())));
            }
            return Some(Ok(()));
        }
        let elapsed = self.started.elapsed().as_secs_f64();
        // With an operator at the reset key, the run waits for them instead.
        if elapsed > opts.startup_timeout_s
            && gw.metrics().tracking_n == 0
            && !self.stop_asked
            && !waits
            && let Some(why) = gw.startup_blocker(self.clock.now_ns())
        {
            return Some(Err(LiveError::StartupTimeout {
                timeout_s: opts.startup_timeout_s,
                why,
            }));
        }
        if !op.companion_alive() {
            return Some(Err(LiveError::CompanionStopped));
        }
        None
    }
}

/// One receive task per link, feeding the control thread's bounded channel; returns the
/// channel's receiving end and the per-bus counters of frames it had no room for.
fn spawn_receivers<B: LiveBus>(
    engine: &Engine,
    ports: &LivePorts<B>,
    rt: &tokio::runtime::Runtime,
    opts: &LiveOptions,
    clock: &Arc<dyn Clock + Send + Sync>,
) -> (Receiver<Rx>, Arc<Vec<AtomicU64>>) {
    let (ftx, frx) = sync_channel::<Rx>(1 << 14);
    let dropped: Arc<Vec<AtomicU64>> =
        Arc::new((0..ports.tx.len()).map(|_| AtomicU64::new(0)).collect());
    let rec = engine.journal.as_ref().map(|j| {
        let names: Vec<Arc<str>> = opts
            .bus_names
            .iter()
            .map(|b| Arc::from(b.as_str()))
            .collect();
        (j.recorder().clone(), names)
    });
    for l in &ports.links {
        rt.spawn(receive(
            l.bus.clone(),
            l.route.clone(),
            ftx.clone(),
            dropped.clone(),
            rec.clone(),
            clock.clone(),
        ));
    }
    (frx, dropped)
}

/// Runs `engine` on `ports` until the trajectory is done, `duration_s` passes, a stop ends
/// the run, or the operator asks for a shutdown (a controlled stop).
pub fn run<B: LiveBus>(
    engine: &mut Engine,
    mut ports: LivePorts<B>,
    rt: &tokio::runtime::Runtime,
    opts: &LiveOptions,
    clock: Arc<dyn Clock + Send + Sync>,
    op: &mut dyn Operator,
) -> (LiveStats, Result<(), LiveError>) {
    let (frx, dropped) = spawn_receivers(engine, &ports, rt, opts, &clock);
    let waits = engine.gw.waits_for_reset();
    let mut lp = Loop {
        engine,
        clock: clock.as_ref(),
        lateness: Histogram::new(),
        stall: Histogram::new(),
        overruns: 0,
        stop_asked: false,
        began: false,
        not_started: None,
        started: Instant::now(),
        last_status: Instant::now(),
        last_timing: Instant::now(),
    };
    let spin = Duration::from_micros(opts.spin_us);
    let period_ns = u64::try_from(opts.period.as_nanos()).unwrap_or(u64::MAX);
    let mut periodic = Periodic::new(opts.period, spin);
    let result = loop {
        receive_until(&mut lp, &frx, periodic.next_deadline(), spin, &mut ports);
        let tick = periodic.wait();
        while let Ok((bus, event)) = frx.try_recv() {
            let _ = lp.feed(&Input::Frame { bus, event }, &mut ports);
        }
        lp.lateness.record(tick.lateness_ns);
        if tick.missed > 0 {
            // The loop stalled: this tick serves the first deadline it missed.
            lp.overruns += tick.missed;
            let late_ns = tick.missed.saturating_mul(period_ns) + tick.lateness_ns;
            lp.stall.record(late_ns);
            let _ = lp.feed(&Input::Late { late_ns }, &mut ports);
        }
        let _ = lp.feed(&Input::Tick, &mut ports);
        if op.take_reset() {
            let r = lp.feed(&Input::Reset, &mut ports);
            op.reset_outcome(r);
        }
        lp.timing(&dropped, false);
        let elapsed = lp.started.elapsed().as_secs_f64();
        lp.start_and_stop(op, opts, elapsed, &mut ports);
        if let Some(r) = lp.end(opts, op, waits) {
            break r;
        }
        if lp.last_status.elapsed() >= Duration::from_millis(100) {
            lp.last_status = Instant::now();
            op.status(elapsed, &lp.engine.gw, &lp.lateness);
        }
    };
    // The ticks since the last record (the run's last partial second) are in the histograms too.
    lp.timing(&dropped, true);
    let stats = LiveStats {
        duration_s: lp.started.elapsed().as_secs_f64(),
        lateness: lp.lateness,
        compute: lp.engine.compute().clone(),
        overruns: lp.overruns,
        stall: lp.stall,
        rx_dropped: dropped.iter().map(|d| d.load(Ordering::Relaxed)).collect(),
        not_started: lp.not_started,
    };
    (stats, result)
}

/// Takes received events as they come until `spin` before the deadline.
fn receive_until<B: LiveBus>(
    lp: &mut Loop<'_>,
    frx: &Receiver<Rx>,
    deadline: Instant,
    spin: Duration,
    ports: &mut LivePorts<B>,
) {
    loop {
        let now = Instant::now();
        if now + spin >= deadline {
            return;
        }
        match frx.recv_timeout(deadline - spin - now) {
            Ok((bus, event)) => {
                let _ = lp.feed(&Input::Frame { bus, event }, ports);
            }
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => return,
        }
    }
}

/// `/gateway/timing`'s record (its fields in the order they have always been written).
#[derive(serde::Serialize)]
#[serde(bound(serialize = "Seq<I>: serde::Serialize"))]
struct TimingMsg<I> {
    compute_hist_us: Seq<I>,
    compute_us: Quantiles,
    lateness_hist_us: Seq<I>,
    lateness_us: Quantiles,
    overruns: u64,
    rx_dropped: u64,
    t_ns: u64,
}

/// p50, p99 and max of a histogram, µs.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Quantiles {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl Quantiles {
    pub fn of(h: &Histogram) -> Self {
        let us = |ns: u64| ns as f64 / 1e3;
        Quantiles {
            p50: us(h.quantile_ns(0.5)),
            p99: us(h.quantile_ns(0.99)),
            max: us(h.max_ns()),
        }
    }
}
