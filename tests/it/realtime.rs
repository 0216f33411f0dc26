//! `[gateway.realtime]` under `cangate run`: the summary's `realtime` says what each thread
//! that keeps time got, and that agrees with what the kernel shows of the running process
//! (`/proc/PID/task/TID/stat` and `status`, `/proc/PID/status`'s `VmLck`), and with what this
//! test's own process is allowed to do (its capabilities and rlimits, which the child
//! inherits). Nothing here is a hard-coded outcome of the machine it runs on.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");

/// A thread of the child as the kernel has it.
#[derive(Debug, Clone, PartialEq)]
struct Seen {
    policy: &'static str,
    priority: i64,
    cpus: String,
}

/// One look at the child: its threads by name, and its locked memory, kB.
#[derive(Debug, Clone, Default)]
struct Look {
    threads: BTreeMap<String, Seen>,
    locked_kb: u64,
}

fn policy_name(n: i64) -> &'static str {
    match n {
        0 => "other",
        1 => "fifo",
        2 => "rr",
        3 => "batch",
        5 => "idle",
        6 => "deadline",
        _ => "unknown",
    }
}

/// A `Key:\tvalue` line of a `/proc/.../status` text.
fn status_field<'a>(text: &'a str, key: &str) -> Option<&'a str> {
    text.lines()
        .find_map(|l| l.strip_prefix(key))
        .map(str::trim)
}

fn look(pid: u32) -> Option<Look> {
    let mut out = Look::default();
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    out.locked_kb = status_field(&status, "VmLck:")?
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    for e in std::fs::read_dir(format!("/proc/{pid}/task"))
        .ok()?
        .flatten()
    {
        let dir = e.path();
        let (Ok(stat), Ok(status)) = (
            std::fs::read_to_string(dir.join("stat")),
            std::fs::read_to_string(dir.join("status")),
        ) else {
            continue;
        };
        // `TID (COMM) STATE ...`: the fields after the name, the state first (field 3);
        // rt_priority is field 40, policy field 41 (proc(5)).
        let Some((head, rest)) = stat.rsplit_once(')') else {
            continue;
        };
        let name = head.split_once('(').map_or("", |(_, n)| n).to_string();
        let f: Vec<&str> = rest.split_whitespace().collect();
        let num = |i: usize| f.get(i - 3).and_then(|v| v.parse::<i64>().ok());
        let (Some(priority), Some(policy)) = (num(40), num(41)) else {
            continue;
        };
        let cpus = status_field(&status, "Cpus_allowed_list:")
            .unwrap_or("")
            .to_string();
        out.threads.insert(
            name,
            Seen {
                policy: policy_name(policy),
                priority,
                cpus,
            },
        );
    }
    Some(out)
}

/// What this test's process may do, which its child inherits: SCHED_FIFO at `priority`, and
/// locking all of its memory; `with_caps: false`: by its rlimits alone (a child that changes
/// its user loses the capabilities, not the rlimits).
fn allowed(priority: u64, with_caps: bool) -> (bool, bool) {
    let status = std::fs::read_to_string("/proc/self/status").expect("status");
    let caps = status_field(&status, "CapEff:")
        .and_then(|v| u64::from_str_radix(v, 16).ok())
        .filter(|_| with_caps)
        .unwrap_or(0);
    let limits = std::fs::read_to_string("/proc/self/limits").expect("limits");
    let soft = |name: &str| {
        let line = limits.lines().find(|l| l.starts_with(name)).expect(name);
        let v = line[name.len()..].split_whitespace().next().unwrap_or("0");
        if v == "unlimited" {
            u64::MAX
        } else {
            v.parse().unwrap_or(0)
        }
    };
    const CAP_IPC_LOCK: u64 = 14;
    const CAP_SYS_NICE: u64 = 23;
    let fifo = caps & (1 << CAP_SYS_NICE) != 0 || soft("Max realtime priority") >= priority;
    // Without the capability, `mlockall(MCL_CURRENT)` needs a limit above all that the
    // process maps; only "unlimited" is sure to be.
    let lock = caps & (1 << CAP_IPC_LOCK) != 0 || soft("Max locked memory") == u64::MAX;
    (fifo, lock)
}

/// How this test's own thread is scheduled (what the child inherits when nothing is applied).
fn own_policy() -> Seen {
    let stat = std::fs::read_to_string("/proc/thread-self/stat").expect("stat");
    let rest = stat.rsplit_once(')').expect("stat").1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let num = |i: usize| f[i - 3].parse::<i64>().expect("number");
    Seen {
        policy: policy_name(num(41)),
        priority: num(40),
        cpus: String::new(),
    }
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cangate-it-rt-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("dir");
    d
}

/// `config/gateway.toml` with `from` replaced by `to`, written into `dir` (the DBC path made
/// absolute).
fn edited_config(dir: &Path, from: &str, to: &str) -> PathBuf {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(repo.join("config/gateway.toml")).expect("config");
    assert!(text.contains(from), "gateway.toml has no {from:?}");
    let dbc = repo.join("dbc/robot.dbc");
    let text = text.replace(from, to).replace(
        "dbc = [\"../dbc/robot.dbc\"]",
        &format!("dbc = [{:?}]", dbc.display().to_string()),
    );
    let p = dir.join("gateway.toml");
    std::fs::write(&p, text).expect("write");
    p
}

/// A finished `cangate run`: the summary's `realtime`, its stderr, and the last look at the
/// running process in which its three real-time threads were all there.
struct Ran {
    realtime: serde_json::Value,
    stderr: String,
    look: Look,
}

/// Runs `cangate run` on `config` for a second and a half, looking at its threads meanwhile;
/// `prefix` goes before the binary (e.g. `setpriv ...`).
fn run(config: &Path, dir: &Path, prefix: &[&str]) -> Ran {
    let json = dir.join("summary.json");
    let _ = std::fs::remove_file(&json);
    let (program, pre) = match prefix.split_first() {
        Some((p, rest)) => (*p, rest.to_vec()),
        None => (CANGATE, Vec::new()),
    };
    let mut cmd = Command::new(program);
    cmd.args(pre);
    if !prefix.is_empty() {
        cmd.arg(CANGATE);
    }
    let child = cmd
        .args(["run", "--no-record", "--duration", "1.5", "--spin-us", "0"])
        .arg("--config")
        .arg(config)
        .arg("--summary-json")
        .arg(&json)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cangate run");
    let pid = child.id();
    let mut last = None;
    let until = Instant::now() + Duration::from_secs(60);
    // Until the process is gone (its /proc entry too): every 50 ms, keep the look that had
    // the three threads. The control thread applies its setting as it starts, so a look
    // taken 200 ms after it appeared shows the setting.
    let mut control_since = None;
    while Instant::now() < until {
        let Some(l) = look(pid) else { break };
        let all = ["control", "cangate-rx", "sim"]
            .iter()
            .all(|n| l.threads.contains_key(*n));
        match (all, control_since) {
            (true, None) => control_since = Some(Instant::now()),
            (true, Some(t)) if t.elapsed() > Duration::from_millis(200) => last = Some(l),
            _ => {}
        }
        // A zombie (exited, not yet waited for) has no threads left to look at.
        if std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
            s.rsplit_once(')')
                .is_some_and(|(_, r)| r.trim_start().starts_with('Z'))
        }) {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().expect("wait");
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    let summary: serde_json::Value = serde_json::from_slice(
        &std::fs::read(&json).unwrap_or_else(|e| panic!("no summary ({e}): {stderr}")),
    )
    .expect("json");
    let look = last.unwrap_or_else(|| panic!("never saw the three threads running: {stderr}"));
    Ran {
        realtime: summary["realtime"].clone(),
        stderr,
        look,
    }
}

/// The summary's threads by role, each checked against what the kernel showed of it.
fn threads_agree_with_the_kernel(r: &Ran) -> BTreeMap<String, Seen> {
    let mut out = BTreeMap::new();
    let list = r.realtime["threads"].as_array().expect("threads");
    for t in list {
        let role = t["thread"].as_str().expect("thread").to_string();
        let comm = match role.as_str() {
            "control" => "control",
            "rx" => "cangate-rx",
            "sim" => "sim",
            other => panic!("unexpected thread {other}"),
        };
        let seen = r.look.threads.get(comm).expect("seen").clone();
        let cpus: Vec<usize> = t["cpus"]
            .as_array()
            .expect("cpus")
            .iter()
            .map(|c| c.as_u64().expect("cpu") as usize)
            .collect();
        assert_eq!(t["policy"], seen.policy, "{role}: {t} vs {seen:?}");
        assert_eq!(t["priority"], seen.priority, "{role}: {t} vs {seen:?}");
        assert_eq!(
            cangate::app::realtime::fmt_cpus(&cpus),
            seen.cpus,
            "{role}: {t} vs {seen:?}"
        );
        out.insert(role, seen);
    }
    let roles: Vec<&String> = out.keys().collect();
    assert_eq!(roles, ["control", "rx", "sim"], "{}", r.realtime);
    assert_eq!(
        r.realtime["memory_locked"],
        r.look.locked_kb > 0,
        "VmLck {} kB: {}",
        r.look.locked_kb,
        r.realtime
    );
    out
}

#[test]
fn the_default_setup_is_applied_as_far_as_the_process_may_and_says_so() {
    let dir = scratch("default");
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    let r = run(&config, &dir, &[]);
    let threads = threads_agree_with_the_kernel(&r);
    let (fifo, lock) = allowed(50, true);
    assert_eq!(r.realtime["enabled"], true, "{}", r.realtime);
    for (role, seen) in &threads {
        if fifo {
            assert_eq!((seen.policy, seen.priority), ("fifo", 50), "{role}");
        } else {
            assert_ne!(seen.policy, "fifo", "{role}");
        }
    }
    assert_eq!(r.realtime["memory_locked"], lock, "{}", r.realtime);
    assert_eq!(r.realtime["applied"], fifo && lock, "{}", r.realtime);
    let lines = r.stderr.matches("real-time: not applied").count();
    if fifo && lock {
        assert_eq!(r.realtime["reason"], serde_json::Value::Null);
        assert_eq!(lines, 0, "{}", r.stderr);
    } else {
        assert!(r.realtime["reason"].is_string(), "{}", r.realtime);
        assert_eq!(lines, 1, "{}", r.stderr);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn enabled_false_applies_nothing_and_reports_it() {
    let dir = scratch("off");
    let config = edited_config(
        &dir,
        "enabled = true                       # false: apply nothing",
        "enabled = false",
    );
    let r = run(&config, &dir, &[]);
    let threads = threads_agree_with_the_kernel(&r);
    let own = own_policy();
    for (role, seen) in &threads {
        assert_eq!(
            (seen.policy, seen.priority),
            (own.policy, own.priority),
            "{role}"
        );
    }
    assert_eq!(r.realtime["enabled"], false, "{}", r.realtime);
    assert_eq!(r.realtime["applied"], false, "{}", r.realtime);
    assert_eq!(r.realtime["memory_locked"], false, "{}", r.realtime);
    assert_eq!(r.look.locked_kb, 0);
    let reason = r.realtime["reason"].as_str().expect("reason");
    assert!(reason.contains("enabled = false"), "{reason}");
    assert!(!r.stderr.contains("real-time:"), "{}", r.stderr);
    let _ = std::fs::remove_dir_all(&dir);
}

/// As root, the same run as the user `nobody` (`setpriv`, which drops the capabilities with
/// the user): SCHED_FIFO and the memory lock are refused unless the inherited rlimits allow
/// them, the run goes on, and one line on stderr says what was not applied and how to allow
/// it. Skipped (with a note) when not root or when `nobody` cannot run the binary here.
#[test]
fn as_an_ordinary_user_the_run_goes_on_and_one_line_says_why() {
    let setpriv = [
        "setpriv",
        "--reuid=65534",
        "--regid=65534",
        "--clear-groups",
        "--",
    ];
    let dir = scratch("nobody");
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    let can_run = Command::new(setpriv[0])
        .args(&setpriv[1..])
        .arg(CANGATE)
        .arg("check")
        .arg("--config")
        .arg(&config)
        .output()
        .is_ok_and(|o| o.status.success());
    let root = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| status_field(&s, "Uid:").map(|u| u.split_whitespace().nth(1) == Some("0")))
        .unwrap_or(false);
    if !root || !can_run {
        eprintln!("skipped: needs root and setpriv, and `nobody` able to run {CANGATE}");
        return;
    }
    // The summary is written by `nobody`.
    let mut perm = std::fs::metadata(&dir).expect("dir").permissions();
    std::os::unix::fs::PermissionsExt::set_mode(&mut perm, 0o777);
    std::fs::set_permissions(&dir, perm).expect("chmod");
    let r = run(&config, &dir, &setpriv);
    let threads = threads_agree_with_the_kernel(&r);
    let (fifo, lock) = allowed(50, false);
    for (role, seen) in &threads {
        assert_eq!(seen.policy == "fifo", fifo, "{role}: {seen:?}");
    }
    assert_eq!(r.realtime["memory_locked"], lock, "{}", r.realtime);
    assert_eq!(r.realtime["applied"], fifo && lock, "{}", r.realtime);
    let lines: Vec<&str> = r
        .stderr
        .lines()
        .filter(|l| l.contains("real-time:"))
        .collect();
    if fifo && lock {
        assert!(lines.is_empty(), "{}", r.stderr);
        return;
    }
    assert_eq!(lines.len(), 1, "{}", r.stderr);
    let line = lines[0];
    assert!(line.starts_with("real-time: not applied: "), "{line}");
    assert!(line.contains("; to allow it: `ulimit "), "{line}");
    assert!(line.ends_with("; the run goes on without it"), "{line}");
    if !fifo {
        assert!(line.contains("(EPERM: not root, no CAP_SYS_NICE"), "{line}");
    }
    if !lock {
        assert!(line.contains("memory locking ("), "{line}");
    }
    let reason = r.realtime["reason"].as_str().expect("reason");
    assert!(line.contains(reason), "{reason} / {line}");
    let _ = std::fs::remove_dir_all(&dir);
}
