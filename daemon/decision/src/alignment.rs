//! Action-slot conventions (`[planner] action_alignment`): which WM action sits in which frame
//! slot of the model's input, and the imagination call for each.
//!
//! * [`ActionAlignment::Reference`] — what the reference planner (`steer_pi_policy.py`) does:
//!   each history slot holds the executed action that *led into* its frame, the candidate's WM
//!   actions a₀ … a_{h−1} drive the future slots. The history is shared by all candidates, so the
//!   prefix runs once (batched, KV cache).
//! * [`ActionAlignment::Training`] — the convention of the reference's training data
//!   (`droid.py`, relabelled actions): each slot holds the action that *leaves* its frame. The
//!   older history slots hold the executed action into the next history frame, the last history
//!   slot holds the candidate's first WM action a₀, future slot i holds a_{i+1}. The last history
//!   slot now differs per candidate: the model shares the prefix up to the newest frame and runs
//!   that frame once per candidate (`PlanInputs::last_history_actions`). The initial noise is
//!   the same for both conventions at the same seed.
//!
//! Both are deterministic functions of the logged inputs, so `weaver-audit replay` reproduces
//! either bit for bit (the record stores the convention and the per-candidate actions fed).

use core::sync::atomic::AtomicBool;

use serde::Deserialize;
use shm_types::limits::STATE_DIM;

use weaver_log::record::alignment as code;
use weaver_model::{
    imagine_in_groups, GroupControl, ModelError, NoiseSource, PlanInputs, PlanSettings,
    WeaverModel, Workspace,
};

use crate::layout::ADAPTER_FRAMES;

/// Which action goes into which frame slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionAlignment {
    /// The reference planner's slots (actions into frames; a₀ at the first future slot).
    #[default]
    Reference,
    /// The training data's slots (actions out of frames; a₀ at the last history slot).
    Training,
}

impl ActionAlignment {
    /// Code stored in the decision record.
    pub fn code(self) -> u32 {
        match self {
            Self::Reference => code::REFERENCE,
            Self::Training => code::TRAINING,
        }
    }

    /// From a record's code.
    pub fn from_code(c: u32) -> Option<Self> {
        match c {
            code::REFERENCE => Some(Self::Reference),
            code::TRAINING => Some(Self::Training),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        code::name(self.code())
    }

    /// Largest horizon the convention supports: training needs a_{h} for the last future slot.
    pub fn max_horizon(self) -> usize {
        match self {
            Self::Reference => ADAPTER_FRAMES,
            Self::Training => ADAPTER_FRAMES - 1,
        }
    }

    /// The WM action fed at frame slot `f` (`0..n_h + h`, history first) for one candidate:
    /// `shared_history` `[n_h][8]` are the context's slots, `candidate` its adapter actions.
    pub fn fed_action<'a>(
        self,
        shared_history: &'a [f32],
        candidate: &'a [[f32; STATE_DIM]; ADAPTER_FRAMES],
        n_history: usize,
        f: usize,
    ) -> &'a [f32] {
        let shared = |f: usize| &shared_history[f * STATE_DIM..(f + 1) * STATE_DIM];
        match self {
            Self::Reference if f < n_history => shared(f),
            Self::Reference => &candidate[f - n_history],
            Self::Training if f + 1 < n_history => shared(f),
            Self::Training => &candidate[f + 1 - n_history],
        }
    }
}

/// Per-candidate results of one imagination, `[B]` / `[B][n_h + h]` (row-major).
pub struct AlignedScores<'a> {
    pub rewards: &'a mut [f32],
    pub values: &'a mut [f32],
    pub advantages: &'a mut [f32],
    /// Imagined normalised states `[B][n_h + h][n_s]` (history slots = inputs), when wanted
    /// (diagnostics: `weaver-reach-diagnose`); the planner passes `None`.
    pub states: Option<&'a mut [f32]>,
}

/// Preallocated inputs of the training path: each candidate's last history action and its
/// future-slot actions.
pub struct AlignedScratch {
    last_history_actions: Vec<f32>,
    candidate_actions: Vec<f32>,
}

impl AlignedScratch {
    /// Sized for `b_max` candidates of `h_max` imagined frames with `model`'s frame shapes.
    pub fn new(model: &WeaverModel, b_max: usize, h_max: usize) -> Self {
        let c = &model.cfg;
        Self {
            last_history_actions: vec![0.0; b_max * c.n_actions],
            candidate_actions: vec![0.0; b_max * h_max * c.n_actions],
        }
    }
}

/// What [`imagine_aligned`] scored: candidates `0 .. scored` (anytime planning may stop early).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AlignedOutcome {
    /// Argmax advantage among the scored candidates, first on ties.
    pub best: usize,
    /// Candidates imagined and scored.
    pub scored: usize,
}

/// Imagines and scores `settings.batch` candidates under `alignment`, in groups of `group`
/// candidates; `after_group(scored)` decides after each group whether another one fits (called
/// with 0 once the clock starts).
///
/// `inputs.history_actions` are the shared slots `[n_h][8]` (for training, the last one is
/// replaced per candidate); `fed(c, f)` gives candidate c's action for frame slot f (see
/// [`ActionAlignment::fed_action`]); `inputs.candidate_actions` is used by the reference path.
#[allow(clippy::too_many_arguments)]
pub fn imagine_aligned(
    alignment: ActionAlignment,
    model: &WeaverModel,
    ws: &mut Workspace,
    scratch: &mut AlignedScratch,
    inputs: &PlanInputs<'_>,
    fed: &dyn Fn(usize, usize) -> [f32; STATE_DIM],
    seed: u64,
    settings: &PlanSettings,
    group: usize,
    cancel: &AtomicBool,
    out: AlignedScores<'_>,
    after_group: &mut dyn FnMut(usize) -> GroupControl,
) -> Result<AlignedOutcome, ModelError> {
    let c = &model.cfg;
    let (b, h, nh, na) = (
        settings.batch,
        settings.horizon_frames,
        c.n_history,
        c.n_actions,
    );
    let call_inputs = match alignment {
        ActionAlignment::Reference => *inputs,
        ActionAlignment::Training => {
            // Per candidate: a₀ in the last history slot, a₁ … a_h in the future slots.
            for bi in 0..b {
                scratch.last_history_actions[bi * na..(bi + 1) * na]
                    .copy_from_slice(&fed(bi, nh - 1));
                for i in 0..h {
                    let at = (bi * h + i) * na;
                    scratch.candidate_actions[at..at + na].copy_from_slice(&fed(bi, nh + i));
                }
            }
            PlanInputs {
                candidate_actions: &scratch.candidate_actions[..b * h * na],
                last_history_actions: Some(&scratch.last_history_actions[..b * na]),
                ..*inputs
            }
        }
    };
    let scores = imagine_in_groups(
        model,
        ws,
        &call_inputs,
        &NoiseSource::Seeded(seed),
        settings,
        group,
        cancel,
        after_group,
    )?;
    let (n, t) = (scores.scored, nh + h);
    out.rewards[..n * t].copy_from_slice(&ws.rewards()[..n * t]);
    out.values[..n * t].copy_from_slice(&ws.values()[..n * t]);
    out.advantages[..n].copy_from_slice(&ws.advantages()[..n]);
    if let Some(states) = out.states {
        let ns = c.n_states;
        states[..n * t * ns].copy_from_slice(&ws.rollout_states()[..n * t * ns]);
    }
    Ok(AlignedOutcome {
        best: scores.best,
        scored: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slots_follow_each_convention() {
        let shared: Vec<f32> = (0..2 * STATE_DIM).map(|i| (i / STATE_DIM) as f32).collect();
        let mut cand = [[0.0f32; STATE_DIM]; ADAPTER_FRAMES];
        for (k, a) in cand.iter_mut().enumerate() {
            a[0] = 10.0 + k as f32;
        }
        let firsts = |al: ActionAlignment| -> Vec<f32> {
            (0..5)
                .map(|f| al.fed_action(&shared, &cand, 2, f)[0])
                .collect()
        };
        // Reference: history into frames 0, 1; a0, a1, a2 in the future slots.
        assert_eq!(
            firsts(ActionAlignment::Reference),
            vec![0.0, 1.0, 10.0, 11.0, 12.0]
        );
        // Training: slot 0 shared, a0 at the last history slot, a1..a3 in the future slots.
        assert_eq!(
            firsts(ActionAlignment::Training),
            vec![0.0, 10.0, 11.0, 12.0, 13.0]
        );
        assert_eq!(ActionAlignment::Training.max_horizon(), 4);
        assert_eq!(
            ActionAlignment::from_code(ActionAlignment::Training.code()),
            Some(ActionAlignment::Training)
        );
    }
}
