//! The `railnav` command line. Each subcommand's logic lives in library code
//! of its area; this file only parses and dispatches.

use clap::{Parser, Subcommand};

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
    /// Relative accuracy and track-irregularity report from .nav outputs.
    Report(crate::report::ReportArgs),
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
        Command::Report(args) => crate::report::run(&args),
    }
}
