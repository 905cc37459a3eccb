//! WEAVER world model on CPU, f32, faithful to the reference (`reference/weaver-inference.md`).
//!
//! Shape legend used across this module tree: B candidates, D width, H heads, d_h head dim,
//! K views, P patches per view, F features per patch, N = K·P + 3 tokens per frame, n_s / n_a
//! state / action dims, M memory frames, n_h history frames, h imagined frames,
//! T = n_h + h main frames, Tp = M + n_h prefix frames.
//!
//! * [`config`] — typed `config.yaml`; [`weights`] — state-dict loading;
//! * [`gemm`] — the matrix products ([`panel`]: layers on load-time packed weights; faer:
//!   attention's products of two activations); [`norm`], [`rope`], [`attention`], [`blocks`],
//!   [`forward`] — the dynamics transformer;
//! * [`sampler`] — schedule, Euler, seeded noise; [`heads`] — reward/critic and advantage;
//! * [`workspace`] — preallocated buffers; [`plan`] — the planning entry points;
//! * [`pool`] — the worker pool (fixed tiles → same bits at any thread count); [`simd`] —
//!   runtime AVX2 / AVX-512 dispatch of the element-wise kernels;
//! * [`golden`] — fixture-folder checks (`weaver-golden`); [`cost`] — analytic FLOP counts.
//!
//! Use from the compute thread (model and workspace are `Send`; the call allocates nothing after
//! the first one at the same thread count, and gives bit-identical results at any count):
//!
//! ```no_run
//! # use std::sync::atomic::AtomicBool;
//! # use weaver_model::*;
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let cfg = ModelConfig::from_yaml_file("config.yaml")?;
//! let model = WeaverModel::load(cfg, "model.safetensors")?;
//! let mut ws = Workspace::new(&model, 8, 3); // B_max, h_max
//! # let (mem, mem_s, hist, hist_s, hist_a, task, cand) = (vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
//! let inputs = PlanInputs {
//!     memory_latents: &mem, memory_states: &mem_s, history_latents: &hist, history_states: &hist_s,
//!     history_actions: &hist_a, task: &task, candidate_actions: &cand,
//!     last_history_actions: None, // or Some([B][n_a]): the training action slots
//! };
//! let settings = PlanSettings::from_config(&model.cfg, 4, 3); // B = 4, h = 3; S, w, schedule from config
//! let cancel = AtomicBool::new(false);
//! let scores = imagine_and_score(&model, &mut ws, &inputs, &NoiseSource::Seeded(7), &settings, &cancel)?;
//! let (_best, _adv, _rewards) = (scores.best, ws.advantages(), ws.rewards());
//! # Ok(()) }
//! ```

pub mod attention;
pub mod blocks;
pub mod config;
pub mod cost;
pub mod error;
pub mod forward;
pub mod gemm;
#[cfg(feature = "golden")]
pub mod golden;
pub mod heads;
pub mod norm;
pub mod panel;
pub mod plan;
pub mod pool;
pub mod rope;
pub mod sampler;
pub mod simd;
pub mod weights;
pub mod workspace;

use sha2::{Digest, Sha256};

pub use config::{ModelConfig, ScheduleKind};
pub use error::{ConfigError, LoadError, ModelError};
pub use forward::TapPoint;
pub use plan::{
    evaluate_uncached, imagine_and_score, imagine_in_groups, ForwardInputs, GroupControl,
    NoiseSource, PlanInputs, PlanScores, PlanSettings,
};
pub use weights::WeaverWeights;
pub use workspace::Workspace;

/// A loaded model: configuration, weights, RoPE tables and a content hash. Immutable; `Send + Sync`.
#[derive(Debug, Clone)]
pub struct WeaverModel {
    /// Resolved configuration.
    pub cfg: ModelConfig,
    /// Weights by reference name.
    pub weights: WeaverWeights,
    pub(crate) rope_spatial: rope::RopeTable,
    pub(crate) rope_temporal: rope::RopeTable,
    id: [u8; 32],
}

impl WeaverModel {
    /// Load a safetensors file (reference state-dict names) for `cfg`.
    pub fn load(cfg: ModelConfig, path: impl AsRef<std::path::Path>) -> Result<Self, LoadError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| LoadError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_safetensors_bytes(cfg, &bytes)
    }

    /// Load from an in-memory safetensors buffer.
    pub fn from_safetensors_bytes(cfg: ModelConfig, bytes: &[u8]) -> Result<Self, LoadError> {
        let set = weights::TensorSet::from_bytes(bytes)?;
        Self::from_tensor_set(cfg, set)
    }

    /// Build from an already parsed tensor set (e.g. produced by a checkpoint converter).
    pub fn from_tensor_set(cfg: ModelConfig, set: weights::TensorSet) -> Result<Self, LoadError> {
        let mut hasher = Sha256::new();
        hasher.update(b"weaver-model-id/v1\0");
        hasher.update(serde_json::to_vec(&cfg).map_err(|e| LoadError::Format(e.to_string()))?);
        for (name, shape, values) in set.iter() {
            hasher.update(name.as_bytes());
            hasher.update([0u8]);
            for s in shape {
                hasher.update((*s as u64).to_le_bytes());
            }
            for v in values {
                hasher.update(v.to_le_bytes());
            }
        }
        let id: [u8; 32] = hasher.finalize().into();
        let weights = set.into_weights(&cfg)?;
        Ok(Self {
            rope_spatial: rope::spatial_table(&cfg),
            rope_temporal: rope::temporal_table(&cfg),
            cfg,
            weights,
            id,
        })
    }

    /// SHA-256 over the resolved config (JSON) and every tensor (name, shape, f32 bytes) in name order.
    pub fn model_id(&self) -> [u8; 32] {
        self.id
    }

    /// The RoPE tables the forward pass uses (spatial [P][d_h/2], temporal [256][d_h/2]); the
    /// CUDA backend uploads these same tables rather than rebuilding them.
    pub fn rope_tables(&self) -> (&rope::RopeTable, &rope::RopeTable) {
        (&self.rope_spatial, &self.rope_temporal)
    }

    /// Task vector length the heads expect (from the weights, not from `n_latent`).
    pub fn task_dim(&self) -> usize {
        self.weights.reward.task_dim()
    }

    /// Every size a workspace buffer is derived from: a workspace serves exactly the models
    /// that agree on all of them.
    pub(crate) fn shape_key(&self) -> workspace::ShapeKey {
        let c = &self.cfg;
        let w = &self.weights;
        workspace::ShapeKey {
            width: c.width,
            tokens_per_frame: c.tokens_per_frame(),
            latent_per_frame: c.latent_per_frame(),
            views: c.views.len(),
            n_memory: c.n_memory,
            n_history: c.n_history,
            n_states: c.n_states,
            n_actions: c.n_actions,
            n_units: c.n_units,
            ffn_hidden: c.ffn_hidden,
            head_hidden: c.head_hidden,
            head_embed: (w.reward.embed(), w.critic.embed()),
            task_dim: self.task_dim(),
        }
    }
}
