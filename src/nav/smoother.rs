//! Rauch–Tung–Striebel smoothing of a closed-loop error-state filter, over a
//! whole run ([`RtsSmoother`]) or with a fixed lag ([`FixedLagSmoother`]).
//!
//! The smoother consumes what the filter publishes (per covariance epoch k:
//! x⁻_k, P⁻_k, x⁺_k, P⁺_k, Φ_k from k−1 to k, and the error state `dx_fed_k`
//! fed back into the nominal at k) and never re-runs the filter.
//!
//! # Closed-loop error state
//! At epoch k the filter's estimate x⁺_k is relative to the nominal *before*
//! feedback, n⁻_k. Feedback replaces the nominal by n_k = n⁻_k ⊖ dx_fed_k, so
//! relative to n_k the filtered error is x̃_k = x⁺_k − dx_fed_k (first order,
//! which is how the filter itself treats it), with covariance P⁺_k; and the
//! next prediction is x⁻_{k+1} = Φ_{k+1} x̃_k relative to n⁻_{k+1} (the
//! mechanization of n_k). Writing y_k for the smoothed error relative to n⁻_k,
//! the RTS recursion is
//!
//! ```text
//! y_N = x⁺_N
//! y_k = x⁺_k + A_k (y_{k+1} − x⁻_{k+1}),   A_k = P⁺_k Φ_{k+1}ᵀ (P⁻_{k+1})⁻¹
//! Pˢ_k = P⁺_k + A_k (Pˢ_{k+1} − P⁻_{k+1}) A_kᵀ
//! ```
//!
//! and the smoothed error relative to the published (post-feedback) nominal
//! n_k is xˢ_k = y_k − dx_fed_k: the smoothed state is n_k ⊖ xˢ_k.
//! A_k is obtained by a Cholesky solve of the equilibrated P⁻_{k+1}
//! (`P⁻ Aᵀ = Φ P⁺`), never an explicit inverse. The gain A_k is computed once,
//! when epoch k+1 arrives, and stored.
//!
//! # Between covariance epochs
//! For a time t in [t_k, t_{k+1}) with no measurement in between, the exact
//! smoothed error is x̂(t) + P(t|k) Φ(t_{k+1}, t)ᵀ λ_{k+1} with
//! λ_{k+1} = (P⁻_{k+1})⁻¹ (y_{k+1} − x⁻_{k+1}). Its correction to the filter
//! goes from `c_k = y_k − x⁺_k` at t_k to `d_{k+1} = y_{k+1} − x⁻_{k+1}` at
//! t_{k+1}⁻; [`SmoothedEpoch::correction_at`] interpolates it linearly in
//! time (exact at both ends; the interval is a few IMU samples).
//!
//! # Fixed lag
//! The fixed-lag smoother keeps a ring buffer of the lag. Each block of
//! `block_s` seconds of data it runs the backward recursion from the newest
//! epoch and emits the epochs older than `lag_s`. The backward recursion for
//! epoch k only involves epochs k..m, so each emitted state is exactly (same
//! operations, same bits) what a full RTS over the data received so far
//! (epochs ..=m) gives for it.
//!
//! No allocation per epoch: fixed-size matrices, storage reserved up front
//! (the full-run smoother's epoch vector grows geometrically).

use nalgebra::{SMatrix, SVector};
use std::collections::VecDeque;

/// Errors of the smoothers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SmootherError {
    #[error(
        "smoother: P⁻ at t = {t_s} s is not positive definite (diagonal {diag_index} = {value})"
    )]
    NotPositiveDefinite {
        t_s: f64,
        diag_index: usize,
        value: f64,
    },
    #[error("smoother: epoch time {t_s} s is not after the previous epoch {prev_t_s} s")]
    TimeOrder { t_s: f64, prev_t_s: f64 },
    #[error("smoother: non-finite value in the epoch at t = {t_s} s")]
    NonFinite { t_s: f64 },
}

/// One filter epoch as the smoother needs it (dimension `N`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochInput<const N: usize> {
    pub t_s: f64,
    pub x_minus: SVector<f64, N>,
    pub x_plus: SVector<f64, N>,
    pub dx_fed: SVector<f64, N>,
    pub p_minus: SMatrix<f64, N, N>,
    pub p_plus: SMatrix<f64, N, N>,
    /// Transition from the previous epoch (ignored for the first epoch).
    pub phi: SMatrix<f64, N, N>,
}

/// What is kept per epoch for the backward pass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StoredEpoch<const N: usize> {
    pub t_s: f64,
    pub x_minus: SVector<f64, N>,
    pub x_plus: SVector<f64, N>,
    pub dx_fed: SVector<f64, N>,
    /// A_k (to the next epoch); valid when `has_gain`.
    pub gain: SMatrix<f64, N, N>,
    pub has_gain: bool,
    /// Index of the epoch in the stream (0-based).
    pub index: u64,
}

/// Covariances kept per epoch when smoothed covariances are wanted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StoredCov<const N: usize> {
    pub p_minus: SMatrix<f64, N, N>,
    pub p_plus: SMatrix<f64, N, N>,
}

/// A smoothed epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoothedEpoch<const N: usize> {
    pub t_s: f64,
    /// Stream index of the epoch.
    pub index: u64,
    /// Smoothed error relative to the published (post-feedback) nominal:
    /// the smoothed state is `nominal ⊖ dx_smoothed`.
    pub dx_smoothed: SVector<f64, N>,
    /// Smoothing correction at t_k⁺ (relative to the filtered estimate after
    /// the update): y_k − x⁺_k.
    pub corr_plus: SVector<f64, N>,
    /// Smoothing correction at t_k⁻ (relative to the prediction): y_k − x⁻_k.
    pub corr_minus: SVector<f64, N>,
    /// Diagonal of the smoothed covariance (valid when `has_cov`).
    pub p_smoothed_diag: SVector<f64, N>,
    pub has_cov: bool,
    /// Newest epoch time used for this state minus t_s (the lag), s.
    pub lag_s: f64,
}

impl<const N: usize> SmoothedEpoch<N> {
    /// Smoothing correction to the filter output at time `t_s` in
    /// [self.t_s, next.t_s): linear in time from `corr_plus` of this epoch to
    /// `corr_minus` of the next. `next = None` (no later epoch) gives
    /// `corr_plus`. The filter output at t corrected by it (`filter ⊖ corr`)
    /// is the smoothed state.
    pub fn correction_at(&self, next: Option<&SmoothedEpoch<N>>, t_s: f64) -> SVector<f64, N> {
        match next {
            Some(n) if n.t_s > self.t_s => {
                let a = ((t_s - self.t_s) / (n.t_s - self.t_s)).clamp(0.0, 1.0);
                self.corr_plus * (1.0 - a) + n.corr_minus * a
            }
            _ => self.corr_plus,
        }
    }
}

/// Smoother gain A = P⁺ Φᵀ (P⁻)⁻¹ via Cholesky of the equilibrated P⁻
/// (D P⁻ D with D = diag(P⁻)^-½): Aᵀ = D (D P⁻ D)⁻¹ D Φ P⁺.
pub fn smoother_gain<const N: usize>(
    p_plus: &SMatrix<f64, N, N>,
    phi_next: &SMatrix<f64, N, N>,
    p_minus_next: &SMatrix<f64, N, N>,
    t_next_s: f64,
) -> Result<SMatrix<f64, N, N>, SmootherError> {
    let mut d = SVector::<f64, N>::zeros();
    for i in 0..N {
        let v = p_minus_next[(i, i)];
        if !(v > 0.0 && v.is_finite()) {
            return Err(SmootherError::NotPositiveDefinite {
                t_s: t_next_s,
                diag_index: i,
                value: v,
            });
        }
        d[i] = 1.0 / v.sqrt();
    }
    // M = D ½(P⁻ + P⁻ᵀ) D
    let mut m = SMatrix::<f64, N, N>::zeros();
    for j in 0..N {
        for i in 0..N {
            m[(i, j)] = 0.5 * (p_minus_next[(i, j)] + p_minus_next[(j, i)]) * d[i] * d[j];
        }
    }
    let chol = nalgebra::Cholesky::new(m).ok_or(SmootherError::NotPositiveDefinite {
        t_s: t_next_s,
        diag_index: N,
        value: f64::NAN,
    })?;
    // B = D Φ P⁺
    let mut b = phi_next * p_plus;
    for j in 0..N {
        for i in 0..N {
            b[(i, j)] *= d[i];
        }
    }
    chol.solve_mut(&mut b);
    for j in 0..N {
        for i in 0..N {
            b[(i, j)] *= d[i];
        }
    }
    Ok(b.transpose())
}

/// One backward step: (y_k, Pˢ_k) from (y_{k+1}, Pˢ_{k+1}).
#[inline]
fn backward_step<const N: usize>(
    k: &StoredEpoch<N>,
    next: &StoredEpoch<N>,
    y_next: &SVector<f64, N>,
) -> SVector<f64, N> {
    k.x_plus + k.gain * (y_next - next.x_minus)
}

#[inline]
fn backward_cov<const N: usize>(
    gain: &SMatrix<f64, N, N>,
    cov_k: &StoredCov<N>,
    cov_next: &StoredCov<N>,
    ps_next: &SMatrix<f64, N, N>,
) -> SMatrix<f64, N, N> {
    let ps = cov_k.p_plus + gain * (ps_next - cov_next.p_minus) * gain.transpose();
    // keep it exactly symmetric
    (ps + ps.transpose()) * 0.5
}

fn check_input<const N: usize>(e: &EpochInput<N>) -> Result<(), SmootherError> {
    let finite = e.t_s.is_finite()
        && e.x_minus.iter().all(|v| v.is_finite())
        && e.x_plus.iter().all(|v| v.is_finite())
        && e.dx_fed.iter().all(|v| v.is_finite())
        && e.p_plus.iter().all(|v| v.is_finite())
        && e.p_minus.iter().all(|v| v.is_finite())
        && e.phi.iter().all(|v| v.is_finite());
    if finite {
        Ok(())
    } else {
        Err(SmootherError::NonFinite { t_s: e.t_s })
    }
}

/// Forward bookkeeping shared by both smoothers: computes A_{k−1} when epoch
/// k arrives (needs P⁺_{k−1}, kept here).
#[derive(Debug, Clone)]
struct GainTracker<const N: usize> {
    last_p_plus: SMatrix<f64, N, N>,
    last_t_s: f64,
    count: u64,
}

impl<const N: usize> GainTracker<N> {
    fn new() -> Self {
        Self {
            last_p_plus: SMatrix::zeros(),
            last_t_s: f64::NEG_INFINITY,
            count: 0,
        }
    }

    /// Returns the stored epoch for `e` and, if there was a previous epoch,
    /// the gain A of the previous one.
    #[allow(clippy::type_complexity)]
    fn push(
        &mut self,
        e: &EpochInput<N>,
    ) -> Result<(StoredEpoch<N>, Option<SMatrix<f64, N, N>>), SmootherError> {
        check_input(e)?;
        if self.count > 0 && e.t_s <= self.last_t_s {
            return Err(SmootherError::TimeOrder {
                t_s: e.t_s,
                prev_t_s: self.last_t_s,
            });
        }
        let gain_prev = if self.count > 0 {
            Some(smoother_gain(&self.last_p_plus, &e.phi, &e.p_minus, e.t_s)?)
        } else {
            None
        };
        self.last_p_plus = e.p_plus;
        self.last_t_s = e.t_s;
        let stored = StoredEpoch {
            t_s: e.t_s,
            x_minus: e.x_minus,
            x_plus: e.x_plus,
            dx_fed: e.dx_fed,
            gain: SMatrix::zeros(),
            has_gain: false,
            index: self.count,
        };
        self.count += 1;
        Ok((stored, gain_prev))
    }
}

/// Runs the backward recursion over `epochs` (time order, newest last),
/// starting from the newest (y = x⁺), calling `emit` for positions
/// `< n_emit` (oldest first) with their smoothed epoch. Covariances are
/// smoothed when `covs` is given (same indexing as `epochs`). `scratch`
/// receives the emitted epochs before they are handed out in time order
/// (reserved by the caller: no allocation here when large enough).
fn backward_pass<const N: usize, E, C>(
    epochs: &E,
    covs: Option<&C>,
    n: usize,
    n_emit: usize,
    scratch: &mut Vec<SmoothedEpoch<N>>,
    emit: &mut dyn FnMut(&SmoothedEpoch<N>),
) where
    E: std::ops::Index<usize, Output = StoredEpoch<N>> + ?Sized,
    C: std::ops::Index<usize, Output = StoredCov<N>> + ?Sized,
{
    if n == 0 || n_emit == 0 {
        return;
    }
    scratch.clear();
    let newest = &epochs[n - 1];
    let t_new = newest.t_s;
    let mut y = newest.x_plus;
    let mut ps = covs.map(|c| c[n - 1].p_plus).unwrap_or_else(SMatrix::zeros);
    let mk = |e: &StoredEpoch<N>, y: &SVector<f64, N>, ps: &SMatrix<f64, N, N>| SmoothedEpoch {
        t_s: e.t_s,
        index: e.index,
        dx_smoothed: y - e.dx_fed,
        corr_plus: y - e.x_plus,
        corr_minus: y - e.x_minus,
        p_smoothed_diag: ps.diagonal(),
        has_cov: covs.is_some(),
        lag_s: t_new - e.t_s,
    };
    if n - 1 < n_emit {
        scratch.push(mk(newest, &y, &ps));
    }
    for k in (0..n - 1).rev() {
        let ek = &epochs[k];
        let enext = &epochs[k + 1];
        let y_k = backward_step(ek, enext, &y);
        if let Some(c) = covs {
            ps = backward_cov(&ek.gain, &c[k], &c[k + 1], &ps);
        }
        y = y_k;
        if k < n_emit {
            scratch.push(mk(ek, &y, &ps));
        }
    }
    for s in scratch.iter().rev() {
        emit(s);
    }
}

/// Full-run RTS smoother: push every epoch, then [`RtsSmoother::finish`].
#[derive(Debug, Clone)]
pub struct RtsSmoother<const N: usize> {
    tracker: GainTracker<N>,
    epochs: Vec<StoredEpoch<N>>,
    covs: Option<Vec<StoredCov<N>>>,
}

impl<const N: usize> RtsSmoother<N> {
    /// `with_cov`: also smooth the covariance (stores P⁺ and P⁻ per epoch).
    /// `expected_epochs` reserves storage up front.
    pub fn new(with_cov: bool, expected_epochs: usize) -> Self {
        Self {
            tracker: GainTracker::new(),
            epochs: Vec::with_capacity(expected_epochs),
            covs: with_cov.then(|| Vec::with_capacity(expected_epochs)),
        }
    }

    pub fn push(&mut self, e: &EpochInput<N>) -> Result<(), SmootherError> {
        let (stored, gain_prev) = self.tracker.push(e)?;
        if let (Some(g), Some(last)) = (gain_prev, self.epochs.last_mut()) {
            last.gain = g;
            last.has_gain = true;
        }
        self.epochs.push(stored);
        if let Some(c) = &mut self.covs {
            c.push(StoredCov {
                p_minus: e.p_minus,
                p_plus: e.p_plus,
            });
        }
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.epochs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.epochs.is_empty()
    }

    /// Backward pass over everything pushed; emits every epoch, oldest first.
    pub fn smooth(&self, emit: &mut dyn FnMut(&SmoothedEpoch<N>)) {
        let n = self.epochs.len();
        let mut scratch = Vec::with_capacity(n);
        backward_pass(
            self.epochs.as_slice(),
            self.covs.as_deref(),
            n,
            n,
            &mut scratch,
            emit,
        );
    }

    /// Convenience: the smoothed epochs as a vector.
    pub fn finish(&self) -> Vec<SmoothedEpoch<N>> {
        let mut out = Vec::with_capacity(self.epochs.len());
        self.smooth(&mut |s| out.push(*s));
        out
    }
}

/// Counters of the fixed-lag smoother.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FixedLagStats {
    pub epochs_in: u64,
    pub epochs_out: u64,
    pub passes: u64,
    /// Times the ring buffer had to grow (epochs denser than reserved for).
    pub ring_grown: u64,
}

/// Fixed-lag RTS smoother with a ring buffer of the lag.
#[derive(Debug, Clone)]
pub struct FixedLagSmoother<const N: usize> {
    lag_s: f64,
    block_s: f64,
    tracker: GainTracker<N>,
    ring: VecDeque<StoredEpoch<N>>,
    covs: Option<VecDeque<StoredCov<N>>>,
    scratch: Vec<SmoothedEpoch<N>>,
    last_pass_t_s: f64,
    stats: FixedLagStats,
}

impl<const N: usize> FixedLagSmoother<N> {
    /// `lag_s`: minimum age of an emitted state (10–60 s typical);
    /// `block_s`: data between backward passes; `epoch_rate_hz`: covariance
    /// epoch rate, used to reserve the ring (`(lag + block) · rate` + margin).
    pub fn new(lag_s: f64, block_s: f64, epoch_rate_hz: f64, with_cov: bool) -> Self {
        let cap = (((lag_s + block_s) * epoch_rate_hz).ceil() as usize).saturating_add(16);
        Self {
            lag_s,
            block_s,
            tracker: GainTracker::new(),
            ring: VecDeque::with_capacity(cap),
            covs: with_cov.then(|| VecDeque::with_capacity(cap)),
            scratch: Vec::with_capacity(cap),
            last_pass_t_s: f64::NEG_INFINITY,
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
        let (stored, gain_prev) = self.tracker.push(e)?;
        if let (Some(g), Some(last)) = (gain_prev, self.ring.back_mut()) {
            last.gain = g;
            last.has_gain = true;
        }
        if self.ring.len() == self.ring.capacity() {
            self.stats.ring_grown += 1;
        }
        self.ring.push_back(stored);
        if let Some(c) = &mut self.covs {
            c.push_back(StoredCov {
                p_minus: e.p_minus,
                p_plus: e.p_plus,
            });
        }
        self.stats.epochs_in += 1;
        if self.last_pass_t_s == f64::NEG_INFINITY {
            self.last_pass_t_s = e.t_s;
        }
        if e.t_s - self.last_pass_t_s >= self.block_s {
            self.last_pass_t_s = e.t_s;
            let cutoff = e.t_s - self.lag_s;
            let n_emit = self.ring.iter().take_while(|s| s.t_s <= cutoff).count();
            self.pass(n_emit, emit);
        }
        Ok(())
    }

    /// End of data: one backward pass emitting everything held (these equal
    /// the full-run RTS).
    pub fn finish(&mut self, emit: &mut dyn FnMut(&SmoothedEpoch<N>)) {
        let n = self.ring.len();
        self.pass(n, emit);
    }

    fn pass(&mut self, n_emit: usize, emit: &mut dyn FnMut(&SmoothedEpoch<N>)) {
        if n_emit == 0 {
            return;
        }
        self.stats.passes += 1;
        let n = self.ring.len();
        let mut count = 0u64;
        backward_pass(
            &self.ring,
            self.covs.as_ref(),
            n,
            n_emit,
            &mut self.scratch,
            &mut |s| {
                count += 1;
                emit(s)
            },
        );
        self.stats.epochs_out += count;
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

// ---------------------------------------------------------------------------
// Navigation-level smoother: FilterEpoch + per-IMU NavState in, SmoothedState
// out. Shared by the smoother stage and `railnav process` (same code, same
// bytes).
// ---------------------------------------------------------------------------

use crate::msg::{nav_status, FilterEpoch, NavState, SmoothedState, N_STATES};

/// 21-state vector and matrix.
pub type Vec21 = SVector<f64, N_STATES>;
pub type Mat21 = SMatrix<f64, N_STATES, N_STATES>;

/// Applies an error state to a navigation state (feedback: `nav ⊖ dx`); the
/// filter's `apply_error_state` on the PVA part.
pub type ApplyFn = fn(&NavState, &Vec21) -> NavState;

/// Which smoother a [`NavSmoother`] runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NavSmootherKind {
    /// Full-run RTS: everything is emitted at the end.
    Rts,
    /// Fixed-lag RTS with `lag_s`, a backward pass every `block_s`.
    FixedLag { lag_s: f64, block_s: f64 },
}

/// Per-epoch data kept beside the smoother to build the outputs.
#[derive(Debug, Clone, Copy, PartialEq)]
struct EpochAux {
    index: u64,
    /// Nominal biases after feedback (rad/s, m/s²).
    gyro_bias_radps: [f64; 3],
    acc_bias_mps2: [f64; 3],
    /// Nominal navigation state after feedback (per-epoch output only).
    nominal: NavState,
}

/// Counters of a [`NavSmoother`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct NavSmootherStats {
    pub epochs_in: u64,
    pub navs_in: u64,
    /// Smoothed states emitted.
    pub out: u64,
    /// Navigation states before the first filter epoch (corrected with the
    /// first epoch's prediction correction).
    pub navs_before_first_epoch: u64,
    /// Navigation states after the last filter epoch (no smoothing
    /// information beyond it: corrected with the last epoch's correction).
    pub navs_after_last_epoch: u64,
    /// Navigation states emitted unsmoothed because no filter epoch came at all.
    pub navs_without_epochs: u64,
    /// Navigation states whose time was not after the previous one's
    /// (rejected, not emitted).
    pub navs_out_of_order: u64,
}

/// Where the smoothed states are produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NavOutput {
    /// One per navigation state (IMU epoch) received.
    PerNav,
    /// One per filter epoch (when no per-IMU navigation states are available).
    PerEpoch,
}

/// Smooths a run: filter epochs drive the RTS / fixed-lag smoother; with
/// [`NavOutput::PerNav`], each per-IMU navigation state is corrected by the
/// smoothing correction interpolated between its bracketing epochs
/// ([`SmoothedEpoch::correction_at`]). The result does not depend on how the
/// two input streams interleave (only on the data).
pub struct NavSmoother {
    kind: NavSmootherKind,
    output: NavOutput,
    apply: ApplyFn,
    rts: Option<RtsSmoother<N_STATES>>,
    fl: Option<FixedLagSmoother<N_STATES>>,
    /// Aux of the epochs not yet smoothed (index order).
    aux: VecDeque<EpochAux>,
    /// Smoothed epochs not yet passed by the navigation queue (with aux).
    smoothed: VecDeque<(SmoothedEpoch<N_STATES>, EpochAux)>,
    /// Navigation states waiting for their bracketing smoothed epochs.
    navs: VecDeque<NavState>,
    last_nav_t_s: f64,
    finished: bool,
    stats: NavSmootherStats,
}

impl std::fmt::Debug for NavSmoother {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NavSmoother")
            .field("kind", &self.kind)
            .field("output", &self.output)
            .field("stats", &self.stats)
            .finish()
    }
}

/// Moves the freshly smoothed epoch `s` with its aux into `sm_q`.
fn take_smoothed(
    aux_q: &mut VecDeque<EpochAux>,
    sm_q: &mut VecDeque<(SmoothedEpoch<N_STATES>, EpochAux)>,
    s: &SmoothedEpoch<N_STATES>,
) {
    // aux entries are in index order and every epoch is smoothed once, in order
    while let Some(a) = aux_q.pop_front() {
        if a.index == s.index {
            sm_q.push_back((*s, a));
            break;
        }
    }
}

/// The nominal navigation state of a filter epoch, as a NavState.
pub fn nominal_nav_of_epoch(m: &FilterEpoch) -> NavState {
    let q = nalgebra::UnitQuaternion::new_normalize(nalgebra::Quaternion::new(
        m.q_nb[0], m.q_nb[1], m.q_nb[2], m.q_nb[3],
    ));
    let rpy = crate::nav::rotation::quat_to_euler(&q);
    let mut n = NavState {
        header: m.header,
        lat_rad: m.lat_rad,
        lon_rad: m.lon_rad,
        h_m: m.h_m,
        vel_ned_mps: m.vel_ned_mps,
        att_rpy_rad: [rpy[0], rpy[1], rpy[2]],
        q_nb: m.q_nb,
        dist_m: m.dist_m,
        status: m.status,
        ..Default::default()
    };
    for i in 0..3 {
        n.pos_std_ned_m[i] = m.p_plus[i * N_STATES + i].max(0.0).sqrt();
        n.vel_std_ned_mps[i] = m.p_plus[(3 + i) * N_STATES + 3 + i].max(0.0).sqrt();
        n.att_std_rad[i] = m.p_plus[(6 + i) * N_STATES + 6 + i].max(0.0).sqrt();
    }
    n
}

impl NavSmoother {
    /// `epoch_rate_hz` and `nav_rate_hz` reserve the buffers (the full-run
    /// smoother reserves `expected_duration_s` of data). `with_cov` also
    /// smooths the covariance (std of the outputs; otherwise they carry the
    /// filter's std).
    pub fn new(
        kind: NavSmootherKind,
        output: NavOutput,
        apply: ApplyFn,
        epoch_rate_hz: f64,
        nav_rate_hz: f64,
        expected_duration_s: f64,
        with_cov: bool,
    ) -> Self {
        let span_s = match kind {
            NavSmootherKind::Rts => expected_duration_s,
            NavSmootherKind::FixedLag { lag_s, block_s } => lag_s + block_s + 1.0,
        };
        let n_ep = ((span_s * epoch_rate_hz).ceil() as usize).saturating_add(16);
        let n_nav = match output {
            NavOutput::PerNav => ((span_s * nav_rate_hz).ceil() as usize).saturating_add(64),
            NavOutput::PerEpoch => 0,
        };
        Self {
            kind,
            output,
            apply,
            rts: matches!(kind, NavSmootherKind::Rts).then(|| RtsSmoother::new(with_cov, n_ep)),
            fl: match kind {
                NavSmootherKind::FixedLag { lag_s, block_s } => Some(FixedLagSmoother::new(
                    lag_s,
                    block_s,
                    epoch_rate_hz,
                    with_cov,
                )),
                NavSmootherKind::Rts => None,
            },
            aux: VecDeque::with_capacity(n_ep),
            smoothed: VecDeque::with_capacity(match kind {
                NavSmootherKind::Rts => n_ep,
                NavSmootherKind::FixedLag { .. } => n_ep,
            }),
            navs: VecDeque::with_capacity(n_nav),
            last_nav_t_s: f64::NEG_INFINITY,
            finished: false,
            stats: NavSmootherStats::default(),
        }
    }

    pub fn kind(&self) -> NavSmootherKind {
        self.kind
    }

    pub fn stats(&self) -> NavSmootherStats {
        self.stats
    }

    /// Stats of the underlying fixed-lag smoother (None for full-run RTS).
    pub fn fixed_lag_stats(&self) -> Option<FixedLagStats> {
        self.fl.as_ref().map(|f| f.stats())
    }

    /// A filter epoch arrived.
    pub fn on_epoch(
        &mut self,
        m: &FilterEpoch,
        out: &mut dyn FnMut(&SmoothedState),
    ) -> Result<(), SmootherError> {
        let input = epoch_input_from_msg(m);
        let aux = EpochAux {
            index: self.stats.epochs_in,
            gyro_bias_radps: m.gyro_bias_radps,
            acc_bias_mps2: m.acc_bias_mps2,
            nominal: if self.output == NavOutput::PerEpoch {
                nominal_nav_of_epoch(m)
            } else {
                NavState::default()
            },
        };
        if let Some(r) = &mut self.rts {
            r.push(&input)?;
            self.aux.push_back(aux);
        } else if let Some(fl) = &mut self.fl {
            self.aux.push_back(aux);
            let (aux_q, sm_q) = (&mut self.aux, &mut self.smoothed);
            if let Err(e) = fl.push(&input, &mut |s| take_smoothed(aux_q, sm_q, s)) {
                self.aux.pop_back();
                return Err(e);
            }
            self.drain(false, out);
        }
        self.stats.epochs_in += 1;
        Ok(())
    }

    /// A navigation state (one per IMU epoch) arrived. Ignored (counted as
    /// received) with [`NavOutput::PerEpoch`].
    pub fn on_nav(&mut self, n: &NavState, out: &mut dyn FnMut(&SmoothedState)) {
        self.stats.navs_in += 1;
        if self.output == NavOutput::PerEpoch {
            return;
        }
        if n.header.t_s <= self.last_nav_t_s {
            self.stats.navs_out_of_order += 1;
            return;
        }
        self.last_nav_t_s = n.header.t_s;
        self.navs.push_back(*n);
        if self.fl.is_some() {
            self.drain(false, out);
        }
    }

    /// End of both inputs: smooth what is left and emit every state.
    pub fn finish(&mut self, out: &mut dyn FnMut(&SmoothedState)) {
        if self.finished {
            return;
        }
        self.finished = true;
        let (aux_q, sm_q) = (&mut self.aux, &mut self.smoothed);
        if let Some(r) = &self.rts {
            r.smooth(&mut |s| take_smoothed(aux_q, sm_q, s));
        } else if let Some(fl) = &mut self.fl {
            fl.finish(&mut |s| take_smoothed(aux_q, sm_q, s));
        }
        self.drain(true, out);
    }

    fn drain(&mut self, at_end: bool, out: &mut dyn FnMut(&SmoothedState)) {
        match self.output {
            NavOutput::PerEpoch => {
                while let Some((ep, aux)) = self.smoothed.pop_front() {
                    let mut s = SmoothedState {
                        nav: (self.apply)(&aux.nominal, &ep.dx_smoothed),
                        lag_s: ep.lag_s,
                        gyro_bias_radps: aux.gyro_bias_radps,
                        acc_bias_mps2: aux.acc_bias_mps2,
                    };
                    for i in 0..3 {
                        s.gyro_bias_radps[i] += ep.dx_smoothed[9 + i];
                        s.acc_bias_mps2[i] += ep.dx_smoothed[12 + i];
                    }
                    self.finalize(&mut s, &aux.nominal, &ep);
                    out(&s);
                }
            }
            NavOutput::PerNav => self.drain_navs(at_end, out),
        }
    }

    /// Header, status, distance and std of an output state.
    fn finalize(&mut self, s: &mut SmoothedState, src: &NavState, ep: &SmoothedEpoch<N_STATES>) {
        s.nav.header = src.header;
        s.nav.status = src.status | nav_status::SMOOTHED;
        s.nav.dist_m = src.dist_m;
        s.nav.omega_ib_b_radps = src.omega_ib_b_radps;
        s.nav.f_b_mps2 = src.f_b_mps2;
        if ep.has_cov {
            let p = &ep.p_smoothed_diag;
            for i in 0..3 {
                s.nav.pos_std_ned_m[i] = p[i].max(0.0).sqrt();
                s.nav.vel_std_ned_mps[i] = p[3 + i].max(0.0).sqrt();
                s.nav.att_std_rad[i] = p[6 + i].max(0.0).sqrt();
            }
        } else {
            s.nav.pos_std_ned_m = src.pos_std_ned_m;
            s.nav.vel_std_ned_mps = src.vel_std_ned_mps;
            s.nav.att_std_rad = src.att_std_rad;
        }
        self.stats.out += 1;
    }

    /// Emits the queued navigation states whose bracketing smoothed epochs
    /// are known (all of them when `at_end`).
    fn drain_navs(&mut self, at_end: bool, out: &mut dyn FnMut(&SmoothedState)) {
        while let Some(&nav) = self.navs.front() {
            let t = nav.header.t_s;
            // epoch k is no longer needed once epoch k+1 is at or before t
            while self.smoothed.len() >= 2 && self.smoothed[1].0.t_s <= t {
                self.smoothed.pop_front();
            }
            let Some(&(ep, aux)) = self.smoothed.front() else {
                if !at_end {
                    return;
                }
                // no filter epoch at all: emitted as filtered, counted
                self.navs.pop_front();
                self.stats.navs_without_epochs += 1;
                let mut s = SmoothedState {
                    nav,
                    ..Default::default()
                };
                s.nav.status |= nav_status::SMOOTHED;
                self.stats.out += 1;
                out(&s);
                continue;
            };
            let (corr, lag_s) = if t < ep.t_s {
                self.stats.navs_before_first_epoch += 1;
                (ep.corr_minus, ep.t_s + ep.lag_s - t)
            } else if let Some((next, _)) = self.smoothed.get(1) {
                (ep.correction_at(Some(next), t), next.t_s + next.lag_s - t)
            } else if at_end {
                if t > ep.t_s {
                    self.stats.navs_after_last_epoch += 1;
                }
                (ep.corr_plus, ep.t_s + ep.lag_s - t)
            } else {
                return; // wait for epoch k+1
            };
            self.navs.pop_front();
            // smoothed sensor errors: nominal + filtered error + correction
            let mut bg = aux.gyro_bias_radps;
            let mut ba = aux.acc_bias_mps2;
            for i in 0..3 {
                bg[i] += ep.dx_smoothed[9 + i] - ep.corr_plus[9 + i] + corr[9 + i];
                ba[i] += ep.dx_smoothed[12 + i] - ep.corr_plus[12 + i] + corr[12 + i];
            }
            let mut s = SmoothedState {
                nav: (self.apply)(&nav, &corr),
                lag_s: lag_s.max(0.0),
                gyro_bias_radps: bg,
                acc_bias_mps2: ba,
            };
            self.finalize(&mut s, &nav, &ep);
            out(&s);
        }
    }
}

/// [`ApplyFn`] of the navigation filter: `apply_error_state` of
/// [`crate::nav::state`] on the PVA of `n` (other fields kept).
pub fn apply_to_nav(n: &NavState, dx: &Vec21) -> NavState {
    use crate::nav::state::{apply_error_state, pva_from_nav_msg, to_nav_msg, ImuErrors, Nominal};
    let nom = Nominal {
        pva: pva_from_nav_msg(n),
        imu_err: ImuErrors::default(),
    };
    let c = apply_error_state(&nom, dx);
    let m = to_nav_msg(&c.pva, n.header.sync);
    let mut o = *n;
    o.lat_rad = m.lat_rad;
    o.lon_rad = m.lon_rad;
    o.h_m = m.h_m;
    o.vel_ned_mps = m.vel_ned_mps;
    o.att_rpy_rad = m.att_rpy_rad;
    o.q_nb = m.q_nb;
    o
}
