//! Frames in: every input `facetrack track` can read, behind one trait, [`Source`].
//!
//! [`open`] picks the backend from the input's name:
//!
//! | input | backend |
//! |---|---|
//! | `/dev/videoN` (any path under `/dev/`) | V4L2 camera through the `v4l` crate: 640x480 MJPG preferred, else YUYV; mmap streaming |
//! | `camera:N` | camera number N through nokhwa (V4L2); only with cargo feature `nokhwa`, otherwise an error saying to rebuild with it |
//! | a directory | its PNG, JPEG, PNM, BMP, TIFF and WebP images (by extension, case-insensitive: [`picture::EXTENSIONS`]), sorted by file name, all of one size |
//! | `*.y4m` | our YUV4MPEG2 reader: `C420`, `C420jpeg` (default), `C420mpeg2`, `C420paldv`, `C444`; 8 bits |
//! | `*.avi` holding MJPEG | [`avi::AviReader`] |
//! | anything else (mp4, mov, mkv, non-MJPEG avi, ...) | an `ffmpeg` subprocess decoding to RGB24 |
//!
//! A [`Frame`] is one *stored picture* of the input, in stream order, never a duplicate made to
//! fill a constant frame rate: AVI dropped-frame placeholders (empty index entries) are not
//! frames, and ffmpeg runs with `-fps_mode passthrough`. For a live source a frame is one buffer
//! dequeued from the device. Every frame is converted to packed RGB8.
//!
//! A picture that cannot be decoded (a damaged JPEG in an AVI or from a camera, a damaged image
//! in a folder) is not the end of the stream: [`Source::read`] returns
//! [`CaptureError::BadPicture`] for it and goes on with the next picture on the next call. The
//! pipeline skips it with a warning and counts it. Errors that leave the rest of the input
//! unreadable (bad headers, a file cut short, a vanished device) end the stream.
//!
//! Timing ([`Frame::stream_time_s`]): AVI, the picture's time slot over the frame rate, or the
//! time its timestamp sidecar gives (below); ffmpeg,
//! the decoded picture's presentation time (from ffmpeg's `showinfo` filter, so variable-rate
//! files keep their real timing; index over the frame rate only if that log is unavailable);
//! Y4M, index over the header's `F` rate; image folders (and Y4M with `F0:0`), index over
//! [`CaptureOptions::default_fps`]; live sources, time since the first frame (driver timestamps
//! where the device gives them).
//!
//! A source that receives JPEG pictures (MJPEG cameras, MJPEG AVI) also hands out the bytes as
//! they came ([`Frame::jpeg`]), which [`record::record`] stores untouched. An MJPEG AVI with a
//! timestamp sidecar beside it (written by `facetrack record`: [`record::sidecar_path`]) takes
//! its `stream_time_s` from the sidecar, so that a realtime replay (paced by `stream_time_s`)
//! keeps the recording's timing.
//!
//! Frame buffers are reused: once a [`Frame`] and a source have seen the first picture, reading
//! further pictures of the same size allocates no frame or scratch buffers (the image
//! decoders' own working memory aside).
//!
//! Needs: ffmpeg 5.1 or newer (with ffprobe) on PATH for the ffmpeg inputs, or named by
//! `FACETRACK_FFMPEG` / `FACETRACK_FFPROBE` ([`CaptureOptions`]); libclang at build time for the
//! `v4l` crate's bindings.

pub mod avi;
mod ffmpeg;
pub mod folder;
#[cfg(feature = "nokhwa")]
mod nokhwa;
pub mod picture;
pub mod record;
mod v4l2;
mod y4m;
mod yuv;

use std::io;
use std::path::{Path, PathBuf};
use std::time::Instant;

use avi::AviError;

/// Reads until `buf` is full or the end of the input; returns the bytes read (a short count
/// means the input ended mid-picture).
pub(crate) fn read_full<R: io::Read>(reader: &mut R, buf: &mut [u8]) -> io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match reader.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

/// One captured frame. The rgb buffer is reused between reads (no allocation per frame once sized).
#[derive(Debug, Clone)]
pub struct Frame {
    /// 0, 1, 2, ... : the stored picture's index in the stream (live: counts frames dequeued).
    pub seq: u64,
    /// Presentation time in seconds in the container (live: since the first frame).
    pub stream_time_s: f64,
    /// Monotonic time the frame was obtained from the source (live: at dequeue; files: at read).
    pub captured: Instant,
    /// Picture width in pixels.
    pub width: u32,
    /// Picture height in pixels.
    pub height: u32,
    /// RGB8, row-major, len == 3 * width * height.
    pub rgb: Vec<u8>,
    /// The picture as the source received it when that was a JPEG (MJPEG cameras through
    /// V4L2 or nokhwa, MJPEG AVI files): the bytes exactly as they came, so that
    /// [`record`](record::record) stores them without decoding and re-encoding. Empty when the
    /// source decodes from something else (YUYV cameras, Y4M, image folders, ffmpeg): those
    /// sources clear it on every read (keeping its capacity), so a reused frame never carries
    /// an earlier picture's bytes; [`Frame::has_jpeg`] tells which. Sources that fill it copy
    /// into this buffer, reused between reads: the AVI reader and V4L2 size it on first use
    /// for the largest picture they can deliver (the file's largest, a whole device buffer),
    /// nokhwa grows it to the largest seen. The other sources never allocate it.
    pub jpeg: Vec<u8>,
}

impl Frame {
    /// A frame with seq 0, size 0x0, an empty buffer and `captured` = now.
    pub fn empty() -> Frame {
        Frame {
            seq: 0,
            stream_time_s: 0.0,
            captured: Instant::now(),
            width: 0,
            height: 0,
            rgb: Vec::new(),
            jpeg: Vec::new(),
        }
    }

    /// Whether [`jpeg`](Frame::jpeg) holds this frame's compressed picture (it is non-empty).
    /// A source that clears it when it has none keeps this true only for its own pictures.
    pub fn has_jpeg(&self) -> bool {
        !self.jpeg.is_empty()
    }

    /// Sets everything but the pixels.
    fn set_meta(&mut self, seq: u64, stream_time_s: f64, captured: Instant, w: u32, h: u32) {
        self.seq = seq;
        self.stream_time_s = stream_time_s;
        self.captured = captured;
        self.width = w;
        self.height = h;
    }
}

/// What a source is, as known when it was opened.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceInfo {
    /// The input as the user named it (path, device, camera:N).
    pub name: String,
    /// Picture width in pixels (every frame has this size).
    pub width: u32,
    /// Picture height in pixels (every frame has this size).
    pub height: u32,
    /// Container / device frame rate if known (`None` for image folders and Y4M `F0:0`; for
    /// ffmpeg inputs the stream's average rate, which a variable-rate file only approximates).
    pub fps: Option<f64>,
    /// Number of stored pictures if known in advance (AVI, image folders, well-formed Y4M files;
    /// `None` for ffmpeg inputs, whose header counts can be wrong, and for live sources).
    pub frames: Option<usize>,
    /// Camera/device (true) or file (false).
    pub live: bool,
}

/// A stream of frames: a file, a folder of images or a camera.
pub trait Source: Send {
    /// What the source is.
    fn info(&self) -> &SourceInfo;
    /// Reads the next stored picture into `frame`, reusing its buffer. Ok(false) at the end of the stream.
    ///
    /// [`CaptureError::BadPicture`] (see [`CaptureError::is_bad_picture`]) is one picture that
    /// could not be decoded: the source has passed it, and the next call reads the picture
    /// after it (`frame`'s pixels are then unspecified). If the source received that picture
    /// as a JPEG, `frame.jpeg` holds its bytes as they came and `seq`, `stream_time_s`,
    /// `captured`, `width` and `height` describe it (the stream's size), so that a recorder
    /// can keep it; otherwise `frame.jpeg` is empty. Any other error ends the stream.
    ///
    /// On `Ok(true)`, `frame.jpeg` is this picture's JPEG or empty ([`Frame::jpeg`]).
    fn read(&mut self, frame: &mut Frame) -> Result<bool, CaptureError>;
}

/// A recording read from its `start`-th stored picture on: the pictures before it are read and
/// passed over (damaged ones count as passed), and the rest keep their numbers (`seq`), so that
/// records made from it still match the recording's frames.
pub struct Skip {
    inner: Box<dyn Source>,
    left: u64,
    info: SourceInfo,
}

impl Skip {
    /// `source` from its `start`-th picture on. [`CaptureError::Invalid`] for a live source and a
    /// `start` over 0 (a camera has no stored pictures to pass over), and for a `start` at or
    /// past a known end.
    pub fn new(source: Box<dyn Source>, start: u64) -> Result<Skip, CaptureError> {
        let mut info = source.info().clone();
        if info.live && start > 0 {
            return Err(CaptureError::invalid(
                &info.name,
                "a camera cannot start at a later frame; expected a recording",
            ));
        }
        if let Some(n) = info.frames.filter(|&n| start > 0 && start as usize >= n) {
            return Err(CaptureError::invalid(
                &info.name,
                format!("has {n} frames: starting at frame {start} leaves none"),
            ));
        }
        info.frames = info.frames.map(|n| n.saturating_sub(start as usize));
        Ok(Skip {
            inner: source,
            left: start,
            info,
        })
    }
}

impl Source for Skip {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn read(&mut self, frame: &mut Frame) -> Result<bool, CaptureError> {
        while self.left > 0 {
            match self.inner.read(frame) {
                Ok(true) => {}
                Ok(false) => return Ok(false),
                Err(e) if e.is_bad_picture() => {}
                Err(e) => return Err(e),
            }
            self.left -= 1;
        }
        self.inner.read(frame)
    }
}

/// Errors of the frame sources. Every message starts with the input (file, image or device) it
/// concerns and says what was wrong and what was expected.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CaptureError {
    /// The input file or folder does not exist.
    #[error(
        "{name}: no such file or directory (expected a video file, a folder of images, /dev/videoN or camera:N)"
    )]
    NotFound {
        /// The input as named.
        name: String,
    },
    /// The device does not exist.
    #[error("{name}: no such device")]
    NoDevice {
        /// The device as named.
        name: String,
    },
    /// An I/O operation failed.
    #[error("{name}: {action}: {source}")]
    Io {
        /// The file or device concerned.
        name: String,
        /// What was being done.
        action: String,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// The input is malformed, or uses something facetrack does not read.
    #[error("{name}: {reason}")]
    Invalid {
        /// The file, image or device concerned.
        name: String,
        /// What was found and what was expected.
        reason: String,
    },
    /// The input kind is not available in this build or on this device.
    #[error("{name}: {reason}")]
    Unsupported {
        /// The input as named.
        name: String,
        /// What is missing and how to get it.
        reason: String,
    },
    /// A helper program (ffmpeg, ffprobe) could not be started.
    #[error("{name}: {program} not found {location} (needed to decode this file; install ffmpeg)")]
    ToolNotFound {
        /// The file that needed it.
        name: String,
        /// `ffmpeg` or `ffprobe`.
        program: String,
        /// "on PATH" or "at /the/configured/path".
        location: String,
    },
    /// A helper program failed.
    #[error("{name}: {what}: {stderr}")]
    ToolFailed {
        /// The file being decoded.
        name: String,
        /// What failed, e.g. "ffmpeg stopped with exit status 1 after 10 frames".
        what: String,
        /// The program's error output.
        stderr: String,
    },
    /// The MJPEG AVI reader failed (its message names the file).
    #[error(transparent)]
    Avi(#[from] AviError),
    /// One picture could not be decoded, or decoded to another size than the stream's; the
    /// source can go on with the next (see [`Source::read`]).
    #[error("{name}: frame {index}: {reason}")]
    BadPicture {
        /// The file or device concerned (for an image folder, the image file).
        name: String,
        /// The picture's index in the stream.
        index: u64,
        /// What the decoder said, or what was wrong and what was expected.
        reason: String,
    },
    /// A frame could not be read, and the stream ends there (a file cut short, a run of
    /// unusable pictures from a camera, a folder image of another size).
    #[error("{name}: frame {index}: {reason}")]
    Frame {
        /// The file or device concerned.
        name: String,
        /// The picture's index in the stream.
        index: u64,
        /// What was wrong and what was expected.
        reason: String,
    },
}

impl CaptureError {
    fn io(name: &str, action: impl Into<String>, source: io::Error) -> CaptureError {
        CaptureError::Io {
            name: name.to_string(),
            action: action.into(),
            source,
        }
    }

    fn invalid(name: &str, reason: impl Into<String>) -> CaptureError {
        CaptureError::Invalid {
            name: name.to_string(),
            reason: reason.into(),
        }
    }

    fn frame(name: &str, index: u64, reason: impl Into<String>) -> CaptureError {
        CaptureError::Frame {
            name: name.to_string(),
            index,
            reason: reason.into(),
        }
    }

    fn bad_picture(name: &str, index: u64, reason: impl Into<String>) -> CaptureError {
        CaptureError::BadPicture {
            name: name.to_string(),
            index,
            reason: reason.into(),
        }
    }

    /// A camera's unusable picture `index` (`bad_in_row` counts them, and is raised here): a
    /// [`CaptureError::BadPicture`] the pipeline skips, or, at [`MAX_BAD_CAMERA_PICTURES`] in a
    /// row, a [`CaptureError::Frame`] that ends the run.
    pub(crate) fn camera_picture(
        name: &str,
        index: u64,
        bad_in_row: &mut u32,
        reason: impl std::fmt::Display,
    ) -> CaptureError {
        *bad_in_row += 1;
        let bad = *bad_in_row;
        if bad >= MAX_BAD_CAMERA_PICTURES {
            CaptureError::frame(
                name,
                index,
                format!("{bad} unusable frames in a row; the last: {reason}"),
            )
        } else {
            CaptureError::bad_picture(name, index, reason.to_string())
        }
    }

    /// Whether this is [`CaptureError::BadPicture`]: one picture lost, the stream goes on.
    pub fn is_bad_picture(&self) -> bool {
        matches!(self, CaptureError::BadPicture { .. })
    }
}

/// Consecutive unusable pictures from a camera before a read fails (fewer are skipped).
pub(crate) const MAX_BAD_CAMERA_PICTURES: u32 = 30;

/// Settings of [`open_with`]. [`Default`] is [`CaptureOptions::from_env`]; a field's doc that
/// states a default ends with it (checked by `tests/doc_defaults.rs`).
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureOptions {
    /// The ffmpeg program: `$FACETRACK_FFMPEG` if set, else `ffmpeg` on PATH.
    pub ffmpeg: PathBuf,
    /// The ffprobe program: `$FACETRACK_FFPROBE` if set, else `ffprobe` on PATH.
    pub ffprobe: PathBuf,
    /// Frame rate assumed for [`Frame::stream_time_s`] when the input has none (image folders,
    /// Y4M with `F0:0`, ffmpeg inputs without a rate).
    /// Default: `30`.
    pub default_fps: f64,
}

impl CaptureOptions {
    /// The programs from `FACETRACK_FFMPEG` / `FACETRACK_FFPROBE` (else found on PATH).
    pub fn from_env() -> CaptureOptions {
        CaptureOptions::from_lookup(|var| std::env::var_os(var))
    }

    /// [`from_env`](Self::from_env) with `lookup` for the environment (an empty value counts
    /// as unset).
    fn from_lookup(lookup: impl Fn(&str) -> Option<std::ffi::OsString>) -> CaptureOptions {
        let program = |var: &str, default: &str| {
            lookup(var)
                .filter(|v| !v.is_empty())
                .map_or_else(|| PathBuf::from(default), PathBuf::from)
        };
        CaptureOptions {
            ffmpeg: program("FACETRACK_FFMPEG", "ffmpeg"),
            ffprobe: program("FACETRACK_FFPROBE", "ffprobe"),
            default_fps: 30.0,
        }
    }
}

impl Default for CaptureOptions {
    fn default() -> CaptureOptions {
        CaptureOptions::from_env()
    }
}

/// Opens INPUT: "/dev/videoN" (or any path under /dev/) -> V4L2 via the `v4l` crate;
/// "camera:N" -> nokhwa (only with cargo feature `nokhwa`, otherwise a clear error saying to rebuild
/// with `--features nokhwa`); a directory -> folder of images (PNG, JPEG, PNM, BMP, TIFF, WebP,
/// sorted by file name);
/// *.y4m -> our own Y4M reader; *.avi that is MJPEG -> AviReader; anything else (mp4, mov, non-MJPEG
/// avi, ...) -> ffmpeg subprocess.
///
/// Same as [`open_with`] with [`CaptureOptions::from_env`].
pub fn open(input: &str) -> Result<Box<dyn Source>, CaptureError> {
    open_with(input, &CaptureOptions::from_env())
}

/// Whether [`open`] takes `input` for a camera (`camera:N`, `/dev/...`), whose frames cannot
/// be read a second time.
pub fn is_camera(input: &str) -> bool {
    input.starts_with("camera:") || input.starts_with("/dev/")
}

/// [`open`] with explicit options (ffmpeg programs, assumed frame rate).
pub fn open_with(input: &str, options: &CaptureOptions) -> Result<Box<dyn Source>, CaptureError> {
    if input.is_empty() {
        return Err(CaptureError::invalid(
            "(empty input)",
            "no input named; expected a video file, a folder of images, /dev/videoN or camera:N",
        ));
    }
    if let Some(index) = input.strip_prefix("camera:") {
        return open_camera(input, index);
    }
    if is_camera(input) {
        return Ok(Box::new(v4l2::V4l2Source::open(input)?));
    }
    let path = Path::new(input);
    let meta = std::fs::metadata(path).map_err(|e| {
        if e.kind() == io::ErrorKind::NotFound {
            CaptureError::NotFound {
                name: input.to_string(),
            }
        } else {
            CaptureError::io(input, "reading file metadata", e)
        }
    })?;
    if meta.is_dir() {
        return Ok(Box::new(folder::FolderSource::open(
            input,
            options.default_fps,
        )?));
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("y4m") => Ok(Box::new(y4m::Y4mSource::open(input, options.default_fps)?)),
        Some("avi") => match avi::AviSource::open(input) {
            Ok(source) => Ok(Box::new(source)),
            // Not MJPEG (the only "unsupported" the header parser reports): let ffmpeg decode it.
            Err(AviError::Unsupported { .. }) => {
                Ok(Box::new(ffmpeg::FfmpegSource::open(input, options)?))
            }
            Err(e) => Err(e.into()),
        },
        _ => Ok(Box::new(ffmpeg::FfmpegSource::open(input, options)?)),
    }
}

/// `camera:N`: nokhwa when built with it, else an error saying how to get it.
fn open_camera(input: &str, index: &str) -> Result<Box<dyn Source>, CaptureError> {
    let Ok(index) = index.parse::<u32>() else {
        return Err(CaptureError::invalid(
            input,
            format!(
                "'{index}' is not a camera number; expected camera:N with N = 0, 1, ... (or a device path such as /dev/video0)"
            ),
        ));
    };
    #[cfg(feature = "nokhwa")]
    {
        Ok(Box::new(nokhwa::NokhwaSource::open(input, index)?))
    }
    #[cfg(not(feature = "nokhwa"))]
    {
        Err(CaptureError::Unsupported {
            name: input.to_string(),
            reason: format!(
                "camera inputs need the `nokhwa` feature, which this build of facetrack lacks; \
                 rebuild with `cargo build --release --features nokhwa`, or open the V4L2 device \
                 directly as /dev/video{index}"
            ),
        })
    }
}

/// Picture area limit for every source (8192 x 8192), so sizes from headers stay sane.
const MAX_PIXELS: u64 = 1 << 26;

/// `3 * width * height` as usize, or an error naming `name` when the size is zero or too large.
fn rgb_len(name: &str, width: u32, height: u32) -> Result<usize, CaptureError> {
    let pixels = u64::from(width) * u64::from(height);
    if pixels == 0 || pixels > MAX_PIXELS {
        return Err(CaptureError::invalid(
            name,
            format!("picture size {width}x{height}; expected between 1 and {MAX_PIXELS} pixels"),
        ));
    }
    usize::try_from(pixels * 3).map_err(|_| {
        CaptureError::invalid(
            name,
            format!("picture size {width}x{height} does not fit in memory"),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_from_environment() {
        let o = CaptureOptions::from_lookup(|var| match var {
            "FACETRACK_FFMPEG" => Some("/nonexistent".into()),
            "FACETRACK_FFPROBE" => Some("".into()),
            _ => None,
        });
        assert_eq!(o.ffmpeg, PathBuf::from("/nonexistent"));
        assert_eq!(o.ffprobe, PathBuf::from("ffprobe"));
        let o = CaptureOptions::from_lookup(|_| None);
        assert_eq!((o.ffmpeg.to_str(), o.default_fps), (Some("ffmpeg"), 30.0));
    }

    struct Live(SourceInfo);

    impl Source for Live {
        fn info(&self) -> &SourceInfo {
            &self.0
        }
        fn read(&mut self, _: &mut Frame) -> Result<bool, CaptureError> {
            Ok(false)
        }
    }

    #[test]
    fn a_camera_does_not_start_at_a_later_frame() {
        let live = || {
            Box::new(Live(SourceInfo {
                name: "/dev/video7".into(),
                width: 640,
                height: 480,
                fps: Some(30.0),
                frames: None,
                live: true,
            }))
        };
        let e = Skip::new(live(), 5).err().expect("refused").to_string();
        assert!(
            e.starts_with("/dev/video7") && e.contains("expected a recording"),
            "{e}"
        );
        assert!(Skip::new(live(), 0).is_ok());
    }
}
