//! Initial alignment: static accelerometer levelling + gyrocompassing
//! (navigation-grade gyros: the Earth rate must stand well above the gyro
//! bias), and heading from the GNSS track while moving.

use nalgebra::Vector3;

use crate::msg::{GnssFix, ImuSample};
use crate::nav::config::{AlignMode, FilterConfig};
use crate::nav::earth;
use crate::nav::rotation::{euler_to_dcm, euler_to_quat};
use crate::nav::state::Nominal;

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

/// In-motion alignment from the GNSS track, as a state machine fed in time
/// order (every fix with t ≤ t_imu before that IMU sample). It waits for two
/// consecutive fixes at least max(min_speed·Δt, 0.5 m) apart, assumes the
/// trolley moves forward, takes the yaw from the track between them, levels
/// with the IMU's mean specific force over a full 1 s window (the last one
/// while GNSS showed a standstill, if there was one: while moving, the
/// along-track acceleration would tilt the solution by a/g), puts the IMU
/// at the second fix minus the lever arm, and takes the velocity as the mean
/// over the last interval extrapolated to its end. Navigation starts at the
/// second fix. One implementation for `railnav process` (engine) and the
/// live `mech` stage, so both start from the same bits.
#[derive(Debug, Clone, Copy)]
pub struct TrackAligner {
    min_speed_mps: f64,
    template: Nominal,
    ant_lever_m: Vector3<f64>,
    first: Option<GnssFix>,
    window: MeanRates,
    last_window: MeanRates,
    /// Last complete IMU window while GNSS showed no motion (levelling).
    still: Option<MeanRates>,
    /// Previous fix-to-fix mean velocity (NED) and its mid time.
    prev_vel: Option<(Vector3<f64>, f64)>,
    /// Fixes consumed by the alignment (not used by the filter).
    pub fixes_used: u64,
    /// IMU samples consumed by the alignment (before navigation starts).
    pub imu_used: u64,
}

/// The result of [`TrackAligner::add_gnss`]: the initial nominal state and
/// the time navigation starts at.
#[derive(Debug, Clone, Copy)]
pub struct TrackAlignment {
    pub nominal: Nominal,
    pub t_start_s: f64,
    /// Whether a standstill window was available for levelling.
    pub levelled_at_standstill: bool,
}

impl TrackAligner {
    /// `template`: the configured initial state (IMU errors, and what the
    /// alignment does not determine); `ant_lever_m`: GNSS antenna lever arm,
    /// body frame.
    pub fn new(min_speed_mps: f64, template: Nominal, ant_lever_m: Vector3<f64>) -> Self {
        Self {
            min_speed_mps,
            template,
            ant_lever_m,
            first: None,
            window: MeanRates::default(),
            last_window: MeanRates::default(),
            still: None,
            prev_vel: None,
            fixes_used: 0,
            imu_used: 0,
        }
    }

    /// One raw IMU sample before the alignment.
    pub fn add_imu(&mut self, imu: &ImuSample) {
        self.imu_used += 1;
        self.window.add(
            &Vector3::from(imu.dtheta_rad),
            &Vector3::from(imu.dvel_mps),
            imu.dt_s,
        );
        if self.window.t_s >= 1.0 {
            self.last_window = self.window;
            self.window = MeanRates::default();
        }
    }

    /// One fix; `Some` when the alignment is done (navigation starts at the
    /// fix's time).
    pub fn add_gnss(&mut self, fix: &GnssFix) -> Option<TrackAlignment> {
        self.fixes_used += 1;
        let Some(first) = self.first else {
            self.first = Some(*fix);
            return None;
        };
        let b0 = Vector3::new(first.lat_rad, first.lon_rad, first.h_m);
        let b1 = Vector3::new(fix.lat_rad, fix.lon_rad, fix.h_m);
        let dt = fix.header.t_s - first.header.t_s;
        let min_d = (self.min_speed_mps * dt).max(0.5);
        let disp = earth::ned_offset_m(&b0, &b1);
        let vmean = if dt > 0.0 {
            disp / dt
        } else {
            Vector3::zeros()
        };
        let t_mid = 0.5 * (fix.header.t_s + first.header.t_s);
        match track_heading(&b0, &b1, min_d) {
            Some(yaw) if dt > 0.0 => {
                let w = self.still.unwrap_or(self.last_window);
                let (roll, pitch) = w.mean().map(|(_, f)| level(&f)).unwrap_or((0.0, 0.0));
                let mut init = self.template;
                init.pva.q_bn = euler_to_quat(&Vector3::new(roll, pitch, yaw));
                let lever = init.pva.c_bn() * self.ant_lever_m;
                init.pva.blh = b1 - earth::dr_inv_matrix(&b1) * lever;
                init.pva.vel_n = match self.prev_vel {
                    Some((v0, t0)) if t_mid > t0 => {
                        vmean + (vmean - v0) / (t_mid - t0) * (dt / 2.0)
                    }
                    _ => vmean,
                };
                init.pva.t_s = fix.header.t_s;
                Some(TrackAlignment {
                    nominal: init,
                    t_start_s: fix.header.t_s,
                    levelled_at_standstill: self.still.is_some(),
                })
            }
            _ => {
                // not moving enough: compare the next fix with this one, and
                // keep the last full IMU window for levelling
                self.first = Some(*fix);
                if dt > 0.0 && disp.norm() < 0.05 * dt && self.last_window.t_s >= 0.99 {
                    self.still = Some(self.last_window);
                }
                self.prev_vel = (dt > 0.0).then_some((vmean, t_mid));
                None
            }
        }
    }
}

/// Attitude of the GNSS-track alignment, 1σ floor (roll, pitch, yaw), rad:
/// levelling while pulling away (a/g with a ≈ 0.02 m/s²) and a heading from
/// two RTK fixes ≥ 0.5 m apart plus the IMU-to-track crab.
pub const TRACK_ALIGN_ATT_STD_RAD: [f64; 3] = [1.75e-3, 1.75e-3, 1.75e-2];
/// Velocity of the GNSS-track alignment (fix-to-fix mean, extrapolated
/// with the previous interval's acceleration), 1σ floor, m/s: pulling away
/// at ~1 m/s² the jerk within a 1 s interval leaves a few 0.1 m/s.
pub const TRACK_ALIGN_VEL_STD_MPS: f64 = 0.3;

/// The initial attitude and velocity std (rad, m/s) the filter starts with:
/// the configured values (KF-GINS `initattstd`, `initvelstd`), raised to
/// what the configured alignment delivers at best, so that a config written
/// for a known initial attitude does not make the filter over-trust an
/// aligned one. Static: levelling σ_ba/g, gyrocompassing σ_bg/(ω_ie cos φ)
/// ([`static_alignment_std`], with the configured initial bias std);
/// GNSS track: [`TRACK_ALIGN_ATT_STD_RAD`], [`TRACK_ALIGN_VEL_STD_MPS`].
pub fn initial_att_vel_std(cfg: &FilterConfig) -> ([f64; 3], [f64; 3]) {
    let i = &cfg.init;
    let (mut att, mut vel) = (i.att_std_rad, i.vel_std_ned_mps);
    match cfg.align {
        AlignMode::Config => {}
        AlignMode::Static { .. } => {
            let ba = i.acc_bias_std_mps2.iter().cloned().fold(0.0, f64::max);
            let bg = i.gyro_bias_std_radps.iter().cloned().fold(0.0, f64::max);
            let s = static_alignment_std(ba, bg, i.blh[0]);
            for k in 0..3 {
                att[k] = att[k].max(s[k]);
            }
        }
        AlignMode::GnssTrack { .. } => {
            for k in 0..3 {
                att[k] = att[k].max(TRACK_ALIGN_ATT_STD_RAD[k]);
                vel[k] = vel[k].max(TRACK_ALIGN_VEL_STD_MPS);
            }
        }
    }
    (att, vel)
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

    #[test]
    fn alignment_raises_the_initial_std_to_what_it_delivers() {
        let mut cfg = FilterConfig::default();
        cfg.init.att_std_rad = [1e-6; 3];
        cfg.init.vel_std_ned_mps = [1e-3; 3];
        cfg.init.blh = [0.6, 2.0, 10.0];
        cfg.init.acc_bias_std_mps2 = [1e-4, 2e-4, 1e-4];
        cfg.init.gyro_bias_std_radps = [1e-7; 3];
        assert_eq!(initial_att_vel_std(&cfg), ([1e-6; 3], [1e-3; 3]));
        cfg.align = AlignMode::Static { duration_s: 60.0 };
        let (att, vel) = initial_att_vel_std(&cfg);
        let g = earth::gravity_mps2(0.6, 0.0);
        assert!((att[0] - 2e-4 / g).abs() < 1e-12, "{att:?}");
        assert!((att[2] - 1e-7 / (earth::WGS84_WIE_RADPS * 0.6f64.cos())).abs() < 1e-9);
        assert_eq!(vel, [1e-3; 3]);
        cfg.align = AlignMode::GnssTrack { min_speed_mps: 0.5 };
        let (att, vel) = initial_att_vel_std(&cfg);
        assert_eq!(att, TRACK_ALIGN_ATT_STD_RAD);
        assert_eq!(vel, [TRACK_ALIGN_VEL_STD_MPS; 3]);
        // a looser config stays as it is
        cfg.init.att_std_rad = [0.1; 3];
        assert_eq!(initial_att_vel_std(&cfg).0, [0.1; 3]);
    }
}
