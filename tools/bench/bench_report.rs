//! Report generation time for a 10 km survey:
//! `cargo run --release --example bench_report [-- --reps N --keep DIR]`.
//!
//! Simulates 11 passes of 960 m on the `straight_1km` line (10.6 km of
//! survey, seed 1), processes it once (`railnav process`, full-run RTS with
//! the predicted σ1/ADEV), then times `railnav report` on it N times (default
//! 5): with the PNG plots and without, both with the design, the config, the
//! σ and the prediction, no truth (a real survey). Prints the median, the
//! fastest and the slowest of each, and the ratio of the two medians.

use std::time::Instant;

use railnav::process::{process, ProcessOptions, Transport};
use railnav::report::{run, ReportArgs};
use railnav::sim::engine::{SimOptions, Simulator};
use railnav::sim::motion::Leg;
use railnav::sim::output::write_survey;
use railnav::sim::scenario::scenario;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let arg = |k: &str| {
        args.iter()
            .position(|a| a == k)
            .and_then(|i| args.get(i + 1))
    };
    let reps: usize = arg("--reps").map(|s| s.parse()).transpose()?.unwrap_or(5);
    let dir = match arg("--keep") {
        Some(d) => std::path::PathBuf::from(d),
        None => std::env::temp_dir().join(format!("bench_report_{}", std::process::id())),
    };
    let mut sc = scenario("straight_1km")?;
    let passes = 11;
    sc.motion.legs = (0..passes)
        .map(|i| Leg {
            rest_before_s: if i == 0 { 60.0 } else { 20.0 },
            to_chainage_m: if i % 2 == 0 { 980.0 } else { 20.0 },
        })
        .collect();
    let opts = SimOptions {
        seed: 1,
        perfect: false,
    };
    let t0 = Instant::now();
    let mut sim = Simulator::new(&sc, opts)?;
    write_survey(&mut sim, &dir, false)?;
    let t_sim = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    process(
        &dir.join("config.yaml"),
        &ProcessOptions {
            out_dir: Some(dir.join("out")),
            transport: Transport::Direct,
            progress: false,
            exe: None,
        },
    )?;
    let t_proc = t0.elapsed().as_secs_f64();
    println!(
        "bench_report: {passes} passes of 960 m ({:.1} km), sim {t_sim:.1} s, process {t_proc:.1} s",
        passes as f64 * 0.96
    );
    let report_args = |plots: bool, k: usize| ReportArgs {
        design: Some(dir.join("design.csv")),
        config: Some(dir.join("config.yaml")),
        std: vec![dir.join("out/railnav_std.txt")],
        predicted: vec![dir.join("out/summary.json")],
        no_plots: !plots,
        ..ReportArgs::new(
            vec![dir.join("out/railnav_smoothed.nav")],
            dir.join(format!("report_{plots}_{k}")),
        )
    };
    let mut medians = Vec::new();
    for plots in [true, false] {
        let mut t = Vec::new();
        for k in 0..reps {
            let a = report_args(plots, k);
            let t0 = Instant::now();
            run(&a)?;
            t.push(t0.elapsed().as_secs_f64());
        }
        let (lo, hi) = (
            t.iter().copied().fold(f64::INFINITY, f64::min),
            t.iter().copied().fold(0.0, f64::max),
        );
        let m = median(&mut t);
        medians.push(m);
        println!(
            "bench_report: report {} plots, {reps} runs: median {m:.2} s (fastest {lo:.2}, slowest {hi:.2})",
            if plots { "with" } else { "without" }
        );
    }
    println!(
        "bench_report: with plots / without, medians: {:.2}",
        medians[0] / medians[1]
    );
    if arg("--keep").is_none() {
        std::fs::remove_dir_all(&dir)?;
    }
    Ok(())
}
