//! One ONNX network run by tract: loaded and optimised once, then run on f32 inputs.

use tract_onnx::prelude::*;

use super::FrontendError;

/// The ONNX files of `models/frontend/`, embedded in the binary.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelFile {
    /// `face_detection_short_range.onnx`: input `[1, 3, 128, 128]`.
    ShortRange,
    /// `face_detection_full_range.onnx`: input `[1, 3, 192, 192]`.
    FullRange,
    /// `face_landmark_attention_mesh.onnx`, the face-mesh model's backbone: input
    /// `[1, 3, 192, 192]`; out the mesh, the face flag and the 48x48x32 feature map.
    AttentionMesh,
    /// `face_landmark_attention_refine.onnx`, its refinement: inputs three `[1, 32, 16, 16]`
    /// crops of the feature map (lips, left eye, right eye).
    AttentionRefine,
}

static SHORT_RANGE: &[u8] = include_bytes!("../../models/frontend/face_detection_short_range.onnx");
static FULL_RANGE: &[u8] = include_bytes!("../../models/frontend/face_detection_full_range.onnx");
static ATTENTION_MESH: &[u8] =
    include_bytes!("../../models/frontend/face_landmark_attention_mesh.onnx");
static ATTENTION_REFINE: &[u8] =
    include_bytes!("../../models/frontend/face_landmark_attention_refine.onnx");

impl ModelFile {
    /// Every model file.
    pub const ALL: [ModelFile; 4] = [
        ModelFile::ShortRange,
        ModelFile::FullRange,
        ModelFile::AttentionMesh,
        ModelFile::AttentionRefine,
    ];

    /// The file's name in `models/frontend/`.
    pub fn file_name(self) -> &'static str {
        match self {
            ModelFile::ShortRange => "face_detection_short_range.onnx",
            ModelFile::FullRange => "face_detection_full_range.onnx",
            ModelFile::AttentionMesh => "face_landmark_attention_mesh.onnx",
            ModelFile::AttentionRefine => "face_landmark_attention_refine.onnx",
        }
    }

    /// The embedded bytes of the file.
    pub fn embedded(self) -> &'static [u8] {
        match self {
            ModelFile::ShortRange => SHORT_RANGE,
            ModelFile::FullRange => FULL_RANGE,
            ModelFile::AttentionMesh => ATTENTION_MESH,
            ModelFile::AttentionRefine => ATTENTION_REFINE,
        }
    }
}

/// How [`Net::load_with`] compiles a network for running.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Plan {
    /// tract's code generation straight from the ONNX graph. For the networks shipped here it
    /// gives the same outputs as [`Plan::DeclutterAndCodegen`], bit for bit (checked by a
    /// test), and loads in about half the time: the decluttering passes are about 90 of the
    /// 175 ms that the detector and the face mesh take to load. The price is a plainer plan
    /// for the 1x1 convolutions (an im2col copy where the decluttered plan has a matrix
    /// product): the face mesh runs as fast, its refinement network about 2 % slower (0.04 ms
    /// a frame), so a process saves time over its first minute or so of frames and costs a
    /// fraction of a percent of a frame after that.
    Codegen,
    /// tract's decluttering passes first (`TypedModel::into_optimized`): the general path, for
    /// a network whose graph has something to simplify.
    DeclutterAndCodegen,
}

/// A network with NCHW f32 inputs of fixed shapes and f32 outputs.
pub struct Net {
    name: String,
    state: TypedSimpleState,
    input_shapes: Vec<Vec<usize>>,
    outputs: Vec<Vec<f32>>,
}

impl std::fmt::Debug for Net {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Net")
            .field("name", &self.name)
            .field("input_shapes", &self.input_shapes)
            .finish_non_exhaustive()
    }
}

impl Net {
    /// Loads the embedded model file `m`.
    pub fn embedded(m: ModelFile) -> Result<Net, FrontendError> {
        Net::load(m.file_name(), m.embedded())
    }

    /// Reads an ONNX model (`name` is for messages), fixes its input shapes from the file and
    /// compiles it for running ([`Plan::Codegen`]).
    pub fn load(name: &str, onnx: &[u8]) -> Result<Net, FrontendError> {
        Net::load_with(name, onnx, Plan::Codegen)
    }

    /// [`Net::load`] with the compilation `plan`.
    pub fn load_with(name: &str, onnx: &[u8], plan: Plan) -> Result<Net, FrontendError> {
        let fail = |e: TractError| FrontendError::Load {
            model: name.to_string(),
            reason: format!("{e:#}"),
        };
        let mut typed = tract_onnx::onnx()
            .model_for_read(&mut &onnx[..])
            .and_then(|m| m.into_typed())
            .map_err(fail)?;
        let input_shapes = (0..typed.inputs.len())
            .map(|k| {
                typed.input_fact(k).map_err(fail).and_then(|f| {
                    f.shape.as_concrete().map(<[usize]>::to_vec).ok_or_else(|| {
                        FrontendError::Load {
                            model: name.to_string(),
                            reason: format!("input {k} has no fixed shape"),
                        }
                    })
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        match plan {
            Plan::Codegen => typed.optimize(),
            Plan::DeclutterAndCodegen => typed.declutter().and_then(|()| typed.optimize()),
        }
        .map_err(fail)?;
        let plan = typed.into_runnable().map_err(fail)?;
        let n_out = plan.model().outputs.len();
        let state = plan.spawn().map_err(fail)?;
        Ok(Net {
            name: name.to_string(),
            state,
            input_shapes,
            outputs: vec![Vec::new(); n_out],
        })
    }

    /// The first input's shape, `[1, channels, height, width]`.
    pub fn input_shape(&self) -> &[usize] {
        &self.input_shapes[0]
    }

    /// Every input's shape, in the file's order.
    pub fn input_shapes(&self) -> &[Vec<usize>] {
        &self.input_shapes
    }

    /// Runs the network on `input` (row-major, of the input's shape); returns the outputs,
    /// flattened row-major, in the file's order.
    pub fn run(&mut self, input: &[f32]) -> Result<&[Vec<f32>], FrontendError> {
        self.run_inputs(&[input])
    }

    /// [`Net::run`] for a network of several inputs, in the file's order.
    pub fn run_inputs(&mut self, inputs: &[&[f32]]) -> Result<&[Vec<f32>], FrontendError> {
        let fail = |e: TractError| FrontendError::Run {
            model: self.name.clone(),
            reason: format!("{e:#}"),
        };
        if inputs.len() != self.input_shapes.len() {
            return Err(FrontendError::Run {
                model: self.name.clone(),
                reason: format!(
                    "{} inputs given, expected {}",
                    inputs.len(),
                    self.input_shapes.len()
                ),
            });
        }
        let tensors = inputs
            .iter()
            .zip(&self.input_shapes)
            .map(|(x, shape)| Tensor::from_shape(shape, x).map(|t| t.into_tvalue()))
            .collect::<TractResult<TVec<_>>>()
            .map_err(fail)?;
        let result = self.state.run(tensors).map_err(fail)?;
        for (dst, value) in self.outputs.iter_mut().zip(result.iter()) {
            let view = value.try_as_plain_ram().map_err(fail)?;
            let src = view.as_slice::<f32>().map_err(fail)?;
            dst.clear();
            dst.extend_from_slice(src);
        }
        Ok(&self.outputs)
    }

    /// Like [`Net::run`], checking that the outputs hold `sizes` values each.
    pub(crate) fn run_sized(
        &mut self,
        input: &[f32],
        sizes: &[usize],
    ) -> Result<&[Vec<f32>], FrontendError> {
        self.run_inputs_sized(&[input], sizes)
    }

    /// [`Net::run_inputs`], checking that the outputs hold `sizes` values each.
    pub(crate) fn run_inputs_sized(
        &mut self,
        inputs: &[&[f32]],
        sizes: &[usize],
    ) -> Result<&[Vec<f32>], FrontendError> {
        self.run_inputs(inputs)?;
        let got: Vec<usize> = self.outputs.iter().map(Vec::len).collect();
        if got != sizes {
            return Err(FrontendError::Run {
                model: self.name.clone(),
                reason: format!("outputs of {got:?} values, expected {sizes:?}"),
            });
        }
        Ok(&self.outputs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fixed inputs of `net`'s shapes: a ramp folded into [-1, 1].
    fn inputs(net: &Net) -> Vec<Vec<f32>> {
        net.input_shapes()
            .iter()
            .map(|shape| {
                let n: usize = shape.iter().product();
                (0..n)
                    .map(|i| ((i * 7919) % 2001) as f32 / 1000.0 - 1.0)
                    .collect()
            })
            .collect()
    }

    #[test]
    fn code_generation_alone_gives_the_decluttered_networks_outputs() {
        for m in ModelFile::ALL {
            let mut quick = Net::load_with(m.file_name(), m.embedded(), Plan::Codegen).unwrap();
            let mut full =
                Net::load_with(m.file_name(), m.embedded(), Plan::DeclutterAndCodegen).unwrap();
            let x = inputs(&quick);
            let x: Vec<&[f32]> = x.iter().map(Vec::as_slice).collect();
            let a = quick.run_inputs(&x).unwrap().to_vec();
            let b = full.run_inputs(&x).unwrap();
            assert_eq!(a.len(), b.len(), "{}", m.file_name());
            for (k, (a, b)) in a.iter().zip(b).enumerate() {
                assert!(!a.is_empty(), "{} output {k} is empty", m.file_name());
                assert!(
                    a == b,
                    "{} output {k}: largest difference {}",
                    m.file_name(),
                    a.iter()
                        .zip(b)
                        .map(|(p, q)| (p - q).abs())
                        .fold(0.0, f32::max)
                );
            }
        }
    }
}
