//! Per-message traffic statistics, the core of `cangate stats` and `cangate monitor`.
//!
//! Frames go in one at a time ([`Traffic::push`], pure: the time is the frame's own receive
//! timestamp, and "now" is passed in by the caller), and each (bus, ID) keeps:
//!
//! - its count, first and last time, and the periods between consecutive frames;
//! - the period's p50 and p99 (nearest rank over the periods kept), the **jitter**, defined
//!   here as p99 − p50 of the period, and the **gaps**, periods longer than twice the median;
//! - its last payload, which bytes changed in the last frame, and how often the DLC changed;
//! - the time it took on the wire: a classic frame's exact length with its stuff bits
//!   ([`classic_stuffed_bits`]: the bits of the frame as sent, CRC-15 included, stuffed after
//!   five equal bits as ISO 11898-1 does), an FD frame's worst case from [`super::load`], whose
//!   stuffing depends on the CRC-17/21 and the stuff count (not computed here).
//!
//! A bus's measured load is its frames' wire time over the time span observed; error frames
//! are counted apart (their length on the wire is not known from the error frame).
//!
//! A frame older than the last one of its (bus, ID) (a file not in time order) is counted in
//! [`IdTraffic::out_of_order`] and gives no period.

use std::collections::BTreeMap;

use super::bus::BusEvent;
use super::error::BusError;
use super::frame::{CanId, Frame, FrameKind};
use super::load;

/// How the wire time of frames is computed, and how many periods each ID keeps.
#[derive(Clone, Copy, Debug)]
pub struct TrafficOptions {
    /// The nominal bit rate (bit/s).
    pub bitrate: u32,
    /// The data-phase bit rate of FD frames with BRS (bit/s).
    pub data_bitrate: u32,
    /// Keep only the last this many periods per ID (a live monitor); `None` keeps all (exact
    /// quantiles over a whole file).
    pub period_window: Option<usize>,
}

impl Default for TrafficOptions {
    fn default() -> Self {
        TrafficOptions {
            bitrate: 1_000_000,
            data_bitrate: 1_000_000,
            period_window: None,
        }
    }
}

/// What one (bus, ID) has seen.
#[derive(Clone, Debug)]
pub struct IdTraffic {
    pub id: CanId,
    pub count: u64,
    pub first_ns: u64,
    pub last_ns: u64,
    /// The kind of the last frame (data, remote, FD).
    pub kind: FrameKind,
    /// The last payload (its length is `len`).
    pub data: [u8; 64],
    pub len: usize,
    /// Bit `i` set: byte `i` differs from the frame before (or the length changed).
    pub changed: u64,
    /// How often the DLC differed from the frame before.
    pub dlc_changes: u64,
    /// Frames older than the one before them.
    pub out_of_order: u64,
    /// Bits on the wire (stuffed length for classic frames, worst case for FD).
    pub wire_bits: u64,
    /// Time on the wire, in ns.
    pub wire_ns: f64,
    periods_ns: Vec<u64>,
    /// Next slot to overwrite once the window is full.
    ring_at: usize,
}

/// Summary figures of one (bus, ID), in µs.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PeriodStats {
    /// Periods the figures are over.
    pub n: usize,
    pub min_us: f64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    /// p99 − p50 of the period.
    pub jitter_us: f64,
    /// Periods over twice the median.
    pub gaps: usize,
}

impl IdTraffic {
    fn new(frame: &Frame) -> Self {
        IdTraffic {
            id: frame.id(),
            count: 0,
            first_ns: frame.t_rx_ns(),
            last_ns: frame.t_rx_ns(),
            kind: frame.kind(),
            data: [0; 64],
            len: frame.len(),
            changed: 0,
            dlc_changes: 0,
            out_of_order: 0,
            wire_bits: 0,
            wire_ns: 0.0,
            periods_ns: Vec::new(),
            ring_at: 0,
        }
    }

    fn push(&mut self, frame: &Frame, opts: &TrafficOptions) {
        let t = frame.t_rx_ns();
        if self.count > 0 {
            if t < self.last_ns {
                self.out_of_order += 1;
            } else {
                self.push_period(t - self.last_ns, opts.period_window);
                self.last_ns = t;
            }
            if frame.dlc() != super::frame::len_to_dlc(self.len) {
                self.dlc_changes += 1;
            }
        }
        let data = frame.data();
        let mut changed = 0u64;
        for (i, b) in data.iter().enumerate() {
            if self.count == 0 || i >= self.len || self.data[i] != *b {
                changed |= 1 << i;
            }
        }
        self.changed = changed;
        self.data[..data.len()].copy_from_slice(data);
        self.len = frame.len();
        self.kind = frame.kind();
        self.count += 1;
        let (bits, ns) = wire_time(frame, opts);
        self.wire_bits += u64::from(bits);
        self.wire_ns += ns;
    }

    fn push_period(&mut self, p: u64, window: Option<usize>) {
        match window {
            Some(w) if w > 0 && self.periods_ns.len() >= w => {
                self.periods_ns[self.ring_at % w] = p;
                self.ring_at = (self.ring_at + 1) % w;
            }
            _ => self.periods_ns.push(p),
        }
    }

    /// The payload of the last frame.
    pub fn last_data(&self) -> &[u8] {
        match self.kind {
            FrameKind::Remote => &[],
            _ => &self.data[..self.len],
        }
    }

    /// The periods kept, in ns (in arrival order until a window wraps).
    pub fn periods_ns(&self) -> &[u64] {
        &self.periods_ns
    }

    /// p50, p99, jitter and gaps of the periods kept; `None` before the second frame.
    pub fn period_stats(&self) -> Option<PeriodStats> {
        if self.periods_ns.is_empty() {
            return None;
        }
        let mut sorted = self.periods_ns.clone();
        sorted.sort_unstable();
        let us = |ns: u64| ns as f64 / 1e3;
        let p50 = quantile(&sorted, 0.50);
        let p99 = quantile(&sorted, 0.99);
        let gaps = sorted.iter().filter(|&&p| p > 2 * p50).count();
        Some(PeriodStats {
            n: sorted.len(),
            min_us: us(sorted[0]),
            p50_us: us(p50),
            p99_us: us(p99),
            max_us: us(sorted[sorted.len() - 1]),
            jitter_us: us(p99) - us(p50),
            gaps,
        })
    }

    /// Frames per second between the first and the last frame (0 before the second).
    pub fn rate_hz(&self) -> f64 {
        let span = self.last_ns.saturating_sub(self.first_ns);
        if self.count < 2 || span == 0 {
            return 0.0;
        }
        (self.count - 1) as f64 * 1e9 / span as f64
    }

    /// Time since the last frame at `now_ns`, in s.
    pub fn age_s(&self, now_ns: u64) -> f64 {
        now_ns.saturating_sub(self.last_ns) as f64 / 1e9
    }

    /// Whether the last frame is older than `factor` times the median period at `now_ns`
    /// (never before the second frame).
    pub fn is_stale(&self, now_ns: u64, factor: f64) -> bool {
        match self.period_stats() {
            Some(p) if p.p50_us > 0.0 => self.age_s(now_ns) * 1e6 > factor * p.p50_us,
            _ => false,
        }
    }
}

/// What one bus has seen.
#[derive(Clone, Debug, Default)]
pub struct BusTraffic {
    pub name: String,
    /// Per ID, in ID order (standard IDs before extended ones).
    pub ids: BTreeMap<CanId, IdTraffic>,
    pub frames: u64,
    pub error_frames: u64,
    /// The last error frame that carried the TX/RX error counters.
    pub last_counters: Option<(u8, u8)>,
    /// The last error frame.
    pub last_error: Option<BusError>,
    /// Time span of the events seen (first and last timestamp), in ns.
    pub first_ns: Option<u64>,
    pub last_ns: u64,
    pub wire_ns: f64,
}

impl BusTraffic {
    fn touch(&mut self, t: u64) {
        self.first_ns = Some(self.first_ns.map_or(t, |f| f.min(t)));
        self.last_ns = self.last_ns.max(t);
    }

    /// The span from the first event to `end_ns`, in ns.
    pub fn span_ns(&self, end_ns: u64) -> u64 {
        self.first_ns.map_or(0, |f| end_ns.saturating_sub(f))
    }

    /// Wire time over the span from the first event to `end_ns`, in percent (0 for an empty
    /// span).
    pub fn load_pct(&self, end_ns: u64) -> f64 {
        pct(self.wire_ns, self.span_ns(end_ns))
    }

    /// One ID's share of the bus over the same span, in percent.
    pub fn id_load_pct(&self, id: &IdTraffic, end_ns: u64) -> f64 {
        pct(id.wire_ns, self.span_ns(end_ns))
    }
}

fn pct(wire_ns: f64, span_ns: u64) -> f64 {
    if span_ns == 0 {
        0.0
    } else {
        100.0 * wire_ns / span_ns as f64
    }
}

/// Traffic on every bus seen, buses in the order they first appeared.
#[derive(Clone, Debug, Default)]
pub struct Traffic {
    pub opts: TrafficOptions,
    pub buses: Vec<BusTraffic>,
}

impl Traffic {
    pub fn new(opts: TrafficOptions) -> Self {
        Traffic {
            opts,
            buses: Vec::new(),
        }
    }

    /// The index of bus `name`, added when new.
    pub fn bus_index(&mut self, name: &str) -> usize {
        match self.buses.iter().position(|b| b.name == name) {
            Some(i) => i,
            None => {
                self.buses.push(BusTraffic {
                    name: name.to_string(),
                    ..BusTraffic::default()
                });
                self.buses.len() - 1
            }
        }
    }

    /// Counts one event of bus `bus` (its receive timestamp is its time).
    pub fn push(&mut self, bus: &str, event: &BusEvent) {
        let i = self.bus_index(bus);
        self.push_at(i, event);
    }

    /// As [`Traffic::push`], by bus index.
    pub fn push_at(&mut self, bus: usize, event: &BusEvent) {
        let opts = self.opts;
        let Some(b) = self.buses.get_mut(bus) else {
            return;
        };
        b.touch(event.t_rx_ns());
        match event {
            BusEvent::Frame(f) => {
                b.frames += 1;
                let before = b.ids.get(&f.id()).map_or(0.0, |e| e.wire_ns);
                let e = b.ids.entry(f.id()).or_insert_with(|| IdTraffic::new(f));
                e.push(f, &opts);
                b.wire_ns += e.wire_ns - before;
            }
            BusEvent::Error(e) => {
                b.error_frames += 1;
                if let Some(c) = e.counters() {
                    b.last_counters = Some(c);
                }
                b.last_error = Some(*e);
            }
        }
    }

    /// Forgets everything seen (the monitor's `c`), keeping the buses' names.
    pub fn clear(&mut self) {
        for b in &mut self.buses {
            *b = BusTraffic {
                name: std::mem::take(&mut b.name),
                ..BusTraffic::default()
            };
        }
    }

    /// The latest timestamp of any bus (0 when nothing was seen).
    pub fn last_ns(&self) -> u64 {
        self.buses.iter().map(|b| b.last_ns).max().unwrap_or(0)
    }
}

/// Nearest-rank quantile of sorted values (0 for none).
pub fn quantile(sorted: &[u64], q: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

/// A frame's bits on the wire and their time in ns: the stuffed length of a classic frame,
/// the worst case of [`load::frame_time_us`] for an FD frame.
pub fn wire_time(frame: &Frame, opts: &TrafficOptions) -> (u32, f64) {
    let ext = frame.id().is_extended();
    match frame.kind() {
        FrameKind::Fd { brs, .. } => {
            let us =
                load::frame_time_us(ext, true, brs, frame.len(), opts.bitrate, opts.data_bitrate);
            // Bits at the nominal rate that take the same time.
            let bits = (us * f64::from(opts.bitrate.max(1)) / 1e6).round() as u32;
            (bits, us * 1e3)
        }
        _ => {
            let bits = classic_stuffed_bits(frame)
                .unwrap_or_else(|| load::classic_frame_bits(ext, frame.len()));
            (bits, f64::from(bits) * 1e9 / f64::from(opts.bitrate.max(1)))
        }
    }
}

/// CRC-15 of ISO 11898-1 (polynomial 0x4599) over `bits`.
fn crc15(bits: &[bool]) -> u16 {
    let mut crc: u16 = 0;
    for &b in bits {
        let next = b ^ (crc & 0x4000 != 0);
        crc = (crc << 1) & 0x7FFF;
        if next {
            crc ^= 0x4599;
        }
    }
    crc
}

fn push_bits(out: &mut Vec<bool>, value: u32, n: u32) {
    for i in (0..n).rev() {
        out.push(value >> i & 1 != 0);
    }
}

/// The exact length in bits of a classic data or remote frame on the wire, from SOF to the
/// end of the 3-bit intermission: the bits from SOF to the end of the CRC with the stuff
/// bits the sender inserts (one of the opposite value after five equal bits, the stuff bit
/// counting towards the next run), then CRC delimiter, ACK slot and delimiter, 7 bits of
/// EOF and 3 of intermission (13, not stuffed). Never more than
/// [`load::classic_frame_bits`], the worst case. `None` for an FD frame.
pub fn classic_stuffed_bits(frame: &Frame) -> Option<u32> {
    if frame.is_fd() {
        return None;
    }
    let ext = frame.id().is_extended();
    let rtr = frame.is_remote();
    let mut bits = Vec::with_capacity(160);
    bits.push(false); // SOF
    let raw = frame.id().raw();
    if ext {
        push_bits(&mut bits, raw >> 18, 11); // base ID
        bits.push(true); // SRR
        bits.push(true); // IDE
        push_bits(&mut bits, raw & 0x3FFFF, 18);
        bits.push(rtr);
        bits.push(false); // r1
        bits.push(false); // r0
    } else {
        push_bits(&mut bits, raw, 11);
        bits.push(rtr);
        bits.push(false); // IDE
        bits.push(false); // r0
    }
    push_bits(&mut bits, u32::from(frame.dlc()), 4);
    for &b in frame.data() {
        push_bits(&mut bits, u32::from(b), 8);
    }
    let crc = crc15(&bits);
    push_bits(&mut bits, u32::from(crc), 15);
    Some(bits.len() as u32 + stuff_bits(&bits) + 13)
}

/// The stuff bits a sender inserts into `bits`.
fn stuff_bits(bits: &[bool]) -> u32 {
    let mut stuffed = 0;
    let mut run = 0;
    let mut last = None;
    for &b in bits {
        if last == Some(b) {
            run += 1;
        } else {
            run = 1;
            last = Some(b);
        }
        if run == 5 {
            stuffed += 1;
            // The stuff bit is the complement, and starts the next run.
            last = Some(!b);
            run = 1;
        }
    }
    stuffed
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(id: u16, data: &[u8], t_ns: u64) -> BusEvent {
        BusEvent::Frame(
            Frame::new(CanId::Standard(id), data)
                .expect("valid")
                .with_timestamp(t_ns),
        )
    }

    #[test]
    fn an_all_zero_frame_is_stuffed_every_five_bits() {
        // ID 0, DLC 0: SOF, 11 ID bits, RTR, IDE, r0, 4 DLC bits and a CRC of 0 are 34 zeros;
        // a stuff bit after each five of them: 6; then the 13 fixed bits.
        let f = Frame::new(CanId::Standard(0), &[]).expect("valid");
        assert_eq!(classic_stuffed_bits(&f), Some(34 + 6 + 13));
        assert!(53 <= load::classic_frame_bits(false, 0));
    }

    #[test]
    fn the_crc_leaves_no_remainder() {
        let mut bits = Vec::new();
        push_bits(&mut bits, 0x5A3C_9E17, 32);
        let c = crc15(&bits);
        push_bits(&mut bits, u32::from(c), 15);
        assert_eq!(crc15(&bits), 0);
        assert_ne!(c, 0);
    }

    #[test]
    fn stuffed_lengths_lie_between_the_bare_frame_and_the_worst_case() {
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        for n in 0..2000u32 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let len = (x % 9) as usize;
            let data = x.to_le_bytes();
            let id = if n % 2 == 0 {
                CanId::Standard((x >> 40) as u16 & 0x7FF)
            } else {
                CanId::Extended((x >> 20) as u32 & 0x1FFF_FFFF)
            };
            let f = Frame::new(id, &data[..len]).expect("valid");
            let bits = classic_stuffed_bits(&f).expect("classic");
            let bare = if id.is_extended() { 67 } else { 47 } + 8 * len as u32;
            assert!(bits >= bare, "{f}: {bits} < {bare}");
            assert!(
                bits <= load::classic_frame_bits(id.is_extended(), len),
                "{f}: {bits}"
            );
        }
    }

    #[test]
    fn periods_jitter_gaps_and_changes() {
        let mut t = Traffic::new(TrafficOptions::default());
        // 10 ms period, one frame 25 ms late (a gap), then back.
        let times = [0u64, 10, 20, 30, 55, 65, 75, 85, 95, 105];
        for (i, ms) in times.iter().enumerate() {
            let b = if i == 4 { 9 } else { 1 };
            let data: &[u8] = if i == 8 { &[1, b] } else { &[1, b, 0] };
            t.push("can0", &at(0x100, data, ms * 1_000_000));
        }
        let b = &t.buses[0];
        let e = &b.ids[&CanId::Standard(0x100)];
        assert_eq!(e.count, 10);
        let p = e.period_stats().expect("periods");
        assert_eq!(p.n, 9);
        assert_eq!(p.p50_us, 10_000.0);
        assert_eq!(p.p99_us, 25_000.0);
        assert_eq!(p.jitter_us, 15_000.0);
        assert_eq!(p.gaps, 1);
        // Three bytes, one frame of two, then three again.
        assert_eq!(e.dlc_changes, 2);
        assert_eq!(e.changed, 0b100, "the length came back: byte 2 is new");
        assert!((e.rate_hz() - 9.0 / 0.105).abs() < 1e-9);
        assert!(!e.is_stale(105_000_000 + 30_000_000, 3.0));
        assert!(e.is_stale(105_000_000 + 30_000_001, 3.0));
        // Load: the wire time over the 105 ms span.
        let want = 100.0 * b.wire_ns / 105e6;
        assert!((b.load_pct(105_000_000) - want).abs() < 1e-12);
        assert_eq!(b.wire_ns, e.wire_ns);
    }

    #[test]
    fn a_window_keeps_the_last_periods_and_out_of_order_frames_give_none() {
        let mut t = Traffic::new(TrafficOptions {
            period_window: Some(3),
            ..TrafficOptions::default()
        });
        for ms in [0u64, 1, 2, 3, 5, 9, 8] {
            t.push("a", &at(1, &[], ms * 1_000_000));
        }
        let e = &t.buses[0].ids[&CanId::Standard(1)];
        let mut kept = e.periods_ns().to_vec();
        kept.sort_unstable();
        assert_eq!(kept, [1_000_000, 2_000_000, 4_000_000]);
        assert_eq!(e.out_of_order, 1);
        t.clear();
        assert!(t.buses[0].ids.is_empty());
        assert_eq!(t.buses[0].name, "a");
    }
}
