//! A folder of images as a video: its `png`/`jpg`/`jpeg` files (extension, case-insensitive),
//! sorted by file name (byte order, so number them with leading zeros), all of the first
//! image's size. Gray, gray+alpha, RGB and RGBA at 8 or 16 bits are converted to RGB8 (alpha
//! dropped, 16 bits keep the high byte). Images carry no timing: `stream_time_s` is the index
//! over the assumed default rate, and [`SourceInfo::fps`] is `None`.

use std::ffi::OsString;
use std::io::{Cursor, Read};
use std::path::{Path, PathBuf};
use std::time::Instant;

use image::{ColorType, ImageDecoder, ImageReader};

use super::{CaptureError, Frame, Source, SourceInfo, rgb_len};

const EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

pub(super) struct FolderSource {
    info: SourceInfo,
    /// Image paths as the user would write them (folder as named, joined with the file name).
    files: Vec<PathBuf>,
    frame_period: f64,
    next: usize,
    /// Reused file contents and decoded (non-RGB8) pixels.
    bytes: Vec<u8>,
    scratch: Vec<u8>,
}

impl FolderSource {
    pub(super) fn open(name: &str, default_fps: f64) -> Result<FolderSource, CaptureError> {
        let dir = Path::new(name);
        let entries =
            std::fs::read_dir(dir).map_err(|e| CaptureError::io(name, "listing the folder", e))?;
        let mut files: Vec<(OsString, PathBuf)> = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|e| CaptureError::io(name, "listing the folder", e))?;
            let file_name = entry.file_name();
            let is_image = Path::new(&file_name)
                .extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| EXTENSIONS.iter().any(|x| x.eq_ignore_ascii_case(e)));
            let path = dir.join(&file_name);
            // `Path::is_file` follows symbolic links.
            if is_image && path.is_file() {
                files.push((file_name, path));
            }
        }
        files.sort_by(|a, b| a.0.cmp(&b.0));
        let files: Vec<PathBuf> = files.into_iter().map(|(_, p)| p).collect();
        let Some(first) = files.first() else {
            return Err(CaptureError::invalid(
                name,
                "no png/jpg/jpeg images in this folder (expected a folder of images named in frame order, e.g. 0000.png, 0001.png, ...)",
            ));
        };
        let first_name = first.display().to_string();
        let (width, height) = ImageReader::open(first)
            .and_then(ImageReader::with_guessed_format)
            .map_err(|e| CaptureError::io(&first_name, "opening for reading", e))?
            .into_dimensions()
            .map_err(|e| {
                CaptureError::invalid(&first_name, format!("not a readable PNG/JPEG image: {e}"))
            })?;
        rgb_len(&first_name, width, height)?;
        Ok(FolderSource {
            info: SourceInfo {
                name: name.to_string(),
                width,
                height,
                fps: None,
                frames: Some(files.len()),
                live: false,
            },
            files,
            frame_period: if default_fps > 0.0 {
                1.0 / default_fps
            } else {
                0.0
            },
            next: 0,
            bytes: Vec::new(),
            scratch: Vec::new(),
        })
    }
}

impl Source for FolderSource {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn read(&mut self, frame: &mut Frame) -> Result<bool, CaptureError> {
        let Some(path) = self.files.get(self.next) else {
            return Ok(false);
        };
        // The image's name for messages, made only on error (no allocation per frame).
        let img = || path.display().to_string();
        self.bytes.clear();
        std::fs::File::open(path)
            .and_then(|mut f| f.read_to_end(&mut self.bytes))
            .map_err(|e| CaptureError::io(&img(), "reading", e))?;
        let captured = Instant::now();
        let unreadable = |e: image::ImageError| {
            CaptureError::invalid(&img(), format!("not a readable PNG/JPEG image: {e}"))
        };
        let decoder = ImageReader::new(Cursor::new(&self.bytes[..]))
            .with_guessed_format()
            .map_err(|e| CaptureError::io(&img(), "reading", e))?
            .into_decoder()
            .map_err(unreadable)?;
        let (w, h) = decoder.dimensions();
        let (ew, eh) = (self.info.width, self.info.height);
        if (w, h) != (ew, eh) {
            return Err(CaptureError::invalid(
                &img(),
                format!("size {w}x{h}, expected {ew}x{eh} like the first image"),
            ));
        }
        let n = w as usize * h as usize;
        let color = decoder.color_type();
        let total = usize::try_from(decoder.total_bytes()).unwrap_or(usize::MAX);
        // (bytes per pixel, bytes per channel) of the layouts we convert.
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
                return Err(CaptureError::invalid(
                    &img(),
                    format!(
                        "unsupported pixel type {other:?}; expected 8- or 16-bit gray, gray+alpha, RGB or RGBA"
                    ),
                ));
            }
        };
        frame.rgb.resize(3 * n, 0);
        match layout {
            None => {
                if total != frame.rgb.len() {
                    return Err(CaptureError::invalid(
                        &img(),
                        "decoder size mismatch (corrupt image?)",
                    ));
                }
                decoder.read_image(&mut frame.rgb).map_err(unreadable)?;
            }
            Some((bpp, bpc)) => {
                if total != n * bpp {
                    return Err(CaptureError::invalid(
                        &img(),
                        "decoder size mismatch (corrupt image?)",
                    ));
                }
                self.scratch.resize(total, 0);
                decoder.read_image(&mut self.scratch).map_err(unreadable)?;
                // The high byte of a native-endian u16 sample, or the sample itself.
                let hi = if bpc == 2 && cfg!(target_endian = "little") {
                    1
                } else {
                    0
                };
                let gray = bpp / bpc <= 2;
                for (src, dst) in self
                    .scratch
                    .chunks_exact(bpp)
                    .zip(frame.rgb.chunks_exact_mut(3))
                {
                    if gray {
                        dst.fill(src[hi]);
                    } else {
                        for (c, d) in dst.iter_mut().enumerate() {
                            *d = src[c * bpc + hi];
                        }
                    }
                }
            }
        }
        frame.set_meta(
            self.next as u64,
            self.next as f64 * self.frame_period,
            captured,
            w,
            h,
        );
        self.next += 1;
        Ok(true)
    }
}
