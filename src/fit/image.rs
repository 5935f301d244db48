//! Fitting one image with no clicks: detect the face, place the model in the box, then fit
//! coarse to fine in sub-spaces (pose and light first, then shape, expression and texture), as
//! the thesis's "segmentation" does.

use super::confidence::{Confidence, face_scale_px};
use super::detect::{DetectError, Detector, DetectorConfig, FaceBox};
use super::features::FeatureOptions;
use super::gaze::GazeSearch;
use super::gram::{BlockServer, Offload};
use super::landmarks::{LandmarkTarget, start_from_points};
use super::params::ParamSet;
use super::pyramid::{Phase, PyramidFitter};
use super::solve::{FitOptions, FitResult};
use crate::aaaam::Database;
use crate::model::{Euler, FaceModel, FaceParams, Pose};
use crate::render::{Camera, RenderError};
use glam::{Vec2, Vec3};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use thiserror::Error;

/// Box width times origin depth over focal length, cm: how wide the detector's box is in model
/// units. Calibrated on synthetic frames (`facetrack synth --preset easy`, 48 detections,
/// standard deviation 0.9 cm).
pub const BOX_WIDTH_CM: f32 = 17.6;
/// Where the nose tip (iBUG 30) sits relative to the box centre, in box widths (same calibration).
pub const NOSE_FROM_BOX_CENTRE: (f32, f32) = (0.014, 0.092);
/// The rotations tried as starts (yaw x pitch x roll, degrees): each is scored by its energy at
/// the coarsest level, and the best [`ImageFitConfig::keep_starts`] go on to the AAAAM and the
/// coarse fit.
pub const START_YAWS: [f32; 5] = [-30.0, -15.0, 0.0, 15.0, 30.0];
pub const START_PITCHES: [f32; 3] = [-15.0, 0.0, 15.0];
pub const START_ROLLS: [f32; 3] = [-12.0, 0.0, 12.0];

/// The pull of expressions toward 0 in a single-image fit: weaker than the solver's default
/// ([`FitOptions::expression_prior`]), since the gaze search took the lids' error out of the
/// expressions (`eval synth --step 3`: the expressions' mean error about 13 % lower).
pub const IMAGE_EXPRESSION_PRIOR: f32 = 3.5;

/// A fit from points starts at the coarsest pyramid level at which the points 17-67 still span
/// at least this many pixels across (each level halves them): points 40-79 px across in the
/// full image start at half resolution, fewer at full resolution.
pub const MIN_LEVEL_FACE_PX: f32 = 20.0;

/// The feature term's weight in a single-image fit from points: the tracker's
/// ([`crate::pipeline::TrackConfig::feature_weight`]).
pub const IMAGE_FEATURE_WEIGHT: f32 = 0.05;

#[derive(Debug, Error)]
pub enum FitError {
    #[error(transparent)]
    Detect(#[from] DetectError),
    #[error("render: {0}")]
    Render(#[from] RenderError),
    #[error("image is {got} bytes, expected {expected} ({width}x{height} RGB)")]
    ImageSize {
        width: u32,
        height: u32,
        expected: usize,
        got: usize,
    },
}

/// Settings of a single-image fit. Each field's doc ends with its default (checked against
/// [`Default`] by `tests/doc_defaults.rs`).
#[derive(Clone, Debug)]
pub struct ImageFitConfig {
    /// Pyramid levels (3: full, half, quarter resolution).
    /// Default: `3`.
    pub levels: usize,
    /// Identity modes fitted.
    /// Default: `50`.
    pub identity: usize,
    /// Texture modes fitted.
    /// Default: `20`.
    pub texture: usize,
    /// The solver's options (sample count, robust threshold, priors): by default
    /// [`FitOptions`]'s own with [`IMAGE_EXPRESSION_PRIOR`].
    pub solver: FitOptions,
    /// The feature term of a fit from a landmark model's points
    /// ([`ImageFitter::fit_points`]): by default [`FeatureOptions`]'s own with weight
    /// [`IMAGE_FEATURE_WEIGHT`].
    pub features: FeatureOptions,
    /// The face detector's settings: by default [`DetectorConfig`]'s own.
    pub detector: DetectorConfig,
    /// Iterations of the AAAAM start from each start state; 0 skips the AAAAM.
    /// Default: `10`.
    pub aaaam_iterations: usize,
    /// How many of the scored start rotations are fitted.
    /// Default: `6`.
    pub keep_starts: usize,
    /// Iteration limit of the half-resolution phase with half the shape and texture modes
    /// free.
    /// Default: `8`.
    pub half_iterations: usize,
    /// Iteration limit of the last, full-resolution phase with everything free, but the gaze
    /// when [`ImageFitConfig::gaze_search`] found it.
    /// Default: `12`.
    pub final_iterations: usize,
    /// Search the gaze over every pixel of the eyes before the last phase ([`super::gaze`]).
    /// Default: `true`.
    pub gaze_search: bool,
}

impl Default for ImageFitConfig {
    fn default() -> Self {
        ImageFitConfig {
            levels: 3,
            identity: 50,
            texture: 20,
            solver: FitOptions {
                expression_prior: IMAGE_EXPRESSION_PRIOR,
                ..FitOptions::default()
            },
            features: FeatureOptions {
                weight: IMAGE_FEATURE_WEIGHT,
                ..FeatureOptions::default()
            },
            detector: DetectorConfig::default(),
            aaaam_iterations: 10,
            keep_starts: 6,
            half_iterations: 8,
            final_iterations: 12,
            gaze_search: true,
        }
    }
}

/// The result of fitting one image.
#[derive(Clone, Debug)]
pub struct ImageFit {
    pub face_box: FaceBox,
    pub fit: FitResult,
    /// In [0, 1]: [`confidence`] of the residual times [`box_factor`] of `box_agreement`.
    pub confidence: f32,
    /// How well the fitted face sits in the detector's box: see [`box_agreement`].
    pub box_agreement: f32,
    pub timings_ms: Vec<(&'static str, f64)>,
}

/// The largest residual a fit is reported with. Colours are in [0, 1], so a render whose
/// colours are in range is off by at most 1 per channel; a larger residual is a render blown out
/// by a light far beyond the image's, and such a fit is no face (rejected, not clamped).
pub const MAX_RESIDUAL: f32 = 1.0;

/// Whether a fit's residual is a number in its range, [0, [`MAX_RESIDUAL`]].
pub fn valid_residual(residual: f32) -> bool {
    residual.is_finite() && (0.0..=MAX_RESIDUAL).contains(&residual)
}

/// Confidence from the residual (mean squared colour error): 1 at or under 0.002 (rms 0.045),
/// falling linearly to 0 at 0.02 (rms 0.14).
pub fn confidence(residual: f32) -> f32 {
    (1.0 - (residual - 0.002) / 0.018).clamp(0.0, 1.0)
}

/// The intersection over union of the fitted face's 68 landmarks' bounding box (projected,
/// hidden ones included) and the detector's box. On the synthetic and real clips a right fit
/// scores 0.54-0.78; a fit locked far off, its model half over a skin-coloured background
/// beside the face, scores about 0.4.
pub fn box_agreement(model: &FaceModel, cam: &Camera, p: &FaceParams, b: &FaceBox) -> f32 {
    let mut shape = Vec::new();
    model.shape_of(p, &mut shape);
    let (mut lo, mut hi) = (glam::Vec2::splat(f32::MAX), glam::Vec2::splat(f32::MIN));
    for l in &model.landmarks {
        let x = cam.project(p.pose.apply(model.surface_point(l, &shape)));
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if !(lo.x < hi.x && lo.y < hi.y) {
        return 0.0;
    }
    let ix = (hi.x.min(b.x + b.width) - lo.x.max(b.x)).max(0.0);
    let iy = (hi.y.min(b.y + b.height) - lo.y.max(b.y)).max(0.0);
    let inter = ix * iy;
    let union = (hi.x - lo.x) * (hi.y - lo.y) + b.width * b.height - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// The factor of the box agreement in the confidence: 0 up to [`MIN_BOX_AGREEMENT`], rising
/// linearly to 1 at [`FULL_BOX_AGREEMENT`].
pub fn box_factor(agreement: f32) -> f32 {
    ((agreement - MIN_BOX_AGREEMENT) / (FULL_BOX_AGREEMENT - MIN_BOX_AGREEMENT)).clamp(0.0, 1.0)
}

/// The confidence of a fit from detector box `b` (the single-image fit's and each
/// acquisition's): [`confidence`] of its residual times [`box_factor`] of its
/// [`box_agreement`], which is returned too.
pub fn confidence_in_box(
    model: &FaceModel,
    cam: &Camera,
    p: &FaceParams,
    residual: f32,
    b: &FaceBox,
) -> (f32, f32) {
    let agreement = box_agreement(model, cam, p, b);
    (confidence(residual) * box_factor(agreement), agreement)
}

/// See [`box_factor`].
pub const MIN_BOX_AGREEMENT: f32 = 0.4;
pub const FULL_BOX_AGREEMENT: f32 = 0.55;

/// A start state from a detector box: frontal at `yaw_deg`, placed so that the nose tip falls
/// where the calibration puts it and the box width matches [`BOX_WIDTH_CM`].
pub fn start_from_box(model: &FaceModel, cam: &Camera, b: &FaceBox, euler: Euler) -> FaceParams {
    let mut p = model.neutral_params(50.0);
    let z = cam.fx * BOX_WIDTH_CM / b.width.max(1.0);
    let (cx, cy) = b.center();
    let nose_px = glam::Vec2::new(
        cx + NOSE_FROM_BOX_CENTRE.0 * b.width,
        cy + NOSE_FROM_BOX_CENTRE.1 * b.width,
    );
    let mut shape = Vec::new();
    model.shape_of(&p, &mut shape);
    let nose = model.surface_point(&model.landmarks[30], &shape);
    p.pose = Pose::from_euler(euler, Vec3::ZERO);
    let rn = p.pose.rotation * nose;
    let ray = cam.pixel_ray(nose_px);
    p.pose.t_cm = ray * (z + rn.z) - rn;
    p
}

/// Reusable state of single-image fits at one image size.
pub struct ImageFitter {
    pub config: ImageFitConfig,
    /// The AAAAM database used for the start (may be empty).
    pub db: Database,
    /// Made by the first [`ImageFitter::fit`] (the tracker's acquisitions get their boxes from
    /// its own detector, and loading one is a millisecond and a half of every stage's set-up).
    detector: Option<Detector>,
    pyramid: PyramidFitter,
    gaze: GazeSearch,
    cam: Camera,
    /// The mean shape (the AAAAM start's).
    mean_shape: Vec<Vec3>,
}

impl ImageFitter {
    pub fn new(
        model: &FaceModel,
        cam: &Camera,
        config: ImageFitConfig,
        db: Database,
    ) -> Result<ImageFitter, FitError> {
        // The detector's settings are checked now; the detector is made on first use.
        config.detector.validate()?;
        Ok(ImageFitter {
            db,
            detector: None,
            pyramid: PyramidFitter::new(model, cam, config.levels),
            gaze: GazeSearch::new(),
            cam: *cam,
            config,
            mean_shape: {
                let mut v = Vec::new();
                model.shape(&[], &[], &[[0.0; 2]; 2], &mut v);
                v
            },
        })
    }

    pub fn camera(&self) -> &Camera {
        &self.cam
    }

    /// The pyramid of fitters (for rendering the last fit at full size).
    pub fn pyramid_mut(&mut self) -> &mut PyramidFitter {
        &mut self.pyramid
    }

    /// The first phase, each start's coarse fit: pose and light at the coarsest level.
    pub fn coarse_phase(&self) -> Phase {
        Phase {
            level: self.pyramid.n_levels() - 1,
            set: ParamSet::pose_light(),
            iterations: 15,
        }
    }

    /// The phases of a fit from a box: [`ImageFitter::coarse_phase`], then pose and light at
    /// each finer level, then shape and appearance joining level by level.
    pub fn phases(&self) -> Vec<Phase> {
        self.phases_from(self.pyramid.n_levels() - 1)
    }

    /// [`ImageFitter::phases`] from pyramid level `top` (at most the coarsest) down.
    pub fn phases_from(&self, top: usize) -> Vec<Phase> {
        let top = top.min(self.pyramid.n_levels() - 1);
        let pose_light = ParamSet::pose_light();
        let all = |id: usize, tex: usize| ParamSet {
            identity: id,
            expression: true,
            gaze: true,
            pose: true,
            light: true,
            colour: true,
            texture: tex,
        };
        let mut v = vec![Phase {
            level: top,
            ..self.coarse_phase()
        }];
        for level in (0..top).rev() {
            v.push(Phase {
                level,
                set: pose_light.clone(),
                iterations: 10,
            });
        }
        v.push(Phase {
            level: top.min(1),
            set: all(self.config.identity / 2, self.config.texture / 2),
            iterations: self.config.half_iterations,
        });
        v.push(Phase {
            level: 0,
            set: all(self.config.identity, self.config.texture),
            iterations: self.config.final_iterations,
        });
        v
    }

    /// Moves `start`'s pose by the AAAAM nearest to it (no-op without a database).
    pub fn aaaam_start(
        &self,
        model: &FaceModel,
        mean_shape: &[Vec3],
        rgb: &[u8],
        start: &mut FaceParams,
    ) {
        if self.config.aaaam_iterations == 0 {
            return;
        }
        if let Some(a) = self.db.nearest(start.pose.rotation) {
            let (pose, _) = a.fit(
                model,
                mean_shape,
                &start.pose,
                &self.cam,
                rgb,
                self.config.aaaam_iterations,
                &mut Vec::new(),
            );
            start.pose = pose;
        }
    }

    /// Fits from a given start (no detection): the phases after the AAAAM start.
    pub fn fit_from(
        &mut self,
        model: &FaceModel,
        rgb: &[u8],
        start: &FaceParams,
        phases: &[Phase],
    ) -> Result<Option<FitResult>, FitError> {
        self.pyramid.set_image(rgb);
        Ok(self
            .pyramid
            .fit(model, start, phases, &self.config.solver, 0.25)?)
    }

    /// [`ImageFitter::fit_from`] with the feature term pinning the model to `targets`
    /// ([`ImageFitConfig::features`]; no targets: the photometric term alone).
    pub fn fit_from_points(
        &mut self,
        model: &FaceModel,
        rgb: &[u8],
        start: &FaceParams,
        phases: &[Phase],
        targets: &[LandmarkTarget],
    ) -> Result<Option<FitResult>, FitError> {
        self.check_size(rgb)?;
        self.pyramid.set_image(rgb);
        self.pyramid.set_features(targets);
        let solver = FitOptions {
            features: self.config.features,
            ..self.config.solver.clone()
        };
        let fitted = self.pyramid.fit(model, start, phases, &solver, 0.25);
        self.pyramid.clear_features();
        Ok(fitted?)
    }

    /// Detects the face in `rgb` and fits the model to it. `Ok(None)`: no face found.
    pub fn fit(&mut self, model: &FaceModel, rgb: &[u8]) -> Result<Option<ImageFit>, FitError> {
        self.check_size(rgb)?;
        let (w, h) = (self.cam.width, self.cam.height);
        let t0 = Instant::now();
        let detector = match &mut self.detector {
            Some(d) => d,
            None => self
                .detector
                .insert(Detector::new(self.config.detector.clone())?),
        };
        let Some(face_box) = detector.best(rgb, w, h)? else {
            return Ok(None);
        };
        let t_detect = t0.elapsed().as_secs_f64() * 1e3;
        let Some(mut fit) = self.fit_box(model, rgb, face_box)? else {
            return Ok(None);
        };
        fit.timings_ms.insert(0, ("detect", t_detect));
        fit.timings_ms
            .push(("total", t0.elapsed().as_secs_f64() * 1e3));
        Ok(Some(fit))
    }

    /// Fits the model to the face whose points a landmark model found (`targets`, full-image
    /// pixels, on the model's surface points): the pose and the leading identity modes from a
    /// 3D-2D fit of the points ([`start_from_points`]; no detector box, rotation grid or AAAAM
    /// start), then [`ImageFitter::phases`] with the feature term on
    /// ([`ImageFitConfig::features`], with `sigma_px` the points' noise scale, full-image
    /// pixels, in place of its own). `presence` (the landmark model's) goes into the
    /// [`Confidence`]. `Ok(None)`: the model could not be placed on screen, or the fit is
    /// degenerate.
    pub fn fit_points(
        &mut self,
        model: &FaceModel,
        rgb: &[u8],
        targets: &[LandmarkTarget],
        sigma_px: f32,
        presence: f32,
    ) -> Result<Option<ImageFit>, FitError> {
        self.check_size(rgb)?;
        let t0 = Instant::now();
        let lm = start_from_points(model, &self.cam, targets, sigma_px);
        let t_points = t0.elapsed().as_secs_f64() * 1e3;
        let t1 = Instant::now();
        self.pyramid.set_image(rgb);
        self.pyramid.set_features(targets);
        let solver = FitOptions {
            features: FeatureOptions {
                sigma_px,
                ..self.config.features
            },
            ..self.config.solver.clone()
        };
        // A small face starts at a finer level: at the coarsest it would be a few pixels wide.
        let width = points_box(targets, presence).width.max(1.0);
        let top = (width / MIN_LEVEL_FACE_PX).log2().floor().max(0.0) as usize;
        let phases = self.phases_from(top);
        let fitted = self.fit_finer(model, &lm.params, &phases, &solver);
        let (rms_px, scale_px) = match &fitted {
            Ok(Some(f)) => {
                let mut shape = Vec::new();
                model.shape_of(&f.params, &mut shape);
                let rms_px = self
                    .pyramid
                    .finest_mut()
                    .features
                    .rms_px(model, &shape, &f.params, &self.cam);
                (
                    rms_px,
                    face_scale_px(model, &shape, &f.params.pose, &self.cam),
                )
            }
            _ => (f32::NAN, f32::NAN),
        };
        self.pyramid.clear_features();
        let Some(mut fit) = fitted? else {
            return Ok(None);
        };
        fit.iterations += lm.iterations;
        if !valid_residual(fit.residual) {
            tracing::debug!(residual = fit.residual, "a degenerate fit, rejected");
            return Ok(None);
        }
        let confidence = Confidence::of_fit(
            presence,
            rms_px,
            scale_px,
            fit.residual,
            fit.observed_variance,
        )
        .photometric(solver.photometric)
        .value();
        Ok(Some(ImageFit {
            face_box: points_box(targets, presence),
            confidence,
            box_agreement: 1.0,
            fit,
            timings_ms: vec![
                ("points", t_points),
                ("refine", t1.elapsed().as_secs_f64() * 1e3),
                ("total", t0.elapsed().as_secs_f64() * 1e3),
            ],
        }))
    }

    fn check_size(&self, rgb: &[u8]) -> Result<(), FitError> {
        let (w, h) = (self.cam.width, self.cam.height);
        let expected = w as usize * h as usize * 3;
        if rgb.len() != expected {
            return Err(FitError::ImageSize {
                width: w,
                height: h,
                expected,
                got: rgb.len(),
            });
        }
        Ok(())
    }

    /// Fits the model to the face in `face_box` of `rgb` (which must match the camera):
    /// the scored rotation grid, the AAAAM start and the coarse-to-fine phases. `Ok(None)`: the
    /// model could not be placed on screen.
    pub fn fit_box(
        &mut self,
        model: &FaceModel,
        rgb: &[u8],
        face_box: FaceBox,
    ) -> Result<Option<ImageFit>, FitError> {
        self.fit_box_with(model, rgb, face_box, None)
    }

    /// [`ImageFitter::fit_box`], sharing the jobs of the coarsest level (scoring the start
    /// rotations, fitting the kept starts) with `helper`, another worker with an `ImageFitter`
    /// of the same settings on another thread, which then adds the finer fits' normal
    /// equations' blocks ([`CoarseHelper::gram`]). The result is the same to the bit with or
    /// without it: each job is the same arithmetic whichever worker runs it, the results are
    /// taken in the jobs' order, and the blocks are summed in theirs.
    pub fn fit_box_with(
        &mut self,
        model: &FaceModel,
        rgb: &[u8],
        face_box: FaceBox,
        mut helper: Option<&mut dyn CoarseHelper>,
    ) -> Result<Option<ImageFit>, FitError> {
        let t1 = Instant::now();
        self.pyramid.set_image(rgb);
        // Score the rotation grid at the coarsest level over the box's region.
        let top = self.pyramid.n_levels() - 1;
        let scale = 0.5f32.powi(top as i32);
        let cam_top = self.pyramid.camera(top);
        let grid = super::solve::Grid::around(
            &cam_top,
            face_box.x * scale,
            face_box.y * scale,
            (face_box.x + face_box.width) * scale,
            (face_box.y + face_box.height) * scale,
            0.3,
            self.config.solver.samples,
        );
        let mut rotations = Vec::new();
        for &yaw in &START_YAWS {
            for &pitch in &START_PITCHES {
                for &roll in &START_ROLLS {
                    rotations.push(Euler { yaw, pitch, roll });
                }
            }
        }
        let image: Arc<[u8]> = Arc::from(rgb);
        let task = CoarseTask::new(
            self.cam,
            image.clone(),
            face_box,
            grid,
            CoarseJobs::Score(rotations),
        );
        let mut scored = Vec::new();
        for outcome in self.run_shared(model, task, &mut helper)? {
            if let CoarseOutcome::Scored(e, start) = outcome {
                scored.push((e, start));
            }
        }
        scored.sort_by(|a, b| a.0.total_cmp(&b.0));
        let kept: Vec<FaceParams> = scored
            .into_iter()
            .take(self.config.keep_starts)
            .map(|(_, start)| start)
            .collect();
        // Each coarse fit lays its own grid over its own render, so the results are compared
        // by their energy on the common grid over the box.
        let task = CoarseTask::new(self.cam, image, face_box, grid, CoarseJobs::Fit(kept));
        let mut best: Option<FitResult> = None;
        let mut best_score = f32::INFINITY;
        for outcome in self.run_shared(model, task, &mut helper)? {
            if let CoarseOutcome::Fitted(Some((r, score))) = outcome
                && score < best_score
            {
                best_score = score;
                best = Some(r);
            }
        }
        let phases = self.phases();
        let (_, rest) = phases.split_at(1);
        let t_coarse = t1.elapsed().as_secs_f64() * 1e3;
        let Some(coarse) = best else { return Ok(None) };
        let t2 = Instant::now();
        // The finer levels' fits are one after another: the other worker adds their normal
        // equations' blocks meanwhile, and is let go after them whatever happens.
        self.pyramid.set_gram_offload(helper.and_then(|h| h.gram()));
        let solver = self.config.solver.clone();
        let fitted = self.fit_finer(model, &coarse.params, rest, &solver);
        self.pyramid.set_gram_offload(None);
        let Some(mut fit) = fitted? else {
            return Ok(None);
        };
        fit.iterations += coarse.iterations;
        if !valid_residual(fit.residual) {
            tracing::debug!(residual = fit.residual, "a degenerate fit, rejected");
            return Ok(None);
        }
        let t_refine = t2.elapsed().as_secs_f64() * 1e3;
        let (confidence, agreement) =
            confidence_in_box(model, &self.cam, &fit.params, fit.residual, &face_box);
        Ok(Some(ImageFit {
            face_box,
            confidence,
            box_agreement: agreement,
            fit,
            timings_ms: vec![("coarse", t_coarse), ("refine", t_refine)],
        }))
    }

    /// The phases `rest` (for a fit from a box: those after the coarsest level) from `start`.
    fn fit_finer(
        &mut self,
        model: &FaceModel,
        start: &FaceParams,
        rest: &[Phase],
        solver: &FitOptions,
    ) -> Result<Option<FitResult>, FitError> {
        // The phases before the last; the gaze search over the eyes; the last phase, which
        // holds the gaze that the search found (the solver's capped, sampled cost would pull
        // it back toward the start of the search: see the gaze module).
        let (middle, last) = rest.split_at(rest.len().saturating_sub(1));
        let Some(mid) = self.pyramid.fit(model, start, middle, solver, 0.15)? else {
            return Ok(None);
        };
        let mut start = mid.params.clone();
        let mut last = last.to_vec();
        // The search scores the eyes' pixels: nothing to go on without the photometric term.
        if self.config.gaze_search && solver.photometric {
            self.pyramid
                .search_gaze(&mut self.gaze, model, &mut start, solver)?;
            for ph in &mut last {
                ph.set.gaze = false;
            }
        }
        let Some(mut fit) = self.pyramid.fit(model, &start, &last, solver, 0.15)? else {
            return Ok(None);
        };
        fit.iterations += mid.iterations;
        Ok(Some(fit))
    }
}

/// The bounding box of the points, as a detector box with score `score`.
pub fn points_box(targets: &[LandmarkTarget], score: f32) -> FaceBox {
    let (mut lo, mut hi) = (Vec2::splat(f32::MAX), Vec2::splat(f32::MIN));
    for t in targets {
        lo = lo.min(t.px);
        hi = hi.max(t.px);
    }
    FaceBox {
        x: lo.x,
        y: lo.y,
        width: (hi.x - lo.x).max(0.0),
        height: (hi.y - lo.y).max(0.0),
        score,
    }
}

/// The jobs of a [`CoarseTask`].
#[derive(Debug)]
pub enum CoarseJobs {
    /// Score each start rotation: its start from the box and that start's energy at the
    /// coarsest level over the box's grid.
    Score(Vec<Euler>),
    /// Fit each start: its AAAAM start and the first phase, then its energy on the box's grid.
    Fit(Vec<FaceParams>),
}

impl CoarseJobs {
    fn len(&self) -> usize {
        match self {
            CoarseJobs::Score(v) => v.len(),
            CoarseJobs::Fit(v) => v.len(),
        }
    }
}

/// What one job of a [`CoarseTask`] gave.
#[derive(Debug)]
pub enum CoarseOutcome {
    Scored(f32, FaceParams),
    /// The fit and its score (`None`: the model could not be placed on screen).
    Fitted(Option<(FitResult, f32)>),
}

/// Jobs of the coarsest level of one fit from a box, independent of one another, taken one at
/// a time by whichever worker ([`ImageFitter::take_jobs`]) is free.
#[derive(Debug)]
pub struct CoarseTask {
    /// The camera of the frame (the size and focal length the workers' fitters are for).
    cam: Camera,
    /// The frame (full size).
    image: Arc<[u8]>,
    face_box: FaceBox,
    /// The grid over the box at the coarsest level.
    grid: super::solve::Grid,
    jobs: CoarseJobs,
    /// The next job not yet taken.
    next: AtomicUsize,
    /// Each job's outcome, by job.
    outcomes: Mutex<Vec<Option<Result<CoarseOutcome, RenderError>>>>,
}

impl CoarseTask {
    fn new(
        cam: Camera,
        image: Arc<[u8]>,
        face_box: FaceBox,
        grid: super::solve::Grid,
        jobs: CoarseJobs,
    ) -> Arc<CoarseTask> {
        let n = jobs.len();
        Arc::new(CoarseTask {
            cam,
            image,
            face_box,
            grid,
            jobs,
            next: AtomicUsize::new(0),
            outcomes: Mutex::new((0..n).map(|_| None).collect()),
        })
    }

    /// The frame the jobs are on (a worker's pyramid must hold it: [`ImageFitter::set_image`]).
    pub fn image(&self) -> &Arc<[u8]> {
        &self.image
    }

    /// The camera of the frame: a worker's `ImageFitter` must be made for it.
    pub fn camera(&self) -> &Camera {
        &self.cam
    }

    fn len(&self) -> usize {
        self.jobs.len()
    }

    fn outcomes(
        &self,
    ) -> std::sync::MutexGuard<'_, Vec<Option<Result<CoarseOutcome, RenderError>>>> {
        // A worker that panicked holding the lock left whole entries: take them as they are.
        self.outcomes.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// A second worker for the coarsest level's jobs of [`ImageFitter::fit_box_with`]: on another
/// thread, an `ImageFitter` of the same settings that runs [`ImageFitter::take_jobs`] on each
/// task it is offered.
pub trait CoarseHelper {
    /// Hands `task` to the other worker; false if it cannot take it now (this one then runs
    /// every job).
    fn offer(&mut self, task: Arc<CoarseTask>) -> bool;
    /// Returns once the other worker has let go of the task it was last offered.
    fn wait(&mut self);
    /// Has the other worker add the blocks of the fits' normal equations from now until the
    /// returned [`Offload`] and its clones are dropped
    /// ([`super::solve::Fitter::set_gram_offload`]: the same
    /// sums to the bit), if it can; meanwhile it takes no task.
    fn gram(&mut self) -> Option<Offload> {
        None
    }
}

/// What a [`CoarseHelper`]'s other worker is handed: a task of coarse jobs, or the blocks of the
/// normal equations to add until the offload is dropped.
#[derive(Debug)]
pub enum CoarseWork {
    Task(Arc<CoarseTask>),
    Blocks(BlockServer),
}

impl ImageFitter {
    /// Builds the pyramid of `rgb` (the camera's size) for [`ImageFitter::take_jobs`].
    pub fn set_image(&mut self, rgb: &[u8]) {
        self.pyramid.set_image(rgb);
    }

    /// Takes `task`'s jobs one at a time until none is left, storing each outcome (the
    /// pyramid must hold the task's image).
    pub fn take_jobs(&mut self, model: &FaceModel, task: &CoarseTask) -> usize {
        let mut taken = 0;
        loop {
            let i = task.next.fetch_add(1, Ordering::Relaxed);
            if i >= task.len() {
                return taken;
            }
            taken += 1;
            let outcome = self.run_job(model, task, i);
            task.outcomes()[i] = Some(outcome);
        }
    }

    /// Job `i` of `task`.
    fn run_job(
        &mut self,
        model: &FaceModel,
        task: &CoarseTask,
        i: usize,
    ) -> Result<CoarseOutcome, RenderError> {
        let top = self.pyramid.n_levels() - 1;
        let first = self.coarse_phase();
        match &task.jobs {
            CoarseJobs::Score(rotations) => {
                let start = start_from_box(model, &self.cam, &task.face_box, rotations[i]);
                let e = self.pyramid.energy(
                    top,
                    model,
                    &start,
                    &first.set,
                    &task.grid,
                    &self.config.solver,
                )?;
                Ok(CoarseOutcome::Scored(e, start))
            }
            CoarseJobs::Fit(starts) => {
                let mut start = starts[i].clone();
                self.aaaam_start(model, &self.mean_shape, &task.image, &mut start);
                let first = [first];
                let Some(r) = self
                    .pyramid
                    .fit(model, &start, &first, &self.config.solver, 0.25)?
                else {
                    return Ok(CoarseOutcome::Fitted(None));
                };
                let score = self.pyramid.energy(
                    top,
                    model,
                    &r.params,
                    &first[0].set,
                    &task.grid,
                    &self.config.solver,
                )?;
                Ok(CoarseOutcome::Fitted(Some((r, score))))
            }
        }
    }

    /// Runs `task` with `helper` taking jobs beside this worker; the outcomes in the jobs'
    /// order (a job the helper took and never finished is run here).
    fn run_shared(
        &mut self,
        model: &FaceModel,
        task: Arc<CoarseTask>,
        helper: &mut Option<&mut dyn CoarseHelper>,
    ) -> Result<Vec<CoarseOutcome>, RenderError> {
        let t = Instant::now();
        let helped = match helper {
            Some(h) => h.offer(task.clone()),
            None => false,
        };
        let mine = self.take_jobs(model, &task);
        let t_mine = t.elapsed().as_secs_f64() * 1e3;
        if helped && let Some(h) = helper {
            h.wait();
        }
        tracing::debug!(
            jobs = task.len(),
            mine,
            ms_mine = t_mine,
            ms = t.elapsed().as_secs_f64() * 1e3,
            "coarse task"
        );
        let mut out = Vec::with_capacity(task.len());
        for i in 0..task.len() {
            let taken = task.outcomes()[i].take();
            let outcome = match taken {
                Some(o) => o,
                None => self.run_job(model, &task, i),
            };
            out.push(outcome?);
        }
        Ok(out)
    }
}
