//! Coarse-to-fine fitting over an image pyramid: each level halves the image (2x2 box filter) and
//! the camera (`f/2`, `c' = (c + 0.5)/2 - 0.5`, keeping pixel centres at integer coordinates).
//! Coarse levels widen the basin of convergence and make early iterations cheap.

use super::gaze::GazeSearch;
use super::landmarks::LandmarkTarget;
use super::params::ParamSet;
use super::solve::{FitOptions, FitResult, Fitter, Grid};
use crate::model::{FaceModel, FaceParams};
use crate::render::{Camera, RenderError};

/// One phase of a fit: a pyramid level, the free parameters and an iteration limit.
#[derive(Clone, Debug)]
pub struct Phase {
    pub level: usize,
    pub set: ParamSet,
    pub iterations: usize,
}

/// The camera of pyramid level `level`.
pub fn level_camera(cam: &Camera, level: usize) -> Camera {
    let mut c = *cam;
    for _ in 0..level {
        c = Camera {
            fx: c.fx * 0.5,
            fy: c.fy * 0.5,
            cx: (c.cx + 0.5) * 0.5 - 0.5,
            cy: (c.cy + 0.5) * 0.5 - 0.5,
            width: c.width / 2,
            height: c.height / 2,
        };
    }
    c
}

/// Halves an RGB8 image with a 2x2 box filter into `out` (`(w/2) x (h/2)`).
pub fn downsample(rgb: &[u8], w: u32, h: u32, out: &mut Vec<u8>) {
    let (w2, h2) = ((w / 2) as usize, (h / 2) as usize);
    let w = w as usize;
    out.clear();
    out.resize(w2 * h2 * 3, 0);
    for y in 0..h2 {
        for x in 0..w2 {
            for c in 0..3 {
                let i = |xx: usize, yy: usize| rgb[(yy * w + xx) * 3 + c] as u32;
                let s = i(2 * x, 2 * y)
                    + i(2 * x + 1, 2 * y)
                    + i(2 * x, 2 * y + 1)
                    + i(2 * x + 1, 2 * y + 1);
                out[(y * w2 + x) * 3 + c] = ((s + 2) / 4) as u8;
            }
        }
    }
}

/// Fitters and images for every pyramid level, reused across calls.
pub struct PyramidFitter {
    levels: Vec<(Camera, Vec<u8>, Fitter)>,
}

impl PyramidFitter {
    pub fn new(model: &FaceModel, cam: &Camera, n_levels: usize) -> PyramidFitter {
        let levels = (0..n_levels.max(1))
            .map(|l| {
                let c = level_camera(cam, l);
                (c, Vec::new(), Fitter::new(model, &c))
            })
            .collect();
        PyramidFitter { levels }
    }

    /// [`Fitter::set_gram_offload`] on every level.
    pub fn set_gram_offload(&mut self, offload: Option<super::gram::Offload>) {
        for (_, _, f) in &mut self.levels {
            f.set_gram_offload(offload.clone());
        }
    }

    pub fn n_levels(&self) -> usize {
        self.levels.len()
    }

    /// The fitter of level 0 (full resolution).
    pub fn finest_mut(&mut self) -> &mut Fitter {
        &mut self.levels[0].2
    }

    /// The camera of a level (clamped to the coarsest).
    pub fn camera(&self, level: usize) -> Camera {
        self.levels[level.min(self.levels.len() - 1)].0
    }

    /// The energy of `p` on a level's image over `grid` (for choosing among starts).
    pub fn energy(
        &mut self,
        level: usize,
        model: &FaceModel,
        p: &FaceParams,
        set: &ParamSet,
        grid: &Grid,
        opts: &FitOptions,
    ) -> Result<f32, RenderError> {
        let l = level.min(self.levels.len() - 1);
        let (cam, img, fitter) = &mut self.levels[l];
        fitter.energy(model, cam, img, p, set, grid, opts)
    }

    /// [`GazeSearch::run`] on the full-resolution image.
    pub fn search_gaze(
        &mut self,
        search: &mut GazeSearch,
        model: &FaceModel,
        p: &mut FaceParams,
        opts: &FitOptions,
    ) -> Result<bool, RenderError> {
        let (cam, img, fitter) = &mut self.levels[0];
        search.run(fitter, model, cam, img, p, opts)
    }

    /// Gives every level the feature term's points ([`super::features`]), given in full-image
    /// pixels and scaled to the level's (the points weigh the same at every level: the noise
    /// scale is scaled too, in [`PyramidFitter::fit`]).
    pub fn set_features(&mut self, targets: &[LandmarkTarget]) {
        for (l, (_, _, fitter)) in self.levels.iter_mut().enumerate() {
            let s = 0.5f32.powi(l as i32);
            fitter
                .features
                .set_targets(targets.iter().map(|t| LandmarkTarget {
                    px: (t.px + 0.5) * s - 0.5,
                    ..*t
                }));
        }
    }

    /// Switches the feature term off on every level.
    pub fn clear_features(&mut self) {
        for (_, _, fitter) in &mut self.levels {
            fitter.features.clear();
        }
    }

    /// Builds the pyramid of `rgb` (which must match the level-0 camera).
    pub fn set_image(&mut self, rgb: &[u8]) {
        self.levels[0].1.clear();
        self.levels[0].1.extend_from_slice(rgb);
        for l in 1..self.levels.len() {
            let (prev, rest) = self.levels.split_at_mut(l);
            let (pc, pimg, _) = &prev[l - 1];
            downsample(pimg, pc.width, pc.height, &mut rest[0].1);
        }
    }

    /// Runs the phases in order, each starting where the last ended. The sampling grid of each
    /// phase is laid over the render of its start (grown by `margin`).
    pub fn fit(
        &mut self,
        model: &FaceModel,
        start: &FaceParams,
        phases: &[Phase],
        opts: &FitOptions,
        margin: f32,
    ) -> Result<Option<FitResult>, RenderError> {
        let mut cur = start.clone();
        let mut last = None;
        let mut total = 0;
        for ph in phases {
            let l = ph.level.min(self.levels.len() - 1);
            let (cam, img, fitter) = &mut self.levels[l];
            let Some(grid) = fitter.grid_for(model, cam, &cur, opts.samples, margin)? else {
                return Ok(None);
            };
            let mut o = FitOptions {
                max_iterations: ph.iterations,
                ..opts.clone()
            };
            o.features.sigma_px *= 0.5f32.powi(l as i32);
            let t = std::time::Instant::now();
            let r = fitter.fit(model, cam, img, &cur, &ph.set, &grid, &o)?;
            tracing::debug!(
                level = l,
                iterations = r.iterations,
                rejected = r.rejected,
                pixels = r.jacobian_pixels,
                ms = t.elapsed().as_secs_f64() * 1e3,
                "phase"
            );
            total += r.iterations;
            cur = r.params.clone();
            last = Some(r);
        }
        Ok(last.map(|mut r| {
            r.iterations = total;
            r
        }))
    }
}
