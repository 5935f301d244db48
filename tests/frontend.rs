//! The learned front-end (`facetrack::frontend`): MediaPipe's detector and face mesh on the
//! shipped recordings, on the independent renders of the shared data, and the conversion script
//! reproducing the committed ONNX files.

mod common;

use std::path::Path;
use std::time::Instant;

use facetrack::capture::{self, Frame};
use facetrack::frontend::{
    DetectorModel, FaceMesh, Frontend, FrontendConfig, MESH_FOR_IBUG68, MESH_POINTS, ModelFile,
    Net, Roi,
};

/// One ground-truth line: the 68 landmarks and, where the file has them, their visibility.
struct Truth {
    points: Vec<[f32; 2]>,
    visible: Vec<bool>,
}

fn truth(path: &Path) -> Vec<Truth> {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    text.lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).expect("a JSON line");
            let points: Vec<[f32; 2]> = v["landmarks68_px"]
                .as_array()
                .expect("landmarks68_px")
                .iter()
                .map(|p| [p[0].as_f64().unwrap() as f32, p[1].as_f64().unwrap() as f32])
                .collect();
            let visible = match v["landmarks68_visible"].as_array() {
                Some(a) => a.iter().map(|b| b.as_bool().unwrap()).collect(),
                None => vec![true; 68],
            };
            assert_eq!(points.len(), 68);
            Truth { points, visible }
        })
        .collect()
}

impl Truth {
    /// Mean of points 17-67 (brows, nose, eyes, mouth).
    fn inner_centre(&self) -> [f32; 2] {
        let n = 51.0;
        let (x, y) = self.points[17..68]
            .iter()
            .fold((0.0, 0.0), |(x, y), p| (x + p[0], y + p[1]));
        [x / n, y / n]
    }

    /// The distance between points 36 and 45 (the outer eye corners).
    fn outer_eye_distance(&self) -> f32 {
        dist(self.points[36], self.points[45])
    }

    /// NME of points `from..=67` (visible ones), mapped by [`MESH_FOR_IBUG68`], over the 36-45
    /// distance; `None` if none is visible.
    fn nme(&self, mesh: &FaceMesh, from: usize) -> Option<f32> {
        let inner = mesh.ibug68_inner();
        let (mut sum, mut n) = (0.0, 0);
        for (i, p) in inner.iter().enumerate().skip(from - 17) {
            if self.visible[17 + i] {
                sum += dist(*p, self.points[17 + i]);
                n += 1;
            }
        }
        (n > 0).then(|| sum / n as f32 / self.outer_eye_distance())
    }
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// The mesh point mapped to 68-point `k` (17..=67).
fn mapped(mesh: &FaceMesh, k: usize) -> [f32; 2] {
    let (p, m) = MESH_FOR_IBUG68[k - 17];
    assert_eq!(p, k);
    [mesh.points[m][0], mesh.points[m][1]]
}

/// Median, 10th and 90th percentiles and maximum.
fn spread(v: &[f32]) -> (f32, f32, f32, f32) {
    let mut v = v.to_vec();
    v.sort_by(f32::total_cmp);
    let q = |f: f32| v[((v.len() - 1) as f32 * f).round() as usize];
    (q(0.5), q(0.1), q(0.9), v[v.len() - 1])
}

/// The eye corners, the nose tip and the mouth corners.
const CHECKED: [usize; 7] = [36, 39, 42, 45, 30, 48, 54];

/// Frames `wanted` of the video `path`, decoded by the capture code.
fn frames(path: &str, wanted: &[u64]) -> Vec<Frame> {
    let mut src = capture::open(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let mut f = Frame::empty();
    let mut out = Vec::new();
    while out.len() < wanted.len() && src.read(&mut f).expect("a frame") {
        if wanted.contains(&f.seq) {
            out.push(f.clone());
        }
    }
    assert_eq!(out.len(), wanted.len(), "{path}: frames {wanted:?}");
    out
}

#[test]
fn finds_the_face_and_its_landmarks_in_the_shipped_recordings() {
    let mut fe = Frontend::new().expect("the embedded models load");
    let mut dets = Vec::new();
    for clip in ["synth_easy_s7002", "synth_pose_s7001"] {
        let gt = truth(Path::new(&common::recording(&format!("{clip}.gt.jsonl"))));
        let video = common::recording(&format!("{clip}.mjpeg.avi"));
        for f in frames(&video, &[0, 45, 89]) {
            let t = &gt[f.seq as usize];
            fe.detect(&f, &mut dets).unwrap();
            assert_eq!(dets.len(), 1, "{clip} frame {}: {dets:?}", f.seq);
            let d = dets[0];
            let [cx, cy] = t.inner_centre();
            assert!(
                d.contains(cx, cy) && d.score > 0.5,
                "{clip} frame {}: {d:?} misses the landmarks' centre ({cx}, {cy})",
                f.seq
            );
            let mesh = fe.landmarks_for(&f, &d).unwrap();
            assert_eq!(mesh.points.len(), MESH_POINTS);
            assert!(
                mesh.presence > 0.9,
                "{clip} frame {}: {}",
                f.seq,
                mesh.presence
            );
            let errs: Vec<f32> = CHECKED
                .iter()
                .map(|&k| dist(mapped(&mesh, k), t.points[k]))
                .collect();
            let mean = errs.iter().sum::<f32>() / errs.len() as f32;
            println!(
                "{clip} frame {}: errors {errs:.1?} px, mean {mean:.2}",
                f.seq
            );
            assert!(
                mean < 5.0 && errs.iter().all(|&e| e < 10.0),
                "{clip} frame {}: errors of points {CHECKED:?}: {errs:?} px",
                f.seq
            );
            // A second pass from the mesh's own region (tracking) stays on the face.
            let again = fe.landmarks(&f, &Roi::from_mesh(&mesh, 1.5)).unwrap();
            let nme = t.nme(&again, 17).unwrap();
            assert!(
                again.presence > 0.9 && nme < 0.06,
                "{clip} frame {}: {nme}",
                f.seq
            );
        }
    }
}

#[test]
fn greyscale_frames_and_the_full_range_detector() {
    let video = common::recording("synth_easy_s7002.mjpeg.avi");
    let gt = truth(Path::new(&common::recording("synth_easy_s7002.gt.jsonl")));
    let mut f = frames(&video, &[30]).remove(0);
    for px in f.rgb.chunks_exact_mut(3) {
        let y = ((77 * px[0] as u32 + 150 * px[1] as u32 + 29 * px[2] as u32) >> 8) as u8;
        px.fill(y);
    }
    let t = &gt[30];
    let [cx, cy] = t.inner_centre();
    for model in [DetectorModel::ShortRange, DetectorModel::FullRange] {
        let mut fe = Frontend::with_config(FrontendConfig {
            detector: model,
            ..FrontendConfig::default()
        })
        .unwrap();
        let mut dets = Vec::new();
        fe.detect(&f, &mut dets).unwrap();
        assert_eq!(dets.len(), 1, "{model:?} on grey: {dets:?}");
        assert!(dets[0].contains(cx, cy), "{model:?}: {:?}", dets[0]);
        let mesh = fe.landmarks_for(&f, &dets[0]).unwrap();
        let nme = t.nme(&mesh, 17).unwrap();
        assert!(
            mesh.presence > 0.9 && nme < 0.06,
            "{model:?} on grey: NME {nme}"
        );
    }
}

#[test]
fn no_face_in_a_flat_frame_and_bad_buffers_are_refused() {
    let mut fe = Frontend::new().unwrap();
    let mut f = Frame::empty();
    f.width = 320;
    f.height = 240;
    f.rgb = vec![128; 320 * 240 * 3];
    let mut dets = Vec::new();
    fe.detect(&f, &mut dets).unwrap();
    assert!(dets.is_empty(), "{dets:?}");
    let roi = Roi {
        center: [160.0, 120.0],
        size: 200.0,
        rotation: 0.0,
    };
    let mesh = fe.landmarks(&f, &roi).unwrap();
    assert!(
        mesh.presence < 0.5,
        "presence {} on a flat frame",
        mesh.presence
    );
    f.rgb.pop();
    assert!(fe.detect(&f, &mut dets).is_err());
    assert!(fe.landmarks(&f, &roi).is_err());
    let empty = Frame::empty();
    fe.detect(&empty, &mut dets).unwrap();
    assert!(dets.is_empty());
    assert!(
        Frontend::with_config(FrontendConfig {
            min_score: 1.5,
            ..FrontendConfig::default()
        })
        .is_err()
    );
}

/// Thread CPU time, seconds (the per-call timings below, less sensitive than wall time to
/// other processes on the machine).
#[cfg(target_os = "linux")]
fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Wall time, seconds, where thread CPU time is not read.
#[cfg(not(target_os = "linux"))]
fn thread_cpu_s() -> f64 {
    static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    START.get_or_init(Instant::now).elapsed().as_secs_f64()
}

/// On every frame of the three independent renders: one face found, whose box holds the ground
/// truth's centre; the mesh tracked as MediaPipe tracks it (region from the previous frame's
/// mesh, from a detection on the first frame and whenever presence drops under 0.5); NME of
/// points 17-67 (visible ones) over the 36-45 distance, with [`MESH_FOR_IBUG68`]. Prints the
/// per-clip spread and the per-call times.
#[test]
#[ignore = "needs ../shared"]
fn landmarks_on_the_independent_renders() {
    let mut fe = Frontend::new().unwrap();
    let mut dets = Vec::new();
    let (mut t_det, mut t_lm) = (Vec::new(), Vec::new());
    for (clip, max_median) in [("dev_easy", 0.05), ("dev_pose", 0.06), ("dev_hard", 0.06)] {
        let gt = truth(&common::shared_file(&format!(
            "independent-renders/{clip}.gt.jsonl"
        )));
        let video = common::shared_file(&format!("independent-renders/{clip}.mjpeg.avi"));
        let mut src = capture::open(video.to_str().unwrap()).unwrap();
        let mut f = Frame::empty();
        let (mut nme, mut nme27, mut nme_det) = (Vec::new(), Vec::new(), Vec::new());
        let mut prev: Option<FaceMesh> = None;
        let wall = Instant::now();
        while src.read(&mut f).unwrap() {
            let t = &gt[f.seq as usize];
            let c0 = thread_cpu_s();
            fe.detect(&f, &mut dets).unwrap();
            t_det.push(thread_cpu_s() - c0);
            assert_eq!(dets.len(), 1, "{clip} frame {}: {dets:?}", f.seq);
            let [cx, cy] = t.inner_centre();
            assert!(
                dets[0].contains(cx, cy),
                "{clip} frame {}: {:?} misses ({cx}, {cy})",
                f.seq,
                dets[0]
            );
            let c0 = thread_cpu_s();
            let from_det = fe.landmarks_for(&f, &dets[0]).unwrap();
            t_lm.push(thread_cpu_s() - c0);
            let roi = match prev.as_ref().filter(|m| m.presence >= 0.5) {
                Some(m) => Roi::from_mesh(m, 1.5),
                None => from_det.roi,
            };
            let mesh = fe.landmarks(&f, &roi).unwrap();
            assert!(mesh.presence > 0.5, "{clip} frame {}", f.seq);
            nme.extend(t.nme(&mesh, 17));
            nme27.extend(t.nme(&mesh, 27));
            nme_det.extend(t.nme(&from_det, 17));
            prev = Some(mesh);
        }
        let per_frame_ms = wall.elapsed().as_secs_f64() * 1e3 / gt.len() as f64;
        for (what, v) in [
            ("tracked, points 17-67", &nme),
            ("tracked, points 27-67", &nme27),
            ("from each frame's detection, points 17-67", &nme_det),
        ] {
            let (med, p10, p90, max) = spread(v);
            println!(
                "{clip}: NME {what}: median {:.2} % (p10 {:.2}, p90 {:.2}, max {:.2}) over {} \
                 frames",
                med * 100.0,
                p10 * 100.0,
                p90 * 100.0,
                max * 100.0,
                v.len()
            );
        }
        println!("{clip}: {per_frame_ms:.1} ms a frame (decode, detect, two landmark runs)");
        assert_eq!(nme.len(), gt.len());
        let (med, ..) = spread(&nme);
        assert!(med < max_median, "{clip}: median NME {med}");
    }
    let ms = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        (v[v.len() / 2] * 1e3, v[v.len() / 10] * 1e3)
    };
    let ((dm, d10), (lm, l10)) = (ms(&t_det), ms(&t_lm));
    println!(
        "per call, thread CPU time: detector median {dm:.2} ms (p10 {d10:.2}), landmarks \
         median {lm:.2} ms (p10 {l10:.2})"
    );
}

/// Our port of the face mesh with attention against MediaPipe's own pipeline (its legacy face
/// mesh, `refine_landmarks` on, tracking mode, run on the original of the clip) on the real
/// `single_face` clip: the 468 points, and the lips' and eyes' refined points alone, within
/// about a pixel; the eyes as open as MediaPipe has them. The region is ours (from the last
/// mesh), the frames our MJPEG copy's: some of the difference is those.
#[test]
#[ignore = "needs ../shared"]
fn the_face_mesh_follows_mediapipe_on_a_real_clip() {
    let peer: Vec<serde_json::Value> = std::fs::read_to_string(common::shared_file(
        "recordings/mediapipe/single_face.mediapipe.jsonl",
    ))
    .unwrap()
    .lines()
    .map(|l| serde_json::from_str(l).unwrap())
    .collect();
    let video = common::shared_file("recordings/single_face.mjpeg.avi");
    let mut src = capture::open(video.to_str().unwrap()).unwrap();
    let (mut fe, mut dets, mut f) = (Frontend::new().unwrap(), Vec::new(), Frame::empty());
    let mut prev: Option<FaceMesh> = None;
    // Mesh points of the lips' and the eyes' contours (MediaPipe's 33-133 and 362-263 eye
    // corners, 61-291 mouth corners and the lids and lips between them).
    let refined = [
        33, 7, 163, 144, 145, 153, 154, 155, 133, 246, 161, 160, 159, 158, 157, 173, 362, 382, 381,
        380, 374, 373, 390, 249, 263, 466, 388, 387, 386, 385, 384, 398, 61, 146, 91, 181, 84, 17,
        314, 405, 321, 375, 291, 185, 40, 39, 37, 0, 267, 269, 270, 409, 78, 95, 88, 178, 87, 14,
        317, 402, 318, 324, 308, 191, 80, 81, 82, 13, 312, 311, 310, 415,
    ];
    let (mut all, mut parts, mut gap_ours, mut gap_peer) = (vec![], vec![], vec![], vec![]);
    while src.read(&mut f).unwrap() {
        let p = &peer[f.seq as usize];
        let pts: Vec<[f32; 2]> =
            serde_json::from_value::<Vec<[f32; 3]>>(p["landmarks478_px"].clone())
                .unwrap()
                .iter()
                .map(|q| [q[0], q[1]])
                .collect();
        let roi = match prev.as_ref().filter(|m| m.presence >= 0.5) {
            Some(m) => Roi::from_mesh(m, 1.5),
            None => {
                fe.detect(&f, &mut dets).unwrap();
                Roi::from_detection(&dets[0], 1.5)
            }
        };
        let mesh = fe.landmarks(&f, &roi).unwrap();
        let at = |k: usize| [mesh.points[k][0], mesh.points[k][1]];
        let eyes = dist(pts[33], pts[263]);
        let mean = |ks: &mut dyn Iterator<Item = usize>| {
            let v: Vec<f32> = ks.map(|k| dist(at(k), pts[k])).collect();
            v.iter().sum::<f32>() / v.len() as f32 / eyes
        };
        all.push(mean(&mut (0..MESH_POINTS)));
        parts.push(mean(&mut refined.iter().copied()));
        // The right eye's opening (upper lid 159 to lower lid 145) over its width (33-133).
        let gap = |a: [f32; 2], b: [f32; 2], c: [f32; 2], d: [f32; 2]| dist(a, b) / dist(c, d);
        gap_ours.push(gap(at(159), at(145), at(33), at(133)));
        gap_peer.push(gap(pts[159], pts[145], pts[33], pts[133]));
        prev = Some(mesh);
    }
    let (all_med, _, all_p90, _) = spread(&all);
    let (parts_med, _, parts_p90, _) = spread(&parts);
    let (ours, ..) = spread(&gap_ours);
    let (theirs, ..) = spread(&gap_peer);
    println!(
        "single_face, {} frames: 468 points from MediaPipe's, over its eye-corner distance: \
         median {:.2} % (p90 {:.2}); lips and eyes {:.2} % (p90 {:.2}); right eye's opening \
         over its width, median: ours {ours:.3}, MediaPipe's {theirs:.3}",
        all.len(),
        all_med * 100.0,
        all_p90 * 100.0,
        parts_med * 100.0,
        parts_p90 * 100.0
    );
    assert_eq!(all.len(), peer.len());
    assert!(
        all_med < 0.015 && parts_med < 0.015,
        "{all_med} {parts_med}"
    );
    assert!(
        (ours - theirs).abs() < 0.03,
        "eye opening {ours} against {theirs}"
    );
}

/// Fixed pseudo-random inputs in [-1, 1] for a network.
fn inputs(net: &Net, seed: u64) -> Vec<Vec<f32>> {
    let mut rng = common::Rng(seed);
    net.input_shapes()
        .iter()
        .map(|shape| {
            let n: usize = shape.iter().product();
            (0..n).map(|_| 2.0 * rng.uniform() - 1.0).collect()
        })
        .collect()
}

/// Reruns `scripts/convert-mediapipe.py` into a temporary folder and checks that the new ONNX
/// files give the committed ones' outputs (within 1e-6) on fixed inputs. Needs python3 (or
/// `$FACETRACK_PYTHON`) with `scripts/requirements-convert.txt` installed, and the wheel: named
/// by `$FACETRACK_MEDIAPIPE_WHEEL`, or downloaded by the script with pip.
#[test]
#[ignore = "needs the mediapipe 0.10.21 wheel"]
fn conversion_reproduces_the_committed_models() {
    let python = std::env::var("FACETRACK_PYTHON").unwrap_or_else(|_| "python3".to_string());
    let out = std::env::temp_dir().join(format!("facetrack-convert-{}", std::process::id()));
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/convert-mediapipe.py");
    let mut cmd = std::process::Command::new(&python);
    cmd.arg(&script).arg("--out").arg(&out);
    if let Some(wheel) = std::env::var_os("FACETRACK_MEDIAPIPE_WHEEL") {
        cmd.arg("--wheel").arg(wheel);
    }
    let status = cmd
        .status()
        .unwrap_or_else(|e| panic!("running {python} {}: {e}", script.display()));
    assert!(status.success(), "the conversion script failed: {status}");
    for m in ModelFile::ALL {
        let bytes = std::fs::read(out.join(m.file_name())).expect("a converted file");
        let mut new = Net::load(m.file_name(), &bytes).unwrap();
        let mut old = Net::embedded(m).unwrap();
        assert_eq!(new.input_shapes(), old.input_shapes());
        let mut worst = 0f32;
        for seed in 1..=3 {
            let x = inputs(&old, seed);
            let x: Vec<&[f32]> = x.iter().map(Vec::as_slice).collect();
            let a = old.run_inputs(&x).unwrap().to_vec();
            let b = new.run_inputs(&x).unwrap();
            assert_eq!(a.len(), b.len());
            for (ya, yb) in a.iter().zip(b) {
                assert_eq!(ya.len(), yb.len());
                for (p, q) in ya.iter().zip(yb) {
                    worst = worst.max((p - q).abs());
                }
            }
        }
        println!("{}: max |new - committed| = {worst:e}", m.file_name());
        assert!(
            worst <= 1e-6,
            "{}: outputs differ by {worst}",
            m.file_name()
        );
    }
    // The refinement's settings, read from the same model, are written again unchanged.
    let json = "face_landmark_attention.json";
    let committed = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models/frontend")
        .join(json);
    assert_eq!(
        std::fs::read(out.join(json)).expect("the settings written"),
        std::fs::read(committed).unwrap(),
        "{json} differs"
    );
    std::fs::remove_dir_all(&out).ok();
}

/// `eval frontend` on the shipped pose clip (our own renders, which the correspondence table was
/// made from): every frame scored, the points within a few percent of the eye-corner distance
/// of the fit's surface points at the truth, and no group biased. A stale table or a front-end
/// change that moves a group shows here. (On the independent renders the nose sits 1.5-3.2 % low
/// and, on two of them, the brows 5-6 %: docs/measurements.md.)
#[test]
fn the_front_end_sits_where_the_fit_expects_it_on_the_shipped_pose_clip() {
    let model = facetrack::model::embedded().unwrap();
    let gt = common::recording("synth_pose_s7001.gt.jsonl");
    let truth = facetrack::eval::read_truth(Path::new(&gt)).unwrap();
    let clip = common::recording("synth_pose_s7001.mjpeg.avi");
    let r = facetrack::eval::eval_frontend(&model, &clip, &truth, &gt, &()).unwrap();
    assert_eq!((r.frames, r.clip_frames), (90, 90));
    assert!(r.rms_pct < 3.5, "rms {} %", r.rms_pct);
    for g in &r.groups {
        let [across, down] = g.mean_pct;
        assert!(
            across.abs() < 2.0 && down.abs() < 2.0,
            "{}: mean offset {across} %, {down} %",
            g.name
        );
    }
}

/// A ground truth whose camera is not the clip's size is refused, naming the file.
#[test]
fn eval_frontend_refuses_a_ground_truth_of_another_size() {
    let model = facetrack::model::embedded().unwrap();
    let gt = common::recording("synth_pose_s7001.gt.jsonl");
    let mut truth = facetrack::eval::read_truth(Path::new(&gt)).unwrap();
    for t in &mut truth {
        t.camera.width = 1280;
    }
    let clip = common::recording("synth_pose_s7001.mjpeg.avi");
    let e = facetrack::eval::eval_frontend(&model, &clip, &truth, "other.gt.jsonl", &())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("other.gt.jsonl") && e.contains("1280x480") && e.contains("640x480"),
        "{e}"
    );
}
