//! Command model: the chosen chunk → one joint-position target per 15 Hz control step.
//!
//! [`CommandMode::ReferenceExecutor`] replicates the reference robot executor
//! (`robot/panda.py:step`, `weaver-inference.md` §8.3/§9): each step's 7 velocity commands are
//! clipped to [−1, 1] and scaled by the per-step delta limit (0.2 rad), the gripper command becomes
//! closed at `> 0.5`. The reference adds the delta to the *measured* last position at every step;
//! planning a whole chunk ahead we accumulate from the previous *target* (an impedance controller
//! tracks it closely). [`CommandMode::FollowAdapter`] instead follows the action adapter's predicted
//! positions (what the world model imagined), with the same per-step delta limit.

use shm_types::limits::{ARM_JOINTS, MAX_CHUNK_STEPS};

use crate::adapter::{AdapterOutput, ChunkView, CHUNK_STEPS};
use weaver_limits::limits::JointLimits;

/// The reference executor closes the gripper for commands strictly above this.
pub const EXECUTOR_GRIPPER_THRESHOLD: f32 = 0.5;

/// Where the targets come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CommandMode {
    /// `target_k = target_{k−1} + Δ·clip(v_k, −1, 1)` (reference executor).
    #[default]
    ReferenceExecutor,
    /// `target_k = q̂_{k+1}` predicted by the adapter, delta-limited per step.
    FollowAdapter,
}

/// Parameters of the command model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandConfig {
    pub mode: CommandMode,
    /// Largest joint change between consecutive targets [rad per 15 Hz step]; the reference's 0.2
    /// (≙ 3 rad/s) is above the Panda's velocity limit, the smoother enforces the rest.
    pub max_step_delta_rad: f64,
    /// Control steps executed per decision; the reference runs 9 of each 15-step chunk
    /// (`open_loop_horizon`).
    pub max_steps: usize,
}

impl Default for CommandConfig {
    fn default() -> Self {
        Self {
            mode: CommandMode::ReferenceExecutor,
            max_step_delta_rad: 0.2,
            max_steps: 9,
        }
    }
}

/// Joint-position targets at the 15 Hz control steps: target `k` is due at `(k + 1)` steps after
/// activation; its gripper command is issued at step `k`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointTargets {
    /// Valid targets, 0 ..= [`MAX_CHUNK_STEPS`].
    pub n_targets: usize,
    /// Positions `[MAX_CHUNK_STEPS][7]` [rad], within the planned position limits.
    pub q_rad: [[f64; ARM_JOINTS]; MAX_CHUNK_STEPS],
    /// Gripper closedness targets `[MAX_CHUNK_STEPS]` in [0, 1].
    pub gripper: [f64; MAX_CHUNK_STEPS],
}

impl Default for JointTargets {
    fn default() -> Self {
        Self {
            n_targets: 0,
            q_rad: [[0.0; ARM_JOINTS]; MAX_CHUNK_STEPS],
            gripper: [0.0; MAX_CHUNK_STEPS],
        }
    }
}

/// The command model; stateless apart from its configuration.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CommandModel {
    pub config: CommandConfig,
}

impl CommandModel {
    pub fn new(config: CommandConfig) -> Self {
        Self { config }
    }

    /// Targets for `candidate` of `chunks` in [`CommandMode::ReferenceExecutor`] semantics,
    /// starting from `base_q_rad` (the commanded position at activation). Positions are clamped to
    /// `limits` (the planned, margin-shrunk range). Non-finite commands count as 0 (hold).
    pub fn from_chunk(
        &self,
        chunks: &ChunkView<'_>,
        candidate: usize,
        base_q_rad: &[f64; ARM_JOINTS],
        limits: &JointLimits,
        out: &mut JointTargets,
    ) {
        let delta = self.step_delta();
        let n = chunks
            .n_steps()
            .min(self.config.max_steps)
            .min(MAX_CHUNK_STEPS);
        let mut prev = *base_q_rad;
        for k in 0..n {
            let cmd = chunks.step(candidate, k);
            for j in 0..ARM_JOINTS {
                let v = if cmd[j].is_finite() {
                    (cmd[j] as f64).clamp(-1.0, 1.0)
                } else {
                    0.0
                };
                prev[j] = (prev[j] + delta * v).clamp(limits.q_min_rad[j], limits.q_max_rad[j]);
            }
            out.q_rad[k] = prev;
            out.gripper[k] = if cmd[ARM_JOINTS] > EXECUTOR_GRIPPER_THRESHOLD {
                1.0
            } else {
                0.0
            };
        }
        out.n_targets = n;
    }

    /// Targets following the adapter's predictions for `candidate` in `predictions` (the
    /// [`CommandMode::FollowAdapter`] mode), delta-limited from `base_q_rad` and clamped to
    /// `limits`; gripper targets are the predicted closedness clamped to [0, 1]. Only the chunk's
    /// own `n_steps` are followed: the adapter pads a shorter chunk by repeating its last
    /// command, and the reference uses only the valid prefix of its prediction.
    pub fn from_predictions(
        &self,
        predictions: &AdapterOutput,
        n_steps: usize,
        candidate: usize,
        base_q_rad: &[f64; ARM_JOINTS],
        limits: &JointLimits,
        out: &mut JointTargets,
    ) {
        let delta = self.step_delta();
        let n = n_steps.min(CHUNK_STEPS).min(self.config.max_steps);
        let mut prev = *base_q_rad;
        for k in 0..n {
            let predicted = predictions.joints(candidate, k);
            for j in 0..ARM_JOINTS {
                let step = if predicted[j].is_finite() {
                    predicted[j] - prev[j]
                } else {
                    0.0
                };
                prev[j] = (prev[j] + step.clamp(-delta, delta))
                    .clamp(limits.q_min_rad[j], limits.q_max_rad[j]);
            }
            out.q_rad[k] = prev;
            let g = predictions.future_gripper[candidate * CHUNK_STEPS + k];
            out.gripper[k] = if g.is_finite() {
                g.clamp(0.0, 1.0)
            } else {
                0.0
            };
        }
        out.n_targets = n;
    }

    /// Targets for `candidate` in the configured mode (`predictions` is used only by
    /// [`CommandMode::FollowAdapter`]).
    pub fn targets(
        &self,
        chunks: &ChunkView<'_>,
        predictions: &AdapterOutput,
        candidate: usize,
        base_q_rad: &[f64; ARM_JOINTS],
        limits: &JointLimits,
        out: &mut JointTargets,
    ) {
        match self.config.mode {
            CommandMode::ReferenceExecutor => {
                self.from_chunk(chunks, candidate, base_q_rad, limits, out)
            }
            CommandMode::FollowAdapter => {
                let n_steps = chunks.n_steps();
                self.from_predictions(predictions, n_steps, candidate, base_q_rad, limits, out)
            }
        }
    }

    fn step_delta(&self) -> f64 {
        let d = self.config.max_step_delta_rad;
        if d.is_finite() && d > 0.0 {
            d
        } else {
            0.0
        }
    }
}
