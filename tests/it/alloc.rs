//! The gateway core allocates nothing per input once it runs (docs/ARCHITECTURE.md,
//! "Conventions"): every frame handed in and every tick, with the outbox flushed, counted by
//! a global allocator that counts only on the thread and only while a test asks it to.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;

use cangate::can::{BusEvent, BusIoError, Frame};
use cangate::config::load;
use cangate::engine::Journal;
use cangate::engine::Port;
use cangate::engine::journal::recording_options;
use cangate::gateway::{Input, Phase};
use cangate::harness::lockstep::Lockstep;
use cangate::record::recorder::Recorder;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

struct Counting;

// SAFETY: every call is passed on to the system allocator unchanged; the counter is a
// const-initialised thread-local, which allocates nothing itself.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: the caller's contract for `alloc` holds for `System.alloc`.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was returned by `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: the caller's contract for `realloc` holds for `System.realloc`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

fn count() {
    let _ = COUNTING.try_with(|on| {
        if on.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        }
    });
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Allocations `f` makes on this thread.
fn allocations(f: impl FnOnce()) -> u64 {
    COUNT.with(|c| c.set(0));
    COUNTING.with(|on| on.set(true));
    f();
    COUNTING.with(|on| on.set(false));
    COUNT.with(Cell::get)
}

/// Keeps the flushed frames (room reserved up front) to hand them to the robot afterwards.
struct Keep(Vec<(usize, Frame)>);

impl Port for Keep {
    fn send(&mut self, bus: usize, frame: &Frame, _now_ns: u64) -> Result<(), BusIoError> {
        self.0.push((bus, *frame));
        Ok(())
    }
}

/// One simulated step of the lockstep pair at a time: the robot's frames fed to the gateway,
/// a control tick when one is due, and what the gateway sent handed to the robot; the
/// gateway's own inputs (with their flush) counted by [`allocations`].
struct Stepper {
    dt: u64,
    per_tick: u64,
    step: u64,
    events: Vec<BusEvent>,
    port: Keep,
}

/// What one step fed the gateway and what those inputs allocated.
struct Step {
    frames: u64,
    frame_allocs: u64,
    /// The tick's allocations, when one was due.
    tick_allocs: Option<u64>,
}

impl Stepper {
    fn new(ls: &Lockstep, control_rate_hz: f64) -> Stepper {
        let dt = ls.sim.dt_ns();
        Stepper {
            dt,
            per_tick: ((1e9 / control_rate_hz) as u64 / dt).max(1),
            step: 0,
            events: Vec::with_capacity(256),
            port: Keep(Vec::with_capacity(256)),
        }
    }

    fn step(&mut self, ls: &mut Lockstep) -> Step {
        self.step += 1;
        ls.t_ns += self.dt;
        let now = ls.t_ns;
        self.events.clear();
        let events = &mut self.events;
        ls.sim.step_events(now, &mut |ev| events.push(ev));
        let mut out = Step {
            frames: 0,
            frame_allocs: 0,
            tick_allocs: None,
        };
        for ev in &self.events {
            let (bus, event) = match ev {
                BusEvent::Frame(f) => (
                    ls.gw().devices().rx_bus(f.id()).unwrap_or(0),
                    BusEvent::Frame(f.with_timestamp(now)),
                ),
                BusEvent::Error(e) => (0, BusEvent::Error(e.with_timestamp(now))),
            };
            let input = Input::Frame { bus, event };
            let port = &mut self.port;
            out.frame_allocs += allocations(|| {
                let _ = ls.engine.feed(&input, now, port);
            });
            out.frames += 1;
        }
        if self.step.is_multiple_of(self.per_tick) {
            let port = &mut self.port;
            out.tick_allocs = Some(allocations(|| {
                let _ = ls.engine.feed(&Input::Tick, now, port);
            }));
        }
        for (bus, f) in self.port.0.drain(..) {
            ls.sim.on_frame_on(bus, &f.with_timestamp(now), now);
        }
        out
    }
}

/// Runs `config` through its demo in lockstep; returns the allocations of the gateway's own
/// inputs (frames and ticks, with their flush) while it follows the trajectory, and how many
/// inputs that was.
fn run(config: &str, seed: u64, q0_first_point: bool) -> (u64, u64) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(config);
    let cfg = load(&path).expect("config");
    let opts = cangate::sim::SimOptions {
        q0_rad: q0_first_point.then(|| cfg.file.trajectory.points_rad[0].clone()),
        ..Default::default()
    };
    let mut ls = Lockstep::with_options(&cfg, seed, &[], opts).expect("lockstep");
    assert!(
        ls.run_until_running(5.0),
        "{config}: the demo did not start"
    );
    let mut stepper = Stepper::new(&ls, cfg.file.gateway.control_rate_hz);
    let (mut allocs, mut inputs) = (0, 0);
    for _ in 0..3000 {
        if !matches!(ls.gw().phase(), Phase::Running { .. }) {
            break;
        }
        let st = stepper.step(&mut ls);
        allocs += st.frame_allocs + st.tick_allocs.unwrap_or(0);
        inputs += st.frames + u64::from(st.tick_allocs.is_some());
    }
    assert!(
        ls.gw().supervisor().stops().is_empty(),
        "{config}: {:?}",
        ls.gw().supervisor().stops()
    );
    (allocs, inputs)
}

#[test]
fn the_gateway_allocates_nothing_per_frame_or_tick() {
    // The two-joint default (PD + gravity) and the six-joint URDF arm (inverse dynamics,
    // momentum observer, two buses).
    for (config, q0) in [
        ("config/gateway.toml", false),
        ("config/examples/arm6-fd.toml", true),
    ] {
        let (allocs, inputs) = run(config, 3, q0);
        assert!(inputs > 2000, "{config}: only {inputs} inputs");
        assert_eq!(
            allocs, 0,
            "{config}: {allocs} allocations in {inputs} inputs"
        );
    }
}

/// 10,000 control ticks of the six-joint example (1 kHz, so 10 s: its trajectory is slowed to
/// 12 s so that every tick is one of the running arm), with the journal recording everything
/// into an MCAP file: after the first second, neither the gateway nor the journal allocates,
/// per frame or per tick (issue 18; docs/ARCHITECTURE.md, "Conventions").
/// How many ticks the 10,000-tick test lets pass between waits for the recorder's writer.
const WAIT_EVERY: u64 = 16;

#[test]
fn ten_thousand_ticks_of_the_six_joint_arm_with_its_journal_allocate_nothing_after_the_first_second()
 {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/examples/arm6-fd.toml");
    let mut cfg = load(&path).expect("config");
    for t in &mut cfg.file.trajectory.times_s {
        *t *= 2.0;
    }
    let opts = cangate::sim::SimOptions {
        q0_rad: Some(cfg.file.trajectory.points_rad[0].clone()),
        ..Default::default()
    };
    let mut ls = Lockstep::with_options(&cfg, 5, &[], opts).expect("lockstep");
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("alloc.mcap");
    let db = std::sync::Arc::new(cfg.database().expect("dbc"));
    let ropts = recording_options(&cfg, "alloc test", ls.t_ns, db, true).expect("options");
    let rec = Recorder::start_with(&out, ropts).expect("recorder");
    let buses: Vec<String> = cfg.file.buses.iter().map(|b| b.name.clone()).collect();
    let joints: Vec<String> = cfg.file.joints.iter().map(|j| j.name.clone()).collect();
    ls.set_journal(Some(Journal::new(
        rec.handle().expect("handle"),
        &buses,
        &joints,
    )));
    assert!(ls.run_until_running(5.0), "the demo did not start");
    let rate = cfg.file.gateway.control_rate_hz as u64;
    let mut stepper = Stepper::new(&ls, cfg.file.gateway.control_rate_hz);
    let (mut ticks, mut allocs, mut inputs) = (0u64, 0u64, 0u64);
    while ticks < 10_000 {
        let counted = ticks >= rate;
        let st = stepper.step(&mut ls);
        if counted {
            allocs += st.frame_allocs;
            inputs += st.frames;
        }
        if let Some(n) = st.tick_allocs {
            ticks += 1;
            if counted {
                allocs += n;
                inputs += 1;
            }
            assert!(
                matches!(ls.gw().phase(), Phase::Running { .. }),
                "tick {ticks}: {:?}",
                ls.gw().phase()
            );
        }
        // A live run's writer keeps up with 1 kHz with room to spare; this one is fed as fast
        // as the CPU goes, so every WAIT_EVERY ticks wait for it (uncounted) as a live run
        // never has to. A pooled topic gets a record or two a tick, so between waits the
        // writer holds a few dozen of a topic's buffers, far fewer than the journal keeps free
        // per topic (were it more, the pool would run dry and the count would show it).
        if st.tick_allocs.is_some() && ticks % WAIT_EVERY == 0 {
            let rec = ls.engine.journal.as_ref().expect("journal").recorder();
            let t0 = std::time::Instant::now();
            while rec.backlog() > 0 {
                assert!(t0.elapsed().as_secs() < 30, "the recorder stopped writing");
                std::thread::sleep(std::time::Duration::from_micros(100));
            }
        }
    }
    ls.set_journal(None);
    let stats = rec.finish().expect("finish");
    assert!(
        ls.gw().supervisor().stops().is_empty(),
        "{:?}",
        ls.gw().supervisor().stops()
    );
    assert_eq!(stats.dropped, 0);
    // The journal wrote every tick: its two records per tick and the frames.
    assert!(stats.messages > 2 * 10_000, "{} messages", stats.messages);
    assert!(inputs > 9_000, "only {inputs} inputs counted");
    assert_eq!(
        allocs, 0,
        "{allocs} allocations in the {inputs} inputs after the first second"
    );
}

#[test]
fn the_allocation_counter_counts() {
    let n = allocations(|| {
        let v: Vec<u64> = Vec::with_capacity(8);
        std::hint::black_box(&v);
    });
    assert_eq!(n, 1);
}
