//! Resim: a gateway recording re-run through decode, fusion, control and safety.
//!
//! A recording made by `cangate run` (or the lockstep harness) holds the gateway's journal
//! ([`crate::runtime::journal`]): every frame handed to it with the `now` it was given, every
//! tick and other call, every frame it sent and every safety event, in the order they happened.
//! Resim builds a gateway from the same config (the one attached to the recording, or
//! `--config`), feeds it the same inputs on a simulated clock that reads the recorded times,
//! and compares what it sends and decides with the recording, bit for bit: the first difference
//! is reported with its time. The bus's answers are replayed too: a frame the bus refused
//! (TX queue full) is refused again at the same point. It writes a new recording of its own.
//!
//! Differences mean the config differs, the code changed, or the recording is incomplete (the
//! recorder's queue overflowed, or the file was cut); the report says which it can tell.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::logfile::{Damage, prescan};
use super::mcap_sink::bus_of_raw_topic;
use super::raw_json::{self, Direction};
use super::recorder::{END_METADATA, Recorder};
use crate::can::{BusEvent, BusIoError, Frame};
use crate::config::Loaded;
use crate::runtime::gateway::{Gateway, Tx};
use crate::runtime::journal::{
    CONFIG_MEDIA_TYPE, DBC_MEDIA_TYPE, INPUT_TOPIC, Journal, SAFETY_TOPIC, TX_ERROR_TOPIC,
    URDF_MEDIA_TYPE, WAIT_FOR_RESET_KEY, recording_options,
};

/// Why a resim could not run.
#[derive(Debug, thiserror::Error)]
pub enum ResimError {
    #[error("{path}: {what}")]
    Input { path: String, what: String },
    #[error("{0}")]
    Config(String),
    #[error("{path}: {what}")]
    Output { path: String, what: String },
}

/// One input of the gateway, as recorded.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    Event {
        bus: usize,
        event: BusEvent,
        now_ns: u64,
    },
    Tick(u64),
    Overrun(u64),
    Shutdown(u64),
    Reset(u64),
}

/// One output of the gateway, as recorded.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    /// A frame sent on bus `bus` (timestamp = the gateway's now).
    Sent { bus: usize, frame: Frame },
    /// A frame the bus refused.
    Refused {
        bus: usize,
        id: u32,
        extended: bool,
        kind: String,
        now_ns: u64,
    },
}

/// A gateway recording, read.
#[derive(Debug, Default)]
pub struct Journaled {
    /// Bus names, in order of first appearance.
    pub buses: Vec<String>,
    pub inputs: Vec<Input>,
    pub outputs: Vec<Output>,
    /// The safety events' JSON, as recorded.
    pub events: Vec<Vec<u8>>,
    /// Attachments: (name, media type, data).
    pub attachments: Vec<(String, String, Vec<u8>)>,
    /// The metadata records: (name, key/values).
    pub metadata: Vec<(String, std::collections::BTreeMap<String, String>)>,
    /// Frames that never reached the gateway (its input queue was full).
    pub dropped_frames: u64,
    /// What was wrong with the file, if anything.
    pub damage: Vec<Damage>,
}

impl Journaled {
    /// Messages the live recorder had no room for, when the file says (its end record).
    pub fn recorder_dropped(&self) -> Option<u64> {
        self.metadata
            .iter()
            .find(|(n, _)| n == END_METADATA)
            .and_then(|(_, kv)| kv.get("dropped"))
            .and_then(|v| v.parse().ok())
    }
}

#[derive(serde::Deserialize)]
struct OpJson<'a> {
    t_ns: u64,
    op: &'a str,
}

#[derive(serde::Deserialize)]
struct TxErrorJson<'a> {
    t_ns: u64,
    bus: &'a str,
    id: u32,
    #[serde(default)]
    extended: bool,
    error: String,
}

enum Chan {
    Raw(usize),
    Input,
    TxError,
    Safety,
    Other,
}

/// Reads the journal of a gateway recording held in memory. Damage (a cut or corrupt chunk) is
/// reported, and everything before it is used.
pub fn read_journal(buf: &[u8], path: &str) -> Result<Journaled, ResimError> {
    let bad = |what: String| ResimError::Input {
        path: path.to_string(),
        what,
    };
    if !buf.starts_with(b"\x89MCAP0\r\n") {
        return Err(bad("not an MCAP file (no MCAP magic)".into()));
    }
    let mut j = Journaled::default();
    let (clean, damage) = prescan(buf);
    let cut = !damage.is_empty();
    j.damage = damage;
    let buf: &[u8] = &clean;
    // Attachments and metadata are top-level records.
    if let Ok(reader) =
        mcap::read::LinearReader::new_with_options(buf, mcap::read::Options::IgnoreEndMagic.into())
    {
        for rec in reader {
            match rec {
                Ok(mcap::records::Record::Attachment { header, data, .. }) => {
                    j.attachments
                        .push((header.name, header.media_type, data.into_owned()))
                }
                Ok(mcap::records::Record::Metadata(m)) => j.metadata.push((m.name, m.metadata)),
                Ok(_) => {}
                Err(_) => break,
            }
        }
    }
    let mut stream = mcap::read::RawMessageStream::new_with_options(
        buf,
        mcap::read::Options::IgnoreEndMagic.into(),
    )
    .map_err(|e| bad(format!("not a readable MCAP file: {e}")))?;
    let mut chans: HashMap<u16, Chan> = HashMap::new();
    let mut bus_index: HashMap<String, usize> = HashMap::new();
    let mut index_of = |j: &mut Journaled, name: &str| -> usize {
        if let Some(&i) = bus_index.get(name) {
            return i;
        }
        j.buses.push(name.to_string());
        bus_index.insert(name.to_string(), j.buses.len() - 1);
        j.buses.len() - 1
    };
    let mut n = 0u64;
    loop {
        let msg = match stream.next() {
            None => break,
            Some(Ok(m)) => m,
            Some(Err(_)) if cut => break,
            Some(Err(e)) => {
                j.damage.push(Damage {
                    location: format!("after message {n}"),
                    what: format!("{e}; the rest of the file is unreadable"),
                });
                break;
            }
        };
        n += 1;
        let cid = msg.header.channel_id;
        if !chans.contains_key(&cid) {
            let c = match stream.get_channel(cid) {
                Some(ch) => {
                    let schema = ch
                        .schema
                        .as_ref()
                        .map(|s| s.name.clone())
                        .unwrap_or_default();
                    if schema == raw_json::SCHEMA_NAME {
                        match bus_of_raw_topic(&ch.topic) {
                            Some(b) => Chan::Raw(index_of(&mut j, b)),
                            None => Chan::Other,
                        }
                    } else if ch.topic == INPUT_TOPIC {
                        Chan::Input
                    } else if ch.topic == TX_ERROR_TOPIC {
                        Chan::TxError
                    } else if ch.topic == SAFETY_TOPIC {
                        Chan::Safety
                    } else {
                        Chan::Other
                    }
                }
                None => Chan::Other,
            };
            chans.insert(cid, c);
        }
        let at = |what: String| Damage {
            location: format!("message {n} (log time {} ns)", msg.header.log_time),
            what,
        };
        match chans.get(&cid) {
            Some(Chan::Raw(bus)) => match raw_json::decode_dir(&msg.data) {
                Ok((event, Direction::Rx)) => j.inputs.push(Input::Event {
                    bus: *bus,
                    event,
                    now_ns: msg.header.log_time,
                }),
                Ok((BusEvent::Frame(frame), Direction::Tx)) => {
                    j.outputs.push(Output::Sent { bus: *bus, frame });
                }
                Ok((BusEvent::Error(_), Direction::Tx)) => {
                    j.damage.push(at("an error frame marked as sent".into()));
                }
                Ok((_, Direction::RxDropped)) => j.dropped_frames += 1,
                Err(e) => j.damage.push(at(e)),
            },
            Some(Chan::Input) => match serde_json::from_slice::<OpJson<'_>>(&msg.data) {
                Ok(op) => j.inputs.push(match op.op {
                    "tick" => Input::Tick(op.t_ns),
                    "overrun" => Input::Overrun(op.t_ns),
                    "shutdown" => Input::Shutdown(op.t_ns),
                    "reset" => Input::Reset(op.t_ns),
                    other => {
                        j.damage
                            .push(at(format!("unknown gateway input '{other}'")));
                        continue;
                    }
                }),
                Err(e) => j.damage.push(at(format!("bad {INPUT_TOPIC} message: {e}"))),
            },
            Some(Chan::TxError) => match serde_json::from_slice::<TxErrorJson<'_>>(&msg.data) {
                Ok(t) => {
                    let bus = index_of(&mut j, t.bus);
                    j.outputs.push(Output::Refused {
                        bus,
                        id: t.id,
                        extended: t.extended,
                        kind: t.error,
                        now_ns: t.t_ns,
                    });
                }
                Err(e) => j
                    .damage
                    .push(at(format!("bad {TX_ERROR_TOPIC} message: {e}"))),
            },
            Some(Chan::Safety) => j.events.push(msg.data.into_owned()),
            Some(Chan::Other) | None => {}
        }
    }
    if j.inputs.is_empty() {
        return Err(bad(format!(
            "no gateway journal in this file (no {INPUT_TOPIC} ticks or received frames): \
             resim needs a recording made by `cangate run`; `cangate replay` plays other files"
        )));
    }
    if !j.inputs.iter().any(|i| matches!(i, Input::Tick(_))) {
        return Err(bad(format!(
            "no {INPUT_TOPIC} channel: this is a bus recording (`cangate record` or `convert`), \
             not a gateway run; resim needs a recording made by `cangate run`"
        )));
    }
    Ok(j)
}

/// The config a recording was made with, extracted from its attachments into `dir`.
pub fn attached_config(j: &Journaled, dir: &Path) -> Result<Loaded, ResimError> {
    let cfg_err = |what: String| ResimError::Config(what);
    let Some((name, _, text)) = j.attachments.iter().find(|a| a.1 == CONFIG_MEDIA_TYPE) else {
        return Err(cfg_err(
            "the recording carries no config attachment; pass --config".into(),
        ));
    };
    std::fs::create_dir_all(dir).map_err(|e| cfg_err(format!("{}: {e}", dir.display())))?;
    let write = |file: &str, data: &[u8]| -> Result<PathBuf, ResimError> {
        // Only the file name: an attachment name never leaves the directory.
        let base = Path::new(file)
            .file_name()
            .map_or_else(|| "attachment".into(), |n| n.to_string_lossy().into_owned());
        let p = dir.join(base);
        std::fs::write(&p, data).map_err(|e| cfg_err(format!("{}: {e}", p.display())))?;
        Ok(p)
    };
    let text = String::from_utf8(text.clone())
        .map_err(|_| cfg_err(format!("the attached config {name} is not UTF-8 text")))?;
    let cfg_path = write(name, text.as_bytes())?;
    let mut loaded = crate::config::parse(&text, &cfg_path)
        .map_err(|e| cfg_err(format!("the attached config: {e}")))?;
    let mut dbc = Vec::new();
    for (i, (n, _, data)) in j
        .attachments
        .iter()
        .filter(|a| a.1 == DBC_MEDIA_TYPE)
        .enumerate()
    {
        dbc.push(write(&format!("{i}-{n}"), data)?);
    }
    if dbc.len() != loaded.file.gateway.dbc.len() {
        return Err(cfg_err(format!(
            "the config names {} DBC files but the recording carries {}; pass --config",
            loaded.file.gateway.dbc.len(),
            dbc.len()
        )));
    }
    loaded.file.gateway.dbc = dbc;
    if let crate::model::ModelConfig::Urdf(u) = &mut loaded.file.model {
        let Some((n, _, data)) = j.attachments.iter().find(|a| a.1 == URDF_MEDIA_TYPE) else {
            return Err(cfg_err(
                "the config's model is a URDF, but the recording carries none; pass --config"
                    .into(),
            ));
        };
        u.path = write(n, data)?;
    }
    Ok(loaded)
}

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
}

impl ResimReport {
    /// Whether commands and safety events are identical to the recording's.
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
struct CheckTx<'a> {
    expected: &'a [Output],
    buses: &'a [String],
    next: usize,
    now_ns: u64,
    t0_ns: u64,
    sent: u64,
    first_diff: Option<String>,
    /// The recording ends early (a crash): what resim sends past its end is not a difference.
    truncated: bool,
    beyond: u64,
}

impl CheckTx<'_> {
    fn differ(&mut self, what: String) {
        if self.first_diff.is_none() {
            self.first_diff = Some(format!(
                "frame {} sent at t = {:.6} s: {what}",
                self.next,
                self.now_ns.saturating_sub(self.t0_ns) as f64 / 1e9
            ));
        }
    }
}

impl Tx for CheckTx<'_> {
    fn send(&mut self, bus: usize, frame: &Frame) -> Result<(), BusIoError> {
        let mine = frame.with_timestamp(self.now_ns);
        let bus_name = self.buses.get(bus).map_or("?", String::as_str).to_string();
        let exp = self.expected.get(self.next).cloned();
        let r = match exp {
            Some(Output::Sent { bus: b, frame: f }) => {
                if b != bus || f != mine {
                    let rec_bus = self.buses.get(b).map_or("?", String::as_str);
                    let what = if f.id() == mine.id() && b == bus && f.data() == mine.data() {
                        format!(
                            "{} sent {} ns later than recorded",
                            describe(&bus_name, &mine),
                            mine.t_rx_ns() as i128 - f.t_rx_ns() as i128
                        )
                    } else {
                        format!(
                            "recorded {}, resim sent {}",
                            describe(rec_bus, &f),
                            describe(&bus_name, &mine)
                        )
                    };
                    self.differ(what);
                }
                Ok(())
            }
            Some(Output::Refused {
                bus: b, id, kind, ..
            }) => {
                if b != bus || id != frame.id().raw() {
                    self.differ(format!(
                        "recorded a refused frame ID 0x{id:X}, resim sent {}",
                        describe(&bus_name, &mine)
                    ));
                }
                match kind.as_str() {
                    "tx_queue_full" => Err(BusIoError::TxQueueFull(bus_name)),
                    "would_block" => Err(BusIoError::WouldBlock(bus_name)),
                    _ => Err(BusIoError::Closed(bus_name)),
                }
            }
            None if self.truncated => {
                self.beyond += 1;
                Ok(())
            }
            None => {
                self.differ(format!(
                    "resim sent {} beyond the {} recorded frames",
                    describe(&bus_name, &mine),
                    self.expected.len()
                ));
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

/// Re-runs `j` through a gateway built from `loaded`, writing a new recording to `output`.
pub fn resim(j: &Journaled, loaded: &Loaded, output: &Path) -> Result<ResimReport, ResimError> {
    let cfg = &loaded.file;
    let config_err = |e: String| ResimError::Config(e);
    // The recording's buses, by name, onto the config's.
    let mut map = Vec::with_capacity(j.buses.len());
    for b in &j.buses {
        match cfg.buses.iter().position(|c| &c.name == b) {
            Some(i) => map.push(i),
            None => {
                return Err(config_err(format!(
                    "the recording has bus '{b}', the config has no [[bus]] of that name (it has: {})",
                    cfg.buses
                        .iter()
                        .map(|c| c.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )));
            }
        }
    }
    let remap = |bus: usize| map.get(bus).copied().unwrap_or(bus);
    let expected: Vec<Output> = j
        .outputs
        .iter()
        .map(|o| match o {
            Output::Sent { bus, frame } => Output::Sent {
                bus: remap(*bus),
                frame: *frame,
            },
            Output::Refused {
                bus,
                id,
                extended,
                kind,
                now_ns,
            } => Output::Refused {
                bus: remap(*bus),
                id: *id,
                extended: *extended,
                kind: kind.clone(),
                now_ns: *now_ns,
            },
        })
        .collect();
    let db = Arc::new(loaded.database().map_err(|e| config_err(e.to_string()))?);
    let model: Arc<dyn crate::model::RobotModel> = Arc::from(
        cfg.model
            .build(loaded.base_dir())
            .map_err(|e| config_err(e.to_string()))?,
    );
    let mut gw = Gateway::new(cfg, &db, model).map_err(|e| config_err(e.to_string()))?;
    // The runtime options that shape the gateway's behaviour, as the live run had them.
    let wait = j
        .metadata
        .iter()
        .find(|(n, _)| n == "cangate")
        .and_then(|(_, kv)| kv.get(WAIT_FOR_RESET_KEY))
        .is_some_and(|v| v == "true");
    gw.set_wait_for_reset(wait);
    let t0 = j
        .inputs
        .iter()
        .find_map(|i| match i {
            Input::Tick(t) => Some(*t),
            _ => None,
        })
        .unwrap_or(0);
    let out_err = |what: String| ResimError::Output {
        path: output.display().to_string(),
        what,
    };
    let opts = recording_options(loaded, "resim", t0, db, true).map_err(out_err)?;
    let recorder = Recorder::start_with(output, opts).map_err(out_err)?;
    let handle = recorder
        .handle()
        .ok_or_else(|| out_err("the recorder closed".into()))?;
    let bus_names: Vec<String> = cfg.buses.iter().map(|b| b.name.clone()).collect();
    let joint_names: Vec<String> = cfg.joints.iter().map(|j| j.name.clone()).collect();
    let mut journal = Journal::new(handle, &bus_names, &joint_names);
    journal.kept_events = Some(Vec::new());
    // No end record: the run was killed or crashed, and its last chunk may be missing. The
    // comparison then covers what the file holds.
    let truncated = j.recorder_dropped().is_none() || !j.damage.is_empty();
    let mut tx = CheckTx {
        expected: &expected,
        buses: &bus_names,
        next: 0,
        now_ns: t0,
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
    for input in &j.inputs {
        report.inputs += 1;
        match input {
            Input::Event { bus, event, now_ns } => {
                tx.now_ns = *now_ns;
                journal.on_event(&mut gw, remap(*bus), event, *now_ns, &mut tx);
            }
            Input::Tick(now) => {
                report.ticks += 1;
                tx.now_ns = *now;
                journal.tick(&mut gw, *now, &mut tx);
            }
            Input::Overrun(now) => journal.set_overrun(&mut gw, *now),
            Input::Shutdown(now) => journal.request_shutdown(&mut gw, *now),
            Input::Reset(now) => {
                let _ = journal.reset(&mut gw, *now);
            }
        }
    }
    if tx.next < expected.len() && tx.first_diff.is_none() {
        let what = match &expected[tx.next] {
            Output::Sent { bus, frame } => format!(
                "the recording has {} more frames sent; the first: {} at t = {:.6} s",
                expected.len() - tx.next,
                describe(bus_names.get(*bus).map_or("?", String::as_str), frame),
                frame.t_rx_ns().saturating_sub(t0) as f64 / 1e9
            ),
            Output::Refused { id, .. } => format!(
                "the recording has {} more frames sent; the first a refused ID 0x{id:X}",
                expected.len() - tx.next
            ),
        };
        tx.first_diff = Some(what);
    }
    report.sent = tx.sent;
    if tx.beyond > 0 {
        report.caveats.push(format!(
            "the recording ends early; resim sent {} frames past its end, not compared",
            tx.beyond
        ));
    }
    report.first_frame_difference = tx.first_diff.take();
    let produced = journal.kept_events.take().unwrap_or_default();
    report.events = produced.len() as u64;
    let compared = if truncated {
        j.events.len()
    } else {
        produced.len().max(j.events.len())
    };
    for i in 0..compared {
        let text = |v: Option<&Vec<u8>>| {
            v.map_or_else(
                || "nothing".to_string(),
                |b| String::from_utf8_lossy(b).into_owned(),
            )
        };
        if produced.get(i) != j.events.get(i) {
            report.first_event_difference = Some(format!(
                "safety event {i}: recorded {}, resim {}",
                text(j.events.get(i)),
                text(produced.get(i))
            ));
            break;
        }
    }
    drop(journal);
    let stats = recorder.finish().map_err(out_err)?;
    if stats.dropped > 0 {
        report.caveats.push(format!(
            "{} messages missing from the new recording",
            stats.dropped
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
    Ok(report)
}
