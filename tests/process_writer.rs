//! The kfgins_writer stage writes the same bytes as the direct-path writers.

use railnav::io::kfgins::{output_names, ImuErrWriter, NavWriter, StdWriter};
use railnav::msg::{FilterEpoch, MsgRef, NavState, SmoothedState};
use railnav::stages::api::{Output, Stage, StageContext};
use railnav::stages::kfgins_writer::KfginsWriter;

struct NoOut;
impl Output for NoOut {
    fn publish(&mut self, _port: usize, _msg: MsgRef<'_>) {
        panic!("a sink publishes nothing")
    }
}

#[test]
fn writer_stage_bytes_equal_direct_writers() {
    let d = tempfile::tempdir().unwrap();
    let stage_dir = d.path().join("stage");
    let direct_dir = d.path().join("direct");
    std::fs::create_dir_all(&direct_dir).unwrap();
    let ctx = StageContext {
        name: "w".into(),
        base_dir: ".".into(),
        out_dir: stage_dir.clone(),
        inputs_connected: vec![true, true, true],
        outputs_connected: vec![],
        live: false,
        ..Default::default()
    };
    let t: toml::Table = toml::from_str("gps_week = 2300").unwrap();
    let mut st = KfginsWriter::new(&t, &ctx).unwrap();
    let mut nw = NavWriter::create(direct_dir.join(output_names::FILTER_NAV), 2300).unwrap();
    let mut sw = NavWriter::create(direct_dir.join(output_names::SMOOTHED_NAV), 2300).unwrap();
    let mut stdw = StdWriter::create(direct_dir.join(output_names::STD_FILE)).unwrap();
    let mut ew = ImuErrWriter::create(direct_dir.join(output_names::IMU_ERR_FILE)).unwrap();
    for k in 0..50 {
        let mut n = NavState::default();
        n.header.t_s = 10.0 + 0.005 * k as f64;
        n.lat_rad = 0.5 + 1e-9 * k as f64;
        n.lon_rad = 2.0;
        n.h_m = 3.0 + 1e-4 * k as f64;
        n.att_rpy_rad = [0.01, 0.02, 1.0];
        let s = SmoothedState {
            nav: n,
            ..Default::default()
        };
        let mut e = FilterEpoch::default();
        e.header.t_s = n.header.t_s;
        e.p_plus[0] = 1e-4;
        e.gyro_bias_radps = [1e-6, 0.0, 0.0];
        e.x_plus[9] = 1e-7;
        st.on_message(0, MsgRef::Nav(&n), &mut NoOut).unwrap();
        st.on_message(1, MsgRef::Smoothed(&s), &mut NoOut).unwrap();
        st.on_message(2, MsgRef::FilterEpoch(&e), &mut NoOut)
            .unwrap();
        nw.write_nav(&n).unwrap();
        sw.write_nav(&s.nav).unwrap();
        stdw.write_epoch(&e).unwrap();
        ew.write_epoch(&e).unwrap();
    }
    for i in 0..3 {
        assert!(!st.finished());
        st.on_end_of_stream(i, &mut NoOut).unwrap();
    }
    assert!(st.finished());
    nw.flush().unwrap();
    sw.flush().unwrap();
    stdw.flush().unwrap();
    ew.flush().unwrap();
    for f in [
        output_names::FILTER_NAV,
        output_names::SMOOTHED_NAV,
        output_names::STD_FILE,
        output_names::IMU_ERR_FILE,
    ] {
        let a = std::fs::read(stage_dir.join(f)).unwrap();
        let b = std::fs::read(direct_dir.join(f)).unwrap();
        assert!(!a.is_empty());
        assert_eq!(a, b, "{f}");
    }
    let text = std::fs::read_to_string(stage_dir.join(output_names::IMU_ERR_FILE)).unwrap();
    // gyro bias x: nominal 1e-6 rad/s + filtered error 1e-7 rad/s, in deg/h
    let v: f64 = text
        .lines()
        .next()
        .unwrap()
        .split(' ')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    assert!((v - 1.1e-6_f64.to_degrees() * 3600.0).abs() < 1e-6, "{v}");
}

#[test]
fn writer_settings_errors() {
    let ctx = StageContext {
        name: "w".into(),
        base_dir: ".".into(),
        out_dir: std::env::temp_dir(),
        inputs_connected: vec![false, false, false],
        outputs_connected: vec![],
        live: false,
        ..Default::default()
    };
    let t = toml::Table::new();
    assert!(KfginsWriter::new(&t, &ctx)
        .unwrap_err()
        .to_string()
        .contains("no input connected"));
    let mut c2 = ctx.clone();
    c2.inputs_connected = vec![true, false, false];
    let t: toml::Table = toml::from_str("navfile = \"x\"").unwrap();
    assert!(KfginsWriter::new(&t, &c2)
        .unwrap_err()
        .to_string()
        .contains("setting `navfile`: unknown key"));
    let t: toml::Table = toml::from_str("gps_week = -1").unwrap();
    assert!(KfginsWriter::new(&t, &c2)
        .unwrap_err()
        .to_string()
        .contains("setting `gps_week`"));
}
