//! The contention pause of the spin ([`SpinPause`]).

use std::time::{Duration, Instant};

/// How long the spin stays off once the core looks contended
/// ([`SpinTuning::windows_to_pause`] disturbed windows within 1 s): 50 ms,
/// doubled (up to 2^6) for each pause that starts within 1 s of the end of
/// the last one, back to 50 ms otherwise. A rare long yield (the host
/// preempting the VM) costs little; a loaded machine keeps the spin off.
pub struct SpinPause {
    until: Option<Instant>,
    level: u32,
    /// Disturbed windows since the last pause, and when the last one was.
    disturbed: u32,
    last_disturbed: Option<Instant>,
}

impl SpinPause {
    const FIRST: Duration = Duration::from_millis(50);
    const MAX_LEVEL: u32 = 6;
    const MEMORY: Duration = Duration::from_secs(1);

    pub fn new() -> Self {
        Self {
            until: None,
            level: 0,
            disturbed: 0,
            last_disturbed: None,
        }
    }

    /// Is the spin paused at `now`?
    pub fn paused(&self, now: Instant) -> bool {
        self.until.is_some_and(|u| now < u)
    }

    /// A window was disturbed at `now` (its first slow yield): returns true
    /// if that starts a pause (`windows_to_pause` disturbed windows within
    /// [`Self::MEMORY`] of each other).
    pub fn window_disturbed(&mut self, now: Instant, windows_to_pause: u32) -> bool {
        let recent = self
            .last_disturbed
            .is_some_and(|t| now.saturating_duration_since(t) <= Self::MEMORY);
        self.disturbed = if recent { self.disturbed + 1 } else { 1 };
        self.last_disturbed = Some(now);
        if self.disturbed < windows_to_pause.max(1) {
            return false;
        }
        self.disturbed = 0;
        self.level = if self.until.is_some_and(|u| now < u + Self::MEMORY) {
            (self.level + 1).min(Self::MAX_LEVEL)
        } else {
            0
        };
        self.until = Some(now + Self::FIRST * (1u32 << self.level));
        true
    }
}

impl Default for SpinPause {
    fn default() -> Self {
        Self::new()
    }
}
