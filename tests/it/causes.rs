//! Stop causes an operator can read and a program can branch on: a frozen encoder whose drive
//! reports motion is a plausibility stop naming the encoder and the joint, an invalid IMU value
//! is `out_of_range` naming the stream, in the summary's text and its typed JSON fields; an
//! unknown `--fault` kind is bad usage.

use std::path::{Path, PathBuf};
use std::process::Command;

use cangate::config::load;
use cangate::gateway::describe::{Described, Names, describe};
use cangate::harness::lockstep::Lockstep;

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");

fn config_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml")
}

/// The first stop of the default demo on the lockstep pair with `fault`, described.
fn first_stop(fault: &str) -> Described {
    let cfg = load(&config_path()).expect("config");
    let joints: Vec<String> = cfg.file.joints.iter().map(|j| j.name.clone()).collect();
    let buses: Vec<String> = cfg.file.buses.iter().map(|b| b.name.clone()).collect();
    let mut b = Lockstep::new(&cfg, 7, &[fault]).expect("lockstep");
    b.run(6.0);
    let stop = *b.gw().supervisor().stops().first().expect("a stop");
    let names = Names {
        dev: b.gw().devices(),
        joints: &joints,
        buses: &buses,
    };
    describe(&stop.cause, &names)
}

#[test]
fn a_frozen_encoder_is_a_plausibility_stop_naming_encoder_and_joint() {
    let d = first_stop("freeze:encoder2@3");
    assert!(
        d.text
            .starts_with("plausibility: elbow: encoder2 (Encoder_J2) unchanged at "),
        "{}",
        d.text
    );
    assert!(
        d.text.contains("while status2 (DriveStatus_J2) reports"),
        "{}",
        d.text
    );
    let f = &d.fields;
    assert_eq!(f.stream.as_deref(), Some("encoder2"));
    assert_eq!(f.message.as_deref(), Some("Encoder_J2"));
    assert_eq!(f.joint.as_deref(), Some("elbow"));
    assert_eq!(f.unit.as_deref(), Some("rad/s"));
    // The drive's speed, rounded to 1 mrad/s, above the limit of a still encoder.
    let v = f.value.expect("value");
    assert_eq!(v, (v * 1e3).round() / 1e3);
    assert!(v.abs() > f.limit.expect("limit"), "{f:?}");
}

#[test]
fn an_invalid_imu_value_is_out_of_range_naming_the_stream() {
    let d = first_stop("nan:imu@3");
    assert!(d.text.starts_with("out_of_range: imu (Imu"), "{}", d.text);
    let f = &d.fields;
    assert_eq!(f.stream.as_deref(), Some("imu"));
    assert!(
        matches!(f.message.as_deref(), Some("ImuAccel" | "ImuGyro")),
        "{f:?}"
    );
    assert!(f.signal.is_some(), "{f:?}");
    assert_eq!(f.joint, None);
    assert!(f.value.is_some() && f.limit.is_some(), "{f:?}");
}

/// Classes a loaded machine can cause by itself (late frames and ticks).
const TIMING: [&str; 4] = ["stale", "heartbeat", "never_received", "loop_overrun"];

/// `cangate run --no-record --fault FAULT@1 --summary-json F` on the built-in robot: the first
/// stop of the JSON summary. `None` when every try ended otherwise: a loaded machine (the
/// tests run in parallel, a debug build) can stop on late data, or for a velocity estimated
/// from bunched frames, before the fault (1 s after the start), or not start.
fn live_first_stop(fault: &str) -> Option<serde_json::Value> {
    let _g = crate::resim::live_runs();
    let dir = std::env::temp_dir().join(format!("cangate-it-causes-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let json = dir.join(format!("{}.json", fault.replace([':', '@'], "_")));
    for _ in 0..4 {
        let out = Command::new(CANGATE)
            .args(["run", "--no-record", "--spin-us", "0", "--config"])
            .arg(config_path())
            .args(["--fault", fault, "--summary-json"])
            .arg(&json)
            .output()
            .expect("run");
        let stderr = String::from_utf8_lossy(&out.stderr);
        match out.status.code() {
            Some(3) => {}
            Some(1) if stderr.contains("did not start") => continue,
            other => panic!(
                "{fault}: exit {other:?}: {}{stderr}",
                String::from_utf8_lossy(&out.stdout)
            ),
        }
        let s: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&json).expect("summary")).expect("json");
        let stop = s["stops"][0].clone();
        let class = stop["class"].as_str().unwrap_or("");
        // The simulated robot starts after the gateway: a stop before 1 s is not the fault's.
        let after_fault = stop["t_s"].as_f64().is_some_and(|t| t >= 1.0);
        if after_fault && !TIMING.contains(&class) {
            let _ = std::fs::remove_dir_all(&dir);
            return Some(stop);
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    eprintln!("{fault}: every live run stopped for another reason first; not checked");
    None
}

#[test]
fn a_live_run_names_its_causes_in_the_json_summary() {
    if let Some(s) = live_first_stop("freeze:encoder2@1") {
        assert_eq!(s["class"], "plausibility", "{s}");
        assert_eq!(s["stream"], "encoder2", "{s}");
        assert_eq!(s["message"], "Encoder_J2", "{s}");
        assert_eq!(s["joint"], "elbow", "{s}");
        assert_eq!(s["unit"], "rad/s", "{s}");
        assert!(s["value"].is_number() && s["limit"].is_number(), "{s}");
        let cause = s["cause"].as_str().expect("cause");
        assert!(
            cause.starts_with("plausibility: elbow: encoder2 (Encoder_J2)"),
            "{cause}"
        );
    }
    if let Some(s) = live_first_stop("nan:imu@1") {
        assert_eq!(s["class"], "out_of_range", "{s}");
        assert_eq!(s["stream"], "imu", "{s}");
        assert!(s["signal"].is_string(), "{s}");
        assert!(s["joint"].is_null(), "{s}");
        let cause = s["cause"].as_str().expect("cause");
        assert!(cause.starts_with("out_of_range: imu (Imu"), "{cause}");
    }
}

#[test]
fn an_unknown_fault_kind_is_bad_usage() {
    let out = Command::new(CANGATE)
        .args(["run", "--no-record", "--fault", "drive-fault@1", "--config"])
        .arg(config_path())
        .output()
        .expect("run");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(
            "unknown kind; one of drop, delay, freeze, nan, range, counter, crc, errors, \
             passive, busoff, drivefault, estop, human, contact"
        ),
        "{stderr}"
    );
    assert!(stderr.contains("did you mean drivefault?"), "{stderr}");
    // A target the robot does not have is bad usage too.
    let out = Command::new(CANGATE)
        .args([
            "run",
            "--no-record",
            "--fault",
            "drop:encoder3@1",
            "--config",
        ])
        .arg(config_path())
        .output()
        .expect("run");
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
