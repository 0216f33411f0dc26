//! The simulated drive's SDO server: expedited and segmented transfers both ways, and the
//! aborts a drive gives (unknown object or sub-index, read-only, wrong length, the present
//! device state, objects that cannot be mapped).

use crate::can::Frame;

use super::super::nmt::NodeState;
use super::super::od::{self, Object, PowerState};
use super::super::sdo::{self, Address, SDO_MAX, server, server::Request};
use super::{Sim, Transfer};

impl Sim {
    pub(super) fn sdo_reply(&mut self, d: &[u8; 8], out: &mut dyn FnMut(Frame)) {
        let req = server::parse(d);
        let at = sdo::address_of(d);
        if let (
            Some((a, code)),
            Request::Expedited { .. } | Request::Upload { .. } | Request::DownloadInitiate { .. },
        ) = (self.abort_next, req)
            && a == at
        {
            self.abort_next = None;
            return self.abort(at, code, out);
        }
        let f = match req {
            Request::Expedited { at, data, len } => match self.write(at, &data[..len]) {
                Ok(()) => server::download_ok(self.node, at),
                Err(code) => return self.abort(at, code, out),
            },
            Request::Upload { at } => match self.entry(at).copied() {
                None => return self.abort(at, self.missing(at), out),
                Some(e) if e.len <= 4 && e.len > 0 => {
                    server::upload_expedited(self.node, at, &e.data[..e.len])
                }
                Some(e) => {
                    self.transfer = Transfer::Upload {
                        at,
                        sent: 0,
                        toggle: false,
                    };
                    server::upload_segmented(self.node, at, e.len)
                }
            },
            Request::UploadSegment { toggle } => {
                let Transfer::Upload {
                    at,
                    sent,
                    toggle: t,
                } = self.transfer
                else {
                    return self.abort(at, 0x0504_0001, out);
                };
                if toggle != t {
                    self.transfer = Transfer::None;
                    return self.abort(at, 0x0503_0000, out);
                }
                let e = self.entry(at).copied();
                let len = e.map_or(0, |e| e.len);
                let n = (len - sent.min(len)).min(7);
                let last = sent + n >= len;
                self.transfer = if last {
                    Transfer::None
                } else {
                    Transfer::Upload {
                        at,
                        sent: sent + n,
                        toggle: !t,
                    }
                };
                let data = e.map_or([0; SDO_MAX], |e| e.data);
                server::upload_segment(self.node, t, &data[sent..sent + n], last)
            }
            Request::DownloadInitiate { at, size } => match self.entry(at) {
                None => return self.abort(at, self.missing(at), out),
                Some(e) if !e.writable => return self.abort(at, 0x0601_0002, out),
                Some(_) if size.is_some_and(|s| s > SDO_MAX) => {
                    return self.abort(at, 0x0607_0012, out);
                }
                Some(_) => {
                    self.transfer = Transfer::Download {
                        at,
                        got: 0,
                        toggle: false,
                        buf: [0; SDO_MAX],
                    };
                    server::download_ok(self.node, at)
                }
            },
            Request::DownloadSegment {
                toggle,
                data,
                len,
                last,
            } => {
                let Transfer::Download {
                    at,
                    got,
                    toggle: t,
                    mut buf,
                } = self.transfer
                else {
                    return self.abort(at, 0x0504_0001, out);
                };
                if toggle != t {
                    self.transfer = Transfer::None;
                    return self.abort(at, 0x0503_0000, out);
                }
                let Some(slot) = buf.get_mut(got..got + len) else {
                    self.transfer = Transfer::None;
                    return self.abort(at, 0x0607_0012, out);
                };
                slot.copy_from_slice(&data[..len]);
                if last {
                    self.transfer = Transfer::None;
                    if let Err(code) = self.write(at, &buf[..got + len]) {
                        return self.abort(at, code, out);
                    }
                } else {
                    self.transfer = Transfer::Download {
                        at,
                        got: got + len,
                        toggle: !t,
                        buf,
                    };
                }
                server::download_segment_ok(self.node, t)
            }
            Request::Abort { .. } => {
                self.transfer = Transfer::None;
                None
            }
            Request::Unknown { at } => return self.abort(at, 0x0504_0001, out),
        };
        if let Some(f) = f {
            out(f);
        }
    }

    fn abort(&mut self, at: Address, code: u32, out: &mut dyn FnMut(Frame)) {
        if let Some(f) = sdo::abort_frame(self.node, at, code, false) {
            out(f);
        }
    }

    /// "Object does not exist" or "sub-index does not exist".
    fn missing(&self, at: Address) -> u32 {
        if self.od.iter().any(|e| e.at.index == at.index) {
            0x0609_0011
        } else {
            0x0602_0000
        }
    }

    /// An SDO write, with the checks a drive makes.
    fn write(&mut self, at: Address, data: &[u8]) -> Result<(), u32> {
        let missing = self.missing(at);
        let e = self.entry(at).copied().ok_or(missing)?;
        if !e.writable {
            return Err(0x0601_0002);
        }
        if !e.variable && data.len() != e.len {
            return Err(0x0607_0010);
        }
        let v = {
            let mut w = [0u8; 4];
            for (x, b) in w.iter_mut().zip(data) {
                *x = *b;
            }
            u32::from_le_bytes(w)
        };
        self.check_write(at, v)?;
        if let Some(e) = self.od.iter_mut().find(|e| e.at == at) {
            e.data = [0; SDO_MAX];
            e.data[..data.len()].copy_from_slice(data);
            e.len = data.len();
        }
        if at.index == od::MODES_OF_OPERATION {
            // The drive switches at once (a real one may take milliseconds: the gateway reads
            // 0x6061 until it shows).
            self.set(od::MODES_DISPLAY, 0, v & 0xFF);
        }
        if at.index == 0x6040 {
            self.controlword(v as u16);
        }
        Ok(())
    }

    fn check_write(&self, at: Address, v: u32) -> Result<(), u32> {
        let state = 0x0800_0022;
        match at.index {
            od::MODES_OF_OPERATION => {
                if self.state == PowerState::OperationEnabled {
                    return Err(state);
                }
                if !matches!(v as u8 as i8, 8..=10) {
                    return Err(0x0609_0030);
                }
            }
            0x1600 | 0x1A00 => {
                let comm = if at.index == 0x1600 { 0x1400 } else { 0x1800 };
                if self.value(comm, 1) & od::PDO_INVALID == 0 || self.nmt == NodeState::Operational
                {
                    return Err(state);
                }
                if at.sub == 0 {
                    let (map, _) = {
                        let mut m = [None; 8];
                        for (k, s) in m.iter_mut().enumerate().take((v as usize).min(8)) {
                            *s = Object::of_entry(self.value(at.index, k as u8 + 1));
                        }
                        (m, 0)
                    };
                    if v > 8 {
                        return Err(0x0609_0031);
                    }
                    if map.iter().take(v as usize).any(Option::is_none) {
                        return Err(0x0604_0041);
                    }
                    let bytes: usize = map.iter().flatten().map(Object::bytes).sum();
                    if bytes > od::PDO_MAX_BYTES {
                        return Err(0x0604_0042);
                    }
                } else {
                    if self.value(at.index, 0) != 0 {
                        return Err(state);
                    }
                    if Object::of_entry(v).is_none() {
                        return Err(0x0604_0041);
                    }
                }
            }
            _ => {}
        }
        Ok(())
    }
}
