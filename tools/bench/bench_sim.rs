//! Simulator throughput: `cargo run --release --example bench_sim [SCENARIO]`.
//!
//! Times (1) the generator alone (exact kinematics, quadrature, sensor errors)
//! and (2) the whole `railnav sim` output (all files, buffered writers) for
//! the scenario (default `straight_1km`, the 37-minute paper-like survey),
//! and prints epochs/s and the wall time.

use std::time::Instant;

use railnav::sim::engine::{SimOptions, Simulator};
use railnav::sim::output::write_survey;
use railnav::sim::scenario::scenario;

fn main() -> anyhow::Result<()> {
    let name = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "straight_1km".into());
    let sc = scenario(&name)?;
    let opts = SimOptions {
        seed: 1,
        perfect: false,
    };

    let mut sim = Simulator::new(&sc, opts)?;
    let t0 = Instant::now();
    let mut n = 0u64;
    let mut check = 0.0;
    while let Some(e) = sim.next_epoch() {
        check += e.dvel_mps[2];
        n += 1;
    }
    let gen_s = t0.elapsed().as_secs_f64();
    println!(
        "{name}: generator only: {n} epochs ({:.0} s of survey) in {gen_s:.2} s = {:.0} epochs/s ({:.1} µs/epoch) [Σdv_z {check:.3}]",
        n.saturating_sub(1) as f64 * sim.dt_s,
        n as f64 / gen_s,
        gen_s / n as f64 * 1e6
    );

    let dir = std::env::temp_dir().join(format!("bench_sim_{}", std::process::id()));
    let mut sim = Simulator::new(&sc, opts)?;
    let t0 = Instant::now();
    let s = write_survey(&mut sim, &dir, false)?;
    let all_s = t0.elapsed().as_secs_f64();
    let mut bytes = 0u64;
    for e in std::fs::read_dir(&dir)? {
        bytes += e?.metadata()?.len();
    }
    println!(
        "{name}: full output: {} epochs, {:.1} MB in {all_s:.2} s = {:.0} epochs/s",
        s.imu_epochs,
        bytes as f64 / 1e6,
        s.imu_epochs as f64 / all_s
    );
    std::fs::remove_dir_all(&dir)?;
    Ok(())
}
