//! The per-frame record: the ground-truth schema that `synth` writes and every later stage writes
//! too (one JSON object per line). See README "Record schema".

use crate::model::{FaceModel, FaceParams, Pose, rotation_angle_deg};
use crate::render::Camera;
use glam::{Mat3, Vec2, Vec3};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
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
}

/// One frame's record. Face fields are `null` when no face is reported.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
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
    /// Fitting and tracking fields (absent from ground truth).
    #[serde(flatten, default, skip_serializing_if = "Option::is_none")]
    pub fit: Option<FitFields>,
}

/// What a fit or the tracker adds to a record.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct FitFields {
    /// `acquiring`, `tracking` or `lost` (tracker only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state: Option<String>,
    /// In [0, 1]; see README "Confidence".
    pub confidence: f32,
    /// Mean squared colour error per active pixel and channel, colours in [0, 1].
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
        FrameRecord {
            frame,
            t,
            camera: cam.into(),
            pose: Some(PoseRecord::from_pose(&p.pose)),
            identity: Some(p.identity.clone()),
            expression: Some(
                model
                    .expression_names
                    .iter()
                    .cloned()
                    .zip(p.expression.iter().copied())
                    .collect(),
            ),
            gaze_deg: Some(GazeRecord {
                left: p.gaze_deg[0],
                right: p.gaze_deg[1],
            }),
            light: Some(LightRecord {
                direction_cam: p.light.direction_cam.to_array(),
                ambient: p.light.ambient,
                diffuse: p.light.diffuse,
                specular: p.light.specular,
                shininess: p.light.shininess,
            }),
            texture: Some(p.texture.clone()),
            landmarks68_px: Some(landmarks_px.iter().map(|v| v.to_array()).collect()),
            landmarks68_visible: Some(visible.to_vec()),
            fit: None,
        }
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
            },
            texture: self.texture.clone()?,
        })
    }
}
