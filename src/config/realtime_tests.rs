//! `[gateway.realtime]`: its defaults, and the validation's messages naming each key.

use std::path::Path;

use super::*;

fn gateway_toml() -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{e}"))
}

/// The shipped table with its keys replaced by `table` (the rest of the file as shipped).
fn with_table(table: &str) -> String {
    let text = gateway_toml();
    let start = text
        .find("[gateway.realtime]\n")
        .expect("gateway.toml has the table");
    let end = start
        + text[start..]
            .find("\n\n")
            .expect("the table ends with a blank line");
    format!(
        "{}[gateway.realtime]\n{table}{}",
        &text[..start],
        &text[end..]
    )
}

/// Without the table at all (the `[gateway]` section as older files have it).
fn without_table() -> String {
    with_table("").replace("[gateway.realtime]\n", "")
}

fn validated(text: &str) -> Result<Config, Vec<String>> {
    let l = parse(text, Path::new("rt.toml")).map_err(|e| vec![e.to_string()])?;
    validate(&l).map_err(|list| list.iter().map(ToString::to_string).collect())
}

fn problems(table: &str) -> Vec<String> {
    validated(&with_table(table)).err().unwrap_or_default()
}

const DEFAULTS: Realtime = Realtime {
    priority: 50,
    rx_priority: 50,
    lock_memory: true,
    cpus: None,
    required: false,
};

#[test]
fn the_defaults_with_or_without_the_table_are_the_documented_ones() {
    for text in [gateway_toml(), without_table(), with_table("")] {
        let c = validated(&text).unwrap_or_else(|e| panic!("{e:#?}"));
        assert_eq!(c.realtime, Some(DEFAULTS));
    }
    // The shipped files write the defaults out.
    for name in [
        "vcan.toml",
        "examples/arm6-fd.toml",
        "examples/arm6-classic.toml",
    ] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config")
            .join(name);
        let l = load(&path).unwrap_or_else(|e| panic!("{e}"));
        assert!(l.text.contains("[gateway.realtime]"), "{name}");
        let c = validate(&l).unwrap_or_else(|e| panic!("{name}: {e:#?}"));
        assert_eq!(c.realtime, Some(DEFAULTS), "{name}");
    }
}

#[test]
fn the_receive_priority_follows_the_priority_unless_set() {
    let c = validated(&with_table("priority = 70\n")).expect("valid");
    let rt = c.realtime.expect("enabled");
    assert_eq!((rt.priority, rt.rx_priority), (70, 70));
    let c = validated(&with_table("priority = 70\nrx_priority = 80\n")).expect("valid");
    let rt = c.realtime.expect("enabled");
    assert_eq!((rt.priority, rt.rx_priority), (70, 80));
}

#[test]
fn disabled_applies_nothing() {
    let c = validated(&with_table("enabled = false\npriority = 60\n")).expect("valid");
    assert_eq!(c.realtime, None);
}

#[test]
fn cpus_are_sorted_and_checked() {
    let c = validated(&with_table("cpus = [3, 1]\n")).expect("valid");
    assert_eq!(c.realtime.and_then(|r| r.cpus), Some(vec![1, 3]));
    let p = problems("cpus = []\n");
    assert_eq!(
        p,
        [
            "rt.toml: gateway.realtime.cpus: an empty CPU list leaves nowhere to run: give at least one CPU, or leave the key out"
        ]
    );
    let p = problems("cpus = [1, 1, -2, 1024]\n");
    assert_eq!(
        p,
        [
            "rt.toml: gateway.realtime.cpus: CPU 1 is listed twice",
            "rt.toml: gateway.realtime.cpus: CPU numbers are 0 to 1023, not -2",
            "rt.toml: gateway.realtime.cpus: CPU numbers are 0 to 1023, not 1024",
        ]
    );
}

#[test]
fn priorities_outside_sched_fifo_are_named() {
    let p = problems("priority = 0\nrx_priority = 100\n");
    assert_eq!(
        p,
        [
            "rt.toml: gateway.realtime.priority: a SCHED_FIFO priority is 1 to 99, not 0",
            "rt.toml: gateway.realtime.rx_priority: a SCHED_FIFO priority is 1 to 99, not 100",
        ]
    );
    let p = problems("priority = -5\n");
    assert_eq!(
        p,
        ["rt.toml: gateway.realtime.priority: a SCHED_FIFO priority is 1 to 99, not -5"]
    );
}

#[test]
fn required_with_enabled_false_is_a_contradiction() {
    let p = problems("enabled = false\nrequired = true\n");
    assert_eq!(
        p,
        [
            "rt.toml: gateway.realtime.required: required = true asks for settings that enabled = false turns off"
        ]
    );
}

#[test]
fn unknown_keys_and_wrong_types_are_refused_with_their_line() {
    let text = with_table("prority = 50\n");
    let line = text
        .lines()
        .position(|l| l.starts_with("prority"))
        .expect("the key")
        + 1;
    let e = validated(&text).expect_err("unknown key");
    assert!(
        e[0].starts_with(&format!("rt.toml: line {line}: ")),
        "{e:?}"
    );
    assert!(e[0].contains("prority"), "{e:?}");
    let e = validated(&with_table("lock_memory = \"yes\"\n")).expect_err("not a bool");
    assert!(e[0].starts_with("rt.toml: line "), "{e:?}");
    let e = validated(&with_table("priority = 50.5\n")).expect_err("not an integer");
    assert!(e[0].starts_with("rt.toml: line "), "{e:?}");
}
