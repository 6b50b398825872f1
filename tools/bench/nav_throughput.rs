//! Forward-filter throughput: one hour of 200 Hz IMU (+ 1 Hz GNSS, optional
//! 50 Hz odometer) through `nav::engine::Engine`, single-threaded, data in
//! memory. Prints the median of several runs as a ratio of real time.
//!
//! usage: nav_throughput [--runs N] [--hours H] [--mode gnss_ins|nhc] [--cov-every N] [--feedback immediate|slotted]

use std::time::Instant;

use nalgebra::Vector3;
use railnav::msg::{self, GnssFix, ImuSample};
use railnav::nav::config::{FeedbackMode, FilterConfig, NavMode};
use railnav::nav::earth;
use railnav::nav::engine::{CountSink, Engine};
use railnav::nav::rotation::euler_to_quat;

/// Straight track at heading 0.6 rad, speed 3 sin(2π t / 600) m/s (back and forth).
struct Truth {
    lat0: f64,
    lon0: f64,
    h: f64,
    heading: f64,
}

impl Truth {
    fn state(&self, t: f64) -> (Vector3<f64>, Vector3<f64>) {
        let w = 2.0 * std::f64::consts::PI / 600.0;
        let s = 3.0 / w * (1.0 - (w * t).cos());
        let v = 3.0 * (w * t).sin();
        let (sh, ch) = self.heading.sin_cos();
        let (rm0, rn0) = earth::radii_m(self.lat0);
        let lat = self.lat0 + s * ch / (rm0 + self.h);
        let lon = self.lon0 + s * sh / ((rn0 + self.h) * self.lat0.cos());
        let (rm, rn) = earth::radii_m(lat);
        let vn = (rm + self.h) * v * ch / (rm0 + self.h);
        let ve = (rn + self.h) * lat.cos() * v * sh / ((rn0 + self.h) * self.lat0.cos());
        (Vector3::new(lat, lon, self.h), Vector3::new(vn, ve, 0.0))
    }
    fn rates(&self, t: f64) -> (Vector3<f64>, Vector3<f64>) {
        let (blh, vel) = self.state(t);
        let e = 1e-3;
        let acc = (self.state(t + e).1 - self.state(t - e).1) / (2.0 * e);
        let (rm, rn) = earth::radii_m(blh[0]);
        let wie = earth::wie_n(blh[0]);
        let wen = earth::wen_n(blh[0], blh[2], &vel, rm, rn);
        let cnb = euler_to_quat(&Vector3::new(0.0, 0.0, self.heading))
            .to_rotation_matrix()
            .into_inner()
            .transpose();
        (
            cnb * (wie + wen),
            cnb * (acc - earth::gravity_n(blh[0], blh[2]) + (2.0 * wie + wen).cross(&vel)),
        )
    }
}

fn arg<T: std::str::FromStr>(args: &[String], name: &str, default: T) -> T {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map(|v| v.parse().unwrap_or_else(|_| panic!("bad value for {name}")))
        .unwrap_or(default)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let runs: usize = arg(&args, "--runs", 5);
    let hours: f64 = arg(&args, "--hours", 1.0);
    let mode: String = arg(&args, "--mode", "nhc".to_string());
    let cov_every: u32 = arg(&args, "--cov-every", 20);
    let feedback: String = arg(&args, "--feedback", "slotted".to_string());
    let rate = 200.0;
    let dur = hours * 3600.0;
    let tr = Truth {
        lat0: 30.5f64.to_radians(),
        lon0: 114.3f64.to_radians(),
        h: 25.0,
        heading: 0.6,
    };
    let lever = Vector3::new(0.2, -0.1, -1.2);
    eprintln!("generating {dur} s of {rate} Hz data ...");
    let n = (dur * rate) as usize;
    let dt = 1.0 / rate;
    let mut imu = Vec::with_capacity(n + 1);
    for k in 0..=n {
        let t1 = k as f64 * dt;
        let (w0, f0) = tr.rates(t1 - dt);
        let (wm, fm) = tr.rates(t1 - dt / 2.0);
        let (w1, f1) = tr.rates(t1);
        imu.push(ImuSample {
            header: msg::Header {
                t_s: t1,
                ..Default::default()
            },
            dtheta_rad: ((w0 + 4.0 * wm + w1) * (dt / 6.0)).into(),
            dvel_mps: ((f0 + 4.0 * fm + f1) * (dt / 6.0)).into(),
            dt_s: dt,
            ..Default::default()
        });
    }
    let mut gnss = Vec::new();
    for k in 1..(dur as usize) {
        let t = k as f64;
        let (blh, _) = tr.state(t);
        let c = euler_to_quat(&Vector3::new(0.0, 0.0, tr.heading))
            .to_rotation_matrix()
            .into_inner();
        let ant = blh + earth::dr_inv_matrix(&blh) * (c * lever);
        gnss.push(GnssFix {
            header: msg::Header {
                t_s: t,
                ..Default::default()
            },
            lat_rad: ant[0],
            lon_rad: ant[1],
            h_m: ant[2],
            pos_std_ned_m: [0.01, 0.01, 0.02],
            quality: msg::gnss_quality::RTK_FIXED,
            ..Default::default()
        });
    }
    let mut cfg = FilterConfig::default();
    cfg.mode = if mode == "gnss_ins" {
        NavMode::GnssIns
    } else {
        NavMode::Nhc
    };
    cfg.cov_every_n = cov_every;
    cfg.feedback = if feedback == "immediate" {
        FeedbackMode::Immediate
    } else {
        FeedbackMode::default()
    };
    let (b0, v0) = tr.state(0.0);
    cfg.init.blh = b0.into();
    cfg.init.vel_ned_mps = v0.into();
    cfg.init.att_rpy_rad = [0.0, 0.0, tr.heading];
    cfg.ant_lever_m = lever.into();
    cfg.odo_enabled = false;
    // the mechanization alone (MechCore: compensation, strapdown, nav.ins message)
    {
        let mut m =
            railnav::nav::engine::MechCore::new(railnav::nav::engine::initial_nominal(&cfg), 0.0);
        let t0 = Instant::now();
        let mut chk = 0.0;
        for s in &imu {
            if let Some(n) = m.step(s) {
                chk += n.h_m;
            }
        }
        let el = t0.elapsed().as_secs_f64();
        println!(
            "mechanization alone: {:.0}x real time ({:.2} µs per sample, check {chk:.1})",
            dur / el,
            el * 1e6 / imu.len() as f64
        );
    }
    let mut ratios = Vec::new();
    for r in 0..runs {
        let mut e = Engine::new(&cfg).expect("config");
        let mut sink = CountSink::default();
        let t0 = Instant::now();
        let mut gi = 0;
        for s in &imu {
            while gi < gnss.len() && gnss[gi].header.t_s <= s.header.t_s + 1e-9 {
                e.add_gnss(&gnss[gi]);
                gi += 1;
            }
            e.add_imu(s, &mut sink).expect("filter");
        }
        let el = t0.elapsed().as_secs_f64();
        let ratio = dur / el;
        eprintln!(
            "run {r}: {el:.3} s, {ratio:.0}x real time ({} nav, {} epochs, check {:.3}) | {}",
            sink.navs,
            sink.epochs,
            sink.checksum,
            e.summary()
        );
        ratios.push(ratio);
    }
    ratios.sort_by(|a, b| a.total_cmp(b));
    let med = ratios[ratios.len() / 2];
    println!(
        "nav_throughput: mode {mode} cov_every {cov_every} feedback {feedback}: median {med:.0}x real time over {runs} runs ({:.2} µs per IMU sample)",
        1e6 / (med * rate)
    );
}
