//! Stage kinds, one file each, all implementing [`api::Stage`].
//!
//! The registry: [`spec`] gives a kind's ports, [`build`] constructs an
//! instance from its pipeline-file settings. Add one arm to each (and the
//! kind's name to [`kinds`]) per stage kind.
pub mod api;
pub mod kfgins_source;
pub mod kfgins_writer;
pub mod mcap_replay;
pub mod passthrough;
pub mod pattern_source;
pub mod recorder;
pub mod sim_source;
pub mod sink;
pub mod timesync;

use api::{Stage, StageContext, StageSpec};

/// All registered stage kinds.
pub fn kinds() -> Vec<&'static str> {
    vec![
        passthrough::SPEC.kind,
        sink::FILE_SINK.kind,
        sink::STATS_SINK.kind,
        timesync::SPEC.kind,
        kfgins_source::SPEC.kind,
        pattern_source::SPEC.kind,
        smoother::SPEC.kind,
        kfgins_writer::SPEC.kind,
    ]
}

/// The static description of stage kind `kind`.
pub fn spec(kind: &str) -> Option<StageSpec> {
    match kind {
        "passthrough" => Some(passthrough::SPEC),
        "file_sink" => Some(sink::FILE_SINK),
        "stats_sink" => Some(sink::STATS_SINK),
        "timesync" => Some(timesync::SPEC),
        "kfgins_source" => Some(kfgins_source::SPEC),
        "pattern_source" => Some(pattern_source::SPEC),
        "smoother" => Some(smoother::SPEC),
        "kfgins_writer" => Some(kfgins_writer::SPEC),
        _ => None,
    }
}

/// Build an instance of `kind` from its settings (the stage table minus
/// `kind`, `inputs`, `outputs`). Errors about a setting should be an
/// [`api::SettingError`] so the pipeline loader can name its line.
pub fn build(
    kind: &str,
    settings: &toml::Table,
    ctx: &StageContext,
) -> anyhow::Result<Box<dyn Stage>> {
    match kind {
        "passthrough" => Ok(Box::new(passthrough::Passthrough::new(settings, ctx)?)),
        "file_sink" => Ok(Box::new(sink::FileSink::new(settings, ctx)?)),
        "stats_sink" => Ok(Box::new(sink::StatsSink::new(settings, ctx)?)),
        "timesync" => Ok(Box::new(timesync::TimeSync::new(settings, ctx)?)),
        "kfgins_source" => Ok(Box::new(kfgins_source::KfginsSource::new(settings, ctx)?)),
        "pattern_source" => Ok(Box::new(pattern_source::PatternSource::new(settings, ctx)?)),
        "smoother" => Ok(Box::new(smoother::SmootherStage::new(settings, ctx)?)),
        "kfgins_writer" => Ok(Box::new(kfgins_writer::KfginsWriter::new(settings, ctx)?)),
        _ => anyhow::bail!("unknown stage kind `{kind}`"),
    }
}
pub mod filter;
pub mod mech;
pub mod monitor;
pub mod smoother;
