//! Weights by reference state-dict name, checked against the configuration at load.
//!
//! The reference stores a linear weight as (out_features, in_features) row-major, y = x · Wᵀ + b;
//! [`Linear`] keeps it packed into panels ([`Panels`]) at load. Everything is converted to f32 on
//! load (bf16/f16 widened exactly).

use std::collections::BTreeMap;

use weaver_checkpoint::tensor::{decode_le_f32, DType};

use super::config::{ModelConfig, MAX_HEAD_EMBED, MAX_TASK_DIM, WM_MLP_HIDDEN};
use super::error::LoadError;
use super::panel::Panels;

/// Affine map y = x · Wᵀ + b.
#[derive(Debug, Clone)]
pub struct Linear {
    /// W `[n_out][n_in]`, packed into 16-output panels once at load (the layout the product
    /// kernel streams; [`Panels::get`] reads W[j][p]).
    pub w: Panels,
    /// b, shape [n_out]; `None` for the reference's bias-free layers.
    pub b: Option<Vec<f32>>,
    /// Output features.
    pub n_out: usize,
    /// Input features.
    pub n_in: usize,
}

/// Reference `nets.MLP`: Linear → GELU(tanh) → Linear.
#[derive(Debug, Clone)]
pub struct Mlp {
    /// `c_fc`: n_in → hidden.
    pub fc: Linear,
    /// `c_proj`: hidden → n_out.
    pub proj: Linear,
}

/// One ST attention block (`wm.self_attn_blocks.{i}.blocks.{j}`).
#[derive(Debug, Clone)]
pub struct StBlock {
    /// `norm1.weight` [D].
    pub norm1: Vec<f32>,
    /// `attn.qkv_proj` (3D, D), no bias.
    pub qkv: Linear,
    /// `attn.q_norm.weight` [d_h], shared by all heads.
    pub q_norm: Vec<f32>,
    /// `attn.k_norm.weight` [d_h].
    pub k_norm: Vec<f32>,
    /// `attn.out_proj` (D, D) with bias.
    pub out: Linear,
    /// `norm2.weight` [D].
    pub norm2: Vec<f32>,
    /// `ffn.c_fc` (2·hidden, D).
    pub fc: Linear,
    /// `ffn.c_proj` (D, hidden).
    pub proj: Linear,
}

/// Input projector set (`wm.inp_prj` or `wm.mem_inp_prj`).
#[derive(Debug, Clone)]
pub struct InputProjector {
    /// Per view: Linear F → D, in `img_keys` order.
    pub views: Vec<Linear>,
    /// State MLP n_s → 512 → D.
    pub states: Mlp,
    /// Action MLP n_a → 512 → D.
    pub actions: Mlp,
}

/// Reward or critic head (`rm.net`, `critic.net`).
#[derive(Debug, Clone)]
pub struct ScoreHead {
    /// Per view: Linear F → E (applied to the patch mean).
    pub views: Vec<Linear>,
    /// n_s → hidden → E.
    pub states: Mlp,
    /// n_a → hidden → E.
    pub actions: Mlp,
    /// task_dim → hidden → E.
    pub task: Mlp,
    /// (K+3)·E → hidden → 1.
    pub out: Mlp,
}

impl ScoreHead {
    /// Embedding width E of each concatenated part.
    pub fn embed(&self) -> usize {
        self.states.proj.n_out
    }
    /// Task vector length the head expects.
    pub fn task_dim(&self) -> usize {
        self.task.fc.n_in
    }
}

/// All trainable tensors of the reference `WEAVER` module that inference uses.
#[derive(Debug, Clone)]
pub struct WeaverWeights {
    /// Per unit: [spatial, temporal].
    pub units: Vec<[StBlock; 2]>,
    /// `wm.fusion_proj` (D, 2D).
    pub fusion: Linear,
    /// `wm.ln_f.weight` [D].
    pub ln_f: Vec<f32>,
    /// `wm.inp_prj`.
    pub inp: InputProjector,
    /// `wm.mem_inp_prj` (present even if memory is off).
    pub mem: Option<InputProjector>,
    /// `wm.out_prj.<view>` (F, D), no bias.
    pub out_views: Vec<Linear>,
    /// `wm.out_prj.states` (n_s, D), no bias.
    pub out_states: Linear,
    /// `rm.net`.
    pub reward: ScoreHead,
    /// `critic.net`.
    pub critic: ScoreHead,
}

/// Tensors read from a file, taken one by one; what is left at the end is "unexpected".
pub struct TensorSet {
    tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    missing: Vec<String>,
    mis_shaped: Vec<(String, Vec<usize>, Vec<usize>)>,
    synth: Option<Synth>,
}

/// Random stand-in weights for benchmarks: every tensor asked for is drawn on the spot.
struct Synth {
    rng: super::sampler::GaussianRng,
    task_dim: usize,
    /// Every tensor drawn, kept when the weights must also reach another implementation
    /// ([`TensorSet::random_tensors`]); off for the large benchmark shapes.
    record: Option<Vec<NamedTensor>>,
}

/// (name, shape, values) of one tensor, in a file's naming.
pub type NamedTensor = (String, Vec<usize>, Vec<f32>);

/// Buffers the reference may save next to parameters; they are recomputed, so they are ignored.
fn is_ignorable_buffer(name: &str) -> bool {
    name == "wm._base_rope_ids"
        || name.ends_with("._rope_cos_table")
        || name.ends_with("._rope_sin_table")
        || name.ends_with("._temporal_ids")
}

/// A NaN or infinity in any weight poisons every score it reaches; named here, per tensor, rather
/// than found later as non-finite advantages.
fn check_finite(name: &str, values: &[f32]) -> Result<(), LoadError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(LoadError::NonFinite {
            name: name.to_string(),
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}

impl TensorSet {
    /// Parse a safetensors buffer, converting every float tensor to f32; every value must be
    /// finite.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, LoadError> {
        let st =
            weaver_checkpoint::safetensors_file::deserialize(bytes).map_err(LoadError::Format)?;
        let mut tensors = BTreeMap::new();
        for (name, view) in st.tensors() {
            if is_ignorable_buffer(&name) {
                continue;
            }
            let data = view.data();
            let values: Vec<f32> = match DType::from_safetensors(view.dtype()) {
                Some(dtype @ (DType::F32 | DType::BF16 | DType::F16)) => {
                    decode_le_f32(dtype, data).expect("float dtypes decode")
                }
                _ => {
                    return Err(LoadError::Dtype {
                        name,
                        dtype: format!("{:?}", view.dtype()),
                    })
                }
            };
            check_finite(&name, &values)?;
            tensors.insert(name, (view.shape().to_vec(), values));
        }
        Ok(Self {
            tensors,
            missing: Vec::new(),
            mis_shaped: Vec::new(),
            synth: None,
        })
    }

    /// Build from already converted tensors (name, shape, f32 values), e.g. a checkpoint
    /// converter's output. Ignorable buffers are dropped as in [`TensorSet::from_bytes`].
    pub fn from_f32_tensors(
        tensors: impl IntoIterator<Item = (String, Vec<usize>, Vec<f32>)>,
    ) -> Result<Self, LoadError> {
        let mut map = BTreeMap::new();
        for (name, shape, values) in tensors {
            if is_ignorable_buffer(&name) {
                continue;
            }
            let numel = shape.iter().try_fold(1usize, |n, &s| n.checked_mul(s));
            if numel != Some(values.len()) {
                return Err(LoadError::Inconsistent(format!(
                    "{name}: shape {shape:?} does not hold {} values",
                    values.len()
                )));
            }
            check_finite(&name, &values)?;
            map.insert(name, (shape, values));
        }
        Ok(Self {
            tensors: map,
            missing: Vec::new(),
            mis_shaped: Vec::new(),
            synth: None,
        })
    }

    /// A set that invents every tensor on request: N(0, 1/fan_in) matrices, biases N(0, 0.02²),
    /// norm gains 1 + N(0, 0.1²). For benchmarks of configs without a weights file.
    pub fn random(seed: u64, task_dim: usize) -> Self {
        Self {
            tensors: BTreeMap::new(),
            missing: Vec::new(),
            mis_shaped: Vec::new(),
            synth: Some(Synth {
                rng: super::sampler::GaussianRng::new(seed),
                task_dim,
                record: None,
            }),
        }
    }

    /// The tensors [`TensorSet::random`] draws for `cfg`, under the reference's names: loaded
    /// with [`TensorSet::from_f32_tensors`] they give the same model, and written to a file they
    /// give another implementation the same weights (weaver-bench's reference arm).
    pub fn random_tensors(
        seed: u64,
        task_dim: usize,
        cfg: &ModelConfig,
    ) -> Result<Vec<NamedTensor>, LoadError> {
        let mut set = Self::random(seed, task_dim);
        if let Some(sy) = set.synth.as_mut() {
            sy.record = Some(Vec::new());
        }
        set.build(cfg)?;
        Ok(set.synth.and_then(|s| s.record).unwrap_or_default())
    }

    /// Shape of a tensor still in the set.
    pub fn shape(&self, name: &str) -> Option<&[usize]> {
        self.tensors.get(name).map(|(s, _)| s.as_slice())
    }

    /// All (name, shape, values) in name order; used for hashing.
    pub fn iter(&self) -> impl Iterator<Item = (&String, &Vec<usize>, &Vec<f32>)> {
        self.tensors.iter().map(|(n, (s, v))| (n, s, v))
    }

    /// Remove and return a tensor, recording it as missing or mis-shaped if it does not fit.
    /// A tensor that does not fit comes back empty, not as a zero buffer of the expected shape:
    /// the load fails at the end anyway, and a config that asks for far more than the file
    /// holds must not allocate the difference just to say so.
    pub fn take(&mut self, name: &str, shape: &[usize]) -> Vec<f32> {
        if let Some(sy) = self.synth.as_mut() {
            let n: usize = shape.iter().product();
            let is_norm = name.ends_with("norm1.weight")
                || name.ends_with("norm2.weight")
                || name.ends_with("_norm.weight")
                || name.ends_with("ln_f.weight");
            let (mean, std) = if is_norm {
                (1.0, 0.1)
            } else if shape.len() == 1 {
                (0.0, 0.02)
            } else {
                (0.0, 1.0 / (*shape.last().unwrap_or(&1) as f32).sqrt())
            };
            let values: Vec<f32> = (0..n).map(|_| mean + std * sy.rng.normal()).collect();
            if let Some(record) = sy.record.as_mut() {
                record.push((name.to_string(), shape.to_vec(), values.clone()));
            }
            return values;
        }
        match self.tensors.remove(name) {
            None => {
                self.missing.push(name.to_string());
                Vec::new()
            }
            Some((found, values)) => {
                if found != shape {
                    self.mis_shaped
                        .push((name.to_string(), shape.to_vec(), found));
                    Vec::new()
                } else {
                    values
                }
            }
        }
    }

    fn linear(&mut self, prefix: &str, n_out: usize, n_in: usize, bias: bool) -> Linear {
        let w = self.take(&format!("{prefix}.weight"), &[n_out, n_in]);
        let b = bias.then(|| self.take(&format!("{prefix}.bias"), &[n_out]));
        Linear {
            w: Panels::pack(&w, n_out, n_in),
            b,
            n_out,
            n_in,
        }
    }

    fn mlp(&mut self, prefix: &str, n_in: usize, hidden: usize, n_out: usize) -> Mlp {
        Mlp {
            fc: self.linear(&format!("{prefix}.c_fc"), hidden, n_in, true),
            proj: self.linear(&format!("{prefix}.c_proj"), n_out, hidden, true),
        }
    }

    fn block(&mut self, prefix: &str, cfg: &ModelConfig) -> StBlock {
        let d = cfg.width;
        StBlock {
            norm1: self.take(&format!("{prefix}.norm1.weight"), &[d]),
            qkv: self.linear(&format!("{prefix}.attn.qkv_proj"), 3 * d, d, false),
            q_norm: self.take(&format!("{prefix}.attn.q_norm.weight"), &[cfg.head_dim]),
            k_norm: self.take(&format!("{prefix}.attn.k_norm.weight"), &[cfg.head_dim]),
            out: self.linear(&format!("{prefix}.attn.out_proj"), d, d, true),
            norm2: self.take(&format!("{prefix}.norm2.weight"), &[d]),
            fc: self.linear(&format!("{prefix}.ffn.c_fc"), 2 * cfg.ffn_hidden, d, true),
            proj: self.linear(&format!("{prefix}.ffn.c_proj"), d, cfg.ffn_hidden, true),
        }
    }

    fn projector(&mut self, prefix: &str, cfg: &ModelConfig) -> InputProjector {
        let d = cfg.width;
        InputProjector {
            views: cfg
                .views
                .iter()
                .map(|v| self.linear(&format!("{prefix}.{v}"), d, cfg.features, true))
                .collect(),
            states: self.mlp(&format!("{prefix}.states"), cfg.n_states, WM_MLP_HIDDEN, d),
            actions: self.mlp(
                &format!("{prefix}.actions"),
                cfg.n_actions,
                WM_MLP_HIDDEN,
                d,
            ),
        }
    }

    fn score_head(&mut self, prefix: &str, cfg: &ModelConfig) -> ScoreHead {
        let hid = cfg.head_hidden;
        // E and the task size are not config keys the reference resolves the same way
        // (`n_latent` is the CLIP size, not necessarily the task input), so read them off the file.
        // Only a matrix with elements and a size within the port's limits may set them: any
        // other shape (a scalar, [2^40, 0]) keeps the fallback, and `take` reports the tensor
        // as mis-shaped against it.
        let embed = match self.shape(&format!("{prefix}.inp_prj.states.c_proj.weight")) {
            Some(&[e, h]) if h >= 1 && (1..=MAX_HEAD_EMBED).contains(&e) => e,
            _ => cfg.width,
        };
        let synth_task = self.synth.as_ref().map_or(1, |s| s.task_dim);
        let task_dim = match self.shape(&format!("{prefix}.inp_prj.task.c_fc.weight")) {
            Some(&[h, t]) if h >= 1 && (1..=MAX_TASK_DIM).contains(&t) => t,
            _ => synth_task,
        };
        let k = cfg.views.len();
        ScoreHead {
            views: cfg
                .views
                .iter()
                .map(|v| self.linear(&format!("{prefix}.inp_prj.{v}"), embed, cfg.features, true))
                .collect(),
            states: self.mlp(
                &format!("{prefix}.inp_prj.states"),
                cfg.n_states,
                hid,
                embed,
            ),
            actions: self.mlp(
                &format!("{prefix}.inp_prj.actions"),
                cfg.n_actions,
                hid,
                embed,
            ),
            task: self.mlp(&format!("{prefix}.inp_prj.task"), task_dim, hid, embed),
            out: self.mlp(&format!("{prefix}.out_prj"), (k + 3) * embed, hid, 1),
        }
    }

    /// Build the model's weights, consuming every expected tensor; error lists all problems.
    pub fn into_weights(mut self, cfg: &ModelConfig) -> Result<WeaverWeights, LoadError> {
        self.build(cfg)
    }

    fn build(&mut self, cfg: &ModelConfig) -> Result<WeaverWeights, LoadError> {
        let d = cfg.width;
        let units = (0..cfg.n_units)
            .map(|i| {
                [
                    self.block(&format!("wm.self_attn_blocks.{i}.blocks.0"), cfg),
                    self.block(&format!("wm.self_attn_blocks.{i}.blocks.1"), cfg),
                ]
            })
            .collect();
        let fusion = self.linear("wm.fusion_proj", d, 2 * d, true);
        let ln_f = self.take("wm.ln_f.weight", &[d]);
        // Loaded by the reference but unused at inference (token dropping is training-only).
        let _mask_token = self.take("wm.mask_token", &[1, 1, d]);
        let inp = self.projector("wm.inp_prj", cfg);
        let mem_present =
            self.shape("wm.mem_inp_prj.states.c_fc.weight").is_some() || self.synth.is_some();
        let mem = (cfg.n_memory > 0 || mem_present).then(|| self.projector("wm.mem_inp_prj", cfg));
        let out_views = cfg
            .views
            .iter()
            .map(|v| self.linear(&format!("wm.out_prj.{v}"), cfg.features, d, false))
            .collect();
        let out_states = self.linear("wm.out_prj.states", cfg.n_states, d, false);
        let reward = self.score_head("rm.net", cfg);
        let critic = self.score_head("critic.net", cfg);
        let unexpected: Vec<String> = self.tensors.keys().cloned().collect();
        if !self.missing.is_empty() || !unexpected.is_empty() || !self.mis_shaped.is_empty() {
            return Err(LoadError::Mismatch {
                missing: std::mem::take(&mut self.missing),
                unexpected,
                mis_shaped: std::mem::take(&mut self.mis_shaped),
            });
        }
        if reward.task_dim() != critic.task_dim() {
            return Err(LoadError::Inconsistent(format!(
                "reward head task input {} differs from critic's {}",
                reward.task_dim(),
                critic.task_dim()
            )));
        }
        Ok(WeaverWeights {
            units,
            fusion,
            ln_f,
            inp,
            mem,
            out_views,
            out_states,
            reward,
            critic,
        })
    }
}

#[cfg(test)]
mod tests {
    use weaver_checkpoint::tensor::f16_to_f32;

    #[test]
    fn f16_widening_matches_known_values() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x3555), 0.333_251_95);
        assert_eq!(f16_to_f32(0x0001), 5.960_464_5e-8);
        assert!(f16_to_f32(0x7c00).is_infinite());
    }
}
