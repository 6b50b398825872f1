//! A restarted transform or sink rebuilds the state of the instance that was
//! killed from its input journal ([`crate::transport::journal`]): every
//! message that instance applied is handed to the fresh stage again, in the
//! same order. The outputs this regenerates are dropped up to what was
//! already published (the state file's output sequence numbers) and the rest
//! is sent, so downstream sees one unbroken, unduplicated stream, equal to an
//! unfaulted run's. The inputs' counters are set back to what was journaled:
//! a message the killed instance had taken off its input but not journaled
//! comes again from the channel's history and is applied then.

use std::time::Instant;

use super::{LoopConfig, LoopState, Outputs};
use crate::msg::{flags, MAX_PORTS};
use crate::stages::api::{Role, Stage};
use crate::transport::counters::NONE;
use crate::transport::driver::HealthPort;

/// What the journal says about one input.
#[derive(Clone, Copy)]
struct InputSeen {
    next_seq: u64,
    last_t: f64,
    data: u64,
    ended: bool,
}

pub(super) fn rebuild_after_restart(
    cfg: &LoopConfig<'_>,
    stage: &mut dyn Stage,
    outs: &mut Outputs<'_, '_>,
    lp: &mut LoopState,
    health: &mut dyn HealthPort,
) -> anyhow::Result<()> {
    if cfg.role == Role::Source || outs.counters.restarts == 0 {
        return Ok(());
    }
    let Some(mut journal) = outs.counters.journal.take() else {
        return Ok(());
    };
    let n_in = lp.n_in.min(MAX_PORTS);
    // every committed record parses; check them all before the stage sees one
    let valid = journal.records().all(|r| r.is_ok_and(|r| r.input < n_in));
    if !(journal.inherited() && journal.overflowed() == 0 && valid) {
        let p = outs.counters.pm();
        p.restarts_state_lost += 1;
        tracing::warn!(
            stage = cfg.name,
            restarts = outs.counters.restarts,
            journal_inherited = journal.inherited(),
            journal_overflowed = journal.overflowed(),
            journal_valid = valid,
            "restarted stage: its state could NOT be rebuilt (input journal full or unreadable); it starts afresh and its outputs after the restart differ from an unfaulted run's (counted as state_lost)"
        );
        journal.poison();
        outs.counters.journal = Some(journal);
        return Ok(());
    }
    let t0 = Instant::now();
    let n_out = outs.ports.len().min(MAX_PORTS);
    let already = outs.counters.p().out_next_seq;
    outs.resume_skip[..n_out].copy_from_slice(&already[..n_out]);
    let mut seen = [InputSeen {
        next_seq: NONE,
        last_t: f64::NAN,
        data: 0,
        ended: false,
    }; MAX_PORTS];
    let mut slots = crate::io::raw::MsgSlots::default();
    let mut replayed = 0u64;
    for r in journal.records() {
        let r = r?;
        let m = slots.decode(r.kind, r.bytes)?;
        let h = *m.header();
        let s = &mut seen[r.input];
        s.next_seq = h.seq + 1;
        if h.flags & flags::END_OF_STREAM != 0 {
            s.ended = true;
            lp.ended[r.input] = true;
            outs.counters.eos_seen[r.input] = true;
            stage.on_end_of_stream(r.input, &mut *outs)?;
        } else {
            s.data += 1;
            s.last_t = h.t_s.max(s.last_t);
            stage.on_message(r.input, m, &mut *outs)?;
        }
        if let Some(e) = outs.error.take() {
            return Err(e);
        }
        replayed += 1;
        if replayed % 1024 == 0 {
            // a long journal: keep the heartbeat going
            lp.send_health_when_due(cfg, Instant::now(), &*stage, outs, health);
        }
    }
    if outs.sent_this_wake > 0 {
        outs.notify_all();
    }
    let p = outs.counters.pm();
    for (i, s) in seen.iter().enumerate().take(n_in) {
        p.in_expected[i] = s.next_seq;
        p.in_received[i] = s.data;
        p.in_last_t[i] = s.last_t;
    }
    let left: u64 = outs.resume_skip[..n_out].iter().sum();
    if left > 0 {
        // the replay made fewer outputs than the killed instance had sent:
        // the stage is not deterministic in its inputs; send what comes
        outs.resume_skip = [0; MAX_PORTS];
        p.restarts_state_lost += 1;
        journal.poison();
        tracing::warn!(
            stage = cfg.name,
            missing = left,
            "restarted stage: the replay made fewer outputs than the killed instance had sent (not deterministic in its inputs): counted as state_lost"
        );
    } else {
        outs.counters.resumed_exactly();
    }
    tracing::warn!(
        stage = cfg.name,
        restarts = outs.counters.restarts,
        replayed,
        replay_s = (t0.elapsed().as_secs_f64() * 1e3).round() / 1e3,
        already_published = ?&already[..n_out],
        regenerated_and_dropped = ?&outs.resume_skipped[..n_out],
        not_yet_regenerated = left,
        "restarted stage: state rebuilt from its input journal (outputs continue where the killed instance stopped; none is sent twice)"
    );
    outs.counters.journal = Some(journal);
    Ok(())
}
