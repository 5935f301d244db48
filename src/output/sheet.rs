//! The model contact sheet (`facetrack model show`): the mean face, identity, expression, gaze and
//! texture modes, and a turned view, all textured and lit, in a grid.

use crate::model::{Euler, FaceModel, FaceParams, Pose, Texture};
use crate::render::{Camera, RenderError, Renderer, Target};
use glam::Vec3;

/// Tile size of the sheet, pixels.
pub const TILE_W: u32 = 200;
pub const TILE_H: u32 = 240;
/// Tiles per row.
pub const COLUMNS: u32 = 5;

/// The tiles, in reading order, with the caption `docs/design.md` gives each.
pub fn tiles(model: &FaceModel) -> Vec<(String, FaceParams)> {
    let base = model.neutral_params(42.0);
    let mut out = vec![("mean face".to_string(), base.clone())];
    for k in 0..3.min(model.identity.len()) {
        for s in [3.0f32, -3.0] {
            let mut p = base.clone();
            p.identity[k] = s;
            out.push((format!("identity {} {:+} sd", k + 1, s), p));
        }
    }
    let expr = |names: &[&str], label: &str| -> (String, FaceParams) {
        let mut p = base.clone();
        for n in names {
            if let Some(j) = model.expression_index(n) {
                p.expression[j] = 1.0;
            }
        }
        (label.to_string(), p)
    };
    out.push(expr(&["jawOpen"], "jawOpen"));
    out.push(expr(
        &["mouthSmile_L", "mouthSmile_R"],
        "mouthSmile_L + mouthSmile_R",
    ));
    out.push(expr(&["eyeBlink_L"], "eyeBlink_L"));
    out.push(expr(
        &["browInnerUp_L", "browInnerUp_R"],
        "browInnerUp_L + browInnerUp_R",
    ));
    let mut gaze = base.clone();
    gaze.gaze_deg = [[25.0, 0.0], [25.0, 0.0]];
    out.push(("gaze 25 deg to the subject's left".to_string(), gaze));
    for k in 0..3.min(model.texture.modes.len()) {
        for s in [3.0f32, -3.0] {
            let mut p = base.clone();
            p.texture[k] = s;
            out.push((format!("texture {} {:+} sd", k + 1, s), p));
        }
    }
    let mut yaw = base.clone();
    yaw.pose = Pose::from_euler(
        Euler {
            yaw: 45.0,
            ..Default::default()
        },
        base.pose.t_cm,
    );
    out.push(("yaw 45 deg".to_string(), yaw));
    out
}

/// Renders the sheet into an RGB8 buffer; returns (width, height, pixels).
pub fn render_sheet(model: &FaceModel) -> Result<(u32, u32, Vec<u8>), RenderError> {
    let tiles = tiles(model);
    let rows = (tiles.len() as u32).div_ceil(COLUMNS);
    let (w, h) = (TILE_W * COLUMNS, TILE_H * rows);
    let mut sheet = vec![237u8; (w * h * 3) as usize];
    let cam = Camera::new(TILE_W, TILE_H, Some(2.0 * TILE_W as f32));
    let mut renderer = Renderer::new();
    let mut target = Target::new(TILE_W, TILE_H);
    let mut shape = Vec::new();
    let mut tex = Texture::new(2, 2, glam::Vec2::ZERO, glam::Vec2::ONE);
    let mut rgb = Vec::new();
    for (i, (_, p)) in tiles.iter().enumerate() {
        // Centre the face (the model origin is inside the head, the face is in front of it).
        let mut p = p.clone();
        p.pose.t_cm = Vec3::new(0.0, 0.0, 46.0) - p.pose.rotation * crate::model::FACE_CENTRE;
        model.texture.instance(&p.texture, &mut tex);
        renderer.render_face(
            model,
            &p,
            &mut shape,
            &tex,
            &cam,
            Vec3::splat(0.93),
            &mut target,
        )?;
        crate::render::to_rgb8(&target, &mut rgb);
        let (tx, ty) = ((i as u32 % COLUMNS) * TILE_W, (i as u32 / COLUMNS) * TILE_H);
        for y in 0..TILE_H {
            let src = (y * TILE_W * 3) as usize;
            let dst = (((ty + y) * w + tx) * 3) as usize;
            sheet[dst..dst + (TILE_W * 3) as usize]
                .copy_from_slice(&rgb[src..src + (TILE_W * 3) as usize]);
        }
    }
    Ok((w, h, sheet))
}
