//! File formats at the edges: KF-GINS text files and YAML config, MCAP.
pub mod mcap;
pub mod raw;
