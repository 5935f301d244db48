//! The per-frame tracker, single-threaded (the refinement stage runs it): acquiring -> tracking ->
//! lost -> acquiring.
//!
//! - **Acquiring**: the detector's box (from the lookup stage, or run here if that stage did not)
//!   starts a single-image fit ([`ImageFitter::fit_box`]). If its confidence reaches
//!   [`TrackConfig::acquire_confidence`] the frame is already `tracking`; otherwise the tracker
//!   stays acquiring.
//! - **Tracking**: a constant-velocity prediction of the pose (expressions, gaze and light carry
//!   over) is the start of a budgeted refinement of the tracking set (pose, 53 expressions, gaze,
//!   light); the temporal prior pulls toward a half-velocity prediction. Over the first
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
use crate::fit::solve::{FitOptions, FitResult, Fitter};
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
    /// The detector's answer on a recent earlier frame (the periodic check while tracking).
    pub check: Option<Option<FaceBox>>,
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
            // Settle the state in the tracker's own energy (its sampling, its priors), so that
            // tracking starts at a minimum rather than creeping toward it frame by frame.
            let mut params = fit.fit.params;
            let mut residual = fit.fit.residual;
            if let Some(grid) =
                self.fitter
                    .grid_for(model, &self.cam, &params, self.cfg.samples, 0.15)?
            {
                let set = ParamSet {
                    identity: self.cfg.identity,
                    texture: self.cfg.texture,
                    ..ParamSet::tracking()
                };
                let opts = FitOptions {
                    samples: self.cfg.samples,
                    max_iterations: self.cfg.settle_iterations,
                    expression_prior: self.cfg.expression_prior,
                    ..FitOptions::default()
                };
                let r = self
                    .fitter
                    .fit(model, &self.cam, rgb, &params, &set, &grid, &opts)?;
                step.iterations += r.iterations;
                residual = r.residual;
                params = r.params;
            }
            step.timings_ms.push(("settle", ms(t)));
            step.residual = Some(residual);
            step.confidence = confidence(residual);
            self.state = TrackState::Tracking;
            self.tracked = 1;
            self.misses = 0;
            self.last_residual = residual;
            self.prev2 = None;
            self.prev = Some(params.clone());
            step.state = TrackState::Tracking;
            step.params = Some(params);
        }
        Ok(step)
    }

    /// The constant-velocity prediction from the last two estimates.
    fn predict(&self) -> Option<FaceParams> {
        self.predict_with(1.0)
    }

    /// The last estimate moved on by `k` times the last frame's pose change.
    fn predict_with(&self, k: f32) -> Option<FaceParams> {
        let p1 = self.prev.as_ref()?;
        let mut q = p1.clone();
        if let Some(p2) = &self.prev2 {
            let turn =
                crate::fit::solve::rotation_vector(p1.pose.rotation * p2.pose.rotation.transpose());
            let turn = glam::Mat3::from_axis_angle(turn.normalize_or(Vec3::X), turn.length() * k);
            q.pose.rotation = turn * p1.pose.rotation;
            q.pose.t_cm = p1.pose.t_cm + (p1.pose.t_cm - p2.pose.t_cm) * k;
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
            .grid_for_quick(model, &self.cam, &pred, self.cfg.samples, 0.15)?;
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
        // The temporal prior pulls toward a damped prediction: half the last frame's motion (a
        // full constant-velocity anchor makes a still face wander; the last estimate alone makes
        // a turning head lag).
        let anchor = self.predict_with(0.5).unwrap_or_else(|| pred.clone());
        let opts = FitOptions {
            samples: self.cfg.samples,
            max_iterations: self.cfg.max_iterations,
            tolerance: self.cfg.tolerance,
            patience: 1,
            expression_normals: false,
            expression_prior: self.cfg.expression_prior,
            temporal: Some((anchor, self.cfg.temporal_weight)),
            deadline: Some(deadline),
            ..FitOptions::default()
        };
        let mut r = self
            .fitter
            .fit(model, &self.cam, rgb, &pred, &set, &grid, &opts)?;
        // A coarse update by the AAAAM when the motion is large or the residual jumps: refit
        // from its pose and keep whichever ends lower.
        if let (Some(a), Some(p1)) = (hints.aaaam, &self.prev) {
            let motion = rotation_angle_deg(pred.pose.rotation, p1.pose.rotation);
            let jump = r.start_residual > self.cfg.residual_jump * self.last_residual.max(1e-4);
            if motion > self.cfg.aaaam_motion_deg || jump {
                model.shape_of(&pred, &mut self.shape);
                let (pose, _) = a.fit(model, &self.shape, &pred.pose, &self.cam, rgb, 5);
                let mut cand = pred.clone();
                cand.pose = pose;
                let r2 = self
                    .fitter
                    .fit(model, &self.cam, rgb, &cand, &set, &grid, &opts)?;
                if r2.energy < r.energy {
                    r = FitResult {
                        first_step_done: r.first_step_done,
                        ..r2
                    };
                    step.used_aaaam = true;
                }
            }
        }
        step.timings_ms.push(("refine", ms(t0)));
        step.over_budget = r.first_step_done.is_none_or(|t| t > deadline);
        step.iterations = r.iterations;
        step.residual = Some(r.residual);
        step.confidence = confidence(r.residual);
        if step.confidence < self.cfg.lost_confidence || r.covered < self.cfg.samples / 8 {
            return Ok(self.lose(step));
        }
        if let Some(d) = hints.check.or(hints.detection) {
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
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}
