//! Control-loop timing at 1 kHz on this machine (budget: period jitter p99 ≤ 50 µs).
//! `cargo bench --bench jitter` runs the loop of `runtime::periodic` for 10 s
//! (`CANGATE_BENCH_JITTER_S` to change) and prints the lateness past each deadline and the
//! period jitter |period − 1 ms|, p50/p99/max, for several spin margins.

use std::time::{Duration, Instant};

use cangate::engine::histogram::Histogram;
use cangate::engine::periodic::Periodic;

fn main() {
    if !std::env::args().any(|a| a == "--bench") {
        println!("run with `cargo bench --bench jitter`");
        return;
    }
    let secs: f64 = std::env::var("CANGATE_BENCH_JITTER_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10.0);
    for spin_us in [0u64, 100, 200, 400] {
        let mut p = Periodic::new(Duration::from_millis(1), Duration::from_micros(spin_us));
        let mut late = Histogram::new();
        let mut jitter = Histogram::new();
        let mut missed = 0;
        let mut last = Instant::now();
        let n = (secs * 1000.0) as u64;
        for i in 0..n {
            let t = p.wait();
            let now = Instant::now();
            if i > 0 {
                let period = now.duration_since(last).as_nanos() as i64;
                jitter.record((period - 1_000_000).unsigned_abs());
            }
            last = now;
            late.record(t.lateness_ns);
            missed += t.missed;
        }
        let us = |ns: u64| ns as f64 / 1e3;
        println!(
            "spin {spin_us:>3} µs: lateness p50 {:.1} p99 {:.1} max {:.1} µs; period jitter p50 {:.1} p99 {:.1} max {:.1} µs; missed {missed} of {n}",
            us(late.quantile_ns(0.5)),
            us(late.quantile_ns(0.99)),
            us(late.max_ns()),
            us(jitter.quantile_ns(0.5)),
            us(jitter.quantile_ns(0.99)),
            us(jitter.max_ns())
        );
    }
}
