//! The σ1(L)/ADEV(L) a run predicted from its smoother's covariances
//! (`nav::smoother::relative`), read from the run's `summary.json`
//! (`railnav process` writes its `predicted_relative` object,
//! `process::predicted_json`), and its ratio to the measured figures.

use crate::metrics::accuracy::AccuracyResult;
use crate::nav::smoother::relative::RelativePrediction;
use anyhow::Context;
use serde_json::{json, Value};
use std::path::Path;

/// The prediction of a run's `summary.json` (`None`: the run made none, e.g.
/// no full-run RTS).
pub fn read(path: &Path) -> anyhow::Result<Option<RelativePrediction>> {
    let txt = std::fs::read_to_string(path)
        .with_context(|| format!("--predicted {}: cannot read", path.display()))?;
    let v: Value = serde_json::from_str(&txt).with_context(|| {
        format!(
            "--predicted {}: not JSON (expected a run's summary.json)",
            path.display()
        )
    })?;
    let p = match v.get("predicted_relative") {
        None => anyhow::bail!(
            "--predicted {}: no `predicted_relative` (expected the summary.json of `railnav process`)",
            path.display()
        ),
        Some(Value::Null) => return Ok(None),
        Some(p) => p,
    };
    let bad = |what: &str| {
        anyhow::anyhow!(
            "--predicted {}: predicted_relative.{what}: expected a number",
            path.display()
        )
    };
    let scale_m = p["scale_m"].as_f64().ok_or_else(|| bad("scale_m"))?;
    let m = |block: &str, axis: &str| -> anyhow::Result<Option<f64>> {
        match &p[block][axis] {
            Value::Null => Ok(None),
            x => x
                .as_f64()
                .map(|mm| Some(mm * 1e-3))
                .ok_or_else(|| bad(&format!("{block}.{axis}"))),
        }
    };
    Ok(Some(RelativePrediction {
        scale_m,
        sigma1_m: [m("sigma1_mm", "lateral")?, m("sigma1_mm", "vertical")?],
        adev_m: [m("adev_mm", "lateral")?, m("adev_mm", "vertical")?],
        pairs: p["pairs"].as_u64().ok_or_else(|| bad("pairs"))? as usize,
        cluster_pairs: p["cluster_pairs"]
            .as_u64()
            .ok_or_else(|| bad("cluster_pairs"))? as usize,
    }))
}

/// Predicted ÷ measured per statistic and axis ([σ1, ADEV] × [lateral,
/// vertical]) at the prediction's scale, when the accuracy has that scale.
pub fn over_measured(
    p: &RelativePrediction,
    acc: &AccuracyResult,
    scales_m: &[f64],
) -> Option<[[Option<f64>; 2]; 2]> {
    let i = scales_m
        .iter()
        .position(|&l| (l - p.scale_m).abs() < 1e-9)?;
    let mut r = [[None; 2]; 2];
    for ax in 0..2 {
        // accuracy axes: 0 along, 1 lateral, 2 vertical
        let a = &acc.pooled[ax + 1];
        let ratio = |pred: Option<f64>, meas: Option<f64>| {
            pred.zip(meas).filter(|(_, m)| *m > 0.0).map(|(p, m)| p / m)
        };
        r[0][ax] = ratio(p.sigma1_m[ax], a.sigma1_m.get(i).copied().flatten());
        r[1][ax] = ratio(p.adev_m[ax], a.adev_m.get(i).copied().flatten());
    }
    Some(r)
}

/// report.json's `predicted_relative` of a mode.
pub fn to_json(p: &RelativePrediction, acc: Option<&AccuracyResult>, scales_m: &[f64]) -> Value {
    let mm = |v: Option<f64>| v.map(|x| x * 1e3);
    let ratios = acc.and_then(|a| over_measured(p, a, scales_m));
    json!({
        "scale_m": p.scale_m,
        "sigma1_mm": {"lateral": mm(p.sigma1_m[0]), "vertical": mm(p.sigma1_m[1])},
        "adev_mm": {"lateral": mm(p.adev_m[0]), "vertical": mm(p.adev_m[1])},
        "pairs": p.pairs,
        "cluster_pairs": p.cluster_pairs,
        "over_measured": ratios.map(|r| json!({
            "sigma1": {"lateral": r[0][0], "vertical": r[0][1]},
            "adev": {"lateral": r[1][0], "vertical": r[1][1]},
        })),
    })
}
