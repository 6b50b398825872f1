//! Odometer forward speed (signed: negative when the trolley is pulled back):
//! z = v̂ᵛ_x − v_odo at the wheel point, Jacobian row x of eq. 20's linearisation.

use nalgebra::{Matrix3, SMatrix, Vector1, Vector3};

use super::nhc::{wheel_vel_jacobian, wheel_vel_v};
use super::Linearized;
use crate::nav::state::{Pva, N};

pub fn forward_speed(
    pva: &Pva,
    omega_ib_b: &Vector3<f64>,
    c_bv: &Matrix3<f64>,
    lever_b: &Vector3<f64>,
    speed_mps: f64,
    std_mps: f64,
) -> Linearized<1> {
    let v = wheel_vel_v(pva, omega_ib_b, c_bv, lever_b);
    let hf = wheel_vel_jacobian(pva, omega_ib_b, c_bv, lever_b);
    let mut h = SMatrix::<f64, 1, N>::zeros();
    for j in 0..N {
        h[(0, j)] = hf[(0, j)];
    }
    Linearized {
        z: Vector1::new(v[0] - speed_mps),
        h,
        r: SMatrix::<f64, 1, 1>::new(std_mps * std_mps),
    }
}

/// Variance multiplier for an odometer speed whose error is partly a
/// constant scale error (the 21 states have no odometer scale): the speed's
/// variance s² = σ² + b² (σ the white std, b = σ_ε|v| the scale part,
/// c = b²/s²). A constant error does not average: the mean of N samples has
/// the variance b², a white model b²/N (factor N), and a filter weighting
/// the samples geometrically with gain g gets b², a white model g b²/(2 − g)
/// (factor (2 − g)/g, `gnss::window_corr_factor` at ρ = 1). With
/// g = p/(p + m s²) (p = HPHᵀ, the predicted speed's variance) the factor is
/// 1 + 2 m s²/p, so m = (1 − c) + c·min(1 + 2 m s²/p, N); its smallest fixed
/// point is m = 1/(1 − 2 c s²/p) when 2 c s²/p < 1 and that stays within N,
/// else (1 − c) + c N: once the filter knows the speed better than the scale
/// error, the odometer can only bound it, with the weight of one sample
/// against the N it has seen. Returns 1 for c = 0 or n_samples ≤ 1.
pub fn scale_error_multiplier(p_pred: f64, s2: f64, c: f64, n_samples: f64) -> f64 {
    if !(c > 0.0 && s2 > 0.0 && n_samples > 1.0) {
        return 1.0;
    }
    let c = c.min(1.0);
    let cap = (1.0 - c) + c * n_samples;
    let slope = if p_pred > 0.0 {
        2.0 * c * s2 / p_pred
    } else {
        f64::INFINITY
    };
    if slope < 1.0 {
        let m = 1.0 / (1.0 - slope);
        // the linear branch holds while 1 + 2 m s²/p ≤ N
        if 1.0 + 2.0 * m * s2 / p_pred <= n_samples {
            return m;
        }
    }
    cap
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::mech::{compensate, ImuInc};
    use crate::nav::updates::nhc::c_bv;
    use crate::nav::updates::testutil::*;

    #[test]
    fn scale_error_multiplier_closed_forms() {
        // the linear branch is the fixed point of m = (1−c) + c·(2−g)/g, g = p/(p + m s²)
        let (p, s2, c) = (4e-4, 1e-4, 0.3);
        let m = scale_error_multiplier(p, s2, c, 1e9);
        let g = p / (p + m * s2);
        let want = (1.0 - c) + c * (2.0 - g) / g;
        assert!((m - want).abs() < 1e-9 * m, "{m} vs {want}");
        // and (2−g)/g is the constant's factor: b² / (g² b² Σ (1−g)^2i) = (2−g)/g
        let sum: f64 = (0..100_000).map(|i| (1.0 - g).powi(2 * i)).sum();
        assert!(((2.0 - g) / g - 1.0 / (g * g * sum)).abs() < 1e-9);
        // no fixed point (the filter knows the speed better than b): the cap (1−c) + cN
        let m = scale_error_multiplier(1e-8, 1e-4, 0.05, 400.0);
        assert!((m - (0.95 + 0.05 * 400.0)).abs() < 1e-12, "{m}");
        // the linear branch within N (its factor 1 + 2ms²/p = 1.588 ≤ 2) …
        let m = scale_error_multiplier(4e-4, 1e-4, 0.3, 2.0);
        assert!((m - 1.0 / 0.85).abs() < 1e-12, "{m}");
        // … and beyond it (N = 1.5): the cap, itself a fixed point of the min
        let m = scale_error_multiplier(4e-4, 1e-4, 0.3, 1.5);
        assert!((m - (0.7 + 0.3 * 1.5)).abs() < 1e-12, "{m}");
        assert!(1.0 + 2.0 * m * 1e-4 / 4e-4 > 1.5);
        // white odometer, first sample: 1
        assert_eq!(scale_error_multiplier(1e-8, 1e-4, 0.0, 1e6), 1.0);
        assert_eq!(scale_error_multiplier(1e-8, 1e-4, 0.5, 1.0), 1.0);
    }

    #[test]
    fn odo_jacobian_numeric() {
        let est = nominal();
        let dt = 0.005;
        let raw = ImuInc {
            t_s: 0.0,
            dt_s: dt,
            dtheta: Vector3::new(0.2, -0.3, 0.5) * dt,
            dvel: Vector3::new(0.1, 0.2, -9.8) * dt,
        };
        let cbv = c_bv(&Vector3::new(0.01, -0.02, 0.03));
        let l = Vector3::new(0.1, 0.4, 0.5);
        let w = |n: &crate::nav::state::Nominal| compensate(&raw, &n.imu_err).dtheta / dt;
        let lin = forward_speed(&est.pva, &w(&est), &cbv, &l, 2.9, 0.05);
        let num = numeric_h(&est, &|n| {
            forward_speed(&n.pva, &w(n), &cbv, &l, 2.9, 0.05).z
        });
        // 1e-3: the models use δω = δb + diag(ω)δs; the compensation divides by
        // (1 + s) with s ≈ 2e-4 here, a relative difference of that size.
        assert_close(&lin.h, &num, 1e-3);
    }
}
