//! Landmark fit: pose, identity and (optionally) expression weights from 2D points.
//!
//! Parameterisation: rotation as a left-multiplied increment `R <- exp([w]x) R` (camera axes),
//! translation in cm, the first `n_identity` identity weights (unit-variance prior), and the chosen
//! expression weights (kept in [0, 1], with a weak pull toward 0). Energy:
//! `E = sum_i |proj(X_i) - target_i|^2 / sigma_px^2 + |w_id|^2 + expression_prior * |w_ex|^2`.
//! Levenberg-Marquardt on an analytic Jacobian (the points are linear in the weights). A step is
//! accepted only if it lowers `E`, so the result is never worse than the start.

use crate::model::{FaceModel, FaceParams, SurfacePoint};
use crate::render::Camera;
use glam::{Mat3, Vec2, Vec3};
use nalgebra::{DMatrix, DVector};

/// One 2D target for a point of the model surface.
#[derive(Clone, Copy, Debug)]
pub struct LandmarkTarget {
    pub point: SurfacePoint,
    /// Target position, pixels.
    pub px: Vec2,
    /// Relative weight (1 = normal).
    pub weight: f32,
}

/// Options of [`fit_landmarks`]. Each field's doc ends with its default (checked against
/// [`Default`] by `tests/doc_defaults.rs`).
#[derive(Clone, Debug)]
pub struct LandmarkFitOptions {
    /// Number of leading identity modes left free.
    /// Default: `12`.
    pub n_identity: usize,
    /// Indices of the expressions left free.
    /// Default: `[]` (none).
    pub expressions: Vec<usize>,
    /// Landmark noise, pixels: the scale of the data term.
    /// Default: `2.5`.
    pub sigma_px: f32,
    /// Weight of the pull of free expressions toward 0.
    /// Default: `1.0`.
    pub expression_prior: f32,
    /// Iterations at most.
    /// Default: `30`.
    pub iterations: usize,
}

impl Default for LandmarkFitOptions {
    fn default() -> Self {
        LandmarkFitOptions {
            n_identity: 12,
            expressions: Vec::new(),
            sigma_px: 2.5,
            expression_prior: 1.0,
            iterations: 30,
        }
    }
}

/// Result of a landmark fit.
#[derive(Clone, Debug)]
pub struct LandmarkFit {
    pub params: FaceParams,
    /// Final energy (see the module doc).
    pub energy: f32,
    /// Root mean square reprojection error, pixels.
    pub rms_px: f32,
    pub iterations: usize,
}

/// A surface point as `p(w) = base + sum_k w_k * dirs[k]` over the free modes.
struct LinearPoint {
    base: Vec3,
    dirs: Vec<Vec3>,
}

/// Pose from four or more targets of a roughly frontal face: rotation frontal, distance from the
/// spread of the points against the mean face's spread.
pub fn initial_pose(
    model: &FaceModel,
    cam: &Camera,
    targets: &[LandmarkTarget],
    params: &mut FaceParams,
) {
    let mut shape = Vec::new();
    model.shape_of(params, &mut shape);
    let pts: Vec<Vec3> = targets
        .iter()
        .map(|t| model.surface_point(&t.point, &shape))
        .collect();
    let n = targets.len().max(1) as f32;
    let c3 = pts.iter().copied().sum::<Vec3>() / n;
    let c2 = targets.iter().map(|t| t.px).sum::<Vec2>() / n;
    let s3: f32 = pts
        .iter()
        .map(|p| (p.truncate() - c3.truncate()).length())
        .sum::<f32>()
        / n;
    let s2: f32 = targets.iter().map(|t| (t.px - c2).length()).sum::<f32>() / n;
    let z = cam.fx * s3 / s2.max(1e-3);
    params.pose.rotation = crate::model::FRONTAL;
    // Place the landmark centroid on the ray through the 2D centroid at that depth.
    let ray = cam.pixel_ray(c2);
    let c_cam = ray * (z + c3.z);
    params.pose.t_cm = c_cam - params.pose.rotation * c3;
}

/// The angle (radians, clockwise on screen) by which `targets` are turned in the image from
/// `params`' projections of their surface points: the 2D least-squares rotation between the
/// two sets about their centroids.
pub fn in_plane_angle(
    model: &FaceModel,
    cam: &Camera,
    targets: &[LandmarkTarget],
    params: &FaceParams,
) -> f32 {
    let mut shape = Vec::new();
    model.shape_of(params, &mut shape);
    let projected: Vec<Vec2> = targets
        .iter()
        .map(|t| cam.project(params.pose.apply(model.surface_point(&t.point, &shape))))
        .collect();
    let n = targets.len().max(1) as f32;
    let ca = projected.iter().copied().sum::<Vec2>() / n;
    let cb = targets.iter().map(|t| t.px).sum::<Vec2>() / n;
    let (mut sin, mut cos) = (0.0f32, 0.0f32);
    for (a, t) in projected.iter().zip(targets) {
        let (a, b) = (*a - ca, t.px - cb);
        sin += a.perp_dot(b);
        cos += a.dot(b);
    }
    sin.atan2(cos)
}

fn skew(v: Vec3) -> Mat3 {
    Mat3::from_cols(
        Vec3::new(0.0, v.z, -v.y),
        Vec3::new(-v.z, 0.0, v.x),
        Vec3::new(v.y, -v.x, 0.0),
    )
}

/// A fit's start from detected points alone: the mean face at [`initial_pose`], turned in the
/// image plane by the points' own angle where that passes a quarter turn
/// ([`in_plane_angle`]), then its pose and the default number of leading identity modes
/// fitted to the points with noise scale `sigma_px` ([`fit_landmarks`]). The start of the
/// tracker's acquisition from the landmarks and of the single-image fit from points.
///
/// From the frontal start the fit finds faces turned in the image plane by up to 135 degrees
/// (a London photo turned by 45, 90 and 135), but not an upside-down one: there it ends on
/// an upright face over the eyes. Under a quarter turn the frontal start is kept, so that the
/// fits of upright faces do not change.
pub fn start_from_points(
    model: &FaceModel,
    cam: &Camera,
    targets: &[LandmarkTarget],
    sigma_px: f32,
) -> LandmarkFit {
    let mut start = model.neutral_params(50.0);
    initial_pose(model, cam, targets, &mut start);
    let angle = in_plane_angle(model, cam, targets, &start);
    if angle.abs() > std::f32::consts::FRAC_PI_2 {
        start.pose = start.pose.turned(Vec3::Z * angle);
    }
    fit_landmarks(
        model,
        cam,
        targets,
        &start,
        &LandmarkFitOptions {
            sigma_px,
            ..LandmarkFitOptions::default()
        },
    )
}

/// Fits `start`'s pose, leading identity and chosen expression weights to the targets.
pub fn fit_landmarks(
    model: &FaceModel,
    cam: &Camera,
    targets: &[LandmarkTarget],
    start: &FaceParams,
    opts: &LandmarkFitOptions,
) -> LandmarkFit {
    let nid = opts.n_identity.min(model.identity.len());
    let nex = opts.expressions.len();
    let np = 6 + nid + nex;
    let lin: Vec<LinearPoint> = targets
        .iter()
        .map(|t| {
            let tri = model.triangles[t.point.triangle as usize];
            let blend = |vs: &[Vec3]| -> Vec3 {
                (0..3).map(|c| vs[tri[c] as usize] * t.point.bary[c]).sum()
            };
            LinearPoint {
                base: blend(&model.mean),
                dirs: (0..nid)
                    .map(|k| blend(&model.identity[k]))
                    .chain(
                        opts.expressions
                            .iter()
                            .map(|&j| blend(&model.expression[j])),
                    )
                    .collect(),
            }
        })
        .collect();
    // Fixed part of the shape (weights not being fitted).
    let mut fixed_id = start.identity.clone();
    fixed_id.iter_mut().take(nid).for_each(|w| *w = 0.0);
    let mut fixed_ex = start.expression.clone();
    for &j in &opts.expressions {
        if let Some(w) = fixed_ex.get_mut(j) {
            *w = 0.0;
        }
    }
    let mut fixed_shape = Vec::new();
    model.shape(&fixed_id, &fixed_ex, &start.gaze_deg, &mut fixed_shape);
    let mut mean_shape = Vec::new();
    model.shape(&[], &[], &start.gaze_deg, &mut mean_shape);
    let offsets: Vec<Vec3> = targets
        .iter()
        .map(|t| {
            model.surface_point(&t.point, &fixed_shape) - model.surface_point(&t.point, &mean_shape)
        })
        .collect();

    let mut rot = start.pose.rotation;
    let mut tr = start.pose.t_cm;
    let mut w: Vec<f32> = (0..nid)
        .map(|k| start.identity.get(k).copied().unwrap_or(0.0))
        .chain(
            opts.expressions
                .iter()
                .map(|&j| start.expression.get(j).copied().unwrap_or(0.0)),
        )
        .collect();
    let inv_s = 1.0 / opts.sigma_px;
    let energy = |rot: Mat3, tr: Vec3, w: &[f32]| -> (f32, f32) {
        let mut data = 0.0;
        let mut sq = 0.0;
        for ((lp, t), off) in lin.iter().zip(targets).zip(&offsets) {
            let p = lp.base + *off + lp.dirs.iter().zip(w).map(|(d, &x)| *d * x).sum::<Vec3>();
            let e = cam.project(rot * p + tr) - t.px;
            data += t.weight * e.length_squared() * inv_s * inv_s;
            sq += e.length_squared();
        }
        let prior: f32 = w[..nid].iter().map(|x| x * x).sum::<f32>()
            + opts.expression_prior * w[nid..].iter().map(|x| x * x).sum::<f32>();
        (data + prior, (sq / targets.len().max(1) as f32).sqrt())
    };
    let (mut e_cur, mut rms) = energy(rot, tr, &w);
    let mut lambda = 1e-3f64;
    let mut it = 0;
    while it < opts.iterations {
        it += 1;
        let mut jtj = DMatrix::<f64>::zeros(np, np);
        let mut jtr = DVector::<f64>::zeros(np);
        let mut row = vec![[0.0f64; 2]; np];
        for ((lp, t), off) in lin.iter().zip(targets).zip(&offsets) {
            let p = lp.base + *off + lp.dirs.iter().zip(&w).map(|(d, &x)| *d * x).sum::<Vec3>();
            let rp = rot * p;
            let x = rp + tr;
            let e = cam.project(x) - t.px;
            let iz = 1.0 / x.z;
            // d proj / d X
            let du = Vec3::new(cam.fx * iz, 0.0, -cam.fx * x.x * iz * iz);
            let dv = Vec3::new(0.0, cam.fy * iz, -cam.fy * x.y * iz * iz);
            let dxdw = -skew(rp); // d X / d omega
            for a in 0..3 {
                row[a] = [du.dot(dxdw.col(a)) as f64, dv.dot(dxdw.col(a)) as f64];
                let ea = [Vec3::X, Vec3::Y, Vec3::Z][a];
                row[3 + a] = [du.dot(ea) as f64, dv.dot(ea) as f64];
            }
            for (k, d) in lp.dirs.iter().enumerate() {
                let rd = rot * *d;
                row[6 + k] = [du.dot(rd) as f64, dv.dot(rd) as f64];
            }
            let s = (t.weight * inv_s * inv_s) as f64;
            for a in 0..np {
                jtr[a] += s * (row[a][0] * e.x as f64 + row[a][1] * e.y as f64);
                for b in a..np {
                    jtj[(a, b)] += s * (row[a][0] * row[b][0] + row[a][1] * row[b][1]);
                }
            }
        }
        for a in 0..np {
            for b in 0..a {
                jtj[(a, b)] = jtj[(b, a)];
            }
        }
        for k in 0..nid + nex {
            let pw = if k < nid {
                1.0
            } else {
                opts.expression_prior as f64
            };
            jtj[(6 + k, 6 + k)] += pw;
            jtr[6 + k] += pw * w[k] as f64;
        }
        let mut improved = false;
        for _ in 0..8 {
            let mut a = jtj.clone();
            for d in 0..np {
                a[(d, d)] += lambda * (jtj[(d, d)] + 1e-6);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-&jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let om = Vec3::new(step[0] as f32, step[1] as f32, step[2] as f32);
            let rot_n = if om.length() > 0.0 {
                Mat3::from_axis_angle(om.normalize(), om.length()) * rot
            } else {
                rot
            };
            let tr_n = tr + Vec3::new(step[3] as f32, step[4] as f32, step[5] as f32);
            let mut w_n = w.clone();
            for k in 0..nid + nex {
                w_n[k] += step[6 + k] as f32;
                if k >= nid {
                    w_n[k] = w_n[k].clamp(0.0, 1.0);
                }
            }
            let (e_n, rms_n) = energy(rot_n, tr_n, &w_n);
            if e_n < e_cur {
                let gain = (e_cur - e_n) / e_cur.max(1e-12);
                rot = super::params::orthonormal(rot_n);
                tr = tr_n;
                w = w_n;
                e_cur = e_n;
                rms = rms_n;
                lambda = (lambda * 0.3).max(1e-7);
                improved = gain > 1e-6;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let mut params = start.clone();
    params.pose.rotation = rot;
    params.pose.t_cm = tr;
    for (x, &v) in params.identity.iter_mut().zip(&w[..nid]) {
        *x = v;
    }
    for (i, &j) in opts.expressions.iter().enumerate() {
        if let Some(x) = params.expression.get_mut(j) {
            *x = w[nid + i];
        }
    }
    LandmarkFit {
        params,
        energy: e_cur,
        rms_px: rms,
        iterations: it,
    }
}
