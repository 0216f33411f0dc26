//! The CiA 402 codec against its simulated drive: the start-up over SDO (and its failures),
//! each path of the power state machine (enable, fault during enable, fault reset, quick stop,
//! refusal to enable), heartbeats lost both ways, and segmented SDO round trips.

use super::nmt::NodeState;
use super::od::PowerState;
use super::sdo::{Address, SdoClient, SdoError, SdoEvent};
use super::*;
use crate::devices::profile::{ProfileKind, ProfileRole, SimDrive};

const MS: u64 = 1_000_000;

fn role() -> ProfileRole {
    let mut r = ProfileRole::new(ProfileKind::Cia402, "EPOS4", 3, 200.0);
    r.encoder_increments = Some(4096);
    r.rated_torque_mnm = Some(500);
    r.gear_ratio = Some(50.0);
    r
}

/// The gateway's calls in one cycle.
type Calls<'a> = dyn FnMut(&mut Codec, &mut dyn FnMut(Frame)) + 'a;

/// The gateway's codec and the drive on one simulated bus, 1 ms per cycle.
struct Bus {
    codec: Codec,
    sim: Sim,
    now_ns: u64,
    q: f64,
    qd: f64,
    /// Every frame the gateway sent.
    sent: Vec<Frame>,
    feedback: Option<Feedback>,
    /// The gateway sends its heartbeat.
    gateway_alive: bool,
    /// The drive is off (hears nothing, sends nothing) until then.
    off_until_ns: u64,
}

impl Bus {
    fn new(r: &ProfileRole) -> Bus {
        Bus {
            codec: Codec::new(r, 1000.0).expect("codec"),
            sim: Sim::new(r).expect("sim"),
            now_ns: MS,
            q: 0.3,
            qd: 0.0,
            sent: Vec::new(),
            feedback: None,
            gateway_alive: true,
            off_until_ns: 0,
        }
    }

    fn send_drive(&mut self, frames: Vec<Frame>) {
        for f in frames {
            self.sent.push(f);
            if self.now_ns >= self.off_until_ns && self.sim.accepts(f.id()) {
                let mut replies = Vec::new();
                self.sim
                    .on_frame(&f, self.now_ns, self.q, self.qd, &mut |r| replies.push(r));
                self.send_gateway(replies);
            }
        }
    }

    fn send_gateway(&mut self, frames: Vec<Frame>) {
        for f in frames {
            self.codec.clock(self.now_ns);
            if let Decode::Feedback(fb) = self.codec.decode(&f) {
                self.feedback = Some(fb);
            }
        }
    }

    /// One control cycle: `f` (the gateway's calls), then SYNC and the gateway's heartbeat,
    /// then 1 ms of the drive's time.
    fn cycle(&mut self, f: &mut Calls<'_>) {
        let mut v = Vec::new();
        f(&mut self.codec, &mut |x| v.push(x));
        self.codec.clock(self.now_ns);
        if let Some(s) = self.codec.bus_service() {
            v.push(nmt::sync_frame().expect("sync"));
            if self.gateway_alive && (self.now_ns / MS).is_multiple_of(s.heartbeat_period_ns / MS) {
                v.push(nmt::heartbeat_frame(s.heartbeat_node, NodeState::Operational).expect("hb"));
            }
        }
        self.send_drive(v);
        self.now_ns += MS;
        if self.now_ns < self.off_until_ns {
            return;
        }
        self.sim.step(self.now_ns, self.q, self.qd);
        let mut p = Vec::new();
        self.sim
            .periodic(self.now_ns, self.q, self.qd, &mut |x| p.push(x));
        self.send_gateway(p);
    }

    /// The start-up, as the gateway runs it (every 20 ms while pending); the cycles it took.
    fn configure(&mut self) -> usize {
        for k in 0..2000 {
            if self.codec.setup() != Setup::Pending {
                return k;
            }
            let due = k % 20 == 0;
            self.cycle(&mut |c, out| {
                if due {
                    c.configure(out)
                }
            });
        }
        panic!("not configured: {:?}", self.codec.setup());
    }

    /// Enable requests every 20 ms and a hold command each cycle, until Enabled.
    fn enable(&mut self, max_cycles: usize) -> Option<usize> {
        for k in 0..max_cycles {
            if self
                .feedback
                .is_some_and(|f| f.state == DriveState::Enabled)
            {
                return Some(k);
            }
            let q = self.q;
            self.cycle(&mut |c, out| {
                if k % 20 == 0 {
                    c.control(DriveCtrl::Enable, out);
                }
                let _ = c.command(
                    &Motion {
                        q_rad: q,
                        ..Motion::default()
                    },
                    out,
                );
            });
        }
        None
    }

    fn object(&self, index: u16, sub: u8) -> Vec<u8> {
        self.sim
            .object(Address { index, sub })
            .expect("object")
            .to_vec()
    }

    /// The controlwords the gateway's RPDOs carried, deduplicated in order.
    fn controlwords(&self) -> Vec<u16> {
        let mut v: Vec<u16> = Vec::new();
        for f in &self.sent {
            if f.id() == CanId::Standard(0x203) {
                let w = u16::from_le_bytes([f.data()[0], f.data()[1]]);
                if v.last() != Some(&w) {
                    v.push(w);
                }
            }
        }
        v
    }
}

fn u32_of(b: &[u8]) -> u32 {
    let mut w = [0; 4];
    w[..b.len()].copy_from_slice(b);
    u32::from_le_bytes(w)
}

#[test]
fn start_up_configures_the_drive_over_sdo() {
    let mut b = Bus::new(&role());
    let cycles = b.configure();
    assert_eq!(b.codec.setup(), Setup::Done);
    // 25 SDOs, one per 20 ms start-up call, plus the heartbeat that says Operational.
    assert!(cycles < 700, "{cycles} ms");
    // The first start-up frame (SYNCs and the gateway's heartbeat go out from the start).
    let first = b
        .sent
        .iter()
        .find(|f| !matches!(f.id().raw(), 0x080 | 0x77F))
        .expect("sent");
    assert_eq!((first.id().raw(), first.data()), (0x000, &[0x80, 3][..]));
    assert_eq!(u32_of(&b.object(0x1017, 0)), 100);
    assert_eq!(u32_of(&b.object(0x1016, 1)), (0x7F << 16) | 200);
    assert_eq!(u32_of(&b.object(0x6007, 0)), 1);
    assert_eq!(u32_of(&b.object(0x1400, 1)), 0x203);
    assert_eq!(u32_of(&b.object(0x1400, 2)), 1);
    assert_eq!(u32_of(&b.object(0x1600, 0)), 2);
    assert_eq!(u32_of(&b.object(0x1600, 1)), 0x6040_0010);
    assert_eq!(u32_of(&b.object(0x1600, 2)), 0x607A_0020);
    assert_eq!(u32_of(&b.object(0x1800, 1)), 0x183);
    assert_eq!(u32_of(&b.object(0x1A00, 1)), 0x6041_0010);
    assert_eq!(u32_of(&b.object(0x1A00, 2)), 0x6064_0020);
    assert_eq!(b.object(0x60C2, 1), [1]);
    assert_eq!(b.object(0x60C2, 2), [(-3i8) as u8]);
    assert_eq!(b.object(0x6061, 0), [8]);
    assert_eq!(b.sim.nmt_state(), NodeState::Operational);
    assert_eq!(b.sim.watchdog_ms(), Some(200.0));
    // Every start-up frame was an NMT command or an SDO request to node 3.
    assert!(
        b.sent
            .iter()
            .filter(|f| !matches!(f.id().raw(), 0x080 | 0x77F))
            .all(|f| matches!(f.id().raw(), 0x000 | 0x603))
    );
}

/// The two-process race (docs/drives.md, "On the wire"): the gateway's first SDOs go out
/// before the drive listens. Its boot-up restarts the start-up, which then completes.
#[test]
fn a_drive_that_boots_after_the_first_sdo_is_configured_on_its_boot_up() {
    let mut b = Bus::new(&role());
    b.off_until_ns = 150 * MS;
    b.configure();
    assert_eq!(b.codec.setup(), Setup::Done);
    let pre_ops: Vec<usize> = b
        .sent
        .iter()
        .enumerate()
        .filter(|(_, f)| f.id().raw() == 0 && f.data() == [0x80, 3])
        .map(|(k, _)| k)
        .collect();
    // Sent once unheard, once after the boot-up.
    assert_eq!(pre_ops.len(), 2, "{pre_ops:?}");
    let writes_1017 = b
        .sent
        .iter()
        .filter(|f| f.id().raw() == 0x603 && f.data()[..4] == [0x2B, 0x17, 0x10, 0])
        .count();
    assert_eq!(writes_1017, 2);
    assert_eq!(u32_of(&b.object(0x1017, 0)), 100);
    assert_eq!(b.sim.nmt_state(), NodeState::Operational);

    // Without a boot-up (the drive was on, one frame was lost): the timed-out SDO is sent
    // again, SDO_RETRIES times at most.
    let mut b = Bus::new(&role());
    b.off_until_ns = 30 * MS;
    b.sim.periodic(MS, 0.0, 0.0, &mut |_| {}); // booted while nobody listened
    b.configure();
    assert_eq!(b.codec.setup(), Setup::Done);
    let writes_1017 = b
        .sent
        .iter()
        .filter(|f| f.id().raw() == 0x603 && f.data()[..4] == [0x2B, 0x17, 0x10, 0])
        .count();
    assert_eq!(writes_1017, 2, "one unheard, one retry");
}

#[test]
fn start_up_failures_name_the_object_and_the_abort() {
    let mut b = Bus::new(&role());
    b.sim.abort_next(
        Address {
            index: 0x1600,
            sub: 1,
        },
        0x0604_0041,
    );
    b.configure();
    let Setup::Failed(why) = b.codec.setup() else {
        panic!("{:?}", b.codec.setup());
    };
    assert!(why.contains("RPDO1"), "{why}");
    assert!(why.contains("0x1600:01"), "{why}");
    assert!(why.contains("object cannot be mapped to the PDO"), "{why}");

    // A rated torque the drive does not have.
    let mut r = role();
    r.rated_torque_mnm = Some(500);
    let mut b = Bus::new(&r);
    b.sim = {
        let mut other = r.clone();
        other.rated_torque_mnm = Some(800);
        Sim::new(&other).expect("sim")
    };
    b.configure();
    let Setup::Failed(why) = b.codec.setup() else {
        panic!("{:?}", b.codec.setup());
    };
    assert!(
        why.contains("0x6076") && why.contains("800") && why.contains("500"),
        "{why}"
    );

    // A drive that does not answer: the timeout names index:subindex.
    let mut b = Bus::new(&role());
    b.sim = Sim::new(&{
        let mut r = role();
        r.id = 4;
        r
    })
    .expect("sim");
    b.configure();
    let Setup::Failed(why) = b.codec.setup() else {
        panic!("{:?}", b.codec.setup());
    };
    assert!(why.contains("0x1017:00 timed out"), "{why}");
    let writes_1017 = b
        .sent
        .iter()
        .filter(|f| f.id().raw() == 0x603 && f.data()[..4] == [0x2B, 0x17, 0x10, 0])
        .count();
    assert_eq!(writes_1017, 1 + usize::from(SDO_RETRIES));
}

#[test]
fn enable_runs_0x06_0x07_0x0f_each_on_its_state() {
    let mut b = Bus::new(&role());
    b.configure();
    assert_eq!(b.sim.power_state(), PowerState::SwitchOnDisabled);
    let k = b.enable(200).expect("enabled");
    assert!(k <= 80, "{k} cycles");
    assert_eq!(b.sim.power_state(), PowerState::OperationEnabled);
    assert_eq!(b.controlwords(), [0x06, 0x07, 0x0F]);
    // Enabled where it stands: the first CSP target is the actual position.
    let inc = (0.3 * 4096.0 * 50.0 / std::f64::consts::TAU).round() as i32;
    let last = b
        .sent
        .iter()
        .rev()
        .find(|f| f.id().raw() == 0x203)
        .expect("rpdo");
    assert_eq!(
        i32::from_le_bytes(last.data()[2..6].try_into().expect("4")),
        inc
    );
    // Holding: at its own position the drive's torque is that of half an increment at most.
    let tau = b.sim.step(b.now_ns, b.q, 0.0);
    let half = 0.5 * std::f64::consts::TAU / (4096.0 * 50.0);
    let bound = sim::POS_GAIN * sim::VEL_GAIN * 50.0 * 50.0 * half;
    assert!(tau.abs() <= bound, "{tau} > {bound}");
    // Disable: 0x00, switch on disabled.
    b.cycle(&mut |c, out| c.control(DriveCtrl::Disable, out));
    b.cycle(&mut |_, _| {});
    assert_eq!(b.sim.power_state(), PowerState::SwitchOnDisabled);
    assert_eq!(b.feedback.map(|f| f.state), Some(DriveState::Disabled));
}

/// Enabled with no set-point sent before (the targets of the disabled RPDOs are 0, the joint
/// at 0.3 rad): the jump to the actual position is not a speed, and the drive holds.
#[test]
fn the_first_target_of_an_enable_is_not_interpolated_from_the_disabled_ones() {
    let mut b = Bus::new(&role());
    b.configure();
    for k in 0..200 {
        if b.sim.power_state() == PowerState::OperationEnabled {
            break;
        }
        b.cycle(&mut |c, out| {
            if k % 20 == 0 {
                c.control(DriveCtrl::Enable, out);
            }
        });
    }
    assert_eq!(b.sim.power_state(), PowerState::OperationEnabled);
    let tau = b.sim.step(b.now_ns, b.q, 0.0);
    let half = 0.5 * std::f64::consts::TAU / (4096.0 * 50.0);
    let bound = sim::POS_GAIN * sim::VEL_GAIN * 50.0 * 50.0 * half;
    assert!(tau.abs() <= bound, "{tau} > {bound}");
}

#[test]
fn fault_during_enable_then_reset_on_the_rising_edge() {
    let mut b = Bus::new(&role());
    b.configure();
    // Into Switched on (0x06, then 0x07: one step per SYNC), then the drive faults.
    for _ in 0..2 {
        b.cycle(&mut |c, out| c.control(DriveCtrl::Enable, out));
    }
    assert_eq!(b.sim.power_state(), PowerState::SwitchedOn);
    b.sim.inject_fault(DriveFaultCode::OverCurrent);
    b.cycle(&mut |_, _| {});
    b.cycle(&mut |_, _| {});
    let fb = b.feedback.expect("feedback");
    assert_eq!(fb.state, DriveState::Fault);
    let fault = fb.fault.expect("fault");
    assert_eq!(
        (fault.code, fault.class),
        (0x2310, DriveFaultCode::OverCurrent)
    );
    assert_eq!(fault.name, "continuous over-current");
    // Enable again: the fault reset edge first, then the sequence.
    b.sent.clear();
    assert!(b.enable(300).is_some());
    assert_eq!(b.controlwords()[..2], [0x80, 0x06]);
    assert_eq!(b.sim.power_state(), PowerState::OperationEnabled);
    // From 0x0F, 0x80 is a rising edge already.
    b.sim.inject_fault(DriveFaultCode::OverTemperature);
    b.cycle(&mut |_, _| {});
    b.cycle(&mut |_, _| {});
    b.sent.clear();
    b.cycle(&mut |c, out| c.control(DriveCtrl::ClearFault, out));
    assert_eq!(b.controlwords(), [0x80]);
    assert_eq!(b.sim.power_state(), PowerState::SwitchOnDisabled);
    // A fault while bit 7 is still set needs a new edge: 0x00 first, then 0x80.
    b.sim.inject_fault(DriveFaultCode::OverTemperature);
    b.cycle(&mut |_, _| {});
    b.cycle(&mut |c, out| c.control(DriveCtrl::ClearFault, out));
    assert_eq!(b.sim.power_state(), PowerState::Fault);
    b.cycle(&mut |c, out| c.control(DriveCtrl::ClearFault, out));
    assert_eq!(b.controlwords(), [0x80, 0x00, 0x80]);
    assert_eq!(b.sim.power_state(), PowerState::SwitchOnDisabled);
}

#[test]
fn quick_stop_and_back() {
    let mut b = Bus::new(&role());
    b.configure();
    b.enable(200).expect("enabled");
    b.cycle(&mut |c, out| c.quick_stop(out));
    b.cycle(&mut |_, _| {});
    assert_eq!(b.sim.power_state(), PowerState::QuickStopActive);
    assert_eq!(b.feedback.map(|f| f.state), Some(DriveState::Disabled));
    // Braking on its own: the torque opposes the motion.
    assert!(b.sim.step(b.now_ns, b.q, 1.0) < 0.0);
    // Enable from quick stop: disable voltage first, then the sequence.
    b.sent.clear();
    assert!(b.enable(200).is_some());
    assert_eq!(b.controlwords()[..2], [0x00, 0x06]);
}

#[test]
fn a_drive_refusing_to_enable_is_a_fault_naming_its_state() {
    let mut b = Bus::new(&role());
    b.configure();
    b.sim.refuse_enable(true);
    assert_eq!(b.enable(1000), None);
    let fb = b.feedback.expect("feedback");
    assert_eq!(fb.state, DriveState::Fault);
    assert_eq!(
        fb.fault.map(|f| f.name),
        Some("enable timed out in Switched on")
    );
    // Disable clears it.
    b.cycle(&mut |c, out| c.control(DriveCtrl::Disable, out));
    b.cycle(&mut |_, _| {});
    assert_eq!(b.feedback.map(|f| f.state), Some(DriveState::Disabled));
}

#[test]
fn the_drives_heartbeat_lost_while_operational() {
    let mut b = Bus::new(&role());
    b.configure();
    b.enable(200).expect("enabled");
    b.sim.stop_heartbeat(true);
    let mut lost_at = None;
    for k in 0..500 {
        b.cycle(&mut |_, _| {});
        if b.feedback.is_some_and(|f| f.state == DriveState::Fault) {
            lost_at = Some(k);
            break;
        }
    }
    let k = lost_at.expect("lost");
    // Three periods of 100 ms after the last heartbeat (which may be up to 100 ms old).
    assert!((200..=301).contains(&k), "{k} ms");
    let f = b.feedback.and_then(|f| f.fault).expect("fault");
    assert_eq!((f.code, f.class), (0x8130, DriveFaultCode::CommandTimeout));
}

#[test]
fn the_gateways_heartbeat_lost_faults_the_drive() {
    let mut b = Bus::new(&role());
    b.configure();
    b.enable(200).expect("enabled");
    b.gateway_alive = false;
    for _ in 0..260 {
        b.cycle(&mut |_, _| {});
    }
    assert_eq!(b.sim.power_state(), PowerState::Fault);
    let f = b.feedback.and_then(|f| f.fault).expect("fault");
    assert_eq!(f.code, 0x8130);
    assert_eq!(f.name, "life guard / heartbeat error");
    assert_eq!(
        b.sim.state(),
        (DriveState::Fault, DriveFaultCode::CommandTimeout)
    );
}

/// An SDO client talking to the simulated drive's server directly.
fn transfer(sim: &mut Sim, c: &mut SdoClient, first: Frame) -> SdoEvent {
    let mut next = Some(first);
    for _ in 0..64 {
        let f = next.take().expect("a frame");
        let mut replies = Vec::new();
        sim.on_frame(&f, 0, 0.0, 0.0, &mut |r| replies.push(r));
        let r = replies.first().expect("an answer");
        match c.on_frame(r, 0) {
            SdoEvent::Send(f) => next = Some(f),
            e => return e,
        }
    }
    panic!("no end");
}

#[test]
fn segmented_round_trips() {
    let mut sim = Sim::new(&role()).expect("sim");
    let mut c = SdoClient::new(3, MS);
    let name = Address {
        index: 0x1008,
        sub: 0,
    };
    let f = c.upload(name, 0).expect("idle");
    match transfer(&mut sim, &mut c, f) {
        SdoEvent::Done { data, .. } => assert_eq!(data.bytes(), sim::DEVICE_NAME.as_bytes()),
        e => panic!("{e:?}"),
    }
    // Lengths around the 7-byte segments: 5 (one segment), 7, 8, 14, 15, 32.
    let user = Address {
        index: 0x2100,
        sub: 0,
    };
    for n in [5usize, 7, 8, 14, 15, 32] {
        let data: Vec<u8> = (0..n as u8).map(|i| i.wrapping_mul(37) ^ 0x5A).collect();
        let f = c.download(user, &data, 0).expect("idle");
        assert_eq!(f.data()[0], 0x21, "segmented initiate, size indicated");
        assert_eq!(u32_of(&f.data()[4..8]) as usize, n);
        assert!(matches!(
            transfer(&mut sim, &mut c, f),
            SdoEvent::Done { .. }
        ));
        assert_eq!(sim.object(user).expect("object"), &data[..]);
        let f = c.upload(user, 0).expect("idle");
        match transfer(&mut sim, &mut c, f) {
            SdoEvent::Done { data: d, .. } => assert_eq!(d.bytes(), &data[..], "{n}"),
            e => panic!("{e:?}"),
        }
    }
    // The segments: toggles 0, 1, 0, …, 7-n in bits 3-1, c on the last.
    let data = [1u8; 15];
    let mut seen = Vec::new();
    let mut next = Some(c.download(user, &data, 0).expect("idle"));
    while let Some(f) = next.take() {
        seen.push(f.data()[0]);
        let mut replies = Vec::new();
        sim.on_frame(&f, 0, 0.0, 0.0, &mut |r| replies.push(r));
        if let SdoEvent::Send(n) = c.on_frame(&replies[0], 0) {
            next = Some(n);
        }
    }
    assert_eq!(seen, [0x21, 0x00, 0x10, 0x0D]);
    assert!(c.upload(user, 0).is_ok());
    assert_eq!(c.download(user, &[1], 0), Err(sdo::StartError::Busy));
}

#[test]
fn sdo_aborts_and_timeouts() {
    let mut sim = Sim::new(&role()).expect("sim");
    let mut c = SdoClient::new(3, 10 * MS);
    let aborted = |e: SdoEvent| match e {
        SdoEvent::Failed {
            error: SdoError::Aborted { code, .. },
            ..
        } => code,
        e => panic!("{e:?}"),
    };
    let at = |index, sub| Address { index, sub };
    let f = c.upload(at(0x6099, 0), 0).expect("idle");
    assert_eq!(aborted(transfer(&mut sim, &mut c, f)), 0x0602_0000);
    let f = c.upload(at(0x1016, 9), 0).expect("idle");
    assert_eq!(aborted(transfer(&mut sim, &mut c, f)), 0x0609_0011);
    let f = c.download(at(0x6041, 0), &[0, 0], 0).expect("idle");
    assert_eq!(aborted(transfer(&mut sim, &mut c, f)), 0x0601_0002);
    let f = c.download(at(0x6040, 0), &[0, 0, 0, 0], 0).expect("idle");
    assert_eq!(aborted(transfer(&mut sim, &mut c, f)), 0x0607_0010);
    // Mapping while the PDO is valid: the present device state.
    let f = c
        .download(at(0x1600, 1), &0x6040_0010u32.to_le_bytes(), 0)
        .expect("idle");
    assert_eq!(aborted(transfer(&mut sim, &mut c, f)), 0x0800_0022);
    // A timeout names index:subindex, and the client aborts at the server.
    c.upload(at(0x6041, 0), 0).expect("idle");
    assert_eq!(c.poll(5 * MS), SdoEvent::None);
    match c.poll(11 * MS) {
        SdoEvent::Failed { error, send } => {
            assert_eq!(error.to_string(), "SDO 0x6041:00 timed out");
            let f = send.expect("abort");
            assert_eq!(f.data(), [0x80, 0x41, 0x60, 0x00, 0x00, 0x00, 0x04, 0x05]);
        }
        e => panic!("{e:?}"),
    }
    assert!(!c.busy());
}

#[test]
fn mode_cannot_change_while_enabled() {
    let mut b = Bus::new(&role());
    b.configure();
    b.enable(200).expect("enabled");
    let mut c = SdoClient::new(3, MS);
    let f = c
        .download(
            Address {
                index: 0x6060,
                sub: 0,
            },
            &[9],
            0,
        )
        .expect("idle");
    match transfer(&mut b.sim, &mut c, f) {
        SdoEvent::Failed { error, .. } => assert!(
            error.to_string().contains("present device state"),
            "{error}"
        ),
        e => panic!("{e:?}"),
    }
}

#[test]
fn scaling_and_the_bus_budget() {
    let mut r = role();
    r.rpdo = Some(vec![
        "controlword".into(),
        "target_position".into(),
        "torque_offset".into(),
    ]);
    r.tpdo = Some(vec![
        "statusword".into(),
        "position_actual".into(),
        "torque_actual".into(),
    ]);
    let mut c = Codec::new(&r, 500.0).expect("codec");
    let mut v = Vec::new();
    // 1 rad at gear 50, 4096 increments: 32595.0 increments; 2.5 N·m at the joint is 0.05 N·m
    // at the motor, 100 ‰ of 0.5 N·m.
    c.command(
        &Motion {
            q_rad: 1.0,
            tau_nm: 2.5,
            ..Motion::default()
        },
        &mut |f| v.push(f),
    )
    .expect("command");
    let d = v[0].data();
    assert_eq!(d.len(), 8);
    let inc = (4096.0 * 50.0 / std::f64::consts::TAU).round() as i32;
    assert_eq!(i32::from_le_bytes(d[2..6].try_into().expect("4")), inc);
    assert_eq!(i16::from_le_bytes([d[6], d[7]]), 100);
    // The feedback back: 0x0237, 4096·50 increments (one joint turn), 200 ‰ = 5 N·m.
    let mut tp = Vec::new();
    tp.extend_from_slice(&0x0237u16.to_le_bytes());
    tp.extend_from_slice(&(4096 * 50i32).to_le_bytes());
    tp.extend_from_slice(&200i16.to_le_bytes());
    match c.decode(&Frame::new(CanId::Standard(0x183), &tp).expect("frame")) {
        Decode::Feedback(fb) => {
            assert!((fb.position_rad - std::f64::consts::TAU).abs() < 1e-9);
            assert!((fb.torque_nm - 5.0).abs() < 1e-9);
        }
        d => panic!("{d:?}"),
    }
    // A short TPDO is refused.
    assert_eq!(
        c.decode(&Frame::new(CanId::Standard(0x183), &tp[..6]).expect("frame")),
        Decode::Bad(crate::devices::profile::BadFrame::WrongLength {
            expected: 8,
            got: 6
        })
    );
    // 0x60C2 at 500 Hz: 2 ms.
    assert_eq!(c.s.interpolation(), (2, -3));
    let t = c.traffic();
    assert_eq!(t.per_cycle_tx[0].len, 8);
    assert_eq!(t.per_cycle_rx[0].len, 8);
    assert_eq!(c.bus_traffic()[0].1.len, 0);
}

#[test]
fn config_mistakes_are_refused() {
    let bad = |f: &dyn Fn(&mut ProfileRole)| {
        let mut r = role();
        f(&mut r);
        Codec::new(&r, 1000.0).expect_err("refused").to_string()
    };
    assert!(bad(&|r| r.id = 0).contains("1..=127"));
    assert!(bad(&|r| r.id = 128).contains("1..=127"));
    assert!(bad(&|r| r.encoder_increments = None).contains("encoder_increments"));
    assert!(bad(&|r| r.rated_torque_mnm = None).contains("rated_torque_mnm"));
    assert!(bad(&|r| r.control_mode = Some("pp".into())).contains("csp, csv or cst"));
    assert!(bad(&|r| r.gateway_node = Some(3)).contains("gateway_node"));
    assert!(
        bad(&|r| r.rpdo = Some(vec!["target_position".into()]))
            .contains("must start with controlword")
    );
    assert!(
        bad(&|r| r.tpdo = Some(vec![
            "statusword".into(),
            "position_actual".into(),
            "velocity_actual".into()
        ]))
        .contains("at most 8")
    );
    assert!(bad(&|r| r.tpdo = Some(vec!["speed".into()])).contains("not one of"));
    assert!(
        Codec::new(&role(), 20.0).is_err(),
        "0x60C2 cannot carry 50 ms in 0.1 ms"
    );
    assert!(
        crate::devices::profile::build(&role(), true).is_err(),
        "classic CAN only"
    );
}
