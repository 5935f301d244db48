//! `facetrack synth`: video and ground truth agree, through the real command.
mod common;
use facetrack::capture::avi::{AviReader, decode_jpeg_rgb8};
use facetrack::model::{self, FaceParams, Light, Pose};
use facetrack::output::record::FrameRecord;
use facetrack::render::{Camera, MeshRef, Renderer, Target};
use glam::Vec3;
use std::path::PathBuf;
use std::process::Command;

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("ft-synth-{}-{name}", std::process::id()))
}

fn synth(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_facetrack"))
        .arg("synth")
        .args(args)
        .output()
        .expect("run facetrack")
}

fn read_gt(path: &PathBuf) -> Vec<FrameRecord> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).expect("record parses"))
        .collect()
}

fn params_of(m: &model::FaceModel, r: &FrameRecord) -> FaceParams {
    let pose = r.pose.unwrap();
    let l = r.light.unwrap();
    let g = r.gaze_deg.unwrap();
    FaceParams {
        identity: r.identity.clone().unwrap(),
        expression: m
            .expression_names
            .iter()
            .map(|n| r.expression.as_ref().unwrap()[n])
            .collect(),
        gaze_deg: [g.left, g.right],
        pose: Pose {
            rotation: pose.rotation(),
            t_cm: Vec3::from(pose.t_cm),
        },
        light: Light {
            direction_cam: Vec3::from(l.direction_cam),
            ambient: l.ambient,
            diffuse: l.diffuse,
            specular: l.specular,
            shininess: l.shininess,
            gain: Vec3::from(l.gain),
            offset: Vec3::from(l.offset),
        },
        texture: r.texture.clone().unwrap(),
    }
}

#[test]
fn synth_video_matches_its_ground_truth() {
    let (avi, gt) = (tmp("gtcheck.avi"), tmp("gtcheck.jsonl"));
    let out = synth(&[
        "--out",
        avi.to_str().unwrap(),
        "--gt",
        gt.to_str().unwrap(),
        "--preset",
        "pose",
        "--frames",
        "24",
        "--seed",
        "4242",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let m = model::embedded().unwrap();
    let recs = read_gt(&gt);
    assert_eq!(recs.len(), 24);
    let mut reader = AviReader::open(&avi).unwrap();
    assert_eq!(
        (reader.frame_count(), reader.width(), reader.height()),
        (24, 640, 480)
    );
    assert!((reader.fps() - 30.0).abs() < 1e-6);
    let cam = Camera::new(640, 480, None);
    let (mut jpeg, mut rgb, mut shape) = (Vec::new(), Vec::new(), Vec::new());
    let mut r = Renderer::new();
    let mut target = Target::new(640, 480);
    let mut tex = m.texture.mean.clone();
    for (i, rec) in recs.iter().enumerate() {
        assert_eq!(rec.frame, i as u64);
        assert!((rec.t - i as f64 / 30.0).abs() < 1e-9);
        assert_eq!(rec.camera.cx, 319.5);
        assert_eq!(rec.expression.as_ref().unwrap().len(), 53);
        let rot = rec.pose.unwrap().rotation();
        let orth = (rot * rot.transpose() - glam::Mat3::IDENTITY)
            .abs()
            .to_cols_array()
            .iter()
            .fold(0.0f32, |a, b| a.max(*b));
        assert!(orth < 1e-5);
        // Re-render from the record: the decoded picture agrees on the face pixels.
        let p = params_of(&m, rec);
        m.shape_of(&p, &mut shape);
        m.texture.instance(&p.texture, &mut tex);
        let mesh = MeshRef::of(&m, &shape);
        r.render(
            &mesh,
            &tex,
            &cam,
            &p.pose,
            &p.light,
            Vec3::ZERO,
            &mut target,
        )
        .unwrap();
        reader.read_frame(i, &mut jpeg).unwrap();
        decode_jpeg_rgb8(&jpeg, &mut rgb).unwrap();
        let (mut err, mut n) = (0.0f64, 0usize);
        for px in 0..target.len() {
            if target.covered(px) {
                let c = target.color[px].clamp(Vec3::ZERO, Vec3::ONE) * 255.0;
                for k in 0..3 {
                    err += (c[k] - rgb[px * 3 + k] as f32).abs() as f64;
                }
                n += 3;
            }
        }
        assert!(n > 3 * 10_000, "frame {i}: only {} face pixels", n / 3);
        let mae = err / n as f64;
        assert!(
            mae < 6.0,
            "frame {i}: mean abs error {mae} of 255 between video and ground truth"
        );
        // Landmarks: visible ones lie on face pixels, and the eye corners are ordered.
        let lm = rec.landmarks68_px.as_ref().unwrap();
        let vis = rec.landmarks68_visible.as_ref().unwrap();
        assert_eq!((lm.len(), vis.len()), (68, 68));
        for k in 0..68 {
            if vis[k] {
                // Within a pixel of a face pixel (jaw points lie on the mesh border).
                let (x, y) = (lm[k][0].round() as i64, lm[k][1].round() as i64);
                let near = (-1..=1).any(|dy| {
                    (-1..=1).any(|dx| {
                        let (u, v) = (x + dx, y + dy);
                        (0..640).contains(&u)
                            && (0..480).contains(&v)
                            && target.covered((v * 640 + u) as usize)
                    })
                });
                assert!(near, "frame {i}: visible landmark {k} not on the face");
            }
        }
        let yaw = rec.pose.unwrap().euler_deg.yaw;
        if yaw.abs() < 30.0 {
            assert!(lm[36][0] < lm[45][0], "frame {i}: eye corners out of order");
            assert!(vis[30], "frame {i}: nose tip hidden at yaw {yaw}");
        }
    }
    std::fs::remove_file(&avi).ok();
    std::fs::remove_file(&gt).ok();
}

#[test]
fn presets_move_as_documented() {
    let m = model::embedded().unwrap();
    let run = |preset: &str, frames: &str| {
        let (avi, gt) = (
            tmp(&format!("{preset}.avi")),
            tmp(&format!("{preset}.jsonl")),
        );
        let out = synth(&[
            "--out",
            avi.to_str().unwrap(),
            "--gt",
            gt.to_str().unwrap(),
            "--preset",
            preset,
            "--frames",
            frames,
            "--size",
            "160x120",
            "--seed",
            "99",
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let recs = read_gt(&gt);
        std::fs::remove_file(&avi).ok();
        std::fs::remove_file(&gt).ok();
        recs
    };
    let still = run("still", "20");
    assert!(
        still
            .windows(2)
            .all(|w| w[0].pose == w[1].pose && w[0].expression == w[1].expression)
    );
    let hard = run("hard", "150");
    let max_step = hard
        .windows(2)
        .map(|w| w[0].pose.unwrap().angle_to(&w[1].pose.unwrap()))
        .fold(0.0f32, f32::max);
    assert!(
        max_step > 3.0 && max_step < 10.0,
        "hard: largest rotation per frame {max_step} deg"
    );
    let jaw = hard
        .iter()
        .map(|r| r.expression.as_ref().unwrap()["jawOpen"])
        .fold(0.0f32, f32::max);
    let _ = &m;
    let pose = run("pose", "300");
    let max_yaw = pose
        .iter()
        .map(|r| r.pose.unwrap().euler_deg.yaw.abs())
        .fold(0.0f32, f32::max);
    assert!(
        max_yaw > 20.0 && max_yaw <= 45.0 + 1e-3,
        "pose: max |yaw| {max_yaw}"
    );
    let easy = run("easy", "300");
    let e =
        easy.iter()
            .map(|r| r.pose.unwrap().euler_deg)
            .fold((0.0f32, 0.0f32, 0.0f32), |a, e| {
                (
                    a.0.max(e.yaw.abs()),
                    a.1.max(e.pitch.abs()),
                    a.2.max(e.roll.abs()),
                )
            });
    assert!(
        e.0 <= 15.0 + 1e-3 && e.1 <= 10.0 + 1e-3 && e.2 <= 5.0 + 1e-3,
        "easy: {e:?}"
    );
    let blinks = easy
        .iter()
        .filter(|r| r.expression.as_ref().unwrap()["eyeBlink_L"] > 0.9)
        .count();
    assert!(blinks > 0, "easy: no blink in 10 s");
    println!(
        "hard: max step {max_step:.2} deg, max jawOpen {jaw:.2}; pose max yaw {max_yaw:.1}; easy {e:?}"
    );
}

#[test]
fn synth_rejects_bad_arguments_clearly() {
    let (avi, gt) = (tmp("bad.avi"), tmp("bad.jsonl"));
    for (args, expect) in [
        (vec!["--size", "640by480"], "--size"),
        (vec!["--size", "0x480"], "--size"),
        (vec!["--noise=-1"], "--noise"),
        (vec!["--frames", "0"], "--frames"),
    ] {
        let mut a = vec!["--out", avi.to_str().unwrap(), "--gt", gt.to_str().unwrap()];
        a.extend(args.iter());
        let out = synth(&a);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(expect), "{args:?}: {err}");
    }
    let out = synth(&[
        "--out",
        "/nonexistent/dir/x.avi",
        "--gt",
        gt.to_str().unwrap(),
        "--frames",
        "2",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/dir/x.avi"));
}
