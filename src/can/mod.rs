//! CAN frames, bus errors, the `CanBus` trait and its backends, and the candump log format.
//!
//! - [`frame`]: [`Frame`] (classic, FD, remote; receive timestamp) and [`CanId`].
//! - [`error`]: [`BusError`], decoded from error frames.
//! - [`bus`]: the async [`CanBus`] trait, [`BusEvent`] and [`BusIoError`].
//! - [`virtual_bus`]: the in-process bus (ordered delivery, bounded queues, fault hooks).
//! - [`socketcan`]: the Linux SocketCAN backend (real `canN` or `vcanN`).
//! - [`load`]: worst-case frame times with bit stuffing, for bus-load budgets.
//! - [`candump`]: the candump log format, read and write.
//! - [`traffic`]: per-message traffic statistics (periods, jitter, measured load).

pub mod bus;
pub mod candump;
pub mod error;
pub mod frame;
pub mod load;
pub mod socketcan;
pub mod traffic;
pub mod virtual_bus;

pub use bus::{BusEvent, BusIoError, CanBus, Filter};
pub use error::{BusError, ErrorState};
pub use frame::{CanId, Frame, FrameError, FrameKind};

/// Whether `id` is `want` on the bits of `mask`, and of the same 11/29-bit kind.
pub fn id_matches(want: CanId, mask: u32, id: CanId) -> bool {
    want.is_extended() == id.is_extended() && (want.raw() & mask) == (id.raw() & mask)
}
