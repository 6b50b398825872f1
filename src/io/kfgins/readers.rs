//! The streaming readers of the KF-GINS input files (IMU, GNSS, odometer,
//! .nav): one [`Layout`] per file kind.

use super::*;

const IMU_NAMES: [&str; 8] = [
    "t s",
    "dθx rad",
    "dθy rad",
    "dθz rad",
    "dvx m/s",
    "dvy m/s",
    "dvz m/s",
    "odometer speed m/s",
];

/// The KF-GINS IMU layout (`imudatalen` >= 7 columns).
#[derive(Debug)]
pub struct ImuLayout {
    min_cols: usize,
    clock: Clock,
}

/// Streaming reader of a KF-GINS IMU text file.
pub type ImuReader = TextReader<ImuLayout>;

impl TextReader<ImuLayout> {
    /// Opens an IMU file with at least 7 columns.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, KfginsError> {
        Self::open_with_len(path, 7)
    }

    /// Opens an IMU file whose lines have at least `imudatalen` columns
    /// (KF-GINS `imudatalen`, >= 7). With `imudatalen` >= 8 the 8th column is
    /// read as the odometer speed.
    pub fn open_with_len(path: impl AsRef<Path>, imudatalen: usize) -> Result<Self, KfginsError> {
        let path = path.as_ref();
        if !(7..=MAX_COLUMNS).contains(&imudatalen) {
            return Err(KfginsError::Line {
                path: path.to_path_buf(),
                line: 0,
                reason: Reason::Setting,
                msg: format!("imudatalen must be in 7..={MAX_COLUMNS}, got {imudatalen}"),
            });
        }
        Ok(Self::from_source(
            LineSource::open(path)?,
            ImuLayout {
                min_cols: imudatalen,
                clock: Clock::default(),
            },
        ))
    }

    /// Reads from any buffered reader; `path` is only used in messages.
    pub fn from_reader(
        path: impl AsRef<Path>,
        reader: Box<dyn BufRead + Send>,
        imudatalen: usize,
    ) -> Self {
        Self::from_source(
            LineSource::from_reader(path.as_ref(), reader),
            ImuLayout {
                min_cols: imudatalen.clamp(7, MAX_COLUMNS),
                clock: Clock::default(),
            },
        )
    }
}

impl Layout for ImuLayout {
    type Record = ImuRecord;
    const NAMES: &'static [&'static str] = &IMU_NAMES;
    const REQUIRED: Option<&'static str> =
        Some("IMU increments: t s, dθx dθy dθz rad, dvx dvy dvz m/s");

    fn record(&mut self, src: &LineSource, n: usize) -> Result<ImuRecord, KfginsError> {
        if n < self.min_cols {
            let msg = if self.min_cols == 7 {
                format!(
                    "expected at least 7 columns (t s, dθx dθy dθz rad, dvx dvy dvz m/s), found {n}"
                )
            } else {
                format!(
                    "expected at least {} columns (imudatalen; t s, dθx dθy dθz rad, dvx dvy dvz m/s, odometer speed m/s, ...), found {n}",
                    self.min_cols
                )
            };
            return Err(src.err(Reason::Columns, msg));
        }
        let v = &src.vals;
        let t_s = v[0];
        let dt_s = self.clock.step(src, t_s)?;
        Ok(ImuRecord {
            t_s,
            dtheta_rad: [v[1], v[2], v[3]],
            dvel_mps: [v[4], v[5], v[6]],
            dt_s,
            odo_speed_mps: if self.min_cols >= 8 { Some(v[7]) } else { None },
            status: 0,
        })
    }
}

const GNSS_NAMES_7: [&str; 7] = ["t s", "lat deg", "lon deg", "h m", "σN m", "σE m", "σD m"];
/// Column names used while parsing, before the layout (7 or 13) is known.
const GNSS_PARSE_NAMES: [&str; 13] = [
    "t s",
    "lat deg",
    "lon deg",
    "h m",
    "σN m (7 col) / vN m/s (13 col)",
    "σE m (7 col) / vE m/s (13 col)",
    "σD m (7 col) / vD m/s (13 col)",
    "σN m",
    "σE m",
    "σD m",
    "σvN m/s",
    "σvE m/s",
    "σvD m/s",
];
const GNSS_NAMES_13: [&str; 13] = [
    "t s", "lat deg", "lon deg", "h m", "vN m/s", "vE m/s", "vD m/s", "σN m", "σE m", "σD m",
    "σvN m/s", "σvE m/s", "σvD m/s",
];

/// Checks latitude and longitude in degrees; `col` is the 1-based column
/// of the latitude (longitude follows it).
fn check_latlon(
    src: &LineSource,
    col: usize,
    lat_deg: f64,
    lon_deg: f64,
) -> Result<(), KfginsError> {
    if !(-90.0..=90.0).contains(&lat_deg) {
        return Err(src.err(
            Reason::Range,
            format!("column {col} (lat deg): {lat_deg} is outside [-90, 90] (expected degrees)"),
        ));
    }
    if !(-360.0..=360.0).contains(&lon_deg) {
        return Err(src.err(
            Reason::Range,
            format!(
                "column {} (lon deg): {lon_deg} is outside [-360, 360] (expected degrees)",
                col + 1
            ),
        ));
    }
    Ok(())
}

/// The KF-GINS GNSS layout (7 or 13 columns).
#[derive(Debug, Default)]
pub struct GnssLayout {
    clock: Clock,
}

/// Streaming reader of a KF-GINS GNSS text file (7 or 13 columns).
pub type GnssReader = TextReader<GnssLayout>;

impl TextReader<GnssLayout> {
    pub fn open(path: impl AsRef<Path>) -> Result<Self, KfginsError> {
        Ok(Self::from_source(
            LineSource::open(path.as_ref())?,
            GnssLayout::default(),
        ))
    }

    /// Reads from any buffered reader; `path` is only used in messages.
    pub fn from_reader(path: impl AsRef<Path>, reader: Box<dyn BufRead + Send>) -> Self {
        Self::from_source(
            LineSource::from_reader(path.as_ref(), reader),
            GnssLayout::default(),
        )
    }
}

impl Layout for GnssLayout {
    type Record = GnssRecord;
    const NAMES: &'static [&'static str] = &GNSS_PARSE_NAMES;
    const REQUIRED: Option<&'static str> = Some("GNSS fixes: t s, lat lon deg, h m, σN σE σD m");

    fn record(&mut self, src: &LineSource, n: usize) -> Result<GnssRecord, KfginsError> {
        if n != 7 && n != 13 {
            return Err(src.err(
                Reason::Columns,
                format!(
                    "expected 7 columns (t s, lat lon deg, h m, σN σE σD m) or 13 columns \
                 (t, lat, lon, h, vN vE vD m/s, σN σE σD m, σvN σvE σvD m/s), found {n}"
                ),
            ));
        }
        let v = &src.vals;
        check_latlon(src, 2, v[1], v[2])?;
        let (std_at, names): (usize, &[&str]) = if n == 7 {
            (4, &GNSS_NAMES_7)
        } else {
            (7, &GNSS_NAMES_13)
        };
        let std_cols: &[usize] = if n == 7 {
            &[4, 5, 6]
        } else {
            &[7, 8, 9, 10, 11, 12]
        };
        for &c in std_cols {
            if v[c] <= 0.0 {
                return Err(src.err(
                    Reason::Range,
                    format!(
                        "column {} ({}): std {} must be positive",
                        c + 1,
                        names[c],
                        v[c]
                    ),
                ));
            }
        }
        let t_s = v[0];
        self.clock.step(src, t_s)?;
        let (vel, vel_std) = if n == 13 {
            (Some([v[4], v[5], v[6]]), Some([v[10], v[11], v[12]]))
        } else {
            (None, None)
        };
        Ok(GnssRecord {
            t_s,
            lat_rad: v[1] * DEG_TO_RAD,
            lon_rad: v[2] * DEG_TO_RAD,
            h_m: v[3],
            pos_std_ned_m: [v[std_at], v[std_at + 1], v[std_at + 2]],
            vel_ned_mps: vel,
            vel_std_ned_mps: vel_std,
        })
    }
}

const ODO_NAMES: [&str; 3] = ["t s", "ddist m (3 col) / speed m/s (2 col)", "speed m/s"];

/// One odometer record, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdoRecord {
    /// Seconds of week, s.
    pub t_s: f64,
    /// Signed distance over (t − dt, t], m.
    pub ddist_m: f64,
    /// t minus the previous record's t (0 for the first), s.
    pub dt_s: f64,
    /// Forward speed, m/s.
    pub speed_mps: f64,
}

/// railnav's odometer layout (2 or 3 columns).
#[derive(Debug, Default)]
pub struct OdoLayout {
    clock: Clock,
}

/// Streaming reader of an odometer text file (2 or 3 columns).
pub type OdoReader = TextReader<OdoLayout>;

impl TextReader<OdoLayout> {
    pub fn open(path: impl AsRef<Path>) -> Result<Self, KfginsError> {
        Ok(Self::from_source(
            LineSource::open(path.as_ref())?,
            OdoLayout::default(),
        ))
    }
}

impl Layout for OdoLayout {
    type Record = OdoRecord;
    const NAMES: &'static [&'static str] = &ODO_NAMES;
    const REQUIRED: Option<&'static str> = Some("odometer records: t s, ddist m, speed m/s");

    fn record(&mut self, src: &LineSource, n: usize) -> Result<OdoRecord, KfginsError> {
        if n != 2 && n != 3 {
            return Err(src.err(Reason::Columns, format!(
                "expected 3 columns (t s, ddist m, speed m/s) or 2 columns (t s, speed m/s), found {n}"
            )));
        }
        let v = &src.vals;
        let t_s = v[0];
        let dt_s = self.clock.step(src, t_s)?;
        let (ddist_m, speed_mps) = if n == 3 {
            (v[1], v[2])
        } else {
            (v[1] * dt_s, v[1])
        };
        Ok(OdoRecord {
            t_s,
            ddist_m,
            dt_s,
            speed_mps,
        })
    }
}

/// Time (first column) of the last data line of a text file, reading only
/// its tail (KF-GINS `endtime()`); None for a file without data lines.
pub fn last_time_of_file(path: impl AsRef<Path>) -> Result<Option<f64>, KfginsError> {
    use std::io::{Read, Seek, SeekFrom};
    let path = path.as_ref();
    let io = |what: &'static str| {
        move |e| KfginsError::Io {
            path: path.to_path_buf(),
            what,
            source: e,
        }
    };
    let mut f = File::open(path).map_err(io("cannot open for reading"))?;
    let len = f.metadata().map_err(io("cannot stat"))?.len();
    let take = len.min(64 * 1024);
    f.seek(SeekFrom::Start(len - take))
        .map_err(io("cannot seek"))?;
    let mut buf = Vec::with_capacity(take as usize);
    f.read_to_end(&mut buf).map_err(io("read error"))?;
    let text = String::from_utf8_lossy(&buf);
    for line in text.lines().rev() {
        let t = line.trim();
        if t.is_empty() || t.starts_with('#') || t.starts_with('%') || t.starts_with("//") {
            continue;
        }
        if let Some(tok) = t.split(is_sep).find(|x| !x.is_empty()) {
            if let Ok(v) = tok.parse::<f64>() {
                return Ok(Some(v));
            }
        }
        return Ok(None);
    }
    Ok(None)
}

const NAV_NAMES: [&str; 11] = [
    "week",
    "sow s",
    "lat deg",
    "lon deg",
    "h m",
    "vN m/s",
    "vE m/s",
    "vD m/s",
    "roll deg",
    "pitch deg",
    "yaw deg",
];

/// The KF-GINS .nav layout (11 columns).
#[derive(Debug, Default)]
pub struct NavLayout;

/// Streaming reader of a KF-GINS .nav file (11 columns).
pub type NavReader = TextReader<NavLayout>;

impl TextReader<NavLayout> {
    pub fn open(path: impl AsRef<Path>) -> Result<Self, KfginsError> {
        Ok(Self::from_source(
            LineSource::open(path.as_ref())?,
            NavLayout,
        ))
    }

    /// Reads from any buffered reader; `path` is only used in messages.
    pub fn from_reader(path: impl AsRef<Path>, reader: Box<dyn BufRead + Send>) -> Self {
        Self::from_source(LineSource::from_reader(path.as_ref(), reader), NavLayout)
    }
}

impl Layout for NavLayout {
    type Record = NavRecord;
    const NAMES: &'static [&'static str] = &NAV_NAMES;
    const REQUIRED: Option<&'static str> = None;

    fn record(&mut self, src: &LineSource, n: usize) -> Result<NavRecord, KfginsError> {
        if n != 11 {
            return Err(src.err(Reason::Columns, format!(
                "expected 11 columns (week, sow s, lat lon deg, h m, vN vE vD m/s, roll pitch yaw deg), found {n}"
            )));
        }
        let v = &src.vals;
        let w = v[0];
        if w < 0.0 || w.fract() != 0.0 || w > u32::MAX as f64 {
            return Err(src.err(
                Reason::Range,
                format!("column 1 (week): {w} is not a non-negative integer GPS week"),
            ));
        }
        check_latlon(src, 3, v[2], v[3])?;
        Ok(NavRecord {
            week: w as u32,
            t_s: v[1],
            lat_rad: v[2] * DEG_TO_RAD,
            lon_rad: v[3] * DEG_TO_RAD,
            h_m: v[4],
            vel_ned_mps: [v[5], v[6], v[7]],
            att_rpy_rad: [v[8] * DEG_TO_RAD, v[9] * DEG_TO_RAD, v[10] * DEG_TO_RAD],
        })
    }
}

/// Reads a whole IMU file into memory (convenience for tools and tests).
pub fn read_imu_file(
    path: impl AsRef<Path>,
    imudatalen: usize,
) -> Result<Vec<ImuRecord>, KfginsError> {
    ImuReader::open_with_len(path, imudatalen)?.collect()
}

/// Reads a whole GNSS file into memory.
pub fn read_gnss_file(path: impl AsRef<Path>) -> Result<Vec<GnssRecord>, KfginsError> {
    GnssReader::open(path)?.collect()
}

/// Reads a whole .nav file into memory.
pub fn read_nav_file(path: impl AsRef<Path>) -> Result<Vec<NavRecord>, KfginsError> {
    NavReader::open(path)?.collect()
}
