//! Named scenarios (`railnav sim --list`).

use super::kinematics::{BodyMotionSpec, MountSpec};
use super::motion::{Leg, MotionSpec};
use super::sensors::{GnssSpec, OdoSpec, Outage};
use super::track::{HElement, IrregularitySpec, TrackSpec, VElement};
use serde::{Deserialize, Serialize};

/// Everything that defines a simulated survey (plus the seed).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    pub gps_week: u32,
    /// GPS seconds of week of the first IMU epoch (an integer second).
    pub start_sow_s: f64,
    pub imu_rate_hz: f64,
    /// `navigation`, `tactical`, `mems` or a TOML path.
    pub imu_profile: String,
    pub track: TrackSpec,
    pub motion: MotionSpec,
    pub body: BodyMotionSpec,
    pub mount: MountSpec,
    pub gnss: GnssSpec,
    pub odo: OdoSpec,
    /// NHC measurement std [lateral, vertical] written into config.yaml,
    /// m/s (a single number in a scenario file sets both).
    #[serde(deserialize_with = "one_or_two")]
    pub nhc_std_mps: [f64; 2],
}

/// `0.01` or `[0.01, 0.005]`.
fn one_or_two<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; 2], D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum OneOrTwo {
        One(f64),
        Two([f64; 2]),
    }
    Ok(match OneOrTwo::deserialize(d)? {
        OneOrTwo::One(x) => [x, x],
        OneOrTwo::Two(v) => v,
    })
}

/// (name, one-line description) of every built-in scenario.
pub const SCENARIOS: &[(&str, &str)] = &[
    (
        "smoke",
        "~65 s: straight into a clothoid and curve with cant, 100 m forward then 40 m back, navigation grade, RTK 1 Hz, odometer",
    ),
    (
        "sample",
        "~2 min: curve with clothoid transitions, cant and a vertical curve, 170 m out and 140 m back; the embedded data/sample/",
    ),
    (
        "straight_1km",
        "~37 min: 1 km straight, 3 m/s, 3 round trips (pulled back without turning), navigation grade, RTK 1 Hz: the paper-like survey",
    ),
    (
        "curve",
        "~12 min: 750 m with clothoid transitions (R 600 m, cant 100 mm) and a crest vertical curve, 3 passes",
    ),
    (
        "outage",
        "~6 min: 500 m straight round trip with GNSS outages of 30 s and 60 s and 1 % outliers",
    ),
];

fn origin() -> (f64, f64, f64) {
    // near Wuhan
    (30.5281, 114.3562, 21.5)
}

fn base(name: &str, track: TrackSpec, motion: MotionSpec) -> Scenario {
    let description = SCENARIOS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, d)| d.to_string())
        .unwrap_or_default();
    Scenario {
        name: name.to_string(),
        description,
        gps_week: 2345,
        start_sow_s: 356_400.0,
        imu_rate_hz: 200.0,
        imu_profile: "navigation".into(),
        track,
        motion,
        body: BodyMotionSpec::default(),
        mount: MountSpec::default(),
        gnss: GnssSpec::default(),
        odo: OdoSpec::default(),
        nhc_std_mps: crate::nav::config::DEFAULT_NHC_STD_MPS,
    }
}

fn track(heading_deg: f64, horizontal: Vec<HElement>, vertical: Vec<VElement>) -> TrackSpec {
    let (lat, lon, h) = origin();
    TrackSpec {
        origin_lat_deg: lat,
        origin_lon_deg: lon,
        origin_h_m: h,
        start_heading_deg: heading_deg,
        chainage_start_m: 0.0,
        horizontal,
        vertical,
        irregularity: IrregularitySpec::default(),
        earth_curvature: true,
    }
}

fn clothoid(len: f64, k0: f64, k1: f64, c0: f64, c1: f64) -> HElement {
    HElement {
        length_m: len,
        curvature_start_1pm: k0,
        curvature_end_1pm: k1,
        cant_start_rad: c0,
        cant_end_rad: c1,
    }
}

fn grade(len: f64, g0: f64, g1: f64) -> VElement {
    VElement {
        length_m: len,
        grade_start: g0,
        grade_end: g1,
    }
}

fn motion(start: f64, legs: &[(f64, f64)], rest_after: f64) -> MotionSpec {
    MotionSpec {
        start_chainage_m: start,
        cruise_speed_mps: 3.0,
        ramp_time_s: 4.0,
        push_modulation: 0.05,
        push_period_s: 2.4,
        legs: legs
            .iter()
            .map(|&(r, to)| Leg {
                rest_before_s: r,
                to_chainage_m: to,
            })
            .collect(),
        rest_after_s: rest_after,
    }
}

/// Curve with transitions: straight, clothoid in, arc, clothoid out, straight.
fn curve_track(straight: f64, trans: f64, radius: f64, arc: f64, cant: f64) -> Vec<HElement> {
    let k = 1.0 / radius;
    vec![
        HElement::straight(straight),
        clothoid(trans, 0.0, k, 0.0, cant),
        clothoid(arc, k, k, cant, cant),
        clothoid(trans, k, 0.0, cant, 0.0),
        HElement::straight(straight),
    ]
}

/// Build a named scenario.
pub fn scenario(name: &str) -> anyhow::Result<Scenario> {
    let sc = match name {
        "smoke" => scenario_smoke(),
        "sample" => scenario_sample(),
        "straight_1km" => scenario_straight_1km(),
        "curve" => scenario_curve(),
        "outage" => scenario_outage(),
        other => anyhow::bail!(
            "unknown scenario '{other}'; known: {}",
            SCENARIOS.iter().map(|s| s.0).collect::<Vec<_>>().join(", ")
        ),
    };
    Ok(sc)
}

/// The `smoke` scenario.
fn scenario_smoke() -> Scenario {
    let h = vec![
        HElement::straight(60.0),
        clothoid(40.0, 0.0, 1.0 / 1200.0, 0.0, 0.03),
        clothoid(150.0, 1.0 / 1200.0, 1.0 / 1200.0, 0.03, 0.03),
    ];
    let v = vec![
        grade(60.0, 0.002, 0.002),
        grade(100.0, 0.002, -0.001),
        grade(100.0, -0.001, -0.001),
    ];
    base(
        "smoke",
        track(65.0, h, v),
        motion(20.0, &[(5.0, 120.0), (3.0, 80.0)], 2.0),
    )
}

/// The `sample` scenario.
fn scenario_sample() -> Scenario {
    let h = curve_track(50.0, 60.0, 800.0, 80.0, 0.05);
    let v = vec![
        grade(100.0, 0.003, 0.003),
        grade(100.0, 0.003, -0.002),
        grade(100.0, -0.002, -0.002),
    ];
    base(
        "sample",
        track(118.0, h, v),
        motion(20.0, &[(8.0, 190.0), (5.0, 50.0)], 3.0),
    )
}

/// The `straight_1km` scenario.
fn scenario_straight_1km() -> Scenario {
    let h = vec![HElement::straight(1100.0)];
    let v = vec![grade(1100.0, 0.001, 0.001)];
    let legs: Vec<(f64, f64)> = (0..6)
        .map(|i| {
            (
                if i == 0 { 60.0 } else { 20.0 },
                if i % 2 == 0 { 1040.0 } else { 40.0 },
            )
        })
        .collect();
    base("straight_1km", track(92.0, h, v), motion(40.0, &legs, 30.0))
}

/// The `curve` scenario.
fn scenario_curve() -> Scenario {
    let h = curve_track(150.0, 100.0, 600.0, 250.0, 0.07);
    let v = vec![
        grade(200.0, 0.004, 0.004),
        grade(200.0, 0.004, -0.003),
        grade(350.0, -0.003, -0.003),
    ];
    base(
        "curve",
        track(40.0, h, v),
        motion(50.0, &[(30.0, 700.0), (20.0, 50.0), (20.0, 700.0)], 10.0),
    )
}

/// The `outage` scenario.
fn scenario_outage() -> Scenario {
    let h = vec![HElement::straight(600.0)];
    let v = vec![grade(600.0, -0.002, -0.002)];
    let mut sc = base(
        "outage",
        track(95.0, h, v),
        motion(30.0, &[(30.0, 530.0), (20.0, 30.0)], 10.0),
    );
    sc.gnss.outages = vec![
        Outage {
            start_s: 100.0,
            duration_s: 30.0,
        },
        Outage {
            start_s: 250.0,
            duration_s: 60.0,
        },
    ];
    sc.gnss.outlier_probability = 0.01;
    sc
}

/// A built-in scenario by name, or a scenario file: `.json` (a [`Scenario`],
/// or the `scenario.json` a run writes, whose `scenario` member is used) or
/// `.toml` (a [`Scenario`]).
pub fn load(name_or_path: &str) -> anyhow::Result<Scenario> {
    let lower = name_or_path.to_ascii_lowercase();
    if !(lower.ends_with(".json") || lower.ends_with(".toml")) {
        return scenario(name_or_path);
    }
    let text = std::fs::read_to_string(name_or_path)
        .map_err(|e| anyhow::anyhow!("{name_or_path}: cannot read scenario file: {e}"))?;
    if lower.ends_with(".toml") {
        return toml::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{name_or_path}: invalid scenario: {e}"));
    }
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
        anyhow::anyhow!(
            "{name_or_path}:{}:{}: invalid JSON: {e}",
            e.line(),
            e.column()
        )
    })?;
    let v = match v.get("scenario") {
        Some(inner) if inner.is_object() => inner.clone(),
        _ => v,
    };
    serde_json::from_value(v).map_err(|e| anyhow::anyhow!("{name_or_path}: invalid scenario: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenario_files_round_trip() {
        let d = tempfile::tempdir().unwrap();
        let sc = scenario("curve").unwrap();
        let pj = d.path().join("s.json");
        std::fs::write(
            &pj,
            serde_json::to_string(&serde_json::json!({ "seed": 1, "scenario": sc })).unwrap(),
        )
        .unwrap();
        assert_eq!(load(pj.to_str().unwrap()).unwrap(), sc);
        let pt = d.path().join("s.toml");
        std::fs::write(&pt, toml::to_string(&sc).unwrap()).unwrap();
        assert_eq!(load(pt.to_str().unwrap()).unwrap(), sc);
        std::fs::write(&pj, "{ \"name\": 3 }").unwrap();
        let e = format!("{}", load(pj.to_str().unwrap()).unwrap_err());
        assert!(e.contains("s.json"), "{e}");
    }
}
