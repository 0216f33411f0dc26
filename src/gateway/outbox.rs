//! The frames one input made the gateway hand out, in order. The driver flushes it onto the
//! buses after every input, so a stop decided on a frame leaves at once, before the next
//! input is taken.

use crate::can::Frame;
use crate::joints::MAX_JOINTS;

/// Room for the busiest input: an enable, a command and a disable frame per joint, plus the
/// heartbeat, twice over. Reserved once, so flushing allocates nothing.
const CAPACITY: usize = 6 * MAX_JOINTS + 8;

/// Frames to send: (bus index, frame).
#[derive(Debug, Clone)]
pub struct Outbox {
    frames: Vec<(usize, Frame)>,
}

impl Default for Outbox {
    fn default() -> Self {
        Self::new()
    }
}

impl Outbox {
    /// An empty outbox with its room reserved.
    pub fn new() -> Self {
        Outbox {
            frames: Vec::with_capacity(CAPACITY),
        }
    }

    /// Adds a frame for bus `bus`.
    pub(crate) fn push(&mut self, bus: usize, frame: Frame) {
        self.frames.push((bus, frame));
    }

    /// The frames, in the order they were handed out.
    pub fn frames(&self) -> &[(usize, Frame)] {
        &self.frames
    }

    /// Whether nothing is to be sent.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Empties it (keeping its room).
    pub fn clear(&mut self) {
        self.frames.clear();
    }
}
