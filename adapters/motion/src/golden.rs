//! Checks the action adapter against the reference's golden vectors (the `adapter` fixture layout:
//! a directory with `adapter_golden.safetensors` + `norm_stats_relabel.json`).
//!
//! `weaver-golden` dispatches here when it is given an adapter fixture directory.

use std::path::{Path, PathBuf};

use shm_types::limits::{ACTION_DIM, ARM_JOINTS, MAX_CANDIDATES, STATE_DIM};
use weaver_checkpoint::compare::MaxAbsError;

use crate::adapter::{
    ActionAdapter, AdapterBounds, AdapterError, AdapterMlp, AdapterOutput, ChunkView, NormStats,
    RawState, CHUNK_STEPS, WM_FRAMES,
};

/// Tolerance on `future_joints` / `future_gripper` (fixtures README).
pub const PREDICTION_TOLERANCE: f64 = 1e-5;
/// Tolerance on `wm_actions_norm` / `wm_states_norm` (fixtures README).
pub const NORMALISED_TOLERANCE: f64 = 1e-4;

/// Max absolute errors of our adapter against the fixture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdapterGoldenReport {
    /// Candidates (rows) in the fixture (any number: checked in batches of `MAX_CANDIDATES`).
    pub cases: usize,
    /// Expected values compared (joints, gripper, WM actions and states of every case).
    pub values_compared: usize,
    /// max |Δ| on predicted joints [rad].
    pub future_joints_max_abs: f64,
    /// max |Δ| on predicted closedness.
    pub future_gripper_max_abs: f64,
    /// max |Δ| on normalised WM actions.
    pub wm_actions_norm_max_abs: f64,
    /// max |Δ| on normalised WM states.
    pub wm_states_norm_max_abs: f64,
    /// max |Δ| between the JSON norm stats and the copies in the safetensors file.
    pub norm_stats_json_vs_tensors_max_abs: f64,
}

impl AdapterGoldenReport {
    /// True when every error is within the fixture's tolerances.
    pub fn passed(&self) -> bool {
        self.future_joints_max_abs <= PREDICTION_TOLERANCE
            && self.future_gripper_max_abs <= PREDICTION_TOLERANCE
            && self.wm_actions_norm_max_abs <= NORMALISED_TOLERANCE
            && self.wm_states_norm_max_abs <= NORMALISED_TOLERANCE
            && self.norm_stats_json_vs_tensors_max_abs <= 1e-6
    }
}

/// Why the fixture could not be checked (not: why it failed; see [`AdapterGoldenReport::passed`]).
#[derive(Debug, thiserror::Error)]
pub enum GoldenError {
    #[error(transparent)]
    Adapter(#[from] AdapterError),
    #[error("{path}: {reason}")]
    Fixture { path: PathBuf, reason: String },
}

/// Runs the adapter with `weights_path` (torch zip or safetensors) on every case of the fixture in
/// `dir` and reports the max absolute errors.
pub fn check_adapter_fixture(
    dir: &Path,
    weights_path: &Path,
) -> Result<AdapterGoldenReport, GoldenError> {
    let golden_path = dir.join("adapter_golden.safetensors");
    let norm = NormStats::from_json_file(&dir.join("norm_stats_relabel.json"))?;
    let bytes = std::fs::read(&golden_path).map_err(|e| GoldenError::Fixture {
        path: golden_path.clone(),
        reason: e.to_string(),
    })?;
    let fixture_err = |reason: String| GoldenError::Fixture {
        path: golden_path.clone(),
        reason,
    };
    let st =
        safetensors::SafeTensors::deserialize(&bytes).map_err(|e| fixture_err(e.to_string()))?;
    let read = |name: &str, shape: &[usize]| -> Result<Vec<f64>, GoldenError> {
        let t = st
            .tensor(name)
            .map_err(|e| fixture_err(format!("{name}: {e}")))?;
        if t.dtype() != safetensors::Dtype::F32 || t.shape() != shape {
            return Err(fixture_err(format!(
                "{name}: expected F32 {shape:?}, found {:?} {:?}",
                t.dtype(),
                t.shape()
            )));
        }
        Ok(t.data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64)
            .collect())
    };
    let cases = st
        .tensor("q0")
        .map_err(|e| fixture_err(format!("q0: {e}")))?
        .shape()
        .first()
        .copied()
        .unwrap_or(0);
    if cases == 0 {
        return Err(fixture_err("0 cases".into()));
    }
    let q0 = read("q0", &[cases, ARM_JOINTS])?;
    let g0 = read("g0", &[cases, 1])?;
    let chunks = read("chunks", &[cases, CHUNK_STEPS, ACTION_DIM])?;
    let exp_joints = read("future_joints", &[cases, CHUNK_STEPS, ARM_JOINTS])?;
    let exp_gripper = read("future_gripper", &[cases, CHUNK_STEPS, 1])?;
    let exp_actions = read("wm_actions_norm", &[cases, WM_FRAMES, STATE_DIM])?;
    let exp_states = read("wm_states_norm", &[cases, WM_FRAMES, STATE_DIM])?;
    let mut json_vs_tensors: f64 = 0.0;
    for (name, from_json) in [
        ("state_mean", &norm.state_mean),
        ("state_std", &norm.state_std),
        ("action_mean", &norm.action_mean),
        ("action_std", &norm.action_std),
    ] {
        // max_abs_diff is never NaN (non-finite → +∞), so f64::max keeps a failure.
        json_vs_tensors = json_vs_tensors.max(max_abs_diff(&read(name, &[STATE_DIM])?, from_json));
    }

    let mlp = AdapterMlp::load(weights_path)?;
    let mut adapter = ActionAdapter::new(mlp, AdapterBounds::default(), norm)?;
    let chunks_f32: Vec<f32> = chunks.iter().map(|v| *v as f32).collect();
    let states: Vec<RawState> = (0..cases)
        .map(|b| {
            let mut q_rad = [0.0; ARM_JOINTS];
            q_rad.copy_from_slice(&q0[b * ARM_JOINTS..(b + 1) * ARM_JOINTS]);
            RawState {
                q_rad,
                gripper: g0[b],
            }
        })
        .collect();

    // Any number of cases, in batches of the adapter's capacity.
    let (mut joints, mut gripper, mut actions, mut wm_states) = (
        MaxAbsError::new(),
        MaxAbsError::new(),
        MaxAbsError::new(),
        MaxAbsError::new(),
    );
    let mut out = AdapterOutput::default();
    let widen = |v: &[f32]| v.iter().map(|x| *x as f64).collect::<Vec<_>>();
    for first in (0..cases).step_by(MAX_CANDIDATES) {
        let n = MAX_CANDIDATES.min(cases - first);
        let rows = first..first + n;
        let step = CHUNK_STEPS * ACTION_DIM;
        let view = ChunkView::new(
            &chunks_f32[first * step..(first + n) * step],
            n,
            CHUNK_STEPS,
            CHUNK_STEPS,
        )?;
        adapter.convert(view, &states[rows.clone()], &mut out)?;
        let (pj, pg, wm) = (CHUNK_STEPS * ARM_JOINTS, CHUNK_STEPS, WM_FRAMES * STATE_DIM);
        joints.add_slices(
            &out.future_joints_rad[..n * pj],
            &exp_joints[first * pj..(first + n) * pj],
        );
        gripper.add_slices(
            &out.future_gripper[..n * pg],
            &exp_gripper[first * pg..(first + n) * pg],
        );
        actions.add_slices(
            &widen(&out.wm_actions_norm[..n * wm]),
            &exp_actions[first * wm..(first + n) * wm],
        );
        wm_states.add_slices(
            &widen(&out.wm_states_norm[..n * wm]),
            &exp_states[first * wm..(first + n) * wm],
        );
    }
    Ok(AdapterGoldenReport {
        cases,
        values_compared: joints.compared()
            + gripper.compared()
            + actions.compared()
            + wm_states.compared(),
        future_joints_max_abs: joints.value(),
        future_gripper_max_abs: gripper.value(),
        wm_actions_norm_max_abs: actions.value(),
        wm_states_norm_max_abs: wm_states.value(),
        norm_stats_json_vs_tensors_max_abs: json_vs_tensors,
    })
}

/// max |a − b|; `+∞` on a non-finite value or a length mismatch (the shared helper: a NaN output
/// must fail the check, which a fold with `f64::max` would not).
fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    weaver_checkpoint::compare::max_abs_error(a, b)
}
