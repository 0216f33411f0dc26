//! SDO (CiA 301): the frames, the abort codes by name, and a client that is a non-blocking
//! state machine (docs/drives.md, "CiA 402", SDO).
//!
//! Every SDO frame is 8 bytes: `[cmd] [index lo] [index hi] [subindex] [d0 d1 d2 d3]`, on
//! `0x600 + node` (client → server) and `0x580 + node` (server → client). The command byte's
//! fields: the command specifier in bits 7-5, the toggle in bit 4, the count of unused bytes in
//! bits 3-2 (initiate) or 3-1 (segment), expedited `e` in bit 1, size indicated `s` in bit 0
//! (initiate) or the last segment `c` in bit 0 (segment).
//!
//! [`SdoClient`] has one request outstanding at a time (one per node, as CiA 301 allows). It
//! is fed the frames from its server and the time, and yields the frames to send, the
//! completion, an abort with the code's name, or a timeout naming `index:subindex`. It never
//! waits and never allocates: a transfer is at most [`SDO_MAX`] bytes.

use crate::can::{CanId, Frame};

use super::nmt::classic;

/// The base of the client → server identifiers.
pub const RX_BASE: u16 = 0x600;
/// The base of the server → client identifiers.
pub const TX_BASE: u16 = 0x580;
/// The largest transfer the client and the simulated server hold, bytes.
pub const SDO_MAX: usize = 32;

/// Client command specifiers (bits 7-5).
const CCS_DOWNLOAD_SEGMENT: u8 = 0;
const CCS_DOWNLOAD_INITIATE: u8 = 1;
const CCS_UPLOAD_INITIATE: u8 = 2;
const CCS_UPLOAD_SEGMENT: u8 = 3;
/// Server command specifiers (bits 7-5).
const SCS_UPLOAD_SEGMENT: u8 = 0;
const SCS_DOWNLOAD_SEGMENT: u8 = 1;
const SCS_UPLOAD_INITIATE: u8 = 2;
const SCS_DOWNLOAD_INITIATE: u8 = 3;
/// Abort, both ways.
const CS_ABORT: u8 = 4;
const TOGGLE: u8 = 0x10;

/// An object's address.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Address {
    pub index: u16,
    pub sub: u8,
}

impl std::fmt::Display for Address {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:#06X}:{:02X}", self.index, self.sub)
    }
}

/// An SDO frame on `base + node`.
fn sdo_frame(base: u16, node: u8, d: [u8; 8]) -> Option<Frame> {
    classic(base + u16::from(node & 0x7F), &d)
}

fn head(cmd: u8, a: Address, data: [u8; 4]) -> [u8; 8] {
    let i = a.index.to_le_bytes();
    [cmd, i[0], i[1], a.sub, data[0], data[1], data[2], data[3]]
}

fn word(d: &[u8]) -> [u8; 4] {
    let mut w = [0; 4];
    for (x, b) in w.iter_mut().zip(d) {
        *x = *b;
    }
    w
}

/// The expedited download (write) of 1-4 bytes: `0x20 | (4-n) << 2 | 0x03`.
pub fn expedited_download(node: u8, a: Address, data: &[u8]) -> Option<Frame> {
    let n = data.len();
    if !(1..=4).contains(&n) {
        return None;
    }
    let cmd = (CCS_DOWNLOAD_INITIATE << 5) | (((4 - n) as u8) << 2) | 0x03;
    sdo_frame(RX_BASE, node, head(cmd, a, word(data)))
}

/// The upload (read) request.
pub fn upload_request(node: u8, a: Address) -> Option<Frame> {
    sdo_frame(RX_BASE, node, head(CCS_UPLOAD_INITIATE << 5, a, [0; 4]))
}

/// An abort with `code`, from the client (`to_server`) or from the server.
pub fn abort_frame(node: u8, a: Address, code: u32, to_server: bool) -> Option<Frame> {
    let base = if to_server { RX_BASE } else { TX_BASE };
    sdo_frame(base, node, head(CS_ABORT << 5, a, code.to_le_bytes()))
}

/// The address in bytes 1-3 of an SDO payload.
pub fn address_of(d: &[u8; 8]) -> Address {
    Address {
        index: u16::from_le_bytes([d[1], d[2]]),
        sub: d[3],
    }
}

/// The SDO abort codes by name (CiA 301; names as CANopenNode writes them).
pub const ABORTS: [(u32, &str); 30] = [
    (0x0503_0000, "toggle bit not alternated"),
    (0x0504_0000, "SDO protocol timed out"),
    (0x0504_0001, "command specifier not valid or unknown"),
    (0x0504_0002, "invalid block size"),
    (0x0504_0003, "invalid sequence number"),
    (0x0504_0004, "CRC error"),
    (0x0504_0005, "out of memory"),
    (0x0601_0000, "unsupported access to an object"),
    (0x0601_0001, "attempt to read a write-only object"),
    (0x0601_0002, "attempt to write a read-only object"),
    (0x0602_0000, "object does not exist"),
    (0x0604_0041, "object cannot be mapped to the PDO"),
    (0x0604_0042, "PDO length exceeded"),
    (0x0604_0043, "general parameter incompatibility"),
    (
        0x0604_0047,
        "general internal incompatibility in the device",
    ),
    (0x0606_0000, "access failed due to a hardware error"),
    (
        0x0607_0010,
        "data type does not match, length does not match",
    ),
    (0x0607_0012, "data type does not match, length too high"),
    (0x0607_0013, "data type does not match, length too low"),
    (0x0609_0011, "sub-index does not exist"),
    (0x0609_0030, "value range of parameter exceeded"),
    (0x0609_0031, "value of parameter written too high"),
    (0x0609_0032, "value of parameter written too low"),
    (0x0609_0036, "maximum value is less than minimum value"),
    (0x060A_0023, "resource not available: SDO connection"),
    (0x0800_0000, "general error"),
    (0x0800_0020, "data cannot be transferred or stored"),
    (
        0x0800_0021,
        "data cannot be transferred or stored because of local control",
    ),
    (
        0x0800_0022,
        "data cannot be transferred or stored because of the present device state",
    ),
    (0x0800_0024, "no data available"),
];

/// The name of abort code `code` (`"unknown abort code"` for one the standard does not name).
pub fn abort_name(code: u32) -> &'static str {
    ABORTS
        .iter()
        .find(|a| a.0 == code)
        .map_or("unknown abort code", |a| a.1)
}

/// What a transfer ended with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoError {
    /// The server (or this client, on a protocol error) aborted it.
    Aborted { at: Address, code: u32 },
    /// No answer in time.
    TimedOut { at: Address },
}

impl std::fmt::Display for SdoError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            SdoError::Aborted { at, code } => {
                write!(f, "SDO {at} aborted: {} ({code:#010X})", abort_name(code))
            }
            SdoError::TimedOut { at } => write!(f, "SDO {at} timed out"),
        }
    }
}

/// The data of a finished transfer.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct SdoData {
    buf: [u8; SDO_MAX],
    len: usize,
}

impl SdoData {
    pub fn new(d: &[u8]) -> Option<SdoData> {
        let mut buf = [0; SDO_MAX];
        buf.get_mut(..d.len())?.copy_from_slice(d);
        Some(SdoData { buf, len: d.len() })
    }

    pub fn bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }

    /// The value as a little-endian unsigned integer (the first 4 bytes).
    pub fn u32(&self) -> u32 {
        u32::from_le_bytes(word(self.bytes()))
    }

    /// The value as a signed integer of its own length (1, 2 or 4 bytes).
    pub fn i32(&self) -> i32 {
        let w = word(self.bytes());
        match self.len {
            1 => i32::from(w[0] as i8),
            2 => i32::from(i16::from_le_bytes([w[0], w[1]])),
            _ => i32::from_le_bytes(w),
        }
    }
}

impl std::fmt::Debug for SdoData {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "SdoData({:02X?})", self.bytes())
    }
}

/// What feeding the client a frame or the time gave.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SdoEvent {
    /// Nothing for the caller (not this client's frame, or nothing due).
    None,
    /// Send this frame (the next segment or segment request); the transfer goes on.
    Send(Frame),
    /// The transfer finished: a write with no data, a read with what was read.
    Done { at: Address, data: SdoData },
    /// The transfer failed; `send` is the abort this client sends to its server, if any.
    Failed {
        error: SdoError,
        send: Option<Frame>,
    },
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Stage {
    Idle,
    /// Waiting for the answer to an expedited download.
    Expedited,
    /// Segmented download: waiting for the initiate answer (`toggle` None) or a segment's.
    Download {
        toggle: Option<bool>,
        sent: usize,
    },
    /// Upload: waiting for the initiate answer (`toggle` None) or a segment.
    Upload {
        toggle: Option<bool>,
        size: Option<usize>,
    },
}

/// The client of one node's SDO server.
#[derive(Clone, Copy, Debug)]
pub struct SdoClient {
    node: u8,
    timeout_ns: u64,
    stage: Stage,
    at: Address,
    /// The data to write, or what has been read.
    data: [u8; SDO_MAX],
    len: usize,
    /// When the last frame of the transfer went out.
    sent_ns: u64,
}

/// Why a request could not be started.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StartError {
    /// A transfer is outstanding.
    Busy,
    /// No data, or more than [`SDO_MAX`] bytes.
    Length,
}

impl SdoClient {
    pub fn new(node: u8, timeout_ns: u64) -> SdoClient {
        SdoClient {
            node: node & 0x7F,
            timeout_ns,
            stage: Stage::Idle,
            at: Address { index: 0, sub: 0 },
            data: [0; SDO_MAX],
            len: 0,
            sent_ns: 0,
        }
    }

    pub fn busy(&self) -> bool {
        self.stage != Stage::Idle
    }

    /// The identifier its server answers on.
    pub fn response_id(&self) -> CanId {
        CanId::Standard(TX_BASE + u16::from(self.node))
    }

    /// The identifier it sends on.
    pub fn request_id(&self) -> CanId {
        CanId::Standard(RX_BASE + u16::from(self.node))
    }

    /// Starts writing `data` to `at`: expedited up to 4 bytes, segmented above.
    pub fn download(&mut self, at: Address, data: &[u8], now_ns: u64) -> Result<Frame, StartError> {
        if self.busy() {
            return Err(StartError::Busy);
        }
        if data.is_empty() || data.len() > SDO_MAX {
            return Err(StartError::Length);
        }
        let f = if data.len() <= 4 {
            self.stage = Stage::Expedited;
            expedited_download(self.node, at, data)
        } else {
            self.stage = Stage::Download {
                toggle: None,
                sent: 0,
            };
            // Segmented, size indicated: 0x21 with the size in bytes 4-7.
            let size = (data.len() as u32).to_le_bytes();
            sdo_frame(
                RX_BASE,
                self.node,
                head((CCS_DOWNLOAD_INITIATE << 5) | 0x01, at, size),
            )
        };
        self.data[..data.len()].copy_from_slice(data);
        self.len = data.len();
        self.start(at, f, now_ns)
    }

    /// Starts reading `at`.
    pub fn upload(&mut self, at: Address, now_ns: u64) -> Result<Frame, StartError> {
        if self.busy() {
            return Err(StartError::Busy);
        }
        self.stage = Stage::Upload {
            toggle: None,
            size: None,
        };
        self.len = 0;
        self.start(at, upload_request(self.node, at), now_ns)
    }

    fn start(&mut self, at: Address, f: Option<Frame>, now_ns: u64) -> Result<Frame, StartError> {
        self.at = at;
        self.sent_ns = now_ns;
        f.ok_or_else(|| {
            self.stage = Stage::Idle;
            StartError::Length
        })
    }

    /// The time: a transfer unanswered for longer than the timeout fails (and the client
    /// aborts it at its server with 0x05040000).
    pub fn poll(&mut self, now_ns: u64) -> SdoEvent {
        if self.busy() && now_ns.saturating_sub(self.sent_ns) > self.timeout_ns {
            return self.fail(SdoError::TimedOut { at: self.at }, Some(0x0504_0000));
        }
        SdoEvent::None
    }

    /// Drops the outstanding transfer without a word to the server (the node was reset).
    pub fn cancel(&mut self) {
        self.stage = Stage::Idle;
    }

    fn fail(&mut self, error: SdoError, abort: Option<u32>) -> SdoEvent {
        self.stage = Stage::Idle;
        let send = abort.and_then(|code| abort_frame(self.node, self.at, code, true));
        SdoEvent::Failed { error, send }
    }

    fn done(&mut self) -> SdoEvent {
        self.stage = Stage::Idle;
        match SdoData::new(&self.data[..self.len]) {
            Some(data) => SdoEvent::Done { at: self.at, data },
            None => self.fail(
                SdoError::Aborted {
                    at: self.at,
                    code: 0x0504_0005,
                },
                None,
            ),
        }
    }

    fn send(&mut self, d: [u8; 8], now_ns: u64) -> SdoEvent {
        self.sent_ns = now_ns;
        match sdo_frame(RX_BASE, self.node, d) {
            Some(f) => SdoEvent::Send(f),
            None => self.fail(SdoError::TimedOut { at: self.at }, None),
        }
    }

    /// A protocol error of the server: the client aborts with `code`.
    fn protocol(&mut self, code: u32) -> SdoEvent {
        self.fail(SdoError::Aborted { at: self.at, code }, Some(code))
    }

    /// A frame from the bus, at `now_ns`.
    pub fn on_frame(&mut self, f: &Frame, now_ns: u64) -> SdoEvent {
        if f.id() != self.response_id() || f.is_remote() || !self.busy() {
            return SdoEvent::None;
        }
        let Ok(d) = <[u8; 8]>::try_from(f.data()) else {
            return SdoEvent::None;
        };
        let scs = d[0] >> 5;
        if scs == CS_ABORT {
            let code = u32::from_le_bytes([d[4], d[5], d[6], d[7]]);
            return self.fail(SdoError::Aborted { at: self.at, code }, None);
        }
        match self.stage {
            Stage::Idle => SdoEvent::None,
            Stage::Expedited => {
                if scs == SCS_DOWNLOAD_INITIATE && address_of(&d) == self.at {
                    self.len = 0;
                    self.done()
                } else {
                    self.protocol(0x0504_0001)
                }
            }
            Stage::Download { toggle, sent } => self.download_answer(&d, scs, toggle, sent, now_ns),
            Stage::Upload { toggle, size } => self.upload_answer(&d, scs, toggle, size, now_ns),
        }
    }

    fn download_answer(
        &mut self,
        d: &[u8; 8],
        scs: u8,
        toggle: Option<bool>,
        sent: usize,
        now_ns: u64,
    ) -> SdoEvent {
        match toggle {
            None if scs == SCS_DOWNLOAD_INITIATE && address_of(d) == self.at => {}
            Some(t) if scs == SCS_DOWNLOAD_SEGMENT => {
                if (d[0] & TOGGLE != 0) != t {
                    return self.protocol(0x0503_0000);
                }
                if sent >= self.len {
                    self.len = 0;
                    return self.done();
                }
            }
            _ => return self.protocol(0x0504_0001),
        }
        // The next segment: up to 7 bytes, toggle alternating from 0, `c` on the last.
        let t = toggle.is_some_and(|t| !t);
        let n = (self.len - sent).min(7);
        let last = sent + n >= self.len;
        let mut seg = [0u8; 8];
        seg[0] = (CCS_DOWNLOAD_SEGMENT << 5)
            | if t { TOGGLE } else { 0 }
            | (((7 - n) as u8) << 1)
            | u8::from(last);
        seg[1..1 + n].copy_from_slice(&self.data[sent..sent + n]);
        self.stage = Stage::Download {
            toggle: Some(t),
            sent: sent + n,
        };
        self.send(seg, now_ns)
    }

    fn upload_answer(
        &mut self,
        d: &[u8; 8],
        scs: u8,
        toggle: Option<bool>,
        size: Option<usize>,
        now_ns: u64,
    ) -> SdoEvent {
        let (t, size) = match toggle {
            None => {
                if scs != SCS_UPLOAD_INITIATE || address_of(d) != self.at {
                    return self.protocol(0x0504_0001);
                }
                let (e, s) = (d[0] & 0x02 != 0, d[0] & 0x01 != 0);
                if e {
                    // Expedited: n unused bytes when size is indicated, else all 4 used.
                    let n = if s {
                        4 - usize::from((d[0] >> 2) & 0x03)
                    } else {
                        4
                    };
                    self.data[..n].copy_from_slice(&d[4..4 + n]);
                    self.len = n;
                    return self.done();
                }
                let size = s.then(|| u32::from_le_bytes([d[4], d[5], d[6], d[7]]) as usize);
                if size.is_some_and(|n| n > SDO_MAX) {
                    return self.protocol(0x0504_0005);
                }
                (false, size)
            }
            Some(t) => {
                if scs != SCS_UPLOAD_SEGMENT {
                    return self.protocol(0x0504_0001);
                }
                if (d[0] & TOGGLE != 0) != t {
                    return self.protocol(0x0503_0000);
                }
                let n = 7 - usize::from((d[0] >> 1) & 0x07);
                let Some(slot) = self.data.get_mut(self.len..self.len + n) else {
                    return self.protocol(0x0504_0005);
                };
                slot.copy_from_slice(&d[1..1 + n]);
                self.len += n;
                if d[0] & 0x01 != 0 {
                    if size.is_some_and(|s| s != self.len) {
                        return self.protocol(0x0607_0010);
                    }
                    return self.done();
                }
                (!t, size)
            }
        };
        self.stage = Stage::Upload {
            toggle: Some(t),
            size,
        };
        let cmd = (CCS_UPLOAD_SEGMENT << 5) | if t { TOGGLE } else { 0 };
        self.send([cmd, 0, 0, 0, 0, 0, 0, 0], now_ns)
    }
}

/// The server side's frames, for the simulated drive.
pub mod server;
