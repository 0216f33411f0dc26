//! Trajectories (book ch. 9) and controllers (ch. 10), as plain structs with no I/O.
