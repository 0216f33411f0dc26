//! The report's zstd bomb under a memory limit, and recovery compared with python `mcap`'s on
//! the same damage.

use std::path::PathBuf;
use std::process::Command;

use super::{
    ATTACHMENT, CANGATE, CHUNK, all, cangate, dir, flipped, frames_per_chunk, read, recording,
    write,
};

/// Appends one MCAP record.
fn record(out: &mut Vec<u8>, op: u8, body: &[u8]) {
    out.push(op);
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(body);
}

fn string(out: &mut Vec<u8>, s: &str) {
    out.extend_from_slice(&(s.len() as u32).to_le_bytes());
    out.extend_from_slice(s.as_bytes());
}

/// The report's zstd bomb, made small: 4 chunks, each one message of `mib` MiB of zeros (a few
/// KB compressed), on a `cangate.CanFrame` channel.
fn bomb(mib: u64) -> Vec<u8> {
    use std::io::{Read, Write};
    let zeros = mib << 20;
    let mut inner = Vec::new();
    let mut schema = 1u16.to_le_bytes().to_vec();
    string(&mut schema, "cangate.CanFrame");
    string(&mut schema, "jsonschema");
    schema.extend_from_slice(&2u32.to_le_bytes());
    schema.extend_from_slice(b"{}");
    record(&mut inner, 0x03, &schema);
    let mut chan = [1u16.to_le_bytes(), 1u16.to_le_bytes()].concat();
    string(&mut chan, "/can/can0/raw");
    string(&mut chan, "json");
    chan.extend_from_slice(&0u32.to_le_bytes());
    record(&mut inner, 0x04, &chan);
    let header = [
        &1u16.to_le_bytes()[..],
        &1u32.to_le_bytes(),
        &1u64.to_le_bytes(),
        &1u64.to_le_bytes(),
    ]
    .concat();
    inner.push(0x05);
    inner.extend_from_slice(&(header.len() as u64 + zeros).to_le_bytes());
    inner.extend_from_slice(&header);
    let size = inner.len() as u64 + zeros;
    let mut z = zstd::stream::Encoder::new(Vec::new(), 1).expect("zstd");
    z.write_all(&inner).expect("compress");
    std::io::copy(&mut std::io::repeat(0).take(zeros), &mut z).expect("compress");
    let data = z.finish().expect("compress");
    let mut chunk = [1u64.to_le_bytes(), 1u64.to_le_bytes(), size.to_le_bytes()].concat();
    chunk.extend_from_slice(&0u32.to_le_bytes());
    string(&mut chunk, "zstd");
    chunk.extend_from_slice(&(data.len() as u64).to_le_bytes());
    chunk.extend_from_slice(&data);
    let mut file = b"\x89MCAP0\r\n".to_vec();
    let mut h = Vec::new();
    string(&mut h, "");
    string(&mut h, "bomb");
    record(&mut file, 0x01, &h);
    for _ in 0..4 {
        record(&mut file, 0x06, &chunk);
    }
    record(&mut file, 0x0F, &0u32.to_le_bytes());
    record(&mut file, 0x02, &[0u8; 20]);
    file.extend_from_slice(b"\x89MCAP0\r\n");
    file
}

/// #22: each chunk is decompressed once and dropped before the next, so 4 chunks of 256 MiB
/// of zeros fit in 400 MB of address space (decompressing each twice, or copying its message,
/// did not: the allocation failed and the process aborted).
#[test]
fn a_zstd_bomb_is_decompressed_once_per_chunk() {
    let d = dir();
    let b = write(&d, "bomb.mcap", &bomb(256));
    assert!(std::fs::metadata(&b).expect("bomb").len() < 100_000);
    let (log, again) = (d.path().join("b.log"), d.path().join("b.resim.mcap"));
    for args in [["convert", "", ""], ["resim", "-o", ""]] {
        let mut cmd = Command::new("sh");
        cmd.args([
            "-c",
            r#"ulimit -v 400000 && exec "$@""#,
            "sh",
            CANGATE,
            args[0],
        ]);
        cmd.arg(&b);
        if args[1].is_empty() {
            cmd.arg(&log);
        } else {
            cmd.arg(args[1]).arg(&again);
        }
        let out = cmd.output().expect("sh runs");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{}: {stderr}", args[0]);
        assert!(
            !stderr.contains("memory allocation"),
            "{}: {stderr}",
            args[0]
        );
        assert!(
            stderr.contains("not a cangate.CanFrame message"),
            "{}: {stderr}",
            args[0]
        );
    }
}

/// Counts, for each file, the raw CAN frames python `mcap` recovers: messages on `/can/*/raw`
/// whose data is a `cangate.CanFrame` (JSON with its required fields), yielded by
/// `make_reader(f).iter_messages()` before it raises (it has no option that reads on past an
/// error; `validate_crcs` only makes it stricter).
const PYTHON_COUNT: &str = r#"
import json, re, sys
from mcap.reader import make_reader
need = {"t_ns", "id", "extended", "rtr", "fd", "brs", "esi", "err", "len", "data"}
raw = re.compile(r"^/can/.+/raw$")
counts = {}
for path in sys.argv[1:]:
    n = 0
    try:
        with open(path, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages():
                if not raw.match(channel.topic):
                    continue
                try:
                    v = json.loads(message.data)
                except ValueError:
                    continue
                if isinstance(v, dict) and need <= v.keys():
                    n += 1
    except Exception:
        pass
    counts[path] = n
print(json.dumps(counts))
"#;

/// Recovery at least as good as python `mcap`'s on the report's damage (a bit flipped in the
/// first attachment, in the first chunk, in the last chunk; a cut at a chunk boundary), and on
/// more of the same kind: bits flipped across the first and last chunks, and in a chunk's
/// length field.
#[test]
#[ignore = "needs python3 with the mcap package (pip install mcap): .ci/run runs it with --ignored python_"]
fn python_mcap_recovers_no_more_frames_than_cangate_from_damaged_files() {
    let d = dir();
    let rec = recording();
    let chunks = all(rec, CHUNK);
    let (a0, a1) = all(rec, ATTACHMENT)[0];
    let (f0, f1) = chunks[0];
    let (l0, l1) = *chunks.last().expect("chunks");
    let mut cases: Vec<(String, Vec<u8>)> = vec![
        ("flip_attachment".into(), flipped(rec, (a0 + a1) / 2)),
        ("flip_first_chunk".into(), flipped(rec, (f0 + f1) / 2)),
        ("flip_last_chunk".into(), flipped(rec, (l0 + l1) / 2)),
        ("cut_at_chunk2".into(), rec[..chunks[1].0].to_vec()),
        ("length_of_chunk2".into(), flipped(rec, chunks[1].0 + 4)),
    ];
    for k in 1..8 {
        cases.push((format!("first_{k}"), flipped(rec, f0 + (f1 - f0) * k / 8)));
        cases.push((format!("last_{k}"), flipped(rec, l0 + (l1 - l0) * k / 8)));
    }
    let paths: Vec<PathBuf> = cases
        .iter()
        .map(|(name, data)| write(&d, &format!("{name}.mcap"), data))
        .collect();
    let out = Command::new("python3")
        .arg("-c")
        .arg(PYTHON_COUNT)
        .args(&paths)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let theirs: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let total: usize = frames_per_chunk(rec).iter().sum();
    for p in &paths {
        let (ours, report) = read(p);
        let py = theirs[p.to_str().expect("utf8")].as_u64().expect("count");
        eprintln!("{}: python {py}, cangate {ours} of {total}", p.display());
        assert!(
            ours >= py,
            "{}: python mcap recovers {py} frames, cangate {ours} (of {total}): {:?}",
            p.display(),
            report.damage
        );
        assert!(
            report.damage_count > 0,
            "{}: damage not reported",
            p.display()
        );
        let log = d.path().join("out.log");
        assert_eq!(
            cangate(&[&"convert", p, &log]).code,
            Some(1),
            "{}",
            p.display()
        );
    }
}
