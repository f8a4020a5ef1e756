//! Image codecs for bundles and materials, from and to bytes (no file system: the browser
//! calls these too).
//!
//! - OpenEXR through the `exr` crate: captures are RGB, half or float (`bundle.md`), read
//!   into `f32` exactly (half → float is exact); written as 32-bit float RGB with lossless
//!   ZIP compression, so a write/read round trip is bit-identical. Height maps are one
//!   float channel (written as `Y`; any single half/float channel is read).
//! - PNG through the `image` crate: masks are 8-bit gray, 255 = object, 0 = background.
//!
//! Decoders are given hostile bytes: they check the declared size against
//! [`MAX_IMAGE_DIM`] and [`MAX_IMAGE_PIXELS`] *before* allocating pixel storage, and every
//! failure is a [`CodecError`], never a panic.

use crate::image::{FloatImage, GrayImage, RgbImage};
use std::io::Cursor;

/// Largest width or height accepted for any image, in pixels.
pub const MAX_IMAGE_DIM: usize = 16_384;
/// Largest pixel count accepted for any image (64 Mpx: 768 MiB as float RGB).
pub const MAX_IMAGE_PIXELS: usize = 1 << 26;

/// Why an image could not be decoded or encoded. The caller adds the file name.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CodecError {
    /// Not an EXR file, truncated, or corrupt.
    #[error("not a readable EXR image: {0}")]
    Exr(String),
    /// An EXR whose channels are not the ones asked for.
    #[error("EXR has channels [{found}], expected {expected}")]
    ExrChannels { found: String, expected: String },
    /// Not a PNG file, truncated, or corrupt.
    #[error("not a readable PNG image: {0}")]
    Png(String),
    /// A PNG that is not 8-bit gray.
    #[error("PNG is {found}, expected 8-bit gray (L8)")]
    PngColor { found: String },
    /// Declared size beyond [`MAX_IMAGE_DIM`] / [`MAX_IMAGE_PIXELS`], or empty.
    #[error(
        "image size {width}×{height} is outside the accepted range (1 to {MAX_IMAGE_DIM} \
         pixels per side, at most {MAX_IMAGE_PIXELS} pixels)"
    )]
    BadSize { width: usize, height: usize },
}

/// Whether `width × height` is an acceptable image size.
pub fn size_ok(width: usize, height: usize) -> bool {
    width >= 1
        && height >= 1
        && width <= MAX_IMAGE_DIM
        && height <= MAX_IMAGE_DIM
        && width.saturating_mul(height) <= MAX_IMAGE_PIXELS
}

fn check_size(width: usize, height: usize) -> Result<(), CodecError> {
    if size_ok(width, height) {
        Ok(())
    } else {
        Err(CodecError::BadSize { width, height })
    }
}

fn exr_err(e: exr::error::Error) -> CodecError {
    CodecError::Exr(e.to_string())
}

/// Reads the header of an EXR and returns the first layer's size and its channels
/// (name, sample type), after checking the size limits.
/// Width, height and channels (name, sample type) of an EXR's first layer.
type ExrHeader = (
    usize,
    usize,
    Vec<(String, exr::meta::attribute::SampleType)>,
);

fn exr_header(bytes: &[u8]) -> Result<ExrHeader, CodecError> {
    let meta =
        exr::meta::MetaData::read_from_buffered(Cursor::new(bytes), false).map_err(exr_err)?;
    let header = meta
        .headers
        .first()
        .ok_or_else(|| CodecError::Exr("no layer".into()))?;
    if header.deep {
        return Err(CodecError::Exr("deep data is not supported".into()));
    }
    let (w, h) = (header.layer_size.width(), header.layer_size.height());
    check_size(w, h)?;
    let channels = header
        .channels
        .list
        .iter()
        .map(|c| (c.name.to_string(), c.sample_type))
        .collect();
    Ok((w, h, channels))
}

/// The size of an EXR's first layer, from its header alone (nothing decoded), after
/// checking the size limits: lets a reader compare it with what it expects before
/// allocating pixels.
pub fn exr_size(bytes: &[u8]) -> Result<(usize, usize), CodecError> {
    exr_header(bytes).map(|(w, h, _)| (w, h))
}

fn channel_list(channels: &[(String, exr::meta::attribute::SampleType)]) -> String {
    channels
        .iter()
        .map(|(n, t)| format!("{n}:{t:?}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Reads the first layer of an EXR with all its channels as flat sample vectors.
fn exr_flat_layer(
    bytes: &[u8],
) -> Result<exr::image::Layer<exr::image::AnyChannels<exr::image::FlatSamples>>, CodecError> {
    use exr::prelude::*;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_buffered(Cursor::new(bytes))
        .map_err(exr_err)?;
    Ok(image.layer_data)
}

/// The samples of one channel as `f32`, checking the count.
fn flat_to_f32(samples: &exr::image::FlatSamples, n: usize) -> Result<Vec<f32>, CodecError> {
    use exr::image::FlatSamples;
    let v: Vec<f32> = match samples {
        FlatSamples::F16(v) => v.iter().map(|x| x.to_f32()).collect(),
        FlatSamples::F32(v) => v.clone(),
        FlatSamples::U32(_) => {
            return Err(CodecError::Exr(
                "unsigned integer samples are not radiance".into(),
            ))
        }
    };
    if v.len() != n {
        return Err(CodecError::Exr(format!(
            "channel holds {} samples, expected {n}",
            v.len()
        )));
    }
    Ok(v)
}

fn is_float(t: exr::meta::attribute::SampleType) -> bool {
    matches!(
        t,
        exr::meta::attribute::SampleType::F16 | exr::meta::attribute::SampleType::F32
    )
}

/// Decodes an RGB EXR (channels `R`, `G`, `B`, each half or float; other channels such
/// as `A` are ignored) of the first layer.
pub fn decode_exr_rgb(bytes: &[u8]) -> Result<RgbImage, CodecError> {
    let (w, h, channels) = exr_header(bytes)?;
    let has = |name: &str| channels.iter().any(|(n, t)| n == name && is_float(*t));
    if !(has("R") && has("G") && has("B")) {
        return Err(CodecError::ExrChannels {
            found: channel_list(&channels),
            expected: "R, G, B as half or float".into(),
        });
    }
    let layer = exr_flat_layer(bytes)?;
    if (layer.size.width(), layer.size.height()) != (w, h) {
        return Err(CodecError::Exr("layer size differs from its header".into()));
    }
    let n = w * h;
    let find = |name: &str| -> Result<Vec<f32>, CodecError> {
        let ch = layer
            .channel_data
            .list
            .iter()
            .find(|c| c.name.to_string() == name)
            .ok_or_else(|| CodecError::Exr(format!("channel {name} missing from the data")))?;
        flat_to_f32(&ch.sample_data, n)
    };
    let (r, g, b) = (find("R")?, find("G")?, find("B")?);
    let data = (0..n).map(|i| [r[i], g[i], b[i]]).collect();
    Ok(RgbImage {
        width: w,
        height: h,
        data,
    })
}

/// Decodes a one-channel EXR (any channel name, half or float), e.g. a height map.
pub fn decode_exr_gray(bytes: &[u8]) -> Result<FloatImage, CodecError> {
    let (w, h, channels) = exr_header(bytes)?;
    if channels.len() != 1 || !is_float(channels[0].1) {
        return Err(CodecError::ExrChannels {
            found: channel_list(&channels),
            expected: "exactly one half or float channel".into(),
        });
    }
    let layer = exr_flat_layer(bytes)?;
    if (layer.size.width(), layer.size.height()) != (w, h) {
        return Err(CodecError::Exr("layer size differs from its header".into()));
    }
    let ch = layer
        .channel_data
        .list
        .first()
        .ok_or_else(|| CodecError::Exr("no channel in the data".into()))?;
    let data = flat_to_f32(&ch.sample_data, w * h)?;
    Ok(FloatImage {
        width: w,
        height: h,
        data,
    })
}

fn exr_write(
    image: exr::image::Image<exr::image::Layer<exr::image::AnyChannels<exr::image::FlatSamples>>>,
) -> Result<Vec<u8>, CodecError> {
    use exr::prelude::*;
    let mut out = Cursor::new(Vec::new());
    image
        .write()
        .non_parallel()
        .to_buffered(&mut out)
        .map_err(exr_err)?;
    Ok(out.into_inner())
}

fn exr_layer(
    width: usize,
    height: usize,
    channels: Vec<(&str, Vec<f32>)>,
) -> exr::image::Layer<exr::image::AnyChannels<exr::image::FlatSamples>> {
    use exr::prelude::*;
    let list: SmallVec<[AnyChannel<FlatSamples>; 4]> = channels
        .into_iter()
        .map(|(name, v)| AnyChannel::new(name, FlatSamples::F32(v)))
        .collect();
    Layer::new(
        (width, height),
        LayerAttributes::default(),
        // ZIP16 is lossless: f32 samples come back bit-identical.
        Encoding::SMALL_LOSSLESS,
        AnyChannels::sort(list),
    )
}

/// Encodes an RGB image as 32-bit float EXR (channels `R`, `G`, `B`, ZIP compression).
pub fn encode_exr_rgb(image: &RgbImage) -> Result<Vec<u8>, CodecError> {
    check_size(image.width, image.height)?;
    if image.data.len() != image.width * image.height {
        return Err(CodecError::Exr(format!(
            "image holds {} pixels, expected {}×{}",
            image.data.len(),
            image.width,
            image.height
        )));
    }
    let plane = |c: usize| image.data.iter().map(|p| p[c]).collect::<Vec<f32>>();
    let layer = exr_layer(
        image.width,
        image.height,
        vec![("R", plane(0)), ("G", plane(1)), ("B", plane(2))],
    );
    exr_write(exr::image::Image::from_layer(layer))
}

/// Encodes a one-channel float image as EXR (channel `Y`, 32-bit float, ZIP compression).
pub fn encode_exr_gray(image: &FloatImage) -> Result<Vec<u8>, CodecError> {
    check_size(image.width, image.height)?;
    if image.data.len() != image.width * image.height {
        return Err(CodecError::Exr(format!(
            "image holds {} pixels, expected {}×{}",
            image.data.len(),
            image.width,
            image.height
        )));
    }
    let layer = exr_layer(image.width, image.height, vec![("Y", image.data.clone())]);
    exr_write(exr::image::Image::from_layer(layer))
}

/// Decodes an 8-bit gray PNG (a mask). Any other colour type or bit depth is refused.
pub fn decode_png_gray8(bytes: &[u8]) -> Result<GrayImage, CodecError> {
    use image::ImageDecoder;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_IMAGE_DIM as u32);
    limits.max_image_height = Some(MAX_IMAGE_DIM as u32);
    limits.max_alloc = Some(2 * MAX_IMAGE_PIXELS as u64);
    let png_err = |e: image::ImageError| match e {
        image::ImageError::Limits(_) => CodecError::Png(format!(
            "larger than the limit of {MAX_IMAGE_DIM} pixels per side"
        )),
        e => CodecError::Png(e.to_string()),
    };
    let decoder =
        image::codecs::png::PngDecoder::with_limits(Cursor::new(bytes), limits).map_err(png_err)?;
    let (w, h) = decoder.dimensions();
    let (w, h) = (w as usize, h as usize);
    check_size(w, h)?;
    if decoder.color_type() != image::ColorType::L8 {
        return Err(CodecError::PngColor {
            found: format!("{:?}", decoder.original_color_type()),
        });
    }
    let mut data = vec![0u8; w * h];
    decoder.read_image(&mut data).map_err(png_err)?;
    Ok(GrayImage {
        width: w,
        height: h,
        data,
    })
}

/// Encodes an 8-bit gray image as PNG.
pub fn encode_png_gray8(image: &GrayImage) -> Result<Vec<u8>, CodecError> {
    encode_png(
        image.width,
        image.height,
        &image.data,
        image::ExtendedColorType::L8,
    )
}

/// Encodes 8-bit sRGB pixels (`width × height × 3` bytes, row-major) as PNG, e.g. a
/// tone-mapped contact sheet.
pub fn encode_png_rgb8(width: usize, height: usize, rgb: &[u8]) -> Result<Vec<u8>, CodecError> {
    encode_png(width, height, rgb, image::ExtendedColorType::Rgb8)
}

/// Encodes 8-bit gray-with-alpha pixels (`width × height × 2` bytes, row-major) as PNG,
/// e.g. a glTF texture read from its alpha channel.
pub fn encode_png_gray_alpha8(
    width: usize,
    height: usize,
    la: &[u8],
) -> Result<Vec<u8>, CodecError> {
    encode_png(width, height, la, image::ExtendedColorType::La8)
}

fn encode_png(
    width: usize,
    height: usize,
    data: &[u8],
    color: image::ExtendedColorType,
) -> Result<Vec<u8>, CodecError> {
    use image::ImageEncoder;
    check_size(width, height)?;
    let channels = usize::from(color.channel_count());
    if data.len() != width * height * channels {
        return Err(CodecError::Png(format!(
            "buffer holds {} bytes, expected {width}×{height}×{channels}",
            data.len()
        )));
    }
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(data, width as u32, height as u32, color)
        .map_err(|e| CodecError::Png(e.to_string()))?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp_rgb(w: usize, h: usize) -> RgbImage {
        let mut im = RgbImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let v = (x + 10 * y) as f32;
                im.set(x, y, [v * 0.1, v * 1e-7 + 3.0, 1.0 / (1.0 + v)]);
            }
        }
        im
    }

    #[test]
    fn exr_rgb_round_trip_is_bit_identical() -> Result<(), CodecError> {
        let im = ramp_rgb(8, 6);
        let back = decode_exr_rgb(&encode_exr_rgb(&im)?)?;
        assert_eq!(back.width, 8);
        assert_eq!(back.height, 6);
        for (a, b) in im.data.iter().zip(&back.data) {
            for c in 0..3 {
                assert_eq!(a[c].to_bits(), b[c].to_bits());
            }
        }
        Ok(())
    }

    #[test]
    fn exr_gray_round_trip_is_bit_identical() -> Result<(), CodecError> {
        let mut im = FloatImage::new(5, 7);
        for (i, v) in im.data.iter_mut().enumerate() {
            *v = (i as f32).sin() * 3.7;
        }
        let back = decode_exr_gray(&encode_exr_gray(&im)?)?;
        assert_eq!(back, im);
        Ok(())
    }

    #[test]
    fn exr_half_rgb_is_read() -> Result<(), Box<dyn std::error::Error>> {
        use exr::prelude::*;
        let (w, h) = (4usize, 3usize);
        let vals: Vec<f16> = (0..w * h).map(|i| f16::from_f32(i as f32 * 0.25)).collect();
        let ch = |n: &str| AnyChannel::new(n, FlatSamples::F16(vals.clone()));
        let list: SmallVec<[AnyChannel<FlatSamples>; 4]> =
            [ch("R"), ch("G"), ch("B"), ch("A")].into_iter().collect();
        let layer = Layer::new(
            (w, h),
            LayerAttributes::default(),
            Encoding::FAST_LOSSLESS,
            AnyChannels::sort(list),
        );
        let mut out = Cursor::new(Vec::new());
        Image::from_layer(layer)
            .write()
            .non_parallel()
            .to_buffered(&mut out)?;
        let im = decode_exr_rgb(out.get_ref())?;
        assert_eq!((im.width, im.height), (w, h));
        assert_eq!(im.get(3, 2), [2.75; 3]);
        Ok(())
    }

    #[test]
    fn exr_without_rgb_is_refused() -> Result<(), CodecError> {
        let bytes = encode_exr_gray(&FloatImage::new(3, 3))?;
        let e = decode_exr_rgb(&bytes);
        assert!(matches!(e, Err(CodecError::ExrChannels { .. })), "{e:?}");
        let rgb = encode_exr_rgb(&RgbImage::new(3, 3))?;
        let e = decode_exr_gray(&rgb);
        assert!(matches!(e, Err(CodecError::ExrChannels { .. })), "{e:?}");
        Ok(())
    }

    #[test]
    fn truncated_and_garbage_exr_are_errors() -> Result<(), CodecError> {
        let bytes = encode_exr_rgb(&ramp_rgb(8, 6))?;
        for cut in [0, 3, 20, bytes.len() / 2, bytes.len() - 1] {
            let e = decode_exr_rgb(&bytes[..cut]);
            assert!(matches!(e, Err(CodecError::Exr(_))), "cut {cut}: {e:?}");
        }
        assert!(matches!(
            decode_exr_rgb(b"this is not an exr file at all"),
            Err(CodecError::Exr(_))
        ));
        Ok(())
    }

    #[test]
    fn png_gray_round_trip() -> Result<(), CodecError> {
        let mut m = GrayImage::new(9, 4);
        for (i, v) in m.data.iter_mut().enumerate() {
            *v = (i * 37 % 256) as u8;
        }
        assert_eq!(decode_png_gray8(&encode_png_gray8(&m)?)?, m);
        Ok(())
    }

    #[test]
    fn png_rgb_is_not_a_mask() -> Result<(), CodecError> {
        let bytes = encode_png_rgb8(2, 2, &[0u8; 12])?;
        let e = decode_png_gray8(&bytes);
        assert!(matches!(e, Err(CodecError::PngColor { .. })), "{e:?}");
        let mut noisy = GrayImage::new(16, 16);
        for (i, v) in noisy.data.iter_mut().enumerate() {
            *v = (i * 7919 % 251) as u8;
        }
        let gray = encode_png_gray8(&noisy)?;
        for cut in [0, 8, 30, gray.len() / 2] {
            let e = decode_png_gray8(&gray[..cut]);
            assert!(matches!(e, Err(CodecError::Png(_))), "cut {cut}: {e:?}");
        }
        Ok(())
    }

    #[test]
    fn oversized_images_are_refused_before_decoding() -> Result<(), Box<dyn std::error::Error>> {
        use exr::prelude::*;
        // A 1-pixel-high strip wider than the limit is cheap to make and must be refused.
        let w = MAX_IMAGE_DIM + 1;
        let strip = FloatImage {
            width: w,
            height: 1,
            data: vec![0.0; w],
        };
        assert!(matches!(
            encode_exr_gray(&strip),
            Err(CodecError::BadSize { .. })
        ));
        let layer = exr_layer(w, 1, vec![("Y", vec![0.0; w])]);
        let mut out = Cursor::new(Vec::new());
        Image::from_layer(layer)
            .write()
            .non_parallel()
            .to_buffered(&mut out)?;
        let e = decode_exr_gray(out.get_ref());
        assert!(matches!(e, Err(CodecError::BadSize { .. })), "{e:?}");
        Ok(())
    }
}
