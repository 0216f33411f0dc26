//! The gateway and the simulated robot wired frame to frame on one simulated clock, with no
//! threads: the physics steps at 4 kHz, every frame the robot emits reaches the gateway stamped
//! with its step's time on the bus the config gives its ID (bus errors on the first bus), and
//! the gateway ticks every control period. It drives the gateway through the same
//! [`Engine`] as the live loop and resim. Deterministic: the same config, seed and faults give
//! the same frames. The robot is built from the config's `[sim]` table, as `run` builds it,
//! unless [`Lockstep::with_options`] gives its options explicitly.

use std::sync::Arc;
use std::time::Instant;

use crate::can::{BusEvent, BusIoError, Frame};
use crate::config::Loaded;
use crate::engine::{Engine, Journal, Port};
use crate::gateway::{Gateway, GatewayError, Input, Phase};
use crate::sim::{SimOptions, SimRobot};

/// Frames from the gateway into the robot: at once, or after [`Lockstep::command_delay_ns`].
struct ToSim<'a> {
    sim: &'a mut SimRobot,
    sent: &'a mut Vec<Frame>,
    keep: bool,
    delay_ns: u64,
    pending: &'a mut Vec<(u64, usize, Frame)>,
}

impl Port for ToSim<'_> {
    fn send(&mut self, bus: usize, frame: &Frame, now_ns: u64) -> Result<(), BusIoError> {
        let f = frame.with_timestamp(now_ns);
        if self.delay_ns == 0 {
            self.sim.on_frame_on(bus, &f, now_ns);
        } else {
            self.pending.push((now_ns + self.delay_ns, bus, f));
        }
        if self.keep {
            self.sent.push(f);
        }
        Ok(())
    }
}

/// A gateway and its simulated robot on one clock.
pub struct Lockstep {
    pub engine: Engine,
    pub sim: SimRobot,
    /// Simulated time, ns (starts at 1 s).
    pub t_ns: u64,
    /// Every frame the gateway sent, when `keep_sent` is set.
    pub sent: Vec<Frame>,
    pub keep_sent: bool,
    /// Gateway frames reach the robot this long after they were sent, ns (0: at once): the
    /// transport and the drive's own cycle, for testing the loop's margins.
    pub command_delay_ns: u64,
    pending: Vec<(u64, usize, Frame)>,
    physics_ns: u64,
    ticks_per_period: u64,
    steps: u64,
    events: Vec<BusEvent>,
}

/// Why a lockstep pair could not be built.
#[derive(Debug, thiserror::Error)]
pub enum LockstepError {
    #[error("{}", .0.iter().map(ToString::to_string).collect::<Vec<_>>().join("; "))]
    Config(Vec<crate::config::ConfigError>),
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
    /// The pair for a loaded config, the robot as its `[sim]` table says with `seed` instead of
    /// `[sim].seed` (as `run --seed` does) and `faults` injected.
    pub fn new(cfg: &Loaded, seed: u64, faults: &[&str]) -> Result<Lockstep, LockstepError> {
        Self::build(cfg, Some(seed), faults, None)
    }

    /// The pair for a loaded config, the robot exactly as its `[sim]` table says (its seed
    /// too), with `faults` injected: what `run` attaches without `--seed`.
    pub fn configured(cfg: &Loaded, faults: &[&str]) -> Result<Lockstep, LockstepError> {
        Self::build(cfg, None, faults, None)
    }

    /// [`Lockstep::new`] with the robot's [`SimOptions`] given here (its start pose, say),
    /// instead of the config's `[sim]` table.
    pub fn with_options(
        cfg: &Loaded,
        seed: u64,
        faults: &[&str],
        opts: SimOptions,
    ) -> Result<Lockstep, LockstepError> {
        Self::build(cfg, Some(seed), faults, Some(opts))
    }

    /// The pair: the seed `seed` (else `[sim].seed`), the options `opts` (else `[sim]`'s).
    fn build(
        cfg: &Loaded,
        seed: Option<u64>,
        faults: &[&str],
        opts: Option<SimOptions>,
    ) -> Result<Lockstep, LockstepError> {
        let config = crate::config::validate(cfg).map_err(LockstepError::Config)?;
        let db = cfg.database()?;
        let model: Arc<dyn crate::model::RobotModel> =
            Arc::from(cfg.file.model.build(cfg.base_dir())?);
        let gw = Gateway::new(&config, &db, model)?;
        let mut sim = SimRobot::with_options(
            &config.sim_spec(),
            cfg.file.model.build(cfg.base_dir())?,
            &db,
            config.sim.seed_or(seed),
            opts.unwrap_or_else(|| config.sim.options.clone()),
        )?;
        for f in faults {
            sim.add_fault_spec(f)?;
        }
        let physics_ns = sim.dt_ns().max(1);
        let period_ns = (1e9 / config.control_rate_hz) as u64;
        Ok(Lockstep {
            engine: Engine::new(gw, None),
            sim,
            t_ns: 1_000_000_000,
            sent: Vec::new(),
            keep_sent: false,
            command_delay_ns: 0,
            pending: Vec::new(),
            physics_ns,
            ticks_per_period: (period_ns / physics_ns).max(1),
            steps: 0,
            events: Vec::with_capacity(64),
        })
    }

    /// The gateway.
    pub fn gw(&self) -> &Gateway {
        &self.engine.gw
    }

    /// Records the run into `journal` from now on (`None`: stop recording).
    pub fn set_journal(&mut self, journal: Option<Journal>) {
        self.engine.journal = journal;
    }

    /// Hands one input to the gateway now, its frames to the robot.
    pub fn feed(&mut self, input: &Input) -> Result<(), crate::safety::ResetRefused> {
        let mut port = ToSim {
            sim: &mut self.sim,
            sent: &mut self.sent,
            keep: self.keep_sent,
            delay_ns: self.command_delay_ns,
            pending: &mut self.pending,
        };
        self.engine.feed(input, self.t_ns, &mut port)
    }

    /// Advances by one physics step; the gateway ticks when a control period is complete.
    /// Returns whether the gateway ticked.
    pub fn step(&mut self) -> bool {
        self.step_timing_stop().1
    }

    /// A full step; returns the wall time the gateway took for the frame that started a stop
    /// (from the frame handed in to the stop frames flushed), if one did, and whether it ticked.
    pub fn step_timing_stop(&mut self) -> (Option<u64>, bool) {
        let took = self.physics_step();
        if self.steps.is_multiple_of(self.ticks_per_period) {
            let _ = self.feed(&Input::Tick);
            return (took, true);
        }
        (took, false)
    }

    /// Steps the physics until the next control tick is due, without ticking; returns the
    /// time of that tick (for timing the tick alone).
    pub fn advance_to_tick(&mut self) -> u64 {
        loop {
            self.physics_step();
            if self.steps.is_multiple_of(self.ticks_per_period) {
                return self.t_ns;
            }
        }
    }

    /// One physics step with its frames delivered; the wall time of the frame that started a
    /// stop, if one did.
    fn physics_step(&mut self) -> Option<u64> {
        let mut events = std::mem::take(&mut self.events);
        self.robot_step(&mut events);
        let took = self.hand_in(&mut events);
        self.events = events;
        took
    }

    /// The robot advances one physics step (taking the delayed gateway frames now due); its
    /// frames and bus errors of the step go into `out`, stamped with the step's time.
    fn robot_step(&mut self, out: &mut Vec<BusEvent>) {
        self.t_ns += self.physics_ns;
        self.steps += 1;
        let now = self.t_ns;
        self.deliver_pending(now);
        self.sim.step_events(now, &mut |ev| {
            out.push(match ev {
                BusEvent::Frame(f) => BusEvent::Frame(f.with_timestamp(now)),
                BusEvent::Error(e) => BusEvent::Error(e.with_timestamp(now)),
            })
        });
    }

    /// The delayed gateway frames due by `now`, into the robot (in the order sent).
    fn deliver_pending(&mut self, now: u64) {
        if self.pending.is_empty() {
            return;
        }
        let mut i = 0;
        while i < self.pending.len() {
            if self.pending[i].0 <= now {
                let (due, bus, f) = self.pending.remove(i);
                self.sim.on_frame_on(bus, &f, due);
            } else {
                i += 1;
            }
        }
    }

    /// The gateway's loop stalls for `ns`: the robot runs on (it keeps the drives' last
    /// commands), its frames queue up unread, and no tick runs; then the queued frames are
    /// handed in with their receive times and the late tick runs, as the live loop does after a
    /// host stall.
    pub fn stall(&mut self, ns: u64) {
        let end = self.t_ns + ns;
        let mut queued = Vec::new();
        // The first deadline missed: the next one after the stall starts.
        let k = self.ticks_per_period;
        let first_missed = self.t_ns + (k - self.steps % k) * self.physics_ns;
        while self.t_ns + self.physics_ns <= end {
            self.robot_step(&mut queued);
        }
        self.hand_in(&mut queued);
        if self.t_ns > first_missed {
            let _ = self.feed(&Input::Late {
                late_ns: self.t_ns - first_missed,
            });
        }
        let _ = self.feed(&Input::Tick);
    }

    /// Hands the robot's frames (stamped with their receive times) to the gateway, each on the
    /// bus its ID belongs to (bus errors on the first); the wall time of the frame that
    /// started a stop, if one did.
    fn hand_in(&mut self, events: &mut Vec<BusEvent>) -> Option<u64> {
        let mut took = None;
        for event in events.drain(..) {
            let bus = match &event {
                BusEvent::Frame(f) => self.engine.gw.devices().rx_bus(f.id()).unwrap_or(0),
                BusEvent::Error(_) => 0,
            };
            let before = self.engine.gw.supervisor().stops().len();
            let t = Instant::now();
            let _ = self.feed(&Input::Frame { bus, event });
            let ns = t.elapsed().as_nanos() as u64;
            if took.is_none() && self.engine.gw.supervisor().stops().len() > before {
                took = Some(ns);
            }
        }
        took
    }

    /// Runs for `secs` of simulated time, or until the gateway is done.
    pub fn run(&mut self, secs: f64) {
        let steps = (secs * 1e9 / self.physics_ns as f64) as u64;
        for _ in 0..steps {
            self.step();
            if self.engine.gw.phase() == Phase::Done {
                break;
            }
        }
    }

    /// Runs until the gateway follows its trajectory (or `max_secs` pass). Returns whether it does.
    pub fn run_until_running(&mut self, max_secs: f64) -> bool {
        let steps = (max_secs * 1e9 / self.physics_ns as f64) as u64;
        for _ in 0..steps {
            if matches!(self.engine.gw.phase(), Phase::Running { .. }) {
                return true;
            }
            self.step();
        }
        matches!(self.engine.gw.phase(), Phase::Running { .. })
    }
}
