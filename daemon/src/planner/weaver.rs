//! The CPU WEAVER backend and the adapters-based executor: the production implementations of
//! [`PlanBackend`] and [`ChunkExecutor`].

use core::sync::atomic::AtomicBool;
use std::sync::Arc;

use shm_types::limits::{ARM_JOINTS, MAX_CHUNK_STEPS, STATE_DIM};
use shm_types::services::monotonic_ns;
use shm_types::{CandidateBatch, SetpointTrajectory};
use weaver_motion::adapter::{ActionAdapter, AdapterOutput, ChunkView, RawState};
use weaver_motion::planner::SetpointPlanner;

use weaver_model::{
    GroupControl, ModelConfig, ModelError, PlanInputs, PlanSettings, ScheduleKind, WeaverModel,
    Workspace,
};

use super::alignment::{imagine_aligned, ActionAlignment, AlignedScores, AlignedScratch};
use super::backend::{BackendError, PlanBackend, PlanJob, PlanResult, MAX_SCORED_FRAMES};
use super::executor::ChunkExecutor;
use super::layout::{PlanLayout, ADAPTER_FRAMES};

/// Sampler settings the daemon runs the model with (config values after CLI/TOML overrides).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SamplerSettings {
    /// Imagined frames h.
    pub horizon: usize,
    /// Euler steps S.
    pub steps: usize,
    /// Stagger width w.
    pub stagger: usize,
    /// Schedule shape.
    pub schedule: ScheduleKind,
    /// Threads of the model's worker pool (0 = one per core); results are bit-identical at any
    /// count and warm decisions allocate nothing at any count.
    pub threads: usize,
    /// Action-slot convention of the model inputs.
    pub alignment: ActionAlignment,
}

/// Candidates imagined per group in anytime planning: small enough that a loaded machine still
/// finishes a group before the deadline, large enough that a group keeps two threads busy.
pub const ANYTIME_GROUP: usize = 2;

/// Whether to imagine another group: only if it is predicted (by the last group's measured
/// time, i.e. by what the machine delivers right now) to end by `stop_by_ns`.
pub fn next_group_fits(now_ns: u64, last_group_ns: u64, stop_by_ns: u64) -> GroupControl {
    if stop_by_ns == 0 || now_ns.saturating_add(last_group_ns) <= stop_by_ns {
        GroupControl::Continue
    } else {
        GroupControl::Stop
    }
}

/// Derives the planner's shapes from a model config.
pub fn plan_layout(model: &WeaverModel, max_candidates: usize, horizon: usize) -> PlanLayout {
    let c: &ModelConfig = &model.cfg;
    PlanLayout {
        views: c.views.len(),
        tokens_per_view: c.patches,
        features_per_token: c.features,
        memory_frames: c.n_memory,
        memory_stride: c.t_memory,
        history_frames: c.n_history,
        horizon_frames: horizon,
        task_dim: model.weights.reward.task_dim(),
        max_candidates,
    }
}

/// Converts a candidate batch into each candidate's normalised WM actions (adapter §7.2).
fn adapt(
    adapter: &mut ActionAdapter,
    batch: &CandidateBatch,
    start_state: &[f32; STATE_DIM],
    out: &mut AdapterOutput,
) -> Result<(), String> {
    adapter
        .convert_batch(batch, &measured(start_state), out)
        .map_err(|e| e.to_string())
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
        let workspace = Workspace::new(&model, layout.max_candidates, sampler.horizon);
        let scored = layout.max_candidates * (layout.history_frames + sampler.horizon);
        Self {
            aligned: AlignedScratch::new(&model, layout.max_candidates, sampler.horizon),
            rewards: vec![0.0; scored],
            values: vec![0.0; scored],
            advantages: vec![0.0; layout.max_candidates],
            model,
            workspace,
            adapter,
            adapted: AdapterOutput::default(),
            candidate_actions: vec![0.0; layout.max_candidates * sampler.horizon * STATE_DIM],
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
        self.sampler.steps
    }

    fn plan(
        &mut self,
        job: &PlanJob,
        cancel: &AtomicBool,
        out: &mut PlanResult,
    ) -> Result<(), BackendError> {
        out.compute_start_ns = monotonic_ns();
        let b = job.candidates;
        let h = self.sampler.horizon;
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
        };
        let settings = PlanSettings {
            batch: b,
            horizon: h,
            steps: job.denoise_steps,
            stagger: self.sampler.stagger,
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

/// Executes candidates on the robot side: adapter (history actions) and the adapters crate's
/// setpoint planner (command model + Ruckig smoothing, continuous with the previous trajectory).
pub struct AdapterExecutor {
    adapter: ActionAdapter,
    adapted: AdapterOutput,
    follow_adapter: bool,
    setpoints: SetpointPlanner,
}

impl AdapterExecutor {
    pub fn new(adapter: ActionAdapter, follow_adapter: bool, setpoints: SetpointPlanner) -> Self {
        Self {
            adapter,
            adapted: AdapterOutput::default(),
            follow_adapter,
            setpoints,
        }
    }
}

pub(crate) fn measured(start_state: &[f32; STATE_DIM]) -> RawState {
    let mut q_rad = [0.0f64; ARM_JOINTS];
    for (q, s) in q_rad.iter_mut().zip(start_state.iter()) {
        *q = *s as f64;
    }
    RawState {
        q_rad,
        gripper: start_state[ARM_JOINTS] as f64,
    }
}

impl ChunkExecutor for AdapterExecutor {
    fn wm_actions(
        &mut self,
        batch: &CandidateBatch,
        candidate: usize,
        start_state: &[f32; STATE_DIM],
        out: &mut [[f32; STATE_DIM]; ADAPTER_FRAMES],
    ) -> Result<(), String> {
        // Only the executed candidate: this runs on the I/O thread for fallbacks, inside the
        // deadline margin, so it must not pay for all B.
        let start = CandidateBatch::index(candidate, 0, 0);
        let steps = batch.n_steps as usize;
        let one = ChunkView::new(&batch.chunks[start..], 1, steps, MAX_CHUNK_STEPS)
            .map_err(|e| e.to_string())?;
        self.adapter
            .convert(
                one,
                std::slice::from_ref(&measured(start_state)),
                &mut self.adapted,
            )
            .map_err(|e| e.to_string())?;
        let actions = self.adapted.candidate_actions_norm(0);
        for (f, frame) in out.iter_mut().enumerate() {
            frame.copy_from_slice(&actions[f * STATE_DIM..(f + 1) * STATE_DIM]);
        }
        Ok(())
    }

    fn trajectory(
        &mut self,
        batch: &CandidateBatch,
        candidate: usize,
        start_state: &[f32; STATE_DIM],
        activation_ns: u64,
        out: &mut SetpointTrajectory,
    ) -> Result<(), String> {
        let chunks = ChunkView::from_batch(batch).map_err(|e| e.to_string())?;
        if self.follow_adapter {
            adapt(&mut self.adapter, batch, start_state, &mut self.adapted)?;
        }
        self.setpoints
            .plan(
                &chunks,
                &self.adapted,
                candidate,
                activation_ns,
                &measured(start_state),
                out,
            )
            .map(|_| ())
            .map_err(|e| e.to_string())
    }

    fn hold(
        &mut self,
        start_state: &[f32; STATE_DIM],
        activation_ns: u64,
        out: &mut SetpointTrajectory,
    ) {
        let at_rest = measured(start_state);
        if self.setpoints.hold(activation_ns, &at_rest, out).is_err() {
            // Cannot plan even a stop (inconsistent state): a single sample at the commanded (or
            // measured) position; the plugin holds it.
            let q = self
                .setpoints
                .commanded_state_at(activation_ns)
                .map_or(at_rest.q_rad, |s| s.q_rad);
            out.activation_ns = activation_ns;
            out.period_ns = self.setpoints.generator().config().period_ns;
            out.n_samples = 1;
            out.positions[..ARM_JOINTS].copy_from_slice(&q);
            out.positions[ARM_JOINTS] = at_rest.gripper;
            out.velocities[..ARM_JOINTS + 1].fill(0.0);
        }
    }

    fn setpoint_period_ns(&self) -> u64 {
        self.setpoints.generator().config().period_ns
    }

    fn forget_previous(&mut self) {
        self.setpoints.reset();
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
