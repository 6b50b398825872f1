//! A recording split into files by size and/or by data time.
//!
//! Without a rotation limit the recording is one file, `<base>.mcap`. With
//! one, the parts are `<base>-0000.mcap`, `<base>-0001.mcap`, …: a new part
//! starts before the message that would make the current part exceed
//! `rotate_bytes` (closed chunks, so a part ends up to one chunk larger) or
//! span more than `rotate_s` of data time (header `t_s`, so a replay
//! rotates at the same messages). Every part is a complete MCAP file: its
//! own schemas, channels, the `railnav` metadata (version, time rules), the
//! pipeline and sensor-config metadata, [`PART_METADATA`], and at its end
//! the end-of-stream and GPS − UTC metadata, summary and indexes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Result;

use super::writer::{McapRecorder, RecChannel, RecordSummary, WriterOptions};
use crate::msg::{MsgKind, MsgRef};

/// Name of the metadata record with a part's place in its recording
/// (`index`, `base`).
pub const PART_METADATA: &str = "railnav.part";

/// When a recording starts a new file.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Rotation {
    /// Start a new part once this many bytes are written.
    pub bytes: Option<u64>,
    /// Start a new part once a message is this much data time after the
    /// part's first message, s.
    pub span_s: Option<f64>,
}

impl Rotation {
    pub fn is_on(&self) -> bool {
        self.bytes.is_some() || self.span_s.is_some()
    }
}

/// The path of part `index` of the recording `base` (a path ending in
/// `.mcap`): `base` itself without rotation, else `<stem>-NNNN.mcap`.
pub fn part_path(base: &Path, rotation: &Rotation, index: u32) -> PathBuf {
    if !rotation.is_on() {
        return base.to_path_buf();
    }
    let s = base.to_string_lossy();
    let stem = s.strip_suffix(".mcap").unwrap_or(&s);
    PathBuf::from(format!("{stem}-{index:04}.mcap"))
}

/// Counts of a recording over all its parts.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordingSummary {
    /// Every part, in order.
    pub parts: Vec<RecordSummary>,
    /// (channel, kind, messages written) over all parts.
    pub channels: Vec<(String, MsgKind, u64)>,
    pub messages: u64,
    pub clamped_log_times: u64,
}

/// Records channels to one file or to a rotated series of files.
pub struct RotatingRecorder {
    base: PathBuf,
    options: WriterOptions,
    rotation: Rotation,
    standard: bool,
    inputs: Vec<(String, MsgKind)>,
    metadata: Vec<(String, BTreeMap<String, String>)>,
    current: Option<(McapRecorder, Vec<RecChannel>)>,
    index: u32,
    part_t0_s: Option<f64>,
    ended: Vec<bool>,
    done: RecordingSummary,
}

impl RotatingRecorder {
    /// Creates the first part at once. `metadata` is written to every part.
    pub fn create(
        base: &Path,
        options: WriterOptions,
        rotation: Rotation,
        standard: bool,
        inputs: &[(String, MsgKind)],
        metadata: Vec<(String, BTreeMap<String, String>)>,
    ) -> Result<Self> {
        let mut r = Self {
            base: base.to_path_buf(),
            options,
            rotation,
            standard,
            inputs: inputs.to_vec(),
            metadata,
            current: None,
            index: 0,
            part_t0_s: None,
            ended: vec![false; inputs.len()],
            done: RecordingSummary {
                channels: inputs.iter().map(|(n, k)| (n.clone(), *k, 0)).collect(),
                ..Default::default()
            },
        };
        r.open_part()?;
        Ok(r)
    }

    /// The path of the part being written.
    pub fn current_path(&self) -> PathBuf {
        part_path(&self.base, &self.rotation, self.index)
    }

    fn open_part(&mut self) -> Result<()> {
        let path = self.current_path();
        let mut rec = McapRecorder::create_with(&path, self.options)?;
        rec.set_standard(self.standard);
        let mut chans = Vec::with_capacity(self.inputs.len());
        for (name, kind) in &self.inputs {
            chans.push(rec.add_channel(name, *kind)?);
        }
        for (name, meta) in &self.metadata {
            rec.write_metadata(name, meta.clone())?;
        }
        if self.rotation.is_on() {
            let mut m = BTreeMap::new();
            m.insert("index".to_string(), self.index.to_string());
            m.insert("base".to_string(), self.base.display().to_string());
            rec.write_metadata(PART_METADATA, m)?;
        }
        if self.index > 0 {
            tracing::info!("recorder: new part {}", path.display());
        }
        self.current = Some((rec, chans));
        self.part_t0_s = None;
        Ok(())
    }

    fn close_part(&mut self) -> Result<()> {
        if let Some((mut rec, chans)) = self.current.take() {
            for (ch, e) in chans.iter().zip(&self.ended) {
                if *e {
                    rec.mark_end_of_stream(*ch);
                }
            }
            let s = rec.finish()?;
            for (acc, (_, _, n)) in self.done.channels.iter_mut().zip(&s.channels) {
                acc.2 += n;
            }
            self.done.messages += s.messages;
            self.done.clamped_log_times += s.clamped_log_times;
            self.done.parts.push(s);
        }
        Ok(())
    }

    /// Whether the next message, at data time `t_s`, starts a new part.
    fn due(&self, t_s: f64) -> bool {
        let Some((rec, _)) = &self.current else {
            return false;
        };
        if rec.messages() == 0 {
            return false;
        }
        let by_size = self
            .rotation
            .bytes
            .is_some_and(|b| rec.bytes_written() >= b);
        let by_time = match (self.rotation.span_s, self.part_t0_s) {
            (Some(span), Some(t0)) => t_s - t0 >= span,
            _ => false,
        };
        by_size || by_time
    }

    /// Writes `msg` of input `input` (rotating first when due).
    pub fn write(&mut self, input: usize, msg: MsgRef<'_>) -> Result<()> {
        let t = msg.header().t_s;
        if self.due(t) {
            self.close_part()?;
            self.index += 1;
            self.open_part()?;
        }
        if self.part_t0_s.is_none() && t.is_finite() {
            self.part_t0_s = Some(t);
        }
        let (rec, chans) = self.current.as_mut().expect("a part is open");
        let ch = *chans
            .get(input)
            .ok_or_else(|| anyhow::anyhow!("recorder: no input #{input}"))?;
        rec.write(ch, msg)
    }

    /// Notes that input `input` delivered its END_OF_STREAM.
    pub fn mark_end_of_stream(&mut self, input: usize) {
        if let Some(e) = self.ended.get_mut(input) {
            *e = true;
        }
    }

    /// Closes the open chunk and hands it to the operating system.
    pub fn flush(&mut self) -> Result<()> {
        match self.current.as_mut() {
            Some((rec, _)) => rec.flush(),
            None => Ok(()),
        }
    }

    /// Finishes the last part; the counts of every part.
    pub fn finish(&mut self) -> Result<RecordingSummary> {
        self.close_part()?;
        Ok(self.done.clone())
    }
}
