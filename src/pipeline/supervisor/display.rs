//! The run's progress line on a terminal: elapsed time, stages by state and
//! the messages the sinks (stages without outputs) have taken in. Drawn only
//! when stderr is a terminal; logs and pipes see nothing of it.

use std::io::IsTerminal;
use std::time::Duration;

use super::slots::{State, Supervisor};

/// A spinner line, hidden when stderr is not a terminal.
pub(super) struct RunProgress {
    bar: indicatif::ProgressBar,
}

impl RunProgress {
    pub(super) fn new(pipeline: &str) -> RunProgress {
        let bar = if std::io::stderr().is_terminal() {
            let b = indicatif::ProgressBar::new_spinner();
            if let Ok(style) =
                indicatif::ProgressStyle::with_template("{spinner} {prefix} {elapsed:>4} {msg}")
            {
                b.set_style(style);
            }
            b.set_prefix(format!("railnav run {pipeline}"));
            b.enable_steady_tick(Duration::from_millis(200));
            b
        } else {
            indicatif::ProgressBar::hidden()
        };
        RunProgress { bar }
    }

    /// Redraw from the supervisor's slots (cheap: called every loop turn,
    /// formats only while the bar is visible).
    pub(super) fn update(&self, sup: &Supervisor<'_>) {
        if self.bar.is_hidden() {
            return;
        }
        let (mut running, mut done, mut failed) = (0, 0, 0);
        let mut sunk = 0u64;
        for (i, s) in sup.slots.iter().enumerate() {
            match s.state {
                State::Done => done += 1,
                State::Failed => failed += 1,
                _ => running += 1,
            }
            if sup.p.stages[i].outputs.iter().all(|o| !o.connected()) {
                if let Some(h) = &s.last_health {
                    sunk += h.received.iter().sum::<u64>();
                }
            }
        }
        let failed = if failed > 0 {
            format!(", {failed} failed")
        } else {
            String::new()
        };
        self.bar.set_message(format!(
            "stages: {running} running, {done} finished{failed} · sinks took in {sunk} messages"
        ));
    }

    pub(super) fn finish(&self) {
        self.bar.finish_and_clear();
    }
}
