//! Processing configuration: a KF-GINS YAML config as it is (same keys, same
//! units), plus railnav's extension keys, or railnav's own TOML form of the
//! same settings. Everything is converted to SI here, once.
//!
//! # KF-GINS keys (YAML, user units as in KF-GINS)
//! | key | unit | SI field |
//! |---|---|---|
//! | `imupath`, `gnsspath`, `outputpath` | path | [`Config::imu_path`] ... |
//! | `imudatalen` | columns (>= 7) | [`Config::imu_columns`] |
//! | `imudatarate` | Hz | [`Config::imu_rate_hz`] |
//! | `starttime`, `endtime` | s of week (`endtime: -1` = to the end) | [`Config::start_time_s`], [`Config::end_time_s`] |
//! | `initpos` | [lat deg, lon deg, h m] | rad, rad, m |
//! | `initvel` | [vN, vE, vD] m/s | m/s |
//! | `initatt` | [roll, pitch, yaw] deg | rad |
//! | `initgyrbias` | deg/h | rad/s |
//! | `initaccbias` | mGal | m/s² |
//! | `initgyrscale`, `initaccscale` | ppm | 1 |
//! | `initposstd` | m (N, E, D) | m |
//! | `initvelstd` | m/s | m/s |
//! | `initattstd` | deg | rad |
//! | `initbgstd` (optional, default `imunoise.gbstd`) | deg/h | rad/s |
//! | `initbastd` (optional, default `imunoise.abstd`) | mGal | m/s² |
//! | `initsgstd` (optional, default `imunoise.gsstd`) | ppm | 1 |
//! | `initsastd` (optional, default `imunoise.asstd`) | ppm | 1 |
//! | `imunoise.arw` | deg/√h | rad/√s |
//! | `imunoise.vrw` | m/s/√h | m/s/√s |
//! | `imunoise.gbstd` | deg/h | rad/s |
//! | `imunoise.abstd` | mGal | m/s² |
//! | `imunoise.gsstd`, `imunoise.asstd` | ppm | 1 |
//! | `imunoise.corrtime` | h | s |
//! | `antlever` | [f, r, d] m | m |
//!
//! # Extension keys (KF-GINS ignores them), with defaults
//! | key | unit | default |
//! |---|---|---|
//! | `mode` | `gnss_ins` \| `nhc` | `gnss_ins` |
//! | `wheellever` | [f, r, d] m, IMU to rail contact point | [0, 0, 0] |
//! | `installangle` | [roll, pitch, yaw] deg, IMU to trolley frame | [0, 0, 0] |
//! | `nhcstd` | [lateral, vertical] m/s (one number: both) | [0.001, 0.0005] (see docs/nav.md, "NHC noise") |
//! | `nhcrate` | Hz (NHC update rate) | 20 |
//! | `nhcplay` | [lateral, vertical] m (one number: both): rms displacement of the wheel point relative to the rail behind the NHC's violation (play, rocking); NHC mode adds its leak to the published P⁺ (a consider term the smoother takes off; docs/nav.md, "Consistency") | [0, 0] (not modelled) |
//! | `nhcdeweight` | true \| false: an NHC innovation beyond the χ² gate is applied with R inflated to the gate (true) or rejected (false) | true |
//! | `odopath` | path of an odometer file `t, ddist m, speed m/s` (empty = none) | none |
//! | `odostd` | m/s (checked > 0 only with an `odopath`) | 0.05 |
//! | `truthpath` | reference .nav (IMU centre) for accuracy figures (empty = none) | none |
//! | `gnssvel` | true \| false (use GNSS velocity of 13-column files) | false (as KF-GINS) |
//! | `gnsscorrtime` | s, correlation time τ of the GNSS position error (see `gnsscorrmodel`; `cross_track`: each fix's cross-track variance × min((1+ρ)/(1−ρ), 1 + T²/(5τΔt)), ρ = e^(−Δt/τ), T since the first fix); 0 = white (as KF-GINS) | 150 (see docs/nav.md, "GNSS error correlation", "Consistency") |
//! | `gnsscorrmodel` | `adaptive` (both modes, every track-frame axis: variance × ((1 − c) + c·(1 + aρ)/(1 − aρ)), a = 1 − g for the filter's own gain g on that axis, a fixed point) \| `cross_track` (NHC mode only, across the track only, the ramped factor of `gnsscorrtime`'s line) | `adaptive` (see docs/nav.md, "Consistency") |
//! | `gnsscorrfrac` | c in [0, 1], the correlated part of each fix's variance (`adaptive` only) | 0.5 |
//! | `odoscalestd` | ppm, odometer scale-factor error std (the 21 states have no odometer scale): speed variance (odostd² + (σ_ε v)²) × `odo::scale_error_multiplier`; 0 = white (the odometer as before) | 1000 |
//! | `smoother` | `none` \| `rts` \| `fixed_lag` | `rts` |
//! | `fixedlag` | s (lag of the fixed-lag smoother) | 30 |
//! | `align` | `config` (initial state as given) \| `static` (levelling + gyrocompassing; the trolley stands still for `aligntime`) \| `gnss_track` (in motion: heading from the GNSS track once faster than `alignspeed`) | `config` (as KF-GINS) |
//! | `aligntime` | s (static alignment window, from `starttime`) | 60 |
//! | `alignspeed` | m/s (minimum speed for the GNSS-track alignment) | 0.5 |
//! | `gpsweek` | GPS week written in the .nav files | the week of `truthpath`'s first row if given, else 0 (as KF-GINS) |
//!
//! Relative input paths are resolved as KF-GINS does (against the current
//! directory) when that file exists, otherwise against the config file's
//! directory; `outputpath` follows the inputs (the config file's directory
//! when an input was found there).
//!
//! # TOML form
//! The same settings, in sections, with the unit in each name; see
//! [`TOML_KEYS`] for the exact mapping and [`Config::to_toml`] for a writer.
//! Unknown keys are an error in TOML (railnav's own form) and a logged,
//! counted warning in YAML (KF-GINS files may carry other tools' keys).
//!
//! Every error names the file, the line (when known) and the key.

use crate::io::kfgins::{DEG_H_TO_RADPS, DEG_TO_RAD, MGAL_TO_MPS2, PPM};
use serde_json::Value;
use std::fmt;
use std::path::{Path, PathBuf};

/// Which aiding the run uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// GNSS (position, optionally velocity) only.
    GnssIns,
    /// GNSS plus the non-holonomic constraints of the trolley (paper eq. 20–22).
    Nhc,
}

/// Smoother used by `railnav process`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SmootherKind {
    None,
    Rts,
    FixedLag,
}

/// Initial nominal state and sensor errors, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitState {
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub h_m: f64,
    pub vel_ned_mps: [f64; 3],
    pub att_rpy_rad: [f64; 3],
    pub gyro_bias_radps: [f64; 3],
    pub acc_bias_mps2: [f64; 3],
    pub gyro_scale: [f64; 3],
    pub acc_scale: [f64; 3],
}

/// Initial standard deviations, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitStd {
    pub pos_ned_m: [f64; 3],
    pub vel_ned_mps: [f64; 3],
    pub att_rad: [f64; 3],
    pub gyro_bias_radps: [f64; 3],
    pub acc_bias_mps2: [f64; 3],
    pub gyro_scale: [f64; 3],
    pub acc_scale: [f64; 3],
}

impl InitStd {
    /// The 21 initial std in state order (δr, δv, φ, b_g, b_a, s_g, s_a).
    pub fn as_state_std(&self) -> [f64; 21] {
        let mut s = [0.0; 21];
        let groups = [
            self.pos_ned_m,
            self.vel_ned_mps,
            self.att_rad,
            self.gyro_bias_radps,
            self.acc_bias_mps2,
            self.gyro_scale,
            self.acc_scale,
        ];
        for (g, vals) in groups.iter().enumerate() {
            s[3 * g..3 * g + 3].copy_from_slice(vals);
        }
        s
    }
}

/// IMU noise model, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuNoise {
    /// Angle random walk, rad/√s.
    pub arw_rad_sqrt_s: [f64; 3],
    /// Velocity random walk, m/s/√s.
    pub vrw_mps_sqrt_s: [f64; 3],
    /// Gyro bias Gauss–Markov std, rad/s.
    pub gyro_bias_std_radps: [f64; 3],
    /// Accelerometer bias Gauss–Markov std, m/s².
    pub acc_bias_std_mps2: [f64; 3],
    /// Gyro scale-factor Gauss–Markov std (1).
    pub gyro_scale_std: [f64; 3],
    /// Accelerometer scale-factor Gauss–Markov std (1).
    pub acc_scale_std: [f64; 3],
    /// Correlation time of all Gauss–Markov sensor errors, s.
    pub corr_time_s: f64,
}

/// A loaded configuration, SI units.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// The file it was read from.
    pub source: PathBuf,
    pub imu_path: PathBuf,
    pub gnss_path: PathBuf,
    pub output_path: PathBuf,
    pub odo_path: Option<PathBuf>,
    /// Reference trajectory (.nav, IMU centre) for accuracy figures (`truthpath`).
    pub truth_path: Option<PathBuf>,
    /// Columns of the IMU file (`imudatalen`).
    pub imu_columns: usize,
    pub imu_rate_hz: f64,
    /// Start of processing, s of week.
    pub start_time_s: f64,
    /// End of processing, s of week (None = end of the IMU file).
    pub end_time_s: Option<f64>,
    pub gps_week: u32,
    pub init: InitState,
    pub init_std: InitStd,
    pub imu_noise: ImuNoise,
    /// GNSS antenna lever arm in the body frame (front, right, down), m.
    pub ant_lever_m: [f64; 3],
    pub mode: Mode,
    /// IMU to rail contact point, body frame, m.
    pub wheel_lever_m: [f64; 3],
    /// IMU-to-trolley mounting angles (roll, pitch, yaw), rad.
    pub install_angle_rad: [f64; 3],
    /// NHC noise std [lateral, vertical], m/s.
    pub nhc_std_mps: [f64; 2],
    /// NHC update rate, Hz.
    pub nhc_rate_hz: f64,
    /// Wheel play displacement rms [lateral, vertical], m (0 = not modelled).
    pub nhc_play_m: [f64; 2],
    /// NHC beyond the gate: de-weight (true) or reject (false).
    pub nhc_deweight: bool,
    /// Odometer speed noise std, m/s.
    pub odo_std_mps: f64,
    /// Use the GNSS velocity (13-column GNSS files).
    pub gnss_vel: bool,
    /// Correlation time of the GNSS position error, s (0 = white).
    pub gnss_corr_time_s: f64,
    /// How the GNSS correlation enters the filter.
    pub gnss_corr_model: GnssCorrModel,
    /// Correlated fraction of each fix's variance (adaptive model).
    pub gnss_corr_frac: f64,
    /// Odometer scale-factor error std (dimensionless; 0 = white odometer).
    pub odo_scale_std: f64,
    pub smoother: SmootherKind,
    /// Fixed-lag smoother lag, s.
    pub fixed_lag_s: f64,
    /// Initial alignment (`align`, `aligntime`, `alignspeed`).
    pub align: crate::nav::config::AlignMode,
    /// Keys present in the YAML file that railnav does not know (warned).
    pub unknown_keys: Vec<String>,
}

/// Error of config loading: file, line (0 when unknown), key, message.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    pub path: PathBuf,
    pub line: usize,
    pub key: String,
    pub msg: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.path.display())?;
        if self.line > 0 {
            write!(f, ":{}", self.line)?;
        }
        if self.key.is_empty() {
            write!(f, ": {}", self.msg)
        } else {
            write!(f, ": key '{}': {}", self.key, self.msg)
        }
    }
}

impl std::error::Error for ConfigError {}

/// Syntax of a config file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Syntax {
    Yaml,
    Toml,
}

/// Canonical key (the KF-GINS / YAML dotted name) and its TOML name
/// (`section.key`), with the user unit both share.
pub const TOML_KEYS: &[(&str, &str)] = &[
    ("imupath", "files.imu"),
    ("gnsspath", "files.gnss"),
    ("outputpath", "files.output"),
    ("odopath", "files.odo"),
    ("truthpath", "files.truth"),
    ("imudatalen", "imu.columns"),
    ("imudatarate", "imu.rate_hz"),
    ("starttime", "time.start_s"),
    ("endtime", "time.end_s"),
    ("gpsweek", "time.gps_week"),
    ("initpos", "init.pos_deg_deg_m"),
    ("initvel", "init.vel_mps"),
    ("initatt", "init.att_deg"),
    ("initgyrbias", "init.gyro_bias_deg_h"),
    ("initaccbias", "init.acc_bias_mgal"),
    ("initgyrscale", "init.gyro_scale_ppm"),
    ("initaccscale", "init.acc_scale_ppm"),
    ("initposstd", "init_std.pos_m"),
    ("initvelstd", "init_std.vel_mps"),
    ("initattstd", "init_std.att_deg"),
    ("initbgstd", "init_std.gyro_bias_deg_h"),
    ("initbastd", "init_std.acc_bias_mgal"),
    ("initsgstd", "init_std.gyro_scale_ppm"),
    ("initsastd", "init_std.acc_scale_ppm"),
    ("imunoise.arw", "imu_noise.arw_deg_sqrt_h"),
    ("imunoise.vrw", "imu_noise.vrw_mps_sqrt_h"),
    ("imunoise.gbstd", "imu_noise.gyro_bias_std_deg_h"),
    ("imunoise.abstd", "imu_noise.acc_bias_std_mgal"),
    ("imunoise.gsstd", "imu_noise.gyro_scale_std_ppm"),
    ("imunoise.asstd", "imu_noise.acc_scale_std_ppm"),
    ("imunoise.corrtime", "imu_noise.corr_time_h"),
    ("antlever", "lever.antenna_m"),
    ("wheellever", "lever.wheel_m"),
    ("installangle", "aiding.install_angle_deg"),
    ("mode", "aiding.mode"),
    ("nhcstd", "aiding.nhc_std_mps"),
    ("nhcrate", "aiding.nhc_rate_hz"),
    ("nhcplay", "aiding.nhc_play_m"),
    ("nhcdeweight", "aiding.nhc_deweight"),
    ("odostd", "aiding.odo_std_mps"),
    ("gnssvel", "aiding.gnss_vel"),
    ("gnsscorrtime", "aiding.gnss_corr_time_s"),
    ("gnsscorrmodel", "aiding.gnss_corr_model"),
    ("gnsscorrfrac", "aiding.gnss_corr_frac"),
    ("odoscalestd", "aiding.odo_scale_std_ppm"),
    ("smoother", "smoother.kind"),
    ("fixedlag", "smoother.lag_s"),
    ("align", "align.kind"),
    ("aligntime", "align.static_s"),
    ("alignspeed", "align.min_speed_mps"),
];

use crate::nav::config::{GnssCorrModel, DEFAULT_GNSS_CORR_FRAC, DEFAULT_ODO_SCALE_STD};
/// Extension-key defaults (documented in the module docs).
pub use crate::nav::config::{DEFAULT_GNSS_CORR_TIME_S, DEFAULT_NHC_RATE_HZ, DEFAULT_NHC_STD_MPS};
pub const DEFAULT_ODO_STD_MPS: f64 = 0.05;
pub const DEFAULT_FIXED_LAG_S: f64 = 30.0;
pub const DEFAULT_ALIGN_STATIC_S: f64 = 60.0;
pub const DEFAULT_ALIGN_MIN_SPEED_MPS: f64 = 0.5;

/// A parsed document with key lookup and line numbers.
struct Doc<'a> {
    path: &'a Path,
    text: &'a str,
    syntax: Syntax,
    root: Value,
}

impl<'a> Doc<'a> {
    fn err(&self, key: &str, msg: impl Into<String>) -> ConfigError {
        ConfigError {
            path: self.path.to_path_buf(),
            line: self.line_of(key),
            key: self.display_key(key).to_string(),
            msg: msg.into(),
        }
    }

    /// Key as the user wrote it (TOML name for TOML files).
    fn display_key(&self, canon: &'a str) -> &'a str {
        match self.syntax {
            Syntax::Yaml => canon,
            Syntax::Toml => toml_name(canon).unwrap_or(canon),
        }
    }

    fn get(&self, canon: &str) -> Option<&Value> {
        let dotted = match self.syntax {
            Syntax::Yaml => canon,
            Syntax::Toml => toml_name(canon)?,
        };
        let mut v = &self.root;
        for part in dotted.split('.') {
            v = v.as_object()?.get(part)?;
        }
        if v.is_null() {
            None
        } else {
            Some(v)
        }
    }

    /// 1-based line of a key, 0 if not found.
    fn line_of(&self, canon: &str) -> usize {
        let dotted = match self.syntax {
            Syntax::Yaml => canon,
            Syntax::Toml => toml_name(canon).unwrap_or(canon),
        };
        let parts: Vec<&str> = dotted.split('.').collect();
        match self.syntax {
            Syntax::Yaml => yaml_key_line(self.text, &parts),
            Syntax::Toml => toml_key_line(self.text, &parts),
        }
    }

    fn f64_of(&self, key: &str, v: &Value) -> Result<f64, ConfigError> {
        match v.as_f64() {
            Some(x) if x.is_finite() => Ok(x),
            _ => Err(self.err(key, format!("expected a number, got {}", short(v)))),
        }
    }

    fn num(&self, key: &str, unit: &str) -> Result<Option<f64>, ConfigError> {
        match self.get(key) {
            None => Ok(None),
            Some(v) => match v.as_f64() {
                Some(x) if x.is_finite() => Ok(Some(x)),
                _ => Err(self.err(key, format!("expected a number [{unit}], got {}", short(v)))),
            },
        }
    }

    fn req_num(&self, key: &str, unit: &str) -> Result<f64, ConfigError> {
        self.num(key, unit)?
            .ok_or_else(|| self.err(key, format!("missing (expected a number [{unit}])")))
    }

    fn vec<const N: usize>(&self, key: &str, what: &str) -> Result<Option<[f64; N]>, ConfigError> {
        let Some(v) = self.get(key) else {
            return Ok(None);
        };
        let expect = || format!("expected a list of {N} numbers {what}, got {}", short(v));
        let arr = v.as_array().ok_or_else(|| self.err(key, expect()))?;
        if arr.len() != N {
            return Err(self.err(key, expect()));
        }
        let mut out = [0.0; N];
        for (o, x) in out.iter_mut().zip(arr) {
            *o = self.f64_of(key, x).map_err(|_| self.err(key, expect()))?;
        }
        Ok(Some(out))
    }

    fn req_vec<const N: usize>(&self, key: &str, what: &str) -> Result<[f64; N], ConfigError> {
        self.vec::<N>(key, what)?.ok_or_else(|| {
            self.err(
                key,
                format!("missing (expected a list of {N} numbers {what})"),
            )
        })
    }

    fn string(&self, key: &str) -> Result<Option<String>, ConfigError> {
        match self.get(key) {
            None => Ok(None),
            Some(Value::String(s)) => Ok(Some(s.clone())),
            Some(v) => Err(self.err(key, format!("expected a string, got {}", short(v)))),
        }
    }

    fn req_path(&self, key: &str) -> Result<String, ConfigError> {
        match self.string(key)? {
            Some(s) if !s.trim().is_empty() => Ok(s),
            Some(_) => Err(self.err(key, "empty path")),
            None => Err(self.err(key, "missing (expected a path string)")),
        }
    }

    fn boolean(&self, key: &str) -> Result<Option<bool>, ConfigError> {
        match self.get(key) {
            None => Ok(None),
            Some(Value::Bool(b)) => Ok(Some(*b)),
            Some(v) => Err(self.err(key, format!("expected true or false, got {}", short(v)))),
        }
    }
}

fn toml_name(canon: &str) -> Option<&'static str> {
    TOML_KEYS.iter().find(|(c, _)| *c == canon).map(|(_, t)| *t)
}

fn short(v: &Value) -> String {
    let s = v.to_string();
    if s.len() > 60 {
        format!(
            "{}...",
            &s[..s.char_indices().nth(57).map(|(i, _)| i).unwrap_or(s.len())]
        )
    } else {
        s
    }
}

fn indent_of(line: &str) -> usize {
    line.len() - line.trim_start().len()
}

/// Whether `line` (trimmed) starts with `key:` as a YAML mapping key.
fn yaml_line_has_key(line: &str, key: &str) -> bool {
    let t = line.trim_start();
    let t = t
        .strip_prefix('"')
        .and_then(|r| r.strip_prefix(key).and_then(|r| r.strip_prefix('"')))
        .or_else(|| t.strip_prefix(key));
    matches!(t.map(|r| r.trim_start()), Some(r) if r.starts_with(':'))
}

/// 1-based line of a (nested) YAML block-mapping key; for a key inside a
/// flow mapping or a missing child, the parent's line; 0 if not found.
fn yaml_key_line(text: &str, parts: &[&str]) -> usize {
    let lines: Vec<&str> = text.lines().collect();
    let (mut lo, mut min_indent, mut found) = (0usize, 0usize, 0usize);
    for (depth, part) in parts.iter().enumerate() {
        let mut hit = None;
        for (i, l) in lines.iter().enumerate().skip(lo) {
            let t = l.trim_start();
            if t.is_empty() || t.starts_with('#') {
                continue;
            }
            let ind = indent_of(l);
            if depth > 0 && ind < min_indent {
                break; // end of the parent block
            }
            if (depth > 0 || ind == 0) && yaml_line_has_key(l, part) {
                hit = Some(i);
                break;
            }
        }
        match hit {
            Some(i) => {
                found = i + 1;
                min_indent = indent_of(lines[i]) + 1;
                lo = i + 1;
            }
            None => return found,
        }
    }
    found
}

fn toml_key_line(text: &str, parts: &[&str]) -> usize {
    let (section, key) = match parts {
        [k] => ("", *k),
        [s, k] => (*s, *k),
        _ => return 0,
    };
    let mut in_section = section.is_empty();
    let mut section_line = 0usize;
    for (i, l) in text.lines().enumerate() {
        let t = l.trim();
        if t.starts_with('[') {
            let name = t.trim_start_matches('[').trim_end_matches(']').trim();
            in_section = name == section;
            if in_section {
                section_line = i + 1;
            }
            continue;
        }
        if in_section {
            if let Some(r) = t.strip_prefix(key) {
                if r.trim_start().starts_with('=') {
                    return i + 1;
                }
            }
        }
    }
    section_line
}

/// Canonical key list (for unknown-key detection in YAML).
fn known_yaml_key(k: &str) -> bool {
    TOML_KEYS.iter().any(|(c, _)| *c == k) || k == "imunoise"
}

fn line_of_byte(text: &str, byte: usize) -> usize {
    text[..byte.min(text.len())].matches('\n').count() + 1
}

impl Config {
    /// Loads a config; the syntax is chosen by extension (`.toml` = TOML,
    /// anything else = YAML).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            path: path.to_path_buf(),
            line: 0,
            key: String::new(),
            msg: format!("cannot read: {e}"),
        })?;
        let syntax = if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("toml"))
        {
            Syntax::Toml
        } else {
            Syntax::Yaml
        };
        Self::from_str(path, &text, syntax)
    }

    /// Parses `text`; `path` names the file in errors and anchors relative paths.
    pub fn from_str(path: &Path, text: &str, syntax: Syntax) -> Result<Self, ConfigError> {
        let root: Value = match syntax {
            Syntax::Yaml => serde_yaml::from_str(text).map_err(|e| ConfigError {
                path: path.to_path_buf(),
                line: e.location().map(|l| l.line()).unwrap_or(0),
                key: String::new(),
                msg: format!("YAML syntax: {e}"),
            })?,
            Syntax::Toml => {
                let t: toml::Table = toml::from_str(text).map_err(|e| ConfigError {
                    path: path.to_path_buf(),
                    line: e.span().map(|s| line_of_byte(text, s.start)).unwrap_or(0),
                    key: String::new(),
                    msg: format!("TOML syntax: {}", e.message()),
                })?;
                serde_json::to_value(t).map_err(|e| ConfigError {
                    path: path.to_path_buf(),
                    line: 0,
                    key: String::new(),
                    msg: format!("TOML value: {e}"),
                })?
            }
        };
        if !root.is_object() {
            return Err(ConfigError {
                path: path.to_path_buf(),
                line: 1,
                key: String::new(),
                msg: "expected a mapping of keys at the top level".into(),
            });
        }
        let doc = Doc {
            path,
            text,
            syntax,
            root,
        };
        let unknown_keys = doc.check_keys()?;
        doc.build(unknown_keys)
    }

    /// Writes the same settings in railnav's TOML form (user units).
    pub fn to_toml(&self) -> String {
        use std::fmt::Write as _;
        const R2D: f64 = 1.0 / DEG_TO_RAD;
        let v3 = |a: [f64; 3], f: f64| format!("[{:?}, {:?}, {:?}]", a[0] * f, a[1] * f, a[2] * f);
        let p = |p: &Path| format!("{:?}", p.display().to_string());
        let mut s = String::new();
        let _ = writeln!(s, "# railnav processing settings (TOML form)\n[files]");
        let _ = writeln!(s, "imu = {}", p(&self.imu_path));
        let _ = writeln!(s, "gnss = {}", p(&self.gnss_path));
        let _ = writeln!(s, "output = {}", p(&self.output_path));
        if let Some(o) = &self.odo_path {
            let _ = writeln!(s, "odo = {}", p(o));
        }
        if let Some(o) = &self.truth_path {
            let _ = writeln!(s, "truth = {}", p(o));
        }
        let _ = writeln!(
            s,
            "\n[imu]\ncolumns = {}\nrate_hz = {:?}",
            self.imu_columns, self.imu_rate_hz
        );
        let _ = writeln!(
            s,
            "\n[time]\nstart_s = {:?}\nend_s = {:?}\ngps_week = {}",
            self.start_time_s,
            self.end_time_s.unwrap_or(-1.0),
            self.gps_week
        );
        let i = &self.init;
        let _ = writeln!(
            s,
            "\n[init]\npos_deg_deg_m = [{:?}, {:?}, {:?}]\nvel_mps = {}\natt_deg = {}\ngyro_bias_deg_h = {}\nacc_bias_mgal = {}\ngyro_scale_ppm = {}\nacc_scale_ppm = {}",
            i.lat_rad * R2D,
            i.lon_rad * R2D,
            i.h_m,
            v3(i.vel_ned_mps, 1.0),
            v3(i.att_rpy_rad, R2D),
            v3(i.gyro_bias_radps, 1.0 / DEG_H_TO_RADPS),
            v3(i.acc_bias_mps2, 1.0 / MGAL_TO_MPS2),
            v3(i.gyro_scale, 1.0 / PPM),
            v3(i.acc_scale, 1.0 / PPM),
        );
        let d = &self.init_std;
        let _ = writeln!(
            s,
            "\n[init_std]\npos_m = {}\nvel_mps = {}\natt_deg = {}\ngyro_bias_deg_h = {}\nacc_bias_mgal = {}\ngyro_scale_ppm = {}\nacc_scale_ppm = {}",
            v3(d.pos_ned_m, 1.0),
            v3(d.vel_ned_mps, 1.0),
            v3(d.att_rad, R2D),
            v3(d.gyro_bias_radps, 1.0 / DEG_H_TO_RADPS),
            v3(d.acc_bias_mps2, 1.0 / MGAL_TO_MPS2),
            v3(d.gyro_scale, 1.0 / PPM),
            v3(d.acc_scale, 1.0 / PPM),
        );
        let n = &self.imu_noise;
        let _ = writeln!(
            s,
            "\n[imu_noise]\narw_deg_sqrt_h = {}\nvrw_mps_sqrt_h = {}\ngyro_bias_std_deg_h = {}\nacc_bias_std_mgal = {}\ngyro_scale_std_ppm = {}\nacc_scale_std_ppm = {}\ncorr_time_h = {:?}",
            v3(n.arw_rad_sqrt_s, 60.0 / DEG_TO_RAD),
            v3(n.vrw_mps_sqrt_s, 60.0),
            v3(n.gyro_bias_std_radps, 1.0 / DEG_H_TO_RADPS),
            v3(n.acc_bias_std_mps2, 1.0 / MGAL_TO_MPS2),
            v3(n.gyro_scale_std, 1.0 / PPM),
            v3(n.acc_scale_std, 1.0 / PPM),
            n.corr_time_s / 3600.0,
        );
        let _ = writeln!(
            s,
            "\n[lever]\nantenna_m = {}\nwheel_m = {}",
            v3(self.ant_lever_m, 1.0),
            v3(self.wheel_lever_m, 1.0)
        );
        let _ = writeln!(
            s,
            "\n[aiding]\nmode = \"{}\"\ninstall_angle_deg = {}\nnhc_std_mps = [{:?}, {:?}]\nnhc_rate_hz = {:?}\nnhc_play_m = [{:?}, {:?}]\nnhc_deweight = {}\nodo_std_mps = {:?}\ngnss_vel = {}\ngnss_corr_time_s = {:?}\ngnss_corr_model = \"{}\"\ngnss_corr_frac = {:?}\nodo_scale_std_ppm = {:?}",
            match self.mode {
                Mode::GnssIns => "gnss_ins",
                Mode::Nhc => "nhc",
            },
            v3(self.install_angle_rad, R2D),
            self.nhc_std_mps[0],
            self.nhc_std_mps[1],
            self.nhc_rate_hz,
            self.nhc_play_m[0],
            self.nhc_play_m[1],
            self.nhc_deweight,
            self.odo_std_mps,
            self.gnss_vel,
            self.gnss_corr_time_s,
            match self.gnss_corr_model {
                GnssCorrModel::CrossTrack => "cross_track",
                GnssCorrModel::Adaptive => "adaptive",
            },
            self.gnss_corr_frac,
            self.odo_scale_std / PPM
        );
        let _ = writeln!(
            s,
            "\n[smoother]\nkind = \"{}\"\nlag_s = {:?}",
            match self.smoother {
                SmootherKind::None => "none",
                SmootherKind::Rts => "rts",
                SmootherKind::FixedLag => "fixed_lag",
            },
            self.fixed_lag_s
        );
        let (kind, static_s, speed) = match self.align {
            crate::nav::config::AlignMode::Config => (
                "config",
                DEFAULT_ALIGN_STATIC_S,
                DEFAULT_ALIGN_MIN_SPEED_MPS,
            ),
            crate::nav::config::AlignMode::Static { duration_s } => {
                ("static", duration_s, DEFAULT_ALIGN_MIN_SPEED_MPS)
            }
            crate::nav::config::AlignMode::GnssTrack { min_speed_mps } => {
                ("gnss_track", DEFAULT_ALIGN_STATIC_S, min_speed_mps)
            }
        };
        let _ = writeln!(
            s,
            "\n[align]\nkind = \"{kind}\"\nstatic_s = {static_s:?}\nmin_speed_mps = {speed:?}"
        );
        s
    }
}

impl<'a> Doc<'a> {
    /// Unknown keys: error in TOML, collected (and logged) in YAML.
    fn check_keys(&self) -> Result<Vec<String>, ConfigError> {
        let mut unknown = Vec::new();
        let root = self.root.as_object().expect("checked: object");
        match self.syntax {
            Syntax::Yaml => {
                for (k, v) in root {
                    if !known_yaml_key(k) {
                        let line = yaml_key_line(self.text, &[k.as_str()]);
                        tracing::warn!(file = %self.path.display(), line, key = %k, "unknown config key ignored");
                        unknown.push(k.clone());
                    } else if k == "imunoise" {
                        let Some(m) = v.as_object() else {
                            return Err(self.err("imunoise", format!(
                                "expected a mapping {{arw, vrw, gbstd, abstd, gsstd, asstd, corrtime}}, got {}",
                                short(v)
                            )));
                        };
                        for sk in m.keys() {
                            let full = format!("imunoise.{sk}");
                            if !known_yaml_key(&full) {
                                let line = yaml_key_line(self.text, &["imunoise", sk.as_str()]);
                                tracing::warn!(file = %self.path.display(), line, key = %full, "unknown config key ignored");
                                unknown.push(full);
                            }
                        }
                    }
                }
            }
            Syntax::Toml => {
                for (sec, v) in root {
                    let Some(m) = v.as_object() else {
                        return Err(ConfigError {
                            path: self.path.to_path_buf(),
                            line: toml_key_line(self.text, &[sec.as_str()]),
                            key: sec.clone(),
                            msg:
                                "expected a [section]; top-level keys are not used in the TOML form"
                                    .into(),
                        });
                    };
                    for k in m.keys() {
                        let full = format!("{sec}.{k}");
                        if !TOML_KEYS.iter().any(|(_, t)| *t == full) {
                            return Err(ConfigError {
                                path: self.path.to_path_buf(),
                                line: toml_key_line(self.text, &[sec.as_str(), k.as_str()]),
                                key: full,
                                msg: "unknown key".into(),
                            });
                        }
                    }
                }
            }
        }
        Ok(unknown)
    }

    /// Resolves an input path: as given if absolute or existing (KF-GINS
    /// semantics: relative to the current directory), else relative to the
    /// config file's directory if it exists there. Returns the path and
    /// whether the config directory was used.
    fn resolve_input(&self, p: &str) -> (PathBuf, bool) {
        let pb = PathBuf::from(p);
        if pb.is_absolute() || pb.exists() {
            return (pb, false);
        }
        let alt = self.path.parent().unwrap_or(Path::new(".")).join(&pb);
        if alt.exists() {
            (alt, true)
        } else {
            (pb, false)
        }
    }

    /// Resolves the output directory against the inputs' base: the config
    /// file's directory when an input was found there, else the current
    /// directory (KF-GINS). A folder of the same name that happens to exist in
    /// the current directory does not capture the output of a survey whose
    /// inputs sit next to its config (`railnav process /data/s1/config.yaml`
    /// run from a directory holding its own `out/` writes to /data/s1/out).
    fn resolve_output(&self, p: &str, inputs_in_config_dir: bool) -> PathBuf {
        let pb = PathBuf::from(p);
        if pb.is_absolute() || !inputs_in_config_dir {
            pb
        } else {
            self.path.parent().unwrap_or(Path::new(".")).join(pb)
        }
    }

    fn positive<const N: usize>(
        &self,
        key: &str,
        v: [f64; N],
        strict: bool,
    ) -> Result<[f64; N], ConfigError> {
        for x in v {
            if (strict && x <= 0.0) || x < 0.0 {
                let want = if strict { "> 0" } else { ">= 0" };
                return Err(self.err(key, format!("every value must be {want}, got {x}")));
            }
        }
        Ok(v)
    }

    fn build(&self, unknown_keys: Vec<String>) -> Result<Config, ConfigError> {
        let (imu_path, imu_cfg) = self.resolve_input(&self.req_path("imupath")?);
        let (gnss_path, gnss_cfg) = self.resolve_input(&self.req_path("gnsspath")?);
        let output_path = self.resolve_output(&self.req_path("outputpath")?, imu_cfg || gnss_cfg);
        let odo_path = match self.string("odopath")? {
            Some(s) if !s.trim().is_empty() => Some(self.resolve_input(&s).0),
            _ => None,
        };
        let truth_path = match self.string("truthpath")? {
            Some(s) if !s.trim().is_empty() => Some(self.resolve_input(&s).0),
            _ => None,
        };

        let len = self.req_num("imudatalen", "columns")?;
        if len.fract() != 0.0 || !(7.0..=32.0).contains(&len) {
            return Err(self.err(
                "imudatalen",
                format!("expected an integer in 7..=32, got {len}"),
            ));
        }
        let rate = self.req_num("imudatarate", "Hz")?;
        if rate <= 0.0 {
            return Err(self.err("imudatarate", format!("must be > 0 Hz, got {rate}")));
        }
        let start = self.req_num("starttime", "s of week")?;
        let end = self.req_num("endtime", "s of week, -1 = to the end")?;
        let end_time_s = if end < 0.0 {
            None
        } else {
            if end < start {
                return Err(self.err(
                    "endtime",
                    format!(
                        "{end} s is before starttime {start} s (use -1 for the end of the file)"
                    ),
                ));
            }
            Some(end)
        };
        if !(0.0..=604800.0).contains(&start) {
            return Err(self.err(
                "starttime",
                format!("expected seconds of week in [0, 604800], got {start}"),
            ));
        }
        if end_time_s.is_some_and(|e| e > 604800.0) {
            return Err(self.err(
                "endtime",
                format!("expected seconds of week in [0, 604800] or -1, got {end}"),
            ));
        }
        let gps_week = match self.num("gpsweek", "week")? {
            None => truth_path
                .as_ref()
                .and_then(|p| crate::io::kfgins::NavReader::open(p).ok())
                .and_then(|mut r| r.next())
                .and_then(|r| r.ok())
                .map_or(0, |r| r.week),
            Some(w) if w >= 0.0 && w.fract() == 0.0 && w <= u32::MAX as f64 => w as u32,
            Some(w) => {
                return Err(self.err(
                    "gpsweek",
                    format!("expected a non-negative integer GPS week, got {w}"),
                ))
            }
        };

        let pos = self.req_vec::<3>("initpos", "[lat deg, lon deg, h m]")?;
        if !(-90.0..=90.0).contains(&pos[0]) {
            return Err(self.err(
                "initpos",
                format!("latitude {} deg is outside [-90, 90]", pos[0]),
            ));
        }
        let vel = self.req_vec::<3>("initvel", "[vN, vE, vD] m/s")?;
        let att = self.req_vec::<3>("initatt", "[roll, pitch, yaw] deg")?;
        let gb = self.req_vec::<3>("initgyrbias", "[deg/h]")?;
        let ab = self.req_vec::<3>("initaccbias", "[mGal]")?;
        let gs = self.req_vec::<3>("initgyrscale", "[ppm]")?;
        let as_ = self.req_vec::<3>("initaccscale", "[ppm]")?;
        let init = InitState {
            lat_rad: pos[0] * DEG_TO_RAD,
            lon_rad: pos[1] * DEG_TO_RAD,
            h_m: pos[2],
            vel_ned_mps: vel,
            att_rpy_rad: att.map(|x| x * DEG_TO_RAD),
            gyro_bias_radps: gb.map(|x| x * DEG_H_TO_RADPS),
            acc_bias_mps2: ab.map(|x| x * MGAL_TO_MPS2),
            gyro_scale: gs.map(|x| x * PPM),
            acc_scale: as_.map(|x| x * PPM),
        };

        let arw = self.positive(
            "imunoise.arw",
            self.req_vec::<3>("imunoise.arw", "[deg/sqrt(h)]")?,
            true,
        )?;
        let vrw = self.positive(
            "imunoise.vrw",
            self.req_vec::<3>("imunoise.vrw", "[m/s/sqrt(h)]")?,
            true,
        )?;
        let gbstd = self.positive(
            "imunoise.gbstd",
            self.req_vec::<3>("imunoise.gbstd", "[deg/h]")?,
            false,
        )?;
        let abstd = self.positive(
            "imunoise.abstd",
            self.req_vec::<3>("imunoise.abstd", "[mGal]")?,
            false,
        )?;
        let gsstd = self.positive(
            "imunoise.gsstd",
            self.req_vec::<3>("imunoise.gsstd", "[ppm]")?,
            false,
        )?;
        let asstd = self.positive(
            "imunoise.asstd",
            self.req_vec::<3>("imunoise.asstd", "[ppm]")?,
            false,
        )?;
        let corr_h = self.req_num("imunoise.corrtime", "h")?;
        if corr_h <= 0.0 {
            return Err(self.err("imunoise.corrtime", format!("must be > 0 h, got {corr_h}")));
        }
        let imu_noise = ImuNoise {
            arw_rad_sqrt_s: arw.map(|x| x * DEG_TO_RAD / 60.0),
            vrw_mps_sqrt_s: vrw.map(|x| x / 60.0),
            gyro_bias_std_radps: gbstd.map(|x| x * DEG_H_TO_RADPS),
            acc_bias_std_mps2: abstd.map(|x| x * MGAL_TO_MPS2),
            gyro_scale_std: gsstd.map(|x| x * PPM),
            acc_scale_std: asstd.map(|x| x * PPM),
            corr_time_s: corr_h * 3600.0,
        };

        let posstd = self.positive(
            "initposstd",
            self.req_vec::<3>("initposstd", "[N, E, D] m")?,
            true,
        )?;
        let velstd = self.positive(
            "initvelstd",
            self.req_vec::<3>("initvelstd", "[N, E, D] m/s")?,
            true,
        )?;
        let attstd = self.positive(
            "initattstd",
            self.req_vec::<3>("initattstd", "[roll, pitch, yaw] deg")?,
            true,
        )?;
        let bgstd = self.vec::<3>("initbgstd", "[deg/h]")?.unwrap_or(gbstd);
        let bastd = self.vec::<3>("initbastd", "[mGal]")?.unwrap_or(abstd);
        let sgstd = self.vec::<3>("initsgstd", "[ppm]")?.unwrap_or(gsstd);
        let sastd = self.vec::<3>("initsastd", "[ppm]")?.unwrap_or(asstd);
        // Key named in the error: the optional key if given, else the noise key it defaults to.
        let pick = |opt: &'static str, dflt: &'static str| {
            if self.get(opt).is_some() {
                opt
            } else {
                dflt
            }
        };
        let init_std = InitStd {
            pos_ned_m: posstd,
            vel_ned_mps: velstd,
            att_rad: attstd.map(|x| x * DEG_TO_RAD),
            gyro_bias_radps: self
                .positive(pick("initbgstd", "imunoise.gbstd"), bgstd, true)?
                .map(|x| x * DEG_H_TO_RADPS),
            acc_bias_mps2: self
                .positive(pick("initbastd", "imunoise.abstd"), bastd, true)?
                .map(|x| x * MGAL_TO_MPS2),
            gyro_scale: self
                .positive(pick("initsgstd", "imunoise.gsstd"), sgstd, true)?
                .map(|x| x * PPM),
            acc_scale: self
                .positive(pick("initsastd", "imunoise.asstd"), sastd, true)?
                .map(|x| x * PPM),
        };

        let ant_lever_m = self.req_vec::<3>("antlever", "[front, right, down] m")?;

        let mode = match self.string("mode")?.as_deref() {
            None | Some("gnss_ins") => Mode::GnssIns,
            Some("nhc") => Mode::Nhc,
            Some(o) => return Err(self.err("mode", format!("expected gnss_ins or nhc, got '{o}'"))),
        };
        let wheel_lever_m = self
            .vec::<3>("wheellever", "[front, right, down] m")?
            .unwrap_or([0.0; 3]);
        let install_angle_rad = self
            .vec::<3>("installangle", "[roll, pitch, yaw] deg")?
            .unwrap_or([0.0; 3])
            .map(|x| x * DEG_TO_RAD);
        // a single number applies to both axes
        let nhc_std = match self.get("nhcstd") {
            Some(v) if v.is_number() => {
                let x = self.f64_of("nhcstd", v)?;
                [x, x]
            }
            _ => self
                .vec::<2>("nhcstd", "[lateral, vertical] m/s (or one number for both)")?
                .unwrap_or(DEFAULT_NHC_STD_MPS),
        };
        let nhc_std_mps = self.positive("nhcstd", nhc_std, true)?;
        let nhc_rate_hz = self.num("nhcrate", "Hz")?.unwrap_or(DEFAULT_NHC_RATE_HZ);
        if nhc_rate_hz <= 0.0 {
            return Err(self.err("nhcrate", format!("must be > 0 Hz, got {nhc_rate_hz}")));
        }
        let odo_std_mps = self.num("odostd", "m/s")?.unwrap_or(DEFAULT_ODO_STD_MPS);
        // only checked when an odometer file is used (`odostd: 0` with an
        // empty `odopath` is how "no odometer" is often written)
        if odo_path.is_some() && odo_std_mps <= 0.0 {
            return Err(self.err("odostd", format!("must be > 0 m/s, got {odo_std_mps}")));
        }
        let gnss_vel = self.boolean("gnssvel")?.unwrap_or(false);
        let nhc_deweight = self.boolean("nhcdeweight")?.unwrap_or(true);
        let nhc_play_m = match self.get("nhcplay") {
            Some(v) if v.is_number() => {
                let x = self.f64_of("nhcplay", v)?;
                [x, x]
            }
            _ => self
                .vec::<2>("nhcplay", "[lateral, vertical] m (or one number for both)")?
                .unwrap_or([0.0; 2]),
        };
        if !nhc_play_m.iter().all(|v| v.is_finite() && *v >= 0.0) {
            return Err(self.err(
                "nhcplay",
                format!("must be >= 0 m (0 = not modelled), got {nhc_play_m:?}"),
            ));
        }
        let gnss_corr_time_s = self
            .num("gnsscorrtime", "s")?
            .unwrap_or(DEFAULT_GNSS_CORR_TIME_S);
        if gnss_corr_time_s < 0.0 {
            return Err(self.err(
                "gnsscorrtime",
                format!("must be >= 0 s (0 = white GNSS errors), got {gnss_corr_time_s}"),
            ));
        }
        let gnss_corr_model = match self.string("gnsscorrmodel")?.as_deref() {
            Some("cross_track") => GnssCorrModel::CrossTrack,
            None | Some("adaptive") => GnssCorrModel::Adaptive,
            Some(o) => {
                return Err(self.err(
                    "gnsscorrmodel",
                    format!("expected cross_track or adaptive, got '{o}'"),
                ))
            }
        };
        let gnss_corr_frac = self
            .num("gnsscorrfrac", "0..1")?
            .unwrap_or(DEFAULT_GNSS_CORR_FRAC);
        if !(0.0..=1.0).contains(&gnss_corr_frac) {
            return Err(self.err(
                "gnsscorrfrac",
                format!("must be in [0, 1], got {gnss_corr_frac}"),
            ));
        }
        let odo_scale_ppm = self
            .num("odoscalestd", "ppm")?
            .unwrap_or(DEFAULT_ODO_SCALE_STD / PPM);
        if odo_scale_ppm < 0.0 {
            return Err(self.err(
                "odoscalestd",
                format!("must be >= 0 ppm (0 = white odometer), got {odo_scale_ppm}"),
            ));
        }
        let odo_scale_std = odo_scale_ppm * PPM;
        let smoother = match self.string("smoother")?.as_deref() {
            None | Some("rts") => SmootherKind::Rts,
            Some("none") => SmootherKind::None,
            Some("fixed_lag") => SmootherKind::FixedLag,
            Some(o) => {
                return Err(self.err(
                    "smoother",
                    format!("expected none, rts or fixed_lag, got '{o}'"),
                ))
            }
        };
        let fixed_lag_s = self.num("fixedlag", "s")?.unwrap_or(DEFAULT_FIXED_LAG_S);
        if fixed_lag_s <= 0.0 {
            return Err(self.err("fixedlag", format!("must be > 0 s, got {fixed_lag_s}")));
        }
        let align_static_s = self
            .num("aligntime", "s")?
            .unwrap_or(DEFAULT_ALIGN_STATIC_S);
        if !(align_static_s > 0.0) {
            return Err(self.err("aligntime", format!("must be > 0 s, got {align_static_s}")));
        }
        let align_speed = self
            .num("alignspeed", "m/s")?
            .unwrap_or(DEFAULT_ALIGN_MIN_SPEED_MPS);
        if !(align_speed > 0.0) {
            return Err(self.err("alignspeed", format!("must be > 0 m/s, got {align_speed}")));
        }
        let align = match self.string("align")?.as_deref() {
            None | Some("config") => crate::nav::config::AlignMode::Config,
            Some("static") => crate::nav::config::AlignMode::Static {
                duration_s: align_static_s,
            },
            Some("gnss_track") => crate::nav::config::AlignMode::GnssTrack {
                min_speed_mps: align_speed,
            },
            Some(o) => {
                return Err(self.err(
                    "align",
                    format!("expected config, static or gnss_track, got '{o}'"),
                ))
            }
        };

        Ok(Config {
            source: self.path.to_path_buf(),
            imu_path,
            gnss_path,
            output_path,
            odo_path,
            truth_path,
            imu_columns: len as usize,
            imu_rate_hz: rate,
            start_time_s: start,
            end_time_s,
            gps_week,
            init,
            init_std,
            imu_noise,
            ant_lever_m,
            mode,
            wheel_lever_m,
            install_angle_rad,
            nhc_std_mps,
            nhc_rate_hz,
            nhc_play_m,
            nhc_deweight,
            odo_std_mps,
            gnss_vel,
            gnss_corr_time_s,
            gnss_corr_model,
            gnss_corr_frac,
            odo_scale_std,
            smoother,
            fixed_lag_s,
            align,
            unknown_keys,
        })
    }
}

impl Config {
    /// The filter settings (SI, already converted): every config field is
    /// copied into navfilter's [`crate::nav::config::FilterConfig`]; the
    /// filter settings railnav's config does not expose keep their defaults.
    pub fn to_filter_config(&self) -> crate::nav::config::FilterConfig {
        use crate::nav::config::{FilterConfig, InitState as FInit, NavMode};
        let i = &self.init;
        let s = &self.init_std;
        let n = &self.imu_noise;
        FilterConfig {
            mode: match self.mode {
                Mode::GnssIns => NavMode::GnssIns,
                Mode::Nhc => NavMode::Nhc,
            },
            init: FInit {
                t_s: self.start_time_s,
                blh: [i.lat_rad, i.lon_rad, i.h_m],
                vel_ned_mps: i.vel_ned_mps,
                att_rpy_rad: i.att_rpy_rad,
                gyro_bias_radps: i.gyro_bias_radps,
                acc_bias_mps2: i.acc_bias_mps2,
                gyro_scale: i.gyro_scale,
                acc_scale: i.acc_scale,
                pos_std_ned_m: s.pos_ned_m,
                vel_std_ned_mps: s.vel_ned_mps,
                att_std_rad: s.att_rad,
                gyro_bias_std_radps: s.gyro_bias_radps,
                acc_bias_std_mps2: s.acc_bias_mps2,
                gyro_scale_std: s.gyro_scale,
                acc_scale_std: s.acc_scale,
            },
            arw_rad_sqrt_s: n.arw_rad_sqrt_s,
            vrw_mps_sqrt_s: n.vrw_mps_sqrt_s,
            gyro_bias_std_radps: n.gyro_bias_std_radps,
            acc_bias_std_mps2: n.acc_bias_std_mps2,
            gyro_scale_std: n.gyro_scale_std,
            acc_scale_std: n.acc_scale_std,
            gyro_bias_corr_time_s: n.corr_time_s,
            acc_bias_corr_time_s: n.corr_time_s,
            gyro_scale_corr_time_s: n.corr_time_s,
            acc_scale_corr_time_s: n.corr_time_s,
            ant_lever_m: self.ant_lever_m,
            wheel_lever_m: self.wheel_lever_m,
            install_angle_rad: self.install_angle_rad,
            nhc_std_mps: self.nhc_std_mps,
            nhc_rate_hz: self.nhc_rate_hz,
            nhc_play_m: self.nhc_play_m,
            nhc_deweight: self.nhc_deweight,
            odo_enabled: self.odo_path.is_some(),
            odo_std_mps: if self.odo_path.is_some() {
                self.odo_std_mps
            } else {
                DEFAULT_ODO_STD_MPS
            },
            gnss_vel: self.gnss_vel,
            align: self.align,
            gnss_corr_time_s: self.gnss_corr_time_s,
            gnss_corr_model: self.gnss_corr_model,
            gnss_corr_frac: self.gnss_corr_frac,
            odo_scale_std: self.odo_scale_std,
            ..FilterConfig::default()
        }
    }
}
