//! `shm` transport: iceoryx2 0.10 zero-copy shared memory, one OS process per
//! stage (`railnav stage NAME --pipeline FILE`).
//!
//! # Services (mirror these EXACTLY in third-party consumers)
//!
//! Every service is opened through [`open_channel`]; nothing else in railnav
//! builds an iceoryx2 service. For a pipeline named `P`:
//!
//! | service | pattern | payload | settings |
//! |---|---|---|---|
//! | `railnav/P/<channel>` | publish-subscribe | the channel's struct (`type_name` e.g. `railnav.ImuSample.v1`) | from `[channels.<channel>]`: `subscriber_max_buffer_size = buffer` (default 1024), `history_size = history` (default 1024, at most `buffer`), `enable_safe_overflow = (overflow == "drop_oldest")`, `max_publishers = 2`, `max_subscribers = consumers + 1` (block / drop_newest) or `consumers + 8` (drop_oldest), `max_nodes = 64` |
//! | `railnav/P/<channel>` | event | – | `max_notifiers = 4`, `max_listeners = 16`, `max_nodes = 64`, `event_id_max_value = 7`, `notifier_created_event = 1`, `notifier_dropped_event = 2`, `notifier_dead_event = 3`, no deadline. Data events use id 0. |
//! | `railnav/P/<channel>/tap` | publish-subscribe | same struct | `subscriber_max_buffer_size = buffer`, `history_size = 0`, `enable_safe_overflow = true`, `max_publishers = 2`, `max_subscribers = 8`, `max_nodes = 64` |
//! | `railnav/P/<channel>/ready` | event | – | `max_notifiers = 32`, `max_listeners = 4`, `max_nodes = 64`, `event_id_max_value = 63`, no deadline. Pipeline consumers notify their consumer index (the ready handshake, below). |
//! | `railnav/P/<channel>/tap` | event | – | as the channel's event service |
//! | `railnav/P/health` | publish-subscribe | `railnav.Health.v1` | `subscriber_max_buffer_size = 256`, `history_size = 0`, `enable_safe_overflow = true`, `max_publishers = 2·stages + 2`, `max_subscribers = 8`, `max_nodes = 64` |
//! | `railnav/P/health` | event | – | as above, but `max_notifiers = 2·stages + 2` |
//!
//! Third-party consumers never slow the pipeline:
//! - a `block` channel (the default: lossless between stages) admits only the
//!   pipeline's own consumers (+1 slot for a restart overlap); consumers use
//!   its `/tap` twin instead (published when `tap = true`, the default for
//!   block and drop_newest channels), which overwrites the oldest samples;
//! - `drop_oldest` channels and `health` can be subscribed to directly.
//!
//! Overflow mapping: `block` = `safe_overflow = false` + publisher
//! `BackpressureStrategy::RetryUntilDelivered` with a handler that gives up
//! after `block_timeout_ms` (default 5000 ms; a consumer that is dead but not
//! yet cleaned up must not hang the publisher forever) and counts the sample as
//! undelivered; `drop_newest` = `safe_overflow = false` + `DiscardData`;
//! `drop_oldest` = `safe_overflow = true`.
//!
//! # Ready handshake (lossless start)
//!
//! iceoryx2 0.10 connects a subscriber to a publisher lazily: the publisher
//! creates its side of the zero-copy connection on its first `send()`, the
//! subscriber attaches its side only on its next `receive()` (or
//! `update_connections()`). Until then `number_of_subscribers()` already
//! counts the subscriber, but the connection is half-open: the first
//! `buffer` samples queue up, every later one is dropped at once
//! (`send()` returns 0: `NoConnectedReceiverAndBufferIsFull`), and if the
//! publisher exits before the subscriber attached, the half-open connection
//! is removed with everything queued in it, END_OF_STREAM included. A
//! subscriber that was not scheduled for a few milliseconds (heavy load) then
//! receives nothing, ever (the intermittent hang of the mcap_replay ->
//! recorder test).
//!
//! So before its first send every stage runs a handshake per output: it
//! waits until `number_of_subscribers() >= consumers`, calls
//! `update_connections()`, notifies event id 4 (`EVENT_READY_PROBE`) on the
//! channel's event service, and repeats the probe every 20 ms until every
//! pipeline consumer answered on `railnav/P/<channel>/ready` with its
//! consumer index as event id. A consumer answers a probe (in its stage loop,
//! and while it waits for its own consumers) only after calling
//! `update_connections()` on that input, i.e. after its side of the
//! connection is attached; from then on a full buffer blocks the publisher
//! instead of dropping. After `ready_timeout_ms` the stage sends anyway and
//! logs an ALARM; every send that reaches fewer consumers than expected is
//! counted as `undelivered` and logged (ALARM, at most once a second).
//! A stage's injected start fault (`[stages.NAME] fault =
//! { skip_ready_handshake = true }`, [`crate::transport::fault`]) skips the
//! handshake: its outputs wait only for the subscriber count, which
//! reproduces the loss above.
//!
//! # Layout
//!
//! [`service`] opens the services, [`node`] the nodes (with railnav's
//! iceoryx2 configuration), `ports` holds the stage-loop ports, `ready` the
//! ready handshake, and `stage` the stage process that puts them together.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

pub mod admission;
pub mod live;
pub mod node;
mod ports;
mod ready;
pub mod service;
mod stage;
#[cfg(test)]
mod tests;

pub use node::{
    alive_nodes_with_prefix, cleanup_dead_nodes, create_node, iceoryx2_config, node_name,
    quiet_iceoryx2_log, tighten_shm_modes,
};
pub use service::{
    claim_channels, open_channel, open_ready, service_name, ChannelDesc, ShmChannel,
};
pub use stage::{run_stage, run_stage_with, StageBuilder};

/// Fixed event-service settings (see the module table).
pub const EVENT_MAX_NOTIFIERS: usize = 4;
pub const EVENT_MAX_LISTENERS: usize = 16;
pub const MAX_NODES: usize = 64;
pub const EVENT_ID_MAX: usize = 7;
pub const EVENT_DATA: usize = 0;
pub const EVENT_NOTIFIER_CREATED: usize = 1;
pub const EVENT_NOTIFIER_DROPPED: usize = 2;
pub const EVENT_NOTIFIER_DEAD: usize = 3;
pub const HEALTH_BUFFER: usize = 256;
pub const TAP_MAX_SUBSCRIBERS: usize = 8;
/// Event id of the ready probe a publisher sends on its data event service.
pub const EVENT_READY_PROBE: usize = 4;
/// `<channel>/ready` event service settings (see the module table).
pub const READY_MAX_NOTIFIERS: usize = 32;
pub const READY_MAX_LISTENERS: usize = 4;
pub const READY_ID_MAX: usize = 63;
/// Interval between two ready probes of a waiting publisher.
const READY_PROBE_EVERY: Duration = Duration::from_millis(20);

/// Stop flag set by SIGINT/SIGTERM in a stage process.
pub static STOP: AtomicBool = AtomicBool::new(false);

/// Register SIGINT/SIGTERM to set [`STOP`].
pub fn install_stop_signals() -> anyhow::Result<()> {
    static ONCE: std::sync::Once = std::sync::Once::new();
    let mut res = Ok(());
    ONCE.call_once(|| {
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            // SAFETY: the handler only does an atomic store (async-signal-safe).
            let r = unsafe {
                signal_hook::low_level::register(sig, || STOP.store(true, Ordering::Relaxed))
            };
            if let Err(e) = r {
                res = Err(anyhow::anyhow!("cannot register signal handler: {e}"));
            }
        }
    });
    res
}

/// The root of the run directories, private to this user:
/// `$RUNTIME_DIRECTORY` (systemd's `RuntimeDirectory=`, the first of its
/// paths), else `$XDG_RUNTIME_DIR/railnav`, else `$TMPDIR/railnav-<uid>`.
pub fn run_root() -> std::path::PathBuf {
    let env = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty());
    if let Some(v) = env("RUNTIME_DIRECTORY") {
        let first = v
            .to_string_lossy()
            .split(':')
            .next()
            .unwrap_or("")
            .to_string();
        if !first.is_empty() {
            return first.into();
        }
    }
    if let Some(x) = env("XDG_RUNTIME_DIR") {
        return std::path::PathBuf::from(x).join("railnav");
    }
    std::env::temp_dir().join(format!("railnav-{}", crate::io::safe_fs::euid()))
}

/// Per-pipeline run directory (stage state and error files):
/// `<run_root>/<pipeline>`.
pub fn run_dir(pipeline: &str) -> std::path::PathBuf {
    run_root().join(pipeline)
}

/// [`run_dir`], made (or checked) private: the root and the pipeline's
/// directory are owned by this user, mode 0700, no symlink; one that another
/// user could write into is refused with the reason
/// ([`crate::io::safe_fs::private_dir`]).
pub fn private_run_dir(pipeline: &str) -> anyhow::Result<std::path::PathBuf> {
    let root = run_root();
    crate::io::safe_fs::private_dir(&root)?;
    let d = root.join(pipeline);
    crate::io::safe_fs::private_dir(&d)?;
    Ok(d)
}
