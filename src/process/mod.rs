//! `railnav process CONFIG`: batch post-processing of KF-GINS files.
//!
//! Reads the config (KF-GINS YAML or railnav TOML, [`crate::io::config`]),
//! runs the forward filter ([`crate::nav::engine::Engine`]) over the IMU,
//! GNSS (and odometer) files, smooths with the configured smoother
//! ([`crate::nav::smoother::NavSmoother`], the code of the smoother stage),
//! and writes into the output directory:
//!
//! - `railnav_filter.nav`: forward filter, one row per IMU epoch, KF-GINS
//!   11-column layout (lat/lon with 12 decimals);
//! - `railnav_smoothed.nav`: smoothed, same layout (not written with
//!   `smoother: none`);
//! - `railnav_std.txt`: KF-GINS 22-column std (filter P⁺), one row per
//!   covariance epoch (the covariance is only defined there);
//! - `railnav_imu_err.txt`: KF-GINS 13-column IMU errors (nominal + filtered
//!   error), one row per covariance epoch.
//!
//! Time inside is the files' seconds of week; `gpsweek` only fills the
//! .nav week column.

mod accuracy;
mod direct;
mod pipeline;

use crate::io::config::{Config, SmootherKind};
use crate::nav::smoother::{apply_to_nav, NavOutput, NavSmoother, NavSmootherKind};
use anyhow::Context;
use std::path::{Path, PathBuf};

pub use crate::io::navfile::read_trajectory;
pub use accuracy::{accuracy_summary, AccuracySummary};
pub use direct::process_direct;
pub use pipeline::{pipeline_model, process_pipeline, PIPELINE_FILE};

pub use crate::io::kfgins::output_names::{FILTER_NAV, IMU_ERR_FILE, SMOOTHED_NAV, STD_FILE};

/// Block of the fixed-lag smoother in post-processing, s.
pub const FIXED_LAG_BLOCK_S: f64 = 1.0;

/// How `railnav process` runs the chain.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    /// The library engine and smoother called directly (fastest).
    Direct,
    /// The stages (kfgins_files → timesync → mech ⇄ filter → smoother →
    /// kfgins_writer) as threads over crossbeam channels.
    Inproc,
    /// The same stages, one process each, over iceoryx2 shared memory.
    Shm,
}

/// Options of a processing run.
#[derive(Debug, Clone)]
pub struct ProcessOptions {
    /// Output directory (default: the config's `outputpath`).
    pub out_dir: Option<PathBuf>,
    pub transport: Transport,
    /// Show a progress bar on stderr (hidden when stderr is not a terminal).
    pub progress: bool,
    /// The `railnav` executable the shm transport spawns stages with
    /// (default: this executable).
    pub exe: Option<PathBuf>,
}

impl Default for ProcessOptions {
    fn default() -> Self {
        Self {
            out_dir: None,
            transport: Transport::Direct,
            progress: true,
            exe: None,
        }
    }
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct ProcessReport {
    pub out_dir: PathBuf,
    pub files: Vec<PathBuf>,
    pub imu_records: u64,
    /// IMU records after `endtime` (not processed).
    pub imu_after_end: u64,
    pub gnss_records: u64,
    pub odo_records: u64,
    pub epochs: u64,
    pub filter_rows: u64,
    pub smoothed_rows: u64,
    /// Data time span processed, s.
    pub data_s: f64,
    /// Wall-clock time, s.
    pub wall_s: f64,
    pub filter_summary: String,
    pub smoother_summary: String,
    /// Accuracy against `truthpath` (filter, smoothed), when given.
    pub accuracy: Vec<(String, AccuracySummary)>,
}

impl ProcessReport {
    pub fn realtime_factor(&self) -> f64 {
        if self.wall_s > 0.0 {
            self.data_s / self.wall_s
        } else {
            f64::INFINITY
        }
    }
}

/// The smoother `railnav process` uses for a config (also the smoother
/// stage's settings in the pipeline form).
pub fn smoother_for(cfg: &Config, epoch_rate_hz: f64, duration_s: f64) -> Option<NavSmoother> {
    let kind = match cfg.smoother {
        SmootherKind::None => return None,
        SmootherKind::Rts => NavSmootherKind::Rts,
        SmootherKind::FixedLag => NavSmootherKind::FixedLag {
            lag_s: cfg.fixed_lag_s,
            block_s: FIXED_LAG_BLOCK_S,
        },
    };
    Some(
        NavSmoother::new(
            kind,
            NavOutput::PerNav,
            apply_to_nav,
            epoch_rate_hz,
            cfg.imu_rate_hz,
            duration_s,
            false,
        )
        .with_play_consider(crate::nav::updates::nhc::PlayConsider::from_config(
            &cfg.filter,
        )),
    )
}

fn progress_bar(enabled: bool, span_s: f64) -> indicatif::ProgressBar {
    if !enabled {
        return indicatif::ProgressBar::hidden();
    }
    let pb = indicatif::ProgressBar::with_draw_target(
        Some((span_s.max(0.0) * 10.0) as u64),
        indicatif::ProgressDrawTarget::stderr(),
    );
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{spinner} [{elapsed_precise}] {wide_bar} {percent:>3}% data {msg} (eta {eta})",
    ) {
        pb.set_style(style);
    }
    pb
}

/// The output directory of a run (default: the config's `outputpath`), created.
fn output_dir(cfg: &Config, opts: &ProcessOptions) -> anyhow::Result<PathBuf> {
    let out_dir = opts
        .out_dir
        .clone()
        .unwrap_or_else(|| cfg.output_path.clone());
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("cannot create output directory {}", out_dir.display()))?;
    Ok(out_dir)
}

/// Runs `railnav process` on a config file.
pub fn process(config_path: &Path, opts: &ProcessOptions) -> anyhow::Result<ProcessReport> {
    let cfg = Config::load(config_path)?;
    match opts.transport {
        Transport::Direct => process_direct(&cfg, opts),
        Transport::Inproc | Transport::Shm => process_pipeline(&cfg, opts),
    }
}

/// Direct path: library engine + smoother in this thread.
pub fn process_direct(cfg: &Config, opts: &ProcessOptions) -> anyhow::Result<ProcessReport> {
    let wall = std::time::Instant::now();
    let fcfg = cfg.filter;
    let mut engine = Engine::new(&fcfg).context("filter settings")?;
    let out_dir = opts
        .out_dir
        .clone()
        .unwrap_or_else(|| cfg.output_path.clone());
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("cannot create output directory {}", out_dir.display()))?;

    let file_end = last_time_of_file(&cfg.imu_path)?.unwrap_or(cfg.start_time_s);
    let end_s = cfg
        .end_time_s
        .unwrap_or(file_end)
        .min(file_end.max(cfg.start_time_s));
    let span_s = (end_s - cfg.start_time_s).max(0.0);
    // covariance epoch rate (buffer reservation only)
    let epoch_rate_hz = fcfg.epoch_rate_bound_hz(cfg.imu_rate_hz);

    let mut files = vec![
        out_dir.join(FILTER_NAV),
        out_dir.join(STD_FILE),
        out_dir.join(IMU_ERR_FILE),
    ];
    let smoother = smoother_for(cfg, epoch_rate_hz, span_s + 10.0);
    let smoothed_nav = match smoother {
        Some(_) => {
            files.push(out_dir.join(SMOOTHED_NAV));
            Some(NavWriter::create(out_dir.join(SMOOTHED_NAV), cfg.gps_week)?)
        }
        None => None,
    };
    let mut out = Outputs {
        filter_nav: NavWriter::create(out_dir.join(FILTER_NAV), cfg.gps_week)?,
        smoothed_nav,
        std: StdWriter::create(out_dir.join(STD_FILE))?,
        imu_err: ImuErrWriter::create(out_dir.join(IMU_ERR_FILE))?,
        smoother,
        epochs: 0,
        first_err: None,
    };

    let imu = ImuReader::open_with_len(&cfg.imu_path, cfg.imu_columns)?;
    let mut gnss = GnssReader::open(&cfg.gnss_path)?.peekable();
    let mut odo = match &cfg.odo_path {
        Some(p) => Some(OdoReader::open(p)?.peekable()),
        None => None,
    };
    let mut rep = ProcessReport {
        out_dir: out_dir.clone(),
        ..Default::default()
    };
    let pb = progress_bar(opts.progress, span_s);
    let mut first_t: Option<f64> = None;
    let mut last_t = cfg.start_time_s;
    for rec in imu {
        let r = rec?;
        rep.imu_records += 1;
        if cfg.end_time_s.is_some_and(|e| r.t_s > e) {
            rep.imu_after_end += 1;
            continue;
        }
        // every measurement with t <= t_imu goes in before the IMU sample
        while let Some(g) = gnss.next_if(|g| g.as_ref().map_or(true, |g| g.t_s <= r.t_s)) {
            let g = g?;
            rep.gnss_records += 1;
            let fix: GnssFix = g.to_msg();
            engine.add_gnss(&fix);
        }
        if let Some(o) = &mut odo {
            while let Some(x) = o.next_if(|x| x.as_ref().map_or(true, |x| x.t_s <= r.t_s)) {
                let x = x?;
                rep.odo_records += 1;
                let m: OdoSample = x.to_msg();
                engine.add_odo(&m);
            }
        }
        if let Some(m) = r.odo_msg() {
            if r.dt_s > 0.0 {
                engine.add_odo(&m);
            }
        }
        engine.add_imu(&r.to_msg(), &mut out)?;
        if let Some(e) = out.first_err.take() {
            return Err(e);
        }
        if r.t_s >= cfg.start_time_s {
            first_t.get_or_insert(r.t_s);
            last_t = r.t_s;
        }
        if rep.imu_records % 4096 == 0 {
            pb.set_position(((r.t_s - cfg.start_time_s).max(0.0) * 10.0) as u64);
            pb.set_message(format!("{:.0} s", r.t_s - cfg.start_time_s));
        }
    }
    // GNSS after the last IMU sample are not used: count them
    let mut gnss_after = 0u64;
    for g in gnss {
        g?;
        gnss_after += 1;
    }
    rep.gnss_records += gnss_after;
    if gnss_after > 0 {
        tracing::info!(
            gnss_after,
            "GNSS records after the last IMU sample (not used)"
        );
    }
    if let Some(sm) = &mut out.smoother {
        let (w, e) = (&mut out.smoothed_nav, &mut out.first_err);
        sm.finish(&mut |s| write_smoothed(w, e, s));
        rep.smoother_summary = format!("{}: {}", sm.kind(), sm.stats());
    }
    if let Some(e) = out.first_err.take() {
        return Err(e);
    }
    out.filter_nav.flush()?;
    out.std.flush()?;
    out.imu_err.flush()?;
    if let Some(w) = &mut out.smoothed_nav {
        w.flush()?;
        rep.smoothed_rows = w.rows();
    }
    pb.finish_and_clear();
    rep.filter_rows = out.filter_nav.rows();
    rep.epochs = out.epochs;
    rep.files = files;
    rep.filter_summary = engine.summary();
    rep.data_s = first_t.map_or(0.0, |f| last_t - f);
    rep.wall_s = wall.elapsed().as_secs_f64();
    if let Some(tp) = &cfg.truth_path {
        let truth = read_trajectory(tp).with_context(|| format!("truthpath {}", tp.display()))?;
        for (label, f) in [("filter", FILTER_NAV), ("smoothed", SMOOTHED_NAV)] {
            let p = out_dir.join(f);
            if rep.files.contains(&p) {
                let est = read_trajectory(&p)?;
                rep.accuracy
                    .push((label.to_string(), accuracy_summary(&est, &truth)?));
            }
        }
    }
    Ok(rep)
}

/// `railnav process` command-line arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct ProcessArgs {
    /// KF-GINS YAML config (or railnav TOML form, `.toml`).
    pub config: PathBuf,
    /// Run the stages through a transport (`inproc` threads or `shm`
    /// processes) instead of calling the library directly.
    #[arg(long, value_parser = ["direct", "inproc", "shm"], default_value = "direct")]
    pub transport: String,
    /// Output directory (default: the config's `outputpath`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub no_progress: bool,
}

/// Entry point of `railnav process`.
pub fn run(args: &ProcessArgs) -> anyhow::Result<()> {
    let transport = match args.transport.as_str() {
        "direct" => Transport::Direct,
        "inproc" => Transport::Inproc,
        "shm" => Transport::Shm,
        other => anyhow::bail!("--transport {other}: expected direct, inproc or shm"),
    };
    let opts = ProcessOptions {
        out_dir: args.out.clone(),
        transport,
        progress: !args.no_progress,
        exe: None,
    };
    let rep = process(&args.config, &opts)?;
    println!(
        "railnav process: {} IMU records ({} after endtime), {} GNSS, {} odometer, {} covariance epochs",
        rep.imu_records, rep.imu_after_end, rep.gnss_records, rep.odo_records, rep.epochs
    );
    println!(
        "  {:.1} s of data in {:.2} s wall ({:.0}x real time)",
        rep.data_s,
        rep.wall_s,
        rep.realtime_factor()
    );
    println!("  filter: {}", rep.filter_summary);
    if !rep.smoother_summary.is_empty() {
        println!("  smoother: {}", rep.smoother_summary);
    }
    for f in &rep.files {
        println!("  wrote {}", f.display());
    }
    print_accuracy(&rep.accuracy);
    Ok(())
}

/// Name of the pipeline file `railnav process --transport inproc|shm` writes
/// into the output directory (and runs).
pub const PIPELINE_FILE: &str = "railnav_process_pipeline.toml";

fn toml_str(p: &Path) -> String {
    toml::Value::String(p.display().to_string()).to_string()
}

/// The pipeline of `railnav process` for `cfg`: the stages the direct path
/// calls as a library, connected by channels. Every channel blocks (no drop)
/// with a long timeout; mech and filter read the same config file.
pub fn pipeline_text(cfg: &Config, transport: Transport, name: &str) -> anyhow::Result<String> {
    use std::fmt::Write as _;
    let transport = match transport {
        Transport::Inproc => "inproc",
        Transport::Shm => "shm",
        Transport::Direct => anyhow::bail!("the direct path has no pipeline"),
    };
    let abs = |p: &Path| -> anyhow::Result<PathBuf> {
        Ok(if p.is_absolute() {
            p.to_path_buf()
        } else {
            std::env::current_dir()?.join(p)
        })
    };
    let fcfg = cfg.filter;
    let epoch_rate_hz = fcfg.epoch_rate_bound_hz(cfg.imu_rate_hz);
    let mut t = String::new();
    writeln!(
        t,
        "# written by `railnav process --transport {transport}`: the stages of the direct path"
    )?;
    writeln!(t, "[pipeline]\nname = \"{name}\"\ntransport = \"{transport}\"\ntick_ms = 10\nmax_restarts = 0\n")?;
    let odo = cfg.odo_path.is_some() || cfg.imu_columns >= 8;
    let smoothed = cfg.smoother != SmootherKind::None;
    let mut channels = vec![
        ("imu.raw", "imu"),
        ("gnss.raw", "gnss"),
        ("imu", "imu"),
        ("gnss", "gnss"),
        ("nav.ins", "nav"),
        ("nav.filter", "nav"),
        ("filter.epoch", "filter_epoch"),
        ("filter.correction", "correction"),
    ];
    if odo {
        channels.push(("odo.raw", "odo"));
        channels.push(("odo", "odo"));
    }
    if smoothed {
        channels.push(("nav.smoothed", "smoothed"));
    }
    for (c, ty) in &channels {
        writeln!(
            t,
            "[channels.\"{c}\"]\ntype = \"{ty}\"\nbuffer = 4096\noverflow = \"block\"\nblock_timeout_ms = 3600000\ntap = false\n"
        )?;
    }
    let config_abs = abs(&cfg.source)?;
    writeln!(t, "[stages.ingest]\nkind = \"kfgins_files\"")?;
    if odo {
        writeln!(
            t,
            "outputs = {{ imu = \"imu.raw\", gnss = \"gnss.raw\", odo = \"odo.raw\" }}"
        )?;
    } else {
        writeln!(t, "outputs = {{ imu = \"imu.raw\", gnss = \"gnss.raw\" }}")?;
    }
    writeln!(
        t,
        "imu_file = {}\ngnss_file = {}\nimudatalen = {}",
        toml_str(&abs(&cfg.imu_path)?),
        toml_str(&abs(&cfg.gnss_path)?),
        cfg.imu_columns
    )?;
    if let Some(o) = &cfg.odo_path {
        writeln!(t, "odo_file = {}", toml_str(&abs(o)?))?;
    }
    if let Some(e) = cfg.end_time_s {
        writeln!(t, "end_time_s = {e:?}")?;
    }
    writeln!(t)?;
    writeln!(t, "[stages.timesync]\nkind = \"timesync\"")?;
    if odo {
        writeln!(t, "inputs = {{ imu = \"imu.raw\", gnss = \"gnss.raw\", odo = \"odo.raw\" }}\noutputs = {{ imu = \"imu\", gnss = \"gnss\", odo = \"odo\" }}")?;
    } else {
        writeln!(t, "inputs = {{ imu = \"imu.raw\", gnss = \"gnss.raw\" }}\noutputs = {{ imu = \"imu\", gnss = \"gnss\" }}")?;
    }
    writeln!(t, "stall_timeout_s = 1000000.0\n")?;
    // the in-motion alignment reads the GNSS track in mech as well
    let mech_gnss = if matches!(fcfg.align, crate::nav::config::AlignMode::GnssTrack { .. }) {
        ", gnss = \"gnss\""
    } else {
        ""
    };
    writeln!(t, "[stages.mech]\nkind = \"mech\"\ninputs = {{ imu = \"imu\", correction = \"filter.correction\"{mech_gnss} }}\noutputs = {{ nav_ins = \"nav.ins\" }}\nconfig = {}\n", toml_str(&config_abs))?;
    writeln!(t, "[stages.filter]\nkind = \"filter\"")?;
    if odo {
        writeln!(
            t,
            "inputs = {{ nav_ins = \"nav.ins\", gnss = \"gnss\", odo = \"odo\" }}"
        )?;
    } else {
        writeln!(t, "inputs = {{ nav_ins = \"nav.ins\", gnss = \"gnss\" }}")?;
    }
    writeln!(t, "outputs = {{ nav_filter = \"nav.filter\", epoch = \"filter.epoch\", correction = \"filter.correction\" }}\nconfig = {}\n", toml_str(&config_abs))?;
    if smoothed {
        let span_s = match (cfg.end_time_s, last_time_of_file(&cfg.imu_path)?) {
            (Some(e), _) => e - cfg.start_time_s,
            (None, Some(e)) => e - cfg.start_time_s,
            (None, None) => 0.0,
        }
        .max(1.0)
            + 10.0;
        writeln!(t, "[stages.smoother]\nkind = \"smoother\"\ninputs = {{ epoch = \"filter.epoch\", nav = \"nav.filter\" }}\noutputs = {{ smoothed = \"nav.smoothed\" }}")?;
        match cfg.smoother {
            SmootherKind::Rts => writeln!(t, "smoother = \"rts\"")?,
            _ => writeln!(
                t,
                "smoother = \"fixed_lag\"\nlag_s = {:?}\nblock_s = {FIXED_LAG_BLOCK_S:?}",
                cfg.fixed_lag_s
            )?,
        }
        // the filter's config: its `nhcplay` consider term, which the smoother takes off the P⁺
        writeln!(t, "epoch_rate_hz = {epoch_rate_hz:?}\nnav_rate_hz = {:?}\nexpected_duration_s = {span_s:?}\nconfig = {}\n", cfg.imu_rate_hz, toml_str(&config_abs))?;
    }
    writeln!(t, "[stages.writer]\nkind = \"kfgins_writer\"")?;
    if smoothed {
        writeln!(t, "inputs = {{ nav = \"nav.filter\", smoothed = \"nav.smoothed\", epoch = \"filter.epoch\" }}")?;
    } else {
        writeln!(
            t,
            "inputs = {{ nav = \"nav.filter\", epoch = \"filter.epoch\" }}"
        )?;
    }
    writeln!(t, "gps_week = {}", cfg.gps_week)?;
    Ok(t)
}

/// Pipeline path: the same stages over the inproc or shm transport.
pub fn process_pipeline(cfg: &Config, opts: &ProcessOptions) -> anyhow::Result<ProcessReport> {
    use crate::pipeline::file::Pipeline;
    use crate::pipeline::supervisor::{run, RunOptions};
    let wall = std::time::Instant::now();
    let out_dir = opts
        .out_dir
        .clone()
        .unwrap_or_else(|| cfg.output_path.clone());
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("cannot create output directory {}", out_dir.display()))?;
    let out_dir = out_dir.canonicalize()?;
    // unique per run: shm service names live in the whole machine
    // unique per run, also for several runs in one process (library users, tests)
    static RUNS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let run_no = RUNS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let name = format!("process-{}-{run_no}", std::process::id());
    let text = pipeline_text(cfg, opts.transport, &name)?;
    let path = out_dir.join(PIPELINE_FILE);
    std::fs::write(&path, &text).with_context(|| format!("cannot write {}", path.display()))?;
    if opts.transport == Transport::Shm {
        crate::transport::shm::quiet_iceoryx2_log();
    }
    let p = Pipeline::parse(&path, &text, true, Some(&out_dir)).map_err(anyhow::Error::new)?;
    let mut ro = RunOptions::new(out_dir.clone())?;
    if let Some(exe) = &opts.exe {
        ro.exe = exe.clone();
    }
    let stop = std::sync::atomic::AtomicBool::new(false);
    let outcome = run(&p, &ro, &stop)?;
    let failed: Vec<String> = outcome
        .reports
        .iter()
        .filter(|r| r.ending != "finished" || r.undelivered > 0 || r.gaps > 0 || r.missed > 0)
        .map(|r| {
            format!(
                "{} ({}): {} undelivered {} gaps {} missed {}",
                r.name, r.kind, r.ending, r.undelivered, r.gaps, r.missed
            )
        })
        .collect();
    if !outcome.ok || !failed.is_empty() {
        anyhow::bail!(
            "pipeline {} failed: {}; {}",
            path.display(),
            outcome.reason.unwrap_or_default(),
            failed.join("; ")
        );
    }
    let mut rep = ProcessReport {
        out_dir: out_dir.clone(),
        ..Default::default()
    };
    rep.files = vec![
        out_dir.join(FILTER_NAV),
        out_dir.join(STD_FILE),
        out_dir.join(IMU_ERR_FILE),
    ];
    if cfg.smoother != SmootherKind::None {
        rep.files.push(out_dir.join(SMOOTHED_NAV));
    }
    for r in &outcome.reports {
        match r.kind.as_str() {
            "filter" => {
                rep.filter_summary = format!("{}: in {} out {}", r.name, r.msgs_in, r.msgs_out)
            }
            "smoother" => {
                rep.smoother_summary = format!("{}: in {} out {}", r.name, r.msgs_in, r.msgs_out)
            }
            _ => {}
        }
    }
    let count = |f: &str| -> anyhow::Result<u64> {
        let text = std::fs::read_to_string(out_dir.join(f))?;
        Ok(text.lines().count() as u64)
    };
    rep.filter_rows = count(FILTER_NAV)?;
    // one nav.filter row per IMU record processed
    rep.imu_records = rep.filter_rows;
    rep.epochs = count(STD_FILE)?;
    if cfg.smoother != SmootherKind::None {
        rep.smoothed_rows = count(SMOOTHED_NAV)?;
    }
    rep.wall_s = wall.elapsed().as_secs_f64();
    if let Some(tp) = &cfg.truth_path {
        let truth = read_trajectory(tp).with_context(|| format!("truthpath {}", tp.display()))?;
        for (label, f) in [("filter", FILTER_NAV), ("smoothed", SMOOTHED_NAV)] {
            let p = out_dir.join(f);
            if rep.files.contains(&p) {
                let est = read_trajectory(&p)?;
                if rep.data_s == 0.0 && est.len() > 1 {
                    rep.data_s = est.t_s[est.len() - 1] - est.t_s[0];
                }
                rep.accuracy
                    .push((label.to_string(), accuracy_summary(&est, &truth)?));
            }
        }
    }
    Ok(rep)
/// The accuracy table of `railnav process` (mm).
fn print_accuracy(accuracy: &[(String, AccuracySummary)]) {
    if accuracy.is_empty() {
        return;
    }
    let mm = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{:.3}", v * 1e3));
    println!("  accuracy vs truthpath (pooled over passes; mm):");
    println!(
        "    {:<9} {:<9} {:>9} {:>12} {:>11}",
        "output", "axis", "rms", "sigma1(5m)", "adev(5m)"
    );
    for (label, a) in accuracy {
        for (i, axis) in ["lateral", "vertical"].iter().enumerate() {
            let k = i + 1;
            println!(
                "    {:<9} {:<9} {:>9} {:>12} {:>11}",
                label,
                axis,
                mm(a.rms_m[k]),
                mm(a.sigma1_5m_m[k]),
                mm(a.adev_5m_m[k])
            );
        }
    }
}
