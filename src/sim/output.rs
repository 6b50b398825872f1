//! Survey files: KF-GINS formats (imu.txt, gnss.txt, truth.nav), odo.txt,
//! track.csv (rail contact point truth at every sleeper and the irregularities
//! put in), irregularities.csv (the spectra components), design.csv,
//! chainage.txt, sensor_truth.txt, gnss_truth.txt, config.yaml, scenario.json.
//!
//! File formats (space separated, no header, as KF-GINS reads them). Times
//! have 4 decimals (IMU rates up to 10 kHz); IMU increments 14 significant
//! digits (relative rounding 5e-15: far below any sensor error);
//! lat/lon 11 decimals of a degree (≈ 1 µm):
//! - imu.txt: t_sow, Δθx, Δθy, Δθz [rad], Δvx, Δvy, Δvz [m/s]; body FRD,
//!   increments over (t − dt, t] (see [`super::engine`]);
//! - gnss.txt: t_sow, lat_deg, lon_deg, h_m, std_n_m, std_e_m, std_d_m (antenna);
//! - truth.nav: week, sow, lat_deg, lon_deg, h_m, vN, vE, vD [m/s], roll, pitch, yaw [deg] (IMU centre);
//! - odo.txt: t_sow, ddist_m (signed distance over the odometer interval), speed_mps;
//! - chainage.txt: t_sow, chainage_m (of the contact point), dist_m (travelled), speed_mps (signed, along the rail);
//! - sensor_truth.txt (1 Hz): t_sow, gyro bias xyz [deg/h], acc bias xyz [mGal], gyro scale xyz [ppm], acc scale xyz [ppm];
//! - gnss_truth.txt: t_sow, true antenna lat_deg, lon_deg, h_m, outlier flag (0/1).

use super::engine::{Epoch, SimOptions, Simulator};
use super::sensors::{ImuErrors, DEG_H_TO_RADPS};
use crate::nav::earth;
use anyhow::Context;
use nalgebra::Vector3;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

/// mGal → m/s².
const MGAL: f64 = 1e-5;

/// Sleeper spacing, m.
pub const SLEEPER_SPACING_M: f64 = 0.625;

/// What a run wrote and how long it took.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct SimSummary {
    pub scenario: String,
    pub seed: u64,
    pub perfect: bool,
    pub imu_epochs: u64,
    pub gnss_fixes: u64,
    pub gnss_outage_dropped: u64,
    pub gnss_outliers: u64,
    pub odo_samples: u64,
    pub sleepers: u64,
    pub duration_s: f64,
    pub distance_m: f64,
    pub generation_time_s: f64,
    pub files: Vec<String>,
}

fn create(dir: &Path, name: &str, files: &mut Vec<String>) -> anyhow::Result<BufWriter<File>> {
    let p = dir.join(name);
    let f = File::create(&p).with_context(|| format!("cannot create {}", p.display()))?;
    files.push(name.to_string());
    Ok(BufWriter::with_capacity(1 << 20, f))
}

fn deg(v: f64) -> f64 {
    v.to_degrees()
}

/// Write one imu.txt row.
#[inline]
pub fn write_imu_row(
    w: &mut impl Write,
    t_sow: f64,
    dth: &Vector3<f64>,
    dv: &Vector3<f64>,
) -> std::io::Result<()> {
    writeln!(
        w,
        "{:.4} {:.13e} {:.13e} {:.13e} {:.13e} {:.13e} {:.13e}",
        t_sow, dth[0], dth[1], dth[2], dv[0], dv[1], dv[2]
    )
}

/// Write one truth.nav row.
#[inline]
pub fn write_nav_row(w: &mut impl Write, week: u32, e: &Epoch) -> std::io::Result<()> {
    let t = &e.truth;
    writeln!(
        w,
        "{} {:.4} {:.11} {:.11} {:.5} {:.6} {:.6} {:.6} {:.8} {:.8} {:.8}",
        week,
        e.t_sow_s,
        deg(t.blh[0]),
        deg(t.blh[1]),
        t.blh[2],
        t.vel_ned_mps[0] + 0.0,
        t.vel_ned_mps[1] + 0.0,
        t.vel_ned_mps[2] + 0.0,
        deg(t.rpy_rad[0]),
        deg(t.rpy_rad[1]),
        deg(t.rpy_rad[2])
    )
}

/// Generate the survey of `sim` into `out`.
pub fn write_survey(
    sim: &mut Simulator,
    out: &Path,
    show_progress: bool,
) -> anyhow::Result<SimSummary> {
    let started = std::time::Instant::now();
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut files = Vec::new();
    let mut ef = EpochFiles::create(out, sim.scenario.odo.enabled, &mut files)?;
    let pb = epoch_progress(sim, show_progress);
    let mut first: Option<Epoch> = None;
    let mut last_t = 0.0;
    let every_1hz = (sim.scenario.imu_rate_hz.round() as u64).max(1);
    let mut dist = 0.0;
    while let Some(e) = sim.next_epoch() {
        ef.write_epoch(sim.scenario.gps_week, &e)?;
        if e.k % every_1hz == 0 {
            ef.write_sensor_truth(e.t_sow_s, &sim.imu_errors)?;
            pb.set_position(e.k);
        }
        last_t = e.t_sow_s;
        dist = e.dist_m;
        if first.is_none() {
            first = Some(e);
        }
    }
    pb.finish_and_clear();
    ef.flush()?;
    let first = first.context("simulation produced no epochs")?;
    let sleepers = write_track(sim, out, &mut files)?;
    write_design(sim, out, &mut files)?;
    write_irregularities(sim, out, &mut files)?;
    write_config(sim, out, &first, last_t, &mut files)?;
    let mut summary = SimSummary {
        scenario: sim.scenario.name.clone(),
        seed: sim.options.seed,
        perfect: sim.options.perfect,
        imu_epochs: sim.n_epochs,
        gnss_fixes: sim.n_gnss,
        gnss_outage_dropped: sim.gnss_errors.n_outage_dropped,
        gnss_outliers: sim.gnss_errors.n_outliers,
        odo_samples: sim.n_odo,
        sleepers,
        duration_s: (sim.n_epochs.saturating_sub(1)) as f64 * sim.dt_s,
        distance_m: dist,
        generation_time_s: started.elapsed().as_secs_f64(),
        files: files.clone(),
    };
    write_scenario_json(sim, out, &summary)?;
    summary.files.push("scenario.json".into());
    Ok(summary)
}

/// The progress bar of the epochs (hidden unless `show`).
fn epoch_progress(sim: &Simulator, show: bool) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let pb = indicatif::ProgressBar::new(sim.n_epochs);
    pb.set_style(
        indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} epochs ({eta})")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    pb.set_message(format!("sim {}", sim.scenario.name));
    pb
}

/// The files written per epoch.
struct EpochFiles {
    imu: BufWriter<File>,
    gnss: BufWriter<File>,
    gtruth: BufWriter<File>,
    nav: BufWriter<File>,
    chain: BufWriter<File>,
    sens: BufWriter<File>,
    odo: Option<BufWriter<File>>,
}

impl EpochFiles {
    fn create(out: &Path, with_odo: bool, files: &mut Vec<String>) -> anyhow::Result<Self> {
        Ok(Self {
            imu: create(out, "imu.txt", files)?,
            gnss: create(out, "gnss.txt", files)?,
            gtruth: create(out, "gnss_truth.txt", files)?,
            nav: create(out, "truth.nav", files)?,
            chain: create(out, "chainage.txt", files)?,
            sens: create(out, "sensor_truth.txt", files)?,
            odo: if with_odo {
                Some(create(out, "odo.txt", files)?)
            } else {
                None
            },
        })
    }

    /// The rows of epoch `e`: IMU, truth, chainage, and GNSS and odometer
    /// when the epoch has them.
    fn write_epoch(&mut self, week: u32, e: &Epoch) -> anyhow::Result<()> {
        write_imu_row(&mut self.imu, e.t_sow_s, &e.dtheta_rad, &e.dvel_mps)?;
        write_nav_row(&mut self.nav, week, e)?;
        writeln!(
            self.chain,
            "{:.4} {:.5} {:.5} {:.5}",
            e.t_sow_s, e.motion.s, e.dist_m, e.kin.rail_speed_mps
        )?;
        if let Some(g) = &e.gnss {
            writeln!(
                self.gnss,
                "{:.6} {:.12} {:.12} {:.6} {:.6} {:.6} {:.6}",
                e.t_sow_s,
                deg(g.blh[0]),
                deg(g.blh[1]),
                g.blh[2],
                g.std_ned_m[0],
                g.std_ned_m[1],
                g.std_ned_m[2]
            )?;
            writeln!(
                self.gtruth,
                "{:.6} {:.12} {:.12} {:.6} {}",
                e.t_sow_s,
                deg(g.true_blh[0]),
                deg(g.true_blh[1]),
                g.true_blh[2],
                g.outlier as u8
            )?;
        }
        if let (Some(o), Some(w)) = (&e.odo, self.odo.as_mut()) {
            writeln!(
                w,
                "{:.6} {:.6} {:.6}",
                e.t_sow_s,
                o.ddist_m,
                o.ddist_m / o.dt_s
            )?;
        }
        Ok(())
    }

    /// One sensor_truth.txt row: the total IMU errors at `t_sow_s`.
    fn write_sensor_truth(&mut self, t_sow_s: f64, ie: &ImuErrors) -> anyhow::Result<()> {
        let gb = ie.total_gyro_bias() / DEG_H_TO_RADPS;
        let ab = ie.total_acc_bias() / MGAL;
        let gs = ie.gyro_scale * 1e6;
        let as_ = ie.acc_scale * 1e6;
        writeln!(
            self.sens,
            "{:.6} {:.6} {:.6} {:.6} {:.6} {:.6} {:.6} {:.3} {:.3} {:.3} {:.3} {:.3} {:.3}",
            t_sow_s,
            gb[0],
            gb[1],
            gb[2],
            ab[0],
            ab[1],
            ab[2],
            gs[0],
            gs[1],
            gs[2],
            as_[0],
            as_[1],
            as_[2]
        )?;
        Ok(())
    }

    fn flush(&mut self) -> anyhow::Result<()> {
        for w in [
            &mut self.imu,
            &mut self.gnss,
            &mut self.gtruth,
            &mut self.nav,
            &mut self.chain,
            &mut self.sens,
        ] {
            w.flush()?;
        }
        if let Some(w) = self.odo.as_mut() {
            w.flush()?;
        }
        Ok(())
    }
}

/// scenario.json: the generator, the seed, the scenario and the summary.
fn write_scenario_json(sim: &Simulator, out: &Path, summary: &SimSummary) -> anyhow::Result<()> {
    let meta = serde_json::json!({
        "generator": format!("railnav {} sim", env!("CARGO_PKG_VERSION")),
        "seed": sim.options.seed,
        "perfect": sim.options.perfect,
        "imu_profile": sim.profile,
        "scenario": sim.scenario,
        "summary": {
            "imu_epochs": summary.imu_epochs,
            "gnss_fixes": summary.gnss_fixes,
            "gnss_outage_dropped": summary.gnss_outage_dropped,
            "gnss_outliers": summary.gnss_outliers,
            "odo_samples": summary.odo_samples,
            "sleepers": summary.sleepers,
            "duration_s": summary.duration_s,
            "distance_m": summary.distance_m,
        },
    });
    let p = out.join("scenario.json");
    std::fs::write(&p, serde_json::to_string_pretty(&meta)? + "\n")
        .with_context(|| format!("cannot write {}", p.display()))?;
    Ok(())
}

/// Sleeper chainages covering the travelled range.
pub fn sleeper_chainages(sim: &Simulator) -> Vec<f64> {
    let s0 = sim.trolley.track.s_begin_m;
    let lo = ((sim.motion.s_min_m - s0) / SLEEPER_SPACING_M).floor() as i64;
    let hi = ((sim.motion.s_max_m - s0) / SLEEPER_SPACING_M).ceil() as i64;
    (lo..=hi)
        .map(|i| s0 + i as f64 * SLEEPER_SPACING_M)
        .collect()
}

fn write_track(sim: &Simulator, out: &Path, files: &mut Vec<String>) -> anyhow::Result<u64> {
    let tr = &sim.trolley.track;
    let mut w = create(out, "track.csv", files)?;
    writeln!(
        w,
        "chainage_m,lat_deg,lon_deg,h_m,north_m,east_m,down_m,design_lat_deg,design_lon_deg,design_h_m,vertical_irr_m,lateral_irr_m,crosslevel_irr_rad,cant_rad"
    )?;
    let mut n = 0;
    for s in sleeper_chainages(sim) {
        let r = tr.series(s, true);
        let p = Vector3::new(r.p[0].v(), r.p[1].v(), r.p[2].v());
        let blh = earth::ecef_to_blh(&tr.t_to_ecef(&p));
        let d = tr.design(s);
        let dblh = earth::ecef_to_blh(&tr.t_to_ecef(&d.p_t_m));
        let irr = tr.irregularities(s);
        writeln!(
            w,
            "{:.4},{:.12},{:.12},{:.6},{:.6},{:.6},{:.6},{:.12},{:.12},{:.6},{:.7},{:.7},{:.9},{:.9}",
            s,
            deg(blh[0]),
            deg(blh[1]),
            blh[2],
            p[0],
            p[1],
            p[2],
            deg(dblh[0]),
            deg(dblh[1]),
            dblh[2],
            irr.vertical_m,
            irr.lateral_m,
            irr.crosslevel_rad,
            d.cant_rad
        )?;
        n += 1;
    }
    w.flush()?;
    Ok(n)
}

fn write_design(sim: &Simulator, out: &Path, files: &mut Vec<String>) -> anyhow::Result<()> {
    let tr = &sim.trolley.track;
    let mut w = create(out, "design.csv", files)?;
    writeln!(
        w,
        "chainage_m,lat_deg,lon_deg,h_m,north_m,east_m,down_m,heading_deg,curv_h_1pm,curv_v_1pm,design_h_m,grade,cant_rad,v10_h_m,v10_v_m"
    )?;
    // Columns as geometry::design reads them: curv_h_1pm = dψ/ds (positive
    // turning right), curv_v_1pm = d(grade)/ds (positive sag), v10_h_m / v10_v_m
    // = 10 m mid-chord versines (offset right of the chord / above it, so that
    // v = −κ C²/8 for constant curvature).
    let half = 5.0;
    for s in sleeper_chainages(sim) {
        let d = tr.design(s);
        let blh = earth::ecef_to_blh(&tr.t_to_ecef(&d.p_t_m));
        let a = tr.design(s - half).p_t_m;
        let b = tr.design(s + half).p_t_m;
        let chord = b - a;
        let ch = Vector3::new(chord[0], chord[1], 0.0);
        let mid = d.p_t_m - a;
        // right-hand normal of the horizontal chord
        let n_h = Vector3::new(-ch[1], ch[0], 0.0) / ch.norm();
        let vh = mid.dot(&n_h);
        let frac = mid.dot(&ch) / ch.norm_squared();
        let vv = -(d.p_t_m[2] - (a[2] + frac * chord[2]));
        writeln!(
            w,
            "{:.4},{:.12},{:.12},{:.6},{:.6},{:.6},{:.6},{:.9},{:.9e},{:.9e},{:.6},{:.7},{:.9},{:.7},{:.7}",
            s,
            deg(blh[0]),
            deg(blh[1]),
            blh[2],
            d.p_t_m[0],
            d.p_t_m[1],
            d.p_t_m[2],
            deg(d.heading_rad),
            d.curvature_1pm,
            d.vertical_curvature_1pm,
            d.design_h_m,
            d.grade,
            d.cant_rad,
            vh,
            vv
        )?;
    }
    w.flush()?;
    Ok(())
}

fn write_irregularities(
    sim: &Simulator,
    out: &Path,
    files: &mut Vec<String>,
) -> anyhow::Result<()> {
    let tr = &sim.trolley.track;
    let mut w = create(out, "irregularities.csv", files)?;
    writeln!(
        w,
        "channel,wavenumber_radpm,wavelength_m,amplitude,phase_rad,unit"
    )?;
    for (name, ss, unit) in [
        ("vertical", &tr.vertical_irr, "m"),
        ("lateral", &tr.lateral_irr, "m"),
        ("crosslevel", &tr.crosslevel_irr, "rad"),
    ] {
        for &(k, a, ph) in &ss.comps {
            writeln!(
                w,
                "{name},{k:.15e},{:.9},{a:.15e},{ph:.15e},{unit}",
                std::f64::consts::TAU / k
            )?;
        }
    }
    w.flush()?;
    Ok(())
}

fn v3(v: [f64; 3], prec: usize) -> String {
    format!("[ {:.p$}, {:.p$}, {:.p$} ]", v[0], v[1], v[2], p = prec)
}

fn write_config(
    sim: &Simulator,
    out: &Path,
    first: &Epoch,
    last_t: f64,
    files: &mut Vec<String>,
) -> anyhow::Result<()> {
    let p = &sim.profile;
    let sc = &sim.scenario;
    let t = &first.truth;
    let g = p.gyro_gm_std_deg_h;
    let a_mgal = p.acc_gm_std_ug * super::sensors::UG_TO_MPS2 / MGAL;
    let bg0 = (p.gyro_bias_deg_h.powi(2) + g * g).sqrt();
    let ba0 =
        ((p.acc_bias_ug * super::sensors::UG_TO_MPS2 / MGAL).powi(2) + a_mgal * a_mgal).sqrt();
    let corr_h = p.gyro_gm_corr_time_s.max(p.acc_gm_corr_time_s) / 3600.0;
    let odo_line = if sc.odo.enabled {
        format!("odopath: \"odo.txt\"\nodostd: {:.4}\n", sc.odo.std_mps)
    } else {
        "odopath: \"\"\nodostd: 0.0\n".to_string()
    };
    // what the trolley's wheel play, bounce and rocking do to the NHC
    let viol = sim
        .trolley
        .body
        .nhc_violation_rms_mps(sc.motion.cruise_speed_mps);
    let play = sim.trolley.body.nhc_play_rms_m();
    let text = format!(
        "# railnav sim: scenario '{name}', seed {seed}{perfect}\n\
         # KF-GINS-style configuration; railnav extension keys follow the imunoise block.\n\
         imupath: \"imu.txt\"\n\
         gnsspath: \"gnss.txt\"\n\
         outputpath: \"./out\"\n\
         truthpath: \"truth.nav\"  # reference for accuracy figures\n\
         imudatalen: 7\n\
         imudatarate: {rate}\n\
         starttime: {start:.3}\n\
         endtime: {end:.3}\n\
         initpos: [ {lat:.12}, {lon:.12}, {h:.6} ]  # deg, deg, m (IMU centre)\n\
         initvel: {vel}  # m/s NED\n\
         initatt: {att}  # deg roll, pitch, yaw\n\
         initgyrbias: [ 0.0, 0.0, 0.0 ]  # deg/h\n\
         initaccbias: [ 0.0, 0.0, 0.0 ]  # mGal\n\
         initgyrscale: [ 0.0, 0.0, 0.0 ]  # ppm\n\
         initaccscale: [ 0.0, 0.0, 0.0 ]  # ppm\n\
         initposstd: [ 0.02, 0.02, 0.03 ]  # m\n\
         initvelstd: [ 0.01, 0.01, 0.01 ]  # m/s\n\
         initattstd: [ 0.01, 0.01, 0.05 ]  # deg\n\
         initbgstd: [ {bg0:.6}, {bg0:.6}, {bg0:.6} ]  # deg/h\n\
         initbastd: [ {ba0:.6}, {ba0:.6}, {ba0:.6} ]  # mGal\n\
         initsgstd: [ {gs:.3}, {gs:.3}, {gs:.3} ]  # ppm\n\
         initsastd: [ {as_:.3}, {as_:.3}, {as_:.3} ]  # ppm\n\
         imunoise:\n\
         \x20 arw: [ {arw}, {arw}, {arw} ]  # deg/sqrt(h)\n\
         \x20 vrw: [ {vrw}, {vrw}, {vrw} ]  # m/s/sqrt(h)\n\
         \x20 gbstd: [ {g}, {g}, {g} ]  # deg/h\n\
         \x20 abstd: [ {a:.6}, {a:.6}, {a:.6} ]  # mGal\n\
         \x20 gsstd: [ {gs}, {gs}, {gs} ]  # ppm\n\
         \x20 asstd: [ {as_}, {as_}, {as_} ]  # ppm\n\
         \x20 corrtime: {corr_h}  # h\n\
         antlever: {ant}  # m, IMU -> GNSS antenna, body FRD\n\
         # railnav extensions\n\
         mode: nhc\n\
         wheellever: {wheel}  # m, IMU -> rail contact point, body FRD\n\
         installangle: {inst}  # deg, IMU body w.r.t. trolley frame (roll, pitch, yaw)\n\
         # the simulated body motion's RMS NHC violation at the contact point at {cruise} m/s:\n\
         # [ {viol_lat:.6}, {viol_vert:.6} ] m/s (lateral, vertical); nhcstd below is tighter on purpose\n\
         # (the filter default; the consistent alternative and its cost: docs/nav.md, Consistency)\n\
         # the wheel-point displacement behind it (RMS), whose leak through the tight NHC the\n\
         # filter adds to its published covariance (consider term; docs/nav.md, Consistency):\n\
         nhcplay: [ {play_lat:.6e}, {play_vert:.6e} ]  # m, lateral and vertical\n\
         nhcstd: [ {nhc_lat}, {nhc_vert} ]  # m/s, lateral and vertical\n\
         nhcrate: {nhc_rate}  # Hz\n\
         gpsweek: {week}\n\
         {odo_line}\
         gnssvel: false\n\
         smoother: rts\n\
         fixedlag: {fixed_lag}  # s (the default)\n",
        name = sc.name,
        seed = sim.options.seed,
        perfect = if sim.options.perfect {
            " (perfect: no sensor errors)"
        } else {
            ""
        },
        rate = sc.imu_rate_hz,
        start = first.t_sow_s,
        end = last_t,
        lat = deg(t.blh[0]),
        lon = deg(t.blh[1]),
        h = t.blh[2],
        vel = v3([t.vel_ned_mps[0], t.vel_ned_mps[1], t.vel_ned_mps[2]], 6),
        att = v3([deg(t.rpy_rad[0]), deg(t.rpy_rad[1]), deg(t.rpy_rad[2])], 9),
        bg0 = bg0,
        ba0 = ba0,
        gs = p.gyro_scale_ppm,
        as_ = p.acc_scale_ppm,
        arw = p.arw_deg_sqrt_h,
        vrw = p.vrw_mps_sqrt_h,
        g = g,
        a = a_mgal,
        corr_h = corr_h,
        ant = v3(sc.mount.gnss_lever_m, 4),
        wheel = v3(sc.mount.wheel_lever_m, 4),
        inst = v3(sc.mount.mount_rpy_deg, 4),
        nhc_lat = sc.nhc_std_mps[0],
        nhc_vert = sc.nhc_std_mps[1],
        cruise = sc.motion.cruise_speed_mps,
        viol_lat = viol[0],
        viol_vert = viol[1],
        play_lat = play[0],
        play_vert = play[1],
        nhc_rate = crate::nav::config::DEFAULT_NHC_RATE_HZ,
        week = sc.gps_week,
        odo_line = odo_line,
        fixed_lag = crate::io::config::DEFAULT_FIXED_LAG_S,
    );
    let path = out.join("config.yaml");
    std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
    files.push("config.yaml".into());
    Ok(())
}

/// Build a simulator for a named scenario (or a scenario JSON/TOML file) and write it.
pub fn generate(
    scenario_name: &str,
    options: SimOptions,
    out: &Path,
    show_progress: bool,
) -> anyhow::Result<SimSummary> {
    let sc = super::scenario::scenario(scenario_name)?;
    let mut sim = Simulator::new(&sc, options)?;
    write_survey(&mut sim, out, show_progress)
}
