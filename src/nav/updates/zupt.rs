//! Zero-velocity update and a standstill detector.
//!
//! The detector looks at a window of IMU samples: the trolley stands still
//! when the std of |f| is below a threshold (no vibration / rolling), the
//! mean |ω| (minus the Earth rate) is small, and the estimated speed is small.
//! Two consecutive windows must agree before a ZUPT is applied (robust to a
//! single quiet window while rolling slowly).
//!
//! Motion onset ends the standstill at once, not at the end of a window: |f|
//! barely sees a horizontal acceleration (|f| ≈ g + a²/2g), so while still the
//! detector also compares the specific-force *vector*, averaged over
//! [`ONSET_SAMPLES`] samples, with its mean over the last quiet window, and
//! the mean |ω| over those samples with the gyro threshold. A trolley pulled
//! away with a smooth (1 − cos) ramp is caught within 0.2 s, at 2.5 mm/s;
//! a window-end decision let ZUPTs pull on it for up to a second.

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
    /// Sum of the f vectors over the current window.
    sum_fv: Vector3<f64>,
    /// Mean f vector of the last quiet window (the standstill reference).
    ref_f: Vector3<f64>,
    /// Onset sub-window: sum of f vectors, of |ω| − ω_ie, and count.
    on_f: Vector3<f64>,
    on_w: f64,
    on_n: u32,
    /// Result of the last completed window pair (cleared at motion onset).
    pub still: bool,
}

/// Samples averaged by the motion-onset check (50 ms at 200 Hz).
pub const ONSET_SAMPLES: u32 = 10;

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
        self.sum_fv += f_b;
        // the Earth rate is at most 7.3e-5 rad/s; subtract it from |ω|
        let wm = (w_b.norm() - earth::WGS84_WIE_RADPS).max(0.0);
        self.sum_w += wm;
        self.n += 1;
        if self.still {
            self.on_f += f_b;
            self.on_w += wm;
            self.on_n += 1;
            if self.on_n >= ONSET_SAMPLES {
                let k = f64::from(self.on_n);
                let moved = (self.on_f / k - self.ref_f).norm() > self.acc_std_max
                    || self.on_w / k > self.gyro_max;
                self.on_f = Vector3::zeros();
                self.on_w = 0.0;
                self.on_n = 0;
                if moved {
                    self.still = false;
                    self.quiet_windows = 0;
                    // restart the window: the samples so far include motion
                    self.reset_window();
                    return false;
                }
            }
        }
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
            if quiet {
                self.ref_f = self.sum_fv / n;
            }
            let was_still = self.still;
            self.still = self.quiet_windows >= 2;
            if self.still && !was_still {
                self.on_f = Vector3::zeros();
                self.on_w = 0.0;
                self.on_n = 0;
            }
            self.reset_window();
        }
        self.still
    }

    fn reset_window(&mut self) {
        self.t_acc = 0.0;
        self.n = 0;
        self.sum_f = 0.0;
        self.sum_f2 = 0.0;
        self.sum_w = 0.0;
        self.sum_fv = Vector3::zeros();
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

    #[test]
    fn motion_onset_ends_standstill_at_once() {
        // 1 s windows; standing, then a (1 − cos) ramp to 3 m/s over 4 s along x
        let mut d = StandstillDetector::new(1.0, 0.02, 0.05f64.to_radians());
        let g = Vector3::new(0.0, 0.0, -9.8);
        let w0 = Vector3::new(5e-5, 0.0, -4e-5);
        let dt = 0.005;
        for _ in 0..600 {
            assert!(!d.add(dt, &g, &w0) || d.still);
        }
        assert!(d.still, "standing 3 s is a standstill");
        let (v_max, t_a) = (3.0, 4.0);
        let tau = std::f64::consts::TAU;
        let mut t_end = None;
        for k in 1..400 {
            let t = f64::from(k) * dt;
            let a = v_max / t_a * (1.0 - (tau * t / t_a).cos());
            if !d.add(dt, &(g + Vector3::new(a, 0.0, 0.0)), &w0) {
                t_end = Some(t);
                break;
            }
        }
        let t_end = t_end.expect("motion detected");
        // speed when detected: v = (V/T)(t − T/2π sin 2πt/T)
        let v = v_max / t_a * (t_end - t_a / tau * (tau * t_end / t_a).sin());
        // (a window-end decision: up to 1 s, 0.27 m/s)
        assert!(
            t_end < 0.25 && v < 3e-3,
            "detected after {t_end} s at {v} m/s"
        );
    }
}
