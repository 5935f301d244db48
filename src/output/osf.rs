//! OpenSeeFace's per-face UDP packet, so that programs that read OpenSeeFace (VSeeFace, VTube
//! Studio's OpenSeeFace import, vpuppr, ...) can read us.
//!
//! One face is [`OSF_PACKET_BYTES`] bytes, little-endian, with no header; several faces of one
//! frame go out as their blocks one after another in one datagram (receivers split a datagram
//! into blocks of that size and drop one whose length is not a multiple of it). A frame with no
//! face sends nothing. The fields, in order (the OpenSeeFace facts behind each, and how each
//! comes from our model, are in `docs/interop-osf.md`):
//!
//! | bytes | field |
//! |---|---|
//! | f64 | time, Unix seconds |
//! | i32 | face id |
//! | 2 f32 | camera width, height (pixels) |
//! | 2 f32 | the subject's right, then left eye openness in [0, 1] (1 open) |
//! | u8 | success: 1 when the pose and 3D points can be used |
//! | f32 | the 3D fit's error (OpenSeeFace: a reprojection error in pixels) |
//! | 4 f32 | quaternion x, y, z, w of OpenSeeFace's rotation, transposed (see [`osf_quaternion`]) |
//! | 3 f32 | Euler angles of that rotation, degrees (see [`osf_euler_deg`]) |
//! | 3 f32 | the nose tip in OpenSeeFace's camera frame, its model units (see [`osf_rotation`]) |
//! | 68 f32 | confidence of each point in [0, 1] |
//! | 68 x 2 f32 | the points in pixels, image x then image y: OpenSeeFace's 66 ([`OSF_FROM_IBUG`]), then the right and left pupil |
//! | 70 x 3 f32 | the points in the head's frame (x toward the subject's right, y down, z into the head), nose tip at 0, then pupils and eyeball centres (right, left) |
//! | 14 f32 | the features of [`OSF_FEATURE_NAMES`], each in [-1, 1], 0 at rest |

use super::record::FrameRecord;
use crate::model::FaceModel;
use crate::model::params::gaze_rotation;
use glam::{Vec2, Vec3};

/// Bytes of one face's packet.
pub const OSF_PACKET_BYTES: usize = 8
    + 4
    + 2 * 4
    + 2 * 4
    + 1
    + 4
    + 4 * 4
    + 3 * 4
    + 3 * 4
    + OSF_POINTS * 4
    + OSF_POINTS * 2 * 4
    + OSF_POINTS_3D * 3 * 4
    + OSF_FEATURE_NAMES.len() * 4;
const _: () = assert!(OSF_PACKET_BYTES == 1785);

/// OpenSeeFace's 2D points: its 66 landmarks, then the right and left pupil.
pub const OSF_POINTS: usize = 68;
/// OpenSeeFace's 3D points: [`OSF_POINTS`], then the right and left eyeball centre.
pub const OSF_POINTS_3D: usize = 70;

/// The features, in packet order (`_l`/`_r`: the subject's left/right).
pub const OSF_FEATURE_NAMES: [&str; 14] = [
    "eye_l",
    "eye_r",
    "eyebrow_steepness_l",
    "eyebrow_updown_l",
    "eyebrow_quirk_l",
    "eyebrow_steepness_r",
    "eyebrow_updown_r",
    "eyebrow_quirk_r",
    "mouth_corner_updown_l",
    "mouth_corner_inout_l",
    "mouth_corner_updown_r",
    "mouth_corner_inout_r",
    "mouth_open",
    "mouth_wide",
];

/// For each of OpenSeeFace's 66 landmarks, the iBUG-68 landmark it is. They agree up to the
/// eyes (0-47); OpenSeeFace has no inner mouth corners (iBUG 60, 64) and orders the mouth as the
/// upper outer lip without corners (48-52, the subject's right to left), the lower outer lip
/// (53-57, left to right), the right corner (58), the inner upper lip (59-61), the left corner
/// (62) and the inner lower lip (63-65).
pub const OSF_FROM_IBUG: [usize; 66] = [
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25,
    26, 27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47, 49, 50,
    51, 52, 53, 55, 56, 57, 58, 59, 48, 61, 62, 63, 54, 65, 66, 67,
];

/// The distance between the outer eye corners (landmarks 36 and 45) of OpenSeeFace's rigid face
/// model, in its units: with our mean face's distance it sets the centimetres per unit.
pub const OSF_EYE_CORNER_SPAN_UNITS: f32 = 0.631_810_4;

/// The fit error sent for a tracked face of zero confidence: OpenSeeFace's Unity receiver drops
/// packets whose error exceeds its `maxFit3DError`, 100 by default.
pub const OSF_ERROR_AT_NO_CONFIDENCE: f32 = 100.0;
/// The fit error OpenSeeFace sends when its 3D fit failed (with success 0).
pub const OSF_ERROR_FAILED: f32 = 99999.0;
/// The confidence of a landmark hidden from the camera, relative to a visible one's.
pub const HIDDEN_LANDMARK_CONFIDENCE: f32 = 0.25;

/// Per feature, how far from its rest value (relative to it) the model's most extreme expression
/// must take it for that side of its range to count: OpenSeeFace's thresholds for leaving its
/// running median before it sets a minimum or maximum. They also keep a feature from taking its
/// range from another feature's expression (raising one inner brow lifts the top of the nose
/// bridge a little, which lowers the other brow's height).
const FEATURE_THRESHOLDS: [f32; 14] = [
    0.15, 0.15, 0.05, 0.15, 0.05, 0.05, 0.15, 0.05, 0.15, 0.02, 0.15, 0.02, 0.15, 0.02,
];

/// Expressions not used to find the features' ranges: `mouthClose` alone pushes the lips
/// through each other (it is made to be used with `jawOpen`).
const NOT_PROBED: [&str; 1] = ["mouthClose"];

#[derive(Debug, thiserror::Error)]
pub enum OsfError {
    #[error("the model has {0} landmarks; the OpenSeeFace packet needs the 68 iBUG landmarks")]
    ModelLandmarks(usize),
    #[error("the model's {0} refers to a vertex or triangle it does not have")]
    ModelIndex(&'static str),
    #[error("the record has a pose but no {0}")]
    Missing(&'static str),
    #[error("the record's {field} has {got} entries where {want} were expected")]
    Length {
        field: &'static str,
        got: usize,
        want: usize,
    },
    #[error("the record has no weight for the model's expression {0}")]
    Expression(String),
    #[error("the record's {0} is not finite")]
    NonFinite(&'static str),
    #[error("the record's pose rotation is not a rotation (determinant {0})")]
    NotARotation(f32),
    #[error("the record's camera ({width}x{height}, focal {fx} x {fy} px) cannot project")]
    Camera {
        width: u32,
        height: u32,
        fx: f32,
        fy: f32,
    },
    #[error("the face is at or behind the camera's plane")]
    BehindCamera,
}

/// Where a feature's value lies relative to the face at rest (OpenSeeFace maps its running
/// median to 0, its minimum to -1 and its maximum to 1).
#[derive(Clone, Copy, Debug, Default)]
struct FeatureRange {
    rest: f32,
    /// The smallest value of any probed expression, when far enough below `rest`.
    min: Option<f32>,
    max: Option<f32>,
}

impl FeatureRange {
    fn normalise(&self, raw: f32) -> f32 {
        let v = if raw < self.rest {
            self.min
                .map_or(0.0, |m| -(self.rest - raw) / (self.rest - m))
        } else {
            self.max
                .map_or(0.0, |m| (raw - self.rest) / (m - self.rest))
        };
        if v.is_finite() {
            v.clamp(-1.0, 1.0)
        } else {
            0.0
        }
    }
}

/// One eyeball's centre and front point (the pupil at rest), as a mean plus modes, model cm.
#[derive(Clone, Debug)]
struct EyeBasis {
    centre_mean: Vec3,
    centre_identity: Vec<Vec3>,
    centre_expression: Vec<Vec3>,
    front_mean: Vec3,
    front_identity: Vec<Vec3>,
    front_expression: Vec<Vec3>,
}

/// Turns [`FrameRecord`]s into OpenSeeFace packets. Owns the model's landmark and eye modes and
/// scratch buffers: after the first frame of a person no call allocates.
#[derive(Clone, Debug)]
pub struct OsfEncoder {
    time_origin_unix_s: f64,
    cm_per_unit: f32,
    expression_names: Vec<String>,
    /// The mean face's landmarks, model cm, iBUG order.
    lm_mean: Vec<Vec3>,
    /// `lm_identity[k * 68 + i]`: landmark `i` of identity mode `k`, model cm.
    lm_identity: Vec<Vec3>,
    /// `lm_expression[j * 68 + i]`: landmark `i` of expression `j`, model cm.
    lm_expression: Vec<Vec3>,
    /// `[left, right]` (the subject's), as the model orders its eyes.
    eyes: [EyeBasis; 2],
    /// Expressions whose extremes set the features' ranges.
    probes: Vec<usize>,
    // The person (identity) the caches below hold.
    identity: Vec<f32>,
    have_person: bool,
    lm_person: Vec<Vec3>,
    eye_centre_person: [Vec3; 2],
    eye_front_person: [Vec3; 2],
    ranges: [FeatureRange; 14],
    // Per-frame scratch.
    expression: Vec<f32>,
    lm: Vec<Vec3>,
    probe: Vec<Vec3>,
}

/// The values of one face's packet, in packet order.
struct Packet {
    time: f64,
    id: i32,
    size: [f32; 2],
    eye_open_right_left: [f32; 2],
    success: bool,
    error: f32,
    quaternion: [f32; 4],
    euler_deg: [f32; 3],
    translation: [f32; 3],
    confidence: [f32; OSF_POINTS],
    points_xy: [[f32; 2]; OSF_POINTS],
    points_3d: [[f32; 3]; OSF_POINTS_3D],
    features: [f32; 14],
}

impl OsfEncoder {
    /// An encoder for records of `model`'s faces; packet times count from now (see
    /// [`OsfEncoder::set_time_origin`]).
    pub fn new(model: &FaceModel) -> Result<OsfEncoder, OsfError> {
        const N: usize = crate::model::N_LANDMARKS;
        if model.landmarks.len() != N {
            return Err(OsfError::ModelLandmarks(model.landmarks.len()));
        }
        // A landmark as a weighted sum of its triangle's corners, of the mean or of one mode.
        let corners = |tri: u32| -> Result<[usize; 3], OsfError> {
            let t = model
                .triangles
                .get(tri as usize)
                .ok_or(OsfError::ModelIndex("landmarks"))?;
            let t = t.map(usize::from);
            if t.iter().any(|&v| v >= model.mean.len()) {
                return Err(OsfError::ModelIndex("triangles"));
            }
            Ok(t)
        };
        let mut lm_corners = Vec::with_capacity(N);
        for l in &model.landmarks {
            lm_corners.push((corners(l.triangle)?, l.bary));
        }
        // The eyeballs turn with the gaze; a landmark on one would need that rotation too.
        let on_eye = |v: usize| {
            model
                .eyes
                .iter()
                .any(|e| (e.first as usize..(e.first + e.count) as usize).contains(&v))
        };
        if lm_corners.iter().any(|(c, _)| c.iter().any(|&v| on_eye(v))) {
            return Err(OsfError::ModelIndex("landmarks (one lies on an eyeball)"));
        }
        let of = |field: &[Vec3]| -> Vec<Vec3> {
            lm_corners
                .iter()
                .map(|(c, b)| {
                    let at = |k: usize| field.get(c[k]).copied().unwrap_or(Vec3::ZERO);
                    at(0) * b[0] + at(1) * b[1] + at(2) * b[2]
                })
                .collect()
        };
        let lm_mean = of(&model.mean);
        let lm_identity: Vec<Vec3> = model.identity.iter().flat_map(|m| of(m)).collect();
        let lm_expression: Vec<Vec3> = model.expression.iter().flat_map(|m| of(m)).collect();

        let eye = |e: usize| -> Result<EyeBasis, OsfError> {
            let eye = &model.eyes[e];
            let range = eye.first as usize..(eye.first + eye.count) as usize;
            if range.is_empty() || range.end > model.mean.len() {
                return Err(OsfError::ModelIndex("eyes"));
            }
            // The pupil at rest: the centre of the eyeball's iris vertices (else its most
            // forward vertex; model +z is out of the face). The mesh is coarse, so a single
            // vertex can sit a millimetre or two off the eye's axis.
            let mut iris: Vec<usize> = model
                .triangles
                .iter()
                .zip(&model.tri_material)
                .filter(|(_, m)| **m == crate::model::Material::Iris)
                .flat_map(|(t, _)| t.map(usize::from))
                .filter(|v| range.contains(v))
                .collect();
            iris.sort_unstable();
            iris.dedup();
            if iris.is_empty() {
                let front = range
                    .clone()
                    .max_by(|&a, &b| model.mean[a].z.total_cmp(&model.mean[b].z))
                    .ok_or(OsfError::ModelIndex("eyes"))?;
                iris.push(front);
            }
            let n = iris.len() as f32;
            let average = |field: &[Vec3]| -> Vec3 {
                iris.iter()
                    .map(|&v| field.get(v).copied().unwrap_or(Vec3::ZERO))
                    .sum::<Vec3>()
                    / n
            };
            Ok(EyeBasis {
                centre_mean: eye.centre_mean,
                centre_identity: eye.centre_identity.clone(),
                centre_expression: eye.centre_expression.clone(),
                front_mean: average(&model.mean),
                front_identity: model.identity.iter().map(|m| average(m)).collect(),
                front_expression: model.expression.iter().map(|m| average(m)).collect(),
            })
        };
        let eyes = [eye(0)?, eye(1)?];

        let span_cm = lm_mean[36].distance(lm_mean[45]);
        if !(span_cm.is_finite() && span_cm > 0.0) {
            return Err(OsfError::ModelIndex("landmarks (eye corners coincide)"));
        }
        let probes = model
            .expression_names
            .iter()
            .enumerate()
            .filter(|(j, n)| *j < model.expression.len() && !NOT_PROBED.contains(&n.as_str()))
            .map(|(j, _)| j)
            .collect();
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        Ok(OsfEncoder {
            time_origin_unix_s: now,
            cm_per_unit: span_cm / OSF_EYE_CORNER_SPAN_UNITS,
            expression_names: model.expression_names.clone(),
            lm_mean,
            lm_identity,
            lm_expression,
            eyes,
            probes,
            identity: vec![0.0; model.identity.len()],
            have_person: false,
            lm_person: vec![Vec3::ZERO; N],
            eye_centre_person: [Vec3::ZERO; 2],
            eye_front_person: [Vec3::ZERO; 2],
            ranges: [FeatureRange::default(); 14],
            expression: vec![0.0; model.expression.len()],
            lm: vec![Vec3::ZERO; N],
            probe: vec![Vec3::ZERO; N],
        })
    }

    /// Sets the Unix time (seconds) of stream time 0: a packet's time is this plus the record's
    /// `t` (OpenSeeFace sends the wall-clock time it read the frame at).
    pub fn set_time_origin(&mut self, unix_s: f64) {
        self.time_origin_unix_s = unix_s;
    }

    /// The Unix time of stream time 0.
    pub fn time_origin(&self) -> f64 {
        self.time_origin_unix_s
    }

    /// Centimetres per unit of OpenSeeFace's face model: its translation and 3D points are in
    /// those units, sized so that our mean face's outer eye corners are as far apart as its.
    pub fn cm_per_unit(&self) -> f32 {
        self.cm_per_unit
    }

    /// Writes the packet of the face in `rec` into `out`, as face `face_id`. `Ok(false)`: the
    /// record has no face (no pose), `out` is left as it was and nothing is to be sent (as
    /// OpenSeeFace sends nothing for a frame without a face). A face whose record is not in the
    /// tracking state (acquiring, lost) goes out with success 0 and the pose fields zeroed, as
    /// OpenSeeFace sends a face whose 3D fit failed.
    pub fn encode(
        &mut self,
        rec: &FrameRecord,
        face_id: i32,
        out: &mut [u8; OSF_PACKET_BYTES],
    ) -> Result<bool, OsfError> {
        let Some(pose) = rec.pose.as_ref() else {
            return Ok(false);
        };
        let p = self.packet(rec, pose, face_id)?;
        write(&p, out);
        Ok(true)
    }

    fn packet(
        &mut self,
        rec: &FrameRecord,
        pose: &super::record::PoseRecord,
        face_id: i32,
    ) -> Result<Packet, OsfError> {
        let cam = &rec.camera;
        let cam_ok = cam.width > 0
            && cam.height > 0
            && [cam.fx, cam.fy, cam.cx, cam.cy]
                .iter()
                .all(|v| v.is_finite())
            && cam.fx > 0.0
            && cam.fy > 0.0;
        if !cam_ok {
            return Err(OsfError::Camera {
                width: cam.width,
                height: cam.height,
                fx: cam.fx,
                fy: cam.fy,
            });
        }
        let lm_px = rec
            .landmarks68_px
            .as_deref()
            .ok_or(OsfError::Missing("landmarks68_px"))?;
        check_len("landmarks68_px", lm_px.len(), self.lm.len())?;
        if lm_px.iter().flatten().any(|v| !v.is_finite()) {
            return Err(OsfError::NonFinite("landmarks68_px"));
        }
        if let Some(v) = &rec.landmarks68_visible {
            check_len("landmarks68_visible", v.len(), self.lm.len())?;
        }
        if pose
            .r
            .iter()
            .flatten()
            .chain(&pose.t_cm)
            .any(|v| !v.is_finite())
        {
            return Err(OsfError::NonFinite("pose"));
        }
        let rot = pose.rotation();
        let det = rot.determinant();
        if (det - 1.0).abs() > 0.01 {
            return Err(OsfError::NotARotation(det));
        }
        let t_cm = Vec3::from_array(pose.t_cm);
        let gaze = rec.gaze_deg.as_ref().ok_or(OsfError::Missing("gaze_deg"))?;
        let gaze = [gaze.left, gaze.right];
        if gaze.iter().flatten().any(|v| !v.is_finite()) {
            return Err(OsfError::NonFinite("gaze_deg"));
        }
        self.read_person(rec)?;
        self.read_expression(rec)?;

        // This frame's landmarks and eyes in model cm.
        self.lm.copy_from_slice(&self.lm_person);
        let mut eye_centre = self.eye_centre_person;
        let mut eye_front = self.eye_front_person;
        for (j, &w) in self.expression.iter().enumerate() {
            if w == 0.0 {
                continue;
            }
            let mode = &self.lm_expression[j * self.lm.len()..(j + 1) * self.lm.len()];
            for (l, d) in self.lm.iter_mut().zip(mode) {
                *l += *d * w;
            }
            for e in 0..2 {
                let b = &self.eyes[e];
                eye_centre[e] += b.centre_expression.get(j).copied().unwrap_or(Vec3::ZERO) * w;
                eye_front[e] += b.front_expression.get(j).copied().unwrap_or(Vec3::ZERO) * w;
            }
        }
        // The pupils, turned with the gaze about the eyeball centres as the model turns the eyes.
        let pupil: [Vec3; 2] = std::array::from_fn(|e| {
            eye_centre[e] + gaze_rotation(gaze[e][0], gaze[e][1]) * (eye_front[e] - eye_centre[e])
        });

        let tracked = matches!(
            rec.fit.as_ref().and_then(|f| f.state.as_deref()),
            None | Some("tracking")
        );
        let raw = raw_features(&self.lm);
        let features: [f32; 14] = std::array::from_fn(|k| self.ranges[k].normalise(raw[k]));
        // OpenSeeFace's openness: 1 - the eye feature's closing side, clamped to [0, 1].
        let open = |f: f32| 1.0 - (-f).clamp(0.0, 1.0);
        let eye_open_right_left = if tracked {
            [open(features[1]), open(features[0])]
        } else {
            [1.0, 1.0]
        };

        // Confidences: the fit's (1 for ground truth), less for hidden landmarks.
        let c = rec.fit.as_ref().map_or(1.0, |f| {
            if f.confidence.is_finite() {
                f.confidence.clamp(0.0, 1.0)
            } else {
                0.0
            }
        });
        let visible = |i: usize| {
            rec.landmarks68_visible
                .as_ref()
                .and_then(|v| v.get(i).copied())
                .unwrap_or(true)
        };
        let lm_conf = |i: usize| {
            if visible(i) {
                c
            } else {
                c * HIDDEN_LANDMARK_CONFIDENCE
            }
        };
        let mut confidence = [0.0f32; OSF_POINTS];
        let mut points_xy = [[0.0f32; 2]; OSF_POINTS];
        for (k, &i) in OSF_FROM_IBUG.iter().enumerate() {
            confidence[k] = lm_conf(i);
            points_xy[k] = lm_px[i];
        }
        // Pupils: the right eye (model eye 1) first, as OpenSeeFace's point 66.
        for (k, e) in [(66usize, 1usize), (67, 0)] {
            let corners = if e == 1 { 36..42 } else { 42..48 };
            let eye_conf = corners.clone().map(lm_conf).sum::<f32>() / 6.0;
            confidence[k] = eye_conf * eye_open_right_left[k - 66];
            let p_cam = rot * pupil[e] + t_cm;
            if p_cam.z <= 0.0 || p_cam.z.is_nan() {
                return Err(OsfError::BehindCamera);
            }
            points_xy[k] = [
                cam.fx * p_cam.x / p_cam.z + cam.cx,
                cam.fy * p_cam.y / p_cam.z + cam.cy,
            ];
        }

        let mut p = Packet {
            time: self.time_origin_unix_s + rec.t,
            id: face_id,
            size: [cam.width as f32, cam.height as f32],
            eye_open_right_left,
            success: tracked,
            error: OSF_ERROR_FAILED,
            quaternion: [0.0; 4],
            euler_deg: [0.0; 3],
            translation: [0.0; 3],
            confidence,
            points_xy,
            points_3d: [[0.0; 3]; OSF_POINTS_3D],
            features: [0.0; 14],
        };
        if !tracked {
            return Ok(p);
        }
        p.error = match &rec.fit {
            None => 0.0,
            Some(_) => OSF_ERROR_AT_NO_CONFIDENCE * (1.0 - c),
        };
        let m = osf_rotation(&pose.r);
        p.quaternion = osf_quaternion(&m).map(|v| v as f32);
        p.euler_deg = osf_euler_deg(&m).map(|v| v as f32);
        // OpenSeeFace's translation is its model origin, the nose tip, in its camera frame
        // (image rows, image columns, depth).
        let nose_cam = rot * self.lm[30] + t_cm;
        p.translation = [nose_cam.y, nose_cam.x, nose_cam.z].map(|v| v / self.cm_per_unit);
        // 3D points: our model frame (x to the subject's left, y up, z out of the face) negated
        // is OpenSeeFace's packet frame (x to the subject's right, y down, z into the head).
        let nose = self.lm[30];
        let to_packet = |v: Vec3| ((nose - v) / self.cm_per_unit).to_array();
        for (k, &i) in OSF_FROM_IBUG.iter().enumerate() {
            p.points_3d[k] = to_packet(self.lm[i]);
        }
        p.points_3d[66] = to_packet(pupil[1]);
        p.points_3d[67] = to_packet(pupil[0]);
        p.points_3d[68] = to_packet(eye_centre[1]);
        p.points_3d[69] = to_packet(eye_centre[0]);
        p.features = features;
        Ok(p)
    }

    /// Takes the record's identity; a new one refreshes the person's landmarks, eyes and
    /// feature ranges.
    fn read_person(&mut self, rec: &FrameRecord) -> Result<(), OsfError> {
        let id = rec
            .identity
            .as_deref()
            .ok_or(OsfError::Missing("identity"))?;
        if id.len() > self.identity.len() {
            return Err(OsfError::Length {
                field: "identity",
                got: id.len(),
                want: self.identity.len(),
            });
        }
        if id.iter().any(|v| !v.is_finite()) {
            return Err(OsfError::NonFinite("identity"));
        }
        // Weights past the record's count as zero, as the model evaluates them.
        let same = self.have_person
            && self.identity[..id.len()] == *id
            && self.identity[id.len()..].iter().all(|&w| w == 0.0);
        if same {
            return Ok(());
        }
        self.identity.fill(0.0);
        self.identity[..id.len()].copy_from_slice(id);
        let n = self.lm.len();
        self.lm_person.copy_from_slice(&self.lm_mean);
        self.eye_centre_person = [self.eyes[0].centre_mean, self.eyes[1].centre_mean];
        self.eye_front_person = [self.eyes[0].front_mean, self.eyes[1].front_mean];
        for (k, &w) in self.identity.iter().enumerate() {
            if w == 0.0 {
                continue;
            }
            for (l, d) in self
                .lm_person
                .iter_mut()
                .zip(&self.lm_identity[k * n..(k + 1) * n])
            {
                *l += *d * w;
            }
            for e in 0..2 {
                let b = &self.eyes[e];
                self.eye_centre_person[e] +=
                    b.centre_identity.get(k).copied().unwrap_or(Vec3::ZERO) * w;
                self.eye_front_person[e] +=
                    b.front_identity.get(k).copied().unwrap_or(Vec3::ZERO) * w;
            }
        }
        // The ranges: the face at rest is each feature's 0; the most any single expression
        // moves it below or above that is -1 or 1.
        let rest = raw_features(&self.lm_person);
        let mut lo = rest;
        let mut hi = rest;
        for &j in &self.probes {
            for ((p, l), d) in self
                .probe
                .iter_mut()
                .zip(&self.lm_person)
                .zip(&self.lm_expression[j * n..(j + 1) * n])
            {
                *p = *l + *d;
            }
            let f = raw_features(&self.probe);
            for k in 0..14 {
                if f[k].is_finite() {
                    lo[k] = lo[k].min(f[k]);
                    hi[k] = hi[k].max(f[k]);
                }
            }
        }
        for k in 0..14 {
            // Relative to the rest value's magnitude (OpenSeeFace divides by its median as it
            // is, so that a feature resting below zero, an angle, never gets its low side).
            let scale = rest[k].abs().max(1e-6);
            let far = |extreme: f32| (extreme - rest[k]).abs() / scale > FEATURE_THRESHOLDS[k];
            self.ranges[k] = FeatureRange {
                rest: rest[k],
                min: Some(lo[k]).filter(|&m| far(m)),
                max: Some(hi[k]).filter(|&m| far(m)),
            };
        }
        self.have_person = true;
        Ok(())
    }

    /// The record's expression weights in the model's order.
    fn read_expression(&mut self, rec: &FrameRecord) -> Result<(), OsfError> {
        let ex = rec
            .expression
            .as_ref()
            .ok_or(OsfError::Missing("expression"))?;
        for (w, name) in self.expression.iter_mut().zip(&self.expression_names) {
            let v = *ex
                .get(name.as_str())
                .ok_or_else(|| OsfError::Expression(name.clone()))?;
            if !v.is_finite() {
                return Err(OsfError::NonFinite("expression"));
            }
            *w = v;
        }
        Ok(())
    }
}

fn check_len(field: &'static str, got: usize, want: usize) -> Result<(), OsfError> {
    if got == want {
        Ok(())
    } else {
        Err(OsfError::Length { field, got, want })
    }
}

/// OpenSeeFace's rotation for our `cam_from_model` rotation (rows). OpenSeeFace solves its pose
/// with the image's rows and columns swapped (its points are (row, column)) and a face model
/// whose x points to the subject's right: its rotation maps that model's axes (x to the
/// subject's right, y up, z out of the face) to its camera axes (image down, image right,
/// forward). That is `P R S`, `P` swapping our camera's x and y, `S` negating our model's x. A
/// face turned straight at the camera gives `[[0, -1, 0], [-1, 0, 0], [0, 0, -1]]`. Rows.
pub fn osf_rotation(cam_from_model_rows: &[[f32; 3]; 3]) -> [[f64; 3]; 3] {
    let r = cam_from_model_rows.map(|row| row.map(f64::from));
    [
        [-r[1][0], r[1][1], r[1][2]],
        [-r[0][0], r[0][1], r[0][2]],
        [-r[2][0], r[2][1], r[2][2]],
    ]
}

/// The quaternion `[x, y, z, w]` that OpenSeeFace sends for its rotation `m` (rows): that of
/// `m`'s transpose (the inverse rotation), by the largest of `1 + trace`-like pivots, with
/// OpenSeeFace's choice among them and so its overall sign (which flips where two diagonal
/// entries cross; `q` and `-q` are the same rotation). A face turned straight at the camera gives
/// `[-0.7071, 0.7071, 0, 0]`.
pub fn osf_quaternion(m: &[[f64; 3]; 3]) -> [f64; 4] {
    let (t, q) = if m[2][2] < 0.0 {
        if m[0][0] > m[1][1] {
            let t = 1.0 + m[0][0] - m[1][1] - m[2][2];
            (
                t,
                [t, m[0][1] + m[1][0], m[2][0] + m[0][2], m[1][2] - m[2][1]],
            )
        } else {
            let t = 1.0 - m[0][0] + m[1][1] - m[2][2];
            (
                t,
                [m[0][1] + m[1][0], t, m[1][2] + m[2][1], m[2][0] - m[0][2]],
            )
        }
    } else if m[0][0] < -m[1][1] {
        let t = 1.0 - m[0][0] - m[1][1] + m[2][2];
        (
            t,
            [m[2][0] + m[0][2], m[1][2] + m[2][1], t, m[0][1] - m[1][0]],
        )
    } else {
        let t = 1.0 + m[0][0] + m[1][1] + m[2][2];
        (
            t,
            [m[1][2] - m[2][1], m[2][0] - m[0][2], m[0][1] - m[1][0], t],
        )
    };
    // For a rotation the chosen pivot is at least 1.
    let s = 0.5 / t.max(f64::MIN_POSITIVE).sqrt();
    q.map(|v| v * s)
}

/// The Euler angles `[x, y, z]` in degrees that OpenSeeFace sends for its rotation `m` (rows):
/// OpenCV's `RQDecomp3x3`, `m = Rz(z) Ry(y) Rx(x)` with `y` in [-90, 90] and `x`, `z` in
/// (-180, 180]. A face turned straight at the camera gives `[180, 0, -90]`; with our angles
/// (`crate::model::params`) `x = 180 + pitch` (wrapped), `y = yaw`, `z = roll - 90` while
/// `|yaw| <= 90`. (At exactly zero pitch OpenCV returns the same rotation as
/// `[x - 180, 180 - y, z + 180]`; this returns the form of the poses around it.)
pub fn osf_euler_deg(m: &[[f64; 3]; 3]) -> [f64; 3] {
    let wrap = |a: f64| if a <= -180.0 { a + 360.0 } else { a };
    let x = m[2][1].atan2(m[2][2]).to_degrees();
    let y = (-m[2][0]).clamp(-1.0, 1.0).asin().to_degrees();
    let z = m[1][0].atan2(m[0][0]).to_degrees();
    [wrap(x), y, wrap(z)]
}

/// OpenSeeFace's 14 feature measurements (before its normalisation) of the landmarks `lm`
/// (model cm, iBUG order): its definitions on its 66 points in its face model's x-y plane (x to
/// the subject's right, y up) with the nose tip at the origin; ratios of lengths and angles in
/// degrees, so the units do not matter.
fn raw_features(lm: &[Vec3]) -> [f32; 14] {
    let mut p = [Vec2::ZERO; 66];
    let nose = lm.get(30).copied().unwrap_or(Vec3::ZERO);
    for (k, &i) in OSF_FROM_IBUG.iter().enumerate() {
        let v = lm.get(i).copied().unwrap_or(Vec3::ZERO) - nose;
        p[k] = Vec2::new(-v.x, v.y);
    }
    let mean = |idx: &[usize], f: fn(Vec2) -> f32| {
        idx.iter().map(|&i| f(p[i])).sum::<f32>() / idx.len() as f32
    };
    let x = |v: Vec2| v.x;
    let y = |v: Vec2| v.y;
    let norm_x = 0.5 * ((p[0].x - p[16].x) + (p[1].x - p[15].x));
    let norm_y = ((p[27].y - p[28].y) + (p[28].y - p[29].y) + (p[29].y - p[30].y)) / 3.0;

    // The opening of an eye across its line of corners.
    let eye = |a: usize, b: usize, lids: [usize; 4]| {
        let alpha = line_angle(p[a], p[b]);
        let r = lids.map(|i| turn(p[a], p[i], alpha));
        let f = (0.5 * (r[0].y + r[1].y) - 0.5 * (r[2].y + r[3].y)).abs() / norm_y;
        (alpha, f)
    };
    let (a1, eye_l) = eye(42, 45, [43, 44, 47, 46]);
    let (a2, eye_r) = eye(36, 39, [37, 38, 41, 40]);
    let a3 = line_angle(p[0], p[16]);
    let a4 = line_angle(p[31], p[35]);
    let tilt_deg = (a1 + a2 + a3 + a4).to_degrees() / 4.0;
    // A brow's slope, and how far its middle points stray from its first point once the brow is
    // turned level. (OpenSeeFace takes the largest difference over both coordinates of the
    // middle points against the first point's y; so does this.)
    let brow = |first: usize| {
        let alpha = line_angle(p[first], p[first + 4]);
        let r0 = turn(p[first], p[first], alpha);
        let quirk = (1..4)
            .map(|k| {
                let r = turn(p[first], p[first + k], alpha);
                (r.x - r0.y).abs().max((r.y - r0.y).abs())
            })
            .fold(0.0f32, f32::max)
            / norm_y;
        (alpha.to_degrees(), quirk)
    };
    let (steep_l, quirk_l) = brow(22);
    let (steep_r, quirk_r) = brow(17);
    let updown_l = (0.5 * (p[22].y + p[26].y) - p[27].y) / norm_y;
    let updown_r = (0.5 * (p[17].y + p[21].y) - p[27].y) / norm_y;
    let upper_lip = mean(&[49, 50, 51], y);
    let centre_x = mean(&[50, 60, 27, 30, 64, 55], x);
    [
        eye_l,
        eye_r,
        -steep_l - tilt_deg,
        updown_l,
        quirk_l,
        steep_r - tilt_deg,
        updown_r,
        quirk_r,
        (upper_lip - p[62].y) / norm_y,
        (centre_x - p[62].x).abs() / norm_x,
        (upper_lip - p[58].y) / norm_y,
        (centre_x - p[58].x).abs() / norm_x,
        (mean(&[59, 60, 61], y) - mean(&[63, 64, 65], y)).abs() / norm_y,
        (p[58].x - p[62].x).abs() / norm_x,
    ]
}

/// The inclination (radians) OpenSeeFace gives the line from `a` to `b`: its direction's angle
/// in [0, 360) degrees, folded into (-90, 90) by `180 - angle` and then, below -90,
/// `-(angle + 180)`; for a leftward line this is the mirror of its slope.
fn line_angle(a: Vec2, b: Vec2) -> f32 {
    let d = b - a;
    let mut deg =
        d.y.atan2(d.x)
            .rem_euclid(std::f32::consts::TAU)
            .to_degrees();
    if deg >= 90.0 {
        deg = 180.0 - deg;
    }
    if deg <= -90.0 {
        deg = -(deg + 180.0);
    }
    deg.to_radians()
}

/// `p` turned about `origin` by `-angle` (radians, counter-clockwise positive).
fn turn(origin: Vec2, p: Vec2, angle: f32) -> Vec2 {
    let (s, c) = (-angle).sin_cos();
    let d = p - origin;
    origin + Vec2::new(c * d.x - s * d.y, s * d.x + c * d.y)
}

/// Writes `p` in packet order, little-endian.
fn write(p: &Packet, out: &mut [u8; OSF_PACKET_BYTES]) {
    let mut at = 0usize;
    let mut put = |bytes: &[u8]| {
        if let Some(dst) = out.get_mut(at..at + bytes.len()) {
            dst.copy_from_slice(bytes);
        }
        at += bytes.len();
    };
    put(&p.time.to_le_bytes());
    put(&p.id.to_le_bytes());
    let f32s = |put: &mut dyn FnMut(&[u8]), vs: &[f32]| {
        for v in vs {
            put(&v.to_le_bytes());
        }
    };
    f32s(&mut put, &p.size);
    f32s(&mut put, &p.eye_open_right_left);
    put(&[u8::from(p.success)]);
    f32s(&mut put, &[p.error]);
    f32s(&mut put, &p.quaternion);
    f32s(&mut put, &p.euler_deg);
    f32s(&mut put, &p.translation);
    f32s(&mut put, &p.confidence);
    f32s(&mut put, p.points_xy.as_flattened());
    f32s(&mut put, p.points_3d.as_flattened());
    f32s(&mut put, &p.features);
    debug_assert_eq!(at, OSF_PACKET_BYTES);
}
