//! A parsed config document: key lookup by canonical (KF-GINS) name in
//! either syntax, the line each key sits on, and the typed reads every key
//! goes through, so that every error names file, line and key.

use super::{ConfigError, Syntax};
use serde_json::Value;
use std::path::Path;

/// A parsed document with key lookup and line numbers.
pub(super) struct Doc<'a> {
    pub path: &'a Path,
    pub text: &'a str,
    pub syntax: Syntax,
    pub root: Value,
}

impl<'a> Doc<'a> {
    pub fn err(&self, key: &str, msg: impl Into<String>) -> ConfigError {
        ConfigError {
            path: self.path.to_path_buf(),
            line: self.line_of(key),
            key: self.display_key(key).to_string(),
            msg: msg.into(),
        }
    }

    /// Key as the user wrote it (TOML name for TOML files).
    fn display_key<'k>(&self, canon: &'k str) -> &'k str {
        match self.syntax {
            Syntax::Yaml => canon,
            Syntax::Toml => super::keys::toml_name(canon).unwrap_or(canon),
        }
    }

    pub fn get(&self, canon: &str) -> Option<&Value> {
        let dotted = match self.syntax {
            Syntax::Yaml => canon,
            Syntax::Toml => super::keys::toml_name(canon)?,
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

    /// Whether the key is written with no value. YAML `.nan` / `.inf` and
    /// TOML `nan` / `inf` arrive as such too (JSON values hold finite
    /// numbers only), so a number key must not take it for "absent".
    fn is_null(&self, canon: &str) -> bool {
        let dotted = match self.syntax {
            Syntax::Yaml => canon,
            Syntax::Toml => super::keys::toml_name(canon).unwrap_or(canon),
        };
        let mut v = &self.root;
        for part in dotted.split('.') {
            match v.as_object().and_then(|m| m.get(part)) {
                Some(c) => v = c,
                None => return false,
            }
        }
        v.is_null()
    }

    /// The error of a number key written with no finite value.
    fn not_finite(&self, key: &str, expected: String) -> ConfigError {
        self.err(
            key,
            format!("{expected}, got no finite value (NaN, ∞ or nothing)"),
        )
    }

    /// 1-based line of a key, 0 if not found.
    pub fn line_of(&self, canon: &str) -> usize {
        let dotted = self.display_key(canon);
        let parts: Vec<&str> = dotted.split('.').collect();
        match self.syntax {
            Syntax::Yaml => yaml_key_line(self.text, &parts),
            Syntax::Toml => toml_key_line(self.text, &parts),
        }
    }

    pub fn f64_of(&self, key: &str, v: &Value) -> Result<f64, ConfigError> {
        match v.as_f64() {
            Some(x) if x.is_finite() => Ok(x),
            _ => Err(self.err(key, format!("expected a number, got {}", short(v)))),
        }
    }

    pub fn num(&self, key: &str, unit: &str) -> Result<Option<f64>, ConfigError> {
        match self.get(key) {
            None if self.is_null(key) => {
                Err(self.not_finite(key, format!("expected a number [{unit}]")))
            }
            None => Ok(None),
            Some(v) => match v.as_f64() {
                Some(x) if x.is_finite() => Ok(Some(x)),
                _ => Err(self.err(key, format!("expected a number [{unit}], got {}", short(v)))),
            },
        }
    }

    pub fn vec<const N: usize>(
        &self,
        key: &str,
        what: &str,
    ) -> Result<Option<[f64; N]>, ConfigError> {
        let Some(v) = self.get(key) else {
            if self.is_null(key) {
                let expected = format!("expected a list of {N} numbers {what}");
                return Err(self.not_finite(key, expected));
            }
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

    pub fn string(&self, key: &str) -> Result<Option<String>, ConfigError> {
        match self.get(key) {
            None => Ok(None),
            Some(Value::String(s)) => Ok(Some(s.clone())),
            Some(v) => Err(self.err(key, format!("expected a string, got {}", short(v)))),
        }
    }

    pub fn boolean(&self, key: &str) -> Result<Option<bool>, ConfigError> {
        match self.get(key) {
            None => Ok(None),
            Some(Value::Bool(b)) => Ok(Some(*b)),
            Some(v) => Err(self.err(key, format!("expected true or false, got {}", short(v)))),
        }
    }
}

/// A value as written, cut to 60 characters for an error message.
pub(super) fn short(v: &Value) -> String {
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
pub(super) fn yaml_key_line(text: &str, parts: &[&str]) -> usize {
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

/// 1-based line of `key` (or `[section]` / `section.key`) in a TOML text;
/// for a missing key, its section's line; 0 if not found.
pub(super) fn toml_key_line(text: &str, parts: &[&str]) -> usize {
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

pub(super) fn line_of_byte(text: &str, byte: usize) -> usize {
    text[..byte.min(text.len())].matches('\n').count() + 1
}
