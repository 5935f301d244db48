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
use super::acquire::image_config;
use super::stages::{Ready, for_size};
use crate::aaaam::Database;
use crate::fit::gram::{Offload, offload_pair};
use crate::fit::image::{CoarseHelper, CoarseTask, CoarseWork, ImageFitter};
use crate::model::FaceModel;
use crossbeam_channel::{Receiver, Sender, TrySendError};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The acquisition stage's end of the coarse stage's channels.
pub(super) struct CoarseLink {
    pub tasks: Sender<CoarseWork>,
    pub done: Receiver<()>,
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

/// Takes jobs from each task that arrives until none is left (counting them in `jobs_run`),
/// then says so on `done`; between tasks, adds the blocks of the acquisition's normal equations
/// while it offloads them (counting them in `blocks_added`). Returns when the task channel closes or the acquisition stage is
/// gone.
pub(super) fn coarse_stage(
    model: &FaceModel,
    db: &Database,
    cfg: &TrackConfig,
    (size, ready, (jobs_run, blocks_added)): ((u32, u32), Ready, (&AtomicUsize, &AtomicUsize)),
    tasks: Receiver<CoarseWork>,
    done: Sender<()>,
) {
    let make =
        |cam: &crate::render::Camera| ImageFitter::new(model, cam, image_config(cfg), db.clone());
    // Built ahead for the source's size, as the acquisition's own fitter is.
    let cam = crate::render::Camera::new(size.0, size.1, cfg.focal_px);
    let mut fitter: Option<((u32, u32), ImageFitter)> = make(&cam).ok().map(|f| (size, f));
    drop(ready);
    // The frame the fitter's pyramid holds (kept, so that its address is not reused).
    let mut holds: Option<Arc<[u8]>> = None;
    for work in tasks {
        let task = match work {
            CoarseWork::Task(task) => task,
            CoarseWork::Blocks(server) => {
                // Until the acquisition drops its end (no `done`: it does not wait for this).
                let t = std::time::Instant::now();
                let blocks = server.serve();
                blocks_added.fetch_add(blocks, Ordering::Relaxed);
                let ms = t.elapsed().as_secs_f64() * 1e3;
                tracing::debug!(blocks, ms, "coarse helper blocks");
                continue;
            }
        };
        let cam = *task.camera();
        if let Ok(f) = for_size(&mut fitter, (cam.width, cam.height), || make(&cam)) {
            let t = std::time::Instant::now();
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
        if done.send(()).is_err() {
            return;
        }
    }
}
