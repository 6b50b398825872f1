//! Stage kinds, one file each, all implementing [`api::Stage`].
pub mod api;
pub mod mcap_replay;
pub mod recorder;
pub mod sim_source;
