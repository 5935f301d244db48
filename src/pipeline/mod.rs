//! The tracking pipeline: threaded stages joined by bounded channels.
//!
//! ```text
//! capture (read, decode) -> lookup (AAAAM; detector) -> landmarks -> refine (Tracker) -> output
//!      ^                                                               |      ^
//!      |                                        live, realtime, fast:  v      |
//!      |                                        acquire (detector + single-image fit)
//!      |                                          + coarse (a second worker for its coarse jobs)
//!      |                                        person (keyframe fits, AAAAMs; low priority)
//!      +------------------- frame buffers returned (ring buffer) ------+
//! ```
//!
//! The landmark stage ([`landmarks`]) is in line as drawn offline and under [`Feed::Fast`]; live
//! and realtime it runs beside the refinement, which takes the newest points ready (a frame or
//! more old) rather than wait. With [`TrackConfig::feature_weight`] at 0 there is none.
//!
//! Each frame carries its sequence number and a monotonic capture timestamp: for a camera the
//! moment it was dequeued, for a file the moment it is handed to the pipeline. Live and realtime,
//! its deadline is that timestamp plus the budget (less [`stages::OUTPUT_RESERVE_MS`] for what
//! follows the refinement). In offline replay the frame's budget starts when the refinement stage
//! takes it, so queueing behind earlier frames does not eat it (its `capture_to_result` still
//! counts the queueing). Offline replay processes every frame (the capture stage waits for room)
//! and acquires inline, so its records do not depend on thread timing; live and `--realtime`
//! input keeps only the newest frame when the tracker falls behind, counts the frames it drops
//! (they get no record), and acquires on its own thread while frames flow on as `acquiring`.
//! A picture that cannot be decoded ([`crate::capture::CaptureError::BadPicture`]) is skipped
//! by the capture stage with a warning and counted ([`RunSummary::skipped`]); like a dropped
//! frame it gets no record, and the frames after it go on to the tracker as if it had not been
//! there (a run in which every picture was skipped is an error).
//! Under [`Feed::Fast`] the refinement and the acquisition it waits for run on one CPU, the
//! other stages on the rest (`placement`, [`TrackConfig::fast_placement`]).
//! Dropping the source (its end, or an error) ends the pipeline: every stage finishes what it
//! holds, so every result is flushed, and an error is returned after the records before it were
//! written.
//!
//! The lookup stage picks, for each frame, the AAAAM nearest the latest estimate by the
//! parameter distance of [`crate::aaaam::Database::nearest`] (the angle between rotations); it
//! runs the face detector offline when the tracker is not tracking, and every
//! [`TrackConfig::detect_every`] frames while it is, as a check (on a copy, after the frame has
//! gone on).

pub mod acquire;
pub mod coarse;
pub mod frontend_points;
pub mod landmarks;
mod person;
pub mod photo;
mod placement;
pub mod series;
pub mod stages;
pub mod tracker;

pub use series::Series;
pub use stages::{Feed, RunSummary, run};

/// Perturbed renders of each AAAAM rebuilt for the person ([`TrackConfig::person_aaaams`]):
/// fewer than a database AAAAM's ([`crate::aaaam::AaaamConfig::perturbations`]), so that each
/// build takes about 0.7 s of one core.
pub const PERSON_AAAAM_PERTURBATIONS: usize = 300;
pub use tracker::{Hints, Step, TrackState, Tracker};

use thiserror::Error;

/// Settings of the tracker. Each field's doc ends with its default (checked against
/// [`Default`] by `tests/doc_defaults.rs`); [`TrackConfig::from_budget`] sets the knobs that
/// trade speed for accuracy from one per-frame time budget.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackConfig {
    /// Per-frame time budget from capture to the refined estimate, ms.
    /// Default: `30`.
    pub budget_ms: f32,
    /// Target number of sample pixels of the refinement.
    /// Default: `1200` (under a 15 ms budget: `600`).
    pub samples: usize,
    /// Accepted refinement steps per frame at most.
    /// Default: `8`.
    pub max_iterations: usize,
    /// Refinement convergence: stop at the first step that lowers the energy by less than this
    /// fraction.
    /// Default: `2e-3`.
    pub tolerance: f32,
    /// The same for the offline person frames (see [`TrackConfig::person_frames`]), tighter:
    /// stopped at [`TrackConfig::tolerance`], the identity they hand on is not settled, and a
    /// still face then walks along the flat valley of pitch against vertical position (about
    /// 0.8 degrees over a second).
    /// Default: `5e-4`.
    pub person_tolerance: f32,
    /// Weight of the pull of expression weights toward 0 in tracking.
    /// Default: `20`.
    pub expression_prior: f32,
    /// jawOpen's pull toward 0 in tracking, as a fraction of `expression_prior`. The jaw is a
    /// large motion with a strong mark on the image (the mouth's inside), and at the full pull
    /// a jaw truly open at 0.8 is fitted at about half that; much weaker, the jaw's opening
    /// trades against the pitch and still faces jitter more. Under a tight budget the full
    /// pull, as the live tracker was tuned with.
    /// Default: `0.5` (under a 15 ms budget: `1`).
    pub jaw_prior_scale: f32,
    /// See [`crate::fit::solve::FitOptions::expression_linear`].
    /// Default: `0`.
    pub expression_linear: f32,
    /// Whether expressions turn the normals in the refinement's Jacobian (off: 15 % of an
    /// iteration for a second-order effect over one frame's small steps).
    /// Default: `false`.
    pub expression_normals: bool,
    /// Weight of the temporal prior toward a half-velocity prediction, for a face that does
    /// not turn (see [`TrackConfig::temporal_turn_deg`]).
    /// Default: `10`.
    pub temporal_weight: f32,
    /// The predicted turn since the last estimate, degrees, at which the temporal prior's
    /// weight is halved: `temporal_weight / (1 + ((turn - s) / (temporal_turn_deg - s))^2)`
    /// for a turn over `s` = [`tracker::STEADY_TURN_DEG`] (half a degree; the full weight
    /// under it), the
    /// turn being the constant-velocity prediction's rotation from the last estimate. The
    /// faster the head turns, the less certain that prediction (and the more a fast turn blurs
    /// the frame), so a fast turn is held back less, as the one-euro filter lowers its
    /// smoothing with speed. Over half a degree (infinity: the same weight at any speed).
    /// Default: `8`.
    pub temporal_turn_deg: f32,
    /// Refinement steps at most that settle an acquired state in the tracker's energy (it
    /// stops earlier once converged).
    /// Default: `40`.
    pub settle_iterations: usize,
    /// The settling stops once 3 steps in a row each lower its energy by less than this
    /// fraction (as accurate over the offline clips as 1e-5, in about 60 % of the steps).
    /// Default: `1e-3`.
    pub settle_tolerance: f32,
    /// Tracked frames over which identity and texture are refined; then they are held.
    /// Offline only: live and realtime they come from the acquisition's settling.
    /// Default: `10`.
    pub person_frames: usize,
    /// Offline, frames kept as keyframes of the person, at most (0 or 1: none). A tracked
    /// frame whose rotation is [`TrackConfig::keyframe_deg`] from every keyframe joins them,
    /// and the identity and texture are then fitted jointly over all of them
    /// ([`crate::fit::person`]): frames at different rotations tell the face's depth from its
    /// rotation, which one image cannot.
    /// Default: `5`.
    pub keyframes: usize,
    /// See [`TrackConfig::keyframes`], degrees.
    /// Default: `8`.
    pub keyframe_deg: f32,
    /// Accepted steps of each joint fit over the keyframes.
    /// Default: `5`.
    pub keyframe_iterations: usize,
    /// The identity and texture prior of the joint keyframe fits, as a fraction of the one
    /// the single frames are fitted with. The keyframes' different rotations are the evidence
    /// for the face's depth, and at the full prior the mean face's depth wins (one synthetic
    /// person's pitch stayed 2.5 degrees under the truth all clip long). The first tracked
    /// frames keep the full prior, since they are all at one rotation (at half there too, a
    /// still face jitters as the identity settles). Offline only: the background joint fits
    /// of live, realtime and `--fast` keep the full prior, where the lower one gained nothing.
    /// Default: `0.5`.
    pub keyframe_prior_scale: f32,
    /// Live, realtime and `--fast`: once the person's keyframes are complete, the person
    /// stage rebuilds this many AAAAMs, those nearest the last keyframe's rotation, with the
    /// person's identity and texture ([`crate::aaaam::Aaaam::build_for`],
    /// [`PERSON_AAAAM_PERTURBATIONS`] perturbed renders each), giving way to a joint fit that
    /// arrives (and dropped at a new acquisition), and the refinement's coarse updates use
    /// them in place of the generic ones (0: none).
    /// Default: `2`.
    pub person_aaaams: usize,
    /// The nice value (Linux scheduling priority, 0 normal to 19 lowest) of the person
    /// stage's thread, which runs the joint keyframe fits and the person AAAAMs live, realtime
    /// and `--fast`: background work no frame waits on, which at the normal priority slows
    /// the refinement beside it (`bench --fast` about 7 % slower on two cores; see the person
    /// stage's module doc). 0 leaves the priority as it is.
    /// Default: `10`.
    pub background_nice: i32,
    /// Under [`stages::Feed::Fast`] (the live tracker's throughput), the refinement's thread
    /// gets a CPU to itself, shared only with the acquisition's, and the other stages run on
    /// the other CPUs (Linux, two CPUs or more): on two cores about a quarter more frames per
    /// second after the first record (see the placement module). Every placed run takes the
    /// same (last allowed) CPU for its refinement: turn it off for pipelines run side by side.
    /// Default: `true`.
    pub fast_placement: bool,
    /// Identity modes estimated over the first tracked frames and the keyframes of an offline
    /// replay (at 30, fewer of the offline clips stay under 2 degrees of error).
    /// Default: `60`.
    pub identity: usize,
    /// Identity modes of the joint keyframe fits when they run in the background (live,
    /// realtime and `bench --fast`), as many as offline: with fewer, some faces cannot be
    /// taken (one synthetic person stays 2-3 degrees off at 30), and on the person stage's
    /// lowered priority the slower fits barely touch the refinement's latency.
    /// Default: `60`.
    pub live_identity: usize,
    /// Identity modes of the acquisition's single-image fit and settling (live and realtime
    /// the acquisition from the landmark stage's points takes
    /// [`TrackConfig::live_acquire_identity`] instead): as many as the first tracked frames
    /// refine ([`TrackConfig::identity`]), so that those frames start from a settled face
    /// rather than walk (pitch against depth) while the rest settle.
    /// Default: `60`.
    pub acquire_identity: usize,
    /// Live, realtime and `--fast`: identity modes the acquisition from the landmark stage's
    /// points settles, beyond the leading ones its 3D-2D fit gives
    /// ([`crate::fit::landmarks::start_from_points`]). Each costs time that frames wait for
    /// (with 30 identity and 20 texture modes, the first tracked record of a start came two
    /// frames later), and the person's keyframes fit identity
    /// ([`TrackConfig::live_identity`]) and texture soon after.
    /// Default: `0`.
    pub live_acquire_identity: usize,
    /// Live, realtime and `--fast`: texture modes the acquisition from the points settles
    /// (see [`TrackConfig::live_acquire_identity`]).
    /// Default: `0`.
    pub live_acquire_texture: usize,
    /// Live, realtime and `--fast`: the steps at most of the acquisition's single-image fit at
    /// half resolution and then at full resolution, once shape and appearance are free
    /// (offline the single-image fit's own, [`crate::fit::image::ImageFitConfig`]'s
    /// `half_iterations` and `final_iterations`). Fewer, since the tracker refines the state
    /// from the next frame on and the person's keyframes fit identity and texture again, while
    /// every millisecond of the acquisition is a frame that waits.
    /// Default: `[4, 6]`.
    pub live_acquire_iterations: [usize; 2],
    /// Texture modes estimated.
    /// Default: `20`.
    pub texture: usize,
    /// The pull of expressions toward 0 in the acquisition's single-image fit: the solver's
    /// default, [`crate::fit::solve::FitOptions::expression_prior`] (with the single-image
    /// fit's weaker [`crate::fit::image::IMAGE_EXPRESSION_PRIOR`] the tracked clips lose
    /// accuracy and still faces jitter more).
    /// Default: `5`.
    pub acquire_expression_prior: f32,
    /// Acquisition succeeds at this confidence.
    /// Default: `0.5`.
    pub acquire_confidence: f32,
    /// Tracking is lost under this confidence.
    /// Default: `0.3`.
    pub lost_confidence: f32,
    /// ... or when the fitted light's ambient + diffuse falls under this (a black frame is
    /// fitted perfectly by a face in the dark).
    /// Default: `0.15`.
    pub min_light: f32,
    /// Offline, a fresh acquisition competes with the tracked state (and replaces it if it
    /// explains the frame better) when the state was acquired far from frontal and the face has
    /// turned toward the camera, or when the residual has crept up, that at most once per this
    /// many tracked frames (0: never re-acquire).
    /// Default: `45`.
    pub reacquire_every: usize,
    /// While tracking without the landmark stage ([`TrackConfig::feature_weight`] 0), run the
    /// detector as a check every this many frames (0: never); with it, its answer on every
    /// frame is the check.
    /// Default: `10`.
    pub detect_every: usize,
    /// The AAAAM coarse update runs when the predicted rotation moves more than this,
    /// degrees...
    /// Default: `4`.
    pub aaaam_motion_deg: f32,
    /// ... or when the residual at the prediction exceeds the last frame's by this factor.
    /// Default: `2`.
    pub residual_jump: f32,
    /// Focal length in pixels (`None`: the image width).
    /// Default: `None`.
    pub focal_px: Option<f32>,
    /// Files fed in realtime ([`Feed::Realtime`]) are due at this multiple of their frame rate
    /// (0.25 replays a 30 fps clip at 7.5 fps). With the budget scaled by its inverse, a
    /// machine that many times slower than the budget was set for sees the load a camera puts
    /// on the intended one. Cameras ignore it.
    /// Default: `1`.
    pub playback_rate: f32,
    /// Weight of the feature term in the refinement and the acquisition
    /// ([`crate::fit::features`]): the model's surface points pinned to the learned
    /// front-end's landmarks (points 17-67), found by the landmark stage ([`landmarks`]) on a
    /// thread of its own. The landmarks hold the face where the photometric term alone drifts
    /// (skin the model does not cover, real footage), but they are a few pixels off where the
    /// photometric minimum is exact: weaker, the project's own renders keep their accuracy;
    /// stronger, the independent renders lose fewer frames. 0 turns the term and the stage off.
    /// Default: `0.05`.
    pub feature_weight: f32,
    /// The front-end landmarks' noise scale, pixels of the frame.
    /// Default: `2`.
    pub feature_sigma_px: f32,
    /// The yaw, degrees, at which the tracker's refinement trusts the front-end's points half
    /// as much as in a frontal view ([`crate::fit::features::weight_at_yaw`]): a tracked
    /// frame's feature weight is divided by `1 + (yaw / feature_noise_yaw_deg)^2` at the
    /// predicted yaw, counted from [`crate::fit::features::FRONTAL_YAW_DEG`] (full weight
    /// within it), as the points' variance grows with the yaw
    /// ([`crate::fit::features::POINT_NOISE_YAW_DEG`]). Fits whose identity is free keep the
    /// full weight (the acquisition, the first [`TrackConfig::person_frames`] tracked frames,
    /// single images): there the points are what holds the face's shape against the skin
    /// around it that the model does not cover, and with less of them the identity drifts.
    /// Infinite: the same weight at every yaw.
    /// Default: `27`.
    pub feature_noise_yaw_deg: f32,
    /// Whether the photometric term counts ([`crate::fit::solve::FitOptions::photometric`]).
    /// Off (an ablation, `--no-photometric`), every fit of the tracker is the feature term and
    /// the priors alone: the pose, identity and expressions come from the front-end's points
    /// (so [`TrackConfig::feature_weight`] must be above 0), the light, texture and gaze stay
    /// where their priors hold them, there are no keyframes and no AAAAM refits, and the
    /// confidence leaves the residual out.
    /// Default: `true`.
    pub photometric: bool,
    /// Opt in: each tracked frame's gaze by a local search over every other pixel of the eyes
    /// after its fit ([`crate::fit::gaze::GazeSearch::step`], at most this many degrees a
    /// frame); the solver's steps then leave the gaze alone (they barely see the irises, and
    /// move the gaze to fit the lids, which follow it). On the project's own renders that
    /// halves the gaze error, and on real clips the eye points sit nearer MediaPipe's; it
    /// costs about 0.9 ms a frame at 640x480, and live it makes the pose on the fast
    /// independent render worse (docs/measurements.md, "The gaze from the eyes while
    /// tracking"). 0: the gaze from the solver's steps.
    /// Default: `0`.
    pub gaze_step_deg: f32,
}

/// The gaze's step a frame that `track --gaze-search` sets ([`TrackConfig::gaze_step_deg`]):
/// a turn of the eyes of 90 degrees a second at 30 fps.
pub const GAZE_STEP_DEG: f32 = 3.0;

impl Default for TrackConfig {
    fn default() -> Self {
        TrackConfig::from_budget(30.0)
    }
}

/// A setting out of its range.
#[derive(Debug, Error, PartialEq)]
#[error("{name} = {value}: expected {expected}")]
pub struct ConfigError {
    pub name: &'static str,
    pub value: String,
    pub expected: &'static str,
}

impl TrackConfig {
    /// [`TrackConfig::jaw_prior_scale`] for the solver: jawOpen's index in `model` and its
    /// scale (`None` for a model without jawOpen). The tracker and the acquirer look it up once,
    /// when they are made.
    pub fn expression_scale(&self, model: &crate::model::FaceModel) -> Option<(usize, f32)> {
        model
            .expression_index("jawOpen")
            .map(|j| (j, self.jaw_prior_scale))
    }

    /// The preset for a per-frame budget in ms: under 15 ms fewer sample pixels and the full
    /// jaw pull ([`TrackConfig::jaw_prior_scale`]).
    pub fn from_budget(budget_ms: f32) -> TrackConfig {
        TrackConfig {
            budget_ms,
            samples: if budget_ms < 15.0 { 600 } else { 1200 },
            max_iterations: 8,
            tolerance: 2e-3,
            person_tolerance: 5e-4,
            expression_prior: 20.0,
            jaw_prior_scale: if budget_ms < 15.0 { 1.0 } else { 0.5 },
            expression_linear: 0.0,
            temporal_weight: 10.0,
            temporal_turn_deg: 8.0,
            expression_normals: false,
            settle_iterations: 40,
            settle_tolerance: 1e-3,
            person_frames: 10,
            keyframes: 5,
            keyframe_deg: 8.0,
            keyframe_iterations: 5,
            keyframe_prior_scale: 0.5,
            person_aaaams: 2,
            background_nice: 10,
            fast_placement: true,
            identity: 60,
            live_identity: 60,
            acquire_identity: 60,
            live_acquire_identity: 0,
            live_acquire_texture: 0,
            live_acquire_iterations: [4, 6],
            texture: 20,
            acquire_expression_prior: 5.0,
            acquire_confidence: 0.5,
            lost_confidence: 0.3,
            min_light: 0.15,
            reacquire_every: 45,
            detect_every: 10,
            aaaam_motion_deg: 4.0,
            residual_jump: 2.0,
            focal_px: None,
            playback_rate: 1.0,
            feature_weight: 0.05,
            feature_sigma_px: 2.0,
            feature_noise_yaw_deg: crate::fit::features::POINT_NOISE_YAW_DEG,
            photometric: true,
            gaze_step_deg: 0.0,
        }
    }

    /// Checks every setting's range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let err = |name, value: f32, expected| {
            Err(ConfigError {
                name,
                value: value.to_string(),
                expected,
            })
        };
        if !(self.budget_ms.is_finite() && self.budget_ms > 0.0) {
            return err(
                "budget_ms",
                self.budget_ms,
                "a positive number of milliseconds",
            );
        }
        if !(self.playback_rate.is_finite() && self.playback_rate > 0.0) {
            return err(
                "playback_rate",
                self.playback_rate,
                "a positive multiple of the frame rate",
            );
        }
        if !(self.feature_weight.is_finite() && self.feature_weight >= 0.0) {
            return err(
                "feature_weight",
                self.feature_weight,
                "a weight of at least 0",
            );
        }
        if !self.photometric && self.feature_weight <= 0.0 {
            return err(
                "feature_weight",
                self.feature_weight,
                "above 0 without the photometric term (the points are then all there is)",
            );
        }
        if !(self.feature_sigma_px.is_finite() && self.feature_sigma_px > 0.0) {
            return err(
                "feature_sigma_px",
                self.feature_sigma_px,
                "a positive number of pixels",
            );
        }
        if self.feature_noise_yaw_deg.is_nan() || self.feature_noise_yaw_deg <= 0.0 {
            return err(
                "feature_noise_yaw_deg",
                self.feature_noise_yaw_deg,
                "a positive number of degrees (infinite: the same weight at every yaw)",
            );
        }
        if !(self.gaze_step_deg.is_finite() && self.gaze_step_deg >= 0.0) {
            return err(
                "gaze_step_deg",
                self.gaze_step_deg,
                "0 (off) or a positive number of degrees",
            );
        }
        if self.samples < 50 {
            return err("samples", self.samples as f32, "at least 50");
        }
        for (name, v) in [
            (
                "live_acquire_iterations[0]",
                self.live_acquire_iterations[0],
            ),
            (
                "live_acquire_iterations[1]",
                self.live_acquire_iterations[1],
            ),
        ] {
            if v == 0 {
                return err(name, 0.0, "at least 1 step");
            }
        }
        if !(0.0..=1.0).contains(&self.acquire_confidence) {
            return err("acquire_confidence", self.acquire_confidence, "in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.lost_confidence) {
            return err("lost_confidence", self.lost_confidence, "in [0, 1]");
        }
        if !(self.acquire_expression_prior.is_finite() && self.acquire_expression_prior >= 0.0) {
            return err(
                "acquire_expression_prior",
                self.acquire_expression_prior,
                "0 or more",
            );
        }
        if !(self.expression_linear.is_finite() && self.expression_linear >= 0.0) {
            return err("expression_linear", self.expression_linear, "0 or more");
        }
        if !(self.jaw_prior_scale.is_finite() && self.jaw_prior_scale >= 0.0) {
            return err("jaw_prior_scale", self.jaw_prior_scale, "0 or more");
        }
        if !(self.keyframe_prior_scale.is_finite() && self.keyframe_prior_scale > 0.0) {
            return err(
                "keyframe_prior_scale",
                self.keyframe_prior_scale,
                "a positive fraction",
            );
        }
        if !(self.settle_tolerance.is_finite() && self.settle_tolerance >= 0.0) {
            return err("settle_tolerance", self.settle_tolerance, "0 or more");
        }
        if self.temporal_weight.is_nan() || self.temporal_weight < 0.0 {
            return err("temporal_weight", self.temporal_weight, "0 or more");
        }
        if self.temporal_turn_deg.is_nan() || self.temporal_turn_deg <= tracker::STEADY_TURN_DEG {
            return err(
                "temporal_turn_deg",
                self.temporal_turn_deg,
                "over 0.5 degrees (infinity: no change with the speed)",
            );
        }
        if !(0..=19).contains(&self.background_nice) {
            return err(
                "background_nice",
                self.background_nice as f32,
                "a nice value in 0..=19",
            );
        }
        if let Some(f) = self.focal_px
            && !(f.is_finite() && f > 0.0)
        {
            return err("focal_px", f, "a positive focal length in pixels");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_out_of_range_are_refused_by_name() {
        assert_eq!(TrackConfig::default().validate(), Ok(()));
        assert_eq!(TrackConfig::from_budget(12.0).validate(), Ok(()));
        type Spoil = fn(&mut TrackConfig);
        let bad: [(&str, Spoil); 10] = [
            ("budget_ms", |c| c.budget_ms = 0.0),
            ("feature_weight", |c| {
                c.photometric = false;
                c.feature_weight = 0.0
            }),
            ("keyframe_prior_scale", |c| c.keyframe_prior_scale = 0.0),
            ("keyframe_prior_scale", |c| {
                c.keyframe_prior_scale = f32::NAN
            }),
            ("jaw_prior_scale", |c| c.jaw_prior_scale = -1.0),
            ("feature_noise_yaw_deg", |c| c.feature_noise_yaw_deg = 0.0),
            ("feature_noise_yaw_deg", |c| {
                c.feature_noise_yaw_deg = f32::NAN
            }),
            ("focal_px", |c| c.focal_px = Some(-5.0)),
            ("gaze_step_deg", |c| c.gaze_step_deg = -1.0),
            ("gaze_step_deg", |c| c.gaze_step_deg = f32::INFINITY),
        ];
        for (name, spoil) in bad {
            let mut c = TrackConfig::default();
            spoil(&mut c);
            let e = c.validate().unwrap_err();
            assert_eq!(e.name, name);
            assert!(e.to_string().starts_with(name), "{e}");
        }
    }
}
