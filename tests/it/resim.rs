//! Gateway recordings and resim: a run recorded through the journal re-runs bit for bit, the
//! same simulated run recorded twice gives identical files, a fault's stop is reproduced at the
//! same time, a changed config is caught at its first difference, and bad files get clear
//! errors.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use cangate::config::{Loaded, load, parse};
use cangate::engine::journal::{Journal, recording_options};
use cangate::engine::resim::{attached_config, read_journal, resim};
use cangate::harness::lockstep::Lockstep;
use cangate::record::recorder::Recorder;

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cangate-it-resim-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("temp dir");
    d.join(name)
}

/// The live runs (real threads and clock) one at a time: each is a 1 kHz loop and a 4 kHz
/// simulation, and two at once on a small machine starve each other into stale data.
pub(crate) fn live_runs() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn config() -> Loaded {
    load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml")).expect("config")
}

/// Runs the lockstep pair (simulated clock) for `secs` with `faults`, recording the gateway's
/// journal into `path`. Returns the stop times the gateway decided.
pub(crate) fn record_lockstep(path: &Path, faults: &[&str], secs: f64) -> Vec<u64> {
    let cfg = config();
    let mut ls = Lockstep::new(&cfg, 7, faults).expect("lockstep");
    let db = Arc::new(cfg.database().expect("dbc"));
    let opts = recording_options(&cfg, "lockstep", ls.t_ns, db, true).expect("options");
    let rec = Recorder::start_with(path, opts).expect("recorder");
    let buses: Vec<String> = cfg.file.buses.iter().map(|b| b.name.clone()).collect();
    let joints: Vec<String> = cfg.file.joints.iter().map(|j| j.name.clone()).collect();
    ls.set_journal(Some(Journal::new(
        rec.handle().expect("handle"),
        &buses,
        &joints,
    )));
    ls.run(secs);
    ls.set_journal(None);
    let stats = rec.finish().expect("finish");
    assert_eq!(stats.dropped, 0, "a lossless recorder drops nothing");
    ls.gw()
        .supervisor()
        .stops()
        .iter()
        .map(|s| s.t_ns)
        .collect()
}

/// Every message of an MCAP file, in file order: (topic, schema, log time, publish time, data).
type Stream = Vec<(String, String, u64, u64, Vec<u8>)>;

fn messages(path: &Path) -> Stream {
    let buf = std::fs::read(path).expect("read");
    let stream = mcap::read::RawMessageStream::new(&buf).expect("mcap");
    let mut chans = std::collections::HashMap::new();
    let mut out = Vec::new();
    let mut stream = stream;
    while let Some(m) = stream.next() {
        let m = m.expect("message");
        let (topic, schema) = chans
            .entry(m.header.channel_id)
            .or_insert_with(|| {
                let ch = stream.get_channel(m.header.channel_id).expect("channel");
                let schema = ch
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default();
                (ch.topic.clone(), schema)
            })
            .clone();
        out.push((
            topic,
            schema,
            m.header.log_time,
            m.header.publish_time,
            m.data.into_owned(),
        ));
    }
    out
}

fn count(s: &Stream, topic: &str) -> usize {
    s.iter().filter(|m| m.0 == topic).count()
}

#[test]
fn the_same_simulated_run_recorded_twice_gives_identical_message_streams() {
    let (a, b) = (tmp("twice-a.mcap"), tmp("twice-b.mcap"));
    let stops_a = record_lockstep(&a, &["estop@3"], 4.0);
    let stops_b = record_lockstep(&b, &["estop@3"], 4.0);
    assert_eq!(stops_a, stops_b);
    let (ma, mb) = (messages(&a), messages(&b));
    // Not trivially equal: the run enabled, moved, and stopped.
    assert!(ma.len() > 20_000, "only {} messages", ma.len());
    assert_eq!(count(&ma, "/safety/events"), 1);
    assert!(count(&ma, "/gateway/input") >= 3000);
    assert!(count(&ma, "/can/robot/DriveCmd_J1") > 1000);
    assert_eq!(ma.len(), mb.len());
    if let Some(i) = (0..ma.len()).find(|&i| ma[i] != mb[i]) {
        panic!(
            "message {i} differs:\n  {:?}\n  {:?}",
            (&ma[i].0, ma[i].2, String::from_utf8_lossy(&ma[i].4)),
            (&mb[i].0, mb[i].2, String::from_utf8_lossy(&mb[i].4))
        );
    }
}

#[test]
fn resim_reproduces_a_recorded_fault_stop_at_the_same_time() {
    let path = tmp("fault.mcap");
    let stops = record_lockstep(&path, &["drop:encoder1@3"], 5.0);
    assert_eq!(stops.len(), 1, "the dropped encoder stops the run once");
    let buf = std::fs::read(&path).expect("read");
    let j = read_journal(&buf, "fault.mcap").expect("journal");
    assert!(j.damage.is_empty(), "{:?}", j.damage);
    let out = tmp("fault.resim.mcap");
    let r = resim(&j, &config(), &out).expect("resim");
    assert!(r.identical(), "{r:?}");
    assert!(r.sent > 2000 && r.sent == r.recorded_sent, "{r:?}");
    assert_eq!((r.events, r.recorded_events), (1, 1));
    // The new recording's stop: same class, same decision time.
    let m = messages(&out);
    let ev: Vec<serde_json::Value> = m
        .iter()
        .filter(|x| x.0 == "/safety/events")
        .map(|x| serde_json::from_slice(&x.4).expect("json"))
        .collect();
    assert_eq!(ev.len(), 1);
    assert_eq!(ev[0]["t_ns"], stops[0]);
    assert_eq!(ev[0]["class"], "stale");
    // Resim's own recording re-runs identically too.
    let buf2 = std::fs::read(&out).expect("read");
    let j2 = read_journal(&buf2, "fault.resim.mcap").expect("journal");
    let r2 = resim(&j2, &config(), &tmp("fault.resim2.mcap")).expect("resim");
    assert!(r2.identical(), "{r2:?}");
}

#[test]
fn resim_with_a_changed_gain_reports_the_first_difference() {
    let path = tmp("gain.mcap");
    record_lockstep(&path, &[], 3.0);
    let buf = std::fs::read(&path).expect("read");
    let j = read_journal(&buf, "gain.mcap").expect("journal");
    let base = config();
    let text = base
        .text
        .replace("kp_1_s2 = [1600.0, 1600.0]", "kp_1_s2 = [1700.0, 1600.0]");
    assert_ne!(
        text, base.text,
        "the config's gains moved; update this test"
    );
    let changed = parse(&text, &base.path).expect("config");
    let r = resim(&j, &changed, &tmp("gain.resim.mcap")).expect("resim");
    let d = r.first_frame_difference.expect("a difference");
    // Computed torque couples the joints through B(q): joint 1's gain moves either drive's
    // command first.
    assert!(
        d.contains("recorded robot 101#") || d.contains("recorded robot 102#"),
        "{d}"
    );
    assert!(d.contains(" s: "), "the difference says when: {d}");
    // The same config: identical.
    let same = resim(&j, &base, &tmp("gain.same.mcap")).expect("resim");
    assert!(same.identical(), "{same:?}");
}

#[test]
fn resim_refuses_files_that_are_not_gateway_runs_and_recovers_cut_ones() {
    // Not MCAP.
    let p = tmp("not.mcap");
    std::fs::write(&p, b"(1.0) can0 123#00\n").expect("write");
    let e = read_journal(&std::fs::read(&p).expect("read"), "not.mcap").expect_err("refused");
    assert!(e.to_string().contains("not an MCAP file"), "{e}");
    // A bus recording (no journal): converted from a candump log.
    let log = Path::new(env!("CARGO_MANIFEST_DIR")).join("dbc/robot-sample.log");
    let bus = tmp("bus.mcap");
    let st = Command::new(CANGATE)
        .args([
            "convert",
            log.to_str().expect("utf8"),
            bus.to_str().expect("utf8"),
        ])
        .output()
        .expect("convert runs");
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let e = read_journal(&std::fs::read(&bus).expect("read"), "bus.mcap").expect_err("refused");
    assert!(e.to_string().contains("cangate run"), "{e}");
    let out = Command::new(CANGATE)
        .args(["resim", bus.to_str().expect("utf8")])
        .output()
        .expect("resim runs");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("bus.mcap"));
    // A cut recording (a crash): the complete chunks are re-run, and the cut is reported.
    let full = tmp("cut-full.mcap");
    record_lockstep(&full, &[], 4.0);
    let buf = std::fs::read(&full).expect("read");
    let cut = &buf[..buf.len() * 2 / 3];
    let j = read_journal(cut, "cut.mcap").expect("a cut file still has a journal");
    assert!(!j.damage.is_empty(), "the cut is reported");
    let r = resim(&j, &config(), &tmp("cut.resim.mcap")).expect("resim");
    assert!(r.ticks > 500, "{r:?}");
    assert!(
        r.identical(),
        "what the cut file holds re-runs identically: {r:?}"
    );
    assert!(r.caveats.iter().any(|c| c.contains("damage")), "{r:?}");
    assert!(r.caveats.iter().any(|c| c.contains("end record")), "{r:?}");
}

/// The whole path on real threads and clock: `cangate run` with an injected E-stop records by
/// default, and `cangate resim --check` re-runs the recording to the same commands and the same
/// stops. On a quiet machine the run ends in the E-stop; on a loaded one the debug build may
/// stop first for another reason (stale data) or not get through its start-up before the E-stop
/// (exit 1, drives never enabled). Whatever the live run did, resim must do the same.
#[test]
fn a_live_run_with_a_fault_resims_bit_for_bit() {
    let _g = live_runs();
    let dir = tmp("live");
    std::fs::create_dir_all(&dir).expect("dir");
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    let summary = dir.join("summary.json");
    let out = Command::new(CANGATE)
        .current_dir(&dir)
        .args(["run", "--config", config.to_str().expect("utf8")])
        .args(["--fault", "estop@4"])
        .args(["--summary-json", summary.to_str().expect("utf8")])
        .output()
        .expect("run");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let started = match out.status.code() {
        Some(3 | 4) => true,
        Some(1) if stderr.contains("did not start") => false,
        other => panic!("exit {other:?}: {stdout}{stderr}"),
    };
    // Recorded by default, into the current directory.
    let rec: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("dir")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    assert_eq!(rec.len(), 1, "one recording: {rec:?}\n{stdout}");
    let r = Command::new(CANGATE)
        .current_dir(&dir)
        .args(["resim", "--check", "-o", "again.mcap"])
        .arg(&rec[0])
        .output()
        .expect("resim");
    let text = String::from_utf8_lossy(&r.stdout);
    assert_eq!(
        r.status.code(),
        Some(0),
        "{text}{}",
        String::from_utf8_lossy(&r.stderr)
    );
    assert_eq!(text.matches("identical").count(), 2, "{text}");
    if started {
        assert!(stdout.contains("recorded into"), "{stdout}");
        // The stops in the summary are the ones resim decided again.
        let s: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&summary).expect("summary")).expect("json");
        let stops = s["stops"].as_array().expect("stops");
        assert!(!stops.is_empty(), "{s}");
        assert!(
            text.contains(&format!(
                "safety events: {} (recorded {})",
                stops.len(),
                stops.len()
            )),
            "{text}"
        );
        let m = messages(&dir.join("again.mcap"));
        let ev: Vec<serde_json::Value> = m
            .iter()
            .filter(|x| x.0 == "/safety/events")
            .map(|x| serde_json::from_slice(&x.4).expect("json"))
            .collect();
        assert_eq!(ev.len(), stops.len());
        for (e, st) in ev.iter().zip(stops) {
            assert_eq!(e["cause"], st["cause"]);
            assert_eq!(e["category"], st["category"]);
        }
    }
    // --no-record records nothing.
    let nodir = tmp("norecord");
    std::fs::create_dir_all(&nodir).expect("dir");
    let out = Command::new(CANGATE)
        .current_dir(&nodir)
        .args([
            "run",
            "--config",
            config.to_str().expect("utf8"),
            "--no-record",
        ])
        .args(["--duration", "0.3"])
        .output()
        .expect("run");
    assert!(out.status.code().is_some());
    assert_eq!(std::fs::read_dir(&nodir).expect("dir").count(), 0);
}

/// The Python `mcap` reader (the reference reader Foxglove's tooling shares) on a gateway
/// recording: every channel with its schema, consistent counts, the Foxglove transforms, the
/// attachments and the metadata.
#[test]
#[ignore = "needs python3 with the mcap package (pip install mcap): .ci/run runs it with --ignored python_"]
fn python_mcap_reader_reads_a_gateway_recording() {
    let path = tmp("python-gateway.mcap");
    record_lockstep(&path, &["estop@3"], 4.0);
    let ours = messages(&path);
    let script = r#"
import json, sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    r = make_reader(f)
    counts, schemas, first = {}, {}, {}
    for schema, channel, message in r.iter_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        schemas[channel.topic] = [schema.name, schema.encoding, channel.message_encoding]
        json.loads(schema.data)
        first.setdefault(channel.topic, json.loads(message.data))
    s = r.get_summary()
    atts = [[a.name, a.media_type] for a in r.iter_attachments()]
    meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
    print(json.dumps({"counts": counts, "schemas": schemas, "total": s.statistics.message_count,
                      "attachments": atts, "metadata": meta, "first": first}))
"#;
    let out = Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(&path)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "python mcap reader failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON from python");
    assert_eq!(
        v["total"],
        ours.len(),
        "python and we count the same messages"
    );
    for (topic, schema) in [
        ("/can/robot/raw", "cangate.CanFrame"),
        ("/gateway/input", "cangate.GatewayInput"),
        ("/gateway/joint_state", "cangate.JointState"),
        ("/gateway/command", "cangate.JointCommand"),
        ("/gateway/metrics", "cangate.GatewayMetrics"),
        ("/safety/events", "cangate.SafetyEvent"),
        ("/tf", "foxglove.FrameTransforms"),
        ("/can/robot/Encoder_J1", "cangate.dbc.Encoder_J1"),
        ("/can/robot/DriveCmd_J2", "cangate.dbc.DriveCmd_J2"),
    ] {
        assert_eq!(
            v["schemas"][topic],
            serde_json::json!([schema, "jsonschema", "json"]),
            "{topic}"
        );
        assert_eq!(v["counts"][topic], count(&ours, topic), "{topic}");
    }
    // One joint state and one command per tick; decoded signals for every raw frame.
    let ticks = ours
        .iter()
        .filter(|m| m.0 == "/gateway/input" && m.4.ends_with(b"\"op\":\"tick\"}"))
        .count();
    assert!(ticks > 3000, "{ticks} ticks");
    assert_eq!(v["counts"]["/gateway/joint_state"], ticks);
    assert_eq!(v["counts"]["/gateway/command"], ticks);
    let decoded: u64 = v["counts"]
        .as_object()
        .expect("counts")
        .iter()
        .filter(|(t, _)| t.starts_with("/can/robot/") && !t.ends_with("/raw"))
        .map(|(_, n)| n.as_u64().expect("count"))
        .sum();
    assert_eq!(
        decoded,
        v["counts"]["/can/robot/raw"].as_u64().expect("raw")
    );
    assert_eq!(v["counts"]["/safety/events"], 1);
    assert_eq!(v["first"]["/safety/events"]["class"], "estop");
    assert_eq!(
        v["first"]["/gateway/joint_state"]["name"],
        serde_json::json!(["shoulder", "elbow"])
    );
    let tf = &v["first"]["/tf"]["transforms"];
    assert_eq!(
        tf.as_array().expect("transforms").len(),
        3,
        "two links and the tool"
    );
    assert_eq!(tf[2]["child_frame_id"], "tool");
    assert_eq!(tf[2]["parent_frame_id"], "base");
    assert!(tf[2]["rotation"]["w"].is_number());
    assert_eq!(
        v["attachments"],
        serde_json::json!([
            ["gateway.toml", "application/toml"],
            ["robot.dbc", "text/x-dbc"]
        ])
    );
    assert_eq!(v["metadata"]["cangate"]["command"], "lockstep");
    assert_eq!(v["metadata"]["cangate.recorder"]["dropped"], "0");
    let hash = v["metadata"]["cangate"]["config_fnv1a64"]
        .as_str()
        .expect("hash");
    assert_eq!(
        hash,
        format!(
            "{:016x}",
            cangate::engine::journal::fnv1a64(config().text.as_bytes())
        )
    );
}

/// The operator's reset key on a live run: after the E-stop (released 0.3 s later) the run does
/// not end by itself but waits; `r` lines on stdin are answered (refused while a fault is
/// active, accepted once none is); SIGTERM ends it with a controlled stop; and the recording,
/// resets included, re-runs identically. (That motion resumes only after an accepted reset and
/// the demo then completes is tested deterministically in `gateway::after_a_stop_…`; on a
/// loaded machine this debug-build run may take further, false, stops.)
#[test]
fn a_live_run_waits_for_the_reset_key_and_resims_with_its_resets() {
    let _g = live_runs();
    use std::io::Write;
    let dir = tmp("reset");
    std::fs::create_dir_all(&dir).expect("dir");
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    let summary = dir.join("summary.json");
    let rec = dir.join("reset.mcap");
    let mut child = Command::new(CANGATE)
        .current_dir(&dir)
        .args([
            "run",
            "--config",
            config.to_str().expect("utf8"),
            "--wait-reset",
        ])
        .args([
            "--fault",
            "estop@1.5+0.3",
            "--record",
            rec.to_str().expect("utf8"),
        ])
        .args(["--summary-json", summary.to_str().expect("utf8")])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("run");
    let mut stdin = child.stdin.take().expect("stdin");
    // Press the key every 300 ms for 6 s; without --wait-reset the run would have ended at 2 s.
    for _ in 0..20 {
        if child.try_wait().expect("wait").is_some() {
            let out = child.wait_with_output().expect("output");
            panic!(
                "the run ended by itself ({}): {}{}",
                out.status,
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        let _ = stdin.write_all(b"r\n");
        std::thread::sleep(std::time::Duration::from_millis(300));
    }
    let st = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(st.success());
    drop(stdin);
    let out = child.wait_with_output().expect("output");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    // A controlled end. On a loaded machine the start-up may not finish before the E-stop; the
    // run then waits stopped too, and ends "did not start" (exit 1) without a summary.
    // The SIGTERM after the resets: interrupted (exit 5) unless a stop ended it first (3 or 4).
    let not_enabled = stdout.contains("the drives were not enabled yet");
    match out.status.code() {
        Some(0 | 3 | 4 | 5) if !not_enabled => {
            let s: serde_json::Value =
                serde_json::from_slice(&std::fs::read(&summary).expect("summary")).expect("json");
            assert!(
                s["duration_s"].as_f64().expect("duration") > 5.0,
                "it waited: {s}"
            );
            assert!(
                !s["stops"].as_array().expect("stops").is_empty(),
                "the E-stop was logged: {s}"
            );
        }
        // The same case ended by the SIGTERM while still waiting for fresh streams: the summary
        // says the drives were never enabled (exit 5: interrupted).
        Some(1 | 5) if stderr.contains("did not start") || not_enabled => {}
        other => panic!("exit {other:?}: {stdout}{stderr}"),
    }
    assert!(stderr.contains("reset"), "the key was answered: {stderr}");
    // The recording holds the resets and re-runs to the same frames and stops.
    let ops = messages(&rec)
        .into_iter()
        .filter(|m| m.0 == "/gateway/input" && m.4.ends_with(b"\"op\":\"reset\"}"))
        .count();
    assert!(ops >= 10, "{ops} resets recorded");
    let r = Command::new(CANGATE)
        .args(["resim", "--check", "-o"])
        .arg(dir.join("again.mcap"))
        .arg(&rec)
        .output()
        .expect("resim");
    let text = String::from_utf8_lossy(&r.stdout);
    assert_eq!(r.status.code(), Some(0), "{text}");
    assert_eq!(text.matches("identical").count(), 2, "{text}");
}

/// A recording of another journal format (here: one without the format key, as cangate wrote
/// before the gateway's input vocabulary was one enum) is refused with a message that says
/// so, never misread; the same run with the key resims.
#[test]
fn a_recording_of_another_journal_format_is_refused_with_a_clear_message() {
    use cangate::engine::journal::{FORMAT_KEY, FORMAT_VERSION};
    let cfg = config();
    for (name, version) in [
        ("old.mcap", None),
        ("future.mcap", Some("99")),
        ("v2.mcap", Some("2")),
        ("now.mcap", Some("")),
    ] {
        let path = tmp(name);
        let mut ls = Lockstep::new(&cfg, 7, &[]).expect("lockstep");
        let db = Arc::new(cfg.database().expect("dbc"));
        let mut opts = recording_options(&cfg, "lockstep", ls.t_ns, db, true).expect("options");
        assert_eq!(
            opts.metadata.get(FORMAT_KEY),
            Some(&FORMAT_VERSION.to_string())
        );
        match version {
            None => {
                opts.metadata.remove(FORMAT_KEY);
            }
            Some("") => {}
            Some(v) => {
                opts.metadata.insert(FORMAT_KEY.into(), v.into());
            }
        }
        let rec = Recorder::start_with(&path, opts).expect("recorder");
        let buses: Vec<String> = cfg.file.buses.iter().map(|b| b.name.clone()).collect();
        let joints: Vec<String> = cfg.file.joints.iter().map(|j| j.name.clone()).collect();
        ls.set_journal(Some(Journal::new(
            rec.handle().expect("handle"),
            &buses,
            &joints,
        )));
        ls.run(2.0);
        ls.set_journal(None);
        rec.finish().expect("finish");
        let buf = std::fs::read(&path).expect("read");
        let r = read_journal(&buf, name);
        match version {
            Some("") => {
                let j = r.expect("this build's format reads");
                let out = tmp("now.resim.mcap");
                assert!(resim(&j, &cfg, &out).expect("resim").identical());
            }
            _ => {
                let e = r.expect_err("refused").to_string();
                let shown = version.unwrap_or("1");
                assert!(
                    e.contains(&format!("journal format {shown}"))
                        && e.contains(&format!("reads format {FORMAT_VERSION}")),
                    "{e}"
                );
            }
        }
    }
}

/// The collision threshold holds on a recorded nominal run: `default-nominal.mcap` is a live
/// `cangate run` of `config/gateway.toml` on this project's 2-core CI host (real-time
/// scheduling, 10 overruns, a longest stall of 5.5 ms, no stop). Re-run through today's
/// pipeline it must send exactly what the live gateway sent (otherwise the observer is fed other
/// commands than the robot got, and the figure is not the recorded run's: re-record the
/// fixture with `cangate run --record`), and the momentum observer's largest residual must stay
/// under a third of each joint's collision threshold, the margin docs/ARCHITECTURE.md
/// ("Collision thresholds are calibrated") documents.
#[test]
fn the_collision_threshold_holds_on_a_recorded_nominal_run() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/recordings/default-nominal.mcap");
    let buf = std::fs::read(&fixture).expect("read the fixture");
    let j = read_journal(&buf, "default-nominal.mcap").expect("journal");
    assert!(j.damage.is_empty(), "{:?}", j.damage);
    let attached = attached_config(&j, "default-nominal.mcap").expect("attached config");
    let out = tmp("nominal.resim.mcap");
    let r = resim(&j, &attached.loaded, &out).expect("resim");
    assert!(
        r.identical(),
        "the nominal recording no longer resims identically (re-record it): {r:?}"
    );
    assert!(r.ticks > 6000 && r.recorded_events == 0, "{r:?}");
    assert_eq!(r.collision_threshold_nm, vec![12.0, 8.0]);
    assert_eq!(r.residual_max_nm.len(), 2);
    for (j, (m, t)) in r
        .residual_max_nm
        .iter()
        .zip(&r.collision_threshold_nm)
        .enumerate()
    {
        // Zero would mean the observer never ran (nothing was checked).
        assert!(*m > 0.0, "joint {j}: no residual at all: {r:?}");
        assert!(
            *m < t / 3.0,
            "joint {j}: residual {m:.2} N·m is not under a third of its threshold {t} N·m"
        );
    }
    // The command prints the same figures.
    let o = Command::new(CANGATE)
        .arg("resim")
        .arg(&fixture)
        .arg("-o")
        .arg(tmp("nominal.cli.mcap"))
        .output()
        .expect("resim");
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let want = format!(
        "external torque estimate, largest while running / collision threshold: {:.2}/12.0, {:.2}/8.0 N·m\n",
        r.residual_max_nm[0], r.residual_max_nm[1]
    );
    assert!(text.contains(&want), "{text}");
}
