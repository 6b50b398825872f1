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

/// The wheel play's leak into the filter's error (a consider term).
///
/// The NHC's violation on a real trolley is the rate of a bounded
/// displacement D of the wheel point relative to the rail (the play and the
/// rocking): w = Ḋ, at the play's wavelengths (0.2–1 Hz at survey speed).
/// A filter that takes it as white noise of PSD R_c = R/rate responds to it
/// through its continuous gain K_c = P Hᵀ R_c⁻¹ (N×2): the error obeys
/// ė = (F − K_c H) e − K_c w, and for play frequencies ω above the loop's
/// bandwidth (|F − K_c H| ≪ ω) the response is that of the integrator,
/// e ≈ −K_c D. Its covariance, which the white model leaves out, is
/// K_c Σ_D K_cᵀ, Σ_D = diag(σ_D²) the play displacement's variance (the
/// exact first-order value has each line scaled by ω²/(ω² + K²) ≤ 1, so this
/// is its bound). Returns G = K_c diag(σ_D) (N×2): the term is G Gᵀ.
pub fn play_leak_factor(
    p: &SMatrix<f64, N, N>,
    h: &SMatrix<f64, 2, N>,
    r: &SMatrix<f64, 2, 2>,
    rate_hz: f64,
    play_m: &[f64; 2],
) -> SMatrix<f64, N, 2> {
    let mut g = SMatrix::<f64, N, 2>::zeros();
    for i in 0..2 {
        if play_m[i] <= 0.0 || r[(i, i)] <= 0.0 {
            continue;
        }
        // K_c column i = P hᵢᵀ · rate / Rᵢᵢ (R diagonal), times σ_D
        let f = rate_hz / r[(i, i)] * play_m[i];
        let hi = h.row(i);
        for c in 0..N {
            if hi[c] == 0.0 {
                continue;
            }
            for rr in 0..N {
                g[(rr, i)] += p[(rr, c)] * hi[c];
            }
        }
        for rr in 0..N {
            g[(rr, i)] *= f;
        }
    }
    g
}

/// `p` (column-major N×N slice) += G Gᵀ.
pub fn add_play_leak(p: &mut [f64], g: &SMatrix<f64, N, 2>) {
    for i in 0..2 {
        let col = g.column(i);
        if col.iter().all(|v| *v == 0.0) {
            continue;
        }
        for c in 0..N {
            let gc = col[c];
            for (r, x) in p[c * N..(c + 1) * N].iter_mut().enumerate() {
                *x += col[r] * gc;
            }
        }
    }
}

/// Variance factor of the velocity random walk inside an averaging window:
/// the mean of N samples δv_j (spacing `dt_s`, the last one at the window's
/// end) taken as the end value δv_{N−1} errs by the mean of the noise added
/// after each sample, −(1/N) Σ_j W(t_j, t_end), whose variance per axis is
/// q·(Δ/N²) Σ_{a,b=0}^{N−1} min(a, b) = q·Δ (N − 1)(2N − 1)/(6N)
/// (q the random walk's PSD, m²/s³); → qT/3 for a long window of length T.
/// Returns that factor without q (seconds).
pub fn window_rw_factor_s(n: u32, dt_s: f64) -> f64 {
    if n < 2 {
        return 0.0;
    }
    let n = f64::from(n);
    dt_s * (n - 1.0) * (2.0 * n - 1.0) / (6.0 * n)
}

/// Window-averaged NHC ("nhcwindow"): the constraint averaged over a stretch
/// of track instead of applied sample by sample.
///
/// The wheel point's violation of the NHC is the rate of a bounded
/// displacement (the wheel play and the rocking, a few metres of
/// wavelength), so its mean over a window of the play's wavelength or longer
/// is small, while the error states (0.01–0.1 Hz) are nearly constant over
/// it. Each sample j of the window gives z_j = H_j δx_j + w_j; the window
/// keeps Σ z_j and S = Σ H_j Φ(t_j → now)⁻¹, so that Σ z_j = S δx_now + Σ w_j
/// at any time (transport: S ← S Φ⁻¹ at each propagation; feedback dx of the
/// nominal: Σ z −= S dx, since δx_new = δx − dx). At the window's end one
/// measurement z̄ = Σz/N, H̄ = S/N, R̄ = ΣR/N² + H̄_v Q_v H̄_vᵀ with Q_v the
/// velocity random walk inside the window ([`window_rw_factor_s`]) is
/// applied. The low-frequency information equals that of the N white
/// samples; the response to the play's frequencies drops by the window's
/// sinc. The process noise inside the window is taken as independent of the
/// state at the end (it is not: that correlation makes the update slightly
/// conservative).
#[derive(Debug, Clone, Copy)]
pub struct NhcWindow {
    /// Σ H_j Φ(t_j → now)⁻¹.
    pub s: SMatrix<f64, 2, N>,
    /// Σ z_j (corrected for the feedback since).
    pub z: Vector2<f64>,
    /// Σ R_j.
    pub r: SMatrix<f64, 2, 2>,
    pub n: u32,
    pub d0_m: f64,
    pub t0_s: f64,
    pub t_last_s: f64,
}

impl Default for NhcWindow {
    fn default() -> Self {
        Self {
            s: SMatrix::zeros(),
            z: Vector2::zeros(),
            r: SMatrix::zeros(),
            n: 0,
            d0_m: 0.0,
            t0_s: 0.0,
            t_last_s: 0.0,
        }
    }
}

impl NhcWindow {
    pub fn is_open(&self) -> bool {
        self.n > 0
    }

    /// S ← S Φ⁻¹ with Φ⁻¹ = I − B + B² + O(B³), B = Φ − I (Φ over one
    /// covariance interval, ≤ 50 ms here).
    pub fn transport(&mut self, phi: &SMatrix<f64, N, N>) {
        if self.n == 0 {
            return;
        }
        let mut b = *phi;
        for i in 0..N {
            b[(i, i)] -= 1.0;
        }
        let x = self.s * b;
        self.s += x * b - x;
    }

    /// The nominal was corrected by dx (nominal ⊖ dx): Σ z −= S dx.
    pub fn correct(&mut self, dx: &crate::nav::state::ErrState) {
        if self.n > 0 {
            self.z -= self.s * dx;
        }
    }

    /// Add one NHC sample at time `t_s`, distance `dist_m`.
    pub fn add(&mut self, lin: &Linearized<2>, t_s: f64, dist_m: f64) {
        if self.n == 0 {
            self.d0_m = dist_m;
            self.t0_s = t_s;
        }
        self.s += lin.h;
        self.z += lin.z;
        self.r += lin.r;
        self.n += 1;
        self.t_last_s = t_s;
    }

    /// The averaged measurement; `vrw_psd` the velocity random walk PSD per
    /// n axis, m²/s³. Resets the window.
    pub fn take(&mut self, vrw_psd: &Vector3<f64>) -> Linearized<2> {
        let n = f64::from(self.n.max(1));
        let h = self.s / n;
        let dt = if self.n > 1 {
            (self.t_last_s - self.t0_s) / (n - 1.0)
        } else {
            0.0
        };
        let f = window_rw_factor_s(self.n, dt);
        let hv = h.fixed_view::<2, 3>(0, V_ID).into_owned();
        let r = self.r / (n * n) + hv * Matrix3::from_diagonal(&(vrw_psd * f)) * hv.transpose();
        let out = Linearized {
            z: self.z / n,
            h,
            r,
        };
        *self = Self::default();
        out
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

    #[test]
    fn window_rw_factor_matches_double_sum_and_limit() {
        for &(n, dt) in &[(1u32, 0.05), (2, 0.05), (7, 0.1), (80, 0.05)] {
            let mut sum = 0.0;
            for a in 0..n {
                for b in 0..n {
                    sum += f64::from(a.min(b));
                }
            }
            let brute = dt * sum / f64::from(n * n);
            let f = window_rw_factor_s(n, dt);
            assert!(
                (f - brute).abs() <= 1e-12 * brute.max(1.0),
                "{n}: {f} vs {brute}"
            );
        }
        // long window: qT/3, T = (N − 1)Δ
        let (n, dt) = (20001u32, 1e-4);
        let t = f64::from(n - 1) * dt;
        assert!((window_rw_factor_s(n, dt) / (t / 3.0) - 1.0).abs() < 1e-3);
    }

    #[test]
    fn window_rw_factor_matches_simulated_random_walk() {
        // independent check: simulate the random walk backwards from the end
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let (n, dt, q) = (40u32, 0.05, 2.0);
        let runs = 20000;
        let mut acc = 0.0;
        for _ in 0..runs {
            // w[j] = noise added after sample j up to the end
            let mut w = 0.0;
            let mut mean = 0.0;
            for _ in 0..n {
                mean += w;
                let u1: f64 = rng.random::<f64>().max(1e-300);
                let u2: f64 = rng.random();
                let g = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                w += g * (q * dt).sqrt();
            }
            mean /= f64::from(n);
            acc += mean * mean;
        }
        let var = acc / f64::from(runs);
        let f = q * window_rw_factor_s(n, dt);
        assert!((var / f - 1.0).abs() < 0.05, "{var} vs {f}");
    }

    #[test]
    fn window_transport_and_feedback_keep_sum_consistent() {
        // linear error dynamics δx_{k+1} = Φ δx_k, z_k = H δx_k: after the
        // window Σ z = S δx_now exactly (up to the O(B³) inverse), also
        // across a feedback of the nominal.
        let mut phi = SMatrix::<f64, N, N>::identity();
        for i in 0..N {
            for j in 0..N {
                phi[(i, j)] += 1e-4 * (((3 * i + 7 * j) % 11) as f64 - 5.0);
            }
        }
        let mut h = SMatrix::<f64, 2, N>::zeros();
        for j in 0..N {
            h[(0, j)] = ((j % 5) as f64) - 2.0;
            h[(1, j)] = 0.5 * ((j % 3) as f64);
        }
        let mut x = crate::nav::state::ErrState::from_fn(|i, _| 0.01 * (i as f64 + 1.0));
        let mut w = NhcWindow::default();
        for k in 0..30 {
            if k > 0 {
                x = phi * x;
                w.transport(&phi);
            }
            let lin = Linearized {
                z: h * x,
                h,
                r: SMatrix::<f64, 2, 2>::identity(),
            };
            w.add(&lin, k as f64 * 0.05, 0.0);
            if k == 12 {
                let dx = x * 0.3;
                x -= dx;
                w.correct(&dx);
            }
        }
        let pred = w.s * x;
        assert!((pred - w.z).norm() < 1e-5 * w.z.norm(), "{pred} vs {}", w.z);
        let lin = w.take(&Vector3::zeros());
        assert!((lin.h * x - lin.z).norm() < 1e-5 * lin.z.norm());
        assert!((lin.r - SMatrix::<f64, 2, 2>::identity() / 30.0).norm() < 1e-15);
        assert!(!w.is_open());
    }

    #[test]
    fn play_leak_matches_first_order_loop_simulation() {
        // Independent check: a scalar random-walk velocity observed directly
        // at `rate` with white R, steady-state Kalman gain; the violation
        // w = Ḋ, D = A sin(ωt). With no process noise and a zero start the
        // filter's error is the leak alone; its mean square must equal the
        // first-order response K²ω²/(K² + ω²) · A²/2, bounded by
        // play_leak_factor's K² σ_D² (σ_D² = A²/2).
        let (rate, r, q) = (20.0, 1e-6, 6.9e-9);
        let dt = 1.0 / rate;
        // steady-state discrete prior variance of x_{k+1} = x_k + n, z = x + v
        let mut pm = 1e-6;
        for _ in 0..10000 {
            let pp = pm * r / (pm + r);
            pm = pp + q * dt;
        }
        let kd = pm / (pm + r);
        let (amp, omega) = (0.7e-3, std::f64::consts::TAU * 0.45);
        let (mut e, mut acc, mut n) = (0.0f64, 0.0, 0usize);
        for k in 0..200_000 {
            let t = k as f64 * dt;
            let w = amp * omega * (omega * t).cos();
            // measurement error z − Hx̂ = (x − x̂) + w: error e = x̂ − x
            e -= kd * (e + w);
            if t > 100.0 {
                acc += e * e;
                n += 1;
            }
        }
        let sim = acc / n as f64;
        // the function's K_c: P Hᵀ R_c⁻¹ with P = P⁻ (one state, H = 1)
        let mut p = SMatrix::<f64, N, N>::zeros();
        p[(V_ID, V_ID)] = pm;
        let mut h = SMatrix::<f64, 2, N>::zeros();
        h[(0, V_ID)] = 1.0;
        let rr = SMatrix::<f64, 2, 2>::from_diagonal(&Vector2::new(r, r));
        let sd = amp / 2f64.sqrt();
        let g = play_leak_factor(&p, &h, &rr, rate, &[sd, 0.0]);
        let bound = g[(V_ID, 0)].powi(2);
        let kc = pm * rate / r;
        let first_order = bound * omega * omega / (omega * omega + kc * kc);
        assert!(g.column(1).iter().all(|v| *v == 0.0));
        assert!(
            (sim / first_order - 1.0).abs() < 0.1,
            "{sim} vs {first_order} (K_c {kc})"
        );
        assert!(sim <= bound * 1.02, "{sim} vs bound {bound}");
        // G Gᵀ added on the slice
        let mut m = SMatrix::<f64, N, N>::zeros();
        add_play_leak(m.as_mut_slice(), &g);
        assert!((m[(V_ID, V_ID)] - bound).abs() < 1e-30 && m.sum() == m[(V_ID, V_ID)]);
    }
}
