//! Promise: a live receiver stream, sent by `railnav emit` from the sample
//! survey over TCP, UDP or a serial line (a pty pair), in UBX, NovAtel or
//! NMEA (with the IMU in a second, UBX stream), runs through
//! `receiver_source` → `timesync` (clock model over the time pulses, the
//! IMU on its own clock 0.3 s off and 50 ppm fast) → `mech` → `filter` →
//! `kfgins_writer`, and its `.nav` output matches `railnav process` on the
//! same survey within the formats' quantization (bound below). Every run is
//! synchronised on events: the source's endpoint file, the emitter's exit
//! and the run's exit, never on sleeps.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{railnav, unique, wait_bounded};

const WEEK_S: f64 = 604_800.0;

/// The sample survey's config without the odometer (a receiver carries
/// none), with absolute file paths, in `dir`.
fn survey(dir: &Path) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample");
    let text = std::fs::read_to_string(root.join("config.yaml")).unwrap();
    let mut out = String::new();
    for l in text.lines() {
        if l.starts_with("odopath:") || l.starts_with("odostd:") {
            continue;
        }
        let l = l
            .replace(
                "\"imu.txt\"",
                &format!("\"{}\"", root.join("imu.txt").display()),
            )
            .replace(
                "\"gnss.txt\"",
                &format!("\"{}\"", root.join("gnss.txt").display()),
            )
            .replace(
                "\"truth.nav\"",
                &format!("\"{}\"", root.join("truth.nav").display()),
            );
        out += &l;
        out.push('\n');
    }
    let p = dir.join("config.yaml");
    std::fs::write(&p, out).unwrap();
    p
}

/// One receiver_source of the live pipeline.
struct Rx {
    name: &'static str,
    format: &'static str,
    connect: String,
    /// Outputs: imu, gnss, time.
    outs: [bool; 3],
}

fn pipeline(name: &str, config: &Path, rxs: &[Rx], end: &str) -> String {
    let mut t = format!(
        r#"[pipeline]
name = "{name}"
transport = "shm"
tick_ms = 10

[channels."nav.ins"]
type = "nav"
[channels."nav.filter"]
type = "nav"
[channels."filter.epoch"]
type = "filter_epoch"
[channels."filter.correction"]
type = "correction"
"#
    );
    let chans = ["imu.raw", "gnss.raw", "time.raw"];
    for r in rxs {
        let outs: Vec<String> = ["imu", "gnss", "time"]
            .iter()
            .zip(chans)
            .zip(r.outs)
            .filter(|(_, on)| *on)
            .map(|((p, c), _)| format!("{p} = \"{c}\""))
            .collect();
        t += &format!(
            r#"
[stages.{}]
kind = "receiver_source"
connect = "{}"
format = "{}"
outputs = {{ {} }}
imu_rate_hz = 200
{end}
"#,
            r.name,
            r.connect,
            r.format,
            outs.join(", ")
        );
    }
    let time = rxs.iter().any(|r| r.outs[2]);
    let ts_in = if time {
        r#"inputs = { imu = "imu.raw", gnss = "gnss.raw", time = "time.raw" }"#
    } else {
        r#"inputs = { imu = "imu.raw", gnss = "gnss.raw" }"#
    };
    let cfg = config.display();
    t += &format!(
        r#"
[stages.timesync]
kind = "timesync"
{ts_in}
outputs = {{ imu = "imu", gnss = "gnss" }}

[stages.mech]
kind = "mech"
inputs = {{ imu = "imu", correction = "filter.correction" }}
outputs = {{ nav_ins = "nav.ins" }}
config = "{cfg}"

[stages.filter]
kind = "filter"
inputs = {{ nav_ins = "nav.ins", gnss = "gnss" }}
outputs = {{ nav_filter = "nav.filter", epoch = "filter.epoch", correction = "filter.correction" }}
config = "{cfg}"

[stages.writer]
kind = "kfgins_writer"
inputs = {{ nav = "nav.filter" }}

[stages.record]
kind = "recorder"
file = "raw.mcap"
inputs = {{ {} }}
"#,
        rxs.iter()
            .flat_map(|r| r
                .outs
                .iter()
                .zip(chans)
                .filter(|(on, _)| **on)
                .map(|(_, c)| c))
            .map(|c| format!("\"{}\" = \"{c}\"", c.replace('.', "_")))
            .collect::<std::collections::BTreeSet<_>>()
            .into_iter()
            .collect::<Vec<_>>()
            .join(", ")
    );
    t
}

/// Waits (bounded) until `<out>/<stage>.endpoint` exists; its endpoint.
fn endpoint(out: &Path, stage: &str, run: &mut Child) -> String {
    let f = out.join(format!("{stage}.endpoint"));
    let t0 = Instant::now();
    loop {
        if let Ok(s) = std::fs::read_to_string(&f) {
            if s.ends_with('\n') {
                return s.trim().to_string();
            }
        }
        if let Some(s) = run.try_wait().unwrap() {
            panic!(
                "the pipeline exited ({s}) before {stage} opened its link:\n{}",
                std::fs::read_to_string(out.join("run.stderr")).unwrap_or_default()
            );
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no {}",
            f.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn emit(config: &Path, format: &str, to: &str, rate: &str, sensors: Option<&str>) -> Child {
    let mut c = Command::new(railnav());
    c.args(["emit", "--survey"])
        .arg(config)
        .args(["--format", format, "--to", to, "--rate", rate])
        .args(["--clock-offset-s", "0.3", "--clock-drift-ppm", "50"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    if let Some(s) = sensors {
        c.args(["--sensors", s]);
    }
    c.spawn().expect("spawn railnav emit")
}

fn finish_emit(c: Child) -> String {
    let o = c.wait_with_output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(o.status.success(), "emit failed: {text}");
    text
}

/// A .nav file's rows: (week, seconds of week, [lat, lon, h, vn, ve, vd,
/// roll, pitch, yaw]). Every row names its GPS week, and its seconds of week
/// are within the week (the live rows are written from continuous GPS
/// seconds, split by the writer).
fn nav_rows(p: &Path) -> Vec<(u32, f64, [f64; 9])> {
    std::fs::read_to_string(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            let mut a = [0.0; 9];
            a.copy_from_slice(&v[2..11]);
            assert!(
                v[0] > 0.0 && v[0].fract() == 0.0 && (0.0..WEEK_S).contains(&v[1]),
                "{}: row `{l}` is not week + seconds of week",
                p.display()
            );
            (v[0] as u32, v[1], a)
        })
        .collect()
}

/// Largest differences of `live` against `process` at common times:
/// (horizontal m, vertical m, attitude deg, rows compared). Rows are matched
/// by week and seconds of week; the data time of the worst vertical
/// difference is printed.
fn compare(live: &Path, process: &Path) -> (f64, f64, f64, usize) {
    let a = nav_rows(live);
    let b = nav_rows(process);
    let by_t: std::collections::HashMap<(u32, i64), [f64; 9]> = b
        .iter()
        .map(|(w, t, r)| ((*w, (t * 200.0).round() as i64), *r))
        .collect();
    let (mut h, mut v, mut att, mut n) = (0.0f64, 0.0f64, 0.0f64, 0);
    let (mut v_at, mut v_sq) = (0.0, 0.0);
    let r_earth = 6_378_137.0;
    for (w, t, x) in &a {
        let Some(y) = by_t.get(&(*w, (t * 200.0).round() as i64)) else {
            continue;
        };
        let dn = (x[0] - y[0]).to_radians() * r_earth;
        let de = (x[1] - y[1]).to_radians() * r_earth * y[0].to_radians().cos();
        h = h.max((dn * dn + de * de).sqrt());
        let dv = (x[2] - y[2]).abs();
        v_sq += dv * dv;
        if dv > v {
            (v, v_at) = (dv, *t);
        }
        for k in 6..9 {
            let mut d = (x[k] - y[k]).abs() % 360.0;
            if d > 180.0 {
                d = 360.0 - d;
            }
            att = att.max(d);
        }
        n += 1;
    }
    println!(
        "  vertical: worst {v:.4} m at {v_at:.3} s of week, RMS {:.4} m",
        (v_sq / n.max(1) as f64).sqrt()
    );
    (h, v, att, n)
}

fn process_nav(dir: &Path, config: &Path) -> PathBuf {
    let out = dir.join("process");
    let o = Command::new(railnav())
        .arg("process")
        .arg(config)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", common::show(&o));
    out.join("railnav_filter.nav")
}

/// Runs the live pipeline with `rxs`, feeding each through `feed` (given
/// the endpoint the stage opened); returns the out dir.
fn run_live(
    dir: &Path,
    tag: &str,
    config: &Path,
    rxs: &[Rx],
    end: &str,
    feed: impl FnOnce(&[String]) -> Vec<String>,
) -> (PathBuf, Vec<String>) {
    let name = unique(tag);
    let file = dir.join(format!("{tag}.toml"));
    std::fs::write(&file, pipeline(&name, config, rxs, end)).unwrap();
    let out = dir.join(tag);
    let mut run = common::spawn(&file, &out);
    let eps: Vec<String> = rxs
        .iter()
        .map(|r| endpoint(&out, r.name, &mut run))
        .collect();
    let emitted = feed(&eps);
    let st = wait_bounded(&mut run, Duration::from_secs(300), "live pipeline");
    let log = std::fs::read_to_string(out.join("run.stdout")).unwrap_or_default()
        + &std::fs::read_to_string(out.join("run.stderr")).unwrap_or_default();
    assert!(st.success(), "live pipeline failed:\n{log}");
    (out, emitted)
}

const TCP: &str = "tcp://127.0.0.1:0";
const END_ON_DISCONNECT: &str = "end_on_disconnect = true";

/// Bounds of the live output against `process` (largest difference over
/// every row). What the formats quantize: NAV-PVT latitude and longitude in
/// 1e-7 degrees (±5.6 mm north, ±4.8 mm east at the sample's latitude),
/// heights and hAcc/vAcc in mm, ESF-RAW rates in 2⁻¹² deg/s and 2⁻¹⁰ m/s²
/// (these two move the height by 0.1 mm at most), time tags in 1 ms ticks,
/// which `receiver_source` de-quantizes (docs/receivers.md, "Time tags"; the
/// stamps themselves made 72 mm of height through gravity integrated over
/// 4 and 6 ms intervals). Measured on the sample (the test prints it):
/// horizontal 7.1 mm, vertical 1.5 mm, attitude 0.0046°. The horizontal
/// bound is the NAV-PVT step, 5.6 mm, plus the filter's averaging of it
/// (1.8×); vertical and attitude are 2× the measured figures.
const BOUND_H_M: f64 = 0.010;
const BOUND_V_M: f64 = 0.003;
const BOUND_ATT_DEG: f64 = 0.01;

#[test]
fn a_tcp_ubx_stream_on_its_own_clock_gives_the_process_output_within_the_quantization() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let config = survey(dir);
    let rx = [Rx {
        name: "rx",
        format: "ubx",
        connect: TCP.into(),
        outs: [true, true, true],
    }];
    let (out, emitted) = run_live(dir, "tcpubx", &config, &rx, END_ON_DISCONNECT, |eps| {
        vec![finish_emit(emit(&config, "ubx", &eps[0], "max", None))]
    });
    let _ = &emitted;
    let (h, v, att, n) = compare(&out.join("railnav_filter.nav"), &process_nav(dir, &config));
    println!("tcp ubx vs process: {n} rows, horizontal {h:.4} m, vertical {v:.4} m, attitude {att:.5} deg");
    assert!(n > 25_000, "{n} rows compared");
    assert!(
        h < BOUND_H_M && v < BOUND_V_M && att < BOUND_ATT_DEG,
        "{h} {v} {att}"
    );
}

/// The live output of `rxs` fed by `feed` against `process`, within the bounds.
fn check_against_process(
    tag: &str,
    rxs: &[Rx],
    end: &str,
    feed: impl FnOnce(&Path, &[String]) -> Vec<String>,
) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let config = survey(dir);
    let (out, _) = run_live(dir, tag, &config, rxs, end, |eps| feed(&config, eps));
    let (h, v, att, n) = compare(&out.join("railnav_filter.nav"), &process_nav(dir, &config));
    println!(
        "{tag} vs process: {n} rows, horizontal {h:.4} m, vertical {v:.4} m, attitude {att:.5} deg"
    );
    assert!(n > 25_000, "{n} rows compared");
    assert!(
        h < BOUND_H_M && v < BOUND_V_M && att < BOUND_ATT_DEG,
        "{h} {v} {att}"
    );
}

#[test]
fn a_udp_ubx_stream_gives_the_process_output_within_the_quantization() {
    let rx = [Rx {
        name: "rx",
        format: "ubx",
        connect: "udp://127.0.0.1:0".into(),
        outs: [true, true, true],
    }];
    check_against_process("udpubx", &rx, "idle_end_s = 3.0", |config, eps| {
        vec![finish_emit(emit(config, "ubx", &eps[0], "20x", None))]
    });
}

#[test]
fn a_ubx_stream_over_a_serial_line_gives_the_process_output_within_the_quantization() {
    use railnav::io::link::{relay, Pty};
    let a = Pty::open().unwrap();
    let b = Pty::open().unwrap();
    let rx = [Rx {
        name: "rx",
        format: "ubx",
        connect: format!("serial:{}?baud=921600", b.slave_path.display()),
        outs: [true, true, true],
    }];
    let to = format!("serial:{}?baud=921600", a.slave_path.display());
    let relay_t = std::thread::spawn(move || relay(a.master, b.master));
    let mut keep = None;
    check_against_process("serialubx", &rx, "idle_end_s = 3.0", |config, _| {
        let t = finish_emit(emit(config, "ubx", &to, "max", None));
        keep = Some(relay_t);
        vec![t]
    });
    // the relay ends once the writer closed; then the reader's master goes
    drop(keep.map(|t| t.join().unwrap()));
}

#[test]
fn a_tcp_novatel_stream_gives_the_process_output_within_the_quantization() {
    let rx = [Rx {
        name: "rx",
        format: "novatel",
        connect: TCP.into(),
        outs: [true, true, false],
    }];
    check_against_process("tcpnovatel", &rx, END_ON_DISCONNECT, |config, eps| {
        let mut c = Command::new(railnav());
        c.args(["emit", "--survey"])
            .arg(config)
            .args(["--format", "novatel", "--to", &eps[0], "--rate", "max"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        vec![finish_emit(c.spawn().unwrap())]
    });
}

#[test]
fn nmea_fixes_with_the_imu_in_a_second_ubx_stream_give_the_process_output_within_the_quantization()
{
    let rx = [
        Rx {
            name: "rx_imu",
            format: "ubx",
            connect: TCP.into(),
            outs: [true, false, true],
        },
        Rx {
            name: "rx_gnss",
            format: "nmea",
            connect: TCP.into(),
            outs: [false, true, false],
        },
    ];
    check_against_process("tcpnmea", &rx, END_ON_DISCONNECT, |config, eps| {
        let imu = emit(config, "ubx", &eps[0], "max", Some("imu,time"));
        let gnss = emit(config, "nmea", &eps[1], "max", Some("gnss"));
        vec![finish_emit(imu), finish_emit(gnss)]
    });
}

#[test]
fn replaying_the_recorded_raw_channels_of_a_live_run_reproduces_its_output_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let config = survey(dir);
    let rx = [Rx {
        name: "rx",
        format: "ubx",
        connect: TCP.into(),
        outs: [true, true, true],
    }];
    let (out, _) = run_live(dir, "recubx", &config, &rx, END_ON_DISCONNECT, |eps| {
        vec![finish_emit(emit(&config, "ubx", &eps[0], "max", None))]
    });
    let live_text = pipeline(&unique("replay"), &config, &rx, END_ON_DISCONNECT);
    // the same chain, its source the recording instead of the receiver
    let start = live_text.find("[stages.rx]").unwrap();
    let end = live_text.find("[stages.timesync]").unwrap();
    let rec = live_text.find("[stages.record]").unwrap();
    let replay = format!(
        "{}[stages.rx]\nkind = \"mcap_replay\"\nfile = \"{}\"\noutputs = {{ \"imu.raw\" = \"imu.raw\", \"gnss.raw\" = \"gnss.raw\", \"time.raw\" = \"time.raw\" }}\n\n{}",
        &live_text[..start],
        out.join("raw.mcap").display(),
        &live_text[end..rec]
    );
    let file = dir.join("replay.toml");
    std::fs::write(&file, replay).unwrap();
    let rout = dir.join("replay");
    let mut run = common::spawn(&file, &rout);
    let st = wait_bounded(&mut run, Duration::from_secs(300), "replay pipeline");
    assert!(
        st.success(),
        "{}",
        std::fs::read_to_string(rout.join("run.stderr")).unwrap_or_default()
    );
    let a = std::fs::read(out.join("railnav_filter.nav")).unwrap();
    let b = std::fs::read(rout.join("railnav_filter.nav")).unwrap();
    assert!(a.len() > 1_000_000);
    assert!(a == b, "the replay's .nav differs from the live run's");
}
