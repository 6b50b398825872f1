//! `railnav mcap recover`: a complete MCAP file (summary, indexes,
//! statistics) from what a killed recorder left.
//!
//! A recorder killed with `kill -9` leaves a file with a header, its
//! metadata, and a run of complete chunks, then possibly the start of a
//! chunk that was being written, and no summary or footer. This walks the
//! top-level records of the data section by their framing (opcode, u64
//! length: the one rule of the MCAP format that a truncated file still
//! keeps), parses each with the `mcap` crate, and copies the schemas,
//! channels, messages, metadata and attachments of every record that is
//! complete and valid into a new file written by the `mcap` crate's
//! writer. A chunk is kept whole or not at all: its CRC is checked and all
//! its records are parsed before any is copied. The first record that is
//! incomplete or invalid ends the copy; everything after it is cut and
//! reported (offset, bytes, why).
//!
//! Why the walk is written here: the `mcap` crate's readers stop with an
//! error at a truncated file without saying where the last complete record
//! ended, and its linear reader yields the records of a chunk only after the
//! whole chunk was read, so the framing walk is needed to report the cut.

use std::collections::{BTreeMap, HashSet};
use std::fs::File;
use std::io::{BufReader, BufWriter, Read};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _, Result};
use mcap::read::ChunkReader;
use mcap::records::Record;

/// Name of the metadata record a recovered file gets: where it came from
/// and what was cut.
pub const RECOVERED_METADATA: &str = "railnav.recovered";

/// Records larger than this are taken as corrupt (chunks are ~1 MiB).
const RECORD_LIMIT: u64 = 256 << 20;

/// What [`recover`] kept and cut.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecoverReport {
    pub input: PathBuf,
    pub output: PathBuf,
    /// Size of the input file, bytes.
    pub input_bytes: u64,
    /// Bytes of the input up to the end of the last record kept.
    pub kept_bytes: u64,
    pub chunks: u64,
    pub messages: u64,
    pub schemas: u64,
    pub channels: u64,
    pub metadata: u64,
    pub attachments: u64,
    /// Why the copy stopped before the end of the input's data section,
    /// `None` if it reached it (the input was complete or ended exactly
    /// after a record).
    pub cut: Option<String>,
    /// The input had its data-end record (it was finished).
    pub input_finished: bool,
}

impl RecoverReport {
    /// Bytes of the input that were not kept (0 for a complete input's
    /// data section; the summary section of a finished file is rebuilt).
    pub fn cut_bytes(&self) -> u64 {
        if self.input_finished {
            0
        } else {
            self.input_bytes - self.kept_bytes
        }
    }
}

impl std::fmt::Display for RecoverReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "recovered {} messages in {} chunks ({} schemas, {} channels, {} metadata, {} attachments) from {} into {}",
            self.messages,
            self.chunks,
            self.schemas,
            self.channels,
            self.metadata,
            self.attachments,
            self.input.display(),
            self.output.display()
        )?;
        match &self.cut {
            None if self.input_finished => writeln!(f, "the input was complete: nothing cut"),
            None => writeln!(
                f,
                "kept {} of {} bytes: the input ended after a complete record (no summary)",
                self.kept_bytes, self.input_bytes
            ),
            Some(why) => writeln!(
                f,
                "cut {} bytes from offset {} of {}: {why}",
                self.cut_bytes(),
                self.kept_bytes,
                self.input_bytes
            ),
        }
    }
}

/// Reads exactly `buf.len()` bytes, or fewer at the end of the file.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

fn opcode_name(op: u8) -> String {
    use mcap::records::op;
    match op {
        op::HEADER => "header".into(),
        op::FOOTER => "footer".into(),
        op::SCHEMA => "schema".into(),
        op::CHANNEL => "channel".into(),
        op::MESSAGE => "message".into(),
        op::CHUNK => "chunk".into(),
        op::MESSAGE_INDEX => "message index".into(),
        op::METADATA => "metadata".into(),
        op::ATTACHMENT => "attachment".into(),
        op::DATA_END => "data end".into(),
        _ => format!("opcode 0x{op:02x}"),
    }
}

/// The copying side: a new file, and the ids already declared in it.
struct Copier {
    writer: mcap::Writer<BufWriter<File>>,
    schemas: HashSet<u16>,
    channels: HashSet<u16>,
    report: RecoverReport,
}

impl Copier {
    fn copy(&mut self, rec: &Record<'_>) -> mcap::McapResult<()> {
        match rec {
            Record::Schema { header, data } => {
                if self.schemas.insert(header.id) {
                    self.writer.add_schema_with_id(
                        header.id,
                        &header.name,
                        &header.encoding,
                        data,
                    )?;
                    self.report.schemas += 1;
                }
            }
            Record::Channel(c) => {
                if self.channels.insert(c.id) {
                    self.writer.add_channel_with_id(
                        c.id,
                        c.schema_id,
                        &c.topic,
                        &c.message_encoding,
                        &c.metadata,
                    )?;
                    self.report.channels += 1;
                }
            }
            Record::Message { header, data } => {
                self.writer.write_to_known_channel(header, data)?;
                self.report.messages += 1;
            }
            Record::Metadata(m) => {
                self.writer.write_metadata(m)?;
                self.report.metadata += 1;
            }
            Record::Attachment { header, data, .. } => {
                self.writer.attach(&mcap::Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name.clone(),
                    media_type: header.media_type.clone(),
                    data: std::borrow::Cow::Borrowed(data),
                })?;
                self.report.attachments += 1;
            }
            // Indexes, statistics and summary records are rebuilt by the writer.
            _ => {}
        }
        Ok(())
    }
}

/// Writes to `output` a complete MCAP file with everything of `input` up
/// to its last complete, valid record (module docs). `output` must differ
/// from `input`.
pub fn recover(input: &Path, output: &Path) -> Result<RecoverReport> {
    if let (Ok(a), Ok(b)) = (input.canonicalize(), output.canonicalize()) {
        if a == b {
            bail!("mcap recover: the output {} is the input", output.display());
        }
    }
    let file =
        File::open(input).with_context(|| format!("opening MCAP file {}", input.display()))?;
    let input_bytes = file.metadata()?.len();
    let mut r = BufReader::with_capacity(1 << 20, file);
    let mut magic = [0u8; 8];
    if read_full(&mut r, &mut magic)? < 8 || magic != mcap::MAGIC {
        bail!(
            "MCAP file {}, offset 0: expected the MCAP magic bytes, the file does not start with them",
            input.display()
        );
    }
    let mut offset = 8u64;
    let mut body: Vec<u8> = Vec::with_capacity(1 << 20);
    let mut copier: Option<Copier> = None;
    let mut report = RecoverReport {
        input: input.to_path_buf(),
        output: output.to_path_buf(),
        input_bytes,
        kept_bytes: offset,
        ..Default::default()
    };
    let mut pending: Vec<Record<'static>> = Vec::new();
    let cut = loop {
        let mut head = [0u8; 9];
        let n = read_full(&mut r, &mut head)?;
        if n == 0 {
            break None;
        }
        if n < 9 {
            break Some(format!("a record header is cut after {n} of its 9 bytes"));
        }
        let op = head[0];
        let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
        let remaining = input_bytes.saturating_sub(offset + 9);
        if len == u64::MAX {
            // The writer's placeholder until it has written the record.
            break Some(format!(
                "the {} record there is unfinished (its length was not written yet; {remaining} bytes of it)",
                opcode_name(op)
            ));
        }
        if len > remaining {
            break Some(format!(
                "the {} record there needs {len} bytes, {remaining} remain (written when the recorder stopped)",
                opcode_name(op)
            ));
        }
        if len > RECORD_LIMIT {
            break Some(format!(
                "the {} record there claims {len} bytes (corrupt length)",
                opcode_name(op)
            ));
        }
        body.resize(len as usize, 0);
        read_full(&mut r, &mut body)?;
        let rec = match mcap::parse_record(op, &body) {
            Ok(rec) => rec,
            Err(e) => {
                break Some(format!(
                    "the {} record there is invalid: {e}",
                    opcode_name(op)
                ))
            }
        };
        // A chunk is kept whole or not at all.
        pending.clear();
        let mut is_chunk = false;
        match rec {
            Record::Header(h) => {
                if copier.is_none() {
                    copier = Some(new_copier(output, &h.profile, &report)?);
                }
            }
            Record::Chunk { header, data } => {
                is_chunk = true;
                let inner = match ChunkReader::new(header, &data)
                    .and_then(|rd| rd.collect::<mcap::McapResult<Vec<_>>>())
                {
                    Ok(v) => v,
                    Err(e) => break Some(format!("the chunk there is invalid: {e}")),
                };
                pending.extend(inner.into_iter().map(Record::into_owned));
            }
            Record::DataEnd(_) => {
                report.input_finished = true;
                offset += 9 + len;
                report.kept_bytes = offset;
                break None;
            }
            Record::Footer(_) => break None,
            other => pending.push(other.into_owned()),
        }
        let c = match copier.as_mut() {
            Some(c) => c,
            None => {
                copier = Some(new_copier(output, "", &report)?);
                copier.as_mut().expect("just made")
            }
        };
        for rec in &pending {
            c.copy(rec)
                .with_context(|| format!("writing {}", output.display()))?;
        }
        c.report.chunks += is_chunk as u64;
        offset += 9 + len;
        report.kept_bytes = offset;
    };
    let mut c = match copier {
        Some(c) => c,
        None => new_copier(output, "", &report)?,
    };
    report.cut = cut;
    let counts = std::mem::take(&mut c.report);
    report.chunks = counts.chunks;
    report.messages = counts.messages;
    report.schemas = counts.schemas;
    report.channels = counts.channels;
    report.metadata = counts.metadata;
    report.attachments = counts.attachments;
    let mut meta = BTreeMap::new();
    meta.insert("source".into(), input.display().to_string());
    meta.insert("source_bytes".into(), input_bytes.to_string());
    meta.insert("kept_bytes".into(), report.kept_bytes.to_string());
    meta.insert("chunks".into(), report.chunks.to_string());
    meta.insert("messages".into(), report.messages.to_string());
    meta.insert("source_finished".into(), report.input_finished.to_string());
    meta.insert(
        "cut".into(),
        report.cut.clone().unwrap_or_else(|| "nothing".into()),
    );
    c.writer
        .write_metadata(&mcap::records::Metadata {
            name: RECOVERED_METADATA.into(),
            metadata: meta,
        })
        .with_context(|| format!("writing {}", output.display()))?;
    c.writer
        .finish()
        .with_context(|| format!("finishing {}", output.display()))?;
    let mut inner = c.writer.into_inner();
    std::io::Write::flush(&mut inner).with_context(|| format!("flushing {}", output.display()))?;
    Ok(report)
}

fn new_copier(output: &Path, profile: &str, report: &RecoverReport) -> Result<Copier> {
    let file = crate::io::safe_fs::create_output(output)
        .with_context(|| format!("creating MCAP file {}", output.display()))?;
    let writer = mcap::WriteOptions::new()
        .profile(profile)
        .library(format!(
            "railnav {} (mcap recover)",
            env!("CARGO_PKG_VERSION")
        ))
        .compression(Some(mcap::Compression::Zstd))
        .create(BufWriter::with_capacity(1 << 20, file))
        .with_context(|| format!("starting MCAP file {}", output.display()))?;
    Ok(Copier {
        writer,
        schemas: HashSet::new(),
        channels: HashSet::new(),
        report: RecoverReport {
            input: report.input.clone(),
            ..Default::default()
        },
    })
}
