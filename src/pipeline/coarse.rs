//! The coarse stage (live, realtime and `--fast`): a second worker for the acquisition's
//! coarsest-level jobs, scoring the start rotations and fitting the kept starts
//! ([`ImageFitter::fit_box_with`]), and then for the blocks of its finer fits' normal
//! equations ([`CoarseHelper::gram`]), on a thread of its own.
//!
//! While a face is being acquired, the refinement has nothing to track and one core is idle
//! but for decoding: the coarse jobs are independent of one another, so this stage takes them
//! one at a time beside the acquisition stage, whichever is free; the finer fits run one after
//! another, so this stage adds each block of their `J^T W J` while the acquisition makes the
//! next block's rows. The acquisition's result is the same to the bit as it would be alone
//! (each job is the same arithmetic on either worker, its outcomes are taken in the jobs'
//! order, and the blocks are summed in theirs).

use super::TrackConfig;
use super::acquire::{Where, image_config};
use super::stages::{Ready, for_size};
use crate::aaaam::Database;
use crate::fit::gram::{Offload, offload_pair};
use crate::fit::image::{CoarseHelper, CoarseTask, CoarseWork, FitError, ImageFitter};
use crate::model::FaceModel;
use crate::render::Camera;
use crossbeam_channel::{Receiver, Sender, TrySendError, bounded};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// The acquisition's end of a coarse worker's channels: its [`CoarseHelper`].
pub struct CoarseLink {
    tasks: Sender<CoarseWork>,
    done: Receiver<()>,
}

/// The worker's end: [`CoarseQueue::run`] on the worker's thread.
pub struct CoarseQueue {
    tasks: Receiver<CoarseWork>,
    done: Sender<()>,
}

/// A connected [`CoarseLink`] and [`CoarseQueue`] (one task out at a time).
pub fn coarse_channels() -> (CoarseLink, CoarseQueue) {
    let (tasks, task_rx) = bounded(1);
    let (done_tx, done) = bounded(1);
    (
        CoarseLink { tasks, done },
        CoarseQueue {
            tasks: task_rx,
            done: done_tx,
        },
    )
}

impl CoarseHelper for CoarseLink {
    fn offer(&mut self, task: Arc<CoarseTask>) -> bool {
        match self.tasks.try_send(CoarseWork::Task(task)) {
            Ok(()) => true,
            // Busy (it cannot be: one task is out at a time) or gone: the acquisition runs them.
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => false,
        }
    }

    fn wait(&mut self) {
        // A stage gone (it panicked) lets go too: the acquisition runs any job it left.
        let _ = self.done.recv();
    }

    fn gram(&mut self) -> Option<Offload> {
        let (offload, server) = offload_pair();
        self.tasks.try_send(CoarseWork::Blocks(server)).ok()?;
        Some(offload)
    }
}

/// The coarse stage: its fitter built ahead for the source's size (as the acquisition's own
/// is), then [`CoarseQueue::run`].
pub(super) fn coarse_stage(
    model: &FaceModel,
    db: &Database,
    cfg: &TrackConfig,
    (size, ready, counts): ((u32, u32), Ready, (&AtomicUsize, &AtomicUsize)),
    queue: CoarseQueue,
) {
    let make =
        |cam: &Camera| ImageFitter::new(model, cam, image_config(cfg, Where::Live), db.clone());
    let cam = Camera::new(size.0, size.1, cfg.focal_px);
    let mut fitter: Option<((u32, u32), ImageFitter)> = make(&cam).ok().map(|f| (size, f));
    drop(ready);
    queue.run(model, &mut fitter, make, counts);
}

impl CoarseQueue {
    /// Takes jobs from each task that arrives until none is left, on `fitter` (made again by
    /// `make` for another frame size), then says so on `done`; between tasks, adds the blocks
    /// of the acquisition's normal equations while it offloads them. Counts the jobs and the
    /// blocks in `counts`. Returns when the link is dropped.
    pub fn run(
        self,
        model: &FaceModel,
        fitter: &mut Option<((u32, u32), ImageFitter)>,
        make: impl Fn(&Camera) -> Result<ImageFitter, FitError>,
        (jobs_run, blocks_added): (&AtomicUsize, &AtomicUsize),
    ) {
        // The frame the fitter's pyramid holds (kept, so that its address is not reused).
        let mut holds: Option<Arc<[u8]>> = None;
        for work in self.tasks {
            let task = match work {
                CoarseWork::Task(task) => task,
                CoarseWork::Blocks(server) => {
                    // Until the acquisition drops its end (no `done`: it does not wait for
                    // this).
                    let t = Instant::now();
                    let blocks = server.serve();
                    blocks_added.fetch_add(blocks, Ordering::Relaxed);
                    let ms = t.elapsed().as_secs_f64() * 1e3;
                    tracing::debug!(blocks, ms, "coarse helper blocks");
                    continue;
                }
            };
            let cam = *task.camera();
            if let Ok(f) = for_size(fitter, (cam.width, cam.height), || make(&cam)) {
                let t = Instant::now();
                if !holds.as_ref().is_some_and(|h| Arc::ptr_eq(h, task.image())) {
                    f.set_image(task.image());
                    holds = Some(task.image().clone());
                }
                let t_img = t.elapsed().as_secs_f64() * 1e3;
                let n = f.take_jobs(model, &task);
                jobs_run.fetch_add(n, Ordering::Relaxed);
                tracing::debug!(
                    n,
                    ms_image = t_img,
                    ms = t.elapsed().as_secs_f64() * 1e3,
                    "coarse helper"
                );
            }
            // A fitter that cannot be made takes no job: the acquisition runs them all.
            drop(task);
            if self.done.send(()).is_err() {
                return;
            }
        }
    }
}
