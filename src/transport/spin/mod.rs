//! Adaptive, bounded spin before a predicted arrival (the per-hop latency
//! of a periodic input, e.g. 200 Hz IMU).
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

use std::time::Duration;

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

mod pause;
mod predictor;
#[cfg(test)]
mod tests;
mod tuning;
mod wake;

pub use pause::SpinPause;
pub use predictor::ArrivalPredictor;
pub use tuning::SpinTuning;
pub use wake::WakeLateness;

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

/// Was a slow gap in the poll contention by another guest task? `before`
/// and `after` are this thread's involuntary context switches around it
/// (negative: unknown, taken as contention, as without [`SpinTuning::guest_only`]): only if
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
