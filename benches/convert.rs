//! candump ↔ MCAP conversion throughput (budget: ≥ 500 000 frames/s).
//!
//! `cargo bench --bench convert`: divan reports the median time to convert a 200 000-frame
//! log each way; frames/s = 200 000 / median.

use std::path::PathBuf;

use cangate::app::convert::convert;
use cangate::can::candump::{Timestamp, Writer};
use cangate::can::{BusEvent, CanId, Frame};

const FRAMES: usize = 200_000;

fn main() {
    divan::main();
}

fn fixture() -> (PathBuf, PathBuf) {
    let dir = std::env::temp_dir().join(format!("cangate-bench-convert-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let log = dir.join("in.log");
    let mcap = dir.join("in.mcap");
    if !log.exists() {
        let mut w = Writer::new(std::io::BufWriter::new(
            std::fs::File::create(&log).expect("create"),
        ));
        for i in 0..FRAMES {
            let id = CanId::Standard((0x100 + i % 64) as u16);
            let data = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15).to_le_bytes();
            let f = Frame::new(id, &data).expect("valid");
            let t = 1_700_000_000_000_000_000 + i as u64 * 125_000;
            w.write(
                &Timestamp::from_ns(t),
                if i % 2 == 0 { "can0" } else { "can1" },
                &BusEvent::Frame(f),
                None,
            )
            .expect("write");
        }
        w.flush().expect("flush");
        convert(&log, &mcap, &mut |_, _| {}).expect("log → mcap");
    }
    (log, mcap)
}

#[divan::bench(sample_count = 10)]
fn log_to_mcap(b: divan::Bencher) {
    let (log, _) = fixture();
    let out = log.with_extension("out.mcap");
    b.counter(divan::counter::ItemsCount::new(FRAMES))
        .bench(|| convert(&log, &out, &mut |_, _| {}).expect("converts"));
}

#[divan::bench(sample_count = 10)]
fn mcap_to_log(b: divan::Bencher) {
    let (_, mcap) = fixture();
    let out = mcap.with_extension("out.log");
    b.counter(divan::counter::ItemsCount::new(FRAMES))
        .bench(|| convert(&mcap, &out, &mut |_, _| {}).expect("converts"));
}
