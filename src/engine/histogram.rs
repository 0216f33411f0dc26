//! A fixed-size latency histogram: 1 µs buckets up to 20 ms, one overflow bucket, exact max.
//! Recording never allocates, so it can run in the control loop.

/// Bucket width, ns.
const BUCKET_NS: u64 = 1_000;
/// Buckets (the last one counts everything at or above 20 ms).
const BUCKETS: usize = 20_001;

/// Latency or jitter samples in ns.
#[derive(Clone)]
pub struct Histogram {
    counts: Box<[u32; BUCKETS]>,
    n: u64,
    max_ns: u64,
    sum_ns: u128,
}

impl std::fmt::Debug for Histogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Histogram(n={}, p50={}ns, p99={}ns, max={}ns)",
            self.n,
            self.quantile_ns(0.5),
            self.quantile_ns(0.99),
            self.max_ns
        )
    }
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl Histogram {
    /// An empty histogram (allocates once, here).
    pub fn new() -> Self {
        Histogram {
            counts: Box::new([0; BUCKETS]),
            n: 0,
            max_ns: 0,
            sum_ns: 0,
        }
    }

    /// Adds one sample.
    pub fn record(&mut self, ns: u64) {
        let b = ((ns / BUCKET_NS) as usize).min(BUCKETS - 1);
        self.counts[b] = self.counts[b].saturating_add(1);
        self.n += 1;
        self.max_ns = self.max_ns.max(ns);
        self.sum_ns += u128::from(ns);
    }

    pub fn count(&self) -> u64 {
        self.n
    }

    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }

    pub fn mean_ns(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            self.sum_ns as f64 / self.n as f64
        }
    }

    /// The non-empty 1 µs buckets as `[lower edge µs, count]`, in order (the last one holds
    /// everything at or above 20 ms): the histogram the report draws (`/gateway/timing`).
    pub fn nonempty_buckets_us(&self) -> impl Iterator<Item = [u64; 2]> + Clone + '_ {
        let edge = BUCKET_NS / 1_000;
        self.counts
            .iter()
            .enumerate()
            .filter(|(_, c)| **c > 0)
            .map(move |(i, c)| [i as u64 * edge, u64::from(*c)])
    }

    /// The q-quantile (nearest rank), to the bucket's upper edge (1 µs), capped at the max.
    pub fn quantile_ns(&self, q: f64) -> u64 {
        if self.n == 0 {
            return 0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.n as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (i, c) in self.counts.iter().enumerate() {
            seen += u64::from(*c);
            if seen >= rank {
                return ((i as u64 + 1) * BUCKET_NS).min(self.max_ns);
            }
        }
        self.max_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_and_max() {
        let mut h = Histogram::new();
        for us in 1..=100u64 {
            h.record(us * 1000 - 500);
        }
        assert_eq!(h.count(), 100);
        assert_eq!(h.quantile_ns(0.5), 50_000);
        assert_eq!(h.quantile_ns(0.99), 99_000);
        assert_eq!(h.max_ns(), 99_500);
        assert_eq!(h.quantile_ns(1.0), 99_500);
        h.record(1_000_000_000);
        assert_eq!(h.max_ns(), 1_000_000_000);
        assert_eq!(Histogram::new().quantile_ns(0.5), 0);
    }
}
