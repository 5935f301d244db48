//! `facetrack fit` through the real command, and the AAAAM start against the 3D refinement alone.
mod common;
use facetrack::aaaam::{Database, perturb};
use facetrack::fit::detect::{Detector, DetectorConfig};
use facetrack::fit::gram::{Offload, offload_pair};
use facetrack::fit::image::{CoarseHelper, CoarseTask, CoarseWork, ImageFitConfig, ImageFitter};
use facetrack::fit::params::ParamSet;
use facetrack::fit::pyramid::Phase;
use facetrack::fit::solve::{Fitter, MeshPart};
use facetrack::model::{self, FaceParams, Pose, rotation_angle_deg};
use facetrack::output::record::FrameRecord;
use facetrack::pipeline::photo::PhotoFitter;
use facetrack::render::{Camera, NO_TRIANGLE};
use facetrack::synth::{Preset, Rng, SynthConfig, generate};
use glam::{Vec2, Vec3};
use std::path::PathBuf;
use std::process::Command;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};

fn facetrack(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_facetrack"))
        .args(args)
        .output()
        .expect("run facetrack")
}

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("ft-fit-{}-{name}", std::process::id()))
}

#[test]
fn fit_a_shipped_frame_and_report_the_schema() {
    let clip = &common::recording("synth_pose_s7001.mjpeg.avi");
    let gt = &common::recording("synth_pose_s7001.gt.jsonl");
    let overlay = tmp("overlay.png");
    let out = facetrack(&[
        "fit",
        clip,
        "--frame",
        "0",
        "--json",
        "--overlay",
        overlay.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rec: FrameRecord = serde_json::from_slice(&out.stdout).expect("one JSON record");
    let truth: FrameRecord =
        serde_json::from_str(std::fs::read_to_string(gt).unwrap().lines().next().unwrap()).unwrap();
    let fit = rec.fit.as_ref().expect("fit fields");
    assert!(
        fit.residual.unwrap() < 0.01 && fit.confidence > 0.5,
        "residual {:?}, confidence {}",
        fit.residual,
        fit.confidence
    );
    assert!(fit.timings_ms.contains_key("total") && fit.iterations > 0);
    assert_eq!(rec.expression.as_ref().unwrap().len(), 53);
    let rot = rec.pose.unwrap().angle_to(&truth.pose.unwrap());
    let (a, b) = (rec.landmarks68_px.unwrap(), truth.landmarks68_px.unwrap());
    let vis = truth.landmarks68_visible.unwrap();
    let errs: Vec<f32> = (17..68)
        .filter(|&k| vis[k])
        .map(|k| (Vec2::from(a[k]) - Vec2::from(b[k])).length())
        .collect();
    let lm = errs.iter().sum::<f32>() / errs.len() as f32;
    println!("frame 0: rotation error {rot:.2} deg, landmark error {lm:.2} px");
    assert!(rot < 5.0, "rotation error {rot} deg");
    assert!(lm < 3.0, "landmark error {lm} px");
    let img = image::open(&overlay).expect("overlay written").to_rgb8();
    assert_eq!((img.width(), img.height()), (640, 480));
    std::fs::remove_file(&overlay).ok();
}

/// A picture turned a quarter or half a turn (a photo whose orientation was not applied) is
/// fitted as well as the upright one: frame 0 of the shipped pose clip turned by 90 and 180
/// degrees, scored against its truth turned the same way (about the principal point, the
/// focal length kept). Turned half a turn, the detector takes the mouth's side for the eyes'
/// side and the fit ended on an upright face over the eyes.
#[test]
fn fit_a_shipped_frame_turned_a_quarter_and_half_a_turn() {
    let mut source = facetrack::capture::open(&common::recording("synth_pose_s7001.mjpeg.avi"))
        .expect("open the clip");
    let mut frame = facetrack::capture::Frame::empty();
    assert!(source.read(&mut frame).unwrap());
    let (w, h) = (source.info().width, source.info().height);
    let upright = image::RgbImage::from_raw(w, h, frame.rgb.clone()).unwrap();
    let gt = common::recording("synth_pose_s7001.gt.jsonl");
    let truth: FrameRecord =
        serde_json::from_str(std::fs::read_to_string(gt).unwrap().lines().next().unwrap()).unwrap();
    let focal = w.to_string();
    for quarters in [1u32, 2] {
        let (img, angle) = match quarters {
            1 => (
                image::imageops::rotate90(&upright),
                std::f32::consts::FRAC_PI_2,
            ),
            _ => (image::imageops::rotate180(&upright), std::f32::consts::PI),
        };
        let path = tmp(&format!("turned{quarters}.png"));
        img.save(&path).unwrap();
        let out = facetrack(&[
            "fit",
            path.to_str().unwrap(),
            "--focal-px",
            &focal,
            "--json",
        ]);
        assert!(
            out.status.success(),
            "{quarters} quarters: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let rec: FrameRecord = serde_json::from_slice(&out.stdout).expect("one JSON record");
        // The camera turned by `angle` about its axis (clockwise on screen, as +z turns x
        // toward y), through the principal point: the image's centre.
        let turn = glam::Mat3::from_rotation_z(angle);
        let r_true = glam::Mat3::from_cols_array_2d(&truth.pose.as_ref().unwrap().r).transpose();
        let r_fit = glam::Mat3::from_cols_array_2d(&rec.pose.as_ref().unwrap().r).transpose();
        let rot = rotation_angle_deg(r_fit, turn * r_true);
        let (c_old, c_new) = (
            Vec2::new(w as f32 - 1.0, h as f32 - 1.0) * 0.5,
            Vec2::new(img.width() as f32 - 1.0, img.height() as f32 - 1.0) * 0.5,
        );
        let (a, b) = (
            rec.landmarks68_px.unwrap(),
            truth.landmarks68_px.as_ref().unwrap(),
        );
        let vis = truth.landmarks68_visible.as_ref().unwrap();
        let errs: Vec<f32> = (17..68)
            .filter(|&k| vis[k])
            .map(|k| {
                let moved = glam::Mat2::from_angle(angle) * (Vec2::from(b[k]) - c_old) + c_new;
                (Vec2::from(a[k]) - moved).length()
            })
            .collect();
        let lm = errs.iter().sum::<f32>() / errs.len() as f32;
        let confidence = rec.fit.as_ref().unwrap().confidence;
        println!(
            "turned {quarters} quarters: rotation error {rot:.2} deg, landmark error {lm:.2} px, confidence {confidence:.2}"
        );
        // The upright frame's own bounds (`fit_a_shipped_frame_and_report_the_schema`).
        assert!(rot < 5.0, "{quarters} quarters: rotation error {rot} deg");
        assert!(lm < 3.0, "{quarters} quarters: landmark error {lm} px");
        assert!(
            confidence > 0.5,
            "{quarters} quarters: confidence {confidence}"
        );
        std::fs::remove_file(&path).ok();
    }
}

#[test]
fn fit_says_no_face_with_exit_code_2_and_names_unreadable_files() {
    let noise = tmp("noise.png");
    let mut rng = Rng::new(3);
    let px: Vec<u8> = (0..320 * 240 * 3)
        .map(|_| (rng.uniform() * 255.0) as u8)
        .collect();
    image::save_buffer(&noise, &px, 320, 240, image::ExtendedColorType::Rgb8).unwrap();
    let out = facetrack(&["fit", noise.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no face found in") && err.contains("noise.png"),
        "{err}"
    );
    let bad = tmp("bad.jpg");
    std::fs::write(&bad, b"this is not a jpeg").unwrap();
    let out = facetrack(&["fit", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("bad.jpg"));
    let out = facetrack(&["fit", "/nonexistent/x.png"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/x.png"));
    std::fs::remove_file(&noise).ok();
    std::fs::remove_file(&bad).ok();
}

/// The same set of 60 pose offsets (two on every other frame of a 60-frame clip; 18 degrees about
/// a random axis, up to 2 % of the depth across and 5 % along): the 3D refinement alone (pose and
/// light, coarse to fine) against the AAAAM start followed by the same refinement. Success: rotation error under 2.5 degrees (the mean
/// identity is fitted to a random person here, which limits the accuracy of a pose-only fit).
#[test]
fn aaaam_start_converges_where_refinement_alone_does_not() {
    let m = model::embedded().unwrap();
    let cam = Camera::new(640, 480, None);
    let db = Database::embedded(&m).unwrap();
    assert!(!db.entries.is_empty(), "no AAAAM database is embedded");
    let mut f = ImageFitter::new(&m, &cam, ImageFitConfig::default(), db).unwrap();
    let cfg = SynthConfig {
        preset: Preset::Easy,
        frames: 60,
        seed: 301,
        width: 640,
        height: 480,
        focal_px: 640.0,
        noise: 0.0,
        jpeg_quality: 90,
    };
    let mut rng = Rng::new(9);
    let mut mean_shape = Vec::new();
    m.shape(&[], &[], &[[0.0; 2]; 2], &mut mean_shape);
    let pl = ParamSet::pose_light();
    let phases = vec![
        Phase {
            level: 2,
            set: pl.clone(),
            iterations: 15,
        },
        Phase {
            level: 1,
            set: pl.clone(),
            iterations: 10,
        },
        Phase {
            level: 0,
            set: pl.clone(),
            iterations: 10,
        },
    ];
    // FT_MAG overrides the offset for measuring (docs/measurements.md quotes 12, 18 and 24 degrees).
    let mag_deg = std::env::var("FT_MAG")
        .ok()
        .and_then(|v| v.parse::<f32>().ok())
        .unwrap_or(18.0);
    let mag = mag_deg.to_radians();
    let (mut ok_refine, mut ok_aaaam, mut n) = (0, 0, 0);
    generate(&m, &cfg, |rgb, rec| {
        if rec.frame % 2 != 0 {
            return Ok(());
        }
        let pose = rec.pose.unwrap();
        let truth = Pose {
            rotation: pose.rotation(),
            t_cm: Vec3::from(pose.t_cm),
        };
        for _ in 0..2 {
            let dir = Vec3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
            let d = [
                dir.x * mag,
                dir.y * mag,
                dir.z * mag,
                rng.range(-1.0, 1.0) * 0.02,
                rng.range(-1.0, 1.0) * 0.02,
                rng.range(-1.0, 1.0) * 0.05,
            ];
            let mut start = m.neutral_params(50.0);
            start.pose = perturb(&truth, &d);
            let a = f.fit_from(&m, rgb, &start, &phases).unwrap().unwrap();
            f.aaaam_start(&m, &mean_shape, rgb, &mut start);
            let b = f.fit_from(&m, rgb, &start, &phases).unwrap().unwrap();
            n += 1;
            ok_refine +=
                (rotation_angle_deg(a.params.pose.rotation, truth.rotation) < 2.5) as usize;
            ok_aaaam += (rotation_angle_deg(b.params.pose.rotation, truth.rotation) < 2.5) as usize;
        }
        Ok(())
    })
    .unwrap();
    println!(
        "from {mag_deg}-degree offsets: refinement alone converged {ok_refine}/{n}, AAAAM start + refinement {ok_aaaam}/{n}"
    );
    assert!(
        ok_aaaam > ok_refine,
        "AAAAM {ok_aaaam}/{n} vs refinement alone {ok_refine}/{n}"
    );
}

/// A second worker on another thread that runs the whole of each task it is offered before
/// `offer` returns, so that every job crosses threads (the pipeline's coarse stage takes them
/// beside the acquisition instead, whichever is free), and then adds the finer fits' blocks.
struct WholeTaskHelper {
    tasks: SyncSender<CoarseWork>,
    done: Receiver<usize>,
    taken: usize,
    offloads: usize,
}

/// Blocks of normal equations the helper's thread added.
static BLOCKS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

impl CoarseHelper for WholeTaskHelper {
    fn offer(&mut self, task: Arc<CoarseTask>) -> bool {
        self.tasks.send(CoarseWork::Task(task)).unwrap();
        self.taken += self.done.recv().unwrap();
        true
    }
    fn wait(&mut self) {}
    fn gram(&mut self) -> Option<Offload> {
        let (offload, server) = offload_pair();
        self.tasks.send(CoarseWork::Blocks(server)).unwrap();
        self.offloads += 1;
        Some(offload)
    }
}

/// The bench frame (`common::bench_frame`), its start, and the detector's box on it.
fn bench_frame_in_box(
    m: &facetrack::model::FaceModel,
) -> (
    Vec<u8>,
    facetrack::model::FaceParams,
    facetrack::fit::detect::FaceBox,
) {
    let (rgb, start) = common::bench_frame(m);
    let face_box = Detector::new(DetectorConfig::default())
        .unwrap()
        .best(&rgb, 640, 480)
        .unwrap()
        .expect("a face in the bench frame");
    (rgb, start, face_box)
}

/// The coarsest level's jobs of a fit from a box (scoring the 45 start rotations, fitting the
/// six kept starts) run on a second `ImageFitter` on another thread, and the finer fits' normal
/// equations are summed there: the fit is the same to the bit as one fitter's alone.
#[test]
fn coarse_jobs_on_another_thread_give_the_same_fit_to_the_bit() {
    let m = model::embedded().unwrap();
    let (rgb, _, face_box) = bench_frame_in_box(&m);
    let cam = Camera::new(640, 480, None);
    let db = Database::embedded(&m).unwrap();
    let make = || ImageFitter::new(&m, &cam, ImageFitConfig::default(), db.clone()).unwrap();
    let alone = make().fit_box(&m, &rgb, face_box).unwrap().unwrap();
    let (tasks, task_rx) = sync_channel::<CoarseWork>(1);
    let (done_tx, done) = sync_channel::<usize>(1);
    let (shared, taken, offloads) = std::thread::scope(|sc| {
        sc.spawn(|| {
            let mut f = make();
            for work in task_rx {
                let task = match work {
                    CoarseWork::Task(task) => task,
                    CoarseWork::Blocks(server) => {
                        BLOCKS.fetch_add(server.serve(), std::sync::atomic::Ordering::Relaxed);
                        continue;
                    }
                };
                f.set_image(task.image());
                let n = f.take_jobs(&m, &task);
                drop(task);
                done_tx.send(n).unwrap();
            }
        });
        let mut helper = WholeTaskHelper {
            tasks,
            done,
            taken: 0,
            offloads: 0,
        };
        let fit = make()
            .fit_box_with(&m, &rgb, face_box, Some(&mut helper))
            .unwrap()
            .unwrap();
        (fit, helper.taken, helper.offloads) // dropping the helper ends the worker
    });
    assert_eq!(taken, 45 + 6, "jobs the other thread ran");
    assert_eq!(
        offloads, 1,
        "sums of the finer fits handed to the other thread"
    );
    let blocks = BLOCKS.load(std::sync::atomic::Ordering::Relaxed);
    assert!(
        blocks > 100,
        "{blocks} blocks of the finer fits' sums added on the other thread"
    );
    assert_eq!(shared.fit.params, alone.fit.params);
    assert_eq!(
        (shared.fit.residual.to_bits(), shared.fit.iterations),
        (alone.fit.residual.to_bits(), alone.fit.iterations)
    );
    assert_eq!(shared.confidence.to_bits(), alone.confidence.to_bits());
}

/// The live acquisition (the acquisition stage's: fewer steps once shape and appearance are
/// free, [`TrackConfig::live_acquire_iterations`]) acquires the bench frame as the offline one
/// does, in fewer steps.
#[test]
fn the_live_acquisition_takes_fewer_steps_and_lands_where_the_offline_one_does() {
    use facetrack::pipeline::TrackConfig;
    use facetrack::pipeline::acquire::{Acquirer, Where};
    let m = model::embedded().unwrap();
    let (rgb, start, face_box) = bench_frame_in_box(&m);
    let cam = Camera::new(640, 480, None);
    let db = Database::embedded(&m).unwrap();
    let cfg = TrackConfig::default();
    let acquire = |at| {
        Acquirer::new(&m, &cam, &cfg, db.clone(), at)
            .unwrap()
            .acquire(&m, 0, &rgb, face_box)
            .unwrap()
            .expect("acquired")
    };
    let (offline, live) = (acquire(Where::Offline), acquire(Where::Live));
    // The bench frame's start is 2 degrees from the truth.
    let off = |a: &facetrack::pipeline::acquire::Acquired| {
        facetrack::model::rotation_angle_deg(a.params.pose.rotation, start.pose.rotation)
    };
    println!(
        "offline: {} steps, {:.2} deg from the start, confidence {:.2}; live: {} steps, {:.2} deg, {:.2}",
        offline.iterations,
        off(&offline),
        offline.confidence,
        live.iterations,
        off(&live),
        live.confidence
    );
    for a in [&offline, &live] {
        assert!(a.confidence >= cfg.acquire_confidence && off(a) < 5.0);
    }
    assert!(live.iterations < offline.iterations);
    let mut bad = cfg.clone();
    bad.live_acquire_iterations[1] = 0;
    let e = bad.validate().unwrap_err().to_string();
    assert!(e.contains("live_acquire_iterations[1]"), "{e}");
}

/// A fit whose Gram blocks go to a thread that quits after a few of them: the fitter makes its
/// linearisation again on its own and ends where the fit without any offload does, to the bit.
#[test]
fn a_fit_whose_block_server_quits_gives_the_fit_without_one() {
    use facetrack::fit::gram::{BlockMsg, BlockReply};
    use facetrack::fit::solve::{FitOptions, Fitter};
    let m = model::embedded().unwrap();
    let (rgb, start) = common::bench_frame(&m);
    let cam = Camera::new(640, 480, None);
    let set = ParamSet {
        identity: 20,
        texture: 10,
        ..ParamSet::tracking()
    };
    let opts = FitOptions {
        max_iterations: 4,
        ..FitOptions::default()
    };
    let fit = |f: &mut Fitter| {
        let grid = f
            .grid_for(&m, &cam, &start, opts.samples, 0.15)
            .unwrap()
            .expect("face on screen");
        f.fit(&m, &cam, &rgb, &start, &set, &grid, &opts).unwrap()
    };
    let alone = fit(&mut Fitter::new(&m, &cam));
    // A server that takes the sum's start and five blocks, answers them, and goes.
    let (to, rx) = crossbeam_channel::bounded::<BlockMsg>(4);
    let (tx, from) = crossbeam_channel::bounded::<BlockReply>(4);
    let quitter = std::thread::spawn(move || {
        let mut blocks = 0;
        for msg in &rx {
            if let BlockMsg::Block { rows, weighted, .. } = msg {
                tx.send(BlockReply::Spare { rows, weighted }).unwrap();
                blocks += 1;
                if blocks == 5 {
                    return blocks;
                }
            }
        }
        blocks
    });
    let mut f = Fitter::new(&m, &cam);
    f.set_gram_offload(Some(Offload { to, from }));
    let left = fit(&mut f);
    assert_eq!(
        quitter.join().unwrap(),
        5,
        "blocks the server took before it quit"
    );
    assert!(alone.iterations > 0);
    assert_eq!(left.params, alone.params);
    assert_eq!(
        (left.energy.to_bits(), left.iterations),
        (alone.energy.to_bits(), alone.iterations)
    );
}

/// A real photo (a London neutral photo held out of the texture model), through the command: the
/// 18 landmarks of the London set's README land within 8 % of the eye-corner distance of the template points.
#[test]
#[ignore = "needs ../shared"]
fn fit_a_real_photo() {
    let id = "173";
    let jpg = common::shared_file(&format!("faces-london/neutral/{id}.jpg"));
    let pts = facetrack::builder::london::read_points(&common::shared_file(&format!(
        "faces-london/neutral/{id}.pts"
    )))
    .unwrap();
    let out = facetrack(&["fit", jpg.to_str().unwrap(), "--json", "--focal-px", "1350"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rec: FrameRecord = serde_json::from_slice(&out.stdout).unwrap();
    let lm = rec.landmarks68_px.unwrap();
    let eye = (pts[18] - pts[27]).length();
    let nme = facetrack::builder::london::FRL_TO_IBUG
        .iter()
        .map(|&(frl, ibug)| (Vec2::from(lm[ibug]) - pts[frl]).length())
        .sum::<f32>()
        / 18.0
        / eye;
    println!("London {id}: NME {:.2} %", 100.0 * nme);
    assert!(nme < 0.08, "NME {nme}");
}

/// A flat grey 320x240 image, a fitter for it and the 800-sample grid over `p`'s render: the
/// prior tests compare normal equations at one state and image, so the data terms cancel.
fn grey_frame(
    m: &model::FaceModel,
    cam: &Camera,
    p: &FaceParams,
) -> (
    Vec<u8>,
    facetrack::fit::solve::Fitter,
    facetrack::fit::solve::Grid,
) {
    let image = vec![128u8; 320 * 240 * 3];
    let mut fitter = facetrack::fit::solve::Fitter::new(m, cam);
    let grid = fitter
        .grid_for(m, cam, p, 800, 0.1)
        .unwrap()
        .expect("the face is on screen");
    (image, fitter, grid)
}

#[test]
fn the_linear_expression_pull_adds_its_energy_and_its_gradient() {
    // `FitOptions::expression_linear`: E gains `lambda * sum w / prior_pixels` over the free
    // (non-lid) expressions, and the halved gradient `lambda / (2 prior_pixels)` on each of
    // them, nothing elsewhere. Both normal equations are made at the same state and image,
    // so the data terms cancel in the differences.
    use facetrack::fit::params::Layout;
    use facetrack::fit::solve::FitOptions;
    let m = model::embedded().unwrap();
    let cam = Camera::new(320, 240, None);
    let mut p = FaceParams::neutral(m.identity.len(), m.expression.len(), 0, 50.0);
    let mut rng = Rng::new(5);
    for w in p.expression.iter_mut() {
        *w = 0.3 * rng.uniform();
    }
    let (image, mut fitter, grid) = grey_frame(&m, &cam, &p);
    let set = ParamSet::tracking();
    let layout = Layout::new(&m, &set);
    let base = FitOptions::default();
    let linear = FitOptions {
        expression_linear: 3.0,
        ..base.clone()
    };
    let (e0, _, g0) = fitter
        .normal_equations(&m, &cam, &image, &p, &set, &grid, &base)
        .unwrap();
    let g0 = g0.to_vec();
    let (e1, _, g1) = fitter
        .normal_equations(&m, &cam, &image, &p, &set, &grid, &linear)
        .unwrap();
    let free: Vec<usize> = (0..p.expression.len())
        .filter(|&k| !layout.is_lid(k))
        .collect();
    let sum: f32 = free.iter().map(|&k| p.expression[k]).sum();
    let want = 3.0 * sum / base.prior_pixels;
    assert!(
        ((e1 - e0) - want).abs() < 1e-4 * want.max(1.0),
        "energy gained {}, expected {want}",
        e1 - e0
    );
    let step = 0.5 * 3.0 / base.prior_pixels as f64;
    for (i, (a, b)) in g1.iter().zip(&g0).enumerate() {
        let is_free =
            layout.expression.contains(&i) && free.contains(&(i - layout.expression.start));
        let want = if is_free { step } else { 0.0 };
        assert!(
            ((a - b) - want).abs() < 1e-9,
            "gradient {i} moved by {}, expected {want}",
            a - b
        );
    }
}

#[test]
fn a_scaled_expression_pull_changes_that_expression_alone() {
    // `FitOptions::expression_scale` `(j, s)`: E gains `prior (s - 1) w_j^2 / prior_pixels`, and
    // the halved gradient `prior (s - 1) w_j / prior_pixels` on w_j alone, and H's diagonal
    // entry of w_j `prior (s - 1) / prior_pixels`; nothing else moves.
    use facetrack::fit::params::Layout;
    use facetrack::fit::solve::FitOptions;
    let m = model::embedded().unwrap();
    let j = m
        .expression_names
        .iter()
        .position(|n| n == "jawOpen")
        .expect("the model has jawOpen");
    let cam = Camera::new(320, 240, None);
    let mut p = FaceParams::neutral(m.identity.len(), m.expression.len(), 0, 50.0);
    p.expression[j] = 0.6;
    let (image, mut fitter, grid) = grey_frame(&m, &cam, &p);
    let set = ParamSet::tracking();
    let layout = Layout::new(&m, &set);
    let base = FitOptions {
        expression_prior: 20.0,
        ..FitOptions::default()
    };
    let scaled = FitOptions {
        expression_scale: Some((j, 0.5)),
        ..base.clone()
    };
    let (e0, h0, g0) = fitter
        .normal_equations(&m, &cam, &image, &p, &set, &grid, &base)
        .unwrap();
    let (h0, g0) = (h0.to_vec(), g0.to_vec());
    let (e1, h1, g1) = fitter
        .normal_equations(&m, &cam, &image, &p, &set, &grid, &scaled)
        .unwrap();
    let k = 20.0 * (0.5 - 1.0) / base.prior_pixels;
    let want = k * 0.6 * 0.6;
    assert!(
        ((e1 - e0) - want).abs() < 1e-5,
        "energy moved by {}, expected {want}",
        e1 - e0
    );
    let col = layout.expression.start + j;
    let n = layout.n;
    for i in 0..n {
        let want = if i == col { k as f64 * 0.6 } else { 0.0 };
        assert!(
            ((g1[i] - g0[i]) - want).abs() < 1e-6,
            "gradient {i} moved by {}, expected {want}",
            g1[i] - g0[i]
        );
        let want = if i == col { k as f64 } else { 0.0 };
        assert!(
            ((h1[i * n + i] - h0[i * n + i]) - want).abs() < 1e-6,
            "H[{i}, {i}] moved by {}, expected {want}",
            h1[i * n + i] - h0[i * n + i]
        );
    }
}

/// A part of the mesh (`MeshPart::choose`: the triangles near a window over the eyes, with
/// their neighbours) renders that window exactly as the whole mesh does, colour and depth, on a
/// turned head whose nose comes near the far eye; and it is well under the whole mesh.
#[test]
fn a_part_of_the_mesh_renders_its_window_as_the_whole_mesh() {
    let m = model::embedded().unwrap();
    let cam = Camera::new(640, 480, None);
    let mut p = m.neutral_params(50.0);
    p.pose = Pose::from_euler(
        model::Euler {
            yaw: 35.0,
            pitch: -10.0,
            roll: 5.0,
        },
        Vec3::new(1.0, -1.0, 48.0),
    );
    p.gaze_deg = [[8.0, -5.0], [8.0, -5.0]];
    let mut shape = Vec::new();
    m.shape_of(&p, &mut shape);
    let projected: Vec<Vec2> = shape
        .iter()
        .map(|&v| cam.project(p.pose.apply(v)))
        .collect();
    let eyes: Vec<Vec2> = m.landmarks[36..48]
        .iter()
        .map(|l| cam.project(p.pose.apply(m.surface_point(l, &shape))))
        .collect();
    let lo = eyes.iter().fold(Vec2::MAX, |a, &b| a.min(b)) - Vec2::splat(10.0);
    let hi = eyes.iter().fold(Vec2::MIN, |a, &b| a.max(b)) + Vec2::splat(10.0);
    let (x0, y0) = (lo.x as u32, lo.y as u32);
    let (w, h) = ((hi.x - lo.x) as u32, (hi.y - lo.y) as u32);
    let win = cam.window(x0, y0, 1, w, h);
    let mut part = MeshPart::default();
    part.reserve(&m);
    part.choose(&m, |t| {
        let q = t.map(|v| projected[usize::from(v)]);
        let (a, b) = (q[0].min(q[1]).min(q[2]), q[0].max(q[1]).max(q[2]));
        a.x <= hi.x && b.x >= lo.x && a.y <= hi.y && b.y >= lo.y
    });
    assert!(
        !part.is_empty() && part.len() < m.triangles.len() * 3 / 4,
        "{} of {} triangles",
        part.len(),
        m.triangles.len()
    );
    let mut fitter = Fitter::new(&m, &win);
    let whole = fitter.render_full(&m, &win, &p).unwrap().clone();
    let some = fitter.render_full_part(&m, &win, &p, &part).unwrap();
    let mut covered = 0;
    for i in 0..whole.len() {
        let hit = whole.tri_id[i] != NO_TRIANGLE;
        assert_eq!(hit, some.tri_id[i] != NO_TRIANGLE, "coverage of pixel {i}");
        if hit {
            covered += 1;
            assert_eq!(whole.color[i], some.color[i], "colour of pixel {i}");
            assert_eq!(whole.depth[i], some.depth[i], "depth of pixel {i}");
        }
    }
    assert!(
        covered > whole.len() / 2,
        "{covered} of {} covered",
        whole.len()
    );
}

/// What the gaze search's tests share: a pose clip whose gaze moves up to 15-20 degrees, its
/// camera, a fitter and a search.
struct GazeClip {
    m: model::FaceModel,
    cfg: SynthConfig,
    cam: Camera,
    fitter: facetrack::fit::solve::Fitter,
    search: facetrack::fit::gaze::GazeSearch,
    opts: facetrack::fit::solve::FitOptions,
}

fn gaze_clip() -> GazeClip {
    let m = model::embedded().unwrap();
    let cfg = SynthConfig {
        preset: Preset::Pose,
        frames: 90,
        seed: 313,
        width: 640,
        height: 480,
        focal_px: 640.0,
        noise: 0.0,
        jpeg_quality: 90,
    };
    let cam = Camera::new(cfg.width, cfg.height, Some(cfg.focal_px));
    GazeClip {
        fitter: facetrack::fit::solve::Fitter::new(&m, &cam),
        search: facetrack::fit::gaze::GazeSearch::new(),
        opts: facetrack::fit::solve::FitOptions::default(),
        m,
        cfg,
        cam,
    }
}

/// Calls `f` on the frames of the gaze clip that its tests score (every 6th, |yaw| <= 30 deg),
/// with each frame's truth.
fn for_gaze_frames(m: &model::FaceModel, cfg: &SynthConfig, mut f: impl FnMut(&[u8], &FaceParams)) {
    generate(m, cfg, |rgb, rec| {
        if let Some(truth) = rec.params(m)
            && rec.frame % 6 == 0
            && truth.pose.euler().yaw.abs() <= 30.0
        {
            f(rgb, &truth);
        }
        Ok(())
    })
    .unwrap();
}

/// The larger of the first eye's yaw and pitch errors against `truth`, degrees.
fn gaze_err(p: &FaceParams, truth: &FaceParams) -> f32 {
    (0..2)
        .map(|a| (p.gaze_deg[0][a] - truth.gaze_deg[0][a]).abs())
        .fold(0.0f32, f32::max)
}

/// The gaze search, started at 0 with the rest of the state at the truth, reads the gaze from
/// the eyes (frames of a pose clip whose gaze moves up to 15-20 degrees); the window's cost
/// never rises, so started at the truth it stays there.
#[test]
fn the_gaze_search_reads_the_gaze_from_the_eyes() {
    let GazeClip {
        m,
        cfg,
        cam,
        mut fitter,
        mut search,
        opts,
    } = gaze_clip();
    let (mut from_zero, mut from_truth, mut truth_size) = (Vec::new(), Vec::new(), Vec::new());
    for_gaze_frames(&m, &cfg, |rgb, truth| {
        let err = |p: &FaceParams| gaze_err(p, truth);
        let mut p = truth.clone();
        p.gaze_deg = [[0.0; 2]; 2];
        m.set_lids_from_gaze(&p.gaze_deg, &mut p.expression);
        truth_size.push(err(&p));
        search
            .run(&mut fitter, &m, &cam, rgb, &mut p, &opts)
            .unwrap();
        from_zero.push(err(&p));
        let mut p = truth.clone();
        search
            .run(&mut fitter, &m, &cam, rgb, &mut p, &opts)
            .unwrap();
        from_truth.push(err(&p));
    });
    let (size, _, _) = common::stats(&mut truth_size);
    let (zero, _, zero_max) = common::stats(&mut from_zero);
    let (_, _, truth_max) = common::stats(&mut from_truth);
    println!(
        "{} frames: gaze error from 0: median {zero:.2} max {zero_max:.2} deg (start: median \
         {size:.2}); from the truth: max {truth_max:.2}",
        from_zero.len()
    );
    assert!(from_zero.len() >= 8, "too few frames: {}", from_zero.len());
    assert!(size > 4.0, "the clip's gaze is too small to test: {size}");
    // A wrong-sized image is an error, not a panic.
    let mut p = FaceParams::neutral(0, 0, 0, 50.0);
    let err = search
        .run(&mut fitter, &m, &cam, &[0u8; 12], &mut p, &opts)
        .unwrap_err();
    assert!(err.to_string().contains("expected 921600"), "{err}");
    assert!(zero < 1.5, "median gaze error from 0: {zero} deg");
    assert!(
        truth_max < 1.5,
        "moved away from the truth by {truth_max} deg"
    );
}

/// The tracker's local gaze step ([`GazeSearch::step`]), each frame of a pose clip started at
/// the truth but for a gaze off by 5 degrees in yaw and pitch: three steps (three frames'
/// worth) bring it within 1.5 degrees, and started at the truth it stays within one degree.
#[test]
fn the_gaze_step_walks_to_the_eyes_gaze_and_stays_there() {
    let GazeClip {
        m,
        cfg,
        cam,
        mut fitter,
        mut search,
        opts,
    } = gaze_clip();
    let step = facetrack::pipeline::GAZE_STEP_DEG;
    let (mut walked, mut stayed, mut start) = (Vec::new(), Vec::new(), Vec::new());
    for_gaze_frames(&m, &cfg, |rgb, truth| {
        let err = |p: &FaceParams| gaze_err(p, truth);
        let mut p = truth.clone();
        p.gaze_deg = truth.gaze_deg.map(|g| [g[0] + 5.0, g[1] - 5.0]);
        m.set_lids_from_gaze(&p.gaze_deg, &mut p.expression);
        start.push(err(&p));
        for _ in 0..3 {
            search
                .step(&mut fitter, &m, &cam, rgb, &mut p, &opts, step, 0.0)
                .unwrap();
        }
        walked.push(err(&p));
        let mut p = truth.clone();
        search
            .step(&mut fitter, &m, &cam, rgb, &mut p, &opts, step, 0.0)
            .unwrap();
        stayed.push(err(&p));
    });
    let (size, _, _) = common::stats(&mut start);
    let (walk, _, walk_max) = common::stats(&mut walked);
    let (_, _, stay_max) = common::stats(&mut stayed);
    println!(
        "{} frames: gaze error after three steps from {size:.1} deg off: median {walk:.2}, max \
         {walk_max:.2}; a step from the truth: max {stay_max:.2}",
        walked.len()
    );
    assert!(walked.len() >= 8, "too few frames: {}", walked.len());
    assert!(
        walk < 1.5,
        "median gaze error after three steps: {walk} deg"
    );
    assert!(
        stay_max < 1.0,
        "moved away from the truth by {stay_max} deg"
    );
    // A wrong-sized image is an error, not a panic.
    let mut p = FaceParams::neutral(0, 0, 0, 50.0);
    let err = search
        .step(&mut fitter, &m, &cam, &[0u8; 12], &mut p, &opts, step, 0.0)
        .unwrap_err();
    assert!(err.to_string().contains("expected 921600"), "{err}");
}

/// On real frames (`../shared/recordings/single_face`), where the fitted irises sit in their eyes
/// against where MediaPipe's refined iris centres (mesh points 468 and 473) sit in MediaPipe's
/// (a reference, not the truth), through `fit`'s path (the front-end's points, then the
/// single-image fit). A guard that the search does not make real eyes worse: measured, the
/// height came out closer with it (median 0.43 against 0.68 px) and across about the same (0.63
/// against 0.67 px: this clip's gaze stays near the camera, where the fit without the search
/// also stays). The test asks for the height no more than 0.25 px worse and the median across
/// within 2.5 px (a twelfth of the eye). (From the cascade's box, the ablation, the height is
/// 1.34 px with the search against 0.71 without.)
#[test]
#[ignore = "needs ../shared"]
fn the_gaze_search_against_mediapipes_irises_on_a_real_clip() {
    use facetrack::capture::{self, Frame};
    use facetrack::model::Material;
    let clip = common::shared_file("recordings/single_face.mjpeg.avi");
    let mp: Vec<serde_json::Value> = std::fs::read_to_string(common::shared_file(
        "recordings/mediapipe/single_face.mediapipe.jsonl",
    ))
    .unwrap()
    .lines()
    .map(|l| serde_json::from_str(l).unwrap())
    .collect();
    let m = model::embedded().unwrap();
    let db = Database::embedded(&m).unwrap();
    let mut src = capture::open(clip.to_str().unwrap()).unwrap();
    let (w, h) = (src.info().width, src.info().height);
    let cam = Camera::new(w, h, None);
    let fitter = |gaze_search| {
        PhotoFitter::new(
            &m,
            &cam,
            ImageFitConfig {
                gaze_search,
                ..ImageFitConfig::default()
            },
            db.clone(),
        )
        .unwrap()
    };
    let (mut with, mut without) = (fitter(true), fitter(false));
    // The iris vertices of each eyeball (the subject's left first).
    let iris: Vec<Vec<usize>> = m
        .eyes
        .iter()
        .map(|e| {
            let range = e.first as usize..(e.first + e.count) as usize;
            let mut v: Vec<usize> = m
                .triangles
                .iter()
                .zip(&m.tri_material)
                .filter(|(_, mat)| **mat == Material::Iris)
                .flat_map(|(t, _)| t.map(usize::from))
                .filter(|i| range.contains(i))
                .collect();
            v.sort();
            v.dedup();
            v
        })
        .collect();
    assert!(iris.iter().all(|v| !v.is_empty()), "no iris vertices");
    let mut shape = Vec::new();
    // Per eye: the iris centre's offset from the midpoint of the eye's corners (iBUG 36/39 and
    // 42/45), ours against MediaPipe's, so that where the head and the eyes are placed drops
    // out and what is left is where each iris sits in its eye; then the mean of the two eyes'
    // differences, so that a difference in where the two meshes put the corners (the same
    // amount inward on both sides: about 4 px here, with or without the search) drops out too.
    let mut error = |p: &FaceParams, mp: &serde_json::Value| -> Vec2 {
        m.shape_of(p, &mut shape);
        let px = |v: Vec3| cam.project(p.pose.apply(v));
        let mp_pt = |key: &str, k: usize| {
            let q = &mp[key][k];
            Vec2::new(q[0].as_f64().unwrap() as f32, q[1].as_f64().unwrap() as f32)
        };
        let ours_lm = |k: usize| px(m.surface_point(&m.landmarks[k], &shape));
        let corners = [(36, 39), (42, 45)];
        let mp_iris = [468, 473].map(|k| mp_pt("landmarks478_px", k));
        iris.iter()
            .map(|v| {
                let c = px(v.iter().map(|&i| shape[i]).sum::<Vec3>() / v.len() as f32);
                let (a, b) = *corners
                    .iter()
                    .min_by(|x, y| {
                        let d = |c2: &(usize, usize)| {
                            ((ours_lm(c2.0) + ours_lm(c2.1)) * 0.5 - c).length()
                        };
                        d(x).total_cmp(&d(y))
                    })
                    .unwrap();
                let ours = c - (ours_lm(a) + ours_lm(b)) * 0.5;
                let mid = (mp_pt("landmarks68_px", a) + mp_pt("landmarks68_px", b)) * 0.5;
                let r = mp_iris
                    .iter()
                    .min_by(|x, y| (**x - mid).length().total_cmp(&(**y - mid).length()))
                    .unwrap();
                ours - (*r - mid)
            })
            .sum::<Vec2>()
            / 2.0
    };
    let mut frame = Frame::empty();
    let (mut e_with, mut e_without): (Vec<Vec2>, Vec<Vec2>) = (Vec::new(), Vec::new());
    while src.read(&mut frame).unwrap() {
        let i = frame.seq as usize;
        if i % 8 != 4 || !mp[i]["found"].as_bool().unwrap_or(false) {
            continue;
        }
        let (Some(a), Some(b)) = (
            with.fit(&m, &frame.rgb).unwrap(),
            without.fit(&m, &frame.rgb).unwrap(),
        ) else {
            panic!("frame {i}: no face fitted");
        };
        let (ea, eb) = (error(&a.fit.params, &mp[i]), error(&b.fit.params, &mp[i]));
        e_with.push(ea.abs());
        e_without.push(eb.abs());
    }
    let n = e_with.len();
    assert!(n >= 8, "{n} frames");
    let median = |v: &[Vec2], axis: usize| {
        let mut a: Vec<f32> = v.iter().map(|d| d[axis]).collect();
        common::stats(&mut a)
    };
    let (across, _, across_max) = median(&e_with, 0);
    let (across_off, _, across_off_max) = median(&e_without, 0);
    let (down, _, _) = median(&e_with, 1);
    let (down_off, _, _) = median(&e_without, 1);
    println!(
        "single_face, {n} frames: iris offset in the eye against MediaPipe's, median across \
         {across:.2} px (max {across_max:.2}) with the gaze search, {across_off:.2} px (max \
         {across_off_max:.2}) without; down {down:.2} px with, {down_off:.2} px without"
    );
    assert!(
        down < down_off + 0.25,
        "height: {down} px with the search, {down_off} without"
    );
    assert!(across < 2.5, "across: {across} px with the search");
}

/// A residual outside its documented range is no fit: NaN, infinite, negative or beyond 1 (the
/// acquisition records that once reported 354 to 76,810).
#[test]
fn degenerate_residuals_are_not_valid() {
    use facetrack::fit::image::{MAX_RESIDUAL, valid_residual};
    for bad in [f32::NAN, f32::INFINITY, -1e-3, 1.0001, 354.0, 76_810.0] {
        assert!(!valid_residual(bad), "{bad}");
    }
    for good in [0.0, 0.002, 0.025, MAX_RESIDUAL] {
        assert!(valid_residual(good), "{good}");
    }
}

/// Frame `k` of the shipped clip `synth_{clip}` as RGB8, and its ground truth record.
fn clip_frame(clip: &str, k: usize) -> (u32, u32, Vec<u8>, FrameRecord) {
    let avi = common::recording(&format!("synth_{clip}.mjpeg.avi"));
    let gt = common::recording(&format!("synth_{clip}.gt.jsonl"));
    let mut reader = facetrack::capture::avi::AviReader::open(std::path::Path::new(&avi)).unwrap();
    let (mut jpeg, mut rgb) = (Vec::new(), Vec::new());
    reader.read_frame(k, &mut jpeg).unwrap();
    let (w, h) = facetrack::capture::avi::decode_jpeg_rgb8(&jpeg, &mut rgb).unwrap();
    let truth: FrameRecord =
        serde_json::from_str(std::fs::read_to_string(gt).unwrap().lines().nth(k).unwrap()).unwrap();
    assert_eq!(truth.frame, k as u64);
    (w, h, rgb, truth)
}

/// BT.601 luma of RGB8 pixels.
fn luma(rgb: &[u8]) -> Vec<u8> {
    rgb.chunks_exact(3)
        .map(|p| ((299 * p[0] as u32 + 587 * p[1] as u32 + 114 * p[2] as u32 + 500) / 1000) as u8)
        .collect()
}

/// Writes 8-bit grey pixels as a binary PGM (P5), the classic test photos' PNM flavour.
fn write_pgm(path: &std::path::Path, grey: &[u8], w: u32, h: u32) {
    use image::ImageEncoder;
    use image::codecs::pnm::{PnmEncoder, PnmSubtype, SampleEncoding};
    PnmEncoder::new(std::fs::File::create(path).unwrap())
        .with_subtype(PnmSubtype::Graymap(SampleEncoding::Binary))
        .write_image(grey, w, h, image::ExtendedColorType::L8)
        .unwrap();
    assert_eq!(&std::fs::read(path).unwrap()[..2], b"P5");
}

/// Runs `facetrack fit FILE --json`, which must find a face; returns the record.
fn fit_file(path: &std::path::Path, extra: &[&str]) -> FrameRecord {
    let mut args = vec!["fit", path.to_str().unwrap(), "--json"];
    args.extend(extra);
    let out = facetrack(&args);
    assert!(
        out.status.success(),
        "{}: exit {:?}: {}",
        path.display(),
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON record")
}

/// Mean distance of the visible points 17-67 of `rec` from `truth`'s, px.
fn landmark_error_px(rec: &FrameRecord, truth: &FrameRecord) -> f32 {
    let (a, b) = (
        rec.landmarks68_px.as_ref().expect("landmarks"),
        truth.landmarks68_px.as_ref().unwrap(),
    );
    let vis = truth.landmarks68_visible.as_ref().unwrap();
    let errs: Vec<f32> = (17..68)
        .filter(|&k| vis[k])
        .map(|k| (Vec2::from(a[k]) - Vec2::from(b[k])).length())
        .collect();
    errs.iter().sum::<f32>() / errs.len() as f32
}

/// Mean distance of the visible points 17-67 of the model in state `p`, projected through
/// `cam`, from `truth`'s, px.
fn fitted_landmark_error_px(
    m: &model::FaceModel,
    cam: &Camera,
    p: &FaceParams,
    truth: &FrameRecord,
) -> f32 {
    let mut shape = Vec::new();
    m.shape_of(p, &mut shape);
    let truth_lm = truth.landmarks68_px.as_ref().unwrap();
    let vis = truth.landmarks68_visible.as_ref().unwrap();
    let errs: Vec<f32> = (17..68)
        .filter(|&i| vis[i])
        .map(|i| {
            let x = cam.project(p.pose.apply(m.surface_point(&m.landmarks[i], &shape)));
            (x - Vec2::from(truth_lm[i])).length()
        })
        .collect();
    errs.iter().sum::<f32>() / errs.len() as f32
}

/// `fit` reads PNM, BMP, TIFF and WebP as well as PNG and JPEG, and grey, 16-bit and alpha
/// pictures, converting them to RGB8. Made here from frame 0 of the shipped pose clip: a 16-bit
/// RGB PNG, an RGB BMP, an RGBA TIFF (alpha 50 %, dropped), a lossless WebP and a grey binary
/// PGM (P5). Each colour one is the frame's pixels exactly, and its fit must put points 17-67
/// within 3 px (mean) of the ground truth, as the JPEG frame's does
/// (`fit_a_shipped_frame_and_report_the_schema`). The grey one must be read and its face found
/// at the right size; its accuracy is `fit_on_grey_pictures_is_about_as_accurate_as_on_colour`'s.
#[test]
fn fit_reads_every_supported_image_format() {
    use image::{ExtendedColorType, ImageFormat};
    let (w, h, rgb, truth) = clip_frame("pose_s7001", 0);
    let dir = tmp("formats");
    std::fs::create_dir_all(&dir).unwrap();
    let file = |name: &str| dir.join(name);
    let save = |name: &str, px: &[u8], color: ExtendedColorType, format: ImageFormat| {
        image::save_buffer_with_format(file(name), px, w, h, color, format).unwrap();
    };
    let rgb16: Vec<u8> = rgb
        .iter()
        .flat_map(|&v| (v as u16 * 257).to_ne_bytes())
        .collect();
    save(
        "deep.png",
        &rgb16,
        ExtendedColorType::Rgb16,
        ImageFormat::Png,
    );
    save("frame.bmp", &rgb, ExtendedColorType::Rgb8, ImageFormat::Bmp);
    let rgba: Vec<u8> = rgb
        .chunks_exact(3)
        .flat_map(|p| [p[0], p[1], p[2], 128])
        .collect();
    save(
        "alpha.tiff",
        &rgba,
        ExtendedColorType::Rgba8,
        ImageFormat::Tiff,
    );
    save(
        "frame.webp",
        &rgb,
        ExtendedColorType::Rgb8,
        ImageFormat::WebP,
    );
    for name in ["deep.png", "frame.bmp", "alpha.tiff", "frame.webp"] {
        let rec = fit_file(&file(name), &[]);
        assert_eq!((rec.camera.width, rec.camera.height), (w, h), "{name}");
        let lm = landmark_error_px(&rec, &truth);
        let rot = rec.pose.unwrap().angle_to(&truth.pose.unwrap());
        println!("{name}: landmark error {lm:.2} px, rotation error {rot:.2} deg");
        assert!(lm < 3.0, "{name}: landmark error {lm} px");
    }
    write_pgm(&file("grey.pnm"), &luma(&rgb), w, h);
    let rec = fit_file(&file("grey.pnm"), &[]);
    assert_eq!((rec.camera.width, rec.camera.height), (w, h));
    assert_eq!(rec.landmarks68_px.as_ref().map(Vec::len), Some(68));
    println!(
        "grey.pnm: face found, landmark error {:.2} px",
        landmark_error_px(&rec, &truth)
    );
    // `fit` of file `name` (holding `bytes`) fails with exit code 1, saying "<path>: <what>".
    let refused = |name: &str, bytes: &[u8], what: &str| {
        std::fs::write(file(name), bytes).unwrap();
        let out = facetrack(&["fit", file(name).to_str().unwrap()]);
        assert_eq!(out.status.code(), Some(1));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(&format!("{}: {what}", file(name).display())),
            "{err}"
        );
    };
    // Not an image at all: naming the file and the formats read.
    refused(
        "x.pnm",
        b"not a picture",
        "not a supported image (expected PNG, JPEG, PNM, BMP, TIFF or WebP)",
    );
    // A PNM cut short: damaged, named with its format.
    let cut = std::fs::read(file("grey.pnm")).unwrap();
    refused(
        "cut.pgm",
        &cut[..cut.len() / 2],
        "damaged or unreadable PNM image",
    );
    // A JPEG cut short decodes without an error (the decoder greys the rest): refused all the
    // same, as damaged, rather than fitted on half a picture.
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
        .encode(&rgb, w, h, image::ExtendedColorType::Rgb8)
        .unwrap();
    refused(
        "cut.jpg",
        &jpeg[..jpeg.len() * 3 / 4],
        "damaged JPEG image: JPEG data cut short",
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// Grey pictures (PGM) of frames 0, 15 and 29 of each shipped clip: every fit within 3 px
/// (mean, points 17-67) of the ground truth. The colour frames' fits are all within 1.2 px.
#[test]
fn fit_on_grey_pictures_is_about_as_accurate_as_on_colour() {
    let dir = tmp("grey");
    std::fs::create_dir_all(&dir).unwrap();
    let mut off = Vec::new();
    for clip in ["easy_s7002", "pose_s7001", "still_s7003", "hard_s7004"] {
        for k in [0, 15, 29] {
            let (w, h, rgb, truth) = clip_frame(clip, k);
            let path = dir.join(format!("{clip}_{k}.pgm"));
            write_pgm(&path, &luma(&rgb), w, h);
            let lm = landmark_error_px(&fit_file(&path, &[]), &truth);
            println!("{clip} frame {k}, grey: landmark error {lm:.2} px");
            if lm >= 3.0 {
                off.push(format!("{clip} frame {k}: {lm:.1} px"));
            }
        }
    }
    std::fs::remove_dir_all(&dir).ok();
    assert!(off.is_empty(), "beyond 3 px: {off:?}");
}

/// The 20 London people held out of the texture model, each neutral photo turned grey and
/// scaled to `width` px wide, fitted through `fit` (focal length twice the width, as `eval
/// london`): per person, the id and the NME of the 18 README landmarks over the eye-corner
/// distance, or None when no face was found.
fn grey_london_fits(test: &str, width: u32) -> Vec<(String, Option<f32>)> {
    london_fits(test, width, true)
}

/// [`grey_london_fits`], the photos in colour unless `grey`.
fn london_fits(test: &str, width: u32, grey: bool) -> Vec<(String, Option<f32>)> {
    let faces = common::shared_file("faces-london");
    let people = facetrack::builder::london::people(&faces).unwrap();
    let held = &people[people.len() - facetrack::builder::texture::HELD_OUT..];
    // Each test its own folder: tests run in parallel.
    let dir = tmp(&format!("london-{test}-{width}"));
    std::fs::create_dir_all(&dir).unwrap();
    let mut out = Vec::new();
    for p in held {
        let pts = facetrack::builder::london::read_points(&p.points_file).unwrap();
        let photo = image::open(&p.neutral).unwrap();
        let scale = width as f32 / photo.width() as f32;
        let height = (photo.height() as f32 * scale).round() as u32;
        let img = photo.resize_exact(width, height, image::imageops::FilterType::Lanczos3);
        let img = if grey {
            image::DynamicImage::ImageLuma8(img.to_luma8())
        } else {
            image::DynamicImage::ImageRgb8(img.to_rgb8())
        };
        let path = dir.join(format!("{}.png", p.id));
        img.save(&path).unwrap();
        let focal = format!("{}", 2.0 * width as f32);
        let run = facetrack(&[
            "fit",
            path.to_str().unwrap(),
            "--json",
            "--focal-px",
            &focal,
        ]);
        let nme = match run.status.code() {
            Some(2) => None,
            _ => {
                assert!(
                    run.status.success(),
                    "{}: {}",
                    path.display(),
                    String::from_utf8_lossy(&run.stderr)
                );
                let rec: FrameRecord = serde_json::from_slice(&run.stdout).unwrap();
                assert_eq!((rec.camera.width, rec.camera.height), (width, height));
                // The resize keeps pixel centres (at integer coordinates) on pixel centres.
                let scaled = |p: Vec2| (p + 0.5) * scale - 0.5;
                let lm = rec.landmarks68_px.unwrap();
                let eye = (pts[18] - pts[27]).length() * scale;
                let e = facetrack::builder::london::FRL_TO_IBUG
                    .iter()
                    .map(|&(frl, ibug)| (Vec2::from(lm[ibug]) - scaled(pts[frl])).length())
                    .sum::<f32>()
                    / 18.0;
                Some(e / eye)
            }
        };
        println!(
            "London {}{} at {width}x{height} px: {}",
            p.id,
            if grey { " grey" } else { "" },
            nme.map_or("no face found".into(), |v| format!(
                "NME {:.2} %",
                100.0 * v
            ))
        );
        out.push((p.id.clone(), nme));
    }
    std::fs::remove_dir_all(&dir).ok();
    out
}

/// The held-out London photos turned grey and scaled to 100 px (faces about 45 px wide), 150 px
/// and 1920 px wide are read and every face is found (how well they fit: the test below).
#[test]
#[ignore = "needs ../shared"]
fn grey_london_photos_small_and_large_are_read_and_their_faces_found() {
    for width in [100, 150, 1920] {
        let missed: Vec<String> = grey_london_fits("found", width)
            .into_iter()
            .filter(|(_, nme)| nme.is_none())
            .map(|(id, _)| id)
            .collect();
        assert!(missed.is_empty(), "{width} px: no face found in {missed:?}");
    }
}

/// The same grey photos fit about as well as the colour ones at 675 px (`eval london`: median
/// NME 3.2 %): median NME under 5 % at each size.
#[test]
#[ignore = "needs ../shared"]
fn grey_london_photos_small_and_large_fit_about_as_well_as_colour() {
    let mut worse = Vec::new();
    for width in [150, 1920] {
        let mut nme: Vec<f32> = grey_london_fits("fit", width)
            .into_iter()
            .map(|(_, nme)| nme.unwrap_or(f32::INFINITY))
            .collect();
        nme.sort_by(f32::total_cmp);
        let median = nme[nme.len() / 2];
        println!("grey at {width} px: median NME {:.2} %", 100.0 * median);
        if median >= 0.05 {
            worse.push(format!("{width} px: median NME {:.2} %", 100.0 * median));
        }
    }
    assert!(worse.is_empty(), "{worse:?}");
}

/// A small photo is fitted nearly as well as the same photo large: the points' noise is
/// scaled by the region the landmark model saw (`FrameLandmarks::noise_px`), so a face 45 px
/// wide is not left to the photometric term over its few pixels. The held-out London photos
/// at 100 px wide and at their own 675: median NME within 0.7 % of each other.
#[test]
#[ignore = "needs ../shared"]
fn a_small_photo_fits_nearly_as_well_as_the_same_photo_large() {
    let median = |width| {
        let mut nme: Vec<f32> = london_fits("scale", width, false)
            .into_iter()
            .map(|(_, nme)| nme.unwrap_or(f32::INFINITY))
            .collect();
        nme.sort_by(f32::total_cmp);
        nme[nme.len() / 2]
    };
    let (small, large) = (median(100), median(675));
    println!(
        "at 100 px: median NME {:.2} %; at 675 px: {:.2} %",
        100.0 * small,
        100.0 * large
    );
    assert!(
        small - large < 0.007,
        "median NME {:.2} % at 100 px against {:.2} % at 675 px: expected within 0.7 %",
        100.0 * small,
        100.0 * large
    );
}

/// A single-image fit starts from the learned front-end's points (its timings say `points`)
/// and lands within 2 px of the truth on shipped frames; without the front-end it fits the
/// face detector's box (`detect`).
#[test]
fn a_fit_starts_from_the_front_ends_points_and_without_it_from_the_box() {
    let m = model::embedded().unwrap();
    let db = Database::embedded(&m).unwrap();
    for (clip, k) in [("pose_s7001", 0), ("easy_s7002", 15)] {
        let (w, h, rgb, truth) = clip_frame(clip, k);
        let cam = Camera::new(w, h, Some(truth.camera.fx));
        for frontend in [true, false] {
            let mut f = PhotoFitter::with_frontend(
                &m,
                &cam,
                ImageFitConfig::default(),
                db.clone(),
                frontend,
            )
            .unwrap();
            let fit = f.fit(&m, &rgb).unwrap().expect("a face");
            let first = fit.timings_ms[0].0;
            assert_eq!(first, if frontend { "points" } else { "detect" });
            let p = &fit.fit.params;
            let e = fitted_landmark_error_px(&m, &cam, p, &truth);
            println!(
                "{clip} frame {k}, front-end {frontend}: landmarks {e:.2} px, confidence {:.2}",
                fit.confidence
            );
            assert!(e < 2.0, "{clip} frame {k}, front-end {frontend}: {e} px");
            if frontend {
                assert!(fit.confidence > 0.5, "confidence {}", fit.confidence);
            }
        }
    }
}

/// Two shipped frames side by side: `fit --all-faces` reports both faces, largest first, and
/// each within 2 px of `fit`'s report in the same picture with the other half black (the
/// landmark model's points move by about a pixel with its crop); without
/// `--all-faces`, one face. (A face moved off the picture's centre is no perspective view of
/// its truth, so the comparison is with the fit of the same pixels, not with the truth.)
#[test]
fn fit_all_faces_reports_each_face_of_a_picture() {
    let (w, h, left, t_left) = clip_frame("pose_s7001", 0);
    let (w2, h2, right, _) = clip_frame("hard_s7004", 10);
    assert_eq!((w, h), (w2, h2));
    let row = w as usize * 3;
    let side_by_side = |l: Option<&[u8]>, r: Option<&[u8]>| {
        let mut out = vec![0u8; 2 * row * h as usize];
        for y in 0..h as usize {
            if let Some(l) = l {
                out[y * 2 * row..y * 2 * row + row].copy_from_slice(&l[y * row..(y + 1) * row]);
            }
            if let Some(r) = r {
                out[y * 2 * row + row..(y + 1) * 2 * row]
                    .copy_from_slice(&r[y * row..(y + 1) * row]);
            }
        }
        out
    };
    let dir = tmp("two-faces");
    std::fs::create_dir_all(&dir).unwrap();
    let focal = format!("{}", t_left.camera.fx);
    let fit = |name: &str, rgb: &[u8], extra: &[&str]| -> Vec<FrameRecord> {
        let path = dir.join(name);
        image::save_buffer(&path, rgb, 2 * w, h, image::ExtendedColorType::Rgb8).unwrap();
        let mut args = vec![
            "fit",
            path.to_str().unwrap(),
            "--json",
            "--focal-px",
            &focal,
        ];
        args.extend(extra);
        let out = facetrack(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let both = side_by_side(Some(&left), Some(&right));
    assert_eq!(fit("both.png", &both, &[]).len(), 1);
    let all = fit("both.png", &both, &["--all-faces"]);
    assert_eq!(all.len(), 2, "two faces");
    let alone = [
        fit("left.png", &side_by_side(Some(&left), None), &[]),
        fit("right.png", &side_by_side(None, Some(&right)), &[]),
    ];
    let nose_x = |r: &FrameRecord| r.landmarks68_px.as_ref().unwrap()[30][0];
    let mut halves: Vec<usize> = all
        .iter()
        .map(|r| (nose_x(r) >= w as f32) as usize)
        .collect();
    halves.sort();
    assert_eq!(halves, [0, 1], "one face in each half");
    for rec in &all {
        let half = (nose_x(rec) >= w as f32) as usize;
        assert_eq!(alone[half].len(), 1);
        let (a, b) = (
            rec.landmarks68_px.as_ref().unwrap(),
            alone[half][0].landmarks68_px.as_ref().unwrap(),
        );
        let e = (17..68)
            .map(|i| (Vec2::from(a[i]) - Vec2::from(b[i])).length())
            .sum::<f32>()
            / 51.0;
        println!("face in half {half}: points {e:.2} px from that half's fit alone");
        assert!(e < 2.0, "half {half}: {e} px");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// `eval london`'s floors on the 20 people held out of the texture model: median NME of the 18
/// README landmarks under 3.5 % of the eye-corner distance; the smiling photo smiles more than
/// the neutral one for at least 18 of 20.
#[test]
#[ignore = "needs ../shared"]
fn london_held_out_people_fit_within_the_floors() {
    let m = model::embedded().unwrap();
    let db = Database::embedded(&m).unwrap();
    let people = facetrack::eval::eval_london(
        &m,
        &common::shared_file("faces-london"),
        ImageFitConfig::default(),
        true,
        db,
        &(),
    )
    .unwrap();
    let mut nme: Vec<f32> = people
        .iter()
        .map(|p| p.nme.unwrap_or(f32::INFINITY))
        .collect();
    nme.sort_by(f32::total_cmp);
    let median = nme[nme.len() / 2];
    let smiles = people
        .iter()
        .filter(|p| matches!((p.smile_neutral, p.smile_smiling), (Some(a), Some(b)) if b > a))
        .count();
    println!(
        "{} people: median NME {:.2} %, smiling photo smiles more for {smiles}",
        people.len(),
        100.0 * median
    );
    assert_eq!(people.len(), 20);
    assert!(median < 0.035, "median NME {median}");
    assert!(smiles >= 18, "{smiles} of 20");
}

/// Faces small in a large picture: shipped frames shrunk 3 and 4 times (the face about 53
/// and 40 px wide) and pasted in the middle of a 1920x1080 grey picture, where the short-range
/// detector sees them at 3-4 px and the full-range one on the whole picture at 4-5: `fit`
/// finds each on the full-range detector's tiles and puts points 17-67 within 1 px (mean) of
/// the truth shrunk and moved the same way.
#[test]
fn fit_finds_small_faces_in_a_large_picture() {
    let dir = tmp("small-faces");
    std::fs::create_dir_all(&dir).unwrap();
    let mut worse = Vec::new();
    for (clip, k) in [("pose_s7001", 0), ("easy_s7002", 15), ("hard_s7004", 10)] {
        let (w, h, rgb, truth) = clip_frame(clip, k);
        for shrink in [3u32, 4] {
            let (sw, sh) = (w / shrink, h / shrink);
            // Centred, so that the picture is a perspective view of the shrunk frame's scene
            // with 1/shrink of its focal length (the principal points agree within a pixel).
            let (big_w, big_h) = (1920u32, 1080u32);
            let (x0, y0) = ((big_w - sw) / 2, (big_h - sh) / 2);
            let mut big = vec![110u8; (big_w * big_h * 3) as usize];
            common::shrink_into(&rgb, w, h, shrink, &mut big, big_w, (x0, y0));
            let path = dir.join(format!("{clip}-{k}-{shrink}.png"));
            image::save_buffer(&path, &big, big_w, big_h, image::ExtendedColorType::Rgb8).unwrap();
            let focal = format!("{}", truth.camera.fx / shrink as f32);
            let rec = fit_file(&path, &["--focal-px", &focal]);
            // A pixel centre at x in the frame is at x0 + (x + 0.5) / shrink - 0.5 here.
            let mut moved = truth.clone();
            for p in moved.landmarks68_px.as_mut().unwrap().iter_mut() {
                p[0] = x0 as f32 + (p[0] + 0.5) / shrink as f32 - 0.5;
                p[1] = y0 as f32 + (p[1] + 0.5) / shrink as f32 - 0.5;
            }
            let e = landmark_error_px(&rec, &moved);
            println!("{clip} frame {k} shrunk {shrink} times: landmarks {e:.2} px");
            if e >= 1.0 {
                worse.push(format!("{clip} {k} /{shrink}: {e:.2} px"));
            }
        }
    }
    assert!(worse.is_empty(), "{worse:?}");
}

/// A colour cast is fitted by the camera's colour response: shipped frames with their red
/// raised by a fifth and their blue lowered by a fifth fit with gains that carry the cast (red
/// over blue about 1.5 times the plain frame's, within 0.15), and their points 17-67 within 2 px of the
/// truth.
#[test]
fn a_colour_cast_is_fitted_by_the_colour_response() {
    let m = model::embedded().unwrap();
    let db = Database::embedded(&m).unwrap();
    for (clip, k) in [("pose_s7001", 0), ("easy_s7002", 15)] {
        let (w, h, rgb, truth) = clip_frame(clip, k);
        let cast: Vec<u8> = rgb
            .chunks_exact(3)
            .flat_map(|p| {
                let f = |v: u8, s: f32| (v as f32 * s).round().min(255.0) as u8;
                [f(p[0], 1.2), p[1], f(p[2], 0.8)]
            })
            .collect();
        let cam = Camera::new(w, h, Some(truth.camera.fx));
        let mut f = PhotoFitter::new(&m, &cam, ImageFitConfig::default(), db.clone()).unwrap();
        let mut ratio = Vec::new();
        for (name, pixels) in [("plain", &rgb), ("cast", &cast)] {
            let fit = f.fit(&m, pixels).unwrap().expect("a face");
            let p = &fit.fit.params;
            let e = fitted_landmark_error_px(&m, &cam, p, &truth);
            let g = p.light.gain;
            println!(
                "{clip} frame {k} {name}: gains {:.3} {:.3} {:.3}, offsets {:.3} {:.3} {:.3}, landmarks {e:.2} px",
                g.x, g.y, g.z, p.light.offset.x, p.light.offset.y, p.light.offset.z
            );
            assert!(e < 2.0, "{clip} {k} {name}: {e} px");
            ratio.push(g.x / g.z);
        }
        let carried = ratio[1] / ratio[0];
        assert!(
            (carried - 1.5).abs() < 0.15,
            "{clip} {k}: red over blue gain {carried:.3} times the plain frame's"
        );
    }
}

/// `eval drift` starts fits at the truth and reports how far they move. On the shipped pose
/// clip (our own renders, whose truth our model reproduces but for JPEG) pose and light alone
/// stay at the truth (within 0.05 deg), and with every parameter free the priors move the
/// rotation less than 2 deg on every frame (measured 0.62-1.37).
#[test]
fn eval_drift_from_the_truth_of_the_shipped_pose_clip() {
    let out = facetrack(&[
        "eval",
        "drift",
        &common::recording("synth_pose_s7001.mjpeg.avi"),
        "--gt",
        &common::recording("synth_pose_s7001.gt.jsonl"),
        "--step",
        "30",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    println!("{text}");
    let frames: Vec<(f32, f32, f32)> = text
        .lines()
        .filter(|l| l.starts_with("frame"))
        .map(|l| {
            let num = |key: &str| -> f32 {
                let rest = &l[l.find(key).unwrap_or_else(|| panic!("{key} in {l}")) + key.len()..];
                rest.trim_start()
                    .split([' ', ','])
                    .next()
                    .unwrap()
                    .parse()
                    .unwrap()
            };
            (
                num("with points "),
                num(", all free "),
                num("pose and light "),
            )
        })
        .collect();
    assert_eq!(frames.len(), 3, "{text}");
    for (points, all, pose_light) in frames {
        assert!(pose_light < 0.05, "pose and light drifted {pose_light} deg");
        assert!(
            points < 2.0 && all < 2.0,
            "every parameter free: {points} / {all} deg"
        );
    }
}
