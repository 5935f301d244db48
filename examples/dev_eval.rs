use facetrack::fit::image::{ImageFitConfig, ImageFitter};
use facetrack::model::{self, rotation_angle_deg};
use facetrack::render::Camera;
use facetrack::synth::{Preset, SynthConfig, generate};
use std::time::Instant;
fn main() {
    let m = model::embedded().unwrap();
    let cam = Camera::new(640, 480, None);
    let mut c = ImageFitConfig::default();
    let env = |k: &str, d: f32| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(d)
    };
    c.solver.prior_pixels = env("PP", c.solver.prior_pixels);
    c.solver.expression_prior = env("EP", c.solver.expression_prior);
    c.identity = env("ID", c.identity as f32) as usize;
    c.texture = env("TEX", c.texture as f32) as usize;
    c.solver.samples = env("SAMPLES", c.solver.samples as f32) as usize;
    c.aaaam_iterations = env("AI", 10.0) as usize;
    c.final_iterations = env("FI", 12.0) as usize;
    let db = facetrack::aaaam::Database::embedded(&m).unwrap();
    let mut f = ImageFitter::new(&m, &cam, c, db).unwrap();
    let step: u32 = std::env::var("STEP")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    let cfg = SynthConfig {
        preset: Preset::Pose,
        frames: 120,
        seed: 901,
        width: 640,
        height: 480,
        focal_px: 640.0,
        noise: 0.0,
        jpeg_quality: 90,
    };
    let mut rot = Vec::new();
    let mut lme = Vec::new();
    let mut exe = Vec::new();
    generate(&m, &cfg, |rgb, rec| {
        if rec.frame % step as u64 != 0 { return Ok(()); }
        let pose = rec.pose.unwrap();
        if pose.euler_deg.yaw.abs() > 30.0 { return Ok(()); }
        let t0 = Instant::now();
        let r = if std::env::var("ORACLE").is_ok() {
            let mut st = model::FaceParams::neutral(m.identity.len(), m.expression.len(), m.texture.modes.len(), 50.0);
            st.pose = facetrack::model::Pose { rotation: pose.rotation(), t_cm: glam::Vec3::from(pose.t_cm) };
            let ph = f.phases();
            let skip: usize = std::env::var("SKIP").ok().and_then(|v| v.parse().ok()).unwrap_or(0);
            f.fit_from(&m, rgb, &st, &ph[skip..]).unwrap().map(|fit| facetrack::fit::image::ImageFit { face_box: facetrack::fit::detect::FaceBox { x: 0.0, y: 0.0, width: 0.0, height: 0.0, score: 0.0 }, confidence: 0.0, fit, timings_ms: vec![] })
        } else { f.fit(&m, rgb).unwrap() };
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let Some(r) = r else { println!("frame {}: no face (yaw {:.1})", rec.frame, pose.euler_deg.yaw); return Ok(()); };
        let p = &r.fit.params;
        let err = rotation_angle_deg(p.pose.rotation, pose.rotation());
        let mut shape = Vec::new(); m.shape_of(p, &mut shape);
        let lm = rec.landmarks68_px.as_ref().unwrap(); let vis = rec.landmarks68_visible.as_ref().unwrap();
        let mut e = 0.0; let mut n = 0;
        for k in 17..68 { if vis[k] { let x = cam.project(p.pose.apply(m.surface_point(&m.landmarks[k], &shape))); e += (x - glam::Vec2::from(lm[k])).length(); n += 1; } }
        let le = e / n.max(1) as f32;
        let ex = rec.expression.as_ref().unwrap();
        let mut ee = Vec::new();
        for (j, name) in m.expression_names.iter().enumerate() { if ex[name] > 0.1 { ee.push((p.expression[j] - ex[name]).abs()); } }
        println!("frame {:3}: yaw {:6.1} rot err {:5.2} deg, lm err {:5.2} px, expr mae {:.3} ({}), residual {:.4}, iters {}, {:.0} ms {:?}", rec.frame, pose.euler_deg.yaw, err, le, ee.iter().sum::<f32>() / ee.len().max(1) as f32, ee.len(), r.fit.residual, r.fit.iterations, ms, r.timings_ms);
        rot.push(err); lme.push(le); exe.extend(ee);
        Ok(())
    }).unwrap();
    rot.sort_by(|a, b| a.total_cmp(b));
    lme.sort_by(|a, b| a.total_cmp(b));
    println!(
        "median rot {:.2} deg, median lm {:.2} px, expr mae {:.3}",
        rot[rot.len() / 2],
        lme[lme.len() / 2],
        exe.iter().sum::<f32>() / exe.len().max(1) as f32
    );
}
