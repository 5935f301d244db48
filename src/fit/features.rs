//! The feature term of the fit: detected 2D points against fixed points of the model's surface.
//!
//! The photometric term alone has its minimum away from the truth when the image holds more skin
//! than the model covers (scalp, ears, neck): the model can slide over it at little cost. Points
//! found by a learned landmark model pin the face where it is, and the photometric term keeps
//! the job of what those points do not see well (expressions, gaze, blinks, light). Energy, added
//! to the fit's ([`super::solve`]):
//!
//! ```text
//! E_f = weight / sum_i w_i * sum_i w_i * rho(|proj(X_i) - target_i| / sigma_px)
//! ```
//!
//! with `rho` the Huber function at [`FeatureOptions::huber`] (so a point's cost is
//! `(e / sigma_px)^2 / 2` while it is near its target, as a colour channel's is in the data term,
//! and a wrong detection pulls with a bounded force), `X_i` the target's surface point on the
//! current shape, in camera coordinates. Like the data term's, its normal equations are the
//! energy's own derivatives (not halved). Its
//! Gauss-Newton normal equations are analytic: the points are linear in the identity and
//! expression weights, the lid shapes follow the gaze ([`crate::model::lid_weights`]), and the
//! rotation turns about [`FACE_CENTRE`] as [`crate::model::Pose::turned`] does.

use super::landmarks::LandmarkTarget;
use super::params::Layout;
use super::solve::{huber, huber_weight};
use crate::model::{FACE_CENTRE, FaceModel, FaceParams, SurfacePoint, lid_weight_derivatives};
use crate::render::Camera;
use glam::{Vec2, Vec3};

/// Settings of the feature term. Each field's doc ends with its default.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FeatureOptions {
    /// Weight of the term against the photometric data term (the mean over the grid pixels of
    /// their channels' Huber costs): at 1, points off by `sigma_px` cost as much as a pixel
    /// whose three channels are off by the colour noise scale, over three. 0 switches the
    /// term off.
    /// Default: `0`.
    pub weight: f32,
    /// Noise scale of a detected point, pixels of the full image.
    /// Default: `2`.
    pub sigma_px: f32,
    /// Huber threshold, in units of `sigma_px`: a point further off pulls with a bounded force.
    /// Default: `3`.
    pub huber: f32,
    /// Whether the term pulls on the gaze (through the lid shapes that follow it). Off, its
    /// gaze columns are left out of the normal equations, so that the gaze comes from the
    /// photometric term alone: the detected eye contours are a pixel or two off, and through
    /// the lids they would turn the eyes.
    /// Default: `false`.
    pub gaze: bool,
}

/// How far the head turns before the front-end's points scatter twice as much (in variance)
/// as in a frontal view, degrees of yaw. Measured on renders of the kind the correspondence
/// table is made from (our renderer, random people, faces 75-130 px between the outer eye
/// corners): the rms distance of the points 17-67 from their surface points, over the face's
/// unforeshortened eye-corner distance, is 0.0175 at |yaw| 0-10, 0.023 at 20-30, 0.027 at
/// 30-40 and 0.037 at 40-50 degrees; `1 + (yaw / 27)^2` follows those variances within their
/// spread ([`weight_at_yaw`] counts the yaw from [`FRONTAL_YAW_DEG`]). `tests/features.rs`
/// measures it again.
pub const POINT_NOISE_YAW_DEG: f32 = 27.0;

/// The feature term's weight for a face at `yaw_deg`:
/// `weight / (1 + ((|yaw| - FRONTAL_YAW_DEG) / noise_yaw_deg)^2)` beyond [`FRONTAL_YAW_DEG`],
/// `weight` within it: the weight over the points' variance at that yaw relative to a frontal
/// view, so that the points pull as far as they can be trusted and the photometric term takes
/// over as the head turns. The yaw is fixed for a fit (the tracker's prediction), never that of
/// the state being fitted: the energy must not fall by turning. An infinite `noise_yaw_deg`
/// keeps `weight`.
pub fn weight_at_yaw(weight: f32, yaw_deg: f32, noise_yaw_deg: f32) -> f32 {
    let t = (yaw_deg.abs() - FRONTAL_YAW_DEG).max(0.0) / noise_yaw_deg;
    weight / (1.0 + t * t)
}

/// A yaw, degrees either way, within which [`weight_at_yaw`] keeps the full weight: the points'
/// scatter does not grow measurably there (0.0175 of the eye-corner distance at |yaw| 0-10,
/// 0.019 at 10-20), and a frontal face is then tracked exactly as with a constant weight (a
/// weight changed by a few parts in ten thousand sends a still face on another course).
pub const FRONTAL_YAW_DEG: f32 = 5.0;

impl Default for FeatureOptions {
    fn default() -> Self {
        FeatureOptions {
            weight: 0.0,
            sigma_px: 2.0,
            huber: 3.0,
            gaze: false,
        }
    }
}

/// The detected points of one frame and the scratch the term's normal equations use. Made once
/// and refilled per frame: with its capacity reached, nothing here allocates.
#[derive(Clone, Debug, Default)]
pub struct FeatureTerm {
    targets: Vec<LandmarkTarget>,
    /// The derivative of a point's projection (u row, then v row) by each free parameter.
    du: Vec<f32>,
    dv: Vec<f32>,
}

impl FeatureTerm {
    pub fn new() -> FeatureTerm {
        FeatureTerm::default()
    }

    /// Room for `targets` points and `params` free parameters, so that later frames allocate
    /// nothing.
    pub fn reserve(&mut self, targets: usize, params: usize) {
        self.targets
            .reserve(targets.saturating_sub(self.targets.len()));
        if self.du.len() < params {
            self.du.resize(params, 0.0);
            self.dv.resize(params, 0.0);
        }
    }

    /// Replaces the targets (an empty list switches the term off for the frame).
    pub fn set_targets(&mut self, targets: impl IntoIterator<Item = LandmarkTarget>) {
        self.targets.clear();
        self.targets
            .extend(targets.into_iter().filter(|t| t.weight > 0.0));
    }

    pub fn clear(&mut self) {
        self.targets.clear();
    }

    pub fn targets(&self) -> &[LandmarkTarget] {
        &self.targets
    }

    /// Whether the term adds anything under `opts`.
    pub fn active(&self, opts: &FeatureOptions) -> bool {
        opts.weight > 0.0 && !self.targets.is_empty()
    }

    fn total_weight(&self) -> f32 {
        self.targets.iter().map(|t| t.weight).sum::<f32>().max(1e-6)
    }

    /// The term's energy at the state whose vertex positions are `shape` (model cm) and whose
    /// pose is `p.pose`, seen through `cam` (full-image pixels).
    pub fn energy(
        &self,
        model: &FaceModel,
        shape: &[Vec3],
        p: &FaceParams,
        cam: &Camera,
        opts: &FeatureOptions,
    ) -> f32 {
        if !self.active(opts) {
            return 0.0;
        }
        let mut e = 0.0f32;
        for t in &self.targets {
            let x = p.pose.apply(model.surface_point(&t.point, shape));
            let d = (project(cam, x) - t.px).length() / opts.sigma_px;
            e += t.weight * huber(d, opts.huber);
        }
        opts.weight * e / self.total_weight()
    }

    /// Root mean square distance, pixels, between the targets and their points at the state.
    pub fn rms_px(&self, model: &FaceModel, shape: &[Vec3], p: &FaceParams, cam: &Camera) -> f32 {
        self.rms_px_at(model, shape, &p.pose, cam)
    }

    fn rms_px_at(
        &self,
        model: &FaceModel,
        shape: &[Vec3],
        pose: &crate::model::Pose,
        cam: &Camera,
    ) -> f32 {
        if self.targets.is_empty() {
            return 0.0;
        }
        let sq: f32 = self
            .targets
            .iter()
            .map(|t| {
                let x = pose.apply(model.surface_point(&t.point, shape));
                (project(cam, x) - t.px).length_squared()
            })
            .sum();
        (sq / self.targets.len() as f32).sqrt()
    }

    /// Adds the term's Gauss-Newton normal equations at the state (`shape`, `p`) to `h`
    /// (`layout.n` x `layout.n`, row-major) and `g` (the energy's gradient, halved), as the
    /// solver lays them out.
    #[allow(clippy::too_many_arguments)]
    pub fn add_normal_equations(
        &mut self,
        model: &FaceModel,
        shape: &[Vec3],
        p: &FaceParams,
        layout: &Layout,
        cam: &Camera,
        opts: &FeatureOptions,
        h: &mut [f64],
        g: &mut [f64],
    ) {
        if !self.active(opts) {
            return;
        }
        let n = layout.n;
        if self.du.len() < n {
            self.du.resize(n, 0.0);
            self.dv.resize(n, 0.0);
        }
        let scale = opts.weight / self.total_weight();
        let inv_s2 = 1.0 / (opts.sigma_px * opts.sigma_px);
        let rot = p.pose.rotation;
        let centre_cam = rot * FACE_CENTRE;
        for ti in 0..self.targets.len() {
            let t = self.targets[ti];
            let x_model = model.surface_point(&t.point, shape);
            let x = rot * x_model + p.pose.t_cm;
            let e = project(cam, x) - t.px;
            let omega = huber_weight(e.length() / opts.sigma_px, opts.huber);
            // d (u, v) / d X_cam.
            let iz = 1.0 / x.z;
            let ju = Vec3::new(cam.fx * iz, 0.0, -cam.fx * x.x * iz * iz);
            let jv = Vec3::new(0.0, cam.fy * iz, -cam.fy * x.y * iz * iz);
            let (du, dv) = (&mut self.du[..n], &mut self.dv[..n]);
            du.fill(0.0);
            dv.fill(0.0);
            let mut put = |i: usize, d_cam: Vec3| {
                du[i] = ju.dot(d_cam);
                dv[i] = jv.dot(d_cam);
            };
            for (k, i) in layout.identity.clone().enumerate() {
                put(i, rot * blend(&model.identity[k], model, &t.point));
            }
            for (k, i) in layout.expression.clone().enumerate() {
                if !layout.is_lid(k) {
                    put(i, rot * blend(&model.expression[k], model, &t.point));
                }
            }
            if opts.gaze
                && let (false, Some(lids)) = (layout.gaze.is_empty(), layout.lids)
            {
                for (eye, idx) in lids.iter().enumerate() {
                    let dw = lid_weight_derivatives(p.gaze_deg[eye]);
                    for axis in 0..2 {
                        let d: Vec3 = idx
                            .iter()
                            .zip(&dw)
                            .filter(|(_, d)| d[axis] != 0.0)
                            .map(|(&j, d)| blend(&model.expression[j], model, &t.point) * d[axis])
                            .sum();
                        put(layout.gaze.start + 2 * eye + axis, rot * d);
                    }
                }
            }
            if !layout.rotation.is_empty() {
                // X_cam = exp([w]x) R (X - c) + R c + t: d X_cam / d w_a = e_a x (R X - R c).
                let arm = rot * x_model - centre_cam;
                for (a, axis) in [Vec3::X, Vec3::Y, Vec3::Z].into_iter().enumerate() {
                    put(layout.rotation.start + a, axis.cross(arm));
                    put(layout.translation.start + a, axis);
                }
            }
            let s = (scale * t.weight * omega * inv_s2) as f64;
            let (ex, ey) = (e.x as f64, e.y as f64);
            for a in 0..n {
                let (ua, va) = (du[a] as f64, dv[a] as f64);
                if ua == 0.0 && va == 0.0 {
                    continue;
                }
                g[a] += s * (ua * ex + va * ey);
                let row = &mut h[a * n..(a + 1) * n];
                for b in 0..n {
                    row[b] += s * (ua * du[b] as f64 + va * dv[b] as f64);
                }
            }
        }
    }
}

impl FeatureTerm {
    /// Moves every target with its surface point (on `shape`) from pose `from` to pose `to`:
    /// points found on an earlier frame, carried by the motion the tracker predicts since
    /// then, keep what they said about the model's fit there (their offset from its points)
    /// instead of pulling the face back to where it was.
    pub fn carry(
        &mut self,
        model: &FaceModel,
        shape: &[Vec3],
        from: &crate::model::Pose,
        to: &crate::model::Pose,
        cam: &Camera,
    ) {
        for t in &mut self.targets {
            let x = model.surface_point(&t.point, shape);
            t.px += project(cam, to.apply(x)) - project(cam, from.apply(x));
        }
    }

    /// Moves `pose` (the shape `shape` held) to the targets by at most `iterations`
    /// Levenberg-Marquardt steps on the points alone, Huber-weighted as the term is (noise
    /// scale `sigma_px`, threshold `huber`), the rotation turned about [`FACE_CENTRE`]; a step
    /// is kept only if it lowers that energy, so the pose is never moved further from the
    /// points. Returns the points' rms distance, pixels, at the pose it ends at. For a start
    /// the points place far off (a fast turn between frames, a low frame rate): a few
    /// microseconds a step, on the stack.
    #[allow(clippy::too_many_arguments)]
    pub fn fit_pose(
        &self,
        model: &FaceModel,
        shape: &[Vec3],
        pose: &mut crate::model::Pose,
        cam: &Camera,
        sigma_px: f32,
        huber_at: f32,
        iterations: usize,
    ) -> f32 {
        type M6 = nalgebra::Matrix6<f64>;
        type V6 = nalgebra::Vector6<f64>;
        let energy = |pose: &crate::model::Pose| -> f64 {
            self.targets
                .iter()
                .map(|t| {
                    let x = pose.apply(model.surface_point(&t.point, shape));
                    let d = (project(cam, x) - t.px).length() / sigma_px;
                    (t.weight * huber(d, huber_at)) as f64
                })
                .sum()
        };
        if self.targets.is_empty() {
            return 0.0;
        }
        let mut e = energy(pose);
        let mut lambda = 1e-3;
        let inv_s2 = 1.0 / (sigma_px * sigma_px) as f64;
        for _ in 0..iterations {
            let (mut h, mut g) = (M6::zeros(), V6::zeros());
            let centre_cam = pose.rotation * FACE_CENTRE;
            for t in &self.targets {
                let x_model = model.surface_point(&t.point, shape);
                let x = pose.rotation * x_model + pose.t_cm;
                let r = project(cam, x) - t.px;
                let omega = huber_weight(r.length() / sigma_px, huber_at) as f64;
                let iz = 1.0 / x.z;
                let ju = Vec3::new(cam.fx * iz, 0.0, -cam.fx * x.x * iz * iz);
                let jv = Vec3::new(0.0, cam.fy * iz, -cam.fy * x.y * iz * iz);
                let arm = pose.rotation * x_model - centre_cam;
                let (mut du, mut dv) = (V6::zeros(), V6::zeros());
                for (a, axis) in [Vec3::X, Vec3::Y, Vec3::Z].into_iter().enumerate() {
                    du[a] = ju.dot(axis.cross(arm)) as f64;
                    dv[a] = jv.dot(axis.cross(arm)) as f64;
                    du[3 + a] = ju.dot(axis) as f64;
                    dv[3 + a] = jv.dot(axis) as f64;
                }
                let s = t.weight as f64 * omega * inv_s2;
                h += s * (du * du.transpose() + dv * dv.transpose());
                g += s * (du * r.x as f64 + dv * r.y as f64);
            }
            let mut improved = false;
            while lambda < 1e6 {
                let mut a = h;
                for i in 0..6 {
                    a[(i, i)] += lambda * h[(i, i)].max(1e-9);
                }
                let Some(step) = a.cholesky().map(|c| -c.solve(&g)) else {
                    lambda *= 10.0;
                    continue;
                };
                let w = Vec3::new(step[0] as f32, step[1] as f32, step[2] as f32);
                let mut trial = pose.turned(w);
                trial.t_cm += Vec3::new(step[3] as f32, step[4] as f32, step[5] as f32);
                let e_trial = energy(&trial);
                if e_trial.is_finite() && e_trial < e {
                    (*pose, e) = (trial, e_trial);
                    lambda = (lambda * 0.1).max(1e-7);
                    improved = true;
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        self.rms_px_at(model, shape, pose, cam)
    }
}

/// `modes`' (one vertex displacement per mesh vertex) value at the surface point.
#[inline]
fn blend(mode: &[Vec3], model: &FaceModel, sp: &SurfacePoint) -> Vec3 {
    let t = model.triangles[sp.triangle as usize];
    mode[t[0] as usize] * sp.bary[0]
        + mode[t[1] as usize] * sp.bary[1]
        + mode[t[2] as usize] * sp.bary[2]
}

/// The pinhole projection, full-image pixels (pixel centres at integer coordinates).
#[inline]
fn project(cam: &Camera, x: Vec3) -> Vec2 {
    cam.project(x)
}
