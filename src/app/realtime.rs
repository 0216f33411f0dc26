//! The real-time setup of a run (docs/ARCHITECTURE.md, "Threads"): SCHED_FIFO and CPU
//! affinity for the threads that keep time, and locked memory for the process, as
//! `[gateway.realtime]` asks ([`crate::config::Realtime`]).
//!
//! One [`Realtime`] is shared by the threads of a run. Each applies its own setting as it
//! starts ([`Realtime::apply_here`], or [`Realtime::hook`] as a tokio runtime's
//! `on_thread_start`) and records what it got, read back from the kernel. What the kernel
//! refused (EPERM without root, CAP_SYS_NICE or enough RLIMIT_RTPRIO; ENOMEM beyond
//! RLIMIT_MEMLOCK without CAP_IPC_LOCK) is not an error: [`Realtime::announce`] prints one
//! line on stderr saying what was not applied, why and how to allow it, and the run goes on,
//! unless `required = true`. [`Realtime::report`] is the run summary's `realtime`.
//!
//! The calls are the `thread-priority` crate's (the scheduling policy of a thread) and
//! `nix`'s (affinity, `mlockall`, the rlimits); the capabilities are read from
//! `/proc/self/status`. The explanation is pure (`realtime/why.rs`) and tested without
//! privileges.

mod why;

use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use nix::errno::Errno;
use nix::sched::{CpuSet, sched_getaffinity, sched_setaffinity};
use nix::sys::mman::{MlockAllFlags, mlockall, munlockall};
use nix::unistd::Pid;
use serde::Serialize;
use thread_priority::{
    NormalThreadSchedulePolicy, RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue,
    ThreadSchedulePolicy, set_thread_priority_and_policy, thread_native_id,
    thread_schedule_policy_param,
};

pub use why::{Limits, fmt_cpus};

use crate::config::Realtime as Spec;

/// A thread that keeps time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// The control thread of `cangate run` (the one that runs the live loop).
    Control,
    /// The bus receive thread of `cangate run` (its tokio runtime's worker).
    Rx,
    /// The simulated robot's thread (in `cangate run`, or the main thread of `cangate sim`).
    Sim,
    /// The receive thread of `cangate sim` on SocketCAN.
    SimRx,
}

impl Role {
    /// The name in the summary and in messages.
    pub fn name(self) -> &'static str {
        match self {
            Role::Control => "control",
            Role::Rx => "rx",
            Role::Sim => "sim",
            Role::SimRx => "sim_rx",
        }
    }

    /// The SCHED_FIFO priority `spec` gives this thread: the receive threads have
    /// `rx_priority`, the control thread and the simulated robot `priority`.
    pub fn priority(self, spec: &Spec) -> u8 {
        match self {
            Role::Rx | Role::SimRx => spec.rx_priority,
            Role::Control | Role::Sim => spec.priority,
        }
    }
}

/// One thread as the kernel runs it after the setup (read back, not what was asked).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ThreadReport {
    pub thread: Role,
    /// `fifo`, `rr`, `other`, `batch`, `idle` or `deadline`.
    pub policy: &'static str,
    /// The static (real-time) priority; 0 under the normal policies.
    pub priority: i32,
    /// The CPUs it may run on.
    pub cpus: Vec<usize>,
    /// Everything asked for this thread was applied (false when disabled).
    pub applied: bool,
}

/// The run summary's `realtime`: what the setup asked and what it got.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RealtimeReport {
    /// `[gateway.realtime] enabled`.
    pub enabled: bool,
    /// Everything asked for was applied, on every thread (false when disabled).
    pub applied: bool,
    /// The process's memory is locked (`mlockall`).
    pub memory_locked: bool,
    /// The real-time threads, by role.
    pub threads: Vec<ThreadReport>,
    /// What was not applied and why; `None` when everything was.
    pub reason: Option<String>,
}

/// How memory locking went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Memory {
    NotAsked,
    Locked,
    Refused(why::MemoryRefused),
}

/// What one thread asked and got.
#[derive(Debug, Clone)]
struct Applied {
    got: ThreadReport,
    /// The priority asked for (None when disabled).
    asked: Option<u8>,
    sched: Option<Errno>,
    affinity: Option<Errno>,
}

#[derive(Debug)]
struct State {
    threads: Vec<Applied>,
    memory: Memory,
    announced: bool,
}

/// The real-time setup of one run, shared by its threads.
#[derive(Debug)]
pub struct Realtime {
    spec: Option<Spec>,
    state: Mutex<State>,
    recorded: Condvar,
}

/// How many live [`Realtime`]s hold the process's memory lock: `munlockall` when the last one
/// ends (runs in one process, as the tests do, share the lock).
static MEMORY_LOCKS: Mutex<usize> = Mutex::new(0);

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Realtime {
    /// The setup `spec` asks for (`None`: disabled, nothing is applied, the threads are only
    /// looked at).
    pub fn new(spec: Option<&Spec>) -> Arc<Realtime> {
        Arc::new(Realtime {
            spec: spec.cloned(),
            state: Mutex::new(State {
                threads: Vec::new(),
                memory: Memory::NotAsked,
                announced: false,
            }),
            recorded: Condvar::new(),
        })
    }

    /// Checks `cpus` against the CPUs this machine has online and this process may use (its
    /// affinity when this is called, before any thread is pinned). The message names the key;
    /// the caller adds the file.
    pub fn check_cpus(&self) -> Result<(), String> {
        let Some(cpus) = self.spec.as_ref().and_then(|s| s.cpus.as_deref()) else {
            return Ok(());
        };
        let online = std::fs::read_to_string("/sys/devices/system/cpu/online")
            .ok()
            .and_then(|t| why::parse_cpu_list(&t));
        let allowed = sched_getaffinity(Pid::from_raw(0))
            .map(|set| cpus_of(&set))
            .map_err(|e| format!("gateway.realtime.cpus: reading this process's CPUs: {e}"))?;
        why::check_cpus(cpus, online.as_deref(), &allowed)
    }

    /// Locks the process's memory when asked (`mlockall(MCL_CURRENT | MCL_FUTURE)`): every page
    /// mapped now and later stays in RAM, so the loop never waits for a page fault. Not tried
    /// where a later allocation could be refused for it (`why::may_lock_memory`).
    pub fn lock_memory(&self) {
        if !self.spec.as_ref().is_some_and(|s| s.lock_memory) {
            return;
        }
        let mut st = lock(&self.state);
        if st.memory != Memory::NotAsked {
            return;
        }
        let mut held = lock(&MEMORY_LOCKS);
        let r = if *held > 0 {
            Ok(())
        } else {
            why::may_lock_memory(&Limits::of_this_process()).and_then(|()| {
                mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE)
                    .map_err(why::MemoryRefused::Errno)
            })
        };
        st.memory = match r {
            Ok(()) => {
                *held += 1;
                Memory::Locked
            }
            Err(e) => Memory::Refused(e),
        };
    }

    /// Applies the setting of `role` to the calling thread (CPU affinity, then SCHED_FIFO)
    /// and records what the thread got. A role is recorded once: a second thread of the same
    /// role (a tokio runtime's blocking pool) gets the setting but is not listed.
    pub fn apply_here(&self, role: Role) {
        let (asked, sched, affinity) = match &self.spec {
            Some(spec) => {
                let prio = role.priority(spec);
                let affinity = spec.cpus.as_deref().and_then(|c| pin_here(c).err());
                (Some(prio), fifo_here(prio).err(), affinity)
            }
            None => (None, None, None),
        };
        let (policy, priority) = policy_here();
        let got = ThreadReport {
            thread: role,
            policy,
            priority,
            cpus: sched_getaffinity(Pid::from_raw(0))
                .map(|s| cpus_of(&s))
                .unwrap_or_default(),
            applied: asked.is_some() && sched.is_none() && affinity.is_none(),
        };
        let mut st = lock(&self.state);
        if st.threads.iter().all(|t| t.got.thread != role) {
            st.threads.push(Applied {
                got,
                asked,
                sched,
                affinity,
            });
            st.threads.sort_by_key(|t| t.got.thread);
        }
        self.recorded.notify_all();
    }

    /// [`Realtime::apply_here`] for every thread a tokio runtime starts
    /// (`Builder::on_thread_start`).
    pub fn hook(self: &Arc<Self>, role: Role) -> impl Fn() + Send + Sync + 'static {
        let me = self.clone();
        move || me.apply_here(role)
    }

    /// Waits until each of `roles` has recorded its outcome, or `timeout`.
    pub fn wait_for(&self, roles: &[Role], timeout: Duration) {
        let deadline = Instant::now() + timeout;
        let mut st = lock(&self.state);
        while !roles
            .iter()
            .all(|r| st.threads.iter().any(|t| t.got.thread == *r))
        {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            st = match self.recorded.wait_timeout(st, left) {
                Ok((g, _)) => g,
                Err(e) => e.into_inner().0,
            };
        }
    }

    /// What was not applied and why, with how to allow it (`None`: everything was, or the
    /// setup is disabled).
    fn explanation(&self) -> Option<why::Explanation> {
        let spec = self.spec.as_ref()?;
        let st = lock(&self.state);
        let refused = why::Refused {
            sched: st
                .threads
                .iter()
                .filter_map(|t| Some((t.got.thread.name(), t.asked?, t.sched?)))
                .collect(),
            affinity: st
                .threads
                .iter()
                .filter_map(|t| Some((t.got.thread.name(), t.affinity?)))
                .collect(),
            memory: match st.memory {
                Memory::Refused(e) => Some(e),
                _ => None,
            },
            cpus: spec.cpus.clone(),
        };
        drop(st);
        why::explain(&refused, &Limits::of_this_process())
    }

    /// Prints, once, the one line saying what was not applied, why and how to allow it. With
    /// `required = true` that is an error (the caller ends the run before anything is sent).
    pub fn announce(&self) -> Result<(), String> {
        let Some(e) = self.explanation() else {
            return Ok(());
        };
        let required = self.spec.as_ref().is_some_and(|s| s.required);
        let line = e.line(required);
        let mut st = lock(&self.state);
        if !st.announced {
            st.announced = true;
            eprintln!("{line}");
        }
        if required { Err(line) } else { Ok(()) }
    }

    /// The summary's `realtime`.
    pub fn report(&self) -> RealtimeReport {
        let reason = match &self.spec {
            None => Some("disabled by [gateway.realtime] enabled = false".to_string()),
            Some(_) => self.explanation().map(|e| e.reason),
        };
        let st = lock(&self.state);
        let threads: Vec<ThreadReport> = st.threads.iter().map(|t| t.got.clone()).collect();
        let memory_locked = st.memory == Memory::Locked;
        let memory_ok = self.spec.as_ref().is_some_and(|s| !s.lock_memory) || memory_locked;
        RealtimeReport {
            enabled: self.spec.is_some(),
            applied: self.spec.is_some() && memory_ok && threads.iter().all(|t| t.applied),
            memory_locked,
            threads,
            reason,
        }
    }
}

impl Drop for Realtime {
    fn drop(&mut self) {
        let st = self.state.get_mut().unwrap_or_else(PoisonError::into_inner);
        if st.memory == Memory::Locked {
            let mut held = lock(&MEMORY_LOCKS);
            *held = held.saturating_sub(1);
            if *held == 0 {
                let _ = munlockall();
            }
        }
    }
}

/// The CPUs of a CPU set.
fn cpus_of(set: &CpuSet) -> Vec<usize> {
    (0..CpuSet::count())
        .filter(|&c| set.is_set(c).unwrap_or(false))
        .collect()
}

/// Pins the calling thread to `cpus` (checked against the machine by
/// [`Realtime::check_cpus`]).
fn pin_here(cpus: &[usize]) -> Result<(), Errno> {
    let mut set = CpuSet::new();
    for &c in cpus {
        set.set(c)?;
    }
    // Pid 0: the calling thread.
    sched_setaffinity(Pid::from_raw(0), &set)
}

/// SCHED_FIFO at `priority` for the calling thread.
fn fifo_here(priority: u8) -> Result<(), Errno> {
    let value = ThreadPriorityValue::try_from(priority).map_err(|_| Errno::EINVAL)?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| match e {
        thread_priority::Error::OS(n) => Errno::from_raw(n),
        _ => Errno::EINVAL,
    })
}

/// The calling thread's policy and static priority, as the kernel has them.
fn policy_here() -> (&'static str, i32) {
    match thread_schedule_policy_param(thread_native_id()) {
        Ok((policy, param)) => {
            let name = match policy {
                ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo) => "fifo",
                ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::RoundRobin) => "rr",
                ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Deadline) => {
                    "deadline"
                }
                ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other) => "other",
                ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Batch) => "batch",
                ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Idle) => "idle",
            };
            (name, param.sched_priority)
        }
        Err(_) => ("unknown", 0),
    }
}

/// Prints the summary's real-time line.
pub fn print(out: &mut impl std::io::Write, r: &RealtimeReport) -> std::io::Result<()> {
    let threads: Vec<String> = r
        .threads
        .iter()
        .map(|t| {
            let sched = match t.policy {
                "fifo" | "rr" => format!("{} {}", t.policy.to_uppercase(), t.priority),
                other => other.to_string(),
            };
            let cpus = if t.cpus.len() == 1 { "CPU" } else { "CPUs" };
            format!(
                "{} {sched} on {cpus} {}",
                t.thread.name(),
                fmt_cpus(&t.cpus)
            )
        })
        .collect();
    let memory = if r.memory_locked {
        "memory locked"
    } else {
        "memory not locked"
    };
    let what = if !r.enabled {
        "off"
    } else if r.applied {
        "applied"
    } else if r.memory_locked || r.threads.iter().any(|t| t.applied) {
        "partly applied"
    } else {
        "not applied"
    };
    write!(out, "  real-time {what}: {}; {memory}", threads.join(", "))?;
    match &r.reason {
        Some(why) => writeln!(out, " ({why})"),
        None => writeln!(out),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disabled_applies_nothing_and_reports_what_the_threads_have() {
        let rt = Realtime::new(None);
        rt.lock_memory();
        let before = policy_here();
        std::thread::scope(|s| {
            s.spawn(|| rt.apply_here(Role::Sim));
        });
        rt.apply_here(Role::Control);
        // A second thread of a role is not listed.
        rt.apply_here(Role::Control);
        rt.wait_for(&[Role::Control, Role::Sim], Duration::from_secs(5));
        assert_eq!(rt.announce(), Ok(()));
        let r = rt.report();
        assert!(!r.enabled && !r.applied && !r.memory_locked, "{r:?}");
        let roles: Vec<Role> = r.threads.iter().map(|t| t.thread).collect();
        assert_eq!(roles, [Role::Control, Role::Sim]);
        assert_eq!((r.threads[0].policy, r.threads[0].priority), before);
        assert!(r.threads.iter().all(|t| !t.applied && !t.cpus.is_empty()));
        assert!(
            r.reason
                .as_deref()
                .is_some_and(|w| w.contains("enabled = false"))
        );
        let mut text = Vec::new();
        print(&mut text, &r).expect("print");
        let text = String::from_utf8(text).expect("utf8");
        assert!(text.starts_with("  real-time off: control "), "{text}");
        assert!(
            text.ends_with("(disabled by [gateway.realtime] enabled = false)\n"),
            "{text}"
        );
    }

    #[test]
    fn waiting_for_a_thread_that_never_starts_ends_at_the_timeout() {
        let rt = Realtime::new(None);
        let t0 = Instant::now();
        rt.wait_for(&[Role::Rx], Duration::from_millis(50));
        assert!(t0.elapsed() >= Duration::from_millis(50));
        assert!(rt.report().threads.is_empty());
    }

    #[test]
    fn each_role_has_its_priority() {
        let spec = Spec {
            priority: 50,
            rx_priority: 60,
            lock_memory: false,
            cpus: None,
            required: false,
        };
        let p: Vec<u8> = [Role::Control, Role::Rx, Role::Sim, Role::SimRx]
            .iter()
            .map(|r| r.priority(&spec))
            .collect();
        assert_eq!(p, [50, 60, 50, 60]);
    }
}
