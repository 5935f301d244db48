//! `--csv FILE`: the records as CSV, one row per record, for spreadsheets and pandas.
//!
//! The columns are fixed by the model (not by the first record), in this order; a field a
//! record lacks (no face, no calibration yet) is an empty cell:
//!
//! | columns | what |
//! |---|---|
//! | `frame`, `t` | the frame's number and capture time, seconds |
//! | `state`, `confidence`, `residual` | the tracker's (see the JSON record) |
//! | `yaw_deg`, `pitch_deg`, `roll_deg` | the head's Euler angles |
//! | `tx_cm`, `ty_cm`, `tz_cm` | the model origin in the camera frame (OpenCV axes), cm |
//! | `r00` ... `r22` | `cam_from_model`, row by row |
//! | `gaze_left_yaw_deg`, `gaze_left_pitch_deg`, `gaze_right_yaw_deg`, `gaze_right_pitch_deg` | the eyes (the subject's left and right) |
//! | one per expression, by its name (`browDown_L`, ..., `noseSneer_R`) | the weights |
//! | `neutral_calibration` | 1 on the frames that made the resting expression, else 0 |
//! | `cal_` + each expression's name | `expression_calibrated` |
//! | `lm0_x`, `lm0_y`, ..., `lm67_x`, `lm67_y` | the 68 landmarks, pixels (pixel centres at integer coordinates) |
//! | `lm0_visible`, ..., `lm67_visible` | 1 where the landmark is visible, else 0 |
//!
//! Identity, texture and light stay in the JSON records only.

use super::record::FrameRecord;
use std::io::Write;

/// Landmarks per record.
const LANDMARKS: usize = 68;

/// Writes records as CSV rows under a header made from the model's expression names.
pub struct CsvWriter<W: Write> {
    out: ::csv::Writer<W>,
    expressions: Vec<String>,
    row: Vec<String>,
}

impl<W: Write> CsvWriter<W> {
    /// Writes the header for a model with `expression_names`.
    pub fn new(out: W, expression_names: &[String]) -> ::csv::Result<CsvWriter<W>> {
        let mut out = ::csv::Writer::from_writer(out);
        out.write_record(header(expression_names))?;
        Ok(CsvWriter {
            out,
            expressions: expression_names.to_vec(),
            row: Vec::new(),
        })
    }

    /// Writes one record's row.
    pub fn write(&mut self, rec: &FrameRecord) -> ::csv::Result<()> {
        let row = &mut self.row;
        row.clear();
        let num = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
        row.push(rec.frame.to_string());
        row.push(rec.t.to_string());
        let fit = rec.fit.as_ref();
        row.push(fit.and_then(|f| f.state.clone()).unwrap_or_default());
        row.push(num(fit.map(|f| f.confidence as f64)));
        row.push(num(fit.and_then(|f| f.residual).map(f64::from)));
        let pose = rec.pose.as_ref();
        for v in [
            pose.map(|p| p.euler_deg.yaw),
            pose.map(|p| p.euler_deg.pitch),
            pose.map(|p| p.euler_deg.roll),
        ] {
            row.push(num(v.map(f64::from)));
        }
        for i in 0..3 {
            row.push(num(pose.map(|p| p.t_cm[i] as f64)));
        }
        for i in 0..3 {
            for j in 0..3 {
                row.push(num(pose.map(|p| p.r[i][j] as f64)));
            }
        }
        let gaze = rec.gaze_deg.as_ref();
        for v in [
            gaze.map(|g| g.left[0]),
            gaze.map(|g| g.left[1]),
            gaze.map(|g| g.right[0]),
            gaze.map(|g| g.right[1]),
        ] {
            row.push(num(v.map(f64::from)));
        }
        for name in &self.expressions {
            let v = rec.expression.as_ref().and_then(|e| e.get(name));
            row.push(num(v.map(|&v| v as f64)));
        }
        row.push(if rec.neutral_calibration { "1" } else { "0" }.to_string());
        for name in &self.expressions {
            let v = rec.expression_calibrated.as_ref().and_then(|e| e.get(name));
            row.push(num(v.map(|&v| v as f64)));
        }
        let lm = rec.landmarks68_px.as_ref();
        for i in 0..LANDMARKS {
            let p = lm.and_then(|l| l.get(i));
            row.push(num(p.map(|p| p[0] as f64)));
            row.push(num(p.map(|p| p[1] as f64)));
        }
        let vis = rec.landmarks68_visible.as_ref();
        for i in 0..LANDMARKS {
            let v = vis.and_then(|v| v.get(i));
            row.push(v.map_or(String::new(), |&v| if v { "1" } else { "0" }.to_string()));
        }
        self.out.write_record(&*row)
    }

    /// Flushes what was written.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

/// The column names, in order, for a model with `expression_names`.
pub fn header(expression_names: &[String]) -> Vec<String> {
    let mut h: Vec<String> = [
        "frame",
        "t",
        "state",
        "confidence",
        "residual",
        "yaw_deg",
        "pitch_deg",
        "roll_deg",
        "tx_cm",
        "ty_cm",
        "tz_cm",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for i in 0..3 {
        for j in 0..3 {
            h.push(format!("r{i}{j}"));
        }
    }
    for s in [
        "gaze_left_yaw_deg",
        "gaze_left_pitch_deg",
        "gaze_right_yaw_deg",
        "gaze_right_pitch_deg",
    ] {
        h.push(s.to_string());
    }
    h.extend(expression_names.iter().cloned());
    h.push("neutral_calibration".to_string());
    h.extend(expression_names.iter().map(|n| format!("cal_{n}")));
    for i in 0..LANDMARKS {
        h.push(format!("lm{i}_x"));
        h.push(format!("lm{i}_y"));
    }
    for i in 0..LANDMARKS {
        h.push(format!("lm{i}_visible"));
    }
    h
}
