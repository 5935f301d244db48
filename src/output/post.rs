//! What happens to the tracker's records on their way out, in this order: smoothing
//! ([`super::smooth`], `--smooth`), then the neutral calibration ([`super::neutral`],
//! `--calibrate-neutral`, so that it learns from and corrects the smoothed weights). Every
//! output (`--out`, `--csv`, `--vmc`, `--osf`) gets the same processed record.

use super::neutral::{CalibrationError, NeutralCalibration};
use super::record::FrameRecord;
use super::smooth::{OneEuroConfig, RecordSmoother};

/// The record processing a run asks for (none by default).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PostConfig {
    /// `--smooth one-euro[:MIN_CUTOFF,BETA]`.
    /// Default: `None` (off).
    pub smooth: Option<OneEuroConfig>,
    /// `--calibrate-neutral SECONDS`.
    /// Default: `None` (off).
    pub calibrate_neutral_s: Option<f64>,
}

/// Processes records one after the other.
pub struct RecordPost {
    smoother: Option<RecordSmoother>,
    neutral: Option<NeutralCalibration>,
    work: FrameRecord,
}

impl RecordPost {
    pub fn new(cfg: &PostConfig) -> Result<RecordPost, CalibrationError> {
        Ok(RecordPost {
            smoother: cfg.smooth.map(RecordSmoother::new),
            neutral: cfg
                .calibrate_neutral_s
                .map(NeutralCalibration::new)
                .transpose()?,
            work: FrameRecord::default(),
        })
    }

    /// Whether records pass unchanged.
    pub fn is_identity(&self) -> bool {
        self.smoother.is_none() && self.neutral.is_none()
    }

    /// The processed record of `rec` (`rec` itself when nothing is asked for).
    pub fn process<'a>(&'a mut self, rec: &'a FrameRecord) -> &'a FrameRecord {
        if self.is_identity() {
            return rec;
        }
        self.work.clone_from(rec);
        if let Some(s) = &mut self.smoother {
            s.apply(&mut self.work);
        }
        if let Some(n) = &mut self.neutral {
            n.apply(&mut self.work);
        }
        &self.work
    }

    /// The person's neutral head position (camera cm) once the calibration is complete.
    pub fn neutral_t_cm(&self) -> Option<[f32; 3]> {
        self.neutral
            .as_ref()
            .and_then(|n| n.neutral_t_cm())
            .map(|v| v.to_array())
    }
}
