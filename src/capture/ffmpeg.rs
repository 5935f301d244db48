//! Everything else (mp4, mov, mkv, non-MJPEG avi, ...) through an `ffmpeg` subprocess.
//!
//! `ffprobe` gives the first (non-cover-art) video stream's size, rotation and frame rate; then
//! ffmpeg runs as
//!
//! ```text
//! ffmpeg -hide_banner -nostdin -nostats -loglevel level+info -i file:INPUT -map 0:V:0
//!        -vf showinfo -fps_mode passthrough -f rawvideo -pix_fmt rgb24 -
//! ```
//!
//! and each frame is exactly `3 * width * height` bytes of its standard output. Passthrough
//! means every decoded picture comes out once (no duplicates or drops to reach a constant
//! rate). ffmpeg applies the file's rotation metadata, so a portrait phone video is delivered
//! upright with width and height swapped.
//!
//! Timing: the `showinfo` filter logs every picture's pts (and size) on standard error, which a
//! thread reads, so [`Frame::stream_time_s`] is the picture's real presentation time, also for
//! variable-frame-rate files. If that log line cannot be had (unknown ffmpeg output format), the
//! time falls back to constant rate: index over the stream's average frame rate.
//!
//! Warnings and errors on standard error are kept (the last lines); a child that exits with an
//! error gives [`CaptureError::ToolFailed`] with them. The child is killed and reaped on drop.
//! [`SourceInfo::frames`] is `None`: header counts can be wrong (a file whose header claims 98
//! pictures may decode to 95).

use super::read_full;
use std::collections::VecDeque;
use std::io::{self, BufRead, BufReader};
use std::path::Path;
use std::process::{Child, ChildStderr, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex, mpsc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::{CaptureError, CaptureOptions, Frame, Source, SourceInfo, rgb_len};

/// Log lines kept for error messages.
const LOG_LINES: usize = 12;
/// Longest kept log line.
const LOG_LINE_CHARS: usize = 400;
/// How long to wait for a picture's `showinfo` line once its pixels have arrived.
const SHOWINFO_WAIT: Duration = Duration::from_secs(2);

pub(super) struct FfmpegSource {
    info: SourceInfo,
    child: Child,
    stdout: ChildStdout,
    stderr_thread: Option<JoinHandle<()>>,
    log: Arc<Mutex<LogTail>>,
    /// Per-picture `showinfo` records; `None` once given up (then constant-rate timing).
    showinfo: Option<mpsc::Receiver<ShowInfo>>,
    /// A record received ahead of its picture.
    pending: Option<ShowInfo>,
    /// Whether ffprobe's size was swapped for a 90-degree rotation (for messages).
    rotated: bool,
    frame_period: f64,
    next: u64,
    done: bool,
}

/// What `showinfo` logs about one picture.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ShowInfo {
    n: u64,
    time_s: Option<f64>,
    size: Option<(u32, u32)>,
}

/// The last warning/error lines of ffmpeg's standard error.
#[derive(Debug, Default)]
struct LogTail {
    lines: VecDeque<String>,
    dropped: usize,
}

impl LogTail {
    fn push(&mut self, line: &str) {
        if self.lines.len() == LOG_LINES {
            self.lines.pop_front();
            self.dropped += 1;
        }
        let mut kept: String = line.chars().take(LOG_LINE_CHARS).collect();
        if kept.len() < line.len() {
            kept.push_str(" ...");
        }
        self.lines.push_back(kept);
    }

    fn text(&self) -> String {
        if self.lines.is_empty() {
            return "(no error output)".into();
        }
        let mut out = String::new();
        if self.dropped > 0 {
            out.push_str(&format!("({} earlier lines omitted) ", self.dropped));
        }
        out.push_str(
            &self
                .lines
                .iter()
                .map(String::as_str)
                .collect::<Vec<_>>()
                .join(" | "),
        );
        out
    }
}

/// How a program was named, for "not found" messages.
fn location(program: &Path) -> String {
    if program.components().count() <= 1 {
        "on PATH".into()
    } else {
        format!("at {}", program.display())
    }
}

/// Maps a spawn failure of `program` (role `role`) to the error for input `name`.
fn spawn_error(name: &str, role: &str, program: &Path, e: io::Error) -> CaptureError {
    if e.kind() == io::ErrorKind::NotFound {
        CaptureError::ToolNotFound {
            name: name.to_string(),
            program: role.to_string(),
            location: location(program),
        }
    } else {
        CaptureError::io(name, format!("starting {role} ({})", program.display()), e)
    }
}

/// What ffprobe says about the video stream.
#[derive(Debug, PartialEq)]
struct Probe {
    width: u32,
    height: u32,
    rotated: bool,
    fps: Option<f64>,
}

impl FfmpegSource {
    pub(super) fn open(name: &str, options: &CaptureOptions) -> Result<FfmpegSource, CaptureError> {
        // `file:` so that names with ':' are not taken for protocols and '-' not for stdin.
        let file_arg = format!("file:{name}");
        // ffmpeg first, so that a missing ffmpeg is reported as such even when ffprobe (which
        // comes with it) is missing too.
        let mut child = Command::new(&options.ffmpeg)
            .args([
                "-hide_banner",
                "-nostdin",
                "-nostats",
                "-loglevel",
                "level+info",
                "-i",
            ])
            .arg(&file_arg)
            .args([
                "-map",
                "0:V:0",
                "-vf",
                "showinfo",
                "-fps_mode",
                "passthrough",
            ])
            .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| spawn_error(name, "ffmpeg", &options.ffmpeg, e))?;
        let (Some(stdout), Some(stderr)) = (child.stdout.take(), child.stderr.take()) else {
            let _ = child.kill();
            let _ = child.wait();
            return Err(CaptureError::invalid(
                name,
                "ffmpeg started without output pipes",
            ));
        };
        let log = Arc::new(Mutex::new(LogTail::default()));
        let (tx, rx) = mpsc::sync_channel(256);
        let thread_log = Arc::clone(&log);
        let stderr_thread = std::thread::Builder::new()
            .name("ffmpeg-stderr".into())
            .spawn(move || drain_stderr(stderr, &tx, &thread_log));
        let stderr_thread = match stderr_thread {
            Ok(t) => t,
            Err(e) => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(CaptureError::io(
                    name,
                    "starting a thread to read ffmpeg's log",
                    e,
                ));
            }
        };
        // From here on, drop() kills and reaps the child.
        let mut source = FfmpegSource {
            info: SourceInfo {
                name: name.to_string(),
                width: 0,
                height: 0,
                fps: None,
                frames: None,
                live: false,
            },
            child,
            stdout,
            stderr_thread: Some(stderr_thread),
            log,
            showinfo: Some(rx),
            pending: None,
            rotated: false,
            frame_period: 0.0,
            next: 0,
            done: false,
        };
        let probe = probe(name, &file_arg, &options.ffprobe)?;
        rgb_len(name, probe.width, probe.height)?;
        let rate = probe.fps.unwrap_or(options.default_fps);
        source.info.width = probe.width;
        source.info.height = probe.height;
        source.info.fps = probe.fps;
        source.rotated = probe.rotated;
        source.frame_period = if rate > 0.0 { 1.0 / rate } else { 0.0 };
        Ok(source)
    }

    /// Ends the stream: reaps ffmpeg and turns its exit into the result. `partial` is the byte
    /// count of an incomplete last picture.
    fn finish(&mut self, partial: Option<usize>) -> Result<bool, CaptureError> {
        self.done = true;
        let name = self.info.name.as_str();
        let status = self
            .child
            .wait()
            .map_err(|e| CaptureError::io(name, "waiting for ffmpeg to exit", e))?;
        if let Some(t) = self.stderr_thread.take() {
            let _ = t.join();
        }
        let log = self
            .log
            .lock()
            .map(|l| (l.lines.is_empty(), l.text()))
            .unwrap_or((true, String::new()));
        if !status.success() {
            return Err(CaptureError::ToolFailed {
                name: name.to_string(),
                what: format!("ffmpeg stopped with {status} after {} frames", self.next),
                stderr: log.1,
            });
        }
        if let Some(got) = partial {
            let need = 3 * self.info.width as usize * self.info.height as usize;
            return Err(CaptureError::frame(
                name,
                self.next,
                format!(
                    "ffmpeg's output ended {got} bytes into the picture (expected {need} bytes per {}x{} RGB picture)",
                    self.info.width, self.info.height
                ),
            ));
        }
        if !log.0 {
            tracing::warn!("{name}: ffmpeg reported problems while decoding: {}", log.1);
        }
        Ok(false)
    }

    /// The `showinfo` record of picture `seq`, if it can be had.
    fn record(&mut self, seq: u64) -> Option<ShowInfo> {
        if let Some(p) = self.pending.take() {
            if p.n == seq {
                return Some(p);
            }
            if p.n > seq {
                self.pending = Some(p);
                return None;
            }
        }
        let rx = self.showinfo.as_ref()?;
        loop {
            match rx.recv_timeout(SHOWINFO_WAIT) {
                Ok(r) if r.n < seq => {}
                Ok(r) if r.n == seq => return Some(r),
                Ok(r) => {
                    self.pending = Some(r);
                    return None;
                }
                Err(_) => {
                    tracing::warn!(
                        "{}: no ffmpeg showinfo record for frame {seq}; timing frames at a constant rate from here on",
                        self.info.name
                    );
                    self.showinfo = None;
                    return None;
                }
            }
        }
    }
}

impl Source for FfmpegSource {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn read(&mut self, frame: &mut Frame) -> Result<bool, CaptureError> {
        // ffmpeg hands over RGB: no JPEG handed out (Frame::jpeg).
        frame.jpeg.clear();
        if self.done {
            return Ok(false);
        }
        let (w, h) = (self.info.width, self.info.height);
        let need = 3 * w as usize * h as usize;
        frame.rgb.resize(need, 0);
        let got = match read_full(&mut self.stdout, &mut frame.rgb) {
            Ok(got) => got,
            Err(e) => {
                self.done = true;
                return Err(CaptureError::io(
                    &self.info.name,
                    format!("reading frame {} from ffmpeg", self.next),
                    e,
                ));
            }
        };
        if got == 0 {
            return self.finish(None);
        }
        if got < need {
            return self.finish(Some(got));
        }
        let captured = Instant::now();
        let seq = self.next;
        let record = self.record(seq);
        if let Some((rw, rh)) = record.and_then(|r| r.size)
            && (rw, rh) != (w, h)
        {
            self.done = true;
            return Err(CaptureError::frame(
                &self.info.name,
                seq,
                format!(
                    "ffmpeg decoded a {rw}x{rh} picture, expected {w}x{h} (the size ffprobe reported{}); \
                     facetrack needs one picture size per stream",
                    if self.rotated {
                        ", turned by the rotation metadata"
                    } else {
                        ""
                    }
                ),
            ));
        }
        let time = record
            .and_then(|r| r.time_s)
            .unwrap_or(seq as f64 * self.frame_period);
        frame.set_meta(seq, time, captured, w, h);
        self.next += 1;
        Ok(true)
    }
}

impl Drop for FfmpegSource {
    fn drop(&mut self) {
        // Errors mean it has already exited and been reaped.
        let _ = self.child.kill();
        let _ = self.child.wait();
        if let Some(t) = self.stderr_thread.take() {
            let _ = t.join();
        }
    }
}

/// Runs ffprobe on the first non-cover-art video stream.
fn probe(name: &str, file_arg: &str, ffprobe: &Path) -> Result<Probe, CaptureError> {
    let out = Command::new(ffprobe)
        .args(["-v", "error", "-select_streams", "V:0", "-show_entries"])
        .arg("stream=width,height,avg_frame_rate,r_frame_rate:stream_side_data=rotation:stream_tags=rotate")
        .args(["-of", "json", "-i", file_arg])
        .stdin(Stdio::null())
        .output()
        .map_err(|e| spawn_error(name, "ffprobe", ffprobe, e))?;
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr).trim().to_string();
        return Err(CaptureError::ToolFailed {
            name: name.to_string(),
            what: format!("ffprobe could not read it as a video ({})", out.status),
            stderr: if stderr.is_empty() {
                "(no error output)".into()
            } else {
                stderr
            },
        });
    }
    parse_probe(name, &out.stdout)
}

fn parse_probe(name: &str, json: &[u8]) -> Result<Probe, CaptureError> {
    let bad = |what: &str| CaptureError::invalid(name, format!("ffprobe output: {what}"));
    let v: serde_json::Value =
        serde_json::from_slice(json).map_err(|e| bad(&format!("not JSON ({e})")))?;
    let Some(stream) = v.get("streams").and_then(|s| s.get(0)) else {
        return Err(CaptureError::invalid(
            name,
            "no video stream found by ffprobe (expected a video file)",
        ));
    };
    let dim = |key: &str| {
        stream
            .get(key)
            .and_then(serde_json::Value::as_u64)
            .and_then(|d| u32::try_from(d).ok())
            .filter(|&d| d > 0)
            .ok_or_else(|| bad(&format!("the video stream has no valid {key}")))
    };
    let (mut width, mut height) = (dim("width")?, dim("height")?);
    let rotation = stream
        .get("side_data_list")
        .and_then(|l| l.as_array())
        .and_then(|l| l.iter().find_map(|d| d.get("rotation")?.as_f64()))
        .or_else(|| {
            stream
                .get("tags")
                .and_then(|t| t.get("rotate"))
                .and_then(|r| r.as_str())
                .and_then(|r| r.trim().parse::<f64>().ok())
        })
        .unwrap_or(0.0);
    let quarter_turns = (rotation / 90.0).round() as i64;
    let rotated = quarter_turns.rem_euclid(2) == 1;
    if rotated {
        std::mem::swap(&mut width, &mut height);
    }
    let rate = |key: &str| {
        let (n, d) = stream.get(key)?.as_str()?.split_once('/')?;
        let (n, d) = (n.parse::<f64>().ok()?, d.parse::<f64>().ok()?);
        let fps = n / d;
        (n > 0.0 && d > 0.0 && (1e-3..=1e5).contains(&fps)).then_some(fps)
    };
    Ok(Probe {
        width,
        height,
        rotated,
        fps: rate("avg_frame_rate").or_else(|| rate("r_frame_rate")),
    })
}

/// Reads ffmpeg's standard error to its end: `showinfo` records go to `tx` (dropped when the
/// reader lags far behind), warnings and errors to `log`. Never blocks on the reader.
fn drain_stderr(stderr: ChildStderr, tx: &mpsc::SyncSender<ShowInfo>, log: &Mutex<LogTail>) {
    let mut reader = BufReader::with_capacity(1 << 14, stderr);
    let mut line = Vec::with_capacity(1024);
    let mut time_base: Option<(i64, i64)> = None;
    loop {
        line.clear();
        match reader.read_until(b'\n', &mut line) {
            Ok(0) | Err(_) => break,
            Ok(_) => {}
        }
        let text = String::from_utf8_lossy(&line);
        let text = text.trim_end();
        if text.contains("Parsed_showinfo") {
            if let Some(tb) = parse_time_base(text) {
                time_base = Some(tb);
            } else if let Some(record) = parse_showinfo(text, time_base) {
                let _ = tx.try_send(record);
            }
            continue;
        }
        const LEVELS: [&str; 4] = ["[warning] ", "[error] ", "[fatal] ", "[panic] "];
        if LEVELS.iter().any(|l| text.contains(l)) {
            let mut kept = text.to_string();
            for l in LEVELS {
                kept = kept.replace(l, "");
            }
            if let Ok(mut log) = log.lock() {
                log.push(kept.trim());
            }
        }
    }
}

/// The value after `key` (skipping spaces), up to the next whitespace.
fn field<'a>(text: &'a str, key: &str) -> Option<&'a str> {
    let start = text.find(key)? + key.len();
    let rest = text[start..].trim_start();
    Some(rest.split_whitespace().next().unwrap_or(""))
}

/// `config in time_base: 1/12288, frame_rate: 24/1` -> (1, 12288).
fn parse_time_base(text: &str) -> Option<(i64, i64)> {
    let tb = field(text, "config in time_base:")?.trim_end_matches(',');
    let (n, d) = tb.split_once('/')?;
    let (n, d) = (n.parse().ok()?, d.parse().ok()?);
    (n > 0 && d > 0).then_some((n, d))
}

/// `n:   3 pts:   1536 pts_time:0.125 ... s:960x540 ...` -> the record.
fn parse_showinfo(text: &str, time_base: Option<(i64, i64)>) -> Option<ShowInfo> {
    let n = field(text, " n:")?.parse::<u64>().ok()?;
    let exact = field(text, " pts:")
        .and_then(|p| p.parse::<i64>().ok())
        .zip(time_base)
        .map(|(pts, (num, den))| pts as f64 * num as f64 / den as f64);
    let time_s = exact.or_else(|| {
        field(text, " pts_time:")
            .and_then(|t| t.parse::<f64>().ok())
            .filter(|t| t.is_finite())
    });
    let size = field(text, " s:").and_then(|s| {
        let (w, h) = s.split_once('x')?;
        Some((w.parse().ok()?, h.parse().ok()?))
    });
    Some(ShowInfo { n, time_s, size })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn showinfo_lines() {
        let tb = parse_time_base(
            "[Parsed_showinfo_0 @ 0x55] [info] config in time_base: 1/12288, frame_rate: 24/1",
        );
        assert_eq!(tb, Some((1, 12288)));
        let line = "[Parsed_showinfo_0 @ 0x55] [info] n:   3 pts:   1536 pts_time:0.125   pos:  3 \
                    fmt:yuv420p sar:1/1 s:960x540 i:P iskey:0 type:B checksum:43";
        assert_eq!(
            parse_showinfo(line, tb),
            Some(ShowInfo {
                n: 3,
                time_s: Some(0.125),
                size: Some((960, 540))
            })
        );
        let line = "[Parsed_showinfo_0 @ 0x55] [info] n:  12 pts: NOPTS pts_time:NOPTS s:4x2";
        assert_eq!(
            parse_showinfo(line, tb),
            Some(ShowInfo {
                n: 12,
                time_s: None,
                size: Some((4, 2))
            })
        );
        assert_eq!(
            parse_showinfo("[info] config out time_base: 0/0", None),
            None
        );
    }

    #[test]
    fn probe_json() {
        let j =
            br#"{"streams":[{"width":64,"height":48,"r_frame_rate":"30/1","avg_frame_rate":"0/0",
                   "side_data_list":[{"rotation":-90}]}]}"#;
        let p = parse_probe("x.mp4", j).unwrap();
        assert_eq!(
            p,
            Probe {
                width: 48,
                height: 64,
                rotated: true,
                fps: Some(30.0)
            }
        );
        let e = parse_probe("x.mp4", br#"{"streams":[]}"#)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("x.mp4: no video stream"), "{e}");
    }

    #[test]
    fn log_tail_keeps_the_last_lines() {
        let mut t = LogTail::default();
        for i in 0..20 {
            t.push(&format!("line {i}"));
        }
        let text = t.text();
        assert!(
            text.starts_with("(8 earlier lines omitted) line 8 | "),
            "{text}"
        );
        assert!(text.ends_with("line 19"), "{text}");
    }
}
