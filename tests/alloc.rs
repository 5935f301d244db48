//! The hot path allocates nothing per frame: a warm live tracker step (the refinement stage's
//! work on a tracked frame, its solver iterations included) reuses the buffers it owns, and so
//! does the output stage's record of a tracked frame. Counted by a global allocator that counts
//! the allocations of each thread (the test harness runs tests on several threads), and of the
//! pipeline's stage threads by their names.
mod common;
use facetrack::aaaam::Database;
use facetrack::model;
use facetrack::pipeline::{Feed, Hints, Step, TrackConfig, TrackState};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

struct Counting;

/// The pipeline's stage threads, as `pipeline::run` names them (the output stage runs on the
/// caller's thread).
const STAGES: [&str; 4] = ["ft-capture", "ft-lookup", "ft-acquire", "ft-refine"];
/// Allocations of the threads named in [`STAGES`], so far.
static BY_STAGE: [AtomicU64; 4] = [const { AtomicU64::new(0) }; 4];
const UNNAMED: u8 = u8::MAX - 1;
const UNKNOWN: u8 = u8::MAX;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
    /// This thread's index in [`STAGES`], once looked up.
    static STAGE: Cell<u8> = const { Cell::new(UNKNOWN) };
    static LOOKING_UP: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    // `try_with`: the allocator is also called while a thread's locals are torn down.
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
    let _ = STAGE.try_with(|stage| {
        if stage.get() == UNKNOWN {
            // The thread's handle may allocate on first use: that allocation is not counted.
            if LOOKING_UP.with(|l| l.replace(true)) {
                return;
            }
            let name = std::thread::current()
                .name()
                .and_then(|n| STAGES.iter().position(|s| *s == n));
            stage.set(name.map_or(UNNAMED, |i| i as u8));
            LOOKING_UP.with(|l| l.set(false));
        }
        if let Some(c) = BY_STAGE.get(stage.get() as usize) {
            c.fetch_add(1, Ordering::Relaxed);
        }
    });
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
    // The live tracker's settings at the 12 ms budget.
    warm_live_steps_allocate_nothing(&TrackConfig::from_budget(12.0));
}

#[test]
fn a_warm_live_tracker_step_with_the_gaze_search_allocates_nothing() {
    warm_live_steps_allocate_nothing(&TrackConfig {
        gaze_step_deg: facetrack::pipeline::GAZE_STEP_DEG,
        ..TrackConfig::from_budget(12.0)
    });
}

/// Steps a live tracker with `cfg` over the shipped pose clip and counts each warm step's
/// allocations; each step gets a second, so that what it does does not depend on the
/// machine's load.
fn warm_live_steps_allocate_nothing(cfg: &TrackConfig) {
    let m = model::embedded().unwrap();
    let db = Database::embedded(&m).unwrap();
    let common::LiveStart {
        mut source,
        mut frame,
        mut tracker,
        ..
    } = common::live_start_on_the_pose_clip(&m, &db, cfg);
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

#[test]
fn the_output_stage_writes_a_warm_tracked_frame_without_allocating() {
    let m = model::embedded().unwrap();
    let db = Database::embedded(&m).unwrap();
    let clip = common::recording("synth_pose_s7001.mjpeg.avi");
    let source = facetrack::capture::open(&clip).unwrap();
    // Offline replay: every frame is processed, the tracker acquires inline, and the records
    // come in order to this thread (the output stage's), where each is written as JSON into a
    // reused buffer, as `facetrack track` writes it to its file.
    let cfg = TrackConfig::from_budget(12.0);
    let mut line = Vec::new();
    // (frame, state, timing keys, this thread's allocations since the last record's)
    let mut per_record: Vec<(u64, String, Vec<String>, u64)> = Vec::with_capacity(100);
    let mut stage_counts = Vec::with_capacity(100);
    let mut last = allocations();
    let summary = facetrack::pipeline::run(&m, &db, source, &cfg, Feed::Offline, |r| {
        let made = allocations() - last;
        line.clear();
        serde_json::to_writer(&mut line, r)?;
        line.push(b'\n');
        let fit = r.fit.as_ref().expect("tracker fields");
        per_record.push((
            r.frame,
            fit.state.clone().unwrap_or_default(),
            fit.timings_ms.keys().cloned().collect(),
            made,
        ));
        stage_counts.push(BY_STAGE.each_ref().map(|c| c.load(Ordering::Relaxed)));
        last = allocations();
        Ok(())
    })
    .unwrap();
    assert_eq!(summary.records, 90);
    // What each stage thread allocated over the records of frames 40 to 89 (for the record:
    // the JPEG decoder allocates in capture; the lookup's periodic detector checks allocate;
    // the refinement allocates on its person keyframes and re-acquisitions).
    let window: Vec<u64> = (0..STAGES.len())
        .map(|i| stage_counts[89][i] - stage_counts[39][i])
        .collect();
    eprintln!("allocations of frames 40-89 by stage thread, {STAGES:?}: {window:?}");
    // A record allocates when it is the first of its kind: the first tracked one, the first
    // after a faceless one, or one whose timings add a stage (an acquisition, a person fit).
    let mut warm = 0;
    let mut allocating = Vec::new();
    for w in per_record.windows(2) {
        let (prev, cur) = (&w[0], &w[1]);
        if cur.0 >= 2 && cur.1 == "tracking" && prev.1 == "tracking" && cur.2 == prev.2 {
            warm += 1;
            if cur.3 > 0 {
                allocating.push((cur.0, cur.3));
            }
        }
    }
    eprintln!("warm tracked records: {warm}");
    assert!(warm >= 60, "only {warm} warm tracked records of 90");
    assert!(
        allocating.is_empty(),
        "warm tracked records whose output allocated (frame, allocations): {allocating:?}; expected none"
    );
}
