//! The gateway's counters: frames per bus with their wire time (the bus load), faults, stale
//! streams, tracking error, and the handing time of each stop. All of it is computed from the
//! inputs and their `now_ns`, so resim reproduces it exactly. (Wall-clock figures, the loop's
//! lateness and the tick's compute time, are measured by the driver.)

use crate::can::Frame;
use crate::joints::MAX_JOINTS;

/// The counters of one bus.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BusCounters {
    /// Frames received.
    pub rx: u64,
    /// Frames handed to the bus and not refused.
    pub tx: u64,
    /// Error frames received.
    pub errors: u64,
    /// Frames the bus refused (a full TX queue, a link down).
    pub tx_full: u64,
    /// Wire time of the frames received and sent, worst-case bit stuffing, µs (the bus load
    /// is its rate).
    pub wire_us: f64,
    /// Nominal and data bit rates, bit/s.
    nominal_bps: u32,
    data_bps: u32,
}

impl BusCounters {
    /// Counters for a bus with these bit rates.
    pub fn new(nominal_bps: u32, data_bps: u32) -> Self {
        BusCounters {
            nominal_bps,
            data_bps,
            ..BusCounters::default()
        }
    }

    /// The worst-case wire time of `f` on this bus, µs.
    fn wire_time_us(&self, f: &Frame) -> f64 {
        crate::can::load::frame_time_us(
            f.id().is_extended(),
            f.is_fd(),
            f.brs(),
            f.len(),
            self.nominal_bps,
            self.data_bps,
        )
    }
}

/// Counters and timings of a run.
#[derive(Debug, Clone)]
pub struct Metrics {
    /// Per bus, in the config's order.
    pub buses: Vec<BusCounters>,
    /// Frames the gateway refused to send because their ID is not allowlisted (always 0).
    pub tx_not_allowed: u64,
    /// E2E and plausibility faults reported by the device layer.
    pub device_faults: u64,
    /// Times a stream went stale (older than its freshness bound), seen at the ticks.
    pub stale_events: u64,
    /// Per joint, the sum of squared tracking errors while following the trajectory, rad².
    pub tracking_sq_sum: [f64; MAX_JOINTS],
    /// Per joint, the largest tracking error while following the trajectory, rad.
    pub tracking_max: [f64; MAX_JOINTS],
    /// Per joint, the largest |external torque| the momentum observer estimated while the
    /// supervisor was running (the residual the collision threshold is set against), N·m.
    pub residual_max_nm: [f64; MAX_JOINTS],
    /// Ticks spent following the trajectory (0: the drives were never enabled for motion).
    pub tracking_n: u64,
    /// Handing time of each stop: from the violating frame's receive time to the first stop
    /// frame handed out, ns (the index matches the supervisor's stop log).
    pub stop_latency_ns: Vec<u64>,
    /// Control ticks handled.
    pub ticks: u64,
}

impl Metrics {
    /// Zeroed counters for buses with these (nominal, data) bit rates.
    pub fn new(bitrates: impl Iterator<Item = (u32, u32)>) -> Self {
        Metrics {
            buses: bitrates.map(|(n, d)| BusCounters::new(n, d)).collect(),
            tx_not_allowed: 0,
            device_faults: 0,
            stale_events: 0,
            tracking_sq_sum: [0.0; MAX_JOINTS],
            tracking_max: [0.0; MAX_JOINTS],
            residual_max_nm: [0.0; MAX_JOINTS],
            tracking_n: 0,
            stop_latency_ns: Vec::with_capacity(64),
            ticks: 0,
        }
    }

    /// A frame received on `bus`.
    pub(crate) fn received(&mut self, bus: usize, f: &Frame) {
        if let Some(b) = self.buses.get_mut(bus) {
            b.rx += 1;
            b.wire_us += b.wire_time_us(f);
        }
    }

    /// An error frame received on `bus`.
    pub(crate) fn error_frame(&mut self, bus: usize) {
        if let Some(b) = self.buses.get_mut(bus) {
            b.errors += 1;
        }
    }

    /// A frame handed out for `bus` (counted as sent until the bus refuses it).
    pub(crate) fn handed_out(&mut self, bus: usize, f: &Frame) {
        if let Some(b) = self.buses.get_mut(bus) {
            b.tx += 1;
            b.wire_us += b.wire_time_us(f);
        }
    }

    /// A frame handed out for `bus` that the bus refused: it is not sent after all.
    pub(crate) fn refused(&mut self, bus: usize, f: &Frame) {
        if let Some(b) = self.buses.get_mut(bus) {
            b.tx = b.tx.saturating_sub(1);
            b.wire_us = (b.wire_us - b.wire_time_us(f)).max(0.0);
            b.tx_full += 1;
        }
    }

    /// One tick of following the trajectory, with the reference and fused positions.
    pub(crate) fn track(&mut self, q_ref: &[f64], q: &[f64]) {
        for (j, (r, q)) in q_ref.iter().zip(q).enumerate() {
            let e = (r - q).abs();
            self.tracking_sq_sum[j] += e * e;
            self.tracking_max[j] = self.tracking_max[j].max(e);
        }
        self.tracking_n += 1;
    }

    /// Per joint, the RMS tracking error while following the trajectory, rad.
    pub fn tracking_rms(&self, j: usize) -> f64 {
        if self.tracking_n == 0 {
            return 0.0;
        }
        (self.tracking_sq_sum.get(j).copied().unwrap_or(0.0) / self.tracking_n as f64).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::CanId;

    #[test]
    fn a_refused_frame_is_not_counted_as_sent_nor_on_the_wire() {
        let mut m = Metrics::new([(500_000, 500_000)].into_iter());
        let f = Frame::new(CanId::Standard(0x101), &[0; 8]).expect("frame");
        m.handed_out(0, &f);
        let one = m.buses[0].wire_us;
        assert!(
            one > 200.0 && one < 300.0,
            "{one} µs for 8 bytes at 500 kbit/s"
        );
        m.handed_out(0, &f);
        m.refused(0, &f);
        assert_eq!((m.buses[0].tx, m.buses[0].tx_full), (1, 1));
        assert!((m.buses[0].wire_us - one).abs() < 1e-9);
        // An unknown bus is ignored, not a panic.
        m.handed_out(7, &f);
        m.refused(7, &f);
    }

    #[test]
    fn tracking_rms_and_max() {
        let mut m = Metrics::new(std::iter::empty());
        m.track(&[1.0, 0.0], &[0.0, 0.0]);
        m.track(&[0.0, 0.0], &[0.0, 0.5]);
        assert!((m.tracking_rms(0) - (0.5f64).sqrt()).abs() < 1e-12);
        assert_eq!(m.tracking_max[1], 0.5);
        assert_eq!(m.tracking_rms(9), 0.0);
    }
}
