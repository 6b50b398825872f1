//! The committed data/sample/ matches the generator (numerically, so that a
//! different libm in the last bit does not matter), and its self-check holds.

use railnav::sim::engine::{SimOptions, Simulator};
use railnav::sim::output::write_survey;
use railnav::sim::scenario::scenario;
use std::path::Path;

fn rows(p: &Path) -> Vec<Vec<f64>> {
    std::fs::read_to_string(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .lines()
        .filter(|l| !l.starts_with("chainage"))
        .map(|l| {
            l.split([' ', ','])
                .filter(|x| !x.is_empty())
                .map(|x| x.parse::<f64>().unwrap_or(f64::NAN))
                .collect()
        })
        .collect()
}

#[test]
fn committed_sample_matches_generator() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample");
    let tmp = tempfile::tempdir().unwrap();
    let mut s = Simulator::new(
        &scenario("sample").unwrap(),
        SimOptions {
            seed: 1,
            perfect: false,
        },
    )
    .unwrap();
    write_survey(&mut s, tmp.path(), false).unwrap();
    for f in ["imu.txt", "gnss.txt", "truth.nav", "odo.txt", "track.csv"] {
        let a = rows(&dir.join(f));
        let b = rows(&tmp.path().join(f));
        assert_eq!(a.len(), b.len(), "{f}: row count; regenerate data/sample");
        for (i, (ra, rb)) in a.iter().zip(&b).enumerate() {
            assert_eq!(ra.len(), rb.len(), "{f} line {}", i + 1);
            for (x, y) in ra.iter().zip(rb) {
                let tol = 1e-9 * x.abs().max(1e-3);
                assert!(
                    (x - y).abs() <= tol || (x.is_nan() && y.is_nan()),
                    "{f} line {}: {x} vs {y}: regenerate data/sample with `railnav sim --scenario sample --seed 1 --out data/sample`",
                    i + 1
                );
            }
        }
    }
    let total: u64 = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum();
    assert!(total < 9_000_000, "data/sample grew to {total} bytes");
}
