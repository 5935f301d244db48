//! The photometric fit: modified Newton (Levenberg-Marquardt) on the rendered image.
//!
//! Parameterisation: see [`super::params`]. Energy, for a fixed grid of sample pixels over a region
//! of interest (ROI):
//!
//! ```text
//! E = (1 / N_grid) * [ sum_{covered samples} sum_c rho(r_c) / sigma^2  +  N_uncovered * c_out ]
//!     + (1 / N_prior) * [ |w_id|^2 + |w_tex|^2 + expression_prior * |w_expr|^2
//!                         + expression_prior * (scale - 1) * w_j^2   (expression_scale)
//!                         + expression_linear * sum w_expr
//!                         + |gaze / GAZE_SD_DEG|^2
//!                         + |(gaze_left - gaze_right) / VERGENCE_SD_DEG|^2 + temporal ]
//! ```
//!
//! with `r = rendered - observed` (colours in [0, 1]), `rho` the Huber function (hair, hands and
//! glasses do not drag the fit), `c_out` the cost of a grid pixel the model does not cover (so that
//! shrinking the face away from the image is no way to lower the error), and each covered
//! pixel's three-channel sum capped at `1.2 c_out` ([`FitOptions::cap_outliers`],
//! [`FitOptions::cap_ratio`]: a pixel the model covers but cannot explain, background above all,
//! costs a little more than an uncovered one and pulls on nothing, so a silhouette sweeping over
//! background barely changes the energy, nothing is dragged to explain it, and yet the model is not
//! free to grow over it), Mahalanobis priors on
//! identity and texture (weights are unit variance), a Gaussian prior on the gaze and one on the eyes' vergence, and an optional
//! temporal prior toward a predicted state. The lid shapes (eyeLook*) are not free: they follow
//! the gaze (`crate::model::lid_weights`), so they have no prior of their own. A step solves `(H + eps * (diag(H) + I)) delta = -g` with the Gauss-Newton
//! `H = J^T W J` built without materialising the whole `J` (each pixel's three rows are gathered
//! into blocks of [`super::gram::BLOCK_ROWS`], one matrix product each), and is accepted only if it lowers `E`; otherwise `eps` grows tenfold and the step is retried. So the
//! fit never returns a worse estimate than its start.

use super::features::{FeatureOptions, FeatureTerm};
use super::gram::Gram;
use super::jacobian::{Frame, JacobianScratch, pixel_jacobian};
use super::params::{Layout, ParamSet, apply_step};
use crate::model::{FaceModel, FaceParams, Material, Texture};
use crate::render::{Camera, MeshRef, NO_TRIANGLE, RenderError, Renderer, Target};
use glam::Vec3;
use std::time::Instant;

/// Options of [`Fitter::fit`]. Each field's doc ends with its default (checked against
/// [`Default`] by `tests/doc_defaults.rs`).
#[derive(Clone, Debug)]
pub struct FitOptions {
    /// Accepted steps at most.
    /// Default: `30`.
    pub max_iterations: usize,
    /// Target number of sample pixels; the grid stride is chosen to give about this many covered
    /// samples.
    /// Default: `1500`.
    pub samples: usize,
    /// Huber threshold on a colour residual.
    /// Default: `0.08`.
    pub huber: f32,
    /// Colour noise scale sigma.
    /// Default: `0.05`.
    pub sigma: f32,
    /// Residual that an uncovered grid pixel is charged as, per channel.
    /// Default: `0.1`.
    pub uncovered_residual: f32,
    /// Normaliser of the priors: they weigh as much as this many pixels.
    /// Default: `400`.
    pub prior_pixels: f32,
    /// Weight of the pull of expression weights toward 0.
    /// Default: `5`.
    pub expression_prior: f32,
    /// One expression whose pull toward 0 is scaled: `(index, scale)` gives it the weight
    /// `expression_prior * scale`.
    /// Default: `None`.
    pub expression_scale: Option<(usize, f32)>,
    /// Weight of a linear pull of expression weights toward 0 (`expression_linear * w`; the
    /// weights are kept in [0, 1], so this is their absolute value): unlike the quadratic pull
    /// it is as strong on a small spurious weight as on a large true one.
    /// Default: `0`.
    pub expression_linear: f32,
    /// Stop when `patience` accepted steps in a row each lower E by less than this fraction.
    /// Default: `1e-4`.
    pub tolerance: f32,
    /// See `tolerance`.
    /// Default: `3`.
    pub patience: usize,
    /// Initial damping.
    /// Default: `1e-3`.
    pub eps: f32,
    /// Temporal prior: a predicted state and the weight of its pose/expression terms.
    /// Default: `None`.
    pub temporal: Option<(FaceParams, f32)>,
    /// Whether expressions turn the normals in the Jacobian (see
    /// [`JacobianScratch::expression_normals`]).
    /// Default: `true`.
    pub expression_normals: bool,
    /// Whether identity modes turn the normals in the Jacobian.
    /// Default: `true`.
    pub identity_normals: bool,
    /// Do not start a step that, taking as long as the last one, would end after this instant.
    /// Default: `None`.
    pub deadline: Option<Instant>,
    /// Scale of the identity and texture priors. A joint fit of one person over K frames
    /// ([`super::person`]) gives each frame 1/K, so that the person's prior counts once.
    /// Default: `1`.
    pub person_prior_scale: f32,
    /// Whether a covered pixel's cost is capped (at [`FitOptions::cap_cost`]): beyond the cap
    /// it neither pulls nor pushes, so the model covering background costs about what leaving
    /// it uncovered does, and a silhouette that sweeps over background pixels does not make the
    /// energy jump (nor drag colours, light and shape to explain the background).
    /// Default: `true`.
    pub cap_outliers: bool,
    /// The cap, as a multiple of the uncovered cost. Above 1, covering background costs a
    /// little more than leaving it uncovered: at exactly 1 the model can grow over background
    /// for free, and on a small frontal face it does, locking 10 degrees off with the chin
    /// below the true one.
    /// Default: `1.2`.
    pub cap_ratio: f32,
    /// The feature term's settings (its points are the fitter's [`Fitter::features`]): by
    /// default [`FeatureOptions`]'s own, which leave it off.
    pub features: FeatureOptions,
    /// Whether the photometric term counts. Off, the energy is the feature term and the
    /// priors alone (an ablation: the pose, identity and expressions from the points; the
    /// light, texture and gaze held by their priors). The render is still made, for the
    /// coverage and the residual that [`FitResult`] reports.
    /// Default: `true`.
    pub photometric: bool,
}

impl FitOptions {
    /// `c_out`: the cost of a grid pixel the model does not cover.
    pub fn uncovered_cost(&self) -> f32 {
        3.0 * huber(self.uncovered_residual, self.huber) * (1.0 / (self.sigma * self.sigma))
    }

    /// The cap of a covered pixel's cost, `cap_ratio * c_out`.
    pub fn cap_cost(&self) -> f32 {
        self.cap_ratio * self.uncovered_cost()
    }

    /// A covered pixel's data cost before the cap: the Huber costs of its three channel
    /// residuals over `sigma^2`.
    pub fn pixel_cost(&self, r: Vec3) -> f32 {
        let inv_s2 = 1.0 / (self.sigma * self.sigma);
        (0..3).map(|c| huber(r[c], self.huber) * inv_s2).sum()
    }
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            max_iterations: 30,
            samples: 1500,
            huber: 0.08,
            sigma: 0.05,
            uncovered_residual: 0.1,
            prior_pixels: 400.0,
            expression_prior: 5.0,
            expression_scale: None,
            expression_linear: 0.0,
            tolerance: 1e-4,
            patience: 3,
            eps: 1e-3,
            temporal: None,
            expression_normals: true,
            identity_normals: true,
            deadline: None,
            person_prior_scale: 1.0,
            cap_outliers: true,
            cap_ratio: 1.2,
            features: FeatureOptions::default(),
            photometric: true,
        }
    }
}

/// The outcome of a fit.
/// What a fit ended at: the state `params` (of [`Fitter::fit`]; `()` from
/// [`Fitter::fit_in_place`], which leaves it in the caller's buffer) and how it got there.
#[derive(Clone, Debug)]
pub struct FitResult<P = FaceParams> {
    pub params: P,
    pub energy: f32,
    /// The variance of the observed colours over the pixels the result covers (per channel,
    /// about their mean colour): the residual of a flat patch of the face's mean colour, a
    /// baseline on the same frame for [`FitResult::residual`].
    pub observed_variance: f32,
    /// Mean squared colour error per covered sample pixel and channel.
    pub residual: f32,
    /// Accepted steps.
    pub iterations: usize,
    /// Ended by the tolerance (not by the iteration limit or the deadline).
    pub converged: bool,
    /// Covered sample pixels at the end.
    pub covered: usize,
    /// Steps tried and rejected (they would have raised E).
    pub rejected: usize,
    /// When the first step (accepted or not) was done; `None` if the deadline came first.
    pub first_step_done: Option<Instant>,
    /// Sample pixels in the last step's normal equations (covered and under the cost cap).
    pub jacobian_pixels: usize,
    /// The residual of the start.
    pub start_residual: f32,
}

impl FitResult<()> {
    /// The same result with its state.
    pub fn with_params<P>(self, params: P) -> FitResult<P> {
        FitResult {
            params,
            energy: self.energy,
            observed_variance: self.observed_variance,
            residual: self.residual,
            iterations: self.iterations,
            converged: self.converged,
            covered: self.covered,
            rejected: self.rejected,
            first_step_done: self.first_step_done,
            jacobian_pixels: self.jacobian_pixels,
            start_residual: self.start_residual,
        }
    }
}

/// A rectangular region of interest and the sampling grid over it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grid {
    pub x0: u32,
    pub y0: u32,
    pub x1: u32,
    pub y1: u32,
    pub stride: u32,
}

impl Grid {
    /// A grid over a pixel rectangle grown by `margin` (a fraction of its size), clipped to the
    /// camera's image, with the stride that gives about `samples` grid points.
    pub fn around(
        cam: &Camera,
        x0: f32,
        y0: f32,
        x1: f32,
        y1: f32,
        margin: f32,
        samples: usize,
    ) -> Grid {
        let (w, h) = (x1 - x0, y1 - y0);
        let clip = |v: f32, max: u32| v.clamp(0.0, max as f32) as u32;
        let g = Grid {
            x0: clip(x0 - w * margin, cam.width),
            y0: clip(y0 - h * margin, cam.height),
            x1: clip(x1 + w * margin, cam.width),
            y1: clip(y1 + h * margin, cam.height),
            stride: 1,
        };
        let area = ((g.x1 - g.x0) * (g.y1 - g.y0)) as f32;
        Grid {
            stride: ((area / samples.max(1) as f32).sqrt().floor() as u32).max(1),
            ..g
        }
    }

    /// Grid points across and down.
    pub fn dims(&self) -> (u32, u32) {
        (
            (self.x1 - self.x0).div_ceil(self.stride),
            (self.y1 - self.y0).div_ceil(self.stride),
        )
    }

    /// The grid's points, covered by the face or not (the data term's normaliser).
    pub fn count(&self) -> usize {
        let (nx, ny) = self.dims();
        (nx * ny) as usize
    }
}

/// Reusable buffers of the fit (no allocation per iteration once sized). A fitter serves the
/// model it was made for: it keeps that model's texture instance and identity shape between
/// calls, keyed by their weights only.
pub struct Fitter {
    renderer: Renderer,
    /// The render at the grid points only (through `grid_cam`).
    target: Target,
    /// The camera of the grid points (see [`Camera::window`]).
    grid_cam: Camera,
    /// The observed colours at the grid points.
    obs: Vec<Vec3>,
    /// A full-size render (for laying out grids and for overlays).
    full: Target,
    shape: Vec<Vec3>,
    texture: Texture,
    scratch: JacobianScratch,
    rows: Vec<f32>,
    h: Vec<f64>,
    /// `J^T W J`, accumulated in f32 blocks.
    gram: Gram,
    g: Vec<f64>,
    a: nalgebra::DMatrix<f64>,
    rhs: nalgebra::DVector<f64>,
    candidate: FaceParams,
    delta: Vec<f32>,
    /// The texture weights `texture` was made from.
    texture_weights: Option<Vec<f32>>,
    /// [`FaceModel::identity_shape`] of `identity_weights`: the identity part of every render's
    /// shape, made again only when the identity changes (never, between a tracker's
    /// person fits).
    identity_shape: Vec<Vec3>,
    identity_weights: Option<Vec<f32>>,
    /// The residual of the last state evaluated.
    last_residual: f32,
    /// The camera of the bound image (the feature term's points are in its pixels).
    cam: Camera,
    /// The detected points of the feature term ([`super::features`]), weighed by
    /// [`FitOptions::features`]; empty: no feature term.
    pub features: FeatureTerm,
}

struct Eval {
    energy: f32,
    residual: f32,
    covered: usize,
    observed_variance: f32,
}

impl Fitter {
    pub fn new(model: &FaceModel, cam: &Camera) -> Fitter {
        // Made here, with the fitter, rather than inside the first fit's timed steps: it is
        // part of loading the model (about 35 ms, once per model).
        model.fit_layout();
        Fitter {
            renderer: Renderer::new(),
            target: Target::new(0, 0),
            grid_cam: *cam,
            obs: Vec::new(),
            // Sized on first use (its grids' coverage renders, `render_full`): a tracker's
            // fitter never renders at full size, and a 640x480 target is 10 MB to zero.
            full: Target::new(0, 0),
            shape: Vec::new(),
            texture: model.texture.mean.clone(),
            scratch: JacobianScratch::new(model),
            rows: Vec::new(),
            h: Vec::new(),
            gram: Gram::new(),
            g: Vec::new(),
            a: nalgebra::DMatrix::zeros(0, 0),
            rhs: nalgebra::DVector::zeros(0),
            candidate: FaceParams::neutral(0, 0, 0, 50.0),
            delta: Vec::new(),
            texture_weights: None,
            identity_shape: Vec::new(),
            identity_weights: None,
            last_residual: 0.0,
            cam: *cam,
            features: FeatureTerm::new(),
        }
    }

    /// Adds the blocks of `J^T W J` on the thread serving `offload` ([`super::gram::BlockServer::serve`]),
    /// or here again (`None`): the same sums to the bit, while this thread makes the next
    /// block's rows. (If that thread goes, the linearisation is made again here.)
    pub fn set_gram_offload(&mut self, offload: Option<super::gram::Offload>) {
        self.gram.set_offload(offload);
    }

    /// Makes room for grids of fits of about `samples` sample pixels (see
    /// [`FitOptions::samples`]) on images of `cam`: up to 16 times as many grid points (the
    /// grid spans the face's box and a margin, and its stride is rounded down), at most one per
    /// pixel. A warm fit then allocates nothing however its region grows (a tracker calls this
    /// once).
    pub fn reserve_samples(&mut self, cam: &Camera, samples: usize) {
        let points = (16 * samples).min(cam.width as usize * cam.height as usize);
        self.target.reserve(points);
        // A grid row is at most the image's width.
        self.renderer.reserve_rows(cam.width);
        self.obs.reserve(points.saturating_sub(self.obs.len()));
    }

    /// The residual (mean squared colour error per covered sample and channel) of the state
    /// last evaluated (by [`Fitter::energy`] or a step of [`Fitter::fit`]).
    pub fn last_residual(&self) -> f32 {
        self.last_residual
    }

    /// Renders `p` at the full size of `cam` (for overlays and landmark visibility).
    pub fn render_full(
        &mut self,
        model: &FaceModel,
        cam: &Camera,
        p: &FaceParams,
    ) -> Result<&Target, RenderError> {
        self.draw_full(model, cam, p, None)
    }

    /// [`Fitter::render_full`] of only the triangles of `part` (a subset of the model's, in
    /// its order). Wherever the subset holds every triangle that covers a pixel and every
    /// triangle beside those (sharing a vertex), that pixel comes out exactly as the whole
    /// mesh's render has it, but its triangle id, which counts the subset's triangles.
    pub fn render_full_part(
        &mut self,
        model: &FaceModel,
        cam: &Camera,
        p: &FaceParams,
        part: &MeshPart,
    ) -> Result<&Target, RenderError> {
        self.draw_full(model, cam, p, Some(part))
    }

    /// What both full-size renders share: the target sized to `cam`, then the draw.
    fn draw_full(
        &mut self,
        model: &FaceModel,
        cam: &Camera,
        p: &FaceParams,
        part: Option<&MeshPart>,
    ) -> Result<&Target, RenderError> {
        if (self.full.width, self.full.height) != (cam.width, cam.height) {
            self.full.resize(cam.width, cam.height);
        }
        self.draw(model, p, *cam, true, part)?;
        Ok(&self.full)
    }

    /// The grid for a fit starting at `p`: the bounding box of its render grown by `margin`
    /// (a fraction of its size) and clipped to the image, with a stride that gives about
    /// `samples` covered samples.
    pub fn grid_for(
        &mut self,
        model: &FaceModel,
        cam: &Camera,
        p: &FaceParams,
        samples: usize,
        margin: f32,
    ) -> Result<Option<Grid>, RenderError> {
        self.grid_from_render(model, cam, p, samples, margin, 1)
    }

    /// [`Fitter::grid_for`] from a render at a quarter of the resolution (16 times fewer pixels
    /// to rasterise; the box is then known to 4 pixels, well inside the margin): the tracker's
    /// per-frame layout.
    pub fn grid_for_quick(
        &mut self,
        model: &FaceModel,
        cam: &Camera,
        p: &FaceParams,
        samples: usize,
        margin: f32,
    ) -> Result<Option<Grid>, RenderError> {
        self.grid_from_render(model, cam, p, samples, margin, 4)
    }

    /// The grid from a render of `p` through every `s`-th pixel of `cam` (`s = 1`: all).
    fn grid_from_render(
        &mut self,
        model: &FaceModel,
        cam: &Camera,
        p: &FaceParams,
        samples: usize,
        margin: f32,
        s: u32,
    ) -> Result<Option<Grid>, RenderError> {
        let coarse = cam.window(0, 0, s, cam.width.div_ceil(s), cam.height.div_ceil(s));
        // Coverage is all it reads: the depth-only render (no normals, texture or shading).
        self.full.resize(coarse.width, coarse.height);
        self.make_shape(model, p);
        self.renderer.render_depth(
            &MeshRef::of(model, &self.shape),
            &coarse,
            &p.pose,
            &mut self.full,
        )?;
        let Some((x0, y0, x1, y1)) = self.full.bbox() else {
            return Ok(None);
        };
        let covered = self
            .full
            .tri_id
            .iter()
            .filter(|&&t| t != NO_TRIANGLE)
            .count()
            * (s * s) as usize;
        // A coarse pixel stands for the `s` pixels from its centre on: pad by one of them.
        let pad = if s > 1 { s } else { 0 };
        let bbox = (
            (x0 * s).saturating_sub(pad),
            (y0 * s).saturating_sub(pad),
            (x1 * s + pad).min(cam.width),
            (y1 * s + pad).min(cam.height),
        );
        Ok(Some(Self::grid_over(cam, bbox, covered, samples, margin)))
    }

    /// The grid over a covered box `bbox` (half-open) with `covered` pixels.
    fn grid_over(
        cam: &Camera,
        (x0, y0, x1, y1): (u32, u32, u32, u32),
        covered: usize,
        samples: usize,
        margin: f32,
    ) -> Grid {
        let covered = covered.max(1);
        let stride = ((covered as f32 / samples.max(1) as f32).sqrt().floor() as u32).max(1);
        let (w, h) = ((x1 - x0) as f32, (y1 - y0) as f32);
        let grow = |a: u32, d: f32, lo: bool, max: u32| -> u32 {
            let v = if lo {
                a as f32 - d * margin
            } else {
                a as f32 + d * margin
            };
            v.clamp(0.0, max as f32) as u32
        };
        Grid {
            x0: grow(x0, w, true, cam.width),
            y0: grow(y0, h, true, cam.height),
            x1: grow(x1, w, false, cam.width),
            y1: grow(y1, h, false, cam.height),
            stride,
        }
    }

    /// Lays the fit over `grid`: its camera, its target size and the observed colours.
    fn bind(&mut self, cam: &Camera, image: &[u8], grid: &Grid) {
        let (nx, ny) = grid.dims();
        self.cam = *cam;
        self.grid_cam = cam.window(grid.x0, grid.y0, grid.stride, nx, ny);
        self.target.resize(nx, ny);
        let w = cam.width as usize;
        self.obs.clear();
        for y in (grid.y0..grid.y1).step_by(grid.stride as usize) {
            for x in (grid.x0..grid.x1).step_by(grid.stride as usize) {
                self.obs.push(observed(image, y as usize * w + x as usize));
            }
        }
    }

    /// Renders `p` at the grid points (after [`Fitter::bind`]).
    fn render(&mut self, model: &FaceModel, p: &FaceParams) -> Result<(), RenderError> {
        self.draw(model, p, self.grid_cam, false, None)
    }

    /// Renders `p` through `cam` into `full` (`true`) or `target`: its texture instance and the
    /// identity part of its shape are made again only when their weights changed (held while
    /// tracking); the shape is otherwise the same sums in the same order as
    /// [`FaceModel::shape_of`]. With `part`, only its triangles are drawn.
    fn draw(
        &mut self,
        model: &FaceModel,
        p: &FaceParams,
        cam: Camera,
        full: bool,
        part: Option<&MeshPart>,
    ) -> Result<(), RenderError> {
        if stale(&mut self.texture_weights, &p.texture) {
            model.texture_instance(&p.texture, &mut self.texture);
        }
        self.make_shape(model, p);
        let out = if full {
            &mut self.full
        } else {
            &mut self.target
        };
        let mut mesh = MeshRef::of(model, &self.shape);
        if let Some(part) = part {
            mesh.triangles = &part.triangles;
            mesh.tri_material = &part.materials;
        }
        self.renderer.render(
            &mesh,
            &self.texture,
            &cam,
            &p.pose,
            &p.light,
            Vec3::ZERO,
            out,
        )
    }

    /// The shape of `p` into `shape` (its identity part made again only when the identity
    /// weights changed).
    fn make_shape(&mut self, model: &FaceModel, p: &FaceParams) {
        if stale(&mut self.identity_weights, &p.identity) {
            model.identity_shape(&p.identity, &mut self.identity_shape);
        }
        self.shape.clear();
        self.shape.extend_from_slice(&self.identity_shape);
        model.finish_shape(&p.identity, &p.expression, &p.gaze_deg, &mut self.shape);
    }

    fn prior(&self, p: &FaceParams, layout: &Layout, opts: &FitOptions) -> f32 {
        let mut e = 0.0;
        e += opts.person_prior_scale
            * p.identity[..layout.identity.len()]
                .iter()
                .chain(&p.texture[..layout.texture.len()])
                .map(|w| w * w)
                .sum::<f32>();
        if !layout.expression.is_empty() {
            let free = || {
                p.expression
                    .iter()
                    .enumerate()
                    .filter(|(j, _)| !layout.is_lid(*j))
                    .map(|(_, w)| *w)
            };
            e += opts.expression_prior * free().map(|w| w * w).sum::<f32>();
            if let Some((j, scale)) = opts.expression_scale
                && !layout.is_lid(j)
            {
                e += opts.expression_prior * (scale - 1.0) * p.expression[j] * p.expression[j];
            }
            if opts.expression_linear != 0.0 {
                e += opts.expression_linear * free().sum::<f32>();
            }
        }
        if !layout.gaze.is_empty() {
            let [angles, vergence] = gaze_prior_parts(&p.gaze_deg);
            e += angles;
            e += vergence;
        }
        if !layout.colour.is_empty() {
            e += colour_prior(&p.light);
        }
        if let Some((q, wt)) = &opts.temporal {
            e += wt * temporal_distance(p, q);
        }
        e / opts.prior_pixels
    }

    /// The energy of `p` over `grid` with the free set `set` (for choosing among starts).
    #[allow(clippy::too_many_arguments)]
    pub fn energy(
        &mut self,
        model: &FaceModel,
        cam: &Camera,
        image: &[u8],
        p: &FaceParams,
        set: &ParamSet,
        grid: &Grid,
        opts: &FitOptions,
    ) -> Result<f32, RenderError> {
        let layout = Layout::new(model, set);
        self.bind(cam, image, grid);
        Ok(self.evaluate(model, p, &layout, opts)?.energy)
    }

    /// The energy of `p` over the bound grid (leaves its render in the target).
    fn evaluate(
        &mut self,
        model: &FaceModel,
        p: &FaceParams,
        layout: &Layout,
        opts: &FitOptions,
    ) -> Result<Eval, RenderError> {
        self.render(model, p)?;
        let c_out = opts.uncovered_cost();
        let c_cap = opts.cap_cost();
        let (mut data, mut sq, mut covered, mut uncovered) = (0.0f64, 0.0f64, 0usize, 0usize);
        let (mut o_sum, mut o_sq) = (glam::DVec3::ZERO, 0.0f64);
        for (i, o) in self.obs.iter().enumerate() {
            if self.target.tri_id[i] == NO_TRIANGLE {
                uncovered += 1;
                continue;
            }
            let od = o.as_dvec3();
            o_sum += od;
            o_sq += od.length_squared();
            let r = self.target.color[i] - *o;
            for c in 0..3 {
                sq += (r[c] * r[c]) as f64;
            }
            let cost = opts.pixel_cost(r);
            data += if opts.cap_outliers {
                cost.min(c_cap)
            } else {
                cost
            } as f64;
            covered += 1;
        }
        let n = self.obs.len().max(1) as f64;
        let features = self
            .features
            .energy(model, &self.shape, p, &self.cam, &opts.features);
        let photometric = if opts.photometric {
            ((data + uncovered as f64 * c_out as f64) / n) as f32
        } else {
            0.0
        };
        let energy = photometric + features + self.prior(p, layout, opts);
        self.last_residual = (sq / (3 * covered.max(1)) as f64) as f32;
        let nc = covered.max(1) as f64;
        let observed_variance = ((o_sq / nc - (o_sum / nc).length_squared()) / 3.0) as f32;
        Ok(Eval {
            energy,
            residual: self.last_residual,
            covered,
            observed_variance,
        })
    }

    /// Fits the parameters in `set`, starting from `start`, to the RGB8 `image` (camera `cam`)
    /// over `grid`. Never returns a state with a higher energy than `start`'s.
    #[allow(clippy::too_many_arguments)]
    pub fn fit(
        &mut self,
        model: &FaceModel,
        cam: &Camera,
        image: &[u8],
        start: &FaceParams,
        set: &ParamSet,
        grid: &Grid,
        opts: &FitOptions,
    ) -> Result<FitResult, RenderError> {
        let mut params = start.clone();
        let r = self.fit_in_place(model, cam, image, &mut params, set, grid, opts)?;
        Ok(r.with_params(params))
    }

    /// [`Fitter::fit`] from the state in `cur`, which it leaves holding the fitted state: with
    /// a warm fitter (its buffers grown by an earlier fit of as many parameters) and a `cur`
    /// of the model's sizes, it allocates nothing. (The buffers behind `cur` may come back
    /// swapped with the fitter's own, of the same sizes.)
    #[allow(clippy::too_many_arguments)]
    pub fn fit_in_place(
        &mut self,
        model: &FaceModel,
        cam: &Camera,
        image: &[u8],
        cur: &mut FaceParams,
        set: &ParamSet,
        grid: &Grid,
        opts: &FitOptions,
    ) -> Result<FitResult<()>, RenderError> {
        let layout = Layout::new(model, set);
        let n = layout.n;
        self.rows.resize(3 * n, 0.0);
        self.delta.resize(n, 0.0);
        self.features.reserve(0, n);
        self.bind(cam, image, grid);
        let mut ev = self.evaluate(model, cur, &layout, opts)?;
        let start_residual = ev.residual;
        let mut eps = opts.eps as f64;
        let mut iterations = 0;
        let mut converged = false;
        let mut small_steps = 0;
        let mut rejected = 0;
        let mut first_step_done = None;
        let mut jacobian_pixels = 0;
        // The last step's duration: a step that would end after the deadline is not started
        // (the first one always is, if the deadline has not passed).
        let mut step_time = std::time::Duration::ZERO;
        while iterations < opts.max_iterations && n > 0 {
            let step_start = Instant::now();
            if opts.deadline.is_some_and(|d| step_start + step_time >= d) {
                break;
            }
            // The target holds the render of `cur` here (from evaluate).
            jacobian_pixels = self.linearise(model, cur, &layout, grid, opts)?;
            let mut accepted = false;
            for _ in 0..8 {
                if self.solve(n, eps).is_none() {
                    eps *= 10.0;
                    continue;
                }
                apply_step(cur, &layout, &self.delta, &mut self.candidate);
                // Moved out and back (no copy): `evaluate` borrows the fitter mutably.
                let cand =
                    std::mem::replace(&mut self.candidate, FaceParams::neutral(0, 0, 0, 0.0));
                let ev_c = self.evaluate(model, &cand, &layout, opts);
                self.candidate = cand;
                let ev_c = ev_c?;
                if ev_c.energy < ev.energy {
                    let gain = (ev.energy - ev_c.energy) / ev.energy.max(1e-12);
                    // The accepted state becomes current; the old one is the next candidate's
                    // buffer.
                    std::mem::swap(cur, &mut self.candidate);
                    ev = ev_c;
                    eps = (eps / 3.0).max(1e-7);
                    accepted = true;
                    iterations += 1;
                    small_steps = if gain < opts.tolerance {
                        small_steps + 1
                    } else {
                        0
                    };
                    if small_steps >= opts.patience.max(1) {
                        converged = true;
                    }
                    break;
                }
                eps = (eps * 10.0).min(1e7);
                rejected += 1;
            }
            first_step_done.get_or_insert_with(Instant::now);
            step_time = step_start.elapsed();
            if !accepted {
                converged = true; // no direction lowers E at any damping: a minimum
                // Leave the target holding the render of `cur`.
                self.render(model, cur)?;
                break;
            }
            if converged {
                break;
            }
        }
        Ok(FitResult {
            params: (),
            energy: ev.energy,
            observed_variance: ev.observed_variance,
            residual: ev.residual,
            iterations,
            converged,
            covered: ev.covered,
            rejected,
            first_step_done,
            start_residual,
            jacobian_pixels,
        })
    }

    /// Builds the normal equations at `cur` into `self.h` (`J^T W J` plus the priors' Hessian,
    /// `n x n` row-major) and `self.g` (the energy's gradient, halved), over the bound grid;
    /// the target must hold the render of `cur` (as [`Fitter::evaluate`] leaves it).
    fn linearise(
        &mut self,
        model: &FaceModel,
        cur: &FaceParams,
        layout: &Layout,
        grid: &Grid,
        opts: &FitOptions,
    ) -> Result<usize, RenderError> {
        loop {
            #[cfg(target_arch = "x86_64")]
            let used = if super::has_avx2_fma() {
                // SAFETY: the CPU has the features `linearise_avx2` is compiled for (checked
                // above).
                unsafe { self.linearise_avx2(model, cur, layout, grid, opts) }?
            } else {
                self.linearise_impl(model, cur, layout, grid, opts)?
            };
            #[cfg(not(target_arch = "x86_64"))]
            let used = self.linearise_impl(model, cur, layout, grid, opts)?;
            match used {
                Some(used) => return Ok(used),
                // The thread the Gram's blocks went to is gone: again, on this thread alone.
                None => self.gram.set_offload(None),
            }
        }
    }

    /// [`Fitter::linearise`] compiled for AVX2 and FMA, the Jacobian's preparation and its
    /// pixels inlined: 8 lanes for the loops the compiler vectorises, and the same values (Rust
    /// never contracts a multiply and an add).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn linearise_avx2(
        &mut self,
        model: &FaceModel,
        cur: &FaceParams,
        layout: &Layout,
        grid: &Grid,
        opts: &FitOptions,
    ) -> Result<Option<usize>, RenderError> {
        self.linearise_impl(model, cur, layout, grid, opts)
    }

    /// The body of [`Fitter::linearise`]; `None` if the Gram's offload failed.
    #[inline(always)]
    fn linearise_impl(
        &mut self,
        model: &FaceModel,
        cur: &FaceParams,
        layout: &Layout,
        grid: &Grid,
        opts: &FitOptions,
    ) -> Result<Option<usize>, RenderError> {
        let mut used = 0;
        let n = layout.n;
        let inv_s2 = 1.0 / (opts.sigma * opts.sigma) as f64;
        let c_cap = opts.cap_cost();
        let n_grid = grid.count().max(1) as f64;
        let (nx, ny) = grid.dims();
        self.scratch.expression_normals = opts.expression_normals;
        self.scratch.identity_normals = opts.identity_normals;
        self.scratch.prepare(
            model,
            cur,
            self.renderer.vertices_cam(),
            &self.target.tri_id,
            layout,
        );
        self.gram.reset(n);
        self.g.clear();
        self.g.resize(n, 0.0);
        {
            let frame = Frame {
                model,
                params: cur,
                cam: &self.grid_cam,
                texture: &self.texture,
                renderer: &self.renderer,
                target: &self.target,
            };
            // Without the photometric term no pixel adds anything.
            for y in (0..ny).filter(|_| opts.photometric) {
                for x in 0..nx {
                    let i = (y * nx + x) as usize;
                    if opts.cap_outliers
                        && self.target.tri_id[i] != NO_TRIANGLE
                        && opts.pixel_cost(self.target.color[i] - self.obs[i]) >= c_cap
                    {
                        continue; // capped: flat, no pull
                    }
                    if !pixel_jacobian(&frame, layout, &self.scratch, x, y, &mut self.rows) {
                        continue;
                    }
                    used += 1;
                    let r = self.target.color[i] - self.obs[i];
                    let wt = [0, 1, 2]
                        .map(|c| (huber_weight(r[c], opts.huber) as f64 * inv_s2 / n_grid) as f32);
                    // Over every column, not just the ones written (the others are zero and
                    // add exactly nothing): plain slices, which vectorise, in place of
                    // scattered, bounds-checked reads.
                    let (j0, rest) = self.rows.split_at(n);
                    let (j1, j2) = rest.split_at(n);
                    for (((g, &a0), &a1), &a2) in self.g.iter_mut().zip(j0).zip(j1).zip(j2) {
                        *g += (a0 * wt[0] * r[0] + a1 * wt[1] * r[1] + a2 * wt[2] * r[2]) as f64;
                    }
                    for (c, row) in self.rows.chunks_exact(n).enumerate() {
                        self.gram.push(row, wt[c]);
                    }
                    self.rows.fill(0.0);
                }
            }
            #[cfg(feature = "check-jacobian")]
            {
                let pixels: Vec<(u32, u32)> = (0..ny)
                    .step_by(2)
                    .flat_map(|y| (0..nx).step_by(2).map(move |x| (x, y)))
                    .filter(|&(x, y)| self.target.tri_id[(y * nx + x) as usize] != NO_TRIANGLE)
                    .collect();
                let (median, worst, col) = super::jacobian::check_against_reference(
                    &frame,
                    layout,
                    &self.scratch,
                    &pixels,
                )?;
                tracing::info!(
                    median_relative_difference = median,
                    worst_relative_difference = worst,
                    worst_column = col,
                    pixels = pixels.len(),
                    "analytic vs finite-difference Jacobian"
                );
            }
        }
        let Ok(sum) = self.gram.finish() else {
            return Ok(None); // the offload's thread is gone
        };
        self.h.clear();
        self.h.extend(sum.iter().map(|&v| v as f64));
        self.add_prior_terms(cur, layout, opts);
        // The shape of `cur` is in `shape` (from the render the target holds).
        self.features.add_normal_equations(
            model,
            &self.shape,
            cur,
            layout,
            &self.cam,
            &opts.features,
            &mut self.h,
            &mut self.g,
        );
        Ok(Some(used))
    }

    /// The normal equations of the energy of `p` (free set `set`, over `grid` of `image`):
    /// its energy, `H` (`n x n` row-major, Gauss-Newton plus the priors) and the gradient `g`
    /// (both halved), so that `H delta = -g` is the undamped step. For solvers that couple
    /// several frames ([`super::person`]).
    #[allow(clippy::too_many_arguments)]
    pub fn normal_equations(
        &mut self,
        model: &FaceModel,
        cam: &Camera,
        image: &[u8],
        p: &FaceParams,
        set: &ParamSet,
        grid: &Grid,
        opts: &FitOptions,
    ) -> Result<(f32, &[f64], &[f64]), RenderError> {
        let layout = Layout::new(model, set);
        self.rows.resize(3 * layout.n, 0.0);
        self.bind(cam, image, grid);
        let ev = self.evaluate(model, p, &layout, opts)?;
        self.linearise(model, p, &layout, grid, opts)?;
        Ok((ev.energy, &self.h, &self.g))
    }

    fn add_prior_terms(&mut self, p: &FaceParams, layout: &Layout, opts: &FitOptions) {
        let n = layout.n;
        let s = 1.0 / opts.prior_pixels as f64;
        let mut add = |i: usize, w: f64, value: f64| {
            self.h[i * n + i] += w * s;
            self.g[i] += w * s * value;
        };
        let person = opts.person_prior_scale as f64;
        for (k, i) in layout.identity.clone().enumerate() {
            add(i, person, p.identity[k] as f64);
        }
        for (k, i) in layout.texture.clone().enumerate() {
            add(i, person, p.texture[k] as f64);
        }
        for (k, i) in layout.expression.clone().enumerate() {
            if !layout.is_lid(k) {
                let scale = match opts.expression_scale {
                    Some((j, scale)) if j == k => scale,
                    _ => 1.0,
                };
                add(
                    i,
                    (opts.expression_prior * scale) as f64,
                    p.expression[k] as f64,
                );
            }
        }
        for (k, i) in layout.gaze.clone().enumerate() {
            let sd2 = (GAZE_SD_DEG * GAZE_SD_DEG) as f64;
            add(i, 1.0 / sd2, p.gaze_deg[k / 2][k % 2] as f64);
        }
        if !layout.colour.is_empty() {
            let c = layout.colour.start;
            for k in 0..3 {
                let (g, o) = (p.light.gain[k] - 1.0, p.light.offset[k]);
                add(c + k, 1.0 / (GAIN_SD * GAIN_SD) as f64, g as f64);
                add(c + 3 + k, 1.0 / (OFFSET_SD * OFFSET_SD) as f64, o as f64);
            }
        }
        if let Some((q, wt)) = &opts.temporal {
            let wt = *wt as f64;
            for (k, i) in layout.expression.clone().enumerate() {
                add(i, wt, (p.expression[k] - q.expression[k]) as f64);
            }
            if !layout.translation.is_empty() {
                for a in 0..3 {
                    add(
                        layout.translation.start + a,
                        wt * TRANSLATION_SCALE as f64,
                        (p.pose.t_cm[a] - q.pose.t_cm[a]) as f64,
                    );
                }
                let dr = rotation_vector(p.pose.rotation * q.pose.rotation.transpose());
                for a in 0..3 {
                    add(
                        layout.rotation.start + a,
                        wt * ROTATION_SCALE as f64,
                        dr[a] as f64,
                    );
                }
            }
        }
        if layout.gaze.len() == 4 {
            // The vergence prior couples the eyes: w (left - right)^2 per angle.
            let w = s / (VERGENCE_SD_DEG * VERGENCE_SD_DEG) as f64;
            for a in 0..2 {
                let (l, r) = (layout.gaze.start + a, layout.gaze.start + 2 + a);
                let d = (p.gaze_deg[0][a] - p.gaze_deg[1][a]) as f64;
                self.h[l * n + l] += w;
                self.h[r * n + r] += w;
                self.h[l * n + r] -= w;
                self.h[r * n + l] -= w;
                self.g[l] += w * d;
                self.g[r] -= w * d;
            }
        }
        if opts.expression_linear != 0.0 {
            // The linear pull's gradient (halved, as `g` is); it adds nothing to `H`.
            let gl = 0.5 * s * opts.expression_linear as f64;
            for (k, i) in layout.expression.clone().enumerate() {
                if !layout.is_lid(k) {
                    self.g[i] += gl;
                }
            }
        }
    }

    /// Solves `(H + eps (diag H + I)) delta = -g` into `self.delta`.
    fn solve(&mut self, n: usize, eps: f64) -> Option<()> {
        // `a` and `rhs` are reused: the factorisation takes `a` and gives it back, so a step
        // allocates nothing (only a failed factorisation drops the buffer, to be made again).
        if self.a.nrows() != n {
            self.a = nalgebra::DMatrix::zeros(n, n);
        }
        if self.rhs.nrows() != n {
            self.rhs = nalgebra::DVector::zeros(n);
        }
        for i in 0..n {
            for j in 0..n {
                self.a[(i, j)] = self.h[i * n + j];
            }
            self.a[(i, i)] += eps * (self.h[i * n + i] + 1e-6);
        }
        let a = std::mem::replace(&mut self.a, nalgebra::DMatrix::zeros(0, 0));
        let chol = a.cholesky()?;
        for (r, v) in self.rhs.iter_mut().zip(&self.g) {
            *r = -v;
        }
        chol.solve_mut(&mut self.rhs);
        self.a = chol.unpack_dirty();
        if self.rhs.iter().any(|v| !v.is_finite()) {
            return None;
        }
        for (d, v) in self.delta.iter_mut().zip(self.rhs.iter()) {
            *d = *v as f32;
        }
        Some(())
    }
}

/// Standard deviation of the gaze prior (each angle), degrees.
pub const GAZE_SD_DEG: f32 = 15.0;

/// The gaze's prior term (before the division by [`FitOptions::prior_pixels`]): both eyes'
/// angles over [`GAZE_SD_DEG`] and their difference over [`VERGENCE_SD_DEG`], squared.
pub fn gaze_prior(gaze_deg: &crate::model::Gaze) -> f32 {
    let [angles, vergence] = gaze_prior_parts(gaze_deg);
    angles + vergence
}

/// [`gaze_prior`]'s two sums: the angles', the vergence's.
fn gaze_prior_parts(gaze_deg: &crate::model::Gaze) -> [f32; 2] {
    [
        gaze_deg
            .iter()
            .flatten()
            .map(|g| (g / GAZE_SD_DEG).powi(2))
            .sum::<f32>(),
        (0..2)
            .map(|a| ((gaze_deg[0][a] - gaze_deg[1][a]) / VERGENCE_SD_DEG).powi(2))
            .sum::<f32>(),
    ]
}

/// Standard deviation of the vergence prior, degrees: the difference between the two eyes' yaw
/// (and pitch). The eyes turn together; looking at something 50 cm away they converge by about
/// 7 degrees in all. Without it each eye's few sample pixels are fitted alone, and the two
/// eyes' yaws can disagree by up to 20 degrees (a cross-eyed avatar).
pub const VERGENCE_SD_DEG: f32 = 3.0;

/// Temporal prior scales: squared cm and squared radians count as this many squared weights.
pub const TRANSLATION_SCALE: f32 = 1.0;
pub const ROTATION_SCALE: f32 = 400.0;

/// Whether the weights `key` was made from differ from `w`; if they do, `key` becomes `w`
/// (reusing its buffer).
fn stale(key: &mut Option<Vec<f32>>, w: &[f32]) -> bool {
    if key.as_deref() == Some(w) {
        return false;
    }
    let k = key.get_or_insert_with(Vec::new);
    k.clear();
    k.extend_from_slice(w);
    true
}

/// The temporal prior's distance between a state and a prediction.
pub fn temporal_distance(p: &FaceParams, q: &FaceParams) -> f32 {
    let ex: f32 = p
        .expression
        .iter()
        .zip(&q.expression)
        .map(|(a, b)| (a - b) * (a - b))
        .sum();
    let t = (p.pose.t_cm - q.pose.t_cm).length_squared() * TRANSLATION_SCALE;
    let r = rotation_vector(p.pose.rotation * q.pose.rotation.transpose()).length_squared()
        * ROTATION_SCALE;
    ex + t + r
}

/// Axis times angle (radians) of a rotation.
pub fn rotation_vector(r: glam::Mat3) -> Vec3 {
    let q = glam::Quat::from_mat3(&r);
    let (axis, angle) = q.to_axis_angle();
    let angle = if angle > std::f32::consts::PI {
        angle - std::f32::consts::TAU
    } else {
        angle
    };
    axis * angle
}

/// Prior scale of the camera's colour gains about 1 ([`crate::model::Light::gain`]).
pub const GAIN_SD: f32 = 0.15;
/// Prior scale of its colour offsets about 0, colour units.
pub const OFFSET_SD: f32 = 0.05;

/// The colour response's prior energy (before the division by the prior's pixels): the gains'
/// and offsets' squared distances from none, in their prior scales.
fn colour_prior(l: &crate::model::Light) -> f32 {
    (0..3)
        .map(|k| ((l.gain[k] - 1.0) / GAIN_SD).powi(2) + (l.offset[k] / OFFSET_SD).powi(2))
        .sum()
}

#[inline]
/// The RGB8 colour of pixel `i` of `image`, in [0, 1].
pub(super) fn observed(image: &[u8], i: usize) -> Vec3 {
    Vec3::new(
        image[3 * i] as f32,
        image[3 * i + 1] as f32,
        image[3 * i + 2] as f32,
    ) * (1.0 / 255.0)
}

/// Huber function: `r^2 / 2` inside `delta`, linear outside.
#[inline]
pub fn huber(r: f32, delta: f32) -> f32 {
    let a = r.abs();
    if a <= delta {
        0.5 * r * r
    } else {
        delta * (a - 0.5 * delta)
    }
}

/// IRLS weight of the Huber function.
#[inline]
pub fn huber_weight(r: f32, delta: f32) -> f32 {
    let a = r.abs();
    if a <= delta { 1.0 } else { delta / a }
}

/// A subset of a model's triangles (with their materials), in the model's order: what
/// [`Fitter::render_full_part`] draws. Its buffers are reused from one subset to the next.
#[derive(Default)]
pub struct MeshPart {
    triangles: Vec<[u16; 3]>,
    materials: Vec<Material>,
    marked: Vec<bool>,
}

impl MeshPart {
    /// Room for all of `model`'s triangles, so that choosing a subset allocates nothing.
    pub fn reserve(&mut self, model: &FaceModel) {
        let n = model.triangles.len();
        self.triangles.reserve(n);
        self.materials.reserve(n);
        self.marked.reserve(model.n_vertices());
    }

    /// The triangles of `model` that `keep` chooses, and every triangle that shares a vertex
    /// with one of those, in the model's order.
    pub fn choose(&mut self, model: &FaceModel, mut keep: impl FnMut(&[u16; 3]) -> bool) {
        self.marked.clear();
        self.marked.resize(model.n_vertices(), false);
        for t in &model.triangles {
            if keep(t) {
                for &v in t {
                    self.marked[usize::from(v)] = true;
                }
            }
        }
        self.triangles.clear();
        self.materials.clear();
        for (t, m) in model.triangles.iter().zip(&model.tri_material) {
            if t.iter().any(|&v| self.marked[usize::from(v)]) {
                self.triangles.push(*t);
                self.materials.push(*m);
            }
        }
    }

    /// The number of triangles chosen.
    pub fn len(&self) -> usize {
        self.triangles.len()
    }

    /// Whether none is.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }
}
