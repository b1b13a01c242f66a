//! The autopilot's side of MAVLink 2 message signing (issue 16 item 3): `--signing-key`
//! signs every frame sent on the policy link and checks every frame received, with the
//! implementation the vehicle uses (`policy_wire::signing`; its module documentation has the
//! spec's rules and PX4's exceptions).
//!
//! The mavlink crate's connection reads the frames (`recv_raw`: it finds the boundaries and
//! checks the CRC); the check and the decoding are done here, because the crate's own
//! signing (`SigningData`, feature `mav2-message-signing`) drops a refused frame inside
//! `recv` without a word, and refusals are to be counted (`signing_refused` in the exit
//! report) and told.

use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavConnection, MavHeader, Message};
use policy_wire::signing::{Checker, Refusal, SecretKey, Signer, Verdict};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// One frame read from a signed link. Not boxed: it is moved once, into the driver's event.
#[derive(Debug)]
#[allow(clippy::large_enum_variant)]
pub enum Checked {
    /// Correctly signed (or of a kind taken unsigned): the message.
    Msg(MavHeader, MavMessage),
    /// Refused by the signing checks.
    Refused(Refusal),
}

/// Reads the next frame of `conn` and checks it with `checker`.
pub fn recv_checked(
    conn: &(impl MavConnection<MavMessage> + ?Sized),
    checker: &mut Checker,
) -> Result<Checked, MessageReadError> {
    let raw = conn.recv_raw()?;
    let verdict = match &raw {
        MAVLinkMessageRaw::V2(r) => checker.check(r.raw_bytes()),
        MAVLinkMessageRaw::V1(r) => checker.check(r.raw_bytes()),
    };
    if let Verdict::Refused(r) = verdict {
        return Ok(Checked::Refused(r));
    }
    let msg = MavMessage::parse(raw.version(), raw.message_id(), raw.payload())?;
    let header = MavHeader {
        system_id: raw.system_id(),
        component_id: raw.component_id(),
        sequence: raw.sequence(),
    };
    Ok(Checked::Msg(header, msg))
}

/// One link's signing, split between its reader thread ([`Reading`]) and its sender
/// ([`Sending`]); they share the newest correctly signed timestamp received, which the sender
/// never signs below (the spec, "Timestamp Handling": the local timestamp is replaced by a
/// correctly signed incoming one that is greater, so that two ends with clocks apart keep
/// within each other's minute).
pub fn link(key: SecretKey, link_id: u8) -> (Reading, Sending) {
    let newest = Arc::new(AtomicU64::new(0));
    (
        Reading {
            checker: Checker::new(key.clone()),
            newest: newest.clone(),
        },
        Sending {
            signer: Signer::new(key, link_id),
            newest,
        },
    )
}

/// The signing of a link that `n` vehicles share (`--shared-link`): one reader, and a sender
/// per vehicle, all of link id 0 (one channel; the vehicles' streams are told apart by their
/// system ids, the spec's (system, component, link) stream key). They share the newest
/// timestamp received, as [`link`]'s two parts do.
pub fn shared(key: SecretKey, n: usize) -> (Reading, Vec<Sending>) {
    let newest = Arc::new(AtomicU64::new(0));
    let senders = (0..n)
        .map(|_| Sending {
            signer: Signer::new(key.clone(), 0),
            newest: newest.clone(),
        })
        .collect();
    (
        Reading {
            checker: Checker::new(key),
            newest,
        },
        senders,
    )
}

/// The reader thread's part of a link's signing.
#[derive(Debug)]
pub struct Reading {
    checker: Checker,
    newest: Arc<AtomicU64>,
}

impl Reading {
    /// Reads and checks the next frame of `conn` ([`recv_checked`]).
    pub fn recv(
        &mut self,
        conn: &(impl MavConnection<MavMessage> + ?Sized),
    ) -> Result<Checked, MessageReadError> {
        let r = recv_checked(conn, &mut self.checker)?;
        self.newest
            .fetch_max(self.checker.newest(), Ordering::Relaxed);
        Ok(r)
    }

    /// Checks one whole frame's bytes (a shared link's reader cuts its datagrams itself).
    pub fn check(&mut self, frame: &[u8]) -> Verdict {
        let v = self.checker.check(frame);
        self.newest
            .fetch_max(self.checker.newest(), Ordering::Relaxed);
        v
    }
}

/// The sender's part of a link's signing.
#[derive(Debug)]
pub struct Sending {
    signer: Signer,
    newest: Arc<AtomicU64>,
}

impl Sending {
    /// `frame` signed.
    pub fn sign(&mut self, frame: &MAVLinkV2MessageRaw) -> MAVLinkV2MessageRaw {
        self.signer.advance_to(self.newest.load(Ordering::Relaxed));
        signed(&mut self.signer, frame)
    }
}

/// `frame` signed by `signer`, as the crate's raw frame to send. A frame the signer does not
/// sign (never the case for our encoder's MAVLink 2 frames) goes as it is.
pub fn signed(signer: &mut Signer, frame: &MAVLinkV2MessageRaw) -> MAVLinkV2MessageRaw {
    let Some(bytes) = signer.sign(frame.raw_bytes()) else {
        return *frame;
    };
    let mut out = MAVLinkV2MessageRaw::new();
    out.as_mut_slice()[..bytes.len()].copy_from_slice(&bytes);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use policy_wire::signing::IFLAG_SIGNED;

    #[test]
    fn a_signed_frame_is_the_crate_s_raw_frame_with_its_signature() {
        let key = SecretKey::from_bytes([2; 32]);
        let mut enc = crate::encoder::Encoder::new(MavHeader {
            system_id: 1,
            component_id: 191,
            sequence: 0,
        });
        let hb = MavMessage::HEARTBEAT(policy_wire::heartbeat::autopilot());
        let raw = *enc.encode(&hb);
        let s = signed(&mut Signer::new(key.clone(), 0), &raw);
        assert_eq!(s.incompatibility_flags() & IFLAG_SIGNED, IFLAG_SIGNED);
        assert_eq!(s.raw_bytes().len(), raw.raw_bytes().len() + 13);
        assert!(s.has_valid_crc::<MavMessage>());
        let mut c = Checker::new(key);
        assert_eq!(c.check(s.raw_bytes()), Verdict::Signed);
        assert_eq!(
            c.check(raw.raw_bytes()),
            Verdict::Refused(Refusal::Unsigned)
        );
    }
}
