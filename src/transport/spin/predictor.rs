//! The arrival predictor of one input: period EWMA and phase lock.

use super::*;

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
