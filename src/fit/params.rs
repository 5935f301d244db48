//! The fitter's parameter vector: which groups are free, where they sit, and how a step is applied.
//!
//! Units of the vector: identity and texture weights (unit variance), expression weights ([0, 1]),
//! gaze in degrees (left yaw, left pitch, right yaw, right pitch), rotation as a left increment
//! `R <- exp([w]x) R` in radians about camera axes through the face centre
//! ([`crate::model::FACE_CENTRE`]; turning the head does not shift it), translation in cm, light as azimuth and
//! elevation (radians; see [`light_direction`]), ambient, diffuse, specular, shininess; the
//! camera's colour response as three gains and three offsets (R, G, B).

use crate::model::{FaceModel, FaceParams};
use glam::{Mat3, Vec3};
use std::ops::Range;

/// Which parameter groups a fit or a phase of it moves.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamSet {
    /// Number of leading identity modes left free.
    pub identity: usize,
    /// Expression weights free.
    pub expression: bool,
    /// Gaze (both eyes) free.
    pub gaze: bool,
    /// Rotation and translation free.
    pub pose: bool,
    /// Light direction and the four Phong scalars free.
    pub light: bool,
    /// The camera's per-channel colour gain and offset free ([`crate::model::Light::gain`]).
    pub colour: bool,
    /// Number of leading texture modes left free.
    pub texture: usize,
}

impl ParamSet {
    /// Pose and light only (the first phases of a fit).
    pub fn pose_light() -> ParamSet {
        ParamSet {
            identity: 0,
            expression: false,
            gaze: false,
            pose: true,
            light: true,
            colour: false,
            texture: 0,
        }
    }

    /// The per-frame tracking set: pose, all expressions, gaze and light (identity, texture and
    /// the camera's colour response held).
    pub fn tracking() -> ParamSet {
        ParamSet {
            identity: 0,
            expression: true,
            gaze: true,
            pose: true,
            light: true,
            colour: false,
            texture: 0,
        }
    }
}

/// Positions of the groups in the parameter vector.
#[derive(Clone, Debug, PartialEq)]
pub struct Layout {
    pub identity: Range<usize>,
    pub expression: Range<usize>,
    pub gaze: Range<usize>,
    pub rotation: Range<usize>,
    pub translation: Range<usize>,
    pub light: Range<usize>,
    /// Three gains, then three offsets.
    pub colour: Range<usize>,
    pub texture: Range<usize>,
    pub n: usize,
    /// Expression indices of the lid shapes that follow the gaze ([`crate::model::LID_NAMES`]):
    /// never free on their own; set from the gaze after every step.
    pub lids: Option<[[usize; 4]; 2]>,
}

impl Layout {
    /// Whether expression `j` is a lid shape driven by the gaze.
    #[inline]
    pub fn is_lid(&self, j: usize) -> bool {
        self.lids
            .is_some_and(|l| l.iter().flatten().any(|&k| k == j))
    }
}

impl Layout {
    pub fn new(model: &FaceModel, set: &ParamSet) -> Layout {
        let mut at = 0;
        let mut take = |k: usize| {
            let r = at..at + k;
            at += k;
            r
        };
        let identity = take(set.identity.min(model.identity.len()));
        let expression = take(if set.expression {
            model.expression.len()
        } else {
            0
        });
        let gaze = take(if set.gaze { 4 } else { 0 });
        let rotation = take(if set.pose { 3 } else { 0 });
        let translation = take(if set.pose { 3 } else { 0 });
        let light = take(if set.light { 6 } else { 0 });
        let colour = take(if set.colour { 6 } else { 0 });
        let texture = take(set.texture.min(model.texture.modes.len()));
        Layout {
            identity,
            expression,
            gaze,
            rotation,
            translation,
            light,
            colour,
            texture,
            n: at,
            lids: model.lid_indices(),
        }
    }
}

/// Unit vector toward the light from azimuth and elevation (radians), camera coordinates:
/// `(sin az cos el, -sin el, -cos az cos el)`; (0, 0) is a light at the camera, +el is above.
pub fn light_direction(az: f32, el: f32) -> Vec3 {
    Vec3::new(az.sin() * el.cos(), -el.sin(), -az.cos() * el.cos())
}

/// Inverse of [`light_direction`].
pub fn light_angles(d: Vec3) -> (f32, f32) {
    let d = d.normalize_or(Vec3::NEG_Z);
    ((d.x).atan2(-d.z), (-d.y).clamp(-1.0, 1.0).asin())
}

/// Shininess is kept in this range.
pub const SHININESS_RANGE: (f32, f32) = (1.0, 200.0);
/// The specular weight is kept at most this: a highlight as bright as white. Covered pixels'
/// costs are capped ([`crate::fit::solve::FitOptions::cap_outliers`]), so without a bound the
/// few pixels of a sharp highlight cost no more when it grows far past white, and a step can
/// take it there (the residual of a tracked real face quadrupled in one frame).
pub const SPECULAR_MAX: f32 = 1.0;

/// `p` moved by `delta` (laid out by `layout`), with the bounds applied: expressions in [0, 1],
/// light scalars non-negative, the specular weight at most [`SPECULAR_MAX`], shininess in
/// [`SHININESS_RANGE`].
pub fn apply_step(p: &FaceParams, layout: &Layout, delta: &[f32], out: &mut FaceParams) {
    out.clone_from(p);
    for (k, i) in layout.identity.clone().enumerate() {
        out.identity[k] += delta[i];
    }
    for (k, i) in layout.expression.clone().enumerate() {
        if !layout.is_lid(k) {
            out.expression[k] = (out.expression[k] + delta[i]).clamp(0.0, 1.0);
        }
    }
    if !layout.gaze.is_empty() {
        let g = layout.gaze.start;
        for e in 0..2 {
            out.gaze_deg[e][0] = (out.gaze_deg[e][0] + delta[g + 2 * e]).clamp(-45.0, 45.0);
            out.gaze_deg[e][1] = (out.gaze_deg[e][1] + delta[g + 2 * e + 1]).clamp(-40.0, 40.0);
        }
    }
    if let Some(lids) = layout.lids {
        for (e, idx) in lids.iter().enumerate() {
            for (&j, w) in idx.iter().zip(crate::model::lid_weights(out.gaze_deg[e])) {
                out.expression[j] = w;
            }
        }
    }
    if !layout.rotation.is_empty() {
        let r = layout.rotation.start;
        let w = Vec3::new(delta[r], delta[r + 1], delta[r + 2]);
        out.pose = out.pose.turned(w);
        out.pose.rotation = orthonormal(out.pose.rotation);
        let t = layout.translation.start;
        out.pose.t_cm += Vec3::new(delta[t], delta[t + 1], delta[t + 2]);
    }
    if !layout.light.is_empty() {
        let l = layout.light.start;
        let (az, el) = light_angles(p.light.direction_cam);
        out.light.direction_cam =
            light_direction(az + delta[l], (el + delta[l + 1]).clamp(-1.4, 1.4));
        out.light.ambient = (out.light.ambient + delta[l + 2]).max(0.0);
        out.light.diffuse = (out.light.diffuse + delta[l + 3]).max(0.0);
        out.light.specular = (out.light.specular + delta[l + 4]).clamp(0.0, SPECULAR_MAX);
        out.light.shininess =
            (out.light.shininess + delta[l + 5]).clamp(SHININESS_RANGE.0, SHININESS_RANGE.1);
    }
    if !layout.colour.is_empty() {
        let c = layout.colour.start;
        for k in 0..3 {
            out.light.gain[k] =
                (out.light.gain[k] + delta[c + k]).clamp(GAIN_RANGE.0, GAIN_RANGE.1);
            out.light.offset[k] =
                (out.light.offset[k] + delta[c + 3 + k]).clamp(-OFFSET_LIMIT, OFFSET_LIMIT);
        }
    }
    for (k, i) in layout.texture.clone().enumerate() {
        out.texture[k] += delta[i];
    }
}

/// The colour gains are kept in this range.
pub const GAIN_RANGE: (f32, f32) = (0.5, 2.0);
/// The colour offsets are kept within this of 0.
pub const OFFSET_LIMIT: f32 = 0.3;

/// Nearest rotation by Gram-Schmidt (keeps accumulated increments orthonormal).
pub fn orthonormal(r: Mat3) -> Mat3 {
    let x = r.x_axis.normalize();
    let y = (r.y_axis - x * x.dot(r.y_axis)).normalize();
    Mat3::from_cols(x, y, x.cross(y))
}
