//! YUV4MPEG2 (`.y4m`) reader.
//!
//! Header `YUV4MPEG2 W<width> H<height> [F<num>:<den>] [C<colour space>] [I..] [A..] [X..]`,
//! then per picture a `FRAME` line (parameters after it are ignored) and the planes Y, Cb, Cr.
//! Colour spaces: `420jpeg` (the default when `C` is absent), `420`, `420mpeg2`, `420paldv`
//! (4:2:0; chroma siting differences are ignored: each chroma sample covers its 2x2 block) and
//! `444`, all 8 bits per sample.
//!
//! Conversion to RGB8 is BT.601, **limited range** (Y 16-235, Cb/Cr 16-240) unless the header
//! carries `XCOLORRANGE=FULL`: Y4M has no standard range field, and limited range is what
//! ffmpeg's `yuv420p` and nearly every Y4M producer write (`420jpeg` names the chroma siting,
//! not the range).
//!
//! `stream_time_s` is the picture index over the `F` rate (or over the assumed default rate
//! when the header says `F0:0` or has no `F`).

use super::read_full;
use std::fs::File;
use std::io::{self, BufRead, BufReader, Read, Seek, SeekFrom};
use std::time::Instant;

use super::yuv::YuvToRgb;
use super::{CaptureError, Frame, Source, SourceInfo, rgb_len};

/// Longest stream header line accepted.
const MAX_HEADER: u64 = 4096;
/// Longest `FRAME` line accepted.
const MAX_FRAME_HEADER: u64 = 1024;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Chroma {
    C420,
    C444,
}

/// Reader of one `.y4m` file.
pub(super) struct Y4mSource {
    info: SourceInfo,
    reader: BufReader<File>,
    chroma: Chroma,
    convert: YuvToRgb,
    /// Seconds per picture for `stream_time_s`.
    frame_period: f64,
    /// Bytes of Y, Cb and Cr planes.
    plane_bytes: [usize; 3],
    /// Reused `FRAME` line and picture buffers.
    line: Vec<u8>,
    yuv: Vec<u8>,
    next: u64,
    /// Byte offset of the next `FRAME` line (for messages).
    pos: u64,
    done: bool,
}

/// The parsed stream header.
#[derive(Debug)]
struct Header {
    width: u32,
    height: u32,
    fps: Option<f64>,
    chroma: Chroma,
    full_range: bool,
}

impl Y4mSource {
    pub(super) fn open(name: &str, default_fps: f64) -> Result<Y4mSource, CaptureError> {
        let file =
            File::open(name).map_err(|e| CaptureError::io(name, "opening for reading", e))?;
        let meta = file
            .metadata()
            .map_err(|e| CaptureError::io(name, "reading file metadata", e))?;
        let mut reader = BufReader::with_capacity(1 << 16, file);
        let mut line = Vec::new();
        let got = read_line(&mut reader, &mut line, MAX_HEADER)
            .map_err(|e| CaptureError::io(name, "reading the YUV4MPEG2 header", e))?;
        if !line.starts_with(b"YUV4MPEG2") {
            return Err(CaptureError::invalid(
                name,
                "not a YUV4MPEG2 file (expected it to start with 'YUV4MPEG2 ')",
            ));
        }
        if !line.ends_with(b"\n") {
            return Err(CaptureError::invalid(
                name,
                format!(
                    "YUV4MPEG2 header not terminated by a newline within {got} bytes (expected one line of at most {MAX_HEADER} bytes)"
                ),
            ));
        }
        let header = parse_header(name, &line)?;
        rgb_len(name, header.width, header.height)?;
        let (w, h) = (header.width as usize, header.height as usize);
        let chroma_bytes = match header.chroma {
            Chroma::C420 => w.div_ceil(2) * h.div_ceil(2),
            Chroma::C444 => w * h,
        };
        let plane_bytes = [w * h, chroma_bytes, chroma_bytes];
        let picture: usize = plane_bytes.iter().sum();
        let header_len = line.len() as u64;

        // Count the pictures: walk the FRAME lines, seeking past the planes. Only a file that
        // ends exactly after a whole picture gets a count; otherwise reading reports the defect.
        let frames = if meta.is_file() {
            let counted = count_frames(&mut reader, header_len, meta.len(), picture as u64);
            reader
                .seek(SeekFrom::Start(header_len))
                .map_err(|e| CaptureError::io(name, "seeking back to the first frame", e))?;
            counted
        } else {
            None
        };
        let rate = header.fps.unwrap_or(default_fps);
        Ok(Y4mSource {
            info: SourceInfo {
                name: name.to_string(),
                width: header.width,
                height: header.height,
                fps: header.fps,
                frames,
                live: false,
            },
            reader,
            chroma: header.chroma,
            convert: YuvToRgb::bt601(header.full_range),
            frame_period: if rate > 0.0 { 1.0 / rate } else { 0.0 },
            plane_bytes,
            line,
            yuv: Vec::new(),
            next: 0,
            pos: header_len,
            done: false,
        })
    }
}

impl Source for Y4mSource {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn read(&mut self, frame: &mut Frame) -> Result<bool, CaptureError> {
        // Decoded from YUV: no JPEG handed out (Frame::jpeg).
        frame.jpeg.clear();
        if self.done {
            return Ok(false);
        }
        let name = self.info.name.as_str();
        let i = self.next;
        let got = read_line(&mut self.reader, &mut self.line, MAX_FRAME_HEADER)
            .map_err(|e| CaptureError::io(name, format!("reading frame {i} header"), e))?;
        if got == 0 {
            self.done = true;
            return Ok(false);
        }
        let frame_tag_ok = self.line.starts_with(b"FRAME")
            && matches!(self.line.get(5), Some(b' ' | b'\n'))
            && self.line.ends_with(b"\n");
        if !frame_tag_ok {
            self.done = true;
            let shown = String::from_utf8_lossy(&self.line[..self.line.len().min(16)]).into_owned();
            return Err(CaptureError::frame(
                name,
                i,
                format!(
                    "expected a 'FRAME' line at byte offset {}, found {shown:?}{}",
                    self.pos,
                    if self.line.ends_with(b"\n") {
                        ""
                    } else {
                        " (truncated file?)"
                    }
                ),
            ));
        }
        let picture: usize = self.plane_bytes.iter().sum();
        self.yuv.resize(picture, 0);
        let got = read_full(&mut self.reader, &mut self.yuv)
            .map_err(|e| CaptureError::io(name, format!("reading frame {i}"), e))?;
        if got < picture {
            self.done = true;
            return Err(CaptureError::frame(
                name,
                i,
                format!(
                    "truncated: expected {picture} bytes of picture data after the FRAME line at byte offset {}, got {got}",
                    self.pos
                ),
            ));
        }
        self.pos += (self.line.len() + picture) as u64;
        let captured = Instant::now();

        let (w, h) = (self.info.width, self.info.height);
        let rgb = 3 * w as usize * h as usize;
        frame.rgb.resize(rgb, 0);
        let [ny, nu, _] = self.plane_bytes;
        let (y, rest) = self.yuv.split_at(ny);
        let (u, v) = rest.split_at(nu);
        match self.chroma {
            Chroma::C420 => self.convert.planar_420(y, u, v, w as usize, &mut frame.rgb),
            Chroma::C444 => self.convert.planar_444(y, u, v, &mut frame.rgb),
        }
        frame.set_meta(i, i as f64 * self.frame_period, captured, w, h);
        self.next += 1;
        Ok(true)
    }
}

fn parse_header(name: &str, line: &[u8]) -> Result<Header, CaptureError> {
    let text = String::from_utf8_lossy(line);
    let mut width = None;
    let mut height = None;
    let mut fps = None;
    let mut chroma = Chroma::C420;
    let mut full_range = false;
    for token in text.trim_end().split(' ').skip(1).filter(|t| !t.is_empty()) {
        let (tag, value) = token.split_at(token.chars().next().map_or(0, char::len_utf8));
        let size = |what: &str| {
            value.parse::<u32>().ok().filter(|&v| v > 0).ok_or_else(|| {
                CaptureError::invalid(
                    name,
                    format!("YUV4MPEG2 header: bad {what} '{token}' (expected e.g. W640 / H480)"),
                )
            })
        };
        match tag {
            "W" => width = Some(size("width")?),
            "H" => height = Some(size("height")?),
            "F" => {
                let parsed = value
                    .split_once(':')
                    .and_then(|(n, d)| Some((n.parse::<u32>().ok()?, d.parse::<u32>().ok()?)));
                let Some((num, den)) = parsed else {
                    return Err(CaptureError::invalid(
                        name,
                        format!(
                            "YUV4MPEG2 header: bad frame rate '{token}' (expected F<num>:<den>, e.g. F30:1)"
                        ),
                    ));
                };
                fps = (num > 0 && den > 0).then(|| f64::from(num) / f64::from(den));
            }
            "C" => {
                chroma = match value {
                    "420" | "420jpeg" | "420mpeg2" | "420paldv" => Chroma::C420,
                    "444" => Chroma::C444,
                    other => {
                        return Err(CaptureError::invalid(
                            name,
                            format!(
                                "unsupported colour space C{other}; expected 420, 420jpeg, 420mpeg2, 420paldv or 444"
                            ),
                        ));
                    }
                };
            }
            "X" => {
                if let Some(range) = value.strip_prefix("COLORRANGE=") {
                    full_range = range.eq_ignore_ascii_case("FULL");
                }
            }
            // Interlacing, aspect ratio and unknown tags do not change how pixels are read.
            _ => {}
        }
    }
    let missing = |what: &str| {
        CaptureError::invalid(
            name,
            format!(
                "YUV4MPEG2 header has no {what} parameter (expected e.g. 'YUV4MPEG2 W640 H480 F30:1 C420jpeg')"
            ),
        )
    };
    let width = width.ok_or_else(|| missing("W (width)"))?;
    let height = height.ok_or_else(|| missing("H (height)"))?;
    Ok(Header {
        width,
        height,
        fps,
        chroma,
        full_range,
    })
}

/// Reads one line (through `\n`, kept) of at most `limit` bytes into `buf`; returns its length
/// (0 at end of file).
fn read_line<R: BufRead>(reader: &mut R, buf: &mut Vec<u8>, limit: u64) -> io::Result<usize> {
    buf.clear();
    reader.by_ref().take(limit).read_until(b'\n', buf)
}

/// Counts whole pictures from `start` when every `FRAME` line is well formed and the file ends
/// exactly after the last picture; `None` otherwise.
fn count_frames(reader: &mut BufReader<File>, start: u64, len: u64, picture: u64) -> Option<usize> {
    reader.seek(SeekFrom::Start(start)).ok()?;
    let mut pos = start;
    let mut count = 0usize;
    let mut line = Vec::with_capacity(64);
    while pos < len {
        let n = read_line(reader, &mut line, MAX_FRAME_HEADER).ok()?;
        if n == 0 || !line.starts_with(b"FRAME") || !line.ends_with(b"\n") {
            return None;
        }
        let end = pos.checked_add(n as u64)?.checked_add(picture)?;
        if end > len {
            return None;
        }
        reader.seek_relative(i64::try_from(picture).ok()?).ok()?;
        pos = end;
        count += 1;
    }
    Some(count)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_defaults_and_errors() {
        let h = parse_header("t.y4m", b"YUV4MPEG2 W64 H48 F30000:1001 Ip A1:1\n").unwrap();
        assert_eq!(
            (h.width, h.height, h.chroma, h.full_range),
            (64, 48, Chroma::C420, false)
        );
        assert!((h.fps.unwrap() - 29.97).abs() < 0.01);
        let h = parse_header("t.y4m", b"YUV4MPEG2 W3 H3 F0:0 C444 XCOLORRANGE=FULL\n").unwrap();
        assert_eq!((h.fps, h.chroma, h.full_range), (None, Chroma::C444, true));
        let e = parse_header("x.y4m", b"YUV4MPEG2 W64 H48 C422\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "x.y4m: unsupported colour space C422; expected 420, 420jpeg, 420mpeg2, 420paldv or 444"
        );
        assert!(
            parse_header("x.y4m", b"YUV4MPEG2 W64\n")
                .unwrap_err()
                .to_string()
                .contains("H (height)")
        );
        assert!(parse_header("x.y4m", b"YUV4MPEG2 W0 H4\n").is_err());
        assert!(parse_header("x.y4m", b"YUV4MPEG2 W4 H4 F30\n").is_err());
    }
}
