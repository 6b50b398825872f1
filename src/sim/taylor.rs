//! Truncated Taylor series in one variable (the chainage offset h = s − s0):
//! `T4([c0, c1, c2, c3])` represents f(s0 + h) = c0 + c1 h + c2 h² + c3 h³ + O(h⁴).
//!
//! This is forward-mode differentiation (the chain rule applied mechanically):
//! every geometric quantity of the track and of the trolley is built from
//! elementary functions of the chainage with these operations, so its
//! derivatives are analytic, never differenced. Coefficient k of a result
//! depends only on coefficients ≤ k of the operands, so a quantity obtained
//! by [`T4::deriv`] (valid to h² only) keeps its lower coefficients exact.

use std::ops::{Add, Mul, Neg, Sub};

/// Truncated Taylor series, 4 coefficients (value, d/ds, d²/ds²/2, d³/ds³/6).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct T4(pub [f64; 4]);

impl T4 {
    pub const ZERO: T4 = T4([0.0; 4]);
    #[inline]
    pub fn constant(c: f64) -> T4 {
        T4([c, 0.0, 0.0, 0.0])
    }
    /// The variable itself at `x0`: x0 + h.
    #[inline]
    pub fn variable(x0: f64) -> T4 {
        T4([x0, 1.0, 0.0, 0.0])
    }
    #[inline]
    pub fn v(&self) -> f64 {
        self.0[0]
    }
    /// k-th derivative at h = 0 (k ≤ 3).
    #[inline]
    pub fn d(&self, k: usize) -> f64 {
        const F: [f64; 4] = [1.0, 1.0, 2.0, 6.0];
        self.0[k] * F[k]
    }
    #[inline]
    pub fn scale(self, a: f64) -> T4 {
        T4([a * self.0[0], a * self.0[1], a * self.0[2], a * self.0[3]])
    }
    /// d/dh (the top coefficient becomes unknown and is set to 0).
    #[inline]
    pub fn deriv(self) -> T4 {
        T4([self.0[1], 2.0 * self.0[2], 3.0 * self.0[3], 0.0])
    }
    /// ∫₀ʰ f, plus the constant `c0` (the top coefficient of f is dropped).
    #[inline]
    pub fn integrate(self, c0: f64) -> T4 {
        T4([c0, self.0[0], self.0[1] / 2.0, self.0[2] / 3.0])
    }
    /// (sin f, cos f).
    pub fn sin_cos(self) -> (T4, T4) {
        let u = &self.0;
        let (s0, c0) = u[0].sin_cos();
        let mut s = [s0, 0.0, 0.0, 0.0];
        let mut c = [c0, 0.0, 0.0, 0.0];
        // k s_k = Σ_{j=1..k} j u_j c_{k−j};  k c_k = −Σ j u_j s_{k−j}
        for k in 1..4 {
            let mut ss = 0.0;
            let mut cc = 0.0;
            for j in 1..=k {
                ss += j as f64 * u[j] * c[k - j];
                cc -= j as f64 * u[j] * s[k - j];
            }
            s[k] = ss / k as f64;
            c[k] = cc / k as f64;
        }
        (T4(s), T4(c))
    }
    /// 1 / f (f(0) ≠ 0).
    pub fn recip(self) -> T4 {
        let b = &self.0;
        let mut q = [1.0 / b[0], 0.0, 0.0, 0.0];
        for k in 1..4 {
            let mut acc = 0.0;
            for j in 1..=k {
                acc += b[j] * q[k - j];
            }
            q[k] = -acc / b[0];
        }
        T4(q)
    }
    /// √f (f(0) > 0).
    pub fn sqrt(self) -> T4 {
        let a = &self.0;
        let r0 = a[0].sqrt();
        let mut r = [r0, 0.0, 0.0, 0.0];
        for k in 1..4 {
            let mut acc = 0.0;
            for j in 1..k {
                acc += r[j] * r[k - j];
            }
            r[k] = (a[k] - acc) / (2.0 * r0);
        }
        T4(r)
    }
    /// atan2(y, x) with y = self: integral of (x y' − y x')/(x² + y²).
    pub fn atan2(self, x: T4) -> T4 {
        let y = self;
        let num = x * y.deriv() - y * x.deriv();
        let den = x * x + y * y;
        (num * den.recip()).integrate(y.0[0].atan2(x.0[0]))
    }
}

impl Add for T4 {
    type Output = T4;
    #[inline]
    fn add(self, o: T4) -> T4 {
        T4([
            self.0[0] + o.0[0],
            self.0[1] + o.0[1],
            self.0[2] + o.0[2],
            self.0[3] + o.0[3],
        ])
    }
}
impl Sub for T4 {
    type Output = T4;
    #[inline]
    fn sub(self, o: T4) -> T4 {
        T4([
            self.0[0] - o.0[0],
            self.0[1] - o.0[1],
            self.0[2] - o.0[2],
            self.0[3] - o.0[3],
        ])
    }
}
impl Neg for T4 {
    type Output = T4;
    #[inline]
    fn neg(self) -> T4 {
        self.scale(-1.0)
    }
}
impl Mul for T4 {
    type Output = T4;
    #[inline]
    fn mul(self, o: T4) -> T4 {
        let a = &self.0;
        let b = &o.0;
        T4([
            a[0] * b[0],
            a[0] * b[1] + a[1] * b[0],
            a[0] * b[2] + a[1] * b[1] + a[2] * b[0],
            a[0] * b[3] + a[1] * b[2] + a[2] * b[1] + a[3] * b[0],
        ])
    }
}
impl Add<f64> for T4 {
    type Output = T4;
    #[inline]
    fn add(self, c: f64) -> T4 {
        let mut r = self;
        r.0[0] += c;
        r
    }
}

/// 3-vector of series.
pub type V3 = [T4; 3];
/// 3×3 matrix of series, row-major `m[row][col]`.
pub type M3 = [[T4; 3]; 3];

#[inline]
pub fn v_add(a: &V3, b: &V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline]
pub fn v_sub(a: &V3, b: &V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
pub fn m_mul(a: &M3, b: &M3) -> M3 {
    let mut r = [[T4::ZERO; 3]; 3];
    for (i, row) in r.iter_mut().enumerate() {
        for (j, e) in row.iter_mut().enumerate() {
            *e = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    r
}
#[inline]
pub fn m_vec(a: &M3, v: &V3) -> V3 {
    [
        a[0][0] * v[0] + a[0][1] * v[1] + a[0][2] * v[2],
        a[1][0] * v[0] + a[1][1] * v[1] + a[1][2] * v[2],
        a[2][0] * v[0] + a[2][1] * v[1] + a[2][2] * v[2],
    ]
}
/// Matrix of series times a constant matrix.
pub fn m_mul_const(a: &M3, b: &nalgebra::Matrix3<f64>) -> M3 {
    let mut r = [[T4::ZERO; 3]; 3];
    for (i, row) in r.iter_mut().enumerate() {
        for (j, e) in row.iter_mut().enumerate() {
            *e = a[i][0].scale(b[(0, j)]) + a[i][1].scale(b[(1, j)]) + a[i][2].scale(b[(2, j)]);
        }
    }
    r
}
/// Matrix of series times a constant vector.
pub fn m_vec_const(a: &M3, v: &nalgebra::Vector3<f64>) -> V3 {
    [
        a[0][0].scale(v[0]) + a[0][1].scale(v[1]) + a[0][2].scale(v[2]),
        a[1][0].scale(v[0]) + a[1][1].scale(v[1]) + a[1][2].scale(v[2]),
        a[2][0].scale(v[0]) + a[2][1].scale(v[1]) + a[2][2].scale(v[2]),
    ]
}

/// Coefficient k of a vector series, as a nalgebra vector (k-th derivative / k!).
#[inline]
pub fn v_coef(a: &V3, k: usize) -> nalgebra::Vector3<f64> {
    nalgebra::Vector3::new(a[0].0[k], a[1].0[k], a[2].0[k])
}
/// Coefficient k of a matrix series.
#[inline]
pub fn m_coef(a: &M3, k: usize) -> nalgebra::Matrix3<f64> {
    nalgebra::Matrix3::from_fn(|i, j| a[i][j].0[k])
}

/// C = R_z(yaw) R_y(pitch) R_x(roll) (the DCM of [`crate::nav::rotation::euler_to_dcm`])
/// for series angles.
pub fn euler_to_dcm(roll: T4, pitch: T4, yaw: T4) -> M3 {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    [
        [cp * cy, -(cr * sy) + sr * sp * cy, sr * sy + cr * sp * cy],
        [cp * sy, cr * cy + sr * sp * sy, -(sr * cy) + cr * sp * sy],
        [-sp, sr * cp, cr * cp],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Compare a series built at x0 with the function evaluated at x0 + h,
    /// for several small h (the residual must scale as h⁴).
    fn check(series: T4, f: impl Fn(f64) -> f64, x0: f64, order: usize) {
        for &h in &[1e-2f64, 5e-3] {
            let approx: f64 = (0..order).map(|k| series.0[k] * h.powi(k as i32)).sum();
            let exact = f(x0 + h);
            let bound = 50.0 * h.powi(order as i32) * (1.0 + exact.abs());
            assert!(
                (approx - exact).abs() < bound,
                "h={h} approx={approx} exact={exact}"
            );
        }
    }

    #[test]
    fn elementary_functions_match_closed_forms() {
        let x0 = 0.7;
        let x = T4::variable(x0);
        let g = x * x + x.scale(0.5) + 1.0; // x² + x/2 + 1
        let (s, c) = g.sin_cos();
        check(s, |x| (x * x + 0.5 * x + 1.0).sin(), x0, 4);
        check(c, |x| (x * x + 0.5 * x + 1.0).cos(), x0, 4);
        check(g.recip(), |x| 1.0 / (x * x + 0.5 * x + 1.0), x0, 4);
        check(g.sqrt(), |x| (x * x + 0.5 * x + 1.0).sqrt(), x0, 4);
        let (sx, cx) = x.sin_cos();
        let y = sx.scale(2.0) + 0.3;
        // deriv() drops the top coefficient and integrate() restores it: exact to h³
        check(
            y.atan2(cx + 0.1),
            |x| (2.0 * x.sin() + 0.3).atan2(x.cos() + 0.1),
            x0,
            4,
        );
        // exact derivative values
        let (s2, _) = (x * x).sin_cos();
        assert!((s2.d(1) - 2.0 * x0 * (x0 * x0).cos()).abs() < 1e-15);
        let d2 = 2.0 * (x0 * x0).cos() - 4.0 * x0 * x0 * (x0 * x0).sin();
        assert!((s2.d(2) - d2).abs() < 1e-14);
    }

    #[test]
    fn dcm_matches_rotation_module() {
        let r = T4([0.1, 0.01, 0.002, 0.0]);
        let p = T4([-0.2, 0.02, 0.0, 0.0]);
        let y = T4([2.5, -0.03, 0.001, 0.0]);
        let c = euler_to_dcm(r, p, y);
        let c0 = crate::nav::rotation::euler_to_dcm(&nalgebra::Vector3::new(0.1, -0.2, 2.5));
        assert!((m_coef(&c, 0) - c0).norm() < 1e-15);
        // derivative vs central difference of the closed form (test-only check)
        let h = 1e-6;
        let cp = crate::nav::rotation::euler_to_dcm(&nalgebra::Vector3::new(
            0.1 + 0.01 * h + 0.002 * h * h,
            -0.2 + 0.02 * h,
            2.5 - 0.03 * h + 0.001 * h * h,
        ));
        let cm = crate::nav::rotation::euler_to_dcm(&nalgebra::Vector3::new(
            0.1 - 0.01 * h + 0.002 * h * h,
            -0.2 - 0.02 * h,
            2.5 + 0.03 * h + 0.001 * h * h,
        ));
        assert!(((cp - cm) / (2.0 * h) - m_coef(&c, 1)).norm() < 1e-9);
    }
}
