//! The acquisition stage: one acquisition of the bench frame from its detector box (the
//! single-image fit and the settling in the tracker's energy), alone and with the coarse
//! stage's second worker taking the coarsest level's jobs beside it on another thread, as live,
//! realtime and `--fast` tracking run it. The two give the same fit to the bit (`tests/fit.rs`).
//! Inputs from a fixed seed.
#[path = "../tests/common/mod.rs"]
mod common;
use criterion::{Criterion, criterion_group, criterion_main};
use facetrack::aaaam::Database;
use facetrack::fit::detect::{Detector, DetectorConfig};
use facetrack::fit::image::{CoarseHelper, CoarseTask, ImageFitter};
use facetrack::model;
use facetrack::pipeline::TrackConfig;
use facetrack::pipeline::acquire::{Acquirer, image_config};
use facetrack::render::Camera;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};

/// The bench's end of a worker thread (the pipeline's coarse stage, in miniature).
struct Worker {
    tasks: SyncSender<Arc<CoarseTask>>,
    done: Receiver<()>,
}

impl CoarseHelper for Worker {
    fn offer(&mut self, task: Arc<CoarseTask>) -> bool {
        self.tasks.try_send(task).is_ok()
    }
    fn wait(&mut self) {
        let _ = self.done.recv();
    }
}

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
    let mut acquirer = Acquirer::new(&m, &cam, &cfg, db.clone()).expect("acquirer");
    let mut group = c.benchmark_group("acquire");
    group.sample_size(10);
    group.bench_function("one_acquisition_640x480", |b| {
        b.iter(|| acquirer.acquire(&m, 0, &rgb, face_box).expect("acquire"))
    });
    let (tasks, task_rx) = sync_channel::<Arc<CoarseTask>>(1);
    let (done_tx, done) = sync_channel::<()>(1);
    std::thread::scope(|sc| {
        sc.spawn(|| {
            let mut f = ImageFitter::new(&m, &cam, image_config(&cfg), db.clone()).expect("fitter");
            for task in task_rx {
                f.set_image(task.image());
                f.take_jobs(&m, &task);
                drop(task);
                if done_tx.send(()).is_err() {
                    return;
                }
            }
        });
        let mut worker = Worker { tasks, done };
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
