//! The pipeline file (TOML, vector.dev-like) and the validation of its graph.
//!
//! ```toml
//! [pipeline]
//! name = "demo"            # service prefix railnav/<name>/<channel>; [A-Za-z0-9_-]
//! transport = "shm"        # "shm" (iceoryx2, one process per stage) | "inproc" (threads)
//! tick_ms = 10             # interval tick of every stage loop, 10..=50
//! health_ms = 1000         # Health period
//! max_restarts = 3         # per stage, before the supervisor gives up
//! restart_backoff_ms = 200 # first restart delay, doubled per restart
//! ready_timeout_ms = 10000 # a publisher waits this long for every consumer's ready handshake
//! stall_timeout_ms = 10000 # a stage whose upstream all finished and that makes no progress
//!                          # (and gets no END_OF_STREAM) this long fails the run
//! spin_us = 500            # busy-poll at most this long per predicted arrival of a periodic
//!                          # input (0 = off, else 10..=2000; docs/runtime.md)
//! spin_lead_us = 100       # start that spin this long before the predicted arrival (< spin_us)
//!
//! [channels.imu]           # optional: per-channel settings (defaults below)
//! type = "imu"             # optional; required only when no fixed-kind port implies it
//! buffer = 1024            # subscriber buffer, messages
//! history = 0              # samples a late subscriber gets
//! overflow = "block"       # "block" | "drop_oldest" | "drop_newest"
//! record = false           # a recorder stage records it
//! tap = true               # publish a copy on railnav/<name>/<channel>/tap for consumers
//!
//! [stages.ingest]
//! kind = "kfgins_source"
//! outputs = { imu = "imu.raw", gnss = "gnss.raw" }
//! imu_file = "data/imu.txt"    # kind-specific settings: passed to the builder
//! # feedback = ["port"]        # wildcard-input kinds only: inputs closing a declared loop
//! ```
//!
//! Cycles are rejected unless an edge of the cycle enters through an input
//! port declared `feedback` (the mech<->filter correction loop).
//!
//! Every error names the file, the line and the key.

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};

use crate::msg::MsgKind;
use crate::stages::api::{PortInfo, PortSpec, Role, SettingError, StageContext, StageSpec};
use crate::transport::fault::StartFault;

/// Name of the channel every stage publishes its `Health` on.
pub const HEALTH_CHANNEL: &str = "health";
/// Default `[pipeline] spin_us` (docs/runtime.md, "Latency at low rates").
pub const DEFAULT_SPIN_US: u64 = 500;
/// Default `[pipeline] spin_lead_us`.
pub const DEFAULT_SPIN_LEAD_US: u64 = 100;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TransportKind {
    Shm,
    Inproc,
}

/// What a publisher does when a consumer's buffer is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Overflow {
    /// Lossless: the publisher waits (iceoryx2 `safe_overflow = false`,
    /// `RetryUntilDelivered`, bounded by `block_timeout_ms`, then counted as undelivered).
    Block,
    /// The consumer loses its oldest samples (iceoryx2 `safe_overflow = true`).
    DropOldest,
    /// The new sample is not delivered (`safe_overflow = false`, `DiscardData`), counted.
    DropNewest,
}

impl Overflow {
    pub fn name(self) -> &'static str {
        match self {
            Overflow::Block => "block",
            Overflow::DropOldest => "drop_oldest",
            Overflow::DropNewest => "drop_newest",
        }
    }
}

#[derive(Debug, Clone)]
pub struct Channel {
    pub name: String,
    pub kind: MsgKind,
    pub buffer: usize,
    pub history: usize,
    pub overflow: Overflow,
    pub record: bool,
    pub tap: bool,
    pub block_timeout_ms: u64,
    /// (stage index, output port index)
    pub publisher: (usize, usize),
    /// (stage index, input port index)
    pub consumers: Vec<(usize, usize)>,
}

#[derive(Debug, Clone)]
pub struct StageInst {
    pub name: String,
    pub kind: String,
    pub spec: StageSpec,
    pub role: Role,
    pub settings: toml::Table,
    /// Injected start-up faults (`fault = { .. }`; none by default).
    pub fault: StartFault,
    pub inputs: Vec<PortInfo>,
    pub outputs: Vec<PortInfo>,
    pub line: usize,
}

#[derive(Debug, Clone)]
pub struct Pipeline {
    pub path: PathBuf,
    pub base_dir: PathBuf,
    pub name: String,
    pub transport: TransportKind,
    pub tick_ms: u64,
    pub health_ms: u64,
    pub max_restarts: u32,
    pub restart_backoff_ms: u64,
    /// A publisher waits at most this long at start for the ready handshake
    /// of every pipeline consumer of its outputs (then sends anyway; what does
    /// not arrive is counted as undelivered).
    pub ready_timeout_ms: u64,
    /// A stage whose upstream stages have all finished, that still sends
    /// heartbeats but makes no progress (received/published unchanged) and
    /// has not finished for this long is reported and the run fails.
    pub stall_timeout_ms: u64,
    /// Longest busy-poll per predicted arrival of a periodic input, µs
    /// (0 = off; `transport::spin`).
    pub spin_us: u64,
    /// The spin starts this long before the predicted arrival, µs.
    pub spin_lead_us: u64,
    pub channels: BTreeMap<String, Channel>,
    pub stages: Vec<StageInst>,
    /// Settings-key line numbers: "stages.NAME.KEY" -> line.
    lines: HashMap<String, usize>,
}

/// One validation error: file, line, key, what was expected.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    pub line: usize,
    pub key: String,
    pub message: String,
}

/// All problems found in a pipeline file.
#[derive(Debug, Clone)]
pub struct PipelineError {
    pub file: PathBuf,
    pub problems: Vec<Problem>,
}

impl fmt::Display for PipelineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, p) in self.problems.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(
                f,
                "{}:{}: `{}`: {}",
                self.file.display(),
                p.line,
                p.key,
                p.message
            )?;
        }
        Ok(())
    }
}
impl std::error::Error for PipelineError {}

struct Ctx<'t> {
    text: &'t str,
    problems: Vec<Problem>,
}

impl Ctx<'_> {
    fn line_of(&self, span: Option<std::ops::Range<usize>>) -> usize {
        match span {
            Some(r) => {
                self.text[..r.start.min(self.text.len())]
                    .matches('\n')
                    .count()
                    + 1
            }
            None => 0,
        }
    }
    fn err(&mut self, line: usize, key: impl Into<String>, msg: impl Into<String>) {
        self.problems.push(Problem {
            line,
            key: key.into(),
            message: msg.into(),
        });
    }
}

fn key_line(c: &Ctx, t: &dyn toml_edit::TableLike, k: &str) -> usize {
    t.get_key_value(k)
        .map(|(key, item)| c.line_of(key.span().or_else(|| item.span())))
        .unwrap_or(0)
}

fn table_like<'a>(item: &'a toml_edit::Item) -> Option<&'a dyn toml_edit::TableLike> {
    item.as_table_like()
}

fn valid_name(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 64
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.')
}

struct RawChannel {
    line: usize,
    kind: Option<(MsgKind, usize)>,
    buffer: usize,
    history: usize,
    overflow: Overflow,
    record: bool,
    tap: Option<bool>,
    block_timeout_ms: u64,
}

impl Pipeline {
    /// The stage loop's spin setting (`spin_us`, `spin_lead_us`).
    pub fn spin_config(&self) -> crate::transport::spin::SpinConfig {
        crate::transport::spin::SpinConfig {
            budget: std::time::Duration::from_micros(self.spin_us),
            lead: std::time::Duration::from_micros(self.spin_lead_us),
        }
    }

    /// Parse and validate. With `check_settings`, every stage is also built
    /// once (settings validated, input files opened) and dropped.
    pub fn load(path: &Path, check_settings: bool) -> Result<Pipeline, PipelineError> {
        let text = std::fs::read_to_string(path).map_err(|e| PipelineError {
            file: path.to_path_buf(),
            problems: vec![Problem {
                line: 0,
                key: String::new(),
                message: format!("cannot read: {e}"),
            }],
        })?;
        Self::parse(path, &text, check_settings, None)
    }

    /// Parse and validate `text` (as if read from `path`). `out_dir` is used
    /// for the settings check only.
    ///
    /// Channels marked `record = true` are recorded by synthesized `recorder`
    /// stages named `record` (`record_2`, … for more than 8 channels, the
    /// port limit), writing `<out>/record.mcap`. They are appended to the text
    /// so that every line number of the file stays as written.
    pub fn parse(
        path: &Path,
        text: &str,
        check_settings: bool,
        out_dir: Option<&Path>,
    ) -> Result<Pipeline, PipelineError> {
        match with_recorders(text) {
            Some(t) => Self::parse_text(path, &t, check_settings, out_dir),
            None => Self::parse_text(path, text, check_settings, out_dir),
        }
    }

    fn parse_text(
        path: &Path,
        text: &str,
        check_settings: bool,
        out_dir: Option<&Path>,
    ) -> Result<Pipeline, PipelineError> {
        let fail = |problems: Vec<Problem>| PipelineError {
            file: path.to_path_buf(),
            problems,
        };
        let mut c = Ctx {
            text,
            problems: Vec::new(),
        };
        let doc = match toml_edit::ImDocument::parse(text) {
            Ok(d) => d,
            Err(e) => {
                let line = c.line_of(e.span());
                let msg = e.message().to_string();
                return Err(fail(vec![Problem {
                    line,
                    key: String::new(),
                    message: format!("TOML syntax error: {msg}"),
                }]));
            }
        };
        // The same text as plain values, for the settings passed to builders.
        let values: toml::Table = match toml::from_str(text) {
            Ok(v) => v,
            Err(e) => {
                let line = c.line_of(e.span());
                return Err(fail(vec![Problem {
                    line,
                    key: String::new(),
                    message: format!("TOML error: {}", e.message()),
                }]));
            }
        };
        let root = doc.as_table();
        for (k, _) in root.iter() {
            if !["pipeline", "channels", "stages"].contains(&k) {
                let l = key_line(&c, root, k);
                c.err(l, k, "unknown key (expected pipeline, channels, stages)");
            }
        }

        // [pipeline]
        let mut name = String::new();
        let mut transport = TransportKind::Shm;
        let mut tick_ms = 10u64;
        let mut health_ms = 1000u64;
        let mut max_restarts = 3u32;
        let mut restart_backoff_ms = 200u64;
        let mut ready_timeout_ms = 10_000u64;
        let mut stall_timeout_ms = 10_000u64;
        let mut spin_us = DEFAULT_SPIN_US;
        let mut spin_lead_us = DEFAULT_SPIN_LEAD_US;
        let mut spin_lead_line = 0usize;
        match root.get("pipeline").and_then(table_like) {
            None => c.err(
                1,
                "pipeline",
                "missing [pipeline] table (with at least `name`)",
            ),
            Some(t) => {
                for (k, item) in t.iter() {
                    let l = key_line(&c, t, k);
                    let key = format!("pipeline.{k}");
                    let v = item.as_value();
                    match k {
                        "name" => match v.and_then(|v| v.as_str()) {
                            Some(s) if valid_name(s) => name = s.to_string(),
                            _ => c.err(l, key, "expected a name of letters, digits, `_`, `-`, `.`"),
                        },
                        "description" => {
                            if v.and_then(|v| v.as_str()).is_none() {
                                c.err(l, key, "expected a string")
                            }
                        }
                        "transport" => match v.and_then(|v| v.as_str()) {
                            Some("shm") => transport = TransportKind::Shm,
                            Some("inproc") => transport = TransportKind::Inproc,
                            _ => c.err(l, key, "expected \"shm\" or \"inproc\""),
                        },
                        "tick_ms" => match v.and_then(|v| v.as_integer()) {
                            Some(x) if (10..=50).contains(&x) => tick_ms = x as u64,
                            _ => c.err(l, key, "expected an integer 10..=50"),
                        },
                        "health_ms" => match v.and_then(|v| v.as_integer()) {
                            Some(x) if (100..=10_000).contains(&x) => health_ms = x as u64,
                            _ => c.err(l, key, "expected an integer 100..=10000"),
                        },
                        "max_restarts" => match v.and_then(|v| v.as_integer()) {
                            Some(x) if (0..=100).contains(&x) => max_restarts = x as u32,
                            _ => c.err(l, key, "expected an integer 0..=100"),
                        },
                        "restart_backoff_ms" => match v.and_then(|v| v.as_integer()) {
                            Some(x) if (1..=60_000).contains(&x) => restart_backoff_ms = x as u64,
                            _ => c.err(l, key, "expected an integer 1..=60000"),
                        },
                        "ready_timeout_ms" => match v.and_then(|v| v.as_integer()) {
                            Some(x) if (100..=600_000).contains(&x) => ready_timeout_ms = x as u64,
                            _ => c.err(l, key, "expected an integer 100..=600000"),
                        },
                        "stall_timeout_ms" => match v.and_then(|v| v.as_integer()) {
                            Some(x) if (500..=3_600_000).contains(&x) => {
                                stall_timeout_ms = x as u64
                            }
                            _ => c.err(l, key, "expected an integer 500..=3600000"),
                        },
                        "spin_us" => match v.and_then(|v| v.as_integer()) {
                            Some(0) => spin_us = 0,
                            Some(x) if (10..=2000).contains(&x) => spin_us = x as u64,
                            _ => c.err(l, key, "expected 0 (off) or an integer 10..=2000"),
                        },
                        "spin_lead_us" => match v.and_then(|v| v.as_integer()) {
                            Some(x) if (0..=1000).contains(&x) => {
                                spin_lead_us = x as u64;
                                spin_lead_line = l;
                            }
                            _ => c.err(l, key, "expected an integer 0..=1000"),
                        },
                        _ => c.err(
                            l,
                            key,
                            "unknown key (expected name, description, transport, tick_ms, health_ms, max_restarts, restart_backoff_ms, ready_timeout_ms, stall_timeout_ms, spin_us, spin_lead_us)",
                        ),
                    }
                }
                if spin_us > 0 && spin_lead_us >= spin_us {
                    let l = if spin_lead_line > 0 {
                        spin_lead_line
                    } else {
                        key_line(&c, t, "spin_us")
                    };
                    c.err(
                        l,
                        "pipeline.spin_lead_us",
                        format!("expected less than spin_us ({spin_us}): the spin starts spin_lead_us before the predicted arrival and lasts at most spin_us"),
                    );
                }
                if name.is_empty() && t.get("name").is_none() {
                    let l = key_line(&c, root, "pipeline");
                    c.err(l, "pipeline.name", "missing (expected a name)");
                }
            }
        }

        // [channels.*]
        let mut raw_channels: BTreeMap<String, RawChannel> = BTreeMap::new();
        if let Some(item) = root.get("channels") {
            match table_like(item) {
                None => {
                    let l = key_line(&c, root, "channels");
                    c.err(l, "channels", "expected a table of channels")
                }
                Some(t) => {
                    for (cname, item) in t.iter() {
                        let cl = key_line(&c, t, cname);
                        let ckey = format!("channels.{cname}");
                        if !valid_name(cname) {
                            c.err(
                                cl,
                                &ckey,
                                "expected a name of letters, digits, `_`, `-`, `.`",
                            );
                        }
                        if cname == HEALTH_CHANNEL {
                            c.err(
                                cl,
                                &ckey,
                                "`health` is reserved for the runtime's Health messages",
                            );
                        }
                        let Some(ct) = table_like(item) else {
                            c.err(cl, &ckey, "expected a table");
                            continue;
                        };
                        let mut rc = RawChannel {
                            line: cl,
                            kind: None,
                            buffer: 1024,
                            history: 0,
                            overflow: Overflow::Block,
                            record: false,
                            tap: None,
                            block_timeout_ms: 5000,
                        };
                        for (k, item) in ct.iter() {
                            let l = key_line(&c, ct, k);
                            let key = format!("{ckey}.{k}");
                            let v = item.as_value();
                            match k {
                                "type" => match v.and_then(|v| v.as_str()).and_then(MsgKind::from_name) {
                                    Some(kind) => rc.kind = Some((kind, l)),
                                    None => c.err(l, key, format!(
                                        "expected a message type: {}",
                                        MsgKind::ALL.iter().map(|k| k.name()).collect::<Vec<_>>().join(", ")
                                    )),
                                },
                                "buffer" => match v.and_then(|v| v.as_integer()) {
                                    Some(x) if (1..=65536).contains(&x) => rc.buffer = x as usize,
                                    _ => c.err(l, key, "expected an integer 1..=65536"),
                                },
                                "history" => match v.and_then(|v| v.as_integer()) {
                                    Some(x) if (0..=65536).contains(&x) => rc.history = x as usize,
                                    _ => c.err(l, key, "expected an integer 0..=65536"),
                                },
                                "overflow" => match v.and_then(|v| v.as_str()) {
                                    Some("block") => rc.overflow = Overflow::Block,
                                    Some("drop_oldest") => rc.overflow = Overflow::DropOldest,
                                    Some("drop_newest") => rc.overflow = Overflow::DropNewest,
                                    _ => c.err(l, key, "expected \"block\", \"drop_oldest\" or \"drop_newest\""),
                                },
                                "record" => match v.and_then(|v| v.as_bool()) {
                                    Some(b) => rc.record = b,
                                    None => c.err(l, key, "expected true or false"),
                                },
                                "tap" => match v.and_then(|v| v.as_bool()) {
                                    Some(b) => rc.tap = Some(b),
                                    None => c.err(l, key, "expected true or false"),
                                },
                                "block_timeout_ms" => match v.and_then(|v| v.as_integer()) {
                                    Some(x) if (1..=3_600_000).contains(&x) => rc.block_timeout_ms = x as u64,
                                    _ => c.err(l, key, "expected an integer 1..=3600000"),
                                },
                                _ => c.err(l, key, "unknown key (expected type, buffer, history, overflow, record, tap, block_timeout_ms)"),
                            }
                        }
                        raw_channels.insert(cname.to_string(), rc);
                    }
                }
            }
        }

        // [stages.*]
        let mut stages: Vec<StageInst> = Vec::new();
        let mut lines: HashMap<String, usize> = HashMap::new();
        // channel -> (stage idx, port idx, line)
        let mut publishers: BTreeMap<String, (usize, usize, usize)> = BTreeMap::new();
        // (channel, stage idx, port idx, line)
        let mut consumers: Vec<(String, usize, usize, usize)> = Vec::new();
        match root.get("stages").and_then(table_like) {
            None => {
                let l = key_line(&c, root, "stages");
                c.err(l.max(1), "stages", "missing [stages.NAME] tables")
            }
            Some(t) => {
                for (sname, item) in t.iter() {
                    let sl = key_line(&c, t, sname);
                    let skey = format!("stages.{sname}");
                    if !valid_name(sname) {
                        c.err(
                            sl,
                            &skey,
                            "expected a name of letters, digits, `_`, `-`, `.`",
                        );
                    }
                    let Some(st) = table_like(item) else {
                        c.err(sl, &skey, "expected a table");
                        continue;
                    };
                    let kl = key_line(&c, st, "kind");
                    let kind = match st.get("kind").and_then(|i| i.as_str()) {
                        Some(k) => k.to_string(),
                        None => {
                            c.err(
                                sl,
                                format!("{skey}.kind"),
                                "missing (expected the stage kind as a string)",
                            );
                            continue;
                        }
                    };
                    let Some(spec) = crate::stages::spec(&kind) else {
                        c.err(
                            kl,
                            format!("{skey}.kind"),
                            format!(
                                "unknown stage kind `{kind}` (known: {})",
                                crate::stages::kinds().join(", ")
                            ),
                        );
                        continue;
                    };
                    let idx = stages.len();
                    let mut settings = values
                        .get("stages")
                        .and_then(|v| v.get(sname))
                        .and_then(|v| v.as_table())
                        .cloned()
                        .unwrap_or_default();
                    settings.remove("kind");
                    settings.remove("inputs");
                    settings.remove("outputs");
                    settings.remove("feedback");
                    let fault = match settings.remove(StartFault::KEY) {
                        None => StartFault::default(),
                        Some(v) => StartFault::from_toml(&v).unwrap_or_else(|m| {
                            let line = key_line(&c, st, StartFault::KEY);
                            c.err(line, format!("{skey}.{}", StartFault::KEY), m);
                            StartFault::default()
                        }),
                    };
                    for (k, _) in st.iter() {
                        lines.insert(format!("{skey}.{k}"), key_line(&c, st, k));
                    }
                    let ports = |dir: &str,
                                 specs: &'static [PortSpec],
                                 c: &mut Ctx|
                     -> Vec<(PortInfo, usize)> {
                        let dkey = format!("{skey}.{dir}");
                        let mut conn: Vec<(String, String, usize)> = Vec::new();
                        if let Some(item) = st.get(dir) {
                            match table_like(item) {
                                None => c.err(
                                    key_line(c, st, dir),
                                    &dkey,
                                    "expected a table { port = \"channel\" }",
                                ),
                                Some(pt) => {
                                    for (p, v) in pt.iter() {
                                        let l = key_line(c, pt, p);
                                        match v.as_str() {
                                            Some(ch) if valid_name(ch) => {
                                                conn.push((p.to_string(), ch.to_string(), l))
                                            }
                                            _ => c.err(
                                                l,
                                                format!("{dkey}.{p}"),
                                                "expected a channel name (string)",
                                            ),
                                        }
                                    }
                                }
                            }
                        }
                        let wildcard = specs.iter().any(|p| p.wildcard);
                        let mut out = Vec::new();
                        if wildcard {
                            for (p, ch, l) in conn {
                                out.push((
                                    PortInfo {
                                        name: p,
                                        channel: ch,
                                        kind: MsgKind::Health,
                                        feedback: false,
                                    },
                                    l,
                                ));
                            }
                            return out;
                        }
                        for (p, _ch, l) in &conn {
                            if !specs.iter().any(|s| s.name == p) {
                                c.err(
                                    *l,
                                    format!("{dkey}.{p}"),
                                    format!(
                                        "unknown {} port `{p}` of kind `{kind}` (expected: {})",
                                        &dir[..dir.len() - 1],
                                        specs.iter().map(|s| s.name).collect::<Vec<_>>().join(", ")
                                    ),
                                );
                            }
                        }
                        for s in specs {
                            match conn.iter().find(|(p, _, _)| p == s.name) {
                                Some((_, ch, l)) => out.push((
                                    PortInfo {
                                        name: s.name.into(),
                                        channel: ch.clone(),
                                        kind: s.kind,
                                        feedback: s.feedback,
                                    },
                                    *l,
                                )),
                                None => {
                                    if !s.optional {
                                        let l = if st.contains_key(dir) {
                                            key_line(c, st, dir)
                                        } else {
                                            sl
                                        };
                                        c.err(l, format!("{dkey}.{}", s.name), format!(
                                            "missing input: required {} port `{}` ({}) of kind `{kind}` is not connected",
                                            &dir[..dir.len() - 1], s.name, s.kind.name()
                                        ));
                                    }
                                    out.push((
                                        PortInfo {
                                            name: s.name.into(),
                                            channel: String::new(),
                                            kind: s.kind,
                                            feedback: s.feedback,
                                        },
                                        0,
                                    ));
                                }
                            }
                        }
                        out
                    };
                    let mut ins = ports("inputs", spec.inputs, &mut c);
                    // `feedback = ["port", ...]`: wildcard inputs that close a
                    // declared loop (fixed ports get this from their spec).
                    if let Some(item) = st.get("feedback") {
                        let fl = key_line(&c, st, "feedback");
                        let fkey = format!("{skey}.feedback");
                        let wildcard = spec.inputs.iter().any(|p| p.wildcard);
                        match item.as_array() {
                            _ if !wildcard => c.err(fl, &fkey, format!(
                                "only stages with wildcard inputs take `feedback`; kind `{kind}` declares its feedback ports itself"
                            )),
                            None => c.err(fl, &fkey, "expected an array of input port names"),
                            Some(a) => {
                                for v in a.iter() {
                                    match v.as_str().and_then(|n| ins.iter_mut().find(|(p, _)| p.name == n)) {
                                        Some((p, _)) => p.feedback = true,
                                        None => c.err(fl, &fkey, format!(
                                            "`{}` is not an input port of this stage",
                                            v.as_str().unwrap_or("?")
                                        )),
                                    }
                                }
                            }
                        }
                    }
                    let outs = ports("outputs", spec.outputs, &mut c);
                    for (pi, (p, l)) in ins.iter().enumerate() {
                        if p.connected() {
                            consumers.push((p.channel.clone(), idx, pi, *l));
                        }
                    }
                    for (po, (p, l)) in outs.iter().enumerate() {
                        if !p.connected() {
                            continue;
                        }
                        if p.channel == HEALTH_CHANNEL {
                            c.err(
                                *l,
                                format!("{skey}.outputs.{}", p.name),
                                "`health` is reserved for the runtime's Health messages",
                            );
                            continue;
                        }
                        if let Some((other, _, _)) = publishers.get(&p.channel) {
                            let on = stages
                                .get(*other)
                                .map(|s: &StageInst| s.name.clone())
                                .unwrap_or_else(|| sname.to_string());
                            c.err(*l, format!("{skey}.outputs.{}", p.name), format!(
                                "channel `{}` is already published by stage `{on}` (one publisher per channel)",
                                p.channel
                            ));
                            continue;
                        }
                        publishers.insert(p.channel.clone(), (idx, po, *l));
                    }
                    for (k, _) in st.iter() {
                        let _ = k;
                    }
                    let n_in = ins.len();
                    let n_out = outs.len();
                    if n_in > crate::msg::MAX_PORTS || n_out > crate::msg::MAX_PORTS {
                        c.err(
                            sl,
                            &skey,
                            format!("at most {} input and output ports", crate::msg::MAX_PORTS),
                        );
                    }
                    stages.push(StageInst {
                        name: sname.to_string(),
                        kind: kind.clone(),
                        spec,
                        role: spec.role,
                        settings,
                        fault,
                        inputs: ins.into_iter().map(|x| x.0).collect(),
                        outputs: outs.into_iter().map(|x| x.0).collect(),
                        line: sl,
                    });
                }
            }
        }

        // Resolve channel kinds: publisher's fixed port, else [channels] type,
        // else a fixed-kind consumer port.
        let mut kinds: BTreeMap<String, MsgKind> = BTreeMap::new();
        for (ch, (si, po, l)) in &publishers {
            let s = &stages[*si];
            let wildcard = s.spec.outputs.iter().any(|p| p.wildcard);
            let declared = raw_channels.get(ch).and_then(|r| r.kind);
            if !wildcard {
                let k = s.outputs[*po].kind;
                if let Some((dk, dl)) = declared {
                    if dk != k {
                        c.err(dl, format!("channels.{ch}.type"), format!(
                            "channel type mismatch: declared {} but stage `{}` publishes {} on port `{}`",
                            dk.name(), s.name, k.name(), s.outputs[*po].name
                        ));
                    }
                }
                kinds.insert(ch.clone(), k);
            } else if let Some((dk, _)) = declared {
                kinds.insert(ch.clone(), dk);
            } else {
                let from_consumer = consumers.iter().find_map(|(cc, ci, cp, _)| {
                    let cs = &stages[*ci];
                    (cc == ch && !cs.spec.inputs.iter().any(|p| p.wildcard))
                        .then(|| cs.inputs[*cp].kind)
                });
                match from_consumer {
                    Some(k) => {
                        kinds.insert(ch.clone(), k);
                    }
                    None => c.err(*l, format!("stages.{}.outputs.{}", s.name, s.outputs[*po].name), format!(
                        "cannot infer the type of channel `{ch}`: add [channels.\"{ch}\"] type = \"...\""
                    )),
                }
            }
        }
        for (ch, rc) in &raw_channels {
            if !publishers.contains_key(ch) {
                c.err(
                    rc.line,
                    format!("channels.{ch}"),
                    format!("channel `{ch}` is declared but no stage publishes it"),
                );
            }
        }
        for (ch, si, pi, l) in &consumers {
            let s = &stages[*si];
            let pkey = format!("stages.{}.inputs.{}", s.name, s.inputs[*pi].name);
            if ch == HEALTH_CHANNEL {
                c.err(*l, pkey, "`health` is reserved for the runtime's Health messages (consumers subscribe to it directly)");
                continue;
            }
            let Some(&(pub_s, pub_p, _)) = publishers.get(ch) else {
                c.err(
                    *l,
                    pkey,
                    format!("missing input: channel `{ch}` is not published by any stage"),
                );
                continue;
            };
            let Some(&k) = kinds.get(ch) else { continue };
            let wildcard = s.spec.inputs.iter().any(|p| p.wildcard);
            if !wildcard && s.inputs[*pi].kind != k {
                c.err(*l, pkey, format!(
                    "channel type mismatch: `{ch}` carries {} (from stage `{}` port `{}`) but this port expects {}",
                    k.name(), stages[pub_s].name, stages[pub_s].outputs[pub_p].name, s.inputs[*pi].kind.name()
                ));
            }
        }
        // Fill in the resolved kinds of wildcard ports.
        for s in stages.iter_mut() {
            for p in s.inputs.iter_mut().chain(s.outputs.iter_mut()) {
                if p.connected() {
                    if let Some(&k) = kinds.get(&p.channel) {
                        p.kind = k;
                    }
                }
            }
        }

        // Cycles (only through `feedback` inputs).
        if c.problems.is_empty() {
            let n = stages.len();
            let mut adj: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n]; // (to, consumer line)
            for (ch, si, pi, l) in &consumers {
                if stages[*si].inputs[*pi].feedback {
                    continue;
                }
                if let Some(&(ps, _, _)) = publishers.get(ch) {
                    adj[ps].push((*si, *l));
                }
            }
            // iterative DFS with colours
            let mut colour = vec![0u8; n];
            let mut parent: Vec<Option<(usize, usize)>> = vec![None; n];
            'outer: for start in 0..n {
                if colour[start] != 0 {
                    continue;
                }
                let mut stack = vec![(start, 0usize)];
                colour[start] = 1;
                while let Some(&mut (u, ref mut next)) = stack.last_mut() {
                    if *next < adj[u].len() {
                        let (v, l) = adj[u][*next];
                        *next += 1;
                        if colour[v] == 1 {
                            // cycle v -> ... -> u -> v
                            let mut path = vec![stages[v].name.clone()];
                            let mut chain = Vec::new();
                            let mut w = u;
                            while w != v {
                                chain.push(stages[w].name.clone());
                                w = parent[w].map(|p| p.0).unwrap_or(v);
                            }
                            chain.reverse();
                            path.extend(chain);
                            path.push(stages[v].name.clone());
                            let key = consumers
                                .iter()
                                .find(|(_, si, _, cl)| *si == v && *cl == l)
                                .map(|(_, si, pi, _)| {
                                    format!(
                                        "stages.{}.inputs.{}",
                                        stages[*si].name, stages[*si].inputs[*pi].name
                                    )
                                })
                                .unwrap_or_default();
                            c.err(l, key, format!(
                                "cycle {} (only an input port declared `feedback`, the mech<->filter correction, may close a loop)",
                                path.join(" -> ")
                            ));
                            break 'outer;
                        }
                        if colour[v] == 0 {
                            colour[v] = 1;
                            parent[v] = Some((u, l));
                            stack.push((v, 0));
                        }
                    } else {
                        colour[u] = 2;
                        stack.pop();
                    }
                }
            }
        }

        let base_dir = path
            .parent()
            .map(|p| {
                if p.as_os_str().is_empty() {
                    Path::new(".")
                } else {
                    p
                }
            })
            .unwrap_or(Path::new("."))
            .to_path_buf();
        let mut channels = BTreeMap::new();
        for (ch, &(si, po, _)) in &publishers {
            let Some(&kind) = kinds.get(ch) else { continue };
            let rc = raw_channels.get(ch);
            let overflow = rc.map(|r| r.overflow).unwrap_or(Overflow::Block);
            channels.insert(
                ch.clone(),
                Channel {
                    name: ch.clone(),
                    kind,
                    buffer: rc.map(|r| r.buffer).unwrap_or(1024),
                    history: rc.map(|r| r.history).unwrap_or(0),
                    overflow,
                    record: rc.map(|r| r.record).unwrap_or(false),
                    tap: rc
                        .and_then(|r| r.tap)
                        .unwrap_or(overflow != Overflow::DropOldest),
                    block_timeout_ms: rc.map(|r| r.block_timeout_ms).unwrap_or(5000),
                    publisher: (si, po),
                    consumers: consumers
                        .iter()
                        .filter(|(cc, _, _, _)| cc == ch)
                        .map(|(_, si, pi, _)| (*si, *pi))
                        .collect(),
                },
            );
        }
        let mut p = Pipeline {
            path: path.to_path_buf(),
            base_dir,
            name,
            transport,
            tick_ms,
            health_ms,
            max_restarts,
            restart_backoff_ms,
            ready_timeout_ms,
            stall_timeout_ms,
            spin_us,
            spin_lead_us,
            channels,
            stages,
            lines,
        };
        if c.problems.is_empty() && check_settings {
            let tmp;
            let out = match out_dir {
                Some(o) => o.to_path_buf(),
                None => {
                    tmp =
                        std::env::temp_dir().join(format!("railnav-check-{}", std::process::id()));
                    tmp.clone()
                }
            };
            for i in 0..p.stages.len() {
                let ctx = p.context(i, &out, 0);
                if let Err(e) = crate::stages::build(&p.stages[i].kind, &p.stages[i].settings, &ctx)
                {
                    let (line, key, msg) = p.describe_build_error(i, &e);
                    c.err(line, key, msg);
                }
            }
        }
        if !c.problems.is_empty() {
            c.problems.sort_by_key(|p| p.line);
            return Err(fail(c.problems));
        }
        p.lines.shrink_to_fit();
        Ok(p)
    }

    /// File line and key of a stage builder error (a [`SettingError`] names its key).
    pub fn describe_build_error(&self, stage: usize, e: &anyhow::Error) -> (usize, String, String) {
        let s = &self.stages[stage];
        if let Some(se) = e.downcast_ref::<SettingError>() {
            let key = format!("stages.{}.{}", s.name, se.key);
            let line = self.lines.get(&key).copied().unwrap_or(s.line);
            return (line, key, se.message.clone());
        }
        (s.line, format!("stages.{}", s.name), format!("{e:#}"))
    }

    pub fn stage_index(&self, name: &str) -> Option<usize> {
        self.stages.iter().position(|s| s.name == name)
    }

    /// The construction context of stage `i`.
    pub fn context(&self, i: usize, out_dir: &Path, restarts: u32) -> StageContext {
        let s = &self.stages[i];
        StageContext {
            name: s.name.clone(),
            base_dir: self.base_dir.clone(),
            out_dir: out_dir.to_path_buf(),
            inputs_connected: s.inputs.iter().map(|p| p.connected()).collect(),
            outputs_connected: s.outputs.iter().map(|p| p.connected()).collect(),
            live: false,
            inputs: s.inputs.clone(),
            outputs: s.outputs.clone(),
            restarts,
        }
    }

    /// Stage indices in start order: sinks first, sources last (reverse
    /// topological order of the graph without feedback edges).
    pub fn start_order(&self) -> Vec<usize> {
        let n = self.stages.len();
        // depth = longest path from any source
        let mut depth = vec![0usize; n];
        for _ in 0..n {
            for ch in self.channels.values() {
                for &(ci, cp) in &ch.consumers {
                    if self.stages[ci].inputs[cp].feedback {
                        continue;
                    }
                    let d = depth[ch.publisher.0] + 1;
                    if d > depth[ci] {
                        depth[ci] = d;
                    }
                }
            }
        }
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by_key(|&i| (std::cmp::Reverse(depth[i]), i));
        order
    }

    /// Number of pipeline stages consuming `channel`.
    pub fn consumers_of(&self, channel: &str) -> usize {
        self.channels
            .get(channel)
            .map(|c| c.consumers.len())
            .unwrap_or(0)
    }
}

/// The pipeline text with `recorder` stages appended for the channels marked
/// `record = true`, or None when no channel is (or the text does not parse:
/// the validator then reports that).
fn with_recorders(text: &str) -> Option<String> {
    let v: toml::Table = toml::from_str(text).ok()?;
    let chans: Vec<&String> = v
        .get("channels")?
        .as_table()?
        .iter()
        .filter(|(_, c)| c.get("record").and_then(|r| r.as_bool()) == Some(true))
        .map(|(n, _)| n)
        .collect();
    if chans.is_empty() {
        return None;
    }
    let taken = |n: &str| {
        v.get("stages")
            .and_then(|s| s.as_table())
            .is_some_and(|s| s.contains_key(n))
    };
    let mut out = text.to_string();
    if !out.ends_with('\n') {
        out.push('\n');
    }
    out.push_str("\n# --- synthesized by railnav for `record = true` channels ---\n");
    for (i, group) in chans.chunks(crate::msg::MAX_PORTS).enumerate() {
        let mut name = if i == 0 {
            "record".to_string()
        } else {
            format!("record_{}", i + 1)
        };
        while taken(&name) {
            name.push('_');
        }
        out.push_str(&format!(
            "[stages.\"{name}\"]\nkind = \"recorder\"\ninputs = {{ "
        ));
        let ports: Vec<String> = group
            .iter()
            .enumerate()
            .map(|(k, c)| {
                format!(
                    "c{k} = \"{}\"",
                    c.replace('\\', "\\\\").replace('"', "\\\"")
                )
            })
            .collect();
        out.push_str(&ports.join(", "));
        out.push_str(" }\n");
    }
    Some(out)
}

#[cfg(test)]
mod record_tests {
    use super::*;

    #[test]
    fn record_true_synthesizes_a_recorder_of_those_channels() {
        let text = r#"
[pipeline]
name = "rec-synth"
[channels.a]
type = "imu"
record = true
[stages.src]
kind = "pattern_source"
outputs = { imu = "a" }
[stages.sink]
kind = "stats_sink"
inputs = { a = "a" }
"#;
        let t = with_recorders(text).unwrap();
        assert!(t.starts_with(text));
        assert!(
            t.contains("[stages.\"record\"]\nkind = \"recorder\"\ninputs = { c0 = \"a\" }"),
            "{t}"
        );
        let p = Pipeline::parse(Path::new("x.toml"), text, false, None).unwrap();
        let rec = p
            .stages
            .iter()
            .find(|s| s.name == "record")
            .expect("recorder stage");
        assert_eq!(rec.kind, "recorder");
        assert!(with_recorders(&text.replace("record = true", "record = false")).is_none());
    }
}
