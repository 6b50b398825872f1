//! The `railnav` command line. Each subcommand's logic lives in library code
//! of its area; this file only parses and dispatches.

use clap::{Parser, Subcommand};

pub mod decode;
pub mod emit;
pub mod live;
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
        /// Override one stage setting: `stages.<stage>.<key>=<value>` (the
        /// value as TOML, else as a string). Repeatable. `${ENV}` in the file
        /// is replaced by the environment variable.
        #[arg(long = "set", value_name = "stages.STAGE.KEY=VALUE")]
        sets: Vec<String>,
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
        /// The `--set`s `railnav run` was given.
        #[arg(long = "set")]
        sets: Vec<String>,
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
    /// Decode a receiver capture (UBX, NMEA, NovAtel) into JSON lines of
    /// records and a counts summary; exit 3 if the stream lost data.
    Decode(decode::DecodeArgs),
    /// Send a KF-GINS survey as a receiver's byte stream (UBX, NMEA,
    /// NovAtel) over TCP, UDP or a serial port, with sensor-local IMU time.
    Emit(emit::EmitArgs),
    /// List the live channels of running pipelines (iceoryx2 service
    /// discovery): type, publishers, subscribers, rate read from the tap.
    Inspect(live::InspectArgs),
    /// Print a live channel as JSON lines (as `railnav mcap dump --format
    /// json`), read from its tap so the pipeline never waits; counts misses.
    Echo(live::EchoArgs),
    /// IMU noise from a static recording (KF-GINS IMU file) by the Allan
    /// deviation: prints an IMU profile (config/imu/*.toml format).
    Allan(crate::sim::allan::AllanArgs),
}

/// Runs the command line. A closed stdout (`railnav mcap dump F | head`)
/// ends the command quietly with success, like the Unix tools: the reader
/// has what it wanted.
pub fn main() -> anyhow::Result<()> {
    quiet_on_closed_stdout();
    match dispatch() {
        Err(e) if is_broken_pipe(&e) => Ok(()),
        r => r,
    }
}

/// True if `e` was caused by writing to a closed pipe.
pub fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// `print!` panics when stdout is a closed pipe (Rust ignores SIGPIPE):
/// that panic exits quietly with status 0; every other panic is reported
/// as before.
fn quiet_on_closed_stdout() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let p = info.payload();
        let msg = p
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| p.downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.starts_with("failed printing to stdout") && msg.contains("Broken pipe") {
            std::process::exit(0);
        }
        default(info);
    }));
}

/// Writes `text` to stdout, returning the error of a closed pipe.
fn print_out(text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes())?;
    out.flush()?;
    Ok(())
}

fn dispatch() -> anyhow::Result<()> {
    let cli = Cli::parse();
    crate::telemetry::init(cli.log_json);
    match cli.command {
        Command::Version => print_out(&format!(
            "railnav {} (channel layout v{})\n",
            env!("CARGO_PKG_VERSION"),
            crate::msg::LAYOUT_VERSION
        )),
        Command::Sim(a) => crate::sim::cli::run(a),
        Command::Stages { kind: None } => print_out(&crate::stages::kinds_table()),
        Command::Stages { kind: Some(k) } => print_out(&crate::stages::kind_text(&k)?),
        Command::Mcap(cmd) => mcap::run(cmd),
        Command::Run {
            pipeline,
            out,
            sets,
        } => exit_with(crate::pipeline::supervisor::run_cli(&pipeline, out, &sets)?),
        Command::Stage {
            name,
            pipeline,
            out,
            restarts,
            sets,
        } => exit_with(crate::pipeline::supervisor::stage_cli(
            &name, &pipeline, out, restarts, &sets,
        )?),
        Command::Report(args) => exit_with(crate::report::run(&args)?),
        Command::Process(args) => crate::process::run(&args),
        Command::Decode(args) => exit_with(decode::run(&args)?),
        Command::Emit(args) => emit::run(&args),
        Command::Inspect(args) => print_out(&live::inspect(&args)?),
        Command::Echo(args) => live::echo(&args),
        Command::Allan(args) => print_out(&crate::sim::allan::run(&args)?),
    }
}

/// Ends the process with `code` when it is not 0 (a command's own exit
/// status: failed run, stopped by a signal, exceedances, lost data).
fn exit_with(code: i32) -> anyhow::Result<()> {
    if code != 0 {
        std::process::exit(code);
    }
    Ok(())
}
