//! The parameters of one face instance: identity, expression, gaze, pose, light, texture.
//!
//! Conventions (stated once, here and for users in README):
//! - Model coordinates are centimetres, ICT's axes: x to the subject's left, y up, z out of the face.
//! - The camera is OpenCV-style: x right, y down, z forward.
//! - `Pose` is `cam_from_model`: `x_cam = R * x_model + t_cm`.
//! - Euler angles: `R = diag(1,-1,-1) * Rz(roll) * Ry(yaw) * Rx(pitch)` about the model axes.
//!   +yaw turns the face toward the subject's left (image right), +pitch tilts the nose down, +roll
//!   moves the top of the head toward the image's left. A frontal upright face has `R = diag(1,-1,-1)`.

use glam::{Mat3, Vec3};

/// Rigid transform mapping model coordinates (cm) to camera coordinates (cm).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Rotation `cam_from_model`.
    pub rotation: Mat3,
    /// The model origin in camera coordinates, cm.
    pub t_cm: Vec3,
}

/// Roughly the centre of the face surface in model coordinates (cm): the point that rotation
/// increments turn about in the fitter and the AAAAM (so that turning the head does not also shift
/// the face across the image), and that the sheet and synth keep in place.
pub const FACE_CENTRE: Vec3 = Vec3::new(0.0, 0.0, 8.0);

/// Yaw, pitch and roll in degrees (see the module doc for the convention).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Euler {
    pub yaw: f32,
    pub pitch: f32,
    pub roll: f32,
}

/// The fixed flip between the model frame (y up, z out of the face) and the camera frame (y down,
/// z forward): the rotation of a frontal upright face.
pub const FRONTAL: Mat3 = Mat3::from_cols(
    Vec3::new(1.0, 0.0, 0.0),
    Vec3::new(0.0, -1.0, 0.0),
    Vec3::new(0.0, 0.0, -1.0),
);

impl Pose {
    /// A pose from Euler angles in degrees and a translation in cm.
    pub fn from_euler(e: Euler, t_cm: Vec3) -> Pose {
        Pose {
            rotation: rotation_from_euler(e),
            t_cm,
        }
    }

    /// Euler angles of this pose's rotation, degrees.
    pub fn euler(&self) -> Euler {
        euler_from_rotation(self.rotation)
    }

    /// This pose turned by the rotation increment `w` (axis times angle, radians, camera axes)
    /// about the face centre [`FACE_CENTRE`].
    pub fn turned(&self, w: Vec3) -> Pose {
        if w.length() == 0.0 {
            return *self;
        }
        let inc = Mat3::from_axis_angle(w.normalize(), w.length());
        let centre_cam = self.apply(FACE_CENTRE);
        let rotation = inc * self.rotation;
        Pose {
            rotation,
            t_cm: centre_cam - rotation * FACE_CENTRE,
        }
    }

    /// Maps a model point to camera coordinates.
    #[inline]
    pub fn apply(&self, p_model: Vec3) -> Vec3 {
        self.rotation * p_model + self.t_cm
    }
}

/// `R = diag(1,-1,-1) * Rz(roll) * Ry(yaw) * Rx(pitch)`, angles in degrees.
pub fn rotation_from_euler(e: Euler) -> Mat3 {
    FRONTAL
        * Mat3::from_rotation_z(e.roll.to_radians())
        * Mat3::from_rotation_y(e.yaw.to_radians())
        * Mat3::from_rotation_x(e.pitch.to_radians())
}

/// Inverse of [`rotation_from_euler`] (yaw in [-90, 90]).
pub fn euler_from_rotation(r: Mat3) -> Euler {
    // M = Rz(roll) Ry(yaw) Rx(pitch) = FRONTAL^T R (FRONTAL is its own inverse).
    let m = FRONTAL * r;
    // Row-major view: m[row][col] = m.col(col)[row].
    let at = |row: usize, col: usize| m.col(col)[row];
    let yaw = (-at(2, 0)).clamp(-1.0, 1.0).asin();
    let pitch = at(2, 1).atan2(at(2, 2));
    let roll = at(1, 0).atan2(at(0, 0));
    Euler {
        yaw: yaw.to_degrees(),
        pitch: pitch.to_degrees(),
        roll: roll.to_degrees(),
    }
}

/// The angle of `a * b^T` in degrees: the rotation error between two poses.
pub fn rotation_angle_deg(a: Mat3, b: Mat3) -> f32 {
    let d = a * b.transpose();
    let c = ((d.x_axis.x + d.y_axis.y + d.z_axis.z - 1.0) * 0.5).clamp(-1.0, 1.0);
    c.acos().to_degrees()
}

/// Rotation of an eyeball about its centre, in model axes, from a gaze (yaw, pitch) in degrees with
/// the signs of [`Euler`]: +yaw looks toward the subject's left, +pitch looks down.
pub fn gaze_rotation(yaw_deg: f32, pitch_deg: f32) -> Mat3 {
    Mat3::from_rotation_y(yaw_deg.to_radians()) * Mat3::from_rotation_x(pitch_deg.to_radians())
}

/// One directional light with the thesis's single-component Phong terms, seen through a
/// camera's per-channel colour response (white balance, colour grading):
/// `I_c = gain_c * (albedo_c * (ambient + diffuse * max(L.N, 0)) + specular * max(R.V, 0)^shininess) + offset_c`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Light {
    /// Unit vector toward the light, camera coordinates.
    pub direction_cam: Vec3,
    pub ambient: f32,
    pub diffuse: f32,
    pub specular: f32,
    pub shininess: f32,
    /// Per-channel (R, G, B) gain of the camera's colour response; 1 is none.
    pub gain: Vec3,
    /// Per-channel offset added after the gain, colour units in [0, 1]; 0 is none.
    pub offset: Vec3,
}

impl Default for Light {
    /// A light from slightly above the camera, mostly diffuse, a little specular.
    fn default() -> Light {
        Light {
            direction_cam: Vec3::new(0.0, -0.3, -1.0).normalize(),
            ambient: 0.45,
            diffuse: 0.6,
            specular: 0.06,
            shininess: 12.0,
            gain: Vec3::ONE,
            offset: Vec3::ZERO,
        }
    }
}

/// Gaze of both eyes, degrees, `[yaw, pitch]` (index 0: the subject's left eye, 1: the right eye).
pub type Gaze = [[f32; 2]; 2];

/// The full parameter vector of one face instance. `clone_from` reuses the target's buffers
/// (the fit's per-iteration candidates and the tracker's per-frame states allocate nothing).
#[derive(Debug, PartialEq)]
pub struct FaceParams {
    /// Identity weights, unit variance (prior N(0, 1) each).
    pub identity: Vec<f32>,
    /// Expression weights in [0, 1], in the model's expression order (ICT names).
    pub expression: Vec<f32>,
    pub gaze_deg: Gaze,
    pub pose: Pose,
    pub light: Light,
    /// Texture weights, unit variance (prior N(0, 1) each).
    pub texture: Vec<f32>,
}

impl Clone for FaceParams {
    fn clone(&self) -> Self {
        FaceParams {
            identity: self.identity.clone(),
            expression: self.expression.clone(),
            gaze_deg: self.gaze_deg,
            pose: self.pose,
            light: self.light,
            texture: self.texture.clone(),
        }
    }

    fn clone_from(&mut self, source: &Self) {
        self.identity.clone_from(&source.identity);
        self.expression.clone_from(&source.expression);
        self.gaze_deg = source.gaze_deg;
        self.pose = source.pose;
        self.light = source.light;
        self.texture.clone_from(&source.texture);
    }
}

impl FaceParams {
    /// The mean face, frontal, `distance_cm` in front of the camera, default light.
    pub fn neutral(
        n_identity: usize,
        n_expression: usize,
        n_texture: usize,
        distance_cm: f32,
    ) -> Self {
        FaceParams {
            identity: vec![0.0; n_identity],
            expression: vec![0.0; n_expression],
            gaze_deg: [[0.0; 2]; 2],
            pose: Pose {
                rotation: FRONTAL,
                t_cm: Vec3::new(0.0, 0.0, distance_cm),
            },
            light: Light::default(),
            texture: vec![0.0; n_texture],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clone_from_reuses_the_targets_buffers() {
        let mut a = FaceParams::neutral(100, 53, 40, 60.0);
        a.identity[3] = 0.5;
        a.pose.t_cm.x = 2.0;
        let mut b = FaceParams::neutral(100, 53, 40, 50.0);
        let ptrs = (
            b.identity.as_ptr(),
            b.expression.as_ptr(),
            b.texture.as_ptr(),
        );
        b.clone_from(&a);
        assert_eq!(b, a);
        assert_eq!(
            (
                b.identity.as_ptr(),
                b.expression.as_ptr(),
                b.texture.as_ptr()
            ),
            ptrs,
            "clone_from allocated new buffers"
        );
        assert_eq!(a.clone(), a);
    }

    #[test]
    fn euler_round_trip() {
        for &(y, p, r) in &[
            (0.0, 0.0, 0.0),
            (30.0, -10.0, 5.0),
            (-45.0, 20.0, -15.0),
            (80.0, 5.0, 40.0),
        ] {
            let e = Euler {
                yaw: y,
                pitch: p,
                roll: r,
            };
            let back = euler_from_rotation(rotation_from_euler(e));
            assert!(
                (back.yaw - y).abs() < 1e-3
                    && (back.pitch - p).abs() < 1e-3
                    && (back.roll - r).abs() < 1e-3,
                "{e:?} -> {back:?}"
            );
        }
    }

    #[test]
    fn euler_signs_match_the_convention() {
        // The face direction (model +z) in camera coordinates.
        let fwd = |e: Euler| rotation_from_euler(e) * Vec3::Z;
        // Frontal: the face looks at the camera (-z in camera).
        assert!((fwd(Euler::default()) - Vec3::new(0.0, 0.0, -1.0)).length() < 1e-6);
        // +yaw: toward the subject's left = image right = camera +x.
        assert!(
            fwd(Euler {
                yaw: 20.0,
                ..Default::default()
            })
            .x > 0.1
        );
        // +pitch: nose down = camera +y.
        assert!(
            fwd(Euler {
                pitch: 20.0,
                ..Default::default()
            })
            .y > 0.1
        );
        // +roll: top of the head (model +y) toward the image's left = camera -x.
        let up = rotation_from_euler(Euler {
            roll: 20.0,
            ..Default::default()
        }) * Vec3::Y;
        assert!(up.x < -0.1);
    }

    #[test]
    fn rotation_angle_of_known_rotation() {
        let a = rotation_from_euler(Euler {
            yaw: 10.0,
            ..Default::default()
        });
        assert!((rotation_angle_deg(a, FRONTAL) - 10.0).abs() < 1e-2);
    }
}
