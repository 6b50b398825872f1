//! Physics, recording and reproducibility checks of the simulator.

use nalgebra::Vector3;
use railnav::nav::earth;
use railnav::sim::engine::{SimOptions, Simulator};
use railnav::sim::output::write_survey;
use railnav::sim::scenario::{scenario, SCENARIOS};

fn sim(name: &str, seed: u64, perfect: bool) -> Simulator {
    Simulator::new(&scenario(name).unwrap(), SimOptions { seed, perfect }).unwrap()
}

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() {
    let dirs: Vec<_> = (0..3).map(|_| tempfile::tempdir().unwrap()).collect();
    for (d, seed) in dirs.iter().zip([5u64, 5, 6]) {
        let mut s = sim("smoke", seed, false);
        write_survey(&mut s, d.path(), false).unwrap();
    }
    for f in [
        "imu.txt",
        "gnss.txt",
        "truth.nav",
        "odo.txt",
        "track.csv",
        "design.csv",
        "config.yaml",
        "irregularities.csv",
        "chainage.txt",
        "sensor_truth.txt",
        "scenario.json",
    ] {
        let a = std::fs::read(dirs[0].path().join(f)).unwrap();
        let b = std::fs::read(dirs[1].path().join(f)).unwrap();
        assert!(a == b, "{f} differs between two runs with the same seed");
    }
    let a = std::fs::read(dirs[0].path().join("imu.txt")).unwrap();
    let c = std::fs::read(dirs[2].path().join("imu.txt")).unwrap();
    assert!(a != c, "another seed must give other IMU data");
    let a = std::fs::read(dirs[0].path().join("track.csv")).unwrap();
    let c = std::fs::read(dirs[2].path().join("track.csv")).unwrap();
    assert!(a != c, "another seed must give other irregularities");
}

#[test]
fn files_are_consistent() {
    let d = tempfile::tempdir().unwrap();
    let mut s = sim("smoke", 1, false);
    let sum = write_survey(&mut s, d.path(), false).unwrap();
    let read = |f: &str| std::fs::read_to_string(d.path().join(f)).unwrap();
    let imu = read("imu.txt");
    let nav = read("truth.nav");
    let n_imu = imu.lines().count() as u64;
    assert_eq!(n_imu, sum.imu_epochs);
    assert_eq!(
        nav.lines().count() as u64,
        n_imu,
        "one truth row per IMU epoch"
    );
    for (li, (a, b)) in imu.lines().zip(nav.lines()).enumerate() {
        let ta: f64 = a.split_whitespace().next().unwrap().parse().unwrap();
        let cols: Vec<&str> = b.split_whitespace().collect();
        assert_eq!(cols.len(), 11, "truth.nav line {}", li + 1);
        assert_eq!(a.split_whitespace().count(), 7, "imu.txt line {}", li + 1);
        let tb: f64 = cols[1].parse().unwrap();
        assert!((ta - tb).abs() < 1e-9);
        // lat/lon with >= 11 decimals
        assert!(cols[2].split('.').nth(1).unwrap().len() >= 11);
    }
    let gnss = read("gnss.txt");
    assert_eq!(gnss.lines().count() as u64, sum.gnss_fixes);
    assert!(gnss.lines().all(|l| l.split_whitespace().count() == 7));
    let cfg = read("config.yaml");
    for key in [
        "imupath:",
        "gnsspath:",
        "outputpath:",
        "imudatalen: 7",
        "imudatarate: 200",
        "starttime:",
        "endtime:",
        "initpos:",
        "initvel:",
        "initatt:",
        "initgyrbias:",
        "initaccbias:",
        "initgyrscale:",
        "initaccscale:",
        "initposstd:",
        "initvelstd:",
        "initattstd:",
        "imunoise:",
        "  arw:",
        "  vrw:",
        "  gbstd:",
        "  abstd:",
        "  gsstd:",
        "  asstd:",
        "  corrtime:",
        "antlever:",
        "mode: nhc",
        "wheellever:",
        "installangle:",
        "nhcstd:",
        "nhcplay:",
        "odopath:",
        "odostd:",
        "gnssvel:",
        "smoother:",
        "fixedlag:",
    ] {
        assert!(cfg.contains(key), "config.yaml lacks {key}");
    }
    // the YAML parses and initpos is the first truth row
    let y: serde_yaml::Value = serde_yaml::from_str(&cfg).unwrap();
    let ip = y["initpos"].as_sequence().unwrap();
    let c0: Vec<f64> = nav
        .lines()
        .next()
        .unwrap()
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect();
    assert!((ip[0].as_f64().unwrap() - c0[2]).abs() < 1e-10);
    assert!((ip[1].as_f64().unwrap() - c0[3]).abs() < 1e-10);
}

#[test]
fn nhc_exact_without_body_motion_and_slightly_violated_with_it() {
    for (body, lo, hi) in [(false, 0.0, 1e-10), (true, 1e-4, 3e-2)] {
        let mut sc = scenario("sample").unwrap();
        sc.body.enabled = body;
        let mut s = Simulator::new(
            &sc,
            SimOptions {
                seed: 3,
                perfect: true,
            },
        )
        .unwrap();
        let l = s.trolley.l_wheel_b;
        let c_bv = s.trolley.c_bv;
        let mut max_lat: f64 = 0.0;
        while let Some(e) = s.next_epoch() {
            if e.k % 20 != 0 {
                continue;
            }
            let k = &e.kin;
            // paper eq. 20 with ω_eb (exact; the paper's ω_nb differs by ω_en ~ 5e-7 rad/s)
            let v_w = c_bv * (k.c_be.transpose() * k.v_e + k.omega_eb_b.cross(&l));
            max_lat = max_lat.max(v_w[1].abs()).max(v_w[2].abs());
        }
        assert!(
            max_lat >= lo && max_lat < hi,
            "body motion {body}: max lateral/vertical wheel velocity {max_lat} m/s"
        );
        eprintln!("body motion {body}: max NHC violation {:.3e} m/s", max_lat);
    }
}

#[test]
fn stationary_increments_are_earth_rate_and_normal_gravity() {
    let mut s = sim("smoke", 2, true);
    let e = s.next_epoch().unwrap();
    let dt = s.dt_s;
    let t = e.truth;
    let c_nb = t.c_bn.transpose();
    let w = c_nb * earth::wie_n(t.blh[0]) * dt;
    let g = -(c_nb * earth::gravity_n(t.blh[0], t.blh[2])) * dt;
    assert!(
        (e.dtheta_rad - w).norm() < 1e-21,
        "{} vs {}",
        e.dtheta_rad,
        w
    );
    assert!((e.dvel_mps - g).norm() < 1e-15, "{} vs {}", e.dvel_mps, g);
}

#[test]
fn quadrature_matches_fine_composite_rule() {
    // test-only reference: 4000-panel midpoint rule. Δθ is checked on intervals
    // that cross a chainage breakpoint (where ω has a kink) and on ordinary
    // ones; Δv on ordinary ones (across a breakpoint Δv also holds the
    // lever-arm impulse, checked by velocity_increments_reproduce_truth_velocity_changes).
    let mut s = sim("sample", 4, true);
    let dt = s.dt_s;
    let bps: Vec<f64> = s.trolley.track.breakpoints_m.clone();
    let mut crossing = vec![];
    let mut t = 8.0;
    while t < s.motion.duration_s {
        let (a, b) = (s.motion.at(t).s, s.motion.at(t + dt).s);
        if bps.iter().any(|&c| (a - c) * (b - c) < 0.0) {
            crossing.push(t);
        }
        t += dt;
    }
    assert!(crossing.len() >= 5, "only {} crossings", crossing.len());
    let ordinary = [30.0025, 45.1234, 70.5, 100.0];
    for (&ta, is_crossing) in crossing
        .iter()
        .map(|t| (t, true))
        .chain(ordinary.iter().map(|t| (t, false)))
    {
        let (dth, dv, _) = s.increments(ta, ta + dt);
        let n = 4000;
        let (mut rth, mut rv) = (Vector3::zeros(), Vector3::zeros());
        for i in 0..n {
            let t = ta + (i as f64 + 0.5) * dt / n as f64;
            let (_, k) = s.kinematics_at(t);
            rth += k.omega_ib_b * (dt / n as f64);
            rv += k.f_b * (dt / n as f64);
        }
        let eth = (dth - rth).norm();
        // across a cant-ramp end ω itself jumps (by ≈ 2e-3 rad/s): the midpoint
        // reference then errs by up to (dt/n)·jump/2 ≈ 1.3e-9 rad, whereas an
        // unsplit Gauss rule would err by ~ dt·jump/4 ≈ 3e-6 rad
        let tol = if is_crossing { 5e-9 } else { 1e-12 };
        assert!(eth < tol, "dθ at {ta}: {eth:e}");
        if !is_crossing {
            let ev = (dv - rv).norm();
            assert!(ev < 1e-11, "dv at {ta}: {ev:e}");
        }
    }
}

#[test]
fn velocity_increments_reproduce_truth_velocity_changes() {
    // Over every interval, C_b^e Δv (with sculling) + (g − 2Ω×v)dt equals the
    // truth Δv_e to < 1e-7 m/s (the two-sample sculling and midpoint terms are
    // second order; the largest residual is at the lever-arm impulses).
    let mut s = sim("sample", 4, true);
    let dt = s.dt_s;
    let wie = Vector3::new(0.0, 0.0, earth::WGS84_WIE_RADPS);
    let mut prev = s.next_epoch().unwrap();
    let mut worst: f64 = 0.0;
    while let Some(e) = s.next_epoch() {
        let c = prev.kin.c_be;
        let dv_b = e.dvel_mps
            + 0.5 * e.dtheta_rad.cross(&e.dvel_mps)
            + (prev.dtheta_rad.cross(&e.dvel_mps) + prev.dvel_mps.cross(&e.dtheta_rad)) / 12.0;
        let (_, km) = s.kinematics_at(e.t_rel_s - dt / 2.0);
        let b = km.blh;
        let g = earth::cne(b[0], b[1]) * earth::gravity_n(b[0], b[2]);
        let pred = c * dv_b - 0.5 * dt * wie.cross(&(c * e.dvel_mps))
            + (g - 2.0 * wie.cross(&km.v_e)) * dt;
        worst = worst.max((pred - (e.kin.v_e - prev.kin.v_e)).norm());
        prev = e;
    }
    eprintln!("worst one-step velocity residual {worst:.3e} m/s");
    assert!(worst < 1e-7, "worst {worst}");
}

#[test]
fn irregularities_are_recorded_and_put_in() {
    let d = tempfile::tempdir().unwrap();
    let mut s = sim("sample", 11, false);
    write_survey(&mut s, d.path(), false).unwrap();
    let comps = std::fs::read_to_string(d.path().join("irregularities.csv")).unwrap();
    let mut sums: std::collections::HashMap<String, Vec<(f64, f64, f64)>> = Default::default();
    for l in comps.lines().skip(1) {
        let c: Vec<&str> = l.split(',').collect();
        let (k, a, p): (f64, f64, f64) = (
            c[1].parse().unwrap(),
            c[3].parse().unwrap(),
            c[4].parse().unwrap(),
        );
        let lam: f64 = c[2].parse().unwrap();
        assert!((0.9..=160.0).contains(&lam), "wavelength {lam}");
        sums.entry(c[0].to_string()).or_default().push((k, a, p));
    }
    let ev = |name: &str, s: f64| -> f64 {
        sums[name]
            .iter()
            .map(|&(k, a, p)| a * (k * s + p).sin())
            .sum()
    };
    let track = std::fs::read_to_string(d.path().join("track.csv")).unwrap();
    let hdr: Vec<&str> = track.lines().next().unwrap().split(',').collect();
    let col = |n: &str| hdr.iter().position(|h| *h == n).unwrap();
    let (ci, cv, cl, cn, ce, cd) = (
        col("chainage_m"),
        col("vertical_irr_m"),
        col("lateral_irr_m"),
        col("north_m"),
        col("east_m"),
        col("down_m"),
    );
    let mut n = 0;
    let mut max_v: f64 = 0.0;
    let mut prev_s: Option<f64> = None;
    for l in track.lines().skip(1) {
        let c: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
        let s_m = c[ci];
        if let Some(p) = prev_s {
            assert!((s_m - p - 0.625f64).abs() < 1e-9, "sleepers every 0.625 m");
        }
        prev_s = Some(s_m);
        assert!((c[cv] - ev("vertical", s_m)).abs() < 2e-7);
        assert!((c[cl] - ev("lateral", s_m)).abs() < 2e-7);
        max_v = max_v.max(c[cv].abs());
        // the contact point is the design point offset by the irregularities
        let dsg = s.trolley.track.design(s_m);
        let psi = dsg.heading_rad;
        let off_n = c[cn] - dsg.p_t_m[0];
        let off_e = c[ce] - dsg.p_t_m[1];
        let lat = -off_n * psi.sin() + off_e * psi.cos();
        assert!(
            (lat - c[cl]).abs() < 2e-6,
            "lateral offset {lat} vs {}",
            c[cl]
        );
        // vertical: the irregularity plus the (tiny) change of the curvature term
        assert!((c[cd] - dsg.p_t_m[2] - c[cv]).abs() < 2e-6);
        n += 1;
    }
    assert!(n > 200);
    assert!(
        max_v > 1e-3 && max_v < 2e-2,
        "vertical irregularity peak {max_v}"
    );
}

#[test]
fn gnss_errors_follow_reported_std_and_outages_drop_fixes() {
    let mut s = sim("outage", 21, false);
    let (mut n, mut sq) = (0, Vector3::zeros());
    let mut dropped_in_window = 0;
    while let Some(e) = s.next_epoch() {
        if let Some(g) = e.gnss {
            let d = earth::dr_matrix(&g.true_blh) * (g.blh - g.true_blh);
            if !g.outlier {
                sq += d.component_mul(&d);
                n += 1;
            }
            assert!(!(100.0..130.0).contains(&e.t_rel_s) && !(250.0..310.0).contains(&e.t_rel_s));
        } else if e.k % 200 == 0 && (100.0..130.0).contains(&e.t_rel_s) {
            dropped_in_window += 1;
        }
    }
    assert_eq!(dropped_in_window, 30);
    assert_eq!(s.gnss_errors.n_outage_dropped, 90);
    let rms = (sq / n as f64).map(f64::sqrt);
    let rep = Vector3::from(s.scenario.gnss.white_std_ned_m)
        .zip_map(&Vector3::from(s.scenario.gnss.gm_std_ned_m), |a, b| {
            (a * a + b * b).sqrt()
        });
    for i in 0..3 {
        assert!(
            rms[i] > 0.4 * rep[i] && rms[i] < 1.6 * rep[i],
            "axis {i}: rms {} vs {}",
            rms[i],
            rep[i]
        );
    }
}

#[test]
fn every_listed_scenario_builds() {
    for (name, _) in SCENARIOS {
        let s = sim(name, 1, false);
        assert!(s.n_epochs > 1000, "{name}");
    }
    assert!(scenario("nope").is_err());
    let smoke = sim("smoke", 1, false);
    assert!((50.0..80.0).contains(&smoke.motion.duration_s));
    let st = sim("straight_1km", 1, false);
    assert!(st.motion.duration_s > 30.0 * 60.0 && st.motion.duration_s < 45.0 * 60.0);
    assert_eq!(st.scenario.motion.legs.len(), 6, "3 round trips");
}

#[test]
fn return_pass_moves_backwards_in_body_frame() {
    let mut s = sim("smoke", 1, true);
    let mut seen_fwd = false;
    let mut seen_back = false;
    while let Some(e) = s.next_epoch() {
        let v_b = e.kin.c_be.transpose() * e.kin.v_e;
        if e.motion.sdot > 2.0 {
            assert!(v_b[0] > 1.9);
            seen_fwd = true;
        }
        if e.motion.sdot < -2.0 {
            assert!(v_b[0] < -1.9, "pulled back without turning: v_b = {v_b}");
            seen_back = true;
        }
    }
    assert!(seen_fwd && seen_back);
}

#[test]
fn antenna_lever_arm_and_gnss_velocity() {
    // r_ant − r_imu = C_b^e l_gnss exactly; antenna velocity = v_imu + C_b^e (ω_eb × l)
    let s = sim("sample", 2, true);
    let l = s.trolley.l_gnss_b;
    for t in [3.0, 25.0, 40.0, 90.0] {
        let (blh, v_n) = s.antenna_truth(t);
        let (_, k) = s.kinematics_at(t);
        let r_ant = earth::blh_to_ecef(&blh);
        assert!((r_ant - k.r_e - k.c_be * l).norm() < 1e-8, "t={t}");
        let c_en = earth::cne(k.blh[0], k.blh[1]).transpose();
        let v_exp = c_en * (k.v_e + k.c_be * k.omega_eb_b.cross(&l));
        // the antenna's own n frame differs from the IMU's by ~1e-7 rad
        assert!((v_n - v_exp).norm() < 1e-6, "t={t}: {v_n} vs {v_exp}");
    }
}

#[test]
fn odometer_measures_the_rolled_distance() {
    // perfect: Σ ddist = signed arc length along the rail; with errors: scale + quantisation
    for (perfect, tol) in [(true, 1e-6), (false, 1e-3)] {
        let mut s = sim("smoke", 8, perfect);
        let mut total = 0.0;
        let mut n = 0;
        while let Some(e) = s.next_epoch() {
            if let Some(o) = e.odo {
                total += o.ddist_m;
                assert!((o.dt_s - 0.02).abs() < 1e-12);
                n += 1;
            }
        }
        // forward 20 → 120 m then back to 80 m: net = ∫₂₀⁸⁰ |P'(s)| ds (the rail's
        // 3-D arc length, > 60 m by grades and irregularity slopes), by Simpson in s
        let tr = &s.trolley.track;
        let speed = |x: f64| {
            let r = tr.series(x, true);
            (r.p[0].0[1].powi(2) + r.p[1].0[1].powi(2) + r.p[2].0[1].powi(2)).sqrt()
        };
        let (a, b, n_s) = (20.0, 80.0, 60_000);
        let h = (b - a) / n_s as f64;
        let mut arc = speed(a) + speed(b);
        for i in 1..n_s {
            arc += speed(a + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
        }
        arc *= h / 3.0;
        assert!(arc > 60.0 && arc < 60.001);
        let scale = if perfect {
            1.0
        } else {
            1.0 + s.scenario.odo.scale_error_ppm * 1e-6
        };
        assert!(
            (total - arc * scale).abs() < tol,
            "perfect {perfect}: {total} vs {}",
            arc * scale
        );
        assert!(n > 3000);
    }
}
