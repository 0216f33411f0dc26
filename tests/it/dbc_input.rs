//! The DBC loader on the red-team report's bad input (issue 13): files that are not regular
//! or too large, non-finite and zero factors, inverted ranges, quadratic overlap reports,
//! can-dbc's value errors without a position, huge tokens, a byte-order mark, and a missing
//! file's cause printed once.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use cangate::dbc::{Database, DbcError, LoadOptions};
use cangate::files::{DBC_MAX, ReadError};

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");
const HEAD: &str = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: A B\n\n";

fn robot_dbc() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("dbc/robot.dbc"))
        .expect("robot.dbc")
}

fn strict(text: &str) -> Result<Database, DbcError> {
    Database::parse(text, "bad.dbc", &LoadOptions::default())
}

fn lenient(text: &str) -> Database {
    Database::parse(text, "bad.dbc", &LoadOptions { lenient: true }).expect("lenient loads")
}

/// robot.dbc with `from` replaced by `to` (which must occur exactly once), as `sed` would.
fn robot_with(from: &str, to: &str) -> String {
    let text = robot_dbc();
    assert_eq!(text.matches(from).count(), 1, "{from}");
    text.replace(from, to)
}

/// `FILE:LINE:COL` of signal `name`'s `SG_` line in `text`, as the loader reports it.
fn signal_at(text: &str, name: &str) -> String {
    let needle = format!("SG_ {name} ");
    let (n, line) = text
        .lines()
        .enumerate()
        .find(|(_, l)| l.contains(&needle))
        .expect("signal line");
    let col = line.find(&needle).expect("on the line") + 4 + 1;
    format!("robot.dbc:{}:{col}", n + 1)
}

fn robot_error(text: &str) -> String {
    Database::parse(text, "robot.dbc", &LoadOptions::default())
        .expect_err("refused")
        .to_string()
}

fn tmp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cangate-dbc-input-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    dir
}

#[test]
fn dbc_files_that_are_not_regular_or_too_large_are_refused_before_reading() {
    let t = Instant::now();
    let err = Database::load(&["/dev/zero"], &LoadOptions::default()).expect_err("device");
    assert!(
        matches!(err, DbcError::Read(ReadError::NotRegular { .. })),
        "{err}"
    );
    assert_eq!(
        err.to_string(),
        "/dev/zero: not a regular file (a character device)"
    );
    let dir = tmp_dir("big");
    let big = dir.join("big.dbc");
    let f = std::fs::File::create(&big).expect("create");
    f.set_len(DBC_MAX + 1).expect("sparse file");
    let err = Database::load(&[&big], &LoadOptions::default()).expect_err("too large");
    assert!(
        err.to_string().ends_with(&format!(
            "{} bytes is more than the {DBC_MAX} bytes a DBC file may have",
            DBC_MAX + 1
        )),
        "{err}"
    );
    assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_missing_dbc_names_its_cause_once() {
    let dir = tmp_dir("missing");
    let log = dir.join("one.log");
    std::fs::write(&log, "(1.000000) can0 100#0102030405060708\n").expect("log");
    let dbc = dir.join("nope.dbc");
    let out = Command::new(CANGATE)
        .arg("decode")
        .arg("--dbc")
        .arg(&dbc)
        .arg(&log)
        .output()
        .expect("runs");
    let err = String::from_utf8_lossy(&out.stderr);
    let cause = std::io::Error::from(std::io::ErrorKind::NotFound).to_string();
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(
        err,
        format!(
            "error: {}: No such file or directory (os error 2)\n",
            dbc.display()
        ),
        "(io: {cause})"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn non_finite_and_zero_factors_and_offsets_are_refused_with_their_line() {
    let pos = " SG_ Pos_J1 : 23|16@0+ (0.00038147554741741054,-12.5)";
    let cmd = " SG_ PosCmd_J1 : 7|16@0+ (0.00038147554741741054,-12.5)";
    let vel = " SG_ Vel_J1 : 39|12@0+ (0.014652014652014652,-30)";
    let cases = [
        (
            pos,
            " SG_ Pos_J1 : 23|16@0+ (1e309,-12.5)",
            "Pos_J1",
            "DriveStatus_J1",
            "factor must be finite and non-zero, not inf",
        ),
        (
            pos,
            " SG_ Pos_J1 : 23|16@0+ (-1e309,-12.5)",
            "Pos_J1",
            "DriveStatus_J1",
            "factor must be finite and non-zero, not -inf",
        ),
        (
            pos,
            " SG_ Pos_J1 : 23|16@0+ (0,-12.5)",
            "Pos_J1",
            "DriveStatus_J1",
            "factor must be finite and non-zero, not 0",
        ),
        (
            cmd,
            " SG_ PosCmd_J1 : 7|16@0+ (1e309,-12.5)",
            "PosCmd_J1",
            "DriveCmd_J1",
            "factor must be finite and non-zero, not inf",
        ),
        (
            cmd,
            " SG_ PosCmd_J1 : 7|16@0+ (0,-12.5)",
            "PosCmd_J1",
            "DriveCmd_J1",
            "factor must be finite and non-zero, not 0",
        ),
        (
            vel,
            " SG_ Vel_J1 : 39|12@0+ (0.014652014652014652,1e309)",
            "Vel_J1",
            "DriveStatus_J1",
            "offset must be finite, not inf",
        ),
    ];
    for (from, to, signal, message, why) in cases {
        let text = robot_with(from, to);
        let msg = robot_error(&text);
        let want = format!(
            "{}: message {message}: signal {signal}: {why}",
            signal_at(&text, signal)
        );
        assert_eq!(msg, want);
        // Lenient: the signal is left out, with the same text as a warning.
        let db =
            Database::parse(&text, "robot.dbc", &LoadOptions { lenient: true }).expect("lenient");
        assert_eq!(db.warnings()[0].to_string(), want);
        let m = db.message_by_name(message).expect("message");
        assert!(m.signal(signal).is_none(), "{signal} kept");
    }
}

#[test]
fn ranges_must_be_finite_and_not_inverted() {
    let body =
        |range: &str| format!("{HEAD}BO_ 1 M: 8 A\n SG_ S : 0|8@1+ (0.1,0) {range} \"\" B\n");
    for (range, why) in [
        ("[100|0]", "minimum 100 is greater than maximum 0"),
        ("[-1e309|1]", "minimum must be finite, not -inf"),
        ("[0|1e309]", "maximum must be finite, not inf"),
    ] {
        let err = strict(&body(range)).expect_err(range).to_string();
        assert_eq!(err, format!("bad.dbc:10:6: message M: signal S: {why}"));
    }
    // cantools loads `[100|0]` and then refuses every value on encode; lenient loading keeps
    // the signal without a range, so decoding does not flag every value.
    let db = lenient(&body("[100|0]"));
    assert_eq!(db.warnings().len(), 1);
    let s = &db.messages()[0].signals()[0];
    assert_eq!((s.min, s.max), (None, None));
    let mut d = db.new_decoded();
    db.messages()[0]
        .decode(&[5, 0, 0, 0, 0, 0, 0, 0], &mut d)
        .expect("decodes");
    assert!(!d.get(0).expect("slot").out_of_range);
}

/// The report's ov6000.dbc: `n` 8-bit signals all at bit 0 of one message.
fn overlapping(n: usize) -> String {
    let mut text = String::from("VERSION \"\"\nNS_ :\nBS_:\nBU_: A B\nBO_ 256 Ov: 8 A\n");
    for k in 0..n {
        text.push_str(&format!(" SG_ O{k} : 0|8@1+ (1,0) [0|0] \"\" B\n"));
    }
    text
}

#[test]
fn overlaps_are_reported_once_per_signal_and_capped() {
    let text = overlapping(6000);
    let t = Instant::now();
    let err = Database::parse(&text, "ov6000.dbc", &LoadOptions::default()).expect_err("overlaps");
    let took = t.elapsed();
    let d: Vec<String> = err.diagnostics().iter().map(ToString::to_string).collect();
    assert_eq!(d.len(), 101, "{:?}", &d[..3]);
    assert_eq!(
        d[0],
        "ov6000.dbc:7:6: message Ov: signal O1 overlaps signal O0"
    );
    assert_eq!(
        d[1],
        "ov6000.dbc:8:6: message Ov: signal O2 overlaps 2 other signals: O0, O1"
    );
    assert_eq!(
        d[99],
        "ov6000.dbc:106:6: message Ov: signal O100 overlaps 100 other signals: O0, O1, O2, O3, O4, …"
    );
    // Signals O1 ..= O5999 each overlap: 100 listed, 5899 counted.
    assert_eq!(d[100], "ov6000.dbc: … and 5899 more problems");
    // The old check took 37 s and 7.6 GB for this in a release build; the linear part (the
    // parse) takes about a second in a debug build on a loaded machine.
    assert!(took < Duration::from_secs(20), "{took:?}");
    // Lenient: the same capped list as warnings, every signal kept.
    let db = Database::parse(&overlapping(1000), "ov.dbc", &LoadOptions { lenient: true })
        .expect("lenient");
    assert_eq!(db.warnings().len(), 101);
    assert_eq!(
        db.warnings()[100].to_string(),
        "ov.dbc: … and 899 more problems"
    );
    assert_eq!(db.messages()[0].signals().len(), 1000);
}

#[test]
fn overlaps_respect_multiplexing_and_span_payload_words() {
    // A multiplexor with two branches that share bits (fine); C, in both branches, overlaps
    // one signal of each; D crosses from the first 8 bytes into the next, E and F overlap it.
    let text = format!(
        "{HEAD}BO_ 1 M: 16 A\n SG_ S M : 0|8@1+ (1,0) [0|0] \"\" B\n SG_ A m0 : 8|8@1+ (1,0) [0|0] \"\" B\n SG_ B m1 : 8|16@1+ (1,0) [0|0] \"\" B\n SG_ C : 12|8@1+ (1,0) [0|0] \"\" B\n SG_ D m1 : 60|8@1+ (1,0) [0|0] \"\" B\n SG_ E : 64|8@1+ (1,0) [0|0] \"\" B\n SG_ F : 56|16@1+ (1,0) [0|0] \"\" B\n"
    );
    let err = strict(&text).expect_err("overlaps");
    let d: Vec<String> = err.diagnostics().iter().map(ToString::to_string).collect();
    assert_eq!(
        d,
        [
            "bad.dbc:13:6: message M: signal C overlaps 2 other signals: A, B",
            "bad.dbc:15:6: message M: signal E overlaps signal D",
            "bad.dbc:16:6: message M: signal F overlaps 2 other signals: D, E",
        ]
    );
}

#[test]
fn can_dbc_value_errors_have_line_and_column() {
    let sg = |s: &str| format!("{HEAD}BO_ 1 M: 8 A\n SG_ S : 0|8@1+ (1,-1) [-1|1] \"\" B\n{s}");
    let big = "18446744073709551616";
    let cases = [
        (
            sg(&format!(" SG_ T : {big}|8@1+ (1,0) [0|0] \"\" B\n")),
            11,
            10,
            format!("`{big}` is not an unsigned integer"),
        ),
        // `-1` also stands on line 10; the start bit on line 11 is the culprit.
        (
            sg(" SG_ T : -1|8@1+ (1,0) [0|0] \"\" B\n"),
            11,
            10,
            "`-1` is not an unsigned integer".to_string(),
        ),
        (
            sg(&format!(" SG_ T : 8|{big}@1+ (1,0) [0|0] \"\" B\n")),
            11,
            12,
            format!("`{big}` is not an unsigned integer"),
        ),
        (
            format!("{HEAD}BO_ 4294967296 M: 8 A\n"),
            9,
            5,
            "`4294967296` is not a message ID".to_string(),
        ),
        (
            sg(&format!(" SG_ T m{big} : 8|8@1+ (1,0) [0|0] \"\" B\n")),
            11,
            8,
            format!("`m{big}` is not a multiplex indicator"),
        ),
    ];
    for (text, line, col, words) in cases {
        let err = strict(&text).expect_err(&words);
        let s = err.to_string();
        assert!(
            s.starts_with(&format!("bad.dbc:{line}:{col}: ")),
            "want {line}:{col}: {s}"
        );
        assert!(s.contains(&words), "want '{words}': {s}");
        let d = &err.diagnostics()[0];
        assert_eq!((d.line, d.column), (Some(line), Some(col)), "{s}");
    }
}

#[test]
fn a_huge_bad_token_is_cut_in_the_message() {
    let token = "9".repeat(10 << 20);
    let text = format!("{HEAD}BO_ 1 M: 8 A\n SG_ S : {token}|8@1+ (1,0) [0|0] \"\" B\n");
    let s = strict(&text).expect_err("too large").to_string();
    assert!(s.len() < 200, "{} bytes", s.len());
    assert_eq!(
        s,
        format!(
            "bad.dbc:10:10: `{}… ({} bytes)` is not an unsigned integer of at most 64 bits",
            "9".repeat(40),
            10 << 20
        )
    );
}

#[test]
fn a_byte_order_mark_is_skipped_and_invisible_characters_are_named() {
    let body = "BO_ 1 M: 8 A\n SG_ S : 0|8@1+ (1,0) [0|0] \"\" B\n";
    let db = strict(&format!("\u{FEFF}{HEAD}{body}")).expect("a BOM is skipped");
    assert_eq!(db.messages().len(), 1);
    let dir = tmp_dir("bom");
    let p = dir.join("bom.dbc");
    std::fs::write(&p, format!("\u{FEFF}{HEAD}{body}")).expect("write");
    Database::load(&[&p], &LoadOptions::default()).expect("a BOM in a file is skipped");
    let _ = std::fs::remove_dir_all(&dir);
    // A zero-width space is a syntax error that shows where it is.
    let err = strict(&format!("{HEAD}BO_ 1 M:\u{200B} 8 A\n")).expect_err("syntax");
    let s = err.to_string();
    assert!(s.starts_with("bad.dbc:9:"), "{s}");
    assert!(s.contains("(in `BO_ 1 M:\\u{200B} 8 A`)"), "{s}");
}

#[test]
fn check_and_run_refuse_an_infinite_factor_instead_of_panicking() {
    // The report's #9: Pos_J1 at factor 1e309 passed `check`, and `run` panicked in the
    // simulated robot.
    let dir = tmp_dir("sim");
    let text = robot_with(
        " SG_ Pos_J1 : 23|16@0+ (0.00038147554741741054,-12.5)",
        " SG_ Pos_J1 : 23|16@0+ (1e309,-12.5)",
    );
    std::fs::write(dir.join("robot.dbc"), &text).expect("dbc");
    let cfg =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml"))
            .expect("config");
    assert!(cfg.contains("\"../dbc/robot.dbc\""));
    let toml = dir.join("gateway.toml");
    std::fs::write(&toml, cfg.replace("\"../dbc/robot.dbc\"", "\"robot.dbc\"")).expect("config");
    let want = format!(
        "{}: message DriveStatus_J1: signal Pos_J1: factor must be finite and non-zero, not inf",
        signal_at(&text, "Pos_J1").replacen(
            "robot.dbc",
            &dir.join("robot.dbc").display().to_string(),
            1
        )
    );
    for args in [
        &["check", "--config"][..],
        &["run", "--no-record", "--config"][..],
    ] {
        let out = Command::new(CANGATE)
            .args(args)
            .arg(&toml)
            .output()
            .expect("runs");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(err.contains(&want), "{args:?}: want {want}\n{err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
