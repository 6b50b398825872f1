//! Stage kinds, one file each, all implementing [`api::Stage`].
//!
//! The registry: [`spec`] gives a kind's ports, [`build`] constructs an
//! instance from its pipeline-file settings. Add one arm to each (and the
//! kind's name to [`kinds`]) per stage kind.
pub mod api;
pub mod filter;
pub mod kfgins_files;
pub mod kfgins_source;
pub mod kfgins_writer;
pub mod mcap_replay;
pub mod mech;
pub mod monitor;
pub mod partial;
pub mod passthrough;
pub mod pattern_source;
pub mod recorder;
pub mod sim_source;
pub mod sink;
pub mod smoother;
pub mod timesync;

use api::{Stage, StageContext, StageSpec};

/// Every registered stage kind, in the order `railnav stages` lists them.
pub const SPECS: &[StageSpec] = &[
    kfgins_source::SPEC,
    kfgins_files::SPEC,
    sim_source::SPEC,
    mcap_replay::SPEC,
    pattern_source::SPEC,
    timesync::SPEC,
    mech::SPEC,
    filter::SPEC,
    smoother::SPEC,
    monitor::SPEC,
    kfgins_writer::SPEC,
    recorder::SPEC,
    sink::FILE_SINK,
    sink::STATS_SINK,
    passthrough::SPEC,
];

/// All registered stage kinds.
pub fn kinds() -> Vec<&'static str> {
    SPECS.iter().map(|s| s.kind).collect()
}

/// The static description of stage kind `kind`.
pub fn spec(kind: &str) -> Option<StageSpec> {
    SPECS.iter().find(|s| s.kind == kind).copied()
}

/// One port as `railnav stages` and docs/runtime.md show it: `name` (kind),
/// `?` optional, `(feedback)`, `*` any number of any kind.
fn port_text(p: &api::PortSpec) -> String {
    if p.wildcard {
        return format!("`{}`*", p.name);
    }
    format!(
        "`{}`{} ({}{})",
        p.name,
        if p.optional { "?" } else { "" },
        p.kind.name(),
        if p.feedback { ", feedback" } else { "" }
    )
}

/// The registry as a Markdown table (`railnav stages`; docs/runtime.md
/// carries the same rows, checked by a test).
pub fn kinds_table() -> String {
    let ports = |ps: &[api::PortSpec]| {
        if ps.is_empty() {
            "–".to_string()
        } else {
            ps.iter().map(port_text).collect::<Vec<_>>().join(", ")
        }
    };
    let mut t = String::from("| kind | inputs | outputs | what |\n|---|---|---|---|\n");
    for s in SPECS {
        t += &format!(
            "| `{}` | {} | {} | {} |\n",
            s.kind,
            ports(s.inputs),
            ports(s.outputs),
            s.description
        );
    }
    t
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
        "recorder" => Ok(Box::new(recorder::Recorder::new(settings, ctx)?)),
        "mcap_replay" => Ok(Box::new(mcap_replay::McapReplay::new(settings, ctx)?)),
        "mech" => Ok(Box::new(mech::MechStage::new(
            &nav_config(settings, ctx)?,
            &ctx.inputs_connected,
        )?)),
        "filter" => Ok(Box::new(filter::FilterStage::new(
            &nav_config(settings, ctx)?,
            &ctx.inputs_connected,
        )?)),
        "smoother" => Ok(Box::new(smoother::SmootherStage::new(settings, ctx)?)),
        "monitor" => Ok(Box::new(monitor::MonitorStage::new(settings, ctx)?)),
        "sim_source" => Ok(Box::new(sim_source::SimSource::new(settings, ctx)?)),
        "kfgins_writer" => Ok(Box::new(kfgins_writer::KfginsWriter::new(settings, ctx)?)),
        "kfgins_files" => Ok(Box::new(kfgins_files::KfginsFiles::new(settings, ctx)?)),
        _ => anyhow::bail!("unknown stage kind `{kind}`"),
    }
}

/// Navigation settings of the `mech` and `filter` stages. Both stages of a
/// pipeline must see the same settings, so the usual form is
/// `config = "path/to/config.yaml"`: a KF-GINS YAML (or railnav TOML) config,
/// resolved relative to the pipeline file and converted to SI by
/// [`crate::io::config`]. Without `config`, the table itself is a
/// [`crate::nav::config::FilterConfig`] in SI keys. An empty table is an
/// error, not the defaults: a filter on default noise figures runs, but on
/// nothing the survey's sensors promise.
pub fn nav_config(
    settings: &toml::Table,
    ctx: &StageContext,
) -> anyhow::Result<crate::nav::config::FilterConfig> {
    if settings.is_empty() {
        return Err(api::SettingError::new(
            "config",
            "missing: mech and filter have no default navigation settings; set `config = \"path/to/config.yaml\"` (a KF-GINS YAML or railnav TOML config, the same for both) or give the settings in SI keys",
        )
        .into());
    }
    if let Some(v) = settings.get("config") {
        let rel = v
            .as_str()
            .ok_or_else(|| anyhow::anyhow!("`config` must be a path string, got {v}"))?;
        if settings.len() > 1 {
            let extra: Vec<&String> = settings.keys().filter(|k| *k != "config").collect();
            anyhow::bail!(
                "with `config` set, the navigation settings come from that file; unexpected keys {extra:?}"
            );
        }
        let path = ctx.base_dir.join(rel);
        let cfg = crate::io::config::Config::load(&path)?;
        Ok(cfg.filter)
    } else {
        toml::Value::Table(settings.clone())
            .try_into()
            .map_err(|e| anyhow::anyhow!("navigation settings: {e}"))
    }
}
