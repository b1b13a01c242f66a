//! The CRC32 of CalcFileCRC32: the MAVLink CRC32 (mavlink-devguide `en/guide/crc.md`): the
//! reflected polynomial 0x04C11DB7 (table constant 0xEDB88320, "Gary Brown's" CRC32) started
//! at 0 instead of 0xFFFFFFFF and without the final XOR. PX4's `crc32part` and ArduPilot's
//! `crc_crc32` compute the same; MAVProxy checks it as `zlib.crc32(data, 0xffffffff) ^
//! 0xffffffff`.

const POLY_REFLECTED: u32 = 0xEDB8_8320;

const TABLE: [u32; 256] = {
    let mut t = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                POLY_REFLECTED ^ (c >> 1)
            } else {
                c >> 1
            };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
};

/// Continues `crc` over `data` (start with 0 for a whole file).
pub fn update(mut crc: u32, data: &[u8]) -> u32 {
    for &b in data {
        crc = TABLE[((crc ^ u32::from(b)) & 0xFF) as usize] ^ (crc >> 8);
    }
    crc
}

#[cfg(test)]
mod tests {
    use super::update;

    #[test]
    fn matches_the_standard_crc32_with_its_inversions_cancelled() {
        // The standard CRC32 of "123456789" is 0xCBF43926 (init and final XOR 0xFFFFFFFF);
        // MAVLink's is that register without the inversions: seeding with 0xFFFFFFFF and
        // inverting the result gives the standard check value back.
        assert_eq!(update(0xFFFF_FFFF, b"123456789") ^ 0xFFFF_FFFF, 0xCBF4_3926);
        assert_eq!(update(0, b""), 0);
        // Piecewise equals whole.
        let data: Vec<u8> = (0..1000u32).map(|i| (i * 7 + 3) as u8).collect();
        assert_eq!(
            update(update(0, &data[..333]), &data[333..]),
            update(0, &data)
        );
    }
}
