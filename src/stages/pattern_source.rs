//! `pattern_source`: a synthetic IMU source for soak tests and benchmarks.
//! Publishes `count` ImuSamples at `t = t0_s + i * dt_s` with a deterministic
//! increment pattern; `rate_hz = 0` publishes as fast as the channel accepts,
//! otherwise paced to the wall clock. `batch` bounds the samples per loop
//! wake. Settings: `railnav stages pattern_source`.

use crate::msg::*;
use crate::stages::api::{
    DefaultIs, Output, PortSpec, Role, Setting, SettingError, Stage, StageContext, StageSpec, Ty,
};

pub const SPEC: StageSpec = StageSpec {
    kind: "pattern_source",
    description: "synthetic IMU samples (soak tests, benchmarks)",
    inputs: &[],
    outputs: &[PortSpec::required("imu", MsgKind::Imu)],
    settings: SETTINGS,
    role: Role::Source,
};

const SETTINGS: &[Setting] = &[
    Setting::new(
        "count",
        Ty::Count,
        DefaultIs::Count(1000),
        "samples",
        "samples published in all",
    ),
    Setting::new(
        "dt_s",
        Ty::Number,
        DefaultIs::Number(0.005),
        "s",
        "sample interval (> 0)",
    ),
    Setting::new(
        "t0_s",
        Ty::Number,
        DefaultIs::Number(0.0),
        "s",
        "time of the first sample",
    ),
    Setting::new(
        "rate_hz",
        Ty::Number,
        DefaultIs::Number(0.0),
        "Hz",
        "wall-clock pace (0 = as fast as the channel accepts)",
    ),
    Setting::new(
        "batch",
        Ty::Count,
        DefaultIs::Count(1024),
        "samples",
        "samples per loop wake (at least 1)",
    ),
];

pub struct PatternSource {
    count: u64,
    dt_s: f64,
    t0_s: f64,
    rate_hz: f64,
    batch: u64,
    next: u64,
    start_s: Option<f64>,
}

impl PatternSource {
    pub fn new(settings: &toml::Table, _ctx: &StageContext) -> anyhow::Result<Self> {
        let st = SPEC.read(settings)?;
        let count = st.u64("count")?;
        let dt_s = st.f64("dt_s")?;
        if !(dt_s > 0.0) {
            return Err(
                SettingError::new("dt_s", "expected a positive interval in seconds").into(),
            );
        }
        let rate_hz = st.f64("rate_hz")?;
        if !(rate_hz >= 0.0) {
            return Err(
                SettingError::new("rate_hz", "expected >= 0 (0 = as fast as possible)").into(),
            );
        }
        let batch = st.u64("batch")?.max(1);
        Ok(Self {
            count,
            dt_s,
            t0_s: st.f64("t0_s")?,
            rate_hz,
            batch,
            next: 0,
            start_s: None,
        })
    }

    /// The i-th sample (pure function of i: deterministic across transports).
    pub fn sample(&self, i: u64) -> ImuSample {
        let x = i as f64;
        ImuSample {
            header: Header {
                t_s: self.t0_s + x * self.dt_s,
                ..Default::default()
            },
            dtheta_rad: [1e-5 * (x * 0.01).sin(), 2e-5, -1e-5 * (x * 0.02).cos()],
            dvel_mps: [1e-3, 0.0, -9.80665 * self.dt_s],
            dt_s: if i == 0 { 0.0 } else { self.dt_s },
            status: 0,
            _pad: 0,
        }
    }
}

impl Stage for PatternSource {
    fn on_tick(&mut self, now_s: f64, out: &mut dyn Output) -> anyhow::Result<()> {
        // (after a fast-forward to sample `next`, the pace continues from there)
        let (next, rate) = (self.next, self.rate_hz);
        let start = *self.start_s.get_or_insert_with(|| {
            if rate > 0.0 {
                now_s - next as f64 / rate
            } else {
                now_s
            }
        });
        let due = if self.rate_hz > 0.0 {
            (((now_s - start) * self.rate_hz) as u64 + 1).min(self.count)
        } else {
            self.count
        };
        let end = due.min(self.next + self.batch);
        while self.next < end {
            let s = self.sample(self.next);
            out.publish(0, MsgRef::Imu(&s));
            self.next += 1;
        }
        Ok(())
    }
    fn finished(&self) -> bool {
        self.next >= self.count
    }
    fn summary(&self) -> String {
        format!("published {} samples", self.next)
    }
    fn fast_forward(&mut self, to_skip: &mut [u64]) -> anyhow::Result<()> {
        if let Some(k) = to_skip.first_mut() {
            let n = (*k).min(self.count - self.next);
            self.next += n;
            *k -= n;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Collect(Vec<u64>);
    impl Output for Collect {
        fn publish(&mut self, _port: usize, msg: MsgRef<'_>) {
            self.0.push((msg.header().t_s / 0.005).round() as u64);
        }
    }

    fn source(rate_hz: f64) -> PatternSource {
        let mut t = toml::Table::new();
        t.insert("count".into(), toml::Value::Integer(100));
        t.insert("rate_hz".into(), toml::Value::Float(rate_hz));
        PatternSource::new(&t, &StageContext::default()).unwrap()
    }

    #[test]
    fn fast_forward_resumes_at_the_next_sample_and_keeps_the_pace() {
        // paced at 10 Hz: after skipping 40, the first tick publishes sample 40
        // only; 1 s later samples up to 50 are due
        let mut s = source(10.0);
        let mut skip = [40u64, 0];
        s.fast_forward(&mut skip).unwrap();
        assert_eq!(skip, [0, 0]);
        let mut out = Collect(vec![]);
        s.on_tick(5.0, &mut out).unwrap();
        assert_eq!(out.0, vec![40]);
        s.on_tick(6.0, &mut out).unwrap();
        assert_eq!(out.0, (40..=50).collect::<Vec<_>>());
        // more than is left: skips to the end, the rest stays for the runtime
        let mut s = source(0.0);
        let mut skip = [130u64];
        s.fast_forward(&mut skip).unwrap();
        assert_eq!(skip, [30]);
        assert!(s.finished());
    }
}
