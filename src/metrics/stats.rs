//! The paper's statistics on a uniformly spaced sequence (section 2).
//!
//! All functions take a slice `y` of values on a uniform grid (spacing Δ, here
//! a distance step) and a scale given as a whole number of steps `m`
//! (L = m·Δ). They never allocate, so the monitor stage can call them on its
//! ring buffers. A result that is undefined for the data (too few points)
//! is `None`, never NaN.
//!
//! For pooling several passes, every statistic also exists as a
//! [`SumSq`] accumulator form (`*_accum`): sum of squares and count; the
//! pooled value is sqrt(Σ sum / Σ count) with the same denominators as the
//! single-sequence formula.

/// Sum of squared terms and the denominator count, for pooling.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SumSq {
    pub sum: f64,
    pub n: usize,
}

impl SumSq {
    pub fn add(&mut self, o: SumSq) {
        self.sum += o.sum;
        self.n += o.n;
    }
    /// sqrt(sum / n), `None` when n == 0.
    pub fn sqrt_mean(&self) -> Option<f64> {
        (self.n > 0).then(|| (self.sum / self.n as f64).sqrt())
    }
}

/// RMS: sqrt(Σ y² / N).
pub fn rms(y: &[f64]) -> Option<f64> {
    rms_accum(y).sqrt_mean()
}

pub fn rms_accum(y: &[f64]) -> SumSq {
    SumSq {
        sum: y.iter().map(|v| v * v).sum(),
        n: y.len(),
    }
}

/// Paper eq. 1: σ = sqrt(Σ_{i=1..N} Δx² / (N − 1)). Note: the errors are not
/// mean-removed (the systematic part is kept: this is the absolute accuracy).
pub fn sigma_eq1(y: &[f64]) -> Option<f64> {
    if y.len() < 2 {
        return None;
    }
    let s: f64 = y.iter().map(|v| v * v).sum();
    Some((s / (y.len() - 1) as f64).sqrt())
}

/// Paper eq. 2 / eq. 10, overlapping form: all pairs of points L = m·Δ apart,
/// σ1 = sqrt(Σ_i (y[i+m] − y[i])² / (N − m)).
///
/// Eq. 2 builds one sequence at spacing L (N1 points, N1 − 1 differences,
/// denominator N1 − 1). For m = 1 the two are identical. For m > 1 this form
/// averages over all m possible grid offsets of that sequence (every point is
/// an A_i of eq. 10), which is the same estimator with m times more pairs.
/// [`sigma1_subsampled`] is the literal eq. 2.
pub fn sigma1(y: &[f64], m: usize) -> Option<f64> {
    sigma1_accum(y, m).sqrt_mean()
}

pub fn sigma1_accum(y: &[f64], m: usize) -> SumSq {
    if m == 0 || y.len() <= m {
        return SumSq::default();
    }
    let sum = (0..y.len() - m).map(|i| (y[i + m] - y[i]).powi(2)).sum();
    SumSq {
        sum,
        n: y.len() - m,
    }
}

/// Literal paper eq. 2: the sequence y[0], y[m], y[2m], … (N1 points) and its
/// N1 − 1 consecutive differences, denominator N1 − 1.
pub fn sigma1_subsampled(y: &[f64], m: usize) -> Option<f64> {
    if m == 0 {
        return None;
    }
    let n1 = y.len().div_ceil(m);
    if n1 < 2 {
        return None;
    }
    let sum: f64 = (0..n1 - 1)
        .map(|k| (y[(k + 1) * m] - y[k * m]).powi(2))
        .sum();
    Some((sum / (n1 - 1) as f64).sqrt())
}

/// Paper eq. 5, non-overlapping Allan deviation: averages x̄_k of N_L =
/// ⌊N/m⌋ consecutive clusters of m points (clusters averaged first),
/// σ_ADEV = sqrt(Σ_{k=1}^{N_L−1} (x̄_{k+1} − x̄_k)² / (2 (N_L − 1))).
/// Identical to allantools `adev(y, rate=1/Δ, data_type='freq', taus=[m Δ])`.
pub fn adev(y: &[f64], m: usize) -> Option<f64> {
    adev_accum(y, m).sqrt_mean()
}

/// Accumulator form of [`adev`]: `sum` = Σ (x̄_{k+1} − x̄_k)², `n` = 2 (N_L − 1).
pub fn adev_accum(y: &[f64], m: usize) -> SumSq {
    if m == 0 {
        return SumSq::default();
    }
    let nl = y.len() / m;
    if nl < 2 {
        return SumSq::default();
    }
    let inv = 1.0 / m as f64;
    let mean = |k: usize| y[k * m..(k + 1) * m].iter().sum::<f64>() * inv;
    let mut prev = mean(0);
    let mut sum = 0.0;
    for k in 1..nl {
        let cur = mean(k);
        sum += (cur - prev).powi(2);
        prev = cur;
    }
    SumSq {
        sum,
        n: 2 * (nl - 1),
    }
}

/// Overlapping Allan deviation: the cluster pair [i, i+m) and [i+m, i+2m)
/// for every start i = 0..N−2m, σ = sqrt(Σ (x̄_B − x̄_A)² / (2 (N − 2m + 1))).
/// Identical to allantools `oadev(..., data_type='freq')`.
pub fn oadev(y: &[f64], m: usize) -> Option<f64> {
    oadev_accum(y, m).sqrt_mean()
}

pub fn oadev_accum(y: &[f64], m: usize) -> SumSq {
    if m == 0 || y.len() < 2 * m {
        return SumSq::default();
    }
    let n_terms = y.len() - 2 * m + 1;
    // Running window sums (O(N), no allocation).
    let mut sa: f64 = y[..m].iter().sum();
    let mut sb: f64 = y[m..2 * m].iter().sum();
    let inv = 1.0 / m as f64;
    let mut sum = ((sb - sa) * inv).powi(2);
    for i in 1..n_terms {
        sa += y[i + m - 1] - y[i - 1];
        sb += y[i + 2 * m - 1] - y[i + m - 1];
        sum += ((sb - sa) * inv).powi(2);
    }
    SumSq {
        sum,
        n: 2 * n_terms,
    }
}

/// Scale L (m) as a whole number of grid steps; `None` if L is not a
/// multiple of the spacing (to 1e-9 relative) or is zero.
pub fn scale_steps(scale_m: f64, spacing_m: f64) -> Option<usize> {
    let r = scale_m / spacing_m;
    let m = r.round();
    (m >= 1.0 && (r - m).abs() <= 1e-9 * r.max(1.0)).then_some(m as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    const Y: [f64; 8] = [1.0, 2.0, 4.0, 3.0, 5.0, 9.0, 6.0, 2.0];

    #[test]
    fn hand_vector() {
        // eq. 1: Σ y² = 1+4+16+9+25+81+36+4 = 176, N − 1 = 7.
        assert!((sigma_eq1(&Y).unwrap() - (176.0f64 / 7.0).sqrt()).abs() < 1e-14);
        // eq. 2, L = 1: differences 1, 2, −1, 2, 4, −3, −4; squares sum 51;
        // N1 = 8 points, N1 − 1 = 7 differences → sqrt(51/7).
        let s = (51.0f64 / 7.0).sqrt();
        assert!((sigma1(&Y, 1).unwrap() - s).abs() < 1e-14);
        assert!((sigma1_subsampled(&Y, 1).unwrap() - s).abs() < 1e-14);
        // L = 2 overlapping: y[i+2]−y[i] = 3, 1, 1, 6, 1, −7 → 97 / 6.
        assert!((sigma1(&Y, 2).unwrap() - (97.0f64 / 6.0).sqrt()).abs() < 1e-14);
        // L = 2 literal eq. 2: 1, 4, 5, 6 → 3, 1, 1 → 11 / 3.
        assert!((sigma1_subsampled(&Y, 2).unwrap() - (11.0f64 / 3.0).sqrt()).abs() < 1e-14);
        // eq. 5, m = 2: cluster means 1.5, 3.5, 7, 4 (N_L = 4); differences
        // 2, 3.5, −3 → 4 + 12.25 + 9 = 25.25; 2 (N_L − 1) = 6 → sqrt(25.25/6).
        assert!((adev(&Y, 2).unwrap() - (25.25f64 / 6.0).sqrt()).abs() < 1e-14);
        // overlapping, m = 2: window means 1.5, 3, 3.5, 4, 7, 7.5, 4; pairs i, i+2:
        // 2, 1, 3.5, 3.5, −3 → 38.5; 2·5 = 10 → sqrt(3.85).
        assert!((oadev(&Y, 2).unwrap() - (38.5f64 / 10.0).sqrt()).abs() < 1e-14);
        // m = 1: ADEV = σ1(Δ)/√2 on the same pairs (N−1 differences).
        assert!((adev(&Y, 1).unwrap() - s / 2f64.sqrt()).abs() < 1e-14);
        assert!((oadev(&Y, 1).unwrap() - s / 2f64.sqrt()).abs() < 1e-14);
        // m = 3: means 7/3, 17/3 (last 2 points dropped) → (10/3)² / 2.
        assert!((adev(&Y, 3).unwrap() - (100.0f64 / 9.0 / 2.0).sqrt()).abs() < 1e-14);
        assert!(adev(&Y, 5).is_none());
        assert!(oadev(&Y, 5).is_none());
        assert!(sigma1(&Y, 8).is_none());
        assert!((rms(&Y).unwrap() - 22.0f64.sqrt()).abs() < 1e-14);
    }

    #[test]
    fn constant_offset_cancels_and_eq4_ordering() {
        // A constant (systematic) error vanishes from σ1 and ADEV, not from σ.
        let y: Vec<f64> = Y.iter().map(|v| v + 100.0).collect();
        assert!((sigma1(&y, 1).unwrap() - sigma1(&Y, 1).unwrap()).abs() < 1e-12);
        assert!((adev(&y, 2).unwrap() - adev(&Y, 2).unwrap()).abs() < 1e-12);
        assert!(sigma_eq1(&y).unwrap() > 100.0);
    }

    #[test]
    fn pooling_matches_concatenated_denominators() {
        let mut acc = adev_accum(&Y[..4], 2);
        acc.add(adev_accum(&Y[4..], 2));
        // (1.5→3.5)² = 4, (7→4)² = 9; n = 2 + 2
        assert_eq!(acc.n, 4);
        assert!((acc.sqrt_mean().unwrap() - (13.0f64 / 4.0).sqrt()).abs() < 1e-14);
    }

    #[test]
    fn scale_steps_checks_multiples() {
        assert_eq!(scale_steps(5.0, 0.625), Some(8));
        assert_eq!(scale_steps(0.625, 0.625), Some(1));
        assert_eq!(scale_steps(1.0, 0.625), None);
        assert_eq!(scale_steps(0.0, 0.625), None);
    }
}
