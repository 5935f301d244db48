//! The attention model's refinement of the lips and eyes ("MediaPipe Face Mesh" with
//! attention): the three MediaPipe custom ops the converted networks leave out, computed here.
//!
//! The backbone gives the 468-point mesh (192x192 crop pixels) and a 48x48x32 feature map. For
//! each of three regions (lips, left eye, right eye):
//! 1. **the region's frame** (MediaPipe's `Landmarks2TransformMatrix`): the mesh scaled to the
//!    feature map (`mesh_scale`), turned by `target - atan2` of the line between two of its
//!    points so that line is level, the bounding box of a subset of points in that turned frame,
//!    grown by `scale_x`, `scale_y`; the region maps a `crop_width` x `crop_height` grid onto it:
//!    `p_feature = centre + R(-r) * diag(sx * w / W, sy * h / H) * (p_grid - (W / 2, H / 2))`;
//! 2. **the crop** (`TransformTensorBilinear`): each grid pixel's centre mapped through that,
//!    less half a pixel, sampled bilinearly from the feature map (0 where it falls outside);
//! 3. the refinement network gives each region's points in grid units times `1 / mesh_scale`;
//!    **back to crop pixels** (`TransformLandmarks`): the region's linear part applied to them,
//!    plus its offset over `mesh_scale`;
//! 4. the refined points replace the mesh's points they stand for (the region's subset, in
//!    order: 80 lip points, 71 points of each eye and brow), their depth kept from the mesh.
//!
//! The regions' settings are read from the model by `scripts/convert-mediapipe.py` and shipped
//! beside it (`models/frontend/face_landmark_attention.json`).

use super::FrontendError;
use serde::Deserialize;

static PARAMS: &str = include_str!("../../models/frontend/face_landmark_attention.json");

/// Settings of one region, as the model's `Landmarks2TransformMatrix` op holds them.
#[derive(Clone, Debug, Deserialize)]
pub(super) struct Region {
    /// The mesh's scale to the feature map's pixels.
    mesh_scale: f32,
    left_rotation_idx: usize,
    right_rotation_idx: usize,
    target_rotation_radians: f32,
    /// The mesh points whose box places the region, and which its refined points replace.
    subset_idxs: Vec<usize>,
    /// The grid the region maps, pixels.
    output_width: usize,
    output_height: usize,
    scale_x: f32,
    scale_y: f32,
    /// The crop the network takes (the same grid).
    crop_width: usize,
    crop_height: usize,
}

/// A region placed on one mesh: `p_feature = lin * p_grid + offset`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Placement {
    lin: [[f32; 2]; 2],
    offset: [f32; 2],
}

/// The three regions, in the refinement network's input order.
pub(super) fn regions() -> Result<[Region; 3], FrontendError> {
    let regions: Vec<Region> = serde_json::from_str(PARAMS).map_err(|e| FrontendError::Load {
        model: "face_landmark_attention.json".to_string(),
        reason: e.to_string(),
    })?;
    let bad = |reason: String| FrontendError::Load {
        model: "face_landmark_attention.json".to_string(),
        reason,
    };
    let n = regions.len();
    let regions: [Region; 3] = regions
        .try_into()
        .map_err(|_| bad(format!("{n} regions, expected 3")))?;
    for r in &regions {
        let idx = [r.left_rotation_idx, r.right_rotation_idx];
        if idx
            .iter()
            .chain(&r.subset_idxs)
            .any(|&i| i >= super::MESH_POINTS)
            || r.subset_idxs.is_empty()
            || r.output_width == 0
            || r.output_height == 0
            || (r.crop_width, r.crop_height) != (r.output_width, r.output_height)
            || r.mesh_scale.is_nan()
            || r.mesh_scale <= 0.0
        {
            return Err(bad(format!("region settings out of range: {r:?}")));
        }
    }
    Ok(regions)
}

impl Region {
    /// Points the region's network output holds.
    pub(super) fn points(&self) -> usize {
        self.subset_idxs.len()
    }

    /// The region on `mesh` (468 `[x, y, z]`, crop pixels).
    pub(super) fn place(&self, mesh: &[[f32; 3]]) -> Placement {
        let s = self.mesh_scale;
        let at = |i: usize| [mesh[i][0] * s, mesh[i][1] * s];
        let (l, r) = (at(self.left_rotation_idx), at(self.right_rotation_idx));
        let rot = self.target_rotation_radians - (r[1] - l[1]).atan2(r[0] - l[0]);
        let (sin, cos) = rot.sin_cos();
        let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
        for &i in &self.subset_idxs {
            let p = at(i);
            let q = [cos * p[0] - sin * p[1], sin * p[0] + cos * p[1]];
            for k in 0..2 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
        }
        let (w, h) = (hi[0] - lo[0], hi[1] - lo[1]);
        let mid = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
        // Back from the turned frame: R(-rot).
        let centre = [cos * mid[0] + sin * mid[1], -sin * mid[0] + cos * mid[1]];
        let (ow, oh) = (self.output_width as f32, self.output_height as f32);
        let (sx, sy) = (self.scale_x * w / ow, self.scale_y * h / oh);
        let lin = [[cos * sx, sin * sy], [-sin * sx, cos * sy]];
        let offset = [
            centre[0] - lin[0][0] * ow / 2.0 - lin[0][1] * oh / 2.0,
            centre[1] - lin[1][0] * ow / 2.0 - lin[1][1] * oh / 2.0,
        ];
        Placement { lin, offset }
    }

    /// The region's crop of `features` (`[height][width][channels]`, row-major) into `out`
    /// (`[channels][crop_height][crop_width]`).
    pub(super) fn crop(
        &self,
        at: &Placement,
        features: &[f32],
        (height, width, channels): (usize, usize, usize),
        out: &mut Vec<f32>,
    ) {
        let (cw, ch) = (self.crop_width, self.crop_height);
        out.clear();
        out.resize(channels * cw * ch, 0.0);
        let plane = cw * ch;
        let (xmax, ymax) = ((width - 1) as f32, (height - 1) as f32);
        let texel = |y: usize, x: usize| &features[(y * width + x) * channels..][..channels];
        for gy in 0..ch {
            for gx in 0..cw {
                let (u, v) = (gx as f32 + 0.5, gy as f32 + 0.5);
                let x = at.lin[0][0] * u + at.lin[0][1] * v + at.offset[0] - 0.5;
                let y = at.lin[1][0] * u + at.lin[1][1] * v + at.offset[1] - 0.5;
                if !(x >= 0.0 && x <= xmax && y >= 0.0 && y <= ymax) {
                    continue;
                }
                let (x0, y0) = (x.floor() as usize, y.floor() as usize);
                let (fx, fy) = (x - x0 as f32, y - y0 as f32);
                let (x1, y1) = ((x0 + 1).min(width - 1), (y0 + 1).min(height - 1));
                // Past the last row or column the neighbour counts 0 (it has weight 0 there).
                let wx1 = if x0 + 1 < width { fx } else { 0.0 };
                let wy1 = if y0 + 1 < height { fy } else { 0.0 };
                let (q00, q01) = (texel(y0, x0), texel(y0, x1));
                let (q10, q11) = (texel(y1, x0), texel(y1, x1));
                let o = gy * cw + gx;
                for c in 0..channels {
                    let top = (1.0 - fx) * q00[c] + wx1 * q01[c];
                    let bottom = (1.0 - fx) * q10[c] + wx1 * q11[c];
                    out[c * plane + o] = (1.0 - fy) * top + wy1 * bottom;
                }
            }
        }
    }

    /// The network's points of this region (`[x, y]` pairs in grid units over `mesh_scale`)
    /// back to crop pixels, written over the mesh points they stand for.
    pub(super) fn write_back(&self, at: &Placement, raw: &[f32], mesh: &mut [[f32; 3]]) {
        let k = 1.0 / self.mesh_scale;
        for (p, &i) in raw.chunks_exact(2).zip(&self.subset_idxs) {
            mesh[i][0] = at.lin[0][0] * p[0] + at.lin[0][1] * p[1] + k * at.offset[0];
            mesh[i][1] = at.lin[1][0] * p[0] + at.lin[1][1] * p[1] + k * at.offset[1];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_settings_read() {
        let r = regions().unwrap();
        let n: Vec<usize> = r.iter().map(Region::points).collect();
        assert_eq!(n, [80, 71, 71]);
    }

    #[test]
    fn a_level_region_maps_its_grid_onto_the_box() {
        // A mesh whose subset spans x in [40, 104], y in [80, 112] (crop pixels), level.
        let r = Region {
            mesh_scale: 0.25,
            left_rotation_idx: 0,
            right_rotation_idx: 1,
            target_rotation_radians: 0.0,
            subset_idxs: vec![0, 1, 2, 3],
            output_width: 16,
            output_height: 16,
            scale_x: 1.0,
            scale_y: 1.0,
            crop_width: 16,
            crop_height: 16,
        };
        let mesh = [
            [40.0, 96.0, 0.0],
            [104.0, 96.0, 0.0],
            [72.0, 80.0, 0.0],
            [72.0, 112.0, 0.0],
        ];
        let at = r.place(&mesh);
        // Feature pixels: x in [10, 26], y in [20, 28]; grid corner (0, 0) at the box's corner.
        let map = |u: f32, v: f32| {
            [
                at.lin[0][0] * u + at.lin[0][1] * v + at.offset[0],
                at.lin[1][0] * u + at.lin[1][1] * v + at.offset[1],
            ]
        };
        let close =
            |a: [f32; 2], b: [f32; 2]| (a[0] - b[0]).abs() < 1e-4 && (a[1] - b[1]).abs() < 1e-4;
        assert!(close(map(0.0, 0.0), [10.0, 20.0]), "{:?}", map(0.0, 0.0));
        assert!(
            close(map(16.0, 16.0), [26.0, 28.0]),
            "{:?}",
            map(16.0, 16.0)
        );
        // A point at grid (8, 8) in the network's units (times 4) comes back at the box's
        // centre in crop pixels.
        let mut m = mesh.to_vec();
        r.write_back(&at, &[32.0, 32.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], &mut m);
        assert!(close([m[0][0], m[0][1]], [72.0, 96.0]), "{:?}", m[0]);
        // The crop of a feature map whose value is its x coordinate reads the mapped x.
        let (h, w) = (48, 48);
        let features: Vec<f32> = (0..h * w).map(|i| (i % w) as f32).collect();
        let mut out = Vec::new();
        r.crop(&at, &features, (h, w, 1), &mut out);
        let want = map(3.5, 5.5)[0] - 0.5;
        assert!(
            (out[5 * 16 + 3] - want).abs() < 1e-3,
            "{} {want}",
            out[5 * 16 + 3]
        );
    }
}
