//! The MCAP recorder: one schema per kind, one channel per railnav channel,
//! one message per railnav message (layout in [`super`]).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use anyhow::{anyhow, bail, Context as _, Result};
use mcap::records::MessageHeader;

use super::time::{gps_to_unix_ns, GPS_EPOCH_UNIX_S};
use super::{McapCompression, EOS_METADATA, PROFILE, TIME_METADATA};
use crate::io::foxglove::{self, TwinEncoder, TwinKind};
use crate::io::raw::{self, RAW_ENCODING};
use crate::msg::{MsgKind, MsgRef, LAYOUT_VERSION};

/// How `log_time` is made (also in the file's `railnav` metadata).
pub const LOG_TIME_RULE: &str = "Unix ns (UTC) of header.t_s, read as GPS seconds since \
     1980-01-06, minus the leap seconds GPS - UTC";
/// How `publish_time` is made.
pub const PUBLISH_TIME_RULE: &str =
    "wall clock (Unix ns, UTC) when the recorder received the message";

/// Index of a channel added to a [`McapRecorder`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecChannel(usize);

/// Counts of a finished recording.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordSummary {
    pub path: PathBuf,
    /// (channel, kind, messages written)
    pub channels: Vec<(String, MsgKind, u64)>,
    pub messages: u64,
    /// Messages whose `t_s` was negative, NaN or too large for a u64 of ns
    /// (recorded with a clamped `log_time`; the bytes keep the true value).
    pub clamped_log_times: u64,
}

/// How a recording is written: chunk compression and chunk size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriterOptions {
    pub compression: McapCompression,
    /// Target uncompressed chunk size, bytes: a chunk is closed (compressed,
    /// written, indexed) once it holds this much. With
    /// [`McapRecorder::flush`] this bounds what a crash can lose.
    pub chunk_bytes: u64,
}

/// The `mcap` crate's default chunk size (768 KiB).
pub const DEFAULT_CHUNK_BYTES: u64 = 768 << 10;

impl WriterOptions {
    pub fn new(compression: McapCompression) -> Self {
        Self {
            compression,
            chunk_bytes: DEFAULT_CHUNK_BYTES,
        }
    }
}

/// The file under the MCAP writer: buffered, and counting its size (for
/// rotation by size).
pub(super) struct SizedFile {
    inner: BufWriter<File>,
    pos: u64,
    size: Arc<AtomicU64>,
}

impl Write for SizedFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.pos += n as u64;
        self.size.fetch_max(self.pos, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl Seek for SizedFile {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        self.pos = self.inner.seek(to)?;
        self.size.fetch_max(self.pos, Ordering::Relaxed);
        Ok(self.pos)
    }
}

/// Records messages of any kind to one MCAP file.
pub struct McapRecorder {
    path: PathBuf,
    writer: Option<mcap::Writer<SizedFile>>,
    /// MCAP schema id of each kind added so far.
    schema_ids: HashMap<MsgKind, u16>,
    channels: Vec<(String, MsgKind, u16, u64)>,
    /// The twin channels of each channel (which, MCAP id) and their encoder.
    twins: Vec<(Vec<(TwinKind, u16)>, TwinEncoder)>,
    /// Whether channels added get their standard-encoded twins.
    standard: bool,
    /// Scratch buffer of the twin encoders (reused: no allocation per message).
    twin_buf: Vec<u8>,
    /// MCAP schema id of each twin schema name added so far.
    twin_schema_ids: HashMap<String, u16>,
    ended: Vec<bool>,
    messages: u64,
    clamped: u64,
    /// GPS − UTC of the first and the last message written, s.
    offsets: Option<(i64, i64)>,
    /// Size of the file written so far, bytes.
    size: Arc<AtomicU64>,
}

/// `log_time` of a message at GPS time `t_s`: Unix ns (UTC) converted with
/// the leap-second table ([`super::time`]), saturated to u64; the flag is true
/// when it had to be clamped (NaN, before 1970, after 2554).
pub fn log_time_ns(t_s: f64) -> (u64, bool) {
    match gps_to_unix_ns(t_s) {
        Some((ns, _)) => (ns, false),
        None if t_s > 0.0 => (u64::MAX, true),
        None => (0, true),
    }
}

fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

impl McapRecorder {
    /// Creates (truncates) `path` with the default chunk size.
    pub fn create(path: &Path, compression: McapCompression) -> Result<Self> {
        Self::create_with(path, WriterOptions::new(compression))
    }

    /// Creates (truncates) `path`.
    pub fn create_with(path: &Path, options: WriterOptions) -> Result<Self> {
        let compression = options.compression;
        if let Some(dir) = path.parent() {
            if !dir.as_os_str().is_empty() {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating directory {}", dir.display()))?;
            }
        }
        let file = crate::io::safe_fs::create_output(path)
            .with_context(|| format!("creating MCAP file {}", path.display()))?;
        let opts = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(format!("railnav {}", env!("CARGO_PKG_VERSION")))
            .compression(match compression {
                McapCompression::Zstd => Some(mcap::Compression::Zstd),
                McapCompression::Lz4 => Some(mcap::Compression::Lz4),
                McapCompression::None => None,
            })
            .chunk_size(Some(options.chunk_bytes.max(1)));
        let size = Arc::new(AtomicU64::new(0));
        let sized = SizedFile {
            inner: BufWriter::with_capacity(256 << 10, file),
            pos: 0,
            size: size.clone(),
        };
        let mut writer = opts
            .create(sized)
            .with_context(|| format!("starting MCAP file {}", path.display()))?;
        let mut meta = BTreeMap::new();
        meta.insert("railnav_version".into(), env!("CARGO_PKG_VERSION").into());
        meta.insert("layout_version".into(), LAYOUT_VERSION.to_string());
        meta.insert("encoding".into(), RAW_ENCODING.into());
        meta.insert("log_time".into(), LOG_TIME_RULE.into());
        meta.insert("publish_time".into(), PUBLISH_TIME_RULE.into());
        meta.insert("gps_epoch_unix_s".into(), GPS_EPOCH_UNIX_S.to_string());
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "railnav".into(),
                metadata: meta,
            })
            .with_context(|| format!("writing MCAP metadata to {}", path.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer: Some(writer),
            schema_ids: HashMap::new(),
            channels: Vec::new(),
            twins: Vec::new(),
            standard: true,
            twin_buf: Vec::with_capacity(8192),
            twin_schema_ids: HashMap::new(),
            ended: Vec::new(),
            messages: 0,
            clamped: 0,
            offsets: None,
            size,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether channels added from now on also get their standard-encoded
    /// twins (protobuf, Foxglove schemas; default true). Without them the
    /// file holds the raw form only.
    pub fn set_standard(&mut self, on: bool) {
        self.standard = on;
    }

    /// Messages written so far (raw channels).
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Bytes written to the file so far (chunks still open not included).
    pub fn bytes_written(&self) -> u64 {
        self.size.load(Ordering::Relaxed)
    }

    /// Closes the open chunk (compressed, written, its message index
    /// after it) and hands the buffered bytes to the operating system: a
    /// recorder killed after this leaves a file readable up to here.
    pub fn flush(&mut self) -> Result<()> {
        let path = &self.path;
        if let Some(w) = self.writer.as_mut() {
            w.flush()
                .with_context(|| format!("flushing MCAP file {}", path.display()))?;
        }
        Ok(())
    }

    fn writer(&mut self) -> Result<&mut mcap::Writer<SizedFile>> {
        let path = &self.path;
        self.writer
            .as_mut()
            .ok_or_else(|| anyhow!("MCAP file {} is already finished", path.display()))
    }

    /// Declares railnav channel `name` of `kind`. Names must be unique.
    pub fn add_channel(&mut self, name: &str, kind: MsgKind) -> Result<RecChannel> {
        if self.channels.iter().any(|c| c.0 == name) {
            bail!(
                "MCAP file {}: channel `{name}` added twice",
                self.path.display()
            );
        }
        let path = self.path.display().to_string();
        if !self.schema_ids.contains_key(&kind) {
            let data = serde_json::to_vec(&raw::schema_json(kind))?;
            let id = self
                .writer()?
                .add_schema(kind.type_name(), RAW_ENCODING, &data)
                .with_context(|| format!("MCAP file {path}: adding schema for {}", kind.name()))?;
            self.schema_ids.insert(kind, id);
        }
        let mut meta = BTreeMap::new();
        meta.insert("railnav.kind".into(), kind.name().into());
        meta.insert("railnav.type_name".into(), kind.type_name().into());
        meta.insert("railnav.layout_version".into(), LAYOUT_VERSION.to_string());
        let schema = self.schema_ids[&kind];
        let id = self
            .writer()?
            .add_channel(schema, name, RAW_ENCODING, &meta)
            .with_context(|| format!("MCAP file {path}: adding channel {name}"))?;
        let mut twin_ids = Vec::new();
        if self.standard {
            for t in foxglove::twins(name, kind) {
                let (sname, senc, sdata) = &t.schema;
                let sid = match self.twin_schema_ids.get(sname) {
                    Some(id) => *id,
                    None => {
                        let id = self
                            .writer()?
                            .add_schema(sname, senc, sdata)
                            .with_context(|| format!("MCAP file {path}: adding schema {sname}"))?;
                        self.twin_schema_ids.insert(sname.clone(), id);
                        id
                    }
                };
                let mut tmeta = BTreeMap::new();
                tmeta.insert("railnav.channel".into(), name.to_string());
                let tid = self
                    .writer()?
                    .add_channel(sid, &t.topic, t.message_encoding, &tmeta)
                    .with_context(|| format!("MCAP file {path}: adding channel {}", t.topic))?;
                twin_ids.push((t.which, tid));
            }
        }
        self.twins.push((twin_ids, TwinEncoder::new(kind)));
        self.channels.push((name.to_string(), kind, id, 0));
        self.ended.push(false);
        Ok(RecChannel(self.channels.len() - 1))
    }

    /// Writes one message on `ch`. Its kind must be the channel's kind.
    pub fn write(&mut self, ch: RecChannel, msg: MsgRef<'_>) -> Result<()> {
        let (name, kind, id, _) = self
            .channels
            .get(ch.0)
            .ok_or_else(|| anyhow!("MCAP file {}: no channel #{}", self.path.display(), ch.0))?;
        if msg.kind() != *kind {
            bail!(
                "MCAP file {}: a `{}` message on channel {name} of kind `{}`",
                self.path.display(),
                msg.kind().name(),
                kind.name()
            );
        }
        let id = *id;
        let h = msg.header();
        let (log_time, clamped) = match gps_to_unix_ns(h.t_s) {
            Some((ns, off)) => {
                let first = self.offsets.map_or(off, |o| o.0);
                self.offsets = Some((first, off));
                (ns, false)
            }
            None => log_time_ns(h.t_s),
        };
        let header = MessageHeader {
            channel_id: id,
            sequence: h.seq as u32,
            log_time,
            publish_time: wall_ns(),
        };
        // No formatting per message: the path is formatted on error only.
        let path = &self.path;
        let w = self
            .writer
            .as_mut()
            .ok_or_else(|| anyhow!("MCAP file {} is already finished", path.display()))?;
        w.write_to_known_channel(&header, msg.bytes())
            .with_context(|| format!("writing MCAP file {}", path.display()))?;
        let (twins, enc) = &mut self.twins[ch.0];
        for (which, tid) in twins.iter() {
            if enc.encode(*which, msg, log_time, &mut self.twin_buf) {
                let th = MessageHeader {
                    channel_id: *tid,
                    ..header
                };
                w.write_to_known_channel(&th, &self.twin_buf)
                    .with_context(|| format!("writing MCAP file {}", path.display()))?;
            }
        }
        self.clamped += clamped as u64;
        self.messages += 1;
        self.channels[ch.0].3 += 1;
        Ok(())
    }

    /// Writes a metadata record `name` (e.g. the pipeline file's text).
    pub fn write_metadata(&mut self, name: &str, metadata: BTreeMap<String, String>) -> Result<()> {
        let path = self.path.display().to_string();
        self.writer()?
            .write_metadata(&mcap::records::Metadata {
                name: name.into(),
                metadata,
            })
            .with_context(|| format!("writing MCAP metadata `{name}` to {path}"))
    }

    /// The [`TIME_METADATA`] record: the GPS − UTC offsets used.
    fn time_metadata(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("log_time".into(), LOG_TIME_RULE.into());
        m.insert("gps_epoch_unix_s".into(), GPS_EPOCH_UNIX_S.to_string());
        if let Some((first, last)) = self.offsets {
            m.insert("gps_minus_utc_s".into(), first.to_string());
            m.insert("gps_minus_utc_s_last".into(), last.to_string());
        }
        m.insert("clamped_log_times".into(), self.clamped.to_string());
        m
    }

    /// Notes that `ch` delivered its END_OF_STREAM (an EOS message carries
    /// no data and is not recorded as a message): written at [`Self::finish`]
    /// as the metadata record [`EOS_METADATA`], `channel -> "yes" | "no"`.
    pub fn mark_end_of_stream(&mut self, ch: RecChannel) {
        if let Some(e) = self.ended.get_mut(ch.0) {
            *e = true;
        }
    }

    /// Writes the end-of-stream metadata and the summary, and closes the file.
    pub fn finish(&mut self) -> Result<RecordSummary> {
        if self.writer.is_some() {
            let meta: BTreeMap<String, String> = self
                .channels
                .iter()
                .zip(&self.ended)
                .map(|(c, e)| (c.0.clone(), if *e { "yes" } else { "no" }.to_string()))
                .collect();
            self.write_metadata(EOS_METADATA, meta)?;
            let time = self.time_metadata();
            self.write_metadata(TIME_METADATA, time)?;
        }
        if let Some(mut w) = self.writer.take() {
            w.finish()
                .with_context(|| format!("finishing MCAP file {}", self.path.display()))?;
            let mut inner = w.into_inner();
            std::io::Write::flush(&mut inner)
                .with_context(|| format!("flushing MCAP file {}", self.path.display()))?;
        }
        Ok(RecordSummary {
            path: self.path.clone(),
            channels: self
                .channels
                .iter()
                .map(|(n, k, _, c)| (n.clone(), *k, *c))
                .collect(),
            messages: self.messages,
            clamped_log_times: self.clamped,
        })
    }
}

impl Drop for McapRecorder {
    fn drop(&mut self) {
        if self.writer.is_some() {
            if let Err(e) = self.finish() {
                tracing::error!("{e:#}");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_time_is_unix_ns_from_gps_and_saturates() {
        assert_eq!(log_time_ns(1.5), (315_964_801_500_000_000, false));
        assert_eq!(log_time_ns(-4e8), (0, true));
        assert_eq!(log_time_ns(f64::NAN), (0, true));
        assert_eq!(log_time_ns(1e30), (u64::MAX, true));
        // GPS week 2345, 356 400.005 s of week = 2024-12-19 02:59:42.005 UTC;
        // f64 resolves ~1.4e9 s to ~0.24 us.
        let (ns, c) = log_time_ns(2345.0 * 604_800.0 + 356_400.005);
        assert!(!c);
        assert!(
            (ns as i128 - 1_734_577_182_005_000_000i128).abs() < 300,
            "{ns}"
        );
    }
}
