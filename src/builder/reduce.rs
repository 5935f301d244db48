//! Reducing the ICT light model to the 735-vertex tracking model.
//!
//! Kept: the narrow frontal face (ICT vertices 0-6705, forehead to chin, cheek to cheek, material
//! `M_Face`); the mouth socket; the front of both eyeballs: ICT's sclera mesh between
//! [`SCLERA_MIN_DEG`] (inside that it is the transparent cornea dome, which would hide the iris) and
//! [`EYE_FRONT_DEG`] from the eye axis, and ICT's iris mesh within [`IRIS_MAX_DEG`] (its front disc;
//! the rest is a tube inside the eyeball). Each part is decimated by
//! meshoptimizer's edge-collapse simplifier; the 68 ICT landmark vertices are locked so that they
//! survive, and the displacements of the strongest expressions are attributes of the collapse cost so
//! that the lips, lids and brows keep their vertices. Reduced vertices are a subset of the source
//! vertices, so the reduced model under any weights equals the full model at those vertices.

use super::BuildError;
use super::ict::{self, Ict};
use crate::model::{Eye, Material, SurfacePoint};
use glam::{Vec2, Vec3};
use meshopt::SimplifyOptions;
use std::collections::BTreeMap;

/// Target vertex count.
pub const N_REDUCED: usize = crate::model::N_VERTICES;
/// Sclera vertices further than this from the eye axis (degrees) stay hidden behind the lids.
pub const EYE_FRONT_DEG: f32 = 70.0;
/// Sclera vertices nearer than this to the eye axis form the cornea dome (degrees).
pub const SCLERA_MIN_DEG: f32 = 18.0;
/// The iris disc: iris vertices within this angle of the eye axis (degrees); overlaps the sclera.
pub const IRIS_MAX_DEG: f32 = 26.0;
/// The pupil: painted dark within this angle of the eye axis (degrees).
pub const PUPIL_DEG: f32 = 8.0;
/// Vertex budget of each eyeball's sclera and iris, and of the mouth socket.
const SCLERA_VERTICES: usize = 22;
const IRIS_VERTICES: usize = 11;
const MOUTH_VERTICES: usize = 40;
/// Expressions whose displacements weigh in the collapse cost.
const ATTRIBUTE_EXPRESSIONS: [&str; 6] = [
    "jawOpen",
    "eyeBlink_L",
    "eyeBlink_R",
    "mouthSmile_L",
    "mouthSmile_R",
    "mouthPucker",
];

/// The geometry of the reduced model (everything but the texture model).
pub struct Reduced {
    /// Source (ICT) index of each reduced vertex.
    pub source: Vec<u32>,
    pub triangles: Vec<[u16; 3]>,
    pub tri_material: Vec<Material>,
    pub uv: Vec<Vec2>,
    pub albedo: Vec<Vec3>,
    pub eyes: [Eye; 2],
    pub landmarks: Vec<SurfacePoint>,
    /// Reduced triangles in source indices (for surface-distance checks).
    pub source_triangles: Vec<[u32; 3]>,
    /// Source triangles of the narrow face (the full-resolution surface the reduction approximates).
    pub full_face_triangles: Vec<[u32; 3]>,
}

struct Simplifier<'a> {
    positions: Vec<[f32; 3]>,
    attributes: Vec<f32>,
    locks: Vec<bool>,
    _ict: &'a Ict,
}

impl<'a> Simplifier<'a> {
    fn new(ict: &'a Ict) -> Result<Self, BuildError> {
        let nv = ict.positions.len();
        let nid = ict.n_identity();
        let mut expr = Vec::new();
        for name in ATTRIBUTE_EXPRESSIONS {
            let j = ict
                .expression_names
                .iter()
                .position(|n| n == name)
                .ok_or_else(|| BuildError::Invalid(format!("ICT expression {name} is missing")))?;
            expr.push(&ict.modes[nid + j]);
        }
        let mut attributes = Vec::with_capacity(nv * 3 * expr.len());
        for v in 0..nv {
            for m in &expr {
                attributes.extend_from_slice(&m[v].to_array());
            }
        }
        let mut locks = vec![false; nv];
        for &l in &ict.landmarks {
            locks[l as usize] = true;
        }
        Ok(Simplifier {
            positions: ict.positions.iter().map(|p| p.to_array()).collect(),
            attributes,
            locks,
            _ict: ict,
        })
    }

    fn run(&self, tris: &[[u32; 3]], target_index_count: usize) -> Vec<[u32; 3]> {
        let indices: Vec<u32> = tris.iter().flatten().copied().collect();
        let adapter = meshopt::VertexDataAdapter::new(bytes_of(&self.positions), 12, 0);
        let Ok(adapter) = adapter else {
            return tris.to_vec();
        };
        let stride = ATTRIBUTE_EXPRESSIONS.len() * 3;
        let weights = vec![1.0f32; stride];
        let out = meshopt::simplify_with_attributes_and_locks(
            &indices,
            &adapter,
            &self.attributes,
            &weights,
            stride * 4,
            &self.locks,
            target_index_count,
            1.0,
            SimplifyOptions::Sparse,
            None,
        );
        out.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
    }

    /// Simplifies `tris` to exactly `n` distinct vertices (searching the target triangle count).
    fn to_vertex_count(
        &self,
        tris: &[[u32; 3]],
        n: usize,
        what: &str,
    ) -> Result<Vec<[u32; 3]>, BuildError> {
        let count = |t: &[[u32; 3]]| {
            let mut v: Vec<u32> = t.iter().flatten().copied().collect();
            v.sort_unstable();
            v.dedup();
            v.len()
        };
        if count(tris) < n {
            return Err(BuildError::Invalid(format!(
                "{what}: only {} vertices, cannot keep {n}",
                count(tris)
            )));
        }
        // Binary search on the target index count: the vertex count grows with it.
        let (mut lo, mut hi) = (3usize, tris.len() * 3);
        while hi - lo > 3 {
            let mid = (lo + hi) / 2;
            if count(&self.run(tris, mid)) < n {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        // Walk the neighbourhood for an exact hit.
        for t in lo.saturating_sub(90)..hi + 90 {
            let r = self.run(tris, t);
            if count(&r) == n {
                return Ok(r);
            }
        }
        Err(BuildError::Invalid(format!(
            "{what}: could not simplify to exactly {n} vertices"
        )))
    }
}

fn bytes_of(v: &[[f32; 3]]) -> &[u8] {
    // SAFETY: [f32; 3] is plain old data without padding; the slice covers exactly its bytes.
    unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<u8>(), std::mem::size_of_val(v)) }
}

/// Least-squares sphere centre of a point set.
fn sphere_centre(points: &[Vec3]) -> Vec3 {
    // |p|^2 = 2 p.c + k, linear in (c, k).
    let mut ata = nalgebra::Matrix4::<f64>::zeros();
    let mut atb = nalgebra::Vector4::<f64>::zeros();
    for p in points {
        let row = nalgebra::Vector4::new(2.0 * p.x as f64, 2.0 * p.y as f64, 2.0 * p.z as f64, 1.0);
        ata += row * row.transpose();
        atb += row * p.length_squared() as f64;
    }
    let x = ata.lu().solve(&atb).unwrap_or_default();
    Vec3::new(x[0] as f32, x[1] as f32, x[2] as f32)
}

/// Builds the reduced geometry.
pub fn reduce(ict: &Ict) -> Result<Reduced, BuildError> {
    let simp = Simplifier::new(ict)?;
    let pos = &ict.positions;
    let in_range = |r: &std::ops::Range<u32>, v: u32| r.contains(&v);

    let full_face_triangles =
        ict.triangles_where(|p, v| p.material == "M_Face" && in_range(&ict::NARROW_FACE, v));
    let mouth_tris = ict.triangles_where(|_, v| in_range(&ict::MOUTH_SOCKET, v));
    let z_mouth = ict::MOUTH_SOCKET.map(|v| pos[v as usize].z);
    let (z_lo, z_hi) = z_mouth.fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), z| {
        (a.min(z), b.max(z))
    });

    let mut eye_parts = Vec::new();
    for (sclera, iris) in [
        (ict::LEFT_SCLERA, ict::LEFT_IRIS),
        (ict::RIGHT_SCLERA, ict::RIGHT_IRIS),
    ] {
        let sclera_pts: Vec<Vec3> = sclera.clone().map(|v| pos[v as usize]).collect();
        let centre = sphere_centre(&sclera_pts);
        let iris_mean = iris.clone().map(|v| pos[v as usize]).sum::<Vec3>() / iris.len() as f32;
        let axis = (iris_mean - centre).normalize();
        let angle = |v: u32| {
            (pos[v as usize] - centre)
                .normalize()
                .dot(axis)
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees()
        };
        let sclera_tris = ict.triangles_where(|_, v| {
            in_range(&sclera, v) && (SCLERA_MIN_DEG..=EYE_FRONT_DEG).contains(&angle(v))
        });
        let iris_tris = ict.triangles_where(|_, v| in_range(&iris, v) && angle(v) <= IRIS_MAX_DEG);
        let s = simp.to_vertex_count(&sclera_tris, SCLERA_VERTICES, "sclera")?;
        let i = simp.to_vertex_count(&iris_tris, IRIS_VERTICES, "iris")?;
        eye_parts.push((centre, axis, sclera.clone(), s, i));
    }
    let mouth = simp.to_vertex_count(&mouth_tris, MOUTH_VERTICES, "mouth socket")?;
    let face_budget = N_REDUCED - MOUTH_VERTICES - 2 * (SCLERA_VERTICES + IRIS_VERTICES);
    let face = simp.to_vertex_count(&full_face_triangles, face_budget, "face")?;

    // Vertex order: face, mouth, left eye, right eye (each sorted by source index).
    let mut source = Vec::with_capacity(N_REDUCED);
    let mut index_of = BTreeMap::new();
    let mut add_part = |tris: &[&[[u32; 3]]]| -> (u32, u32) {
        let first = source.len() as u32;
        let mut vs: Vec<u32> = tris
            .iter()
            .flat_map(|t| t.iter().flatten().copied())
            .collect();
        vs.sort_unstable();
        vs.dedup();
        for v in vs {
            index_of.insert(v, source.len() as u16);
            source.push(v);
        }
        (first, source.len() as u32 - first)
    };
    add_part(&[&face]);
    add_part(&[&mouth]);
    let left = add_part(&[&eye_parts[0].3, &eye_parts[0].4]);
    let right = add_part(&[&eye_parts[1].3, &eye_parts[1].4]);
    if source.len() != N_REDUCED {
        return Err(BuildError::Invalid(format!(
            "reduced model has {} vertices, expected {N_REDUCED} (parts share vertices?)",
            source.len()
        )));
    }

    let mut triangles = Vec::new();
    let mut tri_material = Vec::new();
    let mut source_triangles = Vec::new();
    let mut push = |tris: &[[u32; 3]], m: Material| {
        for t in tris {
            triangles.push(t.map(|v| index_of[&v]));
            tri_material.push(m);
            source_triangles.push(*t);
        }
    };
    push(&face, Material::Face);
    push(&mouth, Material::Mouth);
    for part in &eye_parts {
        push(&part.3, Material::Sclera);
        push(&part.4, Material::Iris);
    }

    // Texture coordinates (face) and painted albedo (eyes, mouth).
    let uv: Vec<Vec2> = source
        .iter()
        .map(|&v| ict.uv[v as usize].unwrap_or(Vec2::ZERO))
        .collect();
    let mut albedo = vec![Vec3::splat(0.5); N_REDUCED];
    let mouth_range = (left.0 as usize - MOUTH_VERTICES)..left.0 as usize;
    for i in mouth_range {
        // Dark red, darker deeper into the mouth.
        let front = ((pos[source[i] as usize].z - z_lo) / (z_hi - z_lo)).clamp(0.0, 1.0);
        albedo[i] = Vec3::new(0.30, 0.10, 0.10) * (0.3 + 0.7 * front);
    }
    let nid = ict.n_identity();
    let nex = ict.expression_names.len();
    let mut eyes = Vec::new();
    for ((first, count), (centre, axis, sclera, _, _)) in [left, right].into_iter().zip(&eye_parts)
    {
        for i in first as usize..(first + count) as usize {
            let v = source[i];
            let p = pos[v as usize];
            let angle = (p - *centre)
                .normalize()
                .dot(*axis)
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees();
            albedo[i] = if sclera.contains(&v) {
                // Sclera: off-white, a little darker toward the corners.
                Vec3::new(0.86, 0.82, 0.78)
                    * (1.0 - 0.3 * ((angle - SCLERA_MIN_DEG) / (EYE_FRONT_DEG - SCLERA_MIN_DEG)))
            } else if angle < PUPIL_DEG {
                Vec3::splat(0.04) // pupil
            } else {
                Vec3::new(0.33, 0.22, 0.14) // iris
            };
        }
        // The centre moves with each mode as the mean of the sclera's displacements.
        let centre_shift = |k: usize| -> Vec3 {
            sclera
                .clone()
                .map(|v| ict.modes[k][v as usize])
                .sum::<Vec3>()
                / sclera.len() as f32
        };
        eyes.push(Eye {
            first,
            count,
            centre_mean: *centre,
            centre_identity: (0..nid).map(centre_shift).collect(),
            centre_expression: (0..nex).map(|j| centre_shift(nid + j)).collect(),
        });
    }
    let [le, re]: [Eye; 2] = eyes
        .try_into()
        .map_err(|_| BuildError::Invalid("two eyes expected".into()))?;

    let mut landmarks = Vec::with_capacity(68);
    for &l in &ict.landmarks {
        let r = *index_of
            .get(&l)
            .ok_or_else(|| BuildError::Invalid(format!("landmark vertex {l} was not kept")))?;
        let (t, corner) = triangles
            .iter()
            .enumerate()
            .find_map(|(ti, t)| t.iter().position(|&c| c == r).map(|c| (ti, c)))
            .ok_or_else(|| BuildError::Invalid(format!("landmark vertex {l} is in no triangle")))?;
        let mut bary = [0.0; 3];
        bary[corner] = 1.0;
        landmarks.push(SurfacePoint {
            triangle: t as u32,
            bary,
        });
    }

    Ok(Reduced {
        source,
        triangles,
        tri_material,
        uv,
        albedo,
        eyes: [le, re],
        landmarks,
        source_triangles,
        full_face_triangles,
    })
}

/// Distance from a point to a triangle (closest point by region classification).
pub fn point_triangle_distance(p: Vec3, a: Vec3, b: Vec3, c: Vec3) -> f32 {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return ap.length();
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return bp.length();
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (p - (a + ab * v)).length();
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return cp.length();
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (p - (a + ac * w)).length();
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (p - (b + (c - b) * w)).length();
    }
    let denom = 1.0 / (va + vb + vc);
    let v = vb * denom;
    let w = vc * denom;
    (p - (a + ab * v + ac * w)).length()
}

/// Distance from every vertex of the full-resolution surface `full_tris` to the reduced surface
/// `reduced_tris` (both in source indices), for the given full-resolution positions.
pub fn surface_distances(
    positions: &[Vec3],
    full_tris: &[[u32; 3]],
    reduced_tris: &[[u32; 3]],
) -> Vec<f32> {
    let mut verts: Vec<u32> = full_tris.iter().flatten().copied().collect();
    verts.sort_unstable();
    verts.dedup();
    // Bucket reduced triangles on a coarse grid to keep this fast.
    let cell = 1.5f32;
    let key = |p: Vec3| {
        (
            (p.x / cell).floor() as i32,
            (p.y / cell).floor() as i32,
            (p.z / cell).floor() as i32,
        )
    };
    let mut grid: std::collections::HashMap<(i32, i32, i32), Vec<usize>> = Default::default();
    for (i, t) in reduced_tris.iter().enumerate() {
        let ps = t.map(|v| positions[v as usize]);
        let lo = key(ps[0].min(ps[1]).min(ps[2]));
        let hi = key(ps[0].max(ps[1]).max(ps[2]));
        for x in lo.0..=hi.0 {
            for y in lo.1..=hi.1 {
                for z in lo.2..=hi.2 {
                    grid.entry((x, y, z)).or_default().push(i);
                }
            }
        }
    }
    verts
        .iter()
        .map(|&v| {
            let p = positions[v as usize];
            let k = key(p);
            let mut best = f32::INFINITY;
            for r in 1..=3 {
                for x in k.0 - r..=k.0 + r {
                    for y in k.1 - r..=k.1 + r {
                        for z in k.2 - r..=k.2 + r {
                            for &i in grid.get(&(x, y, z)).map(|v| v.as_slice()).unwrap_or(&[]) {
                                let t = reduced_tris[i].map(|v| positions[v as usize]);
                                best = best.min(point_triangle_distance(p, t[0], t[1], t[2]));
                            }
                        }
                    }
                }
                if best <= (r as f32 - 1.0) * cell {
                    break;
                }
            }
            if best.is_finite() {
                best
            } else {
                reduced_tris
                    .iter()
                    .map(|t| {
                        let t = t.map(|v| positions[v as usize]);
                        point_triangle_distance(p, t[0], t[1], t[2])
                    })
                    .fold(f32::INFINITY, f32::min)
            }
        })
        .collect()
}
