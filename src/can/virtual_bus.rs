//! The in-process virtual bus: any number of nodes on one simulated wire.
//!
//! - Every node sees every other node's frames, in one global order (the order of `send`).
//! - A node may also receive its own frames (`echo_own`), as SocketCAN's `recv_own_msgs`.
//! - Each node has a bounded queue. A frame that finds it full is not queued, and the node's
//!   overflow counter goes up ([`VirtualNode::overflows`]); it is never lost silently.
//! - A [`FaultHook`] sees every frame on its way and may drop, delay or corrupt it, or make the
//!   sender's TX queue look full; [`VirtualBus::inject`] puts error frames (or any frame) on
//!   the wire as if from outside.
//! - Frames are stamped on send by the bus's [`Clock`], unless the sender stamped them (the
//!   simulated robot gives each frame the time its physics step put it on the wire).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use tokio::sync::Notify;

use super::bus::{BusEvent, BusIoError, CanBus, Filter};
use super::frame::Frame;
use crate::clock::{Clock, SystemClock};

/// Default per-node queue length.
pub const DEFAULT_QUEUE: usize = 4096;

/// What a [`FaultHook`] does with a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FaultAction {
    /// Deliver it (possibly changed in place by the hook: that is how corruption is done).
    Deliver,
    /// Lose it on the wire.
    Drop,
    /// Deliver it after this delay (later frames may overtake it, as with a slow gateway).
    Delay(Duration),
    /// Refuse it at the sender with [`BusIoError::TxQueueFull`], as ENOBUFS would.
    RejectTxQueueFull,
}

/// Sees every frame sent on the bus, with the sender's node id, and decides its fate.
pub trait FaultHook: Send {
    fn on_frame(&mut self, sender: usize, frame: &mut Frame, now_ns: u64) -> FaultAction;
}

impl<F: FnMut(usize, &mut Frame, u64) -> FaultAction + Send> FaultHook for F {
    fn on_frame(&mut self, sender: usize, frame: &mut Frame, now_ns: u64) -> FaultAction {
        self(sender, frame, now_ns)
    }
}

/// How a node attaches to the bus.
#[derive(Clone, Debug)]
pub struct NodeOptions {
    /// Receive our own frames too.
    pub echo_own: bool,
    /// Queue length.
    pub capacity: usize,
    /// Acceptance filters (empty: everything).
    pub filters: Vec<Filter>,
}

impl Default for NodeOptions {
    fn default() -> Self {
        NodeOptions {
            echo_own: false,
            capacity: DEFAULT_QUEUE,
            filters: Vec::new(),
        }
    }
}

struct Slot {
    id: usize,
    queue: VecDeque<BusEvent>,
    opts: NodeOptions,
    notify: Arc<Notify>,
    overflows: Arc<AtomicU64>,
}

struct State {
    slots: Vec<Slot>,
    next_id: usize,
    hook: Option<Box<dyn FaultHook>>,
    sent: u64,
}

struct Shared {
    name: String,
    clock: Arc<dyn Clock>,
    state: Mutex<State>,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // A panic while holding the lock cannot leave the queues inconsistent in a way that
        // matters more than losing the bus, so a poisoned lock is simply taken over.
        self.state
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Puts `event` in the queue of every node that should see it.
    fn deliver(state: &mut State, sender: Option<usize>, event: BusEvent) {
        for slot in &mut state.slots {
            if Some(slot.id) == sender && !slot.opts.echo_own {
                continue;
            }
            if let BusEvent::Frame(f) = &event
                && !Filter::any_matches(&slot.opts.filters, f.id())
            {
                continue;
            }
            if slot.queue.len() >= slot.opts.capacity {
                let n = slot.overflows.fetch_add(1, Ordering::Relaxed);
                if n == 0 || (n + 1).is_power_of_two() {
                    tracing::warn!(
                        node = slot.id,
                        lost = n + 1,
                        "virtual bus queue full: frame not delivered"
                    );
                }
                continue;
            }
            slot.queue.push_back(event);
            slot.notify.notify_one();
        }
    }
}

/// A virtual CAN bus. Cheap to clone; all clones are the same wire.
#[derive(Clone)]
pub struct VirtualBus {
    shared: Arc<Shared>,
}

impl std::fmt::Debug for VirtualBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "VirtualBus({})", self.shared.name)
    }
}

impl VirtualBus {
    /// A bus stamped by the system clock.
    pub fn new(name: &str) -> Self {
        Self::with_clock(name, Arc::new(SystemClock))
    }

    /// A bus stamped by `clock` (a `ManualClock` in tests and resim).
    pub fn with_clock(name: &str, clock: Arc<dyn Clock>) -> Self {
        VirtualBus {
            shared: Arc::new(Shared {
                name: name.to_string(),
                clock,
                state: Mutex::new(State {
                    slots: Vec::new(),
                    next_id: 0,
                    hook: None,
                    sent: 0,
                }),
            }),
        }
    }

    /// The bus name.
    pub fn name(&self) -> &str {
        &self.shared.name
    }

    /// Attaches a new node.
    pub fn node(&self, opts: NodeOptions) -> VirtualNode {
        let notify = Arc::new(Notify::new());
        let overflows = Arc::new(AtomicU64::new(0));
        let mut st = self.shared.lock();
        let id = st.next_id;
        st.next_id += 1;
        st.slots.push(Slot {
            id,
            queue: VecDeque::new(),
            opts,
            notify: notify.clone(),
            overflows: overflows.clone(),
        });
        VirtualNode {
            shared: self.shared.clone(),
            id,
            notify,
            overflows,
        }
    }

    /// Installs a fault hook (replacing any other).
    pub fn set_fault_hook(&self, hook: impl FaultHook + 'static) {
        self.shared.lock().hook = Some(Box::new(hook));
    }

    /// Removes the fault hook.
    pub fn clear_fault_hook(&self) {
        self.shared.lock().hook = None;
    }

    /// Puts an event on the wire as if from outside: every node sees it. Unstamped events
    /// (timestamp 0) get the bus clock's time.
    pub fn inject(&self, event: BusEvent) {
        let now = self.shared.clock.now_ns();
        let event = match event {
            BusEvent::Frame(f) if f.t_rx_ns() == 0 => BusEvent::Frame(f.with_timestamp(now)),
            BusEvent::Error(e) if e.t_rx_ns() == 0 => BusEvent::Error(e.with_timestamp(now)),
            other => other,
        };
        let mut st = self.shared.lock();
        Shared::deliver(&mut st, None, event);
    }

    /// Frames accepted for delivery so far (dropped ones included, refused ones not).
    pub fn frames_sent(&self) -> u64 {
        self.shared.lock().sent
    }

    /// Number of attached nodes.
    pub fn node_count(&self) -> usize {
        self.shared.lock().slots.len()
    }
}

/// One node on a [`VirtualBus`]; implements [`CanBus`]. Detaches when dropped.
pub struct VirtualNode {
    shared: Arc<Shared>,
    id: usize,
    notify: Arc<Notify>,
    overflows: Arc<AtomicU64>,
}

impl std::fmt::Debug for VirtualNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "VirtualNode({}#{})", self.shared.name, self.id)
    }
}

impl VirtualNode {
    /// This node's id on the bus (what a [`FaultHook`] sees as `sender`).
    pub fn id(&self) -> usize {
        self.id
    }

    /// Frames that found this node's queue full and were not delivered to it.
    pub fn overflows(&self) -> u64 {
        self.overflows.load(Ordering::Relaxed)
    }

    /// A shared handle on the overflow counter, for metrics.
    pub fn overflow_counter(&self) -> Arc<AtomicU64> {
        self.overflows.clone()
    }

    /// Takes the next queued event without waiting.
    pub fn try_recv(&self) -> Option<BusEvent> {
        let mut st = self.shared.lock();
        st.slots
            .iter_mut()
            .find(|s| s.id == self.id)
            .and_then(|s| s.queue.pop_front())
    }

    /// Waits for the next event through a shared reference (one task receives while another
    /// thread sends on the same node).
    pub async fn recv_shared(&self) -> Result<BusEvent, BusIoError> {
        loop {
            if let Some(ev) = self.try_recv() {
                return Ok(ev);
            }
            // `notify_one` leaves a permit when nobody waits, so a frame queued between
            // `try_recv` and here still wakes us.
            self.notify.notified().await;
        }
    }

    /// Sends a frame; it goes through the fault hook. A frame with a timestamp keeps it (its
    /// sender's wire time); one without is stamped with the bus clock.
    pub fn send_now(&self, frame: &Frame) -> Result<(), BusIoError> {
        let now = self.shared.clock.now_ns();
        // A sender that knows when its frame is on the wire (the simulated robot, whose
        // thread may run late and send a step's frames together) stamps it itself, as a
        // controller's hardware timestamp would; an unstamped frame gets the bus clock's time.
        let t = if frame.t_rx_ns() != 0 {
            frame.t_rx_ns()
        } else {
            now
        };
        let mut f = frame.with_timestamp(t);
        let mut st = self.shared.lock();
        let action = match st.hook.as_mut() {
            Some(h) => h.on_frame(self.id, &mut f, now),
            None => FaultAction::Deliver,
        };
        match action {
            FaultAction::RejectTxQueueFull => {
                return Err(BusIoError::TxQueueFull(self.shared.name.clone()));
            }
            FaultAction::Drop => {}
            FaultAction::Deliver => Shared::deliver(&mut st, Some(self.id), BusEvent::Frame(f)),
            FaultAction::Delay(d) => {
                let shared = self.shared.clone();
                let sender = self.id;
                let deliver_later = move || {
                    let mut st = shared.lock();
                    Shared::deliver(&mut st, Some(sender), BusEvent::Frame(f));
                };
                match tokio::runtime::Handle::try_current() {
                    Ok(h) => {
                        h.spawn(async move {
                            tokio::time::sleep(d).await;
                            deliver_later();
                        });
                    }
                    Err(_) => {
                        std::thread::spawn(move || {
                            std::thread::sleep(d);
                            deliver_later();
                        });
                    }
                }
            }
        }
        st.sent += 1;
        Ok(())
    }
}

impl Drop for VirtualNode {
    fn drop(&mut self) {
        let mut st = self.shared.lock();
        st.slots.retain(|s| s.id != self.id);
    }
}

impl CanBus for VirtualNode {
    fn name(&self) -> &str {
        &self.shared.name
    }

    async fn recv(&mut self) -> Result<BusEvent, BusIoError> {
        self.recv_shared().await
    }

    async fn send(&mut self, frame: &Frame) -> Result<(), BusIoError> {
        self.send_now(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::error::BusError;
    use crate::can::frame::CanId;
    use crate::clock::ManualClock;

    fn frame(id: u16, b: u8) -> Frame {
        Frame::new(CanId::Standard(id), &[b]).expect("valid")
    }

    fn data_of(ev: Option<BusEvent>) -> Option<(u32, u8)> {
        match ev {
            Some(BusEvent::Frame(f)) => Some((f.id().raw(), f.data()[0])),
            _ => None,
        }
    }

    #[test]
    fn every_other_node_sees_frames_in_order() {
        let bus = VirtualBus::new("sim");
        let a = bus.node(NodeOptions::default());
        let b = bus.node(NodeOptions::default());
        let c = bus.node(NodeOptions::default());
        for i in 0..10 {
            a.send_now(&frame(0x100, i)).expect("sent");
            b.send_now(&frame(0x200, i)).expect("sent");
        }
        let mut seen_by_c = Vec::new();
        while let Some(x) = data_of(c.try_recv()) {
            seen_by_c.push(x);
        }
        let want: Vec<(u32, u8)> = (0..10).flat_map(|i| [(0x100, i), (0x200, i)]).collect();
        assert_eq!(seen_by_c, want);
        // a sees only b's frames, b only a's: nobody gets its own without echo.
        assert!((0..10).all(|i| data_of(a.try_recv()) == Some((0x200, i))));
        assert!((0..10).all(|i| data_of(b.try_recv()) == Some((0x100, i))));
        assert!(a.try_recv().is_none() && b.try_recv().is_none());
    }

    #[test]
    fn echo_own_returns_our_frames_like_socketcan() {
        let bus = VirtualBus::new("sim");
        let a = bus.node(NodeOptions {
            echo_own: true,
            ..NodeOptions::default()
        });
        a.send_now(&frame(0x1, 7)).expect("sent");
        assert_eq!(data_of(a.try_recv()), Some((0x1, 7)));
    }

    #[test]
    fn full_queues_count_what_they_lose() {
        let bus = VirtualBus::new("sim");
        let a = bus.node(NodeOptions::default());
        let slow = bus.node(NodeOptions {
            capacity: 3,
            ..NodeOptions::default()
        });
        for i in 0..5 {
            a.send_now(&frame(0x1, i)).expect("sent");
        }
        assert_eq!(slow.overflows(), 2);
        assert_eq!(data_of(slow.try_recv()), Some((0x1, 0)));
    }

    #[test]
    fn filters_select_frames() {
        let bus = VirtualBus::new("sim");
        let a = bus.node(NodeOptions::default());
        let f = Filter {
            id: 0x100,
            mask: 0x700,
            extended: false,
            inverted: false,
        };
        let b = bus.node(NodeOptions {
            filters: vec![f],
            ..NodeOptions::default()
        });
        a.send_now(&frame(0x123, 1)).expect("sent");
        a.send_now(&frame(0x223, 2)).expect("sent");
        assert_eq!(data_of(b.try_recv()), Some((0x123, 1)));
        assert!(b.try_recv().is_none());
    }

    #[test]
    fn fault_hook_drops_corrupts_and_refuses() {
        let bus = VirtualBus::new("sim");
        let a = bus.node(NodeOptions::default());
        let b = bus.node(NodeOptions::default());
        bus.set_fault_hook(
            |_sender: usize, f: &mut Frame, _now: u64| match f.data()[0] {
                1 => FaultAction::Drop,
                2 => {
                    f.data_mut()[0] = 0xEE;
                    FaultAction::Deliver
                }
                3 => FaultAction::RejectTxQueueFull,
                _ => FaultAction::Deliver,
            },
        );
        a.send_now(&frame(0x1, 1))
            .expect("dropped on the wire, not refused");
        a.send_now(&frame(0x1, 2)).expect("sent");
        assert!(matches!(
            a.send_now(&frame(0x1, 3)),
            Err(BusIoError::TxQueueFull(_))
        ));
        assert_eq!(data_of(b.try_recv()), Some((0x1, 0xEE)));
        assert!(b.try_recv().is_none());
        bus.clear_fault_hook();
        a.send_now(&frame(0x1, 1)).expect("sent");
        assert_eq!(data_of(b.try_recv()), Some((0x1, 1)));
    }

    #[test]
    fn injected_error_frames_reach_every_node_stamped() {
        let clock = ManualClock::new(1_000);
        let bus = VirtualBus::with_clock("sim", Arc::new(clock.clone()));
        let a = bus.node(NodeOptions::default());
        bus.inject(BusEvent::Error(BusError::bus_off()));
        match a.try_recv() {
            Some(BusEvent::Error(e)) => {
                assert!(e.is_bus_off());
                assert_eq!(e.t_rx_ns(), 1_000);
            }
            other => panic!("expected bus-off, got {other:?}"),
        }
        clock.advance(500);
        let b = bus.node(NodeOptions::default());
        a.send_now(&frame(0x5, 0)).expect("sent");
        match b.try_recv() {
            Some(BusEvent::Frame(f)) => assert_eq!(f.t_rx_ns(), 1_500),
            other => panic!("expected a frame, got {other:?}"),
        }
    }

    #[tokio::test]
    async fn recv_waits_for_frames_and_delay_delivers_later() {
        let bus = VirtualBus::new("sim");
        let mut a = bus.node(NodeOptions::default());
        let mut b = bus.node(NodeOptions::default());
        bus.set_fault_hook(|_s: usize, f: &mut Frame, _n: u64| {
            if f.data()[0] == 9 {
                FaultAction::Delay(Duration::from_millis(20))
            } else {
                FaultAction::Deliver
            }
        });
        a.send(&frame(0x1, 9)).await.expect("sent");
        a.send(&frame(0x1, 1)).await.expect("sent");
        let first = b.recv().await.expect("recv");
        let second = tokio::time::timeout(Duration::from_secs(5), b.recv())
            .await
            .expect("in time")
            .expect("recv");
        assert_eq!(data_of(Some(first)), Some((0x1, 1)));
        assert_eq!(data_of(Some(second)), Some((0x1, 9)));
        drop(b);
        assert_eq!(bus.node_count(), 1);
    }
}
