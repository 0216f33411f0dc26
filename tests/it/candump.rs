//! candump log format: random frames written and read back byte for byte, and random input
//! never panics the reader.

use cangate::can::candump::{Reader, Timestamp, Writer, parse_line};
use cangate::can::frame::CANFD_VALID_LENS;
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
