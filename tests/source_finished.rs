//! Promises (issue 2, item 4): a replay pipeline ends by itself when its
//! inputs end (END_OF_STREAM travels stage to stage), for both transports;
//! and on SIGINT/SIGTERM the supervisor stops the sources first, lets
//! END_OF_STREAM drain every stage downstream (nothing in flight is lost),
//! prints the summary and exits 0.

mod common;
use common::*;
use std::time::{Duration, Instant};

fn pipeline(name: &str, transport: &str, count: u64, rate_hz: f64) -> String {
    format!(
        r#"[pipeline]
name = "{name}"
transport = "{transport}"

[stages.src]
kind = "pattern_source"
outputs = {{ imu = "imu" }}
count = {count}
rate_hz = {rate_hz:.1}

[stages.mid]
kind = "passthrough"
inputs = {{ in = "imu" }}
outputs = {{ out = "nav" }}

[channels.nav]
type = "nav"

[stages.sink]
kind = "stats_sink"
inputs = {{ nav = "nav" }}
"#
    )
}

fn sink_count(out: &std::path::Path) -> u64 {
    let st: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sink.stats.json")).unwrap())
            .unwrap();
    st["nav"]["count"].as_u64().unwrap()
}

#[test]
fn replay_ends_by_itself_when_its_inputs_end() {
    for transport in ["shm", "inproc"] {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("p.toml");
        std::fs::write(
            &file,
            pipeline(&unique(&format!("end-{transport}")), transport, 5000, 0.0),
        )
        .unwrap();
        let out = dir.path().join("out");
        let o = run(&file, &out);
        assert!(o.status.success(), "{transport}: {}", show(&o));
        assert_eq!(sink_count(&out), 5000, "{transport}");
        let s = summary(&out);
        for st in s["stages"].as_array().unwrap() {
            assert_eq!(st["ending"], "finished", "{transport}: {st}");
        }
    }
}

fn stop_with(transport: &str, sig: i32) {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("p.toml");
    // would take 1000 s: only a signal ends it
    std::fs::write(
        &file,
        pipeline(
            &unique(&format!("sig-{transport}")),
            transport,
            1_000_000,
            1000.0,
        ),
    )
    .unwrap();
    let out = dir.path().join("out");
    let mut child = spawn(&file, &out);
    std::thread::sleep(Duration::from_millis(2500));
    // SAFETY: kill(2) on our own child
    assert_eq!(unsafe { libc::kill(child.id() as i32, sig) }, 0);
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            panic!("{transport}: supervisor did not exit after signal {sig}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let stdout = std::fs::read_to_string(out.join("run.stdout")).unwrap();
    let stderr = std::fs::read_to_string(out.join("run.stderr")).unwrap();
    assert!(
        status.success(),
        "{transport}: exit 0 after signal: {status:?}\n{stdout}\n{stderr}"
    );
    assert!(stdout.contains("msgs_in"), "summary printed: {stdout}");
    let s = summary(&out);
    let published = u(stage(&s, "src"), "msgs_out");
    assert!(published > 500, "{transport}: the source ran: {s}");
    assert_eq!(
        sink_count(&out),
        published,
        "{transport}: everything in flight drained: {s}"
    );
    for st in s["stages"].as_array().unwrap() {
        assert_eq!(u(st, "gaps"), 0, "{st}");
    }
    if transport == "shm" {
        // sources first: the source process stopped before the stages downstream
        let log = plain(&stderr);
        assert!(log.contains("stopping sources first"), "{log}");
        let pos = |name: &str| {
            log.lines()
                .position(|l| l.contains("stage stop") && l.contains(&format!("stage=\"{name}\"")))
                .unwrap_or_else(|| panic!("no stop line for {name}:\n{log}"))
        };
        assert!(
            pos("src") < pos("mid") && pos("src") < pos("sink"),
            "stop order:\n{log}"
        );
    }
}

#[test]
fn sigterm_stops_sources_first_drains_and_exits_zero_shm() {
    stop_with("shm", libc::SIGTERM);
}

#[test]
fn sigint_stops_sources_first_drains_and_exits_zero_inproc() {
    stop_with("inproc", libc::SIGINT);
}
