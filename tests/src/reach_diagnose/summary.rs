//! The diagnostic's summary over a run: means over decisions and candidates, rendered as text,
//! and the per-decision lines as JSON.

use std::path::Path;

use serde::Serialize;
use tools::reach::robot::TrackingStats;

use super::{effective, spearman, DecisionDiagnosis};

/// Summary over a run.
#[derive(Debug, Clone, Default, Serialize)]
pub struct DiagnosisSummary {
    pub alignment: String,
    pub episodes: usize,
    pub reached: usize,
    pub decisions: usize,
    pub replay_exact: usize,
    /// Mean over decisions and candidates of the end-of-chunk joint MAE [rad].
    pub end_joint_mae_rad: f64,
    /// Same, per imagined frame.
    pub frame_joint_mae_rad: Vec<f64>,
    /// Same, for the chosen candidate only.
    pub chosen_end_joint_mae_rad: f64,
    /// Same if the model imagined no motion.
    pub no_motion_mae_rad: f64,
    /// Mean Spearman over decisions where it is defined.
    pub spearman_mean: f64,
    /// Mean Spearman of the ranking by the imagined end joints' FK distance.
    pub spearman_imagined_state_mean: f64,
    /// Mean |predicted − true| reward over the imagined frames.
    pub reward_mae: f64,
    /// Spearman over candidates of the predicted reward of the last imagined frame with the
    /// true one, mean over decisions.
    pub spearman_end_reward_mean: f64,
    /// Mean |predicted − true| reward of the newest real frame (candidate 0).
    pub history_reward_mae: f64,
    /// Mean latent RMS per imagined frame (imagined vs noise-free truth) and of the newest real
    /// frame vs the truth (no change); the frame noise alone is 0.05.
    pub latent_rms: Vec<f64>,
    pub latent_rms_no_change: Vec<f64>,
    /// Fraction of decisions whose pick is the oracle's (chance: 1/4).
    pub pick_is_oracle: f64,
    /// Mean true end distance [m]: of the pick, of candidate 0, of the oracle.
    pub picked_distance_m: f64,
    /// Mean true end distance of the pick under the harness variants [m]: a zero action at
    /// the last slot, the memory picked as in training.
    pub last_slot_zero_distance_m: f64,
    pub memory_training_distance_m: f64,
    /// Decisions whose staged memory is the reference planner's pick from the trial's frames.
    pub memory_is_reference: usize,
    pub base_distance_m: f64,
    pub oracle_distance_m: f64,
    /// Fraction of decisions whose chosen first step is feasible from rest at 15 Hz under the
    /// hard limits (acceleration and jerk), and under the smoother's planned limits.
    pub first_step_feasible_hard: f64,
    pub first_step_feasible_planned: f64,
    /// The arm against the adapter's predictions.
    pub tracking: TrackingStats,
    /// The planner's ranking A against the reference's effective A′ (see [`effective`]).
    pub effective: effective::EffectiveSummary,
}

pub(super) fn summarise(s: &mut DiagnosisSummary, out: &[DecisionDiagnosis]) {
    let n = out.len().max(1) as f64;
    s.decisions = out.len();
    s.replay_exact = out.iter().filter(|d| d.replay_exact).count();
    let all = |f: &dyn Fn(&DecisionDiagnosis) -> Vec<f64>| {
        let v: Vec<f64> = out.iter().flat_map(f).collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    };
    s.end_joint_mae_rad = all(&|d| d.end_joint_mae_rad.clone());
    s.no_motion_mae_rad = all(&|d| d.no_motion_mae_rad.clone());
    s.chosen_end_joint_mae_rad = all(&|d| vec![d.end_joint_mae_rad[d.chosen]]);
    let frames = out.first().map_or(0, |d| d.frame_joint_mae_rad[0].len());
    s.frame_joint_mae_rad = (0..frames)
        .map(|i| all(&|d| d.frame_joint_mae_rad.iter().map(|f| f[i]).collect()))
        .collect();
    let defined: Vec<f64> = out
        .iter()
        .map(|d| d.spearman)
        .filter(|x| x.is_finite())
        .collect();
    s.spearman_mean = defined.iter().sum::<f64>() / defined.len().max(1) as f64;
    let mean_finite = |v: Vec<f64>| {
        let v: Vec<f64> = v.into_iter().filter(|x| x.is_finite()).collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    };
    s.spearman_imagined_state_mean =
        mean_finite(out.iter().map(|d| d.spearman_imagined_state).collect());
    s.reward_mae = all(&|d| {
        d.predicted_rewards
            .iter()
            .flatten()
            .zip(d.true_rewards.iter().flatten())
            .map(|(p, t)| (*p as f64 - t).abs())
            .collect()
    });
    s.history_reward_mae = all(&|d| vec![(d.history_reward.0 as f64 - d.history_reward.1).abs()]);
    s.latent_rms = (0..frames)
        .map(|i| all(&|d| d.latent_rms.get(i).copied().into_iter().collect()))
        .collect();
    s.latent_rms_no_change = (0..frames)
        .map(|i| all(&|d| d.latent_rms_no_change.get(i).copied().into_iter().collect()))
        .collect();
    s.spearman_end_reward_mean = mean_finite(
        out.iter()
            .map(|d| {
                let p: Vec<f64> = d
                    .predicted_rewards
                    .iter()
                    .map(|r| *r.last().unwrap_or(&0.0) as f64)
                    .collect();
                let t: Vec<f64> = d
                    .true_rewards
                    .iter()
                    .map(|r| *r.last().unwrap_or(&0.0))
                    .collect();
                spearman(&p, &t)
            })
            .collect(),
    );
    s.pick_is_oracle = out.iter().filter(|d| d.chosen == d.oracle).count() as f64 / n;
    s.picked_distance_m = all(&|d| vec![d.true_end_distance_m[d.chosen]]);
    let pick = |a: &[f32]| weaver_model::heads::argmax_first(a);
    s.last_slot_zero_distance_m =
        all(&|d| vec![d.true_end_distance_m[pick(&d.advantages_last_slot_zero)]]);
    s.memory_training_distance_m =
        all(&|d| vec![d.true_end_distance_m[pick(&d.advantages_memory_training)]]);
    s.memory_is_reference = out.iter().filter(|d| d.memory_is_reference).count();
    s.base_distance_m = all(&|d| vec![d.true_end_distance_m[0]]);
    s.oracle_distance_m = all(&|d| vec![d.true_end_distance_m[d.oracle]]);
    s.first_step_feasible_hard /= n;
    s.first_step_feasible_planned /= n;
}

fn fmt(xs: &[f64]) -> String {
    xs.iter()
        .map(|x| format!("{x:.4}"))
        .collect::<Vec<_>>()
        .join(" / ")
}

/// The summary as text.
pub fn render(s: &DiagnosisSummary) -> String {
    let frames: Vec<String> = s
        .frame_joint_mae_rad
        .iter()
        .map(|x| format!("{x:.4}"))
        .collect();
    format!(
        "diagnose ({}): {} episodes, {} reached, {} decisions ({} replayed bit-exact)\n\
         imagined joints vs the adapter dynamics, mean |error| per joint: end of chunk {:.4} rad \
         (per frame {}; chosen {:.4}; a model imagining no motion: {:.4})\n\
         ranking: Spearman(advantage, −true end distance) {:.3}; pick = oracle {:.1} % (chance 25 %); \
         by the imagined joints' FK distance {:.3}\n\
         reward head: mean |r̂ − r| {:.4} over imagined frames, {:.4} on the newest real frame; \
         Spearman(r̂, r) of the last frame {:.3}\n\
         latents: RMS imagined vs noise-free truth {} (newest real frame vs truth {})\n\
         true end distance: picked {:.4} m, candidate 0 {:.4} m, oracle {:.4} m; picked with a zero \
         action at the last slot {:.4} m, with the training memory offset {:.4} m\n\
         memory: the reference planner's picks in {} of {} decisions\n\
         chosen first step feasible from rest at 15 Hz: {:.1} % under the hard limits, {:.1} % under the planned ones\n\
         arm vs predictions: mean gap {:.2e} rad, max {:.2e} rad over {} steps\n{}",
        s.alignment,
        s.episodes,
        s.reached,
        s.decisions,
        s.replay_exact,
        s.end_joint_mae_rad,
        frames.join(" / "),
        s.chosen_end_joint_mae_rad,
        s.no_motion_mae_rad,
        s.spearman_mean,
        100.0 * s.pick_is_oracle,
        s.spearman_imagined_state_mean,
        s.reward_mae,
        s.history_reward_mae,
        s.spearman_end_reward_mean,
        fmt(&s.latent_rms),
        fmt(&s.latent_rms_no_change),
        s.picked_distance_m,
        s.base_distance_m,
        s.oracle_distance_m,
        s.last_slot_zero_distance_m,
        s.memory_training_distance_m,
        s.memory_is_reference,
        s.decisions,
        100.0 * s.first_step_feasible_hard,
        100.0 * s.first_step_feasible_planned,
        s.tracking.mean_gap_rad(),
        s.tracking.max_gap_rad,
        s.tracking.steps,
        effective::render(&s.effective),
    )
}

/// Writes the per-decision lines as JSON.
pub fn write_jsonl(path: &Path, out: &[DecisionDiagnosis]) -> Result<(), String> {
    let mut text = String::new();
    for d in out {
        text.push_str(&serde_json::to_string(d).map_err(|e| e.to_string())?);
        text.push('\n');
    }
    std::fs::write(path, text).map_err(|e| format!("{}: {e}", path.display()))
}
