//! u-blox UBX: NAV-PVT, NAV-COV, TIM-TP, ESF-RAW, ESF-MEAS.
//!
//! Frame: `B5 62 class id len(u16 LE) payload ck_a ck_b`, the 8-bit Fletcher
//! checksum over class..payload. The framing is ours (the `ublox` crate's
//! stream parser skips garbage without telling); NAV-PVT, NAV-COV and TIM-TP
//! payloads are parsed by the `ublox` crate (protocol 27 packet set).
//!
//! ESF-RAW and ESF-MEAS data blocks are decoded here: the u-blox interface
//! description gives the gyro and accelerometer data fields as 24-bit two's
//! complement (`I24`), gyro in 2⁻¹² deg/s, accelerometer in 2⁻¹⁰ m/s². The
//! `ublox` crate 0.10 reads bit 23 of every block as a direction bit (which it
//! is only for wheel ticks and speed), so it gets negative rates wrong; the
//! test `esf_blocks_are_i24_twos_complement` pins the difference.
//!
//! An IMU record is emitted when all six axes of one sensor time tag have
//! arrived; temperature blocks are ignored; a time tag whose axes are
//! incomplete when the next tag starts is counted in `no_record`.

use super::time::{gps_from_utc, utc_from_gps, GpsTime, WEEK_S};
use super::{
    Counts, CovRecord, Decoder, EncodeError, Encoder, FixQuality, FixRecord, Format, ImuData,
    ImuRecord, MsgKey, Record, SensorTime, Sink, TimeEvent, TimeEventKind, VelRecord,
};
use ublox::proto27::{PacketRef, Proto27};
use ublox::UbxProtocol;

pub const SYNC1: u8 = 0xB5;
pub const SYNC2: u8 = 0x62;
/// Longest payload accepted; a longer length field is a false sync.
pub const MAX_PAYLOAD: usize = 8192;

pub const NAV_PVT: (u8, u8) = (0x01, 0x07);
pub const NAV_COV: (u8, u8) = (0x01, 0x36);
pub const TIM_TP: (u8, u8) = (0x0D, 0x01);
pub const ESF_MEAS: (u8, u8) = (0x10, 0x02);
pub const ESF_RAW: (u8, u8) = (0x10, 0x03);

/// Gyro data field LSB, deg/s.
pub const GYRO_LSB_DEG_S: f64 = 1.0 / 4096.0;
/// Accelerometer data field LSB, m/s².
pub const ACCEL_LSB_M_S2: f64 = 1.0 / 1024.0;

/// ESF data types (u-blox "sensor data types").
pub mod esf_type {
    pub const GYRO_Z: u8 = 5;
    pub const GYRO_TEMP: u8 = 12;
    pub const GYRO_Y: u8 = 13;
    pub const GYRO_X: u8 = 14;
    pub const ACC_X: u8 = 16;
    pub const ACC_Y: u8 = 17;
    pub const ACC_Z: u8 = 18;
}

/// The name of the message types decoded here.
pub fn message_name(class: u8, id: u8) -> Option<&'static str> {
    Some(match (class, id) {
        NAV_PVT => "NAV-PVT",
        NAV_COV => "NAV-COV",
        TIM_TP => "TIM-TP",
        ESF_MEAS => "ESF-MEAS",
        ESF_RAW => "ESF-RAW",
        _ => return None,
    })
}

/// 8-bit Fletcher checksum over `data` (class..payload).
pub fn checksum(data: &[u8]) -> (u8, u8) {
    let (mut a, mut b) = (0u8, 0u8);
    for &x in data {
        a = a.wrapping_add(x);
        b = b.wrapping_add(a);
    }
    (a, b)
}

/// Decoder options.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UbxOptions {
    /// Seconds per tick of ESF sensor time tags. ESF-MEAS time tags are in
    /// ms; the interface description states no unit for ESF-RAW's `sTtag`,
    /// and ms is taken for it too unless set.
    pub esf_tick_s: f64,
}

impl Default for UbxOptions {
    fn default() -> Self {
        UbxOptions { esf_tick_s: 1e-3 }
    }
}

/// Six axes of one time tag being gathered.
#[derive(Clone, Copy, Default)]
struct ImuGather {
    tag: u32,
    /// Stream offset of the frame of the first axis.
    at: u64,
    mask: u8,
    gyro_deg_s: [f64; 3],
    accel_m_s2: [f64; 3],
}

/// UBX byte-stream decoder.
pub struct UbxDecoder {
    opts: UbxOptions,
    buf: Vec<u8>,
    counts: Counts,
    in_garbage: bool,
    gather: Option<ImuGather>,
    /// Week of the last NAV-PVT or TIM-TP, for messages with a time of week
    /// only (NAV-COV).
    week: Option<u16>,
    /// Stream offset of the frame being decoded.
    frame_at: u64,
}

impl UbxDecoder {
    pub fn new(opts: UbxOptions) -> Self {
        UbxDecoder {
            opts,
            buf: Vec::with_capacity(2 * (MAX_PAYLOAD + 8)),
            counts: Counts::default(),
            in_garbage: false,
            gather: None,
            week: None,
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

    /// Frames in `buf` from the start; returns how many bytes were consumed.
    fn run(&mut self, sink: &mut Sink<'_>) -> usize {
        let mut pos = 0;
        let buf = std::mem::take(&mut self.buf);
        // Every byte pushed is counted, and the buffer holds the last ones.
        let base = self.counts.bytes - buf.len() as u64;
        loop {
            let rest = &buf[pos..];
            if rest.is_empty() {
                break;
            }
            if rest[0] != SYNC1 {
                let n = rest.iter().position(|&b| b == SYNC1).unwrap_or(rest.len());
                self.skip(n);
                pos += n;
                continue;
            }
            if rest.len() < 2 {
                break;
            }
            if rest[1] != SYNC2 {
                self.skip(1);
                pos += 1;
                continue;
            }
            if rest.len() < 6 {
                break;
            }
            let len = u16::from_le_bytes([rest[4], rest[5]]) as usize;
            if len > MAX_PAYLOAD {
                self.skip(1);
                pos += 1;
                continue;
            }
            let total = 8 + len;
            if rest.len() < total {
                break;
            }
            let (a, b) = checksum(&rest[2..6 + len]);
            if (a, b) != (rest[6 + len], rest[7 + len]) {
                self.counts.bad_checksum += 1;
                self.skip(1);
                pos += 1;
                continue;
            }
            self.in_garbage = false;
            self.counts.frames += 1;
            self.counts.frame_bytes += total as u64;
            self.frame_at = base + pos as u64;
            self.frame(rest[2], rest[3], &rest[6..6 + len], sink);
            pos += total;
        }
        self.buf = buf;
        pos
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

    fn frame(&mut self, class: u8, id: u8, payload: &[u8], sink: &mut Sink<'_>) {
        let Some(name) = message_name(class, id) else {
            self.counts.unknown.add(MsgKey::ubx_ids(class, id));
            return;
        };
        let ok = match (class, id) {
            ESF_RAW => self.esf_raw(payload, sink),
            ESF_MEAS => self.esf_meas(payload, sink),
            _ => match Proto27::match_packet(class, id, payload) {
                Ok(PacketRef::NavPvt(p)) => self.nav_pvt(&p, sink),
                Ok(PacketRef::NavCov(p)) => self.nav_cov(&p, sink),
                Ok(PacketRef::TimTp(p)) => self.tim_tp(&p, sink),
                _ => false,
            },
        };
        if ok {
            self.counts.decoded.add(MsgKey::new(name.as_bytes()));
        } else {
            self.counts.malformed += 1;
        }
    }

    fn nav_pvt(
        &mut self,
        p: &ublox::packets::nav_pvt::proto27::NavPvtRef<'_>,
        sink: &mut Sink<'_>,
    ) -> bool {
        let tow_s = p.itow() as f64 * 1e-3;
        if tow_s >= WEEK_S {
            return false;
        }
        // NAV-PVT has no week number: take it from the UTC date and time.
        let valid = p.valid().bits();
        let week = if valid & 0x03 == 0x03 {
            let sod = p.hour() as f64 * 3600.0
                + p.min() as f64 * 60.0
                + p.sec() as f64
                + p.nanosec() as f64 * 1e-9;
            match gps_from_utc(p.year() as i64, p.month() as u32, p.day() as u32, sod) {
                Some((g, _)) if (1..=12).contains(&p.month()) && (1..=31).contains(&p.day()) => {
                    let w = ((g.continuous_s() - tow_s) / WEEK_S).round();
                    if !(0.0..=u16::MAX as f64).contains(&w) {
                        return false;
                    }
                    Some(w as u16)
                }
                _ => return false,
            }
        } else {
            self.week
        };
        let Some(week) = week else {
            self.counts.no_record += 1;
            return true;
        };
        self.week = Some(week);
        let time = GpsTime { week, tow_s };
        let flags = p.flags().bits();
        let quality = match (p.fix_type() as u8, flags & 0x01 != 0) {
            (_, false) => FixQuality::NoFix,
            (1, _) => FixQuality::DeadReckoning,
            (2..=4, _) => match flags >> 6 {
                1 => FixQuality::RtkFloat,
                2 => FixQuality::RtkFixed,
                _ if flags & 0x02 != 0 => FixQuality::Dgnss,
                _ => FixQuality::Single,
            },
            _ => FixQuality::Other,
        };
        if quality == FixQuality::NoFix {
            self.counts.no_record += 1;
            return true;
        }
        let h = p.height_above_ellipsoid();
        let fix = FixRecord {
            time,
            lat_deg: p.latitude(),
            lon_deg: p.longitude(),
            height_m: h,
            undulation_m: h - p.height_msl(),
            sigma_neu_m: Some([
                p.horizontal_accuracy() / std::f64::consts::SQRT_2,
                p.horizontal_accuracy() / std::f64::consts::SQRT_2,
                p.vertical_accuracy(),
            ]),
            quality,
            num_sv: p.num_satellites(),
        };
        self.emit(Record::Fix(fix), sink);
        // railnav's encoder marks "no velocity" with sAcc = 2³²−1 mm/s.
        let s_acc = p.speed_accuracy();
        if s_acc < u32::MAX as f64 * 1e-3 {
            let vel = VelRecord {
                time,
                vel_ned_m_s: [p.vel_north(), p.vel_east(), p.vel_down()],
                has_vertical: true,
                sigma_m_s: Some(s_acc),
            };
            self.emit(Record::Vel(vel), sink);
        }
        true
    }

    fn nav_cov(&mut self, p: &ublox::packets::nav_cov::NavCovRef<'_>, sink: &mut Sink<'_>) -> bool {
        let Some(week) = self.week else {
            self.counts.no_record += 1;
            return true;
        };
        let f = |x: f32| x as f64;
        let pos = (p.pos_cov_valid() != 0).then(|| {
            [
                f(p.pos_cov_nn()),
                f(p.pos_cov_ne()),
                f(p.pos_cov_nd()),
                f(p.pos_cov_ee()),
                f(p.pos_cov_ed()),
                f(p.pos_cov_dd()),
            ]
        });
        let vel = (p.vel_cov_valid() != 0).then(|| {
            [
                f(p.vel_cov_nn()),
                f(p.vel_cov_ne()),
                f(p.vel_cov_nd()),
                f(p.vel_cov_ee()),
                f(p.vel_cov_ed()),
                f(p.vel_cov_dd()),
            ]
        });
        let tow_s = p.itow() as f64 * 1e-3;
        if tow_s >= WEEK_S {
            return false;
        }
        let r = CovRecord {
            time: GpsTime { week, tow_s },
            pos_ned_m2: pos,
            vel_ned_m2_s2: vel,
        };
        self.emit(Record::Cov(r), sink);
        true
    }

    fn tim_tp(&mut self, p: &ublox::packets::tim_tp::TimTpRef<'_>, sink: &mut Sink<'_>) -> bool {
        let tow_s = p.tow_ms() as f64 * 1e-3 + p.tow_sub_ms() as f64 * 1e-3 / 4_294_967_296.0;
        if tow_s >= WEEK_S {
            return false;
        }
        let flags = p.flags();
        if flags.time_base() != ublox::packets::tim_tp::TimTpTimeBase::Gnss {
            // A UTC-based pulse time needs the leap seconds of that week;
            // railnav takes GNSS-based pulses only.
            self.counts.no_record += 1;
            return true;
        }
        self.week = Some(p.week());
        let e = TimeEvent {
            kind: TimeEventKind::TimePulse,
            time: GpsTime {
                week: p.week(),
                tow_s,
            },
            quant_err_s: flags.q_err_valid().then(|| p.q_err() as f64 * 1e-12),
            leap_s: 0,
        };
        self.emit(Record::Time(e), sink);
        true
    }

    fn esf_block(&mut self, word: u32, tag: u32, sink: &mut Sink<'_>) {
        let kind = (word >> 24) as u8 & 0x3F;
        let value = i24(word);
        let (slot, is_gyro) = match kind {
            esf_type::GYRO_X => (0, true),
            esf_type::GYRO_Y => (1, true),
            esf_type::GYRO_Z => (2, true),
            esf_type::ACC_X => (0, false),
            esf_type::ACC_Y => (1, false),
            esf_type::ACC_Z => (2, false),
            _ => return,
        };
        let g = match &mut self.gather {
            Some(g) if g.tag == tag => g,
            other => {
                if other.is_some() {
                    // A new tag before the old one had all six axes.
                    self.counts.no_record += 1;
                }
                *other = Some(ImuGather {
                    tag,
                    at: self.frame_at,
                    ..ImuGather::default()
                });
                other.as_mut().expect("just set")
            }
        };
        if is_gyro {
            g.gyro_deg_s[slot] = value as f64 * GYRO_LSB_DEG_S;
            g.mask |= 1 << slot;
        } else {
            g.accel_m_s2[slot] = value as f64 * ACCEL_LSB_M_S2;
            g.mask |= 8 << slot;
        }
        if g.mask == 0x3F {
            let g = self.gather.take().expect("gathering");
            let r = ImuRecord {
                sensor_time: Some(SensorTime {
                    ticks: g.tag,
                    tick_s: self.opts.esf_tick_s,
                }),
                gps_time: None,
                data: ImuData::Rates {
                    gyro_rad_s: g.gyro_deg_s.map(f64::to_radians),
                    accel_m_s2: g.accel_m_s2,
                },
                imu_type: 0,
                status: 0,
            };
            self.emit_at(Record::Imu(r), g.at, sink);
        }
    }

    fn esf_raw(&mut self, payload: &[u8], sink: &mut Sink<'_>) -> bool {
        if payload.len() < 4 || !(payload.len() - 4).is_multiple_of(8) {
            return false;
        }
        for b in payload[4..].chunks_exact(8) {
            let word = u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
            let tag = u32::from_le_bytes([b[4], b[5], b[6], b[7]]);
            self.esf_block(word, tag, sink);
        }
        true
    }

    fn esf_meas(&mut self, payload: &[u8], sink: &mut Sink<'_>) -> bool {
        if payload.len() < 8 {
            return false;
        }
        let tag = u32::from_le_bytes([payload[0], payload[1], payload[2], payload[3]]);
        let flags = u16::from_le_bytes([payload[4], payload[5]]);
        let n = (flags >> 11) as usize;
        let calib = flags & 0x08 != 0;
        if payload.len() != 8 + 4 * n + if calib { 4 } else { 0 } {
            return false;
        }
        for b in payload[8..8 + 4 * n].chunks_exact(4) {
            self.esf_block(u32::from_le_bytes([b[0], b[1], b[2], b[3]]), tag, sink);
        }
        true
    }
}

/// The low 24 bits of `word` as two's complement.
pub fn i24(word: u32) -> i32 {
    ((word << 8) as i32) >> 8
}

impl Decoder for UbxDecoder {
    fn push(&mut self, bytes: &[u8], sink: &mut Sink<'_>) {
        self.counts.bytes += bytes.len() as u64;
        self.buf.extend_from_slice(bytes);
        let used = self.run(sink);
        self.buf.drain(..used);
    }

    fn finish(&mut self, sink: &mut Sink<'_>) {
        // What is left starts with an incomplete frame candidate (perhaps a
        // false sync with a long length): drop its first byte and rescan, so
        // frames behind it are still decoded.
        if !self.buf.is_empty() {
            self.counts.truncated += 1;
        }
        while !self.buf.is_empty() {
            self.skip(1);
            self.buf.drain(..1);
            let used = self.run(sink);
            self.buf.drain(..used);
        }
        if self.gather.take().is_some() {
            self.counts.no_record += 1;
        }
    }

    fn counts(&self) -> &Counts {
        &self.counts
    }

    fn format(&self) -> Format {
        Format::Ubx
    }
}

/// One UBX frame of `payload` appended to `out`.
pub fn write_frame(out: &mut Vec<u8>, class: u8, id: u8, payload: &[u8]) {
    let start = out.len();
    out.extend_from_slice(&[SYNC1, SYNC2, class, id]);
    out.extend_from_slice(&(payload.len() as u16).to_le_bytes());
    out.extend_from_slice(payload);
    let (a, b) = checksum(&out[start + 2..]);
    out.extend_from_slice(&[a, b]);
}

/// Encoder: Fix (+ the Vel of the same time, sent before it) → NAV-PVT,
/// Cov → NAV-COV, Time(TimePulse) → TIM-TP, Imu(Rates) → ESF-RAW with the
/// six axes of one sample. A velocity is held until the fix of its time; a
/// fix without one carries sAcc = 2³²−1 mm/s ("no velocity").
#[derive(Default)]
pub struct UbxEncoder {
    vel: Option<VelRecord>,
    payload: Vec<u8>,
}

/// `x / lsb` rounded, if it fits in `lo..=hi`.
fn quantize(x: f64, lsb: f64, lo: f64, hi: f64, what: &'static str) -> Result<i64, EncodeError> {
    let q = (x / lsb).round();
    if q.is_finite() && (lo..=hi).contains(&q) {
        Ok(q as i64)
    } else {
        Err(EncodeError::OutOfRange {
            format: Format::Ubx,
            what,
        })
    }
}

const I32: (f64, f64) = (i32::MIN as f64, i32::MAX as f64);
const U32: (f64, f64) = (0.0, u32::MAX as f64);
const I24: (f64, f64) = (-8_388_608.0, 8_388_607.0);

impl UbxEncoder {
    fn nav_pvt(&mut self, f: &FixRecord, out: &mut Vec<u8>) -> Result<(), EncodeError> {
        let p = &mut self.payload;
        p.clear();
        let itow = quantize(f.time.tow_s, 1e-3, 0.0, 604_799_999.0, "time of week")?;
        let ((y, mo, d, sod), _) = utc_from_gps(f.time);
        let sec_whole = sod.floor();
        let nano = ((sod - sec_whole) * 1e9).round() as i32;
        let s = sec_whole as u32;
        p.extend_from_slice(&(itow as u32).to_le_bytes());
        p.extend_from_slice(&(y as u16).to_le_bytes());
        p.extend_from_slice(&[mo as u8, d as u8, (s / 3600) as u8, (s / 60 % 60) as u8]);
        p.extend_from_slice(&[(s % 60) as u8, 0x07]);
        p.extend_from_slice(&50u32.to_le_bytes()); // tAcc, ns
        p.extend_from_slice(&nano.to_le_bytes());
        let (fix_type, flags) = match f.quality {
            FixQuality::NoFix => (0u8, 0u8),
            FixQuality::DeadReckoning => (1, 0x01),
            FixQuality::Single | FixQuality::Other => (3, 0x01),
            FixQuality::Dgnss => (3, 0x03),
            FixQuality::RtkFloat => (3, 0x43),
            FixQuality::RtkFixed => (3, 0x83),
        };
        p.extend_from_slice(&[fix_type, flags, 0xE0, f.num_sv]);
        let deg = |x: f64, w| quantize(x, 1e-7, I32.0, I32.1, w).map(|v| v as i32);
        let mm = |x: f64, w| quantize(x, 1e-3, I32.0, I32.1, w).map(|v| v as i32);
        let umm = |x: f64, w| quantize(x, 1e-3, U32.0, U32.1, w).map(|v| v as u32);
        p.extend_from_slice(&deg(f.lon_deg, "longitude")?.to_le_bytes());
        p.extend_from_slice(&deg(f.lat_deg, "latitude")?.to_le_bytes());
        p.extend_from_slice(&mm(f.height_m, "height")?.to_le_bytes());
        p.extend_from_slice(&mm(f.height_m - f.undulation_m, "height MSL")?.to_le_bytes());
        let [sn, se, su] = f.sigma_neu_m.unwrap_or([99.0, 99.0, 99.0]);
        let h_acc = (sn * sn + se * se).sqrt();
        p.extend_from_slice(&umm(h_acc, "hAcc")?.to_le_bytes());
        p.extend_from_slice(&umm(su, "vAcc")?.to_le_bytes());
        let vel = self.vel.take().filter(|v| v.time == f.time);
        let v = vel.map_or([0.0; 3], |v| v.vel_ned_m_s);
        for (x, w) in v.iter().zip(["velN", "velE", "velD"]) {
            p.extend_from_slice(&mm(*x, w)?.to_le_bytes());
        }
        let g_speed = (v[0] * v[0] + v[1] * v[1]).sqrt();
        p.extend_from_slice(&mm(g_speed, "gSpeed")?.to_le_bytes());
        let head = v[1].atan2(v[0]).to_degrees().rem_euclid(360.0);
        let head = quantize(head, 1e-5, I32.0, I32.1, "headMot")? as i32;
        p.extend_from_slice(&head.to_le_bytes());
        let s_acc = match vel {
            Some(v) => umm(v.sigma_m_s.unwrap_or(0.1), "sAcc")?,
            None => u32::MAX,
        };
        p.extend_from_slice(&s_acc.to_le_bytes());
        p.extend_from_slice(&18_000_000u32.to_le_bytes()); // headAcc 180°
        p.extend_from_slice(&100u16.to_le_bytes()); // pDOP 1.00
        p.extend_from_slice(&0u16.to_le_bytes()); // flags3
        p.extend_from_slice(&[0; 4]);
        p.extend_from_slice(&0i32.to_le_bytes()); // headVeh
        p.extend_from_slice(&0i16.to_le_bytes()); // magDec
        p.extend_from_slice(&0u16.to_le_bytes()); // magAcc
        debug_assert_eq!(p.len(), 92);
        write_frame(out, NAV_PVT.0, NAV_PVT.1, p);
        Ok(())
    }

    fn nav_cov(&mut self, c: &CovRecord, out: &mut Vec<u8>) -> Result<(), EncodeError> {
        let p = &mut self.payload;
        p.clear();
        let itow = quantize(c.time.tow_s, 1e-3, 0.0, 604_799_999.0, "time of week")?;
        p.extend_from_slice(&(itow as u32).to_le_bytes());
        p.extend_from_slice(&[
            0,
            c.pos_ned_m2.is_some() as u8,
            c.vel_ned_m2_s2.is_some() as u8,
        ]);
        p.extend_from_slice(&[0; 9]);
        for m in [c.pos_ned_m2, c.vel_ned_m2_s2] {
            for x in m.unwrap_or([0.0; 6]) {
                p.extend_from_slice(&(x as f32).to_le_bytes());
            }
        }
        write_frame(out, NAV_COV.0, NAV_COV.1, p);
        Ok(())
    }

    fn tim_tp(&mut self, e: &TimeEvent, out: &mut Vec<u8>) -> Result<(), EncodeError> {
        let p = &mut self.payload;
        p.clear();
        let ms = (e.time.tow_s * 1e3).floor();
        let sub = quantize(
            e.time.tow_s * 1e3 - ms,
            1.0 / 4_294_967_296.0,
            U32.0,
            U32.1,
            "towSubMS",
        )?;
        let ms = quantize(ms, 1.0, 0.0, 604_799_999.0, "time of week")?;
        let q_err = match e.quant_err_s {
            Some(q) => quantize(q, 1e-12, I32.0, I32.1, "qErr")? as i32,
            None => 0,
        };
        p.extend_from_slice(&(ms as u32).to_le_bytes());
        p.extend_from_slice(&(sub as u32).to_le_bytes());
        p.extend_from_slice(&q_err.to_le_bytes());
        p.extend_from_slice(&e.time.week.to_le_bytes());
        // GNSS time base, UTC available, qErr (in)valid (bit 4 set = invalid).
        let flags = 0x02 | if e.quant_err_s.is_some() { 0 } else { 0x10 };
        p.extend_from_slice(&[flags, 0]);
        write_frame(out, TIM_TP.0, TIM_TP.1, p);
        Ok(())
    }

    fn esf_raw(&mut self, r: &ImuRecord, out: &mut Vec<u8>) -> Result<(), EncodeError> {
        let ImuData::Rates {
            gyro_rad_s,
            accel_m_s2,
        } = r.data
        else {
            return Err(EncodeError::Unsupported {
                format: Format::Ubx,
                kind: "IMU increment (ESF carries rates: divide by the interval first)",
            });
        };
        let tag = r.sensor_time.map_or(0, |t| t.ticks);
        let p = &mut self.payload;
        p.clear();
        p.extend_from_slice(&[0; 4]);
        let gyro = [esf_type::GYRO_X, esf_type::GYRO_Y, esf_type::GYRO_Z];
        let acc = [esf_type::ACC_X, esf_type::ACC_Y, esf_type::ACC_Z];
        for i in 0..3 {
            let g = quantize(
                gyro_rad_s[i].to_degrees(),
                GYRO_LSB_DEG_S,
                I24.0,
                I24.1,
                "gyro rate",
            )?;
            p.extend_from_slice(&(((g as u32) & 0xFF_FFFF) | (gyro[i] as u32) << 24).to_le_bytes());
            p.extend_from_slice(&tag.to_le_bytes());
        }
        for i in 0..3 {
            let a = quantize(accel_m_s2[i], ACCEL_LSB_M_S2, I24.0, I24.1, "acceleration")?;
            p.extend_from_slice(&(((a as u32) & 0xFF_FFFF) | (acc[i] as u32) << 24).to_le_bytes());
            p.extend_from_slice(&tag.to_le_bytes());
        }
        write_frame(out, ESF_RAW.0, ESF_RAW.1, p);
        Ok(())
    }
}

impl Encoder for UbxEncoder {
    fn encode(&mut self, record: &Record, out: &mut Vec<u8>) -> Result<(), EncodeError> {
        match record {
            Record::Fix(f) => self.nav_pvt(f, out),
            Record::Vel(v) => {
                self.vel = Some(*v);
                Ok(())
            }
            Record::Cov(c) => self.nav_cov(c, out),
            Record::Time(e) if e.kind == TimeEventKind::TimePulse => self.tim_tp(e, out),
            Record::Imu(r) => self.esf_raw(r, out),
            other => Err(EncodeError::Unsupported {
                format: Format::Ubx,
                kind: other.kind(),
            }),
        }
    }

    fn format(&self) -> Format {
        Format::Ubx
    }
}
