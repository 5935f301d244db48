//! One iteration of the per-frame tracking set (pose, 53 expressions, gaze, light; identity and
//! texture held) at 640x480: render, residual, Jacobian, normal equations, solve, and the render
//! and energy of the candidate step. And one iteration of the single-image fit's last phase
//! (everything free: 50 identity and 20 texture modes, normal derivatives of the shape modes, the
//! fitter's 1500 samples). And one gaze step of the tracker. Inputs from a fixed seed.
#[path = "../tests/common/mod.rs"]
mod common;
use criterion::{Criterion, criterion_group, criterion_main};
use facetrack::fit::gaze::GazeSearch;
use facetrack::fit::params::ParamSet;
use facetrack::fit::solve::{FitOptions, Fitter};
use facetrack::model::{self, FaceParams};
use facetrack::render::Camera;

fn bench(c: &mut Criterion) {
    let m = model::embedded().expect("model");
    let (rgb, start) = common::bench_frame(&m);
    let cam = Camera::new(640, 480, None);
    let mut fitter = Fitter::new(&m, &cam);
    // The tracker's own settings under a 12 ms budget; SAMPLES=N overrides the sample count.
    let samples = std::env::var("SAMPLES").ok().and_then(|v| v.parse().ok());
    let opts = common::tracking_iteration_options(samples);
    let frame = Frame {
        m: &m,
        cam: &cam,
        rgb: &rgb,
        start: &start,
    };
    one_iteration(
        c,
        "fit/tracking_set_iteration_640x480",
        &mut fitter,
        &frame,
        &ParamSet::tracking(),
        &opts,
    );

    let image = facetrack::fit::image::ImageFitConfig::default();
    let all = ParamSet {
        identity: image.identity,
        expression: true,
        gaze: true,
        pose: true,
        light: true,
        colour: true,
        texture: image.texture,
    };
    let opts_all = FitOptions {
        max_iterations: 1,
        ..image.solver.clone()
    };
    one_iteration(
        c,
        "fit/all_parameters_iteration_640x480",
        &mut fitter,
        &frame,
        &all,
        &opts_all,
    );

    gaze_step(c, &mut fitter, &frame, &opts);
}

/// One tracker gaze step ([`GazeSearch::step`], 3 deg, the solver's prior at unit weight) from
/// the frame's start: six renders of the eye window at every other pixel.
fn gaze_step(c: &mut Criterion, fitter: &mut Fitter, f: &Frame, opts: &FitOptions) {
    let mut search = GazeSearch::new();
    search.reserve(f.m, f.cam, f.start);
    let mut p = f.start.clone();
    c.bench_function("fit/gaze_step_640x480", |b| {
        b.iter(|| {
            p.clone_from(f.start);
            search
                .step(fitter, f.m, f.cam, f.rgb, &mut p, opts, 3.0, 1.0)
                .expect("render")
        })
    });
}

/// The frame both benches fit, and the start they fit it from.
struct Frame<'a> {
    m: &'a model::FaceModel,
    cam: &'a Camera,
    rgb: &'a [u8],
    start: &'a FaceParams,
}

/// Benches one solver iteration of `set` under `opts` (`max_iterations` 1) from the frame's start,
/// on the grid laid over the start's render; prints the pixel counts it works on.
fn one_iteration(
    c: &mut Criterion,
    name: &str,
    fitter: &mut Fitter,
    f: &Frame,
    set: &ParamSet,
    opts: &FitOptions,
) {
    let grid = fitter
        .grid_for(f.m, f.cam, f.start, opts.samples, 0.15)
        .expect("render")
        .expect("face on screen");
    let r = fitter
        .fit(f.m, f.cam, f.rgb, f.start, set, &grid, opts)
        .expect("fit");
    eprintln!(
        "{name}: {} covered sample pixels (grid stride {}), {} of them in the normal equations (the rest over the cost cap), {} rejected steps",
        r.covered, grid.stride, r.jacobian_pixels, r.rejected
    );
    c.bench_function(name, |b| {
        b.iter(|| {
            fitter
                .fit(f.m, f.cam, f.rgb, f.start, set, &grid, opts)
                .expect("fit")
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
