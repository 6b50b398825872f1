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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::mech::{compensate, ImuInc};
    use crate::nav::updates::nhc::c_bv;
    use crate::nav::updates::testutil::*;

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
