//! How each loop turn waited ([`WakePath`]) and what the spin did
//! ([`SpinStats`]), for the stage's final log line and the benchmark.

/// How the loop turn that found input data had waited (which path makes the
/// latency tail). Counted per turn with data
/// ([`SpinStats::paths`]); [`wake_path`] tells a stage (the bench sink) the
/// path of the turn it is being called in.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WakePath {
    /// Spin off: the plain wait (an input event, or the interval tick).
    Event = 0,
    /// No wait: more work was pending (a backlog, the final pass), or the
    /// data was already there when the wait began.
    Backlog = 1,
    /// Spin on: found by the busy poll inside a spin window.
    SpinHit = 2,
    /// Spin on: came during the sleep before its window (earlier than
    /// predicted by more than the lead), woken by the event.
    Early = 3,
    /// Spin on: came after a window had ended without it (later than the
    /// window, or a skipped sample), woken by the event.
    AfterMiss = 4,
    /// Spin on but paused (contention pause): the plain wait.
    Paused = 5,
    /// Spin on: its window was given up on slow yields (the plain wait), or
    /// ended during a slow yield and the data was there after it.
    Contended = 6,
    /// Spin on: no input predictable (yet): the plain wait.
    NoPrediction = 7,
}

/// Number of [`WakePath`] values.
pub const N_WAKE_PATHS: usize = 8;

impl WakePath {
    pub const ALL: [WakePath; N_WAKE_PATHS] = [
        WakePath::Event,
        WakePath::Backlog,
        WakePath::SpinHit,
        WakePath::Early,
        WakePath::AfterMiss,
        WakePath::Paused,
        WakePath::Contended,
        WakePath::NoPrediction,
    ];

    pub fn name(self) -> &'static str {
        match self {
            WakePath::Event => "event",
            WakePath::Backlog => "backlog",
            WakePath::SpinHit => "spin_hit",
            WakePath::Early => "early",
            WakePath::AfterMiss => "after_miss",
            WakePath::Paused => "paused",
            WakePath::Contended => "contended",
            WakePath::NoPrediction => "no_prediction",
        }
    }

    pub fn from_u8(v: u8) -> WakePath {
        WakePath::ALL
            .get(v as usize)
            .copied()
            .unwrap_or(WakePath::Event)
    }
}

thread_local! {
    pub(super) static WAKE_PATH: std::cell::Cell<u8> = const { std::cell::Cell::new(WakePath::Event as u8) };
}
pub(super) static FINAL_SPIN_STATS: std::sync::Mutex<Option<SpinStats>> =
    std::sync::Mutex::new(None);

/// The [`WakePath`] of the current (or last) loop turn of the stage loop
/// running on this thread (a stage calls it from its callbacks).
pub fn wake_path() -> WakePath {
    WakePath::from_u8(WAKE_PATH.with(|w| w.get()))
}

/// The [`SpinStats`] of the last stage loop of this process that ended (one
/// stage per process under `shm`; under `inproc`, whichever ended last).
pub fn final_spin_stats() -> Option<SpinStats> {
    FINAL_SPIN_STATS.lock().ok().and_then(|g| *g)
}

/// What the spin before predicted arrivals did (logged at the end;
/// [`final_spin_stats`]).
#[derive(Debug, Default, Clone, Copy)]
pub struct SpinStats {
    /// Spin windows entered.
    pub windows: u64,
    /// Of those, the ones in which input data arrived.
    pub caught: u64,
    /// Of those, the ones that ended without data.
    pub missed: u64,
    /// Time spent spinning (s, wall: includes time yielded to others).
    pub spin_s: f64,
    /// Windows given up on slow yields ([`crate::transport::spin::SpinTuning::slow_per_window`]).
    pub contended: u64,
    /// Polls (a yield, or with [`crate::transport::spin::SpinTuning::yield_every`] any poll) slower
    /// than [`crate::transport::spin::SpinTuning::slow_yield`] during which another guest task ran
    /// (all slow polls without [`crate::transport::spin::SpinTuning::guest_only`]).
    pub slow_yields: u64,
    /// With [`crate::transport::spin::SpinTuning::guest_only`]: slow polls without a switch to
    /// another guest task (the host stole the vCPU); not contention.
    pub host_stalls: u64,
    /// Largest wake-up margin used before a window (s,
    /// [`crate::transport::spin::SpinTuning::wake_margin`]).
    pub wake_margin_max_s: f64,
    /// Contention pauses started ([`crate::transport::spin::SpinPause`]).
    pub pauses: u64,
    /// Arrival minus predicted arrival, 50 µs bins from -500 µs (first and
    /// last bin: beyond).
    pub hist: [u32; 22],
    /// Loop turns that found input data, by [`WakePath`].
    pub paths: [u64; N_WAKE_PATHS],
    /// A window ended without data since the last turn with data.
    pub missed_since_data: bool,
}

impl SpinStats {
    pub(super) fn residual(&mut self, r_s: f64) {
        let b = ((r_s * 1e6 + 500.0) / 50.0).floor() + 1.0;
        self.hist[b.clamp(0.0, 21.0) as usize] += 1;
    }

    /// `(path name, turns)` for every path that occurred.
    pub fn path_counts(&self) -> Vec<(&'static str, u64)> {
        WakePath::ALL
            .iter()
            .filter(|p| self.paths[**p as usize] > 0)
            .map(|p| (p.name(), self.paths[*p as usize]))
            .collect()
    }
}
