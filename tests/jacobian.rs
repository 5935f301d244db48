//! The analytic Jacobian against the central finite-difference reference, column by column.
mod common;
use common::Rng;
use facetrack::fit::jacobian::{
    Frame, JacobianScratch, numeric_pixel_jacobian, pixel_jacobian, render_params,
};
use facetrack::fit::params::{Layout, ParamSet};
use facetrack::model::{self, Euler, Pose};
use facetrack::render::{Camera, Renderer, Target};
use glam::Vec3;

#[test]
fn analytic_jacobian_matches_finite_differences() {
    let m = model::embedded().unwrap();
    let cam = Camera::new(320, 240, Some(480.0));
    let mut rng = Rng(0x7ac0_b1a2);
    let mut p = m.neutral_params(50.0);
    for w in p.identity.iter_mut() {
        *w = rng.normal() * 0.7;
    }
    for w in p.texture.iter_mut() {
        *w = rng.normal() * 0.7;
    }
    // Away from the [0, 1] bounds so both difference steps stay inside.
    for w in p.expression.iter_mut() {
        *w = 0.1 + 0.3 * rng.uniform();
    }
    p.gaze_deg = [[8.0, -4.0], [6.0, -3.0]];
    // The lid shapes follow the gaze in the fitter (and in every step of the reference).
    m.set_lids_from_gaze(&p.gaze_deg, &mut p.expression);
    p.pose = Pose::from_euler(
        Euler {
            yaw: 17.0,
            pitch: -6.0,
            roll: 4.0,
        },
        Vec3::new(1.0, -0.5, 52.0),
    );
    p.light.direction_cam = Vec3::new(0.4, -0.4, -0.8).normalize();
    p.light.specular = 0.15;
    // A colour response off its identity, so that the gains' chain rule is checked too.
    p.light.gain = Vec3::new(1.1, 0.95, 0.9);
    p.light.offset = Vec3::new(0.02, -0.01, 0.03);
    if std::env::var("FT_FLAT").is_ok() {
        p.light.diffuse = 0.0;
        p.light.specular = 0.0;
        p.light.ambient = 1.0;
    }
    let set = ParamSet {
        identity: 8,
        expression: true,
        gaze: true,
        pose: true,
        light: true,
        colour: true,
        texture: 8,
    };
    let layout = Layout::new(&m, &set);

    let mut r = Renderer::new();
    let mut t = Target::new(cam.width, cam.height);
    let (mut shape, mut tex) = (Vec::new(), m.texture.mean.clone());
    render_params(&m, &p, &cam, &mut r, &mut t, &mut shape, &mut tex).unwrap();
    let mut scratch = JacobianScratch::new(&m);
    scratch.prepare(&m, &p, r.vertices_cam(), &t.tri_id, &layout);
    // Pixels: every 3rd covered pixel whose 3x3 neighbourhood is one triangle (no edges).
    let w = cam.width as usize;
    let mut pixels = Vec::new();
    for y in (2..cam.height - 2).step_by(3) {
        for x in (2..cam.width - 2).step_by(3) {
            let i = y as usize * w + x as usize;
            let tri = t.tri_id[i];
            if tri != u32::MAX
                && (-1..=1).all(|dy: i64| {
                    (-1..=1)
                        .all(|dx: i64| t.tri_id[(i as i64 + dy * w as i64 + dx) as usize] == tri)
                })
            {
                pixels.push((x, y));
            }
        }
    }
    assert!(pixels.len() > 300, "only {} pixels", pixels.len());
    let step = facetrack::fit::jacobian::reference_steps(&layout);
    let numeric = numeric_pixel_jacobian(&m, &p, &cam, &layout, &pixels, &step).unwrap();

    let frame = Frame {
        model: &m,
        params: &p,
        cam: &cam,
        texture: &tex,
        renderer: &r,
        target: &t,
    };
    let mut rows = vec![0.0f32; 3 * layout.n];
    let mut analytic = vec![vec![None; pixels.len()]; layout.n];
    for (k, &(x, y)) in pixels.iter().enumerate() {
        rows.fill(0.0);
        assert!(pixel_jacobian(&frame, &layout, &scratch, x, y, &mut rows));
        for col in 0..layout.n {
            analytic[col][k] = Some(Vec3::new(
                rows[col],
                rows[layout.n + col],
                rows[2 * layout.n + col],
            ));
        }
    }
    let name = |c: usize| -> String {
        let l = &layout;
        if l.identity.contains(&c) {
            format!("identity{}", c - l.identity.start)
        } else if l.expression.contains(&c) {
            m.expression_names[c - l.expression.start].clone()
        } else if l.gaze.contains(&c) {
            format!("gaze{}", c - l.gaze.start)
        } else if l.rotation.contains(&c) {
            format!("rot{}", c - l.rotation.start)
        } else if l.translation.contains(&c) {
            format!("trans{}", c - l.translation.start)
        } else if l.light.contains(&c) {
            [
                "light_az",
                "light_el",
                "ambient",
                "diffuse",
                "specular",
                "shininess",
            ][c - l.light.start]
                .to_string()
        } else if l.colour.contains(&c) {
            [
                "gain_r", "gain_g", "gain_b", "offset_r", "offset_g", "offset_b",
            ][c - l.colour.start]
                .to_string()
        } else {
            format!("texture{}", c - l.texture.start)
        }
    };
    let mut worst = (0.0f32, String::new());
    let mut checked = 0;
    let mut failures = Vec::new();
    let mut shape_rel = Vec::new();
    for col in 0..layout.n {
        let (mut num, mut den, mut dot, mut na, mut used) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0);
        for k in 0..pixels.len() {
            if let (Some(a), Some(n)) = (analytic[col][k], numeric[col][k]) {
                for c in 0..3 {
                    let (a, n) = (a[c] as f64, n[c] as f64);
                    num += (a - n).powi(2);
                    den += n * n;
                    dot += a * n;
                    na += a * a;
                }
                used += 1;
            }
        }
        if den < 1e-10 && na < 1e-10 {
            continue; // this parameter does not touch these pixels (e.g. a blendshape elsewhere)
        }
        let rel = (num / den.max(1e-20)).sqrt() as f32;
        let cos = (dot / (den.sqrt() * na.sqrt()).max(1e-20)) as f32;
        println!(
            "{:>18}: relative error {rel:.4}, cosine {cos:.5} over {used} pixels",
            name(col)
        );
        // Photometric columns are exact up to rounding; geometric ones differ by the reference's
        // own error (bilinear texture kinks, the rasteriser's 1/256 px snapping) and the
        // approximations listed in the module doc.
        let photometric = layout.light.contains(&col) || layout.texture.contains(&col);
        let is_shape = layout.identity.contains(&col) || layout.expression.contains(&col);
        let tol = if photometric {
            0.02
        } else if is_shape {
            0.4
        } else {
            0.2
        };
        if is_shape {
            shape_rel.push(rel);
        }
        if den.sqrt() > 1e-3 * (used as f64).sqrt() {
            if rel >= tol {
                failures.push(format!(
                    "{}: relative error {rel} (tolerance {tol}), cosine {cos}",
                    name(col)
                ));
            }
            checked += 1;
        }
        if rel > worst.0 {
            worst = (rel, name(col));
        }
    }
    println!("checked {checked} columns; worst {:?}", worst);
    assert!(failures.is_empty(), "{failures:#?}");
    let (med, _, _) = common::stats(&mut shape_rel);
    println!("shape columns: median relative error {med:.4}");
    assert!(med < 0.12, "shape columns: median relative error {med}");
    assert!(checked > 40);
}
