//! The stage loop shared by both transports (notes/iceoryx2-0.10.md):
//!
//! 1. wait for an input event OR the interval tick (10–50 ms), whichever first;
//! 2. consume the pending events;
//! 3. drain every accepting input until it returns nothing;
//! 4. call `on_tick`;
//! 5. publish `Health` about once a second;
//! 6. end only when the stage says it is finished (after the END_OF_STREAM of
//!    its inputs) or on a stop request (signal): then END_OF_STREAM goes out on
//!    every output and a final `Health` (state FINISHED).
//!
//! Silence is never taken as the end of a stream; a watchdog logs it.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::counters::{Counters, Received};
use super::spin::{
    earliest_window, ArrivalPredictor, SpinConfig, SpinPause, SpinTuning, WakeLateness,
};
use crate::msg::{stage_state, Header, Health, MsgKind, MsgRef};
use crate::stages::api::{Output, Role, Stage};

/// One input port of a transport.
pub trait InPort {
    /// Take one message if there is one and hand it to `f`. Ok(false) if empty.
    fn recv_one(&mut self, f: &mut dyn FnMut(MsgRef<'_>)) -> anyhow::Result<bool>;
    /// Is a message waiting? (The spin before a predicted arrival polls
    /// this; it may take the message into the port, the next `recv_one`
    /// hands it on.)
    fn poll(&mut self) -> anyhow::Result<bool>;
}

/// One output port of a transport.
pub trait OutPort {
    fn kind(&self) -> MsgKind;
    /// Send a copy of `msg` after `stamp` fixed its header; returns the number
    /// of internal consumers it reached.
    fn send(
        &mut self,
        msg: MsgRef<'_>,
        stamp: &mut dyn FnMut(&mut Header),
    ) -> anyhow::Result<usize>;
    /// Internal (pipeline) consumers this port should reach.
    fn expected(&self) -> usize;
    /// Wake the consumers (after a batch of sends).
    fn notify(&mut self) {}
    /// Ready handshake (shm): connect our side to every consumer and ask them
    /// to confirm that theirs is attached. No-op where connections exist
    /// before the first send (inproc).
    fn probe_ready(&mut self) -> anyhow::Result<()> {
        Ok(())
    }
}

/// Sink for `Health` messages (the `health` channel, or a test collector).
pub trait HealthPort {
    fn send(&mut self, h: &Health);
}

/// Messages drained from one input per wake before the loop lets the others
/// and `on_tick` run (fairness, bounded latency of health).
const MAX_BATCH: usize = 4096;
/// Messages taken from one input before the next input gets its turn.
const ROUND: usize = 64;
/// A source that published at least this many messages in one wake is
/// called again at once (it has a backlog); otherwise the loop sleeps.
const SOURCE_BACKLOG: usize = 64;

/// How the loop turn that found input data had waited (issue 2: which path
/// makes the latency tail). Counted per turn with data
/// ([`SpinStats::paths`]); [`wake_path`] tells a stage (the bench sink) the
/// path of the turn it is being called in.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WakePath {
    /// Spin off: the plain wait (an input event, or the interval tick).
    Event = 0,
    /// No wait: more work was pending (a backlog, the final pass), or the
    /// data was already there when the wait began.
    Backlog = 1,
    /// Spin on: found by the busy poll inside a spin window.
    SpinHit = 2,
    /// Spin on: came during the sleep before its window (earlier than
    /// predicted by more than the lead), woken by the event.
    Early = 3,
    /// Spin on: came after a window had ended without it (later than the
    /// window, or a skipped sample), woken by the event.
    AfterMiss = 4,
    /// Spin on but paused (contention pause): the plain wait.
    Paused = 5,
    /// Spin on: its window was given up on slow yields (the plain wait), or
    /// ended during a slow yield and the data was there after it.
    Contended = 6,
    /// Spin on: no input predictable (yet): the plain wait.
    NoPrediction = 7,
}

/// Number of [`WakePath`] values.
pub const N_WAKE_PATHS: usize = 8;

impl WakePath {
    pub const ALL: [WakePath; N_WAKE_PATHS] = [
        WakePath::Event,
        WakePath::Backlog,
        WakePath::SpinHit,
        WakePath::Early,
        WakePath::AfterMiss,
        WakePath::Paused,
        WakePath::Contended,
        WakePath::NoPrediction,
    ];

    pub fn name(self) -> &'static str {
        match self {
            WakePath::Event => "event",
            WakePath::Backlog => "backlog",
            WakePath::SpinHit => "spin_hit",
            WakePath::Early => "early",
            WakePath::AfterMiss => "after_miss",
            WakePath::Paused => "paused",
            WakePath::Contended => "contended",
            WakePath::NoPrediction => "no_prediction",
        }
    }

    pub fn from_u8(v: u8) -> WakePath {
        WakePath::ALL
            .get(v as usize)
            .copied()
            .unwrap_or(WakePath::Event)
    }
}

thread_local! {
    static WAKE_PATH: std::cell::Cell<u8> = const { std::cell::Cell::new(WakePath::Event as u8) };
}
static FINAL_SPIN_STATS: std::sync::Mutex<Option<SpinStats>> = std::sync::Mutex::new(None);

/// The [`WakePath`] of the current (or last) loop turn of the stage loop
/// running on this thread (a stage calls it from its callbacks).
pub fn wake_path() -> WakePath {
    WakePath::from_u8(WAKE_PATH.with(|w| w.get()))
}

/// The [`SpinStats`] of the last stage loop of this process that ended (one
/// stage per process under `shm`; under `inproc`, whichever ended last).
pub fn final_spin_stats() -> Option<SpinStats> {
    FINAL_SPIN_STATS.lock().ok().and_then(|g| *g)
}

/// Outputs seen by the stage: stamps headers, counts, remembers errors.
pub struct Outputs<'c, 'p> {
    pub ports: Vec<Option<Box<dyn OutPort + 'p>>>,
    pub counters: &'c mut Counters,
    pub error: Option<anyhow::Error>,
    pub sent_this_wake: usize,
    name: &'c str,
    alarm_at: Instant,
    alarms_suppressed: u64,
    /// Resume of a restarted source: messages per output still to drop
    /// (already published by the previous instance), and how many were.
    resume_skip: [u64; crate::msg::MAX_PORTS],
    resume_skipped: [u64; crate::msg::MAX_PORTS],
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
        let kind = p.kind();
        let counters = &mut *self.counters;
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

impl Outputs<'_, '_> {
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

    fn notify_all(&mut self) {
        for p in self.ports.iter_mut().flatten() {
            p.notify();
        }
    }

    fn send_eos(&mut self, feedback_outputs: &[bool]) -> anyhow::Result<()> {
        for (o, p) in self.ports.iter_mut().enumerate() {
            let Some(p) = p else { continue };
            if feedback_outputs.get(o).copied().unwrap_or(false) {
                continue;
            }
            let kind = p.kind();
            let counters = &mut *self.counters;
            let msg = crate::with_msg_type!(kind, T => {
                let v = T::default();
                p.send(crate::msg::Message::as_msg_ref(&v), &mut |h| counters.stamp_eos(o, kind, h))?
            });
            let expected = p.expected();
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

/// How the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// The stage finished (its inputs ended, or a source ran out).
    Finished,
    /// A stop was requested (signal).
    Stopped,
}

pub struct LoopConfig<'a> {
    pub name: &'a str,
    pub role: Role,
    pub tick: Duration,
    pub health_period: Duration,
    /// Log a warning when no input arrived for this long (watchdog).
    pub silence_warn: Duration,
    pub stop: &'a AtomicBool,
    /// Per output port: true if the port closes a declared feedback loop (the
    /// filter's `correction`). Its consumer (mech) ends on its forward inputs
    /// before this stage can end, so no END_OF_STREAM is sent there: it could
    /// never be delivered, and would count as an undelivered send.
    pub feedback_outputs: Vec<bool>,
    /// Bounded spin before a predicted arrival (`[pipeline] spin_us`,
    /// `spin_lead_us`; `spin.rs`). [`SpinConfig::OFF`]: always the plain wait.
    pub spin: SpinConfig,
}

impl LoopConfig<'_> {
    /// [`LoopConfig::feedback_outputs`] from a stage kind's output ports.
    pub fn feedback_outputs_of(
        spec: &crate::stages::api::StageSpec,
        n_outputs: usize,
    ) -> Vec<bool> {
        (0..n_outputs)
            .map(|o| spec.outputs.get(o).map(|p| p.feedback).unwrap_or(false))
            .collect()
    }
}

/// Run a stage until it finishes or `stop` is set.
///
/// `wait(timeout, precise, accepting)` blocks until an input event or
/// `timeout`, and consumes the pending events; it is called with
/// `Duration::ZERO` when there is more work. With `precise` the timeout must
/// end on time (to the microsecond, the sleep before a spin window): the
/// iceoryx2 WaitSet rounds every timeout up to the next millisecond (epoll).
#[allow(clippy::too_many_arguments)]
pub fn run_loop<'p>(
    cfg: &LoopConfig<'_>,
    stage: &mut dyn Stage,
    inputs: &mut [Option<Box<dyn InPort + 'p>>],
    outputs: Vec<Option<Box<dyn OutPort + 'p>>>,
    counters: &mut Counters,
    health: &mut dyn HealthPort,
    wait: &mut dyn FnMut(Duration, bool, &[bool]) -> anyhow::Result<()>,
) -> anyhow::Result<Ending> {
    let pid = std::process::id();
    let t0 = Instant::now();
    let mut outs = Outputs {
        ports: outputs,
        counters,
        error: None,
        sent_this_wake: 0,
        name: cfg.name,
        alarm_at: Instant::now(),
        alarms_suppressed: 0,
        resume_skip: [0; crate::msg::MAX_PORTS],
        resume_skipped: [0; crate::msg::MAX_PORTS],
    };
    // A restarted source resumes after what its previous instance published
    // (the output sequence numbers it used, persisted in its state file).
    if cfg.role == Role::Source && outs.counters.restarts > 0 && stage.resumable() {
        let next = outs.counters.p().out_next_seq;
        let n = outs.ports.len().min(crate::msg::MAX_PORTS);
        let mut left = next;
        stage.fast_forward(&mut left[..n])?;
        outs.resume_skip[..n].copy_from_slice(&left[..n]);
        for o in 0..n {
            outs.resume_skipped[o] = next[o].saturating_sub(left[o]);
        }
        tracing::warn!(
            stage = cfg.name,
            restarts = outs.counters.restarts,
            already_published = ?&next[..n],
            fast_forwarded = ?&outs.resume_skipped[..n],
            "restarted source: resuming after the messages already published (the stage skips them, or they are regenerated and dropped; none is sent again)"
        );
    }
    let n_in = inputs.len();
    let mut ended = vec![false; n_in];
    for (i, p) in inputs.iter().enumerate() {
        if p.is_none() {
            ended[i] = true;
        }
    }
    let mut accepting = vec![true; n_in];
    let tuning = super::spin::tuning();
    let mut preds = vec![ArrivalPredictor::with_tuning(&tuning); n_in];
    let mut spin_stats = SpinStats::default();
    let mut spin_pause = SpinPause::new();
    let mut wake_late = WakeLateness::new();
    if cfg.spin.enabled() && n_in > 0 {
        precise_timer_slack();
    }
    let mut next_health = Instant::now() + cfg.health_period;
    let mut last_input = Instant::now();
    let mut silence_logged = false;
    let mut busy = false;
    let wall = || {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs_f64())
            .unwrap_or(0.0)
    };
    outs.counters.state = stage_state::RUNNING;
    // On a stop request a source stops at once; any other stage first drains
    // what is queued on its inputs (one last pass), then ends.
    let mut final_pass = false;
    let ending = loop {
        if !final_pass && cfg.stop.load(Ordering::Relaxed) {
            if cfg.role == Role::Source {
                break Ending::Stopped;
            }
            final_pass = true;
        }
        for i in 0..n_in {
            accepting[i] = !ended[i] && stage.accepts(i);
        }
        let path = if busy || final_pass {
            wait(Duration::ZERO, false, &accepting)?;
            WakePath::Backlog
        } else if cfg.spin.enabled() {
            wait_or_spin(
                cfg,
                &tuning,
                t0,
                &preds,
                &accepting,
                inputs,
                wait,
                &mut spin_stats,
                &mut spin_pause,
                &mut wake_late,
            )?
        } else {
            wait(cfg.tick, false, &accepting)?;
            WakePath::Event
        };
        WAKE_PATH.with(|w| w.set(path as u8));
        let woke_s = t0.elapsed().as_secs_f64();
        busy = false;
        outs.sent_this_wake = 0;
        let mut got_any = false;
        // Round-robin in slices of ROUND so that no input runs far ahead of
        // the others (timesync's ordering relies on it), at most MAX_BATCH
        // per input per wake.
        let mut taken = [0usize; crate::msg::MAX_PORTS];
        loop {
            let mut progressed = false;
            for i in 0..n_in {
                let Some(port) = inputs[i].as_mut() else {
                    continue;
                };
                let mut n = 0usize;
                while n < ROUND && !ended[i] && stage.accepts(i) {
                    let mut res: anyhow::Result<()> = Ok(());
                    let got =
                        port.recv_one(&mut |m| match outs.counters.on_receive(i, m.header()) {
                            Received::Data => res = stage.on_message(i, m, &mut outs),
                            Received::EndOfStream => {
                                ended[i] = true;
                                res = stage.on_end_of_stream(i, &mut outs);
                            }
                            Received::Duplicate => {}
                        })?;
                    res?;
                    if let Some(e) = outs.error.take() {
                        return Err(e);
                    }
                    if !got {
                        break;
                    }
                    n += 1;
                }
                if n > 0 {
                    got_any = true;
                    if taken[i] == 0 && cfg.spin.enabled() {
                        if let Some(w) =
                            preds[i].window(woke_s - 0.5 * cfg.spin.budget.as_secs_f64(), &cfg.spin)
                        {
                            spin_stats.residual(woke_s - (w.0 + cfg.spin.lead.as_secs_f64()));
                        }
                        preds[i].on_arrival(woke_s);
                    }
                    taken[i] += n;
                    if n == ROUND && taken[i] < MAX_BATCH {
                        progressed = true;
                    } else if n == ROUND {
                        busy = true;
                    }
                }
            }
            if !progressed {
                break;
            }
        }
        let now_s = t0.elapsed().as_secs_f64();
        stage.on_tick(now_s, &mut outs)?;
        if let Some(e) = outs.error.take() {
            return Err(e);
        }
        if outs.sent_this_wake > 0 {
            outs.notify_all();
            if cfg.role == Role::Source && outs.sent_this_wake >= SOURCE_BACKLOG {
                busy = true; // a source with a backlog: do not sleep
            }
        }
        let now = Instant::now();
        if got_any {
            spin_stats.paths[path as usize] += 1;
            spin_stats.missed_since_data = false;
            last_input = now;
            silence_logged = false;
        } else if n_in > 0
            && !silence_logged
            && now.duration_since(last_input) > cfg.silence_warn
            && ended.iter().any(|e| !e)
        {
            tracing::warn!(
                stage = cfg.name,
                silent_s = now.duration_since(last_input).as_secs_f64(),
                "watchdog: no input (still waiting for END_OF_STREAM)"
            );
            silence_logged = true;
        }
        if now >= next_health {
            let h = outs.counters.health(pid, stage.rejected(), wall());
            health.send(&h);
            next_health = now + cfg.health_period;
        }
        if stage.finished() {
            break Ending::Finished;
        }
        if final_pass {
            break Ending::Stopped;
        }
    };
    outs.counters.state = stage_state::DRAINING;
    outs.send_eos(&cfg.feedback_outputs)?;
    outs.counters.state = stage_state::FINISHED;
    let h = outs.counters.health(pid, stage.rejected(), wall());
    health.send(&h);
    let summary = stage.summary();
    tracing::info!(
        stage = cfg.name,
        ending = ?ending,
        msgs_in = outs.counters.total_in(),
        msgs_out = outs.counters.total_out(),
        gaps = outs.counters.total_gaps(),
        undelivered = outs.counters.total_undelivered(),
        resume_skipped = outs.resume_skipped.iter().sum::<u64>(),
        spin_windows = spin_stats.windows,
        spin_caught = spin_stats.caught,
        spin_contended = spin_stats.contended,
        spin_missed = spin_stats.missed,
        spin_pauses = spin_stats.pauses,
        spin_slow_yields = spin_stats.slow_yields,
        spin_host_stalls = spin_stats.host_stalls,
        spin_wake_margin_us_max = spin_stats.wake_margin_max_s * 1e6,
        spin_wake_late_p98_us = wake_late.quantile_s(0.98) * 1e6,
        spin_s = spin_stats.spin_s,
        spin_residual_hist_50us = ?spin_stats.hist,
        wake_paths = ?spin_stats.path_counts(),
        wall_s = t0.elapsed().as_secs_f64(),
        summary = summary.as_str(),
        "stage finished"
    );
    let _ = outs.notify_all();
    if let Ok(mut g) = FINAL_SPIN_STATS.lock() {
        *g = Some(spin_stats);
    }
    Ok(ending)
}

/// What the spin before predicted arrivals did (logged at the end;
/// [`final_spin_stats`]).
#[derive(Debug, Default, Clone, Copy)]
pub struct SpinStats {
    /// Spin windows entered.
    pub windows: u64,
    /// Of those, the ones in which input data arrived.
    pub caught: u64,
    /// Of those, the ones that ended without data.
    pub missed: u64,
    /// Time spent spinning (s, wall: includes time yielded to others).
    pub spin_s: f64,
    /// Windows given up on slow yields ([`SpinTuning::slow_per_window`]).
    pub contended: u64,
    /// Polls (a yield, or with [`SpinTuning::yield_every`] any poll) slower
    /// than [`SpinTuning::slow_yield`] during which another guest task ran
    /// (all slow polls without [`SpinTuning::guest_only`]).
    pub slow_yields: u64,
    /// With [`SpinTuning::guest_only`]: slow polls without a switch to
    /// another guest task (the host stole the vCPU); not contention.
    pub host_stalls: u64,
    /// Largest wake-up margin used before a window (s,
    /// [`SpinTuning::wake_margin`]).
    pub wake_margin_max_s: f64,
    /// Contention pauses started ([`SpinPause`]).
    pub pauses: u64,
    /// Arrival minus predicted arrival, 50 µs bins from -500 µs (first and
    /// last bin: beyond).
    pub hist: [u32; 22],
    /// Loop turns that found input data, by [`WakePath`].
    pub paths: [u64; N_WAKE_PATHS],
    /// A window ended without data since the last turn with data.
    pub missed_since_data: bool,
}

impl SpinStats {
    fn residual(&mut self, r_s: f64) {
        let b = ((r_s * 1e6 + 500.0) / 50.0).floor() + 1.0;
        self.hist[b.clamp(0.0, 21.0) as usize] += 1;
    }

    /// `(path name, turns)` for every path that occurred.
    pub fn path_counts(&self) -> Vec<(&'static str, u64)> {
        WakePath::ALL
            .iter()
            .filter(|p| self.paths[**p as usize] > 0)
            .map(|p| (p.name(), self.paths[*p as usize]))
            .collect()
    }
}

/// Is a message waiting on any accepting input?
fn any_waiting(
    inputs: &mut [Option<Box<dyn InPort + '_>>],
    accepting: &[bool],
) -> anyhow::Result<bool> {
    for (p, &a) in inputs.iter_mut().zip(accepting) {
        if let (true, Some(p)) = (a, p.as_mut()) {
            if p.poll()? {
                return Ok(true);
            }
        }
    }
    Ok(false)
}

/// The wait of one loop turn with the spin on: like `wait(tick)` (returns on
/// input data, on the tick, or on a stop request, having consumed the
/// pending events), but when an accepting input's next arrival is predicted
/// (`spin.rs`), it sleeps only until `spin.lead` before it and then
/// busy-polls the inputs (yielding the core between polls) for at most
/// `spin.budget`; a window that passes
/// without data falls back to the plain wait (until the next window, at
/// most until the tick). Returns the path by which data (if any) came.
#[allow(clippy::too_many_arguments)]
fn wait_or_spin(
    cfg: &LoopConfig<'_>,
    tuning: &SpinTuning,
    t0: Instant,
    preds: &[ArrivalPredictor],
    accepting: &[bool],
    inputs: &mut [Option<Box<dyn InPort + '_>>],
    wait: &mut dyn FnMut(Duration, bool, &[bool]) -> anyhow::Result<()>,
    stats: &mut SpinStats,
    pause: &mut SpinPause,
    wake_late: &mut WakeLateness,
) -> anyhow::Result<WakePath> {
    let tick_end = Instant::now() + cfg.tick;
    if pause.paused(Instant::now()) {
        wait(cfg.tick, false, accepting)?;
        return Ok(WakePath::Paused);
    }
    // What data found at the top of the loop came by: nothing slept yet.
    let mut slept = WakePath::Backlog;
    loop {
        if any_waiting(inputs, accepting)? {
            wait(Duration::ZERO, false, accepting)?;
            return Ok(slept);
        }
        let now = Instant::now();
        if now >= tick_end || cfg.stop.load(Ordering::Relaxed) {
            wait(Duration::ZERO, false, accepting)?;
            return Ok(slept);
        }
        let sleeping = if stats.missed_since_data {
            WakePath::AfterMiss
        } else {
            WakePath::Early
        };
        let now_s = now.duration_since(t0).as_secs_f64();
        let Some((start_s, end_s)) = earliest_window(preds, accepting, now_s, &cfg.spin) else {
            wait(tick_end - now, false, accepting)?;
            return Ok(if stats.missed_since_data {
                WakePath::AfterMiss
            } else {
                WakePath::NoPrediction
            });
        };
        // End the sleep early by this thread's recent timer lateness, so
        // that the poll runs when the window opens (the time in between is
        // polled as part of the window).
        let margin_s = if tuning.wake_margin {
            wake_late.margin_s(0.5 * cfg.spin.budget.as_secs_f64())
        } else {
            0.0
        };
        let target_s = start_s - margin_s;
        if now_s < target_s {
            let to_target = Duration::from_secs_f64(target_s - now_s);
            let timed = to_target < tick_end - now;
            wait(to_target.min(tick_end - now), true, accepting)?;
            if tuning.wake_margin && timed {
                // a sleep that ended by its timeout (not an event): how late
                let late_s = t0.elapsed().as_secs_f64() - target_s;
                if late_s >= 0.0 {
                    wake_late.record(late_s);
                }
            }
            slept = sleeping;
            continue;
        }
        stats.windows += 1;
        stats.wake_margin_max_s = stats.wake_margin_max_s.max(margin_s);
        let end = t0 + Duration::from_secs_f64(end_s);
        let mut caught = false;
        let mut slow = 0u32;
        let mut t = now;
        let mut last_yield = now;
        let mut switches = if tuning.guest_only {
            involuntary_switches()
        } else {
            -1
        };
        while t < end && !cfg.stop.load(Ordering::Relaxed) {
            if any_waiting(inputs, accepting)? {
                caught = true;
                break;
            }
            // Give the core away if anything else is runnable on it (on a
            // saturated machine that is often the producer we wait for: a
            // pure spin delays its wake-up until the window ends); on an
            // idle core sched_yield returns at once and this stays a busy
            // poll. With `yield_every` only that often: the polls between
            // are syscall-free (a syscall is expensive on this nested VM).
            core::hint::spin_loop();
            let y0 = Instant::now();
            if y0.duration_since(last_yield) >= tuning.yield_every {
                std::thread::yield_now();
                last_yield = y0;
            }
            let prev = if tuning.yield_every.is_zero() { y0 } else { t };
            t = Instant::now();
            if t.duration_since(prev) > tuning.slow_yield {
                if tuning.guest_only {
                    let now_switches = involuntary_switches();
                    let guest = super::spin::guest_contention(switches, now_switches);
                    switches = now_switches;
                    if !guest {
                        // the host stole the vCPU (no other guest task ran):
                        // sleeping would not have helped; keep polling
                        stats.host_stalls += 1;
                        continue;
                    }
                }
                // Another task ran on the core, or the host preempted the
                // vCPU. A contended core: a yielding spinner comes back only
                // after the others' time slices (ms), later than a sleeper
                // woken by the event would. A rare hiccup (idle machine) is
                // not worth a pause; the first slow yield of a window marks
                // it disturbed, and `windows_to_pause` disturbed windows
                // within 1 s of each other (default 3) pause the spin; a
                // second slow yield in one window gives that window up
                // (sleep instead).
                stats.slow_yields += 1;
                slow += 1;
                let pausing = slow == 1 && pause.window_disturbed(t, tuning.windows_to_pause);
                if pausing {
                    stats.pauses += 1;
                }
                if pausing || slow >= tuning.slow_per_window.max(1) {
                    stats.contended += 1;
                    stats.spin_s += t.duration_since(now).as_secs_f64();
                    if any_waiting(inputs, accepting)? {
                        wait(Duration::ZERO, false, accepting)?;
                    } else {
                        wait(tick_end.saturating_duration_since(t), false, accepting)?;
                    }
                    return Ok(WakePath::Contended);
                }
            }
        }
        stats.spin_s += t.duration_since(now).as_secs_f64();
        if caught {
            stats.caught += 1;
            wait(Duration::ZERO, false, accepting)?;
            return Ok(WakePath::SpinHit);
        }
        // nothing in this window: the next one is a period on (or none)
        stats.missed += 1;
        stats.missed_since_data = true;
        // data found right after a window whose (one) slow yield ran past
        // its end came late because of that yield
        slept = if slow > 0 {
            WakePath::Contended
        } else {
            WakePath::AfterMiss
        };
    }
}

/// This thread's involuntary context switches so far (another task was run
/// on its CPU while it was runnable; a `sched_yield` that switched counts
/// too), or -1 where unknown.
fn involuntary_switches() -> i64 {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: getrusage(RUSAGE_THREAD) into a zeroed local.
        let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
        if unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut ru) } == 0 {
            return ru.ru_nivcsw as i64;
        }
    }
    -1
}

/// With the spin on, the timed sleep before a window should end on time:
/// Linux delays timer wake-ups of normal threads by up to their timer slack
/// (50 µs by default); 1 µs for this thread.
fn precise_timer_slack() {
    #[cfg(target_os = "linux")]
    // SAFETY: prctl(PR_SET_TIMERSLACK) only changes this thread's timer slack.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 1000 as libc::c_ulong);
    }
}
