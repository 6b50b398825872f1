//! Stage kinds, one file each, all implementing [`api::Stage`].
pub mod api;
pub mod monitor;
