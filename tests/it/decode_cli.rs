//! `cangate decode` and `cangate encode` through their `run_to` functions.

use std::path::PathBuf;

use cangate::app::decode::{self, DecodeArgs};
use cangate::app::encode::{self, EncodeArgs};
use cangate::exit;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn tmp(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cangate-decode-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write");
    p
}

fn args(log: &std::path::Path, json: bool, choices: bool) -> DecodeArgs {
    DecodeArgs {
        dbc: vec![fixture("dbc/arm.dbc")],
        log: log.display().to_string(),
        json,
        choices,
        lenient: false,
    }
}

fn run(a: &DecodeArgs) -> (anyhow::Result<u8>, String, String) {
    let mut out = Vec::new();
    let mut err = Vec::new();
    let r = decode::run_to(a, &mut out, &mut err);
    (
        r,
        String::from_utf8(out).expect("utf8"),
        String::from_utf8(err).expect("utf8"),
    )
}

/// A log of every golden case, and the cases.
fn golden_log() -> (String, Vec<serde_json::Value>) {
    let text = std::fs::read_to_string(fixture("golden/arm.json")).expect("golden");
    let g: serde_json::Value = serde_json::from_str(&text).expect("json");
    let cases = g["cases"].as_array().expect("cases").clone();
    let mut log = String::new();
    for (i, c) in cases.iter().enumerate() {
        let id = c["id"].as_u64().expect("id");
        let ext = c["ext"].as_bool().expect("ext");
        let data = c["data"].as_str().expect("data");
        let idtxt = if ext {
            format!("{id:08X}")
        } else {
            format!("{id:03X}")
        };
        let sep = if data.len() > 16 { "##1" } else { "#" };
        log.push_str(&format!("(1700000000.{i:06}) can0 {idtxt}{sep}{data}\n"));
    }
    (log, cases)
}

#[test]
fn json_output_matches_cantools_values_line_for_line() {
    let (log, cases) = golden_log();
    let p = tmp("golden.log", &log);
    let (r, out, err) = run(&args(&p, true, false));
    assert_eq!(r.expect("runs"), exit::OK, "{err}");
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), cases.len());
    for (i, (line, c)) in lines.iter().zip(&cases).enumerate() {
        let v: serde_json::Value = serde_json::from_str(line).expect("valid JSON");
        assert_eq!(v["name"], c["message"], "{line}");
        assert_eq!(v["id"], c["id"]);
        assert_eq!(v["ext"], c["ext"]);
        assert_eq!(v["bus"], "can0");
        assert!(
            line.starts_with(&format!("{{\"t\":1700000000.{i:06},")),
            "{line}"
        );
        let got = v["signals"].as_object().expect("signals");
        let want = c["signals"].as_object().expect("signals");
        assert_eq!(got.len(), want.len(), "{line}");
        for (k, w) in want {
            let g = &got[k];
            let text = w[1].as_str().expect("text");
            if w[0] == "i" {
                assert_eq!(g.to_string(), text, "{k} in {line}");
            } else {
                let want_f: f64 = text.parse().expect("float");
                if want_f.is_finite() {
                    let got_f = g.as_f64().expect("a number");
                    assert!(
                        (got_f - want_f).abs() <= want_f.abs() * 1e-15,
                        "{k}: {got_f} vs {want_f}"
                    );
                    assert!(
                        !g.is_i64() && !g.is_u64(),
                        "float printed as int: {k} in {line}"
                    );
                } else {
                    assert!(g.is_null(), "{k} in {line}");
                }
            }
        }
    }
}

#[test]
fn choices_unknown_ids_error_frames_remote_and_wrong_lengths() {
    let log = "\
(1700000000.000001) can0 103#0F80
(0000000002.500000) vcan1 7FF#0011
(1700000000.000003) can0 20000040#0000000000000000
(1700000000.000004) can0 103#R
(1700000000.000005) can0 103#0F
";
    let p = tmp("misc.log", log);
    let (r, out, _) = run(&args(&p, true, true));
    assert_eq!(r.expect("runs"), exit::OK);
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(
        lines,
        [
            r#"{"t":1700000000.000001,"bus":"can0","id":259,"ext":false,"name":"Status","signals":{"State":"Fault","Error":0,"Signed":"Lowest"}}"#,
            r#"{"t":2.500000,"bus":"vcan1","id":2047,"ext":false,"name":null,"signals":{}}"#,
            r#"{"t":1700000000.000003,"bus":"can0","id":536870976,"ext":true,"name":null,"signals":{},"error":"bus-off"}"#,
            r#"{"t":1700000000.000004,"bus":"can0","id":259,"ext":false,"name":"Status","signals":{},"remote":true}"#,
            r#"{"t":1700000000.000005,"bus":"can0","id":259,"ext":false,"name":"Status","signals":{},"error":"frame has 1 bytes, but the DBC says 2"}"#,
        ]
    );
    for l in &lines {
        serde_json::from_str::<serde_json::Value>(l).expect("valid JSON");
    }
}

#[test]
fn text_output_is_like_cantools_single_line() {
    let log = "\
(1700000000.000001) can0 100#485A49E086E17897
(1700000000.000002) can0 123#00
(1700000000.000003) can0 103#0280
";
    let p = tmp("text.log", log);
    let (r, out, _) = run(&args(&p, false, true));
    assert_eq!(r.expect("runs"), exit::OK);
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(
        lines,
        [
            "(1700000000.000001) can0 100#485A49E086E17897 :: JointFeedback(Position: -43.564 rad, \
             Velocity: 26.664 rad/s, Mode: Off, Fault: 1, Temp: 72.5 degC, Count: 1, Torque: -3694 Nm)",
            "(1700000000.000002) can0 123#00 :: Unknown frame id 291 (0x123)",
            "(1700000000.000003) can0 103#0280 :: Status(State: Running, Error: 0, Signed: Lowest)",
        ]
    );
}

#[test]
fn a_malformed_log_line_names_the_log_and_line_and_keeps_earlier_output() {
    let p = tmp(
        "bad.log",
        "(1.0) can0 100#0011223344556677\n\n(2.0) can0 10#00\n",
    );
    let (r, out, err) = run(&args(&p, true, false));
    assert_eq!(r.expect("no Err for log problems"), exit::RUNTIME);
    assert_eq!(out.lines().count(), 1);
    assert!(
        err.starts_with(&format!("{}:3: bad CAN ID '10'", p.display())),
        "{err}"
    );
    let (r, _, err) = run(&args(&PathBuf::from("/nonexistent/x.log"), true, false));
    assert_eq!(r.expect("no Err"), exit::RUNTIME);
    assert!(err.contains("/nonexistent/x.log"), "{err}");
}

#[test]
fn a_bad_dbc_is_an_error_naming_file_and_line() {
    let dbc = tmp(
        "bad.dbc",
        "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: A\n\nBO_ 1 M: 1 A\n SG_ X : 4|8@1+ (1,0) [0|0] \"\" A\n",
    );
    let log = tmp("empty.log", "");
    let mut a = args(&log, true, false);
    a.dbc = vec![dbc.clone()];
    let (r, _, _) = run(&a);
    let e = r.expect_err("bad DBC");
    assert!(
        e.to_string().starts_with(&format!("{}:10:", dbc.display())),
        "{e}"
    );
    a.lenient = true;
    let (r, _, err) = run(&a);
    assert_eq!(r.expect("lenient"), exit::OK);
    assert!(err.starts_with("warning: "), "{err}");
}

fn enc(message: &str, values: &[&str]) -> anyhow::Result<String> {
    let a = EncodeArgs {
        dbc: vec![fixture("dbc/arm.dbc")],
        message: message.to_string(),
        values: values.iter().map(ToString::to_string).collect(),
        bus: "vcan0".to_string(),
        lenient: false,
    };
    let mut out = Vec::new();
    let mut err = Vec::new();
    encode::run_to(&a, 1_700_000_000_123_456_789, &mut out, &mut err)?;
    Ok(String::from_utf8(out).expect("utf8"))
}

#[test]
fn encode_prints_one_candump_line() {
    assert_eq!(
        enc(
            "Command",
            &["Enable=1", "Target=-1.5", "Gain=300", "Cmd=Home"]
        )
        .expect("encodes"),
        "(1700000000.123456) vcan0 401#016AFF2C01030000\n"
    );
    assert_eq!(
        enc("0x202", &["Outer=1", "Inner=4", "I_B=0x123456"]).expect("by id"),
        "(1700000000.123456) vcan0 00000202#4112345600000000\n".replace("4112345600000000", &{
            // Outer=1 | Inner=4<<4, then I_B Motorola from bit 15 (byte 1 bit 0) over 24 bits.
            let mut d = [0u8; 8];
            d[0] = 0x41;
            let v: u32 = 0x123456;
            for (i, bit) in (0..24).rev().enumerate() {
                let pos = 15 + i; // big-endian linear position
                if v >> bit & 1 == 1 {
                    d[pos / 8] |= 0x80 >> (pos % 8);
                }
            }
            d.iter().map(|b| format!("{b:02X}")).collect::<String>()
        })
    );
    let fd = enc(
        "FdFrame",
        &[
            "F_First=1",
            "F_Mid=2",
            "F_Moto=3",
            "F_Last=-1",
            "F_Double=0.5",
            "F_Wide=-2",
        ],
    )
    .expect("fd");
    assert!(fd.starts_with("(1700000000.123456) vcan0 400##5"), "{fd}");
    let e = enc("Command", &["Enable=1"]).expect_err("missing");
    assert_eq!(
        e.to_string(),
        "message Command: missing signals: Target, Gain, Cmd"
    );
    let e = enc("Command", &["Enable=1", "Target=500", "Gain=1", "Cmd=0"]).expect_err("range");
    assert!(e.to_string().contains("Target"), "{e}");
    let e = enc("Nope", &[]).expect_err("no message");
    assert!(e.to_string().contains("Nope"), "{e}");
    let e = enc("Command", &["Enable"]).expect_err("bad arg");
    assert!(e.to_string().contains("SIGNAL=VALUE"), "{e}");
}

#[test]
fn text_output_equals_cantools_decode_single_line() {
    let a = DecodeArgs {
        dbc: vec![fixture("dbc/bench.dbc")],
        log: fixture("golden/text.log").display().to_string(),
        json: false,
        choices: true,
        lenient: false,
    };
    let (r, out, err) = run(&a);
    assert_eq!(r.expect("runs"), exit::OK, "{err}");
    let want =
        std::fs::read_to_string(fixture("golden/text.cantools.txt")).expect("cantools output");
    assert_eq!(out.lines().count(), 400);
    for (i, (ours, theirs)) in out.lines().zip(want.lines()).enumerate() {
        assert_eq!(ours, theirs, "line {}", i + 1);
    }
}

/// The bytes of `cangate decode` and `cangate decode --json` on the golden log, pinned: the
/// fixtures are the output of the binary before issue 18's speed-up (a value cache, ryu for
/// floats, the reader's fast paths), which must not change a byte.
#[test]
fn text_and_json_output_bytes_are_pinned() {
    for (json, want) in [
        (false, "golden/text.cangate.txt"),
        (true, "golden/text.cangate.jsonl"),
    ] {
        let a = DecodeArgs {
            dbc: vec![fixture("dbc/bench.dbc")],
            log: fixture("golden/text.log").display().to_string(),
            json,
            choices: false,
            lenient: false,
        };
        let (r, out, err) = run(&a);
        assert_eq!(r.expect("runs"), exit::OK, "{err}");
        let want = std::fs::read_to_string(fixture(want)).expect("pinned output");
        assert_eq!(out.lines().count(), 400);
        for (i, (ours, pinned)) in out.lines().zip(want.lines()).enumerate() {
            assert_eq!(ours, pinned, "json {json}, line {}", i + 1);
        }
        assert_eq!(out, want, "json {json}: the whole output");
    }
}

/// A closed stdout (`cangate check | head -1`) is a normal end, not a panic.
#[test]
fn check_into_a_closed_pipe_ends_quietly() {
    let config = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_cangate"))
        .args(["check", "--config"])
        .arg(&config)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("check runs");
    // Close the read end before it writes.
    drop(child.stdout.take());
    let out = child.wait_with_output().expect("wait");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(out.status.code(), Some(0), "{stderr}");
}

/// A reader that hands out at most 100 bytes a call: `decode_log` then meets short reads
/// and decodes each piece on its own thread as it comes (no block reaches the size that is
/// split between two threads), which is the reference for the two-thread path.
struct Trickle<'a>(&'a [u8]);

impl std::io::Read for Trickle<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = buf.len().min(100).min(self.0.len());
        buf[..n].copy_from_slice(&self.0[..n]);
        self.0 = &self.0[n..];
        Ok(n)
    }
}

/// `decode_log` over bench.dbc: (exit code, stdout, stderr).
fn decode_bytes(input: impl std::io::BufRead, json: bool, choices: bool) -> (u8, Vec<u8>, String) {
    let db = cangate::dbc::Database::load(
        &[fixture("dbc/bench.dbc")],
        &cangate::dbc::LoadOptions::default(),
    )
    .expect("bench.dbc loads");
    let fmt = decode::DecodeFormat { json, choices };
    let mut out = Vec::new();
    let mut err = Vec::new();
    let code =
        decode::decode_log(&db, fmt, input, "bench.log", &mut out, &mut err).expect("decodes");
    (code, out, String::from_utf8(err).expect("utf8"))
}

/// The same, read 100 bytes at a time (the one-thread reference).
fn decode_trickled(log: &[u8], json: bool, choices: bool) -> (u8, Vec<u8>, String) {
    decode_bytes(
        std::io::BufReader::with_capacity(64, Trickle(log)),
        json,
        choices,
    )
}

/// `lines` lines of the golden log over and over, with blank lines, CRLF endings, direction
/// markers, remote, FD, error and unknown frames mixed in.
fn long_log(lines: usize) -> Vec<u8> {
    let golden = std::fs::read_to_string(fixture("golden/text.log")).expect("golden log");
    let golden: Vec<&str> = golden.lines().collect();
    let mut log = String::new();
    for i in 0..lines {
        let line = match i % 101 {
            13 => "(1700000000.000013) can0 100#R".to_string(),
            14 => "(1700000000.000014) can0 20000040#0000000000000000".to_string(),
            15 => "(1700000000.000015) can1 100##5063F2A1B0C0D0E0F".to_string(),
            16 => "   ".to_string(),
            17 => "(1700000000.000017) can0 123#00 R".to_string(),
            18 => format!("{}\r", golden[i % golden.len()]),
            19 => "(1700000000.000019) can0 101#0102".to_string(),
            _ => golden[i % golden.len()].to_string(),
        };
        log.push_str(&line);
        log.push('\n');
    }
    log.into_bytes()
}

#[test]
fn a_long_log_decodes_on_two_threads_as_in_one_pass() {
    let log = long_log(120_000);
    assert!(log.len() > 4 * decode::BLOCK, "several blocks");
    for (json, choices) in [(false, false), (true, false), (false, true), (true, true)] {
        let (code, out, err) = decode_bytes(&log[..], json, choices);
        assert_eq!(code, exit::OK, "{err}");
        assert_eq!(err, "");
        let blank = log
            .split(|&b| b == b'\n')
            .filter(|l| l.iter().all(u8::is_ascii_whitespace))
            .count()
            - 1; // after the last newline
        assert_eq!(out.iter().filter(|&&b| b == b'\n').count(), 120_000 - blank);
        let (rcode, reference, rerr) = decode_trickled(&log, json, choices);
        assert_eq!((rcode, rerr.as_str()), (exit::OK, ""));
        assert!(
            out == reference,
            "json {json} choices {choices}: output differs"
        );
    }
    // The end without a newline is a line too.
    let cut = &log[..log.len() - 1];
    let (code, out, _) = decode_bytes(cut, true, false);
    let (_, reference, _) = decode_trickled(cut, true, false);
    assert_eq!(code, exit::OK);
    assert!(out == reference);
}

#[test]
fn a_bad_line_deep_in_a_long_log_is_reported_at_its_number_after_the_lines_before_it() {
    let lines = 60_000;
    let good = long_log(lines);
    let starts: Vec<usize> = std::iter::once(0)
        .chain(
            good.iter()
                .enumerate()
                .filter(|(_, b)| **b == b'\n')
                .map(|(i, _)| i + 1),
        )
        .collect();
    let too_long = "A".repeat(5000);
    let bad_lines: [(&[u8], &str); 3] = [
        (
            b"garbage",
            "expected '(' and a timestamp at the start of the line",
        ),
        (b"(1.0) can0 1\xFF0#00", "the line is not valid UTF-8"),
        (too_long.as_bytes(), "line too long (more than 4096 bytes)"),
    ];
    // The first lines, lines in the first and second half of a block (blocks are 1 MiB,
    // about 23,000 lines), the last line.
    for at in [1, 2, 11_000, 17_500, 40_000, 60_000] {
        for json in [false, true] {
            // One pass over the lines before it, read 100 bytes at a time.
            let (_, before, _) = decode_trickled(&good[..starts[at - 1]], json, false);
            for (bad, why) in &bad_lines {
                let mut log = good[..starts[at - 1]].to_vec();
                log.extend_from_slice(bad);
                log.push(b'\n');
                log.extend_from_slice(&good[starts[at]..]);
                let (code, out, err) = decode_bytes(&log[..], json, false);
                assert_eq!(code, exit::RUNTIME);
                assert_eq!(err, format!("bench.log:{at}: {why}\n"));
                assert!(
                    out == before,
                    "line {at}, json {json}: the lines before it, and no more"
                );
            }
        }
    }
}

#[test]
fn a_line_longer_than_a_block_is_too_long_at_its_number() {
    let mut log = long_log(50_000);
    log.extend(std::iter::repeat_n(b'7', 3 * decode::BLOCK));
    log.extend_from_slice(b"\n(1700000000.000001) can0 100#0011223344556677\n");
    let (code, out, err) = decode_bytes(&log[..], false, false);
    assert_eq!(code, exit::RUNTIME);
    assert_eq!(
        err,
        "bench.log:50001: line too long (more than 4096 bytes)\n"
    );
    let (_, reference, rerr) = decode_trickled(&log, false, false);
    assert_eq!(rerr, err);
    assert!(out == reference);
}

#[test]
fn stdin_like_input_in_pieces_and_a_file_decode_alike() {
    let log = long_log(30_000);
    let p = tmp("long.log", std::str::from_utf8(&log).expect("ascii log"));
    let a = DecodeArgs {
        dbc: vec![fixture("dbc/bench.dbc")],
        log: p.display().to_string(),
        json: true,
        choices: false,
        lenient: false,
    };
    let (r, out, err) = run(&a);
    assert_eq!(r.expect("runs"), exit::OK, "{err}");
    let (_, reference, _) = decode_trickled(&log, true, false);
    assert!(out.as_bytes() == reference.as_slice());
}

/// A message met on several interfaces in turn: each line names its own (`cangate decode`
/// keeps what a message's line holds before its signals, per interface).
#[test]
fn a_message_on_several_interfaces_names_each_line_s_own() {
    let ifaces = ["can0", "vcan1", "can0", "can0", "x\"y", "vcan1"];
    let mut log = String::new();
    for (i, iface) in ifaces.iter().enumerate() {
        log.push_str(&format!(
            "(1700000000.{i:06}) {iface} 101#8B16976C\n(1700000000.{i:06}) {iface} 7FF#00\n"
        ));
    }
    let (code, out, err) = decode_bytes(log.as_bytes(), true, false);
    assert_eq!((code, err.as_str()), (exit::OK, ""));
    let out = String::from_utf8(out).expect("utf8");
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object a line"))
        .collect();
    assert_eq!(lines.len(), 2 * ifaces.len());
    for (pair, iface) in lines.chunks(2).zip(ifaces) {
        assert_eq!(pair[0]["bus"], *iface, "{pair:?}");
        assert_eq!(pair[0]["name"], "Small");
        assert_eq!(pair[0]["id"], 257);
        assert_eq!(pair[1]["bus"], *iface, "{pair:?}");
        assert_eq!(pair[1]["name"], serde_json::Value::Null);
    }
}
