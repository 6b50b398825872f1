//! Stage kinds, one file each, all implementing [`api::Stage`].
//!
//! The registry: [`spec`] gives a kind's ports and declared settings,
//! [`build`] constructs an instance from its pipeline-file settings. A new
//! kind adds its `SPEC` to [`SPECS`] and one arm to [`build`].
pub mod api;
pub mod filter;
pub mod foxglove_server;
pub mod kfgins_files;
pub mod kfgins_source;
pub mod kfgins_writer;
pub mod mcap_replay;
pub mod mech;
pub mod monitor;
pub mod partial;
pub mod passthrough;
pub mod pattern_source;
pub mod receiver_source;
pub mod recorder;
#[cfg(test)]
mod registry_tests;
pub mod sim_source;
pub mod sink;
pub mod smoother;
pub mod timesync;

use api::{DefaultIs, Setting, Stage, StageContext, StageSpec, Ty};

/// Every registered stage kind, in the order `railnav stages` lists them.
pub const SPECS: &[StageSpec] = &[
    kfgins_source::SPEC,
    kfgins_files::SPEC,
    sim_source::SPEC,
    mcap_replay::SPEC,
    pattern_source::SPEC,
    receiver_source::SPEC,
    timesync::SPEC,
    mech::SPEC,
    filter::SPEC,
    smoother::SPEC,
    monitor::SPEC,
    kfgins_writer::SPEC,
    recorder::SPEC,
    foxglove_server::SPEC,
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
/// carries the same rows, checked by a test). `settings` counts the declared
/// settings, which `railnav stages KIND` lists.
pub fn kinds_table() -> String {
    let ports = |ps: &[api::PortSpec]| {
        if ps.is_empty() {
            "–".to_string()
        } else {
            ps.iter().map(port_text).collect::<Vec<_>>().join(", ")
        }
    };
    let mut t =
        String::from("| kind | inputs | outputs | settings | what |\n|---|---|---|---|---|\n");
    for s in SPECS {
        t += &format!(
            "| `{}` | {} | {} | {} | {} |\n",
            s.kind,
            ports(s.inputs),
            ports(s.outputs),
            s.settings.len(),
            s.description
        );
    }
    t
}

/// One kind as `railnav stages KIND` prints it: what it does, its ports and
/// every declared setting. An unknown kind is an error with a "did you mean".
pub fn kind_text(kind: &str) -> anyhow::Result<String> {
    let Some(s) = spec(kind) else {
        let hint = api::did_you_mean(kind, kinds().iter().copied())
            .map(|m| format!("; did you mean `{m}`?"))
            .unwrap_or_default();
        anyhow::bail!("unknown stage kind `{kind}` (`railnav stages` lists them){hint}");
    };
    let ports = |ps: &[api::PortSpec]| {
        if ps.is_empty() {
            "–".to_string()
        } else {
            ps.iter().map(port_text).collect::<Vec<_>>().join(", ")
        }
    };
    let mut t = format!(
        "`{}`: {}\n\ninputs: {}\noutputs: {}\n\n",
        s.kind,
        s.description,
        ports(s.inputs),
        ports(s.outputs)
    );
    if s.settings.is_empty() {
        t += "no settings\n";
    } else {
        t += &api::settings_table(s.settings);
    }
    if matches!(s.kind, "mech" | "filter") {
        t += &format!(
            "\nWithout `config`, the table itself is the navigation config in SI keys: {}\n",
            filter_config_keys().join(", ")
        );
    }
    Ok(t)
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
        "foxglove_server" => Ok(Box::new(foxglove_server::FoxgloveServer::new(
            settings, ctx,
        )?)),
        "mcap_replay" => Ok(Box::new(mcap_replay::McapReplay::new(settings, ctx)?)),
        "mech" => Ok(Box::new(mech::MechStage::new(
            &nav_config(settings, ctx)?,
            &ctx.inputs_connected,
        )?)),
        "filter" => Ok(Box::new(filter::FilterStage::from_settings(settings, ctx)?)),
        "smoother" => Ok(Box::new(smoother::SmootherStage::new(settings, ctx)?)),
        "monitor" => Ok(Box::new(monitor::MonitorStage::new(settings, ctx)?)),
        "sim_source" => Ok(Box::new(sim_source::SimSource::new(settings, ctx)?)),
        "kfgins_writer" => Ok(Box::new(kfgins_writer::KfginsWriter::new(settings, ctx)?)),
        "kfgins_files" => Ok(Box::new(kfgins_files::KfginsFiles::new(settings, ctx)?)),
        "receiver_source" => Ok(Box::new(receiver_source::ReceiverSource::new(
            settings, ctx,
        )?)),
        _ => anyhow::bail!("unknown stage kind `{kind}`"),
    }
}

/// The declared settings of the `mech` and `filter` stages (see [`nav_config`]).
pub const NAV_SETTINGS: &[Setting] = &[Setting::new(
    "config",
    Ty::Path,
    DefaultIs::Unset("the stage table is itself the navigation config, SI keys"),
    "",
    "KF-GINS YAML (or railnav TOML) config, relative to the pipeline file; give mech and filter the same",
)];

/// The declared settings of the `filter` stage: [`NAV_SETTINGS`] and the
/// sensors it may leave unfed on purpose.
pub const FILTER_SETTINGS: &[Setting] = &[
    NAV_SETTINGS[0],
    Setting::new(
        "ignore_sensors",
        Ty::Value,
        DefaultIs::Unset("none: every sensor the config names must be fed"),
        "",
        "sensors the config names that no input feeds on purpose: array of \"odo\", \"gnss_vel\"",
    ),
];

/// The keys of an inline navigation config: the fields of
/// [`crate::nav::config::FilterConfig`], as serde writes them.
pub fn filter_config_keys() -> Vec<String> {
    match toml::Table::try_from(crate::nav::config::FilterConfig::default()) {
        Ok(t) => t.keys().cloned().collect(),
        Err(e) => panic!("FilterConfig does not serialize to a TOML table: {e}"),
    }
}

/// The keys of an inline navigation config table: `config` and the
/// [`filter_config_keys`].
fn nav_keys() -> Vec<String> {
    let mut keys: Vec<String> = NAV_SETTINGS.iter().map(|s| s.name.to_string()).collect();
    keys.extend(filter_config_keys());
    keys
}

/// Every key a stage of `kind` takes (`None` for an unknown kind): its
/// declared settings, and for `mech` and `filter` the inline navigation
/// config's keys too. The loader's key checks and `railnav run --set` use
/// this list with [`api::check_keys`].
pub fn allowed_keys(kind: &str) -> Option<Vec<String>> {
    let spec = spec(kind)?;
    let mut keys: Vec<String> = spec.settings.iter().map(|s| s.name.to_string()).collect();
    if matches!(kind, "mech" | "filter") {
        for k in nav_keys() {
            if !keys.contains(&k) {
                keys.push(k);
            }
        }
    }
    Some(keys)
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
    Ok(nav_config_file(settings, ctx)?.0)
}

/// [`nav_config`] and, with `config`, the whole config file it came from.
pub fn nav_config_file(
    settings: &toml::Table,
    ctx: &StageContext,
) -> anyhow::Result<(
    crate::nav::config::FilterConfig,
    Option<crate::io::config::Config>,
)> {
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
        Ok((cfg.filter, Some(cfg)))
    } else {
        let known = nav_keys();
        let allowed: Vec<&str> = known.iter().map(String::as_str).collect();
        api::check_keys(settings, &allowed)?;
        let f = toml::Value::Table(settings.clone())
            .try_into()
            .map_err(|e| anyhow::anyhow!("navigation settings: {e}"))?;
        Ok((f, None))
    }
}
