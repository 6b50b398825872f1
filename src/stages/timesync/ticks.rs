//! Sample times of a regular sampler recovered from quantized time tags.
//!
//! UBX ESF time tags count 1 ms ticks, and a 200 Hz IMU samples every 5 ms
//! of its own clock: each stamp is the true time rounded to the tick, off by
//! up to ±τ/2, so a stamped interval is off by up to one tick τ (20 % of
//! 5 ms). The mechanization integrates gravity over the stamped interval, so
//! one interval a tick long or short puts g·τ ≈ 9.8 mm/s into the vertical
//! velocity, which the filter then removes over seconds: the stamps' own
//! quantization made the live UBX height differ from the file run by tens of
//! millimetres (`docs/receivers.md`, "Time tags").
//!
//! A regular sampler's times lie on a line, t_k = a + b·k over the sample
//! index k (b the interval on the sensor clock, which drifts against the
//! nominal one). With a drift d the rounding error walks through a whole
//! tick every τ/d seconds (20 s at 50 ppm), so the stamps' errors average
//! out over a few such periods: the line is fitted by exponentially weighted
//! least squares with a time constant of [`TIME_CONSTANT_S`] (a recursive
//! form: O(1) per sample, nothing stored), and each sample gets the line's
//! value at its index, kept within one tick of its own stamp (the stamp is
//! within τ/2 of the truth, so a fit gone wrong cannot take a sample far). A hole (a stamped interval of n nominal intervals) advances k by
//! n. A stamp more than two ticks off the line (the sampler is not regular,
//! or the clock stepped) restarts the fit, as a clock jump does.

/// Time constant of the line fit, s of data.
pub const TIME_CONSTANT_S: f64 = 60.0;

/// The recovered times of one sampler's quantized stamps.
#[derive(Debug, Clone)]
pub struct TickSmoother {
    nominal_dt_s: f64,
    tick_s: f64,
    /// Forgetting factor per sample.
    lambda: f64,
    k: u64,
    last_stamp_s: Option<f64>,
    /// Weighted sums of the fit of y = stamp − k·Δ over x = k·Δ.
    w: f64,
    mean_x: f64,
    mean_y: f64,
    cxx: f64,
    cxy: f64,
    restarts: u64,
}

impl TickSmoother {
    /// A sampler of nominal interval `nominal_dt_s` stamped in ticks of
    /// `tick_s`.
    pub fn new(nominal_dt_s: f64, tick_s: f64) -> Self {
        Self {
            nominal_dt_s,
            tick_s,
            lambda: 1.0 - nominal_dt_s / TIME_CONSTANT_S,
            k: 0,
            last_stamp_s: None,
            w: 0.0,
            mean_x: 0.0,
            mean_y: 0.0,
            cxx: 0.0,
            cxy: 0.0,
            restarts: 0,
        }
    }

    /// The line's y at x (the mean before two samples).
    fn line(&self, x: f64) -> f64 {
        let b = if self.cxx > 0.0 {
            self.cxy / self.cxx
        } else {
            0.0
        };
        self.mean_y + b * (x - self.mean_x)
    }

    /// The recovered time of the sample stamped `stamp_s` (stamps in
    /// increasing order).
    pub fn time(&mut self, stamp_s: f64) -> f64 {
        if let Some(prev) = self.last_stamp_s {
            let n = ((stamp_s - prev) / self.nominal_dt_s).round().max(1.0);
            self.k += n as u64;
        }
        self.last_stamp_s = Some(stamp_s);
        let x = self.k as f64 * self.nominal_dt_s;
        let y = stamp_s - x;
        if self.w > 0.0 && (y - self.line(x)).abs() > 2.0 * self.tick_s {
            self.restarts += 1;
            self.w = 0.0;
            self.cxx = 0.0;
            self.cxy = 0.0;
        }
        // weighted Welford update
        self.w = self.w * self.lambda + 1.0;
        let dx = x - self.mean_x;
        let dy = y - self.mean_y;
        self.mean_x += dx / self.w;
        self.mean_y += dy / self.w;
        self.cxx = self.cxx * self.lambda + dx * (x - self.mean_x);
        self.cxy = self.cxy * self.lambda + dx * (y - self.mean_y);
        let t = x + self.line(x);
        t.clamp(stamp_s - self.tick_s, stamp_s + self.tick_s)
    }

    /// Restarts of the fit (stamps more than two ticks off the line).
    pub fn restarts(&self) -> u64 {
        self.restarts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 200 Hz sampler on a clock 50 ppm fast, 0.3 s off, stamped in 1 ms
    /// ticks: after two time constants the recovered times are within
    /// 0.1 ms of the true ones (the stamps: 0.5 ms), and every recovered
    /// interval within 0.3 µs of the true 5.00025 ms (the stamped ones are 4,
    /// 5 or 6 ms).
    #[test]
    fn a_regular_samplers_times_are_recovered_from_1_ms_stamps_to_microseconds() {
        let (dt, tick, drift) = (0.005, 1e-3, 50e-6);
        let mut s = TickSmoother::new(dt, tick);
        let truth = |k: u64| 0.3 + 1000.0 + k as f64 * dt * (1.0 + drift);
        let (mut worst_t, mut worst_dt, mut worst_stamped_dt) = (0.0f64, 0.0f64, 0.0f64);
        let mut prev: Option<(f64, f64)> = None;
        for k in 0..100_000u64 {
            let t = truth(k);
            let stamp = (t / tick).round() * tick;
            let r = s.time(stamp);
            assert!((r - stamp).abs() <= tick + 1e-12);
            if k >= 2 * (TIME_CONSTANT_S / dt) as u64 {
                worst_t = worst_t.max((r - t).abs());
                let (pr, ps) = prev.unwrap();
                worst_dt = worst_dt.max((r - pr - dt * (1.0 + drift)).abs());
                worst_stamped_dt = worst_stamped_dt.max((stamp - ps - dt * (1.0 + drift)).abs());
            }
            prev = Some((r, stamp));
        }
        println!("worst time error {worst_t} s, interval {worst_dt} s");
        // measured 78 µs and 0.14 µs (the stamps: 500 µs and 1 ms)
        assert!(worst_t < 1e-4, "worst time error {worst_t} s");
        assert!(worst_dt < 0.3e-6, "worst interval error {worst_dt} s");
        assert!(
            worst_stamped_dt > 0.9e-3,
            "the stamps alone: {worst_stamped_dt} s"
        );
        assert_eq!(s.restarts(), 0);
    }

    #[test]
    fn a_hole_advances_the_index_and_a_clock_step_restarts_the_fit() {
        let (dt, tick) = (0.005, 1e-3);
        let mut s = TickSmoother::new(dt, tick);
        let stamp = |t: f64| (t / tick).round() * tick;
        for k in 0..1000 {
            s.time(stamp(k as f64 * dt + 0.0003));
        }
        // 20 samples missing: the line goes on across the hole (with no
        // drift the stamps' rounding is a constant −0.3 ms: the line is the
        // stamps')
        let t = 1019.0 * dt + 0.0003;
        assert!((s.time(stamp(t)) - stamp(t)).abs() < 1e-9);
        assert_eq!(s.restarts(), 0);
        // the clock steps 3 ms (not a whole number of intervals): the fit
        // restarts, the stamp is kept
        let t2 = 1020.0 * dt + 0.0033;
        assert_eq!(s.time(stamp(t2)), stamp(t2));
        assert_eq!(s.restarts(), 1);
    }
}
