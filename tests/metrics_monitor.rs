//! The monitor stage on a synthesized smoothed stream (straight north-bound
//! track, 3 m/s, 100 Hz), driven directly through the Stage trait.

use railnav::msg::*;
use railnav::nav::earth::blh_from_ned_offset;
use railnav::stages::api::{Output, Stage};
use railnav::stages::monitor::{MonitorSettings, MonitorStage, Sliding};
use std::f64::consts::PI;

#[derive(Default)]
struct Collect {
    reports: Vec<AccuracyReport>,
    events: Vec<IrregularityEvent>,
}

impl Output for Collect {
    fn publish(&mut self, port: usize, msg: MsgRef<'_>) {
        match (port, msg) {
            (0, MsgRef::Accuracy(r)) => self.reports.push(*r),
            (1, MsgRef::Irregularity(e)) => self.events.push(*e),
            _ => panic!("unexpected publish on port {port}"),
        }
    }
}

const A_LAT: f64 = 0.2e-3;
const L_LAT: f64 = 25.0;

fn bump(s: f64, s0: f64, a: f64) -> f64 {
    if (s - s0).abs() < 5.0 {
        a / 2.0 * (1.0 + (2.0 * PI * (s - s0) / 10.0).cos())
    } else {
        0.0
    }
}

/// (truth, smoothed) at sample k: s = 3 t, vertical bump 3 mm at 300 m;
/// smoothed = truth + lateral a sin(2π s/λ) (east = right of north-bound travel).
fn sample(k: usize, std_m: f64) -> (NavState, SmoothedState) {
    let origin = nalgebra::Vector3::new(0.6, 2.0, 50.0);
    let t = 1000.0 + k as f64 / 100.0;
    let s = 3.0 * (t - 1000.0);
    let up = bump(s, 300.0, 3e-3);
    let pt = blh_from_ned_offset(&origin, &nalgebra::Vector3::new(s, 0.0, -up));
    let pe = blh_from_ned_offset(
        &origin,
        &nalgebra::Vector3::new(s, A_LAT * (2.0 * PI * s / L_LAT).sin(), -up),
    );
    let mk = |p: nalgebra::Vector3<f64>| NavState {
        header: Header {
            t_s: t,
            ..Default::default()
        },
        lat_rad: p[0],
        lon_rad: p[1],
        h_m: p[2],
        vel_ned_mps: [3.0, 0.0, 0.0],
        pos_std_ned_m: [std_m; 3],
        ..Default::default()
    };
    (
        mk(pt),
        SmoothedState {
            nav: mk(pe),
            ..Default::default()
        },
    )
}

#[test]
fn sliding_buffer_keeps_the_last_cap_values() {
    let mut b = Sliding::<f64>::new(5);
    for k in 0..23 {
        b.push(k as f64);
        let n = (k + 1).min(5);
        let want: Vec<f64> = (k + 1 - n..=k).map(|x| x as f64).collect();
        assert_eq!(b.as_slice(), &want[..]);
    }
    assert!(b.is_full());
}

#[test]
fn live_metrics_with_truth_input_and_irregularity_event() {
    let mut m = MonitorStage::from_parts(
        MonitorSettings::default(),
        std::path::Path::new("."),
        &[true, true],
        &[true, true],
    )
    .unwrap();
    let mut out = Collect::default();
    let n = 60_000; // 600 s, 1800 m
    for k in 0..n {
        let (tr, sm) = sample(k, 5e-3);
        m.on_message(1, MsgRef::Nav(&tr), &mut out).unwrap();
        m.on_message(0, MsgRef::Smoothed(&sm), &mut out).unwrap();
    }
    m.on_end_of_stream(1, &mut out).unwrap();
    assert!(!m.finished());
    m.on_end_of_stream(0, &mut out).unwrap();
    assert!(m.finished());
    // one report every 10 m once the window holds 2·16+1 points
    // first at 20 m (33 grid points), then every 10 m: 20, 30, …, 1790 m
    // (the last sample is at 1799.97 m), plus a final one at end of stream
    assert_eq!(out.reports.len(), 179, "{}", out.reports.len());
    let x = PI * 5.0 / L_LAT;
    let s1 = 2f64.sqrt() * A_LAT * x.sin();
    let ad = A_LAT * x.sin() * (x.sin() / (8.0 * (x / 8.0).sin()));
    let mut checked = 0;
    for r in out.reports.iter().filter(|r| r.n_points as usize == 321) {
        // windows away from the bump (the bump is vertical, it is in truth and estimate alike)
        assert_eq!(r.with_reference, 1);
        let (g1, ga) = (r.sigma1_m[axis::LATERAL][3], r.adev_m[axis::LATERAL][3]);
        assert!((g1 - s1).abs() < 0.03 * s1, "σ1 {g1} vs {s1}");
        assert!((ga - ad).abs() < 0.08 * ad, "ADEV {ga} vs {ad}");
        assert!(r.sigma1_m[axis::VERTICAL][3] < 1e-9);
        assert!((r.rms_m[axis::LATERAL] - A_LAT / 2f64.sqrt()).abs() < 0.03 * A_LAT);
        assert_eq!(r.exceed_mask, 0);
        assert!((r.chainage_end_m - r.chainage_start_m - 200.0).abs() < 1e-6);
        checked += 1;
    }
    assert!(checked > 100);
    // the vertical bump: ΔV peaks of 3 mm at 300 ± 2.5 m (see tests/geometry_irregularity.rs)
    let v: Vec<_> = out
        .events
        .iter()
        .filter(|e| e.channel == irr_channel::VERTICAL)
        .collect();
    assert_eq!(v.len(), 2, "{:?}", out.events);
    for e in &v {
        assert!(
            ((e.chainage_m - 300.0).abs() - 2.5).abs() <= 3.0,
            "event at {}",
            e.chainage_m
        );
        assert!((e.value_m - 3e-3).abs() < 0.2 * 3e-3, "value {}", e.value_m);
        assert_eq!(e.indicator, indicator::SHORTWAVE_30M);
        assert_eq!(e.limit_m, 2e-3);
    }
    // the lateral error sinusoid (0.2 mm, 25 m) stays below the ΔV limit
    assert!(out
        .events
        .iter()
        .all(|e| e.channel == irr_channel::VERTICAL));
    assert!(
        m.summary().contains("2 irregularity events"),
        "{}",
        m.summary()
    );
}

/// Closed form of the predicted (exponential-correlation) statistics for a
/// constant std σ: ρ = exp(−Δ/ℓ), S = (1 − ρ^m)/(1 − ρ),
///   σ1² = 2σ²(1 − ρ^m),
///   AVAR = σ²/m² [m + 2 Σ_{k=1}^{m−1} (m − k) ρ^k − ρ S²].
fn predicted(sigma: f64, ell: f64, m: usize) -> (f64, f64) {
    let rho: f64 = (-0.625 / ell).exp();
    let s1 = (2.0 * sigma * sigma * (1.0 - rho.powi(m as i32))).sqrt();
    let mf = m as f64;
    let var_mean: f64 = mf
        + 2.0
            * (1..m)
                .map(|k| (mf - k as f64) * rho.powi(k as i32))
                .sum::<f64>();
    let s = (1.0 - rho.powi(m as i32)) / (1.0 - rho);
    let avar = sigma * sigma / (mf * mf) * (var_mean - rho * s * s);
    (s1, avar.sqrt())
}

#[test]
fn covariance_prediction_without_reference() {
    for ell in [5000.0, 1000.0, 100.0] {
        let set = MonitorSettings {
            corr_length_m: ell,
            ..Default::default()
        };
        let mut m = MonitorStage::from_parts(
            set,
            std::path::Path::new("."),
            &[true, false],
            &[true, false],
        )
        .unwrap();
        let mut out = Collect::default();
        for k in 0..20_000 {
            let (_, sm) = sample(k, 5e-3);
            m.on_message(0, MsgRef::Smoothed(&sm), &mut out).unwrap();
        }
        let r = out.reports.last().unwrap();
        assert_eq!(r.with_reference, 0);
        assert!(r.rms_m[0].is_nan());
        for (k, mm) in [1usize, 2, 4, 8, 16].iter().enumerate() {
            let (s1, ad) = predicted(5e-3, ell, *mm);
            for a in 0..3 {
                assert!(
                    (r.sigma1_m[a][k] - s1).abs() < 1e-9 * s1 + 1e-15,
                    "σ1 {} vs {s1}",
                    r.sigma1_m[a][k]
                );
                // (the double sum cancels to ~1e-10 relative)
                assert!(
                    (r.adev_m[a][k] - ad).abs() < 1e-7 * ad + 1e-15,
                    "ADEV {} vs {ad}",
                    r.adev_m[a][k]
                );
            }
        }
        // σ1(5 m) ≤ 0.67 mm and ADEV(5 m) ≤ 0.16 mm, else all three axes flagged
        let (s1, ad) = predicted(5e-3, ell, 8);
        let exceed = s1 > 0.67e-3 || ad > 0.16e-3;
        assert_eq!(exceed, ell < 2000.0, "ℓ = {ell}: σ1 {s1} ADEV {ad}");
        assert_eq!(r.exceed_mask, if exceed { 0b111 } else { 0 }, "ℓ = {ell}");
        // irregularity events flow without a reference too (not connected here)
        assert!(
            m.summary().contains("2 irregularity events"),
            "{}",
            m.summary()
        );
    }
}

#[test]
fn bad_settings_are_errors() {
    let t: toml::Table = toml::from_str("window_m = 20.0").unwrap();
    let dir = std::path::Path::new(".");
    let new = |t: &toml::Table| MonitorStage::from_table(t, dir, &[true, false], &[true, false]);
    let e = new(&t).err().map(|e| format!("{e:#}")).unwrap();
    assert!(e.contains("window_m"), "{e}");
    let t: toml::Table = toml::from_str("windw_m = 200.0").unwrap();
    let e = new(&t).err().map(|e| format!("{e:#}")).unwrap();
    assert!(e.contains("windw_m"), "{e}");
    let t: toml::Table = toml::from_str("scales_m = [0.625, 1.25, 2.5, 5.0, 7.0]").unwrap();
    let e = new(&t).err().map(|e| format!("{e:#}")).unwrap();
    assert!(e.contains("scales_m") && e.contains("7 m"), "{e}");
    let t: toml::Table = toml::from_str("reference_nav = \"nope.nav\"").unwrap();
    let e = new(&t).err().map(|e| format!("{e:#}")).unwrap();
    assert!(e.contains("nope.nav"), "{e}");
}

#[test]
fn live_metrics_against_sleeper_points() {
    // levelling / total-station points at every sleeper of the same line
    let tmp = tempfile::tempdir().unwrap();
    let origin = nalgebra::Vector3::new(0.6, 2.0, 50.0);
    let mut csv = String::from("chainage_m,lat_deg,lon_deg,h_m\n");
    for k in 0..=3000 {
        let s = k as f64 * 0.625;
        let p = blh_from_ned_offset(
            &origin,
            &nalgebra::Vector3::new(s, 0.0, -bump(s, 300.0, 3e-3)),
        );
        csv.push_str(&format!(
            "{s:.3},{:.12},{:.12},{:.6}\n",
            p[0].to_degrees(),
            p[1].to_degrees(),
            p[2]
        ));
    }
    std::fs::write(tmp.path().join("sleepers.csv"), csv).unwrap();
    let set = MonitorSettings {
        reference_points: Some("sleepers.csv".into()),
        ..Default::default()
    };
    let mut m = MonitorStage::from_parts(set, tmp.path(), &[true, false], &[true, true]).unwrap();
    let mut out = Collect::default();
    for k in 0..30_000 {
        let (_, sm) = sample(k, 5e-3);
        m.on_message(0, MsgRef::Smoothed(&sm), &mut out).unwrap();
    }
    let x = PI * 5.0 / L_LAT;
    let s1 = 2f64.sqrt() * A_LAT * x.sin();
    let full: Vec<_> = out.reports.iter().filter(|r| r.n_points == 321).collect();
    assert!(full.len() > 50);
    for r in full {
        assert_eq!(r.with_reference, 1);
        assert!(
            r.sigma1_m[axis::ALONG][3].is_nan(),
            "no along-track error against sleeper points"
        );
        assert!(
            (r.sigma1_m[axis::LATERAL][3] - s1).abs() < 0.03 * s1,
            "{} vs {s1}",
            r.sigma1_m[axis::LATERAL][3]
        );
        assert!(r.sigma1_m[axis::VERTICAL][3] < 1e-6);
        // chainage from the survey: the window spans 200 m of surveyed chainage
        assert!((r.chainage_end_m - r.chainage_start_m - 200.0).abs() < 1e-3);
    }
}
