//! Safety supervisor benchmark: one `on_tick` for 6 joints in the running state, with every
//! optional input present (accelerations, measured and external torques, tool speed, a
//! person for SSM and reduced speed, a contact for PFL, 8 streams). Budget
//! (docs/ARCHITECTURE.md, "Performance budgets"): one 6-joint control step with inverse
//! dynamics and safety ≤ 20 µs.

use cangate::joints::MAX_JOINTS;
use cangate::safety::JointLimits;
use cangate::safety::{
    Action, BodyRegion, ContactInput, HumanInput, SafetyParams, StreamClass, StreamStatus,
    Supervisor, TickInput,
};
use divan::black_box;

fn main() {
    divan::main();
}

const MS: u64 = 1_000_000;

fn supervisor() -> Supervisor {
    let limits: Vec<JointLimits> = (0..6)
        .map(|_| JointLimits {
            position_rad: [-3.0, 3.0],
            soft_position_rad: [-2.8, 2.8],
            velocity_rad_s: 2.0,
            acceleration_rad_s2: 10.0,
            torque_nm: 50.0,
        })
        .collect();
    let mut s = match Supervisor::new(&SafetyParams::default(), &limits, 500.0, 100.0) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    };
    let t = TickInput::at_rest(&[0.0; 6]);
    s.on_tick(&t, 0);
    if let Err(e) = s.reset(0) {
        panic!("{e}");
    }
    if s.on_tick(&t, 200 * MS) != Action::Run {
        panic!("not running");
    }
    s
}

fn tick() -> TickInput {
    let mut t = TickInput::at_rest(&[0.3, -1.1, 0.7, 2.0, -0.4, 1.3]);
    t.qd_rad_s[..6].copy_from_slice(&[0.5, -0.2, 1.0, -1.5, 0.8, 1.2]);
    t.qd_cmd_rad_s = t.qd_rad_s;
    t.qdd_rad_s2 = Some([1.0; MAX_JOINTS]);
    t.tau_measured_nm = Some([10.0; MAX_JOINTS]);
    t.tau_ext_nm = Some([1.0; MAX_JOINTS]);
    t.tool_speed_m_s = Some(0.2);
    t.human = Some(HumanInput {
        distance_m: 1.5,
        speed_m_s: None,
        robot_speed_toward_m_s: Some(0.2),
    });
    t.contact = Some(ContactInput {
        region: BodyRegion::Forearm,
        force_n: 20.0,
        pressure_n_cm2: Some(30.0),
        transient: false,
    });
    for i in 0..8 {
        t.streams[i] = StreamStatus {
            kind: if i == 7 {
                StreamClass::Heartbeat
            } else {
                StreamClass::Sensor
            },
            last_rx_ns: Some(0),
            max_age_ns: 3 * MS,
        };
    }
    t.n_streams = 8;
    t
}

#[divan::bench]
fn on_tick_6_joints_running(b: divan::Bencher) {
    let mut s = supervisor();
    let mut t = tick();
    let mut now = 200 * MS;
    b.bench_local(|| {
        now += MS;
        t.t_sample_ns = now - 100_000;
        for st in &mut t.streams[..8] {
            st.last_rx_ns = Some(now - 500_000);
        }
        // Positions change every tick (no frozen encoder).
        t.q_rad[0] = 0.3 + (now % 7) as f64 * 1e-4;
        for i in 1..6 {
            t.q_rad[i] += 1e-9;
        }
        let a = s.on_tick(black_box(&t), now);
        black_box(a)
    });
    if s.state() != cangate::safety::SupervisorState::Running {
        panic!("the bench left the running state: {:?}", s.stops());
    }
}

#[divan::bench]
fn on_frame_event_joint_sample(b: divan::Bencher) {
    let mut s = supervisor();
    let mut now = 200 * MS;
    b.bench_local(|| {
        now += 1000;
        let ev = cangate::safety::SafetyInput::Joint {
            joint: 3,
            q_rad: 0.5,
            qd_rad_s: 0.2,
            t_rx_ns: now - 20_000,
        };
        s.on_frame_event(black_box(&ev), now);
    });
    if s.state() != cangate::safety::SupervisorState::Running {
        panic!("the bench left the running state");
    }
}
