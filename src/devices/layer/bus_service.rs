//! What profile drives need once per bus rather than once per drive ([`BusService`]: CANopen's
//! SYNC and the gateway's CANopen heartbeat), sent by the device layer, which knows the buses.

use crate::can::Frame;
use crate::devices::profile::BusService;
use crate::devices::profile::cia402::nmt::{self, NodeState};
use crate::safety::MAX_BUSES;

use super::DeviceLayer;
use crate::devices::resolve::DriveTx;

/// The frames of one end of cycle, each with its bus.
#[derive(Clone, Copy, Debug, Default)]
pub struct BusFrames {
    pub frames: [Option<(usize, Frame)>; 2 * MAX_BUSES],
}

impl BusFrames {
    fn push(&mut self, bus: usize, f: Option<Frame>) {
        if let (Some(f), Some(slot)) = (f, self.frames.iter_mut().find(|s| s.is_none())) {
            *slot = Some((bus, f));
        }
    }

    pub fn iter(&self) -> impl Iterator<Item = &(usize, Frame)> {
        self.frames.iter().flatten()
    }
}

impl DeviceLayer {
    /// The end of a control cycle at `now_ns`, after its commands: every profile drive is
    /// told the time, and each bus with a drive that asks for it gets one SYNC and, when due,
    /// the gateway's heartbeat (Operational: the gateway is up and feeding the drives). No
    /// allocation.
    pub fn bus_cycle(&mut self, now_ns: u64) -> BusFrames {
        let mut out = BusFrames::default();
        let mut want: [Option<BusService>; MAX_BUSES] = [None; MAX_BUSES];
        for d in self.spec.drives.iter_mut() {
            if let DriveTx::Profile(p) = d {
                p.codec.clock(now_ns);
                if let (Some(s), Some(slot)) = (p.codec.bus_service(), want.get_mut(p.bus)) {
                    // The shortest heartbeat period any drive on the bus needs.
                    *slot = Some(match *slot {
                        Some(w) if w.heartbeat_period_ns <= s.heartbeat_period_ns => w,
                        _ => s,
                    });
                }
            }
        }
        for (bus, s) in want.iter().enumerate() {
            let Some(s) = s else { continue };
            if s.sync {
                out.push(bus, nmt::sync_frame());
            }
            let last = &mut self.bus_heartbeat_ns[bus];
            if last.is_none_or(|t| now_ns.saturating_sub(t) >= s.heartbeat_period_ns) {
                *last = Some(now_ns);
                out.push(
                    bus,
                    nmt::heartbeat_frame(s.heartbeat_node, NodeState::Operational),
                );
            }
        }
        out
    }
}
