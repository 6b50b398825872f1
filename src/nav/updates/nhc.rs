//! Non-holonomic constraints (paper eq. 20–22) with the wheel lever arm and
//! the IMU-to-vehicle mounting C_bᵛ. Holds in both travel directions (the
//! trolley is pulled back without turning on return passes): only the
//! lateral and vertical wheel velocities are constrained.

use nalgebra::{Matrix3, SMatrix, Vector2, Vector3};

use super::gnss::w_in_n;
use super::Linearized;
use crate::nav::rotation::skew;
use crate::nav::state::{Pva, BG_ID, N, PHI_ID, SG_ID, V_ID};

/// C_bᵛ from the mounting angles (roll, pitch, yaw of the IMU body frame
/// w.r.t. the trolley frame, same ZYX convention as the attitude):
/// vᵛ = C_bᵛ vᵇ with C_bᵛ = euler_to_dcm(angles).
pub fn c_bv(install_angle_rad: &Vector3<f64>) -> Matrix3<f64> {
    crate::nav::rotation::euler_to_dcm(install_angle_rad)
}

/// Wheel-point velocity in the vehicle frame (eq. 20):
/// vᵛ = C_bᵛ C_nᵇ vⁿ + C_bᵛ (ω_nbᵇ×) l_wheel, ω_nbᵇ = ω_ibᵇ − C_nᵇ ω_inⁿ.
pub fn wheel_vel_v(
    pva: &Pva,
    omega_ib_b: &Vector3<f64>,
    c_bv: &Matrix3<f64>,
    lever_b: &Vector3<f64>,
) -> Vector3<f64> {
    let c_nb = pva.c_bn().transpose();
    let w_nb = omega_ib_b - c_nb * w_in_n(pva);
    c_bv * (c_nb * pva.vel_n + w_nb.cross(lever_b))
}

/// Full 3×21 Jacobian of [`wheel_vel_v`] (rows x, y, z of the vehicle frame):
/// δv: C_bᵛC_nᵇ; φ: −C_bᵛC_nᵇ(vⁿ×) − C_bᵛ(l×)C_nᵇ(ω_inⁿ×); δb_g: −C_bᵛ(l×);
/// δs_g: −C_bᵛ(l×)diag(ω). (Eq. 22 without the small ω_in term.)
pub fn wheel_vel_jacobian(
    pva: &Pva,
    omega_ib_b: &Vector3<f64>,
    c_bv: &Matrix3<f64>,
    lever_b: &Vector3<f64>,
) -> SMatrix<f64, 3, N> {
    let c_nb = pva.c_bn().transpose();
    let mut h = SMatrix::<f64, 3, N>::zeros();
    let hv = c_bv * c_nb;
    let hphi = -c_bv * c_nb * skew(&pva.vel_n) - c_bv * skew(lever_b) * c_nb * skew(&w_in_n(pva));
    let hbg = -c_bv * skew(lever_b);
    let hsg = hbg * Matrix3::from_diagonal(omega_ib_b);
    for i in 0..3 {
        for j in 0..3 {
            h[(i, V_ID + j)] = hv[(i, j)];
            h[(i, PHI_ID + j)] = hphi[(i, j)];
            h[(i, BG_ID + j)] = hbg[(i, j)];
            h[(i, SG_ID + j)] = hsg[(i, j)];
        }
    }
    h
}

/// NHC measurement: z = [v̂ᵛ_y − 0, v̂ᵛ_z − 0], R = diag(std²).
pub fn nhc(
    pva: &Pva,
    omega_ib_b: &Vector3<f64>,
    c_bv: &Matrix3<f64>,
    lever_b: &Vector3<f64>,
    std_mps: &[f64; 2],
) -> Linearized<2> {
    let v = wheel_vel_v(pva, omega_ib_b, c_bv, lever_b);
    let hf = wheel_vel_jacobian(pva, omega_ib_b, c_bv, lever_b);
    let mut h = SMatrix::<f64, 2, N>::zeros();
    for j in 0..N {
        h[(0, j)] = hf[(1, j)];
        h[(1, j)] = hf[(2, j)];
    }
    let r =
        SMatrix::<f64, 2, 2>::from_diagonal(&Vector2::new(std_mps[0].powi(2), std_mps[1].powi(2)));
    Linearized {
        z: Vector2::new(v[1], v[2]),
        h,
        r,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::mech::{compensate, ImuInc};
    use crate::nav::state::Nominal;
    use crate::nav::updates::testutil::*;

    fn setup() -> (Nominal, ImuInc, Matrix3<f64>, Vector3<f64>) {
        let est = nominal();
        let dt = 0.005;
        let raw = ImuInc {
            t_s: 0.0,
            dt_s: dt,
            dtheta: Vector3::new(0.2, -0.3, 0.5) * dt,
            dvel: Vector3::new(0.1, 0.2, -9.8) * dt,
        };
        (
            est,
            raw,
            c_bv(&Vector3::new(0.01, -0.02, 0.03)),
            Vector3::new(0.1, 0.4, 0.5),
        )
    }

    #[test]
    fn nhc_jacobian_numeric() {
        let (est, raw, cbv, l) = setup();
        let w = |n: &Nominal| compensate(&raw, &n.imu_err).dtheta / raw.dt_s;
        let lin = nhc(&est.pva, &w(&est), &cbv, &l, &[0.01, 0.01]);
        let num = numeric_h(&est, &|n| nhc(&n.pva, &w(n), &cbv, &l, &[0.01, 0.01]).z);
        // δr enters only through ω_in (1e-7 relative): checked with the absolute floor
        // 1e-3: the models use δω = δb + diag(ω)δs; the compensation divides by
        // (1 + s) with s ≈ 2e-4 here, a relative difference of that size.
        assert_close(&lin.h, &num, 1e-3);
    }

    #[test]
    fn reversing_trolley_satisfies_nhc() {
        // body aligned with the trolley, moving backwards along the body x axis
        let (mut est, _, _, l) = setup();
        let cbv = Matrix3::identity();
        est.pva.vel_n = est.pva.c_bn() * Vector3::new(-3.0, 0.0, 0.0);
        let w = est.pva.c_bn().transpose() * w_in_n(&est.pva); // no rotation w.r.t. n
        let v = wheel_vel_v(&est.pva, &w, &cbv, &l);
        assert!(
            (v[0] + 3.0).abs() < 1e-12 && v[1].abs() < 1e-12 && v[2].abs() < 1e-12,
            "{v}"
        );
    }
}
