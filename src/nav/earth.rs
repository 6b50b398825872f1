//! WGS84 Earth model: radii of curvature, normal gravity, Earth and transport
//! rates, geodetic ↔ ECEF, and the n-frame ↔ e-frame rotation (KF-GINS
//! `earth.h`, written out element by element).
//!
//! Conventions: navigation frame n = local-level north-east-down; geodetic
//! position as `Vector3(lat_rad, lon_rad, h_m)`.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// WGS84 semi-major axis, m.
pub const WGS84_A_M: f64 = 6_378_137.0;
/// WGS84 flattening.
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;
/// WGS84 first eccentricity squared e² = f(2 − f).
pub const WGS84_E2: f64 = WGS84_F * (2.0 - WGS84_F);
/// WGS84 semi-minor axis, m.
pub const WGS84_B_M: f64 = WGS84_A_M * (1.0 - WGS84_F);
/// Earth rotation rate ω_ie, rad/s.
pub const WGS84_WIE_RADPS: f64 = 7.292_115_146_7e-5;

/// Normal gravity magnitude at latitude `lat_rad` and ellipsoidal height `h_m`,
/// m/s² (the formula used by KF-GINS, with the height terms):
/// γ0 = 9.7803267715 (1 + 0.0052790414 sin²φ + 0.0000232718 sin⁴φ),
/// γ = γ0 − (3.087691089e-6 − 4.397731e-9 sin²φ) h + 0.721e-12 h².
#[inline]
pub fn gravity_mps2(lat_rad: f64, h_m: f64) -> f64 {
    let sin2 = lat_rad.sin().powi(2);
    let g0 = 9.780_326_771_5 * (1.0 + 0.005_279_041_4 * sin2 + 0.000_023_271_8 * sin2 * sin2);
    g0 - (3.087_691_089e-6 - 4.397_731e-9 * sin2) * h_m + 0.721e-12 * h_m * h_m
}

/// Normal gravity vector in n (NED): [0, 0, γ].
#[inline]
pub fn gravity_n(lat_rad: f64, h_m: f64) -> Vector3<f64> {
    Vector3::new(0.0, 0.0, gravity_mps2(lat_rad, h_m))
}

/// Radii of curvature (R_M meridian, R_N prime vertical), m.
#[inline]
pub fn radii_m(lat_rad: f64) -> (f64, f64) {
    let s = lat_rad.sin();
    let tmp = 1.0 - WGS84_E2 * s * s;
    let sqrt_tmp = tmp.sqrt();
    let rm = WGS84_A_M * (1.0 - WGS84_E2) / (sqrt_tmp * tmp);
    let rn = WGS84_A_M / sqrt_tmp;
    (rm, rn)
}

/// Earth rate in n: ω_ie^n = [ω cos φ, 0, −ω sin φ], rad/s.
#[inline]
pub fn wie_n(lat_rad: f64) -> Vector3<f64> {
    Vector3::new(
        WGS84_WIE_RADPS * lat_rad.cos(),
        0.0,
        -WGS84_WIE_RADPS * lat_rad.sin(),
    )
}

/// Transport rate ω_en^n = [v_E/(R_N+h), −v_N/(R_M+h), −v_E tan φ/(R_N+h)], rad/s.
#[inline]
pub fn wen_n(lat_rad: f64, h_m: f64, vel_ned_mps: &Vector3<f64>, rm: f64, rn: f64) -> Vector3<f64> {
    Vector3::new(
        vel_ned_mps[1] / (rn + h_m),
        -vel_ned_mps[0] / (rm + h_m),
        -vel_ned_mps[1] * lat_rad.tan() / (rn + h_m),
    )
}

/// D_R = diag(R_M + h, (R_N + h) cos φ, −1): maps a (lat, lon, h) difference to
/// a local NED displacement, m.
#[inline]
pub fn dr_matrix(blh: &Vector3<f64>) -> Matrix3<f64> {
    let (rm, rn) = radii_m(blh[0]);
    Matrix3::from_diagonal(&Vector3::new(
        rm + blh[2],
        (rn + blh[2]) * blh[0].cos(),
        -1.0,
    ))
}

/// D_R⁻¹ (paper eq. 18): maps a local NED displacement to (Δlat, Δlon, Δh).
#[inline]
pub fn dr_inv_matrix(blh: &Vector3<f64>) -> Matrix3<f64> {
    let (rm, rn) = radii_m(blh[0]);
    Matrix3::from_diagonal(&Vector3::new(
        1.0 / (rm + blh[2]),
        1.0 / ((rn + blh[2]) * blh[0].cos()),
        -1.0,
    ))
}

/// Geodetic (lat, lon, h) → ECEF, m.
pub fn blh_to_ecef(blh: &Vector3<f64>) -> Vector3<f64> {
    let (slat, clat) = blh[0].sin_cos();
    let (slon, clon) = blh[1].sin_cos();
    let rn = WGS84_A_M / (1.0 - WGS84_E2 * slat * slat).sqrt();
    Vector3::new(
        (rn + blh[2]) * clat * clon,
        (rn + blh[2]) * clat * slon,
        (rn * (1.0 - WGS84_E2) + blh[2]) * slat,
    )
}

/// ECEF → geodetic (lat, lon, h), iterated to machine precision.
pub fn ecef_to_blh(xyz: &Vector3<f64>) -> Vector3<f64> {
    let p = (xyz[0] * xyz[0] + xyz[1] * xyz[1]).sqrt();
    let lon = xyz[1].atan2(xyz[0]);
    // Bowring initial guess then Newton-like fixed point iterations.
    let mut lat = xyz[2].atan2(p * (1.0 - WGS84_E2));
    for _ in 0..10 {
        let s = lat.sin();
        let rn = WGS84_A_M / (1.0 - WGS84_E2 * s * s).sqrt();
        let h = p / lat.cos() - rn;
        let new_lat = xyz[2].atan2(p * (1.0 - WGS84_E2 * rn / (rn + h)));
        if (new_lat - lat).abs() < 1e-15 {
            lat = new_lat;
            break;
        }
        lat = new_lat;
    }
    // final h with the converged latitude (robust near the poles)
    let (s, c) = lat.sin_cos();
    let rn = WGS84_A_M / (1.0 - WGS84_E2 * s * s).sqrt();
    let h = if c.abs() > 1e-3 {
        p / c - rn
    } else {
        xyz[2] / s - rn * (1.0 - WGS84_E2)
    };
    Vector3::new(lat, lon, h)
}

/// Rotation matrix C_n^e (n = NED at (lat, lon) → e = ECEF).
pub fn cne(lat_rad: f64, lon_rad: f64) -> Matrix3<f64> {
    let (slat, clat) = lat_rad.sin_cos();
    let (slon, clon) = lon_rad.sin_cos();
    Matrix3::new(
        -slat * clon,
        -slon,
        -clat * clon,
        -slat * slon,
        clon,
        -clat * slon,
        clat,
        0.0,
        -slat,
    )
}

/// Quaternion q_n^e of [`cne`]:
/// q = [cos(−π/4−φ/2)cos(λ/2), −sin(−π/4−φ/2)sin(λ/2), sin(−π/4−φ/2)cos(λ/2), cos(−π/4−φ/2)sin(λ/2)].
pub fn qne(lat_rad: f64, lon_rad: f64) -> UnitQuaternion<f64> {
    let c_lat = (-std::f64::consts::FRAC_PI_4 - lat_rad / 2.0).cos();
    let s_lat = (-std::f64::consts::FRAC_PI_4 - lat_rad / 2.0).sin();
    let c_lon = (lon_rad / 2.0).cos();
    let s_lon = (lon_rad / 2.0).sin();
    UnitQuaternion::new_unchecked(Quaternion::new(
        c_lat * c_lon,
        -s_lat * s_lon,
        s_lat * c_lon,
        c_lat * s_lon,
    ))
}

/// (lat, lon) from q_n^e (inverse of [`qne`]).
pub fn latlon_from_qne(q: &UnitQuaternion<f64>) -> (f64, f64) {
    let (w, y, z) = (q.w, q.j, q.k);
    let lat = -2.0 * (y.atan2(w)) - std::f64::consts::FRAC_PI_2;
    let lon = 2.0 * z.atan2(w);
    (lat, lon)
}

/// Local NED offset of `blh` relative to `origin` through ECEF (exact), m.
pub fn ned_offset_m(origin: &Vector3<f64>, blh: &Vector3<f64>) -> Vector3<f64> {
    let d = blh_to_ecef(blh) - blh_to_ecef(origin);
    cne(origin[0], origin[1]).transpose() * d
}

/// Geodetic position of a NED offset from `origin` (exact inverse of [`ned_offset_m`]).
pub fn blh_from_ned_offset(origin: &Vector3<f64>, ned_m: &Vector3<f64>) -> Vector3<f64> {
    ecef_to_blh(&(blh_to_ecef(origin) + cne(origin[0], origin[1]) * ned_m))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn gravity_known_values() {
        // Equator and pole on the ellipsoid: the Somigliana-type series gives
        // γ_e = 9.7803267715 and γ_p = 9.7803267715·(1+0.0052790414+0.0000232718).
        assert!((gravity_mps2(0.0, 0.0) - 9.780_326_771_5).abs() < 1e-12);
        let gp = 9.780_326_771_5 * (1.0 + 0.005_279_041_4 + 0.000_023_271_8);
        assert!((gravity_mps2(PI / 2.0, 0.0) - gp).abs() < 1e-12);
        assert!((gp - 9.832_186).abs() < 1e-5, "polar gravity {gp}");
        // free-air gradient ≈ 3.086e-6 /s² per metre
        let dg = gravity_mps2(0.5, 0.0) - gravity_mps2(0.5, 100.0);
        assert!((dg / 100.0 - 3.08e-6).abs() < 0.02e-6);
    }

    #[test]
    fn radii_closed_forms() {
        let (rm, rn) = radii_m(0.0);
        assert!((rn - WGS84_A_M).abs() < 1e-9);
        assert!((rm - WGS84_A_M * (1.0 - WGS84_E2)).abs() < 1e-9);
        let (rm, rn) = radii_m(PI / 2.0);
        // at the pole both equal a²/b
        let c = WGS84_A_M * WGS84_A_M / WGS84_B_M;
        assert!((rm - c).abs() < 1e-6 && (rn - c).abs() < 1e-6);
    }

    #[test]
    fn ecef_roundtrip() {
        for &(lat, lon, h) in &[
            (0.5, 1.9, 30.0),
            (-0.3, -2.0, -50.0),
            (1.5, 0.1, 8000.0),
            (0.0, 0.0, 0.0),
        ] {
            let blh = Vector3::new(lat, lon, h);
            let b2 = ecef_to_blh(&blh_to_ecef(&blh));
            assert!(
                (b2[0] - lat).abs() < 1e-13
                    && (b2[1] - lon).abs() < 1e-13
                    && (b2[2] - h).abs() < 1e-6
            );
        }
    }

    #[test]
    fn qne_matches_cne_and_inverts() {
        let (lat, lon) = (0.52, 1.98);
        let q = qne(lat, lon);
        let c = q.to_rotation_matrix().into_inner();
        assert!((c - cne(lat, lon)).norm() < 1e-14);
        let (lat2, lon2) = latlon_from_qne(&q);
        assert!((lat2 - lat).abs() < 1e-14 && (lon2 - lon).abs() < 1e-14);
    }

    #[test]
    fn dr_matches_ecef_for_small_offsets() {
        let o = Vector3::new(0.53, 1.99, 25.0);
        let dblh = Vector3::new(1e-7, -2e-7, 0.3);
        let ned = ned_offset_m(&o, &(o + dblh));
        let approx = dr_matrix(&o) * dblh;
        assert!((ned - approx).norm() < 1e-4, "{ned} vs {approx}");
        let back = blh_from_ned_offset(&o, &ned);
        assert!((back - (o + dblh)).norm() < 1e-9);
    }

    #[test]
    fn transport_rate_closed_form() {
        let (rm, rn) = radii_m(0.0);
        // eastward at the equator: ω_en = [v/(R_N+h), 0, 0]
        let w = wen_n(0.0, 0.0, &Vector3::new(0.0, 3.0, 0.0), rm, rn);
        assert!((w[0] - 3.0 / rn).abs() < 1e-18 && w[1] == 0.0 && w[2].abs() < 1e-20);
        let wie = wie_n(0.0);
        assert!((wie.norm() - WGS84_WIE_RADPS).abs() < 1e-20);
    }
}
