//! The stage's [`Output`]: stamps headers, counts, remembers errors, sends
//! END_OF_STREAM at the end.

use std::time::{Duration, Instant};

use super::OutPort;
use crate::msg::MsgRef;
use crate::stages::api::Output;
use crate::transport::counters::Counters;

/// A stage that is not a source may publish at most this many messages per
/// second of data time (`Header.t_s`) on one output: 50× the fastest IMU
/// rate railnav reads (2 kHz). Beyond it the messages are dropped, counted
/// and logged (a stage on a diverged solution, say, gridding kilometres per
/// sample): the pipeline downstream keeps its pace, and the stage its stop
/// bound.
pub const MAX_PER_DATA_S: u64 = 100_000;

/// Messages of one output within the current second of data time.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct RateWindow {
    t0: f64,
    n: u64,
}

/// Outputs seen by the stage: stamps headers, counts, remembers errors.
pub struct Outputs<'c, 'p> {
    pub ports: Vec<Option<Box<dyn OutPort + 'p>>>,
    pub counters: &'c mut Counters,
    pub error: Option<anyhow::Error>,
    pub sent_this_wake: usize,
    pub(super) name: &'c str,
    pub(super) alarm_at: Instant,
    pub(super) alarms_suppressed: u64,
    /// Resume of a restarted source: messages per output still to drop
    /// (already published by the previous instance), and how many were.
    pub(super) resume_skip: [u64; crate::msg::MAX_PORTS],
    pub(super) resume_skipped: [u64; crate::msg::MAX_PORTS],
    /// Apply [`MAX_PER_DATA_S`] (every stage but a source).
    pub(super) throttle: bool,
    pub(super) rate: [RateWindow; crate::msg::MAX_PORTS],
    /// Messages dropped by the throttle, per output.
    pub(super) throttled: [u64; crate::msg::MAX_PORTS],
    throttle_alarm_at: Instant,
}

impl Output for Outputs<'_, '_> {
    #[inline]
    fn publish(&mut self, port: usize, msg: MsgRef<'_>) {
        let Some(slot) = self.ports.get_mut(port) else {
            if self.error.is_none() {
                self.error = Some(anyhow::anyhow!(
                    "stage `{}` published on output {port}, but it has only {} outputs",
                    self.name,
                    self.ports.len()
                ));
            }
            return;
        };
        let Some(p) = slot else {
            return; // unconnected optional port: no-op
        };
        if self.resume_skip[port] > 0 {
            // published before the restart: drop, do not send twice
            self.resume_skip[port] -= 1;
            self.resume_skipped[port] += 1;
            return;
        }
        if msg.kind() != p.kind() {
            if self.error.is_none() {
                self.error = Some(anyhow::anyhow!(
                    "stage `{}` published a {} message on output {port} of kind {}",
                    self.name,
                    msg.kind().name(),
                    p.kind().name()
                ));
            }
            return;
        }
        if self.throttle && over_rate(&mut self.rate[port], msg.header().t_s) {
            self.throttled[port] += 1;
            self.throttle_alarm(port);
            return;
        }
        let kind = p.kind();
        let counters = &mut *self.counters;
        // a send may block on a full consumer: first hand the history of
        // every output to a restarted subscriber (one compare per output
        // when nothing changed), so that a consumer this stage's blocked
        // send waits on, through others, is not kept from it
        for q in self.ports.iter_mut().flatten() {
            q.connect_new_subscribers();
        }
        let Some(Some(p)) = self.ports.get_mut(port) else {
            return;
        };
        match p.send(msg, &mut |h| counters.stamp(port, kind, h)) {
            Ok(n) => {
                let expected = p.expected();
                if !self.counters.on_sent(port, n, expected, false) {
                    self.alarm(port, n, expected);
                }
                self.sent_this_wake += 1;
            }
            Err(e) => {
                if self.error.is_none() {
                    self.error = Some(e);
                }
            }
        }
    }
}

impl<'c, 'p> Outputs<'c, 'p> {
    /// The outputs of stage `name` over `ports`, nothing sent yet.
    pub(super) fn new(
        ports: Vec<Option<Box<dyn OutPort + 'p>>>,
        counters: &'c mut Counters,
        name: &'c str,
    ) -> Self {
        Self {
            ports,
            counters,
            error: None,
            sent_this_wake: 0,
            name,
            alarm_at: Instant::now(),
            alarms_suppressed: 0,
            resume_skip: [0; crate::msg::MAX_PORTS],
            resume_skipped: [0; crate::msg::MAX_PORTS],
            throttle: false,
            rate: [RateWindow::default(); crate::msg::MAX_PORTS],
            throttled: [0; crate::msg::MAX_PORTS],
            throttle_alarm_at: Instant::now(),
        }
    }

    fn throttle_alarm(&mut self, port: usize) {
        // at most once per second: no formatting per dropped message
        let now = Instant::now();
        if now >= self.throttle_alarm_at {
            tracing::warn!(
                stage = self.name,
                port,
                throttled_total = self.throttled[port],
                max_per_data_s = MAX_PER_DATA_S,
                "THROTTLED: the stage publishes faster than its data allows; messages dropped"
            );
            self.throttle_alarm_at = now + Duration::from_secs(1);
        }
    }

    fn alarm(&mut self, port: usize, n: usize, expected: usize) {
        // Logged at most once per second (no formatting on the hot path otherwise).
        let now = Instant::now();
        if now >= self.alarm_at {
            tracing::warn!(
                stage = self.name,
                port,
                recipients = n,
                expected,
                undelivered_total = self.counters.p().out_undelivered[port],
                suppressed = self.alarms_suppressed,
                "ALARM: send reached fewer consumers than expected (undelivered)"
            );
            self.alarm_at = now + Duration::from_secs(1);
            self.alarms_suppressed = 0;
        } else {
            self.alarms_suppressed += 1;
        }
    }

    pub(super) fn connect_new_subscribers(&mut self) {
        for p in self.ports.iter_mut().flatten() {
            p.connect_new_subscribers();
        }
    }

    pub(super) fn notify_all(&mut self) {
        for p in self.ports.iter_mut().flatten() {
            p.notify();
        }
    }

    pub(super) fn send_eos(&mut self, feedback_outputs: &[bool]) -> anyhow::Result<()> {
        for (o, p) in self.ports.iter_mut().enumerate() {
            let Some(p) = p else { continue };
            let feedback = feedback_outputs.get(o).copied().unwrap_or(false);
            let kind = p.kind();
            let counters = &mut *self.counters;
            let msg = crate::with_msg_type!(kind, T => {
                let v = T::default();
                p.send(crate::msg::Message::as_msg_ref(&v), &mut |h| counters.stamp_eos(o, kind, h))?
            });
            // The consumer closing a feedback loop (mech) has ended before
            // this stage could, and may be gone: a shortfall there is
            // expected. The others (a recorder of the channel) need the EOS.
            let expected = if feedback {
                p.expected().min(msg)
            } else {
                p.expected()
            };
            if !self.counters.on_sent(o, msg, expected, true) {
                tracing::warn!(
                    stage = self.name,
                    port = o,
                    recipients = msg,
                    expected,
                    "ALARM: END_OF_STREAM reached fewer consumers than expected (undelivered)"
                );
            }
            p.notify();
        }
        Ok(())
    }
}

/// Count a message at data time `t` into `w`; true when it is over
/// [`MAX_PER_DATA_S`] in its second of data time.
#[inline]
fn over_rate(w: &mut RateWindow, t: f64) -> bool {
    // a new window when t left [t0, t0 + 1 s) (also when time went back)
    if !(t >= w.t0 && t - w.t0 < 1.0) {
        w.t0 = t;
        w.n = 0;
    }
    w.n += 1;
    w.n > MAX_PER_DATA_S
}
