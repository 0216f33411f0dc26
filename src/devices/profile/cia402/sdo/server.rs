//! The server side's SDO frames and the parsing of a client's request, for the simulated
//! drive.

use super::*;

/// The download (write) answer, `0x60`.
pub fn download_ok(node: u8, a: Address) -> Option<Frame> {
    sdo_frame(TX_BASE, node, head(SCS_DOWNLOAD_INITIATE << 5, a, [0; 4]))
}

/// The expedited upload answer of 1-4 bytes: `0x43 | (4-n) << 2`.
pub fn upload_expedited(node: u8, a: Address, data: &[u8]) -> Option<Frame> {
    let n = data.len();
    if !(1..=4).contains(&n) {
        return None;
    }
    let cmd = (SCS_UPLOAD_INITIATE << 5) | (((4 - n) as u8) << 2) | 0x03;
    sdo_frame(TX_BASE, node, head(cmd, a, word(data)))
}

/// The segmented upload's initiate answer, `0x41`, with the size.
pub fn upload_segmented(node: u8, a: Address, size: usize) -> Option<Frame> {
    let cmd = (SCS_UPLOAD_INITIATE << 5) | 0x01;
    sdo_frame(TX_BASE, node, head(cmd, a, (size as u32).to_le_bytes()))
}

/// An upload segment of up to 7 bytes.
pub fn upload_segment(node: u8, toggle: bool, data: &[u8], last: bool) -> Option<Frame> {
    let n = data.len().min(7);
    let mut d = [0u8; 8];
    d[0] = (SCS_UPLOAD_SEGMENT << 5)
        | if toggle { TOGGLE } else { 0 }
        | (((7 - n) as u8) << 1)
        | u8::from(last);
    d[1..1 + n].copy_from_slice(&data[..n]);
    sdo_frame(TX_BASE, node, d)
}

/// A download segment's answer, `0x20 | toggle`.
pub fn download_segment_ok(node: u8, toggle: bool) -> Option<Frame> {
    let cmd = (SCS_DOWNLOAD_SEGMENT << 5) | if toggle { TOGGLE } else { 0 };
    sdo_frame(TX_BASE, node, [cmd, 0, 0, 0, 0, 0, 0, 0])
}

/// A client request, parsed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Request {
    /// An expedited write of `len` bytes (4 when the size is not indicated).
    Expedited {
        at: Address,
        data: [u8; 4],
        len: usize,
    },
    /// A segmented write's start, with its size when indicated.
    DownloadInitiate {
        at: Address,
        size: Option<usize>,
    },
    DownloadSegment {
        toggle: bool,
        data: [u8; 7],
        len: usize,
        last: bool,
    },
    Upload {
        at: Address,
    },
    UploadSegment {
        toggle: bool,
    },
    Abort {
        at: Address,
        code: u32,
    },
    /// A command specifier this server does not serve (block transfers).
    Unknown {
        at: Address,
    },
}

pub fn parse(d: &[u8; 8]) -> Request {
    let at = address_of(d);
    let toggle = d[0] & TOGGLE != 0;
    match d[0] >> 5 {
        CCS_DOWNLOAD_INITIATE => {
            let (e, s) = (d[0] & 0x02 != 0, d[0] & 0x01 != 0);
            if e {
                let len = if s {
                    4 - usize::from((d[0] >> 2) & 0x03)
                } else {
                    4
                };
                Request::Expedited {
                    at,
                    data: word(&d[4..8]),
                    len,
                }
            } else {
                let size = s.then(|| u32::from_le_bytes([d[4], d[5], d[6], d[7]]) as usize);
                Request::DownloadInitiate { at, size }
            }
        }
        CCS_DOWNLOAD_SEGMENT => {
            let len = 7 - usize::from((d[0] >> 1) & 0x07);
            let mut data = [0; 7];
            data.copy_from_slice(&d[1..8]);
            Request::DownloadSegment {
                toggle,
                data,
                len,
                last: d[0] & 0x01 != 0,
            }
        }
        CCS_UPLOAD_INITIATE => Request::Upload { at },
        CCS_UPLOAD_SEGMENT => Request::UploadSegment { toggle },
        CS_ABORT => Request::Abort {
            at,
            code: u32::from_le_bytes([d[4], d[5], d[6], d[7]]),
        },
        _ => Request::Unknown { at },
    }
}
