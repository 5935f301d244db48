//! The per-frame tracker, single-threaded (the refinement stage runs it): acquiring -> tracking ->
//! lost -> acquiring.
//!
//! - **Acquiring**: the detector's box (from the lookup stage, or run here if that stage did not)
//!   starts a single-image fit ([`ImageFitter::fit_box`]). If its confidence reaches
//!   [`TrackConfig::acquire_confidence`] the frame is already `tracking`; otherwise the tracker
//!   stays acquiring.
//! - **Tracking**: a constant-velocity prediction of the pose (expressions, gaze and light carry
//!   over) is the start and, through the temporal prior, the anchor of a budgeted refinement of
//!   the tracking set (pose, 53 expressions, gaze, light). Over the first
//!   [`TrackConfig::person_frames`] tracked frames identity and texture are refined too, then
//!   held. When the motion is large or the residual jumps, the AAAAM the lookup stage picked
//!   gives a coarse pose update first (kept only if it lowers the energy).
//! - **Lost**: the confidence fell under [`TrackConfig::lost_confidence`], the face left the
//!   image, or the detector (run every [`TrackConfig::detect_every`] frames) twice in a row saw no
//!   face where the model is. The next frame acquires again.

use super::TrackConfig;
use crate::aaaam::Aaaam;
use crate::fit::detect::{Detector, FaceBox};
use crate::fit::image::{FitError, ImageFitConfig, ImageFitter, confidence};
use crate::fit::params::ParamSet;
use crate::fit::solve::{FitOptions, Fitter};
use crate::model::{FaceModel, FaceParams, rotation_angle_deg};
use crate::render::Camera;
use glam::Vec3;
use std::time::Instant;

/// The tracker's state on a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrackState {
    Acquiring,
    Tracking,
    Lost,
}

impl TrackState {
    pub fn as_str(self) -> &'static str {
        match self {
            TrackState::Acquiring => "acquiring",
            TrackState::Tracking => "tracking",
            TrackState::Lost => "lost",
        }
    }
}

/// What the stages before refinement learned about a frame.
#[derive(Clone, Copy, Debug, Default)]
pub struct Hints<'a> {
    /// `None`: the detector did not run on this frame; `Some(None)`: it ran and found no face.
    pub detection: Option<Option<FaceBox>>,
    /// The AAAAM nearest the predicted state.
    pub aaaam: Option<&'a Aaaam>,
}

/// The tracker's result for one frame.
#[derive(Clone, Debug)]
pub struct Step {
    pub state: TrackState,
    /// The estimate (only when tracking).
    pub params: Option<FaceParams>,
    /// Residual of the last fit tried on the frame (mean squared colour error).
    pub residual: Option<f32>,
    pub confidence: f32,
    pub iterations: usize,
    /// Even the first step could not finish before the deadline.
    pub over_budget: bool,
    /// Whether the AAAAM's coarse update was used.
    pub used_aaaam: bool,
    /// Per-part timings, milliseconds (`detect`, `acquire`, `refine`).
    pub timings_ms: Vec<(&'static str, f64)>,
}

/// The tracker of one camera.
pub struct Tracker {
    cfg: TrackConfig,
    cam: Camera,
    acquirer: ImageFitter,
    detector: Detector,
    fitter: Fitter,
    state: TrackState,
    /// The last two estimates (newest first) for the constant-velocity prediction.
    prev: Option<FaceParams>,
    prev2: Option<FaceParams>,
    tracked: usize,
    last_residual: f32,
    misses: usize,
    shape: Vec<Vec3>,
}

impl Tracker {
    /// A tracker for frames of camera `cam`; `db` gives the acquisition its AAAAM start.
    pub fn new(
        model: &FaceModel,
        cam: &Camera,
        cfg: &TrackConfig,
        db: crate::aaaam::Database,
    ) -> Result<Tracker, FitError> {
        let acquire_cfg = ImageFitConfig {
            identity: cfg.identity,
            texture: cfg.texture,
            ..ImageFitConfig::default()
        };
        Ok(Tracker {
            acquirer: ImageFitter::new(model, cam, acquire_cfg, db)?,
            detector: Detector::new(Default::default())?,
            fitter: Fitter::new(model, cam),
            cfg: cfg.clone(),
            cam: *cam,
            state: TrackState::Acquiring,
            prev: None,
            prev2: None,
            tracked: 0,
            last_residual: 0.0,
            misses: 0,
            shape: Vec::new(),
        })
    }

    /// The state after the last frame.
    pub fn state(&self) -> TrackState {
        self.state
    }

    /// The latest estimate, if tracking.
    pub fn estimate(&self) -> Option<&FaceParams> {
        self.prev.as_ref()
    }

    /// Processes one RGB8 frame (the camera's size) with its deadline.
    pub fn step(
        &mut self,
        model: &FaceModel,
        rgb: &[u8],
        hints: Hints,
        deadline: Instant,
    ) -> Result<Step, FitError> {
        if self.state == TrackState::Lost {
            self.state = TrackState::Acquiring;
        }
        match self.state {
            TrackState::Tracking => self.track(model, rgb, hints, deadline),
            _ => self.acquire(model, rgb, hints, deadline),
        }
    }

    fn acquire(
        &mut self,
        model: &FaceModel,
        rgb: &[u8],
        hints: Hints,
        deadline: Instant,
    ) -> Result<Step, FitError> {
        let mut timings = Vec::new();
        let detection = match hints.detection {
            Some(d) => d,
            None => {
                let t = Instant::now();
                let d = self.detector.best(rgb, self.cam.width, self.cam.height)?;
                timings.push(("detect", ms(t)));
                d
            }
        };
        let mut step = Step {
            state: TrackState::Acquiring,
            params: None,
            residual: None,
            confidence: 0.0,
            iterations: 0,
            over_budget: false,
            used_aaaam: false,
            timings_ms: timings,
        };
        let Some(face_box) = detection else {
            return Ok(step);
        };
        let t = Instant::now();
        let fit = self.acquirer.fit_box(model, rgb, face_box)?;
        step.timings_ms.push(("acquire", ms(t)));
        step.over_budget = Instant::now() > deadline;
        let Some(fit) = fit else { return Ok(step) };
        step.residual = Some(fit.fit.residual);
        step.confidence = fit.confidence;
        step.iterations = fit.fit.iterations;
        if fit.confidence >= self.cfg.acquire_confidence {
            self.state = TrackState::Tracking;
            self.tracked = 1;
            self.misses = 0;
            self.last_residual = fit.fit.residual;
            self.prev2 = None;
            self.prev = Some(fit.fit.params.clone());
            step.state = TrackState::Tracking;
            step.params = Some(fit.fit.params);
        }
        Ok(step)
    }

    /// The constant-velocity prediction from the last two estimates.
    fn predict(&self) -> Option<FaceParams> {
        let p1 = self.prev.as_ref()?;
        let mut q = p1.clone();
        if let Some(p2) = &self.prev2 {
            let turn = p1.pose.rotation * p2.pose.rotation.transpose();
            q.pose.rotation = turn * p1.pose.rotation;
            q.pose.t_cm = p1.pose.t_cm + (p1.pose.t_cm - p2.pose.t_cm);
        }
        Some(q)
    }

    fn lose(&mut self, mut step: Step) -> Step {
        self.state = TrackState::Lost;
        self.prev = None;
        self.prev2 = None;
        self.tracked = 0;
        step.state = TrackState::Lost;
        step.params = None;
        step
    }

    fn track(
        &mut self,
        model: &FaceModel,
        rgb: &[u8],
        hints: Hints,
        deadline: Instant,
    ) -> Result<Step, FitError> {
        let t0 = Instant::now();
        let Some(pred) = self.predict() else {
            self.state = TrackState::Acquiring;
            return self.acquire(model, rgb, hints, deadline);
        };
        let mut step = Step {
            state: TrackState::Tracking,
            params: None,
            residual: None,
            confidence: 0.0,
            iterations: 0,
            over_budget: false,
            used_aaaam: false,
            timings_ms: Vec::new(),
        };
        let grid = self
            .fitter
            .grid_for(model, &self.cam, &pred, self.cfg.samples, 0.15)?;
        let Some(grid) = grid else {
            return Ok(self.lose(step)); // the face left the image
        };
        let set = if self.tracked < self.cfg.person_frames {
            ParamSet {
                identity: self.cfg.identity,
                texture: self.cfg.texture,
                ..ParamSet::tracking()
            }
        } else {
            ParamSet::tracking()
        };
        // The temporal prior pulls toward the last estimate (a still face stays still); the
        // constant-velocity prediction is only the start.
        let anchor = self.prev.clone().unwrap_or_else(|| pred.clone());
        let opts = FitOptions {
            samples: self.cfg.samples,
            max_iterations: self.cfg.max_iterations,
            tolerance: self.cfg.tolerance,
            temporal: Some((anchor, self.cfg.temporal_weight)),
            deadline: Some(deadline),
            ..FitOptions::default()
        };
        // A coarse update by the AAAAM when the motion is large or the residual jumps.
        let mut start = pred.clone();
        if let (Some(a), Some(p1)) = (hints.aaaam, &self.prev) {
            let motion = rotation_angle_deg(pred.pose.rotation, p1.pose.rotation);
            let e_pred = self
                .fitter
                .energy(model, &self.cam, rgb, &pred, &set, &grid, &opts)?;
            let jump = self.residual_at_prediction(e_pred);
            if motion > self.cfg.aaaam_motion_deg || jump {
                model.shape_of(&pred, &mut self.shape);
                let (pose, _) = a.fit(model, &self.shape, &pred.pose, &self.cam, rgb, 5);
                let mut cand = pred.clone();
                cand.pose = pose;
                let e = self
                    .fitter
                    .energy(model, &self.cam, rgb, &cand, &set, &grid, &opts)?;
                if e < e_pred {
                    start = cand;
                    step.used_aaaam = true;
                }
            }
        }
        let r = self
            .fitter
            .fit(model, &self.cam, rgb, &start, &set, &grid, &opts)?;
        step.timings_ms.push(("refine", ms(t0)));
        step.over_budget = r.first_step_done.is_none_or(|t| t > deadline);
        step.iterations = r.iterations;
        step.residual = Some(r.residual);
        step.confidence = confidence(r.residual);
        if step.confidence < self.cfg.lost_confidence || r.covered < self.cfg.samples / 8 {
            return Ok(self.lose(step));
        }
        if let Some(d) = hints.detection {
            // The detector's check: a face box around the model's nose, or a miss.
            let nose = {
                model.shape_of(&r.params, &mut self.shape);
                let x = model.surface_point(&model.landmarks[30], &self.shape);
                self.cam.project(r.params.pose.apply(x))
            };
            let near = d.is_some_and(|b| {
                let grow = 0.25 * b.width;
                FaceBox {
                    x: b.x - grow,
                    y: b.y - grow,
                    width: b.width + 2.0 * grow,
                    height: b.height + 2.0 * grow,
                    score: b.score,
                }
                .contains(nose.x, nose.y)
            });
            self.misses = if near { 0 } else { self.misses + 1 };
            if self.misses >= 2 {
                return Ok(self.lose(step));
            }
        }
        self.last_residual = r.residual;
        self.prev2 = self.prev.take();
        self.prev = Some(r.params.clone());
        self.tracked += 1;
        step.params = Some(r.params);
        Ok(step)
    }

    /// Whether the energy at the prediction says the residual jumped (the fitter's last render
    /// holds the prediction; its residual is compared with the last frame's).
    fn residual_at_prediction(&self, _energy: f32) -> bool {
        let r = self.fitter.last_residual();
        r > self.cfg.residual_jump * self.last_residual.max(1e-4)
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}
