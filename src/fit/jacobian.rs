//! The analytic Jacobian of the rendered image with respect to the fit parameters, after the
//! thesis's chain (section 4.3.2): light, normals, view and reflection vectors, barycentrics,
//! texture coordinates, vertices.
//!
//! A pixel keeps its position; the surface moves under it. With the pixel ray `d` fixed, the
//! intersection with the triangle `P0 P1 P2` (camera space) satisfies
//! `sum_c b_c P_c = s d`, so a motion `dQ` of the surface point at fixed barycentrics changes the
//! barycentrics by `[db1, db2, ds] = -[P1 - P0, P2 - P0, -d]^-1 dQ`. Those move the texture
//! coordinate (and so the albedo, through the bilinear texture gradient) and the interpolated
//! normal. The view vector does not change (the point stays on the pixel's ray). Rotation also
//! turns the vertex normals; shape modes change them through the face normals of the adjacent
//! triangles (with the angle weights held). Approximations, checked against the finite-difference
//! reference [`numeric_pixel_jacobian`] by `tests/jacobian.rs`: shape-mode motion of the eyeballs
//! ignores the gaze rotation, texture clamping to [0, 1] is ignored, and visibility changes
//! (edges, occlusion) are not modelled.

use super::params::{Layout, apply_step, light_angles, light_direction};
use crate::model::{FaceModel, FaceParams, Material, Texture};
use crate::render::{Camera, NO_TRIANGLE, RenderError, Renderer, Target};
use glam::{Mat3, Vec3};

/// Expression modes the Jacobian computes side by side in vector lanes at a time (the model's
/// 53 in one go).
const LANE_MODES: usize = 64;

pub use crate::model::MODE_EPS_CM;

/// Per-model and per-frame precomputation of the Jacobian. The defaults documented on its
/// public switches are those of [`JacobianScratch::new`] (checked by `tests/doc_defaults.rs`).
pub struct JacobianScratch {
    /// Camera-space derivative of each eyeball vertex by gaze yaw and pitch (per degree).
    gaze_dp: Vec<[Vec3; 2]>,
    /// `cam_from_model` rotation of the frame.
    rot: Mat3,
    /// The face centre (the pivot of rotation increments) in camera coordinates.
    pivot_cam: Vec3,
    /// Derivatives of the lid weights by gaze yaw and pitch, per eye and lid shape.
    lid_d: [[[f32; 2]; 4]; 2],
    /// Derivatives of the light direction by its azimuth and elevation.
    dlight: [Vec3; 2],
    /// Camera-space derivatives of the unit vertex normals by each free shape mode,
    /// `[(3 v + axis) * n_slots + slot]`; slots are the free identity modes, then the
    /// expressions.
    dnormal: Vec<f32>,
    n_slots: usize,
    /// Per-triangle scratch: its face normal's derivative by each identity slot, by axis.
    face_dn: Vec<f32>,
    n_identity_slots: usize,
    with_expression: bool,
    /// Whether expressions turn the normals in the Jacobian (the tracker turns it off: over one
    /// frame's small steps the shading change of a blendshape is second order, and it is 15 %
    /// of an iteration).
    /// Default: `true`.
    pub expression_normals: bool,
    /// The same for the identity modes.
    /// Default: `true`.
    pub identity_normals: bool,
    /// Vertices of the triangles the render covers pixels with (their normal derivatives are
    /// the ones the Jacobian reads).
    vertex_seen: Vec<bool>,
    /// Per-frame scratch of the normal derivatives: unnormalised vertex normals, and per triangle
    /// its unit normal, twice its area and its corner angles (`None` when degenerate).
    normal_sum: Vec<Vec3>,
    tri_geometry: Vec<Option<(Vec3, f32, [f32; 3])>>,
}

impl JacobianScratch {
    pub fn new(model: &FaceModel) -> JacobianScratch {
        JacobianScratch {
            gaze_dp: vec![[Vec3::ZERO; 2]; model.n_vertices()],
            rot: Mat3::IDENTITY,
            pivot_cam: Vec3::ZERO,
            lid_d: [[[0.0; 2]; 4]; 2],
            dlight: [Vec3::ZERO; 2],
            dnormal: Vec::new(),
            n_slots: 0,
            face_dn: Vec::new(),
            n_identity_slots: 0,
            with_expression: false,
            expression_normals: true,
            identity_normals: true,
            vertex_seen: Vec::new(),
            normal_sum: Vec::new(),
            tri_geometry: Vec::new(),
        }
    }

    /// Prepares the per-frame parts (gaze and normal derivatives) from the render of `p`, for the
    /// shape modes that `layout` frees. `tri_id` is the render's triangle buffer: normal
    /// derivatives are made only for the vertices of the triangles it shows. (Inlined into its
    /// callers, and so compiled for AVX2 inside the fitter's AVX2 linearisation.)
    #[inline(always)]
    pub fn prepare(
        &mut self,
        model: &FaceModel,
        p: &FaceParams,
        vertices_cam: &[Vec3],
        tri_id: &[u32],
        layout: &Layout,
    ) {
        self.vertex_seen.clear();
        self.vertex_seen.resize(model.n_vertices(), false);
        for &t in tri_id {
            if t != NO_TRIANGLE {
                for v in model.triangles[t as usize] {
                    self.vertex_seen[v as usize] = true;
                }
            }
        }
        self.rot = p.pose.rotation;
        self.pivot_cam = p.pose.apply(crate::model::FACE_CENTRE);
        self.lid_d = p.gaze_deg.map(crate::model::lid_weight_derivatives);
        let (az, el) = light_angles(p.light.direction_cam);
        let h = 1e-3;
        self.dlight = [
            (light_direction(az + h, el) - light_direction(az - h, el)) / (2.0 * h),
            (light_direction(az, el + h) - light_direction(az, el - h)) / (2.0 * h),
        ];
        self.prepare_normals(model, vertices_cam, layout);
        let deg = std::f32::consts::PI / 180.0;
        for (e, eye) in model.eyes.iter().enumerate() {
            let c_cam = p
                .pose
                .apply(model.eye_centre(e, &p.identity, &p.expression));
            let yaw_axis = self.rot * Vec3::Y;
            let ry = Mat3::from_rotation_y(p.gaze_deg[e][0].to_radians());
            let pitch_axis = self.rot * (ry * Vec3::X);
            for v in eye.first..eye.first + eye.count {
                let r = vertices_cam[v as usize] - c_cam;
                self.gaze_dp[v as usize] = [yaw_axis.cross(r) * deg, pitch_axis.cross(r) * deg];
            }
        }
    }
}

impl JacobianScratch {
    #[inline(always)]
    fn prepare_normals(&mut self, model: &FaceModel, vc: &[Vec3], layout: &Layout) {
        let nv = model.n_vertices();
        self.n_identity_slots = if self.identity_normals {
            layout.identity.len()
        } else {
            0
        };
        self.with_expression = !layout.expression.is_empty() && self.expression_normals;
        let slots = self.n_identity_slots
            + if self.with_expression {
                model.expression.len()
            } else {
                0
            };
        self.n_slots = slots;
        self.dnormal.clear();
        self.dnormal.resize(3 * slots * nv, 0.0);
        if slots == 0 {
            return;
        }
        // Unnormalised angle-weighted vertex normals, as the renderer builds them.
        let mut sum = std::mem::take(&mut self.normal_sum);
        let mut tris = std::mem::take(&mut self.tri_geometry);
        sum.clear();
        sum.resize(nv, Vec3::ZERO);
        tris.clear();
        let seen = &self.vertex_seen;
        for t in &model.triangles {
            // A seen vertex's normal sums only triangles that have it as a corner.
            if !t.iter().any(|&v| seen[v as usize]) {
                tris.push(None);
                continue;
            }
            let [a, b, c] = t.map(|v| vc[v as usize]);
            let cr = (b - a).cross(c - a);
            let l = cr.length();
            if l < 1e-12 {
                tris.push(None);
                continue;
            }
            let n = cr / l;
            let ang = |p: Vec3, q: Vec3, r: Vec3| {
                (q - p)
                    .normalize_or_zero()
                    .dot((r - p).normalize_or_zero())
                    .clamp(-1.0, 1.0)
                    .acos()
            };
            let th = [ang(a, b, c), ang(b, c, a), ang(c, a, b)];
            for (k, &v) in t.iter().enumerate() {
                sum[v as usize] += n * th[k];
            }
            tris.push(Some((n, l, th)));
        }
        // Each triangle's face-normal derivative, in model axes (the rotation is linear, so it
        // is applied once per vertex and slot below), spread over its corners by angle. The
        // identity slots run over plain slices (the modes split by axis), which vectorise.
        let rt = self.rot.transpose();
        let fl = model.fit_layout();
        let (ni, ne) = (fl.n_identity, fl.n_expression);
        let mut dn = std::mem::take(&mut self.dnormal);
        let mut face = std::mem::take(&mut self.face_dn);
        let n_id = self.n_identity_slots;
        face.clear();
        face.resize(3 * n_id, 0.0);
        for (ti, t) in model.triangles.iter().enumerate() {
            let Some((n, l, th)) = tris[ti] else { continue };
            let [a, b, c] = t.map(|v| vc[v as usize]);
            let (e1, e2) = (rt * (b - a), rt * (c - a));
            let n = rt * n;
            let corners = t.map(|v| v as usize);
            if n_id > 0 {
                let m = |v: usize, a: usize| &fl.identity[(3 * v + a) * ni..][..n_id];
                let [va, vb, vcx] = corners;
                let (ax, ay, az) = (m(va, 0), m(va, 1), m(va, 2));
                let (bx, by, bz) = (m(vb, 0), m(vb, 1), m(vb, 2));
                let (cx, cy, cz) = (m(vcx, 0), m(vcx, 1), m(vcx, 2));
                let (fx, rest) = face.split_at_mut(n_id);
                let (fy, fz) = rest.split_at_mut(n_id);
                for k in 0..n_id {
                    let (ux, uy, uz) = (bx[k] - ax[k], by[k] - ay[k], bz[k] - az[k]);
                    let (wx, wy, wz) = (cx[k] - ax[k], cy[k] - ay[k], cz[k] - az[k]);
                    // (db - da) x e2 + e1 x (dc - da)
                    let dx = uy * e2.z - uz * e2.y + e1.y * wz - e1.z * wy;
                    let dy = uz * e2.x - ux * e2.z + e1.z * wx - e1.x * wz;
                    let dz = ux * e2.y - uy * e2.x + e1.x * wy - e1.y * wx;
                    let nd = n.x * dx + n.y * dy + n.z * dz;
                    fx[k] = (dx - n.x * nd) / l;
                    fy[k] = (dy - n.y * nd) / l;
                    fz[k] = (dz - n.z * nd) / l;
                }
                for (&v, &w) in corners.iter().zip(&th) {
                    for (ax, f) in face.chunks_exact(n_id).enumerate() {
                        let o = (3 * v + ax) * slots;
                        for (d, &f) in dn[o..o + n_id].iter_mut().zip(f) {
                            *d += f * w;
                        }
                    }
                }
            }
            if self.with_expression {
                let ex = &fl.expression;
                for &j in &fl.tri_expr[ti] {
                    let j = j as usize;
                    let [da, db, dc] = corners.map(|v| ex[v * ne + j]);
                    let dcr = (db - da).cross(e2) + e1.cross(dc - da);
                    let dnf = (dcr - n * n.dot(dcr)) / l;
                    for (&v, &w) in corners.iter().zip(&th) {
                        for ax in 0..3 {
                            dn[(3 * v + ax) * slots + n_id + j] += dnf[ax] * w;
                        }
                    }
                }
            }
        }
        // To camera axes, and the unit normal's derivative: (I - n n^T) R dN / |N|.
        let r = self.rot;
        for v in (0..nv).filter(|&v| seen[v]) {
            let s = sum[v];
            let len = s.length();
            let (dx, rest) = dn[3 * v * slots..3 * (v + 1) * slots].split_at_mut(slots);
            let (dy, dz) = rest.split_at_mut(slots);
            if len <= 1e-12 {
                dx.fill(0.0);
                dy.fill(0.0);
                dz.fill(0.0);
                continue;
            }
            let n = s / len;
            for k in 0..slots {
                let d = Vec3::new(dx[k], dy[k], dz[k]);
                let dc = r * d;
                let out = (dc - n * n.dot(dc)) / len;
                (dx[k], dy[k], dz[k]) = (out.x, out.y, out.z);
            }
        }
        self.dnormal = dn;
        self.face_dn = face;
        self.normal_sum = sum;
        self.tri_geometry = tris;
    }
}

/// What the Jacobian of a frame reads: the model, the parameters and the render of them.
pub struct Frame<'a> {
    pub model: &'a FaceModel,
    pub params: &'a FaceParams,
    pub cam: &'a Camera,
    /// The texture instance the render used.
    pub texture: &'a Texture,
    pub renderer: &'a Renderer,
    pub target: &'a Target,
}

/// The three rows (R, G, B) of the Jacobian at pixel `(x, y)`, written channel-major into `rows`
/// (`3 * layout.n`; only the columns the pixel moves are written, so the caller zeroes the rows
/// after use). Returns false (writing nothing) where no triangle covers the pixel.
/// (Inlined into its callers, and so compiled for AVX2 inside the fitter's AVX2 linearisation.)
#[inline(always)]
pub fn pixel_jacobian(
    f: &Frame,
    layout: &Layout,
    s: &JacobianScratch,
    x: u32,
    y: u32,
    rows: &mut [f32],
) -> bool {
    let n = layout.n;
    let pix = y as usize * f.target.width as usize + x as usize;
    let ti = f.target.tri_id[pix];
    if ti == NO_TRIANGLE {
        return false;
    }
    let model = f.model;
    let tri = model.triangles[ti as usize];
    let vc = f.renderer.vertices_cam();
    let nc = f.renderer.normals_cam();
    let [i0, i1, i2] = tri.map(|v| v as usize);
    let (p0, p1, p2) = (vc[i0], vc[i1], vc[i2]);
    let b = f.target.bary[pix];
    let cam = f.cam;
    let d = Vec3::new(
        (x as f32 - cam.cx) / cam.fx,
        (y as f32 - cam.cy) / cam.fy,
        1.0,
    );
    let m = Mat3::from_cols(p1 - p0, p2 - p0, -d);
    if m.determinant().abs() < 1e-12 {
        return false;
    }
    let minv = m.inverse();
    let g1 = -minv.row(0);
    let g2 = -minv.row(1);
    let q = p0 * b[0] + p1 * b[1] + p2 * b[2];
    let n_un = nc[i0] * b[0] + nc[i1] * b[1] + nc[i2] * b[2];
    let len = n_un.length().max(1e-12);
    let nrm = n_un / len;
    let proj = |v: Vec3| (v - nrm * nrm.dot(v)) / len;
    let view = -q.normalize();
    let light = &f.params.light;
    let l = light.direction_cam;
    let ndl = nrm.dot(l);
    let ndv = nrm.dot(view);
    let rdv = 2.0 * ndl * ndv - l.dot(view);
    let lit = if ndl > 0.0 { 1.0 } else { 0.0 };
    let shade = light.ambient + light.diffuse * ndl.max(0.0);
    let sb = rdv.max(0.0);
    let spec_pow = if sb > 0.0 {
        sb.powf(light.shininess)
    } else {
        0.0
    };
    // d spec / d rdv
    let spec_d = if sb > 0.0 {
        light.specular * light.shininess * sb.powf(light.shininess - 1.0)
    } else {
        0.0
    };

    // Albedo and its barycentric derivatives.
    let textured = model.tri_material[ti as usize] == Material::Face;
    let (albedo, da1, da2, cell) = if textured {
        let uv = [i0, i1, i2].map(|v| model.uv[v]);
        let uvp = uv[0] * b[0] + uv[1] * b[1] + uv[2] * b[2];
        let t = f.texture;
        let cell = t.bilinear_cell(t.texel_coords(uvp));
        let (a, ddx, ddy) = t.sample_cell(cell);
        let sx = (t.width - 1) as f32 / (t.uv_max.x - t.uv_min.x);
        let sy = -((t.height - 1) as f32) / (t.uv_max.y - t.uv_min.y);
        let (du, dv) = (ddx * sx, ddy * sy);
        let e1 = uv[1] - uv[0];
        let e2 = uv[2] - uv[0];
        (a, du * e1.x + dv * e1.y, du * e2.x + dv * e2.y, cell)
    } else {
        let al = [i0, i1, i2].map(|v| model.albedo[v]);
        let a = al[0] * b[0] + al[1] * b[1] + al[2] * b[2];
        (a, al[1] - al[0], al[2] - al[0], (0, 0.0, 0.0))
    };
    // dI/dN per channel: albedo_c * diffuse * lit * L + spec_d * 2 (ndv L + ndl V).
    let spec_n = (l * ndv + view * ndl) * (2.0 * spec_d);
    let dn1 = proj(nc[i1] - nc[i0]);
    let dn2 = proj(nc[i2] - nc[i0]);
    let diff_l = light.diffuse * lit;
    let mut didq = [Vec3::ZERO; 3];
    let mut didn = [Vec3::ZERO; 3];
    for c in 0..3 {
        let a = albedo[c];
        didn[c] = l * (a * diff_l) + spec_n;
        let di_db1 = da1[c] * shade + didn[c].dot(dn1);
        let di_db2 = da2[c] * shade + didn[c].dot(dn2);
        didq[c] = g1 * di_db1 + g2 * di_db2;
    }

    let put = |rows: &mut [f32], col: usize, v: [f32; 3]| {
        rows[col] = v[0];
        rows[n + col] = v[1];
        rows[2 * n + col] = v[2];
    };
    if !layout.rotation.is_empty() {
        let rp = q - s.pivot_cam;
        let mut cols = [[0.0f32; 3]; 3];
        for c in 0..3 {
            let pd = didn[c] - nrm * nrm.dot(didn[c]);
            let v = rp.cross(didq[c]) + n_un.cross(pd) / len;
            for (a, col) in cols.iter_mut().enumerate() {
                col[c] = v[a];
            }
        }
        for (a, col) in cols.into_iter().enumerate() {
            put(rows, layout.rotation.start + a, col);
        }
        let [d0, d1, d2] = didq;
        for (a, start) in (layout.translation.start..layout.translation.end).enumerate() {
            put(rows, start, [d0[a], d1[a], d2[a]]);
        }
    }
    // Shape modes: dI/dw = (R^T dI/dQ) . sum_c b_c mode[v_c].
    // Plus the turn of the interpolated normal: dI/dN . P(sum_c b_c dn_c) / |N|.
    let u = [0, 1, 2].map(|c| s.rot.transpose() * didq[c]);
    let pdn = [0, 1, 2].map(|c| proj(didn[c]) * len); // P dI/dN (proj divides by len)
    let fl = model.fit_layout();
    let ne = fl.n_expression;
    let blend_expr = |j: usize| {
        let ex = &fl.expression;
        ex[i0 * ne + j] * b[0] + ex[i1 * ne + j] * b[1] + ex[i2 * ne + j] * b[2]
    };
    let ns = s.n_slots;
    let dnorm = |slot: usize| {
        let d = &s.dnormal;
        let at = |v: usize| {
            Vec3::new(
                d[3 * v * ns + slot],
                d[(3 * v + 1) * ns + slot],
                d[(3 * v + 2) * ns + slot],
            )
        };
        (at(i0) * b[0] + at(i1) * b[1] + at(i2) * b[2]) / len
    };
    // Identity columns, channel by channel over plain slices of the modes (split by axis):
    // sum over corners i and axes a of b_i u_c[a] mode[v_i][a] (+ the normal turn).
    let nl = layout.identity.len();
    if nl > 0 {
        let (c0, ni) = (layout.identity.start, fl.n_identity);
        let with_dn = s.n_identity_slots > 0;
        for c in 0..3 {
            let out = &mut rows[c * n + c0..c * n + c0 + nl];
            out.fill(0.0);
            for (bi, v) in b.into_iter().zip([i0, i1, i2]) {
                for a in 0..3 {
                    let w = bi * u[c][a];
                    let m = &fl.identity[(3 * v + a) * ni..][..nl];
                    for (o, &x) in out.iter_mut().zip(m) {
                        *o += w * x;
                    }
                    if with_dn {
                        let w = bi / len * pdn[c][a];
                        let d = &s.dnormal[(3 * v + a) * ns..][..nl];
                        for (o, &x) in out.iter_mut().zip(d) {
                            *o += w * x;
                        }
                    }
                }
            }
        }
    }
    if !layout.expression.is_empty() {
        // The lid shapes are driven by the gaze (below).
        let free = if layout.lids.is_some() {
            &fl.tri_free_expr[ti as usize]
        } else {
            &fl.tri_expr[ti as usize]
        };
        // Column j per channel c: u_c . mk_j (+ pdn_c . dn_j), every mode of a chunk at once,
        // side by side in vector lanes (the modes of one vertex and axis are contiguous), then
        // the free ones written. The products and sums are those of the 3x3 matrices of the
        // rows u_c (and pdn_c) times the blended mode vector, in the same order.
        let (r0, rest) = rows.split_at_mut(n);
        let (r1, r2) = rest.split_at_mut(n);
        // The expression columns of the three rows: one bound check per mode covers all six
        // accesses below.
        let cols = layout.expression.clone();
        let (w0, w1, w2) = (&mut r0[cols.clone()], &mut r1[cols.clone()], &mut r2[cols]);
        let mut o = [[0.0f32; LANE_MODES]; 3];
        for base in (0..ne.min(w0.len())).step_by(LANE_MODES) {
            let m = (ne.min(w0.len()) - base).min(LANE_MODES);
            let axes = |v: usize| {
                let at = |a: usize| &fl.expression_axes[(3 * v + a) * ne + base..][..m];
                [at(0), at(1), at(2)]
            };
            let (m0, m1, m2) = (axes(i0), axes(i1), axes(i2));
            let [o0, o1, o2] = &mut o;
            let (o0, o1, o2) = (&mut o0[..m], &mut o1[..m], &mut o2[..m]);
            for j in 0..m {
                let vx = m0[0][j] * b[0] + m1[0][j] * b[1] + m2[0][j] * b[2];
                let vy = m0[1][j] * b[0] + m1[1][j] * b[1] + m2[1][j] * b[2];
                let vz = m0[2][j] * b[0] + m1[2][j] * b[1] + m2[2][j] * b[2];
                o0[j] = u[0].x * vx + u[0].y * vy + u[0].z * vz;
                o1[j] = u[1].x * vx + u[1].y * vy + u[1].z * vz;
                o2[j] = u[2].x * vx + u[2].y * vy + u[2].z * vz;
            }
            if s.with_expression {
                // Plus the normal turn, `pdn_c . dn_j` with `dn_j` as `dnorm` makes it.
                let slots = |v: usize| {
                    let first = (3 * v) * ns + s.n_identity_slots + base;
                    let at = |a: usize| &s.dnormal[first + a * ns..][..m];
                    [at(0), at(1), at(2)]
                };
                let (d0, d1, d2) = (slots(i0), slots(i1), slots(i2));
                for j in 0..m {
                    let dx = (d0[0][j] * b[0] + d1[0][j] * b[1] + d2[0][j] * b[2]) / len;
                    let dy = (d0[1][j] * b[0] + d1[1][j] * b[1] + d2[1][j] * b[2]) / len;
                    let dz = (d0[2][j] * b[0] + d1[2][j] * b[1] + d2[2][j] * b[2]) / len;
                    o0[j] += pdn[0].x * dx + pdn[0].y * dy + pdn[0].z * dz;
                    o1[j] += pdn[1].x * dx + pdn[1].y * dy + pdn[1].z * dz;
                    o2[j] += pdn[2].x * dx + pdn[2].y * dy + pdn[2].z * dz;
                }
            }
            for &j in free {
                let j = j as usize;
                let k = j.wrapping_sub(base); // past `m` for the modes of other chunks
                if k < m {
                    w0[j] = o0[k];
                    w1[j] = o1[k];
                    w2[j] = o2[k];
                }
            }
        }
    }
    if !layout.gaze.is_empty() {
        // Columns: left yaw, left pitch, right yaw, right pitch. The eyeball turns (eye pixels)
        // and the lid shapes follow (face pixels around the eyes).
        let mut cols = [[0.0f32; 3]; 4];
        let mut any = false;
        let eye = fl.eye_of[i0];
        if eye > 0 {
            for a in 0..2 {
                let dq =
                    s.gaze_dp[i0][a] * b[0] + s.gaze_dp[i1][a] * b[1] + s.gaze_dp[i2][a] * b[2];
                cols[2 * (eye as usize - 1) + a] =
                    [didq[0].dot(dq), didq[1].dot(dq), didq[2].dot(dq)];
            }
            any = true;
        }
        if layout.lids.is_some() {
            for &(lj, e, k) in &fl.tri_lids[ti as usize] {
                let (lj, e) = (lj as usize, e as usize);
                let d = s.lid_d[e][k as usize];
                if d == [0.0, 0.0] {
                    continue;
                }
                let mk = blend_expr(lj);
                let dn = if s.with_expression {
                    dnorm(s.n_identity_slots + lj)
                } else {
                    Vec3::ZERO
                };
                let dv = [0, 1, 2].map(|c| u[c].dot(mk) + pdn[c].dot(dn));
                for (a, &da) in d.iter().enumerate() {
                    for c in 0..3 {
                        cols[2 * e + a][c] += da * dv[c];
                    }
                }
                any = true;
            }
        }
        if any {
            for (q, col) in cols.into_iter().enumerate() {
                put(rows, layout.gaze.start + q, col);
            }
        }
    }
    if !layout.light.is_empty() {
        let [dl_daz, dl_del] = s.dlight;
        let spec_l = (nrm * (2.0 * ndv) - view) * spec_d;
        let mut dir = [[0.0f32; 3]; 2];
        for c in 0..3 {
            let didl = nrm * (albedo[c] * diff_l) + spec_l;
            dir[0][c] = didl.dot(dl_daz);
            dir[1][c] = didl.dot(dl_del);
        }
        let lb = layout.light.start;
        put(rows, lb, dir[0]);
        put(rows, lb + 1, dir[1]);
        put(rows, lb + 2, albedo.to_array());
        put(rows, lb + 3, (albedo * ndl.max(0.0)).to_array());
        put(rows, lb + 4, [spec_pow; 3]);
        let dshin = if sb > 0.0 {
            light.specular * spec_pow * sb.ln()
        } else {
            0.0
        };
        put(rows, lb + 5, [dshin; 3]);
    }
    if textured {
        // Bilinear weights of the four texels of the albedo's cell (the instance has the
        // modes' size).
        let (t00, fx, fy) = cell;
        let width = f.texture.width;
        let nt = fl.n_texture;
        let texels = [t00, t00 + 1, t00 + width, t00 + width + 1];
        let w = [
            (1.0 - fx) * (1.0 - fy),
            fx * (1.0 - fy),
            (1.0 - fx) * fy,
            fx * fy,
        ]
        .map(|w| w * shade);
        // The texture modes are bytes (`base + step * byte`, sigma included): the four
        // texels' bytes are summed by weight, then scaled per mode.
        let ntl = layout.texture.len();
        let c0 = layout.texture.start;
        let w_sum: f32 = w.iter().sum();
        let base = &fl.texture_base[..ntl];
        let step = &fl.texture_step[..ntl];
        for c in 0..3 {
            let q = texels.map(|t| &fl.texture[(3 * t + c) * nt..][..ntl]);
            let out = &mut rows[c * n + c0..c * n + c0 + ntl];
            for k in 0..ntl {
                let sum = w[0] * q[0][k] as f32
                    + w[1] * q[1][k] as f32
                    + w[2] * q[2][k] as f32
                    + w[3] * q[3][k] as f32;
                out[k] = base[k] * w_sum + step[k] * sum;
            }
        }
    }
    // The camera's colour response: every column of channel c scales by its gain; the gain's
    // column is the colour before it, the offset's 1.
    let (gain, offset) = (light.gain, light.offset);
    if gain != Vec3::ONE {
        for (c, row) in rows.chunks_exact_mut(n).enumerate() {
            let g = gain[c];
            row.iter_mut().for_each(|v| *v *= g);
        }
    }
    if !layout.colour.is_empty() {
        let rendered = f.target.color[pix];
        let c0 = layout.colour.start;
        for c in 0..3 {
            rows[c * n + c0 + c] = (rendered[c] - offset[c]) / gain[c];
            rows[c * n + c0 + 3 + c] = 1.0;
        }
    }
    true
}

/// Renders `p` (shape, texture instance, image) into the given buffers.
#[allow(clippy::too_many_arguments)]
pub fn render_params(
    model: &FaceModel,
    p: &FaceParams,
    cam: &Camera,
    renderer: &mut Renderer,
    target: &mut Target,
    shape: &mut Vec<Vec3>,
    texture: &mut Texture,
) -> Result<(), RenderError> {
    model.texture_instance(&p.texture, texture);
    renderer.render_face(model, p, shape, texture, cam, Vec3::ZERO, target)
}

/// The reference: central finite differences of the rendered colour at the given pixels, column
/// by column (`out[col][k]` for pixel `k`, or `None` where the pixel changes triangle within the
/// step, since the analytic Jacobian does not model visibility changes).
pub fn numeric_pixel_jacobian(
    model: &FaceModel,
    p: &FaceParams,
    cam: &Camera,
    layout: &Layout,
    pixels: &[(u32, u32)],
    step: &[f32],
) -> Result<Vec<Vec<Option<Vec3>>>, RenderError> {
    let mut r = Renderer::new();
    let mut t = Target::new(cam.width, cam.height);
    let mut shape = Vec::new();
    let mut tex = model.texture.mean.clone();
    render_params(model, p, cam, &mut r, &mut t, &mut shape, &mut tex)?;
    let base_tri: Vec<u32> = pixels
        .iter()
        .map(|&(x, y)| t.tri_id[(y * cam.width + x) as usize])
        .collect();
    let mut out = Vec::with_capacity(layout.n);
    let mut q = p.clone();
    let mut delta = vec![0.0f32; layout.n];
    for col in 0..layout.n {
        let mut sides = Vec::with_capacity(2);
        for sign in [1.0f32, -1.0] {
            delta.fill(0.0);
            delta[col] = sign * step[col];
            apply_step(p, layout, &delta, &mut q);
            render_params(model, &q, cam, &mut r, &mut t, &mut shape, &mut tex)?;
            let vals: Vec<(u32, Vec3)> = pixels
                .iter()
                .map(|&(x, y)| {
                    let i = (y * cam.width + x) as usize;
                    (t.tri_id[i], t.color[i])
                })
                .collect();
            sides.push(vals);
        }
        out.push(
            (0..pixels.len())
                .map(|k| {
                    let (tp, cp) = sides[0][k];
                    let (tm, cm) = sides[1][k];
                    (tp == base_tri[k] && tm == base_tri[k] && tp != NO_TRIANGLE)
                        .then(|| (cp - cm) / (2.0 * step[col]))
                })
                .collect(),
        );
    }
    Ok(out)
}

/// Finite-difference steps per column for the reference (small against each unit's scale).
pub fn reference_steps(layout: &Layout) -> Vec<f32> {
    let mut step = vec![0.0f32; layout.n];
    let mut fill = |r: std::ops::Range<usize>, v: f32| step[r].iter_mut().for_each(|s| *s = v);
    fill(layout.identity.clone(), 0.02);
    fill(layout.expression.clone(), 0.01);
    fill(layout.gaze.clone(), 0.3);
    fill(layout.rotation.clone(), 0.001);
    fill(layout.translation.clone(), 0.01);
    fill(layout.light.clone(), 0.005);
    fill(layout.colour.clone(), 0.005);
    fill(layout.texture.clone(), 0.05);
    if !layout.light.is_empty() {
        step[layout.light.end - 1] = 0.3; // shininess
    }
    step
}

/// The median and the largest relative difference (over columns with signal) between the
/// analytic Jacobian of `frame` and the finite-difference reference at `pixels`, and the column
/// of the largest. Used by the `check-jacobian` feature on every solver iteration. A parameter on
/// its bound (a light scalar at 0, shininess at its limit) makes the reference one-sided, which
/// reads as a difference of 1.0 for that column.
pub fn check_against_reference(
    frame: &Frame,
    layout: &Layout,
    scratch: &JacobianScratch,
    pixels: &[(u32, u32)],
) -> Result<(f32, f32, usize), RenderError> {
    let step = reference_steps(layout);
    let numeric =
        numeric_pixel_jacobian(frame.model, frame.params, frame.cam, layout, pixels, &step)?;
    let mut rows = vec![0.0f32; 3 * layout.n];
    let mut num = vec![0.0f64; layout.n];
    let mut den = vec![0.0f64; layout.n];
    for (k, &(x, y)) in pixels.iter().enumerate() {
        rows.fill(0.0);
        if !pixel_jacobian(frame, layout, scratch, x, y, &mut rows) {
            continue;
        }
        for col in 0..layout.n {
            if let Some(nv) = numeric[col][k] {
                for c in 0..3 {
                    let a = rows[c * layout.n + col] as f64;
                    num[col] += (a - nv[c] as f64).powi(2);
                    den[col] += (nv[c] as f64).powi(2);
                }
            }
        }
    }
    // Columns whose reference is at rounding level (rms derivative under 0.005) carry no signal.
    let floor = 2.5e-5 * 3.0 * pixels.len() as f64;
    let mut worst = (0.0f32, 0);
    let mut all = Vec::new();
    for col in 0..layout.n {
        if den[col] > floor {
            let rel = (num[col] / den[col]).sqrt() as f32;
            all.push(rel);
            if rel > worst.0 {
                worst = (rel, col);
            }
        }
    }
    all.sort_by(|a, b| a.total_cmp(b));
    let median = all.get(all.len() / 2).copied().unwrap_or(0.0);
    Ok((median, worst.0, worst.1))
}
