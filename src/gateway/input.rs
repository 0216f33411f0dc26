//! The gateway's one input vocabulary. Every driver (the live loop, the lockstep harness,
//! resim) hands the gateway these, each with the `now_ns` it happens at, through
//! [`super::Gateway::handle`].

use serde::{Deserialize, Serialize};

use crate::can::{BusEvent, BusIoError, Frame};

/// One input of the gateway.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// A frame or error frame received on bus `bus` (the config's `[[bus]]` index).
    Frame { bus: usize, event: BusEvent },
    /// A control tick.
    Tick,
    /// The next tick runs late: its loop missed at least one deadline, and the first deadline
    /// it missed was `late_ns` ago. The tick judges stream ages at that deadline (a stall of
    /// the gateway's own loop is not stale input) and the supervisor weighs the lateness
    /// against its overrun tolerance (docs/ARCHITECTURE.md, "Safety model").
    Late { late_ns: u64 },
    /// A controlled stop was asked for (the end of `--duration`, Ctrl-C, SIGTERM).
    Shutdown,
    /// The operator's reset.
    Reset,
    /// The bus refused a frame the gateway handed out (its TX queue was full, say). Drivers
    /// feed this right after flushing the outbox that held the frame.
    TxRefused {
        bus: usize,
        frame: Frame,
        kind: TxErrorKind,
    },
}

impl Input {
    /// The lateness a [`Input::Late`] carries (the journal writes it beside the op).
    pub fn late_ns(&self) -> Option<u64> {
        match self {
            Input::Late { late_ns } => Some(*late_ns),
            _ => None,
        }
    }

    /// The journal's name of an input that is not a frame (frames have topics of their own).
    pub fn op(&self) -> Option<Op> {
        match self {
            Input::Tick => Some(Op::Tick),
            Input::Late { .. } => Some(Op::Late),
            Input::Shutdown => Some(Op::Shutdown),
            Input::Reset => Some(Op::Reset),
            Input::Frame { .. } | Input::TxRefused { .. } => None,
        }
    }
}

/// The inputs that are written as `/gateway/input` records, by their stable names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Op {
    Tick,
    Late,
    Shutdown,
    Reset,
}

impl Op {
    /// The input this names; `late_ns` is the lateness a [`Op::Late`] record carries.
    pub fn input(self, late_ns: u64) -> Input {
        match self {
            Op::Tick => Input::Tick,
            Op::Late => Input::Late { late_ns },
            Op::Shutdown => Input::Shutdown,
            Op::Reset => Input::Reset,
        }
    }
}

/// Why a bus refused a frame, by stable name (journal and summary).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TxErrorKind {
    /// The interface's TX queue is full.
    TxQueueFull,
    /// The socket would block.
    WouldBlock,
    /// Anything else (the link is down, the socket closed, …).
    Other,
}

impl TxErrorKind {
    /// The kind of a send error.
    pub fn of(e: &BusIoError) -> Self {
        match e {
            BusIoError::TxQueueFull(_) => TxErrorKind::TxQueueFull,
            BusIoError::WouldBlock(_) => TxErrorKind::WouldBlock,
            _ => TxErrorKind::Other,
        }
    }

    /// A full queue, as opposed to a broken link: the safety supervisor's `tx_queue_full`.
    pub fn is_congestion(self) -> bool {
        matches!(self, TxErrorKind::TxQueueFull | TxErrorKind::WouldBlock)
    }
}
