//! The DBC codec against cantools' golden vectors, property tests of the bit codec, and the
//! loader on bad input.

use std::path::PathBuf;

use cangate::can::CanId;
use cangate::dbc::codec::{BitLayout, ByteOrder, PADDED_LEN, reference_extract};
use cangate::dbc::{Database, DbcError, DecodeError, EncodeError, EncodeValue, LoadOptions, Value};
use proptest::prelude::*;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn arm() -> Database {
    Database::load(&[fixture("dbc/arm.dbc")], &LoadOptions::default()).expect("arm.dbc loads")
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len() / 2)
        .map(|i| u8::from_str_radix(&s[2 * i..2 * i + 2], 16).expect("hex"))
        .collect()
}

fn golden() -> serde_json::Value {
    let text = std::fs::read_to_string(fixture("golden/arm.json")).expect("golden file");
    serde_json::from_str(&text).expect("golden json")
}

/// The golden value `["i", "12"]` / `["f", "1.5"]` as a [`Value`].
fn golden_value(v: &serde_json::Value) -> Value {
    let kind = v[0].as_str().expect("kind");
    let text = v[1].as_str().expect("text");
    match kind {
        "i" => Value::Int(text.parse().expect("int")),
        _ => Value::Float(text.parse().expect("float")),
    }
}

fn same(a: Value, b: Value) -> bool {
    match (a, b) {
        (Value::Int(x), Value::Int(y)) => x == y,
        (Value::Float(x), Value::Float(y)) => {
            x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan())
        }
        _ => false,
    }
}

#[test]
fn message_metadata_matches_cantools() {
    let db = arm();
    let g = golden();
    let metas = g["meta"]["messages"].as_array().expect("messages");
    assert_eq!(metas.len(), db.messages().len());
    for m in metas {
        let name = m["name"].as_str().expect("name");
        let ours = db.message_by_name(name).expect("message exists");
        let raw = m["id"].as_u64().expect("id") as u32;
        let id = if m["ext"].as_bool().expect("ext") {
            CanId::Extended(raw)
        } else {
            CanId::Standard(raw as u16)
        };
        assert_eq!(ours.id, id, "{name}");
        assert_eq!(ours.len as u64, m["len"].as_u64().expect("len"), "{name}");
        assert_eq!(ours.is_fd, m["fd"].as_bool().expect("fd"), "{name}");
        assert_eq!(
            ours.cycle_time_ms.map(u64::from),
            m["cycle_time_ms"].as_u64(),
            "{name}"
        );
        assert!(std::ptr::eq(db.message_by_id(id).expect("by id"), ours));
    }
}

#[test]
fn decode_matches_cantools_golden_vectors() {
    let db = arm();
    let g = golden();
    let cases = g["cases"].as_array().expect("cases");
    assert!(cases.len() > 300);
    let mut out = db.new_decoded();
    for c in cases {
        let name = c["message"].as_str().expect("message");
        let m = db.message_by_name(name).expect("message");
        let data = hex(c["data"].as_str().expect("data"));
        m.decode(&data, &mut out).expect("decodes");
        let want = c["signals"].as_object().expect("signals");
        let choices = c["choices"].as_object().expect("choices");
        for (i, s) in m.signals().iter().enumerate() {
            let v = out.get(i).expect("slot");
            match want.get(&s.name) {
                None => assert!(
                    !v.present,
                    "{name}.{} should be absent in {data:02X?}",
                    s.name
                ),
                Some(w) => {
                    assert!(v.present, "{name}.{} should be present", s.name);
                    let w = golden_value(w);
                    assert!(
                        same(v.value, w),
                        "{name}.{}: ours {:?}, cantools {w:?} ({data:02X?})",
                        s.name,
                        v.value
                    );
                    let ours_choice = v.choice.and_then(|k| s.choice_name(k));
                    assert_eq!(
                        ours_choice,
                        choices.get(&s.name).and_then(|x| x.as_str()),
                        "{name}.{}",
                        s.name
                    );
                }
            }
        }
    }
}

#[test]
fn encode_matches_cantools_golden_vectors() {
    let db = arm();
    let g = golden();
    let mut checked = 0;
    for c in g["cases"].as_array().expect("cases") {
        let Some(enc) = c["encoded"].as_str() else {
            continue;
        };
        let m = db
            .message_by_name(c["message"].as_str().expect("message"))
            .expect("message");
        let sigs = c["signals"].as_object().expect("signals");
        let values: Vec<(&str, EncodeValue<'_>)> = sigs
            .iter()
            .map(|(k, v)| (k.as_str(), EncodeValue::from(golden_value(v))))
            .collect();
        let e = m.encode(values).expect("encodes");
        assert_eq!(e.data(), &hex(enc)[..], "{} {:?}", m.name, sigs);
        checked += 1;
    }
    assert!(checked > 300);
}

#[test]
fn choices_encode_by_name_and_unknown_names_are_rejected() {
    let db = arm();
    let m = db.message_by_name("Command").expect("Command");
    let e = m
        .encode([
            ("Enable", EncodeValue::Physical(1.0)),
            ("Target", EncodeValue::Physical(-1.5)),
            ("Gain", EncodeValue::Int(300)),
            ("Cmd", EncodeValue::Choice("Home")),
        ])
        .expect("encodes");
    assert_eq!(e.data(), &[0x01, 0x6A, 0xFF, 0x2C, 0x01, 0x03, 0, 0]);
    let err = m
        .encode([
            ("Enable", 1.0),
            ("Target", 0.0),
            ("Gain", 0.0),
            ("Nope", 1.0),
        ])
        .expect_err("unknown signal");
    assert!(matches!(err, EncodeError::UnknownSignal { .. }), "{err}");
    let err = m
        .encode([("Cmd", EncodeValue::Choice("Fly"))])
        .expect_err("unknown choice");
    assert!(
        err.to_string().contains("Nop, Enable, Disable, Home"),
        "{err}"
    );
    let err = m.encode([("Enable", 1.0)]).expect_err("missing");
    assert_eq!(err.to_string(), "missing signals: Target, Gain, Cmd");
}

#[test]
fn encode_rejects_values_that_do_not_fit_and_non_finite_values() {
    let db = arm();
    let m = db.message_by_name("Command").expect("Command");
    let base = |target: f64| {
        m.encode([
            ("Enable", EncodeValue::Physical(0.0)),
            ("Target", EncodeValue::Physical(target)),
            ("Gain", EncodeValue::Physical(0.0)),
            ("Cmd", EncodeValue::Physical(0.0)),
        ])
    };
    assert!(base(327.67).is_ok());
    let err = base(327.68).expect_err("too big");
    let s = err.to_string();
    assert!(
        s.contains("Target") && s.contains("16 bits") && s.contains("-327.68 ..= 327.67"),
        "{s}"
    );
    assert!(matches!(base(f64::NAN), Err(EncodeError::NotFinite { .. })));
    assert!(matches!(
        base(f64::INFINITY),
        Err(EncodeError::NotFinite { .. })
    ));
    let err = m
        .encode([
            ("Enable", 2.0),
            ("Target", 0.0),
            ("Gain", 0.0),
            ("Cmd", 0.0),
        ])
        .expect_err("1 bit");
    assert!(err.to_string().contains("Enable"), "{err}");
}

#[test]
fn multiplexed_encode_requires_the_selected_branch_only() {
    let db = arm();
    let m = db.message_by_name("ExtMux").expect("ExtMux");
    // Outer=1 selects Inner; Inner=4 selects I_B (3-4).
    let e = m
        .encode([("Outer", 1.0), ("Inner", 4.0), ("I_B", 0x123456 as f64)])
        .expect("encodes");
    let mut d = db.new_decoded();
    m.decode(e.data(), &mut d).expect("decodes");
    let ib = m.signal_index("I_B").expect("I_B");
    assert_eq!(d.get(ib).expect("slot").value, Value::Int(0x123456));
    let err = m
        .encode([("Outer", 1.0), ("Inner", 4.0), ("I_A", 1.0)])
        .expect_err("wrong branch");
    assert!(
        matches!(&err, EncodeError::WrongBranch { signal, multiplexor, .. } if signal == "I_A" && multiplexor == "Inner"),
        "{err}"
    );
    let err = m.encode([("Outer", 9.0)]).expect_err("O_Range needed");
    assert_eq!(err.to_string(), "missing signals: O_Range");
    let err = m
        .encode([("Outer", 0.0), ("O_Low", 1.0), ("I_C", 1.0)])
        .expect_err("I_C not in Outer=0");
    assert!(matches!(err, EncodeError::WrongBranch { .. }), "{err}");
}

#[test]
fn out_of_range_is_reported_per_signal_and_wrong_lengths_are_errors() {
    let db = arm();
    let m = db.message_by_name("Command").expect("Command");
    let mut d = m.new_decoded();
    // Target raw 0x7FFF = 327.67 rad > max 100; Gain 0xFFFF > 1000.
    m.decode(&[0, 0xFF, 0x7F, 0xFF, 0xFF, 0, 0, 0], &mut d)
        .expect("decodes");
    let flags: Vec<bool> = d.values().iter().map(|v| v.out_of_range).collect();
    assert_eq!(flags, [false, true, true, false]);
    assert_eq!(
        m.decode(&[0; 7], &mut d),
        Err(DecodeError::WrongLength {
            expected: 8,
            got: 7
        })
    );
    assert!(m.decode(&[0; 9], &mut d).is_err());
    assert!(m.decode(&[], &mut d).is_err());
}

fn layout_dbc(
    start: u64,
    len: u64,
    order: ByteOrder,
    signed: bool,
    float: bool,
    bytes: usize,
) -> String {
    let o = if order == ByteOrder::LittleEndian {
        1
    } else {
        0
    };
    let s = if signed { '-' } else { '+' };
    let mut t = format!(
        "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: A\n\nBO_ 100 M: {bytes} A\n SG_ S : {start}|{len}@{o}{s} (1,0) [0|0] \"\" A\n\n"
    );
    if float {
        t.push_str(&format!(
            "SIG_VALTYPE_ 100 S : {};\n",
            if len == 32 { 1 } else { 2 }
        ));
    }
    t
}

/// A random layout that fits: (start bit, length, byte order, payload bytes).
fn layouts() -> impl Strategy<Value = (u64, u64, ByteOrder, usize)> {
    let lens = prop::sample::select(vec![
        0usize, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64,
    ]);
    (lens, 1u64..=64, any::<bool>(), any::<u64>()).prop_filter_map(
        "signal must fit",
        |(bytes, len, motorola, pick)| {
            let bits = bytes as u64 * 8;
            if len > bits {
                return None;
            }
            let order = if motorola {
                ByteOrder::BigEndian
            } else {
                ByteOrder::LittleEndian
            };
            // First position in the order's linear numbering, then back to a DBC start bit.
            let first = pick % (bits - len + 1);
            let start = match order {
                ByteOrder::LittleEndian => first,
                ByteOrder::BigEndian => (first / 8) * 8 + (7 - first % 8),
            };
            Some((start, len, order, bytes))
        },
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    /// The fast codec agrees with the bit-by-bit reference, and inserting touches only the
    /// signal's bits.
    #[test]
    fn codec_matches_reference_and_keeps_other_bits(
        (start, len, order, bytes) in layouts(),
        payload in prop::collection::vec(any::<u8>(), 64),
        value in any::<u64>(),
    ) {
        let l = BitLayout::new(start, len, order, bytes).expect("fits");
        let mut buf = [0u8; PADDED_LEN];
        buf[..bytes].copy_from_slice(&payload[..bytes]);
        prop_assert_eq!(Some(l.extract(&buf)), reference_extract(&payload[..bytes], start, len, order));
        let before = buf;
        l.insert(&mut buf, value);
        let mask = if len == 64 { u64::MAX } else { (1 << len) - 1 };
        prop_assert_eq!(reference_extract(&buf[..bytes], start, len, order), Some(value & mask));
        let occ = l.occupied();
        for bit in 0..bytes * 8 {
            let inside = occ[bit / 64] >> (bit % 64) & 1 == 1;
            let changed = (before[bit / 8] ^ buf[bit / 8]) >> (bit % 8) & 1 == 1;
            prop_assert!(inside || !changed, "bit {} changed outside the signal", bit);
        }
        prop_assert!(buf[bytes..].iter().all(|&b| b == 0), "bytes past the payload changed");
    }

    /// Through the whole loader: encode → decode is the identity for integer and float signals.
    #[test]
    fn encode_then_decode_is_identity(
        (start, len, order, bytes) in layouts(),
        signed in any::<bool>(),
        float in any::<bool>(),
        bits in any::<u64>(),
    ) {
        prop_assume!(bytes > 0);
        let float = float && (len == 32 || len == 64);
        let text = layout_dbc(start, len, order, signed, float, bytes);
        let db = Database::parse(&text, "prop.dbc", &LoadOptions::default()).expect("valid layout");
        let m = db.message_by_name("M").expect("M");
        let input = if float {
            let x = if len == 32 { f64::from(f32::from_bits(bits as u32)) } else { f64::from_bits(bits) };
            prop_assume!(x.is_finite());
            Value::Float(x)
        } else {
            let mask = if len == 64 { u64::MAX } else { (1 << len) - 1 };
            let raw = bits & mask;
            let v = if signed { cangate::dbc::codec::sign_extend(raw, len as u32) } else { raw as i64 };
            prop_assume!(signed || raw <= i64::MAX as u64);
            Value::Int(v)
        };
        let e = m.encode([("S", EncodeValue::from(input))]).expect("fits");
        prop_assert_eq!(e.len, m.frame_len);
        let mut d = m.new_decoded();
        m.decode(e.data(), &mut d).expect("decodes");
        let got = d.get(0).expect("slot").value;
        prop_assert!(same(got, input), "{:?} -> {:?}", input, got);
    }

    /// Random bytes never panic the loader.
    #[test]
    fn random_bytes_do_not_panic(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        let text = String::from_utf8_lossy(&bytes);
        let _ = Database::parse(&text, "random.dbc", &LoadOptions::default());
        let _ = Database::parse(&text, "random.dbc", &LoadOptions { lenient: true });
    }

    /// Random DBC-ish text never panics the loader, strict or lenient.
    #[test]
    fn random_dbc_text_does_not_panic(
        parts in prop::collection::vec(
            prop_oneof![
                Just("BO_ ".to_string()),
                Just(" SG_ ".to_string()),
                Just("SG_MUL_VAL_ ".to_string()),
                Just("SIG_VALTYPE_ ".to_string()),
                Just("VAL_ ".to_string()),
                Just("BA_ \"GenMsgCycleTime\" BO_ ".to_string()),
                Just("BA_DEF_DEF_ \"GenMsgCycleTime\" ".to_string()),
                Just("M ".to_string()),
                Just("m1 ".to_string()),
                Just("m2M ".to_string()),
                Just(": ".to_string()),
                Just("|".to_string()),
                Just("@0+ ".to_string()),
                Just("@1- ".to_string()),
                Just("(1,0) ".to_string()),
                Just("[0|0] ".to_string()),
                Just("\"u\" ".to_string()),
                Just("A\n".to_string()),
                Just(";\n".to_string()),
                Just("\n".to_string()),
                (0u64..5_000_000_000u64).prop_map(|n| format!("{n} ")),
                "[a-zA-Z_]{1,6} ",
                "[ -~]{0,6}",
            ],
            0..60,
        )
    ) {
        let body: String = parts.concat();
        let text = format!("VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: A\n\n{body}");
        let _ = Database::parse(&text, "ish.dbc", &LoadOptions::default());
        let _ = Database::parse(&text, "ish.dbc", &LoadOptions { lenient: true });
    }

    /// Any payload of the right length decodes without error; other lengths are errors.
    #[test]
    fn any_payload_decodes(data in prop::collection::vec(any::<u8>(), 0..=64)) {
        let db = arm();
        let mut d = db.new_decoded();
        for m in db.messages() {
            let r = m.decode(&data, &mut d);
            prop_assert_eq!(r.is_ok(), data.len() == m.len || data.len() == m.frame_len);
        }
    }
}

const HEAD: &str = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: A\n\n";

/// Loads `body` strictly and leniently; returns the strict error and the lenient warnings.
fn problem(body: &str) -> (DbcError, Vec<String>) {
    let text = format!("{HEAD}{body}");
    let err =
        Database::parse(&text, "bad.dbc", &LoadOptions::default()).expect_err("strict rejects");
    let db =
        Database::parse(&text, "bad.dbc", &LoadOptions { lenient: true }).expect("lenient loads");
    let w = db.warnings().iter().map(ToString::to_string).collect();
    (err, w)
}

fn assert_problem(body: &str, line: usize, words: &str) {
    let (err, warnings) = problem(body);
    let s = err.to_string();
    assert!(
        s.starts_with(&format!("bad.dbc:{line}:")),
        "want line {line}: {s}"
    );
    assert!(s.contains(words), "want '{words}': {s}");
    assert_eq!(warnings.len(), err.diagnostics().len(), "{warnings:?}");
    assert!(warnings[0].contains(words), "{warnings:?}");
}

#[test]
fn semantic_problems_name_file_and_line() {
    // HEAD is 8 lines, so the BO_ line is line 9.
    assert_problem(
        "BO_ 1 M: 8 A\n SG_ A : 0|8@1+ (1,0) [0|0] \"\" A\n SG_ B : 4|8@1+ (1,0) [0|0] \"\" A\n",
        11,
        "signal B overlaps signal A",
    );
    assert_problem(
        "BO_ 1 M: 2 A\n SG_ A : 0|8@1+ (1,0) [0|0] \"\" A\n SG_ B : 7|16@0+ (1,0) [0|0] \"\" A\n SG_ C : 12|8@1+ (1,0) [0|0] \"\" A\n",
        12,
        "signal C: the signal needs bits up to 20, but the message has only 16",
    );
    assert_problem(
        "BO_ 1 M: 8 A\n SG_ Z : 0|0@1+ (1,0) [0|0] \"\" A\n",
        10,
        "1 to 64 bits long, not 0",
    );
    assert_problem(
        "BO_ 1 M: 16 A\n SG_ Z : 0|65@1+ (1,0) [0|0] \"\" A\n",
        10,
        "not 65",
    );
    assert_problem(
        "BO_ 1 M: 8 A\n SG_ A : 0|8@1+ (1,0) [0|0] \"\" A\n\nBO_ 1 N: 8 A\n SG_ B : 0|8@1+ (1,0) [0|0] \"\" A\n",
        12,
        "ID 0x1 is already used by message M",
    );
    assert_problem(
        "BO_ 1 M: 8 A\n SG_ A : 0|8@1+ (1,0) [0|0] \"\" A\n\nBO_ 2 M: 8 A\n SG_ B : 0|8@1+ (1,0) [0|0] \"\" A\n",
        12,
        "name is already used by message M",
    );
    assert_problem(
        "BO_ 1 M: 8 A\n SG_ A : 0|8@1+ (1,0) [0|0] \"\" A\n SG_ A : 8|8@1+ (1,0) [0|0] \"\" A\n",
        10,
        "signal A is defined twice",
    );
    assert_problem(
        "BO_ 1 M: 8 A\n SG_ F : 0|16@1- (1,0) [0|0] \"\" A\n\nSIG_VALTYPE_ 1 F : 1;\n",
        12,
        "float signal F must be 32 bits long, not 16",
    );
    assert_problem(
        "BO_ 1 M: 8 A\n SG_ X m1 : 0|8@1+ (1,0) [0|0] \"\" A\n",
        10,
        "signal X is multiplexed (m1) but the message has no multiplexor",
    );
    assert_problem(
        "BO_ 4096 M: 8 A\n",
        9,
        "standard ID 4096 (0x1000) is larger than 0x7FF",
    );
    assert_problem("BO_ 1 M: 65 A\n", 9, "longer than a CAN FD frame");
}

#[test]
fn signals_of_different_mux_branches_may_overlap_but_not_within_one() {
    let ok = format!(
        "{HEAD}BO_ 1 M: 8 A\n SG_ S M : 0|8@1+ (1,0) [0|0] \"\" A\n SG_ A m0 : 8|8@1+ (1,0) [0|0] \"\" A\n SG_ B m1 : 8|16@1+ (1,0) [0|0] \"\" A\n"
    );
    Database::parse(&ok, "ok.dbc", &LoadOptions::default()).expect("branches may overlap");
    assert_problem(
        "BO_ 1 M: 8 A\n SG_ S M : 0|8@1+ (1,0) [0|0] \"\" A\n SG_ A m1 : 8|8@1+ (1,0) [0|0] \"\" A\n SG_ B m1 : 12|16@1+ (1,0) [0|0] \"\" A\n",
        12,
        "signal B overlaps signal A",
    );
    assert_problem(
        "BO_ 1 M: 8 A\n SG_ S M : 0|8@1+ (1,0) [0|0] \"\" A\n SG_ A m1 : 4|8@1+ (1,0) [0|0] \"\" A\n",
        11,
        "signal A overlaps signal S",
    );
}

#[test]
fn syntax_errors_have_line_and_column() {
    let text = format!("{HEAD}BO_ 1 M: 8 A\n SG_ A : 0|8@1+ (1,0) [0|0 \"\" A\n");
    let err = Database::parse(&text, "syn.dbc", &LoadOptions::default()).expect_err("syntax");
    let d = &err.diagnostics()[0];
    assert_eq!(d.file, "syn.dbc");
    assert_eq!(d.line, Some(10), "{err}");
    assert!(d.column.is_some(), "{err}");
    assert!(err.to_string().starts_with("syn.dbc:10:"), "{err}");
}

#[test]
fn files_merge_and_duplicate_ids_across_files_are_errors() {
    let dir = std::env::temp_dir().join(format!("cangate-dbc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let a = dir.join("a.dbc");
    let b = dir.join("b.dbc");
    let c = dir.join("c.dbc");
    std::fs::write(
        &a,
        format!("{HEAD}BO_ 1 M1: 1 A\n SG_ X : 0|8@1+ (1,0) [0|0] \"\" A\n"),
    )
    .expect("write");
    std::fs::write(
        &b,
        format!("{HEAD}BO_ 2 M2: 1 A\n SG_ Y : 0|8@1+ (1,0) [0|0] \"\" A\n"),
    )
    .expect("write");
    std::fs::write(
        &c,
        format!("{HEAD}BO_ 1 M3: 1 A\n SG_ Z : 0|8@1+ (1,0) [0|0] \"\" A\n"),
    )
    .expect("write");
    let db = Database::load(&[&a, &b], &LoadOptions::default()).expect("merges");
    assert_eq!(db.messages().len(), 2);
    assert!(db.message_by_id(CanId::Standard(2)).is_some());
    let err = Database::load(&[&a, &c], &LoadOptions::default()).expect_err("dup id");
    let s = err.to_string();
    assert!(
        s.contains("c.dbc:9: message M3: ID 0x1 is already used by message M1"),
        "{s}"
    );
    assert!(s.contains("a.dbc"), "{s}");
    let lenient = Database::load(&[&a, &c], &LoadOptions { lenient: true }).expect("lenient");
    assert_eq!(lenient.messages().len(), 1);
    assert_eq!(lenient.warnings().len(), 1);
    // Windows-1252 text (Vector tools write it) loads: 0xB0 is the degree sign.
    let w = dir.join("w.dbc");
    let mut bytes = format!("{HEAD}BO_ 5 W: 1 A\n SG_ T : 0|8@1+ (1,0) [0|0] \"").into_bytes();
    bytes.extend_from_slice(b"\xB0C\" A\n");
    std::fs::write(&w, bytes).expect("write");
    let db = Database::load(&[&w], &LoadOptions::default()).expect("cp1252 loads");
    assert_eq!(db.messages()[0].signals()[0].unit, "\u{b0}C");
    let missing = Database::load(&[dir.join("nope.dbc")], &LoadOptions::default()).expect_err("io");
    assert!(missing.to_string().contains("nope.dbc"), "{missing}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn extended_ids_and_cycle_times() {
    let db = arm();
    let m = db
        .message_by_id(CanId::Extended(0x18FE_CA15))
        .expect("extended");
    assert_eq!(m.name, "ExtendedId");
    assert_eq!(m.cycle_time_ms, Some(20));
    assert_eq!(
        db.message_by_name("Floats").expect("Floats").cycle_time_ms,
        Some(100)
    );
    assert_eq!(
        db.message_by_name("Command")
            .expect("Command")
            .cycle_time_ms,
        None
    );
    assert!(db.message_by_id(CanId::Standard(0x18)).is_none());
    let fd = db.message_by_name("FdFrame").expect("fd");
    assert!(fd.is_fd);
    let frame = fd
        .encode(
            fd.signals()
                .iter()
                .map(|s| (s.name.as_str(), EncodeValue::Int(1))),
        )
        .expect("encodes")
        .to_frame()
        .expect("frame");
    assert!(frame.is_fd());
    assert_eq!(frame.len(), 64);
}
