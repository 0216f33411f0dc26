//! The Linux SocketCAN backend (socketcan 4 with tokio): real `canN` or virtual `vcanN`.
//!
//! One `CAN_RAW` socket with FD frames enabled (it also carries classic frames), error frames
//! on, kernel receive timestamps (`SO_TIMESTAMPNS`, wall clock, ns), ID/mask filters (inverted ones
//! too), and optional echo of our own frames. `ENOBUFS` (a full TX queue) is reported as
//! [`BusIoError::TxQueueFull`], never swallowed. A link that goes down wakes a waiting `recv`
//! with [`BusIoError::LinkDown`]: the socket is registered for error readiness as well, because
//! the kernel signals a link going down only as a socket error (EPOLLERR), not as readability.

use std::io;
use std::time::UNIX_EPOCH;

use tokio::io::Interest;
use tokio::io::unix::AsyncFd;

use socketcan::id::FdFlags;
use socketcan::{
    CanAnyFrame, CanDataFrame, CanErrorFrame, CanFdFrame, CanFilter, CanRemoteFrame, EmbeddedFrame,
    ExtendedId, Id, Socket, SocketOptions, StandardId,
};

use super::bus::{BusEvent, BusIoError, CanBus, Filter};
use super::error::BusError;
use super::frame::{CanId, Frame, FrameError};

const CAN_EFF_FLAG: u32 = 0x8000_0000;
const CAN_ERR_MASK: u32 = 0x1FFF_FFFF;

/// How to open a SocketCAN interface.
#[derive(Clone, Debug)]
pub struct SocketCanOptions {
    /// Send and expect CAN FD frames (the interface needs MTU 72).
    pub fd: bool,
    /// Acceptance filters; empty accepts everything. Several filters are OR-ed, as in the kernel.
    pub filters: Vec<Filter>,
    /// Receive our own sent frames back (`CAN_RAW_RECV_OWN_MSGS`).
    pub echo_own: bool,
    /// Receive error frames (all error classes).
    pub error_frames: bool,
    /// Stamp received frames with the kernel's receive time; otherwise with the time of reading.
    pub timestamps: bool,
}

impl Default for SocketCanOptions {
    fn default() -> Self {
        SocketCanOptions {
            fd: false,
            filters: Vec::new(),
            echo_own: false,
            error_frames: true,
            timestamps: true,
        }
    }
}

/// An open SocketCAN interface.
pub struct SocketCanBus {
    sock: AsyncFd<socketcan::CanFdSocket>,
    name: String,
    fd: bool,
    timestamps: bool,
}

impl std::fmt::Debug for SocketCanBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "SocketCanBus({}, fd={})", self.name, self.fd)
    }
}

/// Whether this kernel accepts `AF_CAN` sockets at all.
///
/// Opening by name resolves the index first, so a kernel without CAN answers "No such device"
/// for every name; binding a CAN socket to interface 1 tells the two cases apart.
pub fn kernel_has_socketcan() -> bool {
    match socketcan::CanSocket::open_iface(1) {
        Ok(_) => true,
        Err(e) => e.raw_os_error() != Some(libc::EAFNOSUPPORT),
    }
}

fn io_err(iface: &str, what: &'static str, source: io::Error) -> BusIoError {
    BusIoError::Io {
        iface: iface.to_string(),
        what,
        source,
    }
}

fn to_socketcan_filter(f: &Filter) -> CanFilter {
    let (id, mask) = if f.extended {
        (
            (f.id & CAN_ERR_MASK) | CAN_EFF_FLAG,
            (f.mask & CAN_ERR_MASK) | CAN_EFF_FLAG,
        )
    } else {
        (f.id & 0x7FF, (f.mask & 0x7FF) | CAN_EFF_FLAG)
    };
    if f.inverted {
        CanFilter::new_inverted(id, mask)
    } else {
        CanFilter::new(id, mask)
    }
}

fn mtu_of(iface: &str) -> Option<u32> {
    std::fs::read_to_string(format!("/sys/class/net/{iface}/mtu"))
        .ok()?
        .trim()
        .parse()
        .ok()
}

impl SocketCanBus {
    /// Opens `iface` with `opts`.
    pub fn open(iface: &str, opts: &SocketCanOptions) -> Result<Self, BusIoError> {
        let sock = match socketcan::CanFdSocket::open(iface) {
            Ok(s) => s,
            Err(e) if e.raw_os_error() == Some(libc::EAFNOSUPPORT) => {
                return Err(BusIoError::NoKernelSupport);
            }
            Err(e) if e.raw_os_error() == Some(libc::ENODEV) => {
                return Err(if kernel_has_socketcan() {
                    BusIoError::NoSuchInterface(iface.to_string())
                } else {
                    BusIoError::NoKernelSupport
                });
            }
            Err(e) => return Err(io_err(iface, "opening the CAN socket", e)),
        };
        if opts.fd
            && let Some(mtu) = mtu_of(iface)
            && mtu < 72
        {
            return Err(io_err(
                iface,
                "opening for CAN FD",
                io::Error::other(format!(
                    "the interface has MTU {mtu}; CAN FD needs 72 (ip link set {iface} mtu 72)"
                )),
            ));
        }
        if !opts.filters.is_empty() {
            let filters: Vec<CanFilter> = opts.filters.iter().map(to_socketcan_filter).collect();
            sock.set_filters(&filters)
                .map_err(|e| io_err(iface, "setting filters", e))?;
        }
        if opts.error_frames {
            sock.set_error_filter_accept_all()
                .map_err(|e| io_err(iface, "enabling error frames", e))?;
        }
        sock.set_recv_own_msgs(opts.echo_own)
            .map_err(|e| io_err(iface, "setting echo of own frames", e))?;
        if opts.timestamps {
            sock.set_recv_timestamp(true)
                .map_err(|e| io_err(iface, "enabling receive timestamps", e))?;
        }
        sock.set_nonblocking(true)
            .map_err(|e| io_err(iface, "making the socket non-blocking", e))?;
        let interest = Interest::READABLE
            .add(Interest::WRITABLE)
            .add(Interest::ERROR);
        let sock = register(sock, interest)
            .map_err(|e| io_err(iface, "registering the socket with tokio", e))?;
        Ok(SocketCanBus {
            sock,
            name: iface.to_string(),
            fd: opts.fd,
            timestamps: opts.timestamps,
        })
    }

    fn to_any(&self, frame: &Frame) -> Result<CanAnyFrame, BusIoError> {
        let id: Id = match frame.id() {
            CanId::Standard(v) => StandardId::new(v).map(Id::Standard),
            CanId::Extended(v) => ExtendedId::new(v).map(Id::Extended),
        }
        .ok_or_else(|| {
            io_err(
                &self.name,
                "building a frame",
                io::Error::other("CAN ID out of range"),
            )
        })?;
        let bad = || {
            io_err(
                &self.name,
                "building a frame",
                io::Error::other("payload does not fit"),
            )
        };
        if frame.is_fd() {
            if !self.fd {
                return Err(BusIoError::FdNotEnabled(self.name.clone()));
            }
            let mut flags = FdFlags::empty();
            if frame.brs() {
                flags |= FdFlags::BRS;
            }
            if frame.esi() {
                flags |= FdFlags::ESI;
            }
            return CanFdFrame::with_flags(id, frame.data(), flags)
                .map(CanAnyFrame::Fd)
                .ok_or_else(bad);
        }
        if frame.is_remote() {
            return CanRemoteFrame::new_remote(id, frame.len())
                .map(CanAnyFrame::Remote)
                .ok_or_else(bad);
        }
        CanDataFrame::new(id, frame.data())
            .map(CanAnyFrame::Normal)
            .ok_or_else(bad)
    }

    fn map_send_err(&self, e: io::Error) -> BusIoError {
        if e.raw_os_error() == Some(libc::ENOBUFS) {
            BusIoError::TxQueueFull(self.name.clone())
        } else if is_link_down(&e) {
            BusIoError::LinkDown(self.name.clone())
        } else if e.kind() == io::ErrorKind::WouldBlock {
            BusIoError::WouldBlock(self.name.clone())
        } else {
            io_err(&self.name, "sending a frame", e)
        }
    }

    /// Sends without waiting: a full socket buffer is [`BusIoError::WouldBlock`], a full
    /// interface queue is [`BusIoError::TxQueueFull`].
    pub fn try_send(&self, frame: &Frame) -> Result<(), BusIoError> {
        let any = self.to_any(frame)?;
        self.sock
            .get_ref()
            .write_frame(&any)
            .map_err(|e| self.map_send_err(e))
    }

    /// Writes a raw error frame (for fault-injection tests on vcan; real controllers make these).
    pub fn send_error_frame(&self, err: &BusError) -> Result<(), BusIoError> {
        let f = CanErrorFrame::new_error(err.class(), err.data()).map_err(|e| {
            io_err(
                &self.name,
                "building an error frame",
                io::Error::other(e.to_string()),
            )
        })?;
        self.sock
            .get_ref()
            .write_frame(&CanAnyFrame::Error(f))
            .map_err(|e| self.map_send_err(e))
    }

    /// Waits for the next frame or error frame through a shared reference (one task receives
    /// while another thread sends with [`SocketCanBus::try_send`]).
    pub async fn recv_shared(&self) -> Result<BusEvent, BusIoError> {
        loop {
            let mut guard = self
                .sock
                .ready(Interest::READABLE.add(Interest::ERROR))
                .await
                .map_err(|e| io_err(&self.name, "waiting for the socket", e))?;
            let timestamps = self.timestamps;
            let read = guard.try_io(|inner| {
                if timestamps {
                    inner.get_ref().read_frame_with_timestamp().map(|(any, t)| {
                        (
                            any,
                            t.duration_since(UNIX_EPOCH)
                                .map_or(0, |d| d.as_nanos() as u64),
                        )
                    })
                } else {
                    inner
                        .get_ref()
                        .read_frame()
                        .map(|any| (any, crate::clock::Clock::now_ns(&crate::clock::SystemClock)))
                }
            });
            match read {
                Ok(Ok((any, t_ns))) => {
                    return convert(any, t_ns).map_err(|m| {
                        io_err(&self.name, "decoding a received frame", io::Error::other(m))
                    });
                }
                Ok(Err(e)) if is_link_down(&e) => {
                    return Err(BusIoError::LinkDown(self.name.clone()));
                }
                Ok(Err(e)) => return Err(io_err(&self.name, "receiving", e)),
                // Spurious readiness: wait again.
                Err(_would_block) => continue,
            }
        }
    }

    /// Whether the socket was opened for CAN FD.
    pub fn is_fd(&self) -> bool {
        self.fd
    }
}

/// Registers the socket with tokio's reactor for `interest`.
#[allow(unsafe_code)]
fn register(
    sock: socketcan::CanFdSocket,
    interest: Interest,
) -> io::Result<AsyncFd<socketcan::CanFdSocket>> {
    if tokio::runtime::Handle::try_current().is_err() {
        return Err(io::Error::other(
            "a SocketCAN bus must be opened inside a tokio runtime",
        ));
    }
    // SAFETY: `register_with_interest` requires that the value owns a valid file descriptor
    // that is not closed or replaced while the `AsyncFd` holds it. `CanFdSocket` owns its
    // socket (a `socket2::Socket`) and is moved into the `AsyncFd`; nothing here takes it out
    // again (no `into_inner`), so the descriptor lives exactly as long as the registration.
    unsafe { AsyncFd::register_with_interest(sock, interest) }.map_err(|e| e.into_parts().1)
}

fn is_link_down(e: &io::Error) -> bool {
    matches!(
        e.raw_os_error(),
        Some(libc::ENETDOWN | libc::ENODEV | libc::ENXIO)
    )
}

fn convert_id(id: Id) -> CanId {
    match id {
        Id::Standard(s) => CanId::Standard(s.as_raw()),
        Id::Extended(e) => CanId::Extended(e.as_raw()),
    }
}

/// Converts a received socketcan frame, stamped with `t_ns`.
fn convert(any: CanAnyFrame, t_ns: u64) -> Result<BusEvent, FrameError> {
    let frame = match any {
        CanAnyFrame::Normal(f) => Frame::new(convert_id(f.id()), f.data()),
        CanAnyFrame::Remote(f) => Frame::new_remote(convert_id(f.id()), f.dlc()),
        CanAnyFrame::Fd(f) => Frame::new_fd(convert_id(f.id()), f.data(), f.is_brs(), f.is_esi()),
        CanAnyFrame::Error(e) => {
            return Ok(BusEvent::Error(
                BusError::from_raw(e.error_bits(), e.data()).with_timestamp(t_ns),
            ));
        }
    };
    frame.map(|f| BusEvent::Frame(f.with_timestamp(t_ns)))
}

impl CanBus for SocketCanBus {
    fn name(&self) -> &str {
        &self.name
    }

    async fn recv(&mut self) -> Result<BusEvent, BusIoError> {
        self.recv_shared().await
    }

    async fn send(&mut self, frame: &Frame) -> Result<(), BusIoError> {
        let any = self.to_any(frame)?;
        self.sock
            .async_io(Interest::WRITABLE, |inner| inner.write_frame(&any))
            .await
            .map_err(|e| self.map_send_err(e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_kernel_without_can_is_named_plainly() {
        if kernel_has_socketcan() {
            eprintln!(
                "SKIPPED: this kernel has SocketCAN; the no-CAN message cannot be checked here"
            );
            return;
        }
        let err =
            SocketCanBus::open("vcan0", &SocketCanOptions::default()).expect_err("no CAN here");
        assert!(matches!(err, BusIoError::NoKernelSupport), "{err:?}");
        assert!(
            err.to_string()
                .contains("this kernel has no SocketCAN support"),
            "{err}"
        );
    }

    #[test]
    fn filters_carry_the_id_kind() {
        let std = to_socketcan_filter(&Filter {
            id: 0x123,
            mask: 0x7FF,
            extended: false,
            inverted: false,
        });
        let ext = to_socketcan_filter(&Filter {
            id: 0x123,
            mask: 0x1FFF_FFFF,
            extended: true,
            inverted: false,
        });
        assert_ne!(format!("{std:?}"), format!("{ext:?}"));
    }

    #[test]
    fn received_frames_convert_exactly() {
        let id = Id::Extended(ExtendedId::new(0x1234_5678).expect("valid"));
        let any = CanAnyFrame::Normal(CanDataFrame::new(id, &[1, 2, 3]).expect("valid"));
        let ev = convert(any, 42).expect("converts");
        let BusEvent::Frame(f) = ev else {
            panic!("expected a frame")
        };
        assert_eq!(f.id(), CanId::Extended(0x1234_5678));
        assert_eq!(f.data(), &[1, 2, 3]);
        assert_eq!(f.t_rx_ns(), 42);
        let fd = CanFdFrame::with_flags(id, &[0; 12], FdFlags::BRS).expect("valid");
        let BusEvent::Frame(f) = convert(CanAnyFrame::Fd(fd), 0).expect("converts") else {
            panic!("frame")
        };
        assert!(f.is_fd() && f.brs() && !f.esi());
        assert_eq!(f.len(), 12);
        let err = CanErrorFrame::new_error(0x40, &[0; 8]).expect("valid");
        let BusEvent::Error(e) = convert(CanAnyFrame::Error(err), 0).expect("converts") else {
            panic!("error")
        };
        assert!(e.is_bus_off());
    }
}
