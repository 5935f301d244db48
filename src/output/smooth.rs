//! `--smooth one-euro`: the 1€ filter (Casiez, Roussel and Vogel, CHI 2012) on the reported
//! pose and expressions, off by default.
//!
//! A low-pass filter whose cutoff rises with the signal's speed: a still face is smoothed hard
//! (jitter goes), a moving one lightly (little lag). For a signal `x` sampled at times `t`
//! (the records' `t`, the capture timestamps):
//!
//! ```text
//! alpha(fc, dt) = 1 / (1 + 1 / (2 pi fc dt))
//! dx  = lowpass((x - x_prev_smoothed) / dt, alpha(D_CUTOFF_HZ, dt))
//! fc  = min_cutoff + beta * |dx|
//! x_s = lowpass(x, alpha(fc, dt))
//! ```
//!
//! The rotation is smoothed as a rotation: its velocity is the rotation vector from the last
//! smoothed rotation to the new one over `dt` (radians per second; `|dx|` is the norm of the
//! low-passed vector), and the step is a slerp by `alpha`, so no Euler angle wraps. The
//! translation is smoothed as one 3D point (its velocity in metres per second), each
//! expression weight on its own (in weight per second); the Euler
//! angles are recomputed from the smoothed rotation. The landmarks, light and the other fields
//! stay the fit's. A frame without a face, or a gap of more than [`MAX_GAP_S`], restarts the
//! filter, so that a face that comes back is not dragged from where it left.

use super::record::{FrameRecord, PoseRecord};
use crate::model::Pose;
use glam::{Mat3, Quat, Vec3};

/// The cutoff of the speed's own low-pass filter, Hz (the 1€ paper's choice).
pub const D_CUTOFF_HZ: f32 = 1.0;
/// A gap between records longer than this restarts the filter, seconds.
pub const MAX_GAP_S: f64 = 0.5;

/// The 1€ filter's two settings (`--smooth one-euro:MIN_CUTOFF,BETA`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OneEuroConfig {
    /// The cutoff of a still signal, Hz: lower smooths a still face more.
    /// Default: `0.3`.
    pub min_cutoff: f32,
    /// How fast the cutoff rises with the speed (Hz per unit per second; units: radians for
    /// the rotation, metres for the translation, weights for expressions): higher lags less
    /// behind fast motion.
    /// Default: `30`.
    pub beta: f32,
}

impl Default for OneEuroConfig {
    fn default() -> Self {
        OneEuroConfig {
            min_cutoff: 0.3,
            beta: 30.0,
        }
    }
}

/// A bad `--smooth` value, with what was expected.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SmoothError {
    #[error("--smooth {0:?}: expected one-euro or one-euro:MIN_CUTOFF,BETA (e.g. one-euro:0.3,30)")]
    Syntax(String),
    #[error("--smooth: {name} is {value}, expected a finite number {expected}")]
    Range {
        name: &'static str,
        value: f32,
        expected: &'static str,
    },
}

impl OneEuroConfig {
    /// Parses `one-euro` or `one-euro:MIN_CUTOFF,BETA`.
    pub fn parse(s: &str) -> Result<OneEuroConfig, SmoothError> {
        let bad = || SmoothError::Syntax(s.to_string());
        let rest = s.strip_prefix("one-euro").ok_or_else(bad)?;
        let cfg = if rest.is_empty() {
            OneEuroConfig::default()
        } else {
            let args = rest.strip_prefix(':').ok_or_else(bad)?;
            let (a, b) = args.split_once(',').ok_or_else(bad)?;
            OneEuroConfig {
                min_cutoff: a.trim().parse().map_err(|_| bad())?,
                beta: b.trim().parse().map_err(|_| bad())?,
            }
        };
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), SmoothError> {
        if !(self.min_cutoff.is_finite() && self.min_cutoff > 0.0) {
            return Err(SmoothError::Range {
                name: "MIN_CUTOFF",
                value: self.min_cutoff,
                expected: "above 0 (Hz)",
            });
        }
        if !(self.beta.is_finite() && self.beta >= 0.0) {
            return Err(SmoothError::Range {
                name: "BETA",
                value: self.beta,
                expected: "at least 0",
            });
        }
        Ok(())
    }
}

fn alpha(cutoff_hz: f32, dt: f32) -> f32 {
    let tau = 1.0 / (2.0 * std::f32::consts::PI * cutoff_hz);
    1.0 / (1.0 + tau / dt)
}

/// One signal's smoothed velocity (a vector for the rotation and the translation, its first
/// component for a weight): low-passed with its sign, so that noise back and forth averages
/// out instead of reading as speed.
#[derive(Clone, Copy, Debug, Default)]
struct Speed {
    smoothed: Vec3,
}

impl Speed {
    /// Takes the raw velocity, returns the step's `alpha`.
    fn step(&mut self, raw: Vec3, dt: f32, cfg: &OneEuroConfig) -> f32 {
        self.smoothed += alpha(D_CUTOFF_HZ, dt) * (raw - self.smoothed);
        alpha(cfg.min_cutoff + cfg.beta * self.smoothed.length(), dt)
    }
}

/// The state carried from record to record.
struct State {
    t: f64,
    rotation: Quat,
    rotation_speed: Speed,
    t_cm: Vec3,
    translation_speed: Speed,
    /// The smoothed expression weights, in the records' (sorted) name order.
    weights: Vec<f32>,
    weight_speeds: Vec<Speed>,
}

/// Smooths records in place, one after the other (allocation-free once the first face was
/// seen).
pub struct RecordSmoother {
    cfg: OneEuroConfig,
    state: Option<State>,
    /// Kept across restarts: its buffers.
    spare: Option<State>,
}

impl RecordSmoother {
    pub fn new(cfg: OneEuroConfig) -> RecordSmoother {
        RecordSmoother {
            cfg,
            state: None,
            spare: None,
        }
    }

    /// Replaces `rec`'s pose (rotation, translation, Euler angles) and expression weights by
    /// their smoothed values. A record without a pose restarts the filter and is left as it is.
    pub fn apply(&mut self, rec: &mut FrameRecord) {
        let Some(pose) = rec.pose.as_mut() else {
            if let Some(s) = self.state.take() {
                self.spare = Some(s);
            }
            return;
        };
        let q = Quat::from_mat3(&pose.rotation()).normalize();
        let tv = Vec3::from(pose.t_cm);
        let cfg = self.cfg;
        let restart = match &self.state {
            Some(s) => {
                let dt = rec.t - s.t;
                !(dt > 0.0 && dt <= MAX_GAP_S)
                    || rec.expression.as_ref().map_or(0, |e| e.len()) != s.weights.len()
            }
            None => true,
        };
        if restart {
            let mut s = self.state.take().or(self.spare.take()).unwrap_or(State {
                t: 0.0,
                rotation: Quat::IDENTITY,
                rotation_speed: Speed::default(),
                t_cm: Vec3::ZERO,
                translation_speed: Speed::default(),
                weights: Vec::new(),
                weight_speeds: Vec::new(),
            });
            s.t = rec.t;
            s.rotation = q;
            s.rotation_speed = Speed::default();
            s.t_cm = tv;
            s.translation_speed = Speed::default();
            s.weights.clear();
            s.weight_speeds.clear();
            if let Some(e) = &rec.expression {
                s.weights.extend(e.values().copied());
                s.weight_speeds.resize(e.len(), Speed::default());
            }
            self.state = Some(s);
            return;
        }
        let Some(s) = self.state.as_mut() else {
            return;
        };
        let dt = (rec.t - s.t) as f32;
        s.t = rec.t;
        // The rotation: its velocity is the rotation vector from the smoothed rotation to the
        // new one over dt.
        let q = if q.dot(s.rotation) < 0.0 { -q } else { q };
        let (axis, angle) = (q * s.rotation.inverse()).to_axis_angle();
        let a = s.rotation_speed.step(axis * angle / dt, dt, &cfg);
        s.rotation = s.rotation.slerp(q, a).normalize();
        // The translation, metres per second for the speed.
        let a = s
            .translation_speed
            .step((tv - s.t_cm) * 0.01 / dt, dt, &cfg);
        s.t_cm += a * (tv - s.t_cm);
        if let Some(e) = rec.expression.as_mut() {
            for ((w, sw), sp) in e
                .values_mut()
                .zip(s.weights.iter_mut())
                .zip(s.weight_speeds.iter_mut())
            {
                let a = sp.step(Vec3::X * ((*w - *sw) / dt), dt, &cfg);
                *sw += a * (*w - *sw);
                *w = *sw;
            }
        }
        *pose = PoseRecord::from_pose(&Pose {
            rotation: Mat3::from_quat(s.rotation),
            t_cm: s.t_cm,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(t: f64, yaw_deg: f32, jaw: f32) -> FrameRecord {
        let pose = Pose {
            rotation: Mat3::from_rotation_y(yaw_deg.to_radians()),
            t_cm: Vec3::new(0.0, 0.0, 50.0),
        };
        FrameRecord {
            t,
            pose: Some(PoseRecord::from_pose(&pose)),
            expression: Some([("jawOpen".to_string(), jaw)].into_iter().collect()),
            ..FrameRecord::default()
        }
    }

    #[test]
    fn parses_the_two_forms_and_rejects_the_rest() {
        assert_eq!(
            OneEuroConfig::parse("one-euro"),
            Ok(OneEuroConfig::default())
        );
        assert_eq!(
            OneEuroConfig::parse("one-euro:0.5,2"),
            Ok(OneEuroConfig {
                min_cutoff: 0.5,
                beta: 2.0
            })
        );
        for bad in ["kalman", "one-euro:1", "one-euro:a,b", "one-euro1,2"] {
            assert!(matches!(
                OneEuroConfig::parse(bad),
                Err(SmoothError::Syntax(_))
            ));
        }
        assert!(matches!(
            OneEuroConfig::parse("one-euro:0,1"),
            Err(SmoothError::Range { .. })
        ));
        assert!(matches!(
            OneEuroConfig::parse("one-euro:1,-1"),
            Err(SmoothError::Range { .. })
        ));
    }

    #[test]
    fn a_still_signal_loses_its_noise_and_a_step_is_followed() {
        let mut s = RecordSmoother::new(OneEuroConfig::default());
        // Noise of +-1 deg and +-0.05 about a still face: smoothed well under it.
        let mut out = Vec::new();
        for k in 0..60 {
            let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
            let mut r = record(k as f64 / 30.0, sign, 0.3 + 0.05 * sign);
            s.apply(&mut r);
            out.push(r);
        }
        let still = record(0.0, 0.0, 0.0).pose.unwrap();
        for r in &out[30..] {
            let off = r.pose.unwrap().angle_to(&still);
            assert!(off < 0.4, "{off} deg off");
            let jaw = r.expression.as_ref().unwrap()["jawOpen"];
            assert!((jaw - 0.3).abs() < 0.02, "jaw {jaw}");
        }
        // A turn of 60 deg/s is followed within a few degrees.
        let mut last = 0.0;
        for k in 60..90 {
            let yaw = (k - 60) as f32 * 2.0;
            let raw = record(k as f64 / 30.0, yaw, 0.3);
            let mut r = raw.clone();
            s.apply(&mut r);
            last = r.pose.unwrap().angle_to(&raw.pose.unwrap());
        }
        assert!(last < 6.0, "{last} deg behind at 60 deg/s");
    }

    #[test]
    fn a_record_without_a_face_restarts_the_filter() {
        let mut s = RecordSmoother::new(OneEuroConfig::default());
        for k in 0..10 {
            let mut r = record(k as f64 / 30.0, 0.0, 0.0);
            s.apply(&mut r);
        }
        let mut none = FrameRecord {
            t: 10.0 / 30.0,
            ..FrameRecord::default()
        };
        s.apply(&mut none);
        assert!(none.pose.is_none());
        let mut r = record(11.0 / 30.0, 40.0, 1.0);
        let raw = r.clone();
        s.apply(&mut r);
        assert!(r.pose.unwrap().angle_to(&raw.pose.unwrap()) < 1e-3);
        assert_eq!(r.expression.unwrap()["jawOpen"], 1.0);
    }
}
