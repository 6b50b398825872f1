//! The monitor's hot path does not allocate: a counting global allocator
//! around 20 000 smoothed samples (with truth input, reports and events)
//! after the stage was built.

use railnav::msg::*;
use railnav::nav::earth::blh_from_ned_offset;
use railnav::stages::api::{Output, Stage};
use railnav::stages::monitor::{MonitorSettings, MonitorStage};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;
static ALLOCS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static A: Counting = Counting;

#[derive(Default)]
struct CountOnly {
    reports: u64,
    events: u64,
}
impl Output for CountOnly {
    fn publish(&mut self, _port: usize, msg: MsgRef<'_>) {
        match msg {
            MsgRef::Accuracy(_) => self.reports += 1,
            MsgRef::Irregularity(_) => self.events += 1,
            _ => {}
        }
    }
}

fn msgs(k: usize) -> (NavState, SmoothedState) {
    let origin = nalgebra::Vector3::new(0.6, 2.0, 50.0);
    let t = k as f64 / 100.0;
    let s = 3.0 * t;
    let bump = if (s - 300.0).abs() < 5.0 {
        1.5e-3 * (1.0 + (2.0 * std::f64::consts::PI * (s - 300.0) / 10.0).cos())
    } else {
        0.0
    };
    let pt = blh_from_ned_offset(&origin, &nalgebra::Vector3::new(s, 0.0, -bump));
    let pe = blh_from_ned_offset(
        &origin,
        &nalgebra::Vector3::new(s, 1e-4 * (s / 4.0).sin(), -bump),
    );
    let mk = |p: nalgebra::Vector3<f64>| NavState {
        header: Header {
            t_s: t,
            ..Default::default()
        },
        lat_rad: p[0],
        lon_rad: p[1],
        h_m: p[2],
        vel_ned_mps: [3.0, 0.0, 0.0],
        pos_std_ned_m: [5e-3; 3],
        ..Default::default()
    };
    (
        mk(pt),
        SmoothedState {
            nav: mk(pe),
            ..Default::default()
        },
    )
}

#[test]
fn hot_path_does_not_allocate() {
    // pre-build every message (allocation outside the measured region)
    let all: Vec<(NavState, SmoothedState)> = (0..20_000).map(msgs).collect();
    for truth in [true, false] {
        let mut m = MonitorStage::from_parts(
            MonitorSettings::default(),
            std::path::Path::new("."),
            &[true, truth],
            &[true, true],
        )
        .unwrap();
        let mut out = CountOnly::default();
        let before = ALLOCS.load(Ordering::SeqCst);
        for (tr, sm) in &all {
            if truth {
                m.on_message(1, MsgRef::Nav(tr), &mut out).unwrap();
            }
            m.on_message(0, MsgRef::Smoothed(sm), &mut out).unwrap();
        }
        m.on_end_of_stream(0, &mut out).unwrap();
        let n = ALLOCS.load(Ordering::SeqCst) - before;
        assert_eq!(n, 0, "truth={truth}: {n} allocations in the hot path");
        assert!(out.reports > 50);
        assert!(out.events >= 2, "events {}", out.events);
    }
}
