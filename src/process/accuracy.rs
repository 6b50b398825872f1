//! Accuracy of the outputs against the config's `truthpath`.

use anyhow::Context;
use std::path::PathBuf;

use crate::io::config::Config;
use crate::io::kfgins::output_names::{FILTER_NAV, SMOOTHED_NAV};
use crate::io::navfile::read_trajectory;
use crate::metrics::accuracy::Trajectory;

/// Pooled figures of one output against the reference, m.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AccuracySummary {
    /// [along, lateral, vertical].
    pub rms_m: [Option<f64>; 3],
    pub sigma1_5m_m: [Option<f64>; 3],
    pub adev_5m_m: [Option<f64>; 3],
    pub passes: usize,
}

/// σ1(5 m), ADEV(5 m) and RMS per track axis of `est` against `reference`
/// (paper section 2, [`crate::metrics::accuracy`] with its defaults).
pub fn accuracy_summary(
    est: &Trajectory,
    reference: &Trajectory,
) -> anyhow::Result<AccuracySummary> {
    use crate::metrics::accuracy::{compute, AccuracyConfig};
    let cfg = AccuracyConfig::default();
    let i5 = cfg
        .scales_m
        .iter()
        .position(|&l| l == 5.0)
        .ok_or_else(|| anyhow::anyhow!("no 5 m scale in the accuracy config"))?;
    let r = compute(est, reference, &cfg)?;
    let mut s = AccuracySummary {
        passes: r.passes.len(),
        ..Default::default()
    };
    for a in 0..3 {
        s.rms_m[a] = r.pooled[a].rms_m;
        s.sigma1_5m_m[a] = r.pooled[a].sigma1_m.get(i5).copied().flatten();
        s.adev_5m_m[a] = r.pooled[a].adev_m.get(i5).copied().flatten();
    }
    Ok(s)
}

/// The filter and smoothed outputs among `files` against `truthpath`
/// (empty without one).
pub fn against_truth(
    cfg: &Config,
    files: &[PathBuf],
) -> anyhow::Result<Vec<(String, AccuracySummary)>> {
    let Some(tp) = &cfg.truth_path else {
        return Ok(Vec::new());
    };
    let truth = read_trajectory(tp).with_context(|| format!("truthpath {}", tp.display()))?;
    let mut out = Vec::new();
    for (label, name) in [("filter", FILTER_NAV), ("smoothed", SMOOTHED_NAV)] {
        if let Some(p) = files
            .iter()
            .find(|p| p.file_name().is_some_and(|n| n == name))
        {
            let est = read_trajectory(p)?;
            out.push((label.to_string(), accuracy_summary(&est, &truth)?));
        }
    }
    Ok(out)
}
