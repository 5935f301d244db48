//! `facetrack track` and `facetrack bench` through the real command and the real pipeline:
//! accuracy on the shipped synthetic clips, acquisition and loss on the real recordings in
//! ../shared, jitter, errors (with the records before them written out), the bench schema.
mod common;
use common::recording;
use facetrack::aaaam::Database;
use facetrack::eval::{TrackScore, read_peer, score_against_peer, score_track};
use facetrack::model;
use facetrack::output::record::FrameRecord;
use facetrack::pipeline::{Feed, TrackConfig, run};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn facetrack(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_facetrack"))
        .args(args)
        .output()
        .expect("run facetrack")
}

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("ft-track-{}-{name}", std::process::id()))
}

/// Re-codes every frame of the recording `clip` as an MJPEG AVI at `path` (30 fps, JPEG quality
/// 90), each frame first changed in place by `change`.
fn recode(clip: &Path, path: &Path, change: impl FnMut(&mut facetrack::capture::Frame)) {
    recode_every(clip, path, 1, change)
}

/// [`recode`] of every `every`-th frame (the first included), at 30 / `every` fps: the clip as
/// a camera at that lower rate would have filmed it.
fn recode_every(
    clip: &Path,
    path: &Path,
    every: u32,
    mut change: impl FnMut(&mut facetrack::capture::Frame),
) {
    let mut src = facetrack::capture::open(clip.to_str().unwrap()).unwrap();
    let (w, h) = (src.info().width, src.info().height);
    let mut avi = facetrack::output::avi::AviWriter::create(path, w, h, 30, every).unwrap();
    let mut frame = facetrack::capture::Frame::empty();
    let mut jpeg = Vec::new();
    let mut n = 0u32;
    while src.read(&mut frame).unwrap() {
        n += 1;
        if !(n - 1).is_multiple_of(every) {
            continue;
        }
        change(&mut frame);
        facetrack::output::avi::encode_jpeg_rgb8(&frame.rgb, w, h, 90, &mut jpeg).unwrap();
        avi.write_jpeg(&jpeg).unwrap();
    }
    avi.finish().unwrap();
}

fn read_records(path: &Path) -> Vec<FrameRecord> {
    std::fs::read_to_string(path)
        .expect("records")
        .lines()
        .map(|l| serde_json::from_str(l).expect("a record"))
        .collect()
}

fn state(r: &FrameRecord) -> &str {
    r.fit
        .as_ref()
        .and_then(|f| f.state.as_deref())
        .unwrap_or("none")
}

/// The tests of this file that feed a clip like a camera (or as fast as it goes) and measure
/// what the pipeline keeps up with run alone: the others' threads on the same two cores would
/// change that. The offline ones, whose budgets nothing waits on, run beside each other.
static LOCK: std::sync::RwLock<()> = std::sync::RwLock::new(());

fn alone() -> std::sync::RwLockWriteGuard<'static, ()> {
    LOCK.write().unwrap_or_else(|e| e.into_inner())
}

fn beside_others() -> std::sync::RwLockReadGuard<'static, ()> {
    LOCK.read().unwrap_or_else(|e| e.into_inner())
}

/// Tracks `input` offline through the library pipeline, returning the records in order.
fn track(input: &str) -> Vec<FrameRecord> {
    track_with(input, &TrackConfig::from_budget(1000.0), Feed::Offline)
}

fn track_with(input: &str, cfg: &TrackConfig, feed: Feed) -> Vec<FrameRecord> {
    track_with_summary(input, cfg, feed).0
}

/// [`track_with`], and the run's summary.
fn track_with_summary(
    input: &str,
    cfg: &TrackConfig,
    feed: Feed,
) -> (Vec<FrameRecord>, facetrack::pipeline::stages::RunSummary) {
    let m = model::embedded().expect("model");
    let db = Database::embedded(&m).expect("db");
    let source = facetrack::capture::open(input).expect("open");
    let records = std::sync::Mutex::new(Vec::new());
    let summary = run(
        &m,
        &db,
        source,
        // Offline tests use a generous budget: the clauses tested are acquisition and loss, and
        // a loaded test machine must not turn them into a race against the clock.
        cfg,
        feed,
        |r| {
            records.lock().unwrap().push(r.clone());
            Ok(())
        },
    )
    .expect("run");
    (records.into_inner().unwrap(), summary)
}

/// The median (NaN for no values).
fn median(mut v: Vec<f32>) -> f32 {
    v.sort_by(f32::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f32::NAN)
}

fn report(name: &str, s: &TrackScore) {
    eprintln!(
        "{name}: {}/{} tracked, median rotation {:.2} deg, median NME {:.2} %, jawOpen MAE {:.3}, jitter {:.3} deg",
        s.tracked,
        s.frames,
        median(s.rotation_err_deg.clone()),
        100.0 * median(s.nme.clone()),
        s.jaw_abs_err.iter().sum::<f32>() / s.jaw_abs_err.len().max(1) as f32,
        s.jitter_deg
    );
}

/// `facetrack track` on the shipped pose clip with `extra` flags, into `name` in the temporary
/// folder: the records and the clip's truth.
fn track_shipped_pose_clip(
    name: &str,
    extra: &[&str],
) -> (PathBuf, Vec<FrameRecord>, Vec<FrameRecord>) {
    let out_path = tmp(name);
    let clip = recording("synth_pose_s7001.mjpeg.avi");
    let mut args = vec!["track", &clip];
    args.extend_from_slice(extra);
    args.extend_from_slice(&[
        "--out",
        out_path.to_str().unwrap(),
        // Generous, so that a loaded test machine does not change the numbers checked.
        "--budget-ms",
        "1000",
    ]);
    let out = facetrack(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let records = read_records(&out_path);
    let truth = read_records(Path::new(&recording("synth_pose_s7001.gt.jsonl")));
    (out_path, records, truth)
}

#[test]
fn track_the_shipped_pose_clip_from_the_command_line() {
    let _serial = beside_others();
    let (out_path, records, truth) = track_shipped_pose_clip("pose.jsonl", &[]);
    // Offline replay: one record per stored picture, in order.
    assert_eq!(records.len(), truth.len());
    for (k, r) in records.iter().enumerate() {
        assert_eq!(r.frame, k as u64);
        let f = r.fit.as_ref().expect("fit fields");
        // `landmarks`: the landmark stage ran on every frame, in line (offline).
        for key in [
            "capture_to_result",
            "lookup",
            "landmarks",
            "refine",
            "capture",
            "output",
        ] {
            assert!(f.timings_ms.contains_key(key), "frame {k} lacks {key}");
        }
        assert!(f.over_budget.is_some());
        if state(r) == "tracking" {
            assert!(r.pose.is_some() && r.landmarks68_px.is_some() && r.expression.is_some());
        } else {
            assert!(r.pose.is_none() && r.landmarks68_px.is_none() && r.identity.is_none());
        }
    }
    // The frame on which acquisition succeeds is already tracking.
    assert_eq!(state(&records[0]), "tracking");
    let s = score_track(&records, &truth);
    report("synth_pose_s7001", &s);
    assert!(
        s.tracked * 100 >= s.frames * 98,
        "{} of {}",
        s.tracked,
        s.frames
    );
    assert!(median(s.rotation_err_deg.clone()) < 3.0);
    assert!(median(s.nme.clone()) < 0.03);
    let jaw = s.jaw_abs_err.iter().sum::<f32>() / s.jaw_abs_err.len() as f32;
    assert!(jaw < 0.1, "jawOpen MAE {jaw}");
    // `eval records` scores the same records against the same truth as the library does.
    let gt = recording("synth_pose_s7001.gt.jsonl");
    let out = facetrack(&["eval", "records", out_path.to_str().unwrap(), "--gt", &gt]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let want = format!(
        "tracked {}/{} ({:.1} %); rotation error median {:.2} deg",
        s.tracked,
        truth.len(),
        100.0 * s.tracked as f32 / truth.len() as f32,
        facetrack::eval::median_of(&s.rotation_err_deg)
    );
    assert!(text.contains(&want), "{text}\nwanted: {want}");
    for key in [
        "jawOpen",
        "eyeBlink_L",
        "confidence: rank correlation",
        "gaze error",
        "rotation error with the tracked shape aligned to the true one",
    ] {
        assert!(text.contains(key), "{key} missing: {text}");
    }
    // A truth file that is not one is named, with the line.
    let out = facetrack(&[
        "eval",
        "records",
        out_path.to_str().unwrap(),
        "--gt",
        "Cargo.toml",
    ]);
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && e.contains("Cargo.toml: line 1"),
        "{e}"
    );
    let _ = std::fs::remove_file(out_path);
}

/// `track --gaze-search` reads the gaze from the eyes: on the shipped pose clip (eyes turning
/// up to 15 degrees) the median gaze error is under 4.5 degrees (6.4 with the gaze left to the
/// solver's steps), and the head's rotation stays as accurate as the clip's other test asks.
#[test]
fn track_reads_the_gaze_from_the_eyes_with_the_gaze_search() {
    let _serial = beside_others();
    let (out_path, records, truth) = track_shipped_pose_clip("pose-gaze.jsonl", &["--gaze-search"]);
    let s = score_track(&records, &truth);
    report("synth_pose_s7001 --gaze-search", &s);
    assert!(
        s.tracked * 100 >= s.frames * 98,
        "{} of {}",
        s.tracked,
        s.frames
    );
    let gaze = median(s.gaze_err_deg.clone());
    assert!(gaze < 4.5, "median gaze error {gaze} deg");
    assert!(median(s.rotation_err_deg.clone()) < 3.0);
    let _ = std::fs::remove_file(out_path);
}

/// A camera turned upside down: the shipped pose clip with every picture turned half a turn
/// is tracked as well as the upright clip's test asks, against its truth turned the same way
/// (about the principal point, the image's centre). The detector takes such a face's mouth
/// for its eyes; before the landmark stage looked at the region turned back, this clip was
/// tracked with a pose 150-180 degrees off.
#[test]
fn track_an_upside_down_clip() {
    let _serial = beside_others();
    let clip = PathBuf::from(recording("synth_pose_s7001.mjpeg.avi"));
    let turned = tmp("upside-down.avi");
    recode(&clip, &turned, |f| {
        let rgb: Vec<u8> = f.rgb.chunks_exact(3).rev().flatten().copied().collect();
        f.rgb = rgb;
    });
    let out_path = tmp("upside-down.jsonl");
    let out = facetrack(&[
        "track",
        turned.to_str().unwrap(),
        "--out",
        out_path.to_str().unwrap(),
        "--budget-ms",
        "1000",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let records = read_records(&out_path);
    let truth = read_records(Path::new(&recording("synth_pose_s7001.gt.jsonl")));
    let half_turn = glam::Mat3::from_rotation_z(std::f32::consts::PI);
    let rotation =
        |r: &FrameRecord| glam::Mat3::from_cols_array_2d(&r.pose.as_ref().unwrap().r).transpose();
    let mut errs: Vec<f32> = records
        .iter()
        .filter(|r| state(r) == "tracking")
        .map(|r| {
            let t = &truth[r.frame as usize];
            model::rotation_angle_deg(rotation(r), half_turn * rotation(t))
        })
        .collect();
    assert!(
        errs.len() * 100 >= truth.len() * 98,
        "{} of {} tracked",
        errs.len(),
        truth.len()
    );
    errs.sort_by(f32::total_cmp);
    let median = errs[errs.len() / 2];
    println!(
        "upside down: {} tracked, median rotation error {median:.2} deg",
        errs.len()
    );
    assert!(median < 3.0, "median rotation error {median} deg");
    let _ = std::fs::remove_file(turned);
    let _ = std::fs::remove_file(out_path);
}

#[test]
fn the_still_clip_is_tracked_steadily() {
    let _serial = beside_others();
    // `synth --preset still --noise 0.02`: the RMS angle between each frame's rotation and their
    // mean stays under 0.2 deg (the jitter target), and the neutral mouth is not opened
    // (jawOpen within 0.15 of the truth, 0).
    let records = track(&recording("synth_still_s7003.mjpeg.avi"));
    let truth = read_records(Path::new(&recording("synth_still_s7003.gt.jsonl")));
    let s = score_track(&records, &truth);
    report("synth_still_s7003", &s);
    assert_eq!(s.tracked, s.frames);
    assert!(s.jitter_deg < 0.2, "rotation jitter {} deg", s.jitter_deg);
    let jaw = s.jaw_abs_err.iter().sum::<f32>() / s.jaw_abs_err.len() as f32;
    assert!(jaw < 0.15, "jawOpen MAE {jaw}");
}

#[test]
fn realtime_fast_motion_is_followed_after_a_late_acquisition() {
    let _serial = alone();
    // The hard clip (up to 8 deg per frame) fed at 30 fps: the background acquisition finishes
    // many frames after the one it fitted, and its catch-up must bring the state to the present
    // (adopted as it was, it locked onto a wrong pose: 58-61 deg median error).
    // At 30 fps and 30 ms on the project's machines (docs/measurements.md); slowed down on a slower one (see
    // `common::slowness`).
    let cfg = common::realtime_config(30.0);
    let records = track_with(
        &recording("synth_hard_s7004.mjpeg.avi"),
        &cfg,
        Feed::Realtime,
    );
    // The first frame is handed over once the stages behind capture are set up (the
    // refinement's tracker alone took 10 ms, 2.2 times slower than on the project's machines), so
    // its record comes out at once; it is not tracked, so there is no fit to wait for.
    let first_ms = records[0].fit.as_ref().unwrap().timings_ms["capture_to_result"];
    assert!(
        first_ms < cfg.budget_ms as f64 / 3.0,
        "the first record took {first_ms:.1} ms: expected under a third of the {} ms budget",
        cfg.budget_ms
    );
    let truth = read_records(Path::new(&recording("synth_hard_s7004.gt.jsonl")));
    let s = score_track(&records, &truth);
    report("synth_hard_s7004 realtime", &s);
    assert!(
        s.tracked * 2 >= s.frames,
        "{} of {} frames tracked: expected at least half",
        s.tracked,
        s.frames
    );
    let rot = median(s.rotation_err_deg.clone());
    assert!(
        rot < 10.0,
        "median rotation error {rot} deg: expected under 10"
    );
}

#[test]
#[ignore = "needs ../shared"]
fn real_recordings_acquire_lose_and_never_invent_a_face() {
    let _serial = beside_others();
    let clip = |n: &str| {
        common::shared_file(&format!("recordings/{n}"))
            .to_str()
            .unwrap()
            .to_string()
    };
    let tracked = |r: &[FrameRecord]| -> Vec<u64> {
        r.iter()
            .filter(|r| state(r) == "tracking")
            .map(|r| r.frame)
            .collect()
    };

    // Against MediaPipe's face mesh on the same clips (not ground truth): we never track a
    // frame on which it finds no face, and our points lie near its points.
    let against_mediapipe = |name: &str, r: &[FrameRecord], max_missed: usize| {
        let peer = common::shared_file(&format!("recordings/mediapipe/{name}.mediapipe.jsonl"));
        let s = score_against_peer(r, &read_peer(&peer).unwrap());
        let nme = 100.0 * median(s.nme.clone());
        println!(
            "{name} against MediaPipe: both {}, only ours {}, only its {}; median {nme:.2} %; groups {:?}",
            s.both, s.only_ours, s.only_peer, s.groups
        );
        assert_eq!(
            s.only_ours, 0,
            "{name}: tracked where MediaPipe finds no face"
        );
        assert!(
            s.only_peer <= max_missed,
            "{name}: {} frames missed",
            s.only_peer
        );
        if s.both > 0 {
            assert!(nme < 6.0, "{name}: {nme} % from MediaPipe's points");
            for (g, _, moving) in &s.groups {
                assert!(
                    *moving < 0.05,
                    "{name}: {g} moves {moving} from MediaPipe's"
                );
            }
        }
    };

    let r = track(&clip("single_face.mjpeg.avi"));
    against_mediapipe("single_face", &r, 3);
    assert_eq!(r.len(), 72);
    let t = tracked(&r);
    for f in 3..72 {
        assert!(t.contains(&f), "single_face frame {f} not tracked");
    }

    let r = track(&clip("face_noface.mjpeg.avi"));
    against_mediapipe("face_noface", &r, 12);
    assert_eq!(r.len(), 169);
    let t = tracked(&r);
    assert!(t.iter().all(|&f| f < 75), "face_noface tracked {t:?}");
    assert!(t.len() >= 60, "face_noface tracked only {} frames", t.len());
    // After the loss the tracker goes back to acquiring by itself.
    assert!(r[80..].iter().all(|r| state(r) == "acquiring"));

    let r = track(&clip("noface_face.mjpeg.avi"));
    against_mediapipe("noface_face", &r, 10);
    assert_eq!(r.len(), 169);
    let t = tracked(&r);
    assert!(t.iter().all(|&f| f >= 96), "noface_face tracked {t:?}");
    for f in 106..168 {
        assert!(t.contains(&f), "noface_face frame {f} not tracked");
    }
    assert!(!t.contains(&168), "noface_face frame 168 is black");

    let r = track(&clip("no_face.mjpeg.avi"));
    against_mediapipe("no_face", &r, 0);
    assert_eq!(r.len(), 95);
    assert!(tracked(&r).is_empty());
}

/// Footage from other cameras: `single_face` turned grey, and with a warm colour cast, a
/// steeper contrast and a gamma (each channel its own gain and offset, as a camera's white
/// balance and grading give), re-coded as MJPEG. Either is tracked as the original is (every
/// frame from the third on), and its points stay near MediaPipe's on the original.
#[test]
#[ignore = "needs ../shared"]
fn a_real_clip_in_grey_or_colour_graded_is_tracked_as_the_original() {
    let _serial = beside_others();
    let (clip, peer) = single_face_and_peer();
    let grey = |p: [u8; 3]| {
        let y = (0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32).round() as u8;
        [y; 3]
    };
    let graded = |p: [u8; 3]| {
        let (gain, offset) = ([1.15f32, 0.95, 0.75], [12.0f32, 0.0, -8.0]);
        std::array::from_fn(|c| {
            let v = ((gain[c] * p[c] as f32 + offset[c]) / 255.0).clamp(0.0, 1.0);
            let v = (1.2 * (v.powf(0.85) - 0.5) + 0.5).clamp(0.0, 1.0);
            (255.0 * v).round() as u8
        })
    };
    type PixelChange<'a> = &'a dyn Fn([u8; 3]) -> [u8; 3];
    let variants: [(&str, PixelChange); 2] = [("grey", &grey), ("graded", &graded)];
    for (name, change) in variants {
        let nme = track_changed_clip(&clip, name, &peer, |frame| {
            for p in frame.rgb.chunks_exact_mut(3) {
                p.copy_from_slice(&change([p[0], p[1], p[2]]));
            }
        });
        println!("{name}: median {nme:.2} % from MediaPipe's points on the original");
        assert!(nme < 4.5, "{name}: {nme} % from MediaPipe's points");
    }
}

/// `single_face` from ../shared, and MediaPipe's points on it.
fn single_face_and_peer() -> (PathBuf, Vec<facetrack::eval::PeerFrame>) {
    let clip = common::shared_file("recordings/single_face.mjpeg.avi");
    let peer = read_peer(&common::shared_file(
        "recordings/mediapipe/single_face.mediapipe.jsonl",
    ))
    .unwrap();
    (clip, peer)
}

/// `clip` (a real recording of 72 frames) re-coded with each frame changed by `change`, then
/// tracked offline: every frame from the third on must be tracked. Returns the median
/// distance of its points 17-67 from `peer`'s, in percent of the peer's eye-corner distance.
fn track_changed_clip(
    clip: &Path,
    name: &str,
    peer: &[facetrack::eval::PeerFrame],
    change: impl FnMut(&mut facetrack::capture::Frame),
) -> f32 {
    let path = tmp(&format!("{name}.mjpeg.avi"));
    recode(clip, &path, change);
    let r = track(path.to_str().unwrap());
    std::fs::remove_file(&path).ok();
    assert_eq!(r.len(), 72, "{name}");
    for f in &r[3..] {
        assert_eq!(
            state(f),
            "tracking",
            "{name}: frame {} not tracked",
            f.frame
        );
    }
    100.0 * median(score_against_peer(&r, peer).nme)
}

/// `rgb` (`w` x `h`) turned by `deg` about the image centre, clockwise as seen (image x
/// toward y; bilinear; grey where the turned picture does not reach).
fn turn_picture(rgb: &mut [u8], w: usize, h: usize, deg: f32) {
    let src = rgb.to_vec();
    let centre = [(w as f32 - 1.0) / 2.0, (h as f32 - 1.0) / 2.0];
    for v in 0..h {
        for u in 0..w {
            // The source of output pixel (u, v): the inverse turn.
            let [x, y] = turn_point([u as f32, v as f32], centre, -deg);
            let (x0, y0) = (x.floor(), y.floor());
            let (fx, fy) = (x - x0, y - y0);
            let out = &mut rgb[3 * (v * w + u)..3 * (v * w + u) + 3];
            if x0 < 0.0 || y0 < 0.0 || x0 + 1.0 >= w as f32 || y0 + 1.0 >= h as f32 {
                out.fill(128);
                continue;
            }
            let (x0, y0) = (x0 as usize, y0 as usize);
            for (ch, o) in out.iter_mut().enumerate() {
                let at = |xx: usize, yy: usize| src[3 * (yy * w + xx) + ch] as f32;
                let top = at(x0, y0) * (1.0 - fx) + at(x0 + 1, y0) * fx;
                let bottom = at(x0, y0 + 1) * (1.0 - fx) + at(x0 + 1, y0 + 1) * fx;
                *o = (top * (1.0 - fy) + bottom * fy).round() as u8;
            }
        }
    }
}

/// A truth record with its picture turned as [`turn_picture`] turns it: the camera frame turned
/// by `deg` about its axis (x toward y). The principal point must be the image centre.
fn turn_truth(r: &mut FrameRecord, deg: f32) {
    let turn = glam::Mat3::from_rotation_z(deg.to_radians());
    let centre = [r.camera.cx, r.camera.cy];
    if let Some(p) = r.pose.as_mut() {
        let rows = glam::Mat3::from_cols_array_2d(&p.r).transpose();
        p.r = (turn * rows).transpose().to_cols_array_2d();
        p.t_cm = (turn * glam::Vec3::from(p.t_cm)).to_array();
    }
    for q in r.landmarks68_px.iter_mut().flatten() {
        *q = turn_point(*q, centre, deg);
    }
}

/// Image point `q` turned by `deg` about `centre`, clockwise as seen (image x toward y).
fn turn_point(q: [f32; 2], centre: [f32; 2], deg: f32) -> [f32; 2] {
    let (s, c) = deg.to_radians().sin_cos();
    let (du, dv) = (q[0] - centre[0], q[1] - centre[1]);
    [centre[0] + c * du - s * dv, centre[1] + s * du + c * dv]
}

#[test]
fn a_tilted_head_is_tracked_as_an_upright_one() {
    // The shipped pose clip turned in the picture by 30 degrees either way: the same motion
    // with the head rolled 23-37 degrees (the clip's own roll is within +-7).
    let _serial = beside_others();
    let clip = PathBuf::from(recording("synth_pose_s7001.mjpeg.avi"));
    let truth = read_records(Path::new(&recording("synth_pose_s7001.gt.jsonl")));
    let upright = score_track(&track(clip.to_str().unwrap()), &truth);
    report("upright", &upright);
    for deg in [30.0f32, -30.0] {
        let path = tmp(&format!("tilted{deg}.mjpeg.avi"));
        recode(&clip, &path, |f| {
            let (w, h) = (f.width as usize, f.height as usize);
            turn_picture(&mut f.rgb, w, h, deg)
        });
        let mut turned = truth.clone();
        for r in &mut turned {
            turn_truth(r, deg);
        }
        let s = score_track(&track(path.to_str().unwrap()), &turned);
        report(&format!("turned {deg} deg"), &s);
        assert!(
            s.tracked * 100 >= s.frames * 98,
            "{deg} deg: {} of {}",
            s.tracked,
            s.frames
        );
        let (rot, nme) = (median(s.rotation_err_deg.clone()), median(s.nme.clone()));
        let rot_upright = median(upright.rotation_err_deg.clone());
        assert!(
            rot < 3.0 && rot < rot_upright + 1.0,
            "{deg} deg: median rotation error {rot} deg (upright {rot_upright})"
        );
        assert!(nme < 0.03, "{deg} deg: median NME {nme}");
        std::fs::remove_file(&path).ok();
    }
}

#[test]
#[ignore = "needs ../shared"]
fn a_real_clip_turned_in_the_picture_is_tracked_as_the_original() {
    // `single_face` turned 30 degrees either way, scored against MediaPipe's points on the
    // original turned alike: a person tilting the head, or a camera hung askew.
    let _serial = beside_others();
    let (clip, peer) = single_face_and_peer();
    let centre = [(640.0 - 1.0) / 2.0, (360.0 - 1.0) / 2.0];
    for deg in [30.0f32, -30.0] {
        let mut turned = peer.clone();
        for q in turned
            .iter_mut()
            .filter_map(|p| p.landmarks68_px.as_mut())
            .flatten()
        {
            *q = turn_point(*q, centre, deg);
        }
        let nme = track_changed_clip(&clip, &format!("turned{deg}"), &turned, |f| {
            assert_eq!((f.width, f.height), (640, 360));
            let (w, h) = (f.width as usize, f.height as usize);
            turn_picture(&mut f.rgb, w, h, deg)
        });
        println!("turned {deg} deg: median {nme:.2} % from MediaPipe's points, turned alike");
        assert!(nme < 4.5, "{deg} deg: {nme} % from MediaPipe's points");
    }
}

/// Where each picture's chunk starts in an MJPEG AVI's bytes (`00dc` then a JPEG start).
fn picture_starts(avi: &[u8]) -> Vec<usize> {
    (0..avi.len() - 8)
        .filter(|&i| &avi[i..i + 4] == b"00dc" && avi[i + 8..i + 10] == [0xFF, 0xD8])
        .collect()
}

/// Tracks `bytes` written as file `name`: the run must fail naming `needle`, after writing
/// `want` records.
fn track_damaged(name: &str, bytes: &[u8], needle: &str, want: usize) {
    let input = tmp(name);
    std::fs::write(&input, bytes).unwrap();
    let out_path = tmp(&format!("{name}.jsonl"));
    let out = facetrack(&[
        "track",
        input.to_str().unwrap(),
        "--out",
        out_path.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains(needle), "{stderr}");
    assert_eq!(
        read_records(&out_path).len(),
        want,
        "records before the damage"
    );
    let _ = std::fs::remove_file(input);
    let _ = std::fs::remove_file(out_path);
}

/// `log` without its ANSI colour sequences (`ESC [ ... m`).
fn without_colours(log: &str) -> String {
    let mut out = String::with_capacity(log.len());
    let mut chars = log.chars();
    while let Some(c) = chars.next() {
        if c == '\x1b' {
            for d in chars.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// The shipped easy clip with the JPEG data of each picture in `frames` spoiled (its start
/// marker kept, an invalid marker after it).
fn with_damaged_pictures(frames: &[usize]) -> Vec<u8> {
    let mut bad = std::fs::read(recording("synth_easy_s7002.mjpeg.avi")).unwrap();
    let starts = picture_starts(&bad);
    assert_eq!(starts.len(), 90, "found {} frames", starts.len());
    for &k in frames {
        let at = starts[k] + 8;
        for b in &mut bad[at + 2..at + 400] {
            *b = 0x00;
        }
        bad[at + 2] = 0xFF; // an invalid marker right after SOI
        bad[at + 3] = 0x01;
    }
    bad
}

#[test]
fn track_starts_at_a_later_frame_of_a_recording() {
    // Frame 3 is damaged: passed over with the others before the start, no warning.
    let _serial = beside_others();
    let input = tmp("later.avi");
    std::fs::write(&input, with_damaged_pictures(&[3])).unwrap();
    let out_path = tmp("later.jsonl");
    let out = facetrack(&[
        "track",
        input.to_str().unwrap(),
        "--start-frame",
        "40",
        "--out",
        out_path.to_str().unwrap(),
    ]);
    let stderr = without_colours(&String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{stderr}");
    assert!(!stderr.contains("WARN"), "{stderr}");
    let records = read_records(&out_path);
    let frames: Vec<u64> = records.iter().map(|r| r.frame).collect();
    assert_eq!(frames, (40..90).collect::<Vec<_>>());
    // Scored against the whole clip's truth: 50 frames due, not 90.
    let report = facetrack(&[
        "eval",
        "records",
        out_path.to_str().unwrap(),
        "--gt",
        &recording("synth_easy_s7002.gt.jsonl"),
    ]);
    let text = String::from_utf8_lossy(&report.stdout);
    assert!(report.status.success() && text.contains("/50 ("), "{text}");
}

/// Tracks `bytes` written as file `name` (left in place, at the returned path): the run must
/// succeed with a warning that names the file and frame 5 and says `what` was wrong and that
/// the picture was skipped. Returns the path, the records and the log (colours removed).
fn track_skipping_frame_5(
    name: &str,
    bytes: &[u8],
    what: &str,
) -> (PathBuf, Vec<FrameRecord>, String) {
    let input = tmp(name);
    std::fs::write(&input, bytes).unwrap();
    let out_path = tmp(&format!("{name}.jsonl"));
    let out = facetrack(&[
        "track",
        input.to_str().unwrap(),
        "--out",
        out_path.to_str().unwrap(),
    ]);
    let stderr = without_colours(&String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{stderr}");
    let warning = format!("{}: frame 5: {what}", input.display());
    assert!(
        stderr
            .lines()
            .any(|l| l.contains("WARN") && l.contains(&warning) && l.contains("skipped")),
        "{stderr}"
    );
    let records = read_records(&out_path);
    let _ = std::fs::remove_file(out_path);
    (input, records, stderr)
}

#[test]
fn a_damaged_picture_mid_stream_is_skipped_and_the_run_goes_on() {
    let _serial = beside_others();
    // A warning names the file, the frame and what the decoder said; the summary counts it.
    let (input, records, stderr) = track_skipping_frame_5(
        "damaged.avi",
        &with_damaged_pictures(&[5]),
        "JPEG decoding failed: ",
    );
    let done = stderr
        .lines()
        .find(|l| l.contains("track done"))
        .expect("the end-of-run line");
    assert!(
        done.contains("records=89") && done.contains("skipped=1"),
        "{done}"
    );
    // The damaged frame has no record (as a dropped frame); every other frame has one, and
    // the frames after it are tracked.
    let frames: Vec<u64> = records.iter().map(|r| r.frame).collect();
    let want: Vec<u64> = (0..90).filter(|&k| k != 5).collect();
    assert_eq!(frames, want);
    let after: Vec<&FrameRecord> = records.iter().filter(|r| r.frame > 5).collect();
    let tracked = after.iter().filter(|r| state(r) == "tracking").count();
    assert_eq!(
        tracked,
        after.len(),
        "{tracked} of the {} frames after it tracked",
        after.len()
    );
    // The same run through the library: the summary counts the skipped picture.
    let (lib_records, summary) = track_with_summary(
        input.to_str().unwrap(),
        &TrackConfig::from_budget(1000.0),
        Feed::Offline,
    );
    assert_eq!((summary.records, summary.skipped), (89, 1));
    assert_eq!(lib_records.len(), 89);
    // And bench's report.
    let out = facetrack(&["bench", input.to_str().unwrap(), "--fast", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(
        (v["frames"].as_u64(), v["skipped"].as_u64()),
        (Some(89), Some(1)),
        "{v}"
    );
    let _ = std::fs::remove_file(input);
}

#[test]
fn a_picture_cut_short_mid_stream_is_skipped_and_the_run_goes_on() {
    // A camera's incomplete transfer: frame 5's JPEG data zeroed from two thirds on (its size
    // kept, the end marker gone). It decodes without an error, to a picture greyed below.
    let _serial = beside_others();
    let mut bytes = std::fs::read(recording("synth_easy_s7002.mjpeg.avi")).unwrap();
    let at = picture_starts(&bytes)[5];
    let len = u32::from_le_bytes(bytes[at + 4..at + 8].try_into().unwrap()) as usize;
    bytes[at + 8 + len * 2 / 3..at + 8 + len].fill(0);
    let (input, records, _) =
        track_skipping_frame_5("cut_short.avi", &bytes, "JPEG data cut short");
    let frames: Vec<u64> = records.iter().map(|r| r.frame).collect();
    assert_eq!(frames, (0..90).filter(|&k| k != 5).collect::<Vec<u64>>());
    let after = records.iter().filter(|r| r.frame > 5);
    assert!(after.clone().all(|r| state(r) == "tracking"));
    let _ = std::fs::remove_file(input);
}

#[test]
fn a_recording_with_no_decodable_picture_fails_naming_it() {
    let _serial = beside_others();
    let all: Vec<usize> = (0..90).collect();
    track_damaged(
        "undecodable.avi",
        &with_damaged_pictures(&all),
        "undecodable.avi: none of its pictures could be decoded (90 skipped)",
        0,
    );
}

#[test]
fn a_recording_cut_short_is_tracked_up_to_the_cut_and_then_fails_naming_it() {
    let _serial = beside_others();
    // An unfinished recording: the shipped clip cut mid-picture, its index gone with the end.
    let src = std::fs::read(recording("synth_easy_s7002.mjpeg.avi")).unwrap();
    let starts = picture_starts(&src);
    assert!(starts.len() > 8, "found {} frames", starts.len());
    let cut = &src[..starts[7] + 100];
    track_damaged("cut.avi", cut, "cut.avi: frame 7: missing: truncated", 7);
}

#[test]
fn the_overlay_video_draws_every_record_over_its_frame() {
    use facetrack::capture::avi::{AviReader, decode_jpeg_rgb8};
    use facetrack::output::overlay::{BORDER_PX, TRACKING_COLOUR};
    let _serial = beside_others();
    let input = recording("synth_easy_s7002.mjpeg.avi");
    let (video, out_path) = (tmp("overlay.avi"), tmp("overlay.jsonl"));
    let out = facetrack(&[
        "track",
        &input,
        "--out",
        out_path.to_str().unwrap(),
        "--overlay",
        video.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let records = read_records(&out_path);
    let mut drawn = AviReader::open(&video).unwrap();
    let mut source = AviReader::open(Path::new(&input)).unwrap();
    assert_eq!(drawn.frame_count(), records.len());
    assert_eq!((drawn.width(), drawn.height()), (640, 480));
    let (mut jpeg, mut a, mut b) = (Vec::new(), Vec::new(), Vec::new());
    let px = |img: &[u8], x: usize, y: usize| {
        let i = (y * 640 + x) * 3;
        [img[i] as f32, img[i + 1] as f32, img[i + 2] as f32]
    };
    for k in [0, 45, 89] {
        let r = &records[k];
        assert_eq!(state(r), "tracking", "frame {k}");
        drawn.read_frame(k, &mut jpeg).unwrap();
        decode_jpeg_rgb8(&jpeg, &mut a).unwrap();
        source.read_frame(k, &mut jpeg).unwrap();
        decode_jpeg_rgb8(&jpeg, &mut b).unwrap();
        // The border says "tracking".
        let mid = BORDER_PX as usize / 2;
        for (x, y) in [(320, mid), (mid, 240), (639 - mid, 240), (320, 479 - mid)] {
            let c = px(&a, x, y);
            for (got, want) in c.iter().zip(TRACKING_COLOUR) {
                assert!(
                    (got - want as f32).abs() < 40.0,
                    "frame {k} ({x}, {y}): {c:?}"
                );
            }
        }
        // The visible landmarks are green crosses on the face; away from the face (inside the
        // border) the frame is the recording's, up to JPEG coding.
        let lm = r.landmarks68_px.as_ref().unwrap();
        let vis = r.landmarks68_visible.as_ref().unwrap();
        let (mut green, mut n) = (0.0, 0);
        for (p, _) in lm.iter().zip(vis).filter(|(_, v)| **v) {
            let (x, y) = (p[0].round() as usize, p[1].round() as usize);
            green += px(&a, x, y)[1] - px(&b, x, y)[1];
            n += 1;
        }
        let green = green / n as f32;
        assert!(
            n > 40 && green > 40.0,
            "frame {k}: {n} visible, green up {green}"
        );
        let mut off = 0.0;
        for y in 10..60 {
            for x in 10..60 {
                let (p, q) = (px(&a, x, y), px(&b, x, y));
                off += (0..3).map(|c| (p[c] - q[c]).abs()).sum::<f32>() / 3.0;
            }
        }
        let off = off / 2500.0;
        println!(
            "overlay frame {k}: {n} visible landmarks, green up {green:.0}; background off {off:.2}"
        );
        assert!(
            off < 4.0,
            "frame {k}: the background moved by {off} on average"
        );
    }
    // A camera's frames cannot be read again.
    let out = facetrack(&[
        "track",
        "/dev/video99",
        "--overlay",
        video.to_str().unwrap(),
    ]);
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && e.contains("/dev/video99: --overlay needs a recording"),
        "{e}"
    );
    let _ = std::fs::remove_file(video);
    let _ = std::fs::remove_file(out_path);
}

#[test]
fn missing_inputs_are_named() {
    let _serial = beside_others();
    let out = facetrack(&["track", "/nonexistent/clip.avi"]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("/nonexistent/clip.avi"), "{e}");
    let out = facetrack(&["track", "/dev/video99"]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("/dev/video99"), "{e}");
    let out = facetrack(&["bench", "--budget-ms=-3"]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("budget"), "{e}");
    let out = facetrack(&["bench", "--rate=0"]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("playback_rate = 0: expected a positive"), "{e}");
}

#[test]
fn fast_feed_tracks_every_frame_through_the_live_tracker() {
    // The acquisition from a detector box, which the coarse stage helps (with the landmark
    // stage, the points place the face and there are no coarse jobs: see the next test).
    fast_feed(
        &TrackConfig {
            feature_weight: 0.0,
            ..TrackConfig::from_budget(12.0)
        },
        true,
    );
}

#[test]
fn fast_feed_acquires_from_the_landmarks() {
    fast_feed(&TrackConfig::from_budget(12.0), false);
}

fn fast_feed(cfg: &TrackConfig, detector_box: bool) {
    let _serial = alone();
    // `bench --fast`'s feed: every frame, as fast as the pipeline takes them, with acquisition
    // and the joint person fits on their own thread. The refinement waits for the acquisition
    // it asks for and tracks that same frame from it, so no frame is passed over as acquiring:
    // every frame has a record, in order, the first already tracking.
    let (records, summary) =
        track_with_summary(&recording("synth_pose_s7001.mjpeg.avi"), cfg, Feed::Fast);
    let truth = read_records(Path::new(&recording("synth_pose_s7001.gt.jsonl")));
    assert_eq!(records.len(), truth.len());
    if !detector_box {
        assert_eq!(
            summary.coarse_jobs, 0,
            "an acquisition from a detector box ran"
        );
        // Every frame went through the landmark stage, in line.
        for r in &records {
            let f = r.fit.as_ref().expect("fit fields");
            assert!(f.timings_ms.contains_key("landmarks"), "{:?}", f.timings_ms);
        }
    }
    // The coarse stage took some of the acquisition's 51 coarsest-level jobs (45 start scores,
    // 6 coarse fits of 10-20 ms each) beside it.
    assert!(
        !detector_box || (1..=51).contains(&summary.coarse_jobs),
        "the coarse stage ran {} of the first acquisition's 51 coarse jobs",
        summary.coarse_jobs
    );
    // And it added blocks of the finer fits' normal equations (the half- and full-resolution
    // phases and the settling: hundreds of blocks of 32 pixels).
    assert!(
        !detector_box || summary.coarse_blocks > 100,
        "the coarse stage added {} blocks of the acquisition's normal equations",
        summary.coarse_blocks
    );
    for (k, r) in records.iter().enumerate() {
        assert_eq!(r.frame, k as u64, "records out of order");
    }
    assert_eq!(state(&records[0]), "tracking");
    let f0 = records[0].fit.as_ref().expect("fit fields");
    assert!(f0.timings_ms.contains_key("acquire"), "{:?}", f0.timings_ms);
    // The joint person fits ran on the person stage's thread, not inline (offline replay of this
    // clip times them as `person` on the frames that start them).
    let inline_person = records
        .iter()
        .filter(|r| {
            r.fit
                .as_ref()
                .is_some_and(|f| f.timings_ms.contains_key("person"))
        })
        .count();
    assert_eq!(inline_person, 0, "joint person fits ran inline");
    let s = score_track(&records, &truth);
    report("synth_pose_s7001 fast", &s);
    assert!(
        s.tracked * 100 >= s.frames * 98,
        "{} of {} frames tracked",
        s.tracked,
        s.frames
    );
    let rot = median(s.rotation_err_deg.clone());
    assert!(
        rot < 3.0,
        "median rotation error {rot} deg: expected under 3"
    );
}

#[test]
fn bench_reports_latency_percentiles_as_json() {
    let _serial = alone();
    // Paced at 30 fps and 30 ms on the project's machines (docs/measurements.md), slowed down on a slower one.
    let k = common::slowness();
    let out = facetrack(&[
        "bench",
        &recording("synth_pose_s7001.mjpeg.avi"),
        "--json",
        &format!("--budget-ms={}", 30.0 * k),
        &format!("--rate={}", 1.0 / k),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let frames = v["frames"].as_u64().unwrap();
    let dropped = v["dropped"].as_u64().unwrap();
    // Paced like a camera: every frame is either processed or counted as dropped.
    assert_eq!(frames + dropped, 90);
    // Acquisition runs on its own thread meanwhile (about a second), then the face is tracked.
    let tracked = v["tracked"].as_u64().unwrap();
    assert!(tracked >= 30, "{tracked} frames tracked");
    let lat = &v["capture_to_result_ms"];
    let (p50, p90, p99, max) = (
        lat["p50"].as_f64().unwrap(),
        lat["p90"].as_f64().unwrap(),
        lat["p99"].as_f64().unwrap(),
        lat["max"].as_f64().unwrap(),
    );
    assert!(0.0 < p50 && p50 <= p90 && p90 <= p99 && p99 <= max, "{lat}");
    for stage in ["capture", "lookup", "refine", "output"] {
        assert!(v["stages_ms"][stage]["p50"].is_number(), "{stage}: {v}");
    }
    assert!(v["fps"].as_f64().unwrap() > 0.0);
    assert!(v["over_budget"].is_number());
    // The throughput feed, with and without the placement (the placement module says why).
    for extra in [None, Some("--unplaced")] {
        let mut args = vec!["bench", "--fast", "--json"];
        args.extend(extra);
        let out = facetrack(&args);
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
        assert_eq!(v["frames"].as_u64(), Some(90), "{args:?}: {v}");
        let tracked = v["tracked"].as_u64().unwrap_or(0);
        assert!(
            tracked * 100 >= 90 * 98,
            "{args:?}: {tracked} of 90 tracked"
        );
    }
}

#[test]
fn a_live_tracker_lends_its_keyframes_and_takes_the_joint_person_back() {
    let _serial = beside_others();
    // Live, the tracker does not fit the person itself: it lends its keyframes (frames at new
    // rotations) in `Step::person`, and the joint identity and texture it gets back replace its
    // own. Driven here by hand over the shipped pose clip, as the refinement and acquisition
    // stages drive it.
    use facetrack::fit::solve::Fitter;
    use facetrack::pipeline::{Hints, TrackState};
    use std::time::{Duration, Instant};
    let m = model::embedded().unwrap();
    let db = Database::embedded(&m).unwrap();
    let cfg = TrackConfig::from_budget(1000.0);
    let common::LiveStart {
        mut source,
        mut frame,
        cam,
        mut tracker,
    } = common::live_start_on_the_pose_clip(&m, &db, &cfg);
    let mut fitter = Fitter::new(&m, &cam);
    let mut jobs = 0;
    while source.read(&mut frame).unwrap() && frame.seq < 60 {
        let deadline = Instant::now() + Duration::from_secs(1);
        let mut step = tracker
            .step(&m, &frame.rgb, Hints::default(), deadline)
            .unwrap();
        assert_eq!(step.state, TrackState::Tracking, "frame {}", frame.seq);
        if let Some(mut job) = step.person.take() {
            assert!(job.keyframes.len() >= 2);
            let before = tracker.estimate().unwrap().identity.clone();
            let fit = job.run(&mut fitter, &m, &|| false).unwrap();
            assert!(fit.energy <= fit.start_energy);
            let joint = job.keyframes[0].params.identity.clone();
            assert!(tracker.person_done(job), "frame {}", frame.seq);
            let now = &tracker.estimate().unwrap().identity;
            assert_eq!(now, &joint, "the joint identity is taken");
            assert!(fit.iterations == 0 || *now != before);
            jobs += 1;
        }
    }
    assert!(
        jobs >= 2,
        "{jobs} joint fits lent out over 60 frames: expected at least 2"
    );
}

/// A pose clip (seed 7206) that turns from 14 to 32 degrees of yaw and back to 10, and an
/// inline tracker for it (the 1 s budget's settings, no periodic detector check: the checks the
/// tests hand it are the only ones).
fn turning_clip_tracker() -> (
    facetrack::model::FaceModel,
    Vec<Vec<u8>>,
    facetrack::pipeline::Tracker,
) {
    use facetrack::synth::{Preset, SynthConfig};
    let m = model::embedded().unwrap();
    let db = Database::embedded(&m).unwrap();
    let clip = SynthConfig {
        preset: Preset::Pose,
        frames: 90,
        seed: 7206,
        width: 640,
        height: 480,
        focal_px: 640.0,
        noise: 0.0,
        jpeg_quality: 90,
    };
    let (frames, _) = facetrack::eval::synth_clip(&m, &clip).unwrap();
    let cam = facetrack::render::Camera::new(640, 480, None);
    let cfg = TrackConfig {
        detect_every: 0,
        ..TrackConfig::from_budget(1000.0)
    };
    let tracker = facetrack::pipeline::Tracker::new(&m, &cam, &cfg, Some(db)).unwrap();
    (m, frames, tracker)
}

#[test]
fn a_detector_miss_loses_a_frontal_face_but_not_a_turned_one() {
    let _serial = beside_others();
    // The frontal detector does not see a face turned past DETECTOR_YAW_DEG: its misses there
    // must not lose the track (pose seed 9105 was lost at 37 degrees and re-acquired onto the
    // background). Facing the camera again, two misses in a row still lose it. A pose clip
    // (seed 7206) that turns from 14 to 32 degrees of yaw and back to 10, tracked inline.
    use facetrack::pipeline::tracker::DETECTOR_YAW_DEG;
    use facetrack::pipeline::{Hints, TrackState};
    use std::time::{Duration, Instant};
    let (m, frames, mut tracker) = turning_clip_tracker();
    let (mut turned_misses, mut frontal_misses) = (0, 0);
    let mut lost_at = None;
    for (i, rgb) in frames.iter().enumerate() {
        let yaw = tracker.estimate().map(|p| p.pose.euler().yaw.abs());
        let turned = yaw.is_some_and(|y| y > DETECTOR_YAW_DEG + 1.0);
        // Frontal misses only after the turn, once the face is back under 20 degrees.
        let frontal = turned_misses >= 2 && yaw.is_some_and(|y| y < 20.0);
        let check = (turned || frontal).then_some(None);
        let deadline = Instant::now() + Duration::from_secs(1);
        let hints = Hints {
            check,
            ..Hints::default()
        };
        let step = tracker.step(&m, rgb, hints, deadline).unwrap();
        if turned {
            turned_misses += 1;
            assert_eq!(
                step.state,
                TrackState::Tracking,
                "frame {i}: lost at {:.1} deg of yaw after {turned_misses} misses",
                yaw.unwrap_or(0.0)
            );
        }
        if frontal {
            frontal_misses += 1;
            if step.state == TrackState::Lost {
                lost_at = Some(frontal_misses);
                break;
            }
        }
    }
    assert!(
        turned_misses >= 2,
        "{turned_misses} frames turned past {DETECTOR_YAW_DEG} deg: the clip should give at least 2"
    );
    assert_eq!(
        lost_at,
        Some(2),
        "facing the camera, two misses in a row lose the face"
    );
}

/// With the landmark stage, its answer is the check on every frame and at any yaw: the same
/// turning clip, tracked inline; once the face is turned past [`DETECTOR_YAW_DEG`] (where the
/// cascade's misses do not count), the stage reporting no face on two frames in a row loses it.
#[test]
fn the_landmark_stage_finding_no_face_loses_it_at_any_yaw() {
    let _serial = beside_others();
    use facetrack::pipeline::tracker::DETECTOR_YAW_DEG;
    use facetrack::pipeline::{Hints, TrackState};
    use std::time::{Duration, Instant};
    let (m, frames, mut tracker) = turning_clip_tracker();
    assert!(TrackConfig::from_budget(1000.0).feature_weight > 0.0);
    let mut misses = 0;
    let mut lost_after = None;
    for rgb in &frames {
        let yaw = tracker.estimate().map(|p| p.pose.euler().yaw.abs());
        let turned = yaw.is_some_and(|y| y > DETECTOR_YAW_DEG + 1.0);
        let deadline = Instant::now() + Duration::from_secs(1);
        // Before the turn the stage has no answer (no points, no check); turned, it finds no
        // face.
        let hints = Hints {
            landmarks_seen: turned,
            ..Hints::default()
        };
        let step = tracker.step(&m, rgb, hints, deadline).unwrap();
        if turned {
            misses += 1;
            if step.state == TrackState::Lost {
                lost_after = Some(misses);
                break;
            }
        }
    }
    assert_eq!(
        lost_after,
        Some(2),
        "turned, two frames without a face lose it"
    );
}

/// The CPUs a `/proc` task status allows (`Cpus_allowed_list`, such as `0-1` or `0,2-3`).
fn allowed_cpus(status: &str) -> Option<Vec<usize>> {
    let list = status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))?
        .trim();
    let mut cpus = Vec::new();
    for part in list.split(',') {
        match part.split_once('-') {
            Some((a, b)) => cpus.extend(a.parse::<usize>().ok()?..=b.parse().ok()?),
            None => cpus.push(part.parse().ok()?),
        }
    }
    Some(cpus)
}

/// The CPUs each of this process's threads named `ft-*` may run on, by name, and the calling
/// thread's (Linux `/proc`).
fn stage_cpus() -> (BTreeMap<String, Vec<usize>>, Vec<usize>) {
    let mut by_name = BTreeMap::new();
    for task in std::fs::read_dir("/proc/self/task")
        .into_iter()
        .flatten()
        .flatten()
    {
        let comm = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
        let name = comm.trim_end();
        if let (true, Some(cpus)) = (
            name.starts_with("ft-"),
            std::fs::read_to_string(task.path().join("status"))
                .ok()
                .as_deref()
                .and_then(allowed_cpus),
        ) {
            by_name.insert(name.to_string(), cpus);
        }
    }
    let own = std::fs::read_to_string("/proc/thread-self/status")
        .ok()
        .as_deref()
        .and_then(allowed_cpus)
        .unwrap_or_default();
    (by_name, own)
}

#[test]
fn fast_feed_gives_the_refinement_a_cpu_of_its_own() {
    let _serial = alone();
    // Under `Feed::Fast` the refinement (and the acquisition it waits for) run on one CPU, the
    // other stages (and the output, on the caller's thread) on the rest, read from /proc while
    // the records come out; the caller's thread gets its CPUs back when the run ends. With the
    // placement off, or on one CPU, every stage may run anywhere.
    let (_, before) = stage_cpus();
    let placeable = before.len() >= 2;
    if !placeable {
        println!("one CPU allowed: nothing to place; every stage must stay where it may run");
    }
    let m = model::embedded().unwrap();
    let db = Database::embedded(&m).unwrap();
    for placed in [true, false] {
        let source = facetrack::capture::open(&recording("synth_pose_s7001.mjpeg.avi")).unwrap();
        let cfg = TrackConfig {
            fast_placement: placed,
            ..TrackConfig::from_budget(12.0)
        };
        let mut seen = None;
        run(&m, &db, source, &cfg, Feed::Fast, |r| {
            if r.frame == 5 {
                seen = Some(stage_cpus());
            }
            Ok(())
        })
        .unwrap();
        let (stages, output) = seen.expect("a sixth record");
        for name in [
            "ft-capture",
            "ft-lookup",
            "ft-acquire",
            "ft-coarse",
            "ft-person",
            "ft-refine",
        ] {
            assert!(stages.contains_key(name), "no thread {name} in {stages:?}");
        }
        if placed && placeable {
            let refine = &stages["ft-refine"];
            assert_eq!(refine.len(), 1, "the refinement's CPUs: {refine:?}");
            assert_eq!(&stages["ft-acquire"], refine, "{stages:?}");
            for (name, cpus) in stages
                .iter()
                .filter(|(n, _)| !["ft-refine", "ft-acquire"].contains(&n.as_str()))
            {
                assert!(
                    !cpus.contains(&refine[0]),
                    "{name} may run on the refinement's CPU: {stages:?}"
                );
            }
            assert!(
                !output.contains(&refine[0]),
                "the output stage's CPUs {output:?}"
            );
        } else {
            for (name, cpus) in &stages {
                assert_eq!(cpus, &before, "{name}, unplaced");
            }
            assert_eq!(output, before, "the output stage, unplaced");
        }
        assert_eq!(stage_cpus().1, before, "the caller's CPUs after the run");
    }
}

/// The nice value of this process's thread named `name` (Linux `/proc`), if there is one.
fn thread_nice(name: &str) -> Option<i32> {
    for task in std::fs::read_dir("/proc/self/task").ok()?.flatten() {
        let comm = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
        if comm.trim_end() != name {
            continue;
        }
        // Field 19 of `stat`, counted after the parenthesised command name.
        let stat = std::fs::read_to_string(task.path().join("stat")).ok()?;
        let after = &stat[stat.rfind(')')? + 1..];
        return after.split_whitespace().nth(16)?.parse().ok();
    }
    None
}

#[test]
fn once_the_person_is_known_their_aaaams_are_rebuilt_in_the_background() {
    let _serial = alone();
    // Realtime on the shipped pose clip, the person known after two keyframes (about frame 20):
    // the person stage's thread then builds the AAAAM nearest the person's last keyframe with
    // their identity and texture (about 0.5 s), and the refinement takes it while tracking.
    // That thread runs at the configured lower priority (read from /proc while the records
    // come out).
    let m = model::embedded().unwrap();
    let db = Database::embedded(&m).unwrap();
    let source = facetrack::capture::open(&recording("synth_pose_s7001.mjpeg.avi")).unwrap();
    let cfg = TrackConfig {
        keyframes: 2,
        person_aaaams: 1,
        // The landmark stage's CPU on two cores would starve the low-priority person stage
        // within the clip's three seconds; this test is about the person stage alone.
        feature_weight: 0.0,
        ..common::realtime_config(30.0)
    };
    let mut nice = None;
    let s = run(&m, &db, source, &cfg, Feed::Realtime, |_| {
        nice = nice.or_else(|| thread_nice("ft-person"));
        Ok(())
    })
    .unwrap();
    println!(
        "{} records, {} tracked, {} person AAAAMs taken, ft-person at nice {nice:?}",
        s.records, s.tracked, s.person_aaaams
    );
    assert_eq!(s.person_aaaams, 1, "expected the one person AAAAM taken");
    if cfg!(target_os = "linux") {
        assert_eq!(
            nice,
            Some(cfg.background_nice),
            "the person stage's priority"
        );
    }
    assert!(s.tracked >= 60, "{} of {} tracked", s.tracked, s.records);
    // Without the rebuild nothing is taken.
    let source = facetrack::capture::open(&recording("synth_pose_s7001.mjpeg.avi")).unwrap();
    let none = TrackConfig {
        person_aaaams: 0,
        ..cfg
    };
    let s = run(&m, &db, source, &none, Feed::Realtime, |_| Ok(())).unwrap();
    assert_eq!(s.person_aaaams, 0);
}

#[test]
fn a_replay_is_paced_at_its_playback_rate() {
    let _serial = beside_others();
    // At half its frame rate the 3 s clip's last frame (2.97 s into it) is not due before 5.93 s.
    // A lower bound only: the pacing sleeps, whatever else the machine does.
    let m = model::embedded().unwrap();
    let db = Database::embedded(&m).unwrap();
    let source = facetrack::capture::open(&recording("synth_pose_s7001.mjpeg.avi")).unwrap();
    let cfg = TrackConfig {
        playback_rate: 0.5,
        ..TrackConfig::default()
    };
    let s = run(&m, &db, source, &cfg, Feed::Realtime, |_| Ok(())).unwrap();
    println!(
        "{} records, {} dropped, {:.2} s",
        s.records, s.dropped, s.wall_s
    );
    assert_eq!(s.records + s.dropped, 90);
    assert!(s.wall_s >= 5.9, "{:.2} s: expected at least 5.93", s.wall_s);
}

/// One of `../shared/independent-renders`: its video's path and its ground truth.
fn independent_render(name: &str) -> (std::path::PathBuf, Vec<FrameRecord>) {
    let clip = common::shared_file(&format!("independent-renders/{name}.mjpeg.avi"));
    let truth = facetrack::eval::read_truth(&common::shared_file(&format!(
        "independent-renders/{name}.gt.jsonl"
    )))
    .unwrap();
    (clip, truth)
}

/// The independent `dev_hard` render as a 10 fps camera films it: every third frame, so that
/// a turn between two frames reaches 20 degrees. The first frames after an acquisition (whose
/// velocity is not known yet) and the fast turns start far from the face; the fit starts from
/// the pose the frame's own points give. Every frame is tracked, and the estimate moves with
/// the head.
#[test]
#[ignore = "needs ../shared"]
fn a_fast_clip_at_a_third_of_its_frame_rate_is_tracked_through_its_turns() {
    let _serial = beside_others();
    let (clip, truth) = independent_render("dev_hard");
    let path = tmp("third-rate.mjpeg.avi");
    recode_every(&clip, &path, 3, |_| {});
    let thinned: Vec<FrameRecord> = truth
        .iter()
        .filter(|t| t.frame.is_multiple_of(3))
        .map(|t| FrameRecord {
            frame: t.frame / 3,
            ..t.clone()
        })
        .collect();
    let cfg = TrackConfig {
        focal_px: Some(truth[0].camera.fx),
        ..TrackConfig::from_budget(1000.0)
    };
    let records = track_with(path.to_str().unwrap(), &cfg, Feed::Offline);
    std::fs::remove_file(&path).ok();
    let s = score_track(&records, &thinned);
    let (slope, _) = facetrack::eval::follow(&records, &thinned);
    report("dev_hard at 10 fps", &s);
    eprintln!("motion slope {slope:.2}");
    assert_eq!(s.frames, 50);
    assert!(
        s.tracked * 100 >= s.frames * 98,
        "{} of {} frames tracked",
        s.tracked,
        s.frames
    );
    let nme = 100.0 * median(s.nme.clone());
    assert!(nme < 3.0, "median NME {nme} %");
    assert!((0.85..1.15).contains(&slope), "motion slope {slope}");
}

/// The independent `dev_hard` render (turns up to 8 deg a frame) fed like a 30 fps camera:
/// the refinement of each frame has the points of the frame before (the landmark stage runs
/// beside it), carried to the frame by the motion of the start. Left where they were found,
/// they held each turn back a frame: the points 17-67 a median 6.0 % of the eye-corner
/// distance off, against 2.5 % offline.
#[test]
#[ignore = "needs ../shared"]
fn realtime_points_a_frame_old_do_not_hold_a_fast_turn_back() {
    let _serial = alone();
    let (clip, truth) = independent_render("dev_hard");
    let cfg = TrackConfig {
        focal_px: Some(truth[0].camera.fx),
        ..common::realtime_config(30.0)
    };
    let records = track_with(clip.to_str().unwrap(), &cfg, Feed::Realtime);
    let s = score_track(&records, &truth);
    report("dev_hard realtime", &s);
    assert!(
        s.tracked * 100 >= s.frames * 95,
        "{} of {} frames tracked",
        s.tracked,
        s.frames
    );
    let nme = 100.0 * median(s.nme.clone());
    assert!(nme < 4.5, "median NME {nme} %: expected under 4.5");
}

/// A hand over the mouth: frames 40-89 of the independent `dev_easy` render with a flat
/// skin-coloured block pasted over the true mouth (points 48-67, their box grown by half its
/// size each way), re-coded as an MJPEG AVI. From the first tracked frame on, tracking is never
/// lost for more than 15 frames in a row.
#[test]
#[ignore = "needs ../shared"]
fn tracking_holds_through_a_hand_over_the_mouth() {
    let _serial = beside_others();
    let (clip, truth) = independent_render("dev_easy");
    let occluded = 40..90u64;
    let dir = tmp("occluder");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("hand.mjpeg.avi");
    recode(&clip, &path, |frame| {
        let (w, h) = (frame.width, frame.height);
        if occluded.contains(&frame.seq) {
            let lm = truth[frame.seq as usize].landmarks68_px.as_ref().unwrap();
            let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
            for p in &lm[48..68] {
                (x0, y0, x1, y1) = (x0.min(p[0]), y0.min(p[1]), x1.max(p[0]), y1.max(p[1]));
            }
            let (gx, gy) = ((x1 - x0) * 0.5, (y1 - y0) * 0.5);
            let clampx = |v: f32| v.round().clamp(0.0, w as f32 - 1.0) as usize;
            let clampy = |v: f32| v.round().clamp(0.0, h as f32 - 1.0) as usize;
            for y in clampy(y0 - gy)..=clampy(y1 + gy) {
                for x in clampx(x0 - gx)..=clampx(x1 + gx) {
                    let i = (y * w as usize + x) * 3;
                    frame.rgb[i..i + 3].copy_from_slice(&[205, 160, 135]);
                }
            }
        }
    });
    let cfg = TrackConfig {
        focal_px: Some(truth[0].camera.fx),
        ..TrackConfig::from_budget(1000.0)
    };
    let records = track_with(path.to_str().unwrap(), &cfg, Feed::Offline);
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(records.len(), truth.len());
    let first = records
        .iter()
        .position(|r| state(r) == "tracking")
        .expect("tracked at some point");
    let (mut run_len, mut longest) = (0, 0);
    for r in &records[first..] {
        run_len = if state(r) == "tracking" {
            0
        } else {
            run_len + 1
        };
        longest = longest.max(run_len);
    }
    let tracked_under = records
        .iter()
        .filter(|r| occluded.contains(&r.frame) && state(r) == "tracking")
        .count();
    let rotation_err = |r: &FrameRecord| {
        let t = &truth[r.frame as usize];
        facetrack::model::rotation_angle_deg(
            r.pose.as_ref().unwrap().rotation(),
            t.pose.as_ref().unwrap().rotation(),
        )
    };
    let under: Vec<f32> = records
        .iter()
        .filter(|r| occluded.contains(&r.frame) && r.pose.is_some())
        .map(rotation_err)
        .collect();
    println!(
        "hand over the mouth in frames {occluded:?}: {tracked_under} of {} tracked, median \
         rotation error there {:.2} deg; longest run not tracked after frame {first}: {longest} \
         frames",
        occluded.end - occluded.start,
        median(under)
    );
    assert!(longest <= 15, "lost for {longest} frames in a row");
}

/// A fast turn is not held back: on the independent `dev_hard` render (turns of up to 8
/// degrees a frame, blurred), over the frames where the true head turned more than 4 degrees
/// since the frame before, the tracked rotation's median error is at most 5 degrees and its
/// worst at most 10, and the median is lower than with the temporal prior at the same weight
/// at any speed (`temporal_turn_deg` infinite), which lags those turns.
#[test]
#[ignore = "needs ../shared"]
fn a_fast_turn_is_held_back_less_than_a_slow_one() {
    let _serial = beside_others();
    let (clip, truth) = independent_render("dev_hard");
    let rotation = |r: &FrameRecord| r.pose.as_ref().unwrap().rotation();
    let fast: Vec<u64> = (1..truth.len())
        .filter(|&f| {
            facetrack::model::rotation_angle_deg(rotation(&truth[f]), rotation(&truth[f - 1])) > 4.0
        })
        .map(|f| f as u64)
        .collect();
    assert!(fast.len() >= 20, "{} fast frames", fast.len());
    let errors = |turn_deg: f32| {
        let cfg = TrackConfig {
            focal_px: Some(truth[0].camera.fx),
            temporal_turn_deg: turn_deg,
            ..TrackConfig::from_budget(1000.0)
        };
        let records = track_with(clip.to_str().unwrap(), &cfg, Feed::Offline);
        let mut e: Vec<f32> = records
            .iter()
            .filter(|r| fast.contains(&r.frame) && r.pose.is_some())
            .map(|r| {
                facetrack::model::rotation_angle_deg(
                    rotation(r),
                    rotation(&truth[r.frame as usize]),
                )
            })
            .collect();
        assert_eq!(e.len(), fast.len(), "every fast frame tracked");
        e.sort_by(f32::total_cmp);
        (median(e.clone()), e[e.len() - 1])
    };
    let (median_deg, worst_deg) = errors(TrackConfig::default().temporal_turn_deg);
    let (held_median, held_worst) = errors(f32::INFINITY);
    println!(
        "{} frames turning over 4 deg: rotation error median {median_deg:.2}, worst \
         {worst_deg:.2} deg; with the prior's weight at any speed {held_median:.2}, {held_worst:.2}",
        fast.len()
    );
    assert!(median_deg <= 5.0, "median {median_deg:.2} deg");
    assert!(worst_deg <= 10.0, "worst {worst_deg:.2} deg");
    assert!(
        median_deg < held_median,
        "{median_deg:.2} against {held_median:.2} deg"
    );
}

/// A face small in a large frame: the shipped easy clip's first 45 frames shrunk 4 times (the
/// face about 40 px wide) in the middle of 1920x1080 grey frames, so that the short-range
/// detector sees it at 3 px. The landmark stage's search for small faces finds it, and it is
/// tracked from the first frames on with its points 17-67 within 2.5 % (median NME) of the
/// truth shrunk the same way (on the clip itself: 0.6 %).
#[test]
fn a_small_face_in_a_large_frame_is_tracked() {
    let _serial = beside_others();
    const SHRINK: u32 = 4;
    const FRAMES: u64 = 45;
    let clip = common::recording("synth_easy_s7002.mjpeg.avi");
    let truth = facetrack::eval::read_truth(std::path::Path::new(&common::recording(
        "synth_easy_s7002.gt.jsonl",
    )))
    .unwrap();
    let mut src = facetrack::capture::open(&clip).unwrap();
    let (w, h) = (src.info().width, src.info().height);
    let (big_w, big_h) = (1920u32, 1080u32);
    let (sw, sh) = (w / SHRINK, h / SHRINK);
    let (x0, y0) = ((big_w - sw) / 2, (big_h - sh) / 2);
    let dir = tmp("small-face");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("small.mjpeg.avi");
    let mut avi = facetrack::output::avi::AviWriter::create(&path, big_w, big_h, 30, 1).unwrap();
    let mut frame = facetrack::capture::Frame::empty();
    let (mut big, mut jpeg) = (vec![110u8; (big_w * big_h * 3) as usize], Vec::new());
    while frame.seq + 1 < FRAMES && src.read(&mut frame).unwrap() {
        common::shrink_into(&frame.rgb, w, h, SHRINK, &mut big, big_w, (x0, y0));
        facetrack::output::avi::encode_jpeg_rgb8(&big, big_w, big_h, 90, &mut jpeg).unwrap();
        avi.write_jpeg(&jpeg).unwrap();
    }
    avi.finish().unwrap();
    let cfg = TrackConfig {
        // The centred picture is a view of the clip's scene with a quarter of its focal length.
        focal_px: Some(truth[0].camera.fx / SHRINK as f32),
        ..TrackConfig::from_budget(1000.0)
    };
    let records = track_with(path.to_str().unwrap(), &cfg, Feed::Offline);
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(records.len() as u64, FRAMES);
    let tracked: Vec<&FrameRecord> = records.iter().filter(|r| state(r) == "tracking").collect();
    let first = records.iter().position(|r| state(r) == "tracking");
    let nme: Vec<f32> = tracked
        .iter()
        .map(|r| {
            let t = &truth[r.frame as usize];
            let moved: Vec<[f32; 2]> = t
                .landmarks68_px
                .as_ref()
                .unwrap()
                .iter()
                .map(|p| {
                    [
                        x0 as f32 + (p[0] + 0.5) / SHRINK as f32 - 0.5,
                        y0 as f32 + (p[1] + 0.5) / SHRINK as f32 - 0.5,
                    ]
                })
                .collect();
            let ours = r.landmarks68_px.as_ref().unwrap();
            let eye = (glam::Vec2::from(moved[36]) - glam::Vec2::from(moved[45])).length();
            (17..68)
                .map(|k| (glam::Vec2::from(ours[k]) - glam::Vec2::from(moved[k])).length())
                .sum::<f32>()
                / 51.0
                / eye
        })
        .collect();
    let nme = median(nme);
    println!(
        "a {sw}x{sh} picture in 1920x1080: first tracked frame {first:?}, {} of {FRAMES} \
         tracked, median NME {:.2} %",
        tracked.len(),
        100.0 * nme
    );
    assert!(first.is_some_and(|f| f <= 2), "first tracked {first:?}");
    assert!(
        tracked.len() as u64 >= FRAMES - 3,
        "{} tracked",
        tracked.len()
    );
    assert!(nme < 0.025, "NME {nme}");
}

/// `track --no-photometric` (the ablation of the feature term: every fit the
/// front-end's points and the priors alone) tracks the shipped pose clip from the points, and
/// the photometric term is what takes it from a few degrees off to under one.
#[test]
fn without_the_photometric_term_the_points_alone_track_less_accurately() {
    let _serial = beside_others();
    let clip = recording("synth_pose_s7001.mjpeg.avi");
    let truth = read_records(Path::new(&recording("synth_pose_s7001.gt.jsonl")));
    let mut scores = Vec::new();
    for (name, flags) in [
        ("points alone", &["--no-photometric"][..]),
        ("both", &[][..]),
    ] {
        let out_path = tmp(&format!("photometric-{}.jsonl", flags.len()));
        let mut args = vec!["track", &clip, "--out", out_path.to_str().unwrap()];
        args.extend_from_slice(flags);
        let out = facetrack(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let s = score_track(&read_records(&out_path), &truth);
        let _ = std::fs::remove_file(&out_path);
        report(name, &s);
        assert_eq!(s.tracked, s.frames, "{name}");
        scores.push((median(s.rotation_err_deg), median(s.nme)));
    }
    let [(alone_deg, alone_nme), (both_deg, both_nme)] = scores[..] else {
        unreachable!()
    };
    // Measured: 3.1 against 0.7 degrees, NME 1.9 against 0.7 %.
    assert!(
        alone_deg < 6.0,
        "the points alone lose the head: {alone_deg} deg"
    );
    assert!(
        both_deg + 1.0 < alone_deg && both_nme < alone_nme,
        "rotation {both_deg} against {alone_deg} deg, NME {both_nme} against {alone_nme}"
    );
    // Nothing to fit without the front-end either.
    let out = facetrack(&["fit", &clip, "--no-frontend", "--no-photometric"]);
    assert_eq!(out.status.code(), Some(1));
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("nothing to fit"), "{e}");
}
