//! Unit tests of the loader and codec on small DBC texts.

use super::*;

const ARM: &str = include_str!("../../tests/fixtures/dbc/arm.dbc");

fn db() -> Database {
    Database::parse(ARM, "arm.dbc", &LoadOptions::default()).expect("fixture loads")
}

#[test]
fn fixture_loads() {
    let db = db();
    assert_eq!(db.messages().len(), 9);
    assert!(db.warnings().is_empty());
}

const HEAD: &str = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: A\n\n";

fn strict(body: &str) -> Result<Database, DbcError> {
    Database::parse(&format!("{HEAD}{body}"), "t.dbc", &LoadOptions::default())
}

#[test]
fn decoding_reuses_the_buffer() {
    let db = db();
    let mut out = db.new_decoded();
    for m in db.messages() {
        let data = vec![0xA5; m.frame_len];
        m.decode(&data, &mut out).expect("decodes");
        assert_eq!(out.values().len(), m.signals().len());
    }
    // Slots were sized for the largest message: no reallocation happened.
    let mut again = db.new_decoded();
    let p = again.slots.as_ptr();
    let m = db.message_by_name("FdFrame").expect("fd");
    m.decode(&[0; 64], &mut again).expect("decodes");
    assert_eq!(again.slots.as_ptr(), p);
}

#[test]
fn known_values_of_the_fixture() {
    let db = db();
    let m = db.message_by_name("JointFeedback").expect("JointFeedback");
    let mut d = m.new_decoded();
    m.decode(&[0x48, 0x5A, 0x49, 0xE0, 0x86, 0xE1, 0x78, 0x97], &mut d)
        .expect("decodes");
    let v = |n: &str| {
        d.get(m.signal_index(n).expect("signal"))
            .expect("slot")
            .value
    };
    assert_eq!(v("Mode"), Value::Int(0));
    assert_eq!(v("Torque"), Value::Int(-3694));
    assert_eq!(v("Temp"), Value::Float(72.5));
    let mode = &m.signals()[m.signal_index("Mode").expect("Mode")];
    let slot = d.get(m.signal_index("Mode").expect("Mode")).expect("slot");
    assert_eq!(slot.choice.and_then(|c| mode.choice_name(c)), Some("Off"));
    // Torque -3694 Nm is outside [-900|1100].
    assert!(
        d.get(m.signal_index("Torque").expect("T"))
            .expect("slot")
            .out_of_range
    );
}

#[test]
fn multiplexing_cycles_and_bad_sg_mul_val_are_problems() {
    let err = strict(
        "BO_ 1 M: 8 A\n SG_ X m1M : 0|4@1+ (1,0) [0|0] \"\" A\n SG_ Y m1M : 4|4@1+ (1,0) [0|0] \"\" A\n\n\
         SG_MUL_VAL_ 1 X Y 1-1;\nSG_MUL_VAL_ 1 Y X 1-1;\n",
    )
    .expect_err("cycle");
    assert!(err.to_string().contains("multiplexing cycle"), "{err}");
    let err = strict(
        "BO_ 1 M: 8 A\n SG_ X M : 0|4@1+ (1,0) [0|0] \"\" A\n SG_ Y m1 : 4|4@1+ (1,0) [0|0] \"\" A\n\n\
         SG_MUL_VAL_ 1 Y Nope 1-1;\n",
    )
    .expect_err("unknown multiplexor");
    assert!(
        err.to_string()
            .starts_with("t.dbc:13:1: SG_MUL_VAL_ names signal Nope"),
        "{err}"
    );
    let err = strict(
        "BO_ 1 M: 8 A\n SG_ X M : 0|4@1+ (1,0) [0|0] \"\" A\n SG_ Z M : 8|4@1+ (1,0) [0|0] \"\" A\n SG_ Y m1 : 4|4@1+ (1,0) [0|0] \"\" A\n",
    )
    .expect_err("ambiguous");
    assert!(err.to_string().contains("several multiplexors"), "{err}");
}

#[test]
fn extended_id_flag_and_limits() {
    let db = strict("BO_ 2147483649 E: 8 A\n SG_ X : 0|8@1+ (1,0) [0|0] \"\" A\n").expect("loads");
    assert_eq!(db.messages()[0].id, CanId::Extended(1));
    let err = strict("BO_ 3758096384 E: 8 A\n").expect_err("bits 29-30");
    assert!(err.to_string().contains("larger than 0x1FFFFFFF"), "{err}");
    // Vector's pseudo-message for unattached signals is skipped.
    let db = strict("BO_ 3221225472 VECTOR__INDEPENDENT_SIG_MSG: 0 Vector__XXX\n SG_ X : 0|8@1+ (1,0) [0|0] \"\" A\n")
        .expect("loads");
    assert!(db.messages().is_empty());
}
