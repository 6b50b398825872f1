//! The end-of-run summary: one row per stage.

pub use super::model::StageReport;

/// A plain-text table of the reports.
pub fn table(reports: &[StageReport]) -> String {
    let mut s = format!(
        "{:<14} {:<14} {:>8} {:>10} {:>10} {:>6} {:>11} {:>6} {:>8} {:>8} {:>8}  {}\n",
        "stage",
        "kind",
        "pid",
        "msgs_in",
        "msgs_out",
        "gaps",
        "undelivered",
        "missed",
        "rejected",
        "restarts",
        "wall_s",
        "ending"
    );
    for r in reports {
        s += &format!(
            "{:<14} {:<14} {:>8} {:>10} {:>10} {:>6} {:>11} {:>6} {:>8} {:>8} {:>8.2}  {}\n",
            r.name,
            r.kind,
            r.pid,
            r.msgs_in,
            r.msgs_out,
            r.gaps,
            r.undelivered,
            r.missed,
            r.rejected,
            r.restarts,
            r.wall_s,
            r.ending
        );
    }
    s
}

/// How the run ended, for `summary.json`.
#[derive(Debug, Clone)]
pub struct Ending<'a> {
    /// `finished`, `stopped` or `failed`.
    pub ending: &'a str,
    /// The signal that stopped the run (`SIGINT`, `SIGTERM`), if any.
    pub signal: Option<&'a str>,
    /// Why it failed (or which stage was stopped).
    pub reason: Option<&'a str>,
    pub wall_s: f64,
}

/// Write `summary.json` (the run's ending and the reports) into `dir`:
/// `ok` is true only for a run that `finished`.
pub fn write_json(
    dir: &std::path::Path,
    pipeline: &str,
    transport: &str,
    reports: &[StageReport],
    ending: &Ending<'_>,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    let v = serde_json::json!({
        "pipeline": pipeline,
        "transport": transport,
        "ok": ending.ending == "finished",
        "ending": ending.ending,
        "signal": ending.signal,
        "reason": ending.reason,
        "wall_s": ending.wall_s,
        "stages": reports,
    });
    let path = dir.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&v)?)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}
