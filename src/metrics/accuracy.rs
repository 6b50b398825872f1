//! Relative accuracy of an estimated trajectory against a reference:
//! errors (estimated − reference, reference interpolated linearly in time to
//! the estimate's epochs, through exact local NED offsets), track frame,
//! passes, resampling on the distance grid, and the statistics per pass and
//! pooled over passes.

use super::distance::{
    cumulative_distance_m, interp_at, ned_to_track, resample_uniform, speed_mps, split_passes,
    travel_heading_rad, PassConfig,
};
use super::stats::{self, SumSq};
use crate::nav::earth::ned_offset_m;
use nalgebra::Vector3;

/// A trajectory in memory (e.g. read from a `.nav` file). Angles in rad.
#[derive(Debug, Clone, Default)]
pub struct Trajectory {
    pub t_s: Vec<f64>,
    /// (lat rad, lon rad, h m).
    pub blh: Vec<[f64; 3]>,
    pub vel_ned_mps: Vec<[f64; 3]>,
    pub rpy_rad: Vec<[f64; 3]>,
}

impl Trajectory {
    pub fn len(&self) -> usize {
        self.t_s.len()
    }
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }
    /// The epochs up to time `t_end_s` (the trajectory is in time order).
    pub fn up_to(&self, t_end_s: f64) -> Trajectory {
        let n = self.t_s.iter().take_while(|&&t| t <= t_end_s).count();
        Trajectory {
            t_s: self.t_s[..n].to_vec(),
            blh: self.blh[..n].to_vec(),
            vel_ned_mps: self.vel_ned_mps[..n].to_vec(),
            rpy_rad: self.rpy_rad[..n].to_vec(),
        }
    }
    /// Local NED offsets of every epoch from `origin` (lat, lon, h).
    pub fn ned_from(&self, origin: &[f64; 3]) -> Vec<[f64; 3]> {
        let o = Vector3::from(*origin);
        self.blh
            .iter()
            .map(|p| {
                let d = ned_offset_m(&o, &Vector3::from(*p));
                [d[0], d[1], d[2]]
            })
            .collect()
    }
}

/// Names of the track-frame axes, in [`crate::msg::axis`] order.
pub const AXIS_NAMES: [&str; 3] = ["along", "lateral", "vertical"];

#[derive(Debug, Clone)]
pub struct AccuracyConfig {
    /// Resampling step, m (0.625 m = sleeper spacing).
    pub spacing_m: f64,
    /// Distance scales L, m (each a multiple of `spacing_m`).
    pub scales_m: Vec<f64>,
    pub pass: PassConfig,
    /// σ1 threshold (paper eq. 10), m, at `limit_scale_m`.
    pub sigma1_limit_m: f64,
    /// ADEV threshold (paper eq. 16), m, at `limit_scale_m`.
    pub adev_limit_m: f64,
    pub limit_scale_m: f64,
}

impl Default for AccuracyConfig {
    fn default() -> Self {
        Self {
            spacing_m: 0.625,
            scales_m: vec![0.625, 1.25, 2.5, 5.0, 10.0],
            pass: PassConfig::default(),
            sigma1_limit_m: 0.67e-3,
            adev_limit_m: 0.16e-3,
            limit_scale_m: 5.0,
        }
    }
}

impl AccuracyConfig {
    /// Scales as grid steps; error naming the offending scale.
    pub fn scale_steps(&self) -> anyhow::Result<Vec<usize>> {
        self.scales_m
            .iter()
            .map(|&l| {
                stats::scale_steps(l, self.spacing_m).ok_or_else(|| {
                    anyhow::anyhow!(
                        "distance scale {l} m is not a positive multiple of the grid spacing {} m",
                        self.spacing_m
                    )
                })
            })
            .collect()
    }
}

/// Accumulated statistics of one axis (pooled form).
#[derive(Debug, Clone, Default)]
pub struct AxisAccum {
    pub rms: SumSq,
    /// Σ y² with n = N − 1 per pass (eq. 1).
    pub sigma_eq1: SumSq,
    /// Σ (y − ȳ_pass)² with n = N − 1 per pass (std about each pass's mean).
    pub std: SumSq,
    pub sigma1: Vec<SumSq>,
    pub adev: Vec<SumSq>,
    pub oadev: Vec<SumSq>,
}

impl AxisAccum {
    pub fn from_sequence(y: &[f64], steps: &[usize]) -> Self {
        let r = stats::rms_accum(y);
        Self {
            rms: r,
            sigma_eq1: SumSq {
                sum: r.sum,
                n: r.n.saturating_sub(1),
            },
            std: {
                let mean = if y.is_empty() {
                    0.0
                } else {
                    y.iter().sum::<f64>() / y.len() as f64
                };
                SumSq {
                    sum: y.iter().map(|v| (v - mean).powi(2)).sum(),
                    n: y.len().saturating_sub(1),
                }
            },
            sigma1: steps.iter().map(|&m| stats::sigma1_accum(y, m)).collect(),
            adev: steps.iter().map(|&m| stats::adev_accum(y, m)).collect(),
            oadev: steps.iter().map(|&m| stats::oadev_accum(y, m)).collect(),
        }
    }
    pub fn add(&mut self, o: &AxisAccum) {
        self.rms.add(o.rms);
        self.sigma_eq1.add(o.sigma_eq1);
        self.std.add(o.std);
        for (a, b) in [
            (&mut self.sigma1, &o.sigma1),
            (&mut self.adev, &o.adev),
            (&mut self.oadev, &o.oadev),
        ] {
            if a.is_empty() {
                a.resize(b.len(), SumSq::default());
            }
            for (x, y) in a.iter_mut().zip(b) {
                x.add(*y);
            }
        }
    }
    pub fn result(&self) -> AxisResult {
        AxisResult {
            rms_m: self.rms.sqrt_mean(),
            sigma_eq1_m: self.sigma_eq1.sqrt_mean(),
            std_m: self.std.sqrt_mean(),
            sigma1_m: self.sigma1.iter().map(|s| s.sqrt_mean()).collect(),
            adev_m: self.adev.iter().map(|s| s.sqrt_mean()).collect(),
            oadev_m: self.oadev.iter().map(|s| s.sqrt_mean()).collect(),
        }
    }
}

/// Correlation length ℓ of the exponential model C(L) = s² exp(−L/ℓ) that
/// reproduces σ1 at scale L from the std s: σ1² = 2 s² (1 − e^(−L/ℓ)), so
/// ℓ = −L / ln(1 − σ1²/(2 s²)). This is the `corr_length_m` the monitor
/// stage needs for its covariance prediction. `None` if undefined.
pub fn corr_length_fit_m(std_m: f64, sigma1_m: f64, scale_m: f64) -> Option<f64> {
    let r = 1.0 - sigma1_m * sigma1_m / (2.0 * std_m * std_m);
    (std_m > 0.0 && r > 0.0 && r < 1.0).then(|| -scale_m / r.ln())
}

/// Figures of one axis; vectors are indexed like `AccuracyConfig::scales_m`.
#[derive(Debug, Clone, Default)]
pub struct AxisResult {
    pub rms_m: Option<f64>,
    pub sigma_eq1_m: Option<f64>,
    /// Std about each pass's mean (pooled), m.
    pub std_m: Option<f64>,
    pub sigma1_m: Vec<Option<f64>>,
    pub adev_m: Vec<Option<f64>>,
    pub oadev_m: Vec<Option<f64>>,
}

/// One pass resampled on the distance grid.
#[derive(Debug, Clone)]
pub struct PassErrors {
    pub direction: i8,
    pub t_start_s: f64,
    pub t_end_s: f64,
    /// Distance travelled from the start of the run at each grid point, m.
    pub dist_m: Vec<f64>,
    /// [along, lateral, vertical] error at each grid point, m.
    pub err_m: Vec<[f64; 3]>,
    pub axes: [AxisResult; 3],
}

#[derive(Debug, Clone)]
pub struct AccuracyResult {
    pub passes: Vec<PassErrors>,
    pub pooled: [AxisResult; 3],
    /// Estimate epochs outside the reference's time span (not used).
    pub outside_reference: usize,
    pub stopped_epochs: usize,
    pub dropped_short_passes: usize,
    pub non_increasing_points: usize,
}

/// Errors (est − reference) of every estimate epoch in the track frame of the
/// estimate's direction of travel; `None` outside the reference's time span.
pub fn track_errors(est: &Trajectory, reference: &Trajectory) -> Vec<Option<[f64; 3]>> {
    let origin = reference.blh[0];
    let ref_ned = reference.ned_from(&origin);
    let est_ned = est.ned_from(&origin);
    let mut cur = 0usize;
    (0..est.len())
        .map(|i| {
            let r = interp_at(&reference.t_s, &ref_ned, est.t_s[i], &mut cur)?;
            let e = [
                est_ned[i][0] - r[0],
                est_ned[i][1] - r[1],
                est_ned[i][2] - r[2],
            ];
            Some(ned_to_track(&e, travel_heading_rad(&est.vel_ned_mps[i])))
        })
        .collect()
}

/// The whole chain. Distance and passes come from the estimate's velocity.
pub fn compute(
    est: &Trajectory,
    reference: &Trajectory,
    cfg: &AccuracyConfig,
) -> anyhow::Result<AccuracyResult> {
    anyhow::ensure!(est.len() >= 2, "estimate has fewer than 2 epochs");
    anyhow::ensure!(reference.len() >= 2, "reference has fewer than 2 epochs");
    let steps = cfg.scale_steps()?;
    let errs = track_errors(est, reference);
    let outside_reference = errs.iter().filter(|e| e.is_none()).count();
    let speed: Vec<f64> = est.vel_ned_mps.iter().map(speed_mps).collect();
    let dist = cumulative_distance_m(&est.t_s, &speed);
    let split = split_passes(&est.vel_ned_mps, &dist, &cfg.pass);
    let mut pooled: [AxisAccum; 3] = Default::default();
    let mut passes = Vec::new();
    let mut non_increasing = 0;
    for p in &split.passes {
        let idx: Vec<usize> = p
            .epochs
            .iter()
            .copied()
            .filter(|&i| errs[i].is_some())
            .collect();
        if idx.len() < 2 {
            continue;
        }
        let x: Vec<f64> = idx.iter().map(|&i| dist[i]).collect();
        let v: Vec<[f64; 3]> = idx.iter().map(|&i| errs[i].unwrap()).collect();
        let g = resample_uniform(&x, &v, cfg.spacing_m);
        non_increasing += g.non_increasing;
        let mut axes: [AxisResult; 3] = Default::default();
        for (a, axis) in axes.iter_mut().enumerate() {
            let y: Vec<f64> = g.values.iter().map(|e| e[a]).collect();
            let acc = AxisAccum::from_sequence(&y, &steps);
            pooled[a].add(&acc);
            *axis = acc.result();
        }
        passes.push(PassErrors {
            direction: p.direction,
            t_start_s: est.t_s[idx[0]],
            t_end_s: est.t_s[*idx.last().unwrap()],
            dist_m: g.x_m,
            err_m: g.values,
            axes,
        });
    }
    Ok(AccuracyResult {
        passes,
        pooled: [pooled[0].result(), pooled[1].result(), pooled[2].result()],
        outside_reference,
        stopped_epochs: split.stopped_epochs,
        dropped_short_passes: split.dropped_short_passes,
        non_increasing_points: non_increasing,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corr_length_fit_inverts_the_model() {
        for ell in [50.0, 1000.0, 20000.0] {
            let s = 5e-3;
            let s1 = s * (2.0 * (1.0 - (-5.0f64 / ell).exp())).sqrt();
            let got = corr_length_fit_m(s, s1, 5.0).unwrap();
            assert!((got - ell).abs() < 1e-6 * ell, "{got} vs {ell}");
        }
        // σ1 ≥ √2 s (uncorrelated or worse) has no positive correlation length
        assert_eq!(corr_length_fit_m(1.0, 2f64.sqrt(), 5.0), None);
        assert_eq!(corr_length_fit_m(0.0, 0.0, 5.0), None);
    }

    #[test]
    fn std_is_about_each_pass_mean() {
        let a = AxisAccum::from_sequence(&[1.0, 2.0, 3.0], &[1]);
        let mut b = AxisAccum::from_sequence(&[11.0, 12.0, 13.0], &[1]);
        b.add(&a);
        // (1 + 0 + 1) · 2 / (2 + 2)
        assert!((b.result().std_m.unwrap() - 1.0).abs() < 1e-15);
    }
}
