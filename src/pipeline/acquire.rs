//! Acquisition: the single-image fit from a detector box, then settled in the tracker's own
//! energy (its sampling and priors) so that tracking starts at a minimum rather than creeping
//! toward it frame by frame. Run inline by the tracker (offline replay) or on the acquisition
//! stage's thread (live and realtime input, so that frames keep flowing while it works).

use super::TrackConfig;
use super::landmarks::FrameLandmarks;
use super::tracker::{Confidence, face_scale_px};
use crate::aaaam::Database;
use crate::fit::detect::FaceBox;
use crate::fit::features::FeatureOptions;
use crate::fit::image::{
    CoarseHelper, FitError, ImageFitConfig, ImageFitter, confidence_in_box, valid_residual,
};
use crate::fit::landmarks::start_from_points;
use crate::fit::params::ParamSet;
use crate::fit::solve::{FitOptions, Fitter};
use crate::model::{FaceModel, FaceParams};
use crate::render::Camera;
use std::time::Instant;

/// A finished acquisition.
#[derive(Clone, Debug)]
pub struct Acquired {
    /// The frame it was fitted to.
    pub seq: u64,
    pub params: FaceParams,
    /// The state one frame before `params`, when known (after a catch-up): it gives the
    /// adopting tracker the motion, so that it does not start a moving face from rest.
    pub previous: Option<FaceParams>,
    /// Frames from `previous` to `params` (more than 1 when the catch-up passed frames over).
    pub previous_frames: u32,
    pub residual: f32,
    pub confidence: f32,
    pub iterations: usize,
    /// The detector's box the fit started from, in frame pixels.
    pub face_box: FaceBox,
    /// `acquire` (the single-image fit) and `settle`, ms.
    pub timings_ms: Vec<(&'static str, f64)>,
}

/// Where an acquisition runs: inline in offline replay, or on the acquisition stage's thread
/// (live, realtime, `--fast`), where it takes [`TrackConfig::live_acquire_iterations`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Where {
    Offline,
    Live,
}

/// The settings of the acquisition's single-image fit, offline or live.
pub fn image_config(cfg: &TrackConfig, at: Where) -> ImageFitConfig {
    let mut image_cfg = ImageFitConfig {
        identity: cfg.acquire_identity,
        texture: cfg.texture,
        // 12 ms that acquisition latency cannot spare; the tracker's own steps move the gaze
        // from the next frame on.
        gaze_search: false,
        ..ImageFitConfig::default()
    };
    image_cfg.solver.expression_prior = cfg.acquire_expression_prior;
    image_cfg.solver.photometric = cfg.photometric;
    if at == Where::Live {
        [image_cfg.half_iterations, image_cfg.final_iterations] = cfg.live_acquire_iterations;
    }
    image_cfg
}

/// Reusable state of acquisitions at one image size.
pub struct Acquirer {
    at: Where,
    image: ImageFitter,
    settle: Fitter,
    cfg: TrackConfig,
    cam: Camera,
    /// [`TrackConfig::expression_scale`] of the model.
    expression_scale: Option<(usize, f32)>,
}

impl Acquirer {
    pub fn new(
        model: &FaceModel,
        cam: &Camera,
        cfg: &TrackConfig,
        db: Database,
        at: Where,
    ) -> Result<Acquirer, FitError> {
        Ok(Acquirer {
            at,
            image: ImageFitter::new(model, cam, image_config(cfg, at), db)?,
            settle: Fitter::new(model, cam),
            cfg: cfg.clone(),
            cam: *cam,
            expression_scale: cfg.expression_scale(model),
        })
    }

    /// The settling's solver options: the tracker's sampling and priors, at most
    /// `max_iterations` steps.
    fn settle_options(&self, max_iterations: usize) -> FitOptions {
        FitOptions {
            samples: self.cfg.samples,
            max_iterations,
            tolerance: self.cfg.settle_tolerance,
            expression_prior: self.cfg.expression_prior,
            expression_scale: self.expression_scale,
            expression_linear: self.cfg.expression_linear,
            photometric: self.cfg.photometric,
            ..FitOptions::default()
        }
    }

    /// Fits the face in `face_box` of frame `seq` (`rgb`, the camera's size). `Ok(None)`: the
    /// model could not be placed on the image.
    pub fn acquire(
        &mut self,
        model: &FaceModel,
        seq: u64,
        rgb: &[u8],
        face_box: FaceBox,
    ) -> Result<Option<Acquired>, FitError> {
        self.acquire_with(model, seq, rgb, face_box, None)
    }

    /// [`Acquirer::acquire`] with `helper` taking some of the coarsest level's jobs on another
    /// thread ([`ImageFitter::fit_box_with`]) and then adding the blocks of the finer fits'
    /// normal equations ([`CoarseHelper::gram`]): the same result to the bit, sooner.
    pub fn acquire_with(
        &mut self,
        model: &FaceModel,
        seq: u64,
        rgb: &[u8],
        face_box: FaceBox,
        mut helper: Option<&mut dyn CoarseHelper>,
    ) -> Result<Option<Acquired>, FitError> {
        let t = Instant::now();
        let Some(fit) = self.image.fit_box_with(
            model,
            rgb,
            face_box,
            helper.as_mut().map(|h| &mut **h as _),
        )?
        else {
            return Ok(None);
        };
        let t_acquire = ms(t);
        let t = Instant::now();
        let mut params = fit.fit.params;
        let mut residual = fit.fit.residual;
        let mut iterations = fit.fit.iterations;
        if fit.confidence >= self.cfg.acquire_confidence
            && let Some(grid) =
                self.settle
                    .grid_for_quick(model, &self.cam, &params, self.cfg.samples, 0.15)?
        {
            let set = ParamSet {
                identity: self.cfg.acquire_identity,
                texture: self.cfg.texture,
                colour: true,
                ..ParamSet::tracking()
            };
            let opts = self.settle_options(self.cfg.settle_iterations);
            // The other worker adds the settling's normal equations' blocks too.
            self.settle.set_gram_offload(helper.and_then(|h| h.gram()));
            let r = self
                .settle
                .fit(model, &self.cam, rgb, &params, &set, &grid, &opts);
            self.settle.set_gram_offload(None);
            let r = r?;
            tracing::debug!(iterations = r.iterations, ms = ms(t), "settle");
            iterations += r.iterations;
            residual = r.residual;
            params = r.params;
        }
        if !valid_residual(residual) {
            tracing::debug!(residual, "a degenerate settling, rejected");
            return Ok(None);
        }
        let (confidence, _) = confidence_in_box(model, &self.cam, &params, residual, &face_box);
        Ok(Some(Acquired {
            seq,
            params,
            previous: None,
            previous_frames: 1,
            residual,
            confidence,
            iterations,
            face_box,
            timings_ms: vec![("acquire", t_acquire), ("settle", ms(t))],
        }))
    }
}

impl Acquirer {
    /// Acquires the face from the landmark stage's points of frame `seq`: the pose and the
    /// leading identity modes from a 3D-2D fit of the points ([`start_from_points`]), then the
    /// photometric phases in the tracker's energy with the feature term on (pose and light,
    /// then everything the settling moves). No detector box and no rotation grid: the points
    /// place the face. `Ok(None)`: the model could not be placed, or the fit is degenerate.
    pub fn acquire_from_landmarks(
        &mut self,
        model: &FaceModel,
        seq: u64,
        rgb: &[u8],
        landmarks: &FrameLandmarks,
    ) -> Result<Option<Acquired>, FitError> {
        let t = Instant::now();
        let targets: Vec<_> = super::photo::landmark_targets(landmarks).collect();
        let lm = start_from_points(model, &self.cam, &targets, self.cfg.feature_sigma_px);
        let t_points = ms(t);
        let t = Instant::now();
        let mut params = lm.params;
        self.settle.features.set_targets(targets.iter().copied());
        let features = FeatureOptions {
            weight: self.cfg.feature_weight,
            sigma_px: self.cfg.feature_sigma_px,
            ..FeatureOptions::default()
        };
        let (mut residual, mut iterations, mut observed_variance) = (f32::NAN, 0, 0.0);
        // Live, as few steps as the fit from a box takes there: the tracker refines from the
        // next frame on, and every millisecond here is a frame that waits.
        let ([pose_steps, all_steps], identity, texture) = match self.at {
            Where::Live => (
                self.cfg.live_acquire_iterations,
                self.cfg.live_acquire_identity,
                self.cfg.live_acquire_texture,
            ),
            Where::Offline => (
                [self.cfg.settle_iterations / 4, self.cfg.settle_iterations],
                self.cfg.acquire_identity,
                self.cfg.texture,
            ),
        };
        let phases = [
            (ParamSet::pose_light(), pose_steps),
            (
                ParamSet {
                    identity,
                    texture,
                    // Live the colour response, like identity and texture, comes from the
                    // person's keyframes (six more columns here are a frame's wait).
                    colour: self.at == Where::Offline,
                    ..ParamSet::tracking()
                },
                all_steps,
            ),
        ];
        for (set, max_iterations) in phases {
            let Some(grid) =
                self.settle
                    .grid_for_quick(model, &self.cam, &params, self.cfg.samples, 0.15)?
            else {
                self.settle.features.clear();
                return Ok(None);
            };
            let opts = FitOptions {
                features,
                ..self.settle_options(max_iterations)
            };
            let r = self
                .settle
                .fit(model, &self.cam, rgb, &params, &set, &grid, &opts)?;
            iterations += r.iterations;
            residual = r.residual;
            observed_variance = r.observed_variance;
            params = r.params;
        }
        let mut shape = Vec::new();
        model.shape_of(&params, &mut shape);
        let rms_px = self
            .settle
            .features
            .rms_px(model, &shape, &params, &self.cam);
        self.settle.features.clear();
        if !valid_residual(residual) {
            tracing::debug!(residual, "a degenerate acquisition, rejected");
            return Ok(None);
        }
        let confidence = Confidence::of_fit(
            landmarks.presence,
            rms_px,
            face_scale_px(model, &shape, &params.pose, &self.cam),
            residual,
            observed_variance,
        )
        .photometric(self.cfg.photometric)
        .value();
        Ok(Some(Acquired {
            seq,
            params,
            previous: None,
            previous_frames: 1,
            residual,
            confidence,
            iterations: iterations + lm.iterations,
            face_box: landmarks.face_box(),
            timings_ms: vec![("acquire", t_points), ("settle", ms(t))],
        }))
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}
