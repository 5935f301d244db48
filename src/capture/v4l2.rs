//! V4L2 cameras (`/dev/videoN`) through the `v4l` crate.
//!
//! Asks for 640x480 in MJPG if the device offers MJPG, else YUYV (the driver may pick the
//! nearest size it has; frames have the size it reports), streams through 4 mmap buffers, and
//! decodes MJPG with [`decode_jpeg_rgb8`] and YUYV with our BT.601
//! limited-range converter; MJPG pictures are also handed out as they came ([`Frame::jpeg`]).
//! [`Frame::captured`] is the instant of dequeue; `stream_time_s` is the driver's buffer
//! timestamp relative to the first buffer's (dequeue instants when the driver gives none).
//! Buffers the driver flags as corrupt, and pictures that fail to decode, are
//! [`CaptureError::BadPicture`]s (skipped with a warning and counted by the pipeline) but still
//! counted in `seq`, so a gap in `seq` is a lost frame; a run of
//! [`super::MAX_BAD_CAMERA_PICTURES`] of them in a row is an error that ends the stream.

use std::io;
use std::time::{Duration, Instant};

use v4l::buffer::{Flags as BufferFlags, Type};
use v4l::capability::Flags as CapFlags;
use v4l::io::mmap::Stream as MmapStream;
use v4l::io::traits::{CaptureStream, Stream as _};
use v4l::video::Capture;
use v4l::{Device, Format, FourCC};

use super::avi::{decode_jpeg_rgb8, jpeg_error_reason};
use super::yuv::YuvToRgb;
use super::{CaptureError, Frame, Source, SourceInfo, rgb_len};

/// Requested picture size.
const WANT: (u32, u32) = (640, 480);
/// Mmap buffers.
const BUFFERS: u32 = 4;
/// How long a read waits for the device before failing.
const TIMEOUT: Duration = Duration::from_secs(5);
/// `ENODEV`: the device went away.
const ENODEV: i32 = 19;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Pixels {
    Mjpg,
    Yuyv { stride: usize },
}

pub(super) struct V4l2Source {
    info: SourceInfo,
    /// `None` only while dropping.
    stream: Option<MmapStream<'static>>,
    _device: Device,
    pixels: Pixels,
    yuv: YuvToRgb,
    seq: u64,
    /// Unusable pictures since the last good one.
    bad_in_row: u32,
    /// First buffer's dequeue instant and driver timestamp (seconds, if the driver sets it).
    origin: Option<(Instant, Option<f64>)>,
}

fn open_error(name: &str, e: io::Error) -> CaptureError {
    match (e.kind(), e.raw_os_error()) {
        (io::ErrorKind::NotFound, _) | (_, Some(ENODEV | 6 /* ENXIO */)) => {
            CaptureError::NoDevice {
                name: name.to_string(),
            }
        }
        (io::ErrorKind::PermissionDenied, _) => CaptureError::io(
            name,
            "opening the device (permission denied: is the user in the 'video' group?)",
            e,
        ),
        _ => CaptureError::io(name, "opening the V4L2 device", e),
    }
}

impl V4l2Source {
    pub(super) fn open(name: &str) -> Result<V4l2Source, CaptureError> {
        let device = Device::with_path(name).map_err(|e| open_error(name, e))?;
        let caps = device.query_caps().map_err(|e| {
            CaptureError::invalid(
                name,
                format!("not a V4L2 video device (VIDIOC_QUERYCAP failed: {e}); expected a camera such as /dev/video0"),
            )
        })?;
        if !caps.capabilities.contains(CapFlags::VIDEO_CAPTURE) {
            return Err(CaptureError::invalid(
                name,
                format!(
                    "'{}' ({}) is not a video capture device; expected a camera such as /dev/video0",
                    caps.card, caps.driver
                ),
            ));
        }
        if !caps.capabilities.contains(CapFlags::STREAMING) {
            return Err(CaptureError::invalid(
                name,
                format!(
                    "'{}' does not support streaming I/O, which facetrack needs (mmap buffers)",
                    caps.card
                ),
            ));
        }
        let offered: Vec<FourCC> = device
            .enum_formats()
            .map_err(|e| CaptureError::io(name, "listing the pixel formats", e))?
            .into_iter()
            .map(|d| d.fourcc)
            .collect();
        let mjpg = FourCC::new(b"MJPG");
        let yuyv = FourCC::new(b"YUYV");
        let fourcc = if offered.contains(&mjpg) {
            mjpg
        } else if offered.contains(&yuyv) {
            yuyv
        } else {
            let list: Vec<String> = offered.iter().map(fourcc_str).collect();
            let hint = if list.is_empty() {
                " (none: is this a metadata node? try another /dev/video*)"
            } else {
                ""
            };
            return Err(CaptureError::Unsupported {
                name: name.to_string(),
                reason: format!(
                    "pixel formats offered are [{}]{hint}; facetrack reads MJPG or YUYV",
                    list.join(", ")
                ),
            });
        };
        // The v4l crate panics on field/colour-space codes it does not know; a driver's odd
        // answer must not bring the program down.
        let set = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            device.set_format(&Format::new(WANT.0, WANT.1, fourcc))
        }));
        let format = match set {
            Ok(Ok(f)) => f,
            Ok(Err(e)) if e.raw_os_error() == Some(16) => {
                return Err(CaptureError::io(
                    name,
                    "setting the capture format (device busy: is another program using the camera?)",
                    e,
                ));
            }
            Ok(Err(e)) => return Err(CaptureError::io(name, "setting the capture format", e)),
            Err(_) => {
                return Err(CaptureError::invalid(
                    name,
                    "the driver answered the format request with codes the v4l crate does not know",
                ));
            }
        };
        if format.fourcc != fourcc {
            return Err(CaptureError::Unsupported {
                name: name.to_string(),
                reason: format!(
                    "asked for {} but the driver chose {}; facetrack reads MJPG or YUYV",
                    fourcc_str(&fourcc),
                    fourcc_str(&format.fourcc)
                ),
            });
        }
        rgb_len(name, format.width, format.height)?;
        let pixels = if fourcc == mjpg {
            Pixels::Mjpg
        } else {
            let min = format.width.div_ceil(2) as usize * 4;
            Pixels::Yuyv {
                stride: (format.stride as usize).max(min),
            }
        };
        let fps = device.params().ok().and_then(|p| {
            let f = p.interval;
            (f.numerator > 0 && f.denominator > 0)
                .then(|| f64::from(f.denominator) / f64::from(f.numerator))
        });
        let mut stream = MmapStream::with_buffers(&device, Type::VideoCapture, BUFFERS)
            .map_err(|e| CaptureError::io(name, "allocating mmap capture buffers", e))?;
        stream.set_timeout(TIMEOUT);
        Ok(V4l2Source {
            info: SourceInfo {
                name: name.to_string(),
                width: format.width,
                height: format.height,
                fps,
                frames: None,
                live: true,
            },
            stream: Some(stream),
            _device: device,
            pixels,
            yuv: YuvToRgb::bt601(false),
            seq: 0,
            bad_in_row: 0,
            origin: None,
        })
    }
}

impl Source for V4l2Source {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn read(&mut self, frame: &mut Frame) -> Result<bool, CaptureError> {
        let name = self.info.name.as_str();
        let (w, h) = (self.info.width, self.info.height);
        let Some(stream) = self.stream.as_mut() else {
            return Ok(false);
        };
        let (buf, meta) = match CaptureStream::next(stream) {
            Ok(x) => x,
            Err(e) if e.kind() == io::ErrorKind::TimedOut => {
                return Err(CaptureError::io(
                    name,
                    format!("waiting for a frame (none within {} s)", TIMEOUT.as_secs()),
                    e,
                ));
            }
            Err(e) if e.raw_os_error() == Some(ENODEV) => {
                return Err(CaptureError::io(
                    name,
                    "reading a frame (device disconnected)",
                    e,
                ));
            }
            Err(e) => return Err(CaptureError::io(name, "dequeuing a frame", e)),
        };
        let captured = Instant::now();
        let seq = self.seq;
        self.seq += 1;
        let used = (meta.bytesused as usize).min(buf.len());
        let data = &buf[..used];
        // Timed before decoding, so that a picture that fails to decode still has its time
        // (a recorder keeps its bytes: Source::read).
        let ts = meta.timestamp;
        let driver_s =
            (ts.sec != 0 || ts.usec != 0).then_some(ts.sec as f64 + ts.usec as f64 * 1e-6);
        let (t0, d0) = *self.origin.get_or_insert((captured, driver_s));
        let time = match (driver_s, d0) {
            (Some(d), Some(d0)) => d - d0,
            _ => captured.duration_since(t0).as_secs_f64(),
        };
        frame.set_meta(seq, time, captured, w, h);
        frame.jpeg.clear();
        if self.pixels == Pixels::Mjpg {
            // The camera's bytes as they came, for `record` (Frame::jpeg); room for a whole
            // buffer at once, so that the frame's copy is not reallocated as sizes vary.
            frame.jpeg.reserve(buf.len());
            frame.jpeg.extend_from_slice(data);
        }
        let result = if meta.flags.contains(BufferFlags::ERROR) || used == 0 {
            Err("the driver flagged the buffer as corrupt or empty".to_string())
        } else {
            match self.pixels {
                Pixels::Mjpg => match decode_jpeg_rgb8(data, &mut frame.rgb) {
                    Ok(size) if size == (w, h) => Ok(()),
                    Ok((pw, ph)) => Err(format!(
                        "MJPEG picture is {pw}x{ph}, expected {w}x{h} as negotiated"
                    )),
                    Err(e) => Err(jpeg_error_reason(&e)),
                },
                Pixels::Yuyv { stride } => {
                    if self
                        .yuv
                        .yuyv(data, w as usize, h as usize, stride, &mut frame.rgb)
                    {
                        Ok(())
                    } else {
                        Err(format!(
                            "YUYV buffer of {used} bytes is too short for {w}x{h}"
                        ))
                    }
                }
            }
        };
        match result {
            Ok(()) => {
                self.bad_in_row = 0;
                Ok(true)
            }
            // Skipped, with a warning, by the pipeline (unless too many come in a row).
            Err(reason) => Err(CaptureError::camera_picture(
                name,
                seq,
                &mut self.bad_in_row,
                reason,
            )),
        }
    }
}

impl Drop for V4l2Source {
    fn drop(&mut self) {
        // The v4l stream panics in its own drop if stopping fails for any reason but a vanished
        // device; stop it here first, and leak it rather than panic when that fails.
        if let Some(mut stream) = self.stream.take() {
            match stream.stop() {
                Ok(()) => drop(stream),
                Err(e) if e.raw_os_error() == Some(ENODEV) => drop(stream),
                Err(e) => {
                    tracing::warn!(
                        "{}: stopping the capture stream failed: {e}",
                        self.info.name
                    );
                    std::mem::forget(stream);
                }
            }
        }
    }
}

fn fourcc_str(f: &FourCC) -> String {
    f.repr
        .iter()
        .map(|&b| if b.is_ascii_graphic() { b as char } else { '?' })
        .collect::<String>()
        .trim_end_matches(['?', ' '])
        .to_string()
}
