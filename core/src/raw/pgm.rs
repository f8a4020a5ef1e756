//! Raw frames as binary PGM (`P5`): the lossless, universally readable container the
//! capture tool keeps exposure series in (`raw/` of a bundle). `maxval` is the sensor's
//! full scale (`2^bits − 1`); samples above 255 are 16-bit big-endian, as the format
//! specifies. The Bayer layout and exposure live in the series' JSON metadata.

use super::{CfaPattern, RawMosaic};

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum PgmError {
    #[error("not a binary PGM (P5) file")]
    NotPgm,
    #[error("malformed PGM header: {0}")]
    BadHeader(&'static str),
    #[error("PGM data is {got} bytes, {needed} expected for {width}x{height}")]
    Truncated {
        width: usize,
        height: usize,
        needed: usize,
        got: usize,
    },
    #[error("PGM sample {value} exceeds maxval {maxval}")]
    OutOfRange { value: u16, maxval: u16 },
}

/// Encodes a mosaic (maxval `2^bits − 1`).
pub fn encode_pgm(m: &RawMosaic) -> Vec<u8> {
    let maxval = m.max_value();
    let mut out = format!("P5\n{} {}\n{}\n", m.width, m.height, maxval).into_bytes();
    if maxval < 256 {
        out.extend(m.data.iter().map(|&v| v as u8));
    } else {
        out.extend(m.data.iter().flat_map(|v| v.to_be_bytes()));
    }
    out
}

/// Decodes a PGM written by [`encode_pgm`] (or any `P5` file) as a mosaic with the given
/// filter layout; `bits` is taken from `maxval`.
pub fn decode_pgm(bytes: &[u8], pattern: CfaPattern) -> Result<RawMosaic, PgmError> {
    if !bytes.starts_with(b"P5") {
        return Err(PgmError::NotPgm);
    }
    // Header: magic, width, height, maxval, whitespace-separated, `#` comments allowed,
    // then exactly one whitespace byte before the data.
    let mut pos = 2usize;
    let mut fields = [0usize; 3];
    for f in fields.iter_mut() {
        loop {
            match bytes.get(pos) {
                Some(b'#') => {
                    while bytes.get(pos).is_some_and(|&b| b != b'\n') {
                        pos += 1;
                    }
                }
                Some(b) if b.is_ascii_whitespace() => pos += 1,
                Some(_) => break,
                None => return Err(PgmError::BadHeader("ends early")),
            }
        }
        let start = pos;
        while bytes.get(pos).is_some_and(|b| b.is_ascii_digit()) {
            pos += 1;
        }
        *f = std::str::from_utf8(&bytes[start..pos])
            .ok()
            .and_then(|s| s.parse().ok())
            .ok_or(PgmError::BadHeader("expected a number"))?;
    }
    if !bytes.get(pos).is_some_and(|b| b.is_ascii_whitespace()) {
        return Err(PgmError::BadHeader("no whitespace after maxval"));
    }
    pos += 1;
    let [width, height, maxval] = fields;
    if maxval == 0 || maxval > 65535 {
        return Err(PgmError::BadHeader("maxval must be 1..65535"));
    }
    let maxval = maxval as u16;
    let n = width * height;
    let bps = if maxval < 256 { 1 } else { 2 };
    let data_bytes = &bytes[pos..];
    if data_bytes.len() < n * bps {
        return Err(PgmError::Truncated {
            width,
            height,
            needed: n * bps,
            got: data_bytes.len(),
        });
    }
    let data: Vec<u16> = if bps == 1 {
        data_bytes[..n].iter().map(|&b| b as u16).collect()
    } else {
        data_bytes[..2 * n]
            .chunks_exact(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]))
            .collect()
    };
    if let Some(&value) = data.iter().find(|&&v| v > maxval) {
        return Err(PgmError::OutOfRange { value, maxval });
    }
    let bits = (16 - maxval.leading_zeros()) as u8;
    Ok(RawMosaic {
        width,
        height,
        pattern,
        bits,
        data,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_8_and_12_bit() {
        for bits in [8u8, 10, 12] {
            let max = (1u16 << bits) - 1;
            let data: Vec<u16> = (0..12).map(|i| (i * 997) % (max + 1)).collect();
            let m = RawMosaic::new(4, 3, CfaPattern::Gbrg, bits, data).unwrap();
            let bytes = encode_pgm(&m);
            assert_eq!(decode_pgm(&bytes, CfaPattern::Gbrg).unwrap(), m);
        }
    }

    #[test]
    fn header_with_comment_and_errors() {
        let mut f = b"P5\n# lamina\n2 1\n4095\n".to_vec();
        f.extend([0x0F, 0xFF, 0x00, 0x01]);
        let m = decode_pgm(&f, CfaPattern::Rggb).unwrap();
        assert_eq!((m.data.clone(), m.bits), (vec![4095, 1], 12));
        assert_eq!(
            decode_pgm(b"P6\n1 1\n255\n\0", CfaPattern::Rggb),
            Err(PgmError::NotPgm)
        );
        assert!(matches!(
            decode_pgm(&f[..f.len() - 1], CfaPattern::Rggb),
            Err(PgmError::Truncated { .. })
        ));
        let mut bad = b"P5\n1 1\n1023\n".to_vec();
        bad.extend([0x04, 0x00]);
        assert!(matches!(
            decode_pgm(&bad, CfaPattern::Rggb),
            Err(PgmError::OutOfRange { value: 1024, .. })
        ));
    }
}
