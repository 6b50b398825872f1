//! Live consumers and MCAP replay against a real `railnav run` pipeline
//! (shm transport, one process per stage):
//! - the C consumer (tools/consumers/c/railnav_c_consume.c over
//!   librailnav_c_sub.so) and the Rust example consumer receive the IMU stream
//!   through the channel's tap with exact values and no loss;
//! - a recorder stage's file replayed by an `mcap_replay` stage into a second
//!   recorder gives back the same message bytes (seq, t, payload).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use railnav::io::mcap::McapReader;

const COUNT: u64 = 2000;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn railnav() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_railnav"))
}

/// Builds the consumer examples (a no-op when `cargo test` already did).
fn examples() -> PathBuf {
    let out = Command::new(env!("CARGO"))
        .current_dir(root())
        .args([
            "build",
            "--example",
            "railnav_c_sub",
            "--example",
            "railnav_consume",
        ])
        .output()
        .expect("run cargo");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // target/<profile>/examples next to target/<profile>/railnav.
    railnav().parent().unwrap().join("examples")
}

fn pipeline(dir: &Path, name: &str) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(
        &p,
        format!(
            r#"
[pipeline]
name = "{name}"
transport = "shm"

[channels.imu]
buffer = 4096
tap = true

[stages.src]
kind = "pattern_source"
count = {COUNT}
dt_s = 0.005
t0_s = 1000.0
rate_hz = 2000
outputs = {{ imu = "imu" }}

[stages.rec]
kind = "recorder"
inputs = {{ imu = "imu" }}
"#
        ),
    )
    .unwrap();
    p
}

fn run(pipeline: &Path, out: &Path) {
    let o = Command::new(railnav())
        .arg("run")
        .arg(pipeline)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "railnav run failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

fn wait(child: Child, what: &str) -> (String, String) {
    let o = child.wait_with_output().unwrap();
    let (so, se) = (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    );
    assert!(o.status.success(), "{what} failed:\n{se}");
    (so, se)
}

/// The pattern_source formula (src/stages/pattern_source.rs).
fn expected_dtheta(i: u64) -> [f64; 3] {
    let x = i as f64;
    [1e-5 * (x * 0.01).sin(), 2e-5, -1e-5 * (x * 0.02).cos()]
}

#[test]
fn c_and_rust_consumers_receive_a_live_pipeline() {
    let ex = examples();
    let dir = tempfile::tempdir().unwrap();
    let name = format!("livecons{}", std::process::id());
    let p = pipeline(dir.path(), &name);

    let cexe = dir.path().join("railnav_c_consume");
    let o = Command::new("cc")
        .args(["-std=c11", "-O2", "-Wall", "-Wextra", "-Werror", "-I"])
        .arg(root().join("include"))
        .arg("-I")
        .arg(root().join("tools/consumers/c"))
        .arg(root().join("tools/consumers/c/railnav_c_consume.c"))
        .arg("-L")
        .arg(&ex)
        .arg("-lrailnav_c_sub")
        .arg(format!("-Wl,-rpath,{}", ex.display()))
        .arg("-o")
        .arg(&cexe)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let rust_mcap = dir.path().join("rust.mcap");
    let c = Command::new(&cexe)
        .arg(&p)
        .arg("imu")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let r = Command::new(ex.join("railnav_consume"))
        .arg("--pipeline")
        .arg(&p)
        .args(["--channel", "imu", "--quiet", "--mcap"])
        .arg(&rust_mcap)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Both consumers open the tap with the pipeline's own settings before the
    // pipeline starts (the Rust helper opens-or-creates the identical service).
    std::thread::sleep(Duration::from_millis(500));
    run(&p, &dir.path().join("out"));

    let (cout, cerr) = wait(c, "C consumer");
    assert!(
        cerr.contains("0 lost to overflow") && cerr.contains("end_of_stream=yes"),
        "{cerr}"
    );
    let lines: Vec<&str> = cout.lines().collect();
    assert!(
        lines.len() as u64 >= COUNT / 2,
        "C consumer got {} lines",
        lines.len()
    );
    let first: u64 = lines[0].split(',').next().unwrap().parse().unwrap();
    for (k, l) in lines.iter().enumerate() {
        let v: Vec<&str> = l.split(',').collect();
        let i: u64 = v[0].parse().unwrap();
        assert_eq!(i, first + k as u64, "C consumer: sequence gap");
        assert_eq!(v[1].parse::<f64>().unwrap(), 1000.0 + i as f64 * 0.005);
        let d = expected_dtheta(i);
        for j in 0..3 {
            assert_eq!(
                v[2 + j].parse::<f64>().unwrap().to_bits(),
                d[j].to_bits(),
                "line {k}"
            );
        }
    }
    assert_eq!(first + lines.len() as u64, COUNT);

    let (_, rerr) = wait(r, "Rust consumer");
    assert!(
        rerr.contains("0 lost to overflow") && rerr.contains("end_of_stream=yes"),
        "{rerr}"
    );
    let mut rd = McapReader::open(&rust_mcap).unwrap();
    let mut n = 0u64;
    let mut first_r = None;
    while let Some(rec) = rd.next_record().unwrap() {
        let m: railnav::msg::ImuSample = railnav::io::raw::decode(rec.data).unwrap();
        let i = m.header.seq;
        first_r.get_or_insert(i);
        assert_eq!(i, first_r.unwrap() + n);
        assert_eq!(m.dtheta_rad, expected_dtheta(i));
        n += 1;
    }
    assert_eq!(first_r.unwrap() + n, COUNT);
}

#[test]
fn replay_of_a_recording_re_records_identical_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let name = format!("liverec{}", std::process::id());
    let p = pipeline(dir.path(), &name);
    let out1 = dir.path().join("out1");
    run(&p, &out1);
    let original = out1.join("rec.mcap");

    let p2 = dir.path().join("replay.toml");
    std::fs::write(
        &p2,
        format!(
            r#"
[pipeline]
name = "{name}r"
transport = "shm"

[channels.imu]
type = "imu"

[stages.replay]
kind = "mcap_replay"
file = "out1/rec.mcap"
pace = "fast"
outputs = {{ imu = "imu" }}

[stages.rec2]
kind = "recorder"
inputs = {{ imu = "imu" }}
"#
        ),
    )
    .unwrap();
    let out2 = dir.path().join("out2");
    run(&p2, &out2);

    let read = |p: &Path| -> Vec<Vec<u8>> {
        let mut r = McapReader::open(p).unwrap();
        let mut v = vec![];
        while let Some(rec) = r.next_record().unwrap() {
            v.push(rec.data.to_vec());
        }
        v
    };
    let a = read(&original);
    let b = read(&out2.join("rec2.mcap"));
    assert_eq!(a.len() as u64, COUNT);
    assert_eq!(b.len(), a.len());
    assert!(a == b, "replayed and re-recorded bytes differ");
    let info = railnav::io::mcap::info(&out2.join("rec2.mcap")).unwrap();
    assert!(
        info.channels[0].eos && info.channels[0].seq_gaps == 0,
        "{info}"
    );

    // A bad replay setting is reported with the pipeline file's line.
    let bad = dir.path().join("bad.toml");
    std::fs::write(
        &bad,
        std::fs::read_to_string(&p2)
            .unwrap()
            .replace("out1/rec.mcap", "missing.mcap"),
    )
    .unwrap();
    let o = Command::new(railnav())
        .arg("run")
        .arg(&bad)
        .arg("--out")
        .arg(dir.path().join("out3"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("missing.mcap") && e.contains("file"), "{e}");
}
