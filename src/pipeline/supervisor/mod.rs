//! `railnav run PIPELINE [--out DIR]`: the supervisor.
//!
//! - validates the whole pipeline file (graph and every stage's settings);
//! - `transport = "inproc"`: runs every stage as a thread (no processes);
//! - `transport = "shm"`: cleans up dead iceoryx2 nodes, spawns every stage as
//!   `railnav stage NAME --pipeline FILE --out DIR` in its own process group,
//!   sinks first and sources last, each reporting READY on `health` before the
//!   next starts; then watches exit codes and heartbeats (`Health`), restarts a
//!   crashed (or hung) stage with exponential backoff after removing its dead
//!   node, and gives up (exit non-zero, with the reason) when a stage exceeds
//!   `max_restarts`;
//! - on SIGINT/SIGTERM: SIGTERM to the sources first; END_OF_STREAM then
//!   drains every stage downstream; stragglers get SIGTERM, then SIGKILL;
//!   exit 0;
//! - at the end prints a per-stage summary and writes `<out>/summary.json`.

mod display;
mod health;
mod lifecycle;
mod progress;
mod reports;
mod slots;

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::model::{Pipeline, PipelineError, StageReport, TransportKind};
use super::summary;
use crate::transport::shm;

/// Result of a supervised run.
#[derive(Debug)]
pub struct RunOutcome {
    pub ok: bool,
    pub reason: Option<String>,
    pub reports: Vec<StageReport>,
}

#[derive(Debug, Clone)]
pub struct RunOptions {
    pub out_dir: PathBuf,
    /// Wait for END_OF_STREAM to drain after a stop, before SIGTERM.
    pub drain_timeout: Duration,
    /// A stage is considered hung after this long without a heartbeat.
    pub hung_timeout: Duration,
    /// The `railnav` executable to spawn stages with.
    pub exe: PathBuf,
}

impl RunOptions {
    pub fn new(out_dir: PathBuf) -> anyhow::Result<Self> {
        Ok(Self {
            out_dir,
            drain_timeout: Duration::from_secs(15),
            hung_timeout: Duration::from_secs(20),
            exe: std::env::current_exe()?,
        })
    }
}

/// Set by SIGINT/SIGTERM in the supervisor.
fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, flag.clone())?;
    }
    Ok(flag)
}

/// `railnav run`: the whole run, printing the summary. Returns the process exit code.
pub fn run_cli(path: &Path, out: Option<PathBuf>) -> anyhow::Result<i32> {
    shm::quiet_iceoryx2_log();
    let p = Pipeline::load(path, false)?;
    let out_dir = out.unwrap_or_else(|| PathBuf::from("out").join(&p.name));
    std::fs::create_dir_all(&out_dir).map_err(|e| anyhow::anyhow!("{}: {e}", out_dir.display()))?;
    let mut problems = p.check_settings(Some(&out_dir));
    if !problems.is_empty() {
        problems.sort_by_key(|p| p.line);
        let file = path.to_path_buf();
        return Err(PipelineError { file, problems }.into());
    }
    let stop = stop_flag()?;
    let opts = RunOptions::new(out_dir.clone())?;
    let t0 = Instant::now();
    let outcome = run(&p, &opts, &stop)?;
    let transport = p.transport.name();
    summary::write_json(&out_dir, &p.name, transport, &outcome.reports, outcome.ok)?;
    println!(
        "pipeline `{}` ({transport}) {} in {:.2} s; outputs in {}",
        p.name,
        if outcome.ok { "finished" } else { "FAILED" },
        t0.elapsed().as_secs_f64(),
        out_dir.display()
    );
    print!("{}", summary::table(&outcome.reports));
    if let Some(r) = &outcome.reason {
        eprintln!("railnav: error: {r}");
    }
    Ok(if outcome.ok { 0 } else { 1 })
}

/// Run a validated pipeline until it ends, is stopped, or fails.
pub fn run(p: &Pipeline, opts: &RunOptions, stop: &AtomicBool) -> anyhow::Result<RunOutcome> {
    match p.transport {
        TransportKind::Inproc => {
            let reports =
                crate::transport::inproc::run_pipeline(p, &opts.out_dir, stop, opts.drain_timeout)?;
            Ok(RunOutcome {
                ok: true,
                reason: None,
                reports,
            })
        }
        TransportKind::Shm => slots::Supervisor::new(p, opts)?.run(stop),
    }
}

/// `railnav stage NAME --pipeline FILE`: run one stage in this process (shm).
pub fn stage_cli(
    name: &str,
    pipeline: &Path,
    out: Option<PathBuf>,
    restarts: u32,
) -> anyhow::Result<i32> {
    shm::quiet_iceoryx2_log();
    let p = Pipeline::load(pipeline, false)?;
    let out_dir = out.unwrap_or_else(|| PathBuf::from("out").join(&p.name));
    shm::install_stop_signals()?;
    let ending = shm::run_stage(&p, name, &out_dir, restarts)?;
    tracing::debug!(stage = name, ?ending, "stage process exits");
    Ok(0)
}

impl Pipeline {
    /// The stage loop's spin setting (`spin_us`, `spin_lead_us`). Defined
    /// here, above both the model and the transports, which it joins.
    pub fn spin_config(&self) -> crate::transport::spin::SpinConfig {
        crate::transport::spin::SpinConfig {
            budget: Duration::from_micros(self.spin_us),
            lead: Duration::from_micros(self.spin_lead_us),
        }
    }
}
