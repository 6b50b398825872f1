//! Recorder cost per message and MCAP size per survey hour:
//! `cargo run --release --example bench_recorder -- FILE.mcap... [--reps N]`.
//!
//! Re-records the raw messages of existing recordings (e.g. the demo's
//! `out/demo/sensors.mcap` and `out/demo/nav.mcap`) through the `recorder`
//! stage itself (its queue and writer thread, zstd), with and without the
//! standard twins, and prints per configuration the median and worst of
//! `--reps` runs: process CPU ns per message (stage copy + writer +
//! compression, all threads), and the file size scaled to one hour of the
//! recording's data time. The messages are decoded from the input once,
//! before the clock starts.

use std::path::PathBuf;

use railnav::io::mcap::{McapCompression, McapReader};
use railnav::io::raw::MsgSlots;
use railnav::msg::{MsgKind, MsgRef};
use railnav::stages::api::{Output, Stage};
use railnav::stages::recorder::Recorder;

struct NoOut;
impl Output for NoOut {
    fn publish(&mut self, _: usize, _: MsgRef<'_>) {}
}

fn cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes the timespec it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn main() -> anyhow::Result<()> {
    let mut files = Vec::new();
    let mut reps = 5usize;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        if a == "--reps" {
            reps = args.next().unwrap_or_default().parse()?;
        } else {
            files.push(PathBuf::from(a));
        }
    }
    anyhow::ensure!(
        !files.is_empty(),
        "usage: bench_recorder FILE.mcap... [--reps N]"
    );
    // Every raw message of every file: (file, channel index, kind, bytes).
    let mut inputs: Vec<Vec<(String, MsgKind)>> = Vec::new();
    let mut msgs: Vec<(usize, usize, MsgKind, Vec<u8>)> = Vec::new();
    let (mut t_min, mut t_max) = (u64::MAX, 0u64);
    for (fi, f) in files.iter().enumerate() {
        let mut rd = McapReader::open(f)?;
        let mut names: Vec<(String, MsgKind)> = Vec::new();
        while let Some(r) = rd.next_record()? {
            let ci = match names.iter().position(|(n, _)| *n == r.channel.name) {
                Some(i) => i,
                None => {
                    names.push((r.channel.name.clone(), r.channel.kind));
                    names.len() - 1
                }
            };
            t_min = t_min.min(r.log_time_ns);
            t_max = t_max.max(r.log_time_ns);
            msgs.push((fi, ci, r.channel.kind, r.data.to_vec()));
        }
        inputs.push(names);
    }
    let hours = (t_max - t_min) as f64 * 1e-9 / 3600.0;
    println!(
        "{} messages, {} channels, {:.1} s of data time",
        msgs.len(),
        inputs.iter().map(Vec::len).sum::<usize>(),
        hours * 3600.0
    );
    println!(
        "{:<16} {:>14} {:>14} {:>14} {:>14}",
        "twins", "ns/msg median", "ns/msg worst", "MB/hour", "MB/h worst"
    );
    let dir = tempfile::tempdir()?;
    let mut slots = MsgSlots::default();
    for standard in [true, false] {
        let mut ns = Vec::new();
        let mut mbh = Vec::new();
        for rep in 0..reps {
            let mut recs: Vec<Recorder> = inputs
                .iter()
                .enumerate()
                .map(|(fi, names)| {
                    let p = dir.path().join(format!("r{rep}-{standard}-{fi}.mcap"));
                    let mut r = Recorder::new_lazy(&p, names, McapCompression::Zstd).unwrap();
                    r.set_standard(standard);
                    r
                })
                .collect();
            let c0 = cpu_s();
            for (fi, ci, kind, bytes) in &msgs {
                let m = slots.decode(*kind, bytes)?;
                while !recs[*fi].accepts(*ci) {
                    std::thread::yield_now();
                }
                recs[*fi].on_message(*ci, m, &mut NoOut)?;
            }
            for (fi, r) in recs.iter_mut().enumerate() {
                for ci in 0..inputs[fi].len() {
                    r.on_end_of_stream(ci, &mut NoOut)?;
                }
            }
            let mut size = 0u64;
            let paths: Vec<PathBuf> = recs.iter().map(|r| r.path().to_path_buf()).collect();
            drop(recs);
            let c1 = cpu_s();
            for p in paths {
                size += std::fs::metadata(&p)?.len();
            }
            ns.push((c1 - c0) * 1e9 / msgs.len() as f64);
            mbh.push(size as f64 / 1e6 / hours);
        }
        ns.sort_by(f64::total_cmp);
        mbh.sort_by(f64::total_cmp);
        println!(
            "{:<16} {:>14.0} {:>14.0} {:>14.0} {:>14.0}",
            if standard { "with twins" } else { "raw only" },
            ns[ns.len() / 2],
            ns[ns.len() - 1],
            mbh[mbh.len() / 2],
            mbh[mbh.len() - 1]
        );
    }
    Ok(())
}
