//! `camera:N` through nokhwa (cargo feature `nokhwa`; its V4L2 backend only, without its own
//! decoders). Asks for MJPEG near 640x480 at 30 fps, else YUYV near 640x480, else any MJPEG or
//! YUYV mode; MJPEG is decoded with [`decode_jpeg_rgb8`] (and handed out as it came:
//! [`Frame::jpeg`]), YUYV with our BT.601 limited-range converter. nokhwa gives no buffer
//! timestamps: `captured` is the instant the frame came back and `stream_time_s` is measured
//! from the first frame's. Pictures
//! that fail to decode are [`CaptureError::BadPicture`]s (skipped with a warning and counted by
//! the pipeline; still counted in `seq`); 30 in a row are an error that ends the stream.

use std::time::Instant;

use ::nokhwa::Camera;
use ::nokhwa::utils::{
    CameraFormat, CameraIndex, FrameFormat, RequestedFormat, RequestedFormatType,
};

use super::avi::{decode_jpeg_rgb8, jpeg_error_reason};
use super::yuv::YuvToRgb;
use super::{CaptureError, Frame, Source, SourceInfo, rgb_len};

const DECODABLE: [FrameFormat; 2] = [FrameFormat::MJPEG, FrameFormat::YUYV];

pub(super) struct NokhwaSource {
    info: SourceInfo,
    camera: Camera,
    format: FrameFormat,
    yuv: YuvToRgb,
    seq: u64,
    /// Unusable pictures since the last good one.
    bad_in_row: u32,
    origin: Option<Instant>,
}

// SAFETY: `Camera` is not `Send` only because it boxes its backend as a plain
// `dyn CaptureBackendTrait` (nokhwa asserts `Send` itself with its `camera-sync-impl` feature).
// With the only backend this build enables (`input-v4l`), the box holds a `V4LCaptureDevice`,
// whose fields (format and info values, an `Arc<Mutex<v4l::Device>>`, a `v4l` mmap stream of
// `Arc<Handle>` and `&mut [u8]` buffers) are all `Send`; the source is used from one thread at a
// time (`&mut self`), so moving it between threads is sound.
unsafe impl Send for NokhwaSource {}

impl NokhwaSource {
    pub(super) fn open(name: &str, index: u32) -> Result<NokhwaSource, CaptureError> {
        // nokhwa's V4L2 backend opens /dev/video{index}; say plainly when there is none.
        if !std::path::Path::new(&format!("/dev/video{index}")).exists() {
            return Err(CaptureError::NoDevice {
                name: name.to_string(),
            });
        }
        let requests = [
            RequestedFormatType::Closest(CameraFormat::new_from(640, 480, FrameFormat::MJPEG, 30)),
            RequestedFormatType::Closest(CameraFormat::new_from(640, 480, FrameFormat::YUYV, 30)),
            RequestedFormatType::None,
        ];
        let mut last_error = String::new();
        let mut camera = None;
        for request in requests {
            match Camera::new(
                CameraIndex::Index(index),
                RequestedFormat::with_formats(request, &DECODABLE),
            ) {
                Ok(c) => {
                    camera = Some(c);
                    break;
                }
                Err(e) => last_error = e.to_string(),
            }
        }
        let Some(mut camera) = camera else {
            return Err(CaptureError::Unsupported {
                name: name.to_string(),
                reason: format!(
                    "cannot open camera {index} in MJPEG or YUYV, the pixel formats facetrack reads (nokhwa: {last_error})"
                ),
            });
        };
        let format = camera.camera_format();
        if !DECODABLE.contains(&format.format()) {
            return Err(CaptureError::Unsupported {
                name: name.to_string(),
                reason: format!(
                    "camera {index} delivers {}; facetrack reads MJPEG or YUYV",
                    format.format()
                ),
            });
        }
        rgb_len(name, format.width(), format.height())?;
        camera.open_stream().map_err(|e| CaptureError::Invalid {
            name: name.to_string(),
            reason: format!("cannot start streaming from camera {index}: {e}"),
        })?;
        let fps = format.frame_rate();
        Ok(NokhwaSource {
            info: SourceInfo {
                name: name.to_string(),
                width: format.width(),
                height: format.height(),
                fps: (fps > 0).then_some(f64::from(fps)),
                frames: None,
                live: true,
            },
            camera,
            format: format.format(),
            yuv: YuvToRgb::bt601(false),
            seq: 0,
            bad_in_row: 0,
            origin: None,
        })
    }
}

impl Source for NokhwaSource {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn read(&mut self, frame: &mut Frame) -> Result<bool, CaptureError> {
        let name = self.info.name.as_str();
        let (w, h) = (self.info.width, self.info.height);
        let data = self.camera.frame_raw().map_err(|e| CaptureError::Invalid {
            name: name.to_string(),
            reason: format!("reading a frame failed: {e}"),
        })?;
        let captured = Instant::now();
        let seq = self.seq;
        self.seq += 1;
        // Timed before decoding, so that a picture that fails to decode still has its time
        // (a recorder keeps its bytes: Source::read).
        let t0 = *self.origin.get_or_insert(captured);
        frame.set_meta(
            seq,
            captured.duration_since(t0).as_secs_f64(),
            captured,
            w,
            h,
        );
        frame.jpeg.clear();
        if self.format == FrameFormat::MJPEG {
            // The camera's bytes as they came, for `record` (Frame::jpeg).
            frame.jpeg.extend_from_slice(&data);
        }
        let result = match self.format {
            FrameFormat::MJPEG => match decode_jpeg_rgb8(&data, &mut frame.rgb) {
                Ok(size) if size == (w, h) => Ok(()),
                Ok((pw, ph)) => Err(format!(
                    "MJPEG picture is {pw}x{ph}, expected {w}x{h} as negotiated"
                )),
                Err(e) => Err(jpeg_error_reason(&e)),
            },
            _ => {
                let stride = w.div_ceil(2) as usize * 4;
                if self
                    .yuv
                    .yuyv(&data, w as usize, h as usize, stride, &mut frame.rgb)
                {
                    Ok(())
                } else {
                    Err(format!(
                        "YUYV buffer of {} bytes is too short for {w}x{h}",
                        data.len()
                    ))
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
