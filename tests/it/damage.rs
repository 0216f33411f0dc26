//! Damaged and hostile recordings, and outputs that must not destroy inputs (issue 13; the
//! red-team report's defects 1, 4, 5, 15, 16, 18, 19 and 22, and its unclear messages about
//! MCAP files). Each test makes its recording here (the lockstep harness, as the report's
//! `slowmove.toml` run, but on a simulated clock), damages it the way the report did, and runs
//! the real binary where the exit code matters.

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use cangate::record::logfile::{ReadReport, read_frames};

mod reference;

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");

/// What a run of the binary did.
struct Ran {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

fn cangate(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Ran {
    let out = Command::new(CANGATE)
        .args(args.iter().map(|a| a.as_ref()))
        .output()
        .expect("cangate runs");
    Ran {
        code: out.status.code(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

fn dir() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

/// A gateway recording (the default config, 4 s on the lockstep clock, several chunks), made
/// once for all the tests here.
fn recording() -> &'static [u8] {
    static REC: OnceLock<Vec<u8>> = OnceLock::new();
    REC.get_or_init(|| {
        let d = dir();
        let p = d.path().join("run.mcap");
        crate::resim::record_lockstep(&p, &["estop@3"], 4.0);
        std::fs::read(&p).expect("read")
    })
}

/// The top-level records of an MCAP file up to its footer: (opcode, start, end).
fn records(buf: &[u8]) -> Vec<(u8, usize, usize)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= buf.len() {
        let op = buf[pos];
        let len = u64::from_le_bytes(buf[pos + 1..pos + 9].try_into().expect("8 bytes"));
        let end = pos + 9 + len as usize;
        out.push((op, pos, end));
        if op == 0x02 {
            break;
        }
        pos = end;
    }
    out
}

/// (start, end) of every record with opcode `op`.
fn all(buf: &[u8], op: u8) -> Vec<(usize, usize)> {
    records(buf)
        .into_iter()
        .filter(|r| r.0 == op)
        .map(|r| (r.1, r.2))
        .collect()
}

const CHUNK: u8 = 0x06;
const ATTACHMENT: u8 = 0x09;

/// `buf` with one bit flipped at `at`.
fn flipped(buf: &[u8], at: usize) -> Vec<u8> {
    let mut b = buf.to_vec();
    b[at] ^= 0x10;
    b
}

/// The raw CAN frames (`/can/*/raw`) in each chunk of an intact file, by the summary's index.
fn frames_per_chunk(buf: &[u8]) -> Vec<usize> {
    let summary = mcap::Summary::read(buf).expect("summary").expect("indexed");
    let mut idx = summary.chunk_indexes.clone();
    idx.sort_by_key(|c| c.chunk_start_offset);
    idx.iter()
        .map(|c| {
            summary
                .stream_chunk(buf, c)
                .expect("chunk")
                .filter(|m| {
                    let m = m.as_ref().expect("message");
                    m.channel.topic.starts_with("/can/") && m.channel.topic.ends_with("/raw")
                })
                .count()
        })
        .collect()
}

fn read(path: &Path) -> (u64, ReadReport) {
    let mut n = 0;
    let report = read_frames(path, |_, _, _| {
        n += 1;
        Ok::<(), std::convert::Infallible>(())
    })
    .expect("reads");
    (n, report)
}

fn write(d: &tempfile::TempDir, name: &str, data: &[u8]) -> PathBuf {
    let p = d.path().join(name);
    std::fs::write(&p, data).expect("write");
    p
}

fn lines(path: &Path) -> usize {
    std::fs::read_to_string(path).expect("log").lines().count()
}

/// #1: `convert X X`, OUT a symlink to IN, and `resim -o IN` are refused (exit 2) and IN is
/// untouched; a failed convert leaves an existing OUT as it was.
#[test]
fn an_output_that_is_the_input_is_refused_and_nothing_is_truncated() {
    let d = dir();
    let rec = recording();
    let bin = write(&d, "run.bin", rec);
    let r = cangate(&[&"convert", &bin, &bin]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("same file"), "{}", r.stderr);
    assert_eq!(std::fs::read(&bin).expect("read"), rec);
    let orig = write(&d, "orig.mcap", rec);
    let link = d.path().join("link.log");
    std::os::unix::fs::symlink(&orig, &link).expect("symlink");
    let r = cangate(&[&"convert", &orig, &link]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert_eq!(std::fs::read(&orig).expect("read"), rec);
    // A candump log named .mcap, onto itself.
    let log = write(&d, "x.mcap", b"(1.000000) can0 100#01\n");
    assert_eq!(cangate(&[&"convert", &log, &log]).code, Some(2));
    assert_eq!(
        std::fs::read(&log).expect("read"),
        b"(1.000000) can0 100#01\n"
    );
    let r = cangate(&[&"resim", &orig, &"-o", &orig]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert_eq!(std::fs::read(&orig).expect("read"), rec);
    // A conversion that fails before its end leaves an existing OUT as it was, and no
    // temporary file beside it.
    let out = write(&d, "keep.log", b"old\n");
    let empty = write(&d, "empty.mcap", b"");
    assert_eq!(cangate(&[&"convert", &empty, &out]).code, Some(1));
    assert_eq!(std::fs::read(&out).expect("read"), b"old\n");
    let names: Vec<_> = std::fs::read_dir(d.path())
        .expect("dir")
        .map(|e| e.expect("entry").file_name())
        .collect();
    assert!(
        !names
            .iter()
            .any(|n| n.to_string_lossy().ends_with(".partial")),
        "{names:?}"
    );
}

/// Unclear messages: an empty, random or directory `x.mcap` says what is wrong with it, not
/// "both are Candump".
#[test]
fn a_bad_mcap_input_is_named_for_what_it_is() {
    let d = dir();
    let out = d.path().join("y.log");
    let empty = write(&d, "e.mcap", b"");
    let random = write(
        &d,
        "r.mcap",
        &[0x17, 0xF3, 0x00, 0x9C, 0x44, 0x21, 0x7E, 0x01, 0xAA],
    );
    let sub = d.path().join("d.mcap");
    std::fs::create_dir(&sub).expect("dir");
    for (input, code, says) in [
        (&empty, 1, "empty"),
        (&random, 2, "not an MCAP file"),
        (&sub, 2, "directory"),
    ] {
        let r = cangate(&[&"convert", input, &out]);
        assert_eq!(r.code, Some(code), "{}", r.stderr);
        assert!(r.stderr.contains(says), "{}", r.stderr);
        assert!(!r.stderr.contains("both are"), "{}", r.stderr);
        assert!(!out.exists());
    }
    // replay of an empty recording: damage (exit 1), not "replayed 0 frames".
    let r = cangate(&[&"replay", &empty, &"--bus", &"vcan0"]);
    assert_eq!(r.code, Some(1), "{}{}", r.stdout, r.stderr);
    assert!(r.stderr.contains("empty"), "{}", r.stderr);
    assert!(!r.stdout.contains("replayed"), "{}", r.stdout);
}

/// #5: a bit flipped in the first attachment loses nothing of the messages (it is skipped and
/// named), and resim says the config attachment is damaged rather than "not a run recording".
#[test]
fn a_flipped_bit_in_an_attachment_skips_only_the_attachment() {
    let d = dir();
    let rec = recording();
    let total: usize = frames_per_chunk(rec).iter().sum();
    let (start, end) = all(rec, ATTACHMENT)[0];
    let bad = write(&d, "flip_attachment.mcap", &flipped(rec, (start + end) / 2));
    let (n, report) = read(&bad);
    assert_eq!(n as usize, total, "{:?}", report.damage);
    assert!(
        report.damage[0].to_string().contains("gateway.toml"),
        "{:?}",
        report.damage
    );
    let log = d.path().join("x.log");
    let r = cangate(&[&"convert", &bad, &log]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert_eq!(lines(&log), total);
    let r = cangate(&[&"resim", &bad, &"-o", &d.path().join("o.mcap")]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(r.stderr.contains("config attachment"), "{}", r.stderr);
    assert!(r.stderr.contains("damaged"), "{}", r.stderr);
    assert!(!r.stderr.contains("cangate run"), "{}", r.stderr);
    // With the config given, it re-runs: identical, but the file was damaged (exit 1).
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    let r = cangate(&[
        &"resim",
        &bad,
        &"--config",
        &cfg,
        &"-o",
        &d.path().join("o.mcap"),
    ]);
    assert_eq!(r.code, Some(1), "{}{}", r.stdout, r.stderr);
    assert_eq!(r.stdout.matches("— identical").count(), 2, "{}", r.stdout);
    assert!(r.stdout.contains("damaged"), "{}", r.stdout);
}

/// #5: the first chunk holds every Schema and Channel record; when it is lost, the summary's
/// copies still name the channels of the chunks after it.
#[test]
fn a_lost_first_chunk_does_not_lose_the_chunks_after_it() {
    let d = dir();
    let rec = recording();
    let per_chunk = frames_per_chunk(rec);
    assert!(per_chunk.len() >= 3, "{per_chunk:?}");
    let total: usize = per_chunk.iter().sum();
    let (start, end) = all(rec, CHUNK)[0];
    // The report's case: one bit in the middle of the chunk.
    let (n, report) = read(&write(&d, "flip.mcap", &flipped(rec, (start + end) / 2)));
    assert!(
        n as usize >= total - per_chunk[0],
        "{n} of {total}: {:?}",
        report.damage
    );
    assert!(
        report
            .damage
            .iter()
            .any(|d| d.location.contains("chunk at byte")),
        "{:?}",
        report.damage
    );
    // The chunk surely lost: the zstd frame's magic overwritten, so it does not decompress.
    // (Its compressed data starts after the record header, the chunk's times, sizes, CRC,
    // the compression's name "zstd" and the data's length.)
    let mut lost = rec.to_vec();
    let data = start + 9 + 8 + 8 + 8 + 4 + (4 + 4) + 8;
    assert_eq!(
        &lost[data..data + 4],
        [0x28, 0xB5, 0x2F, 0xFD],
        "zstd frame magic"
    );
    lost[data..data + 4].fill(0);
    let bad = write(&d, "lost.mcap", &lost);
    let (n, report) = read(&bad);
    assert_eq!(n as usize, total - per_chunk[0], "{:?}", report.damage);
    let r = cangate(&[&"resim", &bad, &"-o", &d.path().join("o.mcap")]);
    assert_eq!(r.code, Some(1), "{}{}", r.stdout, r.stderr);
    assert!(r.stdout.contains("damage: chunk at byte"), "{}", r.stdout);
    assert!(!r.stderr.contains("cangate run"), "{}", r.stderr);
}

/// #5: a chunk whose length field is damaged is read at the length the summary's chunk index
/// gives, so neither it nor the chunks after it are lost.
#[test]
fn a_damaged_record_length_is_read_at_the_index_length() {
    let d = dir();
    let rec = recording();
    let total: usize = frames_per_chunk(rec).iter().sum();
    let second = all(rec, CHUNK)[1].0;
    for byte in [1, 4, 8] {
        let (n, report) = read(&write(&d, "len.mcap", &flipped(rec, second + byte)));
        assert_eq!(n as usize, total, "length byte {byte}: {:?}", report.damage);
        assert!(
            report.damage[0].what.contains("index"),
            "{:?}",
            report.damage
        );
    }
}

/// #15: `resim --check` fails on a recording that lost a chunk or was cut, and never prints
/// "identical" next to different counts.
#[test]
fn resim_check_fails_when_part_of_the_recording_was_lost() {
    let d = dir();
    let rec = recording();
    let chunks = all(rec, CHUNK);
    let (s, e) = *chunks.last().expect("chunks");
    let last = write(&d, "flip_last_chunk.mcap", &flipped(rec, (s + e) / 2));
    let cut = write(&d, "cut_at_chunk2.mcap", &rec[..chunks[1].0]);
    for bad in [&last, &cut] {
        let r = cangate(&[&"resim", &"--check", bad, &"-o", &d.path().join("o.mcap")]);
        assert_eq!(r.code, Some(1), "{}{}", r.stdout, r.stderr);
        assert!(r.stdout.contains("damaged"), "{}", r.stdout);
        for line in r.stdout.lines().filter(|l| l.contains("(recorded ")) {
            let nums: Vec<u64> = line
                .split(|c: char| !c.is_ascii_digit())
                .filter_map(|t| t.parse().ok())
                .collect();
            if line.ends_with("— identical") {
                assert_eq!(nums[0], nums[1], "{line}");
            }
        }
    }
}

/// #16 and the run killed before its journal's first chunk: a file cut at a record boundary,
/// a magic-only file and two recordings concatenated are damage (exit 1), and resim says a
/// cut run recording is damaged, not that it needs a recording made by `cangate run`.
#[test]
fn incomplete_and_concatenated_files_are_damage() {
    let d = dir();
    let rec = recording();
    let chunks = all(rec, CHUNK);
    let per_chunk = frames_per_chunk(rec);
    let log = d.path().join("x.log");
    let cut = write(&d, "cut.mcap", &rec[..chunks[1].0]);
    let r = cangate(&[&"convert", &cut, &log]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(
        r.stderr.contains("without its data end record"),
        "{}",
        r.stderr
    );
    assert_eq!(lines(&log), per_chunk[0]);
    let magic = write(&d, "m.mcap", &rec[..8]);
    assert_eq!(cangate(&[&"convert", &magic, &log]).code, Some(1));
    let two = write(&d, "c.mcap", &[rec, rec].concat());
    let r = cangate(&[&"convert", &two, &log]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(
        r.stderr.contains("another MCAP recording appended"),
        "{}",
        r.stderr
    );
    // replay reads the file before it opens any bus: the damage is said first.
    let r = cangate(&[&"replay", &cut, &"--bus", &"vcan0"]);
    assert!(
        r.stderr.contains("without its data end record"),
        "{}",
        r.stderr
    );
    // A run killed before its first chunk: header, metadata and attachments only.
    let early = write(&d, "early.mcap", &rec[..chunks[0].0]);
    let r = cangate(&[&"resim", &early, &"-o", &d.path().join("o.mcap")]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(r.stderr.contains("damaged"), "{}", r.stderr);
    assert!(
        !r.stderr.contains("needs a recording made by"),
        "{}",
        r.stderr
    );
    // An intact bus recording still gets that message (exit 2).
    let bus = d.path().join("bus.mcap");
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("dbc/robot-sample.log");
    assert_eq!(cangate(&[&"convert", &sample, &bus]).code, Some(0));
    let r = cangate(&[&"resim", &bus, &"-o", &d.path().join("o.mcap")]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("cangate run"), "{}", r.stderr);
}

/// #18: candump direction markers survive log → MCAP → log.
#[test]
fn direction_markers_survive_a_round_trip() {
    let d = dir();
    for text in [
        "(1765600000.000000) can0 101#80008000000008AA T\n",
        "(1765600000.000000) can0 101#80008000000008AA R\n(1765600000.000100) can0 011#01 T\n",
        "(1765600000.000000) can0 101#80008000000008AA\n",
    ] {
        let log = write(&d, "tx.log", text.as_bytes());
        let (mcap, back) = (d.path().join("tx.mcap"), d.path().join("back.log"));
        assert_eq!(cangate(&[&"convert", &log, &mcap]).code, Some(0));
        assert_eq!(cangate(&[&"convert", &mcap, &back]).code, Some(0));
        assert_eq!(std::fs::read_to_string(&back).expect("back"), text);
    }
}

/// An MCAP file with the given raw-frame topics, one frame each (a foreign writer's).
fn foreign(topics: &[&str]) -> Vec<u8> {
    let mut w = mcap::Writer::new(Cursor::new(Vec::new())).expect("writer");
    let s = w
        .add_schema("cangate.CanFrame", "jsonschema", b"{}")
        .expect("schema");
    for (i, t) in topics.iter().enumerate() {
        let c = w
            .add_channel(s, t, "json", &BTreeMap::new())
            .expect("channel");
        let header = mcap::records::MessageHeader {
            channel_id: c,
            sequence: 1,
            log_time: 1,
            publish_time: 1,
        };
        let frame = format!(
            r#"{{"t_ns":{},"id":256,"extended":false,"rtr":false,"fd":false,"brs":false,"esi":false,"err":false,"len":1,"data":"AQ=="}}"#,
            1_000_000_000 + i
        );
        w.write_to_known_channel(&header, frame.as_bytes())
            .expect("write");
    }
    w.finish().expect("finish");
    w.into_inner().into_inner()
}

/// #19: a topic whose bus name a candump line cannot hold is damage naming the topic; no line
/// cangate's own reader refuses is written.
#[test]
fn a_bus_name_a_log_cannot_hold_is_damage_naming_the_topic() {
    let d = dir();
    let m = write(
        &d,
        "f.mcap",
        &foreign(&["/can//raw", "/can/a b/raw", "/can/ok/raw"]),
    );
    let log = d.path().join("f.log");
    let r = cangate(&[&"convert", &m, &log]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(r.stderr.contains("\"/can//raw\""), "{}", r.stderr);
    assert!(r.stderr.contains("\"/can/a b/raw\""), "{}", r.stderr);
    assert_eq!(
        std::fs::read_to_string(&log).expect("log"),
        "(0000000001.000000) ok 100#01\n"
    );
    assert_eq!(
        cangate(&[&"convert", &log, &d.path().join("back.mcap")]).code,
        Some(0)
    );
}

/// Unclear messages: a line's number once in convert's warnings; `resim -o /dev/full` names
/// the full disk and its path once.
#[test]
fn messages_name_the_line_once_and_a_full_disk() {
    let d = dir();
    let log = write(&d, "u.log", b"\xff\n(1.000000) can0 123#00\n");
    let r = cangate(&[&"convert", &log, &d.path().join("u.mcap")]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(
        r.stderr.contains("line 1: the line is not valid UTF-8"),
        "{}",
        r.stderr
    );
    assert!(!r.stderr.contains("line 1: line 1"), "{}", r.stderr);
    if Path::new("/dev/full").exists() {
        let rec = write(&d, "run.mcap", recording());
        let r = cangate(&[&"resim", &rec, &"-o", &"/dev/full"]);
        assert_eq!(r.code, Some(1), "{}", r.stderr);
        assert!(r.stderr.contains("No space left on device"), "{}", r.stderr);
        assert_eq!(r.stderr.matches("/dev/full").count(), 1, "{}", r.stderr);
    }
}

/// #4: resim's attachments go into a fresh private directory, never through a path another
/// user prepared. The report's attack: the directory the old code used
/// (`$TMPDIR/cangate-resim-<pid>`), made beforehand with symlinks to a victim file, the pid
/// being the shell's that `exec`s resim.
#[test]
fn resim_never_writes_attachments_through_a_prepared_path() {
    let d = dir();
    let rec = write(&d, "run.mcap", recording());
    let tmpdir = d.path().join("tmp");
    std::fs::create_dir(&tmpdir).expect("dir");
    let victim = write(&d, "victim.txt", b"precious\n");
    let script = r#"p="$TMPDIR/cangate-resim-$$"; mkdir "$p" && ln -s "$1" "$p/gateway.toml" &&
        ln -s "$1" "$p/0-robot.dbc" && ln -s "$1" "$p/robot.dbc" && exec "$2" resim "$3" -o "$4""#;
    let out = Command::new("sh")
        .args(["-c", script, "sh"])
        .arg(&victim)
        .arg(CANGATE)
        .arg(&rec)
        .arg(d.path().join("o.mcap"))
        .env("TMPDIR", &tmpdir)
        .output()
        .expect("sh runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(stdout.matches("— identical").count(), 2, "{stdout}");
    assert_eq!(std::fs::read(&victim).expect("victim"), b"precious\n");
    // Only the planted directory is left: resim's own was private and is gone.
    assert_eq!(std::fs::read_dir(&tmpdir).expect("tmp").count(), 1);
    // The directory is mode 0700, its files new (not links).
    use std::os::unix::fs::PermissionsExt;
    let j = cangate::engine::resim::read_journal(recording(), "run.mcap").expect("journal");
    let a = cangate::engine::resim::attached_config(&j, "run.mcap").expect("config");
    let mode = std::fs::metadata(a.dir.path())
        .expect("dir")
        .permissions()
        .mode();
    assert_eq!(mode & 0o777, 0o700);
    assert!(a.loaded.path.starts_with(a.dir.path()));
    assert!(
        !std::fs::symlink_metadata(&a.loaded.path)
            .expect("config")
            .is_symlink()
    );
}
