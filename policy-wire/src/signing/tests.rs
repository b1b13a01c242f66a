use super::*;

/// Made with pymavlink 2.4.50 (`pymavlink.dialects.v20.common`): a MAVLink(srcSystem=1,
/// srcComponent=1) with `signing.secret_key = bytes(range(32))`, `signing.link_id = 5`,
/// `signing.timestamp = 0x0123456789AB`, `signing.sign_outgoing = True`, then
/// `heartbeat_send(MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, 0x81, 0x01020304, MAV_STATE_ACTIVE)`;
/// `UNSIGNED` is the same call without signing.
const PYMAVLINK_SIGNED: &str =
    "fd09010000010100000004030201020c810403a58605ab89674523017740214e3d80";
const PYMAVLINK_UNSIGNED: &str = "fd09000000010100000004030201020c810403427e";
const VECTOR_TS: u64 = 0x0123_4567_89AB;

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

fn vector_key() -> SecretKey {
    let mut k = [0u8; 32];
    for (i, b) in k.iter_mut().enumerate() {
        *b = i as u8;
    }
    SecretKey::from_bytes(k)
}

#[test]
fn signs_as_pymavlink_does() {
    let mut s = Signer::new(vector_key(), 5);
    let signed = s.sign_at(&unhex(PYMAVLINK_UNSIGNED), VECTOR_TS).unwrap();
    assert_eq!(signed, unhex(PYMAVLINK_SIGNED));
}

#[test]
fn layout_is_the_spec_s() {
    let f = unhex(PYMAVLINK_SIGNED);
    let n = unhex(PYMAVLINK_UNSIGNED).len();
    assert_eq!(f.len(), n + SIGNATURE_LEN);
    assert_eq!(f[2], IFLAG_SIGNED, "incompatibility flag 0x01");
    assert_eq!(f[n], 5, "link id right after the CRC");
    assert_eq!(
        &f[n + 1..n + 7],
        &VECTOR_TS.to_le_bytes()[..6],
        "48-bit LE timestamp"
    );
    // signature = first 48 bits of SHA-256(key + header + payload + CRC + link id + timestamp)
    let mut h = Sha256::new();
    h.update(vector_key().bytes());
    h.update(&f[..n + 7]);
    assert_eq!(&h.finalize()[..6], &f[n + 7..]);
}

#[test]
fn pymavlink_frame_is_accepted_once() {
    let mut c = Checker::new(vector_key());
    let f = unhex(PYMAVLINK_SIGNED);
    assert_eq!(c.check_at(&f, VECTOR_TS), Verdict::Signed);
    assert_eq!(c.check_at(&f, VECTOR_TS), Verdict::Refused(Refusal::Replay));
}

#[test]
fn wrong_key_is_refused() {
    let mut k = *vector_key().bytes();
    k[31] ^= 1;
    let mut c = Checker::new(SecretKey::from_bytes(k));
    let v = c.check_at(&unhex(PYMAVLINK_SIGNED), VECTOR_TS);
    assert_eq!(v, Verdict::Refused(Refusal::BadSignature));
}

#[test]
fn any_changed_signed_byte_is_refused() {
    let f = unhex(PYMAVLINK_SIGNED);
    for i in 1..f.len() {
        let mut g = f.clone();
        g[i] ^= 0x10;
        let mut c = Checker::new(vector_key());
        assert!(
            matches!(c.check_at(&g, VECTOR_TS), Verdict::Refused(_)),
            "byte {i}"
        );
    }
}

#[test]
fn unsigned_is_refused_but_radio_status() {
    let mut c = Checker::new(vector_key());
    let hb = unhex(PYMAVLINK_UNSIGNED);
    assert_eq!(c.check_at(&hb, 0), Verdict::Refused(Refusal::Unsigned));
    // RADIO_STATUS (109) as a MAVLink 2 frame: only its id matters to the rule.
    let mut rs = hb.clone();
    rs[7] = 109;
    assert_eq!(c.check_at(&rs, 0), Verdict::AcceptedUnsigned);
    // MAVLink 1 HEARTBEAT: cannot be signed, refused.
    let v1 = [0xFE, 9, 0, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0];
    assert_eq!(c.check_at(&v1, 0), Verdict::Refused(Refusal::Unsigned));
    assert_eq!(c.check_at(&[], 0), Verdict::Refused(Refusal::Unsigned));
}

#[test]
fn timestamps_per_stream_and_one_minute_stale() {
    let key = vector_key();
    let hb = unhex(PYMAVLINK_UNSIGNED);
    let mut a = Signer::new(key.clone(), 0);
    let mut c = Checker::new(key.clone());
    let t0 = 100 * STALE_UNITS;
    assert_eq!(
        c.check_at(&a.sign_at(&hb, t0).unwrap(), t0),
        Verdict::Signed
    );
    // Same stream, same timestamp: a replay, even with a new sequence number.
    let mut hb2 = hb.clone();
    hb2[4] = 9;
    let again = a.sign_at(&hb2, t0).unwrap();
    assert_eq!(c.check_at(&again, t0), Verdict::Refused(Refusal::Replay));
    // Another link id is another stream: its first frame is taken if under a minute old.
    let mut b = Signer::new(key.clone(), 1);
    let f = b.sign_at(&hb, t0 - STALE_UNITS + 1).unwrap();
    assert_eq!(c.check_at(&f, t0), Verdict::Signed);
    // A minute and one unit behind the newest: stale, on a new stream or an old one.
    let mut d = Signer::new(key.clone(), 2);
    let f = d.sign_at(&hb, t0 - STALE_UNITS - 1).unwrap();
    assert_eq!(c.check_at(&f, t0), Verdict::Refused(Refusal::Stale));
    // The newest correctly signed timestamp counts even if the clock is behind it.
    let mut e = Signer::new(key, 3);
    let f = e.sign_at(&hb, t0 - STALE_UNITS - 1).unwrap();
    assert_eq!(c.check_at(&f, 0), Verdict::Refused(Refusal::Stale));
}

#[test]
fn signer_timestamps_increase() {
    let mut s = Signer::new(vector_key(), 0);
    s.advance_to(u64::MAX >> 17); // far in the future: still strictly increasing
    let hb = unhex(PYMAVLINK_UNSIGNED);
    let a = s.sign(&hb).unwrap();
    let b = s.sign(&hb).unwrap();
    let ts = |f: &[u8]| {
        let n = f.len() - 12;
        let mut t = [0u8; 8];
        t[..6].copy_from_slice(&f[n..n + 6]);
        u64::from_le_bytes(t)
    };
    assert!(ts(&b) > ts(&a));
    // Only unsigned MAVLink 2 frames are signed.
    assert!(s.sign(&a).is_none());
    assert!(s.sign(&hb[..hb.len() - 1]).is_none());
}

#[test]
fn clock_timestamp_is_since_2015() {
    // 2026 is about 11 years after 2015: 11 * 365 * 86400 s in 10 us units, give or take years.
    let t = clock_timestamp();
    let years = t as f64 / 1e5 / 86400.0 / 365.25;
    assert!((5.0..80.0).contains(&years), "{years}");
}

#[test]
fn stripping_gives_the_unsigned_frame() {
    let f = unhex(PYMAVLINK_SIGNED);
    assert_eq!(&*strip_signature(&f), &unhex(PYMAVLINK_UNSIGNED)[..]);
    let u = unhex(PYMAVLINK_UNSIGNED);
    assert_eq!(&*strip_signature(&u), &u[..]);
    assert_eq!(&*strip_signature(b"xy"), b"xy");
}

#[test]
fn key_text_and_its_errors() {
    let hex: String = (0..32).map(|i| format!("{i:02x}")).collect();
    assert_eq!(
        SecretKey::from_hex(&format!("  {hex}\n")).unwrap(),
        vector_key()
    );
    assert_eq!(
        SecretKey::from_hex(&hex.to_uppercase()).unwrap(),
        vector_key()
    );
    assert_eq!(SecretKey::from_hex(&hex[..62]), Err(KeyError::Format));
    assert_eq!(
        SecretKey::from_hex(&format!("{}zz", &hex[..62])),
        Err(KeyError::Format)
    );
    assert_eq!(SecretKey::from_hex(&"0".repeat(64)), Err(KeyError::Blank));
    assert_eq!(format!("{:?}", vector_key()), "SecretKey(..)");
}

#[cfg(unix)]
#[test]
fn key_file_mode_is_checked() {
    use std::os::unix::fs::PermissionsExt;
    let dir = std::env::temp_dir().join(format!("signing-key-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("key");
    let hex: String = (0..32).map(|i| format!("{i:02x}")).collect();
    std::fs::write(&p, &hex).unwrap();
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
    assert_eq!(SecretKey::load(&p), Err(KeyError::Mode(0o644)));
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
    assert_eq!(SecretKey::load(&p).unwrap(), vector_key());
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o400)).unwrap();
    assert_eq!(SecretKey::load(&p).unwrap(), vector_key());
    let err = SecretKey::load(&dir.join("missing")).unwrap_err();
    assert!(matches!(err, KeyError::Io(_)));
    let _ = std::fs::remove_dir_all(&dir);
}

proptest::proptest! {
    #[test]
    fn any_bytes_get_a_verdict(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..300)) {
        let mut c = Checker::new(vector_key());
        let _ = c.check_at(&bytes, 0);
        let _ = strip_signature(&bytes);
        let _ = Signer::new(vector_key(), 0).sign_at(&bytes, 1);
    }
}
