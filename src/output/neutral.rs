//! `--calibrate-neutral SECONDS`: the person's resting expression, learnt over the first
//! seconds of tracking, taken out of the expression weights that avatars get.
//!
//! A face at rest is rarely fitted at all-zero weights: a person's resting mouth may read as a
//! slight smile or frown, the lids as half a blink. Over the first `SECONDS` of tracked frames
//! (from the first record in state `tracking`, by the records' capture times) the calibration
//! collects each expression's weight; its median is the resting weight `r`. Those frames carry
//! `neutral_calibration: true`. From then on every tracked record also carries
//! `expression_calibrated`, each weight `w` rescaled so that rest reads 0 and the full motion
//! still reaches 1:
//!
//! ```text
//! calibrated = clamp((w - r) / (1 - r), 0, 1)     (0 where r >= 1 - 1e-3)
//! ```
//!
//! Rescaling rather than subtracting keeps a resting half-smile's full smile at 1. The raw
//! `expression` stays as it was. The mean position of the head over the same frames is the
//! neutral position the VMC output sends the head's offset from.

use super::record::FrameRecord;
use glam::Vec3;
use std::collections::BTreeMap;

/// The calibration's state, fed every record in order.
pub struct NeutralCalibration {
    seconds: f64,
    start_t: Option<f64>,
    /// Each expression's weights over the calibration frames, in the records' name order.
    samples: Vec<Vec<f32>>,
    names: Vec<String>,
    position_sum: Vec3,
    positions: usize,
    rest: Option<Vec<f32>>,
    neutral_t_cm: Option<Vec3>,
}

/// A bad `--calibrate-neutral` value.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("--calibrate-neutral {0}: expected a number of seconds above 0")]
pub struct CalibrationError(pub f64);

impl NeutralCalibration {
    pub fn new(seconds: f64) -> Result<NeutralCalibration, CalibrationError> {
        if !(seconds.is_finite() && seconds > 0.0) {
            return Err(CalibrationError(seconds));
        }
        Ok(NeutralCalibration {
            seconds,
            start_t: None,
            samples: Vec::new(),
            names: Vec::new(),
            position_sum: Vec3::ZERO,
            positions: 0,
            rest: None,
            neutral_t_cm: None,
        })
    }

    /// The resting weights by name, once the calibration is complete.
    pub fn rest(&self) -> Option<impl Iterator<Item = (&str, f32)>> {
        let rest = self.rest.as_ref()?;
        Some(
            self.names
                .iter()
                .map(String::as_str)
                .zip(rest.iter().copied()),
        )
    }

    /// The head's mean position over the calibration frames (camera cm), once complete.
    pub fn neutral_t_cm(&self) -> Option<Vec3> {
        self.neutral_t_cm
    }

    /// Whether the resting expression is known.
    pub fn complete(&self) -> bool {
        self.rest.is_some()
    }

    /// Takes in `rec` (a calibration frame while the calibration runs) and sets its
    /// `neutral_calibration` and `expression_calibrated`.
    pub fn apply(&mut self, rec: &mut FrameRecord) {
        rec.neutral_calibration = false;
        let tracking = rec.fit.as_ref().and_then(|f| f.state.as_deref()) == Some("tracking");
        let (Some(expr), true) = (rec.expression.as_ref(), tracking) else {
            rec.expression_calibrated = None;
            return;
        };
        if self.rest.is_none() {
            let start = *self.start_t.get_or_insert(rec.t);
            if rec.t - start < self.seconds {
                if self.names.is_empty() {
                    self.names.extend(expr.keys().cloned());
                    self.samples.resize(self.names.len(), Vec::new());
                }
                if expr.len() == self.names.len() {
                    for (s, w) in self.samples.iter_mut().zip(expr.values()) {
                        s.push(*w);
                    }
                    if let Some(p) = &rec.pose {
                        self.position_sum += Vec3::from(p.t_cm);
                        self.positions += 1;
                    }
                    rec.neutral_calibration = true;
                }
                rec.expression_calibrated = None;
                return;
            }
            self.finish();
        }
        let Some(rest) = &self.rest else {
            return;
        };
        let out = rec.expression_calibrated.get_or_insert_with(BTreeMap::new);
        if out.len() != expr.len() || !out.keys().eq(expr.keys()) {
            out.clear();
            out.extend(expr.keys().map(|k| (k.clone(), 0.0)));
        }
        for ((name, w), c) in expr.iter().zip(out.values_mut()) {
            let r = self
                .names
                .iter()
                .position(|n| n == name)
                .map_or(0.0, |i| rest[i]);
            *c = calibrated(*w, r);
        }
    }

    fn finish(&mut self) {
        let rest = self
            .samples
            .iter_mut()
            .map(|s| {
                s.sort_by(f32::total_cmp);
                if s.is_empty() { 0.0 } else { s[s.len() / 2] }
            })
            .collect();
        self.rest = Some(rest);
        if self.positions > 0 {
            self.neutral_t_cm = Some(self.position_sum / self.positions as f32);
        }
    }
}

/// A weight `w` against the resting weight `r` (see the module doc).
pub fn calibrated(w: f32, r: f32) -> f32 {
    if r >= 1.0 - 1e-3 {
        return 0.0;
    }
    ((w - r) / (1.0 - r)).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::output::record::{FitFields, PoseRecord};

    fn rec(t: f64, smile: f32, state: &str) -> FrameRecord {
        FrameRecord {
            t,
            pose: Some(PoseRecord::from_pose(&crate::model::Pose {
                rotation: glam::Mat3::IDENTITY,
                t_cm: Vec3::new(1.0, 2.0, 50.0 + t as f32),
            })),
            expression: Some(
                [
                    ("jawOpen".to_string(), 0.1),
                    ("mouthSmile_L".to_string(), smile),
                ]
                .into_iter()
                .collect(),
            ),
            fit: Some(FitFields {
                state: Some(state.into()),
                ..FitFields::default()
            }),
            ..FrameRecord::default()
        }
    }

    #[test]
    fn the_resting_weights_come_from_the_first_tracked_seconds() {
        let mut c = NeutralCalibration::new(1.0).unwrap();
        // An acquiring frame does not start the calibration.
        let mut r = rec(0.0, 0.9, "acquiring");
        c.apply(&mut r);
        assert!(!r.neutral_calibration && r.expression_calibrated.is_none());
        // One second at 30 fps of a resting smile of 0.2 (one outlier).
        for k in 0..30 {
            let smile = if k == 5 { 0.9 } else { 0.2 };
            let mut r = rec(1.0 + k as f64 / 30.0, smile, "tracking");
            c.apply(&mut r);
            assert!(r.neutral_calibration, "frame {k}");
            assert!(r.expression_calibrated.is_none());
        }
        let mut r = rec(2.0, 0.6, "tracking");
        c.apply(&mut r);
        assert!(!r.neutral_calibration);
        let cal = r.expression_calibrated.as_ref().unwrap();
        assert!((cal["mouthSmile_L"] - 0.5).abs() < 1e-6, "{cal:?}");
        assert_eq!(cal["jawOpen"], 0.0);
        assert_eq!(r.expression.as_ref().unwrap()["mouthSmile_L"], 0.6);
        let rest: Vec<_> = c.rest().unwrap().collect();
        assert_eq!(rest, vec![("jawOpen", 0.1), ("mouthSmile_L", 0.2)]);
        let p = c.neutral_t_cm().unwrap();
        assert!((p.z - (50.0 + 1.0 + 14.5 / 30.0)).abs() < 1e-3, "{p}");
        // Below rest reads 0, full reads 1.
        assert_eq!(calibrated(0.1, 0.2), 0.0);
        assert_eq!(calibrated(1.0, 0.2), 1.0);
        assert_eq!(calibrated(0.5, 1.0), 0.0);
    }

    #[test]
    fn a_zero_duration_is_refused() {
        assert!(NeutralCalibration::new(0.0).is_err());
        assert!(NeutralCalibration::new(f64::NAN).is_err());
    }
}
