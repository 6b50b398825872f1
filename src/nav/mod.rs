//! Navigation core: a pure library (no IPC).
pub mod config;
pub mod earth;
pub mod ekf;
pub mod mech;
pub mod rotation;
pub mod smoother;
pub mod state;
pub mod updates;
