//! The forward navigation engine: mechanization ([`MechCore`]) and the
//! error-state filter ([`FilterCore`]) as separable cores, and [`Engine`],
//! which runs both in one process.
//!
//! # Data flow (identical in the engine and in the mech/filter stages)
//!
//! `MechCore::step(raw IMU)` → `NavState` (nav.ins: the nominal at t_k,
//! *before* any correction at k, with bias-compensated ω and f). The filter
//! consumes exactly that message (`FilterCore::step_nav`), so the engine and
//! the two-process pipeline compute the same bits. Corrections returned by the
//! filter for sample k are applied by mech to its state at t_k after
//! publishing nav.ins(k) ([`MechCore::apply`]).
//!
//! # Covariance epochs and what the smoother gets
//!
//! Epochs are at every IMU sample that is `cov_every_n` samples after the
//! previous epoch, at the aux (NHC/odo/ZUPT) update times, which lie on the
//! absolute time grid of `nhc_rate_hz` like the feedback slots (so on a regular
//! IMU grid aux, slot, GNSS and covariance epochs coincide instead of
//! interleaving), and also at:
//! each GNSS time (the IMU interval is split by interpolating the increments,
//! KF-GINS `imuInterpolate`; the nominal at t_g is mechanized over the first
//! part, the mainline nominal is not split), the sample after a split, and
//! the feedback slot trigger/apply samples. Per epoch k one `FilterEpoch` is emitted with
//! `x_minus(k) = Φ(k)·(x_plus(k−1) − dx_fed_back(k−1))`,
//! `P_minus(k) = Φ(k) P_plus(k−1) Φ(k)ᵀ + Q(k)` (feedback does not change P),
//! `x_plus/P_plus` after the updates at k, and the nominal *after* the
//! feedback `dx_fed_back(k)` was applied. A smoothed error x_s(k) (same frame
//! as x_plus(k), i.e. relative to the nominal before feedback) gives the
//! smoothed state `apply_error_state(nominal(k), x_s(k) − dx_fed_back(k))`.
//! Between epochs, the per-sample output (nav.filter) is
//! `apply_error_state(nominal(t), x(t))` with `x(t) = x + A x + A(Ax)/2`
//! over the partial interval ("corrected at once").

use nalgebra::{Matrix3, SMatrix, Vector3};

use crate::msg::{
    self, Correction, FilterEpoch, GnssFix, ImuSample, NavState, OdoSample, N_STATES,
};
use crate::nav::config::{FeedbackMode, FilterConfig, GnssCorrModel, NavMode};
use crate::nav::ekf::{self, Ekf, PropAccum};
use crate::nav::feedback::SlotTracker;
use crate::nav::mech::{compensate, mechanize, split, ImuInc};
use crate::nav::rotation;
use crate::nav::state::{
    apply_error_state, apply_error_state_pva, pva_from_nav_msg, to_nav_msg, ErrMat, ErrState,
    ImuErrors, Nominal, Pva, BA_ID, BG_ID, N, PHI_ID, P_ID, SA_ID, SG_ID, V_ID,
};
use crate::nav::updates::gate::{kind, Gate, GateStats};
use crate::nav::updates::zupt::StandstillDetector;
use crate::nav::updates::{gnss, nhc, odo, zupt, Linearized};

/// Where the filter's outputs go.
pub trait FilterSink {
    /// Corrected navigation state per IMU epoch (nav.filter).
    fn nav(&mut self, _nav: &NavState) {}
    /// One per covariance epoch (filter.epoch).
    fn epoch(&mut self, _ep: &FilterEpoch) {}
    /// Feedback correction (filter.correction), slotted mode only.
    fn correction(&mut self, _c: &Correction) {}
}

/// A sink that drops everything (benchmarks of the filter alone).
pub struct NullSink;
impl FilterSink for NullSink {}

/// A sink that counts the outputs and sums a checksum of them (h of every
/// nav state, P⁺[0] of every epoch), so benchmarks cannot optimise the
/// filter away; nothing is kept.
#[derive(Debug, Default, Clone, Copy)]
pub struct CountSink {
    pub navs: u64,
    pub epochs: u64,
    pub checksum: f64,
}
impl FilterSink for CountSink {
    fn nav(&mut self, n: &NavState) {
        self.navs += 1;
        self.checksum += n.h_m;
    }
    fn epoch(&mut self, e: &FilterEpoch) {
        self.epochs += 1;
        self.checksum += e.p_plus[0];
    }
}

/// Initial nominal state from the config.
pub fn initial_nominal(cfg: &FilterConfig) -> Nominal {
    let i = &cfg.init;
    Nominal {
        pva: Pva {
            t_s: i.t_s,
            blh: Vector3::from(i.blh),
            vel_n: Vector3::from(i.vel_ned_mps),
            q_bn: rotation::euler_to_quat(&Vector3::from(i.att_rpy_rad)),
        },
        imu_err: ImuErrors {
            gyro_bias_radps: Vector3::from(i.gyro_bias_radps),
            acc_bias_mps2: Vector3::from(i.acc_bias_mps2),
            gyro_scale: Vector3::from(i.gyro_scale),
            acc_scale: Vector3::from(i.acc_scale),
        },
    }
}

// ------------------------------------------------------------------ mech

/// Mainline strapdown integration of raw IMU samples with the current IMU
/// error estimates, and the feedback application.
#[derive(Debug, Clone)]
pub struct MechCore {
    nominal: Nominal,
    /// Static alignment still collecting (window length s, rates so far).
    static_align: Option<(f64, crate::nav::align::MeanRates)>,
    prev_inc: ImuInc,
    started: bool,
    start_t_s: f64,
    dist_m: f64,
    /// Samples with t ≤ previous t (dropped, counted).
    pub dropped_nonincreasing: u64,
    /// Samples before the start time (skipped, counted).
    pub skipped_before_start: u64,
    /// Intervals longer than 1.5× the sample's own dt (gaps), counted.
    pub gaps: u64,
}

impl MechCore {
    pub fn new(init: Nominal, start_t_s: f64) -> Self {
        Self {
            nominal: init,
            static_align: None,
            prev_inc: ImuInc::default(),
            started: false,
            start_t_s,
            dist_m: 0.0,
            dropped_nonincreasing: 0,
            skipped_before_start: 0,
            gaps: 0,
        }
    }

    /// Start with a static alignment over `duration_s` (the trolley must
    /// stand still): roll/pitch by levelling, yaw by gyrocompassing, v = 0.
    /// Navigation starts at the last sample of the window.
    pub fn new_static(init: Nominal, start_t_s: f64, duration_s: f64) -> Self {
        let mut m = Self::new(init, start_t_s);
        m.static_align = Some((duration_s, crate::nav::align::MeanRates::default()));
        m
    }

    pub fn nominal(&self) -> &Nominal {
        &self.nominal
    }

    pub fn started(&self) -> bool {
        self.started
    }

    /// Integrate one raw sample; returns nav.ins for it (None when skipped).
    pub fn step(&mut self, raw: &ImuSample) -> Option<NavState> {
        self.step_with(raw, true)
    }

    /// [`MechCore::step`]; `euler = false` leaves `att_rpy_rad` at 0 (the
    /// filter reads `q_nb` only: [`Engine`] uses it, the mech stage does not).
    pub fn step_with(&mut self, raw: &ImuSample, euler: bool) -> Option<NavState> {
        let mut m = NavState::default();
        self.step_into(raw, euler, &mut m).then_some(m)
    }

    /// [`MechCore::step_with`] into a caller-held state (no copy of the
    /// 272-byte message per sample); false (and `out` untouched) when the
    /// sample is skipped.
    pub fn step_into(&mut self, raw: &ImuSample, euler: bool, out: &mut NavState) -> bool {
        let t = raw.header.t_s;
        let mut flags = 0;
        let cur = if !self.started {
            if t < self.start_t_s - 1e-9 || !t.is_finite() {
                self.skipped_before_start += 1;
                return false;
            }
            if let Some((dur, mut acc)) = self.static_align.take() {
                let raw_inc = ImuInc {
                    t_s: t,
                    dt_s: raw.dt_s,
                    dtheta: Vector3::from(raw.dtheta_rad),
                    dvel: Vector3::from(raw.dvel_mps),
                };
                let c = compensate(&raw_inc, &self.nominal.imu_err);
                acc.add(&c.dtheta, &c.dvel, raw.dt_s);
                if acc.t_s + 1e-9 < dur {
                    self.static_align = Some((dur, acc));
                    self.skipped_before_start += 1;
                    return false;
                }
                let (w, f) = acc.mean().unwrap_or((Vector3::zeros(), Vector3::zeros()));
                let att = crate::nav::align::static_alignment(&f, &w);
                self.nominal.pva.q_bn = rotation::euler_to_quat(&att);
                self.nominal.pva.vel_n = Vector3::zeros();
                tracing::info!(
                    roll_deg = att[0].to_degrees(),
                    pitch_deg = att[1].to_degrees(),
                    yaw_deg = att[2].to_degrees(),
                    samples = acc.n,
                    "static alignment"
                );
            }
            self.started = true;
            self.nominal.pva.t_s = t;
            let inc = ImuInc {
                t_s: t,
                dt_s: raw.dt_s,
                dtheta: Vector3::from(raw.dtheta_rad),
                dvel: Vector3::from(raw.dvel_mps),
            };
            let c = compensate(&inc, &self.nominal.imu_err);
            self.prev_inc = c;
            c
        } else {
            let dt = t - self.nominal.pva.t_s;
            if !(dt > 0.0) || !dt.is_finite() {
                self.dropped_nonincreasing += 1;
                return false;
            }
            if raw.dt_s > 0.0 && dt > 1.5 * raw.dt_s {
                self.gaps += 1;
                flags |= msg::flags::AFTER_GAP;
            }
            let inc = ImuInc {
                t_s: t,
                dt_s: dt,
                dtheta: Vector3::from(raw.dtheta_rad),
                dvel: Vector3::from(raw.dvel_mps),
            };
            let c = compensate(&inc, &self.nominal.imu_err);
            let prev = self.nominal.pva;
            self.nominal.pva = mechanize(&prev, &self.prev_inc, &c);
            self.dist_m += 0.5 * (prev.vel_n.norm() + self.nominal.pva.vel_n.norm()) * dt;
            self.prev_inc = c;
            c
        };
        *out = if euler {
            to_nav_msg(&self.nominal.pva, raw.header.sync)
        } else {
            crate::nav::state::to_nav_msg_without_euler(&self.nominal.pva, raw.header.sync)
        };
        let m = out;
        m.header.flags = flags;
        if cur.dt_s > 0.0 {
            for i in 0..3 {
                m.omega_ib_b_radps[i] = cur.dtheta[i] / cur.dt_s;
                m.f_b_mps2[i] = cur.dvel[i] / cur.dt_s;
            }
        }
        m.dist_m = self.dist_m;
        m.status = msg::nav_status::ALIGNED;
        true
    }

    /// Feedback into the state at the last sample.
    pub fn apply(&mut self, dx: &ErrState) {
        self.nominal = apply_error_state(&self.nominal, dx);
    }
}

// ------------------------------------------------------------------ ring

/// Fixed-capacity FIFO (no allocation after construction).
#[derive(Debug, Clone)]
pub struct Ring<T: Copy + Default, const C: usize> {
    buf: Box<[T; C]>,
    head: usize,
    len: usize,
}

impl<T: Copy + Default, const C: usize> Default for Ring<T, C> {
    fn default() -> Self {
        Self {
            buf: Box::new([T::default(); C]),
            head: 0,
            len: 0,
        }
    }
}

impl<T: Copy + Default, const C: usize> Ring<T, C> {
    pub fn push(&mut self, v: T) -> bool {
        if self.len == C {
            return false;
        }
        self.buf[(self.head + self.len) % C] = v;
        self.len += 1;
        true
    }
    pub fn front(&self) -> Option<&T> {
        (self.len > 0).then(|| &self.buf[self.head])
    }
    /// The i-th element from the front.
    pub fn get(&self, i: usize) -> Option<&T> {
        (i < self.len).then(|| &self.buf[(self.head + i) % C])
    }
    pub fn pop(&mut self) -> Option<T> {
        if self.len == 0 {
            return None;
        }
        let v = self.buf[self.head];
        self.head = (self.head + 1) % C;
        self.len -= 1;
        Some(v)
    }
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn is_full(&self) -> bool {
        self.len == C
    }
}

/// Capacity of the measurement queues of the filter.
pub const MEAS_QUEUE: usize = 512;

// ------------------------------------------------------------------ filter

/// Counters of the filter (all drops and rejections).
#[derive(Debug, Clone, Copy, Default)]
pub struct FilterStats {
    pub gate: GateStats,
    pub samples: u64,
    pub epochs: u64,
    pub corrections_sent: u64,
    /// Measurement queue overflow (should be 0; back-pressure prevents it).
    pub queue_overflow: u64,
}

/// Per-sample output quantities that only change with x, P or F_slow, i.e.
/// at covariance epochs ([`FilterCore::emit_nav`]).
#[derive(Debug, Clone, Copy, Default)]
struct OutCache {
    valid: bool,
    /// x == 0 (no correction of the nominal).
    x_zero: bool,
    /// [`ekf::slow_nav_product`] of x.
    yn: [f64; ekf::NAV],
    /// √diag(P) of δr, δv, φ (negative diagonals as 0), with the play-leak
    /// consider variance of the published P⁺ added when `nhcplay` is on.
    std: [[f64; 3]; 3],
}

impl OutCache {
    fn of(x: &ErrState, p: &ErrMat, fslow: &ErrMat, play_var: Option<&[f64; 9]>) -> Self {
        let mut std = [[0.0; 3]; 3];
        for (s, blk) in std.iter_mut().zip([P_ID, V_ID, PHI_ID]) {
            for i in 0..3 {
                let k = blk + i;
                let v = match play_var {
                    // the same sum as the published P⁺ diagonal (nhc::add_play_leak)
                    Some(pv) => p[(k, k)] + pv[k],
                    None => p[(k, k)],
                };
                s[i] = v.max(0.0).sqrt();
            }
        }
        Self {
            valid: true,
            x_zero: x.iter().all(|v| *v == 0.0),
            yn: ekf::slow_nav_product(fslow, x),
            std,
        }
    }
}

/// The error-state filter driven by nav.ins messages and measurements.
pub struct FilterCore {
    cfg: FilterConfig,
    gate: Gate,
    c_bv: Matrix3<f64>,
    ant_lever: Vector3<f64>,
    wheel_lever: Vector3<f64>,
    ekf: Ekf,
    /// Filter's copy of the nominal at the last sample (after feedback).
    nominal: Nominal,
    prev_inc: ImuInc,
    /// C_bⁿ of `nominal` (cached).
    c_prev: Matrix3<f64>,
    started: bool,
    sample_idx: u64,
    acc: PropAccum,
    fslow: ErrMat,
    force_next_epoch: bool,
    gnss: Ring<GnssFix, MEAS_QUEUE>,
    odo: Ring<OdoSample, MEAS_QUEUE>,
    odo_dist_m: f64,
    odo_dt_s: f64,
    last_aux_t: f64,
    /// Sample index of the last covariance epoch.
    last_epoch_k: u64,
    zupt_det: StandstillDetector,
    gnss_consec_reject: u32,
    /// Odometer speeds used so far (for `odo_scale_std`).
    n_odo: u64,
    /// Time of the previous usable GNSS fix (for `gnss_corr_time_s`).
    last_gnss_t: f64,
    /// Time of the first usable GNSS fix (baseline for the factor's ramp).
    first_gnss_t: f64,
    slots: Option<SlotTracker>,
    sent: [(u64, ErrState); crate::nav::feedback::CAP],
    n_sent: usize,
    epoch_status: u32,
    ep: Box<FilterEpoch>,
    last_epoch_t: f64,
    pub stats: FilterStats,
    dist_m: f64,
    /// Invalidated wherever x, P or F_slow change.
    out_cache: OutCache,
    /// The play-leak consider term of the published P⁺ (`nhc_play_m`).
    play: Option<nhc::PlayConsider>,
    /// diag(G Gᵀ) of the δr, δv, φ rows at the last epoch (the consider
    /// variance the nav.filter std carries, as the published P⁺ does).
    play_var: [f64; 9],
}

/// What the owner of the mainline nominal must apply at the current sample:
/// `feedback[..n]`, each with [`apply_error_state`], in order (the mech
/// stage applies the same corrections one by one, so the bits agree).
#[derive(Debug, Clone, Copy)]
pub struct StepResult {
    pub feedback: [ErrState; crate::nav::feedback::CAP],
    pub n: usize,
}

impl StepResult {
    fn none() -> Self {
        Self {
            feedback: [ErrState::zeros(); crate::nav::feedback::CAP],
            n: 0,
        }
    }
    fn push(&mut self, dx: &ErrState) {
        if self.n < self.feedback.len() {
            self.feedback[self.n] = *dx;
            self.n += 1;
        }
    }
    pub fn corrections(&self) -> &[ErrState] {
        &self.feedback[..self.n]
    }
}

impl FilterCore {
    pub fn new(cfg: &FilterConfig) -> anyhow::Result<Self> {
        cfg.validate()?;
        let init = initial_nominal(cfg);
        Ok(Self {
            cfg: *cfg,
            gate: Gate::new(cfg.gate_prob),
            c_bv: nhc::c_bv(&Vector3::from(cfg.install_angle_rad)),
            ant_lever: Vector3::from(cfg.ant_lever_m),
            wheel_lever: Vector3::from(cfg.wheel_lever_m),
            ekf: Ekf::new(ekf::initial_covariance(cfg)),
            nominal: init,
            prev_inc: ImuInc::default(),
            c_prev: Matrix3::identity(),
            started: false,
            sample_idx: 0,
            acc: PropAccum::new(init.pva),
            fslow: ErrMat::zeros(),
            force_next_epoch: false,
            gnss: Ring::default(),
            odo: Ring::default(),
            odo_dist_m: 0.0,
            odo_dt_s: 0.0,
            last_aux_t: f64::NEG_INFINITY,
            last_gnss_t: f64::NEG_INFINITY,
            n_odo: 0,
            first_gnss_t: f64::NAN,
            last_epoch_k: 0,
            zupt_det: StandstillDetector::new(
                cfg.zupt_window_s,
                cfg.zupt_acc_std_max_mps2,
                cfg.zupt_gyro_max_radps,
            ),
            gnss_consec_reject: 0,
            slots: None,
            sent: [(0, ErrState::zeros()); crate::nav::feedback::CAP],
            n_sent: 0,
            epoch_status: 0,
            ep: Box::default(),
            last_epoch_t: 0.0,
            stats: FilterStats::default(),
            dist_m: 0.0,
            out_cache: OutCache::default(),
            play: nhc::PlayConsider::from_config(cfg),
            play_var: [0.0; 9],
        })
    }

    pub fn config(&self) -> &FilterConfig {
        &self.cfg
    }
    pub fn ekf(&self) -> &Ekf {
        &self.ekf
    }
    pub fn nominal(&self) -> &Nominal {
        &self.nominal
    }
    pub fn gnss_queue_full(&self) -> bool {
        self.gnss.is_full()
    }
    pub fn odo_queue_full(&self) -> bool {
        self.odo.is_full()
    }

    /// Queue a GNSS fix (processed when the IMU passes its time).
    pub fn add_gnss(&mut self, fix: &GnssFix) {
        if !self.gnss.push(*fix) {
            self.stats.queue_overflow += 1;
            self.stats.gate.skipped[kind::GNSS_POS] += 1;
        }
    }

    pub fn add_odo(&mut self, o: &OdoSample) {
        if !self.odo.push(*o) {
            self.stats.queue_overflow += 1;
            self.stats.gate.skipped[kind::ODO] += 1;
        }
    }

    /// Process nav.ins of sample k. All measurements with t ≤ t_k must have
    /// been added before (the stage guarantees it with the sync counters).
    pub fn step_nav(
        &mut self,
        nav: &NavState,
        sink: &mut dyn FilterSink,
    ) -> anyhow::Result<StepResult> {
        let mut r = StepResult::none();
        self.step_nav_into(nav, sink, &mut r)?;
        Ok(r)
    }

    /// [`Self::step_nav`] into a caller-held result (`result.n` is reset;
    /// the ~0.7 kB of corrections are neither zeroed nor copied per sample).
    pub fn step_nav_into(
        &mut self,
        nav: &NavState,
        sink: &mut dyn FilterSink,
        result: &mut StepResult,
    ) -> anyhow::Result<()> {
        result.n = 0;
        let pva_k = pva_from_nav_msg(nav);
        let t_k = pva_k.t_s;
        let dt_rates = |dt: f64| ImuInc {
            t_s: t_k,
            dt_s: dt,
            dtheta: Vector3::from(nav.omega_ib_b_radps) * dt,
            dvel: Vector3::from(nav.f_b_mps2) * dt,
        };
        self.dist_m = nav.dist_m;
        if !self.started {
            self.started = true;
            self.nominal.pva = pva_k;
            self.c_prev = pva_k.c_bn();
            self.prev_inc = dt_rates(0.0);
            self.acc = PropAccum::new(pva_k);
            ekf::f_slow_into(&pva_k, &mut self.fslow);
            self.out_cache.valid = false;
            self.last_epoch_t = t_k;
            self.last_aux_t = t_k;
            self.last_epoch_k = 0;
            if let FeedbackMode::Slotted { period_s, delay_s } = self.cfg.feedback {
                let mut st = SlotTracker::new(period_s, delay_s, t_k);
                st.trigger(0, t_k)?;
                self.slots = Some(st);
            }
            self.sample_idx = 0;
            // drop measurements before the start
            while self
                .gnss
                .front()
                .is_some_and(|g| g.header.t_s <= t_k + 1e-9)
            {
                self.gnss.pop();
                self.stats.gate.skipped[kind::GNSS_POS] += 1;
            }
            while self.odo.front().is_some_and(|o| o.header.t_s <= t_k + 1e-9) {
                self.odo.pop();
            }
            // epoch 0: the prior (x⁻ = x⁺, P⁻ = P⁺, Φ = I)
            {
                let e = &mut *self.ep;
                e.x_minus.copy_from_slice(self.ekf.x.as_slice());
                e.p_minus.copy_from_slice(self.ekf.p.as_slice());
                e.phi.copy_from_slice(ErrMat::identity().as_slice());
            }
            self.store_updated();
            let nom0 = self.nominal;
            self.fill_epoch(t_k, 0.0, &nom0, &ErrState::zeros());
            sink.epoch(&self.ep);
            self.stats.epochs += 1;
            self.emit_nav(nav, sink);
            self.stats.samples += 1;
            return Ok(());
        }
        self.sample_idx += 1;
        self.stats.samples += 1;
        let k = self.sample_idx;
        let t_prev = self.nominal.pva.t_s;
        let dt = t_k - t_prev;
        if !(dt > 0.0) {
            anyhow::bail!("filter: nav.ins time {t_k} not after the previous {t_prev}");
        }
        let cur = dt_rates(dt);
        let nom_k = Nominal {
            pva: pva_k,
            imu_err: self.nominal.imu_err,
        };

        // ---- GNSS inside (t_prev, t_k): split the interval
        let mut part_prev_pva = self.nominal.pva;
        let mut part_prev_c = self.c_prev;
        let c_k = pva_k.c_bn();
        let mut part_prev_inc = self.prev_inc;
        let mut rem = cur;
        let mut split_done = false;
        let mut gnss_at_k: Option<GnssFix> = None;
        while let Some(g) = self.gnss.front().copied() {
            let tg = g.header.t_s;
            if tg > t_k + 1e-9 {
                break;
            }
            self.gnss.pop();
            if tg <= part_prev_pva.t_s + 1e-9 {
                // late: its time is already behind the filter
                self.stats.gate.skipped[kind::GNSS_POS] += 1;
                continue;
            }
            if tg >= t_k - 1e-9 {
                gnss_at_k = Some(g);
                break;
            }
            let (a, b) = split(part_prev_pva.t_s, &rem, tg);
            let pva_g = mechanize(&part_prev_pva, &part_prev_inc, &a);
            let c_g = pva_g.c_bn();
            ekf::accumulate(&mut self.acc, &self.cfg, &part_prev_c, &c_g, &a);
            let nom_g = Nominal {
                pva: pva_g,
                imu_err: self.nominal.imu_err,
            };
            let w = a.dtheta / a.dt_s;
            self.epoch_status = 0;
            self.predict();
            self.update_gnss(&nom_g, &w, &g);
            self.store_updated();
            self.fill_epoch(tg, self.acc_dt_prev(), &nom_g, &ErrState::zeros());
            sink.epoch(&self.ep);
            self.stats.epochs += 1;
            self.start_interval(&pva_g);
            part_prev_pva = pva_g;
            part_prev_c = c_g;
            part_prev_inc = a;
            rem = b;
            split_done = true;
        }
        ekf::accumulate(&mut self.acc, &self.cfg, &part_prev_c, &c_k, &rem);

        // ---- odometer samples up to t_k
        while let Some(o) = self.odo.front().copied() {
            if o.header.t_s > t_k + 1e-9 {
                break;
            }
            self.odo.pop();
            if o.dt_s > 0.0 && o.ddist_m.is_finite() {
                self.odo_dist_m += o.ddist_m;
                self.odo_dt_s += o.dt_s;
            } else {
                self.stats.gate.skipped[kind::ODO] += 1;
            }
        }
        let still = self.zupt_det.add(
            dt,
            &Vector3::from(nav.f_b_mps2),
            &Vector3::from(nav.omega_ib_b_radps),
        );

        // ---- is t_k an epoch?
        // aux updates on the absolute grid of nhc_rate_hz (like the slots)
        let aux_cell = |t: f64| ((t + crate::nav::feedback::TOL_S) * self.cfg.nhc_rate_hz).floor();
        let aux_due = aux_cell(t_k) > aux_cell(self.last_aux_t);
        let slot_due = self
            .slots
            .as_ref()
            .is_some_and(|s| s.peek_due(k, t_k).is_some());
        let slot_trig = self
            .slots
            .as_ref()
            .is_some_and(|s| t_k >= s.next_slot_time() - crate::nav::feedback::TOL_S);
        let epoch = split_done
            || gnss_at_k.is_some()
            || aux_due
            || slot_due
            || slot_trig
            || self.force_next_epoch
            || k - self.last_epoch_k >= u64::from(self.cfg.cov_every_n);
        self.force_next_epoch = false;

        self.nominal = nom_k;
        self.c_prev = c_k;
        self.prev_inc = cur;
        if !epoch {
            self.emit_nav(nav, sink);
            return Ok(());
        }

        self.epoch_status = 0;
        self.predict();
        if let Some(g) = gnss_at_k {
            let w = cur.dtheta / cur.dt_s;
            self.update_gnss(&nom_k, &w, &g);
        }
        if aux_due {
            self.last_aux_t = t_k;
            let w = cur.dtheta / cur.dt_s;
            self.update_aux(&nom_k, &w, still);
        }
        // x⁺, P⁺ into the epoch message before the feedback changes x
        self.store_updated();

        // ---- feedback
        let mut fed = ErrState::zeros();
        match self.cfg.feedback {
            FeedbackMode::Immediate => {
                if self.ekf.x.iter().any(|v| *v != 0.0) {
                    fed = self.ekf.x;
                    self.ekf.x = ErrState::zeros();
                    self.out_cache.valid = false;
                    self.nominal = apply_error_state(&self.nominal, &fed);
                    result.push(&fed);
                }
            }
            FeedbackMode::Slotted { delay_s, .. } => {
                let mut st = self.slots.take().expect("slotted mode has a tracker");
                while let Some(s) = st.peek_due(k, t_k) {
                    let pos = self.sent[..self.n_sent].iter().position(|(ss, _)| *ss == s);
                    let Some(pos) = pos else {
                        anyhow::bail!("filter: correction for slot {s} due but never sent");
                    };
                    let dx = self.sent[pos].1;
                    self.sent.copy_within(pos + 1..self.n_sent, pos);
                    self.n_sent -= 1;
                    self.ekf.x -= dx;
                    self.out_cache.valid = false;
                    fed += dx;
                    self.nominal = apply_error_state(&self.nominal, &dx);
                    result.push(&dx);
                    st.pop();
                }
                if let Some(s) = st.trigger(k, t_k)? {
                    let dx = self.predicted_correction(delay_s);
                    if self.n_sent == self.sent.len() {
                        anyhow::bail!("filter: too many corrections in flight");
                    }
                    self.sent[self.n_sent] = (s, dx);
                    self.n_sent += 1;
                    let c = Correction {
                        header: msg::Header {
                            t_s: t_k,
                            ..Default::default()
                        },
                        slot: s,
                        t_apply_s: st.apply_time(s),
                        dx: dx.as_slice().try_into().expect("21 states"),
                    };
                    sink.correction(&c);
                    self.stats.corrections_sent += 1;
                }
                self.slots = Some(st);
            }
        }
        if result.n > 0 {
            self.epoch_status |= msg::nav_status::CORRECTED;
            self.c_prev = self.nominal.pva.c_bn();
        }
        let nomc = self.nominal;
        self.fill_epoch(t_k, self.acc_dt_prev(), &nomc, &fed);
        sink.epoch(&self.ep);
        self.stats.epochs += 1;
        self.start_interval(&self.nominal.pva.clone());
        self.emit_nav(nav, sink);
        Ok(())
    }

    fn acc_dt_prev(&self) -> f64 {
        self.acc.dt_s
    }

    fn start_interval(&mut self, pva: &Pva) {
        self.acc = PropAccum::new(*pva);
        ekf::f_slow_into(pva, &mut self.fslow);
        self.out_cache.valid = false;
        self.last_epoch_t = pva.t_s;
        self.last_epoch_k = self.sample_idx;
    }

    /// Predict over the accumulated interval; x⁻, P⁻ and Φ go straight into
    /// the epoch message (no intermediate copies of the 21×21 matrices).
    fn predict(&mut self) {
        let (phi, qd) = ekf::transition_with_fslow(&self.acc, &self.cfg, &self.fslow);
        self.ekf.predict(&phi, &qd);
        self.out_cache.valid = false;
        let e = &mut *self.ep;
        e.x_minus.copy_from_slice(self.ekf.x.as_slice());
        e.p_minus.copy_from_slice(self.ekf.p.as_slice());
        e.phi.copy_from_slice(phi.as_slice());
    }

    /// x⁺ and P⁺ (after the updates, before feedback) into the epoch message.
    fn store_updated(&mut self) {
        let e = &mut *self.ep;
        e.x_plus.copy_from_slice(self.ekf.x.as_slice());
        e.p_plus.copy_from_slice(self.ekf.p.as_slice());
    }

    /// Φ_pred(D)·x with F̄ = A/T of the interval just closed (slotted feedback).
    fn predicted_correction(&self, delay_s: f64) -> ErrState {
        if self.acc.dt_s <= 0.0 || delay_s <= 0.0 {
            return self.ekf.x;
        }
        let a = ekf::f_dt_with_fslow(&self.acc, &self.cfg, &self.fslow) * (delay_s / self.acc.dt_s);
        let ax = a * self.ekf.x;
        self.ekf.x + ax + a * ax * 0.5
    }

    fn apply_update<const M: usize>(
        &mut self,
        lin: &Linearized<M>,
        kind_id: usize,
        force: bool,
    ) -> bool {
        let gate = self.gate.threshold(M);
        self.out_cache.valid = false;
        let mut o = self.ekf.update(&lin.z, &lin.h, &lin.r, gate, force);
        if !o.accepted && kind_id == kind::NHC && self.cfg.nhc_deweight {
            // The NHC is a model, not a sensor: where the wheel play makes the
            // violation exceed the gate, apply it with R inflated so that its
            // NIS sits on the gate instead of dropping it. Rejecting selects
            // the measurements by the state error and starves the filter of
            // exactly the ones it needs (docs/nav.md, "NHC noise").
            let (nu, s_full) = self.ekf.innovation(&lin.z, &lin.h, &lin.r);
            let hph = s_full - lin.r;
            if let Some(sc) = crate::nav::updates::gate::deweight_scale(&nu, &hph, &lin.r, gate) {
                o = self
                    .ekf
                    .update(&lin.z, &lin.h, &(lin.r * sc), f64::INFINITY, true);
                if o.accepted {
                    self.stats.gate.deweighted[kind_id] += 1;
                }
            }
        }
        if o.accepted {
            self.stats.gate.accepted[kind_id] += 1;
        } else {
            self.stats.gate.rejected[kind_id] += 1;
        }
        o.accepted
    }

    fn update_gnss(&mut self, nom: &Nominal, w: &Vector3<f64>, g: &GnssFix) {
        let mut std = Vector3::from(g.pos_std_ned_m);
        for i in 0..3 {
            std[i] = std[i].max(self.cfg.gnss_pos_std_floor_m);
        }
        if g.quality == msg::gnss_quality::NONE || !std.iter().all(|s| s.is_finite() && *s > 0.0) {
            self.stats.gate.skipped[kind::GNSS_POS] += 1;
            return;
        }
        // time-correlated GNSS error in the white model (gnss::corr_variance_factor)
        let dt_fix = g.header.t_s - self.last_gnss_t;
        self.last_gnss_t = g.header.t_s;
        if self.first_gnss_t.is_nan() {
            self.first_gnss_t = g.header.t_s;
        }
        let meas = Vector3::new(g.lat_rad, g.lon_rad, g.h_m);
        let mut lin = gnss::position(&nom.pva, &self.ant_lever, &meas, &std);
        let k = gnss::corr_variance_factor_ramped(
            dt_fix,
            self.cfg.gnss_corr_time_s,
            g.header.t_s - self.first_gnss_t,
        );
        let along_n = nom.pva.c_bn() * (self.c_bv.transpose() * Vector3::x());
        match self.cfg.gnss_corr_model {
            GnssCorrModel::CrossTrack if self.cfg.mode == NavMode::Nhc => {
                // across the track only (the NHC carries the velocity there)
                lin.r = gnss::cross_track_corr_r(&std, &along_n, k);
            }
            GnssCorrModel::CrossTrack => {}
            GnssCorrModel::Adaptive if k > 1.0 => {
                // per track-frame axis, for the filter's own window
                let rho = (-dt_fix / self.cfg.gnss_corr_time_s).exp();
                let u = gnss::track_frame(&along_n);
                let prr = self.ekf.p.fixed_view::<3, 3>(P_ID, P_ID).into_owned();
                let r0 = lin.r;
                let mut m = Vector3::repeat(1.0);
                for i in 0..3 {
                    let ui = u.column(i);
                    let p = (ui.transpose() * prr * ui)[(0, 0)];
                    let s2 = (ui.transpose() * r0 * ui)[(0, 0)];
                    m[i] = gnss::adaptive_corr_multiplier(
                        p,
                        s2,
                        rho,
                        self.cfg.gnss_corr_frac,
                        f64::INFINITY,
                    );
                }
                lin.r = gnss::track_frame_corr_r(&std, &along_n, &m);
            }
            GnssCorrModel::Adaptive => {}
        }
        let force = self.cfg.gate_gnss_reset_after > 0
            && self.gnss_consec_reject >= self.cfg.gate_gnss_reset_after;
        if self.apply_update(&lin, kind::GNSS_POS, force) {
            self.gnss_consec_reject = 0;
            self.epoch_status |= msg::nav_status::GNSS_UPDATED;
        } else {
            self.gnss_consec_reject += 1;
        }
        if self.cfg.gnss_vel && g.has_vel != 0 {
            let vs = Vector3::from(g.vel_std_ned_mps);
            if vs.iter().all(|s| s.is_finite() && *s > 0.0) {
                let lin = gnss::velocity(
                    &nom.pva,
                    &self.ant_lever,
                    w,
                    &Vector3::from(g.vel_ned_mps),
                    &vs,
                );
                if self.apply_update(&lin, kind::GNSS_VEL, false) {
                    self.epoch_status |= msg::nav_status::GNSS_UPDATED;
                }
            } else {
                self.stats.gate.skipped[kind::GNSS_VEL] += 1;
            }
        }
    }

    fn update_aux(&mut self, nom: &Nominal, w: &Vector3<f64>, still: bool) {
        // the nominal at this epoch carries the error x⁻; the linearisation is at the nominal
        let speed = nom.pva.vel_n.norm();
        if self.cfg.zupt_enabled && still && speed < self.cfg.zupt_speed_max_mps {
            let lin = zupt::zupt(&nom.pva, self.cfg.zupt_std_mps);
            if self.apply_update(&lin, kind::ZUPT, false) {
                self.epoch_status |= msg::nav_status::ZUPT_UPDATED;
            }
            self.odo_dist_m = 0.0;
            self.odo_dt_s = 0.0;
            return;
        }
        if self.cfg.mode == NavMode::Nhc {
            let lin = nhc::nhc(
                &nom.pva,
                w,
                &self.c_bv,
                &self.wheel_lever,
                &self.cfg.nhc_std_mps,
            );
            if self.apply_update(&lin, kind::NHC, false) {
                self.epoch_status |= msg::nav_status::NHC_UPDATED;
            }
        }
        if self.cfg.odo_enabled && self.odo_dt_s > 0.0 {
            let v = self.odo_dist_m / self.odo_dt_s;
            let lin = odo::forward_speed(
                &nom.pva,
                w,
                &self.c_bv,
                &self.wheel_lever,
                v,
                self.cfg.odo_std_mps,
            );
            let mut lin = lin;
            self.n_odo += 1;
            if self.cfg.odo_scale_std > 0.0 {
                // the unmodelled scale error (odo::scale_error_multiplier)
                let b = self.cfg.odo_scale_std * v.abs();
                let s2 = lin.r[(0, 0)] + b * b;
                let hph = (lin.h * self.ekf.p * lin.h.transpose())[(0, 0)];
                let m = odo::scale_error_multiplier(hph, s2, b * b / s2, self.n_odo as f64);
                lin.r[(0, 0)] = s2 * m;
            }
            if self.apply_update(&lin, kind::ODO, false) {
                self.epoch_status |= msg::nav_status::ODO_UPDATED;
            }
        }
        self.odo_dist_m = 0.0;
        self.odo_dt_s = 0.0;
    }

    /// The rest of the epoch message ([`Self::predict`] wrote x⁻, P⁻, Φ and
    /// [`Self::store_updated`] x⁺, P⁺).
    fn fill_epoch(&mut self, t: f64, dt: f64, nom: &Nominal, fed: &ErrState) {
        let e = &mut *self.ep;
        e.header = msg::Header {
            t_s: t,
            ..Default::default()
        };
        e.dt_s = dt;
        e.lat_rad = nom.pva.blh[0];
        e.lon_rad = nom.pva.blh[1];
        e.h_m = nom.pva.blh[2];
        e.vel_ned_mps = [nom.pva.vel_n[0], nom.pva.vel_n[1], nom.pva.vel_n[2]];
        let q = nom.pva.q_bn.into_inner();
        e.q_nb = [q.w, q.i, q.j, q.k];
        e.gyro_bias_radps = nom.imu_err.gyro_bias_radps.into();
        e.acc_bias_mps2 = nom.imu_err.acc_bias_mps2.into();
        e.gyro_scale = nom.imu_err.gyro_scale.into();
        e.acc_scale = nom.imu_err.acc_scale.into();
        e.dx_fed_back.copy_from_slice(fed.as_slice());
        e.dist_m = self.dist_m;
        e.status = self.epoch_status | msg::nav_status::ALIGNED;
        if let Some(pc) = &self.play {
            // P⁺ + the wheel play's leak (nhc::PlayConsider; from P⁻ and this nominal)
            let g = pc.factor(e);
            nhc::add_play_leak(&mut e.p_plus, &g, 1.0);
            e.status |= msg::nav_status::PLAY_CONSIDER;
            for (k, v) in self.play_var.iter_mut().enumerate() {
                // the diagonal term of add_play_leak: g₀ₖ·g₀ₖ + g₁ₖ·g₁ₖ
                *v = g[(k, 0)] * g[(k, 0)] + g[(k, 1)] * g[(k, 1)];
            }
            self.out_cache.valid = false;
        }
    }

    /// nav.filter for the current sample: nominal corrected by x(t).
    ///
    /// What depends only on x, P and F_slow (fixed between covariance
    /// epochs) is computed once per epoch ([`OutCache`]): whether x is zero,
    /// F_slow,nn x_n of the first A·x, and the std of P's diagonal (the same
    /// operations as per sample, the same bits). Only the PVA part of x(t)
    /// enters the corrected state, so the sensor rows of A(A x) are skipped.
    fn emit_nav(&mut self, nav_in: &NavState, sink: &mut dyn FilterSink) {
        if !self.out_cache.valid {
            let pv = self.play.as_ref().map(|_| &self.play_var);
            self.out_cache = OutCache::of(&self.ekf.x, &self.ekf.p, &self.fslow, pv);
        }
        let oc = &self.out_cache;
        let x = &self.ekf.x;
        let pva = if oc.x_zero {
            self.nominal.pva
        } else if self.acc.dt_s > 0.0 {
            let nav = ekf::propagate_nav_rows(&self.acc, &self.cfg, &self.fslow, &oc.yn, x);
            let mut dx = ErrState::zeros();
            dx.as_mut_slice()[..ekf::NAV].copy_from_slice(&nav);
            apply_error_state_pva(&self.nominal.pva, &dx)
        } else {
            apply_error_state_pva(&self.nominal.pva, x)
        };
        let mut m = to_nav_msg(&pva, nav_in.header.sync);
        m.header.flags = nav_in.header.flags;
        m.pos_std_ned_m = oc.std[0];
        m.vel_std_ned_mps = oc.std[1];
        m.att_std_rad = oc.std[2];
        // bias-compensated rates with the corrected sensor errors (first order)
        for i in 0..3 {
            m.omega_ib_b_radps[i] = nav_in.omega_ib_b_radps[i]
                - x[BG_ID + i]
                - x[SG_ID + i] * nav_in.omega_ib_b_radps[i];
            m.f_b_mps2[i] = nav_in.f_b_mps2[i] - x[BA_ID + i] - x[SA_ID + i] * nav_in.f_b_mps2[i];
        }
        m.dist_m = nav_in.dist_m;
        m.status = nav_in.status | self.epoch_status;
        self.epoch_status = 0;
        sink.nav(&m);
    }

    /// Latest error state and covariance (tests, NEES).
    pub fn state(&self) -> (&ErrState, &ErrMat) {
        (&self.ekf.x, &self.ekf.p)
    }
}

/// Covariance slice helper for consumers: P as an SMatrix from a message slice.
pub fn mat_from_slice(s: &[f64; msg::N_STATES_SQ]) -> SMatrix<f64, N_STATES, N_STATES> {
    SMatrix::<f64, N_STATES, N_STATES>::from_column_slice(s)
}

// ------------------------------------------------------------------ engine

/// Forward filter over a stream in one process: add measurements in time
/// order with the IMU (every measurement with t ≤ t_imu before `add_imu`).
/// Alignment per `cfg.align`: from the config, static (in mech), or from the
/// GNSS track (the engine waits for two consecutive fixes at least
/// max(min_speed·Δt, 0.5 m) apart, assumes the
/// trolley moves forward, levels with the IMU's mean specific force over the
/// last second, and starts at the second fix).
pub struct Engine {
    pub mech: MechCore,
    pub filter: FilterCore,
    track: Option<crate::nav::align::TrackAligner>,
    /// The filter's result of the current sample (reused, not returned).
    step: StepResult,
    /// nav.ins of the current sample (reused).
    nav: NavState,
}

impl Engine {
    pub fn new(cfg: &FilterConfig) -> anyhow::Result<Self> {
        let init = initial_nominal(cfg);
        let (mech, track) = match cfg.align {
            crate::nav::config::AlignMode::Config => (MechCore::new(init, cfg.init.t_s), None),
            crate::nav::config::AlignMode::Static { duration_s } => {
                if !(duration_s > 0.0) {
                    anyhow::bail!("filter config: align.duration_s must be > 0, got {duration_s}");
                }
                (MechCore::new_static(init, cfg.init.t_s, duration_s), None)
            }
            crate::nav::config::AlignMode::GnssTrack { min_speed_mps } => (
                MechCore::new(init, f64::INFINITY),
                Some(crate::nav::align::TrackAligner::new(
                    min_speed_mps,
                    init,
                    Vector3::from(cfg.ant_lever_m),
                )),
            ),
        };
        Ok(Self {
            mech,
            filter: FilterCore::new(cfg)?,
            track,
            step: StepResult::none(),
            nav: NavState::default(),
        })
    }

    pub fn add_gnss(&mut self, fix: &GnssFix) {
        if let Some(tr) = self.track.as_mut() {
            if let Some(al) = tr.add_gnss(fix) {
                log_track_alignment(&al);
                self.mech = MechCore::new(al.nominal, al.t_start_s);
                self.track = None;
            }
            return;
        }
        self.filter.add_gnss(fix);
    }

    pub fn add_odo(&mut self, o: &OdoSample) {
        if self.track.is_none() {
            self.filter.add_odo(o);
        }
    }

    /// True once the initial state is known and the filter runs.
    pub fn aligned(&self) -> bool {
        self.track.is_none() && self.mech.started()
    }

    /// One raw IMU sample through mech and filter.
    pub fn add_imu(&mut self, imu: &ImuSample, sink: &mut dyn FilterSink) -> anyhow::Result<()> {
        if let Some(tr) = self.track.as_mut() {
            tr.add_imu(imu);
            return Ok(());
        }
        if !self.mech.step_into(imu, false, &mut self.nav) {
            return Ok(());
        }
        self.filter.step_nav_into(&self.nav, sink, &mut self.step)?;
        for dx in self.step.corrections() {
            self.mech.apply(dx);
        }
        Ok(())
    }

    pub fn stats(&self) -> &FilterStats {
        &self.filter.stats
    }

    pub fn summary(&self) -> String {
        format!(
            "samples {} epochs {} corrections {} | {} | imu skipped {} dropped {} gaps {}",
            self.filter.stats.samples,
            self.filter.stats.epochs,
            self.filter.stats.corrections_sent,
            self.filter.stats.gate.summary(),
            self.mech.skipped_before_start,
            self.mech.dropped_nonincreasing,
            self.mech.gaps
        )
    }
}

/// One log line per GNSS-track alignment (engine and mech stage).
pub fn log_track_alignment(al: &crate::nav::align::TrackAlignment) {
    if !al.levelled_at_standstill {
        tracing::warn!("GNSS track alignment without a standstill before: levelling while moving");
    }
    let rpy = rotation::quat_to_euler(&al.nominal.pva.q_bn);
    tracing::info!(
        roll_deg = rpy[0].to_degrees(),
        pitch_deg = rpy[1].to_degrees(),
        yaw_deg = rpy[2].to_degrees(),
        t = al.t_start_s,
        "GNSS track alignment"
    );
}

#[allow(dead_code)]
const _ASSERT_INDICES: () = {
    assert!(SA_ID + 3 == N);
    assert!(N == N_STATES);
};

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::state::{apply_error_state, to_nav_msg};

    /// Records every nav.filter state of a step.
    #[derive(Default)]
    struct Navs(Vec<NavState>);
    impl FilterSink for Navs {
        fn nav(&mut self, n: &NavState) {
            self.0.push(*n);
        }
    }

    /// The per-sample output with the per-epoch cache ([`OutCache`]) against
    /// its plain form (x(t) = x + Ax + A(Ax)/2 of `a_mul` applied to the whole
    /// nominal, √diag P per sample), bit for bit, on a manoeuvring run with
    /// GNSS (split intervals) and NHC epochs and slotted feedback.
    #[test]
    fn cached_per_sample_output_is_the_plain_one() {
        let mut cfg = FilterConfig::default();
        cfg.mode = NavMode::Nhc;
        cfg.init.t_s = 100.0;
        cfg.init.blh = [0.52, 1.99, 30.0];
        cfg.init.vel_ned_mps = [3.0, 0.1, 0.0];
        cfg.zupt_enabled = false;
        let mut mech = MechCore::new(initial_nominal(&cfg), cfg.init.t_s);
        let mut filter = FilterCore::new(&cfg).unwrap();
        let dt = 0.005;
        let mut step = StepResult::none();
        let (mut checked, mut nonzero) = (0, 0);
        for k in 0..2400 {
            let t = 100.0 + k as f64 * dt;
            // a GNSS fix off the IMU grid every second, 2 cm off the nominal
            if k % 200 == 37 && k > 0 {
                let p = mech.nominal().pva;
                filter.add_gnss(&GnssFix {
                    header: msg::Header {
                        t_s: t - 0.4 * dt,
                        ..Default::default()
                    },
                    lat_rad: p.blh[0] + 3e-9,
                    lon_rad: p.blh[1] - 2e-9,
                    h_m: p.blh[2] + 0.02,
                    pos_std_ned_m: [0.01, 0.01, 0.02],
                    quality: msg::gnss_quality::RTK_FIXED,
                    ..Default::default()
                });
            }
            let w = [1e-4 * (0.3 * t).sin(), -2e-4, 5e-3 * (0.2 * t).cos()];
            let f = [0.2 * (0.5 * t).sin(), 0.05, -9.79];
            let imu = ImuSample {
                header: msg::Header {
                    t_s: t,
                    ..Default::default()
                },
                dtheta_rad: w.map(|v| v * dt),
                dvel_mps: f.map(|v| v * dt),
                dt_s: if k == 0 { 0.0 } else { dt },
                ..Default::default()
            };
            let nav = mech.step_with(&imu, false).unwrap();
            let mut sink = Navs::default();
            filter.step_nav_into(&nav, &mut sink, &mut step).unwrap();
            for dx in step.corrections() {
                mech.apply(dx);
            }
            // the state emit_nav used is the state after the step
            let x = filter.ekf.x;
            let c = if x.iter().all(|v| *v == 0.0) {
                filter.nominal
            } else if filter.acc.dt_s > 0.0 {
                let ax = ekf::a_mul(&filter.acc, &filter.cfg, &filter.fslow, &x);
                let aax = ekf::a_mul(&filter.acc, &filter.cfg, &filter.fslow, &ax);
                nonzero += 1;
                apply_error_state(&filter.nominal, &(x + ax + aax * 0.5))
            } else {
                apply_error_state(&filter.nominal, &x)
            };
            let want = to_nav_msg(&c.pva, nav.header.sync);
            let got = sink.0.last().unwrap();
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&[got.lat_rad, got.lon_rad, got.h_m]),
                bits(&[want.lat_rad, want.lon_rad, want.h_m]),
                "sample {k}"
            );
            assert_eq!(
                bits(&got.vel_ned_mps),
                bits(&want.vel_ned_mps),
                "sample {k}"
            );
            assert_eq!(bits(&got.q_nb), bits(&want.q_nb), "sample {k}");
            assert_eq!(
                bits(&got.att_rpy_rad),
                bits(&want.att_rpy_rad),
                "sample {k}"
            );
            let p = &filter.ekf.p;
            for i in 0..3 {
                assert_eq!(
                    got.pos_std_ned_m[i].to_bits(),
                    p[(i, i)].max(0.0).sqrt().to_bits()
                );
                let v = p[(V_ID + i, V_ID + i)].max(0.0).sqrt();
                assert_eq!(got.vel_std_ned_mps[i].to_bits(), v.to_bits());
                let a = p[(PHI_ID + i, PHI_ID + i)].max(0.0).sqrt();
                assert_eq!(got.att_std_rad[i].to_bits(), a.to_bits());
            }
            checked += 1;
        }
        assert_eq!(checked, 2400);
        // the correction path was exercised (slotted feedback leaves x ≠ 0)
        assert!(nonzero > 1000, "{nonzero}");
        assert!(filter.stats.gate.accepted[kind::GNSS_POS] > 5);
    }
}
