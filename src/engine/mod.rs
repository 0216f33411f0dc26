//! The engine: the one loop that drives a [`Gateway`]. Every driver — the live loop
//! ([`live`]), the lockstep harness and resim ([`resim`]) — does the same thing for each
//! input: [`Engine::feed`] hands it to the gateway with its `now_ns`, flushes the outbox onto
//! a [`Port`], feeds the bus's refusals back as [`Input::TxRefused`], and lets the journal
//! (when recording) observe the input and what was sent.
//!
//! - [`port`]: where frames go (SocketCAN, the in-process bus, the lockstep robot, resim's
//!   comparison with a recording) and where received ones come from.
//! - [`journal`]: the recording's format, both ways: the writer (an observer of inputs and
//!   flushes) and the reader resim uses.
//! - [`live`]: the gateway on real threads, buses and clock.
//! - [`resim`]: a recording re-run and compared bit for bit.
//! - [`periodic`], [`histogram`]: the fixed-rate loop on absolute deadlines, and
//!   allocation-free latency histograms.

pub mod histogram;
pub mod journal;
pub mod live;
pub mod periodic;
pub mod port;
pub mod resim;

use std::time::Instant;

use crate::can::Frame;
use crate::gateway::{Gateway, Input, Outbox, Phase, TxErrorKind};
use crate::safety::supervisor::ResetRefused;

pub use histogram::Histogram;
pub use journal::Journal;
pub use port::Port;

/// At most this many refusals are fed back after one input (each may make the gateway hand
/// out more frames, which the bus may refuse again); the rest are only counted.
pub const MAX_REFUSALS: usize = 64;

/// What one flushed frame became.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Flushed {
    pub bus: usize,
    pub frame: Frame,
    /// `None`: sent; else why the bus refused it.
    pub refused: Option<TxErrorKind>,
}

/// A gateway with its outbox and, when recording, its journal.
pub struct Engine {
    pub gw: Gateway,
    pub journal: Option<Journal>,
    out: Outbox,
    flushed: Vec<Flushed>,
    pending: Vec<Input>,
    /// Wall-clock time of the control ticks that followed the trajectory (the gateway itself
    /// reads no clock).
    compute: Histogram,
    /// Refusals beyond [`MAX_REFUSALS`] for one input, counted, not fed back.
    pub refusals_dropped: u64,
}

impl Engine {
    pub fn new(gw: Gateway, journal: Option<Journal>) -> Self {
        Engine {
            gw,
            journal,
            out: Outbox::new(),
            flushed: Vec::with_capacity(128),
            pending: Vec::with_capacity(MAX_REFUSALS),
            compute: Histogram::new(),
            refusals_dropped: 0,
        }
    }

    /// Hands `input` to the gateway at `now_ns`, flushes what it sends onto `port`, and feeds
    /// the port's refusals back. Returns the outcome of an operator reset.
    pub fn feed(
        &mut self,
        input: &Input,
        now_ns: u64,
        port: &mut impl Port,
    ) -> Result<(), ResetRefused> {
        let r = self.step(input, now_ns, port);
        let mut k = 0;
        while k < self.pending.len() {
            let refusal = self.pending[k].clone();
            let _ = self.step(&refusal, now_ns, port);
            k += 1;
        }
        self.pending.clear();
        r
    }

    fn step(
        &mut self,
        input: &Input,
        now_ns: u64,
        port: &mut impl Port,
    ) -> Result<(), ResetRefused> {
        self.out.clear();
        let timed =
            matches!(input, Input::Tick) && matches!(self.gw.phase(), Phase::Running { .. });
        let t0 = timed.then(Instant::now);
        let r = self.gw.handle(input, now_ns, &mut self.out);
        self.flushed.clear();
        for &(bus, frame) in self.out.frames() {
            let refused = port
                .send(bus, &frame, now_ns)
                .err()
                .map(|e| TxErrorKind::of(&e));
            self.flushed.push(Flushed {
                bus,
                frame,
                refused,
            });
            if let Some(kind) = refused {
                if self.pending.len() < MAX_REFUSALS {
                    self.pending.push(Input::TxRefused { bus, frame, kind });
                } else {
                    self.refusals_dropped += 1;
                }
            }
        }
        if let Some(t0) = t0 {
            self.compute.record(t0.elapsed().as_nanos() as u64);
        }
        if let Some(j) = &mut self.journal {
            j.observe(input, now_ns, &self.flushed, &self.gw);
        }
        r
    }

    /// The frames the last input's flush sent or had refused.
    pub fn last_flush(&self) -> &[Flushed] {
        &self.flushed
    }

    /// Wall-clock compute time of the ticks that followed the trajectory.
    pub fn compute(&self) -> &Histogram {
        &self.compute
    }
}
