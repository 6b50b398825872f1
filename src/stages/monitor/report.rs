//! The monitor's accuracy report: measured against the reference, or
//! predicted from the smoother's std under the exponential model.

use super::*;

impl MonitorStage {
    /// Predicted σ1 (m steps) from the std window under the exponential model.
    pub(super) fn predicted_sigma1(&self, a: usize, m: usize) -> f64 {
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
    pub(super) fn predicted_adev(&self, a: usize, m: usize) -> f64 {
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

    /// The smoother's fields and its predicted σ1 / ADEV over the window.
    fn add_prediction(&self, rep: &mut AccuracyReport) {
        let (kind, lag, blend, scale) = self.smoother;
        rep.smoother_kind = kind;
        rep.smoother_lag_s = lag;
        rep.smoother_blend_s = blend;
        rep.pred_scale_m = scale;
        let mut sum = PredTerms::default();
        let (mut t0, mut t1) = (f64::NAN, f64::NAN);
        for (t, a, b) in self.pred.as_slice() {
            if t.pairs == 0 && t.cluster_pairs == 0 {
                continue;
            }
            sum += *t;
            if t0.is_nan() {
                t0 = *a;
            }
            t1 = *b;
        }
        let (s1, ad) = crate::nav::smoother::pred_terms::pooled(&sum);
        rep.pred_sigma1_m = s1;
        rep.pred_adev_m = ad;
        rep.pred_t_first_s = t0;
        rep.pred_t_last_s = t1;
        rep.pred_pairs = sum.pairs;
        rep.pred_cluster_pairs = sum.cluster_pairs;
    }

    pub(super) fn publish_report(&mut self, t: f64, out: &mut dyn Output) {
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
            let flagged = a != crate::msg::axis::ALONG || self.s.flag_along;
            if flagged
                && (rep.sigma1_m[a][k] > rep.sigma1_limit_m || rep.adev_m[a][k] > rep.adev_limit_m)
            {
                rep.exceed_mask |= 1 << a;
            }
        }
        self.add_prediction(&mut rep);
        if rep.exceed_mask != 0 {
            self.exceeding_reports += 1;
        }
        self.reports += 1;
        out.publish(OUT_ACCURACY, MsgRef::Accuracy(&rep));
    }
}
