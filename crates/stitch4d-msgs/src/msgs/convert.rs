//! Owns pixel conversion between `sensor_msgs` images and [`ImageF32`]: decoding
//! `Image` (rgb8, bgr8, rgba8, bgra8, mono8, 32FC1) and `CompressedImage` (png, jpeg via the
//! `image` crate), and encoding RGB / depth / mask images for bags.
//!
//! Values: 8-bit samples map to [0, 1] (v / 255); 32FC1 keeps its float value (depth in m).
//! Every size field is validated before any pixel is touched: `step ≥ width × bytes per
//! pixel` (row padding allowed) and `data.len() == step × height`.

use super::sensor_msgs::{CompressedImage, Image};
use super::std_msgs::Header;
use crate::img::ImageF32;

/// Errors from turning an image message into pixels. The bag layer adds topic and index.
#[derive(Debug, thiserror::Error)]
pub enum ImageDecodeError {
    /// Occurs for encodings other than rgb8, bgr8, rgba8, bgra8, mono8, 32FC1.
    #[error(
        "unsupported image encoding {0:?} (supported: rgb8, bgr8, rgba8, bgra8, mono8, 32FC1)"
    )]
    UnsupportedEncoding(String),
    /// Occurs when step, width, height and data length disagree.
    #[error("image size mismatch: {0}")]
    SizeMismatch(String),
    /// Occurs when a compressed image's format is neither png nor jpeg.
    #[error("unsupported compressed image format {0:?} (supported: png, jpeg)")]
    UnsupportedFormat(String),
    /// Occurs when the png/jpeg bytes do not decode.
    #[error("cannot decode {format} image: {source}")]
    Codec {
        format: String,
        source: image::ImageError,
    },
    /// Occurs when an image is empty or larger than the input limits (`crate::limits`);
    /// checked before any pixel buffer is allocated.
    #[error("{0}")]
    Size(String),
    /// Occurs when compressed data ends before its format's end marker (a cut file: the
    /// decoders would fill the missing part silently).
    #[error("{format} image is truncated: {detail}")]
    Truncated { format: String, detail: String },
    /// Occurs when an image has a channel count the requested conversion cannot use.
    #[error("expected a {expected}-channel image, got {got} channels")]
    Channels { expected: usize, got: usize },
}

/// Bytes per pixel and channel count of a supported raw encoding.
fn layout(encoding: &str) -> Option<(usize, usize)> {
    Some(match encoding {
        "rgb8" | "bgr8" => (3, 3),
        "rgba8" | "bgra8" => (4, 4),
        "mono8" | "8UC1" => (1, 1),
        "32FC1" => (4, 1),
        _ => return None,
    })
}

/// Decodes a raw image to floats with the encoding's own channels, in RGB(A) order
/// (bgr8/bgra8 are swapped to RGB).
pub fn image_to_f32(msg: &Image) -> Result<ImageF32, ImageDecodeError> {
    let (bpp, ch) = layout(&msg.encoding)
        .ok_or_else(|| ImageDecodeError::UnsupportedEncoding(msg.encoding.clone()))?;
    crate::limits::get()
        .check_image(u64::from(msg.width), u64::from(msg.height))
        .map_err(ImageDecodeError::Size)?;
    let (w, h, step) = (msg.width as usize, msg.height as usize, msg.step as usize);
    let row = w
        .checked_mul(bpp)
        .ok_or_else(|| ImageDecodeError::SizeMismatch(format!("width {w} too large")))?;
    if step < row {
        return Err(ImageDecodeError::SizeMismatch(format!(
            "step {step} < width {w} x {bpp} bytes per pixel ({})",
            msg.encoding
        )));
    }
    let expected = step
        .checked_mul(h)
        .ok_or_else(|| ImageDecodeError::SizeMismatch(format!("step {step} x height {h}")))?;
    if msg.data.len() != expected {
        return Err(ImageDecodeError::SizeMismatch(format!(
            "data has {} bytes, step {step} x height {h} = {expected}",
            msg.data.len()
        )));
    }
    let mut out = Vec::with_capacity(w * h * ch);
    let swap = msg.encoding.starts_with("bgr");
    let big = msg.is_bigendian != 0;
    for y in 0..h {
        let r = &msg.data[y * step..y * step + row];
        match msg.encoding.as_str() {
            "32FC1" => out.extend(r.chunks_exact(4).map(|b| {
                let b = [b[0], b[1], b[2], b[3]];
                if big {
                    f32::from_be_bytes(b)
                } else {
                    f32::from_le_bytes(b)
                }
            })),
            _ if swap => {
                for px in r.chunks_exact(bpp) {
                    out.extend([px[2], px[1], px[0]].iter().map(|&v| v as f32 / 255.0));
                    if bpp == 4 {
                        out.push(px[3] as f32 / 255.0);
                    }
                }
            }
            _ => out.extend(r.iter().map(|&v| v as f32 / 255.0)),
        }
    }
    Ok(ImageF32 {
        width: w,
        height: h,
        channels: ch,
        data: out,
    })
}

/// Decodes a raw colour or grey image to 3-channel RGB (grey replicated, alpha dropped);
/// 32FC1 is rejected as it is not a colour image.
pub fn image_to_rgb(msg: &Image) -> Result<ImageF32, ImageDecodeError> {
    if msg.encoding == "32FC1" {
        return Err(ImageDecodeError::UnsupportedEncoding(format!(
            "{} (not a colour image)",
            msg.encoding
        )));
    }
    Ok(to_rgb(image_to_f32(msg)?))
}

fn to_rgb(img: ImageF32) -> ImageF32 {
    match img.channels {
        3 => img,
        c => {
            let data = img
                .data
                .chunks_exact(c)
                .flat_map(|p| {
                    if c == 1 {
                        [p[0]; 3]
                    } else {
                        [p[0], p[1], p[2]]
                    }
                })
                .collect();
            ImageF32 {
                width: img.width,
                height: img.height,
                channels: 3,
                data,
            }
        }
    }
}

/// The codec named by a CompressedImage `format` (`png`, `jpeg`, `rgb8; jpeg compressed bgr8`).
fn codec_of(format: &str) -> Option<image::ImageFormat> {
    let f = format.to_ascii_lowercase();
    // The codec is named after the `;` in image_transport's "<enc>; <codec> compressed <enc>".
    let tail = f.rsplit(';').next().unwrap_or(&f);
    if tail.contains("png") {
        Some(image::ImageFormat::Png)
    } else if tail.contains("jpeg") || tail.contains("jpg") {
        Some(image::ImageFormat::Jpeg)
    } else {
        None
    }
}

/// Decodes a png/jpeg CompressedImage to 3-channel RGB in [0, 1].
pub fn compressed_to_rgb(msg: &CompressedImage) -> Result<ImageF32, ImageDecodeError> {
    let (fmt, (w, h)) = compressed_header(msg)?;
    let codec = |source| ImageDecodeError::Codec {
        format: msg.format.clone(),
        source,
    };
    // The header's size is checked before decoding: a few bytes of PNG can declare
    // gigapixels. The decoder's own limits back this up (allocation capped).
    let limits = crate::limits::get();
    let reader = || image::ImageReader::with_format(std::io::Cursor::new(&msg.data), fmt);
    limits
        .check_image(u64::from(w), u64::from(h))
        .map_err(ImageDecodeError::Size)?;
    let mut decoder_limits = image::Limits::default();
    decoder_limits.max_image_width = Some(limits.max_image_width);
    decoder_limits.max_image_height = Some(limits.max_image_height);
    decoder_limits.max_alloc = Some(limits.max_image_pixels.saturating_mul(4));
    let mut decoder = reader();
    decoder.limits(decoder_limits);
    let img = decoder.decode().map_err(codec)?;
    let rgb = img.to_rgb8();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    Ok(ImageF32 {
        width: w,
        height: h,
        channels: 3,
        data: rgb.as_raw().iter().map(|&v| v as f32 / 255.0).collect(),
    })
}

/// A compressed image's (width, height) from its header alone, without decoding any
/// pixel: the cheap checks (the stream's size, the limits) come before the decode.
pub fn compressed_dimensions(msg: &CompressedImage) -> Result<(usize, usize), ImageDecodeError> {
    compressed_header(msg).map(|(_, (w, h))| (w as usize, h as usize))
}

/// The format and header size of `msg`, after checking that its data is whole: a PNG ends
/// with its IEND chunk, a JPEG with its end-of-image marker (`FF D9`, padding after it
/// allowed). The decoders accept a cut file and fill the rest, so the check is ours.
fn compressed_header(
    msg: &CompressedImage,
) -> Result<(image::ImageFormat, (u32, u32)), ImageDecodeError> {
    let fmt = codec_of(&msg.format)
        .ok_or_else(|| ImageDecodeError::UnsupportedFormat(msg.format.clone()))?;
    let truncated = |detail: &str| ImageDecodeError::Truncated {
        format: msg.format.clone(),
        detail: format!("{detail} ({} bytes)", msg.data.len()),
    };
    let d = &msg.data;
    match fmt {
        image::ImageFormat::Png => {
            // the IEND chunk: length 0, type, CRC of the type
            const IEND: [u8; 12] = [0, 0, 0, 0, b'I', b'E', b'N', b'D', 0xAE, 0x42, 0x60, 0x82];
            if !d.ends_with(&IEND) {
                return Err(truncated("no IEND chunk at the end"));
            }
        }
        _ => {
            let end = d.iter().rposition(|&b| b != 0x00 && b != 0xFF);
            let whole = match end {
                // the last non-padding byte is the marker's D9, preceded by FF
                Some(i) => i >= 1 && d[i] == 0xD9 && d[i - 1] == 0xFF,
                None => false,
            };
            if !whole {
                return Err(truncated("no end-of-image marker (FF D9) at the end"));
            }
        }
    }
    let dims = image::ImageReader::with_format(std::io::Cursor::new(d), fmt)
        .into_dimensions()
        .map_err(|source| ImageDecodeError::Codec {
            format: msg.format.clone(),
            source,
        })?;
    Ok((fmt, dims))
}

/// An rgb8 `Image` from a 3-channel image (values clamped to [0, 1], rounded).
pub fn rgb8_image(header: Header, img: &ImageF32) -> Result<Image, ImageDecodeError> {
    if img.channels != 3 {
        return Err(ImageDecodeError::Channels {
            expected: 3,
            got: img.channels,
        });
    }
    Ok(Image {
        header,
        height: img.height as u32,
        width: img.width as u32,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: (img.width * 3) as u32,
        data: img.to_u8(),
    })
}

/// JPEG quality when a request leaves it to the node (`jpeg_quality` 0).
pub const DEFAULT_JPEG_QUALITY: u8 = 90;

/// An rgb8 `Image` compressed as a `CompressedImage` (image_transport's `compressed`
/// layout: `format` names the codec as `rgb8; jpeg compressed rgb8` /
/// `rgb8; png compressed rgb8`, the header is the image's). `codec` is `jpeg` or `png`;
/// `quality` 1–100 applies to JPEG only (0: [`DEFAULT_JPEG_QUALITY`]).
pub fn compress_rgb8(
    img: &Image,
    codec: &str,
    quality: u8,
) -> Result<CompressedImage, ImageDecodeError> {
    use image::ImageEncoder;
    if img.encoding != "rgb8" {
        return Err(ImageDecodeError::UnsupportedEncoding(img.encoding.clone()));
    }
    let (w, h) = (img.width, img.height);
    let row = w as usize * 3;
    if img.step as usize != row || img.data.len() != row * h as usize {
        return Err(ImageDecodeError::SizeMismatch(format!(
            "rgb8 {w}x{h} with step {} and {} bytes",
            img.step,
            img.data.len()
        )));
    }
    let err = |source| ImageDecodeError::Codec {
        format: codec.to_string(),
        source,
    };
    let mut data = Vec::new();
    match codec {
        "jpeg" => {
            let q = if quality == 0 {
                DEFAULT_JPEG_QUALITY
            } else {
                quality.min(100)
            };
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut data, q)
                .write_image(&img.data, w, h, image::ExtendedColorType::Rgb8)
                .map_err(err)?
        }
        "png" => image::codecs::png::PngEncoder::new(&mut data)
            .write_image(&img.data, w, h, image::ExtendedColorType::Rgb8)
            .map_err(err)?,
        other => return Err(ImageDecodeError::UnsupportedFormat(other.to_string())),
    }
    Ok(CompressedImage {
        header: img.header.clone(),
        format: format!("rgb8; {codec} compressed rgb8"),
        data,
    })
}

/// A little-endian 32FC1 `Image` from a 1-channel float image (e.g. range in metres).
pub fn float_image(header: Header, img: &ImageF32) -> Result<Image, ImageDecodeError> {
    if img.channels != 1 {
        return Err(ImageDecodeError::Channels {
            expected: 1,
            got: img.channels,
        });
    }
    Ok(Image {
        header,
        height: img.height as u32,
        width: img.width as u32,
        encoding: "32FC1".into(),
        is_bigendian: 0,
        step: (img.width * 4) as u32,
        data: bytemuck::cast_slice::<f32, u8>(&img.data).to_vec(),
    })
}

/// A mono8 `Image` mask: samples > 0.5 become 255, others 0.
pub fn mask_image(header: Header, mask: &ImageF32) -> Result<Image, ImageDecodeError> {
    if mask.channels != 1 {
        return Err(ImageDecodeError::Channels {
            expected: 1,
            got: mask.channels,
        });
    }
    Ok(Image {
        header,
        height: mask.height as u32,
        width: mask.width as u32,
        encoding: "mono8".into(),
        is_bigendian: 0,
        step: mask.width as u32,
        data: mask
            .data
            .iter()
            .map(|&v| if v > 0.5 { 255 } else { 0 })
            .collect(),
    })
}

/// A png `CompressedImage` from a 3-channel image (lossless).
pub fn png_compressed(header: Header, img: &ImageF32) -> Result<CompressedImage, ImageDecodeError> {
    if img.channels != 3 {
        return Err(ImageDecodeError::Channels {
            expected: 3,
            got: img.channels,
        });
    }
    let mut data = Vec::new();
    let enc = image::codecs::png::PngEncoder::new(&mut data);
    image::ImageEncoder::write_image(
        enc,
        &img.to_u8(),
        img.width as u32,
        img.height as u32,
        image::ExtendedColorType::Rgb8,
    )
    .map_err(|source| ImageDecodeError::Codec {
        format: "png".into(),
        source,
    })?;
    Ok(CompressedImage {
        header,
        format: "rgb8; png compressed rgb8".into(),
        data,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img(encoding: &str, w: u32, h: u32, step: u32, data: Vec<u8>) -> Image {
        Image {
            header: Header::default(),
            height: h,
            width: w,
            encoding: encoding.into(),
            is_bigendian: 0,
            step,
            data,
        }
    }

    #[test]
    fn rgb_bgr_mono_with_row_padding() {
        // 2x2 rgb8, step 8 (2 bytes padding per row).
        let d = vec![
            10, 20, 30, 40, 50, 60, 0, 0, 70, 80, 90, 100, 110, 120, 0, 0,
        ];
        let a = image_to_f32(&img("rgb8", 2, 2, 8, d.clone())).unwrap();
        assert_eq!(a.channels, 3);
        assert_eq!(a.get(1, 1, 2), 120.0 / 255.0);
        let b = image_to_f32(&img("bgr8", 2, 2, 8, d)).unwrap();
        assert_eq!(b.get(0, 0, 0), 30.0 / 255.0);
        assert_eq!(b.get(0, 0, 2), 10.0 / 255.0);
        let m = image_to_rgb(&img("mono8", 2, 1, 2, vec![0, 255])).unwrap();
        assert_eq!(m.channels, 3);
        assert_eq!(m.pixel(1, 0), &[1.0, 1.0, 1.0]);
    }

    /// Four-channel cameras: bgra8 is swapped to RGB like bgr8 and keeps its alpha last;
    /// rgba8 is kept; `image_to_rgb` drops the alpha of both, and padding is skipped.
    #[test]
    fn four_channel_encodings_keep_rgb_order_and_drop_alpha() {
        // 2x1, step 12 (4 bytes of padding): pixels (b, g, r, a) = (1, 2, 3, 4), (5, 6, 7, 8)
        let d = vec![1, 2, 3, 4, 5, 6, 7, 8, 0xee, 0xee, 0xee, 0xee];
        let f = |v: u8| v as f32 / 255.0;
        let bgra = image_to_f32(&img("bgra8", 2, 1, 12, d.clone())).unwrap();
        assert_eq!(bgra.channels, 4);
        assert_eq!(bgra.data, [3, 2, 1, 4, 7, 6, 5, 8].map(f).to_vec());
        let rgba = image_to_f32(&img("rgba8", 2, 1, 12, d.clone())).unwrap();
        assert_eq!(rgba.data, [1, 2, 3, 4, 5, 6, 7, 8].map(f).to_vec());
        let rgb = image_to_rgb(&img("bgra8", 2, 1, 12, d.clone())).unwrap();
        assert_eq!(rgb.channels, 3);
        assert_eq!(rgb.data, [3, 2, 1, 7, 6, 5].map(f).to_vec());
        let rgb = image_to_rgb(&img("rgba8", 2, 1, 12, d)).unwrap();
        assert_eq!(rgb.data, [1, 2, 3, 5, 6, 7].map(f).to_vec());
    }

    /// A render compressed and decoded again: PNG gives the pixels back exactly, JPEG at
    /// quality 95 within a few levels (PSNR > 35 dB on a smooth image) and smaller; the
    /// format names the codec as image_transport does, and what cannot be compressed is
    /// refused by name.
    #[test]
    fn compressed_renders_decode_to_the_raw_pixels() {
        let (w, h) = (40usize, 24usize);
        let mut f = ImageF32::new(w, h, 3);
        for y in 0..h {
            for x in 0..w {
                f.set(x, y, 0, x as f32 / w as f32);
                f.set(x, y, 1, y as f32 / h as f32);
                f.set(x, y, 2, 0.5);
            }
        }
        let raw = rgb8_image(Header::default(), &f).unwrap();
        let png = compress_rgb8(&raw, "png", 0).unwrap();
        assert_eq!(png.format, "rgb8; png compressed rgb8");
        let back = compressed_to_rgb(&png).unwrap();
        assert_eq!(back.to_u8(), raw.data);
        let jpg = compress_rgb8(&raw, "jpeg", 95).unwrap();
        assert_eq!(codec_of(&jpg.format), Some(image::ImageFormat::Jpeg));
        assert!(jpg.data.len() < raw.data.len());
        let back = compressed_to_rgb(&jpg).unwrap();
        let p = stitch4d_core::metrics::psnr(&back, &image_to_rgb(&raw).unwrap()).unwrap();
        assert!(p > 35.0, "jpeg at 95: {p:.1} dB");
        assert!(matches!(
            compress_rgb8(&raw, "webp", 0),
            Err(ImageDecodeError::UnsupportedFormat(_))
        ));
        let mut bgr = raw.clone();
        bgr.encoding = "bgr8".into();
        assert!(compress_rgb8(&bgr, "png", 0).is_err());
        bgr.encoding = "rgb8".into();
        bgr.data.pop();
        assert!(matches!(
            compress_rgb8(&bgr, "png", 0),
            Err(ImageDecodeError::SizeMismatch(_))
        ));
    }

    #[test]
    fn float_big_and_little_endian() {
        let mut le = img("32FC1", 1, 1, 4, 2.5f32.to_le_bytes().to_vec());
        assert_eq!(image_to_f32(&le).unwrap().data, vec![2.5]);
        le.is_bigendian = 1;
        le.data = 2.5f32.to_be_bytes().to_vec();
        assert_eq!(image_to_f32(&le).unwrap().data, vec![2.5]);
        let depth = ImageF32::from_vec(2, 1, 1, vec![1.5, 30.0]).unwrap();
        let back = image_to_f32(&float_image(Header::default(), &depth).unwrap()).unwrap();
        assert_eq!(back, depth);
    }

    #[test]
    fn errors_for_bad_encoding_and_sizes() {
        let e = image_to_f32(&img("yuv422", 2, 2, 4, vec![0; 8])).unwrap_err();
        assert!(e.to_string().contains("yuv422"), "{e}");
        let e = image_to_f32(&img("rgb8", 2, 2, 5, vec![0; 10])).unwrap_err();
        assert!(e.to_string().contains("step 5 < width 2"), "{e}");
        let e = image_to_f32(&img("rgb8", 2, 2, 6, vec![0; 11])).unwrap_err();
        assert!(e.to_string().contains("data has 11 bytes"), "{e}");
        // sizes are checked against the input limits before any arithmetic on them
        let e = image_to_f32(&img("rgb8", u32::MAX, u32::MAX, u32::MAX, vec![])).unwrap_err();
        assert!(matches!(e, ImageDecodeError::Size(_)), "{e}");
        let e = image_to_f32(&img("rgb8", 0, 0, 0, vec![])).unwrap_err();
        assert!(e.to_string().contains("image is 0x0"), "{e}");
    }

    fn encoded(format: image::ImageFormat, w: u32, h: u32) -> Vec<u8> {
        let mut out = Vec::new();
        image::RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 9) as u8, (y * 5) as u8, 7]))
            .write_to(&mut std::io::Cursor::new(&mut out), format)
            .unwrap();
        out
    }

    #[test]
    fn cut_files_are_refused_before_decoding_and_whole_ones_pass() {
        for (fmt, name) in [
            (image::ImageFormat::Jpeg, "jpeg"),
            (image::ImageFormat::Png, "png"),
        ] {
            let data = encoded(fmt, 64, 32);
            let msg = |data: Vec<u8>| CompressedImage {
                header: Header::default(),
                format: name.into(),
                data,
            };
            assert_eq!(compressed_dimensions(&msg(data.clone())).unwrap(), (64, 32));
            assert_eq!(compressed_to_rgb(&msg(data.clone())).unwrap().width, 64);
            // the first half of a valid file (its header intact): refused by name
            let half = data[..data.len() / 2].to_vec();
            let e = compressed_to_rgb(&msg(half.clone())).unwrap_err();
            assert!(
                matches!(e, ImageDecodeError::Truncated { .. })
                    && e.to_string().contains("truncated"),
                "{name}: {e}"
            );
            assert!(compressed_dimensions(&msg(half)).is_err());
        }
        // padding after a JPEG's end-of-image marker is allowed
        let mut padded = encoded(image::ImageFormat::Jpeg, 16, 8);
        padded.extend_from_slice(&[0, 0, 0xFF]);
        let msg = CompressedImage {
            header: Header::default(),
            format: "jpeg".into(),
            data: padded,
        };
        assert!(compressed_to_rgb(&msg).is_ok());
    }

    /// A JPEG whose last bytes are not the end-of-image marker `FF D9` is cut: a `D9`
    /// not preceded by `FF`, and an `FF` followed by another marker byte, are refused.
    #[test]
    fn a_jpeg_ends_with_ff_d9_and_nothing_else_will_do() {
        let whole = encoded(image::ImageFormat::Jpeg, 16, 8);
        let msg = |data: Vec<u8>| CompressedImage {
            header: Header::default(),
            format: "jpeg".into(),
            data,
        };
        assert!(compressed_dimensions(&msg(whole.clone())).is_ok());
        let n = whole.len();
        assert_eq!(&whole[n - 2..], &[0xFF, 0xD9]);
        // ... 12 D9: the marker's D9 without its FF
        let mut no_ff = whole.clone();
        no_ff[n - 2] = 0x12;
        // ... FF D8: a marker that is not the end of the image
        let mut other = whole.clone();
        other[n - 1] = 0xD8;
        for (what, data) in [("D9 without FF", no_ff), ("FF D8", other)] {
            let e = compressed_dimensions(&msg(data)).unwrap_err();
            assert!(
                matches!(e, ImageDecodeError::Truncated { .. }),
                "{what}: {e}"
            );
        }
    }

    /// Quality 0 asks for the default (90); other qualities are used as given.
    #[test]
    fn jpeg_quality_zero_is_the_default() {
        let (w, h) = (48usize, 32usize);
        let mut f = ImageF32::new(w, h, 3);
        for (i, v) in f.data.iter_mut().enumerate() {
            *v = ((i * 37) % 101) as f32 / 100.0;
        }
        let raw = rgb8_image(Header::default(), &f).unwrap();
        let at = |q: u8| compress_rgb8(&raw, "jpeg", q).unwrap().data;
        assert_eq!(at(0), at(DEFAULT_JPEG_QUALITY));
        assert_ne!(at(0), at(10));
        assert!(at(10).len() < at(0).len(), "quality 10 is smaller than 90");
        assert_eq!(at(200), at(100), "above 100 is 100");
    }

    /// A mask becomes mono8 with 255 where it is above one half (0.5 itself is 0), sized
    /// and stepped like the mask; a mask of more than one channel is refused.
    #[test]
    fn masks_become_mono8_above_one_half() {
        let m = ImageF32::from_vec(3, 2, 1, vec![0.0, 0.5, 0.51, 1.0, 0.49, 2.0]).unwrap();
        let img = mask_image(Header::default(), &m).unwrap();
        assert_eq!(img.encoding, "mono8");
        assert_eq!((img.width, img.height, img.step), (3, 2, 3));
        assert_eq!(img.data, vec![0, 0, 255, 255, 0, 255]);
        let rgb = ImageF32::new(3, 2, 3);
        assert!(matches!(
            mask_image(Header::default(), &rgb),
            Err(ImageDecodeError::Channels {
                expected: 1,
                got: 3
            })
        ));
    }

    #[test]
    fn png_round_trip_and_format_strings() {
        let mut src = ImageF32::new(3, 2, 3);
        for (i, v) in src.data.iter_mut().enumerate() {
            *v = (i * 13 % 256) as f32 / 255.0;
        }
        let c = png_compressed(Header::default(), &src).unwrap();
        let back = compressed_to_rgb(&c).unwrap();
        assert_eq!(back.to_u8(), src.to_u8());
        assert_eq!(
            codec_of("rgb8; jpeg compressed bgr8"),
            Some(image::ImageFormat::Jpeg)
        );
        assert_eq!(codec_of("png"), Some(image::ImageFormat::Png));
        let bad = CompressedImage {
            format: "tiff".into(),
            ..c.clone()
        };
        assert!(matches!(
            compressed_to_rgb(&bad),
            Err(ImageDecodeError::UnsupportedFormat(_))
        ));
        // bytes that are no PNG: refused (they do not even end like one)
        let junk = CompressedImage {
            data: vec![1, 2, 3],
            ..c.clone()
        };
        assert!(matches!(
            compressed_to_rgb(&junk),
            Err(ImageDecodeError::Truncated { .. })
        ));
        // a whole file's end on a broken header: the decoder's error
        let mut bad_header = c.data.clone();
        bad_header[1] = b'X';
        let junk = CompressedImage {
            data: bad_header,
            ..c
        };
        assert!(matches!(
            compressed_to_rgb(&junk),
            Err(ImageDecodeError::Codec { .. })
        ));
    }
}
