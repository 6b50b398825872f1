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
//! | `railnav/P/<channel>` | publish-subscribe | the channel's struct (`type_name` e.g. `railnav.ImuSample.v1`) | from `[channels.<channel>]`: `subscriber_max_buffer_size = buffer` (default 1024), `history_size = history` (default 0), `enable_safe_overflow = (overflow == "drop_oldest")`, `max_publishers = 2`, `max_subscribers = consumers + 1` (block / drop_newest) or `consumers + 8` (drop_oldest), `max_nodes = 64` |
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

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use super::counters::Counters;
use super::driver::{self, Ending, HealthPort, InPort, LoopConfig, OutPort};
use crate::msg::Message;
use crate::msg::{stage_state, Header, Health, MsgKind, MsgRef};
use crate::pipeline::model::{Overflow, Pipeline, HEALTH_CHANNEL};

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

/// The settings of one channel's services, derived from the pipeline file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelDesc {
    /// Service name, `railnav/<pipeline>/<channel>` (or `.../tap`).
    pub service: String,
    pub kind: MsgKind,
    pub buffer: usize,
    pub history: usize,
    pub safe_overflow: bool,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    /// Event service: notifiers (one per publisher, + restart overlap).
    pub max_notifiers: usize,
    pub overflow: Overflow,
    pub block_timeout: Duration,
    /// Pipeline stages consuming it (a publisher waits for them).
    pub internal_consumers: usize,
}

pub fn service_name(pipeline: &str, channel: &str) -> String {
    format!("railnav/{pipeline}/{channel}")
}

impl ChannelDesc {
    /// A data channel of the pipeline.
    pub fn data(p: &Pipeline, channel: &str) -> anyhow::Result<Self> {
        let c = p
            .channels
            .get(channel)
            .ok_or_else(|| anyhow::anyhow!("no channel `{channel}` in pipeline `{}`", p.name))?;
        let consumers = c.consumers.len();
        Ok(Self {
            service: service_name(&p.name, channel),
            kind: c.kind,
            buffer: c.buffer,
            history: c.history,
            safe_overflow: c.overflow == Overflow::DropOldest,
            max_publishers: 2,
            max_subscribers: if c.overflow == Overflow::DropOldest {
                consumers + 8
            } else {
                consumers + 1
            },
            max_notifiers: EVENT_MAX_NOTIFIERS,
            overflow: c.overflow,
            block_timeout: Duration::from_millis(c.block_timeout_ms),
            internal_consumers: consumers,
        })
    }

    /// The consumer tap of a data channel.
    pub fn tap(p: &Pipeline, channel: &str) -> anyhow::Result<Self> {
        let d = Self::data(p, channel)?;
        Ok(Self {
            service: format!("{}/tap", d.service),
            history: 0,
            safe_overflow: true,
            max_subscribers: TAP_MAX_SUBSCRIBERS,
            overflow: Overflow::DropOldest,
            internal_consumers: 0,
            ..d
        })
    }

    /// The `health` channel.
    pub fn health(p: &Pipeline) -> Self {
        Self {
            service: service_name(&p.name, HEALTH_CHANNEL),
            kind: MsgKind::Health,
            buffer: HEALTH_BUFFER,
            history: 0,
            safe_overflow: true,
            max_publishers: 2 * p.stages.len() + 2,
            max_subscribers: 8,
            max_notifiers: 2 * p.stages.len() + 2,
            overflow: Overflow::DropOldest,
            block_timeout: Duration::from_millis(100),
            internal_consumers: 0,
        }
    }
}

/// An opened channel: its publish-subscribe and its event service.
pub struct ShmChannel<T: Message> {
    pub desc: ChannelDesc,
    pub pubsub: PubSubFactory<ipc::Service, T, ()>,
    pub event: EventFactory<ipc::Service>,
}

/// THE helper that opens (or creates) every railnav iceoryx2 service, so all
/// participants use identical settings.
pub fn open_channel<T: Message>(
    node: &Node<ipc::Service>,
    desc: &ChannelDesc,
) -> anyhow::Result<ShmChannel<T>> {
    anyhow::ensure!(
        T::KIND == desc.kind,
        "channel {} carries {}, not {}",
        desc.service,
        desc.kind.name(),
        T::KIND.name()
    );
    let name: ServiceName = desc
        .service
        .as_str()
        .try_into()
        .map_err(|e| anyhow::anyhow!("invalid service name `{}`: {e:?}", desc.service))?;
    let pubsub = node
        .service_builder(&name)
        .publish_subscribe::<T>()
        .subscriber_max_buffer_size(desc.buffer)
        .history_size(desc.history)
        .enable_safe_overflow(desc.safe_overflow)
        .max_publishers(desc.max_publishers)
        .max_subscribers(desc.max_subscribers)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| anyhow::anyhow!("open publish-subscribe service `{}`: {e:?}", desc.service))?;
    let event = node
        .service_builder(&name)
        .event()
        .max_notifiers(desc.max_notifiers)
        .max_listeners(EVENT_MAX_LISTENERS)
        .max_nodes(MAX_NODES)
        .event_id_max_value(EVENT_ID_MAX)
        .notifier_created_event(EventId::new(EVENT_NOTIFIER_CREATED))
        .notifier_dropped_event(EventId::new(EVENT_NOTIFIER_DROPPED))
        .notifier_dead_event(EventId::new(EVENT_NOTIFIER_DEAD))
        .disable_deadline()
        .open_or_create()
        .map_err(|e| anyhow::anyhow!("open event service `{}`: {e:?}", desc.service))?;
    Ok(ShmChannel {
        desc: desc.clone(),
        pubsub,
        event,
    })
}

/// The `<channel>/ready` event service of the ready handshake (consumers
/// notify their consumer index; the publisher listens).
pub fn open_ready(
    node: &Node<ipc::Service>,
    desc: &ChannelDesc,
) -> anyhow::Result<EventFactory<ipc::Service>> {
    let svc = format!("{}/ready", desc.service);
    let name: ServiceName = svc
        .as_str()
        .try_into()
        .map_err(|e| anyhow::anyhow!("invalid service name `{svc}`: {e:?}"))?;
    node.service_builder(&name)
        .event()
        .max_notifiers(READY_MAX_NOTIFIERS)
        .max_listeners(READY_MAX_LISTENERS)
        .max_nodes(MAX_NODES)
        .event_id_max_value(READY_ID_MAX)
        .disable_deadline()
        .open_or_create()
        .map_err(|e| anyhow::anyhow!("open event service `{svc}`: {e:?}"))
}

/// Node name of a stage (or `supervisor`) of a pipeline.
pub fn node_name(pipeline: &str, who: &str) -> String {
    format!("railnav.{pipeline}.{who}")
}

/// Quiet iceoryx2's own logger (warnings and errors only; `IOX2_LOG_LEVEL` overrides).
pub fn quiet_iceoryx2_log() {
    set_log_level_from_env_or(LogLevel::Warn);
}

pub fn create_node(name: &str) -> anyhow::Result<Node<ipc::Service>> {
    quiet_iceoryx2_log();
    let nn: NodeName = name
        .try_into()
        .map_err(|e| anyhow::anyhow!("invalid node name `{name}`: {e:?}"))?;
    NodeBuilder::new()
        .name(&nn)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("create iceoryx2 node `{name}`: {e:?}"))
}

/// Remove the resources of every dead iceoryx2 node (kill -9 leaves them).
/// Returns (removed, failed).
pub fn cleanup_dead_nodes() -> (usize, usize) {
    let mut removed = 0;
    let mut failed = 0;
    let r = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::<ipc::Service>::Dead(view) = state {
            match view.try_remove_stale_resources() {
                Ok(()) => removed += 1,
                Err(e) => {
                    tracing::warn!(error = ?e, "cannot remove the resources of a dead iceoryx2 node");
                    failed += 1;
                }
            }
        }
        CallbackProgression::Continue
    });
    if let Err(e) = r {
        tracing::warn!(error = ?e, "cannot list iceoryx2 nodes");
    }
    (removed, failed)
}

/// Process ids of alive iceoryx2 nodes whose name starts with `prefix`
/// (e.g. `railnav.<pipeline>.`): detects a pipeline that is already running.
pub fn alive_nodes_with_prefix(prefix: &str) -> Vec<(String, u32)> {
    use iceoryx2::node::NodeView;
    let mut v = Vec::new();
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::<ipc::Service>::Alive(view) = &state {
            if let Some(d) = view.details() {
                let name = d.name().as_str().to_string();
                if name.starts_with(prefix) {
                    v.push((name, d.process_id().value() as u32));
                }
            }
        }
        CallbackProgression::Continue
    });
    v
}

// ---------------------------------------------------------------------------
// ports

struct ShmIn<T: Message> {
    sub: std::rc::Rc<Subscriber<ipc::Service, T, ()>>,
    pending: Option<Sample<ipc::Service, T, ()>>,
    service: String,
}

impl<T: Message> InPort for ShmIn<T> {
    #[inline]
    fn recv_one(&mut self, f: &mut dyn FnMut(MsgRef<'_>)) -> anyhow::Result<bool> {
        let s = match self.pending.take() {
            Some(s) => s,
            None => match self.sub.receive() {
                Ok(Some(s)) => s,
                Ok(None) => return Ok(false),
                Err(e) => anyhow::bail!("receive on `{}`: {e:?}", self.service),
            },
        };
        f(s.payload().as_msg_ref());
        Ok(true)
    }
    #[inline]
    fn poll(&mut self) -> anyhow::Result<bool> {
        if self.pending.is_none() {
            self.pending = self
                .sub
                .receive()
                .map_err(|e| anyhow::anyhow!("receive on `{}`: {e:?}", self.service))?;
        }
        Ok(self.pending.is_some())
    }
}

struct Pub<T: Message> {
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    service: String,
}

fn make_pub<T: Message>(ch: &ShmChannel<T>, stop: &'static AtomicBool) -> anyhow::Result<Pub<T>> {
    let mut b = ch.pubsub.publisher_builder().max_loaned_samples(4);
    match ch.desc.overflow {
        Overflow::Block => {
            let timeout = ch.desc.block_timeout;
            b = b
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(move |info: &iceoryx2::port::BackpressureInfo| {
                    if info.elapsed_time >= timeout || stop.load(Ordering::Relaxed) {
                        iceoryx2::port::BackpressureAction::DiscardData
                    } else {
                        iceoryx2::port::BackpressureAction::Retry
                    }
                });
        }
        Overflow::DropNewest | Overflow::DropOldest => {
            b = b.backpressure_strategy(BackpressureStrategy::DiscardData);
        }
    }
    let publisher = b
        .create()
        .map_err(|e| anyhow::anyhow!("create publisher on `{}`: {e:?}", ch.desc.service))?;
    let notifier = ch
        .event
        .notifier_builder()
        .default_event_id(EventId::new(EVENT_DATA))
        .create()
        .map_err(|e| anyhow::anyhow!("create notifier on `{}`: {e:?}", ch.desc.service))?;
    Ok(Pub {
        publisher,
        notifier,
        service: ch.desc.service.clone(),
    })
}

impl<T: Message> Pub<T> {
    #[inline]
    fn send(&self, v: &T) -> anyhow::Result<usize> {
        let s = self
            .publisher
            .loan_uninit()
            .map_err(|e| anyhow::anyhow!("loan on `{}`: {e:?}", self.service))?;
        let s = s.write_payload(*v);
        s.send()
            .map_err(|e| anyhow::anyhow!("send on `{}`: {e:?}", self.service))
    }
}

struct ShmOut<T: Message> {
    main: Pub<T>,
    tap: Option<Pub<T>>,
    expected: usize,
    dirty: bool,
    last_notify: Instant,
}

/// Minimum interval between two notifications of one output during a burst.
const NOTIFY_MIN_GAP: Duration = Duration::from_micros(50);

impl<T: Message> ShmOut<T> {
    fn notify_now(&mut self) {
        let _ = self.main.notifier.notify();
        if let Some(t) = &self.tap {
            let _ = t.notifier.notify();
        }
        self.dirty = false;
    }
}

impl<T: Message> OutPort for ShmOut<T> {
    fn kind(&self) -> MsgKind {
        T::KIND
    }
    #[inline]
    fn send(
        &mut self,
        msg: MsgRef<'_>,
        stamp: &mut dyn FnMut(&mut Header),
    ) -> anyhow::Result<usize> {
        let Some(v) = T::from_msg_ref(msg) else {
            anyhow::bail!(
                "{} message on a {} channel",
                msg.kind().name(),
                T::KIND.name()
            );
        };
        let mut v = *v;
        stamp(v.header_mut());
        let n = self.main.send(&v)?;
        if let Some(t) = &self.tap {
            t.send(&v)?;
        }
        // Wake the consumers at once, but at most every NOTIFY_MIN_GAP during
        // bursts (the rest is covered by the notify at the end of the wake).
        let now = Instant::now();
        if now.duration_since(self.last_notify) >= NOTIFY_MIN_GAP {
            self.notify_now();
            self.last_notify = now;
        } else {
            self.dirty = true;
        }
        Ok(n)
    }
    fn expected(&self) -> usize {
        self.expected
    }
    fn probe_ready(&mut self) -> anyhow::Result<()> {
        // Our side of every connection first, then ask for the handshake.
        self.main
            .publisher
            .update_connections()
            .map_err(|e| anyhow::anyhow!("update connections of `{}`: {e:?}", self.main.service))?;
        let _ = self
            .main
            .notifier
            .notify_with_custom_event_id(EventId::new(EVENT_READY_PROBE));
        Ok(())
    }
    fn notify(&mut self) {
        if self.dirty {
            self.notify_now();
            self.last_notify = Instant::now();
        }
    }
}

struct ShmHealth {
    p: Pub<Health>,
}

impl HealthPort for ShmHealth {
    fn send(&mut self, h: &Health) {
        if let Err(e) = self.p.send(h) {
            tracing::warn!(error = %e, "cannot publish health");
        }
        let _ = self.p.notifier.notify();
    }
}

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

/// Per-pipeline run directory (stage state files): `$TMPDIR/railnav/<pipeline>`.
pub fn run_dir(pipeline: &str) -> std::path::PathBuf {
    std::env::temp_dir().join("railnav").join(pipeline)
}

/// Run stage `name` of `p` in this process until it finishes or is stopped.
pub fn run_stage(
    p: &Pipeline,
    name: &str,
    out_dir: &std::path::Path,
    restarts: u32,
) -> anyhow::Result<Ending> {
    run_stage_with(p, name, out_dir, restarts, &mut |st, ctx| {
        crate::stages::build(&st.kind, &st.settings, ctx)
    })
}

/// Builds the stage object of a stage instance.
pub type StageBuilder<'b> = dyn FnMut(
        &crate::pipeline::model::StageInst,
        &crate::stages::api::StageContext,
    ) -> anyhow::Result<Box<dyn crate::stages::api::Stage>>
    + 'b;

/// Like [`run_stage`], with the stage object made by `build` (benchmarks and
/// tools substitute instrumented stages).
pub fn run_stage_with(
    p: &Pipeline,
    name: &str,
    out_dir: &std::path::Path,
    restarts: u32,
    build: &mut StageBuilder<'_>,
) -> anyhow::Result<Ending> {
    let si = p
        .stage_index(name)
        .ok_or_else(|| anyhow::anyhow!("{}: no stage `{name}`", p.path.display()))?;
    let st = &p.stages[si];
    let ctx = p.context(si, out_dir, restarts);
    let mut stage = build(st, &ctx).map_err(|e| {
        let (line, key, msg) = p.describe_build_error(si, &e);
        anyhow::anyhow!("{}:{line}: `{key}`: {msg}", p.path.display())
    })?;
    let node = create_node(&node_name(&p.name, name))?;
    let stop: &'static AtomicBool = &STOP;

    // Health publisher first, so the supervisor sees us starting.
    let health_ch = open_channel::<Health>(&node, &ChannelDesc::health(p))?;
    let mut health = ShmHealth {
        p: make_pub(&health_ch, stop)?,
    };
    let mut counters = Counters::mapped(
        &run_dir(&p.name).join(format!("{name}.state")),
        name,
        st.inputs.len(),
        st.outputs.len(),
        restarts,
    )?;

    // Inputs: subscriber + listener + ready notifier; receive() right after
    // creation.
    let mut inputs: Vec<Option<Box<dyn InPort>>> = Vec::new();
    let mut listeners: Vec<Listener<ipc::Service>> = Vec::new();
    let mut acks: Vec<ReadyAck> = Vec::new();
    let mut keep_in: Vec<Box<dyn std::any::Any>> = Vec::new();
    for (pi, port) in st.inputs.iter().enumerate() {
        if !port.connected() {
            inputs.push(None);
            continue;
        }
        let desc = ChannelDesc::data(p, &port.channel)?;
        let index = p
            .channels
            .get(&port.channel)
            .and_then(|c| c.consumers.iter().position(|&(s, q)| s == si && q == pi))
            .ok_or_else(|| {
                anyhow::anyhow!("stage `{name}` is no consumer of `{}`", port.channel)
            })?;
        anyhow::ensure!(
            index <= READY_ID_MAX,
            "channel `{}` has more than {} consumers",
            port.channel,
            READY_ID_MAX + 1
        );
        let ready = open_ready(&node, &desc)?;
        let notifier = ready
            .notifier_builder()
            .default_event_id(EventId::new(index))
            .create()
            .map_err(|e| anyhow::anyhow!("create ready notifier on `{}`: {e:?}", desc.service))?;
        keep_in.push(Box::new(ready));
        let (inp, listener, conn) = crate::with_msg_type!(port.kind, T => {
            let ch = open_channel::<T>(&node, &desc)?;
            let sub = ch.pubsub.subscriber_builder().buffer_size(desc.buffer).create()
                .map_err(|e| anyhow::anyhow!("create subscriber on `{}`: {e:?}", desc.service))?;
            let sub = std::rc::Rc::new(sub);
            let pending = sub.receive().map_err(|e| anyhow::anyhow!("receive on `{}`: {e:?}", desc.service))?;
            let listener = ch.event.listener_builder().create()
                .map_err(|e| anyhow::anyhow!("create listener on `{}`: {e:?}", desc.service))?;
            keep_in.push(Box::new(ch));
            let conn: std::rc::Rc<dyn UpdateConnections> = sub.clone();
            (Box::new(ShmIn::<T> { sub, pending, service: desc.service.clone() }) as Box<dyn InPort>, listener, conn)
        });
        inputs.push(Some(inp));
        listeners.push(listener);
        acks.push(ReadyAck {
            conn,
            notifier,
            service: desc.service.clone(),
            acked: 0,
        });
    }
    // Outputs: publisher (+ tap) + notifier + ready listener.
    let mut outputs: Vec<Option<Box<dyn OutPort>>> = Vec::new();
    let mut waits: Vec<ReadyWait> = Vec::new();
    for (o, port) in st.outputs.iter().enumerate() {
        if !port.connected() {
            outputs.push(None);
            continue;
        }
        let desc = ChannelDesc::data(p, &port.channel)?;
        let want_tap = p
            .channels
            .get(&port.channel)
            .map(|c| c.tap)
            .unwrap_or(false);
        let ready = open_ready(&node, &desc)?;
        let ready_listener = ready
            .listener_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("create ready listener on `{}`: {e:?}", desc.service))?;
        keep_in.push(Box::new(ready));
        let out = crate::with_msg_type!(port.kind, T => {
            let ch = open_channel::<T>(&node, &desc)?;
            let main = make_pub(&ch, stop)?;
            let tap = if want_tap {
                let tch = open_channel::<T>(&node, &ChannelDesc::tap(p, &port.channel)?)?;
                let tp = make_pub(&tch, stop)?;
                keep_in.push(Box::new(tch));
                Some(tp)
            } else { None };
            let expected = desc.internal_consumers;
            let ch = std::rc::Rc::new(ch);
            let chc = ch.clone();
            waits.push(ReadyWait {
                port: o,
                service: desc.service.clone(),
                subscribers: Box::new(move || chc.pubsub.dynamic_config().number_of_subscribers()),
                expected,
                listener: ready_listener,
                acked: 0,
            });
            keep_in.push(Box::new(ch));
            Box::new(ShmOut::<T> { main, tap, expected, dirty: false, last_notify: Instant::now() - NOTIFY_MIN_GAP }) as Box<dyn OutPort>
        });
        outputs.push(Some(out));
    }

    // Wait-set: every listener + the interval tick.
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("create waitset: {e:?}"))?;
    let mut guards = Vec::new();
    for l in &listeners {
        guards.push(
            waitset
                .attach_notification(l)
                .map_err(|e| anyhow::anyhow!("attach listener: {e:?}"))?,
        );
    }
    let tick = Duration::from_millis(p.tick_ms);
    let _tick_guard = waitset
        .attach_interval(tick)
        .map_err(|e| anyhow::anyhow!("attach interval: {e:?}"))?;

    // Ready: tell the supervisor, then run the ready handshake with our
    // consumers (answering our own upstream's probes meanwhile: the
    // mech <-> filter loop waits on both sides).
    counters.state = stage_state::READY;
    health.send(&counters.health(std::process::id(), 0, wall_s()));
    test_knob_delay(name);
    ready_handshake(
        name,
        &mut waits,
        &mut outputs,
        &listeners,
        &mut acks,
        Duration::from_millis(p.ready_timeout_ms),
        stop,
    )?;
    tracing::info!(
        stage = name,
        kind = st.kind.as_str(),
        pid = std::process::id(),
        restarts,
        "stage ready"
    );

    let cfg = LoopConfig {
        name,
        role: st.role,
        tick,
        health_period: Duration::from_millis(p.health_ms),
        silence_warn: Duration::from_secs(10),
        stop,
        feedback_outputs: LoopConfig::feedback_outputs_of(&st.spec, st.outputs.len()),
        spin: p.spin_config(),
    };
    // The precise sleep before a spin window: ppoll on the listeners' file
    // descriptors (the WaitSet's epoll rounds timeouts up to the next ms).
    let mut pollfds: Vec<libc::pollfd> = listeners
        .iter()
        .map(|l| libc::pollfd {
            // SAFETY: the listener owns the descriptor and outlives the loop.
            fd: unsafe { l.file_descriptor().native_handle() },
            events: libc::POLLIN,
            revents: 0,
        })
        .collect();
    let mut wait = |timeout: Duration, precise: bool, _accepting: &[bool]| -> anyhow::Result<()> {
        if !timeout.is_zero() {
            if precise && !pollfds.is_empty() && timeout <= tick {
                precise_wait(&mut pollfds, timeout);
            } else {
                waitset
                    .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
                    .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
            }
        }
        consume_events(&listeners, &mut acks)
    };
    let ending = driver::run_loop(
        &cfg,
        stage.as_mut(),
        &mut inputs,
        outputs,
        &mut counters,
        &mut health,
        &mut wait,
    )?;
    drop(guards);
    Ok(ending)
}

/// Sleep until one of `fds` is readable (an event) or `timeout` passed, to
/// the microsecond (ppoll; the timer slack of a spinning stage is 1 µs). An
/// interrupted or failed ppoll just returns: the caller drains and decides.
fn precise_wait(fds: &mut [libc::pollfd], timeout: Duration) {
    let ts = libc::timespec {
        tv_sec: timeout.as_secs() as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: `fds` is a valid, exclusively borrowed pollfd array; `ts` lives
    // across the call; no signal mask is passed.
    unsafe {
        libc::ppoll(
            fds.as_mut_ptr(),
            fds.len() as libc::nfds_t,
            &ts,
            core::ptr::null(),
        );
    }
}

/// The consumer side of the ready handshake of one input.
struct ReadyAck {
    conn: std::rc::Rc<dyn UpdateConnections>,
    notifier: Notifier<ipc::Service>,
    service: String,
    acked: u64,
}

/// The publisher side of the ready handshake of one output.
struct ReadyWait {
    port: usize,
    service: String,
    subscribers: Box<dyn Fn() -> usize>,
    expected: usize,
    listener: Listener<ipc::Service>,
    /// Bit k: consumer k answered.
    acked: u64,
}

impl ReadyWait {
    fn complete(&self) -> bool {
        self.expected == 0 || (self.acked.count_ones() as usize) >= self.expected
    }
}

/// Consume the pending events of every input listener; answer ready probes
/// (after attaching our side of the input's connections).
fn consume_events(
    listeners: &[Listener<ipc::Service>],
    acks: &mut [ReadyAck],
) -> anyhow::Result<()> {
    for (l, a) in listeners.iter().zip(acks.iter_mut()) {
        let mut probed = false;
        l.try_wait(|e| {
            if e.id.as_value() == EVENT_READY_PROBE {
                probed = true;
            }
        })
        .map_err(|e| anyhow::anyhow!("listener: {e:?}"))?;
        if probed {
            if let Err(e) = a.conn.update_connections() {
                tracing::warn!(service = a.service.as_str(), error = ?e, "cannot attach to the publisher (ready probe not answered)");
                continue;
            }
            let _ = a.notifier.notify();
            if a.acked == 0 {
                tracing::debug!(service = a.service.as_str(), "answered ready probe");
            }
            a.acked += 1;
        }
    }
    Ok(())
}

/// Hold every send until each pipeline consumer of each output confirmed
/// that its side of the connection is attached (see the module docs).
fn ready_handshake(
    name: &str,
    waits: &mut [ReadyWait],
    outputs: &mut [Option<Box<dyn OutPort>>],
    listeners: &[Listener<ipc::Service>],
    acks: &mut [ReadyAck],
    timeout: Duration,
    stop: &AtomicBool,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let deadline = t0 + timeout;
    let mut next_probe = t0;
    let no_handshake = std::env::var_os("RAILNAV_TEST_NO_READY_HANDSHAKE").is_some();
    loop {
        consume_events(listeners, acks)?;
        let now = Instant::now();
        let probe = now >= next_probe;
        if probe {
            next_probe = now + READY_PROBE_EVERY;
        }
        let mut all = true;
        for w in waits.iter_mut() {
            if no_handshake {
                // test knob: the old start (count subscribers only)
                if (w.subscribers)() < w.expected {
                    all = false;
                }
                continue;
            }
            let mut got = 0u64;
            w.listener
                .try_wait(|e| {
                    let id = e.id.as_value();
                    if id < 64 {
                        got |= 1 << id;
                    }
                })
                .map_err(|e| anyhow::anyhow!("ready listener on `{}`: {e:?}", w.service))?;
            w.acked |= got;
            if w.complete() {
                continue;
            }
            all = false;
            if probe && (w.subscribers)() >= w.expected {
                if let Some(Some(o)) = outputs.get_mut(w.port) {
                    o.probe_ready()?;
                }
            }
        }
        if all {
            if !waits.is_empty() {
                tracing::debug!(
                    stage = name,
                    wait_ms = t0.elapsed().as_secs_f64() * 1e3,
                    "every consumer ready"
                );
            }
            return Ok(());
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(());
        }
        if now > deadline {
            for w in waits.iter().filter(|w| !w.complete()) {
                tracing::error!(
                    stage = name,
                    service = w.service.as_str(),
                    subscribers = (w.subscribers)(),
                    ready = w.acked.count_ones(),
                    expected = w.expected,
                    timeout_s = timeout.as_secs_f64(),
                    "ALARM: consumers not ready at start; sending anyway (what they miss is counted as undelivered)"
                );
            }
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Test-only knob `RAILNAV_TEST_STAGE_DELAY_MS=stage:ms[,stage:ms]`: the
/// named stage sleeps this long after reporting READY, before it touches its
/// ports again (a subscriber that is not scheduled, as under heavy load).
fn test_knob_delay(name: &str) {
    let Ok(v) = std::env::var("RAILNAV_TEST_STAGE_DELAY_MS") else {
        return;
    };
    for item in v.split(',') {
        if let Some((s, ms)) = item.split_once(':') {
            if s.trim() == name {
                if let Ok(ms) = ms.trim().parse::<u64>() {
                    tracing::warn!(stage = name, delay_ms = ms, "test knob: delaying the stage");
                    std::thread::sleep(Duration::from_millis(ms));
                }
            }
        }
    }
}

fn wall_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::ImuSample;

    fn pipeline(name: &str) -> Pipeline {
        let text = format!(
            r#"[pipeline]
name = "{name}"
[channels.imu]
buffer = 64
[channels.fast]
type = "imu"
overflow = "drop_oldest"
[stages.src]
kind = "pattern_source"
outputs = {{ imu = "imu" }}
[stages.relay]
kind = "passthrough"
inputs = {{ in = "imu" }}
outputs = {{ out = "fast" }}
[stages.a]
kind = "stats_sink"
inputs = {{ x = "imu", y = "fast" }}
"#
        );
        Pipeline::parse(std::path::Path::new("t.toml"), &text, false, None).unwrap()
    }

    #[test]
    fn channel_settings_follow_the_overflow_policy() {
        let p = pipeline("descs");
        let d = ChannelDesc::data(&p, "imu").unwrap();
        assert_eq!(d.service, "railnav/descs/imu");
        assert_eq!(
            (d.buffer, d.safe_overflow, d.internal_consumers),
            (64, false, 2)
        );
        assert_eq!(
            d.max_subscribers, 3,
            "block channel: consumers + 1 restart slot, no outsiders"
        );
        let f = ChannelDesc::data(&p, "fast").unwrap();
        assert!(f.safe_overflow);
        assert_eq!(f.max_subscribers, 1 + 8);
        let t = ChannelDesc::tap(&p, "imu").unwrap();
        assert_eq!(t.service, "railnav/descs/imu/tap");
        assert!(t.safe_overflow && t.internal_consumers == 0);
        let h = ChannelDesc::health(&p);
        assert_eq!(h.service, "railnav/descs/health");
        assert!(h.safe_overflow && h.max_publishers >= 2 * 3);
    }

    #[test]
    fn open_channel_round_trip_and_type_check() {
        let name = format!("ut{}-rt", std::process::id());
        let p = pipeline(&name);
        let node = create_node(&node_name(&name, "unit")).unwrap();
        let d = ChannelDesc::data(&p, "imu").unwrap();
        let ch = open_channel::<ImuSample>(&node, &d).unwrap();
        let sub = ch.pubsub.subscriber_builder().create().unwrap();
        let pb = make_pub(&ch, &STOP).unwrap();
        let s = ImuSample {
            dt_s: 0.005,
            ..Default::default()
        };
        assert_eq!(pb.send(&s).unwrap(), 1);
        let got = sub.receive().unwrap().expect("sample");
        assert_eq!(got.payload().dt_s, 0.005);
        // a second participant with the same settings opens the same service
        let node2 = create_node(&node_name(&name, "unit2")).unwrap();
        assert!(open_channel::<ImuSample>(&node2, &d).is_ok());
        // the wrong payload type is refused before iceoryx2 is even asked
        let e = open_channel::<crate::msg::GnssFix>(&node, &d)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("carries imu"), "{e}");
    }
}
