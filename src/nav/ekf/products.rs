//! Products that use the structure of Φ (sensor-error rows diagonal, no
//! input from the navigation states): ΦPΦᵀ, ΦQΦᵀ, A².

use nalgebra::Matrix3;

use crate::nav::simd;
use crate::nav::state::{ErrMat, N, PHI_ID, V_ID};

/// Number of navigation error states (δr, δv, φ); the sensor-error states
/// after them have a diagonal transition and no input from the navigation
/// states, which the structured products below exploit.
pub const NAV: usize = 9;
pub(super) const SENS: usize = N - NAV;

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
pub(super) fn phi_p_phit_avx2(phi: &ErrMat, p: &ErrMat) -> ErrMat {
    phi_p_phit_body(phi, p)
}

#[inline(always)]
pub(super) fn phi_p_phit_body(phi: &ErrMat, p: &ErrMat) -> ErrMat {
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
pub(super) fn phi_q_phit_body(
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
