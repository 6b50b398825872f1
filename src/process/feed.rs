//! The input side of `railnav process`: the IMU, GNSS and odometer records
//! in the order the engine takes them, with the IMU holes handled and the
//! bad-input policy applied ([`crate::io::kfgins`]), everything counted.

use crate::io::config::Config;
use crate::io::kfgins::{
    Aiding, BadInput, GnssLayout, GnssReader, ImuEnd, ImuReader, ImuStream, KfginsError, OdoLayout,
    OdoReader, Reason,
};
use crate::msg::{GnssFix, ImuSample, OdoSample};
use crate::nav::engine::imu_status;

use super::ProcessReport;

/// What [`feed`] gives the records to.
pub(super) trait Feed {
    fn gnss(&mut self, fix: &GnssFix);
    fn odo(&mut self, m: &OdoSample);
    fn imu(&mut self, imu: &ImuSample) -> anyhow::Result<()>;
}

/// The input files of a config, read in step.
struct Inputs {
    imu: ImuStream,
    gnss: Aiding<GnssLayout>,
    odo: Option<Aiding<OdoLayout>>,
}

impl Inputs {
    fn open(cfg: &Config) -> anyhow::Result<Self> {
        let p = cfg.bad_input;
        let imu = ImuReader::open_with_len(&cfg.imu_path, cfg.imu_columns)?.with_policy(p);
        let gnss = Aiding::new(GnssReader::open(&cfg.gnss_path)?, p, "GNSS");
        let odo = match &cfg.odo_path {
            Some(o) => Some(Aiding::new(OdoReader::open(o)?, p, "odometer")),
            None => None,
        };
        Ok(Self {
            imu: ImuStream::new(imu, Some(cfg.imu_gaps)),
            gnss,
            odo,
        })
    }

    /// Every count into `rep`.
    fn report(&self, rep: &mut ProcessReport) {
        rep.gaps = self.imu.gaps().clone();
        rep.rejects = *self.imu.reader().rejects();
        rep.rejects.merge(self.gnss.reader().rejects());
        rep.gnss_outside_span = self.gnss.outside_span;
        rep.gnss_after_end = self.gnss.after_end;
        if let Some(o) = &self.odo {
            rep.rejects.merge(o.reader().rejects());
            rep.odo_outside_span = o.outside_span;
            rep.odo_after_end = o.after_end;
        }
    }
}

/// Feed every input record in time order (each GNSS and odometer record
/// with t <= t_imu before that IMU sample), as the `kfgins_files` stage
/// publishes them; counts into `rep`. Returns the data time span processed, s.
pub(super) fn feed<F: Feed>(
    cfg: &Config,
    f: &mut F,
    rep: &mut ProcessReport,
    pb: &indicatif::ProgressBar,
) -> anyhow::Result<f64> {
    let mut inp = Inputs::open(cfg)?;
    let mut first_t: Option<f64> = None;
    let mut last_t = cfg.start_time_s;
    let mut first_imu: Option<ImuEnd> = None;
    let mut last_imu: Option<ImuEnd> = None;
    while let Some(rec) = inp.imu.next() {
        let r = rec?;
        let end = ImuEnd {
            t_s: r.t_s,
            line: inp.imu.reader().line_no(),
        };
        let first = *first_imu.get_or_insert(end);
        last_imu = Some(end);
        let read = r.status & imu_status::BRIDGED == 0;
        rep.imu_records += u64::from(read);
        if cfg.end_time_s.is_some_and(|e| r.t_s > e) {
            rep.imu_after_end += u64::from(read);
            continue;
        }
        while let Some(g) = inp.gnss.next_until(r.t_s, first) {
            rep.gnss_records += 1;
            f.gnss(&g?.to_msg());
        }
        if let Some(o) = &mut inp.odo {
            while let Some(x) = o.next_until(r.t_s, first) {
                rep.odo_records += 1;
                f.odo(&x?.to_msg());
            }
        }
        if let Some(m) = r.odo_msg() {
            if r.dt_s > 0.0 {
                f.odo(&m);
            }
        }
        f.imu(&r.to_msg())?;
        if r.t_s >= cfg.start_time_s {
            first_t.get_or_insert(r.t_s);
            last_t = r.t_s;
        }
        if rep.imu_records % 4096 == 0 {
            pb.set_position(((r.t_s - cfg.start_time_s).max(0.0) * 10.0) as u64);
            pb.set_message(format!("{:.0} s", r.t_s - cfg.start_time_s));
        }
    }
    inp.gnss.finish(last_imu)?;
    if let Some(o) = &mut inp.odo {
        o.finish(last_imu)?;
    }
    inp.report(rep);
    rep.gnss_records += rep.gnss_after_end;
    if rep.gnss_after_end > 0 {
        tracing::info!(
            gnss_after = rep.gnss_after_end,
            "GNSS records after the last IMU sample used (not used)"
        );
    }
    check_gnss_count(cfg, rep.gnss_records - rep.gnss_after_end, rep)?;
    Ok(first_t.map_or(0.0, |f| last_t - f))
}

/// Every mode of `railnav process` is aided by GNSS: fewer than two fixes
/// inside the processed span are refused (strict), or warned about and
/// counted under their reason in the report's rejects (lenient).
fn check_gnss_count(cfg: &Config, used: u64, rep: &mut ProcessReport) -> anyhow::Result<()> {
    if used >= 2 {
        return Ok(());
    }
    let e = KfginsError::Line {
        path: cfg.gnss_path.clone(),
        line: 0,
        reason: Reason::TooFewGnss,
        msg: format!(
            "{used} GNSS fixes inside the processed IMU span (expected at least 2: \
             mode {:?} is aided by GNSS)",
            cfg.keys.mode
        ),
    };
    if cfg.bad_input == BadInput::Strict {
        return Err(e.into());
    }
    tracing::warn!("badinput: lenient: {e}");
    rep.rejects.add(Reason::TooFewGnss);
    Ok(())
}
