//! The import layering of `docs/ARCHITECTURE.md` ("Layers"), enforced: every `crate::X` path
//! in `src/` is checked against the layer order
//!
//! `joints, clock, exit, files, can, dbc, model ← control, fusion, safety, devices, sim, record ←
//! config ← gateway ← engine, report ← harness, app`
//!
//! A module may use modules of its own group or of groups to its left, never to its right;
//! nothing in the library uses `app` or `harness` except themselves (tests and benches do, and
//! so do the unit-test files inside `src/`); and neither `gateway` nor `engine` uses `sim`.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

const GROUPS: &[&[&str]] = &[
    &["joints", "clock", "exit", "files", "can", "dbc", "model"],
    &["control", "fusion", "safety", "devices", "sim", "record"],
    &["config"],
    &["gateway"],
    &["engine", "report"],
    &["harness", "app"],
];

/// Known edges that break the order, each with what removes it. The test fails when one of
/// them is gone (take it off the list) as well as when a new one appears.
const KNOWN: &[(&str, &str, &str)] = &[];

/// Edges the order would allow but the design forbids: the gateway core and the engine never
/// build or name the simulated robot; the composition root (`app`) attaches it.
const FORBIDDEN: &[(&str, &str)] = &[("gateway", "sim"), ("engine", "sim")];

fn group(module: &str) -> Option<usize> {
    GROUPS.iter().position(|g| g.contains(&module))
}

fn rs_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).expect("read src").flatten() {
        let p = e.path();
        if p.is_dir() {
            rs_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Unit-test files (`tests.rs`, `*_tests.rs`, `proptests.rs`) are test code: they may use the
/// harness, like the integration tests.
fn is_test_file(f: &Path) -> bool {
    let name = f.file_name().and_then(|n| n.to_str()).unwrap_or("");
    name == "tests.rs" || name == "proptests.rs" || name.ends_with("_tests.rs")
}

/// The top-level module a file belongs to (`src/gateway/estimate.rs` → `gateway`).
fn module_of(src: &Path, file: &Path) -> Option<String> {
    let rel = file.strip_prefix(src).ok()?;
    let first = rel.components().next()?.as_os_str().to_str()?;
    Some(first.trim_end_matches(".rs").to_string())
}

/// Every `crate::name` in the code (comments and strings are skipped crudely: a line whose
/// first non-space characters are `//` is a comment).
fn crate_refs(text: &str) -> BTreeSet<String> {
    let mut refs = BTreeSet::new();
    for line in text.lines() {
        let code = line.trim_start();
        if code.starts_with("//") {
            continue;
        }
        let code = code.split(" //").next().unwrap_or(code);
        let mut rest = code;
        while let Some(i) = rest.find("crate::") {
            let after = &rest[i + "crate::".len()..];
            let name: String = after
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            if !name.is_empty() {
                refs.insert(name);
            }
            rest = after;
        }
    }
    refs
}

/// Every (from, to) edge of the library that breaks the order.
fn violations() -> BTreeSet<(String, String)> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rs_files(&src, &mut files);
    let mut bad = BTreeSet::new();
    for f in files {
        let Some(from) = module_of(&src, &f) else {
            continue;
        };
        if from == "main" || from == "lib" || is_test_file(&f) {
            continue;
        }
        let text = std::fs::read_to_string(&f).expect("read");
        let gf =
            group(&from).unwrap_or_else(|| panic!("{}: module `{from}` has no layer", f.display()));
        for to in crate_refs(&text) {
            if to == from {
                continue;
            }
            let gt =
                group(&to).unwrap_or_else(|| panic!("{}: `crate::{to}` has no layer", f.display()));
            let upward = gt > gf;
            let into_top = (to == "app" || to == "harness") && from != to;
            let forbidden = FORBIDDEN.contains(&(from.as_str(), to.as_str()));
            if upward || into_top || forbidden {
                bad.insert((from.clone(), to));
            }
        }
    }
    bad
}

#[test]
fn no_module_imports_one_to_its_right() {
    let found = violations();
    let known: BTreeSet<(String, String)> = KNOWN
        .iter()
        .map(|(a, b, _)| (a.to_string(), b.to_string()))
        .collect();
    let new: Vec<_> = found.difference(&known).collect();
    assert!(new.is_empty(), "imports against the layer order: {new:?}");
    let gone: Vec<_> = known.difference(&found).collect();
    assert!(gone.is_empty(), "fixed, take them off KNOWN: {gone:?}");
}

#[test]
fn the_checker_sees_an_upward_import() {
    // The checker itself: a reference found in code counts, one in a comment does not.
    let refs = crate_refs(
        "use crate::engine::Engine;\n// crate::app is fine here\nlet x = crate::gateway::Input::Tick; // crate::harness",
    );
    assert_eq!(
        refs.into_iter().collect::<Vec<_>>(),
        vec!["engine".to_string(), "gateway".to_string()]
    );
    assert!(group("gateway") > group("config"));
}
