//! The statistical face model: types, evaluation and the binary file format. A leaf: it imports
//! nothing else from the crate.
//!
//! A face instance is `vertex = mean + sum_k w_id[k] * identity[k] + sum_j w_expr[j] * expression[j]`,
//! followed by a rigid rotation of each eyeball about its centre (the gaze). Units are centimetres in
//! ICT's model axes (x to the subject's left, y up, z out of the face); see [`params`].
//! The colour of a face is the texture map `mean + sum_k w_tex[k] * sigma[k] * mode[k]` on the
//! [`Material::Face`] triangles, and painted per-vertex albedo on eyes and mouth interior.

pub mod format;
pub mod params;

use glam::{Mat3, Vec2, Vec3};
pub use params::{Euler, FACE_CENTRE, FRONTAL, FaceParams, Gaze, Light, Pose, rotation_angle_deg};

/// The number of vertices of the reduced tracking model.
pub const N_VERTICES: usize = 735;
/// The number of iBUG-68 landmarks.
pub const N_LANDMARKS: usize = 68;

/// How a triangle gets its albedo.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Material {
    /// Skin: sampled from the texture map at the interpolated UV.
    Face = 0,
    /// Eyeball white: painted per-vertex albedo.
    Sclera = 1,
    /// Iris and pupil: painted per-vertex albedo.
    Iris = 2,
    /// Mouth interior: painted per-vertex albedo.
    Mouth = 3,
}

impl Material {
    pub fn from_u8(v: u8) -> Option<Material> {
        match v {
            0 => Some(Material::Face),
            1 => Some(Material::Sclera),
            2 => Some(Material::Iris),
            3 => Some(Material::Mouth),
            _ => None,
        }
    }
}

/// The eyeLook* blendshapes, which only move the lids, follow the gaze: per eye (the subject's
/// left first) the shapes toward +yaw, toward -yaw, down (+pitch) and up (-pitch).
pub const LID_NAMES: [[&str; 4]; 2] = [
    [
        "eyeLookOut_L",
        "eyeLookIn_L",
        "eyeLookDown_L",
        "eyeLookUp_L",
    ],
    [
        "eyeLookIn_R",
        "eyeLookOut_R",
        "eyeLookDown_R",
        "eyeLookUp_R",
    ],
];
/// Gaze yaw at which the eyeLookIn/Out lid shapes reach 1, degrees.
pub const LID_YAW_FULL_DEG: f32 = 30.0;
/// Gaze pitch at which the eyeLookUp/Down lid shapes reach 1, degrees.
pub const LID_PITCH_FULL_DEG: f32 = 25.0;

/// The lid weights of one eye's gaze `[yaw, pitch]` (degrees), in [`LID_NAMES`] order:
/// `|yaw| / LID_YAW_FULL_DEG` on the side it looks to, `|pitch| / LID_PITCH_FULL_DEG`, in [0, 1].
pub fn lid_weights(gaze: [f32; 2]) -> [f32; 4] {
    let (y, p) = (gaze[0] / LID_YAW_FULL_DEG, gaze[1] / LID_PITCH_FULL_DEG);
    [
        y.clamp(0.0, 1.0),
        (-y).clamp(0.0, 1.0),
        p.clamp(0.0, 1.0),
        (-p).clamp(0.0, 1.0),
    ]
}

/// Derivatives of [`lid_weights`] by yaw and by pitch (per degree), one-sided at 0.
pub fn lid_weight_derivatives(gaze: [f32; 2]) -> [[f32; 2]; 4] {
    let (y, p) = (gaze[0] / LID_YAW_FULL_DEG, gaze[1] / LID_PITCH_FULL_DEG);
    let (dy, dp) = (1.0 / LID_YAW_FULL_DEG, 1.0 / LID_PITCH_FULL_DEG);
    [
        [if (0.0..1.0).contains(&y) { dy } else { 0.0 }, 0.0],
        [if (-1.0..0.0).contains(&y) { -dy } else { 0.0 }, 0.0],
        [0.0, if (0.0..1.0).contains(&p) { dp } else { 0.0 }],
        [0.0, if (-1.0..0.0).contains(&p) { -dp } else { 0.0 }],
    ]
}

/// A point on the mesh: a triangle and barycentric weights of its three corners.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfacePoint {
    pub triangle: u32,
    pub bary: [f32; 3],
}

/// One eyeball: a contiguous vertex range rotated about a centre that follows the shape modes.
#[derive(Clone, Debug, PartialEq)]
pub struct Eye {
    pub first: u32,
    pub count: u32,
    /// Centre of the mean face's eyeball, model cm.
    pub centre_mean: Vec3,
    /// How the centre moves per identity mode.
    pub centre_identity: Vec<Vec3>,
    /// How the centre moves per expression mode.
    pub centre_expression: Vec<Vec3>,
}

/// An RGB texture map (linear values in [0, 1]) covering the rectangle `uv_min..uv_max` of UV space.
/// Texel `(x, y)` has its centre at `u = uv_min.x + x * du`, `v = uv_max.y - y * dv` (rows go down in v),
/// with `du = (uv_max.x - uv_min.x) / (width - 1)`, likewise `dv`.
#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    pub width: usize,
    pub height: usize,
    pub uv_min: Vec2,
    pub uv_max: Vec2,
    pub texels: Vec<Vec3>,
}

impl Texture {
    pub fn new(width: usize, height: usize, uv_min: Vec2, uv_max: Vec2) -> Texture {
        Texture {
            width,
            height,
            uv_min,
            uv_max,
            texels: vec![Vec3::ZERO; width * height],
        }
    }

    /// Continuous texel coordinates of a UV point.
    #[inline]
    pub fn texel_coords(&self, uv: Vec2) -> Vec2 {
        let sx = (self.width - 1) as f32 / (self.uv_max.x - self.uv_min.x);
        let sy = (self.height - 1) as f32 / (self.uv_max.y - self.uv_min.y);
        Vec2::new((uv.x - self.uv_min.x) * sx, (self.uv_max.y - uv.y) * sy)
    }

    /// UV of the centre of texel `(x, y)`.
    #[inline]
    pub fn texel_uv(&self, x: usize, y: usize) -> Vec2 {
        let du = (self.uv_max.x - self.uv_min.x) / (self.width - 1) as f32;
        let dv = (self.uv_max.y - self.uv_min.y) / (self.height - 1) as f32;
        Vec2::new(self.uv_min.x + x as f32 * du, self.uv_max.y - y as f32 * dv)
    }

    /// Bilinear sample at a UV point (clamped to the map), with the gradient with respect to
    /// texel coordinates `(d/dx, d/dy)`.
    #[inline]
    pub fn sample(&self, uv: Vec2) -> (Vec3, Vec3, Vec3) {
        self.sample_cell(self.bilinear_cell(self.texel_coords(uv)))
    }

    /// The bilinear cell of continuous texel coordinates `p`, clamped to the map: the index of
    /// its top-left texel and the fractions toward the next column and row.
    #[inline]
    pub fn bilinear_cell(&self, p: Vec2) -> (usize, f32, f32) {
        let maxx = (self.width - 1) as f32;
        let maxy = (self.height - 1) as f32;
        let x = p.x.clamp(0.0, maxx - 1e-3);
        let y = p.y.clamp(0.0, maxy - 1e-3);
        let x0 = x as usize;
        let y0 = y as usize;
        (y0 * self.width + x0, x - x0 as f32, y - y0 as f32)
    }

    /// [`Texture::sample`] in a cell of [`Texture::bilinear_cell`].
    #[inline]
    pub fn sample_cell(&self, (i, fx, fy): (usize, f32, f32)) -> (Vec3, Vec3, Vec3) {
        let a = self.texels[i];
        let b = self.texels[i + 1];
        let c = self.texels[i + self.width];
        let d = self.texels[i + self.width + 1];
        let top = a + (b - a) * fx;
        let bot = c + (d - c) * fx;
        let val = top + (bot - top) * fy;
        let ddx = (b - a) * (1.0 - fy) + (d - c) * fy;
        let ddy = bot - top;
        (val, ddx, ddy)
    }
}

/// The PCA texture model: `texels = mean + sum_k w[k] * sigma[k] * modes[k]`, weights unit variance.
#[derive(Clone, Debug, PartialEq)]
pub struct TextureModel {
    pub mean: Texture,
    /// Standard deviation of each mode's coefficient in the training set.
    pub sigma: Vec<f32>,
    /// Unit-norm modes, `modes[k]` has `width * height` texels.
    pub modes: Vec<Vec<Vec3>>,
    /// Fraction of the training variance each mode explains.
    pub explained: Vec<f32>,
}

impl TextureModel {
    /// Writes the texture of weights `w` (missing weights count as zero) into `out`, which must have
    /// the mean's size.
    pub fn instance(&self, w: &[f32], out: &mut Texture) {
        out.width = self.mean.width;
        out.height = self.mean.height;
        out.uv_min = self.mean.uv_min;
        out.uv_max = self.mean.uv_max;
        out.texels.clear();
        out.texels.extend_from_slice(&self.mean.texels);
        for (k, mode) in self.modes.iter().enumerate() {
            let s = w.get(k).copied().unwrap_or(0.0) * self.sigma[k];
            if s == 0.0 {
                continue;
            }
            for (o, m) in out.texels.iter_mut().zip(mode) {
                *o += *m * s;
            }
        }
        for o in out.texels.iter_mut() {
            *o = o.clamp(Vec3::ZERO, Vec3::ONE);
        }
    }
}

impl FaceModel {
    /// [`TextureModel::instance`] from the byte modes of [`FaceModel::fit_layout`], summed in
    /// blocks of texels that stay in L1: the same texture for a model read from a file, up to
    /// f32 rounding (`tests/model.rs` checks the two against each other), in about a third of
    /// the time.
    pub fn texture_instance(&self, w: &[f32], out: &mut Texture) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { self.texture_instance_avx2(w, out) };
            return;
        }
        self.texture_instance_impl(w, out);
    }

    /// [`FaceModel::texture_instance`] compiled for AVX2 (8 lanes for the byte-mode sums; the
    /// same values: Rust never contracts a multiply and an add).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn texture_instance_avx2(&self, w: &[f32], out: &mut Texture) {
        self.texture_instance_impl(w, out);
    }

    #[inline(always)]
    fn texture_instance_impl(&self, w: &[f32], out: &mut Texture) {
        const BLOCK: usize = 256;
        let tex = &self.texture;
        let fl = self.fit_layout();
        out.width = tex.mean.width;
        out.height = tex.mean.height;
        out.uv_min = tex.mean.uv_min;
        out.uv_max = tex.mean.uv_max;
        out.texels.clear();
        out.texels.resize(tex.mean.texels.len(), Vec3::ZERO);
        let weight = |k: usize| w.get(k).copied().unwrap_or(0.0) * tex.sigma[k];
        let base: f32 = (0..tex.modes.len())
            .map(|k| weight(k) * fl.texture_offset[k])
            .sum();
        let mut buf = [0.0f32; 3 * BLOCK];
        for (bi, (chunk, mean)) in out
            .texels
            .chunks_mut(BLOCK)
            .zip(tex.mean.texels.chunks(BLOCK))
            .enumerate()
        {
            let n = chunk.len();
            let buf = &mut buf[..3 * n];
            for (b, m) in buf.chunks_exact_mut(3).zip(mean) {
                b.copy_from_slice(&(*m + Vec3::splat(base)).to_array());
            }
            for (k, bytes) in fl.texture_bytes.iter().enumerate() {
                let s = weight(k) * fl.texture_scale[k];
                if s == 0.0 {
                    continue;
                }
                let q = &bytes[3 * BLOCK * bi..3 * BLOCK * bi + 3 * n];
                for (b, &q) in buf.iter_mut().zip(q) {
                    *b += s * q as f32;
                }
            }
            for (o, b) in chunk.iter_mut().zip(buf.chunks_exact(3)) {
                *o = Vec3::new(b[0], b[1], b[2]).clamp(Vec3::ZERO, Vec3::ONE);
            }
        }
    }
}

/// The reduced statistical face model.
#[derive(Clone, Debug, PartialEq)]
pub struct FaceModel {
    /// Mean (neutral) vertex positions, cm.
    pub mean: Vec<Vec3>,
    /// Identity modes, `identity[k][v]`; weights unit variance.
    pub identity: Vec<Vec<Vec3>>,
    /// Expression blendshapes, `expression[j][v]`; weights in [0, 1].
    pub expression: Vec<Vec<Vec3>>,
    /// ICT/ARKit names of the expression blendshapes (`_L`/`_R` = the subject's left/right).
    pub expression_names: Vec<String>,
    /// Triangles, counter-clockwise seen from outside.
    pub triangles: Vec<[u16; 3]>,
    pub tri_material: Vec<Material>,
    /// Texture coordinates per vertex (used on `Material::Face` triangles).
    pub uv: Vec<Vec2>,
    /// Painted albedo per vertex (used on the other materials).
    pub albedo: Vec<Vec3>,
    /// `[left, right]` eyeballs (the subject's left first).
    pub eyes: [Eye; 2],
    /// The 68 iBUG landmarks as surface points.
    pub landmarks: Vec<SurfacePoint>,
    pub texture: TextureModel,
    /// For each vertex, its index in the ICT-FaceKit source mesh (provenance).
    pub source_index: Vec<u32>,
    /// Attribution of the data the model was built from.
    pub credits: String,
    /// The modes as the fitter reads them, made on first use ([`FaceModel::fit_layout`]).
    pub derived: Derived,
}

/// The modes in the layouts the fitter's hot loops read; copies of the mode-major arrays.
///
/// By vertex (by texel): the Jacobian reads every free mode at the three vertices (four texels)
/// of a pixel, which this layout makes contiguous runs instead of one scattered read per mode;
/// the identity and texture modes are split by axis (channel) as well, so that the Jacobian's
/// loops over the modes are plain `f32` slices the compiler vectorises. As bytes: a texture
/// instance reads every texel of every free mode, and bytes are a quarter of the f32 modes'
/// memory traffic.
#[derive(Clone, Debug, PartialEq)]
pub struct FitLayout {
    pub n_identity: usize,
    /// `identity[(3 v + axis) * n_identity + k]`: axis `x, y, z` of vertex `v` in mode `k`, cm.
    pub identity: Vec<f32>,
    pub n_expression: usize,
    /// `expression[v * n_expression + j]`, cm.
    pub expression: Vec<Vec3>,
    /// The same by axis, `expression_axes[(3 v + axis) * n_expression + j]`, cm: the modes of
    /// one vertex and axis side by side, for the Jacobian's vector lanes.
    pub expression_axes: Vec<f32>,
    /// Expression modes that move any vertex of each triangle (by more than [`MODE_EPS_CM`]).
    pub tri_expr: Vec<Vec<u16>>,
    /// The same without the lid shapes ([`FaceModel::lid_indices`], which the gaze drives), and
    /// the lid shapes among them as `(expression, eye, lid slot)`: sorted out once here rather
    /// than against the eight lid indices for every mode of every pixel (a third of the
    /// tracking Jacobian's time), and once per model rather than once per fitter (half the
    /// set-up time of a tracking run's stages).
    pub tri_free_expr: Vec<Vec<u16>>,
    pub tri_lids: Vec<Vec<(u16, u8, u8)>>,
    /// For each vertex: 0 = not an eyeball, 1 = the left eye, 2 = the right eye.
    pub eye_of: Vec<u8>,
    pub n_texture: usize,
    /// `texture[(3 t + c) * n_texture + k]`: the byte of channel `c` of texel `t` in mode `k`,
    /// so that the mode times its sigma is `texture_base[k] + texture_step[k] * byte`.
    pub texture: Vec<u8>,
    pub texture_base: Vec<f32>,
    pub texture_step: Vec<f32>,
    /// Texture mode `k` as `offset[k] + scale[k] * bytes[k][3 t + c]` (the model file's
    /// quantisation, [`format::quantise_mode`], so exact for a model read from a file).
    pub texture_offset: Vec<f32>,
    pub texture_scale: Vec<f32>,
    pub texture_bytes: Vec<Vec<u8>>,
}

impl FitLayout {
    fn of(m: &FaceModel) -> FitLayout {
        fn interleave(modes: &[Vec<Vec3>], n: usize) -> Vec<Vec3> {
            let k = modes.len();
            let mut out = vec![Vec3::ZERO; n * k];
            for (j, mode) in modes.iter().enumerate() {
                for (v, d) in mode.iter().enumerate() {
                    out[v * k + j] = *d;
                }
            }
            out
        }
        fn by_axis(modes: &[Vec<Vec3>], n: usize) -> Vec<f32> {
            let k = modes.len();
            let mut out = vec![0.0; 3 * n * k];
            for (j, mode) in modes.iter().enumerate() {
                for (v, d) in mode.iter().enumerate() {
                    for a in 0..3 {
                        out[(3 * v + a) * k + j] = d[a];
                    }
                }
            }
            out
        }
        let tri_expr: Vec<Vec<u16>> = m
            .triangles
            .iter()
            .map(|t| {
                (0..m.expression.len() as u16)
                    .filter(|&j| {
                        t.iter()
                            .any(|&v| m.expression[j as usize][v as usize].length() > MODE_EPS_CM)
                    })
                    .collect()
            })
            .collect();
        let lids = m.lid_indices();
        let lid_slot = |j: u16| -> Option<(u8, u8)> {
            let lids = lids?;
            lids.iter().enumerate().find_map(|(e, idx)| {
                idx.iter()
                    .position(|&k| k == j as usize)
                    .map(|k| (e as u8, k as u8))
            })
        };
        let tri_free_expr = tri_expr
            .iter()
            .map(|js| {
                js.iter()
                    .copied()
                    .filter(|&j| lid_slot(j).is_none())
                    .collect()
            })
            .collect();
        // (The lid names are distinct: a mode holds one slot at most.)
        let tri_lids = tri_expr
            .iter()
            .map(|js| {
                js.iter()
                    .filter_map(|&j| lid_slot(j).map(|(e, k)| (j, e, k)))
                    .collect()
            })
            .collect();
        let mut eye_of = vec![0u8; m.n_vertices()];
        for (e, eye) in m.eyes.iter().enumerate() {
            for v in eye.first..eye.first + eye.count {
                eye_of[v as usize] = e as u8 + 1;
            }
        }
        let tex = &m.texture;
        let (mut texture_offset, mut texture_scale, mut texture_bytes) = (vec![], vec![], vec![]);
        for mode in &tex.modes {
            let (o, s, b) = format::quantise_mode(mode);
            texture_offset.push(o);
            texture_scale.push(s);
            texture_bytes.push(b);
        }
        let nt = texture_bytes.len();
        let n_texels = tex.mean.texels.len();
        let mut texture = vec![0u8; 3 * n_texels * nt];
        for (k, bytes) in texture_bytes.iter().enumerate() {
            for (i, &b) in bytes.iter().enumerate() {
                texture[i * nt + k] = b; // i = 3 t + c
            }
        }
        let texture_base = (0..nt).map(|k| tex.sigma[k] * texture_offset[k]).collect();
        let texture_step = (0..nt).map(|k| tex.sigma[k] * texture_scale[k]).collect();
        FitLayout {
            texture,
            texture_base,
            texture_step,
            texture_offset,
            texture_scale,
            texture_bytes,
            n_identity: m.identity.len(),
            identity: by_axis(&m.identity, m.n_vertices()),
            n_expression: m.expression.len(),
            expression: interleave(&m.expression, m.n_vertices()),
            expression_axes: by_axis(&m.expression, m.n_vertices()),
            tri_expr,
            tri_free_expr,
            tri_lids,
            eye_of,
            n_texture: nt,
        }
    }
}

/// A threshold (cm) under which a blendshape is taken not to move a vertex.
pub const MODE_EPS_CM: f32 = 1e-3;

/// A cache derived from the rest of the model: equal to any other (it carries no information of
/// its own), and reset by [`FaceModel::reset_derived`] when the modes change.
#[derive(Clone, Default)]
pub struct Derived(std::sync::OnceLock<FitLayout>);

impl PartialEq for Derived {
    fn eq(&self, _: &Derived) -> bool {
        true
    }
}

impl std::fmt::Debug for Derived {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Derived")
    }
}

impl FaceModel {
    pub fn n_vertices(&self) -> usize {
        self.mean.len()
    }

    /// The modes as the fitter's hot loops read them, made on the first call (copies of about
    /// 7.5 MB).
    pub fn fit_layout(&self) -> &FitLayout {
        self.derived.0.get_or_init(|| FitLayout::of(self))
    }

    /// Drops the [`FaceModel::fit_layout`] copy; to be called after changing the modes.
    pub fn reset_derived(&mut self) {
        self.derived = Derived::default();
    }

    /// Expression indices of [`LID_NAMES`], if the model has them all.
    pub fn lid_indices(&self) -> Option<[[usize; 4]; 2]> {
        let mut out = [[0usize; 4]; 2];
        for (e, names) in LID_NAMES.iter().enumerate() {
            for (k, n) in names.iter().enumerate() {
                out[e][k] = self.expression_index(n)?;
            }
        }
        Some(out)
    }

    /// Sets the lid blendshapes of `expression` from the gaze ([`lid_weights`]).
    pub fn set_lids_from_gaze(&self, gaze_deg: &Gaze, expression: &mut [f32]) {
        if let Some(lids) = self.lid_indices() {
            for (e, idx) in lids.iter().enumerate() {
                for (&j, w) in idx.iter().zip(lid_weights(gaze_deg[e])) {
                    if let Some(v) = expression.get_mut(j) {
                        *v = w;
                    }
                }
            }
        }
    }

    /// Index of an expression by its ICT name.
    pub fn expression_index(&self, name: &str) -> Option<usize> {
        self.expression_names.iter().position(|n| n == name)
    }

    /// Vertex positions (model cm) for the given weights, written into `out` (resized to the
    /// vertex count; no allocation once it has that size). Missing weights count as zero.
    pub fn shape(
        &self,
        identity: &[f32],
        expression: &[f32],
        gaze_deg: &Gaze,
        out: &mut Vec<Vec3>,
    ) {
        self.identity_shape(identity, out);
        self.finish_shape(identity, expression, gaze_deg, out);
    }

    /// The first half of [`FaceModel::shape`]: the mean plus the identity modes. A caller that
    /// renders one identity many times keeps this and finishes copies of it.
    pub fn identity_shape(&self, identity: &[f32], out: &mut Vec<Vec3>) {
        out.clear();
        out.extend_from_slice(&self.mean);
        add_modes(&self.identity, identity, out);
    }

    /// The second half of [`FaceModel::shape`]: adds the expressions to `out` (an
    /// [`FaceModel::identity_shape`] of `identity`) and turns the eyes.
    pub fn finish_shape(
        &self,
        identity: &[f32],
        expression: &[f32],
        gaze_deg: &Gaze,
        out: &mut [Vec3],
    ) {
        add_modes(&self.expression, expression, out);
        for (e, eye) in self.eyes.iter().enumerate() {
            let centre = self.eye_centre(e, identity, expression);
            let r: Mat3 = params::gaze_rotation(gaze_deg[e][0], gaze_deg[e][1]);
            let range = eye.first as usize..(eye.first + eye.count) as usize;
            for p in &mut out[range] {
                *p = centre + r * (*p - centre);
            }
        }
    }

    /// Centre of eyeball `e` (0: the subject's left) for the given weights.
    pub fn eye_centre(&self, e: usize, identity: &[f32], expression: &[f32]) -> Vec3 {
        let eye = &self.eyes[e];
        let mut c = eye.centre_mean;
        for (w, d) in identity.iter().zip(&eye.centre_identity) {
            c += *d * *w;
        }
        for (w, d) in expression.iter().zip(&eye.centre_expression) {
            c += *d * *w;
        }
        c
    }

    /// The mean face with this model's modes (all weights 0), frontal, `distance_cm` in front
    /// of the camera, default light: [`FaceParams::neutral`] sized for the model.
    pub fn neutral_params(&self, distance_cm: f32) -> FaceParams {
        FaceParams::neutral(
            self.identity.len(),
            self.expression.len(),
            self.texture.modes.len(),
            distance_cm,
        )
    }

    /// Shape of a full parameter set.
    pub fn shape_of(&self, p: &FaceParams, out: &mut Vec<Vec3>) {
        self.shape(&p.identity, &p.expression, &p.gaze_deg, out);
    }

    /// A landmark's position given the vertex positions.
    pub fn surface_point(&self, sp: &SurfacePoint, positions: &[Vec3]) -> Vec3 {
        let t = self.triangles[sp.triangle as usize];
        positions[t[0] as usize] * sp.bary[0]
            + positions[t[1] as usize] * sp.bary[1]
            + positions[t[2] as usize] * sp.bary[2]
    }
}

fn add_modes(modes: &[Vec<Vec3>], weights: &[f32], out: &mut [Vec3]) {
    // Over flat f32 slices, so that the loop vectorises: the same products and sums, component
    // by component, as `*o += *d * w` on each Vec3.
    let out = flat_mut(out);
    for (mode, &w) in modes.iter().zip(weights) {
        if w == 0.0 {
            continue;
        }
        for (o, d) in out.iter_mut().zip(flat(mode)) {
            *o += *d * w;
        }
    }
}

/// The components of `v`, `x y z` of each in turn.
fn flat(v: &[Vec3]) -> &[f32] {
    // SAFETY: `Vec3` is `#[repr(C)]` of three `f32` (size 12, alignment 4, no padding), so a
    // slice of `n` of them is `3 n` contiguous, initialised, aligned `f32`.
    unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<f32>(), 3 * v.len()) }
}

/// [`flat`], mutable.
fn flat_mut(v: &mut [Vec3]) -> &mut [f32] {
    // SAFETY: as in `flat`; the borrow of `v` is carried by the result.
    unsafe { std::slice::from_raw_parts_mut(v.as_mut_ptr().cast::<f32>(), 3 * v.len()) }
}

/// The model shipped inside the binary (built by `facetrack model build`).
pub static EMBEDDED_MODEL: &[u8] = include_bytes!("facetrack.ftm");

/// Decodes the embedded model.
pub fn embedded() -> Result<FaceModel, format::FormatError> {
    format::decode(EMBEDDED_MODEL, "<embedded model>")
}
