//! NovAtel OEM7 logs, binary and ASCII, long and short headers, mixed in one
//! stream: BESTPOS, BESTGNSSPOS, BESTVEL, BESTGNSSVEL, RAWIMUSX, RAWIMUX,
//! RAWIMUS, RAWIMU, INSPVAX.
//!
//! No maintained Rust crate decodes OEM7 logs, so this module is written from
//! the OEM7 Commands and Logs Reference: binary long header `AA 44 12`
//! (28 bytes: header length, message id, type, port, message length,
//! sequence, idle time, time status, week, ms of week, receiver status,
//! reserved, software version), short header `AA 44 13` (12 bytes: message
//! length, id, week, ms), each frame followed by the CRC-32 of [`crc`]; ASCII
//! logs in [`ascii`]. The manual's example logs are the known-answer tests.
//!
//! Times: the header's week and ms for BESTPOS/INSPVAX (1 ms resolution);
//! BESTVEL's time is the header time minus its latency field; RAWIMU*'s is
//! the body's week and seconds (f64).
//!
//! RAWIMU* counts are increments per sample: ×[`logs::ImuScale`] of the IMU
//! type (RAWIMUSX/RAWIMUX carry it; RAWIMU/RAWIMUS need
//! [`NovatelOptions::imu_type`]). The −Y fields are negated back to +Y.

pub mod ascii;
pub mod crc;
pub mod encode;
pub mod logs;

pub use encode::NovatelEncoder;

use super::{Counts, Decoder, Format, GpsTime, MsgKey, Sink};
use logs::NoRecord;

pub const SYNC: [u8; 2] = [0xAA, 0x44];
pub const LONG: u8 = 0x12;
pub const SHORT: u8 = 0x13;
pub const LONG_HEADER_LEN: usize = 28;
pub const SHORT_HEADER_LEN: usize = 12;
/// Longest binary body accepted; a longer length is a false sync.
pub const MAX_BODY: usize = 8192;
/// Longest ASCII log accepted, bytes.
pub const MAX_ASCII: usize = 1024;

/// Decoder options.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct NovatelOptions {
    /// IMU type code for RAWIMU/RAWIMUS, which do not carry it (the
    /// receiver's INSCONFIG/SETIMUTYPE setting).
    pub imu_type: Option<u8>,
}

/// NovAtel byte-stream decoder.
pub struct NovatelDecoder {
    opts: NovatelOptions,
    buf: Vec<u8>,
    counts: Counts,
    in_garbage: bool,
    /// Stream offset of the frame being decoded.
    frame_at: u64,
}

/// What the bytes at the start of the buffer are.
enum Frame {
    /// A complete candidate of `len` bytes.
    Binary {
        len: usize,
        short: bool,
    },
    Ascii {
        len: usize,
    },
    /// Need more bytes.
    Incomplete,
    /// Not a frame start: skip one byte.
    Reject,
}

impl NovatelDecoder {
    pub fn new(opts: NovatelOptions) -> Self {
        NovatelDecoder {
            opts,
            buf: Vec::with_capacity(2 * (MAX_BODY + LONG_HEADER_LEN + 4)),
            counts: Counts::default(),
            in_garbage: false,
            frame_at: 0,
        }
    }

    fn skip(&mut self, n: usize) {
        self.counts.skipped_bytes += n as u64;
        if !self.in_garbage {
            self.in_garbage = true;
            self.counts.resyncs += 1;
        }
    }

    fn candidate(rest: &[u8]) -> Frame {
        match rest[0] {
            0xAA => {
                if rest.len() < 3 {
                    return Frame::Incomplete;
                }
                if rest[1] != 0x44 || (rest[2] != LONG && rest[2] != SHORT) {
                    return Frame::Reject;
                }
                if rest[2] == SHORT {
                    if rest.len() < 4 {
                        return Frame::Incomplete;
                    }
                    let len = SHORT_HEADER_LEN + rest[3] as usize + 4;
                    return if rest.len() < len {
                        Frame::Incomplete
                    } else {
                        Frame::Binary { len, short: true }
                    };
                }
                if rest.len() < 10 {
                    return Frame::Incomplete;
                }
                let hlen = rest[3] as usize;
                let blen = u16::from_le_bytes([rest[8], rest[9]]) as usize;
                if hlen < LONG_HEADER_LEN || blen > MAX_BODY {
                    return Frame::Reject;
                }
                let len = hlen + blen + 4;
                if rest.len() < len {
                    Frame::Incomplete
                } else {
                    Frame::Binary { len, short: false }
                }
            }
            b'#' | b'%' => {
                let window = &rest[..rest.len().min(MAX_ASCII)];
                match window.iter().position(|&b| b == b'\n') {
                    Some(end) => Frame::Ascii { len: end + 1 },
                    None if rest.len() >= MAX_ASCII => Frame::Reject,
                    None => Frame::Incomplete,
                }
            }
            _ => Frame::Reject,
        }
    }

    fn run(&mut self, sink: &mut Sink<'_>) -> usize {
        let buf = std::mem::take(&mut self.buf);
        // Every byte pushed is counted, and the buffer holds the last ones.
        let base = self.counts.bytes - buf.len() as u64;
        let mut pos = 0;
        while pos < buf.len() {
            let rest = &buf[pos..];
            if !matches!(rest[0], 0xAA | b'#' | b'%') {
                let n = rest
                    .iter()
                    .position(|&b| matches!(b, 0xAA | b'#' | b'%'))
                    .unwrap_or(rest.len());
                let junk = rest[..n]
                    .iter()
                    .filter(|&&b| b != b'\r' && b != b'\n')
                    .count();
                if junk > 0 {
                    self.skip(junk);
                }
                // Line ends between frames belong to the framing.
                self.counts.frame_bytes += (n - junk) as u64;
                pos += n;
                continue;
            }
            match Self::candidate(rest) {
                Frame::Incomplete => break,
                Frame::Reject => {
                    self.skip(1);
                    pos += 1;
                }
                Frame::Binary { len, short } => {
                    let frame = &rest[..len];
                    let want = u32::from_le_bytes([
                        frame[len - 4],
                        frame[len - 3],
                        frame[len - 2],
                        frame[len - 1],
                    ]);
                    if crc::crc32(&frame[..len - 4]) != want {
                        self.counts.bad_checksum += 1;
                        self.skip(1);
                        pos += 1;
                        continue;
                    }
                    self.good_frame(len);
                    self.frame_at = base + pos as u64;
                    self.binary(frame, short, sink);
                    pos += len;
                }
                Frame::Ascii { len } => {
                    let mut line = &rest[..len - 1];
                    if line.last() == Some(&b'\r') {
                        line = &line[..line.len() - 1];
                    }
                    // A sync inside the line means this log was cut.
                    if let Some(d) = line[1..]
                        .iter()
                        .position(|&b| matches!(b, 0xAA | b'#' | b'%'))
                    {
                        // ASCII fields never contain these bytes.
                        self.skip(d + 1);
                        pos += d + 1;
                        continue;
                    }
                    self.frame_at = base + pos as u64;
                    self.ascii(line, len, sink);
                    pos += len;
                }
            }
        }
        self.buf = buf;
        pos
    }

    fn good_frame(&mut self, len: usize) {
        self.in_garbage = false;
        self.counts.frames += 1;
        self.counts.frame_bytes += len as u64;
    }

    fn binary(&mut self, frame: &[u8], short: bool, sink: &mut Sink<'_>) {
        let id = u16::from_le_bytes([frame[4], frame[5]]);
        let (week, ms, hlen) = if short {
            (
                u16::from_le_bytes([frame[6], frame[7]]),
                u32::from_le_bytes([frame[8], frame[9], frame[10], frame[11]]),
                SHORT_HEADER_LEN,
            )
        } else {
            (
                u16::from_le_bytes([frame[14], frame[15]]),
                u32::from_le_bytes([frame[16], frame[17], frame[18], frame[19]]),
                frame[3] as usize,
            )
        };
        let Some(name) = logs::log_name(id) else {
            self.counts.unknown.add(MsgKey::novatel_id(id));
            return;
        };
        let body = &frame[hlen..frame.len() - 4];
        let Some(b) = logs::parse_binary(id, body) else {
            self.counts.malformed += 1;
            return;
        };
        let time = GpsTime {
            week,
            tow_s: ms as f64 * 1e-3,
        };
        self.body(name, &b, time, sink);
    }

    fn ascii(&mut self, line: &[u8], len: usize, sink: &mut Sink<'_>) {
        match ascii::parse(line) {
            Ok((id, time, b)) => {
                self.good_frame(len);
                let name = logs::log_name(id).unwrap_or("?");
                self.body(name, &b, time, sink);
            }
            Err(ascii::AsciiError::BadCrc) => {
                self.counts.bad_checksum += 1;
                self.skip(len);
            }
            Err(ascii::AsciiError::NotALog) => self.skip(len),
            Err(ascii::AsciiError::Unknown) => {
                self.good_frame(len);
                self.counts.unknown.add(MsgKey::new(ascii::name_of(line)));
            }
            Err(ascii::AsciiError::Malformed) => {
                self.good_frame(len);
                self.counts.malformed += 1;
            }
        }
    }

    fn body(&mut self, name: &str, b: &logs::Body, time: GpsTime, sink: &mut Sink<'_>) {
        if time.tow_s >= super::time::WEEK_S {
            self.counts.malformed += 1;
            return;
        }
        match logs::to_record(b, time, self.opts.imu_type) {
            Ok(r) if super::plausible(&r) => {
                self.counts.decoded.add(MsgKey::new(name.as_bytes()));
                self.counts.records += 1;
                sink(&r, self.frame_at);
            }
            Ok(_) => self.counts.malformed += 1,
            Err(NoRecord::NoSolution | NoRecord::UnknownImu) => {
                self.counts.decoded.add(MsgKey::new(name.as_bytes()));
                self.counts.no_record += 1;
            }
        }
    }
}

impl Decoder for NovatelDecoder {
    fn push(&mut self, bytes: &[u8], sink: &mut Sink<'_>) {
        self.counts.bytes += bytes.len() as u64;
        self.buf.extend_from_slice(bytes);
        let used = self.run(sink);
        self.buf.drain(..used);
    }

    fn finish(&mut self, sink: &mut Sink<'_>) {
        if self.buf.is_empty() {
            return;
        }
        // An ASCII log without its line end is complete if its CRC holds.
        self.frame_at = self.counts.bytes - self.buf.len() as u64;
        let line = std::mem::take(&mut self.buf);
        let trimmed: &[u8] = if line.last() == Some(&b'\r') {
            &line[..line.len() - 1]
        } else {
            &line
        };
        if matches!(trimmed.first(), Some(b'#' | b'%')) && ascii::parse(trimmed).is_ok() {
            self.ascii(trimmed, line.len(), sink);
            return;
        }
        // An incomplete frame candidate (perhaps a false sync with a long
        // length): drop its first byte and rescan, so frames behind it are
        // still decoded.
        self.counts.truncated += 1;
        self.buf = line;
        while !self.buf.is_empty() {
            self.skip(1);
            self.buf.drain(..1);
            let used = self.run(sink);
            self.buf.drain(..used);
        }
    }

    fn counts(&self) -> &Counts {
        &self.counts
    }

    fn format(&self) -> Format {
        Format::Novatel
    }
}
