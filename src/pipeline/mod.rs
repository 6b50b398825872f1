//! The pipeline file, its validation, and the supervisor.
