//! Speed and separation monitoring in the product (issue 16, item 4): the gateway's speed
//! override (`gateway/ssm.rs`) against book eq. 12.1 computed here, the hold and the resume,
//! the path kept, no false stops, and `cangate run --fault human:…` with its summary and
//! recording.
//!
//! The configs use the default SSM terms, the digest's illustrative vector (book §12.3.3):
//! T_r 0.1 s, T_s 0.3 s, C 0.05 m, Z_d 0.10 m, Z_r 0.02 m, v_h 1.6 m/s when not measured;
//! reduced speed 0.25 m/s within 2 m. The simulated person walks at 1.6 m/s and the sensor
//! reports that speed.

use std::path::Path;

use cangate::config::load;
use cangate::gateway::Phase;
use cangate::harness::lockstep::Lockstep;

const T_R: f64 = 0.1;
const T_S: f64 = 0.3;
const C_Z: f64 = 0.05 + 0.10 + 0.02;
const REDUCED: f64 = 0.25;
const NEAR: f64 = 2.0;
const HYSTERESIS: f64 = 0.05;

fn bench(cfg: &str, seed: u64, faults: &[&str]) -> Lockstep {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(cfg);
    let cfg = load(&path).expect("config");
    Lockstep::new(&cfg, seed, faults).expect("lockstep")
}

/// The override this test expects, from eq. 12.1 written out here: S_p at standstill
/// S_0 = v_h (T_r + T_s) + C + Z; each m/s of robot speed adds T_r + T_s/2 (S_r = v_r T_r,
/// S_s = v_r T_s / 2); the override keeps 0.02 m + v_h·0.05 s inside, aims at 85 % of the
/// reduced speed in the zone (entered v_h·(T_r + its stop time) early) and holds from S_0 + margin
/// until S_0 + margin + hysteresis.
struct Expect {
    held: bool,
    stop_t: f64,
}

impl Expect {
    fn target(&mut self, d: f64, v_h: Option<f64>, v_path: f64) -> f64 {
        let v_h = v_h.unwrap_or(1.6).max(0.0);
        let s_0 = v_h * (T_R + T_S) + C_Z;
        let margin = 0.02 + v_h * 0.05;
        let v_path = v_path.max(1e-6);
        let mut s: f64 = 1.0;
        if d < NEAR + v_h * (self.stop_t + T_R) {
            s = s.min(0.85 * REDUCED / v_path);
        }
        let v_allow = (d - margin - s_0) / (T_R + T_S.max(self.stop_t) / 2.0);
        self.held = if self.held {
            d <= s_0 + margin + HYSTERESIS
        } else {
            v_allow <= 0.0
        };
        if self.held {
            0.0
        } else {
            s.min(v_allow / v_path).clamp(0.0, 1.0)
        }
    }
}

/// What one run showed.
#[derive(Default, Debug)]
struct Seen {
    ticks: usize,
    lowest_s: f64,
    held_ticks: usize,
    /// Ticks on which the robot moved (tool faster than 0.02 m/s) closer than S_p at its
    /// measured speed.
    violations: usize,
    /// The largest tool speed within `NEAR`.
    zone_speed: f64,
    /// Separation below S_p while standing still.
    below_at_rest: usize,
}

/// Runs `b` for `secs` of simulated time, checking each running tick's s against
/// [`Expect`] and the tool speed against S_p and the reduced speed.
fn run_checked(b: &mut Lockstep, secs: f64) -> Seen {
    let mut e = Expect {
        held: false,
        stop_t: 1.0 / b.gw().speed_override().rate_bound(),
    };
    let mut seen = Seen {
        lowest_s: 1.0,
        ..Seen::default()
    };
    let end = b.t_ns + (secs * 1e9) as u64;
    let mut v_path = b.gw().speed_override().path_speed();
    let model = b.gw().model().clone();
    let mut jac = nalgebra::Matrix6xX::zeros(b.gw().dof());
    while b.t_ns < end {
        if !b.step() {
            continue;
        }
        let o = b.gw().speed_override();
        if matches!(b.gw().phase(), Phase::Running { .. }) {
            let s = o.sample();
            if let Some(d) = s.separation_m {
                e.stop_t = 1.0 / o.rate_bound();
                let want = e.target(d, s.human_speed_m_s, v_path);
                assert!(
                    (s.s_target - want).abs() < 1e-9,
                    "t {:.3} s: d {d} m, v_h {:?}: s target {} but eq. 12.1 gives {want}",
                    b.t_ns as f64 / 1e9,
                    s.human_speed_m_s,
                    s.s_target
                );
                // The measured tool speed against S_p (independently: |J_v q̇|).
                model.jacobian(b.gw().q(), &mut jac).expect("jacobian");
                let qd = b.gw().qd();
                let v: f64 = (0..3)
                    .map(|r| {
                        (0..qd.len())
                            .map(|j| jac[(r, j)] * qd[j])
                            .sum::<f64>()
                            .powi(2)
                    })
                    .sum::<f64>()
                    .sqrt();
                let v_h = s.human_speed_m_s.unwrap_or(1.6).max(0.0);
                let s_p = v_h * (T_R + T_S) + v * T_R + v * T_S / 2.0 + C_Z;
                if d < s_p && v > 0.02 {
                    seen.violations += 1;
                }
                if d < s_p && v <= 0.02 {
                    seen.below_at_rest += 1;
                }
                if d < NEAR {
                    seen.zone_speed = seen.zone_speed.max(v);
                }
            }
            seen.ticks += 1;
            seen.lowest_s = seen.lowest_s.min(s.s);
            seen.held_ticks += usize::from(s.held);
        }
        v_path = o.path_speed();
    }
    seen
}

/// A person walks in to 0.4 m, stands, and leaves at 3 s (`--fault human:0.4@1+2`): the
/// override is the formula's on every tick, slows to the reduced speed, holds while the person
/// approaches, and resumes by itself;
/// the run completes with no stop. Several seeds (sensor noise). On the code before the
/// override this run ended in `reduced_speed` (issue 16: 0.2554 m/s against 0.25).
#[test]
fn the_override_follows_the_formula_holds_and_resumes() {
    for seed in [1, 2, 3] {
        let mut b = bench("config/gateway.toml", seed, &["human:0.4@1+2"]);
        let seen = run_checked(&mut b, 10.0);
        let stops = b.gw().supervisor().stops();
        assert!(stops.is_empty(), "seed {seed}: {stops:?}");
        assert_eq!(b.gw().phase(), Phase::Done, "seed {seed}: completes");
        assert_eq!(seen.violations, 0, "seed {seed}: {seen:?}");
        assert!(seen.zone_speed < REDUCED, "seed {seed}: {seen:?}");
        assert!(seen.held_ticks > 100 && seen.lowest_s == 0.0, "{seen:?}");
        let r = b.gw().speed_override().report();
        let (slowed, hold, end, resumed) = (
            r.slowed_ns.expect("slowed"),
            r.hold_ns.expect("held"),
            r.hold_end_ns.expect("hold ended"),
            r.resumed_ns.expect("resumed"),
        );
        assert!(slowed < hold && hold < end && end < resumed, "{r:?}");
        // The person, walking from the start, stands at 0.4 m from 2.875 s of simulated time
        // (3.875 s on the bench clock, which starts at 1 s): with the measured speed 0, S_p at
        // rest is 0.17 m, and with margin and hysteresis (0.24 m) below 0.4 m the hold ends
        // (book §12.3.3: resume at ≥ S_p). Full speed once the person has left the zone.
        assert!((3.875e9..3.9e9).contains(&(end as f64)), "{r:?}");
        assert!(resumed > 4.0e9 as u64, "{r:?}");
    }
}

/// `--fault human:0.05@1`: the person comes to 0.05 m and stays. The override holds the robot
/// before the separation reaches S_p, so the separation falls below S_p (0.17 m at rest, the
/// person standing) only while the robot stands still: that is not a violation of the monitored
/// limit, and no protective stop follows; the robot holds (category 2 by the override, drives
/// powered) until the run is ended. Then `human:0.05@1+3`: it resumes and completes.
#[test]
fn a_person_who_stays_is_held_for_and_one_who_leaves_is_resumed_for() {
    let mut b = bench("config/gateway.toml", 1, &["human:0.05@1"]);
    let seen = run_checked(&mut b, 8.0);
    assert!(
        b.gw().supervisor().stops().is_empty(),
        "{:?}",
        b.gw().supervisor().stops()
    );
    assert!(
        matches!(b.gw().phase(), Phase::Running { .. }),
        "still holding"
    );
    assert_eq!(seen.violations, 0, "{seen:?}");
    assert!(
        seen.below_at_rest > 1000,
        "below S_p at standstill: {seen:?}"
    );
    let o = b.gw().speed_override();
    assert!(o.sample().held && o.sample().s == 0.0);
    assert!(o.report().resumed_ns.is_none());
    let drives_on = b.gw().supervisor().state() == cangate::safety::SupervisorState::Running;
    assert!(
        drives_on,
        "the supervisor still runs: position held under power"
    );

    let mut b = bench("config/gateway.toml", 1, &["human:0.05@1+3"]);
    let seen = run_checked(&mut b, 12.0);
    assert!(b.gw().supervisor().stops().is_empty());
    assert_eq!(b.gw().phase(), Phase::Done);
    assert_eq!(seen.violations, 0);
    let r = b.gw().speed_override().report();
    assert!(r.hold_end_ns.is_some() && r.resumed_ns.is_some(), "{r:?}");
}

/// The scaled run passes through the joint positions of the unscaled one: every reference
/// point of the run with the person lies on the unscaled reference path (sampled every tick,
/// at most ~1 mrad apart), and the measured positions stay as close to it as tracking allows.
#[test]
fn the_scaled_run_keeps_the_path() {
    let collect = |faults: &[&str]| {
        let mut b = bench("config/gateway.toml", 1, faults);
        let (mut r, mut q) = (Vec::new(), Vec::new());
        while b.t_ns < 12_000_000_000 {
            if b.step() && matches!(b.gw().phase(), Phase::Running { .. }) {
                r.push([b.gw().q_ref()[0], b.gw().q_ref()[1]]);
                q.push([b.gw().q()[0], b.gw().q()[1]]);
            }
        }
        (r, q)
    };
    let (path, _) = collect(&[]);
    let (r, q) = collect(&["human:0.4@1+2"]);
    assert!(
        r.len() > path.len() + 500,
        "slower: {} vs {}",
        r.len(),
        path.len()
    );
    let off = |p: &[f64; 2]| {
        path.iter()
            .map(|a| ((a[0] - p[0]).powi(2) + (a[1] - p[1]).powi(2)).sqrt())
            .fold(f64::INFINITY, f64::min)
    };
    let worst_ref = r.iter().map(off).fold(0.0, f64::max);
    let worst_q = q.iter().map(off).fold(0.0, f64::max);
    assert!(
        worst_ref < 1.5e-3,
        "reference off the path by {worst_ref} rad"
    );
    assert!(worst_q < 0.02, "robot off the path by {worst_q} rad");
}

/// No false stops: every shipped config with a distance sensor runs its demo with nobody near
/// at full speed (s = 1 throughout), several seeds, and the arm6 examples with the person of
/// `human:0.4@1+2` slow down, hold and resume without a stop.
#[test]
fn no_false_stops_on_the_configs_with_a_distance_sensor() {
    for seed in [1, 4, 9] {
        let mut b = bench("config/gateway.toml", seed, &[]);
        let seen = run_checked(&mut b, 9.0);
        assert!(b.gw().supervisor().stops().is_empty(), "seed {seed}");
        assert_eq!(b.gw().phase(), Phase::Done);
        assert_eq!(seen.lowest_s, 1.0, "seed {seed}: never slowed");
    }
    // The 6-joint examples are slow in a debug build: 4 s nominal, 6 s with the person.
    for cfg in [
        "config/examples/arm6-classic.toml",
        "config/examples/arm6-fd.toml",
    ] {
        let mut b = bench(cfg, 2, &[]);
        let seen = run_checked(&mut b, 4.0);
        assert!(b.gw().supervisor().stops().is_empty(), "{cfg}");
        assert!(seen.ticks > 2000 && seen.lowest_s == 1.0, "{cfg}: {seen:?}");
        let mut b = bench(cfg, 1, &["human:0.4@1+2"]);
        let seen = run_checked(&mut b, 6.0);
        let stops = b.gw().supervisor().stops();
        assert!(stops.is_empty(), "{cfg}: {stops:?}");
        assert_eq!(seen.violations, 0, "{cfg}: {seen:?}");
        let r = b.gw().speed_override().report();
        assert!(
            r.slowed_ns.is_some() && r.holds > 0 && r.resumed_ns.is_some(),
            "{cfg}: {r:?}"
        );
    }
}

/// `cangate run --fault human:0.4@1+2` on the default config: exit 0, the summary's override
/// line (slow-down, hold, resume, closest separation against S_p), and s and S_p in the
/// recording's `/gateway/command`.
#[test]
fn run_with_a_person_completes_and_records_the_override() {
    let dir = std::env::temp_dir().join(format!("cangate-it-ssm-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let (json, rec) = (dir.join("summary.json"), dir.join("run.mcap"));
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_cangate"))
        .args([
            "run",
            "--fault",
            "human:0.4@1+2",
            "--spin-us",
            "0",
            "--config",
        ])
        .arg(&config)
        .arg("--summary-json")
        .arg(&json)
        .arg("--record")
        .arg(&rec)
        .output()
        .expect("cangate run");
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = text
        .lines()
        .find(|l| l.contains("speed override: slowed from"))
        .unwrap_or_else(|| panic!("no override line: {text}"));
    assert!(
        line.contains("held 1 time(s)") && line.contains("full speed again"),
        "{line}"
    );
    // The person stops at 0.4 m; the distance sensor reads it with its noise (a live run:
    // 0.398 m seen), so within 3 cm, not the printed digits.
    let closest: f64 = line
        .split("closest separation ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no closest separation in {line}"));
    assert!(
        (closest - 0.4).abs() < 0.03 && line.contains("S_p"),
        "{line}"
    );
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&json).expect("json")).expect("parses");
    assert_eq!(s["ssm"]["lowest_s"], 0.0, "{}", s["ssm"]);
    assert!(s["ssm"]["resumed_s"].as_f64().is_some(), "{}", s["ssm"]);

    let buf = std::fs::read(&rec).expect("recording");
    let (mut n, mut slowed, mut held, mut s_p) = (0, 0, 0, 0);
    for m in mcap::MessageStream::new(&buf).expect("an MCAP file") {
        let m = m.expect("message");
        if m.channel.topic != "/gateway/command" {
            continue;
        }
        let v: serde_json::Value = serde_json::from_slice(&m.data).expect("json");
        n += 1;
        let o = v["speed_override"].as_f64().expect("speed_override");
        slowed += usize::from(o < 1.0);
        held += usize::from(o == 0.0);
        s_p += usize::from(v["s_p_m"].as_f64().is_some_and(|x| x > 0.1));
    }
    assert!(
        n > 5000 && slowed > 500 && held > 100 && s_p > 5000,
        "{n} {slowed} {held} {s_p}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
