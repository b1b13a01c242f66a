//! MAVLink 2 framing of the messages we send: our own sequence numbers, one reused buffer.

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader};

/// Serialises messages as MAVLink 2 frames with our own sequence numbers (one buffer, reused).
#[derive(Debug)]
pub struct Encoder {
    header: MavHeader,
    seq: u8,
    raw: MAVLinkV2MessageRaw,
}

impl Encoder {
    /// An encoder for messages from `header`'s system and component.
    pub fn new(header: MavHeader) -> Self {
        Encoder {
            header,
            seq: 0,
            raw: MAVLinkV2MessageRaw::new(),
        }
    }

    /// Encodes `msg` into the reused buffer and returns the frame: the bytes of the crate's
    /// `serialize_message`, with the checksum of `policy_wire::checksum` (the crate's bytewise
    /// CRC was most of an encode).
    pub fn encode(&mut self, msg: &MavMessage) -> &MAVLinkV2MessageRaw {
        let seq = self.seq;
        self.seq = self.seq.wrapping_add(1);
        let mut frame = [0u8; policy_wire::checksum::MAX_V2_FRAME];
        // Our system ids are bytes (the link's `sysid`, MAVLink's range).
        let sysid = u8::try_from(self.header.system_id).unwrap_or(u8::MAX);
        let n =
            policy_wire::checksum::encode_v2(&mut frame, sysid, self.header.component_id, seq, msg);
        self.raw.as_mut_slice()[..n].copy_from_slice(&frame[..n]);
        &self.raw
    }
}
