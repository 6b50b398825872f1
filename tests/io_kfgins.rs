//! KF-GINS text readers and writers: layouts, units, separators, and every
//! error message (file, line, what was expected).

use railnav::io::kfgins::*;
use std::path::{Path, PathBuf};

fn write_tmp(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// Collects a reader to its first error, returning the error text.
fn first_err<T, I: Iterator<Item = Result<T, KfginsError>>>(it: I) -> KfginsError {
    for r in it {
        if let Err(e) = r {
            return e;
        }
    }
    panic!("expected an error")
}

fn assert_err(e: &KfginsError, path: &Path, line: u64, contains: &str) {
    let s = e.to_string();
    let prefix = format!("{}:{}: ", path.display(), line);
    assert!(
        s.starts_with(&prefix),
        "'{s}' does not start with '{prefix}'"
    );
    assert!(s.contains(contains), "'{s}' does not contain '{contains}'");
    assert_eq!(e.line(), Some(line));
}

#[test]
fn imu_reads_all_separators_comments_and_dt() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(
        d.path(),
        "imu.txt",
        "# header comment\n\
         % another\n\
         \n\
         100.000,1e-5,2e-5,3e-5,0.01,0.02,-0.049\n\
         100.005 \t 1e-5\t2e-5 3e-5 , 0.01,0.02 ,-0.049\r\n\
         // c++ style comment\n\
         100.010\t1e-5\t2e-5\t3e-5\t0.01\t0.02\t-0.049\t9.9\n",
    );
    let recs = read_imu_file(&p, 7).unwrap();
    assert_eq!(recs.len(), 3);
    assert_eq!(recs[0].t_s, 100.0);
    assert_eq!(recs[0].dt_s, 0.0);
    assert!((recs[1].dt_s - 0.005).abs() < 1e-12);
    assert!((recs[2].dt_s - 0.005).abs() < 1e-12);
    assert_eq!(recs[1].dtheta_rad, [1e-5, 2e-5, 3e-5]);
    assert_eq!(recs[1].dvel_mps, [0.01, 0.02, -0.049]);
    // imudatalen 7: the 8th column is ignored
    assert_eq!(recs[2].odo_speed_mps, None);
}

#[test]
fn imu_eighth_column_is_odometer_speed_with_imudatalen_8() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(
        d.path(),
        "imu.txt",
        "1 0 0 0 0 0 0 2.5\n2 0 0 0 0 0 0 3.0\n",
    );
    let recs = read_imu_file(&p, 8).unwrap();
    assert_eq!(recs[0].odo_speed_mps, Some(2.5));
    assert_eq!(recs[1].odo_speed_mps, Some(3.0));
}

#[test]
fn imu_too_few_columns() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(d.path(), "imu.txt", "1 0 0 0 0 0 0\n2 0 0 0 0\n");
    let e = first_err(ImuReader::open(&p).unwrap());
    assert_err(&e, &p, 2, "expected at least 7 columns");
    assert!(e.to_string().contains("found 5"));
}

#[test]
fn imu_too_few_columns_for_imudatalen() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(d.path(), "imu.txt", "1 0 0 0 0 0 0\n");
    let e = first_err(ImuReader::open_with_len(&p, 8).unwrap());
    assert_err(&e, &p, 1, "expected at least 8 columns (imudatalen");
}

#[test]
fn imu_bad_imudatalen() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(d.path(), "imu.txt", "1 0 0 0 0 0 0\n");
    let e = ImuReader::open_with_len(&p, 6).unwrap_err();
    assert!(e.to_string().contains("imudatalen must be in 7..="), "{e}");
}

#[test]
fn imu_unparsable_number_names_column() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(
        d.path(),
        "imu.txt",
        "\n# c\n1 0 0 0 0 0 0\n2 0 0 abc 0 0 0\n",
    );
    let e = first_err(ImuReader::open(&p).unwrap());
    assert_err(
        &e,
        &p,
        4,
        "column 4 (dθz rad): cannot parse 'abc' as a number",
    );
}

#[test]
fn imu_non_finite_number() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(d.path(), "imu.txt", "1 0 0 0 NaN 0 0\n");
    let e = first_err(ImuReader::open(&p).unwrap());
    assert_err(
        &e,
        &p,
        1,
        "column 5 (dvx m/s): 'NaN' is not a finite number",
    );
}

#[test]
fn imu_time_must_increase() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(d.path(), "imu.txt", "1 0 0 0 0 0 0\n1 0 0 0 0 0 0\n");
    let e = first_err(ImuReader::open(&p).unwrap());
    assert_err(&e, &p, 2, "expected strictly increasing time");
}

#[test]
fn too_many_columns() {
    let d = tempfile::tempdir().unwrap();
    let line = vec!["1"; MAX_COLUMNS + 1].join(" ");
    let p = write_tmp(d.path(), "imu.txt", &format!("{line}\n"));
    let e = first_err(ImuReader::open(&p).unwrap());
    assert_err(&e, &p, 1, "too many columns");
}

#[test]
fn reader_stops_after_first_error() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(d.path(), "imu.txt", "1 0 0 0 0 0\n2 0 0 0 0 0 0\n");
    let v: Vec<_> = ImuReader::open(&p).unwrap().collect();
    assert_eq!(v.len(), 1);
    assert!(v[0].is_err());
}

#[test]
fn missing_file_names_path() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("nope.txt");
    let e = ImuReader::open(&p).unwrap_err();
    let s = e.to_string();
    assert!(
        s.contains("nope.txt") && s.contains("cannot open for reading"),
        "{s}"
    );
    assert!(GnssReader::open(&p)
        .unwrap_err()
        .to_string()
        .contains("nope.txt"));
    assert!(NavReader::open(&p)
        .unwrap_err()
        .to_string()
        .contains("nope.txt"));
}

#[test]
fn gnss_7_and_13_columns_in_si() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(
        d.path(),
        "gnss.txt",
        "357906.000 30.4447873701 114.4718632047 20.899 0.005 0.004 0.008\n",
    );
    let r = read_gnss_file(&p).unwrap();
    assert_eq!(r.len(), 1);
    assert_eq!(r[0].t_s, 357906.0);
    assert!((r[0].lat_rad - 30.4447873701_f64.to_radians()).abs() < 1e-15);
    assert!((r[0].lon_rad - 114.4718632047_f64.to_radians()).abs() < 1e-15);
    assert_eq!(r[0].h_m, 20.899);
    assert_eq!(r[0].pos_std_ned_m, [0.005, 0.004, 0.008]);
    assert_eq!(r[0].vel_ned_mps, None);

    let p13 = write_tmp(
        d.path(),
        "gnss13.txt",
        "1.0,30,114,20,1.5,-2.5,0.1,0.01,0.02,0.03,0.04,0.05,0.06\n",
    );
    let r = read_gnss_file(&p13).unwrap();
    assert_eq!(r[0].vel_ned_mps, Some([1.5, -2.5, 0.1]));
    assert_eq!(r[0].pos_std_ned_m, [0.01, 0.02, 0.03]);
    assert_eq!(r[0].vel_std_ned_mps, Some([0.04, 0.05, 0.06]));
}

#[test]
fn gnss_wrong_column_count() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(
        d.path(),
        "gnss.txt",
        "1 30 114 20 0.1 0.1 0.1\n2 30 114 20 0.1 0.1 0.1 5\n",
    );
    let e = first_err(GnssReader::open(&p).unwrap());
    assert_err(&e, &p, 2, "expected 7 columns");
    assert!(e.to_string().contains("or 13 columns") && e.to_string().contains("found 8"));
}

#[test]
fn gnss_latitude_out_of_range() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(d.path(), "gnss.txt", "1 95 114 20 0.1 0.1 0.1\n");
    let e = first_err(GnssReader::open(&p).unwrap());
    assert_err(&e, &p, 1, "column 2 (lat deg): 95 is outside [-90, 90]");
}

#[test]
fn gnss_longitude_out_of_range() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(d.path(), "gnss.txt", "1 30 400 20 0.1 0.1 0.1\n");
    let e = first_err(GnssReader::open(&p).unwrap());
    assert_err(&e, &p, 1, "column 3 (lon deg): 400 is outside [-360, 360]");
}

#[test]
fn gnss_std_must_be_positive() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(d.path(), "gnss.txt", "1 30 114 20 0.1 0 0.1\n");
    let e = first_err(GnssReader::open(&p).unwrap());
    assert_err(&e, &p, 1, "column 6 (σE m): std 0 must be positive");
    let p = write_tmp(
        d.path(),
        "gnss13.txt",
        "1 30 114 20 0 0 0 0.1 0.1 0.1 0.1 -0.2 0.1\n",
    );
    let e = first_err(GnssReader::open(&p).unwrap());
    assert_err(&e, &p, 1, "column 12 (σvE m/s): std -0.2 must be positive");
}

#[test]
fn gnss_time_must_increase() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(
        d.path(),
        "gnss.txt",
        "2 30 114 20 0.1 0.1 0.1\n1 30 114 20 0.1 0.1 0.1\n",
    );
    let e = first_err(GnssReader::open(&p).unwrap());
    assert_err(&e, &p, 2, "expected strictly increasing time");
}

#[test]
fn gnss_bad_number() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(d.path(), "gnss.txt", "1 30 114 20 0.1 x 0.1\n");
    let e = first_err(GnssReader::open(&p).unwrap());
    assert_err(
        &e,
        &p,
        1,
        "column 6 (σE m (7 col) / vE m/s (13 col)): cannot parse 'x'",
    );
}

#[test]
fn nav_round_trip_keeps_micrometres() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("out.nav");
    let lat = 30.123456789012_f64.to_radians();
    let lon = 114.987654321098_f64.to_radians();
    let mut w = NavWriter::create(&p, 2200).unwrap();
    for k in 0..3 {
        let t = 100.0 + k as f64 * 0.005;
        w.write(
            t,
            lat + k as f64 * 1e-10,
            lon,
            20.123456,
            &[1.0, -2.0, 0.5],
            &[0.01, -0.02, 3.0],
        )
        .unwrap();
    }
    assert_eq!(w.rows(), 3);
    w.flush().unwrap();
    drop(w);
    let text = std::fs::read_to_string(&p).unwrap();
    let first = text.lines().next().unwrap();
    let cols: Vec<&str> = first.split(' ').collect();
    assert_eq!(cols.len(), 11);
    assert_eq!(cols[0], "2200");
    // >= 11 decimals on lat/lon
    assert!(
        cols[2].split('.').nth(1).unwrap().len() >= 11,
        "{}",
        cols[2]
    );
    assert!(
        cols[3].split('.').nth(1).unwrap().len() >= 11,
        "{}",
        cols[3]
    );
    let recs = read_nav_file(&p).unwrap();
    assert_eq!(recs.len(), 3);
    let r = &recs[1];
    assert_eq!(r.week, 2200);
    assert!((r.t_s - 100.005).abs() < 1e-9);
    let (rm, _) = railnav::nav::earth::radii_m(lat);
    // position round trip below 1 µm
    assert!(((r.lat_rad - (lat + 1e-10)) * rm).abs() < 1e-6);
    assert!(((r.lon_rad - lon) * rm).abs() < 1e-6);
    assert!((r.h_m - 20.123456).abs() < 1e-9);
    assert_eq!(r.vel_ned_mps, [1.0, -2.0, 0.5]);
    for (a, b) in r.att_rpy_rad.iter().zip([0.01, -0.02, 3.0]) {
        assert!((a - b).abs() < 1e-10);
    }
}

#[test]
fn nav_wrong_column_count() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(d.path(), "a.nav", "0 1 30 114 20 0 0 0 0 0\n");
    let e = first_err(NavReader::open(&p).unwrap());
    assert_err(&e, &p, 1, "expected 11 columns");
    assert!(e.to_string().contains("found 10"));
}

#[test]
fn nav_week_must_be_integer() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(d.path(), "a.nav", "0.5 1 30 114 20 0 0 0 0 0 0\n");
    let e = first_err(NavReader::open(&p).unwrap());
    assert_err(
        &e,
        &p,
        1,
        "column 1 (week): 0.5 is not a non-negative integer GPS week",
    );
    // KF-GINS writes the week as 0.000000000: accepted
    let p = write_tmp(d.path(), "b.nav", "0.000000000 1 30 114 20 0 0 0 0 0 0\n");
    assert_eq!(read_nav_file(&p).unwrap()[0].week, 0);
}

#[test]
fn nav_latitude_column_is_numbered_for_nav() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(d.path(), "a.nav", "0 1 -91 114 20 0 0 0 0 0 0\n");
    let e = first_err(NavReader::open(&p).unwrap());
    assert_err(&e, &p, 1, "column 3 (lat deg): -91 is outside [-90, 90]");
    let p = write_tmp(d.path(), "b.nav", "0 1 30 -400 20 0 0 0 0 0 0\n");
    let e = first_err(NavReader::open(&p).unwrap());
    assert_err(&e, &p, 1, "column 4 (lon deg): -400 is outside [-360, 360]");
}

#[test]
fn nav_bad_number_names_column() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(d.path(), "a.nav", "0 1 30 114 20 0 0 0 0 0 yaw\n");
    let e = first_err(NavReader::open(&p).unwrap());
    assert_err(&e, &p, 1, "column 11 (yaw deg): cannot parse 'yaw'");
}

#[test]
fn std_writer_converts_to_kfgins_units() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("std.txt");
    let mut w = StdWriter::create(&p).unwrap();
    let mut s = [0.0; 21];
    s[0] = 0.001; // m
    s[6] = 1.0_f64.to_radians(); // 1 deg
    s[9] = 1.0_f64.to_radians() / 3600.0; // 1 deg/h
    s[12] = 1e-5; // 1 mGal
    s[15] = 1e-6; // 1 ppm
    s[18] = 2e-6; // 2 ppm
    w.write(10.0, &s).unwrap();
    w.flush().unwrap();
    let text = std::fs::read_to_string(&p).unwrap();
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect();
    assert_eq!(v.len(), 22);
    assert_eq!(v[0], 10.0);
    assert!((v[1] - 0.001).abs() < 1e-15);
    assert!((v[7] - 1.0).abs() < 1e-9);
    assert!((v[10] - 1.0).abs() < 1e-9);
    assert!((v[13] - 1.0).abs() < 1e-9);
    assert!((v[16] - 1.0).abs() < 1e-9);
    assert!((v[19] - 2.0).abs() < 1e-9);
}

#[test]
fn imu_err_writer_converts_to_kfgins_units() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("err.txt");
    let mut w = ImuErrWriter::create(&p).unwrap();
    let dph = 1.0_f64.to_radians() / 3600.0;
    w.write(
        5.0,
        &[dph, 2.0 * dph, -dph],
        &[1e-5, 0.0, 3e-5],
        &[1e-6; 3],
        &[0.0, -5e-6, 0.0],
    )
    .unwrap();
    w.flush().unwrap();
    let text = std::fs::read_to_string(&p).unwrap();
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect();
    let want = [
        5.0, 1.0, 2.0, -1.0, 1.0, 0.0, 3.0, 1.0, 1.0, 1.0, 0.0, -5.0, 0.0,
    ];
    assert_eq!(v.len(), 13);
    for (a, b) in v.iter().zip(want) {
        assert!((a - b).abs() < 1e-9, "{v:?}");
    }
}

#[test]
fn create_in_missing_dir_is_an_error() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("no/such/dir/out.nav");
    let e = NavWriter::create(&p, 0).unwrap_err();
    assert!(e.to_string().contains("cannot create"), "{e}");
    assert!(StdWriter::create(&p).is_err());
    assert!(ImuErrWriter::create(&p).is_err());
}

#[test]
fn odo_two_and_three_columns() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(d.path(), "odo.txt", "1.0 0.0 3.0\n1.1 0.3 3.0\n");
    let r: Vec<_> = OdoReader::open(&p).unwrap().map(|x| x.unwrap()).collect();
    assert_eq!(r[1].ddist_m, 0.3);
    assert_eq!(r[1].speed_mps, 3.0);
    assert!((r[1].dt_s - 0.1).abs() < 1e-12);
    let p = write_tmp(d.path(), "odo2.txt", "1.0,2.0\n1.5,2.0\n");
    let r: Vec<_> = OdoReader::open(&p).unwrap().map(|x| x.unwrap()).collect();
    assert_eq!(r[0].ddist_m, 0.0);
    assert!((r[1].ddist_m - 1.0).abs() < 1e-12);
}

#[test]
fn odo_errors() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(d.path(), "odo.txt", "1.0 0.0 3.0 4.0\n");
    let e = first_err(OdoReader::open(&p).unwrap());
    assert_err(
        &e,
        &p,
        1,
        "expected 3 columns (t s, ddist m, speed m/s) or 2 columns",
    );
    let p = write_tmp(d.path(), "odo.txt", "1.0 0.0 3.0\n0.5 0.0 3.0\n");
    let e = first_err(OdoReader::open(&p).unwrap());
    assert_err(&e, &p, 2, "expected strictly increasing time");
    let p = write_tmp(d.path(), "odo.txt", "1.0 zz 3.0\n");
    let e = first_err(OdoReader::open(&p).unwrap());
    assert_err(
        &e,
        &p,
        1,
        "column 2 (ddist m (3 col) / speed m/s (2 col)): cannot parse 'zz'",
    );
}

#[test]
fn last_time_reads_the_tail() {
    let d = tempfile::tempdir().unwrap();
    let p = write_tmp(
        d.path(),
        "imu.txt",
        "1 0 0 0 0 0 0\n2.5 0 0 0 0 0 0\n\n# end\n",
    );
    assert_eq!(last_time_of_file(&p).unwrap(), Some(2.5));
    let p = write_tmp(d.path(), "empty.txt", "");
    assert_eq!(last_time_of_file(&p).unwrap(), None);
}
