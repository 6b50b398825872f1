//! railnav: GNSS/INS track geometry, live and in post-processing.
//!
//! Layout (one formula, one home):
//! - [`msg`]: the channel message contract (repr(C), zero-copy);
//! - [`nav`]: earth model, rotations, mechanization, alignment, EKF, updates, smoothers (pure, no IPC);
//! - [`metrics`]: σ, σ1(L), Allan deviation over distance (paper eq. 1, 2/10, 5);
//! - [`geometry`]: chainage, versines, track irregularity indicators (eq. 7–8);
//! - [`sim`]: the trolley simulator with exact IMU/GNSS synthesis;
//! - [`io`]: KF-GINS text formats and YAML config, MCAP;
//! - [`stages`]: one file per stage kind, all behind the [`stages::api::Stage`] trait;
//! - [`transport`]: `shm` (iceoryx2) and `inproc` (crossbeam) runtimes;
//! - [`pipeline`]: the pipeline file, graph validation, the supervisor;
//! - [`cli`]: the `railnav` command line.

pub mod cli;
pub mod geometry;
pub mod io;
pub mod metrics;
pub mod msg;
pub mod nav;
pub mod pipeline;
pub mod process;
pub mod report;
pub mod sim;
pub mod stages;
pub mod telemetry;
pub mod transport;
