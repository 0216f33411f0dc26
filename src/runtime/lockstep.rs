//! The gateway and the simulated robot wired frame to frame on one simulated clock, with no
//! threads: the physics steps at 4 kHz, every frame the robot emits reaches the gateway stamped
//! with its step's time on the bus the config gives its ID (bus errors on the first bus), and
//! the gateway ticks every control period. Deterministic: the same config, seed and faults give
//! the same frames. Tests, benchmarks and reproductions use it.

use std::sync::Arc;

use super::gateway::{Gateway, GatewayError, Phase, Tx};
use super::journal::Journal;
use crate::can::{BusEvent, BusIoError, Frame};
use crate::config::Loaded;
use crate::sim::{SimOptions, SimRobot};

/// Frames from the gateway, straight into the robot.
struct ToSim<'a> {
    sim: &'a mut SimRobot,
    now_ns: u64,
    sent: &'a mut Vec<Frame>,
    keep: bool,
}

impl Tx for ToSim<'_> {
    fn send(&mut self, bus: usize, frame: &Frame) -> Result<(), BusIoError> {
        let f = frame.with_timestamp(self.now_ns);
        self.sim.on_frame_on(bus, &f, self.now_ns);
        if self.keep {
            self.sent.push(f);
        }
        Ok(())
    }
}

/// A gateway and its simulated robot on one clock.
pub struct Lockstep {
    pub gw: Gateway,
    pub sim: SimRobot,
    /// Simulated time, ns (starts at 1 s).
    pub t_ns: u64,
    /// Every frame the gateway sent, when `keep_sent` is set.
    pub sent: Vec<Frame>,
    pub keep_sent: bool,
    /// When set, the gateway is called through this journal (a recording of the run).
    pub journal: Option<Journal>,
    physics_ns: u64,
    ticks_per_period: u64,
    steps: u64,
}

/// Why a lockstep pair could not be built.
#[derive(Debug, thiserror::Error)]
pub enum LockstepError {
    #[error("{0}")]
    Dbc(#[from] crate::dbc::DbcError),
    #[error("{0}")]
    Model(#[from] crate::model::ModelError),
    #[error("{0}")]
    Gateway(#[from] GatewayError),
    #[error("{0}")]
    Sim(#[from] crate::sim::SimError),
}

impl Lockstep {
    /// The pair for a loaded config, with the robot's noise seeded and `faults` injected.
    pub fn new(cfg: &Loaded, seed: u64, faults: &[&str]) -> Result<Lockstep, LockstepError> {
        Self::with_options(cfg, seed, faults, SimOptions::default())
    }

    /// [`Lockstep::new`] with the robot's [`SimOptions`] (its start pose, say).
    pub fn with_options(
        cfg: &Loaded,
        seed: u64,
        faults: &[&str],
        opts: SimOptions,
    ) -> Result<Lockstep, LockstepError> {
        let db = cfg.database()?;
        let model: Arc<dyn crate::model::RobotModel> =
            Arc::from(cfg.file.model.build(cfg.base_dir())?);
        let gw = Gateway::new(&cfg.file, &db, model)?;
        let mut sim = SimRobot::with_options(
            &cfg.file,
            cfg.file.model.build(cfg.base_dir())?,
            &db,
            seed,
            opts,
        )?;
        for f in faults {
            sim.add_fault_spec(f)?;
        }
        let physics_ns = sim.dt_ns().max(1);
        let period_ns = (1e9 / cfg.file.gateway.control_rate_hz) as u64;
        Ok(Lockstep {
            gw,
            sim,
            t_ns: 1_000_000_000,
            sent: Vec::new(),
            keep_sent: false,
            journal: None,
            physics_ns,
            ticks_per_period: (period_ns / physics_ns).max(1),
            steps: 0,
        })
    }

    /// Advances by one physics step; the gateway ticks when a control period is complete.
    /// Returns whether the gateway ticked.
    pub fn step(&mut self) -> bool {
        self.t_ns += self.physics_ns;
        self.steps += 1;
        self.deliver(None);
        if self.steps % self.ticks_per_period == 0 {
            let now = self.t_ns;
            let mut tx = ToSim {
                sim: &mut self.sim,
                now_ns: now,
                sent: &mut self.sent,
                keep: self.keep_sent,
            };
            match &mut self.journal {
                Some(j) => j.tick(&mut self.gw, now, &mut tx),
                None => self.gw.tick(now, &mut tx),
            }
            return true;
        }
        false
    }

    /// One physics step with its frames, without the control tick (for timing the tick alone
    /// with [`Lockstep::advance_for_tick`]).
    pub fn step_physics_only(&mut self) {
        self.t_ns += self.physics_ns;
        self.steps += 1;
        self.deliver(None);
    }

    /// The physics step that completes a control period, with its frames; returns the time at
    /// which the caller ticks the gateway itself.
    pub fn advance_for_tick(&mut self) -> u64 {
        self.step_physics_only();
        self.t_ns
    }

    /// A full step, returning the wall time `on_event` took for the frame that started a stop
    /// (from the frame handed in to the stop frames handed out), if one did.
    pub fn step_timing_stop(&mut self) -> Option<u64> {
        self.t_ns += self.physics_ns;
        self.steps += 1;
        let mut took = None;
        self.deliver(Some(&mut took));
        if self.steps % self.ticks_per_period == 0 {
            let now = self.t_ns;
            let mut tx = ToSim {
                sim: &mut self.sim,
                now_ns: now,
                sent: &mut self.sent,
                keep: self.keep_sent,
            };
            match &mut self.journal {
                Some(j) => j.tick(&mut self.gw, now, &mut tx),
                None => self.gw.tick(now, &mut tx),
            }
        }
        took
    }

    fn deliver(&mut self, mut timing: Option<&mut Option<u64>>) {
        let now = self.t_ns;
        let mut out = Vec::new();
        self.sim.step_events(now, &mut |ev| out.push(ev));
        let mut tx = ToSim {
            sim: &mut self.sim,
            now_ns: now,
            sent: &mut self.sent,
            keep: self.keep_sent,
        };
        for ev in out {
            let (bus, ev) = match ev {
                BusEvent::Frame(f) => (
                    self.gw.devices().rx_bus(f.id()).unwrap_or(0),
                    BusEvent::Frame(f.with_timestamp(now)),
                ),
                BusEvent::Error(e) => (0, BusEvent::Error(e.with_timestamp(now))),
            };
            let before = self.gw.supervisor().stops().len();
            let t = std::time::Instant::now();
            match &mut self.journal {
                Some(j) => j.on_event(&mut self.gw, bus, &ev, now, &mut tx),
                None => self.gw.on_event(bus, &ev, now, &mut tx),
            }
            let ns = t.elapsed().as_nanos() as u64;
            if let Some(slot) = timing.as_deref_mut() {
                if self.gw.supervisor().stops().len() > before && slot.is_none() {
                    *slot = Some(ns);
                }
            }
        }
    }

    /// Runs for `secs` of simulated time, or until the gateway is done.
    pub fn run(&mut self, secs: f64) {
        let steps = (secs * 1e9 / self.physics_ns as f64) as u64;
        for _ in 0..steps {
            self.step();
            if self.gw.phase() == Phase::Done {
                break;
            }
        }
    }

    /// Runs until the gateway follows its trajectory (or `max_secs` pass). Returns whether it does.
    pub fn run_until_running(&mut self, max_secs: f64) -> bool {
        let steps = (max_secs * 1e9 / self.physics_ns as f64) as u64;
        for _ in 0..steps {
            if matches!(self.gw.phase(), Phase::Running { .. }) {
                return true;
            }
            self.step();
        }
        matches!(self.gw.phase(), Phase::Running { .. })
    }
}
