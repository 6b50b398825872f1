use super::*;
use crate::msg::time_mark_source;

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

/// A sensor clock 0.3 s behind GNSS time and 50 ppm fast.
fn local_of(g: f64) -> f64 {
    (g - 0.3) * (1.0 + 50e-6)
}

fn mark(g: f64, local: f64) -> TimeMark {
    TimeMark {
        header: Header {
            t_s: local,
            ..Default::default()
        },
        gnss_t_s: g,
        clock: 0,
        source: time_mark_source::MARK,
    }
}

fn ts_clock() -> TimeSync {
    let ctx = StageContext {
        inputs_connected: vec![true, false, false, true],
        outputs_connected: vec![true, false, false],
        ..Default::default()
    };
    TimeSync::new(&toml::Table::new(), &ctx).unwrap()
}

/// 30 s of 200 Hz IMU samples and 1 Hz marks on the sensor clock, in an
/// interleaving: marks `lead` seconds of data ahead of (or behind) the IMU.
fn clock_run(lead: f64, jump_at: Option<f64>) -> (Vec<(usize, f64, [u32; 2])>, TimeSync) {
    let mut s = ts_clock();
    let mut out = Rec::default();
    let step = |g: f64| match jump_at {
        Some(j) if g >= j => 1.0,
        _ => 0.0,
    };
    let imu_g: Vec<f64> = (0..6000).map(|k| 100.0 + k as f64 * 0.005).collect();
    let marks: Vec<f64> = (100..130).map(|k| k as f64).collect();
    let mut mi = 0;
    for &g in &imu_g {
        while mi < marks.len() && marks[mi] <= g + lead {
            let m = marks[mi];
            s.on_message(
                IN_TIME,
                MsgRef::TimeMark(&mark(m, local_of(m) + step(m))),
                &mut out,
            )
            .unwrap();
            mi += 1;
        }
        s.on_message(IN_IMU, MsgRef::Imu(&imu(local_of(g) + step(g))), &mut out)
            .unwrap();
    }
    while mi < marks.len() {
        let m = marks[mi];
        s.on_message(
            IN_TIME,
            MsgRef::TimeMark(&mark(m, local_of(m) + step(m))),
            &mut out,
        )
        .unwrap();
        mi += 1;
    }
    s.on_end_of_stream(IN_IMU, &mut out).unwrap();
    s.on_end_of_stream(IN_TIME, &mut out).unwrap();
    assert!(s.finished());
    (out.0, s)
}

#[test]
fn the_clock_model_maps_a_0_3_s_offset_and_50_ppm_drift_to_gnss_time_within_0_1_ms() {
    let (out, s) = clock_run(0.0, None);
    assert_eq!(out.len(), 6000);
    let mut worst: f64 = 0.0;
    for (k, e) in out.iter().enumerate() {
        let g = 100.0 + k as f64 * 0.005;
        worst = worst.max((e.1 - g).abs());
    }
    assert!(worst < 1e-4, "worst {worst} s");
    let c = s.clocks[IN_IMU].as_ref().unwrap();
    assert_eq!((c.fit.marks, c.fit.jumps, c.unmarked), (30, 0, 0));
    assert!(s.summary().contains("marks 30 jumps 0"), "{}", s.summary());
}

#[test]
fn health_carries_the_clock_state_offset_drift_marks_and_residual() {
    let (_, s) = clock_run(0.0, None);
    let mut h = Health::default();
    s.fill_health(&mut h);
    assert_eq!(h.clock_streams, 1, "only the imu stream has a clock");
    // gnss = local/(1 + d) + 0.3: at the newest mark (gnss 129) the offset
    // gnss − local is 129 − local_of(129); the rate error 1/(1 + d) − 1.
    let want_off = 129.0 - local_of(129.0);
    assert!((h.clock_offset_s[0] - want_off).abs() < 1e-6, "{h:?}");
    let want_drift = 1.0 / (1.0 + 50e-6) - 1.0;
    assert!((h.clock_drift_s_per_s[0] - want_drift).abs() < 1e-9);
    assert_eq!(
        (h.clock_marks[0], h.clock_jumps[0], h.clock_refused[0]),
        (30, 0, 0)
    );
    assert_eq!(h.clock_window_marks[0], 30);
    assert_eq!(h.clock_unmarked[0], 0);
    // an exact linear clock: the newest residual is rounding only
    assert!(
        h.clock_residual_s[0].abs() < 1e-9,
        "{}",
        h.clock_residual_s[0]
    );
    assert_eq!(h.clock_marks_unused, 0);
    // no other stream has a model: its entries stay zero
    assert_eq!((h.clock_offset_s[1], h.clock_marks[2]), (0.0, 0));
}

#[test]
fn health_reports_a_clock_jump_and_marks_for_an_undeclared_clock() {
    let (_, s) = clock_run(0.0, Some(115.0));
    let mut h = Health::default();
    s.fill_health(&mut h);
    assert_eq!(h.clock_jumps[0], 1);
    assert!((h.clock_last_jump_s[0] + 1.0).abs() < 1e-3, "{h:?}");
    // the window restarted at the jump's mark (gnss 115): 15 marks since
    assert_eq!(h.clock_window_marks[0], 15);
    let mut s = ts_clock();
    let mut out = Rec::default();
    let mut m = mark(200.0, 200.0);
    m.clock = 2; // odo: no clock model declared
    s.on_message(IN_TIME, MsgRef::TimeMark(&m), &mut out)
        .unwrap();
    let mut h = Health::default();
    s.fill_health(&mut h);
    assert_eq!(h.clock_marks_unused, 1);
    assert!(s.summary().contains("marks for no declared clock 1"));
}

#[test]
fn the_clock_mapping_does_not_depend_on_how_marks_and_samples_interleave() {
    let (a, _) = clock_run(0.0, None);
    let (b, _) = clock_run(5.0, None);
    let (c, _) = clock_run(-0.9, None);
    assert_eq!(a, b);
    assert_eq!(a, c);
}

#[test]
fn an_injected_1_s_clock_jump_is_reported() {
    let (out, s) = clock_run(0.0, Some(115.0));
    let c = s.clocks[IN_IMU].as_ref().unwrap();
    assert_eq!(c.fit.jumps, 1);
    assert!((c.fit.last_jump_s + 1.0).abs() < 1e-3);
    assert!(s.summary().contains("jumps 1"), "{}", s.summary());
    // The samples between the jump and the mark that shows it (plus the
    // lag) are mapped a second off, ahead: the correct ones after them are
    // then late, counted. Away from that stretch every sample maps within
    // 0.1 ms of its GNSS time (the 5 ms grid).
    assert!(s.stats[IN_IMU].late > 0);
    let mut n_checked = 0;
    for e in &out {
        if !(115.0..=117.6).contains(&e.1) {
            let g = (e.1 / 0.005).round() * 0.005;
            assert!((e.1 - g).abs() < 1e-4, "sample mapped to {}", e.1);
            n_checked += 1;
        }
    }
    assert!(n_checked > 5000, "{n_checked}");
}

#[test]
fn samples_waiting_for_silent_marks_are_mapped_after_the_stall_timeout_and_counted() {
    let mut s = ts_clock();
    let mut out = Rec::default();
    s.on_message(
        IN_TIME,
        MsgRef::TimeMark(&mark(100.0, local_of(100.0))),
        &mut out,
    )
    .unwrap();
    for k in 0..1000 {
        let g = 100.0 + k as f64 * 0.005;
        s.on_message(IN_IMU, MsgRef::Imu(&imu(local_of(g))), &mut out)
            .unwrap();
    }
    let before = out.0.len();
    s.on_tick(10.0, &mut out).unwrap();
    s.on_tick(11.5, &mut out).unwrap();
    assert!(out.0.len() > before);
    assert!(s.clocks[IN_IMU].as_ref().unwrap().unmarked > 0);
    assert_eq!(s.stalls, 1);
}
