//! The feature term of the fit ([`facetrack::fit::features`]): its normal equations against
//! finite differences of its energy, and a fit that it pulls onto its points.

use facetrack::fit::features::{FeatureOptions, FeatureTerm};
use facetrack::fit::landmarks::LandmarkTarget;
use facetrack::fit::params::{Layout, ParamSet, apply_step};
use facetrack::model::params::rotation_from_euler;
use facetrack::model::{Euler, FaceModel, FaceParams};
use facetrack::render::Camera;
use glam::{Vec2, Vec3};

fn state(model: &FaceModel) -> FaceParams {
    let mut p = model.neutral_params(50.0);
    p.pose.rotation = rotation_from_euler(Euler {
        yaw: 17.0,
        pitch: -8.0,
        roll: 5.0,
    });
    p.pose.t_cm = Vec3::new(1.5, -2.0, 48.0);
    for (k, w) in p.identity.iter_mut().enumerate().take(20) {
        *w = 0.4 * ((k as f32 * 1.7).sin());
    }
    for (k, w) in p.expression.iter_mut().enumerate() {
        *w = 0.3 + 0.2 * ((k as f32 * 0.9).cos());
    }
    // Away from the lid weights' kinks at 0.
    p.gaze_deg = [[6.0, -4.0], [5.0, -3.0]];
    p
}

/// Targets at the model's landmarks 17-67 of `p`, each moved by a few pixels.
fn targets(model: &FaceModel, cam: &Camera, p: &FaceParams, shift_px: f32) -> Vec<LandmarkTarget> {
    let mut shape = Vec::new();
    model.shape_of(p, &mut shape);
    (17..68)
        .map(|i| {
            let sp = model.landmarks[i];
            let x = cam.project(p.pose.apply(model.surface_point(&sp, &shape)));
            let k = i as f32;
            LandmarkTarget {
                point: sp,
                px: x + shift_px * Vec2::new((k * 2.3).sin(), (k * 1.1).cos()),
                weight: if i % 7 == 0 { 0.5 } else { 1.0 },
            }
        })
        .collect()
}

fn energy(
    model: &FaceModel,
    term: &FeatureTerm,
    cam: &Camera,
    p: &FaceParams,
    opts: &FeatureOptions,
) -> f64 {
    let mut shape = Vec::new();
    model.shape_of(p, &mut shape);
    term.energy(model, &shape, p, cam, opts) as f64
}

#[test]
fn normal_equations_match_finite_differences() {
    let model = facetrack::model::embedded().unwrap();
    let cam = Camera::new(640, 480, Some(600.0));
    let p = state(&model);
    let opts = FeatureOptions {
        weight: 1.0,
        gaze: true,
        ..FeatureOptions::default()
    };
    // Some points inside the Huber threshold, some beyond it (up to 3 sigma = 6 px of 2 px).
    let mut term = FeatureTerm::new();
    term.set_targets(targets(&model, &cam, &p, 4.0));
    let set = ParamSet {
        identity: 20,
        ..ParamSet::tracking()
    };
    let layout = Layout::new(&model, &set);
    let n = layout.n;
    // The lid shapes follow the gaze: a state as a step leaves it.
    let p = {
        let mut q = p.clone();
        apply_step(&p, &layout, &vec![0.0; n], &mut q);
        q
    };
    term.set_targets(targets(&model, &cam, &p, 4.0));
    let (mut h, mut g) = (vec![0.0f64; n * n], vec![0.0f64; n]);
    let mut shape = Vec::new();
    model.shape_of(&p, &mut shape);
    term.add_normal_equations(&model, &shape, &p, &layout, &cam, &opts, &mut h, &mut g);

    // The gradient, by central differences along each free parameter (the light moves no
    // point: its columns are zero both ways).
    let mut q = p.clone();
    let mut worst = (0.0f64, 0usize);
    let gmax = g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(gmax > 0.0);
    for i in 0..n {
        let step = if layout.rotation.contains(&i) {
            1e-3
        } else if layout.gaze.contains(&i) {
            1e-2
        } else {
            1e-3
        };
        let mut d = vec![0.0f32; n];
        d[i] = step;
        apply_step(&p, &layout, &d, &mut q);
        let ep = energy(&model, &term, &cam, &q, &opts);
        d[i] = -step;
        apply_step(&p, &layout, &d, &mut q);
        let em = energy(&model, &term, &cam, &q, &opts);
        let fd = (ep - em) / (2.0 * step as f64);
        let err = (fd - g[i]).abs() / gmax;
        if err > worst.0 {
            worst = (err, i);
        }
    }
    assert!(
        worst.0 < 2e-3,
        "gradient column {} off by {:.2e} of the largest entry ({layout:?})",
        worst.1,
        worst.0
    );
    // The Gauss-Newton matrix is symmetric and positive semi-definite on its diagonal.
    for a in 0..n {
        assert!(h[a * n + a] >= 0.0);
        for b in 0..n {
            assert!((h[a * n + b] - h[b * n + a]).abs() <= 1e-9 * (1.0 + h[a * n + b].abs()));
        }
    }
    // Light columns move no point.
    for i in layout.light.clone() {
        assert_eq!(g[i], 0.0);
    }
    // Without its pull on the gaze, the gaze columns are left out and the others are the same.
    let (mut h1, mut g1) = (vec![0.0f64; n * n], vec![0.0f64; n]);
    let no_gaze = FeatureOptions {
        gaze: false,
        ..opts
    };
    term.add_normal_equations(
        &model, &shape, &p, &layout, &cam, &no_gaze, &mut h1, &mut g1,
    );
    for i in 0..n {
        if layout.gaze.contains(&i) {
            assert_eq!(g1[i], 0.0);
            assert!(g[i] != 0.0, "the gaze column {i} moves the eye points");
        } else {
            assert_eq!(g1[i], g[i]);
        }
    }
    // Off: nothing added.
    let (mut h0, mut g0) = (vec![0.0f64; n * n], vec![0.0f64; n]);
    term.add_normal_equations(
        &model,
        &shape,
        &p,
        &layout,
        &cam,
        &FeatureOptions::default(),
        &mut h0,
        &mut g0,
    );
    assert!(h0.iter().chain(&g0).all(|&v| v == 0.0));
    assert_eq!(
        term.energy(&model, &shape, &p, &cam, &FeatureOptions::default()),
        0.0
    );
}

#[test]
fn energy_is_zero_on_its_points_and_grows_off_them() {
    let model = facetrack::model::embedded().unwrap();
    let cam = Camera::new(640, 480, Some(600.0));
    let p = state(&model);
    let opts = FeatureOptions {
        weight: 1.0,
        ..FeatureOptions::default()
    };
    let mut term = FeatureTerm::new();
    term.set_targets(targets(&model, &cam, &p, 0.0));
    let mut shape = Vec::new();
    model.shape_of(&p, &mut shape);
    assert!(term.energy(&model, &shape, &p, &cam, &opts) < 1e-6);
    assert!(term.rms_px(&model, &shape, &p, &cam) < 1e-3);
    let mut moved = p.clone();
    moved.pose.t_cm.x += 0.5;
    let e1 = term.energy(&model, &shape, &moved, &cam, &opts);
    moved.pose.t_cm.x += 0.5;
    let e2 = term.energy(&model, &shape, &moved, &cam, &opts);
    assert!(e1 > 0.0 && e2 > e1, "{e1} {e2}");
}

/// The embedded model, a 640x480 camera, [`state`] and its shape.
fn scene() -> (FaceModel, Camera, FaceParams, Vec<Vec3>) {
    let model = facetrack::model::embedded().unwrap();
    let cam = Camera::new(640, 480, Some(600.0));
    let p = state(&model);
    let mut shape = Vec::new();
    model.shape_of(&p, &mut shape);
    (model, cam, p, shape)
}

#[test]
fn a_pose_far_from_its_points_is_moved_onto_them_and_one_on_them_stays() {
    let (model, cam, p, shape) = scene();
    let mut term = FeatureTerm::new();
    term.set_targets(targets(&model, &cam, &p, 0.0));
    // A start 15 degrees and 2 cm off, as a fast turn between two frames leaves it.
    let mut pose = p.pose.turned(Vec3::new(0.1, -0.22, 0.05));
    pose.t_cm += Vec3::new(1.5, -1.0, 1.0);
    let start = facetrack::model::rotation_angle_deg(pose.rotation, p.pose.rotation);
    assert!(start > 14.0, "{start}");
    let rms = term.fit_pose(&model, &shape, &mut pose, &cam, 2.0, 3.0, 10);
    let left = facetrack::model::rotation_angle_deg(pose.rotation, p.pose.rotation);
    assert!(rms < 0.05, "rms {rms} px");
    assert!(left < 0.05, "{left} deg left of {start}");
    assert!((pose.t_cm - p.pose.t_cm).length() < 0.02, "{:?}", pose.t_cm);
    // On its points: no step lowers the energy, so the pose is left as it is.
    let mut on = p.pose;
    let rms = term.fit_pose(&model, &shape, &mut on, &cam, 2.0, 3.0, 10);
    assert!(rms < 1e-3, "{rms}");
    assert!(facetrack::model::rotation_angle_deg(on.rotation, p.pose.rotation) < 0.01);
    // Points a few pixels off each: the end is no further from them than the start.
    term.set_targets(targets(&model, &cam, &p, 4.0));
    let mut noisy = p.pose.turned(Vec3::new(0.0, 0.15, 0.0));
    let before = term.rms_px(
        &model,
        &shape,
        &FaceParams {
            pose: noisy,
            ..p.clone()
        },
        &cam,
    );
    let after = term.fit_pose(&model, &shape, &mut noisy, &cam, 2.0, 3.0, 10);
    assert!(after < before && after < 4.0, "{before} -> {after} px");
    // No targets: nothing to move to.
    term.clear();
    let mut none = pose;
    assert_eq!(
        term.fit_pose(&model, &shape, &mut none, &cam, 2.0, 3.0, 10),
        0.0
    );
    assert_eq!(none.rotation, pose.rotation);
}

#[test]
fn points_carried_by_a_motion_land_where_their_surface_points_move() {
    let (model, cam, p, shape) = scene();
    let mut term = FeatureTerm::new();
    // Points found 3 px off their surface points (a fit that was off by that much), on a frame
    // where the face was at `p`; the face has since turned 8 degrees and moved 1 cm.
    term.set_targets(targets(&model, &cam, &p, 3.0));
    let offsets: Vec<Vec2> = term
        .targets()
        .iter()
        .map(|t| t.px - cam.project(p.pose.apply(model.surface_point(&t.point, &shape))))
        .collect();
    let mut later = p.pose.turned(Vec3::new(0.02, 0.13, 0.0));
    later.t_cm += Vec3::new(1.0, 0.0, 0.3);
    term.carry(&model, &shape, &p.pose, &later, &cam);
    for (t, off) in term.targets().iter().zip(&offsets) {
        let now = cam.project(later.apply(model.surface_point(&t.point, &shape)));
        assert!(
            (t.px - now - *off).length() < 1e-3,
            "{:?} {:?}",
            t.px - now,
            off
        );
    }
    // Carried back, they are where they were found.
    let found = targets(&model, &cam, &p, 3.0);
    term.carry(&model, &shape, &later, &p.pose, &cam);
    for (t, f) in term.targets().iter().zip(&found) {
        assert!((t.px - f.px).length() < 1e-3);
    }
}

/// The committed correspondence of the front-end's points to the model's surface is what
/// `facetrack model correspond` makes of the embedded model and front-end (run again here), and
/// it was made for the embedded model's mesh.
#[test]
fn the_correspondence_table_is_what_model_correspond_makes() {
    use facetrack::pipeline::frontend_points::{FRONTEND_POINTS, MESH_TRIANGLES};
    let model = facetrack::model::embedded().unwrap();
    assert_eq!(MESH_TRIANGLES, model.triangles.len());
    for p in FRONTEND_POINTS {
        assert!((p.triangle as usize) < model.triangles.len());
        let sum: f32 = p.bary.iter().sum();
        assert!(
            (sum - 1.0).abs() < 1e-4 && p.bary.iter().all(|&b| b >= -1e-6),
            "{p:?}"
        );
    }
    let out = std::env::temp_dir().join(format!("ft-points-{}.rs", std::process::id()));
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_facetrack"))
        .args(["model", "correspond", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let made = std::fs::read_to_string(&out).unwrap();
    let committed = include_str!("../src/pipeline/frontend_points.rs");
    let _ = std::fs::remove_file(&out);
    assert!(
        made == committed,
        "src/pipeline/frontend_points.rs is stale: regenerate it with `cargo run --release -- model correspond`"
    );
}

/// With the photometric term off (`FitOptions::photometric`) a fit is the points and the priors
/// alone: it ends on the points' pose whatever the image shows, where with the term on the image
/// changes where it ends.
#[test]
fn without_the_photometric_term_a_fit_follows_the_points_alone() {
    use facetrack::fit::solve::{FitOptions, Fitter};
    use facetrack::model::Texture;
    use facetrack::render::{Renderer, Target, composite_rgb8};
    let model = facetrack::model::embedded().unwrap();
    let cam = Camera::new(640, 480, Some(600.0));
    // The lids as the gaze sets them (a fit's steps set them so).
    let raw = state(&model);
    let layout = Layout::new(&model, &ParamSet::tracking());
    let mut truth = raw.clone();
    apply_step(&raw, &layout, &vec![0.0; layout.n], &mut truth);
    // The face itself, and a flat grey picture.
    let mut tex = Texture::new(2, 2, Vec2::ZERO, Vec2::ONE);
    model.texture.instance(&truth.texture, &mut tex);
    let mut target = Target::new(cam.width, cam.height);
    Renderer::new()
        .render_face(
            &model,
            &truth,
            &mut Vec::new(),
            &tex,
            &cam,
            Vec3::ZERO,
            &mut target,
        )
        .unwrap();
    let grey = vec![110u8; (cam.width * cam.height * 3) as usize];
    let mut face = Vec::new();
    composite_rgb8(&target, &grey, &mut face);
    // Started 4 degrees and 1 cm off, with the points where the truth projects them.
    let mut start = truth.clone();
    start.pose.rotation = rotation_from_euler(Euler {
        yaw: 21.0,
        pitch: -6.0,
        roll: 5.0,
    });
    start.pose.t_cm += Vec3::new(0.6, -0.5, 0.6);
    let mut fitter = Fitter::new(&model, &cam);
    fitter
        .features
        .set_targets(targets(&model, &cam, &truth, 0.0));
    let grid = fitter
        .grid_for(&model, &cam, &start, 1500, 0.15)
        .unwrap()
        .unwrap();
    let mut fit = |image: &[u8], photometric: bool| {
        let opts = FitOptions {
            features: FeatureOptions {
                weight: 0.05,
                ..FeatureOptions::default()
            },
            photometric,
            ..FitOptions::default()
        };
        fitter
            .fit(
                &model,
                &cam,
                image,
                &start,
                &ParamSet::pose_light(),
                &grid,
                &opts,
            )
            .unwrap()
    };
    let (on_face, on_grey) = (fit(&face, false), fit(&grey, false));
    assert_eq!(on_face.params.pose, on_grey.params.pose);
    assert_eq!(on_face.energy, on_grey.energy);
    let off_deg = facetrack::model::params::rotation_angle_deg(
        on_face.params.pose.rotation,
        truth.pose.rotation,
    );
    let off_cm = (on_face.params.pose.t_cm - truth.pose.t_cm).length();
    assert!(off_deg < 0.1 && off_cm < 0.1, "{off_deg} deg, {off_cm} cm");
    // The control: with the term on, the picture moves the fit.
    let (with_face, with_grey) = (fit(&face, true), fit(&grey, true));
    assert!(
        with_face.energy != with_grey.energy && with_face.params.pose != with_grey.params.pose,
        "{} {}",
        with_face.energy,
        with_grey.energy
    );
}

/// The rms distance of the front-end's points 17-67 from the surface points the feature term
/// pins them to, over the face's unforeshortened outer-eye-corner distance, on `n` renders of
/// random people (our renderer, seeded) at a yaw of `yaw_deg` (either sign) give or take 5.
fn point_scatter(n: usize, yaw_deg: f32, seed: u64) -> f32 {
    use facetrack::capture::Frame;
    use facetrack::frontend::{Frontend, MESH_FOR_IBUG68};
    use facetrack::model::{FACE_CENTRE, Texture};
    use facetrack::pipeline::frontend_points::FRONTEND_POINTS;
    use facetrack::render::{Renderer, Target, to_rgb8};
    use facetrack::synth::{Rng, posed_person, random_person};
    let model = facetrack::model::embedded().unwrap();
    let (w, h) = (640u32, 480u32);
    let cam = Camera::new(w, h, Some(600.0));
    let mut rng = Rng::new(seed);
    let mut frontend = Frontend::new().unwrap();
    let (mut renderer, mut target) = (Renderer::new(), Target::new(w, h));
    let (mut shape, mut detections, mut frame) = (Vec::new(), Vec::new(), Frame::empty());
    let mut texture = Texture::new(2, 2, Vec2::ZERO, Vec2::ONE);
    let mut scatter = Vec::new();
    for k in 0..n {
        let (identity, texture_w) = random_person(&model, &mut rng);
        model.texture.instance(&texture_w, &mut texture);
        let mut u = |a: f32| a * (2.0 * rng.uniform() - 1.0);
        let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
        let euler = Euler {
            yaw: sign * (yaw_deg + u(5.0)),
            pitch: u(15.0),
            roll: u(10.0),
        };
        let centre = Vec3::new(u(4.0), u(3.0), 52.0 + u(7.0));
        let p = posed_person(&model, identity, texture_w, euler, centre);
        renderer
            .render_face(
                &model,
                &p,
                &mut shape,
                &texture,
                &cam,
                Vec3::splat(0.5),
                &mut target,
            )
            .unwrap();
        (frame.width, frame.height) = (w, h);
        to_rgb8(&target, &mut frame.rgb);
        frontend.detect(&frame, &mut detections).unwrap();
        let Some(d) = detections.first() else {
            continue;
        };
        let mesh = frontend.landmarks_for(&frame, d).unwrap();
        let at = |sp| cam.project(p.pose.apply(model.surface_point(sp, &shape)));
        let [a, b] = [36, 45].map(|i| model.surface_point(&model.landmarks[i], &shape));
        let scale_px = a.distance(b) * cam.fx / p.pose.apply(FACE_CENTRE).z;
        let sq: f32 = MESH_FOR_IBUG68
            .iter()
            .zip(&FRONTEND_POINTS)
            .map(|(&(_, m), sp)| {
                let [x, y, _] = mesh.points[m];
                (Vec2::new(x, y) - at(sp)).length_squared()
            })
            .sum();
        scatter.push((sq / FRONTEND_POINTS.len() as f32).sqrt() / scale_px);
    }
    assert!(
        scatter.len() * 10 >= n * 9,
        "faces found on {} of {n} renders",
        scatter.len()
    );
    scatter.sort_by(f32::total_cmp);
    scatter[scatter.len() / 2]
}

/// The tracker trusts the points less as the head turns
/// ([`facetrack::fit::features::weight_at_yaw`]) because they scatter more: on our own renders
/// the scatter's variance at 40 degrees of yaw over its variance at 0 is near the
/// `1 + ((40 - FRONTAL_YAW_DEG) / POINT_NOISE_YAW_DEG)^2` that the weight assumes (2.7).
#[test]
fn the_points_scatter_more_as_the_head_turns_as_their_weight_assumes() {
    use facetrack::fit::features::{FRONTAL_YAW_DEG, POINT_NOISE_YAW_DEG, weight_at_yaw};
    let frontal = point_scatter(40, 0.0, 11);
    let turned = point_scatter(40, 40.0, 12);
    let measured = (turned / frontal).powi(2);
    let assumed = 0.05 / weight_at_yaw(0.05, 40.0, POINT_NOISE_YAW_DEG);
    eprintln!(
        "scatter {frontal:.4} at 0 deg, {turned:.4} at 40: variance ratio {measured:.2}, assumed {assumed:.2}"
    );
    assert!(
        measured > assumed / 1.6 && measured < assumed * 1.6,
        "variance ratio {measured:.2}, the weight assumes {assumed:.2}"
    );
    // Full within the frontal zone, either way; half one noise scale beyond it.
    for yaw in [0.0, FRONTAL_YAW_DEG, -FRONTAL_YAW_DEG] {
        assert_eq!(weight_at_yaw(0.05, yaw, POINT_NOISE_YAW_DEG), 0.05);
    }
    let half = weight_at_yaw(
        0.05,
        -(FRONTAL_YAW_DEG + POINT_NOISE_YAW_DEG),
        POINT_NOISE_YAW_DEG,
    );
    assert!((half - 0.025).abs() < 1e-7, "{half}");
    assert_eq!(weight_at_yaw(0.05, 40.0, f32::INFINITY), 0.05);
}
