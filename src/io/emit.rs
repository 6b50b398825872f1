//! `railnav emit`: a KF-GINS file survey (a `config.yaml` and the files it
//! names, e.g. a `railnav sim` output) sent as a receiver's byte stream, so
//! that the live path runs without hardware.
//!
//! - **What is sent** (`--sensors`, default: what the format carries): IMU
//!   samples, GNSS fixes (with their velocity when the GNSS file has one) and
//!   time pulses, merged in time order (IMU first on equal times). Records
//!   outside the config's `starttime`/`endtime` are not sent, nor waited for:
//!   the stream ends with the span.
//! - **Sensor-local time:** the IMU is stamped by its own clock,
//!   `local = t + offset + drift · (t − t₀)` (t GNSS time, t₀ the first IMU
//!   sample's, `--clock-offset-s`, `--clock-drift-ppm`), in the format's time
//!   tag (UBX ESF: milliseconds, wrapping at 2³²; NovAtel RAWIMUSX: the
//!   log's week and seconds). GNSS fixes carry GNSS time.
//! - **Time pulses:** the IMU samples on the receiver's pulse: before each
//!   IMU sample at a whole GNSS second the pulse's message (UBX TIM-TP)
//!   is sent, so the receiver source pairs that sample's local time with
//!   the pulse's GNSS time (`stages::receiver_source`).
//! - **IMU data:** KF-GINS increments; UBX ESF-RAW carries rates, sent as
//!   increment / nominal interval (`imudatarate`).
//! - **Pacing** (`--rate`): `max`, or N × the data's own time ([`super::pace`]).
//!
//! Each record's frames go out in one write (UDP: one datagram).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use super::kfgins::{GnssReader, GnssRecord, ImuReader, ImuRecord};
use super::link::{Endpoint, LinkWriter};
use super::pace::{Pacer, Rate};
use super::receiver::{
    self, EncodeError, Encoder, FixQuality, FixRecord, Format, GpsTime, ImuData, Record,
    SensorTime, TimeEvent, TimeEventKind, VelRecord,
};

/// Seconds per UBX ESF time tag tick.
pub const ESF_TICK_S: f64 = 1e-3;

/// What `railnav emit` was asked to do.
#[derive(Debug, Clone)]
pub struct EmitOptions {
    /// A survey directory (with `config.yaml`) or a config file.
    pub survey: PathBuf,
    pub format: Format,
    pub to: Endpoint,
    pub rate: Rate,
    pub clock_offset_s: f64,
    pub clock_drift_ppm: f64,
    /// IMU, GNSS, time pulses.
    pub sensors: [bool; 3],
    /// How long to wait for the peer (`tcp://`: the source listening).
    pub connect_timeout: Duration,
}

/// The sensors a format carries: NMEA has no IMU and no time pulse message.
pub fn default_sensors(f: Format) -> [bool; 3] {
    match f {
        Format::Nmea => [false, true, false],
        Format::Ubx => [true, true, true],
        Format::Novatel => [true, true, false],
    }
}

/// What was sent.
#[derive(Debug, Clone, Default)]
pub struct EmitReport {
    pub imu: u64,
    pub fixes: u64,
    pub pulses: u64,
    pub frames: u64,
    pub bytes: u64,
    pub wall_s: f64,
}

impl std::fmt::Display for EmitReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "imu {} fixes {} pulses {}: {} writes, {} bytes in {:.2} s",
            self.imu, self.fixes, self.pulses, self.frames, self.bytes, self.wall_s
        )
    }
}

/// The config file of a survey directory (or the file itself).
pub fn survey_config(survey: &Path) -> PathBuf {
    if survey.is_dir() {
        survey.join("config.yaml")
    } else {
        survey.to_path_buf()
    }
}

/// The sensor clock of the emitted IMU (module docs).
#[derive(Debug, Clone, Copy)]
pub struct SensorClock {
    pub offset_s: f64,
    pub drift: f64,
    pub t0_s: f64,
}

impl SensorClock {
    pub fn local(&self, t_s: f64) -> f64 {
        t_s + self.offset_s + self.drift * (t_s - self.t0_s)
    }
}

/// One write of [`run_observed`], reported once it returned (its last byte
/// is on the socket, or in the serial line's buffer).
#[derive(Debug, Clone, Copy)]
pub struct Sent {
    /// The data time of the write's record, continuous GPS seconds.
    pub gps_s: f64,
    /// The write carried an IMU sample (else a GNSS fix, or a pulse alone).
    pub imu: bool,
}

/// Sends the survey (module docs).
pub fn run(o: &EmitOptions) -> anyhow::Result<EmitReport> {
    run_observed(o, |_| {})
}

/// [`run`], calling `on_sent` after each write (latency benchmarks).
pub fn run_observed(o: &EmitOptions, mut on_sent: impl FnMut(Sent)) -> anyhow::Result<EmitReport> {
    let cfg = super::config::Config::load(&survey_config(&o.survey))?;
    let week = u16::try_from(cfg.gps_week)
        .map_err(|_| anyhow::anyhow!("gpsweek {} out of range", cfg.gps_week))?;
    let week_s = f64::from(week) * receiver::time::WEEK_S;
    let nominal_dt = 1.0 / cfg.imu_rate_hz;
    let mut imu = ImuReader::open_with_len(&cfg.imu_path, cfg.imu_columns)?;
    let mut gnss = GnssReader::open(&cfg.gnss_path)?;
    let in_span =
        |t: f64| t >= cfg.start_time_s - 1e-9 && cfg.end_time_s.is_none_or(|e| t <= e + 1e-9);
    let mut enc = o.format.encoder();
    let mut w = LinkWriter::open(&o.to, o.connect_timeout)?;
    let mut pacer = Pacer::new(o.rate);
    let t_wall = Instant::now();
    let mut rep = EmitReport::default();
    let mut buf = Vec::with_capacity(4096);
    let mut next_imu = next_in_span(&mut imu, |r| r.t_s, &in_span)?;
    let mut next_gnss = next_in_span(&mut gnss, |r| r.t_s, &in_span)?;
    let mut clock: Option<SensorClock> = None;
    loop {
        let imu_first = match (&next_imu, &next_gnss) {
            (None, None) => break,
            (Some(i), Some(g)) => i.t_s <= g.t_s,
            (Some(_), None) => true,
            (None, Some(_)) => false,
        };
        let t = if imu_first {
            next_imu.as_ref().map(|r| r.t_s)
        } else {
            next_gnss.as_ref().map(|r| r.t_s)
        }
        .unwrap_or_default();
        let due = pacer.due_at(t_wall.elapsed().as_secs_f64(), t);
        let wait = due - t_wall.elapsed().as_secs_f64();
        if wait > 0.0 {
            std::thread::sleep(Duration::from_secs_f64(wait));
        }
        buf.clear();
        let mut sent = Sent {
            gps_s: week_s + t,
            imu: false,
        };
        if imu_first {
            let Some(r) = next_imu.take() else { break };
            next_imu = next_in_span(&mut imu, |r| r.t_s, &in_span)?;
            let g = week_s + r.t_s;
            let c = *clock.get_or_insert(SensorClock {
                offset_s: o.clock_offset_s,
                drift: o.clock_drift_ppm * 1e-6,
                t0_s: g,
            });
            if o.sensors[2] && (r.t_s - r.t_s.round()).abs() < 1e-6 {
                let e = TimeEvent {
                    kind: TimeEventKind::TimePulse,
                    time: GpsTime {
                        week,
                        tow_s: r.t_s.round(),
                    },
                    quant_err_s: None,
                    leap_s: 0,
                };
                encode(&mut *enc, &Record::Time(e), &mut buf)?;
                rep.pulses += 1;
            }
            if o.sensors[0] {
                let rec = imu_record(o.format, &r, c.local(g), nominal_dt)?;
                encode(&mut *enc, &Record::Imu(rec), &mut buf)?;
                rep.imu += 1;
                sent.imu = true;
            }
        } else {
            let Some(r) = next_gnss.take() else { break };
            next_gnss = next_in_span(&mut gnss, |r| r.t_s, &in_span)?;
            if o.sensors[1] {
                for rec in fix_records(week, &r) {
                    encode(&mut *enc, &rec, &mut buf)?;
                }
                rep.fixes += 1;
            }
        }
        if !buf.is_empty() {
            w.write_frame(&buf)?;
            on_sent(sent);
        }
    }
    rep.frames = w.frames;
    rep.bytes = w.bytes;
    w.close()?;
    rep.wall_s = t_wall.elapsed().as_secs_f64();
    Ok(rep)
}

/// The next record of `it` inside the span: records outside it are skipped
/// unpaced, so a shortened span ends the stream at its end.
fn next_in_span<R>(
    it: &mut impl Iterator<Item = Result<R, super::kfgins::KfginsError>>,
    t_s: impl Fn(&R) -> f64,
    in_span: &impl Fn(f64) -> bool,
) -> anyhow::Result<Option<R>> {
    for r in it.by_ref() {
        let r = r?;
        if in_span(t_s(&r)) {
            return Ok(Some(r));
        }
    }
    Ok(None)
}

fn encode(enc: &mut dyn Encoder, r: &Record, out: &mut Vec<u8>) -> anyhow::Result<()> {
    match enc.encode(r, out) {
        Ok(()) => Ok(()),
        Err(e @ EncodeError::Unsupported { .. }) => Err(anyhow::anyhow!(
            "{e}: choose the sensors the format carries with --sensors (NMEA: gnss; the IMU then goes in a second stream, e.g. --format ubx --sensors imu,time)"
        )),
        Err(e) => Err(e.into()),
    }
}

/// The IMU record of KF-GINS record `r` stamped at sensor time `local_s`.
pub fn imu_record(
    f: Format,
    r: &ImuRecord,
    local_s: f64,
    nominal_dt_s: f64,
) -> anyhow::Result<receiver::ImuRecord> {
    Ok(match f {
        Format::Novatel => receiver::ImuRecord {
            sensor_time: None,
            gps_time: GpsTime::from_continuous_s(local_s),
            data: ImuData::Increments {
                dtheta_rad: r.dtheta_rad,
                dvel_m_s: r.dvel_mps,
            },
            imu_type: 0,
            status: 0,
        },
        _ => {
            let ticks = ((local_s / ESF_TICK_S).round()).rem_euclid(4_294_967_296.0) as u32;
            let k = 1.0 / nominal_dt_s;
            receiver::ImuRecord {
                sensor_time: Some(SensorTime {
                    ticks,
                    tick_s: ESF_TICK_S,
                }),
                gps_time: None,
                data: ImuData::Rates {
                    gyro_rad_s: r.dtheta_rad.map(|x| x * k),
                    accel_m_s2: r.dvel_mps.map(|x| x * k),
                },
                imu_type: 0,
                status: 0,
            }
        }
    })
}

/// The fix (and its velocity, sent first) of GNSS record `r`.
pub fn fix_records(week: u16, r: &GnssRecord) -> impl Iterator<Item = Record> {
    let time = GpsTime { week, tow_s: r.t_s };
    let vel = r.vel_ned_mps.map(|v| {
        Record::Vel(VelRecord {
            time,
            vel_ned_m_s: v,
            has_vertical: true,
            sigma_m_s: r
                .vel_std_ned_mps
                .map(|s| (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt() / 3f64.sqrt()),
        })
    });
    let [n, e, d] = r.pos_std_ned_m;
    let fix = Record::Fix(FixRecord {
        time,
        lat_deg: r.lat_rad.to_degrees(),
        lon_deg: r.lon_rad.to_degrees(),
        height_m: r.h_m,
        undulation_m: 0.0,
        sigma_neu_m: Some([n, e, d]),
        quality: FixQuality::RtkFixed,
        num_sv: 20,
    });
    vel.into_iter().chain(std::iter::once(fix))
}
