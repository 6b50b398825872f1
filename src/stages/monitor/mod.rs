//! `monitor`: sliding-window relative accuracy and track irregularity over
//! `nav.smoothed` (the data flow is in docs/architecture.md).
//!
//! Every smoothed sample advances the travelled distance (trapezoid of the
//! speed, as in `railnav report`); each time it crosses a grid point (default
//! every 0.625 m) the values at that point are interpolated and pushed into
//! fixed-size sliding buffers covering the last `window_m` (default 200 m).
//! Stops (speed < `min_speed_mps`) are skipped; a reversal of the direction of
//! travel starts a new pass (buffers cleared). All buffers are allocated at
//! construction: no allocation per sample.
//!
//! Every `report_every_m` of travel an [`AccuracyReport`] is published:
//! - **with a reference** (`reference_nav` file, or the optional `truth`
//!   input, or `reference_points` = total-station / levelling points at the
//!   sleepers, CSV `chainage_m,lat_deg,lon_deg,h_m`): σ1(L), ADEV(L) and RMS
//!   of the errors (estimated − reference) in the track frame
//!   (along / lateral right / vertical up), as in `railnav report`. Against
//!   sleeper points there is no along-track error (NaN); lateral = offset
//!   from the surveyed line, vertical = height difference at the chainage;
//! - **without a reference**: a covariance *prediction* from the smoother's
//!   per-epoch position std (rotated into the track frame, cross terms of
//!   the N/E covariance are not in the message and are taken as zero). The
//!   message carries no cross-covariance between epochs, and σ1/ADEV are
//!   entirely about that cross-covariance (σ1² = σA² + σB² − 2 C_AB). The
//!   monitor therefore assumes an exponential correlation in distance,
//!   C_ij = σ_i σ_j exp(−|d_i − d_j| / ℓ), with ℓ = `corr_length_m`
//!   (default 300 m: what `railnav report` fits on the simulator's sample
//!   survey, smoothed, lateral 283 m / vertical 339 m). This is a model, not a measurement: with ℓ → 0 it
//!   gives the (very pessimistic) upper bound sqrt(σA² + σB²); the right ℓ
//!   depends on the GNSS error correlation and the smoother, and should be
//!   calibrated from a surveyed run: `railnav report` writes it per axis as
//!   `corr_length_fit_m` (ℓ = −L / ln(1 − σ1²/(2σ²)) from the std and σ1(5 m)).
//!
//! Every report also names the smoother that produced the states it judges
//! (`smoother_kind`, `smoother_lag_s`, `smoother_blend_s`, of the newest
//! state) and carries the smoother's own covariance prediction over the same
//! window (`pred_sigma1_m`, `pred_adev_m` at `pred_scale_m`, lateral and
//! vertical), when the smoother predicts (stage setting `predict_scale_m`):
//! each smoothed state carries the terms of `nav::smoother::relative` its
//! filter epoch completed; the monitor adds those of the samples up to each
//! grid point to that point, and a report pools the terms of its window's
//! grid points (sum over count, then the root). `pred_t_first_s` and
//! `pred_t_last_s` are the first and last sample times pooled. Beside the
//! measurement (with a reference) this is what the smoother's model expects.
//!
//! Reports flag (`exceed_mask`, bit per axis) windows whose σ1 or ADEV at 5 m
//! (measured or predicted) exceeds the thresholds; the along-track axis only
//! with `flag_along = true`.
//!
//! Irregularity: the rail contact point (`lever_arm_m`, body FRD) is kept on
//! the grid; once the window holds 60 m, every grid point is evaluated once
//! when it reaches the window centre (the rest at the end of the pass): the
//! 30 m-chord, 5 m-spacing ΔV (paper eq. 7–8) against a design line fitted
//! over the window (cubic least squares), for the vertical profile and the
//! alignment. Runs above `dv_limit_mm` produce one [`IrregularityEvent`] at
//! their peak (events lag the trolley by up to half a window). The 300 m longwave indicator needs more than the window and is
//! left to `railnav report`; the monitor's chainage is the travelled distance
//! unless `reference_points` gives a surveyed chainage.

mod pass;
mod report;
mod sliding;

pub use sliding::Sliding;

use crate::geometry::chainage::{contact_point_ned, Polyline};
use crate::geometry::versine::{delta_v_at, versine_horizontal, versine_vertical, ChordSpec};
use crate::metrics::distance::{interp_at, ned_to_track, speed_mps, travel_heading_rad};
use crate::metrics::stats;
use crate::msg::{
    flags, indicator, irr_channel, AccuracyReport, Header, IrregularityEvent, MsgKind, MsgRef,
    SmoothedState, N_SCALES,
};
use crate::nav::earth::{blh_from_ned_offset, ned_offset_m};
use crate::nav::smoother::pred_terms::PredTerms;
use crate::stages::api::{
    DefaultIs, EosTracker, Output, PortSpec, Role, Setting, Stage, StageContext, StageSpec, Ty,
};
use anyhow::Context;
use nalgebra::{Matrix4, Vector3, Vector4};
use serde::Deserialize;
use std::path::PathBuf;

pub const SPEC: StageSpec = StageSpec {
    kind: "monitor",
    description: "sliding-window relative accuracy (σ1, ADEV over distance) and track irregularity (ΔV) events",
    inputs: &[
        PortSpec::required("smoothed", MsgKind::Smoothed),
        PortSpec::optional("truth", MsgKind::Nav),
    ],
    outputs: &[
        PortSpec::required("accuracy", MsgKind::Accuracy),
        PortSpec::optional("irregularity", MsgKind::Irregularity),
    ],
    settings: SETTINGS,
    role: Role::Transform,
};

/// The fields of [`MonitorSettings`], as the pipeline file writes them.
const SETTINGS: &[Setting] = &[
    Setting::new(
        "window_m",
        Ty::Number,
        DefaultIs::Number(200.0),
        "m",
        "length of the sliding window",
    ),
    Setting::new(
        "grid_m",
        Ty::Number,
        DefaultIs::Number(0.625),
        "m",
        "grid spacing along the travelled distance",
    ),
    Setting::new(
        "scales_m",
        Ty::Value,
        DefaultIs::Derived("[0.625, 1.25, 2.5, 5, 10]"),
        "m",
        "the 5 distance scales L of σ1(L) and ADEV(L)",
    ),
    Setting::new(
        "report_every_m",
        Ty::Number,
        DefaultIs::Number(10.0),
        "m",
        "travel between accuracy reports",
    ),
    Setting::new(
        "sigma1_limit_mm",
        Ty::Number,
        DefaultIs::Number(0.67),
        "mm",
        "σ1 threshold at `limit_scale_m` that flags a window",
    ),
    Setting::new(
        "adev_limit_mm",
        Ty::Number,
        DefaultIs::Number(0.16),
        "mm",
        "ADEV threshold at `limit_scale_m` that flags a window",
    ),
    Setting::new(
        "limit_scale_m",
        Ty::Number,
        DefaultIs::Number(5.0),
        "m",
        "the scale (one of `scales_m`) the thresholds apply at",
    ),
    Setting::new(
        "min_speed_mps",
        Ty::Number,
        DefaultIs::Number(0.2),
        "m/s",
        "slower samples are a stop and skipped",
    ),
    Setting::new(
        "lever_arm_m",
        Ty::Value,
        DefaultIs::Derived("[0, 0, 0]"),
        "m",
        "IMU → rail contact point, body FRD",
    ),
    Setting::new(
        "reference_nav",
        Ty::Path,
        DefaultIs::Unset("no truth file"),
        "",
        "truth .nav file: measured instead of predicted accuracy",
    ),
    Setting::new(
        "reference_points",
        Ty::Path,
        DefaultIs::Unset("no survey points"),
        "",
        "sleeper survey points CSV (chainage_m, lat_deg, lon_deg, h_m)",
    ),
    Setting::new(
        "corr_length_m",
        Ty::Number,
        DefaultIs::Number(300.0),
        "m",
        "error correlation length of the prediction without a reference",
    ),
    Setting::new(
        "dv_limit_mm",
        Ty::Number,
        DefaultIs::Number(2.0),
        "mm",
        "ΔV above this is an irregularity event",
    ),
    Setting::new(
        "flag_along",
        Ty::Bool,
        DefaultIs::Bool(false),
        "",
        "also flag windows on the along-track axis",
    ),
    Setting::new(
        "truth_buffer",
        Ty::Count,
        DefaultIs::Count(65536),
        "samples",
        "capacity of the `truth` input buffer",
    ),
];

/// A smoothed sample faster than this (540 km/h: no rail survey) is a
/// diverged solution: counted as implausible and not gridded.
pub const MAX_PLAUSIBLE_SPEED_MPS: f64 = 150.0;
/// A travelled distance between two samples longer than this (a gap in the
/// data) restarts the pass instead of filling the grid across it; with the
/// speed bound it caps the grid points, hence the reports, per input sample.
pub const MAX_STEP_M: f64 = 1000.0;

/// No predicted terms (and no sample times).
const NO_TERMS: (PredTerms, f64, f64) = (
    PredTerms {
        sigma1_sum_m2: [0.0; 2],
        adev_sum_m2: [0.0; 2],
        pairs: 0,
        cluster_pairs: 0,
    },
    f64::NAN,
    f64::NAN,
);

const IN_SMOOTHED: usize = 0;
const IN_TRUTH: usize = 1;
const OUT_ACCURACY: usize = 0;
const OUT_IRREGULARITY: usize = 1;

/// Pipeline-file settings of a `monitor` stage.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MonitorSettings {
    pub window_m: f64,
    pub grid_m: f64,
    pub scales_m: [f64; N_SCALES],
    pub report_every_m: f64,
    pub sigma1_limit_mm: f64,
    pub adev_limit_mm: f64,
    pub limit_scale_m: f64,
    pub min_speed_mps: f64,
    pub lever_arm_m: [f64; 3],
    /// Truth `.nav` file (relative to the pipeline file).
    pub reference_nav: Option<PathBuf>,
    /// Sleeper survey points CSV (chainage_m, lat_deg, lon_deg, h_m).
    pub reference_points: Option<PathBuf>,
    pub corr_length_m: f64,
    pub dv_limit_mm: f64,
    /// Also flag windows on the along-track axis (default: lateral and
    /// vertical only, the axes of the track-irregularity requirement).
    pub flag_along: bool,
    /// Capacity of the `truth` input buffer, samples.
    pub truth_buffer: usize,
}

impl Default for MonitorSettings {
    fn default() -> Self {
        Self {
            window_m: 200.0,
            grid_m: 0.625,
            scales_m: [0.625, 1.25, 2.5, 5.0, 10.0],
            report_every_m: 10.0,
            sigma1_limit_mm: 0.67,
            adev_limit_mm: 0.16,
            limit_scale_m: 5.0,
            min_speed_mps: 0.2,
            lever_arm_m: [0.0; 3],
            reference_nav: None,
            reference_points: None,
            corr_length_m: 300.0,
            dv_limit_mm: 2.0,
            flag_along: false,
            truth_buffer: 65536,
        }
    }
}

enum Reference {
    None,
    /// Truth trajectory: times and NED from the origin.
    Nav {
        t_s: Vec<f64>,
        ned: Vec<[f64; 3]>,
        cursor: usize,
    },
    /// Truth from the `truth` input.
    Port {
        t_s: Sliding<f64>,
        ned: Sliding<[f64; 3]>,
        cursor: usize,
    },
    /// Sleeper points: polyline and heights.
    Points {
        line: Polyline,
        up: Vec<[f64; 1]>,
        hint: Option<usize>,
    },
}

/// Values at one grid point.
#[derive(Debug, Clone, Copy, Default)]
struct GridVals {
    err: [f64; 3],
    std: [f64; 3],
    contact: [f64; 3],
    chain: f64,
}

#[derive(Debug, Clone, Copy, Default)]
struct Run {
    active: bool,
    peak: f64,
    chain: f64,
    t_s: f64,
    ned: [f64; 3],
}

pub struct MonitorStage {
    s: MonitorSettings,
    eos: EosTracker,
    irr_connected: bool,
    reference: Reference,
    origin: Option<[f64; 3]>,
    // motion state
    psi0: Option<f64>,
    dir: i8,
    prev: Option<(f64, f64, GridVals)>, // (t, distance, values)
    dist_m: f64,
    prev_speed: f64,
    next_grid_m: f64,
    last_report_m: f64,
    // windows
    err: [Sliding<f64>; 3],
    std: [Sliding<f64>; 3],
    ne: Sliding<[f64; 2]>,
    up: Sliding<f64>,
    chain: Sliding<f64>,
    t_grid: Sliding<f64>,
    /// The smoother's predicted terms of the samples up to each grid point,
    /// with the first and last sample time among them (NaN: none).
    pred: Sliding<(PredTerms, f64, f64)>,
    /// Terms of the samples since the last grid point.
    pred_acc: (PredTerms, f64, f64),
    /// The newest sample's smoother fields (kind, lag, blend, scale).
    smoother: (u8, f64, f64, f64),
    design_ne: Vec<[f64; 2]>,
    design_up: Vec<f64>,
    steps: [usize; N_SCALES],
    limit_idx: usize,
    chord: ChordSpec,
    runs: [Run; 2],
    /// Grid points pushed in this pass; absolute index of the next ΔV evaluation.
    pass_pushed: u64,
    next_eval_abs: u64,
    rho_step: f64,
    // counters
    samples: u64,
    stopped: u64,
    invalid: u64,
    /// Samples at an implausible speed, or after a step longer than
    /// [`MAX_STEP_M`] (the pass restarts): counted, never gridded.
    implausible: u64,
    reference_misses: u64,
    grid_points: u64,
    reports: u64,
    events: u64,
    exceeding_reports: u64,
    finished: bool,
}

fn err_setting(key: &str, msg: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("monitor setting `{key}`: {msg}")
}

impl MonitorStage {
    /// From the pipeline file's stage table (minus kind/inputs/outputs).
    pub fn new(settings: &toml::Table, ctx: &StageContext) -> anyhow::Result<Self> {
        Self::from_table(
            settings,
            &ctx.base_dir,
            &ctx.inputs_connected,
            &ctx.outputs_connected,
        )
        .with_context(|| format!("monitor stage `{}`", ctx.name))
    }

    /// [`MonitorStage::new`] without a [`StageContext`].
    pub fn from_table(
        settings: &toml::Table,
        base_dir: &std::path::Path,
        inputs_connected: &[bool],
        outputs_connected: &[bool],
    ) -> anyhow::Result<Self> {
        let st = SPEC.read(settings)?;
        let s: MonitorSettings = toml::Value::Table(st.table().clone())
            .try_into()
            .map_err(|e| anyhow::anyhow!("monitor settings: {e}"))?;
        Self::from_parts(s, base_dir, inputs_connected, outputs_connected)
    }

    pub fn with_settings(s: MonitorSettings, ctx: &StageContext) -> anyhow::Result<Self> {
        Self::from_parts(
            s,
            &ctx.base_dir,
            &ctx.inputs_connected,
            &ctx.outputs_connected,
        )
    }

    /// Without a [`StageContext`]: `base_dir` resolves relative paths; the
    /// connected flags are indexed like [`SPEC`]'s ports.
    pub fn from_parts(
        s: MonitorSettings,
        base_dir: &std::path::Path,
        inputs_connected: &[bool],
        outputs_connected: &[bool],
    ) -> anyhow::Result<Self> {
        let w = Windows::of(&s)?;
        let truth_connected = inputs_connected.get(IN_TRUTH).copied().unwrap_or(false);
        let (reference, origin) = load_reference(&s, base_dir, truth_connected)?;
        let irr_connected = outputs_connected
            .get(OUT_IRREGULARITY)
            .copied()
            .unwrap_or(false);
        Ok(Self::assemble(
            s,
            w,
            reference,
            origin,
            EosTracker::new(&SPEC, inputs_connected),
            irr_connected,
        ))
    }

    /// The stage in its initial state (no pass yet, empty windows).
    fn assemble(
        s: MonitorSettings,
        w: Windows,
        reference: Reference,
        origin: Option<[f64; 3]>,
        eos: EosTracker,
        irr_connected: bool,
    ) -> Self {
        let n = w.n;
        Self {
            eos,
            irr_connected,
            reference,
            origin,
            psi0: None,
            dir: 0,
            prev: None,
            dist_m: 0.0,
            prev_speed: 0.0,
            next_grid_m: 0.0,
            last_report_m: f64::NEG_INFINITY,
            err: std::array::from_fn(|_| Sliding::new(n)),
            std: std::array::from_fn(|_| Sliding::new(n)),
            ne: Sliding::new(n),
            up: Sliding::new(n),
            chain: Sliding::new(n),
            t_grid: Sliding::new(n),
            pred: Sliding::new(n),
            pred_acc: NO_TERMS,
            smoother: (crate::msg::smoother_kind::NONE, f64::NAN, 0.0, f64::NAN),
            design_ne: vec![[0.0; 2]; n],
            design_up: vec![0.0; n],
            steps: w.steps,
            limit_idx: w.limit_idx,
            chord: w.chord,
            runs: [Run::default(); 2],
            pass_pushed: 0,
            next_eval_abs: 0,
            rho_step: (-s.grid_m / s.corr_length_m).exp(),
            s,
            samples: 0,
            stopped: 0,
            invalid: 0,
            implausible: 0,
            reference_misses: 0,
            grid_points: 0,
            reports: 0,
            events: 0,
            exceeding_reports: 0,
            finished: false,
        }
    }
}

/// The window geometry the settings give, validated.
struct Windows {
    /// Grid steps of each scale.
    steps: [usize; N_SCALES],
    /// Index of `limit_scale_m` in the scales.
    limit_idx: usize,
    /// The 30 m chord at 5 m spacing, in grid steps.
    chord: ChordSpec,
    /// Grid points per window.
    n: usize,
}

impl Windows {
    fn of(s: &MonitorSettings) -> anyhow::Result<Self> {
        if s.grid_m.is_nan() || s.grid_m <= 0.0 {
            return Err(err_setting("grid_m", "must be > 0"));
        }
        let mut steps = [0usize; N_SCALES];
        for (k, l) in s.scales_m.iter().enumerate() {
            steps[k] = stats::scale_steps(*l, s.grid_m).ok_or_else(|| {
                err_setting(
                    "scales_m",
                    format!("{l} m is not a multiple of grid_m = {}", s.grid_m),
                )
            })?;
        }
        let limit_idx = s
            .scales_m
            .iter()
            .position(|l| (l - s.limit_scale_m).abs() < 1e-9)
            .ok_or_else(|| err_setting("limit_scale_m", "must be one of scales_m"))?;
        let chord = ChordSpec::from_m(30.0, 5.0, s.grid_m)
            .ok_or_else(|| err_setting("grid_m", "30 m / 5 m must be even multiples"))?;
        let n = (s.window_m / s.grid_m).round() as usize + 1;
        if n < 2 * steps.iter().max().unwrap() + 1 || n < chord.chord + 2 * chord.spacing + 1 {
            return Err(err_setting(
                "window_m",
                format!(
                    "{} m is too short for the scales and the 30 m chord",
                    s.window_m
                ),
            ));
        }
        if s.corr_length_m.is_nan() || s.corr_length_m <= 0.0 {
            return Err(err_setting("corr_length_m", "must be > 0"));
        }
        Ok(Self {
            steps,
            limit_idx,
            chord,
            n,
        })
    }
}

/// The reference the settings name (at most one of `reference_nav`,
/// `reference_points` and the truth input) and the origin of its NED frame.
fn load_reference(
    s: &MonitorSettings,
    base_dir: &std::path::Path,
    truth_connected: bool,
) -> anyhow::Result<(Reference, Option<[f64; 3]>)> {
    let resolve = |p: &PathBuf| {
        if p.is_absolute() {
            p.clone()
        } else {
            base_dir.join(p)
        }
    };
    Ok(
        match (&s.reference_nav, &s.reference_points, truth_connected) {
            (Some(_), Some(_), _) | (Some(_), _, true) | (_, Some(_), true) => {
                return Err(err_setting(
                    "reference_nav",
                    "give only one reference (reference_nav, reference_points or the truth input)",
                ))
            }
            (Some(p), None, false) => {
                let tr = crate::report::navfile::read_nav(&resolve(p))
                    .context("monitor reference_nav")?;
                let origin = tr.blh[0];
                (
                    Reference::Nav {
                        ned: tr.ned_from(&origin),
                        t_s: tr.t_s,
                        cursor: 0,
                    },
                    Some(origin),
                )
            }
            (None, Some(p), false) => {
                let tp = crate::report::navfile::read_track_csv(&resolve(p))
                    .context("monitor reference_points")?;
                // Origin = first point; samples are expressed from the same origin.
                let o = Vector3::from(tp.blh[0]);
                let ned: Vec<[f64; 3]> = tp
                    .blh
                    .iter()
                    .map(|b| {
                        let d = ned_offset_m(&o, &Vector3::from(*b));
                        [d[0], d[1], d[2]]
                    })
                    .collect();
                let origin = tp.blh[0];
                (
                    Reference::Points {
                        line: Polyline {
                            chainage_m: tp.chainage_m,
                            ne_m: ned.iter().map(|p| [p[0], p[1]]).collect(),
                        },
                        up: ned.iter().map(|p| [-p[2]]).collect(),
                        hint: None,
                    },
                    Some(origin),
                )
            }
            (None, None, true) => (
                Reference::Port {
                    t_s: Sliding::new(s.truth_buffer),
                    ned: Sliding::new(s.truth_buffer),
                    cursor: 0,
                },
                None,
            ),
            (None, None, false) => (Reference::None, None),
        },
    )
}

impl Stage for MonitorStage {
    fn on_message(
        &mut self,
        input: usize,
        msg: MsgRef<'_>,
        out: &mut dyn Output,
    ) -> anyhow::Result<()> {
        match (input, msg) {
            (IN_SMOOTHED, MsgRef::Smoothed(m)) => self.on_smoothed(m, out),
            (IN_TRUTH, MsgRef::Nav(n)) => {
                let o = *self.origin.get_or_insert([n.lat_rad, n.lon_rad, n.h_m]);
                if let Reference::Port { t_s, ned, .. } = &mut self.reference {
                    if t_s.as_slice().last().is_none_or(|&l| n.header.t_s > l) {
                        let d = ned_offset_m(
                            &Vector3::from(o),
                            &Vector3::new(n.lat_rad, n.lon_rad, n.h_m),
                        );
                        t_s.push(n.header.t_s);
                        ned.push([d[0], d[1], d[2]]);
                    } else {
                        self.reference_misses += 1;
                    }
                }
            }
            (i, m) => anyhow::bail!("monitor: unexpected {:?} message on input {i}", m.kind()),
        }
        Ok(())
    }

    fn on_end_of_stream(&mut self, input: usize, out: &mut dyn Output) -> anyhow::Result<()> {
        self.eos.end(input);
        if self.eos.all_ended() && !self.finished {
            self.finish_pass(out);
            // final report over the last window if travel since the last one
            let n = self.ne.len();
            if n > 2 * self.steps[N_SCALES - 1]
                && self.chain_last_grid_m() > self.last_report_m + 1e-9
            {
                let t = self.t_grid.as_slice()[n - 1];
                self.last_report_m = self.chain_last_grid_m();
                self.publish_report(t, out);
            }
            self.finished = true;
        }
        Ok(())
    }

    fn finished(&self) -> bool {
        self.finished
    }

    fn rejected(&self) -> u64 {
        self.invalid + self.implausible
    }

    fn summary(&self) -> String {
        format!(
            "monitor: {} samples ({} stopped, {} invalid, {} implausible, {} without reference), {} grid points, {} reports ({} exceeding), {} irregularity events",
            self.samples, self.stopped, self.invalid, self.implausible, self.reference_misses, self.grid_points, self.reports, self.exceeding_reports, self.events
        )
    }
}
