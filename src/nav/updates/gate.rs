//! Chi-square innovation gate and per-type counters.

/// Measurement kinds (index into [`GateStats::accepted`]).
pub mod kind {
    pub const GNSS_POS: usize = 0;
    pub const GNSS_VEL: usize = 1;
    pub const NHC: usize = 2;
    pub const ODO: usize = 3;
    pub const ZUPT: usize = 4;
    pub const N_KINDS: usize = 5;
    pub const NAMES: [&str; N_KINDS] = ["gnss_pos", "gnss_vel", "nhc", "odo", "zupt"];
}

/// Counters per measurement kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GateStats {
    pub accepted: [u64; kind::N_KINDS],
    pub rejected: [u64; kind::N_KINDS],
    /// Measurements not used for another reason (late, outside the run, bad std).
    pub skipped: [u64; kind::N_KINDS],
}

impl GateStats {
    pub fn total_rejected(&self) -> u64 {
        self.rejected.iter().sum::<u64>() + self.skipped.iter().sum::<u64>()
    }
    pub fn summary(&self) -> String {
        let mut s = String::new();
        for k in 0..kind::N_KINDS {
            if !s.is_empty() {
                s.push_str(", ");
            }
            s.push_str(&format!(
                "{} {}/{}/{} (acc/rej/skip)",
                kind::NAMES[k],
                self.accepted[k],
                self.rejected[k],
                self.skipped[k]
            ));
        }
        s
    }
}

/// Regularised lower incomplete gamma P(a, x) by series / continued fraction
/// (Numerical Recipes `gammp`).
fn gamma_p(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let gln = ln_gamma(a);
    if x < a + 1.0 {
        let mut ap = a;
        let mut sum = 1.0 / a;
        let mut del = sum;
        for _ in 0..1000 {
            ap += 1.0;
            del *= x / ap;
            sum += del;
            if del.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        sum * (-x + a * x.ln() - gln).exp()
    } else {
        // continued fraction for Q, Lentz
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..1000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < 1e-16 {
                break;
            }
        }
        1.0 - (-x + a * x.ln() - gln).exp() * h
    }
}

/// ln Γ(a) (Lanczos, g = 7).
fn ln_gamma(a: f64) -> f64 {
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    let x = a - 1.0;
    let mut s = C[0];
    for (i, c) in C.iter().enumerate().skip(1) {
        s += c / (x + i as f64);
    }
    let t = x + 7.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + s.ln()
}

/// Chi-square quantile for `dof` degrees of freedom at probability `p`
/// (bisection on the CDF). `p >= 1` returns ∞ (gate disabled).
pub fn chi2_quantile(dof: usize, p: f64) -> f64 {
    if p >= 1.0 {
        return f64::INFINITY;
    }
    let a = dof as f64 / 2.0;
    let (mut lo, mut hi) = (0.0, 1.0);
    while gamma_p(a, hi / 2.0) < p {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if gamma_p(a, mid / 2.0) < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Thresholds for dof 1..=3 at the configured probability.
#[derive(Debug, Clone, Copy)]
pub struct Gate {
    pub thr: [f64; 4],
}

impl Gate {
    pub fn new(p: f64) -> Self {
        Self {
            thr: [
                0.0,
                chi2_quantile(1, p),
                chi2_quantile(2, p),
                chi2_quantile(3, p),
            ],
        }
    }
    pub fn threshold(&self, dof: usize) -> f64 {
        self.thr[dof.min(3)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn chi2_quantiles_match_tables() {
        // closed forms: dof 2: −2 ln(1 − p); table values for dof 1 and 3
        assert!((chi2_quantile(2, 0.999) - (-2.0 * (0.001f64).ln())).abs() < 1e-9);
        assert!((chi2_quantile(1, 0.999) - 10.827_566).abs() < 1e-5);
        assert!((chi2_quantile(3, 0.999) - 16.266_236).abs() < 1e-5);
        assert!((chi2_quantile(1, 0.95) - 3.841_459).abs() < 1e-5);
        assert!(chi2_quantile(3, 1.0).is_infinite());
    }
}
