//! Checks of a config against its DBC files, and the bus-load budget.
