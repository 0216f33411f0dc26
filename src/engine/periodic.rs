//! A fixed-rate loop on absolute deadlines, for the control thread.
//!
//! Deadlines are `start + k · period`, never "now + period", so lateness does not accumulate.
//! Tokio timers have millisecond granularity and a plain sleep wakes 50-200 µs late on an
//! ordinary kernel (docs/ARCHITECTURE.md, "Facts we rely on"), so the wait sleeps to `spin`
//! before the deadline and spins the rest. A tick that starts after the next deadline has
//! passed is an overrun; the missed deadlines are skipped (counted), never bunched up.

use std::time::{Duration, Instant};

/// What one wait observed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tick {
    /// The tick number k (deadline = start + k · period).
    pub k: u64,
    /// How late the loop woke past the deadline, ns.
    pub lateness_ns: u64,
    /// Deadlines skipped because the previous tick ran past them.
    pub missed: u64,
}

/// The loop timer.
#[derive(Debug)]
pub struct Periodic {
    start: Instant,
    period: Duration,
    spin: Duration,
    k: u64,
}

impl Periodic {
    /// A loop whose first deadline is one period from now. `spin` is how long before each
    /// deadline the wait stops sleeping and spins (0: sleep only).
    pub fn new(period: Duration, spin: Duration) -> Self {
        Periodic {
            start: Instant::now(),
            period,
            spin,
            k: 0,
        }
    }

    /// The deadline of tick `k`.
    pub fn deadline(&self, k: u64) -> Instant {
        self.start
            + self
                .period
                .saturating_mul(u32::try_from(k).unwrap_or(u32::MAX))
    }

    /// The next deadline `wait` will wait for (past deadlines more than a period old skipped).
    pub fn next_deadline(&self) -> Instant {
        let now = Instant::now();
        let mut k = self.k + 1;
        while self.deadline(k) + self.period <= now {
            k += 1;
        }
        self.deadline(k)
    }

    /// Waits for the next deadline and returns what it saw.
    pub fn wait(&mut self) -> Tick {
        let mut k = self.k + 1;
        let now = Instant::now();
        // Skip deadlines that have already passed by more than one period.
        let mut missed = 0;
        while self.deadline(k) + self.period <= now {
            k += 1;
            missed += 1;
        }
        let deadline = self.deadline(k);
        loop {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            let left = deadline - now;
            if left > self.spin {
                std::thread::sleep(left - self.spin);
            } else {
                std::hint::spin_loop();
            }
        }
        self.k = k;
        Tick {
            k,
            lateness_ns: Instant::now()
                .saturating_duration_since(deadline)
                .as_nanos() as u64,
            missed,
        }
    }

    /// Time left until the next deadline (zero if it has passed): a tick whose work ends with
    /// no time left has overrun.
    pub fn time_left(&self) -> Duration {
        self.deadline(self.k + 1)
            .saturating_duration_since(Instant::now())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deadlines_are_absolute_and_missed_ones_are_skipped() {
        let mut p = Periodic::new(Duration::from_millis(2), Duration::from_micros(200));
        let a = p.wait();
        assert_eq!((a.k, a.missed), (1, 0));
        std::thread::sleep(Duration::from_millis(7));
        let b = p.wait();
        assert!(b.missed >= 2, "{b:?}");
        assert_eq!(b.k, 1 + b.missed + 1);
        assert!(Instant::now() >= p.deadline(b.k));
    }
}
