//! What `cangate run` prints at the end, and writes with `--summary-json`.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::config::ConfigFile;
use crate::engine::live::{LiveStats, Quantiles};
use crate::gateway::Gateway;
use crate::gateway::describe::{CauseFields, Names, describe};
use crate::safety::FaultClass;

/// How a run ended (stable names: the JSON summary's `result`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// The trajectory ran to its end, or a controlled stop (Ctrl-C, `--duration`) ended it.
    Completed,
    /// A protective stop (category 1 or 2, or 0 not caused by an E-stop) ended it.
    ProtectiveStop,
    /// An E-stop ended it.
    EmergencyStop,
    /// It ended before the drives were enabled.
    NotStarted,
    /// A signal (SIGINT, SIGTERM, SIGHUP, SIGQUIT) ended it with a controlled stop, and no
    /// stop had ended it before (the summary's `signal` names it).
    Interrupted,
    /// The recording failed and `--on-record-failure stop` ended the run with a controlled
    /// stop, and no stop had ended it before.
    RecordingFailed,
}

impl Outcome {
    /// The exit code of this outcome (`docs/ARCHITECTURE.md`, "Exit codes").
    pub fn exit_code(self) -> u8 {
        match self {
            Outcome::EmergencyStop => crate::exit::EMERGENCY_STOP,
            Outcome::ProtectiveStop => crate::exit::PROTECTIVE_STOP,
            Outcome::NotStarted => crate::exit::RUNTIME,
            Outcome::Interrupted => crate::exit::INTERRUPTED,
            Outcome::RecordingFailed => crate::exit::RUNTIME,
            Outcome::Completed => crate::exit::OK,
        }
    }

    /// The outcome of a run that a signal asked to stop: interrupted, unless a stop had ended
    /// it before (3 and 4 stay).
    pub fn after_signal(self) -> Outcome {
        match self {
            Outcome::Completed
            | Outcome::NotStarted
            | Outcome::Interrupted
            | Outcome::RecordingFailed => Outcome::Interrupted,
            Outcome::ProtectiveStop | Outcome::EmergencyStop => self,
        }
    }

    /// The outcome when a failed recording stopped the run (`--on-record-failure stop`): a
    /// stop before it keeps its outcome.
    pub fn after_recording_failure(self) -> Outcome {
        match self {
            Outcome::Completed | Outcome::NotStarted => Outcome::RecordingFailed,
            other => other,
        }
    }

    /// Words for a person.
    pub fn words(self) -> &'static str {
        match self {
            Outcome::Completed => "completed",
            Outcome::ProtectiveStop => "protective stop",
            Outcome::EmergencyStop => "emergency stop",
            Outcome::NotStarted => "not started",
            Outcome::Interrupted => "interrupted",
            Outcome::RecordingFailed => "stopped: the recording failed",
        }
    }
}

/// Frames of one bus.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct BusFrames {
    pub rx: u64,
    pub tx: u64,
    pub tx_full: u64,
    pub errors: u64,
    /// Received frames the control thread could not take in time (channel full).
    pub rx_dropped: u64,
    /// Frames per second, received and sent, over the run.
    pub frames_per_s: f64,
    /// Bus load of those frames, % of the bit rate (worst-case bit stuffing).
    pub load_pct: f64,
}

/// One stop. `cause` is the text (`gateway::describe`); the cause's typed fields (`stream`,
/// `message`, `signal`, `joint`, `bus`, `region`, `check`, `code`, `value`, `limit`, `unit`;
/// `null` where one does not apply) sit beside it in the JSON.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StopSummary {
    pub t_s: f64,
    pub cause: String,
    pub class: &'static str,
    pub category: u8,
    /// From the violating frame's receive time to the first stop frame handed to the bus, µs.
    pub latency_us: f64,
    #[serde(flatten)]
    pub fields: CauseFields,
}

/// What became of the recording (`--record`, or the default file).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RecordingSummary {
    /// The file the recording goes to.
    pub path: String,
    /// Whether it is complete and in place at `path`.
    pub complete: bool,
    /// Why it is not (the I/O error, ENOSPC named); `null` when complete.
    pub error: Option<String>,
    /// Where the part written before the failure was kept (its complete chunks are readable);
    /// `null` when complete or when nothing could be kept. `path` is left as it was.
    pub partial: Option<String>,
    /// Messages the recorder's queue had no room for (or that came after a failure).
    pub dropped: u64,
}

/// What `cangate run` prints at the end (and writes with `--summary-json`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Summary {
    pub duration_s: f64,
    pub tracking_rms_rad: Vec<f64>,
    pub tracking_max_rad: Vec<f64>,
    /// Per joint, the largest |external torque| the momentum observer estimated while
    /// running, N·m, and the collision threshold it is checked against (empty: none set).
    pub residual_max_nm: Vec<f64>,
    pub collision_threshold_nm: Vec<f64>,
    /// Per joint, the largest measured |acceleration|, rad/s², and the limit it is checked
    /// against (`acceleration_rad_s2` × (1 + `acceleration_tolerance`)).
    pub acceleration_max_rad_s2: Vec<f64>,
    pub acceleration_limit_rad_s2: Vec<f64>,
    /// The largest compensated F/T contact force, N (`null`: no `[ft]`, or never tared).
    pub worst_contact_force_n: Option<f64>,
    /// What the task-space or admittance controller measured (`null` for joint-space laws).
    pub controller: Option<crate::control::ControlReport>,
    /// Lateness of each control tick past its deadline.
    pub jitter_us: Quantiles,
    /// Control step compute time.
    pub compute_us: Quantiles,
    /// Missed deadlines.
    pub overruns: u64,
    /// The longest stall of the control loop: how long past the first deadline it missed a
    /// late tick ran, ms (0: none).
    pub stall_max_ms: f64,
    pub frames: BTreeMap<String, BusFrames>,
    pub stops: Vec<StopSummary>,
    /// E2E faults and refused values (NaN, out of the DBC range) the device layer reported.
    pub device_faults: u64,
    /// Times an input stream went stale.
    pub stale_events: u64,
    pub result: Outcome,
    /// The signal that asked for the stop (`"SIGTERM"`), `null` when none did.
    pub signal: Option<&'static str>,
    /// Why the drives were not enabled yet when the run was stopped before it started
    /// (`result` `not_started`), `null` otherwise.
    pub not_started: Option<String>,
    /// The real-time setup: what each thread that keeps time got (set by `run_gateway`).
    pub realtime: Option<super::realtime::RealtimeReport>,
    /// The recording, `null` with `--no-record` (set by `run_gateway`).
    pub recording: Option<RecordingSummary>,
    /// The IMU's largest residuals against the encoders (`null` without an `[imu]`).
    pub imu: Option<crate::gateway::imu::ImuSummary>,
    /// Speed and separation monitoring's override, `null` when no person was seen.
    pub ssm: Option<crate::gateway::ssm::SsmSummary>,
    /// The reduced speed, m/s (for the override's line).
    pub reduced_speed_m_s: f64,
    /// The live view (`--live`), `null` without it (set by `run`).
    pub live: Option<LiveSummary>,
    /// Publishing into Zenoh (`--zenoh`, set by `run`); the key is left out without it, so
    /// that a summary without `--zenoh` stays as it was.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub zenoh: Option<super::zenoh::ZenohSummary>,
}

/// What the live view (`--live`) did over the run.
#[derive(Debug, Clone, Serialize, PartialEq, Eq)]
pub struct LiveSummary {
    /// The address served (`127.0.0.1:8765`; the port chosen when 0 was asked for).
    pub addr: String,
    /// Clients that connected (each connection once).
    pub clients: u64,
    /// Subscriptions those clients made.
    pub subscriptions: u64,
    /// Messages handed to the server for some subscribed client.
    pub sent: u64,
    /// Messages the live view's own queue had no room for (its feed is lossy by design, so
    /// that the control thread never waits). The server's queue per client drops a slow
    /// client's oldest messages as well; the `foxglove` crate does not report those, so they
    /// are not in this count.
    pub dropped: u64,
}

impl LiveSummary {
    /// The summary's line for it.
    pub fn line(&self) -> String {
        format!(
            "live view ws://{}: {} clients, {} subscriptions, {} messages sent, {} dropped by \
             the live queue (a slow client loses its oldest messages in the server's own queue, \
             not counted)",
            self.addr, self.clients, self.subscriptions, self.sent, self.dropped
        )
    }
}

impl Summary {
    /// The exit code of the run's outcome: 0, 1 (not started), 3 (protective stop), 4
    /// (emergency stop) or 5 (interrupted by a signal).
    pub fn exit_code(&self) -> u8 {
        self.result.exit_code()
    }

    /// The recording failed and `--on-record-failure stop` stopped the run: unless a stop
    /// had already ended it (3 or 4), it ended for that (exit 1).
    pub fn stopped_by_recording_failure(&mut self) {
        self.result = self.result.after_recording_failure();
    }

    /// The run was asked to stop by `signal`: unless a stop had already ended it (which keeps
    /// its outcome, 3 or 4), it was interrupted.
    pub fn interrupted_by(&mut self, signal: &'static str) {
        self.signal = Some(signal);
        self.result = self.result.after_signal();
    }
}

/// What ended the run: the stops since the last operator reset (an E-stop dominates).
fn outcome(gw: &Gateway) -> Outcome {
    let estop = gw
        .stops_since_reset()
        .iter()
        .any(|s| s.cause.class == FaultClass::EStop);
    if gw.ended_by_stop() && estop {
        Outcome::EmergencyStop
    } else if gw.ended_by_stop() && !gw.supervisor().stops().is_empty() {
        Outcome::ProtectiveStop
    } else if gw.metrics().tracking_n == 0 {
        // Stopped (Ctrl-C, --duration) before the drives were ever enabled.
        Outcome::NotStarted
    } else {
        Outcome::Completed
    }
}

/// The summary of a finished gateway; `t0_ns` is the run's start on the gateway's clock.
pub fn summarize(gw: &Gateway, cfg: &ConfigFile, stats: &LiveStats, t0_ns: u64) -> Summary {
    let m = gw.metrics();
    let n = gw.dof();
    let d = stats.duration_s;
    let per_s = |x: f64| if d > 0.0 { x / d } else { 0.0 };
    let mut frames = BTreeMap::new();
    for (i, (b, c)) in cfg.buses.iter().zip(&m.buses).enumerate() {
        frames.insert(
            b.name.clone(),
            BusFrames {
                rx: c.rx,
                tx: c.tx,
                tx_full: c.tx_full,
                errors: c.errors,
                rx_dropped: stats.rx_dropped.get(i).copied().unwrap_or(0),
                frames_per_s: per_s((c.rx + c.tx) as f64),
                load_pct: per_s(c.wire_us) / 1e6 * 100.0,
            },
        );
    }
    let joints: Vec<String> = cfg.joints.iter().map(|j| j.name.clone()).collect();
    let buses: Vec<String> = cfg.buses.iter().map(|b| b.name.clone()).collect();
    let names = Names {
        dev: gw.devices(),
        joints: &joints,
        buses: &buses,
    };
    let stops = gw
        .supervisor()
        .stops()
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let d = describe(&s.cause, &names);
            StopSummary {
                t_s: s.t_ns.saturating_sub(t0_ns) as f64 / 1e9,
                cause: d.text,
                class: s.cause.class.name(),
                category: s.category.number(),
                latency_us: m.stop_latency_ns.get(i).copied().unwrap_or(s.latency_ns) as f64 / 1e3,
                fields: d.fields,
            }
        })
        .collect();
    Summary {
        duration_s: d,
        tracking_rms_rad: (0..n).map(|j| m.tracking_rms(j)).collect(),
        tracking_max_rad: m.tracking_max[..n].to_vec(),
        residual_max_nm: m.residual_max_nm[..n].to_vec(),
        collision_threshold_nm: gw.supervisor().collision_threshold_nm().to_vec(),
        acceleration_max_rad_s2: gw.acceleration_max_rad_s2().to_vec(),
        acceleration_limit_rad_s2: cfg
            .joints
            .iter()
            .map(|j| {
                j.limits.acceleration_rad_s2 * (1.0 + gw.supervisor().acceleration_tolerance())
            })
            .collect(),
        worst_contact_force_n: gw.worst_contact_force_n(),
        controller: gw.control_report(),
        jitter_us: Quantiles::of(&stats.lateness),
        compute_us: Quantiles::of(&stats.compute),
        overruns: stats.overruns,
        stall_max_ms: stats.stall.max_ns() as f64 / 1e6,
        frames,
        stops,
        device_faults: m.device_faults,
        stale_events: m.stale_events,
        result: outcome(gw),
        signal: None,
        not_started: stats.not_started.clone(),
        realtime: None,
        recording: None,
        imu: gw.imu().map(|i| i.summary(&joints)),
        ssm: crate::gateway::ssm::SsmSummary::of(gw.speed_override(), t0_ns),
        reduced_speed_m_s: gw.supervisor().reduced_speed_m_s(),
        live: None,
        zenoh: None,
    }
}

/// Where `--summary-json` goes: a temporary file renamed onto the path at the end, or, for a
/// path that is a device or a FIFO (`/dev/stdout`, a pipe), that file itself, which a rename
/// would replace.
pub struct SummaryFile(crate::files::Output);

impl SummaryFile {
    /// Opens it before the run: a path that cannot be written is bad usage (exit 2).
    pub fn create(p: &std::path::Path) -> anyhow::Result<SummaryFile> {
        crate::files::Output::create(p)
            .map(SummaryFile)
            .map_err(|e| super::usage(format!("--summary-json {}: {e}", p.display())))
    }

    /// Writes the summary (and renames it into place); a failure is reported, not returned:
    /// it does not change how the run ended.
    pub fn write(self, summary: &Summary) {
        let mut out = self.0;
        let path = out.target().to_path_buf();
        let written = serde_json::to_writer_pretty(&mut *out.file(), summary)
            .map_err(std::io::Error::from)
            .and_then(|()| std::io::Write::write_all(out.file(), b"\n"))
            .and_then(|()| out.commit());
        match written {
            Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
                eprintln!("error: --summary-json {}: {e}", path.display());
            }
            _ => {}
        }
    }
}

/// The summary line of a task-space or admittance controller.
fn controller_line(c: &crate::control::ControlReport) -> String {
    use crate::control::ControlReport;
    match *c {
        ControlReport::TaskSpace {
            tool_error_max_mm,
            tool_error_rms_mm,
            ..
        } => format!(
            "task space: tool position error RMS {tool_error_rms_mm:.3} mm, max {tool_error_max_mm:.3} mm"
        ),
        ControlReport::Admittance {
            force_max_n,
            moved_mm,
            speed_max_mm_s,
            speed_end_mm_s,
            settle_s,
            tool_error_max_mm,
        } => {
            let settle = match settle_s {
                Some(t) => format!("at rest {t:.3} s after the release"),
                None => "never released to rest".to_string(),
            };
            format!(
                "admittance: force on the tool max {force_max_n:.1} N, moved {moved_mm:.1} mm \
                 (speed max {speed_max_mm_s:.1} mm/s, at the end {speed_end_mm_s:.2} mm/s), \
                 {settle}; tool error max {tool_error_max_mm:.2} mm"
            )
        }
    }
}

/// Prints the summary for a person.
pub fn print_summary(
    out: &mut impl std::io::Write,
    s: &Summary,
    joint_names: &[String],
) -> std::io::Result<()> {
    match (s.signal, &s.not_started) {
        (Some(sig), _) if s.result == Outcome::Interrupted => {
            writeln!(out, "run interrupted ({sig}) after {:.2} s", s.duration_s)?;
        }
        _ => writeln!(out, "run {} after {:.2} s", s.result.words(), s.duration_s)?,
    }
    if let Some(why) = &s.not_started {
        writeln!(out, "  the drives were not enabled yet: {why}")?;
    }
    for (j, name) in joint_names.iter().enumerate() {
        writeln!(
            out,
            "  {name:<12} tracking error RMS {:.5} rad, max {:.5} rad",
            s.tracking_rms_rad.get(j).copied().unwrap_or(0.0),
            s.tracking_max_rad.get(j).copied().unwrap_or(0.0)
        )?;
    }
    if let Some(c) = &s.controller {
        writeln!(out, "  {}", controller_line(c))?;
    }
    if !s.collision_threshold_nm.is_empty() {
        let pair = |j: usize| {
            format!(
                "{:.2}/{:.1}",
                s.residual_max_nm.get(j).copied().unwrap_or(0.0),
                s.collision_threshold_nm.get(j).copied().unwrap_or(0.0)
            )
        };
        let all: Vec<String> = (0..joint_names.len()).map(pair).collect();
        writeln!(
            out,
            "  external torque estimate, largest while running / collision threshold: {} N·m",
            all.join(", ")
        )?;
    }
    if let Some(i) = &s.imu {
        writeln!(
            out,
            "  IMU on link {} against the encoders, largest: rate {:.3}/{:.3} rad/s, tilt {:.4}/{:.4} rad (worst: {})",
            i.link, i.rate_max_rad_s, i.rate_limit_rad_s, i.tilt_max_rad, i.tilt_limit_rad, i.worst
        )?;
        for f in [&i.rate_fault, &i.tilt_fault].into_iter().flatten() {
            writeln!(out, "  IMU check: {f}")?;
        }
    }
    let acc: Vec<String> = (s
        .acceleration_max_rad_s2
        .iter()
        .zip(&s.acceleration_limit_rad_s2))
    .map(|(m, l)| format!("{m:.1}/{l:.1}"))
    .collect();
    writeln!(
        out,
        "  joint acceleration, largest measured / limit: {} rad/s²",
        acc.join(", ")
    )?;
    if let Some(f) = s.worst_contact_force_n {
        writeln!(
            out,
            "  contact force (F/T, tared, tool weight removed): largest {f:.1} N"
        )?;
    }
    writeln!(
        out,
        "  control loop: lateness p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs; compute p50 {:.1} µs, p99 {:.1} µs; overruns {}, longest stall {:.1} ms",
        s.jitter_us.p50,
        s.jitter_us.p99,
        s.jitter_us.max,
        s.compute_us.p50,
        s.compute_us.p99,
        s.overruns,
        s.stall_max_ms
    )?;
    for (bus, f) in &s.frames {
        writeln!(
            out,
            "  bus {bus}: {} frames in, {} out ({:.0} frames/s, load {:.1} %), {} TX-full, {} error frames, {} dropped in",
            f.rx, f.tx, f.frames_per_s, f.load_pct, f.tx_full, f.errors, f.rx_dropped
        )?;
    }
    if let Some(r) = &s.realtime {
        super::realtime::print(out, r)?;
    }
    if s.device_faults > 0 {
        writeln!(
            out,
            "  device faults (E2E, refused values): {}",
            s.device_faults
        )?;
    }
    if s.stale_events > 0 {
        writeln!(out, "  inputs gone stale: {} times", s.stale_events)?;
    }
    if let Some(x) = &s.ssm {
        writeln!(out, "  {}", x.line(s.reduced_speed_m_s))?;
    }
    if s.stops.is_empty() {
        writeln!(out, "  no stops")?;
    }
    for st in &s.stops {
        writeln!(
            out,
            "  stop at {:.3} s: category {} — {} (violating frame or missed deadline → stop frame: {:.0} µs)",
            st.t_s, st.category, st.cause, st.latency_us
        )?;
    }
    if let Some(sig) = s.signal
        && s.result != Outcome::Interrupted
    {
        writeln!(out, "  {sig} came after the stop")?;
    }
    if let Some(r) = &s.recording {
        print_recording(out, r)?;
    }
    Ok(())
}

/// The recording's line: where it is, or why it failed and where its part was kept.
fn print_recording(out: &mut impl std::io::Write, r: &RecordingSummary) -> std::io::Result<()> {
    if r.complete {
        writeln!(
            out,
            "  recorded into {} (`cangate resim {}` re-runs it)",
            r.path, r.path
        )?;
        if r.dropped > 0 {
            writeln!(
                out,
                "  the recorder fell behind: {} messages are missing from it",
                r.dropped
            )?;
        }
        return Ok(());
    }
    let error = r.error.as_deref().unwrap_or("unknown error");
    writeln!(out, "  recording FAILED: {error}")?;
    match &r.partial {
        Some(p) => writeln!(
            out,
            "  {} was left as it was; the part recorded before the failure is kept in {p} (its complete chunks are readable)",
            r.path
        ),
        None => writeln!(out, "  {} was left as it was; nothing was kept", r.path),
    }
}

#[cfg(test)]
mod tests {
    use super::Outcome;

    #[test]
    fn a_signal_interrupts_a_run_unless_a_stop_ended_it_first() {
        assert_eq!(Outcome::Completed.after_signal(), Outcome::Interrupted);
        assert_eq!(Outcome::NotStarted.after_signal(), Outcome::Interrupted);
        assert_eq!(
            Outcome::EmergencyStop.after_signal(),
            Outcome::EmergencyStop
        );
        assert_eq!(
            Outcome::ProtectiveStop.after_signal(),
            Outcome::ProtectiveStop
        );
        assert_eq!(Outcome::Interrupted.exit_code(), 5);
        assert_eq!(Outcome::Interrupted.exit_code(), crate::exit::INTERRUPTED);
        let json = serde_json::to_string(&Outcome::Interrupted).expect("json");
        assert_eq!(json, "\"interrupted\"");
    }

    #[test]
    fn a_failed_recording_ends_a_run_with_exit_1_unless_a_stop_ended_it_first() {
        let failed = Outcome::Completed.after_recording_failure();
        assert_eq!(failed, Outcome::RecordingFailed);
        assert_eq!(failed.exit_code(), crate::exit::RUNTIME);
        assert_eq!(
            Outcome::EmergencyStop.after_recording_failure(),
            Outcome::EmergencyStop
        );
        assert_eq!(
            serde_json::to_string(&failed).expect("json"),
            "\"recording_failed\""
        );
    }
}
