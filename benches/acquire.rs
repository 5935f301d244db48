//! The acquisition stage: one acquisition of the bench frame from its detector box (the
//! single-image fit and the settling in the tracker's energy), alone and with the coarse
//! stage's second worker taking the coarsest level's jobs beside it on another thread and then
//! adding the finer fits' normal equations' blocks, as live, realtime and `--fast` tracking run
//! it. The two give the same fit to the bit (`tests/fit.rs`).
//! Inputs from a fixed seed.
#[path = "../tests/common/mod.rs"]
mod common;
use criterion::{Criterion, criterion_group, criterion_main};
use facetrack::aaaam::Database;
use facetrack::fit::detect::{Detector, DetectorConfig};
use facetrack::fit::gram::{Offload, offload_pair};
use facetrack::fit::image::{CoarseHelper, CoarseTask, CoarseWork, ImageFitter};
use facetrack::model;
use facetrack::pipeline::TrackConfig;
use facetrack::pipeline::acquire::{Acquirer, image_config};
use facetrack::render::Camera;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};

/// The bench's end of a worker thread (the pipeline's coarse stage, in miniature).
struct Worker {
    tasks: SyncSender<CoarseWork>,
    done: Receiver<()>,
}

impl CoarseHelper for Worker {
    fn offer(&mut self, task: Arc<CoarseTask>) -> bool {
        self.tasks.try_send(CoarseWork::Task(task)).is_ok()
    }
    fn wait(&mut self) {
        let _ = self.done.recv();
    }
    fn gram(&mut self) -> Option<Offload> {
        let (offload, server) = offload_pair();
        self.tasks.try_send(CoarseWork::Blocks(server)).ok()?;
        Some(offload)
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
    let (tasks, task_rx) = sync_channel::<CoarseWork>(1);
    let (done_tx, done) = sync_channel::<()>(1);
    std::thread::scope(|sc| {
        sc.spawn(|| {
            let mut f = ImageFitter::new(&m, &cam, image_config(&cfg), db.clone()).expect("fitter");
            for work in task_rx {
                let task = match work {
                    CoarseWork::Task(task) => task,
                    CoarseWork::Blocks(server) => {
                        server.serve();
                        continue;
                    }
                };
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
