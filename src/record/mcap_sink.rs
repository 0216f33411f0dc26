//! Writing MCAP files: raw frames per bus, their decoded signals, JSON messages on any topic,
//! attachments, metadata.
//!
//! With a database ([`McapSink::decode_with`]), every frame the DBC describes is also written
//! decoded on `/can/<bus>/<Message>`: `{"t_ns":…,"Signal":value,…}` (multiplexed messages
//! carry only their present signals; a NaN is `null`), with a per-message JSON schema named
//! `cangate.dbc.<Message>` listing the signals and their units, so Foxglove's Plot panel
//! offers each signal by name.
//!
//! The writer is chunked and zstd-compressed. Every chunk, once written, is readable even if
//! the process dies later (a reader recovers all complete chunks); [`McapSink::flush`] closes
//! the current chunk, and the recorder calls it periodically so a crash loses little.
//! [`McapSink::finish`] writes the summary and index, so a normally closed file is indexed.

use std::collections::{BTreeMap, HashMap};
use std::io::{Seek, Write};

use mcap::records::MessageHeader;

use super::raw_json::{self, Direction};
use crate::can::BusEvent;
use crate::dbc::{Database, Decoded, Message};

/// Topic of the raw frames of bus `bus`.
pub fn raw_topic(bus: &str) -> String {
    format!("/can/{bus}/raw")
}

/// The bus name in a raw-frame topic (`/can/<bus>/raw`).
pub fn bus_of_raw_topic(topic: &str) -> Option<&str> {
    topic.strip_prefix("/can/")?.strip_suffix("/raw")
}

/// An MCAP file being written.
pub struct McapSink<W: Write + Seek> {
    writer: mcap::Writer<W>,
    schemas: HashMap<String, u16>,
    channels: HashMap<String, u16>,
    bus_channels: HashMap<String, u16>,
    sequences: Vec<u32>,
    buf: Vec<u8>,
    messages: u64,
    signals: Option<SignalChannels>,
}

/// Decoded-signal channels: the database and, per (bus, CAN ID), the channel or `None` when the
/// DBC does not describe the ID.
struct SignalChannels {
    db: std::sync::Arc<Database>,
    decoded: Decoded,
    channels: HashMap<(u16, u32), Option<u16>>,
    buf: Vec<u8>,
}

/// The topic of message `msg` decoded from bus `bus`.
pub fn signal_topic(bus: &str, msg: &str) -> String {
    format!("/can/{bus}/{msg}")
}

/// The JSON schema of a decoded message's channel.
pub fn signal_schema(m: &Message) -> String {
    let mut props = serde_json::Map::new();
    props.insert(
        "t_ns".into(),
        serde_json::json!({"type": "integer", "description": "bus timestamp, ns since the Unix epoch"}),
    );
    props.insert(
        "tx".into(),
        serde_json::json!({"type": "boolean", "description": "sent by cangate"}),
    );
    for sig in m.signals() {
        let d = if sig.unit.is_empty() {
            String::new()
        } else {
            format!("[{}]", sig.unit)
        };
        props.insert(
            sig.name.clone(),
            serde_json::json!({"type": ["number", "null"], "description": d}),
        );
    }
    serde_json::json!({
        "title": format!("cangate.dbc.{}", m.name),
        "description": format!("{} (ID 0x{:X}) decoded with its DBC", m.name, m.id.raw()),
        "type": "object",
        "properties": props,
        "required": ["t_ns"],
    })
    .to_string()
}

/// Errors writing MCAP. An I/O failure keeps the [`std::io::Error`] itself as the source and
/// in the text (`writing MCAP: No space left on device (os error 28)`), not the mcap crate's
/// wrapper, whose text names no cause.
#[derive(Debug, thiserror::Error)]
pub enum SinkError {
    /// The file refused a write, a seek or a flush.
    #[error("writing MCAP: {0}")]
    Io(#[source] std::io::Error),
    /// The MCAP writer refused the record (too many channels, a record too large).
    #[error("writing MCAP: {0}")]
    Mcap(#[source] mcap::McapError),
}

impl From<mcap::McapError> for SinkError {
    fn from(e: mcap::McapError) -> Self {
        match e {
            mcap::McapError::Io(io) => SinkError::Io(io),
            other => SinkError::Mcap(other),
        }
    }
}

impl SinkError {
    /// The I/O error behind it, if any (a full disk: [`std::io::ErrorKind::StorageFull`]).
    pub fn io(&self) -> Option<&std::io::Error> {
        match self {
            SinkError::Io(e) => Some(e),
            SinkError::Mcap(_) => None,
        }
    }
}

impl<W: Write + Seek> McapSink<W> {
    /// Starts a file, with `metadata` stored under the name "cangate".
    pub fn create(w: W, metadata: &BTreeMap<String, String>) -> Result<Self, SinkError> {
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("cangate ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            // Level 1: the fastest zstd; recordings are written live and converted in bulk.
            .compression_level(1)
            .chunk_size(Some(1 << 20))
            .create(w)?;
        writer.write_metadata(&mcap::records::Metadata {
            name: "cangate".into(),
            metadata: metadata.clone(),
        })?;
        Ok(McapSink {
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            bus_channels: HashMap::new(),
            sequences: Vec::new(),
            buf: Vec::with_capacity(256),
            messages: 0,
            signals: None,
        })
    }

    /// From now on, also writes every frame `db` describes as decoded signals.
    pub fn decode_with(&mut self, db: std::sync::Arc<Database>) {
        self.signals = Some(SignalChannels {
            decoded: db.new_decoded(),
            db,
            channels: HashMap::new(),
            buf: Vec::with_capacity(512),
        });
    }

    /// Stores a file (a DBC, the config) inside the recording.
    pub fn attach(
        &mut self,
        name: &str,
        media_type: &str,
        data: &[u8],
        t_ns: u64,
    ) -> Result<(), SinkError> {
        self.writer.attach(&mcap::Attachment {
            log_time: t_ns,
            create_time: t_ns,
            name: name.to_string(),
            media_type: media_type.to_string(),
            data: std::borrow::Cow::Borrowed(data),
        })?;
        Ok(())
    }

    fn channel(&mut self, topic: &str, schema_name: &str, schema: &str) -> Result<u16, SinkError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let schema_id = match self.schemas.get(schema_name) {
            Some(&id) => id,
            None => {
                let id = self
                    .writer
                    .add_schema(schema_name, "jsonschema", schema.as_bytes())?;
                self.schemas.insert(schema_name.to_string(), id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(schema_id, topic, "json", &BTreeMap::new())?;
        self.channels.insert(topic.to_string(), id);
        if self.sequences.len() <= usize::from(id) {
            self.sequences.resize(usize::from(id) + 1, 0);
        }
        Ok(id)
    }

    fn write_on(
        &mut self,
        channel_id: u16,
        log_time: u64,
        publish_time: u64,
        data_from_buf: bool,
        data: &[u8],
    ) -> Result<(), SinkError> {
        let seq = &mut self.sequences[usize::from(channel_id)];
        *seq = seq.wrapping_add(1);
        let header = MessageHeader {
            channel_id,
            sequence: *seq,
            log_time,
            publish_time,
        };
        if data_from_buf {
            self.writer.write_to_known_channel(&header, &self.buf)?;
        } else {
            self.writer.write_to_known_channel(&header, data)?;
        }
        self.messages += 1;
        Ok(())
    }

    /// Writes a received frame of bus `bus`: publish time = the bus timestamp, log time = when
    /// the host got it.
    pub fn write_frame(
        &mut self,
        bus: &str,
        event: &BusEvent,
        log_time_ns: u64,
    ) -> Result<(), SinkError> {
        self.write_frame_dir(bus, event, Direction::Rx, log_time_ns)
    }

    /// Writes a frame of bus `bus` with its direction (and its decoded signals, see
    /// [`McapSink::decode_with`]).
    pub fn write_frame_dir(
        &mut self,
        bus: &str,
        event: &BusEvent,
        dir: Direction,
        log_time_ns: u64,
    ) -> Result<(), SinkError> {
        let id = match self.bus_channels.get(bus) {
            Some(&id) => id,
            None => {
                let id = self.channel(&raw_topic(bus), raw_json::SCHEMA_NAME, raw_json::SCHEMA)?;
                self.bus_channels.insert(bus.to_string(), id);
                id
            }
        };
        raw_json::encode_dir(event, dir, &mut self.buf);
        self.write_on(id, log_time_ns, event.t_rx_ns(), true, &[])?;
        if let (Some(_), BusEvent::Frame(f)) = (&self.signals, event)
            && !f.is_remote()
        {
            self.write_signals(bus, id, f, dir == Direction::Tx, log_time_ns)?;
        }
        Ok(())
    }

    fn write_signals(
        &mut self,
        bus: &str,
        raw_channel: u16,
        f: &crate::can::Frame,
        tx: bool,
        log_time_ns: u64,
    ) -> Result<(), SinkError> {
        let Some(mut sc) = self.signals.take() else {
            return Ok(());
        };
        let key = (
            raw_channel,
            f.id().raw() | (u32::from(f.id().is_extended()) << 31),
        );
        let r = (|| {
            let ch = match sc.channels.get(&key) {
                Some(c) => *c,
                None => {
                    let c = match sc.db.message_by_id(f.id()) {
                        Some(m) => Some(self.channel(
                            &signal_topic(bus, &m.name),
                            &format!("cangate.dbc.{}", m.name),
                            &signal_schema(m),
                        )?),
                        None => None,
                    };
                    sc.channels.insert(key, c);
                    c
                }
            };
            let Some(ch) = ch else { return Ok(()) };
            let Some(m) = sc.db.message_by_id(f.id()) else {
                return Ok(());
            };
            // A frame that does not decode (wrong length) is in the raw channel only.
            if m.decode(f.data(), &mut sc.decoded).is_err() {
                return Ok(());
            }
            sc.buf.clear();
            sc.buf.extend_from_slice(b"{\"t_ns\":");
            crate::dbc::json::push_u64(f.t_rx_ns(), &mut sc.buf);
            if tx {
                sc.buf.extend_from_slice(b",\"tx\":true");
            }
            let before = sc.buf.len();
            crate::dbc::json::json_signals(m, &sc.decoded, false, &mut sc.buf);
            if sc.buf.len() > before {
                sc.buf.insert(before, b',');
            }
            sc.buf.push(b'}');
            self.write_on(ch, log_time_ns, f.t_rx_ns(), false, &sc.buf)
        })();
        self.signals = Some(sc);
        r
    }

    /// Writes a JSON message on `topic` with the given schema.
    pub fn write_json(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: &str,
        log_time: u64,
        publish_time: u64,
        json: &[u8],
    ) -> Result<(), SinkError> {
        let id = self.channel(topic, schema_name, schema)?;
        self.write_on(id, log_time, publish_time, false, json)
    }

    /// Writes a metadata record.
    pub fn metadata(&mut self, name: &str, kv: &BTreeMap<String, String>) -> Result<(), SinkError> {
        self.writer.write_metadata(&mcap::records::Metadata {
            name: name.to_string(),
            metadata: kv.clone(),
        })?;
        Ok(())
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Closes the current chunk and flushes it to the file.
    pub fn flush(&mut self) -> Result<(), SinkError> {
        self.writer.flush()?;
        Ok(())
    }

    /// Writes the summary and index, and returns the inner writer.
    pub fn finish(mut self) -> Result<W, SinkError> {
        self.writer.finish()?;
        Ok(self.writer.into_inner())
    }
}
