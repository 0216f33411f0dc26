//! The live view's cost to the control loop. `cargo bench --bench live` runs the default demo
//! (`cangate run --duration 3 --no-record`) N times without `--live` and N times with
//! `--live 127.0.0.1:0` and a client subscribed to every channel that reads and discards all
//! it is sent (default N = 5; `CANGATE_BENCH_LIVE_RUNS`), the two kinds alternating, and prints
//! the medians over the runs of what the run summary says the loop measured: lateness past the
//! deadline p50, p99 and max (`jitter_us`; the loop spins to its deadline, so p50 and p99 sit
//! in the histogram's lowest 1 µs bucket either way and only the max shows a tail), the tick's
//! own compute time p50, p99 and max (`compute_us`), overruns and the longest stall, with the
//! runs that had a stop, and for the live runs what the live view sent and dropped. The client is a raw WebSocket over TCP: the upgrade with
//! subprotocol `foxglove.sdk.v1`, one `subscribe` for channel ids 1 to 128 (ids the server
//! has not made are refused in a status message), then reads until the server closes.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::PathBuf;
use std::process::{Command, Stdio};

/// What one run's summary says: the figures (µs, ms, counts) named in [`FIGURES`], whether it
/// ended with no stop, and what the client read.
struct Ran {
    figures: Vec<f64>,
    clean: bool,
    received_bytes: u64,
}

/// The summary's figures compared, as (name printed, JSON pointer).
const FIGURES: [(&str, &str); 8] = [
    ("lateness p50 µs", "/jitter_us/p50"),
    ("lateness p99 µs", "/jitter_us/p99"),
    ("lateness max µs", "/jitter_us/max"),
    ("compute p50 µs", "/compute_us/p50"),
    ("compute p99 µs", "/compute_us/p99"),
    ("compute max µs", "/compute_us/max"),
    ("overruns", "/overruns"),
    ("longest stall ms", "/stall_max_ms"),
];

/// The live view's figures of a live run, as (name printed, JSON pointer).
const LIVE_FIGURES: [(&str, &str); 2] = [
    ("live sent", "/live/sent"),
    ("live dropped", "/live/dropped"),
];

fn subscriber(hostport: &str) -> Option<std::thread::JoinHandle<u64>> {
    let mut s = TcpStream::connect(hostport).ok()?;
    let req = format!(
        "GET / HTTP/1.1\r\nHost: {hostport}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
         Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
    );
    s.write_all(req.as_bytes()).ok()?;
    std::thread::sleep(std::time::Duration::from_millis(300));
    let subs: Vec<String> = (1..=128)
        .map(|i| format!("{{\"id\":{i},\"channelId\":{i}}}"))
        .collect();
    let payload = format!(
        "{{\"op\":\"subscribe\",\"subscriptions\":[{}]}}",
        subs.join(",")
    );
    // A masked client text frame with a zero key, 16-bit length (RFC 6455 §5.2).
    let mut f = vec![0x81, 0x80 | 126];
    f.extend_from_slice(&(payload.len() as u16).to_be_bytes());
    f.extend_from_slice(&[0, 0, 0, 0]);
    f.extend_from_slice(payload.as_bytes());
    s.write_all(&f).ok()?;
    Some(std::thread::spawn(move || {
        let mut buf = vec![0u8; 1 << 16];
        let mut n = 0u64;
        while let Ok(k) = s.read(&mut buf) {
            if k == 0 {
                break;
            }
            n += k as u64;
        }
        n
    }))
}

fn run(bin: &PathBuf, live: bool, dir: &std::path::Path, i: u32) -> Option<Ran> {
    let summary = dir.join(format!("s{i}-{live}.json"));
    let mut cmd = Command::new(bin);
    cmd.args(["run", "--duration", "3", "--no-record", "--summary-json"])
        .arg(&summary)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    if live {
        cmd.args(["--live", "127.0.0.1:0"]);
    }
    let mut child = cmd.spawn().ok()?;
    let mut lines = BufReader::new(child.stderr.take()?).lines();
    let mut reader = None;
    if live {
        for l in lines.by_ref() {
            let l = l.ok()?;
            if let Some(u) = l.strip_prefix("live: ws://") {
                reader = subscriber(u);
                break;
            }
        }
    }
    std::thread::spawn(move || for _ in lines {});
    child.wait().ok()?;
    let received_bytes = reader.and_then(|r| r.join().ok()).unwrap_or(0);
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).ok()?).ok()?;
    let mut figures = Vec::new();
    for (_, p) in FIGURES
        .iter()
        .chain(if live { &LIVE_FIGURES[..] } else { &[] })
    {
        figures.push(j.pointer(p)?.as_f64()?);
    }
    Some(Ran {
        figures,
        clean: j["stops"].as_array().is_some_and(Vec::is_empty),
        received_bytes,
    })
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn main() {
    if !std::env::args().any(|a| a == "--bench") {
        println!("run with `cargo bench --bench live`");
        return;
    }
    let n: u32 = std::env::var("CANGATE_BENCH_LIVE_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5);
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_cangate"));
    let dir = tempfile::tempdir().expect("tempdir");
    let mut results: [Vec<Ran>; 2] = [Vec::new(), Vec::new()];
    for i in 0..n {
        for live in [false, true] {
            match run(&bin, live, dir.path(), i) {
                Some(r) => results[usize::from(live)].push(r),
                None => println!("run {i} (live {live}) gave no summary"),
            }
        }
    }
    for (live, rs) in results.iter().enumerate() {
        let what = if live == 1 {
            "with a live client subscribed to everything"
        } else {
            "without --live"
        };
        let stops = rs.iter().filter(|r| !r.clean).count();
        let names = FIGURES
            .iter()
            .chain(if live == 1 { &LIVE_FIGURES[..] } else { &[] });
        let figures: Vec<String> = names
            .enumerate()
            .map(|(k, (name, _))| {
                let m = median(
                    rs.iter()
                        .filter_map(|r| r.figures.get(k).copied())
                        .collect(),
                );
                format!("{name} {m:.1}")
            })
            .collect();
        let mb = median(rs.iter().map(|r| r.received_bytes as f64 / 1e6).collect());
        println!(
            "{what}: {} runs, medians: {}; runs with a stop {stops}{}",
            rs.len(),
            figures.join(", "),
            if live == 1 {
                format!("; the client read {mb:.1} MB per run")
            } else {
                String::new()
            }
        );
    }
}
