//! 21-state error-state EKF, the paper's eq. 17 (phi-angle model), KF-GINS
//! layout, with first-order Gauss–Markov sensor errors.
//!
//! # Error-state sign convention
//!
//! Defined once in [`crate::nav::state`] (module doc); in short, every block is
//! estimate-minus-truth ("what the estimate gets wrong"):
//! `δr = D_R(p̂ − p)` (NED, m), `δv = v̂ − v`, `Ĉ_bⁿ = (I − φ×)C_bⁿ`, and the
//! sensor blocks are the residual error of the compensated IMU output
//! (`ω̂ − ω = δb_g + diag(ω)δs_g`, i.e. `δb = b − b̂`). Feedback is
//! [`apply_error_state`] (re-exported here), which removes `dx` from the
//! nominal; after it the filter's `x` is reduced by the same `dx`.
//!
//! # Dynamics (eq. 17), written element by element in [`f_slow`] and [`accumulate`]
//!
//! `δṙ = F_rr δr + δv`, `δv̇ = F_vr δr + F_vv δv + (C_bⁿ f)×φ + C_bⁿ(δb_a + diag(f)δs_a)`,
//! `φ̇ = F_φr δr + F_φv δv − (ω_inⁿ×)φ − C_bⁿ(δb_g + diag(ω)δs_g)`,
//! `ḃ = −b/T + w`, `ṡ = −s/T + w`.
//!
//! # Discretisation over a covariance interval of n IMU samples
//!
//! `A = Σ F_i Δt_i` where the blocks that move at the IMU rate (those with
//! C_bⁿ, f, ω) are summed exactly per sample and the slowly varying
//! position/velocity blocks are evaluated at the interval start;
//! `Φ = I + A + A²/2` (second order). Process noise
//! `Q_s = Σ G_i Q_c G_iᵀ Δt_i`, `Q_d = (Φ Q_s Φᵀ + Q_s)/2` (trapezoid).
//! With n = 1 this is KF-GINS's scheme plus the second-order term.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use crate::nav::config::FilterConfig;
use crate::nav::earth;
use crate::nav::mech::ImuInc;
use crate::nav::rotation::skew;
use crate::nav::simd;
pub use crate::nav::state::apply_error_state;
use crate::nav::state::{ErrMat, ErrState, Pva, BA_ID, BG_ID, N, PHI_ID, P_ID, SA_ID, SG_ID, V_ID};

#[inline]
fn set3(m: &mut ErrMat, r: usize, c: usize, b: &Matrix3<f64>) {
    for i in 0..3 {
        for j in 0..3 {
            m[(r + i, c + j)] = b[(i, j)];
        }
    }
}

#[inline]
fn add3(m: &mut ErrMat, r: usize, c: usize, b: &Matrix3<f64>) {
    for i in 0..3 {
        for j in 0..3 {
            m[(r + i, c + j)] += b[(i, j)];
        }
    }
}

/// The slowly varying part of F (position/velocity-dependent blocks and
/// −(ω_inⁿ×) for φ), per second, at the state `pva` (KF-GINS `gi_engine`
/// `insPropagation`, element by element).
pub fn f_slow(pva: &Pva) -> ErrMat {
    let mut f = ErrMat::zeros();
    f_slow_into(pva, &mut f);
    f
}

/// [`f_slow`] written into `f` (every element: zeros where F_slow has none;
/// no 3.5 kB return copy per covariance epoch).
pub fn f_slow_into(pva: &Pva, f: &mut ErrMat) {
    f.as_mut_slice().fill(0.0);
    let lat = pva.blh[0];
    let h = pva.blh[2];
    let v = &pva.vel_n;
    let (rm, rn) = earth::radii_m(lat);
    let rmh = rm + h;
    let rnh = rn + h;
    let (slat, clat) = lat.sin_cos();
    let tlat = slat / clat;
    let w = earth::WGS84_WIE_RADPS;
    let g = earth::gravity_mps2(lat, h);

    // δr rows
    let mut t = Matrix3::zeros();
    t[(0, 0)] = -v[2] / rmh;
    t[(0, 2)] = v[0] / rmh;
    t[(1, 0)] = v[1] * tlat / rnh;
    t[(1, 1)] = -(v[2] + v[0] * tlat) / rnh;
    t[(1, 2)] = v[1] / rnh;
    set3(f, P_ID, P_ID, &t);
    set3(f, P_ID, V_ID, &Matrix3::identity());

    // δv rows
    let mut t = Matrix3::zeros();
    t[(0, 0)] = -2.0 * v[1] * w * clat / rmh - v[1] * v[1] / (rmh * rnh * clat * clat);
    t[(0, 2)] = v[0] * v[2] / (rmh * rmh) - v[1] * v[1] * tlat / (rnh * rnh);
    t[(1, 0)] =
        2.0 * w * (v[0] * clat - v[2] * slat) / rmh + v[0] * v[1] / (rmh * rnh * clat * clat);
    t[(1, 2)] = (v[1] * v[2] + v[0] * v[1] * tlat) / (rnh * rnh);
    t[(2, 0)] = 2.0 * w * v[1] * slat / rmh;
    t[(2, 2)] =
        -v[1] * v[1] / (rnh * rnh) - v[0] * v[0] / (rmh * rmh) + 2.0 * g / ((rm * rn).sqrt() + h);
    set3(f, V_ID, P_ID, &t);
    let mut t = Matrix3::zeros();
    t[(0, 0)] = v[2] / rmh;
    t[(0, 1)] = -2.0 * (w * slat + v[1] * tlat / rnh);
    t[(0, 2)] = v[0] / rmh;
    t[(1, 0)] = 2.0 * w * slat + v[1] * tlat / rnh;
    t[(1, 1)] = (v[2] + v[0] * tlat) / rnh;
    t[(1, 2)] = 2.0 * w * clat + v[1] / rnh;
    t[(2, 0)] = -2.0 * v[0] / rmh;
    t[(2, 1)] = -2.0 * (w * clat + v[1] / rnh);
    set3(f, V_ID, V_ID, &t);

    // φ rows
    let mut t = Matrix3::zeros();
    t[(0, 0)] = -w * slat / rmh;
    t[(0, 2)] = v[1] / (rnh * rnh);
    t[(1, 2)] = -v[0] / (rmh * rmh);
    t[(2, 0)] = -w * clat / rmh - v[1] / (rmh * rnh * clat * clat);
    t[(2, 2)] = -v[1] * tlat / (rnh * rnh);
    set3(f, PHI_ID, P_ID, &t);
    let mut t = Matrix3::zeros();
    t[(0, 1)] = 1.0 / rnh;
    t[(1, 0)] = -1.0 / rmh;
    t[(2, 1)] = -tlat / rnh;
    set3(f, PHI_ID, V_ID, &t);
    let win = earth::wie_n(lat) + earth::wen_n(lat, h, v, rm, rn);
    set3(f, PHI_ID, PHI_ID, &(-skew(&win)));
}

/// Per-interval accumulator of the IMU-rate terms of F·Δt and of G Q_c Gᵀ Δt.
/// Fixed size, no allocation.
#[derive(Debug, Clone, Copy)]
pub struct PropAccum {
    /// State at the interval start (for [`f_slow`]).
    pub start: Pva,
    /// Interval length, s.
    pub dt_s: f64,
    /// Number of samples accumulated.
    pub n: u32,
    /// Σ C_bⁿ Δt.
    pub c_dt: Matrix3<f64>,
    /// Σ C_bⁿ Δv (= Σ C_bⁿ f Δt).
    pub c_dv: Vector3<f64>,
    /// Σ C_bⁿ diag(Δv).
    pub c_diag_dv: Matrix3<f64>,
    /// Σ C_bⁿ diag(Δθ).
    pub c_diag_dth: Matrix3<f64>,
    /// Σ C_bⁿ diag(vrw²) C_bⁿᵀ Δt.
    pub q_v: Matrix3<f64>,
    /// Σ C_bⁿ diag(arw²) C_bⁿᵀ Δt.
    pub q_phi: Matrix3<f64>,
}

impl PropAccum {
    pub fn new(start: Pva) -> Self {
        Self {
            start,
            dt_s: 0.0,
            n: 0,
            c_dt: Matrix3::zeros(),
            c_dv: Vector3::zeros(),
            c_diag_dv: Matrix3::zeros(),
            c_diag_dth: Matrix3::zeros(),
            q_v: Matrix3::zeros(),
            q_phi: Matrix3::zeros(),
        }
    }
}

/// Add one IMU sample (compensated increments `imu` over which the attitude
/// moved from `c_bn_prev` to `c_bn_cur`; the mid-interval C_bⁿ is used).
#[inline]
pub fn accumulate(
    acc: &mut PropAccum,
    cfg: &FilterConfig,
    c_bn_prev: &Matrix3<f64>,
    c_bn_cur: &Matrix3<f64>,
    imu: &ImuInc,
) {
    let c = (c_bn_prev + c_bn_cur) * 0.5;
    let dt = imu.dt_s;
    acc.dt_s += dt;
    acc.n += 1;
    acc.c_dt += c * dt;
    acc.c_dv += c * imu.dvel;
    for j in 0..3 {
        for i in 0..3 {
            acc.c_diag_dv[(i, j)] += c[(i, j)] * imu.dvel[j];
            acc.c_diag_dth[(i, j)] += c[(i, j)] * imu.dtheta[j];
        }
    }
    // C diag(q) Cᵀ Δt (= q Δt I for isotropic noise)
    let iso_v = cfg.vrw_mps_sqrt_s[0] == cfg.vrw_mps_sqrt_s[1]
        && cfg.vrw_mps_sqrt_s[0] == cfg.vrw_mps_sqrt_s[2];
    let iso_p = cfg.arw_rad_sqrt_s[0] == cfg.arw_rad_sqrt_s[1]
        && cfg.arw_rad_sqrt_s[0] == cfg.arw_rad_sqrt_s[2];
    if iso_v && iso_p {
        let qv = cfg.vrw_mps_sqrt_s[0] * cfg.vrw_mps_sqrt_s[0] * dt;
        let qp = cfg.arw_rad_sqrt_s[0] * cfg.arw_rad_sqrt_s[0] * dt;
        for i in 0..3 {
            acc.q_v[(i, i)] += qv;
            acc.q_phi[(i, i)] += qp;
        }
        return;
    }
    for i in 0..3 {
        for j in 0..3 {
            let mut sv = 0.0;
            let mut sp = 0.0;
            for k in 0..3 {
                sv += c[(i, k)] * cfg.vrw_mps_sqrt_s[k] * cfg.vrw_mps_sqrt_s[k] * c[(j, k)];
                sp += c[(i, k)] * cfg.arw_rad_sqrt_s[k] * cfg.arw_rad_sqrt_s[k] * c[(j, k)];
            }
            acc.q_v[(i, j)] += sv * dt;
            acc.q_phi[(i, j)] += sp * dt;
        }
    }
}

/// A = Σ F Δt for the accumulated interval.
pub fn f_dt(acc: &PropAccum, cfg: &FilterConfig) -> ErrMat {
    f_dt_with_fslow(acc, cfg, &f_slow(&acc.start))
}

/// A = Σ F Δt with a precomputed `f_slow(&acc.start)`.
pub fn f_dt_with_fslow(acc: &PropAccum, cfg: &FilterConfig, fslow: &ErrMat) -> ErrMat {
    let t = acc.dt_s;
    let mut a = fslow * t;
    add3(&mut a, V_ID, PHI_ID, &skew(&acc.c_dv));
    add3(&mut a, V_ID, BA_ID, &acc.c_dt);
    add3(&mut a, V_ID, SA_ID, &acc.c_diag_dv);
    add3(&mut a, PHI_ID, BG_ID, &(-acc.c_dt));
    add3(&mut a, PHI_ID, SG_ID, &(-acc.c_diag_dth));
    for i in 0..3 {
        a[(BG_ID + i, BG_ID + i)] = -t / cfg.gyro_bias_corr_time_s;
        a[(BA_ID + i, BA_ID + i)] = -t / cfg.acc_bias_corr_time_s;
        a[(SG_ID + i, SG_ID + i)] = -t / cfg.gyro_scale_corr_time_s;
        a[(SA_ID + i, SA_ID + i)] = -t / cfg.acc_scale_corr_time_s;
    }
    a
}

/// Φ = I + A + A²/2 and Q_d = (Φ Q_s Φᵀ + Q_s)/2.
pub fn transition(acc: &PropAccum, cfg: &FilterConfig) -> (ErrMat, ErrMat) {
    transition_with_fslow(acc, cfg, &f_slow(&acc.start))
}

/// A·x without forming A (per-sample output between epochs): the slow
/// blocks live in the top-left 9×9 of `fslow`.
pub fn a_mul(acc: &PropAccum, cfg: &FilterConfig, fslow: &ErrMat, x: &ErrState) -> ErrState {
    a_mul_with_slow(acc, cfg, &slow_nav_product(fslow, x), x)
}

/// F_slow,nn x_n (9 numbers, per second): the part of [`a_mul`] that only
/// depends on `fslow` and `x`, which stay fixed between covariance epochs
/// (the per-sample output computes it once per epoch).
#[inline]
pub fn slow_nav_product(fslow: &ErrMat, x: &ErrState) -> [f64; NAV] {
    // by column axpys (same summation order per row as the row dot
    // product: j = 0..9)
    let f = fslow.as_slice();
    let mut yn = [0.0f64; NAV];
    for j in 0..NAV {
        let xj = x[j];
        for (yi, fv) in yn.iter_mut().zip(&f[j * N..j * N + NAV]) {
            *yi += fv * xj;
        }
    }
    yn
}

/// The navigation rows (δr, δv, φ) of [`a_mul`] from `yn` =
/// [`slow_nav_product`]`(fslow, x)` (the same operations, the same bits).
#[inline]
pub fn a_mul_nav_rows(acc: &PropAccum, yn: &[f64; NAV], x: &ErrState) -> [f64; NAV] {
    let t = acc.dt_s;
    let mut y = [0.0f64; NAV];
    for i in 0..NAV {
        y[i] = yn[i] * t;
    }
    let phi = Vector3::new(x[PHI_ID], x[PHI_ID + 1], x[PHI_ID + 2]);
    let bg = Vector3::new(x[BG_ID], x[BG_ID + 1], x[BG_ID + 2]);
    let ba = Vector3::new(x[BA_ID], x[BA_ID + 1], x[BA_ID + 2]);
    let sg = Vector3::new(x[SG_ID], x[SG_ID + 1], x[SG_ID + 2]);
    let sa = Vector3::new(x[SA_ID], x[SA_ID + 1], x[SA_ID + 2]);
    let yv = acc.c_dv.cross(&phi) + acc.c_dt * ba + acc.c_diag_dv * sa;
    let yp = -(acc.c_dt * bg) - acc.c_diag_dth * sg;
    for i in 0..3 {
        y[V_ID + i] += yv[i];
        y[PHI_ID + i] += yp[i];
    }
    y
}

/// [`a_mul`] with `yn` = [`slow_nav_product`]`(fslow, x)` precomputed.
#[inline]
pub fn a_mul_with_slow(
    acc: &PropAccum,
    cfg: &FilterConfig,
    yn: &[f64; NAV],
    x: &ErrState,
) -> ErrState {
    let t = acc.dt_s;
    let mut y = ErrState::zeros();
    let nav = a_mul_nav_rows(acc, yn, x);
    y.as_mut_slice()[..NAV].copy_from_slice(&nav);
    for i in 0..3 {
        y[BG_ID + i] = -t / cfg.gyro_bias_corr_time_s * x[BG_ID + i];
        y[BA_ID + i] = -t / cfg.acc_bias_corr_time_s * x[BA_ID + i];
        y[SG_ID + i] = -t / cfg.gyro_scale_corr_time_s * x[SG_ID + i];
        y[SA_ID + i] = -t / cfg.acc_scale_corr_time_s * x[SA_ID + i];
    }
    y
}

/// The navigation rows of x(t) = x + A x + A(A x)/2 (the per-sample
/// filter output between epochs; only these rows enter the corrected PVA),
/// with `yn` = [`slow_nav_product`]`(fslow, x)`: the same operations as
/// `x + a_mul(x) + a_mul(a_mul(x)) * 0.5` on these rows, without the sensor
/// rows of A(A x).
#[inline]
pub fn propagate_nav_rows(
    acc: &PropAccum,
    cfg: &FilterConfig,
    fslow: &ErrMat,
    yn: &[f64; NAV],
    x: &ErrState,
) -> [f64; NAV] {
    let ax = a_mul_with_slow(acc, cfg, yn, x);
    let aax = a_mul_nav_rows(acc, &slow_nav_product(fslow, &ax), &ax);
    let mut out = [0.0f64; NAV];
    for i in 0..NAV {
        out[i] = x[i] + ax[i] + aax[i] * 0.5;
    }
    out
}

/// [`transition`] with a precomputed `f_slow(&acc.start)`.
pub fn transition_with_fslow(
    acc: &PropAccum,
    cfg: &FilterConfig,
    fslow: &ErrMat,
) -> (ErrMat, ErrMat) {
    simd::dispatch!(transition_avx2, transition_body, acc, cfg, fslow)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn transition_avx2(acc: &PropAccum, cfg: &FilterConfig, fslow: &ErrMat) -> (ErrMat, ErrMat) {
    transition_body(acc, cfg, fslow)
}

#[inline(always)]
fn transition_body(acc: &PropAccum, cfg: &FilterConfig, fslow: &ErrMat) -> (ErrMat, ErrMat) {
    let t = acc.dt_s;
    // A = Σ F Δt by blocks (the same values as `f_dt_with_fslow`): A_nn
    // (9×9), A_ns (9×12), diagonal A_ss; Φ = I + A + A²/2 with
    // (A²)_nn = A_nn², (A²)_ns = A_nn A_ns + A_ns A_ss, (A²)_ss = A_ss².
    let mut ann = SMatrix::<f64, NAV, NAV>::zeros();
    for j in 0..NAV {
        for i in 0..NAV {
            ann[(i, j)] = fslow[(i, j)] * t;
        }
    }
    let sk = skew(&acc.c_dv);
    let mut ans = SMatrix::<f64, NAV, SENS>::zeros();
    for i in 0..3 {
        for j in 0..3 {
            ann[(V_ID + i, PHI_ID + j)] += sk[(i, j)];
            ans[(V_ID + i, BA_ID - NAV + j)] = acc.c_dt[(i, j)];
            ans[(V_ID + i, SA_ID - NAV + j)] = acc.c_diag_dv[(i, j)];
            ans[(PHI_ID + i, BG_ID - NAV + j)] = -acc.c_dt[(i, j)];
            ans[(PHI_ID + i, SG_ID - NAV + j)] = -acc.c_diag_dth[(i, j)];
        }
    }
    let mut dss = [0.0; SENS];
    for i in 0..3 {
        dss[BG_ID - NAV + i] = -t / cfg.gyro_bias_corr_time_s;
        dss[BA_ID - NAV + i] = -t / cfg.acc_bias_corr_time_s;
        dss[SG_ID - NAV + i] = -t / cfg.gyro_scale_corr_time_s;
        dss[SA_ID - NAV + i] = -t / cfg.acc_scale_corr_time_s;
    }
    let sq_nn = ann * ann;
    let mut sq_ns = ann * ans;
    for j in 0..SENS {
        for i in 0..NAV {
            sq_ns[(i, j)] += ans[(i, j)] * dss[j];
        }
    }
    let mut phi = ErrMat::zeros();
    for j in 0..NAV {
        for i in 0..NAV {
            let id = if i == j { 1.0 } else { 0.0 };
            phi[(i, j)] = (id + ann[(i, j)]) + sq_nn[(i, j)] * 0.5;
        }
    }
    for j in 0..SENS {
        for i in 0..NAV {
            phi[(i, NAV + j)] = ans[(i, j)] + sq_ns[(i, j)] * 0.5;
        }
        let d = dss[j];
        phi[(NAV + j, NAV + j)] = (1.0 + d) + d * d * 0.5;
    }
    // Q_s = diag(0, Q_v, Q_φ, q_sens): Φ Q_s Φᵀ by the block-diagonal product
    let mut q_sens = [0.0; SENS];
    for i in 0..3 {
        q_sens[BG_ID - NAV + i] =
            2.0 * cfg.gyro_bias_std_radps[i].powi(2) / cfg.gyro_bias_corr_time_s * t;
        q_sens[BA_ID - NAV + i] =
            2.0 * cfg.acc_bias_std_mps2[i].powi(2) / cfg.acc_bias_corr_time_s * t;
        q_sens[SG_ID - NAV + i] =
            2.0 * cfg.gyro_scale_std[i].powi(2) / cfg.gyro_scale_corr_time_s * t;
        q_sens[SA_ID - NAV + i] =
            2.0 * cfg.acc_scale_std[i].powi(2) / cfg.acc_scale_corr_time_s * t;
    }
    let mut qd = phi_q_phit_body(&phi, &acc.q_v, &acc.q_phi, &q_sens);
    add3(&mut qd, V_ID, V_ID, &acc.q_v);
    add3(&mut qd, PHI_ID, PHI_ID, &acc.q_phi);
    for j in 0..SENS {
        qd[(NAV + j, NAV + j)] += q_sens[j];
    }
    qd *= 0.5;
    symmetrize(&mut qd);
    (phi, qd)
}

/// Number of navigation error states (δr, δv, φ); the sensor-error states
/// after them have a diagonal transition and no input from the navigation
/// states, which the structured products below exploit.
pub const NAV: usize = 9;
const SENS: usize = N - NAV;

/// A² for A with the structure of F·Δt (sensor rows: diagonal only).
pub fn square_structured(a: &ErrMat) -> ErrMat {
    let ann = a.fixed_view::<NAV, NAV>(0, 0);
    let ans = a.fixed_view::<NAV, SENS>(0, NAV);
    let mut r = ErrMat::zeros();
    r.fixed_view_mut::<NAV, NAV>(0, 0).copy_from(&(ann * ann));
    let mut rns = ann * ans;
    for j in 0..SENS {
        let d = a[(NAV + j, NAV + j)];
        for i in 0..NAV {
            rns[(i, j)] += ans[(i, j)] * d;
        }
        r[(NAV + j, NAV + j)] = d * d;
    }
    r.fixed_view_mut::<NAV, SENS>(0, NAV).copy_from(&rns);
    r
}

/// The navigation block of R = T Φ_n·ᵀ, written into the column-major
/// slice `rs` of R: R_nn[.., j] = Σ_{l ≥ l0} T[.., l] Φ[j, l] (T column-major
/// NAV×N, columns below `l0` known to be zero), then made exactly symmetric.
/// Shared by [`phi_p_phit`] and [`phi_q_phit`].
#[inline(always)]
fn nav_block_times_phit(rs: &mut [f64], t: &[f64; NAV * N], f: &[f64], l0: usize) {
    for j in 0..NAV {
        let mut col = [0.0f64; NAV];
        for l in l0..N {
            let fjl = f[l * N + j];
            for (x, tv) in col.iter_mut().zip(&t[l * NAV..(l + 1) * NAV]) {
                *x += tv * fjl;
            }
        }
        rs[j * N..j * N + NAV].copy_from_slice(&col);
    }
    for j in 0..NAV {
        for i in (j + 1)..NAV {
            let v = 0.5 * (rs[j * N + i] + rs[i * N + j]);
            rs[j * N + i] = v;
            rs[i * N + j] = v;
        }
    }
}

/// Φ P Φᵀ for Φ with the structure of the transition (Φ_sn = 0, Φ_ss
/// diagonal) and a symmetric P; the result is exactly symmetric. Column-major
/// kernels without temporaries: T = Φ_n· P (9×21, ~4k multiply-adds), then
/// R_nn = T Φ_n·ᵀ (~1.7k), R_ns = T_ns Φ_ss, R_ss = Φ_ss P_ss Φ_ss.
pub fn phi_p_phit(phi: &ErrMat, p: &ErrMat) -> ErrMat {
    simd::dispatch!(phi_p_phit_avx2, phi_p_phit_body, phi, p)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn phi_p_phit_avx2(phi: &ErrMat, p: &ErrMat) -> ErrMat {
    phi_p_phit_body(phi, p)
}

#[inline(always)]
fn phi_p_phit_body(phi: &ErrMat, p: &ErrMat) -> ErrMat {
    let f = phi.as_slice();
    let ps = p.as_slice();
    // T = Φ[0..NAV, ..] P, column-major NAV×N
    let mut t = [0.0f64; NAV * N];
    for c in 0..N {
        let pc = &ps[c * N..c * N + N];
        let tc = &mut t[c * NAV..c * NAV + NAV];
        for (l, &plc) in pc.iter().enumerate() {
            let fl = &f[l * N..l * N + NAV];
            for (x, fv) in tc.iter_mut().zip(fl) {
                *x += fv * plc;
            }
        }
    }
    let mut r = ErrMat::zeros();
    let rs = r.as_mut_slice();
    nav_block_times_phit(rs, &t, f, 0);
    for j in NAV..N {
        let dj = f[j * N + j];
        for i in 0..NAV {
            let v = t[j * NAV + i] * dj;
            rs[j * N + i] = v;
            rs[i * N + j] = v;
        }
        for i in NAV..N {
            rs[j * N + i] = f[i * N + i] * ps[j * N + i] * dj;
        }
    }
    r
}

/// Φ Q_s Φᵀ for the block-diagonal Q_s = diag(0, Q_v, Q_φ, q_sens) and Φ
/// with the transition structure (~1.7k multiply-adds; column-major kernels
/// without temporaries; the navigation block is made exactly symmetric).
pub fn phi_q_phit(
    phi: &ErrMat,
    q_v: &Matrix3<f64>,
    q_phi: &Matrix3<f64>,
    q_sens: &[f64; SENS],
) -> ErrMat {
    phi_q_phit_body(phi, q_v, q_phi, q_sens)
}

#[inline(always)]
fn phi_q_phit_body(
    phi: &ErrMat,
    q_v: &Matrix3<f64>,
    q_phi: &Matrix3<f64>,
    q_sens: &[f64; SENS],
) -> ErrMat {
    let f = phi.as_slice();
    // M = Φ[0..NAV, ..] Q_s, column-major NAV×N (the δr columns stay zero)
    let mut m = [0.0f64; NAV * N];
    for (blk, q) in [(V_ID, q_v), (PHI_ID, q_phi)] {
        for c in 0..3 {
            let mc = &mut m[(blk + c) * NAV..(blk + c + 1) * NAV];
            for l in 0..3 {
                let qlc = q[(l, c)];
                for (x, fv) in mc.iter_mut().zip(&f[(blk + l) * N..(blk + l) * N + NAV]) {
                    *x += fv * qlc;
                }
            }
        }
    }
    for (j, &qj) in q_sens.iter().enumerate() {
        let c = NAV + j;
        for (x, fv) in m[c * NAV..(c + 1) * NAV]
            .iter_mut()
            .zip(&f[c * N..c * N + NAV])
        {
            *x = fv * qj;
        }
    }
    let mut r = ErrMat::zeros();
    let rs = r.as_mut_slice();
    // the δr columns of M are zero
    nav_block_times_phit(rs, &m, f, V_ID);
    for (j, &qj) in q_sens.iter().enumerate() {
        let c = NAV + j;
        let dj = f[c * N + c];
        for i in 0..NAV {
            let v = m[c * NAV + i] * dj;
            rs[c * N + i] = v;
            rs[i * N + c] = v;
        }
        rs[c * N + c] = dj * qj * dj;
    }
    r
}

/// True if Φ has the structure [`phi_p_phit`] relies on.
pub fn has_transition_structure(phi: &ErrMat) -> bool {
    (NAV..N).all(|i| {
        (0..N).all(|j| {
            j == i || j >= NAV && j != i && phi[(i, j)] == 0.0 || j < NAV && phi[(i, j)] == 0.0
        })
    })
}

#[inline]
pub fn symmetrize(p: &mut ErrMat) {
    for i in 0..N {
        for j in (i + 1)..N {
            let m = 0.5 * (p[(i, j)] + p[(j, i)]);
            p[(i, j)] = m;
            p[(j, i)] = m;
        }
    }
}

/// Error state and covariance.
#[derive(Debug, Clone, Copy)]
pub struct Ekf {
    pub x: ErrState,
    pub p: ErrMat,
}

/// Result of a measurement update attempt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateOutcome {
    /// Normalised innovation squared νᵀS⁻¹ν.
    pub nis: f64,
    pub accepted: bool,
}

impl Ekf {
    pub fn new(p0: ErrMat) -> Self {
        Self {
            x: ErrState::zeros(),
            p: p0,
        }
    }

    /// x ← Φx, P ← ΦPΦᵀ + Q (Φ with the structure of [`transition`]).
    pub fn predict(&mut self, phi: &ErrMat, qd: &ErrMat) {
        debug_assert!(has_transition_structure(phi));
        self.x = phi * self.x;
        self.p = phi_p_phit(phi, &self.p) + qd;
        symmetrize(&mut self.p);
    }

    /// Innovation ν = z − Hx and S = HPHᵀ + R.
    pub fn innovation<const M: usize>(
        &self,
        z: &SVector<f64, M>,
        h: &SMatrix<f64, M, N>,
        r: &SMatrix<f64, M, M>,
    ) -> (SVector<f64, M>, SMatrix<f64, M, M>) {
        let nu = z - h * self.x;
        let s = h * self.p * h.transpose() + r;
        (nu, s)
    }

    /// Gated Joseph-form update. `z` is the measured error (predicted minus
    /// measured), `gate` the chi-square threshold (∞ disables).
    ///
    /// H is used by its nonzero columns only (NHC: δv, φ, b_g, s_g, 12 of
    /// 21; GNSS position: δr, φ, 6 of 21): PHᵀ, S = HPHᵀ + R and ν = z − Hx
    /// skip exact zeros. The Joseph form (I − KH)P(I − KH)ᵀ + KRKᵀ is
    /// evaluated expanded, P − K(PHᵀ)ᵀ − (PHᵀ)Kᵀ + K S Kᵀ (the same function
    /// of K: an error δK of the gain still enters to second order only,
    /// δK S δKᵀ), as M rank-one terms per element on the upper triangle,
    /// mirrored (exactly symmetric): ~3·M·N²/2 multiply-adds instead of
    /// ~6·M·N² + 2·N³·M/N for the dense products.
    pub fn update<const M: usize>(
        &mut self,
        z: &SVector<f64, M>,
        h: &SMatrix<f64, M, N>,
        r: &SMatrix<f64, M, M>,
        gate: f64,
        force: bool,
    ) -> UpdateOutcome {
        simd::dispatch!(update_avx2, update_body, self, z, h, r, gate, force)
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn update_avx2<const M: usize>(
    ekf: &mut Ekf,
    z: &SVector<f64, M>,
    h: &SMatrix<f64, M, N>,
    r: &SMatrix<f64, M, M>,
    gate: f64,
    force: bool,
) -> UpdateOutcome {
    update_body(ekf, z, h, r, gate, force)
}

/// The body of [`Ekf::update`].
#[inline(always)]
fn update_body<const M: usize>(
    ekf: &mut Ekf,
    z: &SVector<f64, M>,
    h: &SMatrix<f64, M, N>,
    r: &SMatrix<f64, M, M>,
    gate: f64,
    force: bool,
) -> UpdateOutcome {
    // nonzero columns of H
    let mut cols = [0usize; N];
    let mut n_cols = 0;
    for c in 0..N {
        if (0..M).any(|i| h[(i, c)] != 0.0) {
            cols[n_cols] = c;
            n_cols += 1;
        }
    }
    let cols = &cols[..n_cols];
    let ps = ekf.p.as_slice();
    // PHᵀ (N×M)
    let mut pht = SMatrix::<f64, N, M>::zeros();
    for m in 0..M {
        let col = &mut pht.as_mut_slice()[m * N..(m + 1) * N];
        for &c in cols {
            let hmc = h[(m, c)];
            for (x, pv) in col.iter_mut().zip(&ps[c * N..(c + 1) * N]) {
                *x += pv * hmc;
            }
        }
    }
    // S = H PHᵀ + R, ν = z − Hx
    let mut s = *r;
    let mut nu = *z;
    for a in 0..M {
        for b in 0..M {
            let mut acc = 0.0;
            for &c in cols {
                acc += h[(a, c)] * pht[(c, b)];
            }
            s[(a, b)] += acc;
        }
        let mut hx = 0.0;
        for &c in cols {
            hx += h[(a, c)] * ekf.x[c];
        }
        nu[a] -= hx;
    }
    let Some(s_inv) = s.try_inverse() else {
        return UpdateOutcome {
            nis: f64::INFINITY,
            accepted: false,
        };
    };
    let nis = (nu.transpose() * s_inv * nu)[(0, 0)];
    if !(nis.is_finite()) || (nis > gate && !force) {
        return UpdateOutcome {
            nis,
            accepted: false,
        };
    }
    let k = pht * s_inv;
    ekf.x += k * nu;
    // Joseph form, expanded: P⁺ = P − K(PHᵀ)ᵀ − (PHᵀ)Kᵀ + (KS)Kᵀ
    let ks = k * s;
    let (kk, pp, kss) = (k.as_slice(), pht.as_slice(), ks.as_slice());
    let p = ekf.p.as_mut_slice();
    for j in 0..N {
        for i in 0..=j {
            let mut d = 0.0;
            for m in 0..M {
                let (ki, kj) = (kk[m * N + i], kk[m * N + j]);
                d += kss[m * N + i] * kj - ki * pp[m * N + j] - pp[m * N + i] * kj;
            }
            let v = p[j * N + i] + d;
            p[j * N + i] = v;
            p[i * N + j] = v;
        }
    }
    UpdateOutcome {
        nis,
        accepted: true,
    }
}

/// Initial covariance from the config (diagonal).
pub fn initial_covariance(cfg: &FilterConfig) -> ErrMat {
    let i = &cfg.init;
    // attitude/velocity: raised to what the configured alignment delivers
    let (att_std_rad, vel_std_mps) = crate::nav::align::initial_att_vel_std(cfg);
    let mut p = ErrMat::zeros();
    for k in 0..3 {
        p[(P_ID + k, P_ID + k)] = i.pos_std_ned_m[k].powi(2);
        p[(V_ID + k, V_ID + k)] = vel_std_mps[k].powi(2);
        p[(PHI_ID + k, PHI_ID + k)] = att_std_rad[k].powi(2);
        p[(BG_ID + k, BG_ID + k)] = i.gyro_bias_std_radps[k].powi(2);
        p[(BA_ID + k, BA_ID + k)] = i.acc_bias_std_mps2[k].powi(2);
        p[(SG_ID + k, SG_ID + k)] = i.gyro_scale_std[k].powi(2);
        p[(SA_ID + k, SA_ID + k)] = i.acc_scale_std[k].powi(2);
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::mech::{compensate, mechanize};
    use crate::nav::rotation::euler_to_quat;
    use crate::nav::state::{error_state_between, ImuErrors, Nominal};

    /// A manoeuvring IMU stream (raw increments), deterministic.
    fn raw_imu(k: usize, dt: f64) -> ImuInc {
        let t = k as f64 * dt;
        let w = Vector3::new(
            0.05 * (0.7 * t).sin(),
            0.03 * (1.1 * t).cos(),
            0.1 + 0.05 * (0.3 * t).sin(),
        );
        let f = Vector3::new(
            0.8 * (0.5 * t).cos(),
            0.4 * (0.9 * t).sin(),
            -9.79 + 0.1 * (1.3 * t).sin(),
        );
        ImuInc {
            t_s: t,
            dt_s: dt,
            dtheta: w * dt,
            dvel: f * dt,
        }
    }

    /// Φ/Q accumulator over `samples` mechanized intervals from [`truth0`].
    fn accumulated(cfg: &FilterConfig, dt: f64, samples: usize) -> PropAccum {
        let mut n = truth0();
        let mut acc = PropAccum::new(n.pva);
        let mut prev = compensate(&raw_imu(0, dt), &n.imu_err);
        for k in 1..=samples {
            let cur = compensate(&raw_imu(k, dt), &n.imu_err);
            let c0 = n.pva.c_bn();
            n.pva = mechanize(&n.pva, &prev, &cur);
            accumulate(&mut acc, cfg, &c0, &n.pva.c_bn(), &cur);
            prev = cur;
        }
        acc
    }

    fn truth0() -> Nominal {
        Nominal {
            pva: Pva {
                t_s: 0.0,
                blh: Vector3::new(0.7, 2.0, 100.0),
                vel_n: Vector3::new(15.0, -10.0, 0.5),
                q_bn: euler_to_quat(&Vector3::new(0.02, -0.03, 0.8)),
            },
            imu_err: ImuErrors {
                gyro_bias_radps: Vector3::new(1e-6, -2e-6, 5e-7),
                acc_bias_mps2: Vector3::new(1e-4, -1e-4, 2e-4),
                gyro_scale: Vector3::new(1e-5, 2e-5, -1e-5),
                acc_scale: Vector3::new(-1e-5, 1e-5, 2e-5),
            },
        }
    }

    fn run(n0: &Nominal, steps: usize, dt: f64) -> Nominal {
        let mut n = *n0;
        let mut prev = compensate(&raw_imu(0, dt), &n.imu_err);
        for k in 1..=steps {
            let cur = compensate(&raw_imu(k, dt), &n.imu_err);
            n.pva = mechanize(&n.pva, &prev, &cur);
            prev = cur;
        }
        n
    }

    fn cfg_no_gm() -> FilterConfig {
        let mut c = FilterConfig::default();
        // long correlation times: the nonlinear reference has constant sensor errors
        c.gyro_bias_corr_time_s = 1e12;
        c.acc_bias_corr_time_s = 1e12;
        c.gyro_scale_corr_time_s = 1e12;
        c.acc_scale_corr_time_s = 1e12;
        c
    }

    /// Φ built per sample along the truth (product of per-sample transitions).
    fn phi_product(
        t0: &Nominal,
        steps: usize,
        dt: f64,
        every: usize,
        cfg: &FilterConfig,
    ) -> ErrMat {
        let mut n = *t0;
        let mut phi_tot = ErrMat::identity();
        let mut prev = compensate(&raw_imu(0, dt), &n.imu_err);
        let mut acc = PropAccum::new(n.pva);
        for k in 1..=steps {
            let cur = compensate(&raw_imu(k, dt), &n.imu_err);
            let c0 = n.pva.c_bn();
            n.pva = mechanize(&n.pva, &prev, &cur);
            accumulate(&mut acc, cfg, &c0, &n.pva.c_bn(), &cur);
            prev = cur;
            if k % every == 0 {
                let (phi, _) = transition(&acc, cfg);
                phi_tot = phi * phi_tot;
                acc = PropAccum::new(n.pva);
            }
        }
        phi_tot
    }

    /// Independent check of every column of Φ (hence of F): perturb the truth
    /// by ε e_j, run both nonlinear mechanizations over 2 s, and compare the
    /// propagated error state (est ⊖ truth) with Φ ε e_j.
    #[test]
    fn transition_matches_nonlinear_propagation() {
        let dt = 0.005;
        let steps = 400;
        let cfg = cfg_no_gm();
        let t0 = truth0();
        let t_end = run(&t0, steps, dt);
        for every in [1, 20] {
            let phi = phi_product(&t0, steps, dt, every, &cfg);
            let eps = EPS;
            for j in 0..N {
                // est with error +ε e_j: truth = apply(est, dx) → est = apply(truth, −dx) (then measure exactly)
                let mut dx = ErrState::zeros();
                dx[j] = -eps[j];
                let est0 = apply_error_state(&t0, &dx);
                let dx0 = error_state_between(&est0, &t0);
                let est_end = run(&est0, steps, dt);
                let num = error_state_between(&est_end, &t_end) - dx0;
                let ana = (phi - ErrMat::identity()) * dx0;
                let scale = ana.amax().max(1e-12);
                // normalise per block: compare each element relative to the column's magnitude
                let err = (num - ana).amax();
                assert!(err < 0.02 * scale + 1e-9, "every {every} column {j}: err {err:e} vs scale {scale:e}\nnum {num:?}\nana {ana:?}");
            }
        }
    }

    const EPS: [f64; N] = [
        1.0, 1.0, 1.0, 0.01, 0.01, 0.01, 1e-4, 1e-4, 1e-4, 1e-6, 1e-6, 1e-6, 1e-3, 1e-3, 1e-3,
        1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4,
    ];

    /// The lower covariance rate (Φ from summed F over 20 samples = 10 Hz)
    /// agrees with the product of per-sample transitions, in units of typical
    /// error magnitudes (D⁻¹ΔΦD, D = typical errors): ≤ 1e-3 of the coupling.
    #[test]
    fn accumulated_transition_matches_per_sample_product() {
        let dt = 0.005;
        let cfg = cfg_no_gm();
        let t0 = truth0();
        let p1 = phi_product(&t0, 400, dt, 1, &cfg);
        let p20 = phi_product(&t0, 400, dt, 20, &cfg);
        let mut worst: f64 = 0.0;
        let mut off: f64 = 0.0;
        for i in 0..N {
            for j in 0..N {
                let s = EPS[j] / EPS[i];
                worst = worst.max(((p1 - p20)[(i, j)] * s).abs());
                off = off.max(((p1 - ErrMat::identity())[(i, j)] * s).abs());
            }
        }
        assert!(worst < 1e-3 * off, "{worst} vs {off}");
    }

    #[test]
    fn a_mul_equals_dense_product() {
        let dt = 0.005;
        let cfg = FilterConfig::default();
        let acc = accumulated(&cfg, dt, 17);
        let fs = f_slow(&acc.start);
        let mut x = ErrState::zeros();
        for i in 0..N {
            x[i] = EPS[i] * (1.0 + i as f64).sin();
        }
        let dense = f_dt(&acc, &cfg) * x;
        let fast = a_mul(&acc, &cfg, &fs, &x);
        assert!(
            (dense - fast).amax() < 1e-15 * dense.amax().max(1.0),
            "{}",
            (dense - fast).amax()
        );
    }

    /// `f_slow_into` overwrites every element (a used matrix gives f_slow's bits).
    #[test]
    fn f_slow_into_overwrites_every_element() {
        let pva = truth0().pva;
        let mut f = ErrMat::from_element(f64::NAN);
        f_slow_into(&pva, &mut f);
        assert_eq!(f.map(f64::to_bits), f_slow(&pva).map(f64::to_bits));
        assert_eq!(f[(BG_ID, BG_ID)], 0.0);
    }

    /// The navigation rows of x + Ax + A(Ax)/2 from the per-epoch cached
    /// F_slow,nn x_n: bit for bit the composition of `a_mul`, and against
    /// the dense A to rounding.
    #[test]
    fn propagate_nav_rows_equals_composed_a_mul() {
        let dt = 0.005;
        let cfg = FilterConfig::default();
        for samples in [1, 3, 17] {
            let acc = accumulated(&cfg, dt, samples);
            let fs = f_slow(&acc.start);
            let mut x = ErrState::zeros();
            for i in 0..N {
                x[i] = EPS[i] * (1.0 + i as f64 * 0.7).cos();
            }
            let ax = a_mul(&acc, &cfg, &fs, &x);
            let full = x + ax + a_mul(&acc, &cfg, &fs, &ax) * 0.5;
            let yn = slow_nav_product(&fs, &x);
            assert_eq!(
                a_mul_with_slow(&acc, &cfg, &yn, &x).map(f64::to_bits),
                ax.map(f64::to_bits)
            );
            let rows = propagate_nav_rows(&acc, &cfg, &fs, &yn, &x);
            for i in 0..NAV {
                assert_eq!(rows[i].to_bits(), full[i].to_bits(), "row {i}");
            }
            let a = f_dt(&acc, &cfg);
            let dense = x + a * x + a * (a * x) * 0.5;
            for i in 0..NAV {
                let tol = 1e-14 * dense.amax().max(EPS[i]);
                assert!(
                    (rows[i] - dense[i]).abs() <= tol,
                    "row {i}: {} vs {}",
                    rows[i],
                    dense[i]
                );
            }
        }
    }

    #[test]
    fn gauss_markov_discretisation() {
        // bias-only: Φ = e^{-T/τ} to 2nd order, Q_d ≈ σ²(1 − e^{-2T/τ})
        let mut cfg = FilterConfig::default();
        cfg.gyro_bias_corr_time_s = 100.0;
        cfg.gyro_bias_std_radps = [1e-5; 3];
        let mut acc = PropAccum::new(truth0().pva);
        acc.dt_s = 1.0;
        let (phi, qd) = transition(&acc, &cfg);
        let e = (-0.01f64).exp();
        assert!((phi[(BG_ID, BG_ID)] - e).abs() < 2e-7);
        let q_exact = 1e-10 * (1.0 - (-0.02f64).exp());
        assert!(
            (qd[(BG_ID, BG_ID)] - q_exact).abs() < 1e-4 * q_exact,
            "{} {}",
            qd[(BG_ID, BG_ID)],
            q_exact
        );
    }

    #[test]
    fn structured_products_equal_dense() {
        let dt = 0.005;
        let cfg = FilterConfig::default();
        let acc = accumulated(&cfg, dt, 20);
        let a = f_dt(&acc, &cfg);
        assert!((square_structured(&a) - a * a).amax() < 1e-15 * (a * a).amax());
        let (phi, _) = transition(&acc, &cfg);
        assert!(has_transition_structure(&phi));
        let mut p = ErrMat::zeros();
        for i in 0..N {
            for j in 0..N {
                p[(i, j)] = ((i * 7 + j * 3) as f64).sin() * 1e-3;
            }
        }
        let p = p * p.transpose() + ErrMat::identity() * 1e-6;
        let dense = phi * p * phi.transpose();
        assert!((phi_p_phit(&phi, &p) - dense).amax() < 1e-14 * dense.amax());
        // block-diagonal Q
        let mut q = ErrMat::zeros();
        let qv = acc.q_v * 1e6 + Matrix3::identity() * 1e-9;
        let qp = acc.q_phi * 1e6 + Matrix3::identity() * 1e-12;
        let mut qs = [0.0; SENS];
        for j in 0..SENS {
            qs[j] = 1e-8 * (j as f64 + 1.0);
            q[(NAV + j, NAV + j)] = qs[j];
        }
        set3(&mut q, V_ID, V_ID, &qv);
        set3(&mut q, PHI_ID, PHI_ID, &qp);
        let dense = phi * q * phi.transpose();
        assert!((phi_q_phit(&phi, &qv, &qp, &qs) - dense).amax() < 1e-14 * dense.amax());
    }

    /// The block-wise Φ and Q_d of `transition` equal the dense
    /// I + A + A²/2 and (Φ Q_s Φᵀ + Q_s)/2 from the full A = Σ F Δt.
    #[test]
    fn transition_equals_dense_second_order() {
        let dt = 0.005;
        let mut cfg = FilterConfig::default();
        cfg.vrw_mps_sqrt_s = [1e-3, 2e-3, 3e-3];
        cfg.arw_rad_sqrt_s = [1e-6, 2e-6, 3e-6];
        let acc = accumulated(&cfg, dt, 20);
        let a = f_dt(&acc, &cfg);
        let phi_dense = ErrMat::identity() + a + a * a * 0.5;
        let t = acc.dt_s;
        let mut qs = ErrMat::zeros();
        set3(&mut qs, V_ID, V_ID, &acc.q_v);
        set3(&mut qs, PHI_ID, PHI_ID, &acc.q_phi);
        for i in 0..3 {
            qs[(BG_ID + i, BG_ID + i)] =
                2.0 * cfg.gyro_bias_std_radps[i].powi(2) / cfg.gyro_bias_corr_time_s * t;
            qs[(BA_ID + i, BA_ID + i)] =
                2.0 * cfg.acc_bias_std_mps2[i].powi(2) / cfg.acc_bias_corr_time_s * t;
            qs[(SG_ID + i, SG_ID + i)] =
                2.0 * cfg.gyro_scale_std[i].powi(2) / cfg.gyro_scale_corr_time_s * t;
            qs[(SA_ID + i, SA_ID + i)] =
                2.0 * cfg.acc_scale_std[i].powi(2) / cfg.acc_scale_corr_time_s * t;
        }
        let qd_dense = (phi_dense * qs * phi_dense.transpose() + qs) * 0.5;
        let (phi, qd) = transition(&acc, &cfg);
        assert!(has_transition_structure(&phi));
        for i in 0..N {
            for j in 0..N {
                let e = (phi[(i, j)] - phi_dense[(i, j)]).abs();
                assert!(
                    e <= 1e-15 * phi_dense[(i, j)].abs().max(1e-3),
                    "phi ({i},{j}) {e:e}"
                );
                let s = (qd_dense[(i, i)] * qd_dense[(j, j)]).sqrt();
                let e = (qd[(i, j)] - qd_dense[(i, j)]).abs();
                assert!(e <= 1e-13 * s, "qd ({i},{j}) {e:e} vs {s:e}");
            }
        }
        assert_eq!(qd, qd.transpose());
    }

    /// The AVX2 builds of the per-epoch kernels give the baseline build's
    /// bits (same operations, wider vectors, no FMA): Φ/Q_d, ΦPΦᵀ and the
    /// update on a manoeuvring interval. (Skipped where the CPU has no AVX2.)
    #[test]
    fn avx2_kernels_are_bit_identical_to_the_baseline_build() {
        #[cfg(target_arch = "x86_64")]
        {
            if !std::arch::is_x86_feature_detected!("avx2") {
                eprintln!("no AVX2 on this CPU: nothing to compare");
                return;
            }
            let bits = |m: &ErrMat| m.map(f64::to_bits);
            let cfg = FilterConfig::default();
            for samples in [1, 4, 20] {
                let acc = accumulated(&cfg, 0.005, samples);
                let fs = f_slow(&acc.start);
                let (phi0, q0) = transition_body(&acc, &cfg, &fs);
                // SAFETY: AVX2 checked above
                let (phi1, q1) = unsafe { transition_avx2(&acc, &cfg, &fs) };
                assert_eq!(bits(&phi0), bits(&phi1));
                assert_eq!(bits(&q0), bits(&q1));
                let p = spd_test_matrix(|i, j| ((i * 13 + j * 7 + samples) as f64 * 0.31).sin());
                let a = phi_p_phit_body(&phi0, &p);
                // SAFETY: AVX2 checked above
                let b = unsafe { phi_p_phit_avx2(&phi0, &p) };
                assert_eq!(bits(&a), bits(&b));
                let mut h = SMatrix::<f64, 3, N>::zeros();
                for i in 0..3 {
                    h[(i, V_ID + i)] = 1.0;
                    h[(i, PHI_ID + (i + 1) % 3)] = 2.5 + i as f64;
                    h[(i, BG_ID + i)] = -0.3;
                }
                let r = SMatrix::<f64, 3, 3>::from_diagonal(&Vector3::new(1e-4, 2e-4, 3e-4));
                let z = Vector3::new(1e-3, -2e-3, 5e-4);
                let mut e0 = Ekf::new(a);
                e0.x = ErrState::from_fn(|i, _| EPS[i] * (i as f64).cos());
                let mut e1 = e0;
                let o0 = update_body(&mut e0, &z, &h, &r, f64::INFINITY, false);
                // SAFETY: AVX2 checked above
                let o1 = unsafe { update_avx2(&mut e1, &z, &h, &r, f64::INFINITY, false) };
                assert!(o0.accepted && o1.accepted);
                assert_eq!(o0.nis.to_bits(), o1.nis.to_bits());
                assert_eq!(bits(&e0.p), bits(&e1.p));
                assert_eq!(e0.x.map(f64::to_bits), e1.x.map(f64::to_bits));
            }
        }
    }

    /// A well-conditioned symmetric positive definite covariance A·Aᵀ·1e-4 + 1e-4·I
    /// from the entries a(i, j) of A.
    fn spd_test_matrix(a: impl Fn(usize, usize) -> f64) -> ErrMat {
        let m = ErrMat::from_fn(|i, j| a(i, j) * 1e-2);
        m * m.transpose() + ErrMat::identity() * 1e-4
    }

    /// The textbook gain and Joseph-form covariance: K = PHᵀ(HPHᵀ+R)⁻¹,
    /// P⁺ = (I−KH)P(I−KH)ᵀ + KRKᵀ.
    fn textbook_joseph<const M: usize>(
        p: &ErrMat,
        h: &SMatrix<f64, M, N>,
        r: &SMatrix<f64, M, M>,
    ) -> (SMatrix<f64, N, M>, ErrMat) {
        let s = h * p * h.transpose() + r;
        let k = p * h.transpose() * s.try_inverse().unwrap();
        let ikh = ErrMat::identity() - k * h;
        (k, ikh * p * ikh.transpose() + k * r * k.transpose())
    }

    #[test]
    fn joseph_matches_textbook_product() {
        let p = spd_test_matrix(|i, j| ((i * 5 + j * 11) as f64).cos());
        let mut h = SMatrix::<f64, 3, N>::zeros();
        for i in 0..3 {
            for j in 0..N {
                h[(i, j)] = ((i + 2 * j) as f64).sin();
            }
        }
        let r = SMatrix::<f64, 3, 3>::identity() * 0.01;
        let z = SVector::<f64, 3>::new(0.1, -0.2, 0.05);
        let mut kf = Ekf::new(p);
        kf.update(&z, &h, &r, f64::INFINITY, false);
        let (k, pj) = textbook_joseph(&p, &h, &r);
        assert!(
            (kf.p - pj).amax() < 1e-12 * pj.amax(),
            "{}",
            (kf.p - pj).amax()
        );
        assert!((kf.x - k * z).amax() < 1e-14);
    }

    /// An H with zero columns (the NHC's: δv, φ, b_g, s_g only), the
    /// structured update equals the textbook Joseph product.
    #[test]
    fn sparse_h_update_matches_textbook_joseph() {
        let p = spd_test_matrix(|i, j| ((i * 3 + j * 7) as f64).sin());
        let mut h = SMatrix::<f64, 2, N>::zeros();
        for i in 0..2 {
            for c in [V_ID, PHI_ID, BG_ID, SG_ID] {
                for j in 0..3 {
                    h[(i, c + j)] = ((i * 5 + c + 2 * j) as f64).cos();
                }
            }
        }
        let r = SMatrix::<f64, 2, 2>::new(1e-4, 2e-5, 2e-5, 3e-4);
        let z = SVector::<f64, 2>::new(0.01, -0.02);
        let mut kf = Ekf::new(p);
        kf.x[V_ID] = 1e-3;
        kf.x[P_ID] = 0.5;
        let x0 = kf.x;
        assert!(kf.update(&z, &h, &r, f64::INFINITY, false).accepted);
        let (k, pj) = textbook_joseph(&p, &h, &r);
        assert!(
            (kf.p - pj).amax() < 1e-12 * pj.amax(),
            "{}",
            (kf.p - pj).amax()
        );
        assert_eq!(kf.p, kf.p.transpose());
        let xr = x0 + k * (z - h * x0);
        assert!(
            (kf.x - xr).amax() < 1e-14 * xr.amax(),
            "{}",
            (kf.x - xr).amax()
        );
    }

    #[test]
    fn joseph_update_scalar_closed_form() {
        let mut p = ErrMat::identity() * 4.0;
        p[(0, 3)] = 1.0;
        p[(3, 0)] = 1.0;
        let mut kf = Ekf::new(p);
        let mut h = SMatrix::<f64, 1, N>::zeros();
        h[(0, 0)] = 1.0;
        let r = SMatrix::<f64, 1, 1>::new(1.0);
        let z = SVector::<f64, 1>::new(2.0);
        let o = kf.update(&z, &h, &r, f64::INFINITY, false);
        assert!(o.accepted && (o.nis - 0.8).abs() < 1e-15);
        // K = P H/(4+1) = [0.8, .., 0.2 (state 3)]
        assert!((kf.x[0] - 1.6).abs() < 1e-15 && (kf.x[3] - 0.4).abs() < 1e-15);
        assert!((kf.p[(0, 0)] - 0.8).abs() < 1e-14);
        assert!((kf.p[(3, 3)] - (4.0 - 0.2)).abs() < 1e-14);
        // gate
        let mut kf2 = Ekf::new(ErrMat::identity() * 1e-6);
        let o = kf2.update(&z, &h, &SMatrix::<f64, 1, 1>::new(1e-6), 10.0, false);
        assert!(!o.accepted && kf2.x[0] == 0.0);
    }
}
