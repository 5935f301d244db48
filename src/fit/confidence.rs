//! The confidence of a fit from the learned front-end's points: how far to trust it.
//!
//! Not an absolute residual level (which judges footage with more texture or noise than the
//! model's own renders as bad): the landmark model's face presence, the agreement of the fitted
//! model's points with the detected ones, and the residual over the same frame's colour
//! variance. The tracker's gates and the single-image fit from points use it.

/// What a fit's confidence is made of when the front-end found the face's points.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Confidence {
    /// The landmark model's face presence, in (0, 1).
    pub presence: f32,
    /// Root mean square distance between the fitted model's points 17-67 and the detected
    /// ones, over the detected eye corners' distance (points 36 and 45).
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
    /// detected ones, over `eye_distance_px`, the detected points 36 and 45 apart (at least 1);
    /// the residual over the observed colours' variance on the covered pixels.
    pub fn of_fit(
        presence: f32,
        rms_px: f32,
        eye_distance_px: f32,
        residual: f32,
        observed_variance: f32,
    ) -> Confidence {
        Confidence {
            presence,
            disagreement: rms_px / eye_distance_px.max(1.0),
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

/// See [`Confidence::value`].
pub const CONFIDENT_DISAGREEMENT: f32 = 0.05;
pub const NO_DISAGREEMENT_CONFIDENCE: f32 = 0.15;
pub const CONFIDENT_UNEXPLAINED: f32 = 0.5;
pub const NO_UNEXPLAINED_CONFIDENCE: f32 = 1.5;

#[cfg(test)]
mod tests {
    use super::*;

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
