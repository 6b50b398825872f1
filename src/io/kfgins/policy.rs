//! The bad-input policy of the text readers: strict (the first bad record
//! stops the file with its message) or lenient (bad records are skipped,
//! counted by [`Reason`], and the first few of each reason are logged).

use std::fmt;

/// What a reader does with a record it cannot use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BadInput {
    /// Stop with the file, line (or byte offset), column and what was expected.
    #[default]
    Strict,
    /// Skip the record, count it by reason, log the first few of each reason.
    Lenient,
}

impl BadInput {
    pub fn name(self) -> &'static str {
        match self {
            BadInput::Strict => "strict",
            BadInput::Lenient => "lenient",
        }
    }

    /// `strict` or `lenient`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "strict" => Some(BadInput::Strict),
            "lenient" => Some(BadInput::Lenient),
            _ => None,
        }
    }
}

macro_rules! reasons {
    ($( $(#[doc = $doc:literal])* $v:ident => $name:literal, )*) => {
        /// Why a record (or a file) was refused.
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        pub enum Reason { $( $(#[doc = $doc])* $v, )* }

        impl Reason {
            pub const ALL: &'static [Reason] = &[$(Reason::$v),*];
            /// The name used in counts and summaries.
            pub fn name(self) -> &'static str {
                match self { $(Reason::$v => $name,)* }
            }
        }
    };
}

reasons! {
    /// A column is not a number.
    Number => "not a number",
    /// A number is NaN or infinite.
    NonFinite => "not finite",
    /// Too few or too many columns.
    Columns => "column count",
    /// A value outside its range (latitude, longitude, std <= 0, GPS week).
    Range => "out of range",
    /// Time not after the previous record's.
    Time => "time not increasing",
    /// Bytes that are not UTF-8 text.
    Encoding => "not text",
    /// A line longer than [`MAX_LINE_BYTES`].
    TooLong => "line too long",
    /// The last line has no line end (a truncated file).
    NoLineEnd => "no final line end",
    /// A file without a single data line.
    Empty => "empty file",
    /// A GNSS or odometer record before the first or after the last IMU record.
    OutsideImuSpan => "outside the IMU span",
    /// Fewer than two GNSS fixes where the mode needs GNSS.
    TooFewGnss => "too few GNSS fixes",
    /// A setting of the reader itself (e.g. `imudatalen`).
    Setting => "setting",
}

/// Longest line a reader accepts, bytes (a KF-GINS line is ~150).
pub const MAX_LINE_BYTES: usize = 4096;

/// Longest piece of input echoed in a message, bytes.
pub const MAX_ECHO_BYTES: usize = 80;

/// How many records of each reason the lenient policy logs.
pub const LOG_FIRST: u64 = 3;

/// At most [`MAX_ECHO_BYTES`] of `s` (cut at a character boundary, with
/// the full length noted), for messages.
pub fn echo(s: &str) -> String {
    if s.len() <= MAX_ECHO_BYTES {
        return s.to_string();
    }
    let mut cut = MAX_ECHO_BYTES - 3;
    while !s.is_char_boundary(cut) {
        cut -= 1;
    }
    format!("{}... ({} bytes)", &s[..cut], s.len())
}

/// Records skipped by the lenient policy, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Rejects {
    counts: [u64; Reason::ALL.len()],
}

impl Rejects {
    /// Counts one; returns the count of its reason so far.
    pub fn add(&mut self, r: Reason) -> u64 {
        let c = &mut self.counts[r as usize];
        *c += 1;
        *c
    }
    pub fn get(&self, r: Reason) -> u64 {
        self.counts[r as usize]
    }
    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }
    /// Adds every count of `o`.
    pub fn merge(&mut self, o: &Rejects) {
        for (a, b) in self.counts.iter_mut().zip(o.counts) {
            *a += b;
        }
    }
    /// (reason name, count) of every non-zero count.
    pub fn entries(&self) -> Vec<(&'static str, u64)> {
        Reason::ALL
            .iter()
            .filter(|r| self.get(**r) > 0)
            .map(|r| (r.name(), self.get(*r)))
            .collect()
    }
}

impl fmt::Display for Rejects {
    /// `none` or `not a number 2, column count 1`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let e = self.entries();
        if e.is_empty() {
            return f.write_str("none");
        }
        for (i, (n, c)) in e.iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            write!(f, "{n} {c}")?;
        }
        Ok(())
    }
}
