//! The per-frame tracker, single-threaded (the refinement stage runs it): acquiring -> tracking ->
//! lost -> acquiring.
//!
//! - **Acquiring**: the detector's box (from the lookup stage, or run here if that stage did not)
//!   starts a single-image fit ([`ImageFitter::fit_box`](crate::fit::image::ImageFitter::fit_box)). If its confidence reaches
//!   [`TrackConfig::acquire_confidence`] the frame is already `tracking`; otherwise the tracker
//!   stays acquiring.
//! - **Tracking**: a constant-velocity prediction of the pose (expressions, gaze and light carry
//!   over) is the start of a budgeted refinement of the tracking set (pose, 53 expressions, gaze,
//!   light); the temporal prior pulls toward a half-velocity prediction, or, for a face at
//!   rest, toward the mean pose of its rest (see [`REST_DEG`]). Over the first
//!   [`TrackConfig::person_frames`] tracked frames identity and texture are refined too, then
//!   held. Frames at new rotations (see [`TrackConfig::keyframes`]) become keyframes of the
//!   person, and identity and texture are refitted jointly over them ([`crate::fit::person`]):
//!   inline offline, on the person stage's thread live (the result replaces identity and
//!   texture when it comes back). When the motion is large or the residual jumps, the AAAAM the lookup stage picked
//!   gives a coarse pose update first (kept only if it lowers the energy).
//! - **Lost**: the confidence fell under [`TrackConfig::lost_confidence`], the fitted light went
//!   dark ([`TrackConfig::min_light`]), the face left the image, or the check twice in a row
//!   saw no face where the model is. The check is the landmark stage's answer on every frame it
//!   looks at, at any yaw; without the stage, the detector's box every
//!   [`TrackConfig::detect_every`] frames, counted only while the face is turned at most
//!   [`DETECTOR_YAW_DEG`] (the detector is frontal). The next frame acquires again.

use super::TrackConfig;
use super::acquire::{Acquired, Acquirer, Where};
use crate::aaaam::Aaaam;
pub use crate::fit::confidence::{
    CONFIDENT_DISAGREEMENT, CONFIDENT_UNEXPLAINED, Confidence, NO_DISAGREEMENT_CONFIDENCE,
    NO_UNEXPLAINED_CONFIDENCE, face_scale_px,
};
use crate::fit::detect::{Detector, FaceBox};
use crate::fit::features::{FeatureOptions, weight_at_yaw};
use crate::fit::gaze::{GazeSearch, STEP_STRIDE};
use crate::fit::image::{FitError, confidence, valid_residual};
use crate::fit::params::ParamSet;
use crate::fit::person::{Keyframe, fit_person};
use crate::fit::solve::{FitOptions, FitResult, Fitter, Grid};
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
    /// An acquisition is already in flight elsewhere: an acquiring frame needs no detector.
    pub acquisition_pending: bool,
    /// The landmark stage's points for this frame, if it found a face.
    pub landmarks: Option<&'a super::landmarks::FrameLandmarks>,
    /// Whether the landmark stage looked at this frame (live: at one at most
    /// [`super::landmarks::MAX_LAG_FRAMES`] before), so that `landmarks` is its answer: `None`
    /// then means it found no face. Its answer is then the check instead of the detector's.
    pub landmarks_seen: bool,
    /// The frame's number in its stream, when known. A live pipeline passes frames over when
    /// it falls behind; with the number the constant-velocity prediction spans the frames
    /// since the last estimate's (without it, one).
    pub seq: Option<u64>,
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
    /// Whether a fresh acquisition replaced the tracked state.
    pub reacquired: bool,
    /// Acquiring without an inline acquirer and with none pending: the caller should run an
    /// acquisition (detector and fit) on this frame and hand it back through
    /// [`Tracker::adopt`]; `Some(b)` when a detector box is already known.
    pub acquire: Option<Option<FaceBox>>,
    /// With [`Step::acquire`]: the landmark stage's points of the frame, which then place the
    /// face instead of a detector box ([`super::acquire::Acquirer::acquire_from_landmarks`]).
    pub acquire_landmarks: Option<super::landmarks::FrameLandmarks>,
    /// Live and realtime: the person's keyframes, lent to be fitted jointly elsewhere
    /// ([`PersonJob::run`]) and handed back through [`Tracker::person_done`].
    pub person: Option<PersonJob>,
    /// Per-part timings, milliseconds (`detect`, `acquire`, `refine`).
    pub timings_ms: Vec<(&'static str, f64)>,
    /// The buffer of an estimate no longer held (see [`Step::set_params`]).
    spare: Option<FaceParams>,
}

/// The keyframes of one person estimate, lent for a joint fit.
#[derive(Clone, Debug)]
pub struct PersonJob {
    /// Which person estimate they belong to (a new acquisition or a loss starts another).
    pub generation: u64,
    pub keyframes: Vec<Keyframe>,
    /// The camera of the keyframes.
    pub cam: Camera,
    set: ParamSet,
    opts: FitOptions,
    iterations: usize,
}

impl PersonJob {
    /// The joint fit of the keyframes, in place (`fitter` made for [`PersonJob::cam`]), cut
    /// short where `cancelled` answers true (see [`fit_person`]).
    pub fn run(
        &mut self,
        fitter: &mut Fitter,
        model: &FaceModel,
        cancelled: &dyn Fn() -> bool,
    ) -> Result<crate::fit::person::PersonFit, FitError> {
        Ok(fit_person(
            fitter,
            model,
            &self.cam,
            &mut self.keyframes,
            &self.set,
            &self.opts,
            self.iterations,
            cancelled,
        )?)
    }
}

impl Step {
    /// A step of `state` with nothing else known.
    pub fn empty(state: TrackState) -> Step {
        Step {
            state,
            params: None,
            residual: None,
            confidence: 0.0,
            iterations: 0,
            over_budget: false,
            used_aaaam: false,
            reacquired: false,
            acquire: None,
            acquire_landmarks: None,
            person: None,
            timings_ms: Vec::new(),
            spare: None,
        }
    }

    /// Makes this step [`Step::empty`] again, keeping its buffers (the estimate's, the
    /// timings') for the next frame.
    fn clear(&mut self, state: TrackState) {
        let mut timings_ms = std::mem::take(&mut self.timings_ms);
        timings_ms.clear();
        let spare = self.params.take().or_else(|| self.spare.take());
        *self = Step {
            timings_ms,
            spare,
            ..Step::empty(state)
        };
    }

    /// Sets the estimate to a copy of `p`, in the buffer of the last one held.
    fn set_params(&mut self, p: &FaceParams) {
        let mut held = self
            .params
            .take()
            .or_else(|| self.spare.take())
            .unwrap_or_else(|| FaceParams::neutral(0, 0, 0, 0.0));
        held.clone_from(p);
        self.params = Some(held);
    }

    /// No estimate (its buffer is kept).
    fn clear_params(&mut self) {
        if let Some(p) = self.params.take() {
            self.spare = Some(p);
        }
    }
}

/// The tracker's per-frame states, reused from frame to frame (see [`Tracker::step_into`]).
struct Scratch {
    /// The constant-velocity prediction.
    pred: FaceParams,
    /// The temporal prior's anchor (and, before it, the last estimate or the rest's mean).
    anchor: FaceParams,
    /// The state being fitted.
    work: FaceParams,
    /// The AAAAM's start, fitted beside `work`.
    cand: FaceParams,
    /// The AAAAM's appearance samples.
    samples: Vec<f32>,
}

impl Scratch {
    /// States of `model`'s sizes (copying one into another then allocates nothing).
    fn new(model: &FaceModel) -> Scratch {
        Scratch::of_sizes(
            model.identity.len(),
            model.expression.len(),
            model.texture.modes.len(),
        )
    }

    fn of_sizes(identity: usize, expression: usize, texture: usize) -> Scratch {
        let state = || FaceParams::neutral(identity, expression, texture, 0.0);
        Scratch {
            pred: state(),
            anchor: state(),
            work: state(),
            cand: state(),
            samples: Vec::new(),
        }
    }
}

impl Default for Scratch {
    /// Empty states (no allocation: a placeholder while the scratch is lent out).
    fn default() -> Scratch {
        Scratch::of_sizes(0, 0, 0)
    }
}

/// The most frames a constant-velocity prediction spans (see [`Hints::seq`]).
const MAX_PREDICT_FRAMES: u32 = 4;

/// The tracker of one camera.
pub struct Tracker {
    cfg: TrackConfig,
    cam: Camera,
    acquirer: Option<Acquirer>,
    /// With the inline acquirer only (live, the lookup and acquisition stages detect): loading
    /// it would bring the first frame's latency to about 15 ms.
    detector: Option<Detector>,
    fitter: Fitter,
    state: TrackState,
    /// The last two estimates (newest first) for the constant-velocity prediction.
    prev: Option<FaceParams>,
    prev2: Option<FaceParams>,
    /// Frames from `prev2` to `prev` (the prediction's velocity is their change over this).
    prev_gap: u32,
    /// The frame of `prev`, when known (see [`Hints::seq`]).
    prev_seq: Option<u64>,
    /// The pose the face has rested at over the last frames, if it has (see [`Rest`]).
    rest: Option<Rest>,
    tracked: usize,
    last_residual: f32,
    misses: usize,
    /// Frames an acquisition has waited for the landmark stage's first answer (see
    /// [`AWAIT_POINTS_FRAMES`]).
    awaited_points: usize,
    shape: Vec<Vec3>,
    /// Frames since the last (re-)acquisition, its residual and |yaw|.
    since_acquired: usize,
    acquired_residual: f32,
    acquired_yaw: f32,
    /// The detector's box of the acquisition tracked from.
    acquired_box: Option<FaceBox>,
    /// The person's keyframes (see [`TrackConfig::keyframes`]).
    keyframes: Vec<Keyframe>,
    /// The person estimate the keyframes belong to, and whether they are lent out.
    generation: u64,
    lent: bool,
    /// [`TrackConfig::expression_scale`] of the model.
    expression_scale: Option<(usize, f32)>,
    scratch: Scratch,
    /// The gaze's search over the eyes ([`TrackConfig::gaze_step_deg`]).
    gaze: GazeSearch,
}

/// A state acquired beyond this |yaw| (degrees) is re-acquired once the face turns within
/// [`EASY_YAW_DEG`]: the single-image fit is least accurate far from frontal.
pub const HARD_YAW_DEG: f32 = 20.0;
pub const EASY_YAW_DEG: f32 = 12.0;
/// A face whose estimates stay within this angle (degrees) and distance (cm) of their running
/// mean is at rest: the temporal prior then pulls toward that mean rather than toward the last
/// estimate, so that the frame-to-frame noise averages out instead of adding up to a walk along
/// the flat valleys of the energy (pitch against vertical position).
pub const REST_DEG: f32 = 0.75;
pub const REST_CM: f32 = 0.3;
/// A rest holds the face once it has lasted this many frames: sooner, a slowly turning head
/// is held back (on the easy synthetic clips, a rest from 2 frames on gives larger rotation
/// errors than no rest at all).
pub const REST_MIN_FRAMES: usize = 4;
/// The running mean of a rest spans about this many frames (an exponential mean after them).
pub const REST_FRAMES: usize = 10;

/// The running mean pose of a face at rest.
#[derive(Clone, Debug)]
struct Rest {
    /// The first pose of the rest; the others are kept as rotation vectors relative to it.
    rotation: glam::Mat3,
    rotation_sum: Vec3,
    t_sum: Vec3,
    n: usize,
}

impl Rest {
    fn new(p: &FaceParams) -> Rest {
        Rest {
            rotation: p.pose.rotation,
            rotation_sum: Vec3::ZERO,
            t_sum: p.pose.t_cm,
            n: 1,
        }
    }

    fn mean(&self) -> (glam::Mat3, Vec3) {
        let k = 1.0 / self.n as f32;
        (
            glam::Mat3::from_axis_angle(
                self.rotation_sum.normalize_or(Vec3::X),
                self.rotation_sum.length() * k,
            ) * self.rotation,
            self.t_sum * k,
        )
    }

    /// Adds `p` if it is within the rest's bounds; `false` if it is not (the face moved).
    fn add(&mut self, p: &FaceParams) -> bool {
        let (r, t) = self.mean();
        if rotation_angle_deg(p.pose.rotation, r) > REST_DEG || (p.pose.t_cm - t).length() > REST_CM
        {
            return false;
        }
        if self.n == REST_FRAMES {
            let keep = (self.n - 1) as f32 / self.n as f32;
            self.rotation_sum *= keep;
            self.t_sum *= keep;
        } else {
            self.n += 1;
        }
        self.rotation_sum +=
            crate::fit::solve::rotation_vector(p.pose.rotation * self.rotation.transpose());
        self.t_sum += p.pose.t_cm;
        true
    }
}

/// Live, an acquisition waits at most this many frames for the landmark stage's first answer
/// (it comes a frame or two after a start; a stage that has stopped gives none, and the
/// detector's box is used then).
pub const AWAIT_POINTS_FRAMES: usize = 3;

/// The detector's check counts a miss only while the tracked face is turned at most this far
/// (|yaw|, degrees); the frontal detector does not see faces turned further.
pub const DETECTOR_YAW_DEG: f32 = 30.0;
/// Steps of each offline person frame (identity and texture free).
pub const PERSON_STEPS: usize = 3;
/// A tracked frame's start whose points lie further than this from the frame's detected ones
/// (rms, over the face's size, as [`Confidence::disagreement`]) has its pose moved to them
/// before the fit: where the confidence's points part falls to 0, a start the points do not
/// take for the face at all. (From half as far, halfway to [`CONFIDENT_DISAGREEMENT`], the
/// move also caught starts at 30 fps that the fit reaches by itself, and there it held fast
/// turns back more than the fit alone: `dev_hard`'s frames turning over 4 degrees a median 4.1
/// degrees off, the worst 11, against 3.5 and 7.)
pub const SNAP_DISAGREEMENT: f32 = NO_DISAGREEMENT_CONFIDENCE;
/// Steps of that move at most.
pub const SNAP_STEPS: usize = 10;
/// A residual this many times the acquisition's also calls for a fresh acquisition.
pub const RESIDUAL_CREEP: f32 = 1.25;

impl Tracker {
    /// A tracker for frames of camera `cam`. With `inline_db`, it acquires inline (that
    /// database gives the acquisition its AAAAM start); without, acquiring frames return the
    /// box to acquire from in [`Step::acquire`] and the caller hands the result to
    /// [`Tracker::adopt`].
    pub fn new(
        model: &FaceModel,
        cam: &Camera,
        cfg: &TrackConfig,
        inline_db: Option<crate::aaaam::Database>,
    ) -> Result<Tracker, FitError> {
        let acquirer = match inline_db {
            Some(db) => Some(Acquirer::new(model, cam, cfg, db, Where::Offline)?),
            None => None,
        };
        Ok(Tracker {
            detector: match acquirer {
                Some(_) => Some(Detector::new(Default::default())?),
                None => None,
            },
            acquirer,
            fitter: {
                let mut fitter = Fitter::new(model, cam);
                fitter.reserve_samples(cam, cfg.samples);
                fitter
            },
            cfg: cfg.clone(),
            cam: *cam,
            state: TrackState::Acquiring,
            prev: None,
            prev2: None,
            prev_gap: 1,
            prev_seq: None,
            rest: None,
            tracked: 0,
            last_residual: 0.0,
            misses: 0,
            awaited_points: 0,
            shape: Vec::with_capacity(model.n_vertices()),
            since_acquired: 0,
            acquired_residual: f32::INFINITY,
            acquired_yaw: 0.0,
            acquired_box: None,
            keyframes: Vec::new(),
            generation: 0,
            lent: false,
            expression_scale: cfg.expression_scale(model),
            gaze: {
                let mut g = GazeSearch::new();
                g.reserve(model, cam, &model.neutral_params(50.0));
                g
            },
            scratch: Scratch::new(model),
        })
    }

    /// Makes room for the coarse updates of the AAAAMs of `db` (their appearance samples), so
    /// that the first one does not allocate on a frame's clock.
    pub fn reserve_aaaam(&mut self, db: &crate::aaaam::Database) {
        let most = db.entries.iter().map(|a| 3 * a.points.len()).max();
        self.scratch.samples.reserve(most.unwrap_or(0));
    }

    /// The state after the last frame.
    pub fn state(&self) -> TrackState {
        self.state
    }

    /// The latest estimate, if tracking.
    pub fn estimate(&self) -> Option<&FaceParams> {
        self.prev.as_ref()
    }

    /// Which person estimate is current: a new acquisition or a loss starts another (the
    /// person's keyframes and AAAAMs belong to one).
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// The detector's box of the acquisition this tracking run started from (`None` before the
    /// first): where the face was when it was found.
    pub fn acquired_box(&self) -> Option<FaceBox> {
        self.acquired_box
    }

    /// The estimate before the latest (with it, the last frame's motion).
    pub fn previous(&self) -> Option<&FaceParams> {
        self.prev2.as_ref()
    }

    /// Frames from [`Tracker::previous`] to the latest estimate.
    pub fn previous_frames(&self) -> u32 {
        self.prev_gap
    }

    /// Processes one RGB8 frame (the camera's size) with its deadline.
    pub fn step(
        &mut self,
        model: &FaceModel,
        rgb: &[u8],
        hints: Hints,
        deadline: Instant,
    ) -> Result<Step, FitError> {
        let mut step = Step::empty(TrackState::Acquiring);
        self.step_into(model, rgb, hints, deadline, &mut step)?;
        Ok(step)
    }

    /// [`Tracker::step`] into `step`, reusing its buffers: once warm, a tracked frame allocates
    /// nothing unless something happens on it (a keyframe is taken, the detector's check or
    /// the AAAAM's coarse update runs, a fresh acquisition competes, the face is lost). On an
    /// error `step` holds the part of the frame's result made before it.
    pub fn step_into(
        &mut self,
        model: &FaceModel,
        rgb: &[u8],
        hints: Hints,
        deadline: Instant,
        step: &mut Step,
    ) -> Result<(), FitError> {
        if self.state == TrackState::Lost {
            self.state = TrackState::Acquiring;
        }
        step.clear(self.state);
        match self.state {
            TrackState::Tracking => {
                let mut scratch = std::mem::take(&mut self.scratch);
                let r = self.track(&mut scratch, model, rgb, hints, deadline, step);
                self.scratch = scratch;
                r
            }
            _ => self.acquire(model, rgb, hints, deadline, step),
        }
    }

    fn acquire(
        &mut self,
        model: &FaceModel,
        rgb: &[u8],
        hints: Hints,
        deadline: Instant,
        step: &mut Step,
    ) -> Result<(), FitError> {
        // `step` is cleared (by `step_into`); tracking may have handed the frame on.
        step.state = TrackState::Acquiring;
        if self.acquirer.is_none() {
            // Acquisition runs elsewhere (detector included), off this frame's budget. With the
            // landmark stage on, it waits for the stage's first answer (a frame or two): its
            // points place the face at a fraction of the cost of a fit from the detector's box.
            let await_points = self.cfg.feature_weight > 0.0
                && !hints.landmarks_seen
                && self.awaited_points < AWAIT_POINTS_FRAMES;
            self.awaited_points = if hints.landmarks_seen {
                0
            } else {
                self.awaited_points + 1
            };
            // The landmark stage's "no face" is the answer: no detector runs after it.
            let no_points = self.front_end_says_no_face(&hints);
            if !hints.acquisition_pending
                && hints.detection != Some(None)
                && !await_points
                && !no_points
            {
                step.acquire = Some(hints.detection.flatten());
                step.acquire_landmarks = hints
                    .landmarks
                    .filter(|_| self.cfg.feature_weight > 0.0)
                    .cloned();
            }
            return Ok(());
        }
        // With the landmark stage's points, they place the face (no detector box).
        if let (Some(l), Some(acquirer)) = (
            hints.landmarks.filter(|_| self.cfg.feature_weight > 0.0),
            &mut self.acquirer,
        ) {
            let acquired =
                acquirer.acquire_from_landmarks(model, hints.seq.unwrap_or(0), rgb, l)?;
            self.take_acquisition(acquired, deadline, step);
            return Ok(());
        }
        if self.front_end_says_no_face(&hints) {
            return Ok(());
        }
        let detection = match hints.detection {
            Some(d) => d,
            None => {
                let t = Instant::now();
                let Some(detector) = &mut self.detector else {
                    return Ok(());
                };
                let d = detector.best(rgb, self.cam.width, self.cam.height)?;
                step.timings_ms.push(("detect", ms(t)));
                d
            }
        };
        let Some(face_box) = detection else {
            return Ok(());
        };
        let Some(acquirer) = &mut self.acquirer else {
            return Ok(());
        };
        let acquired = acquirer.acquire(model, hints.seq.unwrap_or(0), rgb, face_box)?;
        self.take_acquisition(acquired, deadline, step);
        Ok(())
    }

    /// Whether the landmark stage looked at this frame and found no face: with the front-end
    /// on, its detector is the one that decides whether there is a face (the cascade's box
    /// starts a fit only with the front-end off, or where the stage has not answered).
    fn front_end_says_no_face(&self, hints: &Hints) -> bool {
        self.cfg.feature_weight > 0.0 && hints.landmarks_seen && hints.landmarks.is_none()
    }

    /// The step of an acquiring frame from its acquisition: tracking from it if it is adopted.
    fn take_acquisition(&mut self, acquired: Option<Acquired>, deadline: Instant, step: &mut Step) {
        step.over_budget = Instant::now() > deadline;
        let Some(a) = acquired else { return };
        step.timings_ms.extend(a.timings_ms.iter().copied());
        step.residual = Some(a.residual);
        step.confidence = a.confidence;
        step.iterations = a.iterations;
        if self.adopt(a)
            && let Some(p) = &self.prev
        {
            step.state = TrackState::Tracking;
            step.set_params(p);
        }
    }

    /// Takes a finished acquisition (from this tracker or the acquisition stage): tracking
    /// from it if its confidence reaches [`TrackConfig::acquire_confidence`]. Returns whether it
    /// did.
    pub fn adopt(&mut self, a: Acquired) -> bool {
        if a.confidence < self.cfg.acquire_confidence {
            return false;
        }
        self.state = TrackState::Tracking;
        self.tracked = 1;
        self.misses = 0;
        self.last_residual = a.residual;
        self.acquired_residual = a.residual;
        self.acquired_yaw = a.params.pose.euler().yaw.abs();
        self.acquired_box = Some(a.face_box);
        self.since_acquired = 0;
        self.prev2 = a.previous;
        self.prev_gap = a.previous_frames.max(1);
        self.prev_seq = Some(a.seq);
        self.rest = None;
        self.new_person();
        self.prev = Some(a.params);
        true
    }

    fn lose(&mut self, step: &mut Step) {
        self.state = TrackState::Lost;
        self.prev = None;
        self.prev2 = None;
        self.rest = None;
        self.tracked = 0;
        self.new_person();
        step.state = TrackState::Lost;
        step.clear_params();
    }

    /// A tracked frame, in the buffers of `s` (see [`Tracker::step_into`]).
    fn track(
        &mut self,
        s: &mut Scratch,
        model: &FaceModel,
        rgb: &[u8],
        hints: Hints,
        deadline: Instant,
        step: &mut Step,
    ) -> Result<(), FitError> {
        let t0 = Instant::now();
        let Some(p1) = &self.prev else {
            self.state = TrackState::Acquiring;
            return self.acquire(model, rgb, hints, deadline, step);
        };
        // The motion of `prev_gap` frames, carried over the frames since the last one (at most
        // MAX_PREDICT_FRAMES: a velocity is not known for longer than that).
        let gap = match (self.prev_seq, hints.seq) {
            (Some(last), Some(seq)) => seq.saturating_sub(last).clamp(1, u32::MAX as u64) as u32,
            _ => 1,
        };
        let k = gap.min(MAX_PREDICT_FRAMES) as f32 / self.prev_gap.min(MAX_PREDICT_FRAMES) as f32;
        predict(p1, self.prev2.as_ref(), k, &mut s.pred);
        let grid = self
            .fitter
            .grid_for_quick(model, &self.cam, &s.pred, self.cfg.samples, 0.15)?;
        let Some(grid) = grid else {
            self.lose(step); // the face left the image
            return Ok(());
        };
        // Identity and texture steps (about 12 ms each) do not fit a live frame's budget: with
        // acquisition on its own thread they come from its settling alone.
        let person_frame = self.acquirer.is_some() && self.tracked < self.cfg.person_frames;
        // With the gaze searched over the eyes, the solver's steps leave it alone.
        let searched_gaze = self.cfg.gaze_step_deg > 0.0 && self.cfg.photometric;
        let tracking = ParamSet {
            gaze: !searched_gaze,
            ..ParamSet::tracking()
        };
        let set = if person_frame {
            ParamSet {
                identity: self.cfg.identity,
                texture: self.cfg.texture,
                colour: true,
                ..tracking
            }
        } else if self.tracked < self.cfg.person_frames {
            // Live, the first frames settle the camera's colour response (the acquisition
            // there leaves it out to save a frame's wait); then it is held.
            ParamSet {
                colour: true,
                ..tracking
            }
        } else {
            tracking
        };
        let mut opts = FitOptions {
            samples: self.cfg.samples,
            max_iterations: self.cfg.max_iterations,
            tolerance: self.cfg.tolerance,
            patience: 1,
            expression_normals: self.cfg.expression_normals,
            expression_prior: self.cfg.expression_prior,
            expression_scale: self.expression_scale,
            expression_linear: self.cfg.expression_linear,
            temporal: None,
            // The person frames of an offline replay take their steps whatever the clock says,
            // so that the identity they settle on does not depend on the machine's load (they
            // are flagged over budget when they overrun).
            deadline: (!person_frame).then_some(deadline),
            photometric: self.cfg.photometric,
            ..FitOptions::default()
        };
        if person_frame {
            opts.max_iterations = PERSON_STEPS;
            opts.tolerance = self.cfg.person_tolerance;
        }
        // The points' weight falls with the yaw where the identity is held; where it is free
        // (the person frames) the points hold the face's shape, as in the acquisition.
        let yaw = (set.identity == 0).then(|| s.pred.pose.euler().yaw);
        set_features(&mut self.fitter, &self.cfg, hints.landmarks, yaw, &mut opts);
        // Start from the constant-velocity prediction or the last estimate, whichever explains
        // this frame better: extrapolating blindly gives a still face momentum, and it drifts.
        // The temporal prior then pulls toward the last estimate, moved on by half the last
        // frame's motion if the prediction won (a turning head does not lag), the less the
        // faster the predicted turn ([`TrackConfig::temporal_turn_deg`]).
        // (Judged on every other grid point: a quarter of the pixels is plenty to rank two.)
        // For a face at rest, the mean pose of its rest stands in for the last estimate
        // (see [`REST_DEG`]).
        // The last estimate (or the rest's mean) is judged in `s.anchor`.
        s.anchor.clone_from(p1);
        if let Some(rest) = self.rest.as_ref().filter(|r| r.n >= REST_MIN_FRAMES) {
            (s.anchor.pose.rotation, s.anchor.pose.t_cm) = rest.mean();
        }
        let coarse = Grid {
            stride: 2 * grid.stride,
            ..grid
        };
        // Points of the last estimate's frame (live, the landmark stage a frame behind) are
        // carried to this frame by each start's own motion from that estimate, as they are
        // judged and then for the fit: left where they were found, they would hold a turning
        // head back a frame. (Older points are used as they are.)
        let points_of = hints
            .landmarks
            .filter(|_| !self.fitter.features.targets().is_empty())
            .map(|l| l.seq);
        let fresh = points_of.is_some_and(|seq| Some(seq) == hints.seq);
        let carried = !fresh && points_of.is_some_and(|seq| Some(seq) == self.prev_seq);
        // Every start differs from the last estimate in its pose alone: one shape serves the
        // carry and the check of the start below.
        if fresh || carried {
            model.shape_of(p1, &mut self.shape);
        }
        let mut at = p1.pose;
        let mut carry_to = |fitter: &mut Fitter, shape: &[Vec3], to: &crate::model::Pose| {
            if carried {
                fitter.features.carry(model, shape, &at, to, &self.cam);
                at = *to;
            }
        };
        let prev_wins = self.prev2.is_none() || {
            carry_to(&mut self.fitter, &self.shape, &s.pred.pose);
            let e_pred = self
                .fitter
                .energy(model, &self.cam, rgb, &s.pred, &set, &coarse, &opts)?;
            carry_to(&mut self.fitter, &self.shape, &s.anchor.pose);
            let e_prev = self
                .fitter
                .energy(model, &self.cam, rgb, &s.anchor, &set, &coarse, &opts)?;
            e_prev <= e_pred
        };
        if prev_wins {
            s.work.clone_from(&s.anchor);
        } else {
            s.work.clone_from(&s.pred);
            predict(p1, self.prev2.as_ref(), 0.5 * k, &mut s.anchor);
        }
        carry_to(&mut self.fitter, &self.shape, &s.work.pose);
        // A start that this frame's points (or the last frame's, carried) place far off (a
        // turn faster than the prediction knew, a low frame rate, the first frames after an
        // acquisition, whose velocity is not known yet): its pose alone is moved to the
        // points, and the fit starts there if that explains the frame better (a hand over the
        // mouth moves points, not the face). The temporal prior then counts from there.
        let mut snapped = false;
        if fresh || carried {
            let features = &self.fitter.features;
            let rms_px = features.rms_px(model, &self.shape, &s.work, &self.cam);
            let scale = face_scale_px(model, &self.shape, &s.work.pose, &self.cam).max(1.0);
            if rms_px > SNAP_DISAGREEMENT * scale {
                let start = s.work.pose;
                features.fit_pose(
                    model,
                    &self.shape,
                    &mut s.work.pose,
                    &self.cam,
                    opts.features.sigma_px,
                    opts.features.huber,
                    SNAP_STEPS,
                );
                let e_snapped = self
                    .fitter
                    .energy(model, &self.cam, rgb, &s.work, &set, &coarse, &opts)?;
                let moved = std::mem::replace(&mut s.work.pose, start);
                let e_start = self
                    .fitter
                    .energy(model, &self.cam, rgb, &s.work, &set, &coarse, &opts)?;
                if e_snapped < e_start {
                    (s.work.pose, s.anchor.pose) = (moved, moved);
                    snapped = true;
                }
                tracing::debug!(
                    seq = hints.seq,
                    disagreement = rms_px / scale,
                    snapped,
                    "start far from the points"
                );
            }
        }
        // The anchor is lent to the options for the fits and taken back after them.
        let anchor = std::mem::replace(&mut s.anchor, FaceParams::neutral(0, 0, 0, 0.0));
        let turn = if snapped {
            rotation_angle_deg(s.work.pose.rotation, p1.pose.rotation)
        } else {
            rotation_angle_deg(s.pred.pose.rotation, p1.pose.rotation)
        };
        opts.temporal = Some((
            anchor,
            temporal_weight(self.cfg.temporal_weight, turn, self.cfg.temporal_turn_deg),
        ));
        let fit_start = Instant::now();
        let mut r =
            self.fitter
                .fit_in_place(model, &self.cam, rgb, &mut s.work, &set, &grid, &opts)?;
        // Time for the AAAAM's refit: as long as the first fit's first step took.
        let step_cost = r.first_step_done.map(|t| t - fit_start);
        let time_left = step_cost.is_some_and(|c| Instant::now() + c < deadline);
        // A coarse update by the AAAAM when the motion is large or the residual jumps: refit
        // from its pose and keep whichever ends lower.
        // (A photometric fit: not without the photometric term.)
        if let Some(a) = hints.aaaam
            && self.cfg.photometric
        {
            let jump = r.start_residual > self.cfg.residual_jump * self.last_residual.max(1e-4);
            if (turn > self.cfg.aaaam_motion_deg || jump) && time_left {
                model.shape_of(&s.pred, &mut self.shape);
                let (pose, _) = a.fit(
                    model,
                    &self.shape,
                    &s.pred.pose,
                    &self.cam,
                    rgb,
                    5,
                    &mut s.samples,
                );
                s.cand.clone_from(&s.pred);
                s.cand.pose = pose;
                let r2 = self.fitter.fit_in_place(
                    model,
                    &self.cam,
                    rgb,
                    &mut s.cand,
                    &set,
                    &grid,
                    &opts,
                )?;
                if r2.energy < r.energy {
                    r = FitResult {
                        first_step_done: r.first_step_done,
                        ..r2
                    };
                    std::mem::swap(&mut s.work, &mut s.cand);
                    step.used_aaaam = true;
                }
            }
        }
        if let Some((anchor, _)) = opts.temporal.take() {
            s.anchor = anchor;
        }
        // The gaze from the eyes: a local step while the frame's time lasts (the offline
        // person frames take it whatever the clock says, as their fits do). The step's prior is
        // the solver's, scaled from the grid's points to the window's.
        if searched_gaze && (person_frame || Instant::now() < deadline) {
            let per_point = (grid.stride as f32 / STEP_STRIDE as f32).powi(2);
            let prior_weight = grid.count() as f32 * per_point / opts.prior_pixels;
            self.gaze.step(
                &mut self.fitter,
                model,
                &self.cam,
                rgb,
                &mut s.work,
                &opts,
                self.cfg.gaze_step_deg,
                prior_weight,
            )?;
        }
        step.timings_ms.push(("refine", ms(t0)));
        step.over_budget = r.first_step_done.is_none_or(|t| t > deadline);
        step.iterations = r.iterations;
        // A degenerate fit is reported as none (and loses the face below).
        let valid = valid_residual(r.residual);
        step.residual = valid.then_some(r.residual);
        step.confidence = if !valid {
            0.0
        } else if let Some(l) = hints
            .landmarks
            .filter(|_| !self.fitter.features.targets().is_empty())
        {
            model.shape_of(&s.work, &mut self.shape);
            let rms_px = self
                .fitter
                .features
                .rms_px(model, &self.shape, &s.work, &self.cam);
            let c = Confidence::of_fit(
                l.presence,
                rms_px,
                face_scale_px(model, &self.shape, &s.work.pose, &self.cam),
                r.residual,
                r.observed_variance,
            )
            .photometric(self.cfg.photometric);
            tracing::debug!(
                seq = hints.seq,
                presence = c.presence,
                disagreement = c.disagreement,
                unexplained = c.unexplained.unwrap_or(f32::NAN),
                residual = r.residual,
                "confidence"
            );
            c.value()
        } else {
            confidence(r.residual)
        };
        // A face lit to near black "explains" a dark frame perfectly: that is no face seen.
        let lit = s.work.light.ambient + s.work.light.diffuse;
        if step.confidence < self.cfg.lost_confidence
            || !valid
            || r.covered < self.cfg.samples / 8
            || lit < self.cfg.min_light
        {
            self.lose(step);
            return Ok(());
        }
        // The check: the landmark stage's points (on every frame it looks at), else the
        // detector's box now and then: a face found around the model's nose, or a miss.
        let (check, at_any_yaw) = if hints.landmarks_seen && self.cfg.feature_weight > 0.0 {
            (Some(hints.landmarks.map(|l| l.face_box())), true)
        } else {
            (hints.check.or(hints.detection), false)
        };
        if let Some(d) = check {
            let nose = {
                model.shape_of(&s.work, &mut self.shape);
                let x = model.surface_point(&model.landmarks[30], &self.shape);
                self.cam.project(s.work.pose.apply(x))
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
            // The cascade is frontal: turned further than DETECTOR_YAW_DEG, a face it misses
            // is no evidence that there is none (counting those misses loses a face turned
            // far, and the re-acquisition can then lock onto the background). The front-end
            // sees turned faces.
            let seen_by_detector = at_any_yaw || s.work.pose.euler().yaw.abs() <= DETECTOR_YAW_DEG;
            self.misses = if near {
                0
            } else if seen_by_detector {
                self.misses + 1
            } else {
                self.misses
            };
            if self.misses >= 2 {
                self.lose(step);
                return Ok(());
            }
        }
        // Now and then a fresh acquisition competes with the tracked state: a state acquired at a
        // hard pose (or gone astray) is replaced when the fresh one explains the frame better.
        self.since_acquired += 1;
        let yaw = s.work.pose.euler().yaw.abs();
        let turned_easy = self.acquired_yaw > HARD_YAW_DEG && yaw < EASY_YAW_DEG;
        let crept = r.residual > RESIDUAL_CREEP * self.acquired_residual
            && self.since_acquired >= self.cfg.reacquire_every;
        let t_reacquire = Instant::now();
        // The fresh acquisition starts from the frame's points where the landmark stage found
        // them, else from the detector's box.
        let fresh = match &mut self.acquirer {
            Some(acquirer) if self.cfg.reacquire_every > 0 && (turned_easy || crept) => {
                let seq = hints.seq.unwrap_or(0);
                match (
                    hints.landmarks.filter(|_| self.cfg.feature_weight > 0.0),
                    &mut self.detector,
                ) {
                    (Some(l), _) => acquirer.acquire_from_landmarks(model, seq, rgb, l)?,
                    (None, Some(detector)) => {
                        match detector.best(rgb, self.cam.width, self.cam.height)? {
                            Some(b) => acquirer.acquire(model, seq, rgb, b)?,
                            None => None,
                        }
                    }
                    (None, None) => None,
                }
            }
            _ => None,
        };
        if let Some(a) = fresh
            && a.confidence >= self.cfg.acquire_confidence
        {
            let judge = FitOptions {
                samples: self.cfg.samples,
                expression_prior: self.cfg.expression_prior,
                expression_scale: self.expression_scale,
                expression_linear: self.cfg.expression_linear,
                photometric: self.cfg.photometric,
                // Judged by the photometric term alone; without it, by the points.
                features: if self.cfg.photometric {
                    FeatureOptions::default()
                } else {
                    opts.features
                },
                ..FitOptions::default()
            };
            let set = ParamSet::tracking();
            let e_fresh = self
                .fitter
                .energy(model, &self.cam, rgb, &a.params, &set, &grid, &judge)?;
            let e_kept = self
                .fitter
                .energy(model, &self.cam, rgb, &s.work, &set, &grid, &judge)?;
            tracing::debug!(e_fresh, e_kept, "re-acquisition");
            step.timings_ms.push(("reacquire", ms(t_reacquire)));
            self.since_acquired = 0;
            self.acquired_yaw = a.params.pose.euler().yaw.abs();
            self.acquired_residual = r.residual.min(a.residual);
            if e_fresh < e_kept {
                s.work = a.params;
                r.residual = a.residual;
                step.residual = Some(a.residual);
                step.confidence = a.confidence;
                self.prev = None; // no velocity across the switch
                self.new_person(); // another person estimate
                step.reacquired = true;
            }
        }
        if !step.reacquired {
            self.add_keyframe(model, rgb, &grid, &mut s.work, step)?;
        }
        self.last_residual = r.residual;
        // The rest runs through the person frames too: holding the pose there keeps a still
        // face from drifting while its identity settles (a still face's jitter is about a
        // third of what it is without).
        if step.reacquired {
            self.rest = None;
        } else if !self.rest.as_mut().is_some_and(|rest| rest.add(&s.work)) {
            self.rest = Some(Rest::new(&s.work));
        }
        // The estimate before last gives its buffer to the newest.
        let mut newest = self
            .prev2
            .take()
            .unwrap_or_else(|| FaceParams::neutral(0, 0, 0, 0.0));
        newest.clone_from(&s.work);
        self.prev2 = self.prev.take();
        self.prev = Some(newest);
        self.prev_gap = gap;
        self.prev_seq = hints.seq;
        self.tracked += 1;
        step.set_params(&s.work);
        Ok(())
    }

    /// Forgets the keyframes: a new person estimate begins.
    fn new_person(&mut self) {
        self.keyframes.clear();
        self.generation += 1;
        self.lent = false;
    }

    /// The keyframes, taken out as the job of their joint fit (run here offline, lent out live).
    fn person_job(&mut self) -> PersonJob {
        // Offline the fit runs inline; live it is lent to the person stage, with the live
        // identity modes and the full prior (see their fields' docs).
        let offline = self.acquirer.is_some();
        PersonJob {
            generation: self.generation,
            keyframes: std::mem::take(&mut self.keyframes),
            cam: self.cam,
            set: ParamSet {
                identity: if offline {
                    self.cfg.identity
                } else {
                    self.cfg.live_identity
                },
                texture: self.cfg.texture,
                colour: true,
                ..ParamSet::tracking()
            },
            opts: FitOptions {
                samples: self.cfg.samples,
                expression_prior: self.cfg.expression_prior,
                expression_scale: self.expression_scale,
                expression_linear: self.cfg.expression_linear,
                expression_normals: self.cfg.expression_normals,
                person_prior_scale: if offline {
                    self.cfg.keyframe_prior_scale
                } else {
                    1.0
                },
                ..FitOptions::default()
            },
            iterations: self.cfg.keyframe_iterations,
        }
    }

    /// Takes back keyframes lent in [`Step::person`], fitted: if they still belong to the
    /// current person estimate, their identity, texture and colour response replace the
    /// tracked ones. Returns
    /// whether they did.
    pub fn person_done(&mut self, job: PersonJob) -> bool {
        if job.generation != self.generation || self.state != TrackState::Tracking {
            return false;
        }
        self.lent = false;
        let Some(k) = job.keyframes.first() else {
            return false;
        };
        // The camera's colour response is the newest keyframe's (it is fitted per frame).
        let colour = job
            .keyframes
            .last()
            .map(|k| (k.params.light.gain, k.params.light.offset));
        for p in [&mut self.prev, &mut self.prev2].into_iter().flatten() {
            p.identity.clone_from(&k.params.identity);
            p.texture.clone_from(&k.params.texture);
            if let Some((gain, offset)) = colour {
                (p.light.gain, p.light.offset) = (gain, offset);
            }
        }
        self.keyframes = job.keyframes;
        true
    }

    /// Keeps the frame as a keyframe of the person if its rotation is new, and then fits identity
    /// and texture jointly over the keyframes: offline here (`params`, this frame's estimate,
    /// becomes its state in that joint fit), live by lending them out in [`Step::person`].
    fn add_keyframe(
        &mut self,
        model: &FaceModel,
        rgb: &[u8],
        grid: &Grid,
        params: &mut FaceParams,
        step: &mut Step,
    ) -> Result<(), FitError> {
        // The joint fits are photometric (the keyframes keep no points).
        if self.lent
            || !self.cfg.photometric
            || self.cfg.keyframes < 2
            || self.keyframes.len() >= self.cfg.keyframes
            || step.confidence < self.cfg.acquire_confidence
            || self.keyframes.iter().any(|k| {
                rotation_angle_deg(k.params.pose.rotation, params.pose.rotation)
                    < self.cfg.keyframe_deg
            })
        {
            return Ok(());
        }
        let t = Instant::now();
        // The shared block starts from the newest estimate of the person.
        for k in &mut self.keyframes {
            k.params.identity.clone_from(&params.identity);
            k.params.texture.clone_from(&params.texture);
        }
        self.keyframes.push(Keyframe {
            rgb: rgb.to_vec(),
            params: params.clone(),
            grid: *grid,
        });
        if self.keyframes.len() < 2 {
            return Ok(());
        }
        let mut job = self.person_job();
        if self.acquirer.is_none() {
            // Live: the joint fit (100-200 ms) runs on the person stage's thread.
            step.person = Some(job);
            self.lent = true;
            return Ok(());
        }
        let fit = job.run(&mut self.fitter, model, &|| false)?;
        self.keyframes = job.keyframes;
        tracing::debug!(
            keyframes = self.keyframes.len(),
            start = fit.start_energy,
            end = fit.energy,
            steps = fit.iterations,
            "joint person fit"
        );
        if let Some(k) = self.keyframes.last() {
            params.clone_from(&k.params);
        }
        step.timings_ms.push(("person", ms(t)));
        Ok(())
    }
}

/// The feature term of a fit: `landmarks`' points as targets, weighted for a face at `yaw_deg`
/// ([`TrackConfig::feature_noise_yaw_deg`]; `None`: the full weight); none without points or
/// with the term off.
fn set_features(
    fitter: &mut Fitter,
    cfg: &TrackConfig,
    landmarks: Option<&super::landmarks::FrameLandmarks>,
    yaw_deg: Option<f32>,
    opts: &mut FitOptions,
) {
    let Some(l) = landmarks.filter(|_| cfg.feature_weight > 0.0) else {
        fitter.features.clear();
        return;
    };
    fitter
        .features
        .set_targets(super::photo::landmark_targets(l));
    opts.features = FeatureOptions {
        weight: yaw_deg.map_or(cfg.feature_weight, |yaw| {
            weight_at_yaw(cfg.feature_weight, yaw, cfg.feature_noise_yaw_deg)
        }),
        sigma_px: cfg.feature_sigma_px,
        ..FeatureOptions::default()
    };
}

/// The temporal prior's weight for a predicted turn of `turn_deg` since the last estimate:
/// `weight` up to [`STEADY_TURN_DEG`], then falling, to half of it at `half_at_deg`
/// ([`TrackConfig::temporal_turn_deg`]).
fn temporal_weight(weight: f32, turn_deg: f32, half_at_deg: f32) -> f32 {
    let over = (turn_deg - STEADY_TURN_DEG).max(0.0) / (half_at_deg - STEADY_TURN_DEG);
    weight / (1.0 + over * over)
}

/// A predicted turn, degrees since the last estimate, that the temporal prior holds as firmly
/// as a still face ([`temporal_weight`]): a still face's estimates move by up to about a
/// quarter of a degree from frame to frame from noise alone (the shipped still clip), and such
/// a face is tracked as with a constant weight.
pub const STEADY_TURN_DEG: f32 = 0.5;

/// The estimate `p1` moved on by `k` times the pose change from `p2` to it (the constant-velocity
/// prediction at `k = 1`; `p1` itself without `p2`), into `out`.
fn predict(p1: &FaceParams, p2: Option<&FaceParams>, k: f32, out: &mut FaceParams) {
    out.clone_from(p1);
    if let Some(p2) = p2 {
        let turn =
            crate::fit::solve::rotation_vector(p1.pose.rotation * p2.pose.rotation.transpose());
        let turn = glam::Mat3::from_axis_angle(turn.normalize_or(Vec3::X), turn.length() * k);
        out.pose.rotation = turn * p1.pose.rotation;
        out.pose.t_cm = p1.pose.t_cm + (p1.pose.t_cm - p2.pose.t_cm) * k;
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Euler, Pose};

    fn at(yaw: f32, pitch: f32, ty: f32) -> FaceParams {
        let mut p = FaceParams::neutral(0, 0, 0, 50.0);
        p.pose = Pose::from_euler(
            Euler {
                yaw,
                pitch,
                roll: 0.0,
            },
            Vec3::new(0.0, ty, 50.0),
        );
        p
    }

    #[test]
    fn the_temporal_prior_holds_a_still_face_fully_and_a_fast_turn_half_as_much() {
        let half_at = TrackConfig::default().temporal_turn_deg;
        for turn in [0.0, 0.25, STEADY_TURN_DEG] {
            assert_eq!(temporal_weight(10.0, turn, half_at), 10.0, "{turn} deg");
        }
        let w = |turn| temporal_weight(10.0, turn, half_at);
        assert!((w(half_at) - 5.0).abs() < 1e-5, "{}", w(half_at));
        assert!(w(1.0) < 10.0 && w(1.0) > w(2.0) && w(2.0) > w(half_at));
        assert_eq!(temporal_weight(10.0, 20.0, f32::INFINITY), 10.0);
    }

    #[test]
    fn a_rest_averages_the_poses_within_its_bounds_and_ends_when_the_face_moves() {
        let mut rest = Rest::new(&at(10.0, 0.0, 0.0));
        assert!(rest.add(&at(10.4, -0.2, 0.1)));
        assert!(rest.add(&at(10.2, 0.2, -0.1)));
        let (r, t) = rest.mean();
        let want = at(10.2, 0.0, 0.0).pose;
        let off = rotation_angle_deg(r, want.rotation);
        assert!(off < 0.02, "mean rotation {off} deg from the average");
        assert!((t - want.t_cm).length() < 1e-4, "mean position {t}");
        // Beyond REST_DEG of the mean, or REST_CM: the face moved, the mean is left as it was.
        assert!(!rest.add(&at(11.2, 0.0, 0.0)));
        assert!(!rest.add(&at(10.2, 0.0, 0.5)));
        assert_eq!(rest.n, 3);
        // After REST_FRAMES the mean is exponential: it follows a slow shift, and stays bounded.
        for _ in 0..100 {
            rest.add(&at(10.5, 0.0, 0.0));
        }
        assert_eq!(rest.n, REST_FRAMES);
        let off = rotation_angle_deg(rest.mean().0, at(10.5, 0.0, 0.0).pose.rotation);
        assert!(
            off < 0.01,
            "mean {off} deg from where the face has rested since"
        );
    }
}
