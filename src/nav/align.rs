//! Initial alignment: static accelerometer levelling + gyrocompassing
//! (navigation-grade gyros: the Earth rate must stand well above the gyro
//! bias), and heading from the GNSS track while moving.

use nalgebra::Vector3;

use crate::nav::earth;
use crate::nav::rotation::euler_to_dcm;

/// Roll and pitch from the mean specific force fᵇ of a stationary IMU
/// (fᵇ = C_nᵇ [0, 0, −g]): roll = atan2(−f_y, −f_z), pitch = atan2(f_x, √(f_y²+f_z²)).
pub fn level(f_b: &Vector3<f64>) -> (f64, f64) {
    let roll = (-f_b[1]).atan2(-f_b[2]);
    let pitch = f_b[0].atan2((f_b[1] * f_b[1] + f_b[2] * f_b[2]).sqrt());
    (roll, pitch)
}

/// Yaw from the mean angular rate ωᵇ of a stationary IMU, given roll and
/// pitch: the levelled rate ωʰ = R_y(θ)R_x(φ)ωᵇ equals R_z(ψ)ᵀ ω_ieⁿ, so
/// ψ = atan2(−ωʰ_y, ωʰ_x).
pub fn gyrocompass(w_b: &Vector3<f64>, roll: f64, pitch: f64) -> f64 {
    let c_level = euler_to_dcm(&Vector3::new(roll, pitch, 0.0));
    let wh = c_level * w_b;
    (-wh[1]).atan2(wh[0])
}

/// Static alignment from mean rates: (roll, pitch, yaw).
pub fn static_alignment(mean_f_b: &Vector3<f64>, mean_w_b: &Vector3<f64>) -> Vector3<f64> {
    let (r, p) = level(mean_f_b);
    Vector3::new(r, p, gyrocompass(mean_w_b, r, p))
}

/// Expected 1σ accuracy of a static alignment: levelling ≈ σ_ba/g, heading
/// ≈ σ_bg/(ω_ie cos φ) (rad).
pub fn static_alignment_std(
    acc_bias_mps2: f64,
    gyro_bias_radps: f64,
    lat_rad: f64,
) -> Vector3<f64> {
    let g = earth::gravity_mps2(lat_rad, 0.0);
    let lev = acc_bias_mps2 / g;
    let head = gyro_bias_radps / (earth::WGS84_WIE_RADPS * lat_rad.cos()).max(1e-9);
    Vector3::new(lev, lev, head)
}

/// Heading of the track from two positions (the vehicle moves forward from
/// `blh0` to `blh1`): atan2(ΔE, ΔN), rad; None if closer than `min_dist_m`.
pub fn track_heading(blh0: &Vector3<f64>, blh1: &Vector3<f64>, min_dist_m: f64) -> Option<f64> {
    let d = earth::ned_offset_m(blh0, blh1);
    let h = (d[0] * d[0] + d[1] * d[1]).sqrt();
    (h >= min_dist_m).then(|| d[1].atan2(d[0]))
}

/// Running mean of rates over a window (fixed size, no allocation).
#[derive(Debug, Clone, Copy, Default)]
pub struct MeanRates {
    pub sum_dtheta: Vector3<f64>,
    pub sum_dvel: Vector3<f64>,
    pub t_s: f64,
    pub n: u64,
}

impl MeanRates {
    pub fn add(&mut self, dtheta: &Vector3<f64>, dvel: &Vector3<f64>, dt_s: f64) {
        self.sum_dtheta += dtheta;
        self.sum_dvel += dvel;
        self.t_s += dt_s;
        self.n += 1;
    }
    pub fn mean(&self) -> Option<(Vector3<f64>, Vector3<f64>)> {
        (self.t_s > 0.0).then(|| (self.sum_dtheta / self.t_s, self.sum_dvel / self.t_s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::rotation::euler_to_dcm;

    #[test]
    fn static_alignment_recovers_attitude() {
        let lat = 0.6;
        for att in [
            Vector3::new(0.02, -0.03, 1.0),
            Vector3::new(-0.1, 0.05, -2.5),
            Vector3::new(0.0, 0.0, 3.0),
        ] {
            let cnb = euler_to_dcm(&att).transpose();
            let f = cnb * Vector3::new(0.0, 0.0, -earth::gravity_mps2(lat, 20.0));
            let w = cnb * earth::wie_n(lat);
            let a = static_alignment(&f, &w);
            assert!((a - att).norm() < 1e-10, "{a} vs {att}");
        }
        // heading error from a gyro bias: δψ ≈ b/(ω cos φ)
        let s = static_alignment_std(1e-4, 0.01f64.to_radians() / 3600.0, lat);
        assert!(
            (s[2] - 0.01 / 15.041 / lat.cos() * 1.0).abs() < 1e-3 * s[2] + 1e-4,
            "{}",
            s[2]
        );
    }

    #[test]
    fn track_heading_closed_form() {
        let o = Vector3::new(0.5, 2.0, 10.0);
        let p = earth::blh_from_ned_offset(&o, &Vector3::new(10.0, 10.0, 0.0));
        let h = track_heading(&o, &p, 1.0).unwrap();
        assert!((h - std::f64::consts::FRAC_PI_4).abs() < 1e-6);
        assert!(track_heading(&o, &o, 0.1).is_none());
    }
}
