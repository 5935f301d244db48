//! The joint fit of one person over several frames (`facetrack::fit::person`): never worse than
//! its start, and from frames at different rotations it finds the face's shape better than one
//! frame alone does.
use facetrack::fit::params::ParamSet;
use facetrack::fit::person::{Keyframe, fit_person};
use facetrack::fit::solve::{FitOptions, Fitter};
use facetrack::model::{self, Euler, FaceModel, FaceParams, Pose, Texture};
use facetrack::render::{Camera, Renderer, Target, composite_rgb8};
use facetrack::synth::{Rng, random_person};
use glam::Vec3;

/// A frame of `p` on a mid-grey background.
fn frame(m: &FaceModel, cam: &Camera, p: &FaceParams) -> Vec<u8> {
    let mut tex = Texture::new(2, 2, glam::Vec2::ZERO, glam::Vec2::ONE);
    m.texture.instance(&p.texture, &mut tex);
    let mut target = Target::new(cam.width, cam.height);
    Renderer::new()
        .render_face(m, p, &mut Vec::new(), &tex, cam, Vec3::ZERO, &mut target)
        .unwrap();
    let bg = vec![110u8; (cam.width * cam.height * 3) as usize];
    let mut rgb = Vec::new();
    composite_rgb8(&target, &bg, &mut rgb);
    rgb
}

/// The RMS distance (cm) between the shapes of two identities (neutral expression).
fn shape_rms(m: &FaceModel, a: &[f32], b: &[f32]) -> f32 {
    let (mut sa, mut sb) = (Vec::new(), Vec::new());
    m.shape(a, &[], &[[0.0; 2]; 2], &mut sa);
    m.shape(b, &[], &[[0.0; 2]; 2], &mut sb);
    let s: f32 = sa
        .iter()
        .zip(&sb)
        .map(|(x, y)| (*x - *y).length_squared())
        .sum();
    (s / sa.len() as f32).sqrt()
}

struct Scene {
    m: FaceModel,
    cam: Camera,
    identity: Vec<f32>,
    yaws: [f32; 3],
    truths: Vec<FaceParams>,
    /// Per frame: the image and a start (the mean person at the true pose and light).
    frames: Vec<Keyframe>,
    set: ParamSet,
}

/// Three frames (yaw -30, 0, 30) of a random person whose identity lies in the 30 modes fitted.
fn scene() -> Scene {
    let m = model::embedded().unwrap();
    let cam = Camera::new(640, 480, None);
    let mut rng = Rng::new(4242);
    let (identity, texture) = random_person(&m, &mut rng);
    let n_id = 30;
    let identity: Vec<f32> = identity
        .iter()
        .enumerate()
        .map(|(k, &w)| if k < n_id { w } else { 0.0 })
        .collect();
    let yaws = [-30.0, 0.0, 30.0];
    let set = ParamSet {
        identity: n_id,
        texture: m.texture.modes.len(),
        ..ParamSet::tracking()
    };
    let mut fitter = Fitter::new(&m, &cam);
    let mut truths = Vec::new();
    let mut frames = Vec::new();
    for &yaw in &yaws {
        let mut p = FaceParams::neutral(m.identity.len(), m.expression.len(), texture.len(), 55.0);
        p.identity = identity.clone();
        p.texture = texture.clone();
        p.pose = Pose::from_euler(
            Euler {
                yaw,
                pitch: 5.0,
                roll: 0.0,
            },
            Vec3::ZERO,
        );
        p.pose.t_cm = Vec3::new(0.0, 0.0, 55.0) - p.pose.rotation * model::FACE_CENTRE;
        let rgb = frame(&m, &cam, &p);
        let grid = fitter.grid_for(&m, &cam, &p, 1500, 0.15).unwrap().unwrap();
        let mut start = p.clone();
        start.identity.iter_mut().for_each(|w| *w = 0.0);
        start.texture.iter_mut().for_each(|w| *w = 0.0);
        frames.push(Keyframe {
            rgb,
            params: start,
            grid,
        });
        truths.push(p);
    }
    Scene {
        m,
        cam,
        identity,
        yaws,
        truths,
        frames,
        set,
    }
}

fn options(cap_outliers: bool) -> FitOptions {
    FitOptions {
        samples: 1500,
        max_iterations: 15,
        cap_outliers,
        ..FitOptions::default()
    }
}

/// Per frame fitted alone from its start: (shape error cm, rotation error deg).
fn single_fits(s: &Scene, opts: &FitOptions) -> Vec<(f32, f32)> {
    let mut fitter = Fitter::new(&s.m, &s.cam);
    s.frames
        .iter()
        .zip(&s.truths)
        .map(|(f, t)| {
            let r = fitter
                .fit(&s.m, &s.cam, &f.rgb, &f.params, &s.set, &f.grid, opts)
                .unwrap();
            (
                shape_rms(&s.m, &r.params.identity, &s.identity),
                model::rotation_angle_deg(r.params.pose.rotation, t.pose.rotation),
            )
        })
        .collect()
}

#[test]
fn capping_unexplained_pixels_lets_a_single_frame_find_the_shape() {
    // From the mean person at the true pose: with every covered pixel's cost capped at an
    // uncovered one's, the silhouette sweeping over the background neither makes the energy
    // jump nor drags the fit, and the identity (hence the rotation) comes out better.
    let s = scene();
    let plain = single_fits(&s, &options(false));
    let capped = single_fits(&s, &options(true));
    println!(
        "yaw {:?}: (shape error cm, rotation error deg) uncapped {plain:?}, capped {capped:?}",
        s.yaws
    );
    let worst = |v: &[(f32, f32)]| v.iter().map(|x| x.1).fold(0.0, f32::max);
    let mean_shape = |v: &[(f32, f32)]| v.iter().map(|x| x.0).sum::<f32>() / v.len() as f32;
    assert!(
        worst(&capped) < worst(&plain) && worst(&capped) < 2.0,
        "worst rotation error capped {} deg, uncapped {} deg: expected capped under both 2 and uncapped",
        worst(&capped),
        worst(&plain)
    );
    assert!(mean_shape(&capped) < mean_shape(&plain));
}

#[test]
fn joint_fit_over_three_rotations_beats_each_frame_alone() {
    let mut s = scene();
    let opts = options(true);
    let alone = single_fits(&s, &opts);
    let before = shape_rms(&s.m, &s.frames[0].params.identity, &s.identity);
    let mut fitter = Fitter::new(&s.m, &s.cam);
    let r = fit_person(
        &mut fitter,
        &s.m,
        &s.cam,
        &mut s.frames,
        &s.set,
        &opts,
        15,
        &|| false,
    )
    .unwrap();
    let after = shape_rms(&s.m, &s.frames[0].params.identity, &s.identity);
    let rot: Vec<f32> = s
        .frames
        .iter()
        .zip(&s.truths)
        .map(|(f, t)| model::rotation_angle_deg(f.params.pose.rotation, t.pose.rotation))
        .collect();
    println!(
        "joint fit: energy {:.4} -> {:.4} in {} steps; shape error {before:.3} -> {after:.3} cm \
         (alone: {alone:?}); rotation errors {rot:?} deg",
        r.start_energy, r.energy, r.iterations
    );
    assert!(r.energy <= r.start_energy && r.iterations > 0);
    assert!(
        s.frames
            .windows(2)
            .all(|w| w[0].params.identity == w[1].params.identity),
        "the identity is shared"
    );
    // Against each frame alone: better than the best of them, and well under their mean (the
    // single fits' errors move by about 10 % with the rounding of the normal equations, so a
    // tighter bound on the best one alone would test that rounding).
    let best_alone = alone.iter().map(|x| x.0).fold(f32::INFINITY, f32::min);
    let mean_alone = alone.iter().map(|x| x.0).sum::<f32>() / alone.len() as f32;
    assert!(
        after < best_alone && after < 0.7 * mean_alone,
        "joint shape error {after} cm: expected under the best single frame's {best_alone} and \
         under 70 % of their mean {mean_alone}"
    );
    assert!(
        rot.iter().all(|&e| e < 1.0),
        "rotation errors {rot:?} deg: expected each under 1"
    );
}

#[test]
fn a_cancelled_joint_fit_stops_at_its_last_accepted_step() {
    let s = scene();
    let opts = options(true);
    let mut fitter = Fitter::new(&s.m, &s.cam);
    // The joint fit of fresh copies of the frames, asking `cancelled`.
    let mut run = |cancelled: &dyn Fn() -> bool| {
        let mut frames = s.frames.clone();
        let r = fit_person(
            &mut fitter,
            &s.m,
            &s.cam,
            &mut frames,
            &s.set,
            &opts,
            15,
            cancelled,
        )
        .unwrap();
        (frames, r)
    };
    // Cancelled from the start: nothing moves.
    let (frames, r) = run(&|| true);
    assert_eq!(r.iterations, 0);
    assert_eq!(r.energy, r.start_energy);
    for (a, b) in frames.iter().zip(&s.frames) {
        assert_eq!(a.params, b.params);
    }
    // Cancelled after a few questions: it stops early, the frames hold its last accepted step
    // (their energy is the one reported), and that is no worse than the start.
    let asked = std::cell::Cell::new(0);
    let cancel_after = 3 * s.frames.len() + 2;
    let cancelled = || {
        asked.set(asked.get() + 1);
        asked.get() > cancel_after
    };
    let (frames, r) = run(&cancelled);
    let shared_identity = frames
        .windows(2)
        .all(|w| w[0].params.identity == w[1].params.identity);
    let mut energy = 0.0;
    for f in &frames {
        energy += fitter
            .energy(
                &s.m,
                &s.cam,
                &f.rgb,
                &f.params,
                &s.set,
                &f.grid,
                &FitOptions {
                    person_prior_scale: opts.person_prior_scale / frames.len() as f32,
                    ..opts.clone()
                },
            )
            .unwrap();
    }
    println!(
        "cancelled after {} questions: {} steps, energy {} -> {} (frames {energy})",
        asked.get(),
        r.iterations,
        r.start_energy,
        r.energy
    );
    assert!(
        r.iterations >= 1 && r.iterations < 15,
        "{} steps",
        r.iterations
    );
    assert!(r.energy <= r.start_energy);
    assert!(shared_identity, "the identity is shared");
    assert!(
        (energy - r.energy).abs() <= 1e-5 * r.energy.abs(),
        "frames' energy {energy}, reported {}",
        r.energy
    );
}
