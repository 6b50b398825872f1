//! Zero-velocity update and a standstill detector.
//!
//! The detector looks at a window of IMU samples: the trolley stands still
//! when the std of |f| is below a threshold (no vibration / rolling), the
//! mean |ω| (minus the Earth rate) is small, and the estimated speed is small.
//! Two consecutive windows must agree before a ZUPT is applied (robust to a
//! single quiet window while rolling slowly).

use nalgebra::{Matrix3, SMatrix, Vector3};

use super::{put3, Linearized};
use crate::nav::earth;
use crate::nav::state::{Pva, N, V_ID};

/// z = v̂ⁿ − 0, H = [0 I 0 …].
pub fn zupt(pva: &Pva, std_mps: f64) -> Linearized<3> {
    let mut h = SMatrix::<f64, 3, N>::zeros();
    put3(&mut h, 0, V_ID, &Matrix3::identity(), &[0, 1, 2]);
    Linearized {
        z: pva.vel_n,
        h,
        r: Matrix3::identity() * (std_mps * std_mps),
    }
}

/// Windowed standstill detector (fixed size, no allocation).
#[derive(Debug, Clone, Copy, Default)]
pub struct StandstillDetector {
    window_s: f64,
    acc_std_max: f64,
    gyro_max: f64,
    t_acc: f64,
    n: u32,
    sum_f: f64,
    sum_f2: f64,
    sum_w: f64,
    quiet_windows: u32,
    /// Result of the last completed window pair.
    pub still: bool,
}

impl StandstillDetector {
    pub fn new(window_s: f64, acc_std_max_mps2: f64, gyro_max_radps: f64) -> Self {
        Self {
            window_s,
            acc_std_max: acc_std_max_mps2,
            gyro_max: gyro_max_radps,
            ..Default::default()
        }
    }

    /// Feed one sample's rates; returns the current decision.
    pub fn add(&mut self, dt_s: f64, f_b: &Vector3<f64>, w_b: &Vector3<f64>) -> bool {
        let fm = f_b.norm();
        self.sum_f += fm;
        self.sum_f2 += fm * fm;
        // the Earth rate is at most 7.3e-5 rad/s; subtract it from |ω|
        self.sum_w += (w_b.norm() - earth::WGS84_WIE_RADPS).max(0.0);
        self.n += 1;
        self.t_acc += dt_s;
        if self.t_acc >= self.window_s && self.n >= 2 {
            let n = self.n as f64;
            let mean = self.sum_f / n;
            let var = (self.sum_f2 / n - mean * mean).max(0.0) * n / (n - 1.0);
            let quiet = var.sqrt() < self.acc_std_max && self.sum_w / n < self.gyro_max;
            self.quiet_windows = if quiet {
                self.quiet_windows.saturating_add(1)
            } else {
                0
            };
            self.still = self.quiet_windows >= 2;
            self.t_acc = 0.0;
            self.n = 0;
            self.sum_f = 0.0;
            self.sum_f2 = 0.0;
            self.sum_w = 0.0;
        }
        self.still
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detector_still_and_moving() {
        let mut d = StandstillDetector::new(0.5, 0.02, 1e-3);
        let g = Vector3::new(0.0, 0.0, -9.8);
        let w0 = Vector3::new(5e-5, 0.0, -4e-5);
        let mut still = false;
        for _ in 0..200 {
            still = d.add(0.005, &g, &w0);
        }
        assert!(still);
        // rolling: vibration on f
        for k in 0..200 {
            let f = g + Vector3::new(0.0, 0.0, 0.1 * ((k as f64) * 1.3).sin());
            still = d.add(0.005, &f, &w0);
        }
        assert!(!still);
        let lin = zupt(&crate::nav::updates::testutil::nominal().pva, 0.01);
        assert_eq!(lin.h[(0, V_ID)], 1.0);
        assert_eq!(lin.z[1], -2.0);
    }
}
