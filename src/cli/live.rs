//! `railnav inspect` and `railnav echo`: outside views of running pipelines
//! (logic in [`crate::transport::shm::live`]).

use std::time::Duration;

use clap::Args;

use crate::transport::shm::live;

#[derive(Debug, Args)]
pub struct InspectArgs {
    /// Only this pipeline (its `[pipeline] name`).
    #[arg(long)]
    pub pipeline: Option<String>,
    /// Print JSON (an array of channels) instead of the table.
    #[arg(long)]
    pub json: bool,
    /// How long to read each channel's tap to measure its rate, ms (0: no rates).
    #[arg(long, default_value_t = 1000)]
    pub window_ms: u64,
}

#[derive(Debug, Args)]
pub struct EchoArgs {
    /// The channel, e.g. `nav.filter`.
    pub channel: String,
    /// The pipeline (needed when several running pipelines have the channel).
    #[arg(long)]
    pub pipeline: Option<String>,
    /// Stop after N messages (0: until END_OF_STREAM or Ctrl-C).
    #[arg(long, default_value_t = 0)]
    pub count: u64,
}

pub fn inspect(a: &InspectArgs) -> anyhow::Result<String> {
    let chans = if a.window_ms == 0 {
        live::live_channels(a.pipeline.as_deref())?
    } else {
        live::inspect(a.pipeline.as_deref(), Duration::from_millis(a.window_ms))?
    };
    if let Some(p) = &a.pipeline {
        if chans.is_empty() {
            let mut running: Vec<String> = live::live_channels(None)?
                .into_iter()
                .map(|c| c.pipeline)
                .collect();
            running.dedup();
            let running = if running.is_empty() {
                "none".to_string()
            } else {
                running.join(", ")
            };
            anyhow::bail!("no running pipeline `{p}` (running: {running})");
        }
    }
    Ok(if a.json {
        serde_json::to_string_pretty(&chans)? + "\n"
    } else {
        live::table(&chans)
    })
}

pub fn echo(a: &EchoArgs) -> anyhow::Result<()> {
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let st = live::echo(&a.channel, a.pipeline.as_deref(), a.count, &mut out)?;
    std::io::Write::flush(&mut out)?;
    if st.missed > 0 {
        tracing::warn!(
            "echo {}: {} messages printed, {} missed (overwritten on the tap before they were read)",
            a.channel,
            st.printed,
            st.missed
        );
    } else {
        tracing::info!(
            "echo {}: {} messages printed, 0 missed",
            a.channel,
            st.printed
        );
    }
    Ok(())
}
