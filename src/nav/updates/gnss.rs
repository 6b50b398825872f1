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
