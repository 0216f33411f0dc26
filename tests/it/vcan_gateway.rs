//! The gateway and the simulated robot as two processes on `vcan0` (config/vcan.toml):
//! the drives are enabled and fed over a real kernel bus, an E-stop ends the run with exit
//! code 4, and killing the gateway with SIGKILL leaves the drives to their watchdogs, which
//! disable them.

use std::path::Path;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use cangate::can::socketcan::{SocketCanBus, SocketCanOptions};
use cangate::can::{BusEvent, CanBus, Frame};

use super::{Background, raw_listeners, serial, wait_for_listener};

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");

fn config() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/vcan.toml")
        .display()
        .to_string()
}

/// Every frame on vcan0 while it runs, from a socket of our own.
struct Tap {
    frames: Arc<Mutex<Vec<Frame>>>,
    rt: tokio::runtime::Runtime,
}

impl Tap {
    fn start() -> Tap {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .expect("runtime");
        let frames = Arc::new(Mutex::new(Vec::new()));
        let f = frames.clone();
        let _g = rt.enter();
        let mut bus = SocketCanBus::open(
            "vcan0",
            &SocketCanOptions {
                error_frames: false,
                ..SocketCanOptions::default()
            },
        )
        .expect("open vcan0");
        rt.spawn(async move {
            while let Ok(ev) = bus.recv().await {
                if let BusEvent::Frame(fr) = ev {
                    f.lock().expect("tap").push(fr);
                }
            }
        });
        Tap { frames, rt }
    }

    fn snapshot(&self) -> Vec<Frame> {
        self.frames.lock().expect("tap").clone()
    }

    /// Waits until a drive-1 status frame says Enabled (state nibble 1).
    fn wait_enabled(&self, within: Duration) -> bool {
        let deadline = Instant::now() + within;
        while Instant::now() < deadline {
            if self
                .snapshot()
                .iter()
                .any(|f| f.id().raw() == 0x181 && f.data().first().is_some_and(|b| b >> 4 == 1))
            {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }
}

fn start_sim(faults: &[&str]) -> Background {
    let before = raw_listeners("vcan0");
    let mut cmd = Command::new(CANGATE);
    cmd.args(["sim", "--config", &config()]);
    for f in faults {
        cmd.args(["--fault", f]);
    }
    let sim = Background::spawn(&mut cmd);
    wait_for_listener("vcan0", before, Duration::from_secs(20));
    sim
}

#[tokio::test(flavor = "multi_thread")]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_gateway_killed_with_sigkill_leaves_the_drives_to_their_watchdogs() {
    let _g = serial().await;
    let tap = Tap::start();
    let sim = start_sim(&[]);
    let mut gw = Background::spawn(Command::new(CANGATE).args([
        "run",
        "--config",
        &config(),
        "--duration",
        "60",
    ]));
    assert!(
        tap.wait_enabled(Duration::from_secs(30)),
        "the gateway never enabled the drives over vcan0"
    );
    std::thread::sleep(Duration::from_millis(300));
    assert!(gw.is_running(), "the gateway ended early");
    gw.kill_hard();
    std::thread::sleep(Duration::from_millis(800));
    let frames = tap.snapshot();
    let last_cmd = frames
        .iter()
        .filter(|f| f.id().raw() == 0x101)
        .map(Frame::t_rx_ns)
        .max()
        .expect("drive commands were sent");
    let off = frames
        .iter()
        .filter(|f| {
            f.id().raw() == 0x181
                && f.t_rx_ns() > last_cmd
                && f.data().first().is_some_and(|b| b >> 4 != 1)
        })
        .map(Frame::t_rx_ns)
        .min()
        .expect("a status frame with the drive no longer enabled after the gateway died");
    let ms = (off - last_cmd) as f64 / 1e6;
    // Watchdog 50 ms, status every 20 ms; the rest is slack for an emulated CPU.
    assert!(
        ms <= 50.0 + 20.0 + 30.0,
        "drive disabled {ms:.1} ms after the last command"
    );
    assert!(
        ms >= 45.0,
        "drive disabled {ms:.1} ms after the last command: before its watchdog?"
    );
    drop(sim);
    drop(tap.rt);
}

#[tokio::test(flavor = "multi_thread")]
#[ignore = "needs vcan0/vcan1: run tests/vm/run"]
async fn vcan_gateway_and_sim_processes_run_and_an_estop_exits_4() {
    let _g = serial().await;
    let tap = Tap::start();
    let sim = start_sim(&["estop@12"]);
    let out =
        std::env::temp_dir().join(format!("cangate-vcan-summary-{}.json", std::process::id()));
    let gw = Command::new(CANGATE)
        .args([
            "run",
            "--config",
            &config(),
            "--duration",
            "40",
            "--summary-json",
        ])
        .arg(&out)
        .output()
        .expect("run the gateway");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap_or_default())
            .unwrap_or(serde_json::Value::Null);
    let frames = tap.snapshot();
    assert!(
        frames.iter().any(|f| f.id().raw() == 0x101),
        "no drive command reached vcan0"
    );
    assert!(
        frames.iter().any(|f| f.id().raw() == 0x011),
        "no drive control frame reached vcan0"
    );
    // The gateway sends nothing but its allowlist.
    let allowed = [0x011, 0x012, 0x101, 0x102, 0x701];
    let mine: Vec<u32> = frames
        .iter()
        .map(|f| f.id().raw())
        .filter(|id| {
            [0x011, 0x012, 0x101, 0x102, 0x701].contains(id) || (*id > 0x100 && *id < 0x180)
        })
        .collect();
    assert!(mine.iter().all(|id| allowed.contains(id)), "{mine:?}");
    let stops = summary["stops"].as_array().cloned().unwrap_or_default();
    assert!(
        stops
            .iter()
            .any(|s| s["cause"].as_str().is_some_and(|c| c.starts_with("estop"))),
        "the E-stop must stop the run: exit {:?}, summary {summary}, stderr {}",
        gw.status.code(),
        String::from_utf8_lossy(&gw.stderr)
    );
    assert_eq!(
        gw.status.code(),
        Some(4),
        "an emergency stop exits 4: {}",
        String::from_utf8_lossy(&gw.stdout)
    );
    drop(sim);
    drop(tap.rt);
    let _ = std::fs::remove_file(&out);
}
