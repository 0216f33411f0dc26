//! MCAP recording and candump ↔ MCAP conversion: exact round trips, recovery of damaged
//! files, foreign files refused with a reason, and nothing panics.

use std::collections::BTreeMap;
use std::convert::Infallible;
use std::io::Cursor;
use std::path::PathBuf;

use cangate::app::convert::convert;
use cangate::can::candump::{Timestamp, Writer};
use cangate::can::{BusError, BusEvent, BusIoError, CanId, Frame};
use cangate::record::logfile::{read_frames, read_mcap};
use cangate::record::mcap_sink::McapSink;
use cangate::record::replay::{Recording, ReplayOptions, ReplaySink, replay};
use proptest::prelude::*;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cangate-it-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

fn sample_events(n: usize) -> Vec<(String, BusEvent)> {
    (0..n)
        .map(|i| {
            let t = 1_700_000_000_000_000_000 + i as u64 * 1_000_000;
            let bus = format!("can{}", i % 3);
            let ev = match i % 5 {
                0 => BusEvent::Frame(
                    Frame::new(CanId::Standard((i % 0x800) as u16), &[i as u8; 8])
                        .expect("ok")
                        .with_timestamp(t),
                ),
                1 => BusEvent::Frame(
                    Frame::new(CanId::Extended(i as u32 * 7919 % 0x1FFF_FFFF), &[1, 2, 3])
                        .expect("ok")
                        .with_timestamp(t),
                ),
                2 => BusEvent::Frame(
                    Frame::new_fd(CanId::Standard(0x10), &[i as u8; 48], i % 2 == 0, false)
                        .expect("ok")
                        .with_timestamp(t),
                ),
                3 => BusEvent::Frame(
                    Frame::new_remote(CanId::Standard(0x7FF), i % 9)
                        .expect("ok")
                        .with_timestamp(t),
                ),
                _ => BusEvent::Error(BusError::with_counters((i % 256) as u8, 3).with_timestamp(t)),
            };
            (bus, ev)
        })
        .collect()
}

#[test]
fn candump_to_mcap_and_back_is_byte_exact() {
    let log = tmp("roundtrip.log");
    let mut w = Writer::new(Vec::new());
    for (bus, ev) in sample_events(5000) {
        w.write(&Timestamp::from_ns(ev.t_rx_ns()), &bus, &ev, None)
            .expect("write");
    }
    let text = w.into_inner();
    std::fs::write(&log, &text).expect("write log");
    let mcap = tmp("roundtrip.mcap");
    let back = tmp("roundtrip.back.log");
    let r1 = convert(&log, &mcap, &mut |_, _| {}).expect("log → mcap");
    let r2 = convert(&mcap, &back, &mut |_, _| {}).expect("mcap → log");
    assert_eq!((r1.frames, r2.frames), (5000, 5000));
    assert!(r1.damage.is_empty() && r2.damage.is_empty());
    assert_eq!(std::fs::read(&back).expect("read back"), text);
    // The file is indexed: the summary knows every message.
    let buf = std::fs::read(&mcap).expect("read mcap");
    let summary = mcap::Summary::read(&buf)
        .expect("summary parses")
        .expect("has a summary");
    assert_eq!(summary.stats.expect("statistics").message_count, 5000);
    let topics: Vec<String> = summary.channels.values().map(|c| c.topic.clone()).collect();
    for bus in ["can0", "can1", "can2"] {
        assert!(topics.contains(&format!("/can/{bus}/raw")), "{topics:?}");
    }
}

#[test]
fn a_crashed_recording_gives_back_its_complete_chunks() {
    let events = sample_events(3000);
    let mut sink = McapSink::create(Cursor::new(Vec::new()), &BTreeMap::new()).expect("create");
    for (i, (bus, ev)) in events.iter().enumerate() {
        sink.write_frame(bus, ev, ev.t_rx_ns()).expect("write");
        if i % 500 == 499 {
            sink.flush().expect("flush");
        }
    }
    let full = sink.finish().expect("finish").into_inner();
    // Cut the file at many places: never a panic, never more frames than were written, and
    // every chunk that ended before the cut is recovered in order.
    let mut last = 0;
    for cut in (16..full.len()).step_by(full.len() / 37) {
        let mut got = Vec::new();
        let report = read_mcap(
            &full[..cut],
            "cut.mcap",
            &mut |bus: &str, ev: &BusEvent, _t| {
                got.push((bus.to_string(), *ev));
                Ok::<(), Infallible>(())
            },
            &mut |_, _| {},
        )
        .expect("a truncated file still opens");
        assert!(got.len() <= events.len());
        assert_eq!(
            &got[..],
            &events[..got.len()],
            "recovered frames are a prefix, in order"
        );
        assert!(
            got.len() >= last,
            "a longer file never recovers fewer frames"
        );
        last = got.len();
        assert_eq!(got.len() % 500, 0, "recovery happens chunk by chunk");
        if cut < full.len() - 1 {
            assert!(
                !report.damage.is_empty(),
                "a cut at {cut} of {} is reported",
                full.len()
            );
        }
    }
    assert!(
        last >= 2500,
        "all chunks but the last are recovered before the summary is cut (got {last})"
    );
}

/// Collects what a replay sends: (recorded bus index, frame).
struct Sent(Vec<(u16, Frame)>);

impl ReplaySink for Sent {
    fn send(&mut self, bus: u16, frame: &Frame) -> Result<bool, BusIoError> {
        self.0.push((bus, *frame));
        Ok(true)
    }
}

/// A recording of two buses whose file order is not its time order, as `cangate record`
/// writes one (a reader per bus, so frames are written as they arrive), in eight chunks: per
/// millisecond, one chunk with bus A's frames, then one with bus B's, each of bus B's 10 µs
/// earlier than bus A's frame of the same index, so the order is reversed across every chunk
/// boundary. Equal timestamps: frame 20 of each bus has frame 19's, and bus B's frame 30 has
/// bus A's (one chunk earlier in the file). Replay sends it in time order, frames with equal
/// timestamps in file order (docs/ARCHITECTURE.md, "Replay").
#[test]
fn replay_plays_a_merged_chunked_recording_in_time_order() {
    const T0: u64 = 1_700_000_000_000_000_000;
    let mut file_order: Vec<(&str, Frame)> = Vec::new();
    let mut sink = McapSink::create(Cursor::new(Vec::new()), &BTreeMap::new()).expect("create");
    let mut seq = 0u32;
    for chunk in 0..4u64 {
        for bus in ["arm0", "arm1"] {
            for k in 0..50u64 {
                let k_t = if k == 20 { 19 } else { k };
                let skew_us = if bus == "arm0" || k == 30 { 10 } else { 0 };
                let t = T0 + chunk * 1_000_000 + k_t * 20_000 + skew_us * 1_000;
                let f = Frame::new(CanId::Standard(0x100 + (k % 3) as u16), &seq.to_be_bytes())
                    .expect("ok")
                    .with_timestamp(t);
                seq += 1;
                sink.write_frame(bus, &BusEvent::Frame(f), t)
                    .expect("write");
                file_order.push((bus, f));
            }
            sink.flush().expect("close the chunk");
        }
    }
    let buf = sink.finish().expect("finish").into_inner();
    let summary = mcap::Summary::read(&buf)
        .expect("read the summary")
        .expect("the file has a summary");
    assert_eq!(
        summary.chunk_indexes.len(),
        8,
        "one chunk per bus and millisecond"
    );

    let path = tmp("merged.mcap");
    std::fs::write(&path, &buf).expect("write the file");
    let mut rec = Recording::default();
    read_frames(&path, |bus, ev, t| {
        rec.push(bus, ev, t);
        Ok::<(), Infallible>(())
    })
    .expect("read");
    let _ = std::fs::remove_file(&path);
    let got: Vec<(String, Frame)> = rec
        .items
        .iter()
        .map(|it| (rec.buses[usize::from(it.bus)].clone(), it.frame))
        .collect();
    let want: Vec<(String, Frame)> = file_order
        .iter()
        .map(|(b, f)| (b.to_string(), *f))
        .collect();
    assert_eq!(got, want, "the reader delivers the file order");

    let mut out = Sent(Vec::new());
    let opts = ReplayOptions {
        rate: 0.0,
        ..ReplayOptions::default()
    };
    let s = replay(&rec, &opts, &mut out, |_, _| {}).expect("replays");
    assert_eq!(s.sent, 400);
    let mut by_time = want.clone();
    // A stable sort: equal timestamps keep their order in the file.
    by_time.sort_by_key(|(_, f)| f.t_rx_ns());
    assert_ne!(by_time, want, "the file is not in time order");
    let sent: Vec<(String, Frame)> = out
        .0
        .iter()
        .map(|(b, f)| (rec.buses[usize::from(*b)].clone(), *f))
        .collect();
    assert_eq!(sent.len(), by_time.len());
    for (i, (g, w)) in sent.iter().zip(&by_time).enumerate() {
        assert_eq!(g, w, "frame {i} sent out of time order");
    }
}

#[test]
fn foreign_and_broken_files_get_clear_errors() {
    // An MCAP file with somebody else's channel.
    let mut w = mcap::Writer::new(Cursor::new(Vec::new())).expect("writer");
    let s = w
        .add_schema("foo.Bar", "jsonschema", b"{}")
        .expect("schema");
    let c = w
        .add_channel(s, "/foo", "json", &BTreeMap::new())
        .expect("channel");
    w.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id: c,
            sequence: 1,
            log_time: 1,
            publish_time: 1,
        },
        b"{}",
    )
    .expect("write");
    w.finish().expect("finish");
    let foreign = w.into_inner().into_inner();
    let report = read_mcap(
        &foreign,
        "foreign.mcap",
        &mut |_: &str, _: &BusEvent, _| Ok::<(), Infallible>(()),
        &mut |_, _| {},
    )
    .expect("opens");
    assert_eq!(report.frames, 0);
    assert_eq!(report.other_messages, 1);
    assert!(
        report.damage[0]
            .what
            .contains("no cangate.CanFrame channels"),
        "{:?}",
        report.damage
    );

    let not_mcap = read_mcap(
        b"hello world, not mcap",
        "x.mcap",
        &mut |_: &str, _: &BusEvent, _| Ok::<(), Infallible>(()),
        &mut |_, _| {},
    );
    assert!(
        not_mcap
            .expect_err("refused")
            .to_string()
            .contains("x.mcap: not an MCAP file")
    );

    // A candump log with a bad line in the middle: the rest is still read, the line is named.
    let log = tmp("damaged.log");
    std::fs::write(
        &log,
        "(1.000000) can0 123#00\n(2.000000) can0 12#00\n(3.000000) can0 124#01\n",
    )
    .expect("write");
    let mut n = 0;
    let report = read_frames(&log, |_, _, _| {
        n += 1;
        Ok::<(), Infallible>(())
    })
    .expect("reads");
    assert_eq!(n, 2);
    assert_eq!(report.damage.len(), 1);
    assert_eq!(report.damage[0].location, "line 2");
    assert!(
        report.damage[0].what.contains("bad CAN ID '12'"),
        "{}",
        report.damage[0]
    );
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]
    #[test]
    fn random_bytes_after_the_magic_never_panic(tail in proptest::collection::vec(any::<u8>(), 0..2000)) {
        let mut buf = b"\x89MCAP0\r\n".to_vec();
        buf.extend_from_slice(&tail);
        let _ = read_mcap(&buf, "fuzz.mcap", &mut |_: &str, _: &BusEvent, _| Ok::<(), Infallible>(()), &mut |_, _| {});
    }

    #[test]
    fn flipped_bytes_in_a_real_file_never_panic(pos in 8usize..4000, val in any::<u8>()) {
        let mut sink = McapSink::create(Cursor::new(Vec::new()), &BTreeMap::new()).expect("create");
        for (bus, ev) in sample_events(40) {
            sink.write_frame(&bus, &ev, 0).expect("write");
        }
        let mut buf = sink.finish().expect("finish").into_inner();
        let p = pos % buf.len();
        buf[p] ^= val | 1;
        let _ = read_mcap(&buf, "flipped.mcap", &mut |_: &str, _: &BusEvent, _| Ok::<(), Infallible>(()), &mut |_, _| {});
    }
}

/// The independent check of our MCAP files: the Python `mcap` reader (the reference
/// implementation's reader, which Foxglove's tooling shares) reads channels, schemas, message
/// counts, attachments and metadata back.
#[test]
#[ignore = "needs python3 with the mcap package (pip install mcap): .ci/run runs it with --ignored python_"]
fn python_mcap_reader_sees_our_channels_schemas_and_counts() {
    use cangate::record::recorder::{AttachmentFile, Recorder};
    use std::sync::Arc;
    let path = tmp("python.mcap");
    let mut meta = BTreeMap::new();
    meta.insert("version".to_string(), "test".to_string());
    let att = AttachmentFile {
        name: "robot.dbc".into(),
        media_type: "text/x-dbc".into(),
        data: b"VERSION \"\"\n".to_vec(),
    };
    let rec = Recorder::start(&path, meta, vec![att], 1 << 16, 1).expect("recorder");
    let h = rec.handle().expect("handle");
    let events = sample_events(1234);
    let buses: Vec<Arc<str>> = (0..3)
        .map(|i| Arc::from(format!("can{i}").as_str()))
        .collect();
    for (bus, ev) in &events {
        let b = buses.iter().find(|b| &***b == bus.as_str()).expect("bus");
        h.frame(b, ev, ev.t_rx_ns() + 5);
    }
    drop(h);
    let stats = rec.finish().expect("finish");
    assert_eq!((stats.frames, stats.dropped), (1234, 0));
    let script = r#"
import json, sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    r = make_reader(f)
    counts, schemas, first = {}, {}, {}
    for schema, channel, message in r.iter_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        schemas[channel.topic] = [schema.name, schema.encoding, channel.message_encoding]
        first.setdefault(channel.topic, json.loads(message.data))
        assert message.log_time == message.publish_time + 5
    s = r.get_summary()
    atts = [a.name for a in r.iter_attachments()]
    meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
    print(json.dumps({"counts": counts, "schemas": schemas, "total": s.statistics.message_count,
                      "chunks": s.statistics.chunk_count, "attachments": atts, "metadata": meta,
                      "first": first}))
"#;
    let out = std::process::Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(&path)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "python mcap reader failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON from python");
    for (i, bus) in ["can0", "can1", "can2"].iter().enumerate() {
        let topic = format!("/can/{bus}/raw");
        let want = events.iter().filter(|(b, _)| b == bus).count();
        assert_eq!(v["counts"][&topic], want, "{topic}");
        assert_eq!(
            v["schemas"][&topic],
            serde_json::json!(["cangate.CanFrame", "jsonschema", "json"])
        );
        let (_, first_ev) = events.iter().find(|(b, _)| b == bus).expect("one per bus");
        assert_eq!(v["first"][&topic]["t_ns"], first_ev.t_rx_ns(), "bus {i}");
    }
    assert_eq!(v["total"], 1234);
    assert!(v["chunks"].as_u64().expect("chunk count") >= 1);
    assert_eq!(v["attachments"], serde_json::json!(["robot.dbc"]));
    assert_eq!(v["metadata"]["cangate"]["version"], "test");
}
