//! facetrack: real-time 3D face tracking by analysis-by-synthesis.
//!
//! The pipeline, one room each: [`capture`] (frames in), [`model`] (the statistical face model and
//! its file format; a leaf), [`render`] (our software renderer), [`fit`] (fitting the model to
//! images), [`builder`] (building the model file from the raw data, above render and fit),
//! [`synth`] (ground-truth video), [`pipeline`] (the threaded tracker), [`output`] (records and
//! files out), [`progress`] (how far long work got).
//!
//! Conventions: model units are centimetres; the camera is OpenCV-style (x right, y down,
//! z forward); pixel centres are at integer coordinates; transforms are named `dst_from_src`.

pub mod capture;
pub mod model;
pub mod output;

pub mod aaaam;
pub mod builder;
pub mod eval;
pub mod fit;
pub mod frontend;
pub mod pipeline;
pub mod progress;
pub mod render;
pub mod synth;
