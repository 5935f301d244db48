//! Writes the model's mean texture map (and the UV coverage of the face triangles) as PNGs, for
//! checking the texture build by eye: `cargo run --release --example texture_map -- OUT_DIR`.
use facetrack::builder::texture::{NO_TRI, uv_raster};
fn main() {
    let out = std::env::args().nth(1).unwrap_or_else(|| ".".into());
    let m = facetrack::model::embedded().expect("model");
    let t = &m.texture.mean;
    let raster = uv_raster(&m);
    let mut rgb = Vec::with_capacity(t.texels.len() * 3);
    for (c, &tri) in t.texels.iter().zip(&raster.tri) {
        let c = if tri == NO_TRI { *c * 0.5 } else { *c };
        rgb.extend(
            (c.clamp(glam::Vec3::ZERO, glam::Vec3::ONE) * 255.0)
                .to_array()
                .map(|v| v as u8),
        );
    }
    let path = format!("{out}/texture_mean.png");
    image::save_buffer(
        &path,
        &rgb,
        t.width as u32,
        t.height as u32,
        image::ExtendedColorType::Rgb8,
    )
    .expect("write");
    println!("wrote {path} (texels outside the face triangles darkened)");
}
