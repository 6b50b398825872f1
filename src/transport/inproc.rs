//! `inproc` transport: every stage a thread of one process, channels over
//! crossbeam. The same stage code and the same loop ([`super::driver`]) as
//! `shm`; each consumer has its own bounded queue (`buffer`), and a per-stage
//! doorbell (bounded(1) channel) plays the role of the iceoryx2 event.
//!
//! Overflow: `block` waits up to `block_timeout_ms` (then counts undelivered),
//! `drop_newest` drops the new sample for a full consumer, `drop_oldest`
//! removes that consumer's oldest sample first.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crossbeam::channel::{
    bounded, Receiver, RecvTimeoutError, SendTimeoutError, Sender, TrySendError,
};

use super::counters::Counters;
use super::driver::{self, Ending, HealthPort, InPort, LoopConfig, OutPort};
use crate::msg::Message;
use crate::msg::{Header, Health, MsgKind, MsgRef};
use crate::pipeline::model::StageReport;
use crate::pipeline::model::{Overflow, Pipeline};
use crate::stages::api::Role;

struct Consumer<T> {
    tx: Sender<T>,
    rx: Receiver<T>,
    bell: Sender<()>,
}

struct InprocOut<T> {
    consumers: Vec<Consumer<T>>,
    overflow: Overflow,
    timeout: Duration,
    stop: Arc<AtomicBool>,
}

impl<T: Message> OutPort for InprocOut<T> {
    fn kind(&self) -> MsgKind {
        T::KIND
    }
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
        // END_OF_STREAM is never dropped nor timed out: a consumer that
        // missed it would wait forever. It waits for room until delivered or
        // the pipeline stops (a failed consumer stops the pipeline).
        let eos = v.header().flags & crate::msg::flags::END_OF_STREAM != 0;
        let (overflow, timeout) = if eos {
            (Overflow::Block, Duration::MAX)
        } else {
            (self.overflow, self.timeout)
        };
        let mut n = 0;
        for c in &self.consumers {
            let ok = match overflow {
                Overflow::Block => {
                    // wait in slices so a stop request is honoured; once
                    // stopped, a full channel is not waited on at all (its
                    // consumer may be gone: the producer's own `rx` clone
                    // keeps the channel connected)
                    let t0 = Instant::now();
                    let mut item = v;
                    loop {
                        if self.stop.load(Ordering::Relaxed) {
                            break c.tx.try_send(item).is_ok();
                        }
                        match c.tx.send_timeout(item, Duration::from_millis(20)) {
                            Ok(()) => break true,
                            Err(SendTimeoutError::Timeout(x)) => {
                                if t0.elapsed() >= timeout || self.stop.load(Ordering::Relaxed) {
                                    break false;
                                }
                                let _ = c.bell.try_send(());
                                item = x;
                            }
                            Err(SendTimeoutError::Disconnected(_)) => break false,
                        }
                    }
                }
                Overflow::DropNewest => c.tx.try_send(v).is_ok(),
                Overflow::DropOldest => loop {
                    match c.tx.try_send(v) {
                        Ok(()) => break true,
                        Err(TrySendError::Full(_)) => {
                            let _ = c.rx.try_recv();
                        }
                        Err(TrySendError::Disconnected(_)) => break false,
                    }
                },
            };
            if ok {
                n += 1;
            }
        }
        Ok(n)
    }
    fn expected(&self) -> usize {
        self.consumers.len()
    }
    fn notify(&mut self) {
        for c in &self.consumers {
            let _ = c.bell.try_send(());
        }
    }
}

struct InprocIn<T> {
    rx: Receiver<T>,
}

impl<T: Message> InPort for InprocIn<T> {
    fn recv_one(&mut self, f: &mut dyn FnMut(MsgRef<'_>)) -> anyhow::Result<bool> {
        match self.rx.try_recv() {
            Ok(v) => {
                f(v.as_msg_ref());
                Ok(true)
            }
            Err(_) => Ok(false),
        }
    }
    fn poll(&mut self) -> anyhow::Result<bool> {
        Ok(!self.rx.is_empty())
    }
}

struct CollectHealth {
    slot: usize,
    all: Arc<Mutex<Vec<Option<Health>>>>,
}

impl HealthPort for CollectHealth {
    fn send(&mut self, h: &Health) {
        if let Ok(mut v) = self.all.lock() {
            v[self.slot] = Some(*h);
        }
    }
}

type InBox = Box<dyn InPort + Send>;
type OutBox = Box<dyn OutPort + Send>;

/// Run the whole pipeline as threads. `stop` (e.g. set by a signal) stops the
/// sources first; the others drain through END_OF_STREAM, and are stopped
/// after `drain_timeout` if they do not.
pub fn run_pipeline(
    p: &Pipeline,
    out_dir: &std::path::Path,
    stop: &AtomicBool,
    drain_timeout: Duration,
) -> anyhow::Result<Vec<StageReport>> {
    let n = p.stages.len();
    let stop_sources = Arc::new(AtomicBool::new(false));
    let stop_all = Arc::new(AtomicBool::new(false));
    let bells: Vec<(Sender<()>, Receiver<()>)> = (0..n).map(|_| bounded(1)).collect();
    let mut ins: Vec<Vec<Option<InBox>>> = p
        .stages
        .iter()
        .map(|s| s.inputs.iter().map(|_| None).collect())
        .collect();
    let mut outs: Vec<Vec<Option<OutBox>>> = p
        .stages
        .iter()
        .map(|s| s.outputs.iter().map(|_| None).collect())
        .collect();
    for ch in p.channels.values() {
        let (ps, po) = ch.publisher;
        crate::with_msg_type!(ch.kind, T => {
            let mut consumers = Vec::new();
            for &(cs, cp) in &ch.consumers {
                let (tx, rx) = bounded::<T>(ch.buffer);
                ins[cs][cp] = Some(Box::new(InprocIn::<T> { rx: rx.clone() }) as InBox);
                consumers.push(Consumer { tx, rx, bell: bells[cs].0.clone() });
            }
            outs[ps][po] = Some(Box::new(InprocOut::<T> {
                consumers,
                overflow: ch.overflow,
                timeout: Duration::from_millis(ch.block_timeout_ms),
                stop: stop_all.clone(),
            }) as OutBox);
        });
    }
    let health = Arc::new(Mutex::new(vec![None; n]));
    let mut handles = Vec::new();
    for (si, st) in p.stages.iter().enumerate() {
        let ctx = p.context(si, out_dir, 0);
        let stage = crate::stages::build(&st.kind, &st.settings, &ctx).map_err(|e| {
            let (line, key, msg) = p.describe_build_error(si, &e);
            anyhow::anyhow!("{}:{line}: `{key}`: {msg}", p.path.display())
        })?;
        let inputs = std::mem::take(&mut ins[si]);
        let outputs = std::mem::take(&mut outs[si]);
        let bell = bells[si].1.clone();
        let stop_flag = if st.role == Role::Source {
            stop_sources.clone()
        } else {
            stop_all.clone()
        };
        let name = st.name.clone();
        let kind = st.kind.clone();
        let role = st.role;
        let feedback_outputs = LoopConfig::feedback_outputs_of(&st.spec, st.outputs.len());
        let tick = Duration::from_millis(p.tick_ms);
        let health_period = Duration::from_millis(p.health_ms);
        let spin = p.spin_config();
        let hp = CollectHealth {
            slot: si,
            all: health.clone(),
        };
        let h = std::thread::Builder::new()
            .name(format!("stage-{name}"))
            .spawn(move || -> anyhow::Result<StageReport> {
                let mut stage = stage;
                let t0 = Instant::now();
                let mut inputs: Vec<Option<Box<dyn InPort>>> = inputs
                    .into_iter()
                    .map(|x| x.map(|b| b as Box<dyn InPort>))
                    .collect();
                let outputs: Vec<Option<Box<dyn OutPort>>> = outputs
                    .into_iter()
                    .map(|x| x.map(|b| b as Box<dyn OutPort>))
                    .collect();
                let mut counters = Counters::in_memory(&name, inputs.len(), outputs.len());
                let mut hp = hp;
                let cfg = LoopConfig {
                    name: &name,
                    role,
                    tick,
                    health_period,
                    silence_warn: Duration::from_secs(10),
                    stop: &stop_flag,
                    feedback_outputs,
                    spin,
                };
                // recv_timeout is precise to the microsecond: `precise` needs nothing more
                let mut wait =
                    |timeout: Duration, _precise: bool, _acc: &[bool]| -> anyhow::Result<()> {
                        if timeout.is_zero() {
                            let _ = bell.try_recv();
                        } else {
                            match bell.recv_timeout(timeout) {
                                Ok(()) | Err(RecvTimeoutError::Timeout) => {}
                                Err(RecvTimeoutError::Disconnected) => {}
                            }
                        }
                        Ok(())
                    };
                tracing::info!(
                    stage = name.as_str(),
                    kind = kind.as_str(),
                    "stage start (inproc thread)"
                );
                let ending = driver::run_loop(
                    &cfg,
                    stage.as_mut(),
                    &mut inputs,
                    outputs,
                    &mut counters,
                    &mut hp,
                    &mut wait,
                )?;
                drop(stage);
                Ok(StageReport {
                    name: name.clone(),
                    kind,
                    pid: std::process::id(),
                    msgs_in: counters.total_in(),
                    msgs_out: counters.total_out(),
                    gaps: counters.total_gaps(),
                    undelivered: counters.total_undelivered(),
                    missed: 0,
                    rejected: 0,
                    restarts: 0,
                    wall_s: t0.elapsed().as_secs_f64(),
                    ending: match ending {
                        Ending::Finished => "finished".into(),
                        Ending::Stopped => "stopped".into(),
                    },
                })
            })?;
        handles.push(h);
    }
    // Watch: signal -> stop the sources; then give the rest time to drain.
    // A stage that fails (error or panic) is joined at once and stops the
    // whole pipeline: its consumers would otherwise wait for an
    // END_OF_STREAM that never comes, and its producers block on a full
    // channel. (The shm supervisor restarts a failed process instead; a
    // thread has no separate state to restart from.)
    let mut handles: Vec<Option<_>> = handles.into_iter().map(Some).collect();
    let mut results: Vec<Option<Result<StageReport, String>>> = (0..n).map(|_| None).collect();
    let mut stop_seen: Option<Instant> = None;
    let mut failed_at: Option<Instant> = None;
    while handles.iter().any(Option::is_some) {
        for si in 0..n {
            if !handles[si].as_ref().is_some_and(|h| h.is_finished()) {
                continue;
            }
            let h = handles[si].take().expect("checked above");
            let r = match h.join() {
                Ok(Ok(r)) => Ok(r),
                Ok(Err(e)) => Err(format!("stage `{}`: {e:#}", p.stages[si].name)),
                Err(_) => Err(format!("stage `{}` panicked", p.stages[si].name)),
            };
            if let Err(e) = &r {
                tracing::error!(
                    stage = p.stages[si].name.as_str(),
                    error = e.as_str(),
                    "stage failed: stopping the pipeline"
                );
                failed_at.get_or_insert_with(Instant::now);
                stop_sources.store(true, Ordering::Relaxed);
                stop_all.store(true, Ordering::Relaxed);
            }
            results[si] = Some(r);
        }
        if stop.load(Ordering::Relaxed) && stop_seen.is_none() {
            tracing::info!("stop requested: stopping sources, draining downstream");
            stop_sources.store(true, Ordering::Relaxed);
            stop_seen = Some(Instant::now());
        }
        if let Some(t) = stop_seen {
            if t.elapsed() > drain_timeout {
                stop_all.store(true, Ordering::Relaxed);
            }
        }
        if failed_at.is_some_and(|t| t.elapsed() > drain_timeout) {
            // a stage that does not even stop on the stop flag: give up on it
            for (si, h) in handles.iter_mut().enumerate() {
                if h.take().is_some() {
                    results[si] = Some(Err(format!(
                        "stage `{}` did not stop within {:?} after a failure",
                        p.stages[si].name, drain_timeout
                    )));
                }
            }
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut reports = Vec::new();
    let mut errors = Vec::new();
    for (si, r) in results.into_iter().enumerate() {
        match r.expect("every stage joined or given up") {
            Ok(mut r) => {
                if let Some(hh) = health.lock().ok().and_then(|v| v[si]) {
                    r.rejected = hh.rejected;
                }
                reports.push(r)
            }
            Err(e) => errors.push(e),
        }
    }
    if !errors.is_empty() {
        anyhow::bail!("{}", errors.join("; "));
    }
    Ok(reports)
}
