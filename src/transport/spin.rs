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
        }
    }

    /// Input data seen at `t_s` (the first message of a wake).
    pub fn on_arrival(&mut self, t_s: f64) {
        if self.last_s.is_nan() {
            self.last_s = t_s;
            return;
        }
        let d = t_s - self.last_s;
        if d <= 0.0 {
            return; // same wake, or a clock step: nothing to learn
        }
        self.last_s = t_s;
        if self.period_s.is_nan() {
            self.period_s = d;
            return;
        }
        if d <= self.period_s * OUTLIER && d >= self.period_s / OUTLIER {
            self.period_s += ALPHA * (d - self.period_s);
            self.agreeing = self.agreeing.saturating_add(1);
            self.outliers = 0;
        } else {
            self.outliers += 1;
            if self.outliers >= RESTART_AFTER {
                self.period_s = d;
                self.agreeing = 0;
                self.outliers = 0;
            }
        }
    }

    /// The spin window `(start_s, end_s)` of the next predicted arrival
    /// whose window has not ended at `now_s`, or None when this input is not
    /// predictable (too few agreeing deltas, too fast, too slow, or silent for
    /// more than [`MAX_MISSED`] predicted arrivals).
    pub fn window(&self, now_s: f64, cfg: &SpinConfig) -> Option<(f64, f64)> {
        if !cfg.enabled() || self.agreeing < MIN_AGREEING || self.outliers > 0 {
            return None;
        }
        let p = self.period_s;
        if !(p >= cfg.min_period_s() && p <= MAX_PERIOD_S) {
            return None;
        }
        let lead = cfg.lead.as_secs_f64();
        let budget = cfg.budget.as_secs_f64();
        // window k (k >= 1): [last + k p - lead, last + k p - lead + budget]
        let first_open = ((now_s - self.last_s + lead - budget) / p).floor() + 1.0;
        let k = first_open.max(1.0);
        if k > (1 + MAX_MISSED) as f64 {
            return None;
        }
        let start = self.last_s + k * p - lead;
        Some((start, start + budget))
    }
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
        // a pause of 50 ms: an outlier, not learnt, and no prediction meanwhile
        p.on_arrival(0.075);
        assert!(close(p.period_s, 0.005));
        assert_eq!(p.outliers, 1);
        assert_eq!(p.window(0.076, &CFG), None);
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
}
