//! `cangate run [--config F] [--duration S] [--fault SPEC]... [--record F.mcap | --no-record]
//! [--summary-json F]`: the gateway. With the default config it drives the simulated arm
//! through its demo trajectory and prints how well it did. It records by default, into
//! `cangate-run-<unix time>.mcap` in the current directory (`cangate resim` re-runs it). The
//! simulated robot, when attached, is built from the config's `[sim]` table.

use std::io::Write as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{anyhow, bail};

use super::realtime::{Realtime, Role};
use super::summary::{RecordingSummary, Summary, SummaryFile, print_summary, summarize};
use super::usage;
use crate::can::socketcan::{SocketCanBus, SocketCanOptions};
use crate::can::virtual_bus::{NodeOptions, VirtualBus, VirtualNode};
use crate::clock::{Clock, SystemClock};
use crate::config::{Config, Interface, Loaded};
use crate::engine::Engine;
use crate::engine::journal::{Journal, WAIT_FOR_RESET_KEY, recording_options};
use crate::engine::live::{self, LiveError, LiveOptions, LiveStats};
use crate::engine::port::{LiveBus, LivePorts};
use crate::gateway::Gateway;
use crate::record::recorder::{RecordError, Recorder};
use crate::sim::SimRobot;
use crate::sim::runner::{VirtualPort, run_realtime};

mod terminal;

pub use terminal::StopRequest;
use terminal::{Terminal, watch_reset_key, watch_signals};

#[derive(clap::Args, Debug)]
pub struct RunArgs {
    /// The config file (default: the built-in `config/gateway.toml`; `cangate config print`).
    #[arg(long, default_value = crate::files::embedded::DEFAULT_CONFIG)]
    pub config: PathBuf,
    /// Stop (controlled) after this many seconds; default: when the trajectory is done.
    #[arg(long)]
    pub duration: Option<f64>,
    /// A fault for the built-in simulated robot, e.g. `estop@4`, `drop:imu@2`, `busoff@2`.
    #[arg(long = "fault", value_name = "SPEC")]
    pub faults: Vec<String>,
    /// Record into this MCAP file (default: `cangate-run-<unix time>.mcap`).
    #[arg(long, value_name = "F.mcap")]
    pub record: Option<PathBuf>,
    /// After a stop, wait for an operator reset (type `r` and Enter) instead of ending the run;
    /// a reset is accepted once no fault is active, and the demo starts over. The run then
    /// ends only at the trajectory's end or on Ctrl-C (no start-up timeout either).
    #[arg(long)]
    pub wait_reset: bool,
    /// Do not record.
    #[arg(long, conflicts_with = "record")]
    pub no_record: bool,
    /// Write the summary as JSON to this file.
    #[arg(long)]
    pub summary_json: Option<PathBuf>,
    /// Seed of the simulated robot's noise and biases; when given, it overrides the config's
    /// `[sim].seed` (default 1).
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
    /// The control loop spins this long before each deadline, µs (0: sleep only; for machines
    /// with a single or emulated CPU, where spinning starves the other processes).
    #[arg(long, default_value_t = 200)]
    pub spin_us: u64,
    /// Put the built-in simulated robot on every bus instead of the config's interfaces: try
    /// a real robot's config (say config/examples/arm6-fd.toml) with no robot and no CAN.
    #[arg(long)]
    pub sim: bool,
    /// What a recording that fails during the run (a full disk) does: `continue` warns and
    /// runs on unrecorded; `stop` ends the run with a controlled stop (exit 1).
    #[arg(long, value_enum, default_value_t = OnRecordFailure::Continue)]
    pub on_record_failure: OnRecordFailure,
    #[command(flatten)]
    pub live: super::live::LiveArgs,
    #[command(flatten)]
    pub zenoh: super::zenoh::ZenohArgs,
}

/// What a recording that fails during the run does to the run.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OnRecordFailure {
    /// Warn at once and run on, unrecorded.
    #[default]
    Continue,
    /// Warn at once and end the run with a controlled stop.
    Stop,
}

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Stop after this long (controlled stop), s; default: when the trajectory is done.
    pub duration_s: Option<f64>,
    /// Faults for the simulated robot (the `--fault` grammar of `cangate sim`).
    pub faults: Vec<String>,
    /// Record into this MCAP file.
    pub record: Option<PathBuf>,
    /// The control loop spins this long before each deadline, µs.
    pub spin_us: u64,
    /// Seed of the simulated robot's noise; `None`: the config's `[sim].seed`.
    pub seed: Option<u64>,
    /// Print a live status line to stderr.
    pub status_line: bool,
    /// Give up when the robot has not started moving this long after start, s.
    pub startup_timeout_s: f64,
    /// After a stop, wait for an operator reset (a line `r` on stdin) instead of ending.
    pub wait_for_reset: bool,
    /// What a failed recording does to the run.
    pub on_record_failure: OnRecordFailure,
    /// The live view's tee (`--live`), Zenoh's (`--zenoh`) or both: the journal's messages go
    /// to it too.
    pub live: Option<super::live::LiveTee>,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            duration_s: None,
            faults: Vec::new(),
            record: None,
            spin_us: 200,
            seed: None,
            status_line: false,
            startup_timeout_s: 5.0,
            wait_for_reset: false,
            on_record_failure: OnRecordFailure::Continue,
            live: None,
        }
    }
}

pub fn run(args: &RunArgs) -> anyhow::Result<u8> {
    let (loaded, config) = checked(args)?;
    let database = Arc::new(loaded.database()?);
    let zenoh_settings = super::zenoh::checked(&args.zenoh, &loaded, &database)?;
    // The summary's file is written at the end, renamed into place; that it can be written is
    // found now, before the run (exit 2).
    let summary_out = match &args.summary_json {
        Some(p) => Some(SummaryFile::create(p)?),
        None => None,
    };
    // The live view listens before the run starts (a port already taken is exit 2).
    let live = super::live::Live::start(
        &args.live,
        Some(database.clone()),
        Some(crate::engine::journal::JOINT_STATE_TOPIC),
        &live_channels(),
    )?;
    // Zenoh's session opens before the run too (an endpoint taken is exit 2).
    let zenoh = super::zenoh::Zenoh::start(zenoh_settings, database)?;
    let stop = StopRequest::default();
    watch_signals(stop.clone())?;
    let record = if args.no_record {
        None
    } else {
        Some(args.record.clone().unwrap_or_else(|| {
            let t = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            PathBuf::from(format!("cangate-run-{t}.mcap"))
        }))
    };
    let opts = RunOptions {
        duration_s: args.duration,
        faults: args.faults.clone(),
        record,
        seed: args.seed,
        spin_us: args.spin_us,
        wait_for_reset: args.wait_reset,
        on_record_failure: args.on_record_failure,
        status_line: std::io::IsTerminal::is_terminal(&std::io::stderr()),
        live: super::zenoh::tee(live.as_ref().map(super::live::Live::tee), zenoh.as_ref()),
        ..RunOptions::default()
    };
    let mut summary = run_gateway(&loaded, &config, &opts, stop)?;
    summary.live = live.map(super::live::Live::finish);
    summary.zenoh = zenoh.map(super::zenoh::Zenoh::finish);
    // From here on, nothing changes how the run ended: a summary file or a stdout that cannot
    // be written is reported, and the exit code stays the outcome's (an E-stop is still 4).
    // The JSON first: a closed stdout must not lose it.
    if let Some(out) = summary_out {
        out.write(&summary);
    }
    let names: Vec<String> = loaded.file.joints.iter().map(|j| j.name.clone()).collect();
    let mut out = std::io::stdout().lock();
    let printed = print_summary(&mut out, &summary, &names)
        .and_then(|()| {
            summary
                .live
                .as_ref()
                .map_or(Ok(()), |l| writeln!(out, "{}", l.line()))
        })
        .and_then(|()| {
            summary
                .zenoh
                .as_ref()
                .map_or(Ok(()), |z| writeln!(out, "{}", z.line()))
        })
        .and_then(|()| out.flush());
    // A reader that went away (`cangate run | head -1`) is not an error at all.
    if let Err(e) = printed
        && e.kind() != std::io::ErrorKind::BrokenPipe
    {
        eprintln!("error: writing the summary: {e}");
    }
    Ok(summary.exit_code())
}

/// The journal's channels the live view advertises before their first message.
fn live_channels() -> Vec<(&'static str, &'static crate::record::recorder::Schema)> {
    use crate::engine::journal as j;
    vec![
        (j::JOINT_STATE_TOPIC, &j::JOINT_STATE_SCHEMA),
        (j::COMMAND_TOPIC, &j::COMMAND_SCHEMA),
        (j::SAFETY_TOPIC, &j::SAFETY_SCHEMA),
        (j::METRICS_TOPIC, &j::METRICS_SCHEMA),
        (j::TIMING_TOPIC, &j::TIMING_SCHEMA),
        (j::TF_TOPIC, &j::TF_SCHEMA),
    ]
}

/// The arguments and the config, checked: bad usage (exit 2) is found here, before anything
/// starts.
fn checked(args: &RunArgs) -> anyhow::Result<(Loaded, Config)> {
    if let Some(d) = args.duration
        && (!d.is_finite() || d <= 0.0)
    {
        return Err(usage(format!(
            "--duration must be a positive number of seconds, not {d}"
        )));
    }
    // A fault that does not parse is bad usage (exit 2), found before anything starts.
    for f in &args.faults {
        crate::sim::fault::parse(f).map_err(|e| {
            usage(format!(
                "--fault '{}': {}: {}",
                super::cut(f),
                super::cut(&e.part),
                e.what
            ))
        })?;
    }
    super::live::checked_addr(&args.live)?;
    let loaded = crate::config::load(&args.config).map_err(|e| usage(e.to_string()))?;
    let report = crate::config::check::check(&loaded);
    let mut config = match report.config {
        Some(c) if report.problems.is_empty() => c,
        _ => {
            let list: Vec<String> = report.problems.iter().map(ToString::to_string).collect();
            return Err(usage(format!(
                "the config has problems (see `cangate check`):\n  {}",
                list.join("\n  ")
            )));
        }
    };
    if args.sim {
        for b in &mut config.buses {
            b.interface = Interface::Sim;
        }
    }
    Ok((loaded, config))
}

/// The SocketCAN interface of every bus, or `None` when the buses are the built-in simulated
/// robot (`--fault` on real buses is bad usage). A validated config never mixes `sim` and
/// SocketCAN buses (`config::validate` refuses it, and `--sim` sets every bus to `sim`), so
/// there is no third case to refuse here.
fn can_interfaces<'c>(cfg: &'c Config, opts: &RunOptions) -> anyhow::Result<Option<Vec<&'c str>>> {
    let names: Option<Vec<&str>> = cfg
        .buses
        .iter()
        .map(|b| match &b.interface {
            Interface::SocketCan(name) => Some(name.as_str()),
            Interface::Sim => None,
        })
        .collect();
    if names.is_some() && !opts.faults.is_empty() {
        return Err(usage(
            "--fault is for the built-in simulated robot; on real buses, pass it to `cangate sim`",
        ));
    }
    Ok(names)
}

/// Where the gateway's ports go: the built-in simulated robot on one in-process bus, or the
/// config's SocketCAN interfaces.
enum Link {
    Sim {
        vbus: VirtualBus,
        robot: Box<SimRobot>,
        ports: LivePorts<VirtualNode>,
    },
    Can(LivePorts<SocketCanBus>),
}

/// Runs the gateway for `loaded` until the trajectory is done, `duration_s` passes, a stop
/// ends the run, or `stop` is asked (a signal: a controlled stop). This is where the simulated
/// robot is attached when the config's buses are `sim`: on a thread of its own, on one
/// in-process bus that carries every config bus.
///
/// Everything that can be refused (the CPUs, the faults and their streams, the buses) is
/// checked before the recording is created; the recording is the last thing made before the
/// run starts. A recording that fails during the run is reported at once on stderr and in the
/// summary's `recording`; the run goes on unrecorded.
pub fn run_gateway(
    loaded: &Loaded,
    cfg: &Config,
    opts: &RunOptions,
    stop: StopRequest,
) -> anyhow::Result<Summary> {
    let realtime = Realtime::new(cfg.realtime.as_ref());
    realtime
        .check_cpus()
        .map_err(|e| usage(format!("{}: {e}", loaded.path.display())))?;
    realtime.lock_memory();
    let db = Arc::new(loaded.database()?);
    let gw = new_gateway(loaded, cfg, opts, &db)?;
    // The bus receive thread: the runtime's one worker, real-time as it starts.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("cangate-rx")
        .on_thread_start(realtime.hook(Role::Rx))
        .enable_all()
        .build()?;
    let link = open_link(loaded, cfg, opts, &db, &gw, &rt)?;
    let reset_asked = Arc::new(AtomicBool::new(false));
    if opts.wait_for_reset {
        watch_reset_key(reset_asked.clone())?;
    }
    let clock: Arc<dyn Clock> = Arc::new(SystemClock);
    let t0 = clock.now_ns();
    let record_failed = Arc::new(AtomicBool::new(false));
    let recorder = start_recorder(loaded, opts, t0, &db, record_failed.clone())?;
    let bus_names: Vec<String> = cfg.buses.iter().map(|b| b.name.clone()).collect();
    let joint_names: Vec<String> = cfg.file.joints.iter().map(|j| j.name.clone()).collect();
    let handle = recorder.as_ref().and_then(Recorder::handle);
    let journal = super::live::handle(handle, opts.live.as_ref())
        .map(|h| Journal::new(h, &bus_names, &joint_names));
    let mut engine = Engine::new(gw, journal);
    let live_opts = live_options(cfg, opts, bus_names);
    let mut term = Terminal {
        stop: stop.clone(),
        reset_asked,
        status_line: opts.status_line,
        sim: None,
        record_stop: (opts.on_record_failure == OnRecordFailure::Stop)
            .then(|| record_failed.clone()),
    };
    let control = Control {
        realtime: &realtime,
        rt: &rt,
        opts: &live_opts,
        clock: clock.clone(),
    };
    let ran = control.drive(&mut engine, link, &mut term);
    rt.shutdown_timeout(Duration::from_millis(200));
    // The recorder finishes once every handle is gone.
    engine.journal = None;
    if let Some(t) = term.sim.take() {
        let _ = t.join();
    }
    let recording = finish_recorder(recorder);
    let (stats, result) = ran?;
    result?;
    let mut summary = summarize(&engine.gw, &cfg.file, &stats, t0);
    summary.realtime = Some(realtime.report());
    summary.recording = recording;
    if let Some(sig) = stop.signal() {
        summary.interrupted_by(sig.name());
    } else if opts.on_record_failure == OnRecordFailure::Stop
        && record_failed.load(Ordering::Relaxed)
    {
        summary.stopped_by_recording_failure();
    }
    Ok(summary)
}

/// The simulated robot and the in-process bus, or the config's SocketCAN interfaces (opened
/// now: a missing one is a runtime failure before anything is recorded).
fn open_link(
    loaded: &Loaded,
    cfg: &Config,
    opts: &RunOptions,
    db: &crate::dbc::Database,
    gw: &Gateway,
    rt: &tokio::runtime::Runtime,
) -> anyhow::Result<Link> {
    Ok(match can_interfaces(cfg, opts)? {
        Some(names) => Link::Can(socketcan_ports(cfg, &names, rt)?),
        None => {
            let robot = Box::new(build_sim(loaded, cfg, opts, db)?);
            let vbus = VirtualBus::new("sim");
            let ports = sim_ports(&vbus, gw, cfg);
            Link::Sim { vbus, robot, ports }
        }
    })
}

/// The gateway of the config, with its model, waiting for a reset when asked to.
fn new_gateway(
    loaded: &Loaded,
    cfg: &Config,
    opts: &RunOptions,
    db: &Arc<crate::dbc::Database>,
) -> anyhow::Result<Gateway> {
    let model: Arc<dyn crate::model::RobotModel> =
        Arc::from(cfg.file.model.build(loaded.base_dir())?);
    crate::model::locked_summary(model.locked()).inspect(|l| eprintln!("model: {l}"));
    let mut gw = Gateway::new(cfg, db, model)?;
    gw.set_wait_for_reset(opts.wait_for_reset);
    Ok(gw)
}

/// The live loop's options: the control period, the run's limits, the bus names.
fn live_options(cfg: &Config, opts: &RunOptions, bus_names: Vec<String>) -> LiveOptions {
    LiveOptions {
        period: Duration::from_secs_f64(1.0 / cfg.control_rate_hz),
        duration_s: opts.duration_s,
        spin_us: opts.spin_us,
        startup_timeout_s: opts.startup_timeout_s,
        bus_names,
    }
}

/// Closes the recording (summary and index) and puts it in place; what became of it.
fn finish_recorder(recorder: Option<Recorder>) -> Option<RecordingSummary> {
    let rec = recorder?;
    let path = rec.path().display().to_string();
    let dropped = rec.dropped();
    Some(match rec.finish_keeping_partial() {
        Ok(stats) => RecordingSummary {
            path,
            complete: true,
            error: None,
            partial: None,
            dropped: stats.dropped,
        },
        Err(f) => RecordingSummary {
            path,
            complete: false,
            error: Some(f.error.to_string()),
            partial: f.partial.map(|p| p.display().to_string()),
            dropped,
        },
    })
}

/// The run's recorder, when recording: metadata, attachments, and what resim must set up the
/// same way. A write that fails during the run is told on stderr at once.
fn start_recorder(
    loaded: &Loaded,
    opts: &RunOptions,
    t0: u64,
    db: &Arc<crate::dbc::Database>,
    failed: Arc<AtomicBool>,
) -> anyhow::Result<Option<Recorder>> {
    let Some(path) = &opts.record else {
        return Ok(None);
    };
    let mut o = recording_options(loaded, "run", t0, db.clone(), false)?;
    o.metadata.insert(
        WAIT_FOR_RESET_KEY.to_string(),
        opts.wait_for_reset.to_string(),
    );
    let nl = if opts.status_line { "\n" } else { "" };
    let then = match opts.on_record_failure {
        OnRecordFailure::Continue => "the run goes on unrecorded",
        OnRecordFailure::Stop => "the run stops (--on-record-failure stop)",
    };
    let on_failure = Box::new(move |e: &RecordError| {
        failed.store(true, Ordering::Relaxed);
        eprintln!("{nl}warning: recording failed: {e}; {then}");
    });
    match Recorder::start_watched(path, o, Some(on_failure)) {
        Ok(r) => Ok(Some(r)),
        // A file that cannot be created (no such directory, read-only) is bad usage, found
        // before anything is sent.
        Err(e @ RecordError::Create { .. }) => Err(usage(format!("--record {e}"))),
        Err(e) => Err(e.into()),
    }
}

/// The gateway's side of the in-process bus: every sim bus is the one in-process bus, and a
/// received frame goes to the config bus its ID is received on.
fn sim_ports(vbus: &VirtualBus, gw: &Gateway, cfg: &Config) -> LivePorts<VirtualNode> {
    let node = Arc::new(vbus.node(NodeOptions {
        capacity: 1 << 14,
        ..NodeOptions::default()
    }));
    let routes = gw.devices().rx_routes();
    LivePorts::shared(node, cfg.buses.len(), routes, "sim")
}

/// One SocketCAN interface per config bus (`names`, in the buses' order), opened in the
/// runtime (sockets register with its reactor when they open).
fn socketcan_ports(
    cfg: &Config,
    names: &[&str],
    rt: &tokio::runtime::Runtime,
) -> anyhow::Result<LivePorts<SocketCanBus>> {
    let _g = rt.enter();
    let mut buses = Vec::with_capacity(cfg.buses.len());
    for (b, name) in cfg.buses.iter().zip(names) {
        let o = SocketCanOptions {
            fd: b.fd,
            ..SocketCanOptions::default()
        };
        let sock = SocketCanBus::open(name, &o).map_err(|e| anyhow!("bus {}: {e}", b.name))?;
        buses.push((Arc::new(sock), name.to_string()));
    }
    Ok(LivePorts::one_per_bus(buses))
}

/// What the control thread runs on.
struct Control<'a> {
    realtime: &'a Arc<Realtime>,
    rt: &'a tokio::runtime::Runtime,
    opts: &'a LiveOptions,
    clock: Arc<dyn Clock>,
}

impl Control<'_> {
    /// The live loop on `link` (starting the simulated robot's thread first, and stopping it
    /// after).
    fn drive(
        &self,
        engine: &mut Engine,
        link: Link,
        term: &mut Terminal,
    ) -> anyhow::Result<(LiveStats, Result<(), LiveError>)> {
        let sim_stop = Arc::new(AtomicBool::new(false));
        let ran = match link {
            Link::Sim { vbus, robot, ports } => {
                let rt = self.realtime.clone();
                term.sim = Some(spawn_sim(*robot, &vbus, sim_stop.clone(), rt)?);
                self.run(engine, ports, term, &[Role::Rx, Role::Sim])
            }
            Link::Can(ports) => self.run(engine, ports, term, &[Role::Rx]),
        };
        if term.status_line {
            eprintln!();
        }
        sim_stop.store(true, Ordering::Relaxed);
        ran
    }

    /// The live loop on a thread of its own, `control`, which applies its real-time setting
    /// first (so that no other thread inherits it), waits for the other real-time threads
    /// (`others`) to have applied theirs, and says in one line what was not applied. With
    /// `required = true` and something not applied it ends there, before anything is sent.
    fn run<B: LiveBus>(
        &self,
        engine: &mut Engine,
        ports: LivePorts<B>,
        op: &mut Terminal,
        others: &[Role],
    ) -> anyhow::Result<(LiveStats, Result<(), LiveError>)> {
        std::thread::scope(|s| {
            let control = std::thread::Builder::new()
                .name("control".into())
                .spawn_scoped(s, || {
                    self.realtime.apply_here(Role::Control);
                    self.realtime.wait_for(others, Duration::from_secs(1));
                    if self.realtime.announce().is_err() {
                        bail!("the real-time setup is required and was not applied");
                    }
                    let clock = self.clock.clone();
                    Ok(live::run(engine, ports, self.rt, self.opts, clock, op))
                })?;
            control
                .join()
                .map_err(|_| anyhow!("the control thread panicked"))?
        })
    }
}

/// The simulated robot of the config's `[sim]` table (the seed `--seed` when given) with the
/// run's faults (a fault on a stream the robot does not have is bad usage, and so is a robot
/// that does not build: `check` warns about it on a real robot's config, for `--sim`).
fn build_sim(
    loaded: &Loaded,
    cfg: &Config,
    opts: &RunOptions,
    db: &crate::dbc::Database,
) -> anyhow::Result<SimRobot> {
    // By default the robot starts at rest at its home pose, the trajectory's first point (the
    // 6-joint arm's q = 0 is stretched out level, more than its shoulder can hold); the
    // gateway's approach moves it there from any other `[sim].start_rad`.
    let mut sim = SimRobot::with_options(
        &cfg.sim_spec(),
        cfg.file.model.build(loaded.base_dir())?,
        db,
        cfg.sim.seed_or(opts.seed),
        cfg.sim.options.clone(),
    )
    .map_err(|e| usage(format!("{}: simulated robot: {e}", loaded.path.display())))?;
    for f in &opts.faults {
        // One the robot does not have (`encoder3` on two joints) is bad usage too.
        sim.add_fault_spec(f)
            .map_err(|e| super::fault_usage(f, &e))?;
    }
    Ok(sim)
}

/// The simulated robot on its own thread, on the in-process bus.
fn spawn_sim(
    mut sim: SimRobot,
    vbus: &VirtualBus,
    stop: Arc<AtomicBool>,
    realtime: Arc<Realtime>,
) -> anyhow::Result<std::thread::JoinHandle<Result<(), String>>> {
    let mut port = VirtualPort::attach(vbus);
    Ok(std::thread::Builder::new()
        .name("sim".into())
        .spawn(move || {
            realtime.apply_here(Role::Sim);
            drop(realtime);
            let r = run_realtime(&mut sim, &mut port, &SystemClock, &stop, None);
            r.map(|_| ()).map_err(|e| e.to_string())
        })?)
}
