//! The vehicle's side of MAVLink 2 message signing (issue 16 item 3), on both links: a signer
//! and a checker per link (the implementation is `policy_wire::signing`, the autopilot's too),
//! the refusal counts, and SETUP_SIGNING on the ground-station link.
//!
//! Without a key nothing is signed and every frame is taken, as before (and as PX4 does while
//! no key is set: `MavlinkSignControl::accept_unsigned` returns true when signing is not
//! initialised). With a key, every frame sent is signed and every frame received must be
//! correctly signed and in order, except the few messages PX4 takes unsigned
//! (`policy_wire::signing::ACCEPTED_UNSIGNED`).
//!
//! PX4's `mavlink_sign_control.cpp` (PX4/PX4-Autopilot at 01819ecf, `accept_unsigned`) chooses
//! with MAV_SIGN_CFG (0: unsigned taken everywhere, 1: unsigned refused except on USB, 2:
//! refused everywhere). Both links here are UDP, never USB, so 1 and 2 are the same; a key set
//! always means 2, and there is no MAV_SIGN_CFG parameter (a later version of that file reads
//! none either: signing is on when a key is; a parameter would also change every parameter
//! list and the golden digest for no choice left to make).
//!
//! SETUP_SIGNING, on the ground-station link only (the policy link's key is the autopilot's
//! `--signing-key`, set at start on both ends):
//! - it must pass the checks like any frame: with a key set, only a frame signed with the
//!   current key can change it (in PX4 the MAVLink parser's signing check comes before the
//!   receiver, whose `check_for_signing` takes the key); with no key, the first one sets it
//!   (PX4's `check_for_signing` does the same: trust on first use, which is why the spec says
//!   to send it only over a secure link);
//! - a blank key (32 zero bytes and timestamp 0) turns signing off, and only from a signed
//!   frame (PX4: "Changing an active link to disabled requires a signed message");
//! - refused while armed (design choice: a key change in flight would cut the ground station
//!   off until it follows);
//! - its initial_timestamp becomes the signer's lowest next timestamp (PX4 copies it into
//!   `_mavlink_signing.timestamp`);
//! - never answered with the key, never logged (the spec, "Logging": omit SETUP_SIGNING).
//!   PX4 stores the key on the SD card; this vehicle keeps it for the run only.

use super::{Link, Vehicle};
use mavlink::dialects::common::MavSeverity;
use mavlink::dialects::common::SETUP_SIGNING_DATA;
use policy_wire::signing::{Checker, RefusalCounts, SecretKey, Signer, Verdict};

/// Link ids of the signature block (the spec: "normally the same as the channel"; PX4 uses
/// its MAVLink instance number): ours are the links' indices.
fn link_id(link: Link) -> u8 {
    link as u8
}

struct LinkSigning {
    signer: Signer,
    checker: Checker,
}

impl LinkSigning {
    fn new(key: SecretKey, link: Link) -> Self {
        LinkSigning {
            signer: Signer::new(key.clone(), link_id(link)),
            checker: Checker::new(key),
        }
    }
}

/// The signing state of both links.
#[derive(Default)]
pub struct Signing {
    links: [Option<LinkSigning>; 2],
    /// Frames refused, per link (GCS, policy).
    pub refused: [RefusalCounts; 2],
}

impl std::fmt::Debug for Signing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Signing")
            .field("gcs", &self.links[0].is_some())
            .field("policy", &self.links[1].is_some())
            .field("refused", &self.refused)
            .finish()
    }
}

/// What SETUP_SIGNING did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SetupOutcome {
    KeySet,
    Disabled,
    RefusedArmed,
    RefusedBlankUnsigned,
}

impl Signing {
    /// Signs and checks `link` with `key` from now on.
    pub fn set_key(&mut self, link: Link, key: SecretKey) {
        self.links[link as usize] = Some(LinkSigning::new(key, link));
    }

    /// Whether `link` signs.
    pub fn enabled(&self, link: Link) -> bool {
        self.links[link as usize].is_some()
    }

    /// Checks one received frame; `Some(total refused on the link)` if it is refused.
    pub fn check(&mut self, link: Link, frame: &[u8]) -> Option<u64> {
        let s = self.links[link as usize].as_mut()?;
        match s.checker.check(frame) {
            Verdict::Signed | Verdict::AcceptedUnsigned => {
                // The spec: the local timestamp follows the newest correctly signed one.
                s.signer.advance_to(s.checker.newest());
                None
            }
            Verdict::Refused(r) => Some(self.refused[link as usize].count(r)),
        }
    }

    /// The frame to send: signed when `link` has a key.
    pub fn outgoing(&mut self, link: Link, frame: Vec<u8>) -> Vec<u8> {
        match self.links[link as usize].as_mut() {
            Some(s) => s.signer.sign(&frame).unwrap_or(frame),
            None => frame,
        }
    }

    /// SETUP_SIGNING received on the GCS link in a frame that passed [`Signing::check`]
    /// (`signed`: it carried a signature).
    pub fn setup(&mut self, m: &SETUP_SIGNING_DATA, signed: bool, armed: bool) -> SetupOutcome {
        if armed {
            return SetupOutcome::RefusedArmed;
        }
        let key = SecretKey::from_bytes(m.secret_key);
        if key.is_blank() && m.initial_timestamp == 0 {
            if self.enabled(Link::Gcs) && !signed {
                return SetupOutcome::RefusedBlankUnsigned;
            }
            self.links[Link::Gcs as usize] = None;
            return SetupOutcome::Disabled;
        }
        let mut s = LinkSigning::new(key, Link::Gcs);
        s.signer.advance_to(m.initial_timestamp);
        self.links[Link::Gcs as usize] = Some(s);
        SetupOutcome::KeySet
    }
}

impl Vehicle {
    /// Signs and checks both links with `key` (`--signing-key`).
    pub fn set_signing_key(&mut self, key: SecretKey) {
        self.signing.set_key(Link::Gcs, key.clone());
        self.signing.set_key(Link::Policy, key);
    }

    /// Frames refused by the signing checks on `link`, by reason.
    pub fn signing_refused(&self, link: Link) -> RefusalCounts {
        self.signing.refused[link as usize]
    }

    /// A frame refused by the signing checks, `n` the link's total: tell the operator on the
    /// 1st, 2nd, 4th, 8th... as the malformed-datagram counter does.
    pub(super) fn refuse_unsigned_frame(&mut self, link: Link, n: u64) {
        if n.is_power_of_two() {
            let which = if link == Link::Gcs { "GCS" } else { "policy" };
            self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("{which} link: {n} frames refused by signing"),
            );
        }
    }

    /// SETUP_SIGNING from `link` (see the module's rules); `signed`: its frame was.
    pub(super) fn handle_setup_signing(
        &mut self,
        link: Link,
        m: &SETUP_SIGNING_DATA,
        signed: bool,
    ) {
        if link != Link::Gcs || m.target_system != self.sysid {
            return; // the policy link's key is set at start; never for another system
        }
        let armed = self.commander.armed;
        let text = match self.signing.setup(m, signed, armed) {
            SetupOutcome::KeySet => "Signing key set by SETUP_SIGNING",
            SetupOutcome::Disabled => "Signing disabled by SETUP_SIGNING",
            SetupOutcome::RefusedArmed => "SETUP_SIGNING refused: armed",
            SetupOutcome::RefusedBlankUnsigned => {
                "SETUP_SIGNING blank key refused: message must be signed"
            }
        };
        self.statustext(MavSeverity::MAV_SEVERITY_NOTICE, text);
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_sim::*;
    use super::*;
    use crate::vehicle::wire::encode_v2;
    use mavlink::dialects::common::*;
    use policy_wire::signing::IFLAG_SIGNED;

    fn key(b: u8) -> SecretKey {
        SecretKey::from_bytes([b; 32])
    }

    fn request_version() -> MavMessage {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: 148.0, // AUTOPILOT_VERSION
            command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        })
    }

    /// What the vehicle sent since the last call: (link, raw bytes).
    fn sent(s: &mut Sim) -> Vec<(Link, Vec<u8>)> {
        std::iter::from_fn(|| s.v.poll_transmit()).collect()
    }

    fn acks(frames: &[(Link, Vec<u8>)]) -> usize {
        let mut st = crate::vehicle::wire::LinkStats::default();
        frames
            .iter()
            .flat_map(|(_, b)| crate::vehicle::wire::decode_datagram(b, &mut st))
            .filter(|f| matches!(f.msg, MavMessage::COMMAND_ACK(_)))
            .count()
    }

    fn texts(frames: &[(Link, Vec<u8>)]) -> Vec<String> {
        let mut st = crate::vehicle::wire::LinkStats::default();
        frames
            .iter()
            .flat_map(|(_, b)| crate::vehicle::wire::decode_datagram(b, &mut st))
            .filter_map(|f| match f.msg {
                MavMessage::STATUSTEXT(t) => Some(t.text.to_str().unwrap_or("").to_string()),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn unsigned_wrong_key_and_replayed_frames_are_no_longer_obeyed() {
        let mut s = Sim::new();
        s.v.set_signing_key(key(7));
        let mut gcs = Signer::new(key(7), 0);
        let cmd = encode_v2(GCS_SYS, GCS_COMP, 0, &request_version());

        let signed = gcs.sign(&cmd).unwrap();
        s.v.handle_datagram(Link::Gcs, 0, &signed);
        let out = sent(&mut s);
        assert_eq!(acks(&out), 1, "a correctly signed command is obeyed");
        assert!(
            out.iter().all(|(_, b)| b[2] & IFLAG_SIGNED != 0),
            "everything sent is signed"
        );

        s.v.handle_datagram(Link::Gcs, 0, &cmd);
        let out = sent(&mut s);
        assert_eq!(acks(&out), 0, "unsigned: refused");
        assert!(
            texts(&out)
                .iter()
                .any(|t| t == "GCS link: 1 frames refused by signing")
        );

        let wrong = Signer::new(key(8), 0).sign(&cmd).unwrap();
        s.v.handle_datagram(Link::Gcs, 0, &wrong);
        s.v.handle_datagram(Link::Gcs, 0, &signed);
        let out = sent(&mut s);
        assert_eq!(acks(&out), 0, "wrong key and replay: refused");
        assert!(
            texts(&out)
                .iter()
                .any(|t| t.starts_with("GCS link: 2 frames"))
        );

        // On its own stream (link id 1), so not a replay: more than a minute old.
        let stale = Signer::new(key(7), 1).sign_at(&cmd, 1).unwrap();
        s.v.handle_datagram(Link::Gcs, 0, &stale);
        let c = s.v.signing_refused(Link::Gcs);
        assert_eq!(
            (c.unsigned, c.bad_signature, c.replay, c.stale),
            (1, 1, 1, 1)
        );
        // RADIO_STATUS is taken unsigned (PX4's exception); it commands nothing.
        let rs = encode_v2(
            GCS_SYS,
            68,
            1,
            &MavMessage::RADIO_STATUS(Default::default()),
        );
        s.v.handle_datagram(Link::Gcs, 0, &rs);
        assert_eq!(s.v.signing_refused(Link::Gcs).total(), 4);
        // A new correctly signed command is obeyed again.
        s.v.handle_datagram(Link::Gcs, 0, &gcs.sign(&cmd).unwrap());
        assert_eq!(acks(&sent(&mut s)), 1);
    }

    /// Seen with pymavlink: the AUTOPILOT_VERSION answering MAV_CMD_REQUEST_MESSAGE was
    /// signed when queued, before its COMMAND_ACK (queued after it but sent ahead of it), so
    /// its timestamp was older than the ACK's and pymavlink refused it as a replay.
    #[test]
    fn timestamps_increase_in_the_order_frames_are_sent() {
        let mut s = Sim::new();
        s.v.set_signing_key(key(7));
        let mut gcs = Signer::new(key(7), 0);
        let cmd = encode_v2(GCS_SYS, GCS_COMP, 0, &request_version());
        s.v.handle_datagram(Link::Gcs, 0, &gcs.sign(&cmd).unwrap());
        s.v.handle_wall_time(0);
        let ts: Vec<u64> = sent(&mut s)
            .iter()
            .filter(|(l, _)| *l == Link::Gcs)
            .map(|(_, f)| {
                let n = f.len() - 12;
                let mut t = [0u8; 8];
                t[..6].copy_from_slice(&f[n..n + 6]);
                u64::from_le_bytes(t)
            })
            .collect();
        assert!(ts.len() > 2);
        assert!(ts.windows(2).all(|w| w[1] > w[0]), "{ts:?}");
    }

    #[test]
    fn unsigned_policy_frames_cannot_bind_or_fly() {
        let mut s = Sim::new();
        s.v.set_signing_key(key(3));
        let hb = MavMessage::HEARTBEAT(policy_wire::heartbeat::autopilot());
        let b = encode_v2(1, policy_wire::ids::AUTOPILOT_COMPID, 0, &hb);
        s.v.handle_datagram(Link::Policy, 0, &b);
        assert_eq!(s.v.stats().policy_owner_frames, 0);
        assert_eq!(s.v.signing_refused(Link::Policy).unsigned, 1);
        let signed = Signer::new(key(3), 0).sign(&b).unwrap();
        s.v.handle_datagram(Link::Policy, 0, &signed);
        assert_eq!(s.v.stats().policy_owner_frames, 1);
    }

    fn setup(k: [u8; 32], t: u64) -> MavMessage {
        MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
            initial_timestamp: t,
            target_system: 1,
            target_component: 1,
            secret_key: k,
        })
    }

    #[test]
    fn setup_signing_sets_the_gcs_key_and_only_a_signed_frame_clears_it() {
        let mut s = Sim::new();
        let cmd = encode_v2(GCS_SYS, GCS_COMP, 0, &request_version());
        // No key: the first SETUP_SIGNING sets one (PX4: trust on first use).
        let set = encode_v2(GCS_SYS, GCS_COMP, 1, &setup([9; 32], 1000));
        s.v.handle_datagram(Link::Gcs, 0, &set);
        assert!(
            texts(&sent(&mut s))
                .iter()
                .any(|t| t == "Signing key set by SETUP_SIGNING")
        );
        s.v.handle_datagram(Link::Gcs, 0, &cmd);
        assert_eq!(acks(&sent(&mut s)), 0);
        assert_eq!(s.v.signing_refused(Link::Gcs).unsigned, 1);
        let mut gcs = Signer::new(key(9), 0);
        s.v.handle_datagram(Link::Gcs, 0, &gcs.sign(&cmd).unwrap());
        assert_eq!(acks(&sent(&mut s)), 1);
        // An unsigned SETUP_SIGNING is now refused like any unsigned frame.
        let other = encode_v2(GCS_SYS, GCS_COMP, 2, &setup([5; 32], 1));
        s.v.handle_datagram(Link::Gcs, 0, &other);
        assert_eq!(s.v.signing_refused(Link::Gcs).unsigned, 2);
        // The blank key, signed with the current one, turns signing off.
        let blank = encode_v2(GCS_SYS, GCS_COMP, 3, &setup([0; 32], 0));
        s.v.handle_datagram(Link::Gcs, 0, &gcs.sign(&blank).unwrap());
        assert!(
            texts(&sent(&mut s))
                .iter()
                .any(|t| t == "Signing disabled by SETUP_SIGNING")
        );
        s.v.handle_datagram(Link::Gcs, 0, &cmd);
        assert_eq!(acks(&sent(&mut s)), 1);
        // The policy link was never touched.
        assert!(!s.v.signing.enabled(Link::Policy));
        // SETUP_SIGNING on the policy link is ignored.
        let b = encode_v2(1, policy_wire::ids::AUTOPILOT_COMPID, 0, &setup([4; 32], 1));
        s.v.handle_datagram(Link::Policy, 0, &b);
        assert!(!s.v.signing.enabled(Link::Policy));
        assert!(!s.v.signing.enabled(Link::Gcs));
    }

    #[test]
    fn setup_signing_is_refused_while_armed() {
        let mut sg = Signing::default();
        let m = SETUP_SIGNING_DATA {
            initial_timestamp: 1,
            target_system: 1,
            target_component: 1,
            secret_key: [1; 32],
        };
        assert_eq!(sg.setup(&m, false, true), SetupOutcome::RefusedArmed);
        assert!(!sg.enabled(Link::Gcs));
        assert_eq!(sg.setup(&m, false, false), SetupOutcome::KeySet);
    }
}
