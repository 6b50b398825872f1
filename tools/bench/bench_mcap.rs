//! MCAP recorder/reader throughput: `cargo run --release --example bench_mcap [N]`.
//!
//! Writes N ImuSample (96 B) and N/10 FilterEpoch (11 KB) messages with each
//! compression, reads them back with the validating streaming reader, and
//! prints messages/s, MB/s and the file size.

use std::path::Path;
use std::time::Instant;

use railnav::io::mcap::{McapCompression, McapReader, McapRecorder};
use railnav::msg::*;

fn main() -> anyhow::Result<()> {
    let n: u64 = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(1_000_000);
    let dir = std::env::temp_dir().join(format!("bench_mcap_{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    println!(
        "{:<6} {:<13} {:>9} {:>12} {:>10} {:>12} {:>10} {:>10}",
        "codec", "kind", "msgs", "write msg/s", "write MB/s", "read msg/s", "read MB/s", "file MB"
    );
    for c in [
        McapCompression::None,
        McapCompression::Lz4,
        McapCompression::Zstd,
    ] {
        for kind in [MsgKind::Imu, MsgKind::FilterEpoch] {
            let count = if kind == MsgKind::Imu { n } else { n / 10 };
            let path = dir.join(format!("{c:?}-{}.mcap", kind.name()));
            let wt = write_file(&path, c, kind, count)?;
            let rt = read_file(&path, count)?;
            let size = std::fs::metadata(&path)?.len() as f64 / 1e6;
            let bytes = count as f64 * kind.size() as f64;
            println!(
                "{:<6} {:<13} {:>9} {:>12.0} {:>10.1} {:>12.0} {:>10.1} {:>10.1}",
                format!("{c:?}").to_lowercase(),
                kind.name(),
                count,
                count as f64 / wt,
                bytes / wt / 1e6,
                count as f64 / rt,
                bytes / rt / 1e6,
                size
            );
            std::fs::remove_file(&path)?;
        }
    }
    std::fs::remove_dir_all(&dir)?;
    Ok(())
}

fn header(kind: MsgKind, seq: u64, t_s: f64) -> Header {
    Header {
        seq,
        t_s,
        flags: 0,
        layout: LAYOUT_VERSION,
        kind: kind as u16,
        sync: [0, 0],
    }
}

/// Records `count` messages of `kind` (IMU or FilterEpoch); returns the seconds taken.
fn write_file(path: &Path, c: McapCompression, kind: MsgKind, count: u64) -> anyhow::Result<f64> {
    let mut rec = McapRecorder::create(path, c)?;
    let ch = rec.add_channel(kind.name(), kind)?;
    let mut imu = ImuSample::default();
    let mut fe = Box::<FilterEpoch>::default();
    let t0 = Instant::now();
    for i in 0..count {
        let t = 1.4e9 + i as f64 * 0.005;
        match kind {
            MsgKind::Imu => {
                imu.header = header(MsgKind::Imu, i, t);
                imu.dtheta_rad = [1e-5 * (i as f64 * 0.01).sin(), 2e-5, -1e-5];
                imu.dvel_mps = [1e-3, 0.0, -0.049];
                rec.write(ch, imu.as_msg_ref())?;
            }
            _ => {
                fe.header = header(MsgKind::FilterEpoch, i, t);
                for (k, p) in fe.p_plus.iter_mut().enumerate() {
                    *p = 1e-4 * ((k + i as usize) as f64).sin();
                }
                rec.write(ch, fe.as_msg_ref())?;
            }
        }
    }
    rec.finish()?;
    Ok(t0.elapsed().as_secs_f64())
}

/// Reads the file back with the validating reader; returns the seconds taken.
fn read_file(path: &Path, count: u64) -> anyhow::Result<f64> {
    let t1 = Instant::now();
    let mut r = McapReader::open(path)?;
    let mut got = 0u64;
    while r.next_record()?.is_some() {
        got += 1;
    }
    let rt = t1.elapsed().as_secs_f64();
    anyhow::ensure!(got == count, "read {got} of {count}");
    Ok(rt)
}
