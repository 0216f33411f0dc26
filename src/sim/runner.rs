//! The thin real-time shell around [`SimRobot`]: it reads commands from a bus, steps the robot
//! to the clock's time and sends what is due, until told to stop.
//!
//! [`pump`] is one iteration (usable from tests with a `ManualClock`); [`run_realtime`]
//! repeats it on a plain thread, sleeping until the next frame is due but never longer than
//! [`POLL_NS`], so commands are seen within a quarter of a millisecond.
//!
//! Ports: [`VirtualPort`] (a node of the in-process bus; error frames go on the wire with
//! [`VirtualBus::inject`]) and [`SocketCanPort`] (a SocketCAN interface; error frames with
//! [`SocketCanBus::send_error_frame`]).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use super::SimRobot;
use crate::can::socketcan::{SocketCanBus, SocketCanOptions};
use crate::can::virtual_bus::{VirtualBus, VirtualNode};
use crate::can::{BusError, BusEvent, BusIoError, CanBus, Filter, Frame};
use crate::clock::Clock;

/// The longest the real-time loop sleeps between looks at the bus, ns.
pub const POLL_NS: u64 = 250_000;

/// What the runner needs from a bus: non-blocking receive, send, and error frames.
pub trait SimPort {
    /// The next received event, if any (never waits).
    fn try_recv(&mut self) -> Result<Option<BusEvent>, BusIoError>;
    /// Sends a frame.
    fn send(&mut self, frame: &Frame) -> Result<(), BusIoError>;
    /// Puts an error frame on the bus.
    fn send_error(&mut self, err: &BusError) -> Result<(), BusIoError>;
    /// [`SimPort::try_recv`], with the index (into the config's buses) of the bus the event
    /// came from, for a port that spans several buses ([`MultiPort`]); `None` for a port whose
    /// config buses share one link (the robot then tells the bus from the ID).
    fn try_recv_on(&mut self) -> Result<Option<(Option<usize>, BusEvent)>, BusIoError> {
        Ok(self.try_recv()?.map(|ev| (None, ev)))
    }
}

/// The robot as a node of the in-process bus.
#[derive(Debug)]
pub struct VirtualPort {
    pub bus: VirtualBus,
    pub node: VirtualNode,
}

impl VirtualPort {
    /// Attaches a new node (default options) to `bus`.
    pub fn attach(bus: &VirtualBus) -> Self {
        VirtualPort {
            node: bus.node(Default::default()),
            bus: bus.clone(),
        }
    }
}

impl SimPort for VirtualPort {
    fn try_recv(&mut self) -> Result<Option<BusEvent>, BusIoError> {
        Ok(self.node.try_recv())
    }

    fn send(&mut self, frame: &Frame) -> Result<(), BusIoError> {
        self.node.send_now(frame)
    }

    fn send_error(&mut self, err: &BusError) -> Result<(), BusIoError> {
        self.bus.inject(BusEvent::Error(*err));
        Ok(())
    }
}

/// The robot on a SocketCAN interface: one socket filtered to the robot's command IDs, read
/// by a task of its own small tokio runtime, and one for sending (so the robot never reads
/// back its own frames).
pub struct SocketCanPort {
    rt: tokio::runtime::Runtime,
    tx: SocketCanBus,
    rx: mpsc::Receiver<Result<BusEvent, BusIoError>>,
}

impl std::fmt::Debug for SocketCanPort {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "SocketCanPort({:?})", self.tx)
    }
}

impl SocketCanPort {
    /// Opens `iface`, receiving only what passes `filters` (the robot's
    /// [`SimRobot::rx_filters`](crate::sim::SimRobot::rx_filters)).
    pub fn open(iface: &str, filters: &[Filter]) -> Result<Self, BusIoError> {
        Self::open_with(iface, filters, false, || {})
    }

    /// [`SocketCanPort::open`], with `on_thread_start` run first on each thread of the
    /// receive runtime (the caller's real-time setup: scheduling, CPU affinity).
    pub fn open_with(
        iface: &str,
        filters: &[Filter],
        fd: bool,
        on_thread_start: impl Fn() + Send + Sync + 'static,
    ) -> Result<Self, BusIoError> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("sim-rx")
            .on_thread_start(on_thread_start)
            .enable_all()
            .build()
            .map_err(|source| BusIoError::Io {
                iface: iface.to_string(),
                what: "starting the receive runtime",
                source,
            })?;
        let rx_opts = SocketCanOptions {
            filters: filters.to_vec(),
            error_frames: false,
            fd,
            ..Default::default()
        };
        let tx_opts = SocketCanOptions {
            // This socket only sends. The filter refuses every 11-bit frame; 29-bit frames of
            // other nodes still pass and are left unread (the kernel drops them once the socket
            // buffer is full), since an empty filter list would admit everything.
            filters: vec![Filter {
                id: 0,
                mask: 0,
                extended: false,
                inverted: true,
            }],
            error_frames: false,
            fd,
            ..Default::default()
        };
        let (mut rx_bus, tx) = rt.block_on(async {
            Ok::<_, BusIoError>((
                SocketCanBus::open(iface, &rx_opts)?,
                SocketCanBus::open(iface, &tx_opts)?,
            ))
        })?;
        let (send, rx) = mpsc::channel();
        rt.spawn(async move {
            loop {
                let ev = rx_bus.recv().await;
                let end = ev.is_err();
                if send.send(ev).is_err() || end {
                    break;
                }
            }
        });
        Ok(SocketCanPort { rt, tx, rx })
    }
}

impl SimPort for SocketCanPort {
    fn try_recv(&mut self) -> Result<Option<BusEvent>, BusIoError> {
        match self.rx.try_recv() {
            Ok(Ok(ev)) => Ok(Some(ev)),
            Ok(Err(e)) => Err(BusIoError::Io {
                iface: self.tx.name().to_string(),
                what: "receiving",
                source: std::io::Error::other(e),
            }),
            Err(mpsc::TryRecvError::Empty) => Ok(None),
            Err(mpsc::TryRecvError::Disconnected) => {
                Err(BusIoError::Closed(self.tx.name().to_string()))
            }
        }
    }

    fn send(&mut self, frame: &Frame) -> Result<(), BusIoError> {
        let _g = self.rt.enter();
        self.tx.try_send(frame)
    }

    fn send_error(&mut self, err: &BusError) -> Result<(), BusIoError> {
        let _g = self.rt.enter();
        self.tx.send_error_frame(err)
    }
}

/// The robot on several SocketCAN interfaces at once, one per config bus (a two-bus arm on
/// `can0` and `can1`): a frame received on port `k` is the robot's on config bus `k`, and each
/// frame the robot sends goes out on the port of the bus its ID belongs to (`route`, the
/// gateway's own [`rx_bus`](crate::devices::DeviceLayer::rx_bus), as the lockstep pair routes
/// them), or on the first when no bus claims it. Bus errors (the `errors`, `passive` and
/// `busoff` faults) go on the first bus. Received events are handed on in receive-time order
/// across the ports.
pub struct MultiPort {
    ports: Vec<SocketCanPort>,
    route: Box<dyn Fn(crate::can::CanId) -> Option<usize> + Send>,
    /// Received and not yet handed on, latest first.
    pending: Vec<(usize, BusEvent)>,
}

impl std::fmt::Debug for MultiPort {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.ports.iter()).finish()
    }
}

impl MultiPort {
    /// The ports in the config's bus order; `route` gives the bus of a frame the robot sends.
    pub fn new(
        ports: Vec<SocketCanPort>,
        route: impl Fn(crate::can::CanId) -> Option<usize> + Send + 'static,
    ) -> Self {
        MultiPort {
            ports,
            route: Box::new(route),
            pending: Vec::new(),
        }
    }

    fn port_of(&mut self, frame: &Frame) -> Result<&mut SocketCanPort, BusIoError> {
        let k = (self.route)(frame.id()).filter(|&k| k < self.ports.len());
        self.ports
            .get_mut(k.unwrap_or(0))
            .ok_or_else(|| BusIoError::Closed("no bus".to_string()))
    }
}

impl SimPort for MultiPort {
    fn try_recv(&mut self) -> Result<Option<BusEvent>, BusIoError> {
        Ok(self.try_recv_on()?.map(|(_, ev)| ev))
    }

    fn try_recv_on(&mut self) -> Result<Option<(Option<usize>, BusEvent)>, BusIoError> {
        if self.pending.is_empty() {
            for (k, p) in self.ports.iter_mut().enumerate() {
                while let Some(ev) = p.try_recv()? {
                    self.pending.push((k, ev));
                }
            }
            // Latest first, so that pop() hands them on in receive order (stable among equals).
            self.pending.reverse();
            self.pending
                .sort_by_key(|(_, ev)| std::cmp::Reverse(ev.t_rx_ns()));
        }
        Ok(self.pending.pop().map(|(k, ev)| (Some(k), ev)))
    }

    fn send(&mut self, frame: &Frame) -> Result<(), BusIoError> {
        self.port_of(frame)?.send(frame)
    }

    fn send_error(&mut self, err: &BusError) -> Result<(), BusIoError> {
        match self.ports.first_mut() {
            Some(p) => p.send_error(err),
            None => Err(BusIoError::Closed("no bus".to_string())),
        }
    }
}

/// What a run did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RunStats {
    /// Loop iterations.
    pub iterations: u64,
    /// Frames handed to the bus.
    pub sent: u64,
    /// Frames the bus refused (full TX queue or socket buffer): lost, as on a real bus.
    pub send_failures: u64,
    /// Frames received (all IDs the port delivers).
    pub received: u64,
    /// The longest single [`pump`], ns.
    pub max_pump_ns: u64,
}

/// One iteration: every received frame goes to the robot at the time it reached the bus,
/// with the physics stepped up to that time first, then the robot steps to `now_ns` and what
/// is due is sent. After a stall of this thread the robot so catches up in physical time: each
/// command acts from when it was sent, not from when the thread woke (a real arm does not stop
/// for its simulator's scheduling). A receive time outside [robot time, `now_ns`] (another
/// clock's, or none) is taken as `now_ns`. A full TX queue is counted, not fatal; a closed bus
/// is an error.
pub fn pump(
    sim: &mut SimRobot,
    port: &mut impl SimPort,
    now_ns: u64,
    stats: &mut RunStats,
) -> Result<(), BusIoError> {
    let mut fatal = None;
    while let Some((bus, ev)) = port.try_recv_on()? {
        if let BusEvent::Frame(f) = ev {
            stats.received += 1;
            let t = f.t_rx_ns();
            let started = sim.time_ns() > 0;
            let at = if started && t >= sim.time_ns() && t <= now_ns {
                step_sending(sim, port, t, stats, &mut fatal);
                t
            } else {
                now_ns
            };
            match bus {
                Some(b) => sim.on_frame_on(b, &f, at),
                None => sim.on_frame(&f, at),
            }
        }
    }
    step_sending(sim, port, now_ns, stats, &mut fatal);
    stats.iterations += 1;
    match fatal {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// Steps the robot to `t_ns`, sending what falls due; the first fatal send error is kept.
fn step_sending(
    sim: &mut SimRobot,
    port: &mut impl SimPort,
    t_ns: u64,
    stats: &mut RunStats,
    fatal: &mut Option<BusIoError>,
) {
    sim.step_events(t_ns, &mut |ev| {
        let r = match &ev {
            BusEvent::Frame(f) => port.send(f),
            BusEvent::Error(e) => port.send_error(e),
        };
        match r {
            Ok(()) => stats.sent += 1,
            Err(BusIoError::TxQueueFull(_) | BusIoError::WouldBlock(_)) => {
                stats.send_failures += 1;
            }
            Err(e) => {
                if fatal.is_none() {
                    *fatal = Some(e);
                }
            }
        }
    });
}

/// Runs the robot in real time on `port` until `stop` is set or `duration_ns` has passed
/// (by `clock`). Sleeps with `std::thread::sleep`; meant for a thread of its own.
pub fn run_realtime(
    sim: &mut SimRobot,
    port: &mut impl SimPort,
    clock: &dyn Clock,
    stop: &AtomicBool,
    duration_ns: Option<u64>,
) -> Result<RunStats, BusIoError> {
    let mut stats = RunStats::default();
    let t0 = clock.now_ns();
    loop {
        let now = clock.now_ns();
        if stop.load(Ordering::Relaxed) || duration_ns.is_some_and(|d| now.saturating_sub(t0) >= d)
        {
            return Ok(stats);
        }
        pump(sim, port, now, &mut stats)?;
        let after = clock.now_ns();
        stats.max_pump_ns = stats.max_pump_ns.max(after.saturating_sub(now));
        let wake = sim.next_due_ns().min(after.saturating_add(POLL_NS));
        if wake > after {
            std::thread::sleep(Duration::from_nanos(wake - after));
        }
    }
}
