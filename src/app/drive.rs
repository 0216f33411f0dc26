//! `cangate drive`: commissioning of one joint's drive, with the gateway not running. It
//! speaks the drive's own protocol (its profile, or the DBC's drive messages) through the
//! same device layer as `cangate run`:
//!
//! - `status`: asks the drive for its state (a poll where the profile needs one) and prints it;
//! - `clear`: disables the drive and sends its clear-fault sequence, then asks again; exit 1 if
//!   it still reports a fault;
//! - `zero`: disables the drive and makes its present position its zero (the profile's
//!   set-zero sequence, docs/drives.md), then prints the position it reports after.
//!
//! Nothing here enables a drive: it is left disabled. `--sim` talks to the built-in simulated
//! robot instead of the bus (a dry run of the same exchange; `--fault` injects into it).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, anyhow};

use super::realtime::{Realtime, Role};
use super::usage;
use crate::can::socketcan::{SocketCanBus, SocketCanOptions};
use crate::can::virtual_bus::{NodeOptions, VirtualBus};
use crate::can::{BusEvent, CanBus, Frame};
use crate::clock::{Clock, SystemClock};
use crate::config::{Config, Interface};
use crate::devices::profile::FrameBuf;
use crate::devices::{DeviceEvent, DeviceLayer, DriveCtrl, DriveState, DriveStatus};
use crate::exit;

/// Arguments of `cangate drive`.
#[derive(clap::Args, Debug, Clone)]
pub struct DriveArgs {
    /// What to do: `status`, `clear` (clear a fault) or `zero` (the present position becomes
    /// the drive's zero).
    #[arg(value_enum)]
    pub action: DriveAction,
    /// The config file (the joint's drive, its bus and its ranges; default: the built-in
    /// `config/gateway.toml`).
    #[arg(long, value_name = "F", default_value = crate::files::embedded::DEFAULT_CONFIG)]
    pub config: PathBuf,
    /// The joint whose drive to talk to, by its name in the config.
    #[arg(long, value_name = "NAME")]
    pub joint: String,
    /// Talk to the built-in simulated robot instead of the config's bus (a dry run).
    #[arg(long)]
    pub sim: bool,
    /// With `--sim`: a fault to inject into the simulated robot (as `cangate sim --fault`).
    #[arg(long, value_name = "SPEC", requires = "sim")]
    pub fault: Vec<String>,
    /// How long to wait for each answer of the drive, s.
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    pub timeout: f64,
}

/// What `cangate drive` does.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveAction {
    Status,
    Clear,
    Zero,
}

/// How often a request is repeated while no answer came, ms.
const RETRY_MS: u64 = 100;
/// How long the answers that follow a drive's first are waited for, ms.
const SETTLE_MS: u64 = 30;
/// How long a cleared drive is watched (asked every [`RETRY_MS`]) for the fault to come back,
/// ms.
const CONFIRM_MS: u64 = 300;
/// A drive that reports a position this far from zero after `zero` is reported, rad.
const ZERO_TOLERANCE_RAD: f64 = 0.01;

/// `cangate drive`.
pub fn run(args: &DriveArgs) -> anyhow::Result<u8> {
    if !(args.timeout.is_finite() && args.timeout > 0.0 && args.timeout <= 60.0) {
        return Err(usage(format!(
            "--timeout {}: must be a number of seconds in (0, 60]",
            args.timeout
        )));
    }
    let (mut dev, config, joint) = device_layer(args)?;
    let bus_index = dev
        .drive_bus(joint)
        .ok_or_else(|| usage(format!("joint '{}' has no drive", args.joint)))?;
    let bus = config
        .buses
        .get(bus_index)
        .ok_or_else(|| anyhow!("joint '{}': no bus {bus_index}", args.joint))?;
    if args.action == DriveAction::Zero && !dev.is_profile(joint) {
        return Err(usage(format!(
            "joint '{}': its drive is described by a DBC, which has no set-zero message (a drive profile has one)",
            args.joint
        )));
    }
    let what = dev
        .drive_profile(joint)
        .map_or_else(|| "DBC drive".to_string(), |(d, _, _)| d);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the runtime")?;
    let session = Session {
        joint,
        bus_index,
        timeout: Duration::from_secs_f64(args.timeout),
        clock: SystemClock,
    };
    if args.sim {
        println!(
            "drive: {} ({what}) on the built-in simulated robot",
            args.joint
        );
        let (mut robot, sim_config) = super::sim::build_robot(&args.config, &args.fault, None)?;
        // The simulated robot's thread is scheduled as `run --sim` schedules it: on a loaded
        // host at normal priority it falls behind real time, and its answers with it.
        let realtime = Realtime::new(sim_config.realtime.as_ref());
        let vbus = VirtualBus::new("sim");
        let mut node = vbus.node(NodeOptions::default());
        let stop = Arc::new(AtomicBool::new(false));
        let robot_stop = stop.clone();
        let robot_bus = vbus.clone();
        let handle = std::thread::Builder::new()
            .name("sim".into())
            .spawn(move || {
                realtime.apply_here(Role::Sim);
                super::sim::run_on_virtual(&mut robot, &robot_bus, &SystemClock, &robot_stop, None)
            })?;
        let out = rt.block_on(session.act(args.action, &mut node, &mut dev));
        stop.store(true, Ordering::Relaxed);
        let joined = handle
            .join()
            .map_err(|_| anyhow!("the simulated robot panicked"))?;
        joined.context("the simulated robot")?;
        return out;
    }
    let Interface::SocketCan(iface) = &bus.interface else {
        return Err(usage(format!(
            "bus '{}' is the in-process simulated one: give --sim",
            bus.name
        )));
    };
    println!(
        "drive: {} ({what}) on bus {} ({iface})",
        args.joint, bus.name
    );
    let _g = rt.enter();
    let opts = SocketCanOptions {
        fd: bus.fd,
        ..SocketCanOptions::default()
    };
    let mut sock =
        SocketCanBus::open(iface, &opts).map_err(|e| anyhow!("bus {}: {e}", bus.name))?;
    rt.block_on(session.act(args.action, &mut sock, &mut dev))
}

/// The config's device layer, the config, and the joint's index. Bad usage (exit 2) when the
/// config does not pass `cangate check` or has no such joint.
fn device_layer(args: &DriveArgs) -> anyhow::Result<(DeviceLayer, Config, usize)> {
    let loaded = crate::config::load(&args.config).map_err(|e| usage(e.to_string()))?;
    let report = crate::config::check::check(&loaded);
    let config = match report.config {
        Some(c) if report.problems.is_empty() => c,
        _ => {
            let list: Vec<String> = report.problems.iter().map(ToString::to_string).collect();
            return Err(usage(format!(
                "the config has problems (see `cangate check`):\n  {}",
                list.join("\n  ")
            )));
        }
    };
    let file = args.config.display();
    let joint = loaded
        .file
        .joints
        .iter()
        .position(|j| j.name == args.joint)
        .ok_or_else(|| {
            let names: Vec<&str> = loaded.file.joints.iter().map(|j| j.name.as_str()).collect();
            usage(format!(
                "{file}: no joint '{}' (the joints: {})",
                args.joint,
                names.join(", ")
            ))
        })?;
    let db = loaded
        .database()
        .map_err(|e| usage(format!("{file}: gateway.dbc: {e}")))?;
    let dev = DeviceLayer::new(&config.roles, &db).map_err(|e| usage(format!("{file}: {e}")))?;
    Ok((dev, config, joint))
}

/// One exchange with one drive.
struct Session {
    joint: usize,
    bus_index: usize,
    timeout: Duration,
    clock: SystemClock,
}

impl Session {
    async fn act<B: CanBus>(
        &self,
        action: DriveAction,
        bus: &mut B,
        dev: &mut DeviceLayer,
    ) -> anyhow::Result<u8> {
        let before = self
            .status(bus, dev, |_| true, &mut |d| d.drive_poll(self.joint))
            .await?;
        println!("{}", describe("status", &before));
        match action {
            DriveAction::Status => Ok(exit::OK),
            DriveAction::Clear => self.clear(bus, dev, &before).await,
            DriveAction::Zero => self.zero(bus, dev).await,
        }
    }

    /// Disables the drive (if it is not), then sends the clear-fault sequence until it no
    /// longer reports a fault or the timeout passes.
    async fn clear<B: CanBus>(
        &self,
        bus: &mut B,
        dev: &mut DeviceLayer,
        before: &DriveStatus,
    ) -> anyhow::Result<u8> {
        if before.state == DriveState::Enabled {
            self.disable(bus, dev).await?;
        }
        let j = self.joint;
        // A fault whose cause lasts comes back: cleared, the drive is asked again a while
        // later, and the clear repeated until it stays cleared or the timeout passes.
        let end = tokio::time::Instant::now() + self.timeout;
        loop {
            let after = self
                .status_until(bus, dev, |d| d.state != DriveState::Fault, end, &mut |d| {
                    let mut buf = d
                        .drive_request(j, DriveCtrl::ClearFault)
                        .unwrap_or_default();
                    for f in d.drive_poll(j).iter() {
                        buf.push(*f);
                    }
                    buf
                })
                .await;
            if let Err(e) = after {
                let last = self
                    .status(bus, dev, |_| true, &mut |d| d.drive_poll(j))
                    .await
                    .map_err(|_| e)?;
                println!("{}", describe("still faulted", &last));
                return Ok(exit::RUNTIME);
            }
            let again = self.latest(bus, dev).await?;
            if again.state != DriveState::Fault {
                println!("{}", describe("cleared", &again));
                return Ok(exit::OK);
            }
            if tokio::time::Instant::now() >= end {
                println!("{}", describe("the fault came back", &again));
                return Ok(exit::RUNTIME);
            }
        }
    }

    /// Disables the drive, sends the set-zero sequence, and reports the position after.
    async fn zero<B: CanBus>(&self, bus: &mut B, dev: &mut DeviceLayer) -> anyhow::Result<u8> {
        self.disable(bus, dev).await?;
        let frames = dev.drive_set_zero(self.joint)?;
        for f in frames.iter() {
            self.send(bus, f).await?;
        }
        println!("sent the set-zero sequence ({} frame(s))", frames.len());
        // The first answer may still carry the old position: wait for one near zero, and
        // report the last one seen if none comes.
        let j = self.joint;
        let near = self
            .status(
                bus,
                dev,
                |d| d.position_rad.abs() <= ZERO_TOLERANCE_RAD,
                &mut |d| d.drive_poll(j),
            )
            .await;
        match near {
            Ok(s) => {
                println!("{}", describe("after", &s));
                Ok(exit::OK)
            }
            Err(_) => {
                let s = self
                    .status(bus, dev, |_| true, &mut |d| d.drive_poll(j))
                    .await?;
                println!("{}", describe("after", &s));
                println!(
                    "the drive still reports {:.4} rad: some drives take a new zero only after a restart (MyActuator: `cangate drive clear` restarts it; docs/drives.md)",
                    s.position_rad
                );
                Ok(exit::RUNTIME)
            }
        }
    }

    /// Sends the disable sequence until the drive reports it is not enabled.
    async fn disable<B: CanBus>(&self, bus: &mut B, dev: &mut DeviceLayer) -> anyhow::Result<()> {
        let j = self.joint;
        let s = self
            .status(bus, dev, |d| d.state != DriveState::Enabled, &mut |d| {
                let mut buf = d.drive_request(j, DriveCtrl::Disable).unwrap_or_default();
                for f in d.drive_poll(j).iter() {
                    buf.push(*f);
                }
                buf
            })
            .await
            .context("disabling the drive")?;
        println!("{}", describe("disabled", &s));
        Ok(())
    }

    async fn send<B: CanBus>(&self, bus: &mut B, f: &Frame) -> anyhow::Result<()> {
        bus.send(f).await.map_err(|e| anyhow!("sending {f:?}: {e}"))
    }

    /// Sends `request` (again every [`RETRY_MS`]) until the drive reports a status that
    /// `done` accepts; an error naming the last status seen after the timeout.
    async fn status<B: CanBus>(
        &self,
        bus: &mut B,
        dev: &mut DeviceLayer,
        done: impl Fn(&DriveStatus) -> bool,
        request: &mut dyn FnMut(&mut DeviceLayer) -> FrameBuf,
    ) -> anyhow::Result<DriveStatus> {
        let end = tokio::time::Instant::now() + self.timeout;
        self.status_until(bus, dev, done, end, request).await
    }

    /// [`Session::status`] with the deadline `end`.
    async fn status_until<B: CanBus>(
        &self,
        bus: &mut B,
        dev: &mut DeviceLayer,
        done: impl Fn(&DriveStatus) -> bool,
        end: tokio::time::Instant,
        request: &mut dyn FnMut(&mut DeviceLayer) -> FrameBuf,
    ) -> anyhow::Result<DriveStatus> {
        // What came before this request (a second answer to the last one) is old news.
        // (At most 20 ms of it: a busy bus never falls silent.)
        let drained = tokio::time::Instant::now() + Duration::from_millis(20);
        while let Ok(r) = tokio::time::timeout_at(drained, bus.recv()).await {
            r.map_err(|e| anyhow!("receiving: {e}"))?;
        }
        let mut last = None;
        loop {
            for f in request(dev).iter() {
                self.send(bus, f).await?;
            }
            let retry = (tokio::time::Instant::now() + Duration::from_millis(RETRY_MS)).min(end);
            while let Ok(ev) = tokio::time::timeout_at(retry, bus.recv()).await {
                let ev = ev.map_err(|e| anyhow!("receiving: {e}"))?;
                let BusEvent::Frame(f) = ev else { continue };
                if let Some(DeviceEvent::DriveStatus(s)) =
                    dev.on_frame(self.bus_index, &f, self.clock.now_ns())
                    && s.joint == self.joint
                {
                    if done(&s) {
                        return Ok(self.settled(bus, dev, s).await);
                    }
                    last = Some(s);
                }
            }
            if tokio::time::Instant::now() >= end {
                return Err(match last {
                    Some(s) => anyhow!(
                        "{} s passed; the drive reports {}",
                        self.timeout.as_secs_f64(),
                        describe("", &s).trim()
                    ),
                    None => anyhow!(
                        "no answer from the drive within {} s (is it powered, on this bus, with this ID?)",
                        self.timeout.as_secs_f64()
                    ),
                });
            }
        }
    }
}

impl Session {
    /// What the drive says to the polls of [`CONFIRM_MS`]: the first fault it reports, else
    /// its last answer. (A fault whose cause lasts may show between two answers that say
    /// cleared: those to clear requests repeated while a slow drive had not answered.)
    async fn latest<B: CanBus>(
        &self,
        bus: &mut B,
        dev: &mut DeviceLayer,
    ) -> anyhow::Result<DriveStatus> {
        let end = tokio::time::Instant::now() + Duration::from_millis(CONFIRM_MS);
        let mut last = None;
        while tokio::time::Instant::now() < end {
            for f in dev.drive_poll(self.joint).iter() {
                self.send(bus, f).await?;
            }
            let retry = (tokio::time::Instant::now() + Duration::from_millis(RETRY_MS)).min(end);
            while let Ok(ev) = tokio::time::timeout_at(retry, bus.recv()).await {
                if let BusEvent::Frame(f) = ev.map_err(|e| anyhow!("receiving: {e}"))?
                    && let Some(DeviceEvent::DriveStatus(s)) =
                        dev.on_frame(self.bus_index, &f, self.clock.now_ns())
                    && s.joint == self.joint
                {
                    if s.state == DriveState::Fault {
                        return Ok(s);
                    }
                    last = Some(s);
                }
            }
        }
        match last {
            Some(s) => Ok(s),
            None => {
                self.status(bus, dev, |_| true, &mut |d| d.drive_poll(self.joint))
                    .await
            }
        }
    }

    /// The newest of `s` and what the drive reports within [`SETTLE_MS`] after it: a profile
    /// whose status takes two answers (MyActuator's status and angle) is complete then.
    async fn settled<B: CanBus>(
        &self,
        bus: &mut B,
        dev: &mut DeviceLayer,
        mut s: DriveStatus,
    ) -> DriveStatus {
        let end = tokio::time::Instant::now() + Duration::from_millis(SETTLE_MS);
        while let Ok(Ok(BusEvent::Frame(f))) = tokio::time::timeout_at(end, bus.recv()).await {
            if let Some(DeviceEvent::DriveStatus(n)) =
                dev.on_frame(self.bus_index, &f, self.clock.now_ns())
                && n.joint == self.joint
                && n.state == s.state
            {
                s = n;
            }
        }
        s
    }
}

/// `label: disabled, position … rad, velocity … rad/s[, torque … N·m][, fault …]`.
fn describe(label: &str, s: &DriveStatus) -> String {
    let state = match s.state {
        DriveState::Disabled => "disabled",
        DriveState::Enabled => "enabled",
        DriveState::Fault => "fault",
    };
    let mut t = format!(
        "{label}: {state}, position {:.4} rad, velocity {:.3} rad/s",
        s.position_rad, s.velocity_rad_s
    );
    if let Some(tau) = s.torque_nm {
        t.push_str(&format!(", torque {tau:.3} N·m"));
    }
    if s.state == DriveState::Fault {
        t.push_str(&format!(", fault {:?}", s.fault));
        if let Some(v) = s.vendor_fault {
            t.push_str(&format!(" (vendor code {:#x}: {})", v.code, v.name));
        }
    }
    t
}
