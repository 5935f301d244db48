//! The gaze by search over the eyes.
//!
//! The iris is a few pixels across at 640x480. Where the fitted gaze is off, the pixels that show
//! it (iris drawn over sclera, or the reverse) are the fit's largest residuals: the Newton
//! solver's capped cost ([`FitOptions::cap_outliers`]) gives them no pull, and its sampling
//! grid (stride 3-5 at full resolution) lays only a few samples on each eye. So from a gaze
//! near 0 the solver stays near 0 whatever the eyes show.
//!
//! [`GazeSearch::run`] looks at every pixel of a window over both eyes (the eye landmarks' box,
//! grown) and tries gazes, both eyes alike: a line of yaws at the current pitch, a line of
//! pitches at the best yaw, then finer 3x3 steps around the best (37 renders of the window,
//! about 12 ms at 640x480). Its cost is the solver's per-pixel cost without the cap (Huber over
//! `sigma^2`), summed over the window; the current gaze is one of the candidates.
//!
//! The pitch is read from the iris alone: while the search runs, the lid shapes follow the
//! candidate's yaw ([`crate::model::lid_weights`]) but keep the current pitch's. The lids' height
//! is set as much by the identity and the expressions as by the gaze: with the pitch's lid shapes
//! following the candidates, the search reads the pitch several degrees off (up to 12 on a
//! synthetic clip), and the lid weights with it. Once a gaze is chosen the lids follow it in
//! full, as the model says.
//!
//! [`GazeSearch::step`] is the tracker's version for a frame that starts near the last one's
//! gaze (`TrackConfig::gaze_step_deg`): six renders of the window at every other pixel
//! ([`STEP_STRIDE`]) drawing only the triangles near the window, about 0.9 ms at 640x480
//! (`cargo bench --features bench --bench fit -- gaze_step`), moving the gaze up to a step a
//! frame, with the solver's gaze prior added to the window's cost (scaled to its pixels), so
//! that eyes the model does not explain (lids that move while the eyeball does not) are not
//! searched to the range's edge.

use super::solve::{FitOptions, Fitter, MeshPart, gaze_prior, observed};
use crate::model::{FaceModel, FaceParams};
use crate::render::{Camera, NO_TRIANGLE, RenderError};
use glam::{Vec2, Vec3};

/// Yaw range searched (+- this), degrees.
pub const SEARCH_YAW_DEG: f32 = 30.0;
/// Pitch range searched (+- this), degrees.
pub const SEARCH_PITCH_DEG: f32 = 20.0;
/// Steps of the first yaw and pitch lines, degrees; each finer pass halves them.
pub const YAW_STEP_DEG: f32 = 6.0;
pub const PITCH_STEP_DEG: f32 = 5.0;
/// Finer passes (3x3 around the best so far) after the two lines.
pub const FINE_PASSES: usize = 2;
/// [`GazeSearch::step`] looks at every this many pixels of the window, across and down.
pub const STEP_STRIDE: u32 = 2;
/// iBUG landmarks of the two eyes (36-41: the subject's right eye; 42-47: the left).
const EYE_LANDMARKS: std::ops::Range<usize> = 36..48;

/// Reusable buffers of the search.
#[derive(Default)]
pub struct GazeSearch {
    shape: Vec<Vec3>,
    obs: Vec<Vec3>,
    candidate: Option<FaceParams>,
    /// The vertices of the searched state projected into the image, and the triangles that
    /// [`GazeSearch::step`] draws.
    projected: Vec<Vec2>,
    part: MeshPart,
}

impl GazeSearch {
    pub fn new() -> GazeSearch {
        GazeSearch::default()
    }

    /// Searches the gaze of `p` on `image` (RGB8, the size of `cam`), rendering through
    /// `fitter`, and sets `p`'s gaze and lid shapes to the best found. Returns whether the gaze
    /// changed (only to a candidate scoring lower than the current gaze over the eye window).
    pub fn run(
        &mut self,
        fitter: &mut Fitter,
        model: &FaceModel,
        cam: &Camera,
        image: &[u8],
        p: &mut FaceParams,
        opts: &FitOptions,
    ) -> Result<bool, RenderError> {
        let Some((win_cam, mut cand, _)) = self.begin(model, cam, image, p, 1)? else {
            return Ok(false);
        };
        let current = p.gaze_deg;
        let obs = &self.obs;
        let mut cost_of = |gaze: [[f32; 2]; 2], cand: &mut FaceParams| {
            window_cost(
                fitter, model, &win_cam, obs, None, opts, cand, gaze, current,
            )
        };
        // The current state, with its own (possibly unequal) eyes, is the bar to beat.
        let base = cost_of(current, &mut cand)?;
        // Yaw along a line at the current pitch, then pitch at the best yaw, then finer 3x3
        // steps around the best.
        let mean = |a: usize| 0.5 * (current[0][a] + current[1][a]);
        let mut best = (base, [mean(0), mean(1)]);
        let mut try_gaze = |g: [f32; 2], best: &mut (f32, [f32; 2]), cand: &mut FaceParams| {
            let g = [
                g[0].clamp(-SEARCH_YAW_DEG, SEARCH_YAW_DEG),
                g[1].clamp(-SEARCH_PITCH_DEG, SEARCH_PITCH_DEG),
            ];
            let c = cost_of([g, g], cand)?;
            if c < best.0 {
                *best = (c, g);
            }
            Ok::<(), RenderError>(())
        };
        let line = |range: f32, step: f32| {
            let n = (range / step).round() as i32;
            (-n..=n).map(move |i| i as f32 * step)
        };
        let pitch = best.1[1];
        for yaw in line(SEARCH_YAW_DEG, YAW_STEP_DEG) {
            try_gaze([yaw, pitch], &mut best, &mut cand)?;
        }
        let yaw = best.1[0];
        for pitch in line(SEARCH_PITCH_DEG, PITCH_STEP_DEG) {
            try_gaze([yaw, pitch], &mut best, &mut cand)?;
        }
        let mut step = [YAW_STEP_DEG, PITCH_STEP_DEG];
        for _ in 0..FINE_PASSES {
            step = step.map(|s| 0.5 * s);
            let centre = best.1;
            for dy in -1..=1 {
                for dp in -1..=1 {
                    if (dy, dp) != (0, 0) {
                        let g = [
                            centre[0] + dy as f32 * step[0],
                            centre[1] + dp as f32 * step[1],
                        ];
                        try_gaze(g, &mut best, &mut cand)?;
                    }
                }
            }
        }
        self.candidate = Some(cand);
        tracing::debug!(?current, found = ?best.1, cost = best.0, base, "gaze search");
        if best.0 < base {
            p.gaze_deg = [best.1, best.1];
            model.set_lids_from_gaze(&p.gaze_deg, &mut p.expression);
            Ok(true)
        } else {
            Ok(false)
        }
    }

    /// One local step of the gaze of `p` (both eyes alike), for a tracked frame that starts
    /// near the last frame's gaze: the window's cost (at [`STEP_STRIDE`]) at `step_deg` either
    /// side of the current gaze in yaw and in pitch, then at the minimum of the parabola through
    /// each axis's three costs (at most `step_deg` away) on both axes together. `p` takes the
    /// lowest of those if it beats the current gaze. To each cost is added `prior_weight` times
    /// [`gaze_prior`]: the caller's scale of the solver's prior to the window's pixels. Six
    /// renders of the window; returns whether the gaze changed.
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &mut self,
        fitter: &mut Fitter,
        model: &FaceModel,
        cam: &Camera,
        image: &[u8],
        p: &mut FaceParams,
        opts: &FitOptions,
        step_deg: f32,
        prior_weight: f32,
    ) -> Result<bool, RenderError> {
        let Some((win_cam, mut cand, window)) = self.begin(model, cam, image, p, STEP_STRIDE)?
        else {
            return Ok(false);
        };
        self.choose_part(model, cam, p, &window);
        let current = p.gaze_deg;
        let (obs, part) = (&self.obs, Some(&self.part));
        // The current state, with its own (possibly unequal) eyes, is the bar to beat.
        let base = window_cost(
            fitter, model, &win_cam, obs, part, opts, &mut cand, current, current,
        )? + prior_weight * gaze_prior(&current);
        let mut cost_of = |g: [f32; 2], cand: &mut FaceParams| {
            let g = [
                g[0].clamp(-SEARCH_YAW_DEG, SEARCH_YAW_DEG),
                g[1].clamp(-SEARCH_PITCH_DEG, SEARCH_PITCH_DEG),
            ];
            window_cost(
                fitter,
                model,
                &win_cam,
                obs,
                part,
                opts,
                cand,
                [g, g],
                current,
            )
            .map(|c| (c + prior_weight * gaze_prior(&[g, g]), g))
        };
        let centre = [0, 1].map(|a| 0.5 * (current[0][a] + current[1][a]));
        let mut best = (base, None);
        let mut offset = [0.0f32; 2];
        for (a, offset) in offset.iter_mut().enumerate() {
            let at = |sign: f32| {
                let mut g = centre;
                g[a] += sign * step_deg;
                g
            };
            let (lo, g_lo) = cost_of(at(-1.0), &mut cand)?;
            let (hi, g_hi) = cost_of(at(1.0), &mut cand)?;
            for (c, g) in [(lo, g_lo), (hi, g_hi)] {
                if c < best.0 {
                    best = (c, Some(g));
                }
            }
            let curvature = lo - 2.0 * base + hi;
            *offset = if curvature > 0.0 {
                (0.5 * step_deg * (lo - hi) / curvature).clamp(-step_deg, step_deg)
            } else if lo.min(hi) < base {
                if lo < hi { -step_deg } else { step_deg }
            } else {
                0.0
            };
        }
        if offset != [0.0, 0.0] {
            let (c, g) = cost_of([centre[0] + offset[0], centre[1] + offset[1]], &mut cand)?;
            if c < best.0 {
                best = (c, Some(g));
            }
        }
        self.candidate = Some(cand);
        match best.1 {
            Some(g) => {
                p.gaze_deg = [g, g];
                model.set_lids_from_gaze(&p.gaze_deg, &mut p.expression);
                Ok(true)
            }
            None => Ok(false),
        }
    }

    /// Room for [`GazeSearch::step`] on frames of `cam` (eye windows up to a quarter of the
    /// image, sampled at [`STEP_STRIDE`]) and for `template`'s parameters, so that the
    /// tracker's steps allocate nothing.
    pub fn reserve(&mut self, model: &FaceModel, cam: &Camera, template: &FaceParams) {
        self.shape.reserve(model.n_vertices());
        self.projected.reserve(model.n_vertices());
        self.part.reserve(model);
        let n = (cam.n_pixels() / (4 * STEP_STRIDE * STEP_STRIDE) as usize).max(1);
        self.obs.reserve(n);
        self.candidate.get_or_insert_with(|| template.clone());
    }

    /// What a search starts with: the window observed at `stride` ([`GazeSearch::observe`]),
    /// a candidate state, a copy of `p` in the reused buffer (handed back in
    /// `self.candidate` when the search ends), and the window itself.
    fn begin(
        &mut self,
        model: &FaceModel,
        cam: &Camera,
        image: &[u8],
        p: &FaceParams,
        stride: u32,
    ) -> Result<Option<(Camera, FaceParams, EyeWindow)>, RenderError> {
        let Some((win_cam, window)) = self.observe(model, cam, image, p, stride)? else {
            return Ok(None);
        };
        let mut cand = self.candidate.take().unwrap_or_else(|| p.clone());
        cand.clone_from(p);
        Ok(Some((win_cam, cand, window)))
    }

    /// The observed colours of the eye window of `p` on `image` (RGB8, the size of `cam`), every
    /// `stride`-th pixel across and down, into `self.obs`; the window's camera (its pixels those
    /// samples) and the window, or `None` when the eyes are not in the image.
    fn observe(
        &mut self,
        model: &FaceModel,
        cam: &Camera,
        image: &[u8],
        p: &FaceParams,
        stride: u32,
    ) -> Result<Option<(Camera, EyeWindow)>, RenderError> {
        let expected = 3 * cam.n_pixels();
        if image.len() != expected {
            return Err(RenderError::ImageSize {
                width: cam.width,
                height: cam.height,
                expected,
                got: image.len(),
            });
        }
        let Some(window) = self.eye_window(model, cam, p) else {
            return Ok(None);
        };
        let EyeWindow { x0, y0, w, h, .. } = window;
        let (nx, ny) = (w.div_ceil(stride), h.div_ceil(stride));
        self.obs.clear();
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = (x0 + i * stride, y0 + j * stride);
                self.obs.push(observed(image, (y * cam.width + x) as usize));
            }
        }
        Ok(Some((cam.window(x0, y0, stride, nx, ny), window)))
    }

    /// The window over both eyes (inside the image): the box of the 12 eye landmarks grown
    /// sideways by 0.3 and up and down by 0.5 eye widths (an eye taken as a third of the box's
    /// width), so that it holds the lids.
    fn eye_window(&mut self, model: &FaceModel, cam: &Camera, p: &FaceParams) -> Option<EyeWindow> {
        model.shape_of(p, &mut self.shape);
        let (mut lo, mut hi) = (Vec2::splat(f32::MAX), Vec2::splat(f32::MIN));
        for l in model.landmarks.get(EYE_LANDMARKS)? {
            let x = cam.project(p.pose.apply(model.surface_point(l, &self.shape)));
            lo = lo.min(x);
            hi = hi.max(x);
        }
        let w = hi.x - lo.x;
        if !lo.is_finite() || !hi.is_finite() || w <= 2.0 {
            return None;
        }
        let eye = w / 3.0;
        let x0 = (lo.x - 0.3 * eye).max(0.0) as u32;
        let y0 = (lo.y - 0.5 * eye).max(0.0) as u32;
        let x1 = ((hi.x + 0.3 * eye).ceil().max(0.0) as u32).min(cam.width);
        let y1 = ((hi.y + 0.5 * eye).ceil().max(0.0) as u32).min(cam.height);
        (x1 > x0 && y1 > y0).then(|| EyeWindow {
            x0,
            y0,
            w: x1 - x0,
            h: y1 - y0,
            eye_px: eye,
        })
    }

    /// The triangles a step draws ([`MeshPart::choose`]): those of the state `p` whose
    /// projection's box comes within half an eye's width of `window` (or that reach
    /// behind the camera), and their neighbours. A step's candidates move the eyes and lids by
    /// a pixel or so, so every triangle that covers a window pixel in any of them is one of
    /// these, with all the triangles its vertex normals are made of: the window renders as the
    /// whole mesh's render would, for a fraction of the triangles. Needs `self.shape` to be
    /// the shape of `p` (as [`GazeSearch::eye_window`] leaves it).
    fn choose_part(&mut self, model: &FaceModel, cam: &Camera, p: &FaceParams, window: &EyeWindow) {
        let EyeWindow {
            x0,
            y0,
            w,
            h,
            eye_px,
        } = *window;
        let margin = 0.5 * eye_px;
        let lo = Vec2::new(x0 as f32 - margin, y0 as f32 - margin);
        let hi = Vec2::new((x0 + w) as f32 + margin, (y0 + h) as f32 + margin);
        self.projected.clear();
        self.projected.extend(self.shape.iter().map(|&v| {
            let c = p.pose.apply(v);
            if c.z > 0.0 { cam.project(c) } else { Vec2::NAN }
        }));
        let projected = &self.projected;
        self.part.choose(model, |t| {
            let q = t.map(|v| projected[usize::from(v)]);
            if !q.iter().all(|q| q.is_finite()) {
                return true;
            }
            let (a, b) = (q[0].min(q[1]).min(q[2]), q[0].max(q[1]).max(q[2]));
            a.x <= hi.x && b.x >= lo.x && a.y <= hi.y && b.y >= lo.y
        });
    }
}

/// A window over both eyes ([`GazeSearch::eye_window`]): its corner, width and height in image
/// pixels, and an eye's width in pixels.
#[derive(Clone, Copy)]
struct EyeWindow {
    x0: u32,
    y0: u32,
    w: u32,
    h: u32,
    eye_px: f32,
}

/// The cost over the eye window of `cand` at `gaze`: the solver's per-pixel cost without its cap,
/// `c_out` for a pixel the model does not cover. The lids follow the candidate's yaw but keep
/// the pitch of `current` (see the module's text). With `part`, only its triangles are drawn.
#[allow(clippy::too_many_arguments)]
fn window_cost(
    fitter: &mut Fitter,
    model: &FaceModel,
    win_cam: &Camera,
    obs: &[Vec3],
    part: Option<&MeshPart>,
    opts: &FitOptions,
    cand: &mut FaceParams,
    gaze: [[f32; 2]; 2],
    current: [[f32; 2]; 2],
) -> Result<f32, RenderError> {
    cand.gaze_deg = gaze;
    let lids = [0, 1].map(|e| [gaze[e][0], current[e][1]]);
    model.set_lids_from_gaze(&lids, &mut cand.expression);
    let t = match part {
        Some(part) => fitter.render_full_part(model, win_cam, cand, part)?,
        None => fitter.render_full(model, win_cam, cand)?,
    };
    let c_out = opts.uncovered_cost();
    Ok(obs
        .iter()
        .enumerate()
        .map(|(i, o)| {
            if t.tri_id[i] == NO_TRIANGLE {
                c_out
            } else {
                opts.pixel_cost(t.color[i] - *o)
            }
        })
        .sum())
}
