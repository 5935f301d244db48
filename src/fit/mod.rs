//! Fitting the face model to images.
//!
//! [`landmarks`]: a fit of pose, a few identity modes and chosen expressions to 2D landmark points
//! (used to texture the model from photos, and as a geometric start).

pub mod detect;
pub mod gaze;
pub mod gram;
pub mod image;
pub mod jacobian;
pub mod landmarks;
pub mod params;
pub mod person;
pub mod pyramid;
pub mod solve;
