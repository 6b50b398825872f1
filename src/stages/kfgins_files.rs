//! `kfgins_files`: the source of `railnav process` over a pipeline. Reads the
//! IMU, GNSS and (optional) odometer files with [`crate::io::kfgins`] — the
//! readers and record→message conversions of the direct path — and publishes
//! them in the order the direct path feeds the engine: for each IMU record,
//! first every GNSS and odometer record with t ≤ t_imu, then the odometer
//! sample of the IMU file's 8th column, then the IMU sample. IMU records
//! after `end_time_s` are not published; GNSS / odometer records after the
//! last published IMU record are counted and not published (the direct path
//! never gives them to the engine either).
//!
//! Settings: declared in `SETTINGS`, listed by `railnav stages kfgins_files`.
//! Relative paths resolve against the pipeline's directory.

use crate::io::kfgins::{GnssReader, GnssRecord, ImuReader, OdoReader, OdoRecord};
use crate::msg::{MsgKind, MsgRef};
use crate::stages::api::{
    DefaultIs, Output, PortSpec, Role, Setting, SettingError, Stage, StageContext, StageSpec, Ty,
};
use std::iter::Peekable;

pub const OUT_IMU: usize = 0;
pub const OUT_GNSS: usize = 1;
pub const OUT_ODO: usize = 2;

pub const SPEC: StageSpec = StageSpec {
    kind: "kfgins_files",
    description:
        "KF-GINS IMU + GNSS (+ odometer) files, in the order `railnav process` feeds its engine",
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
        DefaultIs::Required,
        "",
        "KF-GINS GNSS text file",
    ),
    Setting::new(
        "odo_file",
        Ty::Path,
        DefaultIs::Unset("no odometer file"),
        "",
        "odometer text file (t, speed)",
    ),
    Setting::new(
        "imudatalen",
        Ty::Count,
        DefaultIs::Count(7),
        "columns",
        "IMU file columns: 7, or 8 with the odometer speed",
    ),
    Setting::new(
        "end_time_s",
        Ty::Number,
        DefaultIs::Unset("the whole file"),
        "s of week",
        "IMU records after this time are not published",
    ),
    Setting::new(
        "batch",
        Ty::Count,
        DefaultIs::Count(4096),
        "records",
        "IMU records per tick (at least 1)",
    ),
];

pub struct KfginsFiles {
    imu: Option<ImuReader>,
    gnss: Peekable<GnssReader>,
    odo: Option<Peekable<OdoReader>>,
    end_time_s: Option<f64>,
    batch: usize,
    pub n_imu: u64,
    pub n_gnss: u64,
    pub n_odo: u64,
    /// IMU records after `end_time_s`.
    pub imu_after_end: u64,
    /// GNSS / odometer records after the last IMU record.
    pub aux_after_last_imu: u64,
    done: bool,
}

impl std::fmt::Debug for KfginsFiles {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.summary())
    }
}

impl KfginsFiles {
    pub fn new(settings: &toml::Table, ctx: &StageContext) -> anyhow::Result<Self> {
        let st = SPEC.read(settings)?;
        let path = |k: &str| -> anyhow::Result<Option<std::path::PathBuf>> {
            Ok(st.str(k)?.map(|p| ctx.base_dir.join(p)))
        };
        let imu_path = path("imu_file")?
            .ok_or_else(|| SettingError::new("imu_file", "missing (expected a path)"))?;
        let gnss_path = path("gnss_file")?
            .ok_or_else(|| SettingError::new("gnss_file", "missing (expected a path)"))?;
        let len = st.u64("imudatalen")? as usize;
        let imu = ImuReader::open_with_len(&imu_path, len)
            .map_err(|e| SettingError::new("imu_file", e.to_string()))?;
        let gnss = GnssReader::open(&gnss_path)
            .map_err(|e| SettingError::new("gnss_file", e.to_string()))?
            .peekable();
        let odo = match path("odo_file")? {
            Some(p) => Some(
                OdoReader::open(&p)
                    .map_err(|e| SettingError::new("odo_file", e.to_string()))?
                    .peekable(),
            ),
            None => None,
        };
        let batch = st.u64("batch")?.max(1) as usize;
        Ok(Self {
            imu: Some(imu),
            gnss,
            odo,
            end_time_s: st.opt_f64("end_time_s")?,
            batch,
            n_imu: 0,
            n_gnss: 0,
            n_odo: 0,
            imu_after_end: 0,
            aux_after_last_imu: 0,
            done: false,
        })
    }

    fn finish_files(&mut self) -> anyhow::Result<()> {
        for g in self.gnss.by_ref() {
            g?;
            self.aux_after_last_imu += 1;
        }
        if let Some(o) = &mut self.odo {
            for x in o.by_ref() {
                x?;
                self.aux_after_last_imu += 1;
            }
        }
        self.imu = None;
        self.done = true;
        Ok(())
    }
}

impl Stage for KfginsFiles {
    fn on_tick(&mut self, _now_s: f64, out: &mut dyn Output) -> anyhow::Result<()> {
        for _ in 0..self.batch {
            let Some(imu) = self.imu.as_mut() else {
                return Ok(());
            };
            let Some(r) = imu.next() else {
                return self.finish_files();
            };
            let r = r?;
            if self.end_time_s.is_some_and(|e| r.t_s > e) {
                self.imu_after_end += 1;
                continue;
            }
            while let Some(g) = self
                .gnss
                .next_if(|g| g.as_ref().map_or(true, |g: &GnssRecord| g.t_s <= r.t_s))
            {
                let fix = g?.to_msg();
                out.publish(OUT_GNSS, MsgRef::Gnss(&fix));
                self.n_gnss += 1;
            }
            if let Some(o) = &mut self.odo {
                while let Some(x) =
                    o.next_if(|x| x.as_ref().map_or(true, |x: &OdoRecord| x.t_s <= r.t_s))
                {
                    let m = x?.to_msg();
                    out.publish(OUT_ODO, MsgRef::Odo(&m));
                    self.n_odo += 1;
                }
            }
            if let Some(m) = r.odo_msg() {
                if r.dt_s > 0.0 {
                    out.publish(OUT_ODO, MsgRef::Odo(&m));
                    self.n_odo += 1;
                }
            }
            let m = r.to_msg();
            out.publish(OUT_IMU, MsgRef::Imu(&m));
            self.n_imu += 1;
        }
        Ok(())
    }

    fn finished(&self) -> bool {
        self.done
    }

    fn summary(&self) -> String {
        format!(
            "imu {} gnss {} odo {} | imu after endtime {} | gnss/odo after the last imu {}",
            self.n_imu, self.n_gnss, self.n_odo, self.imu_after_end, self.aux_after_last_imu
        )
    }
}
