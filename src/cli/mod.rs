//! The `railnav` command line. Each subcommand's logic lives in library code
//! of its area; this file only parses and dispatches.

use clap::{Parser, Subcommand};

pub mod mcap;

#[derive(Debug, Parser)]
#[command(
    name = "railnav",
    version,
    about = "GNSS/INS track geometry: streaming pipeline, post-processing, accuracy reports"
)]
pub struct Cli {
    /// Log as JSON lines (also RAILNAV_LOG_FORMAT=json). Filter with RUST_LOG.
    #[arg(long, global = true)]
    pub log_json: bool,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Print version information.
    Version,
    /// Simulate a trolley survey with truth (KF-GINS files, track truth, config).
    Sim(crate::sim::cli::SimArgs),
    /// Inspect and dump MCAP audit recordings (written by `recorder` stages).
    #[command(subcommand)]
    Mcap(mcap::McapCommand),
    /// Run a pipeline file: validate it, start every stage (one process each
    /// for transport = "shm", threads for "inproc"), supervise, print a summary.
    Run {
        /// The pipeline file (TOML), e.g. pipelines/demo.toml.
        pipeline: std::path::PathBuf,
        /// Where outputs, recordings and summary.json go (default out/<pipeline name>).
        #[arg(long)]
        out: Option<std::path::PathBuf>,
    },
    /// Run one stage of a pipeline in this process over iceoryx2 (started by `railnav run`).
    Stage {
        /// Stage name in the pipeline file.
        name: String,
        /// The pipeline file.
        #[arg(long)]
        pipeline: std::path::PathBuf,
        /// Output directory (as given to `railnav run --out`).
        #[arg(long)]
        out: Option<std::path::PathBuf>,
        /// How often the supervisor has restarted this stage (0 = fresh start).
        #[arg(long, default_value_t = 0)]
        restarts: u32,
    },
    /// List the stage kinds a pipeline file can use: ports (channel types),
    /// how many settings, and what they do; with KIND, every setting of that
    /// kind (type, default, unit, meaning).
    Stages {
        /// A stage kind, e.g. `timesync`: print its ports and settings.
        kind: Option<String>,
    },
    /// Relative accuracy and track-irregularity report from .nav outputs.
    Report(crate::report::ReportArgs),
    /// Post-process a KF-GINS config: forward filter + smoother, KF-GINS output files.
    Process(crate::process::ProcessArgs),
}

pub fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    crate::telemetry::init(cli.log_json);
    match cli.command {
        Command::Version => {
            println!(
                "railnav {} (channel layout v{})",
                env!("CARGO_PKG_VERSION"),
                crate::msg::LAYOUT_VERSION
            );
            Ok(())
        }
        Command::Sim(a) => crate::sim::cli::run(a),
        Command::Stages { kind: None } => {
            print!("{}", crate::stages::kinds_table());
            Ok(())
        }
        Command::Stages { kind: Some(k) } => {
            print!("{}", crate::stages::kind_text(&k)?);
            Ok(())
        }
        Command::Mcap(cmd) => mcap::run(cmd),
        Command::Run { pipeline, out } => {
            let code = crate::pipeline::supervisor::run_cli(&pipeline, out)?;
            if code != 0 {
                std::process::exit(code);
            }
            Ok(())
        }
        Command::Stage {
            name,
            pipeline,
            out,
            restarts,
        } => {
            let code = crate::pipeline::supervisor::stage_cli(&name, &pipeline, out, restarts)?;
            if code != 0 {
                std::process::exit(code);
            }
            Ok(())
        }
        Command::Report(args) => crate::report::run(&args),
        Command::Process(args) => crate::process::run(&args),
    }
}
