//! Drawing on 8-bit RGB images: landmarks and a rendered model blended over a picture, and a
//! video of tracking records drawn over their frames ([`OverlayVideo`]).

use super::avi::{AviWriter, encode_jpeg_rgb8};
use super::record::FrameRecord;
use crate::capture::avi::AviError;
use crate::model::{FaceModel, Texture};
use crate::render::{Camera, RenderError, Renderer, Target};
use glam::{Vec2, Vec3};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

/// An 8-bit RGB image, row-major, `width * height * 3` bytes.
pub struct RgbImage<'a> {
    pub width: u32,
    pub height: u32,
    pub data: &'a mut [u8],
}

impl RgbImage<'_> {
    #[inline]
    fn put(&mut self, x: i32, y: i32, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.width && (y as u32) < self.height {
            let i = (y as usize * self.width as usize + x as usize) * 3;
            self.data[i..i + 3].copy_from_slice(&c);
        }
    }

    /// A small cross at `p` (pixel centres at integers).
    pub fn cross(&mut self, p: Vec2, r: i32, c: [u8; 3]) {
        let (x, y) = (p.x.round() as i32, p.y.round() as i32);
        for d in -r..=r {
            self.put(x + d, y, c);
            self.put(x, y + d, c);
        }
    }

    /// Paints a frame `px` pixels wide around the image's edge.
    pub fn border(&mut self, px: u32, c: [u8; 3]) {
        let (w, h) = (self.width as i32, self.height as i32);
        let px = px as i32;
        for y in 0..h {
            for x in 0..w {
                if x < px || y < px || x >= w - px || y >= h - px {
                    self.put(x, y, c);
                }
            }
        }
    }

    /// Blends the covered pixels of `render` (the image's size) over the image with opacity
    /// `alpha`.
    pub fn blend_render(&mut self, render: &Target, alpha: f32) {
        for i in 0..render.len() {
            if render.covered(i) {
                self.blend(i, render.color[i], alpha);
            }
        }
    }

    /// Draws landmarks as crosses: green where `visible`, orange where hidden.
    pub fn landmarks(&mut self, points: impl IntoIterator<Item = Vec2>, visible: &[bool]) {
        for (p, &v) in points.into_iter().zip(visible) {
            self.cross(p, 2, if v { [0, 255, 0] } else { [255, 160, 0] });
        }
    }

    /// Blends `colour` (linear, in \[0, 1\]) over pixel `i` with opacity `alpha`.
    pub fn blend(&mut self, i: usize, colour: Vec3, alpha: f32) {
        let c = colour.clamp(Vec3::ZERO, Vec3::ONE) * 255.0;
        for (k, v) in c.to_array().iter().enumerate() {
            let o = &mut self.data[i * 3 + k];
            *o = (*o as f32 * (1.0 - alpha) + v * alpha).round() as u8;
        }
    }
}

/// The border colours of [`OverlayVideo`]'s frames, by state.
pub const TRACKING_COLOUR: [u8; 3] = [40, 200, 60];
pub const ACQUIRING_COLOUR: [u8; 3] = [240, 170, 0];
pub const LOST_COLOUR: [u8; 3] = [220, 40, 40];
/// A frame without a record (dropped to keep up).
pub const NO_RECORD_COLOUR: [u8; 3] = [128, 128, 128];
/// Border width, pixels.
pub const BORDER_PX: u32 = 4;
/// The fitted model's opacity over its frame.
const MODEL_ALPHA: f32 = 0.45;
/// JPEG quality of the video's pictures.
const JPEG_QUALITY: u8 = 85;

#[derive(Debug, thiserror::Error)]
pub enum OverlayError {
    #[error(transparent)]
    Avi(#[from] AviError),
    #[error("rendering frame {0}: {1}")]
    Render(u64, RenderError),
    #[error("{path}: frame {frame} has {got} bytes of RGB, expected {want} ({width}x{height})")]
    FrameSize {
        path: String,
        frame: u64,
        got: usize,
        want: usize,
        width: u32,
        height: u32,
    },
}

/// An MJPEG AVI of tracking records drawn over their frames (`facetrack track --overlay`): on
/// a frame with a face, the fitted model blended in (its render through the record's camera)
/// and the 68 landmarks (green visible, orange hidden); around every frame a border by state
/// ([`TRACKING_COLOUR`], [`ACQUIRING_COLOUR`], [`LOST_COLOUR`], [`NO_RECORD_COLOUR`]). Its
/// buffers are reused from frame to frame.
pub struct OverlayVideo {
    path: String,
    writer: AviWriter<BufWriter<File>>,
    width: u32,
    height: u32,
    renderer: Renderer,
    target: Target,
    shape: Vec<Vec3>,
    texture: Texture,
    jpeg: Vec<u8>,
}

impl OverlayVideo {
    /// Creates `path` for frames of `width` x `height` at `fps` (stored as a rational with
    /// denominator 1000).
    pub fn create(
        path: &Path,
        model: &FaceModel,
        width: u32,
        height: u32,
        fps: f64,
    ) -> Result<OverlayVideo, OverlayError> {
        let num = (fps * 1000.0).round().clamp(1.0, u32::MAX as f64) as u32;
        Ok(OverlayVideo {
            path: path.display().to_string(),
            writer: AviWriter::create(path, width, height, num, 1000)?,
            width,
            height,
            renderer: Renderer::new(),
            target: Target::new(width, height),
            shape: Vec::new(),
            texture: model.texture.mean.clone(),
            jpeg: Vec::new(),
        })
    }

    /// Draws `record` (if any) over frame `frame`'s pixels `rgb` (packed RGB8, the video's
    /// size; drawn in place) and appends the picture.
    pub fn add(
        &mut self,
        model: &FaceModel,
        frame: u64,
        rgb: &mut [u8],
        record: Option<&FrameRecord>,
    ) -> Result<(), OverlayError> {
        let (width, height) = (self.width, self.height);
        let want = width as usize * height as usize * 3;
        if rgb.len() != want {
            return Err(OverlayError::FrameSize {
                path: self.path.clone(),
                frame,
                got: rgb.len(),
                want,
                width,
                height,
            });
        }
        let mut img = RgbImage {
            width,
            height,
            data: rgb,
        };
        let state = record.and_then(|r| r.fit.as_ref()?.state.as_deref());
        if let Some(r) = record
            && let Some(p) = r.params(model)
        {
            let c = &r.camera;
            let cam = Camera {
                fx: c.fx,
                fy: c.fy,
                cx: c.cx,
                cy: c.cy,
                width,
                height,
            };
            model.texture_instance(&p.texture, &mut self.texture);
            self.renderer
                .render_face(
                    model,
                    &p,
                    &mut self.shape,
                    &self.texture,
                    &cam,
                    Vec3::ZERO,
                    &mut self.target,
                )
                .map_err(|e| OverlayError::Render(frame, e))?;
            img.blend_render(&self.target, MODEL_ALPHA);
            if let (Some(px), Some(vis)) = (&r.landmarks68_px, &r.landmarks68_visible) {
                img.landmarks(px.iter().map(|p| Vec2::from_array(*p)), vis);
            }
        }
        let border = match (record, state) {
            (None, _) => NO_RECORD_COLOUR,
            (Some(_), Some("acquiring")) => ACQUIRING_COLOUR,
            (Some(_), Some("lost")) => LOST_COLOUR,
            (Some(_), _) => TRACKING_COLOUR,
        };
        img.border(BORDER_PX, border);
        encode_jpeg_rgb8(img.data, width, height, JPEG_QUALITY, &mut self.jpeg)?;
        self.writer.write_jpeg(&self.jpeg)?;
        Ok(())
    }

    /// Finishes the file (its index and headers); returns the number of pictures.
    pub fn finish(self) -> Result<usize, OverlayError> {
        let n = self.writer.frame_count();
        self.writer.finish()?;
        Ok(n)
    }
}
