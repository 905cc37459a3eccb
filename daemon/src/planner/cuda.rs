//! The CUDA backend's side in the daemon: the model's dimensions for `weaver-cuda`'s plans
//! (always built), and with the `cuda` feature the [`PlanBackend`] over
//! `weaver_cuda::runtime::CudaPlanner`.
//!
//! **The `cuda` part has never run on a GPU** (written where none was available); the first run
//! of `tools/gpu-check.sh` on a GPU machine is its first execution.

use std::collections::HashMap;
use std::path::Path;

use weaver_cuda::ModelDims;

use weaver_model::weights::TensorSet;
use weaver_model::WeaverModel;

/// The dimensions `weaver-cuda` plans from, read off the resolved config and the head weights.
pub fn model_dims(model: &WeaverModel) -> ModelDims {
    config_dims(&model.cfg, model.weights.reward.embed(), model.task_dim())
}

/// [`model_dims`] without weights: the heads' embed width and the task vector length given.
pub fn config_dims(c: &weaver_model::ModelConfig, head_embed: usize, task_dim: usize) -> ModelDims {
    ModelDims {
        width: c.width,
        heads: c.n_heads,
        head_dim: c.head_dim,
        units: c.n_units,
        encoder_units: c.sprint_encoder_units,
        decoder_units: c.sprint_decoder_units,
        ffn_hidden: c.ffn_hidden,
        views: c.views.len(),
        patches: c.patches,
        features: c.features,
        rope_grid: c.rope_grid,
        n_states: c.n_states,
        n_actions: c.n_actions,
        n_history: c.n_history,
        n_memory: c.n_memory,
        head_hidden: c.head_hidden,
        head_embed,
        task_dim,
        discount: c.discount,
    }
}

/// Every tensor of a safetensors file by name, as f32 (what the device upload reads).
pub fn tensor_map(path: &Path) -> Result<HashMap<String, Vec<f32>>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let set = TensorSet::from_bytes(&bytes).map_err(|e| e.to_string())?;
    Ok(set
        .iter()
        .map(|(name, _, values)| (name.clone(), values.clone()))
        .collect())
}

#[cfg(feature = "cuda")]
pub use device::{planner_setup, CudaBackend};

#[cfg(feature = "cuda")]
mod device {
    use core::sync::atomic::AtomicBool;
    use std::path::Path;
    use std::sync::Arc;

    use shm_types::limits::STATE_DIM;
    use shm_types::services::monotonic_ns;
    use weaver_cuda::runtime::{CudaError, CudaPlanner, DecisionInputs, PlannerSetup};
    use weaver_cuda::{Maxima, Precision};
    use weaver_motion::adapter::{ActionAdapter, AdapterOutput};

    use super::{model_dims, tensor_map};
    use crate::planner::alignment::ActionAlignment;
    use crate::planner::backend::{BackendError, PlanBackend, PlanJob, PlanResult};
    use crate::planner::layout::{PlanLayout, ADAPTER_FRAMES};
    use crate::planner::weaver::SamplerSettings;
    use weaver_model::heads::argmax_first;
    use weaver_model::sampler::{schedule_rows, schedule_tau, GaussianRng};
    use weaver_model::WeaverModel;

    /// The planner setup for `model` at `maxima` in `precision`, with the CPU's RoPE tables.
    pub fn planner_setup(
        model: &WeaverModel,
        maxima: Maxima,
        precision: Precision,
    ) -> PlannerSetup {
        let (sp, tm) = model.rope_tables();
        PlannerSetup {
            dims: model_dims(model),
            views: model.cfg.views.clone(),
            maxima,
            precision,
            rope_spatial: (sp.cos.clone(), sp.sin.clone()),
            rope_temporal: (tm.cos.clone(), tm.sin.clone()),
        }
    }

    /// WEAVER on the GPU behind [`PlanBackend`]: adapter (CPU) → imagine and score (device).
    /// Same inputs, noise (the CPU's seeded generator, same draw order) and schedule as the
    /// CPU backend; all candidates in one batch (no anytime groups: `stop_by_ns` is not used,
    /// cancellation is checked before every denoising step).
    pub struct CudaBackend {
        planner: CudaPlanner,
        model: Arc<WeaverModel>,
        adapter: ActionAdapter,
        adapted: AdapterOutput,
        candidate_actions: Vec<f32>,
        noise_lat: Vec<f32>,
        noise_state: Vec<f32>,
        schedule: Vec<f32>,
        layout: PlanLayout,
        sampler: SamplerSettings,
    }

    impl CudaBackend {
        /// Sets up the device for `layout.max_candidates` × `sampler.horizon` (weights re-read
        /// from `weights` by reference name).
        pub fn new(
            model: &Arc<WeaverModel>,
            weights: &Path,
            adapter: ActionAdapter,
            layout: PlanLayout,
            sampler: SamplerSettings,
            precision: Precision,
        ) -> Result<Self, String> {
            if sampler.alignment != ActionAlignment::Reference {
                return Err(
                    "the cuda backend implements planner.action_alignment = reference only".into(),
                );
            }
            let maxima = Maxima {
                batch: layout.max_candidates,
                horizon: sampler.horizon,
                steps: sampler.steps,
                stagger: sampler.stagger,
            };
            let tensors = tensor_map(weights)?;
            let setup = planner_setup(model, maxima, precision);
            let planner = CudaPlanner::new(setup, &|name| tensors.get(name).cloned())
                .map_err(|e| e.to_string())?;
            let c = &model.cfg;
            let (b, h) = (layout.max_candidates, sampler.horizon);
            Ok(Self {
                planner,
                model: model.clone(),
                adapter,
                adapted: AdapterOutput::default(),
                candidate_actions: vec![0.0; b * h * STATE_DIM],
                noise_lat: vec![0.0; b * h * c.latent_per_frame()],
                noise_state: vec![0.0; b * h * c.n_states],
                schedule: vec![0.0; maxima.schedule_rows() * h],
                layout,
                sampler,
            })
        }
    }

    impl PlanBackend for CudaBackend {
        fn model_id(&self) -> [u8; 32] {
            self.model.model_id()
        }

        fn default_steps(&self) -> usize {
            self.sampler.steps
        }

        fn plan(
            &mut self,
            job: &PlanJob,
            cancel: &AtomicBool,
            out: &mut PlanResult,
        ) -> Result<(), BackendError> {
            out.compute_start_ns = monotonic_ns();
            let (b, h) = (job.candidates, self.sampler.horizon);
            let c = &self.model.cfg;
            let (kpf, ns, nh) = (c.latent_per_frame(), c.n_states, c.n_history);
            self.adapter
                .convert_batch(
                    &job.batch,
                    &crate::planner::weaver::measured(&job.start_state),
                    &mut self.adapted,
                )
                .map_err(|e| BackendError::Model(e.to_string()))?;
            for cand in 0..job.batch.n_candidates as usize {
                let actions = self.adapted.candidate_actions_norm(cand);
                for (f, frame) in out.wm_actions[cand]
                    .iter_mut()
                    .enumerate()
                    .take(ADAPTER_FRAMES)
                {
                    frame.copy_from_slice(&actions[f * STATE_DIM..(f + 1) * STATE_DIM]);
                }
                if cand < b {
                    self.candidate_actions[cand * h * STATE_DIM..(cand + 1) * h * STATE_DIM]
                        .copy_from_slice(&actions[..h * STATE_DIM]);
                }
            }
            // x₀ exactly as the CPU's NoiseSource::Seeded: per candidate, per future frame,
            // the latents then the states.
            let mut rng = GaussianRng::new(job.seed);
            for i in 0..b * h {
                rng.fill(&mut self.noise_lat[i * kpf..(i + 1) * kpf]);
                rng.fill(&mut self.noise_state[i * ns..(i + 1) * ns]);
            }
            let s = &self.sampler;
            let rows = schedule_rows(job.denoise_steps, s.stagger, h);
            for m in 0..rows {
                for i in 0..h {
                    self.schedule[m * h + i] =
                        schedule_tau(s.schedule, job.denoise_steps, s.stagger, m, i);
                }
            }
            let inputs = DecisionInputs {
                memory_latents: &job.memory_latents,
                memory_states: &job.memory_states,
                history_latents: &job.history_latents,
                history_states: &job.history_states,
                history_actions: &job.history_actions,
                task: &job.task,
                candidate_actions: &self.candidate_actions[..b * h * STATE_DIM],
                noise_latents: &self.noise_lat[..b * h * kpf],
                noise_states: &self.noise_state[..b * h * ns],
                schedule: &self.schedule[..rows * h],
                batch: b,
                evaluations: rows - 1,
            };
            let scores = self.planner.decide(&inputs, cancel).map_err(|e| match e {
                CudaError::Cancelled => BackendError::Cancelled,
                other => BackendError::Model(other.to_string()),
            })?;
            let t = nh + h;
            for cand in 0..b {
                out.rewards[cand][..t].copy_from_slice(&scores.rewards[cand * t..(cand + 1) * t]);
                out.values[cand][..t].copy_from_slice(&scores.values[cand * t..(cand + 1) * t]);
            }
            out.advantages[..b].copy_from_slice(scores.advantages);
            out.candidates = b;
            out.scored_frames = t;
            out.best = argmax_first(scores.advantages);
            out.compute_end_ns = monotonic_ns();
            let _ = &self.layout;
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use weaver_cuda::buffers::{BufferKind, BufferPlan};
    use weaver_cuda::{Maxima, Precision};

    // The dims read off the fixture's config and weights name exactly the fixture's tensors
    // (less the unused mask token) with their element counts.
    #[test]
    fn model_dims_of_the_tiny_fixture_cover_its_weights() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared/fixtures/weaver-tiny-steer");
        let cfg = weaver_model::ModelConfig::from_yaml_file(dir.join("config.yaml")).unwrap();
        let model = WeaverModel::load(cfg, dir.join("model.safetensors")).unwrap();
        let d = model_dims(&model);
        assert_eq!(
            (d.width, d.patches, d.features, d.task_dim, d.head_embed),
            (64, 60, 256, 32, 64)
        );
        d.validate().unwrap();
        let tensors = tensor_map(&dir.join("model.safetensors")).unwrap();
        let views: Vec<&str> = model.cfg.views.iter().map(String::as_str).collect();
        let m = Maxima {
            batch: 2,
            horizon: 3,
            steps: 4,
            stagger: 0,
        };
        let plan = BufferPlan::new(&d, m, Precision::F32, &views);
        let weights: Vec<_> = plan
            .buffers
            .iter()
            .filter(|b| b.kind == BufferKind::Weights)
            .collect();
        assert_eq!(weights.len() + 1, tensors.len(), "all but wm.mask_token");
        for w in weights {
            assert_eq!(tensors[&w.name].len(), w.elems, "{}", w.name);
        }
    }
}
