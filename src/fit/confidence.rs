//! The confidence of a fit from the learned front-end's points: how far to trust it.
//!
//! Not an absolute residual level (which judges footage with more texture or noise than the
//! model's own renders as bad): the landmark model's face presence, the agreement of the fitted
//! model's points with the detected ones, and the residual over the same frame's colour
//! variance. The tracker's gates and the single-image fit from points use it.

use crate::model::{FaceModel, Pose};
use crate::render::Camera;
use glam::Vec3;

/// What a fit's confidence is made of when the front-end found the face's points.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Confidence {
    /// The landmark model's face presence, in (0, 1).
    pub presence: f32,
    /// Root mean square distance between the fitted model's points 17-67 and the detected
    /// ones, over the face's size in the image ([`face_scale_px`]).
    pub disagreement: f32,
    /// The fit's residual over the observed colours' variance on the pixels it covers: the
    /// share of the face's colour variation the model leaves unexplained (a baseline on the
    /// same frame, so that footage with more texture or noise than the model's renders is not
    /// judged by an absolute level). `None` when the photometric term was off
    /// ([`Confidence::photometric`]).
    pub unexplained: Option<f32>,
}

impl Confidence {
    /// The parts of a fit's confidence: `rms_px`, the fitted points' rms distance from the
    /// detected ones, over `face_scale_px` ([`face_scale_px`], at least 1); the residual over
    /// the observed colours' variance on the covered pixels.
    pub fn of_fit(
        presence: f32,
        rms_px: f32,
        face_scale_px: f32,
        residual: f32,
        observed_variance: f32,
    ) -> Confidence {
        Confidence {
            presence,
            disagreement: rms_px / face_scale_px.max(1.0),
            unexplained: Some(residual / observed_variance.max(1e-6)),
        }
    }

    /// The same, without the residual's part unless `photometric`: a fit with the
    /// photometric term off ([`super::solve::FitOptions::photometric`]) never fitted its
    /// residual.
    pub fn photometric(self, photometric: bool) -> Confidence {
        Confidence {
            unexplained: self.unexplained.filter(|_| photometric),
            ..self
        }
    }

    /// In [0, 1]: the product of three ramps (two without the residual's), each 1 on its good
    /// side and 0 on its bad side.
    pub fn value(&self) -> f32 {
        let ramp = |x: f32, good: f32, bad: f32| ((bad - x) / (bad - good)).clamp(0.0, 1.0);
        ramp(self.presence, 0.9, 0.5)
            * ramp(
                self.disagreement,
                CONFIDENT_DISAGREEMENT,
                NO_DISAGREEMENT_CONFIDENCE,
            )
            * self.unexplained.map_or(1.0, |u| {
                ramp(u, CONFIDENT_UNEXPLAINED, NO_UNEXPLAINED_CONFIDENCE)
            })
    }
}

/// The face's size in the image that the points' disagreement is measured in: the fitted
/// model's outer eye corners (points 36 and 45 of `shape`, posed by `cam_from_model`) apart, in
/// pixels at their depth, as if the face looked at the camera. The detected corners' distance
/// shrinks as the head turns (to 0.64 of it at 50 degrees of yaw), which would inflate a turned
/// face's disagreement for the same error in pixels; this does not.
pub fn face_scale_px(
    model: &FaceModel,
    shape: &[Vec3],
    cam_from_model: &Pose,
    cam: &Camera,
) -> f32 {
    let a = model.surface_point(&model.landmarks[36], shape);
    let b = model.surface_point(&model.landmarks[45], shape);
    let depth = cam_from_model.apply(0.5 * (a + b)).z.max(1e-3);
    cam.fx * (a - b).length() / depth
}

/// See [`Confidence::value`].
pub const CONFIDENT_DISAGREEMENT: f32 = 0.05;
pub const NO_DISAGREEMENT_CONFIDENCE: f32 = 0.15;
pub const CONFIDENT_UNEXPLAINED: f32 = 0.5;
pub const NO_UNEXPLAINED_CONFIDENCE: f32 = 1.5;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Euler, FaceParams};

    #[test]
    fn the_face_scale_does_not_shrink_as_the_head_turns() {
        let model = crate::model::embedded().unwrap();
        let cam = Camera::new(640, 480, Some(600.0));
        let p = FaceParams::neutral(0, 0, 0, 50.0);
        let mut shape = Vec::new();
        model.shape_of(&p, &mut shape);
        let (a, b) = (
            model.surface_point(&model.landmarks[36], &shape),
            model.surface_point(&model.landmarks[45], &shape),
        );
        let at = |yaw: f32| {
            // Turned about the eye corners' midpoint, which stays 50 cm ahead.
            let pose = Pose::from_euler(
                Euler {
                    yaw,
                    pitch: 0.0,
                    roll: 0.0,
                },
                Vec3::ZERO,
            );
            let t_cm = Vec3::new(0.0, 0.0, 50.0) - pose.rotation * (0.5 * (a + b));
            Pose { t_cm, ..pose }
        };
        let frontal = face_scale_px(&model, &shape, &at(0.0), &cam);
        // The corners' 3D distance (about 9 cm) at 50 cm with a 600 px focal length.
        let expected = 600.0 * (a - b).length() / 50.0;
        assert!(
            (frontal - expected).abs() < 1e-3 * expected,
            "{frontal} {expected}"
        );
        let turned = at(50.0);
        let projected = (cam.project(turned.apply(a)) - cam.project(turned.apply(b))).length();
        assert!(projected < 0.7 * frontal, "{projected} {frontal}");
        let scale = face_scale_px(&model, &shape, &turned, &cam);
        assert!(
            (scale - frontal).abs() < 1e-3 * frontal,
            "{scale} {frontal}"
        );
    }

    #[test]
    fn a_fit_without_the_photometric_term_is_judged_by_its_points_alone() {
        // Present, its points agreeing, but a residual no fit with the term would have.
        let c = Confidence::of_fit(0.95, 1.0, 60.0, 0.02, 0.01);
        assert_eq!(c.value(), 0.0);
        assert_eq!(c.photometric(true), c);
        let p = c.photometric(false);
        assert_eq!(p.unexplained, None);
        assert_eq!(p.value(), 1.0);
        // The points still count: three times the confident disagreement.
        let off = Confidence::of_fit(0.95, 9.0, 60.0, 0.02, 0.01).photometric(false);
        assert!((0.0..1.0).contains(&off.value()), "{}", off.value());
    }
}
