//! `railnav mcap ...`: inspect and dump MCAP audit recordings.

use std::path::PathBuf;

use clap::{Subcommand, ValueEnum};

use crate::io::mcap::{dump, info, DumpFormat};

#[derive(Debug, Subcommand)]
pub enum McapCommand {
    /// Channels, kinds, message counts, time span, sequence gaps and
    /// end-of-stream of a recording (reads and validates the whole file).
    Info {
        /// MCAP file written by a `recorder` stage.
        file: PathBuf,
    },
    /// Print the messages of a recording as CSV or JSON lines.
    Dump {
        /// MCAP file written by a `recorder` stage.
        file: PathBuf,
        /// Only this railnav channel (e.g. `nav.filter`).
        #[arg(long)]
        channel: Option<String>,
        /// csv: one table per kind, arrays expanded to columns; json: one object per line.
        #[arg(long, value_enum, default_value_t = Format::Csv)]
        format: Format,
    },
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum Format {
    Csv,
    Json,
}

pub fn run(cmd: McapCommand) -> anyhow::Result<()> {
    match cmd {
        McapCommand::Info { file } => {
            print!("{}", info(&file)?);
            Ok(())
        }
        McapCommand::Dump {
            file,
            channel,
            format,
        } => {
            let stdout = std::io::stdout();
            let mut out = std::io::BufWriter::new(stdout.lock());
            let f = match format {
                Format::Csv => DumpFormat::Csv,
                Format::Json => DumpFormat::Json,
            };
            let n = dump(&file, channel.as_deref(), f, &mut out)?;
            std::io::Write::flush(&mut out)?;
            tracing::info!("{n} messages dumped from {}", file.display());
            Ok(())
        }
    }
}
