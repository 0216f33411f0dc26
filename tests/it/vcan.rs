//! The vcan tier: tests against real kernel SocketCAN (`vcan0`, `vcan1` with MTU 72).
//!
//! Every test here is `#[ignore]`d, so a plain `cargo test` lists them as ignored by name on a
//! host without vcan. `tests/vm/run` runs them (`--include-ignored vcan_`) on a host that has
//! vcan, or else in a QEMU VM with Debian's stock kernel. There, a missing vcan is a failure.

use socketcan::{CanFrame, CanSocket, EmbeddedFrame, Frame as _, Socket, StandardId};

#[test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
fn vcan_raw_socket_round_trip() {
    let tx = CanSocket::open("vcan0").expect("open vcan0 (tx)");
    let rx = CanSocket::open("vcan0").expect("open vcan0 (rx)");
    rx.set_read_timeout(std::time::Duration::from_secs(5))
        .expect("read timeout");
    let id = StandardId::new(0x123).expect("id");
    let frame = CanFrame::new(id, &[1, 2, 3, 4]).expect("frame");
    tx.write_frame(&frame).expect("write");
    let got = rx.read_frame().expect("read");
    assert_eq!(got.raw_id(), 0x123);
    assert_eq!(got.data(), &[1, 2, 3, 4]);
}
