//! Receiver byte streams: decoders and encoders for u-blox UBX, NMEA 0183 and
//! NovAtel OEM7 (binary and ASCII).
//!
//! # The API
//! - [`Format`] names a protocol; it parses from its TOML/CLI name (`ubx`,
//!   `nmea`, `novatel`) and [`Format::decoder`] / [`Format::encoder`] give the
//!   codec; [`Format::decoder_with`] takes [`DecoderOptions`] (NovAtel
//!   `imu_type`, UBX `esf_tick_s`), read from the user's text in one place
//!   ([`DecoderOptions::parse`]) for `railnav decode` and `receiver_source`.
//! - A [`Decoder`] takes a byte stream in pieces of any size
//!   ([`Decoder::push`]) and hands every decoded [`Record`] to a sink closure.
//!   Frames split across pushes are reassembled. After garbage, a bad checksum
//!   or an impossible length it resynchronises on the next sync pattern; every
//!   such event is counted in [`Counts`] ([`Decoder::counts`]): bytes, frames,
//!   records, bad checksums, resyncs and skipped bytes, malformed payloads,
//!   and decoded and unknown messages by type. [`Decoder::finish`] counts a
//!   frame left incomplete at the end of the stream as truncated.
//! - An [`Encoder`] turns a [`Record`] into the bytes a receiver would send
//!   (for `railnav emit`); [`EncodeError::Unsupported`] when the format has no
//!   message for it (NMEA carries no IMU data).
//!
//! # Records
//! All values are SI (m, m/s, rad, s) except latitude/longitude (degrees,
//! named `_deg`). Times are GPS time ([`GpsTime`]: week and seconds of week);
//! NMEA's UTC times are converted with the leap-second table of
//! `io::mcap::time`. IMU records carry the sensor's own clock
//! ([`ImuRecord::sensor_time`]) when the protocol has one (UBX ESF time tags)
//! and the receiver's GNSS time when it stamps one (NovAtel RAWIMUSX).
//!
//! # Cost
//! The decode path allocates nothing per record: records are `Copy` structs
//! passed by reference, frame buffers are allocated once at construction and
//! the type tables in [`Counts`] have a fixed size.
//!
//! # Crates and hand-written parts
//! - UBX payloads are parsed by the `ublox` crate (protocol 27 packet set,
//!   which has NAV-PVT, NAV-COV, ESF-RAW, ESF-MEAS, TIM-TP). Its stream parser
//!   drops garbage silently, so the framing (sync, length, Fletcher-8) is in
//!   [`ubx`], where resyncs and bad checksums are counted.
//! - NMEA sentences are parsed by the `nmea` crate (it verifies the
//!   checksum); line framing and counting are in [`nmea`].
//! - NovAtel OEM7 has no maintained Rust crate; [`novatel`] is written by hand
//!   from the OEM7 log reference (header layouts, CRC-32, BESTPOS, BESTVEL,
//!   RAWIMUSX, RAWIMU, INSPVAX) and tested against the manual's example logs.
//! - Encoders are hand-written for all three (the crates have no builders for
//!   these messages); the Python tests check our decoders against `pyubx2`
//!   and `pynmeagps` as independent encoders.
//!
//! Scalings, the messages per format and the quantization of each encoded
//! field are listed in `docs/receivers.md`.

pub mod counts;
pub mod json;
#[cfg(test)]
mod known_answers;
pub mod nmea;
pub mod novatel;
pub mod options;
#[cfg(test)]
mod round_trip;
pub mod time;
pub mod ubx;

pub use counts::{Counts, MsgKey, TypeCounts};
pub use options::{DecoderOptions, OptionError};
pub use time::GpsTime;

use std::fmt;
use std::str::FromStr;

/// A receiver protocol.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Format {
    /// u-blox UBX binary.
    Ubx,
    /// NMEA 0183 text sentences (GNSS only).
    Nmea,
    /// NovAtel OEM7 logs, binary (long and short headers) and ASCII, mixed.
    Novatel,
}

impl Format {
    /// Every format, in the order of its names.
    pub const ALL: [Format; 3] = [Format::Ubx, Format::Nmea, Format::Novatel];

    /// The TOML/CLI name.
    pub fn name(self) -> &'static str {
        match self {
            Format::Ubx => "ubx",
            Format::Nmea => "nmea",
            Format::Novatel => "novatel",
        }
    }

    /// A decoder for this format with its default options
    /// ([`Format::decoder_with`] takes others).
    pub fn decoder(self) -> Box<dyn Decoder + Send> {
        self.decoder_with(&DecoderOptions::default())
    }

    /// An encoder for this format with its default options.
    pub fn encoder(self) -> Box<dyn Encoder + Send> {
        match self {
            Format::Ubx => Box::new(ubx::UbxEncoder::default()),
            Format::Nmea => Box::new(nmea::NmeaEncoder::default()),
            Format::Novatel => Box::new(novatel::NovatelEncoder::default()),
        }
    }
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown format name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown receiver format `{0}`: expected one of ubx, nmea, novatel")]
pub struct UnknownFormat(pub String);

impl FromStr for Format {
    type Err = UnknownFormat;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Format::ALL
            .into_iter()
            .find(|f| f.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| UnknownFormat(crate::io::kfgins::echo(s)))
    }
}

/// A decoded message.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Record {
    /// One IMU sample.
    Imu(ImuRecord),
    /// A GNSS position fix.
    Fix(FixRecord),
    /// A GNSS velocity.
    Vel(VelRecord),
    /// A position/velocity covariance (UBX NAV-COV), matched to its fix by
    /// time of week.
    Cov(CovRecord),
    /// An INS solution computed by the receiver (NovAtel INSPVAX).
    Ins(InsRecord),
    /// A time pulse, time mark or UTC time message.
    Time(TimeEvent),
}

impl Record {
    /// The record kind's name (`imu`, `fix`, `vel`, `cov`, `ins`, `time`).
    pub fn kind(&self) -> &'static str {
        match self {
            Record::Imu(_) => "imu",
            Record::Fix(_) => "fix",
            Record::Vel(_) => "vel",
            Record::Cov(_) => "cov",
            Record::Ins(_) => "ins",
            Record::Time(_) => "time",
        }
    }
}

/// The sensor's own clock: a tick counter and the tick length.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorTime {
    /// Raw counter (wraps at 2³²).
    pub ticks: u32,
    /// Seconds per tick.
    pub tick_s: f64,
}

impl SensorTime {
    /// The counter in seconds (not unwrapped).
    pub fn seconds(&self) -> f64 {
        self.ticks as f64 * self.tick_s
    }
}

/// IMU measurement: increments over one sample interval, or rates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ImuData {
    /// Angle and velocity increments (NovAtel RAWIMU*, KF-GINS files).
    Increments {
        dtheta_rad: [f64; 3],
        dvel_m_s: [f64; 3],
    },
    /// Angular rate and specific force (UBX ESF-RAW / ESF-MEAS).
    Rates {
        gyro_rad_s: [f64; 3],
        accel_m_s2: [f64; 3],
    },
}

/// One IMU sample in the IMU's body frame (x, y, z as the sensor defines
/// them; NovAtel's −Y fields are negated back).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuRecord {
    /// The sensor's own clock, when the protocol carries one.
    pub sensor_time: Option<SensorTime>,
    /// The receiver's GNSS time of the sample, when the protocol carries one.
    pub gps_time: Option<GpsTime>,
    pub data: ImuData,
    /// NovAtel IMU type code (RAWIMUSX), 0 when unknown or not NovAtel.
    pub imu_type: u8,
    /// Receiver's IMU status word (NovAtel), 0 otherwise.
    pub status: u32,
}

/// Quality of a GNSS fix, reduced to what the filter needs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FixQuality {
    NoFix,
    /// Autonomous code solution (2D or 3D).
    Single,
    /// Code differential / SBAS.
    Dgnss,
    RtkFloat,
    RtkFixed,
    /// Dead reckoning or INS-only.
    DeadReckoning,
    /// Anything else the receiver reports (e.g. a fixed position).
    Other,
}

impl FixQuality {
    pub fn name(self) -> &'static str {
        match self {
            FixQuality::NoFix => "none",
            FixQuality::Single => "single",
            FixQuality::Dgnss => "dgnss",
            FixQuality::RtkFloat => "rtk_float",
            FixQuality::RtkFixed => "rtk_fixed",
            FixQuality::DeadReckoning => "dead_reckoning",
            FixQuality::Other => "other",
        }
    }
}

/// A GNSS position fix (antenna phase centre).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FixRecord {
    pub time: GpsTime,
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Height above the WGS-84 ellipsoid.
    pub height_m: f64,
    /// Geoid undulation (ellipsoid height − height above mean sea level) as
    /// the receiver reports it; 0 when it reports none.
    pub undulation_m: f64,
    /// σ north, east, up. `None` when the message has none (GGA alone).
    pub sigma_neu_m: Option<[f64; 3]>,
    pub quality: FixQuality,
    /// Satellites used in the solution.
    pub num_sv: u8,
}

/// A GNSS velocity in the local north-east-down frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VelRecord {
    pub time: GpsTime,
    pub vel_ned_m_s: [f64; 3],
    /// false when the message has no vertical velocity (NMEA RMC/VTG): then
    /// `vel_ned_m_s[2]` is 0 and means nothing.
    pub has_vertical: bool,
    /// Speed accuracy (1σ, per axis) when the message has one.
    pub sigma_m_s: Option<f64>,
}

/// Position and velocity covariance, NED, upper triangle
/// `[nn, ne, nd, ee, ed, dd]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CovRecord {
    pub time: GpsTime,
    pub pos_ned_m2: Option<[f64; 6]>,
    pub vel_ned_m2_s2: Option<[f64; 6]>,
}

/// A receiver's INS solution (NovAtel INSPVAX).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InsRecord {
    pub time: GpsTime,
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Height above the ellipsoid (INSPVAX height above MSL + undulation).
    pub height_m: f64,
    pub vel_ned_m_s: [f64; 3],
    /// Roll, pitch, azimuth (NovAtel's definitions), rad.
    pub rpy_rad: [f64; 3],
    pub sigma_pos_neu_m: [f64; 3],
    pub sigma_vel_neu_m_s: [f64; 3],
    pub sigma_rpy_rad: [f64; 3],
    /// Receiver's INS status code.
    pub ins_status: u32,
}

/// What a [`TimeEvent`] marks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TimeEventKind {
    /// UBX TIM-TP: the GNSS time of the next time pulse (PPS).
    TimePulse,
    /// UTC date and time of an epoch (NMEA ZDA), converted to GPS time.
    UtcTime,
}

/// A time event with the receiver's GPS time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimeEvent {
    pub kind: TimeEventKind,
    pub time: GpsTime,
    /// Quantization error of the pulse (UBX TIM-TP `qErr`), when valid.
    pub quant_err_s: Option<f64>,
    /// GPS − UTC used to convert a UTC time, s (0 for GNSS-time events).
    pub leap_s: i32,
}

/// The largest error one encode → decode adds, per quantity (half the
/// least significant unit each format writes, plus f32 rounding where a
/// decoder reads f32): the bound a live run fed by `railnav emit` can differ
/// from processing the same survey's files. `docs/receivers.md` derives each.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quantization {
    /// Horizontal position, per axis, m.
    pub horizontal_m: f64,
    /// Height, m, at |height| ≤ 10 km.
    pub height_m: f64,
    /// Velocity, per axis, m/s, at speeds ≤ 100 m/s.
    pub vel_m_s: f64,
    /// GNSS fix time, s.
    pub fix_time_s: f64,
    /// IMU sample time (sensor ticks or GNSS time), s.
    pub imu_time_s: f64,
    /// Gyro: rad/s (UBX rates) or rad per sample (NovAtel increments);
    /// `None` when the format carries no IMU (NMEA).
    pub gyro: Option<f64>,
    /// Accelerometer: m/s² (UBX) or m/s per sample (NovAtel).
    pub accel: Option<f64>,
}

/// Earth's equatorial radius, m (for angle → distance of lat/lon LSBs).
const EARTH_RADIUS_M: f64 = 6_378_137.0;

impl Format {
    /// The quantization of this format's encoder (NovAtel: binary, with the
    /// default IMU type HG4930_AN01).
    pub fn quantization(self) -> Quantization {
        let deg_m = EARTH_RADIUS_M * std::f64::consts::PI / 180.0;
        match self {
            Format::Ubx => Quantization {
                horizontal_m: 0.5e-7 * deg_m,
                height_m: 0.5e-3,
                vel_m_s: 0.5e-3,
                fix_time_s: 0.5e-3,
                imu_time_s: 0.5e-3,
                gyro: Some((0.5 * ubx::GYRO_LSB_DEG_S).to_radians()),
                accel: Some(0.5 * ubx::ACCEL_LSB_M_S2),
            },
            Format::Nmea => Quantization {
                // 10⁻⁷ arc-minute, then f64 parsing of the minutes.
                horizontal_m: 0.5e-7 / 60.0 * deg_m + 1e-9,
                // 0.1 mm written; the nmea crate reads altitude as f32
                // (ulp 0.5 mm at 10 km).
                height_m: 0.5e-4 + 10_000.0 * f32::EPSILON as f64,
                // 0.001 knot and 0.01° course, speed read as f32.
                vel_m_s: 0.5e-3 * nmea::KNOT_M_S + 100.0 * (0.005f64).to_radians() + 1e-5,
                fix_time_s: 0.5e-3,
                imu_time_s: 0.0,
                gyro: None,
                accel: None,
            },
            Format::Novatel => {
                let s = novatel::logs::imu_scale(58).expect("HG4930_AN01 scale");
                Quantization {
                    horizontal_m: 1e-9,
                    height_m: 1e-9,
                    vel_m_s: 1e-9,
                    fix_time_s: 0.5e-3,
                    imu_time_s: 1e-9,
                    gyro: Some(0.5 * s.gyro_rad),
                    accel: Some(0.5 * s.accel_m_s),
                }
            }
        }
    }
}

/// True when every value of `r` is finite and latitude/longitude are in
/// range: what a decoder hands on (anything else is counted as malformed).
pub fn plausible(r: &Record) -> bool {
    let fin = |xs: &[f64]| xs.iter().all(|x| x.is_finite());
    let ll = |lat: f64, lon: f64| (-90.0..=90.0).contains(&lat) && (-180.0..=180.0).contains(&lon);
    let t = |t: &GpsTime| t.tow_s.is_finite() && (0.0..time::WEEK_S).contains(&t.tow_s);
    match r {
        Record::Imu(i) => {
            i.gps_time.as_ref().is_none_or(t)
                && match i.data {
                    ImuData::Increments {
                        dtheta_rad,
                        dvel_m_s,
                    } => fin(&dtheta_rad) && fin(&dvel_m_s),
                    ImuData::Rates {
                        gyro_rad_s,
                        accel_m_s2,
                    } => fin(&gyro_rad_s) && fin(&accel_m_s2),
                }
        }
        Record::Fix(f) => {
            t(&f.time)
                && fin(&[f.lat_deg, f.lon_deg, f.height_m, f.undulation_m])
                && ll(f.lat_deg, f.lon_deg)
                && f.sigma_neu_m
                    .is_none_or(|s| fin(&s) && s.iter().all(|&x| x >= 0.0))
        }
        Record::Vel(v) => {
            t(&v.time) && fin(&v.vel_ned_m_s) && v.sigma_m_s.is_none_or(f64::is_finite)
        }
        Record::Cov(c) => {
            t(&c.time)
                && c.pos_ned_m2.is_none_or(|m| fin(&m))
                && c.vel_ned_m2_s2.is_none_or(|m| fin(&m))
        }
        Record::Ins(x) => {
            t(&x.time)
                && fin(&[x.lat_deg, x.lon_deg, x.height_m])
                && ll(x.lat_deg, x.lon_deg)
                && fin(&x.vel_ned_m_s)
                && fin(&x.rpy_rad)
                && fin(&x.sigma_pos_neu_m)
                && fin(&x.sigma_vel_neu_m_s)
                && fin(&x.sigma_rpy_rad)
        }
        Record::Time(e) => t(&e.time) && e.quant_err_s.is_none_or(f64::is_finite),
    }
}

/// Where decoded records go: called once per record, in stream order, with
/// the stream byte offset of the first byte of the frame the record came
/// from (counted from the first byte pushed; for a record gathered from
/// several frames, the first of them).
pub type Sink<'a> = dyn FnMut(&Record, u64) + 'a;

/// A byte-stream decoder of one format.
pub trait Decoder {
    /// Decode `bytes` (any split of the stream); every complete record goes
    /// to `sink` in stream order.
    fn push(&mut self, bytes: &[u8], sink: &mut Sink<'_>);
    /// End of stream: an incomplete frame left in the buffer is counted as
    /// truncated.
    fn finish(&mut self, sink: &mut Sink<'_>);
    /// Everything counted so far.
    fn counts(&self) -> &Counts;
    fn format(&self) -> Format;
}

/// Why a record could not be encoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EncodeError {
    #[error("{format} has no message for {kind} records")]
    Unsupported { format: Format, kind: &'static str },
    #[error("{format}: {what} out of the range the message can carry")]
    OutOfRange { format: Format, what: &'static str },
}

/// Record → bytes, as the receiver would send them (for `railnav emit`).
pub trait Encoder {
    /// Append the frame(s) for `record` to `out`.
    fn encode(&mut self, record: &Record, out: &mut Vec<u8>) -> Result<(), EncodeError>;
    fn format(&self) -> Format;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn format_parses_from_its_names_and_refuses_others() {
        for f in Format::ALL {
            assert_eq!(f.name().parse::<Format>().unwrap(), f);
            assert_eq!(f.to_string(), f.name());
        }
        assert_eq!("UBX".parse::<Format>().unwrap(), Format::Ubx);
        let e = "rtcm".parse::<Format>().unwrap_err();
        assert!(e.to_string().contains("`rtcm`") && e.to_string().contains("novatel"));
    }
}
