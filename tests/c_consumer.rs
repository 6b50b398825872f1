//! The plain-C MCAP reader (tools/consumers/c/railnav_mcap_read.c, built on
//! include/railnav_channels.h) reads a railnav recording and prints exactly
//! the values Rust wrote; compressed, truncated and foreign files give a
//! named error and exit code 2.

use std::path::{Path, PathBuf};
use std::process::Command;

use railnav::io::mcap::{McapCompression, McapRecorder};
use railnav::msg::*;

fn build_reader(dir: &Path) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let exe = dir.join("railnav_mcap_read");
    let out = Command::new("cc")
        .args(["-std=c11", "-O2", "-Wall", "-Wextra", "-Werror", "-I"])
        .arg(root.join("include"))
        .arg(root.join("tools/consumers/c/railnav_mcap_read.c"))
        .arg("-o")
        .arg(&exe)
        .output()
        .expect("cc is required for this test");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    exe
}

fn hdr(kind: MsgKind, seq: u64, t_s: f64) -> Header {
    Header {
        seq,
        t_s,
        flags: 0,
        layout: LAYOUT_VERSION,
        kind: kind as u16,
        sync: [0, 0],
    }
}

fn write(path: &Path, c: McapCompression) -> (Vec<ImuSample>, Vec<NavState>) {
    let mut rec = McapRecorder::create(path, c).unwrap();
    let a = rec.add_channel("imu", MsgKind::Imu).unwrap();
    let b = rec.add_channel("nav.filter", MsgKind::Nav).unwrap();
    let h = rec.add_channel("health", MsgKind::Health).unwrap();
    let mut imus = vec![];
    let mut navs = vec![];
    for i in 0..200u64 {
        let mut imu = ImuSample {
            header: hdr(MsgKind::Imu, i, 1.4e9 + i as f64 / 200.0),
            ..Default::default()
        };
        imu.dtheta_rad = [1e-5 * i as f64, -0.1 / 3.0, std::f64::consts::PI * 1e-7];
        imu.dvel_mps = [0.049, 1.0 / 7.0, -9.80665 / 200.0];
        imu.dt_s = 0.005;
        rec.write(a, imu.as_msg_ref()).unwrap();
        imus.push(imu);
        if i % 2 == 0 {
            let mut n = NavState {
                header: hdr(MsgKind::Nav, i / 2, imu.header.t_s),
                ..Default::default()
            };
            n.lat_rad = 0.5 + 1e-9 * i as f64;
            n.lon_rad = 2.0_f64.sqrt();
            n.h_m = 45.123456789;
            n.att_rpy_rad = [0.01, -0.02, 3.0];
            n.status = nav_status::ALIGNED | nav_status::GNSS_UPDATED;
            rec.write(b, n.as_msg_ref()).unwrap();
            navs.push(n);
        }
    }
    let mut hl = Health {
        header: hdr(MsgKind::Health, 0, 1.4e9),
        ..Default::default()
    };
    hl.stage[..6].copy_from_slice(b"filter");
    hl.received[0] = 123;
    rec.write(h, hl.as_msg_ref()).unwrap();
    rec.finish().unwrap();
    (imus, navs)
}

#[test]
fn c_reader_prints_exact_values() {
    let dir = tempfile::tempdir().unwrap();
    let exe = build_reader(dir.path());
    let path = dir.path().join("plain.mcap");
    let (imus, navs) = write(&path, McapCompression::None);
    let out = Command::new(&exe).arg(&path).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<Vec<&str>> = text.lines().map(|l| l.split(',').collect()).collect();
    assert_eq!(lines.len(), 200 + 100 + 1);
    let f = |s: &str| s.parse::<f64>().unwrap();
    let (mut i, mut n) = (0, 0);
    for l in &lines {
        match l[0] {
            "imu" => {
                let m = &imus[i];
                assert_eq!(l[1], "imu");
                assert_eq!(l[2], m.header.seq.to_string());
                assert_eq!(f(l[3]).to_bits(), m.header.t_s.to_bits());
                for k in 0..3 {
                    assert_eq!(f(l[5 + k]).to_bits(), m.dtheta_rad[k].to_bits());
                    assert_eq!(f(l[8 + k]).to_bits(), m.dvel_mps[k].to_bits());
                }
                assert_eq!(f(l[11]), 0.005);
                i += 1;
            }
            "nav.filter" => {
                let m = &navs[n];
                assert_eq!(f(l[5]).to_bits(), m.lat_rad.to_bits());
                assert_eq!(f(l[6]).to_bits(), m.lon_rad.to_bits());
                assert_eq!(f(l[7]).to_bits(), m.h_m.to_bits());
                assert_eq!(f(l[13]).to_bits(), 3.0f64.to_bits());
                assert_eq!(l[14], "3");
                n += 1;
            }
            "health" => {
                assert_eq!(&l[5..8], &["filter", "0", "123"]);
            }
            other => panic!("unexpected channel {other}"),
        }
    }
    assert_eq!((i, n), (200, 100));
    // Channel filter.
    let out = Command::new(&exe)
        .arg(&path)
        .arg("nav.filter")
        .output()
        .unwrap();
    assert_eq!(String::from_utf8(out.stdout).unwrap().lines().count(), 100);
    let _ = ImuSample::KIND;
}

#[test]
fn c_reader_rejects_compressed_truncated_and_foreign_files() {
    let dir = tempfile::tempdir().unwrap();
    let exe = build_reader(dir.path());
    let z = dir.path().join("z.mcap");
    write(&z, McapCompression::Zstd);
    let out = Command::new(&exe).arg(&z).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("z.mcap, record") && e.contains("`zstd`"), "{e}");

    let p = dir.path().join("plain.mcap");
    write(&p, McapCompression::None);
    let bytes = std::fs::read(&p).unwrap();
    let t = dir.path().join("t.mcap");
    for cut in [9, 100, bytes.len() / 2, bytes.len() - 1] {
        std::fs::write(&t, &bytes[..cut]).unwrap();
        let out = Command::new(&exe).arg(&t).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "cut at {cut}");
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(e.contains("t.mcap"), "{e}");
    }
    std::fs::write(&t, b"not an mcap").unwrap();
    let out = Command::new(&exe).arg(&t).output().unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("bad magic"));
}
