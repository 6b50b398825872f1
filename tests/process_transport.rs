//! `railnav process`: the direct path and the same stages over the inproc
//! and shm transports write identical bytes (simulator smoke survey, cut to
//! 30 s to keep the test short).

use railnav::process::{
    process, ProcessOptions, Transport, FILTER_NAV, IMU_ERR_FILE, SMOOTHED_NAV, STD_FILE,
};
use railnav::sim::engine::SimOptions;

fn survey(dir: &std::path::Path) -> std::path::PathBuf {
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
                format!("endtime: {:.3}", start + 30.0)
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(&cfg, text).unwrap();
    cfg
}

#[test]
fn direct_inproc_and_shm_give_identical_bytes() {
    let d = tempfile::tempdir().unwrap();
    let cfg = survey(d.path());
    let mut outs = Vec::new();
    for (tr, name) in [
        (Transport::Direct, "direct"),
        (Transport::Inproc, "inproc"),
        (Transport::Shm, "shm"),
    ] {
        let out = d.path().join(name);
        let opts = ProcessOptions {
            out_dir: Some(out.clone()),
            transport: tr,
            progress: false,
            exe: Some(env!("CARGO_BIN_EXE_railnav").into()),
        };
        let rep = process(&cfg, &opts).unwrap_or_else(|e| panic!("{name}: {e:#}"));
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
}
