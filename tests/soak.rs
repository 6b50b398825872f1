//! Promise: many messages over >= 4 process hops with zero
//! loss, zero gaps and no stall. CI size: 300 000 messages over 5 hops
//! (source -> 4 relays -> sink); the multi-million version is
//! `tools/soak/soak.sh` (release build).

mod common;
use common::*;

pub fn soak_pipeline(name: &str, count: u64, hops: usize) -> String {
    let mut s = format!(
        r#"[pipeline]
name = "{name}"
tick_ms = 10

[stages.src]
kind = "pattern_source"
outputs = {{ imu = "h0" }}
count = {count}
batch = 4096

[channels.h0]
type = "imu"
"#
    );
    for h in 1..hops {
        s += &format!(
            r#"
[stages.r{h}]
kind = "passthrough"
inputs = {{ in = "h{}" }}
outputs = {{ out = "h{h}" }}

[channels.h{h}]
type = "imu"
tap = false
"#,
            h - 1
        );
    }
    s += &format!(
        r#"
[stages.sink]
kind = "stats_sink"
inputs = {{ last = "h{}" }}
"#,
        hops - 1
    );
    s
}

#[test]
fn soak_300k_messages_over_5_process_hops_zero_loss_no_stall() {
    let count = 300_000u64;
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("soak.toml");
    std::fs::write(&file, soak_pipeline(&unique("soak"), count, 5)).unwrap();
    let out = dir.path().join("out");
    let t0 = std::time::Instant::now();
    let o = run(&file, &out);
    let wall = t0.elapsed().as_secs_f64();
    let text = show(&o);
    assert!(o.status.success(), "{text}");
    assert!(
        !text.contains("watchdog: no input"),
        "a stage stalled: {text}"
    );
    let s = summary(&out);
    for st in s["stages"].as_array().unwrap() {
        assert_eq!(u(st, "gaps"), 0, "{st}");
        assert_eq!(u(st, "undelivered"), 0, "{st}");
        assert_eq!(u(st, "missed"), 0, "{st}");
        assert_eq!(u(st, "restarts"), 0, "{st}");
    }
    let st: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sink.stats.json")).unwrap())
            .unwrap();
    assert_eq!(st["last"]["count"].as_u64(), Some(count), "{st}");
    assert_eq!(st["last"]["seq_discontinuities"].as_u64(), Some(0), "{st}");
    assert_eq!(st["last"]["non_increasing_t"].as_u64(), Some(0), "{st}");
    eprintln!(
        "soak: {count} messages over 5 hops in {wall:.2} s ({:.0} msg/s end to end)",
        count as f64 / wall
    );
}
