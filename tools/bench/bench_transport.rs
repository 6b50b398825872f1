//! `bench-transport`: latency and throughput of the railnav stage runtime over
//! iceoryx2 (`shm`), measured through the real supervisor, stage processes and
//! stage loop (WaitSet on events + 10 ms tick, always draining).
//!
//! Scenarios (each repeated `--reps` times; the table prints the medians):
//! - `hop@200Hz`   source -> sink, paced at 200 Hz: one process hop;
//! - `hop@max`     the same, as fast as the channel accepts (`--max-count` msgs);
//! - `chain@200Hz` ingest -> timesync (window 0) -> mech -> filter -> sink:
//!                 the ingest -> filter-output latency over 4 process hops
//!                 (mech and filter are passthroughs until the real stages land);
//! - `chain@max`   the chain at full rate (throughput).
//!
//! The source stamps `header.t_s` with CLOCK_MONOTONIC right before publishing;
//! every stage keeps `t_s`; the sink records `now - t_s` per message.
//!
//! Every scenario runs once per `--spin-us` value (`[pipeline] spin_us`: 0 =
//! off, the plain wait; else the bounded spin before predicted arrivals,
//! `transport::spin`). Next to the latency it prints the CPU of the stage
//! processes (user + system time over the process's wall time, getrusage):
//! the mean and the max over the receiving stages (all but the source), and
//! `/proc/loadavg` (1 min) when the row was printed. `--fifo PRIO` asks for
//! SCHED_FIFO at PRIO in every stage process (sched_setscheduler) and prints
//! whether it was granted.
//!
//! Usage: `cargo run --release --bin bench-transport -- [--seconds 10] [--reps 3] [--max-count 200000] [--spin-us 0,500] [--spin-lead-us 100] [--fifo 10]`

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use clap::{Parser, Subcommand};
use railnav::msg::*;
use railnav::pipeline::supervisor::{run, RunOptions};
use railnav::pipeline::Pipeline;
use railnav::stages::api::{Output, Stage, StageContext};

#[derive(Parser)]
#[command(
    name = "bench-transport",
    about = "railnav transport latency/throughput benchmark"
)]
struct Cli {
    /// Seconds per paced (200 Hz) run.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Repetitions per scenario (medians are printed).
    #[arg(long, default_value_t = 3)]
    reps: usize,
    /// Messages per max-rate run.
    #[arg(long, default_value_t = 200_000)]
    max_count: u64,
    /// Only these scenarios (comma separated: hop200,hopmax,chain200,chainmax).
    #[arg(long)]
    only: Option<String>,
    /// `[pipeline] spin_us` values to compare (comma separated; 0 = off).
    #[arg(long, default_value = "0,500")]
    spin_us: String,
    /// `[pipeline] spin_lead_us` when the spin is on.
    #[arg(long, default_value_t = railnav::pipeline::file::DEFAULT_SPIN_LEAD_US)]
    spin_lead_us: u64,
    /// Run every stage process under SCHED_FIFO with this priority (1..=99).
    #[arg(long)]
    fifo: Option<i32>,
    /// Spin tunings to compare (comma separated): `default` (alias
    /// `early_edge`: `SpinTuning::DEFAULT`), `mean_lock`
    /// (`SpinTuning::MEAN_LOCK`: the phase locked on the mean of the
    /// arrivals), `last_arrival` (`SpinTuning::LAST_ARRIVAL`: one slow yield
    /// gives the window up and pauses the spin, predictions anchored at the
    /// last detected arrival), or a custom
    /// SLOW_YIELD_US:SLOW_PER_WINDOW:WINDOWS_TO_PAUSE:PHASE_GAIN[:hold|nohold].
    /// Each may carry +/- modifiers (`envelope`, `margin`, `guest`,
    /// `yield20`: `default-envelope`) and `@LEAD_US` (its own
    /// `spin_lead_us`: `mean_lock@250,default@100`).
    #[arg(long, default_value = "default")]
    tuning: String,
    /// How the paced source waits for each sample's due time: `abs`
    /// (clock_nanosleep to the absolute deadline, timer slack 1 µs) or
    /// `sleep` (std::thread::sleep for the remaining time, default timer
    /// slack). The stamp is taken after the wait
    /// either way; this only changes how regular the arrivals are.
    #[arg(long, default_value = "abs")]
    sender: String,
    #[command(subcommand)]
    child: Option<Child>,
}

#[derive(Subcommand)]
enum Child {
    /// (internal) run one stage, as spawned by the supervisor.
    Stage {
        name: String,
        #[arg(long)]
        pipeline: PathBuf,
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long, default_value_t = 0)]
        restarts: u32,
    },
}

fn mono_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: plain clock_gettime into a local.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

struct BenchSource {
    count: u64,
    rate_hz: f64,
    next: u64,
    start: f64,
    /// clock_nanosleep to absolute deadlines (`--sender abs`).
    abs: bool,
    /// Stamp minus due time per paced sample, ns (the sender's own jitter).
    late_ns: Vec<u64>,
    path: PathBuf,
    written: bool,
}

/// Sleep until CLOCK_MONOTONIC reaches `due_s` (absolute deadline).
fn sleep_until_mono(due_s: f64) {
    let ts = libc::timespec {
        tv_sec: due_s.floor() as libc::time_t,
        tv_nsec: ((due_s - due_s.floor()) * 1e9) as libc::c_long,
    };
    // SAFETY: plain syscall with a valid timespec; EINTR just returns early
    // (the caller re-checks the time).
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            core::ptr::null_mut(),
        )
    };
}

/// Percentiles (µs) of a vector of ns values, as JSON.
fn pct_json(v: &mut [u64]) -> serde_json::Value {
    v.sort_unstable();
    let q = |p: f64| -> f64 {
        if v.is_empty() {
            return f64::NAN;
        }
        v[((v.len() - 1) as f64 * p).round() as usize] as f64 / 1e3
    };
    serde_json::json!({
        "n": v.len(),
        "p50_us": q(0.5), "p99_us": q(0.99), "p999_us": q(0.999), "max_us": q(1.0),
        "over_100us": v.iter().filter(|&&x| x > 100_000).count(),
    })
}

impl Stage for BenchSource {
    // a source: the trait's default on_message / on_end_of_stream
    fn on_tick(&mut self, _now: f64, out: &mut dyn Output) -> anyhow::Result<()> {
        let mut s = ImuSample {
            dt_s: 0.005,
            dtheta_rad: [1e-5, 0.0, 0.0],
            dvel_mps: [0.0, 0.0, -0.049],
            ..Default::default()
        };
        if self.rate_hz <= 0.0 {
            let end = (self.next + 1024).min(self.count);
            while self.next < end {
                s.header.t_s = mono_s();
                out.publish(0, MsgRef::Imu(&s));
                self.next += 1;
            }
            return Ok(());
        }
        if self.start == 0.0 {
            self.start = mono_s() + 0.2;
            if self.abs {
                // SAFETY: prctl(PR_SET_TIMERSLACK) only changes this thread's timer slack.
                unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
            }
        }
        let t_enter = mono_s();
        while self.next < self.count {
            let due = self.start + self.next as f64 / self.rate_hz;
            let now = mono_s();
            if due - now > 0.05 || now - t_enter > 0.5 {
                return Ok(()); // let the loop publish health
            }
            if due > now {
                if self.abs {
                    while mono_s() < due {
                        sleep_until_mono(due);
                    }
                } else {
                    std::thread::sleep(std::time::Duration::from_secs_f64(due - now));
                }
            }
            s.header.t_s = mono_s();
            if self.late_ns.len() < self.late_ns.capacity() {
                self.late_ns
                    .push(((s.header.t_s - due) * 1e9).max(0.0) as u64);
            }
            out.publish(0, MsgRef::Imu(&s));
            self.next += 1;
        }
        if !self.written {
            self.written = true;
            let v = pct_json(&mut self.late_ns);
            std::fs::write(&self.path, v.to_string())?;
        }
        Ok(())
    }
    fn finished(&self) -> bool {
        self.next >= self.count
    }
}

struct BenchSink {
    lat_ns: Vec<u64>,
    first_stamp: f64,
    last_recv: f64,
    ended: bool,
    path: PathBuf,
}

impl Stage for BenchSink {
    fn on_message(&mut self, _: usize, msg: MsgRef<'_>, _: &mut dyn Output) -> anyhow::Result<()> {
        let now = mono_s();
        let t = msg.header().t_s;
        if self.lat_ns.is_empty() {
            self.first_stamp = t;
        }
        if self.lat_ns.len() < self.lat_ns.capacity() {
            // the wake path of this loop turn in the top byte (no allocation)
            let path = railnav::transport::driver::wake_path() as u64;
            let ns = (((now - t) * 1e9).max(0.0) as u64).min(PATH_SHIFT_MASK);
            self.lat_ns.push(ns | path << PATH_SHIFT);
        }
        self.last_recv = now;
        Ok(())
    }
    fn on_end_of_stream(&mut self, _: usize, _: &mut dyn Output) -> anyhow::Result<()> {
        self.ended = true;
        let mut by_path = serde_json::Map::new();
        for p in railnav::transport::driver::WakePath::ALL {
            let mut w: Vec<u64> = self
                .lat_ns
                .iter()
                .filter(|&&x| x >> PATH_SHIFT == p as u64)
                .map(|&x| x & PATH_SHIFT_MASK)
                .collect();
            if !w.is_empty() {
                by_path.insert(p.name().to_string(), pct_json(&mut w));
            }
        }
        let mut v: Vec<u64> = self.lat_ns.iter().map(|&x| x & PATH_SHIFT_MASK).collect();
        v.sort_unstable();
        let q = |p: f64| -> f64 {
            if v.is_empty() {
                return f64::NAN;
            }
            v[((v.len() - 1) as f64 * p).round() as usize] as f64 / 1e3
        };
        let n = v.len() as f64;
        let res = serde_json::json!({
            "n": v.len(),
            "p50_us": q(0.5), "p99_us": q(0.99), "p999_us": q(0.999), "max_us": q(1.0),
            "throughput_msgs_per_s": n / (self.last_recv - self.first_stamp),
            "over_100us": v.iter().filter(|&&x| x > 100_000).count(),
            "by_path": by_path,
        });
        std::fs::write(&self.path, res.to_string())?;
        Ok(())
    }
    fn finished(&self) -> bool {
        self.ended
    }
}

/// The sink packs the wake path into the top byte of each latency.
const PATH_SHIFT: u32 = 56;
const PATH_SHIFT_MASK: u64 = (1 << PATH_SHIFT) - 1;

fn build(st: &railnav::pipeline::StageInst, ctx: &StageContext) -> anyhow::Result<Box<dyn Stage>> {
    match st.name.as_str() {
        "src" => Ok(Box::new(BenchSource {
            count: st
                .settings
                .get("count")
                .and_then(|v| v.as_integer())
                .unwrap_or(1000) as u64,
            rate_hz: st
                .settings
                .get("rate_hz")
                .and_then(|v| v.as_float())
                .unwrap_or(0.0),
            next: 0,
            start: 0.0,
            abs: std::env::var(SENDER_ENV)
                .map(|v| v != "sleep")
                .unwrap_or(true),
            late_ns: Vec::with_capacity(8_000_000),
            path: ctx.out_dir.join("sender.json"),
            written: false,
        })),
        "sink" => Ok(Box::new(BenchSink {
            lat_ns: Vec::with_capacity(8_000_000),
            first_stamp: 0.0,
            last_recv: 0.0,
            ended: false,
            path: ctx.out_dir.join("bench.json"),
        })),
        _ => railnav::stages::build(&st.kind, &st.settings, ctx),
    }
}

/// Environment variable carrying `--fifo` to the stage processes.
const FIFO_ENV: &str = "RAILNAV_BENCH_FIFO";
/// Environment variables carrying `--tuning` (one value per run) and
/// `--sender` to the stage processes.
const TUNING_ENV: &str = "RAILNAV_BENCH_TUNING";
const SENDER_ENV: &str = "RAILNAV_BENCH_SENDER";

/// A tuning name with optional `+FLAG` / `-FLAG` modifiers (FLAG one of
/// `envelope`, `margin`, `guest`, `yield20`), e.g. `default-envelope` or
/// `mean_lock+margin`.
fn tuning_named(name: &str) -> anyhow::Result<railnav::transport::spin::SpinTuning> {
    let cut = name.find(['+', '-']).unwrap_or(name.len());
    let mut t = tuning_base(&name[..cut])?;
    let mut rest = &name[cut..];
    while !rest.is_empty() {
        let on = rest.starts_with('+');
        let body = &rest[1..];
        let end = body.find(['+', '-']).unwrap_or(body.len());
        match &body[..end] {
            "envelope" => t.envelope = on,
            "margin" => t.wake_margin = on,
            "guest" => t.guest_only = on,
            "yield20" => {
                t.yield_every = if on {
                    std::time::Duration::from_micros(20)
                } else {
                    std::time::Duration::ZERO
                }
            }
            f => anyhow::bail!(
                "--tuning `{name}`: unknown modifier `{f}` (expected envelope, margin, guest or yield20)"
            ),
        }
        rest = &body[end..];
    }
    Ok(t)
}

fn tuning_base(name: &str) -> anyhow::Result<railnav::transport::spin::SpinTuning> {
    use railnav::transport::spin::SpinTuning;
    match name {
        "default" | "early_edge" => Ok(SpinTuning::DEFAULT),
        "mean_lock" => Ok(SpinTuning::MEAN_LOCK),
        "last_arrival" => Ok(SpinTuning::LAST_ARRIVAL),
        x => {
            // custom: slow_yield_us:slow_per_window:windows_to_pause:phase_gain
            let f: Vec<&str> = x.split(':').collect();
            let bad = || {
                anyhow::anyhow!(
                    "--tuning: expected `default` (`early_edge`), `mean_lock`, `last_arrival` or SLOW_YIELD_US:SLOW_PER_WINDOW:WINDOWS_TO_PAUSE:PHASE_GAIN[:hold|nohold] (e.g. 50:2:2:1.0:nohold; the mean lock's rules otherwise), each optionally with +/-envelope, margin, guest, yield20, got `{x}`"
                )
            };
            if f.len() != 4 && f.len() != 5 {
                return Err(bad());
            }
            let t = SpinTuning {
                slow_yield: std::time::Duration::from_micros(f[0].parse().map_err(|_| bad())?),
                slow_per_window: f[1].parse().map_err(|_| bad())?,
                windows_to_pause: f[2].parse().map_err(|_| bad())?,
                phase_gain: f[3].parse().map_err(|_| bad())?,
                hold_grid: match f.get(4) {
                    None | Some(&"hold") => true,
                    Some(&"nohold") => false,
                    Some(_) => return Err(bad()),
                },
                ..SpinTuning::MEAN_LOCK
            };
            anyhow::ensure!(
                t.slow_per_window >= 1
                    && t.windows_to_pause >= 1
                    && t.phase_gain > 0.0
                    && t.phase_gain <= 1.0,
                "--tuning `{x}`: counts must be >= 1 and the gain in (0, 1]"
            );
            Ok(t)
        }
    }
}

/// The tuning of a `--tuning` entry (before its `@LEAD_US`).
fn tuning_part(t: &str) -> &str {
    t.split('@').next().unwrap_or(t)
}

/// The `spin_lead_us` of a `--tuning` entry: its `@LEAD_US`, else `default`.
fn tuning_lead(t: &str, default: u64) -> anyhow::Result<u64> {
    match t.split_once('@') {
        None => Ok(default),
        Some((_, l)) => l
            .parse()
            .map_err(|_| anyhow::anyhow!("--tuning `{t}`: expected @LEAD_US (integer µs)")),
    }
}

/// In a stage process: SCHED_FIFO if asked for; "off", "granted" or the error.
fn apply_fifo() -> String {
    let Some(prio) = std::env::var(FIFO_ENV)
        .ok()
        .and_then(|v| v.parse::<i32>().ok())
    else {
        return "off".into();
    };
    let param = libc::sched_param {
        sched_priority: prio,
    };
    // SAFETY: plain syscall on this process with a valid parameter struct.
    let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if r == 0 {
        "granted".into()
    } else {
        format!("refused: {}", std::io::Error::last_os_error())
    }
}

/// User + system CPU time of this process, s.
fn cpu_s() -> f64 {
    // SAFETY: getrusage into a zeroed local.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(str::to_string))
        .unwrap_or_else(|| "?".into())
}

/// CPU of the stage processes of one run (from their `cpu-<stage>.json`):
/// (mean % over receivers, max % over receivers, source %, fifo status).
fn stage_cpu(out: &Path) -> anyhow::Result<(f64, f64, f64, String, serde_json::Value)> {
    let mut recv = Vec::new();
    let mut spin = serde_json::Map::new();
    let mut src = f64::NAN;
    let mut fifo = String::new();
    for e in std::fs::read_dir(out)? {
        let e = e?;
        let n = e.file_name().to_string_lossy().to_string();
        if !(n.starts_with("cpu-") && n.ends_with(".json")) {
            continue;
        }
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(e.path())?)?;
        let pct = 100.0 * v["cpu_s"].as_f64().unwrap_or(f64::NAN)
            / v["wall_s"].as_f64().unwrap_or(f64::NAN);
        if v["stage"] == "src" {
            src = pct;
        } else {
            recv.push(pct);
            spin.insert(
                v["stage"].as_str().unwrap_or("?").to_string(),
                v["spin"].clone(),
            );
        }
        fifo = v["fifo"].as_str().unwrap_or("?").to_string();
    }
    anyhow::ensure!(!recv.is_empty(), "no cpu-*.json in {}", out.display());
    let mean = recv.iter().sum::<f64>() / recv.len() as f64;
    let max = recv.iter().cloned().fold(f64::NAN, f64::max);
    Ok((mean, max, src, fifo, serde_json::Value::Object(spin)))
}

fn pipeline_text(
    name: &str,
    chain: bool,
    count: u64,
    rate_hz: f64,
    spin_us: u64,
    spin_lead_us: u64,
) -> String {
    let lead = if spin_us > 0 {
        format!("spin_lead_us = {spin_lead_us}\n")
    } else {
        String::new()
    };
    let mut s = format!(
        r#"[pipeline]
name = "{name}"
tick_ms = 10
spin_us = {spin_us}
{lead}

[stages.src]
kind = "pattern_source"
outputs = {{ imu = "imu.raw" }}
count = {count}
rate_hz = {rate_hz:.1}
"#
    );
    if chain {
        s += r#"
[stages.timesync]
kind = "timesync"
inputs = { imu = "imu.raw" }
outputs = { imu = "imu" }
window_s = 0.0

[stages.mech]
kind = "passthrough"
inputs = { imu = "imu" }
outputs = { nav = "nav.ins" }

[stages.filter]
kind = "passthrough"
inputs = { nav = "nav.ins" }
outputs = { nav = "nav.filter" }

[channels."nav.ins"]
type = "nav"
tap = false
[channels."nav.filter"]
type = "nav"
tap = false
[channels.imu]
tap = false
[channels."imu.raw"]
tap = false

[stages.sink]
kind = "stats_sink"
inputs = { nav = "nav.filter" }
"#;
    } else {
        s += r#"
[channels."imu.raw"]
tap = false

[stages.sink]
kind = "stats_sink"
inputs = { imu = "imu.raw" }
"#;
    }
    s
}

fn run_once(
    dir: &Path,
    tag: &str,
    chain: bool,
    count: u64,
    rate_hz: f64,
    spin_us: u64,
    spin_lead_us: u64,
) -> anyhow::Result<serde_json::Value> {
    let name = format!("bench{}-{tag}", std::process::id());
    let file = dir.join(format!("{tag}.toml"));
    std::fs::write(
        &file,
        pipeline_text(&name, chain, count, rate_hz, spin_us, spin_lead_us),
    )?;
    let out = dir.join(format!("out-{tag}"));
    std::fs::create_dir_all(&out)?;
    let p = Pipeline::load(&file, true).map_err(anyhow::Error::new)?;
    let mut opts = RunOptions::new(out.clone())?;
    opts.exe = std::env::current_exe()?;
    let stop = AtomicBool::new(false);
    let o = run(&p, &opts, &stop)?;
    anyhow::ensure!(o.ok, "run failed: {:?}", o.reason);
    for r in &o.reports {
        anyhow::ensure!(
            r.gaps == 0 && r.undelivered == 0,
            "loss in {}: {r:?}",
            r.name
        );
    }
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("bench.json"))?)?;
    let (mean, max, src, fifo, spin) = stage_cpu(&out)?;
    v["stages"] = spin;
    if let Ok(t) = std::fs::read_to_string(out.join("sender.json")) {
        v["sender_late"] = serde_json::from_str(&t)?;
    }
    v["load"] = loadavg().into();
    v["cpu_mean_pct"] = mean.into();
    v["cpu_max_pct"] = max.into();
    v["cpu_src_pct"] = src.into();
    v["fifo"] = fifo.into();
    anyhow::ensure!(
        v["n"].as_u64() == Some(count),
        "sink got {} of {count}",
        v["n"]
    );
    Ok(v)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() -> anyhow::Result<()> {
    let t_start = std::time::Instant::now();
    let cli = Cli::parse();
    railnav::telemetry::init(false);
    if let Some(Child::Stage {
        name,
        pipeline,
        out,
        restarts,
    }) = cli.child
    {
        railnav::transport::shm::quiet_iceoryx2_log();
        if let Ok(t) = std::env::var(TUNING_ENV) {
            railnav::transport::spin::set_tuning(tuning_named(&t)?);
        }
        let fifo = apply_fifo();
        let p = Pipeline::load(&pipeline, false).map_err(anyhow::Error::new)?;
        let out = out.unwrap_or_else(|| PathBuf::from("."));
        railnav::transport::shm::install_stop_signals()?;
        railnav::transport::shm::run_stage_with(&p, &name, &out, restarts, &mut build)?;
        let spin = railnav::transport::driver::final_spin_stats().map(|st| {
            serde_json::json!({
                "windows": st.windows, "caught": st.caught, "missed": st.missed,
                "contended": st.contended, "slow_yields": st.slow_yields,
                "host_stalls": st.host_stalls, "wake_margin_max_us": st.wake_margin_max_s * 1e6,
                "pauses": st.pauses, "spin_s": st.spin_s,
                "residual_hist_50us": st.hist.to_vec(),
                "paths": st.path_counts().into_iter()
                    .map(|(k, v)| (k.to_string(), serde_json::Value::from(v)))
                    .collect::<serde_json::Map<_, _>>(),
            })
        });
        let cpu = serde_json::json!({
            "stage": name,
            "cpu_s": cpu_s(),
            "wall_s": t_start.elapsed().as_secs_f64(),
            "fifo": fifo,
            "spin": spin,
        });
        std::fs::write(out.join(format!("cpu-{name}.json")), cpu.to_string())?;
        return Ok(());
    }
    railnav::transport::shm::quiet_iceoryx2_log();
    if let Some(prio) = cli.fifo {
        // inherited by the stage processes the supervisor spawns
        std::env::set_var(FIFO_ENV, prio.to_string());
    }
    let spins: Vec<u64> = cli
        .spin_us
        .split(',')
        .map(|x| x.trim().parse::<u64>())
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow::anyhow!("--spin-us: expected comma-separated integers: {e}"))?;
    let dir = tempfile_dir()?;
    let paced = (cli.seconds * 200.0) as u64;
    let all: [(&str, &str, bool, u64, f64, f64); 4] = [
        ("hop200", "hop@200Hz", false, paced, 200.0, 1.0),
        ("hopmax", "hop@max", false, cli.max_count, 0.0, 1.0),
        (
            "chain200",
            "chain@200Hz (ingest->filter, 4 hops)",
            true,
            paced,
            200.0,
            4.0,
        ),
        (
            "chainmax",
            "chain@max (4 hops)",
            true,
            cli.max_count,
            0.0,
            4.0,
        ),
    ];
    let tunings: Vec<&str> = cli.tuning.split(',').map(str::trim).collect();
    for t in &tunings {
        tuning_named(tuning_part(t))?;
        tuning_lead(t, cli.spin_lead_us)?;
    }
    anyhow::ensure!(
        cli.sender == "abs" || cli.sender == "sleep",
        "--sender: expected `abs` or `sleep`, got `{}`",
        cli.sender
    );
    std::env::set_var(SENDER_ENV, &cli.sender);
    println!(
        "bench-transport: {} rep(s) per scenario (tunings interleaved rep by rep), medians over reps; latency one way, µs; spin_lead_us {}; fifo {:?}; sender {}",
        cli.reps, cli.spin_lead_us, cli.fifo, cli.sender
    );
    println!(
        "per rep: the sink's samples by the wake path of the loop turn that received them (n p50/p99/max µs, and how many took > 100 µs):\n\
         \x20 event = spin off, plain wait; backlog = no wait (data already there); spin_hit = caught by the busy poll in its window;\n\
         \x20 early = came in the sleep before its window; after_miss = came after a window ended without it; paused = spin paused\n\
         \x20 (contention pause); contended = its window given up on slow sched_yields; no_prediction = no input predictable yet.\n\
         \x20 stages: per receiving stage, spin windows entered/caught/missed, windows given up (contended), slow yields, pauses;\n\
         \x20 sender late = the source's stamp minus its due time (its own pacing jitter; not part of the latency)."
    );
    println!(
        "{:<38} {:>5} {:>8} {:>8} {:>8} {:>8} {:>8} {:>10} {:>8} {:>9} {:>8} {:>6} {:>5}",
        "scenario",
        "spin",
        "tuning",
        "p50",
        "p99",
        "p99.9",
        "max",
        "msgs/s",
        "p99/hop",
        "cpu%mean",
        "cpu%max",
        "src%",
        "load"
    );
    for (key, label, chain, count, rate, hops) in all {
        if let Some(o) = &cli.only {
            if !o.split(',').any(|x| x == key) {
                continue;
            }
        }
        for &spin in &spins {
            // the tuning only matters with the spin on
            let ts: &[&str] = if spin == 0 { &tunings[..1] } else { &tunings };
            let mut res: Vec<Vec<serde_json::Value>> = vec![Vec::new(); ts.len()];
            for r in 0..cli.reps {
                for (ti, t) in ts.iter().enumerate() {
                    std::env::set_var(TUNING_ENV, tuning_part(t));
                    res[ti].push(run_once(
                        &dir,
                        &format!("{key}-s{spin}-t{ti}-{r}"),
                        chain,
                        count,
                        rate,
                        spin,
                        tuning_lead(t, cli.spin_lead_us)?,
                    )?);
                }
            }
            for (ti, t) in ts.iter().enumerate() {
                let res = &res[ti];
                let m = |k: &str| {
                    median(
                        res.iter()
                            .map(|v| v[k].as_f64().unwrap_or(f64::NAN))
                            .collect(),
                    )
                };
                println!(
                    "{:<38} {:>5} {:>8} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>10.0} {:>8.1} {:>9.2} {:>8.2} {:>6.2} {:>5}",
                    label,
                    spin,
                    if spin == 0 { "-" } else { t },
                    m("p50_us"),
                    m("p99_us"),
                    m("p999_us"),
                    m("max_us"),
                    m("throughput_msgs_per_s"),
                    m("p99_us") / hops,
                    m("cpu_mean_pct"),
                    m("cpu_max_pct"),
                    m("cpu_src_pct"),
                    loadavg(),
                );
                if cli.fifo.is_some() {
                    println!("    SCHED_FIFO in the stage processes: {}", res[0]["fifo"]);
                }
                if rate > 0.0 {
                    for (r, v) in res.iter().enumerate() {
                        print_rep_detail(r, v);
                    }
                }
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

/// The per-rep lines under a paced row: the sink's samples by wake path,
/// every receiving stage's spin counters, the sender's own jitter.
fn print_rep_detail(r: usize, v: &serde_json::Value) {
    let f = |x: &serde_json::Value| x.as_f64().unwrap_or(f64::NAN);
    let mut line = format!(
        "    rep {r} (load {}): p99 {:.1} p99.9 {:.1}, > 100 µs: {} of {}; sink by path:",
        v["load"].as_str().unwrap_or("?"),
        f(&v["p99_us"]),
        f(&v["p999_us"]),
        v["over_100us"],
        v["n"]
    );
    if let Some(m) = v["by_path"].as_object() {
        for (k, p) in m {
            line += &format!(
                " {k} {} {:.0}/{:.0}/{:.0} >100:{};",
                p["n"],
                f(&p["p50_us"]),
                f(&p["p99_us"]),
                f(&p["max_us"]),
                p["over_100us"]
            );
        }
    }
    println!("{line}");
    let mut line = "      stages:".to_string();
    if let Some(m) = v["stages"].as_object() {
        for (k, st) in m {
            if st.is_null() {
                continue;
            }
            line += &format!(
                " {k} win {} caught {} missed {} contended {} slow_yields {} host_stalls {} pauses {} margin_max {:.0} µs spin {:.3} s paths {};",
                st["windows"],
                st["caught"],
                st["missed"],
                st["contended"],
                st["slow_yields"],
                st["host_stalls"],
                st["pauses"],
                st["wake_margin_max_us"].as_f64().unwrap_or(0.0),
                st["spin_s"].as_f64().unwrap_or(f64::NAN),
                st["paths"]
            );
        }
    }
    let sl = &v["sender_late"];
    line += &format!(
        " sender late p50/p99/max {:.0}/{:.0}/{:.0} µs",
        f(&sl["p50_us"]),
        f(&sl["p99_us"]),
        f(&sl["max_us"])
    );
    println!("{line}");
    if let Some(m) = v["stages"].as_object() {
        for (k, st) in m {
            if let Some(h) = st["residual_hist_50us"].as_array() {
                if h.iter().any(|x| x.as_u64().unwrap_or(0) > 0) {
                    let h: Vec<String> = h.iter().map(|x| x.to_string()).collect();
                    println!(
                        "      {k} arrival - predicted, 50 µs bins from -500 (first/last: beyond): [{}]",
                        h.join(" ")
                    );
                }
            }
        }
    }
}

fn tempfile_dir() -> anyhow::Result<PathBuf> {
    let d = std::env::temp_dir().join(format!("railnav-bench-{}", std::process::id()));
    std::fs::create_dir_all(&d)?;
    Ok(d)
}
