//! The fixed-lag RTS smoother: a ring buffer of the lag, a backward pass per
//! block of data, consecutive passes cross-faded (see the module
//! documentation of [`super`]).

use super::rts::{backward_pass, BackwardScratch, GainTracker};
use super::{EpochInput, EpochRef, SmoothedEpoch, SmootherError, StoredCov, StoredEpoch};
use nalgebra::{SMatrix, SVector};
use std::collections::VecDeque;

/// Counters of the fixed-lag smoother.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FixedLagStats {
    pub epochs_in: u64,
    pub epochs_out: u64,
    pub passes: u64,
    /// Times the ring buffer had to grow (epochs denser than reserved for).
    pub ring_grown: u64,
}

impl std::fmt::Display for FixedLagStats {
    /// One line: epochs in and out, backward passes, ring growths.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "epochs {} in, {} out, {} backward passes, ring grown {} times",
            self.epochs_in, self.epochs_out, self.passes, self.ring_grown
        )
    }
}

/// Fixed-lag RTS smoother with a ring buffer of the lag; consecutive
/// backward passes are cross-faded (see the module documentation of
/// [`super`], "Fixed lag").
#[derive(Debug, Clone)]
pub struct FixedLagSmoother<const N: usize, const M: usize = N> {
    lag_s: f64,
    block_s: f64,
    tracker: GainTracker<N, M>,
    ring: VecDeque<StoredEpoch<N, M>>,
    covs: Option<VecDeque<StoredCov<N>>>,
    scratch: BackwardScratch<N>,
    last_pass_t_s: f64,
    /// What the previous pass gave for the epochs just past its cutoff
    /// (index order): the older side of the next blend.
    held: VecDeque<SmoothedEpoch<N>>,
    /// Filled by the running pass, then swapped with `held`.
    next_held: VecDeque<SmoothedEpoch<N>>,
    /// Cutoff of the previous pass (−∞ before the first).
    prev_cutoff_s: f64,
    stats: FixedLagStats,
}

/// Epochs past the cutoff that a pass keeps for the next blend: those within
/// this many blocks of it.
const HOLD_BLOCKS: f64 = 2.0;

impl<const N: usize, const M: usize> FixedLagSmoother<N, M> {
    /// `lag_s`: minimum age of an emitted state (10–60 s typical);
    /// `block_s`: data between backward passes; `epoch_rate_hz`: covariance
    /// epoch rate, used to reserve the ring (`(lag + block) · rate` + margin).
    pub fn new(lag_s: f64, block_s: f64, epoch_rate_hz: f64, with_cov: bool) -> Self {
        let cap = (((lag_s + block_s) * epoch_rate_hz).ceil() as usize).saturating_add(16);
        let hold = (((HOLD_BLOCKS * block_s) * epoch_rate_hz).ceil() as usize).saturating_add(16);
        Self {
            lag_s,
            block_s,
            tracker: GainTracker::new(),
            ring: VecDeque::with_capacity(cap),
            covs: with_cov.then(|| VecDeque::with_capacity(cap)),
            scratch: BackwardScratch::with_capacity(cap, with_cov),
            last_pass_t_s: f64::NEG_INFINITY,
            held: VecDeque::with_capacity(hold),
            next_held: VecDeque::with_capacity(hold),
            prev_cutoff_s: f64::NEG_INFINITY,
            stats: FixedLagStats::default(),
        }
    }

    pub fn lag_s(&self) -> f64 {
        self.lag_s
    }

    pub fn stats(&self) -> FixedLagStats {
        self.stats
    }

    /// Epochs held (not yet emitted).
    pub fn pending(&self) -> usize {
        self.ring.len()
    }

    /// Adds an epoch; when a block of data has accumulated, runs a backward
    /// pass and emits (oldest first) the epochs older than the lag.
    pub fn push(
        &mut self,
        e: &EpochInput<N>,
        emit: &mut dyn FnMut(&SmoothedEpoch<N>),
    ) -> Result<(), SmootherError> {
        self.push_ref(&EpochRef::of_input(e), emit)
    }

    pub(super) fn push_ref(
        &mut self,
        e: &EpochRef<'_>,
        emit: &mut dyn FnMut(&SmoothedEpoch<N>),
    ) -> Result<(), SmootherError> {
        let stored = self.tracker.push(e, self.ring.back_mut())?;
        if self.ring.len() == self.ring.capacity() {
            self.stats.ring_grown += 1;
        }
        self.ring.push_back(stored);
        if let Some(c) = &mut self.covs {
            c.push_back(e.cov());
        }
        self.stats.epochs_in += 1;
        if self.last_pass_t_s == f64::NEG_INFINITY {
            self.last_pass_t_s = e.t_s;
        }
        if e.t_s - self.last_pass_t_s >= self.block_s {
            self.last_pass_t_s = e.t_s;
            let cutoff = e.t_s - self.lag_s;
            let n_emit = self.ring.iter().take_while(|s| s.t_s <= cutoff).count();
            self.pass(n_emit, cutoff, cutoff - self.prev_cutoff_s, emit);
        }
        Ok(())
    }

    /// End of data: one backward pass emitting everything held (the full-run
    /// RTS, cross-faded from the previous pass over one block).
    pub fn finish(&mut self, emit: &mut dyn FnMut(&SmoothedEpoch<N>)) {
        let n = self.ring.len();
        self.pass(n, f64::INFINITY, self.block_s, emit);
    }

    /// A backward pass from the newest epoch: emits the oldest `n_emit`
    /// epochs, blended with the previous pass over `span_s` from its cutoff,
    /// and keeps the next ones (up to [`HOLD_BLOCKS`] past `cutoff_s`) for
    /// the next blend.
    fn pass(
        &mut self,
        n_emit: usize,
        cutoff_s: f64,
        span_s: f64,
        emit: &mut dyn FnMut(&SmoothedEpoch<N>),
    ) {
        if n_emit == 0 {
            return;
        }
        self.stats.passes += 1;
        let n = self.ring.len();
        let hold_to = cutoff_s + HOLD_BLOCKS * self.block_s;
        let n_hold = self
            .ring
            .iter()
            .skip(n_emit)
            .take_while(|s| s.t_s <= hold_to)
            .count();
        let (held, next) = (&mut self.held, &mut self.next_held);
        let prev_cutoff = self.prev_cutoff_s;
        next.clear();
        let mut count = 0u64;
        let mut grown = 0u64;
        backward_pass(
            &self.ring,
            self.covs.as_ref(),
            n,
            n_emit + n_hold,
            &mut self.scratch,
            &mut |pos, s| {
                if pos >= n_emit {
                    grown += u64::from(next.len() == next.capacity());
                    next.push_back(*s);
                    return;
                }
                while held.front().is_some_and(|h| h.index < s.index) {
                    held.pop_front();
                }
                count += 1;
                match held.front() {
                    Some(h) if h.index == s.index => {
                        let a = if span_s > 0.0 {
                            ((s.t_s - prev_cutoff) / span_s).min(1.0)
                        } else {
                            1.0
                        };
                        emit(&SmoothedEpoch::blend(h, s, a));
                        held.pop_front();
                    }
                    _ => emit(s),
                }
            },
        );
        std::mem::swap(&mut self.held, &mut self.next_held);
        self.prev_cutoff_s = cutoff_s;
        self.stats.epochs_out += count;
        self.stats.ring_grown += grown;
        self.ring.drain(..n_emit);
        if let Some(c) = &mut self.covs {
            c.drain(..n_emit);
        }
    }
}

/// The 21-state epoch input of a published [`crate::msg::FilterEpoch`].
pub fn epoch_input_from_msg(m: &crate::msg::FilterEpoch) -> EpochInput<{ crate::msg::N_STATES }> {
    use crate::msg::N_STATES as NS;
    EpochInput {
        t_s: m.header.t_s,
        x_minus: SVector::<f64, NS>::from_column_slice(&m.x_minus),
        x_plus: SVector::<f64, NS>::from_column_slice(&m.x_plus),
        dx_fed: SVector::<f64, NS>::from_column_slice(&m.dx_fed_back),
        p_minus: SMatrix::<f64, NS, NS>::from_column_slice(&m.p_minus),
        p_plus: SMatrix::<f64, NS, NS>::from_column_slice(&m.p_plus),
        phi: SMatrix::<f64, NS, NS>::from_column_slice(&m.phi),
    }
}
