//! The per-frame record: the ground-truth schema that `synth` writes and every later stage writes
//! too (one JSON object per line), field by field below.

use crate::model::{FaceModel, FaceParams, Pose, rotation_angle_deg};
use crate::render::Camera;
use glam::{Mat3, Vec2, Vec3};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct CameraRecord {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    pub width: u32,
    pub height: u32,
}

impl From<&Camera> for CameraRecord {
    fn from(c: &Camera) -> Self {
        CameraRecord {
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            width: c.width,
            height: c.height,
        }
    }
}

impl From<CameraRecord> for Camera {
    fn from(c: CameraRecord) -> Self {
        Camera {
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            ..Camera::new(c.width, c.height, Some(c.fx))
        }
    }
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct EulerRecord {
    pub yaw: f32,
    pub pitch: f32,
    pub roll: f32,
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct PoseRecord {
    /// `cam_from_model` rotation as three rows.
    #[serde(rename = "R")]
    pub r: [[f32; 3]; 3],
    pub t_cm: [f32; 3],
    pub euler_deg: EulerRecord,
}

impl PoseRecord {
    pub fn from_pose(p: &Pose) -> Self {
        let m = p.rotation;
        let row = |i: usize| [m.x_axis[i], m.y_axis[i], m.z_axis[i]];
        let e = p.euler();
        PoseRecord {
            r: [row(0), row(1), row(2)],
            t_cm: p.t_cm.to_array(),
            euler_deg: EulerRecord {
                yaw: e.yaw,
                pitch: e.pitch,
                roll: e.roll,
            },
        }
    }

    pub fn rotation(&self) -> Mat3 {
        let r = &self.r;
        Mat3::from_cols(
            Vec3::new(r[0][0], r[1][0], r[2][0]),
            Vec3::new(r[0][1], r[1][1], r[2][1]),
            Vec3::new(r[0][2], r[1][2], r[2][2]),
        )
    }

    /// Rotation error to another pose, degrees (the angle of `R_a R_b^T`).
    pub fn angle_to(&self, other: &PoseRecord) -> f32 {
        rotation_angle_deg(self.rotation(), other.rotation())
    }
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct GazeRecord {
    /// The subject's left eye, `[yaw, pitch]` degrees.
    pub left: [f32; 2],
    pub right: [f32; 2],
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct LightRecord {
    pub direction_cam: [f32; 3],
    pub ambient: f32,
    pub diffuse: f32,
    pub specular: f32,
    pub shininess: f32,
    /// The camera's per-channel colour gain (R, G, B); 1 each where a record has none.
    #[serde(default = "unit_gain")]
    pub gain: [f32; 3],
    /// Its per-channel colour offset, added after the gain; 0 each where a record has none.
    #[serde(default)]
    pub offset: [f32; 3],
}

fn unit_gain() -> [f32; 3] {
    [1.0; 3]
}

/// One frame's record. Face fields are `null` when no face is reported.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct FrameRecord {
    pub frame: u64,
    pub t: f64,
    pub camera: CameraRecord,
    pub pose: Option<PoseRecord>,
    pub identity: Option<Vec<f32>>,
    pub expression: Option<BTreeMap<String, f32>>,
    pub gaze_deg: Option<GazeRecord>,
    pub light: Option<LightRecord>,
    pub texture: Option<Vec<f32>>,
    pub landmarks68_px: Option<Vec<[f32; 2]>>,
    pub landmarks68_visible: Option<Vec<bool>>,
    /// `fit` on a folder: the image's file name.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<String>,
    /// `fit` on a folder: why the image could not be fitted (it could not be read).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// `--calibrate-neutral`: the expression weights relative to the person's resting ones
    /// ([`crate::output::neutral`]); absent before the calibration is complete and without it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expression_calibrated: Option<BTreeMap<String, f32>>,
    /// `--calibrate-neutral`: `true` on the frames whose expressions made the resting ones.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub neutral_calibration: bool,
    /// Fitting and tracking fields (absent from ground truth).
    #[serde(flatten, default, skip_serializing_if = "Option::is_none")]
    pub fit: Option<FitFields>,
}

/// What a fit or the tracker adds to a record.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct FitFields {
    /// `acquiring`, `tracking` or `lost` (tracker only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state: Option<String>,
    /// In [0, 1]: [`crate::fit::image::confidence`] of the residual, times the box agreement
    /// for a fit from a detector box ([`crate::fit::image::confidence_in_box`]).
    pub confidence: f32,
    /// Mean squared colour error per active pixel and channel, colours in [0, 1]: in [0, 1]
    /// (a fit outside that range, or not finite, is rejected and reports no residual).
    pub residual: Option<f32>,
    pub iterations: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub over_budget: Option<bool>,
    /// Stage timings in milliseconds.
    pub timings_ms: BTreeMap<String, f64>,
}

impl FrameRecord {
    /// The record of a frame with no face reported: every face field `null`.
    pub fn without_face(frame: u64, t: f64, cam: &Camera) -> Self {
        FrameRecord {
            frame,
            t,
            camera: cam.into(),
            pose: None,
            identity: None,
            expression: None,
            gaze_deg: None,
            light: None,
            texture: None,
            landmarks68_px: None,
            landmarks68_visible: None,
            image: None,
            error: None,
            expression_calibrated: None,
            neutral_calibration: false,
            fit: None,
        }
    }

    /// The record of a face with parameters `p`, its landmarks projected with `cam`.
    pub fn from_params(
        frame: u64,
        t: f64,
        cam: &Camera,
        model: &FaceModel,
        p: &FaceParams,
        landmarks_px: &[Vec2],
        visible: &[bool],
    ) -> Self {
        let mut r = FrameRecord::without_face(frame, t, cam);
        r.set_face(model, p, landmarks_px, visible);
        r
    }

    /// Sets the face fields as [`FrameRecord::from_params`] makes them, into the buffers this
    /// record already holds: a record that held a face of the same model takes the next one
    /// without allocating (the output stage reuses one record for every frame).
    pub fn set_face(
        &mut self,
        model: &FaceModel,
        p: &FaceParams,
        landmarks_px: &[Vec2],
        visible: &[bool],
    ) {
        self.pose = Some(PoseRecord::from_pose(&p.pose));
        refill(&mut self.identity, p.identity.iter().copied());
        // The model's names that have a weight (all of them for the model's own parameters).
        let names = &model.expression_names[..model.expression_names.len().min(p.expression.len())];
        let ex = self.expression.get_or_insert_with(BTreeMap::new);
        for (name, &w) in names.iter().zip(&p.expression) {
            match ex.get_mut(name.as_str()) {
                Some(v) => *v = w,
                None => {
                    ex.insert(name.clone(), w);
                }
            }
        }
        if ex.len() != names.len() {
            // Names of another model: keep only this one's.
            ex.retain(|k, _| names.contains(k));
        }
        self.gaze_deg = Some(GazeRecord {
            left: p.gaze_deg[0],
            right: p.gaze_deg[1],
        });
        self.light = Some(LightRecord {
            direction_cam: p.light.direction_cam.to_array(),
            ambient: p.light.ambient,
            diffuse: p.light.diffuse,
            specular: p.light.specular,
            shininess: p.light.shininess,
            gain: p.light.gain.to_array(),
            offset: p.light.offset.to_array(),
        });
        refill(&mut self.texture, p.texture.iter().copied());
        refill(
            &mut self.landmarks68_px,
            landmarks_px.iter().map(|v| v.to_array()),
        );
        refill(&mut self.landmarks68_visible, visible.iter().copied());
    }

    /// Sets every face field to `null` (a frame with no face reported).
    pub fn clear_face(&mut self) {
        self.pose = None;
        self.identity = None;
        self.expression = None;
        self.gaze_deg = None;
        self.light = None;
        self.texture = None;
        self.landmarks68_px = None;
        self.landmarks68_visible = None;
        self.expression_calibrated = None;
        self.neutral_calibration = false;
    }

    /// The parameters a record holds (the inverse of [`FrameRecord::from_params`]): `None` when
    /// a face field is missing or an expression of `model` is not named. Expressions the
    /// model does not have are ignored.
    pub fn params(&self, model: &FaceModel) -> Option<FaceParams> {
        let (pose, ex, gaze, light) = (
            self.pose.as_ref()?,
            self.expression.as_ref()?,
            self.gaze_deg.as_ref()?,
            self.light.as_ref()?,
        );
        Some(FaceParams {
            identity: self.identity.clone()?,
            expression: model
                .expression_names
                .iter()
                .map(|n| ex.get(n).copied())
                .collect::<Option<Vec<f32>>>()?,
            gaze_deg: [gaze.left, gaze.right],
            pose: Pose {
                rotation: pose.rotation(),
                t_cm: Vec3::from_array(pose.t_cm),
            },
            light: crate::model::Light {
                direction_cam: Vec3::from_array(light.direction_cam),
                ambient: light.ambient,
                diffuse: light.diffuse,
                specular: light.specular,
                shininess: light.shininess,
                gain: Vec3::from_array(light.gain),
                offset: Vec3::from_array(light.offset),
            },
            texture: self.texture.clone()?,
        })
    }
}

impl FitFields {
    /// Sets `state`, reusing the string it holds.
    pub fn set_state(&mut self, state: Option<&str>) {
        match (state, &mut self.state) {
            (Some(new), Some(old)) => {
                old.clear();
                old.push_str(new);
            }
            (new, old) => *old = new.map(str::to_string),
        }
    }

    /// Sets `timings_ms` to `timings` (of a key given twice, the later value), reusing the
    /// map's keys: no allocation when the keys are those of the last call.
    pub fn set_timings<'a, I>(&mut self, timings: I)
    where
        I: IntoIterator<Item = &'a (&'a str, f64)>,
        I::IntoIter: Clone,
    {
        let timings = timings.into_iter();
        let m = &mut self.timings_ms;
        m.retain(|k, _| timings.clone().any(|(name, _)| name == k));
        for &(name, v) in timings {
            match m.get_mut(name) {
                Some(old) => *old = v,
                None => {
                    m.insert(name.to_string(), v);
                }
            }
        }
    }
}

/// Sets `slot` to the values of `src`, in the vector it holds when it holds one.
fn refill<T>(slot: &mut Option<Vec<T>>, src: impl Iterator<Item = T>) {
    let v = slot.get_or_insert_with(Vec::new);
    v.clear();
    v.extend(src);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{self, Euler};

    #[test]
    fn a_reused_record_is_the_record_made_afresh() {
        let m = model::embedded().unwrap();
        let cam = Camera::new(640, 480, None);
        let face = |k: f32| {
            let mut p = m.neutral_params(50.0);
            p.pose = Pose::from_euler(
                Euler {
                    yaw: 10.0 * k,
                    pitch: -5.0,
                    roll: k,
                },
                Vec3::new(k, 0.0, 50.0),
            );
            p.identity
                .iter_mut()
                .enumerate()
                .for_each(|(i, w)| *w = k / (1.0 + i as f32));
            p.expression[3] = 0.5 * k;
            p.gaze_deg = [[k, -k], [k, -k]];
            p.texture[0] = -k;
            p
        };
        let lm = |k: f32| -> Vec<Vec2> { (0..68).map(|i| Vec2::new(i as f32, k)).collect() };
        let vis = |k: usize| -> Vec<bool> { (0..68).map(|i| i % k == 0).collect() };
        let mut reused = FrameRecord::from_params(1, 0.0, &cam, &m, &face(1.0), &lm(1.0), &vis(2));
        for (k, n) in [(2.0, 3), (0.0, 5), (3.0, 1)] {
            reused.frame += 1;
            if k == 0.0 {
                reused.clear_face();
                assert_eq!(reused, FrameRecord::without_face(reused.frame, 0.0, &cam));
                continue;
            }
            reused.set_face(&m, &face(k), &lm(k), &vis(n));
            let fresh =
                FrameRecord::from_params(reused.frame, 0.0, &cam, &m, &face(k), &lm(k), &vis(n));
            assert_eq!(reused, fresh, "after face {k}");
        }
    }

    #[test]
    fn reused_fit_fields_take_the_new_state_and_timings_only() {
        let mut f = FitFields::default();
        f.set_state(Some("acquiring"));
        f.set_timings(&[("capture", 1.0), ("acquire", 9.0)]);
        f.set_state(Some("tracking"));
        // A stage gone, one new, one given twice (the later value counts).
        f.set_timings(&[("capture", 2.0), ("refine", 3.0), ("capture", 4.0)]);
        assert_eq!(f.state.as_deref(), Some("tracking"));
        let want: BTreeMap<String, f64> =
            [("capture".to_string(), 4.0), ("refine".to_string(), 3.0)]
                .into_iter()
                .collect();
        assert_eq!(f.timings_ms, want);
        f.set_state(None);
        assert_eq!(f.state, None);
    }
}
