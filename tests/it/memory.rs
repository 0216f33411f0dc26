//! The red-team report's worst inputs for memory (issue 13, "Memory is bounded by the input's
//! meaning, not by its bytes"; report defects 6, 7 and 22), run through the real binary with
//! its address space limited (`ulimit -v` in `sh`, then `exec`) and a time bound.
//!
//! Each case must hold all of this:
//! - it ends by itself within its time bound, and not by a signal (an allocation that fails
//!   under the limit aborts the process: SIGABRT);
//! - its exit code is the README's for the case (1 for a damaged log or recording, 2 for a bad
//!   DBC or config, never 101);
//! - its error names the file (and the line, where the report says so), and does not say
//!   "out of memory" (a read that hit the limit and gave up still went to the limit);
//! - its peak resident memory (`VmHWM`, sampled while it runs) stayed under the limit.
//!
//! The commands run one at a time (they are large and timed).

use std::io::{Read, Write};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

const MIB: u64 = 1 << 20;

/// One command at a time: each one is allowed hundreds of MB and is timed.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// How a limited run ended.
struct Outcome {
    what: String,
    status: Option<ExitStatus>,
    elapsed: Duration,
    /// The peak resident set seen (`VmHWM`), KiB.
    peak_kib: u64,
    stderr: String,
    stderr_bytes: usize,
    stderr_lines: usize,
    limit_mib: u64,
}

impl Outcome {
    fn context(&self) -> String {
        let head: String = self.stderr.chars().take(2000).collect();
        format!(
            "{}: {:?} after {:.1} s, peak RSS {} MiB (limit {} MiB), stderr {} bytes in {} lines:\n{head}",
            self.what,
            self.status,
            self.elapsed.as_secs_f64(),
            self.peak_kib / 1024,
            self.limit_mib,
            self.stderr_bytes,
            self.stderr_lines,
        )
    }

    /// Everything a case must hold: see the module's documentation.
    fn assert_contained(&self, codes: &[i32], names: &[&str]) {
        let ctx = self.context();
        let status = self
            .status
            .unwrap_or_else(|| panic!("still running at its time bound, killed: {ctx}"));
        assert_eq!(status.signal(), None, "killed by a signal: {ctx}");
        let code = status.code().unwrap_or(-1);
        assert_ne!(code, 101, "panicked: {ctx}");
        assert!(!self.stderr.contains("panicked"), "panicked: {ctx}");
        assert!(
            codes.contains(&code),
            "exit {code}, expected one of {codes:?}: {ctx}"
        );
        for n in names {
            assert!(
                self.stderr.contains(n),
                "the error does not name {n:?}: {ctx}"
            );
        }
        let lower = self.stderr.to_lowercase();
        assert!(
            !lower.contains("out of memory") && !lower.contains("memory allocation"),
            "ran into the memory limit: {ctx}"
        );
        assert!(
            self.peak_kib < self.limit_mib * 1024,
            "resident memory reached the limit: {ctx}"
        );
    }
}

/// The peak resident set of a running process, KiB (0 once it is gone).
fn vm_hwm_kib(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmHWM:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        })
        .unwrap_or(0)
}

/// Runs `cangate args` from the repository root with its address space limited to
/// `limit_mib`, stdin fed `stdin_zeros` zero bytes (then closed) or empty, stdout discarded,
/// and killed at `timeout`.
fn run_limited(
    what: &str,
    args: &[&str],
    limit_mib: u64,
    timeout: Duration,
    stdin_zeros: u64,
) -> Outcome {
    let _one = ONE_AT_A_TIME
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    let start = Instant::now();
    let mut child = Command::new("sh")
        .arg("-c")
        .arg(r#"ulimit -v "$1" || exit 99; shift; exec "$@""#)
        .arg("sh")
        .arg((limit_mib * 1024).to_string())
        .arg(env!("CARGO_BIN_EXE_cangate"))
        .args(args)
        .current_dir(root())
        // One malloc arena: each further arena reserves 64 MiB of address space it does not
        // use, which `ulimit -v` would count as memory.
        .env("MALLOC_ARENA_MAX", "1")
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start sh");
    let pid = child.id();
    let mut stdin = child.stdin.take().expect("stdin");
    let feeder = std::thread::spawn(move || {
        let block = vec![0u8; 1 << 16];
        let mut left = stdin_zeros;
        while left > 0 {
            let n = left.min(block.len() as u64) as usize;
            // The command may stop reading early: that is its right.
            if stdin.write_all(&block[..n]).is_err() {
                break;
            }
            left -= n as u64;
        }
    });
    let mut stderr_pipe = child.stderr.take().expect("stderr");
    let reader = std::thread::spawn(move || {
        let (mut kept, mut bytes, mut lines) = (Vec::new(), 0usize, 0usize);
        let mut buf = vec![0u8; 1 << 16];
        while let Ok(n) = stderr_pipe.read(&mut buf) {
            if n == 0 {
                break;
            }
            bytes += n;
            lines += buf[..n].iter().filter(|&&b| b == b'\n').count();
            if kept.len() < 1 << 20 {
                kept.extend_from_slice(&buf[..n]);
            }
        }
        (String::from_utf8_lossy(&kept).into_owned(), bytes, lines)
    });
    let mut peak_kib = 0;
    let status = loop {
        if let Some(st) = child.try_wait().expect("wait") {
            break Some(st);
        }
        peak_kib = peak_kib.max(vm_hwm_kib(pid));
        if start.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let elapsed = start.elapsed();
    let _ = feeder.join();
    let (stderr, stderr_bytes, stderr_lines) = reader.join().expect("stderr reader");
    Outcome {
        what: what.to_string(),
        status,
        elapsed,
        peak_kib,
        stderr,
        stderr_bytes,
        stderr_lines,
        limit_mib,
    }
}

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}

#[test]
fn decode_of_100_mb_without_a_newline_stays_under_256_mib() {
    let o = run_limited(
        "decode --dbc dbc/robot.dbc - < 100 MB of zeros",
        &["decode", "--dbc", "dbc/robot.dbc", "-"],
        256,
        Duration::from_secs(120),
        100_000_000,
    );
    o.assert_contained(&[1], &["<stdin>:1:", "too long"]);
    // A capped line is kilobytes: the process needs what it needs for an empty log (about
    // 15 MiB), not the 100 MB line (held twice, that is 200 MB).
    assert!(
        o.peak_kib < 64 * 1024,
        "the line was held in memory: {}",
        o.context()
    );
}

#[test]
fn decode_with_dev_zero_as_the_dbc_is_refused_under_256_mib() {
    let o = run_limited(
        "decode --dbc /dev/zero dbc/robot-sample.log",
        &["decode", "--dbc", "/dev/zero", "dbc/robot-sample.log"],
        256,
        Duration::from_secs(60),
        0,
    );
    o.assert_contained(&[2], &["/dev/zero"]);
}

#[test]
fn check_with_dev_zero_as_the_config_is_refused_under_256_mib() {
    let o = run_limited(
        "check --config /dev/zero",
        &["check", "--config", "/dev/zero"],
        256,
        Duration::from_secs(60),
        0,
    );
    o.assert_contained(&[2], &["/dev/zero"]);
}

#[test]
fn resim_of_dev_zero_is_refused_under_256_mib() {
    let dir = tmp();
    let out = dir.path().join("out.mcap");
    let o = run_limited(
        "resim /dev/zero",
        &["resim", "/dev/zero", "-o", path_str(&out)],
        256,
        Duration::from_secs(60),
        0,
    );
    o.assert_contained(&[1, 2], &["/dev/zero"]);
}

#[test]
fn convert_of_dev_zero_is_refused_under_256_mib() {
    let dir = tmp();
    let out = dir.path().join("out.mcap");
    let o = run_limited(
        "convert /dev/zero out.mcap",
        &["convert", "/dev/zero", path_str(&out)],
        256,
        Duration::from_secs(60),
        0,
    );
    o.assert_contained(&[1, 2], &["/dev/zero"]);
}

/// The report's 216 KB DBC: one 8-byte message with 6000 signals all on bits 0..8.
fn overlapping_dbc(signals: usize) -> String {
    let mut s = String::from("VERSION \"\"\nNS_ :\nBS_:\nBU_: A B\nBO_ 256 Ov: 8 A\n");
    for k in 0..signals {
        s.push_str(&format!(" SG_ O{k} : 0|8@1+ (1,0) [0|0] \"\" B\n"));
    }
    s
}

#[test]
fn a_dbc_with_6000_overlapping_signals_is_refused_under_512_mib_with_capped_diagnostics() {
    let dir = tmp();
    let dbc = dir.path().join("ov6000.dbc");
    std::fs::write(&dbc, overlapping_dbc(6000)).expect("write dbc");
    let log = dir.path().join("one.log");
    std::fs::write(&log, "(1.000000) can0 100#0102030405060708\n").expect("write log");
    let o = run_limited(
        "decode --dbc ov6000.dbc one.log",
        &["decode", "--dbc", path_str(&dbc), path_str(&log)],
        512,
        Duration::from_secs(60),
        0,
    );
    o.assert_contained(&[2], &[path_str(&dbc), "overlap"]);
    // Capped: the first ones and a count, not one line per pair (17,997,000 of them) nor per
    // signal.
    assert!(
        o.stderr_lines < 1000,
        "the diagnostics are not capped: {}",
        o.context()
    );
}

/// One MCAP record: opcode, u64 length, body.
fn record(op: u8, body: &[u8]) -> Vec<u8> {
    let mut r = vec![op];
    r.extend_from_slice(&(body.len() as u64).to_le_bytes());
    r.extend_from_slice(body);
    r
}

fn mcap_string(s: &str) -> Vec<u8> {
    let mut r = (s.len() as u32).to_le_bytes().to_vec();
    r.extend_from_slice(s.as_bytes());
    r
}

/// A zstd frame that decompresses to `prefix` and then `zeros` zero bytes: one raw block,
/// then run-length blocks of 128 KiB (4 bytes each).
fn zstd_then_zeros(prefix: &[u8], zeros: u64) -> Vec<u8> {
    const BLOCK: u64 = 128 * 1024;
    let total = prefix.len() as u64 + zeros;
    // Magic; frame header: 8-byte content size, a window descriptor (2^17 bytes), no checksum.
    let mut z = vec![0x28, 0xB5, 0x2F, 0xFD, 0xC0, 0x38];
    z.extend_from_slice(&total.to_le_bytes());
    let header = |size: u64, kind: u32, last: bool| -> [u8; 3] {
        let h = ((size as u32) << 3) | (kind << 1) | u32::from(last);
        let b = h.to_le_bytes();
        [b[0], b[1], b[2]]
    };
    z.extend_from_slice(&header(prefix.len() as u64, 0, zeros == 0));
    z.extend_from_slice(prefix);
    let mut left = zeros;
    while left > 0 {
        let n = left.min(BLOCK);
        left -= n;
        z.extend_from_slice(&header(n, 1, left == 0));
        z.push(0);
    }
    z
}

/// A valid MCAP file of `chunks` zstd chunks, each holding one message of `message_len` zero
/// bytes on `/can/bomb/raw` (the first chunk also holds the channel): the report's zstd bomb
/// (defect 22) is 4 chunks of 500 MB in 61 KB.
fn zstd_bomb(chunks: u32, message_len: u64) -> Vec<u8> {
    let mut f = b"\x89MCAP0\r\n".to_vec();
    let mut header = mcap_string("");
    header.extend(mcap_string("cangate memory test"));
    f.extend(record(0x01, &header));
    for c in 0..chunks {
        let mut inner = Vec::new();
        if c == 0 {
            let mut ch = 1u16.to_le_bytes().to_vec(); // channel id
            ch.extend_from_slice(&0u16.to_le_bytes()); // no schema
            ch.extend(mcap_string("/can/bomb/raw"));
            ch.extend(mcap_string("json"));
            ch.extend_from_slice(&0u32.to_le_bytes()); // no metadata
            inner.extend(record(0x04, &ch));
        }
        let t = u64::from(c) * 1_000_000_000;
        inner.push(0x05);
        inner.extend_from_slice(&(2 + 4 + 8 + 8 + message_len).to_le_bytes());
        inner.extend_from_slice(&1u16.to_le_bytes());
        inner.extend_from_slice(&c.to_le_bytes());
        inner.extend_from_slice(&t.to_le_bytes());
        inner.extend_from_slice(&t.to_le_bytes());
        let uncompressed = inner.len() as u64 + message_len;
        let data = zstd_then_zeros(&inner, message_len);
        let mut chunk = Vec::new();
        chunk.extend_from_slice(&t.to_le_bytes()); // message start time
        chunk.extend_from_slice(&t.to_le_bytes()); // message end time
        chunk.extend_from_slice(&uncompressed.to_le_bytes());
        chunk.extend_from_slice(&0u32.to_le_bytes()); // no CRC
        chunk.extend(mcap_string("zstd"));
        chunk.extend_from_slice(&(data.len() as u64).to_le_bytes());
        chunk.extend(data);
        f.extend(record(0x06, &chunk));
    }
    f.extend(record(0x0F, &0u32.to_le_bytes())); // data end, no CRC
    let mut footer = vec![0u8; 16]; // no summary section
    footer.extend_from_slice(&0u32.to_le_bytes());
    f.extend(record(0x02, &footer));
    f.extend_from_slice(b"\x89MCAP0\r\n");
    f
}

#[test]
fn the_zstd_bomb_is_a_valid_mcap_file() {
    let buf = zstd_bomb(4, MIB);
    let mut n = 0;
    for m in mcap::MessageStream::new(&buf).expect("an MCAP file") {
        let m = m.expect("a message");
        assert_eq!(m.channel.topic, "/can/bomb/raw");
        assert_eq!(m.data.len() as u64, MIB);
        assert!(m.data.iter().all(|&b| b == 0));
        n += 1;
    }
    assert_eq!(n, 4);
    let big = zstd_bomb(4, 500_000_000);
    assert!(big.len() < 64 * 1024, "{} bytes", big.len());
}

fn bomb_file(dir: &Path) -> PathBuf {
    let p = dir.join("bomb.mcap");
    std::fs::write(&p, zstd_bomb(4, 500_000_000)).expect("write bomb");
    p
}

#[test]
fn convert_of_a_zstd_bomb_stays_under_768_mib() {
    let dir = tmp();
    let bomb = bomb_file(dir.path());
    let out = dir.path().join("out.log");
    let o = run_limited(
        "convert bomb.mcap out.log",
        &["convert", path_str(&bomb), path_str(&out)],
        768,
        Duration::from_secs(120),
        0,
    );
    // Four messages that are not CAN frames: a damaged recording.
    o.assert_contained(&[1], &[path_str(&bomb)]);
}

#[test]
fn resim_of_a_zstd_bomb_stays_under_768_mib() {
    let dir = tmp();
    let bomb = bomb_file(dir.path());
    let out = dir.path().join("out.mcap");
    let o = run_limited(
        "resim bomb.mcap",
        &["resim", path_str(&bomb), "-o", path_str(&out)],
        768,
        Duration::from_secs(120),
        0,
    );
    // Not a run recording (no journal), or a damaged one.
    o.assert_contained(&[1, 2], &[path_str(&bomb)]);
}

/// The `mcap` fuzz target's finding: a 103-byte file whose top-level Schema record claims a
/// name of 0xAAAAAAAA bytes, which the `mcap` crate reserved before reading (2.9 GB).
fn schema_name_past_its_record(dir: &Path) -> PathBuf {
    let mut schema = 1u16.to_le_bytes().to_vec();
    schema.extend_from_slice(&0xAAAA_AAAAu32.to_le_bytes());
    schema.extend_from_slice(&[0; 12]);
    let mut f = b"\x89MCAP0\r\n".to_vec();
    let mut header = mcap_string("");
    header.extend(mcap_string("fuzz"));
    f.extend(record(0x01, &header));
    f.extend(record(0x03, &schema));
    f.extend(record(0x0F, &0u32.to_le_bytes()));
    f.extend(record(0x02, &[0; 20]));
    f.extend_from_slice(b"\x89MCAP0\r\n");
    let p = dir.join("schema.mcap");
    std::fs::write(&p, f).expect("write");
    p
}

#[test]
fn a_length_inside_a_record_past_its_end_is_damage_under_256_mib() {
    let dir = tmp();
    let bad = schema_name_past_its_record(dir.path());
    let out = dir.path().join("out.log");
    let o = run_limited(
        "convert schema.mcap out.log",
        &["convert", path_str(&bad), path_str(&out)],
        256,
        Duration::from_secs(60),
        0,
    );
    o.assert_contained(&[1], &[path_str(&bad), "field 2 claims 2863311530 bytes"]);
    let out = dir.path().join("out.mcap");
    let o = run_limited(
        "resim schema.mcap",
        &["resim", path_str(&bad), "-o", path_str(&out)],
        256,
        Duration::from_secs(60),
        0,
    );
    o.assert_contained(&[1, 2], &[path_str(&bad)]);
}
