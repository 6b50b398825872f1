//! Irregularity chain on synthetic tracks with known bumps.
//!
//! A raised-cosine bump y = A/2 (1 + cos(2π (s − s0)/W)), W = 10 m, away
//! from the chord ends gives, by eq. 8, ΔV(c) = |y(c − 2.5) − y(c + 2.5)|: two
//! peaks of exactly A at c = s0 ± 2.5 m. The test expects events within
//! ±3 m of s0 ± 2.5 m and a peak value within 5 % of A (design fitted) or 1 %
//! (design given).

use railnav::geometry::chainage::Polyline;
use railnav::geometry::irregularity::{analyse_pass, DesignSource, IrrConfig};
use railnav::msg::{indicator, irr_channel};
use std::f64::consts::PI;

fn bump(s: f64, s0: f64, a: f64) -> f64 {
    let w = 10.0;
    if (s - s0).abs() < w / 2.0 {
        a / 2.0 * (1.0 + (2.0 * PI * (s - s0) / w).cos())
    } else {
        0.0
    }
}

/// Centre line: straight north to 300 m then a right-hand circle of radius R;
/// vertical: sag parabola grade 0.2 % + s²/(2·20000). Returns NED of the
/// design and of the measured (design + bumps) points every `ds`.
fn track(
    len: f64,
    ds: f64,
    r: f64,
    bumps_v: &[(f64, f64)],
    bumps_l: &[(f64, f64)],
) -> (Vec<f64>, Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let mut ch = vec![];
    let mut des = vec![];
    let mut meas = vec![];
    let mut s = 0.0;
    while s <= len {
        let (n, e, psi) = if s <= 300.0 {
            (s, 0.0, 0.0)
        } else {
            let th = (s - 300.0) / r;
            (300.0 + r * th.sin(), r * (1.0 - th.cos()), th)
        };
        let up = 0.002 * s + s * s / 40000.0;
        let dv: f64 = bumps_v.iter().map(|&(s0, a)| bump(s, s0, a)).sum();
        let dl: f64 = bumps_l.iter().map(|&(s0, a)| bump(s, s0, a)).sum();
        // lateral bump to the right of the direction of travel
        let (rn, re) = (-psi.sin(), psi.cos());
        ch.push(s);
        des.push([n, e, -up]);
        meas.push([n + dl * rn, e + dl * re, -(up + dv)]);
        s += ds;
    }
    (ch, des, meas)
}

fn check_events(
    ev: &[railnav::geometry::irregularity::IrrEvent],
    ch: u8,
    s0: f64,
    a: f64,
    tol_rel: f64,
) {
    let found: Vec<_> = ev
        .iter()
        .filter(|e| {
            e.channel == ch
                && e.indicator == indicator::SHORTWAVE_30M
                && (e.chainage_m - s0).abs() < 10.0
        })
        .collect();
    assert!(
        !found.is_empty(),
        "no event near {s0} in channel {ch}: {ev:?}"
    );
    for e in &found {
        let d = (e.chainage_m - s0).abs();
        assert!(
            (d - 2.5).abs() <= 3.0,
            "event at {} for bump at {s0}",
            e.chainage_m
        );
    }
    let peak = found.iter().map(|e| e.value_m).fold(0.0, f64::max);
    assert!(
        (peak - a).abs() <= tol_rel * a,
        "peak {peak} vs amplitude {a}"
    );
}

#[test]
fn bumps_found_with_design_coordinates_on_a_curve() {
    let (ch, des, meas) = track(1000.0, 0.1, 2000.0, &[(450.0, 3e-3)], &[(700.0, 2.5e-3)]);
    let reference = Polyline::from_points(des.iter().map(|p| [p[0], p[1]]), 0.0, 0.05);
    let design = DesignSource::Coordinates {
        chainage_m: ch.clone(),
        ned_m: des.clone(),
    };
    let r = analyse_pass(&meas, &reference, &design, &IrrConfig::default()).unwrap();
    check_events(&r.events, irr_channel::VERTICAL, 450.0, 3e-3, 0.01);
    check_events(&r.events, irr_channel::LATERAL, 700.0, 2.5e-3, 0.01);
    // nothing else exceeds: all shortwave events are near the bumps
    for e in &r.events {
        assert!(
            e.indicator != indicator::LONGWAVE_300M,
            "longwave event {e:?}"
        );
        let near = if e.channel == irr_channel::VERTICAL {
            450.0
        } else {
            700.0
        };
        assert!((e.chainage_m - near).abs() < 10.0, "spurious {e:?}");
    }
    // reverse pass (decreasing chainage) gives the same events
    let mut rev = meas.clone();
    rev.reverse();
    let r2 = analyse_pass(&rev, &reference, &design, &IrrConfig::default()).unwrap();
    assert_eq!(r.events.len(), r2.events.len());
    // sections: 5 of 200 m per channel; the bump-free vertical sections have
    // a residual std at the interpolation-noise level
    assert_eq!(
        r.sections
            .iter()
            .filter(|s| s.channel == irr_channel::VERTICAL)
            .count(),
        5
    );
    let s0 = r
        .sections
        .iter()
        .find(|s| s.channel == irr_channel::VERTICAL && s.start_m == 0.0)
        .unwrap();
    assert!(s0.residual_std_m.unwrap() < 1e-6);
    let s2 = r
        .sections
        .iter()
        .find(|s| s.channel == irr_channel::VERTICAL && s.start_m == 400.0)
        .unwrap();
    // bump energy: A² (3/8) W spread over 200 m → std ≈ A sqrt(3W/1600)
    let expect = 3e-3 * (3.0f64 * 10.0 / 1600.0).sqrt();
    assert!(
        (s2.residual_std_m.unwrap() - expect).abs() < 0.1 * expect,
        "{:?} vs {expect}",
        s2.residual_std_m
    );
}

#[test]
fn bumps_found_with_fitted_design_on_vertical_curve() {
    // straight in plan (R huge) so the local cubic design is exact there
    let (_ch, des, meas) = track(1000.0, 0.1, 1e12, &[(450.0, 3e-3)], &[(700.0, 2.5e-3)]);
    let reference = Polyline::from_points(des.iter().map(|p| [p[0], p[1]]), 0.0, 0.05);
    let r = analyse_pass(
        &meas,
        &reference,
        &DesignSource::Fitted,
        &IrrConfig::default(),
    )
    .unwrap();
    check_events(&r.events, irr_channel::VERTICAL, 450.0, 3e-3, 0.05);
    check_events(&r.events, irr_channel::LATERAL, 700.0, 2.5e-3, 0.05);
    assert_eq!(r.events.len(), 4, "{:?}", r.events);
}

#[test]
fn curvature_design_on_circle_gives_no_events() {
    // design given as curvature: a circle of R = 2000 m from 300 m on
    let (_ch, des, _meas) = track(1000.0, 0.1, 2000.0, &[], &[]);
    let reference = Polyline::from_points(des.iter().map(|p| [p[0], p[1]]), 0.0, 0.05);
    let chain: Vec<f64> = (0..=1000).map(|k| k as f64).collect();
    let curv: Vec<[f64; 2]> = chain
        .iter()
        .map(|&s| [if s > 300.0 { 1.0 / 2000.0 } else { 0.0 }, 1.0 / 20000.0])
        .collect();
    let design = DesignSource::Curvature {
        chainage_m: chain,
        curv_1pm: curv,
    };
    let r = analyse_pass(&des, &reference, &design, &IrrConfig::default()).unwrap();
    // away from the curvature step at 300 m the deviations are second order
    let dv = &r.channels[1].dv_short_m;
    for (i, v) in dv.iter().enumerate() {
        let c = r.grid.chainage_m[i];
        if let Some(v) = v {
            // chords that straddle the curvature step (±32.5 m) see the
            // first-order error of the point-curvature versine model
            if (c - 300.0).abs() > 35.0 {
                assert!(*v < 2e-5, "ΔV {v} at {c}");
            }
        }
    }
    assert!(r
        .events
        .iter()
        .filter(|e| e.indicator == indicator::SHORTWAVE_30M)
        .all(|e| (e.chainage_m - 300.0).abs() < 35.0));
}
