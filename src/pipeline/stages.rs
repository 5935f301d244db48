//! The stages on their threads and the channels between them (see the module doc of
//! [`super`]).

use super::TrackConfig;
use super::acquire::{Acquired, Acquirer, Where};
use super::coarse::{CoarseLink, coarse_channels, coarse_stage};
use super::landmarks::{
    FrameLandmarks, Latest, Offer, landmark_stage, landmark_stage_beside, latest_for,
    offer_channels,
};
use super::person::{PersonAaaam, PersonLink, person_stage};
use super::placement::Placement;
use super::series::Series;
use super::tracker::{Hints, PersonJob, Step, TrackState, Tracker};
use crate::aaaam::{Aaaam, Database};
use crate::capture::{CaptureError, Frame, Source};
use crate::fit::detect::{DetectError, Detector, DetectorConfig, FaceBox};
use crate::fit::image::FitError;
use crate::model::FaceModel;
use crate::output::record::{FitFields, FrameRecord};
use crate::output::track::RecordMaker;
use crate::render::{Camera, RenderError};
use crossbeam_channel::{Receiver, Sender, TrySendError, bounded};
use ringbuf::HeapRb;
use ringbuf::traits::{Consumer, Producer, Split};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};
use thiserror::Error;

/// How frames are fed to the tracker.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Feed {
    /// Every frame, as fast as the pipeline takes them (the capture stage waits for room).
    Offline,
    /// Files at their container frame rate (times [`TrackConfig::playback_rate`]), as a camera
    /// would deliver them; only the newest frame is kept when the tracker falls behind. Live
    /// sources are always fed this way.
    Realtime,
    /// Every frame, as fast as the pipeline takes them, through the live tracker: acquisition
    /// and the joint person fits run on their own thread, as live and realtime. The refinement
    /// waits for each acquisition it asks for and then tracks from it on the same frame, so
    /// no frame is passed over as `acquiring` while one works. This is the throughput the
    /// live tracker sustains (`bench --fast`); offline replay instead acquires and fits the
    /// person inline, for accuracy that does not depend on the machine's load.
    Fast,
}

#[derive(Debug, Error)]
pub enum PipelineError {
    #[error(transparent)]
    Capture(#[from] CaptureError),
    #[error(transparent)]
    Fit(#[from] FitError),
    #[error(transparent)]
    Detect(#[from] DetectError),
    #[error(transparent)]
    Frontend(#[from] crate::frontend::FrontendError),
    #[error("render: {0}")]
    Render(#[from] RenderError),
    #[error(transparent)]
    Config(#[from] super::ConfigError),
    #[error("writing records: {0}")]
    Output(std::io::Error),
    #[error("{0}: frame {1} is {2}x{3}, expected {4}x{5} like the first frame")]
    FrameSize(String, u64, u32, u32, u32, u32),
    #[error("the {0} stage panicked")]
    Panic(&'static str),
    #[error("{0}: none of its pictures could be decoded ({1} skipped)")]
    NothingDecoded(String, usize),
}

/// What a run did.
#[derive(Clone, Debug, Default)]
pub struct RunSummary {
    /// Records produced (one per processed frame).
    pub records: usize,
    /// Frames with state `tracking`.
    pub tracked: usize,
    /// Frames dropped to keep up (live and realtime feed only); they have no record.
    pub dropped: usize,
    /// Pictures skipped because they could not be decoded ([`CaptureError::BadPicture`]: a
    /// damaged JPEG in a file or from a camera, a damaged image in a folder), each with a
    /// warning; they have no record, and the run goes on.
    pub skipped: usize,
    /// Frames whose first refinement step could not finish before the deadline.
    pub over_budget: usize,
    /// AAAAMs rebuilt for the person in the background and taken by the refinement.
    pub person_aaaams: usize,
    /// Jobs of the acquisitions' coarsest level (start scores, coarse fits) that the coarse
    /// stage ran beside the acquisition stage (live, realtime and fast; offline none).
    pub coarse_jobs: usize,
    /// Blocks of the acquisitions' finer fits' normal equations the coarse stage added
    /// ([`crate::fit::image::CoarseHelper::gram`]; offline none).
    pub coarse_blocks: usize,
    /// Wall time of the run, seconds.
    pub wall_s: f64,
    /// Seconds from the first record to the last (the steady state after the first frame's
    /// acquisition).
    pub after_first_s: f64,
    /// Per record: capture timestamp to finished record, ms (bounded: see [`Series`]).
    pub capture_to_result_ms: Series,
    /// Per stage, per record that has the stage: time spent, ms.
    pub stages_ms: BTreeMap<&'static str, Series>,
}

pub(super) struct Captured {
    pub(super) frame: Frame,
    capture_ms: f64,
}

/// A frame on its way to the refinement, with what the stages before it found.
pub(super) struct Job {
    pub(super) cap: Captured,
    aaaam: Option<usize>,
    detection: Option<Option<FaceBox>>,
    check: Option<Option<FaceBox>>,
    lookup_ms: f64,
    /// The landmark stage's points for this frame (`None`: no face found, or no such stage).
    pub(super) landmarks: Option<FrameLandmarks>,
    /// Time the landmark stage took on it, ms.
    pub(super) landmarks_ms: Option<f64>,
}

/// A frame's result on its way to the output stage, which hands it back (through the `spare`
/// ring) to carry a later frame's: its buffers are reused rather than made per frame.
struct Done {
    seq: u64,
    t: f64,
    captured: Instant,
    cam: Camera,
    step: Step,
    timings: Vec<(&'static str, f64)>,
}

impl Done {
    fn new(cam: Camera) -> Done {
        Done {
            seq: 0,
            t: 0.0,
            captured: Instant::now(),
            cam,
            step: Step::empty(TrackState::Acquiring),
            timings: Vec::new(),
        }
    }
}

/// Held by a stage while it sets up; dropping it tells capture the stage is ready (capture
/// waits for every one).
pub(super) struct Ready(#[allow(dead_code)] Sender<()>);

/// The refinement stage's state as the lookup stage sees it.
#[derive(Clone, Copy)]
struct Shared {
    state: TrackState,
    rotation: Option<glam::Mat3>,
    /// [`Tracker::acquired_box`]: where the detector's first check of a tracking run looks.
    acquired_box: Option<FaceBox>,
    /// AAAAMs rebuilt for the person that the refinement took (see
    /// [`TrackConfig::person_aaaams`]).
    person_aaaams: usize,
    /// The last frame whose record the output stage wrote (signalled on the pipeline's
    /// `written` condvar).
    written: Option<u64>,
}

/// The part of the per-frame budget kept back from the refinement for what follows it: the
/// output stage (its record takes about 0.5 ms, `cargo bench --bench pipeline`, but 3 ms at its
/// p99 in `bench` on a busy two-core machine) and the hand-overs between threads (up to a
/// millisecond), ms. With 2 ms kept back, the paced p99 latency is about a millisecond higher.
pub const OUTPUT_RESERVE_MS: f32 = 3.0;

/// Frames the lookup stage may hand on ahead of the refinement under [`Feed::Fast`] (live,
/// realtime and offline: one). The lookup stage runs each detector check (10-20 ms) after
/// handing its frame on, and takes no frame meanwhile: with one frame of room the refinement
/// (about 4 ms a frame) waits for the next, at every tenth frame. With four, the paced-out
/// frames cover the check (`bench --fast` about 17 % faster than with one, with the same
/// accuracy; more room gains nothing). The lookup's AAAAM and its check schedule then go by an
/// estimate up to four frames older.
const FAST_QUEUE: usize = 4;

/// Spare frame buffers in flight at most (the ring that returns them to capture).
const POOL: usize = 8;

/// Runs the pipeline on `source` until it ends, handing each record to `sink` in frame order.
/// Returns the first error after every record before it was handed over. Pictures that could
/// not be decoded are skipped and counted ([`RunSummary::skipped`]), not errors, unless no
/// picture at all could be ([`PipelineError::NothingDecoded`]).
pub fn run<S>(
    model: &FaceModel,
    db: &Database,
    source: Box<dyn Source>,
    cfg: &TrackConfig,
    feed: Feed,
    mut sink: S,
) -> Result<RunSummary, PipelineError>
where
    S: FnMut(&FrameRecord) -> std::io::Result<()> + Send,
{
    // One body behind a `dyn` sink (one call per record): generic, every caller's crate
    // compiled its own copy of the whole pipeline, a minute of a CI machine's clean build.
    run_dyn(model, db, source, cfg, feed, &mut sink)
}

fn run_dyn(
    model: &FaceModel,
    db: &Database,
    source: Box<dyn Source>,
    cfg: &TrackConfig,
    feed: Feed,
    sink: &mut (dyn FnMut(&FrameRecord) -> std::io::Result<()> + Send),
) -> Result<RunSummary, PipelineError> {
    cfg.validate()?;
    // The model's fit layout is part of loading it, not of the first frame's latency.
    model.fit_layout();
    let keep_newest = feed == Feed::Realtime || source.info().live;
    let name = source.info().name.clone();
    // The summary's per-record series are sized for the whole input when its length is known
    // (a live source's grow, amortised, past this many records, up to `Series::CAPACITY`).
    let expected_records = source.info().frames.unwrap_or(4096);
    // Every frame has the source's size (capture checks it): the stages build their fitters
    // for it before the first frame arrives, not on its latency.
    let size = (source.info().width, source.info().height);
    let background = keep_newest || feed == Feed::Fast;
    // Fast, the refinement waits for each acquisition (live, frames keep flowing meanwhile).
    let wait_acquisition = feed == Feed::Fast && !keep_newest;
    let (to_lookup, lookup_rx) =
        bounded::<Result<Captured, PipelineError>>(if keep_newest { 1 } else { 4 });
    let stale_rx = lookup_rx.clone();
    let queue = if wait_acquisition { FAST_QUEUE } else { 1 };
    let (to_refine, refine_rx) = bounded::<Result<Job, PipelineError>>(queue);
    // With the feature term on, the landmark stage sits between the lookup and the refinement
    // (offline, fast) or runs beside the refinement (live, realtime: see its module).
    let with_landmarks = cfg.feature_weight > 0.0;
    let beside = with_landmarks && keep_newest;
    let (offer, offered) = if beside {
        let (o, d) = offer_channels();
        (Some(o), Some(d))
    } else {
        (None, None)
    };
    let latest: Latest = Mutex::new(None);
    let latest = beside.then_some(&latest);
    let (lookup_tx, landmarks_rx) = if with_landmarks && !beside {
        let (tx, rx) = bounded::<Result<Job, PipelineError>>(queue);
        (tx, Some(rx))
    } else {
        (to_refine.clone(), None)
    };
    let (to_output, output_rx) = bounded::<Result<Done, PipelineError>>(64);
    let (mut pool_in, mut pool_out) = HeapRb::<Frame>::new(POOL).split();
    let (mut spare_in, mut spare_out) = HeapRb::<Done>::new(POOL).split();
    let shared = Mutex::new(Shared {
        state: TrackState::Acquiring,
        rotation: None,
        acquired_box: None,
        person_aaaams: 0,
        written: None,
    });
    let written = Condvar::new();
    let dropped = AtomicUsize::new(0);
    let skipped = AtomicUsize::new(0);
    // Raised when the refinement stops: a joint person fit still running is then of no use,
    // and the person stage abandons it rather than hold the pipeline's end (up to 80 ms
    // after the last record of the shipped pose clip in `--fast`).
    let closing = AtomicBool::new(false);
    // Acquisitions requested (see [`PersonLink::acquisitions`]).
    let acquisitions = AtomicU64::new(0);
    let coarse_jobs = AtomicUsize::new(0);
    let coarse_blocks = AtomicUsize::new(0);
    // Capture hands over its first frame once the stages behind it are built: their set-up
    // (about 20 ms in all on the shipped clip) is not the first frame's latency, nor the first
    // acquisition's.
    let (ready, ready_rx) = bounded::<()>(0);
    // Under `Feed::Fast`, the refinement gets a CPU to itself (see [`Placement`]).
    let placement = if wait_acquisition && cfg.fast_placement {
        Placement::throughput()
    } else {
        Placement::none()
    };
    let placement = &placement;
    let t_start = Instant::now();
    let result = std::thread::scope(|sc| {
        let capture = spawn(sc, placement, "capture", || {
            capture_stage(
                source,
                keep_newest,
                (feed == Feed::Realtime).then_some(cfg.playback_rate as f64),
                to_lookup,
                stale_rx,
                &mut pool_out,
                (&dropped, &skipped, ready_rx),
            )
        });
        let lookup = spawn(sc, placement, "lookup", || {
            lookup_stage(
                db,
                cfg,
                (keep_newest, wait_acquisition),
                &shared,
                &written,
                (lookup_rx, offer),
                lookup_tx,
            )
        });
        let landmarks = landmarks_rx.map(|rx| {
            let to_refine = to_refine.clone();
            let ready_landmarks = Ready(ready.clone());
            spawn(sc, placement, "landmarks", move || {
                landmark_stage(rx, to_refine, ready_landmarks)
            })
        });
        let landmarks = landmarks.or_else(|| {
            let (offered, latest) = (offered?, latest?);
            let ready_landmarks = Ready(ready.clone());
            Some(spawn(sc, placement, "landmarks", move || {
                landmark_stage_beside(offered, latest, ready_landmarks)
            }))
        });
        drop(to_refine);
        // Live and realtime, acquisition runs on its own thread so that frames keep flowing (as
        // `acquiring` records) while it works, and the person stage on another, so that the
        // joint person fits run beside the refinement (fast too); offline the tracker acquires
        // and fits the person inline.
        let (acq, background_stages) = if background {
            let (req_tx, req_rx) = bounded::<AcquireRequest>(1);
            let (done_tx, done_rx) = bounded::<Result<Option<Acquired>, PipelineError>>(1);
            let (recent_tx, recent_rx) = bounded::<RecentFrame>(CATCH_UP_FRAMES);
            let (person_tx, person_rx) = bounded::<PersonJob>(1);
            let (person_done_tx, person_done_rx) = bounded::<Result<PersonJob, PipelineError>>(1);
            let (aaaam_tx, aaaam_rx) = bounded::<Result<PersonAaaam, PipelineError>>(4);
            let (coarse_link, coarse_queue) = coarse_channels();
            let acquisitions = &acquisitions;
            let ready_acquire = Ready(ready.clone());
            let acquire = spawn(sc, placement, "acquire", move || {
                acquire_stage(
                    model,
                    db,
                    cfg,
                    (size, acquisitions, ready_acquire),
                    (req_rx, recent_rx, coarse_link),
                    done_tx,
                )
            });
            let ready_coarse = Ready(ready.clone());
            let coarse_counts = (&coarse_jobs, &coarse_blocks);
            let coarse = spawn(sc, placement, "coarse", move || {
                coarse_stage(
                    model,
                    db,
                    cfg,
                    (size, ready_coarse, coarse_counts),
                    coarse_queue,
                )
            });
            let link = PersonLink {
                closing: &closing,
                acquisitions,
                jobs: person_rx,
                done: person_done_tx,
                aaaams: aaaam_tx,
            };
            let person = spawn(sc, placement, "person", move || {
                person_stage(model, db, cfg, link)
            });
            (
                Some(AcquireLink {
                    request: req_tx,
                    recent: recent_tx,
                    done: done_rx,
                    person: person_tx,
                    person_done: person_done_rx,
                    aaaams: aaaam_rx,
                }),
                vec![("acquire", acquire), ("person", person), ("coarse", coarse)],
            )
        } else {
            (None, Vec::new())
        };
        let refine_ready = Ready(ready.clone());
        let refine = spawn(sc, placement, "refine", || {
            let _raise = RaiseOnDrop(&closing);
            refine_stage(
                model,
                db,
                cfg,
                (size, refine_ready),
                (keep_newest, wait_acquisition),
                &shared,
                (acq, latest),
                refine_rx,
                to_output,
                (&mut pool_in, &mut spare_out),
            )
        });
        let placed = placement.enter_caller("output");
        let out = output_stage(
            model,
            (&shared, &written),
            output_rx,
            &mut spare_in,
            (size, expected_records, Ready(ready)),
            sink,
        );
        drop(placed);
        let mut panicked = None;
        let stages = [("capture", capture), ("lookup", lookup), ("refine", refine)];
        let landmarks = landmarks.map(|h| ("landmarks", h));
        for (stage, h) in stages.into_iter().chain(landmarks).chain(background_stages) {
            if h.join().is_err() {
                panicked.get_or_insert(stage);
            }
        }
        match panicked {
            Some(stage) => Err(PipelineError::Panic(stage)),
            None => Ok(out),
        }
    });
    let (mut summary, error) = result?;
    if let Some(e) = error {
        return Err(e);
    }
    summary.dropped = dropped.load(Ordering::Relaxed);
    summary.skipped = skipped.load(Ordering::Relaxed);
    if summary.records == 0 && summary.skipped > 0 {
        return Err(PipelineError::NothingDecoded(name, summary.skipped));
    }
    summary.coarse_jobs = coarse_jobs.load(Ordering::Relaxed);
    summary.coarse_blocks = coarse_blocks.load(Ordering::Relaxed);
    summary.person_aaaams = lock(&shared).person_aaaams;
    summary.wall_s = t_start.elapsed().as_secs_f64();
    Ok(summary)
}

/// The shared state, also after a stage panicked while holding it.
fn lock(shared: &Mutex<Shared>) -> std::sync::MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(|e| e.into_inner())
}

/// Raises its flag when dropped: on every way out of a stage, a panic included.
struct RaiseOnDrop<'a>(&'a AtomicBool);

impl Drop for RaiseOnDrop<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

pub(super) fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn capture_stage(
    mut source: Box<dyn Source>,
    keep_newest: bool,
    paced: Option<f64>,
    tx: Sender<Result<Captured, PipelineError>>,
    stale: Receiver<Result<Captured, PipelineError>>,
    pool: &mut impl Consumer<Item = Frame>,
    (dropped, skipped, ready): (&AtomicUsize, &AtomicUsize, Receiver<()>),
) {
    // Until every stage behind has dropped its `Ready` (set up, or failed).
    let _ = ready.recv();
    let live = source.info().live;
    let mut spare: Option<Frame> = None;
    let mut clock: Option<(Instant, f64)> = None;
    let (w0, h0) = (source.info().width, source.info().height);
    let name = source.info().name.clone();
    loop {
        let mut frame = spare
            .take()
            .or_else(|| pool.try_pop())
            .unwrap_or_else(Frame::empty);
        let t = Instant::now();
        match source.read(&mut frame) {
            Ok(true) => {}
            Ok(false) => return, // dropping the sender ends the pipeline
            Err(e) if e.is_bad_picture() => {
                // One picture lost; the source goes on with the next. The message names the
                // file or device, the frame and what the decoder said.
                tracing::warn!("{e}; skipped");
                skipped.fetch_add(1, Ordering::Relaxed);
                spare = Some(frame);
                continue;
            }
            Err(e) => {
                let _ = tx.send(Err(e.into()));
                return;
            }
        }
        if (frame.width, frame.height) != (w0, h0) {
            let _ = tx.send(Err(PipelineError::FrameSize(
                name.clone(),
                frame.seq,
                frame.width,
                frame.height,
                w0,
                h0,
            )));
            return;
        }
        let capture_ms = ms_since(t);
        if let Some(rate) = paced.filter(|_| !live) {
            let (t0, s0) = *clock.get_or_insert((Instant::now(), frame.stream_time_s));
            let due = t0 + Duration::from_secs_f64((frame.stream_time_s - s0).max(0.0) / rate);
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
        if !live {
            frame.captured = Instant::now(); // handed to the pipeline
        }
        let msg = Ok(Captured { frame, capture_ms });
        if keep_newest {
            match tx.try_send(msg) {
                Ok(()) => {}
                Err(TrySendError::Full(msg)) => {
                    // The tracker is behind: replace the waiting frame by this newer one.
                    if let Ok(Ok(old)) = stale.try_recv() {
                        dropped.fetch_add(1, Ordering::Relaxed);
                        spare = Some(old.frame);
                    }
                    if tx.send(msg).is_err() {
                        return;
                    }
                }
                Err(TrySendError::Disconnected(_)) => return,
            }
        } else if tx.send(msg).is_err() {
            return;
        }
    }
}

fn lookup_stage(
    db: &Database,
    cfg: &TrackConfig,
    (live, wait_acquisition): (bool, bool),
    shared: &Mutex<Shared>,
    written: &Condvar,
    (rx, offer): (Receiver<Result<Captured, PipelineError>>, Option<Offer>),
    tx: Sender<Result<Job, PipelineError>>,
) {
    // Offline, an acquiring frame gets the cascade's box here, unless the landmark stage is on:
    // then its points (or its "no face") decide.
    let detect_for_acquisition = !live && cfg.feature_weight <= 0.0;
    let default_face = DetectorConfig::default().min_face_px;
    let mut detector: DetectorSlot = None;
    let mut check_rgb = Vec::new();
    let mut pending: Option<Option<FaceBox>> = None;
    // The last check's box (at the start of a tracking run, the acquisition's), and the region
    // of the frame the current check looks at. Seeded, the run's first check looks for a face
    // of about the acquired size near where it was found, not for any face in the whole frame
    // (on the shipped pose clip, less than half the time).
    let mut last_box: Option<FaceBox> = None;
    let mut seeded = false;
    let mut region = Region::default();
    // The check's own (it looks for faces near the last box's size, see `check_min_face`).
    let mut check_detector: DetectorSlot = None;
    // The last frame sent with a box for an acquisition the refinement waits for (fast feed).
    let mut awaiting: Option<u64> = None;
    for msg in rx {
        let cap = match msg {
            Ok(c) => c,
            Err(e) => {
                let _ = tx.send(Err(e));
                return;
            }
        };
        let t = Instant::now();
        if let Some(o) = &offer {
            o.offer(&cap.frame);
        }
        let s = *lock(shared);
        let aaaam = s.rotation.and_then(|r| db.nearest_index(r));
        let tracking = s.state == TrackState::Tracking;
        // With the landmark stage, its answer on every frame is the check (see the tracker).
        let check = tracking
            && cfg.feature_weight <= 0.0
            && cfg.detect_every > 0
            && cap.frame.seq % cfg.detect_every as u64 == 0;
        let (w, h) = (cap.frame.width, cap.frame.height);
        // Not tracking: the detector's box is needed now. Tracking: the periodic check runs on
        // a copy after the frame has gone on, and its answer rides with a later frame.
        // Fast, the refinement waits for the acquisition of the frame it got a box with: the
        // frames behind it need none, since its outcome decides them (and one still acquiring
        // without a box has the acquisition stage run the detector). Beside the acquisition,
        // their detection would slow it (by about 6 %).
        let behind_acquisition = awaiting.is_some_and(|j| s.written.is_none_or(|w| w < j));
        let detection = if tracking || !detect_for_acquisition || behind_acquisition {
            None
        } else {
            match detect(&mut detector, default_face, &cap.frame.rgb, w, h) {
                Ok(b) => {
                    tracing::debug!(seq = cap.frame.seq, ms = ms_since(t), "detection");
                    Some(b)
                }
                Err(e) => {
                    let _ = tx.send(Err(e));
                    return;
                }
            }
        };
        if !tracking {
            last_box = None;
            seeded = false;
        } else if !seeded {
            last_box = s.acquired_box;
            seeded = true;
        }
        if check {
            region = Region::around(last_box, w, h);
            region.copy(&cap.frame.rgb, w, &mut check_rgb);
        }
        let job_seq = cap.frame.seq;
        if wait_acquisition && matches!(detection, Some(Some(_))) {
            awaiting = Some(job_seq);
        }
        let job = Job {
            cap,
            aaaam,
            detection,
            check: if tracking { pending.take() } else { None },
            lookup_ms: ms_since(t),
            landmarks: None,
            landmarks_ms: None,
        };
        if tx.send(Ok(job)).is_err() {
            return;
        }
        pending = None;
        if check {
            // Live: once this frame's record is out (or after 50 ms), in the idle time before
            // the next frame. Beside the refinement, on two cores, it slows the refinement's
            // steps two- to threefold; beside the output stage, it delays the record.
            if live {
                let guard = lock(shared);
                let _ = written.wait_timeout_while(guard, Duration::from_millis(50), |s| {
                    s.written.is_none_or(|r| r < job_seq)
                });
            }
            let t = Instant::now();
            let min_face = check_min_face(last_box);
            let found = detect(
                &mut check_detector,
                min_face,
                &check_rgb,
                region.width,
                region.height,
            );
            tracing::debug!(?region, min_face, ms = ms_since(t), "detector check");
            match found {
                Ok(b) => {
                    let b = b.map(|b| region.to_frame(b));
                    last_box = b;
                    pending = Some(b);
                }
                Err(e) => {
                    let _ = tx.send(Err(e));
                    return;
                }
            }
        }
    }
}

/// The part of a frame the detector's periodic check looks at: around the last check's box,
/// grown by [`CHECK_GROW`] box widths on every side and rounded up to [`CHECK_ROUND`] pixels
/// (so that the detector's buffers are rarely resized), or the whole frame when there is no box.
/// A face found in it is near where the model was; the detector over the whole 640x480 frame
/// takes about 30 ms, which on two cores slows the refinement running beside it on each check
/// frame (the worst latencies of a paced run).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Region {
    x: u32,
    y: u32,
    width: u32,
    height: u32,
}

/// The smallest face the check looks for: [`CHECK_MIN_FACE`] of the last check's box (in steps
/// of 20 px, so that the detector is rarely remade), at least the detector's default. The
/// detector shrinks the frame by its window (40 px) over this size, so a 200 px face is looked
/// for in a frame shrunk 3 times rather than 1.5.
fn check_min_face(last: Option<FaceBox>) -> u32 {
    let default = DetectorConfig::default().min_face_px;
    let Some(b) = last else { return default };
    let want = (CHECK_MIN_FACE * b.width / 20.0).floor() as u32 * 20;
    want.max(default)
}

/// See [`check_min_face`].
const CHECK_MIN_FACE: f32 = 0.6;

/// See [`Region`].
const CHECK_GROW: f32 = 1.0;
const CHECK_ROUND: u32 = 64;

impl Region {
    fn around(b: Option<FaceBox>, w: u32, h: u32) -> Region {
        let full = Region {
            x: 0,
            y: 0,
            width: w,
            height: h,
        };
        let Some(b) = b else { return full };
        let side = |extent: f32, limit: u32| {
            let want = (extent * (1.0 + 2.0 * CHECK_GROW)).ceil() as u32;
            want.div_ceil(CHECK_ROUND)
                .saturating_mul(CHECK_ROUND)
                .min(limit)
        };
        let (cw, ch) = (side(b.width, w), side(b.height, h));
        let (cx, cy) = b.center();
        // Pixel centres at integer coordinates: the box's centre column is round(cx).
        let start = |c: f32, size: u32, limit: u32| {
            let x0 = (c - 0.5 * size as f32).round().max(0.0) as u32;
            x0.min(limit - size)
        };
        Region {
            x: start(cx, cw, w),
            y: start(cy, ch, h),
            width: cw,
            height: ch,
        }
    }

    /// Copies the region of an RGB8 frame `w` pixels wide into `out`.
    fn copy(&self, rgb: &[u8], w: u32, out: &mut Vec<u8>) {
        out.clear();
        for row in self.y..self.y + self.height {
            let start = 3 * (row as usize * w as usize + self.x as usize);
            out.extend_from_slice(&rgb[start..start + 3 * self.width as usize]);
        }
    }

    /// A box found in the region, in frame pixels.
    fn to_frame(self, b: FaceBox) -> FaceBox {
        FaceBox {
            x: b.x + self.x as f32,
            y: b.y + self.y as f32,
            ..b
        }
    }
}

/// A detector made on first use for the smallest face it looks for (remade when that changes).
type DetectorSlot = Option<(u32, Detector)>;

/// The best face box of at least `min_face_px`, with the slot's detector.
fn detect(
    detector: &mut DetectorSlot,
    min_face_px: u32,
    rgb: &[u8],
    w: u32,
    h: u32,
) -> Result<Option<FaceBox>, PipelineError> {
    let d = match detector {
        Some((m, d)) if *m == min_face_px => d,
        _ => {
            let d = Detector::new(DetectorConfig {
                min_face_px,
                ..Default::default()
            })?;
            &mut detector.insert((min_face_px, d)).1
        }
    };
    Ok(d.best(rgb, w, h)?)
}

/// A frame for the acquisition stage: its number, size, pixels and the detector's box.
struct AcquireRequest {
    seq: u64,
    width: u32,
    height: u32,
    rgb: Vec<u8>,
    /// `None`: run the detector first.
    face_box: Option<FaceBox>,
    /// The landmark stage's points of the frame: they place the face (no detector, no box).
    landmarks: Option<FrameLandmarks>,
}

/// Frames at most that wait for the acquisition stage's catch-up (copies of the frames the
/// refinement stage passed while the acquisition ran; when full, later ones are skipped).
const CATCH_UP_FRAMES: usize = 32;

/// The acquisition stage: detector, single-image fit, then a catch-up. While it fitted frame
/// `s`, later frames went by (under fast motion the face may have turned 50 degrees in them), so
/// a tracker of its own follows the state from `s` through the copies of those frames
/// (`recent`, each under the frame budget) until it holds the newest: the refinement stage then
/// takes a state for now, not for two thirds of a second ago. If the catch-up loses the face,
/// the acquisition reports no face. Each request taken counts in `acquisitions` (for the
/// person stage: another person estimate is coming).
fn acquire_stage(
    model: &FaceModel,
    db: &Database,
    cfg: &TrackConfig,
    (size, acquisitions, ready): ((u32, u32), &AtomicU64, Ready),
    (rx, recent, mut coarse): (Receiver<AcquireRequest>, Receiver<RecentFrame>, CoarseLink),
    tx: Sender<Result<Option<Acquired>, PipelineError>>,
) {
    let mut detector: DetectorSlot = None;
    let budget = Duration::from_secs_f64(cfg.budget_ms.max(1.0) as f64 / 1e3);
    // The catch-up's tracker leaves the person to the refinement stage's.
    let catch_up_cfg = TrackConfig {
        keyframes: 0,
        ..cfg.clone()
    };
    // Built ahead for the source's size (an error is reported by the first request instead).
    let cam = Camera::new(size.0, size.1, cfg.focal_px);
    let mut acquirer: Option<((u32, u32), Acquirer)> =
        Acquirer::new(model, &cam, cfg, db.clone(), Where::Live)
            .ok()
            .map(|a| (size, a));
    let mut catch_up: Option<((u32, u32), Tracker)> =
        Tracker::new(model, &cam, &catch_up_cfg, None)
            .ok()
            .map(|t| (size, t));
    drop(ready);
    for req in rx {
        // A new acquisition: another person estimate is coming (the person stage drops the
        // AAAAMs it still had to build for the last).
        acquisitions.fetch_add(1, Ordering::Relaxed);
        let size = (req.width, req.height);
        let cam = Camera::new(req.width, req.height, cfg.focal_px);
        let face_box = match (req.face_box, &req.landmarks) {
            (_, Some(_)) => None,
            (Some(b), None) => Some(b),
            (None, None) => match detect(
                &mut detector,
                DetectorConfig::default().min_face_px,
                &req.rgb,
                req.width,
                req.height,
            ) {
                Ok(Some(b)) => Some(b),
                Ok(None) => {
                    if tx.send(Ok(None)).is_err() {
                        return;
                    }
                    continue;
                }
                Err(e) => {
                    let _ = tx.send(Err(e));
                    return;
                }
            },
        };
        let a = match for_size(&mut acquirer, size, || {
            Acquirer::new(model, &cam, cfg, db.clone(), Where::Live)
        }) {
            Ok(a) => a,
            Err(e) => {
                let _ = tx.send(Err(e.into()));
                return;
            }
        };
        let result = match (face_box, &req.landmarks) {
            (Some(b), _) => a.acquire_with(model, req.seq, &req.rgb, b, Some(&mut coarse)),
            (None, Some(l)) => a.acquire_from_landmarks(model, req.seq, &req.rgb, l),
            (None, None) => Ok(None),
        }
        .map_err(PipelineError::from);
        let result = match result {
            Ok(Some(acq)) if acq.confidence >= cfg.acquire_confidence => {
                match for_size(&mut catch_up, size, || {
                    Tracker::new(model, &cam, &catch_up_cfg, None)
                }) {
                    Ok(tr) => follow(model, tr, acq, &recent, budget),
                    Err(e) => {
                        let _ = tx.send(Err(e.into()));
                        return;
                    }
                }
            }
            other => other,
        };
        if tx.send(result).is_err() {
            return;
        }
    }
}

/// The value in `slot`, made by `make` when there is none or it was made for another image
/// size (the acquisition and person stages' fitters and trackers are per camera).
pub(super) fn for_size<T, E>(
    slot: &mut Option<((u32, u32), T)>,
    size: (u32, u32),
    make: impl FnOnce() -> Result<T, E>,
) -> Result<&mut T, E> {
    let v = match slot.take() {
        Some((s, v)) if s == size => v,
        _ => make()?,
    };
    Ok(&mut slot.insert((size, v)).1)
}

/// A frame passed while an acquisition ran, for its catch-up: number, capture time, pixels.
type RecentFrame = (u64, Instant, Vec<u8>);

/// The most frames the catch-up passes over between two of its steps.
const CATCH_UP_STRIDE: u64 = 3;

/// The catch-up of [`acquire_stage`]: `tr` adopts `acq` and steps through the frames after it
/// in `recent` until none is waiting. Frames from before the acquisition are skipped. It steps
/// on every frame while a step takes under half the frames' interval; a slower step (a slow
/// machine, a step at its deadline) would chase the camera for seconds, so frames are then
/// passed over, enough for the catch-up to go at twice the camera's pace (at most
/// [`CATCH_UP_STRIDE`] frames a step), the tracker's prediction told how many.
fn follow(
    model: &FaceModel,
    tr: &mut Tracker,
    acq: Acquired,
    recent: &Receiver<RecentFrame>,
    budget: Duration,
) -> Result<Option<Acquired>, PipelineError> {
    let t = Instant::now();
    let mut out = acq.clone();
    if !tr.adopt(acq) {
        return Ok(Some(out));
    }
    let mut frames = 0;
    // The last step's duration and the frames' interval, once known.
    let mut step_s: Option<f64> = None;
    let mut last_seen: Option<(u64, Instant)> = None;
    let mut interval_s: Option<f64> = None;
    while let Ok((seq, captured, rgb)) = recent.try_recv() {
        if let Some((s0, c0)) = last_seen
            && seq > s0
        {
            interval_s = Some(captured.duration_since(c0).as_secs_f64() / (seq - s0) as f64);
        }
        last_seen = Some((seq, captured));
        if seq <= out.seq {
            continue;
        }
        let stride = match (step_s, interval_s) {
            (Some(step), Some(dt)) if dt > 0.0 && step > 0.5 * dt => {
                ((2.0 * step / dt).ceil() as u64).clamp(1, CATCH_UP_STRIDE)
            }
            _ => 1,
        };
        if seq < out.seq + stride && !recent.is_empty() {
            continue; // passed over (never the newest waiting)
        }
        let t_step = Instant::now();
        let hints = Hints {
            seq: Some(seq),
            ..Hints::default()
        };
        let step = tr.step(model, &rgb, hints, Instant::now() + budget)?;
        step_s = Some(t_step.elapsed().as_secs_f64());
        if step.state != TrackState::Tracking {
            tracing::debug!(seq, frames, "catch-up lost the face");
            return Ok(None);
        }
        out.seq = seq;
        out.residual = step.residual.unwrap_or(out.residual);
        out.confidence = step.confidence;
        frames += 1;
    }
    if frames > 0
        && let Some(p) = tr.estimate()
    {
        out.params = p.clone();
        out.previous = tr.previous().cloned();
        out.previous_frames = tr.previous_frames();
    }
    out.timings_ms.push(("catch_up", ms_since(t)));
    tracing::debug!(
        frames,
        seq = out.seq,
        ms = ms_since(t),
        "acquisition caught up"
    );
    Ok(Some(out))
}

/// The refinement stage's ends of the channels to and from the acquisition and person stages.
struct AcquireLink {
    request: Sender<AcquireRequest>,
    /// Copies of the frames passed while an acquisition runs (for its catch-up).
    recent: Sender<RecentFrame>,
    done: Receiver<Result<Option<Acquired>, PipelineError>>,
    /// The person's keyframes out for a joint fit on the person stage, and back.
    person: Sender<PersonJob>,
    person_done: Receiver<Result<PersonJob, PipelineError>>,
    /// AAAAMs rebuilt for the person.
    aaaams: Receiver<Result<PersonAaaam, PipelineError>>,
}

#[allow(clippy::too_many_arguments)]
fn refine_stage(
    model: &FaceModel,
    db: &Database,
    cfg: &TrackConfig,
    (size, ready): ((u32, u32), Ready),
    (keep_newest, wait_acquisition): (bool, bool),
    shared: &Mutex<Shared>,
    (acq, latest): (Option<AcquireLink>, Option<&Latest>),
    rx: Receiver<Result<Job, PipelineError>>,
    tx: Sender<Result<Done, PipelineError>>,
    (pool, spare): (
        &mut impl Producer<Item = Frame>,
        &mut impl Consumer<Item = Done>,
    ),
) {
    let make_tracker = |cam: &Camera| {
        let inline = acq.is_none().then(|| db.clone());
        Tracker::new(model, cam, cfg, inline).map(|mut t| {
            t.reserve_aaaam(db);
            t
        })
    };
    // Built ahead for the source's size (an error is reported on the first frame instead).
    let mut tracker: Option<(Camera, Tracker)> = {
        let cam = Camera::new(size.0, size.1, cfg.focal_px);
        make_tracker(&cam).ok().map(|t| (cam, t))
    };
    drop(ready);
    let mut acquiring = false;
    // The AAAAMs rebuilt for the current person estimate, by database entry.
    let mut person_aaaams: Vec<Option<Aaaam>> = db.entries.iter().map(|_| None).collect();
    let mut person_generation = None;
    // The refinement's share of the budget: what the output stage needs after it is kept back.
    let refine_budget =
        Duration::from_secs_f64((cfg.budget_ms - OUTPUT_RESERVE_MS).max(0.5) as f64 / 1e3);
    for msg in rx {
        let job = match msg {
            Ok(j) => j,
            Err(e) => {
                let _ = tx.send(Err(e));
                return;
            }
        };
        let f = &job.cap.frame;
        let (cam, tr) = match &mut tracker {
            Some(t) => t,
            None => {
                let cam = Camera::new(f.width, f.height, cfg.focal_px);
                match make_tracker(&cam) {
                    Ok(t) => tracker.insert((cam, t)),
                    Err(e) => {
                        let _ = tx.send(Err(e.into()));
                        return;
                    }
                }
            }
        };
        if let Some(link) = &acq
            && let Ok(result) = link.person_done.try_recv()
        {
            match result {
                Ok(job) => {
                    let taken = tr.person_done(job);
                    tracing::debug!(taken, "background person fit back");
                }
                Err(e) => {
                    let _ = tx.send(Err(e));
                    return;
                }
            }
        }
        if let Some(link) = &acq
            && let Ok(result) = link.done.try_recv()
        {
            acquiring = false;
            if let Err(e) = take_acquired(tr, result) {
                let _ = tx.send(Err(e));
                return;
            }
        }
        if person_generation != Some(tr.generation()) {
            person_generation = Some(tr.generation());
            person_aaaams.iter_mut().for_each(|a| *a = None);
        }
        if let Some(link) = &acq {
            while let Ok(result) = link.aaaams.try_recv() {
                match result {
                    Ok(pa) if pa.generation == tr.generation() => {
                        tracing::debug!(entry = pa.index, "person AAAAM taken");
                        if let Some(slot) = person_aaaams.get_mut(pa.index) {
                            *slot = Some(pa.aaaam);
                            lock(shared).person_aaaams += 1;
                        }
                    }
                    Ok(_) => {} // built for an earlier person estimate
                    Err(e) => {
                        let _ = tx.send(Err(e));
                        return;
                    }
                }
            }
        }
        let beside = latest.and_then(|l| latest_for(l, f.seq));
        let hints = Hints {
            detection: job.detection,
            check: job.check,
            acquisition_pending: acquiring,
            landmarks: job
                .landmarks
                .as_ref()
                .or(beside.as_ref().and_then(Option::as_ref)),
            landmarks_seen: job.landmarks_ms.is_some() || beside.is_some(),
            seq: Some(f.seq),
            aaaam: job.aaaam.map(|i| {
                person_aaaams
                    .get(i)
                    .and_then(Option::as_ref)
                    .unwrap_or(&db.entries[i])
            }),
        };
        let t = Instant::now();
        // Offline, the budget runs from the moment this stage takes the frame, so that queueing
        // behind earlier frames does not eat it; live, from its capture.
        let deadline = if keep_newest { f.captured } else { t } + refine_budget;
        let mut done = spare.try_pop().unwrap_or_else(|| Done::new(*cam));
        if let Err(e) = tr.step_into(model, &f.rgb, hints, deadline, &mut done.step) {
            let _ = tx.send(Err(e.into()));
            return;
        }
        let step = &mut done.step;
        let mut refine_ms = ms_since(t);
        if acquiring && let Some(link) = &acq {
            // For the acquisition's catch-up (skipped if it is full).
            let _ = link.recent.try_send((f.seq, f.captured, f.rgb.clone()));
        }
        if let (Some(job), Some(link)) = (step.person.take(), &acq) {
            // At most one is out (the tracker lends its keyframes until they come back); if the
            // stage cannot take it, they go back unfitted.
            if let Err(e) = link.person.try_send(job) {
                tr.person_done(e.into_inner());
            }
        }
        if let (Some(face_box), Some(link)) = (step.acquire, &acq)
            && !acquiring
        {
            let r = AcquireRequest {
                seq: f.seq,
                width: f.width,
                height: f.height,
                rgb: f.rgb.clone(),
                face_box,
                landmarks: step.acquire_landmarks.take(),
            };
            acquiring = link.request.try_send(r).is_ok();
            if wait_acquisition && acquiring {
                // Fast: wait for it, and track this frame from it if it is adopted.
                acquiring = false;
                let t_wait = Instant::now();
                // A closed channel (the stage gone) is no acquisition.
                let adopted = match link.done.recv().map(|r| take_acquired(tr, r)) {
                    Ok(Ok(adopted)) => adopted,
                    Err(_) => false,
                    Ok(Err(e)) => {
                        let _ = tx.send(Err(e));
                        return;
                    }
                };
                let acquire_ms = ms_since(t_wait);
                if adopted {
                    let t_track = Instant::now();
                    let deadline = t_track + refine_budget;
                    let hints = Hints {
                        seq: Some(f.seq),
                        ..Hints::default()
                    };
                    if let Err(e) = tr.step_into(model, &f.rgb, hints, deadline, step) {
                        let _ = tx.send(Err(e.into()));
                        return;
                    }
                    step.timings_ms.push(("acquire", acquire_ms));
                }
                refine_ms = ms_since(t);
            }
        }
        {
            let mut sh = lock(shared);
            sh.state = tr.state();
            sh.rotation = tr.estimate().map(|p| p.pose.rotation);
            sh.acquired_box = tr.acquired_box();
        }
        done.timings.clear();
        done.timings.extend([
            ("capture", job.cap.capture_ms),
            ("lookup", job.lookup_ms),
            ("refine", refine_ms),
        ]);
        if let Some(t) = job.landmarks_ms {
            done.timings.push(("landmarks", t));
        }
        done.timings
            .extend(done.step.timings_ms.iter().filter(|(k, _)| *k != "refine"));
        (done.seq, done.t, done.captured, done.cam) = (f.seq, f.stream_time_s, f.captured, *cam);
        let _ = pool.try_push(job.cap.frame); // back to capture (dropped if the ring is full)
        if tx.send(Ok(done)).is_err() {
            return;
        }
    }
}

/// Starts a stage on a thread named after it (`ft-refine`, ...: the names `top -H`,
/// `perf` and debuggers show). Panics if the system cannot start a thread, as
/// [`std::thread::Scope::spawn`] does.
fn spawn<'scope, 'env, T: Send + 'scope>(
    sc: &'scope std::thread::Scope<'scope, 'env>,
    placement: &'scope Placement,
    stage: &'static str,
    f: impl FnOnce() -> T + Send + 'scope,
) -> std::thread::ScopedJoinHandle<'scope, T> {
    std::thread::Builder::new()
        .name(format!("ft-{stage}"))
        .spawn_scoped(sc, move || {
            placement.enter(stage);
            f()
        })
        .unwrap_or_else(|e| panic!("cannot start the {stage} stage's thread: {e}"))
}

/// Hands a finished acquisition to the tracker, which adopts it unless it is already tracking.
/// Returns whether it was adopted; an error is the acquisition's.
fn take_acquired(
    tr: &mut Tracker,
    result: Result<Option<Acquired>, PipelineError>,
) -> Result<bool, PipelineError> {
    Ok(match result? {
        Some(a) if tr.state() != TrackState::Tracking => tr.adopt(a),
        _ => false,
    })
}

fn output_stage<S>(
    model: &FaceModel,
    (shared, written): (&Mutex<Shared>, &Condvar),
    rx: Receiver<Result<Done, PipelineError>>,
    spare: &mut impl Producer<Item = Done>,
    (size, expected_records, ready): ((u32, u32), usize, Ready),
    mut sink: S,
) -> (RunSummary, Option<PipelineError>)
where
    S: FnMut(&FrameRecord) -> std::io::Result<()>,
{
    let mut maker = RecordMaker::new(model);
    maker.prepare(size.0, size.1);
    drop(ready);
    // One record for every frame: its buffers are reused (a warm tracked frame allocates
    // nothing here, `tests/alloc.rs`).
    let mut rec = FrameRecord::default();
    let mut s = RunSummary {
        capture_to_result_ms: Series::with_capacity(expected_records),
        ..RunSummary::default()
    };
    let mut first_error = None;
    let mut first_at: Option<Instant> = None;
    let mut last_at = None;
    for msg in rx {
        let d = match msg {
            Ok(d) => d,
            Err(e) => {
                first_error.get_or_insert(e);
                continue; // the stages behind it have stopped; drain what is left
            }
        };
        if first_error.is_some() {
            continue;
        }
        let t = Instant::now();
        if let Err(e) =
            maker.record_into(model, &d.cam, d.seq, d.t, d.step.params.as_ref(), &mut rec)
        {
            first_error.get_or_insert(e.into());
            continue;
        }
        let output_ms = ms_since(t);
        let latency = ms_since(d.captured);
        let fit = rec.fit.get_or_insert_with(FitFields::default);
        fit.set_state(Some(d.step.state.as_str()));
        fit.confidence = d.step.confidence;
        fit.residual = d.step.residual;
        fit.iterations = d.step.iterations;
        fit.over_budget = Some(d.step.over_budget);
        let own = [("output", output_ms), ("capture_to_result", latency)];
        fit.set_timings(d.timings.iter().chain(&own));
        if let Err(e) = sink(&rec) {
            first_error.get_or_insert(PipelineError::Output(e));
            continue;
        }
        lock(shared).written = Some(d.seq);
        written.notify_all();
        s.records += 1;
        let now = Instant::now();
        first_at.get_or_insert(now);
        last_at = Some(now);
        s.tracked += (d.step.state == TrackState::Tracking) as usize;
        s.over_budget += d.step.over_budget as usize;
        s.capture_to_result_ms.push(latency);
        for (k, v) in d.timings.iter().chain([("output", output_ms)].iter()) {
            s.stages_ms
                .entry(k)
                .or_insert_with(|| Series::with_capacity(expected_records))
                .push(*v);
        }
        let _ = spare.try_push(d); // back to the refinement (dropped if the ring is full)
    }
    if let (Some(a), Some(b)) = (first_at, last_at) {
        s.after_first_s = (b - a).as_secs_f64();
    }
    (s, first_error)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn face(x: f32, y: f32, width: f32) -> FaceBox {
        FaceBox {
            x,
            y,
            width,
            height: width,
            score: 10.0,
        }
    }

    #[test]
    fn the_check_region_surrounds_the_last_box_inside_the_frame() {
        assert_eq!(
            Region::around(None, 640, 480),
            Region {
                x: 0,
                y: 0,
                width: 640,
                height: 480
            }
        );
        // A 100 px box: 300 px wanted, rounded up to 320, centred on the box, kept in the frame.
        let r = Region::around(Some(face(270.0, 190.0, 100.0)), 640, 480);
        assert_eq!((r.width, r.height), (320, 320));
        assert_eq!((r.x, r.y), (160, 80));
        let r = Region::around(Some(face(580.0, -10.0, 100.0)), 640, 480);
        assert_eq!((r.x, r.y, r.width, r.height), (320, 0, 320, 320));
        // A box near the frame's size: the whole frame.
        let r = Region::around(Some(face(100.0, 50.0, 400.0)), 640, 480);
        assert_eq!((r.x, r.y, r.width, r.height), (0, 0, 640, 480));
        // Boxes found in the region come back in frame pixels; the copy is the region's pixels.
        let b = r.to_frame(face(1.0, 2.0, 50.0));
        assert_eq!((b.x, b.y), (1.0, 2.0));
        let r = Region {
            x: 1,
            y: 1,
            width: 2,
            height: 1,
        };
        let rgb: Vec<u8> = (0..4 * 3 * 3).map(|v| v as u8).collect(); // 4 x 3 frame
        let mut out = Vec::new();
        r.copy(&rgb, 4, &mut out);
        assert_eq!(out, vec![15, 16, 17, 18, 19, 20]);
        assert_eq!(r.to_frame(face(0.5, 0.0, 1.0)).x, 1.5);
    }

    #[test]
    fn the_check_looks_for_faces_a_little_smaller_than_the_last() {
        assert_eq!(check_min_face(None), 60);
        assert_eq!(check_min_face(Some(face(0.0, 0.0, 80.0))), 60);
        assert_eq!(check_min_face(Some(face(0.0, 0.0, 190.0))), 100);
        assert_eq!(check_min_face(Some(face(0.0, 0.0, 210.0))), 120);
    }
}
