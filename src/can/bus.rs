//! The async `CanBus` trait that every backend implements, and what moves through it.

use std::future::Future;

use super::error::BusError;
use super::frame::{CanId, Frame};

/// What a bus delivers: a frame, or an error frame.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum BusEvent {
    Frame(Frame),
    Error(BusError),
}

impl BusEvent {
    /// The receive timestamp in ns.
    pub fn t_rx_ns(&self) -> u64 {
        match self {
            BusEvent::Frame(f) => f.t_rx_ns(),
            BusEvent::Error(e) => e.t_rx_ns(),
        }
    }
}

/// Why a bus operation failed. Safety code branches on these, so they stay distinct.
#[derive(Debug, thiserror::Error)]
pub enum BusIoError {
    /// `socket(AF_CAN)` is refused: the kernel was built without CAN.
    #[error(
        "this kernel has no SocketCAN support (AF_CAN sockets are refused); load the can and can_raw \
         modules, or run the vcan tier with tests/vm/run"
    )]
    NoKernelSupport,
    /// The kernel has CAN, but there is no interface of that name.
    #[error(
        "no CAN interface named '{0}' (for a virtual one: ip link add dev {0} type vcan && ip link set up {0})"
    )]
    NoSuchInterface(String),
    /// The interface's transmit queue is full (ENOBUFS); the frame was not sent.
    #[error(
        "the TX queue of '{0}' is full (ENOBUFS): the frame was not sent; raise txqueuelen or check that the bus ACKs"
    )]
    TxQueueFull(String),
    /// The interface went down or away (ENETDOWN, ENODEV): nothing is sent or received on it.
    #[error("CAN interface '{0}' is down (ENETDOWN/ENODEV): nothing can be sent or received on it")]
    LinkDown(String),
    /// The socket's send buffer is full (EAGAIN): nothing was sent; try again shortly.
    #[error("the socket send buffer of '{0}' is full: the frame was not sent")]
    WouldBlock(String),
    /// An FD frame was sent on a bus opened for classic CAN only.
    #[error(
        "'{0}' is open for classic CAN only; this FD frame cannot be sent (open it with FD, MTU 72)"
    )]
    FdNotEnabled(String),
    /// The bus was closed.
    #[error("bus '{0}' is closed")]
    Closed(String),
    /// Any other I/O error, with what was being done.
    #[error("{what} on '{iface}': {source}")]
    Io {
        iface: String,
        what: &'static str,
        source: std::io::Error,
    },
}

/// An acceptance filter: a frame passes when `(id & mask) == (self.id & mask)`, or, for an
/// inverted filter, when it does not. `extended` selects 29-bit IDs; the mask always also
/// compares the ID kind, so a standard filter never admits an extended frame.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub struct Filter {
    pub id: u32,
    pub mask: u32,
    pub extended: bool,
    pub inverted: bool,
}

impl Filter {
    /// Whether `id` passes this filter.
    pub fn matches(&self, id: CanId) -> bool {
        let same =
            id.is_extended() == self.extended && (id.raw() & self.mask) == (self.id & self.mask);
        same != self.inverted
    }

    /// Whether a frame passes a filter list (an empty list passes everything; otherwise any match).
    pub fn any_matches(filters: &[Filter], id: CanId) -> bool {
        filters.is_empty() || filters.iter().any(|f| f.matches(id))
    }
}

/// A CAN bus: receive frames and error frames, send frames.
///
/// Implementations: [`super::socketcan::SocketCanBus`] and [`super::virtual_bus::VirtualNode`].
pub trait CanBus: Send {
    /// The interface name (`can0`, `vcan0`, or the virtual node's bus name).
    fn name(&self) -> &str;

    /// Waits for the next frame or error frame.
    fn recv(&mut self) -> impl Future<Output = Result<BusEvent, BusIoError>> + Send;

    /// Sends one frame. A full TX queue is [`BusIoError::TxQueueFull`], never a silent drop.
    fn send(&mut self, frame: &Frame) -> impl Future<Output = Result<(), BusIoError>> + Send;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filters_compare_kind_and_masked_bits() {
        let f = Filter {
            id: 0x120,
            mask: 0x7F0,
            extended: false,
            inverted: false,
        };
        assert!(f.matches(CanId::Standard(0x12F)));
        assert!(!f.matches(CanId::Standard(0x130)));
        assert!(!f.matches(CanId::Extended(0x120)));
        let inv = Filter {
            inverted: true,
            ..f
        };
        assert!(!inv.matches(CanId::Standard(0x12F)));
        assert!(inv.matches(CanId::Standard(0x130)));
        assert!(Filter::any_matches(&[], CanId::Standard(1)));
    }
}
