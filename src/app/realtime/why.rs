//! Why a real-time setting was not applied, and how to allow it: pure functions of what the
//! kernel refused and of the process's limits, and the CPU-list checks (docs/ARCHITECTURE.md,
//! "Threads").

use nix::errno::Errno;
use nix::sys::resource::{RLIM_INFINITY, Resource, getrlimit};

/// Linux capability numbers (`include/uapi/linux/capability.h`).
const CAP_IPC_LOCK: u32 = 14;
const CAP_SYS_NICE: u32 = 23;

/// What decides whether the kernel allows SCHED_FIFO and `mlockall` to this process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// The effective user is root (which alone is not enough: a container's root may lack
    /// the capabilities).
    pub root: bool,
    /// CAP_SYS_NICE is effective: any SCHED_FIFO priority.
    pub cap_sys_nice: bool,
    /// CAP_IPC_LOCK is effective: any amount of locked memory.
    pub cap_ipc_lock: bool,
    /// RLIMIT_RTPRIO (soft): the highest SCHED_FIFO priority allowed without
    /// CAP_SYS_NICE; `None`: unlimited.
    pub rtprio: Option<u64>,
    /// RLIMIT_MEMLOCK (soft), bytes; `None`: unlimited.
    pub memlock: Option<u64>,
}

impl Limits {
    /// This process's: `/proc/self/status` (effective user and capabilities) and the rlimits.
    /// What cannot be read counts as not held.
    pub fn of_this_process() -> Limits {
        let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
        let (euid, caps) = parse_status(&status);
        let soft = |r| match getrlimit(r) {
            Ok((s, _)) if s == RLIM_INFINITY => None,
            Ok((s, _)) => Some(s),
            Err(_) => Some(0),
        };
        let cap = |n: u32| caps.is_some_and(|c| c & (1 << n) != 0);
        Limits {
            root: euid == Some(0),
            cap_sys_nice: cap(CAP_SYS_NICE),
            cap_ipc_lock: cap(CAP_IPC_LOCK),
            rtprio: soft(Resource::RLIMIT_RTPRIO),
            memlock: soft(Resource::RLIMIT_MEMLOCK),
        }
    }
}

/// Why the process's memory was not locked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MemoryRefused {
    /// Not tried: without CAP_IPC_LOCK, `MCL_FUTURE` counts every later mapping (a thread's
    /// stack, a large allocation) against this RLIMIT_MEMLOCK, bytes, and the kernel refuses
    /// one beyond it: a thread or an allocation would fail in the middle of the run.
    FiniteLimit(u64),
    /// `mlockall` failed.
    Errno(Errno),
}

/// Whether to call `mlockall(MCL_CURRENT | MCL_FUTURE)` at all: only when no later mapping
/// can be refused because of it (CAP_IPC_LOCK, or an unlimited RLIMIT_MEMLOCK).
pub fn may_lock_memory(lim: &Limits) -> Result<(), MemoryRefused> {
    match (lim.cap_ipc_lock, lim.memlock) {
        (true, _) | (false, None) => Ok(()),
        (false, Some(n)) => Err(MemoryRefused::FiniteLimit(n)),
    }
}

/// The effective user id and the effective capability mask of a `/proc/PID/status` text.
pub fn parse_status(text: &str) -> (Option<u32>, Option<u64>) {
    let field = |name: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(name))
            .map(str::trim)
    };
    // `Uid:` lists the real, effective, saved and file-system ids.
    let euid = field("Uid:")
        .and_then(|v| v.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok());
    let caps = field("CapEff:").and_then(|v| u64::from_str_radix(v, 16).ok());
    (euid, caps)
}

/// A CPU list as the kernel writes it (`0-3,6,8-9`); `None` when it is not one.
pub fn parse_cpu_list(text: &str) -> Option<Vec<usize>> {
    let mut out = Vec::new();
    for part in text.trim().split(',').filter(|p| !p.is_empty()) {
        let (a, b): (usize, usize) = match part.split_once('-') {
            Some((a, b)) => (a.parse().ok()?, b.parse().ok()?),
            None => {
                let c = part.parse().ok()?;
                (c, c)
            }
        };
        if b < a || b >= crate::config::Realtime::MAX_CPUS {
            return None;
        }
        out.extend(a..=b);
    }
    Some(out)
}

/// A sorted CPU list the way the kernel writes one (`0-3,6`); `none` when empty.
pub fn fmt_cpus(cpus: &[usize]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < cpus.len() {
        let mut j = i;
        while j + 1 < cpus.len() && cpus[j + 1] == cpus[j] + 1 {
            j += 1;
        }
        parts.push(if j == i {
            cpus[i].to_string()
        } else {
            format!("{}-{}", cpus[i], cpus[j])
        });
        i = j + 1;
    }
    if parts.is_empty() {
        "none".into()
    } else {
        parts.join(",")
    }
}

/// `gateway.realtime.cpus` against the machine: each CPU must be online (when that is
/// known) and one this process may run on (its affinity: `taskset`, a cgroup's cpuset).
pub fn check_cpus(
    cpus: &[usize],
    online: Option<&[usize]>,
    allowed: &[usize],
) -> Result<(), String> {
    if let Some(online) = online {
        let missing: Vec<usize> = cpus
            .iter()
            .copied()
            .filter(|c| !online.contains(c))
            .collect();
        if !missing.is_empty() {
            return Err(format!(
                "gateway.realtime.cpus: {} not on this machine (its CPUs online: {})",
                cpu_words(&missing),
                fmt_cpus(online)
            ));
        }
    }
    let barred: Vec<usize> = cpus
        .iter()
        .copied()
        .filter(|c| !allowed.contains(c))
        .collect();
    if barred.is_empty() {
        Ok(())
    } else {
        Err(format!(
            "gateway.realtime.cpus: {} not among the CPUs this process may run on ({}; \
             taskset or the cgroup's cpuset decides)",
            cpu_words(&barred),
            fmt_cpus(allowed)
        ))
    }
}

/// "CPU 3 is" or "CPUs 3,5 are".
fn cpu_words(cpus: &[usize]) -> String {
    match cpus {
        [c] => format!("CPU {c} is"),
        _ => format!("CPUs {} are", fmt_cpus(cpus)),
    }
}

/// What the kernel refused, gathered over the threads.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Refused {
    /// SCHED_FIFO: (thread, priority asked, errno).
    pub sched: Vec<(&'static str, u8, Errno)>,
    /// CPU affinity: (thread, errno).
    pub affinity: Vec<(&'static str, Errno)>,
    /// The memory lock.
    pub memory: Option<MemoryRefused>,
    /// The CPUs asked for.
    pub cpus: Option<Vec<usize>>,
}

/// What was not applied and why (the summary's `reason`), and how to allow it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Explanation {
    pub reason: String,
    pub hint: String,
}

impl Explanation {
    /// The one line on stderr.
    pub fn line(&self, required: bool) -> String {
        let then = if required {
            "required = true, so the run ends before anything is sent"
        } else {
            "the run goes on without it"
        };
        format!(
            "real-time: not applied: {}; to allow it: {}; {then}",
            self.reason, self.hint
        )
    }
}

/// "a", "a and b", "a, b and c".
fn and_list(items: &[String]) -> String {
    match items {
        [] => String::new(),
        [a] => a.clone(),
        [rest @ .., last] => format!("{} and {last}", rest.join(", ")),
    }
}

/// "RLIMIT_RTPRIO is 0" / "is unlimited".
fn limit_words(name: &str, v: Option<u64>) -> String {
    match v {
        None => format!("{name} is unlimited"),
        Some(n) => format!("{name} is {n}"),
    }
}

/// Why SCHED_FIFO at `needed` was refused with `errno`, and whether raising the limits (or
/// the capability) would allow it.
fn sched_why(errno: Errno, needed: u8, lim: &Limits) -> (String, bool) {
    let allowed_by_limits = lim.cap_sys_nice || lim.rtprio.is_none_or(|r| r >= u64::from(needed));
    match errno {
        Errno::EPERM if !allowed_by_limits => {
            let who = if lim.root {
                "root without CAP_SYS_NICE"
            } else {
                "not root, no CAP_SYS_NICE"
            };
            let rt = limit_words("RLIMIT_RTPRIO", lim.rtprio);
            (format!("EPERM: {who}, and {rt}, below {needed}"), true)
        }
        Errno::EPERM => (
            "EPERM although the limits allow it: the cgroup may have no real-time budget \
             (cpu.rt_runtime_us)"
                .to_string(),
            false,
        ),
        e => (e.to_string(), false),
    }
}

/// Why the memory was not locked, and whether raising the limit (or the capability) would
/// allow it.
fn memory_why(m: MemoryRefused, lim: &Limits) -> (String, bool) {
    let who = if lim.root {
        "root without CAP_IPC_LOCK"
    } else {
        "no CAP_IPC_LOCK"
    };
    match m {
        MemoryRefused::FiniteLimit(n) => (
            format!(
                "not tried: {who}, and RLIMIT_MEMLOCK is {} KiB, not unlimited: every later \
                 allocation would count against it, and one beyond it would fail mid-run",
                n / 1024
            ),
            true,
        ),
        MemoryRefused::Errno(e @ (Errno::ENOMEM | Errno::EPERM)) if !lim.cap_ipc_lock => {
            (format!("{e:?}: {who}"), true)
        }
        MemoryRefused::Errno(e) => (e.to_string(), false),
    }
}

/// The explanation of `r` under `lim`; `None` when nothing was refused.
pub fn explain(r: &Refused, lim: &Limits) -> Option<Explanation> {
    let mut reasons = Vec::new();
    let (mut ulimit, mut limits_d, mut caps, mut other) = (vec![], vec![], vec![], vec![]);
    if let Some(&(_, _, errno)) = r.sched.first() {
        let needed = r.sched.iter().map(|s| s.1).max().unwrap_or(0);
        let names: Vec<String> = r.sched.iter().map(|s| s.0.to_string()).collect();
        let same = r.sched.iter().all(|s| s.1 == needed);
        let what = if same {
            format!(
                "SCHED_FIFO priority {needed} for the {} thread",
                and_list(&names)
            )
        } else {
            let each: Vec<String> = r.sched.iter().map(|s| format!("{} {}", s.0, s.1)).collect();
            format!("SCHED_FIFO for the {} threads", and_list(&each))
        };
        let plural = if names.len() > 1 && same { "s" } else { "" };
        let (why, by_limits) = sched_why(errno, needed, lim);
        reasons.push(format!("{what}{plural} ({why})"));
        if by_limits {
            ulimit.push(format!("-r {needed}"));
            limits_d.push(format!("rtprio {needed}"));
            caps.push("cap_sys_nice");
        } else {
            other.push("give the process's cgroup a real-time budget or run it outside one");
        }
    }
    if let Some(&(_, errno)) = r.affinity.first() {
        let names: Vec<String> = r.affinity.iter().map(|s| s.0.to_string()).collect();
        let cpus = r.cpus.as_deref().map(fmt_cpus).unwrap_or_default();
        reasons.push(format!(
            "CPU affinity {cpus} for the {} thread{} ({errno})",
            and_list(&names),
            if names.len() > 1 { "s" } else { "" },
        ));
        other.push("check gateway.realtime.cpus against taskset and the cgroup's cpuset");
    }
    if let Some(m) = r.memory {
        let (why, by_limits) = memory_why(m, lim);
        reasons.push(format!("memory locking ({why})"));
        if by_limits {
            ulimit.push("-l unlimited".to_string());
            limits_d.push("memlock unlimited".to_string());
            caps.push("cap_ipc_lock");
        }
    }
    if reasons.is_empty() {
        return None;
    }
    let mut hints = Vec::new();
    if !ulimit.is_empty() {
        let d: Vec<String> = limits_d.iter().map(|l| format!("`@GROUP - {l}`")).collect();
        hints.push(format!(
            "`ulimit {}` in the shell that starts cangate (up to the hard limits, which \
             /etc/security/limits.d/ sets: {}), or `setcap {}+ep` on the cangate binary",
            ulimit.join(" "),
            and_list(&d),
            caps.join(",")
        ));
    }
    hints.extend(other.iter().map(ToString::to_string));
    hints.push("`enabled = false` in [gateway.realtime] turns the setup off".into());
    Some(Explanation {
        reason: and_list(&reasons),
        hint: hints.join("; or "),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An ordinary user's process: no capabilities, RLIMIT_RTPRIO 0, 8 MiB of memlock.
    const USER: Limits = Limits {
        root: false,
        cap_sys_nice: false,
        cap_ipc_lock: false,
        rtprio: Some(0),
        memlock: Some(8 << 20),
    };

    fn refused_everywhere() -> Refused {
        Refused {
            sched: vec![
                ("control", 50, Errno::EPERM),
                ("rx", 50, Errno::EPERM),
                ("sim", 50, Errno::EPERM),
            ],
            affinity: vec![],
            memory: may_lock_memory(&USER).err(),
            cpus: None,
        }
    }

    #[test]
    fn memory_is_locked_only_where_no_later_allocation_can_be_refused_for_it() {
        assert_eq!(
            may_lock_memory(&USER),
            Err(MemoryRefused::FiniteLimit(8 << 20))
        );
        let zero = Limits {
            memlock: Some(0),
            ..USER
        };
        assert_eq!(may_lock_memory(&zero), Err(MemoryRefused::FiniteLimit(0)));
        let unlimited = Limits {
            memlock: None,
            ..USER
        };
        assert_eq!(may_lock_memory(&unlimited), Ok(()));
        let cap = Limits {
            cap_ipc_lock: true,
            ..USER
        };
        assert_eq!(may_lock_memory(&cap), Ok(()));
        // Refused although allowed: the kernel's word, nothing to raise.
        let r = Refused {
            memory: Some(MemoryRefused::Errno(Errno::EAGAIN)),
            ..Refused::default()
        };
        let e = explain(&r, &cap).expect("refused");
        assert!(
            e.reason.starts_with("memory locking (EAGAIN"),
            "{}",
            e.reason
        );
        assert!(!e.hint.contains("ulimit"), "{}", e.hint);
    }

    #[test]
    fn an_ordinary_user_is_told_which_limits_to_raise() {
        let e = explain(&refused_everywhere(), &USER).expect("refused");
        assert_eq!(
            e.reason,
            "SCHED_FIFO priority 50 for the control, rx and sim threads (EPERM: not root, no \
             CAP_SYS_NICE, and RLIMIT_RTPRIO is 0, below 50) and memory locking (not tried: no \
             CAP_IPC_LOCK, and RLIMIT_MEMLOCK is 8192 KiB, not unlimited: every later \
             allocation would count against it, and one beyond it would fail mid-run)"
        );
        assert_eq!(
            e.hint,
            "`ulimit -r 50 -l unlimited` in the shell that starts cangate (up to the hard \
             limits, which /etc/security/limits.d/ sets: `@GROUP - rtprio 50` and `@GROUP - \
             memlock unlimited`), or `setcap cap_sys_nice,cap_ipc_lock+ep` on the cangate \
             binary; or `enabled = false` in [gateway.realtime] turns the setup off"
        );
        let line = e.line(false);
        assert!(!line.contains('\n'), "one line: {line}");
        assert!(
            line.starts_with("real-time: not applied: SCHED_FIFO"),
            "{line}"
        );
        assert!(line.ends_with("; the run goes on without it"), "{line}");
        assert!(
            e.line(true)
                .ends_with("the run ends before anything is sent")
        );
    }

    #[test]
    fn a_limit_below_the_priority_asks_for_the_highest_one_needed() {
        let lim = Limits {
            rtprio: Some(40),
            memlock: None,
            ..USER
        };
        let r = Refused {
            sched: vec![("control", 50, Errno::EPERM), ("rx", 60, Errno::EPERM)],
            ..Refused::default()
        };
        let e = explain(&r, &lim).expect("refused");
        assert_eq!(
            e.reason,
            "SCHED_FIFO for the control 50 and rx 60 threads (EPERM: not root, no CAP_SYS_NICE, \
             and RLIMIT_RTPRIO is 40, below 60)"
        );
        assert!(e.hint.starts_with("`ulimit -r 60` "), "{}", e.hint);
        assert!(e.hint.contains("`setcap cap_sys_nice+ep`"), "{}", e.hint);
        assert!(!e.hint.contains("memlock"), "{}", e.hint);
    }

    #[test]
    fn a_refusal_the_limits_do_not_explain_points_at_the_cgroup() {
        let root = Limits {
            root: true,
            cap_sys_nice: true,
            cap_ipc_lock: true,
            ..USER
        };
        let r = Refused {
            sched: vec![("control", 50, Errno::EPERM)],
            ..Refused::default()
        };
        let e = explain(&r, &root).expect("refused");
        assert!(e.reason.contains("cpu.rt_runtime_us"), "{}", e.reason);
        assert!(!e.hint.contains("ulimit"), "{}", e.hint);
        assert!(e.hint.contains("real-time budget"), "{}", e.hint);
    }

    #[test]
    fn a_container_root_without_capabilities_is_named_as_such() {
        let lim = Limits { root: true, ..USER };
        let e = explain(&refused_everywhere(), &lim).expect("refused");
        assert!(
            e.reason.contains("root without CAP_SYS_NICE")
                && e.reason.contains("root without CAP_IPC_LOCK"),
            "{}",
            e.reason
        );
    }

    #[test]
    fn nothing_refused_needs_no_explanation() {
        assert_eq!(explain(&Refused::default(), &USER), None);
    }

    #[test]
    fn status_gives_the_effective_user_and_capabilities() {
        let text = "Name:\tcangate\nUid:\t1000\t0\t0\t0\nGid:\t100\t100\t100\t100\n\
                    CapInh:\t0000000000000000\nCapEff:\t0000000000804000\n";
        let (euid, caps) = parse_status(text);
        assert_eq!(euid, Some(0));
        let caps = caps.expect("caps");
        assert_ne!(caps & (1 << CAP_SYS_NICE), 0);
        assert_ne!(caps & (1 << CAP_IPC_LOCK), 0);
        assert_eq!(parse_status("garbage"), (None, None));
        assert_eq!(parse_status("Uid:\tx\nCapEff:\tzz\n"), (None, None));
    }

    #[test]
    fn cpu_lists_round_trip_and_bad_ones_are_refused() {
        assert_eq!(
            parse_cpu_list("0-3,6,8-9\n"),
            Some(vec![0, 1, 2, 3, 6, 8, 9])
        );
        assert_eq!(fmt_cpus(&[0, 1, 2, 3, 6, 8, 9]), "0-3,6,8-9");
        assert_eq!(parse_cpu_list("0"), Some(vec![0]));
        assert_eq!(fmt_cpus(&[]), "none");
        for bad in ["3-1", "a", "0-", "-1", "0-99999"] {
            assert_eq!(parse_cpu_list(bad), None, "{bad}");
        }
    }

    #[test]
    fn cpus_are_checked_against_the_machine_and_the_affinity() {
        assert_eq!(check_cpus(&[1], Some(&[0, 1]), &[0, 1]), Ok(()));
        assert_eq!(
            check_cpus(&[1, 5, 7], Some(&[0, 1]), &[0, 1]),
            Err(
                "gateway.realtime.cpus: CPUs 5,7 are not on this machine (its CPUs online: 0-1)"
                    .into()
            )
        );
        assert_eq!(
            check_cpus(&[0, 1], Some(&[0, 1, 2, 3]), &[2, 3]),
            Err(
                "gateway.realtime.cpus: CPUs 0-1 are not among the CPUs this process may run \
                 on (2-3; taskset or the cgroup's cpuset decides)"
                    .into()
            )
        );
        // Online unknown: the affinity alone decides.
        assert!(check_cpus(&[9], None, &[0, 1]).is_err());
    }
}
