//! MCAP audit recordings of railnav channels, and their reader.
//!
//! File layout (profile `railnav`):
//! - one MCAP **schema** per message kind: name = the iceoryx2 type name
//!   (`railnav.ImuSample.v1`), encoding [`RAW_ENCODING`](super::raw::RAW_ENCODING) (`railnav-raw-v1`),
//!   data = a JSON document with the size, layout version and the field list
//!   (name, scalar type, byte offset, shape) of the raw little-endian repr(C)
//!   struct ([`super::raw::schema_json`]);
//! - one MCAP **channel** per railnav channel: topic = the channel name
//!   (`nav.filter`), message encoding `railnav-raw-v1`, metadata
//!   `railnav.kind`, `railnav.type_name`, `railnav.layout_version`;
//! - one MCAP **message** per railnav message: data = the exact bytes of the
//!   struct, `log_time` = header `t_s` (GPS seconds) as Unix ns, UTC, with
//!   the leap seconds of [`time`] (saturated to [0, u64::MAX]; clamped ones
//!   are counted), `publish_time` = wall clock (ns since the Unix epoch) when
//!   recorded, `sequence` = low 32 bits of header `seq` (the full 64-bit
//!   `seq` is inside the bytes);
//! - metadata records: `railnav` (version, layout, the time rules),
//!   [`PIPELINE_METADATA`] and [`CONFIG_METADATA_PREFIX`]`<stage>` (the text
//!   of the pipeline file and of the sensor configs, when recorded by a
//!   pipeline), and at the end [`EOS_METADATA`] and [`TIME_METADATA`] (the
//!   GPS − UTC offset used).
//!
//! The reader streams the file (constant memory), validates chunk and
//! data-section CRCs, and every error names the file and the record number.
//!
//! Submodules: [`writer`] (the recorder), [`reader`] (the streaming reader and
//! the summary reader), [`dump`] (`railnav mcap info` / `dump`), [`export`]
//! (`railnav mcap export`), [`recover`] (`railnav mcap recover`: a complete
//! file from what a killed recorder left) and [`time`] (GPS time to Unix
//! time).

pub mod dump;
pub mod export;
pub mod reader;
pub mod recover;
pub mod rotate;
pub mod time;
pub mod writer;

pub use dump::{dump, info, ChannelStats, DumpFormat, FileInfo};
pub use export::{export, ExportFormat, ExportTarget};
pub use reader::{summary_channels, ChannelInfo, McapReader, RawRecord};
pub use recover::{recover, RecoverReport};
pub use rotate::{part_path, RecordingSummary, RotatingRecorder, Rotation};
pub use time::{gps_minus_utc_s, gps_to_unix_ns};
pub use writer::{log_time_ns, McapRecorder, RecChannel, RecordSummary, WriterOptions};

/// MCAP profile written by railnav.
pub const PROFILE: &str = "railnav";

/// Name of the metadata record that tells which channels ended with
/// END_OF_STREAM before the recording was finished (`channel -> "yes"|"no"`).
pub const EOS_METADATA: &str = "railnav.end_of_stream";

/// Name of the metadata record with the time conversion: how `log_time`
/// was made and the GPS − UTC offset (leap seconds) used.
pub const TIME_METADATA: &str = "railnav.time";

/// Name of the metadata record with the pipeline file (`path`, `text`).
pub const PIPELINE_METADATA: &str = "railnav.pipeline";

/// Prefix of the metadata records with the sensor configs the pipeline's
/// stages read (`railnav.config.<stage>`: `path`, `text`).
pub const CONFIG_METADATA_PREFIX: &str = "railnav.config.";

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
