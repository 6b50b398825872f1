//! Streaming reader of railnav MCAP files (constant memory, CRC-checked), and
//! the fast summary-section reader.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context as _, Result};
use mcap::records::{Channel, MessageHeader, Record, SchemaHeader};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::{EOS_METADATA, PROFILE};
use crate::io::raw::{self, RAW_ENCODING};
use crate::msg::{MsgKind, LAYOUT_VERSION};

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
            let opcode = match self.next_event()? {
                None => return Ok(None),
                Some(Event::Read(n)) => {
                    self.fill(n)?;
                    continue;
                }
                Some(Event::Record(opcode)) => opcode,
            };
            if self.take_record(opcode)? {
                break;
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

    /// The next event of the parser (a record is copied to `scratch`).
    /// `None` at the end of the file; a parser error or panic ends the file.
    fn next_event(&mut self) -> Result<Option<Event>> {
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
        match next {
            None => {
                self.done = true;
                Ok(None)
            }
            Some(Err(e)) => {
                self.done = true;
                let hint = match e {
                    mcap::McapError::UnexpectedEof => " (file truncated?)",
                    _ => "",
                };
                Err(self.err(format!("{e}{hint}")))
            }
            Some(Ok(ev)) => Ok(Some(ev)),
        }
    }

    /// Feeds up to `n` more bytes of the file to the parser.
    fn fill(&mut self, n: usize) -> Result<()> {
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
        Ok(())
    }

    /// Parses the record in `scratch` and takes it in; true when it was a
    /// railnav message (now in `buf` and `current`).
    fn take_record(&mut self, opcode: u8) -> Result<bool> {
        let body = std::mem::take(&mut self.scratch);
        let message = self.apply_record(opcode, &body);
        self.scratch = body;
        message
    }

    fn apply_record(&mut self, opcode: u8, body: &[u8]) -> Result<bool> {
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
        let rec_no = self.records;
        match record {
            Record::Header(h) => self.check_profile(&h.profile),
            Record::Schema { header, data } => self.add_schema(&header, &data, rec_no)?,
            Record::Channel(c) => self.add_channel(&c, rec_no)?,
            Record::Message { header, data } => return self.take_message(&header, &data, rec_no),
            Record::Metadata(m) if m.name == EOS_METADATA => {
                for (k, v) in m.metadata {
                    self.ended.insert(k, v == "yes");
                }
            }
            _ => {}
        }
        Ok(false)
    }

    fn check_profile(&self, profile: &str) {
        if !profile.is_empty() && profile != PROFILE {
            tracing::warn!(
                "MCAP file {}: profile `{}`, not `{PROFILE}`",
                self.path.display(),
                profile
            );
        }
    }

    /// A railnav-raw-v1 schema must be one this build knows, with its layout.
    fn add_schema(&mut self, header: &SchemaHeader, data: &[u8], rec_no: u64) -> Result<()> {
        if header.encoding != RAW_ENCODING {
            return Ok(());
        }
        let path = &self.path;
        let kind = MsgKind::from_type_name(&header.name).ok_or_else(|| {
            anyhow!(
                "MCAP file {}, record {rec_no}: unknown railnav schema `{}` \
                 (this railnav knows layout v{LAYOUT_VERSION})",
                path.display(),
                header.name
            )
        })?;
        check_schema(kind, data).map_err(|e| {
            anyhow!(
                "MCAP file {}, record {rec_no}: schema `{}`: {e}",
                path.display(),
                header.name
            )
        })?;
        self.schemas.insert(header.id, kind);
        Ok(())
    }

    /// A channel on a railnav schema becomes a railnav channel.
    fn add_channel(&mut self, c: &Channel, rec_no: u64) -> Result<()> {
        let Some(kind) = self.schemas.get(&c.schema_id).copied() else {
            return Ok(());
        };
        if c.message_encoding != RAW_ENCODING {
            bail!(
                "MCAP file {}, record {rec_no}: channel {} has message encoding \
                 `{}`, expected `{RAW_ENCODING}`",
                self.path.display(),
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
        Ok(())
    }

    /// A message on a railnav channel is checked and copied to `buf`; true
    /// if it was one (messages on foreign channels are counted and skipped).
    fn take_message(&mut self, header: &MessageHeader, data: &[u8], rec_no: u64) -> Result<bool> {
        self.messages += 1;
        let Some(ch) = self.channels.get(&header.channel_id) else {
            self.skipped_foreign += 1;
            return Ok(false);
        };
        raw::check(ch.kind, data).map_err(|e| {
            anyhow!(
                "MCAP file {}, record {rec_no} (message {} on channel {}): {e}",
                self.path.display(),
                self.messages,
                ch.name
            )
        })?;
        self.buf.clear();
        self.buf.extend_from_slice(data);
        self.current = Some((
            header.channel_id,
            header.log_time,
            header.publish_time,
            header.sequence,
        ));
        Ok(true)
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
        let kind = MsgKind::from_type_name(&schema.name).ok_or_else(|| {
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
