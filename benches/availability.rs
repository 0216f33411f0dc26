//! Availability: how often the main job completes on this host, and why it stops when it does
//! not. `cargo bench --bench availability` runs the default demo and the 6-joint example
//! (`--sim`) N times each (default 50; `CANGATE_AVAIL_RUNS`), with K CPU-bound processes
//! beside them (default 0; `CANGATE_AVAIL_HOGS`, or several as `0,2`), and prints per config
//! and load: runs completed, every stop by class and cause (with no fault injected, each one
//! is a false stop), the worst loop lateness and stall, and the largest external-torque
//! estimate per joint against its collision threshold (the calibration of
//! docs/ARCHITECTURE.md, "Safety model"). `CANGATE_AVAIL_CONFIGS` (comma-separated) picks
//! the configs. Targets (issue 12): 0 false stops in 50 runs idle, at most 1 in 50 with two
//! CPU-bound processes beside it, both configs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

struct Tally {
    runs: u32,
    completed: u32,
    causes: BTreeMap<String, u32>,
    examples: BTreeMap<String, String>,
    lateness_max_us: f64,
    stall_max_ms: f64,
    residual_max: Vec<f64>,
    threshold: Vec<f64>,
    realtime: String,
    steal_ms: f64,
    steal_stopped_ms: Vec<f64>,
}

/// Time the hypervisor took from this machine's CPUs, summed over them (the `steal` column of
/// `/proc/stat`'s `cpu` line), in ms. A guest cannot schedule through it: every thread of the
/// run stalls at once, whatever its priority. `None` off Linux.
fn steal_ms() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let line = stat.lines().find(|l| l.starts_with("cpu "))?;
    let ticks: f64 = line.split_whitespace().nth(8)?.parse().ok()?;
    // USER_HZ is 100 on every Linux this runs on.
    Some(ticks * 10.0)
}

fn env_list(key: &str, default: &str) -> Vec<String> {
    std::env::var(key)
        .unwrap_or_else(|_| default.to_string())
        .split(',')
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .collect()
}

/// K busy-looping shells.
fn hogs(k: usize) -> Vec<Child> {
    (0..k)
        .filter_map(|_| {
            Command::new("sh")
                .args(["-c", "while :; do :; done"])
                .stdout(Stdio::null())
                .spawn()
                .ok()
        })
        .collect()
}

fn one_run(bin: &Path, config: &Path, out: &Path, seed: u32, t: &mut Tally) {
    let steal0 = steal_ms();
    let status = Command::new(bin)
        .args(["run", "--no-record", "--sim", "--seed"])
        .arg(seed.to_string())
        .arg("--config")
        .arg(config)
        .arg("--summary-json")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .output();
    t.runs += 1;
    let stolen = steal0.zip(steal_ms()).map(|(a, b)| b - a);
    t.steal_ms += stolen.unwrap_or(0.0);
    let code = status
        .as_ref()
        .map_or(-1, |o| o.status.code().unwrap_or(-1));
    let json: Option<serde_json::Value> = std::fs::read(out)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    let _ = std::fs::remove_file(out);
    let Some(j) = json else {
        let err = status
            .map(|o| String::from_utf8_lossy(&o.stderr).trim().to_string())
            .unwrap_or_default();
        *t.causes
            .entry(format!("no summary (exit {code}): {err}"))
            .or_default() += 1;
        return;
    };
    if j["result"] == "completed" {
        t.completed += 1;
    } else if let Some(s) = stolen {
        t.steal_stopped_ms.push(s);
    }
    if let Some(stops) = j["stops"].as_array() {
        if let Some(first) = stops.first() {
            // Alike stops count together: the class and what it names (stream or joint),
            // with the first one's full cause as the example.
            let class = first["class"].as_str().unwrap_or("?");
            let what = first["stream"]
                .as_str()
                .or_else(|| first["joint"].as_str())
                .map(|w| format!(" {w}"))
                .unwrap_or_default();
            let key = format!("{class}{what}");
            t.examples
                .entry(key.clone())
                .or_insert_with(|| first["cause"].as_str().unwrap_or("?").to_string());
            *t.causes.entry(key).or_default() += 1;
        }
    } else if j["result"] != "completed" {
        *t.causes
            .entry(format!("ended {}", j["result"]))
            .or_default() += 1;
    }
    let num = |v: &serde_json::Value| v.as_f64().unwrap_or(0.0);
    t.lateness_max_us = t.lateness_max_us.max(num(&j["jitter_us"]["max"]));
    t.stall_max_ms = t.stall_max_ms.max(num(&j["stall_max_ms"]));
    if let Some(r) = j["residual_max_nm"].as_array() {
        t.residual_max.resize(r.len(), 0.0);
        for (m, x) in t.residual_max.iter_mut().zip(r) {
            *m = m.max(num(x));
        }
    }
    if let Some(th) = j["collision_threshold_nm"].as_array() {
        t.threshold = th.iter().map(num).collect();
    }
    if t.realtime.is_empty()
        && let Some(rt) = j.get("realtime")
    {
        t.realtime = rt.to_string();
    }
}

fn main() {
    if !std::env::args().any(|a| a == "--bench") {
        println!("run with `cargo bench --bench availability`");
        return;
    }
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_cangate"));
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let runs: u32 = std::env::var("CANGATE_AVAIL_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(50);
    let configs = env_list(
        "CANGATE_AVAIL_CONFIGS",
        "config/gateway.toml,config/examples/arm6-fd.toml",
    );
    let loads: Vec<usize> = env_list("CANGATE_AVAIL_HOGS", "0")
        .iter()
        .filter_map(|s| s.parse().ok())
        .collect();
    let out = std::env::temp_dir().join(format!("cangate-avail-{}.json", std::process::id()));
    println!(
        "availability: {runs} runs per config and load ({})",
        bin.display()
    );
    for &k in &loads {
        for config in &configs {
            let mut children = hogs(k);
            let mut t = Tally {
                runs: 0,
                completed: 0,
                causes: BTreeMap::new(),
                examples: BTreeMap::new(),
                lateness_max_us: 0.0,
                stall_max_ms: 0.0,
                residual_max: Vec::new(),
                threshold: Vec::new(),
                realtime: String::new(),
                steal_ms: 0.0,
                steal_stopped_ms: Vec::new(),
            };
            for seed in 1..=runs {
                one_run(&bin, &root.join(config), &out, seed, &mut t);
            }
            for c in &mut children {
                let _ = c.kill();
                let _ = c.wait();
            }
            let false_stops = t.runs - t.completed;
            println!(
                "{config}, {k} CPU-bound process(es): {}/{} completed, {false_stops} false stop(s); \
                 worst lateness {:.0} µs, longest stall {:.1} ms",
                t.completed, t.runs, t.lateness_max_us, t.stall_max_ms
            );
            for (key, n) in &t.causes {
                let ex = t.examples.get(key).map_or("", String::as_str);
                println!("  {n} × {key} (first: {ex})");
            }
            let pairs: Vec<String> = t
                .residual_max
                .iter()
                .zip(t.threshold.iter().chain(std::iter::repeat(&f64::NAN)))
                .map(|(r, th)| format!("{r:.2}/{th:.1}"))
                .collect();
            println!(
                "  external torque estimate, largest over the runs / collision threshold: {} N·m",
                pairs.join(", ")
            );
            let stopped: Vec<String> = t
                .steal_stopped_ms
                .iter()
                .map(|s| format!("{s:.0}"))
                .collect();
            println!(
                "  hypervisor steal: {:.0} ms over the {} runs ({:.1} ms a run); during each stopped run: [{}] ms",
                t.steal_ms,
                t.runs,
                t.steal_ms / f64::from(t.runs.max(1)),
                stopped.join(", ")
            );
            if !t.realtime.is_empty() {
                println!("  realtime: {}", t.realtime);
            }
        }
    }
}
