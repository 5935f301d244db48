//! MJPEG AVI (RIFF) reader: random access to the JPEG pictures of the first video stream.
//!
//! Supports AVI 1.0 files (`RIFF 'AVI '` with `hdrl`, `movi`, optional `idx1`) and the OpenDML
//! extension (`RIFF 'AVIX'` chunks after the first RIFF, found by scanning their `movi` lists).
//! The index is taken from `idx1` when it is present and consistent, otherwise it is rebuilt by
//! scanning the `movi` list(s), descending into `LIST 'rec '`.
//!
//! Zero-length video chunks (or index entries) are dropped-frame placeholders: they are not
//! frames, but they occupy a time slot, so [`AviReader::timestamp`] of a stored picture is its
//! slot number (counting placeholders) divided by the frame rate.
//!
//! Every size read from the file is checked against the file length and its enclosing chunk;
//! malformed input yields an [`AviError`] that names the file and what was expected.
//!
//! A file cut short (a recording that was never finished: its RIFF chunk declares more bytes
//! than the file has) still opens if its headers are whole: its frames are the complete
//! pictures before the cut, and [`AviReader::truncation`] says what was cut. As a
//! [`Source`](super::Source), it delivers those frames and then fails naming the file, the
//! frame that is missing and the cut, so that a replay keeps what it could read. A whole
//! chunk whose JPEG picture does not decode (or decodes to another size than the header's) is
//! a [`CaptureError::BadPicture`](super::CaptureError::BadPicture): that picture is lost, the
//! reading goes on.

use std::fs::File;
use std::io::{self, BufReader, Cursor, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use image::ImageDecoder;
use image::codecs::jpeg::JpegDecoder;

/// Errors of the AVI reader and writer (and the JPEG helpers).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AviError {
    /// An I/O operation on the file failed.
    #[error("{}: {action}: {source}", path.display())]
    Io {
        /// The file (or stream label) concerned.
        path: PathBuf,
        /// What was being done, e.g. "opening for reading".
        action: String,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// The file is not a well-formed (MJPEG) AVI file.
    #[error("{}: {reason}", path.display())]
    Malformed {
        /// The file concerned.
        path: PathBuf,
        /// What was wrong and what was expected.
        reason: String,
    },
    /// The file or request is valid but not supported (codec, size limit).
    #[error("{}: {reason}", path.display())]
    Unsupported {
        /// The file (or stream label) concerned.
        path: PathBuf,
        /// What is not supported.
        reason: String,
    },
    /// A frame index past the number of stored pictures was requested.
    #[error("{}: frame {index} out of range (the file has {count} stored frames)", path.display())]
    FrameOutOfRange {
        /// The file concerned.
        path: PathBuf,
        /// The requested frame.
        index: usize,
        /// The number of stored pictures.
        count: usize,
    },
    /// A caller-supplied argument was invalid.
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// A JPEG picture could not be decoded.
    #[error("JPEG decoding failed: {0}")]
    Decode(#[source] image::ImageError),
    /// A JPEG picture decoded but its data stops before the end-of-image marker: it was cut
    /// short (an incomplete transfer from a camera, a file cut in copying), and the decoder
    /// greyed what is missing.
    #[error(
        "JPEG data cut short: no end-of-image marker after its last scan (expected FF D9 at the end)"
    )]
    CutShort,
    /// A JPEG picture could not be encoded.
    #[error("JPEG encoding failed: {0}")]
    Encode(#[source] image::ImageError),
    /// A line of an AVI's timestamp sidecar (`facetrack record`'s `*.ts.jsonl`, see
    /// [`super::record`]) is malformed.
    #[error("{}: line {line}: {reason}", path.display())]
    Timestamps {
        /// The sidecar file.
        path: PathBuf,
        /// The line, counting from 1.
        line: usize,
        /// What was wrong and what was expected.
        reason: String,
    },
}

/// Largest `hdrl` list we read into memory.
const MAX_HDRL_BYTES: u64 = 16 << 20;
/// Largest picture area [`decode_jpeg_rgb8`] accepts (8192 x 8192).
const MAX_DECODE_PIXELS: u64 = 1 << 26;
/// Plausible frame-rate range.
const MIN_FPS: f64 = 1e-3;
const MAX_FPS: f64 = 1e5;
/// `biCompression` / `fccHandler` codes accepted as MJPEG (compared case-insensitively).
const MJPEG_FOURCCS: [&[u8; 4]; 5] = [b"MJPG", b"JPEG", b"AVRN", b"DMB1", b"JPGL"];

/// One stored picture: where its chunk is and which time slot it occupies.
#[derive(Debug, Clone, Copy)]
struct FrameEntry {
    /// Absolute file offset of the chunk header (fourcc + size).
    chunk_pos: u64,
    /// Size of the JPEG data in bytes (never 0).
    size: u32,
    /// Index among all video chunks of the stream, including empty placeholders.
    slot: u64,
}

/// A video chunk as listed by `idx1` or a scan (size may be 0).
#[derive(Debug, Clone, Copy)]
struct VideoChunk {
    chunk_pos: u64,
    size: u32,
}

/// A chunk header found while walking a RIFF list.
#[derive(Debug, Clone, Copy)]
struct Chunk {
    fourcc: [u8; 4],
    /// Absolute offset of the chunk header.
    pos: u64,
    /// Absolute offset of the chunk data (for LIST: of the list type fourcc).
    data_pos: u64,
    size: u32,
    /// The list type for `RIFF`/`LIST` chunks.
    list_type: Option<[u8; 4]>,
    /// Cut by the end of a file cut short: `size` is what the file holds, not what the
    /// header declares.
    cut: bool,
}

impl Chunk {
    fn data_end(&self) -> u64 {
        // Cannot overflow: validated against the enclosing range when listed.
        self.data_pos + u64::from(self.size)
    }
}

/// Random-access reader of the pictures of an MJPEG AVI file.
#[derive(Debug)]
pub struct AviReader {
    path: PathBuf,
    file: File,
    width: u32,
    height: u32,
    fps: f64,
    /// The two accepted chunk ids of the video stream: `##dc` and `##db`.
    video_ids: [[u8; 4]; 2],
    frames: Vec<FrameEntry>,
    /// What was cut, for a file shorter than its RIFF chunk declares.
    truncation: Option<String>,
}

impl AviReader {
    /// Opens `path`, parses its headers and builds the frame index.
    pub fn open(path: &Path) -> Result<AviReader, AviError> {
        let file = File::open(path).map_err(|source| AviError::Io {
            path: path.to_path_buf(),
            action: "opening for reading".into(),
            source,
        })?;
        let file_len = file
            .metadata()
            .map_err(|source| AviError::Io {
                path: path.to_path_buf(),
                action: "reading file metadata".into(),
                source,
            })?
            .len();
        let mut parser = Parser {
            path,
            reader: BufReader::with_capacity(64 << 10, &file),
            pos: 0,
            file_len,
            cut: false,
        };
        let parsed = parser.parse()?;
        drop(parser);
        Ok(AviReader {
            path: path.to_path_buf(),
            file,
            width: parsed.width,
            height: parsed.height,
            fps: parsed.fps,
            video_ids: parsed.video_ids,
            frames: parsed.frames,
            truncation: parsed.truncation,
        })
    }

    /// For a file cut short (see the module doc), what was cut: its frames are the complete
    /// pictures before the cut. `None` for a whole file.
    pub fn truncation(&self) -> Option<&str> {
        self.truncation.as_deref()
    }

    /// The file this reader was opened from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Picture width in pixels (from the stream format, else the main header).
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Picture height in pixels (from the stream format, else the main header).
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Frame rate in frames per second (`strh` dwRate/dwScale, else `avih` dwMicroSecPerFrame).
    pub fn fps(&self) -> f64 {
        self.fps
    }

    /// Number of stored pictures (non-empty video chunks; dropped-frame placeholders excluded).
    pub fn frame_count(&self) -> usize {
        self.frames.len()
    }

    /// Presentation time of stored picture `i` in seconds: its time slot (counting dropped-frame
    /// placeholders) divided by [`fps`](Self::fps).
    ///
    /// For `i >= frame_count()` the time is extrapolated one slot per frame past the last stored
    /// picture, so `timestamp(frame_count())` is the end time of the last picture.
    pub fn timestamp(&self, i: usize) -> f64 {
        let slot = match self.frames.get(i) {
            Some(f) => f.slot,
            None => {
                let next = self.frames.last().map_or(0, |f| f.slot.saturating_add(1));
                let beyond = u64::try_from(i - self.frames.len()).unwrap_or(u64::MAX);
                next.saturating_add(beyond)
            }
        };
        slot as f64 / self.fps
    }

    /// Copies the JPEG bytes of stored picture `i` into `buf` (cleared first, capacity reused).
    pub fn read_frame(&mut self, i: usize, buf: &mut Vec<u8>) -> Result<(), AviError> {
        let entry = *self
            .frames
            .get(i)
            .ok_or_else(|| AviError::FrameOutOfRange {
                path: self.path.clone(),
                index: i,
                count: self.frames.len(),
            })?;
        let io_err = |source: io::Error| AviError::Io {
            path: self.path.clone(),
            action: format!("reading frame {i} at offset {}", entry.chunk_pos),
            source,
        };
        let mut file = &self.file;
        file.seek(SeekFrom::Start(entry.chunk_pos))
            .map_err(io_err)?;
        let mut header = [0u8; 8];
        file.read_exact(&mut header).map_err(io_err)?;
        let (fourcc, size) = split_header(&header);
        if !self.video_ids.contains(&fourcc) || size != entry.size {
            return Err(AviError::Malformed {
                path: self.path.clone(),
                reason: format!(
                    "frame {i}: expected chunk '{}' of {} bytes at offset {}, found '{}' of {size} bytes \
                     (file changed since it was opened?)",
                    fourcc_str(&self.video_ids[0]),
                    entry.size,
                    entry.chunk_pos,
                    fourcc_str(&fourcc),
                ),
            });
        }
        buf.clear();
        let want = usize::try_from(size).map_err(|_| AviError::Unsupported {
            path: self.path.clone(),
            reason: format!("frame {i} of {size} bytes does not fit in memory"),
        })?;
        buf.try_reserve_exact(want)
            .map_err(|_| AviError::Unsupported {
                path: self.path.clone(),
                reason: format!("cannot allocate {want} bytes for frame {i}"),
            })?;
        let got = file
            .take(u64::from(size))
            .read_to_end(buf)
            .map_err(io_err)?;
        if got != want {
            return Err(AviError::Malformed {
                path: self.path.clone(),
                reason: format!(
                    "frame {i}: truncated, expected {want} bytes at offset {}, got {got} \
                     (file changed since it was opened?)",
                    entry.chunk_pos + 8
                ),
            });
        }
        Ok(())
    }
}

/// Decodes a JPEG picture to packed RGB8 in `out` (resized, capacity reused); returns
/// `(width, height)`. Grayscale and alpha pictures are expanded/stripped to RGB.
pub fn decode_jpeg_rgb8(jpeg: &[u8], out: &mut Vec<u8>) -> Result<(u32, u32), AviError> {
    let decoder = JpegDecoder::new(Cursor::new(jpeg)).map_err(AviError::Decode)?;
    let (width, height) = decoder.dimensions();
    let pixels = u64::from(width) * u64::from(height);
    if pixels == 0 || pixels > MAX_DECODE_PIXELS {
        return Err(AviError::Unsupported {
            path: PathBuf::from("<jpeg>"),
            reason: format!(
                "JPEG picture of {width}x{height} pixels (expected between 1 and {MAX_DECODE_PIXELS} pixels)"
            ),
        });
    }
    let color = decoder.color_type();
    let bpp = u64::from(color.bytes_per_pixel());
    let too_big = || AviError::Unsupported {
        path: PathBuf::from("<jpeg>"),
        reason: format!("JPEG picture of {width}x{height} pixels does not fit in memory"),
    };
    // Bounded by MAX_DECODE_PIXELS * 4, so these conversions only fail on tiny address spaces.
    let n = usize::try_from(pixels).map_err(|_| too_big())?;
    let decoded_len = usize::try_from(decoder.total_bytes()).map_err(|_| too_big())?;
    let rgb_len = usize::try_from(pixels * 3).map_err(|_| too_big())?;
    if decoded_len != n * usize::try_from(bpp).map_err(|_| too_big())? {
        return Err(AviError::Unsupported {
            path: PathBuf::from("<jpeg>"),
            reason: format!("unsupported JPEG color type {color:?} (expected 8-bit gray or RGB)"),
        });
    }
    // No clear(): the decoder overwrites everything, so only newly grown bytes get zeroed.
    out.resize(decoded_len.max(rgb_len), 0);
    decoder
        .read_image(&mut out[..decoded_len])
        .map_err(AviError::Decode)?;
    match color {
        image::ColorType::Rgb8 => {}
        image::ColorType::L8 => {
            for i in (0..n).rev() {
                let v = out[i];
                out[3 * i..3 * i + 3].fill(v);
            }
        }
        image::ColorType::La8 => {
            for i in (0..n).rev() {
                let v = out[2 * i];
                out[3 * i..3 * i + 3].fill(v);
            }
        }
        image::ColorType::Rgba8 => {
            for i in 0..n {
                out.copy_within(4 * i..4 * i + 3, 3 * i);
            }
        }
        other => {
            return Err(AviError::Unsupported {
                path: PathBuf::from("<jpeg>"),
                reason: format!(
                    "unsupported JPEG color type {other:?} (expected 8-bit gray or RGB)"
                ),
            });
        }
    }
    out.truncate(rgb_len);
    if !jpeg_is_complete(jpeg) {
        return Err(AviError::CutShort);
    }
    Ok((width, height))
}

/// Whether a JPEG stream has its end-of-image marker (`FF D9`) after its last scan, with
/// nothing or padding after it. A picture cut short decodes without an error (the decoder
/// greys the rest), so this is how it is told. Inside a scan's entropy-coded data a 0xFF byte
/// is followed by 0x00 or a restart marker, so an `FF D9` after the last start-of-scan
/// (`FF DA`) is the real end. The common case (the stream ends with `FF D9`, perhaps followed
/// by zero bytes) is checked without a search.
pub fn jpeg_is_complete(jpeg: &[u8]) -> bool {
    let end = jpeg.len() - jpeg.iter().rev().take_while(|&&b| b == 0).count();
    if jpeg[..end].ends_with(&[0xFF, 0xD9]) {
        return true;
    }
    let marker = |m: u8| move |w: &[u8]| w == [0xFF, m];
    jpeg.windows(2)
        .rposition(marker(0xDA))
        .is_some_and(|sos| jpeg[sos + 2..].windows(2).any(marker(0xD9)))
}

/// Most a frame's `jpeg` buffer is given ahead of its picture: one odd, huge chunk must not
/// make every pooled frame hold that much.
const MAX_JPEG_RESERVE: usize = 8 << 20;

/// An [`AviReader`] as a [`Source`](super::Source): the stored pictures in order, decoded to
/// RGB8, each also handed out as stored ([`Frame::jpeg`](super::Frame::jpeg)).
/// `stream_time_s` is [`AviReader::timestamp`], unless a timestamp sidecar lies beside the file
/// ([`super::record::sidecar_path`]): then it is the sidecar's time of the picture, so that a
/// realtime replay of a recording keeps its original timing. A sidecar that disagrees with the
/// file on the number of pictures is warned about and used where it matches: pictures past its
/// last line are timed from its last time on at the file's frame rate, and lines past the
/// file's pictures are ignored (a recording whose sidecar lost its end still replays).
pub(super) struct AviSource {
    reader: AviReader,
    info: super::SourceInfo,
    next: usize,
    /// The sidecar's times, by stored picture (at most one per picture); `None` without one.
    times: Option<Vec<f64>>,
    /// The largest stored picture in bytes, up to [`MAX_JPEG_RESERVE`]: what a frame's `jpeg`
    /// buffer is given at once, so that it is not reallocated as the pictures' sizes vary.
    max_jpeg: usize,
}

impl AviSource {
    /// Opens `name` and its timestamp sidecar, if any; [`AviError::Unsupported`] means the file
    /// is an AVI but not MJPEG, [`AviError::Timestamps`] a malformed sidecar.
    pub(super) fn open(name: &str) -> Result<AviSource, AviError> {
        let reader = AviReader::open(Path::new(name))?;
        let sidecar = super::record::sidecar_path(Path::new(name));
        let mut times = super::record::read_timestamps_if_present(&sidecar)?;
        if let Some(t) = times.as_mut() {
            let count = reader.frame_count();
            if t.len() != count {
                tracing::warn!(
                    "{}: {} timestamps for the {count} pictures of {name}; {}",
                    sidecar.display(),
                    t.len(),
                    if t.len() > count {
                        "the lines past its pictures are ignored"
                    } else {
                        "the pictures past its last line are timed at the file's frame rate"
                    }
                );
                t.truncate(count);
            }
            tracing::debug!("{name}: timing from {}", sidecar.display());
        }
        let info = super::SourceInfo {
            name: name.to_string(),
            width: reader.width(),
            height: reader.height(),
            fps: Some(reader.fps()),
            frames: Some(reader.frame_count()),
            live: false,
        };
        let max_jpeg = reader.frames.iter().map(|f| f.size as usize).max();
        let max_jpeg = max_jpeg.unwrap_or(0).min(MAX_JPEG_RESERVE);
        Ok(AviSource {
            reader,
            info,
            next: 0,
            times,
            max_jpeg,
        })
    }

    /// The stream time of stored picture `i`: the sidecar's, else the file's.
    fn time(&self, i: usize) -> f64 {
        match self.times.as_deref() {
            Some(t) if i < t.len() => t[i],
            // Past the sidecar's end: its last time, then the file's time slots.
            Some(t) if !t.is_empty() => {
                let k = t.len() - 1;
                t[k] + self.reader.timestamp(i) - self.reader.timestamp(k)
            }
            _ => self.reader.timestamp(i),
        }
    }
}

impl super::Source for AviSource {
    fn info(&self) -> &super::SourceInfo {
        &self.info
    }

    fn read(&mut self, frame: &mut super::Frame) -> Result<bool, super::CaptureError> {
        let i = self.next;
        if i >= self.reader.frame_count() {
            return match self.reader.truncation() {
                // The frames before the cut are delivered; the end of a cut file is an error.
                Some(cut) => Err(super::CaptureError::frame(
                    &self.info.name,
                    i as u64,
                    format!("missing: {cut}; the {i} complete frames before the cut were read"),
                )),
                None => Ok(false),
            };
        }
        // Cleared first: a failed read must not leave an earlier picture's bytes behind.
        frame.jpeg.clear();
        frame.jpeg.reserve(self.max_jpeg);
        self.reader.read_frame(i, &mut frame.jpeg)?;
        // The chunk was read whole: whether or not its picture decodes, the next read goes
        // on with the next one.
        self.next += 1;
        let captured = std::time::Instant::now();
        let (ew, eh) = (self.info.width, self.info.height);
        // Set before decoding: a picture that fails to decode keeps its bytes and time
        // (Source::read).
        frame.set_meta(i as u64, self.time(i), captured, ew, eh);
        let name = &self.info.name;
        let (w, h) = decode_jpeg_rgb8(&frame.jpeg, &mut frame.rgb)
            .map_err(|e| super::CaptureError::bad_picture(name, i as u64, jpeg_error_reason(&e)))?;
        if (w, h) != (ew, eh) {
            return Err(super::CaptureError::bad_picture(
                name,
                i as u64,
                format!("JPEG picture is {w}x{h}, expected {ew}x{eh} as in the AVI header"),
            ));
        }
        Ok(true)
    }
}

/// What went wrong in [`decode_jpeg_rgb8`], without its placeholder path.
pub(super) fn jpeg_error_reason(e: &AviError) -> String {
    match e {
        AviError::Unsupported { reason, .. } => reason.clone(),
        other => other.to_string(),
    }
}

/// What [`Parser::parse`] produces.
struct Parsed {
    width: u32,
    height: u32,
    fps: f64,
    video_ids: [[u8; 4]; 2],
    frames: Vec<FrameEntry>,
    truncation: Option<String>,
}

/// The video stream's header information from `hdrl`.
struct StreamInfo {
    width: u32,
    height: u32,
    fps: f64,
    video_ids: [[u8; 4]; 2],
}

/// Header walker over the file; tracks the buffered reader's position to avoid needless seeks.
struct Parser<'a> {
    path: &'a Path,
    reader: BufReader<&'a File>,
    pos: u64,
    file_len: u64,
    /// The file is shorter than its RIFF chunk(s) declare: chunks cut by its end are kept
    /// (see [`Parser::list_chunks`]).
    cut: bool,
}

impl Parser<'_> {
    fn malformed(&self, reason: String) -> AviError {
        AviError::Malformed {
            path: self.path.to_path_buf(),
            reason,
        }
    }

    /// Reads exactly `buf.len()` bytes at absolute offset `pos`.
    fn read_at(&mut self, pos: u64, buf: &mut [u8]) -> Result<(), AviError> {
        let len = buf.len() as u64;
        match pos.checked_add(len) {
            Some(end) if end <= self.file_len => {}
            _ => {
                return Err(self.malformed(format!(
                    "truncated file: expected {len} bytes at offset {pos}, but the file is only {} bytes",
                    self.file_len
                )));
            }
        }
        // Short relative seeks keep the buffer; `self.pos == u64::MAX` forces an absolute seek.
        const NEAR: u64 = 1 << 20;
        let seek_result = if pos == self.pos {
            Ok(())
        } else if pos > self.pos && pos - self.pos < NEAR {
            self.reader.seek_relative((pos - self.pos) as i64)
        } else if pos < self.pos && self.pos - pos < NEAR {
            self.reader.seek_relative(-((self.pos - pos) as i64))
        } else {
            self.reader.seek(SeekFrom::Start(pos)).map(|_| ())
        };
        let result = seek_result.and_then(|()| self.reader.read_exact(buf));
        match result {
            Ok(()) => {
                self.pos = pos + len;
                Ok(())
            }
            Err(source) => {
                // Position unknown after a failed read: force a real seek next time.
                self.pos = u64::MAX;
                Err(AviError::Io {
                    path: self.path.to_path_buf(),
                    action: format!("reading {len} bytes at offset {pos}"),
                    source,
                })
            }
        }
    }

    /// Lists the chunks in `[start, end)` (a RIFF or LIST body after its type fourcc).
    ///
    /// A tail shorter than a chunk header is ignored; a chunk running past `end` is an error,
    /// unless `end` is the end of a file cut short (`self.cut`): then the cut chunk ends the
    /// list, its size clipped to what the file holds and `cut` set on it.
    fn list_chunks(&mut self, start: u64, end: u64, parent: &str) -> Result<Vec<Chunk>, AviError> {
        let mut chunks = Vec::new();
        let mut pos = start;
        while end.saturating_sub(pos) >= 8 {
            let mut header = [0u8; 8];
            self.read_at(pos, &mut header)?;
            let (fourcc, size) = split_header(&header);
            let data_pos = pos + 8;
            let data_end = data_pos + u64::from(size);
            if data_end > end && self.cut && end == self.file_len {
                let held = (end - data_pos) as u32; // < size, so it fits
                let is_list = &fourcc == b"LIST" || &fourcc == b"RIFF";
                let list_type = if is_list && held >= 4 {
                    let mut t = [0u8; 4];
                    self.read_at(data_pos, &mut t)?;
                    Some(t)
                } else {
                    None
                };
                if !is_list || list_type.is_some() {
                    chunks.push(Chunk {
                        fourcc,
                        pos,
                        data_pos,
                        size: held,
                        list_type,
                        cut: true,
                    });
                }
                break;
            }
            if data_end > end {
                let what = if data_end > self.file_len {
                    format!(
                        "the end of the file ({} bytes): truncated file?",
                        self.file_len
                    )
                } else {
                    format!("the end of its enclosing {parent} (offset {end})")
                };
                return Err(self.malformed(format!(
                    "chunk '{}' at offset {pos} declares {size} bytes, which runs past {what}",
                    fourcc_str(&fourcc)
                )));
            }
            let list_type = if &fourcc == b"LIST" || &fourcc == b"RIFF" {
                if size < 4 {
                    return Err(self.malformed(format!(
                        "{} chunk at offset {pos} declares {size} bytes (expected at least 4 for its list type)",
                        fourcc_str(&fourcc)
                    )));
                }
                let mut t = [0u8; 4];
                self.read_at(data_pos, &mut t)?;
                Some(t)
            } else {
                None
            };
            chunks.push(Chunk {
                fourcc,
                pos,
                data_pos,
                size,
                list_type,
                cut: false,
            });
            // Chunks are padded to even sizes; a missing final pad byte is tolerated.
            pos = data_end + u64::from(size & 1);
        }
        Ok(chunks)
    }

    fn parse(&mut self) -> Result<Parsed, AviError> {
        let mut head = [0u8; 12];
        if self.file_len < 12 {
            return Err(self.malformed(format!(
                "not a RIFF AVI file (expected 'RIFF....AVI ', but the file is only {} bytes)",
                self.file_len
            )));
        }
        self.read_at(0, &mut head)?;
        let (riff, riff_size) = split_header(&head[..8]);
        let form = fourcc_at(&head, 8);
        if &riff != b"RIFF" || &form != b"AVI " {
            return Err(self.malformed(format!(
                "not a RIFF AVI file (expected 'RIFF....AVI ', found '{}....{}')",
                fourcc_str(&riff),
                fourcc_str(&form)
            )));
        }
        let mut riff_end = 8 + u64::from(riff_size);
        if riff_size < 4 {
            return Err(self.malformed(format!(
                "RIFF chunk declares {riff_size} bytes (expected at least 4; unfinished recording?)"
            )));
        }
        let mut truncation = None;
        if riff_end > self.file_len {
            // Cut short: the complete pictures before the cut are its frames.
            truncation = Some(format!(
                "truncated file: the RIFF chunk declares {riff_size} bytes (ending at \
                 offset {riff_end}) but the file is only {} bytes",
                self.file_len
            ));
            self.cut = true;
            riff_end = self.file_len;
        }

        let top = self.list_chunks(12, riff_end, "'RIFF' chunk")?;
        let hdrl = top
            .iter()
            .find(|c| &c.fourcc == b"LIST" && c.list_type == Some(*b"hdrl"))
            .copied()
            .ok_or_else(|| {
                self.malformed("no header list (expected a LIST 'hdrl' inside RIFF 'AVI ')".into())
            })?;
        if hdrl.cut {
            return Err(self.malformed(format!(
                "truncated file: the header list (LIST 'hdrl' at offset {}) is cut by the end \
                 of the file ({} bytes)",
                hdrl.pos, self.file_len
            )));
        }
        let stream = self.parse_hdrl(&hdrl)?;

        let mut movis: Vec<Chunk> = top
            .iter()
            .filter(|c| &c.fourcc == b"LIST" && c.list_type == Some(*b"movi"))
            .copied()
            .collect();
        let Some(first_movi) = movis.first().copied() else {
            return Err(
                self.malformed("no data list (expected a LIST 'movi' inside RIFF 'AVI ')".into())
            );
        };
        // A cut index is not used: the scan finds the pictures before the cut.
        let idx1 = top.iter().find(|c| &c.fourcc == b"idx1" && !c.cut).copied();

        // OpenDML: further RIFF 'AVIX' chunks, each with its own LIST 'movi'.
        let mut avix_count = 0usize;
        let mut pos = riff_end + u64::from(riff_size & 1);
        while self.file_len.saturating_sub(pos) >= 12 {
            let mut h = [0u8; 12];
            self.read_at(pos, &mut h)?;
            let (id, size) = split_header(&h[..8]);
            let form = fourcc_at(&h, 8);
            if &id != b"RIFF" || &form != b"AVIX" {
                tracing::warn!(
                    path = %self.path.display(),
                    offset = pos,
                    "ignoring {} trailing bytes after the RIFF chunk(s)",
                    self.file_len - pos
                );
                break;
            }
            let mut end = pos + 8 + u64::from(size);
            if size < 4 {
                return Err(self.malformed(format!(
                    "RIFF 'AVIX' chunk at offset {pos} declares {size} bytes (expected at least 4)"
                )));
            }
            if end > self.file_len {
                truncation = Some(format!(
                    "truncated file: RIFF 'AVIX' chunk at offset {pos} declares {size} \
                     bytes (ending at offset {end}) but the file is only {} bytes",
                    self.file_len
                ));
                self.cut = true;
                end = self.file_len;
            }
            let inner = self.list_chunks(pos + 12, end, "'RIFF' 'AVIX' chunk")?;
            movis.extend(
                inner
                    .iter()
                    .filter(|c| &c.fourcc == b"LIST" && c.list_type == Some(*b"movi")),
            );
            avix_count += 1;
            pos = end + u64::from(size & 1);
        }

        // idx1 only covers the first RIFF, so OpenDML files are always scanned.
        let from_idx1 = match idx1 {
            Some(idx1) if avix_count == 0 => self.read_idx1(&idx1, &first_movi, &stream)?,
            _ => None,
        };
        let chunks = match from_idx1 {
            Some(chunks) => chunks,
            None => {
                let mut chunks = Vec::new();
                for movi in &movis {
                    self.scan_movi(movi, &stream, &mut chunks, 0)?;
                }
                chunks
            }
        };

        let frames = chunks
            .iter()
            .enumerate()
            .filter(|(_, c)| c.size > 0)
            .map(|(slot, c)| FrameEntry {
                chunk_pos: c.chunk_pos,
                size: c.size,
                slot: slot as u64,
            })
            .collect();
        Ok(Parsed {
            width: stream.width,
            height: stream.height,
            fps: stream.fps,
            video_ids: stream.video_ids,
            frames,
            truncation,
        })
    }

    /// Parses `LIST 'hdrl'`: `avih` and the first video stream's `strh`/`strf`.
    fn parse_hdrl(&mut self, hdrl: &Chunk) -> Result<StreamInfo, AviError> {
        let body_len = u64::from(hdrl.size) - 4;
        if body_len > MAX_HDRL_BYTES {
            return Err(self.malformed(format!(
                "header list 'hdrl' is {body_len} bytes (expected at most {MAX_HDRL_BYTES})"
            )));
        }
        // Bounded by MAX_HDRL_BYTES above.
        let mut body = vec![0u8; body_len as usize];
        self.read_at(hdrl.data_pos + 4, &mut body)?;
        let base = hdrl.data_pos + 4;
        let chunks = slice_chunks(&body).map_err(|(off, what)| {
            self.malformed(format!(
                "in LIST 'hdrl': chunk at offset {} {what}",
                base + off as u64
            ))
        })?;

        let avih = chunks
            .iter()
            .find(|(fcc, _, _)| fcc == b"avih")
            .map(|(_, data, _)| *data)
            .ok_or_else(|| {
                self.malformed("no main header (expected an 'avih' chunk in LIST 'hdrl')".into())
            })?;
        if avih.len() < 40 {
            return Err(self.malformed(format!(
                "'avih' chunk is {} bytes (expected 56)",
                avih.len()
            )));
        }
        let us_per_frame = le_u32(avih, 0);
        let avih_width = le_u32(avih, 32);
        let avih_height = le_u32(avih, 36);

        // Find the first video stream; its number gives the chunk ids '##dc' / '##db'.
        let mut stream_no = 0usize;
        let mut video = None;
        for (fcc, data, off) in &chunks {
            if fcc != b"LIST" || data.get(..4) != Some(b"strl".as_slice()) {
                continue;
            }
            let body = data.get(4..).unwrap_or_default();
            let sub = slice_chunks(body).map_err(|(o, what)| {
                self.malformed(format!(
                    "in LIST 'strl': chunk at offset {} {what}",
                    base + (*off + 12 + o) as u64
                ))
            })?;
            let strh = sub
                .iter()
                .find(|(f, _, _)| f == b"strh")
                .map(|(_, d, _)| *d);
            if let Some(strh) = strh
                && strh.get(..4) == Some(b"vids".as_slice())
            {
                let strf = sub
                    .iter()
                    .find(|(f, _, _)| f == b"strf")
                    .map(|(_, d, _)| *d);
                video = Some((stream_no, strh, strf));
                break;
            }
            stream_no += 1;
        }
        let Some((stream_no, strh, strf)) = video else {
            return Err(self.malformed(
                "no video stream (expected a LIST 'strl' whose 'strh' has fccType 'vids')".into(),
            ));
        };
        if stream_no > 99 {
            return Err(self.malformed(format!(
                "video stream number {stream_no} (expected at most 99 streams)"
            )));
        }
        if strh.len() < 36 {
            return Err(self.malformed(format!(
                "video 'strh' chunk is {} bytes (expected 56)",
                strh.len()
            )));
        }
        let handler = fourcc_at(strh, 4);
        let scale = le_u32(strh, 20);
        let rate = le_u32(strh, 24);

        let (mut width, mut height, codec) = match strf {
            Some(strf) if strf.len() >= 20 => {
                let w = le_u32(strf, 4) as i32;
                let h = le_u32(strf, 8) as i32;
                (w.unsigned_abs(), h.unsigned_abs(), fourcc_at(strf, 16))
            }
            Some(strf) => {
                return Err(self.malformed(format!(
                    "video 'strf' chunk is {} bytes (expected a 40-byte BITMAPINFOHEADER)",
                    strf.len()
                )));
            }
            None => (0, 0, handler),
        };
        if !MJPEG_FOURCCS.iter().any(|m| m.eq_ignore_ascii_case(&codec)) {
            return Err(AviError::Unsupported {
                path: self.path.to_path_buf(),
                reason: format!(
                    "unsupported video codec '{}' (expected MJPEG, 'MJPG')",
                    fourcc_str(&codec)
                ),
            });
        }
        if width == 0 || height == 0 {
            width = avih_width;
            height = avih_height;
        }
        if !(1..=65535).contains(&width) || !(1..=65535).contains(&height) {
            return Err(self.malformed(format!(
                "implausible picture size {width}x{height} (expected 1..=65535 pixels per side)"
            )));
        }

        let fps = if rate > 0 && scale > 0 {
            let fps = f64::from(rate) / f64::from(scale);
            if !(MIN_FPS..=MAX_FPS).contains(&fps) {
                return Err(self.malformed(format!(
                    "implausible frame rate {fps} fps from 'strh' dwRate/dwScale = {rate}/{scale} \
                     (expected {MIN_FPS} to {MAX_FPS} fps)"
                )));
            }
            fps
        } else if us_per_frame > 0 {
            let fps = 1e6 / f64::from(us_per_frame);
            if !(MIN_FPS..=MAX_FPS).contains(&fps) {
                return Err(self.malformed(format!(
                    "implausible frame rate {fps} fps from 'avih' dwMicroSecPerFrame = {us_per_frame} \
                     (expected {MIN_FPS} to {MAX_FPS} fps)"
                )));
            }
            fps
        } else {
            return Err(self.malformed(format!(
                "no frame rate (expected non-zero 'strh' dwRate/dwScale, found {rate}/{scale}, \
                 or 'avih' dwMicroSecPerFrame, found 0)"
            )));
        };

        let digits = [b'0' + (stream_no / 10) as u8, b'0' + (stream_no % 10) as u8];
        let video_ids = [
            [digits[0], digits[1], b'd', b'c'],
            [digits[0], digits[1], b'd', b'b'],
        ];
        Ok(StreamInfo {
            width,
            height,
            fps,
            video_ids,
        })
    }

    /// Reads the video entries of `idx1`; `None` when it has none or does not match the file
    /// (the caller then scans `movi`).
    fn read_idx1(
        &mut self,
        idx1: &Chunk,
        movi: &Chunk,
        stream: &StreamInfo,
    ) -> Result<Option<Vec<VideoChunk>>, AviError> {
        let n = u64::from(idx1.size) / 16;
        // (offset, size) as stored; bounded by the idx1 size, itself bounded by the file size.
        let mut raw: Vec<(u32, u32)> = Vec::new();
        let mut entry = [0u8; 16];
        for k in 0..n {
            self.read_at(idx1.data_pos + 16 * k, &mut entry)?;
            let ckid = fourcc_at(&entry, 0);
            if stream.video_ids.contains(&ckid) {
                raw.push((le_u32(&entry, 8), le_u32(&entry, 12)));
            }
        }
        let (Some(&first), Some(&last)) = (raw.first(), raw.last()) else {
            tracing::debug!(path = %self.path.display(), "idx1 has no video entries; scanning 'movi'");
            return Ok(None);
        };

        // Offsets are normally relative to the 'movi' fourcc; some writers store absolute ones.
        let movi_fcc = movi.data_pos;
        let movi_end = movi.data_end();
        let mut chosen = None;
        for base in [movi_fcc, 0] {
            if self.idx1_entry_matches(base, first, stream, movi_fcc, movi_end)?
                && self.idx1_entry_matches(base, last, stream, movi_fcc, movi_end)?
            {
                chosen = Some(base);
                break;
            }
        }
        let Some(base) = chosen else {
            tracing::warn!(
                path = %self.path.display(),
                "idx1 entries do not point at video chunks; rebuilding the index by scanning 'movi'"
            );
            return Ok(None);
        };
        let mut chunks = Vec::with_capacity(raw.len());
        for (offset, size) in raw {
            let chunk_pos = base + u64::from(offset);
            let end = chunk_pos + 8 + u64::from(size);
            if chunk_pos < movi_fcc + 4 || end > movi_end {
                tracing::warn!(
                    path = %self.path.display(),
                    offset = chunk_pos,
                    size,
                    "idx1 entry outside LIST 'movi'; rebuilding the index by scanning 'movi'"
                );
                return Ok(None);
            }
            chunks.push(VideoChunk { chunk_pos, size });
        }
        Ok(Some(chunks))
    }

    /// Whether the chunk header at `base + offset` is a video chunk of `size` bytes inside movi.
    fn idx1_entry_matches(
        &mut self,
        base: u64,
        (offset, size): (u32, u32),
        stream: &StreamInfo,
        movi_fcc: u64,
        movi_end: u64,
    ) -> Result<bool, AviError> {
        let pos = base + u64::from(offset);
        if pos < movi_fcc + 4 || pos + 8 + u64::from(size) > movi_end {
            return Ok(false);
        }
        let mut header = [0u8; 8];
        self.read_at(pos, &mut header)?;
        let (fcc, found_size) = split_header(&header);
        Ok(stream.video_ids.contains(&fcc) && found_size == size)
    }

    /// Appends the video chunks of a `movi` (or `rec `) list, in file order.
    fn scan_movi(
        &mut self,
        list: &Chunk,
        stream: &StreamInfo,
        out: &mut Vec<VideoChunk>,
        depth: u32,
    ) -> Result<(), AviError> {
        if depth > 8 {
            return Err(self.malformed(format!(
                "LIST nesting deeper than 8 levels at offset {} (expected 'movi' > 'rec ' > chunks)",
                list.pos
            )));
        }
        let name = format!(
            "LIST '{}' at offset {}",
            fourcc_str(&list.list_type.unwrap_or(*b"????")),
            list.pos
        );
        for c in self.list_chunks(list.data_pos + 4, list.data_end(), &name)? {
            if &c.fourcc == b"LIST" {
                if c.list_type == Some(*b"rec ") {
                    self.scan_movi(&c, stream, out, depth + 1)?;
                }
            } else if c.cut {
                // A picture cut by the end of the file is not a frame.
            } else if stream.video_ids.contains(&c.fourcc) {
                out.push(VideoChunk {
                    chunk_pos: c.pos,
                    size: c.size,
                });
            }
        }
        Ok(())
    }
}

/// A chunk of an in-memory list: fourcc, data, offset of its header within the list.
type MemChunk<'a> = ([u8; 4], &'a [u8], usize);

/// Splits a chunk list held in memory into `(fourcc, data, offset of header)`; on error returns
/// the offending offset and a description.
fn slice_chunks(body: &[u8]) -> Result<Vec<MemChunk<'_>>, (usize, String)> {
    let mut out = Vec::new();
    let mut off = 0usize;
    while body.len().saturating_sub(off) >= 8 {
        let header = body.get(off..off + 8).unwrap_or_default();
        let (fcc, size) = split_header(header);
        let start = off + 8;
        let end = usize::try_from(size)
            .ok()
            .and_then(|s| start.checked_add(s))
            .filter(|&e| e <= body.len())
            .ok_or_else(|| {
                (
                    off,
                    format!(
                        "('{}') declares {size} bytes, which runs past the end of its list ({} bytes left)",
                        fourcc_str(&fcc),
                        body.len() - start
                    ),
                )
            })?;
        out.push((fcc, body.get(start..end).unwrap_or_default(), off));
        // Pad to even size; past the end simply ends the loop.
        off = end + usize::from(size & 1 == 1);
    }
    Ok(out)
}

/// Reads a little-endian u32 at `off`; 0 when out of range (callers check lengths first).
fn le_u32(data: &[u8], off: usize) -> u32 {
    data.get(off..off + 4)
        .and_then(|b| b.try_into().ok())
        .map_or(0, u32::from_le_bytes)
}

/// The fourcc at `off` (zeros when out of range).
fn fourcc_at(data: &[u8], off: usize) -> [u8; 4] {
    data.get(off..off + 4)
        .and_then(|b| b.try_into().ok())
        .unwrap_or([0; 4])
}

/// Splits an 8-byte chunk header into fourcc and size.
fn split_header(header: &[u8]) -> ([u8; 4], u32) {
    (fourcc_at(header, 0), le_u32(header, 4))
}

/// A fourcc for messages: printable ASCII as is, other bytes as `\xNN`.
fn fourcc_str(fcc: &[u8; 4]) -> String {
    fcc.iter()
        .map(|&b| {
            if (0x20..0x7f).contains(&b) {
                (b as char).to_string()
            } else {
                format!("\\x{b:02x}")
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fourcc_str_escapes_binary() {
        assert_eq!(fourcc_str(b"00dc"), "00dc");
        assert_eq!(fourcc_str(&[0, b'A', 0xff, b' ']), "\\x00A\\xff ");
    }

    #[test]
    fn slice_chunks_pads_and_rejects_overrun() {
        let mut body = Vec::new();
        body.extend_from_slice(b"abcd\x03\0\0\0xyz\0");
        body.extend_from_slice(b"efgh\x01\0\0\0q");
        let chunks = slice_chunks(&body).unwrap();
        assert_eq!(chunks.len(), 2);
        assert_eq!(chunks[0].1, b"xyz");
        assert_eq!(chunks[1].1, b"q");
        assert_eq!(chunks[1].2, 12);
        let bad = b"abcd\xff\0\0\0xy";
        assert!(slice_chunks(bad).is_err());
    }

    #[test]
    fn a_jpeg_cut_short_is_told_from_a_whole_one() {
        let (w, h) = (64u32, 48u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 37 % 251) as u8).collect();
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
            .encode(&rgb, w, h, image::ExtendedColorType::Rgb8)
            .unwrap();
        let mut out = Vec::new();
        assert_eq!(decode_jpeg_rgb8(&jpeg, &mut out).unwrap(), (w, h));
        // Padding after the end marker is whole.
        let mut padded = jpeg.clone();
        padded.extend_from_slice(&[0; 7]);
        assert_eq!(decode_jpeg_rgb8(&padded, &mut out).unwrap(), (w, h));
        padded.extend_from_slice(&[0xFF, 0xFF, 3]);
        assert!(jpeg_is_complete(&padded));
        // Cut in its scan, or its end marker zeroed (a camera's buffer part-filled): refused,
        // though the decoder alone would take it.
        let cut = &jpeg[..jpeg.len() * 2 / 3];
        assert!(matches!(
            decode_jpeg_rgb8(cut, &mut out),
            Err(AviError::CutShort)
        ));
        let mut zeroed = jpeg.clone();
        let n = zeroed.len();
        zeroed[n - 40..].fill(0);
        assert!(matches!(
            decode_jpeg_rgb8(&zeroed, &mut out),
            Err(AviError::CutShort)
        ));
    }

    #[test]
    fn decode_rejects_garbage() {
        let mut out = Vec::new();
        assert!(matches!(
            decode_jpeg_rgb8(b"not a jpeg", &mut out),
            Err(AviError::Decode(_))
        ));
        assert!(decode_jpeg_rgb8(&[], &mut out).is_err());
    }
}
