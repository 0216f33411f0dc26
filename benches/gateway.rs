//! Gateway timing on this machine. `cargo bench --bench gateway` prints medians and p99s of:
//!
//! 1. one full control tick for 6 joints (the URDF arm of `config/examples/arm6-fd.toml` on its
//!    two buses, through its demo): fused state, trajectory, inverse-dynamics controller,
//!    momentum observer, safety supervisor, six MIT command frames (budget ≤ 20 µs);
//! 2. the gateway's core from an E-stop frame handed in to the stop frames handed out
//!    (`Engine::feed` of the frame: `Gateway::handle` and the flush of its outbox), over 300
//!    runs of the two-joint default config;
//! 3. the in-process hop the runtime adds before that: a frame sent on the virtual bus, taken by
//!    the receiving tokio task and passed through the bounded channel to a control thread
//!    blocked in `recv_timeout`, as in `runtime::run`.
//!
//! (2) + (3) bound "violating frame received → stop frame handed to the in-process bus"
//! (budget p99 ≤ 200 µs).
//!
//! 4. the two-joint default tick without and with the journal a recording `run` adds (joint
//!    state, command, transforms and metrics serialized and queued to the recorder thread).

use std::path::Path;
use std::sync::Arc;
use std::sync::mpsc::sync_channel;
use std::time::{Duration, Instant};

use cangate::can::virtual_bus::{NodeOptions, VirtualBus};
use cangate::can::{BusEvent, BusIoError, CanId, Frame};
use cangate::config::load;
use cangate::engine::Port;
use cangate::engine::histogram::Histogram;
use cangate::gateway::{Input, Phase};
use cangate::harness::lockstep::Lockstep;

/// Keeps the frames of a timed tick, to hand them to the simulated robot afterwards (so the
/// drives are fed and the run goes on, without timing the simulator's side).
#[derive(Default)]
struct Collect(Vec<(usize, Frame)>);
impl Port for Collect {
    fn send(&mut self, bus: usize, frame: &Frame, _now_ns: u64) -> Result<(), BusIoError> {
        self.0.push((bus, *frame));
        Ok(())
    }
}

impl Collect {
    fn deliver(&mut self, ls: &mut Lockstep, now: u64) {
        for (bus, f) in self.0.drain(..) {
            ls.sim.on_frame_on(bus, &f.with_timestamp(now), now);
        }
    }
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

fn print(name: &str, h: &Histogram) {
    println!(
        "{name}: p50 {:.2} µs, p99 {:.2} µs, max {:.2} µs ({} samples)",
        us(h.quantile_ns(0.5)),
        us(h.quantile_ns(0.99)),
        us(h.max_ns()),
        h.count()
    );
}

fn six_joint_tick() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/examples/arm6-fd.toml");
    let cfg = load(&path).expect("config");
    // The arm stands at the trajectory's first point (stretched out at q = 0, its shoulder
    // could not lift it within the 58 N·m limit).
    let opts = cangate::sim::SimOptions {
        q0_rad: Some(cfg.file.trajectory.points_rad[0].clone()),
        ..Default::default()
    };
    let mut ls = Lockstep::with_options(&cfg, 3, &[], opts).expect("lockstep");
    assert!(ls.run_until_running(3.0), "the 6-joint arm did not start");
    // Time only the ticks: step the physics and frames untimed, then one timed tick.
    let mut h = Histogram::new();
    for _ in 0..4000 {
        if !matches!(ls.gw().phase(), Phase::Running { .. }) {
            break;
        }
        let now = ls.advance_to_tick();
        let mut out = Collect::default();
        let t = Instant::now();
        let _ = ls.engine.feed(&Input::Tick, now, &mut out);
        h.record(t.elapsed().as_nanos() as u64);
        out.deliver(&mut ls, now);
    }
    // Only ticks while following the trajectory count.
    if let Some(s) = ls.gw().supervisor().stops().first() {
        println!(
            "(the 6-joint run stopped after {} ticks: {})",
            h.count(),
            s.cause
        );
    }
    print("control tick, 6 joints", &h);
}

fn estop_in_core() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    let cfg = load(&path).expect("config");
    let mut h = Histogram::new();
    for k in 0..300u64 {
        // The E-stop is pressed at a different moment of each run.
        let at = format!("estop@{:.4}", 0.9 + (k % 97) as f64 * 0.0013);
        let mut ls = Lockstep::new(&cfg, k, &[at.as_str()]).expect("lockstep");
        while ls.gw().supervisor().stops().is_empty() && ls.t_ns < 5_000_000_000 {
            if let (Some(ns), _) = ls.step_timing_stop() {
                h.record(ns);
            }
        }
    }
    print("E-stop frame -> stop frames, gateway core", &h);
}

fn channel_hop() {
    let bus = VirtualBus::new("bench");
    let tx_node = bus.node(NodeOptions::default());
    let rx_node = Arc::new(bus.node(NodeOptions::default()));
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .expect("runtime");
    let (ftx, frx) = sync_channel::<(usize, BusEvent, Instant)>(1 << 14);
    let n = rx_node.clone();
    let (stamp_tx, stamp_rx) = std::sync::mpsc::channel::<Instant>();
    rt.spawn(async move {
        while let Ok(ev) = n.recv_shared().await {
            let _ = ftx.try_send((0, ev, Instant::now()));
        }
    });
    let control = std::thread::spawn(move || {
        let mut h = Histogram::new();
        while h.count() < 5000 {
            match frx.recv_timeout(Duration::from_millis(500)) {
                Ok(_) => {
                    if let Ok(sent) = stamp_rx.try_recv() {
                        h.record(sent.elapsed().as_nanos() as u64);
                    }
                }
                Err(_) => break,
            }
        }
        h
    });
    for i in 0..5000u32 {
        std::thread::sleep(Duration::from_micros(300 + u64::from(i % 7) * 100));
        let f = Frame::new(CanId::Standard(0x005), &[1, 0, 0, 0, 0, 0, 0, 0]).expect("frame");
        let _ = stamp_tx.send(Instant::now());
        tx_node.send_now(&f).expect("send");
    }
    let h = control.join().expect("control thread");
    print(
        "frame on the virtual bus -> control thread (rx task + channel + wake-up)",
        &h,
    );
}

fn two_joint_tick_recorded() {
    use cangate::engine::journal::{Journal, recording_options};
    use cangate::record::recorder::Recorder;
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    let cfg = load(&path).expect("config");
    let out = std::env::temp_dir().join(format!("cangate-bench-{}.mcap", std::process::id()));
    for recorded in [false, true] {
        let mut ls = Lockstep::new(&cfg, 5, &[]).expect("lockstep");
        let db = Arc::new(cfg.database().expect("dbc"));
        let rec = if recorded {
            let o = recording_options(&cfg, "bench", ls.t_ns, db, false).expect("options");
            Some(Recorder::start_with(&out, o).expect("recorder"))
        } else {
            None
        };
        let buses: Vec<String> = cfg.file.buses.iter().map(|b| b.name.clone()).collect();
        let joints: Vec<String> = cfg.file.joints.iter().map(|j| j.name.clone()).collect();
        assert!(ls.run_until_running(3.0), "the demo did not start");
        ls.set_journal(
            rec.as_ref()
                .and_then(Recorder::handle)
                .map(|h| Journal::new(h, &buses, &joints)),
        );
        let mut h = Histogram::new();
        for _ in 0..5000 {
            if !matches!(ls.gw().phase(), Phase::Running { .. }) {
                break;
            }
            let now = ls.advance_to_tick();
            let mut out = Collect::default();
            let t = Instant::now();
            let _ = ls.engine.feed(&Input::Tick, now, &mut out);
            h.record(t.elapsed().as_nanos() as u64);
            out.deliver(&mut ls, now);
        }
        if let Some(s) = ls.gw().supervisor().stops().first() {
            println!(
                "(the 2-joint run stopped after {} ticks: {})",
                h.count(),
                s.cause
            );
        }
        ls.set_journal(None);
        if let Some(r) = rec {
            let stats = r.finish().expect("finish");
            assert_eq!(stats.dropped, 0);
        }
        let name = if recorded {
            "control tick, 2 joints, recording (journal)"
        } else {
            "control tick, 2 joints, not recording"
        };
        print(name, &h);
    }
    let _ = std::fs::remove_file(&out);
}

fn main() {
    if !std::env::args().any(|a| a == "--bench") {
        println!("run with `cargo bench --bench gateway`");
        return;
    }
    six_joint_tick();
    estop_in_core();
    channel_hop();
    two_joint_tick_recorded();
}
