//! The pipeline file, its validation, and the supervisor.
pub mod file;
pub mod summary;
pub mod supervisor;

pub use file::{Channel, Overflow, Pipeline, PipelineError, StageInst, TransportKind};
