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

mod readers;
mod writers;

pub use readers::*;
pub use writers::*;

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

/// File names of the `railnav process` outputs.
pub mod output_names {
    pub const FILTER_NAV: &str = "railnav_filter.nav";
    pub const SMOOTHED_NAV: &str = "railnav_smoothed.nav";
    pub const STD_FILE: &str = "railnav_std.txt";
    pub const IMU_ERR_FILE: &str = "railnav_imu_err.txt";
}
