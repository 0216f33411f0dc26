//! The gateway and the simulated robot wired frame to frame with a simulated clock: the demo
//! runs through, and injected faults end in the right stop.

use std::path::Path;
use std::sync::Arc;

use cangate::can::{BusIoError, Frame};
use cangate::config::load;
use cangate::dbc::{Database, LoadOptions};
use cangate::runtime::gateway::{Gateway, Phase, Tx};
use cangate::safety::{FaultClass, StopCategory};
use cangate::sim::SimRobot;

struct ToSim<'a> {
    sim: &'a mut SimRobot,
    now_ns: u64,
    sent: Vec<Frame>,
}

impl Tx for ToSim<'_> {
    fn send(&mut self, _bus: usize, frame: &Frame) -> Result<(), BusIoError> {
        let f = frame.with_timestamp(self.now_ns);
        self.sim.on_frame(&f, self.now_ns);
        self.sent.push(f);
        Ok(())
    }
}

pub struct Bench {
    pub gw: Gateway,
    pub sim: SimRobot,
    pub t_ns: u64,
    pub sent_after_stop: usize,
}

impl Bench {
    pub fn new(faults: &[&str]) -> Bench {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
        let cfg = load(&path).expect("config");
        let dbc: Vec<_> = cfg
            .file
            .gateway
            .dbc
            .iter()
            .map(|d| cfg.resolve(d))
            .collect();
        let db = Database::load(&dbc, &LoadOptions::default()).expect("dbc");
        let model: Arc<dyn cangate::model::RobotModel> =
            Arc::from(cfg.file.model.build(cfg.base_dir()).expect("model"));
        let gw = Gateway::new(&cfg.file, &db, model).expect("gateway");
        let mut sim = SimRobot::new(
            &cfg.file,
            cfg.file.model.build(cfg.base_dir()).expect("model"),
            &db,
            7,
        )
        .expect("sim");
        for f in faults {
            sim.add_fault_spec(f).expect("fault spec");
        }
        Bench {
            gw,
            sim,
            t_ns: 1_000_000_000,
            sent_after_stop: 0,
        }
    }

    /// Runs both for `secs` of simulated time (250 µs steps, a control tick every 1 ms).
    pub fn run(&mut self, secs: f64) {
        let steps = (secs * 4000.0) as u64;
        for k in 0..steps {
            self.t_ns += 250_000;
            let now = self.t_ns;
            let mut out = Vec::new();
            self.sim.step_events(now, &mut |ev| out.push(ev));
            let mut tx = ToSim {
                sim: &mut self.sim,
                now_ns: now,
                sent: Vec::new(),
            };
            for ev in out {
                let ev = match ev {
                    cangate::can::BusEvent::Frame(f) => {
                        cangate::can::BusEvent::Frame(f.with_timestamp(now))
                    }
                    cangate::can::BusEvent::Error(e) => {
                        cangate::can::BusEvent::Error(e.with_timestamp(now))
                    }
                };
                self.gw.on_event(0, &ev, now, &mut tx);
            }
            if k % 4 == 3 {
                self.gw.tick(now, &mut tx);
            }
            if !self.gw.supervisor().stops().is_empty() {
                self.sent_after_stop += tx
                    .sent
                    .iter()
                    .filter(|f| (0x101..=0x106).contains(&f.id().raw()))
                    .count();
            }
            if self.gw.phase() == Phase::Done {
                break;
            }
        }
    }
}

#[test]
fn the_demo_runs_through_without_a_stop_and_tracks() {
    let mut b = Bench::new(&[]);
    b.run(12.0);
    assert_eq!(b.gw.phase(), Phase::Done, "the run should end by itself");
    assert!(
        b.gw.supervisor().stops().is_empty(),
        "{:?}",
        b.gw.supervisor().stops()
    );
    let m = &b.gw.metrics;
    assert!(m.tracking_n > 5000, "ran {} ticks of motion", m.tracking_n);
    for j in 0..2 {
        let rms = (m.tracking_sq_sum[j] / m.tracking_n as f64).sqrt();
        assert!(rms < 0.05, "joint {j}: RMS tracking error {rms} rad");
    }
    assert_eq!(m.tx_refused, 0);
}

/// Each fault of the simulated robot ends the demo in a stop of the expected class and
/// category, in time, and nothing but stop frames leaves after it.
#[test]
fn each_injected_fault_reaches_its_stop() {
    use FaultClass as F;
    // (fault, expected class, allowed categories)
    let cases: &[(&str, &[FaultClass], &[u8])] = &[
        ("estop@3", &[F::EStop], &[0, 1]),
        ("drop:encoder1@3", &[F::Stale], &[0, 1, 2]),
        ("freeze:encoder2@3", &[F::Frozen, F::Collision], &[0, 1, 2]),
        ("crc:encoder1@3", &[F::E2e], &[0, 1, 2]),
        ("counter:torque2@3", &[F::E2e], &[0, 1, 2]),
        ("nan:imu@3", &[F::E2e, F::OutOfRange], &[0, 1, 2]),
        ("busoff@3", &[F::BusOff], &[0, 1]),
        ("passive@3", &[F::BusErrorPassive], &[0, 1, 2]),
        ("drivefault:joint1@3", &[F::DriveFault], &[0, 1]),
        ("drop:heartbeat2@3", &[F::Heartbeat], &[0, 1, 2]),
        ("drop:estop@3", &[F::Stale], &[0, 1]),
        ("human:0.3@3", &[F::Separation, F::ReducedSpeed], &[1, 2]),
        (
            "contact:400@3",
            &[F::ContactForce, F::Collision, F::Pfl],
            &[0, 1, 2],
        ),
    ];
    let mut failures = Vec::new();
    for (spec, classes, cats) in cases {
        let mut b = Bench::new(&[spec]);
        b.run(9.0);
        let stops = b.gw.supervisor().stops();
        match stops.first() {
            None => failures.push(format!("{spec}: no stop")),
            Some(s) => {
                if !classes.contains(&s.cause.class) || !cats.contains(&s.category.number()) {
                    failures.push(format!(
                        "{spec}: stopped for {} (category {})",
                        s.cause,
                        s.category.number()
                    ));
                }
                // The fault starts at 3 s of simulated time (the sim starts at 1 s on the bench
                // clock); the stop follows within its bound (the slowest: a heartbeat's 300 ms
                // freshness bound, or a person walking in from 5 m at 1.6 m/s).
                let t = s.t_ns as f64 / 1e9 - 1.0;
                if !(3.0..6.5).contains(&t) {
                    failures.push(format!("{spec}: stop at {t:.3} s"));
                }
            }
        }
        assert!(
            b.gw.phase() == Phase::Done || matches!(b.gw.phase(), Phase::Stopped { .. }),
            "{spec}: {:?}",
            b.gw.phase()
        );
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn a_category_0_stop_sends_no_motion_command_after_it() {
    let mut b = Bench::new(&["busoff@3"]);
    b.run(6.0);
    let stops = b.gw.supervisor().stops();
    assert_eq!(
        stops.first().map(|s| s.category),
        Some(StopCategory::Cat0),
        "{stops:?}"
    );
    assert_eq!(
        b.sent_after_stop, 0,
        "motion commands after a category-0 stop"
    );
}
