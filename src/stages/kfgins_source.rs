//! `kfgins_source`: reads a KF-GINS IMU text file (and optionally a GNSS text
//! file) and publishes `ImuSample` / `GnssFix` (and `OdoSample` from the IMU
//! file's 8th column when `imudatalen = 8`, or from a KF-GINS odometer file
//! `odo_file`), merged in time order (on equal times: IMU, GNSS, odometer
//! file).
//!
//! Settings: declared in `SETTINGS`, listed by `railnav stages kfgins_source`.
//!
//! File layouts (KF-GINS): IMU `t dθx dθy dθz [rad] dvx dvy dvz [m/s] [odo m/s]`,
//! GNSS `t lat lon [deg] h [m] σN σE σD [m]` (7 columns) or with velocity
//! `t lat lon h vN vE vD σN σE σD σvN σvE σvD` (13 columns).
//!
//! Parsing is [`crate::io::kfgins`]'s ([`ImuReader`], [`GnssReader`]): every
//! malformed line is an error naming the file, the line and what was expected.

use std::path::{Path, PathBuf};

use crate::io::kfgins::{GnssReader, ImuReader, ImuStream, OdoReader};
use crate::io::pace::Pacer;
use crate::msg::*;
use crate::stages::api::{
    rate, DefaultIs, Output, PortSpec, Role, Setting, SettingError, Stage, StageContext, StageSpec,
    Ty, RATE_SETTING,
};
use crate::stages::kfgins_files::{input_policy, INPUT_POLICY_SETTINGS};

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
    settings: SETTINGS,
    role: Role::Source,
};

const SETTINGS: &[Setting] = &[
    Setting::new(
        "imu_file",
        Ty::Path,
        DefaultIs::Required,
        "",
        "KF-GINS IMU text file",
    ),
    Setting::new(
        "gnss_file",
        Ty::Path,
        DefaultIs::Unset("no GNSS"),
        "",
        "KF-GINS GNSS text file (needs output `gnss`)",
    ),
    Setting::new(
        "odo_file",
        Ty::Path,
        DefaultIs::Unset("no odometer file"),
        "",
        "KF-GINS odometer file (`t ddist dt` or `t speed` lines, as `railnav process` reads it; needs output `odo`, not with imudatalen = 8)",
    ),
    Setting::new(
        "imudatalen",
        Ty::Count,
        DefaultIs::Count(7),
        "columns",
        "IMU file columns: 7, or 8 with the odometer speed (output `odo`)",
    ),
    Setting::new(
        "gps_week",
        Ty::Count,
        DefaultIs::Required,
        "weeks",
        "GPS week of the files' seconds of week (the KF-GINS config's `gpsweek`): t_s = week·604800 + seconds of week; 0 only for continuous GPS seconds",
    ),
    Setting::new(
        "batch",
        Ty::Count,
        DefaultIs::Count(1024),
        "records",
        "records per wake (at least 1)",
    ),
    RATE_SETTING,
    INPUT_POLICY_SETTINGS[0],
    INPUT_POLICY_SETTINGS[1],
    INPUT_POLICY_SETTINGS[2],
    INPUT_POLICY_SETTINGS[3],
];

use crate::msg::GPS_WEEK_S as WEEK_S;

/// Why `gps_week` has no default: without it every time would be read as
/// week 0 (1980), silently.
const WEEK_REQUIRED: &str = "required: the GPS week of the files' seconds of week \
     (the KF-GINS config's `gpsweek`); 0 only if the files' times are already \
     continuous GPS seconds";

pub struct KfginsSource {
    imu: ImuStream,
    gnss: Option<GnssReader>,
    odo: Option<OdoReader>,
    week_s: f64,
    batch: usize,
    pacer: Pacer,
    publish_odo: bool,
    next_imu: Option<(ImuSample, Option<OdoSample>)>,
    next_gnss: Option<GnssFix>,
    next_odo: Option<OdoSample>,
    imu_done: bool,
    gnss_done: bool,
    odo_done: bool,
    n_imu: u64,
    n_gnss: u64,
    n_odo: u64,
}

impl KfginsSource {
    pub fn new(settings: &toml::Table, ctx: &StageContext) -> anyhow::Result<Self> {
        let st = SPEC.read(settings)?;
        let (policy, gap_policy) = input_policy(settings)?;
        let resolve = |p: &str| -> PathBuf {
            let p = Path::new(p);
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                ctx.base_dir.join(p)
            }
        };
        let imudatalen = st.u64("imudatalen")? as usize;
        if imudatalen != 7 && imudatalen != 8 {
            return Err(SettingError::new(
                "imudatalen",
                "expected 7 or 8 (8: odometer speed column)",
            )
            .into());
        }
        let imu_path = resolve(st.req_str("imu_file")?);
        let imu = ImuReader::open_with_len(&imu_path, imudatalen)
            .map_err(|e| SettingError::new("imu_file", e.to_string()))?
            .with_policy(policy);
        let imu = ImuStream::new(imu, gap_policy);
        let gnss = match st.str("gnss_file")? {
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
        let odo = match st.str("odo_file")? {
            Some(o) if imudatalen == 8 => {
                let m = format!("`{o}` given, but the IMU file's 8th column is the odometer already (imudatalen = 8)");
                return Err(SettingError::new("odo_file", m).into());
            }
            Some(_) if !odo_connected => {
                return Err(SettingError::new(
                    "odo_file",
                    "given but output `odo` is not connected",
                )
                .into());
            }
            Some(o) => Some(
                OdoReader::open(resolve(o))
                    .map_err(|e| SettingError::new("odo_file", e.to_string()))?,
            ),
            None => None,
        };
        if odo_connected && imudatalen != 8 && odo.is_none() {
            return Err(SettingError::new(
                "imudatalen",
                "output `odo` needs imudatalen = 8 or an `odo_file`",
            )
            .into());
        }
        let week_s = st
            .opt_u64("gps_week")?
            .map(|w| w as f64 * WEEK_S)
            .ok_or_else(|| SettingError::new("gps_week", WEEK_REQUIRED))?;
        Ok(Self {
            imu,
            gnss_done: gnss.is_none(),
            gnss,
            odo_done: odo.is_none(),
            odo,
            week_s,
            batch: st.u64("batch")?.max(1) as usize,
            pacer: Pacer::new(rate(&st, ctx.live)?),
            publish_odo: odo_connected,
            next_imu: None,
            next_gnss: None,
            next_odo: None,
            imu_done: false,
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

    fn read_odo(&mut self) -> anyhow::Result<()> {
        if self.next_odo.is_some() || self.odo_done {
            return Ok(());
        }
        let Some(o) = self.odo.as_mut() else {
            return Ok(());
        };
        match o.next() {
            None => self.odo_done = true,
            Some(Err(e)) => return Err(e.into()),
            Some(Ok(r)) => {
                let mut m = r.to_msg();
                m.header.t_s += self.week_s;
                self.next_odo = Some(m);
            }
        }
        Ok(())
    }

    /// The stream whose record is next (IMU, then GNSS, then the odometer
    /// file on equal times) and its time; None at the end of all files.
    fn next_stream(&mut self) -> anyhow::Result<Option<(usize, f64)>> {
        self.read_imu()?;
        self.read_gnss()?;
        self.read_odo()?;
        let cands = [
            (OUT_IMU, self.next_imu.as_ref().map(|x| x.0.header.t_s)),
            (OUT_GNSS, self.next_gnss.as_ref().map(|x| x.header.t_s)),
            (OUT_ODO, self.next_odo.as_ref().map(|x| x.header.t_s)),
        ];
        let mut best: Option<(usize, f64)> = None;
        for (port, t) in cands {
            if let Some(t) = t {
                if best.is_none_or(|(_, bt)| t < bt) {
                    best = Some((port, t));
                }
            }
        }
        Ok(best)
    }
}

impl Stage for KfginsSource {
    fn on_tick(&mut self, now_s: f64, out: &mut dyn Output) -> anyhow::Result<()> {
        for _ in 0..self.batch {
            let Some((port, t)) = self.next_stream()? else {
                return Ok(());
            };
            if !self.pacer.due(now_s, t) {
                return Ok(()); // not due yet
            }
            // IMU first on equal times: the sample at t brings the state to t,
            // then the fix at t updates it (timesync orders ties the same way).
            match port {
                OUT_GNSS => {
                    if let Some(g) = self.next_gnss.take() {
                        out.publish(OUT_GNSS, MsgRef::Gnss(&g));
                        self.n_gnss += 1;
                    }
                }
                OUT_ODO => {
                    if let Some(o) = self.next_odo.take() {
                        out.publish(OUT_ODO, MsgRef::Odo(&o));
                        self.n_odo += 1;
                    }
                }
                _ => {
                    if let Some((imu, odo)) = self.next_imu.take() {
                        out.publish(OUT_IMU, MsgRef::Imu(&imu));
                        self.n_imu += 1;
                        if let (true, Some(o)) = (self.publish_odo, odo) {
                            out.publish(OUT_ODO, MsgRef::Odo(&o));
                            self.n_odo += 1;
                        }
                    }
                }
            }
        }
        Ok(())
    }
    fn finished(&self) -> bool {
        self.imu_done
            && self.gnss_done
            && self.odo_done
            && self.next_imu.is_none()
            && self.next_gnss.is_none()
            && self.next_odo.is_none()
    }
    /// After a restart: skip the records the previous instance published (a
    /// prefix of the merged, time-ordered stream), without publishing.
    fn fast_forward(&mut self, to_skip: &mut [u64]) -> anyhow::Result<()> {
        // the same choice as on_tick
        while let Some((port, _)) = self.next_stream()? {
            match to_skip.get_mut(port) {
                Some(k) if *k > 0 => *k -= 1,
                _ => return Ok(()),
            }
            match port {
                OUT_GNSS => {
                    self.next_gnss = None;
                    self.n_gnss += 1;
                }
                OUT_ODO => {
                    self.next_odo = None;
                    self.n_odo += 1;
                }
                _ => {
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
        Ok(())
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
        set.insert("gps_week".into(), toml::Value::Integer(0));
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
        set.insert("gps_week".into(), toml::Value::Integer(0));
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

    /// An odometer file is merged in time order (IMU, GNSS, odometer on
    /// equal times), and fast-forward skips its prefix as well.
    #[test]
    fn an_odometer_file_is_merged_and_fast_forwarded() {
        let d = tempfile::tempdir().unwrap();
        write_sample_pair(d.path(), 2.0, 100.0, 1.0).unwrap();
        let odo: String = (0..=40)
            .map(|k| format!("{:.3} 0.05 0.05\n", 345_600.0 + 0.05 * k as f64))
            .collect();
        std::fs::write(d.path().join("odo.txt"), odo).unwrap();
        let mut set = toml::Table::new();
        set.insert("imu_file".into(), "imu.txt".into());
        set.insert("gnss_file".into(), "gnss.txt".into());
        set.insert("odo_file".into(), "odo.txt".into());
        set.insert("gps_week".into(), 0.into());
        let c = StageContext {
            outputs_connected: vec![true, true, true],
            ..ctx(d.path())
        };
        let run = |skip: Option<[u64; 3]>| {
            let mut s = KfginsSource::new(&set, &c).unwrap();
            if let Some(mut k) = skip {
                s.fast_forward(&mut k).unwrap();
                assert_eq!(k, [0, 0, 0]);
            }
            let mut out = Rec::default();
            while !s.finished() {
                s.on_tick(0.0, &mut out).unwrap();
            }
            out.0
        };
        let all = run(None);
        assert_eq!(all.iter().filter(|e| e.0 == OUT_ODO).count(), 41);
        for w in all.windows(2) {
            assert!(w[0].1 <= w[1].1);
            if w[0].1 == w[1].1 {
                assert!(w[0].0 < w[1].0, "{w:?}");
            }
        }
        let mut k = [0u64; 3];
        for e in &all[..150] {
            k[e.0] += 1;
        }
        assert_eq!(run(Some(k)), all[150..].to_vec());
        // the odometer column and an odometer file at once is refused
        set.insert("imudatalen".into(), 8.into());
        let e = KfginsSource::new(&set, &c).err().unwrap();
        assert_eq!(e.downcast_ref::<SettingError>().unwrap().key, "odo_file");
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
        set.insert("gps_week".into(), toml::Value::Integer(0));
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

    #[test]
    fn a_source_without_a_gps_week_is_a_setting_error() {
        let d = tempfile::tempdir().unwrap();
        write_sample_pair(d.path(), 1.0, 100.0, 1.0).unwrap();
        let mut set = toml::Table::new();
        set.insert("imu_file".into(), "imu.txt".into());
        set.insert("gnss_file".into(), "gnss.txt".into());
        let e = KfginsSource::new(&set, &ctx(d.path())).err().unwrap();
        let e = e.downcast_ref::<SettingError>().unwrap();
        assert_eq!(e.key, "gps_week");
        assert!(e.to_string().contains("gpsweek"), "{e}");
        set.insert("gps_week".into(), toml::Value::Integer(-1));
        assert!(KfginsSource::new(&set, &ctx(d.path())).is_err());
    }
}
