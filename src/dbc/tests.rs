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
