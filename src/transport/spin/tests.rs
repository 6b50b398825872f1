use super::*;
use std::time::{Duration, Instant};

const CFG: SpinConfig = SpinConfig {
    budget: Duration::from_micros(300),
    lead: Duration::from_micros(100),
};

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

fn fed(times: &[f64]) -> ArrivalPredictor {
    let mut p = ArrivalPredictor::new();
    for &t in times {
        p.on_arrival(t);
    }
    p
}

#[test]
fn a_regular_200_hz_input_is_predicted_after_min_agreeing_deltas() {
    // arrivals at 0, 5, 10, ... ms: the first delta seeds the period,
    // MIN_AGREEING more make it predictable
    let t: Vec<f64> = (0..=MIN_AGREEING as usize + 1)
        .map(|i| i as f64 * 0.005)
        .collect();
    let p = fed(&t[..MIN_AGREEING as usize + 1]);
    assert_eq!(p.agreeing, MIN_AGREEING - 1);
    assert_eq!(p.window(p.last_s, &CFG), None);
    let p = fed(&t);
    assert_eq!(p.agreeing, MIN_AGREEING);
    assert!(close(p.period_s, 0.005));
    // next arrival at last + 5 ms: window [last + 4.9 ms, last + 5.2 ms]
    let (s, e) = p.window(p.last_s + 0.001, &CFG).unwrap();
    assert!(close(s, p.last_s + 0.0049), "{s}");
    assert!(close(e, p.last_s + 0.0052), "{e}");
}

#[test]
fn the_ewma_moves_by_alpha_of_the_deviation() {
    let mut p = fed(&[0.0, 0.010]); // period 10 ms
    p.on_arrival(0.022); // delta 12 ms: within OUTLIER
    assert!(close(p.period_s, 0.010 + ALPHA * 0.002));
    assert_eq!((p.agreeing, p.outliers), (1, 0));
}

#[test]
fn outliers_do_not_move_the_estimate_until_the_rate_really_changed() {
    let mut p = fed(&[0.0, 0.005, 0.010, 0.015, 0.020, 0.025]);
    assert!(close(p.period_s, 0.005));
    // a pause of 50 ms: an outlier, not learnt; the phase re-anchors at
    // it (silent for more than 1 + MAX_MISSED periods), and with the
    // grid hold the next arrival is still predicted (without it, as in LAST_ARRIVAL: not)
    let mut q = ArrivalPredictor::with_tuning(&SpinTuning::LAST_ARRIVAL);
    for t in [0.0, 0.005, 0.010, 0.015, 0.020, 0.025, 0.075] {
        q.on_arrival(t);
    }
    assert_eq!(q.window(0.076, &CFG), None);
    p.on_arrival(0.075);
    assert!(close(p.period_s, 0.005));
    assert_eq!(p.outliers, 1);
    assert!(close(p.phase_s, 0.075));
    let (s, _) = p.window(0.076, &CFG).unwrap();
    assert!(close(s, 0.0799), "{s}");
    // back to 5 ms: learnt again at once
    p.on_arrival(0.080);
    assert_eq!(p.outliers, 0);
    assert!(p.window(0.081, &CFG).is_some());
    // the source halves its rate: after RESTART_AFTER deltas of 10 ms the
    // estimate restarts at 10 ms
    let mut t = 0.080;
    for _ in 0..RESTART_AFTER {
        t += 0.010;
        p.on_arrival(t);
    }
    assert!(close(p.period_s, 0.010));
    assert_eq!(p.agreeing, 0);
}

#[test]
fn a_missed_arrival_moves_the_window_one_period_on_then_gives_up() {
    let p = fed(&[0.0, 0.005, 0.010, 0.015, 0.020, 0.025]);
    let last = 0.025;
    // just after window 1 ended (last + 5.2 ms): window 2
    let (s, _) = p.window(last + 0.0052 + 1e-6, &CFG).unwrap();
    assert!(close(s, last + 0.0099), "{s}");
    // inside window 1: still window 1
    let (s, _) = p.window(last + 0.0050, &CFG).unwrap();
    assert!(close(s, last + 0.0049), "{s}");
    // window 1 + MAX_MISSED is the last one
    let k = (1 + MAX_MISSED) as f64;
    let (s, _) = p.window(last + (k - 1.0) * 0.005 + 0.0003, &CFG).unwrap();
    assert!(close(s, last + k * 0.005 - 0.0001), "{s}");
    assert_eq!(p.window(last + k * 0.005 + 0.0003, &CFG), None);
}

#[test]
fn too_fast_or_too_slow_inputs_and_off_are_not_predicted() {
    // 1 ms period < budget / MAX_DUTY = 1.2 ms
    let t: Vec<f64> = (0..10).map(|i| i as f64 * 0.001).collect();
    assert!(close(CFG.min_period_s(), 0.0012));
    assert_eq!(fed(&t).window(0.0095, &CFG), None);
    // 1.5 ms period is predicted
    let t: Vec<f64> = (0..10).map(|i| i as f64 * 0.0015).collect();
    assert!(fed(&t).window(0.0136, &CFG).is_some());
    // 3 s period is not
    let t: Vec<f64> = (0..10).map(|i| i as f64 * 3.0).collect();
    assert_eq!(fed(&t).window(27.5, &CFG), None);
    // off
    let t: Vec<f64> = (0..10).map(|i| i as f64 * 0.005).collect();
    assert_eq!(fed(&t).window(0.046, &SpinConfig::OFF), None);
}

#[test]
fn the_earliest_accepting_input_wins() {
    let a = fed(&(0..10).map(|i| i as f64 * 0.005).collect::<Vec<_>>()); // next 0.050
    let b = fed(&(0..10)
        .map(|i| 0.002 + i as f64 * 0.005)
        .collect::<Vec<_>>()); // next 0.052
    let now = 0.0465;
    let w = earliest_window(&[a, b], &[true, true], now, &CFG).unwrap();
    assert!(close(w.0, 0.0499), "{w:?}");
    let w = earliest_window(&[a, b], &[false, true], now, &CFG).unwrap();
    assert!(close(w.0, 0.0519), "{w:?}");
    assert_eq!(earliest_window(&[a, b], &[false, false], now, &CFG), None);
}

#[test]
fn a_late_detected_arrival_moves_the_phase_by_the_gain_only() {
    // a 5 ms grid; the 7th arrival is detected 80 µs late (an event wake)
    let mut p = fed(&[0.0, 0.005, 0.010, 0.015, 0.020, 0.025]);
    assert!(close(p.phase_s, 0.025));
    p.on_arrival(0.030 + 80e-6);
    assert!(
        close(p.phase_s, 0.030 + PHASE_GAIN * 80e-6),
        "{}",
        p.phase_s
    );
    // the next window opens lead before 35 ms + 20 µs, not 35.08 ms
    let (s, _) = p.window(0.031, &CFG).unwrap();
    let period = p.period_s;
    assert!(close(s, p.phase_s + period - 0.0001), "{s}");
    // (the period estimate moved by ALPHA of the 80 µs too)
    assert!(close(s, 0.0349 + 20e-6 + ALPHA * 80e-6), "{s}");
    // the last-arrival anchor (gain 1): at the late arrival itself
    let mut q = ArrivalPredictor::with_gain(SpinTuning::LAST_ARRIVAL.phase_gain);
    for t in [0.0, 0.005, 0.010, 0.015, 0.020, 0.025, 0.030 + 80e-6] {
        q.on_arrival(t);
    }
    assert!(close(q.phase_s, 0.030 + 80e-6));
    assert!(close(q.phase_s, q.last_s));
}

#[test]
fn the_phase_converges_on_the_mean_of_a_jittery_grid() {
    // arrivals alternately on the grid and 60 µs late: the phase error
    // stays within [0, 60] µs and settles near the mean (30 µs) after a
    // few dozen arrivals (geometric, factor 1 - gain per arrival)
    let mut p = ArrivalPredictor::new();
    let mut t = 0.0;
    for i in 0..200 {
        t = i as f64 * 0.005 + if i % 2 == 1 { 60e-6 } else { 0.0 };
        p.on_arrival(t);
    }
    let grid = 199.0 * 0.005;
    let err = p.phase_s - grid;
    assert!((0.0..=60e-6).contains(&err), "{err}");
    // after an on-grid (even) and a late (odd) arrival the lock sits at
    // 60 µs·g/(2-g) (even) or 60 µs/(2-g) (odd) of the alternation
    let g = PHASE_GAIN;
    // (within the few µs by which the period estimate oscillates)
    assert!((err - 60e-6 / (2.0 - g)).abs() < 6e-6, "{err}");
    assert!(t > grid);
}

#[test]
fn a_jump_of_the_grid_re_anchors_the_phase() {
    let mut p = fed(&[0.0, 0.005, 0.010, 0.015, 0.020, 0.025]);
    // 1.5 ms off the grid (> PHASE_RESET of 5 ms = 1 ms): held once,
    // re-anchored at the second in a row
    p.on_arrival(0.0315);
    assert!(close(p.phase_s, 0.025));
    assert_eq!(p.off_grid, 1);
    p.on_arrival(0.0365);
    assert!(close(p.phase_s, 0.0365));
    assert_eq!(p.off_grid, 0);
    // without the hold (LAST_ARRIVAL): re-anchored at once
    let mut q = ArrivalPredictor::with_tuning(&SpinTuning::LAST_ARRIVAL);
    for t in [0.0, 0.005, 0.010, 0.015, 0.020, 0.025, 0.0315] {
        q.on_arrival(t);
    }
    assert!(close(q.phase_s, 0.0315));
    // 0.9 ms off: still locked (moves by the gain)
    let mut q = fed(&[0.0, 0.005, 0.010, 0.015, 0.020, 0.025]);
    q.on_arrival(0.0309);
    assert!(close(q.phase_s, 0.030 + PHASE_GAIN * 0.0009));
    // a skipped sample (k = 2) keeps the lock on the grid
    let mut r = fed(&[0.0, 0.005, 0.010, 0.015, 0.020, 0.025]);
    r.on_arrival(0.035 + 40e-6);
    assert!(close(r.phase_s, 0.035 + PHASE_GAIN * 40e-6));
}

#[test]
fn one_disturbed_window_does_not_pause_two_within_a_second_do() {
    let mut pause = SpinPause::new();
    let t0 = Instant::now();
    let ms = Duration::from_millis;
    // windows_to_pause 2
    assert!(!pause.window_disturbed(t0, 2));
    assert!(!pause.paused(t0));
    // the next one 1.5 s later: isolated again, no pause
    assert!(!pause.window_disturbed(t0 + ms(1500), 2));
    assert!(!pause.paused(t0 + ms(1501)));
    // a second within 1 s: a 50 ms pause
    assert!(pause.window_disturbed(t0 + ms(1600), 2));
    assert!(pause.paused(t0 + ms(1649)));
    assert!(!pause.paused(t0 + ms(1651)));
    // two more within 1 s of that pause's end: 100 ms
    assert!(!pause.window_disturbed(t0 + ms(1700), 2));
    assert!(pause.window_disturbed(t0 + ms(1710), 2));
    assert!(pause.paused(t0 + ms(1809)));
    assert!(!pause.paused(t0 + ms(1811)));
}

#[test]
fn last_arrival_pauses_on_every_disturbed_window_doubling_up_to_3_2_s() {
    let mut pause = SpinPause::new();
    let t0 = Instant::now();
    let ms = Duration::from_millis;
    let n = SpinTuning::LAST_ARRIVAL.windows_to_pause;
    assert!(pause.window_disturbed(t0, n));
    assert!(pause.paused(t0 + ms(49)) && !pause.paused(t0 + ms(51)));
    // contended again right after each pause: 100, 200, ... 3200 ms
    let mut t = t0 + ms(50);
    for level in 1..=7u32 {
        assert!(pause.window_disturbed(t, n));
        let len = ms(50 * (1 << level.min(6)));
        assert!(pause.paused(t + len - ms(1)), "level {level}");
        assert!(!pause.paused(t + len + ms(1)), "level {level}");
        t += len;
    }
    // quiet for more than 1 s after the end of a pause: back to 50 ms
    t += ms(1100);
    assert!(pause.window_disturbed(t, n));
    assert!(!pause.paused(t + ms(51)));
}

#[test]
fn the_default_pauses_on_the_third_disturbed_window_within_a_second() {
    let n = SpinTuning::DEFAULT.windows_to_pause;
    assert_eq!(n, 3);
    let mut pause = SpinPause::new();
    let t0 = Instant::now();
    let ms = Duration::from_millis;
    // hiccups 0.6 s apart: each within 1 s of the last, the third pauses
    assert!(!pause.window_disturbed(t0, n));
    assert!(!pause.window_disturbed(t0 + ms(600), n));
    assert!(pause.window_disturbed(t0 + ms(1200), n));
    assert!(pause.paused(t0 + ms(1249)) && !pause.paused(t0 + ms(1251)));
    // hiccups 1.1 s apart never pause
    let mut pause = SpinPause::new();
    for i in 0..10u64 {
        assert!(!pause.window_disturbed(t0 + ms(1100 * i), n));
    }
    // a loaded core (every 5 ms window disturbed): paused at the third
    let mut pause = SpinPause::new();
    assert!(!pause.window_disturbed(t0, n));
    assert!(!pause.window_disturbed(t0 + ms(5), n));
    assert!(pause.window_disturbed(t0 + ms(10), n));
}

#[test]
fn a_late_sender_and_its_catch_up_keep_the_grid_and_the_prediction() {
    // 200 Hz grid; sample 6 comes 3.5 ms late (the sender woke late), 7 on
    // the grid again (it catches up)
    let mut p = fed(&[0.0, 0.005, 0.010, 0.015, 0.020, 0.025]);
    p.on_arrival(0.0335);
    assert_eq!((p.outliers, p.off_grid), (1, 1)); // 8.5 ms delta: outlier
    assert!(close(p.phase_s, 0.025)); // held
                                      // still predicted: the window of the on-grid 35 ms arrival
    let (s, _) = p.window(0.0336, &CFG).unwrap();
    assert!(close(s, 0.0349), "{s}");
    p.on_arrival(0.035); // 2 ms delta: outlier again, on the grid
    assert_eq!((p.outliers, p.off_grid), (2, 0));
    assert!(close(p.phase_s, 0.035));
    let (s, _) = p.window(0.0351, &CFG).unwrap();
    assert!(close(s, 0.0399), "{s}");
    p.on_arrival(0.040);
    assert_eq!(p.outliers, 0);
    assert!(close(p.period_s, 0.005)); // never learnt the outliers
                                       // LAST_ARRIVAL: no prediction after the late one, re-anchored on it
    let mut q = ArrivalPredictor::with_tuning(&SpinTuning::LAST_ARRIVAL);
    for t in [0.0, 0.005, 0.010, 0.015, 0.020, 0.025, 0.0335] {
        q.on_arrival(t);
    }
    assert_eq!(q.window(0.0336, &CFG), None);
    assert!(close(q.phase_s, 0.0335));
    // a third outlier in a row (the rate changed) stops the prediction
    let mut r = fed(&[0.0, 0.005, 0.010, 0.015, 0.020, 0.025]);
    for t in [0.035, 0.045, 0.055] {
        r.on_arrival(t);
    }
    assert_eq!(r.outliers, 3);
    assert_eq!(r.window(0.0551, &CFG), None);
}

#[test]
fn the_default_is_the_mean_lock_pause_rules_with_early_edge_margin_and_guest_only() {
    let d = SpinTuning::DEFAULT;
    let mean = SpinTuning::MEAN_LOCK;
    assert_eq!(
        (d.slow_per_window, d.windows_to_pause, d.hold_grid),
        (mean.slow_per_window, mean.windows_to_pause, mean.hold_grid)
    );
    assert_eq!(mean.slow_yield, Duration::from_micros(50));
    assert_eq!(d.slow_yield, mean.slow_yield);
    assert!(d.envelope && d.wake_margin && d.guest_only);
    assert!(d.yield_every.is_zero());
    assert!(!mean.envelope && !mean.wake_margin && !mean.guest_only);
    assert!(mean.yield_every.is_zero());
    // ArrivalPredictor::new() is the mean lock
    assert!(!ArrivalPredictor::new().envelope);
    assert!(ArrivalPredictor::with_tuning(&d).envelope);
}

fn fed_env(times: &[f64]) -> ArrivalPredictor {
    let mut p = ArrivalPredictor::with_tuning(&SpinTuning::DEFAULT);
    for &t in times {
        p.on_arrival(t);
    }
    p
}

#[test]
fn the_envelope_moves_by_half_an_early_residual_and_a_sixteenth_of_a_clipped_late_one() {
    let grid = [0.0, 0.005, 0.010, 0.015, 0.020, 0.025];
    // on the grid: phase exact, period exact
    let p = fed_env(&grid);
    assert!(close(p.phase_s, 0.025) && close(p.period_s, 0.005));
    // 80 µs early: the phase moves to 40 µs early
    let mut q = p;
    q.on_arrival(0.030 - 80e-6);
    assert!(close(q.phase_s, 0.030 - 40e-6), "{}", q.phase_s);
    // 40 µs late: by a sixteenth, 2.5 µs
    let mut q = p;
    q.on_arrival(0.030 + 40e-6);
    assert!(close(q.phase_s, 0.030 + 2.5e-6), "{}", q.phase_s);
    // 300 µs late (within PHASE_RESET): clipped at 50 µs, by 3.125 µs
    let mut q = p;
    q.on_arrival(0.030 + 300e-6);
    assert!(close(q.phase_s, 0.030 + 3.125e-6), "{}", q.phase_s);
    // the mean lock moves by PHASE_GAIN of 300 µs
    let mut m = fed(&grid);
    m.on_arrival(0.030 + 300e-6);
    assert!(close(m.phase_s, 0.030 + PHASE_GAIN * 300e-6));
}

#[test]
fn a_burst_of_late_arrivals_does_not_drag_the_envelope_window_past_the_grid() {
    // 200 Hz; after 30 on-grid arrivals (the edge's own period has taken
    // over) the sender is 600 µs late ten times in a row, then on time
    // again.
    let wide = SpinConfig {
        budget: Duration::from_micros(500),
        lead: Duration::from_micros(250),
    };
    let short_lead = SpinConfig {
        budget: Duration::from_micros(500),
        lead: Duration::from_micros(100),
    };
    let mut t: Vec<f64> = (0..30).map(|i| i as f64 * 0.005).collect();
    t.extend((30..40).map(|i| i as f64 * 0.005 + 600e-6));
    let env = fed_env(&t);
    let mean = fed(&t);
    let next_grid = 40.0 * 0.005;
    let now = 39.0 * 0.005 + 700e-6;
    // envelope: each late arrival moved the phase by 3.125 µs; the
    // first one's 5.6 ms delta moved the period by ALPHA · 50 µs (clip)
    // = 6.25 µs, and the 5 ms deltas after it moved it back by 1/8 of
    // its excess each: the phase gained 6.25·(7/8)^j (j = 0..8) more,
    // and the prediction adds the excess 6.25·(7/8)^9:
    // 31.25 + 50·(1 - (7/8)^10) = 68.1 µs late
    let late_s = env.next_predicted_s() - next_grid;
    let want = 31.25e-6 + 50e-6 * (1.0 - 0.875f64.powi(10));
    assert!((late_s - want).abs() < 0.01e-6, "{late_s} {want}");
    // the on-time sample is inside its window even with a 100 µs lead
    for cfg in [wide, short_lead] {
        let (s, e) = env.window(now, &cfg).unwrap();
        assert!(s < next_grid && next_grid < e, "{s} {e}");
    }
    // the mean lock followed the late sender (1 - 0.75^10 of 600 µs,
    // plus what the 5.6 ms delta added to the period estimate) and the
    // on-time sample comes before its window opens (`early`)
    let (s, _) = mean.window(now, &wide).unwrap();
    assert!(s > next_grid, "{s}");
}

#[test]
fn the_envelope_follows_a_shifted_grid_and_learns_its_period() {
    let base: Vec<f64> = (0..30).map(|i| i as f64 * 0.005).collect();
    // the grid moves 300 µs earlier: followed within 11 µs after 10
    // arrivals (the early step halves the error; the -300 µs delta
    // moved the period by -6.25 µs, clipped, which the next deltas undo)
    let mut p = fed_env(&base);
    for i in 30..40 {
        p.on_arrival(i as f64 * 0.005 - 300e-6);
    }
    let err = p.next_predicted_s() - (40.0 * 0.005 - 300e-6);
    assert!(err < 0.0 && err > -11e-6, "{err}");
    // 300 µs later: the phase climbs 3.125 µs per arrival (its period
    // clipped at 50 µs: +6.25 µs once, then back): after 60 arrivals
    // within 65 µs, after 120 within 2 µs
    let mut p = fed_env(&base);
    for i in 30..90 {
        p.on_arrival(i as f64 * 0.005 + 300e-6);
    }
    let err = p.next_predicted_s() - (90.0 * 0.005 + 300e-6);
    assert!(err < 0.0 && err > -65e-6, "{err}");
    for i in 90..150 {
        p.on_arrival(i as f64 * 0.005 + 300e-6);
    }
    let err = p.next_predicted_s() - (150.0 * 0.005 + 300e-6);
    assert!(err.abs() < 2e-6, "{err}");
    // a sender 10 µs per period slower than learnt (within the period
    // clip): the grid's period converges on 5.010 ms and the prediction
    // on the arrivals
    let mut p = fed_env(&base);
    let t_end = base[29];
    for j in 1..=400 {
        p.on_arrival(t_end + j as f64 * 0.005010);
    }
    assert!(
        (p.grid_period() - 0.005010).abs() < 1e-9,
        "{}",
        p.grid_period()
    );
    let err = p.next_predicted_s() - (t_end + 401.0 * 0.005010);
    assert!(err.abs() < 1e-6, "{err}");
}

#[test]
fn the_envelope_settles_near_the_early_edge_of_a_jittery_grid() {
    // arrivals uniformly 0..60 µs late (a deterministic LCG): the mean
    // lock sits near the mean lateness (30 µs), the envelope near the
    // early edge (below 15 µs on average), and its period within the EWMA's noise (5 µs)
    let mut seed = 12345u64;
    let mut late = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64 * 60e-6
    };
    let mut env = ArrivalPredictor::with_tuning(&SpinTuning::DEFAULT);
    let mut mean = ArrivalPredictor::with_tuning(&SpinTuning::MEAN_LOCK);
    let (mut e_env, mut e_mean) = (0.0, 0.0);
    for i in 0..400 {
        let t = i as f64 * 0.005 + late();
        env.on_arrival(t);
        mean.on_arrival(t);
        if i >= 300 {
            e_env += (env.phase_s - i as f64 * 0.005) / 100.0;
            e_mean += (mean.phase_s - i as f64 * 0.005) / 100.0;
        }
    }
    assert!(e_env > 0.0 && e_env < 15e-6, "{e_env}");
    assert!(e_mean > 22e-6 && e_mean < 38e-6, "{e_mean}");
    assert!(
        (env.grid_period() - 0.005).abs() < 5e-6,
        "{}",
        env.grid_period()
    );
}

#[test]
fn wake_lateness_gives_its_high_quantile_capped_and_forgets_a_burst() {
    let mut w = WakeLateness::new();
    assert_eq!(w.margin_s(1.0), 0.0);
    for _ in 0..WAKE_MIN_SAMPLES - 1 {
        w.record(35e-6);
    }
    assert_eq!(w.margin_s(1.0), 0.0); // too few yet
    for _ in 0..200 {
        w.record(35e-6);
    }
    // every wake in the 30..40 µs bin: the upper edge
    assert!(close(w.quantile_s(WAKE_QUANTILE), 40e-6));
    assert!(close(w.margin_s(1.0), 40e-6));
    assert!(close(w.margin_s(20e-6), 20e-6));
    // a burst of 10 wakes 200 µs late: ~9.4 % of the weight, above 2 %
    for _ in 0..10 {
        w.record(200e-6);
    }
    assert!(close(w.margin_s(1.0), 210e-6));
    // forgotten once its weight is below 2 % of ~128: 9.65·(127/128)^k
    // < 2.56 for k > 169
    for _ in 0..150 {
        w.record(35e-6);
    }
    assert!(close(w.margin_s(1.0), 210e-6));
    for _ in 0..50 {
        w.record(35e-6);
    }
    assert!(close(w.margin_s(1.0), 40e-6));
    // beyond the last bin (and a non-finite value): the last bin
    let mut w = WakeLateness::new();
    for _ in 0..10 {
        w.record(1.0);
    }
    w.record(f64::INFINITY);
    assert!(close(w.quantile_s(0.5), WAKE_BINS as f64 * WAKE_BIN_S));
    // negative (a clock step): the first bin
    let mut w = WakeLateness::new();
    for _ in 0..10 {
        w.record(-1e-3);
    }
    assert!(close(w.quantile_s(0.98), WAKE_BIN_S));
}

#[test]
fn only_a_switch_to_another_guest_task_is_contention() {
    assert!(guest_contention(5, 6));
    assert!(!guest_contention(5, 5)); // the host stole the vCPU
    assert!(guest_contention(-1, 5)); // unknown: taken as contention
    assert!(guest_contention(5, -1));
}
