//! Exit codes, signals, outputs and a full disk, on the real binary (issue 13's run and
//! small-command cases): bad usage is exit 2 before anything is written; a full disk during
//! `run --record` keeps the summary, the stops and the exit code; a closed or full stdout keeps
//! the run's code, and is exit 0 or 1 (never 2) for decode, encode and model; SIGHUP, SIGQUIT,
//! SIGTERM and SIGINT stop the robot in a controlled way and the run says it was interrupted
//! (exit 5); the reset key survives a line that is not UTF-8.
//!
//! The live runs use the 50 Hz fault-test config (`tests/fixtures/config/vcan-faults.toml`)
//! on the built-in simulated robot (`--sim`): its only stops are the injected ones.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");

/// The start line `run` writes on stderr once the drives are enabled.
const STARTED: &str = "run: the drives are enabled after ";

fn faults_config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/config/vcan-faults.toml")
}

fn robot_dbc() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("dbc/robot.dbc")
}

/// `cangate run --sim --spin-us 0 --config <the 50 Hz config>`, then `args`.
fn run_cmd(args: &[&str]) -> Command {
    let mut c = Command::new(CANGATE);
    c.args(["run", "--sim", "--spin-us", "0", "--config"])
        .arg(faults_config())
        .args(args);
    c
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn json(path: &Path) -> serde_json::Value {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_slice(&bytes).expect("the summary is JSON")
}

/// A stdout whose reader is already gone: every write fails with EPIPE.
fn closed_pipe() -> Stdio {
    let (r, w) = std::io::pipe().expect("pipe");
    drop(r);
    Stdio::from(w)
}

/// A stdout on a full disk: every write fails with ENOSPC.
fn full_disk() -> Stdio {
    let f = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .expect("/dev/full");
    Stdio::from(f)
}

/// Waits for `child` at most `limit`; kills it (by its own handle) and fails when it runs on.
fn wait_bounded(mut child: Child, limit: Duration, what: &str) -> Output {
    let t = Instant::now();
    while child.try_wait().expect("try_wait").is_none() {
        if t.elapsed() > limit {
            let _ = child.kill();
            let out = child.wait_with_output().expect("wait");
            panic!(
                "{what}: still running after {limit:?}: {}",
                text(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().expect("wait")
}

/// A live `run` whose stderr is read line by line as it comes; killed (by its own handle)
/// if the test ends before it does.
struct Live {
    child: Option<Child>,
    lines: Receiver<String>,
    stderr: Arc<Mutex<String>>,
}

impl Drop for Live {
    fn drop(&mut self) {
        if let Some(c) = &mut self.child {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Live {
    fn spawn(mut cmd: Command) -> Live {
        let mut child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn cangate run");
        let err = child.stderr.take().expect("stderr");
        let (tx, lines) = channel();
        let stderr = Arc::new(Mutex::new(String::new()));
        let all = stderr.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                if let Ok(mut a) = all.lock() {
                    a.push_str(&line);
                    a.push('\n');
                }
                let _ = tx.send(line);
            }
        });
        Live {
            child: Some(child),
            lines,
            stderr,
        }
    }

    fn stderr(&self) -> String {
        self.stderr.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// Waits for a stderr line starting with `prefix`; whether it came within `limit`. (The
    /// callers go on without it and assert it at the end, so that a binary without the line
    /// still fails on what the test is about.)
    fn wait_for(&self, prefix: &str, limit: Duration) -> bool {
        let t = Instant::now();
        while t.elapsed() < limit {
            match self.lines.recv_timeout(Duration::from_millis(100)) {
                Ok(l) if l.starts_with(prefix) => return true,
                Ok(_) | Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
            }
        }
        false
    }

    /// Sends `signal` (`HUP`, `TERM`, …) to the run, by its process id.
    fn signal(&self, signal: &str) {
        let pid = self.child.as_ref().map_or(0, Child::id).to_string();
        let st = Command::new("sh")
            .args(["-c", "kill -s \"$1\" \"$2\"", "sh", signal, &pid])
            .status()
            .expect("sh kill");
        assert!(st.success(), "kill -s {signal} {pid}");
    }

    fn finish(mut self, limit: Duration) -> (Option<i32>, String, String) {
        let stderr = self.stderr.clone();
        let child = self.child.take().expect("the run");
        let out = wait_bounded(child, limit, "cangate run");
        // The reader thread ends with the pipe.
        std::thread::sleep(Duration::from_millis(50));
        let err = stderr.lock().map(|s| s.clone()).unwrap_or_default();
        (out.status.code(), text(&out.stdout), err)
    }
}

/// Files in `dir` other than `keep`.
fn others(dir: &Path, keep: &[&str]) -> Vec<String> {
    std::fs::read_dir(dir)
        .expect("dir")
        .filter_map(Result::ok)
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| !keep.contains(&n.as_str()))
        .collect()
}

/// Defect 12: a bad `--fault` is bad usage (exit 2), found before the recording is created,
/// so an existing file at `--record` is untouched and nothing is left beside it. A huge spec
/// is not echoed whole.
#[test]
fn a_bad_fault_is_usage_and_leaves_the_recording_untouched() {
    let dir = tempfile::tempdir().expect("tempdir");
    let keep = dir.path().join("keep.mcap");
    std::fs::write(&keep, b"an earlier recording").expect("write");
    let huge = format!("estop@{}", "9".repeat(100_000));
    for spec in [
        "bogus",
        "estop@-1",
        "estop@nan",
        "human:inf",
        "drop:encoder99@1",
        huge.as_str(),
    ] {
        let out = run_cmd(&["--fault", spec, "--duration", "1", "--record"])
            .arg(&keep)
            .output()
            .expect("run");
        let err = text(&out.stderr);
        let short = &spec[..spec.len().min(40)];
        assert_eq!(out.status.code(), Some(2), "{short}: {err}");
        assert!(out.stdout.is_empty(), "{}", text(&out.stdout));
        assert_eq!(
            std::fs::read(&keep).expect("read"),
            b"an earlier recording",
            "{short}"
        );
        assert_eq!(others(dir.path(), &["keep.mcap"]), Vec::<String>::new());
        assert!(err.contains("--fault '"), "{err}");
        assert!(
            err.len() < 600,
            "the spec is echoed whole: {} bytes",
            err.len()
        );
    }
    // `--fault` on a config with real buses is bad usage too (the robot is another process).
    let out = Command::new(CANGATE)
        .args(["run", "--config"])
        .arg(faults_config())
        .args(["--fault", "estop@1", "--record"])
        .arg(&keep)
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
    assert_eq!(std::fs::read(&keep).expect("read"), b"an earlier recording");
    assert_eq!(others(dir.path(), &["keep.mcap"]), Vec::<String>::new());
}

/// Defect 13: a `--summary-json` that cannot be written is found before the run (exit 2, no
/// summary printed, no run, no file left behind).
#[test]
fn an_unwritable_summary_json_is_found_before_the_run() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("a-file");
    std::fs::write(&file, b"x").expect("write");
    for bad in [
        PathBuf::from("/nonexistent/s.json"),
        file.join("s.json"),
        dir.path().to_path_buf(),
    ] {
        let t = Instant::now();
        let out = run_cmd(&["--no-record", "--fault", "estop@1", "--summary-json"])
            .arg(&bad)
            .output()
            .expect("run");
        let err = text(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{}: {err}", bad.display());
        assert!(err.starts_with("error: --summary-json "), "{err}");
        assert!(!err.contains(".partial"), "temporary name in: {err}");
        assert!(!err.contains(STARTED), "the run started: {err}");
        assert!(out.stdout.is_empty(), "{}", text(&out.stdout));
        assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());
    }
    // The recording's file likewise (exit 2, before the run).
    let out = run_cmd(&["--fault", "estop@1", "--record", "/nonexistent/r.mcap"])
        .output()
        .expect("run");
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.starts_with("error: --record /nonexistent/r.mcap: No such file or directory"),
        "{err}"
    );
    assert!(!err.contains(".partial"), "{err}");
    assert!(!err.contains(STARTED), "the run started: {err}");
    assert_eq!(others(dir.path(), &["a-file"]), Vec::<String>::new());
}

/// Defect 3: `run ... | true` with an E-stop: no panic, nothing lost, exit 4, and the JSON
/// summary written (in place of an older one).
#[test]
fn a_closed_stdout_keeps_the_estop_code_and_the_json_summary() {
    let _g = crate::resim::live_runs();
    let dir = tempfile::tempdir().expect("tempdir");
    let s = dir.path().join("s.json");
    std::fs::write(&s, b"old").expect("write");
    let child = run_cmd(&["--no-record", "--fault", "estop@1", "--summary-json"])
        .arg(&s)
        .stdout(closed_pipe())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run");
    let out = wait_bounded(child, Duration::from_secs(60), "run | true");
    let err = text(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(out.status.code(), Some(4), "{err}");
    let j = json(&s);
    assert_eq!(j["result"], "emergency_stop", "{j}");
    assert_eq!(j["stops"][0]["class"], "estop", "{j}");
    assert_eq!(others(dir.path(), &["s.json"]), Vec::<String>::new());
}

/// Runs `run --sim` on the 50 Hz config with `args`, recording onto a 1 MiB tmpfs (in a
/// private mount namespace) with about 60 KB left: the recording fails at its first chunk.
/// Returns the directory holding `stdout`, `stderr`, `rc`, `s.json`, `rec.mcap` (what is at
/// the path afterwards), `partial.mcap` and `ls`, and the tmpfs path.
fn run_on_a_full_disk(args: &str) -> (tempfile::TempDir, PathBuf) {
    let out_dir = tempfile::tempdir().expect("tempdir");
    let small = out_dir.path().join("small");
    std::fs::create_dir(&small).expect("mkdir");
    // Inside the namespace: mount, fill the disk to ~60 KB of room (the report's filler),
    // run, and copy out what is there afterwards.
    let script = r#"
        set -e
        mount -t tmpfs -o size=1m tmpfs "$SMALL" || { echo "mount -t tmpfs refused" >&2; exit 97; }
        printf 'an earlier recording' > "$SMALL/rec.mcap"
        head -c 987136 /dev/zero > "$SMALL/filler"
        set +e
        "$CANGATE" run --sim --spin-us 0 --config "$CONFIG" $ARGS \
            --record "$SMALL/rec.mcap" --summary-json "$OUT/s.json" > "$OUT/stdout" 2> "$OUT/stderr"
        echo $? > "$OUT/rc"
        cp "$SMALL/rec.mcap" "$OUT/rec.mcap"
        for p in "$SMALL"/.rec.mcap.*.partial; do cp "$p" "$OUT/partial.mcap"; done
        ls -A "$SMALL" > "$OUT/ls"
    "#;
    let run = Command::new("unshare")
        .args(["-m", "sh", "-c", script])
        .env("SMALL", &small)
        .env("OUT", out_dir.path())
        .env("CANGATE", CANGATE)
        .env("CONFIG", faults_config())
        .env("ARGS", args)
        .output();
    let run = match run {
        Ok(r) => r,
        Err(e) => panic!("cannot start `unshare -m` ({e}): this test needs util-linux's unshare"),
    };
    assert!(
        run.status.success(),
        "`unshare -m` + `mount -t tmpfs` failed ({:?}): {} -- this test needs root (CI runs as root)",
        run.status.code(),
        text(&run.stderr)
    );
    (out_dir, small)
}

/// Defect 2 and "ENOSPC is never named": `run --record` onto a 1 MiB tmpfs that fills up
/// during the run. The run warns at once naming ENOSPC, goes on, and ends with its summary,
/// its E-stop, exit 4 and the recording's failure (text and JSON); the existing file at the
/// path is left as it was and the part recorded is kept under its temporary name.
///
/// Needs root for the mount (CI runs as root); it runs in a private mount namespace
/// (`unshare -m`), so nothing stays mounted. A refused mount fails the test, saying why.
#[test]
fn a_full_disk_mid_run_keeps_the_summary_the_stops_and_the_exit_code() {
    let _g = crate::resim::live_runs();
    let (out_dir, small) = run_on_a_full_disk("--fault estop@3");
    let read = |n: &str| std::fs::read_to_string(out_dir.path().join(n)).unwrap_or_default();
    let (stdout, stderr) = (read("stdout"), read("stderr"));
    assert_eq!(read("rc").trim(), "4", "{stdout}{stderr}");
    // At once, one line naming ENOSPC, and the run went on.
    let warnings: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("recording failed"))
        .collect();
    assert_eq!(warnings.len(), 1, "{stderr}");
    assert!(
        warnings[0].contains("No space left on device (os error 28)")
            && warnings[0].ends_with("the run goes on unrecorded"),
        "{stderr}"
    );
    // The summary, its stop and the recording's failure next to them.
    assert!(stdout.starts_with("run emergency stop after "), "{stdout}");
    assert!(stdout.contains("category 0 — estop"), "{stdout}");
    assert!(
        stdout.contains("recording FAILED: ") && stdout.contains("No space left on device"),
        "{stdout}"
    );
    let j = json(&out_dir.path().join("s.json"));
    assert_eq!(j["result"], "emergency_stop", "{j}");
    let rec = &j["recording"];
    assert_eq!(rec["complete"], false, "{j}");
    assert!(
        rec["error"]
            .as_str()
            .is_some_and(|e| e.contains("No space left on device (os error 28)")),
        "{j}"
    );
    // The file at the path is the earlier one; the part recorded is kept, named, and an MCAP.
    assert_eq!(read("rec.mcap"), "an earlier recording");
    let partial = rec["partial"].as_str().expect("the partial's path");
    assert!(
        partial.starts_with(&small.display().to_string()),
        "{partial}"
    );
    assert!(stdout.contains(partial), "{stdout}");
    let kept = std::fs::read(out_dir.path().join("partial.mcap")).expect("the partial is kept");
    assert!(kept.starts_with(b"\x89MCAP0\r\n"), "{} bytes", kept.len());
}

/// "ENOSPC is never named": `run --record /dev/full` names it, and `/dev/full` is written in
/// place (a device is never replaced by a rename).
#[test]
fn a_recording_onto_dev_full_names_enospc() {
    let _g = crate::resim::live_runs();
    let out = run_cmd(&["--fault", "estop@1", "--record", "/dev/full"])
        .output()
        .expect("run");
    let err = text(&out.stderr);
    assert!(
        err.contains("No space left on device (os error 28)"),
        "{err}"
    );
    assert!(!err.contains("I/O error from writing"), "{err}");
    let meta = std::fs::metadata("/dev/full").expect("/dev/full");
    assert!(
        std::os::unix::fs::FileTypeExt::is_char_device(&meta.file_type()),
        "/dev/full was replaced"
    );
    // Refused at the start (exit 1) or reported at the end next to the E-stop (exit 4).
    assert!(matches!(out.status.code(), Some(1 | 4)), "{err}");
}

/// Issue 13: a full disk "stops in a controlled way, as configured": with
/// `--on-record-failure stop` the failed recording ends the run (a controlled stop, exit 1),
/// and the summary says why.
#[test]
fn a_failed_recording_stops_the_run_when_asked() {
    let _g = crate::resim::live_runs();
    let (out_dir, _) = run_on_a_full_disk("--on-record-failure stop --duration 8");
    let read = |n: &str| std::fs::read_to_string(out_dir.path().join(n)).unwrap_or_default();
    let (stdout, err) = (read("stdout"), read("stderr"));
    assert_eq!(read("rc").trim(), "1", "{stdout}{err}");
    assert!(
        err.contains("No space left on device (os error 28)")
            && err.contains("the run stops (--on-record-failure stop)"),
        "{err}"
    );
    assert!(
        stdout.starts_with("run stopped: the recording failed after "),
        "{stdout}"
    );
    let j = json(&out_dir.path().join("s.json"));
    assert_eq!(j["result"], "recording_failed", "{j}");
    assert_eq!(j["recording"]["complete"], false, "{j}");
    // It stopped at the failure (the first chunk, about 1 s in), not at --duration.
    let d = j["duration_s"].as_f64().expect("duration");
    assert!(d < 4.0, "ran {d} s");
    // The existing file at the path is untouched.
    assert_eq!(read("rec.mcap"), "an earlier recording");
}

/// The recording at `path`: complete (summary, footer, end record), readable to the end, and
/// the disable frames the controlled stop sent after the drives were enabled.
fn check_complete_recording(path: &Path) {
    let buf = std::fs::read(path).expect("the recording");
    let summary = mcap::Summary::read(&buf)
        .expect("readable summary")
        .expect("a summary section");
    assert!(
        summary
            .metadata_indexes
            .iter()
            .any(|m| m.name == "cangate.recorder"),
        "no end record"
    );
    let mut n = 0u64;
    let (mut enabled, mut disabled_after) = (false, false);
    for m in mcap::MessageStream::new(&buf).expect("stream") {
        let m = m.expect("every message readable, to the end magic");
        n += 1;
        if m.channel.topic == "/can/robot/DriveCtrl_J1" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).expect("json");
            match (v["tx"].as_bool(), v["Command_J1"].as_i64()) {
                (Some(true), Some(1)) => enabled = true,
                (Some(true), Some(2)) if enabled => disabled_after = true,
                _ => {}
            }
        }
    }
    let stats = summary.stats.expect("statistics");
    assert_eq!(n, stats.message_count);
    assert!(
        enabled && disabled_after,
        "enable {enabled}, disable after it {disabled_after}"
    );
}

/// Defects 14 and 26: SIGHUP (the terminal or the SSH session closed) stops the robot like
/// SIGTERM: disable frames, a closed and complete recording (in place of the older file),
/// the summary saying `run interrupted (SIGHUP)`, exit 5, and the JSON naming the signal.
#[test]
fn sighup_stops_the_robot_like_sigterm_and_closes_the_recording() {
    let _g = crate::resim::live_runs();
    let dir = tempfile::tempdir().expect("tempdir");
    let rec = dir.path().join("hup.mcap");
    std::fs::write(&rec, b"an earlier recording").expect("write");
    let s = dir.path().join("s.json");
    let mut cmd = run_cmd(&["--record"]);
    cmd.arg(&rec).arg("--summary-json").arg(&s);
    let live = Live::spawn(cmd);
    let started = live.wait_for(STARTED, Duration::from_secs(20));
    // Long enough for a first chunk to be closed.
    std::thread::sleep(Duration::from_millis(1200));
    live.signal("HUP");
    let (code, stdout, stderr) = live.finish(Duration::from_secs(30));
    assert_eq!(code, Some(5), "{stdout}{stderr}");
    assert!(started, "no start line: {stderr}");
    assert!(
        stdout.starts_with("run interrupted (SIGHUP) after "),
        "{stdout}"
    );
    assert!(stdout.contains("no stops"), "{stdout}");
    assert!(
        stdout.contains(&format!("recorded into {}", rec.display())),
        "{stdout}"
    );
    let j = json(&s);
    assert_eq!(j["result"], "interrupted", "{j}");
    assert_eq!(j["signal"], "SIGHUP", "{j}");
    assert_eq!(j["recording"]["complete"], true, "{j}");
    check_complete_recording(&rec);
    assert_eq!(
        others(dir.path(), &["hup.mcap", "s.json"]),
        Vec::<String>::new()
    );
}

/// Defect 26 for the other signals: SIGTERM, SIGINT and SIGQUIT each end the run as
/// interrupted, exit 5, and name themselves.
#[test]
fn sigterm_sigint_and_sigquit_say_interrupted_with_exit_5() {
    let _g = crate::resim::live_runs();
    let dir = tempfile::tempdir().expect("tempdir");
    for sig in ["TERM", "INT", "QUIT"] {
        let s = dir.path().join(format!("{sig}.json"));
        let mut cmd = run_cmd(&["--no-record", "--summary-json"]);
        cmd.arg(&s);
        let live = Live::spawn(cmd);
        let started = live.wait_for(STARTED, Duration::from_secs(20));
        live.signal(sig);
        let (code, stdout, stderr) = live.finish(Duration::from_secs(30));
        assert_eq!(code, Some(5), "SIG{sig}: {stdout}{stderr}");
        assert!(started, "no start line: {stderr}");
        assert!(
            stdout.starts_with(&format!("run interrupted (SIG{sig}) after ")),
            "{stdout}"
        );
        let j = json(&s);
        assert_eq!(j["result"], "interrupted", "{j}");
        assert_eq!(j["signal"], format!("SIG{sig}"), "{j}");
    }
}

/// Defect 23: with `--wait-reset`, a line that is not UTF-8 on stdin does not end the reset
/// key: a later `r` still resets the E-stop (released at 1.5 s), and the run completes.
#[test]
fn a_line_that_is_not_utf8_does_not_kill_the_reset_key() {
    let _g = crate::resim::live_runs();
    let mut cmd = run_cmd(&[
        "--no-record",
        "--wait-reset",
        "--fault",
        "estop@1+0.5",
        "--duration",
        "8",
    ]);
    cmd.stdin(Stdio::piped());
    let mut live = Live::spawn(cmd);
    let mut stdin = live
        .child
        .as_mut()
        .and_then(|c| c.stdin.take())
        .expect("stdin");
    let started = live.wait_for(STARTED, Duration::from_secs(20));
    let _ = stdin.write_all(b"\xff\n");
    // An `r` every half second until one is accepted (before the release they are refused).
    let t = Instant::now();
    while !live.stderr().contains("reset accepted") && t.elapsed() < Duration::from_secs(6) {
        let _ = stdin.write_all(b"r\n");
        let _ = stdin.flush();
        std::thread::sleep(Duration::from_millis(500));
    }
    drop(stdin);
    let (code, stdout, stderr) = live.finish(Duration::from_secs(30));
    assert!(stderr.contains("reset accepted"), "{stderr}");
    assert!(started, "no start line: {stderr}");
    // Reset: the E-stop no longer ends the run.
    assert_ne!(code, Some(4), "{stdout}{stderr}");
}

/// "The startup cause is missing": a run stopped before the drives were enabled says why.
#[test]
fn a_run_shorter_than_its_start_names_the_startup_cause() {
    let _g = crate::resim::live_runs();
    let dir = tempfile::tempdir().expect("tempdir");
    let s = dir.path().join("s.json");
    let out = run_cmd(&["--no-record", "--duration", "0.2", "--summary-json"])
        .arg(&s)
        .output()
        .expect("run");
    let stdout = text(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}{}", text(&out.stderr));
    assert!(stdout.starts_with("run not started after "), "{stdout}");
    assert!(
        stdout.contains("  the drives were not enabled yet: "),
        "{stdout}"
    );
    let j = json(&s);
    assert_eq!(j["result"], "not_started", "{j}");
    assert!(
        j["not_started"].as_str().is_some_and(|w| !w.is_empty()),
        "{j}"
    );
    // A summary onto a device (`/dev/stdout`) is written there, not renamed over it.
    let out = run_cmd(&[
        "--no-record",
        "--duration",
        "0.2",
        "--summary-json",
        "/dev/stdout",
    ])
    .output()
    .expect("run");
    let stdout = text(&out.stdout);
    assert!(stdout.contains("\"result\": \"not_started\""), "{stdout}");
    let link = std::fs::symlink_metadata("/dev/stdout").expect("/dev/stdout");
    assert!(
        !link.file_type().is_file(),
        "/dev/stdout was replaced by a file"
    );
}

/// Defect 20: a full stdout is a runtime failure (exit 1, naming ENOSPC) and a closed one is
/// not a failure (exit 0), for decode, encode and model; neither is bad usage (2).
#[test]
fn decode_encode_and_model_write_errors_are_not_bad_usage() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let cmds: [(&str, Vec<String>); 3] = [
        (
            "decode",
            vec![
                "decode".into(),
                "--dbc".into(),
                robot_dbc().display().to_string(),
                root.join("dbc/robot-sample.log").display().to_string(),
            ],
        ),
        (
            "encode",
            vec![
                "encode".into(),
                "--dbc".into(),
                robot_dbc().display().to_string(),
                "DriveCtrl_J1".into(),
                "Command_J1=0".into(),
                "CtrlCounter_J1=0".into(),
            ],
        ),
        (
            "model",
            vec![
                "model".into(),
                "--config".into(),
                root.join("config/gateway.toml").display().to_string(),
                "--q".into(),
                "0,0".into(),
            ],
        ),
    ];
    for (name, args) in &cmds {
        let ok = Command::new(CANGATE).args(args).output().expect("run");
        assert_eq!(ok.status.code(), Some(0), "{name}: {}", text(&ok.stderr));
        let full = Command::new(CANGATE)
            .args(args)
            .stdout(full_disk())
            .output()
            .expect("run");
        let err = text(&full.stderr);
        assert_eq!(full.status.code(), Some(1), "{name} > /dev/full: {err}");
        assert!(
            err.contains("writing the output: No space left on device (os error 28)"),
            "{name}: {err}"
        );
        let closed = Command::new(CANGATE)
            .args(args)
            .stdout(closed_pipe())
            .output()
            .expect("run");
        assert_eq!(
            closed.status.code(),
            Some(0),
            "{name} | true: {}",
            text(&closed.stderr)
        );
    }
    // model --json writes through serde_json: the same rule.
    let mut args = cmds[2].1.clone();
    args.push("--json".into());
    let closed = Command::new(CANGATE)
        .args(&args)
        .stdout(closed_pipe())
        .output()
        .expect("run");
    assert_eq!(closed.status.code(), Some(0), "{}", text(&closed.stderr));
}

/// Defect 19 (encode and record): a `--bus` name that is empty or holds a space is bad usage.
#[test]
fn bus_names_a_candump_line_cannot_carry_are_refused() {
    for bus in ["a b", "", " can0"] {
        let out = Command::new(CANGATE)
            .args(["encode", "--dbc"])
            .arg(robot_dbc())
            .args([
                "--bus",
                bus,
                "DriveCtrl_J1",
                "Command_J1=0",
                "CtrlCounter_J1=0",
            ])
            .output()
            .expect("encode");
        assert_eq!(out.status.code(), Some(2), "{bus:?}: {}", text(&out.stdout));
        assert!(out.stdout.is_empty());
        assert!(text(&out.stderr).contains("--bus"), "{}", text(&out.stderr));
        let dir = tempfile::tempdir().expect("tempdir");
        let out = Command::new(CANGATE)
            .args(["record", "--duration", "0.1", "--bus", bus, "-o"])
            .arg(dir.path().join("r.mcap"))
            .output()
            .expect("record");
        assert_eq!(out.status.code(), Some(2), "{bus:?}: {}", text(&out.stderr));
        assert_eq!(others(dir.path(), &[]), Vec::<String>::new());
    }
}

/// Defect 21: an interface that cannot be opened (none of that name, or no SocketCAN in the
/// kernel) is a runtime failure for `record`, exit 1 as for `run` and `sim`, and leaves no file.
#[test]
fn a_missing_can_interface_is_exit_1_for_record() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = Command::new(CANGATE)
        .args(["record", "--duration", "0.1", "--bus", "cgnone7", "-o"])
        .arg(dir.path().join("r.mcap"))
        .output()
        .expect("record");
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("cgnone7") || err.contains("no SocketCAN support"),
        "{err}"
    );
    assert_eq!(others(dir.path(), &[]), Vec::<String>::new());
}

/// Defect 21, replay's side: a missing interface is a runtime failure (exit 1), as for record,
/// sim and run.
#[test]
fn a_missing_can_interface_is_exit_1_for_replay() {
    let log = Path::new(env!("CARGO_MANIFEST_DIR")).join("dbc/robot-sample.log");
    let out = Command::new(CANGATE)
        .args(["replay", log.to_str().expect("utf8"), "--bus", "cgnone7"])
        .output()
        .expect("replay");
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("cgnone7") || err.contains("no SocketCAN support"),
        "{err}"
    );
}

/// Defect 6, decode's side: a device or a directory as the log is refused at once (exit 1,
/// named); stdin and a FIFO are still read.
#[test]
fn decode_refuses_a_device_or_a_directory_but_reads_a_fifo() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (log, what) in [
        (PathBuf::from("/dev/zero"), "a character device"),
        (dir.path().to_path_buf(), "a directory"),
    ] {
        let child = Command::new(CANGATE)
            .args(["decode", "--dbc"])
            .arg(robot_dbc())
            .arg(&log)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("decode");
        let out = wait_bounded(child, Duration::from_secs(20), "decode of a device");
        let err = text(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{err}");
        assert!(
            err.starts_with(&format!("{}: not a candump log ({what}", log.display())),
            "{err}"
        );
    }
    let line = "(1.000000) can0 011#0000\n";
    let fifo = dir.path().join("log.fifo");
    let st = Command::new("mkfifo").arg(&fifo).status().expect("mkfifo");
    assert!(st.success());
    let writer = {
        let fifo = fifo.clone();
        std::thread::spawn(move || std::fs::write(&fifo, line).expect("write the fifo"))
    };
    let child = Command::new(CANGATE)
        .args(["decode", "--dbc"])
        .arg(robot_dbc())
        .arg(&fifo)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("decode");
    let out = wait_bounded(child, Duration::from_secs(20), "decode of a FIFO");
    writer.join().expect("writer");
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    assert!(
        text(&out.stdout).contains("DriveCtrl_J1"),
        "{}",
        text(&out.stdout)
    );
}
