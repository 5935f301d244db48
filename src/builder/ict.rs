//! Reading the ICT-FaceKit light model as laid out in `../shared/ict-facekit` (see its README):
//! `neutral.obj`, `modes.f32` (`[modes][vertices][3]` f32 LE), `modes.json`, `vertex_indices.json`.

use super::BuildError;
use glam::{Vec2, Vec3};
use std::path::Path;

/// Vertex ranges of the source mesh (from the ICT-FaceKit README).
pub const NARROW_FACE: std::ops::Range<u32> = 0..6706;
pub const MOUTH_SOCKET: std::ops::Range<u32> = 11248..13294;
pub const LEFT_SCLERA: std::ops::Range<u32> = 14062..14832;
pub const LEFT_IRIS: std::ops::Range<u32> = 14832..15632;
pub const RIGHT_SCLERA: std::ops::Range<u32> = 15632..16402;
pub const RIGHT_IRIS: std::ops::Range<u32> = 16402..17202;

/// One polygon of the source mesh.
#[derive(Clone, Debug)]
pub struct Polygon {
    pub material: String,
    pub vertices: Vec<u32>,
    pub uvs: Vec<Vec2>,
}

/// The full-resolution ICT light model.
pub struct Ict {
    pub positions: Vec<Vec3>,
    /// First texture coordinate seen for each vertex, with the material it was seen under.
    pub uv: Vec<Option<Vec2>>,
    pub polygons: Vec<Polygon>,
    pub identity_names: Vec<String>,
    pub expression_names: Vec<String>,
    /// `[mode][vertex]` displacements; identity modes first, then expressions.
    pub modes: Vec<Vec<Vec3>>,
    /// The 68 iBUG landmark vertices.
    pub landmarks: Vec<u32>,
}

fn read(path: &Path) -> Result<Vec<u8>, BuildError> {
    std::fs::read(path).map_err(|e| BuildError::Io {
        path: path.to_path_buf(),
        source: e,
    })
}

fn bad(path: &Path, what: impl Into<String>) -> BuildError {
    BuildError::Malformed {
        path: path.to_path_buf(),
        what: what.into(),
    }
}

impl Ict {
    pub fn n_identity(&self) -> usize {
        self.identity_names.len()
    }

    /// Loads the model from a folder; errors name the file and what was wrong.
    pub fn load(dir: &Path) -> Result<Ict, BuildError> {
        if !dir.is_dir() {
            return Err(BuildError::MissingFolder {
                path: dir.to_path_buf(),
                what: "the ICT-FaceKit folder (neutral.obj, modes.f32, modes.json, vertex_indices.json)",
            });
        }
        let obj_path = dir.join("neutral.obj");
        let (positions, uv, polygons) = parse_obj(&obj_path)?;
        let nv = positions.len();

        let json_path = dir.join("modes.json");
        let meta: serde_json::Value = serde_json::from_slice(&read(&json_path)?)
            .map_err(|e| bad(&json_path, format!("not valid JSON: {e}")))?;
        let modes_meta = meta["modes"]
            .as_array()
            .ok_or_else(|| bad(&json_path, "missing the \"modes\" array"))?;
        let mut identity_names = Vec::new();
        let mut expression_names = Vec::new();
        for m in modes_meta {
            let name = m["name"]
                .as_str()
                .ok_or_else(|| bad(&json_path, "a mode without a name"))?;
            match m["kind"].as_str() {
                Some("identity") => identity_names.push(name.to_string()),
                Some("expression") => expression_names.push(name.to_string()),
                k => {
                    return Err(bad(
                        &json_path,
                        format!(
                            "mode {name}: unknown kind {k:?} (expected identity or expression)"
                        ),
                    ));
                }
            }
        }
        if meta["n_vertices"].as_u64() != Some(nv as u64) {
            return Err(bad(
                &json_path,
                format!(
                    "n_vertices is {:?}, but neutral.obj has {nv} vertices",
                    meta["n_vertices"]
                ),
            ));
        }

        let modes_path = dir.join("modes.f32");
        let raw = read(&modes_path)?;
        let n_modes = modes_meta.len();
        let expected = n_modes * nv * 12;
        if raw.len() != expected {
            return Err(bad(
                &modes_path,
                format!(
                    "{} bytes, expected {expected} ({n_modes} modes x {nv} vertices x 3 f32)",
                    raw.len()
                ),
            ));
        }
        let modes = raw
            .chunks_exact(nv * 12)
            .map(|m| {
                m.chunks_exact(12)
                    .map(|c| {
                        let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
                        Vec3::new(f(0), f(4), f(8))
                    })
                    .collect()
            })
            .collect();

        let idx_path = dir.join("vertex_indices.json");
        let idx: serde_json::Value = serde_json::from_slice(&read(&idx_path)?)
            .map_err(|e| bad(&idx_path, format!("not valid JSON: {e}")))?;
        let landmarks: Vec<u32> = idx["idx_to_landmark_verts"]
            .as_array()
            .ok_or_else(|| bad(&idx_path, "missing idx_to_landmark_verts"))?
            .iter()
            .map(|v| v.as_u64().filter(|&i| (i as usize) < nv).map(|i| i as u32))
            .collect::<Option<_>>()
            .ok_or_else(|| {
                bad(
                    &idx_path,
                    format!("idx_to_landmark_verts must hold vertex indices below {nv}"),
                )
            })?;
        if landmarks.len() != 68 {
            return Err(bad(
                &idx_path,
                format!("{} landmark vertices, expected 68", landmarks.len()),
            ));
        }
        Ok(Ict {
            positions,
            uv,
            polygons,
            identity_names,
            expression_names,
            modes,
            landmarks,
        })
    }

    /// Full-resolution vertex positions under identity and expression weights (for tests and the
    /// resampling checks).
    pub fn shape(&self, identity: &[f32], expression: &[f32]) -> Vec<Vec3> {
        let mut out = self.positions.clone();
        let nid = self.n_identity();
        let weighted = identity
            .iter()
            .enumerate()
            .map(|(k, &w)| (k, w))
            .chain(expression.iter().enumerate().map(|(j, &w)| (nid + j, w)));
        for (k, w) in weighted {
            if w != 0.0 {
                for (o, d) in out.iter_mut().zip(&self.modes[k]) {
                    *o += *d * w;
                }
            }
        }
        out
    }

    /// Triangles (fan-split polygons) whose vertices all satisfy `keep`.
    pub fn triangles_where(&self, keep: impl Fn(&Polygon, u32) -> bool) -> Vec<[u32; 3]> {
        let mut out = Vec::new();
        for p in &self.polygons {
            if p.vertices.iter().all(|&v| keep(p, v)) {
                for k in 1..p.vertices.len() - 1 {
                    out.push([p.vertices[0], p.vertices[k], p.vertices[k + 1]]);
                }
            }
        }
        out
    }
}

type Obj = (Vec<Vec3>, Vec<Option<Vec2>>, Vec<Polygon>);

fn parse_obj(path: &Path) -> Result<Obj, BuildError> {
    let text = String::from_utf8(read(path)?).map_err(|_| bad(path, "not UTF-8 text"))?;
    let mut positions = Vec::new();
    let mut vts = Vec::new();
    let mut polygons = Vec::new();
    let mut material = String::new();
    for (n, line) in text.lines().enumerate() {
        let lineno = n + 1;
        let mut it = line.split_whitespace();
        let nums = |it: std::str::SplitWhitespace, k: usize| -> Result<Vec<f32>, BuildError> {
            let v: Vec<f32> = it
                .take(k)
                .map(|s| s.parse::<f32>())
                .collect::<Result<_, _>>()
                .map_err(|_| bad(path, format!("line {lineno}: expected {k} numbers")))?;
            if v.len() == k {
                Ok(v)
            } else {
                Err(bad(path, format!("line {lineno}: expected {k} numbers")))
            }
        };
        match it.next() {
            Some("v") => {
                let v = nums(it, 3)?;
                positions.push(Vec3::new(v[0], v[1], v[2]));
            }
            Some("vt") => {
                let v = nums(it, 2)?;
                vts.push(Vec2::new(v[0], v[1]));
            }
            Some("usemtl") => material = it.next().unwrap_or_default().to_string(),
            Some("f") => {
                let mut vertices = Vec::new();
                let mut uvs = Vec::new();
                for corner in it {
                    let mut parts = corner.split('/');
                    let idx = |s: Option<&str>, len: usize| -> Option<usize> {
                        let i: usize = s?.parse().ok()?;
                        (i >= 1 && i <= len).then_some(i - 1)
                    };
                    let v = idx(parts.next(), positions.len()).ok_or_else(|| {
                        bad(
                            path,
                            format!("line {lineno}: bad vertex index in {corner:?}"),
                        )
                    })?;
                    let t = idx(parts.next(), vts.len()).ok_or_else(|| {
                        bad(
                            path,
                            format!("line {lineno}: bad texture index in {corner:?}"),
                        )
                    })?;
                    vertices.push(v as u32);
                    uvs.push(vts[t]);
                }
                if vertices.len() < 3 {
                    return Err(bad(
                        path,
                        format!("line {lineno}: a face needs 3 or more corners"),
                    ));
                }
                polygons.push(Polygon {
                    material: material.clone(),
                    vertices,
                    uvs,
                });
            }
            _ => {}
        }
    }
    if positions.is_empty() || polygons.is_empty() {
        return Err(bad(path, "no vertices or no faces"));
    }
    let mut uv = vec![None; positions.len()];
    for p in &polygons {
        for (&v, &t) in p.vertices.iter().zip(&p.uvs) {
            if uv[v as usize].is_none() && p.material == "M_Face" {
                uv[v as usize] = Some(t);
            }
        }
    }
    Ok((positions, uv, polygons))
}
