//! `sim_source` in real pipelines (`railnav run`, inproc threads and shm
//! processes): every epoch arrives in order through timesync, counts match
//! the offline generator.

mod common;
use common::*;

fn pipeline(name: &str, transport: &str) -> String {
    format!(
        r#"[pipeline]
name = "{name}"
transport = "{transport}"

[stages.sim]
kind = "sim_source"
outputs = {{ imu = "imu.raw", gnss = "gnss.raw", odo = "odo.raw" }}
scenario = "smoke"
seed = 4
duration_s = 10.0
batch = 300

[stages.timesync]
kind = "timesync"
inputs = {{ imu = "imu.raw", gnss = "gnss.raw", odo = "odo.raw" }}
outputs = {{ imu = "imu", gnss = "gnss", odo = "odo" }}

[stages.count]
kind = "stats_sink"
inputs = {{ imu = "imu", gnss = "gnss", odo = "odo" }}
"#
    )
}

#[test]
fn sim_source_through_inproc_and_shm() {
    for transport in ["inproc", "shm"] {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("p.toml");
        std::fs::write(
            &file,
            pipeline(&unique(&format!("sim-{transport}")), transport),
        )
        .unwrap();
        let out = dir.path().join("out");
        let o = run(&file, &out);
        assert!(o.status.success(), "{}", show(&o));
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("count.stats.json")).unwrap())
                .unwrap();
        // 10 s at 200 Hz (+ the epoch at t = 0), RTK 1 Hz, odometer 50 Hz
        for (ch, n) in [("imu", 2001), ("gnss", 11), ("odo", 500)] {
            assert_eq!(u(&s[ch], "count"), n, "{transport} {ch}: {s}");
            assert_eq!(u(&s[ch], "non_increasing_t"), 0, "{transport} {ch}");
            assert_eq!(u(&s[ch], "seq_discontinuities"), 0, "{transport} {ch}");
            assert_eq!(s[ch]["ended"], true);
        }
        // t_s = week·604800 + sow of the scenario start (week 2345, 356400 s)
        let t0 = 2345.0 * 604_800.0 + 356_400.0;
        assert_eq!(s["imu"]["first_t_s"].as_f64().unwrap(), t0);
        assert_eq!(s["imu"]["last_t_s"].as_f64().unwrap(), t0 + 10.0);
    }
}
