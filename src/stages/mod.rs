//! Stage kinds, one file each, all implementing [`api::Stage`].
pub mod api;
pub mod kfgins_writer;
pub mod mcap_replay;
pub mod recorder;
pub mod smoother;
