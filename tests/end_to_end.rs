//! Promise (issue 2, tests): the demo pipeline runs every stage as its own OS
//! process over iceoryx2, and every message reaches the end: zero loss, zero
//! gaps, zero undelivered sends.

mod common;
use common::*;

#[test]
fn demo_pipeline_runs_every_stage_in_its_own_process_without_loss() {
    let out = tempfile::tempdir().unwrap();
    // the shipped demo, renamed so that a concurrently running demo cannot clash
    let dir = tempfile::tempdir().unwrap();
    let root = env!("CARGO_MANIFEST_DIR");
    let text = std::fs::read_to_string(format!("{root}/pipelines/demo.toml"))
        .unwrap()
        .replace("name = \"demo\"", &format!("name = \"{}\"", unique("demo")))
        .replace("../data/demo/", &format!("{root}/data/demo/"));
    let file = dir.path().join("demo.toml");
    std::fs::write(&file, text).unwrap();

    let o = run(&file, out.path());
    assert!(o.status.success(), "{}", show(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("finished"), "summary printed: {stdout}");
    let s = summary(out.path());
    assert_eq!(s["ok"], true);
    let stages = s["stages"].as_array().unwrap();
    assert_eq!(stages.len(), 7);

    // every stage a separate process (and not the test process)
    let mut pids: Vec<u64> = stages.iter().map(|st| u(st, "pid")).collect();
    pids.sort();
    pids.dedup();
    assert_eq!(pids.len(), 7, "distinct pids: {s}");
    assert!(!pids.contains(&(std::process::id() as u64)));

    for st in stages {
        assert_eq!(u(st, "gaps"), 0, "gaps in {st}");
        assert_eq!(u(st, "undelivered"), 0, "undelivered in {st}");
        assert_eq!(u(st, "missed"), 0, "missed in {st}");
        assert_eq!(u(st, "restarts"), 0, "restarts in {st}");
        assert_eq!(st["ending"], "finished", "{st}");
    }
    // data/demo: 4001 IMU samples + 21 GNSS fixes
    let ingest = stage(&s, "ingest");
    assert_eq!(u(ingest, "msgs_out"), 4001 + 21);
    assert_eq!(u(stage(&s, "timesync"), "msgs_out"), 4022);
    for hop in ["mech", "smoother", "monitor"] {
        assert_eq!(u(stage(&s, hop), "msgs_in"), 4001, "{hop}");
        assert_eq!(u(stage(&s, hop), "msgs_out"), 4001, "{hop}");
    }
    assert_eq!(u(stage(&s, "filter"), "msgs_in"), 4001 + 21);
    // the sink got all three streams completely
    assert_eq!(u(stage(&s, "output"), "msgs_in"), 3 * 4001);
    for f in [
        "output.nav.csv",
        "output.smoothed.csv",
        "output.accuracy.csv",
    ] {
        let text = std::fs::read_to_string(out.path().join(f)).unwrap();
        assert_eq!(
            text.lines().count(),
            4001 + 1,
            "{f}: header + one line per IMU sample"
        );
    }
    // time order and sync counters survived every hop: the last nav line
    // (t = last IMU time) comes before the last fix at the same time, so it
    // has seen 20 of the 21 GNSS fixes
    let nav = std::fs::read_to_string(out.path().join("output.nav.csv")).unwrap();
    let last: Vec<&str> = nav.lines().last().unwrap().split(',').collect();
    assert_eq!(last[0], "4000", "seq of the last nav message");
    assert_eq!(last[3], "20", "sync_gnss of the last nav message");
}
