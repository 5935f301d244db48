//! One person over several frames: identity and texture shared, each frame's pose, expressions,
//! gaze and light its own, fitted jointly.
//!
//! Why: in one image a deeper face turned less projects almost like a shallower face turned more
//! (to first order in the angle), so a single-image fit leaves much of the face's depth, and with
//! it the rotation, to the prior. Frames at different rotations break that trade-off (the
//! second-order terms differ), and the person's prior counts once instead of once per frame.
//!
//! Parameterisation: per frame the [`super::params`] vector of `set`; its identity and texture
//! entries are one shared block `S`, the rest of frame `i` its own block `L_i`. Energy: the sum
//! of the frames' [`Fitter`] energies, each with the person's prior scaled by 1/K
//! ([`FitOptions::person_prior_scale`]). A step solves the damped Gauss-Newton system by the
//! Schur complement of the frame blocks:
//!
//! ```text
//! (sum_i H_SS_i - H_SL_i D_i^-1 H_LS_i) dS = -(sum_i g_S_i - H_SL_i D_i^-1 g_L_i)
//! dL_i = -D_i^-1 (g_L_i + H_LS_i dS),   D_i = H_LL_i + eps (diag + I)
//! ```
//!
//! and is accepted only if the summed energy falls (else `eps` grows tenfold), so the result is
//! never worse than the start. Not a per-frame kernel: it allocates its K systems, and one
//! iteration costs about K single-frame steps with identity and texture free.

use super::params::{Layout, ParamSet, apply_step};
use super::solve::{FitOptions, Fitter, Grid};
use crate::model::{FaceModel, FaceParams};
use crate::render::{Camera, RenderError};
use nalgebra::{DMatrix, DVector};

/// One frame of the person: its RGB8 image (the camera's size), its state and its sample grid.
#[derive(Clone, Debug)]
pub struct Keyframe {
    pub rgb: Vec<u8>,
    pub params: FaceParams,
    pub grid: Grid,
}

/// The outcome of [`fit_person`].
#[derive(Clone, Copy, Debug)]
pub struct PersonFit {
    /// Summed energy at the start and at the end.
    pub start_energy: f32,
    pub energy: f32,
    /// Accepted steps.
    pub iterations: usize,
}

/// Fits the identity and texture modes of `set`, shared by `frames` (which must start with equal
/// identity and texture), and each frame's other parameters of `set`, in place: at most
/// `iterations` accepted steps, fewer if `cancelled` answers true (asked before each frame's
/// linearisation and each trial step; the frames then hold the last accepted step). Never raises
/// the summed energy.
#[allow(clippy::too_many_arguments)]
pub fn fit_person(
    fitter: &mut Fitter,
    model: &FaceModel,
    cam: &Camera,
    frames: &mut [Keyframe],
    set: &ParamSet,
    opts: &FitOptions,
    iterations: usize,
    cancelled: &dyn Fn() -> bool,
) -> Result<PersonFit, RenderError> {
    let layout = Layout::new(model, set);
    let n = layout.n;
    let shared: Vec<usize> = layout
        .identity
        .clone()
        .chain(layout.texture.clone())
        .collect();
    let local: Vec<usize> = (0..n).filter(|i| !shared.contains(i)).collect();
    let opts = FitOptions {
        person_prior_scale: opts.person_prior_scale / frames.len().max(1) as f32,
        ..opts.clone()
    };
    let mut energy = 0.0;
    for f in frames.iter() {
        energy += fitter.energy(model, cam, &f.rgb, &f.params, set, &f.grid, &opts)?;
    }
    let mut done = PersonFit {
        start_energy: energy,
        energy,
        iterations: 0,
    };
    if shared.is_empty() || frames.is_empty() {
        return Ok(done);
    }
    let mut eps = opts.eps as f64;
    let mut hs: Vec<DMatrix<f64>> = Vec::with_capacity(frames.len());
    let mut gs: Vec<DVector<f64>> = Vec::with_capacity(frames.len());
    let mut cands: Vec<FaceParams> = frames.iter().map(|f| f.params.clone()).collect();
    let mut delta = vec![0.0f32; n];
    'steps: while done.iterations < iterations {
        hs.clear();
        gs.clear();
        for f in frames.iter() {
            if cancelled() {
                break 'steps;
            }
            let (_, h, g) =
                fitter.normal_equations(model, cam, &f.rgb, &f.params, set, &f.grid, &opts)?;
            hs.push(DMatrix::from_row_slice(n, n, h));
            gs.push(DVector::from_column_slice(g));
        }
        let mut accepted = false;
        for _ in 0..8 {
            if cancelled() {
                break 'steps;
            }
            let Some(steps) = schur_step(&hs, &gs, &shared, &local, eps) else {
                eps *= 10.0;
                continue;
            };
            let mut e_c = 0.0;
            for ((f, c), (ds, dl)) in frames.iter().zip(cands.iter_mut()).zip(&steps) {
                for (k, &i) in shared.iter().enumerate() {
                    delta[i] = ds[k] as f32;
                }
                for (k, &i) in local.iter().enumerate() {
                    delta[i] = dl[k] as f32;
                }
                apply_step(&f.params, &layout, &delta, c);
                e_c += fitter.energy(model, cam, &f.rgb, c, set, &f.grid, &opts)?;
            }
            if e_c < energy {
                energy = e_c;
                for (f, c) in frames.iter_mut().zip(&cands) {
                    f.params.clone_from(c);
                }
                eps = (eps / 3.0).max(1e-7);
                accepted = true;
                break;
            }
            eps = (eps * 10.0).min(1e7);
        }
        if !accepted {
            break;
        }
        done.iterations += 1;
    }
    done.energy = energy;
    Ok(done)
}

/// The damped step by the Schur complement: per frame (shared step, local step); `None` if a
/// system is not positive definite at this damping.
fn schur_step(
    hs: &[DMatrix<f64>],
    gs: &[DVector<f64>],
    shared: &[usize],
    local: &[usize],
    eps: f64,
) -> Option<Vec<(DVector<f64>, DVector<f64>)>> {
    let ns = shared.len();
    let damp = |m: &mut DMatrix<f64>| {
        for i in 0..m.nrows() {
            m[(i, i)] += eps * (m[(i, i)] + 1e-6);
        }
    };
    let mut a = DMatrix::<f64>::zeros(ns, ns);
    let mut b = DVector::<f64>::zeros(ns);
    let mut parts = Vec::with_capacity(hs.len());
    for (h, g) in hs.iter().zip(gs) {
        let mut hss = h.select_rows(shared).select_columns(shared);
        let hsl = h.select_rows(shared).select_columns(local);
        let mut d = h.select_rows(local).select_columns(local);
        damp(&mut d);
        let chol = d.cholesky()?;
        let gl = g.select_rows(local);
        let y_mat = chol.solve(&hsl.transpose());
        let y_vec = chol.solve(&gl);
        damp(&mut hss);
        a += hss - &hsl * &y_mat;
        b += g.select_rows(shared) - &hsl * &y_vec;
        parts.push((y_mat, y_vec));
    }
    let ds = a.cholesky()?.solve(&(-b));
    if ds.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let mut out = Vec::with_capacity(parts.len());
    for (y_mat, y_vec) in parts {
        let dl: DVector<f64> = -(y_vec + y_mat * &ds);
        if dl.iter().any(|v| !v.is_finite()) {
            return None;
        }
        out.push((ds.clone(), dl));
    }
    Some(out)
}
