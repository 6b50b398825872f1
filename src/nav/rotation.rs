//! Attitude helpers (KF-GINS `rotation.h`): Euler ↔ DCM ↔ quaternion,
//! rotation vectors, skew matrices. Euler angles are roll, pitch, yaw
//! (ZYX), body front-right-down w.r.t. NED: C_b^n = R_z(ψ) R_y(θ) R_x(φ).

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// Skew-symmetric matrix (v×).
#[inline]
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v[2], v[1], v[2], 0.0, -v[0], -v[1], v[0], 0.0)
}

/// C_b^n from (roll, pitch, yaw), written element by element.
pub fn euler_to_dcm(rpy_rad: &Vector3<f64>) -> Matrix3<f64> {
    let (sr, cr) = rpy_rad[0].sin_cos();
    let (sp, cp) = rpy_rad[1].sin_cos();
    let (sy, cy) = rpy_rad[2].sin_cos();
    Matrix3::new(
        cp * cy,
        -cr * sy + sr * sp * cy,
        sr * sy + cr * sp * cy,
        cp * sy,
        cr * cy + sr * sp * sy,
        -sr * cy + cr * sp * sy,
        -sp,
        sr * cp,
        cr * cp,
    )
}

/// (roll, pitch, yaw) from C_b^n; yaw in (−π, π].
pub fn dcm_to_euler(c: &Matrix3<f64>) -> Vector3<f64> {
    let pitch = (-c[(2, 0)]).atan2((c[(2, 1)].powi(2) + c[(2, 2)].powi(2)).sqrt());
    let roll = c[(2, 1)].atan2(c[(2, 2)]);
    let yaw = c[(1, 0)].atan2(c[(0, 0)]);
    Vector3::new(roll, pitch, yaw)
}

/// q_b^n from (roll, pitch, yaw).
pub fn euler_to_quat(rpy_rad: &Vector3<f64>) -> UnitQuaternion<f64> {
    let (sr, cr) = (rpy_rad[0] / 2.0).sin_cos();
    let (sp, cp) = (rpy_rad[1] / 2.0).sin_cos();
    let (sy, cy) = (rpy_rad[2] / 2.0).sin_cos();
    UnitQuaternion::new_normalize(Quaternion::new(
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ))
}

/// (roll, pitch, yaw) from q_b^n.
pub fn quat_to_euler(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    dcm_to_euler(&q.to_rotation_matrix().into_inner())
}

/// Quaternion of a rotation vector φ: [cos(|φ|/2), sin(|φ|/2) φ/|φ|], with a
/// series expansion for small angles (exact to double precision).
pub fn rotvec_to_quat(rv: &Vector3<f64>) -> UnitQuaternion<f64> {
    let a2 = rv.norm_squared();
    let a = a2.sqrt();
    let (c, s_over_a) = if a < 1e-4 {
        // cos(a/2) and sin(a/2)/a by Taylor series to O(a^6)
        (
            1.0 - a2 / 8.0 + a2 * a2 / 384.0,
            0.5 - a2 / 48.0 + a2 * a2 / 3840.0,
        )
    } else {
        ((a / 2.0).cos(), (a / 2.0).sin() / a)
    };
    UnitQuaternion::new_unchecked(Quaternion::new(
        c,
        s_over_a * rv[0],
        s_over_a * rv[1],
        s_over_a * rv[2],
    ))
}

/// Rotation vector of a unit quaternion (inverse of [`rotvec_to_quat`]).
pub fn quat_to_rotvec(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = if q.w < 0.0 {
        -q.into_inner()
    } else {
        q.into_inner()
    };
    let v = q.vector();
    let s = v.norm();
    if s < 1e-12 {
        return 2.0 * v.into_owned();
    }
    let a = 2.0 * s.atan2(q.w);
    v * (a / s)
}

/// Wrap an angle to (−π, π].
#[inline]
pub fn wrap_pi(a: f64) -> f64 {
    let mut x = a % (2.0 * std::f64::consts::PI);
    if x > std::f64::consts::PI {
        x -= 2.0 * std::f64::consts::PI;
    } else if x <= -std::f64::consts::PI {
        x += 2.0 * std::f64::consts::PI;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_dcm_quat_agree_with_nalgebra() {
        let e = Vector3::new(0.1, -0.2, 2.5);
        let c = euler_to_dcm(&e);
        let nq = UnitQuaternion::from_euler_angles(e[0], e[1], e[2]);
        assert!((c - nq.to_rotation_matrix().into_inner()).norm() < 1e-14);
        let q = euler_to_quat(&e);
        assert!((q.to_rotation_matrix().into_inner() - c).norm() < 1e-14);
        assert!((dcm_to_euler(&c) - e).norm() < 1e-14);
        assert!((quat_to_euler(&q) - e).norm() < 1e-14);
    }

    #[test]
    fn rotvec_roundtrip_and_small_angle() {
        for rv in [
            Vector3::new(0.3, -0.2, 0.1),
            Vector3::new(1e-6, 2e-7, -3e-6),
            Vector3::zeros(),
        ] {
            let q = rotvec_to_quat(&rv);
            let nq = UnitQuaternion::from_scaled_axis(rv);
            assert!((q.into_inner() - nq.into_inner()).norm() < 1e-15);
            assert!((quat_to_rotvec(&q) - rv).norm() < 1e-15);
        }
    }

    #[test]
    fn skew_is_cross_product() {
        let a = Vector3::new(1.0, 2.0, 3.0);
        let b = Vector3::new(-0.5, 4.0, 0.25);
        assert!((skew(&a) * b - a.cross(&b)).norm() < 1e-15);
    }

    #[test]
    fn wrap() {
        assert!((wrap_pi(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_pi(-0.5) + 0.5).abs() < 1e-15);
    }
}
