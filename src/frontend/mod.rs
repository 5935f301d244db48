//! The learned 2D front-end: MediaPipe's BlazeFace face detector and its 468-point face-mesh
//! landmark model (the variant with attention, which refines the lips and eyes), run on the CPU
//! by `tract` (pure Rust) from ONNX files embedded in the binary.
//!
//! The models come from the `mediapipe` 0.10.21 wheel, converted to ONNX by
//! `scripts/convert-mediapipe.py` (fp16 weights expanded to f32); `models/frontend/README.md`
//! says what they are, their licence (Apache-2.0) and their checksums. This module is the only
//! one that uses tract.
//!
//! [`Frontend`] holds the loaded networks (loaded once, in [`Frontend::new`]) and their buffers:
//! - [`Frontend::detect`]: the faces in a frame, as [`Detection`]s (box, score, six keypoints);
//!   see `detector.rs` for the steps (letterbox, anchors, weighted non-maximum suppression);
//! - [`Frontend::landmarks`]: the face mesh in a region ([`Roi`]) of a frame, as a [`FaceMesh`]
//!   (468 points and a face-presence score); the region comes from a detection
//!   ([`Roi::from_detection`]) or, when tracking, from the previous frame's mesh
//!   ([`Roi::from_mesh`]), as in MediaPipe's face-mesh graph; see `landmarks.rs`.
//!
//! Conventions (the project's): pixel coordinates of the full-resolution frame with pixel centres
//! at integer coordinates (the frame spans `[-0.5, width - 0.5] x [-0.5, height - 0.5]`); "left"
//! and "right" of a face are the subject's (MediaPipe's "right eye" is on the image left in an
//! unmirrored picture). Frames are [`Frame`]s, packed RGB8; a greyscale picture is one whose
//! three channels are equal (the capture code copies the grey channel), which is what both
//! models are given for greyscale input.
//!
//! Threads: tract runs each network on the calling thread (it is built without its thread pool),
//! so one call uses one core. Allocation: tract allocates its intermediate tensors on every run;
//! this module's own buffers are kept between calls.

mod detector;
mod landmarks;
mod net;
mod refine;
mod sample;

pub use net::{ModelFile, Net, Plan};

use crate::capture::Frame;

/// Number of points of the face mesh.
pub const MESH_POINTS: usize = 468;
/// Side of the face-mesh model's square input, pixels: it sees a face's region
/// ([`FaceMesh::roi`]) at this size whatever the region's size in the frame.
pub const MESH_INPUT_PX: usize = 192;

/// For each point 17..=67 of the 68-point (iBUG / Multi-PIE) scheme, `(point, mesh index)`: the
/// face-mesh point that stands for it. Chosen, per point, as the mesh point nearest the ground
/// truth on average (error over the 36-45 distance, visible points only) over the 450 frames of
/// the three independent renders (`independent-renders/dev_{easy,pose,hard}`), with regions from
/// detections and from the previous frame's mesh pooled; see `tests/frontend.rs` for the NME it
/// gives. The brows (17-26) agree worst (5-10 % of the 36-45 distance on average): the renders'
/// painted brows, the ground truth's fixed ICT vertices and MediaPipe's brow line do not
/// coincide.
pub const MESH_FOR_IBUG68: [(usize, usize); 51] = [
    (17, 70),
    (18, 63),
    (19, 105),
    (20, 66),
    (21, 107),
    (22, 336),
    (23, 296),
    (24, 334),
    (25, 293),
    (26, 300),
    (27, 168),
    (28, 197),
    (29, 195),
    (30, 4),
    (31, 240),
    (32, 97),
    (33, 2),
    (34, 326),
    (35, 460),
    (36, 7),
    (37, 160),
    (38, 158),
    (39, 155),
    (40, 153),
    (41, 144),
    (42, 362),
    (43, 385),
    (44, 387),
    (45, 466),
    (46, 373),
    (47, 380),
    (48, 61),
    (49, 39),
    (50, 37),
    (51, 0),
    (52, 267),
    (53, 269),
    (54, 291),
    (55, 405),
    (56, 314),
    (57, 18),
    (58, 84),
    (59, 181),
    (60, 62),
    (61, 81),
    (62, 13),
    (63, 271),
    (64, 292),
    (65, 403),
    (66, 14),
    (67, 178),
];

/// Errors of the front-end.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FrontendError {
    /// A network could not be read or prepared (a damaged or unexpected ONNX file).
    #[error("front-end model {model}: loading failed: {reason}")]
    Load {
        /// Which model.
        model: String,
        /// tract's message.
        reason: String,
    },
    /// A network failed to run, or gave outputs of unexpected sizes.
    #[error("front-end model {model}: running failed: {reason}")]
    Run {
        /// Which model.
        model: String,
        /// tract's message, or the size mismatch.
        reason: String,
    },
    /// The frame's buffer does not hold `3 * width * height` bytes.
    #[error("frame {seq} is {width}x{height} but holds {got} bytes of RGB8; expected {expected}")]
    FrameBuffer {
        /// The frame's sequence number.
        seq: u64,
        /// Frame width given, pixels.
        width: u32,
        /// Frame height given, pixels.
        height: u32,
        /// `3 * width * height`.
        expected: usize,
        /// The buffer's length.
        got: usize,
    },
    /// A setting outside its documented range.
    #[error("front-end setting: {0}")]
    InvalidConfig(String),
}

/// Which BlazeFace model [`Frontend::detect`] runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DetectorModel {
    /// "BlazeFace (short range)": 128x128 input, 896 anchors; for faces that fill a good part of
    /// the frame (selfie and webcam distance, within about 2 m).
    ShortRange,
    /// "BlazeFace (full range)" (the sparse variant): 192x192 input, 2304 anchors; for smaller
    /// faces (within about 5 m), somewhat slower.
    FullRange,
}

/// Settings of a [`Frontend`]. Each field's doc ends with its default.
#[derive(Clone, Debug, PartialEq)]
pub struct FrontendConfig {
    /// The detector model loaded and run by [`Frontend::detect`].
    /// Default: `ShortRange`.
    pub detector: DetectorModel,
    /// Smallest detector score (sigmoid of the logit, in (0, 1)) of a reported face;
    /// MediaPipe's own threshold for the short-range model.
    /// Default: `0.5`.
    pub min_score: f32,
    /// Intersection over union above which two candidate boxes are merged by the weighted
    /// non-maximum suppression, in (0, 1) (MediaPipe's value).
    /// Default: `0.3`.
    pub nms_iou: f32,
    /// Side of the landmark model's square crop over the larger side of a detection's box
    /// (MediaPipe's value), at least 1.
    /// Default: `1.5`.
    pub crop_scale: f32,
}

impl Default for FrontendConfig {
    fn default() -> Self {
        FrontendConfig {
            detector: DetectorModel::ShortRange,
            min_score: 0.5,
            nms_iou: 0.3,
            crop_scale: 1.5,
        }
    }
}

impl FrontendConfig {
    /// Checks the ranges documented on the fields.
    pub fn validate(&self) -> Result<(), FrontendError> {
        let bad = |what: String| Err(FrontendError::InvalidConfig(what));
        if !(self.min_score > 0.0 && self.min_score < 1.0) {
            return bad(format!("min_score = {} must be in (0, 1)", self.min_score));
        }
        if !(self.nms_iou > 0.0 && self.nms_iou < 1.0) {
            return bad(format!("nms_iou = {} must be in (0, 1)", self.nms_iou));
        }
        if !(self.crop_scale >= 1.0 && self.crop_scale.is_finite()) {
            return bad(format!(
                "crop_scale = {} must be finite and at least 1",
                self.crop_scale
            ));
        }
        Ok(())
    }
}

/// The six BlazeFace keypoints, in the order of [`Detection::keypoints`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Keypoint {
    /// Centre of the subject's right eye (image left in an unmirrored frontal view).
    RightEye = 0,
    /// Centre of the subject's left eye.
    LeftEye = 1,
    /// Tip of the nose.
    NoseTip = 2,
    /// Centre of the mouth.
    Mouth = 3,
    /// The subject's right ear tragion.
    RightEar = 4,
    /// The subject's left ear tragion.
    LeftEar = 5,
}

/// One face found by the detector, in pixels of the full-resolution frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    /// Left edge of the box (pixel centres at integer coordinates: the left edge of column 0 is
    /// at -0.5). The box may reach outside the frame.
    pub x: f32,
    /// Top edge of the box.
    pub y: f32,
    /// Width of the box, pixels.
    pub width: f32,
    /// Height of the box, pixels.
    pub height: f32,
    /// Detector score, the sigmoid of the best candidate's logit, in (0, 1).
    pub score: f32,
    /// The six keypoints `[x, y]`, indexed by [`Keypoint`].
    pub keypoints: [[f32; 2]; 6],
}

impl Detection {
    /// Centre of the box, `(x, y)`.
    pub fn center(&self) -> (f32, f32) {
        (self.x + 0.5 * self.width, self.y + 0.5 * self.height)
    }

    /// Whether the point `(px, py)` lies inside the box (edges included).
    pub fn contains(&self, px: f32, py: f32) -> bool {
        px >= self.x && px <= self.x + self.width && py >= self.y && py <= self.y + self.height
    }

    /// The keypoint `k`, `[x, y]`.
    pub fn keypoint(&self, k: Keypoint) -> [f32; 2] {
        self.keypoints[k as usize]
    }
}

/// The rotated square region of a frame that the landmark model looks at.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Roi {
    /// Centre `(x, y)`, frame pixels (pixel centres at integer coordinates).
    pub center: [f32; 2],
    /// Side of the square, frame pixels.
    pub size: f32,
    /// Angle of the region's x axis in the frame, radians, from the frame's x axis towards its
    /// y axis (clockwise on screen, as y points down): a point `(u, v)` of the region, in units
    /// of its side from its centre, is at `center + size * R(rotation) (u, v)`.
    pub rotation: f32,
}

impl Roi {
    /// MediaPipe's region for a detection: centred on the box, `scale` times the box's larger
    /// side, and turned by the angle of the line from the right eye to the left eye so that
    /// the eyes are level in the crop.
    pub fn from_detection(d: &Detection, scale: f32) -> Roi {
        let [rx, ry] = d.keypoint(Keypoint::RightEye);
        let [lx, ly] = d.keypoint(Keypoint::LeftEye);
        let (cx, cy) = d.center();
        Roi {
            center: [cx, cy],
            size: scale * d.width.max(d.height),
            rotation: (ly - ry).atan2(lx - rx),
        }
    }

    /// MediaPipe's region for the next frame while tracking: centred on the axis-aligned box of
    /// the mesh's points, `scale` times its larger side, turned by the angle of the line from
    /// the right eye's outer corner (point 33) to the left eye's (point 263).
    pub fn from_mesh(m: &FaceMesh, scale: f32) -> Roi {
        let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
        for p in &m.points {
            x0 = x0.min(p[0]);
            y0 = y0.min(p[1]);
            x1 = x1.max(p[0]);
            y1 = y1.max(p[1]);
        }
        let (r, l) = (m.points[33], m.points[263]);
        Roi {
            center: [0.5 * (x0 + x1), 0.5 * (y0 + y1)],
            size: scale * (x1 - x0).max(y1 - y0),
            rotation: (l[1] - r[1]).atan2(l[0] - r[0]),
        }
    }

    /// The frame point of the region point `(u, v)`, in units of the side from the centre.
    pub fn frame_point(&self, u: f32, v: f32) -> [f32; 2] {
        let (s, c) = self.rotation.sin_cos();
        [
            self.center[0] + self.size * (c * u - s * v),
            self.center[1] + self.size * (s * u + c * v),
        ]
    }
}

/// The face mesh of one face.
#[derive(Clone, Debug, PartialEq)]
pub struct FaceMesh {
    /// [`MESH_POINTS`] points `[x, y, z]` in MediaPipe's mesh order: x and y in frame pixels
    /// (pixel centres at integer coordinates); z the model's relative depth, scaled to frame
    /// pixels like x (smaller is nearer the camera; its origin is arbitrary, about the face's
    /// centre of mass).
    pub points: Vec<[f32; 3]>,
    /// Face presence, the sigmoid of the model's logit, in (0, 1): low when the region holds no
    /// face (MediaPipe drops a tracked face below 0.5).
    pub presence: f32,
    /// The model's logit behind [`FaceMesh::presence`], to compare meshes whose presence
    /// rounds to 1 in f32 (a logit over about 17).
    pub presence_logit: f32,
    /// The region the model looked at.
    pub roi: Roi,
}

impl FaceMesh {
    /// Points 17..=67 of the 68-point scheme, `[x, y]` in frame pixels, from
    /// [`MESH_FOR_IBUG68`] (element `i` is point `17 + i`).
    pub fn ibug68_inner(&self) -> [[f32; 2]; 51] {
        let mut out = [[0f32; 2]; 51];
        for (o, &(_, m)) in out.iter_mut().zip(MESH_FOR_IBUG68.iter()) {
            *o = [self.points[m][0], self.points[m][1]];
        }
        out
    }
}

/// The loaded networks and their working buffers.
pub struct Frontend {
    cfg: FrontendConfig,
    detector: detector::Detector,
    landmarks: landmarks::LandmarkModel,
    /// The full-range detector of [`Frontend::detect_any_size`], loaded on its first use.
    full_range: Option<detector::Detector>,
    /// A tile of the frame, for [`Frontend::detect_any_size`].
    tile: Frame,
    /// Detections of a tile or crop, for [`Frontend::detect_any_size`].
    found: Vec<Detection>,
}

impl std::fmt::Debug for Frontend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Frontend")
            .field("cfg", &self.cfg)
            .finish_non_exhaustive()
    }
}

impl Frontend {
    /// Loads the embedded short-range detector and the landmark model, with the default
    /// settings.
    pub fn new() -> Result<Frontend, FrontendError> {
        Frontend::with_config(FrontendConfig::default())
    }

    /// Loads the embedded models that `cfg` names (checked first).
    pub fn with_config(cfg: FrontendConfig) -> Result<Frontend, FrontendError> {
        cfg.validate()?;
        Ok(Frontend {
            detector: detector::Detector::new(cfg.detector)?,
            landmarks: landmarks::LandmarkModel::new()?,
            full_range: None,
            tile: Frame::empty(),
            found: Vec::new(),
            cfg,
        })
    }

    /// The settings in use.
    pub fn config(&self) -> &FrontendConfig {
        &self.cfg
    }

    /// The faces in `frame`, best score first; `out` is cleared first. A frame with a zero side
    /// has none.
    pub fn detect(&mut self, frame: &Frame, out: &mut Vec<Detection>) -> Result<(), FrontendError> {
        out.clear();
        check_frame(frame)?;
        if frame.width == 0 || frame.height == 0 {
            return Ok(());
        }
        self.detector.detect(frame, &self.cfg, out)
    }

    /// The faces in `frame` whatever their size in it, best score first (for a single picture,
    /// where a face may be a small part of a large frame): [`Frontend::detect`]; where that
    /// finds none, the full-range detector on the whole frame; where that finds none either,
    /// the full-range detector on overlapping square tiles of [`TILE_FRACTION`] of the frame's
    /// shorter side (half a tile apart), their faces merged by non-maximum suppression; each
    /// face found by the full-range detector is then looked at again (`refine`). The
    /// full-range detector sees its 192x192 input at about 9 px for the smallest face it
    /// finds, so a whole 1920 px frame holds faces from about 90 px wide, its tiles from about
    /// 30 px.
    pub fn detect_any_size(
        &mut self,
        frame: &Frame,
        out: &mut Vec<Detection>,
    ) -> Result<(), FrontendError> {
        self.detect(frame, out)?;
        if !out.is_empty() {
            return Ok(());
        }
        self.detect_small(frame, out)
    }

    /// The second half of [`Frontend::detect_any_size`]: the faces too small in `frame` for
    /// [`Frontend::detect`] (`out` is cleared first).
    pub fn detect_small(
        &mut self,
        frame: &Frame,
        out: &mut Vec<Detection>,
    ) -> Result<(), FrontendError> {
        out.clear();
        check_frame(frame)?;
        if frame.width == 0 || frame.height == 0 {
            return Ok(());
        }
        let full = match &mut self.full_range {
            Some(d) => d,
            None => self
                .full_range
                .insert(detector::Detector::new(DetectorModel::FullRange)?),
        };
        full.detect(frame, &self.cfg, out)?;
        let short_side = frame.width.min(frame.height);
        let side = (TILE_FRACTION * short_side as f32).round() as u32;
        if out.is_empty() && side >= MIN_TILE_PX {
            self.detect_tiles(frame, side, out)?;
            // A face on two overlapping tiles is found twice: the better of the two is kept.
            out.sort_by(|a, b| b.score.total_cmp(&a.score));
            let kept = &mut self.found;
            kept.clear();
            for d in out.drain(..) {
                if kept.iter().all(|k| box_iou(k, &d) <= self.cfg.nms_iou) {
                    kept.push(d);
                }
            }
            std::mem::swap(out, kept);
        }
        for d in out.iter_mut() {
            self.refine(frame, d)?;
        }
        Ok(())
    }

    /// A face found small in the detector's input has keypoints too coarse to turn the landmark
    /// model's crop by (20-50 degrees off the eyes' line): the short-range detector, run again
    /// on a square of [`REFINE_CROP`] times the box's larger side around it (where the face
    /// fills a good part of its input), gives the box and keypoints instead, if it finds a
    /// face whose centre lies in the first box.
    fn refine(&mut self, frame: &Frame, d: &mut Detection) -> Result<(), FrontendError> {
        let short_side = frame.width.min(frame.height);
        let side = ((REFINE_CROP * d.width.max(d.height)).ceil() as u32).min(short_side);
        if side < 2 {
            return Ok(());
        }
        let (cx, cy) = d.center();
        let start = |c: f32, limit: u32| {
            ((c - 0.5 * side as f32).round().max(0.0) as u32).min(limit - side)
        };
        let (x0, y0) = (start(cx, frame.width), start(cy, frame.height));
        crop(frame, x0, y0, side, &mut self.tile);
        self.found.clear();
        self.detector
            .detect(&self.tile, &self.cfg, &mut self.found)?;
        let (dx, dy) = (x0 as f32, y0 as f32);
        if let Some(best) = self.found.iter().copied().find(|b| {
            let (bx, by) = b.center();
            d.contains(bx + dx, by + dy)
        }) {
            *d = Detection {
                x: best.x + dx,
                y: best.y + dy,
                keypoints: best.keypoints.map(|[x, y]| [x + dx, y + dy]),
                ..best
            };
        }
        Ok(())
    }

    /// The full-range detector's faces on square tiles of side `side`, half a tile apart,
    /// appended to `out` in frame pixels.
    fn detect_tiles(
        &mut self,
        frame: &Frame,
        side: u32,
        out: &mut Vec<Detection>,
    ) -> Result<(), FrontendError> {
        let Some(full) = self.full_range.as_mut() else {
            return Ok(());
        };
        let step = side / 2;
        let starts = |extent: u32| {
            let last = extent - side;
            let n = last.div_ceil(step);
            (0..=n).map(move |k| (k * step).min(last))
        };
        for y0 in starts(frame.height) {
            for x0 in starts(frame.width) {
                crop(frame, x0, y0, side, &mut self.tile);
                self.found.clear();
                full.detect(&self.tile, &self.cfg, &mut self.found)?;
                for mut d in self.found.drain(..) {
                    d.x += x0 as f32;
                    d.y += y0 as f32;
                    for k in &mut d.keypoints {
                        k[0] += x0 as f32;
                        k[1] += y0 as f32;
                    }
                    out.push(d);
                }
            }
        }
        Ok(())
    }

    /// The face mesh in the region `roi` of `frame`.
    pub fn landmarks(&mut self, frame: &Frame, roi: &Roi) -> Result<FaceMesh, FrontendError> {
        check_frame(frame)?;
        if frame.width == 0 || frame.height == 0 || !(roi.size > 0.0 && roi.size.is_finite()) {
            return Err(FrontendError::InvalidConfig(format!(
                "no landmarks in a {}x{} frame for a region of side {}",
                frame.width, frame.height, roi.size
            )));
        }
        self.landmarks.run(frame, roi)
    }

    /// [`Frontend::landmarks`] in the region of detection `d` ([`Roi::from_detection`] with
    /// [`FrontendConfig::crop_scale`]).
    pub fn landmarks_for(
        &mut self,
        frame: &Frame,
        d: &Detection,
    ) -> Result<FaceMesh, FrontendError> {
        let roi = Roi::from_detection(d, self.cfg.crop_scale);
        self.landmarks(frame, &roi)
    }

    /// [`Frontend::landmarks_for`]; where the mesh's own region ([`Roi::from_mesh`]) is
    /// turned from the detection's by more than [`UNSETTLED_TURN_RAD`], again from each mesh's
    /// own region until it turns by less than [`SETTLED_TURN_RAD`] (at most
    /// [`SETTLE_PASSES`] more passes). For a single picture, where no earlier frame's mesh
    /// places the region: the detector's eye keypoints on a face small in its input can be
    /// 20-40 degrees off the eyes' line, and the mesh of a crop turned that far is turned with
    /// it, though less. (A region that agrees is kept: the mesh from the detection's region
    /// fits the model better than one from the mesh's tighter region.)
    ///
    /// The detection's region is also looked at turned half a turn, and settled the same way:
    /// on a face turned more than about 120 degrees the detector can take the mouth's side for
    /// the eyes' side, and its region then shows the face upside down, where the mesh still
    /// finds a face, less surely. The turned one's mesh is kept where it settles more than a
    /// quarter turn from the other's and the model is surer of it (a higher presence logit);
    /// on an upright face it settles back onto the first or stays far less sure.
    pub fn landmarks_settled(
        &mut self,
        frame: &Frame,
        d: &Detection,
    ) -> Result<FaceMesh, FrontendError> {
        let roi = Roi::from_detection(d, self.cfg.crop_scale);
        let mesh = self.settle(frame, roi)?;
        self.or_turned(frame, roi, mesh)
    }

    /// [`Frontend::landmarks_for`], or the mesh of its region turned half a turn where that
    /// one shows the face the right way up (as in [`Frontend::landmarks_settled`]): the
    /// tracker's start from a detection, whose region the tracking then settles frame by
    /// frame.
    pub fn landmarks_either_way(
        &mut self,
        frame: &Frame,
        d: &Detection,
    ) -> Result<FaceMesh, FrontendError> {
        let mesh = self.landmarks_for(frame, d)?;
        let roi = mesh.roi;
        self.or_turned(frame, roi, mesh)
    }

    /// `mesh` (the mesh of `roi`), or the settled mesh of `roi` turned half a turn where that
    /// settles more than a quarter turn from `mesh`'s region with a higher presence logit.
    /// A mesh of at least [`SURE_LOGIT`] is kept without looking.
    fn or_turned(
        &mut self,
        frame: &Frame,
        roi: Roi,
        mesh: FaceMesh,
    ) -> Result<FaceMesh, FrontendError> {
        if mesh.presence_logit >= SURE_LOGIT {
            return Ok(mesh);
        }
        let turned = Roi {
            rotation: roi.rotation + std::f32::consts::PI,
            ..roi
        };
        let other = self.settle(frame, turned)?;
        let apart = turn_between(mesh.roi.rotation, other.roi.rotation);
        Ok(
            if apart > std::f32::consts::FRAC_PI_2 && other.presence_logit > mesh.presence_logit {
                other
            } else {
                mesh
            },
        )
    }

    /// The mesh of `roi`, then again from each mesh's own region while that turns (see
    /// [`Frontend::landmarks_settled`]).
    fn settle(&mut self, frame: &Frame, roi: Roi) -> Result<FaceMesh, FrontendError> {
        let mut mesh = self.landmarks(frame, &roi)?;
        let mut limit = UNSETTLED_TURN_RAD;
        for _ in 0..SETTLE_PASSES {
            let roi = Roi::from_mesh(&mesh, self.cfg.crop_scale);
            if turn_between(mesh.roi.rotation, roi.rotation) < limit {
                break;
            }
            mesh = self.landmarks(frame, &roi)?;
            limit = SETTLED_TURN_RAD;
        }
        Ok(mesh)
    }
}

/// The angle between two rotations (radians), in [0, pi].
fn turn_between(a: f32, b: f32) -> f32 {
    let t = (b - a).rem_euclid(std::f32::consts::TAU);
    t.min(std::f32::consts::TAU - t)
}

/// A landmark mesh whose presence logit reaches this is taken to show its face the right way
/// up, and the region turned half a turn is not looked at (it costs the tracker's start a
/// frame): upright faces scored 26-31 on the shared clips, renders and London photos tried,
/// upside-down crops of faces 9-14, regions without a face under 7. Below it the two regions
/// are compared, so the value only decides when the second look is spared.
pub const SURE_LOGIT: f32 = 20.0;

/// The side of the square that [`Frontend::detect_any_size`] looks at again around a face
/// found by the full-range detector, over the face box's larger side.
pub const REFINE_CROP: f32 = 2.5;
/// The side of [`Frontend::detect_any_size`]'s tiles, over the frame's shorter side.
pub const TILE_FRACTION: f32 = 2.0 / 3.0;
/// Frames whose tiles would be smaller than this (in pixels) are not tiled: the whole frame
/// already shows its faces to the detector at a size it finds.
pub const MIN_TILE_PX: u32 = 384;

/// The square `side` x `side` region of `frame` at `(x0, y0)` (inside the frame), into `out`.
fn crop(frame: &Frame, x0: u32, y0: u32, side: u32, out: &mut Frame) {
    out.width = side;
    out.height = side;
    out.seq = frame.seq;
    out.rgb.clear();
    let w = frame.width as usize;
    for row in y0..y0 + side {
        let start = 3 * (row as usize * w + x0 as usize);
        out.rgb
            .extend_from_slice(&frame.rgb[start..start + 3 * side as usize]);
    }
}

/// Intersection over union of two detections' boxes.
fn box_iou(a: &Detection, b: &Detection) -> f32 {
    let iw = ((a.x + a.width).min(b.x + b.width) - a.x.max(b.x)).max(0.0);
    let ih = ((a.y + a.height).min(b.y + b.height) - a.y.max(b.y)).max(0.0);
    let inter = iw * ih;
    let union = a.width * a.height + b.width * b.height - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// Passes of the landmark model from its own mesh's region after the first, at most, in
/// [`Frontend::landmarks_settled`].
pub const SETTLE_PASSES: usize = 4;
/// The region holds still when it turns by less than this (radians) between passes.
pub const SETTLED_TURN_RAD: f32 = 0.02;
/// A mesh whose own region is turned from the detection's by more than this (radians) is
/// passed again, in [`Frontend::landmarks_settled`].
pub const UNSETTLED_TURN_RAD: f32 = 0.1;

// A pipeline stage owns a Frontend on its own thread: keep it Send (checked at compile time).
const _: fn() = || {
    fn send<T: Send>() {}
    send::<Frontend>();
};

fn check_frame(frame: &Frame) -> Result<(), FrontendError> {
    let expected = (frame.width as usize)
        .checked_mul(frame.height as usize)
        .and_then(|n| n.checked_mul(3));
    if expected != Some(frame.rgb.len()) {
        return Err(FrontendError::FrameBuffer {
            seq: frame.seq,
            width: frame.width,
            height: frame.height,
            expected: expected.unwrap_or(usize::MAX),
            got: frame.rgb.len(),
        });
    }
    Ok(())
}

/// The logistic function, `1 / (1 + exp(-x))`.
pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}
