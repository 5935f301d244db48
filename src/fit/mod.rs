//! Fitting the face model to images.
//!
//! [`landmarks`]: a fit of pose, a few identity modes and chosen expressions to 2D landmark points
//! (used to texture the model from photos, and as a geometric start).

pub mod confidence;
pub mod detect;
pub mod features;
pub mod gaze;
pub mod gram;
pub mod image;
pub mod jacobian;
pub mod landmarks;
pub mod params;
pub mod person;
pub mod pyramid;
pub mod solve;

/// Whether the CPU has AVX2 and FMA (checked at run time, cached by std): the hot kernels of
/// the fit are also compiled for them (the Gram matrix's tiles, the Jacobian and its per-frame
/// preparation) and dispatched on this.
#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn has_avx2_fma() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}
