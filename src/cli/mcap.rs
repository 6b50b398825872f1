//! `railnav mcap ...`: inspect, dump and export MCAP audit recordings.

use std::path::PathBuf;

use clap::{Subcommand, ValueEnum};

use crate::io::mcap::{dump, export, info, recover, DumpFormat, ExportFormat, ExportTarget};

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
    /// Export one recorded channel: CSV, JSON lines, or (a `nav` or
    /// `smoothed` channel) a KF-GINS .nav file that `railnav report` reads.
    Export {
        /// MCAP file written by a `recorder` stage.
        file: PathBuf,
        /// The railnav channel (e.g. `nav.filter`).
        #[arg(long)]
        channel: String,
        #[arg(long, value_enum)]
        format: ExportFmt,
        /// Output file (required for kfgins; csv and jsonl default to stdout).
        #[arg(long, short)]
        out: Option<PathBuf>,
        /// GPS week of a recording whose times are seconds of week (kfgins);
        /// a recording in continuous GPS seconds carries its week.
        #[arg(long)]
        gps_week: Option<u32>,
    },
    /// Write a complete file (summary, indexes, statistics) from a
    /// recording whose recorder was killed: every complete chunk is kept;
    /// prints how many messages and chunks were kept and what was cut.
    Recover {
        /// The damaged MCAP file.
        file: PathBuf,
        /// Output file (default: FILE with `.recovered.mcap`).
        #[arg(long, short)]
        out: Option<PathBuf>,
    },
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum Format {
    Csv,
    Json,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ExportFmt {
    Csv,
    Jsonl,
    Kfgins,
}

pub fn run(cmd: McapCommand) -> anyhow::Result<()> {
    match cmd {
        McapCommand::Info { file } => {
            let text = info(&file)?.to_string();
            let mut out = std::io::stdout().lock();
            std::io::Write::write_all(&mut out, text.as_bytes())?;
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
        McapCommand::Export {
            file,
            channel,
            format,
            out,
            gps_week,
        } => {
            let f = match format {
                ExportFmt::Csv => ExportFormat::Csv,
                ExportFmt::Jsonl => ExportFormat::Jsonl,
                ExportFmt::Kfgins => ExportFormat::Kfgins,
            };
            let n = match &out {
                Some(path) => export(&file, &channel, f, gps_week, ExportTarget::File(path))?,
                None => {
                    let stdout = std::io::stdout();
                    let mut w = std::io::BufWriter::new(stdout.lock());
                    let n = export(&file, &channel, f, gps_week, ExportTarget::Stream(&mut w))?;
                    std::io::Write::flush(&mut w)?;
                    n
                }
            };
            tracing::info!("{n} messages of {channel} exported from {}", file.display());
            Ok(())
        }
        McapCommand::Recover { file, out } => {
            let out = out.unwrap_or_else(|| {
                let stem = file.to_string_lossy();
                let stem = stem.strip_suffix(".mcap").unwrap_or(&stem);
                PathBuf::from(format!("{stem}.recovered.mcap"))
            });
            let report = recover(&file, &out)?;
            let mut o = std::io::stdout().lock();
            std::io::Write::write_all(&mut o, report.to_string().as_bytes())?;
            Ok(())
        }
    }
}
