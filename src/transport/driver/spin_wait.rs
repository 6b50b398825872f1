//! The wait of one loop turn with the spin on (`transport::spin`): sleep
//! until just before the predicted arrival, then busy-poll the inputs for a
//! bounded window.

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use super::{InPort, LoopConfig, SpinStats, WakePath};
use crate::transport::spin::{
    earliest_window, ArrivalPredictor, SpinPause, SpinTuning, WakeLateness,
};

/// The spin's state across the turns of one stage loop.
pub(super) struct SpinState {
    pub(super) stats: SpinStats,
    pub(super) pause: SpinPause,
    pub(super) wake_late: WakeLateness,
}

impl SpinState {
    pub(super) fn new() -> Self {
        Self {
            stats: SpinStats::default(),
            pause: SpinPause::new(),
            wake_late: WakeLateness::new(),
        }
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
pub(super) fn wait_or_spin(
    cfg: &LoopConfig<'_>,
    tuning: &SpinTuning,
    t0: Instant,
    preds: &[ArrivalPredictor],
    accepting: &[bool],
    inputs: &mut [Option<Box<dyn InPort + '_>>],
    wait: &mut dyn FnMut(Duration, bool, &[bool]) -> anyhow::Result<()>,
    spin: &mut SpinState,
) -> anyhow::Result<WakePath> {
    let tick_end = Instant::now() + cfg.tick;
    if spin.pause.paused(Instant::now()) {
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
        let sleeping = if spin.stats.missed_since_data {
            WakePath::AfterMiss
        } else {
            WakePath::Early
        };
        let now_s = now.duration_since(t0).as_secs_f64();
        let Some((start_s, end_s)) = earliest_window(preds, accepting, now_s, &cfg.spin) else {
            wait(tick_end - now, false, accepting)?;
            return Ok(if spin.stats.missed_since_data {
                WakePath::AfterMiss
            } else {
                WakePath::NoPrediction
            });
        };
        // End the sleep early by this thread's recent timer lateness, so
        // that the poll runs when the window opens (the time in between is
        // polled as part of the window).
        let margin_s = if tuning.wake_margin {
            spin.wake_late.margin_s(0.5 * cfg.spin.budget.as_secs_f64())
        } else {
            0.0
        };
        let target_s = start_s - margin_s;
        if now_s < target_s {
            let sleep = Sleep {
                t0,
                now,
                now_s,
                target_s,
                tick_end,
            };
            sleep_before_window(&sleep, tuning, accepting, wait, &mut spin.wake_late)?;
            slept = sleeping;
            continue;
        }
        spin.stats.windows += 1;
        spin.stats.wake_margin_max_s = spin.stats.wake_margin_max_s.max(margin_s);
        let end = t0 + Duration::from_secs_f64(end_s);
        match poll_window(cfg, tuning, now, end, inputs, accepting, spin)? {
            Window::Caught => {
                spin.stats.caught += 1;
                wait(Duration::ZERO, false, accepting)?;
                return Ok(WakePath::SpinHit);
            }
            Window::GivenUp(t) => return give_up_window(t, tick_end, inputs, accepting, wait),
            Window::Missed { slow } => slept = spin.missed_window(slow),
        }
    }
}

impl SpinState {
    /// A window passed without data (`slow` slow yields in it): the next
    /// one is a period on (or none). Returns the path of data found right
    /// after it: late because of a slow yield that ran past the window's
    /// end, or simply after the window.
    fn missed_window(&mut self, slow: u32) -> WakePath {
        self.stats.missed += 1;
        self.stats.missed_since_data = true;
        if slow > 0 {
            WakePath::Contended
        } else {
            WakePath::AfterMiss
        }
    }
}

/// A window given up at `t` on contention: consume what is waiting, or
/// sleep on the plain wait until the tick.
fn give_up_window(
    t: Instant,
    tick_end: Instant,
    inputs: &mut [Option<Box<dyn InPort + '_>>],
    accepting: &[bool],
    wait: &mut dyn FnMut(Duration, bool, &[bool]) -> anyhow::Result<()>,
) -> anyhow::Result<WakePath> {
    if any_waiting(inputs, accepting)? {
        wait(Duration::ZERO, false, accepting)?;
    } else {
        wait(tick_end.saturating_duration_since(t), false, accepting)?;
    }
    Ok(WakePath::Contended)
}

/// The times of a sleep before a spin window (`now_s`, `target_s`: seconds
/// since `t0`; `now_s < target_s`).
struct Sleep {
    t0: Instant,
    now: Instant,
    now_s: f64,
    target_s: f64,
    tick_end: Instant,
}

/// Sleep (precisely) until `target_s`, at most until the tick; with the
/// wake margin on, record how late a sleep that ended by its timeout woke.
fn sleep_before_window(
    s: &Sleep,
    tuning: &SpinTuning,
    accepting: &[bool],
    wait: &mut dyn FnMut(Duration, bool, &[bool]) -> anyhow::Result<()>,
    wake_late: &mut WakeLateness,
) -> anyhow::Result<()> {
    let to_target = Duration::from_secs_f64(s.target_s - s.now_s);
    let timed = to_target < s.tick_end - s.now;
    wait(to_target.min(s.tick_end - s.now), true, accepting)?;
    if tuning.wake_margin && timed {
        // a sleep that ended by its timeout (not an event): how late
        let late_s = s.t0.elapsed().as_secs_f64() - s.target_s;
        if late_s >= 0.0 {
            wake_late.record(late_s);
        }
    }
    Ok(())
}

/// How a spin window ended.
enum Window {
    /// Input data arrived in it.
    Caught,
    /// Given up at this time on slow yields (a contended core).
    GivenUp(Instant),
    /// It passed without data, after `slow` slow yields.
    Missed { slow: u32 },
}

/// Busy-poll the accepting inputs from `start` until `end` (or a stop
/// request), yielding the core between polls; count the window's slow
/// yields and give it up on contention.
#[allow(clippy::too_many_arguments)]
fn poll_window(
    cfg: &LoopConfig<'_>,
    tuning: &SpinTuning,
    start: Instant,
    end: Instant,
    inputs: &mut [Option<Box<dyn InPort + '_>>],
    accepting: &[bool],
    spin: &mut SpinState,
) -> anyhow::Result<Window> {
    let now = start;
    let stats = &mut spin.stats;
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
                let guest = crate::transport::spin::guest_contention(switches, now_switches);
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
            let pausing = slow == 1 && spin.pause.window_disturbed(t, tuning.windows_to_pause);
            if pausing {
                stats.pauses += 1;
            }
            if pausing || slow >= tuning.slow_per_window.max(1) {
                stats.contended += 1;
                stats.spin_s += t.duration_since(now).as_secs_f64();
                return Ok(Window::GivenUp(t));
            }
        }
    }
    stats.spin_s += t.duration_since(now).as_secs_f64();
    Ok(if caught {
        Window::Caught
    } else {
        Window::Missed { slow }
    })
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
pub(super) fn precise_timer_slack() {
    #[cfg(target_os = "linux")]
    // SAFETY: prctl(PR_SET_TIMERSLACK) only changes this thread's timer slack.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 1000 as libc::c_ulong);
    }
}
