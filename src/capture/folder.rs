//! A folder of images as a video: its PNG, JPEG, PNM, BMP, TIFF and WebP files (by extension,
//! case-insensitive: [`picture::EXTENSIONS`]), sorted by file name (byte order, so number them
//! with leading zeros), all of one size: the first readable image's. Each is read by
//! [`picture::read_picture_into`] (grey, alpha and 16 bits converted to RGB8). An image that
//! cannot be decoded is a [`CaptureError::BadPicture`] (skipped by the pipeline); one of
//! another size ends the stream. Images carry no timing: `stream_time_s` is the index over the
//! assumed default rate, and [`SourceInfo::fps`] is `None`.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::time::Instant;

use super::picture::{self, PictureBuffers, PictureError};
use super::{CaptureError, Frame, Source, SourceInfo, rgb_len};

pub(super) struct FolderSource {
    info: SourceInfo,
    /// Image paths as the user would write them (folder as named, joined with the file name).
    files: Vec<PathBuf>,
    frame_period: f64,
    next: usize,
    /// Reused file contents and decoded samples.
    buffers: PictureBuffers,
}

/// The folder's image files (by extension, case-insensitive: [`picture::EXTENSIONS`]),
/// sorted by file name (byte order); possibly none.
pub fn image_files(dir: &Path) -> Result<Vec<PathBuf>, CaptureError> {
    let name = dir.display().to_string();
    let entries =
        std::fs::read_dir(dir).map_err(|e| CaptureError::io(&name, "listing the folder", e))?;
    let mut files: Vec<(OsString, PathBuf)> = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| CaptureError::io(&name, "listing the folder", e))?;
        let file_name = entry.file_name();
        let is_image = Path::new(&file_name)
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| {
                picture::EXTENSIONS
                    .iter()
                    .any(|x| x.eq_ignore_ascii_case(e))
            });
        let path = dir.join(&file_name);
        // `Path::is_file` follows symbolic links.
        if is_image && path.is_file() {
            files.push((file_name, path));
        }
    }
    files.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(files.into_iter().map(|(_, p)| p).collect())
}

impl FolderSource {
    pub(super) fn open(name: &str, default_fps: f64) -> Result<FolderSource, CaptureError> {
        let files = image_files(Path::new(name))?;
        if files.is_empty() {
            return Err(CaptureError::invalid(
                name,
                format!(
                    "no images in this folder (expected {} files named in frame order, e.g. \
                     0000.png, 0001.png, ...)",
                    picture::FORMATS.replace(" or ", ", ")
                ),
            ));
        }
        // The size is the first readable image's: a damaged one before it is skipped when
        // its turn comes.
        let mut first_error = None;
        let mut size = None;
        for file in &files {
            match picture::picture_size(file) {
                Ok(s) => {
                    size = Some(s);
                    break;
                }
                Err(e @ PictureError::Io { .. }) => return Err(picture_error(e, 0)),
                Err(e) => {
                    first_error.get_or_insert(e);
                }
            }
        }
        let Some((width, height)) = size else {
            let e = first_error.map_or_else(String::new, |e| e.to_string());
            return Err(CaptureError::invalid(
                name,
                format!(
                    "none of its {} images is readable; the first: {e}",
                    files.len()
                ),
            ));
        };
        rgb_len(name, width, height)?;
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
            buffers: PictureBuffers::default(),
        })
    }
}

/// A reading error as the source reports it: I/O ends the stream, an unreadable picture is a
/// [`CaptureError::BadPicture`] of frame `index`.
fn picture_error(e: PictureError, index: u64) -> CaptureError {
    match e {
        PictureError::Io {
            path,
            action,
            source,
        } => CaptureError::io(&path.display().to_string(), action, source),
        PictureError::Unreadable { path, reason } => {
            CaptureError::bad_picture(&path.display().to_string(), index, reason)
        }
    }
}

impl Source for FolderSource {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn read(&mut self, frame: &mut Frame) -> Result<bool, CaptureError> {
        // Decoded from image files: no JPEG handed out (Frame::jpeg).
        frame.jpeg.clear();
        let Some(path) = self.files.get(self.next) else {
            return Ok(false);
        };
        let index = self.next;
        // Passed whether or not it can be read (a damaged image is skipped).
        self.next += 1;
        let captured = Instant::now();
        let (w, h) = picture::read_picture_into(path, &mut self.buffers, &mut frame.rgb)
            .map_err(|e| picture_error(e, index as u64))?;
        let (ew, eh) = (self.info.width, self.info.height);
        if (w, h) != (ew, eh) {
            return Err(CaptureError::invalid(
                &path.display().to_string(),
                format!("size {w}x{h}, expected {ew}x{eh} like the first readable image"),
            ));
        }
        frame.set_meta(
            index as u64,
            index as f64 * self.frame_period,
            captured,
            w,
            h,
        );
        Ok(true)
    }
}
