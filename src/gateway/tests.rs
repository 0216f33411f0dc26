//! The gateway core driven by scripted inputs: no simulated physics, no threads, no clock.
//! A scripted device side (the shipped config's sensors and drives, encoded with
//! [`SensorEncoder`]) sends every stream each millisecond; the drives report what the test
//! decides. The outbox of each input is decoded and inspected.

use std::path::Path;
use std::sync::Arc;

use super::*;
use crate::can::{BusError, Frame};
use crate::devices::sim_side::{CommandDecoder, DecodedCommand as Command};
use crate::devices::{DriveCtrl, DriveFaultCode, DriveState, DriveStatus, NmtState};
use crate::harness::sensor_encoder::SensorEncoder;
use crate::safety::StopCategory;

const MS: u64 = 1_000_000;

/// The gateway and a scripted device side on the shipped default config.
struct Script {
    gw: Gateway,
    sensors: SensorEncoder,
    commands: CommandDecoder,
    /// What each drive reports.
    drive: Vec<DriveState>,
    /// Whether the E-stop is pressed.
    estop: bool,
    now_ns: u64,
    out: Outbox,
}

impl Script {
    fn new() -> Script {
        Script::edited(|t| t)
    }

    /// The script on the default config's text as `edit` changes it.
    fn edited(edit: impl Fn(String) -> String) -> Script {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let path = root.join("config/gateway.toml");
        let text = edit(std::fs::read_to_string(&path).expect("read"));
        let loaded = crate::config::parse(&text, &path).expect("config");
        let db = loaded.database().expect("dbc");
        let model: Arc<dyn RobotModel> =
            Arc::from(loaded.file.model.build(loaded.base_dir()).expect("model"));
        let config = crate::config::validate(&loaded).expect("valid");
        let gw = Gateway::new(&config, &db, model).expect("gateway");
        let n = gw.dof();
        Script {
            gw,
            sensors: SensorEncoder::new(&loaded.file.roles(), &db).expect("sensors"),
            commands: CommandDecoder::new(&loaded.file.roles(), &db).expect("commands"),
            drive: vec![DriveState::Disabled; n],
            estop: false,
            now_ns: 1_000 * MS,
            out: Outbox::new(),
        }
    }

    /// Hands one input to the gateway; returns the commands it handed out, decoded.
    fn input(&mut self, input: &Input) -> Vec<Command> {
        self.out.clear();
        let _ = self.gw.handle(input, self.now_ns, &mut self.out);
        let mut cmds = Vec::new();
        for (bus, f) in self.out.frames() {
            if let Some(Ok(c)) = self.commands.decode(*bus, f) {
                cmds.push(c);
            }
        }
        cmds
    }

    fn frame(&mut self, f: Frame) -> Vec<Command> {
        self.frame_at(f, self.now_ns)
    }

    /// A frame that reached the bus at `t_rx_ns`, handed in now.
    fn frame_at(&mut self, f: Frame, t_rx_ns: u64) -> Vec<Command> {
        let bus = self.gw.devices().rx_bus(f.id()).unwrap_or(0);
        let event = BusEvent::Frame(f.with_timestamp(t_rx_ns));
        self.input(&Input::Frame { bus, event })
    }

    /// Every sensor and drive stream once, as a healthy robot at rest sends them.
    fn sensor_frames(&mut self) -> Vec<Frame> {
        let s = &mut self.sensors;
        let mut v = Vec::new();
        for j in 0..self.drive.len() {
            v.extend(s.encoder(j, 0).ok());
            v.extend(s.joint_torque(j, 0.0).ok());
            let status = DriveStatus {
                joint: j,
                state: self.drive[j],
                fault: DriveFaultCode::None,
                position_rad: 0.0,
                velocity_rad_s: 0.0,
                current_a: Some(0.0),
                torque_nm: None,
                vendor_fault: None,
                temperature_c: Some(30.0),
                t_ns: 0,
            };
            v.extend(s.drive_status(&status).ok());
        }
        // At rest at q = 0 the book's arm's links point along x, gravity along −y (§5.4):
        // the IMU reads +y, as its plausibility check (gateway/imu.rs) expects.
        v.extend(s.imu_accel([0.0, 9.81, 0.0]).ok());
        v.extend(s.imu_gyro([0.0; 3]).ok());
        v.extend(s.imu_mag([20.0, 0.0, -40.0]).ok());
        if let Ok(ft) = s.ft(0, [0.0; 3], [0.0; 3]) {
            v.extend(ft);
        }
        v.extend(s.estop(self.estop).ok());
        v.extend(s.distance(5.0, 0.0, true).ok());
        for node in 0..2 {
            v.extend(s.heartbeat(node, NmtState::Operational).ok());
        }
        v
    }

    /// One millisecond: every stream, then a tick. Returns the tick's commands, and lets each
    /// drive that was asked to enable report Enabled from the next millisecond on.
    fn ms(&mut self) -> Vec<Command> {
        self.now_ns += MS;
        let frames = self.sensor_frames();
        let mut from_frames = Vec::new();
        for f in frames {
            from_frames.extend(self.frame(f));
        }
        let mut cmds = self.input(&Input::Tick);
        cmds.extend(from_frames);
        for c in &cmds {
            if let Command::Control {
                joint,
                ctrl: Some(DriveCtrl::Enable),
                ..
            } = *c
            {
                self.drive[joint] = DriveState::Enabled;
            }
            if let Command::Control {
                joint,
                ctrl: Some(DriveCtrl::Disable),
                ..
            } = *c
            {
                self.drive[joint] = DriveState::Disabled;
            }
        }
        cmds
    }

    fn run_until_running(&mut self) -> u64 {
        for k in 0..2000 {
            self.ms();
            if matches!(self.gw.phase(), Phase::Running { .. }) {
                return k;
            }
        }
        panic!(
            "not running after 2 s: {:?}",
            self.gw.startup_blocker(self.now_ns)
        );
    }
}

fn is_motion(c: &Command) -> bool {
    matches!(c, Command::Drive { .. })
}

fn is_ctrl(c: &Command, want: DriveCtrl) -> bool {
    matches!(c, Command::Control { ctrl: Some(x), .. } if *x == want)
}

#[test]
fn start_up_enables_only_after_the_healthy_interval_and_moves_only_once_every_drive_is_enabled() {
    let mut s = Script::new();
    // Without any input, only disable frames (and the heartbeat) leave.
    let first = s.input(&Input::Tick);
    assert!(
        first.iter().any(|c| is_ctrl(c, DriveCtrl::Disable)),
        "{first:?}"
    );
    assert!(!first.iter().any(is_motion));
    // Hold joint 1's drive back: it never reports Enabled.
    let mut enable_at = None;
    let mut motion_before_all_enabled = 0;
    for k in 0..1500u64 {
        let cmds = s.ms();
        s.drive[1] = DriveState::Disabled;
        if enable_at.is_none() && cmds.iter().any(|c| is_ctrl(c, DriveCtrl::Enable)) {
            enable_at = Some(k);
            let enabled: Vec<usize> = cmds
                .iter()
                .filter_map(|c| match c {
                    Command::Control {
                        joint,
                        ctrl: Some(DriveCtrl::Enable),
                        ..
                    } => Some(*joint),
                    _ => None,
                })
                .collect();
            assert_eq!(enabled, vec![0, 1], "an enable frame for every joint");
        }
        // Holding (tracking the current pose) while enabling sends commands; a trajectory
        // never starts while a drive is not Enabled.
        if cmds.iter().any(is_motion) && matches!(s.gw.phase(), Phase::Running { .. }) {
            motion_before_all_enabled += 1;
        }
    }
    let at = enable_at.expect("the drives are enabled");
    // The default healthy interval is 500 ms (config/gateway.toml [safety]).
    assert!((400..700).contains(&at), "enabled after {at} ms");
    assert!(
        matches!(s.gw.phase(), Phase::Enabling { .. }),
        "{:?}",
        s.gw.phase()
    );
    assert_eq!(motion_before_all_enabled, 0);
    let blocker = s.gw.startup_blocker(s.now_ns).expect("a blocker");
    assert!(blocker.contains("joint 2"), "{blocker}");
    // Let joint 1 report Enabled: the trajectory starts, and every tick commands both joints.
    s.drive[1] = DriveState::Enabled;
    s.ms();
    s.ms();
    assert!(
        matches!(s.gw.phase(), Phase::Running { .. }),
        "{:?}",
        s.gw.phase()
    );
    let cmds = s.ms();
    assert_eq!(cmds.iter().filter(|c| is_motion(c)).count(), 2, "{cmds:?}");
    assert_eq!(s.gw.metrics().stop_latency_ns.len(), 0);
}

#[test]
fn a_stop_decided_on_a_frame_leaves_in_that_frames_outbox() {
    let mut s = Script::new();
    s.run_until_running();
    s.estop = true;
    s.now_ns += 300_000;
    let f = s.sensors.estop(true).expect("frame");
    let cmds = s.frame(f);
    let stop = s.gw.supervisor().stops().first().copied().expect("a stop");
    assert_eq!(stop.cause.class, FaultClass::EStop);
    assert!(
        !cmds.is_empty(),
        "the stop frames leave with the E-stop frame itself"
    );
    if stop.category == StopCategory::Cat0 {
        assert!(
            cmds.iter().all(|c| is_ctrl(c, DriveCtrl::Disable)),
            "{cmds:?}"
        );
    }
    assert!(matches!(s.gw.phase(), Phase::Stopped { .. }));
    assert_eq!(s.gw.metrics().stop_latency_ns.len(), 1);
}

#[test]
fn a_bus_that_refuses_a_frame_stops_the_robot_and_the_frame_is_not_counted_as_sent() {
    let mut s = Script::new();
    s.run_until_running();
    let cmds = s.ms();
    assert!(cmds.iter().any(is_motion));
    let (bus, frame) = s.out.frames()[0];
    let before = s.gw.metrics().buses[bus];
    let refused = Input::TxRefused {
        bus,
        frame,
        kind: TxErrorKind::TxQueueFull,
    };
    let reaction = s.input(&refused);
    let after = s.gw.metrics().buses[bus];
    // The refused frame is taken off the sent count; the stop's own frames are added.
    let handed = s.out.frames().iter().filter(|(b, _)| *b == bus).count() as u64;
    assert_eq!(
        (after.tx + 1, after.tx_full),
        (before.tx + handed, before.tx_full + 1)
    );
    let stop = s.gw.supervisor().stops().first().copied().expect("a stop");
    assert_eq!(stop.cause.class, FaultClass::TxQueueFull);
    assert!(!reaction.is_empty(), "the stop's frames leave at once");
    // A link that is down is counted, but is no congestion: the bus-off path reports it.
    let mut s = Script::new();
    s.run_until_running();
    s.ms();
    let (bus, frame) = s.out.frames()[0];
    s.input(&Input::TxRefused {
        bus,
        frame,
        kind: TxErrorKind::Other,
    });
    assert!(s.gw.supervisor().stops().is_empty());
}

#[test]
fn a_reset_is_refused_while_running_and_accepted_after_a_stop_once_the_fault_clears() {
    let mut s = Script::new();
    s.gw.set_wait_for_reset(true);
    s.run_until_running();
    assert!(s.gw.handle(&Input::Reset, s.now_ns, &mut s.out).is_err());
    s.estop = true;
    s.ms();
    assert!(matches!(s.gw.phase(), Phase::Stopped { .. }));
    // Still pressed: refused; the run waits for the operator instead of ending.
    for _ in 0..400 {
        s.ms();
    }
    assert!(matches!(s.gw.phase(), Phase::Stopped { .. }));
    assert!(s.gw.handle(&Input::Reset, s.now_ns, &mut s.out).is_err());
    s.estop = false;
    for _ in 0..10 {
        s.ms();
    }
    s.gw.handle(&Input::Reset, s.now_ns, &mut s.out)
        .expect("reset accepted");
    assert_eq!(s.gw.phase(), Phase::Resetting);
    s.run_until_running();
    assert_eq!(s.gw.stops_since_reset().len(), 0);
}

#[test]
fn a_shutdown_holds_then_disables_and_ends() {
    let mut s = Script::new();
    s.run_until_running();
    s.input(&Input::Shutdown);
    let mut disabled = false;
    for _ in 0..600 {
        let cmds = s.ms();
        disabled |= cmds.iter().any(|c| is_ctrl(c, DriveCtrl::Disable));
        if s.gw.phase() == Phase::Done {
            break;
        }
    }
    assert_eq!(s.gw.phase(), Phase::Done);
    assert!(disabled);
    assert!(!s.gw.ended_by_stop());
    // Done: nothing but the heartbeat leaves.
    assert!(
        s.ms()
            .iter()
            .all(|c| matches!(c, Command::GatewayHeartbeat { .. }))
    );
}

#[test]
fn a_bus_off_error_frame_stops_at_once() {
    let mut s = Script::new();
    s.run_until_running();
    let event = BusEvent::Error(BusError::bus_off().with_timestamp(s.now_ns));
    let cmds = s.input(&Input::Frame { bus: 0, event });
    let stop = s.gw.supervisor().stops().first().copied().expect("a stop");
    assert_eq!(stop.cause.class, FaultClass::BusOff);
    assert!(!cmds.is_empty());
    assert_eq!(s.gw.metrics().buses[0].errors, 1);
}

/// The default config holding its start pose (nothing commanded to move, so a silent or
/// frozen encoder is judged by its age alone).
fn holding() -> Script {
    Script::edited(|t| {
        let i = t.find("[trajectory]").expect("trajectory");
        let j = t[i..].find("repeat = 1\n").expect("repeat") + i + "repeat = 1\n".len();
        format!("{}[trajectory]\nkind = \"hold\"\n{}", &t[..i], &t[j..])
    })
}

/// A stall of the gateway's own loop: for `stall_ms` the robot's frames reach the bus each
/// millisecond but nobody reads them; then they are handed in with their receive times and
/// the late tick runs, as the live loop does (with `rx_behind`, the receive path is still
/// behind: the late tick runs first, the frames come after it). Returns the stops.
fn stall(s: &mut Script, stall_ms: u64, rx_behind: bool) -> Vec<crate::safety::StopRecord> {
    let first_missed = s.now_ns + MS;
    let mut queued = Vec::new();
    for _ in 0..stall_ms {
        s.now_ns += MS;
        let t = s.now_ns;
        queued.extend(s.sensor_frames().into_iter().map(|f| (f, t)));
    }
    s.now_ns += 300_000;
    if !rx_behind {
        for (f, t) in queued.drain(..) {
            s.frame_at(f, t);
        }
    }
    s.input(&Input::Late {
        late_ns: s.now_ns - first_missed,
    });
    s.input(&Input::Tick);
    for (f, t) in queued {
        s.frame_at(f, t);
    }
    s.gw.supervisor().stops().to_vec()
}

/// A 5 ms (and a 15 ms) stall of the host, with the robot's fresh frames queued meanwhile,
/// is not a stop: the frames count from when they reached the bus and the late tick judges
/// ages at the deadline it was due. The same run goes on without a stop afterwards.
#[test]
fn a_host_stall_with_fresh_frames_queued_is_not_a_stop() {
    for (stall_ms, rx_behind) in [(5, false), (15, false), (5, true), (19, true)] {
        let mut s = holding();
        s.run_until_running();
        assert_eq!(stall(&mut s, stall_ms, rx_behind), vec![], "{stall_ms} ms");
        for _ in 0..100 {
            s.ms();
        }
        assert_eq!(s.gw.supervisor().stops(), &[], "{stall_ms} ms, after");
        assert!(matches!(s.gw.phase(), Phase::Running { .. }));
    }
}

/// A stall longer than the overrun tolerance (20 ms) is the loop's own fault, `loop_overrun`,
/// not stale input, even when the receive path is behind too and the newest frames the late
/// tick has are older than their bound.
#[test]
fn a_stall_past_the_overrun_tolerance_is_an_overrun_not_stale_input() {
    for rx_behind in [false, true] {
        let mut s = holding();
        s.run_until_running();
        let stops = stall(&mut s, 30, rx_behind);
        let classes: Vec<FaultClass> = stops.iter().map(|r| r.cause.class).collect();
        assert_eq!(classes, vec![FaultClass::LoopOverrun], "{stops:?}");
    }
}

/// 25 ms of silence from one encoder, with the loop on time and every other stream fresh, is
/// a stale stop on that encoder's stream, decided 20 ms (its bound: 20 cycles) after its last
/// frame, within a tick.
#[test]
fn silence_from_one_encoder_for_25_ms_is_a_stale_stop() {
    let mut s = holding();
    s.run_until_running();
    let enc0 = s.sensors.encoder(0, 0).expect("frame").id();
    let last = s.now_ns;
    for _ in 0..25 {
        s.now_ns += MS;
        for f in s.sensor_frames() {
            if f.id() != enc0 {
                s.frame(f);
            }
        }
        s.input(&Input::Tick);
    }
    let stop = *s.gw.supervisor().stops().first().expect("a stop");
    assert_eq!(stop.cause.class, FaultClass::Stale, "{stop:?}");
    let waited = stop.t_ns - last;
    assert!(
        (20 * MS..=22 * MS).contains(&waited),
        "stopped {waited} ns after"
    );
}
