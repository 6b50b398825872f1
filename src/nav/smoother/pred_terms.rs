//! The relative-accuracy prediction of [`super::relative`] split into the
//! terms each epoch completes, so that a consumer (the monitor) can pool
//! them over any window of epochs.
//!
//! A [`RelativePredictor`] fed newest first (as a backward pass produces
//! the epochs) pools σ1 pair variances and ADEV cluster-pair terms; the
//! terms completed when epoch k is pushed are the difference of its pooled
//! sums (pooled value² × count) before and after the push: the σ1 pairs
//! whose earlier end is k and the ADEV cluster pairs closed at k. Summed
//! over the epochs of a window, pooled (sum over count) and rooted, they
//! give the prediction over the pairs and cluster pairs that end in it.

use super::relative::{RelativePrediction, RelativePredictor};
use nalgebra::SMatrix;

/// The predicted terms completed at one epoch, [lateral, vertical].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PredTerms {
    /// Σ Var(h_lᵀe_l − h_kᵀe_k) over the σ1 pairs, m².
    pub sigma1_sum_m2: [f64; 2],
    /// Σ ½ Var(x̄_B − x̄_A) over the ADEV cluster pairs, m².
    pub adev_sum_m2: [f64; 2],
    pub pairs: u32,
    pub cluster_pairs: u32,
}

/// Sums of a prediction: (σ1 sums, pairs, ADEV sums, cluster pairs).
type Sums = ([f64; 2], usize, [f64; 2], usize);

fn sums(p: &RelativePrediction) -> Sums {
    let s = |v: Option<f64>, n: usize| v.map_or(0.0, |x| x * x * n as f64);
    (
        [s(p.sigma1_m[0], p.pairs), s(p.sigma1_m[1], p.pairs)],
        p.pairs,
        [
            s(p.adev_m[0], p.cluster_pairs),
            s(p.adev_m[1], p.cluster_pairs),
        ],
        p.cluster_pairs,
    )
}

/// A [`RelativePredictor`] that hands out the terms of each epoch pushed.
#[derive(Debug, Clone)]
pub struct TermTap<const N: usize> {
    pred: RelativePredictor<N>,
    last: Sums,
}

impl<const N: usize> TermTap<N> {
    /// `scale_m`: L; `epochs_per_scale`: as [`RelativePredictor::new`].
    pub fn new(scale_m: f64, epochs_per_scale: usize) -> Self {
        Self {
            pred: RelativePredictor::new(scale_m, epochs_per_scale)
                .with_grid(super::relative::DEFAULT_GRID_M),
            last: ([0.0; 2], 0, [0.0; 2], 0),
        }
    }

    /// [`RelativePredictor::push_back`], returning the terms it completed.
    pub fn push_back(
        &mut self,
        dist_m: f64,
        heading_rad: f64,
        p_smoothed: &SMatrix<f64, N, N>,
        gain_next: Option<&SMatrix<f64, N, N>>,
    ) -> PredTerms {
        self.pred
            .push_back(dist_m, heading_rad, p_smoothed, gain_next);
        let now = sums(&self.pred.prediction());
        let (a, b) = (now, self.last);
        self.last = now;
        PredTerms {
            sigma1_sum_m2: [a.0[0] - b.0[0], a.0[1] - b.0[1]],
            adev_sum_m2: [a.2[0] - b.2[0], a.2[1] - b.2[1]],
            pairs: (a.1 - b.1) as u32,
            cluster_pairs: (a.3 - b.3) as u32,
        }
    }

    /// The pooled prediction over everything pushed.
    pub fn prediction(&self) -> RelativePrediction {
        self.pred.prediction()
    }
}

/// The pooled prediction of a sum of terms: (σ1, ADEV) [lateral, vertical],
/// m (NaN without pairs).
pub fn pooled(t: &PredTerms) -> ([f64; 2], [f64; 2]) {
    let root = |s: f64, n: u32| {
        if n > 0 {
            (s.max(0.0) / n as f64).sqrt()
        } else {
            f64::NAN
        }
    };
    (
        [
            root(t.sigma1_sum_m2[0], t.pairs),
            root(t.sigma1_sum_m2[1], t.pairs),
        ],
        [
            root(t.adev_sum_m2[0], t.cluster_pairs),
            root(t.adev_sum_m2[1], t.cluster_pairs),
        ],
    )
}

impl std::ops::AddAssign for PredTerms {
    fn add_assign(&mut self, o: Self) {
        for ax in 0..2 {
            self.sigma1_sum_m2[ax] += o.sigma1_sum_m2[ax];
            self.adev_sum_m2[ax] += o.adev_sum_m2[ax];
        }
        self.pairs += o.pairs;
        self.cluster_pairs += o.cluster_pairs;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::SMatrix;

    /// The terms of every push, summed and pooled, give the predictor's own
    /// pooled figures.
    #[test]
    fn terms_summed_over_all_epochs_give_the_pooled_prediction() {
        type M = SMatrix<f64, 3, 3>;
        let mut tap = TermTap::<3>::new(5.0, 8);
        let mut total = PredTerms::default();
        for k in (0..400).rev() {
            let p = M::from_fn(|i, j| {
                let base = if i == j { 1e-8 } else { 2e-9 };
                base * (1.0 + 0.3 * ((k + i + j) as f64 * 0.37).sin())
            });
            let a = M::from_fn(|i, j| if i == j { 0.97 } else { 0.01 });
            let gain = (k != 399).then_some(&a);
            total += tap.push_back(k as f64 * 0.7, 0.4, &p, gain); // one epoch per 0.625 m grid cell
        }
        let p = tap.prediction();
        assert_eq!(total.pairs as usize, p.pairs);
        assert_eq!(total.cluster_pairs as usize, p.cluster_pairs);
        assert!(p.pairs > 300 && p.cluster_pairs > 20);
        let (s1, ad) = pooled(&total);
        for ax in 0..2 {
            let (x, y) = (s1[ax], p.sigma1_m[ax].unwrap());
            assert!((x - y).abs() <= 1e-12 * y, "σ1 {x} vs {y}");
            let (x, y) = (ad[ax], p.adev_m[ax].unwrap());
            assert!((x - y).abs() <= 1e-12 * y, "ADEV {x} vs {y}");
        }
    }
}
