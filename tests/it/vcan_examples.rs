//! The classic-CAN example as two processes (`cangate run` + `cangate sim`), gentle for qemu
//! TCG through [`TempConfig`] edits: `config/examples/odrive-stand.toml` on vcan0, its capture
//! checked byte for byte against docs/drives.md ("ODrive CANSimple"), and its watchdog after
//! `kill -9` of the gateway. (A submodule of `vcan_drives.rs`: its capture helpers.)
//!
//! `config/examples/arm6-myactuator.toml` (two classic buses) is not run here: `cangate sim`
//! serves one bus, the first joint's (`src/app/sim.rs`, `sim_interface`).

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
