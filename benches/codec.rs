//! Codec benchmarks (divan).
//!
//! - `decode_8_signals`: one 8-byte frame with 8 signals (budget ≤ 100 ns,
//!   docs/ARCHITECTURE.md, "Performance budgets").
//! - `encode_8_signals`: the inverse.
//! - `log_1m_frames`: a 1,000,000-frame candump log (generated in memory) through the candump
//!   reader and the codec.
//! - `decode_text_200k`: the same in plain text (what `cantools decode --single-line` prints).
//! - `decode_json_200k`: the library path of `cangate decode --json` (reader, codec, JSON lines,
//!   on two threads as for any log of more than 32 KiB) over a 200,000-line log like
//!   `benches/gen_log.py` writes, into a sink.
//!
//! Run: `cargo bench --bench codec`.

use std::hint::black_box;
use std::io;

use cangate::app::decode::{DecodeFormat, decode_log};
use cangate::can::candump::Reader;
use cangate::can::{BusEvent, CanId};
use cangate::dbc::{Database, EncodeValue, LoadOptions};

const DBC: &str = include_str!("../tests/fixtures/dbc/bench.dbc");

fn main() {
    divan::main();
}

fn db() -> Database {
    match Database::parse(DBC, "bench.dbc", &LoadOptions::default()) {
        Ok(db) => db,
        Err(e) => panic!("bench.dbc: {e}"),
    }
}

/// A deterministic candump log of `n` lines, mixed like `benches/gen_log.py`.
fn log(n: usize) -> String {
    let mut s = String::with_capacity(n * 48);
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let mut t_us: u64 = 1_700_000_000_000_000;
    for _ in 0..n {
        let pick = next() % 100;
        let (id, len) = match pick {
            0..70 => ("100", 8),
            70..80 => ("101", 4),
            80..90 => ("18FECA15", 8),
            90..99 => ("102", 8),
            _ => ("7FF", 8),
        };
        let data = next().to_le_bytes();
        s.push_str(&format!(
            "({}.{:06}) can0 {id}#",
            t_us / 1_000_000,
            t_us % 1_000_000
        ));
        for b in &data[..len] {
            s.push_str(&format!("{b:02X}"));
        }
        s.push('\n');
        t_us += 50 + next() % 100;
    }
    s
}

#[divan::bench]
fn decode_8_signals(bencher: divan::Bencher) {
    let db = db();
    let m = db
        .message_by_id(CanId::Standard(0x100))
        .cloned()
        .unwrap_or_else(|| panic!("Bench8 missing"));
    let mut out = m.new_decoded();
    let data = [0x06, 0xBD, 0x46, 0x3E, 0x39, 0x23, 0xBC, 0x1A];
    bencher.bench_local(|| {
        let r = m.decode(black_box(&data), &mut out);
        black_box((&r, out.values()));
    });
}

#[divan::bench]
fn encode_8_signals(bencher: divan::Bencher) {
    let db = db();
    let m = db
        .message_by_name("Bench8")
        .cloned()
        .unwrap_or_else(|| panic!("Bench8 missing"));
    let values: Vec<(usize, EncodeValue<'static>)> =
        [333.4, 1131.0, 62.0, 8.5, 284.0, 60.0, 10.0, 0.25]
            .iter()
            .enumerate()
            .map(|(i, &v)| (i, EncodeValue::Physical(v)))
            .collect();
    bencher.bench_local(|| black_box(m.encode(black_box(values.iter().copied()))));
}

#[divan::bench(sample_count = 3, sample_size = 1)]
fn log_1m_frames(bencher: divan::Bencher) {
    let db = db();
    let text = log(1_000_000);
    let mut out = db.new_decoded();
    bencher.bench_local(|| {
        let mut r = Reader::new(text.as_bytes());
        let mut n = 0usize;
        while let Ok(Some(rec)) = r.next_record() {
            if let BusEvent::Frame(f) = rec.event
                && db.decode(&f, &mut out).is_ok()
            {
                n += out.values().len();
            }
        }
        black_box(n)
    });
}

#[divan::bench(sample_count = 3, sample_size = 1)]
fn decode_json_200k(bencher: divan::Bencher) {
    let db = db();
    let text = log(200_000);
    bencher.bench_local(|| {
        let mut sink = io::sink();
        let mut err = io::sink();
        let fmt = DecodeFormat {
            json: true,
            choices: false,
        };
        black_box(decode_log(&db, fmt, text.as_bytes(), "bench.log", &mut sink, &mut err).ok())
    });
}

#[divan::bench(sample_count = 3, sample_size = 1)]
fn decode_text_200k(bencher: divan::Bencher) {
    let db = db();
    let text = log(200_000);
    bencher.bench_local(|| {
        let mut sink = io::sink();
        let mut err = io::sink();
        let fmt = DecodeFormat {
            json: false,
            choices: false,
        };
        black_box(decode_log(&db, fmt, text.as_bytes(), "bench.log", &mut sink, &mut err).ok())
    });
}
