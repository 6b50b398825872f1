//! `kfgins_source`: reads a KF-GINS IMU text file (and optionally a GNSS text
//! file) and publishes `ImuSample` / `GnssFix` (and `OdoSample` from the IMU
//! file's 8th column when `imudatalen = 8`), merged in time order.
//!
//! Settings: `imu_file` (required), `gnss_file`, `imudatalen` (7 or 8,
//! default 7), `gps_week` (t_s = week·604800 + seconds of week; default: no
//! week, t_s = seconds of week), `batch` (records per wake, default 1024),
//! `realtime` (pace to the file's time, default false = as fast as the
//! channels accept), `imu_rate_hz` (nominal rate: holes in the IMU time
//! stamps are detected against it and handled as `imugapkind` says, `lost`
//! or `spanning`, with `maxgap` samples the longest non-outage; none: not
//! detected), `badinput` (`strict` or `lenient`).
//!
//! File layouts (KF-GINS): IMU `t dθx dθy dθz [rad] dvx dvy dvz [m/s] [odo m/s]`,
//! GNSS `t lat lon [deg] h [m] σN σE σD [m]` (7 columns) or with velocity
//! `t lat lon h vN vE vD σN σE σD σvN σvE σvD` (13 columns).
//!
//! Parsing is [`crate::io::kfgins`]'s ([`ImuReader`], [`GnssReader`]): every
//! malformed line is an error naming the file, the line and what was expected.

use std::path::{Path, PathBuf};

use crate::io::kfgins::{GnssReader, ImuReader, ImuStream};
use crate::msg::*;
use crate::stages::api::{
    check_keys, setting, Output, PortSpec, Role, SettingError, Stage, StageContext, StageSpec,
};
use crate::stages::kfgins_files::input_policy;

pub const OUT_IMU: usize = 0;
pub const OUT_GNSS: usize = 1;
pub const OUT_ODO: usize = 2;

pub const SPEC: StageSpec = StageSpec {
    kind: "kfgins_source",
    description: "replay KF-GINS IMU + GNSS text files",
    inputs: &[],
    outputs: &[
        PortSpec::required("imu", MsgKind::Imu),
        PortSpec::optional("gnss", MsgKind::Gnss),
        PortSpec::optional("odo", MsgKind::Odo),
    ],
    role: Role::Source,
};

const WEEK_S: f64 = 604_800.0;

pub struct KfginsSource {
    imu: ImuStream,
    gnss: Option<GnssReader>,
    week_s: f64,
    batch: usize,
    realtime: bool,
    publish_odo: bool,
    next_imu: Option<(ImuSample, Option<OdoSample>)>,
    next_gnss: Option<GnssFix>,
    imu_done: bool,
    gnss_done: bool,
    start: Option<(f64, f64)>,
    n_imu: u64,
    n_gnss: u64,
    n_odo: u64,
}

impl KfginsSource {
    pub fn new(settings: &toml::Table, ctx: &StageContext) -> anyhow::Result<Self> {
        check_keys(
            settings,
            &[
                "imu_file",
                "gnss_file",
                "imudatalen",
                "gps_week",
                "batch",
                "realtime",
                "imu_rate_hz",
                "imugapkind",
                "maxgap",
                "badinput",
            ],
        )?;
        let (policy, gap_policy) = input_policy(settings)?;
        let resolve = |p: &str| -> PathBuf {
            let p = Path::new(p);
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                ctx.base_dir.join(p)
            }
        };
        let imudatalen = setting::u64(settings, "imudatalen")?.unwrap_or(7) as usize;
        if imudatalen != 7 && imudatalen != 8 {
            return Err(SettingError::new(
                "imudatalen",
                "expected 7 or 8 (8: odometer speed column)",
            )
            .into());
        }
        let imu_path = resolve(setting::req_str(settings, "imu_file")?);
        let imu = ImuReader::open_with_len(&imu_path, imudatalen)
            .map_err(|e| SettingError::new("imu_file", e.to_string()))?
            .with_policy(policy);
        let imu = ImuStream::new(imu, gap_policy);
        let gnss = match setting::str(settings, "gnss_file")? {
            Some(g) => Some(
                GnssReader::open(resolve(g))
                    .map_err(|e| SettingError::new("gnss_file", e.to_string()))?
                    .with_policy(policy),
            ),
            None => None,
        };
        let gnss_connected = ctx
            .outputs_connected
            .get(OUT_GNSS)
            .copied()
            .unwrap_or(false);
        if gnss.is_some() && !gnss_connected {
            return Err(
                SettingError::new("gnss_file", "given but output `gnss` is not connected").into(),
            );
        }
        let odo_connected = ctx.outputs_connected.get(OUT_ODO).copied().unwrap_or(false);
        if odo_connected && imudatalen != 8 {
            return Err(
                SettingError::new("imudatalen", "output `odo` needs imudatalen = 8").into(),
            );
        }
        let week_s = setting::u64(settings, "gps_week")?
            .map(|w| w as f64 * WEEK_S)
            .unwrap_or(0.0);
        Ok(Self {
            imu,
            gnss_done: gnss.is_none(),
            gnss,
            week_s,
            batch: setting::u64(settings, "batch")?.unwrap_or(1024).max(1) as usize,
            realtime: setting::bool(settings, "realtime")?.unwrap_or(false) || ctx.live,
            publish_odo: odo_connected,
            next_imu: None,
            next_gnss: None,
            imu_done: false,
            start: None,
            n_imu: 0,
            n_gnss: 0,
            n_odo: 0,
        })
    }

    fn read_imu(&mut self) -> anyhow::Result<()> {
        if self.next_imu.is_some() || self.imu_done {
            return Ok(());
        }
        match self.imu.next() {
            None => self.imu_done = true,
            Some(Err(e)) => return Err(e.into()),
            Some(Ok(r)) => {
                let mut imu = r.to_msg();
                imu.header.t_s += self.week_s;
                let odo = r.odo_msg().map(|mut o| {
                    o.header.t_s += self.week_s;
                    o
                });
                self.next_imu = Some((imu, odo));
            }
        }
        Ok(())
    }

    fn read_gnss(&mut self) -> anyhow::Result<()> {
        if self.next_gnss.is_some() || self.gnss_done {
            return Ok(());
        }
        let Some(g) = self.gnss.as_mut() else {
            return Ok(());
        };
        match g.next() {
            None => self.gnss_done = true,
            Some(Err(e)) => return Err(e.into()),
            Some(Ok(r)) => {
                let mut fix = r.to_msg();
                fix.header.t_s += self.week_s;
                self.next_gnss = Some(fix);
            }
        }
        Ok(())
    }
}

impl Stage for KfginsSource {
    fn on_tick(&mut self, now_s: f64, out: &mut dyn Output) -> anyhow::Result<()> {
        for _ in 0..self.batch {
            self.read_imu()?;
            self.read_gnss()?;
            let ti = self.next_imu.as_ref().map(|x| x.0.header.t_s);
            let tg = self.next_gnss.as_ref().map(|x| x.header.t_s);
            let t = match (ti, tg) {
                (None, None) => return Ok(()),
                (Some(a), Some(b)) => a.min(b),
                (Some(a), None) => a,
                (None, Some(b)) => b,
            };
            if self.realtime {
                let (w0, d0) = *self.start.get_or_insert((now_s, t));
                if t - d0 > now_s - w0 {
                    return Ok(()); // not due yet
                }
            }
            // IMU first on equal times: the sample at t brings the state to t,
            // then the fix at t updates it (timesync orders ties the same way).
            if tg.is_some() && tg < ti.or(Some(f64::INFINITY)) {
                if let Some(g) = self.next_gnss.take() {
                    out.publish(OUT_GNSS, MsgRef::Gnss(&g));
                    self.n_gnss += 1;
                }
            } else if let Some((imu, odo)) = self.next_imu.take() {
                out.publish(OUT_IMU, MsgRef::Imu(&imu));
                self.n_imu += 1;
                if let (true, Some(o)) = (self.publish_odo, odo) {
                    out.publish(OUT_ODO, MsgRef::Odo(&o));
                    self.n_odo += 1;
                }
            }
        }
        Ok(())
    }
    fn finished(&self) -> bool {
        self.imu_done && self.gnss_done && self.next_imu.is_none() && self.next_gnss.is_none()
    }
    /// After a restart: skip the records the previous instance published (a
    /// prefix of the merged, time-ordered stream), without publishing.
    fn fast_forward(&mut self, to_skip: &mut [u64]) -> anyhow::Result<()> {
        loop {
            self.read_imu()?;
            self.read_gnss()?;
            let ti = self.next_imu.as_ref().map(|x| x.0.header.t_s);
            let tg = self.next_gnss.as_ref().map(|x| x.header.t_s);
            if ti.is_none() && tg.is_none() {
                return Ok(());
            }
            // the same choice as on_tick: IMU first on equal times
            let gnss_next = tg.is_some() && tg < ti.or(Some(f64::INFINITY));
            let port = if gnss_next { OUT_GNSS } else { OUT_IMU };
            match to_skip.get_mut(port) {
                Some(k) if *k > 0 => *k -= 1,
                _ => return Ok(()),
            }
            if gnss_next {
                self.next_gnss = None;
                self.n_gnss += 1;
            } else {
                let had_odo = self.next_imu.take().and_then(|x| x.1).is_some();
                self.n_imu += 1;
                if self.publish_odo && had_odo {
                    if let Some(k) = to_skip.get_mut(OUT_ODO) {
                        *k = k.saturating_sub(1);
                    }
                    self.n_odo += 1;
                }
            }
        }
    }
    /// Records skipped by `badinput: lenient`.
    fn rejected(&self) -> u64 {
        self.imu.reader().rejects().total() + self.gnss.as_ref().map_or(0, |g| g.rejects().total())
    }

    fn summary(&self) -> String {
        format!(
            "imu {} gnss {} odo {} | imu {} | skipped {}",
            self.n_imu,
            self.n_gnss,
            self.n_odo,
            self.imu.gaps(),
            self.rejected()
        )
    }
}

/// Write a small KF-GINS IMU + GNSS file pair (static trolley, then moving
/// north at `speed_mps`) for tests and the demo. Returns (imu, gnss) paths.
pub fn write_sample_pair(
    dir: &Path,
    seconds: f64,
    imu_hz: f64,
    speed_mps: f64,
) -> std::io::Result<(PathBuf, PathBuf)> {
    use std::io::Write;
    let imu_path = dir.join("imu.txt");
    let gnss_path = dir.join("gnss.txt");
    let mut w = std::io::BufWriter::new(std::fs::File::create(&imu_path)?);
    let dt = 1.0 / imu_hz;
    let n = (seconds * imu_hz).round() as u64;
    let sow0 = 345_600.0;
    for i in 0..=n {
        let t = sow0 + i as f64 * dt;
        // gravity reaction on z (FRD: specific force -g), earth rate ignored
        writeln!(
            w,
            "{t:.6} {:.12e} {:.12e} {:.12e} {:.12e} {:.12e} {:.12e}",
            1e-7,
            -2e-7,
            3e-7,
            1e-5,
            -1e-5,
            -9.80665 * dt
        )?;
    }
    w.flush()?;
    let mut g = std::io::BufWriter::new(std::fs::File::create(&gnss_path)?);
    let lat0 = 30.5;
    let lon0 = 114.3;
    let m_per_deg = 111_320.0;
    let n_g = seconds.floor() as u64;
    for k in 0..=n_g {
        let t = sow0 + k as f64;
        let lat = lat0 + speed_mps * k as f64 / m_per_deg;
        writeln!(g, "{t:.3} {lat:.10} {lon0:.10} 20.000 0.010 0.010 0.020")?;
    }
    g.flush()?;
    Ok((imu_path, gnss_path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Default)]
    struct Rec(Vec<(usize, f64)>);
    impl Output for Rec {
        fn publish(&mut self, port: usize, msg: MsgRef<'_>) {
            self.0.push((port, msg.header().t_s));
        }
    }

    fn ctx(dir: &Path) -> StageContext {
        StageContext {
            base_dir: dir.to_path_buf(),
            outputs_connected: vec![true, true, false],
            ..Default::default()
        }
    }

    #[test]
    fn replays_both_files_merged_in_time_order() {
        let d = tempfile::tempdir().unwrap();
        write_sample_pair(d.path(), 2.0, 100.0, 1.0).unwrap();
        let mut set = toml::Table::new();
        set.insert("imu_file".into(), "imu.txt".into());
        set.insert("gnss_file".into(), "gnss.txt".into());
        let mut s = KfginsSource::new(&set, &ctx(d.path())).unwrap();
        let mut out = Rec::default();
        while !s.finished() {
            s.on_tick(0.0, &mut out).unwrap();
        }
        let n_imu = out.0.iter().filter(|e| e.0 == OUT_IMU).count();
        let n_gnss = out.0.iter().filter(|e| e.0 == OUT_GNSS).count();
        assert_eq!((n_imu, n_gnss), (201, 3));
        for w in out.0.windows(2) {
            assert!(w[0].1 <= w[1].1);
        }
        // imu before gnss at equal time
        assert_eq!((out.0[0].0, out.0[1].0), (OUT_IMU, OUT_GNSS));
    }

    #[test]
    fn fast_forward_skips_the_published_prefix_of_the_merged_stream() {
        let d = tempfile::tempdir().unwrap();
        write_sample_pair(d.path(), 2.0, 100.0, 1.0).unwrap();
        let mut set = toml::Table::new();
        set.insert("imu_file".into(), "imu.txt".into());
        set.insert("gnss_file".into(), "gnss.txt".into());
        let all = {
            let mut s = KfginsSource::new(&set, &ctx(d.path())).unwrap();
            let mut out = Rec::default();
            while !s.finished() {
                s.on_tick(0.0, &mut out).unwrap();
            }
            out.0
        };
        // the previous instance published the first 120 of the merged stream
        let (imu, gnss) = all[..120].iter().fold((0u64, 0u64), |(i, g), e| {
            if e.0 == OUT_IMU {
                (i + 1, g)
            } else {
                (i, g + 1)
            }
        });
        let mut s = KfginsSource::new(&set, &ctx(d.path())).unwrap();
        let mut skip = [imu, gnss, 0];
        s.fast_forward(&mut skip).unwrap();
        assert_eq!(skip, [0, 0, 0]);
        let mut out = Rec::default();
        while !s.finished() {
            s.on_tick(0.0, &mut out).unwrap();
        }
        assert_eq!(out.0, all[120..].to_vec());
    }

    #[test]
    fn a_bad_line_names_file_and_line() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(
            d.path().join("imu.txt"),
            "# header\n1.0 0 0 0 0 0 0\n1.01 0 0 x 0 0 0\n",
        )
        .unwrap();
        let mut set = toml::Table::new();
        set.insert("imu_file".into(), "imu.txt".into());
        let c = StageContext {
            base_dir: d.path().to_path_buf(),
            outputs_connected: vec![true, false, false],
            ..Default::default()
        };
        let mut s = KfginsSource::new(&set, &c).unwrap();
        let mut out = Rec::default();
        let e = s.on_tick(0.0, &mut out).unwrap_err().to_string();
        assert!(e.contains("imu.txt:3: column 4"), "{e}");
    }

    #[test]
    fn gnss_errors_name_file_and_line_and_gps_week_offsets_time() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(
            d.path().join("imu.txt"),
            "10.0 0 0 0 0 0 0 1.5\n10.01 0 0 0 0 0 0 2.0\n",
        )
        .unwrap();
        std::fs::write(
            d.path().join("gnss.txt"),
            "10.0 30 114 20 0.01 0.01 0.02\n10.5 30 114 20 0.01 0.01 0.02\n11.0 95 114 20 0.01 0.01 0.02\n",
        )
        .unwrap();
        let mut set = toml::Table::new();
        set.insert("imu_file".into(), "imu.txt".into());
        set.insert("gnss_file".into(), "gnss.txt".into());
        set.insert("imudatalen".into(), toml::Value::Integer(8));
        set.insert("gps_week".into(), toml::Value::Integer(2000));
        let c = StageContext {
            base_dir: d.path().to_path_buf(),
            outputs_connected: vec![true, true, true],
            ..Default::default()
        };
        let mut s = KfginsSource::new(&set, &c).unwrap();
        #[derive(Default)]
        struct All(Vec<(usize, f64, f64)>);
        impl Output for All {
            fn publish(&mut self, port: usize, msg: MsgRef<'_>) {
                let v = match msg {
                    MsgRef::Odo(o) => o.ddist_m,
                    _ => 0.0,
                };
                self.0.push((port, msg.header().t_s, v));
            }
        }
        let mut out = All::default();
        let e = s.on_tick(0.0, &mut out).unwrap_err().to_string();
        assert!(e.contains("gnss.txt:3: column 2 (lat deg)"), "{e}");
        let w = 2000.0 * 604_800.0;
        // imu 10.0 + odo, gnss 10.0, imu 10.01 + odo (ddist = 2.0 m/s * 0.01 s)
        assert_eq!(out.0[0], (OUT_IMU, w + 10.0, 0.0));
        assert_eq!(out.0[1], (OUT_ODO, w + 10.0, 0.0));
        assert_eq!(out.0[2], (OUT_GNSS, w + 10.0, 0.0));
        assert_eq!((out.0[3].0, out.0[3].1), (OUT_IMU, w + 10.01));
        assert_eq!(out.0[4].0, OUT_ODO);
        assert!((out.0[4].2 - 2.0 * 0.01).abs() < 1e-9, "{:?}", out.0[4]);
        assert_eq!((out.0[5].0, out.0[5].1), (OUT_GNSS, w + 10.5));
        assert_eq!(out.0.len(), 6);
    }

    #[test]
    fn missing_file_is_a_setting_error() {
        let d = tempfile::tempdir().unwrap();
        let mut set = toml::Table::new();
        set.insert("imu_file".into(), "nope.txt".into());
        let e = KfginsSource::new(&set, &ctx(d.path())).err().unwrap();
        assert_eq!(e.downcast_ref::<SettingError>().unwrap().key, "imu_file");
    }
}
