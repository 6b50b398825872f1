//! `railnav process`: the direct path and the same stages over the inproc
//! and shm transports write identical bytes (simulator smoke survey, cut to
//! 30 s to keep the test short).

use railnav::process::{
    process, ProcessOptions, Transport, FILTER_NAV, IMU_ERR_FILE, SMOOTHED_NAV, STD_FILE,
};
use railnav::sim::engine::SimOptions;

fn survey(dir: &std::path::Path) -> std::path::PathBuf {
    survey_with(dir, 30.0, "")
}

/// The smoke survey cut to `span_s`, with `extra` YAML lines appended.
fn survey_with(dir: &std::path::Path, span_s: f64, extra: &str) -> std::path::PathBuf {
    railnav::sim::output::generate(
        "smoke",
        SimOptions {
            seed: 3,
            perfect: false,
        },
        dir,
        false,
    )
    .unwrap();
    let cfg = dir.join("config.yaml");
    let text = std::fs::read_to_string(&cfg).unwrap();
    // process the first 30 s only
    let start: f64 = text
        .lines()
        .find_map(|l| l.strip_prefix("starttime:"))
        .map(|v| v.split('#').next().unwrap().trim().parse().unwrap())
        .unwrap();
    let text: String = text
        .lines()
        .map(|l| {
            if l.starts_with("endtime:") {
                format!("endtime: {:.3}", start + span_s)
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
        + "\n"
        + extra;
    std::fs::write(&cfg, text).unwrap();
    cfg
}

#[test]
fn direct_inproc_and_shm_give_identical_bytes() {
    let d = tempfile::tempdir().unwrap();
    let cfg = survey(d.path());
    let outs = run_all(d.path(), &cfg);
    let rows = std::fs::read_to_string(outs[0].1.join(FILTER_NAV)).unwrap();
    assert!(rows.lines().count() > 1000);
}

/// In-motion alignment from the GNSS track: the live `mech` stage aligns
/// itself (it reads the GNSS channel too) and starts from the same bits as
/// the engine of the direct path.
#[test]
fn gnss_track_alignment_gives_identical_bytes_on_every_transport() {
    let d = tempfile::tempdir().unwrap();
    // the smoke survey stands still for 5.5 s after starttime, then pulls away
    let cfg = survey_with(d.path(), 45.0, "align: gnss_track\nalignspeed: 0.5\n");
    let outs = run_all(d.path(), &cfg);
    let text = std::fs::read_to_string(outs[0].1.join(FILTER_NAV)).unwrap();
    let first_sow: f64 = text
        .lines()
        .next()
        .unwrap()
        .split_whitespace()
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    let c = railnav::io::config::Config::load(&cfg).unwrap();
    let after_start_s = first_sow - c.start_time_s;
    assert!(
        after_start_s > 5.5 && after_start_s < 10.0,
        "navigation starts {after_start_s} s after starttime, expected once the trolley moves (5.5 s)"
    );
    assert!(text.lines().count() > 2000, "{} rows", text.lines().count());
}

/// Runs direct, inproc and shm into DIR/{direct,inproc,shm} and checks that
/// every output file is byte-identical.
fn run_all(
    dir: &std::path::Path,
    cfg: &std::path::Path,
) -> Vec<(&'static str, std::path::PathBuf)> {
    let d = dir;
    let mut outs = Vec::new();
    for (tr, name) in [
        (Transport::Direct, "direct"),
        (Transport::Inproc, "inproc"),
        (Transport::Shm, "shm"),
    ] {
        let out = d.join(name);
        let opts = ProcessOptions {
            out_dir: Some(out.clone()),
            transport: tr,
            progress: false,
            exe: Some(env!("CARGO_BIN_EXE_railnav").into()),
        };
        let rep = process(cfg, &opts).unwrap_or_else(|e| panic!("{name}: {e:#}"));
        assert!(rep.filter_rows > 1000, "{name}: {} rows", rep.filter_rows);
        outs.push((name, out));
    }
    for f in [FILTER_NAV, SMOOTHED_NAV, STD_FILE, IMU_ERR_FILE] {
        let a = std::fs::read(outs[0].1.join(f)).unwrap();
        assert!(!a.is_empty(), "{f}");
        for (name, dir) in &outs[1..] {
            let b = std::fs::read(dir.join(f)).unwrap();
            assert!(
                a == b,
                "{f}: direct and {name} differ ({} vs {} bytes)",
                a.len(),
                b.len()
            );
        }
    }
    outs
}
