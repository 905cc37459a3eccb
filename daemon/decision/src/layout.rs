//! The shapes one planning decision works with, fixed at start from the model configuration.

use shm_types::limits::{
    MAX_CANDIDATES, MAX_LATENT_ELEMENTS_PER_VIEW, MAX_TASK_EMBEDDING, MAX_VIEWS, STATE_DIM,
};

/// Number of WM-rate actions the action adapter produces per candidate (15 control steps / 3).
pub const ADAPTER_FRAMES: usize = 5;

// The daemon's compile-time capacities, in one place. Every configured size is checked against
// them at start ([`check_capacities`]), so `weaverd --check-config` names the key instead of a
// panic on the first batch. The frame capacities are the decision record's (`weaver_log`): a
// context larger than one record holds would run, but its decisions could not be logged whole
// nor replayed.

/// Memory frames M a decision's context can hold (the record's `memory_frame_seqs`).
pub const MAX_MEMORY_FRAMES: usize = weaver_log::MAX_MEMORY_FRAMES;
/// History frames n_h a decision's context can hold (the record's `history_frame_seqs`).
pub const MAX_HISTORY_FRAMES: usize = weaver_log::MAX_HISTORY_FRAMES;
/// Frames scored per candidate, at most (n_h + h) (the record's reward/value columns).
pub const MAX_SCORED_FRAMES: usize = weaver_log::MAX_FRAMES;

/// A configured size over a compile-time capacity.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key} = {value} is outside the supported {min}..={limit} ({what})")]
pub struct CapacityError {
    /// The configuration key (`model config: n_memory_frames`, `planner.max_candidates`, …).
    pub key: &'static str,
    /// The configured value.
    pub value: usize,
    /// The smallest supported value.
    pub min: usize,
    /// The largest supported value.
    pub limit: usize,
    /// Which capacity bounds it.
    pub what: &'static str,
}

/// The configured sizes the capacities bound (from the model config and `[planner]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConfiguredSizes {
    /// `n_memory_frames` of the model config (the daemon needs at least 1).
    pub memory_frames: usize,
    /// `n_history` of the model config.
    pub history_frames: usize,
    /// `planner.horizon_frames`.
    pub horizon_frames: usize,
    /// `planner.max_candidates`.
    pub max_candidates: usize,
    /// `dataset.n_states` of the model config.
    pub state_dim: usize,
    /// `dataset.n_actions` of the model config.
    pub action_dim: usize,
}

/// Checks every configured size against the compile-time capacities; the error names the key.
pub fn check_capacities(sizes: &ConfiguredSizes) -> Result<(), CapacityError> {
    let checks = [
        (
            "model config: n_memory_frames",
            sizes.memory_frames,
            // The daemon's context always selects memory frames (`PlanLayout::check`): a
            // memoryless model runs in weaver-golden, not here, and is named at the key.
            1,
            MAX_MEMORY_FRAMES,
            "MAX_MEMORY_FRAMES",
        ),
        (
            "model config: n_history",
            sizes.history_frames,
            1,
            MAX_HISTORY_FRAMES,
            "MAX_HISTORY_FRAMES",
        ),
        (
            "planner.horizon_frames",
            sizes.horizon_frames,
            1,
            ADAPTER_FRAMES,
            "ADAPTER_FRAMES: the action adapter yields 5 frames",
        ),
        (
            "planner.max_candidates",
            sizes.max_candidates,
            1,
            MAX_CANDIDATES,
            "MAX_CANDIDATES",
        ),
        (
            "model config: n_history + planner.horizon_frames (scored frames)",
            sizes.history_frames + sizes.horizon_frames,
            1,
            MAX_SCORED_FRAMES,
            "MAX_SCORED_FRAMES",
        ),
        // The wire carries 7 joints + gripper, and the action adapter's world-model actions
        // are the same 8 values: a model of another state or action width cannot be fed.
        (
            "model config: dataset.n_states",
            sizes.state_dim,
            STATE_DIM,
            STATE_DIM,
            "STATE_DIM: 7 joints + gripper on the wire",
        ),
        (
            "model config: dataset.n_actions",
            sizes.action_dim,
            STATE_DIM,
            STATE_DIM,
            "STATE_DIM: the action adapter yields 7 joints + gripper",
        ),
    ];
    for (key, value, min, limit, what) in checks {
        if value < min || value > limit {
            return Err(CapacityError {
                key,
                value,
                min,
                limit,
                what,
            });
        }
    }
    Ok(())
}

/// Shapes of the planner's inputs and outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlanLayout {
    /// Camera views per frame (`img_keys`), ≤ [`MAX_VIEWS`].
    pub views: usize,
    /// Patch tokens per view P.
    pub tokens_per_view: usize,
    /// Features per patch token F.
    pub features_per_token: usize,
    /// Memory frames M.
    pub memory_frames: usize,
    /// Frame stride of memory t_mem.
    pub memory_stride: usize,
    /// History frames n_h.
    pub history_frames: usize,
    /// Imagined frames h, ≤ [`ADAPTER_FRAMES`].
    pub horizon_frames: usize,
    /// Task embedding width.
    pub task_dim: usize,
    /// Candidates the workspace is sized for (B_max).
    pub max_candidates: usize,
}

impl PlanLayout {
    /// Latent floats of one frame: views × P × F.
    pub fn frame_latents(&self) -> usize {
        self.views * self.tokens_per_view * self.features_per_token
    }

    /// Frames scored per candidate: n_h + h.
    pub fn scored_frames(&self) -> usize {
        self.history_frames.saturating_add(self.horizon_frames)
    }

    /// Checks the layout fits the wire capacities.
    pub fn check(&self) -> Result<(), String> {
        let checks = [
            (self.views >= 1 && self.views <= MAX_VIEWS, "views"),
            (
                self.tokens_per_view >= 1
                    && self.features_per_token >= 1
                    && self
                        .tokens_per_view
                        .checked_mul(self.features_per_token)
                        .is_some_and(|n| n <= MAX_LATENT_ELEMENTS_PER_VIEW),
                "tokens_per_view * features_per_token",
            ),
            (
                self.memory_frames >= 1
                    && self.memory_frames <= MAX_MEMORY_FRAMES
                    && self.memory_stride >= 1,
                "memory frames/stride",
            ),
            (
                self.history_frames >= 1 && self.history_frames <= MAX_HISTORY_FRAMES,
                "history_frames",
            ),
            (
                self.scored_frames() <= MAX_SCORED_FRAMES,
                "history_frames + horizon_frames",
            ),
            (
                self.horizon_frames >= 1 && self.horizon_frames <= ADAPTER_FRAMES,
                "horizon_frames (1..=5: the adapter yields 5 frames)",
            ),
            (
                self.task_dim >= 1 && self.task_dim <= MAX_TASK_EMBEDDING,
                "task_dim",
            ),
            (
                self.max_candidates >= 1 && self.max_candidates <= MAX_CANDIDATES,
                "max_candidates",
            ),
        ];
        match checks.iter().find(|(ok, _)| !ok) {
            Some((_, what)) => Err(format!("layout: {what} out of range in {self:?}")),
            None => Ok(()),
        }
    }
}

/// Derives the planner's shapes from a model config.
pub fn plan_layout(
    model: &weaver_model::WeaverModel,
    max_candidates: usize,
    horizon: usize,
) -> PlanLayout {
    let c: &weaver_model::ModelConfig = &model.cfg;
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

/// The world-model state normalisation `(mean, std)` `[8]` as f32, from the adapter's norm stats
/// (one file serves both: the reference normalises states with `(x − μ)/(σ + 1e−8)`).
pub fn state_normalisation(
    norm: &weaver_motion::adapter::NormStats,
) -> (
    [f32; shm_types::limits::STATE_DIM],
    [f32; shm_types::limits::STATE_DIM],
) {
    let mut mean = [0.0f32; shm_types::limits::STATE_DIM];
    let mut std = [0.0f32; shm_types::limits::STATE_DIM];
    for k in 0..shm_types::limits::STATE_DIM {
        mean[k] = norm.state_mean[k] as f32;
        std[k] = norm.state_std[k] as f32;
    }
    (mean, std)
}

/// The reference's epsilon in the state normalisation, in the planner's f32 (the adapter's
/// [`STD_EPS`](weaver_motion::adapter::norm_stats::STD_EPS): one norm-stats file serves both).
const STATE_STD_EPS: f32 = weaver_motion::adapter::norm_stats::STD_EPS as f32;

/// Normalises one raw state `[8]` (7 joints [rad], gripper closedness) for the world model as
/// the reference does, `(x − μ)/(σ + 1e−8)`, into `out[..8]`.
pub fn normalise_state(
    raw: &[f32; shm_types::limits::STATE_DIM],
    mean: &[f32; shm_types::limits::STATE_DIM],
    std: &[f32; shm_types::limits::STATE_DIM],
    out: &mut [f32],
) {
    for k in 0..shm_types::limits::STATE_DIM {
        out[k] = (raw[k] - mean[k]) / (std[k] + STATE_STD_EPS);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sizes(memory_frames: usize, history_frames: usize) -> ConfiguredSizes {
        ConfiguredSizes {
            memory_frames,
            history_frames,
            horizon_frames: 3,
            max_candidates: 16,
            state_dim: 8,
            action_dim: 8,
        }
    }

    // A context one decision record cannot hold whole is refused at start: the record keeps 8
    // memory and 4 history frame numbers (weaver_log::record), so 9 memory or 5 history frames
    // would log truncated records that replay refuses.
    #[test]
    fn contexts_the_decision_record_cannot_hold_are_refused() {
        assert_eq!(check_capacities(&sizes(6, 2)), Ok(()));
        assert_eq!(check_capacities(&sizes(8, 4)), Ok(()));
        let e = check_capacities(&sizes(9, 2)).unwrap_err();
        assert_eq!(
            (e.key, e.value, e.limit),
            ("model config: n_memory_frames", 9, 8)
        );
        let e = check_capacities(&sizes(6, 5)).unwrap_err();
        assert_eq!((e.key, e.value, e.limit), ("model config: n_history", 5, 4));
        // A memoryless model is named at its key (it failed later as "layout: memory
        // frames/stride out of range").
        let e = check_capacities(&sizes(0, 2)).unwrap_err();
        assert_eq!(
            (e.key, e.value, e.min),
            ("model config: n_memory_frames", 0, 1)
        );
    }

    // A model whose state or action width is not the wire's 7 joints + gripper is refused at
    // start (the training slots' alignment copied the adapter's 8 values into n_actions slots
    // and panicked on the first decision; the reference slots failed every decision).
    #[test]
    fn a_model_of_another_state_or_action_width_is_refused() {
        let e = check_capacities(&ConfiguredSizes {
            action_dim: 7,
            ..sizes(6, 2)
        })
        .unwrap_err();
        assert_eq!((e.key, e.value), ("model config: dataset.n_actions", 7));
        let e = check_capacities(&ConfiguredSizes {
            state_dim: 9,
            ..sizes(6, 2)
        })
        .unwrap_err();
        assert_eq!((e.key, e.value), ("model config: dataset.n_states", 9));
    }
}
