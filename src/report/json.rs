//! report.json's blocks of one mode: accuracy per axis, verdict, passes,
//! counts, irregularity, and the EN 13848 track geometry.

use super::{scale_key, ModeResult};
use crate::geometry::irregularity::{channel_name, indicator_name, IrrConfig};
use crate::metrics::accuracy::{self, AccuracyConfig, AxisResult, AXIS_NAMES};
use crate::nav::earth::blh_from_ned_offset;
use nalgebra::Vector3;
use serde_json::{json, Map, Value};

pub(super) fn mm(v: Option<f64>) -> Value {
    v.map(|x| json!(x * 1e3)).unwrap_or(Value::Null)
}

fn axis_json(a: &AxisResult, scales: &[f64], limit_scale_m: f64) -> Value {
    let per = |v: &Vec<Option<f64>>| {
        let mut m = Map::new();
        for (k, l) in scales.iter().enumerate() {
            m.insert(scale_key(*l), mm(v.get(k).copied().flatten()));
        }
        Value::Object(m)
    };
    let li = scales
        .iter()
        .position(|&l| (l - limit_scale_m).abs() < 1e-9);
    let ell = li
        .and_then(|i| Some((a.std_m?, a.sigma1_m.get(i).copied().flatten()?)))
        .and_then(|(s, s1)| accuracy::corr_length_fit_m(s, s1, limit_scale_m));
    json!({
        "rms_mm": mm(a.rms_m),
        "sigma_eq1_mm": mm(a.sigma_eq1_m),
        "std_mm": mm(a.std_m),
        "corr_length_fit_m": ell,
        "sigma1_mm": per(&a.sigma1_m),
        "adev_mm": per(&a.adev_m),
        "oadev_mm": per(&a.oadev_m),
    })
}

fn irregularity_json(m: &ModeResult, icfg: &IrrConfig) -> Value {
    let (events, counts) = events_json(m);
    let max_mm = max_mm_json(m);
    let sections = sections_json(m);
    let dv_err = shortwave_error_vs_truth(m, icfg);
    json!({
        "n_passes": m.irregularity.len(),
        "dropped": {
            "non_increasing_chainage_points": m.irregularity.iter().map(|p| p.non_increasing_points).sum::<usize>(),
            "grid_points_outside_design": m.irregularity.iter().map(|p| p.outside_design_points).sum::<usize>(),
        },
        "limits_mm": {"shortwave_30m": icfg.short_limit_m * 1e3, "longwave_300m": icfg.long_limit_m * 1e3,
                      "midchord_10m": icfg.midchord_limit_m.map(|x| x * 1e3)},
        "n_events": counts, "max_mm": max_mm, "events": events, "sections": sections,
        "shortwave_error_vs_truth": if dv_err.is_empty() { Value::Null } else { Value::Object(dv_err) },
    })
}

/// Every irregularity event of the mode (with its position) and the number
/// of events per indicator and channel.
fn events_json(m: &ModeResult) -> (Vec<Value>, Map<String, Value>) {
    let mut events = Vec::new();
    let mut counts = Map::new();
    for (pi, p) in m.irregularity.iter().enumerate() {
        for e in &p.events {
            let g = &p.grid;
            let i = e.grid_index;
            let blh = blh_from_ned_offset(
                &Vector3::from(m.irr_origin),
                &Vector3::new(g.ne_m[i][0], g.ne_m[i][1], -g.up_m[i]),
            );
            events.push(json!({
                "pass": pi, "chainage_m": e.chainage_m,
                "lat_deg": blh[0].to_degrees(), "lon_deg": blh[1].to_degrees(), "h_m": blh[2],
                "value_mm": e.value_m * 1e3, "limit_mm": e.limit_m * 1e3, "run_m": e.run_m,
                "indicator": indicator_name(e.indicator), "channel": channel_name(e.channel),
            }));
            let k = format!(
                "{}_{}",
                indicator_name(e.indicator),
                channel_name(e.channel)
            );
            let c = counts.entry(k).or_insert(json!(0));
            *c = json!(c.as_u64().unwrap_or(0) + 1);
        }
    }
    (events, counts)
}

/// The largest |value| of each indicator and channel over all passes, mm.
fn max_mm_json(m: &ModeResult) -> Map<String, Value> {
    let mut max_mm = Map::new();
    for p in &m.irregularity {
        for (c, ch) in p.channels.iter().enumerate() {
            for (ind, s) in [
                ("shortwave_30m", &ch.dv_short_m),
                ("longwave_300m", &ch.dv_long_m),
                ("midchord_10m_dev", &ch.v_mid_dev_m),
            ] {
                let k = format!("{ind}_{}", channel_name(c as u8));
                let mx = s.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs())) * 1e3;
                let cur = max_mm.get(&k).and_then(|v| v.as_f64()).unwrap_or(0.0);
                max_mm.insert(k, json!(cur.max(mx)));
            }
        }
    }
    max_mm
}

/// The per-section statistics of every pass.
fn sections_json(m: &ModeResult) -> Vec<Value> {
    m.irregularity
        .iter()
        .enumerate()
        .flat_map(|(pi, p)| {
            p.sections.iter().map(move |s| {
                json!({"pass": pi, "start_m": s.start_m, "end_m": s.end_m, "channel": channel_name(s.channel), "n": s.n,
                       "residual_std_mm": mm(s.residual_std_m), "midchord_10m_dev_std_mm": mm(s.v_mid_dev_std_m)})
            })
        })
        .collect()
}

/// The shortwave ΔV against the truth's own (same design), per channel:
/// RMS and largest difference at the grid points both have. Empty without
/// a truth.
fn shortwave_error_vs_truth(m: &ModeResult, icfg: &IrrConfig) -> Map<String, Value> {
    let mut dv_err = Map::new();
    if m.truth_irregularity.is_empty() {
        return dv_err;
    }
    for c in 0..2 {
        let mut acc = crate::metrics::stats::SumSq::default();
        let mut mx = 0.0f64;
        for (p, t) in m.irregularity.iter().zip(&m.truth_irregularity) {
            let Some(&t0) = t.grid.chainage_m.first() else {
                continue;
            };
            for (i, c_m) in p.grid.chainage_m.iter().enumerate() {
                // both grids are multiples of the grid step: index arithmetic
                let jf = ((c_m - t0) / icfg.grid_m).round();
                if jf < 0.0 || jf as usize >= t.grid.len() {
                    continue;
                }
                let j = jf as usize;
                if (t.grid.chainage_m[j] - c_m).abs() > 1e-6 {
                    continue;
                }
                if let (Some(a), Some(b)) =
                    (p.channels[c].dv_short_m[i], t.channels[c].dv_short_m[j])
                {
                    acc.sum += (a - b).powi(2);
                    acc.n += 1;
                    mx = mx.max((a - b).abs());
                }
            }
        }
        dv_err.insert(
            channel_name(c as u8).into(),
            json!({"rms_mm": mm(acc.sqrt_mean()), "max_abs_mm": mx * 1e3, "n": acc.n}),
        );
    }
    dv_err
}

pub(super) fn mode_json(
    m: &ModeResult,
    acfg: &AccuracyConfig,
    icfg: &IrrConfig,
    scfg: &super::survey::SurveyConfig,
) -> Value {
    let mut o = Map::new();
    let empty = AxisResult::default();
    for (a, name) in AXIS_NAMES.iter().enumerate() {
        let r = m.accuracy.as_ref().map(|x| &x.pooled[a]).unwrap_or(&empty);
        o.insert(
            (*name).into(),
            axis_json(r, &acfg.scales_m, acfg.limit_scale_m),
        );
    }
    o.insert("reference".into(), json!(m.reference));
    o.insert(
        "predicted_relative".into(),
        m.predicted_relative
            .as_ref()
            .map(|p| super::predicted_rel::to_json(p, m.accuracy.as_ref(), &acfg.scales_m))
            .unwrap_or(Value::Null),
    );
    let li = acfg
        .scales_m
        .iter()
        .position(|&l| (l - acfg.limit_scale_m).abs() < 1e-9);
    let mut verdict = Map::new();
    if let (Some(acc), Some(li)) = (&m.accuracy, li) {
        for (a, name) in AXIS_NAMES.iter().enumerate() {
            let s1 = acc.pooled[a].sigma1_m.get(li).copied().flatten();
            let ad = acc.pooled[a].adev_m.get(li).copied().flatten();
            verdict.insert(
                (*name).into(),
                json!({"sigma1_ok": s1.map(|v| v <= acfg.sigma1_limit_m), "adev_ok": ad.map(|v| v <= acfg.adev_limit_m)}),
            );
        }
    }
    o.insert("verdict".into(), Value::Object(verdict));
    if let Some(acc) = &m.accuracy {
        let passes: Vec<Value> = acc
            .passes
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let mut pm = Map::new();
                pm.insert("index".into(), json!(i));
                pm.insert("direction".into(), json!(p.direction));
                pm.insert(
                    "t_start_s".into(),
                    if p.t_start_s.is_finite() {
                        json!(p.t_start_s)
                    } else {
                        Value::Null
                    },
                );
                pm.insert(
                    "t_end_s".into(),
                    if p.t_end_s.is_finite() {
                        json!(p.t_end_s)
                    } else {
                        Value::Null
                    },
                );
                pm.insert("n_grid".into(), json!(p.dist_m.len()));
                pm.insert(
                    "length_m".into(),
                    json!(p.dist_m.len().saturating_sub(1) as f64 * acfg.spacing_m),
                );
                for (a, name) in AXIS_NAMES.iter().enumerate() {
                    pm.insert(
                        (*name).into(),
                        axis_json(&p.axes[a], &acfg.scales_m, acfg.limit_scale_m),
                    );
                }
                Value::Object(pm)
            })
            .collect();
        o.insert("passes".into(), json!(passes));
        o.insert(
            "counts".into(),
            json!({"epochs_outside_reference": acc.outside_reference, "stopped_epochs": acc.stopped_epochs,
                   "dropped_short_passes": acc.dropped_short_passes, "non_increasing_points": acc.non_increasing_points}),
        );
    }
    o.insert("irregularity".into(), irregularity_json(m, icfg));
    o.insert(
        "track_geometry".into(),
        super::geometry_out::survey_json(&m.survey, scfg),
    );
    Value::Object(o)
}
