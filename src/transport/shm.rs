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

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use super::counters::Counters;
use super::driver::{self, Ending, HealthPort, InPort, LoopConfig, OutPort};
use super::Message;
use crate::msg::{stage_state, Header, Health, MsgKind, MsgRef};
use crate::pipeline::file::{Overflow, Pipeline, HEALTH_CHANNEL};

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

// ---------------------------------------------------------------------------
// ports

struct ShmIn<T: Message> {
    sub: Subscriber<ipc::Service, T, ()>,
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
        // signal-hook flag registration wants an Arc; mirror it into STOP from the loop.
        let flag = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            if let Err(e) = signal_hook::flag::register(sig, flag.clone()) {
                res = Err(anyhow::anyhow!("cannot register signal handler: {e}"));
            }
        }
        std::thread::spawn(move || loop {
            if flag.load(Ordering::Relaxed) {
                STOP.store(true, Ordering::Relaxed);
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        });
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
        &crate::pipeline::StageInst,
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

    // Inputs: subscriber + listener; receive() right after creation.
    let mut inputs: Vec<Option<Box<dyn InPort>>> = Vec::new();
    let mut listeners: Vec<Listener<ipc::Service>> = Vec::new();
    let mut keep_in: Vec<Box<dyn std::any::Any>> = Vec::new();
    for port in &st.inputs {
        if !port.connected() {
            inputs.push(None);
            continue;
        }
        let desc = ChannelDesc::data(p, &port.channel)?;
        let (inp, listener) = crate::with_msg_type!(port.kind, T => {
            let ch = open_channel::<T>(&node, &desc)?;
            let sub = ch.pubsub.subscriber_builder().buffer_size(desc.buffer).create()
                .map_err(|e| anyhow::anyhow!("create subscriber on `{}`: {e:?}", desc.service))?;
            let pending = sub.receive().map_err(|e| anyhow::anyhow!("receive on `{}`: {e:?}", desc.service))?;
            let listener = ch.event.listener_builder().create()
                .map_err(|e| anyhow::anyhow!("create listener on `{}`: {e:?}", desc.service))?;
            keep_in.push(Box::new(ch));
            (Box::new(ShmIn::<T> { sub, pending, service: desc.service.clone() }) as Box<dyn InPort>, listener)
        });
        inputs.push(Some(inp));
        listeners.push(listener);
    }
    // Outputs: publisher (+ tap) + notifier.
    let mut outputs: Vec<Option<Box<dyn OutPort>>> = Vec::new();
    let mut waits: Vec<(String, Box<dyn Fn() -> usize>, usize)> = Vec::new();
    for port in &st.outputs {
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
            waits.push((desc.service.clone(), Box::new(move || chc.pubsub.dynamic_config().number_of_subscribers()), expected));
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

    // Ready: tell the supervisor, then wait for our consumers to attach.
    counters.state = stage_state::READY;
    health.send(&counters.health(std::process::id(), 0, wall_s()));
    let deadline = Instant::now() + Duration::from_secs(10);
    for (svc, n, expected) in &waits {
        while n() < *expected {
            if Instant::now() > deadline || stop.load(Ordering::Relaxed) {
                tracing::warn!(
                    stage = name,
                    service = svc.as_str(),
                    have = n(),
                    expected,
                    "consumers missing at start"
                );
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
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
    };
    let mut wait = |timeout: Duration, _accepting: &[bool]| -> anyhow::Result<()> {
        if !timeout.is_zero() {
            waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
                .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
        }
        for l in &listeners {
            l.try_wait(|_| {})
                .map_err(|e| anyhow::anyhow!("listener: {e:?}"))?;
        }
        Ok(())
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

fn wall_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}
