//! Adaptive, bounded spin before a predicted arrival (issue 2: per-hop
//! latency at 200 Hz).
//!
//! A sleeping stage wakes on an iceoryx2 event (or the crossbeam bell) tens
//! of microseconds after the publisher notified: the kernel has to wake the
//! thread, and on an idle (virtual) machine the CPU first has to leave its
//! idle state. For a periodic input the stage can instead be awake when the
//! sample comes: each input learns its inter-arrival period from the wall
//! arrival times (an EWMA, outliers rejected), the loop sleeps on its normal
//! wait until `lead` before the predicted arrival, then busy-polls the input
//! (`core::hint::spin_loop`) for at most `budget`, and falls back to the
//! normal wait (events + interval tick) when nothing came. Inputs faster
//! than [`SpinConfig::min_period_s`] (data is always there, or the spin
//! would eat the core) and inputs that missed [`MAX_MISSED`] predicted
//! arrivals in a row are not predicted: the loop just waits as before.
//!
//! Everything here is a pure function of the arrival times and `now` (tested
//! with known answers); the loop in `driver.rs` owns the clock.

use std::time::{Duration, Instant};

/// The pipeline's spin setting (`[pipeline] spin_us`, `spin_lead_us`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpinConfig {
    /// Longest busy-poll per predicted arrival, from its start; zero = off.
    pub budget: Duration,
    /// How long before the predicted arrival the spin starts.
    pub lead: Duration,
}

/// Predicted arrivals of a silent input checked before it is given up (until
/// its next arrival).
pub const MAX_MISSED: u32 = 3;
/// Deltas agreeing with the estimate needed before the first prediction.
pub const MIN_AGREEING: u32 = 4;
/// A delta within [1/OUTLIER, OUTLIER] x period updates the estimate.
pub const OUTLIER: f64 = 1.6;
/// Consecutive outliers after which the estimate restarts from the last delta
/// (the rate really changed).
pub const RESTART_AFTER: u32 = 8;
/// EWMA weight of a new delta.
pub const ALPHA: f64 = 0.125;
/// Longest period predicted (slower inputs cost nothing to wait for).
pub const MAX_PERIOD_S: f64 = 2.0;
/// The spin budget is at most this fraction of the period (CPU bound).
pub const MAX_DUTY: f64 = 0.25;
/// Phase-locking gain: the predicted arrival moves by this fraction of the
/// residual (arrival − predicted) of each arrival. Small, because a sample
/// that came on the event path is detected tens of µs after it arrived.
pub const PHASE_GAIN: f64 = 0.25;
/// A residual beyond this fraction of the period re-anchors the phase (with
/// [`SpinTuning::hold_grid`]: the second such arrival in a row).
pub const PHASE_RESET: f64 = 0.2;
/// With [`SpinTuning::hold_grid`], outlier deltas in a row that still leave
/// the input predicted (a late arrival and the early one after it).
pub const HOLD_OUTLIERS: u32 = 2;
/// With [`SpinTuning::envelope`]: gain of an arrival *earlier* than predicted
/// (its detection time is an upper bound of when the data came, so it is
/// strong evidence that the grid is earlier).
pub const ENVELOPE_GAIN_EARLY: f64 = 0.5;
/// With [`SpinTuning::envelope`]: gain of an arrival later than predicted
/// (a late sender, or a detection on the slow event path: weak evidence) ...
pub const ENVELOPE_GAIN_LATE: f64 = 0.0625;
/// ... of at most this residual (s): a burst of late arrivals moves the
/// phase by at most `ENVELOPE_GAIN_LATE · ENVELOPE_LATE_CLIP_S` (3.1 µs)
/// each.
pub const ENVELOPE_LATE_CLIP_S: f64 = 50e-6;
/// With [`SpinTuning::envelope`], the period of the predicted grid is an
/// EWMA ([`ALPHA`]) of the deltas *clipped* to ± this (s) around it: the
/// plain delta EWMA learns a late sender's long delta (5.6 ms for a sample
/// 600 µs late: +75 µs), and with the late side of the phase lock clipped,
/// that excess would add up in the phase over the next arrivals.
pub const ENVELOPE_PERIOD_CLIP_S: f64 = 50e-6;
/// Agreeing deltas after which the clipped period takes over from the
/// delta EWMA (which converges faster from a rough first delta).
pub const ENVELOPE_PERIOD_AFTER: u32 = 16;
/// Bins of [`WakeLateness`] (10 µs each; the last one: beyond).
pub const WAKE_BINS: usize = 64;
/// Width of a [`WakeLateness`] bin (s).
pub const WAKE_BIN_S: f64 = 10e-6;
/// [`WakeLateness`] forgets with this weight per recorded wake (a memory of
/// ~128 wakes: 0.6 s at 200 Hz).
pub const WAKE_DECAY: f32 = 1.0 / 128.0;
/// Quantile of the timer wake-up lateness that the sleep before a window
/// allows for ([`SpinTuning::wake_margin`]).
pub const WAKE_QUANTILE: f32 = 0.98;
/// Wakes recorded before [`WakeLateness::margin_s`] is non-zero.
pub const WAKE_MIN_SAMPLES: u32 = 8;

impl SpinConfig {
    pub const OFF: SpinConfig = SpinConfig {
        budget: Duration::ZERO,
        lead: Duration::ZERO,
    };

    pub fn enabled(&self) -> bool {
        !self.budget.is_zero()
    }

    /// Shortest period predicted: the budget is at most [`MAX_DUTY`] of it.
    pub fn min_period_s(&self) -> f64 {
        self.budget.as_secs_f64() / MAX_DUTY
    }
}

/// How the spin reacts to a contended core and how its predictor locks on:
/// [`SpinTuning::DEFAULT`] everywhere; [`set_tuning`] replaces it for a
/// process (bench-transport compares the session-3 behaviour,
/// [`SpinTuning::SESSION3`], with the default).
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
    /// Session 3 (main 1d606ae): one slow yield gives the window up and
    /// pauses the spin; predictions anchored at the last detected arrival.
    pub const SESSION3: SpinTuning = SpinTuning {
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
    /// A single slow yield (a host hiccup on an idle machine) is ignored; the
    /// second in one window gives the window up; the spin pauses only when a
    /// third window is disturbed (has a slow yield) within 1 s of the last
    /// (a loaded core disturbs nearly every window; idle-machine hiccups, a
    /// few per second at most, rarely come three within a second); the
    /// predictor phase-locks on the sender's grid (on the mean of the
    /// arrivals). The default of session 4 (main ac03ba3).
    pub const SESSION4: SpinTuning = SpinTuning {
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
    /// Session 5: [`Self::SESSION4`] plus the early-edge phase lock
    /// ([`SpinTuning::envelope`]), the wake-up margin, and contention only
    /// when another guest task ran ([`SpinTuning::guest_only`]). Tried in
    /// session 5 and left out: a `sched_yield` only every 20 µs (a runnable
    /// sibling stage then waited for it: chain@200 p50 116-119 µs and p99
    /// 0.36/2.2 ms, against 86-103 µs and 0.16/0.67 ms yielding at every
    /// poll, interleaved); a 250 µs slow-poll threshold (so that a sibling
    /// stage's short computation would not pause the spin: the 4-hop
    /// chain's spinners then kept competing on 2 cores, chain p99 1.8-2.2 ms
    /// instead of 0.16-0.40 ms in two of three runs).
    pub const DEFAULT: SpinTuning = SpinTuning {
        envelope: true,
        wake_margin: true,
        guest_only: true,
        ..Self::SESSION4
    };
}

static TUNING: std::sync::OnceLock<SpinTuning> = std::sync::OnceLock::new();

/// Replace [`SpinTuning::DEFAULT`] for this process (before any stage loop
/// starts; a second call is ignored and returns false).
pub fn set_tuning(t: SpinTuning) -> bool {
    TUNING.set(t).is_ok()
}

/// This process's spin tuning.
pub fn tuning() -> SpinTuning {
    TUNING.get().copied().unwrap_or(SpinTuning::DEFAULT)
}

/// The arrival-period estimate of one input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArrivalPredictor {
    /// Wall time of the last arrival (s, the loop's clock); NaN before the first.
    pub last_s: f64,
    /// Estimated period (s); NaN before the first delta.
    pub period_s: f64,
    /// Deltas that agreed with the estimate (saturating).
    pub agreeing: u32,
    /// Consecutive deltas that did not.
    pub outliers: u32,
    /// Phase-locked arrival time of the last arrival's slot (s; NaN before
    /// the first arrival): the predicted time `phase + k·period` follows the
    /// sender's grid, a late-detected arrival (an event wake, tens of µs
    /// after the data came) moves it by only [`PHASE_GAIN`] of its residual.
    pub phase_s: f64,
    /// Phase-locking gain (1 = anchor at the last detected arrival).
    pub gain: f64,
    /// [`SpinTuning::hold_grid`].
    pub hold: bool,
    /// Off-grid arrivals in a row (held, not re-anchored).
    pub off_grid: u32,
    /// [`SpinTuning::envelope`]: lock on the early edge of the arrivals.
    pub envelope: bool,
    /// With `envelope`: the grid's period from clipped deltas (s,
    /// [`ENVELOPE_PERIOD_CLIP_S`]; NaN until [`ENVELOPE_PERIOD_AFTER`]
    /// agreeing deltas, and after a re-anchor or a restart: then `period_s`
    /// is used).
    pub grid_period_s: f64,
}

impl Default for ArrivalPredictor {
    fn default() -> Self {
        Self::new()
    }
}

impl ArrivalPredictor {
    pub const fn new() -> Self {
        Self {
            last_s: f64::NAN,
            period_s: f64::NAN,
            agreeing: 0,
            outliers: 0,
            phase_s: f64::NAN,
            gain: PHASE_GAIN,
            hold: true,
            off_grid: 0,
            envelope: false,
            grid_period_s: f64::NAN,
        }
    }

    /// A predictor with phase-locking gain `gain` (in (0, 1]).
    pub const fn with_gain(gain: f64) -> Self {
        let mut p = Self::new();
        p.gain = gain;
        p
    }

    /// A predictor as `t` says (gain, grid hold).
    pub const fn with_tuning(t: &SpinTuning) -> Self {
        let mut p = Self::with_gain(t.phase_gain);
        p.hold = t.hold_grid;
        p.envelope = t.envelope;
        p
    }

    /// Input data seen at `t_s` (the first message of a wake).
    pub fn on_arrival(&mut self, t_s: f64) {
        if self.last_s.is_nan() {
            self.last_s = t_s;
            self.phase_s = t_s;
            return;
        }
        let d = t_s - self.last_s;
        if d <= 0.0 {
            return; // same wake, or a clock step: nothing to learn
        }
        self.last_s = t_s;
        if self.period_s.is_nan() {
            self.period_s = d;
            self.phase_s = t_s;
            return;
        }
        self.lock_phase(t_s, d);
        if d <= self.period_s * OUTLIER && d >= self.period_s / OUTLIER {
            self.period_s += ALPHA * (d - self.period_s);
            self.agreeing = self.agreeing.saturating_add(1);
            self.outliers = 0;
        } else {
            self.outliers += 1;
            if self.outliers >= RESTART_AFTER {
                self.period_s = d;
                self.grid_period_s = f64::NAN;
                self.agreeing = 0;
                self.outliers = 0;
            }
        }
    }

    /// The period of the predicted grid: the clipped one
    /// ([`ArrivalPredictor::grid_period_s`]) when there is one, else the
    /// delta EWMA.
    pub fn grid_period(&self) -> f64 {
        if self.envelope && self.grid_period_s > 0.0 {
            self.grid_period_s
        } else {
            self.period_s
        }
    }

    /// Phase-lock on an arrival at `t_s` (with the period estimate before it):
    /// the nearest predicted slot `phase + k·period` (k ≥ 1) moves toward
    /// `t_s` by `gain` ([`PHASE_GAIN`]) of the residual; a residual beyond
    /// [`PHASE_RESET`] of a period (a new grid: the sender restarted or
    /// skipped) or an arrival off the grid re-anchors at `t_s`.
    /// With `envelope`, `d_s` (the delta to the previous arrival) updates
    /// the grid's clipped period.
    fn lock_phase(&mut self, t_s: f64, d_s: f64) {
        let p = self.grid_period();
        if !(p > 0.0) || self.phase_s.is_nan() {
            self.phase_s = t_s;
            return;
        }
        let k = ((t_s - self.phase_s) / p).round();
        if k > (1 + MAX_MISSED) as f64 {
            self.phase_s = t_s; // silent for long: the old grid is stale
            self.grid_period_s = f64::NAN;
            self.off_grid = 0;
            return;
        }
        let pred = self.phase_s + k * p;
        let r = t_s - pred;
        if k < 1.0 || r.abs() > PHASE_RESET * p {
            self.off_grid += 1;
            if !self.hold || self.off_grid >= 2 {
                self.phase_s = t_s;
                self.grid_period_s = f64::NAN;
                self.off_grid = 0;
            }
        } else if self.envelope {
            // the early edge: an early arrival is strong evidence, a late
            // one (late sender, slow detection) weak and clipped
            let step = if r < 0.0 {
                ENVELOPE_GAIN_EARLY * r
            } else {
                ENVELOPE_GAIN_LATE * r.min(ENVELOPE_LATE_CLIP_S)
            };
            self.phase_s = pred + step;
            if self.agreeing >= ENVELOPE_PERIOD_AFTER {
                // a delta over k slots, clipped around the grid's period
                // (a late sample's long delta, and the short one after it,
                // count for at most ± the clip, symmetrically)
                let dev = (d_s / k - p).clamp(-ENVELOPE_PERIOD_CLIP_S, ENVELOPE_PERIOD_CLIP_S);
                self.grid_period_s = p + ALPHA * dev;
            }
            self.off_grid = 0;
        } else {
            self.phase_s = pred + self.gain * r;
            self.off_grid = 0;
        }
    }

    /// The predicted time of the next arrival after the last one (s).
    pub fn next_predicted_s(&self) -> f64 {
        self.phase_s + self.grid_period()
    }

    /// The spin window `(start_s, end_s)` of the next predicted arrival
    /// whose window has not ended at `now_s`, or None when this input is not
    /// predictable (too few agreeing deltas, too fast, too slow, or silent for
    /// more than [`MAX_MISSED`] predicted arrivals).
    pub fn window(&self, now_s: f64, cfg: &SpinConfig) -> Option<(f64, f64)> {
        let max_outliers = if self.hold { HOLD_OUTLIERS } else { 0 };
        if !cfg.enabled() || self.agreeing < MIN_AGREEING || self.outliers > max_outliers {
            return None;
        }
        if !(self.period_s >= cfg.min_period_s() && self.period_s <= MAX_PERIOD_S) {
            return None;
        }
        let p = self.grid_period();
        let lead = cfg.lead.as_secs_f64();
        let budget = cfg.budget.as_secs_f64();
        // window k (k >= 1): [phase + k p - lead, phase + k p - lead + budget]
        let first_open = ((now_s - self.phase_s + lead - budget) / p).floor() + 1.0;
        let k = first_open.max(1.0);
        if k > (1 + MAX_MISSED) as f64 {
            return None;
        }
        let start = self.phase_s + k * p - lead;
        Some((start, start + budget))
    }
}

/// The recent distribution of how late this thread's timed sleeps end (its
/// own timer wake-up: on an idle VM the vCPU first leaves HLT, 40-250 µs
/// here): a histogram of [`WAKE_BINS`] bins of [`WAKE_BIN_S`] that forgets
/// by [`WAKE_DECAY`] per wake. Fixed size, no allocation.
#[derive(Debug, Clone, Copy)]
pub struct WakeLateness {
    bins: [f32; WAKE_BINS],
    total: f32,
    /// Wakes recorded (saturating).
    pub n: u32,
}

impl Default for WakeLateness {
    fn default() -> Self {
        Self::new()
    }
}

impl WakeLateness {
    pub const fn new() -> Self {
        Self {
            bins: [0.0; WAKE_BINS],
            total: 0.0,
            n: 0,
        }
    }

    /// A timed sleep ended `late_s` after its deadline.
    pub fn record(&mut self, late_s: f64) {
        let keep = 1.0 - WAKE_DECAY;
        for b in self.bins.iter_mut() {
            *b *= keep;
        }
        let i = (late_s.max(0.0) / WAKE_BIN_S).floor();
        let i = if i.is_finite() {
            (i as usize).min(WAKE_BINS - 1)
        } else {
            WAKE_BINS - 1
        };
        self.bins[i] += 1.0;
        self.total = self.total * keep + 1.0;
        self.n = self.n.saturating_add(1);
    }

    /// The upper edge of the bin that holds quantile `q` (s); 0 before any
    /// wake was recorded.
    pub fn quantile_s(&self, q: f32) -> f64 {
        if self.total <= 0.0 {
            return 0.0;
        }
        let want = q * self.total;
        let mut acc = 0.0f32;
        for (i, b) in self.bins.iter().enumerate() {
            acc += b;
            if acc >= want {
                return (i + 1) as f64 * WAKE_BIN_S;
            }
        }
        WAKE_BINS as f64 * WAKE_BIN_S
    }

    /// How much earlier than a window's start to end the sleep before it:
    /// the [`WAKE_QUANTILE`] of the recent wake-up lateness, at most `cap_s`;
    /// 0 until [`WAKE_MIN_SAMPLES`] wakes were seen.
    pub fn margin_s(&self, cap_s: f64) -> f64 {
        if self.n < WAKE_MIN_SAMPLES {
            return 0.0;
        }
        self.quantile_s(WAKE_QUANTILE).min(cap_s).max(0.0)
    }
}

/// How long the spin stays off once the core looks contended
/// ([`SpinTuning::windows_to_pause`] disturbed windows within 1 s): 50 ms,
/// doubled (up to 2^6) for each pause that starts within 1 s of the end of
/// the last one, back to 50 ms otherwise. A rare long yield (the host
/// preempting the VM) costs little; a loaded machine keeps the spin off.
pub struct SpinPause {
    until: Option<Instant>,
    level: u32,
    /// Disturbed windows since the last pause, and when the last one was.
    disturbed: u32,
    last_disturbed: Option<Instant>,
}

impl SpinPause {
    const FIRST: Duration = Duration::from_millis(50);
    const MAX_LEVEL: u32 = 6;
    const MEMORY: Duration = Duration::from_secs(1);

    pub fn new() -> Self {
        Self {
            until: None,
            level: 0,
            disturbed: 0,
            last_disturbed: None,
        }
    }

    /// Is the spin paused at `now`?
    pub fn paused(&self, now: Instant) -> bool {
        self.until.is_some_and(|u| now < u)
    }

    /// A window was disturbed at `now` (its first slow yield): returns true
    /// if that starts a pause (`windows_to_pause` disturbed windows within
    /// [`Self::MEMORY`] of each other).
    pub fn window_disturbed(&mut self, now: Instant, windows_to_pause: u32) -> bool {
        let recent = self
            .last_disturbed
            .is_some_and(|t| now.saturating_duration_since(t) <= Self::MEMORY);
        self.disturbed = if recent { self.disturbed + 1 } else { 1 };
        self.last_disturbed = Some(now);
        if self.disturbed < windows_to_pause.max(1) {
            return false;
        }
        self.disturbed = 0;
        self.level = if self.until.is_some_and(|u| now < u + Self::MEMORY) {
            (self.level + 1).min(Self::MAX_LEVEL)
        } else {
            0
        };
        self.until = Some(now + Self::FIRST * (1u32 << self.level));
        true
    }
}

impl Default for SpinPause {
    fn default() -> Self {
        Self::new()
    }
}

/// Was a slow gap in the poll contention by another guest task? `before`
/// and `after` are this thread's involuntary context switches around it
/// (negative: unknown, taken as contention, the session-4 rule): only if
/// they grew did the guest kernel run something else on this CPU; a gap
/// without a switch is the host stealing the vCPU.
pub fn guest_contention(before: i64, after: i64) -> bool {
    before < 0 || after < 0 || after > before
}

/// The earliest spin window over the inputs for which `accepting` is true.
pub fn earliest_window(
    preds: &[ArrivalPredictor],
    accepting: &[bool],
    now_s: f64,
    cfg: &SpinConfig,
) -> Option<(f64, f64)> {
    let mut best: Option<(f64, f64)> = None;
    for (p, &a) in preds.iter().zip(accepting) {
        if !a {
            continue;
        }
        if let Some(w) = p.window(now_s, cfg) {
            if best.is_none_or(|b| w.0 < b.0) {
                best = Some(w);
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    const CFG: SpinConfig = SpinConfig {
        budget: Duration::from_micros(300),
        lead: Duration::from_micros(100),
    };

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    fn fed(times: &[f64]) -> ArrivalPredictor {
        let mut p = ArrivalPredictor::new();
        for &t in times {
            p.on_arrival(t);
        }
        p
    }

    #[test]
    fn a_regular_200_hz_input_is_predicted_after_min_agreeing_deltas() {
        // arrivals at 0, 5, 10, ... ms: the first delta seeds the period,
        // MIN_AGREEING more make it predictable
        let t: Vec<f64> = (0..=MIN_AGREEING as usize + 1)
            .map(|i| i as f64 * 0.005)
            .collect();
        let p = fed(&t[..MIN_AGREEING as usize + 1]);
        assert_eq!(p.agreeing, MIN_AGREEING - 1);
        assert_eq!(p.window(p.last_s, &CFG), None);
        let p = fed(&t);
        assert_eq!(p.agreeing, MIN_AGREEING);
        assert!(close(p.period_s, 0.005));
        // next arrival at last + 5 ms: window [last + 4.9 ms, last + 5.2 ms]
        let (s, e) = p.window(p.last_s + 0.001, &CFG).unwrap();
        assert!(close(s, p.last_s + 0.0049), "{s}");
        assert!(close(e, p.last_s + 0.0052), "{e}");
    }

    #[test]
    fn the_ewma_moves_by_alpha_of_the_deviation() {
        let mut p = fed(&[0.0, 0.010]); // period 10 ms
        p.on_arrival(0.022); // delta 12 ms: within OUTLIER
        assert!(close(p.period_s, 0.010 + ALPHA * 0.002));
        assert_eq!((p.agreeing, p.outliers), (1, 0));
    }

    #[test]
    fn outliers_do_not_move_the_estimate_until_the_rate_really_changed() {
        let mut p = fed(&[0.0, 0.005, 0.010, 0.015, 0.020, 0.025]);
        assert!(close(p.period_s, 0.005));
        // a pause of 50 ms: an outlier, not learnt; the phase re-anchors at
        // it (silent for more than 1 + MAX_MISSED periods), and with the
        // grid hold the next arrival is still predicted (session 3: not)
        let mut q = ArrivalPredictor::with_tuning(&SpinTuning::SESSION3);
        for t in [0.0, 0.005, 0.010, 0.015, 0.020, 0.025, 0.075] {
            q.on_arrival(t);
        }
        assert_eq!(q.window(0.076, &CFG), None);
        p.on_arrival(0.075);
        assert!(close(p.period_s, 0.005));
        assert_eq!(p.outliers, 1);
        assert!(close(p.phase_s, 0.075));
        let (s, _) = p.window(0.076, &CFG).unwrap();
        assert!(close(s, 0.0799), "{s}");
        // back to 5 ms: learnt again at once
        p.on_arrival(0.080);
        assert_eq!(p.outliers, 0);
        assert!(p.window(0.081, &CFG).is_some());
        // the source halves its rate: after RESTART_AFTER deltas of 10 ms the
        // estimate restarts at 10 ms
        let mut t = 0.080;
        for _ in 0..RESTART_AFTER {
            t += 0.010;
            p.on_arrival(t);
        }
        assert!(close(p.period_s, 0.010));
        assert_eq!(p.agreeing, 0);
    }

    #[test]
    fn a_missed_arrival_moves_the_window_one_period_on_then_gives_up() {
        let p = fed(&[0.0, 0.005, 0.010, 0.015, 0.020, 0.025]);
        let last = 0.025;
        // just after window 1 ended (last + 5.2 ms): window 2
        let (s, _) = p.window(last + 0.0052 + 1e-6, &CFG).unwrap();
        assert!(close(s, last + 0.0099), "{s}");
        // inside window 1: still window 1
        let (s, _) = p.window(last + 0.0050, &CFG).unwrap();
        assert!(close(s, last + 0.0049), "{s}");
        // window 1 + MAX_MISSED is the last one
        let k = (1 + MAX_MISSED) as f64;
        let (s, _) = p.window(last + (k - 1.0) * 0.005 + 0.0003, &CFG).unwrap();
        assert!(close(s, last + k * 0.005 - 0.0001), "{s}");
        assert_eq!(p.window(last + k * 0.005 + 0.0003, &CFG), None);
    }

    #[test]
    fn too_fast_or_too_slow_inputs_and_off_are_not_predicted() {
        // 1 ms period < budget / MAX_DUTY = 1.2 ms
        let t: Vec<f64> = (0..10).map(|i| i as f64 * 0.001).collect();
        assert!(close(CFG.min_period_s(), 0.0012));
        assert_eq!(fed(&t).window(0.0095, &CFG), None);
        // 1.5 ms period is predicted
        let t: Vec<f64> = (0..10).map(|i| i as f64 * 0.0015).collect();
        assert!(fed(&t).window(0.0136, &CFG).is_some());
        // 3 s period is not
        let t: Vec<f64> = (0..10).map(|i| i as f64 * 3.0).collect();
        assert_eq!(fed(&t).window(27.5, &CFG), None);
        // off
        let t: Vec<f64> = (0..10).map(|i| i as f64 * 0.005).collect();
        assert_eq!(fed(&t).window(0.046, &SpinConfig::OFF), None);
    }

    #[test]
    fn the_earliest_accepting_input_wins() {
        let a = fed(&(0..10).map(|i| i as f64 * 0.005).collect::<Vec<_>>()); // next 0.050
        let b = fed(&(0..10)
            .map(|i| 0.002 + i as f64 * 0.005)
            .collect::<Vec<_>>()); // next 0.052
        let now = 0.0465;
        let w = earliest_window(&[a, b], &[true, true], now, &CFG).unwrap();
        assert!(close(w.0, 0.0499), "{w:?}");
        let w = earliest_window(&[a, b], &[false, true], now, &CFG).unwrap();
        assert!(close(w.0, 0.0519), "{w:?}");
        assert_eq!(earliest_window(&[a, b], &[false, false], now, &CFG), None);
    }

    #[test]
    fn a_late_detected_arrival_moves_the_phase_by_the_gain_only() {
        // a 5 ms grid; the 7th arrival is detected 80 µs late (an event wake)
        let mut p = fed(&[0.0, 0.005, 0.010, 0.015, 0.020, 0.025]);
        assert!(close(p.phase_s, 0.025));
        p.on_arrival(0.030 + 80e-6);
        assert!(
            close(p.phase_s, 0.030 + PHASE_GAIN * 80e-6),
            "{}",
            p.phase_s
        );
        // the next window opens lead before 35 ms + 20 µs, not 35.08 ms
        let (s, _) = p.window(0.031, &CFG).unwrap();
        let period = p.period_s;
        assert!(close(s, p.phase_s + period - 0.0001), "{s}");
        // (the period estimate moved by ALPHA of the 80 µs too)
        assert!(close(s, 0.0349 + 20e-6 + ALPHA * 80e-6), "{s}");
        // the session-3 anchor (gain 1): at the late arrival itself
        let mut q = ArrivalPredictor::with_gain(SpinTuning::SESSION3.phase_gain);
        for t in [0.0, 0.005, 0.010, 0.015, 0.020, 0.025, 0.030 + 80e-6] {
            q.on_arrival(t);
        }
        assert!(close(q.phase_s, 0.030 + 80e-6));
        assert!(close(q.phase_s, q.last_s));
    }

    #[test]
    fn the_phase_converges_on_the_mean_of_a_jittery_grid() {
        // arrivals alternately on the grid and 60 µs late: the phase error
        // stays within [0, 60] µs and settles near the mean (30 µs) after a
        // few dozen arrivals (geometric, factor 1 - gain per arrival)
        let mut p = ArrivalPredictor::new();
        let mut t = 0.0;
        for i in 0..200 {
            t = i as f64 * 0.005 + if i % 2 == 1 { 60e-6 } else { 0.0 };
            p.on_arrival(t);
        }
        let grid = 199.0 * 0.005;
        let err = p.phase_s - grid;
        assert!((0.0..=60e-6).contains(&err), "{err}");
        // after an on-grid (even) and a late (odd) arrival the lock sits at
        // 60 µs·g/(2-g) (even) or 60 µs/(2-g) (odd) of the alternation
        let g = PHASE_GAIN;
        // (within the few µs by which the period estimate oscillates)
        assert!((err - 60e-6 / (2.0 - g)).abs() < 6e-6, "{err}");
        assert!(t > grid);
    }

    #[test]
    fn a_jump_of_the_grid_re_anchors_the_phase() {
        let mut p = fed(&[0.0, 0.005, 0.010, 0.015, 0.020, 0.025]);
        // 1.5 ms off the grid (> PHASE_RESET of 5 ms = 1 ms): held once,
        // re-anchored at the second in a row
        p.on_arrival(0.0315);
        assert!(close(p.phase_s, 0.025));
        assert_eq!(p.off_grid, 1);
        p.on_arrival(0.0365);
        assert!(close(p.phase_s, 0.0365));
        assert_eq!(p.off_grid, 0);
        // without the hold (session 3): re-anchored at once
        let mut q = ArrivalPredictor::with_tuning(&SpinTuning::SESSION3);
        for t in [0.0, 0.005, 0.010, 0.015, 0.020, 0.025, 0.0315] {
            q.on_arrival(t);
        }
        assert!(close(q.phase_s, 0.0315));
        // 0.9 ms off: still locked (moves by the gain)
        let mut q = fed(&[0.0, 0.005, 0.010, 0.015, 0.020, 0.025]);
        q.on_arrival(0.0309);
        assert!(close(q.phase_s, 0.030 + PHASE_GAIN * 0.0009));
        // a skipped sample (k = 2) keeps the lock on the grid
        let mut r = fed(&[0.0, 0.005, 0.010, 0.015, 0.020, 0.025]);
        r.on_arrival(0.035 + 40e-6);
        assert!(close(r.phase_s, 0.035 + PHASE_GAIN * 40e-6));
    }

    #[test]
    fn one_disturbed_window_does_not_pause_two_within_a_second_do() {
        let mut pause = SpinPause::new();
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        // windows_to_pause 2
        assert!(!pause.window_disturbed(t0, 2));
        assert!(!pause.paused(t0));
        // the next one 1.5 s later: isolated again, no pause
        assert!(!pause.window_disturbed(t0 + ms(1500), 2));
        assert!(!pause.paused(t0 + ms(1501)));
        // a second within 1 s: a 50 ms pause
        assert!(pause.window_disturbed(t0 + ms(1600), 2));
        assert!(pause.paused(t0 + ms(1649)));
        assert!(!pause.paused(t0 + ms(1651)));
        // two more within 1 s of that pause's end: 100 ms
        assert!(!pause.window_disturbed(t0 + ms(1700), 2));
        assert!(pause.window_disturbed(t0 + ms(1710), 2));
        assert!(pause.paused(t0 + ms(1809)));
        assert!(!pause.paused(t0 + ms(1811)));
    }

    #[test]
    fn session3_pauses_on_every_disturbed_window_doubling_up_to_3_2_s() {
        let mut pause = SpinPause::new();
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        let n = SpinTuning::SESSION3.windows_to_pause;
        assert!(pause.window_disturbed(t0, n));
        assert!(pause.paused(t0 + ms(49)) && !pause.paused(t0 + ms(51)));
        // contended again right after each pause: 100, 200, ... 3200 ms
        let mut t = t0 + ms(50);
        for level in 1..=7u32 {
            assert!(pause.window_disturbed(t, n));
            let len = ms(50 * (1 << level.min(6)));
            assert!(pause.paused(t + len - ms(1)), "level {level}");
            assert!(!pause.paused(t + len + ms(1)), "level {level}");
            t += len;
        }
        // quiet for more than 1 s after the end of a pause: back to 50 ms
        t += ms(1100);
        assert!(pause.window_disturbed(t, n));
        assert!(!pause.paused(t + ms(51)));
    }

    #[test]
    fn the_default_pauses_on_the_third_disturbed_window_within_a_second() {
        let n = SpinTuning::DEFAULT.windows_to_pause;
        assert_eq!(n, 3);
        let mut pause = SpinPause::new();
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        // hiccups 0.6 s apart: each within 1 s of the last, the third pauses
        assert!(!pause.window_disturbed(t0, n));
        assert!(!pause.window_disturbed(t0 + ms(600), n));
        assert!(pause.window_disturbed(t0 + ms(1200), n));
        assert!(pause.paused(t0 + ms(1249)) && !pause.paused(t0 + ms(1251)));
        // hiccups 1.1 s apart never pause
        let mut pause = SpinPause::new();
        for i in 0..10u64 {
            assert!(!pause.window_disturbed(t0 + ms(1100 * i), n));
        }
        // a loaded core (every 5 ms window disturbed): paused at the third
        let mut pause = SpinPause::new();
        assert!(!pause.window_disturbed(t0, n));
        assert!(!pause.window_disturbed(t0 + ms(5), n));
        assert!(pause.window_disturbed(t0 + ms(10), n));
    }

    #[test]
    fn a_late_sender_and_its_catch_up_keep_the_grid_and_the_prediction() {
        // 200 Hz grid; sample 6 comes 3.5 ms late (the sender woke late), 7 on
        // the grid again (it catches up)
        let mut p = fed(&[0.0, 0.005, 0.010, 0.015, 0.020, 0.025]);
        p.on_arrival(0.0335);
        assert_eq!((p.outliers, p.off_grid), (1, 1)); // 8.5 ms delta: outlier
        assert!(close(p.phase_s, 0.025)); // held
                                          // still predicted: the window of the on-grid 35 ms arrival
        let (s, _) = p.window(0.0336, &CFG).unwrap();
        assert!(close(s, 0.0349), "{s}");
        p.on_arrival(0.035); // 2 ms delta: outlier again, on the grid
        assert_eq!((p.outliers, p.off_grid), (2, 0));
        assert!(close(p.phase_s, 0.035));
        let (s, _) = p.window(0.0351, &CFG).unwrap();
        assert!(close(s, 0.0399), "{s}");
        p.on_arrival(0.040);
        assert_eq!(p.outliers, 0);
        assert!(close(p.period_s, 0.005)); // never learnt the outliers
                                           // session 3: no prediction after the late one, re-anchored on it
        let mut q = ArrivalPredictor::with_tuning(&SpinTuning::SESSION3);
        for t in [0.0, 0.005, 0.010, 0.015, 0.020, 0.025, 0.0335] {
            q.on_arrival(t);
        }
        assert_eq!(q.window(0.0336, &CFG), None);
        assert!(close(q.phase_s, 0.0335));
        // a third outlier in a row (the rate changed) stops the prediction
        let mut r = fed(&[0.0, 0.005, 0.010, 0.015, 0.020, 0.025]);
        for t in [0.035, 0.045, 0.055] {
            r.on_arrival(t);
        }
        assert_eq!(r.outliers, 3);
        assert_eq!(r.window(0.0551, &CFG), None);
    }

    #[test]
    fn the_default_is_session4_plus_the_session5_rules() {
        let d = SpinTuning::DEFAULT;
        let s4 = SpinTuning::SESSION4;
        assert_eq!(
            (d.slow_per_window, d.windows_to_pause, d.hold_grid),
            (s4.slow_per_window, s4.windows_to_pause, s4.hold_grid)
        );
        assert_eq!(s4.slow_yield, Duration::from_micros(50));
        assert_eq!(d.slow_yield, s4.slow_yield);
        assert!(d.envelope && d.wake_margin && d.guest_only);
        assert!(d.yield_every.is_zero());
        assert!(!s4.envelope && !s4.wake_margin && !s4.guest_only);
        assert!(s4.yield_every.is_zero());
        // ArrivalPredictor::new() is the session-4 (mean) lock
        assert!(!ArrivalPredictor::new().envelope);
        assert!(ArrivalPredictor::with_tuning(&d).envelope);
    }

    fn fed_env(times: &[f64]) -> ArrivalPredictor {
        let mut p = ArrivalPredictor::with_tuning(&SpinTuning::DEFAULT);
        for &t in times {
            p.on_arrival(t);
        }
        p
    }

    #[test]
    fn the_envelope_moves_by_half_an_early_residual_and_a_sixteenth_of_a_clipped_late_one() {
        let grid = [0.0, 0.005, 0.010, 0.015, 0.020, 0.025];
        // on the grid: phase exact, period exact
        let p = fed_env(&grid);
        assert!(close(p.phase_s, 0.025) && close(p.period_s, 0.005));
        // 80 µs early: the phase moves to 40 µs early
        let mut q = p;
        q.on_arrival(0.030 - 80e-6);
        assert!(close(q.phase_s, 0.030 - 40e-6), "{}", q.phase_s);
        // 40 µs late: by a sixteenth, 2.5 µs
        let mut q = p;
        q.on_arrival(0.030 + 40e-6);
        assert!(close(q.phase_s, 0.030 + 2.5e-6), "{}", q.phase_s);
        // 300 µs late (within PHASE_RESET): clipped at 50 µs, by 3.125 µs
        let mut q = p;
        q.on_arrival(0.030 + 300e-6);
        assert!(close(q.phase_s, 0.030 + 3.125e-6), "{}", q.phase_s);
        // the mean lock moves by PHASE_GAIN of 300 µs
        let mut m = fed(&grid);
        m.on_arrival(0.030 + 300e-6);
        assert!(close(m.phase_s, 0.030 + PHASE_GAIN * 300e-6));
    }

    #[test]
    fn a_burst_of_late_arrivals_does_not_drag_the_envelope_window_past_the_grid() {
        // 200 Hz; after 30 on-grid arrivals (the edge's own period has taken
        // over) the sender is 600 µs late ten times in a row, then on time
        // again.
        let wide = SpinConfig {
            budget: Duration::from_micros(500),
            lead: Duration::from_micros(250),
        };
        let short_lead = SpinConfig {
            budget: Duration::from_micros(500),
            lead: Duration::from_micros(100),
        };
        let mut t: Vec<f64> = (0..30).map(|i| i as f64 * 0.005).collect();
        t.extend((30..40).map(|i| i as f64 * 0.005 + 600e-6));
        let env = fed_env(&t);
        let mean = fed(&t);
        let next_grid = 40.0 * 0.005;
        let now = 39.0 * 0.005 + 700e-6;
        // envelope: each late arrival moved the phase by 3.125 µs; the
        // first one's 5.6 ms delta moved the period by ALPHA · 50 µs (clip)
        // = 6.25 µs, and the 5 ms deltas after it moved it back by 1/8 of
        // its excess each: the phase gained 6.25·(7/8)^j (j = 0..8) more,
        // and the prediction adds the excess 6.25·(7/8)^9:
        // 31.25 + 50·(1 - (7/8)^10) = 68.1 µs late
        let late_s = env.next_predicted_s() - next_grid;
        let want = 31.25e-6 + 50e-6 * (1.0 - 0.875f64.powi(10));
        assert!((late_s - want).abs() < 0.01e-6, "{late_s} {want}");
        // the on-time sample is inside its window even with a 100 µs lead
        for cfg in [wide, short_lead] {
            let (s, e) = env.window(now, &cfg).unwrap();
            assert!(s < next_grid && next_grid < e, "{s} {e}");
        }
        // the mean lock followed the late sender (1 - 0.75^10 of 600 µs,
        // plus what the 5.6 ms delta added to the period estimate) and the
        // on-time sample comes before its window opens (`early`)
        let (s, _) = mean.window(now, &wide).unwrap();
        assert!(s > next_grid, "{s}");
    }

    #[test]
    fn the_envelope_follows_a_shifted_grid_and_learns_its_period() {
        let base: Vec<f64> = (0..30).map(|i| i as f64 * 0.005).collect();
        // the grid moves 300 µs earlier: followed within 11 µs after 10
        // arrivals (the early step halves the error; the -300 µs delta
        // moved the period by -6.25 µs, clipped, which the next deltas undo)
        let mut p = fed_env(&base);
        for i in 30..40 {
            p.on_arrival(i as f64 * 0.005 - 300e-6);
        }
        let err = p.next_predicted_s() - (40.0 * 0.005 - 300e-6);
        assert!(err < 0.0 && err > -11e-6, "{err}");
        // 300 µs later: the phase climbs 3.125 µs per arrival (its period
        // clipped at 50 µs: +6.25 µs once, then back): after 60 arrivals
        // within 65 µs, after 120 within 2 µs
        let mut p = fed_env(&base);
        for i in 30..90 {
            p.on_arrival(i as f64 * 0.005 + 300e-6);
        }
        let err = p.next_predicted_s() - (90.0 * 0.005 + 300e-6);
        assert!(err < 0.0 && err > -65e-6, "{err}");
        for i in 90..150 {
            p.on_arrival(i as f64 * 0.005 + 300e-6);
        }
        let err = p.next_predicted_s() - (150.0 * 0.005 + 300e-6);
        assert!(err.abs() < 2e-6, "{err}");
        // a sender 10 µs per period slower than learnt (within the period
        // clip): the grid's period converges on 5.010 ms and the prediction
        // on the arrivals
        let mut p = fed_env(&base);
        let t_end = base[29];
        for j in 1..=400 {
            p.on_arrival(t_end + j as f64 * 0.005010);
        }
        assert!(
            (p.grid_period() - 0.005010).abs() < 1e-9,
            "{}",
            p.grid_period()
        );
        let err = p.next_predicted_s() - (t_end + 401.0 * 0.005010);
        assert!(err.abs() < 1e-6, "{err}");
    }

    #[test]
    fn the_envelope_settles_near_the_early_edge_of_a_jittery_grid() {
        // arrivals uniformly 0..60 µs late (a deterministic LCG): the mean
        // lock sits near the mean lateness (30 µs), the envelope near the
        // early edge (below 15 µs on average), and its period within the EWMA's noise (5 µs)
        let mut seed = 12345u64;
        let mut late = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 * 60e-6
        };
        let mut env = ArrivalPredictor::with_tuning(&SpinTuning::DEFAULT);
        let mut mean = ArrivalPredictor::with_tuning(&SpinTuning::SESSION4);
        let (mut e_env, mut e_mean) = (0.0, 0.0);
        for i in 0..400 {
            let t = i as f64 * 0.005 + late();
            env.on_arrival(t);
            mean.on_arrival(t);
            if i >= 300 {
                e_env += (env.phase_s - i as f64 * 0.005) / 100.0;
                e_mean += (mean.phase_s - i as f64 * 0.005) / 100.0;
            }
        }
        assert!(e_env > 0.0 && e_env < 15e-6, "{e_env}");
        assert!(e_mean > 22e-6 && e_mean < 38e-6, "{e_mean}");
        assert!(
            (env.grid_period() - 0.005).abs() < 5e-6,
            "{}",
            env.grid_period()
        );
    }

    #[test]
    fn wake_lateness_gives_its_high_quantile_capped_and_forgets_a_burst() {
        let mut w = WakeLateness::new();
        assert_eq!(w.margin_s(1.0), 0.0);
        for _ in 0..WAKE_MIN_SAMPLES - 1 {
            w.record(35e-6);
        }
        assert_eq!(w.margin_s(1.0), 0.0); // too few yet
        for _ in 0..200 {
            w.record(35e-6);
        }
        // every wake in the 30..40 µs bin: the upper edge
        assert!(close(w.quantile_s(WAKE_QUANTILE), 40e-6));
        assert!(close(w.margin_s(1.0), 40e-6));
        assert!(close(w.margin_s(20e-6), 20e-6));
        // a burst of 10 wakes 200 µs late: ~9.4 % of the weight, above 2 %
        for _ in 0..10 {
            w.record(200e-6);
        }
        assert!(close(w.margin_s(1.0), 210e-6));
        // forgotten once its weight is below 2 % of ~128: 9.65·(127/128)^k
        // < 2.56 for k > 169
        for _ in 0..150 {
            w.record(35e-6);
        }
        assert!(close(w.margin_s(1.0), 210e-6));
        for _ in 0..50 {
            w.record(35e-6);
        }
        assert!(close(w.margin_s(1.0), 40e-6));
        // beyond the last bin (and a non-finite value): the last bin
        let mut w = WakeLateness::new();
        for _ in 0..10 {
            w.record(1.0);
        }
        w.record(f64::INFINITY);
        assert!(close(w.quantile_s(0.5), WAKE_BINS as f64 * WAKE_BIN_S));
        // negative (a clock step): the first bin
        let mut w = WakeLateness::new();
        for _ in 0..10 {
            w.record(-1e-3);
        }
        assert!(close(w.quantile_s(0.98), WAKE_BIN_S));
    }

    #[test]
    fn only_a_switch_to_another_guest_task_is_contention() {
        assert!(guest_contention(5, 6));
        assert!(!guest_contention(5, 5)); // the host stole the vCPU
        assert!(guest_contention(-1, 5)); // unknown: as session 4
        assert!(guest_contention(5, -1));
    }
}
