//! Image files: the one place a picture file (`fit IMAGE`, an image folder's frames, the London
//! photos of the model builder) is read and converted to packed RGB8.
//!
//! Formats: PNG, JPEG, PNM (PBM, PGM, PPM, PAM), BMP, TIFF and WebP, told apart by their first
//! bytes, not by the file name. Grey, grey+alpha, RGB and RGBA at 8 or 16 bits per sample are
//! converted to RGB8: grey is copied to the three channels, alpha is dropped (not composited),
//! 16-bit samples are rounded to 8 bits. Other pixel types (floating-point TIFF, say) are an
//! error. The EXIF orientation of a JPEG is not applied: the pixels are taken as stored.
//!
//! Every error names the file and says what was wrong ([`PictureError`]).

use std::io::{self, Cursor, Read};
use std::path::{Path, PathBuf};

use image::{ColorType, ImageDecoder, ImageFormat, ImageReader};

/// The formats read, as the error messages list them.
pub const FORMATS: &str = "PNG, JPEG, PNM, BMP, TIFF or WebP";

/// File name extensions of the formats read (lower case; an image folder takes the files with
/// one of them, compared case-insensitively).
pub const EXTENSIONS: [&str; 12] = [
    "png", "jpg", "jpeg", "pnm", "pbm", "pgm", "ppm", "pam", "bmp", "tif", "tiff", "webp",
];

/// Largest picture area read (8192 x 8192, as every frame source).
const MAX_PIXELS: u64 = 1 << 26;

/// Why a picture file could not be read. The message starts with the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PictureError {
    /// The file could not be opened or read.
    #[error("{}: {action}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done.
        action: &'static str,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// The file was read, but its contents are not a picture facetrack can use: not an image
    /// of a supported format, damaged, an unsupported pixel type or size.
    #[error("{}: {reason}", path.display())]
    Unreadable {
        /// The file.
        path: PathBuf,
        /// What was wrong and what was expected.
        reason: String,
    },
}

/// A picture as packed RGB8.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Picture {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// RGB8, row-major, `3 * width * height` bytes.
    pub rgb: Vec<u8>,
}

/// Reads the picture file at `path` as RGB8.
pub fn read_picture(path: &Path) -> Result<Picture, PictureError> {
    let mut buffers = PictureBuffers::default();
    let mut rgb = Vec::new();
    let (width, height) = read_picture_into(path, &mut buffers, &mut rgb)?;
    Ok(Picture { width, height, rgb })
}

/// Working memory of [`read_picture_into`], kept between calls so that reading pictures of
/// one size allocates no buffers of ours (the decoders' own working memory aside).
#[derive(Debug, Default)]
pub struct PictureBuffers {
    /// The file's bytes.
    bytes: Vec<u8>,
    /// Decoded samples of a layout other than RGB8.
    samples: Vec<u8>,
}

/// Reads the picture file at `path` into `rgb` (resized to `3 * width * height`, capacity
/// reused) and returns `(width, height)`.
pub fn read_picture_into(
    path: &Path,
    buffers: &mut PictureBuffers,
    rgb: &mut Vec<u8>,
) -> Result<(u32, u32), PictureError> {
    buffers.bytes.clear();
    std::fs::File::open(path)
        .map_err(|source| PictureError::Io {
            path: path.to_path_buf(),
            action: "opening for reading",
            source,
        })?
        .read_to_end(&mut buffers.bytes)
        .map_err(|source| PictureError::Io {
            path: path.to_path_buf(),
            action: "reading",
            source,
        })?;
    decode_picture(&buffers.bytes, &mut buffers.samples, rgb).map_err(|reason| {
        PictureError::Unreadable {
            path: path.to_path_buf(),
            reason,
        }
    })
}

/// The size of the picture file at `path`, from its header.
pub fn picture_size(path: &Path) -> Result<(u32, u32), PictureError> {
    let bytes = std::fs::read(path).map_err(|source| PictureError::Io {
        path: path.to_path_buf(),
        action: "reading",
        source,
    })?;
    let unreadable = |reason| PictureError::Unreadable {
        path: path.to_path_buf(),
        reason,
    };
    let (format, decoder) = decoder(&bytes).map_err(unreadable)?;
    let (w, h) = decoder.dimensions();
    check_size(format, w, h).map_err(unreadable)?;
    Ok((w, h))
}

/// The format's name in messages ("PNG", "JPEG", "GIF", ...).
fn format_name(format: ImageFormat) -> String {
    match format {
        ImageFormat::Jpeg => "JPEG".to_string(),
        ImageFormat::Pnm => "PNM".to_string(),
        ImageFormat::Tiff => "TIFF".to_string(),
        ImageFormat::WebP => "WebP".to_string(),
        other => other
            .extensions_str()
            .first()
            .map_or_else(|| format!("{other:?}"), |e| e.to_ascii_uppercase()),
    }
}

/// The decoder of the format `bytes` start with; the error is the reason to report.
fn decoder(bytes: &[u8]) -> Result<(ImageFormat, impl ImageDecoder + '_), String> {
    let not_supported = || format!("not a supported image (expected {FORMATS})");
    let format = image::guess_format(bytes).map_err(|_| not_supported())?;
    let name = format_name(format);
    let decoder = ImageReader::with_format(Cursor::new(bytes), format)
        .into_decoder()
        .map_err(|e| match e {
            image::ImageError::Unsupported(_) if !format.reading_enabled() => {
                format!("a {name} image, which facetrack does not read (expected {FORMATS})")
            }
            e => format!("damaged or unreadable {name} image: {e}"),
        })?;
    Ok((format, decoder))
}

fn check_size(format: ImageFormat, w: u32, h: u32) -> Result<(), String> {
    let pixels = u64::from(w) * u64::from(h);
    if pixels == 0 || pixels > MAX_PIXELS {
        return Err(format!(
            "{} image of {w}x{h} pixels; expected between 1 and {MAX_PIXELS} pixels",
            format_name(format)
        ));
    }
    Ok(())
}

/// Decodes a picture file's bytes into RGB8 `rgb`, through `samples` for other layouts;
/// returns `(width, height)`, or what was wrong.
fn decode_picture(
    bytes: &[u8],
    samples: &mut Vec<u8>,
    rgb: &mut Vec<u8>,
) -> Result<(u32, u32), String> {
    let (format, decoder) = decoder(bytes)?;
    let name = format_name(format);
    let (w, h) = decoder.dimensions();
    check_size(format, w, h)?;
    if format == ImageFormat::Jpeg && !super::avi::jpeg_is_complete(bytes) {
        return Err(format!(
            "damaged JPEG image: {}",
            super::avi::AviError::CutShort
        ));
    }
    let n = w as usize * h as usize;
    let color = decoder.color_type();
    // (bytes per pixel, bytes per sample) of the layouts converted; None: RGB8 as it is.
    let layout = match color {
        ColorType::Rgb8 => None,
        ColorType::L8 => Some((1, 1)),
        ColorType::La8 => Some((2, 1)),
        ColorType::Rgba8 => Some((4, 1)),
        ColorType::L16 => Some((2, 2)),
        ColorType::La16 => Some((4, 2)),
        ColorType::Rgb16 => Some((6, 2)),
        ColorType::Rgba16 => Some((8, 2)),
        other => {
            return Err(format!(
                "{name} image of pixel type {other:?}, which facetrack does not read \
                 (expected 8- or 16-bit grey, grey+alpha, RGB or RGBA)"
            ));
        }
    };
    let total = usize::try_from(decoder.total_bytes()).unwrap_or(usize::MAX);
    let (bpp, bps) = layout.unwrap_or((3, 1));
    if total != n * bpp {
        return Err(format!(
            "damaged or unreadable {name} image: {total} bytes of pixels for {w}x{h} {color:?}"
        ));
    }
    let damaged = |e: image::ImageError| format!("damaged or unreadable {name} image: {e}");
    rgb.resize(3 * n, 0);
    if layout.is_none() {
        decoder.read_image(rgb).map_err(damaged)?;
        return Ok((w, h));
    }
    samples.resize(total, 0);
    decoder.read_image(samples).map_err(damaged)?;
    let grey = bpp / bps <= 2;
    let sample = |px: &[u8], c: usize| -> u8 {
        if bps == 1 {
            px[c]
        } else {
            // A native-endian u16, rounded to 8 bits.
            let v = u16::from_ne_bytes([px[2 * c], px[2 * c + 1]]);
            ((u32::from(v) + 128) / 257) as u8
        }
    };
    for (px, out) in samples.chunks_exact(bpp).zip(rgb.chunks_exact_mut(3)) {
        if grey {
            out.fill(sample(px, 0));
        } else {
            for (c, o) in out.iter_mut().enumerate() {
                *o = sample(px, c);
            }
        }
    }
    Ok((w, h))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode(bytes: &[u8]) -> Result<(u32, u32, Vec<u8>), String> {
        let (mut samples, mut rgb) = (Vec::new(), Vec::new());
        decode_picture(bytes, &mut samples, &mut rgb).map(|(w, h)| (w, h, rgb))
    }

    #[test]
    fn grey_and_sixteen_bit_pictures_become_rgb8() {
        // A 2x1 PGM with maxval 65535: samples 0x0000 and 0x8080 (big-endian in the file).
        let mut pgm = b"P5 2 1 65535\n".to_vec();
        pgm.extend([0x00, 0x00, 0x80, 0x80]);
        assert_eq!(decode(&pgm).unwrap(), (2, 1, vec![0, 0, 0, 128, 128, 128]));
        // An 8-bit PPM stays as it is.
        let mut ppm = b"P6 1 1 255\n".to_vec();
        ppm.extend([1, 2, 3]);
        assert_eq!(decode(&ppm).unwrap(), (1, 1, vec![1, 2, 3]));
    }

    #[test]
    fn what_is_not_a_supported_picture_is_said() {
        let e = decode(b"hello, world").unwrap_err();
        assert_eq!(
            e,
            "not a supported image (expected PNG, JPEG, PNM, BMP, TIFF or WebP)"
        );
        let e = decode(b"GIF89a\x01\x00\x01\x00").unwrap_err();
        assert!(
            e.starts_with("a GIF image, which facetrack does not read"),
            "{e}"
        );
        let e = decode(b"P5 2 2 255\n\x00").unwrap_err();
        assert!(e.starts_with("damaged or unreadable PNM image: "), "{e}");
        let e = decode(&[0xFF, 0xD8, 0xFF, 0x00, 0x01]).unwrap_err();
        assert!(e.starts_with("damaged or unreadable JPEG image: "), "{e}");
    }
}
