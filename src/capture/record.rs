//! Recording what a source delivers (`facetrack record`), to replay it later with the original
//! timing.
//!
//! # The files
//!
//! `OUT` (a name ending in `.avi`, ASCII case ignored, so that [`open`](super::open) reads it
//! back as MJPEG AVI) is an MJPEG AVI as [`AviWriter`] writes it, one stored picture per
//! picture the source delivered:
//! - a picture the source received as a JPEG (MJPEG cameras, MJPEG AVI files:
//!   [`Frame::jpeg`]) is stored byte for byte as it came;
//! - any other (YUYV cameras, Y4M, image folders, ffmpeg) is its RGB encoded as a baseline JPEG
//!   of [`RecordOptions::jpeg_quality`].
//!
//! The AVI header's frame rate is the source's ([`SourceInfo::fps`], 30 when it has none);
//! the real times are in the sidecar.
//!
//! The timestamp sidecar is named from `OUT` by [`sidecar_path`]: `OUT`'s file name less a
//! final `.avi`, then less a final `.mjpeg` (ASCII case ignored), plus `.ts.jsonl`, in the same
//! folder: `session.mjpeg.avi` -> `session.ts.jsonl`, `clip.avi` -> `clip.ts.jsonl`. It holds
//! one JSON object per line, one line per stored picture, in the AVI's order:
//!
//! ```text
//! {"frame":0,"t":0.0}
//! {"frame":1,"t":0.033316}
//! ```
//!
//! - `frame`: the picture's index among the AVI's stored pictures (0, 1, 2, ..., as
//!   [`AviReader`](super::avi::AviReader) numbers them; every line's is its predecessor's + 1).
//! - `t`: the picture's capture time in seconds since the first stored picture's: the source's
//!   [`Frame::stream_time_s`] less the first picture's (a camera's driver timestamp or dequeue
//!   instant, both monotonic; a file's presentation time). Never less than the line before's (a
//!   time that went backwards is stored as its predecessor's, with a warning).
//!
//! Readers ignore other fields, so that later writers may add some.
//!
//! # Replay
//!
//! The MJPEG AVI source reads the sidecar beside the file ([`read_timestamps_if_present`]) and
//! uses its times as `stream_time_s`, by which `track --realtime` and `bench` pace the frames:
//! a replay delivers the pictures at the gaps the camera delivered them. A malformed sidecar is
//! an [`AviError::Timestamps`] naming the file and the line; one whose number of lines
//! disagrees with the AVI's pictures is warned about and used where it matches (see the AVI
//! source).
//!
//! # Damaged pictures, errors and the end
//!
//! A picture the source could not decode ([`CaptureError::is_bad_picture`]) is stored as it
//! came when the source hands out its JPEG bytes (and they start like a JPEG), with a warning:
//! the replay then meets the same damaged picture the live tracker met, and skips it the same
//! way. One without JPEG bytes (a corrupt YUYV buffer, a damaged image in a folder) is skipped
//! with a warning. Both are counted ([`RecordSummary`]).
//!
//! The recording ends at the end of the input, at [`RecordOptions::max_frames`] or
//! [`RecordOptions::max_seconds`], or when `stop` is raised (Ctrl-C in the command line);
//! a source error after `stop` was raised (an ffmpeg child that got the same Ctrl-C) counts as
//! that stop. Whatever ends it, an error included, the AVI is finished (index and header sizes
//! written) and the sidecar flushed before [`record`] returns, so every picture stored is kept;
//! only an I/O error writing the AVI itself (a full disk) leaves it unfinished, and the error
//! says so.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::avi::AviError;
use super::{CaptureError, Frame, Source, SourceInfo};
use crate::output::avi::{AviWriter, encode_jpeg_rgb8};

/// The frame rate written into the AVI header when the source has none.
const DEFAULT_FPS: f64 = 30.0;
/// The JPEG start-of-image marker: what the AVI writer accepts as a picture.
const SOI: [u8; 2] = [0xff, 0xd8];
/// Longest sleep of the realtime pacing between two looks at the stop flag.
const STOP_POLL: Duration = Duration::from_millis(20);

/// One line of the timestamp sidecar (the schema in the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TimeRecord {
    /// The picture's index among the AVI's stored pictures.
    pub frame: u64,
    /// Its capture time in seconds since the first stored picture's.
    pub t: f64,
}

/// Settings of [`record`]. `RecordOptions::default()` sets no limit, no pacing and quality 90.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordOptions {
    /// Stop once this many pictures are stored (`None`: no limit).
    pub max_frames: Option<u64>,
    /// Store only the pictures captured less than this many seconds after the first (the
    /// sidecar's `t`), then stop (`None`: no limit).
    pub max_seconds: Option<f64>,
    /// Deliver a file's pictures at their own timing (their `stream_time_s`), as a camera
    /// would, rather than as fast as they are read: how to record a replay. Live sources
    /// deliver at their own pace anyway.
    pub realtime: bool,
    /// Quality (1..=100) of the JPEG encoding of pictures the source did not deliver as JPEG:
    /// 90, as `synth` writes.
    pub jpeg_quality: u8,
}

impl Default for RecordOptions {
    fn default() -> RecordOptions {
        RecordOptions {
            max_frames: None,
            max_seconds: None,
            realtime: false,
            jpeg_quality: 90,
        }
    }
}

/// Why a recording ended (without an error).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecordEnd {
    /// The source had no more pictures.
    EndOfInput,
    /// [`RecordOptions::max_frames`] pictures were stored.
    FrameLimit,
    /// The next picture came at or past [`RecordOptions::max_seconds`].
    TimeLimit,
    /// The stop flag was raised (Ctrl-C).
    Stopped,
}

/// What [`record`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordSummary {
    /// The AVI written.
    pub avi: PathBuf,
    /// Its timestamp sidecar.
    pub timestamps: PathBuf,
    /// Pictures stored: the AVI's frames and the sidecar's lines.
    pub frames: u64,
    /// Of those, pictures stored byte for byte as the source received them (JPEG), damaged ones
    /// included.
    pub as_received: u64,
    /// Of those, pictures encoded from the source's RGB.
    pub encoded: u64,
    /// Of those, damaged pictures (the source could not decode them) stored as they came.
    pub bad_stored: u64,
    /// Damaged pictures the source had no JPEG bytes for: skipped, not stored.
    pub bad_skipped: u64,
    /// The last stored picture's `t`, seconds (0 with none or one).
    pub duration_s: f64,
    /// Why it ended.
    pub end: RecordEnd,
}

/// Errors of [`record`]. Each names the file concerned; those that come after the output was
/// created say how many pictures were kept.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordError {
    /// An option is out of range.
    #[error("{0}")]
    Options(String),
    /// The output is not named `*.avi`.
    #[error(
        "{}: expected an output file name ending in .avi (e.g. session.mjpeg.avi), which `facetrack track` reads back as MJPEG AVI",
        .0.display()
    )]
    OutputName(PathBuf),
    /// The output (or its sidecar) is the input's own file.
    #[error("{}: is the input's own {what}; record to another file", path.display())]
    SameFile {
        /// The output file.
        path: PathBuf,
        /// "file" or "timestamp sidecar".
        what: &'static str,
    },
    /// The AVI could not be created, written or finished.
    #[error("{}: {reason}", path.display())]
    Avi {
        /// The AVI.
        path: PathBuf,
        /// What failed, and what became of the pictures stored so far.
        reason: String,
        /// The writer's error.
        #[source]
        source: AviError,
    },
    /// The sidecar could not be created or written.
    #[error("{}: {action}: {source}", path.display())]
    Sidecar {
        /// The sidecar.
        path: PathBuf,
        /// What was being done, and what became of the pictures stored so far.
        action: String,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// The source failed; the pictures stored before were kept and the files finished.
    #[error("{}: recording stopped after {frames} stored pictures, which are kept: {source}", out.display())]
    Source {
        /// The AVI.
        out: PathBuf,
        /// Pictures kept.
        frames: u64,
        /// The source's error (it names the input).
        #[source]
        source: CaptureError,
    },
    /// The source delivered a picture of another size than it announced (the AVI has one).
    #[error(
        "{}: recording stopped after {frames} stored pictures, which are kept: {input}: frame {seq} is {width}x{height}, expected {expected_w}x{expected_h} as the source announced",
        out.display()
    )]
    FrameSize {
        /// The AVI.
        out: PathBuf,
        /// Pictures kept.
        frames: u64,
        /// The input.
        input: String,
        /// The source's frame number.
        seq: u64,
        /// The picture's size.
        width: u32,
        /// The picture's size.
        height: u32,
        /// The announced size.
        expected_w: u32,
        /// The announced size.
        expected_h: u32,
    },
}

/// The timestamp sidecar of the AVI `avi` (the rule in the module doc):
/// `dir/x.mjpeg.avi` -> `dir/x.ts.jsonl`.
pub fn sidecar_path(avi: &Path) -> PathBuf {
    let name = avi.file_name().map(|n| n.to_string_lossy().into_owned());
    let name = name.unwrap_or_default();
    let stem = strip_suffix_ignore_case(&name, ".avi");
    let stem = strip_suffix_ignore_case(stem, ".mjpeg");
    avi.with_file_name(format!("{stem}.ts.jsonl"))
}

fn strip_suffix_ignore_case<'a>(s: &'a str, suffix: &str) -> &'a str {
    let n = s.len().saturating_sub(suffix.len());
    match s.get(n..) {
        Some(tail) if n > 0 && tail.eq_ignore_ascii_case(suffix) => &s[..n],
        _ => s,
    }
}

/// Reads the timestamp sidecar `path`: every line's `t`, in order. Blank lines are skipped.
/// A line that is not a JSON object with `frame` (its predecessor's + 1, from 0) and a finite
/// `t` no less than its predecessor's is an [`AviError::Timestamps`] naming the file and the
/// line.
pub fn read_timestamps(path: &Path) -> Result<Vec<f64>, AviError> {
    let bytes = std::fs::read(path).map_err(|source| AviError::Io {
        path: path.to_path_buf(),
        action: "reading the timestamp sidecar".into(),
        source,
    })?;
    parse_timestamps(path, &bytes)
}

/// [`read_timestamps`], or `None` when there is no file at `path`.
pub fn read_timestamps_if_present(path: &Path) -> Result<Option<Vec<f64>>, AviError> {
    match std::fs::metadata(path) {
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(None),
        _ => read_timestamps(path).map(Some),
    }
}

fn parse_timestamps(path: &Path, bytes: &[u8]) -> Result<Vec<f64>, AviError> {
    let mut times: Vec<f64> = Vec::new();
    for (k, line) in bytes.split(|&b| b == b'\n').enumerate() {
        let bad = |reason: String| AviError::Timestamps {
            path: path.to_path_buf(),
            line: k + 1,
            reason,
        };
        let Ok(text) = std::str::from_utf8(line) else {
            return Err(bad("not UTF-8 text".into()));
        };
        let text = text.trim();
        if text.is_empty() {
            continue;
        }
        let expected = times.len();
        let shape = format!(r#"expected a JSON object such as {{"frame": {expected}, "t": 0.5}}"#);
        let value: serde_json::Value = serde_json::from_str(text).map_err(|e| {
            // serde's position counts within this line, which the message already names.
            let msg = e.to_string();
            let msg = msg
                .rsplit_once(" at line ")
                .map_or(msg.as_str(), |(m, _)| m);
            bad(format!(
                "not JSON ({msg} at column {}); {shape}",
                e.column()
            ))
        })?;
        let Some(obj) = value.as_object() else {
            return Err(bad(format!("{shape}, found {value}")));
        };
        let frame = obj.get("frame").and_then(serde_json::Value::as_u64);
        if frame != Some(expected as u64) {
            let found = obj
                .get("frame")
                .map_or_else(|| "none".to_string(), |v| v.to_string());
            return Err(bad(format!(
                "\"frame\" is {found}, expected {expected} (the lines number the AVI's stored pictures 0, 1, 2, ...)"
            )));
        }
        let t = obj.get("t").and_then(serde_json::Value::as_f64);
        let Some(t) = t.filter(|t| t.is_finite()) else {
            let found = obj
                .get("t")
                .map_or_else(|| "missing".to_string(), |v| v.to_string());
            return Err(bad(format!(
                "\"t\" is {found}, expected the capture time in seconds (a finite number)"
            )));
        };
        if let Some(&prev) = times.last()
            && t < prev
        {
            return Err(bad(format!(
                "\"t\" {t} is before the previous line's {prev}; expected times that never decrease"
            )));
        }
        times.push(t);
    }
    Ok(times)
}

impl RecordOptions {
    fn validate(&self) -> Result<(), RecordError> {
        if !(1..=100).contains(&self.jpeg_quality) {
            return Err(RecordError::Options(format!(
                "JPEG quality {}: expected 1..=100",
                self.jpeg_quality
            )));
        }
        if let Some(s) = self.max_seconds
            && !(s.is_finite() && s > 0.0)
        {
            return Err(RecordError::Options(format!(
                "--seconds {s}: expected a positive number of seconds"
            )));
        }
        Ok(())
    }
}

/// Records `source` to the MJPEG AVI `out` and its timestamp sidecar ([`sidecar_path`]) until
/// the input ends, a limit of `options` is reached or `stop` is raised (see the module doc).
/// Both files are created (truncated) before the first picture is read.
///
/// On success and on every error after the files were created, the AVI is finished and the
/// sidecar flushed first: the pictures stored so far are kept (only a failed write of the AVI
/// itself leaves it unfinished).
pub fn record(
    source: &mut dyn Source,
    out: &Path,
    stop: &AtomicBool,
    options: &RecordOptions,
) -> Result<RecordSummary, RecordError> {
    options.validate()?;
    let is_avi = out
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("avi"));
    if !is_avi {
        return Err(RecordError::OutputName(out.to_path_buf()));
    }
    let info = source.info().clone();
    let sidecar = sidecar_path(out);
    refuse_input_files(&info, out, &sidecar)?;

    let ts_file = File::create(&sidecar).map_err(|source| RecordError::Sidecar {
        path: sidecar.clone(),
        action: "creating the timestamp sidecar".into(),
        source,
    })?;
    let fps = info.fps.filter(|f| f.is_finite() && *f > 0.0);
    let (num, den) = fps_fraction(fps.unwrap_or(DEFAULT_FPS));
    let avi = match AviWriter::create(out, info.width, info.height, num, den) {
        Ok(avi) => avi,
        Err(e) => {
            // Nothing recorded: the empty sidecar made a moment ago goes too.
            drop(ts_file);
            let _ = std::fs::remove_file(&sidecar);
            return Err(RecordError::Avi {
                path: out.to_path_buf(),
                reason: format!("cannot start the recording: {}", avi_reason(&e)),
                source: e,
            });
        }
    };
    tracing::info!(
        "recording {} ({}x{}{}) to {}, capture times to {}",
        info.name,
        info.width,
        info.height,
        fps.map_or_else(String::new, |f| format!(", {f:.3} fps")),
        out.display(),
        sidecar.display()
    );
    let mut rec = Recorder {
        out: out.to_path_buf(),
        sidecar,
        avi,
        ts: BufWriter::new(ts_file),
        jpeg: Vec::new(),
        frames: 0,
        as_received: 0,
        encoded: 0,
        bad_stored: 0,
        bad_skipped: 0,
        origin: None,
        last_t: 0.0,
        warned_backwards: false,
    };
    let ended = rec.run(source, &info, stop, options);
    let finished = rec.finish();
    match (ended, finished) {
        (Ok(end), Ok(mut summary)) => {
            summary.end = end;
            Ok(summary)
        }
        (Err(e), Ok(_)) => Err(e),
        (Ok(_), Err(e)) => Err(e),
        (Err(first), Err(e)) => {
            // The file's fate matters most; the cause is still told.
            tracing::error!("{first}");
            Err(e)
        }
    }
}

/// The output must not overwrite the input (a file source) or the input's sidecar.
fn refuse_input_files(info: &SourceInfo, out: &Path, sidecar: &Path) -> Result<(), RecordError> {
    if info.live {
        return Ok(());
    }
    let input = Path::new(&info.name);
    let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if same(input, out) {
        return Err(RecordError::SameFile {
            path: out.to_path_buf(),
            what: "file",
        });
    }
    // Compared by folder and name: the input's sidecar need not exist to be taken over (the
    // input would be timed by the recording's times from then on).
    let folder = |p: &Path| match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let input_sidecar = sidecar_path(input);
    if input_sidecar.file_name() == sidecar.file_name()
        && same(&folder(&input_sidecar), &folder(sidecar))
    {
        return Err(RecordError::SameFile {
            path: sidecar.to_path_buf(),
            what: "timestamp sidecar",
        });
    }
    Ok(())
}

/// `fps` as the AVI header's `rate / scale`: whole rates over 1, NTSC-style rates over 1001,
/// others to a thousandth of a frame per second.
fn fps_fraction(fps: f64) -> (u32, u32) {
    let fps = fps.clamp(1e-3, 1e5);
    if (fps - fps.round()).abs() < 1e-6 {
        return (fps.round() as u32, 1);
    }
    let ntsc = fps * 1001.0;
    if (ntsc - ntsc.round()).abs() < 1e-3 {
        return (ntsc.round() as u32, 1001);
    }
    ((fps * 1000.0).round().max(1.0) as u32, 1000)
}

/// What went wrong in the AVI writer, without the path its message may start with (the
/// caller's message names the file).
fn avi_reason(e: &AviError) -> String {
    match e {
        AviError::Io { action, source, .. } => format!("{action}: {source}"),
        AviError::Unsupported { reason, .. } | AviError::Malformed { reason, .. } => reason.clone(),
        other => other.to_string(),
    }
}

/// How a picture read from the source is to be stored.
enum Picture {
    /// Decoded fine.
    Good,
    /// Damaged, with its JPEG bytes as they came.
    Damaged,
}

/// The open output and its counts.
struct Recorder {
    out: PathBuf,
    sidecar: PathBuf,
    avi: AviWriter<BufWriter<File>>,
    ts: BufWriter<File>,
    /// Reused JPEG encoding of pictures that came as RGB.
    jpeg: Vec<u8>,
    frames: u64,
    as_received: u64,
    encoded: u64,
    bad_stored: u64,
    bad_skipped: u64,
    /// The first picture's stream time, the instant it was taken (the pacing's start) and its
    /// `captured` (for times when a stream time is not finite).
    origin: Option<(f64, Instant, Instant)>,
    last_t: f64,
    warned_backwards: bool,
}

impl Recorder {
    /// The recording loop: reads and stores until something ends it.
    fn run(
        &mut self,
        source: &mut dyn Source,
        info: &SourceInfo,
        stop: &AtomicBool,
        options: &RecordOptions,
    ) -> Result<RecordEnd, RecordError> {
        let pace = options.realtime && !info.live;
        let mut frame = Frame::empty();
        loop {
            if stop.load(Ordering::Relaxed) {
                return Ok(RecordEnd::Stopped);
            }
            if options.max_frames.is_some_and(|n| self.frames >= n) {
                return Ok(RecordEnd::FrameLimit);
            }
            let picture = match source.read(&mut frame) {
                Ok(true) => Picture::Good,
                Ok(false) => return Ok(RecordEnd::EndOfInput),
                Err(e) if e.is_bad_picture() => {
                    if frame.has_jpeg() && frame.jpeg.starts_with(&SOI) {
                        tracing::warn!(
                            "{e}; stored as it came (a replay skips it as the tracker does)"
                        );
                        Picture::Damaged
                    } else {
                        tracing::warn!("{e}; skipped (no picture to store)");
                        self.bad_skipped += 1;
                        continue;
                    }
                }
                Err(e) if stop.load(Ordering::Relaxed) => {
                    // An ffmpeg child gets the terminal's Ctrl-C too, and ends the stream.
                    tracing::info!("the source ended with the stop: {e}");
                    return Ok(RecordEnd::Stopped);
                }
                Err(source) => {
                    return Err(RecordError::Source {
                        out: self.out.clone(),
                        frames: self.frames,
                        source,
                    });
                }
            };
            let t = self.time_of(&frame);
            if options.max_seconds.is_some_and(|s| t >= s) {
                return Ok(RecordEnd::TimeLimit);
            }
            if pace && let Some((_, t0, _)) = self.origin {
                let due = t0 + Duration::from_secs_f64(t.max(0.0));
                if !sleep_until(due, stop) {
                    return Ok(RecordEnd::Stopped);
                }
            }
            self.store(&frame, picture, t, info, options)?;
        }
    }

    /// `frame`'s sidecar time (setting the origin on the first picture): its stream time less
    /// the first's, never less than the last stored.
    fn time_of(&mut self, frame: &Frame) -> f64 {
        let now = Instant::now();
        let (s0, _, c0) = *self
            .origin
            .get_or_insert((frame.stream_time_s, now, frame.captured));
        let t = if frame.stream_time_s.is_finite() && s0.is_finite() {
            frame.stream_time_s - s0
        } else {
            frame.captured.saturating_duration_since(c0).as_secs_f64()
        };
        if t < self.last_t {
            if !self.warned_backwards {
                tracing::warn!(
                    "frame {}: capture time {t:.6} s is before the previous picture's {:.6} s; stored as the previous one's (warned once)",
                    frame.seq,
                    self.last_t
                );
                self.warned_backwards = true;
            }
            return self.last_t;
        }
        t
    }

    /// Appends one picture to the AVI and its line to the sidecar.
    fn store(
        &mut self,
        frame: &Frame,
        picture: Picture,
        t: f64,
        info: &SourceInfo,
        options: &RecordOptions,
    ) -> Result<(), RecordError> {
        let as_received = frame.has_jpeg() && frame.jpeg.starts_with(&SOI);
        let jpeg: &[u8] = if as_received {
            &frame.jpeg
        } else {
            if (frame.width, frame.height) != (info.width, info.height) {
                return Err(RecordError::FrameSize {
                    out: self.out.clone(),
                    frames: self.frames,
                    input: info.name.clone(),
                    seq: frame.seq,
                    width: frame.width,
                    height: frame.height,
                    expected_w: info.width,
                    expected_h: info.height,
                });
            }
            encode_jpeg_rgb8(
                &frame.rgb,
                frame.width,
                frame.height,
                options.jpeg_quality,
                &mut self.jpeg,
            )
            .map_err(|e| RecordError::Avi {
                path: self.out.clone(),
                reason: format!(
                    "recording stopped after {} stored pictures, which are kept: frame {}: {}",
                    self.frames,
                    frame.seq,
                    avi_reason(&e)
                ),
                source: e,
            })?;
            &self.jpeg
        };
        if let Err(e) = self.avi.write_jpeg(jpeg) {
            return Err(RecordError::Avi {
                path: self.out.clone(),
                reason: format!(
                    "recording stopped after {} stored pictures: {}",
                    self.frames,
                    avi_reason(&e)
                ),
                source: e,
            });
        }
        let index = self.frames;
        self.frames += 1;
        self.last_t = t;
        if as_received {
            self.as_received += 1;
        } else {
            self.encoded += 1;
        }
        if matches!(picture, Picture::Damaged) {
            self.bad_stored += 1;
        }
        let line = TimeRecord { frame: index, t };
        let written = serde_json::to_writer(&mut self.ts, &line)
            .map_err(io::Error::from)
            .and_then(|()| self.ts.write_all(b"\n"));
        written.map_err(|source| RecordError::Sidecar {
            path: self.sidecar.clone(),
            action: format!(
                "writing the time of picture {index}; recording stopped after {} stored pictures, \
                 which the AVI keeps (a replay times those the sidecar lacks at its frame rate)",
                self.frames
            ),
            source,
        })
    }

    /// Flushes the sidecar and finishes the AVI (both attempted, whatever the other does).
    fn finish(self) -> Result<RecordSummary, RecordError> {
        let Recorder {
            out,
            sidecar,
            avi,
            mut ts,
            frames,
            as_received,
            encoded,
            bad_stored,
            bad_skipped,
            last_t,
            ..
        } = self;
        let flushed = ts.flush();
        let finished = avi.finish().and_then(|mut w| {
            w.flush().map_err(|source| AviError::Io {
                path: out.clone(),
                action: "flushing".into(),
                source,
            })
        });
        if let Err(e) = finished {
            return Err(RecordError::Avi {
                path: out,
                reason: format!(
                    "cannot finish the recording of {frames} pictures (the file is unfinished): {}",
                    avi_reason(&e)
                ),
                source: e,
            });
        }
        if let Err(source) = flushed {
            return Err(RecordError::Sidecar {
                path: sidecar,
                action: format!(
                    "flushing the timestamp sidecar ({frames} pictures kept in the AVI; a replay times those it lacks at its frame rate)"
                ),
                source,
            });
        }
        Ok(RecordSummary {
            avi: out,
            timestamps: sidecar,
            frames,
            as_received,
            encoded,
            bad_stored,
            bad_skipped,
            duration_s: last_t,
            // Set by the caller, which knows why the loop ended.
            end: RecordEnd::EndOfInput,
        })
    }
}

/// Sleeps until `due`, looking at `stop` at least every [`STOP_POLL`]; false when it was raised.
fn sleep_until(due: Instant, stop: &AtomicBool) -> bool {
    loop {
        if stop.load(Ordering::Relaxed) {
            return false;
        }
        let now = Instant::now();
        if now >= due {
            return true;
        }
        std::thread::sleep((due - now).min(STOP_POLL));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sidecar_names() {
        let p = |s: &str| sidecar_path(Path::new(s));
        assert_eq!(p("dir/x.mjpeg.avi"), Path::new("dir/x.ts.jsonl"));
        assert_eq!(p("x.MJPEG.AVI"), Path::new("x.ts.jsonl"));
        assert_eq!(p("/a/b/clip.avi"), Path::new("/a/b/clip.ts.jsonl"));
        assert_eq!(p("clip.mjpeg"), Path::new("clip.ts.jsonl"));
        assert_eq!(p("odd"), Path::new("odd.ts.jsonl"));
        // A bare extension is a name, not a suffix to strip.
        assert_eq!(p(".avi"), Path::new(".avi.ts.jsonl"));
    }

    #[test]
    fn fps_fractions() {
        assert_eq!(fps_fraction(30.0), (30, 1));
        assert_eq!(fps_fraction(30000.0 / 1001.0), (30000, 1001));
        assert_eq!(fps_fraction(12.5), (12500, 1000));
        assert_eq!(fps_fraction(0.0), (1, 1000));
    }

    #[test]
    fn timestamps_parse_and_errors_name_the_line() {
        let path = Path::new("x.ts.jsonl");
        let ok = b"{\"frame\":0,\"t\":0.0}\n\n{\"frame\":1,\"t\":0.5,\"more\":1}\n{\"frame\":2,\"t\":0.5}";
        assert_eq!(parse_timestamps(path, ok).unwrap(), vec![0.0, 0.5, 0.5]);
        assert_eq!(parse_timestamps(path, b"").unwrap(), Vec::<f64>::new());
        let err = |text: &[u8]| parse_timestamps(path, text).unwrap_err().to_string();
        let e = err(b"{\"frame\":0,\"t\":0}\n{\"frame\":1,\"t\":");
        assert!(e.starts_with("x.ts.jsonl: line 2: not JSON"), "{e}");
        let e = err(b"{\"frame\":0,\"t\":0}\n{\"frame\":2,\"t\":1}");
        assert!(e.contains("line 2: \"frame\" is 2, expected 1"), "{e}");
        let e = err(b"{\"frame\":0,\"t\":1}\n{\"frame\":1,\"t\":0.5}");
        assert!(e.contains("line 2: \"t\" 0.5 is before"), "{e}");
        let e = err(b"{\"frame\":0}");
        assert!(e.contains("line 1: \"t\" is missing"), "{e}");
        let e = err(b"[1, 2]");
        assert!(e.contains("line 1: expected a JSON object"), "{e}");
        let e = err(b"{\"frame\":0,\"t\":\"soon\"}");
        assert!(e.contains("\"t\" is \"soon\""), "{e}");
        let e = err(b"\xff\n");
        assert!(e.contains("line 1: not UTF-8"), "{e}");
    }
}
