//! Replay: recorded frames sent at their recorded times, scaled by a rate factor.
//!
//! Every frame has an absolute deadline, `start + (t − t_first) / rate` (plus the loop offset),
//! computed from the recording and never from the previous send, so timing errors do not
//! accumulate. The wait sleeps until shortly before the deadline and spins the last stretch,
//! because a plain sleep wakes 50-200 µs late on an ordinary kernel (timer slack).
//!
//! Frames go out in the order of their recorded times, and frames with equal times in their
//! order in the recording: a file is not always in time order (`cangate record` writes the
//! frames of several buses as their readers hand them over), and sending in file order would
//! put a frame out of its place, or before the first frame's time (docs/ARCHITECTURE.md,
//! "Replay").

use std::time::{Duration, Instant};

use crate::can::{BusEvent, BusIoError, Filter, Frame};

/// One frame to replay: the index of its recorded bus, the frame, its recorded time in ns.
#[derive(Clone, Copy, Debug)]
pub struct ReplayItem {
    pub bus: u16,
    pub frame: Frame,
    pub t_ns: u64,
}

/// Recorded frames and the names of the buses they came from.
#[derive(Clone, Debug, Default)]
pub struct Recording {
    pub buses: Vec<String>,
    pub items: Vec<ReplayItem>,
    /// Error frames in the recording (never sent).
    pub error_frames: u64,
}

impl Recording {
    /// Adds an event from bus `bus`, stamped `t_ns` (the event's own timestamp wins when set).
    pub fn push(&mut self, bus: &str, event: &BusEvent, fallback_t_ns: u64) {
        let BusEvent::Frame(frame) = event else {
            self.error_frames += 1;
            return;
        };
        let idx = match self.buses.iter().position(|b| b == bus) {
            Some(i) => i,
            None => {
                self.buses.push(bus.to_string());
                self.buses.len() - 1
            }
        };
        let t_ns = if frame.t_rx_ns() != 0 {
            frame.t_rx_ns()
        } else {
            fallback_t_ns
        };
        self.items.push(ReplayItem {
            bus: idx as u16,
            frame: *frame,
            t_ns,
        });
    }
}

/// What to replay and how fast.
#[derive(Clone, Debug)]
pub struct ReplayOptions {
    /// Speed factor: 2.0 plays twice as fast; 0 sends as fast as possible.
    pub rate: f64,
    /// How many times to play the recording (≥ 1).
    pub loops: u32,
    /// Only frames at or after this many seconds from the first frame.
    pub start_s: Option<f64>,
    /// Only frames before this many seconds from the first frame.
    pub end_s: Option<f64>,
    /// Only frames passing one of these filters (empty: all).
    pub filters: Vec<Filter>,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        ReplayOptions {
            rate: 1.0,
            loops: 1,
            start_s: None,
            end_s: None,
            filters: Vec::new(),
        }
    }
}

/// Where replayed frames go: one call per frame, `bus` being the recorded bus index.
/// Returns `Ok(false)` when that bus is not mapped to any output (the frame is skipped).
pub trait ReplaySink {
    fn send(&mut self, bus: u16, frame: &Frame) -> Result<bool, BusIoError>;
}

/// The outcome of a replay.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReplaySummary {
    pub sent: u64,
    /// Frames left out by --start/--end/--filter or an unmapped bus.
    pub skipped: u64,
    /// Error frames in the recording, not sent.
    pub error_frames: u64,
    /// Times a send met a full TX queue and was retried.
    pub tx_full_retries: u64,
    /// Lateness of each send past its deadline, in µs.
    pub error_p50_us: f64,
    pub error_p99_us: f64,
    pub error_max_us: f64,
    /// The end-of-log drift, in µs: the median lateness of the last 100 frames sent (where the
    /// schedule stands at the end; one frame delayed by the OS does not count as drift).
    pub end_drift_us: f64,
    /// Lateness of the very last frame, in µs.
    pub last_frame_us: f64,
    /// Wall time of the whole replay, in s.
    pub wall_s: f64,
    /// Recorded time span played (all loops), in s, after the rate factor.
    pub scheduled_s: f64,
}

/// Why a replay stopped.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("--rate must be finite and ≥ 0, not {0}")]
    BadRate(f64),
    #[error("--loop must be at least 1")]
    BadLoops,
    #[error(transparent)]
    Bus(#[from] BusIoError),
    #[error("a full TX queue did not drain for {0:?}; replay stopped after {1} frames")]
    Stuck(Duration, u64),
}

/// Quantile of sorted values (nearest rank).
pub fn quantile(sorted: &[u64], q: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

/// Waits until `deadline`: sleeps to 300 µs before it, then spins.
pub fn wait_until(deadline: Instant) {
    const SPIN: Duration = Duration::from_micros(300);
    loop {
        let now = Instant::now();
        if now >= deadline {
            return;
        }
        let left = deadline - now;
        if left > SPIN {
            std::thread::sleep(left - SPIN);
        } else {
            std::hint::spin_loop();
        }
    }
}

/// The frames that pass the options' window (counted from the earliest frame) and filters,
/// in the order of their recorded times; frames with equal times keep their order in the
/// recording.
pub fn select<'a>(rec: &'a Recording, opts: &ReplayOptions) -> Vec<&'a ReplayItem> {
    let t0 = rec.items.iter().map(|i| i.t_ns).min().unwrap_or(0);
    let lo = opts
        .start_s
        .map(|s| t0.saturating_add((s.max(0.0) * 1e9) as u64));
    let hi = opts
        .end_s
        .map(|s| t0.saturating_add((s.max(0.0) * 1e9) as u64));
    let mut chosen: Vec<&ReplayItem> = rec
        .items
        .iter()
        .filter(|it| {
            lo.is_none_or(|lo| it.t_ns >= lo)
                && hi.is_none_or(|hi| it.t_ns < hi)
                && Filter::any_matches(&opts.filters, it.frame.id())
        })
        .collect();
    // A stable sort: equal times stay in file order.
    chosen.sort_by_key(|it| it.t_ns);
    chosen
}

/// Replays `rec` into `sink`. `progress(done, total)` is called now and then.
pub fn replay(
    rec: &Recording,
    opts: &ReplayOptions,
    sink: &mut impl ReplaySink,
    mut progress: impl FnMut(u64, u64),
) -> Result<ReplaySummary, ReplayError> {
    if !opts.rate.is_finite() || opts.rate < 0.0 {
        return Err(ReplayError::BadRate(opts.rate));
    }
    if opts.loops == 0 {
        return Err(ReplayError::BadLoops);
    }
    let chosen = select(rec, opts);
    let mut summary = ReplaySummary {
        skipped: (rec.items.len() - chosen.len()) as u64 * u64::from(opts.loops),
        error_frames: rec.error_frames * u64::from(opts.loops),
        ..ReplaySummary::default()
    };
    let total = chosen.len() as u64 * u64::from(opts.loops);
    let (first, last) = match (chosen.first(), chosen.last()) {
        (Some(f), Some(l)) => (f.t_ns, l.t_ns),
        _ => return Ok(summary),
    };
    // In time order, so `last` ≥ `first` and every frame's time is at least `first`.
    let span = last - first;
    // One loop lasts the span plus one mean gap, so the first frame of the next loop keeps
    // the recording's rhythm.
    let gap = if chosen.len() > 1 {
        span / (chosen.len() as u64 - 1)
    } else {
        0
    };
    let period = span + gap;
    let mut lateness: Vec<u64> =
        Vec::with_capacity(if opts.rate > 0.0 { total as usize } else { 0 });
    let start = Instant::now() + Duration::from_millis(2);
    let mut done = 0u64;
    let mut last_err = 0u64;
    for k in 0..u64::from(opts.loops) {
        for item in &chosen {
            let rec_off = (item.t_ns - first).saturating_add(k.saturating_mul(period));
            if opts.rate > 0.0 {
                let deadline = start + Duration::from_nanos((rec_off as f64 / opts.rate) as u64);
                wait_until(deadline);
                let late = Instant::now()
                    .saturating_duration_since(deadline)
                    .as_nanos() as u64;
                lateness.push(late);
                last_err = late;
            }
            send_one(sink, item, &mut summary)?;
            done += 1;
            if done.is_multiple_of(1024) {
                progress(done, total);
            }
        }
    }
    progress(done, total);
    summary.wall_s = start.elapsed().as_secs_f64();
    summary.scheduled_s = if opts.rate > 0.0 {
        ((u64::from(opts.loops) - 1) * period + span) as f64 / 1e9 / opts.rate
    } else {
        0.0
    };
    lateness_stats(&mut summary, lateness, last_err);
    Ok(summary)
}

/// Sends one frame, retrying a full TX queue every 50 µs for up to 2 s.
fn send_one(
    sink: &mut impl ReplaySink,
    item: &ReplayItem,
    summary: &mut ReplaySummary,
) -> Result<(), ReplayError> {
    let mut retry_since: Option<Instant> = None;
    loop {
        match sink.send(item.bus, &item.frame) {
            Ok(true) => {
                summary.sent += 1;
                return Ok(());
            }
            Ok(false) => {
                summary.skipped += 1;
                return Ok(());
            }
            Err(BusIoError::TxQueueFull(_) | BusIoError::WouldBlock(_)) => {
                summary.tx_full_retries += 1;
                let since = *retry_since.get_or_insert_with(Instant::now);
                if since.elapsed() > Duration::from_secs(2) {
                    return Err(ReplayError::Stuck(Duration::from_secs(2), summary.sent));
                }
                std::thread::sleep(Duration::from_micros(50));
            }
            Err(e) => return Err(e.into()),
        }
    }
}

/// The lateness figures of the summary, from every frame's lateness in ns (in send order)
/// and the last one's.
fn lateness_stats(summary: &mut ReplaySummary, mut lateness: Vec<u64>, last_err: u64) {
    let tail_from = lateness.len().saturating_sub(100);
    let mut tail = lateness[tail_from..].to_vec();
    tail.sort_unstable();
    summary.end_drift_us = quantile(&tail, 0.5) as f64 / 1e3;
    summary.last_frame_us = last_err as f64 / 1e3;
    lateness.sort_unstable();
    summary.error_p50_us = quantile(&lateness, 0.50) as f64 / 1e3;
    summary.error_p99_us = quantile(&lateness, 0.99) as f64 / 1e3;
    summary.error_max_us = lateness.last().copied().unwrap_or(0) as f64 / 1e3;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::CanId;

    struct Collect(Vec<(u16, u32, Instant)>, Option<u16>);
    impl ReplaySink for Collect {
        fn send(&mut self, bus: u16, frame: &Frame) -> Result<bool, BusIoError> {
            if Some(bus) == self.1 {
                return Ok(false);
            }
            self.0.push((bus, frame.id().raw(), Instant::now()));
            Ok(true)
        }
    }

    fn rec(times_ms: &[u64]) -> Recording {
        let mut r = Recording::default();
        for (i, t) in times_ms.iter().enumerate() {
            let f = Frame::new(CanId::Standard(i as u16), &[])
                .expect("valid")
                .with_timestamp(t * 1_000_000);
            r.push(
                if i % 2 == 0 { "can0" } else { "can1" },
                &BusEvent::Frame(f),
                0,
            );
        }
        r
    }

    #[test]
    fn frames_go_out_in_order_at_their_scaled_times() {
        let r = rec(&[1000, 1010, 1030, 1060]);
        let mut sink = Collect(Vec::new(), None);
        let opts = ReplayOptions {
            rate: 2.0,
            ..ReplayOptions::default()
        };
        let s = replay(&r, &opts, &mut sink, |_, _| {}).expect("replays");
        assert_eq!(s.sent, 4);
        let ids: Vec<u32> = sink.0.iter().map(|x| x.1).collect();
        assert_eq!(ids, vec![0, 1, 2, 3]);
        let t0 = sink.0[0].2;
        let offs: Vec<f64> = sink
            .0
            .iter()
            .map(|x| (x.2 - t0).as_secs_f64() * 1e3)
            .collect();
        // 0, 5, 15, 30 ms at rate 2; the test only bounds lateness loosely (timing is measured
        // in benches, not asserted here), but order and no-earliness are exact.
        // send_i >= deadline_i, and send_0 is at most the max lateness plus the time between
        // the lateness reading and the sink's clock reading (unbounded on a loaded machine,
        // so 1 ms is allowed for it); a wrong rate would be off by 15 ms here.
        let slack_ms = s.error_max_us / 1e3 + 1.0;
        for (got, want) in offs.iter().zip([0.0, 5.0, 15.0, 30.0]) {
            assert!(*got >= want - slack_ms, "sent early: {got} ms < {want} ms");
        }
        assert!((s.scheduled_s - 0.030).abs() < 1e-9);
    }

    /// A recording merged from two buses, as `cangate record` writes one (a reader per bus,
    /// so the file is in arrival order, not in time order): the first frame in the file is
    /// not the earliest, and three frames share a timestamp.
    fn merged() -> Recording {
        let mut r = Recording::default();
        for (bus, id, t_ms) in [
            ("can1", 1, 12),
            ("can0", 2, 10),
            ("can0", 3, 12),
            ("can1", 4, 11),
            ("can1", 5, 12),
            ("can0", 6, 14),
        ] {
            let f = Frame::new(CanId::Standard(id), &[])
                .expect("valid")
                .with_timestamp(t_ms * 1_000_000);
            r.push(bus, &BusEvent::Frame(f), 0);
        }
        r
    }

    #[test]
    fn a_merged_recording_plays_in_time_order_and_equal_times_keep_file_order() {
        let r = merged();
        let mut sink = Collect(Vec::new(), None);
        let opts = ReplayOptions {
            rate: 1.0,
            loops: 2,
            ..ReplayOptions::default()
        };
        let s = replay(&r, &opts, &mut sink, |_, _| {}).expect("replays");
        let sent: Vec<(u16, u32)> = sink.0.iter().map(|x| (x.0, x.1)).collect();
        // Bus indices in order of first appearance: can1 = 0, can0 = 1.
        let once = [(1, 2), (0, 4), (0, 1), (1, 3), (0, 5), (1, 6)];
        assert_eq!(sent, [once, once].concat());
        assert_eq!(s.sent, 12);
        // 10 ms to 14 ms, twice, one mean gap (0.8 ms) between the loops.
        assert!((s.scheduled_s - 0.0088).abs() < 1e-9, "{}", s.scheduled_s);
        // No frame left before its deadline: each one's time after the first is at least
        // its recorded offset (12 - 10 ms for id 1, and so on).
        let t0 = sink.0[0].2;
        for (x, want_ms) in sink.0[..6].iter().zip([0.0, 1.0, 2.0, 2.0, 2.0, 4.0]) {
            let got_ms = (x.2 - t0).as_secs_f64() * 1e3;
            assert!(got_ms >= want_ms - s.error_max_us / 1e3 - 1.0, "id {}", x.1);
        }
    }

    #[test]
    fn the_window_counts_from_the_earliest_frame_not_the_first_in_the_file() {
        let r = merged();
        let mut sink = Collect(Vec::new(), None);
        let opts = ReplayOptions {
            rate: 0.0,
            start_s: Some(0.002),
            end_s: Some(0.004),
            ..ReplayOptions::default()
        };
        let s = replay(&r, &opts, &mut sink, |_, _| {}).expect("replays");
        let ids: Vec<u32> = sink.0.iter().map(|x| x.1).collect();
        // 12 ms ≤ t < 14 ms: the three frames at 12 ms, in file order.
        assert_eq!(ids, vec![1, 3, 5]);
        assert_eq!((s.sent, s.skipped), (3, 3));
    }

    #[test]
    fn window_filters_loops_and_unmapped_buses() {
        let r = rec(&[0, 10, 20, 30, 40]);
        let opts = ReplayOptions {
            rate: 0.0,
            loops: 2,
            start_s: Some(0.010),
            end_s: Some(0.040),
            filters: vec![Filter {
                id: 0x2,
                mask: 0x7FE,
                extended: false,
                inverted: false,
            }],
        };
        let mut sink = Collect(Vec::new(), Some(1));
        let s = replay(&r, &opts, &mut sink, |_, _| {}).expect("replays");
        // In the window: ids 1, 2, 3; the filter keeps 2 and 3; id 3 is on can1, unmapped.
        let ids: Vec<u32> = sink.0.iter().map(|x| x.1).collect();
        assert_eq!(ids, vec![2, 2]);
        assert_eq!(s.sent, 2);
        assert_eq!(s.skipped, 2 * 3 + 2);
    }

    #[test]
    fn bad_options_are_refused() {
        let r = rec(&[0]);
        let mut sink = Collect(Vec::new(), None);
        for rate in [f64::NAN, -1.0, f64::INFINITY] {
            let o = ReplayOptions {
                rate,
                ..ReplayOptions::default()
            };
            assert!(matches!(
                replay(&r, &o, &mut sink, |_, _| {}),
                Err(ReplayError::BadRate(_))
            ));
        }
        let o = ReplayOptions {
            loops: 0,
            ..ReplayOptions::default()
        };
        assert!(matches!(
            replay(&r, &o, &mut sink, |_, _| {}),
            Err(ReplayError::BadLoops)
        ));
    }

    #[test]
    fn full_tx_queues_are_retried_not_dropped() {
        struct Flaky(u32, u64);
        impl ReplaySink for Flaky {
            fn send(&mut self, _: u16, _: &Frame) -> Result<bool, BusIoError> {
                if self.0 > 0 {
                    self.0 -= 1;
                    return Err(BusIoError::TxQueueFull("vcan0".into()));
                }
                self.1 += 1;
                Ok(true)
            }
        }
        let r = rec(&[0, 1, 2]);
        let mut sink = Flaky(5, 0);
        let s = replay(
            &r,
            &ReplayOptions {
                rate: 0.0,
                ..ReplayOptions::default()
            },
            &mut sink,
            |_, _| {},
        )
        .expect("ok");
        assert_eq!((s.sent, s.tx_full_retries, sink.1), (3, 5, 3));
    }

    #[test]
    fn quantiles_use_nearest_rank() {
        let v: Vec<u64> = (1..=100).collect();
        assert_eq!(quantile(&v, 0.5), 50);
        assert_eq!(quantile(&v, 0.99), 99);
        assert_eq!(quantile(&[], 0.5), 0);
    }
}
