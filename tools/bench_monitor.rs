//! Bench: per-sample cost of the monitor stage (sliding 200 m window,
//! reports every 10 m, live ΔV at every grid point) on a synthetic 200 Hz,
//! 3 m/s smoothed stream, with and without a truth reference.
//!
//!     cargo run --release --bin bench_monitor [-- N_SAMPLES]

use railnav::msg::*;
use railnav::nav::earth::blh_from_ned_offset;
use railnav::stages::api::{Output, Stage};
use railnav::stages::monitor::{MonitorSettings, MonitorStage};
use std::time::Instant;

#[derive(Default)]
struct Count(u64, u64);
impl Output for Count {
    fn publish(&mut self, _port: usize, msg: MsgRef<'_>) {
        match msg {
            MsgRef::Accuracy(_) => self.0 += 1,
            _ => self.1 += 1,
        }
    }
}

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(400_000);
    let origin = nalgebra::Vector3::new(0.6, 2.0, 50.0);
    let msgs: Vec<(NavState, SmoothedState)> = (0..n)
        .map(|k| {
            let t = k as f64 / 200.0;
            let s = 3.0 * t;
            let p = blh_from_ned_offset(
                &origin,
                &nalgebra::Vector3::new(s, 1e-4 * (s / 4.0).sin(), 0.0),
            );
            let nav = NavState {
                header: Header {
                    t_s: t,
                    ..Default::default()
                },
                lat_rad: p[0],
                lon_rad: p[1],
                h_m: p[2],
                vel_ned_mps: [3.0, 0.0, 0.0],
                pos_std_ned_m: [5e-3; 3],
                ..Default::default()
            };
            (
                nav,
                SmoothedState {
                    nav,
                    ..Default::default()
                },
            )
        })
        .collect();
    for truth in [false, true] {
        let mut m = MonitorStage::from_parts(
            MonitorSettings::default(),
            std::path::Path::new("."),
            &[true, truth],
            &[true, true],
        )
        .expect("monitor");
        let mut out = Count::default();
        let t0 = Instant::now();
        for (tr, sm) in &msgs {
            if truth {
                m.on_message(1, MsgRef::Nav(tr), &mut out).unwrap();
            }
            m.on_message(0, MsgRef::Smoothed(sm), &mut out).unwrap();
        }
        let dt = t0.elapsed().as_secs_f64();
        println!(
            "monitor ({}): {n} samples ({:.0} m) in {dt:.3} s = {:.2} µs/sample ({:.0}× real time at 200 Hz); {} reports, {} events",
            if truth { "truth input" } else { "covariance prediction" },
            3.0 * n as f64 / 200.0,
            dt / n as f64 * 1e6,
            n as f64 / 200.0 / dt,
            out.0,
            out.1
        );
    }
}
