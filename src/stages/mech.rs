//! `mech`: strapdown mechanization at the full IMU rate, closed-loop with
//! the filter through the deterministic slot protocol of design.md
//! ([`crate::nav::feedback`]).
//!
//! Per IMU sample j: integrate, publish `nav_ins` (the state before any
//! correction at j), then apply every correction due at j (slot trigger
//! before j, t_j ≥ t_s + D). If a due correction has not arrived yet, mech
//! stops accepting IMU input (back-pressure through [`Stage::accepts`]) until
//! it arrives; a few samples already handed over are held in a fixed-size
//! buffer. The output depends only on the data, never on scheduling.

use crate::msg::{Correction, ImuSample, MsgKind, MsgRef};
use crate::nav::config::{AlignMode, FeedbackMode, FilterConfig};
use crate::nav::engine::{initial_nominal, MechCore, Ring};
use crate::nav::feedback::SlotTracker;
use crate::nav::state::ErrState;
use crate::stages::api::{Output, PortSpec, Role, Stage, StageContext, StageSpec};

pub const IN_IMU: usize = 0;
pub const IN_CORRECTION: usize = 1;
pub const OUT_NAV_INS: usize = 0;

pub const SPEC: StageSpec = StageSpec {
    kind: "mech",
    description: "strapdown INS mechanization (NED, FRD) with slotted closed-loop corrections",
    inputs: &[
        PortSpec::required("imu", MsgKind::Imu),
        PortSpec::feedback("correction", MsgKind::Correction),
    ],
    outputs: &[PortSpec::required("nav_ins", MsgKind::Nav)],
    role: Role::Transform,
};

/// IMU samples held while waiting for a correction.
pub const HOLD: usize = 64;

pub struct MechStage {
    core: MechCore,
    slots: Option<SlotTracker>,
    period_s: f64,
    delay_s: f64,
    received: [(u64, ErrState); 8],
    n_received: usize,
    held: Ring<ImuSample, HOLD>,
    waiting: bool,
    idx: u64,
    last_t: f64,
    imu_ended: bool,
    corrections_ended: bool,
    /// Corrections applied / found missing after the filter ended.
    pub applied: u64,
    pub missing: u64,
    published: u64,
}

impl MechStage {
    pub fn new(cfg: &FilterConfig) -> anyhow::Result<Self> {
        cfg.validate()?;
        let FeedbackMode::Slotted { period_s, delay_s } = cfg.feedback else {
            anyhow::bail!(
                "mech stage: `feedback` must be slotted (period_s, delay_s) across stages"
            );
        };
        let core = match cfg.align {
            AlignMode::Config => MechCore::new(initial_nominal(cfg), cfg.init.t_s),
            AlignMode::Static { duration_s } => {
                MechCore::new_static(initial_nominal(cfg), cfg.init.t_s, duration_s)
            }
            AlignMode::GnssTrack { .. } => {
                anyhow::bail!("mech stage: align `gnss_track` needs GNSS; use `config` or `static` in the pipeline")
            }
        };
        Ok(Self {
            core,
            slots: None,
            period_s,
            delay_s,
            received: [(0, ErrState::zeros()); 8],
            n_received: 0,
            held: Ring::default(),
            waiting: false,
            idx: 0,
            last_t: f64::NAN,
            imu_ended: false,
            corrections_ended: false,
            applied: 0,
            missing: 0,
            published: 0,
        })
    }

    /// Build from pipeline settings: the table is a [`FilterConfig`] (serde,
    /// SI keys, defaults for what is missing).
    pub fn from_settings(settings: &toml::Table, _ctx: &StageContext) -> anyhow::Result<Self> {
        let cfg: FilterConfig = toml::Value::Table(settings.clone())
            .try_into()
            .map_err(|e| anyhow::anyhow!("mech settings: {e}"))?;
        Self::new(&cfg)
    }

    fn process(&mut self, raw: &ImuSample, out: &mut dyn Output) -> anyhow::Result<()> {
        let Some(nav) = self.core.step(raw) else {
            return Ok(());
        };
        out.publish(OUT_NAV_INS, MsgRef::Nav(&nav));
        self.published += 1;
        let t = nav.header.t_s;
        match self.slots.as_mut() {
            None => {
                let mut st = SlotTracker::new(self.period_s, self.delay_s, t);
                st.trigger(0, t)?;
                self.slots = Some(st);
                self.idx = 0;
            }
            Some(st) => {
                self.idx += 1;
                st.trigger(self.idx, t)?;
            }
        }
        self.last_t = t;
        self.apply_due();
        Ok(())
    }

    /// Apply the corrections due at the last sample; sets `waiting`.
    fn apply_due(&mut self) {
        self.waiting = false;
        let Some(st) = self.slots.as_mut() else {
            return;
        };
        while let Some(s) = st.peek_due(self.idx, self.last_t) {
            let pos = self.received[..self.n_received]
                .iter()
                .position(|(ss, _)| *ss == s);
            match pos {
                Some(p) => {
                    let dx = self.received[p].1;
                    self.received.copy_within(p + 1..self.n_received, p);
                    self.n_received -= 1;
                    self.core.apply(&dx);
                    self.applied += 1;
                    st.pop();
                }
                None if self.corrections_ended => {
                    self.missing += 1;
                    st.pop();
                }
                None => {
                    self.waiting = true;
                    return;
                }
            }
        }
    }

    fn drain(&mut self, out: &mut dyn Output) -> anyhow::Result<()> {
        while !self.waiting {
            let Some(s) = self.held.pop() else { break };
            self.process(&s, out)?;
        }
        Ok(())
    }

    fn on_correction(&mut self, c: &Correction, out: &mut dyn Output) -> anyhow::Result<()> {
        if self.n_received == self.received.len() {
            anyhow::bail!(
                "mech: more than {} corrections received ahead of use",
                self.received.len()
            );
        }
        let dx = ErrState::from_column_slice(&c.dx);
        if !dx.iter().all(|v| v.is_finite()) {
            anyhow::bail!("mech: correction for slot {} is not finite", c.slot);
        }
        self.received[self.n_received] = (c.slot, dx);
        self.n_received += 1;
        if self.waiting {
            self.apply_due();
            self.drain(out)?;
        }
        Ok(())
    }
}

impl Stage for MechStage {
    fn on_message(
        &mut self,
        input: usize,
        msg: MsgRef<'_>,
        out: &mut dyn Output,
    ) -> anyhow::Result<()> {
        match (input, msg) {
            (IN_IMU, MsgRef::Imu(s)) => {
                if self.waiting || !self.held.is_empty() {
                    if !self.held.push(*s) {
                        anyhow::bail!(
                            "mech: IMU hold buffer full ({HOLD}) while waiting for a correction"
                        );
                    }
                    Ok(())
                } else {
                    self.process(s, out)
                }
            }
            (IN_CORRECTION, MsgRef::Correction(c)) => self.on_correction(c, out),
            (i, m) => anyhow::bail!("mech: unexpected {:?} message on input {i}", m.kind()),
        }
    }

    fn on_end_of_stream(&mut self, input: usize, out: &mut dyn Output) -> anyhow::Result<()> {
        match input {
            IN_IMU => self.imu_ended = true,
            IN_CORRECTION => {
                self.corrections_ended = true;
                if self.waiting {
                    self.apply_due();
                    self.drain(out)?;
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn accepts(&self, input: usize) -> bool {
        if input == IN_IMU {
            !self.waiting && self.held.is_empty()
        } else {
            true
        }
    }

    fn finished(&self) -> bool {
        if !(self.imu_ended && self.held.is_empty()) {
            return false;
        }
        if self.corrections_ended {
            return true;
        }
        // Wait for every correction the filter will send (feedback.rs, "End of
        // stream"): those of slots triggered before the last sample.
        match self.slots.as_ref() {
            None => true,
            Some(st) => st.pending_slots().iter().all(|&(s, k)| {
                k >= self.idx
                    || self.received[..self.n_received]
                        .iter()
                        .any(|(ss, _)| *ss == s)
            }),
        }
    }

    fn rejected(&self) -> u64 {
        self.core.dropped_nonincreasing + self.missing
    }

    fn summary(&self) -> String {
        format!(
            "mech: published {} corrections applied {} missing {} | imu skipped {} dropped {} gaps {}",
            self.published,
            self.applied,
            self.missing,
            self.core.skipped_before_start,
            self.core.dropped_nonincreasing,
            self.core.gaps
        )
    }
}
