//! CiA 402 drives end to end: the shipped `config/examples/canopen6.toml` passes `check` with
//! the bus load of its RPDOs, SYNC and TPDOs (and is refused at rates the bus cannot carry),
//! and runs its demo on the simulated CiA 402 drives with no stop; an EMCY during the run
//! stops it with the standard code's name.

use std::path::{Path, PathBuf};

use cangate::config::check::check;
use cangate::config::{self, Loaded};
use cangate::gateway::Phase;
use cangate::gateway::describe::{Names, describe};
use cangate::harness::lockstep::Lockstep;

const EXAMPLE: &str = "config/examples/canopen6.toml";

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// The example with `edits` made to its text.
fn edited(edits: &[(&str, &str)]) -> Loaded {
    let mut text = std::fs::read_to_string(repo(EXAMPLE)).expect("example");
    for (from, to) in edits {
        assert!(text.contains(from), "the example has no `{from}`");
        text = text.replace(from, to);
    }
    config::parse(&text, &repo(EXAMPLE)).expect("config")
}

#[test]
fn check_counts_rpdos_sync_and_tpdos_and_refuses_what_does_not_fit() {
    let r = check(&edited(&[]));
    assert!(r.ok(), "{:?}", r.problems);
    let bus = &r.loads[0];
    let names: Vec<&str> = bus.items.iter().map(|i| i.message.as_str()).collect();
    for want in [
        "cia402 EPOS4 node 1 csp command",
        "cia402 EPOS4 node 6 csp reply",
        "CANopen SYNC",
        "CANopen gateway heartbeat",
    ] {
        assert!(names.contains(&want), "{want} not in {names:?}");
    }
    // One SYNC per bus, not one per drive.
    assert_eq!(names.iter().filter(|n| **n == "CANopen SYNC").count(), 1);
    // The digest's budget (docs/drives.md): 6 CSP axes are 59-72 % at 500 Hz and 119-144 % at
    // 1 kHz, nominal to worst-case stuffing; check gives the worst case.
    assert!((0.55..=0.60).contains(&bus.load), "400 Hz: {}", bus.load);
    for (rate, lo, hi) in [("500.0", 0.70, 0.725), ("1000.0", 1.40, 1.45)] {
        let r = check(&edited(&[(
            "control_rate_hz = 400.0",
            &format!("control_rate_hz = {rate}"),
        )]));
        assert!(
            (lo..=hi).contains(&r.loads[0].load),
            "{rate} Hz: {}",
            r.loads[0].load
        );
        let all: Vec<String> = r.problems.iter().map(ToString::to_string).collect();
        assert!(
            all.iter().any(|p| p.contains("above the 70 % budget")),
            "{rate} Hz: {all:?}"
        );
    }
}

#[test]
fn the_canopen6_example_runs_its_demo() {
    let cfg = config::load(&repo(EXAMPLE)).expect("config");
    let mut b = Lockstep::new(&cfg, 3, &[]).expect("lockstep");
    assert!(b.run_until_running(5.0), "the drives never enabled");
    b.run(15.0);
    assert_eq!(b.gw().phase(), Phase::Done);
    assert!(
        b.gw().supervisor().stops().is_empty(),
        "{:?}",
        b.gw().supervisor().stops()
    );
    let m = b.gw().metrics();
    for (j, e) in m.tracking_max[..6].iter().enumerate() {
        assert!(*e < 0.06, "joint {j} tracked within {e} rad");
    }
}

#[test]
fn an_emcy_during_the_run_stops_it_with_the_codes_name() {
    let cfg = edited(&[]);
    let mut b = Lockstep::new(&cfg, 3, &["drivefault:joint2:OverCurrent@3"]).expect("lockstep");
    b.run(4.0);
    let joints: Vec<String> = cfg.file.joints.iter().map(|j| j.name.clone()).collect();
    let buses: Vec<String> = cfg.file.buses.iter().map(|b| b.name.clone()).collect();
    let stop = *b.gw().supervisor().stops().first().expect("a stop");
    let names = Names {
        dev: b.gw().devices(),
        joints: &joints,
        buses: &buses,
    };
    let text = describe(&stop.cause, &names).text;
    assert!(text.contains("shoulder_lift"), "{text}");
    assert!(text.contains("continuous over-current"), "{text}");
}
