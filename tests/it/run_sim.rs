//! `cangate run`'s live loop on the built-in simulated robot, in process: a config with two
//! in-process `sim` buses gets every stream of both, each on its own bus.

use std::path::Path;

use cangate::app::run::{RunOptions, StopRequest, run_gateway};
use cangate::config::load;

/// The shipped 6-joint example on its two buses, both set to the simulated robot.
#[test]
fn two_sim_buses_each_receive_their_own_streams_under_run() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/examples/arm6-fd.toml");
    let mut loaded = load(&path).expect("config");
    for b in &mut loaded.file.buses {
        b.interface = "sim".into();
    }
    let opts = RunOptions {
        duration_s: Some(1.5),
        // Sleep only: the test shares two cores with the other tests.
        spin_us: 0,
        ..RunOptions::default()
    };
    let config = cangate::config::validate(&loaded).expect("valid");
    let summary = run_gateway(&loaded, &config, &opts, StopRequest::default()).expect("run");
    let rx = |bus: &str| summary.frames.get(bus).map_or(0, |f| f.rx);
    // Joints 1-3 and the IMU are on arm_a, joints 4-6 and the tool's sensors on arm_b. (A
    // debug build's 6-joint simulator does not keep real time on a loaded machine, so only
    // some hundreds of frames each; when every in-process frame was counted on the first bus,
    // arm_b saw none and the run never started.)
    assert!(rx("arm_a") > 100, "{:?}", summary.frames);
    assert!(rx("arm_b") > 100, "{:?}", summary.frames);
    // Each bus carries its own share, not a copy of the other's.
    let (a, b) = (rx("arm_a") as f64, rx("arm_b") as f64);
    assert!(a / b > 0.3 && a / b < 3.0, "{:?}", summary.frames);
    assert_eq!(summary.device_faults, 0, "{summary:?}");
}

/// `cangate run | head -1`: a reader that goes away neither panics the run nor changes its
/// exit code, and the JSON summary is written all the same (it is written before the text).
#[test]
fn a_closed_stdout_keeps_the_exit_code_and_the_json_summary() {
    let dir = std::env::temp_dir().join(format!("cangate-it-pipe-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let json = dir.join("summary.json");
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    // 0.3 s is shorter than the healthy interval: the run ends not started (exit 1), which a
    // broken pipe must not turn into 0.
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_cangate"))
        .args([
            "run",
            "--no-record",
            "--duration",
            "0.3",
            "--spin-us",
            "0",
            "--config",
        ])
        .arg(&config)
        .arg("--summary-json")
        .arg(&json)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("run");
    // Close the reading end at once: every line of the summary meets a broken pipe.
    drop(child.stdout.take());
    let out = child.wait_with_output().expect("wait");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_ne!(out.status.code(), Some(101), "panicked: {stderr}");
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&json).expect("summary written")).expect("json");
    let expected = match s["result"].as_str().expect("result") {
        "completed" => 0,
        "not_started" => 1,
        "protective_stop" => 3,
        "emergency_stop" => 4,
        other => panic!("result {other}"),
    };
    assert_eq!(out.status.code(), Some(expected), "{s} {stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--fault` is for the built-in robot: on a real robot's config it is bad usage (exit 2),
/// found before any CAN interface is opened (there is no `vcan0` here); with `--sim` on the
/// same config it is the in-process robot's fault (the E-stop at 0.05 s, during the start-up:
/// the robot does not start, exit 1, and the E-stop is named).
#[test]
fn a_fault_on_real_buses_is_bad_usage_and_with_sim_it_is_the_robots() {
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/vcan.toml");
    let run = |extra: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_cangate"))
            .args(["run", "--no-record", "--spin-us", "0", "--duration", "0.2"])
            .args(["--fault", "estop@0.05", "--config"])
            .arg(&config)
            .args(extra)
            .output()
            .expect("run");
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (code, err) = run(&[]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("--fault is for the built-in simulated robot"),
        "{err}"
    );
    let (code, err) = run(&["--sim"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("estop"), "{err}");
}
