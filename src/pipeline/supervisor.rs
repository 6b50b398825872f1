//! `railnav run PIPELINE [--out DIR]`: the supervisor.
//!
//! - validates the whole pipeline file (graph and every stage's settings);
//! - `transport = "inproc"`: runs every stage as a thread (no processes);
//! - `transport = "shm"`: cleans up dead iceoryx2 nodes, spawns every stage as
//!   `railnav stage NAME --pipeline FILE --out DIR` in its own process group,
//!   sinks first and sources last, each reporting READY on `health` before the
//!   next starts; then watches exit codes and heartbeats (`Health`), restarts a
//!   crashed (or hung) stage with exponential backoff after removing its dead
//!   node, and gives up (exit non-zero, with the reason) when a stage exceeds
//!   `max_restarts`;
//! - on SIGINT/SIGTERM: SIGTERM to the sources first; END_OF_STREAM then
//!   drains every stage downstream; stragglers get SIGTERM, then SIGKILL;
//!   exit 0;
//! - at the end prints a per-stage summary and writes `<out>/summary.json`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;

use super::file::{Pipeline, TransportKind};
use super::summary::{self, StageReport};
use crate::msg::{stage_state, Health};
use crate::stages::api::Role;
use crate::transport::counters::stage_name;
use crate::transport::shm;

/// Result of a supervised run.
#[derive(Debug)]
pub struct RunOutcome {
    pub ok: bool,
    pub reason: Option<String>,
    pub reports: Vec<StageReport>,
}

#[derive(Debug, Clone)]
pub struct RunOptions {
    pub out_dir: PathBuf,
    /// Wait for END_OF_STREAM to drain after a stop, before SIGTERM.
    pub drain_timeout: Duration,
    /// A stage is considered hung after this long without a heartbeat.
    pub hung_timeout: Duration,
    /// The `railnav` executable to spawn stages with.
    pub exe: PathBuf,
}

impl RunOptions {
    pub fn new(out_dir: PathBuf) -> anyhow::Result<Self> {
        Ok(Self {
            out_dir,
            drain_timeout: Duration::from_secs(15),
            hung_timeout: Duration::from_secs(20),
            exe: std::env::current_exe()?,
        })
    }
}

/// Set by SIGINT/SIGTERM in the supervisor.
fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, flag.clone())?;
    }
    Ok(flag)
}

/// `railnav run`: the whole run, printing the summary. Returns the process exit code.
pub fn run_cli(path: &Path, out: Option<PathBuf>) -> anyhow::Result<i32> {
    shm::quiet_iceoryx2_log();
    let p0 = Pipeline::load(path, false).map_err(anyhow::Error::new)?;
    let out_dir = out.unwrap_or_else(|| PathBuf::from("out").join(&p0.name));
    std::fs::create_dir_all(&out_dir).map_err(|e| anyhow::anyhow!("{}: {e}", out_dir.display()))?;
    let text = std::fs::read_to_string(path)?;
    let p = Pipeline::parse(path, &text, true, Some(&out_dir)).map_err(anyhow::Error::new)?;
    let stop = stop_flag()?;
    let opts = RunOptions::new(out_dir.clone())?;
    let t0 = Instant::now();
    let outcome = run(&p, &opts, &stop)?;
    let transport = match p.transport {
        TransportKind::Shm => "shm",
        TransportKind::Inproc => "inproc",
    };
    summary::write_json(&out_dir, &p.name, transport, &outcome.reports, outcome.ok)?;
    println!(
        "pipeline `{}` ({transport}) {} in {:.2} s; outputs in {}",
        p.name,
        if outcome.ok { "finished" } else { "FAILED" },
        t0.elapsed().as_secs_f64(),
        out_dir.display()
    );
    print!("{}", summary::table(&outcome.reports));
    if let Some(r) = &outcome.reason {
        eprintln!("railnav: error: {r}");
    }
    Ok(if outcome.ok { 0 } else { 1 })
}

/// Run a validated pipeline until it ends, is stopped, or fails.
pub fn run(p: &Pipeline, opts: &RunOptions, stop: &AtomicBool) -> anyhow::Result<RunOutcome> {
    match p.transport {
        TransportKind::Inproc => {
            let reports =
                crate::transport::inproc::run_pipeline(p, &opts.out_dir, stop, opts.drain_timeout)?;
            Ok(RunOutcome {
                ok: true,
                reason: None,
                reports,
            })
        }
        TransportKind::Shm => Supervisor::new(p, opts)?.run(stop),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    NotStarted,
    Starting,
    Running,
    /// Crashed; restart at the given time.
    RestartAt(Instant),
    Done,
    Failed,
}

struct Slot {
    child: Option<Child>,
    state: State,
    restarts: u32,
    started: Option<Instant>,
    first_start: Option<Instant>,
    ended: Option<Instant>,
    last_health: Option<Health>,
    last_seen: Instant,
    silent_warned: bool,
    pids: Vec<u32>,
    term_sent: Option<Instant>,
    /// When all upstream stages of this stage had finished.
    upstream_done_at: Option<Instant>,
    /// received + published + gaps of the last health, and when it last changed.
    progress: u64,
    progress_at: Instant,
    exit: String,
}

struct Supervisor<'a> {
    p: &'a Pipeline,
    opts: &'a RunOptions,
    node: Node<ipc::Service>,
    health: iceoryx2::port::subscriber::Subscriber<ipc::Service, Health, ()>,
    _health_ch: shm::ShmChannel<Health>,
    slots: Vec<Slot>,
}

impl<'a> Supervisor<'a> {
    fn new(p: &'a Pipeline, opts: &'a RunOptions) -> anyhow::Result<Self> {
        let (removed, failed) = shm::cleanup_dead_nodes();
        if removed + failed > 0 {
            tracing::info!(
                removed,
                failed,
                "cleaned up dead iceoryx2 nodes before start"
            );
        }
        let running = shm::alive_nodes_with_prefix(&format!("railnav.{}.", p.name));
        if let Some((node, pid)) = running.first() {
            anyhow::bail!(
                "pipeline `{}` is already running (iceoryx2 node `{node}`, pid {pid}); stop it first or rename the pipeline",
                p.name
            );
        }
        let rd = shm::run_dir(&p.name);
        let _ = std::fs::remove_dir_all(&rd);
        std::fs::create_dir_all(&rd).map_err(|e| anyhow::anyhow!("{}: {e}", rd.display()))?;
        let node = shm::create_node(&shm::node_name(&p.name, "supervisor"))?;
        let ch = shm::open_channel::<Health>(&node, &shm::ChannelDesc::health(p))?;
        let health = ch
            .pubsub
            .subscriber_builder()
            .buffer_size(shm::HEALTH_BUFFER)
            .create()
            .map_err(|e| anyhow::anyhow!("health subscriber: {e:?}"))?;
        let _ = health.receive();
        let now = Instant::now();
        let slots = p
            .stages
            .iter()
            .map(|_| Slot {
                child: None,
                state: State::NotStarted,
                restarts: 0,
                started: None,
                first_start: None,
                ended: None,
                last_health: None,
                last_seen: now,
                silent_warned: false,
                pids: Vec::new(),
                term_sent: None,
                upstream_done_at: None,
                progress: 0,
                progress_at: now,
                exit: String::new(),
            })
            .collect();
        Ok(Self {
            p,
            opts,
            node,
            health,
            _health_ch: ch,
            slots,
        })
    }

    fn spawn(&mut self, i: usize) -> anyhow::Result<()> {
        use std::os::unix::process::CommandExt;
        let st = &self.p.stages[i];
        let slot = &mut self.slots[i];
        let mut cmd = Command::new(&self.opts.exe);
        cmd.arg("stage")
            .arg(&st.name)
            .arg("--pipeline")
            .arg(&self.p.path)
            .arg("--out")
            .arg(&self.opts.out_dir)
            .arg("--restarts")
            .arg(slot.restarts.to_string())
            .process_group(0);
        let child = cmd.spawn().map_err(|e| {
            anyhow::anyhow!(
                "cannot spawn stage `{}` ({}): {e}",
                st.name,
                self.opts.exe.display()
            )
        })?;
        let pid = child.id();
        tracing::info!(
            stage = st.name.as_str(),
            kind = st.kind.as_str(),
            pid,
            restarts = slot.restarts,
            "stage start"
        );
        slot.pids.push(pid);
        slot.child = Some(child);
        slot.state = State::Starting;
        let now = Instant::now();
        slot.started = Some(now);
        slot.first_start.get_or_insert(now);
        slot.last_seen = now;
        slot.progress_at = now;
        slot.silent_warned = false;
        Ok(())
    }

    fn drain_health(&mut self) {
        loop {
            match self.health.receive() {
                Ok(Some(s)) => {
                    let h = *s.payload();
                    let name = stage_name(&h);
                    if let Some(i) = self.p.stage_index(&name) {
                        let slot = &mut self.slots[i];
                        let pid_ok = slot
                            .child
                            .as_ref()
                            .map(|c| c.id() == h.pid)
                            .unwrap_or(false)
                            || slot.pids.last() == Some(&h.pid);
                        if pid_ok {
                            let progress = h.received.iter().sum::<u64>()
                                + h.published.iter().sum::<u64>()
                                + h.gap_msgs.iter().sum::<u64>();
                            if progress != slot.progress {
                                slot.progress = progress;
                                slot.progress_at = Instant::now();
                            }
                            slot.last_health = Some(h);
                            slot.last_seen = Instant::now();
                            if slot.state == State::Starting && h.state >= stage_state::READY {
                                slot.state = State::Running;
                            }
                        }
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!(error = ?e, "health receive failed");
                    break;
                }
            }
        }
    }

    /// Reap exited children; returns Some(reason) when the run must fail.
    fn reap(&mut self, stopping: bool) -> Option<String> {
        let now = Instant::now();
        for i in 0..self.slots.len() {
            let name = self.p.stages[i].name.clone();
            let slot = &mut self.slots[i];
            let Some(child) = slot.child.as_mut() else {
                continue;
            };
            let status = match child.try_wait() {
                Ok(Some(s)) => s,
                Ok(None) => continue,
                Err(e) => {
                    tracing::warn!(stage = name.as_str(), error = %e, "wait failed");
                    continue;
                }
            };
            let pid = child.id();
            slot.child = None;
            if status.success() {
                tracing::info!(stage = name.as_str(), pid, "stage stop (exit 0)");
                slot.state = State::Done;
                slot.ended = Some(now);
                slot.exit = "finished".into();
                continue;
            }
            let why = match (
                status.code(),
                std::os::unix::process::ExitStatusExt::signal(&status),
            ) {
                (Some(c), _) => format!("exit code {c}"),
                (None, Some(s)) => format!("killed by signal {s}"),
                _ => "unknown exit".into(),
            };
            if stopping {
                tracing::info!(
                    stage = name.as_str(),
                    pid,
                    reason = why.as_str(),
                    "stage stop during shutdown"
                );
                slot.state = State::Done;
                slot.ended = Some(now);
                slot.exit = format!("stopped ({why})");
                continue;
            }
            let (removed, _) = shm::cleanup_dead_nodes();
            if slot.restarts >= self.p.max_restarts {
                tracing::error!(
                    stage = name.as_str(),
                    pid,
                    reason = why.as_str(),
                    restarts = slot.restarts,
                    "stage failed: restart budget exhausted"
                );
                slot.state = State::Failed;
                slot.ended = Some(now);
                slot.exit = format!("failed: {why}");
                return Some(format!(
                    "stage `{name}` cannot be kept alive: {why} after {} restart(s) (max_restarts = {})",
                    slot.restarts, self.p.max_restarts
                ));
            }
            let backoff = Duration::from_millis(
                self.p
                    .restart_backoff_ms
                    .saturating_mul(1 << slot.restarts.min(10)),
            );
            tracing::warn!(
                stage = name.as_str(),
                pid,
                reason = why.as_str(),
                dead_nodes_removed = removed,
                backoff_ms = backoff.as_millis() as u64,
                "stage crashed; restart scheduled"
            );
            slot.restarts += 1;
            slot.state = State::RestartAt(now + backoff);
        }
        None
    }

    fn signal(&self, i: usize, sig: i32) {
        if let Some(c) = &self.slots[i].child {
            // SAFETY: plain kill(2) on our own child's pid.
            unsafe {
                libc::kill(c.id() as i32, sig);
            }
        }
    }

    fn kill_all(&mut self) {
        for i in 0..self.slots.len() {
            self.signal(i, libc::SIGKILL);
            if let Some(c) = self.slots[i].child.as_mut() {
                let _ = c.wait();
            }
            self.slots[i].child = None;
        }
        shm::cleanup_dead_nodes();
    }

    fn run(mut self, stop: &AtomicBool) -> anyhow::Result<RunOutcome> {
        let order = self.p.start_order();
        let mut failure: Option<String> = None;
        // Start: sinks first, each READY before the next.
        'start: for &i in &order {
            self.spawn(i)?;
            let deadline = Instant::now() + Duration::from_secs(30);
            loop {
                self.drain_health();
                if let Some(r) = self.reap(false) {
                    failure = Some(r);
                    break 'start;
                }
                match self.slots[i].state {
                    State::Running | State::Done => break,
                    State::RestartAt(t) => {
                        if Instant::now() >= t {
                            self.spawn(i)?;
                        }
                    }
                    _ => {}
                }
                if stop.load(Ordering::Relaxed) {
                    break 'start;
                }
                if Instant::now() > deadline {
                    failure = Some(format!(
                        "stage `{}` did not report ready within 30 s",
                        self.p.stages[i].name
                    ));
                    break 'start;
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        }
        if let Some(r) = failure {
            self.kill_all();
            let reports = self.reports();
            return Ok(RunOutcome {
                ok: false,
                reason: Some(r),
                reports,
            });
        }
        if stop.load(Ordering::Relaxed) {
            tracing::info!(
                pipeline = self.p.name.as_str(),
                "stop requested during start: the stages not yet started are not started"
            );
        } else {
            tracing::info!(
                pipeline = self.p.name.as_str(),
                stages = self.p.stages.len(),
                "all stages running"
            );
        }

        let mut stopping: Option<Instant> = None;
        let mut termed_all = false;
        loop {
            std::thread::sleep(Duration::from_millis(10));
            self.drain_health();
            if stop.load(Ordering::Relaxed) && stopping.is_none() {
                tracing::info!("stop requested: stopping sources first, then draining downstream");
                stopping = Some(Instant::now());
                for i in 0..self.slots.len() {
                    if self.p.stages[i].role == Role::Source {
                        self.signal(i, libc::SIGTERM);
                        self.slots[i].term_sent = Some(Instant::now());
                    }
                    match self.slots[i].state {
                        State::RestartAt(_) => {
                            self.slots[i].state = State::Done;
                            self.slots[i].exit = "stopped (was awaiting restart)".into();
                        }
                        State::NotStarted => {
                            self.slots[i].state = State::Done;
                            self.slots[i].exit = "not started (stop requested)".into();
                        }
                        _ => {}
                    }
                }
            }
            if let Some(t) = stopping {
                if !termed_all && t.elapsed() > self.opts.drain_timeout {
                    tracing::warn!("drain timeout: SIGTERM to the remaining stages");
                    for &i in order.iter().rev() {
                        self.signal(i, libc::SIGTERM);
                    }
                    termed_all = true;
                }
                if t.elapsed() > self.opts.drain_timeout * 2 {
                    tracing::error!("stages still alive after SIGTERM: SIGKILL");
                    self.kill_all();
                    for s in self.slots.iter_mut() {
                        if !matches!(s.state, State::Done | State::Failed) {
                            s.state = State::Done;
                            s.ended = Some(Instant::now());
                            s.exit = "killed (did not drain after SIGTERM)".into();
                        }
                    }
                    break;
                }
            }
            if let Some(r) = self.reap(stopping.is_some()) {
                failure = Some(r);
                break;
            }
            let now = Instant::now();
            for i in 0..self.slots.len() {
                match self.slots[i].state {
                    State::RestartAt(t) if now >= t && stopping.is_none() => {
                        tracing::info!(
                            stage = self.p.stages[i].name.as_str(),
                            restarts = self.slots[i].restarts,
                            "stage restart"
                        );
                        self.spawn(i)?;
                    }
                    State::Starting | State::Running => {
                        let silent = now.duration_since(self.slots[i].last_seen);
                        let warn_after = Duration::from_millis(self.p.health_ms * 5);
                        if silent > warn_after && !self.slots[i].silent_warned {
                            tracing::warn!(
                                stage = self.p.stages[i].name.as_str(),
                                silent_s = silent.as_secs_f64(),
                                "no heartbeat"
                            );
                            self.slots[i].silent_warned = true;
                        }
                        if silent > self.opts.hung_timeout && stopping.is_none() {
                            tracing::error!(
                                stage = self.p.stages[i].name.as_str(),
                                "stage hung (no heartbeat): SIGKILL, will restart"
                            );
                            self.signal(i, libc::SIGKILL);
                            self.slots[i].last_seen = now;
                        }
                    }
                    _ => {}
                }
            }
            self.track_upstream(now);
            if stopping.is_none() {
                self.end_orphans(now);
                if let Some(r) = self.check_stalls(now) {
                    failure = Some(r);
                    break;
                }
            } else {
                self.end_drained(now);
            }
            if self
                .slots
                .iter()
                .all(|s| matches!(s.state, State::Done | State::Failed))
            {
                break;
            }
        }
        if failure.is_some() {
            self.kill_all();
        }
        self.drain_health();
        let _ = &self.node;
        let reports = self.reports();
        Ok(RunOutcome {
            ok: failure.is_none(),
            reason: failure,
            reports,
        })
    }

    /// Upstream stages (forward inputs only) of stage `i`.
    fn upstream(&self, i: usize) -> Vec<usize> {
        self.p.stages[i]
            .inputs
            .iter()
            .filter(|p| p.connected() && !p.feedback)
            .filter_map(|p| self.p.channels.get(&p.channel).map(|c| c.publisher.0))
            .collect()
    }

    /// Set (or clear) `upstream_done_at` of every stage: when all its
    /// upstream stages had finished.
    fn track_upstream(&mut self, now: Instant) {
        for i in 0..self.slots.len() {
            let ups = self.upstream(i);
            if ups.is_empty() || !ups.iter().all(|&u| self.slots[u].state == State::Done) {
                self.slots[i].upstream_done_at = None;
            } else if self.slots[i].upstream_done_at.is_none() {
                self.slots[i].upstream_done_at = Some(now);
            }
        }
    }

    /// How long stage `i` has made no progress since all its upstream stages
    /// finished (None while some upstream stage still runs).
    ///
    /// Only a stage that is alive in its loop counts: its heartbeats are
    /// fresh (within 1.5 health periods). A stage busy in a long
    /// end-of-stream computation sends none and is left alone (the hung
    /// timeout watches it).
    fn idle_after_upstream(&self, i: usize, now: Instant) -> Option<Duration> {
        let s = &self.slots[i];
        let done = s.upstream_done_at?;
        let health = Duration::from_millis(self.p.health_ms);
        if now.duration_since(s.last_seen) > health + health / 2 {
            return None;
        }
        Some(now.duration_since(done.max(s.progress_at)))
    }

    /// A stage that still sends heartbeats, whose upstream stages have all
    /// finished, and that has made no progress for `stall_timeout_ms` never
    /// got its END_OF_STREAM (it was lost): the run fails with the reason
    /// instead of waiting forever.
    fn check_stalls(&mut self, now: Instant) -> Option<String> {
        // Progress is seen once per health period: never judge faster.
        let limit = Duration::from_millis(self.p.stall_timeout_ms.max(2 * self.p.health_ms));
        for i in 0..self.slots.len() {
            if self.slots[i].state != State::Running || self.slots[i].term_sent.is_some() {
                continue;
            }
            let Some(idle) = self.idle_after_upstream(i, now) else {
                continue;
            };
            if idle <= limit {
                continue;
            }
            let st = &self.p.stages[i];
            let h = self.slots[i].last_health.unwrap_or_default();
            let received: u64 = h.received.iter().sum();
            let gaps: u64 = h.gap_msgs.iter().sum();
            let upstream_published: u64 = st
                .inputs
                .iter()
                .filter(|p| p.connected() && !p.feedback)
                .filter_map(|p| self.p.channels.get(&p.channel).map(|c| c.publisher))
                .filter_map(|(u, o)| {
                    self.slots[u]
                        .last_health
                        .map(|uh| uh.published.get(o).copied().unwrap_or(0))
                })
                .sum();
            let missed = self.missed(i);
            let reason = format!(
                "stage `{}` stalled: no progress for {:.1} s after all its upstream stages finished, and no END_OF_STREAM (received {received}, gaps {gaps}, upstream published {upstream_published}, missed {missed}; stall_timeout_ms = {})",
                st.name,
                idle.as_secs_f64(),
                self.p.stall_timeout_ms
            );
            tracing::error!(
                stage = st.name.as_str(),
                received,
                gaps,
                upstream_published,
                missed,
                "{reason}"
            );
            self.slots[i].state = State::Failed;
            self.slots[i].ended = Some(now);
            self.slots[i].exit = "failed: stalled (no END_OF_STREAM)".into();
            return Some(reason);
        }
        None
    }

    /// While stopping: a stage whose upstream stages all finished and that
    /// made no progress for two health periods is not waiting for anything that
    /// can still come (its END_OF_STREAM was lost, e.g. in a crash): SIGTERM
    /// it now (it drains what is queued and ends), instead of waiting for the
    /// whole `drain_timeout`.
    fn end_drained(&mut self, now: Instant) {
        // Progress is seen once per health period: wait two of them.
        let grace = Duration::from_millis(self.p.health_ms * 2).max(Duration::from_secs(1));
        for i in 0..self.slots.len() {
            if !matches!(self.slots[i].state, State::Running | State::Starting)
                || self.slots[i].term_sent.is_some()
            {
                continue;
            }
            let Some(idle) = self.idle_after_upstream(i, now) else {
                continue;
            };
            if idle > grace {
                tracing::warn!(
                    stage = self.p.stages[i].name.as_str(),
                    idle_s = idle.as_secs_f64(),
                    "stopping: upstream finished but no END_OF_STREAM arrived; SIGTERM (drain and end)"
                );
                self.signal(i, libc::SIGTERM);
                self.slots[i].term_sent = Some(now);
            }
        }
    }

    /// A restarted stage may have missed the END_OF_STREAM of an upstream
    /// stage that finished while it was down (the dead process consumed it,
    /// or it was sent before the new one subscribed). So may a stage behind a
    /// lossy channel (`overflow = "drop_newest"`): iceoryx2 discards a sample
    /// that finds the buffer full, END_OF_STREAM included, and the publisher
    /// is not told. Once all its upstream stages have finished, give such a
    /// stage `ORPHAN_GRACE` to end by itself, then SIGTERM it: it drains what
    /// is queued and sends END_OF_STREAM on. The loss is in its `missed`.
    fn end_orphans(&mut self, now: Instant) {
        const ORPHAN_GRACE: Duration = Duration::from_secs(3);
        for i in 0..self.slots.len() {
            if !matches!(self.slots[i].state, State::Running) || self.slots[i].term_sent.is_some() {
                continue;
            }
            let restarted = self.slots[i].restarts > 0;
            let lossy = self.has_lossy_input(i);
            if !restarted && !lossy {
                continue;
            }
            let Some(t) = self.slots[i].upstream_done_at else {
                continue;
            };
            if now.duration_since(t) > ORPHAN_GRACE {
                let st = &self.p.stages[i];
                if restarted {
                    tracing::warn!(
                        stage = st.name.as_str(),
                        "restarted stage: all its upstream stages finished; stopping it (its END_OF_STREAM may have been lost in the crash)"
                    );
                } else {
                    tracing::warn!(
                        stage = st.name.as_str(),
                        missed = self.missed(i),
                        "all upstream stages finished but no END_OF_STREAM arrived on a drop_newest input (discarded on a full buffer); stopping it (drain and end)"
                    );
                }
                self.signal(i, libc::SIGTERM);
                self.slots[i].term_sent = Some(now);
            }
        }
    }

    /// Whether stage `i` has a forward input on a `drop_newest` channel.
    fn has_lossy_input(&self, i: usize) -> bool {
        self.p.stages[i]
            .inputs
            .iter()
            .filter(|p| p.connected() && !p.feedback)
            .filter_map(|p| self.p.channels.get(&p.channel))
            .any(|c| c.overflow == crate::pipeline::file::Overflow::DropNewest)
    }

    /// Sum over the inputs of stage `i`: published upstream - received - gaps.
    fn missed(&self, i: usize) -> u64 {
        let Some(h) = self.slots[i].last_health else {
            return 0;
        };
        let mut m = 0u64;
        for (pi, port) in self.p.stages[i].inputs.iter().enumerate() {
            let Some(ch) = self.p.channels.get(&port.channel) else {
                continue;
            };
            let (ps, po) = ch.publisher;
            let Some(up) = self.slots[ps].last_health else {
                continue;
            };
            if pi >= h.received.len() || po >= up.published.len() {
                continue;
            }
            m += up.published[po].saturating_sub(h.received[pi] + h.gap_msgs[pi]);
        }
        m
    }

    fn reports(&self) -> Vec<StageReport> {
        let mut by_order: HashMap<usize, StageReport> = HashMap::new();
        for (i, s) in self.slots.iter().enumerate() {
            let st = &self.p.stages[i];
            let h = s.last_health.unwrap_or_default();
            let wall = match (s.first_start, s.ended) {
                (Some(a), Some(b)) => b.duration_since(a).as_secs_f64(),
                (Some(a), None) => a.elapsed().as_secs_f64(),
                _ => 0.0,
            };
            by_order.insert(
                i,
                StageReport {
                    name: st.name.clone(),
                    kind: st.kind.clone(),
                    pid: s.pids.last().copied().unwrap_or(0),
                    msgs_in: h.received.iter().sum(),
                    msgs_out: h.published.iter().sum(),
                    gaps: h.gap_msgs.iter().sum(),
                    undelivered: h.undelivered.iter().sum(),
                    missed: self.missed(i),
                    rejected: h.rejected,
                    restarts: s.restarts,
                    wall_s: wall,
                    ending: if s.exit.is_empty() {
                        format!("{:?}", s.state)
                    } else {
                        s.exit.clone()
                    },
                },
            );
        }
        (0..self.slots.len())
            .filter_map(|i| by_order.remove(&i))
            .collect()
    }
}

/// `railnav stage NAME --pipeline FILE`: run one stage in this process (shm).
pub fn stage_cli(
    name: &str,
    pipeline: &Path,
    out: Option<PathBuf>,
    restarts: u32,
) -> anyhow::Result<i32> {
    shm::quiet_iceoryx2_log();
    let p = Pipeline::load(pipeline, false).map_err(anyhow::Error::new)?;
    let out_dir = out.unwrap_or_else(|| PathBuf::from("out").join(&p.name));
    shm::install_stop_signals()?;
    let ending = shm::run_stage(&p, name, &out_dir, restarts)?;
    tracing::debug!(stage = name, ?ending, "stage process exits");
    Ok(0)
}
