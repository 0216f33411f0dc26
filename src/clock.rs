//! Time, injected: pure code never reads the clock itself (docs/ARCHITECTURE.md,
//! "Conventions").

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

/// A source of time in ns. Wall-clock based, so that timestamps compare with SocketCAN's
/// kernel receive timestamps (which are wall-clock) and with candump logs.
pub trait Clock: Send + Sync {
    fn now_ns(&self) -> u64;
}

/// The system's wall clock (ns since the Unix epoch).
#[derive(Clone, Copy, Debug, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now_ns(&self) -> u64 {
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64)
    }
}

/// A clock that moves only when told to; all clones share one time. For tests and resim.
#[derive(Clone, Debug, Default)]
pub struct ManualClock(Arc<AtomicU64>);

impl ManualClock {
    pub fn new(t_ns: u64) -> Self {
        ManualClock(Arc::new(AtomicU64::new(t_ns)))
    }

    pub fn set(&self, t_ns: u64) {
        self.0.store(t_ns, Ordering::SeqCst);
    }

    pub fn advance(&self, dt_ns: u64) {
        self.0.fetch_add(dt_ns, Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now_ns(&self) -> u64 {
        self.0.load(Ordering::SeqCst)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manual_clock_is_shared_between_clones() {
        let c = ManualClock::new(5);
        let d = c.clone();
        c.advance(10);
        assert_eq!(d.now_ns(), 15);
        d.set(1);
        assert_eq!(c.now_ns(), 1);
        assert!(SystemClock.now_ns() > 1_600_000_000_000_000_000);
    }
}
