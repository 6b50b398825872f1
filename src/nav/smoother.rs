//! Rauch–Tung–Striebel smoothing of a closed-loop error-state filter, over a
//! whole run ([`RtsSmoother`]) or with a fixed lag ([`FixedLagSmoother`]).
//!
//! The smoother consumes what the filter publishes (per covariance epoch k:
//! x⁻_k, P⁻_k, x⁺_k, P⁺_k, Φ_k from k−1 to k, and the error state `dx_fed_k`
//! fed back into the nominal at k) and never re-runs the filter.
//!
//! # Closed-loop error state
//! At epoch k the filter's estimate x⁺_k is relative to the nominal *before*
//! feedback, n⁻_k. Feedback replaces the nominal by n_k = n⁻_k ⊖ dx_fed_k, so
//! relative to n_k the filtered error is x̃_k = x⁺_k − dx_fed_k (first order,
//! which is how the filter itself treats it), with covariance P⁺_k; and the
//! next prediction is x⁻_{k+1} = Φ_{k+1} x̃_k relative to n⁻_{k+1} (the
//! mechanization of n_k). Writing y_k for the smoothed error relative to n⁻_k,
//! the RTS recursion is
//!
//! ```text
//! y_N = x⁺_N
//! y_k = x⁺_k + A_k (y_{k+1} − x⁻_{k+1}),   A_k = P⁺_k Φ_{k+1}ᵀ (P⁻_{k+1})⁻¹
//! Pˢ_k = P⁺_k + A_k (Pˢ_{k+1} − P⁻_{k+1}) A_kᵀ
//! ```
//!
//! and the smoothed error relative to the published (post-feedback) nominal
//! n_k is xˢ_k = y_k − dx_fed_k: the smoothed state is n_k ⊖ xˢ_k.
//! A_k is obtained by a Cholesky solve of the equilibrated P⁻_{k+1}
//! (`P⁻ Aᵀ = Φ P⁺`), never an explicit inverse. The gain A_k is computed once,
//! when epoch k+1 arrives, and stored.
//!
//! # Between covariance epochs
//! For a time t in [t_k, t_{k+1}) with no measurement in between, the exact
//! smoothed error is x̂(t) + P(t|k) Φ(t_{k+1}, t)ᵀ λ_{k+1} with
//! λ_{k+1} = (P⁻_{k+1})⁻¹ (y_{k+1} − x⁻_{k+1}). Its correction to the filter
//! goes from `c_k = y_k − x⁺_k` at t_k to `d_{k+1} = y_{k+1} − x⁻_{k+1}` at
//! t_{k+1}⁻; [`SmoothedEpoch::correction_at`] interpolates it linearly in
//! time (exact at both ends; the interval is a few IMU samples).
//!
//! # Fixed lag
//! The fixed-lag smoother keeps a ring buffer of the lag. Each block of
//! `block_s` seconds of data it runs the backward recursion from the newest
//! epoch and emits the epochs older than `lag_s`. The backward recursion for
//! epoch k only involves epochs k..m, so each emitted state is exactly (same
//! operations, same bits) what a full RTS over the data received so far
//! (epochs ..=m) gives for it.
//!
//! No allocation per epoch: fixed-size matrices, storage reserved up front
//! (the full-run smoother's epoch vector grows geometrically).

use nalgebra::{SMatrix, SVector};
use std::collections::VecDeque;

/// Errors of the smoothers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SmootherError {
    #[error(
        "smoother: P⁻ at t = {t_s} s is not positive definite (diagonal {diag_index} = {value})"
    )]
    NotPositiveDefinite {
        t_s: f64,
        diag_index: usize,
        value: f64,
    },
    #[error("smoother: epoch time {t_s} s is not after the previous epoch {prev_t_s} s")]
    TimeOrder { t_s: f64, prev_t_s: f64 },
    #[error("smoother: non-finite value in the epoch at t = {t_s} s")]
    NonFinite { t_s: f64 },
    #[error(
        "smoother: the epoch at t = {t_s} s carries the wheel play's consider term (filter `nhcplay`) but the smoother was not given it (NavSmoother::with_play_consider)"
    )]
    PlayConsiderUnknown { t_s: f64 },
    #[error(
        "smoother: Φ at t = {t_s} s has off-diagonal entries in {rows} leading rows, the storage holds {max_rows}"
    )]
    PhiStructure {
        t_s: f64,
        rows: usize,
        max_rows: usize,
    },
}

/// One filter epoch as the smoother needs it (dimension `N`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochInput<const N: usize> {
    pub t_s: f64,
    pub x_minus: SVector<f64, N>,
    pub x_plus: SVector<f64, N>,
    pub dx_fed: SVector<f64, N>,
    pub p_minus: SMatrix<f64, N, N>,
    pub p_plus: SMatrix<f64, N, N>,
    /// Transition from the previous epoch (ignored for the first epoch).
    pub phi: SMatrix<f64, N, N>,
}

/// What is kept per epoch for the backward pass: the smoother gain to the
/// next epoch, A_k = P⁺_k Φ_{k+1}ᵀ (P⁻_{k+1})⁻¹, in factored form (two N×N
/// matrices: forming A costs ~N³ per epoch, the factors ~N³/6, and the
/// backward pass applies them to one vector, ~3N²). See
/// [`StoredEpoch::gain_mul`].
///
/// Φ_{k+1} is stored as its `M` leading rows plus its diagonal: rows `M..N`
/// must be diagonal (checked on push, [`SmootherError::PhiStructure`]). For
/// the navigation filter M = 9 of N = 21 (the sensor-error rows are
/// diagonal), which saves 232 of ~990 doubles per epoch: the full-run
/// smoother's memory (touching fresh pages is a large part of its cost).
/// `M = N` (the default) stores Φ whole.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StoredEpoch<const N: usize, const M: usize = N> {
    pub t_s: f64,
    pub x_minus: SVector<f64, N>,
    pub x_plus: SVector<f64, N>,
    pub dx_fed: SVector<f64, N>,
    /// Lower triangle with the diagonal: the Cholesky factor L of
    /// D P⁻_{k+1} D, D = diag(P⁻_{k+1})^-½ (valid when `has_gain`).
    /// Strict upper triangle: P⁺_k (symmetric; its diagonal is `p_plus_diag`).
    pub chol_p_plus: SMatrix<f64, N, N>,
    /// diag(P⁺_k).
    pub p_plus_diag: SVector<f64, N>,
    /// diag(D) of the next epoch (valid when `has_gain`).
    pub d_next: SVector<f64, N>,
    /// Rows 0..M of Φ_{k+1}, the transition to the next epoch (valid when
    /// `has_gain`).
    pub phi_next_rows: SMatrix<f64, M, N>,
    /// diag(Φ_{k+1}) (rows M..N of Φ_{k+1} are diagonal).
    pub phi_next_diag: SVector<f64, N>,
    pub has_gain: bool,
    /// Index of the epoch in the stream (0-based).
    pub index: u64,
}

impl<const N: usize, const M: usize> StoredEpoch<N, M> {
    /// A_k v = P⁺_k Φᵀ D L⁻ᵀ L⁻¹ D v (two triangular solves, Φᵀ·, P⁺·).
    pub fn gain_mul(&self, v: &SVector<f64, N>) -> SVector<f64, N> {
        crate::nav::simd::dispatch!(gain_mul_avx2, gain_mul_body, self, v)
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn gain_mul_avx2<const N: usize, const M: usize>(
    e: &StoredEpoch<N, M>,
    v: &SVector<f64, N>,
) -> SVector<f64, N> {
    gain_mul_body(e, v)
}

/// The body of [`StoredEpoch::gain_mul`].
#[inline(always)]
fn gain_mul_body<const N: usize, const M: usize>(
    e: &StoredEpoch<N, M>,
    v: &SVector<f64, N>,
) -> SVector<f64, N> {
    {
        let s = e.chol_p_plus.as_slice();
        let d = &e.d_next;
        let mut w = v.component_mul(d);
        // L z = w (by columns)
        for j in 0..N {
            let zj = w[j] / s[j * N + j];
            w[j] = zj;
            for i in (j + 1)..N {
                w[i] -= s[j * N + i] * zj;
            }
        }
        // Lᵀ u = z
        for j in (0..N).rev() {
            let mut acc = w[j];
            for i in (j + 1)..N {
                acc -= s[j * N + i] * w[i];
            }
            w[j] = acc / s[j * N + j];
        }
        let lam = w.component_mul(d);
        // g = Φᵀ λ: the leading rows, then the diagonal of the others (the
        // same sum in the same order as over the whole column: the terms
        // left out are exact zeros)
        let f = e.phi_next_rows.as_slice();
        let mut g = SVector::<f64, N>::zeros();
        for j in 0..N {
            let mut acc = 0.0;
            for i in 0..M {
                acc += f[j * M + i] * lam[i];
            }
            if j >= M {
                acc += e.phi_next_diag[j] * lam[j];
            }
            g[j] = acc;
        }
        // y = P⁺ g (strict upper triangle of column j: P⁺[i, j], i < j)
        let mut y = e.p_plus_diag.component_mul(&g);
        for j in 0..N {
            let mut acc = 0.0;
            for i in 0..j {
                let pij = s[j * N + i];
                y[i] += pij * g[j];
                acc += pij * g[i];
            }
            y[j] += acc;
        }
        y
    }
}

impl<const N: usize, const M: usize> StoredEpoch<N, M> {
    /// The gain A_k as a matrix (column c = A_k e_c); for the covariance
    /// recursion.
    pub fn gain_matrix(&self) -> SMatrix<f64, N, N> {
        let mut a = SMatrix::<f64, N, N>::zeros();
        for c in 0..N {
            let mut e = SVector::<f64, N>::zeros();
            e[c] = 1.0;
            a.set_column(c, &self.gain_mul(&e));
        }
        a
    }
}

/// Covariances kept per epoch when smoothed covariances are wanted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StoredCov<const N: usize> {
    pub p_minus: SMatrix<f64, N, N>,
    pub p_plus: SMatrix<f64, N, N>,
}

/// A smoothed epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoothedEpoch<const N: usize> {
    pub t_s: f64,
    /// Stream index of the epoch.
    pub index: u64,
    /// Smoothed error relative to the published (post-feedback) nominal:
    /// the smoothed state is `nominal ⊖ dx_smoothed`.
    pub dx_smoothed: SVector<f64, N>,
    /// Smoothing correction at t_k⁺ (relative to the filtered estimate after
    /// the update): y_k − x⁺_k.
    pub corr_plus: SVector<f64, N>,
    /// Smoothing correction at t_k⁻ (relative to the prediction): y_k − x⁻_k.
    pub corr_minus: SVector<f64, N>,
    /// Diagonal of the smoothed covariance (valid when `has_cov`).
    pub p_smoothed_diag: SVector<f64, N>,
    pub has_cov: bool,
    /// Newest epoch time used for this state minus t_s (the lag), s.
    pub lag_s: f64,
}

impl<const N: usize> SmoothedEpoch<N> {
    /// Smoothing correction to the filter output at time `t_s` in
    /// [self.t_s, next.t_s): linear in time from `corr_plus` of this epoch to
    /// `corr_minus` of the next. `next = None` (no later epoch) gives
    /// `corr_plus`. The filter output at t corrected by it (`filter ⊖ corr`)
    /// is the smoothed state.
    pub fn correction_at(&self, next: Option<&SmoothedEpoch<N>>, t_s: f64) -> SVector<f64, N> {
        match next {
            Some(n) if n.t_s > self.t_s => {
                let a = ((t_s - self.t_s) / (n.t_s - self.t_s)).clamp(0.0, 1.0);
                self.corr_plus * (1.0 - a) + n.corr_minus * a
            }
            _ => self.corr_plus,
        }
    }
}

/// Smoother gain A = P⁺ Φᵀ (P⁻)⁻¹ via Cholesky of the equilibrated P⁻
/// (D P⁻ D with D = diag(P⁻)^-½): Aᵀ = D (D P⁻ D)⁻¹ D Φ P⁺.
pub fn smoother_gain<const N: usize>(
    p_plus: &SMatrix<f64, N, N>,
    phi_next: &SMatrix<f64, N, N>,
    p_minus_next: &SMatrix<f64, N, N>,
    t_next_s: f64,
) -> Result<SMatrix<f64, N, N>, SmootherError> {
    let mut w = GainWork::<N>::new();
    let mut a = SMatrix::<f64, N, N>::zeros();
    gain_into(
        p_plus.as_slice(),
        phi_next.as_slice(),
        p_minus_next.as_slice(),
        t_next_s,
        &mut w,
        a.as_mut_slice(),
    )?;
    Ok(a)
}

/// Scratch of [`gain_into`] (kept by the smoothers: nothing on the stack per
/// epoch, no allocation).
#[derive(Debug, Clone)]
struct GainWork<const N: usize> {
    /// Cholesky factor L of D P⁻ D, column-major, lower triangle.
    l: SMatrix<f64, N, N>,
    /// Lᵀ (column k holds row k of L: contiguous for the back substitution).
    u: SMatrix<f64, N, N>,
    /// D Φ P⁺, then solved in place.
    b: SMatrix<f64, N, N>,
    /// diag(P⁻)^-½.
    d: SVector<f64, N>,
    /// 1 / diag(L).
    inv: SVector<f64, N>,
}

impl<const N: usize> GainWork<N> {
    fn new() -> Self {
        Self {
            l: SMatrix::zeros(),
            u: SMatrix::zeros(),
            b: SMatrix::zeros(),
            d: SVector::zeros(),
            inv: SVector::zeros(),
        }
    }
}

/// Number of leading rows of Φ (column-major `phi`, N×N) that have
/// off-diagonal entries: rows `m..N` are diagonal. For the navigation
/// filter's transition the sensor-error rows are (m = 9 of 21).
fn dense_rows<const N: usize>(phi: &[f64]) -> usize {
    for i in (0..N).rev() {
        if (0..N).any(|j| j != i && phi[j * N + i] != 0.0) {
            return i + 1;
        }
    }
    0
}

/// The gain of [`smoother_gain`] on column-major slices (N×N each), into
/// `out`. Hand-written kernels: Cholesky (left-looking, by columns), the
/// product D Φ P⁺ over the dense rows of Φ only ([`dense_rows`]; the others
/// are diagonal), and the triangular solves by column axpys. ~N³/6 + m N² +
/// N³ multiply-adds (m = 9, N = 21: ~12k instead of ~21k dense). `out` is
/// untouched on error.
fn gain_into<const N: usize>(
    p_plus: &[f64],
    phi: &[f64],
    p_minus: &[f64],
    t_next_s: f64,
    w: &mut GainWork<N>,
    out: &mut [f64],
) -> Result<(), SmootherError> {
    debug_assert!(p_plus.len() == N * N && phi.len() == N * N && p_minus.len() == N * N);
    debug_assert!(out.len() == N * N);
    // D = diag(P⁻)^-½ and the Cholesky factor L of M = D ½(P⁻ + P⁻ᵀ) D
    let d = w.d.as_mut_slice();
    let l = w.l.as_mut_slice();
    factor_p_minus::<N>(p_minus, t_next_s, d, l)?;
    let inv = w.inv.as_mut_slice();
    for j in 0..N {
        inv[j] = 1.0 / l[j * N + j];
    }
    // U = Lᵀ (column k = row k of L)
    let u = w.u.as_mut_slice();
    for k in 0..N {
        for i in 0..=k {
            u[k * N + i] = l[i * N + k];
        }
    }
    let m = dense_rows::<N>(phi);
    let b = w.b.as_mut_slice();
    for c in 0..N {
        let pc = &p_plus[c * N..c * N + N];
        let bc = &mut b[c * N..c * N + N];
        // (Φ P⁺)[.., c]: dense rows by column axpys, diagonal rows directly
        bc[..m].fill(0.0);
        for (j, &pjc) in pc.iter().enumerate() {
            let fj = &phi[j * N..j * N + m];
            for (x, f) in bc[..m].iter_mut().zip(fj) {
                *x += f * pjc;
            }
        }
        for i in m..N {
            bc[i] = phi[i * N + i] * pc[i];
        }
        for i in 0..N {
            bc[i] *= d[i];
        }
        // L y = b (forward, column axpys)
        for k in 0..N {
            let yk = bc[k] * inv[k];
            bc[k] = yk;
            let lk = &l[k * N + k + 1..k * N + N];
            for (x, lv) in bc[k + 1..].iter_mut().zip(lk) {
                *x -= lv * yk;
            }
        }
        // Lᵀ x = y (backward, column axpys on U = Lᵀ)
        for k in (0..N).rev() {
            let xk = bc[k] * inv[k];
            bc[k] = xk;
            let uk = &u[k * N..k * N + k];
            for (x, uv) in bc[..k].iter_mut().zip(uk) {
                *x -= uv * xk;
            }
        }
        for i in 0..N {
            bc[i] *= d[i];
        }
    }
    // A = Bᵀ
    for j in 0..N {
        for i in 0..N {
            out[j * N + i] = b[i * N + j];
        }
    }
    Ok(())
}

/// One backward step: (y_k, Pˢ_k) from (y_{k+1}, Pˢ_{k+1}).
#[inline]
fn backward_step<const N: usize, const M: usize>(
    k: &StoredEpoch<N, M>,
    next: &StoredEpoch<N, M>,
    y_next: &SVector<f64, N>,
) -> SVector<f64, N> {
    k.x_plus + k.gain_mul(&(y_next - next.x_minus))
}

#[inline]
fn backward_cov<const N: usize>(
    gain: &SMatrix<f64, N, N>,
    cov_k: &StoredCov<N>,
    cov_next: &StoredCov<N>,
    ps_next: &SMatrix<f64, N, N>,
) -> SMatrix<f64, N, N> {
    let ps = cov_k.p_plus + gain * (ps_next - cov_next.p_minus) * gain.transpose();
    // keep it exactly symmetric
    (ps + ps.transpose()) * 0.5
}

/// D = diag(P⁻)^-½ into `d` and the Cholesky factor L of D ½(P⁻ + P⁻ᵀ) D
/// into the lower triangle (with the diagonal) of the column-major N×N `l`;
/// the strict upper triangle of `l` is neither read nor written.
/// Left-looking by columns (~N³/6 multiply-adds).
fn factor_p_minus<const N: usize>(
    p_minus: &[f64],
    t_next_s: f64,
    d: &mut [f64],
    l: &mut [f64],
) -> Result<(), SmootherError> {
    crate::nav::simd::dispatch!(factor_avx2::<N>, factor_body::<N>, p_minus, t_next_s, d, l)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn factor_avx2<const N: usize>(
    p_minus: &[f64],
    t_next_s: f64,
    d: &mut [f64],
    l: &mut [f64],
) -> Result<(), SmootherError> {
    factor_body::<N>(p_minus, t_next_s, d, l)
}

#[inline(always)]
fn factor_body<const N: usize>(
    p_minus: &[f64],
    t_next_s: f64,
    d: &mut [f64],
    l: &mut [f64],
) -> Result<(), SmootherError> {
    for i in 0..N {
        let v = p_minus[i * N + i];
        if !(v > 0.0 && v.is_finite()) {
            return Err(SmootherError::NotPositiveDefinite {
                t_s: t_next_s,
                diag_index: i,
                value: v,
            });
        }
        d[i] = 1.0 / v.sqrt();
    }
    for j in 0..N {
        for i in j..N {
            l[j * N + i] = 0.5 * (p_minus[j * N + i] + p_minus[i * N + j]) * d[i] * d[j];
        }
    }
    for j in 0..N {
        let (done, rest) = l.split_at_mut(j * N);
        let col = &mut rest[j..N];
        // col −= L[j.., k] L[j, k] for k = 0..j, four (then two) columns per
        // sweep (each element still subtracts in k order: the same bits as
        // one by one; fewer loads and stores of `col`)
        let mut k = 0;
        while k + 3 < j {
            let c0 = &done[k * N + j..k * N + N];
            let c1 = &done[(k + 1) * N + j..(k + 1) * N + N];
            let c2 = &done[(k + 2) * N + j..(k + 2) * N + N];
            let c3 = &done[(k + 3) * N + j..(k + 3) * N + N];
            let (l0, l1, l2, l3) = (c0[0], c1[0], c2[0], c3[0]);
            for ((((x, y0), y1), y2), y3) in col.iter_mut().zip(c0).zip(c1).zip(c2).zip(c3) {
                *x = (((*x - y0 * l0) - y1 * l1) - y2 * l2) - y3 * l3;
            }
            k += 4;
        }
        while k + 1 < j {
            let c0 = &done[k * N + j..k * N + N];
            let c1 = &done[(k + 1) * N + j..(k + 1) * N + N];
            let (l0, l1) = (c0[0], c1[0]);
            for ((x, y0), y1) in col.iter_mut().zip(c0).zip(c1) {
                *x = (*x - y0 * l0) - y1 * l1;
            }
            k += 2;
        }
        if k < j {
            let ck = &done[k * N + j..k * N + N];
            let ljk = ck[0];
            for (x, y) in col.iter_mut().zip(ck) {
                *x -= y * ljk;
            }
        }
        let piv = col[0];
        if !(piv > 0.0 && piv.is_finite()) {
            return Err(SmootherError::NotPositiveDefinite {
                t_s: t_next_s,
                diag_index: N,
                value: f64::NAN,
            });
        }
        let sq = piv.sqrt();
        let r = 1.0 / sq;
        col[0] = sq;
        for x in col[1..].iter_mut() {
            *x *= r;
        }
    }
    Ok(())
}

/// An epoch as column-major slices (no copy of the published message).
#[derive(Debug, Clone, Copy)]
struct EpochRef<'a> {
    t_s: f64,
    x_minus: &'a [f64],
    x_plus: &'a [f64],
    dx_fed: &'a [f64],
    p_minus: &'a [f64],
    p_plus: &'a [f64],
    phi: &'a [f64],
}

impl<'a> EpochRef<'a> {
    fn of_input<const N: usize>(e: &'a EpochInput<N>) -> Self {
        Self {
            t_s: e.t_s,
            x_minus: e.x_minus.as_slice(),
            x_plus: e.x_plus.as_slice(),
            dx_fed: e.dx_fed.as_slice(),
            p_minus: e.p_minus.as_slice(),
            p_plus: e.p_plus.as_slice(),
            phi: e.phi.as_slice(),
        }
    }

    fn of_msg(m: &'a crate::msg::FilterEpoch) -> Self {
        Self {
            t_s: m.header.t_s,
            x_minus: &m.x_minus,
            x_plus: &m.x_plus,
            dx_fed: &m.dx_fed_back,
            p_minus: &m.p_minus,
            p_plus: &m.p_plus,
            phi: &m.phi,
        }
    }

    fn cov<const N: usize>(&self) -> StoredCov<N> {
        StoredCov {
            p_minus: SMatrix::from_column_slice(self.p_minus),
            p_plus: SMatrix::from_column_slice(self.p_plus),
        }
    }
}

/// True if no element is ±∞ or NaN: x·0 is ±0 for finite x and NaN
/// otherwise, so the sum of the x·0 is 0 exactly when all are finite.
/// Branch-free, in four independent sums so that it vectorizes (the
/// matrices are checked once per epoch).
#[inline(always)]
fn all_finite(s: &[f64]) -> bool {
    let mut acc = [0.0f64; 4];
    let mut chunks = s.chunks_exact(4);
    for c in &mut chunks {
        for l in 0..4 {
            acc[l] += c[l] * 0.0;
        }
    }
    for (l, v) in chunks.remainder().iter().enumerate() {
        acc[l] += v * 0.0;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) == 0.0
}

fn check_input(e: &EpochRef<'_>) -> Result<(), SmootherError> {
    crate::nav::simd::dispatch!(check_input_avx2, check_input_body, e)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn check_input_avx2(e: &EpochRef<'_>) -> Result<(), SmootherError> {
    check_input_body(e)
}

#[inline(always)]
fn check_input_body(e: &EpochRef<'_>) -> Result<(), SmootherError> {
    let finite = e.t_s.is_finite()
        && all_finite(e.x_minus)
        && all_finite(e.x_plus)
        && all_finite(e.dx_fed)
        && all_finite(e.p_plus)
        && all_finite(e.p_minus)
        && all_finite(e.phi);
    if finite {
        Ok(())
    } else {
        Err(SmootherError::NonFinite { t_s: e.t_s })
    }
}

/// Forward bookkeeping shared by both smoothers: factors the gain A_{k−1}
/// when epoch k arrives (into the previous stored epoch, which holds P⁺_{k−1}).
#[derive(Debug, Clone)]
struct GainTracker<const N: usize, const M: usize> {
    last_t_s: f64,
    count: u64,
    /// Scratch factor when the previous epoch is no longer held (the P⁻
    /// check still runs).
    spare_l: Box<SMatrix<f64, N, N>>,
    spare_d: SVector<f64, N>,
}

impl<const N: usize, const M: usize> GainTracker<N, M> {
    fn new() -> Self {
        Self {
            last_t_s: f64::NEG_INFINITY,
            count: 0,
            spare_l: Box::new(SMatrix::zeros()),
            spare_d: SVector::zeros(),
        }
    }

    /// Returns the stored epoch for `e`; if there was a previous epoch, its
    /// gain factors are completed in `prev` (the previous stored epoch, when
    /// still held; on error it keeps `has_gain == false`).
    fn push(
        &mut self,
        e: &EpochRef<'_>,
        prev: Option<&mut StoredEpoch<N, M>>,
    ) -> Result<StoredEpoch<N, M>, SmootherError> {
        let index = self.begin(e, prev)?;
        let mut stored = StoredEpoch::zeroed();
        init_stored(e, index, &mut stored);
        Ok(stored)
    }

    /// [`Self::push`] without building the stored epoch: checks `e`,
    /// completes the gain factors of `prev` and returns the index of `e`
    /// (its stored epoch is then made by [`init_stored`], in place).
    fn begin(
        &mut self,
        e: &EpochRef<'_>,
        prev: Option<&mut StoredEpoch<N, M>>,
    ) -> Result<u64, SmootherError> {
        check_input(e)?;
        if self.count > 0 && e.t_s <= self.last_t_s {
            return Err(SmootherError::TimeOrder {
                t_s: e.t_s,
                prev_t_s: self.last_t_s,
            });
        }
        if self.count > 0 {
            let rows = dense_rows::<N>(e.phi);
            if rows > M {
                return Err(SmootherError::PhiStructure {
                    t_s: e.t_s,
                    rows,
                    max_rows: M,
                });
            }
            match prev {
                Some(p) => {
                    factor_p_minus::<N>(
                        e.p_minus,
                        e.t_s,
                        p.d_next.as_mut_slice(),
                        p.chol_p_plus.as_mut_slice(),
                    )?;
                    let (rows, diag) = (&mut p.phi_next_rows, &mut p.phi_next_diag);
                    for j in 0..N {
                        for i in 0..M {
                            rows[(i, j)] = e.phi[j * N + i];
                        }
                        diag[j] = e.phi[j * N + j];
                    }
                    p.has_gain = true;
                }
                None => factor_p_minus::<N>(
                    e.p_minus,
                    e.t_s,
                    self.spare_d.as_mut_slice(),
                    self.spare_l.as_mut_slice(),
                )?,
            }
        }
        self.last_t_s = e.t_s;
        let index = self.count;
        self.count += 1;
        Ok(index)
    }
}

impl<const N: usize, const M: usize> StoredEpoch<N, M> {
    /// All zeros (no gain yet).
    fn zeroed() -> Self {
        Self {
            t_s: 0.0,
            x_minus: SVector::zeros(),
            x_plus: SVector::zeros(),
            dx_fed: SVector::zeros(),
            chol_p_plus: SMatrix::zeros(),
            p_plus_diag: SVector::zeros(),
            d_next: SVector::zeros(),
            phi_next_rows: SMatrix::zeros(),
            phi_next_diag: SVector::zeros(),
            has_gain: false,
            index: 0,
        }
    }
}

/// Fills the zeroed stored epoch `s` from `e` (index `index`): the states,
/// P⁺ (strict upper triangle symmetrized, diagonal apart); the gain factors
/// stay zero until the next epoch ([`GainTracker::begin`]).
fn init_stored<const N: usize, const M: usize>(
    e: &EpochRef<'_>,
    index: u64,
    s: &mut StoredEpoch<N, M>,
) {
    s.t_s = e.t_s;
    s.x_minus.copy_from_slice(e.x_minus);
    s.x_plus.copy_from_slice(e.x_plus);
    s.dx_fed.copy_from_slice(e.dx_fed);
    s.has_gain = false;
    s.index = index;
    let pp = e.p_plus;
    let c = s.chol_p_plus.as_mut_slice();
    for j in 0..N {
        for i in 0..j {
            c[j * N + i] = 0.5 * (pp[j * N + i] + pp[i * N + j]);
        }
        s.p_plus_diag[j] = pp[j * N + j];
    }
}

/// The smoothed errors y of a backward pass, newest first (no allocation
/// once reserved): `y[i]` (and `p_diag[i]`, the diagonal of Pˢ, when
/// covariances are smoothed) belongs to position `n − 1 − i`.
#[derive(Debug, Clone, Default)]
struct BackwardScratch<const N: usize> {
    y: Vec<SVector<f64, N>>,
    p_diag: Vec<SVector<f64, N>>,
}

impl<const N: usize> BackwardScratch<N> {
    fn with_capacity(n: usize, with_cov: bool) -> Self {
        Self {
            y: Vec::with_capacity(n),
            p_diag: Vec::with_capacity(if with_cov { n } else { 0 }),
        }
    }
}

/// The smoothed epoch of stored epoch `e` with smoothed error `y` (relative
/// to the pre-feedback nominal) and, when `p_diag` is given, diag(Pˢ).
#[inline]
fn smoothed_epoch<const N: usize, const M: usize>(
    e: &StoredEpoch<N, M>,
    y: &SVector<f64, N>,
    p_diag: Option<&SVector<f64, N>>,
    t_new_s: f64,
) -> SmoothedEpoch<N> {
    SmoothedEpoch {
        t_s: e.t_s,
        index: e.index,
        dx_smoothed: y - e.dx_fed,
        corr_plus: y - e.x_plus,
        corr_minus: y - e.x_minus,
        p_smoothed_diag: p_diag.copied().unwrap_or_else(SVector::zeros),
        has_cov: p_diag.is_some(),
        lag_s: t_new_s - e.t_s,
    }
}

/// Runs the backward recursion over `epochs` (time order, newest last),
/// starting from the newest (y = x⁺), calling `emit` for positions
/// `< n_emit` (oldest first) with their smoothed epoch. Covariances are
/// smoothed when `covs` is given (same indexing as `epochs`). `scratch`
/// receives the smoothed errors (21 numbers per epoch, 42 with covariances)
/// before the smoothed epochs are built and handed out in time order
/// (reserved by the caller: no allocation here when large enough).
fn backward_pass<const N: usize, const M: usize, E, C>(
    epochs: &E,
    covs: Option<&C>,
    n: usize,
    n_emit: usize,
    scratch: &mut BackwardScratch<N>,
    emit: &mut dyn FnMut(&SmoothedEpoch<N>),
) where
    E: std::ops::Index<usize, Output = StoredEpoch<N, M>> + ?Sized,
    C: std::ops::Index<usize, Output = StoredCov<N>> + ?Sized,
{
    if n == 0 || n_emit == 0 {
        return;
    }
    scratch.y.clear();
    scratch.p_diag.clear();
    let newest = &epochs[n - 1];
    let t_new = newest.t_s;
    let mut y = newest.x_plus;
    let mut ps = covs.map(|c| c[n - 1].p_plus).unwrap_or_else(SMatrix::zeros);
    let mut keep = |y: &SVector<f64, N>, ps: &SMatrix<f64, N, N>| {
        scratch.y.push(*y);
        if covs.is_some() {
            scratch.p_diag.push(ps.diagonal());
        }
    };
    if n - 1 < n_emit {
        keep(&y, &ps);
    }
    for k in (0..n - 1).rev() {
        let ek = &epochs[k];
        let enext = &epochs[k + 1];
        let y_k = backward_step(ek, enext, &y);
        if let Some(c) = covs {
            ps = backward_cov(&ek.gain_matrix(), &c[k], &c[k + 1], &ps);
        }
        y = y_k;
        if k < n_emit {
            keep(&y, &ps);
        }
    }
    // oldest first: position k is at scratch index n − 1 − k
    let n_kept = scratch.y.len();
    for (pos, i) in (0..n_kept).rev().enumerate() {
        let pd = covs.is_some().then(|| &scratch.p_diag[i]);
        emit(&smoothed_epoch(&epochs[pos], &scratch.y[i], pd, t_new));
    }
}

/// Faults in the reserved, not yet written part of a growing `Vec` a chunk
/// ahead of the writes (Linux `madvise(MADV_POPULATE_WRITE)`: one system
/// call per [`Prefault::CHUNK_BYTES`] instead of one page fault per 4 kB
/// page; first-touch faults were ~20 % of a full-run RTS). Only a hint: the
/// contents are unchanged (the range is spare capacity, never read before
/// it is written); on other systems or older kernels the call fails and the
/// pages fault in as before.
#[derive(Debug, Clone, Copy, Default)]
pub struct Prefault {
    /// Allocation the state belongs to (a reallocated Vec starts over).
    base: usize,
    /// Address up to which the capacity has been populated.
    done: usize,
    /// Calls that failed (the hint is then dropped for this Vec).
    pub failed: u64,
}

impl Prefault {
    /// Bytes populated per call.
    pub const CHUNK_BYTES: usize = 2 << 20;
    const PAGE: usize = 4096;

    /// Call before writing element `v.len()`: populates the next chunk of
    /// `v`'s spare capacity when the write would reach unpopulated memory.
    #[inline]
    pub fn ahead<T>(&mut self, v: &Vec<T>) {
        let sz = std::mem::size_of::<T>();
        self.ahead_raw(v.as_ptr() as usize, v.len() * sz, sz, v.capacity() * sz);
    }

    /// [`Self::ahead`] for an allocation at `base` of `cap_bytes`, of which
    /// `written_bytes` are in use and the next `next_bytes` are about to be
    /// written. The caller guarantees that `[base, base + cap_bytes)` is one
    /// allocation it owns whose unwritten part is not read before written.
    #[inline]
    fn ahead_raw(
        &mut self,
        base: usize,
        written_bytes: usize,
        next_bytes: usize,
        cap_bytes: usize,
    ) {
        if base != self.base {
            // new allocation: what is written so far is resident
            self.base = base;
            self.done = (base + written_bytes).div_ceil(Self::PAGE) * Self::PAGE;
        }
        let need = base + written_bytes + next_bytes;
        if need <= self.done || self.failed > 0 {
            return;
        }
        let cap_end = (base + cap_bytes) / Self::PAGE * Self::PAGE;
        let start = self.done;
        let end = (start + Self::CHUNK_BYTES).max(need.div_ceil(Self::PAGE) * Self::PAGE);
        let end = end.min(cap_end);
        if end <= start {
            return;
        }
        #[cfg(target_os = "linux")]
        {
            // SAFETY: [start, end) is page-aligned and lies inside the
            // allocation (its spare capacity, not yet written and not read
            // before it is); MADV_POPULATE_WRITE only faults the pages in
            // (zero-filled or as they are), it changes no contents.
            let r = unsafe {
                libc::madvise(
                    start as *mut libc::c_void,
                    end - start,
                    libc::MADV_POPULATE_WRITE,
                )
            };
            if r != 0 {
                self.failed += 1;
            }
        }
        #[cfg(not(target_os = "linux"))]
        {
            self.failed += 1;
        }
        self.done = end;
    }
}

/// Full-run RTS smoother: push every epoch, then [`RtsSmoother::finish`].
#[derive(Debug, Clone)]
pub struct RtsSmoother<const N: usize, const M: usize = N> {
    tracker: GainTracker<N, M>,
    epochs: Vec<StoredEpoch<N, M>>,
    covs: Option<Vec<StoredCov<N>>>,
    prefault: Prefault,
}

impl<const N: usize, const M: usize> RtsSmoother<N, M> {
    /// `with_cov`: also smooth the covariance (stores P⁺ and P⁻ per epoch).
    /// `expected_epochs` reserves storage up front.
    pub fn new(with_cov: bool, expected_epochs: usize) -> Self {
        Self {
            tracker: GainTracker::new(),
            epochs: Vec::with_capacity(expected_epochs),
            covs: with_cov.then(|| Vec::with_capacity(expected_epochs)),
            prefault: Prefault::default(),
        }
    }

    pub fn push(&mut self, e: &EpochInput<N>) -> Result<(), SmootherError> {
        self.push_ref(&EpochRef::of_input(e))
    }

    fn push_ref(&mut self, e: &EpochRef<'_>) -> Result<(), SmootherError> {
        let index = self.tracker.begin(e, self.epochs.last_mut())?;
        // built in place in the storage (no ~6 kB copy per epoch)
        self.prefault.ahead(&self.epochs);
        self.epochs.push(StoredEpoch::zeroed());
        let last = self.epochs.last_mut().expect("just pushed");
        init_stored(e, index, last);
        if let Some(c) = &mut self.covs {
            c.push(e.cov());
        }
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.epochs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.epochs.is_empty()
    }

    /// Backward pass over everything pushed; emits every epoch, oldest first.
    pub fn smooth(&self, emit: &mut dyn FnMut(&SmoothedEpoch<N>)) {
        let n = self.epochs.len();
        let mut scratch = BackwardScratch::with_capacity(n, self.covs.is_some());
        backward_pass(
            self.epochs.as_slice(),
            self.covs.as_deref(),
            n,
            n,
            &mut scratch,
            emit,
        );
    }

    /// Convenience: the smoothed epochs as a vector.
    pub fn finish(&self) -> Vec<SmoothedEpoch<N>> {
        let mut out = Vec::with_capacity(self.epochs.len());
        self.smooth(&mut |s| out.push(*s));
        out
    }
}

/// Counters of the fixed-lag smoother.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FixedLagStats {
    pub epochs_in: u64,
    pub epochs_out: u64,
    pub passes: u64,
    /// Times the ring buffer had to grow (epochs denser than reserved for).
    pub ring_grown: u64,
}

/// Fixed-lag RTS smoother with a ring buffer of the lag.
#[derive(Debug, Clone)]
pub struct FixedLagSmoother<const N: usize, const M: usize = N> {
    lag_s: f64,
    block_s: f64,
    tracker: GainTracker<N, M>,
    ring: VecDeque<StoredEpoch<N, M>>,
    covs: Option<VecDeque<StoredCov<N>>>,
    scratch: BackwardScratch<N>,
    last_pass_t_s: f64,
    stats: FixedLagStats,
}

impl<const N: usize, const M: usize> FixedLagSmoother<N, M> {
    /// `lag_s`: minimum age of an emitted state (10–60 s typical);
    /// `block_s`: data between backward passes; `epoch_rate_hz`: covariance
    /// epoch rate, used to reserve the ring (`(lag + block) · rate` + margin).
    pub fn new(lag_s: f64, block_s: f64, epoch_rate_hz: f64, with_cov: bool) -> Self {
        let cap = (((lag_s + block_s) * epoch_rate_hz).ceil() as usize).saturating_add(16);
        Self {
            lag_s,
            block_s,
            tracker: GainTracker::new(),
            ring: VecDeque::with_capacity(cap),
            covs: with_cov.then(|| VecDeque::with_capacity(cap)),
            scratch: BackwardScratch::with_capacity(cap, with_cov),
            last_pass_t_s: f64::NEG_INFINITY,
            stats: FixedLagStats::default(),
        }
    }

    pub fn lag_s(&self) -> f64 {
        self.lag_s
    }

    pub fn stats(&self) -> FixedLagStats {
        self.stats
    }

    /// Epochs held (not yet emitted).
    pub fn pending(&self) -> usize {
        self.ring.len()
    }

    /// Adds an epoch; when a block of data has accumulated, runs a backward
    /// pass and emits (oldest first) the epochs older than the lag.
    pub fn push(
        &mut self,
        e: &EpochInput<N>,
        emit: &mut dyn FnMut(&SmoothedEpoch<N>),
    ) -> Result<(), SmootherError> {
        self.push_ref(&EpochRef::of_input(e), emit)
    }

    fn push_ref(
        &mut self,
        e: &EpochRef<'_>,
        emit: &mut dyn FnMut(&SmoothedEpoch<N>),
    ) -> Result<(), SmootherError> {
        let stored = self.tracker.push(e, self.ring.back_mut())?;
        if self.ring.len() == self.ring.capacity() {
            self.stats.ring_grown += 1;
        }
        self.ring.push_back(stored);
        if let Some(c) = &mut self.covs {
            c.push_back(e.cov());
        }
        self.stats.epochs_in += 1;
        if self.last_pass_t_s == f64::NEG_INFINITY {
            self.last_pass_t_s = e.t_s;
        }
        if e.t_s - self.last_pass_t_s >= self.block_s {
            self.last_pass_t_s = e.t_s;
            let cutoff = e.t_s - self.lag_s;
            let n_emit = self.ring.iter().take_while(|s| s.t_s <= cutoff).count();
            self.pass(n_emit, emit);
        }
        Ok(())
    }

    /// End of data: one backward pass emitting everything held (these equal
    /// the full-run RTS).
    pub fn finish(&mut self, emit: &mut dyn FnMut(&SmoothedEpoch<N>)) {
        let n = self.ring.len();
        self.pass(n, emit);
    }

    fn pass(&mut self, n_emit: usize, emit: &mut dyn FnMut(&SmoothedEpoch<N>)) {
        if n_emit == 0 {
            return;
        }
        self.stats.passes += 1;
        let n = self.ring.len();
        let mut count = 0u64;
        backward_pass(
            &self.ring,
            self.covs.as_ref(),
            n,
            n_emit,
            &mut self.scratch,
            &mut |s| {
                count += 1;
                emit(s)
            },
        );
        self.stats.epochs_out += count;
        self.ring.drain(..n_emit);
        if let Some(c) = &mut self.covs {
            c.drain(..n_emit);
        }
    }
}

/// The 21-state epoch input of a published [`crate::msg::FilterEpoch`].
pub fn epoch_input_from_msg(m: &crate::msg::FilterEpoch) -> EpochInput<{ crate::msg::N_STATES }> {
    use crate::msg::N_STATES as NS;
    EpochInput {
        t_s: m.header.t_s,
        x_minus: SVector::<f64, NS>::from_column_slice(&m.x_minus),
        x_plus: SVector::<f64, NS>::from_column_slice(&m.x_plus),
        dx_fed: SVector::<f64, NS>::from_column_slice(&m.dx_fed_back),
        p_minus: SMatrix::<f64, NS, NS>::from_column_slice(&m.p_minus),
        p_plus: SMatrix::<f64, NS, NS>::from_column_slice(&m.p_plus),
        phi: SMatrix::<f64, NS, NS>::from_column_slice(&m.phi),
    }
}

// ---------------------------------------------------------------------------
// Navigation-level smoother: FilterEpoch + per-IMU NavState in, SmoothedState
// out. Shared by the smoother stage and `railnav process` (same code, same
// bytes).
// ---------------------------------------------------------------------------

use crate::msg::{nav_status, FilterEpoch, NavState, SmoothedState, N_STATES};

/// Leading rows of the navigation filter's Φ with off-diagonal entries (δr,
/// δv, φ; the sensor-error rows are diagonal): what the smoothers store of Φ.
pub const NAV_ROWS: usize = crate::nav::ekf::NAV;

/// 21-state vector and matrix.
pub type Vec21 = SVector<f64, N_STATES>;
pub type Mat21 = SMatrix<f64, N_STATES, N_STATES>;

/// Applies an error state to a navigation state (feedback: `nav ⊖ dx`); the
/// filter's `apply_error_state` on the PVA part.
pub type ApplyFn = fn(&NavState, &Vec21) -> NavState;

/// A navigation state as the per-IMU queue of a [`NavSmoother`] keeps it:
/// every field of the [`NavState`] except the std of position, velocity and
/// attitude, which the filter changes at covariance epochs only and the
/// queue keeps run-length coded beside the records ([`NavQueue`]): 200
/// instead of 272 bytes per IMU sample (the full-run smoother holds the
/// whole run: ~52 MB less to write and fault in per hour at 200 Hz).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct NavRecord {
    header: crate::msg::Header,
    lat_rad: f64,
    lon_rad: f64,
    h_m: f64,
    vel_ned_mps: [f64; 3],
    att_rpy_rad: [f64; 3],
    q_nb: [f64; 4],
    omega_ib_b_radps: [f64; 3],
    f_b_mps2: [f64; 3],
    dist_m: f64,
    status: u32,
    pad: u32,
}

/// The std fields of a [`NavState`]: position, velocity, attitude.
type NavStd = [[f64; 3]; 3];

/// FIFO of navigation states as [`NavRecord`]s plus the runs of equal
/// (bit for bit) std fields: [`NavQueue::front`] gives back exactly the
/// state pushed.
#[derive(Debug, Clone, Default)]
struct NavQueue {
    recs: VecDeque<NavRecord>,
    /// (position in the stream of the first state of the run, its std); the
    /// front run is the one of the front record.
    stds: VecDeque<(u64, NavStd)>,
    pushed: u64,
    popped: u64,
}

impl NavQueue {
    /// `recs` is the buffer of the records (kept as reserved); `runs` the
    /// expected number of std runs (one per covariance epoch).
    fn new(recs: VecDeque<NavRecord>, runs: usize) -> Self {
        Self {
            recs,
            stds: VecDeque::with_capacity(runs),
            pushed: 0,
            popped: 0,
        }
    }

    fn len(&self) -> usize {
        self.recs.len()
    }

    fn capacity(&self) -> usize {
        self.recs.capacity()
    }

    fn push(&mut self, n: &NavState) {
        let std = [n.pos_std_ned_m, n.vel_std_ned_mps, n.att_std_rad];
        let same = |a: &NavStd| {
            a.iter()
                .flatten()
                .zip(std.iter().flatten())
                .all(|(x, y)| x.to_bits() == y.to_bits())
        };
        if !self.stds.back().is_some_and(|(_, s)| same(s)) {
            self.stds.push_back((self.pushed, std));
        }
        self.recs.push_back(NavRecord {
            header: n.header,
            lat_rad: n.lat_rad,
            lon_rad: n.lon_rad,
            h_m: n.h_m,
            vel_ned_mps: n.vel_ned_mps,
            att_rpy_rad: n.att_rpy_rad,
            q_nb: n.q_nb,
            omega_ib_b_radps: n.omega_ib_b_radps,
            f_b_mps2: n.f_b_mps2,
            dist_m: n.dist_m,
            status: n.status,
            pad: n._pad,
        });
        self.pushed += 1;
    }

    /// Time of the oldest state.
    #[inline]
    fn front_t(&self) -> Option<f64> {
        self.recs.front().map(|r| r.header.t_s)
    }

    /// The oldest state, as pushed.
    #[inline]
    fn front(&self) -> Option<NavState> {
        let r = self.recs.front()?;
        let (_, std) = self.stds.front()?;
        Some(NavState {
            header: r.header,
            lat_rad: r.lat_rad,
            lon_rad: r.lon_rad,
            h_m: r.h_m,
            vel_ned_mps: r.vel_ned_mps,
            att_rpy_rad: r.att_rpy_rad,
            q_nb: r.q_nb,
            pos_std_ned_m: std[0],
            vel_std_ned_mps: std[1],
            att_std_rad: std[2],
            omega_ib_b_radps: r.omega_ib_b_radps,
            f_b_mps2: r.f_b_mps2,
            dist_m: r.dist_m,
            status: r.status,
            _pad: r.pad,
        })
    }

    fn pop_front(&mut self) {
        if self.recs.pop_front().is_some() {
            self.popped += 1;
            while self.stds.len() >= 2 && self.stds[1].0 <= self.popped {
                self.stds.pop_front();
            }
            if self.recs.is_empty() && self.popped == self.pushed {
                // nothing queued: the next push starts a run
                self.stds.clear();
            }
        }
    }
}

/// Which smoother a [`NavSmoother`] runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NavSmootherKind {
    /// Full-run RTS: everything is emitted at the end.
    Rts,
    /// Fixed-lag RTS with `lag_s`, a backward pass every `block_s`.
    FixedLag { lag_s: f64, block_s: f64 },
}

/// Per-epoch data kept beside the smoother to build the outputs.
#[derive(Debug, Clone, Copy, PartialEq)]
struct EpochAux {
    index: u64,
    /// Nominal biases after feedback (rad/s, m/s²).
    gyro_bias_radps: [f64; 3],
    acc_bias_mps2: [f64; 3],
}

/// Counters of a [`NavSmoother`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct NavSmootherStats {
    pub epochs_in: u64,
    pub navs_in: u64,
    /// Smoothed states emitted.
    pub out: u64,
    /// Navigation states before the first filter epoch (corrected with the
    /// first epoch's prediction correction).
    pub navs_before_first_epoch: u64,
    /// Navigation states after the last filter epoch (no smoothing
    /// information beyond it: corrected with the last epoch's correction).
    pub navs_after_last_epoch: u64,
    /// Navigation states emitted unsmoothed because no filter epoch came at all.
    pub navs_without_epochs: u64,
    /// Navigation states whose time was not after the previous one's
    /// (rejected, not emitted).
    pub navs_out_of_order: u64,
}

/// Where the smoothed states are produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NavOutput {
    /// One per navigation state (IMU epoch) received.
    PerNav,
    /// One per filter epoch (when no per-IMU navigation states are available).
    PerEpoch,
}

/// Smooths a run: filter epochs drive the RTS / fixed-lag smoother; with
/// [`NavOutput::PerNav`], each per-IMU navigation state is corrected by the
/// smoothing correction interpolated between its bracketing epochs
/// ([`SmoothedEpoch::correction_at`]). The result does not depend on how the
/// two input streams interleave (only on the data).
pub struct NavSmoother {
    kind: NavSmootherKind,
    output: NavOutput,
    apply: ApplyFn,
    rts: Option<RtsSmoother<N_STATES, NAV_ROWS>>,
    fl: Option<FixedLagSmoother<N_STATES, NAV_ROWS>>,
    /// Aux of the epochs not yet smoothed (index order).
    aux: VecDeque<EpochAux>,
    /// Nominal navigation state after feedback of the epochs not yet output
    /// (with their index; [`NavOutput::PerEpoch`] only: kept apart so that
    /// the per-nav aux stays 56 bytes per epoch instead of ~330).
    nominals: VecDeque<(u64, NavState)>,
    /// Smoothed epochs not yet passed by the navigation queue (with aux).
    smoothed: VecDeque<(SmoothedEpoch<N_STATES>, EpochAux)>,
    /// Navigation states waiting for their bracketing smoothed epochs.
    navs: NavQueue,
    /// Buffer of `navs` as reserved (address, capacity in states; made from
    /// a `Vec`, so known exactly) and its prefault state (full-run RTS: the
    /// queue holds the whole run, ~200 MB per hour at 200 Hz).
    navs_buf: (usize, usize),
    navs_prefault: Prefault,
    last_nav_t_s: f64,
    finished: bool,
    stats: NavSmootherStats,
    /// The filter's play-leak consider term, taken off P⁺ (`nhcplay`).
    play: Option<crate::nav::updates::nhc::PlayConsider>,
}

impl std::fmt::Debug for NavSmoother {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NavSmoother")
            .field("kind", &self.kind)
            .field("output", &self.output)
            .field("stats", &self.stats)
            .finish()
    }
}

/// Moves the freshly smoothed epoch `s` with its aux into `sm_q`.
fn take_smoothed(
    aux_q: &mut VecDeque<EpochAux>,
    sm_q: &mut VecDeque<(SmoothedEpoch<N_STATES>, EpochAux)>,
    s: &SmoothedEpoch<N_STATES>,
) {
    // aux entries are in index order and every epoch is smoothed once, in order
    while let Some(a) = aux_q.pop_front() {
        if a.index == s.index {
            sm_q.push_back((*s, a));
            break;
        }
    }
}

/// The nominal navigation state of a filter epoch, as a NavState.
pub fn nominal_nav_of_epoch(m: &FilterEpoch) -> NavState {
    let q = nalgebra::UnitQuaternion::new_normalize(nalgebra::Quaternion::new(
        m.q_nb[0], m.q_nb[1], m.q_nb[2], m.q_nb[3],
    ));
    let rpy = crate::nav::rotation::quat_to_euler(&q);
    let mut n = NavState {
        header: m.header,
        lat_rad: m.lat_rad,
        lon_rad: m.lon_rad,
        h_m: m.h_m,
        vel_ned_mps: m.vel_ned_mps,
        att_rpy_rad: [rpy[0], rpy[1], rpy[2]],
        q_nb: m.q_nb,
        dist_m: m.dist_m,
        status: m.status,
        ..Default::default()
    };
    for i in 0..3 {
        n.pos_std_ned_m[i] = m.p_plus[i * N_STATES + i].max(0.0).sqrt();
        n.vel_std_ned_mps[i] = m.p_plus[(3 + i) * N_STATES + 3 + i].max(0.0).sqrt();
        n.att_std_rad[i] = m.p_plus[(6 + i) * N_STATES + 6 + i].max(0.0).sqrt();
    }
    n
}

impl NavSmoother {
    /// `epoch_rate_hz` and `nav_rate_hz` reserve the buffers (the full-run
    /// smoother reserves `expected_duration_s` of data). `with_cov` also
    /// smooths the covariance (std of the outputs; otherwise they carry the
    /// filter's std).
    pub fn new(
        kind: NavSmootherKind,
        output: NavOutput,
        apply: ApplyFn,
        epoch_rate_hz: f64,
        nav_rate_hz: f64,
        expected_duration_s: f64,
        with_cov: bool,
    ) -> Self {
        let span_s = match kind {
            NavSmootherKind::Rts => expected_duration_s,
            NavSmootherKind::FixedLag { lag_s, block_s } => lag_s + block_s + 1.0,
        };
        let n_ep = ((span_s * epoch_rate_hz).ceil() as usize).saturating_add(16);
        let n_nav = match output {
            NavOutput::PerNav => ((span_s * nav_rate_hz).ceil() as usize).saturating_add(64),
            NavOutput::PerEpoch => 0,
        };
        // VecDeque::from(Vec) keeps the Vec's buffer (O(1), no reallocation)
        let navs_vec: Vec<NavRecord> = Vec::with_capacity(n_nav);
        let navs_buf = (navs_vec.as_ptr() as usize, navs_vec.capacity());
        let navs = NavQueue::new(VecDeque::from(navs_vec), if n_nav > 0 { n_ep } else { 0 });
        Self {
            kind,
            output,
            apply,
            rts: matches!(kind, NavSmootherKind::Rts).then(|| RtsSmoother::new(with_cov, n_ep)),
            fl: match kind {
                NavSmootherKind::FixedLag { lag_s, block_s } => Some(FixedLagSmoother::new(
                    lag_s,
                    block_s,
                    epoch_rate_hz,
                    with_cov,
                )),
                NavSmootherKind::Rts => None,
            },
            aux: VecDeque::with_capacity(n_ep),
            nominals: VecDeque::with_capacity(match output {
                NavOutput::PerEpoch => n_ep,
                NavOutput::PerNav => 0,
            }),
            // full-run RTS per navigation state: the backward pass hands the
            // epochs out while the queued states drain, so only the bracketing
            // ones are held (a small ring that stays in cache; reserving the
            // whole run made the ring sweep, and touch, ~80 MB per hour)
            smoothed: VecDeque::with_capacity(match (kind, output) {
                (NavSmootherKind::Rts, NavOutput::PerNav) => 64,
                (NavSmootherKind::Rts, NavOutput::PerEpoch) => n_ep,
                (NavSmootherKind::FixedLag { .. }, _) => n_ep,
            }),
            navs,
            navs_buf,
            navs_prefault: Prefault::default(),
            last_nav_t_s: f64::NEG_INFINITY,
            finished: false,
            stats: NavSmootherStats::default(),
            play: None,
        }
    }

    /// The filter's play-leak consider term (`nhcplay`,
    /// `nav::updates::nhc::PlayConsider::from_config` of the filter's
    /// config): taken off each epoch's P⁺ that carries it. Epochs with the
    /// term and no consider given here are an error.
    pub fn with_play_consider(
        mut self,
        pc: Option<crate::nav::updates::nhc::PlayConsider>,
    ) -> Self {
        self.set_play_consider(pc);
        self
    }

    /// [`Self::with_play_consider`] in place.
    pub fn set_play_consider(&mut self, pc: Option<crate::nav::updates::nhc::PlayConsider>) {
        self.play = pc;
    }

    pub fn kind(&self) -> NavSmootherKind {
        self.kind
    }

    pub fn stats(&self) -> NavSmootherStats {
        self.stats
    }

    /// Stats of the underlying fixed-lag smoother (None for full-run RTS).
    pub fn fixed_lag_stats(&self) -> Option<FixedLagStats> {
        self.fl.as_ref().map(|f| f.stats())
    }

    /// A filter epoch arrived.
    pub fn on_epoch(
        &mut self,
        m: &FilterEpoch,
        out: &mut dyn FnMut(&SmoothedState),
    ) -> Result<(), SmootherError> {
        // (initialised only on the consider path: the default path pays nothing)
        let p_model: [f64; N_STATES * N_STATES];
        let mut input = EpochRef::of_msg(m);
        if m.status & crate::msg::nav_status::PLAY_CONSIDER != 0 {
            // the gains need the model's P⁺: take the consider term off
            let Some(pc) = &self.play else {
                return Err(SmootherError::PlayConsiderUnknown { t_s: m.header.t_s });
            };
            let mut b = m.p_plus;
            crate::nav::updates::nhc::add_play_leak(&mut b, &pc.factor(m), -1.0);
            p_model = b;
            input.p_plus = &p_model;
        }
        let aux = EpochAux {
            index: self.stats.epochs_in,
            gyro_bias_radps: m.gyro_bias_radps,
            acc_bias_mps2: m.acc_bias_mps2,
        };
        let per_epoch = self.output == NavOutput::PerEpoch;
        if let Some(r) = &mut self.rts {
            r.push_ref(&input)?;
            self.aux.push_back(aux);
            if per_epoch {
                self.nominals
                    .push_back((aux.index, nominal_nav_of_epoch(m)));
            }
        } else if let Some(fl) = &mut self.fl {
            self.aux.push_back(aux);
            if per_epoch {
                self.nominals
                    .push_back((aux.index, nominal_nav_of_epoch(m)));
            }
            let (aux_q, sm_q) = (&mut self.aux, &mut self.smoothed);
            if let Err(e) = fl.push_ref(&input, &mut |s| take_smoothed(aux_q, sm_q, s)) {
                self.aux.pop_back();
                if per_epoch {
                    self.nominals.pop_back();
                }
                return Err(e);
            }
            self.drain(false, out);
        }
        self.stats.epochs_in += 1;
        Ok(())
    }

    /// A navigation state (one per IMU epoch) arrived. Ignored (counted as
    /// received) with [`NavOutput::PerEpoch`].
    pub fn on_nav(&mut self, n: &NavState, out: &mut dyn FnMut(&SmoothedState)) {
        self.stats.navs_in += 1;
        if self.output == NavOutput::PerEpoch {
            return;
        }
        if n.header.t_s <= self.last_nav_t_s {
            self.stats.navs_out_of_order += 1;
            return;
        }
        self.last_nav_t_s = n.header.t_s;
        if self.rts.is_some() && self.navs.capacity() == self.navs_buf.1 {
            // the full-run queue fills its buffer from the start (nothing is
            // popped before `finish`); any position is inside the buffer
            let sz = std::mem::size_of::<NavRecord>();
            self.navs_prefault.ahead_raw(
                self.navs_buf.0,
                self.navs.len() * sz,
                sz,
                self.navs_buf.1 * sz,
            );
        }
        self.navs.push(n);
        if self.fl.is_some() {
            self.drain(false, out);
        }
    }

    fn nav_drain(&mut self) -> NavDrain<'_> {
        NavDrain {
            navs: &mut self.navs,
            smoothed: &mut self.smoothed,
            stats: &mut self.stats,
            apply: self.apply,
        }
    }

    /// End of both inputs: smooth what is left and emit every state.
    pub fn finish(&mut self, out: &mut dyn FnMut(&SmoothedState)) {
        if self.finished {
            return;
        }
        self.finished = true;
        if let Some(r) = &self.rts {
            // per navigation state: emit while the backward pass hands out
            // the epochs (oldest first), so that only the epochs bracketing
            // the queued navigation states are held (the same outputs as
            // draining once at the end: each state depends on its bracket only)
            let per_nav = self.output == NavOutput::PerNav;
            let mut d = NavDrain {
                navs: &mut self.navs,
                smoothed: &mut self.smoothed,
                stats: &mut self.stats,
                apply: self.apply,
            };
            let aux_q = &mut self.aux;
            r.smooth(&mut |s| {
                take_smoothed(aux_q, d.smoothed, s);
                if per_nav {
                    Self::drain_navs(&mut d, false, out);
                }
            });
        } else if let Some(fl) = &mut self.fl {
            let (aux_q, sm_q) = (&mut self.aux, &mut self.smoothed);
            fl.finish(&mut |s| take_smoothed(aux_q, sm_q, s));
        }
        self.drain(true, out);
    }

    fn drain(&mut self, at_end: bool, out: &mut dyn FnMut(&SmoothedState)) {
        match self.output {
            NavOutput::PerEpoch => {
                while let Some((ep, aux)) = self.smoothed.pop_front() {
                    // nominals are in index order and every epoch is output
                    // once, in order (as the aux entries in take_smoothed)
                    let mut nominal = NavState::default();
                    while let Some((i, n)) = self.nominals.pop_front() {
                        if i == ep.index {
                            nominal = n;
                            break;
                        }
                    }
                    let mut s = SmoothedState {
                        nav: (self.apply)(&nominal, &ep.dx_smoothed),
                        lag_s: ep.lag_s,
                        gyro_bias_radps: aux.gyro_bias_radps,
                        acc_bias_mps2: aux.acc_bias_mps2,
                    };
                    for i in 0..3 {
                        s.gyro_bias_radps[i] += ep.dx_smoothed[9 + i];
                        s.acc_bias_mps2[i] += ep.dx_smoothed[12 + i];
                    }
                    Self::finalize(&mut self.stats, &mut s, &nominal, &ep);
                    out(&s);
                }
            }
            NavOutput::PerNav => Self::drain_navs(&mut self.nav_drain(), at_end, out),
        }
    }

    /// Header, status, distance and std of an output state.
    fn finalize(
        stats: &mut NavSmootherStats,
        s: &mut SmoothedState,
        src: &NavState,
        ep: &SmoothedEpoch<N_STATES>,
    ) {
        s.nav.header = src.header;
        s.nav.status = src.status | nav_status::SMOOTHED;
        s.nav.dist_m = src.dist_m;
        s.nav.omega_ib_b_radps = src.omega_ib_b_radps;
        s.nav.f_b_mps2 = src.f_b_mps2;
        if ep.has_cov {
            let p = &ep.p_smoothed_diag;
            for i in 0..3 {
                s.nav.pos_std_ned_m[i] = p[i].max(0.0).sqrt();
                s.nav.vel_std_ned_mps[i] = p[3 + i].max(0.0).sqrt();
                s.nav.att_std_rad[i] = p[6 + i].max(0.0).sqrt();
            }
        } else {
            s.nav.pos_std_ned_m = src.pos_std_ned_m;
            s.nav.vel_std_ned_mps = src.vel_std_ned_mps;
            s.nav.att_std_rad = src.att_std_rad;
        }
        stats.out += 1;
    }

    /// Emits the queued navigation states whose bracketing smoothed epochs
    /// are known (all of them when `at_end`).
    fn drain_navs(d: &mut NavDrain<'_>, at_end: bool, out: &mut dyn FnMut(&SmoothedState)) {
        // the bracketing epoch is borrowed, not copied; the queued state is
        // rebuilt from its record when its output is made and popped once
        // its output is out
        while let Some(t) = d.navs.front_t() {
            // epoch k is no longer needed once epoch k+1 is at or before t
            while d.smoothed.len() >= 2 && d.smoothed[1].0.t_s <= t {
                d.smoothed.pop_front();
            }
            // borrowed, not copied (~1 kB per IMU sample)
            let Some((ep, aux)) = d.smoothed.front() else {
                if !at_end {
                    return;
                }
                // no filter epoch at all: emitted as filtered, counted
                d.stats.navs_without_epochs += 1;
                let mut s = SmoothedState {
                    nav: d.navs.front().expect("queued"),
                    ..Default::default()
                };
                s.nav.status |= nav_status::SMOOTHED;
                d.stats.out += 1;
                out(&s);
                d.navs.pop_front();
                continue;
            };
            let (corr, lag_s) = if t < ep.t_s {
                d.stats.navs_before_first_epoch += 1;
                (ep.corr_minus, ep.t_s + ep.lag_s - t)
            } else if let Some((next, _)) = d.smoothed.get(1) {
                (ep.correction_at(Some(next), t), next.t_s + next.lag_s - t)
            } else if at_end {
                if t > ep.t_s {
                    d.stats.navs_after_last_epoch += 1;
                }
                (ep.corr_plus, ep.t_s + ep.lag_s - t)
            } else {
                return; // wait for epoch k+1
            };
            // smoothed sensor errors: nominal + filtered error + correction
            let mut bg = aux.gyro_bias_radps;
            let mut ba = aux.acc_bias_mps2;
            for i in 0..3 {
                bg[i] += ep.dx_smoothed[9 + i] - ep.corr_plus[9 + i] + corr[9 + i];
                ba[i] += ep.dx_smoothed[12 + i] - ep.corr_plus[12 + i] + corr[12 + i];
            }
            let nav = &d.navs.front().expect("queued");
            let mut s = SmoothedState {
                nav: (d.apply)(nav, &corr),
                lag_s: lag_s.max(0.0),
                gyro_bias_radps: bg,
                acc_bias_mps2: ba,
            };
            Self::finalize(d.stats, &mut s, nav, ep);
            out(&s);
            d.navs.pop_front();
        }
    }
}

/// The output queues of a [`NavSmoother`], borrowed apart from its smoothers
/// (so that the full-run backward pass can drain while it emits).
struct NavDrain<'a> {
    navs: &'a mut NavQueue,
    smoothed: &'a mut VecDeque<(SmoothedEpoch<N_STATES>, EpochAux)>,
    stats: &'a mut NavSmootherStats,
    apply: ApplyFn,
}

/// [`ApplyFn`] of the navigation filter: `apply_error_state` of
/// [`crate::nav::state`] on the PVA of `n` (other fields kept).
pub fn apply_to_nav(n: &NavState, dx: &Vec21) -> NavState {
    use crate::nav::state::{apply_error_state_pva, pva_from_nav_msg};
    // the PVA part of apply_error_state and the fields of to_nav_msg, without
    // building the intermediate Nominal and NavState (same operations)
    let c = apply_error_state_pva(&pva_from_nav_msg(n), dx);
    let rpy = crate::nav::rotation::quat_to_euler(&c.q_bn);
    let q = c.q_bn.into_inner();
    let mut o = *n;
    o.lat_rad = c.blh[0];
    o.lon_rad = c.blh[1];
    o.h_m = c.blh[2];
    o.vel_ned_mps = [c.vel_n[0], c.vel_n[1], c.vel_n[2]];
    o.att_rpy_rad = [rpy[0], rpy[1], rpy[2]];
    o.q_nb = [q.w, q.i, q.j, q.k];
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    type M21 = SMatrix<f64, 21, 21>;
    type V21 = SVector<f64, 21>;

    /// Deterministic SPD matrix with scales spanning ~10 orders of magnitude.
    fn spd(seed: f64) -> M21 {
        let a = M21::from_fn(|i, j| ((i * 7 + j * 3) as f64 * 0.37 + seed).sin());
        let s = V21::from_fn(|i, _| 10f64.powf(-(i as f64) / 2.0));
        let c = a * a.transpose() + M21::identity() * 0.5;
        M21::from_fn(|i, j| c[(i, j)] * s[i] * s[j])
    }

    /// Φ with the navigation filter's structure (rows 9.. diagonal) or dense.
    fn phi(structured: bool) -> M21 {
        M21::from_fn(|i, j| {
            let d = if i == j { 1.0 } else { 0.0 };
            if structured && i >= 9 {
                d * 0.999
            } else {
                d + 0.01 * ((i * 5 + j * 11) as f64).cos()
            }
        })
    }

    fn input(t: f64, p_minus: M21, p_plus: M21, phi: M21, seed: f64) -> EpochInput<21> {
        EpochInput {
            t_s: t,
            x_minus: V21::from_fn(|i, _| (i as f64 + seed).sin() * 1e-3),
            x_plus: V21::from_fn(|i, _| (i as f64 + seed).cos() * 1e-3),
            dx_fed: V21::zeros(),
            p_minus,
            p_plus,
            phi,
        }
    }

    /// The prefault hint populates the spare capacity a chunk ahead without
    /// touching the contents, stays inside the allocation, and starts over
    /// after a reallocation.
    #[test]
    fn prefault_runs_ahead_inside_the_capacity() {
        let n = 3 * Prefault::CHUNK_BYTES / std::mem::size_of::<[f64; 64]>();
        let mut v: Vec<[f64; 64]> = Vec::with_capacity(n);
        let mut pf = Prefault::default();
        let sz = std::mem::size_of::<[f64; 64]>();
        for i in 0..n {
            pf.ahead(&v);
            let base = v.as_ptr() as usize;
            let cap_end = base + v.capacity() * sz;
            assert!(pf.done <= cap_end, "{i}: populated past the allocation");
            if cfg!(target_os = "linux") {
                assert_eq!(pf.failed, 0);
                // the element about to be written is populated (up to the last page)
                assert!(pf.done >= (base + (i + 1) * sz).min(cap_end / 4096 * 4096));
            }
            v.push([i as f64; 64]);
        }
        assert!(v
            .iter()
            .enumerate()
            .all(|(i, x)| x.iter().all(|y| *y == i as f64)));
        // growth beyond the reservation: a new allocation, tracked from its end of data
        pf.ahead(&v);
        v.push([-1.0; 64]);
        pf.ahead(&v);
        assert_eq!(pf.base, v.as_ptr() as usize);
        assert!(pf.done <= v.as_ptr() as usize + v.capacity() * sz);
        assert_eq!(v[n], [-1.0; 64]);
        assert_eq!(v[n - 1], [(n - 1) as f64; 64]);
    }

    /// The AVX2 builds of the factor of P⁻, the backward gain and the input
    /// check give the baseline build's bits (same operations, wider vectors,
    /// no FMA). (Skipped where the CPU has no AVX2.)
    #[test]
    fn avx2_kernels_are_bit_identical_to_the_baseline_build() {
        #[cfg(target_arch = "x86_64")]
        {
            if !std::arch::is_x86_feature_detected!("avx2") {
                eprintln!("no AVX2 on this CPU: nothing to compare");
                return;
            }
            for seed in [0.1, 0.9, 2.3] {
                let pm = spd(seed);
                let (mut d0, mut d1) = ([0.0; 21], [0.0; 21]);
                let (mut l0, mut l1) = ([0.0; 441], [0.0; 441]);
                factor_body::<21>(pm.as_slice(), 1.0, &mut d0, &mut l0).unwrap();
                // SAFETY: AVX2 checked above
                unsafe { factor_avx2::<21>(pm.as_slice(), 1.0, &mut d1, &mut l1) }.unwrap();
                assert_eq!(d0.map(f64::to_bits), d1.map(f64::to_bits));
                assert_eq!(l0.map(f64::to_bits), l1.map(f64::to_bits));
                let mut r = RtsSmoother::<21, 9>::new(false, 2);
                r.push(&input(
                    0.0,
                    spd(seed + 1.0),
                    spd(seed + 2.0),
                    M21::identity(),
                    0.0,
                ))
                .unwrap();
                r.push(&input(1.0, pm, spd(seed + 3.0), phi(true), 1.0))
                    .unwrap();
                let v = V21::from_fn(|i, _| ((i * 5) as f64 + seed).sin() * 1e-3);
                let e = &r.epochs[0];
                let g0 = gain_mul_body(e, &v);
                // SAFETY: AVX2 checked above
                let g1 = unsafe { gain_mul_avx2(e, &v) };
                assert_eq!(g0.map(f64::to_bits), g1.map(f64::to_bits));
                let m = input(2.0, pm, pm, phi(true), seed);
                let mut bad = m;
                bad.p_plus[(3, 17)] = f64::NAN;
                for inp in [&m, &bad] {
                    let er = EpochRef::of_input(inp);
                    // SAFETY: AVX2 checked above
                    assert_eq!(check_input_body(&er), unsafe { check_input_avx2(&er) });
                }
                assert!(check_input_body(&EpochRef::of_input(&bad)).is_err());
            }
        }
    }

    /// The navigation queue gives back every state exactly as pushed (all
    /// fields, bit for bit, std runs of any length incl. NaN and −0, pops
    /// interleaved with pushes as the fixed-lag drain does, emptied and
    /// refilled) and keeps one std run per change.
    #[test]
    fn nav_queue_returns_the_pushed_states() {
        let state = |k: u64| {
            let f = k as f64;
            let run = (k / 7 + k / 19) as f64; // runs of uneven length
            let mut std = [
                [run * 1e-3, 2e-3, 3e-3],
                [4e-4, run, 6e-4],
                [7e-6, 8e-6, 9e-6],
            ];
            if k % 23 == 5 {
                std[1][2] = f64::NAN;
            }
            if k / 7 == 3 {
                std[0][0] = -0.0;
            }
            NavState {
                header: crate::msg::Header {
                    seq: k,
                    t_s: 10.0 + f * 0.005,
                    flags: k as u32 & 3,
                    layout: 7,
                    kind: 5,
                    sync: [k as u32, 2 * k as u32],
                },
                lat_rad: 0.5 + f * 1e-9,
                lon_rad: -1.9 - f * 1e-9,
                h_m: 30.0 + f,
                vel_ned_mps: [f, -f, 0.5 * f],
                att_rpy_rad: [0.1, 0.2, f],
                q_nb: [1.0, f * 1e-3, 2.0, 3.0],
                pos_std_ned_m: std[0],
                vel_std_ned_mps: std[1],
                att_std_rad: std[2],
                omega_ib_b_radps: [f * 1e-4, 1.0, 2.0],
                f_b_mps2: [3.0, 4.0, -9.8 + f],
                dist_m: 3.0 * f,
                status: 0x11 + k as u32,
                _pad: k as u32 ^ 0xdead,
            }
        };
        // bit for bit: NavState has no NaN-free equality (NaN std)
        let bits = |n: &NavState| {
            let mut v = vec![n.header.seq, n.header.t_s.to_bits(), n.header.flags as u64];
            v.extend([n.header.layout as u64, n.header.kind as u64]);
            v.extend(n.header.sync.map(u64::from));
            let fs = [n.lat_rad, n.lon_rad, n.h_m, n.dist_m];
            v.extend(fs.iter().map(|x| x.to_bits()));
            for a in [
                n.vel_ned_mps,
                n.att_rpy_rad,
                n.pos_std_ned_m,
                n.vel_std_ned_mps,
                n.att_std_rad,
                n.omega_ib_b_radps,
                n.f_b_mps2,
            ] {
                v.extend(a.map(f64::to_bits));
            }
            v.extend(n.q_nb.map(f64::to_bits));
            v.extend([n.status as u64, n._pad as u64]);
            v
        };
        let mut q = NavQueue::new(VecDeque::with_capacity(8), 2);
        let (mut next_in, mut next_out) = (0u64, 0u64);
        for round in 0..200u64 {
            // push 0..4 states, pop 0..3 (the queue empties now and then)
            for _ in 0..(round % 5) {
                q.push(&state(next_in));
                next_in += 1;
            }
            for _ in 0..(round % 4) {
                let Some(n) = q.front() else { break };
                assert_eq!(q.front_t(), Some(n.header.t_s));
                assert_eq!(bits(&n), bits(&state(next_out)), "state {next_out}");
                q.pop_front();
                next_out += 1;
            }
            assert_eq!(q.len() as u64, next_in - next_out);
        }
        while let Some(n) = q.front() {
            assert_eq!(bits(&n), bits(&state(next_out)));
            q.pop_front();
            next_out += 1;
        }
        assert_eq!(next_out, next_in);
        assert!(next_in > 300);
        // the runs: one per change of the std, not one per state
        let mut q = NavQueue::new(VecDeque::new(), 0);
        for k in 0..70 {
            q.push(&state(k));
        }
        assert!(q.stds.len() <= 70 / 7 + 70 / 19 + 6, "{}", q.stds.len());
    }

    /// The factored gain (Cholesky of the equilibrated P⁻, P⁺, Φ) equals
    /// P⁺Φᵀ(P⁻)⁻¹ by an explicit inverse, and `smoother_gain` (structured
    /// and dense Φ) agrees with both.
    #[test]
    fn factored_gain_equals_explicit_inverse() {
        for structured in [true, false] {
            let (p0, p1, pm1) = (spd(0.1), spd(0.7), spd(1.3));
            let f = phi(structured);
            let mut r = RtsSmoother::<21>::new(false, 2);
            r.push(&input(0.0, p0, p1, M21::identity(), 0.0)).unwrap();
            r.push(&input(1.0, pm1, spd(2.0), f, 1.0)).unwrap();
            let e = &r.epochs[0];
            assert!(e.has_gain && !r.epochs[1].has_gain);
            let a_ref = p1 * f.transpose() * pm1.try_inverse().unwrap();
            let a = e.gain_matrix();
            let a2 = smoother_gain(&p1, &f, &pm1, 1.0).unwrap();
            let v = V21::from_fn(|i, _| ((i * 3) as f64).sin() * 10f64.powf(-(i as f64) / 2.0));
            let y_ref = a_ref * v;
            let y = e.gain_mul(&v);
            for i in 0..21 {
                let sc = y_ref.amax();
                assert!((y[i] - y_ref[i]).abs() < 1e-8 * sc, "{structured} {i}");
                for j in 0..21 {
                    let s = a_ref[(i, j)].abs().max(1e-30) + 1e-8 * a_ref.row(i).amax();
                    assert!((a[(i, j)] - a_ref[(i, j)]).abs() < 1e-7 * s, "{i} {j}");
                    assert!((a2[(i, j)] - a_ref[(i, j)]).abs() < 1e-7 * s, "{i} {j}");
                }
            }
        }
        assert!(all_finite(&[
            0.0,
            -1.0,
            f64::MAX,
            f64::MIN_POSITIVE,
            1e-310
        ]));
        for bad in [f64::INFINITY, f64::NEG_INFINITY, f64::NAN] {
            assert!(!all_finite(&[1.0, bad, 2.0]));
        }
        assert_eq!(dense_rows::<21>(phi(true).as_slice()), 9);
        // storage for 9 dense rows: a Φ with more is an error naming the epoch
        let mut r9 = RtsSmoother::<21, 9>::new(false, 3);
        r9.push(&input(0.0, spd(0.1), spd(0.7), M21::identity(), 0.0))
            .unwrap();
        r9.push(&input(1.0, spd(1.3), spd(2.0), phi(true), 1.0))
            .unwrap();
        let e = r9
            .push(&input(2.0, spd(1.3), spd(2.0), phi(false), 2.0))
            .unwrap_err();
        assert_eq!(
            e,
            SmootherError::PhiStructure {
                t_s: 2.0,
                rows: 21,
                max_rows: 9
            }
        );
        // the compact gain equals the full-storage one bit for bit
        let mut r21 = RtsSmoother::<21>::new(false, 3);
        r21.push(&input(0.0, spd(0.1), spd(0.7), M21::identity(), 0.0))
            .unwrap();
        r21.push(&input(1.0, spd(1.3), spd(2.0), phi(true), 1.0))
            .unwrap();
        let v = V21::from_fn(|i, _| ((i * 5) as f64).cos());
        assert_eq!(r9.epochs[0].gain_mul(&v), r21.epochs[0].gain_mul(&v));
        assert_eq!(dense_rows::<21>(phi(false).as_slice()), 21);
    }
}
