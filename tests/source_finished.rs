//! Promises: a replay pipeline ends by itself when its
//! inputs end (END_OF_STREAM travels stage to stage), for both transports;
//! and on SIGINT/SIGTERM the supervisor stops the sources first, lets
//! END_OF_STREAM drain every stage downstream (nothing in flight is lost),
//! prints the summary and ends `stopped` (exit 128 + the signal).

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
    sink_stats(out)["nav"]["count"].as_u64().unwrap()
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
    let status = wait_bounded(
        &mut child,
        Duration::from_secs(30),
        &format!("{transport}: supervisor did not exit after signal {sig}"),
    );
    let stdout = std::fs::read_to_string(out.join("run.stdout")).unwrap();
    let stderr = std::fs::read_to_string(out.join("run.stderr")).unwrap();
    assert_eq!(
        status.code(),
        Some(128 + sig),
        "{transport}: exit 128 + signal after the signal: {status:?}\n{stdout}\n{stderr}"
    );
    assert!(stdout.contains("msgs_in"), "summary printed: {stdout}");
    let s = summary(&out);
    assert_eq!(s["ending"], "stopped", "{transport}: {s}");
    assert_eq!(s["ok"], false, "{transport}: {s}");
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
        // sources first: only the source was stopped by the signal; the
        // stages downstream ended through END_OF_STREAM (ending=Finished)
        let log = plain(&stderr);
        assert!(log.contains("stopping sources first"), "{log}");
        let ending = |name: &str| {
            log.lines()
                .find(|l| l.contains("stage finished") && l.contains(&format!("stage=\"{name}\"")))
                .unwrap_or_else(|| panic!("no finish line for {name}:\n{log}"))
                .to_string()
        };
        assert!(ending("src").contains("ending=Stopped"), "{log}");
        assert!(ending("mid").contains("ending=Finished"), "{log}");
        assert!(ending("sink").contains("ending=Finished"), "{log}");
    }
}

#[test]
fn sigterm_stops_sources_first_drains_and_ends_stopped_shm() {
    stop_with("shm", libc::SIGTERM);
}

#[test]
fn sigint_stops_sources_first_drains_and_ends_stopped_inproc() {
    stop_with("inproc", libc::SIGINT);
}

#[test]
fn a_second_run_of_the_same_pipeline_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("p.toml");
    std::fs::write(&file, pipeline(&unique("twice"), "shm", 1_000_000, 1000.0)).unwrap();
    let mut first = spawn(&file, &dir.path().join("out1"));
    std::thread::sleep(Duration::from_millis(2000));
    let o = run(&file, &dir.path().join("out2"));
    // SAFETY: kill(2) on our own child
    unsafe { libc::kill(first.id() as i32, libc::SIGTERM) };
    let st = first.wait().unwrap();
    assert_eq!(st.code(), Some(128 + libc::SIGTERM), "{st:?}");
    assert!(!o.status.success(), "{}", show(&o));
    assert!(show(&o).contains("is already running"), "{}", show(&o));
}

/// SIGTERM while the supervisor is still starting stages: the stages not yet
/// started are not started, the rest drain, the run ends stopped (this used
/// to loop forever: never-started stages never counted as done).
#[test]
fn sigterm_during_start_ends_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("p.toml");
    std::fs::write(
        &file,
        pipeline(&unique("sigstart"), "shm", 1_000_000, 1000.0),
    )
    .unwrap();
    let out = dir.path().join("out");
    let mut child = spawn_env(&file, &out, &[]);
    std::thread::sleep(Duration::from_millis(150));
    // SAFETY: kill(2) on our own child
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let (status, log) = wait_exit(&mut child, &out);
    assert_eq!(
        status.code(),
        Some(128 + libc::SIGTERM),
        "{status:?}\n{log}"
    );
    assert!(!log.contains("drain timeout"), "{log}");
    let s = summary(&out);
    assert_eq!(s["ending"], "stopped", "{s}");
    for st in s["stages"].as_array().unwrap() {
        assert_eq!(u(st, "gaps"), 0, "{st}");
    }
}

/// SIGTERM while a stage waits for an END_OF_STREAM that was lost (here: the
/// start-up race reproduced with injected faults: `mid` starts 1.5 s late and
/// `src` publishes without the ready handshake): the supervisor does not sit out its 15 s drain timeout;
/// it sees that the stage's upstream finished and that it makes no progress,
/// stops it at once (it drains and ends), and the run ends stopped.
#[test]
fn sigterm_with_a_lost_end_of_stream_drains_without_the_drain_timeout() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("p.toml");
    let text = pipeline(&unique("siglost"), "shm", 3000, 0.0)
        .replace(
            "transport = \"shm\"",
            "transport = \"shm\"\nstall_timeout_ms = 600000",
        )
        .replace(
            "rate_hz = 0.0\n",
            "rate_hz = 0.0\nfault = { skip_ready_handshake = true }\n",
        )
        .replace(
            "outputs = { out = \"nav\" }\n",
            "outputs = { out = \"nav\" }\nfault = { start_delay_ms = 1500 }\n",
        );
    assert_eq!(text.matches("fault = ").count(), 2, "{text}");
    std::fs::write(&file, text).unwrap();
    let out = dir.path().join("out");
    let mut child = spawn_env(&file, &out, &[]);
    // until the source has finished (and its END_OF_STREAM is lost)
    let t0 = Instant::now();
    loop {
        let log = std::fs::read_to_string(out.join("run.stderr")).unwrap_or_default();
        if plain(&log).contains("stage stop (exit 0) stage=\"src\"") {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "{log}");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(3000));
    // SAFETY: kill(2) on our own child
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let (status, log) = wait_exit(&mut child, &out);
    assert_eq!(
        status.code(),
        Some(128 + libc::SIGTERM),
        "{status:?}\n{log}"
    );
    assert!(
        log.contains("upstream finished but no END_OF_STREAM arrived; SIGTERM"),
        "{log}"
    );
    assert!(!log.contains("drain timeout"), "{log}");
    // the loss is reported: what `mid` never got is `missed`
    let s = summary(&out);
    let mid = stage(&s, "mid");
    assert_eq!(
        u(mid, "missed") + u(mid, "gaps") + u(mid, "msgs_in"),
        3000,
        "{s}"
    );
    assert!(u(mid, "missed") > 0, "{s}");
    assert!(u(stage(&s, "src"), "undelivered") > 0, "{s}");
}

/// A lossy channel (`overflow = "drop_newest"`, 4 messages) in front of a
/// slow stage: messages are dropped, and every one is counted, and the stream
/// still ends by itself on both transports; the run ends
/// `finished_with_gaps` (exit 3), never plain success. inproc never drops
/// END_OF_STREAM; over shm iceoryx2 may discard it on the full buffer
/// (the publisher is not told), and the supervisor then ends the stage.
#[test]
fn a_lossy_channel_counts_its_drops_and_the_stream_still_ends() {
    for transport in ["shm", "inproc"] {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("p.toml");
        let name = unique(&format!("lossy-{transport}"));
        std::fs::write(
            &file,
            format!(
                r#"[pipeline]
name = "{name}"
transport = "{transport}"
stall_timeout_ms = 60000

[channels.imu]
buffer = 4
overflow = "drop_newest"

[stages.src]
kind = "pattern_source"
outputs = {{ imu = "imu" }}
count = 3000
rate_hz = 0.0

[stages.mid]
kind = "passthrough"
inputs = {{ in = "imu" }}
outputs = {{ out = "nav" }}
busy_us = 300

[channels.nav]
type = "nav"

[stages.sink]
kind = "stats_sink"
inputs = {{ nav = "nav" }}
"#
            ),
        )
        .unwrap();
        let out = dir.path().join("out");
        let o = run(&file, &out);
        // the stream ended, but with a loss: not plain success
        assert_eq!(o.status.code(), Some(3), "{transport}: {}", show(&o));
        let s = summary(&out);
        assert_eq!(s["ending"], "finished_with_gaps", "{transport}: {s}");
        assert_eq!(s["ok"], false, "{transport}: {s}");
        for st in s["stages"].as_array().unwrap() {
            assert_eq!(st["ending"], "finished", "{transport}: {st}");
        }
        let (src, mid) = (stage(&s, "src"), stage(&s, "mid"));
        assert!(
            u(src, "undelivered") > 0,
            "{transport}: the test must overflow"
        );
        // every message is accounted for at the consumer: received, seen
        // missing in the sequence (gaps), or missing at the end (missed)
        assert_eq!(
            u(mid, "msgs_in") + u(mid, "gaps") + u(mid, "missed"),
            3000,
            "{transport}: {mid}"
        );
        assert_eq!(sink_count(&out), u(mid, "msgs_out"), "{transport}");
    }
}
