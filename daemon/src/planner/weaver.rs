//! The CPU WEAVER backend: the production implementation of [`PlanBackend`] (its executor,
//! [`weaver_decision::executor::AdapterExecutor`], is shared with the offline tools).

use core::sync::atomic::AtomicBool;
use std::sync::Arc;

use shm_types::limits::STATE_DIM;
use shm_types::services::monotonic_ns;
use weaver_decision::alignment::{imagine_aligned, ActionAlignment, AlignedScores, AlignedScratch};
use weaver_decision::executor::adapt;
use weaver_decision::layout::{PlanLayout, ADAPTER_FRAMES};
use weaver_model::{
    GroupControl, ModelError, PlanInputs, PlanSettings, ScheduleKind, WeaverModel, Workspace,
};
use weaver_motion::adapter::{ActionAdapter, AdapterOutput};

use super::backend::{BackendError, PlanBackend, PlanJob, PlanResult, MAX_SCORED_FRAMES};

/// Sampler settings the daemon runs the model with (config values after CLI/TOML overrides).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SamplerSettings {
    /// Imagined frames h.
    pub horizon_frames: usize,
    /// Euler steps S.
    pub denoise_steps: usize,
    /// Stagger width w.
    pub stagger_width: usize,
    /// Schedule shape.
    pub schedule: ScheduleKind,
    /// Threads of the model's worker pool (0 = one per CPU of the process's affinity); results are bit-identical at any
    /// count and warm decisions allocate nothing at any count.
    pub threads: usize,
    /// Action-slot convention of the model inputs.
    pub alignment: ActionAlignment,
}

pub use weaver_model::plan::ANYTIME_GROUP;

/// Whether to imagine another group: only if it is predicted (by the last group's measured
/// time, i.e. by what the machine delivers right now) to end by `stop_by_ns`.
pub fn next_group_fits(now_ns: u64, last_group_ns: u64, stop_by_ns: u64) -> GroupControl {
    if stop_by_ns == 0 || now_ns.saturating_add(last_group_ns) <= stop_by_ns {
        GroupControl::Continue
    } else {
        GroupControl::Stop
    }
}

/// WEAVER on CPU behind [`PlanBackend`]: adapter → imagine (shared prefix, KV cache) → score.
pub struct WeaverBackend {
    model: Arc<WeaverModel>,
    workspace: Workspace,
    aligned: AlignedScratch,
    adapter: ActionAdapter,
    adapted: AdapterOutput,
    /// Per-candidate scores `[B_max][n_h + h]` / `[B_max]`.
    rewards: Vec<f32>,
    values: Vec<f32>,
    advantages: Vec<f32>,
    /// Candidate actions fed to the model `[B_max][h][8]`.
    candidate_actions: Vec<f32>,
    layout: PlanLayout,
    sampler: SamplerSettings,
}

impl WeaverBackend {
    /// Preallocates the workspace for `layout.max_candidates` candidates and `sampler.horizon`.
    pub fn new(
        model: Arc<WeaverModel>,
        adapter: ActionAdapter,
        layout: PlanLayout,
        sampler: SamplerSettings,
    ) -> Self {
        let mut workspace = Workspace::new(&model, layout.max_candidates, sampler.horizon_frames);
        if sampler.alignment == ActionAlignment::Training {
            workspace = workspace.with_candidate_tails(&model);
        }
        let scored = layout.max_candidates * (layout.history_frames + sampler.horizon_frames);
        Self {
            aligned: AlignedScratch::new(&model, layout.max_candidates, sampler.horizon_frames),
            rewards: vec![0.0; scored],
            values: vec![0.0; scored],
            advantages: vec![0.0; layout.max_candidates],
            model,
            workspace,
            adapter,
            adapted: AdapterOutput::default(),
            candidate_actions: vec![
                0.0;
                layout.max_candidates * sampler.horizon_frames * STATE_DIM
            ],
            layout,
            sampler,
        }
    }
}

impl PlanBackend for WeaverBackend {
    fn model_id(&self) -> [u8; 32] {
        self.model.model_id()
    }

    fn on_compute_thread(&mut self) {
        // The warm-up ran on the main thread, whose priority the pool's workers inherited.
        self.workspace.respawn_pool();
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
        let b = job.candidates;
        let h = self.sampler.horizon_frames;
        adapt(
            &mut self.adapter,
            &job.batch,
            &job.start_state,
            &mut self.adapted,
        )
        .map_err(BackendError::Model)?;
        for c in 0..job.batch.n_candidates as usize {
            let actions = self.adapted.candidate_actions_norm(c);
            for (f, frame) in out.wm_actions[c]
                .iter_mut()
                .enumerate()
                .take(ADAPTER_FRAMES)
            {
                frame.copy_from_slice(&actions[f * STATE_DIM..(f + 1) * STATE_DIM]);
            }
            if c < b {
                self.candidate_actions[c * h * STATE_DIM..(c + 1) * h * STATE_DIM]
                    .copy_from_slice(&actions[..h * STATE_DIM]);
            }
        }
        let inputs = PlanInputs {
            memory_latents: &job.memory_latents,
            memory_states: &job.memory_states,
            history_latents: &job.history_latents,
            history_states: &job.history_states,
            history_actions: &job.history_actions,
            task: &job.task,
            candidate_actions: &self.candidate_actions[..b * h * STATE_DIM],
            last_history_actions: None,
        };
        let settings = PlanSettings {
            batch: b,
            horizon_frames: h,
            denoise_steps: job.denoise_steps,
            stagger_width: self.sampler.stagger_width,
            schedule: self.sampler.schedule,
            use_kv_cache: true,
            threads: self.sampler.threads,
        };
        let stop_by = job.stop_by_ns;
        let mut group_start = monotonic_ns();
        let mut after_group = |scored: usize| {
            let now = monotonic_ns();
            let took = now.saturating_sub(group_start);
            group_start = now;
            // Called with 0 after the shared prefix: only starts the clock of the first group.
            if scored == 0 {
                GroupControl::Continue
            } else {
                next_group_fits(now, took, stop_by)
            }
        };
        let alignment = self.sampler.alignment;
        let nh = self.layout.history_frames;
        let wm = &out.wm_actions;
        let shared = &job.history_actions;
        let fed = |c: usize, f: usize| {
            let mut a = [0.0f32; STATE_DIM];
            a.copy_from_slice(alignment.fed_action(shared, &wm[c], nh, f));
            a
        };
        let t = self.layout.scored_frames().min(MAX_SCORED_FRAMES);
        let scores = imagine_aligned(
            alignment,
            &self.model,
            &mut self.workspace,
            &mut self.aligned,
            &inputs,
            &fed,
            job.seed,
            &settings,
            ANYTIME_GROUP,
            cancel,
            AlignedScores {
                rewards: &mut self.rewards[..b * t],
                values: &mut self.values[..b * t],
                advantages: &mut self.advantages[..b],
                states: None,
            },
            &mut after_group,
        )
        .map_err(|e| match e {
            ModelError::Cancelled => BackendError::Cancelled,
            other => BackendError::Model(other.to_string()),
        })?;
        let scored = scores.scored;
        for c in 0..scored {
            out.rewards[c][..t].copy_from_slice(&self.rewards[c * t..(c + 1) * t]);
            out.values[c][..t].copy_from_slice(&self.values[c * t..(c + 1) * t]);
        }
        out.advantages[..scored].copy_from_slice(&self.advantages[..scored]);
        out.candidates = scored;
        out.scored_frames = t;
        out.best = scores.best;
        out.compute_end_ns = monotonic_ns();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn another_group_starts_only_if_it_is_predicted_to_end_in_time() {
        // Last group took 30 ms; 40 ms left → go on; 20 ms left → stop; no limit → go on.
        assert_eq!(next_group_fits(100, 30, 140), GroupControl::Continue);
        assert_eq!(next_group_fits(100, 30, 120), GroupControl::Stop);
        assert_eq!(next_group_fits(100, 30, 0), GroupControl::Continue);
        assert_eq!(next_group_fits(u64::MAX - 1, 30, 5), GroupControl::Stop);
    }
}
