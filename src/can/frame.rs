//! The CAN frame as it moves through cangate: classic, FD and remote frames with a receive
//! timestamp. A `Frame` is `Copy`, 80 bytes, and never allocates.

use std::fmt;

/// Largest payload of a classic CAN frame.
pub const CAN_MAX_LEN: usize = 8;
/// Largest payload of a CAN FD frame.
pub const CANFD_MAX_LEN: usize = 64;
/// The payload lengths a CAN FD frame can have (ISO 11898-1: DLC 9..15 map to 12..64).
pub const CANFD_VALID_LENS: [usize; 16] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64];

/// Largest 11-bit identifier.
pub const SFF_MAX: u32 = 0x7FF;
/// Largest 29-bit identifier.
pub const EFF_MAX: u32 = 0x1FFF_FFFF;

/// Why a frame could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("standard CAN ID 0x{0:X} is larger than 0x7FF")]
    StandardIdTooLarge(u32),
    #[error("extended CAN ID 0x{0:X} is larger than 0x1FFFFFFF")]
    ExtendedIdTooLarge(u32),
    #[error("a classic CAN frame carries at most 8 bytes, not {0}")]
    ClassicTooLong(usize),
    #[error("{0} bytes is not a valid CAN FD length (valid: 0-8, 12, 16, 20, 24, 32, 48, 64)")]
    InvalidFdLength(usize),
    #[error("a remote frame requests at most 8 bytes, not {0}")]
    RemoteTooLong(usize),
}

/// A CAN identifier: 11-bit standard or 29-bit extended.
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Debug)]
pub enum CanId {
    /// 11-bit identifier (0..=0x7FF).
    Standard(u16),
    /// 29-bit identifier (0..=0x1FFF_FFFF).
    Extended(u32),
}

impl CanId {
    /// An 11-bit identifier, checked.
    pub fn standard(id: u32) -> Result<Self, FrameError> {
        if id > SFF_MAX {
            return Err(FrameError::StandardIdTooLarge(id));
        }
        Ok(CanId::Standard(id as u16))
    }

    /// A 29-bit identifier, checked.
    pub fn extended(id: u32) -> Result<Self, FrameError> {
        if id > EFF_MAX {
            return Err(FrameError::ExtendedIdTooLarge(id));
        }
        Ok(CanId::Extended(id))
    }

    /// The identifier without any flag bits.
    pub fn raw(self) -> u32 {
        match self {
            CanId::Standard(id) => u32::from(id),
            CanId::Extended(id) => id,
        }
    }

    /// Whether this is a 29-bit identifier.
    pub fn is_extended(self) -> bool {
        matches!(self, CanId::Extended(_))
    }
}

impl fmt::Display for CanId {
    /// candump style: three hex digits for standard IDs, eight for extended ones.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CanId::Standard(id) => write!(f, "{id:03X}"),
            CanId::Extended(id) => write!(f, "{id:08X}"),
        }
    }
}

/// What kind of frame it is.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
pub enum FrameKind {
    /// A classic CAN data frame (0-8 bytes).
    Data,
    /// A classic remote transmission request; `len` is the requested length.
    Remote,
    /// A CAN FD frame, with its bit-rate-switch and error-state-indicator flags.
    Fd { brs: bool, esi: bool },
}

/// A CAN or CAN FD frame with its receive timestamp.
#[derive(Clone, Copy)]
pub struct Frame {
    id: CanId,
    kind: FrameKind,
    len: u8,
    data: [u8; CANFD_MAX_LEN],
    t_rx_ns: u64,
}

impl Frame {
    /// A classic data frame of 0-8 bytes.
    pub fn new(id: CanId, data: &[u8]) -> Result<Self, FrameError> {
        if data.len() > CAN_MAX_LEN {
            return Err(FrameError::ClassicTooLong(data.len()));
        }
        Ok(Self::build(id, FrameKind::Data, data))
    }

    /// A CAN FD frame; `data.len()` must be one of [`CANFD_VALID_LENS`].
    pub fn new_fd(id: CanId, data: &[u8], brs: bool, esi: bool) -> Result<Self, FrameError> {
        if !is_valid_fd_len(data.len()) {
            return Err(FrameError::InvalidFdLength(data.len()));
        }
        Ok(Self::build(id, FrameKind::Fd { brs, esi }, data))
    }

    /// A remote frame requesting `len` (0-8) bytes.
    pub fn new_remote(id: CanId, len: usize) -> Result<Self, FrameError> {
        if len > CAN_MAX_LEN {
            return Err(FrameError::RemoteTooLong(len));
        }
        let mut f = Self::build(id, FrameKind::Remote, &[]);
        f.len = len as u8;
        Ok(f)
    }

    fn build(id: CanId, kind: FrameKind, data: &[u8]) -> Self {
        let mut buf = [0u8; CANFD_MAX_LEN];
        buf[..data.len()].copy_from_slice(data);
        Frame {
            id,
            kind,
            len: data.len() as u8,
            data: buf,
            t_rx_ns: 0,
        }
    }

    /// The same frame with a receive timestamp (ns since the Unix epoch, or the bus clock).
    #[must_use]
    pub fn with_timestamp(mut self, t_rx_ns: u64) -> Self {
        self.t_rx_ns = t_rx_ns;
        self
    }

    /// Sets the receive timestamp.
    pub fn set_timestamp(&mut self, t_rx_ns: u64) {
        self.t_rx_ns = t_rx_ns;
    }

    pub fn id(&self) -> CanId {
        self.id
    }

    pub fn kind(&self) -> FrameKind {
        self.kind
    }

    /// The payload (empty for a remote frame).
    pub fn data(&self) -> &[u8] {
        match self.kind {
            FrameKind::Remote => &[],
            _ => &self.data[..usize::from(self.len)],
        }
    }

    /// The payload, writable; its length cannot change.
    pub fn data_mut(&mut self) -> &mut [u8] {
        match self.kind {
            FrameKind::Remote => &mut [],
            _ => &mut self.data[..usize::from(self.len)],
        }
    }

    /// The payload length in bytes; for a remote frame, the requested length.
    pub fn len(&self) -> usize {
        usize::from(self.len)
    }

    /// Whether the payload is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The data length code on the wire (for FD, 9..15 stand for 12..64 bytes).
    pub fn dlc(&self) -> u8 {
        len_to_dlc(usize::from(self.len))
    }

    pub fn is_fd(&self) -> bool {
        matches!(self.kind, FrameKind::Fd { .. })
    }

    pub fn is_remote(&self) -> bool {
        matches!(self.kind, FrameKind::Remote)
    }

    /// Bit rate switch (FD only).
    pub fn brs(&self) -> bool {
        matches!(self.kind, FrameKind::Fd { brs: true, .. })
    }

    /// Error state indicator (FD only).
    pub fn esi(&self) -> bool {
        matches!(self.kind, FrameKind::Fd { esi: true, .. })
    }

    /// Receive timestamp in ns (0 when unknown).
    pub fn t_rx_ns(&self) -> u64 {
        self.t_rx_ns
    }
}

impl PartialEq for Frame {
    /// Frames are equal when they carry the same bits on the wire and the same timestamp.
    fn eq(&self, other: &Self) -> bool {
        self.id == other.id
            && self.kind == other.kind
            && self.len == other.len
            && self.data() == other.data()
            && self.t_rx_ns == other.t_rx_ns
    }
}
impl Eq for Frame {}

impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Frame({self} @{}ns)", self.t_rx_ns)
    }
}

impl fmt::Display for Frame {
    /// The candump notation of the frame: `123#DEADBEEF`, `123#R4`, `123##5DEAD` (FD flags
    /// BRS 1, ESI 2, FDF 4, as candump prints them).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.id)?;
        match self.kind {
            FrameKind::Remote => {
                f.write_str("#R")?;
                if self.len > 0 {
                    write!(f, "{}", self.len)?;
                }
                return Ok(());
            }
            FrameKind::Data => f.write_str("#")?,
            FrameKind::Fd { brs, esi } => {
                write!(f, "##{:X}", u8::from(brs) | (u8::from(esi) << 1) | 4)?;
            }
        }
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

/// Whether `len` bytes is a valid CAN FD payload length.
pub fn is_valid_fd_len(len: usize) -> bool {
    CANFD_VALID_LENS.contains(&len)
}

/// The smallest valid CAN FD length that holds `len` bytes, or `None` above 64.
pub fn fd_len_for(len: usize) -> Option<usize> {
    CANFD_VALID_LENS.iter().copied().find(|&l| l >= len)
}

/// DLC code for a payload length (lengths that are not valid FD lengths round up).
pub fn len_to_dlc(len: usize) -> u8 {
    CANFD_VALID_LENS
        .iter()
        .position(|&l| l >= len)
        .unwrap_or(15) as u8
}

/// Payload length for a DLC code (FD semantics above 8).
pub fn dlc_to_len(dlc: u8) -> usize {
    CANFD_VALID_LENS[usize::from(dlc & 0x0F)]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn std_id(id: u32) -> CanId {
        CanId::standard(id).expect("valid id")
    }

    #[test]
    fn ids_are_range_checked() {
        assert_eq!(CanId::standard(0x7FF), Ok(CanId::Standard(0x7FF)));
        assert_eq!(
            CanId::standard(0x800),
            Err(FrameError::StandardIdTooLarge(0x800))
        );
        assert_eq!(
            CanId::extended(0x1FFF_FFFF),
            Ok(CanId::Extended(0x1FFF_FFFF))
        );
        assert!(CanId::extended(0x2000_0000).is_err());
    }

    #[test]
    fn classic_frames_hold_up_to_eight_bytes() {
        assert!(Frame::new(std_id(1), &[0; 8]).is_ok());
        assert_eq!(
            Frame::new(std_id(1), &[0; 9]),
            Err(FrameError::ClassicTooLong(9))
        );
    }

    #[test]
    fn fd_frames_take_only_valid_lengths() {
        for len in 0..=64 {
            let r = Frame::new_fd(std_id(1), &vec![0xAA; len], true, false);
            assert_eq!(r.is_ok(), CANFD_VALID_LENS.contains(&len), "len {len}");
        }
        let f = Frame::new_fd(std_id(1), &[1; 12], true, true).expect("valid");
        assert_eq!(f.dlc(), 9);
        assert!(f.brs() && f.esi() && f.is_fd());
    }

    #[test]
    fn dlc_and_len_agree() {
        for (dlc, len) in CANFD_VALID_LENS.iter().enumerate() {
            assert_eq!(len_to_dlc(*len), dlc as u8);
            assert_eq!(dlc_to_len(dlc as u8), *len);
        }
        assert_eq!(fd_len_for(13), Some(16));
        assert_eq!(fd_len_for(65), None);
    }

    #[test]
    fn remote_frames_have_no_payload_but_a_length() {
        let f = Frame::new_remote(std_id(0x123), 4).expect("valid");
        assert!(f.data().is_empty());
        assert_eq!(f.len(), 4);
        assert_eq!(f.to_string(), "123#R4");
        assert!(Frame::new_remote(std_id(0x123), 9).is_err());
    }

    #[test]
    fn display_is_candump_notation() {
        let f = Frame::new(std_id(0x123), &[0xDE, 0xAD, 0xBE, 0xEF]).expect("valid");
        assert_eq!(f.to_string(), "123#DEADBEEF");
        let e = Frame::new(CanId::Extended(0x123), &[]).expect("valid");
        assert_eq!(e.to_string(), "00000123#");
        let fd = Frame::new_fd(std_id(0x10), &[1, 2], true, false).expect("valid");
        assert_eq!(fd.to_string(), "010##50102");
    }
}
