//! The simulator's files as the rest of railnav reads them: the config with
//! io::config (no unknown keys, initial state = truth), the KF-GINS files with
//! io::kfgins, design.csv with geometry::design; and the self-check through
//! the files: perfect imu.txt integrated by nav::mech from config.yaml's
//! initial state follows truth.nav to < 1 mm over 60 s.

use railnav::io::config::{Config, NavMode as Mode};
use railnav::io::kfgins::{GnssReader, ImuReader, NavReader};
use railnav::nav::earth;
use railnav::nav::mech::{mechanize, ImuInc};
use railnav::nav::rotation;
use railnav::nav::state::Pva;
use railnav::sim::engine::{SimOptions, Simulator};
use railnav::sim::output::write_survey;
use railnav::sim::scenario::scenario;

#[test]
fn files_read_by_railnav_and_selfcheck_through_files() {
    let d = tempfile::tempdir().unwrap();
    let sc = scenario("smoke").unwrap();
    let mut s = Simulator::new(
        &sc,
        SimOptions {
            seed: 9,
            perfect: true,
        },
    )
    .unwrap();
    let sum = write_survey(&mut s, d.path(), false).unwrap();

    // an unknown key is a load error: the simulator writes declared keys only
    let cfg = Config::load(d.path().join("config.yaml")).unwrap();
    assert_eq!(cfg.imu_columns, 7);
    assert_eq!(cfg.imu_rate_hz, 200.0);
    assert_eq!(cfg.gps_week, sc.gps_week);
    assert_eq!(cfg.filter.mode, Mode::Nhc);
    assert_eq!(cfg.filter.ant_lever_m, sc.mount.gnss_lever_m);
    assert_eq!(cfg.filter.wheel_lever_m, sc.mount.wheel_lever_m);
    for i in 0..3 {
        assert!(
            (cfg.filter.install_angle_rad[i] - sc.mount.mount_rpy_deg[i].to_radians()).abs()
                < 1e-12
        );
    }
    assert!(cfg.odo_path.is_some());
    assert_eq!(
        cfg.truth_path.as_deref(),
        Some(d.path().join("truth.nav").as_path())
    );

    let imu: Vec<_> = ImuReader::open(&cfg.imu_path)
        .unwrap()
        .map(|r| r.unwrap())
        .collect();
    assert_eq!(imu.len() as u64, sum.imu_epochs);
    let nav: Vec<_> = NavReader::open(d.path().join("truth.nav"))
        .unwrap()
        .map(|r| r.unwrap())
        .collect();
    assert_eq!(nav.len(), imu.len());
    let gnss: Vec<_> = GnssReader::open(&cfg.gnss_path)
        .unwrap()
        .map(|r| r.unwrap())
        .collect();
    assert_eq!(gnss.len() as u64, sum.gnss_fixes);
    railnav::geometry::design::DesignFile::read(&d.path().join("design.csv")).unwrap();

    // self-check through the files, from config.yaml's initial state
    let i0 = &cfg.filter.init;
    assert!((imu[0].t_s - cfg.start_time_s).abs() < 1e-9);
    let mut pva = Pva {
        t_s: imu[0].t_s,
        blh: nalgebra::Vector3::from(i0.blh),
        vel_n: nalgebra::Vector3::from(i0.vel_ned_mps),
        q_bn: rotation::euler_to_quat(&nalgebra::Vector3::from(i0.att_rpy_rad)),
    };
    let inc = |r: &railnav::io::kfgins::ImuRecord| ImuInc {
        t_s: r.t_s,
        dt_s: 0.005,
        dtheta: nalgebra::Vector3::from(r.dtheta_rad),
        dvel: nalgebra::Vector3::from(r.dvel_mps),
    };
    let mut prev = inc(&imu[0]);
    let mut worst: f64 = 0.0;
    for k in 1..=12000 {
        let cur = inc(&imu[k]);
        pva = mechanize(&pva, &prev, &cur);
        prev = cur;
        let t = &nav[k];
        assert!((t.t_s - cur.t_s).abs() < 1e-9);
        let e = earth::ned_offset_m(
            &nalgebra::Vector3::new(t.lat_rad, t.lon_rad, t.h_m),
            &pva.blh,
        );
        worst = worst.max(e.norm());
    }
    eprintln!(
        "self-check through the files (smoke, 60 s): max position error {:.4} mm",
        worst * 1e3
    );
    // files carry lat/lon to 1e-11 deg (1 µm), h to 10 µm, attitude to 1e-8 deg
    assert!(worst < 1e-3, "{worst} m");
}
