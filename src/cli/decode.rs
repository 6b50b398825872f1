//! `railnav decode`: a receiver capture (UBX, NMEA, NovAtel) as JSON lines.
//!
//! One JSON object per decoded record on stdout, then one `"type":"counts"`
//! object with everything the decoder counted. A stream that lost data (bad
//! checksums, resyncs, malformed or truncated frames) exits with status 3
//! after printing it all; a summary line goes to stderr.

use std::io::{BufWriter, Read, Write};
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::io::receiver::{self, json, DecoderOptions, Format};

/// Exit status of a decode whose stream lost data.
pub const EXIT_LOST_DATA: i32 = 3;

#[derive(Debug, Args)]
pub struct DecodeArgs {
    /// The receiver protocol: ubx, nmea or novatel.
    #[arg(long)]
    pub format: Format,
    /// The capture file, or `-` for standard input.
    pub input: PathBuf,
    /// Print only the counts, not the records.
    #[arg(long)]
    pub counts_only: bool,
    /// NovAtel: IMU type for RAWIMU/RAWIMUS logs, which do not carry it
    /// (a code such as 58, or a name such as HG4930_AN01).
    #[arg(long)]
    pub imu_type: Option<String>,
    /// UBX: seconds per tick of ESF sensor time tags (default 0.001).
    #[arg(long)]
    pub esf_tick_s: Option<f64>,
}

fn decoder(a: &DecodeArgs) -> anyhow::Result<Box<dyn receiver::Decoder + Send>> {
    let options = DecoderOptions::parse(a.format, a.imu_type.as_deref(), a.esf_tick_s)
        .map_err(|e| anyhow::anyhow!("--{}: {e}", e.key.replace('_', "-")))?;
    Ok(a.format.decoder_with(&options))
}

/// Writes records as JSON lines, keeping the first write error.
struct JsonLines<W: Write> {
    out: W,
    err: Option<std::io::Error>,
    counts_only: bool,
}

impl<W: Write> JsonLines<W> {
    fn write(&mut self, r: &receiver::Record) {
        if !self.counts_only && self.err.is_none() {
            if let Err(e) = writeln!(self.out, "{}", json::record(r)) {
                self.err = Some(e);
            }
        }
    }
}

/// Decode the input; returns the exit status (0, or [`EXIT_LOST_DATA`]).
pub fn run(a: &DecodeArgs) -> anyhow::Result<i32> {
    let mut d = decoder(a)?;
    let mut input: Box<dyn Read> = if a.input.as_os_str() == "-" {
        Box::new(std::io::stdin().lock())
    } else {
        Box::new(
            std::fs::File::open(&a.input)
                .with_context(|| format!("{}: cannot open", a.input.display()))?,
        )
    };
    let mut js = JsonLines {
        out: BufWriter::new(std::io::stdout().lock()),
        err: None,
        counts_only: a.counts_only,
    };
    let mut buf = vec![0u8; 64 * 1024];
    loop {
        let n = match input.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e).with_context(|| format!("{}: read failed", a.input.display())),
        };
        d.push(&buf[..n], &mut |r, _| js.write(r));
        if js.err.is_some() {
            break;
        }
    }
    d.finish(&mut |r, _| js.write(r));
    if let Some(e) = js.err {
        return Err(e.into());
    }
    let mut out = js.out;
    let c = *d.counts();
    writeln!(out, "{}", json::counts(&c))?;
    out.flush()?;
    let lost = !c.clean();
    eprintln!(
        "{}: {} {} records from {} bytes ({} frames); bad checksums {}, resyncs {} ({} bytes skipped), malformed {}, truncated {}, no record {}, unknown types {}{}",
        a.input.display(),
        a.format,
        c.records,
        c.bytes,
        c.frames,
        c.bad_checksum,
        c.resyncs,
        c.skipped_bytes,
        c.malformed,
        c.truncated,
        c.no_record,
        c.unknown.total(),
        if lost { " — data lost" } else { "" }
    );
    Ok(if lost { EXIT_LOST_DATA } else { 0 })
}
