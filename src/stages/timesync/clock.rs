//! The clock model of the time-sync stage: a sensor's own clock mapped to
//! GNSS time by an offset and a drift,
//!
//! ```text
//! gnss = local + a + b · (local − l̄)
//! ```
//!
//! fitted by least squares over the last `window` [`crate::msg::TimeMark`]s
//! of that clock: with x_k = local_k − l̄ (l̄ the mean local time of the
//! window) and y_k = gnss_k − local_k, a = ȳ and b = Σ x_k y_k / Σ x_k².
//! Centring on l̄ keeps the normal equations well conditioned over hours of
//! data. The fit is recomputed from a fixed ring at every mark (a mark is
//! about once a second; nothing is allocated).
//!
//! A mark whose y misses the prediction of the current model by more than
//! the jump threshold is a **clock jump**: it is counted and logged with its
//! size, and the window restarts at that mark, keeping the drift (a jump
//! steps the clock, it does not change its rate). A mark whose local time
//! does not increase is refused and counted.

/// The model as it stood after one mark: gnss = local + offset_s +
/// drift · (local − t_ref_s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockModel {
    pub t_ref_s: f64,
    pub offset_s: f64,
    /// Rate error, dimensionless (50 ppm = 50e-6).
    pub drift: f64,
}

impl ClockModel {
    /// A fixed offset, no drift.
    pub const fn offset(offset_s: f64) -> Self {
        Self {
            t_ref_s: 0.0,
            offset_s,
            drift: 0.0,
        }
    }

    /// GNSS time of the local time `local_s`.
    pub fn to_gnss(&self, local_s: f64) -> f64 {
        local_s + self.offset_s + self.drift * (local_s - self.t_ref_s)
    }

    /// The offset gnss − local at local time `local_s`.
    pub fn offset_at(&self, local_s: f64) -> f64 {
        self.to_gnss(local_s) - local_s
    }
}

/// What a mark did to the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MarkOutcome {
    Fitted,
    /// The clock stepped by `step_s` (observed minus predicted offset).
    Jump {
        step_s: f64,
    },
    /// Local time not after the previous mark's: refused.
    Refused,
}

/// Most marks a fit window holds.
pub const MAX_WINDOW: usize = 1024;

/// The windowed least-squares fit of one clock (module docs).
#[derive(Debug, Clone)]
pub struct ClockFit {
    /// (local, gnss − local) of the window, oldest first from `head`.
    ring: Box<[(f64, f64); MAX_WINDOW]>,
    head: usize,
    len: usize,
    window: usize,
    jump_s: f64,
    model: Option<ClockModel>,
    last_local: f64,
    pub marks: u64,
    pub jumps: u64,
    pub refused: u64,
    /// The last jump's size, s.
    pub last_jump_s: f64,
    /// The last mark's residual against the model before it, s.
    pub last_residual_s: f64,
}

impl ClockFit {
    /// A fit over the last `window` marks (2..=[`MAX_WINDOW`]); a residual
    /// over `jump_s` is a jump.
    pub fn new(window: usize, jump_s: f64) -> Self {
        Self {
            ring: Box::new([(0.0, 0.0); MAX_WINDOW]),
            head: 0,
            len: 0,
            window: window.clamp(2, MAX_WINDOW),
            jump_s,
            model: None,
            last_local: f64::NEG_INFINITY,
            marks: 0,
            jumps: 0,
            refused: 0,
            last_jump_s: 0.0,
            last_residual_s: 0.0,
        }
    }

    /// Local time of the newest fitted mark, s (−∞ before the first).
    pub fn last_local_s(&self) -> f64 {
        self.last_local
    }

    /// Marks in the current fit window.
    pub fn window_marks(&self) -> usize {
        self.len
    }

    /// The current model (none before the first mark).
    pub fn model(&self) -> Option<ClockModel> {
        self.model
    }

    /// Adds the mark (local, gnss) and refits.
    pub fn add(&mut self, local_s: f64, gnss_s: f64) -> MarkOutcome {
        if !(local_s > self.last_local) || !gnss_s.is_finite() {
            self.refused += 1;
            return MarkOutcome::Refused;
        }
        self.last_local = local_s;
        self.marks += 1;
        let y = gnss_s - local_s;
        let mut outcome = MarkOutcome::Fitted;
        if let Some(m) = self.model {
            let r = y - m.offset_at(local_s);
            self.last_residual_s = r;
            if r.abs() > self.jump_s {
                self.jumps += 1;
                self.last_jump_s = r;
                self.len = 0;
                self.head = 0;
                outcome = MarkOutcome::Jump { step_s: r };
            }
        }
        let keep_drift = self.model.map_or(0.0, |m| m.drift);
        if self.len == self.window {
            self.head = (self.head + 1) % MAX_WINDOW;
            self.len -= 1;
        }
        self.ring[(self.head + self.len) % MAX_WINDOW] = (local_s, y);
        self.len += 1;
        self.model = Some(self.fit(keep_drift));
        outcome
    }

    fn fit(&self, prior_drift: f64) -> ClockModel {
        let n = self.len as f64;
        let it = || (0..self.len).map(|k| self.ring[(self.head + k) % MAX_WINDOW]);
        let l_mean = it().map(|(l, _)| l).sum::<f64>() / n;
        let y_mean = it().map(|(_, y)| y).sum::<f64>() / n;
        if self.len < 2 {
            return ClockModel {
                t_ref_s: l_mean,
                offset_s: y_mean,
                drift: prior_drift,
            };
        }
        let (mut sxy, mut sxx) = (0.0, 0.0);
        for (l, y) in it() {
            let x = l - l_mean;
            sxy += x * (y - y_mean);
            sxx += x * x;
        }
        ClockModel {
            t_ref_s: l_mean,
            offset_s: y_mean,
            drift: if sxx > 0.0 { sxy / sxx } else { prior_drift },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sensor clock that runs `drift` fast and is `offset_s` behind GNSS
    /// time at gnss = 0: local = (gnss − offset_s)·(1 + drift). Its exact
    /// inverse is gnss = local/(1 + drift) + offset_s.
    fn local_of(gnss: f64, offset_s: f64, drift: f64) -> f64 {
        (gnss - offset_s) * (1.0 + drift)
    }

    #[test]
    fn recovers_a_0_3_s_offset_and_50_ppm_drift_to_better_than_0_1_ms() {
        let (off, drift) = (0.3, 50e-6);
        let mut f = ClockFit::new(60, 0.01);
        let t0 = 345_600.0; // a GNSS time of week, s
        let mut worst: f64 = 0.0;
        for k in 0..600 {
            let g = t0 + k as f64;
            assert_ne!(f.add(local_of(g, off, drift), g), MarkOutcome::Refused);
            // a sample half a second after the mark, mapped by the model
            // as it stands (extrapolated)
            let g_s = g + 0.5;
            let l_s = local_of(g_s, off, drift);
            if k >= 2 {
                worst = worst.max((f.model().unwrap().to_gnss(l_s) - g_s).abs());
            }
        }
        assert!(worst < 1e-4, "worst mapping error {worst} s");
        // the fitted drift, as the rate of gnss against local: 1/(1+d) − 1
        let m = f.model().unwrap();
        let want = 1.0 / (1.0 + drift) - 1.0;
        assert!((m.drift - want).abs() < 1e-9, "drift {} vs {want}", m.drift);
        assert_eq!(f.jumps, 0);
    }

    #[test]
    fn an_injected_1_s_jump_is_reported_with_its_size_and_the_fit_recovers() {
        let mut f = ClockFit::new(60, 0.01);
        let mut jump = None;
        for k in 0..120 {
            let g = 1000.0 + k as f64;
            let mut l = local_of(g, 0.3, 50e-6);
            if k >= 60 {
                l += 1.0; // the sensor clock steps 1 s ahead
            }
            if let MarkOutcome::Jump { step_s } = f.add(l, g) {
                jump = Some((k, step_s));
            }
        }
        let (k, step) = jump.expect("the jump is reported");
        assert_eq!(k, 60);
        assert!((step + 1.0).abs() < 1e-3, "step {step}");
        assert_eq!(f.jumps, 1);
        let g = 1119.5;
        let l = local_of(g, 0.3, 50e-6) + 1.0;
        assert!((f.model().unwrap().to_gnss(l) - g).abs() < 1e-4);
    }

    #[test]
    fn a_mark_that_does_not_advance_the_local_clock_is_refused() {
        let mut f = ClockFit::new(10, 0.01);
        assert_eq!(f.add(5.0, 5.3), MarkOutcome::Fitted);
        assert_eq!(f.add(5.0, 5.3), MarkOutcome::Refused);
        assert_eq!(f.add(4.0, 4.3), MarkOutcome::Refused);
        assert_eq!(f.refused, 2);
        assert!((f.model().unwrap().offset_at(5.0) - 0.3).abs() < 1e-12);
    }
}
