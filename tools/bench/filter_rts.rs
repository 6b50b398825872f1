//! Throughput of filter + RTS smoothing, single-threaded.
//!
//! `cargo run --release --example bench_filter_rts -- [--hours H] [--reps N] [--mode gnss_ins|nhc]`
//!
//! Synthesises H hours (default 1) of 200 Hz IMU increments and 1 Hz GNSS
//! for a trolley going north at 3 m/s on a straight line (rates from the
//! closed form: ω_ib = ω_ie + ω_en, f = (2ω_ie + ω_en)×v − g, body = NED),
//! then times, per repetition, the forward engine (mech + 21-state EKF,
//! default covariance rate) plus the full-run RTS with per-IMU-epoch smoothed
//! output (everything `railnav process` does except text formatting and
//! file I/O). Prints every repetition and the median real-time factor.

use railnav::io::kfgins::{GnssRecord, ImuRecord};
use railnav::msg::{FilterEpoch, NavState, SmoothedState};
use railnav::nav::config::{FilterConfig, NavMode};
use railnav::nav::earth;
use railnav::nav::engine::{Engine, FilterSink};
use railnav::nav::smoother::{apply_to_nav, NavOutput, NavSmoother, NavSmootherKind};

struct Args {
    hours: f64,
    reps: usize,
    mode: NavMode,
}

fn parse_args() -> anyhow::Result<Args> {
    let mut a = Args {
        hours: 1.0,
        reps: 5,
        mode: NavMode::Nhc,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut val = || {
            it.next()
                .ok_or_else(|| anyhow::anyhow!("{k} needs a value"))
        };
        match k.as_str() {
            "--hours" => a.hours = val()?.parse()?,
            "--reps" => a.reps = val()?.parse()?,
            "--mode" => {
                a.mode = match val()?.as_str() {
                    "nhc" => NavMode::Nhc,
                    "gnss_ins" => NavMode::GnssIns,
                    m => anyhow::bail!("--mode {m}: expected gnss_ins or nhc"),
                }
            }
            other => anyhow::bail!("unknown argument {other}"),
        }
    }
    Ok(a)
}

/// Straight line north at `v` m/s, level, yaw 0: exact constant rates.
fn synthesize(hours: f64, rate_hz: f64) -> (Vec<ImuRecord>, Vec<GnssRecord>, [f64; 3]) {
    let lat0 = 30.0_f64.to_radians();
    let lon0 = 114.0_f64.to_radians();
    let h = 20.0;
    let v = 3.0;
    let dt = 1.0 / rate_hz;
    let n = (hours * 3600.0 * rate_hz) as usize;
    let t0 = 100_000.0;
    let mut imu = Vec::with_capacity(n);
    let mut gnss = Vec::with_capacity((hours * 3600.0) as usize + 1);
    let mut lat = lat0;
    for k in 0..n {
        let t = t0 + k as f64 * dt;
        let (rm, rn) = earth::radii_m(lat);
        let vel = nalgebra::Vector3::new(v, 0.0, 0.0);
        let wie = earth::wie_n(lat);
        let wen = earth::wen_n(lat, h, &vel, rm, rn);
        let g = earth::gravity_n(lat, h);
        let w = wie + wen;
        let f = (2.0 * wie + wen).cross(&vel) - g;
        imu.push(ImuRecord {
            t_s: t,
            dtheta_rad: [w[0] * dt, w[1] * dt, w[2] * dt],
            dvel_mps: [f[0] * dt, f[1] * dt, f[2] * dt],
            dt_s: if k == 0 { 0.0 } else { dt },
            odo_speed_mps: None,
        });
        if k % (rate_hz as usize) == 0 {
            gnss.push(GnssRecord {
                t_s: t,
                lat_rad: lat,
                lon_rad: lon0,
                h_m: h,
                pos_std_ned_m: [0.01, 0.01, 0.02],
                vel_ned_mps: None,
                vel_std_ned_mps: None,
            });
        }
        lat += v * dt / (rm + h);
    }
    (imu, gnss, [lat0, lon0, h])
}

struct Sink {
    smoother: NavSmoother,
    out: u64,
    checksum: f64,
}

impl FilterSink for Sink {
    fn nav(&mut self, n: &NavState) {
        let (o, c) = (&mut self.out, &mut self.checksum);
        self.smoother.on_nav(n, &mut |s: &SmoothedState| {
            *o += 1;
            *c += s.nav.h_m;
        });
    }
    fn epoch(&mut self, e: &FilterEpoch) {
        let (o, c) = (&mut self.out, &mut self.checksum);
        if let Err(err) = self.smoother.on_epoch(e, &mut |s: &SmoothedState| {
            *o += 1;
            *c += s.nav.h_m;
        }) {
            panic!("smoother: {err}");
        }
    }
}

fn main() -> anyhow::Result<()> {
    let args = parse_args()?;
    let rate = 200.0;
    let (imu, gnss, blh) = synthesize(args.hours, rate);
    let mut cfg = FilterConfig::default();
    cfg.mode = args.mode;
    cfg.init.t_s = imu[0].t_s;
    cfg.init.blh = blh;
    cfg.init.vel_ned_mps = [3.0, 0.0, 0.0];
    cfg.zupt_enabled = false;
    let data_s = imu.last().unwrap().t_s - imu[0].t_s;
    println!(
        "bench_filter_rts: {:.2} h of {rate} Hz IMU ({} samples) + 1 Hz GNSS, mode {:?}, cov_every_n {}, feedback {:?}",
        args.hours,
        imu.len(),
        args.mode,
        cfg.cov_every_n,
        cfg.feedback
    );
    let mut factors = Vec::new();
    for rep in 0..args.reps {
        let t0 = std::time::Instant::now();
        let mut engine = Engine::new(&cfg)?;
        let epoch_rate = rate / f64::from(cfg.cov_every_n) + 2.0;
        let mut sink = Sink {
            smoother: NavSmoother::new(
                NavSmootherKind::Rts,
                NavOutput::PerNav,
                apply_to_nav,
                epoch_rate,
                rate,
                data_s + 10.0,
                false,
            ),
            out: 0,
            checksum: 0.0,
        };
        let mut gi = 0;
        for r in &imu {
            while gi < gnss.len() && gnss[gi].t_s <= r.t_s {
                engine.add_gnss(&gnss[gi].to_msg());
                gi += 1;
            }
            engine.add_imu(&r.to_msg(), &mut sink)?;
        }
        let t_filter = t0.elapsed().as_secs_f64();
        let (o, c) = (&mut sink.out, &mut sink.checksum);
        sink.smoother.finish(&mut |s: &SmoothedState| {
            *o += 1;
            *c += s.nav.h_m;
        });
        let wall = t0.elapsed().as_secs_f64();
        let f = data_s / wall;
        factors.push(f);
        println!(
            "rep {rep}: filter {t_filter:.3} s + RTS {:.3} s = {wall:.3} s -> {f:.0}x real time ({} smoothed states, epochs {}, checksum {:.3})",
            wall - t_filter,
            sink.out,
            engine.stats().epochs,
            sink.checksum / sink.out.max(1) as f64
        );
    }
    factors.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let med = factors[factors.len() / 2];
    println!("median: {med:.0}x real time (target >= 3000x)");
    Ok(())
}
