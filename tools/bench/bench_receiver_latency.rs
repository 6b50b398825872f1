//! Latency of the live receiver path, at 200 Hz in real time.
//!
//! Each rep runs `pipelines/live-ubx.toml` (under a unique pipeline name,
//! its receiver listening on a free port, ending when the sender
//! disconnects) as `railnav run` child processes (one per stage, shm
//! transport), connects to it as the UBX receiver itself (`railnav emit`'s
//! sender, [`railnav::io::emit::run_observed`]: ESF-RAW on a sensor clock
//! 0.3 s off and 50 ppm fast, NAV-PVT, TIM-TP), and sends the first
//! `--seconds` of `data/sample` at real-time pace. An outside consumer
//! subscribes to the `nav.filter` consumer tap (never blocking the
//! pipeline) on its own thread, polling every 0.2 ms.
//!
//! **The interval measured:** from the return of the `write` that put an
//! ESF-RAW frame's last byte on the TCP socket, to the receipt by the tap
//! subscriber of the `nav.filter` message of that IMU sample (matched by
//! the sample's GPS time, on the 200 Hz grid). Both clocks are this
//! process's monotonic clock. It spans the receiver source's read and
//! decode, the time sync (clock model and its `gnss_latency_s` wait for the
//! fix of the epoch), mechanization, the filter, three shm hops and the
//! tap, each stage woken on its `tick_ms`.
//!
//! Prints per rep p50/p99/max latency, p99/max without the first 2 s of
//! data (the clock model's start-up, [`STARTUP_S`]) and counts (matched; IMU frames sent
//! with no nav.filter message; nav.filter messages with no frame), then the
//! median over reps of each and the worst.
//!
//! `--set STAGE.KEY=VALUE` (repeatable) sets a stage's setting, e.g.
//! `--set timesync.window_s=0.02`.
//!
//!   cargo build --release --bin railnav --example bench_receiver_latency
//!   target/release/examples/bench_receiver_latency --seconds 60 --reps 3

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context as _, Result};

use railnav::io::emit::{self, EmitOptions};
use railnav::io::link::Endpoint;
use railnav::io::pace::Rate;
use railnav::io::receiver::Format;
use railnav::msg::{flags, Message, NavState};
use railnav::pipeline::file::Pipeline;
use railnav::transport::shm::{create_node, open_channel, ChannelDesc};

fn arg(name: &str, default: f64) -> f64 {
    let a: Vec<String> = std::env::args().collect();
    a.iter()
        .position(|x| x == name)
        .and_then(|i| a.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The railnav binary next to this example (`target/<profile>/railnav`).
fn railnav_bin() -> Result<PathBuf> {
    let exe = std::env::current_exe()?;
    let p = exe
        .parent()
        .and_then(|d| d.parent())
        .map(|d| d.join("railnav"))
        .context("no target dir")?;
    if !p.exists() {
        bail!(
            "{} missing: cargo build --release --bin railnav",
            p.display()
        );
    }
    Ok(p)
}

/// The sample config with absolute paths, ending `seconds` after its start.
fn config(dir: &Path, seconds: f64) -> Result<PathBuf> {
    let s = root().join("data/sample");
    let text = std::fs::read_to_string(s.join("config.yaml"))?;
    let mut out = String::new();
    let mut start = None;
    for l in text.lines() {
        let mut l = l.to_string();
        for f in ["imu.txt", "gnss.txt", "truth.nav", "odo.txt"] {
            l = l.replace(&format!("\"{f}\""), &format!("\"{}\"", s.join(f).display()));
        }
        if let Some(v) = l.strip_prefix("starttime:") {
            start = Some(v.trim().parse::<f64>()?);
        }
        if l.starts_with("endtime:") {
            let t0 = start.context("starttime before endtime")?;
            l = format!("endtime: {:.3}", t0 + seconds);
        }
        out += &l;
        out.push('\n');
    }
    let p = dir.join("config.yaml");
    std::fs::write(&p, out)?;
    Ok(p)
}

/// `--set STAGE.KEY=VALUE` (repeatable): settings of the pipeline's stages.
fn sets() -> Result<Vec<(String, String)>> {
    let a: Vec<String> = std::env::args().collect();
    let mut v = Vec::new();
    for (i, x) in a.iter().enumerate() {
        if x == "--set" {
            let s = a.get(i + 1).context("--set STAGE.KEY=VALUE")?;
            let (k, val) = s
                .split_once('=')
                .with_context(|| format!("--set {s}: expected STAGE.KEY=VALUE"))?;
            let (stage, key) = k
                .split_once('.')
                .with_context(|| format!("--set {s}: expected STAGE.KEY=VALUE"))?;
            v.push((format!("[stages.{stage}]\n"), format!("{key} = {val}\n")));
        }
    }
    Ok(v)
}

/// pipelines/live-ubx.toml under `name`, on a free port, ending on
/// disconnect, with the `--set` settings.
fn pipeline(dir: &Path, name: &str, cfg: &Path) -> Result<PathBuf> {
    let mut t = std::fs::read_to_string(root().join("pipelines/live-ubx.toml"))?;
    let subs = [
        ("name = \"live-ubx\"", format!("name = \"{name}\"")),
        (
            "connect = \"tcp://127.0.0.1:${RAILNAV_LIVE_PORT:-5010}\"",
            "connect = \"tcp://127.0.0.1:0\"\nend_on_disconnect = true".to_string(),
        ),
        (
            "config = \"../data/sample/config.yaml\"",
            format!("config = \"{}\"", cfg.display()),
        ),
    ];
    for (from, to) in subs {
        if !t.contains(from) {
            bail!("pipelines/live-ubx.toml has no `{from}`");
        }
        t = t.replace(from, &to);
    }
    for (header, line) in sets()? {
        let Some(at) = t.find(&header) else {
            bail!("--set: no `{}` in pipelines/live-ubx.toml", header.trim());
        };
        let body = at + header.len();
        let end = t[body..].find("\n[").map_or(t.len(), |i| body + i + 1);
        let key = line
            .split('=')
            .next()
            .unwrap_or_default()
            .trim()
            .to_string();
        // the stage's own line of that key is replaced, else one is added
        // after the header's `kind = ...` line
        let own = t[body..end]
            .match_indices('\n')
            .map(|(i, _)| body + i + 1)
            .chain(std::iter::once(body))
            .find(|&i| {
                t[i..end]
                    .split_once('=')
                    .is_some_and(|(k, _)| k.trim() == key && !k.contains('\n'))
            });
        match own {
            Some(i) => {
                let e = t[i..].find('\n').map_or(t.len(), |j| i + j + 1);
                t.replace_range(i..e, &line);
            }
            None => {
                let kind_end = t[body..]
                    .find('\n')
                    .map(|i| body + i + 1)
                    .context("stage without kind")?;
                t.insert_str(kind_end, &line);
            }
        }
    }
    let p = dir.join("live.toml");
    std::fs::write(&p, t)?;
    Ok(p)
}

fn endpoint(out: &Path, run: &mut Child) -> Result<String> {
    let f = out.join("rx.endpoint");
    let t0 = Instant::now();
    loop {
        if let Ok(s) = std::fs::read_to_string(&f) {
            if s.ends_with('\n') {
                return Ok(s.trim().to_string());
            }
        }
        if let Some(s) = run.try_wait()? {
            bail!(
                "the pipeline exited ({s}):\n{}",
                std::fs::read_to_string(out.join("run.stderr")).unwrap_or_default()
            );
        }
        if t0.elapsed() > Duration::from_secs(120) {
            bail!("no {}", f.display());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The clock model's start-up: a sample waits for the second time pulse
/// (the drift needs two), so the first second's samples wait up to 1 s
/// more. The `steady` columns leave out this much data time.
const STARTUP_S: f64 = 2.0;

/// 200 Hz grid key of a GPS time.
fn key(t_s: f64) -> i64 {
    (t_s * 200.0).round() as i64
}

struct Rep {
    lat_ms: Vec<f64>,
    /// After the first [`STARTUP_S`] of data.
    steady_ms: Vec<f64>,
    unmatched_sent: usize,
    unmatched_recv: usize,
    tap_lost: u64,
}

fn rep(bin: &Path, seconds: f64, k: usize) -> Result<Rep> {
    let tmp = tempfile::tempdir()?;
    let dir = tmp.path();
    let cfg = config(dir, seconds)?;
    let name = format!("benchlat-{}-{k}", std::process::id());
    let file = pipeline(dir, &name, &cfg)?;
    let out = dir.join("out");
    std::fs::create_dir_all(&out)?;
    let mut run = Command::new(bin)
        .arg("run")
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::from(std::fs::File::create(out.join("run.stdout"))?))
        .stderr(Stdio::from(std::fs::File::create(out.join("run.stderr"))?))
        .spawn()
        .context("spawn railnav run")?;
    let ep = endpoint(&out, &mut run)?;

    // the tap consumer
    let p = Pipeline::load(&file, false).map_err(|e| anyhow::anyhow!("{e}"))?;
    let desc = ChannelDesc::tap(&p, "nav.filter")?;
    let done = Arc::new(AtomicBool::new(false));
    let recv: Arc<Mutex<Vec<(i64, Instant)>>> = Default::default();
    let ready = Arc::new(AtomicBool::new(false));
    let th = {
        let (done, recv, ready) = (done.clone(), recv.clone(), ready.clone());
        std::thread::spawn(move || -> Result<u64> {
            let node = create_node(&format!("railnav.benchlat.{}", std::process::id()))?;
            let ch = open_channel::<NavState>(&node, &desc)?;
            let sub = ch
                .pubsub
                .subscriber_builder()
                .buffer_size(desc.buffer)
                .create()
                .map_err(|e| anyhow::anyhow!("subscriber on {}: {e:?}", desc.service))?;
            ready.store(true, Ordering::Release);
            let mut v = Vec::with_capacity(seconds as usize * 200 + 1000);
            let (mut last, mut lost) = (None::<u64>, 0u64);
            loop {
                while let Some(s) = sub
                    .receive()
                    .map_err(|e| anyhow::anyhow!("receive: {e:?}"))?
                {
                    let at = Instant::now();
                    let h = *s.payload().header();
                    drop(s);
                    if h.flags & flags::END_OF_STREAM != 0 {
                        recv.lock().unwrap().extend(v.drain(..));
                        return Ok(lost);
                    }
                    if let Some(p) = last {
                        lost += h.seq.saturating_sub(p + 1);
                    }
                    last = Some(h.seq);
                    v.push((key(h.t_s), at));
                }
                if done.load(Ordering::Acquire) {
                    recv.lock().unwrap().extend(v.drain(..));
                    return Ok(lost);
                }
                std::thread::sleep(Duration::from_micros(200));
            }
        })
    };
    while !ready.load(Ordering::Acquire) {
        if th.is_finished() {
            th.join().unwrap()?;
            bail!("tap consumer ended");
        }
        std::thread::sleep(Duration::from_millis(5));
    }

    let mut sent: Vec<(i64, Instant)> = Vec::with_capacity(seconds as usize * 200 + 1000);
    let o = EmitOptions {
        survey: cfg.clone(),
        format: Format::Ubx,
        to: Endpoint::parse(&ep).map_err(|e| anyhow::anyhow!("{e}"))?,
        rate: Rate::Times(1.0),
        clock_offset_s: 0.3,
        clock_drift_ppm: 50.0,
        sensors: emit::default_sensors(Format::Ubx),
        connect_timeout: Duration::from_secs(30),
    };
    let r = emit::run_observed(&o, |s| {
        if s.imu {
            sent.push((key(s.gps_s), Instant::now()));
        }
    })?;
    let t_end = Instant::now();
    loop {
        if let Some(st) = run.try_wait()? {
            if !st.success() {
                bail!(
                    "pipeline failed ({st}):\n{}",
                    std::fs::read_to_string(out.join("run.stderr")).unwrap_or_default()
                );
            }
            break;
        }
        if t_end.elapsed() > Duration::from_secs(120) {
            let _ = run.kill();
            bail!("pipeline did not end 120 s after the sender closed");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    done.store(true, Ordering::Release);
    let tap_lost = th.join().unwrap()?;
    let recv = std::mem::take(&mut *recv.lock().unwrap());
    eprintln!("  rep {k}: sent {r}");

    let by_key: HashMap<i64, Instant> = recv.iter().copied().collect();
    let sent_keys: std::collections::HashSet<i64> = sent.iter().map(|s| s.0).collect();
    let mut lat_ms = Vec::with_capacity(sent.len());
    let mut steady_ms = Vec::with_capacity(sent.len());
    let k0 = sent.first().map_or(0, |s| s.0);
    let mut unmatched_sent = 0;
    for (k, at) in &sent {
        match by_key.get(k) {
            Some(r) => {
                let ms = r.saturating_duration_since(*at).as_secs_f64() * 1e3;
                lat_ms.push(ms);
                if (k - k0) as f64 >= STARTUP_S * 200.0 {
                    steady_ms.push(ms);
                }
            }
            None => unmatched_sent += 1,
        }
    }
    let unmatched_recv = recv.iter().filter(|r| !sent_keys.contains(&r.0)).count();
    lat_ms.sort_by(|a, b| a.partial_cmp(b).unwrap());
    steady_ms.sort_by(|a, b| a.partial_cmp(b).unwrap());
    Ok(Rep {
        lat_ms,
        steady_ms,
        unmatched_sent,
        unmatched_recv,
        tap_lost,
    })
}

fn pct(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn main() -> Result<()> {
    let seconds = arg("--seconds", 60.0);
    let reps = arg("--reps", 3.0) as usize;
    let bin = railnav_bin()?;
    println!(
        "receiver latency, live-ubx pipeline, 200 Hz real time, {seconds} s per rep: \
         last byte of an ESF-RAW frame written -> its nav.filter message at the tap"
    );
    for (h, l) in sets()? {
        println!("  set in {}: {}", h.trim(), l.trim());
    }
    println!(
        "rep   p50 ms   p99 ms   max ms  steady p99  steady max   matched  sent-unmatched  recv-unmatched  tap-lost"
    );
    let mut rows = Vec::new();
    for k in 0..reps {
        let r = rep(&bin, seconds, k)?;
        let row = [
            pct(&r.lat_ms, 0.5),
            pct(&r.lat_ms, 0.99),
            r.lat_ms.last().copied().unwrap_or(f64::NAN),
            pct(&r.steady_ms, 0.99),
            r.steady_ms.last().copied().unwrap_or(f64::NAN),
            r.lat_ms.len() as f64,
            r.unmatched_sent as f64,
            r.unmatched_recv as f64,
            r.tap_lost as f64,
        ];
        println!(
            "{k:<3} {:>8.2} {:>8.2} {:>8.2} {:>11.2} {:>11.2} {:>9} {:>15} {:>15} {:>9}",
            row[0], row[1], row[2], row[3], row[4], row[5], row[6], row[7], row[8]
        );
        rows.push(row);
    }
    let col = |i: usize| {
        let mut c: Vec<f64> = rows.iter().map(|r| r[i]).collect();
        c.sort_by(|a, b| a.partial_cmp(b).unwrap());
        c
    };
    let med: Vec<f64> = (0..9).map(|i| col(i)[reps / 2]).collect();
    // worst: the largest latency and unmatched count, the fewest matched
    let worst: Vec<f64> = (0..9)
        .map(|i| if i == 5 { col(i)[0] } else { col(i)[reps - 1] })
        .collect();
    for (n, r) in [("median", &med), ("worst", &worst)] {
        println!(
            "{n:<6} {:>5.2} {:>8.2} {:>8.2} {:>11.2} {:>11.2} {:>9} {:>15} {:>15} {:>9}",
            r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8]
        );
    }
    Ok(())
}
