//! The in-process virtual bus.
