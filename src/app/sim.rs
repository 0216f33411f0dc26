//! `cangate sim`: the simulated robot, device side, in real time on a bus until Ctrl-C,
//! SIGTERM, SIGHUP, SIGQUIT or `--duration`. A thin shell: files and signals here, the robot
//! in [`crate::sim`].
//!
//! The robot is built from the config's `[sim]` table (start pose, seed, noise, physics rate).
//! The bus is `--bus IFACE` (a SocketCAN interface that carries every config bus), else the
//! config's own interfaces: a config of several SocketCAN buses (an arm on `can0` and `can1`)
//! gets one socket per bus, each renamed with `--map BUS=IFACE` if wanted, and every frame the
//! robot sends goes out on the bus its ID belongs to. When the config's bus is the in-process
//! `sim` bus, the robot runs on a private in-process bus with nobody else on it (useful as a
//! smoke test; `cangate run` puts its gateway on the same in-process bus through
//! [`run_on_virtual`]).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;

use super::realtime::{Realtime, Role};
use super::usage;
use crate::can::virtual_bus::VirtualBus;
use crate::clock::{Clock, SystemClock};
use crate::config::{self, Interface};

use crate::exit;
use crate::sim::SimRobot;
use crate::sim::runner::{MultiPort, RunStats, SocketCanPort, VirtualPort, run_realtime};

/// Arguments of `cangate sim`.
#[derive(clap::Args, Debug, Clone)]
pub struct SimArgs {
    /// The config file (the robot's joints, sensors, DBC files and bus; default: the built-in
    /// `config/gateway.toml`).
    #[arg(long, value_name = "F", default_value = crate::files::embedded::DEFAULT_CONFIG)]
    pub config: PathBuf,
    /// Run on this SocketCAN interface (vcanN, canN) instead of the config's bus (it then
    /// carries every bus of the config).
    #[arg(long, value_name = "IFACE", conflicts_with = "map")]
    pub bus: Option<String>,
    /// Put the config's bus NAME on interface IFACE instead of its own (repeatable); the
    /// other buses keep the config's interfaces.
    #[arg(long, value_name = "NAME=IFACE")]
    pub map: Vec<String>,
    /// A fault to inject: KIND, then optionally :TARGET, :ARG, @START_S and +DURATION_S, e.g. drop:imu@2,
    /// freeze:encoder1@1.5+0.5, busoff@2, estop@4, human:0.4@2 (repeatable).
    #[arg(long, value_name = "SPEC")]
    pub fault: Vec<String>,
    /// Stop after this many seconds (default: until Ctrl-C, SIGTERM, SIGHUP or SIGQUIT).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Seed of the sensor noise and biases; when given, it overrides the config's `[sim].seed`
    /// (default 1).
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
}

/// Builds the robot of a config file (its `[sim]` table, the seed `seed` when given) with its
/// faults. Errors are usage errors (exit 2).
pub fn build_robot(
    config_path: &Path,
    faults: &[String],
    seed: Option<u64>,
) -> anyhow::Result<(SimRobot, config::Config)> {
    build_robot_db(config_path, faults, seed).map(|(sim, config, _)| (sim, config))
}

/// [`build_robot`], and the config's DBC files as loaded.
fn build_robot_db(
    config_path: &Path,
    faults: &[String],
    seed: Option<u64>,
) -> anyhow::Result<(SimRobot, config::Config, crate::dbc::Database)> {
    let loaded = config::load(config_path).map_err(|e| usage(e.to_string()))?;
    let file_name = config_path.display().to_string();
    let config = match config::validate(&loaded) {
        Ok(c) => c,
        Err(list) => {
            let more = list.len().saturating_sub(1);
            let first = list.first().map(ToString::to_string).unwrap_or_default();
            return Err(usage(if more > 0 {
                format!("{first} (and {more} more problems)")
            } else {
                first
            }));
        }
    };
    let db = loaded
        .database()
        .map_err(|e| usage(format!("{file_name}: gateway.dbc: {e}")))?;
    let model = loaded
        .file
        .model
        .build(loaded.base_dir())
        .map_err(|e| usage(format!("{file_name}: model: {e}")))?;
    let mut sim = SimRobot::with_options(
        &config.sim_spec(),
        model,
        &db,
        config.sim.seed_or(seed),
        config.sim.options.clone(),
    )
    .map_err(|e| usage(format!("{file_name}: {e}")))?;
    for f in faults {
        sim.add_fault_spec(f)
            .map_err(|e| super::fault_usage(f, &e))?;
    }
    Ok((sim, config, db))
}

/// Runs `sim` in real time as a node of the in-process `bus` until `stop` or `duration_s`.
pub fn run_on_virtual(
    sim: &mut SimRobot,
    bus: &VirtualBus,
    clock: &dyn Clock,
    stop: &AtomicBool,
    duration_s: Option<f64>,
) -> anyhow::Result<RunStats> {
    let mut port = VirtualPort::attach(bus);
    let d = duration_s.map(|s| (s * 1e9) as u64);
    Ok(run_realtime(sim, &mut port, clock, stop, d)?)
}

/// `cangate sim`.
pub fn run(args: &SimArgs) -> anyhow::Result<u8> {
    if let Some(d) = args.duration
        && !(d.is_finite() && d >= 0.0)
    {
        return Err(usage(format!(
            "--duration {d}: must be a number of seconds ≥ 0"
        )));
    }
    let (mut sim, config, db) = build_robot_db(&args.config, &args.fault, args.seed)?;
    let link = sim_link(args, &config)?;
    let realtime = Realtime::new(config.realtime.as_ref());
    realtime
        .check_cpus()
        .map_err(|e| usage(format!("{}: {e}", args.config.display())))?;
    realtime.lock_memory();
    let stop = Arc::new(AtomicBool::new(false));
    let signals = spawn_signal_thread(stop.clone())?;
    let clock = SystemClock;
    let d = args.duration.map(|s| (s * 1e9) as u64);
    let result = match &link {
        SimLink::Private => {
            eprintln!(
                "sim: the config's bus is the in-process one; running on a private in-process bus (give --bus vcan0 to reach other programs)"
            );
            let bus = VirtualBus::new("sim");
            // This thread is the robot's from here on (the signal thread started before).
            realtime.apply_here(Role::Sim);
            realtime_ready(&realtime, &[Role::Sim])
                .and_then(|()| run_on_virtual(&mut sim, &bus, &clock, &stop, args.duration))
        }
        SimLink::One(name, fd) => {
            let filters = sim.rx_filters();
            match SocketCanPort::open_with(name, &filters, *fd, realtime.hook(Role::SimRx)) {
                Ok(mut port) => {
                    realtime.apply_here(Role::Sim);
                    realtime_ready(&realtime, &[Role::Sim, Role::SimRx]).and_then(|()| {
                        run_realtime(&mut sim, &mut port, &clock, &stop, d)
                            .map_err(anyhow::Error::from)
                    })
                }
                Err(e) => Err(anyhow::Error::from(e)),
            }
        }
        SimLink::Each(ifaces) => {
            open_each(&sim, &config, &db, ifaces, &realtime).and_then(|mut port| {
                realtime.apply_here(Role::Sim);
                realtime_ready(&realtime, &[Role::Sim, Role::SimRx]).and_then(|()| {
                    run_realtime(&mut sim, &mut port, &clock, &stop, d).map_err(anyhow::Error::from)
                })
            })
        }
    };
    stop.store(true, Ordering::Relaxed);
    let _ = signals.join();
    let st = sim.stats();
    match result {
        Ok(r) => {
            eprintln!(
                "sim: {} physics steps, {} frames and {} bus errors sent ({} refused by a full queue), {} commands received, longest iteration {} µs",
                st.steps,
                r.sent,
                st.bus_errors,
                r.send_failures,
                st.commands,
                r.max_pump_ns / 1000
            );
            Ok(exit::OK)
        }
        Err(e) => {
            eprintln!("error: {}", super::message(&e));
            Ok(exit::RUNTIME)
        }
    }
}

/// Once every thread of `roles` has applied its real-time setting: the one line about what
/// was not applied, and an error when `required = true` asks for it.
fn realtime_ready(realtime: &Realtime, roles: &[Role]) -> anyhow::Result<()> {
    realtime.wait_for(roles, std::time::Duration::from_secs(1));
    realtime
        .announce()
        .map_err(|_| anyhow::anyhow!("the real-time setup is required and was not applied"))
}

/// Where the robot runs.
#[derive(Debug, Clone, PartialEq, Eq)]
enum SimLink {
    /// A private in-process bus (the config's bus is `sim`).
    Private,
    /// One SocketCAN interface for every config bus, and whether it is CAN FD.
    One(String, bool),
    /// One SocketCAN interface per config bus, in the config's order, each with its FD flag.
    Each(Vec<(String, bool)>),
}

/// The robot's link: `--bus IFACE` (every bus on it; FD when the first joint's bus is); else
/// the config's interfaces with `--map NAME=IFACE` applied: the private in-process bus when
/// they are all `sim`, one socket when the config has one bus, one per bus otherwise.
fn sim_link(args: &SimArgs, config: &config::Config) -> anyhow::Result<SimLink> {
    let first = config
        .file
        .joints
        .first()
        .map(|j| j.bus.as_str())
        .unwrap_or("");
    let fd = config
        .buses
        .iter()
        .find(|b| b.name == first)
        .ok_or_else(|| usage(format!("no [[bus]] named '{first}'")))?
        .fd;
    if let Some(i) = &args.bus {
        return Ok(SimLink::One(i.clone(), fd));
    }
    let mut ifaces: Vec<Option<String>> = config
        .buses
        .iter()
        .map(|b| match &b.interface {
            Interface::SocketCan(n) => Some(n.clone()),
            Interface::Sim => None,
        })
        .collect();
    for m in &args.map {
        let (name, iface) = m
            .split_once('=')
            .filter(|(n, i)| !n.is_empty() && !i.is_empty())
            .ok_or_else(|| usage(format!("--map {m}: expected NAME=IFACE, e.g. arm_a=vcan0")))?;
        let k = config
            .buses
            .iter()
            .position(|b| b.name == name)
            .ok_or_else(|| {
                let names: Vec<&str> = config.buses.iter().map(|b| b.name.as_str()).collect();
                usage(format!(
                    "--map {m}: the config has no bus '{name}' (its buses: {})",
                    names.join(", ")
                ))
            })?;
        ifaces[k] = Some(iface.to_string());
    }
    if ifaces.iter().all(Option::is_none) {
        return Ok(SimLink::Private);
    }
    let each: Option<Vec<(String, bool)>> = ifaces
        .iter()
        .zip(&config.buses)
        .map(|(i, b)| i.clone().map(|i| (i, b.fd)))
        .collect();
    let Some(each) = each else {
        let sim: Vec<&str> = ifaces
            .iter()
            .zip(&config.buses)
            .filter(|(i, _)| i.is_none())
            .map(|(_, b)| b.name.as_str())
            .collect();
        return Err(usage(format!(
            "bus {} is the in-process `sim` bus and the others are SocketCAN: give it an interface with --map NAME=IFACE, or --bus IFACE for all",
            sim.join(", ")
        )));
    };
    Ok(match <[_; 1]>::try_from(each) {
        Ok([(i, fd)]) => SimLink::One(i, fd),
        Err(each) => SimLink::Each(each),
    })
}

/// One socket per config bus, and the routing of the robot's frames to them (the gateway
/// device layer's own: the bus on which the gateway expects each ID).
fn open_each(
    sim: &SimRobot,
    config: &config::Config,
    db: &crate::dbc::Database,
    ifaces: &[(String, bool)],
    realtime: &Arc<Realtime>,
) -> anyhow::Result<MultiPort> {
    let devices =
        crate::devices::DeviceLayer::new(&config.roles, db).map_err(|e| usage(e.to_string()))?;
    let filters = sim.rx_filters();
    let ports = ifaces
        .iter()
        .map(|(name, fd)| SocketCanPort::open_with(name, &filters, *fd, realtime.hook(Role::SimRx)))
        .collect::<Result<Vec<_>, _>>()?;
    let names: Vec<&str> = ifaces.iter().map(|(n, _)| n.as_str()).collect();
    eprintln!(
        "sim: on {} (one interface per config bus)",
        names.join(", ")
    );
    Ok(MultiPort::new(ports, move |id| devices.rx_bus(id)))
}

/// A thread that sets `s` on Ctrl-C, SIGTERM, SIGHUP or SIGQUIT, and ends when `s` is set.
fn spawn_signal_thread(s: Arc<AtomicBool>) -> anyhow::Result<std::thread::JoinHandle<()>> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the signal runtime")?;
    Ok(std::thread::spawn(move || {
        rt.block_on(async {
            let poll = async {
                while !s.load(Ordering::Relaxed) {
                    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                }
            };
            tokio::select! {
                _ = super::shutdown_signal() => {}
                () = poll => {}
            }
            s.store(true, Ordering::Relaxed);
        });
    }))
}
