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

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use crate::msg::*;
use crate::stages::api::{
    DefaultIs, Output, PortSpec, Role, Setting, SettingError, Stage, StageContext, StageSpec, Ty,
};

pub const IN_IMU: usize = 0;
pub const IN_GNSS: usize = 1;
pub const IN_ODO: usize = 2;

pub const SPEC: StageSpec = StageSpec {
    kind: "timesync",
    description: "merge IMU/GNSS/odometer onto GNSS time, in order, bounded reorder window",
    inputs: &[
        PortSpec::required("imu", MsgKind::Imu),
        PortSpec::optional("gnss", MsgKind::Gnss),
        PortSpec::optional("odo", MsgKind::Odo),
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
];

#[derive(Clone, Copy)]
enum Payload {
    Imu(ImuSample),
    Gnss(GnssFix),
    Odo(OdoSample),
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

pub struct TimeSync {
    offset_s: [f64; 3],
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

    /// Emission waits for input `i`'s watermark.
    fn waited_for(&self, i: usize) -> bool {
        self.connected[i] && !self.ended[i] && !(self.stalled[i] && self.live_mode)
    }

    fn watermark(&self) -> f64 {
        let mut w = f64::INFINITY;
        for i in 0..3 {
            if self.waited_for(i) {
                w = w.min(self.newest[i] - self.window_s);
            }
        }
        w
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
        let off = self.offset_s[input.min(2)];
        match (input, msg) {
            (IN_IMU, MsgRef::Imu(m)) => {
                let mut m = *m;
                m.header.t_s += off;
                self.accept(IN_IMU, m.header.t_s, Payload::Imu(m));
            }
            (IN_GNSS, MsgRef::Gnss(m)) => {
                let mut m = *m;
                m.header.t_s += off;
                self.accept(IN_GNSS, m.header.t_s, Payload::Gnss(m));
            }
            (IN_ODO, MsgRef::Odo(m)) => {
                let mut m = *m;
                m.header.t_s += off;
                self.accept(IN_ODO, m.header.t_s, Payload::Odo(m));
            }
            (i, m) => anyhow::bail!("timesync: unexpected {} on input {i}", m.kind().name()),
        }
        self.emit(out);
        Ok(())
    }

    fn on_end_of_stream(&mut self, input: usize, out: &mut dyn Output) -> anyhow::Result<()> {
        if input < 3 {
            self.ended[input] = true;
        }
        self.emit(out);
        Ok(())
    }

    fn accepts(&self, input: usize) -> bool {
        input >= 3 || !self.held_back(input)
    }

    fn on_tick(&mut self, now_s: f64, out: &mut dyn Output) -> anyhow::Result<()> {
        let blocked = (0..3).any(|i| self.connected[i] && !self.ended[i] && self.held_back(i));
        if !blocked {
            self.blocked_since = None;
            return Ok(());
        }
        let since = *self.blocked_since.get_or_insert(now_s);
        if now_s - since < self.stall_timeout_s {
            return Ok(());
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
        (0..3).all(|i| !self.connected[i] || self.ended[i]) && self.heap.is_empty()
    }

    fn rejected(&self) -> u64 {
        self.stats.iter().map(|s| s.late + s.duplicate).sum::<u64>() + self.forced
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
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Default)]
    struct Rec(Vec<(usize, f64, [u32; 2])>);
    impl Output for Rec {
        fn publish(&mut self, port: usize, msg: MsgRef<'_>) {
            let h = msg.header();
            self.0.push((port, h.t_s, h.sync));
        }
    }
    fn imu(t: f64) -> ImuSample {
        ImuSample {
            header: Header {
                t_s: t,
                ..Default::default()
            },
            ..Default::default()
        }
    }
    fn gnss(t: f64) -> GnssFix {
        GnssFix {
            header: Header {
                t_s: t,
                ..Default::default()
            },
            ..Default::default()
        }
    }
    fn ts(window: f64) -> TimeSync {
        ts_mode(window, false)
    }
    fn ts_mode(window: f64, live: bool) -> TimeSync {
        let mut set = toml::Table::new();
        set.insert("window_s".into(), toml::Value::Float(window));
        set.insert("live".into(), toml::Value::Boolean(live));
        let ctx = StageContext {
            inputs_connected: vec![true, true, false],
            outputs_connected: vec![true, true, false],
            ..Default::default()
        };
        TimeSync::new(&set, &ctx).unwrap()
    }

    /// Feed a fixed data set in a given interleaving; return what came out.
    fn run(order: &[(usize, f64)]) -> (Vec<(usize, f64, [u32; 2])>, [SyncStats; 3]) {
        let mut s = ts(0.05);
        let mut out = Rec::default();
        for &(i, t) in order {
            if i == 0 {
                s.on_message(0, MsgRef::Imu(&imu(t)), &mut out).unwrap();
            } else {
                s.on_message(1, MsgRef::Gnss(&gnss(t)), &mut out).unwrap();
            }
        }
        s.on_end_of_stream(0, &mut out).unwrap();
        s.on_end_of_stream(1, &mut out).unwrap();
        assert!(s.finished());
        (out.0, s.stats)
    }

    #[test]
    fn output_is_time_ordered_and_independent_of_interleaving() {
        let imus: Vec<(usize, f64)> = (0..50).map(|i| (0, i as f64 * 0.01)).collect();
        let gns: Vec<(usize, f64)> = (0..5).map(|i| (1, 0.005 + i as f64 * 0.1)).collect();
        // all imu first, then all gnss
        let a: Vec<_> = imus.iter().chain(gns.iter()).copied().collect();
        // gnss first
        let b: Vec<_> = gns.iter().chain(imus.iter()).copied().collect();
        // interleaved
        let mut c = Vec::new();
        for (k, x) in imus.iter().enumerate() {
            c.push(*x);
            if k % 10 == 0 {
                c.push(gns[k / 10]);
            }
        }
        let (ra, _) = run(&a);
        let (rb, _) = run(&b);
        let (rc, _) = run(&c);
        assert_eq!(ra.len(), 55);
        assert_eq!(ra, rb);
        assert_eq!(ra, rc);
        for w in ra.windows(2) {
            assert!(w[0].1 <= w[1].1, "time order");
        }
        // sync counters: an imu at 0.01 comes after the gnss at 0.005
        let first_imu_after = ra.iter().find(|e| e.0 == 0 && e.1 > 0.006).unwrap();
        assert_eq!(first_imu_after.2, [1, 0]);
        let first = ra[0];
        assert_eq!((first.0, first.2), (0, [0, 0]));
    }

    #[test]
    fn counts_late_reordered_and_duplicate_samples() {
        // window 0.05: 0.30 reorders fine after 0.32; 0.20 is too late; 0.32 twice is a duplicate
        let order = [
            (0, 0.30 - 0.01),
            (0, 0.32),
            (0, 0.32),
            (0, 0.30),
            (0, 0.20),
            (0, 0.40),
        ];
        let (out, st) = run(&order);
        assert_eq!(st[0].duplicate, 1);
        assert_eq!(st[0].reordered, 1);
        assert_eq!(st[0].late, 1);
        assert_eq!(st[0].accepted, 4);
        let ts: Vec<f64> = out.iter().map(|e| e.1).collect();
        assert_eq!(ts, vec![0.29, 0.30, 0.32, 0.40]);
    }

    #[test]
    fn a_leading_stream_is_held_back_until_the_other_catches_up() {
        let mut s = ts(0.05);
        let mut out = Rec::default();
        s.on_message(1, MsgRef::Gnss(&gnss(0.0)), &mut out).unwrap();
        let mut i = 0;
        while s.accepts(0) {
            s.on_message(0, MsgRef::Imu(&imu(i as f64 * 0.01)), &mut out)
                .unwrap();
            i += 1;
        }
        // max_lead 2 s: imu is held back just after 2 s ahead of the gnss at 0
        assert_eq!(i, 202);
        s.on_message(1, MsgRef::Gnss(&gnss(1.0)), &mut out).unwrap();
        assert!(s.accepts(0));
        assert!(!s.accepts(1) || s.newest[1] - s.newest[0] <= s.max_lead_s);
    }

    fn fill_until_held_back(s: &mut TimeSync, out: &mut Rec) -> usize {
        s.on_message(1, MsgRef::Gnss(&gnss(0.0)), out).unwrap();
        let mut i = 0;
        while s.accepts(0) {
            s.on_message(0, MsgRef::Imu(&imu(i as f64 * 0.01)), out)
                .unwrap();
            i += 1;
        }
        i
    }

    #[test]
    fn live_a_silent_stream_is_declared_stalled_and_ignored() {
        let mut s = ts_mode(0.05, true);
        let mut out = Rec::default();
        fill_until_held_back(&mut s, &mut out);
        let before = out.0.len();
        s.on_tick(10.0, &mut out).unwrap();
        s.on_tick(10.5, &mut out).unwrap();
        assert!(!s.accepts(0), "not yet: 0.5 s < stall timeout");
        s.on_tick(11.1, &mut out).unwrap();
        assert_eq!(s.stalls, 1);
        assert!(s.accepts(0), "imu flows again");
        assert!(
            out.0.len() > before,
            "buffered imu emitted up to its own watermark"
        );
        // gnss comes back with an old fix: late, counted
        s.on_message(1, MsgRef::Gnss(&gnss(0.5)), &mut out).unwrap();
        assert_eq!(s.stats[1].late, 1);
    }

    #[test]
    fn replay_a_silent_stream_is_stalled_but_still_waited_for() {
        let mut s = ts(0.05);
        let mut out = Rec::default();
        fill_until_held_back(&mut s, &mut out);
        s.on_tick(10.0, &mut out).unwrap();
        s.on_tick(11.1, &mut out).unwrap();
        assert_eq!(s.stalls, 1);
        assert!(s.accepts(0), "reading resumes");
        let before = out.0.len();
        for i in 300..400 {
            s.on_message(0, MsgRef::Imu(&imu(i as f64 * 0.01)), &mut out)
                .unwrap();
        }
        assert_eq!(out.0.len(), before, "emission waits for the gnss watermark");
        // the late-starting gnss arrives: nothing is late, order is by time
        s.on_message(1, MsgRef::Gnss(&gnss(0.5)), &mut out).unwrap();
        assert_eq!(s.stats[1].late, 0);
        s.on_end_of_stream(0, &mut out).unwrap();
        s.on_end_of_stream(1, &mut out).unwrap();
        for w in out.0.windows(2) {
            assert!(w[0].1 <= w[1].1);
        }
        assert!(s.finished());
    }
}
