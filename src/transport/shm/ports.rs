//! The stage-loop ports over iceoryx2: a subscriber input, a publisher
//! output (with its tap twin and its notifier), the health publisher.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

use super::{ShmChannel, EVENT_DATA, EVENT_READY_PROBE};
use crate::msg::Message;
use crate::msg::{Header, Health, MsgKind, MsgRef};
use crate::pipeline::model::Overflow;
use crate::transport::driver::{HealthPort, InPort, OutPort};

pub(super) struct ShmIn<T: Message> {
    sub: std::rc::Rc<Subscriber<ipc::Service, T, ()>>,
    pending: Option<Sample<ipc::Service, T, ()>>,
    service: String,
}

impl<T: Message> ShmIn<T> {
    /// An input on `sub`, with the sample `pending` received right after
    /// the subscriber was created.
    pub(super) fn new(
        sub: std::rc::Rc<Subscriber<ipc::Service, T, ()>>,
        pending: Option<Sample<ipc::Service, T, ()>>,
        service: String,
    ) -> Self {
        Self {
            sub,
            pending,
            service,
        }
    }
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

pub(super) struct Pub<T: Message> {
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    service: String,
}

pub(super) fn make_pub<T: Message>(
    ch: &ShmChannel<T>,
    stop: &'static AtomicBool,
) -> anyhow::Result<Pub<T>> {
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
    pub(super) fn send(&self, v: &T) -> anyhow::Result<usize> {
        let s = self
            .publisher
            .loan_uninit()
            .map_err(|e| anyhow::anyhow!("loan on `{}`: {e:?}", self.service))?;
        let s = s.write_payload(*v);
        s.send()
            .map_err(|e| anyhow::anyhow!("send on `{}`: {e:?}", self.service))
    }
}

pub(super) struct ShmOut<T: Message> {
    main: Pub<T>,
    tap: Option<Pub<T>>,
    expected: usize,
    dirty: bool,
    last_notify: Instant,
}

/// Minimum interval between two notifications of one output during a burst.
const NOTIFY_MIN_GAP: Duration = Duration::from_micros(50);

impl<T: Message> ShmOut<T> {
    /// An output publishing on `main` (and on its tap twin) for `expected`
    /// pipeline consumers.
    pub(super) fn new(main: Pub<T>, tap: Option<Pub<T>>, expected: usize) -> Self {
        Self {
            main,
            tap,
            expected,
            dirty: false,
            last_notify: Instant::now() - NOTIFY_MIN_GAP,
        }
    }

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
        let mut v = crate::transport::typed_copy::<T>(msg)?;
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

pub(super) struct ShmHealth {
    p: Pub<Health>,
}

impl ShmHealth {
    pub(super) fn new(p: Pub<Health>) -> Self {
        Self { p }
    }
}

impl HealthPort for ShmHealth {
    fn send(&mut self, h: &Health) {
        if let Err(e) = self.p.send(h) {
            tracing::warn!(error = %e, "cannot publish health");
        }
        let _ = self.p.notifier.notify();
    }
}
