//! One file per subcommand: the thin shells that read files and buses and call the pure cores.

pub mod decode;
pub mod encode;
