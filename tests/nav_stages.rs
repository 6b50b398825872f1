//! The mech and filter stages driven directly by a tiny in-test driver that
//! interleaves deliveries in random (seeded) orders: the outputs must be
//! bit-identical whatever the order, and equal to the in-process engine with
//! the same slotted feedback.
mod nav_support;

use std::collections::VecDeque;
use std::hash::Hasher;

use nav_support::*;
use railnav::msg::{Correction, FilterEpoch, GnssFix, ImuSample, MsgRef, NavState};
use railnav::nav::config::{FeedbackMode, NavMode};
use railnav::stages::api::{Output, Stage};
use railnav::stages::{filter, mech};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn bytes<T>(v: &T) -> &[u8] {
    // repr(C) message structs with explicit padding: every byte is initialised
    unsafe { std::slice::from_raw_parts(v as *const T as *const u8, std::mem::size_of::<T>()) }
}

#[derive(Default)]
struct Outs {
    nav_ins: VecDeque<NavState>,
    corrections: VecDeque<Correction>,
    nav_filter: Vec<NavState>,
    epoch_hash: std::collections::hash_map::DefaultHasher,
    n_epochs: usize,
    n_corr: usize,
}

struct MechOut<'a>(&'a mut Outs);
impl Output for MechOut<'_> {
    fn publish(&mut self, port: usize, msg: MsgRef<'_>) {
        match (port, msg) {
            (mech::OUT_NAV_INS, MsgRef::Nav(n)) => self.0.nav_ins.push_back(*n),
            _ => panic!("unexpected mech output"),
        }
    }
}
struct FilterOut<'a>(&'a mut Outs);
impl Output for FilterOut<'_> {
    fn publish(&mut self, port: usize, msg: MsgRef<'_>) {
        match (port, msg) {
            (filter::OUT_NAV_FILTER, MsgRef::Nav(n)) => self.0.nav_filter.push(*n),
            (filter::OUT_EPOCH, MsgRef::FilterEpoch(e)) => {
                self.0.epoch_hash.write(bytes::<FilterEpoch>(e));
                self.0.n_epochs += 1;
            }
            (filter::OUT_CORRECTION, MsgRef::Correction(c)) => {
                self.0.corrections.push_back(*c);
                self.0.n_corr += 1;
            }
            _ => panic!("unexpected filter output"),
        }
    }
}

/// Timesync's sync counters: GNSS emitted before an IMU sample are those
/// strictly earlier (equal times go IMU first).
fn with_sync(imu: &[ImuSample], gnss: &[GnssFix]) -> Vec<ImuSample> {
    let mut gi = 0;
    imu.iter()
        .map(|s| {
            while gi < gnss.len() && gnss[gi].header.t_s < s.header.t_s {
                gi += 1;
            }
            let mut s = *s;
            s.header.sync = [gi as u32, 0];
            s
        })
        .collect()
}

struct RunOut {
    nav_filter: Vec<NavState>,
    epoch_hash: u64,
    n_epochs: usize,
    n_corr: usize,
}

fn drive(
    cfg: &railnav::nav::config::FilterConfig,
    imu: &[ImuSample],
    gnss: &[GnssFix],
    seed: u64,
) -> RunOut {
    drive_with(cfg, imu, gnss, seed, false)
}

/// `mech_gnss`: mech reads the GNSS channel too (in-motion alignment).
fn drive_with(
    cfg: &railnav::nav::config::FilterConfig,
    imu: &[ImuSample],
    gnss: &[GnssFix],
    seed: u64,
    mech_gnss: bool,
) -> RunOut {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut m = mech::MechStage::new(cfg, &[true, true, mech_gnss]).unwrap();
    let (mut gm, mut gm_eos) = (0usize, !mech_gnss);
    let mut f = filter::FilterStage::new(cfg, &[true, true, false]).unwrap();
    let mut o = Outs::default();
    let (mut ii, mut gi) = (0usize, 0usize);
    let (mut imu_eos, mut gnss_eos, mut nav_eos, mut corr_eos) = (false, false, false, false);
    // burst sizes make some orders run one side far ahead
    loop {
        let mut cands: Vec<u8> = Vec::new();
        if ii < imu.len() && m.accepts(mech::IN_IMU) {
            cands.push(0);
        }
        if ii == imu.len() && !imu_eos {
            cands.push(1);
        }
        if gi < gnss.len() && f.accepts(filter::IN_GNSS) {
            cands.push(2);
        }
        if gi == gnss.len() && !gnss_eos {
            cands.push(3);
        }
        if !o.nav_ins.is_empty() && f.accepts(filter::IN_NAV_INS) {
            cands.push(4);
        }
        if o.nav_ins.is_empty() && m.finished() && !nav_eos {
            cands.push(5);
        }
        if !o.corrections.is_empty() {
            cands.push(6);
        }
        if o.corrections.is_empty() && f.finished() && !corr_eos {
            cands.push(7);
        }
        if mech_gnss && gm < gnss.len() && m.accepts(mech::IN_GNSS) {
            cands.push(8);
        }
        if gm == gnss.len() && !gm_eos {
            cands.push(9);
        }
        if cands.is_empty() {
            break;
        }
        let c = cands[rng.random_range(0..cands.len())];
        let burst = 1 + rng.random_range(0..40usize);
        match c {
            0 => {
                for _ in 0..burst {
                    if ii < imu.len() && m.accepts(mech::IN_IMU) {
                        m.on_message(mech::IN_IMU, MsgRef::Imu(&imu[ii]), &mut MechOut(&mut o))
                            .unwrap();
                        ii += 1;
                    }
                }
            }
            1 => {
                m.on_end_of_stream(mech::IN_IMU, &mut MechOut(&mut o))
                    .unwrap();
                imu_eos = true;
            }
            2 => {
                f.on_message(
                    filter::IN_GNSS,
                    MsgRef::Gnss(&gnss[gi]),
                    &mut FilterOut(&mut o),
                )
                .unwrap();
                gi += 1;
            }
            3 => {
                f.on_end_of_stream(filter::IN_GNSS, &mut FilterOut(&mut o))
                    .unwrap();
                gnss_eos = true;
            }
            4 => {
                for _ in 0..burst {
                    if f.accepts(filter::IN_NAV_INS) {
                        if let Some(n) = o.nav_ins.pop_front() {
                            f.on_message(
                                filter::IN_NAV_INS,
                                MsgRef::Nav(&n),
                                &mut FilterOut(&mut o),
                            )
                            .unwrap();
                        }
                    }
                }
            }
            5 => {
                f.on_end_of_stream(filter::IN_NAV_INS, &mut FilterOut(&mut o))
                    .unwrap();
                nav_eos = true;
            }
            6 => {
                let cc = o.corrections.pop_front().unwrap();
                m.on_message(
                    mech::IN_CORRECTION,
                    MsgRef::Correction(&cc),
                    &mut MechOut(&mut o),
                )
                .unwrap();
            }
            7 => {
                m.on_end_of_stream(mech::IN_CORRECTION, &mut MechOut(&mut o))
                    .unwrap();
                corr_eos = true;
            }
            8 => {
                m.on_message(mech::IN_GNSS, MsgRef::Gnss(&gnss[gm]), &mut MechOut(&mut o))
                    .unwrap();
                gm += 1;
            }
            _ => {
                m.on_end_of_stream(mech::IN_GNSS, &mut MechOut(&mut o))
                    .unwrap();
                gm_eos = true;
            }
        }
    }
    assert!(
        m.finished() && f.finished(),
        "driver ended before the stages finished"
    );
    eprintln!("seed {seed}: {} | {}", m.summary(), f.summary());
    RunOut {
        nav_filter: o.nav_filter,
        epoch_hash: o.epoch_hash.finish(),
        n_epochs: o.n_epochs,
        n_corr: o.n_corr,
    }
}

/// The test survey: a navigation-grade IMU, RTK fixes on IMU samples (the
/// t_g == t_k case) and every third one between samples; slotted feedback.
fn survey(tr: &Traj, seed: u64) -> (Data, railnav::nav::config::FilterConfig) {
    let mut g = GnssModel::default();
    g.offset_s = 0.0;
    let imu_m = ImuModel {
        arw: 0.003f64.to_radians() / 60.0,
        vrw: 0.03 / 60.0,
        ..Default::default()
    };
    let mut d = generate(tr, &imu_m, &g, 200.0, 1.0, seed);
    for (i, fix) in d.gnss.iter_mut().enumerate() {
        if i % 3 == 1 {
            fix.header.t_s += 0.0021;
        }
    }
    let mut cfg = config_for(tr, &g, 1.0, NavMode::Nhc);
    cfg.feedback = FeedbackMode::Slotted {
        period_s: 1.0,
        delay_s: 0.3,
    };
    (d, cfg)
}

/// Every run bit-identical to the first, and the in-process engine with the
/// same config too.
fn assert_identical_and_equal_to_engine(
    runs: &[RunOut],
    cfg: &railnav::nav::config::FilterConfig,
    d: &Data,
) {
    for r in &runs[1..] {
        assert_eq!(r.n_epochs, runs[0].n_epochs);
        assert_eq!(r.n_corr, runs[0].n_corr);
        assert_eq!(
            r.epoch_hash, runs[0].epoch_hash,
            "filter epochs differ between interleavings"
        );
        assert_eq!(r.nav_filter.len(), runs[0].nav_filter.len());
        for (a, b) in r.nav_filter.iter().zip(&runs[0].nav_filter) {
            assert_eq!(
                bytes(a),
                bytes(b),
                "nav.filter differs at t = {}",
                a.header.t_s
            );
        }
    }
    let (c, _) = run_engine(cfg, d, false);
    assert_eq!(c.nav.len(), runs[0].nav_filter.len());
    for (a, b) in c.nav.iter().zip(&runs[0].nav_filter) {
        let mut a = *a;
        a.header.sync = b.header.sync; // the engine's raw IMU had no sync counters
        assert_eq!(
            bytes(&a),
            bytes(b),
            "engine and stages differ at t = {}",
            b.header.t_s
        );
    }
}

#[test]
fn stages_bit_identical_under_any_interleaving_and_equal_to_engine() {
    let tr = Traj {
        times: [5.0, 25.0, 30.0, 50.0],
        ..Default::default()
    };
    let (d, cfg) = survey(&tr, 11);
    let imu = with_sync(&d.imu, &d.gnss);
    let runs: Vec<RunOut> = [1u64, 2, 3, 4]
        .iter()
        .map(|s| drive(&cfg, &imu, &d.gnss, *s))
        .collect();
    assert_eq!(runs[0].nav_filter.len(), imu.len());
    assert!(runs[0].n_corr > 60 && runs[0].n_epochs > 700);
    assert_identical_and_equal_to_engine(&runs, &cfg, &d);
    // and the solution is good
    let e = errors(&tr, &runs[0].nav_filter);
    let worst = e
        .iter()
        .filter(|x| x.0 > 10.0)
        .map(|x| x.1.norm())
        .fold(0.0, f64::max);
    assert!(worst < 0.05, "worst position error {worst}");
}

/// In-motion alignment in the mech stage (it reads the GNSS channel too):
/// whatever the interleaving, the stages align at the same fix, from the
/// same bits as the engine, and then run bit-identically to it.
#[test]
fn gnss_track_alignment_in_mech_is_order_independent_and_equal_to_engine() {
    let tr = Traj::default();
    let (d, mut cfg) = survey(&tr, 8);
    cfg.init.att_rpy_rad = [0.0, 0.0, 0.0];
    cfg.align = railnav::nav::config::AlignMode::GnssTrack { min_speed_mps: 1.0 };
    cfg.init.att_std_rad = [0.01, 0.01, 0.05];
    cfg.init.vel_std_ned_mps = [0.1; 3];
    // the stage refuses gnss_track without its gnss input
    let e = mech::MechStage::new(&cfg, &[true, true, false])
        .err()
        .unwrap();
    assert!(e.to_string().contains("needs the `gnss` input"), "{e}");
    let imu = with_sync(&d.imu, &d.gnss);
    let runs: Vec<RunOut> = [1u64, 2, 3]
        .iter()
        .map(|s| drive_with(&cfg, &imu, &d.gnss, *s, true))
        .collect();
    let t0 = runs[0].nav_filter[0].header.t_s;
    assert!(t0 > 20.0 && t0 < 30.0, "navigation starts at {t0}");
    assert_identical_and_equal_to_engine(&runs, &cfg, &d);
}
