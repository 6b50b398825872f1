//! Track irregularity of one pass: chainage grid of the rail contact point,
//! design, versine deviations, ΔV indicators (paper eq. 7–8, Table 1), 10 m
//! mid-chord versine, exceedance events and 200 m section standard deviations.

use super::chainage::Polyline;
use super::design::{fit_local_cubic, interp_sorted};
use super::versine::{
    delta_v_series, midchord_series, versine_horizontal, versine_vertical, ChordSpec,
};
use crate::metrics::distance::resample_uniform;
use crate::msg::{indicator, irr_channel};

#[derive(Debug, Clone)]
pub struct IrrConfig {
    pub grid_m: f64,
    /// Shortwave: chord, spacing, limit (30 m, 5 m, 2 mm).
    pub short_chord_m: f64,
    pub short_spacing_m: f64,
    pub short_limit_m: f64,
    /// Longwave: 300 m, 150 m, 10 mm.
    pub long_chord_m: f64,
    pub long_spacing_m: f64,
    pub long_limit_m: f64,
    /// Mid-chord versine chord (10 m) and optional limit on its deviation.
    pub midchord_m: f64,
    pub midchord_limit_m: Option<f64>,
    /// Section length for the standard deviations (200 m).
    pub section_m: f64,
    /// Half window of the fitted design line (local cubic), m.
    pub fit_half_window_m: f64,
}

impl Default for IrrConfig {
    fn default() -> Self {
        Self {
            grid_m: 0.625,
            short_chord_m: 30.0,
            short_spacing_m: 5.0,
            short_limit_m: 2e-3,
            long_chord_m: 300.0,
            long_spacing_m: 150.0,
            long_limit_m: 10e-3,
            midchord_m: 10.0,
            midchord_limit_m: None,
            section_m: 200.0,
            fit_half_window_m: 150.0,
        }
    }
}

/// Geometry on a uniform chainage grid (NED components relative to the
/// report origin; `up` = −down).
#[derive(Debug, Clone, Default)]
pub struct GeomGrid {
    pub chainage_m: Vec<f64>,
    pub ne_m: Vec<[f64; 2]>,
    pub up_m: Vec<f64>,
}

impl GeomGrid {
    pub fn len(&self) -> usize {
        self.chainage_m.len()
    }
    pub fn is_empty(&self) -> bool {
        self.chainage_m.is_empty()
    }
    /// Resample time-ordered NED points (with their chainage) on the grid.
    /// Non-increasing chainage points are skipped; returns their count.
    pub fn from_points(chainage_m: &[f64], ned_m: &[[f64; 3]], grid_m: f64) -> (Self, usize) {
        let mut idx: Vec<usize> = (0..chainage_m.len()).collect();
        if chainage_m.len() >= 2 && chainage_m[chainage_m.len() - 1] < chainage_m[0] {
            idx.reverse();
        }
        let x: Vec<f64> = idx.iter().map(|&i| chainage_m[i]).collect();
        let v: Vec<[f64; 3]> = idx.iter().map(|&i| ned_m[i]).collect();
        let g = resample_uniform(&x, &v, grid_m);
        (
            Self {
                chainage_m: g.x_m,
                ne_m: g.values.iter().map(|p| [p[0], p[1]]).collect(),
                up_m: g.values.iter().map(|p| -p[2]).collect(),
            },
            g.non_increasing,
        )
    }
    fn slice(&self, a: usize, b: usize) -> Self {
        Self {
            chainage_m: self.chainage_m[a..b].to_vec(),
            ne_m: self.ne_m[a..b].to_vec(),
            up_m: self.up_m[a..b].to_vec(),
        }
    }
}

/// Where the design comes from.
#[derive(Debug, Clone)]
pub enum DesignSource {
    /// Fitted smooth line (local cubic, [`IrrConfig::fit_half_window_m`]).
    Fitted,
    /// Design centre line: chainage and NED points (same origin).
    Coordinates {
        chainage_m: Vec<f64>,
        ned_m: Vec<[f64; 3]>,
    },
    /// Design curvature [horizontal, vertical] per chainage, 1/m.
    Curvature {
        chainage_m: Vec<f64>,
        curv_1pm: Vec<[f64; 2]>,
    },
}

enum DesignGrid {
    Geom(GeomGrid),
    Curv(Vec<[f64; 2]>),
}

/// One channel's series on the grid (`None` where the chord does not fit).
#[derive(Debug, Clone, Default)]
pub struct ChannelSeries {
    pub dv_short_m: Vec<Option<f64>>,
    pub dv_long_m: Vec<Option<f64>>,
    /// Mid-chord versine, measured, and its deviation from design.
    pub v_mid_m: Vec<Option<f64>>,
    pub v_mid_dev_m: Vec<Option<f64>>,
    /// Measured − design position (vertical: up; lateral: right of the design
    /// line); `None` in curvature mode.
    pub residual_m: Vec<Option<f64>>,
}

/// An exceedance: the peak of a run of values above the limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IrrEvent {
    pub chainage_m: f64,
    pub grid_index: usize,
    pub value_m: f64,
    pub limit_m: f64,
    pub indicator: u8,
    pub channel: u8,
    /// Length of the run above the limit, m.
    pub run_m: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SectionStd {
    pub start_m: f64,
    pub end_m: f64,
    pub channel: u8,
    pub n: usize,
    /// Std (mean removed) of the residual and of the mid-chord versine deviation, m.
    pub residual_std_m: Option<f64>,
    pub v_mid_dev_std_m: Option<f64>,
}

#[derive(Debug, Clone, Default)]
pub struct PassIrregularity {
    pub grid: GeomGrid,
    /// [vertical, lateral] in [`irr_channel`] order.
    pub channels: [ChannelSeries; 2],
    pub events: Vec<IrrEvent>,
    pub sections: Vec<SectionStd>,
    pub non_increasing_points: usize,
    /// Grid points of the pass outside the design's chainage span (dropped).
    pub outside_design_points: usize,
}

pub fn channel_name(c: u8) -> &'static str {
    match c {
        irr_channel::VERTICAL => "vertical",
        _ => "lateral",
    }
}

pub fn indicator_name(i: u8) -> &'static str {
    match i {
        indicator::SHORTWAVE_30M => "shortwave_30m",
        indicator::LONGWAVE_300M => "longwave_300m",
        _ => "midchord_10m",
    }
}

/// Peaks of runs of `series` above `limit`.
pub fn exceedances(
    series: &[Option<f64>],
    chainage_m: &[f64],
    grid_m: f64,
    limit_m: f64,
    ind: u8,
    ch: u8,
) -> Vec<IrrEvent> {
    let mut out = Vec::new();
    let mut run: Option<(usize, usize, f64)> = None; // (start, peak idx, peak)
    let close = |run: &mut Option<(usize, usize, f64)>, end: usize, out: &mut Vec<IrrEvent>| {
        if let Some((s, pi, pv)) = run.take() {
            out.push(IrrEvent {
                chainage_m: chainage_m[pi],
                grid_index: pi,
                value_m: pv,
                limit_m,
                indicator: ind,
                channel: ch,
                run_m: (end - s) as f64 * grid_m,
            });
        }
    };
    for (i, v) in series.iter().enumerate() {
        match v {
            Some(v) if v.abs() > limit_m => match run.as_mut() {
                Some(r) => {
                    if v.abs() > r.2 {
                        r.1 = i;
                        r.2 = v.abs();
                    }
                }
                None => run = Some((i, i, v.abs())),
            },
            _ => close(&mut run, i, &mut out),
        }
    }
    close(&mut run, series.len(), &mut out);
    out
}

fn std_of(v: impl Iterator<Item = f64>) -> (usize, Option<f64>) {
    let mut n = 0usize;
    let (mut s, mut s2) = (0.0, 0.0);
    for x in v {
        n += 1;
        s += x;
        s2 += x * x;
    }
    if n < 2 {
        return (n, None);
    }
    let m = s / n as f64;
    (
        n,
        Some(((s2 - n as f64 * m * m).max(0.0) / (n - 1) as f64).sqrt()),
    )
}

/// Track irregularity of one pass of contact points (time order, NED).
/// Chainage comes from projecting on `reference`.
pub fn analyse_pass(
    ned_m: &[[f64; 3]],
    reference: &Polyline,
    design: &DesignSource,
    cfg: &IrrConfig,
) -> anyhow::Result<PassIrregularity> {
    let mut ch = Vec::with_capacity(ned_m.len());
    let mut hint = None;
    for p in ned_m {
        let pr = reference
            .project(&[p[0], p[1]], hint, 64)
            .ok_or_else(|| anyhow::anyhow!("reference line has fewer than 2 points"))?;
        hint = Some(pr.segment);
        ch.push(pr.chainage_m);
    }
    let (grid, ni) = GeomGrid::from_points(&ch, ned_m, cfg.grid_m);
    analyse_grid(grid, ni, design, cfg)
}

/// Track irregularity of a pass already on the chainage grid: the design on
/// the grid, then per channel (vertical, lateral) the ΔV and mid-chord
/// series, their exceedance events and the per-section statistics.
pub fn analyse_grid(
    grid: GeomGrid,
    non_increasing: usize,
    design: &DesignSource,
    cfg: &IrrConfig,
) -> anyhow::Result<PassIrregularity> {
    let chords = Chords::of(cfg)?;
    let (grid, dg, outside_design) = design_on_grid(grid, design, cfg)?;
    let mut out = PassIrregularity {
        non_increasing_points: non_increasing,
        outside_design_points: outside_design,
        ..Default::default()
    };
    for c in 0..2usize {
        let s = channel_series(&grid, &dg, c, &chords, cfg.grid_m);
        let chn = if c == 0 {
            irr_channel::VERTICAL
        } else {
            irr_channel::LATERAL
        };
        push_events(&mut out.events, &s, &grid, cfg, chn);
        push_sections(&mut out.sections, &s, &grid, cfg, chn);
        out.channels[c] = s;
    }
    out.events
        .sort_by(|a, b| a.chainage_m.total_cmp(&b.chainage_m));
    out.grid = grid;
    Ok(out)
}

/// The chords of the indicators, in grid steps.
struct Chords {
    short: ChordSpec,
    long: ChordSpec,
    /// Half length of the mid-chord versine.
    h_mid: usize,
}

impl Chords {
    fn of(cfg: &IrrConfig) -> anyhow::Result<Self> {
        let short = ChordSpec::from_m(cfg.short_chord_m, cfg.short_spacing_m, cfg.grid_m)
            .ok_or_else(|| {
                anyhow::anyhow!("shortwave chord/spacing are not even multiples of the grid")
            })?;
        let long = ChordSpec::from_m(cfg.long_chord_m, cfg.long_spacing_m, cfg.grid_m).ok_or_else(
            || anyhow::anyhow!("longwave chord/spacing are not even multiples of the grid"),
        )?;
        let h_mid = crate::metrics::stats::scale_steps(cfg.midchord_m / 2.0, cfg.grid_m)
            .ok_or_else(|| {
                anyhow::anyhow!("mid-chord half length is not a multiple of the grid")
            })?;
        Ok(Self { short, long, h_mid })
    }
}

/// The design on the grid; the grid is trimmed to the design's span (the
/// number of points trimmed is returned).
fn design_on_grid(
    grid: GeomGrid,
    design: &DesignSource,
    cfg: &IrrConfig,
) -> anyhow::Result<(GeomGrid, DesignGrid, usize)> {
    let mut outside_design = 0usize;
    let (grid, dg) = match design {
        DesignSource::Fitted => {
            let hw = (cfg.fit_half_window_m / cfg.grid_m).round() as usize;
            let n_: Vec<f64> = grid.ne_m.iter().map(|p| p[0]).collect();
            let e_: Vec<f64> = grid.ne_m.iter().map(|p| p[1]).collect();
            let (fn_, fe, fu) = (
                fit_local_cubic(&n_, hw),
                fit_local_cubic(&e_, hw),
                fit_local_cubic(&grid.up_m, hw),
            );
            let d = GeomGrid {
                chainage_m: grid.chainage_m.clone(),
                ne_m: fn_.iter().zip(&fe).map(|(a, b)| [*a, *b]).collect(),
                up_m: fu,
            };
            (grid, DesignGrid::Geom(d))
        }
        DesignSource::Coordinates { chainage_m, ned_m } => {
            let ok: Vec<usize> = (0..grid.len())
                .filter(|&i| interp_sorted(chainage_m, ned_m, grid.chainage_m[i]).is_some())
                .collect();
            anyhow::ensure!(
                ok.len() >= 2,
                "design does not overlap the pass (chainage {:?})",
                grid.chainage_m.first()
            );
            let g = grid.slice(ok[0], ok[ok.len() - 1] + 1);
            outside_design = grid.len() - g.len();
            let pts: Vec<[f64; 3]> = g
                .chainage_m
                .iter()
                .map(|&c| interp_sorted(chainage_m, ned_m, c).unwrap())
                .collect();
            let d = GeomGrid {
                chainage_m: g.chainage_m.clone(),
                ne_m: pts.iter().map(|p| [p[0], p[1]]).collect(),
                up_m: pts.iter().map(|p| -p[2]).collect(),
            };
            (g, DesignGrid::Geom(d))
        }
        DesignSource::Curvature {
            chainage_m,
            curv_1pm,
        } => {
            let ok: Vec<usize> = (0..grid.len())
                .filter(|&i| interp_sorted(chainage_m, curv_1pm, grid.chainage_m[i]).is_some())
                .collect();
            anyhow::ensure!(ok.len() >= 2, "design does not overlap the pass");
            let g = grid.slice(ok[0], ok[ok.len() - 1] + 1);
            outside_design = grid.len() - g.len();
            let k = g
                .chainage_m
                .iter()
                .map(|&c| interp_sorted(chainage_m, curv_1pm, c).unwrap())
                .collect();
            (g, DesignGrid::Curv(k))
        }
    };
    Ok((grid, dg, outside_design))
}

/// Versine of the design over the chord (i0, i1) at i, channel `c`
/// (0 vertical, 1 lateral); `dx` is the grid spacing.
fn design_versine(dg: &DesignGrid, dx: f64, c: usize, i0: usize, i1: usize, i: usize) -> f64 {
    match dg {
        DesignGrid::Geom(d) => {
            if c == 0 {
                versine_vertical(&d.up_m, i0, i1, i)
            } else {
                versine_horizontal(&d.ne_m, i0, i1, i)
            }
        }
        DesignGrid::Curv(k) => {
            let a = (i - i0) as f64 * dx;
            let cl = (i1 - i0) as f64 * dx;
            -k[i][if c == 0 { 1 } else { 0 }] * a * (cl - a) / 2.0
        }
    }
}

/// Versine of the measured points over the chord (i0, i1) at i, channel `c`.
fn meas_versine(grid: &GeomGrid, c: usize, i0: usize, i1: usize, i: usize) -> f64 {
    if c == 0 {
        versine_vertical(&grid.up_m, i0, i1, i)
    } else {
        versine_horizontal(&grid.ne_m, i0, i1, i)
    }
}

/// The series of channel `c`: ΔV over both chords and the mid-chord versine
/// of the measured-minus-design versines, and the residual to the design.
fn channel_series(
    grid: &GeomGrid,
    dg: &DesignGrid,
    c: usize,
    chords: &Chords,
    dx: f64,
) -> ChannelSeries {
    let n = grid.len();
    let dev = |i0: usize, i1: usize, i: usize| {
        meas_versine(grid, c, i0, i1, i) - design_versine(dg, dx, c, i0, i1, i)
    };
    ChannelSeries {
        dv_short_m: delta_v_series(n, chords.short, dev),
        dv_long_m: delta_v_series(n, chords.long, dev),
        v_mid_m: midchord_series(n, chords.h_mid, |a, b, i| meas_versine(grid, c, a, b, i)),
        v_mid_dev_m: midchord_series(n, chords.h_mid, dev),
        residual_m: design_residual(grid, dg, c),
    }
}

/// Measured minus design per grid point: height (vertical), or the offset
/// across the design's tangent, positive to the right (lateral). None
/// against a curvature design.
fn design_residual(grid: &GeomGrid, dg: &DesignGrid, c: usize) -> Vec<Option<f64>> {
    let n = grid.len();
    match dg {
        DesignGrid::Geom(d) => (0..n)
            .map(|i| {
                Some(if c == 0 {
                    grid.up_m[i] - d.up_m[i]
                } else {
                    let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
                    let t = [d.ne_m[b][0] - d.ne_m[a][0], d.ne_m[b][1] - d.ne_m[a][1]];
                    let l = (t[0] * t[0] + t[1] * t[1]).sqrt();
                    let q = [
                        grid.ne_m[i][0] - d.ne_m[i][0],
                        grid.ne_m[i][1] - d.ne_m[i][1],
                    ];
                    if l > 0.0 {
                        (-t[1] * q[0] + t[0] * q[1]) / l
                    } else {
                        0.0
                    }
                })
            })
            .collect(),
        DesignGrid::Curv(_) => vec![None; n],
    }
}

/// The runs of channel `chn` over the shortwave, longwave and (when set)
/// mid-chord limits.
fn push_events(
    events: &mut Vec<IrrEvent>,
    s: &ChannelSeries,
    grid: &GeomGrid,
    cfg: &IrrConfig,
    chn: u8,
) {
    let dx = cfg.grid_m;
    events.extend(exceedances(
        &s.dv_short_m,
        &grid.chainage_m,
        dx,
        cfg.short_limit_m,
        indicator::SHORTWAVE_30M,
        chn,
    ));
    events.extend(exceedances(
        &s.dv_long_m,
        &grid.chainage_m,
        dx,
        cfg.long_limit_m,
        indicator::LONGWAVE_300M,
        chn,
    ));
    if let Some(l) = cfg.midchord_limit_m {
        events.extend(exceedances(
            &s.v_mid_dev_m,
            &grid.chainage_m,
            dx,
            l,
            indicator::MIDCHORD_10M,
            chn,
        ));
    }
}

/// Per-section std of the residual and of the mid-chord deviation, sections
/// aligned on multiples of `section_m`.
fn push_sections(
    sections: &mut Vec<SectionStd>,
    s: &ChannelSeries,
    grid: &GeomGrid,
    cfg: &IrrConfig,
    chn: u8,
) {
    let n = grid.len();
    if n == 0 {
        return;
    }
    let sec = |i: usize| (grid.chainage_m[i] / cfg.section_m).floor() as i64;
    let mut a = 0;
    while a < n {
        let k = sec(a);
        let mut b = a;
        while b < n && sec(b) == k {
            b += 1;
        }
        let (nn, rs) = std_of(s.residual_m[a..b].iter().flatten().copied());
        let (_, vs) = std_of(s.v_mid_dev_m[a..b].iter().flatten().copied());
        sections.push(SectionStd {
            start_m: k as f64 * cfg.section_m,
            end_m: (k + 1) as f64 * cfg.section_m,
            channel: chn,
            n: (b - a).max(nn),
            residual_std_m: rs,
            v_mid_dev_std_m: vs,
        });
        a = b;
    }
}
