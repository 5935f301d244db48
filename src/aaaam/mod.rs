//! The automatic artificial active appearance model (AAAAM, thesis section 5.2), in the linear
//! predictor form: around a state, render the model under many random pose perturbations, sample
//! the rendered image at a set of surface points projected with the perturbed estimate, and learn
//! the linear relation from the sampled-appearance residual to the 3D parameter error.
//!
//! - Landmarks: a regular 2D grid laid over the render of the state (every `grid_step_px`), each
//!   grid pixel turned into the surface point under it; only points whose triangle stays visible
//!   in at least `keep_visible` of the perturbed renders are kept (the thesis's "triangles seen in
//!   most renders").
//! - Appearance: the colours at the points, each channel normalised to zero mean and unit
//!   variance over the points (so gain and offset of the light do not matter); the residual is
//!   that vector minus the state's own.
//! - The relation: ridge regression `delta = A r` from residuals to the pose error of the
//!   estimate (rotation increment about the face centre in radians, translation of the face
//!   centre relative to its depth), learnt from
//!   perturbations of random people (identity, texture, light and mild expressions drawn from
//!   the priors), so that the person's own appearance is not mistaken for a pose error.
//! - Fitting: predict, correct (damped), repeat while the predicted correction shrinks.
//!
//! What the thesis also does and this does not (yet): separate shape, texture and combined PCA
//! models of the 2D AAM and expression parameters in the relation; here the regression is
//! reduced-rank through the ridge term instead.

use crate::model::{Euler, FaceModel, FaceParams, Pose, SurfacePoint};
use crate::render::{Camera, NO_TRIANGLE, RenderError, Renderer, Target};
use crate::synth::Rng;
use glam::{Vec2, Vec3};

/// Settings of an AAAAM build. Each field's doc ends with its default (checked against
/// [`Default`] by `tests/doc_defaults.rs`).
#[derive(Clone, Debug)]
pub struct AaaamConfig {
    /// Spacing of the landmark grid over the state's render, pixels.
    /// Default: `5`.
    pub grid_step_px: u32,
    /// Number of perturbed renders to learn from.
    /// Default: `600`.
    pub perturbations: usize,
    /// Largest rotation perturbation about each camera axis, degrees.
    /// Default: `14`.
    pub rotation_deg: f32,
    /// Largest translation perturbation across the view, as a fraction of the depth.
    /// Default: `0.04`.
    pub shift: f32,
    /// Largest depth perturbation, as a fraction of the depth.
    /// Default: `0.1`.
    pub depth: f32,
    /// Keep landmarks seen in at least this fraction of the perturbed renders.
    /// Default: `0.9`.
    pub keep_visible: f32,
    /// Ridge weight relative to the mean squared residual.
    /// Default: `0.05`.
    pub ridge: f64,
    /// Seed of the perturbations.
    /// Default: `1`.
    pub seed: u64,
}

impl Default for AaaamConfig {
    fn default() -> Self {
        AaaamConfig {
            grid_step_px: 5,
            perturbations: 600,
            rotation_deg: 14.0,
            shift: 0.04,
            depth: 0.1,
            keep_visible: 0.9,
            ridge: 0.05,
            seed: 1,
        }
    }
}

/// Fraction of each predicted correction applied per iteration.
pub const DAMPING: f32 = 0.7;

/// The camera AAAAMs are built with (the relation is nearly independent of image size, since it
/// works on surface points).
pub fn reference_camera() -> Camera {
    Camera::new(320, 240, Some(320.0))
}
/// Depth of the model origin in the reference renders, cm.
pub const REFERENCE_DEPTH_CM: f32 = 50.0;

/// One AAAAM: the state it was built around, its landmarks and the learnt relation.
#[derive(Clone, Debug)]
pub struct Aaaam {
    /// The rotation it was built around, as Euler angles (degrees).
    pub euler: Euler,
    /// The landmarks, as surface points of the model.
    pub points: Vec<SurfacePoint>,
    /// The normalised appearance of the state at the points (3 values per point).
    pub reference: Vec<f32>,
    /// `6 x (3 * points)` row-major: rotation increment (rad, camera axes), translation / depth.
    pub relation: Vec<f32>,
}

/// Samples an RGB8 image bilinearly at `p` (pixel centres at integers); `None` outside.
#[inline]
fn sample_rgb8(img: &[u8], w: u32, h: u32, p: Vec2) -> Option<Vec3> {
    if !(p.x >= 0.0 && p.y >= 0.0 && p.x <= (w - 1) as f32 && p.y <= (h - 1) as f32) {
        return None;
    }
    let (w, h) = (w as usize, h as usize);
    let x0 = (p.x as usize).min(w - 2);
    let y0 = (p.y as usize).min(h - 2);
    let (fx, fy) = (p.x - x0 as f32, p.y - y0 as f32);
    let px = |x: usize, y: usize| {
        let i = (y * w + x) * 3;
        Vec3::new(img[i] as f32, img[i + 1] as f32, img[i + 2] as f32)
    };
    let top = px(x0, y0).lerp(px(x0 + 1, y0), fx);
    let bot = px(x0, y0 + 1).lerp(px(x0 + 1, y0 + 1), fx);
    Some(top.lerp(bot, fy) / 255.0)
}

/// The normalised appearance of `img` at the points under estimate `p` into `out`
/// (3 per point, channel-normalised). Points outside the image get the mean (0).
pub fn sample_appearance(
    model: &FaceModel,
    points: &[SurfacePoint],
    shape: &[Vec3],
    pose: &Pose,
    cam: &Camera,
    img: &[u8],
    out: &mut Vec<f32>,
) {
    // The colours go into `out` first (NaN: outside the image), then are normalised in place:
    // no buffer of its own, so a warm `out` allocates nothing.
    out.clear();
    out.reserve(3 * points.len());
    let mut valid = 0usize;
    let mut sum = Vec3::ZERO;
    for sp in points {
        let x = pose.apply(model.surface_point(sp, shape));
        let c = if x.z > 1.0 {
            sample_rgb8(img, cam.width, cam.height, cam.project(x))
        } else {
            None
        };
        if let Some(c) = c {
            sum += c;
            valid += 1;
        }
        out.extend_from_slice(&c.unwrap_or(Vec3::NAN).to_array());
    }
    let colour = |v: &[f32]| Some(Vec3::new(v[0], v[1], v[2])).filter(|c| !c.x.is_nan());
    let mean = sum / valid.max(1) as f32;
    let mut var = Vec3::ZERO;
    for c in out.chunks_exact(3).filter_map(colour) {
        var += (c - mean) * (c - mean);
    }
    let sd = (var / valid.max(1) as f32).max(Vec3::splat(1e-6)).powf(0.5);
    for v in out.chunks_exact_mut(3) {
        let n = colour(v).map_or(Vec3::ZERO, |c| (c - mean) / sd);
        v.copy_from_slice(&n.to_array());
    }
}

/// The state an AAAAM is built around: the mean person at `euler`, the reference depth.
pub fn state(model: &FaceModel, euler: Euler) -> FaceParams {
    let mut p = model.neutral_params(REFERENCE_DEPTH_CM);
    p.pose = Pose::from_euler(euler, Vec3::new(0.0, 0.0, REFERENCE_DEPTH_CM));
    p
}

#[allow(clippy::too_many_arguments)]
fn render(
    model: &FaceModel,
    p: &FaceParams,
    cam: &Camera,
    r: &mut Renderer,
    t: &mut Target,
    shape: &mut Vec<Vec3>,
    tex: &mut crate::model::Texture,
    bg: &[u8],
    out: &mut Vec<u8>,
) -> Result<(), RenderError> {
    model.texture.instance(&p.texture, tex);
    r.render_face(model, p, shape, tex, cam, Vec3::ZERO, t)?;
    crate::render::composite_rgb8(t, bg, out);
    Ok(())
}

/// A random perturbation: rotation increment (rad), translation / depth.
fn perturbation(rng: &mut Rng, cfg: &AaaamConfig) -> [f32; 6] {
    let r = cfg.rotation_deg.to_radians();
    let mut u = || rng.range(-1.0, 1.0);
    [
        u() * r,
        u() * r,
        u() * r,
        u() * cfg.shift,
        u() * cfg.shift,
        u() * cfg.depth,
    ]
}

/// Applies a pose error `d` (as laid out in [`Aaaam::relation`]) to a pose.
pub fn perturb(pose: &Pose, d: &[f32; 6]) -> Pose {
    let z = pose.apply(crate::model::FACE_CENTRE).z;
    let mut p = pose.turned(Vec3::new(d[0], d[1], d[2]));
    p.t_cm += Vec3::new(d[3], d[4], d[5]) * z;
    p
}

/// A person an AAAAM is built for: their identity and texture weights.
#[derive(Clone, Copy, Debug)]
pub struct Person<'a> {
    pub identity: &'a [f32],
    pub texture: &'a [f32],
}

impl Aaaam {
    /// Builds the AAAAM around the mean face at `euler`.
    pub fn build(model: &FaceModel, euler: Euler, cfg: &AaaamConfig) -> Result<Aaaam, RenderError> {
        match Self::build_inner(model, euler, cfg, None, &|| false)? {
            Some(a) => Ok(a),
            None => unreachable!("a build that is never cancelled returns its AAAAM"),
        }
    }

    /// Builds the AAAAM around `person` at `euler`: the training renders vary light and
    /// expression but keep the person's shape and texture, and the estimate samples with their
    /// shape. Returns `Ok(None)` as soon as `cancelled` answers true (asked before each
    /// perturbed render: the pipeline's background rebuild gives way to other work).
    pub fn build_for(
        model: &FaceModel,
        euler: Euler,
        cfg: &AaaamConfig,
        person: Person,
        cancelled: &dyn Fn() -> bool,
    ) -> Result<Option<Aaaam>, RenderError> {
        Self::build_inner(model, euler, cfg, Some(person), cancelled)
    }

    fn build_inner(
        model: &FaceModel,
        euler: Euler,
        cfg: &AaaamConfig,
        person: Option<Person>,
        cancelled: &dyn Fn() -> bool,
    ) -> Result<Option<Aaaam>, RenderError> {
        let cam = reference_camera();
        let mut p0 = state(model, euler);
        if let Some(who) = person {
            for (w, v) in p0.identity.iter_mut().zip(who.identity) {
                *w = *v;
            }
            for (w, v) in p0.texture.iter_mut().zip(who.texture) {
                *w = *v;
            }
        }
        let mut rng = Rng::new(
            cfg.seed
                ^ ((euler.yaw * 100.0) as i64 as u64).rotate_left(17)
                ^ ((euler.pitch * 100.0) as i64 as u64),
        );
        let bg = vec![128u8; (cam.width * cam.height * 3) as usize];
        let (mut r, mut t) = (Renderer::new(), Target::new(cam.width, cam.height));
        let (mut shape, mut tex, mut img) = (Vec::new(), model.texture.mean.clone(), Vec::new());
        render(
            model, &p0, &cam, &mut r, &mut t, &mut shape, &mut tex, &bg, &mut img,
        )?;
        // Grid landmarks on the state's render.
        let mut points = Vec::new();
        let step = cfg.grid_step_px.max(1);
        for y in (0..cam.height).step_by(step as usize) {
            for x in (0..cam.width).step_by(step as usize) {
                let i = (y * cam.width + x) as usize;
                if t.tri_id[i] != NO_TRIANGLE {
                    points.push(SurfacePoint {
                        triangle: t.tri_id[i],
                        bary: t.bary[i],
                    });
                }
            }
        }
        // Keep the points whose triangle is seen in most perturbed renders.
        let mut seen = vec![0usize; points.len()];
        let n_vis = 40;
        let mut vis_rng = Rng::new(cfg.seed.wrapping_add(7));
        for _ in 0..n_vis {
            let d = perturbation(&mut vis_rng, cfg);
            let mut p = p0.clone();
            p.pose = perturb(&p0.pose, &d);
            render(
                model, &p, &cam, &mut r, &mut t, &mut shape, &mut tex, &bg, &mut img,
            )?;
            for (k, sp) in points.iter().enumerate() {
                let x = p.pose.apply(model.surface_point(sp, &shape));
                let px = cam.project(x);
                let (ix, iy) = (px.x.round() as i64, px.y.round() as i64);
                if ix >= 0
                    && iy >= 0
                    && ix < cam.width as i64
                    && iy < cam.height as i64
                    && t.tri_id[(iy as u32 * cam.width + ix as u32) as usize] == sp.triangle
                {
                    seen[k] += 1;
                }
            }
        }
        let keep = (cfg.keep_visible * n_vis as f32).ceil() as usize;
        let points: Vec<SurfacePoint> = points
            .into_iter()
            .zip(&seen)
            .filter(|(_, s)| **s >= keep)
            .map(|(p, _)| p)
            .collect();
        render(
            model, &p0, &cam, &mut r, &mut t, &mut shape, &mut tex, &bg, &mut img,
        )?;
        let mut reference = Vec::new();
        sample_appearance(model, &points, &shape, &p0.pose, &cam, &img, &mut reference);

        // Training pairs: a random person at the state (truth), estimated with a perturbed pose.
        let m = 3 * points.len();
        let n = cfg.perturbations;
        let mut res = nalgebra::DMatrix::<f64>::zeros(m, n);
        let mut err = nalgebra::DMatrix::<f64>::zeros(6, n);
        let mut sample = Vec::new();
        let mut est_shape = Vec::new();
        for i in 0..n {
            if cancelled() {
                return Ok(None);
            }
            let mut truth = p0.clone();
            if person.is_none() {
                for w in truth.identity.iter_mut() {
                    *w = 0.7 * rng.normal();
                }
                for w in truth.texture.iter_mut() {
                    *w = 0.7 * rng.normal();
                }
            }
            for w in truth.expression.iter_mut() {
                *w = if rng.uniform() < 0.1 {
                    0.4 * rng.uniform()
                } else {
                    0.0
                };
            }
            truth.light.direction_cam = (truth.light.direction_cam
                + Vec3::new(rng.range(-0.4, 0.4), rng.range(-0.3, 0.3), 0.0))
            .normalize();
            truth.light.ambient *= rng.range(0.8, 1.2);
            truth.light.diffuse *= rng.range(0.7, 1.3);
            let grey = rng.range(40.0, 200.0) as u8;
            let bg_i = vec![grey; bg.len()];
            render(
                model, &truth, &cam, &mut r, &mut t, &mut shape, &mut tex, &bg_i, &mut img,
            )?;
            let d = perturbation(&mut rng, cfg);
            let est = perturb(&truth.pose, &d);
            // The generic estimate knows nothing of the person: sample with the mean shape; a
            // person's AAAAM samples with their shape.
            match person {
                Some(who) => model.shape(who.identity, &[], &truth.gaze_deg, &mut est_shape),
                None => model.shape(&[], &[], &truth.gaze_deg, &mut est_shape),
            }
            sample_appearance(model, &points, &est_shape, &est, &cam, &img, &mut sample);
            for k in 0..m {
                res[(k, i)] = (sample[k] - reference[k]) as f64;
            }
            for k in 0..6 {
                err[(k, i)] = d[k] as f64;
            }
        }
        // A = E R^T (R R^T + lambda I)^-1 = E (R^T R + lambda I)^-1 R^T (the n x n form).
        let mut gram = res.transpose() * &res;
        let lambda = cfg.ridge * gram.trace() / n as f64;
        for i in 0..n {
            gram[(i, i)] += lambda;
        }
        let Some(chol) = gram.cholesky() else {
            return Ok(Some(Aaaam {
                euler,
                points,
                reference,
                relation: vec![0.0; 6 * m],
            }));
        };
        let a = (chol.solve(&err.transpose())).transpose() * res.transpose(); // 6 x m
        let relation = (0..6)
            .flat_map(|row| (0..m).map(move |c| (row, c)))
            .map(|(row, c)| a[(row, c)] as f32)
            .collect();
        Ok(Some(Aaaam {
            euler,
            points,
            reference,
            relation,
        }))
    }

    /// The predicted pose error of estimate `pose` (shape `shape`) on `img`, and the residual norm.
    pub fn predict(
        &self,
        model: &FaceModel,
        shape: &[Vec3],
        pose: &Pose,
        cam: &Camera,
        img: &[u8],
        scratch: &mut Vec<f32>,
    ) -> ([f32; 6], f32) {
        sample_appearance(model, &self.points, shape, pose, cam, img, scratch);
        let m = scratch.len();
        let mut d = [0.0f32; 6];
        let mut norm = 0.0;
        for (k, s) in scratch.iter_mut().enumerate() {
            *s -= self.reference[k];
            norm += *s * *s;
        }
        for (row, v) in d.iter_mut().enumerate() {
            *v = self.relation[row * m..(row + 1) * m]
                .iter()
                .zip(scratch.iter())
                .map(|(a, b)| a * b)
                .sum();
        }
        (d, (norm / m.max(1) as f32).sqrt())
    }

    /// Iterates predict-and-correct from `start` on `img` (camera `cam`) up to `iterations`
    /// times, each correction damped by [`DAMPING`]; stops early when the predicted correction
    /// stops shrinking (the estimate has reached the predictor's fixed point or is leaving its
    /// range). Returns the corrected pose and its residual norm. `scratch` holds the samples
    /// (reused: once it has grown to them, a fit allocates nothing).
    #[allow(clippy::too_many_arguments)]
    pub fn fit(
        &self,
        model: &FaceModel,
        shape: &[Vec3],
        start: &Pose,
        cam: &Camera,
        img: &[u8],
        iterations: usize,
        scratch: &mut Vec<f32>,
    ) -> (Pose, f32) {
        let mut pose = *start;
        let (mut d, mut norm) = self.predict(model, shape, &pose, cam, img, scratch);
        let size = |d: &[f32; 6]| d.iter().map(|v| v * v).sum::<f32>();
        for _ in 0..iterations {
            let cand = perturb(&pose, &d.map(|v| -v * DAMPING));
            let (d2, n2) = self.predict(model, shape, &cand, cam, img, scratch);
            if size(&d2) >= size(&d) {
                break;
            }
            pose = cand;
            (d, norm) = (d2, n2);
        }
        (pose, norm)
    }
}

/// A database of AAAAMs built around many states, searched by parameter distance.
#[derive(Clone, Debug, Default)]
pub struct Database {
    pub entries: Vec<Aaaam>,
}

/// The states of the default database: yaw -30..30 by 15 degrees, pitch -15, 0, 15.
pub fn default_states() -> Vec<Euler> {
    let mut v = Vec::new();
    for pitch in [-15.0f32, 0.0, 15.0] {
        for yaw in [-30.0f32, -15.0, 0.0, 15.0, 30.0] {
            v.push(Euler {
                yaw,
                pitch,
                roll: 0.0,
            });
        }
    }
    v
}

/// The database shipped in the binary (`facetrack db build` writes it).
pub static EMBEDDED_DB: &[u8] = include_bytes!("default.ftdb");

const DB_MAGIC: &[u8; 8] = b"FTAAAAM\0";
const DB_VERSION: u32 = 1;

/// A damaged or foreign database file.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {what}")]
pub struct DbError {
    pub file: String,
    pub what: String,
}

impl Database {
    /// Builds the database around `states` (one AAAAM each), on `threads` threads (an offline
    /// job; each AAAAM is seeded by its state, so the result does not depend on the split).
    pub fn build(
        model: &FaceModel,
        states: &[Euler],
        cfg: &AaaamConfig,
        threads: usize,
    ) -> Result<Database, RenderError> {
        let threads = threads.clamp(1, states.len().max(1));
        let chunk = states.len().div_ceil(threads).max(1);
        let parts: Vec<Result<Vec<Aaaam>, RenderError>> = std::thread::scope(|sc| {
            let handles: Vec<_> = states
                .chunks(chunk)
                .map(|part| {
                    sc.spawn(move || {
                        part.iter()
                            .map(|&e| Aaaam::build(model, e, cfg))
                            .collect::<Result<Vec<_>, _>>()
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_else(|_| Ok(Vec::new())))
                .collect()
        });
        let mut entries = Vec::with_capacity(states.len());
        for p in parts {
            entries.extend(p?);
        }
        Ok(Database { entries })
    }

    /// The entry nearest to a rotation: the parameter distance is the angle (degrees) between the
    /// rotation and the entry's state, `rotation_angle_deg(R, R_entry)`.
    pub fn nearest(&self, rotation: glam::Mat3) -> Option<&Aaaam> {
        self.nearest_index(rotation).map(|i| &self.entries[i])
    }

    /// The index of [`Database::nearest`]'s entry.
    pub fn nearest_index(&self, rotation: glam::Mat3) -> Option<usize> {
        (0..self.entries.len()).min_by(|&a, &b| {
            self.distance_deg(a, rotation)
                .total_cmp(&self.distance_deg(b, rotation))
        })
    }

    /// The indices of the `k` entries nearest `rotation` by the same distance, nearest first.
    pub fn nearest_indices(&self, rotation: glam::Mat3, k: usize) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.entries.len()).collect();
        order.sort_by(|&a, &b| {
            self.distance_deg(a, rotation)
                .total_cmp(&self.distance_deg(b, rotation))
        });
        order.truncate(k);
        order
    }

    /// The lookup's parameter distance: the angle between `rotation` and entry `i`'s state.
    fn distance_deg(&self, i: usize, rotation: glam::Mat3) -> f32 {
        crate::model::rotation_angle_deg(
            rotation,
            crate::model::params::rotation_from_euler(self.entries[i].euler),
        )
    }

    /// Serialises: magic, version, entry count, then per entry: euler (3 f32), point count,
    /// points (u32 triangle, 3 f32 bary), reference (f32), relation (6 x 3 x points f32); then an
    /// FNV-1a 64 checksum of everything before it.
    pub fn encode(&self) -> Vec<u8> {
        let mut b = Vec::new();
        b.extend_from_slice(DB_MAGIC);
        b.extend_from_slice(&DB_VERSION.to_le_bytes());
        b.extend_from_slice(&(self.entries.len() as u32).to_le_bytes());
        let f = |b: &mut Vec<u8>, v: f32| b.extend_from_slice(&v.to_le_bytes());
        for e in &self.entries {
            for v in [e.euler.yaw, e.euler.pitch, e.euler.roll] {
                f(&mut b, v);
            }
            b.extend_from_slice(&(e.points.len() as u32).to_le_bytes());
            for p in &e.points {
                b.extend_from_slice(&p.triangle.to_le_bytes());
                p.bary.iter().for_each(|&v| f(&mut b, v));
            }
            e.reference.iter().for_each(|&v| f(&mut b, v));
            e.relation.iter().for_each(|&v| f(&mut b, v));
        }
        let sum = crate::model::format::fnv1a64(&b);
        b.extend_from_slice(&sum.to_le_bytes());
        b
    }

    /// Parses a database; `model` bounds the triangle indices.
    pub fn decode(data: &[u8], file: &str, model: &FaceModel) -> Result<Database, DbError> {
        let err = |what: String| DbError {
            file: file.to_string(),
            what,
        };
        if data.len() < 24 || &data[..8] != DB_MAGIC {
            return Err(err(
                "not an AAAAM database (expected magic \"FTAAAAM\\0\")".into()
            ));
        }
        let (body, sum) = data.split_at(data.len() - 8);
        let mut s = [0u8; 8];
        s.copy_from_slice(sum);
        if crate::model::format::fnv1a64(body) != u64::from_le_bytes(s) {
            return Err(err("checksum mismatch (damaged file)".into()));
        }
        let mut pos = 8;
        let u32_at = |pos: &mut usize| -> Result<u32, DbError> {
            let v = body
                .get(*pos..*pos + 4)
                .ok_or_else(|| err("truncated".into()))?;
            *pos += 4;
            Ok(u32::from_le_bytes([v[0], v[1], v[2], v[3]]))
        };
        let version = u32_at(&mut pos)?;
        if version != DB_VERSION {
            return Err(err(format!("version {version}, expected {DB_VERSION}")));
        }
        let n = u32_at(&mut pos)? as usize;
        let mut entries = Vec::new();
        for _ in 0..n {
            let f32s = |k: usize, pos: &mut usize| -> Result<Vec<f32>, DbError> {
                (0..k).map(|_| u32_at(pos).map(f32::from_bits)).collect()
            };
            let e = f32s(3, &mut pos)?;
            let np = u32_at(&mut pos)? as usize;
            if np.saturating_mul(16) > body.len() {
                return Err(err(format!(
                    "{np} points cannot fit in {} bytes",
                    body.len()
                )));
            }
            let mut points = Vec::with_capacity(np);
            for _ in 0..np {
                let triangle = u32_at(&mut pos)?;
                if triangle as usize >= model.triangles.len() {
                    return Err(err(format!(
                        "triangle {triangle} past the model's {}",
                        model.triangles.len()
                    )));
                }
                let b = f32s(3, &mut pos)?;
                points.push(SurfacePoint {
                    triangle,
                    bary: [b[0], b[1], b[2]],
                });
            }
            let reference = f32s(3 * np, &mut pos)?;
            let relation = f32s(6 * 3 * np, &mut pos)?;
            entries.push(Aaaam {
                euler: Euler {
                    yaw: e[0],
                    pitch: e[1],
                    roll: e[2],
                },
                points,
                reference,
                relation,
            });
        }
        if pos != body.len() {
            return Err(err(format!("{} bytes left over", body.len() - pos)));
        }
        Ok(Database { entries })
    }

    /// The embedded default database, or an empty one where none was built yet.
    pub fn embedded(model: &FaceModel) -> Result<Database, DbError> {
        if EMBEDDED_DB.is_empty() {
            return Ok(Database::default());
        }
        Database::decode(EMBEDDED_DB, "<embedded AAAAM database>", model)
    }
}
