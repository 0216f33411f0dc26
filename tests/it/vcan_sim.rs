//! The simulated robot in a second process on `vcan0` (`cangate sim --config
//! config/vcan.toml`), driven by the test as a gateway would: the drives enable on command and
//! the encoder frames follow the commanded torques; without commands the drives fault within
//! their watchdog; and injected faults reach the device layer as the right faults.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use cangate::can::{BusEvent, CanBus, Frame};
use cangate::config::load;
use cangate::dbc::{Database, LoadOptions};
use cangate::devices::{DeviceEvent, DeviceLayer, DriveCtrl, FaultKind};

use super::{Background, open, opts, raw_listeners, serial, wait_for_listener};

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");

fn config_path() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/vcan.toml")
        .display()
        .to_string()
}

fn layer() -> DeviceLayer {
    let cfg = load(Path::new(&config_path())).expect("config");
    let dbc: Vec<_> = cfg
        .file
        .gateway
        .dbc
        .iter()
        .map(|d| cfg.resolve(d))
        .collect();
    let db = Database::load(&dbc, &LoadOptions::default()).expect("dbc");
    DeviceLayer::new(&cfg.file.roles(), &db).expect("device layer")
}

fn start_sim(faults: &[&str]) -> Background {
    let before = raw_listeners("vcan0");
    let mut cmd = Command::new(CANGATE);
    cmd.args(["sim", "--config", &config_path()]);
    for f in faults {
        cmd.args(["--fault", f]);
    }
    let sim = Background::spawn(&mut cmd);
    wait_for_listener("vcan0", before, Duration::from_secs(20));
    sim
}

/// Receives for `d`, feeding the device layer; returns its events with their frames.
async fn listen(
    bus: &mut cangate::can::socketcan::SocketCanBus,
    dev: &mut DeviceLayer,
    d: Duration,
) -> Vec<(Frame, DeviceEvent)> {
    let mut out = Vec::new();
    let end = Instant::now() + d;
    while let Some(left) = end.checked_duration_since(Instant::now()) {
        match tokio::time::timeout(left, bus.recv()).await {
            Ok(Ok(BusEvent::Frame(f))) => {
                if let Some(ev) = dev.on_frame(0, &f, f.t_rx_ns()) {
                    out.push((f, ev));
                }
            }
            Ok(Ok(BusEvent::Error(_))) => {}
            Ok(Err(e)) => panic!("receive: {e}"),
            Err(_) => break,
        }
    }
    out
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_sim_process_follows_torque_commands_and_its_watchdog_disables() {
    let _g = serial().await;
    let mut dev = layer();
    let mut bus = open("vcan0", &opts());
    let sim = start_sim(&[]);
    let ctl = dev
        .drive_control(0, DriveCtrl::Enable)
        .expect("enable frame");
    bus.send(&ctl).await.expect("send enable");
    // Push joint 1 with +20 N·m for 0.4 s, a command every 5 ms (well inside the 50 ms watchdog).
    let mut counts = Vec::new();
    let mut enabled = false;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(400) {
        let cmd = dev
            .drive_command(0, 0.0, 0.0, 0.0, 0.0, 20.0)
            .expect("command frame");
        bus.send(&cmd).await.expect("send command");
        for (_, ev) in listen(&mut bus, &mut dev, Duration::from_millis(5)).await {
            match ev {
                DeviceEvent::Encoder(s) if s.joint == 0 => counts.push(s.counts),
                DeviceEvent::DriveStatus(s) if s.joint == 0 => {
                    enabled |= s.state == cangate::devices::DriveState::Enabled
                }
                _ => {}
            }
        }
    }
    assert!(enabled, "drive 1 never reported Enabled");
    assert!(counts.len() > 20, "{} encoder frames", counts.len());
    let first = counts[0];
    let last = *counts.last().expect("some");
    assert!(
        last.wrapping_sub(first) as i32 > 1000,
        "a positive torque moves the joint forward: {first} -> {last}"
    );
    // Silence: the drive's watchdog (50 ms) faults it and its status says so. The exact bound
    // (watchdog + one status period) is tested in-process (tests/it/sim.rs); under qemu's
    // emulated CPU the robot's process lags by a few hundred ms, so only "it happens, within
    // a second" is checked here, over real SocketCAN. The bound is on the status frame's
    // kernel timestamp; the test listens half a second longer, so that a frame stamped within
    // it is not missed because it was read late (listening for only 600 ms failed 2 runs in 20
    // with the host loaded).
    let quiet = Instant::now();
    let last_cmd_ns = cangate::clock::Clock::now_ns(&cangate::clock::SystemClock);
    let mut fault_after = None;
    let mut statuses = Vec::new();
    while quiet.elapsed() < Duration::from_millis(1500) && fault_after.is_none() {
        for (f, ev) in listen(&mut bus, &mut dev, Duration::from_millis(10)).await {
            if let DeviceEvent::DriveStatus(s) = ev
                && s.joint == 0
            {
                statuses.push((f.t_rx_ns().saturating_sub(last_cmd_ns) / 1_000_000, s.fault));
                if s.fault == cangate::devices::DriveFaultCode::CommandTimeout
                    && fault_after.is_none()
                {
                    fault_after = Some(f.t_rx_ns());
                }
            }
        }
    }
    let at = fault_after.unwrap_or_else(|| {
        panic!(
            "the drive never reported a command timeout; its statuses after the last command \
             (ms, fault): {statuses:?}"
        )
    });
    let ms = at.saturating_sub(last_cmd_ns) as f64 / 1e6;
    assert!(
        ms <= 1000.0,
        "command timeout reported {ms:.1} ms after the last command"
    );
    drop(sim);
}

#[tokio::test]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_sim_process_faults_reach_the_device_layer() {
    let _g = serial().await;
    let mut dev = layer();
    let mut bus = open("vcan0", &opts());
    let sim = start_sim(&["crc:encoder1@0.3", "counter:torque2@0.3", "estop@0.3"]);
    let evs = listen(&mut bus, &mut dev, Duration::from_millis(3000)).await;
    let has = |k: fn(&DeviceEvent) -> bool| evs.iter().any(|(_, e)| k(e));
    assert!(
        has(|e| matches!(e, DeviceEvent::Fault(f) if f.kind == FaultKind::Corrupted)),
        "bad CRC not reported; {} events ({:?}); ignored {}",
        evs.len(),
        evs.iter()
            .map(|(_, e)| format!("{e:?}").chars().take(20).collect::<String>())
            .collect::<std::collections::BTreeSet<_>>(),
        dev.ignored()
    );
    assert!(
        has(|e| matches!(e, DeviceEvent::Fault(f) if f.kind == FaultKind::Skipped)),
        "counter jump not reported"
    );
    assert!(
        has(|e| matches!(e, DeviceEvent::EStop(s) if s.pressed)),
        "E-stop press not seen"
    );
    assert!(
        has(|e| matches!(e, DeviceEvent::Encoder(_))),
        "no good encoder frames before the fault"
    );
    drop(sim);
}
