//! The vcan tier: `cangate replay --live` and `cangate record --live` on vcan0, each serving
//! the frames it sends or receives, raw and decoded, to a Foxglove WebSocket client nobody
//! here wrote (tests/python/live_client.py, the Python `websockets` package); candump is the
//! witness of the bus. (A submodule of `vcan`: it shares its helpers and its lock.)

use std::io::{BufRead as _, BufReader};
use std::path::Path;

use super::*;

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");

/// The EStop frames a log holds after its first one, 10 ms apart.
const FRAMES: usize = 300;

/// At most how many frames a client misses while it subscribes to a channel the server has
/// just advertised (0.5 s of the log under an emulated CPU; 4 were seen).
const SUBSCRIBING: usize = 50;

/// A candump log on the recorded bus `can0`: one EStop frame (ID 5), then after `lead_s`
/// [`FRAMES`] more, 10 ms apart; each with Pressed = 1, PressedInv = 0, AliveCounter = 3,
/// Crc = 0xAB (robot.dbc).
fn estop_log(dir: &Path, lead_s: usize) -> std::path::PathBuf {
    let log = dir.join("estop.log");
    let line = |t_cs: usize| {
        format!(
            "({}.{:06}) can0 005#31000000000000AB\n",
            1000 + t_cs / 100,
            (t_cs % 100) * 10_000
        )
    };
    let text: String = std::iter::once(line(0))
        .chain((0..FRAMES).map(|k| line(lead_s * 100 + k)))
        .collect();
    std::fs::write(&log, text).expect("write the log");
    log
}

const DBC: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/dbc/robot.dbc");

/// A cangate command serving a live view, its server's URL, and the rest of its stderr
/// (collected by a thread).
struct Serving {
    child: Child,
    url: String,
    rest: std::thread::JoinHandle<Vec<String>>,
}

impl Serving {
    /// Starts `cmd` (a cangate command) with `--live 127.0.0.1:0 --dbc DBC`; the URL is the
    /// first `live: ` line on stderr.
    fn start(cmd: &mut Command) -> Serving {
        let mut child = cmd
            .args(["--live", "127.0.0.1:0", "--dbc", DBC])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("cangate starts");
        let stderr = child.stderr.take().expect("stderr");
        let mut lines = BufReader::new(stderr).lines();
        let mut before = Vec::new();
        let url = loop {
            match lines.next() {
                Some(Ok(l)) => match l.strip_prefix("live: ") {
                    Some(u) => break u.to_string(),
                    None => before.push(l),
                },
                _ => panic!("no `live: ws://…` line on stderr: {before:?}"),
            }
        };
        let rest = std::thread::spawn(move || lines.map_while(Result::ok).collect::<Vec<_>>());
        Serving { child, url, rest }
    }

    /// Waits for the command to end, which it must do with success: its stdout.
    fn finish(self) -> String {
        let out = self.child.wait_with_output().expect("the command ends");
        let err = self.rest.join().unwrap_or_default().join("\n");
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(out.status.success(), "{}\n{stdout}\n{err}", out.status);
        stdout
    }
}

/// The Python client on `url` for at most `secs` s, subscribed to `topics`.
fn python_client(url: &str, secs: u32, topics: &[&str]) -> Command {
    let client = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/live_client.py");
    let mut c = Command::new("python3");
    c.arg(client).arg(url).arg(secs.to_string()).args(topics);
    c
}

/// Starts the client and waits (at most a minute) until it says it is connected.
fn connected_client(url: &str, secs: u32, topics: &[&str]) -> Child {
    let mut py = python_client(url, secs, topics)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 runs");
    let stderr = py.stderr.take().expect("stderr");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
    let mut seen = Vec::new();
    loop {
        match rx.recv_timeout(Duration::from_secs(60)) {
            Ok(l) if l == "connected" => return py,
            Ok(l) => seen.push(l),
            Err(_) => {
                panic!("the Python client never connected (pip install websockets): {seen:?}")
            }
        }
    }
}

/// The client's output (checked to have succeeded).
fn client_json(py: &std::process::Output) -> serde_json::Value {
    assert!(
        py.status.success(),
        "the Python client failed (pip install websockets): {}",
        String::from_utf8_lossy(&py.stderr)
    );
    serde_json::from_slice(&py.stdout).expect("JSON from the client")
}

/// What the client got on `bus`: the raw frames (how many), each the log's EStop frame, and
/// the decoded EStop messages, each with the log's values and `tx` as given.
fn check_received(v: &serde_json::Value, bus: &str, tx: bool) -> usize {
    let raw_topic = format!("/can/{bus}/raw");
    let dec_topic = format!("/can/{bus}/EStop");
    assert_eq!(
        v["channels"][&raw_topic]["schemaName"], "cangate.CanFrame",
        "{v}"
    );
    let raw_n = v["topics"][&raw_topic]["log_times"]
        .as_array()
        .map_or(0, Vec::len);
    assert!(
        raw_n > 100 && raw_n <= FRAMES + 1,
        "{raw_n} raw frames received on {raw_topic}, {FRAMES} sent"
    );
    for p in v["topics"][&raw_topic]["payloads"].as_array().expect("raw") {
        // base64 of 31 00 00 00 00 00 00 AB
        assert_eq!(
            (&p["id"], &p["len"], &p["data"]),
            (
                &serde_json::json!(5),
                &serde_json::json!(8),
                &serde_json::json!("MQAAAAAAAKs=")
            ),
            "{p}"
        );
    }
    let decoded = v["topics"][&dec_topic]["payloads"]
        .as_array()
        .expect("decoded payloads");
    assert!(!decoded.is_empty(), "no decoded EStop on {dec_topic}: {v}");
    for p in decoded {
        let values: Vec<Option<f64>> = ["Pressed", "PressedInv", "AliveCounter", "Crc"]
            .iter()
            .map(|k| p[k].as_f64())
            .collect();
        assert_eq!(
            values,
            [Some(1.0), Some(0.0), Some(3.0), Some(171.0)],
            "{p}"
        );
        // `tx` is there for what cangate sent, absent for what it received.
        assert_eq!(
            p.get("tx").and_then(|t| t.as_bool()).unwrap_or(false),
            tx,
            "{p}"
        );
    }
    raw_n
}

/// The command's own account (its `live view …` line): one client, and at least `received`
/// messages sent.
fn check_live_line(stdout: &str, received: usize) {
    let line = stdout
        .lines()
        .find(|l| l.starts_with("live view "))
        .unwrap_or_else(|| panic!("no live view line in:\n{stdout}"));
    assert!(line.contains(" 1 clients,"), "{line}");
    let sent: u64 = line
        .split(", ")
        .find_map(|p| p.strip_suffix(" messages sent"))
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no sent count in {line}"));
    assert!(sent >= received as u64, "{line}: the client got {received}");
    assert!(line.contains(", 0 dropped by the live queue"), "{line}");
}

#[tokio::test]
#[ignore = "needs vcan0 and python3 with websockets: run tests/vm/run"]
async fn vcan_live_replay_serves_what_it_sends_raw_and_decoded() {
    let _g = serial().await;
    let dir = tempfile::tempdir().expect("tempdir");
    // The log's 15 s gap after its first frame leaves the client (slow to start under an
    // emulated CPU) time to connect before the rest is sent.
    let log = estop_log(dir.path(), 15);
    let cap = Candump::start(&["vcan0"]).await;
    let replay = Serving::start(
        Command::new(CANGATE)
            .arg("replay")
            .arg(&log)
            .args(["--bus", "vcan0"]),
    );
    let py = connected_client(&replay.url, 60, &["/can/can0/raw", "/can/can0/EStop"]);
    let stdout = replay.finish();
    // Every frame went onto the bus.
    let seen = read_log(&cap.finish().await);
    assert_eq!(seen.len(), FRAMES + 1, "candump saw {} frames", seen.len());
    assert!(seen.iter().all(|(bus, f, _)| bus == "vcan0"
        && f.id() == sid(5)
        && f.data() == [0x31, 0, 0, 0, 0, 0, 0, 0xAB]));
    // The client, connected during the gap, got the frames after it under the recorded bus's
    // name: all but the first few, which make the channel that the server then advertises
    // and the client subscribes to (a channel exists once a message for it came).
    let py = py.wait_with_output().expect("the client ends");
    let received = check_received(&client_json(&py), "can0", true);
    assert!(
        (FRAMES - SUBSCRIBING..=FRAMES + 1).contains(&received),
        "{received} raw frames received, {FRAMES} sent after the client connected"
    );
    check_live_line(&stdout, received);
}

#[tokio::test]
#[ignore = "needs vcan0 and python3 with websockets: run tests/vm/run"]
async fn vcan_live_record_serves_what_it_receives_raw_and_decoded() {
    let _g = serial().await;
    let dir = tempfile::tempdir().expect("tempdir");
    let log = estop_log(dir.path(), 0);
    let mcap = dir.path().join("rec.mcap");
    let before = raw_listeners("vcan0");
    let record = Serving::start(
        Command::new(CANGATE)
            .args(["record", "--bus", "vcan0", "--duration", "90", "-o"])
            .arg(&mcap),
    );
    wait_for_listener("vcan0", before, WAIT);
    let py = connected_client(&record.url, 60, &["/can/vcan0/raw", "/can/vcan0/EStop"]);
    // The log onto vcan0 by another process (3 s), the client connected.
    let (st, o, e) = Background::spawn(
        Command::new(CANGATE)
            .arg("replay")
            .arg(&log)
            .args(["--bus", "vcan0"]),
    )
    .wait(Duration::from_secs(40));
    assert!(st.success(), "replay: {o}\n{e}");
    // SIGTERM ends a recording as `--duration` does (closed properly, the live line printed).
    std::thread::sleep(Duration::from_millis(500));
    let st = Command::new("kill")
        .args(["-TERM", &record.child.id().to_string()])
        .status()
        .expect("run kill");
    assert!(st.success(), "kill -TERM record");
    let stdout = record.finish();
    let py = py.wait_with_output().expect("the client ends");
    let received = check_received(&client_json(&py), "vcan0", false);
    check_live_line(&stdout, received);
    // The recording holds every frame, whatever the live view did.
    let mut estops = 0usize;
    cangate::record::logfile::read_frames(&mcap, |bus, ev, _| {
        if let BusEvent::Frame(f) = ev
            && bus == "vcan0"
            && f.id() == sid(5)
        {
            estops += 1;
        }
        Ok::<(), std::convert::Infallible>(())
    })
    .expect("read the recording");
    assert_eq!(estops, FRAMES + 1, "EStop frames in the recording");
}
