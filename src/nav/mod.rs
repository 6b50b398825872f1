//! Navigation core: a pure library (no IPC).
pub mod earth;
pub mod rotation;
pub mod smoother;
