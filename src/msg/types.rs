//! The message structs of the channel contract, each followed by its field
//! declaration (the flat field list of [`super::fields`]: MCAP schemas, dumps
//! and the C / Python layout checks).

use iceoryx2::prelude::ZeroCopySend;

use super::fields::msg_fields;
use super::{Header, N_STATES, N_STATES_SQ};

/// IMU increment sample: the increments over (t - dt, t], body frame
/// front-right-down, as in KF-GINS files.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("railnav.ImuSample.v1")]
pub struct ImuSample {
    pub header: Header,
    /// Angle increment, rad.
    pub dtheta_rad: [f64; 3],
    /// Velocity increment, m/s.
    pub dvel_mps: [f64; 3],
    /// Sample interval, s (t minus previous t; 0 for the first sample).
    pub dt_s: f64,
    /// Sensor status bits (0 = ok).
    pub status: u32,
    pub _pad: u32,
}

msg_fields!(ImuSample {
    header,
    dtheta_rad,
    dvel_mps,
    dt_s,
    status,
    _pad
});

/// Fix quality codes for [`GnssFix::quality`].
pub mod gnss_quality {
    pub const NONE: u8 = 0;
    pub const SINGLE: u8 = 1;
    pub const DGPS: u8 = 2;
    pub const RTK_FIXED: u8 = 4;
    pub const RTK_FLOAT: u8 = 5;
}

/// GNSS antenna fix.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("railnav.GnssFix.v1")]
pub struct GnssFix {
    pub header: Header,
    /// Geodetic latitude, rad (WGS84).
    pub lat_rad: f64,
    /// Longitude, rad.
    pub lon_rad: f64,
    /// Ellipsoidal height, m.
    pub h_m: f64,
    /// Position std north/east/down, m.
    pub pos_std_ned_m: [f64; 3],
    /// Velocity north/east/down, m/s (valid if `has_vel != 0`).
    pub vel_ned_mps: [f64; 3],
    /// Velocity std north/east/down, m/s.
    pub vel_std_ned_mps: [f64; 3],
    /// 1 if the velocity fields are valid.
    pub has_vel: u8,
    /// [`gnss_quality`] code.
    pub quality: u8,
    /// Number of satellites used.
    pub n_sats: u8,
    pub _pad: [u8; 5],
}

msg_fields!(GnssFix {
    header,
    lat_rad,
    lon_rad,
    h_m,
    pos_std_ned_m,
    vel_ned_mps,
    vel_std_ned_mps,
    has_vel,
    quality,
    n_sats,
    _pad
});

/// Odometer sample: travelled distance increment over (t - dt, t].
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("railnav.OdoSample.v1")]
pub struct OdoSample {
    pub header: Header,
    /// Distance increment along the wheel, m (signed: negative when reversing).
    pub ddist_m: f64,
    /// Interval, s.
    pub dt_s: f64,
    /// Forward speed = ddist/dt, m/s.
    pub speed_mps: f64,
    pub status: u32,
    pub _pad: u32,
}

msg_fields!(OdoSample {
    header,
    ddist_m,
    dt_s,
    speed_mps,
    status,
    _pad
});

/// Navigation-state status bits.
pub mod nav_status {
    pub const ALIGNED: u32 = 1 << 0;
    pub const GNSS_UPDATED: u32 = 1 << 1;
    pub const NHC_UPDATED: u32 = 1 << 2;
    pub const ODO_UPDATED: u32 = 1 << 3;
    pub const ZUPT_UPDATED: u32 = 1 << 4;
    pub const CORRECTED: u32 = 1 << 5;
    pub const SMOOTHED: u32 = 1 << 6;
    /// P⁺ carries the wheel play's consider term (`nhcplay`,
    /// `nav::updates::nhc::PlayConsider`); the smoother takes it off.
    pub const PLAY_CONSIDER: u32 = 1 << 7;
}

/// Navigation state of the IMU centre (nav.ins, nav.filter).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("railnav.NavState.v1")]
pub struct NavState {
    pub header: Header,
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub h_m: f64,
    /// Velocity north/east/down, m/s.
    pub vel_ned_mps: [f64; 3],
    /// Roll, pitch, yaw (body FRD w.r.t. NED), rad.
    pub att_rpy_rad: [f64; 3],
    /// Attitude quaternion q_nb (w, x, y, z): exact attitude for consumers.
    pub q_nb: [f64; 4],
    /// Std of position north/east/down, m.
    pub pos_std_ned_m: [f64; 3],
    /// Std of velocity, m/s.
    pub vel_std_ned_mps: [f64; 3],
    /// Std of the attitude error (phi angles), rad.
    pub att_std_rad: [f64; 3],
    /// Bias-compensated angular rate of the sample, rad/s (body).
    pub omega_ib_b_radps: [f64; 3],
    /// Bias-compensated specific force of the sample, m/s^2 (body).
    pub f_b_mps2: [f64; 3],
    /// Distance travelled along the track since start, m (integrated |v|).
    pub dist_m: f64,
    /// [`nav_status`] bits.
    pub status: u32,
    pub _pad: u32,
}

msg_fields!(NavState {
    header,
    lat_rad,
    lon_rad,
    h_m,
    vel_ned_mps,
    att_rpy_rad,
    q_nb,
    pos_std_ned_m,
    vel_std_ned_mps,
    att_std_rad,
    omega_ib_b_radps,
    f_b_mps2,
    dist_m,
    status,
    _pad
});

/// Filter epoch: all the smoother needs (docs/architecture.md, data flow).
///
/// Error-state convention (paper eq. 17, phi-angle model): x = [δr(N,E,D) m,
/// δv(N,E,D) m/s, φ rad, b_g rad/s, b_a m/s², s_g, s_a], with
/// x = estimated − true. The nominal state is the one *after* the feedback
/// `dx_fed_back` was applied at this epoch.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("railnav.FilterEpoch.v1")]
pub struct FilterEpoch {
    pub header: Header,
    /// Interval since the previous epoch, s.
    pub dt_s: f64,
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub h_m: f64,
    pub vel_ned_mps: [f64; 3],
    /// q_nb (w, x, y, z).
    pub q_nb: [f64; 4],
    /// Gyro bias, rad/s.
    pub gyro_bias_radps: [f64; 3],
    /// Accelerometer bias, m/s².
    pub acc_bias_mps2: [f64; 3],
    /// Gyro scale factor (dimensionless, 1e-6 = 1 ppm).
    pub gyro_scale: [f64; 3],
    /// Accelerometer scale factor.
    pub acc_scale: [f64; 3],
    /// Predicted error state x⁻ (before updates at this epoch).
    pub x_minus: [f64; N_STATES],
    /// Updated error state x⁺ (after updates, before feedback).
    pub x_plus: [f64; N_STATES],
    /// Error state fed back into the nominal at this epoch (usually x_plus).
    pub dx_fed_back: [f64; N_STATES],
    /// Predicted covariance P⁻, column-major.
    pub p_minus: [f64; N_STATES_SQ],
    /// Updated covariance P⁺, column-major.
    pub p_plus: [f64; N_STATES_SQ],
    /// Transition Φ from the previous epoch to this one, column-major.
    pub phi: [f64; N_STATES_SQ],
    /// Distance travelled, m.
    pub dist_m: f64,
    /// [`nav_status`] bits (which updates were applied at this epoch).
    pub status: u32,
    pub _pad: u32,
    /// With [`nav_status::PLAY_CONSIDER`]: the factor G (21×2, column-major)
    /// of the wheel play's consider term G·Gᵀ that `p_plus` includes; the
    /// smoother takes it off (so it needs no filter config). Zero otherwise.
    pub play_g: [f64; 2 * N_STATES],
}

msg_fields!(FilterEpoch {
    header,
    dt_s,
    lat_rad,
    lon_rad,
    h_m,
    vel_ned_mps,
    q_nb,
    gyro_bias_radps,
    acc_bias_mps2,
    gyro_scale,
    acc_scale,
    x_minus,
    x_plus,
    dx_fed_back,
    p_minus,
    p_plus,
    phi,
    dist_m,
    status,
    _pad,
    play_g
});

impl Default for FilterEpoch {
    fn default() -> Self {
        Self {
            header: Header::default(),
            dt_s: 0.0,
            lat_rad: 0.0,
            lon_rad: 0.0,
            h_m: 0.0,
            vel_ned_mps: [0.0; 3],
            q_nb: [1.0, 0.0, 0.0, 0.0],
            gyro_bias_radps: [0.0; 3],
            acc_bias_mps2: [0.0; 3],
            gyro_scale: [0.0; 3],
            acc_scale: [0.0; 3],
            x_minus: [0.0; N_STATES],
            x_plus: [0.0; N_STATES],
            dx_fed_back: [0.0; N_STATES],
            p_minus: [0.0; N_STATES_SQ],
            p_plus: [0.0; N_STATES_SQ],
            phi: [0.0; N_STATES_SQ],
            dist_m: 0.0,
            status: 0,
            _pad: 0,
            play_g: [0.0; 2 * N_STATES],
        }
    }
}

/// Closed-loop correction from filter to mech (docs/architecture.md, feedback
/// slot protocol):
/// applied by mech at exactly the sample with `header.t_s == t_apply_s`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("railnav.Correction.v1")]
pub struct Correction {
    pub header: Header,
    /// Slot index s (t_s = s * slot_period).
    pub slot: u64,
    /// Time of the IMU sample at which mech applies it, s.
    pub t_apply_s: f64,
    /// Error state to subtract from the nominal at t_apply.
    pub dx: [f64; N_STATES],
}

msg_fields!(Correction {
    header,
    slot,
    t_apply_s,
    dx
});

/// Smoothed navigation state (nav.smoothed).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("railnav.SmoothedState.v1")]
pub struct SmoothedState {
    pub nav: NavState,
    /// Lag used, s (time between the newest epoch and this one when emitted).
    pub lag_s: f64,
    /// Smoothed sensor errors: gyro bias rad/s, acc bias m/s².
    pub gyro_bias_radps: [f64; 3],
    pub acc_bias_mps2: [f64; 3],
    /// The smoother's configured lag (fixed lag: its `lag_s`; full-run RTS:
    /// NaN), s.
    pub smoother_lag_s: f64,
    /// Half-width of the fixed-lag passes' blend (0 for the full-run RTS), s.
    pub smoother_blend_s: f64,
    /// Scale L of the predicted terms below, m (NaN: no prediction).
    pub pred_scale_m: f64,
    /// Covariance-predicted relative accuracy (`nav::smoother::relative`):
    /// the sums of the terms completed at this state's filter epoch, so that
    /// a consumer pools them over any window. σ1(L): Σ Var(h_lᵀe_l − h_kᵀe_k)
    /// of the pairs whose earlier end is this epoch, [lateral, vertical], m².
    pub pred_sigma1_sum_m2: [f64; 2],
    /// ADEV(L): Σ ½ Var(x̄_B − x̄_A) of the cluster pairs closed at this
    /// epoch, [lateral, vertical], m².
    pub pred_adev_sum_m2: [f64; 2],
    /// Number of σ1 pairs and of ADEV cluster pairs in the sums.
    pub pred_pairs: u32,
    pub pred_cluster_pairs: u32,
    /// Which smoother produced the state: [`smoother_kind`].
    pub smoother_kind: u8,
    pub _pad: [u8; 7],
}

msg_fields!(SmoothedState {
    nav,
    lag_s,
    gyro_bias_radps,
    acc_bias_mps2,
    smoother_lag_s,
    smoother_blend_s,
    pred_scale_m,
    pred_sigma1_sum_m2,
    pred_adev_sum_m2,
    pred_pairs,
    pred_cluster_pairs,
    smoother_kind,
    _pad
});

/// Codes of [`SmoothedState::smoother_kind`] and
/// [`AccuracyReport::smoother_kind`].
pub mod smoother_kind {
    /// Not smoothed (or not known).
    pub const NONE: u8 = 0;
    /// Fixed-lag RTS (`smoother_lag_s`, `smoother_blend_s`).
    pub const FIXED_LAG: u8 = 1;
    /// Full-run RTS.
    pub const RTS: u8 = 2;
}

/// Axis index in the track frame for accuracy reports.
pub mod axis {
    pub const ALONG: usize = 0;
    pub const LATERAL: usize = 1;
    pub const VERTICAL: usize = 2;
}

/// Number of distance scales reported per axis.
pub const N_SCALES: usize = 5;

/// Sliding-window relative-accuracy report (accuracy channel).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("railnav.AccuracyReport.v1")]
pub struct AccuracyReport {
    pub header: Header,
    /// Window start / end chainage, m.
    pub chainage_start_m: f64,
    pub chainage_end_m: f64,
    /// Distance scales L, m.
    pub scales_m: [f64; N_SCALES],
    /// σ1(L) per axis [along, lateral, vertical] and scale, m.
    pub sigma1_m: [[f64; N_SCALES]; 3],
    /// Allan deviation per axis and scale, m.
    pub adev_m: [[f64; N_SCALES]; 3],
    /// RMS of the error per axis, m (NaN without a reference).
    pub rms_m: [f64; 3],
    /// Thresholds σ1(5 m) and ADEV(5 m), m.
    pub sigma1_limit_m: f64,
    pub adev_limit_m: f64,
    /// Number of grid points in the window.
    pub n_points: u32,
    /// 1 = measured against a reference, 0 = covariance-predicted.
    pub with_reference: u8,
    /// Bit per axis: 1 if the window exceeds a threshold.
    pub exceed_mask: u8,
    /// The smoother that produced the states judged (of the newest state):
    /// [`smoother_kind`], its configured lag (NaN for the full-run RTS) and
    /// blend half-width, s.
    pub smoother_kind: u8,
    pub _pad: u8,
    pub smoother_lag_s: f64,
    pub smoother_blend_s: f64,
    /// The smoother's covariance-predicted σ1(L) and ADEV(L) at L =
    /// `pred_scale_m` over the same window: the predicted terms the states
    /// of the window carry ([`SmoothedState::pred_sigma1_sum_m2`]), pooled
    /// (sum over count, then the root); [lateral, vertical], m; NaN when
    /// the states carry none.
    pub pred_scale_m: f64,
    pub pred_sigma1_m: [f64; 2],
    pub pred_adev_m: [f64; 2],
    /// First and last time of the states whose terms are pooled, s.
    pub pred_t_first_s: f64,
    pub pred_t_last_s: f64,
    /// σ1 pairs and ADEV cluster pairs pooled.
    pub pred_pairs: u32,
    pub pred_cluster_pairs: u32,
}

msg_fields!(AccuracyReport {
    header,
    chainage_start_m,
    chainage_end_m,
    scales_m,
    sigma1_m,
    adev_m,
    rms_m,
    sigma1_limit_m,
    adev_limit_m,
    n_points,
    with_reference,
    exceed_mask,
    smoother_kind,
    _pad,
    smoother_lag_s,
    smoother_blend_s,
    pred_scale_m,
    pred_sigma1_m,
    pred_adev_m,
    pred_t_first_s,
    pred_t_last_s,
    pred_pairs,
    pred_cluster_pairs
});

/// Indicator kinds for [`IrregularityEvent::indicator`].
pub mod indicator {
    /// 30 m chord, 5 m spacing ΔV (paper eq. 7–8), limit 2 mm.
    pub const SHORTWAVE_30M: u8 = 1;
    /// 300 m chord, 150 m spacing, limit 10 mm.
    pub const LONGWAVE_300M: u8 = 2;
    /// 10 m mid-chord versine.
    pub const MIDCHORD_10M: u8 = 3;
}

/// Channels for [`IrregularityEvent::channel`].
pub mod irr_channel {
    /// Vertical profile (longitudinal level).
    pub const VERTICAL: u8 = 0;
    /// Alignment (lateral).
    pub const LATERAL: u8 = 1;
}

/// Track-irregularity exceedance event.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("railnav.IrregularityEvent.v1")]
pub struct IrregularityEvent {
    pub header: Header,
    pub chainage_m: f64,
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub h_m: f64,
    /// Indicator value, m (absolute).
    pub value_m: f64,
    /// Allowed value, m.
    pub limit_m: f64,
    pub indicator: u8,
    pub channel: u8,
    pub _pad: [u8; 6],
}

msg_fields!(IrregularityEvent {
    header,
    chainage_m,
    lat_rad,
    lon_rad,
    h_m,
    value_m,
    limit_m,
    indicator,
    channel,
    _pad
});

/// Which event a [`TimeMark`] is, for [`TimeMark::source`].
pub mod time_mark_source {
    /// A time pulse (PPS) latched on the sensor clock, its GNSS second
    /// told by the receiver (u-blox TIM-TP, NMEA ZDA).
    pub const PULSE: u32 = 1;
    /// An edge the sensor clock made, time-stamped by the receiver in GNSS
    /// time (u-blox TIM-TM2, NovAtel MARKTIME).
    pub const MARK: u32 = 2;
}

/// One event seen on two clocks: a sensor's own clock (`header.t_s`) and
/// GNSS time (`gnss_t_s`). The time-sync stage fits its clock model over
/// these (docs/runtime.md, "Clock model").
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("railnav.TimeMark.v1")]
pub struct TimeMark {
    /// `t_s`: the event on the sensor's own clock, s.
    pub header: Header,
    /// The same event in GNSS time, continuous s.
    pub gnss_t_s: f64,
    /// Whose clock `header.t_s` is: the time-sync input index (0 IMU,
    /// 1 GNSS receiver, 2 odometer).
    pub clock: u32,
    /// [`time_mark_source`] code.
    pub source: u32,
}

msg_fields!(TimeMark {
    header,
    gnss_t_s,
    clock,
    source
});

/// Stage states for [`Health::state`].
pub mod stage_state {
    pub const STARTING: u8 = 0;
    pub const READY: u8 = 1;
    pub const RUNNING: u8 = 2;
    pub const DRAINING: u8 = 3;
    pub const FINISHED: u8 = 4;
    pub const FAILED: u8 = 5;
}

/// Maximum number of input / output ports reported in health.
pub const MAX_PORTS: usize = 8;

/// Stage health / heartbeat (health channel).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("railnav.Health.v1")]
pub struct Health {
    pub header: Header,
    /// Stage name, NUL-padded UTF-8.
    pub stage: [u8; 32],
    /// OS process id.
    pub pid: u32,
    /// [`stage_state`] code.
    pub state: u8,
    pub n_inputs: u8,
    pub n_outputs: u8,
    pub _pad: u8,
    /// Per input port: messages received, sequence gaps (messages missing).
    pub received: [u64; MAX_PORTS],
    pub gap_msgs: [u64; MAX_PORTS],
    /// Per output port: messages published, sends that reached no subscriber.
    pub published: [u64; MAX_PORTS],
    pub undelivered: [u64; MAX_PORTS],
    /// Measurements rejected by gates / validation, total.
    pub rejected: u64,
    /// Times the stage was restarted (as told by the supervisor).
    pub restarts: u32,
    pub _pad2: u32,
    /// Input messages refused by the channel checks (a foreign publisher, a
    /// wrong layout or kind, a time that is not finite or goes back), total:
    /// never applied.
    pub refused: u64,
    /// Output messages the rate throttle dropped, total.
    pub throttled: u64,
    /// Data time the stage reached: the latest `t_s` it applied or
    /// published, s (NaN before the first message).
    pub t_data_s: f64,
    /// The time-sync stage's clock model, per clock stream (index 0 imu,
    /// 1 gnss, 2 odo; zero for a stream without a clock model and in every
    /// other stage's health). The fitted offset gnss − local at the newest
    /// mark, s.
    pub clock_offset_s: [f64; 3],
    /// The fitted rate error of the clock, s per s (50 ppm = 50e-6).
    pub clock_drift_s_per_s: [f64; 3],
    /// The newest mark's residual against the model before it, s.
    pub clock_residual_s: [f64; 3],
    /// The newest clock jump's size (observed minus predicted offset), s.
    pub clock_last_jump_s: [f64; 3],
    /// Marks fitted since the start.
    pub clock_marks: [u64; 3],
    /// Samples mapped before the marks they waited for arrived (the time
    /// stream stalled or ended).
    pub clock_unmarked: [u64; 3],
    /// Clock jumps detected.
    pub clock_jumps: [u32; 3],
    /// Marks refused (local time not after the previous mark's).
    pub clock_refused: [u32; 3],
    /// Marks in the current fit window.
    pub clock_window_marks: [u32; 3],
    /// Bit i set: stream i has a clock model.
    pub clock_streams: u32,
    /// Marks for a clock no stream is declared on, total.
    pub clock_marks_unused: u64,
}

msg_fields!(Health {
    header,
    stage: Utf8,
    pid,
    state,
    n_inputs,
    n_outputs,
    _pad,
    received,
    gap_msgs,
    published,
    undelivered,
    rejected,
    restarts,
    _pad2,
    refused,
    throttled,
    t_data_s,
    clock_offset_s,
    clock_drift_s_per_s,
    clock_residual_s,
    clock_last_jump_s,
    clock_marks,
    clock_unmarked,
    clock_jumps,
    clock_refused,
    clock_window_marks,
    clock_streams,
    clock_marks_unused
});
