//! The landmark stage: the learned front-end's face mesh for each frame ([`crate::frontend`]),
//! on a thread of its own between the lookup and the refinement, so that the refinement's
//! per-frame time does not grow by the landmark model's.
//!
//! Each frame's region comes from the previous frame's mesh while the face is held (as
//! MediaPipe's face-mesh graph does it), else from the face detector (now and then also the
//! search for faces small in the frame, [`SMALL_SEARCH_EVERY`]). The points handed on are
//! the 68-point scheme's 17-67 (brows, nose, eyes, mouth; not the jaw line, whose points slide
//! over the surface as the head turns): the refinement's feature term pins the model's fixed
//! surface points to them ([`crate::fit::features`]).
//!
//! Offline and under `--fast` each frame waits for its own points (the stage sits between the
//! lookup and the refinement, so records do not depend on timing). Live and realtime it runs
//! beside the refinement instead: the lookup offers it a copy of each frame (passed over while
//! it is busy), and the refinement of frame N takes the newest points ready, from frame N-1 or
//! earlier (at most [`MAX_LAG_FRAMES`] old), rather than wait for frame N's.
//!
//! The stage may allocate inside tract (its intermediate tensors, each run); the refinement stays
//! allocation-free.

use super::stages::{Job, PipelineError, Ready, ms_since};
use crate::capture::Frame;
use crate::frontend::{Detection, FaceMesh, Frontend, FrontendError, MESH_INPUT_PX, Roi};
use crossbeam_channel::{Receiver, Sender, TrySendError};
use std::sync::Mutex;
use std::time::Instant;

/// The first point of the 68-point scheme that the stage hands on (the rest up to 67).
pub const FIRST_POINT: usize = 17;
/// How many points it hands on: 17 to 67.
pub const POINTS: usize = 51;

/// The face's points on one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameLandmarks {
    /// The frame's number.
    pub seq: u64,
    /// Points [`FIRST_POINT`]`..=67` of the 68-point scheme, frame pixels (pixel centres at
    /// integer coordinates).
    pub points: [[f32; 2]; POINTS],
    /// The landmark model's face presence, in (0, 1).
    pub presence: f32,
    /// Side of the square region the landmark model looked at, frame pixels (it sees the
    /// region at [`MESH_INPUT_PX`] whatever its size: the scale of its points' errors).
    pub region_px: f32,
}

impl FrameLandmarks {
    /// The points' bounding box, as a detector box (its score the presence).
    pub fn face_box(&self) -> crate::fit::detect::FaceBox {
        let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
        for p in &self.points {
            (x0, y0, x1, y1) = (x0.min(p[0]), y0.min(p[1]), x1.max(p[0]), y1.max(p[1]));
        }
        crate::fit::detect::FaceBox {
            x: x0,
            y: y0,
            width: x1 - x0,
            height: y1 - y0,
            score: self.presence,
        }
    }

    /// The points' noise scale for a fit, frame pixels: `sigma_input_px` pixels of the landmark
    /// model's input, brought to the frame by the region's size, or `cap_px` where that is
    /// smaller. On a small face the points are as good in the face's own terms as on a large
    /// one, so they weigh as much against the photometric term (which is a mean over the face's
    /// pixels, whatever their number); on a large face the cap keeps them as strong as a 2 px
    /// noise makes them.
    pub fn noise_px(&self, sigma_input_px: f32, cap_px: f32) -> f32 {
        (sigma_input_px * self.region_px / MESH_INPUT_PX as f32).min(cap_px)
    }
}

/// Finds the face's points frame after frame: from the last mesh's region while the face is
/// held, from a detection otherwise.
pub struct LandmarkFinder {
    frontend: Frontend,
    last: Option<FaceMesh>,
    detections: Vec<Detection>,
    /// Presence under which the mesh is no face (MediaPipe's own threshold, 0.5).
    min_presence: f32,
    /// Frames in a row without a face.
    misses: u64,
}

/// Without a face, every this many frames (the first included) the finder also looks for
/// faces too small for the short-range detector ([`Frontend::detect_small`], 15-30 ms at
/// 640x480 to 1920x1080, tiles included), rather than on every frame.
pub const SMALL_SEARCH_EVERY: u64 = 5;

impl LandmarkFinder {
    /// Loads the front-end's models.
    pub fn new() -> Result<LandmarkFinder, FrontendError> {
        Ok(LandmarkFinder {
            frontend: Frontend::new()?,
            last: None,
            detections: Vec::new(),
            min_presence: 0.5,
            misses: 0,
        })
    }

    /// The face's points on `frame`, or `None` when the detector finds no face or the landmark
    /// model sees none in its region.
    pub fn find(&mut self, frame: &Frame) -> Result<Option<FrameLandmarks>, FrontendError> {
        let scale = self.frontend.config().crop_scale;
        if let Some(last) = self.last.take() {
            let mesh = self
                .frontend
                .landmarks(frame, &Roi::from_mesh(&last, scale))?;
            if mesh.presence >= self.min_presence {
                return Ok(Some(self.keep(frame.seq, mesh)));
            }
        }
        self.frontend.detect(frame, &mut self.detections)?;
        if self.detections.is_empty() && self.misses.is_multiple_of(SMALL_SEARCH_EVERY) {
            self.frontend.detect_small(frame, &mut self.detections)?;
        }
        let mesh = match self.detections.first() {
            Some(d) => Some(self.frontend.landmarks_either_way(frame, d)?),
            None => None,
        };
        match mesh.filter(|m| m.presence >= self.min_presence) {
            Some(mesh) => Ok(Some(self.keep(frame.seq, mesh))),
            None => {
                self.misses += 1;
                Ok(None)
            }
        }
    }

    fn keep(&mut self, seq: u64, mesh: FaceMesh) -> FrameLandmarks {
        self.misses = 0;
        let found = FrameLandmarks {
            seq,
            points: mesh.ibug68_inner(),
            presence: mesh.presence,
            region_px: mesh.roi.size,
        };
        self.last = Some(mesh);
        found
    }
}

/// The stage: each job from the lookup gets its frame's points and goes on to the refinement,
/// in order. Its models load before `ready` is dropped (capture waits for that).
pub(super) fn landmark_stage(
    rx: Receiver<Result<Job, PipelineError>>,
    tx: Sender<Result<Job, PipelineError>>,
    ready: Ready,
) {
    let mut finder = match LandmarkFinder::new() {
        Ok(f) => f,
        Err(e) => {
            let _ = tx.send(Err(e.into()));
            return;
        }
    };
    drop(ready);
    for msg in rx {
        let mut job = match msg {
            Ok(j) => j,
            Err(e) => {
                let _ = tx.send(Err(e));
                return;
            }
        };
        let t = Instant::now();
        match finder.find(&job.cap.frame) {
            Ok(found) => job.landmarks = found,
            Err(e) => {
                let _ = tx.send(Err(e.into()));
                return;
            }
        }
        job.landmarks_ms = Some(ms_since(t));
        if tx.send(Ok(job)).is_err() {
            return;
        }
    }
}

/// Live and realtime: points at most this many frames older than the frame refined are used.
pub const MAX_LAG_FRAMES: u64 = 3;

/// The lookup's end of the landmark stage that runs beside the refinement: frame copies go in
/// buffers that come back when the stage is done with them.
pub(super) struct Offer {
    frames: Sender<Frame>,
    spare: Receiver<Frame>,
    spare_back: Sender<Frame>,
}

/// The stage's end of [`Offer`].
pub(super) struct Offered {
    frames: Receiver<Frame>,
    spare: Sender<Frame>,
}

/// The channels of the landmark stage beside the refinement, with two frame buffers.
pub(super) fn offer_channels() -> (Offer, Offered) {
    let (frames_tx, frames_rx) = crossbeam_channel::bounded(1);
    let (spare_tx, spare_rx) = crossbeam_channel::bounded(2);
    for _ in 0..2 {
        let _ = spare_tx.send(Frame::empty());
    }
    (
        Offer {
            frames: frames_tx,
            spare: spare_rx,
            spare_back: spare_tx.clone(),
        },
        Offered {
            frames: frames_rx,
            spare: spare_tx,
        },
    )
}

impl Offer {
    /// Offers a copy of `frame`; passed over when the stage is busy with two already.
    pub(super) fn offer(&self, frame: &Frame) {
        let Ok(mut buf) = self.spare.try_recv() else {
            return;
        };
        buf.seq = frame.seq;
        buf.stream_time_s = frame.stream_time_s;
        buf.captured = frame.captured;
        (buf.width, buf.height) = (frame.width, frame.height);
        buf.rgb.clear();
        buf.rgb.extend_from_slice(&frame.rgb);
        if let Err(TrySendError::Full(b) | TrySendError::Disconnected(b)) =
            self.frames.try_send(buf)
        {
            let _ = self.spare_back.send(b);
        }
    }
}

/// The newest frame the stage beside the refinement looked at: its number and the points it
/// found there (`None`: no face).
pub(super) type Latest = Mutex<Option<(u64, Option<FrameLandmarks>)>>;

/// The stage's answer for the newest frame it looked at, if that is frame `seq` or at most
/// [`MAX_LAG_FRAMES`] before: `Some(None)` when it found no face there, `None` when it has no
/// answer that recent.
pub(super) fn latest_for(latest: &Latest, seq: u64) -> Option<Option<FrameLandmarks>> {
    let l = latest.lock().unwrap_or_else(|e| e.into_inner());
    l.as_ref()
        .filter(|(at, _)| *at <= seq && seq - *at <= MAX_LAG_FRAMES)
        .map(|(_, found)| found.clone())
}

/// The stage beside the refinement: the points of each frame offered, into `latest`. An error
/// of the front-end is logged and ends the stage (tracking goes on without points).
pub(super) fn landmark_stage_beside(offered: Offered, latest: &Latest, ready: Ready) {
    let mut finder = match LandmarkFinder::new() {
        Ok(f) => f,
        Err(e) => {
            tracing::error!("landmark stage: {e}");
            return;
        }
    };
    drop(ready);
    for frame in offered.frames {
        let found = finder.find(&frame);
        let seq = frame.seq;
        let _ = offered.spare.send(frame);
        match found {
            Ok(found) => {
                // A frame with no face found clears the points: none are carried past it.
                *latest.lock().unwrap_or_else(|e| e.into_inner()) = Some((seq, found));
            }
            Err(e) => {
                tracing::error!("landmark stage: {e}");
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_points_noise_follows_the_region_under_its_cap() {
        let mut l = FrameLandmarks {
            seq: 0,
            points: [[0.0; 2]; POINTS],
            presence: 0.9,
            region_px: 96.0,
        };
        // Half the model's input: half its pixel's noise.
        assert!((l.noise_px(1.5, 2.0) - 0.75).abs() < 1e-6);
        l.region_px = 1000.0;
        assert_eq!(l.noise_px(1.5, 2.0), 2.0);
    }
}
