//! The recent timer wake-up lateness of a thread ([`WakeLateness`]).

use super::*;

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
