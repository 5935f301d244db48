//! MJPEG AVI (RIFF) writer: appends already-encoded JPEG pictures as `00dc` chunks.
//!
//! Layout (AVI 1.0, one video stream): `RIFF 'AVI ' { LIST 'hdrl' { avih, LIST 'strl' { strh,
//! strf } }, LIST 'movi' { 00dc ... }, idx1 }`. Sizes, frame counts and the buffer-size hints
//! are patched in by [`AviWriter::finish`], which must be called: a file whose writer was
//! dropped unfinished has placeholder sizes and is rejected by the reader.
//!
//! The AVI 1.0 size limit (4 GiB per file) is enforced; OpenDML (`AVIX`) output is not written.
//! [`encode_jpeg_rgb8`] turns packed RGB8 into a JPEG picture for [`AviWriter::write_jpeg`].

use std::fs::File;
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use image::ExtendedColorType;
use image::codecs::jpeg::JpegEncoder;

use crate::capture::avi::AviError;

/// `idx1` flag of a key frame (every MJPEG picture).
const AVIIF_KEYFRAME: u32 = 0x10;
/// `avih` flags: has an index, is interleaved.
const AVIF_HASINDEX: u32 = 0x10;
const AVIF_ISINTERLEAVED: u32 = 0x100;

// Byte offsets (from the start of the RIFF) of the fields patched by `finish`.
const OFF_RIFF_SIZE: u64 = 4;
const OFF_AVIH: u64 = 32; // avih data
const OFF_AVIH_MAX_BYTES_PER_SEC: u64 = OFF_AVIH + 4;
const OFF_AVIH_TOTAL_FRAMES: u64 = OFF_AVIH + 16;
const OFF_AVIH_SUGGESTED_BUFFER: u64 = OFF_AVIH + 28;
const OFF_STRH: u64 = 108; // strh data
const OFF_STRH_LENGTH: u64 = OFF_STRH + 32;
const OFF_STRH_SUGGESTED_BUFFER: u64 = OFF_STRH + 36;
const OFF_MOVI_SIZE: u64 = 216;
/// Offset of the 'movi' fourcc, the base of `idx1` offsets.
const OFF_MOVI_FOURCC: u64 = 220;
/// Total header length: the first frame chunk starts here.
const HEADER_LEN: usize = 224;

/// One `idx1` entry.
#[derive(Debug, Clone, Copy)]
struct IndexEntry {
    /// Chunk offset relative to the 'movi' fourcc.
    offset: u32,
    size: u32,
    flags: u32,
}

/// Writer of an MJPEG AVI file with a single video stream.
#[derive(Debug)]
pub struct AviWriter<W: Write + Seek> {
    inner: W,
    /// File path (or a label for streams) used in error messages.
    label: PathBuf,
    /// Stream position of the RIFF header.
    start: u64,
    /// Bytes written from `start` so far.
    len: u64,
    index: Vec<IndexEntry>,
    max_chunk: u32,
    fps_num: u32,
    fps_den: u32,
    /// Set after an I/O error: the stream state is unknown, further writes are refused.
    failed: bool,
}

impl AviWriter<BufWriter<File>> {
    /// Creates (truncates) `path` and writes the AVI headers for `width` x `height` pictures at
    /// `fps_num / fps_den` frames per second.
    pub fn create(
        path: &Path,
        width: u32,
        height: u32,
        fps_num: u32,
        fps_den: u32,
    ) -> Result<AviWriter<BufWriter<File>>, AviError> {
        validate(width, height, fps_num, fps_den)?;
        let file = File::create(path).map_err(|source| AviError::Io {
            path: path.to_path_buf(),
            action: "creating for writing".into(),
            source,
        })?;
        AviWriter::with_label(
            BufWriter::with_capacity(256 << 10, file),
            path.to_path_buf(),
            width,
            height,
            fps_num,
            fps_den,
        )
    }
}

impl<W: Write + Seek> AviWriter<W> {
    /// Starts an AVI at the current position of `inner` and writes its headers.
    pub fn new(
        inner: W,
        width: u32,
        height: u32,
        fps_num: u32,
        fps_den: u32,
    ) -> Result<AviWriter<W>, AviError> {
        AviWriter::with_label(
            inner,
            PathBuf::from("<avi stream>"),
            width,
            height,
            fps_num,
            fps_den,
        )
    }

    fn with_label(
        mut inner: W,
        label: PathBuf,
        width: u32,
        height: u32,
        fps_num: u32,
        fps_den: u32,
    ) -> Result<AviWriter<W>, AviError> {
        validate(width, height, fps_num, fps_den)?;
        let g = gcd(fps_num, fps_den);
        let (fps_num, fps_den) = (fps_num / g, fps_den / g);
        let start = inner.stream_position().map_err(|source| AviError::Io {
            path: label.clone(),
            action: "querying the stream position".into(),
            source,
        })?;
        let header = build_header(width, height, fps_num, fps_den);
        let mut writer = AviWriter {
            inner,
            label,
            start,
            len: 0,
            index: Vec::new(),
            max_chunk: 0,
            fps_num,
            fps_den,
            failed: false,
        };
        writer.write_raw(&header, "writing the AVI headers")?;
        Ok(writer)
    }

    /// Number of frames (including dropped placeholders) written so far.
    pub fn frame_count(&self) -> usize {
        self.index.len()
    }

    /// Appends one JPEG picture (must start with the SOI marker `FF D8`) as a `00dc` chunk.
    pub fn write_jpeg(&mut self, jpeg: &[u8]) -> Result<(), AviError> {
        if !jpeg.starts_with(&[0xff, 0xd8]) {
            let start = match jpeg {
                [a, b, ..] => format!(" starting {a:02X} {b:02X}"),
                _ => String::new(),
            };
            return Err(AviError::InvalidArgument(format!(
                "{}: frame {} is not a JPEG picture (expected the SOI marker FF D8, got {} bytes{start})",
                self.label.display(),
                self.index.len(),
                jpeg.len(),
            )));
        }
        self.write_chunk(jpeg, AVIIF_KEYFRAME)
    }

    /// Appends a zero-length `00dc` chunk: a dropped-frame placeholder that keeps the timing
    /// (players repeat the previous picture; the reader skips it but counts its time slot).
    pub fn write_dropped(&mut self) -> Result<(), AviError> {
        self.write_chunk(&[], 0)
    }

    fn write_chunk(&mut self, data: &[u8], flags: u32) -> Result<(), AviError> {
        let too_large = |what: String| AviError::Unsupported {
            path: self.label.clone(),
            reason: format!(
                "{what}: AVI 1.0 files are limited to 4 GiB and OpenDML output is not supported"
            ),
        };
        let size = u32::try_from(data.len())
            .map_err(|_| too_large(format!("frame of {} bytes", data.len())))?;
        let pad = u64::from(size & 1);
        let offset = self.len - OFF_MOVI_FOURCC;
        let frames = self.index.len() as u64 + 1;
        // Final file: everything so far, this chunk, and the idx1 chunk.
        let final_len = self.len + 8 + u64::from(size) + pad + 8 + 16 * frames;
        if final_len - 8 > u64::from(u32::MAX) {
            return Err(too_large(format!(
                "frame {} would make the file {final_len} bytes",
                self.index.len()
            )));
        }
        let mut header = [0u8; 8];
        header[..4].copy_from_slice(b"00dc");
        header[4..].copy_from_slice(&size.to_le_bytes());
        let action = format!("writing frame {}", self.index.len());
        self.write_raw(&header, &action)?;
        self.write_raw(data, &action)?;
        if pad == 1 {
            self.write_raw(&[0], &action)?;
        }
        self.index.push(IndexEntry {
            // Bounded by the 4 GiB check above.
            offset: offset as u32,
            size,
            flags,
        });
        self.max_chunk = self.max_chunk.max(size);
        Ok(())
    }

    /// Writes the `idx1` index, patches sizes and counts into the headers, flushes, and returns
    /// the inner writer positioned at the end of the AVI.
    pub fn finish(mut self) -> Result<W, AviError> {
        self.check_usable()?;
        let n = self.index.len();
        let idx1_size = u32::try_from(16 * n as u64).map_err(|_| AviError::Unsupported {
            path: self.label.clone(),
            reason: format!("index of {n} frames exceeds the AVI 1.0 limit"),
        })?;
        let mut idx1 = Vec::with_capacity(8 + 16 * n);
        idx1.extend_from_slice(b"idx1");
        idx1.extend_from_slice(&idx1_size.to_le_bytes());
        for e in &self.index {
            idx1.extend_from_slice(b"00dc");
            idx1.extend_from_slice(&e.flags.to_le_bytes());
            idx1.extend_from_slice(&e.offset.to_le_bytes());
            idx1.extend_from_slice(&e.size.to_le_bytes());
        }
        let movi_size = self.len - OFF_MOVI_FOURCC; // up to the idx1 chunk
        self.write_raw(&idx1, "writing the idx1 index")?;
        let riff_size = self.len - 8;

        // Bounded by the checks in write_chunk.
        let frames = n as u32;
        let buffer = self.max_chunk.saturating_add(8);
        let fps = f64::from(self.fps_num) / f64::from(self.fps_den);
        let bytes_per_sec = (f64::from(self.max_chunk) * fps)
            .ceil()
            .min(f64::from(u32::MAX)) as u32;
        let patches = [
            (OFF_RIFF_SIZE, riff_size as u32),
            (OFF_AVIH_MAX_BYTES_PER_SEC, bytes_per_sec),
            (OFF_AVIH_TOTAL_FRAMES, frames),
            (OFF_AVIH_SUGGESTED_BUFFER, buffer),
            (OFF_STRH_LENGTH, frames),
            (OFF_STRH_SUGGESTED_BUFFER, buffer),
            (OFF_MOVI_SIZE, movi_size as u32),
        ];
        let end = self.start + self.len;
        let result = (|| -> io::Result<()> {
            for (off, value) in patches {
                self.inner.seek(SeekFrom::Start(self.start + off))?;
                self.inner.write_all(&value.to_le_bytes())?;
            }
            self.inner.seek(SeekFrom::Start(end))?;
            self.inner.flush()
        })();
        result.map_err(|source| AviError::Io {
            path: self.label.clone(),
            action: "patching the AVI headers".into(),
            source,
        })?;
        Ok(self.inner)
    }

    fn check_usable(&self) -> Result<(), AviError> {
        if self.failed {
            return Err(AviError::Io {
                path: self.label.clone(),
                action: "writing".into(),
                source: io::Error::other("the writer is unusable after an earlier I/O error"),
            });
        }
        Ok(())
    }

    fn write_raw(&mut self, data: &[u8], action: &str) -> Result<(), AviError> {
        self.check_usable()?;
        if let Err(source) = self.inner.write_all(data) {
            self.failed = true;
            return Err(AviError::Io {
                path: self.label.clone(),
                action: action.to_string(),
                source,
            });
        }
        self.len += data.len() as u64;
        Ok(())
    }
}

/// Encodes packed RGB8 (`width * height * 3` bytes) as a baseline JPEG of `quality` (1..=100)
/// into `out` (cleared first, capacity reused).
pub fn encode_jpeg_rgb8(
    rgb: &[u8],
    width: u32,
    height: u32,
    quality: u8,
    out: &mut Vec<u8>,
) -> Result<(), AviError> {
    if !(1..=65535).contains(&width) || !(1..=65535).contains(&height) {
        return Err(AviError::InvalidArgument(format!(
            "JPEG picture size {width}x{height} (expected 1..=65535 pixels per side)"
        )));
    }
    if !(1..=100).contains(&quality) {
        return Err(AviError::InvalidArgument(format!(
            "JPEG quality {quality} (expected 1..=100)"
        )));
    }
    let expected = u64::from(width) * u64::from(height) * 3;
    if rgb.len() as u64 != expected {
        return Err(AviError::InvalidArgument(format!(
            "RGB buffer of {} bytes for a {width}x{height} picture (expected {expected})",
            rgb.len()
        )));
    }
    out.clear();
    JpegEncoder::new_with_quality(&mut *out, quality)
        .encode(rgb, width, height, ExtendedColorType::Rgb8)
        .map_err(AviError::Encode)
}

fn validate(width: u32, height: u32, fps_num: u32, fps_den: u32) -> Result<(), AviError> {
    if !(1..=65535).contains(&width) || !(1..=65535).contains(&height) {
        return Err(AviError::InvalidArgument(format!(
            "AVI picture size {width}x{height} (expected 1..=65535 pixels per side, as JPEG allows)"
        )));
    }
    if fps_num == 0 || fps_den == 0 {
        return Err(AviError::InvalidArgument(format!(
            "AVI frame rate {fps_num}/{fps_den} (expected a non-zero numerator and denominator)"
        )));
    }
    Ok(())
}

fn gcd(mut a: u32, mut b: u32) -> u32 {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

/// The headers up to and including the `LIST 'movi'` header, with placeholder sizes/counts.
fn build_header(width: u32, height: u32, fps_num: u32, fps_den: u32) -> Vec<u8> {
    let mut h = Vec::with_capacity(HEADER_LEN);
    let u32le = |h: &mut Vec<u8>, v: u32| h.extend_from_slice(&v.to_le_bytes());
    let u16le = |h: &mut Vec<u8>, v: u16| h.extend_from_slice(&v.to_le_bytes());
    let us_per_frame = ((1_000_000 * u64::from(fps_den) + u64::from(fps_num) / 2)
        / u64::from(fps_num))
    .min(u64::from(u32::MAX)) as u32;
    // Sizes of the header lists, counted from their type fourcc.
    let strl_size = 4 + (8 + 56) + (8 + 40);
    let hdrl_size = 4 + (8 + 56) + (8 + strl_size);

    h.extend_from_slice(b"RIFF");
    u32le(&mut h, 0); // patched
    h.extend_from_slice(b"AVI ");

    h.extend_from_slice(b"LIST");
    u32le(&mut h, hdrl_size);
    h.extend_from_slice(b"hdrl");

    // MainAVIHeader
    h.extend_from_slice(b"avih");
    u32le(&mut h, 56);
    u32le(&mut h, us_per_frame);
    u32le(&mut h, 0); // dwMaxBytesPerSec, patched
    u32le(&mut h, 0); // dwPaddingGranularity
    u32le(&mut h, AVIF_HASINDEX | AVIF_ISINTERLEAVED);
    u32le(&mut h, 0); // dwTotalFrames, patched
    u32le(&mut h, 0); // dwInitialFrames
    u32le(&mut h, 1); // dwStreams
    u32le(&mut h, 0); // dwSuggestedBufferSize, patched
    u32le(&mut h, width);
    u32le(&mut h, height);
    h.extend_from_slice(&[0; 16]); // dwReserved[4]

    h.extend_from_slice(b"LIST");
    u32le(&mut h, strl_size);
    h.extend_from_slice(b"strl");

    // AVIStreamHeader
    h.extend_from_slice(b"strh");
    u32le(&mut h, 56);
    h.extend_from_slice(b"vids");
    h.extend_from_slice(b"MJPG");
    u32le(&mut h, 0); // dwFlags
    u16le(&mut h, 0); // wPriority
    u16le(&mut h, 0); // wLanguage
    u32le(&mut h, 0); // dwInitialFrames
    u32le(&mut h, fps_den); // dwScale
    u32le(&mut h, fps_num); // dwRate
    u32le(&mut h, 0); // dwStart
    u32le(&mut h, 0); // dwLength, patched
    u32le(&mut h, 0); // dwSuggestedBufferSize, patched
    u32le(&mut h, u32::MAX); // dwQuality: default
    u32le(&mut h, 0); // dwSampleSize: variable
    // rcFrame (left, top, right, bottom), 16-bit; sizes are <= 65535 so they fit as bits.
    u16le(&mut h, 0);
    u16le(&mut h, 0);
    u16le(&mut h, width as u16);
    u16le(&mut h, height as u16);

    // BITMAPINFOHEADER
    h.extend_from_slice(b"strf");
    u32le(&mut h, 40);
    u32le(&mut h, 40); // biSize
    u32le(&mut h, width); // biWidth
    u32le(&mut h, height); // biHeight
    u16le(&mut h, 1); // biPlanes
    u16le(&mut h, 24); // biBitCount
    h.extend_from_slice(b"MJPG"); // biCompression
    let image_size = u64::from(width) * u64::from(height) * 3;
    u32le(&mut h, image_size.min(u64::from(u32::MAX)) as u32); // biSizeImage
    u32le(&mut h, 0); // biXPelsPerMeter
    u32le(&mut h, 0); // biYPelsPerMeter
    u32le(&mut h, 0); // biClrUsed
    u32le(&mut h, 0); // biClrImportant

    h.extend_from_slice(b"LIST");
    u32le(&mut h, 0); // patched
    h.extend_from_slice(b"movi");
    debug_assert_eq!(h.len(), HEADER_LEN);
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn le(buf: &[u8], off: u64) -> u32 {
        let o = off as usize;
        u32::from_le_bytes(buf[o..o + 4].try_into().unwrap())
    }

    #[test]
    fn header_layout_matches_patch_offsets() {
        let h = build_header(640, 360, 30, 1);
        assert_eq!(h.len(), HEADER_LEN);
        assert_eq!(&h[24..28], b"avih");
        assert_eq!(&h[100..104], b"strh");
        assert_eq!(&h[OFF_STRH as usize..OFF_STRH as usize + 8], b"vidsMJPG");
        assert_eq!(&h[164..168], b"strf");
        assert_eq!(&h[OFF_MOVI_FOURCC as usize..HEADER_LEN], b"movi");
        assert_eq!(
            &h[OFF_MOVI_SIZE as usize - 4..OFF_MOVI_SIZE as usize],
            b"LIST"
        );
        assert_eq!(le(&h, 16) as u64, OFF_MOVI_SIZE - 4 - 20); // hdrl size
        assert_eq!(le(&h, OFF_AVIH), 33_333);
    }

    #[test]
    fn finish_patches_sizes_and_index() {
        let mut w = AviWriter::new(Cursor::new(Vec::new()), 8, 8, 25, 1).unwrap();
        w.write_jpeg(&[0xff, 0xd8, 1]).unwrap(); // odd: padded
        w.write_dropped().unwrap();
        w.write_jpeg(&[0xff, 0xd8, 1, 2]).unwrap();
        let buf = w.finish().unwrap().into_inner();
        assert_eq!(le(&buf, OFF_RIFF_SIZE) as usize, buf.len() - 8);
        assert_eq!(le(&buf, OFF_AVIH_TOTAL_FRAMES), 3);
        assert_eq!(le(&buf, OFF_STRH_LENGTH), 3);
        let movi_size = le(&buf, OFF_MOVI_SIZE) as usize;
        let idx1 = OFF_MOVI_FOURCC as usize + movi_size;
        assert_eq!(&buf[idx1..idx1 + 4], b"idx1");
        assert_eq!(le(&buf, idx1 as u64 + 4), 48);
        // Entries: (flags, offset, size), offsets relative to the 'movi' fourcc.
        let entry = |k: usize| {
            let e = (idx1 + 8 + 16 * k) as u64;
            (le(&buf, e + 4), le(&buf, e + 8), le(&buf, e + 12))
        };
        assert_eq!(entry(0), (AVIIF_KEYFRAME, 4, 3));
        assert_eq!(entry(1), (0, 4 + 12, 0));
        assert_eq!(entry(2), (AVIIF_KEYFRAME, 4 + 12 + 8, 4));
    }

    #[test]
    fn rejects_bad_arguments() {
        let new = |w, h, n, d| AviWriter::new(Cursor::new(Vec::new()), w, h, n, d);
        assert!(new(0, 8, 30, 1).is_err());
        assert!(new(8, 70_000, 30, 1).is_err());
        assert!(new(8, 8, 0, 1).is_err());
        assert!(new(8, 8, 30, 0).is_err());
        let mut w = new(8, 8, 30, 1).unwrap();
        assert!(w.write_jpeg(b"PNG").is_err());
        assert!(w.write_jpeg(&[]).is_err());
        let mut out = Vec::new();
        assert!(encode_jpeg_rgb8(&[0; 5], 2, 2, 90, &mut out).is_err());
        assert!(encode_jpeg_rgb8(&[0; 12], 2, 2, 0, &mut out).is_err());
        encode_jpeg_rgb8(&[128; 12], 2, 2, 90, &mut out).unwrap();
        assert_eq!(&out[..2], &[0xff, 0xd8]);
    }
}
