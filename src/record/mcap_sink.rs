//! Writing MCAP files: raw frames per bus, JSON messages on any topic, attachments, metadata.
//!
//! The writer is chunked and zstd-compressed. Every chunk, once written, is readable even if
//! the process dies later (a reader recovers all complete chunks); [`McapSink::flush`] closes
//! the current chunk, and the recorder calls it periodically so a crash loses little.
//! [`McapSink::finish`] writes the summary and index, so a normally closed file is indexed.

use std::collections::{BTreeMap, HashMap};
use std::io::{Seek, Write};

use mcap::records::MessageHeader;

use super::raw_json;
use crate::can::BusEvent;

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
}

/// Errors writing MCAP.
#[derive(Debug, thiserror::Error)]
#[error("writing MCAP: {0}")]
pub struct SinkError(#[from] mcap::McapError);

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
        })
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

    /// Writes a raw frame of bus `bus`: publish time = the bus timestamp, log time = when the
    /// host got it.
    pub fn write_frame(
        &mut self,
        bus: &str,
        event: &BusEvent,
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
        raw_json::encode(event, &mut self.buf);
        self.write_on(id, log_time_ns, event.t_rx_ns(), true, &[])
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
