#![doc = include_str!("../../../docs/config.md")]
//!
//! # Code
//! [`keys`] declares every key once ([`Keys`], user units); [`Keys::validate`]
//! checks the values; `si.rs` converts them to SI: the filter's settings are
//! [`Config::filter`], a [`crate::nav::config::FilterConfig`]. [`Config::to_toml`]
//! writes the TOML form and [`keys_markdown`] the table above, both from the
//! same declaration.

mod doc;
mod field;
pub mod keys;
mod si;

use crate::nav::config::FilterConfig;
use doc::{line_of_byte, toml_key_line, yaml_key_line, Doc};
use serde_json::Value;
use std::fmt;
use std::path::{Path, PathBuf};

pub use crate::nav::config::{
    AlignMode, GnssCorrModel, InitState, NavMode, DEFAULT_GNSS_CORR_TIME_S, DEFAULT_NHC_RATE_HZ,
    DEFAULT_NHC_STD_MPS,
};
pub use field::{AlignKind, Pair, SmootherKind};
pub use keys::{
    KeyRow, Keys, DEFAULT_ALIGN_MIN_SPEED_MPS, DEFAULT_ALIGN_STATIC_S, DEFAULT_FIXED_LAG_S,
    DEFAULT_ODO_SCALE_STD_PPM, DEFAULT_ODO_STD_MPS, TOML_KEYS,
};

/// A loaded configuration: the input files resolved, times and the filter's
/// settings in SI, and the keys as written.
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
    /// The filter's settings, SI.
    pub filter: FilterConfig,
    pub smoother: SmootherKind,
    /// Fixed-lag smoother lag, s.
    pub fixed_lag_s: f64,
    /// How holes in the IMU time stamps are handled (`imugapkind`, `maxgap`).
    pub imu_gaps: crate::io::kfgins::GapPolicy,
    /// What the readers do with a bad record (`badinput`).
    pub bad_input: crate::io::kfgins::BadInput,
    /// Every key as written (user units, defaults applied; paths resolved).
    pub keys: Keys,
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
        let doc = Doc {
            path,
            text,
            syntax,
            root: parse_root(path, text, syntax)?,
        };
        doc.check_keys()?;
        let keys = Keys::read(&doc)?;
        keys.validate().map_err(|(key, msg)| doc.err(key, msg))?;
        Ok(doc.config(keys))
    }

    /// Writes the same settings in railnav's TOML form (user units, the
    /// values as written; paths as resolved).
    pub fn to_toml(&self) -> String {
        let mut keys = self.keys.clone();
        let shown = |p: &Path| p.display().to_string();
        keys.imu_path = shown(&self.imu_path);
        keys.gnss_path = shown(&self.gnss_path);
        keys.output_path = shown(&self.output_path);
        keys.odo_path = self.odo_path.as_deref().map(shown);
        keys.truth_path = self.truth_path.as_deref().map(shown);
        let mut s = String::from("# railnav processing settings (TOML form)\n");
        let mut section = "";
        for (name, value) in keys.toml_entries() {
            let (sec, key) = name.split_once('.').expect("TOML names are section.key");
            if sec != section {
                if !section.is_empty() {
                    s.push('\n');
                }
                s.push_str(&format!("[{sec}]\n"));
                section = sec;
            }
            s.push_str(&format!("{key} = {value}\n"));
        }
        s
    }
}

fn parse_root(path: &Path, text: &str, syntax: Syntax) -> Result<Value, ConfigError> {
    let error = |line: usize, msg: String| ConfigError {
        path: path.to_path_buf(),
        line,
        key: String::new(),
        msg,
    };
    let root: Value = match syntax {
        Syntax::Yaml => serde_yaml::from_str(text).map_err(|e| {
            error(
                e.location().map(|l| l.line()).unwrap_or(0),
                format!("YAML syntax: {e}"),
            )
        })?,
        Syntax::Toml => {
            let t: toml::Table = toml::from_str(text).map_err(|e| {
                error(
                    e.span().map(|s| line_of_byte(text, s.start)).unwrap_or(0),
                    format!("TOML syntax: {}", e.message()),
                )
            })?;
            serde_json::to_value(t).map_err(|e| error(0, format!("TOML value: {e}")))?
        }
    };
    if !root.is_object() {
        return Err(error(
            1,
            "expected a mapping of keys at the top level".into(),
        ));
    }
    Ok(root)
}

/// The message of an unknown key, with the declared name it may be a typo of.
fn unknown_key_msg<'k>(name: &str, candidates: impl Iterator<Item = &'k str>) -> String {
    match crate::io::suggest::did_you_mean(name, candidates) {
        Some(c) => format!("unknown key (did you mean `{c}`?)"),
        None => "unknown key".into(),
    }
}

impl<'a> Doc<'a> {
    /// Every key of the file must be declared: an unknown key (a typo such
    /// as `nhcsdt`) is an error naming the key it may be a typo of. KF-GINS
    /// files carry no keys railnav does not declare.
    fn check_keys(&self) -> Result<(), ConfigError> {
        match self.syntax {
            Syntax::Yaml => self.check_yaml_keys(),
            Syntax::Toml => self.check_toml_keys(),
        }
    }

    fn check_yaml_keys(&self) -> Result<(), ConfigError> {
        let unknown = |key: String, parts: &[&str], candidates: Vec<&str>| ConfigError {
            path: self.path.to_path_buf(),
            line: yaml_key_line(self.text, parts),
            msg: unknown_key_msg(&key, candidates.into_iter()),
            key,
        };
        let yaml_names = || TOML_KEYS.iter().map(|(y, _)| *y);
        let root = self.root.as_object().expect("checked: object");
        for (k, v) in root {
            if k == "imunoise" {
                let Some(m) = v.as_object() else {
                    return Err(self.err("imunoise", format!(
                        "expected a mapping {{arw, vrw, gbstd, abstd, gsstd, asstd, corrtime}}, got {}",
                        doc::short(v)
                    )));
                };
                for sk in m.keys() {
                    let full = format!("imunoise.{sk}");
                    if !yaml_names().any(|y| y == full) {
                        let nested = yaml_names().filter(|y| y.starts_with("imunoise."));
                        return Err(unknown(full, &["imunoise", sk.as_str()], nested.collect()));
                    }
                }
            } else if !yaml_names().any(|y| y == k) {
                let top = yaml_names()
                    .filter(|y| !y.contains('.'))
                    .chain(["imunoise"]);
                return Err(unknown(k.clone(), &[k.as_str()], top.collect()));
            }
        }
        Ok(())
    }

    fn check_toml_keys(&self) -> Result<(), ConfigError> {
        let root = self.root.as_object().expect("checked: object");
        let toml_names = || TOML_KEYS.iter().map(|(_, t)| *t);
        for (sec, v) in root {
            let Some(m) = v.as_object() else {
                return Err(ConfigError {
                    path: self.path.to_path_buf(),
                    line: toml_key_line(self.text, &[sec.as_str()]),
                    key: sec.clone(),
                    msg: "expected a [section]; top-level keys are not used in the TOML form"
                        .into(),
                });
            };
            for k in m.keys() {
                let full = format!("{sec}.{k}");
                if !toml_names().any(|t| t == full) {
                    return Err(ConfigError {
                        path: self.path.to_path_buf(),
                        line: toml_key_line(self.text, &[sec.as_str(), k.as_str()]),
                        msg: unknown_key_msg(&full, toml_names()),
                        key: full,
                    });
                }
            }
        }
        Ok(())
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

    /// The config of validated keys: paths resolved, SI, the GPS week.
    fn config(&self, keys: Keys) -> Config {
        let (imu_path, imu_cfg) = self.resolve_input(&keys.imu_path);
        let (gnss_path, gnss_cfg) = self.resolve_input(&keys.gnss_path);
        let output_path = self.resolve_output(&keys.output_path, imu_cfg || gnss_cfg);
        let odo_path = keys::given(&keys.odo_path).map(|s| self.resolve_input(s).0);
        let truth_path = keys::given(&keys.truth_path).map(|s| self.resolve_input(s).0);
        let gps_week = match keys.gps_week {
            Some(w) => w as u32,
            None => truth_path
                .as_ref()
                .and_then(|p| crate::io::kfgins::NavReader::open(p).ok())
                .and_then(|mut r| r.next())
                .and_then(|r| r.ok())
                .map_or(0, |r| r.week),
        };
        Config {
            source: self.path.to_path_buf(),
            imu_path,
            gnss_path,
            output_path,
            odo_path,
            truth_path,
            imu_columns: keys.imu_columns as usize,
            imu_rate_hz: keys.imu_rate_hz,
            start_time_s: keys.start_time_s,
            end_time_s: (keys.end_time_s >= 0.0).then_some(keys.end_time_s),
            gps_week,
            filter: keys.filter_config(keys.has_odo()),
            smoother: keys.smoother,
            fixed_lag_s: keys.fixed_lag_s,
            imu_gaps: crate::io::kfgins::GapPolicy::new(
                keys.imu_rate_hz,
                keys.imu_gap_kind,
                keys.imu_max_gap as u32,
            ),
            bad_input: keys.bad_input,
            keys,
        }
    }
}

/// Introduction of the generated key table (docs/config.md).
const KEYS_DOC_INTRO: &str = "\
# Processing configuration

A processing config is a KF-GINS YAML config as it is (same keys, same
units) plus railnav's extension keys (KF-GINS does not read them), or
railnav's TOML form of the same settings: the same keys in sections, the
unit in each name. Everything is converted to SI once, when the file is
loaded. The syntax is chosen by the extension (`.toml` = TOML, anything
else = YAML).

Every error names the file, the line (when known) and the key, with the
expected unit; a key railnav does not declare is an error that names the
key it may be a typo of (`nhcsdt`: did you mean `nhcstd`?).

Relative input paths are resolved as KF-GINS does (against the current
directory) when that file exists, otherwise against the config file's
directory; `outputpath` follows the inputs (the config file's directory
when an input was found there).

This file is generated from the key declaration in
`src/io/config/keys.rs` (`railnav::io::config::keys_markdown`); the test
`shipped_key_table_is_the_generated_one` keeps the two equal.

# Keys

| YAML key | TOML key | unit | default | meaning |
|---|---|---|---|---|
";

/// docs/config.md: the key table, generated from the declaration.
pub fn keys_markdown() -> String {
    let mut s = String::from(KEYS_DOC_INTRO);
    for r in Keys::table() {
        let unit = if r.unit.is_empty() { "" } else { &r.unit };
        s.push_str(&format!(
            "| `{}` | `{}` | {} | {} | {} |\n",
            r.yaml,
            r.toml,
            unit,
            r.default,
            r.doc.replace('|', "\\|")
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// docs/config.md (also this module's documentation) is the table the
    /// key declaration generates.
    #[test]
    fn shipped_key_table_is_the_generated_one() {
        let shipped = include_str!("../../../docs/config.md");
        let generated = keys_markdown();
        if shipped != generated {
            let out = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/config.md.generated");
            let _ = std::fs::write(&out, &generated);
            panic!(
                "docs/config.md differs from the key declaration; the generated table is in {}",
                out.display()
            );
        }
    }

    #[test]
    fn typos_are_matched_to_the_declared_name() {
        let names = ["nhcstd", "nhcrate", "nhcplay", "smoother"];
        let did_you_mean = crate::io::suggest::did_you_mean;
        assert_eq!(did_you_mean("nhcsdt", names), Some("nhcstd"));
        assert_eq!(did_you_mean("smoothr", names), Some("smoother"));
        assert_eq!(did_you_mean("nhcrat", names), Some("nhcrate"));
        assert_eq!(did_you_mean("walk", names), None);
    }
}
