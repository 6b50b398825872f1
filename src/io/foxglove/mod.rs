//! railnav messages in standard encodings that Foxglove and the Python
//! `mcap` decoders read with no railnav code: the one place where msg types
//! become Foxglove types (used by the MCAP recorder and the `foxglove_server`
//! stage).
//!
//! Every railnav channel `C` has these **twins**:
//! - `/C`: the whole message as protobuf, schema `railnav.<Type>` generated
//!   from the message's field list ([`proto`]);
//! - `/C/fix` (`nav.*` and GNSS channels): `foxglove.LocationFix` ([`wkt`]);
//! - `/C/pose` (`nav.*` channels): `foxglove.PoseInFrame` ([`wkt`]).
//!
//! The raw bit-exact form (`railnav-raw-v1`) stays on topic `C`, which
//! `mcap_replay`, `railnav mcap` and the C reader use.

pub mod proto;
pub mod server;
pub mod wkt;

use crate::msg::{MsgKind, MsgRef};
pub use proto::ProtoSchema;
pub use wkt::{FoxgloveSchema, WktEncoder};

/// Which standard form a twin channel carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TwinKind {
    /// The whole message as protobuf (`railnav.<Type>`).
    Proto,
    /// `foxglove.LocationFix`.
    LocationFix,
    /// `foxglove.PoseInFrame`.
    Pose,
}

/// One twin channel of a railnav channel.
#[derive(Debug, Clone)]
pub struct Twin {
    pub which: TwinKind,
    /// Topic, e.g. `/nav.filter/fix`.
    pub topic: String,
    /// (schema name, schema encoding, schema data).
    pub schema: FoxgloveSchema,
    /// Message encoding (`protobuf`).
    pub message_encoding: &'static str,
}

/// The topic of the protobuf twin of railnav channel `channel`.
pub fn proto_topic(channel: &str) -> String {
    format!("/{channel}")
}

/// The twins of railnav channel `channel` of `kind`, in a fixed order.
pub fn twins(channel: &str, kind: MsgKind) -> Vec<Twin> {
    let p = ProtoSchema::new(kind);
    let mut out = vec![Twin {
        which: TwinKind::Proto,
        topic: proto_topic(channel),
        schema: (
            p.name.clone(),
            proto::ENCODING.to_string(),
            p.descriptor_set,
        ),
        message_encoding: proto::ENCODING,
    }];
    if wkt::has_location_fix(kind) {
        out.push(Twin {
            which: TwinKind::LocationFix,
            topic: format!("/{channel}/fix"),
            schema: wkt::location_fix_schema(),
            message_encoding: proto::ENCODING,
        });
    }
    if wkt::has_pose(kind) {
        out.push(Twin {
            which: TwinKind::Pose,
            topic: format!("/{channel}/pose"),
            schema: wkt::pose_schema(),
            message_encoding: proto::ENCODING,
        });
    }
    out
}

/// Encodes the messages of one railnav channel into its twins.
pub struct TwinEncoder {
    proto: ProtoSchema,
    wkt: WktEncoder,
}

impl TwinEncoder {
    pub fn new(kind: MsgKind) -> Self {
        Self {
            proto: ProtoSchema::new(kind),
            wkt: WktEncoder::new(),
        }
    }

    /// Encodes `msg` (of this encoder's kind) as twin `which` into `out`
    /// (cleared); false if this kind has no such twin. `log_time_ns` is the
    /// message's time as Unix ns (the Foxglove `timestamp`).
    pub fn encode(
        &mut self,
        which: TwinKind,
        msg: MsgRef<'_>,
        log_time_ns: u64,
        out: &mut Vec<u8>,
    ) -> bool {
        if msg.kind() != self.proto.kind {
            out.clear();
            return false;
        }
        match which {
            TwinKind::Proto => {
                self.proto.encode(msg.bytes(), out);
                true
            }
            TwinKind::LocationFix => self.wkt.location_fix(msg, log_time_ns, out),
            TwinKind::Pose => self.wkt.pose(msg, log_time_ns, out),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nav_channels_have_three_twins_and_others_one() {
        let t = twins("nav.filter", MsgKind::Nav);
        let topics: Vec<&str> = t.iter().map(|t| t.topic.as_str()).collect();
        assert_eq!(
            topics,
            ["/nav.filter", "/nav.filter/fix", "/nav.filter/pose"]
        );
        assert_eq!(t[0].schema.0, "railnav.NavState");
        assert_eq!(t[1].schema.0, "foxglove.LocationFix");
        assert_eq!(t[2].schema.0, "foxglove.PoseInFrame");
        assert!(t.iter().all(|t| t.schema.1 == "protobuf"));
        assert_eq!(twins("gnss", MsgKind::Gnss).len(), 2);
        assert_eq!(twins("accuracy", MsgKind::Accuracy).len(), 1);
    }
}
