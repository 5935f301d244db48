//! MediaPipe's face-mesh landmark model with attention ("MediaPipe Face Mesh", 468 points, the
//! lips and eyes refined).
//!
//! Per call:
//! 1. the region ([`Roi`]: a square, turned so that the eyes are level) is resampled to the
//!    model's 192x192 input (area-averaged when shrinking, then turned by bilinear
//!    interpolation; the frame's edge pixels repeated outside it), RGB as `v / 255`;
//! 2. the backbone gives 468 points `(x, y, z)` in input pixels (x and y edge-based, z scaled
//!    like x), a face-presence logit and a feature map; the refinement network reads three
//!    crops of the feature map placed by the mesh and gives the lips' and eyes' points, which
//!    replace the mesh's (`refine.rs`);
//! 3. the points are mapped back through the region: `(x, y)` to frame pixels (pixel centres at
//!    integer coordinates), z times the region's side over 192; the presence is the logistic
//!    function of the logit.

use super::net::{ModelFile, Net};
use super::refine::{Placement, Region, regions};
use super::sample::{Scratch, crop};
use super::{FaceMesh, FrontendError, MESH_POINTS, Roi, sigmoid};
use crate::capture::Frame;

/// Side of the model's square input, pixels.
const INPUT: usize = super::MESH_INPUT_PX;
/// The backbone's feature map that the refinement crops from: height, width, channels.
const FEATURES: (usize, usize, usize) = (48, 48, 32);

pub(super) struct LandmarkModel {
    mesh_net: Net,
    refine_net: Net,
    regions: [Region; 3],
    input: Vec<f32>,
    crops: [Vec<f32>; 3],
    scratch: Scratch,
}

impl LandmarkModel {
    pub(super) fn new() -> Result<LandmarkModel, FrontendError> {
        let mesh_net = Net::embedded(ModelFile::AttentionMesh)?;
        if mesh_net.input_shape() != [1, 3, INPUT, INPUT] {
            return Err(FrontendError::Load {
                model: ModelFile::AttentionMesh.file_name().to_string(),
                reason: format!(
                    "input shape {:?}, expected [1, 3, {INPUT}, {INPUT}]",
                    mesh_net.input_shape()
                ),
            });
        }
        let refine_net = Net::embedded(ModelFile::AttentionRefine)?;
        let regions = regions()?;
        let want: Vec<Vec<usize>> = regions
            .iter()
            .map(|_| vec![1, FEATURES.2, 16, 16])
            .collect();
        if refine_net.input_shapes() != want.as_slice() {
            return Err(FrontendError::Load {
                model: ModelFile::AttentionRefine.file_name().to_string(),
                reason: format!(
                    "input shapes {:?}, expected {want:?}",
                    refine_net.input_shapes()
                ),
            });
        }
        Ok(LandmarkModel {
            mesh_net,
            refine_net,
            regions,
            input: Vec::new(),
            crops: Default::default(),
            scratch: Scratch::default(),
        })
    }

    pub(super) fn run(&mut self, frame: &Frame, roi: &Roi) -> Result<FaceMesh, FrontendError> {
        crop(
            frame,
            roi,
            INPUT,
            1.0 / 255.0,
            0.0,
            &mut self.input,
            &mut self.scratch,
        );
        let (h, w, c) = FEATURES;
        let outputs = self
            .mesh_net
            .run_inputs_sized(&[&self.input], &[MESH_POINTS * 3, 1, h * w * c])?;
        let logit = outputs[1][0];
        // Crop pixels until the end, where they go to the frame.
        let mut points: Vec<[f32; 3]> = outputs[0]
            .chunks_exact(3)
            .map(|p| [p[0], p[1], p[2]])
            .collect();
        let features = &outputs[2];
        let places: [Placement; 3] = self.regions.each_ref().map(|r| r.place(&points));
        for ((region, at), out) in self.regions.iter().zip(&places).zip(self.crops.iter_mut()) {
            region.crop(at, features, FEATURES, out);
        }
        let [lips, left, right] = &self.crops;
        // Lips, left eye, left iris, right eye, right iris.
        let (n0, n1, n2) = (
            self.regions[0].points(),
            self.regions[1].points(),
            self.regions[2].points(),
        );
        let refined = self
            .refine_net
            .run_inputs_sized(&[lips, left, right], &[2 * n0, 2 * n1, 10, 2 * n2, 10])?;
        for (region, (at, raw)) in
            self.regions
                .iter()
                .zip(places.iter().zip([&refined[0], &refined[1], &refined[3]]))
        {
            region.write_back(at, raw, &mut points);
        }
        let n = INPUT as f32;
        let z_scale = roi.size / n;
        for p in &mut points {
            let [x, y] = roi.frame_point(p[0] / n - 0.5, p[1] / n - 0.5);
            *p = [x, y, p[2] * z_scale];
        }
        Ok(FaceMesh {
            points,
            presence: sigmoid(logit),
            presence_logit: logit,
            roi: *roi,
        })
    }
}
