//! MCAP audit recordings of railnav channels, and their reader.
//!
//! File layout (profile `railnav`):
//! - one MCAP **schema** per message kind: name = the iceoryx2 type name
//!   (`railnav.ImuSample.v1`), encoding [`RAW_ENCODING`] (`railnav-raw-v1`),
//!   data = a JSON document with the size, layout version and the field list
//!   (name, scalar type, byte offset, shape) of the raw little-endian repr(C)
//!   struct ([`super::raw::schema_json`]);
//! - one MCAP **channel** per railnav channel: topic = the channel name
//!   (`nav.filter`), message encoding `railnav-raw-v1`, metadata
//!   `railnav.kind`, `railnav.type_name`, `railnav.layout_version`;
//! - one MCAP **message** per railnav message: data = the exact bytes of the
//!   struct, `log_time` = header `t_s` in ns (saturated to [0, u64::MAX];
//!   clamped ones are counted), `publish_time` = wall clock (ns since the Unix
//!   epoch) when recorded, `sequence` = low 32 bits of header `seq` (the full
//!   64-bit `seq` is inside the bytes).
//!
//! The reader streams the file (constant memory), validates chunk and
//! data-section CRCs, and every error names the file and the record number.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Read};
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context as _, Result};
use mcap::records::{MessageHeader, Record};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::raw::{self, kind_type_name, RAW_ENCODING};
use crate::msg::{MsgKind, MsgRef, LAYOUT_VERSION};

/// MCAP profile written by railnav.
pub const PROFILE: &str = "railnav";

/// Name of the metadata record that tells which channels ended with
/// END_OF_STREAM before the recording was finished (`channel -> "yes"|"no"`).
pub const EOS_METADATA: &str = "railnav.end_of_stream";

/// Compression of MCAP chunks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum McapCompression {
    /// zstd (default): ~3-10x smaller for navigation data.
    #[default]
    Zstd,
    Lz4,
    /// Uncompressed chunks: readable by the plain C reader in tools/consumers/c.
    None,
}

impl McapCompression {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "zstd" => Some(Self::Zstd),
            "lz4" => Some(Self::Lz4),
            "none" => Some(Self::None),
            _ => None,
        }
    }
}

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

/// Records messages of any kind to one MCAP file.
pub struct McapRecorder {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    schema_ids: [u16; 16],
    channels: Vec<(String, MsgKind, u16, u64)>,
    ended: Vec<bool>,
    messages: u64,
    clamped: u64,
}

/// `t_s` in ns, saturated to u64; `None` when it had to be clamped.
pub fn log_time_ns(t_s: f64) -> (u64, bool) {
    let ns = t_s * 1e9;
    if ns.is_nan() || ns < 0.0 {
        (0, true)
    } else if ns >= u64::MAX as f64 {
        (u64::MAX, true)
    } else {
        (ns.round() as u64, false)
    }
}

fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

impl McapRecorder {
    /// Creates (truncates) `path`.
    pub fn create(path: &Path, compression: McapCompression) -> Result<Self> {
        if let Some(dir) = path.parent() {
            if !dir.as_os_str().is_empty() {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating directory {}", dir.display()))?;
            }
        }
        let file =
            File::create(path).with_context(|| format!("creating MCAP file {}", path.display()))?;
        let opts = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(format!("railnav {}", env!("CARGO_PKG_VERSION")))
            .compression(match compression {
                McapCompression::Zstd => Some(mcap::Compression::Zstd),
                McapCompression::Lz4 => Some(mcap::Compression::Lz4),
                McapCompression::None => None,
            });
        let mut writer = opts
            .create(BufWriter::with_capacity(1 << 20, file))
            .with_context(|| format!("starting MCAP file {}", path.display()))?;
        let mut meta = BTreeMap::new();
        meta.insert("railnav_version".into(), env!("CARGO_PKG_VERSION").into());
        meta.insert("layout_version".into(), LAYOUT_VERSION.to_string());
        meta.insert("encoding".into(), RAW_ENCODING.into());
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "railnav".into(),
                metadata: meta,
            })
            .with_context(|| format!("writing MCAP metadata to {}", path.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer: Some(writer),
            schema_ids: [0; 16],
            channels: Vec::new(),
            ended: Vec::new(),
            messages: 0,
            clamped: 0,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn writer(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>> {
        let path = self.path.display().to_string();
        self.writer
            .as_mut()
            .ok_or_else(|| anyhow!("MCAP file {path} is already finished"))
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
        let k = kind as usize;
        if self.schema_ids[k] == 0 {
            let data = serde_json::to_vec(&raw::schema_json(kind))?;
            let id = self
                .writer()?
                .add_schema(kind_type_name(kind), RAW_ENCODING, &data)
                .with_context(|| format!("MCAP file {path}: adding schema for {}", kind.name()))?;
            self.schema_ids[k] = id;
        }
        let mut meta = BTreeMap::new();
        meta.insert("railnav.kind".into(), kind.name().into());
        meta.insert("railnav.type_name".into(), kind_type_name(kind).into());
        meta.insert("railnav.layout_version".into(), LAYOUT_VERSION.to_string());
        let schema = self.schema_ids[k];
        let id = self
            .writer()?
            .add_channel(schema, name, RAW_ENCODING, &meta)
            .with_context(|| format!("MCAP file {path}: adding channel {name}"))?;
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
        let (log_time, clamped) = log_time_ns(h.t_s);
        let header = MessageHeader {
            channel_id: id,
            sequence: h.seq as u32,
            log_time,
            publish_time: wall_ns(),
        };
        let path = self.path.display().to_string();
        self.writer()?
            .write_to_known_channel(&header, raw::msg_bytes(msg))
            .with_context(|| format!("writing MCAP file {path}"))?;
        self.clamped += clamped as u64;
        self.messages += 1;
        self.channels[ch.0].3 += 1;
        Ok(())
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
            let path = self.path.display().to_string();
            self.writer()?
                .write_metadata(&mcap::records::Metadata {
                    name: EOS_METADATA.into(),
                    metadata: meta,
                })
                .with_context(|| format!("writing MCAP metadata to {path}"))?;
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

// ---------------------------------------------------------------------------
// Reader
// ---------------------------------------------------------------------------

/// A railnav channel found in an MCAP file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// MCAP channel id.
    pub id: u16,
    /// railnav channel name (the MCAP topic).
    pub name: String,
    pub kind: MsgKind,
}

/// One message record, borrowed from the reader until the next call.
#[derive(Debug, Clone, Copy)]
pub struct RawRecord<'a> {
    pub channel: &'a ChannelInfo,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    /// MCAP sequence (low 32 bits of header seq).
    pub sequence: u32,
    /// Exact struct bytes, already [`raw::check`]ed against the channel kind.
    pub data: &'a [u8],
    /// 1-based index of this record among all records of the file.
    pub record_no: u64,
    /// 1-based index among message records.
    pub message_no: u64,
}

/// Streams the messages of a railnav MCAP file.
pub struct McapReader {
    path: PathBuf,
    file: File,
    reader: LinearReader,
    /// schema id -> kind (only railnav-raw-v1 schemas)
    schemas: HashMap<u16, MsgKind>,
    channels: HashMap<u16, ChannelInfo>,
    /// channels in order of appearance
    order: Vec<u16>,
    buf: Vec<u8>,
    /// body of the current record (copied out of the parser)
    scratch: Vec<u8>,
    records: u64,
    messages: u64,
    /// messages on channels that are not railnav channels (foreign schema)
    skipped_foreign: u64,
    ended: BTreeMap<String, bool>,
    current: Option<(u16, u64, u64, u32)>,
    done: bool,
}

enum Event {
    Read(usize),
    Record(u8),
}

/// Records (and, with chunk CRC pre-validation, chunks) larger than this are
/// rejected as corrupt: the largest message is 11 KB, chunks are ~1 MiB.
const RECORD_LIMIT: usize = 64 << 20;

impl McapReader {
    pub fn open(path: &Path) -> Result<Self> {
        let file =
            File::open(path).with_context(|| format!("opening MCAP file {}", path.display()))?;
        // Chunk CRCs are checked before any record of the chunk is parsed:
        // mcap 0.26 can panic (subtract with overflow) on a corrupted record
        // length inside an uncompressed chunk; the CRC catches that first.
        let opts = LinearReaderOptions::default()
            .with_prevalidate_chunk_crcs(true)
            .with_validate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            .with_record_length_limit(RECORD_LIMIT);
        Ok(Self {
            path: path.to_path_buf(),
            file,
            reader: LinearReader::new_with_options(opts),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            order: Vec::new(),
            buf: Vec::with_capacity(16 << 10),
            scratch: Vec::with_capacity(16 << 10),
            records: 0,
            messages: 0,
            skipped_foreign: 0,
            ended: BTreeMap::new(),
            current: None,
            done: false,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Channels seen so far, in order of appearance (all of them once the
    /// file was read to the end; railnav writes them before their messages).
    pub fn channels(&self) -> Vec<&ChannelInfo> {
        self.order.iter().map(|id| &self.channels[id]).collect()
    }

    /// Channels the recorder saw end with END_OF_STREAM (from the
    /// [`EOS_METADATA`] record; complete once the file was read to the end).
    pub fn ended_channels(&self) -> &BTreeMap<String, bool> {
        &self.ended
    }

    /// Messages skipped because their channel is not a railnav-raw-v1 channel.
    pub fn skipped_foreign(&self) -> u64 {
        self.skipped_foreign
    }

    fn err(&self, what: impl std::fmt::Display) -> anyhow::Error {
        anyhow!(
            "MCAP file {}, record {}: {what}",
            self.path.display(),
            self.records + 1
        )
    }

    /// The next railnav message, or `None` at the (valid) end of the file.
    pub fn next_record(&mut self) -> Result<Option<RawRecord<'_>>> {
        if self.done {
            return Ok(None);
        }
        loop {
            // Last-resort guard: a panic inside the mcap crate on hostile
            // input (a chunk without CRC) becomes an error naming the record.
            let reader = &mut self.reader;
            let scratch = &mut self.scratch;
            let next = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                match reader.next_event()? {
                    Ok(LinearReadEvent::ReadRequest(n)) => Some(Ok(Event::Read(n))),
                    Ok(LinearReadEvent::Record { opcode, data }) => {
                        scratch.clear();
                        scratch.extend_from_slice(data);
                        Some(Ok(Event::Record(opcode)))
                    }
                    Err(e) => Some(Err(e)),
                }
            }));
            let next = match next {
                Ok(n) => n,
                Err(_) => {
                    self.done = true;
                    return Err(self.err("corrupt record (the MCAP parser failed on it)"));
                }
            };
            let event = match next {
                None => {
                    self.done = true;
                    return Ok(None);
                }
                Some(Err(e)) => {
                    self.done = true;
                    let hint = match e {
                        mcap::McapError::UnexpectedEof => " (file truncated?)",
                        _ => "",
                    };
                    return Err(self.err(format!("{e}{hint}")));
                }
                Some(Ok(ev)) => ev,
            };
            let opcode = match event {
                Event::Read(n) => {
                    let buf = self.reader.insert(n);
                    let got = match self.file.read(buf) {
                        Ok(g) => g,
                        Err(e) => {
                            self.done = true;
                            return Err(anyhow!(
                                "MCAP file {}: read error: {e}",
                                self.path.display()
                            ));
                        }
                    };
                    self.reader.notify_read(got);
                    continue;
                }
                Event::Record(opcode) => opcode,
            };
            let body = &self.scratch[..];
            let record = match mcap::parse_record(opcode, body) {
                Ok(r) => r,
                Err(e) => {
                    let msg = format!("cannot parse record (opcode {opcode:#04x}): {e}");
                    self.done = true;
                    return Err(anyhow!(
                        "MCAP file {}, record {}: {msg}",
                        self.path.display(),
                        self.records + 1
                    ));
                }
            };
            self.records += 1;
            let path = &self.path;
            let rec_no = self.records;
            match record {
                Record::Header(h) => {
                    if !h.profile.is_empty() && h.profile != PROFILE {
                        tracing::warn!(
                            "MCAP file {}: profile `{}`, not `{PROFILE}`",
                            path.display(),
                            h.profile
                        );
                    }
                }
                Record::Schema { header, data } => {
                    if header.encoding == RAW_ENCODING {
                        let kind = raw::kind_from_type_name(&header.name).ok_or_else(|| {
                            anyhow!(
                                "MCAP file {}, record {rec_no}: unknown railnav schema `{}` \
                                 (this railnav knows layout v{LAYOUT_VERSION})",
                                path.display(),
                                header.name
                            )
                        })?;
                        check_schema(kind, &data).map_err(|e| {
                            anyhow!(
                                "MCAP file {}, record {rec_no}: schema `{}`: {e}",
                                path.display(),
                                header.name
                            )
                        })?;
                        self.schemas.insert(header.id, kind);
                    }
                }
                Record::Channel(c) => {
                    if let Some(kind) = self.schemas.get(&c.schema_id).copied() {
                        if c.message_encoding != RAW_ENCODING {
                            bail!(
                                "MCAP file {}, record {rec_no}: channel {} has message encoding \
                                 `{}`, expected `{RAW_ENCODING}`",
                                path.display(),
                                c.topic,
                                c.message_encoding
                            );
                        }
                        if !self.channels.contains_key(&c.id) {
                            self.order.push(c.id);
                        }
                        self.channels.insert(
                            c.id,
                            ChannelInfo {
                                id: c.id,
                                name: c.topic.clone(),
                                kind,
                            },
                        );
                    }
                }
                Record::Message { header, data } => {
                    self.messages += 1;
                    let Some(ch) = self.channels.get(&header.channel_id) else {
                        self.skipped_foreign += 1;
                        continue;
                    };
                    raw::check(ch.kind, &data).map_err(|e| {
                        anyhow!(
                            "MCAP file {}, record {rec_no} (message {} on channel {}): {e}",
                            path.display(),
                            self.messages,
                            ch.name
                        )
                    })?;
                    self.buf.clear();
                    self.buf.extend_from_slice(&data);
                    self.current = Some((
                        header.channel_id,
                        header.log_time,
                        header.publish_time,
                        header.sequence,
                    ));
                    break;
                }
                Record::Metadata(m) if m.name == EOS_METADATA => {
                    for (k, v) in m.metadata {
                        self.ended.insert(k, v == "yes");
                    }
                }
                _ => {}
            }
        }
        let (id, log_time_ns, publish_time_ns, sequence) = self.current.expect("set above");
        Ok(Some(RawRecord {
            channel: &self.channels[&id],
            log_time_ns,
            publish_time_ns,
            sequence,
            data: &self.buf,
            record_no: self.records,
            message_no: self.messages,
        }))
    }
}

/// The railnav channels of a finished file, from its summary section (fast:
/// reads only the end of the file). Errors if the file has no summary (an
/// unfinished recording): use [`McapReader`] to read such a file up to its end.
pub fn summary_channels(path: &Path) -> Result<Vec<ChannelInfo>> {
    use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader};
    use std::io::Seek;
    let mut file =
        File::open(path).with_context(|| format!("opening MCAP file {}", path.display()))?;
    let mut reader = SummaryReader::new();
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| {
            anyhow!(
                "MCAP file {}: cannot read the summary section: {e}",
                path.display()
            )
        })? {
            SummaryReadEvent::ReadRequest(need) => {
                let n = file
                    .read(reader.insert(need))
                    .with_context(|| format!("reading MCAP file {}", path.display()))?;
                reader.notify_read(n);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = file
                    .seek(to)
                    .with_context(|| format!("seeking in MCAP file {}", path.display()))?;
                reader.notify_seeked(pos);
            }
        }
    }
    let summary = reader.finish().ok_or_else(|| {
        anyhow!(
            "MCAP file {}: no summary section (recording not finished?)",
            path.display()
        )
    })?;
    let mut out = Vec::new();
    for (id, c) in &summary.channels {
        let Some(schema) = &c.schema else { continue };
        if schema.encoding != RAW_ENCODING {
            continue;
        }
        let kind = raw::kind_from_type_name(&schema.name).ok_or_else(|| {
            anyhow!(
                "MCAP file {}: channel {} has unknown railnav schema `{}`",
                path.display(),
                c.topic,
                schema.name
            )
        })?;
        check_schema(kind, &schema.data).map_err(|e| {
            anyhow!(
                "MCAP file {}: schema `{}`: {e}",
                path.display(),
                schema.name
            )
        })?;
        out.push(ChannelInfo {
            id: *id,
            name: c.topic.clone(),
            kind,
        });
    }
    out.sort_by_key(|c| c.id);
    Ok(out)
}

/// The schema stored in a file describes the same layout as this build's.
fn check_schema(kind: MsgKind, data: &[u8]) -> Result<()> {
    let v: serde_json::Value =
        serde_json::from_slice(data).map_err(|e| anyhow!("schema JSON does not parse: {e}"))?;
    let want = raw::schema_json(kind);
    for key in ["layout_version", "size", "fields"] {
        if v.get(key) != want.get(key) {
            bail!(
                "`{key}` differs from this railnav's layout v{LAYOUT_VERSION} \
                 (file: {}, here: {})",
                v.get(key)
                    .map(|x| x.to_string())
                    .unwrap_or("missing".into()),
                want[key]
            );
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------
// info / dump (CLI logic)
// ---------------------------------------------------------------------------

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
    for f in raw::fields(kind) {
        if f.is_padding() {
            continue;
        }
        match (f.scalar, f.shape.as_slice()) {
            (raw::Scalar::Utf8, _) | (_, []) => cols.push(f.name.clone()),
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

fn csv_row(rec: &RawRecord<'_>, fields: &[raw::FieldDesc]) -> String {
    let mut out = vec![
        csv_quote(&rec.channel.name),
        rec.log_time_ns.to_string(),
        rec.publish_time_ns.to_string(),
    ];
    for f in fields {
        if f.is_padding() {
            continue;
        }
        if f.scalar == raw::Scalar::Utf8 {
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

fn json_row(rec: &RawRecord<'_>, fields: &[raw::FieldDesc]) -> serde_json::Value {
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
            (raw::Scalar::Utf8, _) => raw::read_text(f, rec.data).into(),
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
    let mut fields_cache: HashMap<MsgKind, Vec<raw::FieldDesc>> = HashMap::new();
    let mut last_csv_kind: Option<MsgKind> = None;
    while let Some(rec) = r.next_record()? {
        if channel.is_some_and(|c| c != rec.channel.name) {
            continue;
        }
        let kind = rec.channel.kind;
        let fields = fields_cache
            .entry(kind)
            .or_insert_with(|| raw::fields(kind));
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
    fn log_time_saturates_and_counts() {
        assert_eq!(log_time_ns(1.5), (1_500_000_000, false));
        assert_eq!(log_time_ns(-1.0), (0, true));
        assert_eq!(log_time_ns(f64::NAN), (0, true));
        assert_eq!(log_time_ns(1e30), (u64::MAX, true));
        // A GNSS time of 2026 (~1.45e9 s) fits in ns; f64 resolves it to
        // ~0.24 us there, so log_time is exact to that resolution.
        let (ns, c) = log_time_ns(1.45e9 + 0.005);
        assert!(!c);
        assert!(
            (ns as i128 - 1_450_000_000_005_000_000i128).abs() < 300,
            "{ns}"
        );
    }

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
