//! Raw Bayer frames as cameras send them: the colour filter layout, the GenICam pixel
//! formats (PFNC names and codes) and unpacking of their byte layouts into one `u16` per
//! photosite.
//!
//! The capture rig's cameras record one-channel Bayer mosaics of 8, 10 or 12 bits (paper
//! Sec. 4.2). Cameras deliver them in three byte layouts:
//! - **unpacked**: 8-bit samples in one byte, 10/12/16-bit samples LSB-aligned in a
//!   little-endian 16-bit word (`BayerRG8`, `BayerRG10`, `BayerRG12`, `BayerRG16`);
//! - **`p`, GenICam PFNC LSB-packed** (`BayerRG10p`, `BayerRG12p`): the image is one
//!   continuous little-endian bit stream, each sample's least significant bit first,
//!   with no padding between samples or rows;
//! - **`Packed`, the legacy GigE Vision layout** (`BayerRG10Packed`, `BayerRG12Packed`):
//!   two samples in three bytes, byte 0 and byte 2 holding the high bits of sample 0 and 1,
//!   byte 1 their low bits (sample 0 in the low nibble).
//!
//! Everything here is pure and allocation-only, so the browser can use it too.

pub mod pgm;
pub mod unpack;

pub use unpack::unpack;

use std::fmt;

/// Errors from raw-frame decoding.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum RawError {
    #[error("pixel format {0:?} is not a supported Bayer format (supported: Bayer{{RG,GR,GB,BG}}{{8,10,12,16,10p,12p,10Packed,12Packed}})")]
    UnsupportedFormatName(String),
    #[error("pixel format code 0x{0:08x} is not a supported Bayer format")]
    UnsupportedFormatCode(u32),
    #[error("{format}: {width}x{height} frame needs {needed} bytes, got {got}")]
    ShortBuffer {
        format: String,
        width: usize,
        height: usize,
        needed: usize,
        got: usize,
    },
    #[error("{format}: sample {value} at pixel ({x}, {y}) exceeds the format's {bits}-bit range")]
    OutOfRange {
        format: String,
        value: u16,
        x: usize,
        y: usize,
        bits: u8,
    },
    #[error("mosaic dimensions {width}x{height} do not match {len} samples")]
    SizeMismatch {
        width: usize,
        height: usize,
        len: usize,
    },
}

/// The colour of the photosite at the top-left corner and its neighbours: the 2×2 tile
/// `[[c(0,0), c(1,0)], [c(0,1), c(1,1)]]`, named row by row as in PFNC (`BayerRG` = red at
/// (0, 0), green at (1, 0) and (0, 1), blue at (1, 1)).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "UPPERCASE")]
pub enum CfaPattern {
    Rggb,
    Grbg,
    Gbrg,
    Bggr,
}

/// Channel index of a photosite: 0 = red, 1 = green, 2 = blue.
pub const RED: usize = 0;
pub const GREEN: usize = 1;
pub const BLUE: usize = 2;

impl CfaPattern {
    /// Colour channel (0 = R, 1 = G, 2 = B) of the photosite at column `x`, row `y`.
    #[inline]
    pub fn color_at(self, x: usize, y: usize) -> usize {
        let tile = match self {
            CfaPattern::Rggb => [[RED, GREEN], [GREEN, BLUE]],
            CfaPattern::Grbg => [[GREEN, RED], [BLUE, GREEN]],
            CfaPattern::Gbrg => [[GREEN, BLUE], [RED, GREEN]],
            CfaPattern::Bggr => [[BLUE, GREEN], [GREEN, RED]],
        };
        tile[y & 1][x & 1]
    }

    /// The two letters PFNC uses (`RG`, `GR`, `GB`, `BG`).
    pub fn pfnc_letters(self) -> &'static str {
        match self {
            CfaPattern::Rggb => "RG",
            CfaPattern::Grbg => "GR",
            CfaPattern::Gbrg => "GB",
            CfaPattern::Bggr => "BG",
        }
    }

    fn from_letters(s: &str) -> Option<Self> {
        match s {
            "RG" => Some(CfaPattern::Rggb),
            "GR" => Some(CfaPattern::Grbg),
            "GB" => Some(CfaPattern::Gbrg),
            "BG" => Some(CfaPattern::Bggr),
            _ => None,
        }
    }

    const ALL: [CfaPattern; 4] = [
        CfaPattern::Grbg,
        CfaPattern::Rggb,
        CfaPattern::Gbrg,
        CfaPattern::Bggr,
    ];
}

/// How samples are laid out in the camera's bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Packing {
    /// One byte (8-bit) or one little-endian 16-bit word per sample, LSB-aligned.
    Unpacked,
    /// GenICam PFNC `p` formats: a continuous LSB-first bit stream.
    LsbPacked,
    /// Legacy GigE Vision `Packed` formats: 2 samples in 3 bytes, high bits in bytes 0, 2.
    GigEPacked,
}

/// A raw Bayer pixel format: filter layout, bits per sample and byte layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct RawFormat {
    pub pattern: CfaPattern,
    /// Significant bits per sample: 8, 10, 12 or 16.
    pub bits: u8,
    pub packing: Packing,
}

impl fmt::Display for RawFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.pfnc_name())
    }
}

impl RawFormat {
    /// The PFNC name, e.g. `BayerRG12p`, `BayerGB10Packed`, `BayerBG8`.
    pub fn pfnc_name(&self) -> String {
        let suffix = match self.packing {
            Packing::Unpacked => "",
            Packing::LsbPacked => "p",
            Packing::GigEPacked => "Packed",
        };
        format!(
            "Bayer{}{}{}",
            self.pattern.pfnc_letters(),
            self.bits,
            suffix
        )
    }

    /// Parses a PFNC name (`BayerRG10p`, `BayerGR12Packed`, `BayerBG8`, ...).
    pub fn from_pfnc_name(name: &str) -> Result<Self, RawError> {
        let bad = || RawError::UnsupportedFormatName(name.to_string());
        let rest = name.strip_prefix("Bayer").ok_or_else(bad)?;
        let pattern = rest
            .get(0..2)
            .and_then(CfaPattern::from_letters)
            .ok_or_else(bad)?;
        let rest = &rest[2..];
        let digits: String = rest.chars().take_while(|c| c.is_ascii_digit()).collect();
        let suffix = &rest[digits.len()..];
        let bits: u8 = digits.parse().map_err(|_| bad())?;
        let packing = match suffix {
            "" => Packing::Unpacked,
            "p" => Packing::LsbPacked,
            "Packed" => Packing::GigEPacked,
            _ => return Err(bad()),
        };
        let f = RawFormat {
            pattern,
            bits,
            packing,
        };
        if f.is_supported() {
            Ok(f)
        } else {
            Err(bad())
        }
    }

    fn is_supported(&self) -> bool {
        match self.packing {
            Packing::Unpacked => matches!(self.bits, 8 | 10 | 12 | 16),
            Packing::LsbPacked | Packing::GigEPacked => matches!(self.bits, 10 | 12),
        }
    }

    /// The 32-bit PFNC / GigE Vision pixel format code (bits 16–23: bits per pixel).
    pub fn pfnc_code(&self) -> u32 {
        // Index of the pattern in the GR, RG, GB, BG order the legacy codes use.
        let legacy = match self.pattern {
            CfaPattern::Grbg => 0u32,
            CfaPattern::Rggb => 1,
            CfaPattern::Gbrg => 2,
            CfaPattern::Bggr => 3,
        };
        match (self.packing, self.bits) {
            (Packing::Unpacked, 8) => 0x0108_0008 + legacy,
            (Packing::Unpacked, 10) => 0x0110_000c + legacy,
            (Packing::Unpacked, 12) => 0x0110_0010 + legacy,
            (Packing::Unpacked, _) => 0x0110_002e + legacy,
            (Packing::GigEPacked, 10) => 0x010c_0026 + legacy,
            (Packing::GigEPacked, _) => 0x010c_002a + legacy,
            // The `p` codes come in BG, GB, GR, RG order, two apart.
            (Packing::LsbPacked, bits) => {
                let p = match self.pattern {
                    CfaPattern::Bggr => 0u32,
                    CfaPattern::Gbrg => 1,
                    CfaPattern::Grbg => 2,
                    CfaPattern::Rggb => 3,
                };
                if bits == 10 {
                    0x010a_0052 + 2 * p
                } else {
                    0x010c_0053 + 2 * p
                }
            }
        }
    }

    /// Inverse of [`pfnc_code`](Self::pfnc_code).
    pub fn from_pfnc_code(code: u32) -> Result<Self, RawError> {
        for pattern in CfaPattern::ALL {
            for (bits, packing) in [
                (8, Packing::Unpacked),
                (10, Packing::Unpacked),
                (12, Packing::Unpacked),
                (16, Packing::Unpacked),
                (10, Packing::LsbPacked),
                (12, Packing::LsbPacked),
                (10, Packing::GigEPacked),
                (12, Packing::GigEPacked),
            ] {
                let f = RawFormat {
                    pattern,
                    bits,
                    packing,
                };
                if f.pfnc_code() == code {
                    return Ok(f);
                }
            }
        }
        Err(RawError::UnsupportedFormatCode(code))
    }

    /// Bits each sample occupies in the camera's buffer.
    pub fn bits_per_pixel(&self) -> usize {
        match (self.packing, self.bits) {
            (Packing::Unpacked, 8) => 8,
            (Packing::Unpacked, _) => 16,
            // GigE Vision packs 10-bit samples in pairs over 3 bytes too.
            (Packing::GigEPacked, _) => 12,
            (Packing::LsbPacked, bits) => bits as usize,
        }
    }

    /// Bytes of a `width × height` frame (a packed frame is one continuous stream).
    pub fn frame_bytes(&self, width: usize, height: usize) -> usize {
        (width * height * self.bits_per_pixel()).div_ceil(8)
    }

    /// The largest value a sample can take, `2^bits − 1`.
    pub fn max_value(&self) -> u16 {
        if self.bits >= 16 {
            u16::MAX
        } else {
            (1u16 << self.bits) - 1
        }
    }
}

/// An unpacked raw Bayer mosaic: one sample per photosite, row-major, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct RawMosaic {
    pub width: usize,
    pub height: usize,
    pub pattern: CfaPattern,
    /// Significant bits per sample.
    pub bits: u8,
    pub data: Vec<u16>,
}

impl RawMosaic {
    pub fn new(
        width: usize,
        height: usize,
        pattern: CfaPattern,
        bits: u8,
        data: Vec<u16>,
    ) -> Result<Self, RawError> {
        if data.len() != width * height {
            return Err(RawError::SizeMismatch {
                width,
                height,
                len: data.len(),
            });
        }
        Ok(Self {
            width,
            height,
            pattern,
            bits,
            data,
        })
    }

    /// Decodes a camera buffer of the given format.
    pub fn decode(
        format: RawFormat,
        width: usize,
        height: usize,
        bytes: &[u8],
    ) -> Result<Self, RawError> {
        let data = unpack(format, width, height, bytes)?;
        Ok(Self {
            width,
            height,
            pattern: format.pattern,
            bits: format.bits,
            data,
        })
    }

    #[inline]
    pub fn get(&self, x: usize, y: usize) -> u16 {
        self.data[y * self.width + x]
    }

    /// `2^bits − 1`.
    pub fn max_value(&self) -> u16 {
        if self.bits >= 16 {
            u16::MAX
        } else {
            (1u16 << self.bits) - 1
        }
    }
}

/// A floating-point Bayer mosaic (an HDR merge, before demosaicing).
#[derive(Clone, Debug, PartialEq)]
pub struct FloatMosaic {
    pub width: usize,
    pub height: usize,
    pub pattern: CfaPattern,
    pub data: Vec<f32>,
}

impl FloatMosaic {
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }
    #[inline]
    pub fn color_at(&self, x: usize, y: usize) -> usize {
        self.pattern.color_at(x, y)
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    #[test]
    fn pfnc_names_and_codes_round_trip() {
        // Codes from the GenICam PFNC / Aravis headers.
        let cases = [
            ("BayerGR8", 0x0108_0008),
            ("BayerRG8", 0x0108_0009),
            ("BayerGB8", 0x0108_000a),
            ("BayerBG8", 0x0108_000b),
            ("BayerRG10", 0x0110_000d),
            ("BayerBG12", 0x0110_0013),
            ("BayerRG16", 0x0110_002f),
            ("BayerBG10p", 0x010a_0052),
            ("BayerRG10p", 0x010a_0058),
            ("BayerGR12p", 0x010c_0057),
            ("BayerRG12p", 0x010c_0059),
            ("BayerRG10Packed", 0x010c_0027),
            ("BayerBG12Packed", 0x010c_002d),
        ];
        for (name, code) in cases {
            let f = RawFormat::from_pfnc_name(name).unwrap();
            assert_eq!(f.pfnc_name(), name);
            assert_eq!(f.pfnc_code(), code, "{name}");
            assert_eq!(RawFormat::from_pfnc_code(code).unwrap(), f);
        }
        assert!(RawFormat::from_pfnc_name("Mono8").is_err());
        assert!(RawFormat::from_pfnc_name("BayerRG14p").is_err());
        assert!(RawFormat::from_pfnc_name("BayerXX8").is_err());
        assert!(RawFormat::from_pfnc_code(0x0108_0001).is_err());
    }

    #[test]
    fn cfa_colors() {
        assert_eq!(CfaPattern::Rggb.color_at(0, 0), RED);
        assert_eq!(CfaPattern::Rggb.color_at(1, 1), BLUE);
        assert_eq!(CfaPattern::Bggr.color_at(2, 2), BLUE);
        assert_eq!(CfaPattern::Grbg.color_at(1, 0), RED);
        assert_eq!(CfaPattern::Gbrg.color_at(1, 0), BLUE);
        assert_eq!(CfaPattern::Gbrg.color_at(3, 1), GREEN);
    }
}
