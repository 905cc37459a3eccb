//! The command model's semantics: the reference executor's clip/scale/accumulate and gripper rule,
//! the per-step delta limit, position clamping, and the adapter-following mode.

mod common;

use weaver_limits::limits::PlanningLimits;
use weaver_motion::adapter::{
    ActionAdapter, AdapterBounds, AdapterMlp, AdapterOutput, ChunkView, NormStats, RawState,
    CHUNK_STEPS,
};
use weaver_motion::command::{CommandConfig, CommandMode, CommandModel, JointTargets};

#[test]
fn reference_executor_clips_scales_and_accumulates_from_the_previous_target() {
    let lim = PlanningLimits::default().planned().unwrap();
    let base = [0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0];
    // Step 0: saturated and in-range commands; step 1: reversed; gripper around 0.5.
    let chunk = [
        [1.7f32, -3.0, 0.5, 0.0, -0.25, 1.0, -1.0, 0.5],
        [-1.0f32, 1.0, 0.5, 0.0, 0.25, 0.0, 0.0, 0.51],
    ];
    let flat: Vec<f32> = chunk.iter().flatten().copied().collect();
    let mut out = JointTargets::default();
    let model = CommandModel::default();
    model.from_chunk(
        &ChunkView::new(&flat, 1, 2, 2).unwrap(),
        0,
        &base,
        &lim,
        &mut out,
    );
    assert_eq!(out.n_targets, 2);
    let step0 = [0.2, -0.2, 0.1, 0.0, -0.05, 0.2, -0.2];
    let step1 = [-0.2, 0.2, 0.1, 0.0, 0.05, 0.0, 0.0];
    for j in 0..7 {
        assert!(
            (out.q_rad[0][j] - (base[j] + step0[j])).abs() < 1e-7,
            "joint {j}"
        );
        assert!(
            (out.q_rad[1][j] - (base[j] + step0[j] + step1[j])).abs() < 1e-7,
            "joint {j}"
        );
    }
    // Closed strictly above 0.5 (the executor's rule).
    assert_eq!(out.gripper[..2], [0.0, 1.0]);
}

#[test]
fn step_delta_limit_steps_cap_and_position_clamp() {
    let lim = PlanningLimits::default().planned().unwrap();
    let base = [0.0, 0.0, 0.0, lim.q_max_rad[3] - 0.15, 0.0, 1.5, 0.0];
    let flat: Vec<f32> = (0..15)
        .flat_map(|_| [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0])
        .collect();
    let model = CommandModel::new(CommandConfig {
        max_step_delta_rad: 0.1,
        ..Default::default()
    });
    let mut out = JointTargets::default();
    model.from_chunk(
        &ChunkView::new(&flat, 1, 15, 15).unwrap(),
        0,
        &base,
        &lim,
        &mut out,
    );
    assert_eq!(out.n_targets, 9, "the reference executes 9 of 15 steps");
    assert!((out.q_rad[0][3] - (base[3] + 0.1)).abs() < 1e-12);
    for k in 1..9 {
        assert_eq!(
            out.q_rad[k][3], lim.q_max_rad[3],
            "step {k} clamped to the planned limit"
        );
    }
}

/// The released adapter (identity normalisation) and a start state away from the limits.
fn adapter_and_state() -> (ActionAdapter, RawState) {
    let mlp = AdapterMlp::load(&common::adapter_weights()).unwrap();
    let adapter = ActionAdapter::new(mlp, AdapterBounds::default(), NormStats::identity()).unwrap();
    let state = RawState {
        q_rad: [0.1, 0.0, 0.0, -2.0, 0.0, 2.0, 0.0],
        gripper: 0.2,
    };
    (adapter, state)
}

#[test]
fn follow_adapter_mode_tracks_predictions_within_the_delta_limit() {
    let (mut adapter, state) = adapter_and_state();
    let flat: Vec<f32> = (0..CHUNK_STEPS)
        .flat_map(|_| [0.8f32, -0.5, 0.3, 0.6, -0.4, 0.2, 0.7, 1.0])
        .collect();
    let view = ChunkView::new(&flat, 1, CHUNK_STEPS, CHUNK_STEPS).unwrap();
    let mut predicted = AdapterOutput::default();
    adapter.convert(view, &[state], &mut predicted).unwrap();
    let lim = PlanningLimits::default().planned().unwrap();
    let delta = 0.05;
    let model = CommandModel::new(CommandConfig {
        mode: CommandMode::FollowAdapter,
        max_step_delta_rad: delta,
        max_steps: CHUNK_STEPS,
    });
    let mut out = JointTargets::default();
    model.targets(&view, &predicted, 0, &state.q_rad, &lim, &mut out);
    assert_eq!(out.n_targets, CHUNK_STEPS);
    let mut prev = state.q_rad;
    let mut limited = 0;
    for k in 0..CHUNK_STEPS {
        let p = predicted.joints(0, k);
        for j in 0..7 {
            let step = out.q_rad[k][j] - prev[j];
            assert!(step.abs() <= delta + 1e-12, "step {k} joint {j}: {step}");
            let wanted = p[j] - prev[j];
            if wanted.abs() <= delta {
                assert!(
                    (out.q_rad[k][j] - p[j]).abs() < 1e-12,
                    "follows the prediction"
                );
            } else {
                limited += 1;
            }
        }
        let g = predicted.future_gripper[k].clamp(0.0, 1.0);
        assert!((out.gripper[k] - g).abs() < 1e-12);
        prev = out.q_rad[k];
    }
    assert!(
        limited > 0,
        "the chunk is fast enough to hit the delta limit"
    );
}

/// A valid chunk shorter than the adapter's `CHUNK_STEPS` is padded by repeating its last command
/// (as the reference's adapter input is); the reference then uses only the valid prefix of the
/// prediction, so the arm must not follow the steps driven by commands the policy never sent.
#[test]
fn follow_adapter_mode_executes_only_the_chunks_own_steps() {
    let (mut adapter, state) = adapter_and_state();
    let flat: Vec<f32> = (0..3)
        .flat_map(|_| [0.8f32, -0.5, 0.3, 0.6, -0.4, 0.2, 0.7, 1.0])
        .collect();
    let view = ChunkView::new(&flat, 1, 3, 3).unwrap();
    let mut predicted = AdapterOutput::default();
    adapter.convert(view, &[state], &mut predicted).unwrap();
    let lim = PlanningLimits::default().planned().unwrap();
    let model = CommandModel::new(CommandConfig {
        mode: CommandMode::FollowAdapter,
        max_step_delta_rad: 0.05,
        max_steps: CHUNK_STEPS,
    });
    let mut out = JointTargets::default();
    model.targets(&view, &predicted, 0, &state.q_rad, &lim, &mut out);
    assert_eq!(out.n_targets, 3, "the chunk has 3 steps");
    // The reference executor agrees on the count.
    let executor = CommandModel::new(CommandConfig {
        mode: CommandMode::ReferenceExecutor,
        ..Default::default()
    });
    executor.targets(&view, &predicted, 0, &state.q_rad, &lim, &mut out);
    assert_eq!(out.n_targets, 3);
}
