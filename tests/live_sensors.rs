//! Promises: a pipeline whose filter config names a sensor that no channel
//! feeds is refused, naming the pipeline file and line and the config file
//! and key, unless the filter stage says `ignore_sensors`; and the demo,
//! which feeds the sample's odometer, writes the same `.nav` rows as
//! `railnav process` on the sample with the same smoother settings.

mod common;
use common::*;

use std::path::{Path, PathBuf};

use railnav::pipeline::Pipeline;

fn root() -> &'static str {
    env!("CARGO_MANIFEST_DIR")
}

/// A mech + filter pipeline on the sample's config; `odo` connects the
/// filter's odometer input, `extra` is appended to the filter stage.
fn pipeline(config: &Path, odo: bool, extra: &str) -> String {
    let odo_in = if odo { ", odo = \"odo\"" } else { "" };
    let cfg = config.display();
    format!(
        r#"[pipeline]
name = "{name}"

[stages.ingest]
kind = "kfgins_files"
outputs = {{ imu = "imu", gnss = "gnss", odo = "odo" }}
imu_file = "{root}/data/sample/imu.txt"
gnss_file = "{root}/data/sample/gnss.txt"
odo_file = "{root}/data/sample/odo.txt"

[stages.mech]
kind = "mech"
inputs = {{ imu = "imu", correction = "filter.correction" }}
outputs = {{ nav_ins = "nav.ins" }}
config = "{cfg}"

[stages.filter]
kind = "filter"
inputs = {{ nav_ins = "nav.ins", gnss = "gnss"{odo_in} }}
outputs = {{ nav_filter = "nav.filter", correction = "filter.correction" }}
config = "{cfg}"
{extra}
[stages.sink]
kind = "stats_sink"
inputs = {{ nav = "nav.filter" }}
"#,
        name = unique("sensors"),
        root = root(),
    )
}

fn check(text: &str) -> Result<Pipeline, String> {
    let dir = tempfile::tempdir().unwrap();
    Pipeline::parse(Path::new("live.toml"), text, true, Some(dir.path())).map_err(|e| e.to_string())
}

fn sample_config() -> PathBuf {
    PathBuf::from(format!("{}/data/sample/config.yaml", root()))
}

/// The line of `needle` in `text` (1-based).
fn line_of(text: &str, needle: &str) -> usize {
    text.lines().position(|l| l.starts_with(needle)).unwrap() + 1
}

#[test]
fn a_filter_config_odometer_no_channel_feeds_is_refused_naming_both_files() {
    let text = pipeline(&sample_config(), false, "");
    let e = check(&text).unwrap_err();
    let line = line_of(&text, "inputs = { nav_ins");
    let at = format!("live.toml:{line}: `stages.filter.inputs`");
    assert!(e.contains(&at), "expected `{at}` in:\n{e}");
    assert!(e.contains("config.yaml"), "config file named:\n{e}");
    assert!(e.contains("`odopath`"), "config key named:\n{e}");
    assert!(e.contains("ignore_sensors"), "the way out named:\n{e}");
}

#[test]
fn the_odometer_fed_or_explicitly_ignored_is_accepted() {
    check(&pipeline(&sample_config(), true, "")).unwrap();
    check(&pipeline(
        &sample_config(),
        false,
        "ignore_sensors = [\"odo\"]\n",
    ))
    .unwrap();
}

#[test]
fn gnss_velocity_without_a_gnss_channel_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(sample_config())
        .unwrap()
        .replace("gnssvel: false", "gnssvel: true")
        .replace(
            "\"imu.txt\"",
            &format!("\"{}/data/sample/imu.txt\"", root()),
        )
        .replace(
            "\"gnss.txt\"",
            &format!("\"{}/data/sample/gnss.txt\"", root()),
        )
        .replace(
            "\"odo.txt\"",
            &format!("\"{}/data/sample/odo.txt\"", root()),
        )
        .replace(
            "\"truth.nav\"",
            &format!("\"{}/data/sample/truth.nav\"", root()),
        );
    let cfg = dir.path().join("vel.yaml");
    std::fs::write(&cfg, text).unwrap();
    let p =
        pipeline(&cfg, true, "").replace(", gnss = \"gnss\", odo = \"odo\" }", ", odo = \"odo\" }");
    let e = check(&p).unwrap_err();
    assert!(e.contains("`gnssvel`"), "{e}");
    assert!(e.contains("vel.yaml"), "{e}");
    let p = p.replace(
        "[stages.sink]",
        "ignore_sensors = [\"gnss_vel\"]\n[stages.sink]",
    );
    // ingest's gnss output then has no consumer, which is allowed
    check(&p).unwrap();
}

#[test]
fn an_unknown_ignored_sensor_is_an_error_naming_its_line() {
    let text = pipeline(&sample_config(), true, "ignore_sensors = [\"lidar\"]\n");
    let e = check(&text).unwrap_err();
    let line = line_of(&text, "ignore_sensors");
    let at = format!("live.toml:{line}: `stages.filter.ignore_sensors`");
    assert!(e.contains(&at), "expected `{at}` in:\n{e}");
    assert!(e.contains("odo") && e.contains("gnss_vel"), "{e}");
}

/// The sample's config with absolute data paths and the demo's smoother.
fn process_config(dir: &Path, lag_s: f64) -> PathBuf {
    let r = root();
    let text: String = std::fs::read_to_string(sample_config())
        .unwrap()
        .lines()
        .map(|l| {
            for f in ["imu.txt", "gnss.txt", "odo.txt", "truth.nav"] {
                let q = format!("\"{f}\"");
                if l.contains(&q) {
                    return l.replace(&q, &format!("\"{r}/data/sample/{f}\""));
                }
            }
            if l.starts_with("smoother:") {
                return "smoother: fixed_lag".into();
            }
            if l.starts_with("fixedlag:") {
                return format!("fixedlag: {lag_s}");
            }
            l.to_string()
        })
        .collect::<Vec<_>>()
        .join("\n");
    let p = dir.join("config.yaml");
    std::fs::write(&p, text + "\n").unwrap();
    p
}

#[test]
fn the_demo_feeds_the_odometer_and_equals_railnav_process_on_the_sample() {
    let r = root();
    let demo = std::fs::read_to_string(format!("{r}/pipelines/demo.toml")).unwrap();
    let lag_s: f64 = demo
        .lines()
        .find_map(|l| l.strip_prefix("lag_s = "))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    // the shipped demo, renamed, with a kfgins_writer beside its sink
    let dir = tempfile::tempdir().unwrap();
    let text = demo
        .replace("name = \"demo\"", &format!("name = \"{}\"", unique("demo-eq")))
        .replace("../data/sample/", &format!("{r}/data/sample/"))
        // `railnav process` works in seconds of week, as the files are: so
        // does this copy (the shipped demo stamps continuous GPS seconds)
        .replace("gps_week = 2345  #", "gps_week = 0  #")
        + "\n[stages.writer]\nkind = \"kfgins_writer\"\n\
           inputs = { nav = \"nav.filter\", epoch = \"filter.epoch\", smoothed = \"nav.smoothed\" }\n\
           gps_week = 2345\n";
    let file = dir.path().join("demo.toml");
    std::fs::write(&file, text).unwrap();
    let live = tempfile::tempdir().unwrap();
    let o = run(&file, live.path());
    assert!(o.status.success(), "{}", show(&o));
    let s = summary(live.path());
    let filter = stage(&s, "filter");
    let odo_rows = std::fs::read_to_string(format!("{r}/data/sample/odo.txt"))
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .count() as u64;
    let n_imu = std::fs::read_to_string(format!("{r}/data/sample/imu.txt"))
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .count() as u64;
    let n_gnss = std::fs::read_to_string(format!("{r}/data/sample/gnss.txt"))
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .count() as u64;
    assert_eq!(
        u(filter, "msgs_in"),
        n_imu + n_gnss + odo_rows,
        "the filter took every odometer sample: {filter}"
    );

    let post = tempfile::tempdir().unwrap();
    let cfg = process_config(post.path(), lag_s);
    let o = std::process::Command::new(railnav())
        .args(["process", "--no-progress", "--out"])
        .arg(post.path().join("out"))
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", show(&o));
    for f in [railnav::process::FILTER_NAV, railnav::process::SMOOTHED_NAV] {
        let a = std::fs::read_to_string(live.path().join(f)).unwrap();
        let b = std::fs::read_to_string(post.path().join("out").join(f)).unwrap();
        assert!(
            a.lines().count() as u64 >= n_imu - 1,
            "{f}: {} rows",
            a.lines().count()
        );
        let first_diff = a.lines().zip(b.lines()).position(|(x, y)| x != y);
        assert!(
            first_diff.is_none() && a.lines().count() == b.lines().count(),
            "{f}: live and post-processed rows differ (first at row {first_diff:?}; {} vs {} rows)",
            a.lines().count(),
            b.lines().count()
        );
    }
}
