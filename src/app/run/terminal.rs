//! The operator's side of `cangate run`: the stop request and the signals that make it, the
//! reset key, and the status and start lines on stderr.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::time::Duration;

use crate::app::StopSignal;
use crate::engine::Histogram;
use crate::engine::live::Operator;
use crate::gateway::{Gateway, Phase};
use crate::safety::ResetRefused;

/// A controlled stop asked for from outside the run: by a signal (see [`StopSignal`]), or by
/// the caller ([`StopRequest::ask`]).
#[derive(Debug, Clone, Default)]
pub struct StopRequest(Arc<AtomicI32>);

impl StopRequest {
    /// Asks for the stop, naming the signal that asked (the first one counts).
    pub fn ask(&self, signal: StopSignal) {
        let _ = self
            .0
            .compare_exchange(0, signal.number(), Ordering::Relaxed, Ordering::Relaxed);
    }

    /// Whether a stop was asked for.
    pub fn asked(&self) -> bool {
        self.0.load(Ordering::Relaxed) != 0
    }

    /// The signal that asked for the stop.
    pub fn signal(&self) -> Option<StopSignal> {
        StopSignal::from_number(self.0.load(Ordering::Relaxed))
    }
}

/// Asks `stop` for a controlled stop on SIGINT (Ctrl-C), SIGTERM, SIGHUP or SIGQUIT. The
/// handlers are in place when this returns.
pub(super) fn watch_signals(stop: StopRequest) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            rt.block_on(async {
                let signal = crate::app::shutdown_signal();
                tokio::pin!(signal);
                // Polled once: every handler is registered before the run starts.
                tokio::select! {
                    biased;
                    s = &mut signal => { stop.ask(s); return; }
                    () = std::future::ready(()) => {}
                }
                let _ = ready_tx.send(());
                stop.ask(signal.await);
            });
        })?;
    let _ = ready_rx.recv_timeout(Duration::from_secs(1));
    Ok(())
}

/// The operator at the terminal: signals, the reset key, the status line.
pub(super) struct Terminal {
    pub(super) stop: StopRequest,
    pub(super) reset_asked: Arc<AtomicBool>,
    pub(super) status_line: bool,
    pub(super) sim: Option<std::thread::JoinHandle<Result<(), String>>>,
    /// Set when the recording failed and `--on-record-failure stop` asks for a stop then.
    pub(super) record_stop: Option<Arc<AtomicBool>>,
}

impl Operator for Terminal {
    fn shutdown_asked(&self) -> bool {
        self.stop.asked()
            || self
                .record_stop
                .as_ref()
                .is_some_and(|f| f.load(Ordering::Relaxed))
    }

    fn take_reset(&self) -> bool {
        self.reset_asked.swap(false, Ordering::Relaxed)
    }

    fn reset_outcome(&mut self, r: Result<(), ResetRefused>) {
        match r {
            Ok(()) => {
                eprintln!(
                    "\nreset accepted: the drives are enabled again after the healthy interval"
                )
            }
            Err(e) => eprintln!("\nreset refused: {e}"),
        }
    }

    fn status(&mut self, elapsed_s: f64, gw: &Gateway, lateness: &Histogram) {
        if !self.status_line {
            return;
        }
        let err = gw
            .q()
            .iter()
            .zip(gw.q_ref())
            .map(|(q, r)| (q - r).abs())
            .fold(0.0, f64::max);
        let hint = if gw.waits_for_reset() && matches!(gw.phase(), Phase::Stopped { .. }) {
            "  (r + Enter: reset)"
        } else {
            ""
        };
        eprint!(
            "\rt={elapsed_s:6.2} s  {:<12}  max error {err:.4} rad  lateness p99 {:6.1} µs  safety {}{hint}      ",
            gw.phase().name(),
            lateness.quantile_ns(0.99) as f64 / 1e3,
            gw.supervisor().state().name()
        );
    }

    fn companion_alive(&self) -> bool {
        self.sim.as_ref().is_none_or(|t| !t.is_finished())
    }

    fn started(&mut self, elapsed_s: f64) {
        let nl = if self.status_line { "\n" } else { "" };
        eprintln!(
            "{nl}run: the drives are enabled after {elapsed_s:.2} s; running (Ctrl-C, SIGTERM or SIGHUP stops)"
        );
    }
}

/// The operator's reset key: a line `r` (or `reset`) on stdin. Read as bytes: a line that is
/// not UTF-8 (or longer than [`ResetKeys::MAX`]) is ignored, and a later `r` still resets.
pub(super) fn watch_reset_key(flag: Arc<AtomicBool>) -> std::io::Result<()> {
    std::thread::Builder::new()
        .name("reset-key".into())
        .spawn(move || {
            use std::io::Read as _;
            let mut keys = ResetKeys::default();
            let mut buf = [0u8; 256];
            loop {
                match std::io::stdin().lock().read(&mut buf) {
                    Ok(0) => return,
                    Ok(n) => {
                        if keys.feed(&buf[..n]) > 0 {
                            flag.store(true, Ordering::Relaxed);
                        }
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                    Err(_) => return,
                }
            }
        })
        .map(|_| ())
}

/// The lines typed at the reset key, as bytes.
#[derive(Debug, Default)]
struct ResetKeys {
    line: Vec<u8>,
    too_long: bool,
}

impl ResetKeys {
    /// The longest line looked at, bytes.
    const MAX: usize = 64;

    /// Takes bytes from stdin; returns how many reset requests (`r` or `reset`, spaces
    /// around them aside) the lines they end held.
    fn feed(&mut self, bytes: &[u8]) -> usize {
        let mut resets = 0;
        for &b in bytes {
            if b == b'\n' {
                let text = std::str::from_utf8(&self.line).ok();
                if !self.too_long && text.is_some_and(|t| matches!(t.trim(), "r" | "reset")) {
                    resets += 1;
                }
                self.line.clear();
                self.too_long = false;
            } else if self.line.len() < Self::MAX {
                self.line.push(b);
            } else {
                self.too_long = true;
            }
        }
        resets
    }
}

#[cfg(test)]
mod tests {
    use super::ResetKeys;

    #[test]
    fn a_line_that_is_not_utf8_is_ignored_and_a_later_r_resets() {
        let mut k = ResetKeys::default();
        assert_eq!(k.feed(b"\xff\n"), 0);
        assert_eq!(k.feed(b"r\n"), 1);
        // Split across reads, with a carriage return, and `reset`.
        assert_eq!(k.feed(b"res"), 0);
        assert_eq!(k.feed(b"et\r\n x\n r \n"), 2);
        // A line too long to be a key is ignored as a whole, even if it ends in `r`.
        let mut long = vec![b' '; ResetKeys::MAX + 10];
        long.extend_from_slice(b"r\n");
        assert_eq!(k.feed(&long), 0);
        assert_eq!(k.feed(b"\xc3\n\xff\xfer\nr\n"), 1);
    }
}
