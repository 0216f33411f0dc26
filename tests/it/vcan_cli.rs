//! The vcan tier, part two: the `cangate` binary on real SocketCAN, checked with can-utils.
//! (A submodule of `vcan`: it shares its helpers and its lock.)

use std::path::{Path, PathBuf};

use super::*;

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");

/// Runs `cangate ARGS`; a non-zero exit is a failure. Returns stdout and stderr.
fn cangate(args: &[&str]) -> (String, String) {
    let out = Command::new(CANGATE)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {CANGATE}: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        out.status.success(),
        "cangate {args:?} failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
    (stdout, stderr)
}

fn temp_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("cangate-vcan-{}-{name}", std::process::id()))
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 temp path")
}

/// Removes a file however the test ends.
struct TempFile(PathBuf);

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// A log of frames on vcan0 (classic, extended, remote) and vcan1 (FD), 2 ms apart.
fn mixed_log() -> (Vec<(&'static str, Frame)>, String) {
    let frames: Vec<(&str, Frame)> = vec![
        ("vcan0", data(sid(0x121), &[1, 2, 3])),
        ("vcan1", fd(sid(0x122), &[0x22; 24], true, false)),
        ("vcan0", data(eid(0x1234_5678), &[0xFF; 8])),
        ("vcan0", remote(sid(0x123), 2)),
        (
            "vcan1",
            fd(eid(0x0000_0124), &(0..64).collect::<Vec<u8>>(), false, true),
        ),
        ("vcan0", data(sid(0x125), &[])),
        ("vcan1", data(sid(0x126), &[6])),
        ("vcan0", data(sid(0x7FF), &[7, 7])),
    ];
    let mut w = Writer::new(Vec::new());
    let t0 = 1_700_000_000_000_000_000u64;
    for (i, (iface, f)) in frames.iter().enumerate() {
        let ev = BusEvent::Frame(f.with_timestamp(t0 + i as u64 * 2_000_000));
        w.write_event(iface, &ev).expect("write");
    }
    (frames, String::from_utf8(w.into_inner()).expect("utf-8"))
}

fn without_times(records: Vec<(String, Frame, Timestamp)>) -> Vec<(String, Frame)> {
    by_time(records)
        .into_iter()
        .map(|(i, f, _)| (i, f))
        .collect()
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_cli_replay_sends_exactly_the_log() {
    let _g = serial().await;
    let (frames, text) = mixed_log();
    let log = TempFile(temp_path("replay.log"));
    std::fs::write(&log.0, &text).expect("write the log");

    let cap = Candump::start(&["vcan0", "vcan1"]).await;
    let (stdout, _) = cangate(&["replay", path_str(&log.0)]);
    let seen = cap.finish().await;
    let want: Vec<(String, Frame)> = frames.iter().map(|(i, f)| (i.to_string(), *f)).collect();
    assert_eq!(
        without_times(read_log(&seen)),
        want,
        "our log:\n{text}\ncandump saw:\n{seen}"
    );
    assert!(
        stdout.contains(&format!("replayed {} frames", frames.len())),
        "{stdout}"
    );
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_cli_replay_map_and_filter_route_frames() {
    let _g = serial().await;
    let (frames, text) = mixed_log();
    let log = TempFile(temp_path("map.log"));
    std::fs::write(&log.0, &text).expect("write the log");

    // vcan0's frames go to vcan3 and vcan1's nowhere; the filter keeps IDs 0x120..0x12F
    // (standard only).
    let cap = Candump::start(&["vcan0", "vcan1", "vcan3"]).await;
    cangate(&[
        "replay",
        path_str(&log.0),
        "--map",
        "vcan0=vcan3",
        "--filter",
        "120:7F0",
        "--rate",
        "0",
    ]);
    let seen = cap.finish().await;
    let want: Vec<(String, Frame)> = frames
        .iter()
        .filter(|(i, f)| *i == "vcan0" && matches!(f.id(), CanId::Standard(0x120..=0x12F)))
        .map(|(_, f)| ("vcan3".to_string(), *f))
        .collect();
    assert_eq!(want.len(), 3, "the case tests something");
    assert_eq!(without_times(read_log(&seen)), want, "candump saw:\n{seen}");
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_cli_record_keeps_what_candump_sees() {
    let _g = serial().await;
    let mcap = TempFile(temp_path("record.mcap"));
    let back = TempFile(temp_path("record.log"));
    let cap = Candump::start(&["vcan0,#1FFFFFFF", "vcan1"]).await;
    let before = (raw_listeners("vcan0"), raw_listeners("vcan1"));
    let mut rec = Background::spawn(Command::new(CANGATE).args([
        "record",
        "--bus",
        "vcan0",
        "--bus",
        "vcan1",
        "-o",
        path_str(&mcap.0),
    ]));
    // `record` says nothing when it is listening; the kernel's receive lists do. It opens its
    // buses in order (vcan0 after a first try with FD, which MTU 16 refuses), so once vcan1
    // has its listener, vcan0 has its final one.
    wait_for_listener("vcan1", before.1, Duration::from_secs(30));
    wait_for_listener("vcan0", before.0, Duration::from_secs(1));
    assert!(rec.is_running(), "record exited early");

    let mut tx0 = open("vcan0", &opts());
    let mut tx1 = open("vcan1", &fd_opts());
    for f in [
        data(sid(0x131), &[1]),
        data(eid(0x0131_0000), &[2, 2]),
        remote(sid(0x132), 5),
    ] {
        tx0.send(&f).await.expect("send");
    }
    for f in [
        fd(sid(0x133), &[3; 12], true, false),
        fd(eid(0x0133_0000), &[4; 64], true, true),
        data(sid(0x134), &[]),
    ] {
        tx1.send(&f).await.expect("send");
    }
    // Error frames are recorded too.
    tx0.send_error_frame(&BusError::with_counters(130, 7))
        .expect("inject");
    tx0.send_error_frame(&BusError::bus_off()).expect("inject");
    run_tool("cangen", &["vcan0", "-n", "30", "-g", "1", "-e"]);
    run_tool("cangen", &["vcan1", "-n", "30", "-g", "1", "-m"]);
    let seen = cap.finish().await;

    // SIGTERM stops `record` cleanly (the MCAP file gets its summary and index).
    let (status, _, stderr) = rec.terminate(Duration::from_secs(20));
    assert!(status.success(), "record failed ({status}): {stderr}");

    cangate(&["convert", path_str(&mcap.0), path_str(&back.0)]);
    let recorded = std::fs::read_to_string(&back.0).expect("read the converted log");
    let marker = eid(MARKER_ID);
    let events = |text: &str| -> Vec<(String, BusEvent, u64)> {
        let mut v: Vec<(String, BusEvent, u64)> = read_events(text)
            .into_iter()
            .filter(|(_, ev, _)| !matches!(ev, BusEvent::Frame(f) if f.id() == marker))
            .map(|(i, ev, t)| (i, ev, t.as_ns() / 1000))
            .collect();
        v.sort_by_key(|(_, _, t)| *t);
        v
    };
    let ours = events(&recorded);
    let theirs = events(&seen);
    assert_eq!(theirs.len(), 68, "candump saw:\n{seen}");
    assert_eq!(
        theirs
            .iter()
            .filter(|(_, ev, _)| matches!(ev, BusEvent::Error(_)))
            .count(),
        2
    );
    // The same frames on the same buses, with the same kernel receive times (to the µs).
    assert_eq!(
        ours, theirs,
        "record → convert:\n{recorded}\ncandump:\n{seen}"
    );
}

// ---------------------------------------------------------------------------------------------
// decode / encode against can-utils
// ---------------------------------------------------------------------------------------------

/// A small DBC of our own: an Intel message with a value table, a Motorola extended one.
const TEST_DBC: &str = r#"VERSION ""

NS_ :

BS_:

BU_: GW DRV

BO_ 291 Status: 4 DRV
 SG_ Speed : 0|16@1+ (0.5,0) [0|32767.5] "rpm" GW
 SG_ Temp : 16|8@1- (1,0) [-128|127] "degC" GW
 SG_ Mode : 24|4@1+ (1,0) [0|15] "" GW

BO_ 2147484672 Wrench: 8 DRV
 SG_ Fx : 7|16@0- (0.5,0) [-16384|16383.5] "N" GW
 SG_ Fy : 23|16@0- (0.5,0) [-16384|16383.5] "N" GW

VAL_ 291 Mode 0 "Idle" 1 "Run" 2 "Fault" ;
"#;

fn test_dbc() -> TempFile {
    let f = TempFile(temp_path("test.dbc"));
    std::fs::write(&f.0, TEST_DBC).expect("write the DBC");
    f
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_cli_encode_line_replayed_by_canplayer_is_seen_by_candump() {
    let _g = serial().await;
    let dbc = test_dbc();
    let dbc_path = path_str(&dbc.0).to_string();
    let cases: [(&[&str], Frame); 3] = [
        (
            &["Status", "Speed=617.5", "Temp=-5", "Mode=2"],
            data(sid(0x123), &[0xD3, 0x04, 0xFB, 0x02]),
        ),
        (
            &["Status", "Speed=0", "Temp=127", "Mode=Run"],
            data(sid(0x123), &[0x00, 0x00, 0x7F, 0x01]),
        ),
        (
            &["Wrench", "Fx=-1.5", "Fy=100"],
            data(eid(0x400), &[0xFF, 0xFD, 0x00, 0xC8, 0, 0, 0, 0]),
        ),
    ];
    let mut lines = String::new();
    for (args, want) in &cases {
        let mut a = vec!["encode", "--dbc", &dbc_path, "--bus", "vcan0"];
        a.extend_from_slice(args);
        let (stdout, _) = cangate(&a);
        assert_eq!(stdout.lines().count(), 1, "one candump line: {stdout}");
        let got = read_log(&stdout);
        assert_eq!(got.len(), 1, "{stdout}");
        assert_eq!(
            (got[0].0.as_str(), got[0].1),
            ("vcan0", *want),
            "encode {args:?}"
        );
        lines.push_str(&stdout);
    }
    let log = TempFile(temp_path("encoded.log"));
    std::fs::write(&log.0, &lines).expect("write");
    let cap = Candump::start(&["vcan0"]).await;
    // -t: the lines carry the time of encoding; send them at once.
    run_tool("canplayer", &["-t", "-I", path_str(&log.0)]);
    let seen = cap.finish().await;
    let want: Vec<(String, Frame)> = cases
        .iter()
        .map(|(_, f)| ("vcan0".to_string(), *f))
        .collect();
    assert_eq!(without_times(read_log(&seen)), want, "candump saw:\n{seen}");
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_cli_decode_json_of_a_candump_log() {
    let _g = serial().await;
    let dbc = test_dbc();
    let cap = Candump::start(&["vcan0"]).await;
    for frame in ["123#D304FB02", "00000400#FFFD00C800000000", "7AB#0102"] {
        run_tool("cansend", &["vcan0", frame]);
    }
    let seen = cap.finish().await;
    let log = TempFile(temp_path("decode.log"));
    std::fs::write(&log.0, &seen).expect("write");
    let times: Vec<f64> = read_log(&seen)
        .iter()
        .map(|(_, _, t)| t.as_secs_f64())
        .collect();
    assert_eq!(times.len(), 3, "{seen}");

    for choices in [false, true] {
        let mut args = vec!["decode", "--dbc", path_str(&dbc.0), "--json"];
        if choices {
            args.push("--choices");
        }
        args.push(path_str(&log.0));
        let (stdout, _) = cangate(&args);
        let objs: Vec<serde_json::Value> = stdout
            .lines()
            .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
            .collect();
        assert_eq!(objs.len(), 3, "one object per frame:\n{stdout}");
        let mode = if choices {
            serde_json::json!("Fault")
        } else {
            serde_json::json!(2)
        };
        let want = [
            serde_json::json!({"bus": "vcan0", "id": 0x123, "ext": false, "name": "Status",
                "signals": {"Speed": 617.5, "Temp": -5, "Mode": mode}}),
            serde_json::json!({"bus": "vcan0", "id": 0x400, "ext": true, "name": "Wrench",
                "signals": {"Fx": -1.5, "Fy": 100.0}}),
            serde_json::json!({"bus": "vcan0", "id": 0x7AB, "ext": false, "name": null,
                "signals": {}}),
        ];
        for ((obj, want), t) in objs.iter().zip(&want).zip(&times) {
            let got_t = obj["t"].as_f64().unwrap_or_else(|| panic!("no t in {obj}"));
            assert!((got_t - t).abs() < 1e-5, "t {got_t} vs candump's {t}");
            for key in ["bus", "id", "ext", "name"] {
                assert_eq!(obj[key], want[key], "{key} in {obj}");
            }
            let (got_s, want_s) = (&obj["signals"], &want["signals"]);
            let names: Vec<&String> = want_s.as_object().expect("object").keys().collect();
            assert_eq!(
                got_s.as_object().map(|o| o.len()),
                Some(names.len()),
                "signals of {obj}"
            );
            for n in names {
                match (got_s[n].as_f64(), want_s[n].as_f64()) {
                    (Some(g), Some(w)) => assert!((g - w).abs() < 1e-9, "{n}: {g} vs {w} in {obj}"),
                    _ => assert_eq!(got_s[n], want_s[n], "{n} in {obj}"),
                }
            }
        }
    }
}
