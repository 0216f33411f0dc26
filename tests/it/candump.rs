//! candump log format: random frames written and read back byte for byte, and random input
//! never panics the reader.

use cangate::can::candump::{
    CandumpError, LineError, MAX_LINE, Reader, Timestamp, Writer, parse_line, shorten,
};
use cangate::can::frame::{CANFD_VALID_LENS, FrameError};
use cangate::can::{BusError, BusEvent, CanId, Frame};
use proptest::prelude::*;

fn arb_id() -> impl Strategy<Value = CanId> {
    prop_oneof![
        (0u16..=0x7FF).prop_map(CanId::Standard),
        (0u32..=0x1FFF_FFFF).prop_map(CanId::Extended)
    ]
}

fn arb_event() -> impl Strategy<Value = BusEvent> {
    let classic = (arb_id(), proptest::collection::vec(any::<u8>(), 0..=8))
        .prop_map(|(id, d)| BusEvent::Frame(Frame::new(id, &d).expect("classic")));
    let remote = (arb_id(), 0usize..=8)
        .prop_map(|(id, n)| BusEvent::Frame(Frame::new_remote(id, n).expect("remote")));
    let fd = (
        arb_id(),
        0usize..CANFD_VALID_LENS.len(),
        any::<bool>(),
        any::<bool>(),
        any::<[u8; 64]>(),
    )
        .prop_map(|(id, li, brs, esi, d)| {
            BusEvent::Frame(Frame::new_fd(id, &d[..CANFD_VALID_LENS[li]], brs, esi).expect("fd"))
        });
    let err = (1u32..0x400, any::<[u8; 8]>())
        .prop_map(|(c, d)| BusEvent::Error(BusError::from_raw(c, &d)));
    prop_oneof![classic, remote, fd, err]
}

proptest! {
    #[test]
    fn written_logs_read_back_identically(events in proptest::collection::vec((arb_event(), 0u64..4_000_000_000_000_000_000), 1..50)) {
        let mut w = Writer::new(Vec::new());
        for (ev, t) in &events {
            w.write(&Timestamp::from_ns(*t), "can0", ev, None).expect("write to memory");
        }
        let text = w.into_inner();
        let mut r = Reader::new(text.as_slice());
        let mut again = Writer::new(Vec::new());
        let mut n = 0;
        while let Some(rec) = r.next_record().expect("our own output parses") {
            let (ev, t) = &events[n];
            prop_assert_eq!(rec.timestamp.as_ns(), t / 1000 * 1000);
            match (&rec.event, ev) {
                (BusEvent::Frame(a), BusEvent::Frame(b)) => {
                    prop_assert_eq!(a.id(), b.id());
                    prop_assert_eq!(a.kind(), b.kind());
                    prop_assert_eq!(a.len(), b.len());
                    prop_assert_eq!(a.data(), b.data());
                }
                (BusEvent::Error(a), BusEvent::Error(b)) => {
                    prop_assert_eq!(a.class(), b.class());
                    prop_assert_eq!(a.data(), b.data());
                }
                other => prop_assert!(false, "kind changed: {:?}", other),
            }
            again.write_record(&rec).expect("write");
            n += 1;
        }
        prop_assert_eq!(n, events.len());
        prop_assert_eq!(again.into_inner(), text);
    }

    #[test]
    fn random_bytes_never_panic_the_reader(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let mut r = Reader::new(bytes.as_slice());
        for _ in 0..100 {
            match r.next_record() {
                Ok(Some(_)) => {}
                Ok(None) | Err(_) => break,
            }
        }
    }

    #[test]
    fn random_text_lines_never_panic(line in "\\PC{0,80}", tail in "[0-9A-Fa-f#R.]{0,40}") {
        let _ = parse_line(&line);
        let _ = parse_line(&format!("(1.0) can0 {tail}"));
        let _ = parse_line(&format!("({line}) can0 123#{tail}"));
    }
}

/// `n` bytes of `byte` without a newline, then `tail`, produced as read (nothing held).
struct Endless {
    left: u64,
    byte: u8,
    tail: &'static [u8],
}

impl std::io::Read for Endless {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.left > 0 {
            let n = buf
                .len()
                .min(usize::try_from(self.left).unwrap_or(usize::MAX));
            buf[..n].fill(self.byte);
            self.left -= n as u64;
            return Ok(n);
        }
        let n = buf.len().min(self.tail.len());
        buf[..n].copy_from_slice(&self.tail[..n]);
        self.tail = &self.tail[n..];
        Ok(n)
    }
}

#[test]
fn a_line_without_a_newline_is_capped_then_skipped() {
    // The report's `head -c 1000000000 /dev/zero | cangate decode`: 1.9 GB of RSS before.
    // 256 MiB here (the reader keeps at most MAX_LINE bytes of it).
    let total: u64 = 256 << 20;
    let tail = b"\n(2.000000) can0 123#00\n";
    let src = Endless {
        left: total,
        byte: 0,
        tail,
    };
    let mut r = Reader::new(std::io::BufReader::with_capacity(1 << 16, src));
    let err = r.next_record().expect_err("too long");
    assert_eq!(err.line(), Some(1));
    assert_eq!(
        err.to_string(),
        format!("line 1: line too long (more than {MAX_LINE} bytes)")
    );
    assert!(matches!(
        err,
        CandumpError::Line {
            kind: LineError::TooLong(MAX_LINE),
            ..
        }
    ));
    let rec = r.next_record().expect("the next line").expect("record");
    assert_eq!(rec.timestamp.secs, 2);
    assert_eq!(r.line_number(), 2);
    assert!(r.next_record().expect("end").is_none());
    assert_eq!(r.bytes_read(), total + tail.len() as u64);
}

#[test]
fn the_line_cap_is_exact() {
    let line = "(1.000000) can0 123#00";
    let at_cap = format!("{line}{}\n", " ".repeat(MAX_LINE - line.len()));
    let over = format!(
        "{line}{}\n(2.0) can0 124#01\n",
        " ".repeat(MAX_LINE + 1 - line.len())
    );
    let mut r = Reader::new(at_cap.as_bytes());
    assert!(r.next_record().expect("a line of MAX_LINE bytes").is_some());
    let mut r = Reader::new(over.as_bytes());
    let err = r.next_record().expect_err("one byte over");
    assert!(err.to_string().contains("line too long"), "{err}");
    let rec = r.next_record().expect("goes on").expect("record");
    assert_eq!(rec.timestamp.secs, 2);
}

#[test]
fn timestamps_beyond_u64_ns_are_refused_not_clamped() {
    // The report's line: written back as (18446744073.709551) before.
    let err = parse_line("(99999999999.000000) can0 101#80008000000008AA").expect_err("too late");
    assert_eq!(
        err,
        LineError::TimestampTooLarge("99999999999.000000".into())
    );
    assert_eq!(
        err.to_string(),
        "timestamp 99999999999.000000 is too late: times after 18446744073.709551615 s \
         (2^64-1 ns) cannot be represented"
    );
    let last = parse_line("(18446744073.709551615) can0 123#00")
        .expect("the last ns")
        .expect("record");
    assert_eq!(last.timestamp.as_ns(), u64::MAX);
    assert_eq!(
        parse_line("(18446744073.709551616) can0 123#00").expect_err("one ns later"),
        LineError::TimestampTooLarge("18446744073.709551616".into())
    );
    // 20 digits that overflow u64 seconds: the same reason, not "bad timestamp".
    assert_eq!(
        parse_line("(99999999999999999999.0) can0 123#00").expect_err("u64 overflow"),
        LineError::TimestampTooLarge("99999999999999999999.0".into())
    );
    let mut r = Reader::new("(99999999999.000000) can0 123#00\n".as_bytes());
    let e = r.next_record().expect_err("line 1");
    assert!(
        e.to_string()
            .starts_with("line 1: timestamp 99999999999.000000 is too late"),
        "{e}"
    );
}

#[test]
fn too_many_data_bytes_are_named_by_the_frame_kind() {
    // The report: a classic line with 1000 data bytes was "65 bytes is not a valid CAN FD
    // length".
    let bytes = "00".repeat(1000);
    assert_eq!(
        parse_line(&format!("(1.0) can0 123#{bytes}")).expect_err("classic"),
        LineError::Frame(FrameError::ClassicTooLong(1000))
    );
    assert_eq!(
        parse_line(&format!("(1.0) can0 123##1{bytes}")).expect_err("fd"),
        LineError::Frame(FrameError::InvalidFdLength(1000))
    );
    assert_eq!(
        parse_line(&format!("(1.0) can0 20000004#{bytes}")).expect_err("error frame"),
        LineError::ErrorFrameTooLong(1000)
    );
    assert_eq!(
        parse_line(&format!("(1.0) can0 123##1{}", "00".repeat(65))).expect_err("65"),
        LineError::Frame(FrameError::InvalidFdLength(65))
    );
}

#[test]
fn a_long_bad_token_is_cut_in_the_message() {
    // The report: a 10 MB non-hex data field was printed back whole.
    let data = "G".repeat(10 << 20);
    let err = parse_line(&format!("(1.0) can0 123#{data}")).expect_err("bad data");
    let text = err.to_string();
    assert_eq!(
        text,
        format!(
            "bad data '{}… ({} bytes)': expected pairs of hex digits",
            "G".repeat(40),
            10 << 20
        )
    );
    for line in [
        format!("({}.0) can0 123#00", "1".repeat(5000)),
        format!("(1.0) can0 {}#00", "Z".repeat(5000)),
        format!("(1.0) can0 123#00 {}", "X".repeat(5000)),
        format!("(1.0) can0 123#R{}", "9".repeat(5000)),
        format!("(1.0) can0 123##{}", "Q".repeat(5000)),
    ] {
        let e = parse_line(&line).expect_err("bad");
        assert!(e.to_string().len() < 200, "{e}");
        assert!(e.to_string().contains("… (50"), "{e}");
    }
    assert_eq!(shorten("short"), "short");
}
