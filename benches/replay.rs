//! Replay timing and recording load, on the in-process bus. Not a divan bench: each figure is
//! one long run. `cargo bench --bench replay` prints:
//!
//! 1. replay of a 60 s log (4 frames per ms) onto the in-process bus: timing error per frame
//!    p50/p99/max and end-of-log drift (budget: p99 ≤ 100 µs, drift ≤ 1 ms);
//! 2. recording four 1 Mbit/s buses at full load (9 009 frames/s each, the most an 8-byte
//!    frame allows with no stuffing) for 10 s: frames sent, recorded, dropped (budget: none
//!    lost).
//!
//! `CANGATE_BENCH_REPLAY_S` and `CANGATE_BENCH_RECORD_S` shorten the runs.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use cangate::can::virtual_bus::{NodeOptions, VirtualBus, VirtualNode};
use cangate::can::{BusEvent, BusIoError, CanBus, CanId, Frame};
use cangate::clock::{Clock, SystemClock};
use cangate::record::recorder::Recorder;
use cangate::record::replay::{Recording, ReplayOptions, ReplaySink, replay};

fn secs(var: &str, default: f64) -> f64 {
    std::env::var(var)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

struct Node(VirtualNode);
impl ReplaySink for Node {
    fn send(&mut self, _bus: u16, frame: &Frame) -> Result<bool, BusIoError> {
        self.0.send_now(frame).map(|()| true)
    }
}

fn bench_replay() {
    let dur = secs("CANGATE_BENCH_REPLAY_S", 60.0);
    let mut rec = Recording::default();
    let n = (dur * 1000.0) as u64;
    for ms in 0..n {
        for k in 0..4u16 {
            let f = Frame::new(CanId::Standard(0x100 + k), &[k as u8; 8]).expect("valid");
            rec.push(
                "can0",
                &BusEvent::Frame(f),
                1_000_000_000 + ms * 1_000_000 + u64::from(k) * 10_000,
            );
        }
    }
    let bus = VirtualBus::new("bench");
    let rx = bus.node(NodeOptions {
        capacity: 1 << 20,
        ..NodeOptions::default()
    });
    let done = Arc::new(AtomicBool::new(false));
    let d2 = done.clone();
    let drain = std::thread::spawn(move || {
        let mut got = 0u64;
        while !d2.load(Ordering::Relaxed) {
            while rx.try_recv().is_some() {
                got += 1;
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        while rx.try_recv().is_some() {
            got += 1;
        }
        got
    });
    let mut sink = Node(bus.node(NodeOptions::default()));
    let s = replay(&rec, &ReplayOptions::default(), &mut sink, |_, _| {}).expect("replay");
    done.store(true, Ordering::Relaxed);
    let got = drain.join().expect("drain thread");
    println!(
        "replay {:.0} s log, {} frames: timing error p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs; end drift {:.1} µs (last frame {:.1} µs); wall {:.3} s vs {:.3} s scheduled; received {}",
        dur,
        s.sent,
        s.error_p50_us,
        s.error_p99_us,
        s.error_max_us,
        s.end_drift_us,
        s.last_frame_us,
        s.wall_s,
        s.scheduled_s,
        got
    );
}

fn bench_record() {
    let dur = secs("CANGATE_BENCH_RECORD_S", 10.0);
    const PER_BUS_FPS: u64 = 9009;
    let path =
        std::env::temp_dir().join(format!("cangate-bench-record-{}.mcap", std::process::id()));
    let recorder =
        Recorder::start(&path, BTreeMap::new(), Vec::new(), 1 << 16, 0).expect("recorder");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let mut senders = Vec::new();
    let mut listeners = Vec::new();
    let mut overflow = Vec::new();
    for b in 0..4 {
        let bus = VirtualBus::new(&format!("can{b}"));
        let mut node = bus.node(NodeOptions::default());
        overflow.push(node.overflow_counter());
        let h = recorder.handle().expect("handle");
        let name: Arc<str> = Arc::from(format!("can{b}").as_str());
        listeners.push(rt.spawn(async move {
            let mut n = 0u64;
            while let Ok(Ok(ev)) =
                tokio::time::timeout(Duration::from_millis(500), node.recv()).await
            {
                h.frame(&name, &ev, SystemClock.now_ns());
                n += 1;
            }
            n
        }));
        let tx = bus.node(NodeOptions::default());
        senders.push(std::thread::spawn(move || {
            let start = Instant::now();
            let total = (dur * PER_BUS_FPS as f64) as u64;
            let mut sent = 0u64;
            while sent < total {
                let due = ((start.elapsed().as_secs_f64() * PER_BUS_FPS as f64) as u64).min(total);
                while sent < due {
                    let f = Frame::new(CanId::Standard((sent % 0x7FF) as u16), &sent.to_le_bytes())
                        .expect("valid");
                    tx.send_now(&f).expect("virtual send");
                    sent += 1;
                }
                std::thread::sleep(Duration::from_micros(500));
            }
            sent
        }));
    }
    let sent: u64 = senders.into_iter().map(|t| t.join().expect("sender")).sum();
    let heard: u64 = listeners
        .into_iter()
        .map(|l| rt.block_on(l).expect("listener"))
        .sum();
    let stats = recorder.finish().expect("finish");
    let lost_in_bus: u64 = overflow.iter().map(|c| c.load(Ordering::Relaxed)).sum();
    println!(
        "record 4 buses x {PER_BUS_FPS} frames/s for {dur:.0} s: sent {sent}, heard {heard}, recorded {}, dropped by recorder {}, lost in bus queues {lost_in_bus}",
        stats.frames, stats.dropped
    );
    let _ = std::fs::remove_file(&path);
}

fn main() {
    // `cargo test --benches` runs bench binaries with --bench absent; keep that cheap.
    if !std::env::args().any(|a| a == "--bench") {
        println!("run with `cargo bench --bench replay`");
        return;
    }
    bench_record();
    bench_replay();
}
