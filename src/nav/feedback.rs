//! Deterministic mech ↔ filter feedback slots (the slot protocol of
//! docs/architecture.md), shared by the mech and filter sides so both make
//! bit-identical decisions.
//!
//! * Slot s has time t_s = s·Δ. Its **trigger** is the first IMU sample with
//!   t ≥ t_s − TOL (index k_s). If several slots trigger at the same sample
//!   (a data gap), only the last of them exists; the others are skipped by
//!   both sides (no message, nothing to wait for).
//! * The filter sends correction s when it processes the trigger sample.
//! * Correction s is **applied** at the first sample j > k_s with
//!   t_j ≥ t_s + D − TOL, to the state at t_j *after* nav.ins(j) was
//!   published (so nav.ins(j+1) is the first sample integrated from the
//!   corrected state). The filter subtracts the same dx at sample j.
//! * The first slot is the first s with s·Δ > t₀ + TOL (t₀ = first sample).
//!
//! * End of stream: a slot triggered at the very last sample is never sent
//!   (the filter can only process that sample after nav.ins ended, i.e.
//!   after mech finished). Every other triggered slot is sent, and mech does
//!   not finish before it has received it, even when no sample is left to
//!   apply it to. So every correction sent is received, whatever the scheduling.
//!
//! Mech therefore never integrates past the first sample at or after
//! t_s + D before correction s arrived, and the filter needs only samples
//! up to k_s < j to send it: no deadlock, any scheduling gives the same bits.

/// Time tolerance for the slot predicates, s.
pub const TOL_S: f64 = 1e-7;
/// Max slots pending application (D < Δ keeps this ≤ 2).
pub const CAP: usize = 4;

#[derive(Debug, Clone, Copy)]
pub struct SlotTracker {
    pub period_s: f64,
    pub delay_s: f64,
    next_slot: u64,
    pending: [(u64, u64); CAP],
    len: usize,
    last_j: Option<u64>,
}

impl SlotTracker {
    pub fn new(period_s: f64, delay_s: f64, t0_s: f64) -> Self {
        let next_slot = ((t0_s + TOL_S) / period_s).floor().max(-1.0) as i64 + 1;
        Self {
            period_s,
            delay_s,
            next_slot: next_slot.max(0) as u64,
            pending: [(0, 0); CAP],
            len: 0,
            last_j: None,
        }
    }

    pub fn slot_time(&self, s: u64) -> f64 {
        s as f64 * self.period_s
    }

    pub fn apply_time(&self, s: u64) -> f64 {
        self.slot_time(s) + self.delay_s
    }

    /// Slot triggered at sample (j, t), if any (call once per sample, in order,
    /// after [`Self::take_due`] for the same sample).
    pub fn trigger(&mut self, j: u64, t_s: f64) -> anyhow::Result<Option<u64>> {
        if self.last_j.is_some_and(|l| j <= l) {
            anyhow::bail!("slot tracker: sample index {j} not increasing");
        }
        self.last_j = Some(j);
        let mut trig = None;
        while t_s >= self.slot_time(self.next_slot) - TOL_S {
            trig = Some(self.next_slot);
            self.next_slot += 1;
        }
        if let Some(s) = trig {
            if self.len == CAP {
                anyhow::bail!(
                    "slot tracker: more than {CAP} corrections pending (delay >= period?)"
                );
            }
            self.pending[self.len] = (s, j);
            self.len += 1;
        }
        Ok(trig)
    }

    /// The oldest pending slot due at sample (j, t), without removing it.
    pub fn peek_due(&self, j: u64, t_s: f64) -> Option<u64> {
        if self.len == 0 {
            return None;
        }
        let (s, k) = self.pending[0];
        (k < j && t_s >= self.apply_time(s) - TOL_S).then_some(s)
    }

    /// Remove the oldest pending slot (after it was applied).
    pub fn pop(&mut self) {
        if self.len > 0 {
            self.pending.copy_within(1..self.len, 0);
            self.len -= 1;
        }
    }

    /// Time of the next slot not yet triggered.
    pub fn next_slot_time(&self) -> f64 {
        self.slot_time(self.next_slot)
    }

    pub fn pending(&self) -> usize {
        self.len
    }

    /// The pending (triggered, not yet applied) slots as (slot, trigger sample index).
    pub fn pending_slots(&self) -> &[(u64, u64)] {
        &self.pending[..self.len]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn slots_on_a_200hz_grid() {
        let dt = 0.005;
        let mut st = SlotTracker::new(1.0, 0.3, 10.0 + 0.002);
        let mut trig = vec![];
        let mut applied = vec![];
        for j in 0..1000u64 {
            let t = 10.002 + j as f64 * dt;
            while let Some(s) = st.peek_due(j, t) {
                applied.push((s, j));
                st.pop();
            }
            if let Some(s) = st.trigger(j, t).unwrap() {
                trig.push((s, j));
            }
        }
        // slot 11 at t = 11.0 is the first sample ≥ 11.0 − tol: 10.002 + j·0.005 ≥ 11 → j = 200 (t = 11.002)
        assert_eq!(trig[0], (11, 200));
        // applied at the first sample ≥ 11.3: j = 260 (t = 11.302)
        assert_eq!(applied[0], (11, 260));
        assert_eq!(trig.len(), 4);
    }

    #[test]
    fn gap_merges_slots() {
        let mut st = SlotTracker::new(1.0, 0.3, 0.0);
        assert_eq!(st.trigger(0, 0.0).unwrap(), None);
        assert_eq!(st.trigger(1, 5.5).unwrap(), Some(5));
        assert_eq!(st.peek_due(1, 5.5), None);
        assert_eq!(st.peek_due(2, 5.6), Some(5));
    }
}
