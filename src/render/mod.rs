//! Our software renderer: f32, single-threaded, no allocation per frame once the buffers are sized.
//!
//! Conventions:
//! - Model positions are centimetres; [`Pose`] maps them to camera space (`cam_from_model`).
//! - The camera is a pinhole with OpenCV axes (x right, y down, z forward); pixel centres sit at
//!   integer coordinates and every pixel is sampled once, at its centre. See [`Camera`].
//! - Triangles are counter-clockwise seen from outside. A triangle is back-facing, and not drawn,
//!   when its face normal `(b - a) x (c - a)` in camera space points away from the camera
//!   (`n . centroid >= 0`). A triangle with a vertex nearer than [`NEAR_CM`] is skipped whole
//!   (no clipping), as is one with a vertex projecting more than 16384 px outside the image.
//! - Coverage uses edge functions on screen coordinates snapped to 1/256 px with the top-left
//!   fill rule: triangles sharing an edge cover each pixel centre on it exactly once, no gaps.
//! - Depth is camera z with `1/z` interpolated perspective-correctly; the nearest surface wins.
//! - Shading is deferred (only the final surface of each pixel is shaded) with the thesis's
//!   single-component Phong model and one directional light:
//!   `I = albedo * (ambient + diffuse * max(L.N, 0)) + specular * max(R.V, 0)^shininess`, where
//!   `N` is the normalised barycentric interpolation of the angle-weighted vertex normals (their
//!   corner angles by [`angle`], the C library's `atan2f` to the bit in vector lanes), `L` is
//!   `light.direction_cam` (taken as given, expected unit), `V` the unit vector from the surface
//!   point to the camera centre and `R = 2 (N.L) N - L`. The specular term is grey (added to R, G
//!   and B alike). The camera's colour response then maps each channel:
//!   `I_c <- light.gain_c * I_c + light.offset_c` (1 and 0 by default). The albedo is the texture sampled at the interpolated UV on [`Material::Face`]
//!   triangles and the interpolated per-vertex albedo on the others. Colours are linear RGB and
//!   are not clamped. The power is [`pow_pos`] (relative error ~1e-6 against `powf`; values
//!   below 1e-26 become 0), so a caller that wants the renderer's exact numbers (say, a
//!   Jacobian) can use the same function. Note the specular term is not gated by `N.L > 0`
//!   (exactly the formula above).
//! - Performance: clears only the last covered box, rasterises each triangle row as one exact run
//!   (no per-pixel inside test), shades row by row in structure-of-arrays passes that the
//!   compiler vectorises (and compiles for AVX2 too, picked at run time; the results are the
//!   same). On one core: about 0.8 ms for the bench's 640x480 frame (a 1472-triangle ellipsoid,
//!   38k pixels covered), about 1.2 ms for the embedded face model frontal at 50 cm (49k pixels).
//! - Interpolation weights are the perspective-correct barycentrics of the pixel centre, stored in
//!   [`Target::bary`] for the Jacobian; coverage uses the snapped vertices, so the stored weights
//!   put the surface point within about 1/512 px of the pixel centre's ray.

pub mod angle;
mod camera;
mod raster;
mod target;

pub use camera::Camera;
pub use raster::{pow_pos, vertex_normals};
pub use target::{NO_TRIANGLE, Target, composite_rgb8, to_rgb8};

use glam::{Vec2, Vec3};
use thiserror::Error;

use crate::model::{Light, Material, Pose, Texture};
use raster::{RowScratch, Sampler, ScreenVertex, ShadeInput};

/// Triangles with a vertex nearer than this camera z (cm) are not drawn.
pub const NEAR_CM: f32 = 1.0;

/// [`Renderer::triangle_flags`] bit: the triangle faces the camera and lies beyond the near plane.
pub const TRI_FRONT: u8 = 1;
/// [`Renderer::triangle_flags`] bit: the triangle was rasterised (front-facing, non-degenerate on
/// screen, and its box overlaps the image); it may still be hidden behind others.
pub const TRI_RASTERISED: u8 = 2;

/// A mesh to draw, borrowed from its owner. `positions`, `uv` and `albedo` are per vertex,
/// `triangles` and `tri_material` per triangle.
#[derive(Clone, Copy, Debug)]
pub struct MeshRef<'a> {
    /// Vertex positions, model cm.
    pub positions: &'a [Vec3],
    /// Vertex indices, counter-clockwise seen from outside.
    pub triangles: &'a [[u16; 3]],
    pub tri_material: &'a [Material],
    /// Texture coordinates per vertex (used on `Material::Face` triangles).
    pub uv: &'a [Vec2],
    /// Linear RGB albedo per vertex (used on the other materials).
    pub albedo: &'a [Vec3],
}

/// Why a render was refused (nothing is drawn then).
impl<'a> MeshRef<'a> {
    /// The mesh of a face model with the given vertex positions (from [`FaceModel::shape`]).
    ///
    /// [`FaceModel::shape`]: crate::model::FaceModel::shape
    pub fn of(model: &'a crate::model::FaceModel, positions: &'a [Vec3]) -> MeshRef<'a> {
        MeshRef {
            positions,
            triangles: &model.triangles,
            tri_material: &model.tri_material,
            uv: &model.uv,
            albedo: &model.albedo,
        }
    }
}

#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum RenderError {
    #[error(
        "target is {got_width}x{got_height} pixels but the camera is {expected_width}x{expected_height}"
    )]
    TargetSize {
        expected_width: u32,
        expected_height: u32,
        got_width: u32,
        got_height: u32,
    },
    #[error("image has {got} bytes, expected {expected} (RGB8 at the camera's {width}x{height})")]
    ImageSize {
        width: u32,
        height: u32,
        expected: usize,
        got: usize,
    },
    #[error("target buffer `{buffer}` has {got} entries, expected {expected} (width x height)")]
    TargetBuffer {
        buffer: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("mesh slice `{slice}` has {got} entries, expected {expected} (one per {per})")]
    MeshLength {
        slice: &'static str,
        per: &'static str,
        expected: usize,
        got: usize,
    },
    #[error(
        "texture is {width}x{height} with {texels} texels, expected at least 2x2 and width x height texels"
    )]
    Texture {
        width: usize,
        height: usize,
        texels: usize,
    },
    #[error("triangle {triangle} uses vertex {vertex}, expected an index below {n_vertices}")]
    IndexOutOfRange {
        triangle: usize,
        vertex: u16,
        n_vertices: usize,
    },
}

/// The renderer and its per-vertex and per-triangle scratch, reused across frames.
///
/// After [`render`](Renderer::render) the scratch describes the last frame: camera-space
/// positions, projections and normals per vertex, flags per triangle.
#[derive(Clone, Debug, Default)]
pub struct Renderer {
    vcam: Vec<Vec3>,
    proj: Vec<Vec2>,
    normals: Vec<Vec3>,
    screen: Vec<ScreenVertex>,
    flags: Vec<u8>,
    rows: RowScratch,
}

impl Renderer {
    pub fn new() -> Renderer {
        Renderer::default()
    }

    /// Makes room for the shading rows of targets up to `width` pixels wide, so that full
    /// renders into them later allocate nothing (a caller whose only wide renders are
    /// depth-only, as a fitter's grid layout, would otherwise grow them on the first wide
    /// full render).
    pub fn reserve_rows(&mut self, width: u32) {
        self.rows.resize(width as usize);
    }

    /// Renders `mesh` seen through `cam` at pose `cam_from_model` under `light` into `out`
    /// (whose size must match the camera). Uncovered pixels get `background`. See the module doc
    /// for the conventions and [`Target`] for what each buffer holds afterwards.
    #[allow(clippy::too_many_arguments)]
    pub fn render(
        &mut self,
        mesh: &MeshRef,
        texture: &Texture,
        cam: &Camera,
        cam_from_model: &Pose,
        light: &Light,
        background: Vec3,
        out: &mut Target,
    ) -> Result<(), RenderError> {
        validate(mesh, Some(texture), cam, out)?;
        let n = mesh.positions.len();
        self.normals.resize(n, Vec3::ZERO);
        self.rows.resize(cam.width as usize);
        let old_box = out.begin(background);
        let region = self.rasterise(mesh, cam, cam_from_model, out);
        vertex_normals(&self.vcam, mesh.triangles, &mut self.normals);
        let width = out.width as usize;
        let inp = ShadeInput {
            mesh,
            sampler: Sampler::new(texture),
            cam,
            light,
            normals: &self.normals,
            background,
        };
        let covered = raster::shade(
            &inp,
            region,
            width,
            &mut self.rows,
            &mut out.color,
            &mut out.depth,
            &out.tri_id,
            &mut out.bary,
        );
        out.finish(old_box, region, covered);
        Ok(())
    }

    /// Renders only the depth, triangle ids and barycentrics of `mesh` (the same values as
    /// [`Renderer::render`]'s), for visibility tests: no vertex normals, texture or shading.
    /// The target's colour is left stale until its next full render.
    pub fn render_depth(
        &mut self,
        mesh: &MeshRef,
        cam: &Camera,
        cam_from_model: &Pose,
        out: &mut Target,
    ) -> Result<(), RenderError> {
        validate(mesh, None, cam, out)?;
        let old_box = out.begin_depth();
        let region = self.rasterise(mesh, cam, cam_from_model, out);
        let width = out.width as usize;
        let covered =
            raster::finish_depth(region, width, &mut out.depth, &out.tri_id, &mut out.bary);
        out.finish(old_box, region, covered);
        Ok(())
    }

    /// What both renders share: `mesh` into camera space and onto the screen, rasterised into
    /// `out`'s depth, triangle ids and barycentrics (after `out`'s `begin`). Returns the region
    /// rasterised.
    fn rasterise(
        &mut self,
        mesh: &MeshRef,
        cam: &Camera,
        cam_from_model: &Pose,
        out: &mut Target,
    ) -> raster::PixelBox {
        let n = mesh.positions.len();
        self.vcam.resize(n, Vec3::ZERO);
        self.proj.resize(n, Vec2::ZERO);
        self.screen.resize(n, ScreenVertex::default());
        self.flags.resize(mesh.triangles.len(), 0);
        raster::transform(
            mesh.positions,
            cam,
            cam_from_model,
            &mut self.vcam,
            &mut self.proj,
            &mut self.screen,
        );
        raster::rasterise(
            mesh,
            &self.vcam,
            &self.screen,
            &mut self.flags,
            out.width as usize,
            out.height as usize,
            &mut out.depth,
            &mut out.tri_id,
            &mut out.bary,
        )
    }

    /// Renders face parameters `p`: their shape (into the caller's `shape` buffer), lit by
    /// `p.light` and posed by `p.pose`, with `texture` (an instance of `p.texture`).
    #[allow(clippy::too_many_arguments)]
    pub fn render_face(
        &mut self,
        model: &crate::model::FaceModel,
        p: &crate::model::FaceParams,
        shape: &mut Vec<Vec3>,
        texture: &Texture,
        cam: &Camera,
        background: Vec3,
        out: &mut Target,
    ) -> Result<(), RenderError> {
        model.shape_of(p, shape);
        self.render(
            &MeshRef::of(model, shape),
            texture,
            cam,
            &p.pose,
            &p.light,
            background,
            out,
        )
    }

    /// Camera-space vertex positions (cm) of the last render.
    pub fn vertices_cam(&self) -> &[Vec3] {
        &self.vcam
    }

    /// Unit angle-weighted vertex normals in camera space of the last render (zero for a vertex
    /// without a non-degenerate triangle).
    pub fn normals_cam(&self) -> &[Vec3] {
        &self.normals
    }

    /// Projected pixel coordinates of the vertices of the last render (meaningless for vertices
    /// with camera z below [`NEAR_CM`]).
    pub fn projected(&self) -> &[Vec2] {
        &self.proj
    }

    /// Per-triangle bits [`TRI_FRONT`] and [`TRI_RASTERISED`] of the last render.
    pub fn triangle_flags(&self) -> &[u8] {
        &self.flags
    }
}

fn validate(
    mesh: &MeshRef,
    texture: Option<&Texture>,
    cam: &Camera,
    out: &Target,
) -> Result<(), RenderError> {
    if out.width != cam.width || out.height != cam.height {
        return Err(RenderError::TargetSize {
            expected_width: cam.width,
            expected_height: cam.height,
            got_width: out.width,
            got_height: out.height,
        });
    }
    let np = out.len();
    for (buffer, got) in [
        ("color", out.color.len()),
        ("depth", out.depth.len()),
        ("tri_id", out.tri_id.len()),
        ("bary", out.bary.len()),
    ] {
        if got != np {
            return Err(RenderError::TargetBuffer {
                buffer,
                expected: np,
                got,
            });
        }
    }
    let nv = mesh.positions.len();
    let nt = mesh.triangles.len();
    for (slice, per, expected, got) in [
        ("uv", "vertex", nv, mesh.uv.len()),
        ("albedo", "vertex", nv, mesh.albedo.len()),
        ("tri_material", "triangle", nt, mesh.tri_material.len()),
    ] {
        if got != expected {
            return Err(RenderError::MeshLength {
                slice,
                per,
                expected,
                got,
            });
        }
    }
    // Find the largest index first (fast, vectorisable); locate the culprit only on failure.
    let max = mesh
        .triangles
        .iter()
        .map(|t| t[0].max(t[1]).max(t[2]))
        .max()
        .unwrap_or(0);
    if nt > 0 && max as usize >= nv {
        for (triangle, t) in mesh.triangles.iter().enumerate() {
            if let Some(&vertex) = t.iter().find(|&&i| i as usize >= nv) {
                return Err(RenderError::IndexOutOfRange {
                    triangle,
                    vertex,
                    n_vertices: nv,
                });
            }
        }
    }
    let textured = mesh.tri_material.contains(&Material::Face);
    if let Some(texture) = texture.filter(|_| textured)
        && (texture.width < 2
            || texture.height < 2
            || texture.texels.len() != texture.width * texture.height)
    {
        return Err(RenderError::Texture {
            width: texture.width,
            height: texture.height,
            texels: texture.texels.len(),
        });
    }
    Ok(())
}

/// Projected landmarks of `model` (shape `shape`, pose `pose`) and their visibility in the render
/// `target` of that state: inside the image, on a triangle facing the camera, and not behind
/// another surface (depth within 0.5 cm of the rendered depth at the nearest pixel).
pub fn landmarks(
    model: &crate::model::FaceModel,
    shape: &[Vec3],
    pose: &Pose,
    cam: &Camera,
    target: &Target,
    px: &mut [Vec2],
    visible: &mut [bool],
) {
    for (k, l) in model
        .landmarks
        .iter()
        .enumerate()
        .take(px.len().min(visible.len()))
    {
        let x = pose.apply(model.surface_point(l, shape));
        let p = cam.project(x);
        px[k] = p;
        let t = model.triangles[l.triangle as usize].map(|v| pose.apply(shape[v as usize]));
        let n = (t[1] - t[0]).cross(t[2] - t[0]);
        let (ix, iy) = (p.x.round(), p.y.round());
        let inside = ix >= 0.0 && iy >= 0.0 && ix < cam.width as f32 && iy < cam.height as f32;
        visible[k] = inside
            && n.dot(x) < 0.0
            && target.depth[iy as usize * cam.width as usize + ix as usize] >= x.z - 0.5;
    }
}
