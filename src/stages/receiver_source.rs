//! `receiver_source`: a live receiver stream as a source stage. Reads a byte
//! stream over TCP, UDP or a serial port ([`crate::io::link`]), decodes it
//! ([`crate::io::receiver`]: UBX, NMEA, NovAtel) and publishes the same raw
//! messages as the file sources: `imu` (increments, on the sensor's own
//! clock), `gnss` (fixes, GNSS time) and `time` (`TimeMark`s for the
//! time-sync stage's clock model).
//!
//! - **IMU time:** UBX ESF time tags are the sensor's own clock (unwrapped
//!   across the 32-bit counter's wrap); NovAtel RAWIMUSX is stamped by the
//!   receiver in GNSS time. Rates (UBX) become increments over the sample
//!   interval, the nominal one (`imu_rate_hz`; the stamps are quantized to
//!   the tag resolution). `dt_s` is the nominal interval too, unless the
//!   stamps show a hole. With a nominal rate, the sample times are
//!   recovered from the quantized tags by a line fit over the last stamps
//!   ([`TickSmoother`]): the mechanization integrates over the stamped
//!   interval, which a 1 ms tick makes 4, 5 or 6 ms at 200 Hz.
//! - **Time marks:** the IMU samples on the receiver's time pulse, so the
//!   first IMU sample after a time pulse message (UBX TIM-TP: the GNSS time
//!   of the pulse) is the one taken at the pulse: the pair (its sensor time,
//!   the pulse's GNSS time) is published as a `TimeMark` of clock 0.
//!   `railnav emit` writes its streams this way.
//! - **Gaps:** holes in the IMU time stamps are detected against
//!   `imu_rate_hz` and bridged or reported as outages exactly as the file
//!   sources do ([`crate::io::kfgins::GapBridge`]); a gap's position is the
//!   stream byte offset.
//! - **Bad input:** corrupted frames are skipped, resynchronised and counted
//!   by the decoder in either policy (a live line gets bit errors). A
//!   decoded record that cannot be used (an IMU sample without a time stamp,
//!   time going backwards) stops the stage with its stream byte offset under
//!   `badinput = "strict"`, and is skipped and counted under `"lenient"`.
//! - **End:** a live source runs until stopped; `end_on_disconnect = true`
//!   ends the stream when the first peer leaves, `idle_end_s` when nothing
//!   arrived that long after data did (tests, recorded-stream replays).
//! - The bound endpoint (port 0 picks a free one) is written to
//!   `<out>/<stage>.endpoint` once the link is open, for whoever feeds it.
//!
//! Every count (link, decoder, records, skips, gaps) is in the summary.

use crate::io::kfgins::{BadInput, GapBridge, GapPolicy, GapStats, ImuRecord, GAP_FACTOR};
use crate::io::link::{Endpoint, LinkReader};
use crate::io::receiver::{
    Decoder, DecoderOptions, FixQuality, Format, ImuData, Record, TimeEventKind,
};
use crate::msg::*;
use crate::stages::api::{
    DefaultIs, Output, PortSpec, Role, Setting, SettingError, Stage, StageContext, StageError,
    StageSpec, Ty,
};
use crate::stages::kfgins_files::{input_policy, INPUT_POLICY_SETTINGS};
use crate::stages::timesync::ticks::TickSmoother;

pub const OUT_IMU: usize = 0;
pub const OUT_GNSS: usize = 1;
pub const OUT_TIME: usize = 2;

pub const SPEC: StageSpec = StageSpec {
    kind: "receiver_source",
    description: "a live receiver stream (UBX, NMEA, NovAtel) over TCP, UDP or a serial port",
    inputs: &[],
    outputs: &[
        PortSpec::optional("imu", MsgKind::Imu),
        PortSpec::optional("gnss", MsgKind::Gnss),
        PortSpec::optional("time", MsgKind::TimeMark),
    ],
    settings: SETTINGS,
    role: Role::Source,
};

const SETTINGS: &[Setting] = &[
    Setting::new(
        "connect",
        Ty::Str,
        DefaultIs::Required,
        "",
        "tcp://HOST:PORT (listen), tcp-connect://HOST:PORT, udp://HOST:PORT or serial:PATH[?baud=N]",
    ),
    Setting::new(
        "format",
        Ty::Str,
        DefaultIs::Required,
        "",
        "`ubx`, `nmea` or `novatel`",
    ),
    Setting::new(
        "sensors",
        Ty::Value,
        DefaultIs::Derived("the connected outputs"),
        "",
        "what the stream carries and is published: array of \"imu\", \"gnss\", \"time\" (each needs its output)",
    ),
    Setting::new(
        "imu_type",
        Ty::Str,
        DefaultIs::Unset("the type the log carries (RAWIMUSX)"),
        "",
        "novatel: IMU type of RAWIMU/RAWIMUS logs, which do not carry it: a code (58) or name (HG4930_AN01)",
    ),
    Setting::new(
        "esf_tick_s",
        Ty::Number,
        DefaultIs::Unset("0.001 (ms)"),
        "s",
        "ubx: seconds per tick of ESF-RAW/ESF-MEAS time tags",
    ),
    Setting::new(
        "end_on_disconnect",
        Ty::Bool,
        DefaultIs::Bool(false),
        "",
        "end the stream when the first peer leaves (else reconnect with back-off)",
    ),
    Setting::new(
        "idle_end_s",
        Ty::Number,
        DefaultIs::Unset("never"),
        "s (wall clock)",
        "end the stream when nothing arrived this long after data did",
    ),
    INPUT_POLICY_SETTINGS[0],
    INPUT_POLICY_SETTINGS[1],
    INPUT_POLICY_SETTINGS[2],
    INPUT_POLICY_SETTINGS[3],
];

/// Bytes read per wake at most (then the loop turns: heartbeats, signals).
const MAX_BYTES_PER_TICK: usize = 1 << 20;
const BUF_BYTES: usize = 1 << 16;

/// What the decoded records became.
#[derive(Debug, Clone, Default)]
struct Tally {
    imu: u64,
    gnss: u64,
    marks: u64,
    /// Records of a sensor not in `sensors` (or with no message: INS,
    /// UTC time).
    ignored: u64,
    /// IMU samples without any time stamp.
    untimed: u64,
    /// Records whose time did not advance.
    backwards: u64,
    /// Velocities attached to their fix.
    velocities: u64,
    /// Velocities or covariances with no fix of their time.
    unmatched: u64,
}

/// The record handler: everything but the link and the decoder, so that the
/// decoder's sink can borrow it.
struct Handler {
    publish: [bool; 3],
    policy: BadInput,
    nominal_dt_s: Option<f64>,
    bridge: GapBridge,
    /// 32-bit tag wraps seen, and the last tag.
    wraps: u64,
    /// The sample times recovered from the quantized tags (with a nominal
    /// rate).
    ticks: Option<TickSmoother>,
    last_ticks: Option<u32>,
    last_imu_t: Option<f64>,
    pulse_gnss_t: Option<f64>,
    fix: Option<GnssFix>,
    last_fix_t: f64,
    /// Stream byte offset of the frame of the record being handled.
    pos: u64,
    tally: Tally,
    error: Option<String>,
    name: String,
}

fn quality(q: FixQuality) -> u8 {
    match q {
        FixQuality::NoFix => gnss_quality::NONE,
        FixQuality::Single | FixQuality::DeadReckoning | FixQuality::Other => gnss_quality::SINGLE,
        FixQuality::Dgnss => gnss_quality::DGPS,
        FixQuality::RtkFloat => gnss_quality::RTK_FLOAT,
        FixQuality::RtkFixed => gnss_quality::RTK_FIXED,
    }
}

impl Handler {
    fn new(publish: [bool; 3], policy: BadInput, gaps: Option<GapPolicy>, name: &str) -> Self {
        Handler {
            publish,
            policy,
            nominal_dt_s: gaps.map(|g| g.nominal_dt_s),
            bridge: GapBridge::new(gaps),
            wraps: 0,
            ticks: None,
            last_ticks: None,
            last_imu_t: None,
            pulse_gnss_t: None,
            fix: None,
            last_fix_t: f64::NEG_INFINITY,
            pos: 0,
            tally: Tally::default(),
            error: None,
            name: name.to_string(),
        }
    }

    /// A record that cannot be used: an error (strict) or a skip.
    fn bad(&mut self, what: &str) {
        if self.policy == BadInput::Strict && self.error.is_none() {
            self.error = Some(format!(
                "{}: stream byte {}: {what} (badinput = \"lenient\" skips such records)",
                self.name, self.pos
            ));
        }
    }

    /// A decoded record from the frame at stream byte `at`.
    fn on_record(&mut self, r: &Record, at: u64, out: &mut dyn Output) {
        if self.error.is_some() {
            return;
        }
        self.pos = at;
        match r {
            Record::Imu(i) if self.publish[OUT_IMU] => {
                self.flush_fix(out);
                self.on_imu(i, out);
            }
            Record::Fix(f) if self.publish[OUT_GNSS] => {
                self.flush_fix(out);
                let t = f.time.continuous_s();
                if t <= self.last_fix_t {
                    self.tally.backwards += 1;
                    return self.bad("GNSS fix time not after the previous fix's");
                }
                self.last_fix_t = t;
                let [n, e, u] = f.sigma_neu_m.unwrap_or([f64::NAN; 3]);
                if n.is_nan() {
                    self.tally.ignored += 1;
                    return self.bad("GNSS fix without an accuracy (σ)");
                }
                self.fix = Some(GnssFix {
                    header: Header {
                        t_s: t,
                        ..Default::default()
                    },
                    lat_rad: f.lat_deg.to_radians(),
                    lon_rad: f.lon_deg.to_radians(),
                    h_m: f.height_m,
                    pos_std_ned_m: [n, e, u],
                    quality: quality(f.quality),
                    n_sats: f.num_sv,
                    ..Default::default()
                });
            }
            Record::Vel(v) if self.publish[OUT_GNSS] => match &mut self.fix {
                Some(fx) if fx.header.t_s == v.time.continuous_s() && v.has_vertical => {
                    fx.vel_ned_mps = v.vel_ned_m_s;
                    let s = v.sigma_m_s.unwrap_or(0.1);
                    fx.vel_std_ned_mps = [s, s, s];
                    fx.has_vel = 1;
                    self.tally.velocities += 1;
                }
                _ => self.tally.unmatched += 1,
            },
            Record::Cov(c) if self.publish[OUT_GNSS] => match (&mut self.fix, c.pos_ned_m2) {
                (Some(fx), Some(p)) if fx.header.t_s == c.time.continuous_s() => {
                    fx.pos_std_ned_m = [p[0].sqrt(), p[3].sqrt(), p[5].sqrt()];
                }
                _ => self.tally.unmatched += 1,
            },
            Record::Time(e) if self.publish[OUT_TIME] && e.kind == TimeEventKind::TimePulse => {
                self.pulse_gnss_t = Some(e.time.continuous_s());
            }
            _ => self.tally.ignored += 1,
        }
    }

    fn flush_fix(&mut self, out: &mut dyn Output) {
        if let Some(f) = self.fix.take() {
            out.publish(OUT_GNSS, MsgRef::Gnss(&f));
            self.tally.gnss += 1;
        }
    }

    fn on_imu(&mut self, i: &crate::io::receiver::ImuRecord, out: &mut dyn Output) {
        let t = if let Some(st) = i.sensor_time {
            if self
                .last_ticks
                .is_some_and(|l| st.ticks < l && l - st.ticks > u32::MAX / 2)
            {
                self.wraps += 1;
            }
            self.last_ticks = Some(st.ticks);
            let stamp = (self.wraps as f64 * 4_294_967_296.0 + st.ticks as f64) * st.tick_s;
            match (self.nominal_dt_s, self.last_imu_t) {
                (Some(_), Some(prev)) if stamp <= prev => stamp,
                (Some(n), _) => self
                    .ticks
                    .get_or_insert_with(|| TickSmoother::new(n, st.tick_s))
                    .time(stamp),
                (None, _) => stamp,
            }
        } else if let Some(g) = i.gps_time {
            g.continuous_s()
        } else {
            self.tally.untimed += 1;
            return self.bad("IMU sample without a time stamp");
        };
        let stamped_dt = self.last_imu_t.map(|p| t - p);
        if stamped_dt.is_some_and(|d| d <= 0.0) {
            self.tally.backwards += 1;
            return self.bad("IMU time not after the previous sample's");
        }
        self.last_imu_t = Some(t);
        // A rate sample covers one sampling interval: the nominal one when
        // known (the stamps are quantized), else the stamped one.
        let dt = match (stamped_dt, self.nominal_dt_s) {
            (_, Some(n)) => n,
            (Some(d), None) => d,
            (None, None) => 0.0,
        };
        let dt_s = match (stamped_dt, self.nominal_dt_s) {
            (Some(d), Some(n)) if d <= GAP_FACTOR * n => n,
            (Some(d), _) => d,
            (None, _) => 0.0,
        };
        let (dtheta_rad, dvel_mps) = match i.data {
            ImuData::Increments {
                dtheta_rad,
                dvel_m_s,
            } => (dtheta_rad, dvel_m_s),
            ImuData::Rates {
                gyro_rad_s: w,
                accel_m_s2: f,
            } => (
                [w[0] * dt, w[1] * dt, w[2] * dt],
                [f[0] * dt, f[1] * dt, f[2] * dt],
            ),
        };
        let rec = ImuRecord {
            t_s: t,
            dtheta_rad,
            dvel_mps,
            dt_s,
            odo_speed_mps: None,
            status: 0,
        };
        if let Some(g) = self.pulse_gnss_t.take() {
            let m = TimeMark {
                header: Header {
                    t_s: t,
                    ..Default::default()
                },
                gnss_t_s: g,
                clock: 0,
                source: time_mark_source::PULSE,
            };
            out.publish(OUT_TIME, MsgRef::TimeMark(&m));
            self.tally.marks += 1;
        }
        let first = self.bridge.take(rec, self.pos);
        out.publish(OUT_IMU, MsgRef::Imu(&first.to_msg()));
        self.tally.imu += 1;
        while let Some(r) = self.bridge.pending() {
            out.publish(OUT_IMU, MsgRef::Imu(&r.to_msg()));
            self.tally.imu += 1;
        }
    }
}

pub struct ReceiverSource {
    endpoint: Endpoint,
    end_on_disconnect: bool,
    idle_end_s: Option<f64>,
    link: Option<LinkReader>,
    decoder: Box<dyn Decoder + Send>,
    buf: Box<[u8; BUF_BYTES]>,
    h: Handler,
    endpoint_file: std::path::PathBuf,
    last_data_s: Option<f64>,
    done: bool,
}

impl ReceiverSource {
    pub fn new(settings: &toml::Table, ctx: &StageContext) -> anyhow::Result<Self> {
        let st = SPEC.read(settings)?;
        let endpoint =
            Endpoint::parse(st.req_str("connect")?).map_err(|e| SettingError::new("connect", e))?;
        let format: Format =
            st.req_str("format")?
                .parse()
                .map_err(|e: crate::io::receiver::UnknownFormat| {
                    SettingError::new("format", e.to_string())
                })?;
        let options = DecoderOptions::parse(format, st.str("imu_type")?, st.opt_f64("esf_tick_s")?)
            .map_err(|e| SettingError::new(e.key, e.message))?;
        let connected = |p: usize| ctx.outputs_connected.get(p).copied().unwrap_or(false);
        let names = ["imu", "gnss", "time"];
        let publish = match st.value("sensors") {
            None => [connected(0), connected(1), connected(2)],
            Some(v) => {
                let bad = || {
                    SettingError::new(
                        "sensors",
                        "expected an array of \"imu\", \"gnss\", \"time\"",
                    )
                };
                let arr = v.as_array().ok_or_else(bad)?;
                let mut p = [false; 3];
                for x in arr {
                    let s = x.as_str().ok_or_else(bad)?;
                    let i = names.iter().position(|n| *n == s).ok_or_else(|| {
                        SettingError::new(
                            "sensors",
                            format!(
                                "`{}`: expected imu, gnss or time",
                                crate::io::kfgins::echo(s)
                            ),
                        )
                    })?;
                    if !connected(i) {
                        return Err(SettingError::new(
                            "sensors",
                            format!("`{s}` is listed but output `{s}` is not connected"),
                        )
                        .into());
                    }
                    p[i] = true;
                }
                p
            }
        };
        if !publish.iter().any(|&b| b) {
            return Err(SettingError::new(
                "outputs",
                "connect at least one of the outputs imu, gnss, time",
            )
            .into());
        }
        let (policy, gaps): (BadInput, Option<GapPolicy>) = input_policy(settings)?;
        let idle_end_s = st.opt_f64("idle_end_s")?;
        if idle_end_s.is_some_and(|s| !(s > 0.0)) {
            return Err(SettingError::new("idle_end_s", "expected a time > 0 s").into());
        }
        Ok(Self {
            endpoint,
            end_on_disconnect: st.bool("end_on_disconnect")?,
            idle_end_s,
            link: None,
            decoder: format.decoder_with(&options),
            buf: Box::new([0u8; BUF_BYTES]),
            h: Handler::new(publish, policy, gaps, &ctx.name),
            endpoint_file: ctx.out_dir.join(format!("{}.endpoint", ctx.name)),
            last_data_s: None,
            done: false,
        })
    }

    /// The gaps found in the IMU stream.
    pub fn gaps(&self) -> &GapStats {
        self.h.bridge.gaps()
    }

    fn open(&mut self) -> anyhow::Result<()> {
        let link = LinkReader::open(&self.endpoint, !self.end_on_disconnect)?;
        let text = link.endpoint_text();
        tracing::info!(stage = %self.h.name, endpoint = %text, "receiver_source: link open");
        if let Some(dir) = self.endpoint_file.parent() {
            std::fs::create_dir_all(dir)?;
        }
        let tmp = self.endpoint_file.with_extension("endpoint.tmp");
        std::fs::write(&tmp, format!("{text}\n"))?;
        std::fs::rename(&tmp, &self.endpoint_file)?;
        self.link = Some(link);
        Ok(())
    }

    fn finish(&mut self, out: &mut dyn Output) {
        let Self { decoder, h, .. } = self;
        decoder.finish(&mut |r: &Record, at| h.on_record(r, at, out));
        h.flush_fix(out);
        self.done = true;
    }
}

impl Stage for ReceiverSource {
    fn on_tick(&mut self, now_s: f64, out: &mut dyn Output) -> anyhow::Result<()> {
        if self.done {
            return Ok(());
        }
        if self.link.is_none() {
            self.open()?;
        }
        let mut total = 0;
        while total < MAX_BYTES_PER_TICK {
            let Self {
                link,
                decoder,
                buf,
                h,
                ..
            } = self;
            let Some(link) = link.as_mut() else {
                break;
            };
            let n = link.read(now_s, &mut buf[..])?;
            if n == 0 {
                break;
            }
            total += n;
            decoder.push(&buf[..n], &mut |r: &Record, at| h.on_record(r, at, out));
            if let Some(e) = h.error.take() {
                return Err(StageError::deterministic(e));
            }
        }
        if total > 0 {
            self.last_data_s = Some(now_s);
        }
        let closed = self.link.as_ref().is_some_and(|l| l.closed());
        let idle = match (self.idle_end_s, self.last_data_s) {
            (Some(limit), Some(last)) => now_s - last >= limit,
            _ => false,
        };
        if closed || idle {
            tracing::info!(
                stage = %self.h.name,
                reason = if closed { "peer left" } else { "idle" },
                "receiver_source: end of stream"
            );
            self.finish(out);
            if let Some(e) = self.h.error.take() {
                return Err(StageError::deterministic(e));
            }
        }
        Ok(())
    }

    fn finished(&self) -> bool {
        self.done
    }

    /// A live stream cannot be replayed after a restart.
    fn resumable(&self) -> bool {
        false
    }

    /// Records skipped (lenient) and frames the decoder lost.
    fn rejected(&self) -> u64 {
        let c = self.decoder.counts();
        let t = &self.h.tally;
        t.untimed + t.backwards + c.bad_checksum + c.malformed + c.truncated
    }

    fn summary(&self) -> String {
        let c = self.decoder.counts();
        let t = &self.h.tally;
        let link = self
            .link
            .as_ref()
            .map_or("not open".to_string(), |l| l.counts().to_string());
        format!(
            "{} {} | link: {link} | decoder: frames {} records {} bad checksum {} resyncs {} skipped bytes {} malformed {} truncated {} no record {} unknown types {} | published imu {} gnss {} marks {} (velocities {}) | ignored {} unmatched {} untimed {} backwards {} time-tag fit restarts {} | imu {}",
            self.decoder.format(),
            self.endpoint.text(),
            c.frames,
            c.records,
            c.bad_checksum,
            c.resyncs,
            c.skipped_bytes,
            c.malformed,
            c.truncated,
            c.no_record,
            c.unknown.total(),
            t.imu,
            t.gnss,
            t.marks,
            t.velocities,
            t.ignored,
            t.unmatched,
            t.untimed,
            t.backwards,
            self.h.ticks.as_ref().map_or(0, |k| k.restarts()),
            self.h.bridge.gaps(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::kfgins::ImuGapKind;
    use crate::io::receiver::{ImuRecord as RxImu, SensorTime};

    #[derive(Default)]
    struct Count(usize);
    impl Output for Count {
        fn publish(&mut self, _port: usize, _msg: MsgRef<'_>) {
            self.0 += 1;
        }
    }

    fn sample(ticks: u32) -> Record {
        Record::Imu(RxImu {
            sensor_time: Some(SensorTime {
                ticks,
                tick_s: 1e-3,
            }),
            gps_time: None,
            data: ImuData::Rates {
                gyro_rad_s: [0.01, -0.02, 0.03],
                accel_m_s2: [0.1, -0.2, -9.8],
            },
            imu_type: 0,
            status: 0,
        })
    }

    /// UBX ESF-RAW frames of samples at these ticks, and each frame's
    /// stream offset, after `lead` bytes of garbage.
    fn stream(ticks: &[u32], lead: usize) -> (Vec<u8>, Vec<u64>) {
        let mut enc = Format::Ubx.encoder();
        let mut bytes = vec![0x55u8; lead];
        let mut at = Vec::new();
        for &t in ticks {
            at.push(bytes.len() as u64);
            enc.encode(&sample(t), &mut bytes).unwrap();
        }
        (bytes, at)
    }

    fn handler(policy: BadInput) -> Handler {
        let gaps = GapPolicy::new(200.0, ImuGapKind::Lost, 3);
        Handler::new([true, false, false], policy, Some(gaps), "rx")
    }

    /// The whole stream in one push, as one read of a 64 KiB chunk gives it.
    fn decode(h: &mut Handler, bytes: &[u8]) {
        let mut d = Format::Ubx.decoder();
        let mut out = Count::default();
        d.push(bytes, &mut |r: &Record, at| h.on_record(r, at, &mut out));
        d.finish(&mut |r: &Record, at| h.on_record(r, at, &mut out));
    }

    #[test]
    fn a_gap_is_placed_at_the_exact_stream_byte_of_the_frame_after_it() {
        // 200 Hz (5 ticks of 1 ms), samples 100..=109 missing (a 55 ms hole).
        let ticks: Vec<u32> = (0..400)
            .filter(|k| !(100..110).contains(k))
            .map(|k| 5 * k)
            .collect();
        let (bytes, at) = stream(&ticks, 37);
        assert!(bytes.len() > 10_000, "the hole is deep inside one chunk");
        let mut h = handler(BadInput::Strict);
        decode(&mut h, &bytes);
        assert!(h.error.is_none(), "{:?}", h.error);
        let g = h.bridge.gaps();
        assert_eq!((g.gaps, g.outages), (1, 1));
        assert_eq!(
            g.first[0].line, at[100],
            "the frame of the sample after the hole"
        );
        assert_eq!(g.first[0].missing, 10);
    }

    #[test]
    fn a_strict_error_names_the_exact_stream_byte_of_the_bad_frame() {
        // sample 250 goes back in time
        let mut ticks: Vec<u32> = (0..400).map(|k| 5 * k).collect();
        ticks[250] = ticks[249] - 1;
        let (bytes, at) = stream(&ticks, 11);
        let mut h = handler(BadInput::Strict);
        decode(&mut h, &bytes);
        let e = h.error.clone().expect("strict stops");
        let want = format!("rx: stream byte {}: IMU time not after", at[250]);
        assert!(e.starts_with(&want), "{e} (want {want})");
        // lenient: skipped, counted, and the stream goes on
        let mut h = handler(BadInput::Lenient);
        decode(&mut h, &bytes);
        assert!(h.error.is_none());
        // the hole the skipped sample leaves is bridged, placed at the next
        assert_eq!(h.tally.backwards, 1);
        assert_eq!(h.bridge.gaps().first[0].line, at[251]);
        assert_eq!(h.tally.imu, 400);
    }

    #[test]
    fn decoder_options_are_settings_and_one_of_another_format_is_refused_by_name() {
        let ctx = StageContext {
            outputs_connected: vec![true, false, false],
            ..Default::default()
        };
        let table = |extra: &str| -> toml::Table {
            format!("connect = \"udp://127.0.0.1:0\"\n{extra}")
                .parse()
                .unwrap()
        };
        let err = |t: &toml::Table| match ReceiverSource::new(t, &ctx) {
            Ok(_) => panic!("accepted"),
            Err(e) => e.downcast::<SettingError>().expect("a setting error"),
        };
        let e = err(&table("format = \"ubx\"\nimu_type = \"58\""));
        assert_eq!(e.key, "imu_type");
        assert!(e.message.contains("novatel format only"), "{e}");
        let e = err(&table("format = \"novatel\"\nimu_type = \"HG0000\""));
        assert!(e.message.contains("HG4930_AN01 (58)"), "{e}");
        let e = err(&table("format = \"ubx\"\nesf_tick_s = 0"));
        assert_eq!(e.key, "esf_tick_s");
        ReceiverSource::new(
            &table("format = \"novatel\"\nimu_type = \"HG4930_AN01\""),
            &ctx,
        )
        .unwrap();
        ReceiverSource::new(&table("format = \"ubx\"\nesf_tick_s = 2.5e-4"), &ctx).unwrap();
    }
}
