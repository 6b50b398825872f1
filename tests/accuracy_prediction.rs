//! Promise: the monitor's accuracy reports name the smoother that produced
//! the states they judge (kind, lag, blend) and carry the smoother's own
//! covariance prediction of σ1(5 m) and ADEV(5 m), lateral and vertical,
//! over the same window, beside the measurement against the reference; and
//! that prediction equals `nav::smoother::relative` computed offline over
//! the filter epochs of the window.
//!
//! A pipeline built with the builder (sample survey: files → timesync →
//! mech ⇄ filter → smoother (full-run RTS, `predict_scale_m = 5`) →
//! monitor (truth as reference) → file sink, inproc transport). Offline:
//! the recorded filter epochs through the full-run RTS with covariances,
//! its backward pass into the relative predictor (newest first), the terms
//! each epoch completes, pooled over the epochs between the report's
//! `pred_t_first_s` and `pred_t_last_s`.

use railnav::msg::*;
use railnav::nav::smoother::pred_terms::{pooled, PredTerms, TermTap};
use railnav::nav::smoother::{epoch_input_from_msg, RtsSmoother, NAV_ROWS};
use railnav::pipeline::model::{ChannelDecl, PipelineBuilder, StageDecl};
use railnav::pipeline::Overflow;
use std::path::{Path, PathBuf};

fn sample(f: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data/sample")
        .join(f)
}

/// The messages of a `file_sink` `.bin` file (raw repr(C) structs).
fn read_bin<T: Copy + Default>(p: &Path) -> Vec<T> {
    let b = std::fs::read(p).unwrap();
    let sz = std::mem::size_of::<T>();
    assert_eq!(b.len() % sz, 0, "{}", p.display());
    b.chunks_exact(sz)
        .map(|c| {
            let mut v = T::default();
            // SAFETY: T is a repr(C) message of plain numbers; c holds sz bytes
            unsafe { std::ptr::copy_nonoverlapping(c.as_ptr(), &mut v as *mut T as *mut u8, sz) };
            v
        })
        .collect()
}

fn pipeline(out: &Path) -> railnav::pipeline::Pipeline {
    let cfg = sample("config.yaml");
    let mut b = PipelineBuilder::new(format!("accpred-{}", std::process::id()));
    b.path(&out.join("pipeline.toml"));
    for (c, k) in [
        ("imu.raw", MsgKind::Imu),
        ("gnss.raw", MsgKind::Gnss),
        ("odo.raw", MsgKind::Odo),
        ("imu", MsgKind::Imu),
        ("gnss", MsgKind::Gnss),
        ("odo", MsgKind::Odo),
        ("nav.ins", MsgKind::Nav),
        ("nav.filter", MsgKind::Nav),
        ("filter.epoch", MsgKind::FilterEpoch),
        ("filter.correction", MsgKind::Correction),
        ("nav.smoothed", MsgKind::Smoothed),
        ("accuracy", MsgKind::Accuracy),
    ] {
        b.channel(
            ChannelDecl::new(c)
                .kind(k)
                .buffer(4096)
                .overflow(Overflow::Block)
                .block_timeout_ms(600_000),
        );
    }
    let s = |p: PathBuf| p.display().to_string();
    b.stage(
        StageDecl::new("ingest", "kfgins_files")
            .output("imu", "imu.raw")
            .output("gnss", "gnss.raw")
            .output("odo", "odo.raw")
            .setting("imu_file", s(sample("imu.txt")))
            .setting("gnss_file", s(sample("gnss.txt")))
            .setting("odo_file", s(sample("odo.txt"))),
    )
    .stage(
        StageDecl::new("timesync", "timesync")
            .input("imu", "imu.raw")
            .input("gnss", "gnss.raw")
            .input("odo", "odo.raw")
            .output("imu", "imu")
            .output("gnss", "gnss")
            .output("odo", "odo")
            .setting("stall_timeout_s", 1_000_000.0),
    )
    .stage(
        StageDecl::new("mech", "mech")
            .input("imu", "imu")
            .input("correction", "filter.correction")
            .output("nav_ins", "nav.ins")
            .setting("config", s(cfg.clone())),
    )
    .stage(
        StageDecl::new("filter", "filter")
            .input("nav_ins", "nav.ins")
            .input("gnss", "gnss")
            .input("odo", "odo")
            .output("nav_filter", "nav.filter")
            .output("epoch", "filter.epoch")
            .output("correction", "filter.correction")
            .setting("config", s(cfg)),
    )
    .stage(
        StageDecl::new("smoother", "smoother")
            .input("epoch", "filter.epoch")
            .input("nav", "nav.filter")
            .output("smoothed", "nav.smoothed")
            .setting("smoother", "rts")
            .setting("predict_scale_m", 5.0)
            .setting("expected_duration_s", 200.0),
    )
    .stage(
        StageDecl::new("monitor", "monitor")
            .input("smoothed", "nav.smoothed")
            .output("accuracy", "accuracy")
            .setting("reference_nav", s(sample("truth.nav"))),
    )
    .stage(
        StageDecl::new("sink", "file_sink")
            .input("epoch", "filter.epoch")
            .input("accuracy", "accuracy"),
    );
    b.build().unwrap()
}

/// The predicted terms each filter epoch completes, offline: the full-run
/// RTS with covariances over the recorded epochs, its backward pass into
/// the relative predictor.
fn offline_terms(epochs: &[FilterEpoch], scale_m: f64) -> Vec<PredTerms> {
    let mut rts = RtsSmoother::<N_STATES, NAV_ROWS>::new(true, epochs.len());
    for m in epochs {
        let mut e = epoch_input_from_msg(m);
        if m.status & nav_status::PLAY_CONSIDER != 0 {
            // the gains need the model's P⁺ (as the smoother stage takes it)
            let g = nalgebra::SMatrix::<f64, N_STATES, 2>::from_column_slice(&m.play_g);
            railnav::nav::updates::nhc::add_play_leak(e.p_plus.as_mut_slice(), &g, -1.0);
        }
        rts.push(&e).unwrap();
    }
    let mut tap = TermTap::<N_STATES>::new(scale_m, 256);
    let mut terms = vec![PredTerms::default(); epochs.len()];
    rts.smooth_observed(&mut |_| {}, &mut |k, ps, a| {
        let m = &epochs[k];
        let psi = m.vel_ned_mps[1].atan2(m.vel_ned_mps[0]);
        terms[k] = tap.push_back(m.dist_m, psi, ps, a);
    });
    terms
}

#[test]
fn accuracy_reports_name_the_smoother_and_carry_its_prediction_over_the_window() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path();
    let p = pipeline(out);
    let stop = std::sync::atomic::AtomicBool::new(false);
    let reports = railnav::transport::inproc::run_pipeline(
        &p,
        out,
        &stop,
        std::time::Duration::from_secs(600),
    )
    .unwrap();
    for r in &reports {
        assert_eq!(r.ending, "finished", "{r:?}");
        assert_eq!(r.gaps + r.undelivered + r.missed + r.refused, 0, "{r:?}");
    }
    let epochs: Vec<FilterEpoch> = read_bin(&out.join("sink.epoch.bin"));
    let acc: Vec<AccuracyReport> = read_bin(&out.join("sink.accuracy.bin"));
    assert!(epochs.len() > 1000, "{} epochs", epochs.len());
    assert!(acc.len() > 20, "{} reports", acc.len());
    let terms = offline_terms(&epochs, 5.0);
    let mut checked = 0;
    for r in &acc {
        assert_eq!(r.with_reference, 1);
        assert_eq!(r.smoother_kind, smoother_kind::RTS);
        assert!(r.smoother_lag_s.is_nan() && r.smoother_blend_s == 0.0);
        assert_eq!(r.pred_scale_m, 5.0);
        if r.pred_pairs == 0 {
            continue;
        }
        // the epochs of the window, offline
        let mut sum = PredTerms::default();
        let mut n_ep = 0;
        for (m, t) in epochs.iter().zip(&terms) {
            let te = m.header.t_s;
            if te >= r.pred_t_first_s - 1e-9 && te <= r.pred_t_last_s + 1e-9 {
                sum += *t;
                n_ep += 1;
            }
        }
        assert!(
            n_ep > 10,
            "window {} .. {}",
            r.pred_t_first_s,
            r.pred_t_last_s
        );
        assert_eq!(sum.pairs, r.pred_pairs, "report at {}", r.header.t_s);
        assert_eq!(sum.cluster_pairs, r.pred_cluster_pairs);
        let (s1, ad) = pooled(&sum);
        for ax in 0..2 {
            for (what, x, y) in [
                ("σ1", r.pred_sigma1_m[ax], s1[ax]),
                ("ADEV", r.pred_adev_m[ax], ad[ax]),
            ] {
                assert!(
                    (x - y).abs() <= 1e-9 * y.abs() || (x.is_nan() && y.is_nan()),
                    "{what} axis {ax} at {}: report {x}, offline {y}",
                    r.header.t_s
                );
            }
        }
        checked += 1;
    }
    assert!(checked > 20, "{checked} reports with a prediction");
    let last = acc.last().unwrap();
    eprintln!(
        "last report ({} pairs): measured σ1(5 m) lateral {:.4} vertical {:.4} mm, predicted {:.4} / {:.4} mm; ADEV measured {:.4} / {:.4}, predicted {:.4} / {:.4} mm",
        last.pred_pairs,
        last.sigma1_m[axis::LATERAL][3] * 1e3,
        last.sigma1_m[axis::VERTICAL][3] * 1e3,
        last.pred_sigma1_m[0] * 1e3,
        last.pred_sigma1_m[1] * 1e3,
        last.adev_m[axis::LATERAL][3] * 1e3,
        last.adev_m[axis::VERTICAL][3] * 1e3,
        last.pred_adev_m[0] * 1e3,
        last.pred_adev_m[1] * 1e3,
    );
}
