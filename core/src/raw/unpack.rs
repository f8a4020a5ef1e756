//! Byte layouts of raw frames → one `u16` per photosite (see the parent module for the
//! three layouts).

use super::{Packing, RawError, RawFormat};

/// Unpacks a `width × height` frame of `format` from the camera's bytes. Trailing bytes
/// past the frame (padding some transports add) are ignored; a short buffer or, for
/// unpacked 10/12-bit formats, a sample above the format's range is an error.
pub fn unpack(
    format: RawFormat,
    width: usize,
    height: usize,
    bytes: &[u8],
) -> Result<Vec<u16>, RawError> {
    let n = width * height;
    let needed = format.frame_bytes(width, height);
    if bytes.len() < needed {
        return Err(RawError::ShortBuffer {
            format: format.pfnc_name(),
            width,
            height,
            needed,
            got: bytes.len(),
        });
    }
    let bytes = &bytes[..needed];
    let out = match (format.packing, format.bits) {
        (Packing::Unpacked, 8) => bytes.iter().map(|&b| b as u16).collect(),
        (Packing::Unpacked, _) => {
            let max = format.max_value();
            let mut out = Vec::with_capacity(n);
            for (i, c) in bytes.chunks_exact(2).enumerate() {
                let v = u16::from_le_bytes([c[0], c[1]]);
                if v > max {
                    return Err(RawError::OutOfRange {
                        format: format.pfnc_name(),
                        value: v,
                        x: i % width.max(1),
                        y: i / width.max(1),
                        bits: format.bits,
                    });
                }
                out.push(v);
            }
            out
        }
        (Packing::LsbPacked, bits) => unpack_lsb_stream(bytes, n, bits as usize),
        (Packing::GigEPacked, bits) => unpack_gige(bytes, n, bits),
    };
    Ok(out)
}

/// PFNC `p` formats: sample `i` occupies bits `[i·b, (i+1)·b)` of the little-endian bit
/// stream. Fast paths for whole groups (4 × 10 bits in 5 bytes, 2 × 12 bits in 3 bytes),
/// a general bit reader for the tail.
fn unpack_lsb_stream(bytes: &[u8], n: usize, bits: usize) -> Vec<u16> {
    let mut out = Vec::with_capacity(n);
    match bits {
        10 => {
            for c in bytes.chunks_exact(5).take(n / 4) {
                out.push(c[0] as u16 | ((c[1] as u16 & 0x03) << 8));
                out.push((c[1] as u16 >> 2) | ((c[2] as u16 & 0x0f) << 6));
                out.push((c[2] as u16 >> 4) | ((c[3] as u16 & 0x3f) << 4));
                out.push((c[3] as u16 >> 6) | ((c[4] as u16) << 2));
            }
        }
        12 => {
            for c in bytes.chunks_exact(3).take(n / 2) {
                out.push(c[0] as u16 | ((c[1] as u16 & 0x0f) << 8));
                out.push((c[1] as u16 >> 4) | ((c[2] as u16) << 4));
            }
        }
        _ => {}
    }
    // General reader for whatever the fast path left (or all of it).
    let mask = (1u32 << bits) - 1;
    for i in out.len()..n {
        let bit = i * bits;
        let byte = bit / 8;
        let shift = bit % 8;
        let mut word = 0u32;
        for k in 0..3 {
            if let Some(&b) = bytes.get(byte + k) {
                word |= (b as u32) << (8 * k);
            }
        }
        out.push(((word >> shift) & mask) as u16);
    }
    out
}

/// GigE Vision `Packed` formats: samples in pairs over 3 bytes. Byte 0 holds the 8 most
/// significant bits of sample 0, byte 2 those of sample 1, and byte 1 the remaining low
/// bits (2 or 4): sample 0's from bit 0, sample 1's from bit 4.
fn unpack_gige(bytes: &[u8], n: usize, bits: u8) -> Vec<u16> {
    let low = (bits - 8) as u32; // 2 for 10-bit, 4 for 12-bit
    let low_mask = (1u16 << low) - 1;
    let mut out = Vec::with_capacity(n);
    for c in bytes.chunks(3) {
        let b0 = c[0] as u16;
        let b1 = c.get(1).copied().unwrap_or(0) as u16;
        out.push((b0 << low) | (b1 & low_mask));
        if out.len() == n {
            break;
        }
        let b2 = c.get(2).copied().unwrap_or(0) as u16;
        out.push((b2 << low) | ((b1 >> 4) & low_mask));
        if out.len() == n {
            break;
        }
    }
    out
}

/// Packs samples into `format`'s layout: the inverse of [`unpack`], used to write raw
/// frames in a camera's own layout and by the tests.
pub fn pack(format: RawFormat, samples: &[u16]) -> Vec<u8> {
    let n = samples.len();
    let bits = format.bits as usize;
    match format.packing {
        Packing::Unpacked if bits == 8 => samples.iter().map(|&v| v as u8).collect(),
        Packing::Unpacked => samples.iter().flat_map(|v| v.to_le_bytes()).collect(),
        Packing::LsbPacked => {
            let mut out = vec![0u8; (n * bits).div_ceil(8)];
            for (i, &v) in samples.iter().enumerate() {
                let bit = i * bits;
                let word = ((v as u32) & ((1 << bits) - 1)) << (bit % 8);
                for k in 0..3 {
                    if let Some(b) = out.get_mut(bit / 8 + k) {
                        *b |= (word >> (8 * k)) as u8;
                    }
                }
            }
            out
        }
        Packing::GigEPacked => {
            let low = bits - 8;
            let low_mask = (1u16 << low) - 1;
            let mut out = Vec::with_capacity((n * bits).div_ceil(8));
            for pair in samples.chunks(2) {
                let s0 = pair[0];
                out.push((s0 >> low) as u8);
                match pair.get(1) {
                    Some(&s1) => {
                        out.push(((s0 & low_mask) | ((s1 & low_mask) << 4)) as u8);
                        out.push((s1 >> low) as u8);
                    }
                    None => out.push((s0 & low_mask) as u8),
                }
            }
            out
        }
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::raw::CfaPattern;

    fn fmt(name: &str) -> RawFormat {
        RawFormat::from_pfnc_name(name).unwrap()
    }

    #[test]
    fn bayer10p_known_bytes() {
        // Samples 0x3FF, 0x000, 0x155, 0x2AA → LSB-first 40-bit stream:
        // bits 0-9 = 0x3FF, 10-19 = 0, 20-29 = 0x155, 30-39 = 0x2AA.
        // byte0 = 0xFF; byte1 = bits 8-15 = 0b0000_0011; byte2 = bits 16-23 = 0x155 << 4 → 0x50;
        // byte3 = 0x155 >> 4 = 0x15 | (0x2AA & 0x3) << 6 = 0x80 → 0x95; byte4 = 0x2AA >> 2 = 0xAA.
        let bytes = [0xFF, 0x03, 0x50, 0x95, 0xAA];
        let v = unpack(fmt("BayerRG10p"), 4, 1, &bytes).unwrap();
        assert_eq!(v, vec![0x3FF, 0x000, 0x155, 0x2AA]);
        assert_eq!(pack(fmt("BayerRG10p"), &v), bytes.to_vec());
    }

    #[test]
    fn bayer12p_known_bytes() {
        // 0xABC, 0x123: byte0 = 0xBC, byte1 = 0xA | 0x3 << 4 = 0x3A, byte2 = 0x12.
        let bytes = [0xBC, 0x3A, 0x12];
        let v = unpack(fmt("BayerGR12p"), 2, 1, &bytes).unwrap();
        assert_eq!(v, vec![0xABC, 0x123]);
        assert_eq!(pack(fmt("BayerGR12p"), &v), bytes.to_vec());
    }

    #[test]
    fn bayer12packed_gige_known_bytes() {
        // GigE Vision Mono12Packed: byte0 = s0[11:4], byte1 = s0[3:0] | s1[3:0] << 4,
        // byte2 = s1[11:4]. 0xABC, 0x123 → 0xAB, 0x3C, 0x12.
        let bytes = [0xAB, 0x3C, 0x12];
        let v = unpack(fmt("BayerBG12Packed"), 2, 1, &bytes).unwrap();
        assert_eq!(v, vec![0xABC, 0x123]);
        assert_eq!(pack(fmt("BayerBG12Packed"), &v), bytes.to_vec());
    }

    #[test]
    fn bayer10packed_gige_known_bytes() {
        // Mono10Packed: byte0 = s0[9:2], byte1 = s0[1:0] | s1[1:0] << 4, byte2 = s1[9:2].
        // 0x2D7 (10 1101 0111), 0x0C6 (00 1100 0110) → 0xB5, 0x03 | 0x20 = 0x23, 0x31.
        let bytes = [0xB5, 0x23, 0x31];
        let v = unpack(fmt("BayerRG10Packed"), 2, 1, &bytes).unwrap();
        assert_eq!(v, vec![0x2D7, 0x0C6]);
        assert_eq!(pack(fmt("BayerRG10Packed"), &v), bytes.to_vec());
    }

    #[test]
    fn unpacked_16bit_words_little_endian() {
        let bytes = [0xFF, 0x03, 0x00, 0x02];
        let v = unpack(fmt("BayerRG10"), 2, 1, &bytes).unwrap();
        assert_eq!(v, vec![0x3FF, 0x200]);
        let v = unpack(fmt("BayerRG12"), 2, 1, &[0xFF, 0x0F, 0x34, 0x01]).unwrap();
        assert_eq!(v, vec![0xFFF, 0x134]);
        let v = unpack(fmt("BayerBG8"), 3, 1, &[1, 2, 255]).unwrap();
        assert_eq!(v, vec![1, 2, 255]);
    }

    #[test]
    fn unpacked_out_of_range_is_an_error() {
        let err = unpack(fmt("BayerRG10"), 2, 1, &[0x00, 0x00, 0x00, 0x04]).unwrap_err();
        assert!(
            matches!(
                err,
                RawError::OutOfRange {
                    value: 0x400,
                    x: 1,
                    y: 0,
                    ..
                }
            ),
            "{err}"
        );
    }

    #[test]
    fn short_buffer_is_an_error_and_padding_is_ignored() {
        let f = fmt("BayerRG12p");
        let err = unpack(f, 4, 2, &[0u8; 11]).unwrap_err();
        assert!(matches!(
            err,
            RawError::ShortBuffer {
                needed: 12,
                got: 11,
                ..
            }
        ));
        assert!(err.to_string().contains("BayerRG12p"));
        assert_eq!(unpack(f, 4, 2, &[0u8; 16]).unwrap().len(), 8);
    }

    #[test]
    fn pack_unpack_round_trip_all_layouts_odd_sizes() {
        let mut state = 12345u32;
        for name in [
            "BayerRG10p",
            "BayerBG12p",
            "BayerGR10Packed",
            "BayerGB12Packed",
            "BayerRG10",
            "BayerRG12",
            "BayerRG8",
        ] {
            let f = fmt(name);
            // 7 × 3 = 21 samples: not a multiple of 2 or 4, exercises the tails.
            let samples: Vec<u16> = (0..21)
                .map(|_| {
                    state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
                    ((state >> 8) as u16) & f.max_value()
                })
                .collect();
            let bytes = pack(f, &samples);
            assert_eq!(bytes.len(), f.frame_bytes(7, 3), "{name}");
            assert_eq!(unpack(f, 7, 3, &bytes).unwrap(), samples, "{name}");
        }
        assert_eq!(fmt("BayerRG10p").pattern, CfaPattern::Rggb);
    }
}
