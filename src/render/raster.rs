//! The inner loops: vertex transform, vertex normals, triangle setup and rasterisation, and the
//! deferred shading pass.

use glam::{Vec2, Vec3, Vec3A};

use super::target::NO_TRIANGLE;
use super::{Camera, MeshRef, NEAR_CM, TRI_FRONT, TRI_RASTERISED};
use crate::model::{Light, Material, Pose, Texture};

/// Sub-pixel precision of the snapped screen coordinates used for coverage.
pub(super) const SUBPIXEL_BITS: u32 = 8;
const ONE: i64 = 1 << SUBPIXEL_BITS;
/// Triangles with a vertex projecting further than this from the image (pixels) are skipped, which
/// keeps the fixed-point edge functions far from overflow.
pub(super) const GUARD_PX: f32 = 16384.0;

/// A vertex after projection: snapped pixel coordinates, `1 / z`, and whether it may be drawn.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct ScreenVertex {
    pub x: i32,
    pub y: i32,
    pub inv_z: f32,
    /// In front of the near plane and inside the guard band.
    pub ok: bool,
}

/// Half-open pixel box.
#[derive(Clone, Copy, Debug)]
pub(super) struct PixelBox {
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
}

impl PixelBox {
    pub const EMPTY: PixelBox = PixelBox {
        x0: usize::MAX,
        y0: usize::MAX,
        x1: 0,
        y1: 0,
    };

    #[inline]
    pub fn is_empty(&self) -> bool {
        self.x0 >= self.x1 || self.y0 >= self.y1
    }

    #[inline]
    pub fn union(&mut self, o: &PixelBox) {
        self.x0 = self.x0.min(o.x0);
        self.y0 = self.y0.min(o.y0);
        self.x1 = self.x1.max(o.x1);
        self.y1 = self.y1.max(o.y1);
    }
}

/// Camera-space positions, projections and screen vertices.
pub(super) fn transform(
    positions: &[Vec3],
    cam: &Camera,
    pose: &Pose,
    vcam: &mut [Vec3],
    proj: &mut [Vec2],
    screen: &mut [ScreenVertex],
) {
    let scale = ONE as f32;
    let lim = GUARD_PX;
    let (w, h) = (cam.width as f32, cam.height as f32);
    for (((p, vc), pr), sv) in positions
        .iter()
        .zip(vcam.iter_mut())
        .zip(proj.iter_mut())
        .zip(screen.iter_mut())
    {
        let c = pose.apply(*p);
        *vc = c;
        let inv_z = 1.0 / c.z;
        let q = Vec2::new(cam.fx * c.x * inv_z + cam.cx, cam.fy * c.y * inv_z + cam.cy);
        *pr = q;
        let ok = c.z >= NEAR_CM && q.x > -lim && q.x < w + lim && q.y > -lim && q.y < h + lim;
        *sv = ScreenVertex {
            x: (q.x * scale).round() as i32,
            y: (q.y * scale).round() as i32,
            inv_z,
            ok,
        };
    }
}

/// The per-triangle edge setup in fixed point.
struct Edge {
    /// Value (biased by the fill rule) at the box's first pixel.
    start: i64,
    /// Steps per pixel in x and y.
    step_x: i64,
    step_y: i64,
    /// The fill-rule bias: 0 for top-left edges, 1 otherwise; `F = biased + bias`.
    bias: i64,
    /// `1 / step_x` (0 for horizontal edges).
    inv_step_x: f64,
}

/// `F(p) = (p - a) x (b - a)` (positive inside a triangle that is counter-clockwise on screen
/// as the viewer sees it, i.e. negative signed area in y-down pixel coordinates), evaluated at
/// pixel `(px, py)` (fixed point), with the top-left fill rule.
#[inline]
fn edge(a: &ScreenVertex, b: &ScreenVertex, px: i64, py: i64) -> Edge {
    let dx = b.x as i64 - a.x as i64;
    let dy = b.y as i64 - a.y as i64;
    let f = (px - a.x as i64) * dy - (py - a.y as i64) * dx;
    // The gradient (dy, -dx) points inside: a left edge has it pointing right (dy > 0), a top
    // edge (horizontal) has it pointing down (dx < 0).
    let top_left = dy > 0 || (dy == 0 && dx < 0);
    let bias = if top_left { 0 } else { 1 };
    Edge {
        start: f - bias,
        step_x: dy * ONE,
        step_y: -dx * ONE,
        bias,
        inv_step_x: if dy == 0 {
            0.0
        } else {
            1.0 / (dy * ONE) as f64
        },
    }
}

/// Draws the visible triangles into the depth/id/bary buffers. The depth buffer holds `-1/z`
/// while rasterising (so `+inf` still means empty and smaller is nearer) and `bary` holds the
/// screen-linear `b_k / z_k`; [`shade`] turns both into their final values.
/// Returns the union of the rasterised triangles' pixel boxes.
#[allow(clippy::too_many_arguments)]
pub(super) fn rasterise(
    mesh: &MeshRef,
    vcam: &[Vec3],
    screen: &[ScreenVertex],
    flags: &mut [u8],
    width: usize,
    height: usize,
    depth: &mut [f32],
    tri_id: &mut [u32],
    bary: &mut [[f32; 3]],
) -> PixelBox {
    let mut all = PixelBox::EMPTY;
    if width == 0 || height == 0 {
        flags.fill(0);
        return all;
    }
    for (t, (tri, flag)) in mesh.triangles.iter().zip(flags.iter_mut()).enumerate() {
        *flag = 0;
        let [i0, i1, i2] = tri.map(usize::from);
        let (s0, s1, s2) = (&screen[i0], &screen[i1], &screen[i2]);
        if !(s0.ok && s1.ok && s2.ok) {
            continue;
        }
        let (a, b, c) = (vcam[i0], vcam[i1], vcam[i2]);
        // Back-facing when the face normal points away from the camera.
        if (b - a).cross(c - a).dot(a + b + c) >= 0.0 {
            continue;
        }
        *flag = TRI_FRONT;
        // Twice the (positive) screen area in fixed point; snapping may flip tiny triangles.
        let area = (s0.x as i64 - s1.x as i64) * (s2.y as i64 - s1.y as i64)
            - (s0.y as i64 - s1.y as i64) * (s2.x as i64 - s1.x as i64);
        if area <= 0 {
            continue;
        }
        let min_x = s0.x.min(s1.x).min(s2.x) as i64;
        let max_x = s0.x.max(s1.x).max(s2.x) as i64;
        let min_y = s0.y.min(s1.y).min(s2.y) as i64;
        let max_y = s0.y.max(s1.y).max(s2.y) as i64;
        // Pixels whose centre lies in [min, max]: ceil(min) ..= floor(max).
        let bx0 = ((min_x + ONE - 1) >> SUBPIXEL_BITS).max(0);
        let by0 = ((min_y + ONE - 1) >> SUBPIXEL_BITS).max(0);
        let bx1 = (max_x >> SUBPIXEL_BITS).min(width as i64 - 1);
        let by1 = (max_y >> SUBPIXEL_BITS).min(height as i64 - 1);
        if bx0 > bx1 || by0 > by1 {
            continue;
        }
        *flag |= TRI_RASTERISED;
        let px = bx0 << SUBPIXEL_BITS;
        let py = by0 << SUBPIXEL_BITS;
        let e0 = edge(s1, s2, px, py);
        let e1 = edge(s2, s0, px, py);
        let e2 = edge(s0, s1, px, py);
        let inv_area = 1.0 / area as f32;
        let k0 = s0.inv_z * inv_area;
        let k1 = s1.inv_z * inv_area;
        let k2 = s2.inv_z * inv_area;
        let (bx0, by0, bx1, by1) = (bx0 as usize, by0 as usize, bx1 as usize, by1 as usize);
        all.union(&PixelBox {
            x0: bx0,
            y0: by0,
            x1: bx1 + 1,
            y1: by1 + 1,
        });
        let id = t as u32;
        let n_cols = (bx1 - bx0 + 1) as i64;
        let (mut r0, mut r1, mut r2) = (e0.start, e1.start, e2.start);
        for y in by0..=by1 {
            // The exact run of covered columns of this row (convex: one run), so the loop below
            // tests nothing and mispredicts nothing.
            let (mut lo, mut hi) = (0i64, n_cols);
            clip_span(r0, e0.step_x, e0.inv_step_x, &mut lo, &mut hi);
            clip_span(r1, e1.step_x, e1.inv_step_x, &mut lo, &mut hi);
            clip_span(r2, e2.step_x, e2.inv_step_x, &mut lo, &mut hi);
            if lo < hi {
                let start = y * width + bx0 + lo as usize;
                let span = start..start + (hi - lo) as usize;
                let d_row = &mut depth[span.clone()];
                let t_row = &mut tri_id[span.clone()];
                let b_row = &mut bary[span];
                // b_k / z_k at the run's first pixel and per step (exact edge values, one rounding).
                let f0 = (r0 + e0.bias + e0.step_x * lo) as f32 * k0;
                let f1 = (r1 + e1.bias + e1.step_x * lo) as f32 * k1;
                let f2 = (r2 + e2.bias + e2.step_x * lo) as f32 * k2;
                let (s0, s1, s2) = (
                    e0.step_x as f32 * k0,
                    e1.step_x as f32 * k1,
                    e2.step_x as f32 * k2,
                );
                let mut j = 0.0f32;
                for ((d, tid), bc) in d_row.iter_mut().zip(t_row.iter_mut()).zip(b_row.iter_mut()) {
                    let l0 = f0 + j * s0;
                    let l1 = f1 + j * s1;
                    let l2 = f2 + j * s2;
                    j += 1.0;
                    let dn = -(l0 + l1 + l2);
                    if dn < *d {
                        *d = dn;
                        *tid = id;
                        *bc = [l0, l1, l2];
                    }
                }
            }
            r0 += e0.step_y;
            r1 += e1.step_y;
            r2 += e2.step_y;
        }
    }
    all
}

/// Narrows the step range `[lo, hi)` to the steps `j` with `g + a j >= 0`, `inv_a = 1 / a`
/// (any value when `a == 0`). An empty result has `hi <= lo`.
///
/// Exact and branch-free: the float estimate of the crossing `-g / a` (relative error ~2e-16 on
/// values below 2^48) is within one step of the answer where it matters, and one integer test
/// each way corrects it. Where it does not matter (the crossing is before the row starts) the
/// result is still on the correct side of 0.
#[inline(always)]
fn clip_span(g: i64, a: i64, inv_a: f64, lo: &mut i64, hi: &mut i64) {
    if a > 0 {
        // The smallest j with g + a j >= 0: ceil(-g / a).
        let mut j = (-(g as f64) * inv_a) as i64;
        j -= (g + a * (j - 1) >= 0) as i64;
        j += (g + a * j < 0) as i64;
        *lo = (*lo).max(j);
    } else if a < 0 {
        // The largest j with g + a j >= 0: floor(g / -a).
        let mut j = (-(g as f64) * inv_a) as i64;
        j += (g + a * (j + 1) >= 0) as i64;
        j -= (g + a * j < 0) as i64;
        *hi = (*hi).min(j + 1);
    } else if g < 0 {
        *hi = 0;
    }
}

/// [`Texture::sample`]'s bilinear lookup (same arithmetic, same values) with its constants
/// computed once per render rather than once per pixel.
pub(super) struct Sampler<'a> {
    texels: &'a [Vec3],
    width: usize,
    u_min: f32,
    v_max: f32,
    sx: f32,
    sy: f32,
    x_hi: f32,
    y_hi: f32,
}

impl<'a> Sampler<'a> {
    /// Needs `width, height >= 2` and `texels.len() == width * height` (checked by the caller).
    pub fn new(t: &'a Texture) -> Sampler<'a> {
        Sampler {
            texels: &t.texels,
            width: t.width,
            u_min: t.uv_min.x,
            v_max: t.uv_max.y,
            sx: t.width.saturating_sub(1) as f32 / (t.uv_max.x - t.uv_min.x),
            sy: t.height.saturating_sub(1) as f32 / (t.uv_max.y - t.uv_min.y),
            x_hi: t.width.saturating_sub(1) as f32 - 1e-3,
            y_hi: t.height.saturating_sub(1) as f32 - 1e-3,
        }
    }

    /// The bilinear value at texel index `i` and fractions (from [`locate`]).
    #[inline(always)]
    pub fn fetch(&self, i: i32, fx: f32, fy: f32) -> Vec3A {
        let w = self.width;
        let i = i as usize;
        let q = &self.texels[i..i + w + 2];
        let (a, b, c, d) = (
            Vec3A::from(q[0]),
            Vec3A::from(q[1]),
            Vec3A::from(q[w]),
            Vec3A::from(q[w + 1]),
        );
        let top = a + (b - a) * fx;
        let bot = c + (d - c) * fx;
        top + (bot - top) * fy
    }

    /// One lookup, the way [`Texture::sample`] does it (the tests compare the two).
    #[cfg(test)]
    pub fn sample(&self, uv: Vec2) -> Vec3 {
        let x = ((uv.x - self.u_min) * self.sx).clamp(0.0, self.x_hi);
        let y = ((self.v_max - uv.y) * self.sy).clamp(0.0, self.y_hi);
        // In range after the clamp (NaN converts to 0).
        let x0 = x as i32;
        let y0 = y as i32;
        let fx = x - x0 as f32;
        let fy = y - y0 as f32;
        let w = self.width;
        let i = y0 as usize * w + x0 as usize;
        let q = &self.texels[i..i + w + 2];
        let (a, b, c, d) = (q[0], q[1], q[w], q[w + 1]);
        let top = a + (b - a) * fx;
        let bot = c + (d - c) * fx;
        top + (bot - top) * fy
    }
}

/// Texel indices and fractions of many UVs for [`Sampler::fetch`]: `u, v` in, the fractions
/// `fx, fy` out in their place.
#[inline(always)]
fn locate_impl(s: &Sampler, u: &mut [f32], v: &mut [f32], index: &mut [i32]) {
    let n = u.len();
    let (v, index) = (&mut v[..n], &mut index[..n]);
    let w = s.width as i32;
    // The last texel pair (already so, except where the 1e-3 margin vanishes in huge maps).
    let (x_max, y_max) = (w - 2, (s.texels.len() / s.width.max(1)) as i32 - 2);
    // floor() by the 2^23 trick: exact and branch-free for 0 <= x < 2^22.
    const M: f32 = 8_388_608.0;
    let mb = M.to_bits() as i32;
    for k in 0..n {
        // max/min rather than clamp: also maps NaN to 0.
        let x = ((u[k] - s.u_min) * s.sx).max(0.0).min(s.x_hi);
        let y = ((s.v_max - v[k]) * s.sy).max(0.0).min(s.y_hi);
        let (tx, ty) = (x + M, y + M);
        let (rx, ry) = (tx - M, ty - M);
        let (cx, cy) = ((rx > x) as i32, (ry > y) as i32);
        u[k] = x - (rx - cx as f32);
        v[k] = y - (ry - cy as f32);
        let x0 = (tx.to_bits() as i32 - mb - cx).min(x_max);
        let y0 = (ty.to_bits() as i32 - mb - cy).min(y_max);
        index[k] = y0 * w + x0;
    }
}

/// Everything the shading pass reads.
pub(super) struct ShadeInput<'a> {
    pub mesh: &'a MeshRef<'a>,
    pub sampler: Sampler<'a>,
    pub cam: &'a Camera,
    pub light: &'a Light,
    pub normals: &'a [Vec3],
    pub background: Vec3,
}

/// Per-row scratch of the shading pass, structure-of-arrays so the lighting math vectorises.
#[derive(Clone, Debug, Default)]
pub(super) struct RowScratch {
    /// Column (relative to the region) of each covered pixel of the row.
    col: Vec<i32>,
    /// Unnormalised interpolated normal.
    nx: Vec<f32>,
    ny: Vec<f32>,
    nz: Vec<f32>,
    /// Albedo, then the shaded colour.
    r: Vec<f32>,
    g: Vec<f32>,
    b: Vec<f32>,
    /// Textured pixels: UV (then texel fractions), texel index, and the pixel's slot.
    tu: Vec<f32>,
    tv: Vec<f32>,
    ti: Vec<i32>,
    slot: Vec<u32>,
}

impl RowScratch {
    pub fn resize(&mut self, n: usize) {
        for v in [
            &mut self.nx,
            &mut self.ny,
            &mut self.nz,
            &mut self.r,
            &mut self.g,
            &mut self.b,
            &mut self.tu,
            &mut self.tv,
        ] {
            v.resize(n, 0.0);
        }
        self.col.resize(n, 0);
        self.ti.resize(n, 0);
        self.slot.resize(n, 0);
    }
}

/// The deferred pass of a depth-only render over `region`: finishes depth and barycentrics as
/// [`shade`] does (the same values), without shading. Returns the exact box of the covered
/// pixels.
pub(super) fn finish_depth(
    region: PixelBox,
    width: usize,
    depth: &mut [f32],
    tri_id: &[u32],
    bary: &mut [[f32; 3]],
) -> PixelBox {
    let mut covered = PixelBox::EMPTY;
    for y in region.y0..region.y1 {
        let row = y * width;
        let span = row + region.x0..row + region.x1;
        let t_row = &tri_id[span.clone()];
        finish_row(&mut depth[span.clone()], t_row, &mut bary[span]);
        let hit = |t: &u32| *t != NO_TRIANGLE;
        if let (Some(first), Some(last)) = (t_row.iter().position(hit), t_row.iter().rposition(hit))
        {
            covered.union(&PixelBox {
                x0: region.x0 + first,
                y0: y,
                x1: region.x0 + last + 1,
                y1: y + 1,
            });
        }
    }
    covered
}

/// The deferred pass over `region`: finishes depth and barycentrics of the covered pixels and
/// shades them; uncovered pixels of the region get the background colour and zero barycentrics.
/// Returns the exact box of the covered pixels.
#[allow(clippy::too_many_arguments)]
pub(super) fn shade(
    inp: &ShadeInput,
    region: PixelBox,
    width: usize,
    scratch: &mut RowScratch,
    color: &mut [Vec3],
    depth: &mut [f32],
    tri_id: &[u32],
    bary: &mut [[f32; 3]],
) -> PixelBox {
    let mut covered = PixelBox::EMPTY;
    if region.is_empty() {
        return covered;
    }
    let mesh = inp.mesh;
    let light = inp.light;
    let normals = inp.normals;
    let inv_fx = 1.0 / inp.cam.fx;
    let inv_fy = 1.0 / inp.cam.fy;
    let n_cols = region.x1 - region.x0;
    // Sized to the image width by the caller (so never reallocated), a region row fits.
    if scratch.col.len() < n_cols {
        scratch.resize(n_cols);
    }
    let RowScratch {
        col,
        nx,
        ny,
        nz,
        r,
        g,
        b,
        tu,
        tv,
        ti,
        slot,
    } = scratch;
    let (col, nx, ny, nz) = (
        &mut col[..n_cols],
        &mut nx[..n_cols],
        &mut ny[..n_cols],
        &mut nz[..n_cols],
    );
    let (r, g, b) = (&mut r[..n_cols], &mut g[..n_cols], &mut b[..n_cols]);
    let (tu, tv, ti, slot) = (
        &mut tu[..n_cols],
        &mut tv[..n_cols],
        &mut ti[..n_cols],
        &mut slot[..n_cols],
    );
    for y in region.y0..region.y1 {
        let row = y * width;
        let span = row + region.x0..row + region.x1;
        let c_row = &mut color[span.clone()];
        let d_row = &mut depth[span.clone()];
        let t_row = &tri_id[span.clone()];
        let b_row = &mut bary[span];

        finish_row(d_row, t_row, b_row);

        // Pass 1 (gathers): normal and albedo or UV of each covered pixel.
        let mut m = 0;
        let mut n_tex = 0;
        let mut cur = NO_TRIANGLE;
        let mut vn = [Vec3A::ZERO; 3];
        let mut vuv = [Vec2::ZERO; 3];
        let mut valb = [Vec3A::ZERO; 3];
        let mut textured = false;
        for (k, ((c, tid), w)) in c_row.iter_mut().zip(t_row).zip(b_row.iter()).enumerate() {
            let t = *tid;
            if t == NO_TRIANGLE {
                *c = inp.background;
                continue;
            }
            if t != cur {
                cur = t;
                let tri = mesh.triangles[t as usize].map(usize::from);
                vn = tri.map(|i| Vec3A::from(normals[i]));
                textured = mesh.tri_material[t as usize] == Material::Face;
                if textured {
                    vuv = tri.map(|i| mesh.uv[i]);
                } else {
                    valb = tri.map(|i| Vec3A::from(mesh.albedo[i]));
                }
            }
            let n = vn[0] * w[0] + vn[1] * w[1] + vn[2] * w[2];
            if textured {
                let uv = vuv[0] * w[0] + vuv[1] * w[1] + vuv[2] * w[2];
                tu[n_tex] = uv.x;
                tv[n_tex] = uv.y;
                slot[n_tex] = m as u32;
                n_tex += 1;
            } else {
                let a = valb[0] * w[0] + valb[1] * w[1] + valb[2] * w[2];
                r[m] = a.x;
                g[m] = a.y;
                b[m] = a.z;
            }
            col[m] = k as i32;
            nx[m] = n.x;
            ny[m] = n.y;
            nz[m] = n.z;
            m += 1;
        }
        if m == 0 {
            continue;
        }
        covered.union(&PixelBox {
            x0: region.x0 + col[0] as usize,
            y0: y,
            x1: region.x0 + col[m - 1] as usize + 1,
            y1: y + 1,
        });

        // Pass 1b: texture lookups, addresses first (vectorisable) then the loads.
        if n_tex > 0 {
            let (tu, tv, ti, slot) = (
                &mut tu[..n_tex],
                &mut tv[..n_tex],
                &mut ti[..n_tex],
                &slot[..n_tex],
            );
            locate(&inp.sampler, tu, tv, ti);
            for j in 0..n_tex {
                let a = inp.sampler.fetch(ti[j], tu[j], tv[j]);
                let k = slot[j] as usize;
                r[k] = a.x;
                g[k] = a.y;
                b[k] = a.z;
            }
        }

        // Pass 2 (vectorisable): Phong.
        let ry = (y as f32 - inp.cam.cy) * inv_fy;
        let x0 = region.x0 as f32 - inp.cam.cx;
        phong_row(
            light,
            x0,
            inv_fx,
            ry,
            &col[..m],
            &mut nx[..m],
            &mut ny[..m],
            &mut nz[..m],
            &mut r[..m],
            &mut g[..m],
            &mut b[..m],
        );

        // Pass 3: the camera's colour response, and scatter.
        let (gain, offset) = (light.gain, light.offset);
        for k in 0..m {
            c_row[col[k] as usize] = gain * Vec3::new(r[k], g[k], b[k]) + offset;
        }
    }
    covered
}

/// Defines `fn $name(args)` running the `#[inline(always)]` `$body(args)` compiled for AVX2
/// where the CPU has it (8 lanes instead of 4 for the auto-vectorised loops) and for the
/// baseline otherwise. Both give the same results: Rust never contracts to FMA.
macro_rules! avx2_dispatch {
    ($(#[$m:meta])* $vis:vis fn $name:ident => $body:ident ($($arg:ident: $ty:ty),* $(,)?)) => {
        $(#[$m])*
        #[allow(clippy::too_many_arguments)]
        #[inline(never)]
        $vis fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                #[target_feature(enable = "avx2")]
                #[allow(clippy::too_many_arguments)]
                fn avx2($($arg: $ty),*) {
                    $body($($arg),*)
                }
                // SAFETY: the CPU supports AVX2, checked just above.
                unsafe { avx2($($arg),*) };
                return;
            }
            $body($($arg),*)
        }
    };
}

avx2_dispatch! {
    /// Angle-weighted vertex normals: `N_v = normalise(sum_i theta_i * N_i)` over the triangles
    /// `i` at `v`, `theta_i` the triangle's interior angle at `v` and `N_i` its unit normal
    /// (`(b - a) x (c - a)`, outward for counter-clockwise triangles). Degenerate triangles
    /// count for nothing; a vertex without any triangle gets a zero normal. The angles are
    /// taken eight triangles at a time ([`super::angle`]: the C library's `atan2f`, to the bit,
    /// in vector lanes); the sums are in triangle order.
    pub fn vertex_normals => vertex_normals_impl(
        positions: &[Vec3],
        triangles: &[[u16; 3]],
        out: &mut [Vec3],
    )
}

#[inline(always)]
fn vertex_normals_impl(positions: &[Vec3], triangles: &[[u16; 3]], out: &mut [Vec3]) {
    use super::angle::{LANES, atan2_pos};
    out.fill(Vec3::ZERO);
    for chunk in triangles.chunks(LANES) {
        // Per triangle: its unit normal, twice its area and the corner cosines' numerators (a
        // degenerate one keeps the placeholder 1s and is skipped below).
        let mut normal = [Vec3::ZERO; LANES];
        let mut len = [1.0f32; LANES];
        let mut dot_a = [1.0f32; LANES];
        let mut dot_b = [1.0f32; LANES];
        let mut used = [false; LANES];
        for (k, t) in chunk.iter().enumerate() {
            let [i0, i1, i2] = t.map(usize::from);
            let (a, b, c) = (positions[i0], positions[i1], positions[i2]);
            let ab = b - a;
            let ac = c - a;
            let bc = c - b;
            let n = ab.cross(ac);
            let l = n.length();
            if l <= 0.0 || !l.is_finite() {
                continue;
            }
            normal[k] = n / l;
            len[k] = l;
            dot_a[k] = ab.dot(ac);
            dot_b[k] = -ab.dot(bc);
            used[k] = true;
        }
        // |u x v| is twice the area for any corner, so theta = atan2(2 area, u . v).
        let ta = atan2_pos(&len, &dot_a);
        let tb = atan2_pos(&len, &dot_b);
        for (k, t) in chunk.iter().enumerate() {
            if !used[k] {
                continue;
            }
            let [i0, i1, i2] = t.map(usize::from);
            let tc = (std::f32::consts::PI - ta[k] - tb[k]).max(0.0);
            out[i0] += normal[k] * ta[k];
            out[i1] += normal[k] * tb[k];
            out[i2] += normal[k] * tc;
        }
    }
    for n in out.iter_mut() {
        *n = n.normalize_or_zero();
    }
}

avx2_dispatch! {
    /// [`phong_row_impl`], dispatched.
    fn phong_row => phong_row_impl(
        light: &Light,
        x0: f32,
        inv_fx: f32,
        ry: f32,
        col: &[i32],
        nx: &mut [f32],
        ny: &mut [f32],
        nz: &mut [f32],
        r: &mut [f32],
        g: &mut [f32],
        b: &mut [f32],
    )
}

avx2_dispatch! {
    /// [`finish_row_impl`], dispatched.
    fn finish_row => finish_row_impl(d_row: &mut [f32], t_row: &[u32], b_row: &mut [[f32; 3]])
}

avx2_dispatch! {
    /// [`locate_impl`], dispatched.
    fn locate => locate_impl(s: &Sampler, u: &mut [f32], v: &mut [f32], index: &mut [i32])
}

/// Pass 0 of a row (vectorisable): `-1/z` becomes `z` (`+inf` where uncovered) and `b_k / z_k`
/// the perspective-correct barycentrics (zero where uncovered).
#[inline(always)]
fn finish_row_impl(d_row: &mut [f32], t_row: &[u32], b_row: &mut [[f32; 3]]) {
    for ((d, tid), bc) in d_row.iter_mut().zip(t_row).zip(b_row.iter_mut()) {
        let hit = *tid != NO_TRIANGLE;
        let z = -1.0 / *d;
        *d = if hit { z } else { f32::INFINITY };
        let z = if hit { z } else { 0.0 };
        *bc = [bc[0] * z, bc[1] * z, bc[2] * z];
    }
}

/// `I = albedo * (ambient + diffuse * max(L.N, 0)) + specular * max(R.V, 0)^shininess` for one
/// row's covered pixels; albedo in and colour out in `r, g, b`; `nx, ny, nz` (the unnormalised
/// normals) are used up as scratch. The view direction of the pixel in column `col` is
/// `-((x0 + col) * inv_fx, ry, 1)` normalised.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn phong_row_impl(
    light: &Light,
    x0: f32,
    inv_fx: f32,
    ry: f32,
    col: &[i32],
    nx: &mut [f32],
    ny: &mut [f32],
    nz: &mut [f32],
    r: &mut [f32],
    g: &mut [f32],
    b: &mut [f32],
) {
    let (lx, ly, lz) = (
        light.direction_cam.x,
        light.direction_cam.y,
        light.direction_cam.z,
    );
    let (ambient, diffuse, specular, shininess) = (
        light.ambient,
        light.diffuse,
        light.specular,
        light.shininess,
    );
    let ry2 = ry * ry + 1.0;
    let n = col.len();
    let (nx, ny, nz, r, g, b) = (
        &mut nx[..n],
        &mut ny[..n],
        &mut nz[..n],
        &mut r[..n],
        &mut g[..n],
        &mut b[..n],
    );
    // Geometry: R.V into nx, the diffuse factor into ny. Two short loops rather than one long
    // one keep the dependency chains (square roots, the pow polynomials) overlapping.
    for k in 0..n {
        let rx = (x0 + col[k] as f32) * inv_fx;
        // V: unit vector from the surface point toward the camera centre, -ray / |ray|.
        let inv_len = 1.0 / (rx * rx + ry2).sqrt();
        let (vx, vy, vz) = (-rx * inv_len, -ry * inv_len, -inv_len);
        let n2 = nx[k] * nx[k] + ny[k] * ny[k] + nz[k] * nz[k];
        let inv_n = if n2 > 0.0 { 1.0 / n2.sqrt() } else { 0.0 };
        let (ux, uy, uz) = (nx[k] * inv_n, ny[k] * inv_n, nz[k] * inv_n);
        let nl = ux * lx + uy * ly + uz * lz;
        let nv = ux * vx + uy * vy + uz * vz;
        let lv = lx * vx + ly * vy + lz * vz;
        // R . V with R = 2 (N . L) N - L.
        nx[k] = 2.0 * nl * nv - lv;
        ny[k] = ambient + diffuse * if nl > 0.0 { nl } else { 0.0 };
    }
    if specular == 0.0 {
        for k in 0..n {
            let d = ny[k];
            r[k] *= d;
            g[k] *= d;
            b[k] *= d;
        }
        return;
    }
    for k in 0..n {
        let rv = nx[k];
        let spec = if rv > 0.0 {
            specular * pow_pos(rv, shininess)
        } else {
            0.0
        };
        let d = ny[k];
        r[k] = r[k] * d + spec;
        g[k] = g[k] * d + spec;
        b[k] = b[k] * d + spec;
    }
}

/// `x^y` for `x > 0` (branch-free, vectorisable): `exp(y ln x)` with Cephes' single-precision
/// polynomials. Relative error about `6e-8 * max(1, |y ln x|)`; results below `e^-60` (~1e-26)
/// are returned as 0, which also keeps every intermediate value clear of (slow) subnormals.
#[inline(always)]
pub fn pow_pos(x: f32, y: f32) -> f32 {
    let a = y * ln_approx(x.max(1e-30));
    let v = exp_approx(a.clamp(-60.0, 88.0));
    if a < -60.0 { 0.0 } else { v }
}

/// Natural log for positive normal `x`.
#[inline(always)]
fn ln_approx(x: f32) -> f32 {
    let bits = x.to_bits();
    // x = m 2^e with m in [0.5, 1).
    let mut e = ((bits >> 23) & 0xff) as i32 - 126;
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f00_0000);
    let small = m < std::f32::consts::FRAC_1_SQRT_2;
    e -= small as i32;
    let t = if small { m + m - 1.0 } else { m - 1.0 };
    let z = t * t;
    let mut p = 7.037_683_6e-2;
    p = p * t - 1.151_461e-1;
    p = p * t + 1.167_699_9e-1;
    p = p * t - 1.242_014_1e-1;
    p = p * t + 1.424_932_3e-1;
    p = p * t - 1.666_805_8e-1;
    p = p * t + 2.000_071_4e-1;
    p = p * t - 2.499_999_4e-1;
    p = p * t + 3.333_333e-1;
    let fe = e as f32;
    let mut yv = p * t * z;
    yv += -2.121_944_4e-4 * fe;
    yv += -0.5 * z;
    t + yv + 0.693_359_4 * fe
}

/// `e^x` for `x` in [-87, 88].
#[inline(always)]
fn exp_approx(x: f32) -> f32 {
    // n = round(x / ln 2) by the 1.5 * 2^23 trick (round to nearest even).
    const MAGIC: f32 = 12_582_912.0;
    let big = x * std::f32::consts::LOG2_E + MAGIC;
    let nf = big - MAGIC;
    // n sits in the low mantissa bits of `big`.
    let n = big.to_bits() as i32 - MAGIC.to_bits() as i32;
    let r = x - nf * 0.693_359_4 - nf * -2.121_944_4e-4;
    let z = r * r;
    let mut p = 1.987_569_1e-4;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let y = p * z + r + 1.0;
    y * f32::from_bits(((n + 127) << 23) as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clip_span_is_exact() {
        let mut seed = 12345u64;
        let mut next = |m: i64| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 1) as i64 % (2 * m + 1)) - m
        };
        for case in 0..200_000 {
            let n = 1 + next(40).abs();
            // Steps as in the rasteriser (multiples of 256), values near and far from crossings.
            let a = next(3000) * ONE;
            let g = if case % 2 == 0 {
                next(1 << 40)
            } else {
                -a * next(50) + next(3)
            };
            let inv = if a == 0 { 0.0 } else { 1.0 / a as f64 };
            let (mut lo, mut hi) = (0, n);
            clip_span(g, a, inv, &mut lo, &mut hi);
            let inside: Vec<i64> = (0..n).filter(|&j| g + a * j >= 0).collect();
            if inside.is_empty() {
                assert!(lo >= hi, "g {g} a {a} n {n}: [{lo}, {hi}) should be empty");
            } else {
                assert_eq!(
                    (lo, hi),
                    (inside[0], inside[inside.len() - 1] + 1),
                    "g {g} a {a} n {n}"
                );
            }
        }
    }

    #[test]
    fn sampler_matches_texture_sample() {
        let mut t = Texture::new(7, 5, Vec2::new(0.1, -0.2), Vec2::new(0.8, 0.9));
        for (k, v) in t.texels.iter_mut().enumerate() {
            let k = k as f32;
            *v = Vec3::new((k * 0.37).sin(), (k * 0.11).cos(), (k * 0.05).fract());
        }
        let s = Sampler::new(&t);
        for i in 0..=60 {
            for j in 0..=60 {
                // Covers the map and beyond (clamped).
                let uv = Vec2::new(-0.1 + i as f32 / 55.0, -0.3 + j as f32 / 48.0);
                assert_eq!(s.sample(uv), t.sample(uv).0, "{uv}");
                let (mut u, mut v, mut i) = ([uv.x], [uv.y], [0]);
                locate(&s, &mut u, &mut v, &mut i);
                assert_eq!(
                    Vec3::from(s.fetch(i[0], u[0], v[0])),
                    t.sample(uv).0,
                    "{uv}"
                );
            }
        }
    }

    #[test]
    fn pow_pos_matches_powf() {
        let mut worst = 0.0f64;
        for i in 1..=2000 {
            let x = i as f32 / 2000.0;
            for &y in &[0.0f32, 0.5, 1.0, 2.0, 7.3, 12.0, 40.0, 128.0] {
                let want = (x as f64).powf(y as f64);
                if want < 1e-25 {
                    continue;
                }
                let got = pow_pos(x, y) as f64;
                // f32 rounding of y ln x alone costs |y ln x| * 6e-8 relative.
                let scale = (y as f64 * (x as f64).ln()).abs().max(1.0);
                worst = worst.max((got - want).abs() / want / scale);
            }
        }
        assert!(worst < 4e-7, "worst scaled relative error {worst}");
        assert_eq!(pow_pos(1e-20, 40.0), 0.0);
        assert_eq!(pow_pos(0.3, 0.0), 1.0);
    }
}
