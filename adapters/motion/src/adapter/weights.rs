//! The adapter MLP (128 → 512 → 512 → 120, SiLU) and loading its weights by state-dict name.

use std::path::Path;

use super::error::AdapterError;

/// Input width: 7 raw joints + normalised gripper + 15×7 normalised velocities + 15 gripper bits.
pub const INPUT_DIM: usize = 128;
/// Hidden width of both hidden layers.
pub const HIDDEN_DIM: usize = 512;
/// Control steps the adapter was trained for (15 Hz, 1 s).
pub const CHUNK_STEPS: usize = 15;
/// Output width: 15 steps × (7 joint deltas + gripper delta), all normalised to [−1, 1].
pub const OUTPUT_DIM: usize = CHUNK_STEPS * 8;

/// The three linear layers of the reference `Dynamics.net` (`net.0`, `net.2`, `net.4`; the odd
/// indices are the parameterless SiLUs). Weights are row-major `[out][in]` like PyTorch.
#[derive(Debug, Clone)]
pub struct AdapterMlp {
    layers: [Linear; 3],
}

#[derive(Debug, Clone)]
struct Linear {
    /// `[out][in]` row-major.
    weight: Vec<f32>,
    /// `[out]`.
    bias: Vec<f32>,
    inputs: usize,
    outputs: usize,
}

/// The state-dict names and shapes the reference writes.
const LAYOUT: [(&str, &str, usize, usize); 3] = [
    ("net.0.weight", "net.0.bias", INPUT_DIM, HIDDEN_DIM),
    ("net.2.weight", "net.2.bias", HIDDEN_DIM, HIDDEN_DIM),
    ("net.4.weight", "net.4.bias", HIDDEN_DIM, OUTPUT_DIM),
];

/// One named tensor as read from a file: shape, dtype name and f32 values (already widened).
pub struct RawTensor {
    pub shape: Vec<usize>,
    pub dtype: String,
    pub values: Option<Vec<f32>>,
}

impl AdapterMlp {
    /// Loads the weights from a torch zip (`.pth`, as released) or a safetensors file, chosen by
    /// the file's first bytes (a zip starts with `PK`).
    pub fn load(path: &Path) -> Result<Self, AdapterError> {
        let bytes = std::fs::read(path).map_err(|source| AdapterError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        if bytes.starts_with(b"PK") {
            Self::from_torch_zip(path, &bytes)
        } else {
            Self::from_safetensors_bytes(path, &bytes)
        }
    }

    /// Loads from safetensors bytes holding `net.{0,2,4}.{weight,bias}` as F32.
    pub fn from_safetensors_bytes(path: &Path, bytes: &[u8]) -> Result<Self, AdapterError> {
        let st = weaver_checkpoint::safetensors_file::deserialize(bytes).map_err(|reason| {
            AdapterError::MalformedWeights {
                path: path.to_path_buf(),
                reason,
            }
        })?;
        Self::from_lookup(|name| {
            let view = st.tensor(name).ok()?;
            let dtype = format!("{:?}", view.dtype());
            let values = (view.dtype() == safetensors::Dtype::F32)
                .then(|| weaver_checkpoint::tensor::f32s_from_le(view.data()));
            Some(RawTensor {
                shape: view.shape().to_vec(),
                dtype,
                values,
            })
        })
    }

    /// Loads from a PyTorch zip checkpoint (plain `state_dict()` at the pickle root) through
    /// `weaver-checkpoint`. Non-F32 float tensors are rejected rather than silently converted.
    pub fn from_torch_zip(path: &Path, bytes: &[u8]) -> Result<Self, AdapterError> {
        let malformed = |e: weaver_checkpoint::CheckpointError| AdapterError::MalformedWeights {
            path: path.to_path_buf(),
            reason: e.to_string(),
        };
        let mut archive =
            weaver_checkpoint::TorchArchive::from_bytes(bytes.to_vec()).map_err(malformed)?;
        let state_dict = archive.state_dict(&[]).map_err(malformed)?;
        Self::from_lookup(|name| {
            let (_, t) = state_dict.iter().find(|(n, _)| n == name)?;
            let f32_ok = t.dtype == weaver_checkpoint::DType::F32;
            Some(RawTensor {
                shape: t.shape.clone(),
                dtype: format!("{:?}", t.dtype),
                values: if f32_ok { t.to_f32_vec().ok() } else { None },
            })
        })
    }

    /// Builds the MLP from a name → tensor lookup, checking names, shapes, dtype and finiteness.
    pub fn from_lookup(
        mut lookup: impl FnMut(&'static str) -> Option<RawTensor>,
    ) -> Result<Self, AdapterError> {
        let mut take =
            |name: &'static str, expected: Vec<usize>| -> Result<Vec<f32>, AdapterError> {
                let t = lookup(name).ok_or(AdapterError::MissingTensor { name })?;
                if t.shape != expected {
                    return Err(AdapterError::TensorShape {
                        name,
                        expected,
                        found: t.shape,
                    });
                }
                let values = t.values.ok_or(AdapterError::TensorDtype {
                    name,
                    found: t.dtype,
                })?;
                if let Some(index) = values.iter().position(|v| !v.is_finite()) {
                    return Err(AdapterError::NonFiniteWeight { name, index });
                }
                Ok(values)
            };
        let mut build = |(w, b, inputs, outputs): (&'static str, &'static str, usize, usize)| {
            Ok::<_, AdapterError>(Linear {
                weight: take(w, vec![outputs, inputs])?,
                bias: take(b, vec![outputs])?,
                inputs,
                outputs,
            })
        };
        Ok(Self {
            layers: [build(LAYOUT[0])?, build(LAYOUT[1])?, build(LAYOUT[2])?],
        })
    }

    /// Forward pass for `batch` rows. `x` is `[batch][INPUT_DIM]`, `hidden_a`/`hidden_b` are
    /// scratch `[batch][HIDDEN_DIM]`, `out` receives `[batch][OUTPUT_DIM]`. Accumulates in f64 so
    /// the result is at least as close to the exact value as the f32 reference.
    pub fn forward(
        &self,
        batch: usize,
        x: &[f64],
        hidden_a: &mut [f64],
        hidden_b: &mut [f64],
        out: &mut [f64],
    ) {
        self.layers[0].apply(batch, x, hidden_a, true);
        self.layers[1].apply(batch, hidden_a, hidden_b, true);
        self.layers[2].apply(batch, hidden_b, out, false);
    }
}

impl Linear {
    fn apply(&self, batch: usize, x: &[f64], y: &mut [f64], silu: bool) {
        for o in 0..self.outputs {
            let row = &self.weight[o * self.inputs..(o + 1) * self.inputs];
            let bias = self.bias[o] as f64;
            for b in 0..batch {
                let xb = &x[b * self.inputs..(b + 1) * self.inputs];
                let dot: f64 = row.iter().zip(xb).map(|(w, v)| *w as f64 * v).sum();
                let z = dot + bias;
                y[b * self.outputs + o] = if silu { z / (1.0 + (-z).exp()) } else { z };
            }
        }
    }
}
