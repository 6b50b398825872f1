//! What `railnav run` changes in a pipeline file's text before reading it:
//!
//! - **`${NAME}`** is replaced by the environment variable `NAME` (as in
//!   Vector's configuration files); `$$` is a literal `$`. An unset
//!   variable is an error naming the file and line. `${NAME:-default}`
//!   gives a default.
//! - **`--set stages.<stage>.<key>=<value>`** sets one stage setting: the
//!   value is read as a TOML value (`5000`, `true`, `"x"`, `["a"]`), and as
//!   a string when it is not one (`connect=tcp://0.0.0.0:5000`). The stage
//!   must exist and the key must be a declared setting of its kind; either
//!   mistake is an error with a "did you mean". The supervisor hands the same
//!   `--set`s to every stage process it starts.

use std::path::Path;

use crate::stages::api::{check_keys, did_you_mean};

/// One `--set stages.<stage>.<key>=<value>`.
#[derive(Debug, Clone)]
pub struct SetArg {
    pub stage: String,
    pub key: String,
    pub value: toml_edit::Value,
    /// As given on the command line.
    pub text: String,
}

impl SetArg {
    /// Parses `stages.<stage>.<key>=<value>`.
    pub fn parse(s: &str) -> Result<Self, String> {
        let bad = || {
            format!(
                "--set `{}`: expected stages.<stage>.<key>=<value>",
                crate::io::kfgins::echo(s)
            )
        };
        let (path, value) = s.split_once('=').ok_or_else(bad)?;
        let mut parts = path.split('.');
        let (Some("stages"), Some(stage), Some(key), None) =
            (parts.next(), parts.next(), parts.next(), parts.next())
        else {
            return Err(bad());
        };
        if stage.is_empty() || key.is_empty() {
            return Err(bad());
        }
        let value = value
            .trim()
            .parse::<toml_edit::Value>()
            .unwrap_or_else(|_| toml_edit::Value::from(value.trim()));
        Ok(Self {
            stage: stage.to_string(),
            key: key.to_string(),
            value: value.decorated(" ", ""),
            text: s.to_string(),
        })
    }
}

/// `text` with every `${NAME}` replaced (module docs); `lookup` reads the
/// environment (a parameter, so tests need not change the process's).
pub fn interpolate(
    path: &Path,
    text: &str,
    lookup: impl Fn(&str) -> Option<String>,
) -> Result<String, String> {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    let mut line = 1;
    while let Some(i) = rest.find('$') {
        let before = &rest[..i];
        line += before.matches('\n').count();
        out.push_str(before);
        let after = &rest[i + 1..];
        if let Some(r) = after.strip_prefix('$') {
            out.push('$');
            rest = r;
        } else if let Some(r) = after.strip_prefix('{') {
            let Some(end) = r.find('}') else {
                return Err(format!(
                    "{}:{line}: `${{` without its closing `}}`",
                    path.display()
                ));
            };
            let inner = &r[..end];
            let (name, default) = match inner.split_once(":-") {
                Some((n, d)) => (n, Some(d)),
                None => (inner, None),
            };
            if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
                return Err(format!(
                    "{}:{line}: `${{{}}}`: expected an environment variable name ([A-Za-z0-9_])",
                    path.display(),
                    crate::io::kfgins::echo(inner)
                ));
            }
            match (lookup(name), default) {
                (Some(v), _) => out.push_str(&v),
                (None, Some(d)) => out.push_str(d),
                (None, None) => {
                    return Err(format!(
                        "{}:{line}: environment variable `{name}` is not set (write `${{{name}:-default}}` for a default)",
                        path.display()
                    ))
                }
            }
            rest = &r[end + 1..];
        } else {
            out.push('$');
            rest = after;
        }
    }
    out.push_str(rest);
    Ok(out)
}

/// `text` with the `sets` applied (module docs). Stage names and keys are
/// checked against the file and the kinds' declarations.
pub fn apply_sets(path: &Path, text: &str, sets: &[SetArg]) -> Result<String, String> {
    if sets.is_empty() {
        return Ok(text.to_string());
    }
    let mut doc = text
        .parse::<toml_edit::DocumentMut>()
        .map_err(|e| format!("{}: TOML syntax error: {}", path.display(), e.message()))?;
    for s in sets {
        let stages = doc
            .get_mut("stages")
            .and_then(|t| t.as_table_like_mut())
            .ok_or_else(|| format!("--set {}: {} has no [stages]", s.text, path.display()))?;
        let names: Vec<String> = stages.iter().map(|(k, _)| k.to_string()).collect();
        let Some(st) = stages.get_mut(&s.stage).and_then(|t| t.as_table_like_mut()) else {
            let hint = did_you_mean(&s.stage, names.iter().map(String::as_str))
                .map(|m| format!("; did you mean `{m}`?"))
                .unwrap_or_default();
            return Err(format!(
                "--set {}: {} has no stage `{}` (its stages: {}){hint}",
                s.text,
                path.display(),
                s.stage,
                names.join(", ")
            ));
        };
        let kind = st
            .get("kind")
            .and_then(|k| k.as_str())
            .unwrap_or_default()
            .to_string();
        let allowed = crate::stages::allowed_keys(&kind)
            .ok_or_else(|| format!("--set {}: stage `{}` has no known kind", s.text, s.stage))?;
        let allowed: Vec<&str> = allowed.iter().map(String::as_str).collect();
        let mut one = toml::Table::new();
        one.insert(s.key.clone(), toml::Value::Boolean(true));
        check_keys(&one, &allowed)
            .map_err(|e| format!("--set {}: stage `{}` (kind `{kind}`): {e}", s.text, s.stage))?;
        st.insert(&s.key, toml_edit::Item::Value(s.value.clone()));
    }
    Ok(doc.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = r#"[pipeline]
name = "p"

[stages.ingest]
kind = "timesync"
window_s = 0.3
"#;

    #[test]
    fn env_variables_are_replaced_and_an_unset_one_names_its_line() {
        let look = |n: &str| (n == "PORT").then(|| "5000".to_string());
        let p = Path::new("x.toml");
        assert_eq!(
            interpolate(p, "a = ${PORT}\nb = \"$$HOME\"", look).unwrap(),
            "a = 5000\nb = \"$HOME\""
        );
        assert_eq!(interpolate(p, "a = ${NOPE:-7}", look).unwrap(), "a = 7");
        let e = interpolate(p, "a = 1\nb = ${NOPE}", look).unwrap_err();
        assert!(
            e.starts_with("x.toml:2: environment variable `NOPE` is not set"),
            "{e}"
        );
        let e = interpolate(p, "a = ${PO RT}", look).unwrap_err();
        assert!(e.contains("expected an environment variable name"), "{e}");
    }

    #[test]
    fn a_set_changes_one_setting_and_reads_plain_text_as_a_string() {
        let p = Path::new("x.toml");
        let sets = [SetArg::parse("stages.ingest.window_s=0.5").unwrap()];
        let t = apply_sets(p, FILE, &sets).unwrap();
        assert!(t.contains("window_s = 0.5"), "{t}");
        let s = SetArg::parse("stages.rx.connect=tcp://0.0.0.0:5000").unwrap();
        assert_eq!(s.value.as_str(), Some("tcp://0.0.0.0:5000"));
    }

    #[test]
    fn a_set_of_an_unknown_stage_or_key_is_an_error_with_a_hint() {
        let p = Path::new("x.toml");
        let e = apply_sets(
            p,
            FILE,
            &[SetArg::parse("stages.ingst.window_s=1").unwrap()],
        )
        .unwrap_err();
        assert!(
            e.contains("no stage `ingst`") && e.contains("did you mean `ingest`?"),
            "{e}"
        );
        let e = apply_sets(
            p,
            FILE,
            &[SetArg::parse("stages.ingest.windw_s=1").unwrap()],
        )
        .unwrap_err();
        assert!(e.contains("did you mean `window_s`?"), "{e}");
        assert!(
            e.contains("setting `windw_s`: unknown key (expected one of:"),
            "{e}"
        );
        let e = SetArg::parse("ingest.window_s=1").unwrap_err();
        assert!(e.contains("expected stages.<stage>.<key>=<value>"), "{e}");
    }

    #[test]
    fn a_set_on_mech_or_filter_takes_their_navigation_keys_and_refuses_others() {
        let p = Path::new("x.toml");
        let file = "[pipeline]\nname = \"p\"\n\n[stages.mech]\nkind = \"mech\"\nconfig = \"c.yaml\"\n\n[stages.filter]\nkind = \"filter\"\nconfig = \"c.yaml\"\n";
        for ok in [
            "stages.mech.arw_rad_sqrt_s=[1e-4, 1e-4, 1e-4]",
            "stages.filter.ignore_sensors=[\"odo\"]",
            "stages.filter.config=other.yaml",
        ] {
            apply_sets(p, file, &[SetArg::parse(ok).unwrap()]).unwrap();
        }
        let e = apply_sets(
            p,
            file,
            &[SetArg::parse("stages.mech.arw_rad_sqrt=1").unwrap()],
        )
        .unwrap_err();
        assert!(
            e.contains("kind `mech`") && e.contains("did you mean `arw_rad_sqrt_s`?"),
            "{e}"
        );
        // ignore_sensors is the filter's, not mech's
        let e = apply_sets(
            p,
            file,
            &[SetArg::parse("stages.mech.ignore_sensors=[]").unwrap()],
        )
        .unwrap_err();
        assert!(e.contains("setting `ignore_sensors`: unknown key"), "{e}");
    }
}
