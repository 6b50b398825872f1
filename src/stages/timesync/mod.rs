//! `timesync`: merges the sensor streams onto one GNSS time base, in time
//! order, with a bounded reorder window.
//!
//! Each input's time is shifted by its configured offset (`imu_offset_s`,
//! `gnss_offset_s`, `odo_offset_s`; GNSS time = sensor time + offset). Every
//! arriving sample is classified on its own stream:
//! - *duplicate*: same time as the previous sample of that stream, dropped;
//! - *late*: older than `window_s` behind the newest sample of its stream, or
//!   older than what was already emitted: dropped;
//! - *reordered*: older than the newest of its stream but within the window:
//!   kept and put in order.
//!
//! A buffered sample at t is emitted once every live input's watermark
//! (newest time minus `window_s`) has passed t, smallest (t, input, arrival)
//! first; an input that ended has an infinite watermark. The emitted order
//! therefore depends only on the data, not on the arrival interleaving, which
//! the transport-equivalence test relies on.
//!
//! Back-pressure keeps the streams level: an input more than `max_lead_s`
//! ahead of another live input is not read (`accepts` = false) until the
//! other catches up. If the lagging input delivers nothing for
//! `stall_timeout_s` of wall time while another is held back (a GNSS outage
//! in the file, a dead receiver), it is declared *stalled* and no longer holds
//! the others back, until it delivers again:
//! - replay (default): emission still waits for its watermark (the samples
//!   buffer here, up to `max_buffer`), so the output stays deterministic;
//! - live (`live = true`, or a live pipeline): its watermark is ignored too,
//!   bounding the latency through an outage; samples it later delivers older
//!   than what was emitted are counted late.
//!
//! When the buffer exceeds `max_buffer` the oldest sample is emitted anyway
//! (counted as `forced`). Stalls and forced emissions are counted and logged.
//!
//! `Header.sync` of every emitted message = number of messages emitted on the
//! `gnss` output (`sync[0]`) and the `odo` output (`sync[1]`) before it.
//!
//! **Clock model.** With the `time` input connected, the streams named in
//! `clock_streams` (default the IMU) carry their sensor's own clock, and
//! the `TimeMark`s on `time` (a live receiver source's time pulses or
//! marks) tie it to GNSS time: offset and drift fitted over the last
//! `clock_window` marks ([`clock`]), jumps over `clock_jump_s` detected,
//! counted and logged. A sample at local time t is mapped by the model as
//! it stood after the last mark at or before t − `clock_lag_s`; it waits
//! until a mark after that point has arrived (or `time` ended), so the
//! mapping depends on the data only, never on how the two channels
//! interleave. A lag of at least the mark period lets a live stream pass
//! without waiting. The configured offset of the stream is added on top
//! (a fixed cable or filter delay). If `time` stays silent while samples
//! wait (`stall_timeout_s`), they are mapped with the model as it stands
//! (or the offset alone), counted as `unmarked`.
//!
//! **GNSS latency** (`gnss_latency_s`, live only): a receiver delivers its
//! fix for epoch t at most this long after the IMU sample at t. The GNSS
//! watermark then follows the IMU (newest IMU time − latency) instead of
//! waiting for the next fix, so the IMU passes with that latency instead
//! of the fix interval; a fix later than promised is counted late.

use std::cmp::Ordering;
use std::collections::{BinaryHeap, VecDeque};

use crate::msg::*;
use crate::stages::api::{
    DefaultIs, Output, PortSpec, Role, Setting, SettingError, Stage, StageContext, StageSpec, Ty,
};

pub const IN_IMU: usize = 0;
pub const IN_GNSS: usize = 1;
pub const IN_ODO: usize = 2;
pub const IN_TIME: usize = 3;

pub mod clock;
pub mod ticks;
use clock::{ClockFit, ClockModel, MarkOutcome};

/// Samples of one stream waiting for their clock's marks, at most.
const MAX_PENDING: usize = 1 << 14;
/// Models kept per clock, at most (one per mark: about a minute).
const MAX_SNAPSHOTS: usize = 64;

pub const SPEC: StageSpec = StageSpec {
    kind: "timesync",
    description: "merge IMU/GNSS/odometer onto GNSS time, in order, bounded reorder window",
    inputs: &[
        PortSpec::required("imu", MsgKind::Imu),
        PortSpec::optional("gnss", MsgKind::Gnss),
        PortSpec::optional("odo", MsgKind::Odo),
        PortSpec::optional("time", MsgKind::TimeMark),
    ],
    outputs: &[
        PortSpec::required("imu", MsgKind::Imu),
        PortSpec::optional("gnss", MsgKind::Gnss),
        PortSpec::optional("odo", MsgKind::Odo),
    ],
    settings: SETTINGS,
    role: Role::Transform,
};

const SETTINGS: &[Setting] = &[
    Setting::new(
        "window_s",
        Ty::Number,
        DefaultIs::Number(0.3),
        "s",
        "reorder window behind each stream's newest sample, 0..=60",
    ),
    Setting::new(
        "max_lead_s",
        Ty::Number,
        DefaultIs::Number(2.0),
        "s",
        "an input this far ahead of another live input is not read (> window_s)",
    ),
    Setting::new(
        "stall_timeout_s",
        Ty::Number,
        DefaultIs::Number(1.0),
        "s (wall clock)",
        "a lagging input silent this long no longer holds the others back",
    ),
    Setting::new(
        "live",
        Ty::Bool,
        DefaultIs::Derived("the pipeline's live flag"),
        "",
        "a stalled input's watermark is ignored (bounded latency through outages)",
    ),
    Setting::new(
        "max_buffer",
        Ty::Count,
        DefaultIs::Count(1 << 18),
        "samples",
        "buffered samples before the oldest is emitted anyway (at least 16)",
    ),
    Setting::new(
        "imu_offset_s",
        Ty::Number,
        DefaultIs::Number(0.0),
        "s",
        "GNSS time = IMU time + offset",
    ),
    Setting::new(
        "gnss_offset_s",
        Ty::Number,
        DefaultIs::Number(0.0),
        "s",
        "GNSS time = receiver time + offset",
    ),
    Setting::new(
        "odo_offset_s",
        Ty::Number,
        DefaultIs::Number(0.0),
        "s",
        "GNSS time = odometer time + offset",
    ),
    Setting::new(
        "clock_streams",
        Ty::Value,
        DefaultIs::Str("imu"),
        "",
        "with input `time`: the streams on their sensor's own clock, mapped by the clock model: array of \"imu\", \"gnss\", \"odo\"",
    ),
    Setting::new(
        "clock_window",
        Ty::Count,
        DefaultIs::Count(60),
        "marks",
        "time marks the offset + drift fit spans (2..=1024)",
    ),
    Setting::new(
        "clock_lag_s",
        Ty::Number,
        DefaultIs::Number(1.5),
        "s",
        "a sample at t is mapped by the model of the marks up to t − lag (≥ the mark period: no wait live)",
    ),
    Setting::new(
        "clock_jump_s",
        Ty::Number,
        DefaultIs::Number(0.01),
        "s",
        "a mark this far off the model is a clock jump (reported; the fit restarts)",
    ),
    Setting::new(
        "gnss_latency_s",
        Ty::Number,
        DefaultIs::Unset("emission waits for the next fix"),
        "s",
        "live: a fix arrives at most this long after the IMU sample of its epoch",
    ),
];

#[derive(Clone, Copy)]
enum Payload {
    Imu(ImuSample),
    Gnss(GnssFix),
    Odo(OdoSample),
}

impl Payload {
    /// The payload stamped at GNSS time `t`.
    fn at(mut self, t: f64) -> Self {
        match &mut self {
            Payload::Imu(m) => m.header.t_s = t,
            Payload::Gnss(m) => m.header.t_s = t,
            Payload::Odo(m) => m.header.t_s = t,
        }
        self
    }
}

/// The `clock_streams` setting: a string or an array of strings.
fn clock_streams(v: Option<&toml::Value>) -> Result<Vec<String>, SettingError> {
    let bad = || {
        SettingError::new(
            "clock_streams",
            "expected an array of \"imu\", \"gnss\", \"odo\"",
        )
    };
    match v {
        None => Ok(vec!["imu".into()]),
        Some(toml::Value::String(s)) => Ok(vec![s.clone()]),
        Some(toml::Value::Array(a)) => a
            .iter()
            .map(|x| x.as_str().map(str::to_string).ok_or_else(bad))
            .collect(),
        Some(_) => Err(bad()),
    }
}

struct Entry {
    t: f64,
    input: usize,
    arrival: u64,
    payload: Payload,
}

impl PartialEq for Entry {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == Ordering::Equal
    }
}
impl Eq for Entry {}
impl PartialOrd for Entry {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Entry {
    // reversed: BinaryHeap is a max-heap, we pop the smallest (t, input, arrival)
    fn cmp(&self, o: &Self) -> Ordering {
        o.t.total_cmp(&self.t)
            .then(o.input.cmp(&self.input))
            .then(o.arrival.cmp(&self.arrival))
    }
}

/// Counters per input.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SyncStats {
    pub accepted: u64,
    pub late: u64,
    pub reordered: u64,
    pub duplicate: u64,
}

/// The clock model of one stream (module docs).
struct StreamClock {
    fit: ClockFit,
    /// (local time of the mark, the model after it, whether the model's
    /// drift was fitted: two marks or more since the start), oldest first.
    snapshots: VecDeque<(f64, ClockModel, bool)>,
    /// Samples waiting for marks: (local time, payload), in arrival order.
    pending: VecDeque<(f64, Payload)>,
    /// Local time of the newest mark.
    newest_mark: f64,
    /// Samples mapped without the marks they waited for (`time` stalled).
    unmarked: u64,
}

impl StreamClock {
    fn new(window: usize, jump_s: f64) -> Self {
        Self {
            fit: ClockFit::new(window, jump_s),
            snapshots: VecDeque::with_capacity(MAX_SNAPSHOTS),
            pending: VecDeque::with_capacity(MAX_PENDING),
            newest_mark: f64::NEG_INFINITY,
            unmarked: 0,
        }
    }

    /// The model for a sample at local `t`: the one after the last mark at
    /// or before t − lag whose drift was fitted, else the first one with a
    /// fitted drift, else the oldest kept.
    fn model_for(&self, t: f64, lag: f64) -> Option<ClockModel> {
        let cut = t - lag;
        self.snapshots
            .iter()
            .rev()
            .find(|(l, _, d)| *l <= cut && *d)
            .or_else(|| self.snapshots.iter().find(|s| s.2))
            .or(self.snapshots.front())
            .map(|(_, m, _)| *m)
    }

    /// A model with a fitted drift exists.
    fn drift_known(&self) -> bool {
        self.snapshots.back().is_some_and(|s| s.2)
    }
}

pub struct TimeSync {
    offset_s: [f64; 3],
    clocks: [Option<StreamClock>; 3],
    clock_lag_s: f64,
    time_connected: bool,
    time_ended: bool,
    time_stalled: bool,
    /// Marks for a clock no stream is declared on.
    marks_unused: u64,
    gnss_latency_s: Option<f64>,
    window_s: f64,
    max_lead_s: f64,
    stall_timeout_s: f64,
    stalled: [bool; 3],
    blocked_since: Option<f64>,
    pub stalls: u64,
    pub forced: u64,
    live_mode: bool,
    max_buffer: usize,
    connected: [bool; 3],
    ended: [bool; 3],
    newest: [f64; 3],
    last_t: [f64; 3],
    seen: [bool; 3],
    emitted_t: f64,
    arrivals: u64,
    heap: BinaryHeap<Entry>,
    n_gnss_out: u32,
    n_odo_out: u32,
    pub stats: [SyncStats; 3],
    emitted: u64,
}

impl TimeSync {
    pub fn new(settings: &toml::Table, ctx: &StageContext) -> anyhow::Result<Self> {
        let st = SPEC.read(settings)?;
        let window_s = st.f64("window_s")?;
        if !(0.0..=60.0).contains(&window_s) {
            return Err(SettingError::new("window_s", "expected a reorder window 0..=60 s").into());
        }
        let max_lead_s = st.f64("max_lead_s")?;
        if !(max_lead_s > window_s) {
            return Err(SettingError::new("max_lead_s", "expected a time > window_s, s").into());
        }
        let stall_timeout_s = st.f64("stall_timeout_s")?;
        if !(stall_timeout_s > 0.0) {
            return Err(SettingError::new(
                "stall_timeout_s",
                "expected a positive wall-clock time, s",
            )
            .into());
        }
        let time_connected = ctx.inputs_connected.get(IN_TIME).copied().unwrap_or(false);
        let window = st.u64("clock_window")?;
        if !(2..=clock::MAX_WINDOW as u64).contains(&window) {
            return Err(SettingError::new("clock_window", "expected 2..=1024 marks").into());
        }
        let clock_lag_s = st.f64("clock_lag_s")?;
        if !(clock_lag_s >= 0.0 && clock_lag_s <= 60.0) {
            return Err(SettingError::new("clock_lag_s", "expected 0..=60 s").into());
        }
        let jump_s = st.f64("clock_jump_s")?;
        if !(jump_s > 0.0) {
            return Err(SettingError::new("clock_jump_s", "expected a positive time, s").into());
        }
        let gnss_latency_s = st.opt_f64("gnss_latency_s")?;
        if gnss_latency_s.is_some_and(|l| !(0.0..=10.0).contains(&l)) {
            return Err(SettingError::new("gnss_latency_s", "expected 0..=10 s").into());
        }
        let mut clocks: [Option<StreamClock>; 3] = [None, None, None];
        if time_connected {
            for name in clock_streams(st.value("clock_streams"))? {
                let i = ["imu", "gnss", "odo"]
                    .iter()
                    .position(|n| *n == name)
                    .ok_or_else(|| {
                        SettingError::new(
                            "clock_streams",
                            format!("`{name}`: expected imu, gnss or odo"),
                        )
                    })?;
                clocks[i] = Some(StreamClock::new(window as usize, jump_s));
            }
        }
        let mut connected = [false; 3];
        for (i, c) in connected.iter_mut().enumerate() {
            *c = ctx.inputs_connected.get(i).copied().unwrap_or(i == 0);
        }
        let outc = |i: usize| ctx.outputs_connected.get(i).copied().unwrap_or(i == 0);
        if connected[IN_GNSS] && !outc(IN_GNSS) {
            return Err(SettingError::new(
                "outputs",
                "input `gnss` is connected but output `gnss` is not",
            )
            .into());
        }
        if connected[IN_ODO] && !outc(IN_ODO) {
            return Err(SettingError::new(
                "outputs",
                "input `odo` is connected but output `odo` is not",
            )
            .into());
        }
        Ok(Self {
            offset_s: [
                st.f64("imu_offset_s")?,
                st.f64("gnss_offset_s")?,
                st.f64("odo_offset_s")?,
            ],
            clocks,
            clock_lag_s,
            time_connected,
            time_ended: false,
            time_stalled: false,
            marks_unused: 0,
            gnss_latency_s,
            window_s,
            max_lead_s,
            stall_timeout_s,
            stalled: [false; 3],
            blocked_since: None,
            stalls: 0,
            forced: 0,
            live_mode: st.opt_bool("live")?.unwrap_or(ctx.live),
            max_buffer: st.u64("max_buffer")?.max(16) as usize,
            connected,
            ended: [false; 3],
            newest: [f64::NEG_INFINITY; 3],
            last_t: [f64::NEG_INFINITY; 3],
            seen: [false; 3],
            emitted_t: f64::NEG_INFINITY,
            arrivals: 0,
            heap: BinaryHeap::with_capacity(4096),
            n_gnss_out: 0,
            n_odo_out: 0,
            stats: [SyncStats::default(); 3],
            emitted: 0,
        })
    }

    /// Input `i` holds the others back (back-pressure).
    fn live(&self, i: usize) -> bool {
        self.connected[i] && !self.ended[i] && !self.stalled[i]
    }

    /// Samples of input `i` wait for their clock's marks.
    fn pending(&self, i: usize) -> usize {
        self.clocks[i].as_ref().map_or(0, |c| c.pending.len())
    }

    /// Emission waits for input `i`'s watermark.
    fn waited_for(&self, i: usize) -> bool {
        self.connected[i]
            && (!self.ended[i] || self.pending(i) > 0)
            && !(self.stalled[i] && self.live_mode)
    }

    fn watermark(&self) -> f64 {
        let mut w = f64::INFINITY;
        for i in 0..3 {
            if self.waited_for(i) {
                let mut wi = self.newest[i] - self.window_s;
                if i == IN_GNSS && self.live_mode {
                    if let Some(l) = self.gnss_latency_s {
                        wi = wi.max(self.newest[IN_IMU] - l);
                    }
                }
                w = w.min(wi);
            }
        }
        w
    }

    /// Maps the waiting samples of stream `i` whose marks have arrived (all
    /// of them with `force`).
    fn drain_pending(&mut self, i: usize, force: bool) {
        let lag = self.clock_lag_s;
        let ended = self.time_ended;
        loop {
            let Some(c) = self.clocks[i].as_mut() else {
                return;
            };
            let Some(&(t, payload)) = c.pending.front() else {
                return;
            };
            // every mark up to t − lag is here once a later one is; the
            // drift needs two marks
            let covered = c.newest_mark > t - lag && c.drift_known();
            if !covered && !ended && !force {
                return;
            }
            let model = match c.model_for(t, lag) {
                Some(m) => {
                    if !covered && !ended {
                        c.unmarked += 1;
                    }
                    m
                }
                None => {
                    c.unmarked += 1;
                    ClockModel::offset(0.0)
                }
            };
            c.pending.pop_front();
            let g = model.to_gnss(t) + self.offset_s[i];
            self.accept(i, g, payload.at(g));
        }
    }

    fn on_mark(&mut self, m: &TimeMark) {
        let i = m.clock as usize;
        let Some(c) = self.clocks.get_mut(i).and_then(|c| c.as_mut()) else {
            self.marks_unused += 1;
            return;
        };
        self.time_stalled = false;
        match c.fit.add(m.header.t_s, m.gnss_t_s) {
            MarkOutcome::Refused => return,
            MarkOutcome::Jump { step_s } => tracing::warn!(
                stream = ["imu", "gnss", "odo"][i],
                local_t_s = m.header.t_s,
                gnss_t_s = m.gnss_t_s,
                step_s,
                jumps = c.fit.jumps,
                "timesync: sensor clock jumped; the clock fit restarts"
            ),
            MarkOutcome::Fitted => {}
        }
        if c.snapshots.len() == MAX_SNAPSHOTS {
            c.snapshots.pop_front();
        }
        if let Some(model) = c.fit.model() {
            let drift = c.fit.marks >= 2;
            c.snapshots.push_back((m.header.t_s, model, drift));
        }
        c.newest_mark = m.header.t_s;
        self.drain_pending(i, false);
    }

    /// Takes a sample at its local time `t`: mapped now (no clock model),
    /// or queued for its clock's marks.
    fn take(&mut self, i: usize, t: f64, payload: Payload) {
        match self.clocks[i].as_mut() {
            None => {
                let g = t + self.offset_s[i];
                self.accept(i, g, payload.at(g));
            }
            Some(c) => {
                c.pending.push_back((t, payload));
                self.drain_pending(i, self.time_stalled && self.live_mode);
            }
        }
    }

    /// Input `i` is held back: it leads a live input by more than max_lead_s
    /// (or that input has not delivered anything yet).
    fn held_back(&self, i: usize) -> bool {
        if !self.seen[i] {
            return false;
        }
        (0..3).any(|j| {
            j != i
                && self.live(j)
                && (!self.seen[j] || self.newest[i] - self.newest[j] > self.max_lead_s)
        })
    }

    fn emit(&mut self, out: &mut dyn Output) {
        let w = self.watermark();
        while let Some(top) = self.heap.peek() {
            if top.t > w {
                if self.heap.len() <= self.max_buffer {
                    break;
                }
                self.forced += 1;
                if self.forced == 1 || self.forced % 10_000 == 0 {
                    tracing::warn!(
                        forced = self.forced,
                        max_buffer = self.max_buffer,
                        "timesync: buffer full, emitting before the watermark"
                    );
                }
            }
            let Some(e) = self.heap.pop() else { break };
            self.emitted_t = e.t;
            let sync = [self.n_gnss_out, self.n_odo_out];
            match e.payload {
                Payload::Imu(mut m) => {
                    m.header.sync = sync;
                    out.publish(IN_IMU, MsgRef::Imu(&m));
                }
                Payload::Gnss(mut m) => {
                    m.header.sync = sync;
                    out.publish(IN_GNSS, MsgRef::Gnss(&m));
                    self.n_gnss_out += 1;
                }
                Payload::Odo(mut m) => {
                    m.header.sync = sync;
                    out.publish(IN_ODO, MsgRef::Odo(&m));
                    self.n_odo_out += 1;
                }
            }
            self.emitted += 1;
        }
    }

    fn accept(&mut self, input: usize, t: f64, payload: Payload) {
        if self.stalled[input] {
            self.stalled[input] = false;
            tracing::info!(input, t_s = t, "timesync: stalled input delivers again");
        }
        let st = &mut self.stats[input];
        if self.seen[input] && t == self.last_t[input] {
            st.duplicate += 1;
            return;
        }
        self.last_t[input] = t;
        if self.seen[input] && t < self.newest[input] {
            if t < self.newest[input] - self.window_s || t < self.emitted_t {
                st.late += 1;
                return;
            }
            st.reordered += 1;
        } else if t < self.emitted_t {
            st.late += 1;
            return;
        }
        st.accepted += 1;
        if !self.seen[input] || t > self.newest[input] {
            self.newest[input] = t;
        }
        self.seen[input] = true;
        self.arrivals += 1;
        self.heap.push(Entry {
            t,
            input,
            arrival: self.arrivals,
            payload,
        });
    }
}

impl Stage for TimeSync {
    fn on_message(
        &mut self,
        input: usize,
        msg: MsgRef<'_>,
        out: &mut dyn Output,
    ) -> anyhow::Result<()> {
        match (input, msg) {
            (IN_IMU, MsgRef::Imu(m)) => self.take(IN_IMU, m.header.t_s, Payload::Imu(*m)),
            (IN_GNSS, MsgRef::Gnss(m)) => self.take(IN_GNSS, m.header.t_s, Payload::Gnss(*m)),
            (IN_ODO, MsgRef::Odo(m)) => self.take(IN_ODO, m.header.t_s, Payload::Odo(*m)),
            (IN_TIME, MsgRef::TimeMark(m)) => self.on_mark(m),
            (i, m) => anyhow::bail!("timesync: unexpected {} on input {i}", m.kind().name()),
        }
        self.emit(out);
        Ok(())
    }

    fn on_end_of_stream(&mut self, input: usize, out: &mut dyn Output) -> anyhow::Result<()> {
        if input < 3 {
            self.ended[input] = true;
        }
        if input == IN_TIME {
            self.time_ended = true;
            for i in 0..3 {
                self.drain_pending(i, true);
            }
        }
        self.emit(out);
        Ok(())
    }

    fn accepts(&self, input: usize) -> bool {
        input >= 3 || (!self.held_back(input) && self.pending(input) < MAX_PENDING)
    }

    fn on_tick(&mut self, now_s: f64, out: &mut dyn Output) -> anyhow::Result<()> {
        let waiting_marks = self.time_connected
            && !self.time_ended
            && !self.time_stalled
            && (0..3).any(|i| self.pending(i) > 0);
        let blocked = waiting_marks
            || (0..3).any(|i| self.connected[i] && !self.ended[i] && self.held_back(i));
        if !blocked {
            self.blocked_since = None;
            return Ok(());
        }
        let since = *self.blocked_since.get_or_insert(now_s);
        if now_s - since < self.stall_timeout_s {
            return Ok(());
        }
        if waiting_marks {
            self.time_stalled = true;
            self.stalls += 1;
            tracing::warn!(
                pending = (0..3).map(|i| self.pending(i)).sum::<usize>(),
                "timesync: no time marks while samples wait: mapped with the clock model as it stands"
            );
            for i in 0..3 {
                self.drain_pending(i, true);
            }
        }
        // The laggards (live, behind a held-back input) are declared stalled.
        let lead = (0..3)
            .filter(|&i| self.connected[i] && !self.ended[i] && self.seen[i])
            .map(|i| self.newest[i])
            .fold(f64::NEG_INFINITY, f64::max);
        for j in 0..3 {
            if self.live(j) && (!self.seen[j] || lead - self.newest[j] > self.max_lead_s) {
                self.stalled[j] = true;
                self.stalls += 1;
                tracing::warn!(
                    input = j,
                    newest_t_s = self.newest[j],
                    lead_t_s = lead,
                    "timesync: input silent while others wait: declared stalled"
                );
            }
        }
        self.blocked_since = None;
        self.emit(out);
        Ok(())
    }

    fn finished(&self) -> bool {
        (0..3).all(|i| !self.connected[i] || self.ended[i])
            && (0..3).all(|i| self.pending(i) == 0)
            && self.heap.is_empty()
    }

    fn rejected(&self) -> u64 {
        self.stats.iter().map(|s| s.late + s.duplicate).sum::<u64>() + self.forced
    }

    fn fill_health(&self, h: &mut Health) {
        for (i, c) in self.clocks.iter().enumerate() {
            let Some(c) = c else { continue };
            let f = &c.fit;
            h.clock_streams |= 1 << i;
            if let Some(m) = f.model() {
                h.clock_offset_s[i] = m.offset_at(f.last_local_s());
                h.clock_drift_s_per_s[i] = m.drift;
            }
            h.clock_residual_s[i] = f.last_residual_s;
            h.clock_last_jump_s[i] = f.last_jump_s;
            h.clock_marks[i] = f.marks;
            h.clock_unmarked[i] = c.unmarked;
            h.clock_jumps[i] = f.jumps.min(u32::MAX as u64) as u32;
            h.clock_refused[i] = f.refused.min(u32::MAX as u64) as u32;
            h.clock_window_marks[i] = f.window_marks() as u32;
        }
        h.clock_marks_unused = self.marks_unused;
    }

    fn summary(&self) -> String {
        let n = ["imu", "gnss", "odo"];
        let mut s = format!(
            "emitted {}, stalls {}, forced {}",
            self.emitted, self.stalls, self.forced
        );
        for i in 0..3 {
            if self.connected[i] {
                let st = self.stats[i];
                s += &format!(
                    "; {}: accepted {} late {} reordered {} duplicate {}",
                    n[i], st.accepted, st.late, st.reordered, st.duplicate
                );
                if let Some(c) = &self.clocks[i] {
                    let (off, drift) = c
                        .fit
                        .model()
                        .map_or((f64::NAN, f64::NAN), |m| (m.offset_at(m.t_ref_s), m.drift));
                    s += &format!(
                        " | clock: offset {off:.6} s drift {:.3} ppm marks {} jumps {} refused {} unmarked {} last residual {:.3e} s",
                        drift * 1e6,
                        c.fit.marks,
                        c.fit.jumps,
                        c.fit.refused,
                        c.unmarked,
                        c.fit.last_residual_s
                    );
                }
            }
        }
        if self.marks_unused > 0 {
            s += &format!("; marks for no declared clock {}", self.marks_unused);
        }
        s
    }
}

#[cfg(test)]
mod tests;
