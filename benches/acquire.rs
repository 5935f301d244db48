//! The acquisition stage: one acquisition of the bench frame from its detector box (the
//! single-image fit and the settling in the tracker's energy), alone and with the coarse
//! stage's second worker taking the coarsest level's jobs beside it on another thread and then
//! adding the finer fits' normal equations' blocks, as live, realtime and `--fast` tracking run
//! it (with their fewer steps, `TrackConfig::live_acquire_iterations`). The two give the same fit to the bit (`tests/fit.rs`).
//! Inputs from a fixed seed.
#[path = "../tests/common/mod.rs"]
mod common;
use criterion::{Criterion, criterion_group, criterion_main};
use facetrack::aaaam::Database;
use facetrack::fit::detect::{Detector, DetectorConfig};
use facetrack::fit::image::ImageFitter;
use facetrack::model;
use facetrack::pipeline::TrackConfig;
use facetrack::pipeline::acquire::{Acquirer, Where, image_config};
use facetrack::pipeline::coarse::coarse_channels;
use facetrack::render::Camera;
use std::sync::atomic::AtomicUsize;

fn bench(c: &mut Criterion) {
    let m = model::embedded().expect("model");
    let (rgb, _) = common::bench_frame(&m);
    let cam = Camera::new(640, 480, None);
    let db = Database::embedded(&m).expect("db");
    let cfg = TrackConfig::default();
    let face_box = Detector::new(DetectorConfig::default())
        .expect("detector")
        .best(&rgb, 640, 480)
        .expect("detect")
        .expect("a face in the bench frame");
    let mut acquirer = Acquirer::new(&m, &cam, &cfg, db.clone(), Where::Live).expect("acquirer");
    let mut group = c.benchmark_group("acquire");
    group.sample_size(10);
    group.bench_function("one_acquisition_640x480", |b| {
        b.iter(|| acquirer.acquire(&m, 0, &rgb, face_box).expect("acquire"))
    });
    // The pipeline's coarse stage's own link and queue, the worker on a thread of the bench.
    let (mut worker, queue) = coarse_channels();
    let counts = (AtomicUsize::new(0), AtomicUsize::new(0));
    std::thread::scope(|sc| {
        sc.spawn(|| {
            let make = |cam: &Camera| {
                ImageFitter::new(&m, cam, image_config(&cfg, Where::Live), db.clone())
            };
            let mut fitter = Some(((640, 480), make(&cam).expect("fitter")));
            queue.run(&m, &mut fitter, make, (&counts.0, &counts.1));
        });
        group.bench_function("one_acquisition_640x480_with_the_coarse_worker", |b| {
            b.iter(|| {
                acquirer
                    .acquire_with(&m, 0, &rgb, face_box, Some(&mut worker))
                    .expect("acquire")
            })
        });
        drop(worker); // ends the worker thread
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
