//! The safety supervisor: every fault class reaches its configured stop category, the three
//! stop reactions, the latch and reset, SSM (the S_p = 1.06 m vector), PFL (Table 12.3), the gate,
//! and a property test over random event sequences.

use cangate::can::error::{BusError, ErrorState};
use cangate::joints::{JointCommand, MAX_JOINTS};
use cangate::safety::JointLimits;
use cangate::safety::{
    Action, BodyRegion, CommandKind, ContactInput, DriveReport, E2eKind, FaultClass, FaultDetail,
    HumanInput, ResetRefused, STOP_LOG_LEN, SafetyError, SafetyInput, SafetyParams, StopCategory,
    StreamClass, StreamStatus, Supervisor, SupervisorState, TickInput,
};
use proptest::prelude::*;

const MS: u64 = 1_000_000;
const N: usize = 6;
const STOP_RAMP_MS: f64 = 500.0;
const HEALTHY_MS: f64 = 100.0;
const TAU_MAX: f64 = 50.0;

fn limits() -> Vec<JointLimits> {
    (0..N)
        .map(|_| JointLimits {
            position_rad: [-3.0, 3.0],
            soft_position_rad: [-2.8, 2.8],
            velocity_rad_s: 2.0,
            acceleration_rad_s2: 10.0,
            torque_nm: TAU_MAX,
        })
        .collect()
}

fn new_sup(p: &SafetyParams) -> Supervisor {
    match Supervisor::new(p, &limits(), STOP_RAMP_MS, HEALTHY_MS) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    }
}

fn rest() -> TickInput {
    TickInput::at_rest(&[0.0; N])
}

/// A supervisor that has been reset and has run its healthy interval: `Running` at 200 ms.
fn running(p: &SafetyParams) -> Supervisor {
    let mut s = new_sup(p);
    assert_eq!(s.on_tick(&rest(), 0), Action::Disable);
    assert_eq!(s.reset(0), Ok(()));
    assert_eq!(s.on_tick(&rest(), 50 * MS), Action::Disable);
    assert_eq!(s.on_tick(&rest(), 200 * MS), Action::Run);
    assert_eq!(s.state(), SupervisorState::Running);
    s
}

const T0: u64 = 200 * MS;

fn moving(qd: f64) -> TickInput {
    let mut t = rest();
    t.qd_rad_s = [qd; MAX_JOINTS];
    t
}

fn frame(s: &mut Supervisor, ev: SafetyInput) {
    s.on_frame_event(&ev, T0 + 10_000);
}

fn tick(s: &mut Supervisor, t: TickInput) {
    s.on_tick(&t, T0 + 10_000);
}

fn with_stream(kind: StreamClass, last_rx_ns: Option<u64>) -> TickInput {
    let mut t = rest();
    t.streams[0] = StreamStatus {
        kind,
        last_rx_ns,
        max_age_ns: 3 * MS,
    };
    t.n_streams = 1;
    t
}

/// Makes a fault of `class` happen on a running supervisor.
fn inject(s: &mut Supervisor, class: FaultClass) {
    use FaultClass as F;
    let rx = T0;
    let joint = |q, qd| SafetyInput::Joint {
        joint: 0,
        q_rad: q,
        qd_rad_s: qd,
        t_rx_ns: rx,
    };
    match class {
        F::HardPositionLimit => frame(s, joint(3.1, 0.0)),
        F::SoftPositionLimit => frame(s, joint(2.9, 0.0)),
        F::VelocityLimit => frame(s, joint(0.0, 2.5)),
        F::OutOfRange => frame(s, joint(0.0, 9.0)),
        F::NonFinite => frame(s, joint(f64::NAN, 0.0)),
        F::AccelerationLimit => {
            let mut t = rest();
            t.qdd_rad_s2 = Some([20.0; MAX_JOINTS]);
            tick(s, t);
        }
        F::TorqueLimit => frame(
            s,
            SafetyInput::JointTorque {
                joint: 1,
                tau_nm: -60.0,
                t_rx_ns: rx,
            },
        ),
        F::ReducedSpeed => {
            let mut t = rest();
            t.tool_speed_m_s = Some(0.26);
            t.human = Some(HumanInput {
                distance_m: 1.9,
                speed_m_s: Some(0.0),
                robot_speed_toward_m_s: Some(0.0),
            });
            tick(s, t);
        }
        F::ContactForce => frame(
            s,
            SafetyInput::Wrench {
                force_n: [131.0, 0.0, 0.0],
                t_rx_ns: rx,
            },
        ),
        F::Pfl => {
            let mut t = rest();
            t.contact = Some(ContactInput {
                region: BodyRegion::Sternum,
                force_n: 141.0,
                pressure_n_cm2: None,
                transient: false,
            });
            tick(s, t);
        }
        F::Separation => {
            let mut t = rest();
            t.tool_speed_m_s = Some(0.2);
            t.human = Some(HumanInput {
                distance_m: 1.05,
                speed_m_s: Some(1.6),
                robot_speed_toward_m_s: Some(1.0),
            });
            tick(s, t);
        }
        F::Collision => {
            let mut t = rest();
            let mut ext = [0.0; MAX_JOINTS];
            ext[3] = 11.0; // 20 % of 50 N·m = 10 N·m
            t.tau_ext_nm = Some(ext);
            tick(s, t);
        }
        F::Stale => tick(s, with_stream(StreamClass::Sensor, Some(T0 - 10 * MS))),
        F::Heartbeat => tick(s, with_stream(StreamClass::Heartbeat, Some(T0 - 10 * MS))),
        F::NeverReceived => tick(s, with_stream(StreamClass::Sensor, None)),
        F::Frozen => {
            let mut t = rest();
            t.q_rad = [0.5; MAX_JOINTS];
            t.qd_cmd_rad_s = [1.0; MAX_JOINTS];
            for k in 0..30 {
                s.on_tick(&t, T0 + k * MS);
            }
        }
        F::Plausibility => {
            let mut t = rest();
            t.q_rad = [0.5; MAX_JOINTS];
            t.qd_cmd_rad_s = [1.0; MAX_JOINTS];
            t.drive = [Some(DriveReport {
                q_rad: 0.52,
                qd_rad_s: 1.0,
            }); MAX_JOINTS];
            for k in 0..30 {
                s.on_tick(&t, T0 + k * MS);
            }
        }
        F::E2e => frame(
            s,
            SafetyInput::E2eFault {
                stream: 4,
                kind: E2eKind::Crc,
                t_rx_ns: rx,
            },
        ),
        F::DriveFault => frame(
            s,
            SafetyInput::DriveStatus {
                joint: 2,
                fault_code: Some(0x21),
                t_rx_ns: rx,
            },
        ),
        F::BusErrorPassive => {
            let e = BusError::with_counters(130, 0).with_timestamp(rx);
            let ev = SafetyInput::from_bus_error(0, &e).expect("a state");
            frame(s, ev);
        }
        F::BusOff => {
            let e = BusError::bus_off().with_timestamp(rx);
            let ev = SafetyInput::from_bus_error(1, &e).expect("a state");
            frame(s, ev);
        }
        F::TxQueueFull => frame(s, SafetyInput::TxQueueFull { bus: 0, t_ns: rx }),
        F::EStop => frame(
            s,
            SafetyInput::EStop {
                pressed: true,
                t_rx_ns: rx,
            },
        ),
        F::LoopOverrun => {
            // One stall past the default 20 ms tolerance.
            let mut t = rest();
            t.late_ns = 25 * MS;
            s.on_tick(&t, T0 + 25 * MS);
        }
        F::StopTimeout | F::StandstillLost => unreachable!("escalations are tested apart"),
    }
}

fn all_categories(c: u8) -> SafetyParams {
    let text: String = FaultClass::CONFIGURABLE
        .iter()
        .map(|f| {
            let v = if *f == FaultClass::EStop { c.min(1) } else { c };
            format!("{} = {v}\n", f.name())
        })
        .collect();
    toml::from_str(&format!("[categories]\n{text}")).expect("parses")
}

#[test]
fn every_fault_class_reaches_its_configured_category() {
    for params in [
        SafetyParams::default(),
        all_categories(0),
        all_categories(1),
        all_categories(2),
    ] {
        for class in FaultClass::CONFIGURABLE {
            let mut s = running(&params);
            inject(&mut s, class);
            let want = s.category_of(class);
            let first = s
                .stops()
                .first()
                .unwrap_or_else(|| panic!("{class:?}: no stop"));
            assert_eq!(first.cause.class, class, "{:?}", s.stops());
            assert_eq!(first.category, want, "{class:?}");
            let state = s.state();
            match want {
                StopCategory::Cat0 => {
                    assert_eq!(
                        state,
                        SupervisorState::Stopped { category: want },
                        "{class:?}"
                    )
                }
                // At rest a tick-decided ramp is complete within the same tick.
                StopCategory::Cat1 => assert!(
                    matches!(
                        state,
                        SupervisorState::Stopping {
                            category: StopCategory::Cat1
                        } | SupervisorState::Stopped {
                            category: StopCategory::Cat1
                        }
                    ),
                    "{class:?}: {state:?}"
                ),
                // ... and a category 2 stop on stale data cannot hold: it escalates to 0.
                StopCategory::Cat2 => assert!(
                    matches!(
                        state,
                        SupervisorState::Stopping {
                            category: StopCategory::Cat2
                        } | SupervisorState::Holding
                    ) || matches!(
                        class,
                        FaultClass::Stale
                            | FaultClass::NeverReceived
                            | FaultClass::Frozen
                            | FaultClass::Plausibility
                            | FaultClass::NonFinite
                            | FaultClass::OutOfRange
                    ) && s.stops().last().map(|r| r.cause.class)
                        == Some(FaultClass::StandstillLost),
                    "{class:?}: {state:?}"
                ),
            }
        }
    }
    // The documented defaults.
    let s = new_sup(&SafetyParams::default());
    use FaultClass as F;
    use StopCategory::{Cat0, Cat1};
    for (class, cat) in [
        (F::HardPositionLimit, Cat0),
        (F::SoftPositionLimit, Cat1),
        (F::ReducedSpeed, Cat1),
        (F::Separation, Cat1),
        (F::Pfl, Cat1),
        (F::NeverReceived, Cat0),
        (F::DriveFault, Cat0),
        (F::BusOff, Cat0),
        (F::BusErrorPassive, Cat1),
        (F::EStop, Cat1),
        (F::StopTimeout, Cat0),
        (F::StandstillLost, Cat0),
    ] {
        assert_eq!(s.category_of(class), cat, "{class:?}");
    }
}

/// Encoder against drive: an encoder that stands still while motion is commanded and its
/// drive reports the joint moving is `plausibility` after `frozen_cycles` ticks, and at once
/// (the first cause, before the collision) when the external torque trips on its collapsed
/// velocity; with the drive reporting no motion it is `frozen`; with every encoder moving, an
/// external torque over its threshold stays a collision.
#[test]
fn a_still_encoder_is_judged_against_its_drive() {
    let p = SafetyParams::default();
    let cycles = u64::from(p.frozen_cycles);
    let still = |drive_qd: Option<f64>| {
        let mut t = rest();
        t.q_rad = [0.5; MAX_JOINTS];
        t.qd_cmd_rad_s[1] = 1.0;
        t.drive[1] = drive_qd.map(|qd_rad_s| DriveReport {
            q_rad: 0.52,
            qd_rad_s,
        });
        t
    };
    let first = |s: &Supervisor| s.stops().first().map(|r| r.cause);
    // The drive reports motion: plausibility once the encoder has been still too long.
    let mut s = running(&p);
    for k in 0..=cycles {
        s.on_tick(&still(Some(0.8)), T0 + k * MS);
    }
    assert!(s.stops().is_empty(), "{:?}", s.stops());
    s.on_tick(&still(Some(0.8)), T0 + (cycles + 1) * MS);
    let c = first(&s).expect("a stop");
    assert_eq!(c.class, FaultClass::Plausibility);
    assert!(
        matches!(c.detail, FaultDetail::Plausibility { joint: 1, ticks, drive_qd_rad_s, .. }
            if u64::from(ticks) == cycles + 1 && drive_qd_rad_s == 0.8),
        "{c:?}"
    );
    // The drive reports none (or NaN): the encoder is frozen.
    for drive in [None, Some(0.0), Some(f64::NAN)] {
        let mut s = running(&p);
        for k in 0..=cycles + 1 {
            s.on_tick(&still(drive), T0 + k * MS);
        }
        assert_eq!(
            first(&s).map(|c| c.class),
            Some(FaultClass::Frozen),
            "{drive:?}"
        );
    }
    // The external torque trips two ticks into the stillness, the encoder's samples repeating
    // their count: plausibility first, at once. The same stillness without samples (frames
    // that are only late), or with every encoder moving, is a collision.
    let trip_at_third_tick = |samples: bool, moving: bool| {
        let mut s = running(&p);
        for k in 0..3 {
            let mut t = still(Some(0.8));
            if moving {
                t.q_rad[1] = 0.5 + 0.001 * k as f64;
            }
            if samples {
                let ev = SafetyInput::Joint {
                    joint: 1,
                    q_rad: t.q_rad[1],
                    qd_rad_s: 0.3,
                    t_rx_ns: T0 + k * MS,
                };
                s.on_frame_event(&ev, T0 + k * MS);
            }
            if k == 2 {
                let mut ext = [0.0; MAX_JOINTS];
                ext[0] = 11.0; // 20 % of 50 N·m = 10 N·m
                t.tau_ext_nm = Some(ext);
            }
            s.on_tick(&t, T0 + k * MS);
        }
        s
    };
    let s = trip_at_third_tick(true, false);
    let c = first(&s).expect("a stop");
    assert_eq!(c.class, FaultClass::Plausibility, "{:?}", s.stops());
    assert!(
        matches!(
            c.detail,
            FaultDetail::Plausibility {
                joint: 1,
                ticks: 2,
                ..
            }
        ),
        "{c:?}"
    );
    for (samples, moving) in [(false, false), (true, true)] {
        let s = trip_at_third_tick(samples, moving);
        assert_eq!(
            first(&s).map(|c| c.class),
            Some(FaultClass::Collision),
            "samples {samples}, moving {moving}"
        );
    }
}

#[test]
fn hard_limit_is_decided_on_the_frame_itself() {
    let mut s = running(&SafetyParams::default());
    let t_rx = T0 + 5 * MS;
    let ev = SafetyInput::Joint {
        joint: 4,
        q_rad: -3.01,
        qd_rad_s: -0.5,
        t_rx_ns: t_rx,
    };
    s.on_frame_event(&ev, t_rx + 40_000);
    // No tick in between.
    assert_eq!(
        s.state(),
        SupervisorState::Stopped {
            category: StopCategory::Cat0
        }
    );
    assert_eq!(s.action(t_rx + 40_000), Action::Disable);
    let r = s.stops()[0];
    assert_eq!(r.latency_ns, 40_000);
    assert_eq!(r.t_ns, t_rx + 40_000);
    assert_eq!(r.snapshot.q_rad[4], -3.01);
    assert_eq!(r.snapshot.qd_rad_s[4], -0.5);
    let text = r.cause.to_string();
    assert!(
        text.contains("hard_position_limit: joint[4] at -3.0100 rad (limit -3.0000 rad)"),
        "{text}"
    );
}

/// Simulates a plant that follows the ramp reference exactly, 1 kHz.
fn follow_ramp(s: &mut Supervisor, t_start: u64, max_ms: u64) -> (u64, Vec<f64>) {
    let mut qd_seen = Vec::new();
    let mut act = s.action(t_start);
    for k in 1..=max_ms {
        let t = t_start + k * MS;
        let mut ti = rest();
        if let Action::Ramp {
            q_ref_rad,
            qd_ref_rad_s,
            ..
        } = act
        {
            ti.q_rad = q_ref_rad;
            ti.qd_rad_s = qd_ref_rad_s;
            qd_seen.push(qd_ref_rad_s[0]);
        } else {
            return (k, qd_seen);
        }
        act = s.on_tick(&ti, t);
    }
    (max_ms, qd_seen)
}

#[test]
fn category_1_ramps_to_standstill_within_the_bound_then_disables() {
    let mut s = running(&SafetyParams::default());
    s.on_tick(&moving(1.0), T0);
    inject(&mut s, FaultClass::E2e); // cat 1
    let t_stop = T0 + 10_000;
    assert_eq!(
        s.state(),
        SupervisorState::Stopping {
            category: StopCategory::Cat1
        }
    );
    let (ms, qd) = follow_ramp(&mut s, t_stop, 1000);
    // 1 rad/s at 10 rad/s² → 100 ms, well inside the 500 ms bound.
    assert!((100..=102).contains(&ms), "{ms} ms");
    for w in qd.windows(2) {
        assert!(w[1] <= w[0], "monotone");
        assert!(
            w[0] - w[1] <= 10.0 * 1e-3 + 1e-9,
            "within the acceleration limit"
        );
    }
    assert_eq!(
        s.state(),
        SupervisorState::Stopped {
            category: StopCategory::Cat1
        }
    );
    assert_eq!(s.on_tick(&rest(), t_stop + 2000 * MS), Action::Disable);
    assert_eq!(s.stops().len(), 1, "the completion is not a new stop");
}

#[test]
fn category_1_escalates_to_0_if_standstill_is_late() {
    let mut s = running(&SafetyParams::default());
    s.on_tick(&moving(1.0), T0);
    inject(&mut s, FaultClass::E2e);
    let t_stop = T0 + 10_000;
    // The plant ignores the ramp and keeps moving.
    for k in 1..=500 {
        let a = s.on_tick(&moving(1.0), t_stop + k * MS);
        assert!(matches!(a, Action::Ramp { .. }), "{k} ms: {a:?}");
    }
    let a = s.on_tick(&moving(1.0), t_stop + 501 * MS);
    assert_eq!(a, Action::Disable);
    let last = s.stops().last().expect("escalation recorded");
    assert_eq!(last.cause.class, FaultClass::StopTimeout);
    assert_eq!(last.category, StopCategory::Cat0);
}

fn cat2_params() -> SafetyParams {
    toml::from_str("[categories]\ne2e = 2\n").expect("parses")
}

#[test]
fn category_2_holds_and_escalates_when_standstill_is_lost() {
    let mut s = running(&cat2_params());
    s.on_tick(&moving(-0.5), T0);
    inject(&mut s, FaultClass::E2e);
    let t_stop = T0 + 10_000;
    let (ms, _) = follow_ramp(&mut s, t_stop, 1000);
    assert!(ms <= 60, "{ms}");
    assert_eq!(s.state(), SupervisorState::Holding);
    let Action::Hold { q_hold_rad, .. } = s.action(t_stop + ms * MS) else {
        panic!("{:?}", s.action(0))
    };
    // 0.5 rad/s from q = 0 at 10 rad/s² → q = -0.0125 rad.
    assert!((q_hold_rad[0] + 0.0125).abs() < 1e-3, "{q_hold_rad:?}");
    let mut t = rest();
    t.q_rad = q_hold_rad;
    t.q_rad[2] += 0.015; // inside the 0.02 rad tolerance
    assert!(matches!(
        s.on_tick(&t, t_stop + 200 * MS),
        Action::Hold { .. }
    ));
    t.q_rad[2] += 0.01; // 0.025 rad away
    assert_eq!(s.on_tick(&t, t_stop + 201 * MS), Action::Disable);
    let last = s.stops().last().expect("escalation");
    assert_eq!(last.cause.class, FaultClass::StandstillLost);
    assert_eq!(last.category, StopCategory::Cat0);

    // The hold is also monitored per frame: a joint frame off the hold position escalates
    // before the next tick.
    let mut s = running(&cat2_params());
    inject(&mut s, FaultClass::E2e);
    s.on_tick(&rest(), T0 + MS);
    assert_eq!(s.state(), SupervisorState::Holding);
    let ev = SafetyInput::Joint {
        joint: 5,
        q_rad: 0.05,
        qd_rad_s: 0.0,
        t_rx_ns: T0 + 2 * MS,
    };
    s.on_frame_event(&ev, T0 + 2 * MS + 20_000);
    assert_eq!(s.action(T0 + 2 * MS + 20_000), Action::Disable);
    let last = s.stops().last().expect("escalation");
    assert_eq!(last.cause.class, FaultClass::StandstillLost);
    assert_eq!(last.latency_ns, 20_000);
}

#[test]
fn standstill_is_not_confirmed_on_stale_data() {
    // All stop categories 2 (E-stop 1): a stale stream during a hold escalates to 0.
    let p = all_categories(2);
    let mut s = running(&p);
    inject(&mut s, FaultClass::E2e);
    s.on_tick(&rest(), T0 + MS);
    assert_eq!(s.state(), SupervisorState::Holding);
    s.on_tick(&with_stream(StreamClass::Sensor, Some(T0)), T0 + 10 * MS);
    let last = s.stops().last().expect("escalation");
    assert_eq!(last.cause.class, FaultClass::StandstillLost);
    assert_eq!(s.action(T0 + 10 * MS), Action::Disable);
    // Category 2 ramp ending on stale data: no hold, category 0.
    let mut s = running(&p);
    s.on_tick(&moving(0.1), T0);
    inject(&mut s, FaultClass::E2e);
    s.on_tick(
        &with_stream(StreamClass::Sensor, Some(T0 - 10 * MS)),
        T0 + 50 * MS,
    );
    assert_eq!(
        s.state(),
        SupervisorState::Stopped {
            category: StopCategory::Cat0
        }
    );
    // Category 1 ramp ending on stale data: disabled at the end of the ramp.
    let mut s = running(&SafetyParams::default());
    s.on_tick(&moving(0.1), T0);
    inject(&mut s, FaultClass::E2e);
    s.on_tick(
        &with_stream(StreamClass::Sensor, Some(T0 - 10 * MS)),
        T0 + 50 * MS,
    );
    assert_eq!(
        s.state(),
        SupervisorState::Stopped {
            category: StopCategory::Cat1
        }
    );
}

#[test]
fn estop_is_never_category_2() {
    let p: SafetyParams = toml::from_str("[categories]\nestop = 2\n").expect("parses");
    match Supervisor::new(&p, &limits(), STOP_RAMP_MS, HEALTHY_MS) {
        Err(SafetyError::Invalid { key, reason }) => {
            assert_eq!(key, "categories.estop");
            assert!(reason.contains("never 2"), "{reason}");
        }
        Ok(_) => panic!("accepted an E-stop of category 2"),
    }
    let p: SafetyParams = toml::from_str("[categories]\nestop = 0\n").expect("parses");
    assert!(Supervisor::new(&p, &limits(), STOP_RAMP_MS, HEALTHY_MS).is_ok());
}

#[test]
fn construction_refuses_bad_limits_and_times_by_key() {
    let p = SafetyParams::default();
    let key = |r: Result<Supervisor, SafetyError>| match r {
        Err(SafetyError::Invalid { key, .. }) => key,
        Ok(_) => panic!("accepted"),
    };
    let mut l = limits();
    l[2].soft_position_rad = [-3.5, 2.0];
    assert_eq!(
        key(Supervisor::new(&p, &l, 500.0, 100.0)),
        "joint[2].limits.soft_position_rad"
    );
    // 2 rad/s at 10 rad/s² needs 200 ms.
    assert_eq!(
        key(Supervisor::new(&p, &limits(), 150.0, 100.0)),
        "stop_ramp_ms"
    );
    assert_eq!(
        key(Supervisor::new(&p, &limits(), 500.0, f64::NAN)),
        "healthy_interval_ms"
    );
    let p: SafetyParams = toml::from_str("collision_threshold_nm = [1.0, 2.0]\n").expect("parses");
    assert_eq!(
        key(Supervisor::new(&p, &limits(), 500.0, 100.0)),
        "collision_threshold_nm"
    );
}

#[test]
fn latch_reset_and_healthy_interval() {
    // Fail-safe start: stopped until a reset and a healthy interval.
    let mut s = new_sup(&SafetyParams::default());
    for k in 0..50 {
        assert_eq!(s.on_tick(&rest(), k * 10 * MS), Action::Disable);
    }
    let mut s = running(&SafetyParams::default());
    inject(&mut s, FaultClass::EStop);
    let t = T0 + 10_000;
    // While the E-stop is held, nothing but Ramp/Disable comes out, and reset is refused.
    for k in 1..2000 {
        let a = s.on_tick(&rest(), t + k * MS);
        assert!(!matches!(a, Action::Run), "{a:?}");
        assert_eq!(s.gate(&JointCommand::zeros(N), CommandKind::Motion), None);
        if k % 100 == 0 {
            assert_eq!(
                s.reset(t + k * MS),
                Err(ResetRefused::FaultActive(FaultClass::EStop))
            );
        }
    }
    let t = t + 2000 * MS;
    s.on_frame_event(
        &SafetyInput::EStop {
            pressed: false,
            t_rx_ns: t,
        },
        t,
    );
    // Released but no reset: still latched.
    for k in 0..500 {
        assert_eq!(s.on_tick(&rest(), t + k * MS), Action::Disable);
    }
    let t = t + 500 * MS;
    assert_eq!(s.reset(t), Ok(()));
    assert_eq!(s.state(), SupervisorState::ResetPending);
    assert_eq!(s.on_tick(&rest(), t + 99 * MS), Action::Disable);
    // A fault inside the healthy interval cancels the reset.
    s.on_frame_event(
        &SafetyInput::TxQueueFull {
            bus: 0,
            t_ns: t + 99 * MS,
        },
        t + 99 * MS,
    );
    assert_eq!(
        s.state(),
        SupervisorState::Stopped {
            category: StopCategory::Cat1
        }
    );
    assert_eq!(s.on_tick(&rest(), t + 300 * MS), Action::Disable);
    assert_eq!(s.reset(t + 300 * MS), Ok(()));
    assert_eq!(s.on_tick(&rest(), t + 399 * MS), Action::Disable);
    assert_eq!(s.on_tick(&rest(), t + 400 * MS), Action::Run);
    assert_eq!(s.reset(t + 401 * MS), Err(ResetRefused::NotStopped));
}

#[test]
fn frozen_after_more_than_n_cycles_while_commanded_and_overrun_count() {
    let p: SafetyParams = toml::from_str("frozen_cycles = 5\noverrun_count = 3\n").expect("parses");
    let frozen = |commanded: f64, ticks: u64| {
        let mut s = running(&p);
        let mut t = rest();
        t.q_rad = [0.5; MAX_JOINTS];
        t.qd_cmd_rad_s = [commanded; MAX_JOINTS];
        for k in 0..ticks {
            s.on_tick(&t, T0 + k * MS);
        }
        s.stops().first().map(|r| r.cause.class)
    };
    // The first tick sets the value; then 5 identical ticks are allowed, the 6th trips.
    assert_eq!(frozen(1.0, 6), None);
    assert_eq!(frozen(1.0, 7), Some(FaultClass::Frozen));
    assert_eq!(frozen(0.0, 100), None, "not commanded to move");

    // Late ticks (ms past their first missed deadline): three in a row trip `overrun_count`,
    // and one stall past `overrun_tolerance_ms` (default 20) trips on its own.
    let overrun = |pattern: &[u64]| {
        let mut s = running(&p);
        for (k, &late_ms) in pattern.iter().enumerate() {
            let mut t = rest();
            t.late_ns = late_ms * MS;
            s.on_tick(&t, T0 + k as u64 * 30 * MS);
        }
        s.stops().first().map(|r| (r.cause.class, r.latency_ns))
    };
    assert_eq!(overrun(&[2, 2, 0, 5, 19, 0]), None);
    assert_eq!(
        overrun(&[2, 2, 2]).map(|s| s.0),
        Some(FaultClass::LoopOverrun)
    );
    assert_eq!(overrun(&[20]), None, "at the tolerance");
    assert_eq!(
        overrun(&[0, 25]),
        Some((FaultClass::LoopOverrun, 5 * MS)),
        "past it, with the latency from when the tolerance ran out"
    );
}

#[test]
fn reset_while_stopping_is_refused() {
    let mut s = running(&SafetyParams::default());
    s.on_tick(&moving(1.0), T0);
    inject(&mut s, FaultClass::E2e);
    assert_eq!(s.reset(T0 + MS), Err(ResetRefused::StillStopping));
}

#[test]
fn ssm_reproduces_the_digest_vector() {
    // The illustrative SSM vector (docs/ARCHITECTURE.md, "Facts we rely on"): S_p = 1.06 m;
    // stop at 1.05 m, not at 1.06 m.
    for (d, trips) in [(1.05, true), (1.06, false), (1.2, false)] {
        let mut s = running(&SafetyParams::default());
        let mut t = rest();
        t.tool_speed_m_s = Some(0.2);
        t.human = Some(HumanInput {
            distance_m: d,
            speed_m_s: Some(1.6),
            robot_speed_toward_m_s: Some(1.0),
        });
        s.on_tick(&t, T0 + MS);
        assert_eq!(!s.stops().is_empty(), trips, "{d} m: {:?}", s.stops());
        if trips {
            let c = s.stops()[0].cause.to_string();
            assert!(c.contains("separation: 1.050 m (limit 1.060 m)"), "{c}");
        }
    }
    // Unmeasured human speed: ISO 13855 1.6 m/s, same result. Unknown robot speed: S_p = ∞.
    let mut s = running(&SafetyParams::default());
    let mut t = rest();
    t.human = Some(HumanInput {
        distance_m: 50.0,
        speed_m_s: None,
        robot_speed_toward_m_s: None,
    });
    s.on_tick(&t, T0 + MS);
    assert_eq!(s.stops()[0].cause.class, FaultClass::Separation);
}

#[test]
fn reduced_speed_with_a_person_near() {
    for (v, dist, trips) in [(0.26, 1.5, true), (0.24, 1.5, false), (0.26, 2.5, false)] {
        let mut s = running(&SafetyParams::default());
        let mut t = rest();
        t.tool_speed_m_s = Some(v);
        t.human = Some(HumanInput {
            distance_m: dist,
            speed_m_s: Some(0.0),
            robot_speed_toward_m_s: Some(0.0),
        });
        s.on_tick(&t, T0 + MS);
        assert_eq!(!s.stops().is_empty(), trips, "{v} m/s at {dist} m");
    }
}

#[test]
fn pfl_uses_the_limit_of_each_body_region() {
    let cases = [
        (BodyRegion::Sternum, 139.0, None, false, false),
        (BodyRegion::Sternum, 141.0, None, false, true),
        (BodyRegion::Sternum, 279.0, None, true, false),
        (BodyRegion::Sternum, 281.0, None, true, true),
        (BodyRegion::Shin, 131.0, None, false, true),
        (BodyRegion::Thigh, 219.0, None, false, false),
        (BodyRegion::IndexFingerPad, 10.0, Some(299.0), false, false),
        (BodyRegion::IndexFingerPad, 10.0, Some(301.0), false, true),
        (BodyRegion::IndexFingerPad, 10.0, Some(599.0), true, false),
        (BodyRegion::IndexFingerPad, 10.0, Some(601.0), true, true),
        (BodyRegion::Face, 1.0, None, true, true),
        (BodyRegion::Skull, 0.5, None, false, true),
    ];
    for (region, f, p, transient, trips) in cases {
        let mut s = running(&SafetyParams::default());
        let mut t = rest();
        t.contact = Some(ContactInput {
            region,
            force_n: f,
            pressure_n_cm2: p,
            transient,
        });
        s.on_tick(&t, T0 + MS);
        assert_eq!(
            !s.stops().is_empty(),
            trips,
            "{region:?} {f} N {p:?} transient={transient}"
        );
        if trips {
            assert_eq!(s.stops()[0].cause.class, FaultClass::Pfl);
        }
    }
}

#[test]
fn gate_clamps_torque_and_refuses_motion_when_not_running() {
    let mut s = running(&SafetyParams::default());
    let mut cmd = JointCommand::zeros(N);
    cmd.tau_nm[..N].copy_from_slice(&[100.0, -100.0, 10.0, -50.0, 50.1, 0.0]);
    let out = s
        .gate(&cmd, CommandKind::Motion)
        .expect("passes while running");
    assert_eq!(&out.tau_nm[..N], &[50.0, -50.0, 10.0, -50.0, 50.0, 0.0]);
    assert_eq!(s.gate(&cmd, CommandKind::StopTracking), None);
    let mut bad = cmd;
    bad.tau_nm[3] = f64::NAN;
    assert_eq!(s.gate(&bad, CommandKind::Motion), None);
    assert_eq!(s.gate(&JointCommand::zeros(3), CommandKind::Motion), None);
    s.on_tick(&moving(1.0), T0);
    inject(&mut s, FaultClass::E2e);
    assert_eq!(s.gate(&cmd, CommandKind::Motion), None);
    let track = s
        .gate(&cmd, CommandKind::StopTracking)
        .expect("ramp tracking");
    assert_eq!(track.tau_nm[0], 50.0);
}

#[test]
fn escalation_records_and_bounded_log() {
    let mut s = running(&cat2_params());
    s.on_tick(&moving(1.0), T0);
    inject(&mut s, FaultClass::E2e); // cat 2
    inject(&mut s, FaultClass::TxQueueFull); // cat 1: escalates 2 → 1
    inject(&mut s, FaultClass::TxQueueFull); // same: no new record
    inject(&mut s, FaultClass::HardPositionLimit); // → 0
    let cats: Vec<_> = s.stops().iter().map(|r| r.category).collect();
    assert_eq!(
        cats,
        [StopCategory::Cat2, StopCategory::Cat1, StopCategory::Cat0]
    );
    // Many stop/reset cycles: the log keeps the newest STOP_LOG_LEN and counts the rest.
    let mut s = running(&SafetyParams::default());
    let mut t = T0;
    for _ in 0..STOP_LOG_LEN + 6 {
        t += MS;
        s.on_frame_event(&SafetyInput::TxQueueFull { bus: 0, t_ns: t }, t);
        t += MS;
        s.on_tick(&rest(), t); // at rest: the cat 1 stop completes at once
        assert_eq!(s.reset(t), Ok(()));
        t += 100 * MS;
        assert_eq!(s.on_tick(&rest(), t), Action::Run);
    }
    assert_eq!(s.stops().len(), STOP_LOG_LEN);
    assert_eq!(s.stops_dropped(), 6);
    assert!(s.stops().windows(2).all(|w| w[0].t_ns < w[1].t_ns));
}

#[test]
fn bus_recovery_and_drive_fault_clearing_allow_reset() {
    let mut s = running(&SafetyParams::default());
    inject(&mut s, FaultClass::BusOff);
    assert_eq!(
        s.reset(T0 + MS),
        Err(ResetRefused::FaultActive(FaultClass::BusOff))
    );
    let back = SafetyInput::Bus {
        bus: 1,
        state: ErrorState::Active,
        t_rx_ns: T0 + 2 * MS,
    };
    s.on_frame_event(&back, T0 + 2 * MS);
    s.on_tick(&rest(), T0 + 3 * MS);
    assert_eq!(s.reset(T0 + 3 * MS), Ok(()));
    assert_eq!(s.on_tick(&rest(), T0 + 103 * MS), Action::Run);
}

#[derive(Debug, Clone)]
enum Op {
    Tick {
        dt_ms: u64,
        q: f64,
        qd: f64,
        tau_ext: f64,
        stale: bool,
    },
    Frame(u8, f64),
    Reset,
    Gate([f64; 6]),
}

fn op() -> impl Strategy<Value = Op> {
    // Mostly healthy ticks (so runs do reach Running after resets), some faulty ones.
    let healthy =
        (0u64..30, -2.7f64..2.7, -1.9f64..1.9, -5.0f64..5.0).prop_map(|(dt_ms, q, qd, tau_ext)| {
            Op::Tick {
                dt_ms,
                q,
                qd,
                tau_ext,
                stale: false,
            }
        });
    let any = (
        0u64..30,
        -3.5f64..3.5,
        -3.0f64..3.0,
        -15.0f64..15.0,
        prop::bool::weighted(0.2),
    )
        .prop_map(|(dt_ms, q, qd, tau_ext, stale)| Op::Tick {
            dt_ms,
            q,
            qd,
            tau_ext,
            stale,
        });
    prop_oneof![
        12 => healthy,
        2 => any,
        1 => (0u8..8, -4.0f64..4.0).prop_map(|(k, x)| Op::Frame(k, x)),
        2 => Just(Op::Reset),
        3 => prop::array::uniform6(-200.0f64..200.0).prop_map(Op::Gate),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// No motion command outside the torque limits ever passes the gate, and motion never
    /// resumes after a stop without an accepted reset followed by the healthy interval.
    #[test]
    fn never_unsafe_and_never_unlatched(ops in prop::collection::vec(op(), 1..300)) {
        let mut s = new_sup(&SafetyParams::default());
        let mut t: u64 = 0;
        let mut was_running = false;
        // Time of the reset that may legitimately lead to Running (cleared by any stop).
        let mut accepted_reset: Option<u64> = None;
        let healthy = (HEALTHY_MS * 1e6) as u64;
        for op in ops {
            let before = s.state();
            match op {
                Op::Tick { dt_ms, q, qd, tau_ext, stale } => {
                    t += dt_ms * MS + 1;
                    let mut ti = TickInput::at_rest(&[q; N]);
                    ti.qd_rad_s = [qd; MAX_JOINTS];
                    ti.qd_cmd_rad_s = [qd; MAX_JOINTS];
                    ti.tau_ext_nm = Some([tau_ext; MAX_JOINTS]);
                    ti.streams[0] = StreamStatus {
                        kind: StreamClass::Sensor,
                        last_rx_ns: if stale { Some(0) } else { Some(t) },
                        max_age_ns: 3 * MS,
                    };
                    ti.n_streams = 1;
                    let a = s.on_tick(&ti, t);
                    prop_assert_eq!(matches!(a, Action::Run), s.state() == SupervisorState::Running);
                }
                Op::Frame(k, x) => {
                    let ev = match k {
                        0 => SafetyInput::Joint { joint: ((x * 1000.0).abs() as usize) % (N + 1), q_rad: x, qd_rad_s: x / 4.0, t_rx_ns: t },
                        1 => SafetyInput::EStop { pressed: x > 0.0, t_rx_ns: t },
                        2 => SafetyInput::Bus { bus: 0, state: if x > 0.0 { ErrorState::BusOff } else { ErrorState::Active }, t_rx_ns: t },
                        3 => SafetyInput::DriveStatus { joint: 0, fault_code: (x > 2.0).then_some(7), t_rx_ns: t },
                        4 => SafetyInput::Wrench { force_n: [x * 50.0, 0.0, 0.0], t_rx_ns: t },
                        5 => SafetyInput::JointTorque { joint: 1, tau_nm: x * 20.0, t_rx_ns: t },
                        6 => SafetyInput::E2eFault { stream: 0, kind: E2eKind::Counter, t_rx_ns: t },
                        _ => SafetyInput::TxQueueFull { bus: 0, t_ns: t },
                    };
                    s.on_frame_event(&ev, t);
                    // A hard-limit frame is a category 0 stop on the frame itself.
                    if let SafetyInput::Joint { joint, q_rad, .. } = ev
                        && joint < N
                        && q_rad.abs() > 3.0
                    {
                        let cat0 = SupervisorState::Stopped { category: StopCategory::Cat0 };
                        prop_assert_eq!(s.state(), cat0);
                    }
                }
                Op::Reset => {
                    let ok = s.reset(t).is_ok();
                    if ok && before != SupervisorState::ResetPending && before != SupervisorState::Running {
                        accepted_reset = Some(t);
                    }
                }
                Op::Gate(tau) => {
                    let mut cmd = JointCommand::zeros(N);
                    cmd.tau_nm[..N].copy_from_slice(&tau);
                    for kind in [CommandKind::Motion, CommandKind::StopTracking] {
                        if let Some(out) = s.gate(&cmd, kind) {
                            for i in 0..N {
                                prop_assert!(out.tau_nm[i].abs() <= TAU_MAX, "{:?}", out);
                            }
                            if kind == CommandKind::Motion {
                                prop_assert_eq!(s.state(), SupervisorState::Running);
                            }
                        }
                    }
                }
            }
            let now = s.state();
            if now != SupervisorState::ResetPending && now != SupervisorState::Running {
                accepted_reset = None;
            }
            if now == SupervisorState::Running && !was_running {
                let r = accepted_reset;
                prop_assert!(r.is_some(), "ran without a reset");
                let r = r.unwrap_or(0);
                prop_assert!(t - r >= healthy, "ran {} ns after the reset", t - r);
            }
            was_running = now == SupervisorState::Running;
        }
    }
}
