//! The SocketCAN backend.
