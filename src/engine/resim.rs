//! Resim: a gateway recording re-run through decode, fusion, control and safety.
//!
//! A recording made by `cangate run` (or the lockstep harness) holds the gateway's journal
//! ([`super::journal`]): every input with the `now` it was given, every frame sent or refused
//! and every safety event, in the order they happened. Resim builds a gateway from the same
//! config (the one attached to the recording, or `--config`), feeds it the same inputs through
//! the same [`Engine`] as the live loop, and compares what it sends and decides with the
//! recording, bit for bit: the first difference is reported with its time. Its port answers as
//! the bus did: a frame the bus refused (TX queue full) is refused again at the same point, so
//! the engine feeds the gateway the same refusal. It writes a new recording of its own.
//!
//! Differences mean the config differs, the code changed, or the recording is incomplete (the
//! recorder's queue overflowed, or the file was cut); the report says which it can tell.

use std::path::Path;
use std::sync::Arc;

use super::journal::reader::Output;
pub use super::journal::reader::{
    AttachedConfig, Journaled, ResimError, attached_config, read_journal,
};
use super::journal::{Journal, WAIT_FOR_RESET_KEY, recording_options};
use super::{Engine, Port};
use crate::can::{BusIoError, Frame};
use crate::config::Loaded;
use crate::gateway::{Gateway, Input, TxErrorKind};
use crate::record::recorder::{RecordError, Recorder};

/// What resim found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ResimReport {
    pub inputs: u64,
    pub ticks: u64,
    pub sent: u64,
    pub recorded_sent: u64,
    pub events: u64,
    pub recorded_events: u64,
    /// The first difference in the frames sent, if any.
    pub first_frame_difference: Option<String>,
    /// The first difference in the safety events, if any.
    pub first_event_difference: Option<String>,
    /// Why the comparison may not be exact (dropped messages, damage).
    pub caveats: Vec<String>,
    /// Part of the recording was lost (damage, or a file cut short): the comparison covers
    /// only what is left.
    pub damaged: bool,
    /// Per joint, the largest external-torque estimate (the momentum observer's residual) while
    /// the supervisor was running, N·m: on a nominal recording, what the collision threshold
    /// is set against. It is the recorded run's own only when the frames sent are identical
    /// (the observer is fed the commands the gateway sent).
    pub residual_max_nm: Vec<f64>,
    /// Per joint, the collision threshold of the config resim ran with, N·m (empty when the
    /// config checks none).
    pub collision_threshold_nm: Vec<f64>,
}

impl ResimReport {
    /// Whether commands and safety events are identical to the recording's (as far as the
    /// recording goes: see [`ResimReport::damaged`]).
    pub fn identical(&self) -> bool {
        self.first_frame_difference.is_none() && self.first_event_difference.is_none()
    }
}

fn describe(bus: &str, f: &Frame) -> String {
    let mut data = String::new();
    for b in f.data() {
        data.push_str(&format!("{b:02X}"));
    }
    format!("{bus} {}#{data}", f.id())
}

/// Compares what the re-run gateway sends with the recording, and answers as the bus did.
struct CheckPort<'a> {
    expected: &'a [Output],
    buses: &'a [String],
    next: usize,
    t0_ns: u64,
    sent: u64,
    first_diff: Option<String>,
    /// The recording ends early (a crash): what resim sends past its end is not a difference.
    truncated: bool,
    beyond: u64,
}

impl CheckPort<'_> {
    fn differ(&mut self, now_ns: u64, what: String) {
        if self.first_diff.is_none() {
            self.first_diff = Some(format!(
                "frame {} sent at t = {:.6} s: {what}",
                self.next,
                now_ns.saturating_sub(self.t0_ns) as f64 / 1e9
            ));
        }
    }

    fn bus_name(&self, bus: usize) -> &str {
        self.buses.get(bus).map_or("?", String::as_str)
    }

    /// The recorded frame was `f` on `b`; resim sent `mine` on `bus`.
    fn compare_sent(&mut self, b: usize, f: &Frame, bus: usize, mine: &Frame, now_ns: u64) {
        if b == bus && f == mine {
            return;
        }
        let what = if f.id() == mine.id() && b == bus && f.data() == mine.data() {
            format!(
                "{} sent {} ns later than recorded",
                describe(self.bus_name(bus), mine),
                mine.t_rx_ns() as i128 - f.t_rx_ns() as i128
            )
        } else {
            format!(
                "recorded {}, resim sent {}",
                describe(self.bus_name(b), f),
                describe(self.bus_name(bus), mine)
            )
        };
        self.differ(now_ns, what);
    }

    /// What the rest of the recording holds that resim did not send.
    fn unsent(&self) -> Option<String> {
        let rest = self
            .expected
            .len()
            .checked_sub(self.next)
            .filter(|&r| r > 0)?;
        Some(match self.expected.get(self.next)? {
            Output::Sent { bus, frame } => format!(
                "the recording has {rest} more frames sent; the first: {} at t = {:.6} s",
                describe(self.bus_name(*bus), frame),
                frame.t_rx_ns().saturating_sub(self.t0_ns) as f64 / 1e9
            ),
            Output::Refused { id, .. } => format!(
                "the recording has {rest} more frames sent; the first a refused ID 0x{id:X}"
            ),
        })
    }
}

impl Port for CheckPort<'_> {
    fn send(&mut self, bus: usize, frame: &Frame, now_ns: u64) -> Result<(), BusIoError> {
        let mine = frame.with_timestamp(now_ns);
        let bus_name = self.bus_name(bus).to_string();
        let r = match self.expected.get(self.next).cloned() {
            Some(Output::Sent { bus: b, frame: f }) => {
                self.compare_sent(b, &f, bus, &mine, now_ns);
                Ok(())
            }
            Some(Output::Refused {
                bus: b, id, kind, ..
            }) => {
                if b != bus || id != frame.id().raw() {
                    let what = format!(
                        "recorded a refused frame ID 0x{id:X}, resim sent {}",
                        describe(&bus_name, &mine)
                    );
                    self.differ(now_ns, what);
                }
                Err(match kind {
                    TxErrorKind::TxQueueFull => BusIoError::TxQueueFull(bus_name),
                    TxErrorKind::WouldBlock => BusIoError::WouldBlock(bus_name),
                    TxErrorKind::Other => BusIoError::Closed(bus_name),
                })
            }
            None if self.truncated => {
                self.beyond += 1;
                Ok(())
            }
            None => {
                let what = format!(
                    "resim sent {} beyond the {} recorded frames",
                    describe(&bus_name, &mine),
                    self.expected.len()
                );
                self.differ(now_ns, what);
                Ok(())
            }
        };
        self.next += 1;
        if r.is_ok() {
            self.sent += 1;
        }
        r
    }
}

/// The recording's bus indices onto the config's, by name.
fn bus_map(j: &Journaled, loaded: &Loaded) -> Result<Vec<usize>, ResimError> {
    let cfg = &loaded.file;
    j.buses
        .iter()
        .map(|b| {
            cfg.buses.iter().position(|c| &c.name == b).ok_or_else(|| {
                ResimError::Config(format!(
                    "the recording has bus '{b}', the config has no [[bus]] of that name (it has: {})",
                    cfg.buses
                        .iter()
                        .map(|c| c.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            })
        })
        .collect()
}

/// The gateway of `loaded`, set up as the recorded run had it.
fn gateway(j: &Journaled, loaded: &Loaded) -> Result<Gateway, ResimError> {
    let config_err = |e: String| ResimError::Config(e);
    let cfg = crate::config::validate(loaded).map_err(|list| {
        let lines: Vec<String> = list.iter().map(ToString::to_string).collect();
        config_err(lines.join("; "))
    })?;
    let db = loaded.database().map_err(|e| config_err(e.to_string()))?;
    let model: Arc<dyn crate::model::RobotModel> = Arc::from(
        loaded
            .file
            .model
            .build(loaded.base_dir())
            .map_err(|e| config_err(e.to_string()))?,
    );
    let mut gw = Gateway::new(&cfg, &db, model).map_err(|e| config_err(e.to_string()))?;
    // The runtime options that shape the gateway's behaviour, as the live run had them.
    gw.set_wait_for_reset(j.meta(WAIT_FOR_RESET_KEY) == Some("true"));
    Ok(gw)
}

/// Compares the safety events resim produced with the recorded ones.
fn compare_events(recorded: &[Vec<u8>], produced: &[Vec<u8>], truncated: bool) -> Option<String> {
    let compared = if truncated {
        recorded.len()
    } else {
        produced.len().max(recorded.len())
    };
    let text = |v: Option<&Vec<u8>>| {
        v.map_or_else(
            || "nothing".to_string(),
            |b| String::from_utf8_lossy(b).into_owned(),
        )
    };
    (0..compared)
        .find(|&i| produced.get(i) != recorded.get(i))
        .map(|i| {
            format!(
                "safety event {i}: recorded {}, resim {}",
                text(recorded.get(i)),
                text(produced.get(i))
            )
        })
}

/// Why the comparison may not be exact.
fn caveats(j: &Journaled, report: &mut ResimReport, beyond: u64, new_dropped: u64) {
    if beyond > 0 {
        report.caveats.push(format!(
            "the recording ends early; resim sent {beyond} frames past its end, not compared"
        ));
    }
    if new_dropped > 0 {
        report.caveats.push(format!(
            "{new_dropped} messages missing from the new recording"
        ));
    }
    if let Some(d) = j.recorder_dropped().filter(|&d| d > 0) {
        report.caveats.push(format!(
            "the live recorder dropped {d} messages (its queue was full): the journal is incomplete"
        ));
    }
    if j.recorder_dropped().is_none() {
        report.caveats.push(
            "the recording has no end record: the run did not stop normally (crash or kill), so \
             its last second may be missing"
                .into(),
        );
    }
    for d in &j.damage {
        report.caveats.push(format!("damage: {d}"));
    }
    let unshown = j.damage_count.saturating_sub(j.damage.len() as u64);
    if unshown > 0 {
        report
            .caveats
            .push(format!("damage: {unshown} more problems not shown"));
    }
    report.damaged = j.damage_count > 0 || !j.damage.is_empty();
}

/// The recorded outputs, on the config's bus indices.
fn expected_outputs(j: &Journaled, remap: &impl Fn(usize) -> usize) -> Vec<Output> {
    j.outputs
        .iter()
        .map(|o| match o.clone() {
            Output::Sent { bus, frame } => Output::Sent {
                bus: remap(bus),
                frame,
            },
            Output::Refused {
                bus,
                id,
                extended,
                kind,
                now_ns,
            } => Output::Refused {
                bus: remap(bus),
                id,
                extended,
                kind,
                now_ns,
            },
        })
        .collect()
}

/// The new recording of a resim of `loaded` into `output` (the run's first tick at `t0`) and
/// its journal, which keeps the safety events for the comparison; with the config's bus names.
fn start_journal(
    loaded: &Loaded,
    output: &Path,
    t0: u64,
) -> Result<(Recorder, Journal, Vec<String>), ResimError> {
    let cfg = &loaded.file;
    let out_err = |what: String| ResimError::Output {
        path: output.display().to_string(),
        what,
    };
    let db = Arc::new(
        loaded
            .database()
            .map_err(|e| ResimError::Config(e.to_string()))?,
    );
    let opts =
        recording_options(loaded, "resim", t0, db, true).map_err(|e| out_err(e.to_string()))?;
    let recorder = Recorder::start_with(output, opts)?;
    let handle = recorder.handle().ok_or_else(|| RecordError::Closed {
        path: output.to_path_buf(),
    })?;
    let bus_names: Vec<String> = cfg.buses.iter().map(|b| b.name.clone()).collect();
    let joint_names: Vec<String> = cfg.joints.iter().map(|j| j.name.clone()).collect();
    let mut journal = Journal::new(handle, &bus_names, &joint_names);
    journal.kept_events = Some(Vec::new());
    Ok((recorder, journal, bus_names))
}

/// Re-runs `j` through a gateway built from `loaded`, writing a new recording to `output`.
pub fn resim(j: &Journaled, loaded: &Loaded, output: &Path) -> Result<ResimReport, ResimError> {
    let map = bus_map(j, loaded)?;
    let remap = |bus: usize| map.get(bus).copied().unwrap_or(bus);
    let expected = expected_outputs(j, &remap);
    let gw = gateway(j, loaded)?;
    let t0 = j
        .inputs
        .iter()
        .find_map(|(t, i)| matches!(i, Input::Tick).then_some(*t))
        .unwrap_or(0);
    let (recorder, journal, bus_names) = start_journal(loaded, output, t0)?;
    let mut engine = Engine::new(gw, Some(journal));
    // No end record: the run was killed or crashed, and its last chunk may be missing. The
    // comparison then covers what the file holds.
    let truncated = j.recorder_dropped().is_none() || !j.damage.is_empty();
    let mut port = CheckPort {
        expected: &expected,
        buses: &bus_names,
        next: 0,
        t0_ns: t0,
        sent: 0,
        first_diff: None,
        truncated,
        beyond: 0,
    };
    let mut report = ResimReport {
        recorded_sent: expected
            .iter()
            .filter(|o| matches!(o, Output::Sent { .. }))
            .count() as u64,
        recorded_events: j.events.len() as u64,
        ..ResimReport::default()
    };
    for (now, input) in &j.inputs {
        report.inputs += 1;
        let input = match input {
            Input::Frame { bus, event } => Input::Frame {
                bus: remap(*bus),
                event: *event,
            },
            Input::Tick => {
                report.ticks += 1;
                Input::Tick
            }
            other => other.clone(),
        };
        let _ = engine.feed(&input, *now, &mut port);
    }
    if port.first_diff.is_none() {
        port.first_diff = port.unsent();
    }
    report.sent = port.sent;
    report.first_frame_difference = port.first_diff.take();
    let produced = engine
        .journal
        .as_mut()
        .and_then(|jn| jn.kept_events.take())
        .unwrap_or_default();
    report.events = produced.len() as u64;
    report.first_event_difference = compare_events(&j.events, &produced, truncated);
    let joints = loaded.file.joints.len();
    report.residual_max_nm = engine.gw.metrics().residual_max_nm[..joints].to_vec();
    report.collision_threshold_nm = engine.gw.supervisor().collision_threshold_nm().to_vec();
    drop(engine);
    let stats = recorder.finish()?;
    caveats(j, &mut report, port.beyond, stats.dropped);
    Ok(report)
}
