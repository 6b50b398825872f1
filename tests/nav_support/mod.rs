//! Small trolley truth generator for the nav tests (independent of the
//! mechanization: exact kinematics, Simpson-integrated IMU increments).
#![allow(dead_code)]

use nalgebra::{UnitQuaternion, Vector3};
use railnav::msg::{self, GnssFix, ImuSample, NavState, OdoSample};
use railnav::nav::config::{FeedbackMode, FilterConfig, NavMode};
use railnav::nav::earth;
use railnav::nav::engine::{Engine, FilterSink};
use railnav::nav::rotation::euler_to_quat;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

pub const RAMP_S: f64 = 5.0;

/// Straight track, level, heading `heading_rad`, trolley canted by `roll_rad`.
/// Speed profile: stand, forward at `speed`, stand, back (pulled backwards,
/// no turn) at `speed`, stand.
#[derive(Clone, Copy, Debug)]
pub struct Traj {
    pub lat0: f64,
    pub lon0: f64,
    pub h0: f64,
    pub heading_rad: f64,
    pub roll_rad: f64,
    pub speed: f64,
    /// (start forward, start decel, start backward, start decel)
    pub times: [f64; 4],
}

impl Default for Traj {
    fn default() -> Self {
        Self {
            lat0: 30.5f64.to_radians(),
            lon0: 114.3f64.to_radians(),
            h0: 25.0,
            heading_rad: 0.6,
            roll_rad: 0.01,
            speed: 3.0,
            times: [20.0, 120.0, 140.0, 240.0],
        }
    }
}

fn r(tau: f64) -> f64 {
    if tau <= 0.0 {
        0.0
    } else if tau >= RAMP_S {
        1.0
    } else {
        0.5 * (1.0 - (std::f64::consts::PI * tau / RAMP_S).cos())
    }
}

fn rint(tau: f64) -> f64 {
    if tau <= 0.0 {
        0.0
    } else if tau >= RAMP_S {
        RAMP_S / 2.0 + (tau - RAMP_S)
    } else {
        tau / 2.0
            - RAMP_S / (2.0 * std::f64::consts::PI) * (std::f64::consts::PI * tau / RAMP_S).sin()
    }
}

#[derive(Clone, Copy, Debug)]
pub struct TruthState {
    pub blh: Vector3<f64>,
    pub vel_n: Vector3<f64>,
    pub q_bn: UnitQuaternion<f64>,
}

impl Traj {
    pub fn end_s(&self) -> f64 {
        self.times[3] + RAMP_S + 20.0
    }
    fn along(&self, t: f64) -> (f64, f64) {
        let [a, b, c, d] = self.times;
        let v = self.speed * (r(t - a) - r(t - b) - r(t - c) + r(t - d));
        let s = self.speed * (rint(t - a) - rint(t - b) - rint(t - c) + rint(t - d));
        (s, v)
    }
    pub fn truth(&self, t: f64) -> TruthState {
        let (s, v) = self.along(t);
        let (sh, ch) = self.heading_rad.sin_cos();
        let (rm0, rn0) = earth::radii_m(self.lat0);
        let h = self.h0;
        let lat = self.lat0 + s * ch / (rm0 + h);
        let lon = self.lon0 + s * sh / ((rn0 + h) * self.lat0.cos());
        let (rm, rn) = earth::radii_m(lat);
        let vn = (rm + h) * v * ch / (rm0 + h);
        let ve = (rn + h) * lat.cos() * v * sh / ((rn0 + h) * self.lat0.cos());
        TruthState {
            blh: Vector3::new(lat, lon, h),
            vel_n: Vector3::new(vn, ve, 0.0),
            q_bn: euler_to_quat(&Vector3::new(self.roll_rad, 0.0, self.heading_rad)),
        }
    }
    /// True body rates (ω_ib, f) at t.
    pub fn rates(&self, t: f64) -> (Vector3<f64>, Vector3<f64>) {
        let ts = self.truth(t);
        let e = 1e-3;
        let acc = (self.truth(t + e).vel_n - self.truth(t - e).vel_n) / (2.0 * e);
        let (rm, rn) = earth::radii_m(ts.blh[0]);
        let wie = earth::wie_n(ts.blh[0]);
        let wen = earth::wen_n(ts.blh[0], ts.blh[2], &ts.vel_n, rm, rn);
        let cnb = ts.q_bn.to_rotation_matrix().into_inner().transpose();
        let w = cnb * (wie + wen);
        let f = cnb
            * (acc - earth::gravity_n(ts.blh[0], ts.blh[2]) + (2.0 * wie + wen).cross(&ts.vel_n));
        (w, f)
    }
}

/// IMU error model for the generator.
#[derive(Clone, Copy, Debug, Default)]
pub struct ImuModel {
    pub gyro_bias: Vector3<f64>,
    pub acc_bias: Vector3<f64>,
    pub arw: f64,
    pub vrw: f64,
}

#[derive(Clone, Copy, Debug)]
pub struct GnssModel {
    pub rate_hz: f64,
    pub offset_s: f64,
    pub std_h_m: f64,
    pub std_v_m: f64,
    pub lever: Vector3<f64>,
    /// Correlated (first-order Gauss–Markov) part of the position error:
    /// std horizontal / vertical, m, and correlation time, s (0 = none).
    /// The fix reports √(std² + gm_std²).
    pub gm_std_h_m: f64,
    pub gm_std_v_m: f64,
    pub gm_tau_s: f64,
}

impl Default for GnssModel {
    fn default() -> Self {
        Self {
            rate_hz: 1.0,
            offset_s: 0.0,
            std_h_m: 0.01,
            std_v_m: 0.02,
            lever: Vector3::new(0.2, -0.1, -1.2),
            gm_std_h_m: 0.0,
            gm_std_v_m: 0.0,
            gm_tau_s: 0.0,
        }
    }
}

pub struct Data {
    pub imu: Vec<ImuSample>,
    pub gnss: Vec<GnssFix>,
    pub odo: Vec<OdoSample>,
}

pub fn generate(
    tr: &Traj,
    imu_m: &ImuModel,
    g: &GnssModel,
    rate_hz: f64,
    t0: f64,
    seed: u64,
) -> Data {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
    let dt = 1.0 / rate_hz;
    let steps = ((tr.end_s() - t0) / dt).floor() as usize;
    let mut imu = Vec::with_capacity(steps + 1);
    let mut odo = Vec::with_capacity(steps / 4 + 1);
    for k in 0..=steps {
        let t1 = t0 + k as f64 * dt;
        let ta = t1 - dt;
        // Simpson over two halves
        let m = 2;
        let hs = dt / m as f64;
        let mut dth = Vector3::zeros();
        let mut dv = Vector3::zeros();
        for j in 0..m {
            let a = ta + j as f64 * hs;
            for (wt, tt) in [(1.0, a), (4.0, a + hs / 2.0), (1.0, a + hs)] {
                let (w, f) = tr.rates(tt);
                dth += w * (wt * hs / 6.0);
                dv += f * (wt * hs / 6.0);
            }
        }
        dth += imu_m.gyro_bias * dt + Vector3::new(n(), n(), n()) * (imu_m.arw * dt.sqrt());
        dv += imu_m.acc_bias * dt + Vector3::new(n(), n(), n()) * (imu_m.vrw * dt.sqrt());
        imu.push(ImuSample {
            header: msg::Header {
                t_s: t1,
                ..Default::default()
            },
            dtheta_rad: dth.into(),
            dvel_mps: dv.into(),
            dt_s: dt,
            ..Default::default()
        });
        if k % 4 == 0 && k > 0 {
            let (s1, _) = tr.along(t1);
            let (s0, _) = tr.along(t1 - 4.0 * dt);
            odo.push(OdoSample {
                header: msg::Header {
                    t_s: t1,
                    ..Default::default()
                },
                ddist_m: s1 - s0,
                dt_s: 4.0 * dt,
                speed_mps: (s1 - s0) / (4.0 * dt),
                ..Default::default()
            });
        }
    }
    let mut gnss = vec![];
    // the Gauss–Markov part, from its stationary distribution
    let gm_s = Vector3::new(g.gm_std_h_m, g.gm_std_h_m, g.gm_std_v_m);
    // (no draws without it: the white fixtures keep their random sequences)
    let mut gm = if g.gm_tau_s > 0.0 {
        Vector3::new(n(), n(), n()).component_mul(&gm_s)
    } else {
        Vector3::zeros()
    };
    let mut t_prev: Option<f64> = None;
    let rep_h = (g.std_h_m * g.std_h_m + g.gm_std_h_m * g.gm_std_h_m).sqrt();
    let rep_v = (g.std_v_m * g.std_v_m + g.gm_std_v_m * g.gm_std_v_m).sqrt();
    let mut k = (t0 * g.rate_hz).ceil() as i64;
    loop {
        let t = k as f64 / g.rate_hz + g.offset_s;
        k += 1;
        if t <= t0 {
            continue;
        }
        if t > t0 + steps as f64 * dt {
            break;
        }
        let ts = tr.truth(t);
        let ant = ts.blh
            + earth::dr_inv_matrix(&ts.blh) * (ts.q_bn.to_rotation_matrix().into_inner() * g.lever);
        let mut noise = Vector3::new(n() * g.std_h_m, n() * g.std_h_m, n() * g.std_v_m);
        if g.gm_tau_s > 0.0 {
            if let Some(tp) = t_prev {
                let rho = (-(t - tp) / g.gm_tau_s).exp();
                let w = Vector3::new(n(), n(), n()).component_mul(&gm_s);
                gm = gm * rho + w * (1.0 - rho * rho).sqrt();
            }
            t_prev = Some(t);
            noise += gm;
        }
        let blh = ant + earth::dr_inv_matrix(&ant) * noise;
        gnss.push(GnssFix {
            header: msg::Header {
                t_s: t,
                ..Default::default()
            },
            lat_rad: blh[0],
            lon_rad: blh[1],
            h_m: blh[2],
            pos_std_ned_m: [rep_h, rep_h, rep_v],
            quality: msg::gnss_quality::RTK_FIXED,
            n_sats: 20,
            ..Default::default()
        });
    }
    Data { imu, gnss, odo }
}

/// Config matching a generated data set, initial state = truth at t0 (+ errors).
pub fn config_for(tr: &Traj, g: &GnssModel, t0: f64, mode: NavMode) -> FilterConfig {
    let mut c = FilterConfig::default();
    let ts = tr.truth(t0);
    c.mode = mode;
    c.init.t_s = t0;
    c.init.blh = ts.blh.into();
    c.init.vel_ned_mps = ts.vel_n.into();
    c.init.att_rpy_rad = [tr.roll_rad, 0.0, tr.heading_rad];
    c.ant_lever_m = g.lever.into();
    c.wheel_lever_m = [0.0, 0.0, 0.4];
    c.odo_enabled = false;
    c.feedback = FeedbackMode::Immediate;
    // the fixtures' GNSS errors are white (`generate`): the white model matches
    c.gnss_corr_time_s = 0.0;
    c
}

#[derive(Default)]
pub struct Collect {
    pub nav: Vec<NavState>,
    pub epochs: usize,
    pub epoch_t: Vec<f64>,
    pub corrections: usize,
}

impl FilterSink for Collect {
    fn nav(&mut self, n: &NavState) {
        self.nav.push(*n);
    }
    fn epoch(&mut self, e: &railnav::msg::FilterEpoch) {
        self.epochs += 1;
        self.epoch_t.push(e.header.t_s);
    }
    fn correction(&mut self, _c: &railnav::msg::Correction) {
        self.corrections += 1;
    }
}

/// Run the engine over the data, measurements fed in time order.
pub fn run_engine(cfg: &FilterConfig, d: &Data, use_odo: bool) -> (Collect, Engine) {
    let mut sink = Collect::default();
    let e = run_engine_into(cfg, d, use_odo, &mut sink);
    (sink, e)
}

/// [`run_engine`] into any sink: every measurement with t ≤ t_imu goes in
/// before the IMU sample, as `railnav process` feeds the engine.
pub fn run_engine_into(
    cfg: &FilterConfig,
    d: &Data,
    use_odo: bool,
    sink: &mut dyn railnav::nav::engine::FilterSink,
) -> Engine {
    let mut e = Engine::new(cfg).unwrap();
    let (mut gi, mut oi) = (0, 0);
    for s in &d.imu {
        while gi < d.gnss.len() && d.gnss[gi].header.t_s <= s.header.t_s + 1e-9 {
            e.add_gnss(&d.gnss[gi]);
            gi += 1;
        }
        while use_odo && oi < d.odo.len() && d.odo[oi].header.t_s <= s.header.t_s + 1e-9 {
            e.add_odo(&d.odo[oi]);
            oi += 1;
        }
        e.add_imu(s, sink).unwrap();
    }
    e
}

/// NED error of each nav output vs truth: (ned errors, velocity errors, attitude errors (rotvec)).
pub fn errors(tr: &Traj, nav: &[NavState]) -> Vec<(f64, Vector3<f64>, Vector3<f64>, Vector3<f64>)> {
    nav.iter()
        .map(|n| {
            let ts = tr.truth(n.header.t_s);
            let blh = Vector3::new(n.lat_rad, n.lon_rad, n.h_m);
            let dr = earth::ned_offset_m(&ts.blh, &blh);
            let dv = Vector3::from(n.vel_ned_mps) - ts.vel_n;
            let q = UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(
                n.q_nb[0], n.q_nb[1], n.q_nb[2], n.q_nb[3],
            ));
            let phi = railnav::nav::rotation::quat_to_rotvec(&(ts.q_bn * q.inverse()));
            (n.header.t_s, dr, dv, phi)
        })
        .collect()
}

/// Lateral / vertical component of an NED error for a track at `heading`.
pub fn lat_vert(heading: f64, dr: &Vector3<f64>) -> (f64, f64) {
    let (s, c) = heading.sin_cos();
    (-s * dr[0] + c * dr[1], dr[2])
}

pub fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v {
        s += x * x;
        n += 1;
    }
    (s / n.max(1) as f64).sqrt()
}
