//! The report's derived series: decimation for drawing, histogram bins, bus load per window,
//! the supervisor's latched intervals.

use super::data::{BusFrames, CommandRow, RunData, StateRow};
use super::{Bitrates, BusSummary};
use crate::can::load::frame_time_us;

/// Points per drawn series at most (about: [`decimate`]).
pub const MAX_POINTS: usize = 1600;

/// The series of joint `j` over time, decimated as drawn: (t s from `t0`, `f(row)[j]`).
pub fn joint_series(d: &RunData, t0: u64, j: usize, f: fn(&StateRow) -> &[f64]) -> Vec<(f64, f64)> {
    let pts: Vec<(f64, f64)> = d
        .states
        .iter()
        .map(|s| {
            let t = s.t_ns.saturating_sub(t0) as f64 / 1e9;
            (t, f(s).get(j).copied().unwrap_or(f64::NAN))
        })
        .collect();
    decimate(&pts, MAX_POINTS)
}

/// At most about `max` points of `(x, y)` that keep each bucket's lowest and highest value in
/// their order (so a spike survives); non-finite values are left out.
pub fn decimate(pts: &[(f64, f64)], max: usize) -> Vec<(f64, f64)> {
    let pts: Vec<(f64, f64)> = pts
        .iter()
        .copied()
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .collect();
    let buckets = (max / 2).max(1);
    if pts.len() <= max {
        return pts;
    }
    let per = pts.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(2 * buckets + 1);
    for chunk in pts.chunks(per) {
        let (mut lo, mut hi) = (0, 0);
        for (i, p) in chunk.iter().enumerate() {
            if p.1 < chunk[lo].1 {
                lo = i;
            }
            if p.1 > chunk[hi].1 {
                hi = i;
            }
        }
        let (a, b) = if lo <= hi { (lo, hi) } else { (hi, lo) };
        out.push(chunk[a]);
        if b != a {
            out.push(chunk[b]);
        }
    }
    out
}

/// 1 µs buckets `[lower edge µs, count]` merged into at most `max_bins` bins of a whole
/// number of µs: (bin width µs, `[lower edge µs, count]` per non-empty bin).
pub fn histogram_bins(buckets: &[[u64; 2]], max_bins: usize) -> (f64, Vec<[f64; 2]>) {
    let Some(hi) = buckets.iter().map(|b| b[0]).max() else {
        return (1.0, Vec::new());
    };
    let width = (hi + 1).div_ceil(max_bins.max(1) as u64).max(1);
    let mut bins: std::collections::BTreeMap<u64, u64> = std::collections::BTreeMap::new();
    for b in buckets {
        *bins.entry(b[0] / width).or_default() += b[1];
    }
    let out = bins
        .into_iter()
        .map(|(k, c)| [(k * width) as f64, c as f64])
        .collect();
    (width as f64, out)
}

/// Width of a bus-load window, ns.
pub const LOAD_WINDOW_NS: u64 = 100_000_000;

/// A bus's frame counts and its load per [`LOAD_WINDOW_NS`] window between `t0` and `t1`:
/// the frames' worst-case wire time (bit stuffing included, `can::load`) over the window, in
/// %; frames per second when the bit rates are not known.
pub fn bus_load(f: &BusFrames, rates: Option<&Bitrates>, t0: u64, t1: u64) -> BusSummary {
    let (t0, t1) = if t1 > t0 {
        (t0, t1)
    } else {
        let first = f.frames.iter().map(|x| x.0).min().unwrap_or(0);
        let last = f.frames.iter().map(|x| x.0).max().unwrap_or(0);
        (first, last)
    };
    let windows = ((t1 - t0) / LOAD_WINDOW_NS + 1) as usize;
    let mut acc = vec![0.0f64; windows];
    for &(t, ext, fd, brs, len) in &f.frames {
        if t < t0 || t > t1 {
            continue;
        }
        let w = ((t - t0) / LOAD_WINDOW_NS) as usize;
        acc[w] += match rates {
            Some(r) => frame_time_us(ext, fd, brs, len, r.nominal, r.data),
            None => 1.0,
        };
    }
    let window_s = LOAD_WINDOW_NS as f64 / 1e9;
    let scale = match rates {
        Some(_) => 100.0 / (window_s * 1e6),
        None => 1.0 / window_s,
    };
    let load: Vec<[f64; 2]> = acc
        .iter()
        .enumerate()
        .map(|(i, v)| [i as f64 * window_s, v * scale])
        .collect();
    let full = &load[..load.len().saturating_sub(1).max(1).min(load.len())];
    let mean = full.iter().map(|x| x[1]).sum::<f64>() / full.len().max(1) as f64;
    let max = full.iter().map(|x| x[1]).fold(0.0, f64::max);
    BusSummary {
        rx: f.rx,
        tx: f.tx,
        dropped: f.dropped,
        errors: f.errors,
        load_mean_pct: rates.map(|_| mean),
        load_max_pct: rates.map(|_| max),
        load_window_s: window_s,
        load,
        load_is_pct: rates.is_some(),
    }
}

/// Intervals where the supervisor's state was not `running`: (start s, end s, the state at
/// the start), times from `t0`; an interval still open at the end closes at `t1`.
pub fn latched_intervals(cmds: &[CommandRow], t0: u64, t1: u64) -> Vec<(f64, f64, String)> {
    let rel = |t: u64| t.saturating_sub(t0) as f64 / 1e9;
    let mut out = Vec::new();
    let mut open: Option<(u64, &str)> = None;
    for c in cmds {
        let latched = c.safety != "running";
        match (open, latched) {
            (None, true) => open = Some((c.t_ns, &c.safety)),
            (Some((s, st)), false) => {
                out.push((rel(s), rel(c.t_ns), st.to_string()));
                open = None;
            }
            _ => {}
        }
    }
    if let Some((s, st)) = open {
        out.push((rel(s), rel(t1.max(s)), st.to_string()));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_the_spike_and_bounds_the_count() {
        let mut pts: Vec<(f64, f64)> = (0..10_000).map(|i| (i as f64, 0.0)).collect();
        pts[4321].1 = 7.0;
        pts[17].1 = -3.0;
        let d = decimate(&pts, 200);
        assert!(d.len() <= 202, "{}", d.len());
        assert!(d.contains(&(4321.0, 7.0)) && d.contains(&(17.0, -3.0)));
        assert!(d.windows(2).all(|w| w[0].0 < w[1].0));
    }

    #[test]
    fn histogram_bins_merge_buckets() {
        let (w, bins) = histogram_bins(&[[0, 2], [5, 1], [119, 4]], 60);
        assert_eq!(w, 2.0);
        assert_eq!(bins, vec![[0.0, 2.0], [4.0, 1.0], [118.0, 4.0]]);
        assert_eq!(histogram_bins(&[], 60).1.len(), 0);
    }

    #[test]
    fn bus_load_is_wire_time_over_the_window() {
        // 100 classic 8-byte standard frames (worst case 135 bits = 135 µs at 1 Mbit/s) in
        // the first 100 ms window: 13.5 %.
        let f = BusFrames {
            frames: (0..100)
                .map(|i| (i * 1_000_000, false, false, false, 8))
                .collect(),
            rx: 100,
            ..BusFrames::default()
        };
        let rates = Bitrates {
            nominal: 1_000_000,
            data: 1_000_000,
        };
        let s = bus_load(&f, Some(&rates), 0, 200_000_000);
        assert!((s.load[0][1] - 13.5).abs() < 1e-9, "{:?}", s.load);
        assert_eq!(s.load[1][1], 0.0);
        let s = bus_load(&f, None, 0, 200_000_000);
        assert!((s.load[0][1] - 1000.0).abs() < 1e-9, "{:?}", s.load);
        assert!(!s.load_is_pct && s.load_mean_pct.is_none());
    }
}
