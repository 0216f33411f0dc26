//! Vector long names (`SystemMessageLongSymbol`, `SystemSignalLongSymbol`,
//! `SystemNodeLongSymbol`) against cantools, on cantools' own test DBCs
//! (tests/fixtures/dbc/cantools/, see NOTICE there) and a multiplexed file written here. The
//! reference values come from `tests/fixtures/dbc/cantools/gen.py` (cantools 45.1).

use std::path::{Path, PathBuf};

use cangate::app::decode::{self, DecodeArgs};
use cangate::app::encode::{self, EncodeArgs};
use cangate::can::CanId;
use cangate::dbc::{Database, LoadOptions, Message};
use cangate::exit;
use serde_json::Value as Json;

const FILES: [&str; 5] = [
    "long_names.dbc",
    "long_names_multiple_relations.dbc",
    "long_names_multiple_relations_dumped.dbc",
    "issue_784.dbc",
    "mod_name_len_src.dbc",
];
const MUX_FILE: &str = "long_names_mux.dbc";

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/dbc/cantools")
}

fn reference() -> Json {
    let text = std::fs::read_to_string(dir().join("reference.json")).expect("reference.json");
    serde_json::from_str(&text).expect("json")
}

fn load(name: &str) -> Database {
    let db = Database::load(&[dir().join(name)], &LoadOptions::default())
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    assert!(db.warnings().is_empty(), "{name}: {:?}", db.warnings());
    db
}

fn id_of(m: &Json) -> CanId {
    let id = m["id"].as_u64().expect("id") as u32;
    if m["ext"].as_bool().expect("ext") {
        CanId::extended(id).expect("ext id")
    } else {
        CanId::standard(id).expect("std id")
    }
}

fn str_of(v: &Json) -> &str {
    v.as_str().expect("a string")
}

#[test]
fn names_agree_with_cantools_for_every_message_signal_and_sender() {
    let r = reference();
    let mut checked = (0, 0, 0);
    for name in FILES.iter().chain([&MUX_FILE]) {
        let db = load(name);
        let file = &r["files"][*name];
        let want = file["messages"].as_array().expect("messages");
        assert_eq!(db.messages().len(), want.len(), "{name}");
        for w in want {
            let m = db.message_by_id(id_of(w)).expect("message by id");
            let (long, short) = (str_of(&w["name"]), str_of(&w["short"]));
            assert_eq!(m.name, long, "{name}");
            assert_eq!(m.short_name(), short, "{name}");
            for n in [long, short] {
                let by_name = db.message_by_name(n).map(|m| m.id);
                assert_eq!(by_name, Some(m.id), "{name}: message {n}");
            }
            let senders = w["senders"].as_array().expect("senders");
            assert_eq!(
                m.transmitter.as_deref(),
                senders.first().map(str_of),
                "{name}: {long}"
            );
            checked.2 += usize::from(!senders.is_empty());
            let sigs = w["signals"].as_array().expect("signals");
            assert_eq!(m.signals().len(), sigs.len(), "{name}: {long}");
            for (i, (s, ws)) in m.signals().iter().zip(sigs).enumerate() {
                assert_eq!(s.name, str_of(&ws["name"]), "{name}: {long}");
                assert_eq!(s.short_name(), str_of(&ws["short"]), "{name}: {long}");
                assert_eq!(m.signal_index(&s.name), Some(i));
                assert_eq!(m.signal_index(s.short_name()), Some(i));
                checked.1 += 1;
            }
            checked.0 += 1;
        }
    }
    // The files do use long names: a loader that ignores them fails above.
    assert!(
        checked.0 >= 30 && checked.1 >= 50 && checked.2 >= 5,
        "{checked:?}"
    );
}

fn tmp(name: &str, text: &str) -> (tempfile::TempDir, PathBuf) {
    let d = tempfile::tempdir().expect("tmp");
    let p = d.path().join(name);
    std::fs::write(&p, text).expect("write");
    (d, p)
}

fn run_decode(dbc: PathBuf, log: &Path, json: bool, choices: bool) -> String {
    let a = DecodeArgs {
        dbc: vec![dbc],
        log: log.display().to_string(),
        json,
        choices,
        lenient: false,
    };
    let (mut out, mut err) = (Vec::new(), Vec::new());
    let r = decode::run_to(&a, &mut out, &mut err).expect("decode runs");
    assert_eq!(r, exit::OK, "{}", String::from_utf8_lossy(&err));
    String::from_utf8(out).expect("utf8")
}

fn lines(p: PathBuf) -> Vec<String> {
    std::fs::read_to_string(&p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .lines()
        .map(str::to_string)
        .collect()
}

/// `Message(A: 1, B: x, y)` → (`Message`, sorted items), an item starting at a signal name.
fn items(line: &str, db: &Database) -> (String, Vec<String>) {
    let Some((head, body)) = line.split_once(" :: ") else {
        return (line.to_string(), Vec::new());
    };
    let Some((msg, rest)) = body.split_once('(') else {
        return (line.to_string(), Vec::new());
    };
    let Some(m) = db.message_by_name(msg) else {
        return (line.to_string(), Vec::new()); // `Unknown frame id 2047 (0x7ff)`
    };
    let rest = rest.strip_suffix(')').expect("closing parenthesis");
    let mut out: Vec<String> = Vec::new();
    for part in rest.split(", ").filter(|p| !p.is_empty()) {
        let starts_item = part
            .split_once(": ")
            .is_some_and(|(n, _)| m.signal(n).is_some());
        match out.last_mut() {
            Some(last) if !starts_item => {
                last.push_str(", ");
                last.push_str(part);
            }
            _ => out.push(part.to_string()),
        }
    }
    out.sort();
    (format!("{head} :: {msg}"), out)
}

#[test]
fn decode_text_matches_cantools_line_for_line() {
    let mut n = 0;
    for name in FILES {
        let stem = name.trim_end_matches(".dbc");
        let log = dir().join(format!("logs/{stem}.log"));
        let got = run_decode(dir().join(name), &log, false, true);
        let got: Vec<&str> = got.lines().collect();
        // cantools' own formatting with the signals in file order: equal line for line.
        let fileorder = lines(dir().join(format!("logs/{stem}.fileorder.txt")));
        assert_eq!(got.len(), fileorder.len(), "{name}");
        for (g, w) in got.iter().zip(&fileorder) {
            assert_eq!(g, w, "{name}");
        }
        // `cantools decode --single-line` lists signals by start bit: equal up to that order.
        let db = load(name);
        let cli = lines(dir().join(format!("logs/{stem}.cantools.txt")));
        assert_eq!(got.len(), cli.len(), "{name}");
        for (g, w) in got.iter().zip(&cli) {
            assert_eq!(items(g, &db), items(w, &db), "{name}:\n{g}\n{w}");
            n += 1;
        }
    }
    assert!(n > 150, "{n} lines");
}

#[test]
fn json_values_and_names_match_cantools_multiplexed_included() {
    let r = reference();
    let mut n = 0;
    for name in FILES.iter().chain([&MUX_FILE]) {
        let file = &r["files"][*name];
        let db = load(name);
        let cases = file["cases"].as_array().expect("cases");
        let mut log = String::new();
        for (i, c) in cases.iter().enumerate() {
            let m = db.message_by_name(str_of(&c["message"])).expect("message");
            let id = match m.id {
                CanId::Standard(s) => format!("{s:03X}"),
                CanId::Extended(e) => format!("{e:08X}"),
            };
            log.push_str(&format!("({i}.0) can0 {id}#{}\n", str_of(&c["data"])));
        }
        let (_d, p) = tmp("cases.log", &log);
        let out = run_decode(dir().join(name), &p, true, false);
        let got: Vec<&str> = out.lines().collect();
        assert_eq!(got.len(), cases.len(), "{name}");
        for (line, c) in got.iter().zip(cases) {
            let v: Json = serde_json::from_str(line).expect("JSON");
            assert_eq!(v["name"], c["message"], "{line}");
            let g = v["signals"].as_object().expect("signals");
            let w = c["signals"].as_object().expect("signals");
            let mut gk: Vec<&String> = g.keys().collect();
            let mut wk: Vec<&String> = w.keys().collect();
            gk.sort();
            wk.sort();
            assert_eq!(gk, wk, "{name}: {line}");
            for (k, want) in w {
                let text = str_of(&want[1]);
                if want[0] == "i" {
                    assert_eq!(g[k].to_string(), text, "{k} in {line}");
                } else {
                    let want: f64 = text.parse().expect("float");
                    let got = g[k].as_f64().expect("number");
                    assert!((got - want).abs() <= want.abs() * 1e-15, "{k} in {line}");
                }
            }
            n += 1;
        }
    }
    assert!(n > 200, "{n} cases");
}

fn run_encode(dbc: PathBuf, message: &str, values: Vec<String>) -> Result<String, String> {
    let a = EncodeArgs {
        dbc: vec![dbc],
        message: message.to_string(),
        values,
        bus: "can0".to_string(),
        lenient: false,
    };
    let (mut out, mut err) = (Vec::new(), Vec::new());
    match encode::run_to(&a, 1_700_000_000_000_000_000, &mut out, &mut err) {
        Ok(code) if code == exit::OK => Ok(String::from_utf8(out).expect("utf8")),
        Ok(code) => Err(format!("exit {code}")),
        Err(e) => Err(format!("{e:#}")),
    }
}

/// `SIGNAL=VALUE` for each value of a reference case, by long or by short name.
fn assignments(m: &Message, c: &Json, short: bool) -> Vec<String> {
    let sig = c["signals"].as_object().expect("signals");
    sig.iter()
        .map(|(k, v)| {
            let s = m.signal(k).expect("signal of the case");
            let n = if short { s.short_name() } else { &s.name };
            format!("{n}={}", str_of(&v[1]))
        })
        .collect()
}

#[test]
fn encode_accepts_long_and_short_names_and_gives_the_same_frame() {
    let r = reference();
    let mut n = 0;
    for name in FILES.iter().chain([&MUX_FILE]) {
        let db = load(name);
        for c in r["files"][*name]["cases"].as_array().expect("cases") {
            let m = db.message_by_name(str_of(&c["message"])).expect("message");
            if m.signals().is_empty() {
                continue;
            }
            let path = dir().join(name);
            let long = run_encode(path.clone(), &m.name, assignments(m, c, false))
                .unwrap_or_else(|e| panic!("{name}: {}: {e}", m.name));
            let short = run_encode(path.clone(), m.short_name(), assignments(m, c, true))
                .unwrap_or_else(|e| panic!("{name}: {}: {e}", m.short_name()));
            assert_eq!(long, short, "{name}: {}", m.name);
            // The frame decodes to the case's values again.
            let (_d, p) = tmp("enc.log", &long);
            let v: Json =
                serde_json::from_str(run_decode(path, &p, true, false).trim()).expect("json");
            assert_eq!(v["name"], c["message"]);
            for (k, want) in c["signals"].as_object().expect("signals") {
                let got = v["signals"][k].as_f64().expect("number");
                let want: f64 = str_of(&want[1]).parse().expect("number");
                assert!((got - want).abs() <= want.abs() * 1e-12 + 1e-9, "{k}");
            }
            n += 1;
        }
    }
    assert!(n > 100, "{n} frames");
    // Errors name the message by its long name.
    let e = run_encode(
        dir().join("long_names.dbc"),
        "M12345678901234567890123456_0000",
        vec!["NoSuchSignal=1".to_string()],
    )
    .expect_err("unknown signal");
    assert!(
        e.contains("M123456789012345678901234567890123") && e.contains("NoSuchSignal"),
        "{e}"
    );
}

const BASE: &str = "VERSION \"\"\n\nNS_ :\n\tBA_\n\nBS_:\n\nBU_: NodeA NodeB\n\n\
BO_ 1 Alpha: 8 NodeA\n SG_ A1 : 0|8@1+ (1,0) [0|0] \"\" NodeB\n SG_ A2 : 8|8@1+ (1,0) [0|0] \"\" NodeB\n\n\
BO_ 2 Beta: 8 NodeB\n SG_ B1 : 0|8@1+ (1,0) [0|0] \"\" NodeA\n\n";

fn parse(extra: &str, lenient: bool) -> Result<Database, String> {
    Database::parse(&format!("{BASE}{extra}"), "t.dbc", &LoadOptions { lenient })
        .map_err(|e| e.to_string())
}

#[test]
fn a_long_name_that_is_another_name_is_an_error_naming_both_and_the_line() {
    // Alpha is on line 10, Beta on line 14, the BA_ lines start at line 17.
    let cases = [
        (
            "BA_ \"SystemMessageLongSymbol\" BO_ 1 \"Beta\";\n",
            "t.dbc:17:1: message Alpha: its long name Beta (SystemMessageLongSymbol) is already \
             the name of message Beta (line 14)",
        ),
        (
            "BA_ \"SystemMessageLongSymbol\" BO_ 1 \"Gamma_Long\";\n\
             BA_ \"SystemMessageLongSymbol\" BO_ 2 \"Gamma_Long\";\n",
            "t.dbc:18:1: message Beta: its long name Gamma_Long (SystemMessageLongSymbol) is \
             already the long name of message Alpha (line 10)",
        ),
        (
            "BA_ \"SystemSignalLongSymbol\" SG_ 1 A1 \"A2\";\n",
            "t.dbc:17:1: message Alpha: signal A1: its long name A2 (SystemSignalLongSymbol) is \
             already the name of signal A2",
        ),
        (
            "BA_ \"SystemNodeLongSymbol\" BU_ NodeA \"NodeB\";\n",
            "t.dbc:17:1: node NodeA: its long name NodeB (SystemNodeLongSymbol) is already the \
             name of node NodeB",
        ),
    ];
    for (extra, want) in cases {
        let e = parse(extra, false).expect_err(extra);
        assert!(e.contains(want), "{extra}\n{e}");
        // Lenient: a warning, and the object keeps its short name (lookups stay unambiguous).
        let db = parse(extra, true).expect("lenient loads");
        assert!(
            db.warnings().iter().any(|w| w.to_string().contains(want)),
            "{:?}",
            db.warnings()
        );
        for m in db.messages() {
            assert_eq!(db.message_by_name(&m.name).map(|x| x.id), Some(m.id));
            for s in m.signals() {
                assert_eq!(m.signal(&s.name).map(|x| &x.name), Some(&s.name));
            }
        }
    }
    // Across files: a long name that is a message of another file.
    let d = tempfile::tempdir().expect("tmp");
    let a = d.path().join("a.dbc");
    let b = d.path().join("b.dbc");
    std::fs::write(&a, BASE).expect("a");
    let other = "VERSION \"\"\n\nBS_:\n\nBU_:\n\nBO_ 7 Gamma: 8 Vector__XXX\n\n\
                 BA_ \"SystemMessageLongSymbol\" BO_ 7 \"Alpha\";\n";
    std::fs::write(&b, other).expect("b");
    let e = Database::load(&[&a, &b], &LoadOptions::default()).expect_err("clash");
    assert!(
        e.to_string()
            .contains("message Alpha: name is already used by message Alpha"),
        "{e}"
    );
}

#[test]
fn a_long_name_for_an_object_that_does_not_exist_is_a_warning_with_its_line() {
    let extra = "BA_ \"SystemMessageLongSymbol\" BO_ 99 \"Nowhere_Long\";\n\
                 BA_ \"SystemSignalLongSymbol\" SG_ 1 Zz \"Zz_Long\";\n\
                 BA_ \"SystemSignalLongSymbol\" SG_ 98 A1 \"A1_Long\";\n\
                 BA_ \"SystemNodeLongSymbol\" BU_ NodeC \"NodeC_Long\";\n\
                 BA_ \"SystemSignalLongSymbol\" SG_ 1 A2 \"A2_Long\";\n";
    let db = parse(extra, false).expect("strict still loads");
    let w: Vec<String> = db.warnings().iter().map(ToString::to_string).collect();
    for want in [
        "t.dbc:17:1: SystemMessageLongSymbol for message 99, which is not defined",
        "t.dbc:18:1: SystemSignalLongSymbol for signal Zz, which message Alpha does not have",
        "t.dbc:19:1: SystemSignalLongSymbol for signal A1 of message 98, which is not defined",
        "t.dbc:20:1: SystemNodeLongSymbol for node NodeC, which BU_ does not list",
    ] {
        assert!(w.iter().any(|x| x.contains(want)), "{want}\n{w:#?}");
    }
    assert_eq!(w.len(), 4, "{w:#?}");
    // The valid attribute is applied.
    let m = db.message_by_name("Alpha").expect("Alpha");
    assert_eq!(m.signals()[1].name, "A2_Long");
}

/// `config/gateway.toml` over a copy of `dbc/robot.dbc` that gives `DriveStatus_J1` and its
/// `Pos_J1` long names.
#[test]
fn a_config_may_name_messages_and_signals_by_their_short_or_long_names() {
    use cangate::config::{self, check::check};
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let long_msg = "DriveStatus_J1_Of_The_Shoulder_Joint_Drive";
    let long_sig = "Pos_J1_Measured_Shoulder_Position_Rad";
    let dbc = std::fs::read_to_string(root.join("dbc/robot.dbc")).expect("robot.dbc");
    let dbc = format!(
        "{dbc}\nBA_ \"SystemMessageLongSymbol\" BO_ 385 \"{long_msg}\";\n\
         BA_ \"SystemSignalLongSymbol\" SG_ 385 Pos_J1 \"{long_sig}\";\n"
    );
    let d = tempfile::tempdir().expect("tmp");
    let dbc_path = d.path().join("robot_long.dbc");
    std::fs::write(&dbc_path, dbc).expect("write");
    let base = std::fs::read_to_string(root.join("config/gateway.toml")).expect("config");
    let base = base.replace("\"../dbc/robot.dbc\"", &format!("{dbc_path:?}"));
    let status = "status = { message = \"DriveStatus_J1\", state = \"State_J1\", fault = \
                  \"Fault_J1\", position = \"Pos_J1\"";
    assert!(base.contains(status), "gateway.toml changed");
    let long = base.replacen(
        status,
        &status
            .replace("DriveStatus_J1", long_msg)
            .replace("\"Pos_J1\"", &format!("\"{long_sig}\"")),
        1,
    );
    for (what, text) in [("short", &base), ("long", &long)] {
        let loaded = config::parse(text, &d.path().join(format!("{what}.toml")))
            .unwrap_or_else(|e| panic!("{what}: {e}"));
        let report = check(&loaded);
        assert!(report.ok(), "{what}: {:#?}", report.problems);
        let db = loaded.database().expect("db");
        let m = db.message_by_name("DriveStatus_J1").expect("by short name");
        assert_eq!(m.name, long_msg);
        assert_eq!(m.signal("Pos_J1").map(|s| s.name.as_str()), Some(long_sig));
        let cfg = report.config.expect("config");
        let model = cfg.file.model.build(loaded.base_dir()).expect("model");
        cangate::gateway::Gateway::new(&cfg, &db, std::sync::Arc::from(model))
            .unwrap_or_else(|e| panic!("{what}: {e}"));
    }
}
