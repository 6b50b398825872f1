//! railnav's ADEV / OADEV against allantools (`data_type='freq'`, rate =
//! 1/spacing, taus = m·spacing) on the seeded sequence of
//! tools/allantools_ref.py, committed as tests/data/allantools_ref.json.

use railnav::metrics::stats;

#[test]
fn adev_and_oadev_match_allantools() {
    let txt = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/allantools_ref.json"
    ))
    .unwrap();
    let v: serde_json::Value = serde_json::from_str(&txt).unwrap();
    let y: Vec<f64> = v["y"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert_eq!(y.len(), 2000);
    let mut checked = 0;
    for (key, f) in [
        ("adev", stats::adev as fn(&[f64], usize) -> Option<f64>),
        ("oadev", stats::oadev),
    ] {
        let rows = v[key].as_array().unwrap();
        assert!(
            rows.len() >= 8,
            "{key}: allantools returned {} taus",
            rows.len()
        );
        for r in rows {
            let m = r["m"].as_u64().unwrap() as usize;
            let want = r["dev"].as_f64().unwrap();
            let got = f(&y, m).unwrap_or_else(|| panic!("{key} m={m} undefined"));
            let rel = (got - want).abs() / want;
            assert!(
                rel < 1e-10,
                "{key} m={m}: railnav {got:e} allantools {want:e} rel {rel:e}"
            );
            checked += 1;
        }
    }
    assert!(checked >= 16);
}
