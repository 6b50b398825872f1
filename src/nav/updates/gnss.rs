//! GNSS position and velocity with the antenna lever arm (paper eq. 18–19).

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use super::{put3, Linearized};
use crate::nav::earth;
use crate::nav::rotation::skew;
use crate::nav::state::{Pva, BG_ID, PHI_ID, P_ID, SG_ID, V_ID};

/// Antenna position (lat, lon, h): r_GNSS = r_IMU + D_R⁻¹ C_bⁿ l_GNSS (eq. 18).
pub fn antenna_blh(pva: &Pva, lever_b: &Vector3<f64>) -> Vector3<f64> {
    pva.blh + earth::dr_inv_matrix(&pva.blh) * (pva.c_bn() * lever_b)
}

/// Antenna velocity: v_GNSS = v_IMU − (ω_inⁿ×) C_bⁿ l − C_bⁿ (l × ω_ibᵇ) (eq. 18).
pub fn antenna_vel(pva: &Pva, lever_b: &Vector3<f64>, omega_ib_b: &Vector3<f64>) -> Vector3<f64> {
    let c = pva.c_bn();
    let w_in = w_in_n(pva);
    pva.vel_n - w_in.cross(&(c * lever_b)) - c * lever_b.cross(omega_ib_b)
}

pub(crate) fn w_in_n(pva: &Pva) -> Vector3<f64> {
    let (rm, rn) = earth::radii_m(pva.blh[0]);
    earth::wie_n(pva.blh[0]) + earth::wen_n(pva.blh[0], pva.blh[2], &pva.vel_n, rm, rn)
}

/// Variance factor for a GNSS position error that is time-correlated
/// (first-order Gauss–Markov, correlation time `tau_s`) but applied to the
/// 21-state filter, which has no GNSS error states (eq. 17), as if white.
///
/// For an error with autocorrelation σ²ρ^|j| between fixes Δt apart
/// (ρ = e^(−Δt/τ)), the mean of N fixes has the variance
/// σ²/N · (1 + ρ)/(1 − ρ) for N ≫ τ/Δt; a white model with variance σ²·k
/// gives σ²k/N. So k = (1 + ρ)/(1 − ρ) (≈ 2τ/Δt for Δt ≪ τ): the white
/// model then has the correlated error's power at the low frequencies where
/// the GNSS corrects the INS (its density 2σ²τ does not depend on the fix
/// rate). Returns 1 (white) for `tau_s` ≤ 0 or when there is no previous
/// fix (`dt_s` ≤ 0 or not finite): a single fix's σ is right as it stands.
pub fn corr_variance_factor(dt_s: f64, tau_s: f64) -> f64 {
    if !(tau_s > 0.0 && dt_s > 0.0 && dt_s.is_finite()) {
        return 1.0;
    }
    let rho = (-dt_s / tau_s).exp();
    (1.0 + rho) / (1.0 - rho)
}

/// [`corr_variance_factor`] limited by the baseline the filter has had so
/// far: `since_first_s` is the time since the first fix. Over a baseline
/// T ≪ τ a Gauss–Markov error is a random walk of density q = 2σ²/τ, and what
/// the GNSS then tells the filter (heading: the slope of the track) is
/// corrupted by it with the least-squares slope variance 6q/(5T), against
/// 12σ²Δt/T³ for white fixes: a factor T²/(5τΔt). So the factor is
/// min((1+ρ)/(1−ρ), 1 + T²/(5τΔt)): a fresh survey corrects its initial
/// heading error as with white fixes, and after T ≈ √(10) τ the full factor
/// holds (τ 60 s: about 3 min).
pub fn corr_variance_factor_ramped(dt_s: f64, tau_s: f64, since_first_s: f64) -> f64 {
    let k = corr_variance_factor(dt_s, tau_s);
    if k <= 1.0 || !(since_first_s >= 0.0) {
        return k;
    }
    k.min(1.0 + since_first_s * since_first_s / (5.0 * tau_s * dt_s))
}

/// GNSS position noise covariance (NED) with the correlation factor `k`
/// ([`corr_variance_factor`]) applied across the track only:
/// R = S (t tᵀ + k (I − t tᵀ)) S, S = diag(σ_N, σ_E, σ_D), t the unit
/// along-track direction (trolley x axis) in NED.
///
/// Why across the track only: the white equivalent of a correlated error is
/// its power in the band where the filter weighs the GNSS against its own
/// prediction. Across the track the NHC carries the velocity, so the GNSS
/// only corrects slow errors (heading, gyro bias) below 1/(2πτ), where the
/// power is the low-frequency one, factor k. Along the track only the INS
/// (velocity random walk) and an odometer with its unmodelled scale error
/// compete with the GNSS, up to ~0.02 Hz, where a Gauss–Markov error of
/// τ ≥ 60 s has about the power the file's σ states as white (factor ~1;
/// docs/nav.md, "GNSS error correlation"). With k = 1 this is diag(σ²).
pub fn cross_track_corr_r(
    std_ned_m: &Vector3<f64>,
    along_n: &Vector3<f64>,
    k: f64,
) -> Matrix3<f64> {
    let t = along_n.normalize();
    let a = t * t.transpose() + (Matrix3::identity() - t * t.transpose()) * k;
    let s = Matrix3::from_diagonal(std_ned_m);
    let r = s * a * s;
    // exactly symmetric
    (r + r.transpose()) * 0.5
}

/// Position measurement (eq. 19): z = D_R(r̂_GNSS − r_meas) (NED, m),
/// H: I at δr, (C_bⁿ l ×) at φ. `std_ned_m` is the fix's 1σ.
pub fn position(
    pva: &Pva,
    lever_b: &Vector3<f64>,
    meas_blh: &Vector3<f64>,
    std_ned_m: &Vector3<f64>,
) -> Linearized<3> {
    let ant = antenna_blh(pva, lever_b);
    let z = earth::dr_matrix(&pva.blh) * (ant - meas_blh);
    let mut h = SMatrix::<f64, 3, 21>::zeros();
    put3(&mut h, 0, P_ID, &Matrix3::identity(), &[0, 1, 2]);
    put3(
        &mut h,
        0,
        PHI_ID,
        &skew(&(pva.c_bn() * lever_b)),
        &[0, 1, 2],
    );
    let r = Matrix3::from_diagonal(&std_ned_m.component_mul(std_ned_m));
    Linearized { z, h, r }
}

/// Velocity measurement (eq. 19): z = v̂_GNSS − v_meas, H: I at δv,
/// (C_bⁿ(ω×l))× − (ω_in×)(C_bⁿl)× at φ, −C_bⁿ(l×) at δb_g, −C_bⁿ(l×)diag(ω) at δs_g.
pub fn velocity(
    pva: &Pva,
    lever_b: &Vector3<f64>,
    omega_ib_b: &Vector3<f64>,
    meas_vel_n: &Vector3<f64>,
    std_ned_mps: &Vector3<f64>,
) -> Linearized<3> {
    let c = pva.c_bn();
    let w_in = w_in_n(pva);
    let z: SVector<f64, 3> = antenna_vel(pva, lever_b, omega_ib_b) - meas_vel_n;
    let mut h = SMatrix::<f64, 3, 21>::zeros();
    put3(&mut h, 0, V_ID, &Matrix3::identity(), &[0, 1, 2]);
    let hphi = skew(&(c * omega_ib_b.cross(lever_b))) - skew(&w_in) * skew(&(c * lever_b));
    put3(&mut h, 0, PHI_ID, &hphi, &[0, 1, 2]);
    let hbg = -c * skew(lever_b);
    put3(&mut h, 0, BG_ID, &hbg, &[0, 1, 2]);
    put3(
        &mut h,
        0,
        SG_ID,
        &(hbg * Matrix3::from_diagonal(omega_ib_b)),
        &[0, 1, 2],
    );
    let r = Matrix3::from_diagonal(&std_ned_mps.component_mul(std_ned_mps));
    Linearized { z, h, r }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::mech::{compensate, ImuInc};
    use crate::nav::updates::testutil::*;

    #[test]
    fn corr_variance_factor_matches_the_variance_of_the_mean() {
        // independent derivation: the exact variance of the mean of N samples
        // of an AR(1) sequence, (1/N²) Σ_i Σ_j ρ^|i−j|, times N, tends to
        // (1 + ρ)/(1 − ρ) with a relative error O(τ/(NΔt)).
        for (dt, tau) in [(1.0, 120.0), (1.0, 300.0), (0.2, 60.0), (1.0, 2.0)] {
            let rho = f64::exp(-dt / tau);
            let n = 200_000usize;
            // Σ_i Σ_j ρ^|i−j| = N + 2 Σ_{k=1}^{N−1} (N − k) ρ^k
            let mut s = n as f64;
            let mut rk = 1.0;
            for k in 1..n {
                rk *= rho;
                s += 2.0 * (n - k) as f64 * rk;
            }
            let k_exact = s / n as f64;
            let k = corr_variance_factor(dt, tau);
            assert!(
                (k - k_exact).abs() / k_exact < 5e-3,
                "dt {dt} tau {tau}: {k} vs {k_exact}"
            );
            // and the small-Δt form 2τ/Δt
            if dt / tau < 0.01 {
                assert!((k / (2.0 * tau / dt) - 1.0).abs() < 1e-4, "{k}");
            }
        }
        // white, no previous fix, a gap much longer than τ
        assert_eq!(corr_variance_factor(1.0, 0.0), 1.0);
        assert_eq!(corr_variance_factor(0.0, 120.0), 1.0);
        assert_eq!(corr_variance_factor(f64::INFINITY, 120.0), 1.0);
        assert!((corr_variance_factor(3600.0, 120.0) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn corr_variance_factor_ramped_limits() {
        // T = 0: white; T = 60 s, tau 60 s, dt 1 s: 1 + 3600/300 = 13;
        // long baselines: the full factor (1+rho)/(1-rho)
        assert_eq!(corr_variance_factor_ramped(1.0, 60.0, 0.0), 1.0);
        assert!((corr_variance_factor_ramped(1.0, 60.0, 60.0) - 13.0).abs() < 1e-12);
        let full = corr_variance_factor(1.0, 60.0);
        assert_eq!(corr_variance_factor_ramped(1.0, 60.0, 1e4), full);
        // white model and first fix untouched
        assert_eq!(corr_variance_factor_ramped(1.0, 0.0, 100.0), 1.0);
        assert_eq!(corr_variance_factor_ramped(f64::INFINITY, 60.0, 100.0), 1.0);
        // the slope-variance ratio T²/(5τΔt) from its two closed forms:
        // random walk 6q/(5T) with q = 2σ²/τ, white 12σ²Δt/T³
        let (sig, tau, dt, t): (f64, f64, f64, f64) = (0.007, 120.0, 1.0, 90.0);
        let q = 2.0 * sig * sig / tau;
        let ratio = (6.0 * q / (5.0 * t)) / (12.0 * sig * sig * dt / t.powi(3));
        assert!((ratio - t * t / (5.0 * tau * dt)).abs() < 1e-9 * ratio);
    }

    #[test]
    fn cross_track_corr_r_closed_forms() {
        let k = 200.0;
        // along north: only E and D inflated
        let s = Vector3::new(0.007, 0.008, 0.014);
        let r = cross_track_corr_r(&s, &Vector3::new(2.0, 0.0, 0.0), k);
        let want =
            Matrix3::from_diagonal(&Vector3::new(s[0] * s[0], k * s[1] * s[1], k * s[2] * s[2]));
        assert!((r - want).abs().max() < 1e-15, "{r}");
        // equal σ, along-track at 30° heading with a 10 per mille grade: t is
        // an eigenvector with σ², every direction across it has kσ²
        let sig = 0.01;
        let (psi, g) = (30f64.to_radians(), 0.01f64.atan());
        let t = Vector3::new(psi.cos() * g.cos(), psi.sin() * g.cos(), -g.sin());
        let r = cross_track_corr_r(&Vector3::repeat(sig), &(t * 3.0), k);
        assert!((r * t - t * sig * sig).norm() < 1e-16);
        let u = t.cross(&Vector3::z()).normalize();
        let w = t.cross(&u);
        for v in [u, w] {
            assert!((r * v - v * k * sig * sig).norm() < 1e-15);
        }
        // k = 1: the file's diagonal
        let r1 = cross_track_corr_r(&s, &t, 1.0);
        let d = Matrix3::from_diagonal(&s.component_mul(&s));
        assert!((r1 - d).abs().max() < 1e-18);
        // positive definite
        assert!(r.cholesky().is_some());
    }

    #[test]
    fn position_jacobian_numeric() {
        let est = nominal();
        let lever = Vector3::new(0.3, -0.2, -1.1);
        let meas = antenna_blh(&est.pva, &lever) + Vector3::new(1e-8, -1e-8, 0.01);
        let s = Vector3::new(0.01, 0.01, 0.02);
        let lin = position(&est.pva, &lever, &meas, &s);
        let num = numeric_h(&est, &|n| position(&n.pva, &lever, &meas, &s).z);
        assert_close(&lin.h, &num, 1e-4);
    }

    #[test]
    fn velocity_jacobian_numeric() {
        let est = nominal();
        let lever = Vector3::new(0.3, -0.2, -1.1);
        let dt = 0.005;
        let raw = ImuInc {
            t_s: 0.0,
            dt_s: dt,
            dtheta: Vector3::new(0.2, -0.3, 0.5) * dt,
            dvel: Vector3::new(0.1, 0.2, -9.8) * dt,
        };
        let w = |n: &crate::nav::state::Nominal| compensate(&raw, &n.imu_err).dtheta / dt;
        let meas = Vector3::new(2.0, -2.0, 0.0);
        let s = Vector3::new(0.01, 0.01, 0.02);
        let lin = velocity(&est.pva, &lever, &w(&est), &meas, &s);
        let num = numeric_h(&est, &|n| velocity(&n.pva, &lever, &w(n), &meas, &s).z);
        // 1e-3: the models use δω = δb + diag(ω)δs; the compensation divides by
        // (1 + s) with s ≈ 2e-4 here, a relative difference of that size.
        assert_close(&lin.h, &num, 1e-3);
    }
}
