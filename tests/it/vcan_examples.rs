//! The classic-CAN example as two processes (`cangate run` + `cangate sim`), gentle for qemu
//! TCG through [`TempConfig`] edits: `config/examples/odrive-stand.toml` on vcan0, its capture
//! checked byte for byte against docs/drives.md ("ODrive CANSimple"), and its watchdog after
//! `kill -9` of the gateway. (A submodule of `vcan_drives.rs`: its capture helpers.)
//!
//! `config/examples/arm6-myactuator.toml` (two classic buses) runs on vcan0 and vcan3: one
//! `cangate sim` serves both buses, each motor answering on its own.

use super::*;

// ---------------------------------------------------------------------------------------------
// ODrive CANSimple, firmware 0.6: the odrive-stand example (docs/drives.md "ODrive CANSimple")
// ---------------------------------------------------------------------------------------------

/// `config/examples/odrive-stand.toml` made gentle for qemu TCG, the way
/// damiao-two-link-vcan.toml says: vcan0, real-time off, 50 Hz, the estimates at 100 Hz, a 3 s
/// watchdog (the simulated axes apply `watchdog_ms` as if set with odrivetool), streams stale
/// after 2 s, 25 late ticks or a 2 s stall for an overrun stop. The physics stays at 4 kHz:
/// the ODrive's velocity loop (gear 8) is unstable at 1-2 kHz on the light elbow
/// (docs/drives.md, "The simulated ODrive").
fn odrive_stand() -> TempConfig {
    TempConfig::new(
        "config/examples/odrive-stand.toml",
        &[
            ("interface = \"can0\"", "interface = \"vcan0\""),
            ("control_rate_hz = 1000.0", "control_rate_hz = 50.0"),
            ("enabled = true", "enabled = false"),
            ("watchdog_ms = 50.0", "watchdog_ms = 3000.0"),
            ("feedback_rate_hz = 1000.0", "feedback_rate_hz = 100.0"),
            (
                "healthy_interval_ms = 500.0",
                "healthy_interval_ms = 500.0\nfreshness_factor = 3.0\n\
                 freshness_floor_ms = 2000.0\nfreshness_ceiling_ms = 4000.0",
            ),
            (
                "collision_threshold_nm = [5.0, 3.0]",
                "collision_threshold_nm = [5.0, 3.0]\n\n[safety.supervisor]\n\
                 overrun_count = 25\noverrun_tolerance_ms = 2000.0",
            ),
        ],
    )
}

/// 11-bit `node << 5 | cmd`.
fn od(node: u32, cmd: u32) -> CanId {
    std_id(node << 5 | cmd)
}

fn check_odrive(c: &Capture, node: u32) {
    let who = format!("ODrive node {node}");
    // Set_Controller_Mode: u32 3 (position), u32 1 (passthrough).
    let mode = c.first(
        "Set_Controller_Mode",
        is(od(node, 0x0B), &[3, 0, 0, 0, 1, 0, 0, 0]),
    );
    let heartbeat = move |f: &Frame| f.id() == od(node, 0x01) && f.data().len() == 8;
    // CANSimple acknowledges nothing: a heartbeat after the mode is the node's sign of life.
    let alive = c.first_after(mode, "heartbeat after the controller mode", heartbeat);
    // Set_Axis_State: u32 8 (CLOSED_LOOP_CONTROL), then 1 (IDLE), 8 bytes as the DBCs declare.
    let enable = c.first(
        "Set_Axis_State 8",
        is(od(node, 0x07), &[8, 0, 0, 0, 0, 0, 0, 0]),
    );
    // 0.6 heartbeat: u32 axis error 0, u8 state 8.
    let closed = c.first_after(enable, "heartbeat in CLOSED_LOOP_CONTROL", move |f| {
        heartbeat(f) && f.data()[..5] == [0, 0, 0, 0, 8]
    });
    let is_cmd = move |f: &Frame| f.id() == od(node, 0x0C);
    let first_cmd = c.first("Set_Input_Pos", is_cmd);
    let last_cmd = c.last("Set_Input_Pos", is_cmd);
    let idle = c.last(
        "Set_Axis_State 1",
        is(od(node, 0x07), &[1, 0, 0, 0, 0, 0, 0, 0]),
    );
    c.in_order(
        &who,
        &[
            ("the controller mode", mode),
            ("a heartbeat", alive),
            ("the closed-loop request", enable),
            ("its heartbeat", closed),
            ("the last command", last_cmd),
            ("the IDLE request", idle),
        ],
    );
    c.in_order(
        &who,
        &[
            ("the controller mode", mode),
            ("the first command", first_cmd),
        ],
    );
    // Set_Input_Pos: f32 motor turns, i16 vel_ff × 0.001 rev/s, i16 torque_ff × 0.001 N·m; the
    // joint's q = turns · 2π / 8 (gear_ratio 8). The demo's via points reach 0.9 rad.
    let mut reach = 0.0f64;
    for f in c.all(is_cmd) {
        let d = f.data();
        assert_eq!(d.len(), 8, "{who}: {f:?}");
        let turns = f32::from_le_bytes([d[0], d[1], d[2], d[3]]);
        let q = f64::from(turns) * std::f64::consts::TAU / 8.0;
        let vel = f64::from(i16::from_le_bytes([d[4], d[5]])) * 0.001 * std::f64::consts::TAU / 8.0;
        let ff = f64::from(i16::from_le_bytes([d[6], d[7]])) * 0.001;
        assert!(q.abs() <= 0.95, "{who}: {f:?} commands {q} rad");
        assert!(vel.abs() <= 3.0, "{who}: {f:?} feeds {vel} rad/s forward");
        assert!(
            ff.abs() <= 20.0 / 8.0,
            "{who}: {f:?} feeds {ff} N·m forward at the motor"
        );
        reach = reach.max(q.abs());
    }
    assert!(
        reach > 0.5,
        "{who}: the commands never left the start (at most {reach} rad)"
    );
}

#[tokio::test]
#[ignore = "needs vcan0: run tests/vm/run"]
async fn vcan_profiles_odrive_stand_runs_and_sends_the_documented_frames() {
    let _g = serial().await;
    let cfg = odrive_stand();
    // The demo takes 6 s after the enable.
    let c = Capture(run_checked(&cfg, "vcan0", 9).await);
    assert!(c.0.iter().all(|f| !f.is_fd() && !f.id().is_extended()));
    for node in [0, 1] {
        check_odrive(&c, node);
    }
}

#[tokio::test]
#[ignore = "needs vcan0: run tests/vm/run"]
async fn vcan_profiles_odrive_watchdog_idles_the_axes_of_a_killed_gateway() {
    let _g = serial().await;
    let cfg = odrive_stand();
    let mut bus = open("vcan0", &opts());
    let (mut gw, mut sim) = start_pair(&cfg.0, "vcan0", 9);
    // Wait until node 0 reports CLOSED_LOOP_CONTROL, then kill the gateway.
    let end = Instant::now() + Duration::from_secs(30);
    loop {
        if Instant::now() > end {
            let (st, out, err) = gw.terminate(WAIT);
            panic!("node 0 never reported closed loop; the gateway ({st}):\n{out}\n{err}");
        }
        if let Ok(Ok(BusEvent::Frame(f))) = tokio::time::timeout(WAIT, bus.recv()).await
            && f.id() == od(0, 0x01)
            && f.data().get(4) == Some(&8)
        {
            break;
        }
    }
    gw.kill_hard();
    // The watchdog is 3 s. Within 20 s each axis's heartbeat (streamed; listening does not
    // feed the watchdog) says WATCHDOG_TIMER_EXPIRED (0.6: 0x01000000) and IDLE.
    let mut pending = vec![0u32, 1];
    let mut last = std::collections::BTreeMap::new();
    let end = Instant::now() + Duration::from_secs(20);
    while !pending.is_empty() && Instant::now() < end {
        let Ok(Ok(BusEvent::Frame(f))) = tokio::time::timeout(WAIT, bus.recv()).await else {
            continue;
        };
        for node in pending.clone() {
            if f.id() == od(node, 0x01) && f.data().len() == 8 {
                let d = f.data();
                let error = u32::from_le_bytes([d[0], d[1], d[2], d[3]]);
                last.insert(node, (error, d[4]));
                if error & 0x0100_0000 != 0 && d[4] == 1 {
                    pending.retain(|n| *n != node);
                }
            }
        }
    }
    sim.kill_hard();
    assert!(
        pending.is_empty(),
        "nodes {pending:?} never reported the watchdog's expiry; last (error, state): {last:x?}"
    );
}

// ---------------------------------------------------------------------------------------------
// MyActuator RMD-X on two classic buses: the arm6-myactuator example
// ---------------------------------------------------------------------------------------------

/// `config/examples/arm6-myactuator.toml` made gentle for qemu TCG as [`odrive_stand`] is: its
/// buses on vcan0 (joints 1-3) and vcan3 (joints 4-6), real-time off, 50 Hz, 3 s motor
/// watchdogs, streams stale after 2 s, 25 late ticks or a 2 s stall for an overrun stop,
/// physics at 1 kHz, the acceleration limits 10× (see below). At 50 Hz the position loop of
/// every joint is closed in its motor (motion mode kp, kd; the gateway sends the inverse
/// dynamics' feed-forward), and the collision
/// thresholds are raised: under TCG the replies arrive 50-100 ms late, so the momentum
/// observer's residual is not the real arm's. The demo trajectory is the example's own.
fn arm6_myactuator() -> TempConfig {
    TempConfig::new(
        "config/examples/arm6-myactuator.toml",
        &[
            ("interface = \"can0\"", "interface = \"vcan0\""),
            ("interface = \"can1\"", "interface = \"vcan3\""),
            ("control_rate_hz = 500.0", "control_rate_hz = 50.0"),
            // Under TCG the motors' replies arrive with 50-200 ms of jitter, and the joint
            // acceleration the gateway derives from them overshoots 20 rad/s² (25.2 seen).
            ("acceleration_rad_s2 = 20.0", "acceleration_rad_s2 = 200.0"),
            ("enabled = true", "enabled = false"),
            ("watchdog_ms = 50.0", "watchdog_ms = 3000.0"),
            (
                "kp_1_s2 = [900.0, 900.0, 900.0, 0.0, 0.0, 0.0]",
                "kp_1_s2 = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
            ),
            (
                "kd_1_s = [60.0, 60.0, 60.0, 0.0, 0.0, 0.0]",
                "kd_1_s = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
            ),
            (
                "drive_kp_nm_rad = [0.0, 0.0, 0.0, 50.0, 55.0, 57.0]",
                "drive_kp_nm_rad = [400.0, 400.0, 300.0, 50.0, 55.0, 57.0]",
            ),
            (
                "drive_kd_nm_s_rad = [0.0, 0.0, 0.0, 4.8, 4.8, 4.8]",
                "drive_kd_nm_s_rad = [5.0, 5.0, 5.0, 4.8, 4.8, 4.8]",
            ),
            ("freshness_factor = 20.0", "freshness_factor = 3.0"),
            ("freshness_floor_ms = 20.0", "freshness_floor_ms = 2000.0"),
            (
                "freshness_ceiling_ms = 50.0",
                "freshness_ceiling_ms = 4000.0",
            ),
            (
                "collision_threshold_nm = [20.0, 26.0, 15.0, 6.0, 6.0, 6.0]",
                "collision_threshold_nm = [200.0, 200.0, 200.0, 50.0, 50.0, 50.0]\n\n\
                 [safety.supervisor]\noverrun_count = 25\noverrun_tolerance_ms = 2000.0\n\n\
                 [sim]\nphysics_hz = 1000.0",
            ),
        ],
    )
}

#[tokio::test]
#[ignore = "needs vcan0 and vcan3: run tests/vm/run"]
async fn vcan_profiles_arm6_myactuator_runs_on_two_buses_with_one_sim() {
    let _g = serial().await;
    let cfg = arm6_myactuator();
    let cap = Candump::start(&["-d", "-r", "8388608", "vcan0", "vcan3"]).await;
    // The demo takes 6 s after the enable.
    let (gw, sim) = start_pair(&cfg.0, "vcan3", 10);
    let (status, out, err) = gw.wait(RUN_LIMIT);
    let (st, o, e) = sim.terminate(Duration::from_secs(20));
    let text = cap.finish().await;
    assert!(!text.contains("DROPCOUNT"), "candump lost frames:\n{text}");
    let log = read_log(&text);
    let on = |iface: &str| -> Vec<Frame> {
        log.iter()
            .filter(|(i, _, _)| i == iface)
            .map(|(_, f, _)| *f)
            .collect()
    };
    let (a, b) = (Capture(on("vcan0")), Capture(on("vcan3")));
    let all: Vec<Frame> = log.iter().map(|(_, f, _)| *f).collect();
    assert!(
        status.success() && out.contains("no stops"),
        "the run failed ({status}):\n{out}\n{err}\nthe simulated robot ({st}):\n{o}\n{e}\n{}",
        summary(&all)
    );
    assert!(
        e.contains("vcan0, vcan3"),
        "the simulated robot did not open both buses:\n{e}"
    );
    // Each motor's whole sequence on its own bus, and nothing of it on the other.
    let motor = |f: &Frame, id: u32| {
        let raw = match f.id() {
            CanId::Standard(r) => u32::from(r),
            CanId::Extended(r) => r,
        };
        [0x140, 0x240, 0x400, 0x500]
            .iter()
            .any(|base| raw == base + id)
    };
    for (bus, here, there, ids, others) in [
        ("vcan0", &a, &b, [1, 2, 3], [4, 5, 6]),
        ("vcan3", &b, &a, [4, 5, 6], [1, 2, 3]),
    ] {
        for id in ids {
            check_myactuator(here, id, false);
        }
        let strays = here.all(|f| others.iter().any(|&id| motor(f, id)));
        assert!(
            strays.is_empty(),
            "{bus} carries frames of motors {others:?} (theirs are on the other bus): {strays:?}"
        );
        assert!(!there.0.is_empty(), "nothing on the other bus");
    }
}

// ---------------------------------------------------------------------------------------------
// `cangate drive clear|zero` on the wire (docs/drives.md, each profile's "Clear fault", "Zero")
// ---------------------------------------------------------------------------------------------

/// Runs `cangate drive ACTION --joint shoulder` against `cangate sim` on `iface` (the sim
/// started with `faults`); candump's capture of the exchange, and the command's output.
async fn commission(
    cfg: &TempConfig,
    iface: &str,
    action: &str,
    faults: &[&str],
) -> (Capture, String) {
    let cap = Candump::start(&["-d", "-r", "8388608", iface]).await;
    let before = raw_listeners(iface);
    let mut sim = Command::new(CANGATE);
    sim.arg("sim").arg("--config").arg(&cfg.0);
    for f in faults {
        sim.args(["--fault", f]);
    }
    let sim = Background::spawn(&mut sim);
    let deadline = Instant::now() + Duration::from_secs(20);
    while raw_listeners(iface) <= before {
        assert!(
            Instant::now() < deadline,
            "cangate sim: no listener on {iface}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let out = Command::new(CANGATE)
        .args([
            "drive",
            action,
            "--joint",
            "shoulder",
            "--timeout",
            "10",
            "--config",
        ])
        .arg(&cfg.0)
        .output()
        .expect("run cangate drive");
    let (st, o, e) = sim.terminate(Duration::from_secs(20));
    let text = cap.finish().await;
    assert!(!text.contains("DROPCOUNT"), "candump lost frames:\n{text}");
    let c = Capture(read_log(&text).into_iter().map(|(_, f, _)| f).collect());
    let said = format!(
        "cangate drive {action} ({}):\n{}\n{}\nthe simulated robot ({st}):\n{o}\n{e}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{said}\n{}", summary(&c.0));
    (c, said)
}

#[tokio::test]
#[ignore = "needs vcan0: run tests/vm/run"]
async fn vcan_profiles_myactuator_drive_clear_and_zero_send_the_documented_frames() {
    let _g = serial().await;
    let cfg = TempConfig::new("tests/fixtures/profiles/myactuator-vcan.toml", &[]);
    let (servo, reply) = (std_id(0x141), std_id(0x241));
    let frame = |b0: u8| {
        let mut d = [0u8; 8];
        d[0] = b0;
        d
    };
    // Clear, of an over-current ("level 1": only a restart clears it) on a motor that is not
    // running (nothing enabled it, so nothing disables it): the status 1 poll (0x9A) answered
    // with error bits, then 0x76 system reset, then a status 1 without error bits.
    let status = |f: &Frame| {
        let d = f.data();
        f.id() == reply && d.len() == 8 && d[0] == 0x9A
    };
    let (c, said) = commission(
        &cfg,
        "vcan0",
        "clear",
        &["drivefault:joint1:OverCurrent@0+0.2"],
    )
    .await;
    let faulted = c.first("a status 1 with error bits", |f| {
        status(f) && f.data()[6..] != [0, 0]
    });
    let reset = c.first_after(faulted, "0x76 reset after it", is(servo, &frame(0x76)));
    c.first_after(reset, "a status 1 without errors after the reset", |f| {
        status(f) && f.data()[6..] == [0, 0]
    });
    assert!(
        c.all(|f| f.id() == std_id(0x142)).is_empty(),
        "clear talked to motor 2 too:\n{said}"
    );
    // Zero: 0x64 (the present position to ROM), answered with the encoder value written
    // (vendor V4.2 §2.10.4); nothing restarts the motor.
    let (c, said) = commission(&cfg, "vcan0", "zero", &[]).await;
    let zero = c.first("0x64", is(servo, &frame(0x64)));
    c.first_after(zero, "the 0x64 answer", |f| {
        f.id() == reply && f.data().len() == 8 && f.data()[..4] == [0x64, 0, 0, 0]
    });
    assert!(
        c.all(is(servo, &frame(0x76))).is_empty(),
        "zero restarted the motor:\n{said}"
    );
}

#[tokio::test]
#[ignore = "needs vcan1: run tests/vm/run"]
async fn vcan_profiles_damiao_drive_clear_and_zero_send_the_documented_frames() {
    let _g = serial().await;
    let cfg = damiao();
    let special = |last: u8| {
        let mut d = [0xFFu8; 8];
        d[7] = last;
        d
    };
    let cmd = std_id(0x001);
    // Clear, on a motor nothing enabled: its feedback (asked with the 0x7FF refresh) says
    // over-current (status 0xA; byte 0 = status << 4 | id), then FB clear error, then a
    // feedback with status 0 or 1 (no error).
    let (c, said) = commission(&cfg, "vcan1", "clear", &["drivefault:joint1@0+0.2"]).await;
    let faulted = c.first("a feedback with status 0xA", |f| {
        f.id() == std_id(0x011) && f.data().len() == 8 && f.data()[0] == 0xA1
    });
    let clear = c.first_after(faulted, "FB clear after it", is(cmd, &special(0xFB)));
    c.first_after(clear, "a feedback without error after the clear", |f| {
        f.id() == std_id(0x011) && f.data().len() == 8 && f.data()[0] >> 4 <= 1
    });
    assert!(
        c.all(|f| f.id() == std_id(0x002)).is_empty(),
        "clear talked to motor 2 too:\n{said}"
    );
    // Zero: FE (the present position becomes zero), and the motor's feedback after it; never
    // an enable.
    let (c, said) = commission(&cfg, "vcan1", "zero", &[]).await;
    let zero = c.first("FE", is(cmd, &special(0xFE)));
    assert!(
        c.all(is(cmd, &special(0xFC))).is_empty(),
        "zero enabled the motor:\n{said}"
    );
    c.first_after(zero, "a feedback after the zero", |f| {
        f.id() == std_id(0x011) && f.data().len() == 8
    });
}
