//! The behaviour presets of the spin ([`SpinTuning`]).

use std::time::Duration;

use super::PHASE_GAIN;

/// How the spin reacts to a contended core and how its predictor locks on:
/// [`SpinTuning::DEFAULT`] everywhere; [`super::set_tuning`] replaces it for
/// a process (bench-transport `--tuning` compares the default with
/// [`SpinTuning::MEAN_LOCK`] and [`SpinTuning::LAST_ARRIVAL`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpinTuning {
    /// A `sched_yield` inside a spin window that took longer than this is
    /// slow (another task ran on the core, or the host preempted the vCPU).
    pub slow_yield: Duration,
    /// Slow yields in one window that give that window up (fall back to the
    /// sleeping wait for this arrival; a window that starts a pause is given
    /// up at its first).
    pub slow_per_window: u32,
    /// Disturbed windows (with at least one slow yield) within
    /// [`SpinPause`]'s memory (1 s) of each other that pause the spin (50 ms,
    /// doubling): 1 = the first slow yield pauses.
    pub windows_to_pause: u32,
    /// The predictor's phase-locking gain ([`PHASE_GAIN`]; 1 = anchor every
    /// prediction at the last detected arrival).
    pub phase_gain: f64,
    /// Hold the grid through a single off-grid arrival (a sender that woke
    /// late and then catches up): neither re-anchor the phase nor stop
    /// predicting for up to [`HOLD_OUTLIERS`] outlier deltas in a row.
    pub hold_grid: bool,
    /// Lock the phase on the *early edge* of the arrivals instead of their
    /// mean ([`ENVELOPE_GAIN_EARLY`], [`ENVELOPE_GAIN_LATE`],
    /// [`ENVELOPE_LATE_CLIP_S`]; `phase_gain` is then unused): a paced sender
    /// is never early, only late, so a run of late wake-ups no longer drags
    /// the window late (after which the on-time samples came before it).
    pub envelope: bool,
    /// Sleep before a window ends early by the recent [`WAKE_QUANTILE`] of
    /// this thread's own timer wake-up lateness ([`WakeLateness`], at most
    /// half the budget), so that the poll has started when the window opens.
    pub wake_margin: bool,
    /// A slow gap in the poll counts as contention (a disturbed window) only
    /// if this thread was switched out for another guest task during it (its
    /// involuntary context switches grew, `getrusage(RUSAGE_THREAD)`); a gap
    /// without one is the host stealing the vCPU (counted, otherwise
    /// ignored: sleeping would not help against it).
    pub guest_only: bool,
    /// Call `sched_yield` at most this often inside a window (zero: at every
    /// poll); the polls between are syscall-free (`receive()`, a vDSO clock
    /// read, `spin_loop`).
    pub yield_every: Duration,
}

impl SpinTuning {
    /// The simplest rules: one slow yield gives the window up and pauses the
    /// spin; every prediction is anchored at the last detected arrival (no
    /// phase lock, no grid hold). A reference for bench-transport.
    pub const LAST_ARRIVAL: SpinTuning = SpinTuning {
        slow_yield: Duration::from_micros(50),
        slow_per_window: 1,
        windows_to_pause: 1,
        phase_gain: 1.0,
        hold_grid: false,
        envelope: false,
        wake_margin: false,
        guest_only: false,
        yield_every: Duration::ZERO,
    };
    /// The mean lock: a single slow yield (a host hiccup on an idle machine)
    /// is ignored; the second in one window gives the window up; the spin
    /// pauses only when a third window is disturbed (has a slow yield)
    /// within 1 s of the last (a loaded core disturbs nearly every window;
    /// idle-machine hiccups, a few per second at most, rarely come three
    /// within a second); the predictor phase-locks on the sender's grid (on
    /// the mean of the arrivals) and holds it through one off-grid arrival.
    pub const MEAN_LOCK: SpinTuning = SpinTuning {
        slow_yield: Duration::from_micros(50),
        slow_per_window: 2,
        windows_to_pause: 3,
        phase_gain: PHASE_GAIN,
        hold_grid: true,
        envelope: false,
        wake_margin: false,
        guest_only: false,
        yield_every: Duration::ZERO,
    };
    /// The early-edge lock, the default: [`Self::MEAN_LOCK`]'s pause rules
    /// with the phase locked on the early edge of the arrivals
    /// ([`SpinTuning::envelope`]), the wake-up margin, and contention only
    /// when another guest task ran ([`SpinTuning::guest_only`]).
    ///
    /// Measured and not adopted (docs/runtime.md): a `sched_yield` only every
    /// 20 µs (a runnable sibling stage then waits for it: higher chain@200Hz
    /// p50 and p99 than yielding at every poll); a 250 µs slow-poll
    /// threshold (the 4-hop chain's spinners then keep competing on 2 cores:
    /// a chain p99 several times higher).
    pub const DEFAULT: SpinTuning = SpinTuning {
        envelope: true,
        wake_margin: true,
        guest_only: true,
        ..Self::MEAN_LOCK
    };
}
