//! ULog, the flight-log format of PX4 (PX4-Autopilot `docs/en/dev_log/ulog_file_format.md`):
//! the bytes of each message, built in memory; the logger (`core::logger`) writes them.
//!
//! A log is the 16-byte header, the definitions (flag bits first, then formats, information,
//! parameters) and the data (subscriptions, logged data, logged strings). All little-endian.

/// "ULog" and the magic bytes 0x01 0x12 0x35, then the version (spec, "Header Section").
const MAGIC: [u8; 7] = [0x55, 0x4c, 0x6f, 0x67, 0x01, 0x12, 0x35];
const VERSION: u8 = 1;

/// The header: magic, version, the time logging started (us).
pub fn header(timestamp_us: u64) -> Vec<u8> {
    let mut b = MAGIC.to_vec();
    b.push(VERSION);
    b.extend_from_slice(&timestamp_us.to_le_bytes());
    b
}

/// One message: `msg_size` (without the 3-byte header), `msg_type`, the body. A body longer
/// than a message can carry is cut (only logged strings could be; the logger bounds them).
fn message(kind: u8, body: &[u8]) -> Vec<u8> {
    let body = &body[..body.len().min(usize::from(u16::MAX))];
    let mut b = Vec::with_capacity(3 + body.len());
    b.extend_from_slice(&(body.len() as u16).to_le_bytes());
    b.push(kind);
    b.extend_from_slice(body);
    b
}

/// 'B', flag bits: no compatible or incompatible flags, nothing appended. It must come first
/// after the header ("Flag Bits Message"): 8 + 8 + 3 * 8 = 40 bytes.
pub fn flag_bits() -> Vec<u8> {
    message(b'B', &[0u8; 40])
}

/// 'F', a format: `name:type field;type field;...`.
pub fn format(name: &str, fields: &[(&str, &str)]) -> Vec<u8> {
    let mut s = format!("{name}:");
    for (ty, field) in fields {
        s.push_str(&format!("{ty} {field};"));
    }
    message(b'F', s.as_bytes())
}

/// A key/value message ('I' information, 'P' parameter): `key_len`, key `type name`, value.
fn key_value(kind: u8, key: &str, value: &[u8]) -> Vec<u8> {
    let key = &key.as_bytes()[..key.len().min(255)];
    let mut body = vec![key.len() as u8];
    body.extend_from_slice(key);
    body.extend_from_slice(value);
    message(kind, &body)
}

/// 'I' with a string value (`char[len] name`).
pub fn info_str(name: &str, value: &str) -> Vec<u8> {
    key_value(
        b'I',
        &format!("char[{}] {name}", value.len()),
        value.as_bytes(),
    )
}

/// 'I' with a `uint32_t` value.
pub fn info_u32(name: &str, value: u32) -> Vec<u8> {
    key_value(b'I', &format!("uint32_t {name}"), &value.to_le_bytes())
}

/// 'P', a parameter: int32 or float ("Parameter Message": no other types).
pub fn param_i32(name: &str, value: i32) -> Vec<u8> {
    key_value(b'P', &format!("int32_t {name}"), &value.to_le_bytes())
}

pub fn param_f32(name: &str, value: f32) -> Vec<u8> {
    key_value(b'P', &format!("float {name}"), &value.to_le_bytes())
}

/// 'A', a subscription: instance 0 of format `name` logged as `msg_id`.
pub fn subscribe(msg_id: u16, name: &str) -> Vec<u8> {
    let mut body = vec![0u8];
    body.extend_from_slice(&msg_id.to_le_bytes());
    body.extend_from_slice(name.as_bytes());
    message(b'A', &body)
}

/// 'D', logged data of subscription `msg_id` (its fields in format order, given in parts),
/// appended to `out` (the logger's samples: no allocation once `out` has grown to a sample's
/// size).
pub fn data_into(out: &mut Vec<u8>, msg_id: u16, fields: &[&[u8]]) {
    let len: usize = 2 + fields.iter().map(|f| f.len()).sum::<usize>();
    // A data message is a few dozen bytes; never more than a message can say.
    let len = u16::try_from(len).unwrap_or(u16::MAX);
    out.extend_from_slice(&len.to_le_bytes());
    out.push(b'D');
    out.extend_from_slice(&msg_id.to_le_bytes());
    let mut left = usize::from(len) - 2;
    for f in fields {
        let f = &f[..f.len().min(left)];
        out.extend_from_slice(f);
        left -= f.len();
    }
}

/// 'L', a logged string: level ('0' emergency .. '7' debug, as the Linux kernel's), time (us).
pub fn logged_string(level: u8, timestamp_us: u64, text: &str) -> Vec<u8> {
    let mut body = vec![level];
    body.extend_from_slice(&timestamp_us.to_le_bytes());
    body.extend_from_slice(text.as_bytes());
    message(b'L', &body)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_have_the_spec_layout() {
        let h = header(0x0102_0304_0506_0708);
        assert_eq!(&h[..8], b"ULog\x01\x12\x35\x01");
        assert_eq!(&h[8..], &0x0102_0304_0506_0708u64.to_le_bytes());
        let b = flag_bits();
        assert_eq!((b.len(), &b[..3]), (43, &[40u8, 0, b'B'][..]));
        let f = format("att", &[("uint64_t", "timestamp"), ("float[4]", "q")]);
        assert_eq!(&f[3..], b"att:uint64_t timestamp;float[4] q;");
        assert_eq!(u16::from_le_bytes([f[0], f[1]]) as usize, f.len() - 3);
        let p = param_f32("MPC_XY_CRUISE", 5.0);
        assert_eq!(p[2], b'P');
        assert_eq!(p[3] as usize, "float MPC_XY_CRUISE".len());
        assert_eq!(&p[p.len() - 4..], &5.0f32.to_le_bytes());
        let a = subscribe(3, "att");
        assert_eq!(&a[3..], b"\x00\x03\x00att");
        let mut d = vec![9];
        data_into(&mut d, 3, &[&[1], &[2]]);
        assert_eq!(d, vec![9, 4, 0, b'D', 3, 0, 1, 2]);
        let l = logged_string(b'6', 9, "hi");
        assert_eq!(&l[3..5], &[b'6', 9]);
        assert_eq!(&l[l.len() - 2..], b"hi");
    }
}
