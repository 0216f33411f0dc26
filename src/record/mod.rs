//! Recording and replay: MCAP files (raw frames per bus, JSON channels for Foxglove), reading
//! candump and MCAP alike, and replaying frames onto a bus on absolute deadlines.
//!
//! - [`raw_json`]: the `cangate.CanFrame` JSON form of a frame (payload in base64).
//! - [`mcap_sink`]: the MCAP writer.
//! - [`logfile`]: reading frames from `.log` or `.mcap`, recovering what can be recovered.
//! - [`mcap_read`]: walking an MCAP file record by record past damage.
//! - [`recorder`]: the MCAP writer thread behind a bounded, never-blocking queue.
//! - [`replay`]: the replay scheduler.
//! - `live_sink` (feature `live`): the recorder's messages served over the Foxglove
//!   WebSocket protocol.

#[cfg(feature = "live")]
pub mod live_sink;
pub mod logfile;
pub mod mcap_read;
pub mod mcap_sink;
pub mod raw_json;
pub mod recorder;
pub mod replay;
