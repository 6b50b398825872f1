//! Track geometry as analytic functions of the chainage s.
//!
//! Frames: `t` = the local-level NED frame at the track origin (lat0, lon0, h0),
//! fixed to the Earth. The design horizontal alignment lives in the N–E plane of
//! `t`; the design height profile is converted to a `t`-frame down coordinate,
//! optionally with the Earth-curvature drop (N²+E²)/(2R) so that the ellipsoidal
//! height follows the design height to within millimetres over kilometres.
//! Everything below is exact by construction: the simulated truth is *this*
//! curve mapped to ECEF through C_t^e, whatever the projection error of the design.
//!
//! The reference rail contact point is
//!   P(s) = X_d(s) + y(s)·n_h(s) + [0, 0, D_d(s) + z(s) + curvature term]
//! with X_d the design alignment (heading ψ(s) piecewise quadratic ⇒ clothoids,
//! arcs, straights), n_h the horizontal right-hand normal, y the lateral
//! (alignment) irregularity, z the vertical (longitudinal level) irregularity,
//! positive down. The rail frame r has x along the tangent P'(s), roll about
//! the tangent = cant(s) + cross-level irregularity c(s) (positive = right side
//! down, FRD convention). Cant varies linearly along an element (ramps on
//! transitions).

use super::taylor::{T4, V3};
use nalgebra::{Matrix3, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// One element of the horizontal alignment. Curvature varies linearly from
/// start to end (clothoid), constant (arc, straight when 0). Positive
/// curvature turns right (heading increasing). Cant (rail-plane roll, rad,
/// positive = right side down) varies linearly too.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct HElement {
    pub length_m: f64,
    pub curvature_start_1pm: f64,
    pub curvature_end_1pm: f64,
    pub cant_start_rad: f64,
    pub cant_end_rad: f64,
}

impl HElement {
    pub fn straight(length_m: f64) -> Self {
        Self {
            length_m,
            curvature_start_1pm: 0.0,
            curvature_end_1pm: 0.0,
            cant_start_rad: 0.0,
            cant_end_rad: 0.0,
        }
    }
}

/// One element of the vertical profile: the grade (dh/ds) varies linearly
/// (parabolic vertical curve), or is constant.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct VElement {
    pub length_m: f64,
    pub grade_start: f64,
    pub grade_end: f64,
}

/// Spectrum of one irregularity channel: `n` sinusoids, wavelengths
/// log-spaced in [min, max] (jittered within each bin), amplitude a power law
/// from `amp_at_min` to `amp_at_max`, uniform random phases.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct IrregularitySpectrum {
    pub n: usize,
    pub wavelength_min_m: f64,
    pub wavelength_max_m: f64,
    pub amp_at_min: f64,
    pub amp_at_max: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct IrregularitySpec {
    pub enabled: bool,
    /// Vertical (longitudinal level), m, positive down.
    pub vertical_m: IrregularitySpectrum,
    /// Lateral (alignment), m, positive right.
    pub lateral_m: IrregularitySpectrum,
    /// Cross level, m of height difference over `gauge_m` (converted to a roll angle).
    pub crosslevel_m: IrregularitySpectrum,
    pub gauge_m: f64,
}

impl Default for IrregularitySpec {
    fn default() -> Self {
        let sp = |a_min: f64, a_max: f64| IrregularitySpectrum {
            n: 24,
            wavelength_min_m: 1.0,
            wavelength_max_m: 150.0,
            amp_at_min: a_min,
            amp_at_max: a_max,
        };
        Self {
            enabled: true,
            // per-component amplitudes 0.04 mm at 1 m to 2 mm at 150 m: about
            // 2.5 mm RMS and a 30 m/5 m ΔV of about 1.2 mm RMS with ~10 % of
            // the positions above the 2 mm limit (a track before fine adjustment)
            vertical_m: sp(0.04e-3, 2.0e-3),
            lateral_m: sp(0.04e-3, 1.5e-3),
            crosslevel_m: sp(0.03e-3, 0.8e-3),
            gauge_m: 1.435,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TrackSpec {
    pub origin_lat_deg: f64,
    pub origin_lon_deg: f64,
    pub origin_h_m: f64,
    /// Heading of the alignment at its start, deg from north towards east.
    pub start_heading_deg: f64,
    /// Chainage of the start of the first element, m.
    pub chainage_start_m: f64,
    pub horizontal: Vec<HElement>,
    pub vertical: Vec<VElement>,
    pub irregularity: IrregularitySpec,
    /// Apply the Earth-curvature drop so that heights follow the design.
    pub earth_curvature: bool,
}

/// A sum of sinusoids Σ a sin(k s + φ).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct SineSum {
    /// (wavenumber k rad/m, amplitude a, phase φ rad)
    pub comps: Vec<(f64, f64, f64)>,
}

impl SineSum {
    /// Random spectrum (see [`IrregularitySpectrum`]).
    pub fn random(sp: &IrregularitySpectrum, scale: f64, rng: &mut impl Rng) -> Self {
        let n = sp.n.max(1);
        let (l0, l1) = (sp.wavelength_min_m.ln(), sp.wavelength_max_m.ln());
        let p = if sp.amp_at_min > 0.0 && sp.amp_at_max > 0.0 && l1 > l0 {
            (sp.amp_at_max / sp.amp_at_min).ln() / (l1 - l0)
        } else {
            0.0
        };
        let comps = (0..n)
            .map(|i| {
                let u: f64 = rng.random();
                let ll = l0 + (l1 - l0) * (i as f64 + u) / n as f64;
                let lam = ll.exp();
                let a = sp.amp_at_min * (lam / sp.wavelength_min_m).powf(p) * scale;
                let ph = rng.random::<f64>() * std::f64::consts::TAU;
                (std::f64::consts::TAU / lam, a, ph)
            })
            .collect();
        Self { comps }
    }

    /// Series at s0 (exact to h³).
    #[inline]
    pub fn eval(&self, s0: f64) -> T4 {
        let mut c = [0.0; 4];
        for &(k, a, ph) in &self.comps {
            let (s, co) = (k * s0 + ph).sin_cos();
            let ak = a * k;
            c[0] += a * s;
            c[1] += ak * co;
            c[2] -= ak * k * s * 0.5;
            c[3] -= ak * k * k * co / 6.0;
        }
        T4(c)
    }

    #[inline]
    pub fn value(&self, s: f64) -> f64 {
        self.comps
            .iter()
            .map(|&(k, a, ph)| a * (k * s + ph).sin())
            .sum()
    }
}

/// Built horizontal element with its start chainage and start heading.
#[derive(Debug, Clone)]
struct HBuilt {
    s0: f64,
    psi0: f64,
    k0: f64,
    dk: f64, // (κ1 − κ0)/L
    c0: f64,
    dc: f64,
}

#[derive(Debug, Clone)]
struct VBuilt {
    s0: f64,
    h0: f64,
    g0: f64,
    dg: f64,
}

/// Values of the design alignment at one chainage (no irregularities).
#[derive(Debug, Clone, Copy)]
pub struct DesignPoint {
    /// t-frame NED position of the design rail point, m.
    pub p_t_m: Vector3<f64>,
    pub heading_rad: f64,
    pub curvature_1pm: f64,
    pub design_h_m: f64,
    pub grade: f64,
    /// d(grade)/ds, 1/m (positive sag).
    pub vertical_curvature_1pm: f64,
    pub cant_rad: f64,
}

/// Series of the reference rail contact point and the rail frame at s0.
#[derive(Debug, Clone, Copy)]
pub struct RailSeries {
    /// P(s0 + h) in t (NED at origin), m; exact to h³.
    pub p: V3,
    /// Rail-frame Euler angles (w.r.t. t), exact to h².
    pub roll: T4,
    pub pitch: T4,
    pub yaw: T4,
}

/// Irregularity values put into the track at one chainage.
#[derive(Debug, Clone, Copy, Default)]
pub struct IrregularityValues {
    pub vertical_m: f64,
    pub lateral_m: f64,
    pub crosslevel_rad: f64,
}

const KNOT_STEP_M: f64 = 1.0;
const RUN_M: f64 = 1.0e4;
// 5-point Gauss–Legendre: ±√(5 ∓ 2√(10/7))/3, weights (322 ± 13√70)/900, 128/225
const GL5_X: [f64; 5] = [
    -0.906_179_845_938_663_99,
    -0.538_469_310_105_683_09,
    0.0,
    0.538_469_310_105_683_09,
    0.906_179_845_938_663_99,
];
const GL5_W: [f64; 5] = [
    0.236_926_885_056_189_09,
    0.478_628_670_499_366_47,
    0.568_888_888_888_888_89,
    0.478_628_670_499_366_47,
    0.236_926_885_056_189_09,
];

#[derive(Debug, Clone)]
pub struct Track {
    pub spec: TrackSpec,
    h: Vec<HBuilt>,
    v: Vec<VBuilt>,
    knots_s0: f64,
    knots: Vec<[f64; 2]>,
    pub vertical_irr: SineSum,
    pub lateral_irr: SineSum,
    /// Cross level as a roll angle, rad.
    pub crosslevel_irr: SineSum,
    /// Gaussian radius of curvature at the origin + h0, m.
    r_earth_m: f64,
    /// Origin in ECEF, m, and C_t^e.
    pub origin_ecef_m: Vector3<f64>,
    pub c_te: Matrix3<f64>,
    /// Sorted chainages where a curvature, cant or grade rate changes.
    pub breakpoints_m: Vec<f64>,
    /// Chainage range of the designed elements.
    pub s_begin_m: f64,
    pub s_end_m: f64,
}

/// Elements of at least 1 m keep breakpoints sparse (≤ 1 per IMU interval
/// at trolley speeds); curvature, cant and grade must be continuous (the
/// position and the attitude of the rail are then continuous).
fn validate_spec(spec: &TrackSpec) -> anyhow::Result<()> {
    anyhow::ensure!(!spec.horizontal.is_empty(), "track: no horizontal elements");
    anyhow::ensure!(!spec.vertical.is_empty(), "track: no vertical elements");
    for (i, e) in spec.horizontal.iter().enumerate() {
        anyhow::ensure!(
            e.length_m >= 1.0 && e.length_m.is_finite(),
            "track: horizontal element {i}: length_m must be >= 1 m, got {}",
            e.length_m
        );
    }
    for (i, w) in spec.horizontal.windows(2).enumerate() {
        anyhow::ensure!(
            (w[0].curvature_end_1pm - w[1].curvature_start_1pm).abs() < 1e-12
                && (w[0].cant_end_rad - w[1].cant_start_rad).abs() < 1e-12,
            "track: horizontal elements {i} and {}: curvature and cant must be continuous \
             (end {} 1/m, {} rad; start {} 1/m, {} rad): insert a transition",
            i + 1,
            w[0].curvature_end_1pm,
            w[0].cant_end_rad,
            w[1].curvature_start_1pm,
            w[1].cant_start_rad
        );
    }
    for (i, e) in spec.vertical.iter().enumerate() {
        anyhow::ensure!(
            e.length_m >= 1.0 && e.length_m.is_finite(),
            "track: vertical element {i}: length_m must be >= 1 m, got {}",
            e.length_m
        );
    }
    for (i, w) in spec.vertical.windows(2).enumerate() {
        anyhow::ensure!(
            (w[0].grade_end - w[1].grade_start).abs() < 1e-12,
            "track: vertical elements {i} and {}: grade must be continuous (end {}, start {})",
            i + 1,
            w[0].grade_end,
            w[1].grade_start
        );
    }
    Ok(())
}

/// The horizontal alignment: run-in, the elements, run-out; the element
/// ends go into `breaks`. Returns the elements and the chainage of the end
/// of the last designed one.
fn build_horizontal(spec: &TrackSpec, breaks: &mut Vec<f64>) -> (Vec<HBuilt>, f64) {
    let first = &spec.horizontal[0];
    let last = spec.horizontal.last().expect("non-empty");
    let mut h = Vec::new();
    let psi_start = spec.start_heading_deg.to_radians();
    let s_begin = spec.chainage_start_m;
    // run-in: constant curvature/cant of the first element's start, ending at s_begin with psi_start
    h.push(HBuilt {
        s0: s_begin - RUN_M,
        psi0: psi_start - first.curvature_start_1pm * RUN_M,
        k0: first.curvature_start_1pm,
        dk: 0.0,
        c0: first.cant_start_rad,
        dc: 0.0,
    });
    let mut s = s_begin;
    let mut psi = psi_start;
    for e in &spec.horizontal {
        let dk = (e.curvature_end_1pm - e.curvature_start_1pm) / e.length_m;
        h.push(HBuilt {
            s0: s,
            psi0: psi,
            k0: e.curvature_start_1pm,
            dk,
            c0: e.cant_start_rad,
            dc: (e.cant_end_rad - e.cant_start_rad) / e.length_m,
        });
        psi += e.curvature_start_1pm * e.length_m + 0.5 * dk * e.length_m * e.length_m;
        s += e.length_m;
        breaks.push(s);
    }
    h.push(HBuilt {
        s0: s,
        psi0: psi,
        k0: last.curvature_end_1pm,
        dk: 0.0,
        c0: last.cant_end_rad,
        dc: 0.0,
    });
    (h, s)
}

/// The vertical profile: run-in, the elements, run-out (as
/// [`build_horizontal`]).
fn build_vertical(spec: &TrackSpec, breaks: &mut Vec<f64>) -> (Vec<VBuilt>, f64) {
    let s_begin = spec.chainage_start_m;
    let vf = &spec.vertical[0];
    let vl = spec.vertical.last().expect("non-empty");
    let mut v = vec![VBuilt {
        s0: s_begin - RUN_M,
        h0: spec.origin_h_m - vf.grade_start * RUN_M,
        g0: vf.grade_start,
        dg: 0.0,
    }];
    let mut s = s_begin;
    let mut hh = spec.origin_h_m;
    for e in &spec.vertical {
        let dg = (e.grade_end - e.grade_start) / e.length_m;
        v.push(VBuilt {
            s0: s,
            h0: hh,
            g0: e.grade_start,
            dg,
        });
        hh += e.grade_start * e.length_m + 0.5 * dg * e.length_m * e.length_m;
        s += e.length_m;
        breaks.push(s);
    }
    v.push(VBuilt {
        s0: s,
        h0: hh,
        g0: vl.grade_end,
        dg: 0.0,
    });
    (v, s)
}

impl Track {
    pub fn new(spec: &TrackSpec, rng: &mut impl Rng) -> anyhow::Result<Self> {
        validate_spec(spec)?;
        let s_begin = spec.chainage_start_m;
        let mut breaks = vec![s_begin];
        let (h, s_end_h) = build_horizontal(spec, &mut breaks);
        let (v, s_end_v) = build_vertical(spec, &mut breaks);
        breaks.sort_by(|a, b| a.total_cmp(b));
        breaks.dedup_by(|a, b| (*a - *b).abs() < 1e-9);

        let irr = &spec.irregularity;
        let (vertical_irr, lateral_irr, crosslevel_irr) = if irr.enabled {
            (
                SineSum::random(&irr.vertical_m, 1.0, rng),
                SineSum::random(&irr.lateral_m, 1.0, rng),
                SineSum::random(&irr.crosslevel_m, 1.0 / irr.gauge_m, rng),
            )
        } else {
            Default::default()
        };

        let lat0 = spec.origin_lat_deg.to_radians();
        let lon0 = spec.origin_lon_deg.to_radians();
        let (rm, rn) = crate::nav::earth::radii_m(lat0);
        let blh0 = Vector3::new(lat0, lon0, spec.origin_h_m);
        let s_end = s_end_h.max(s_end_v);
        let mut track = Track {
            spec: spec.clone(),
            h,
            v,
            knots_s0: s_begin - 500.0,
            knots: Vec::new(),
            vertical_irr,
            lateral_irr,
            crosslevel_irr,
            r_earth_m: (rm * rn).sqrt() + spec.origin_h_m,
            origin_ecef_m: crate::nav::earth::blh_to_ecef(&blh0),
            c_te: crate::nav::earth::cne(lat0, lon0),
            breakpoints_m: breaks,
            s_begin_m: s_begin,
            s_end_m: s_end,
        };
        track.knots = track.design_knots();
        Ok(track)
    }

    /// Knot table of the design alignment X_d (N, E) every KNOT_STEP_M from
    /// `knots_s0` to 500 m past the end, with X_d(s_begin) = 0.
    fn design_knots(&self) -> Vec<[f64; 2]> {
        let n_knots = ((self.s_end_m + 500.0 - self.knots_s0) / KNOT_STEP_M).ceil() as usize + 1;
        let mut knots = Vec::with_capacity(n_knots);
        // X_d(s_begin) = 0: integrate backwards to the first knot
        let x_first = self.integrate_xy(self.s_begin_m, self.knots_s0);
        let mut x = x_first;
        knots.push(x);
        for j in 1..n_knots {
            let a = self.knots_s0 + (j - 1) as f64 * KNOT_STEP_M;
            let b = a + KNOT_STEP_M;
            let d = self.integrate_xy(a, b);
            x = [x[0] + d[0], x[1] + d[1]];
            knots.push(x);
        }
        knots
    }

    #[inline]
    fn h_index(&self, s: f64) -> usize {
        let i = self.h.partition_point(|e| e.s0 <= s);
        i.saturating_sub(1)
    }
    #[inline]
    fn v_index(&self, s: f64) -> usize {
        let i = self.v.partition_point(|e| e.s0 <= s);
        i.saturating_sub(1)
    }

    /// Heading ψ at s (design).
    #[inline]
    fn psi_at(&self, i: usize, s: f64) -> f64 {
        let e = &self.h[i];
        let u = s - e.s0;
        e.psi0 + e.k0 * u + 0.5 * e.dk * u * u
    }

    /// ∫ₐᵇ (cos ψ, sin ψ) ds, split at element boundaries and in panels ≤ 1 m,
    /// 5-point Gauss–Legendre per panel (ψ is a quadratic polynomial per element
    /// with |ψ''| ≤ 1e-3 rad/m²: exact to rounding).
    fn integrate_xy(&self, a: f64, b: f64) -> [f64; 2] {
        if a == b {
            return [0.0, 0.0];
        }
        let (lo, hi, sign) = if a < b { (a, b, 1.0) } else { (b, a, -1.0) };
        let mut acc = [0.0, 0.0];
        let mut x = lo;
        while x < hi {
            let i = self.h_index(x);
            let elem_end = if i + 1 < self.h.len() {
                self.h[i + 1].s0
            } else {
                f64::INFINITY
            };
            let y = hi.min(elem_end).min(x + KNOT_STEP_M);
            let half = 0.5 * (y - x);
            let mid = 0.5 * (x + y);
            for (xi, wi) in GL5_X.iter().zip(GL5_W.iter()) {
                let psi = self.psi_at(i, mid + half * xi);
                let (sn, cs) = psi.sin_cos();
                acc[0] += wi * half * cs;
                acc[1] += wi * half * sn;
            }
            x = y;
        }
        [sign * acc[0], sign * acc[1]]
    }

    /// Design horizontal position X_d(s) (N, E in t), m.
    pub fn design_xy(&self, s: f64) -> [f64; 2] {
        let j = (((s - self.knots_s0) / KNOT_STEP_M).floor().max(0.0) as usize)
            .min(self.knots.len() - 1);
        let sj = self.knots_s0 + j as f64 * KNOT_STEP_M;
        let d = self.integrate_xy(sj, s);
        [self.knots[j][0] + d[0], self.knots[j][1] + d[1]]
    }

    /// Irregularities put in at s.
    pub fn irregularities(&self, s: f64) -> IrregularityValues {
        IrregularityValues {
            vertical_m: self.vertical_irr.value(s),
            lateral_m: self.lateral_irr.value(s),
            crosslevel_rad: self.crosslevel_irr.value(s),
        }
    }

    /// Design values at s (no irregularities).
    pub fn design(&self, s: f64) -> DesignPoint {
        let r = self.series(s, false);
        let i = self.h_index(s);
        let e = &self.h[i];
        let u = s - e.s0;
        let vi = self.v_index(s);
        let ve = &self.v[vi];
        let uv = s - ve.s0;
        DesignPoint {
            p_t_m: Vector3::new(r.p[0].v(), r.p[1].v(), r.p[2].v()),
            heading_rad: self.psi_at(i, s),
            curvature_1pm: e.k0 + e.dk * u,
            design_h_m: ve.h0 + ve.g0 * uv + 0.5 * ve.dg * uv * uv,
            grade: ve.g0 + ve.dg * uv,
            vertical_curvature_1pm: ve.dg,
            cant_rad: e.c0 + e.dc * u,
        }
    }

    /// Series of the rail contact point and the rail-frame attitude at s0.
    pub fn series(&self, s0: f64, with_irregularities: bool) -> RailSeries {
        let i = self.h_index(s0);
        let e = &self.h[i];
        let u0 = s0 - e.s0;
        let psi = T4([
            e.psi0 + e.k0 * u0 + 0.5 * e.dk * u0 * u0,
            e.k0 + e.dk * u0,
            0.5 * e.dk,
            0.0,
        ]);
        let (sp, cp) = psi.sin_cos();
        let xy = self.design_xy(s0);
        let xn = cp.integrate(xy[0]);
        let xe = sp.integrate(xy[1]);
        let cant = T4([e.c0 + e.dc * u0, e.dc, 0.0, 0.0]);

        let vi = self.v_index(s0);
        let ve = &self.v[vi];
        let uv = s0 - ve.s0;
        let hd = T4([
            ve.h0 + ve.g0 * uv + 0.5 * ve.dg * uv * uv,
            ve.g0 + ve.dg * uv,
            0.5 * ve.dg,
            0.0,
        ]);

        let (mut hn, mut he, mut d, mut roll) = (xn, xe, -(hd + (-self.spec.origin_h_m)), cant);
        if with_irregularities {
            let y = self.lateral_irr.eval(s0);
            // n_h = (−sin ψ, cos ψ)
            hn = hn - y * sp;
            he = he + y * cp;
            d = d + self.vertical_irr.eval(s0);
            roll = roll + self.crosslevel_irr.eval(s0);
        }
        if self.spec.earth_curvature {
            d = d + (hn * hn + he * he).scale(0.5 / self.r_earth_m);
        }
        let p = [hn, he, d];
        let t = [hn.deriv(), he.deriv(), d.deriv()];
        let yaw = t[1].atan2(t[0]);
        let horiz = (t[0] * t[0] + t[1] * t[1]).sqrt();
        let pitch = (-t[2]).atan2(horiz);
        RailSeries {
            p,
            roll,
            pitch,
            yaw,
        }
    }

    /// t-frame NED position → ECEF, m.
    #[inline]
    pub fn t_to_ecef(&self, p_t: &Vector3<f64>) -> Vector3<f64> {
        self.origin_ecef_m + self.c_te * p_t
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn spec() -> TrackSpec {
        TrackSpec {
            origin_lat_deg: 30.5,
            origin_lon_deg: 114.3,
            origin_h_m: 20.0,
            start_heading_deg: 30.0,
            chainage_start_m: 1000.0,
            horizontal: vec![
                HElement::straight(50.0),
                HElement {
                    length_m: 60.0,
                    curvature_start_1pm: 0.0,
                    curvature_end_1pm: 1.0 / 500.0,
                    cant_start_rad: 0.0,
                    cant_end_rad: 0.06,
                },
                HElement {
                    length_m: 80.0,
                    curvature_start_1pm: 1.0 / 500.0,
                    curvature_end_1pm: 1.0 / 500.0,
                    cant_start_rad: 0.06,
                    cant_end_rad: 0.06,
                },
            ],
            vertical: vec![
                VElement {
                    length_m: 70.0,
                    grade_start: 0.004,
                    grade_end: 0.004,
                },
                VElement {
                    length_m: 100.0,
                    grade_start: 0.004,
                    grade_end: -0.003,
                },
            ],
            irregularity: IrregularitySpec::default(),
            earth_curvature: true,
        }
    }

    #[test]
    fn clothoid_heading_and_position_closed_forms() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let tr = Track::new(&spec(), &mut rng).unwrap();
        // heading after the clothoid: ψ0 + L κ1 / 2
        let psi = tr.design(1110.0).heading_rad;
        let exp = 30f64.to_radians() + 60.0 / 500.0 / 2.0;
        assert!((psi - exp).abs() < 1e-14);
        // straight: X = s·(cos ψ, sin ψ)
        let xy = tr.design_xy(1040.0);
        let (s, c) = 30f64.to_radians().sin_cos();
        assert!(
            (xy[0] - 40.0 * c).abs() < 1e-10 && (xy[1] - 40.0 * s).abs() < 1e-10,
            "{xy:?} {} {}",
            40.0 * c,
            40.0 * s
        );
        // arc: points at constant distance R from the centre
        let centre = {
            let x = tr.design_xy(1110.0);
            let p = tr.design(1110.0).heading_rad;
            [x[0] - 500.0 * p.sin(), x[1] + 500.0 * p.cos()]
        };
        for s in [1120.0, 1150.0, 1189.0] {
            let x = tr.design_xy(s);
            let r = ((x[0] - centre[0]).powi(2) + (x[1] - centre[1]).powi(2)).sqrt();
            assert!((r - 500.0).abs() < 1e-9, "r = {r}");
            // GL constants: nodes and weights integrate x⁸ exactly
        }
        let m8: f64 = GL5_X
            .iter()
            .zip(GL5_W.iter())
            .map(|(x, w)| w * x.powi(8))
            .sum();
        assert!((m8 - 2.0 / 9.0).abs() < 1e-15);
        {}
        // clothoid series expansion: N(L) ≈ L − L⁵/(40 R² L²) for heading 0
        let mut sp = spec();
        sp.start_heading_deg = 0.0;
        sp.horizontal = vec![HElement {
            length_m: 60.0,
            curvature_start_1pm: 0.0,
            curvature_end_1pm: 1.0 / 500.0,
            cant_start_rad: 0.0,
            cant_end_rad: 0.0,
        }];
        let tr = Track::new(&sp, &mut rng).unwrap();
        let (l, a2) = (60.0f64, 500.0 * 60.0);
        let x = tr.design_xy(1060.0);
        let xn = l - l.powi(5) / (40.0 * a2 * a2) + l.powi(9) / (3456.0 * a2.powi(4))
            - l.powi(13) / (599_040.0 * a2.powi(6));
        let xe = l.powi(3) / (6.0 * a2) - l.powi(7) / (336.0 * a2.powi(3))
            + l.powi(11) / (42_240.0 * a2.powi(5));
        assert!(
            (x[0] - xn).abs() < 5e-11 && (x[1] - xe).abs() < 5e-11,
            "{x:?} {xn} {xe}"
        );
    }

    #[test]
    fn series_derivatives_match_values() {
        // test-only: compare analytic derivatives with the series evaluated at shifted points
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let tr = Track::new(&spec(), &mut rng).unwrap();
        for s0 in [1010.3, 1075.0, 1130.7] {
            let a = tr.series(s0, true);
            let h = 1e-3;
            let b = tr.series(s0 + h, true);
            let c = tr.series(s0 - h, true);
            for k in 0..3 {
                let d1 = (b.p[k].v() - c.p[k].v()) / (2.0 * h);
                assert!(
                    (d1 - a.p[k].d(1)).abs() < 1e-6,
                    "k={k} {d1} {}",
                    a.p[k].d(1)
                );
                let d2 = (b.p[k].v() - 2.0 * a.p[k].v() + c.p[k].v()) / (h * h);
                assert!((d2 - a.p[k].d(2)).abs() < 1e-3);
                // series value at s0+h from the expansion
                let e: f64 = (0..4).map(|j| a.p[k].0[j] * h.powi(j as i32)).sum();
                assert!((e - b.p[k].v()).abs() < 1e-10);
            }
            let yaw1 = (b.yaw.v() - c.yaw.v()) / (2.0 * h);
            assert!((yaw1 - a.yaw.d(1)).abs() < 1e-6);
            let p1 = (b.pitch.v() - c.pitch.v()) / (2.0 * h);
            assert!((p1 - a.pitch.d(1)).abs() < 1e-6);
        }
    }

    #[test]
    fn heights_follow_design_with_curvature_term() {
        let mut sp = spec();
        sp.irregularity.enabled = false;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let tr = Track::new(&sp, &mut rng).unwrap();
        for s in [1000.0, 1100.0, 1170.0] {
            let d = tr.design(s);
            let blh = crate::nav::earth::ecef_to_blh(&tr.t_to_ecef(&d.p_t_m));
            assert!(
                (blh[2] - d.design_h_m).abs() < 1e-3,
                "{} {}",
                blh[2],
                d.design_h_m
            );
        }
    }
}
