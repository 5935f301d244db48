//! Fitting a single picture: the learned front-end finds the faces and their points, and each
//! face is fitted from its points ([`ImageFitter::fit_points`]): the same start and feature term
//! as the tracker's acquisition, with the single-image fit's coarse-to-fine phases. The
//! front-end looks for faces of any size ([`Frontend::detect_any_size`]) and settles each
//! face's region ([`Frontend::landmarks_settled`]); where it finds none, there is none. Without
//! the front-end (the ablation), the face detector's box is fitted ([`ImageFitter::fit`]).

use super::frontend_points::FRONTEND_POINTS;
use super::landmarks::{FIRST_POINT, FrameLandmarks};
use crate::aaaam::Database;
use crate::capture::Frame;
use crate::fit::image::{FitError, ImageFit, ImageFitConfig, ImageFitter};
use crate::fit::landmarks::LandmarkTarget;
use crate::frontend::{Detection, Frontend, FrontendError};
use crate::model::FaceModel;
use crate::render::Camera;
use thiserror::Error;

/// The landmark model's presence under which its mesh is no face (MediaPipe's own threshold).
pub const MIN_PRESENCE: f32 = 0.5;

/// The noise of the front-end's points in a picture's fit, pixels of the landmark model's
/// input ([`FrameLandmarks::noise_px`], capped at the feature term's
/// [`crate::fit::features::FeatureOptions::sigma_px`], 2 px): the cap holds down to a region of
/// 256 px (a face about 115 px wide, smaller than any the 2 px were tuned on), and a smaller
/// face's points get a proportionally smaller noise. The tracker keeps the fixed 2 px: on the
/// shipped clips shrunk to faces 40-60 px wide, the scaled noise there left the tracked pose
/// further off (docs/measurements.md).
pub const PICTURE_POINT_NOISE_INPUT_PX: f32 = 1.5;

#[derive(Debug, Error)]
pub enum PhotoError {
    #[error(transparent)]
    Fit(#[from] FitError),
    #[error(transparent)]
    Frontend(#[from] FrontendError),
    #[error(
        "without the front-end and without the photometric term there is nothing to fit: expected one of them on"
    )]
    NothingToFit,
}

/// Single-picture fits at one picture size: the front-end, the fitter and their buffers.
pub struct PhotoFitter {
    /// `None`: every fit is from the face detector's box.
    frontend: Option<Frontend>,
    fitter: ImageFitter,
    detections: Vec<Detection>,
    frame: Frame,
}

impl PhotoFitter {
    /// Loads the front-end and makes the fitter for pictures seen through `cam`.
    pub fn new(
        model: &FaceModel,
        cam: &Camera,
        config: ImageFitConfig,
        db: Database,
    ) -> Result<PhotoFitter, PhotoError> {
        Self::with_frontend(model, cam, config, db, true)
    }

    /// [`PhotoFitter::new`], or without the front-end (`frontend` false): every fit from the
    /// face detector's box, as an ablation.
    pub fn with_frontend(
        model: &FaceModel,
        cam: &Camera,
        config: ImageFitConfig,
        db: Database,
        frontend: bool,
    ) -> Result<PhotoFitter, PhotoError> {
        if !frontend && !config.solver.photometric {
            return Err(PhotoError::NothingToFit);
        }
        let mut frame = Frame::empty();
        frame.width = cam.width;
        frame.height = cam.height;
        Ok(PhotoFitter {
            frontend: if frontend {
                Some(Frontend::new()?)
            } else {
                None
            },
            fitter: ImageFitter::new(model, cam, config, db)?,
            detections: Vec::new(),
            frame,
        })
    }

    pub fn camera(&self) -> &Camera {
        self.fitter.camera()
    }

    /// The single-image fitter (for rendering the last fit).
    pub fn image_fitter_mut(&mut self) -> &mut ImageFitter {
        &mut self.fitter
    }

    /// The largest face of `rgb` (RGB8 of the camera's size) fitted; `Ok(None)`: no face found.
    pub fn fit(&mut self, model: &FaceModel, rgb: &[u8]) -> Result<Option<ImageFit>, PhotoError> {
        let faces = self.faces(rgb)?;
        match faces.into_iter().next() {
            Some(l) => self.fit_landmarks(model, rgb, &l),
            None if self.frontend.is_some() => Ok(None),
            None => Ok(self.fitter.fit(model, rgb)?),
        }
    }

    /// Every face the front-end finds in `rgb`, largest first, each fitted on its own (a face
    /// whose fit fails is left out); without the front-end, the face detector's best box.
    pub fn fit_all(&mut self, model: &FaceModel, rgb: &[u8]) -> Result<Vec<ImageFit>, PhotoError> {
        let faces = self.faces(rgb)?;
        if self.frontend.is_none() {
            return Ok(self.fitter.fit(model, rgb)?.into_iter().collect());
        }
        let mut out = Vec::new();
        for l in faces {
            if let Some(f) = self.fit_landmarks(model, rgb, &l)? {
                out.push(f);
            }
        }
        Ok(out)
    }

    /// The points of each face the detector finds, largest first, those with a mesh the
    /// landmark model calls a face.
    pub fn faces(&mut self, rgb: &[u8]) -> Result<Vec<FrameLandmarks>, PhotoError> {
        let Some(frontend) = self.frontend.as_mut() else {
            return Ok(Vec::new());
        };
        self.frame.rgb.clear();
        self.frame.rgb.extend_from_slice(rgb);
        frontend.detect_any_size(&self.frame, &mut self.detections)?;
        self.detections
            .sort_by(|a, b| (b.width * b.height).total_cmp(&(a.width * a.height)));
        let mut out = Vec::new();
        for d in &self.detections {
            let mesh = frontend.landmarks_settled(&self.frame, d)?;
            if mesh.presence >= MIN_PRESENCE {
                out.push(FrameLandmarks {
                    seq: 0,
                    points: mesh.ibug68_inner(),
                    presence: mesh.presence,
                    region_px: mesh.roi.size,
                });
            }
        }
        Ok(out)
    }

    /// Fits the face whose points are `l`.
    pub fn fit_landmarks(
        &mut self,
        model: &FaceModel,
        rgb: &[u8],
        l: &FrameLandmarks,
    ) -> Result<Option<ImageFit>, PhotoError> {
        let targets: Vec<LandmarkTarget> = landmark_targets(l).collect();
        let sigma_px = l.noise_px(
            PICTURE_POINT_NOISE_INPUT_PX,
            self.fitter.config.features.sigma_px,
        );
        Ok(self
            .fitter
            .fit_points(model, rgb, &targets, sigma_px, l.presence)?)
    }
}

/// The feature term's targets for points 17-67 found by the front-end: each on its surface
/// point ([`FRONTEND_POINTS`]), weight 1. The tracker, its acquisition and the single-image
/// fit all take them from here (an iterator: the tracker's refinement allocates nothing).
pub fn landmark_targets(l: &FrameLandmarks) -> impl Iterator<Item = LandmarkTarget> + '_ {
    debug_assert_eq!(FIRST_POINT, 17);
    FRONTEND_POINTS
        .iter()
        .zip(&l.points)
        .map(|(sp, p)| LandmarkTarget {
            point: *sp,
            px: glam::Vec2::from(*p),
            weight: 1.0,
        })
}
