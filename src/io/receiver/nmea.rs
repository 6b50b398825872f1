//! NMEA 0183: GGA, GST, RMC, VTG, ZDA (any talker: GP, GN, GL, ...).
//!
//! NMEA carries GNSS only: no IMU message exists. `railnav emit --format
//! nmea` pairs the NMEA GNSS stream with a separate IMU stream (see
//! `docs/receivers.md`).
//!
//! Sentences are parsed by the `nmea` crate, which verifies the `*hh` XOR
//! checksum; line framing (`$` … `\n`, at most [`MAX_LINE`] bytes), resync
//! and counting are here.
//!
//! Times: NMEA gives UTC time of day; the date comes from ZDA or RMC. A GGA
//! before any date is counted in `no_record`. UTC is converted to GPS time
//! with the leap-second table. A day rollover between dated sentences (time
//! of day going back by more than 12 h) advances the date.
//!
//! A fix is GGA (position, MSL height + geoid separation = ellipsoidal
//! height, quality, satellites) with the σ of the GST of the same time (GST
//! may come before or after its GGA; the fix is held until the next sentence
//! of another type or time). RMC and VTG give a horizontal velocity
//! (`has_vertical = false`) from speed over ground and true course.

use super::time::{gps_from_utc, utc_from_gps, GpsTime};
use super::{
    Counts, Decoder, EncodeError, Encoder, FixQuality, FixRecord, Format, MsgKey, Record, Sink,
    TimeEvent, TimeEventKind, VelRecord,
};
use chrono::{Datelike, Timelike};
use nmea::sentences::FixType;
use nmea::{Error as NmeaError, ParseResult};
use std::io::Write as _;

/// Longest sentence accepted, bytes including `$` and CR LF (the standard's
/// 82, with room for receivers' extra decimals; the `nmea` crate takes 102
/// before the line end).
pub const MAX_LINE: usize = 104;

/// Knots to m/s.
pub const KNOT_M_S: f64 = 1852.0 / 3600.0;

/// NMEA byte-stream decoder.
pub struct NmeaDecoder {
    buf: Vec<u8>,
    counts: Counts,
    in_garbage: bool,
    /// Current UTC date (days since 1970-01-01) and the last time of day.
    date: Option<(i64, f64)>,
    /// A GGA waiting for its GST: its time of day, the fix, its stream
    /// offset.
    pending: Option<(f64, FixRecord, u64)>,
    /// The last GST: (time of day, σ north, east, up).
    gst: Option<(f64, [f64; 3])>,
    /// Time of the last dated sentence (for VTG, which has none).
    last_time: Option<GpsTime>,
    /// Stream offset of the sentence being decoded.
    frame_at: u64,
}

impl Default for NmeaDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl NmeaDecoder {
    pub fn new() -> Self {
        NmeaDecoder {
            buf: Vec::with_capacity(4 * MAX_LINE),
            counts: Counts::default(),
            in_garbage: false,
            date: None,
            pending: None,
            gst: None,
            last_time: None,
            frame_at: 0,
        }
    }

    fn skip(&mut self, n: usize) {
        self.counts.skipped_bytes += n as u64;
        if !self.in_garbage {
            self.in_garbage = true;
            self.counts.resyncs += 1;
        }
    }

    fn emit(&mut self, r: Record, sink: &mut Sink<'_>) {
        self.emit_at(r, self.frame_at, sink);
    }

    fn emit_at(&mut self, r: Record, at: u64, sink: &mut Sink<'_>) {
        if super::plausible(&r) {
            self.counts.records += 1;
            sink(&r, at);
        } else {
            self.counts.malformed += 1;
        }
    }

    fn flush_pending(&mut self, sink: &mut Sink<'_>) {
        if let Some((_, f, at)) = self.pending.take() {
            self.emit_at(Record::Fix(f), at, sink);
        }
    }

    fn run(&mut self, sink: &mut Sink<'_>) -> usize {
        let buf = std::mem::take(&mut self.buf);
        // Every byte pushed is counted, and the buffer holds the last ones.
        let base = self.counts.bytes - buf.len() as u64;
        let mut pos = 0;
        while pos < buf.len() {
            let rest = &buf[pos..];
            if rest[0] != b'$' {
                // Line ends between sentences are not garbage.
                let n = rest.iter().position(|&b| b == b'$').unwrap_or(rest.len());
                let junk = rest[..n]
                    .iter()
                    .filter(|&&b| b != b'\r' && b != b'\n')
                    .count();
                if junk > 0 {
                    self.skip(junk);
                }
                // Line ends between frames belong to the framing.
                self.counts.frame_bytes += (n - junk) as u64;
                pos += n;
                continue;
            }
            let window = &rest[..rest.len().min(MAX_LINE)];
            let Some(end) = window.iter().position(|&b| b == b'\n') else {
                if rest.len() >= MAX_LINE {
                    // No line end within the longest sentence: not a sentence.
                    self.skip(1);
                    pos += 1;
                    continue;
                }
                break;
            };
            // A `$` inside the line means this one was cut: resync there.
            if let Some(d) = window[1..end].iter().position(|&b| b == b'$') {
                self.skip(d + 1);
                pos += d + 1;
                continue;
            }
            let mut line = &rest[..end];
            if line.last() == Some(&b'\r') {
                line = &line[..line.len() - 1];
            }
            self.frame_at = base + pos as u64;
            self.sentence(line, end + 1, sink);
            pos += end + 1;
        }
        self.buf = buf;
        pos
    }

    /// One sentence without its line end; `taken` is its length with it.
    fn sentence(&mut self, line: &[u8], taken: usize, sink: &mut Sink<'_>) {
        let key = MsgKey::new(line.get(1..6).unwrap_or(b"?"));
        match nmea::parse_bytes(line) {
            Ok(r) => {
                self.in_garbage = false;
                self.counts.frames += 1;
                self.counts.frame_bytes += taken as u64;
                if self.decoded(r, sink) {
                    self.counts.decoded.add(key);
                } else {
                    self.counts.malformed += 1;
                }
            }
            Err(NmeaError::ChecksumMismatch { .. }) => {
                self.counts.bad_checksum += 1;
                self.skip(taken);
            }
            Err(
                NmeaError::DisabledSentence | NmeaError::Unsupported(_) | NmeaError::Unknown(_),
            ) => {
                // A well-formed sentence of a type not decoded here; the crate
                // checks its checksum only for types it knows, so check it.
                if xor_checksum_ok(line) {
                    self.in_garbage = false;
                    self.counts.frames += 1;
                    self.counts.frame_bytes += taken as u64;
                    self.counts.unknown.add(key);
                } else {
                    self.counts.bad_checksum += 1;
                    self.skip(taken);
                }
            }
            Err(_) => {
                if xor_checksum_ok(line) {
                    self.counts.frames += 1;
                    self.counts.frame_bytes += taken as u64;
                    self.counts.malformed += 1;
                } else {
                    self.skip(taken);
                }
            }
        }
    }

    /// GPS time of a UTC time of day on the current date (advancing the
    /// date at midnight).
    fn dated(&mut self, sod: f64) -> Option<GpsTime> {
        let (mut day, last) = self.date?;
        if sod < last - 43_200.0 {
            day += 1;
        }
        self.date = Some((day, sod));
        let (y, m, d) = super::time::civil_from_days(day);
        let t = gps_from_utc(y, m, d, sod).map(|(g, _)| g);
        self.last_time = t.or(self.last_time);
        t
    }

    fn decoded(&mut self, r: ParseResult, sink: &mut Sink<'_>) -> bool {
        match r {
            ParseResult::ZDA(z) => {
                self.flush_pending(sink);
                let (Some(t), Some(day), Some(month), Some(year)) =
                    (z.utc_time, z.day, z.month, z.year)
                else {
                    self.counts.no_record += 1;
                    return true;
                };
                if !(1..=12).contains(&month) || !(1..=31).contains(&day) {
                    return false;
                }
                let sod = seconds_of_day(&t);
                let days = super::time::days_from_civil(year as i64, month as u32, day as u32);
                self.date = Some((days, sod));
                let Some((g, leap)) = gps_from_utc(year as i64, month as u32, day as u32, sod)
                else {
                    return false;
                };
                self.last_time = Some(g);
                let e = TimeEvent {
                    kind: TimeEventKind::UtcTime,
                    time: g,
                    quant_err_s: None,
                    leap_s: leap,
                };
                self.emit(Record::Time(e), sink);
                true
            }
            ParseResult::GGA(g) => {
                self.flush_pending(sink);
                let (Some(t), Some(fix_type)) = (g.fix_time, g.fix_type) else {
                    self.counts.no_record += 1;
                    return true;
                };
                let quality = match fix_type {
                    FixType::Invalid => FixQuality::NoFix,
                    FixType::Gps | FixType::Pps => FixQuality::Single,
                    FixType::DGps => FixQuality::Dgnss,
                    FixType::Rtk => FixQuality::RtkFixed,
                    FixType::FloatRtk => FixQuality::RtkFloat,
                    FixType::Estimated => FixQuality::DeadReckoning,
                    FixType::Manual | FixType::Simulation => FixQuality::Other,
                };
                let (Some(lat), Some(lon), Some(alt)) = (g.latitude, g.longitude, g.altitude)
                else {
                    self.counts.no_record += 1;
                    return true;
                };
                if quality == FixQuality::NoFix {
                    self.counts.no_record += 1;
                    return true;
                }
                let sod = seconds_of_day(&t);
                let Some(time) = self.dated(sod) else {
                    self.counts.no_record += 1;
                    return true;
                };
                let und = g.geoid_separation.unwrap_or(0.0) as f64;
                let sigma = self.gst.filter(|&(s, _)| s == sod).map(|(_, sig)| sig);
                let fix = FixRecord {
                    time,
                    lat_deg: lat,
                    lon_deg: lon,
                    height_m: alt as f64 + und,
                    undulation_m: und,
                    sigma_neu_m: sigma,
                    quality,
                    num_sv: g.fix_satellites.unwrap_or(0).min(255) as u8,
                };
                if sigma.is_some() {
                    self.emit(Record::Fix(fix), sink);
                } else {
                    self.pending = Some((sod, fix, self.frame_at));
                }
                true
            }
            ParseResult::GST(s) => {
                let (Some(t), Some(la), Some(lo), Some(al)) =
                    (s.time, s.lat_sd, s.long_sd, s.alt_sd)
                else {
                    self.flush_pending(sink);
                    self.counts.no_record += 1;
                    return true;
                };
                let sod = seconds_of_day(&t);
                let sig = [la as f64, lo as f64, al as f64];
                match self.pending.take() {
                    Some((ps, mut f, at)) if ps == sod => {
                        f.sigma_neu_m = Some(sig);
                        self.emit_at(Record::Fix(f), at, sink);
                    }
                    other => {
                        self.pending = other;
                        self.flush_pending(sink);
                        self.gst = Some((sod, sig));
                    }
                }
                true
            }
            ParseResult::RMC(r) => {
                self.flush_pending(sink);
                if let Some(d) = r.fix_date {
                    let days = super::time::days_from_civil(d.year() as i64, d.month(), d.day());
                    let sod = r.fix_time.map_or(0.0, |t| seconds_of_day(&t));
                    self.date = Some((days, sod));
                }
                let (Some(t), Some(sog), Some(cog)) =
                    (r.fix_time, r.speed_over_ground, r.true_course)
                else {
                    self.counts.no_record += 1;
                    return true;
                };
                if r.status_of_fix == nmea::sentences::rmc::RmcStatusOfFix::Invalid {
                    self.counts.no_record += 1;
                    return true;
                }
                let Some(time) = self.dated(seconds_of_day(&t)) else {
                    self.counts.no_record += 1;
                    return true;
                };
                self.emit(Record::Vel(horizontal_vel(time, sog, cog)), sink);
                true
            }
            ParseResult::VTG(v) => {
                let pending_time = self.pending.as_ref().map(|(_, f, _)| f.time);
                self.flush_pending(sink);
                let (Some(sog), Some(cog), Some(time)) = (
                    v.speed_over_ground,
                    v.true_course,
                    pending_time.or(self.last_time),
                ) else {
                    self.counts.no_record += 1;
                    return true;
                };
                self.emit(Record::Vel(horizontal_vel(time, sog, cog)), sink);
                true
            }
            _ => false,
        }
    }
}

fn seconds_of_day(t: &chrono::NaiveTime) -> f64 {
    t.num_seconds_from_midnight() as f64 + t.nanosecond() as f64 * 1e-9
}

fn horizontal_vel(time: GpsTime, sog_knots: f32, cog_deg: f32) -> VelRecord {
    let v = sog_knots as f64 * KNOT_M_S;
    let c = (cog_deg as f64).to_radians();
    VelRecord {
        time,
        vel_ned_m_s: [v * c.cos(), v * c.sin(), 0.0],
        has_vertical: false,
        sigma_m_s: None,
    }
}

/// XOR of the bytes between `$` and `*`.
pub fn xor_checksum(body: &[u8]) -> u8 {
    body.iter().fold(0, |a, &b| a ^ b)
}

fn xor_checksum_ok(line: &[u8]) -> bool {
    let Some(star) = line.iter().rposition(|&b| b == b'*') else {
        return false;
    };
    let hex = &line[star + 1..];
    let Ok(s) = std::str::from_utf8(hex) else {
        return false;
    };
    line.len() > 1
        && hex.len() == 2
        && u8::from_str_radix(s, 16).is_ok_and(|c| c == xor_checksum(&line[1..star]))
}

impl Decoder for NmeaDecoder {
    fn push(&mut self, bytes: &[u8], sink: &mut Sink<'_>) {
        self.counts.bytes += bytes.len() as u64;
        self.buf.extend_from_slice(bytes);
        let used = self.run(sink);
        self.buf.drain(..used);
    }

    fn finish(&mut self, sink: &mut Sink<'_>) {
        // A last sentence without its line end is still a sentence if its
        // checksum holds; otherwise it is truncated.
        if !self.buf.is_empty() {
            self.frame_at = self.counts.bytes - self.buf.len() as u64;
            let line = std::mem::take(&mut self.buf);
            let trimmed: &[u8] = if line.last() == Some(&b'\r') {
                &line[..line.len() - 1]
            } else {
                &line
            };
            if trimmed.first() == Some(&b'$') && xor_checksum_ok(trimmed) {
                self.sentence(trimmed, line.len(), sink);
            } else {
                self.counts.truncated += 1;
                self.counts.skipped_bytes += line.len() as u64;
            }
        }
        self.flush_pending(sink);
    }

    fn counts(&self) -> &Counts {
        &self.counts
    }

    fn format(&self) -> Format {
        Format::Nmea
    }
}

/// Encoder: Fix → ZDA (first fix and on each new UTC day), GGA and GST;
/// Vel → VTG; Time(UtcTime) → ZDA. IMU records are refused: NMEA has no IMU
/// message. Talker `GN`.
///
/// Decimals written (the quantization, half of it is the largest error):
/// time 0.001 s; latitude/longitude 10⁻⁷ arc-minute (≈ 0.19 mm); height and
/// geoid separation 0.1 mm; σ 1 mm; speed 0.001 knot; course 0.01°.
#[derive(Default)]
pub struct NmeaEncoder {
    /// The UTC day of the last ZDA written.
    day: Option<(i64, u32, u32)>,
    line: Vec<u8>,
}

impl NmeaEncoder {
    fn sentence(&mut self, out: &mut Vec<u8>) {
        let cs = xor_checksum(&self.line[1..]);
        out.extend_from_slice(&self.line);
        let _ = write!(out, "*{cs:02X}\r\n");
        self.line.clear();
    }

    fn zda(&mut self, t: GpsTime, out: &mut Vec<u8>) {
        let ((y, m, d, sod), _) = utc_from_gps(t);
        self.day = Some((y, m, d));
        self.line.clear();
        let _ = write!(
            self.line,
            "$GNZDA,{},{:02},{:02},{:04},00,00",
            hms(sod),
            d,
            m,
            y
        );
        self.sentence(out);
    }
}

/// `hhmmss.sss` of seconds of day (rounded to the ms first, so 59.9996 s
/// does not print as 60.000).
fn hms(sod: f64) -> String {
    let ms = (sod * 1000.0).round() as i64;
    let (h, rem) = (ms / 3_600_000, ms % 3_600_000);
    let (m, rem) = (rem / 60_000, rem % 60_000);
    format!("{:02}{:02}{:02}.{:03}", h, m, rem / 1000, rem % 1000)
}

/// `ddmm.mmmmmmm,N` (or `dddmm...,E` with `deg_digits = 3`).
fn angle(x: f64, deg_digits: usize, pos: char, neg: char) -> String {
    let hemi = if x < 0.0 { neg } else { pos };
    // Round in units of 10⁻⁷ arc-minute, then split.
    let units = (x.abs() * 60.0 * 1e7).round() as u64;
    let deg = units / (60 * 10_000_000);
    let min_units = units % (60 * 10_000_000);
    format!(
        "{:0w$}{:02}.{:07},{}",
        deg,
        min_units / 10_000_000,
        min_units % 10_000_000,
        hemi,
        w = deg_digits
    )
}

impl Encoder for NmeaEncoder {
    fn encode(&mut self, record: &Record, out: &mut Vec<u8>) -> Result<(), EncodeError> {
        match record {
            Record::Fix(f) => {
                if !(-90.0..=90.0).contains(&f.lat_deg) || !(-180.0..=180.0).contains(&f.lon_deg) {
                    return Err(EncodeError::OutOfRange {
                        format: Format::Nmea,
                        what: "latitude/longitude",
                    });
                }
                let ((y, m, d, sod), _) = utc_from_gps(f.time);
                if self.day != Some((y, m, d)) {
                    self.zda(f.time, out);
                }
                let q = match f.quality {
                    FixQuality::NoFix => 0,
                    FixQuality::Single => 1,
                    FixQuality::Dgnss => 2,
                    FixQuality::RtkFixed => 4,
                    FixQuality::RtkFloat => 5,
                    FixQuality::DeadReckoning => 6,
                    FixQuality::Other => 7,
                };
                let t = hms(sod);
                let _ = write!(
                    self.line,
                    "$GNGGA,{t},{},{},{q},{:02},1.0,{:.4},M,{:.4},M,,",
                    angle(f.lat_deg, 2, 'N', 'S'),
                    angle(f.lon_deg, 3, 'E', 'W'),
                    f.num_sv,
                    f.height_m - f.undulation_m,
                    f.undulation_m
                );
                self.sentence(out);
                if let Some([n, e, u]) = f.sigma_neu_m {
                    let rms = ((n * n + e * e + u * u) / 3.0).sqrt();
                    let _ = write!(
                        self.line,
                        "$GNGST,{t},{rms:.3},{:.3},{:.3},0.0,{n:.3},{e:.3},{u:.3}",
                        n.max(e),
                        n.min(e)
                    );
                    self.sentence(out);
                }
                Ok(())
            }
            Record::Vel(v) => {
                let [n, e, _] = v.vel_ned_m_s;
                let sog = (n * n + e * e).sqrt() / KNOT_M_S;
                let cog = e.atan2(n).to_degrees().rem_euclid(360.0);
                let _ = write!(
                    self.line,
                    "$GNVTG,{cog:.2},T,,M,{sog:.3},N,{:.3},K,A",
                    sog * 1.852
                );
                self.sentence(out);
                Ok(())
            }
            Record::Time(e) if e.kind == TimeEventKind::UtcTime => {
                self.zda(e.time, out);
                Ok(())
            }
            other => Err(EncodeError::Unsupported {
                format: Format::Nmea,
                kind: other.kind(),
            }),
        }
    }

    fn format(&self) -> Format {
        Format::Nmea
    }
}
