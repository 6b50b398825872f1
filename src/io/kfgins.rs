//! KF-GINS text formats: streaming readers (IMU, GNSS, .nav) and writers
//! (.nav, std, IMU error).
//!
//! Layouts (columns separated by any run of commas, spaces or tabs; blank
//! lines and comment lines starting with `#`, `%` or `//` are skipped):
//!
//! - **IMU** (`imudatalen` >= 7 columns): `t [s of week], dθx, dθy, dθz [rad],
//!   dvx, dvy, dvz [m/s]` — increments over (t − dt, t], body front-right-down.
//!   As in KF-GINS, an 8th column, when `imudatalen` >= 8, is the odometer
//!   forward speed in m/s; further columns are ignored.
//! - **GNSS**, 7 columns: `t, lat [deg], lon [deg], h [m], σN, σE, σD [m]`;
//!   or 13 columns: `t, lat, lon, h, vN, vE, vD [m/s], σN, σE, σD [m],
//!   σvN, σvE, σvD [m/s]` (the order KF-GINS's loader reads).
//! - **odometer** (railnav), 3 columns: `t, ddist [m] (signed distance over
//!   (t − dt, t]), speed [m/s]`, or 2 columns `t, speed [m/s]` (ddist = speed·dt).
//! - **.nav**, 11 columns: `week, sow [s], lat, lon [deg], h [m],
//!   vN, vE, vD [m/s], roll, pitch, yaw [deg]`.
//! - **std** (written), 22 columns, as KF-GINS: `t, σ(pos NED) m, σ(vel NED)
//!   m/s, σ(φ) deg, σ(b_g) deg/h, σ(b_a) mGal, σ(s_g) ppm, σ(s_a) ppm`.
//! - **IMU error** (written), 13 columns: `t, b_g deg/h, b_a mGal, s_g ppm,
//!   s_a ppm`.
//!
//! Records are in SI units (rad, m, m/s): user units are converted here, once.
//! The internal time `t_s` is the file's seconds-of-week column; the GPS week
//! is kept aside (from the config, or the first column of a .nav file).
//!
//! Readers never panic: every malformed line gives a [`KfginsError::Line`]
//! naming the file, the 1-based line number and what was expected. Readers
//! reuse one line buffer, so they do not allocate per record.

use std::fmt;
use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

/// Degrees to radians.
pub const DEG_TO_RAD: f64 = std::f64::consts::PI / 180.0;
/// Radians to degrees.
pub const RAD_TO_DEG: f64 = 180.0 / std::f64::consts::PI;
/// deg/h to rad/s.
pub const DEG_H_TO_RADPS: f64 = DEG_TO_RAD / 3600.0;
/// mGal to m/s² (1 Gal = 1 cm/s²).
pub const MGAL_TO_MPS2: f64 = 1e-5;
/// ppm to a dimensionless factor.
pub const PPM: f64 = 1e-6;

/// Maximum number of columns parsed from one line (more are an error).
pub const MAX_COLUMNS: usize = 32;

/// Errors of the KF-GINS readers and writers.
#[derive(Debug, thiserror::Error)]
pub enum KfginsError {
    /// The file could not be opened, read or written.
    #[error("{path}: {what}: {source}")]
    Io {
        path: PathBuf,
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
    /// A line did not match the expected layout.
    #[error("{path}:{line}: {msg}")]
    Line {
        path: PathBuf,
        line: u64,
        msg: String,
    },
}

impl KfginsError {
    /// 1-based line number, for line errors.
    pub fn line(&self) -> Option<u64> {
        match self {
            KfginsError::Line { line, .. } => Some(*line),
            KfginsError::Io { .. } => None,
        }
    }
}

/// One IMU increment record, SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuRecord {
    /// Seconds of week, s.
    pub t_s: f64,
    /// Angle increment over (t − dt, t], rad.
    pub dtheta_rad: [f64; 3],
    /// Velocity increment over (t − dt, t], m/s.
    pub dvel_mps: [f64; 3],
    /// t minus the previous record's t, s (0 for the first record).
    pub dt_s: f64,
    /// Odometer forward speed (8th column when `imudatalen` >= 8), m/s.
    pub odo_speed_mps: Option<f64>,
}

/// One GNSS record, SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssRecord {
    /// Seconds of week, s.
    pub t_s: f64,
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub h_m: f64,
    /// Position std north/east/down, m.
    pub pos_std_ned_m: [f64; 3],
    /// Velocity NED, m/s (13-column layout only).
    pub vel_ned_mps: Option<[f64; 3]>,
    /// Velocity std NED, m/s (13-column layout only).
    pub vel_std_ned_mps: Option<[f64; 3]>,
}

/// One .nav record (KF-GINS 11-column layout), SI units.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NavRecord {
    /// GPS week (0 when unknown, as KF-GINS writes).
    pub week: u32,
    /// Seconds of week, s.
    pub t_s: f64,
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub h_m: f64,
    pub vel_ned_mps: [f64; 3],
    /// Roll, pitch, yaw, rad.
    pub att_rpy_rad: [f64; 3],
}

/// Line tokenizer and number parser shared by the readers.
#[doc(hidden)]
pub struct LineSource {
    path: PathBuf,
    reader: Box<dyn BufRead + Send>,
    buf: String,
    line_no: u64,
    vals: [f64; MAX_COLUMNS],
}

impl fmt::Debug for LineSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("LineSource")
            .field("path", &self.path)
            .field("line_no", &self.line_no)
            .finish()
    }
}

fn is_sep(c: char) -> bool {
    c == ',' || c == ' ' || c == '\t' || c == '\r' || c == '\n'
}

impl LineSource {
    fn open(path: &Path) -> Result<Self, KfginsError> {
        let f = File::open(path).map_err(|e| KfginsError::Io {
            path: path.to_path_buf(),
            what: "cannot open for reading",
            source: e,
        })?;
        Ok(Self::from_reader(
            path,
            Box::new(BufReader::with_capacity(1 << 16, f)),
        ))
    }

    fn from_reader(path: &Path, reader: Box<dyn BufRead + Send>) -> Self {
        Self {
            path: path.to_path_buf(),
            reader,
            buf: String::with_capacity(256),
            line_no: 0,
            vals: [0.0; MAX_COLUMNS],
        }
    }

    fn err(&self, msg: String) -> KfginsError {
        KfginsError::Line {
            path: self.path.clone(),
            line: self.line_no,
            msg,
        }
    }

    /// Reads the next data line and parses its numbers into `self.vals`.
    /// Returns the number of columns, or None at end of file. `names` gives the
    /// column meaning for error messages (index beyond: "column N").
    fn next_line(&mut self, names: &[&str]) -> Option<Result<usize, KfginsError>> {
        loop {
            self.buf.clear();
            match self.reader.read_line(&mut self.buf) {
                Ok(0) => return None,
                Ok(_) => {}
                Err(e) => {
                    return Some(Err(KfginsError::Io {
                        path: self.path.clone(),
                        what: "read error",
                        source: e,
                    }))
                }
            }
            self.line_no += 1;
            let s = self
                .buf
                .trim_matches(|c: char| c.is_whitespace() || c == '\u{feff}');
            if s.is_empty() || s.starts_with('#') || s.starts_with('%') || s.starts_with("//") {
                continue;
            }
            let mut n = 0usize;
            for tok in s.split(is_sep).filter(|t| !t.is_empty()) {
                if n >= MAX_COLUMNS {
                    let msg = format!(
                        "too many columns (more than {MAX_COLUMNS}); expected {}",
                        names.len()
                    );
                    return Some(Err(self.err(msg)));
                }
                match tok.parse::<f64>() {
                    Ok(v) if v.is_finite() => self.vals[n] = v,
                    Ok(_) => {
                        let msg = format!(
                            "column {} ({}): '{}' is not a finite number",
                            n + 1,
                            names.get(n).copied().unwrap_or("extra column"),
                            tok
                        );
                        return Some(Err(self.err(msg)));
                    }
                    Err(_) => {
                        let msg = format!(
                            "column {} ({}): cannot parse '{}' as a number",
                            n + 1,
                            names.get(n).copied().unwrap_or("extra column"),
                            tok
                        );
                        return Some(Err(self.err(msg)));
                    }
                }
                n += 1;
            }
            return Some(Ok(n));
        }
    }
}

/// One text layout: the column names its messages use, and how the numbers
/// of one line become a record (with the per-file state its checks need,
/// e.g. the previous time). [`TextReader`] does the rest, once for all.
pub trait Layout {
    type Record;
    /// Column meanings for error messages while parsing a line.
    const NAMES: &'static [&'static str];
    /// The record from the `n` numbers of the current line (`src.vals`).
    #[doc(hidden)]
    fn record(&mut self, src: &LineSource, n: usize) -> Result<Self::Record, KfginsError>;
}

/// Streaming reader of one KF-GINS text layout ([`ImuReader`],
/// [`GnssReader`], [`OdoReader`], [`NavReader`]). After the first error it
/// returns `None`: one bad line ends the file, with its message.
#[derive(Debug)]
pub struct TextReader<L> {
    src: LineSource,
    layout: L,
    failed: bool,
}

impl<L: Layout> TextReader<L> {
    fn from_source(src: LineSource, layout: L) -> Self {
        Self {
            src,
            layout,
            failed: false,
        }
    }

    /// Line number (1-based) of the record returned last.
    pub fn line_no(&self) -> u64 {
        self.src.line_no
    }
}

impl<L: Layout> Iterator for TextReader<L> {
    type Item = Result<L::Record, KfginsError>;
    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let r = match self.src.next_line(L::NAMES)? {
            Ok(n) => self.layout.record(&self.src, n),
            Err(e) => Err(e),
        };
        self.failed = r.is_err();
        Some(r)
    }
}

/// The strictly increasing time of a file's records.
#[derive(Debug, Default)]
pub struct Clock {
    prev_t_s: Option<f64>,
}

impl Clock {
    /// `t_s` minus the previous record's time (0 for the first record), or
    /// the error for a time that does not increase.
    fn step(&mut self, src: &LineSource, t_s: f64) -> Result<f64, KfginsError> {
        let dt_s = match self.prev_t_s {
            None => 0.0,
            Some(p) if t_s > p => t_s - p,
            Some(p) => {
                return Err(src.err(format!(
                    "time {t_s} s is not after the previous record's {p} s (expected strictly increasing time)"
                )))
            }
        };
        self.prev_t_s = Some(t_s);
        Ok(dt_s)
    }
}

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
            return Err(src.err(msg));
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
        return Err(src.err(format!(
            "column {col} (lat deg): {lat_deg} is outside [-90, 90] (expected degrees)"
        )));
    }
    if !(-360.0..=360.0).contains(&lon_deg) {
        return Err(src.err(format!(
            "column {} (lon deg): {lon_deg} is outside [-360, 360] (expected degrees)",
            col + 1
        )));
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

    fn record(&mut self, src: &LineSource, n: usize) -> Result<GnssRecord, KfginsError> {
        if n != 7 && n != 13 {
            return Err(src.err(format!(
                "expected 7 columns (t s, lat lon deg, h m, σN σE σD m) or 13 columns \
                 (t, lat, lon, h, vN vE vD m/s, σN σE σD m, σvN σvE σvD m/s), found {n}"
            )));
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
                return Err(src.err(format!(
                    "column {} ({}): std {} must be positive",
                    c + 1,
                    names[c],
                    v[c]
                )));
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

    fn record(&mut self, src: &LineSource, n: usize) -> Result<OdoRecord, KfginsError> {
        if n != 2 && n != 3 {
            return Err(src.err(format!(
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

    fn record(&mut self, src: &LineSource, n: usize) -> Result<NavRecord, KfginsError> {
        if n != 11 {
            return Err(src.err(format!(
                "expected 11 columns (week, sow s, lat lon deg, h m, vN vE vD m/s, roll pitch yaw deg), found {n}"
            )));
        }
        let v = &src.vals;
        let w = v[0];
        if w < 0.0 || w.fract() != 0.0 || w > u32::MAX as f64 {
            return Err(src.err(format!(
                "column 1 (week): {w} is not a non-negative integer GPS week"
            )));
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

/// Buffered text writer with the path kept for error messages.
#[derive(Debug)]
struct TextOut {
    path: PathBuf,
    w: BufWriter<File>,
    rows: u64,
}

impl TextOut {
    fn create(path: &Path) -> Result<Self, KfginsError> {
        let f = File::create(path).map_err(|e| KfginsError::Io {
            path: path.to_path_buf(),
            what: "cannot create",
            source: e,
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            w: BufWriter::with_capacity(1 << 16, f),
            rows: 0,
        })
    }
    fn io(&self, e: std::io::Error) -> KfginsError {
        KfginsError::Io {
            path: self.path.clone(),
            what: "write error",
            source: e,
        }
    }
    fn flush(&mut self) -> Result<(), KfginsError> {
        self.w.flush().map_err(|e| self.io(e))
    }
}

/// Writer of the KF-GINS 11-column .nav layout.
///
/// Format per row: `week sow lat lon h vN vE vD roll pitch yaw` separated by
/// one space; week as an integer, sow with 6 decimals, lat/lon in degrees with
/// 12 decimals (1e-12° ≈ 0.1 µm), h with 6 decimals (µm), velocities with 9,
/// angles in degrees with 9. Deterministic: same input, same bytes.
#[derive(Debug)]
pub struct NavWriter {
    out: TextOut,
    week: u32,
}

impl NavWriter {
    /// Creates (truncates) `path`; `week` is written in the first column.
    pub fn create(path: impl AsRef<Path>, week: u32) -> Result<Self, KfginsError> {
        Ok(Self {
            out: TextOut::create(path.as_ref())?,
            week,
        })
    }

    /// Writes one row. `t_s` is seconds of week.
    pub fn write(
        &mut self,
        t_s: f64,
        lat_rad: f64,
        lon_rad: f64,
        h_m: f64,
        vel_ned_mps: &[f64; 3],
        att_rpy_rad: &[f64; 3],
    ) -> Result<(), KfginsError> {
        let r = writeln!(
            self.out.w,
            "{} {:.6} {:.12} {:.12} {:.6} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}",
            self.week,
            t_s,
            lat_rad * RAD_TO_DEG,
            lon_rad * RAD_TO_DEG,
            h_m,
            vel_ned_mps[0],
            vel_ned_mps[1],
            vel_ned_mps[2],
            att_rpy_rad[0] * RAD_TO_DEG,
            att_rpy_rad[1] * RAD_TO_DEG,
            att_rpy_rad[2] * RAD_TO_DEG,
        );
        r.map_err(|e| self.out.io(e))?;
        self.out.rows += 1;
        Ok(())
    }

    /// Writes a [`NavRecord`] (its `week` is ignored: the writer's week is used).
    pub fn write_record(&mut self, r: &NavRecord) -> Result<(), KfginsError> {
        self.write(
            r.t_s,
            r.lat_rad,
            r.lon_rad,
            r.h_m,
            &r.vel_ned_mps,
            &r.att_rpy_rad,
        )
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.out.rows
    }

    pub fn flush(&mut self) -> Result<(), KfginsError> {
        self.out.flush()
    }
}

/// Writer of the KF-GINS 22-column std file from the 21 state std (SI:
/// m, m/s, rad, rad/s, m/s², dimensionless), converted to KF-GINS units
/// (m, m/s, deg, deg/h, mGal, ppm, ppm).
#[derive(Debug)]
pub struct StdWriter {
    out: TextOut,
}

/// Factor converting each of the 21 SI std to KF-GINS output units.
pub const STD_OUTPUT_FACTORS: [f64; 21] = {
    let mut f = [1.0; 21];
    let mut i = 6;
    while i < 9 {
        f[i] = RAD_TO_DEG;
        i += 1;
    }
    while i < 12 {
        f[i] = RAD_TO_DEG * 3600.0;
        i += 1;
    }
    while i < 15 {
        f[i] = 1e5;
        i += 1;
    }
    while i < 21 {
        f[i] = 1e6;
        i += 1;
    }
    f
};

impl StdWriter {
    pub fn create(path: impl AsRef<Path>) -> Result<Self, KfginsError> {
        Ok(Self {
            out: TextOut::create(path.as_ref())?,
        })
    }

    /// Writes `t_s` and the 21 std (SI). 12 significant decimals in
    /// scientific notation, so sub-µm std survive.
    pub fn write(&mut self, t_s: f64, std_si: &[f64; 21]) -> Result<(), KfginsError> {
        let w = &mut self.out.w;
        let mut r = write!(w, "{t_s:.6}");
        for (s, f) in std_si.iter().zip(STD_OUTPUT_FACTORS.iter()) {
            if r.is_err() {
                break;
            }
            r = write!(w, " {:.9e}", s * f);
        }
        if r.is_ok() {
            r = writeln!(w);
        }
        r.map_err(|e| self.out.io(e))?;
        self.out.rows += 1;
        Ok(())
    }

    pub fn rows(&self) -> u64 {
        self.out.rows
    }

    pub fn flush(&mut self) -> Result<(), KfginsError> {
        self.out.flush()
    }
}

/// Writer of the KF-GINS 13-column IMU error file (deg/h, mGal, ppm, ppm).
#[derive(Debug)]
pub struct ImuErrWriter {
    out: TextOut,
}

impl ImuErrWriter {
    pub fn create(path: impl AsRef<Path>) -> Result<Self, KfginsError> {
        Ok(Self {
            out: TextOut::create(path.as_ref())?,
        })
    }

    /// Writes one row from SI values (rad/s, m/s², dimensionless).
    pub fn write(
        &mut self,
        t_s: f64,
        gyro_bias_radps: &[f64; 3],
        acc_bias_mps2: &[f64; 3],
        gyro_scale: &[f64; 3],
        acc_scale: &[f64; 3],
    ) -> Result<(), KfginsError> {
        let g = gyro_bias_radps.map(|x| x / DEG_H_TO_RADPS);
        let a = acc_bias_mps2.map(|x| x / MGAL_TO_MPS2);
        let sg = gyro_scale.map(|x| x / PPM);
        let sa = acc_scale.map(|x| x / PPM);
        let r = writeln!(
            self.out.w,
            "{:.6} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}",
            t_s, g[0], g[1], g[2], a[0], a[1], a[2], sg[0], sg[1], sg[2], sa[0], sa[1], sa[2]
        );
        r.map_err(|e| self.out.io(e))?;
        self.out.rows += 1;
        Ok(())
    }

    pub fn rows(&self) -> u64 {
        self.out.rows
    }

    pub fn flush(&mut self) -> Result<(), KfginsError> {
        self.out.flush()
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

// ---------------------------------------------------------------- messages

impl ImuRecord {
    /// The channel message (t_s = seconds of week, as in the file).
    pub fn to_msg(&self) -> crate::msg::ImuSample {
        crate::msg::ImuSample {
            header: crate::msg::Header {
                t_s: self.t_s,
                ..Default::default()
            },
            dtheta_rad: self.dtheta_rad,
            dvel_mps: self.dvel_mps,
            dt_s: self.dt_s,
            status: 0,
            _pad: 0,
        }
    }

    /// The odometer message of the 8th column (`imudatalen` >= 8): the speed
    /// times the sample interval, as KF-GINS does.
    pub fn odo_msg(&self) -> Option<crate::msg::OdoSample> {
        self.odo_speed_mps.map(|v| crate::msg::OdoSample {
            header: crate::msg::Header {
                t_s: self.t_s,
                ..Default::default()
            },
            ddist_m: v * self.dt_s,
            dt_s: self.dt_s,
            speed_mps: v,
            status: 0,
            _pad: 0,
        })
    }
}

impl GnssRecord {
    /// The channel message. KF-GINS files carry no fix quality: a fix with a
    /// std is taken as usable (`RTK_FIXED`); the filter weights it by its std.
    pub fn to_msg(&self) -> crate::msg::GnssFix {
        crate::msg::GnssFix {
            header: crate::msg::Header {
                t_s: self.t_s,
                ..Default::default()
            },
            lat_rad: self.lat_rad,
            lon_rad: self.lon_rad,
            h_m: self.h_m,
            pos_std_ned_m: self.pos_std_ned_m,
            vel_ned_mps: self.vel_ned_mps.unwrap_or([0.0; 3]),
            vel_std_ned_mps: self.vel_std_ned_mps.unwrap_or([0.0; 3]),
            has_vel: u8::from(self.vel_ned_mps.is_some()),
            quality: crate::msg::gnss_quality::RTK_FIXED,
            n_sats: 0,
            _pad: [0; 5],
        }
    }
}

impl OdoRecord {
    pub fn to_msg(&self) -> crate::msg::OdoSample {
        crate::msg::OdoSample {
            header: crate::msg::Header {
                t_s: self.t_s,
                ..Default::default()
            },
            ddist_m: self.ddist_m,
            dt_s: self.dt_s,
            speed_mps: self.speed_mps,
            status: 0,
            _pad: 0,
        }
    }
}

// ------------------------------------------------------- rows from messages

impl NavWriter {
    /// One row of a navigation state (filter or smoothed file).
    pub fn write_nav(&mut self, n: &crate::msg::NavState) -> Result<(), KfginsError> {
        self.write(
            n.header.t_s,
            n.lat_rad,
            n.lon_rad,
            n.h_m,
            &n.vel_ned_mps,
            &n.att_rpy_rad,
        )
    }
}

impl StdWriter {
    /// One row of a filter epoch: √diag(P⁺).
    pub fn write_epoch(&mut self, ep: &crate::msg::FilterEpoch) -> Result<(), KfginsError> {
        use crate::msg::N_STATES;
        let mut std = [0.0; N_STATES];
        for (i, s) in std.iter_mut().enumerate() {
            *s = ep.p_plus[i * N_STATES + i].max(0.0).sqrt();
        }
        self.write(ep.header.t_s, &std)
    }
}

impl ImuErrWriter {
    /// One row of a filter epoch: the best estimate of the sensor errors,
    /// nominal + filtered error (x⁺ − fed back), with the feedback convention
    /// of `nav::state::apply_error_state` (b ← b + δb).
    pub fn write_epoch(&mut self, ep: &crate::msg::FilterEpoch) -> Result<(), KfginsError> {
        let x = |i: usize| ep.x_plus[i] - ep.dx_fed_back[i];
        let mut bg = ep.gyro_bias_radps;
        let mut ba = ep.acc_bias_mps2;
        let mut sg = ep.gyro_scale;
        let mut sa = ep.acc_scale;
        for i in 0..3 {
            bg[i] += x(9 + i);
            ba[i] += x(12 + i);
            sg[i] += x(15 + i);
            sa[i] += x(18 + i);
        }
        self.write(ep.header.t_s, &bg, &ba, &sg, &sa)
    }
}

/// File names of the `railnav process` outputs.
pub mod output_names {
    pub const FILTER_NAV: &str = "railnav_filter.nav";
    pub const SMOOTHED_NAV: &str = "railnav_smoothed.nav";
    pub const STD_FILE: &str = "railnav_std.txt";
    pub const IMU_ERR_FILE: &str = "railnav_imu_err.txt";
}
