//! The fuzzing harnesses on the stable toolchain (docs/ARCHITECTURE.md, "Fuzzing"): every file
//! of the saved corpus (`tests/fixtures/fuzz/<target>/`) replayed through the same harness
//! functions the cargo-fuzz targets call, and a bounded proptest per target that mutates the
//! saved inputs (bit flips, byte overwrites, insertions, deletions, truncations and splices of
//! two inputs). Each input must come back without a panic.

#[path = "../../fuzz/src/lib.rs"]
mod harness;

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::PathBuf;
use std::sync::OnceLock;

use proptest::prelude::*;
use proptest::sample::Index;

/// Saved inputs: (file name, bytes).
type Corpus = Vec<(String, Vec<u8>)>;

/// The saved corpus of `target`, sorted by file name.
fn load_corpus(target: &str) -> Corpus {
    let dir: PathBuf = harness::repo_root()
        .join("tests/fixtures/fuzz")
        .join(target);
    let mut files: Corpus = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .flatten()
        .filter(|e| e.path().is_file())
        .map(|e| {
            let data = std::fs::read(e.path()).expect("read corpus file");
            (e.file_name().to_string_lossy().into_owned(), data)
        })
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{}: no saved corpus", dir.display());
    files
}

/// The corpus of `target`, read once per test binary.
fn corpus(target: &str) -> &'static [(String, Vec<u8>)] {
    static ALL: OnceLock<Vec<(String, Corpus)>> = OnceLock::new();
    let all = ALL.get_or_init(|| {
        harness::TARGETS
            .iter()
            .map(|t| (t.to_string(), load_corpus(t)))
            .collect()
    });
    &all.iter()
        .find(|(t, _)| t == target)
        .unwrap_or_else(|| panic!("unknown fuzz target {target}"))
        .1
}

/// Runs `target` on `data`; a panic fails with `what` named.
fn must_not_panic(target: &str, what: &str, data: &[u8]) {
    let r = catch_unwind(AssertUnwindSafe(|| harness::run(target, data)));
    assert!(
        r.is_ok(),
        "fuzz target {target} panicked on {what} ({} bytes)",
        data.len()
    );
}

fn replay(target: &str) {
    for (name, data) in corpus(target) {
        must_not_panic(
            target,
            &format!("tests/fixtures/fuzz/{target}/{name}"),
            data,
        );
    }
}

#[test]
fn every_target_has_a_fuzz_target_file_and_a_corpus() {
    let root = harness::repo_root();
    for t in harness::TARGETS {
        let src = root.join("fuzz/fuzz_targets").join(format!("{t}.rs"));
        let text = std::fs::read_to_string(&src).unwrap_or_else(|e| panic!("{t}: {e}"));
        assert!(
            text.contains(&format!("cangate_fuzz::{t}(data)")),
            "{}: does not call the shared harness cangate_fuzz::{t}",
            src.display()
        );
        let files = corpus(t);
        let bytes: usize = files.iter().map(|(_, d)| d.len()).sum();
        assert!(
            files.len() <= 150 && bytes <= 500 * 1024,
            "{t}: the saved corpus is {} files, {bytes} bytes (at most 150 and 500 KiB)",
            files.len()
        );
    }
}

#[test]
fn replay_dbc() {
    replay("dbc");
}

#[test]
fn replay_candump() {
    replay("candump");
}

#[test]
fn replay_mcap() {
    replay("mcap");
}

#[test]
fn replay_config() {
    replay("config");
}

#[test]
fn replay_urdf() {
    replay("urdf");
}

#[test]
fn replay_device_frame() {
    replay("device_frame");
}

/// One change to an input. Positions are [`Index`]es into the input as it is when the change
/// is applied.
#[derive(Clone, Debug)]
enum Mutation {
    FlipBit(Index, u8),
    Overwrite(Index, u8),
    Insert(Index, Vec<u8>),
    Delete(Index, u8),
    Truncate(Index),
    /// Keep this input up to the first index, then another input from the second index on.
    Splice(Index, Index, Index),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        3 => (any::<Index>(), 0u8..8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        2 => (any::<Index>(), any::<u8>()).prop_map(|(i, b)| Mutation::Overwrite(i, b)),
        1 => (any::<Index>(), prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(i, v)| Mutation::Insert(i, v)),
        1 => (any::<Index>(), 1u8..64).prop_map(|(i, n)| Mutation::Delete(i, n)),
        1 => any::<Index>().prop_map(Mutation::Truncate),
        1 => (any::<Index>(), any::<Index>(), any::<Index>())
            .prop_map(|(a, o, b)| Mutation::Splice(a, o, b)),
    ]
}

/// `seed` of `files` with `changes` applied in order.
fn mutate(files: &[(String, Vec<u8>)], seed: Index, changes: &[Mutation]) -> Vec<u8> {
    let mut d = files[seed.index(files.len())].1.clone();
    let at = |i: &Index, len: usize| if len == 0 { 0 } else { i.index(len + 1) };
    for c in changes {
        match c {
            Mutation::FlipBit(i, b) if !d.is_empty() => {
                let k = i.index(d.len());
                d[k] ^= 1 << b;
            }
            Mutation::Overwrite(i, v) if !d.is_empty() => {
                let k = i.index(d.len());
                d[k] = *v;
            }
            Mutation::Insert(i, v) => {
                let k = at(i, d.len());
                d.splice(k..k, v.iter().copied());
            }
            Mutation::Delete(i, n) if !d.is_empty() => {
                let k = i.index(d.len());
                let end = (k + usize::from(*n)).min(d.len());
                d.drain(k..end);
            }
            Mutation::Truncate(i) => d.truncate(at(i, d.len())),
            Mutation::Splice(a, o, b) => {
                let other = &files[o.index(files.len())].1;
                let k = at(a, d.len());
                d.truncate(k);
                d.extend_from_slice(&other[at(b, other.len())..]);
            }
            _ => {}
        }
    }
    d
}

fn mutated(target: &'static str) -> impl Strategy<Value = Vec<u8>> {
    (any::<Index>(), prop::collection::vec(mutation(), 1..6))
        .prop_map(move |(seed, changes)| mutate(corpus(target), seed, &changes))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn mutated_dbc(data in mutated("dbc")) {
        must_not_panic("dbc", "a mutated input", &data);
    }

    #[test]
    fn mutated_candump(data in mutated("candump")) {
        must_not_panic("candump", "a mutated input", &data);
    }

    #[test]
    fn mutated_mcap(data in mutated("mcap")) {
        must_not_panic("mcap", "a mutated input", &data);
    }

    #[test]
    fn mutated_config(data in mutated("config")) {
        must_not_panic("config", "a mutated input", &data);
    }

    #[test]
    fn mutated_urdf(data in mutated("urdf")) {
        must_not_panic("urdf", "a mutated input", &data);
    }

    #[test]
    fn mutated_device_frame(data in mutated("device_frame")) {
        must_not_panic("device_frame", "a mutated input", &data);
    }
}
