//! The versioned binary model file (`.ftm`), little-endian.
//!
//! ```text
//! magic      8 bytes  "FTMODEL\0"
//! version    u32      FORMAT_VERSION
//! counts     8 x u32  vertices, triangles, identity modes, expression modes, texture modes,
//!                     texture width, texture height, landmarks
//! payload    u64      payload length in bytes
//! checksum   u64      FNV-1a 64 of the payload
//! credits    u32 length + UTF-8 text (attribution of the source data)
//! payload    mean f32[V][3]; identity f32[K][V][3]; expression f32[E][V][3]; E names (u16 len + UTF-8);
//!            triangles u16[T][3]; materials u8[T]; uv f32[V][2]; albedo f32[V][3];
//!            2 eyes (first u32, count u32, centre f32[3], centre per identity f32[K][3],
//!            centre per expression f32[E][3]); landmarks (triangle u32, bary f32[3]) x L;
//!            texture: uv_min f32[2], uv_max f32[2], mean f32[W*H][3], sigma f32[Kt],
//!            explained f32[Kt], Kt modes each (offset f32, scale f32, u8[W*H*3]) with
//!            value = offset + scale * byte; source vertex index u32[V].
//! ```

use super::{Eye, FaceModel, Material, SurfacePoint, Texture, TextureModel};
use glam::{Vec2, Vec3};
use thiserror::Error;

pub const MAGIC: &[u8; 8] = b"FTMODEL\0";
pub const FORMAT_VERSION: u32 = 1;

#[derive(Debug, Error)]
pub enum FormatError {
    #[error("{file}: not a facetrack model (expected magic \"FTMODEL\\0\")")]
    BadMagic { file: String },
    #[error("{file}: model format version {found} is not supported (expected {FORMAT_VERSION})")]
    Version { file: String, found: u32 },
    #[error("{file}: truncated while reading {what} (needed {needed} more bytes, {left} left)")]
    Truncated {
        file: String,
        what: &'static str,
        needed: usize,
        left: usize,
    },
    #[error("{file}: checksum mismatch (expected {expected:016x}, computed {found:016x})")]
    Checksum {
        file: String,
        expected: u64,
        found: u64,
    },
    #[error("{file}: invalid model: {what}")]
    Invalid { file: String, what: String },
}

/// FNV-1a, 64 bit.
pub fn fnv1a64(data: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf29ce484222325;
    for &b in data {
        h ^= b as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    h
}

struct W(Vec<u8>);
impl W {
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    fn u16(&mut self, v: u16) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn v2(&mut self, v: Vec2) {
        self.f32(v.x);
        self.f32(v.y);
    }
    fn v3(&mut self, v: Vec3) {
        self.f32(v.x);
        self.f32(v.y);
        self.f32(v.z);
    }
}

/// Quantises one texture mode to bytes: `value = offset + scale * byte`.
pub fn quantise_mode(mode: &[Vec3]) -> (f32, f32, Vec<u8>) {
    let mut lo = f32::INFINITY;
    let mut hi = f32::NEG_INFINITY;
    for v in mode {
        lo = lo.min(v.min_element());
        hi = hi.max(v.max_element());
    }
    if !lo.is_finite() {
        return (0.0, 0.0, Vec::new());
    }
    let scale = ((hi - lo) / 255.0).max(1e-12);
    let bytes = mode
        .iter()
        .flat_map(|v| v.to_array())
        .map(|x| ((x - lo) / scale).round().clamp(0.0, 255.0) as u8)
        .collect();
    (lo, scale, bytes)
}

/// Serialises a model. Texture modes are quantised to u8 (so `decode(encode(m))` equals `m` up to
/// that quantisation; encoding a decoded model again is exact).
pub fn encode(m: &FaceModel) -> Vec<u8> {
    let v = m.mean.len();
    let mut p = W(Vec::new());
    m.mean.iter().for_each(|&x| p.v3(x));
    for mode in m.identity.iter().chain(&m.expression) {
        mode.iter().for_each(|&x| p.v3(x));
    }
    for n in &m.expression_names {
        p.u16(n.len() as u16);
        p.0.extend_from_slice(n.as_bytes());
    }
    for t in &m.triangles {
        t.iter().for_each(|&i| p.u16(i));
    }
    m.tri_material.iter().for_each(|&x| p.u8(x as u8));
    m.uv.iter().for_each(|&x| p.v2(x));
    m.albedo.iter().for_each(|&x| p.v3(x));
    for e in &m.eyes {
        p.u32(e.first);
        p.u32(e.count);
        p.v3(e.centre_mean);
        e.centre_identity.iter().for_each(|&x| p.v3(x));
        e.centre_expression.iter().for_each(|&x| p.v3(x));
    }
    for l in &m.landmarks {
        p.u32(l.triangle);
        l.bary.iter().for_each(|&x| p.f32(x));
    }
    let t = &m.texture;
    p.v2(t.mean.uv_min);
    p.v2(t.mean.uv_max);
    t.mean.texels.iter().for_each(|&x| p.v3(x));
    t.sigma.iter().for_each(|&x| p.f32(x));
    t.explained.iter().for_each(|&x| p.f32(x));
    for mode in &t.modes {
        let (off, scale, bytes) = quantise_mode(mode);
        p.f32(off);
        p.f32(scale);
        p.0.extend_from_slice(&bytes);
    }
    m.source_index.iter().for_each(|&x| p.u32(x));

    let payload = p.0;
    let mut h = W(Vec::with_capacity(payload.len() + 256));
    h.0.extend_from_slice(MAGIC);
    h.u32(FORMAT_VERSION);
    for c in [
        v,
        m.triangles.len(),
        m.identity.len(),
        m.expression.len(),
        t.modes.len(),
        t.mean.width,
        t.mean.height,
        m.landmarks.len(),
    ] {
        h.u32(c as u32);
    }
    h.0.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    h.0.extend_from_slice(&fnv1a64(&payload).to_le_bytes());
    h.u32(m.credits.len() as u32);
    h.0.extend_from_slice(m.credits.as_bytes());
    h.0.extend_from_slice(&payload);
    h.0
}

struct R<'a> {
    data: &'a [u8],
    pos: usize,
    file: &'a str,
}

impl<'a> R<'a> {
    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], FormatError> {
        let left = self.data.len() - self.pos;
        if n > left {
            return Err(FormatError::Truncated {
                file: self.file.to_string(),
                what,
                needed: n,
                left,
            });
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn arr<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], FormatError> {
        let s = self.take(N, what)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }
    fn u8(&mut self, what: &'static str) -> Result<u8, FormatError> {
        Ok(self.arr::<1>(what)?[0])
    }
    fn u16(&mut self, what: &'static str) -> Result<u16, FormatError> {
        Ok(u16::from_le_bytes(self.arr(what)?))
    }
    fn u32(&mut self, what: &'static str) -> Result<u32, FormatError> {
        Ok(u32::from_le_bytes(self.arr(what)?))
    }
    fn u64(&mut self, what: &'static str) -> Result<u64, FormatError> {
        Ok(u64::from_le_bytes(self.arr(what)?))
    }
    fn f32(&mut self, what: &'static str) -> Result<f32, FormatError> {
        Ok(f32::from_le_bytes(self.arr(what)?))
    }
    fn v2(&mut self, what: &'static str) -> Result<Vec2, FormatError> {
        Ok(Vec2::new(self.f32(what)?, self.f32(what)?))
    }
    fn v3(&mut self, what: &'static str) -> Result<Vec3, FormatError> {
        Ok(Vec3::new(self.f32(what)?, self.f32(what)?, self.f32(what)?))
    }
    fn v3s(&mut self, n: usize, what: &'static str) -> Result<Vec<Vec3>, FormatError> {
        self.check_count(n, 12, what)?;
        (0..n).map(|_| self.v3(what)).collect()
    }
    /// Refuses counts that cannot fit in the rest of the data (before allocating for them).
    fn check_count(&self, n: usize, elem: usize, what: &'static str) -> Result<(), FormatError> {
        let left = self.data.len() - self.pos;
        match n.checked_mul(elem) {
            Some(b) if b <= left => Ok(()),
            _ => Err(FormatError::Truncated {
                file: self.file.to_string(),
                what,
                needed: n.saturating_mul(elem),
                left,
            }),
        }
    }
}

/// Parses a model file; `file` names it in errors.
pub fn decode(data: &[u8], file: &str) -> Result<FaceModel, FormatError> {
    let invalid = |what: String| FormatError::Invalid {
        file: file.to_string(),
        what,
    };
    let mut r = R { data, pos: 0, file };
    if r.take(8, "magic").ok() != Some(MAGIC.as_slice()) {
        return Err(FormatError::BadMagic {
            file: file.to_string(),
        });
    }
    let version = r.u32("version")?;
    if version != FORMAT_VERSION {
        return Err(FormatError::Version {
            file: file.to_string(),
            found: version,
        });
    }
    let mut c = [0usize; 8];
    for x in c.iter_mut() {
        *x = r.u32("counts")? as usize;
    }
    let [nv, nt, nid, nex, ntex, tw, th, nl] = c;
    let payload_len = r.u64("payload length")? as usize;
    let checksum = r.u64("checksum")?;
    let credits_len = r.u32("credits length")? as usize;
    let credits = String::from_utf8(r.take(credits_len, "credits")?.to_vec())
        .map_err(|_| invalid("credits are not UTF-8".into()))?;
    let payload = r.take(payload_len, "payload")?;
    if r.pos != data.len() {
        return Err(invalid(format!(
            "{} bytes after the payload (expected none)",
            data.len() - r.pos
        )));
    }
    let found = fnv1a64(payload);
    if found != checksum {
        return Err(FormatError::Checksum {
            file: file.to_string(),
            expected: checksum,
            found,
        });
    }
    if nv == 0 || nv > u16::MAX as usize || tw < 2 || th < 2 {
        return Err(invalid(format!(
            "counts out of range: {nv} vertices (expected 1..65535), texture {tw}x{th} (expected at least 2x2)"
        )));
    }
    let mut r = R {
        data: payload,
        pos: 0,
        file,
    };
    let mean = r.v3s(nv, "mean shape")?;
    let modes = |r: &mut R, n: usize, what| -> Result<Vec<Vec<Vec3>>, FormatError> {
        r.check_count(n, nv * 12, what)?;
        (0..n).map(|_| r.v3s(nv, what)).collect()
    };
    let identity = modes(&mut r, nid, "identity modes")?;
    let expression = modes(&mut r, nex, "expression modes")?;
    let mut expression_names = Vec::with_capacity(nex);
    for _ in 0..nex {
        let n = r.u16("expression name")? as usize;
        let s = r.take(n, "expression name")?;
        expression_names.push(
            String::from_utf8(s.to_vec())
                .map_err(|_| invalid("expression name is not UTF-8".into()))?,
        );
    }
    r.check_count(nt, 7, "triangles")?;
    let mut triangles = Vec::with_capacity(nt);
    for _ in 0..nt {
        let t = [
            r.u16("triangles")?,
            r.u16("triangles")?,
            r.u16("triangles")?,
        ];
        if t.iter().any(|&i| i as usize >= nv) {
            return Err(invalid(format!(
                "triangle {t:?} indexes past {nv} vertices"
            )));
        }
        triangles.push(t);
    }
    let mut tri_material = Vec::with_capacity(nt);
    for _ in 0..nt {
        let b = r.u8("materials")?;
        tri_material
            .push(Material::from_u8(b).ok_or_else(|| invalid(format!("unknown material {b}")))?);
    }
    r.check_count(nv, 8, "uv")?;
    let uv = (0..nv).map(|_| r.v2("uv")).collect::<Result<Vec<_>, _>>()?;
    let albedo = r.v3s(nv, "albedo")?;
    let eye = |r: &mut R| -> Result<Eye, FormatError> {
        let first = r.u32("eye")?;
        let count = r.u32("eye")?;
        if first as usize + count as usize > nv {
            return Err(invalid(format!(
                "eye range {first}+{count} past {nv} vertices"
            )));
        }
        Ok(Eye {
            first,
            count,
            centre_mean: r.v3("eye")?,
            centre_identity: r.v3s(nid, "eye")?,
            centre_expression: r.v3s(nex, "eye")?,
        })
    };
    let eyes = [eye(&mut r)?, eye(&mut r)?];
    r.check_count(nl, 16, "landmarks")?;
    let mut landmarks = Vec::with_capacity(nl);
    for _ in 0..nl {
        let triangle = r.u32("landmarks")?;
        if triangle as usize >= nt {
            return Err(invalid(format!(
                "landmark triangle {triangle} past {nt} triangles"
            )));
        }
        let bary = [
            r.f32("landmarks")?,
            r.f32("landmarks")?,
            r.f32("landmarks")?,
        ];
        landmarks.push(SurfacePoint { triangle, bary });
    }
    let uv_min = r.v2("texture")?;
    let uv_max = r.v2("texture")?;
    if !(uv_max.x > uv_min.x && uv_max.y > uv_min.y) {
        return Err(invalid(format!(
            "texture rectangle {uv_min}..{uv_max} is empty"
        )));
    }
    let ntexel = tw * th;
    let texels = r.v3s(ntexel, "texture mean")?;
    r.check_count(ntex, 8, "texture sigma")?;
    let sigma = (0..ntex)
        .map(|_| r.f32("texture sigma"))
        .collect::<Result<Vec<_>, _>>()?;
    let explained = (0..ntex)
        .map(|_| r.f32("texture explained"))
        .collect::<Result<Vec<_>, _>>()?;
    r.check_count(ntex, ntexel * 3 + 8, "texture modes")?;
    let mut tex_modes = Vec::with_capacity(ntex);
    for _ in 0..ntex {
        let off = r.f32("texture modes")?;
        let scale = r.f32("texture modes")?;
        let bytes = r.take(ntexel * 3, "texture modes")?;
        tex_modes.push(
            bytes
                .chunks_exact(3)
                .map(|b| {
                    Vec3::new(b[0] as f32, b[1] as f32, b[2] as f32) * scale + Vec3::splat(off)
                })
                .collect(),
        );
    }
    r.check_count(nv, 4, "source index")?;
    let source_index = (0..nv)
        .map(|_| r.u32("source index"))
        .collect::<Result<Vec<_>, _>>()?;
    if r.pos != payload.len() {
        return Err(invalid(format!(
            "{} payload bytes left over (expected none)",
            payload.len() - r.pos
        )));
    }
    Ok(FaceModel {
        mean,
        identity,
        expression,
        expression_names,
        triangles,
        tri_material,
        uv,
        albedo,
        eyes,
        landmarks,
        texture: TextureModel {
            mean: Texture {
                width: tw,
                height: th,
                uv_min,
                uv_max,
                texels,
            },
            sigma,
            modes: tex_modes,
            explained,
        },
        source_index,
        credits,
        derived: Default::default(),
    })
}
