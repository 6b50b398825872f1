//! The header every message starts with, and its flag bits.

use iceoryx2::prelude::ZeroCopySend;

use super::fields::msg_fields;

/// Header flag bits.
pub mod flags {
    /// Last message on this channel from this publisher: downstream drains and ends.
    pub const END_OF_STREAM: u32 = 1 << 0;
    /// The sample follows a detected gap (sequence numbers or time).
    pub const AFTER_GAP: u32 = 1 << 1;
    /// The value is invalid / not initialised (e.g. before alignment).
    pub const INVALID: u32 = 1 << 2;
    /// This message was produced by a restarted stage (first after restart).
    pub const RESTARTED: u32 = 1 << 3;
}

/// Common header of every message.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Header {
    /// Per-publisher sequence number, starting at 0, +1 per message.
    pub seq: u64,
    /// Epoch the data belongs to (GNSS seconds after timesync), s.
    pub t_s: f64,
    /// [`flags`] bits.
    pub flags: u32,
    /// [`LAYOUT_VERSION`] of the sender.
    pub layout: u16,
    /// [`MsgKind`] discriminant, for consumers reading raw bytes / MCAP.
    pub kind: u16,
    /// Causal counters set by timesync: number of messages it had emitted on
    /// its `gnss` output (`sync[0]`) and its `odo` output (`sync[1]`) before
    /// this message. A consumer that merges channels can wait deterministically
    /// until it has seen that many aux messages before processing this one.
    /// Propagated unchanged by mech into `nav.ins`.
    pub sync: [u32; 2],
}

msg_fields!(Header {
    seq,
    t_s,
    flags,
    layout,
    kind,
    sync
});
