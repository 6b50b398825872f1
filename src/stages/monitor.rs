//! `monitor`: sliding-window relative accuracy and track irregularity over
//! `nav.smoothed` (design.md data flow).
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
//!   (default 1000 m). This is a model, not a measurement: with ℓ → 0 it
//!   gives the (very pessimistic) upper bound sqrt(σA² + σB²); the right ℓ
//!   depends on the GNSS error correlation and the smoother, and should be
//!   calibrated from a surveyed run: `railnav report` writes it per axis as
//!   `corr_length_fit_m` (ℓ = −L / ln(1 − σ1²/(2σ²)) from the std and σ1(5 m)). Reports flag
//!   (`exceed_mask`) windows whose predicted σ1 or ADEV at 5 m exceeds the
//!   thresholds.
//!
//! Irregularity: the rail contact point (`lever_arm_m`, body FRD) is kept on
//! the grid; at every grid point, once the window is full, the 30 m-chord,
//! 5 m-spacing ΔV (paper eq. 7–8) is evaluated at the window centre against a
//! design line fitted over the window (local cubic least squares), for the
//! vertical profile and the alignment. Runs above `dv_limit_mm` produce one
//! [`IrregularityEvent`] at their peak (so events lag the trolley by half a
//! window). The 300 m longwave indicator needs more than the window and is
//! left to `railnav report`; the monitor's chainage is the travelled distance
//! unless `reference_points` gives a surveyed chainage.

use crate::geometry::chainage::{contact_point_ned, Polyline};
use crate::geometry::versine::{delta_v_at, versine_horizontal, versine_vertical, ChordSpec};
use crate::metrics::distance::{interp_at, ned_to_track, speed_mps, travel_heading_rad};
use crate::metrics::stats;
use crate::msg::{
    flags, indicator, irr_channel, AccuracyReport, Header, IrregularityEvent, MsgKind, MsgRef,
    SmoothedState, N_SCALES,
};
use crate::nav::earth::{blh_from_ned_offset, ned_offset_m};
use crate::stages::api::{EosTracker, Output, PortSpec, Role, Stage, StageContext, StageSpec};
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
    role: Role::Transform,
};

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
            corr_length_m: 1000.0,
            dv_limit_mm: 2.0,
            truth_buffer: 65536,
        }
    }
}

/// Fixed-capacity sliding window with a contiguous slice view (storage 2×
/// capacity; one `copy_within` every `capacity` pushes, never an allocation).
#[derive(Debug, Clone)]
pub struct Sliding<T: Copy> {
    data: Vec<T>,
    start: usize,
    len: usize,
    cap: usize,
}

impl<T: Copy + Default> Sliding<T> {
    pub fn new(cap: usize) -> Self {
        Self {
            data: vec![T::default(); 2 * cap.max(1)],
            start: 0,
            len: 0,
            cap: cap.max(1),
        }
    }
    #[inline]
    pub fn push(&mut self, v: T) {
        if self.start + self.len == self.data.len() {
            self.data.copy_within(self.start..self.start + self.len, 0);
            self.start = 0;
        }
        self.data[self.start + self.len] = v;
        if self.len == self.cap {
            self.start += 1;
        } else {
            self.len += 1;
        }
    }
    #[inline]
    pub fn as_slice(&self) -> &[T] {
        &self.data[self.start..self.start + self.len]
    }
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn is_full(&self) -> bool {
        self.len == self.cap
    }
    pub fn clear(&mut self) {
        self.start = 0;
        self.len = 0;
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
    design_ne: Vec<[f64; 2]>,
    design_up: Vec<f64>,
    steps: [usize; N_SCALES],
    limit_idx: usize,
    chord: ChordSpec,
    runs: [Run; 2],
    rho_step: f64,
    // counters
    samples: u64,
    stopped: u64,
    invalid: u64,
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
        let s: MonitorSettings = toml::Value::Table(settings.clone())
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
        let resolve = |p: &PathBuf| {
            if p.is_absolute() {
                p.clone()
            } else {
                base_dir.join(p)
            }
        };
        let truth_connected = inputs_connected.get(IN_TRUTH).copied().unwrap_or(false);
        let (reference, origin) = match (&s.reference_nav, &s.reference_points, truth_connected) {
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
        };
        Ok(Self {
            eos: EosTracker::new(&SPEC, inputs_connected),
            irr_connected: outputs_connected
                .get(OUT_IRREGULARITY)
                .copied()
                .unwrap_or(false),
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
            design_ne: vec![[0.0; 2]; n],
            design_up: vec![0.0; n],
            steps,
            limit_idx,
            chord,
            runs: [Run::default(); 2],
            rho_step: (-s.grid_m / s.corr_length_m).exp(),
            s,
            samples: 0,
            stopped: 0,
            invalid: 0,
            reference_misses: 0,
            grid_points: 0,
            reports: 0,
            events: 0,
            exceeding_reports: 0,
            finished: false,
        })
    }

    /// Travelled distance of the newest grid point.
    fn chain_last_grid_m(&self) -> f64 {
        self.next_grid_m - self.s.grid_m
    }

    fn with_reference(&self) -> bool {
        !matches!(self.reference, Reference::None)
    }

    fn clear_pass(&mut self, out: &mut dyn Output) {
        self.flush_runs(out);
        for b in self.err.iter_mut().chain(self.std.iter_mut()) {
            b.clear();
        }
        self.ne.clear();
        self.up.clear();
        self.chain.clear();
        self.t_grid.clear();
        self.prev = None;
        self.last_report_m = f64::NEG_INFINITY;
    }

    fn on_smoothed(&mut self, m: &SmoothedState, out: &mut dyn Output) {
        let nav = &m.nav;
        self.samples += 1;
        if nav.header.flags & flags::INVALID != 0 {
            self.invalid += 1;
            return;
        }
        let blh = [nav.lat_rad, nav.lon_rad, nav.h_m];
        let origin = *self.origin.get_or_insert(blh);
        let v = nav.vel_ned_mps;
        let sp = speed_mps(&v);
        if sp < self.s.min_speed_mps {
            self.stopped += 1;
            return;
        }
        let psi = travel_heading_rad(&v);
        let p0 = *self.psi0.get_or_insert(psi);
        let dir: i8 = if (psi - p0).cos() >= 0.0 { 1 } else { -1 };
        if dir != self.dir {
            if self.dir != 0 {
                self.clear_pass(out);
            }
            self.dir = dir;
        }
        let t = nav.header.t_s;
        let d = ned_offset_m(&Vector3::from(origin), &Vector3::from(blh));
        let p = [d[0], d[1], d[2]];
        let contact = contact_point_ned(&p, &nav.att_rpy_rad, &self.s.lever_arm_m);
        // error in the track frame
        let mut chain_ref = f64::NAN;
        let err = match &mut self.reference {
            Reference::None => [f64::NAN; 3],
            Reference::Nav { t_s, ned, cursor } => match interp_at(t_s, ned, t, cursor) {
                Some(r) => ned_to_track(&[p[0] - r[0], p[1] - r[1], p[2] - r[2]], psi),
                None => {
                    self.reference_misses += 1;
                    [f64::NAN; 3]
                }
            },
            Reference::Port { t_s, ned, cursor } => {
                match interp_at(t_s.as_slice(), ned.as_slice(), t, cursor) {
                    Some(r) => ned_to_track(&[p[0] - r[0], p[1] - r[1], p[2] - r[2]], psi),
                    None => {
                        self.reference_misses += 1;
                        [f64::NAN; 3]
                    }
                }
            }
            Reference::Points { line, up, hint } => {
                match line.project(&[contact[0], contact[1]], *hint, 64) {
                    Some(pr) => {
                        *hint = Some(pr.segment);
                        chain_ref = pr.chainage_m;
                        // right of travel = right of increasing chainage when the
                        // chainage increases along the travel direction
                        let a = line.ne_m[pr.segment];
                        let b = line.ne_m[pr.segment + 1];
                        let along_ch = (b[0] - a[0]) * psi.cos() + (b[1] - a[1]) * psi.sin();
                        let sgn = if along_ch >= 0.0 { 1.0 } else { -1.0 };
                        match crate::geometry::design::interp_sorted(
                            &line.chainage_m,
                            up,
                            pr.chainage_m,
                        ) {
                            Some(u) => [f64::NAN, sgn * pr.offset_m, -contact[2] - u[0]],
                            None => {
                                self.reference_misses += 1;
                                [f64::NAN; 3]
                            }
                        }
                    }
                    None => [f64::NAN; 3],
                }
            }
        };
        let (sn, cs) = psi.sin_cos();
        let sd = nav.pos_std_ned_m;
        let std = [
            (cs * cs * sd[0] * sd[0] + sn * sn * sd[1] * sd[1]).sqrt(),
            (sn * sn * sd[0] * sd[0] + cs * cs * sd[1] * sd[1]).sqrt(),
            sd[2],
        ];
        let dist = match self.prev {
            None => self.dist_m,
            Some((tp, dp, _)) => dp + 0.5 * (sp + self.prev_speed) * (t - tp).max(0.0),
        };
        let vals = GridVals {
            err,
            std,
            contact,
            chain: if chain_ref.is_finite() {
                chain_ref
            } else {
                dist
            },
        };
        match self.prev {
            None => {
                // first sample of a pass: the grid starts at the next multiple
                self.next_grid_m = (dist / self.s.grid_m).ceil() * self.s.grid_m;
                if (self.next_grid_m - dist).abs() < 1e-12 {
                    self.push_grid(t, self.next_grid_m, &vals, out);
                    self.next_grid_m += self.s.grid_m;
                }
            }
            Some((tp, dp, pv)) => {
                while self.next_grid_m <= dist && dist > dp {
                    let w = (self.next_grid_m - dp) / (dist - dp);
                    let lerp = |a: f64, b: f64| a + w * (b - a);
                    let g = GridVals {
                        err: std::array::from_fn(|k| lerp(pv.err[k], vals.err[k])),
                        std: std::array::from_fn(|k| lerp(pv.std[k], vals.std[k])),
                        contact: std::array::from_fn(|k| lerp(pv.contact[k], vals.contact[k])),
                        chain: lerp(pv.chain, vals.chain),
                    };
                    self.push_grid(lerp(tp, t), self.next_grid_m, &g, out);
                    self.next_grid_m += self.s.grid_m;
                }
            }
        }
        self.dist_m = dist;
        self.prev = Some((t, dist, vals));
        self.prev_speed = sp;
    }

    fn push_grid(&mut self, t: f64, grid_dist_m: f64, g: &GridVals, out: &mut dyn Output) {
        self.grid_points += 1;
        for a in 0..3 {
            self.err[a].push(g.err[a]);
            self.std[a].push(g.std[a]);
        }
        self.ne.push([g.contact[0], g.contact[1]]);
        self.up.push(-g.contact[2]);
        self.chain.push(g.chain);
        self.t_grid.push(t);
        if self.ne.is_full() {
            self.irregularity_step(out);
        }
        let n = self.ne.len();
        if n > 2 * self.steps[N_SCALES - 1]
            && grid_dist_m - self.last_report_m >= self.s.report_every_m - 1e-9
        {
            self.last_report_m = grid_dist_m;
            self.publish_report(t, out);
        }
    }

    /// Fit cubics to N, E and up over the window (local coordinate x in
    /// [−1, 1]) and fill the design scratch arrays.
    fn fit_design(&mut self) {
        let n = self.ne.len();
        let mid = (n / 2) as f64;
        let h = (n as f64 / 2.0).max(1.0);
        let mut a = Matrix4::<f64>::zeros();
        let mut b = [Vector4::<f64>::zeros(); 3];
        let ne = self.ne.as_slice();
        let up = self.up.as_slice();
        for i in 0..n {
            let x = (i as f64 - mid) / h;
            let p = Vector4::new(1.0, x, x * x, x * x * x);
            a += p * p.transpose();
            b[0] += p * (ne[i][0] - ne[n / 2][0]);
            b[1] += p * (ne[i][1] - ne[n / 2][1]);
            b[2] += p * (up[i] - up[n / 2]);
        }
        let Some(ai) = a.try_inverse() else {
            self.design_ne[..n].copy_from_slice(ne);
            self.design_up[..n].copy_from_slice(up);
            return;
        };
        let c = [ai * b[0], ai * b[1], ai * b[2]];
        for i in 0..n {
            let x = (i as f64 - mid) / h;
            let p = Vector4::new(1.0, x, x * x, x * x * x);
            self.design_ne[i] = [ne[n / 2][0] + c[0].dot(&p), ne[n / 2][1] + c[1].dot(&p)];
            self.design_up[i] = up[n / 2] + c[2].dot(&p);
        }
    }

    fn irregularity_step(&mut self, out: &mut dyn Output) {
        self.fit_design();
        let n = self.ne.len();
        let mid = n / 2;
        let limit = self.s.dv_limit_mm * 1e-3;
        for ch in 0..2 {
            let (ne, up) = (self.ne.as_slice(), self.up.as_slice());
            let (dne, dup) = (&self.design_ne[..n], &self.design_up[..n]);
            let v = if ch == 0 {
                delta_v_at(n, self.chord, mid, |i0, i1, i| {
                    versine_vertical(up, i0, i1, i) - versine_vertical(dup, i0, i1, i)
                })
            } else {
                delta_v_at(n, self.chord, mid, |i0, i1, i| {
                    versine_horizontal(ne, i0, i1, i) - versine_horizontal(dne, i0, i1, i)
                })
            };
            let Some(v) = v else { continue };
            let chain = self.chain.as_slice()[mid];
            let t = self.t_grid.as_slice()[mid];
            let ned = [ne[mid][0], ne[mid][1], -up[mid]];
            let r = &mut self.runs[ch];
            if v > limit {
                if !r.active || v > r.peak {
                    *r = Run {
                        active: true,
                        peak: v,
                        chain,
                        t_s: t,
                        ned,
                    };
                }
            } else if r.active {
                let r = *r;
                self.runs[ch].active = false;
                self.emit_event(ch, &r, out);
            }
        }
    }

    fn emit_event(&mut self, ch: usize, r: &Run, out: &mut dyn Output) {
        self.events += 1;
        if !self.irr_connected {
            return;
        }
        let origin = self.origin.unwrap_or_default();
        let blh = blh_from_ned_offset(&Vector3::from(origin), &Vector3::from(r.ned));
        let ev = IrregularityEvent {
            header: Header {
                t_s: r.t_s,
                ..Default::default()
            },
            chainage_m: r.chain,
            lat_rad: blh[0],
            lon_rad: blh[1],
            h_m: blh[2],
            value_m: r.peak,
            limit_m: self.s.dv_limit_mm * 1e-3,
            indicator: indicator::SHORTWAVE_30M,
            channel: if ch == 0 {
                irr_channel::VERTICAL
            } else {
                irr_channel::LATERAL
            },
            _pad: [0; 6],
        };
        out.publish(OUT_IRREGULARITY, MsgRef::Irregularity(&ev));
    }

    fn flush_runs(&mut self, out: &mut dyn Output) {
        for ch in 0..2 {
            if self.runs[ch].active {
                let r = self.runs[ch];
                self.runs[ch].active = false;
                self.emit_event(ch, &r, out);
            }
        }
    }

    /// Predicted σ1 (m steps) from the std window under the exponential model.
    fn predicted_sigma1(&self, a: usize, m: usize) -> f64 {
        let s = self.std[a].as_slice();
        if s.len() <= m {
            return f64::NAN;
        }
        let rho = self.rho_step.powi(m as i32);
        let mut acc = 0.0;
        for i in 0..s.len() - m {
            acc += s[i] * s[i] + s[i + m] * s[i + m] - 2.0 * rho * s[i] * s[i + m];
        }
        (acc / (s.len() - m) as f64).max(0.0).sqrt()
    }

    /// Predicted non-overlapping ADEV (m points per cluster): ½ E[(ȳB − ȳA)²]
    /// with C_ij = ρ^|i−j| σ_i σ_j, averaged over the cluster pairs.
    fn predicted_adev(&self, a: usize, m: usize) -> f64 {
        let s = self.std[a].as_slice();
        let nl = s.len() / m;
        if nl < 2 {
            return f64::NAN;
        }
        let cov = |i: usize, j: usize| {
            self.rho_step
                .powi((i as i64 - j as i64).unsigned_abs() as i32)
                * s[i]
                * s[j]
        };
        let mut acc = 0.0;
        for k in 0..nl - 1 {
            let (a0, b0) = (k * m, (k + 1) * m);
            let mut v = 0.0;
            for i in 0..m {
                for j in 0..m {
                    v += cov(a0 + i, a0 + j) + cov(b0 + i, b0 + j) - 2.0 * cov(a0 + i, b0 + j);
                }
            }
            acc += 0.5 * v / (m * m) as f64;
        }
        (acc / (nl - 1) as f64).max(0.0).sqrt()
    }

    fn publish_report(&mut self, t: f64, out: &mut dyn Output) {
        let with_ref = self.with_reference();
        let mut rep = AccuracyReport {
            header: Header {
                t_s: t,
                ..Default::default()
            },
            chainage_start_m: self.chain.as_slice()[0],
            chainage_end_m: *self.chain.as_slice().last().unwrap(),
            scales_m: self.s.scales_m,
            sigma1_limit_m: self.s.sigma1_limit_mm * 1e-3,
            adev_limit_m: self.s.adev_limit_mm * 1e-3,
            n_points: self.ne.len() as u32,
            with_reference: with_ref as u8,
            ..Default::default()
        };
        for a in 0..3 {
            for k in 0..N_SCALES {
                let m = self.steps[k];
                let (s1, ad) = if with_ref {
                    let y = self.err[a].as_slice();
                    (
                        stats::sigma1(y, m).unwrap_or(f64::NAN),
                        stats::adev(y, m).unwrap_or(f64::NAN),
                    )
                } else {
                    (self.predicted_sigma1(a, m), self.predicted_adev(a, m))
                };
                rep.sigma1_m[a][k] = s1;
                rep.adev_m[a][k] = ad;
            }
            rep.rms_m[a] = if with_ref {
                stats::rms(self.err[a].as_slice()).unwrap_or(f64::NAN)
            } else {
                f64::NAN
            };
            let k = self.limit_idx;
            if rep.sigma1_m[a][k] > rep.sigma1_limit_m || rep.adev_m[a][k] > rep.adev_limit_m {
                rep.exceed_mask |= 1 << a;
            }
        }
        if rep.exceed_mask != 0 {
            self.exceeding_reports += 1;
        }
        self.reports += 1;
        out.publish(OUT_ACCURACY, MsgRef::Accuracy(&rep));
    }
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
            self.flush_runs(out);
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
        self.invalid
    }

    fn summary(&self) -> String {
        format!(
            "monitor: {} samples ({} stopped, {} invalid, {} without reference), {} grid points, {} reports ({} exceeding), {} irregularity events",
            self.samples, self.stopped, self.invalid, self.reference_misses, self.grid_points, self.reports, self.exceeding_reports, self.events
        )
    }
}
