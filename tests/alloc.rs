//! The hot path allocates nothing per frame: a warm live tracker step (the refinement stage's
//! work on a tracked frame, its solver iterations included) reuses the buffers it owns. Counted
//! by a global allocator that counts the allocations of the calling thread only (the test
//! harness runs tests on several threads).
mod common;
use facetrack::aaaam::Database;
use facetrack::model;
use facetrack::pipeline::{Hints, Step, TrackConfig, TrackState};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::{Duration, Instant};

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    // `try_with`: the allocator is also called while a thread's locals are torn down.
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

// SAFETY: every call is forwarded to the system allocator unchanged; counting touches only a
// const-initialised thread-local cell (no allocation, no destructor).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static COUNTING: Counting = Counting;

/// Allocations made by this thread so far.
fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

#[test]
fn a_warm_live_tracker_step_allocates_nothing() {
    let m = model::embedded().unwrap();
    let db = Database::embedded(&m).unwrap();
    // The live tracker's settings at the 12 ms budget; each step gets a second, so
    // that what it does does not depend on the machine's load.
    let cfg = TrackConfig::from_budget(12.0);
    let common::LiveStart {
        mut source,
        mut frame,
        mut tracker,
        ..
    } = common::live_start_on_the_pose_clip(&m, &db, &cfg);
    tracker.reserve_aaaam(&db);
    // As the refinement stage steps it: into one reused step, with the lookup stage's AAAAM
    // (the one nearest the last estimate) for the coarse update.
    let mut step = Step::empty(TrackState::Acquiring);
    let mut per_step = Vec::new();
    while source.read(&mut frame).unwrap() && frame.seq < 60 {
        let rotation = tracker.estimate().unwrap().pose.rotation;
        let hints = Hints {
            aaaam: db.nearest(rotation),
            ..Hints::default()
        };
        let deadline = Instant::now() + Duration::from_secs(1);
        let before = allocations();
        tracker
            .step_into(&m, &frame.rgb, hints, deadline, &mut step)
            .unwrap();
        let made = allocations() - before;
        assert_eq!(step.state, TrackState::Tracking, "frame {}", frame.seq);
        // Taking a keyframe (a copy of the frame, lent out for the joint person fit; never
        // handed back here) is an event, not the per-frame path.
        let lent = step.person.take().is_some();
        per_step.push((frame.seq, made, lent));
    }
    eprintln!("(frame, allocations, keyframe lent): {per_step:?}");
    // The first tracked frame grows the buffers; from the second on, nothing.
    let allocating: Vec<_> = per_step
        .iter()
        .filter(|&&(seq, made, lent)| seq >= 2 && !lent && made > 0)
        .collect();
    assert!(
        allocating.is_empty(),
        "warm steps that allocated (frame, allocations, lent): {allocating:?}; expected none"
    );
    assert!(per_step.iter().any(|s| s.2), "no keyframe was lent");
}
