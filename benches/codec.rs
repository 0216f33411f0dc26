//! Codec benchmarks.
fn main() {
    divan::main();
}
