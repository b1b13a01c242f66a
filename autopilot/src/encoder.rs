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

    /// Encodes `msg` into the reused buffer and returns the frame.
    pub fn encode(&mut self, msg: &MavMessage) -> &MAVLinkV2MessageRaw {
        let h = MavHeader {
            sequence: self.seq,
            ..self.header
        };
        self.seq = self.seq.wrapping_add(1);
        self.raw.serialize_message(h, msg);
        &self.raw
    }
}
