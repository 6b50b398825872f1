//! An aiding file (GNSS, odometer) read alongside the IMU file: its records
//! up to each IMU time, with the records entirely outside the IMU span
//! refused (strict) or skipped and counted (lenient).

use super::{BadInput, GnssRecord, KfginsError, Layout, OdoRecord, Reason, TextReader, LOG_FIRST};

/// A record with a time stamp.
pub trait Timed {
    fn t_s(&self) -> f64;
}

impl Timed for GnssRecord {
    fn t_s(&self) -> f64 {
        self.t_s
    }
}

impl Timed for OdoRecord {
    fn t_s(&self) -> f64 {
        self.t_s
    }
}

/// The IMU file's first or last record, for the span check.
#[derive(Debug, Clone, Copy)]
pub struct ImuEnd {
    pub t_s: f64,
    pub line: u64,
}

/// An aiding file read in step with the IMU records.
#[derive(Debug)]
pub struct Aiding<L: Layout> {
    reader: TextReader<L>,
    /// The record read ahead, and its line.
    ahead: Option<(L::Record, u64)>,
    policy: BadInput,
    what: &'static str,
    /// Records before the first or after the last IMU record (lenient).
    pub outside_span: u64,
    /// Records inside the IMU file's span after the last IMU record used
    /// (after `endtime`): read, not used.
    pub after_end: u64,
}

impl<L: Layout> Aiding<L>
where
    L::Record: Timed + Copy,
{
    /// `what` names the records in messages (`GNSS`, `odometer`).
    pub fn new(reader: TextReader<L>, policy: BadInput, what: &'static str) -> Self {
        Self {
            reader: reader.with_policy(policy),
            ahead: None,
            policy,
            what,
            outside_span: 0,
            after_end: 0,
        }
    }

    /// The reader (its rejects).
    pub fn reader(&self) -> &TextReader<L> {
        &self.reader
    }

    fn fill(&mut self) -> Result<(), KfginsError> {
        if self.ahead.is_none() {
            if let Some(r) = self.reader.next() {
                self.ahead = Some((r?, self.reader.line_no()));
            }
        }
        Ok(())
    }

    /// The record at `line` outside the IMU span: the strict error, or
    /// counted (lenient).
    fn outside(&mut self, t_s: f64, line: u64, side: &str, imu: ImuEnd) -> Result<(), KfginsError> {
        let e = KfginsError::Line {
            path: self.reader.path().to_path_buf(),
            line,
            reason: Reason::OutsideImuSpan,
            msg: format!(
                "column 1 (t s): {} record at {t_s} s is {side} the IMU record at {} s (IMU line {}) \
                 (expected {} times inside the IMU span)",
                self.what, imu.t_s, imu.line, self.what
            ),
        };
        if self.policy == BadInput::Strict {
            return Err(e);
        }
        self.outside_span += 1;
        if self.outside_span <= LOG_FIRST {
            tracing::warn!("skipped (badinput: lenient): {e}");
        }
        Ok(())
    }

    /// The next record with t ≤ `t_imu` (None: none is due). Records
    /// before `first` (the IMU file's first record) are outside the span.
    pub fn next_until(
        &mut self,
        t_imu: f64,
        first: ImuEnd,
    ) -> Option<Result<L::Record, KfginsError>> {
        loop {
            if let Err(e) = self.fill() {
                return Some(Err(e));
            }
            let (r, line) = self.ahead?;
            if r.t_s() > t_imu {
                return None;
            }
            self.ahead = None;
            if r.t_s() < first.t_s {
                if let Err(e) = self.outside(r.t_s(), line, "before", first) {
                    return Some(Err(e));
                }
                continue;
            }
            return Some(Ok(r));
        }
    }

    /// After the last IMU record (`last`): the rest of the file, counted as
    /// read after `endtime` (inside the IMU span) or outside the span.
    pub fn finish(&mut self, last: Option<ImuEnd>) -> Result<(), KfginsError> {
        loop {
            self.fill()?;
            let Some((r, line)) = self.ahead.take() else {
                return Ok(());
            };
            match last {
                Some(l) if r.t_s() <= l.t_s => self.after_end += 1,
                Some(l) => self.outside(r.t_s(), line, "after", l)?,
                None => self.outside_span += 1,
            }
        }
    }
}
