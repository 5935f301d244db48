//! The embedded model: its contents, its file format, and that it is what the builder makes.
mod common;
use common::shared_file;
use facetrack::model::{self, Euler, FaceParams, Material, Pose, format};
use facetrack::render::{Camera, MeshRef, Renderer, Target};
use glam::Vec3;

#[test]
fn embedded_model_has_the_promised_contents() {
    let m = model::embedded().expect("embedded model decodes");
    assert_eq!(m.n_vertices(), 735);
    assert_eq!(m.expression.len(), 53);
    assert!(
        m.identity.len() >= 60,
        "{} identity modes",
        m.identity.len()
    );
    assert_eq!(m.landmarks.len(), 68);
    assert!(m.texture.modes.len() >= 10);
    assert!(
        model::EMBEDDED_MODEL.len() < 16 << 20,
        "model file {} bytes",
        model::EMBEDDED_MODEL.len()
    );
    for n in [
        "jawOpen",
        "eyeBlink_L",
        "mouthSmile_R",
        "eyeLookOut_L",
        "browInnerUp_R",
    ] {
        assert!(m.expression_index(n).is_some(), "{n} missing");
    }
    // Every vertex is used by a triangle; eyes and mouth interior are present.
    let mut used = vec![false; m.n_vertices()];
    m.triangles
        .iter()
        .flatten()
        .for_each(|&v| used[v as usize] = true);
    assert!(used.iter().all(|&u| u), "unused vertices");
    for mat in [
        Material::Face,
        Material::Sclera,
        Material::Iris,
        Material::Mouth,
    ] {
        assert!(m.tri_material.contains(&mat), "{mat:?} missing");
    }
    assert!(
        m.credits.contains("ICT-FaceKit") && m.credits.contains("10.6084/m9.figshare.5047666.v5")
    );
}

#[test]
fn model_file_round_trips_and_rejects_damage() {
    let m = model::embedded().unwrap();
    let bytes = format::encode(&m);
    assert_eq!(
        bytes,
        model::EMBEDDED_MODEL,
        "re-encoding the embedded model is not byte-identical"
    );
    let e = format::decode(&bytes[..100], "cut.ftm")
        .unwrap_err()
        .to_string();
    assert!(e.contains("cut.ftm") && e.contains("truncated"), "{e}");
    let mut bad = bytes.clone();
    let last = bad.len() - 1;
    bad[last] ^= 0xff;
    let e = format::decode(&bad, "flipped.ftm").unwrap_err().to_string();
    assert!(e.contains("flipped.ftm") && e.contains("checksum"), "{e}");
    let e = format::decode(b"GIF89a..........", "x.gif")
        .unwrap_err()
        .to_string();
    assert!(e.contains("x.gif") && e.contains("magic"), "{e}");
}

/// Tolerances of the rebuild check: geometry to 1e-5 cm, texture mean to 1e-4, texture modes to
/// one quantisation step of the stored u8 (checked through the encoded bytes being equal).
#[test]
#[ignore = "needs ../shared"]
fn committed_model_matches_a_rebuild_from_shared() {
    let (built, report) =
        facetrack::builder::build(&shared_file("ict-facekit"), &shared_file("faces-london"))
            .expect("build");
    let committed = model::embedded().unwrap();
    let rebuilt = format::decode(&format::encode(&built), "rebuilt").unwrap();
    assert_eq!(rebuilt.triangles, committed.triangles);
    assert_eq!(rebuilt.source_index, committed.source_index);
    assert_eq!(rebuilt.expression_names, committed.expression_names);
    let max_diff = |a: &[Vec3], b: &[Vec3]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (*x - *y).abs().max_element())
            .fold(0.0f32, f32::max)
    };
    assert!(max_diff(&rebuilt.mean, &committed.mean) <= 1e-5);
    for (a, b) in rebuilt
        .identity
        .iter()
        .zip(&committed.identity)
        .chain(rebuilt.expression.iter().zip(&committed.expression))
    {
        assert!(max_diff(a, b) <= 1e-5);
    }
    let d = max_diff(&rebuilt.texture.mean.texels, &committed.texture.mean.texels);
    assert!(d <= 1e-4, "texture mean differs by {d}");
    assert_eq!(rebuilt.texture.modes.len(), committed.texture.modes.len());
    for (k, (a, b)) in rebuilt
        .texture
        .modes
        .iter()
        .zip(&committed.texture.modes)
        .enumerate()
    {
        let d = max_diff(a, b);
        let range = a
            .iter()
            .map(|v| v.abs().max_element())
            .fold(0.0f32, f32::max);
        assert!(
            d <= 2.0 * range / 255.0 + 1e-6,
            "texture mode {k} differs by {d}"
        );
    }
    println!("texture report: {report:?}");
    // The held-out photos are explained better by the modes than by the mean alone.
    assert!(
        report.texture.heldout_rms_model < 0.85 * report.texture.heldout_rms_mean_only,
        "{report:?}"
    );
}

#[test]
fn builder_names_a_missing_folder() {
    let e = facetrack::builder::build("/nonexistent/ict".as_ref(), "/nonexistent/faces".as_ref())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("/nonexistent/faces") && e.contains("not a folder"),
        "{e}"
    );
}

/// With the real photos, the ICT folder's errors: missing, or holding something else.
#[test]
#[ignore = "needs ../shared"]
fn builder_names_a_missing_or_malformed_ict_folder() {
    let faces = shared_file("faces-london");
    let e = facetrack::builder::build("/nonexistent/ict".as_ref(), &faces)
        .unwrap_err()
        .to_string();
    assert!(e.contains("/nonexistent/ict"), "{e}");
    // A folder that exists but holds something else.
    let dir = std::env::temp_dir().join(format!("ft-bad-ict-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("neutral.obj"), "v 0 0 0\nf 1 2 3\n").unwrap();
    let e = facetrack::builder::build(&dir, &faces)
        .unwrap_err()
        .to_string();
    assert!(e.contains("neutral.obj") && e.contains("line 2"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

fn nose_tip_px(m: &model::FaceModel, yaw: f32) -> (f32, f32) {
    let mut p = FaceParams::neutral(m.identity.len(), m.expression.len(), 0, 50.0);
    p.pose = Pose::from_euler(
        Euler {
            yaw,
            ..Default::default()
        },
        Vec3::new(0.0, 0.0, 50.0),
    );
    let mut shape = Vec::new();
    m.shape_of(&p, &mut shape);
    let cam = Camera::new(640, 480, None);
    // iBUG point 30 is the nose tip.
    let x = cam.project(p.pose.apply(m.surface_point(&m.landmarks[30], &shape)));
    (x.x, x.y)
}

#[test]
fn yaw_moves_the_nose_toward_the_image_right() {
    let m = model::embedded().unwrap();
    let (x0, _) = nose_tip_px(&m, 0.0);
    let (x1, _) = nose_tip_px(&m, 20.0);
    let (x2, _) = nose_tip_px(&m, -20.0);
    assert!(
        x1 > x0 + 10.0 && x2 < x0 - 10.0,
        "nose x at yaw 0/+20/-20: {x0} {x1} {x2}"
    );
}

#[test]
fn renders_of_the_model_change_with_blink_gaze_and_open_mouth() {
    let m = model::embedded().unwrap();
    let cam = Camera::new(320, 240, Some(640.0));
    let mut r = Renderer::new();
    let mut t = Target::new(320, 240);
    let mut shape = Vec::new();
    let mut tex = m.texture.mean.clone();
    let mut render = |p: &FaceParams| -> Vec<Vec3> {
        m.shape_of(p, &mut shape);
        m.texture.instance(&p.texture, &mut tex);
        let mesh = MeshRef::of(&m, &shape);
        r.render(&mesh, &tex, &cam, &p.pose, &p.light, Vec3::ZERO, &mut t)
            .unwrap();
        t.color.clone()
    };
    let mut base = m.neutral_params(0.0);
    base.pose.t_cm = Vec3::new(0.0, 0.0, 55.0);
    let img0 = render(&base);
    let changed = |img: &[Vec3]| {
        img.iter()
            .zip(&img0)
            .filter(|(a, b)| (**a - **b).abs().max_element() > 0.05)
            .count()
    };
    for (name, w) in [("jawOpen", 1.0), ("eyeBlink_L", 1.0)] {
        let mut p = base.clone();
        p.expression[m.expression_index(name).unwrap()] = w;
        let n = changed(&render(&p));
        assert!(n > 40, "{name} changed only {n} pixels");
    }
    let mut p = base.clone();
    p.gaze_deg = [[25.0, 0.0], [25.0, 0.0]];
    let n = changed(&render(&p));
    assert!(n > 20, "gaze changed only {n} pixels");
}

#[test]
fn fast_texture_instance_matches_the_reference() {
    // The fitter's byte-mode instance against the plain f32 sum, on fixed-seed weights (some
    // large enough to clamp), with fewer weights than modes (the rest count as zero).
    let m = model::embedded().unwrap();
    let mut rng = common::Rng(0x7e57);
    let (mut slow, mut fast) = (m.texture.mean.clone(), m.texture.mean.clone());
    for n in [0, 5, 20, m.texture.modes.len()] {
        let w: Vec<f32> = (0..n).map(|_| 2.0 * rng.normal()).collect();
        m.texture.instance(&w, &mut slow);
        m.texture_instance(&w, &mut fast);
        assert_eq!(slow.texels.len(), fast.texels.len());
        let worst = slow
            .texels
            .iter()
            .zip(&fast.texels)
            .map(|(a, b)| (*a - *b).abs().max_element())
            .fold(0.0f32, f32::max);
        assert_approx_eq!(worst, 0.0, 2e-5, "with {n} weights");
    }
}
