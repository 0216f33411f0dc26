//! The simulated robot on the in-process bus, stepped by the test: drive protocol, encoder
//! frames against an independent integration of the model, the watchdog, and every fault kind
//! as it shows in the frames.

use std::path::Path;

use cangate::can::virtual_bus::VirtualBus;
use cangate::can::{BusEvent, Frame};
use cangate::clock::{Clock, ManualClock};
use cangate::config::{self, ConfigFile};
use cangate::dbc::{Database, Decoded, EncodeValue};
use cangate::devices::e2e::frame_crc;
use cangate::model::RobotModel;
use cangate::sim::fault::{Fault, InjectedFault, SimStream};
use cangate::sim::runner::{RunStats, VirtualPort, pump};
use cangate::sim::{SimOptions, SimRobot};

const MS: u64 = 1_000_000;

struct Rig {
    sim: SimRobot,
    db: Database,
    t: u64,
    /// Every frame the robot sent, with its emission time.
    frames: Vec<Frame>,
    dec: Decoded,
}

fn load() -> (ConfigFile, Database, Box<dyn RobotModel>) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    let l = config::load(&path).expect("config");
    let paths: Vec<_> = l.file.gateway.dbc.iter().map(|d| l.resolve(d)).collect();
    let db = Database::load(&paths, &Default::default()).expect("dbc");
    let model = l.file.model.build(l.base_dir()).expect("model");
    (l.file, db, model)
}

impl Rig {
    fn new(opts: SimOptions) -> Rig {
        let (cfg, db, model) = load();
        let sim = SimRobot::with_options(&cfg.sim_spec(), model, &db, 11, opts).expect("sim");
        let dec = db.new_decoded();
        let mut r = Rig {
            sim,
            db,
            t: 0,
            frames: Vec::new(),
            dec,
        };
        r.sim.step(0, &mut |_| {});
        r
    }

    fn frame(&self, msg: &str, vals: &[(&str, f64)]) -> Frame {
        let m = self.db.message_by_name(msg).expect("message");
        m.encode(vals.iter().map(|&(k, v)| (k, EncodeValue::Physical(v))))
            .expect("encode")
            .to_frame()
            .expect("frame")
    }

    fn control(&mut self, joint: usize, cmd: f64) {
        let j = joint + 1;
        let f = self.frame(
            &format!("DriveCtrl_J{j}"),
            &[
                (&format!("Command_J{j}"), cmd),
                (&format!("CtrlCounter_J{j}"), 0.0),
            ],
        );
        self.sim.on_frame(&f, self.t);
    }

    fn torque_cmd(&mut self, joint: usize, tff: f64) -> Frame {
        let j = joint + 1;
        let f = self.frame(
            &format!("DriveCmd_J{j}"),
            &[
                (&format!("PosCmd_J{j}"), 0.0),
                (&format!("VelCmd_J{j}"), 0.0),
                (&format!("Kp_J{j}"), 0.0),
                (&format!("Kd_J{j}"), 0.0),
                (&format!("TorqueFf_J{j}"), tff),
            ],
        );
        self.sim.on_frame(&f, self.t);
        f
    }

    /// Steps in 1 ms increments for `ms`, calling `each` before every step.
    fn run(&mut self, ms: u64, mut each: impl FnMut(&mut Rig)) {
        for _ in 0..ms {
            self.t += MS;
            each(self);
            let mut out = Vec::new();
            self.sim.step(self.t, &mut |f| out.push(f));
            self.frames.extend(out);
        }
    }

    /// (time, value of `signal`, out_of_range) of every frame of `msg`.
    fn values(&mut self, msg: &str, signal: &str) -> Vec<(u64, f64, bool)> {
        let m = self.db.message_by_name(msg).expect("message").clone();
        let i = m.signal_index(signal).expect("signal");
        let mut v = Vec::new();
        for f in self.frames.iter().filter(|f| f.id() == m.id) {
            m.decode(f.data(), &mut self.dec).expect("decode");
            let s = self.dec.get(i).expect("value");
            v.push((f.t_rx_ns(), s.value.as_f64(), s.out_of_range));
        }
        v
    }

    fn of(&self, msg: &str) -> Vec<Frame> {
        let id = self.db.message_by_name(msg).expect("message").id;
        self.frames
            .iter()
            .filter(|f| f.id() == id)
            .copied()
            .collect()
    }
}

fn crc_ok(f: &Frame) -> bool {
    let d = f.data();
    frame_crc(f.id().raw(), d, 7) == d[7]
}

/// The model integrated by the test itself: RK4 at 50 µs with constant torques.
fn integrate(model: &dyn RobotModel, tau: &[f64; 2], until_s: f64) -> Vec<(f64, [f64; 2])> {
    let dt = 50e-6;
    let mut q = [0.0; 2];
    let mut v = [0.0; 2];
    let mut out = vec![(0.0, q)];
    let f = |q: &[f64; 2], v: &[f64; 2]| {
        let mut a = [0.0; 2];
        model.forward_dynamics(q, v, tau, &mut a).expect("fd");
        a
    };
    let steps = (until_s / dt).round() as usize;
    for k in 1..=steps {
        let add = |x: &[f64; 2], d: &[f64; 2], h: f64| [x[0] + h * d[0], x[1] + h * d[1]];
        let k1v = f(&q, &v);
        let k1q = v;
        let k2q = add(&v, &k1v, dt / 2.0);
        let k2v = f(&add(&q, &k1q, dt / 2.0), &k2q);
        let k3q = add(&v, &k2v, dt / 2.0);
        let k3v = f(&add(&q, &k2q, dt / 2.0), &k3q);
        let k4q = add(&v, &k3v, dt);
        let k4v = f(&add(&q, &k3q, dt), &k4q);
        for j in 0..2 {
            q[j] += dt / 6.0 * (k1q[j] + 2.0 * k2q[j] + 2.0 * k3q[j] + k4q[j]);
            v[j] += dt / 6.0 * (k1v[j] + 2.0 * k2v[j] + 2.0 * k3v[j] + k4v[j]);
        }
        out.push((k as f64 * dt, q));
    }
    out
}

#[test]
fn commanded_torques_move_the_encoders_as_the_model_says() {
    let mut r = Rig::new(SimOptions::default());
    r.control(0, 1.0);
    r.control(1, 1.0);
    // The torques as the 12-bit command field carries them.
    let mut tau = [0.0; 2];
    for (j, want) in [(0, 12.0), (1, -3.0)] {
        let f = r.torque_cmd(j, want);
        let m = r.db.message_by_id(f.id()).expect("msg").clone();
        m.decode(f.data(), &mut r.dec).expect("decode");
        tau[j] = r.dec.get(4).expect("tff").value.as_f64();
    }
    r.run(400, |r| {
        r.torque_cmd(0, 12.0);
        r.torque_cmd(1, -3.0);
    });
    let (_, _, model) = load();
    let truth = integrate(model.as_ref(), &tau, 0.4);
    let rad_per_count = std::f64::consts::TAU / (4.0 * 4096.0 * 50.0);
    for j in 0..2 {
        let msg = format!("Encoder_J{}", j + 1);
        let enc = r.values(&msg, &format!("Counts_J{}", j + 1));
        assert!(enc.len() >= 395, "{} frames", enc.len());
        let mut max_err: f64 = 0.0;
        for (t, counts, _) in &enc {
            let q = f64::from(*counts as u32 as i32) * rad_per_count;
            let k = ((*t as f64 * 1e-9) / 50e-6).round() as usize;
            let want = truth[k.min(truth.len() - 1)].1[j];
            max_err = max_err.max((q - want).abs());
        }
        assert!(
            max_err < 2.0 * rad_per_count + 1e-6,
            "joint {j}: encoder vs model differ by {max_err} rad"
        );
        let last = enc.last().expect("frames").1 as u32 as i32;
        assert!(last.unsigned_abs() > 1000, "the arm moved: {last} counts");
        for f in r.of(&msg) {
            assert!(crc_ok(&f));
        }
        // Alive counter advances by one per frame.
        let alive = r.values(&msg, &format!("EncAlive_J{}", j + 1));
        for w in alive.windows(2) {
            assert_eq!((w[0].1 as u64 + 1) % 16, w[1].1 as u64);
        }
    }
    // The drive reports Enabled and the current of its torque.
    let st = r.values("DriveStatus_J1", "State_J1");
    assert!(st.len() >= 19 && st.iter().all(|s| s.1 == 1.0), "{st:?}");
    let cur = r.values("DriveStatus_J1", "Current_J1");
    assert!((cur.last().expect("status").1 - tau[0] / (0.02 * 50.0)).abs() < 0.03);
    let jt = r.values("JointTorque_J1", "Torque_J1");
    assert!((jt.last().expect("torque").1 - tau[0]).abs() < 0.15);
}

#[test]
fn drives_start_disabled_and_time_out_without_commands() {
    let mut r = Rig::new(SimOptions::default());
    // A command without Enable does nothing.
    r.run(30, |r| {
        r.torque_cmd(0, 20.0);
    });
    assert_eq!(r.sim.drive_torque_nm(0), Some(0.0));
    assert!(
        r.values("DriveStatus_J1", "State_J1")
            .iter()
            .all(|s| s.1 == 0.0)
    );
    r.control(0, 1.0);
    let mut last_cmd = 0;
    r.run(100, |r| {
        r.torque_cmd(0, 20.0);
        last_cmd = r.t;
    });
    assert!((r.sim.drive_torque_nm(0).expect("drive") - 20.0).abs() < 0.03);
    r.run(150, |_| {});
    let st = r.values("DriveStatus_J1", "State_J1");
    let fl = r.values("DriveStatus_J1", "Fault_J1");
    let first_fault = st
        .iter()
        .zip(&fl)
        .find(|(s, f)| s.1 == 2.0 && f.1 == 3.0)
        .map(|(s, _)| s.0)
        .expect("a CommandTimeout fault is reported");
    let after = first_fault - last_cmd;
    assert!(
        after > 50 * MS && after <= (50 + 20) * MS + 250_000,
        "reported {} ms after the last command",
        after as f64 / 1e6
    );
    assert_eq!(r.sim.drive_torque_nm(0), Some(0.0));
    // Enable is refused while faulted; ClearFault, then Enable works again.
    r.control(0, 1.0);
    r.run(2, |_| {});
    assert_eq!(r.sim.drive(0).map(|d| d.0 as u8), Some(2));
    r.control(0, 3.0);
    r.control(0, 1.0);
    r.run(2, |r| {
        r.torque_cmd(0, 1.0);
    });
    assert_eq!(
        r.sim.drive(0),
        Some((
            cangate::sim::SimDriveState::Enabled,
            cangate::devices::DriveFaultCode::None
        ))
    );
}

fn rig_with(f: Fault) -> Rig {
    let mut r = Rig::new(SimOptions::default());
    r.sim.add_fault(f).expect("fault");
    r
}

#[test]
fn dropped_and_delayed_streams() {
    let mut r = rig_with(Fault::at(InjectedFault::Drop(SimStream::Imu), 0.1, None));
    r.run(300, |_| {});
    for m in ["ImuAccel", "ImuGyro"] {
        let t: Vec<u64> = r.of(m).iter().map(|f| f.t_rx_ns()).collect();
        assert!(t.len() >= 9, "{m} before the fault");
        assert!(t.iter().all(|&t| t < 100 * MS), "{m} after the fault");
    }
    assert!(r.of("Encoder_J1").len() >= 299, "other streams go on");

    let mut r = rig_with(Fault::always(InjectedFault::Delay(
        SimStream::Status(0),
        30 * MS,
    )));
    r.run(200, |_| {});
    let s1: Vec<u64> = r.of("DriveStatus_J1").iter().map(|f| f.t_rx_ns()).collect();
    let s2: Vec<u64> = r.of("DriveStatus_J2").iter().map(|f| f.t_rx_ns()).collect();
    assert!(s1[0] >= 30 * MS && s2[0] < 20 * MS, "{s1:?} {s2:?}");
    assert!(s1.len() + 2 >= s2.len());
}

#[test]
fn frozen_stream_keeps_its_value_with_good_counters() {
    let mut r = rig_with(Fault::at(
        InjectedFault::Freeze(SimStream::Encoder(0)),
        0.05,
        Some(0.1),
    ));
    // The drive is enabled and pushed, so the counts change (a disabled drive's brake would
    // hold the joint still).
    r.control(0, 1.0);
    r.run(200, |r| {
        r.torque_cmd(0, 25.0);
    });
    let c = r.values("Encoder_J1", "Counts_J1");
    let a = r.values("Encoder_J1", "EncAlive_J1");
    let inside: Vec<_> = c
        .iter()
        .filter(|v| v.0 >= 51 * MS && v.0 < 150 * MS)
        .collect();
    assert!(inside.len() > 90);
    assert!(inside.iter().all(|v| v.1 == inside[0].1), "stuck value");
    let after: Vec<_> = c.iter().filter(|v| v.0 > 151 * MS).collect();
    assert!(
        after.windows(2).any(|w| w[0].1 != w[1].1),
        "moves again after"
    );
    for w in a.windows(2) {
        assert_eq!((w[0].1 as u64 + 1) % 16, w[1].1 as u64, "counter advancing");
    }
    assert!(r.of("Encoder_J1").iter().all(crc_ok));
}

#[test]
fn bad_counters_crcs_nan_and_range() {
    let mut r = rig_with(Fault::at(
        InjectedFault::Counter(SimStream::Encoder(1)),
        0.02,
        None,
    ));
    r.sim
        .add_fault(Fault::at(
            InjectedFault::Crc(SimStream::Torque(0)),
            0.05,
            None,
        ))
        .expect("crc");
    r.sim
        .add_fault(Fault::at(InjectedFault::Nan(SimStream::Imu), 0.05, None))
        .expect("nan");
    r.sim
        .add_fault(Fault::at(
            InjectedFault::Range(SimStream::Heartbeat(0)),
            0.0,
            None,
        ))
        .expect("range");
    r.run(120, |_| {});
    let a = r.values("Encoder_J2", "EncAlive_J2");
    let jumps = a
        .windows(2)
        .filter(|w| (w[0].1 as u64 + 1) % 16 != w[1].1 as u64)
        .count();
    assert!(jumps > 90, "{jumps} bad steps");
    assert!(
        a.windows(2)
            .take(15)
            .all(|w| (w[0].1 as u64 + 1) % 16 == w[1].1 as u64)
    );
    let tq = r.of("JointTorque_J1");
    assert!(tq.iter().filter(|f| f.t_rx_ns() < 50 * MS).all(crc_ok));
    let late: Vec<_> = tq.iter().filter(|f| f.t_rx_ns() >= 50 * MS).collect();
    assert!(!late.is_empty() && late.iter().all(|f| !crc_ok(f)));
    let ax = r.values("ImuAccel", "AccX");
    assert!(ax.iter().filter(|v| v.0 < 50 * MS).all(|v| !v.2));
    assert!(
        ax.iter()
            .filter(|v| v.0 >= 50 * MS)
            .all(|v| v.2 && v.1 < -65.5),
        "{ax:?}"
    );
    assert!(r.of("ImuAccel").iter().all(crc_ok), "NaN values, good CRC");
    let hb = r.values("Heartbeat_DRIVE1", "NmtState_DRIVE1");
    assert!(!hb.is_empty() && hb.iter().all(|v| v.2), "{hb:?}");
}

#[test]
fn estop_human_drive_fault_and_contact() {
    let mut r = rig_with(Fault::at(InjectedFault::EStop, 0.05, None));
    for f in [
        Fault::at(InjectedFault::Human { distance_m: 0.4 }, 3.0, None),
        Fault::at(InjectedFault::DriveFault { joint: 1, code: 2 }, 0.1, None),
        Fault::at(InjectedFault::Contact { force_n: 50.0 }, 0.2, None),
    ] {
        r.sim.add_fault(f).expect("fault");
    }
    r.run(3200, |_| {});
    let p = r.values("EStop", "Pressed");
    let pi = r.values("EStop", "PressedInv");
    for (a, b) in p.iter().zip(&pi) {
        let pressed = a.0 >= 50 * MS + 250_000;
        assert_eq!(
            (a.1, b.1),
            if pressed { (1.0, 0.0) } else { (0.0, 1.0) },
            "{}",
            a.0
        );
    }
    assert!(r.of("EStop").iter().all(crc_ok));
    let d = r.values("HumanDistance", "Distance");
    assert!(
        d.iter()
            .filter(|v| v.0 < 100 * MS)
            .all(|v| (v.1 - 5.0).abs() < 0.01)
    );
    let last = d.last().expect("distance").1;
    assert!((last - 0.4).abs() < 0.01, "{last}");
    assert!(d.windows(2).all(|w| w[1].1 <= w[0].1 + 0.01), "falls");
    let s = r.values("HumanDistance", "ApproachSpeed");
    assert!(s.iter().any(|v| (v.1 - 1.6).abs() < 1e-3));
    let st = r.values("DriveStatus_J2", "State_J2");
    let fl = r.values("DriveStatus_J2", "Fault_J2");
    let late = st.iter().zip(&fl).filter(|(s, _)| s.0 > 101 * MS);
    assert!(late.clone().count() > 100);
    assert!(late.clone().all(|(s, f)| s.1 == 2.0 && f.1 == 2.0));
    // The F/T sensor feels the push, 50 N in magnitude, over what it read before (its bias
    // and the tool's weight, the arm standing still).
    let fx = r.values("FtForce", "Fx");
    let fy = r.values("FtForce", "Fy");
    let fz = r.values("FtForce", "Fz");
    let before = |v: &[(u64, f64, bool)]| v.first().map_or(0.0, |s| s.1);
    let (bx, by, bz) = (before(&fx), before(&fy), before(&fz));
    for ((x, y), z) in fx.iter().zip(&fy).zip(&fz).filter(|v| v.0.0.0 > 201 * MS) {
        let (dx, dy, dz) = (x.1 - bx, y.1 - by, z.1 - bz);
        let n = (dx * dx + dy * dy + dz * dz).sqrt();
        assert!((n - 50.0).abs() < 0.5, "{n}");
    }
    assert!(
        fx.iter()
            .filter(|v| v.0 < 200 * MS)
            .all(|v| (v.1 - bx).abs() < 0.5)
    );
    // The two halves of each sample share their counter.
    let c1 = r.values("FtForce", "FtSample");
    let c2 = r.values("FtTorque", "FtSampleT");
    assert!(c1.iter().zip(&c2).all(|(a, b)| a.1 == b.1));
}

#[test]
fn a_wall_pushes_back_on_the_tool() {
    // No noise, so no F/T bias either (the tool's weight is across x here).
    let mut r = Rig::new(SimOptions {
        noise_scale: 0.0,
        ..SimOptions::default()
    });
    // A wall 1 cm inside the stretched-out arm's reach (tool at x = 2 m), held by stiff drives.
    r.sim.set_wall(Some(cangate::sim::Wall {
        point_m: nalgebra::Vector3::new(1.99, 0.0, 0.0),
        normal: -nalgebra::Vector3::x_axis(),
        stiffness_n_m: 2_000.0,
        damping_n_s_m: 50.0,
    }));
    r.control(0, 1.0);
    r.control(1, 1.0);
    let hold = |r: &mut Rig| {
        for j in 1..=2 {
            let f = r.frame(
                &format!("DriveCmd_J{j}"),
                &[
                    (&format!("PosCmd_J{j}"), 0.0),
                    (&format!("VelCmd_J{j}"), 0.0),
                    (&format!("Kp_J{j}"), 400.0),
                    (&format!("Kd_J{j}"), 5.0),
                    (&format!("TorqueFf_J{j}"), 0.0),
                ],
            );
            r.sim.on_frame(&f, r.t);
        }
    };
    r.run(1000, hold);
    let f = r.sim.contact_force_n();
    assert!(f.x < -1.0 && f.x > -25.0, "{f}");
    let fx: Vec<f64> = r.values("FtForce", "Fx").iter().map(|v| v.1).collect();
    assert!(
        fx.iter().take(3).all(|v| v.abs() < 0.5 || *v < 0.0),
        "{fx:?}"
    );
    // The arm rings against the wall, but it always pushes (the wall never pulls).
    assert!(
        fx.iter().rev().take(30).all(|v| *v < -1.0 && *v > -25.0),
        "{fx:?}"
    );
}

#[test]
fn bus_errors_and_busoff_reach_the_bus() {
    let clock = ManualClock::new(1_000 * MS);
    let bus = VirtualBus::with_clock("sim", std::sync::Arc::new(clock.clone()));
    let gw = bus.node(Default::default());
    let mut port = VirtualPort::attach(&bus);
    let (cfg, db, model) = load();
    let mut sim = SimRobot::new(&cfg.sim_spec(), model, &db, 1).expect("sim");
    for f in ["errors@0.01+0.03", "passive@0.05+0.01", "busoff@0.1+0.05"] {
        sim.add_fault_spec(f).expect(f);
    }
    let mut stats = RunStats::default();
    let t0 = clock.now_ns();
    let mut events = Vec::new();
    for _ in 0..200 {
        clock.advance(MS);
        pump(&mut sim, &mut port, clock.now_ns(), &mut stats).expect("pump");
        while let Some(ev) = gw.try_recv() {
            events.push((clock.now_ns() - t0, ev));
        }
    }
    let errs: Vec<_> = events
        .iter()
        .filter_map(|(t, e)| match e {
            BusEvent::Error(e) => Some((*t, *e)),
            _ => None,
        })
        .collect();
    let protocol = errs.iter().filter(|(_, e)| e.is_bus_error()).count();
    assert!((3..=4).contains(&protocol), "{errs:?}");
    assert!(errs.iter().any(
        |(t, e)| e.state() == Some(cangate::can::ErrorState::Passive)
            && (50 * MS..52 * MS).contains(t)
    ));
    let off = errs
        .iter()
        .find(|(_, e)| e.is_bus_off())
        .map(|(t, _)| *t)
        .expect("bus-off");
    assert!((100 * MS..102 * MS).contains(&off), "{off}");
    assert!(errs.iter().any(|(t, e)| e.is_restarted() && *t >= 150 * MS));
    let frames_during = events
        .iter()
        .filter(|(t, e)| matches!(e, BusEvent::Frame(_)) && *t > off + MS && *t < 150 * MS)
        .count();
    assert_eq!(frames_during, 0, "silent while bus-off");
    assert!(
        events
            .iter()
            .any(|(t, e)| matches!(e, BusEvent::Frame(_)) && *t > 152 * MS)
    );
    assert_eq!(stats.send_failures, 0);
}

#[test]
fn fault_specs_are_checked_against_the_robot() {
    let (cfg, db, model) = load();
    let mut sim = SimRobot::new(&cfg.sim_spec(), model, &db, 1).expect("sim");
    assert!(sim.add_fault_spec("drop:encoder3").is_err());
    assert!(sim.add_fault_spec("drivefault:joint3").is_err());
    let e = sim.add_fault_spec("drop:imux@2").expect_err("bad stream");
    assert!(e.to_string().contains("imux"), "{e}");
    for ok in [
        "drop:imu@2",
        "freeze:encoder1@1.5+0.5",
        "nan:ft@3",
        "busoff@2",
        "estop@4",
        "human:0.4@2",
        "delay:heartbeat2:20",
        "contact:30@1+0.5",
    ] {
        sim.add_fault_spec(ok).expect(ok);
    }
}

#[test]
fn the_sim_command_runs_for_its_duration_and_refuses_bad_faults() {
    use cangate::app::sim::{SimArgs, run};
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    let args = SimArgs {
        config: config.clone(),
        bus: None,
        map: vec![],
        fault: vec!["estop@0.05".into()],
        duration: Some(0.15),
        seed: Some(1),
    };
    let t = std::time::Instant::now();
    assert_eq!(run(&args).expect("runs"), cangate::exit::OK);
    assert!(t.elapsed().as_secs_f64() < 5.0);
    let bad = SimArgs {
        fault: vec!["drop:imux".into()],
        ..args
    };
    let e = run(&bad).expect_err("bad fault");
    assert!(
        e.downcast_ref::<cangate::app::UsageError>().is_some(),
        "{e}"
    );
    assert!(e.to_string().contains("imux"), "{e}");
}

/// The robot's frames through the gateway's device layer: a healthy run has no faults, and
/// each injected fault comes out as the device fault it should be.
#[test]
fn the_device_layer_reports_each_fault_kind() {
    use cangate::devices::{
        DeviceEvent, DeviceLayer, DriveFaultCode, FaultKind as Dk, Staleness, StreamKind,
    };
    let run = |faults: &[&str], ms: u64| {
        let (cfg, db, model) = load();
        let mut sim = SimRobot::new(&cfg.sim_spec(), model, &db, 5).expect("sim");
        for f in faults {
            sim.add_fault_spec(f).expect(f);
        }
        let mut dl = DeviceLayer::new(&cfg.roles(), &db).expect("device layer");
        let mut events = Vec::new();
        sim.step(0, &mut |_| {});
        for k in 1..=ms {
            let t = k * MS;
            let mut out = Vec::new();
            sim.step(t, &mut |f| out.push(f));
            for f in out {
                if let Some(ev) = dl.on_frame(0, &f, f.t_rx_ns()) {
                    events.push(ev);
                }
            }
        }
        (dl, events)
    };
    let faults_of = |events: &[DeviceEvent]| -> Vec<(u16, Dk)> {
        events
            .iter()
            .filter_map(|e| match e {
                DeviceEvent::Fault(f) => Some((f.stream.0, f.kind)),
                _ => None,
            })
            .collect()
    };

    // Healthy: no fault, every stream fresh at the end.
    let (dl, ev) = run(&[], 300);
    assert!(faults_of(&ev).is_empty(), "{:?}", faults_of(&ev));
    let stale: Vec<_> = dl.stale(300 * MS).collect();
    assert!(stale.is_empty(), "{stale:?}");

    let (dl, ev) = run(
        &[
            "counter:encoder2@0.05",
            "crc:torque1@0.05",
            "nan:imu@0.05",
            "range:heartbeat1",
            "drop:distance@0.1",
            "freeze:encoder1@0.05",
        ],
        300,
    );
    let f = faults_of(&ev);
    let id = |k: StreamKind| dl.stream(k).expect("stream").0;
    let has = |s: u16, pred: fn(&Dk) -> bool| f.iter().any(|(x, k)| *x == s && pred(k));
    assert!(has(id(StreamKind::Encoder { joint: 1 }), |k| *k == Dk::Skipped));
    assert!(has(id(StreamKind::JointTorque { joint: 0 }), |k| *k
        == Dk::Corrupted));
    assert!(has(id(StreamKind::ImuAccel), |k| matches!(
        k,
        Dk::OutOfRange { .. }
    )));
    assert!(has(id(StreamKind::ImuGyro), |k| matches!(
        k,
        Dk::OutOfRange { .. }
    )));
    assert!(has(id(StreamKind::Heartbeat { node: 0 }), |k| matches!(
        k,
        Dk::OutOfRange { .. } | Dk::InvalidValue { .. }
    )));
    // A frozen stream is well-formed: no device fault (the supervisor has to judge it).
    assert!(
        !f.iter()
            .any(|(s, _)| *s == id(StreamKind::Encoder { joint: 0 }))
    );
    assert!(matches!(
        dl.staleness(dl.stream(StreamKind::Distance).expect("d"), 300 * MS),
        Some(Staleness::Stale { .. })
    ));

    let (_, ev) = run(
        &[
            "estop@0.05",
            "human:0.4@0.01",
            "drivefault:joint1:UnderVoltage",
        ],
        3100,
    );
    assert!(faults_of(&ev).is_empty(), "{:?}", faults_of(&ev));
    let estops: Vec<bool> = ev
        .iter()
        .filter_map(|e| match e {
            DeviceEvent::EStop(s) => Some(s.pressed),
            _ => None,
        })
        .collect();
    assert!(!estops[0] && *estops.last().expect("estop"));
    let last_d = ev
        .iter()
        .filter_map(|e| match e {
            DeviceEvent::Distance(d) => Some(d.distance_m),
            _ => None,
        })
        .next_back()
        .expect("distance");
    assert!((last_d - 0.4).abs() < 0.01, "{last_d}");
    assert!(ev.iter().any(|e| matches!(
        e,
        DeviceEvent::DriveStatus(s) if s.joint == 0 && s.fault == DriveFaultCode::UnderVoltage
    )));
}

/// The real-time runner as `cangate run` will use it: the robot on a thread of its own, a
/// "gateway" node on the same in-process bus enabling a drive and commanding it every ms.
#[test]
fn the_realtime_runner_keeps_up_on_the_virtual_bus() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    let (cfg, db, model) = load();
    let mut sim = SimRobot::new(&cfg.sim_spec(), model, &db, 2).expect("sim");
    let bus = VirtualBus::new("sim");
    let gw = bus.node(Default::default());
    let stop = Arc::new(AtomicBool::new(false));
    let (b2, s2) = (bus.clone(), stop.clone());
    let robot = std::thread::spawn(move || {
        let clock = cangate::clock::SystemClock;
        cangate::app::sim::run_on_virtual(&mut sim, &b2, &clock, &s2, Some(5.0))
            .map(|r| (r, sim.drive(0), sim.stats()))
    });
    let mk = |name: &str, vals: &[(&str, f64)]| {
        db.message_by_name(name)
            .expect("msg")
            .encode(vals.iter().map(|&(k, v)| (k, EncodeValue::Physical(v))))
            .expect("encode")
            .to_frame()
            .expect("frame")
    };
    // Let the robot attach and start.
    std::thread::sleep(std::time::Duration::from_millis(20));
    let enable = mk(
        "DriveCtrl_J1",
        &[("Command_J1", 1.0), ("CtrlCounter_J1", 0.0)],
    );
    let cmd = mk(
        "DriveCmd_J1",
        &[
            ("PosCmd_J1", 0.0),
            ("VelCmd_J1", 0.0),
            ("Kp_J1", 100.0),
            ("Kd_J1", 2.0),
            ("TorqueFf_J1", 19.6),
        ],
    );
    gw.send_now(&enable).expect("send");
    let t0 = std::time::Instant::now();
    let mut encoder = 0usize;
    let enc_id = db.message_by_name("Encoder_J1").expect("msg").id;
    while t0.elapsed() < std::time::Duration::from_millis(300) {
        gw.send_now(&cmd).expect("send");
        std::thread::sleep(std::time::Duration::from_millis(1));
        while let Some(ev) = gw.try_recv() {
            if matches!(ev, BusEvent::Frame(f) if f.id() == enc_id) {
                encoder += 1;
            }
        }
    }
    let elapsed_ms = t0.elapsed().as_secs_f64() * 1e3;
    stop.store(true, Ordering::Relaxed);
    let (run, drive, stats) = robot.join().expect("thread").expect("runs");
    // 1 kHz encoder frames; the bound is loose (a loaded machine), speed is measured in benches/sim.rs.
    assert!(
        encoder as f64 > 0.5 * elapsed_ms,
        "{encoder} encoder frames in {elapsed_ms} ms"
    );
    assert_eq!(
        drive.map(|d| d.0),
        Some(cangate::sim::SimDriveState::Enabled)
    );
    assert!(
        stats.commands > 100 && run.send_failures == 0,
        "{stats:?} {run:?}"
    );
}

#[test]
fn a_disabled_drive_brakes_its_joint_against_gravity() {
    // At q = 0 the two-link arm is horizontal: without brakes it would fall at once.
    let mut r = Rig::new(SimOptions::default());
    r.run(200, |_| {});
    for j in 1..=2 {
        let c = r.values(&format!("Encoder_J{j}"), &format!("Counts_J{j}"));
        assert!(c.len() > 150);
        assert!(
            c.iter().all(|v| v.1 == c[0].1),
            "joint {j} moved with its brake on"
        );
    }
}

#[test]
fn the_sim_command_maps_the_buses_of_a_two_bus_config_by_name() {
    use cangate::app::sim::{SimArgs, run};
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/examples/arm6-myactuator.toml");
    let args = |map: &[&str]| SimArgs {
        config: config.clone(),
        bus: None,
        map: map.iter().map(ToString::to_string).collect(),
        fault: vec![],
        duration: Some(0.1),
        seed: Some(1),
    };
    for (map, want) in [
        (
            &["arm_c=vcan0"][..],
            "the config has no bus 'arm_c' (its buses: arm_a, arm_b)",
        ),
        (&["arm_a"][..], "--map arm_a: expected NAME=IFACE"),
        (&["arm_a="][..], "--map arm_a=: expected NAME=IFACE"),
    ] {
        let e = run(&args(map)).expect_err("bad --map");
        let msg = format!("{e:#}");
        assert!(msg.contains(want), "{map:?}: {msg}");
        assert!(
            e.downcast_ref::<cangate::app::UsageError>().is_some(),
            "{map:?}: not a usage error: {msg}"
        );
    }
}
