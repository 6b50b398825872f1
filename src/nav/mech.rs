//! Strapdown mechanization on increments in NED, body FRD (KF-GINS
//! `insmech.cpp`, element by element).
//!
//! * velocity: two-sample sculling (`Δv + ½Δθ×Δv + (Δθ₋₁×Δv + Δv₋₁×Δθ)/12`),
//!   rotation of the body increment into n with the half-interval n-frame
//!   rotation `(I − (ω_ieⁿ+ω_enⁿ)Δt/2 ×)`, gravity (with the height term) and
//!   Coriolis evaluated at the extrapolated mid-point (position via q_ne);
//! * position: mid-point velocity, `q_ne(k) = q_ee ⊗ q_ne(k−1) ⊗ q_nn`, height
//!   `h(k) = h(k−1) − v̄_D Δt`;
//! * attitude: two-sample coning `Δθ + Δθ₋₁×Δθ/12`, `q_bn(k) = q_nn ⊗ q_bn(k−1) ⊗ q_bb`
//!   with the n-frame rotation over the interval evaluated at the mid-point.
//!
//! Sample intervals come from the timestamps (`dt = t_k − t_{k−1}`).

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::nav::earth;
use crate::nav::rotation::{rotvec_to_quat, skew};
use crate::nav::state::{ImuErrors, Pva};

/// One IMU increment sample over (t − dt, t].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuInc {
    pub t_s: f64,
    pub dt_s: f64,
    pub dtheta: Vector3<f64>,
    pub dvel: Vector3<f64>,
}

/// Compensate raw increments with the estimated IMU errors (KF-GINS
/// `imuCompensate`): `Δθ = (Δθ̃ − b_g Δt) ⊘ (1 + s_g)`, same for Δv.
#[inline]
pub fn compensate(raw: &ImuInc, e: &ImuErrors) -> ImuInc {
    let mut c = *raw;
    let dt = raw.dt_s;
    for i in 0..3 {
        c.dtheta[i] = (raw.dtheta[i] - e.gyro_bias_radps[i] * dt) / (1.0 + e.gyro_scale[i]);
        c.dvel[i] = (raw.dvel[i] - e.acc_bias_mps2[i] * dt) / (1.0 + e.acc_scale[i]);
    }
    c
}

/// Split `cur` at time `t_mid` (prev.t < t_mid < cur.t) by linear
/// interpolation of the increments (KF-GINS `imuInterpolate`): returns
/// (first part ending at t_mid, second part ending at cur.t).
pub fn split(prev_t_s: f64, cur: &ImuInc, t_mid_s: f64) -> (ImuInc, ImuInc) {
    let lambda = (t_mid_s - prev_t_s) / (cur.t_s - prev_t_s);
    let a = ImuInc {
        t_s: t_mid_s,
        dt_s: t_mid_s - prev_t_s,
        dtheta: cur.dtheta * lambda,
        dvel: cur.dvel * lambda,
    };
    let b = ImuInc {
        t_s: cur.t_s,
        dt_s: cur.t_s - t_mid_s,
        dtheta: cur.dtheta * (1.0 - lambda),
        dvel: cur.dvel * (1.0 - lambda),
    };
    (a, b)
}

/// The latitude of [`earth::latlon_from_qne`] alone (same expression, same
/// bits; saves the longitude's atan2 where only the latitude is used).
#[inline]
fn lat_from_qne(q: &UnitQuaternion<f64>) -> f64 {
    -2.0 * (q.j.atan2(q.w)) - std::f64::consts::FRAC_PI_2
}

/// One mechanization step: the state at `cur.t_s` from the state at `prev.t_s`,
/// with the (compensated) increments of the previous and current samples.
/// `cur.dt_s` is the interval used (should equal `cur.t_s − prev.t_s`).
pub fn mechanize(prev: &Pva, prev_imu: &ImuInc, cur_imu: &ImuInc) -> Pva {
    crate::nav::simd::dispatch!(mechanize_avx2, mechanize_body, prev, prev_imu, cur_imu)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn mechanize_avx2(prev: &Pva, prev_imu: &ImuInc, cur_imu: &ImuInc) -> Pva {
    mechanize_body(prev, prev_imu, cur_imu)
}

#[inline(always)]
fn mechanize_body(prev: &Pva, prev_imu: &ImuInc, cur_imu: &ImuInc) -> Pva {
    let dt = cur_imu.dt_s;
    let mut cur = *prev;
    cur.t_s = cur_imu.t_s;

    // ---------------- velocity ----------------
    let (rm, rn) = earth::radii_m(prev.blh[0]);
    let wie_n = earth::wie_n(prev.blh[0]);
    let wen_n = earth::wen_n(prev.blh[0], prev.blh[2], &prev.vel_n, rm, rn);
    let g_pre = earth::gravity_mps2(prev.blh[0], prev.blh[2]);
    let c_bn_pre = prev.c_bn();

    // rotational and sculling motion
    let d_vfb = cur_imu.dvel
        + cur_imu.dtheta.cross(&cur_imu.dvel) / 2.0
        + prev_imu.dtheta.cross(&cur_imu.dvel) / 12.0
        + prev_imu.dvel.cross(&cur_imu.dtheta) / 12.0;

    // specific-force velocity increment in n (first guess, at prev)
    let half_wn = (wie_n + wen_n) * (dt / 2.0);
    let cnn = Matrix3::identity() - skew(&half_wn);
    let d_vfn = cnn * c_bn_pre * d_vfb;
    let gl = Vector3::new(0.0, 0.0, g_pre);
    let d_vgn = (gl - (2.0 * wie_n + wen_n).cross(&prev.vel_n)) * dt;
    // extrapolated mid-point velocity and position
    let midvel = prev.vel_n + (d_vfn + d_vgn) / 2.0;
    let qnn = rotvec_to_quat(&half_wn);
    let qee = rotvec_to_quat(&Vector3::new(0.0, 0.0, -earth::WGS84_WIE_RADPS * dt / 2.0));
    let qne_pre = earth::qne(prev.blh[0], prev.blh[1]);
    let qne = qee * qne_pre * qnn;
    let mid_h = prev.blh[2] - midvel[2] * dt / 2.0;
    let mid_lat = lat_from_qne(&qne);

    // recompute at the mid-point
    let (rm, rn) = earth::radii_m(mid_lat);
    let wie_n = earth::wie_n(mid_lat);
    let wen_n = earth::wen_n(mid_lat, mid_h, &midvel, rm, rn);
    let half_wn = (wie_n + wen_n) * (dt / 2.0);
    let cnn = Matrix3::identity() - skew(&half_wn);
    let d_vfn = cnn * c_bn_pre * d_vfb;
    let gl = Vector3::new(0.0, 0.0, earth::gravity_mps2(mid_lat, mid_h));
    let d_vgn = (gl - (2.0 * wie_n + wen_n).cross(&midvel)) * dt;
    cur.vel_n = prev.vel_n + d_vfn + d_vgn;

    // ---------------- position ----------------
    let midvel = (cur.vel_n + prev.vel_n) / 2.0;
    let dri = earth::dr_inv_matrix(&prev.blh);
    let midpos = prev.blh + dri * midvel * (dt / 2.0);
    let (rm, rn) = earth::radii_m(midpos[0]);
    let wie_n = earth::wie_n(midpos[0]);
    let wen_n = earth::wen_n(midpos[0], midpos[2], &midvel, rm, rn);
    let qnn = rotvec_to_quat(&((wie_n + wen_n) * dt));
    let qee = rotvec_to_quat(&Vector3::new(0.0, 0.0, -earth::WGS84_WIE_RADPS * dt));
    let qne_cur = UnitQuaternion::new_normalize((qee * qne_pre * qnn).into_inner());
    let (lat, lon) = earth::latlon_from_qne(&qne_cur);
    cur.blh = Vector3::new(lat, lon, prev.blh[2] - midvel[2] * dt);

    // ---------------- attitude ----------------
    // mid-point latitude: the mean of the end latitudes (the rhumb-line
    // mid-point). The latitude of the q_ne half rotation (KF-GINS) differs by
    // the great-circle term Δλ² sin φ cos φ / 8: below the rounding of φ at
    // trolley speeds (test `mid_latitude_is_the_half_rotation_latitude`).
    // Saves a rotation vector, a quaternion and two atan2 per sample.
    let mlat = (prev.blh[0] + cur.blh[0]) / 2.0;
    let mh = (cur.blh[2] + prev.blh[2]) / 2.0;
    let (rm, rn) = earth::radii_m(mlat);
    let wie_n = earth::wie_n(mlat);
    let wen_n = earth::wen_n(mlat, mh, &midvel, rm, rn);
    let qnn = rotvec_to_quat(&(-(wie_n + wen_n) * dt));
    let rotvec = cur_imu.dtheta + prev_imu.dtheta.cross(&cur_imu.dtheta) / 12.0;
    let qbb = rotvec_to_quat(&rotvec);
    cur.q_bn = UnitQuaternion::new_normalize((qnn * prev.q_bn * qbb).into_inner());
    cur
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::rotation::{euler_to_quat, quat_to_rotvec};

    /// The mean of the end latitudes of a step against the latitude of the
    /// q_ne half rotation (the mid-point KF-GINS uses): rounding at trolley
    /// speeds; at 100 m/s, 20 ms the great-circle term Δλ² sin φ cos φ / 8
    /// (1.6e-13 rad at 83°, where it changes ω_in by ~1e-17 rad/s).
    #[test]
    fn mid_latitude_is_the_half_rotation_latitude() {
        let mut trolley: f64 = 0.0;
        for (lat, v_n, v_e, dt) in [
            (0.53, 3.0, 0.0, 0.005),
            (-1.2, 40.0, -30.0, 0.01),
            (1.45, -100.0, 100.0, 0.02),
            (0.0, 0.0, 100.0, 0.02),
        ] {
            let prev = Pva {
                t_s: 0.0,
                blh: Vector3::new(lat, 2.0, 100.0),
                vel_n: Vector3::new(v_n, v_e, 0.3),
                q_bn: euler_to_quat(&Vector3::new(0.01, 0.02, 0.5)),
            };
            let inc = ImuInc {
                t_s: dt,
                dt_s: dt,
                dtheta: Vector3::new(1e-4, -2e-4, 3e-4) * dt,
                dvel: Vector3::new(0.5, -0.2, -9.8) * dt,
            };
            let cur = mechanize(&prev, &inc, &inc);
            let qne_pre = earth::qne(prev.blh[0], prev.blh[1]);
            let qne_cur = earth::qne(cur.blh[0], cur.blh[1]);
            let r = quat_to_rotvec(&(qne_cur.inverse() * qne_pre));
            let qne_mid = qne_pre * rotvec_to_quat(&(r / 2.0)).inverse();
            let half = lat_from_qne(&qne_mid);
            let mean = (prev.blh[0] + cur.blh[0]) / 2.0;
            assert!((cur.blh[0] - prev.blh[0]).abs() > 0.0 || v_n == 0.0);
            // the half rotation runs on a great circle: it lies poleward of
            // the mean by about Δλ² sin φ cos φ / 8
            let dlon = cur.blh[1] - prev.blh[1];
            let bulge = (dlon * dlon / 8.0 * lat.sin() * lat.cos()).abs();
            let d = (half - mean).abs();
            assert!(
                d <= 2.0 * bulge + 2e-15,
                "{lat} {v_n} {v_e} {dt}: {d:e} vs {bulge:e}"
            );
            if v_n.abs() <= 10.0 && v_e.abs() <= 10.0 {
                trolley = trolley.max(d);
            }
        }
        // trolley speeds: rounding of φ only (one ulp of 0.5 rad is 1.1e-16)
        assert!(trolley <= 2.3e-16, "{trolley:e}");
    }

    /// Exact increments of a stationary IMU: Earth rate and −normal gravity.
    fn stationary_inc(pva: &Pva, t: f64, dt: f64) -> ImuInc {
        let cnb = pva.c_bn().transpose();
        let w = cnb * earth::wie_n(pva.blh[0]);
        let f = cnb * Vector3::new(0.0, 0.0, -earth::gravity_mps2(pva.blh[0], pva.blh[2]));
        ImuInc {
            t_s: t,
            dt_s: dt,
            dtheta: w * dt,
            dvel: f * dt,
        }
    }

    /// The AVX2 build of the mechanization gives the baseline build's bits
    /// (same operations, no FMA). (Skipped where the CPU has no AVX2.)
    #[test]
    fn avx2_build_is_bit_identical_to_the_baseline_build() {
        #[cfg(target_arch = "x86_64")]
        {
            if !std::arch::is_x86_feature_detected!("avx2") {
                eprintln!("no AVX2 on this CPU: nothing to compare");
                return;
            }
            let mut p0 = Pva {
                t_s: 0.0,
                blh: Vector3::new(0.53, 1.99, 30.0),
                vel_n: Vector3::new(3.0, -0.4, 0.02),
                q_bn: euler_to_quat(&Vector3::new(0.01, -0.02, 0.7)),
            };
            let mut p1 = p0;
            let dt = 0.005;
            let mut prev = ImuInc::default();
            for k in 1..500 {
                let t = k as f64 * dt;
                let cur = ImuInc {
                    t_s: t,
                    dt_s: dt,
                    dtheta: Vector3::new(1e-3 * t.sin(), -2e-4, 3e-3 * (0.5 * t).cos()) * dt,
                    dvel: Vector3::new(0.3 * t.cos(), 0.1, -9.8) * dt,
                };
                p0 = mechanize_body(&p0, &prev, &cur);
                // SAFETY: AVX2 checked above
                p1 = unsafe { mechanize_avx2(&p1, &prev, &cur) };
                prev = cur;
                assert_eq!(p0.blh.map(f64::to_bits), p1.blh.map(f64::to_bits), "{k}");
                assert_eq!(p0.vel_n.map(f64::to_bits), p1.vel_n.map(f64::to_bits));
                let (q0, q1) = (p0.q_bn.into_inner(), p1.q_bn.into_inner());
                assert_eq!(q0.coords.map(f64::to_bits), q1.coords.map(f64::to_bits));
            }
        }
    }

    #[test]
    fn compensate_inverts_error_model() {
        let e = ImuErrors {
            gyro_bias_radps: Vector3::new(1e-5, -2e-5, 3e-5),
            acc_bias_mps2: Vector3::new(1e-3, 2e-3, -1e-3),
            gyro_scale: Vector3::new(1e-4, -2e-4, 5e-5),
            acc_scale: Vector3::new(-1e-4, 3e-4, 1e-4),
        };
        let dt = 0.005;
        let w = Vector3::new(0.1, -0.2, 0.3);
        let f = Vector3::new(0.5, 0.1, -9.8);
        let raw = ImuInc {
            t_s: 1.0,
            dt_s: dt,
            dtheta: (w.component_mul(&(Vector3::repeat(1.0) + e.gyro_scale)) + e.gyro_bias_radps)
                * dt,
            dvel: (f.component_mul(&(Vector3::repeat(1.0) + e.acc_scale)) + e.acc_bias_mps2) * dt,
        };
        let c = compensate(&raw, &e);
        assert!((c.dtheta - w * dt).norm() < 1e-17);
        assert!((c.dvel - f * dt).norm() < 1e-15);
    }

    #[test]
    fn lat_from_qne_is_the_latitude_of_latlon_from_qne() {
        for (lat, lon) in [(0.53, 1.99), (-1.2, -3.0), (1.5, 0.1), (0.0, 3.1)] {
            let q = earth::qne(lat, lon);
            assert_eq!(
                lat_from_qne(&q).to_bits(),
                earth::latlon_from_qne(&q).0.to_bits()
            );
        }
    }

    #[test]
    fn split_sums_to_whole() {
        let cur = ImuInc {
            t_s: 1.0,
            dt_s: 0.005,
            dtheta: Vector3::new(1e-3, 2e-3, 3e-3),
            dvel: Vector3::new(0.1, 0.2, -0.05),
        };
        let (a, b) = split(0.995, &cur, 0.997);
        assert!((a.dt_s - 0.002).abs() < 1e-15 && (b.dt_s - 0.003).abs() < 1e-15);
        assert!((a.dtheta + b.dtheta - cur.dtheta).norm() < 1e-18);
        assert!((a.dvel + b.dvel - cur.dvel).norm() < 1e-16);
    }

    #[test]
    fn stationary_one_hour_stays_put() {
        let dt = 0.005;
        let mut pva = Pva {
            t_s: 0.0,
            blh: Vector3::new(30.5f64.to_radians(), 114.3f64.to_radians(), 25.0),
            vel_n: Vector3::zeros(),
            q_bn: euler_to_quat(&Vector3::new(0.01, -0.02, 1.2)),
        };
        let p0 = pva;
        let mut prev = stationary_inc(&pva, 0.0, dt);
        let n = (3600.0 / dt) as usize;
        for k in 1..=n {
            let t = k as f64 * dt;
            let cur = stationary_inc(&p0, t, dt);
            pva = mechanize(&pva, &prev, &cur);
            prev = cur;
        }
        let d = earth::ned_offset_m(&p0.blh, &pva.blh);
        let datt = quat_to_rotvec(&(pva.q_bn * p0.q_bn.inverse()));
        assert!(d.norm() < 1e-3, "position drift {d} m");
        assert!(pva.vel_n.norm() < 1e-5, "velocity {}", pva.vel_n);
        assert!(datt.norm() < 1e-9, "attitude drift {datt}");
    }

    /// Truth for a vehicle moving with constant NED velocity along a great
    /// path is hard in closed form; instead: due-north at constant speed on a
    /// meridian (no east motion): lat(t) follows dlat/dt = v_N/(R_M+h) exactly,
    /// with the body level and heading north. The IMU increments are the exact
    /// integrals of ω_ib = C_nᵇ(ω_ie + ω_en) and f = −g + Coriolis + transport.
    #[test]
    fn constant_speed_north_matches_closed_form() {
        let v = 3.0;
        let h = 40.0;
        let lat0 = 0.5f64;
        let dt = 0.005;
        let steps = (600.0 / dt) as usize;
        // fine numeric truth of lat(t) (RK4 of dlat/dt = v / (R_M(lat) + h))
        let f_lat = |lat: f64| v / (earth::radii_m(lat).0 + h);
        // IMU for body = NED (level, heading north): ω_ib^b = ω_ie^n + ω_en^n,
        // f^b = a^n − g^n + (2ω_ie + ω_en)×v with a^n = 0 in n for constant v_N.
        let imu_at = |lat: f64| {
            let (rm, rn) = earth::radii_m(lat);
            let vel = Vector3::new(v, 0.0, 0.0);
            let wie = earth::wie_n(lat);
            let wen = earth::wen_n(lat, h, &vel, rm, rn);
            let w = wie + wen;
            let f = -Vector3::new(0.0, 0.0, earth::gravity_mps2(lat, h))
                + (2.0 * wie + wen).cross(&vel);
            (w, f)
        };
        let mut lat = lat0;
        let mut pva = Pva {
            t_s: 0.0,
            blh: Vector3::new(lat0, 0.2, h),
            vel_n: Vector3::new(v, 0.0, 0.0),
            q_bn: UnitQuaternion::identity(),
        };
        let mut prev = ImuInc::default();
        {
            let (w, f) = imu_at(lat0);
            prev.dtheta = w * dt;
            prev.dvel = f * dt;
        }
        for k in 1..=steps {
            // integrate truth lat over the step with RK4, averaging ω and f by Simpson
            let l0 = lat;
            let k1 = f_lat(l0);
            let k2 = f_lat(l0 + k1 * dt / 2.0);
            let k3 = f_lat(l0 + k2 * dt / 2.0);
            let k4 = f_lat(l0 + k3 * dt);
            lat = l0 + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
            let lm = (l0 + lat) / 2.0;
            let (w0, f0) = imu_at(l0);
            let (wm, fm) = imu_at(lm);
            let (w1, f1) = imu_at(lat);
            let cur = ImuInc {
                t_s: k as f64 * dt,
                dt_s: dt,
                dtheta: (w0 + 4.0 * wm + w1) * (dt / 6.0),
                dvel: (f0 + 4.0 * fm + f1) * (dt / 6.0),
            };
            pva = mechanize(&pva, &prev, &cur);
            prev = cur;
        }
        let truth = Vector3::new(lat, 0.2, h);
        let d = earth::ned_offset_m(&truth, &pva.blh);
        // 1.8 km travelled in 10 minutes
        assert!(d.norm() < 5e-3, "position error {d}");
        assert!(
            (pva.vel_n - Vector3::new(v, 0.0, 0.0)).norm() < 1e-4,
            "{}",
            pva.vel_n
        );
        let rpy = crate::nav::rotation::quat_to_euler(&pva.q_bn);
        assert!(rpy.norm() < 1e-8, "attitude {rpy}");
    }

    /// The truth of [`circle_closes`]: a horizontal circle at constant
    /// speed, heading turning at the same rate.
    struct Circle {
        v: f64,
        radius: f64,
        omega: f64,
        h: f64,
        lat0: f64,
        lon0: f64,
        rm0: f64,
        rn0: f64,
    }

    impl Circle {
        /// Position, n-frame velocity and yaw at t.
        fn truth(&self, t: f64) -> (Vector3<f64>, Vector3<f64>, f64) {
            let (v, radius, omega, h) = (self.v, self.radius, self.omega, self.h);
            let (lat0, lon0, rm0, rn0) = (self.lat0, self.lon0, self.rm0, self.rn0);
            let (s, c) = (omega * t).sin_cos();
            let (nn, ee) = (radius * s, radius * (1.0 - c));
            let (dn, de) = (v * c, v * s);
            let lat = lat0 + nn / (rm0 + h);
            let lon = lon0 + ee / ((rn0 + h) * lat0.cos());
            let (rm, rn) = earth::radii_m(lat);
            let vn = (rm + h) * dn / (rm0 + h);
            let ve = (rn + h) * lat.cos() * de / ((rn0 + h) * lat0.cos());
            (
                Vector3::new(lat, lon, h),
                Vector3::new(vn, ve, 0.0),
                omega * t,
            )
        }

        /// ω_ib and f at t from the navigation equation.
        fn rate_at(&self, t: f64) -> (Vector3<f64>, Vector3<f64>) {
            let (blh, vel, yaw) = self.truth(t);
            let e = 1e-4;
            let acc = (self.truth(t + e).1 - self.truth(t - e).1) / (2.0 * e);
            let (rm, rn) = earth::radii_m(blh[0]);
            let wie = earth::wie_n(blh[0]);
            let wen = earth::wen_n(blh[0], blh[2], &vel, rm, rn);
            let cnb = euler_to_quat(&Vector3::new(0.0, 0.0, yaw))
                .to_rotation_matrix()
                .into_inner()
                .transpose();
            let w = cnb * (wie + wen) + Vector3::new(0.0, 0.0, self.omega);
            let f = cnb
                * (acc - Vector3::new(0.0, 0.0, earth::gravity_mps2(blh[0], blh[2]))
                    + (2.0 * wie + wen).cross(&vel));
            (w, f)
        }

        /// The increments over (t0, t1], Simpson on 4 sub-steps.
        fn inc(&self, t0: f64, t1: f64) -> ImuInc {
            let m = 4;
            let hs = (t1 - t0) / m as f64;
            let mut dth = Vector3::zeros();
            let mut dv = Vector3::zeros();
            for j in 0..m {
                let a = t0 + j as f64 * hs;
                for (wt, tt) in [(1.0, a), (4.0, a + hs / 2.0), (1.0, a + hs)] {
                    let (w, f) = self.rate_at(tt);
                    dth += w * (wt * hs / 6.0);
                    dv += f * (wt * hs / 6.0);
                }
            }
            ImuInc {
                t_s: t1,
                dt_s: t1 - t0,
                dtheta: dth,
                dvel: dv,
            }
        }
    }

    /// Horizontal circle at constant speed, 50 m radius, heading turning at
    /// the same rate. Truth is defined in geodetic coordinates
    /// (lat = lat0 + N(t)/(R_M0+h), lon = lon0 + E(t)/((R_N0+h)cos lat0)),
    /// the n-frame velocity is its exact derivative, and the IMU is generated
    /// from the navigation equation f = v̇ − g + (2ω_ie+ω_en)×v and
    /// ω_ib = C_nᵇ ω_in + ω_nb, integrated by Simpson on fine sub-steps.
    #[test]
    fn circle_closes() {
        let v = 3.0;
        let radius = 50.0;
        let omega = v / radius;
        let h = 10.0;
        let period = 2.0 * std::f64::consts::PI / omega;
        let steps = (period / 0.005).round() as usize;
        let dt = period / steps as f64;
        let (lat0, lon0) = (0.6f64, 2.0f64);
        let (rm0, rn0) = earth::radii_m(lat0);
        let c = Circle {
            v,
            radius,
            omega,
            h,
            lat0,
            lon0,
            rm0,
            rn0,
        };
        let truth = |t: f64| c.truth(t);
        let inc = |t0: f64, t1: f64| c.inc(t0, t1);
        let (b0, v0, y0) = truth(0.0);
        let mut pva = Pva {
            t_s: 0.0,
            blh: b0,
            vel_n: v0,
            q_bn: euler_to_quat(&Vector3::new(0.0, 0.0, y0)),
        };
        let mut prev = inc(-dt, 0.0);
        let mut max_err: f64 = 0.0;
        for k in 1..=steps {
            let cur = inc((k - 1) as f64 * dt, k as f64 * dt);
            pva = mechanize(&pva, &prev, &cur);
            prev = cur;
            if k % 200 == 0 {
                let (b, _, _) = truth(k as f64 * dt);
                max_err = max_err.max(earth::ned_offset_m(&b, &pva.blh).norm());
            }
        }
        let (b1, v1, _) = truth(period);
        let d = earth::ned_offset_m(&b1, &pva.blh);
        assert!(
            d.norm() < 1e-3,
            "circle closure error {d} m (max {max_err})"
        );
        assert!(max_err < 1e-3, "max error {max_err}");
        assert!(
            (pva.vel_n - v1).norm() < 1e-4,
            "velocity {} vs {}",
            pva.vel_n,
            v1
        );
        let yaw = crate::nav::rotation::quat_to_euler(&pva.q_bn)[2];
        assert!(crate::nav::rotation::wrap_pi(yaw).abs() < 1e-7, "yaw {yaw}");
    }
}
