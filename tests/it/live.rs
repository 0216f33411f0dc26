//! `--live`: the Foxglove WebSocket live view of `cangate run` (src/app/live.rs,
//! src/record/live_sink.rs). The protocol is checked by a Python client written from the
//! protocol's description with the `websockets` package (tests/python/live_client.py); the
//! tests here check the address rule and that a client that never reads does not stop a run.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, ChildStderr, Command, Stdio};
use std::time::Duration;

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");

#[test]
fn live_on_an_address_other_than_loopback_is_refused_without_allow_remote() {
    let d = tempfile::tempdir().expect("tempdir");
    let rec = d.path().join("run.mcap");
    let out = Command::new(CANGATE)
        .args([
            "run",
            "--live",
            "0.0.0.0:8765",
            "--duration",
            "1",
            "--record",
        ])
        .arg(&rec)
        .output()
        .expect("runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--live 0.0.0.0:8765: not a loopback address")
            && err.contains("--live-allow-remote"),
        "{err}"
    );
    assert!(!rec.exists(), "nothing is recorded after bad usage");
    let out = Command::new(CANGATE)
        .args([
            "run",
            "--live",
            "robot:8765",
            "--duration",
            "1",
            "--no-record",
        ])
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("expected IP:PORT"));
}

/// `cangate run --live 127.0.0.1:0 --duration S --no-record --summary-json SUMMARY` on the
/// built-in robot; the child and the URL it printed. Its stderr is drained on a thread
/// afterwards.
fn start_live_run(duration_s: &str, summary: &Path) -> (Child, String) {
    let mut child = Command::new(CANGATE)
        .args(["run", "--config", "config/gateway.toml"])
        .args([
            "--live",
            "127.0.0.1:0",
            "--duration",
            duration_s,
            "--no-record",
        ])
        .arg("--summary-json")
        .arg(summary)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cangate starts");
    let stderr: ChildStderr = child.stderr.take().expect("stderr");
    let mut lines = BufReader::new(stderr).lines();
    let mut seen = Vec::new();
    let url = loop {
        match lines.next() {
            Some(Ok(l)) => {
                if let Some(u) = l.strip_prefix("live: ") {
                    break u.to_string();
                }
                seen.push(l);
            }
            _ => panic!("no `live: ws://…` line on stderr: {seen:?}"),
        }
    };
    std::thread::spawn(move || for _ in lines {});
    (child, url)
}

/// Waits for the run (a run of a few seconds that has not ended after a minute is killed: a
/// loop blocked by a client); its exit code and stdout (the summary). The Zenoh tests use it
/// too.
pub(crate) fn finish(mut child: Child) -> (Option<i32>, String) {
    let mut stdout = child.stdout.take().expect("stdout");
    let reader = std::thread::spawn(move || {
        let mut out = String::new();
        let _ = stdout.read_to_string(&mut out);
        out
    });
    let mut status = None;
    for _ in 0..600 {
        if let Some(s) = child.try_wait().expect("wait") {
            status = Some(s);
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let Some(status) = status else {
        let _ = child.kill();
        let _ = child.wait();
        panic!("the run did not end within a minute: something blocked its loop");
    };
    (status.code(), reader.join().expect("stdout reader"))
}

/// A masked client text frame (RFC 6455 §5.2; a zero key leaves the payload as it is).
fn ws_text(payload: &[u8]) -> Vec<u8> {
    let mut f = vec![0x81];
    match payload.len() {
        n if n < 126 => f.push(0x80 | n as u8),
        n => {
            f.push(0x80 | 126);
            f.extend_from_slice(&(n as u16).to_be_bytes());
        }
    }
    f.extend_from_slice(&[0, 0, 0, 0]);
    f.extend_from_slice(payload);
    f
}

/// The `live` part of a `--summary-json` file, checked against the URL the run printed and
/// the summary's line.
fn live_summary(path: &Path, url: &str, out: &str) -> serde_json::Value {
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(path).expect("the summary")).expect("JSON");
    let live = v["live"].clone();
    assert_eq!(
        live["addr"]
            .as_str()
            .map(|a| format!("ws://{a}"))
            .as_deref(),
        Some(url),
        "{live}"
    );
    for k in ["clients", "subscriptions", "sent", "dropped"] {
        assert!(live[k].is_u64(), "{k}: {live}");
    }
    let line = format!(
        "live view {url}: {} clients, {} subscriptions, {} messages sent, {} dropped by the live \
         queue",
        live["clients"], live["subscriptions"], live["sent"], live["dropped"]
    );
    assert!(out.contains(&line), "no `{line}` in {out}");
    live
}

#[test]
fn without_live_the_summary_has_live_null() {
    let _g = crate::resim::live_runs();
    let d = tempfile::tempdir().expect("tempdir");
    let s = d.path().join("s.json");
    let out = Command::new(CANGATE)
        .args(["run", "--config", "config/gateway.toml"])
        .args(["--duration", "0.2", "--no-record", "--summary-json"])
        .arg(&s)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(1), "not started after 0.2 s");
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&s).expect("the summary")).expect("JSON");
    assert!(v.get("live").is_some_and(serde_json::Value::is_null), "{v}");
    assert!(!String::from_utf8_lossy(&out.stdout).contains("live view"));
}

#[test]
fn a_client_that_subscribes_and_never_reads_does_not_stop_the_run() {
    let _g = crate::resim::live_runs();
    let d = tempfile::tempdir().expect("tempdir");
    let summary = d.path().join("s.json");
    let (child, url) = start_live_run("3", &summary);
    let hostport = url.strip_prefix("ws://").expect("ws url");
    let mut s = TcpStream::connect(hostport).expect("connect");
    let req = format!(
        "GET / HTTP/1.1\r\nHost: {hostport}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
         Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
    );
    s.write_all(req.as_bytes()).expect("upgrade request");
    // Every channel id the server may have made (ids it does not have are refused in a status
    // message, which this client does not read either).
    let subs: Vec<String> = (1..=64)
        .map(|i| format!("{{\"id\":{i},\"channelId\":{i}}}"))
        .collect();
    let sub = format!(
        "{{\"op\":\"subscribe\",\"subscriptions\":[{}]}}",
        subs.join(",")
    );
    // Give the server a moment to finish the handshake before the frame.
    std::thread::sleep(Duration::from_millis(300));
    s.write_all(&ws_text(sub.as_bytes())).expect("subscribe");
    // Never read: the server's queue for this client fills and drops its oldest messages.
    let (code, out) = finish(child);
    drop(s);
    assert_eq!(code, Some(0), "{out}");
    assert!(out.contains("  no stops"), "{out}");
    let line = out
        .lines()
        .find(|l| l.starts_with("live view "))
        .unwrap_or_else(|| panic!("no live view line in {out}"));
    assert!(line.contains(" subscriptions"), "{line}");
    assert!(
        !line.contains(" 0 subscriptions"),
        "the subscribe was not seen: {line}"
    );
    let live = live_summary(&summary, &url, &out);
    assert_eq!(live["clients"], 1, "{live}");
    // Messages were handed to the server for it (whose own queue for this client then drops
    // them, uncounted: the `foxglove` crate does not report those drops).
    assert!(live["sent"].as_u64() > Some(1000), "{live}");
}

/// The median of the differences of `t`, ns.
fn median_period(t: &[u64]) -> f64 {
    let mut d: Vec<u64> = t.windows(2).map(|w| w[1].saturating_sub(w[0])).collect();
    d.sort_unstable();
    d.get(d.len() / 2).copied().unwrap_or(0) as f64
}

#[test]
#[ignore = "needs python3 with websockets (pip install websockets): .ci/run runs it with --ignored python_"]
fn python_foxglove_client_gets_joint_states_at_the_control_rate_and_tf_per_link() {
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    let loaded = cangate::config::load(&cfg).expect("config");
    let config = cangate::config::check::check(&loaded)
        .config
        .expect("valid config");
    let joints: Vec<String> = loaded.file.joints.iter().map(|j| j.name.clone()).collect();
    // Two live runs at once starve a Python client (and each other) on a small machine.
    let _g = crate::resim::live_runs();
    let d = tempfile::tempdir().expect("tempdir");
    let summary = d.path().join("s.json");
    let (child, url) = start_live_run("3", &summary);
    let client = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/live_client.py");
    let py = Command::new("python3")
        .arg(&client)
        .args([url.as_str(), "20", "/gateway/joint_state", "/tf"])
        .output()
        .expect("python3 runs");
    let (code, out) = finish(child);
    assert!(
        py.status.success(),
        "the Python client failed (pip install websockets): {}\nthe run ({code:?}): {out}",
        String::from_utf8_lossy(&py.stderr)
    );
    assert_eq!(code, Some(0), "{out}");
    assert!(
        out.contains("  no stops"),
        "a client attached caused a stop: {out}"
    );
    let v: serde_json::Value = serde_json::from_slice(&py.stdout).expect("JSON from the client");
    // The summary's count of what was sent covers at least what this client received.
    let live = live_summary(&summary, &url, &out);
    let received: u64 = ["/gateway/joint_state", "/tf"]
        .iter()
        .map(|t| v["topics"][t]["log_times"].as_array().map_or(0, Vec::len) as u64)
        .sum();
    assert_eq!(live["clients"], 1, "{live}");
    assert!(live["subscriptions"].as_u64() >= Some(2), "{live}");
    assert!(
        received > 0 && live["sent"].as_u64() >= Some(received),
        "received {received}: {live}"
    );
    assert_eq!(v["subprotocol"], "foxglove.sdk.v1");
    assert_eq!(v["server"]["name"], "cangate");
    assert_eq!(
        v["server"]["capabilities"],
        serde_json::json!([]),
        "read-only"
    );
    for (topic, schema) in [
        ("/gateway/joint_state", "cangate.JointState"),
        ("/gateway/command", "cangate.JointCommand"),
        ("/safety/events", "cangate.SafetyEvent"),
        ("/tf", "foxglove.FrameTransforms"),
        ("/joint_states", "foxglove.JointStates"),
        ("/can/robot/raw", "cangate.CanFrame"),
    ] {
        let ch = &v["channels"][topic];
        assert_eq!(ch["schemaName"], schema, "{topic}: {ch}");
        assert_eq!(ch["schemaEncoding"], "jsonschema", "{topic}");
        assert_eq!(ch["encoding"], "json", "{topic}");
    }
    // Joint states: the config's joints, at the control rate (log times).
    let js = &v["topics"]["/gateway/joint_state"];
    let t: Vec<u64> = js["log_times"]
        .as_array()
        .expect("log times")
        .iter()
        .filter_map(serde_json::Value::as_u64)
        .collect();
    assert!(t.len() >= 500, "only {} joint states", t.len());
    let want = 1e9 / config.control_rate_hz;
    let got = median_period(&t);
    assert!(
        (got - want).abs() <= 0.05 * want,
        "joint state period {got} ns, the control period is {want} ns"
    );
    for p in js["payloads"].as_array().expect("payloads") {
        let names: Vec<&str> = p["name"]
            .as_array()
            .expect("names")
            .iter()
            .filter_map(serde_json::Value::as_str)
            .collect();
        assert_eq!(names, joints, "{p}");
        assert_eq!(p["position"].as_array().map(Vec::len), Some(joints.len()));
    }
    // /tf: one transform per link and the tool, about 50 times a second.
    let tf = &v["topics"]["/tf"];
    let payloads = tf["payloads"].as_array().expect("tf payloads");
    assert!(payloads.len() >= 20, "only {} /tf messages", payloads.len());
    let mut frames: Vec<String> = (1..=joints.len()).map(|k| format!("link{k}")).collect();
    frames.push("tool".into());
    for p in payloads {
        let children: Vec<&str> = p["transforms"]
            .as_array()
            .expect("transforms")
            .iter()
            .map(|x| x["child_frame_id"].as_str().unwrap_or(""))
            .collect();
        assert_eq!(children, frames, "{p}");
        for x in p["transforms"].as_array().expect("transforms") {
            assert_eq!(x["parent_frame_id"], "base", "{p}");
        }
    }
    let t: Vec<u64> = tf["log_times"]
        .as_array()
        .expect("log times")
        .iter()
        .filter_map(serde_json::Value::as_u64)
        .collect();
    let got = median_period(&t);
    assert!(
        (18e6..=25e6).contains(&got),
        "/tf period {got} ns, not about 20 ms"
    );
}

/// The shipped Foxglove layout (config/foxglove/cangate.json) names only what the live view
/// serves: every plotted path is a field of its channel's schema, the safety panel shows
/// `/safety/events`, the 3D view follows the frame `/tf` is given in, and every panel the
/// layout tree places has a config.
#[test]
fn the_foxglove_layout_names_only_served_topics_and_fields() {
    use cangate::engine::journal as j;
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/foxglove/cangate.json");
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&path).expect("the layout")).expect("JSON");
    let schemas = [
        (j::JOINT_STATE_TOPIC, j::JOINT_STATE_SCHEMA.text),
        (j::COMMAND_TOPIC, j::COMMAND_SCHEMA.text),
    ];
    let panels = v["configById"].as_object().expect("configById");
    let mut plotted = 0;
    for (id, cfg) in panels {
        if id.starts_with("Plot!") {
            for p in cfg["paths"].as_array().expect("paths") {
                let value = p["value"].as_str().expect("a path");
                let (topic, field) = value.split_once('.').expect("TOPIC.FIELD");
                let field = field.split('[').next().unwrap_or(field);
                let (_, schema) = schemas
                    .iter()
                    .find(|(t, _)| *t == topic)
                    .unwrap_or_else(|| panic!("{id}: {topic} is not served"));
                let s: serde_json::Value = serde_json::from_str(schema).expect("schema");
                assert!(
                    s["properties"].get(field).is_some(),
                    "{id}: {value}: no field {field} in {topic}"
                );
                plotted += 1;
            }
        }
    }
    assert!(plotted >= 6, "{plotted} plotted paths");
    assert_eq!(panels["RawMessages!safety"]["topicPath"], j::SAFETY_TOPIC);
    assert_eq!(panels["3D!arm"]["followTf"], "base");
    fn leaves<'a>(n: &'a serde_json::Value, out: &mut Vec<&'a str>) {
        match n {
            serde_json::Value::String(s) => out.push(s),
            _ => {
                leaves(&n["first"], out);
                leaves(&n["second"], out);
            }
        }
    }
    let mut placed = Vec::new();
    leaves(&v["layout"], &mut placed);
    assert_eq!(placed.len(), panels.len(), "{placed:?}");
    for p in placed {
        assert!(panels.contains_key(p), "{p} has no config");
    }
}
