//! The CUDA backend's side in the daemon (feature `cuda`): the [`PlanBackend`] over
//! `weaver_cuda::runtime::CudaPlanner` (the model's dimensions and setup for it are in
//! `weaver_decision::cuda`, shared with `weaver-golden`/`weaver-bench --backend cuda`).
//!
//! **The `cuda` part has never run on a GPU** (written where none was available); the first run
//! of `tools/gpu-check.sh` on a GPU machine is its first execution.

#[cfg(feature = "cuda")]
pub use device::CudaBackend;

#[cfg(feature = "cuda")]
mod device {
    use core::sync::atomic::AtomicBool;
    use std::path::Path;
    use std::sync::Arc;

    use shm_types::limits::STATE_DIM;
    use shm_types::services::monotonic_ns;
    use weaver_cuda::runtime::{CudaError, CudaPlanner, DecisionInputs};
    use weaver_cuda::{Maxima, Precision};
    use weaver_motion::adapter::{ActionAdapter, AdapterOutput};

    use crate::planner::backend::{BackendError, PlanBackend, PlanJob, PlanResult};
    use crate::planner::weaver::SamplerSettings;
    use weaver_decision::alignment::ActionAlignment;
    use weaver_decision::cuda::{planner_setup, tensor_map};
    use weaver_decision::executor::measured;
    use weaver_decision::layout::{PlanLayout, ADAPTER_FRAMES};
    use weaver_model::heads::argmax_first;
    use weaver_model::sampler::{schedule_rows, schedule_tau, GaussianRng};
    use weaver_model::WeaverModel;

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
                horizon: sampler.horizon_frames,
                steps: sampler.denoise_steps,
                stagger: sampler.stagger_width,
            };
            let tensors = tensor_map(weights)?;
            let setup = planner_setup(model, maxima, precision);
            let planner = CudaPlanner::new(setup, &|name| tensors.get(name).cloned())
                .map_err(|e| e.to_string())?;
            let c = &model.cfg;
            let (b, h) = (layout.max_candidates, sampler.horizon_frames);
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
            self.sampler.denoise_steps
        }

        fn plan(
            &mut self,
            job: &PlanJob,
            cancel: &AtomicBool,
            out: &mut PlanResult,
        ) -> Result<(), BackendError> {
            out.compute_start_ns = monotonic_ns();
            let (b, h) = (job.candidates, self.sampler.horizon_frames);
            let c = &self.model.cfg;
            let (kpf, ns, nh) = (c.latent_per_frame(), c.n_states, c.n_history);
            self.adapter
                .convert_batch(&job.batch, &measured(&job.start_state), &mut self.adapted)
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
            let rows = schedule_rows(job.denoise_steps, s.stagger_width, h);
            for m in 0..rows {
                for i in 0..h {
                    self.schedule[m * h + i] =
                        schedule_tau(s.schedule, job.denoise_steps, s.stagger_width, m, i);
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
