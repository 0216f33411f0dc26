//! `cangate stats`: per-ID counts, periods, jitter, gaps and measured load, on logs whose
//! answer is known by construction, on damaged logs, on a recording of `cangate run`, and
//! against python-can reading the same log.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cangate-it-stats-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Runs `cangate ARGS`: exit code, stdout, stderr.
fn cangate(args: &[&str]) -> (Option<i32>, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_cangate"))
        .args(args)
        .current_dir(root())
        .output()
        .expect("cangate runs");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn stats_json(args: &[&str]) -> serde_json::Value {
    let mut all = vec!["stats", "--json"];
    all.extend_from_slice(args);
    let (code, out, err) = cangate(&all);
    assert_eq!(code, Some(0), "{err}");
    serde_json::from_str(&out).expect("one JSON object")
}

/// The entry of `id_hex` on bus `bus`.
fn entry<'a>(v: &'a serde_json::Value, bus: &str, id_hex: &str) -> &'a serde_json::Value {
    let b = v["buses"]
        .as_array()
        .expect("buses")
        .iter()
        .find(|b| b["bus"] == bus)
        .unwrap_or_else(|| panic!("no bus {bus} in {v}"));
    b["ids"]
        .as_array()
        .expect("ids")
        .iter()
        .find(|e| e["id_hex"] == id_hex)
        .unwrap_or_else(|| panic!("no {id_hex} on {bus} in {v}"))
}

/// A log line at `t_us` µs after 1700000000 s.
fn line(out: &mut String, t_us: u64, bus: &str, frame: &str) {
    let _ = writeln!(
        out,
        "({}.{:06}) {bus} {frame}",
        1_700_000_000 + t_us / 1_000_000,
        t_us % 1_000_000
    );
}

/// Three messages with exact periods: 0x000 (empty, 1 ms), 0x201 on another bus (10 ms,
/// one frame 30 ms late: a gap) and an extended ID (20 ms, its DLC changing twice).
fn known_log() -> String {
    let mut s = String::new();
    let mut events: Vec<(u64, &str, String)> = Vec::new();
    for i in 0..=1000u64 {
        events.push((i * 1000, "can0", "000#".to_string()));
    }
    let mut t = 0;
    for i in 0..50u64 {
        t += if i == 20 { 40_000 } else { 10_000 };
        events.push((t, "can1", format!("201#{:02X}00000000000000", i)));
    }
    for i in 0..30u64 {
        let data = if i == 10 { "0102" } else { "010203" };
        events.push((500 + i * 20_000, "can0", format!("18FF5021#{data}")));
    }
    events.sort_by_key(|e| e.0);
    for (t, bus, f) in &events {
        line(&mut s, *t, bus, f);
    }
    s
}

#[test]
fn stats_of_a_log_with_known_periods() {
    let log = tmp("known.log");
    std::fs::write(&log, known_log()).expect("write");
    let v = stats_json(&[log.to_str().expect("utf-8"), "--dbc", "dbc/robot.dbc"]);
    let z = entry(&v, "can0", "000");
    assert_eq!(z["count"], 1001);
    assert_eq!(z["period_us"]["p50"], 1000.0);
    assert_eq!(z["period_us"]["p99"], 1000.0);
    assert_eq!(z["jitter_us"], 0.0);
    assert_eq!(z["gaps"], 0);
    // ID 0, no data: 34 zero bits from SOF to the CRC, a stuff bit after each five (6), and
    // the 13 fixed bits: 53 bits, 53 µs at 1 Mbit/s, 1001 times over 1 s.
    assert_eq!(z["wire_bits"], 1001 * 53);
    assert_eq!(z["load_pct"], 5.305);

    let e = entry(&v, "can1", "201");
    assert_eq!(e["name"], "Encoder_J1");
    assert_eq!(e["count"], 50);
    assert_eq!(e["period_us"]["p50"], 10_000.0);
    assert_eq!(e["period_us"]["p99"], 40_000.0);
    assert_eq!(e["period_us"]["max"], 40_000.0);
    assert_eq!(e["jitter_us"], 30_000.0);
    assert_eq!(e["gaps"], 1);

    let x = entry(&v, "can0", "18FF5021");
    assert_eq!(x["ext"], true);
    assert_eq!(x["name"], "HumanDistance");
    assert_eq!(x["count"], 30);
    assert_eq!(x["period_us"]["p50"], 20_000.0);
    assert_eq!(x["dlc_changes"], 2);
    assert_eq!(x["dlc"], 3);

    // The text table names the same figures.
    let (code, out, err) = cangate(&["stats", log.to_str().expect("utf-8")]);
    assert_eq!(code, Some(0), "{err}");
    assert!(out.contains("can0: 1031 frames, 0 error frames"), "{out}");
    assert!(out.contains("jitter: p99 − p50 of the period"), "{out}");
}

#[test]
fn a_garbled_or_truncated_log_is_an_error_with_the_line_number() {
    let log = tmp("garbled.log");
    let mut s = String::new();
    line(&mut s, 0, "can0", "123#01");
    line(&mut s, 1000, "can0", "123#02");
    s.push_str("(1700000000.002000) can0 12G#03\n");
    line(&mut s, 3000, "can0", "123#04");
    s.push_str("(1700000000.0040"); // cut off mid-line
    std::fs::write(&log, s).expect("write");
    let path = log.to_str().expect("utf-8");
    let (code, out, err) = cangate(&["stats", path, "--json"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains(&format!("error: {path}: line 3: bad CAN ID")),
        "{err}"
    );
    assert!(err.contains(&format!("error: {path}: line 5:")), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    // What could be read is still counted.
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    assert_eq!(entry(&v, "can0", "123")["count"], 3);

    // Not a log at all: bad usage.
    let (code, _, err) = cangate(&["stats", "/"]);
    assert_eq!(code, Some(2), "{err}");
}

/// A recording made by `cangate run` (the built-in robot on its default config): the counts
/// per ID are those of the same recording converted to a candump log, and each DBC message
/// has its name.
#[test]
fn stats_of_a_cangate_run_recording_match_its_frames() {
    let mcap = tmp("run.mcap");
    let json = tmp("run-summary.json");
    let out = Command::new(env!("CARGO_BIN_EXE_cangate"))
        .args(["run", "--duration", "1.5", "--spin-us", "0", "--record"])
        .arg(&mcap)
        .arg("--summary-json")
        .arg(&json)
        .current_dir(root())
        .output()
        .expect("run");
    assert!(
        mcap.exists(),
        "no recording: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = stats_json(&[mcap.to_str().expect("utf-8"), "--dbc", "dbc/robot.dbc"]);
    let log = tmp("run.log");
    let (code, _, err) = cangate(&[
        "convert",
        mcap.to_str().expect("utf-8"),
        log.to_str().expect("utf-8"),
    ]);
    assert_eq!(code, Some(0), "{err}");
    let mut counts: BTreeMap<(String, String), u64> = BTreeMap::new();
    for l in std::fs::read_to_string(&log).expect("log").lines() {
        let mut parts = l.split(' ');
        let (_, bus, frame) = (parts.next(), parts.next(), parts.next());
        let (bus, frame) = (bus.expect("bus"), frame.expect("frame"));
        let id = frame.split('#').next().expect("id");
        *counts.entry((bus.to_string(), id.to_string())).or_default() += 1;
    }
    assert!(counts.len() > 10, "{counts:?}");
    let mut seen = 0;
    for b in v["buses"].as_array().expect("buses") {
        for e in b["ids"].as_array().expect("ids") {
            let key = (
                b["bus"].as_str().expect("bus").to_string(),
                e["id_hex"].as_str().expect("id").to_string(),
            );
            assert_eq!(e["count"], counts[&key], "{key:?}");
            assert!(e["name"].is_string(), "no name for {key:?}");
            seen += 1;
        }
        assert!(b["load_pct"].as_f64().expect("load") > 1.0, "{b}");
    }
    assert_eq!(seen, counts.len());
    assert_eq!(entry(&v, "robot", "201")["name"], "Encoder_J1");
}

/// python-can's candump reader (`can.io.CanutilsLogReader`, written by others) reads the same
/// log; its per-(channel, ID) counts and period p50 and p99 (nearest rank, in µs) agree with
/// `cangate stats --json`. The log is the recording of the demo run, converted.
#[test]
#[ignore = "needs python3 with python-can (pip install python-can): run by .ci/run"]
fn python_can_agrees_with_stats_on_counts_and_median_periods() {
    let log = tmp("python.log");
    let (code, _, err) = cangate(&[
        "convert",
        "tests/fixtures/recordings/default-nominal.mcap",
        log.to_str().expect("utf-8"),
    ]);
    assert_eq!(code, Some(0), "{err}");
    let script = r#"
import json, math, sys
try:
    import can
except ImportError:
    sys.exit("python-can is missing: pip install python-can")
last, periods, counts = {}, {}, {}
for m in can.io.CanutilsLogReader(sys.argv[1]):
    if m.is_error_frame:
        continue
    key = "%s %X" % (m.channel, m.arbitration_id)
    counts[key] = counts.get(key, 0) + 1
    if key in last:
        periods.setdefault(key, []).append(round((m.timestamp - last[key]) * 1e6))
    last[key] = m.timestamp
def rank(p, q):
    return p[min(len(p), max(1, math.ceil(q * len(p)))) - 1]
med, p99 = {}, {}
for k, p in periods.items():
    p.sort()
    med[k], p99[k] = rank(p, 0.5), rank(p, 0.99)
print(json.dumps({"counts": counts, "p50": med, "p99": p99}))
"#;
    let out = Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(&log)
        .output()
        .expect("python3 runs (install python3 and pip install python-can)");
    assert!(
        out.status.success(),
        "python-can failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let py: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON from python");
    let v = stats_json(&[log.to_str().expect("utf-8")]);
    let mut n = 0;
    for b in v["buses"].as_array().expect("buses") {
        for e in b["ids"].as_array().expect("ids") {
            let key = format!(
                "{} {:X}",
                b["bus"].as_str().expect("bus"),
                e["id"].as_u64().expect("id")
            );
            assert_eq!(e["count"], py["counts"][&key], "count of {key}");
            assert_eq!(
                e["period_us"]["p50"].as_f64(),
                py["p50"][&key].as_f64(),
                "median period of {key}"
            );
            assert_eq!(
                e["period_us"]["p99"].as_f64(),
                py["p99"][&key].as_f64(),
                "p99 of the period of {key}"
            );
            n += 1;
        }
    }
    assert_eq!(n, py["counts"].as_object().expect("counts").len());
    assert!(n > 10);
}
