//! The message contract: one `#[repr(C)]`, `ZeroCopySend` type per channel kind.
//!
//! Every message starts with a [`Header`]. All fields are SI units, named with a
//! unit suffix (`_rad`, `_m`, `_mps`, `_s`). Times are GNSS seconds (f64,
//! continuous GPS time since the GPS epoch, i.e. `week * 604800 + sow`) after
//! the time-sync stage; before it, the sensor's own clock.
//!
//! Matrices are stored **column-major** (nalgebra's native order), so
//! `SMatrix::<f64, 21, 21>::from_column_slice(&msg.p_plus)` is exact.
//!
//! Layout changes MUST bump [`LAYOUT_VERSION`] and the C header
//! `include/railnav_channels.h`; `tests/channel_layout.rs` checks both.
//! Every struct is padded explicitly so that there are no implicit holes.

use iceoryx2::prelude::ZeroCopySend;

/// Version of the channel layouts. Bump on any change of any struct below.
pub const LAYOUT_VERSION: u16 = 1;

/// Number of error states in the EKF (paper eq. 17).
pub const N_STATES: usize = 21;
/// Number of elements of a 21×21 matrix.
pub const N_STATES_SQ: usize = N_STATES * N_STATES;

/// Header flag bits.
pub mod flags {
    /// Last message on this channel from this publisher: downstream drains and ends.
    pub const END_OF_STREAM: u32 = 1 << 0;
    /// The sample follows a detected gap (sequence numbers or time).
    pub const AFTER_GAP: u32 = 1 << 1;
    /// The value is invalid / not initialised (e.g. before alignment).
    pub const INVALID: u32 = 1 << 2;
    /// This message was produced by a restarted stage (first after restart).
    pub const RESTARTED: u32 = 1 << 3;
}

/// Common header of every message.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Header {
    /// Per-publisher sequence number, starting at 0, +1 per message.
    pub seq: u64,
    /// Epoch the data belongs to (GNSS seconds after timesync), s.
    pub t_s: f64,
    /// [`flags`] bits.
    pub flags: u32,
    /// [`LAYOUT_VERSION`] of the sender.
    pub layout: u16,
    /// [`MsgKind`] discriminant, for consumers reading raw bytes / MCAP.
    pub kind: u16,
    /// Causal counters set by timesync: number of messages it had emitted on
    /// its `gnss` output (`sync[0]`) and its `odo` output (`sync[1]`) before
    /// this message. A consumer that merges channels can wait deterministically
    /// until it has seen that many aux messages before processing this one.
    /// Propagated unchanged by mech into `nav.ins`.
    pub sync: [u32; 2],
}

/// Discriminant of every message kind (also the MCAP schema id minus 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u16)]
pub enum MsgKind {
    Imu = 1,
    Gnss = 2,
    Odo = 3,
    Nav = 4,
    FilterEpoch = 5,
    Correction = 6,
    Smoothed = 7,
    Accuracy = 8,
    Irregularity = 9,
    Health = 10,
}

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

/// Filter epoch: all the smoother needs (design.md, "What the smoother needs").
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
}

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
        }
    }
}

/// Closed-loop correction from filter to mech (design.md feedback protocol):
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
    pub _pad: [u8; 2],
}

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
}

/// A borrowed message of any kind: what a stage receives (zero-copy on shm).
#[derive(Debug, Clone, Copy)]
pub enum MsgRef<'a> {
    Imu(&'a ImuSample),
    Gnss(&'a GnssFix),
    Odo(&'a OdoSample),
    Nav(&'a NavState),
    FilterEpoch(&'a FilterEpoch),
    Correction(&'a Correction),
    Smoothed(&'a SmoothedState),
    Accuracy(&'a AccuracyReport),
    Irregularity(&'a IrregularityEvent),
    Health(&'a Health),
}

impl<'a> MsgRef<'a> {
    pub fn header(&self) -> &'a Header {
        match *self {
            MsgRef::Imu(m) => &m.header,
            MsgRef::Gnss(m) => &m.header,
            MsgRef::Odo(m) => &m.header,
            MsgRef::Nav(m) => &m.header,
            MsgRef::FilterEpoch(m) => &m.header,
            MsgRef::Correction(m) => &m.header,
            MsgRef::Smoothed(m) => &m.nav.header,
            MsgRef::Accuracy(m) => &m.header,
            MsgRef::Irregularity(m) => &m.header,
            MsgRef::Health(m) => &m.header,
        }
    }
    pub fn kind(&self) -> MsgKind {
        match self {
            MsgRef::Imu(_) => MsgKind::Imu,
            MsgRef::Gnss(_) => MsgKind::Gnss,
            MsgRef::Odo(_) => MsgKind::Odo,
            MsgRef::Nav(_) => MsgKind::Nav,
            MsgRef::FilterEpoch(_) => MsgKind::FilterEpoch,
            MsgRef::Correction(_) => MsgKind::Correction,
            MsgRef::Smoothed(_) => MsgKind::Smoothed,
            MsgRef::Accuracy(_) => MsgKind::Accuracy,
            MsgRef::Irregularity(_) => MsgKind::Irregularity,
            MsgRef::Health(_) => MsgKind::Health,
        }
    }
}

impl MsgKind {
    /// Channel type name in pipeline files (`type = "imu"`).
    pub fn name(self) -> &'static str {
        match self {
            MsgKind::Imu => "imu",
            MsgKind::Gnss => "gnss",
            MsgKind::Odo => "odo",
            MsgKind::Nav => "nav",
            MsgKind::FilterEpoch => "filter_epoch",
            MsgKind::Correction => "correction",
            MsgKind::Smoothed => "smoothed",
            MsgKind::Accuracy => "accuracy",
            MsgKind::Irregularity => "irregularity",
            MsgKind::Health => "health",
        }
    }
    pub fn from_name(s: &str) -> Option<MsgKind> {
        Self::ALL.iter().copied().find(|k| k.name() == s)
    }
    pub const ALL: [MsgKind; 10] = [
        MsgKind::Imu,
        MsgKind::Gnss,
        MsgKind::Odo,
        MsgKind::Nav,
        MsgKind::FilterEpoch,
        MsgKind::Correction,
        MsgKind::Smoothed,
        MsgKind::Accuracy,
        MsgKind::Irregularity,
        MsgKind::Health,
    ];
}
