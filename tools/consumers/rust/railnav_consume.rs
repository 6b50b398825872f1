//! Example third-party consumer in Rust: subscribe to one channel of a running
//! railnav pipeline over iceoryx2 and print (and optionally record) it.
//!
//! ```text
//! cargo run --example railnav_consume -- --pipeline pipelines/demo.toml --channel nav.filter
//! cargo run --example railnav_consume -- --pipeline pipelines/demo.toml --channel imu \
//!     --count 1000 --mcap /tmp/imu.mcap
//! ```
//!
//! The service and its settings come from the pipeline file through the
//! runtime's single helper (`ChannelDesc::tap` + `open_channel`), so they are
//! identical to the pipeline's. It subscribes to the channel's consumer tap
//! (`railnav/<pipeline>/<channel>/tap`, safe overflow: a slow consumer loses its
//! own oldest samples and never slows the pipeline), or, with `--direct`, to
//! the channel itself, which is refused unless the channel is `drop_oldest`
//! (or `health`). It drains every 10 ms (robust against lost wake-ups), counts
//! sequence gaps, and ends on END_OF_STREAM, `--count`, or Ctrl-C.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::Duration;

use anyhow::{bail, Context as _, Result};
use clap::Parser;

use railnav::io::mcap::{McapCompression, McapRecorder};
use railnav::msg::Message;
use railnav::msg::{flags, MsgKind};
use railnav::pipeline::file::{Overflow, Pipeline, HEALTH_CHANNEL};
use railnav::transport::shm::{create_node, install_stop_signals, open_channel, ChannelDesc, STOP};

#[derive(Parser, Debug)]
#[command(about = "Subscribe to a railnav channel (consumer tap) and print it")]
struct Args {
    /// The pipeline file of the running pipeline (service names and settings come from it).
    #[arg(long)]
    pipeline: PathBuf,
    /// Channel name, e.g. nav.filter, imu, health.
    #[arg(long)]
    channel: String,
    /// Subscribe to the channel itself (only drop_oldest channels and health).
    #[arg(long)]
    direct: bool,
    /// Stop after N data messages (0 = until END_OF_STREAM or Ctrl-C).
    #[arg(long, default_value_t = 0)]
    count: u64,
    /// Also record what was received to this MCAP file.
    #[arg(long)]
    mcap: Option<PathBuf>,
    /// Do not print every message.
    #[arg(long)]
    quiet: bool,
}

struct Stats {
    received: u64,
    lost: u64,
    eos: bool,
}

fn consume<T: Message>(args: &Args, desc: &ChannelDesc) -> Result<Stats> {
    let node = create_node(&format!("railnav.consumer.{}", std::process::id()))?;
    let ch = open_channel::<T>(&node, desc)?;
    let sub = ch
        .pubsub
        .subscriber_builder()
        .buffer_size(desc.buffer)
        .create()
        .map_err(|e| anyhow::anyhow!("create subscriber on `{}`: {e:?}", desc.service))?;
    let mut rec = match &args.mcap {
        Some(p) => {
            let mut r = McapRecorder::create(p, McapCompression::Zstd)?;
            let c = r.add_channel(&args.channel, T::KIND)?;
            Some((r, c))
        }
        None => None,
    };
    eprintln!(
        "railnav_consume: subscribed to {} ({})",
        desc.service,
        T::KIND.name()
    );
    let mut st = Stats {
        received: 0,
        lost: 0,
        eos: false,
    };
    let mut last_seq: std::collections::HashMap<[u8; 32], u64> = Default::default();
    'outer: while !STOP.load(Ordering::Relaxed) {
        // Drain everything, then sleep one tick.
        loop {
            let s = match sub.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => bail!("receive on `{}`: {e:?}", desc.service),
            };
            let m: T = *s.payload();
            drop(s); // release the sample at once
            let h = *m.header();
            if h.flags & flags::END_OF_STREAM != 0 {
                st.eos = true;
                if let Some((r, c)) = &mut rec {
                    r.mark_end_of_stream(*c);
                }
                break 'outer;
            }
            // seq is per publisher: the health channel has one per stage.
            let key = match m.as_msg_ref() {
                railnav::msg::MsgRef::Health(x) => x.stage,
                _ => [0u8; 32],
            };
            if let Some(p) = last_seq.insert(key, h.seq) {
                st.lost += h.seq.saturating_sub(p + 1);
            }
            st.received += 1;
            if let Some((r, c)) = &mut rec {
                r.write(*c, m.as_msg_ref())?;
            }
            if !args.quiet {
                println!(
                    "{} seq={} t_s={:.6} flags={:#x}",
                    args.channel, h.seq, h.t_s, h.flags
                );
            }
            if args.count > 0 && st.received >= args.count {
                break 'outer;
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    if let Some((mut r, _)) = rec {
        let s = r.finish()?;
        eprintln!(
            "railnav_consume: recorded {} messages to {}",
            s.messages,
            s.path.display()
        );
    }
    Ok(st)
}

fn main() -> Result<()> {
    let args = Args::parse();
    install_stop_signals()?;
    let p = Pipeline::load(&args.pipeline, false).map_err(|e| anyhow::anyhow!("{e}"))?;
    let desc = if args.channel == HEALTH_CHANNEL {
        ChannelDesc::health(&p)
    } else if args.direct {
        let d = ChannelDesc::data(&p, &args.channel)?;
        if d.overflow != Overflow::DropOldest {
            bail!(
                "channel `{}` is `{}`: a direct subscription could slow the pipeline; \
                 use its tap (drop --direct)",
                args.channel,
                d.overflow.name()
            );
        }
        d
    } else {
        let c = p.channels.get(&args.channel).with_context(|| {
            format!(
                "no channel `{}` in {}",
                args.channel,
                args.pipeline.display()
            )
        })?;
        if !c.tap {
            bail!(
                "channel `{}` has no consumer tap (tap = false in {})",
                args.channel,
                args.pipeline.display()
            );
        }
        ChannelDesc::tap(&p, &args.channel)?
    };
    let kind: MsgKind = desc.kind;
    let st = railnav::with_msg_type!(kind, T => consume::<T>(&args, &desc))?;
    eprintln!(
        "railnav_consume: {} messages, {} lost to overflow (sequence gaps), end_of_stream={}",
        st.received,
        st.lost,
        if st.eos { "yes" } else { "no" }
    );
    Ok(())
}
