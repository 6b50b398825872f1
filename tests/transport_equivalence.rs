//! Promise: the same pipeline gives bit-identical outputs
//! over `shm` (one process per stage, iceoryx2) and `inproc` (threads,
//! crossbeam). The outputs are the raw bytes of every message, headers included.

mod common;
use common::*;

fn pipeline(name: &str, transport: &str, spin_us: u64, data: &std::path::Path) -> String {
    format!(
        r#"[pipeline]
name = "{name}"
transport = "{transport}"
spin_us = {spin_us}

[channels."nav.ins"]
type = "nav"
[channels."nav.filter"]
type = "nav"
[channels."nav.smoothed"]
type = "smoothed"
[channels.accuracy]
type = "accuracy"

[stages.ingest]
kind = "kfgins_source"
outputs = {{ imu = "imu.raw", gnss = "gnss.raw" }}
imu_file = "{imu}"
gnss_file = "{gnss}"
gps_week = 0
batch = 97

[stages.timesync]
kind = "timesync"
inputs = {{ imu = "imu.raw", gnss = "gnss.raw" }}
outputs = {{ imu = "imu", gnss = "gnss" }}

[stages.mech]
kind = "passthrough"
inputs = {{ imu = "imu" }}
outputs = {{ nav = "nav.ins" }}

[stages.filter]
kind = "passthrough"
inputs = {{ nav = "nav.ins", gnss = "gnss" }}
outputs = {{ nav = "nav.filter" }}

[stages.smoother]
kind = "passthrough"
inputs = {{ nav = "nav.filter" }}
outputs = {{ smoothed = "nav.smoothed" }}

[stages.monitor]
kind = "passthrough"
inputs = {{ smoothed = "nav.smoothed" }}
outputs = {{ accuracy = "accuracy" }}

[stages.out]
kind = "file_sink"
format = "bin"
inputs = {{ imu = "imu", gnss = "gnss", nav = "nav.filter", smoothed = "nav.smoothed", accuracy = "accuracy" }}
"#,
        imu = data.join("imu.txt").display(),
        gnss = data.join("gnss.txt").display(),
    )
}

#[test]
fn shm_and_inproc_outputs_are_byte_identical() {
    let data = tempfile::tempdir().unwrap();
    // 30 s at 200 Hz with a fix every second
    railnav::stages::kfgins_source::write_sample_pair(data.path(), 30.0, 200.0, 2.0).unwrap();
    let mut outs = Vec::new();
    // the spin before predicted arrivals (spin_us) changes when a stage
    // wakes, never what it outputs
    for (transport, spin_us) in [("shm", 0), ("inproc", 0), ("shm", 300)] {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("p.toml");
        std::fs::write(
            &file,
            pipeline(
                &unique(&format!("eq-{transport}-{spin_us}")),
                transport,
                spin_us,
                data.path(),
            ),
        )
        .unwrap();
        let out = dir.path().join("out");
        let o = run(&file, &out);
        assert!(o.status.success(), "{transport}: {}", show(&o));
        outs.push((dir, out));
    }
    let n_imu = 30 * 200 + 1;
    let expect = [
        (
            "out.imu.bin",
            n_imu * std::mem::size_of::<railnav::msg::ImuSample>(),
        ),
        (
            "out.gnss.bin",
            31 * std::mem::size_of::<railnav::msg::GnssFix>(),
        ),
        (
            "out.nav.bin",
            n_imu * std::mem::size_of::<railnav::msg::NavState>(),
        ),
        (
            "out.smoothed.bin",
            n_imu * std::mem::size_of::<railnav::msg::SmoothedState>(),
        ),
        (
            "out.accuracy.bin",
            n_imu * std::mem::size_of::<railnav::msg::AccuracyReport>(),
        ),
    ];
    for (f, len) in expect {
        let a = std::fs::read(outs[0].1.join(f)).unwrap();
        let b = std::fs::read(outs[1].1.join(f)).unwrap();
        let c = std::fs::read(outs[2].1.join(f)).unwrap();
        assert_eq!(
            a.len(),
            len,
            "{f}: every message, shm; summary {}",
            summary(&outs[0].1)
        );
        assert_eq!(b.len(), len, "{f}: every message, inproc");
        assert!(a == b, "{f}: shm and inproc outputs differ");
        assert!(a == c, "{f}: shm with and without spin_us differ");
    }
}
