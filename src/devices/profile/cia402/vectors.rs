//! docs/drives.md's CiA 402 test vectors (node 1), byte for byte: each frame is built (or
//! decoded) by this profile's own code and compared with the vector's bytes.

use std::f64::consts::TAU;

use super::emcy::{Emcy, code_name, register_names};
use super::nmt::{self, NmtCommand, NodeState};
use super::od::{self, PowerState};
use super::sdo::{self, Address, SdoClient, SdoEvent, abort_name, server};
use super::*;
use crate::devices::profile::script::hex;
use crate::devices::profile::{ProfileKind, ProfileRole};

fn bytes(f: Option<Frame>) -> (u32, Vec<u8>) {
    let f = f.expect("a frame");
    (f.id().raw(), f.data().to_vec())
}

fn frame(id: u16, data: &str) -> Frame {
    Frame::new(CanId::Standard(id), &hex(data)).expect("frame")
}

fn at(index: u16, sub: u8) -> Address {
    Address { index, sub }
}

fn write(a: Address, d: &[u8]) -> (u32, Vec<u8>) {
    bytes(sdo::expedited_download(1, a, d))
}

#[test]
fn nmt_heartbeat_and_sync() {
    assert_eq!(
        bytes(nmt::nmt_frame(NmtCommand::Start, 0)),
        (0x000, hex("01 00"))
    );
    assert_eq!(
        bytes(nmt::nmt_frame(NmtCommand::Start, 1)),
        (0x000, hex("01 01"))
    );
    assert_eq!(
        bytes(nmt::nmt_frame(NmtCommand::PreOperational, 1)),
        (0x000, hex("80 01"))
    );
    assert_eq!(
        bytes(nmt::heartbeat_frame(1, NodeState::BootUp)),
        (0x701, hex("00"))
    );
    assert_eq!(
        bytes(nmt::heartbeat_frame(1, NodeState::Operational)),
        (0x701, hex("05"))
    );
    assert_eq!(bytes(nmt::sync_frame()), (0x080, vec![]));
    assert_eq!(
        nmt::decode_nmt(&frame(0x000, "80 01")),
        Some((NmtCommand::PreOperational, 1))
    );
    assert_eq!(NodeState::from_byte(0x7F), Some(NodeState::PreOperational));
    assert_eq!(NodeState::from_byte(0x04), Some(NodeState::Stopped));
}

#[test]
fn sdo_expedited_writes() {
    let cwd = at(0x6040, 0);
    assert_eq!(
        write(cwd, &0x06u16.to_le_bytes()),
        (0x601, hex("2B 40 60 00 06 00 00 00"))
    );
    assert_eq!(
        bytes(server::download_ok(1, cwd)),
        (0x581, hex("60 40 60 00 00 00 00 00"))
    );
    assert_eq!(
        write(cwd, &0x0Fu16.to_le_bytes()),
        (0x601, hex("2B 40 60 00 0F 00 00 00"))
    );
    assert_eq!(
        write(cwd, &0x80u16.to_le_bytes()),
        (0x601, hex("2B 40 60 00 80 00 00 00"))
    );
    assert_eq!(
        write(at(0x6060, 0), &[8]),
        (0x601, hex("2F 60 60 00 08 00 00 00"))
    );
    assert_eq!(
        write(at(0x607A, 0), &100_000i32.to_le_bytes()),
        (0x601, hex("23 7A 60 00 A0 86 01 00"))
    );
    assert_eq!(
        write(at(0x60FF, 0), &(-5000i32).to_le_bytes()),
        (0x601, hex("23 FF 60 00 78 EC FF FF"))
    );
    assert_eq!(
        write(at(0x6071, 0), &250i16.to_le_bytes()),
        (0x601, hex("2B 71 60 00 FA 00 00 00"))
    );
    assert_eq!(
        write(at(0x1017, 0), &100u16.to_le_bytes()),
        (0x601, hex("2B 17 10 00 64 00 00 00"))
    );
    assert_eq!(
        write(at(0x1016, 1), &((0x7Fu32 << 16) | 200).to_le_bytes()),
        (0x601, hex("23 16 10 01 C8 00 7F 00"))
    );
    // 3 bytes: 0x27; a 5th byte is no expedited transfer.
    assert_eq!(write(at(0x2000, 1), &[1, 2, 3]).1[0], 0x27);
    assert!(sdo::expedited_download(1, at(0x2000, 1), &[1, 2, 3, 4, 5]).is_none());
}

#[test]
fn sdo_reads_and_abort() {
    let mut c = SdoClient::new(1, 1_000_000);
    let sw = at(0x6041, 0);
    let req = c.upload(sw, 0).expect("idle");
    assert_eq!(bytes(Some(req)), (0x601, hex("40 41 60 00 00 00 00 00")));
    // The answer (what the simulated server sends for 0x0237).
    assert_eq!(
        bytes(server::upload_expedited(1, sw, &0x0237u16.to_le_bytes())),
        (0x581, hex("4B 41 60 00 37 02 00 00"))
    );
    match c.on_frame(&frame(0x581, "4B 41 60 00 37 02 00 00"), 10) {
        SdoEvent::Done { at: a, data } => {
            assert_eq!(a, sw);
            assert_eq!(data.u32(), 0x0237);
            assert_eq!(
                PowerState::of(data.u32() as u16),
                Some(PowerState::OperationEnabled)
            );
        }
        e => panic!("{e:?}"),
    }
    let pos = at(0x6064, 0);
    c.upload(pos, 0).expect("idle");
    assert_eq!(
        bytes(server::upload_expedited(1, pos, &(-1000i32).to_le_bytes())),
        (0x581, hex("43 64 60 00 18 FC FF FF"))
    );
    match c.on_frame(&frame(0x581, "43 64 60 00 18 FC FF FF"), 10) {
        SdoEvent::Done { data, .. } => assert_eq!(data.i32(), -1000),
        e => panic!("{e:?}"),
    }
    // Abort "object does not exist", decoded to its name.
    c.upload(sw, 0).expect("idle");
    assert_eq!(
        bytes(sdo::abort_frame(1, sw, 0x0602_0000, false)),
        (0x581, hex("80 41 60 00 00 00 02 06"))
    );
    match c.on_frame(&frame(0x581, "80 41 60 00 00 00 02 06"), 10) {
        SdoEvent::Failed { error, send } => {
            assert_eq!(
                error,
                sdo::SdoError::Aborted {
                    at: sw,
                    code: 0x0602_0000
                }
            );
            assert_eq!(send, None, "an abort is not answered");
            assert_eq!(
                error.to_string(),
                "SDO 0x6041:00 aborted: object does not exist (0x06020000)"
            );
        }
        e => panic!("{e:?}"),
    }
    assert!(!c.busy());
    assert_eq!(
        abort_name(0x0800_0022),
        "data cannot be transferred or stored because of the present device state"
    );
    assert_eq!(abort_name(0x0503_0000), "toggle bit not alternated");
    assert_eq!(abort_name(0x1234_5678), "unknown abort code");
}

fn role() -> ProfileRole {
    let mut r = ProfileRole::new(ProfileKind::Cia402, "EPOS4", 1, 200.0);
    // 100000 increments per joint turn: 2π rad is 100000.
    r.encoder_increments = Some(100_000);
    r.rated_torque_mnm = Some(1000);
    r
}

#[test]
fn pdos() {
    let mut c = Codec::new(&role(), 1000.0).expect("codec");
    c.cw = od::cw::ENABLE_OPERATION;
    let mut v = Vec::new();
    c.command(
        &Motion {
            q_rad: TAU,
            ..Motion::default()
        },
        &mut |f| v.push(f),
    )
    .expect("command");
    assert_eq!(bytes(v.first().copied()), (0x201, hex("0F 00 A0 86 01 00")));
    // TPDO1 [statusword, position actual] = [0x1237, 99990].
    match c.decode(&frame(0x181, "37 12 96 86 01 00")) {
        Decode::Feedback(fb) => {
            assert_eq!(fb.state, DriveState::Enabled);
            assert!((fb.position_rad - 99_990.0 / 100_000.0 * TAU).abs() < 1e-12);
        }
        d => panic!("{d:?}"),
    }
    assert_eq!(c.power_state(), Some(PowerState::OperationEnabled));
}

#[test]
fn emcy() {
    let e = Emcy::decode(&hex("10 23 02 00 00 00 00 00")).expect("emcy");
    assert_eq!((e.code, e.register), (0x2310, 0x02));
    assert_eq!(e.fault().name, "continuous over-current");
    assert_eq!(e.fault().class, DriveFaultCode::OverCurrent);
    assert_eq!(register_names(e.register).collect::<Vec<_>>(), ["current"]);
    assert_eq!(e.encode().to_vec(), hex("10 23 02 00 00 00 00 00"));
    let h = Emcy::decode(&hex("30 81 11 00 00 00 00 00")).expect("emcy");
    assert_eq!(h.code, 0x8130);
    assert_eq!(h.fault().name, "life guard / heartbeat error");
    assert_eq!(h.fault().class, DriveFaultCode::CommandTimeout);
    assert_eq!(
        register_names(h.register).collect::<Vec<_>>(),
        ["generic", "communication"]
    );
    assert_eq!(
        code_name(0x3210),
        ("DC-link over-voltage", DriveFaultCode::OverVoltage)
    );
    assert_eq!(code_name(0x3220).1, DriveFaultCode::UnderVoltage);
    assert_eq!(code_name(0x4310).1, DriveFaultCode::OverTemperature);
    assert_eq!(code_name(0x7305).1, DriveFaultCode::EncoderFault);
    // Not named exactly: by its group.
    assert_eq!(
        code_name(0x5201),
        ("device hardware", DriveFaultCode::DriverFault)
    );
    assert_eq!(code_name(0xFF42).0, "device-specific");
    assert!(Emcy::decode(&hex("10 23")).is_none());
    assert!(
        Emcy::decode(&hex("00 00 00 00 00 00 00 00"))
            .expect("reset")
            .is_reset()
    );
}

/// The published candumps: python canopen#167 (quick stop, then switch on disabled) and
/// ros2_canopen#298 (a fault right after enable, reset and re-enabled).
#[test]
fn published_candumps() {
    let words = |s: &str| {
        let b = hex(s);
        u16::from_le_bytes([b[0], b[1]])
    };
    assert_eq!(
        PowerState::of(words("17 16")),
        Some(PowerState::QuickStopActive)
    );
    assert_eq!(
        PowerState::of(words("40 06")),
        Some(PowerState::SwitchOnDisabled)
    );
    for (sw, state) in [
        ("37 06", PowerState::OperationEnabled),
        ("38 06", PowerState::Fault),
        ("70 06", PowerState::SwitchOnDisabled),
        ("31 06", PowerState::ReadyToSwitchOn),
        ("33 06", PowerState::SwitchedOn),
    ] {
        assert_eq!(PowerState::of(words(sw)), Some(state), "{sw}");
    }
    let e = Emcy::decode(&hex("01 52 80 00 00 00 70 08")).expect("emcy");
    assert_eq!((e.code, e.register), (0x5201, 0x80));
    assert_eq!(
        register_names(e.register).collect::<Vec<_>>(),
        ["manufacturer"]
    );
    // The quick stop RPDO of #167: a controlword-only RPDO1.
    let mut r = role();
    r.rpdo = Some(vec!["controlword".into(), "target_position".into()]);
    let mut c = Codec::new(&r, 1000.0).expect("codec");
    let mut v = Vec::new();
    c.quick_stop(&mut |f| v.push(f));
    assert_eq!(bytes(v.first().copied()).1[..2], hex("02 00"));
    // #298's fault reset: bit 7 set on top of the controlword (0x018F there; 0x80 here).
    c.state = Some(PowerState::Fault);
    v.clear();
    c.control(DriveCtrl::Enable, &mut |f| v.push(f));
    assert_eq!(bytes(v.first().copied()).1[..2], hex("80 00"));
}

/// The derived vectors recomputed without the profile's code: the command byte from its bit
/// fields (ccs in bits 7-5, 4 − n in bits 3-2, e and s) and the values with `to_le_bytes`.
#[test]
fn derived_vectors_recomputed_by_hand() {
    let expedited = |index: u16, sub: u8, v: &[u8]| {
        let mut d = vec![(1 << 5) | (((4 - v.len()) as u8) << 2) | 0b11];
        d.extend_from_slice(&index.to_le_bytes());
        d.push(sub);
        d.extend_from_slice(v);
        d.resize(8, 0);
        d
    };
    assert_eq!(
        expedited(0x6040, 0, &6u16.to_le_bytes()),
        hex("2B 40 60 00 06 00 00 00")
    );
    assert_eq!(expedited(0x6060, 0, &[8]), hex("2F 60 60 00 08 00 00 00"));
    assert_eq!(
        expedited(0x607A, 0, &100_000i32.to_le_bytes()),
        hex("23 7A 60 00 A0 86 01 00")
    );
    assert_eq!(
        expedited(0x60FF, 0, &(-5000i32).to_le_bytes()),
        hex("23 FF 60 00 78 EC FF FF")
    );
    assert_eq!(
        expedited(0x6071, 0, &250i16.to_le_bytes()),
        hex("2B 71 60 00 FA 00 00 00")
    );
    assert_eq!(
        expedited(0x1017, 0, &100u16.to_le_bytes()),
        hex("2B 17 10 00 64 00 00 00")
    );
    assert_eq!(
        expedited(0x1016, 1, &((0x7Fu32 << 16) | 200).to_le_bytes()),
        hex("23 16 10 01 C8 00 7F 00")
    );
    // Upload answer: scs 2, 4 − n = 2, e, s.
    assert_eq!((2 << 5) | (2 << 2) | 0b11, 0x4B);
    assert_eq!((2 << 5) | 0b11, 0x43);
    // Abort 0x06020000, little-endian.
    assert_eq!(0x0602_0000u32.to_le_bytes().to_vec(), hex("00 00 02 06"));
    // RPDO1 / TPDO1 by hand.
    let mut r = 0x000Fu16.to_le_bytes().to_vec();
    r.extend_from_slice(&100_000i32.to_le_bytes());
    assert_eq!(r, hex("0F 00 A0 86 01 00"));
    let mut t = 0x1237u16.to_le_bytes().to_vec();
    t.extend_from_slice(&99_990i32.to_le_bytes());
    assert_eq!(t, hex("37 12 96 86 01 00"));
    // EMCY: code LE, register.
    assert_eq!(0x2310u16.to_le_bytes().to_vec(), hex("10 23"));
    assert_eq!(0x8130u16.to_le_bytes().to_vec(), hex("30 81"));
    // 0x1237 & 0x6F == 0x27: operation enabled; 0x0640 & 0x4F == 0x40: switch on disabled.
    assert_eq!(
        (0x1237 & 0x6F, 0x0640 & 0x4F, 0x1617 & 0x6F),
        (0x27, 0x40, 0x07)
    );
}
