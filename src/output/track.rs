//! Records of tracked frames: the face fields from an estimate, with the landmarks projected and
//! their visibility taken from a half-resolution depth-only render of it (the depth test needs
//! no more; buffers reused from frame to frame).

use super::record::FrameRecord;
use crate::model::{FaceModel, FaceParams};
use crate::render::{Camera, MeshRef, RenderError, Renderer, Target, landmarks};
use glam::{Vec2, Vec3};

/// Makes [`FrameRecord`]s; owns the render buffers the landmark visibility needs.
pub struct RecordMaker {
    renderer: Renderer,
    target: Target,
    shape: Vec<Vec3>,
    px: Vec<Vec2>,
    visible: Vec<bool>,
}

impl RecordMaker {
    pub fn new(model: &FaceModel) -> RecordMaker {
        RecordMaker {
            renderer: Renderer::new(),
            target: Target::new(0, 0),
            shape: Vec::new(),
            px: vec![Vec2::ZERO; model.landmarks.len()],
            visible: vec![false; model.landmarks.len()],
        }
    }

    /// Sizes the buffers for `width x height` frames (else the first record does: the output
    /// stage calls it before the first frame, so that the first record does not pay for it).
    pub fn prepare(&mut self, width: u32, height: u32) {
        self.target.resize(width.div_ceil(2), height.div_ceil(2));
    }

    /// Makes `rec` the record of frame `frame` at time `t`: its face fields from `params` (all
    /// `null` without), in the buffers `rec` already holds. Its `fit` is left to the caller.
    /// A warm tracked frame allocates nothing (`tests/alloc.rs`).
    pub fn record_into(
        &mut self,
        model: &FaceModel,
        cam: &Camera,
        frame: u64,
        t: f64,
        params: Option<&FaceParams>,
        rec: &mut FrameRecord,
    ) -> Result<(), RenderError> {
        rec.frame = frame;
        rec.t = t;
        rec.camera = cam.into();
        self.prepare(cam.width, cam.height);
        let half = cam.window(0, 0, 2, cam.width.div_ceil(2), cam.height.div_ceil(2));
        let Some(p) = params else {
            rec.clear_face();
            return Ok(());
        };
        model.shape_of(p, &mut self.shape);
        self.renderer.render_depth(
            &MeshRef::of(model, &self.shape),
            &half,
            &p.pose,
            &mut self.target,
        )?;
        landmarks(
            model,
            &self.shape,
            &p.pose,
            &half,
            &self.target,
            &mut self.px,
            &mut self.visible,
        );
        for v in &mut self.px {
            *v *= 2.0; // half-resolution pixels to the camera's
        }
        rec.set_face(model, p, &self.px, &self.visible);
        Ok(())
    }
}
