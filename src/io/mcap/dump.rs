//! `railnav mcap info` and `railnav mcap dump`: statistics of a file, and its
//! messages as CSV tables or JSON lines, driven by the field lists of the kinds.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _, Result};

use super::reader::{McapReader, RawRecord};
use crate::io::raw::{self, FieldDesc, Scalar, RAW_ENCODING};
use crate::msg::{MsgKind, LAYOUT_VERSION};

/// Per-channel statistics of a file.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelStats {
    pub name: String,
    pub kind: MsgKind,
    pub messages: u64,
    pub first_t_s: f64,
    pub last_t_s: f64,
    /// Sequence gaps: messages missing according to header `seq`.
    pub seq_gaps: u64,
    pub eos: bool,
}

/// Summary of a whole file (reads it to the end, validating everything).
#[derive(Debug, Clone, PartialEq)]
pub struct FileInfo {
    pub path: PathBuf,
    pub bytes: u64,
    pub messages: u64,
    pub channels: Vec<ChannelStats>,
    pub skipped_foreign: u64,
}

pub fn info(path: &Path) -> Result<FileInfo> {
    let bytes = std::fs::metadata(path)
        .with_context(|| format!("opening MCAP file {}", path.display()))?
        .len();
    let mut r = McapReader::open(path)?;
    let mut stats: Vec<ChannelStats> = Vec::new();
    let mut index: HashMap<u16, (usize, Option<u64>)> = HashMap::new();
    let mut messages = 0;
    while let Some(rec) = r.next_record()? {
        messages += 1;
        let h = raw::peek_header(rec.data).expect("checked");
        let entry = index.entry(rec.channel.id).or_insert_with(|| {
            stats.push(ChannelStats {
                name: rec.channel.name.clone(),
                kind: rec.channel.kind,
                messages: 0,
                first_t_s: h.t_s,
                last_t_s: h.t_s,
                seq_gaps: 0,
                eos: false,
            });
            (stats.len() - 1, None)
        });
        let s = &mut stats[entry.0];
        s.messages += 1;
        s.last_t_s = h.t_s;
        if let Some(prev) = entry.1 {
            s.seq_gaps += h.seq.saturating_sub(prev + 1);
        }
        entry.1 = Some(h.seq);
        s.eos |= h.flags & crate::msg::flags::END_OF_STREAM != 0;
    }
    for s in stats.iter_mut() {
        s.eos |= r.ended_channels().get(&s.name).copied().unwrap_or(false);
    }
    // Channels declared but without messages.
    for c in r.channels() {
        if !index.contains_key(&c.id) {
            stats.push(ChannelStats {
                name: c.name.clone(),
                kind: c.kind,
                messages: 0,
                first_t_s: f64::NAN,
                last_t_s: f64::NAN,
                seq_gaps: 0,
                eos: r.ended_channels().get(&c.name).copied().unwrap_or(false),
            });
        }
    }
    Ok(FileInfo {
        path: path.to_path_buf(),
        bytes,
        messages,
        channels: stats,
        skipped_foreign: r.skipped_foreign(),
    })
}

impl std::fmt::Display for FileInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "file:      {}", self.path.display())?;
        writeln!(f, "size:      {} bytes", self.bytes)?;
        writeln!(f, "encoding:  {RAW_ENCODING} (layout v{LAYOUT_VERSION})")?;
        writeln!(f, "messages:  {}", self.messages)?;
        if self.skipped_foreign > 0 {
            writeln!(
                f,
                "foreign:   {} messages on non-railnav channels (skipped)",
                self.skipped_foreign
            )?;
        }
        writeln!(
            f,
            "{:<24} {:<13} {:>10} {:>18} {:>18} {:>9} {:>4}",
            "channel", "kind", "messages", "first t_s", "last t_s", "seq gaps", "eos"
        )?;
        for c in &self.channels {
            writeln!(
                f,
                "{:<24} {:<13} {:>10} {:>18.6} {:>18.6} {:>9} {:>4}",
                c.name,
                c.kind.name(),
                c.messages,
                c.first_t_s,
                c.last_t_s,
                c.seq_gaps,
                if c.eos { "yes" } else { "no" }
            )?;
        }
        Ok(())
    }
}

/// Output format of [`dump`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DumpFormat {
    /// One CSV table per kind: a `#`-comment line names the channel set, then a
    /// header row; arrays are expanded to `name[i]` / `name[i][j]` columns.
    /// f64 values are printed exactly (shortest round-trip form).
    Csv,
    /// JSON lines: one object per message (NaN/inf become null).
    Json,
}

fn f64_text(x: f64) -> String {
    if x.is_finite() {
        format!("{x:?}")
    } else {
        format!("{x}")
    }
}

fn csv_columns(kind: MsgKind) -> Vec<String> {
    let mut cols = vec![
        "channel".to_string(),
        "log_time_ns".into(),
        "publish_time_ns".into(),
    ];
    for f in kind.fields() {
        if f.is_padding() {
            continue;
        }
        match (f.scalar, f.shape.as_slice()) {
            (Scalar::Utf8, _) | (_, []) => cols.push(f.name.clone()),
            (_, [n]) => cols.extend((0..*n).map(|i| format!("{}[{i}]", f.name))),
            (_, [a, b]) => {
                for i in 0..*a {
                    cols.extend((0..*b).map(|j| format!("{}[{i}][{j}]", f.name)));
                }
            }
            _ => cols.push(f.name.clone()),
        }
    }
    cols
}

fn value_text(v: raw::Value) -> String {
    match v {
        raw::Value::U(u) => u.to_string(),
        raw::Value::F(x) => f64_text(x),
    }
}

fn csv_row(rec: &RawRecord<'_>, fields: &[FieldDesc]) -> String {
    let mut out = vec![
        csv_quote(&rec.channel.name),
        rec.log_time_ns.to_string(),
        rec.publish_time_ns.to_string(),
    ];
    for f in fields {
        if f.is_padding() {
            continue;
        }
        if f.scalar == Scalar::Utf8 {
            out.push(csv_quote(&raw::read_text(f, rec.data)));
            continue;
        }
        for i in 0..f.count() {
            out.push(
                raw::read_elem(f, rec.data, i)
                    .map(value_text)
                    .unwrap_or_default(),
            );
        }
    }
    out.join(",")
}

fn csv_quote(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn json_value(v: raw::Value) -> serde_json::Value {
    match v {
        raw::Value::U(u) => serde_json::Value::from(u),
        raw::Value::F(x) => serde_json::Number::from_f64(x)
            .map(serde_json::Value::Number)
            .unwrap_or(serde_json::Value::Null),
    }
}

/// One message as a JSON object: the output of `railnav mcap dump --format
/// json` and of `railnav echo`.
pub fn json_row(rec: &RawRecord<'_>, fields: &[FieldDesc]) -> serde_json::Value {
    let mut m = serde_json::Map::new();
    m.insert("channel".into(), rec.channel.name.clone().into());
    m.insert("kind".into(), rec.channel.kind.name().into());
    m.insert("log_time_ns".into(), rec.log_time_ns.into());
    m.insert("publish_time_ns".into(), rec.publish_time_ns.into());
    for f in fields {
        if f.is_padding() {
            continue;
        }
        let elems = |range: std::ops::Range<usize>| -> serde_json::Value {
            range
                .map(|i| {
                    raw::read_elem(f, rec.data, i)
                        .map(json_value)
                        .unwrap_or_default()
                })
                .collect::<Vec<_>>()
                .into()
        };
        let v = match (f.scalar, f.shape.as_slice()) {
            (Scalar::Utf8, _) => raw::read_text(f, rec.data).into(),
            (_, []) => raw::read_elem(f, rec.data, 0)
                .map(json_value)
                .unwrap_or_default(),
            (_, [a, b]) => (0..*a)
                .map(|i| elems(i * b..(i + 1) * b))
                .collect::<Vec<_>>()
                .into(),
            _ => elems(0..f.count()),
        };
        m.insert(f.name.clone(), v);
    }
    serde_json::Value::Object(m)
}

/// Writes the messages of `path` (optionally of one channel) to `out`.
/// Returns the number of messages written.
pub fn dump(
    path: &Path,
    channel: Option<&str>,
    format: DumpFormat,
    out: &mut dyn std::io::Write,
) -> Result<u64> {
    let mut r = McapReader::open(path)?;
    let mut written = 0u64;
    let mut fields_cache: HashMap<MsgKind, Vec<FieldDesc>> = HashMap::new();
    let mut last_csv_kind: Option<MsgKind> = None;
    while let Some(rec) = r.next_record()? {
        if channel.is_some_and(|c| c != rec.channel.name) {
            continue;
        }
        let kind = rec.channel.kind;
        let fields = fields_cache.entry(kind).or_insert_with(|| kind.fields());
        match format {
            DumpFormat::Csv => {
                if last_csv_kind != Some(kind) {
                    // A new table starts whenever the kind changes (use
                    // --channel for one clean table).
                    if last_csv_kind.is_some() {
                        writeln!(out)?;
                    }
                    writeln!(out, "# kind {}", kind.name())?;
                    writeln!(out, "{}", csv_columns(kind).join(","))?;
                    last_csv_kind = Some(kind);
                }
                writeln!(out, "{}", csv_row(&rec, fields))?;
            }
            DumpFormat::Json => {
                writeln!(out, "{}", json_row(&rec, fields))?;
            }
        }
        written += 1;
    }
    if let Some(c) = channel {
        if written == 0 && !r.channels().iter().any(|x| x.name == c) {
            let names: Vec<&str> = r.channels().iter().map(|x| x.name.as_str()).collect();
            bail!(
                "MCAP file {}: no channel `{c}` (channels: {})",
                path.display(),
                names.join(", ")
            );
        }
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_columns_expand_arrays() {
        let c = csv_columns(MsgKind::Accuracy);
        assert!(c.contains(&"sigma1_m[2][4]".to_string()));
        assert!(c.contains(&"header.sync[1]".to_string()));
        assert!(!c.iter().any(|x| x.contains("_pad")));
        let h = csv_columns(MsgKind::Health);
        assert!(h.contains(&"stage".to_string()));
    }
}
