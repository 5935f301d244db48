use facetrack::builder::{ict::Ict, london, reduce, shape_model, texture};
use facetrack::output::overlay::RgbImage;
use facetrack::render::{MeshRef, Renderer, Target};
use std::path::Path;
fn main() {
    let shared = Path::new("../shared");
    let ict = Ict::load(&shared.join("ict-facekit")).unwrap();
    let red = reduce::reduce(&ict).unwrap();
    let model = shape_model(&ict, &red);
    let people = london::people(&shared.join("faces-london")).unwrap();
    let extra = texture::frl_extra_points(&model, &ict.positions);
    for p in people.iter().take(3) {
        let pts = london::read_points(&p.points_file).unwrap();
        let mut photo = london::Photo::load(&p.neutral).unwrap();
        let targets = texture::frl_targets(&model, &extra, &pts);
        let cam = texture::photo_camera(photo.width, photo.height);
        let fit = texture::fit_photo(&model, &cam, &targets);
        println!(
            "{} rms {:.2}px iters {} euler {:?} t {:?}",
            p.id,
            fit.rms_px,
            fit.iterations,
            fit.params.pose.euler(),
            fit.params.pose.t_cm
        );
        let mut shape = Vec::new();
        model.shape_of(&fit.params, &mut shape);
        let mesh = MeshRef::of(&model, &shape);
        let mut t = Target::new(photo.width, photo.height);
        Renderer::new()
            .render(
                &mesh,
                &model.texture.mean,
                &cam,
                &fit.params.pose,
                &fit.params.light,
                glam::Vec3::ZERO,
                &mut t,
            )
            .unwrap();
        let (w, h) = (photo.width, photo.height);
        let mut img = RgbImage {
            width: w,
            height: h,
            data: &mut photo.rgb,
        };
        for i in 0..t.len() {
            if t.covered(i) {
                img.blend(i, t.color[i], 0.35);
            }
        }
        for (k, pt) in pts.iter().enumerate() {
            let c = if london::FRL_TO_IBUG.iter().any(|x| x.0 == k) {
                [0, 255, 0]
            } else {
                [255, 255, 0]
            };
            img.cross(*pt, 2, c);
        }
        for l in &model.landmarks {
            let x = fit.params.pose.apply(model.surface_point(l, &shape));
            img.cross(cam.project(x), 3, [255, 0, 0]);
        }
        image::save_buffer(
            format!("/tmp/ov_{}.png", p.id),
            &photo.rgb,
            w,
            h,
            image::ExtendedColorType::Rgb8,
        )
        .unwrap();
    }
}
