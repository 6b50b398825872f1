//! `railnav sim`: generate a seeded survey with truth.

use super::engine::SimOptions;
use super::scenario::SCENARIOS;
use clap::Args;
use std::io::IsTerminal;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct SimArgs {
    /// List the scenarios and exit.
    #[arg(long)]
    pub list: bool,
    /// Scenario name (see --list), or a scenario file (.json, e.g. a scenario.json
    /// written by a run, or .toml).
    #[arg(long, default_value = "smoke")]
    pub scenario: String,
    /// RNG seed: same seed, same bytes.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output directory for the survey (KF-GINS files, truth, config.yaml); required
    /// unless --list.
    #[arg(long, required_unless_present = "list")]
    pub out: Option<PathBuf>,
    /// Switch every sensor error off (IMU, GNSS, odometer).
    #[arg(long)]
    pub perfect: bool,
    /// IMU profile: navigation, tactical, mems, or a TOML file (overrides the scenario's).
    #[arg(long)]
    pub imu: Option<String>,
    /// Switch the trolley body motion off (the NHC then holds exactly).
    #[arg(long)]
    pub no_body_motion: bool,
    /// Switch the track irregularities off.
    #[arg(long)]
    pub no_irregularities: bool,
    /// Do not write odo.txt.
    #[arg(long)]
    pub no_odo: bool,
}

pub fn run(a: SimArgs) -> anyhow::Result<()> {
    if a.list {
        for (name, desc) in SCENARIOS {
            println!("{name:<14} {desc}");
        }
        return Ok(());
    }
    let out = a
        .out
        .clone()
        .ok_or_else(|| anyhow::anyhow!("railnav sim: --out DIR is required (or --list)"))?;
    let mut sc = super::scenario::load(&a.scenario)?;
    if let Some(p) = &a.imu {
        sc.imu_profile = p.clone();
    }
    if a.no_body_motion {
        sc.body.enabled = false;
    }
    if a.no_irregularities {
        sc.track.irregularity.enabled = false;
    }
    if a.no_odo {
        sc.odo.enabled = false;
    }
    let opts = SimOptions {
        seed: a.seed,
        perfect: a.perfect,
    };
    let mut sim = super::engine::Simulator::new(&sc, opts)?;
    tracing::info!(
        scenario = %sc.name,
        seed = a.seed,
        perfect = a.perfect,
        epochs = sim.n_epochs,
        "generating survey"
    );
    let s = super::output::write_survey(&mut sim, &out, std::io::stderr().is_terminal())?;
    println!(
        "railnav sim: scenario {} seed {}{}: {} IMU epochs ({:.1} s, {:.1} m travelled), {} GNSS fixes ({} dropped in outages, {} outliers), {} odometer samples, {} sleepers -> {} in {:.2} s",
        s.scenario,
        s.seed,
        if s.perfect { " (perfect)" } else { "" },
        s.imu_epochs,
        s.duration_s,
        s.distance_m,
        s.gnss_fixes,
        s.gnss_outage_dropped,
        s.gnss_outliers,
        s.odo_samples,
        s.sleepers,
        out.display(),
        s.generation_time_s
    );
    Ok(())
}
