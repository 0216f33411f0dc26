//! DBC files (parsed by can-dbc) compiled into an allocation-free codec.
