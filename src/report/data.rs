//! A recording read for the report: the gateway's channels (joint state, commands, safety
//! events, timing, metrics), the raw frames' wire time per bus, and the attachments. Walks the
//! file with [`crate::record::mcap_read::walk`], so damage is skipped and reported, never a
//! panic; a message that does not parse is counted per topic and skipped.

use std::collections::BTreeMap;

use serde::Deserialize;

use crate::engine::journal::{
    COMMAND_TOPIC, JOINT_STATE_TOPIC, METRICS_TOPIC, SAFETY_TOPIC, TIMING_TOPIC,
};
use crate::record::mcap_read::{self, Item};
use crate::record::raw_json::{self, Direction};

/// A value that may be `null` in the JSON (a non-finite float): NaN here.
fn nan_nulls<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    let v: Vec<Option<f64>> = Vec::deserialize(d)?;
    Ok(v.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect())
}

/// One `/gateway/joint_state` message.
#[derive(Debug, Clone, Deserialize)]
pub struct StateRow {
    pub t_ns: u64,
    #[serde(default)]
    pub name: Vec<String>,
    #[serde(deserialize_with = "nan_nulls")]
    pub position: Vec<f64>,
    #[serde(deserialize_with = "nan_nulls")]
    pub velocity: Vec<f64>,
    #[serde(default, deserialize_with = "nan_nulls")]
    pub reference: Vec<f64>,
    #[serde(default, deserialize_with = "nan_nulls")]
    pub reference_velocity: Vec<f64>,
    #[serde(default, deserialize_with = "nan_nulls")]
    pub error: Vec<f64>,
}

/// One `/gateway/command` message.
#[derive(Debug, Clone, Deserialize)]
pub struct CommandRow {
    pub t_ns: u64,
    pub phase: String,
    pub safety: String,
    #[serde(deserialize_with = "nan_nulls")]
    pub effort: Vec<f64>,
}

/// One `/safety/events` message (the fields the report shows).
#[derive(Debug, Clone, Deserialize)]
pub struct EventRow {
    pub t_ns: u64,
    pub class: String,
    pub cause: String,
    pub category: u8,
    pub latency_us: f64,
    #[serde(default)]
    pub state: String,
}

/// p50, p99 and max, µs.
#[derive(Debug, Clone, Copy, Default, Deserialize)]
pub struct Quantiles {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// The last `/gateway/timing` message: the live loop's figures since the start.
#[derive(Debug, Clone, Default, Deserialize)]
pub struct TimingRow {
    pub t_ns: u64,
    pub lateness_us: Option<Quantiles>,
    pub compute_us: Option<Quantiles>,
    /// `[lower edge µs, count]` per non-empty 1 µs bucket (recordings since the report).
    #[serde(default)]
    pub lateness_hist_us: Vec<[u64; 2]>,
    #[serde(default)]
    pub compute_hist_us: Vec<[u64; 2]>,
    #[serde(default)]
    pub overruns: u64,
    #[serde(default)]
    pub rx_dropped: u64,
}

/// The raw frames of one bus.
#[derive(Debug, Clone, Default)]
pub struct BusFrames {
    /// Per frame on the wire (received, sent, dropped): (t_ns, id, extended, fd, brs, len).
    pub frames: Vec<(u64, bool, bool, bool, usize)>,
    pub rx: u64,
    pub tx: u64,
    /// Received but never handed to the gateway (its queue was full).
    pub dropped: u64,
    /// Bus error frames.
    pub errors: u64,
}

/// Everything the report takes from a recording.
#[derive(Debug, Default)]
pub struct RunData {
    pub states: Vec<StateRow>,
    pub commands: Vec<CommandRow>,
    pub events: Vec<EventRow>,
    pub timing: Option<TimingRow>,
    /// Messages on `/gateway/metrics`.
    pub metrics: u64,
    /// Raw frames per bus name (`/can/<bus>/raw`).
    pub buses: BTreeMap<String, BusFrames>,
    /// Attachments: (name, media type, data).
    pub attachments: Vec<(String, String, Vec<u8>)>,
    pub lost_attachments: Vec<(String, String)>,
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// Messages of a known topic that did not parse, per topic.
    pub unparsed: BTreeMap<String, u64>,
    /// Damage the walk found: (location, what), the first 100, and the count.
    pub damage: Vec<(String, String)>,
    pub damage_count: u64,
    /// Messages in the file.
    pub messages: u64,
}

impl RunData {
    /// Whether the recording has the gateway's channels (a `cangate run`, not a raw
    /// `cangate record`).
    pub fn has_gateway(&self) -> bool {
        !self.states.is_empty() || !self.commands.is_empty()
    }

    /// The first and last log time seen on the gateway's per-tick channels, ns.
    pub fn span_ns(&self) -> Option<(u64, u64)> {
        let first = self.states.first().map(|s| s.t_ns);
        let last = self.states.last().map(|s| s.t_ns);
        first.zip(last)
    }
}

impl RunData {
    fn take<T: for<'a> Deserialize<'a>>(&mut self, topic: &str, data: &[u8]) -> Option<T> {
        match serde_json::from_slice(data) {
            Ok(v) => Some(v),
            Err(_) => {
                *self.unparsed.entry(topic.to_string()).or_default() += 1;
                None
            }
        }
    }

    fn raw(&mut self, topic: &str, bus: &str, data: &[u8]) {
        let Ok((ev, dir)) = raw_json::decode_dir(data) else {
            *self.unparsed.entry(topic.to_string()).or_default() += 1;
            return;
        };
        let b = self.buses.entry(bus.to_string()).or_default();
        match ev {
            crate::can::BusEvent::Frame(f) => {
                match dir {
                    Direction::Rx => b.rx += 1,
                    Direction::Tx => b.tx += 1,
                    Direction::RxDropped => b.dropped += 1,
                }
                b.frames.push((
                    f.t_rx_ns(),
                    f.id().is_extended(),
                    f.is_fd(),
                    f.brs(),
                    f.len(),
                ));
            }
            crate::can::BusEvent::Error(_) => b.errors += 1,
        }
    }

    fn message(&mut self, topic: &str, data: &[u8]) {
        match topic {
            JOINT_STATE_TOPIC => {
                if let Some(v) = self.take(topic, data) {
                    self.states.push(v);
                }
            }
            COMMAND_TOPIC => {
                if let Some(v) = self.take(topic, data) {
                    self.commands.push(v);
                }
            }
            SAFETY_TOPIC => {
                if let Some(v) = self.take(topic, data) {
                    self.events.push(v);
                }
            }
            TIMING_TOPIC => {
                if let Some(v) = self.take(topic, data) {
                    self.timing = Some(v);
                }
            }
            METRICS_TOPIC => self.metrics += 1,
            _ => {
                if let Some(bus) = topic
                    .strip_prefix("/can/")
                    .and_then(|r| r.strip_suffix("/raw"))
                {
                    self.raw(topic, bus, data);
                }
            }
        }
    }
}

/// Reads a recording held in memory. Never fails: what is damaged or missing is in the result.
pub fn read(buf: &[u8]) -> RunData {
    let mut d = RunData::default();
    let walked = mcap_read::walk::<std::convert::Infallible>(
        buf,
        &mut |item| {
            match item {
                Item::Message { topic, data, .. } => d.message(topic, data),
                Item::Attachment {
                    name,
                    media_type,
                    data,
                } => d
                    .attachments
                    .push((name.to_string(), media_type.to_string(), data.to_vec())),
                Item::Metadata { name, entries } => {
                    d.metadata.push((name.to_string(), entries.clone()));
                }
            }
            Ok(())
        },
        &mut |_, _| {},
    );
    let Ok(w) = walked;
    d.damage = w
        .damage
        .list
        .iter()
        .map(|x| (x.location.clone(), x.what.clone()))
        .collect();
    d.damage_count = w.damage.count;
    d.lost_attachments = w.lost_attachments;
    d.messages = w.messages;
    d
}
