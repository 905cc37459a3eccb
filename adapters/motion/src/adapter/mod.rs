//! Action adapter: a policy's 15 Hz joint-velocity chunk → the robot's predicted joint and
//! gripper trajectory → the 5 Hz world-model actions and states.
//!
//! Port of the reference `Dynamics` MLP and `pi_chunks_to_wm_actions` (dynamics path), see
//! `shared/reference/weaver-inference.md` §7. Batched over B candidates; every buffer is sized
//! for [`MAX_CANDIDATES`] at construction, so [`ActionAdapter::convert`] never allocates.

pub mod bounds;
pub mod error;
pub mod norm_stats;
pub mod weights;

use std::path::Path;

use shm_types::limits::{ACTION_DIM, ARM_JOINTS, MAX_CANDIDATES, STATE_DIM};
use shm_types::CandidateBatch;

pub use bounds::AdapterBounds;
pub use error::AdapterError;
pub use norm_stats::NormStats;
pub use weights::{AdapterMlp, CHUNK_STEPS, HIDDEN_DIM, INPUT_DIM, OUTPUT_DIM};

/// World-model frames derived from one chunk: control steps 3, 6, 9, 12, 15 (5 Hz).
pub const WM_FRAMES: usize = 5;
/// Control steps per world-model frame.
pub const STEPS_PER_FRAME: usize = 3;
/// The reference binarises the gripper command for the adapter at `≥ 0.5`.
pub const GRIPPER_CLOSE_THRESHOLD: f32 = 0.5;

/// The robot's current measured state, the origin of the adapter's cumulative deltas.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawState {
    /// Joint positions `[7]` [rad], not normalised.
    pub q_rad: [f64; ARM_JOINTS],
    /// Gripper closedness [0 = open, 1 = closed].
    pub gripper: f64,
}

/// Read-only view of B candidate chunks laid out `[candidate][step_stride][ACTION_DIM]`, of which
/// `[n_candidates][n_steps]` is valid.
#[derive(Debug, Clone, Copy)]
pub struct ChunkView<'a> {
    data: &'a [f32],
    n_candidates: usize,
    n_steps: usize,
    step_stride: usize,
}

impl<'a> ChunkView<'a> {
    /// Checks the counts against the slice; `step_stride ≥ n_steps`.
    pub fn new(
        data: &'a [f32],
        n_candidates: usize,
        n_steps: usize,
        step_stride: usize,
    ) -> Result<Self, AdapterError> {
        if n_candidates == 0 || n_candidates > MAX_CANDIDATES {
            return Err(AdapterError::CountOutOfRange {
                field: "n_candidates",
                value: n_candidates,
                max: MAX_CANDIDATES,
            });
        }
        if n_steps == 0 || n_steps > step_stride {
            return Err(AdapterError::CountOutOfRange {
                field: "n_steps",
                value: n_steps,
                max: step_stride,
            });
        }
        let needed = ((n_candidates - 1) * step_stride + n_steps) * ACTION_DIM;
        if data.len() < needed {
            return Err(AdapterError::SliceTooShort {
                field: "chunks",
                needed,
                found: data.len(),
            });
        }
        Ok(Self {
            data,
            n_candidates,
            n_steps,
            step_stride,
        })
    }

    /// The valid part of a (validated) [`CandidateBatch`].
    pub fn from_batch(batch: &'a CandidateBatch) -> Result<Self, AdapterError> {
        Self::new(
            &batch.chunks,
            batch.n_candidates as usize,
            batch.n_steps as usize,
            shm_types::limits::MAX_CHUNK_STEPS,
        )
    }

    /// Candidates in the view.
    pub fn n_candidates(&self) -> usize {
        self.n_candidates
    }

    /// Valid steps per candidate.
    pub fn n_steps(&self) -> usize {
        self.n_steps
    }

    /// Command `[ACTION_DIM]` of `(candidate, step)`; steps past `n_steps` repeat the last valid
    /// one (the reference pads short chunks that way).
    pub fn step(&self, candidate: usize, step: usize) -> &'a [f32] {
        let step = step.min(self.n_steps - 1);
        let i = (candidate * self.step_stride + step) * ACTION_DIM;
        &self.data[i..i + ACTION_DIM]
    }
}

/// Everything the adapter computes for a batch; sized for [`MAX_CANDIDATES`] once. Only the first
/// `n_candidates` rows are valid after a conversion.
#[derive(Debug, Clone)]
pub struct AdapterOutput {
    /// Candidates converted last.
    pub n_candidates: usize,
    /// Predicted absolute joints `[B][CHUNK_STEPS][7]` [rad] after control steps 1..=15.
    pub future_joints_rad: Vec<f64>,
    /// Predicted absolute closedness `[B][CHUNK_STEPS]`.
    pub future_gripper: Vec<f64>,
    /// WM states s_1..s_5 `[B][WM_FRAMES][STATE_DIM]`, raw units.
    pub wm_states: Vec<f64>,
    /// WM actions a_i = s_i − s_{i−1} `[B][WM_FRAMES][STATE_DIM]`, raw units.
    pub wm_actions: Vec<f64>,
    /// WM states normalised `(x − μ_s)/(σ_s + 1e−8)` `[B][WM_FRAMES][STATE_DIM]`.
    pub wm_states_norm: Vec<f32>,
    /// WM actions normalised `(x − μ_a)/(σ_a + 1e−8)` `[B][WM_FRAMES][STATE_DIM]`.
    pub wm_actions_norm: Vec<f32>,
}

impl Default for AdapterOutput {
    fn default() -> Self {
        let frames = MAX_CANDIDATES * WM_FRAMES * STATE_DIM;
        Self {
            n_candidates: 0,
            future_joints_rad: vec![0.0; MAX_CANDIDATES * CHUNK_STEPS * ARM_JOINTS],
            future_gripper: vec![0.0; MAX_CANDIDATES * CHUNK_STEPS],
            wm_states: vec![0.0; frames],
            wm_actions: vec![0.0; frames],
            wm_states_norm: vec![0.0; frames],
            wm_actions_norm: vec![0.0; frames],
        }
    }
}

impl AdapterOutput {
    /// Predicted joints `[7]` of `candidate` after control step `step + 1`.
    pub fn joints(&self, candidate: usize, step: usize) -> &[f64] {
        let i = (candidate * CHUNK_STEPS + step) * ARM_JOINTS;
        &self.future_joints_rad[i..i + ARM_JOINTS]
    }

    /// Normalised WM actions of `candidate`, `[WM_FRAMES][STATE_DIM]` flattened.
    pub fn candidate_actions_norm(&self, candidate: usize) -> &[f32] {
        let n = WM_FRAMES * STATE_DIM;
        &self.wm_actions_norm[candidate * n..(candidate + 1) * n]
    }

    /// Normalised WM states of `candidate`, `[WM_FRAMES][STATE_DIM]` flattened.
    pub fn candidate_states_norm(&self, candidate: usize) -> &[f32] {
        let n = WM_FRAMES * STATE_DIM;
        &self.wm_states_norm[candidate * n..(candidate + 1) * n]
    }
}

/// The adapter with its preallocated scratch. Not `Sync`-shared: one per thread that converts.
#[derive(Debug, Clone)]
pub struct ActionAdapter {
    mlp: AdapterMlp,
    bounds: AdapterBounds,
    norm: NormStats,
    /// `[MAX_CANDIDATES][INPUT_DIM]`.
    x: Vec<f64>,
    /// `[MAX_CANDIDATES][HIDDEN_DIM]` × 2.
    hidden_a: Vec<f64>,
    hidden_b: Vec<f64>,
    /// `[MAX_CANDIDATES][OUTPUT_DIM]`.
    y: Vec<f64>,
}

impl ActionAdapter {
    /// Adapter from loaded parts; checks the bounds.
    pub fn new(
        mlp: AdapterMlp,
        bounds: AdapterBounds,
        norm: NormStats,
    ) -> Result<Self, AdapterError> {
        bounds.validate()?;
        Ok(Self {
            mlp,
            bounds,
            norm,
            x: vec![0.0; MAX_CANDIDATES * INPUT_DIM],
            hidden_a: vec![0.0; MAX_CANDIDATES * HIDDEN_DIM],
            hidden_b: vec![0.0; MAX_CANDIDATES * HIDDEN_DIM],
            y: vec![0.0; MAX_CANDIDATES * OUTPUT_DIM],
        })
    }

    /// Loads the weights file (torch zip or safetensors) and a reference-layout
    /// `norm_stats_relabel.json`, with the reference percentile bounds.
    pub fn from_files(weights: &Path, norm_stats: &Path) -> Result<Self, AdapterError> {
        let text = NormStats::read_json_file(norm_stats)?;
        Self::from_weights_and_norm_json(weights, &text, norm_stats)
    }

    /// As [`Self::from_files`], with the norm stats' JSON already read from `norm_stats_path`
    /// (a daemon logs the very bytes it normalises with, not a second read of the path).
    pub fn from_weights_and_norm_json(
        weights: &Path,
        norm_stats_json: &str,
        norm_stats_path: &Path,
    ) -> Result<Self, AdapterError> {
        let mlp = AdapterMlp::load(weights)?;
        let norm = NormStats::from_json_str(norm_stats_json).map_err(|reason| {
            AdapterError::MalformedNormStats {
                path: norm_stats_path.to_path_buf(),
                reason,
            }
        })?;
        Self::new(mlp, AdapterBounds::default(), norm)
    }

    /// The normalisation statistics in use.
    pub fn norm_stats(&self) -> &NormStats {
        &self.norm
    }

    /// The daemon's entry point: every candidate of `batch` from one current state.
    pub fn convert_batch(
        &mut self,
        batch: &CandidateBatch,
        state: &RawState,
        out: &mut AdapterOutput,
    ) -> Result<(), AdapterError> {
        self.convert(
            ChunkView::from_batch(batch)?,
            std::slice::from_ref(state),
            out,
        )
    }

    /// Converts every candidate of `chunks`. `states` holds one state for all candidates or one per
    /// candidate. Allocation-free.
    pub fn convert(
        &mut self,
        chunks: ChunkView<'_>,
        states: &[RawState],
        out: &mut AdapterOutput,
    ) -> Result<(), AdapterError> {
        let batch = chunks.n_candidates();
        if states.len() != 1 && states.len() != batch {
            return Err(AdapterError::SliceTooShort {
                field: "states",
                needed: batch,
                found: states.len(),
            });
        }
        for (i, s) in states.iter().enumerate() {
            if let Some(j) = s.q_rad.iter().position(|v| !v.is_finite()) {
                return Err(AdapterError::NonFiniteInput {
                    field: "state.q_rad",
                    index: i * 7 + j,
                });
            }
            if !s.gripper.is_finite() {
                return Err(AdapterError::NonFiniteInput {
                    field: "state.gripper",
                    index: i,
                });
            }
        }
        for b in 0..batch {
            for k in 0..chunks.n_steps() {
                if let Some(c) = chunks.step(b, k).iter().position(|v| !v.is_finite()) {
                    return Err(AdapterError::NonFiniteInput {
                        field: "chunks",
                        index: (b * chunks.n_steps() + k) * ACTION_DIM + c,
                    });
                }
            }
        }
        let state_of = |b: usize| {
            if states.len() == 1 {
                &states[0]
            } else {
                &states[b]
            }
        };
        for b in 0..batch {
            self.fill_input(b, state_of(b), &chunks);
        }
        self.mlp.forward(
            batch,
            &self.x,
            &mut self.hidden_a,
            &mut self.hidden_b,
            &mut self.y,
        );
        out.n_candidates = batch;
        for b in 0..batch {
            self.decode(b, state_of(b), out);
        }
        Ok(())
    }

    /// Row `b` of the MLP input: `[q (7, raw), g_n, v_n (15×7, time-major), bits (15)]`.
    fn fill_input(&mut self, b: usize, state: &RawState, chunks: &ChunkView<'_>) {
        let bo = &self.bounds;
        let x = &mut self.x[b * INPUT_DIM..(b + 1) * INPUT_DIM];
        x[..ARM_JOINTS].copy_from_slice(&state.q_rad);
        x[ARM_JOINTS] = AdapterBounds::to_unit(state.gripper, bo.gripper_pos_lo, bo.gripper_pos_hi);
        let vel = &mut x[ARM_JOINTS + 1..ARM_JOINTS + 1 + CHUNK_STEPS * ARM_JOINTS];
        for k in 0..CHUNK_STEPS {
            let cmd = chunks.step(b, k);
            for j in 0..ARM_JOINTS {
                vel[k * ARM_JOINTS + j] =
                    AdapterBounds::to_unit(cmd[j] as f64, bo.joint_vel_lo[j], bo.joint_vel_hi[j]);
            }
        }
        let bits = &mut x[ARM_JOINTS + 1 + CHUNK_STEPS * ARM_JOINTS..];
        for (k, bit) in bits.iter_mut().enumerate() {
            let closes = chunks.step(b, k)[ARM_JOINTS] >= GRIPPER_CLOSE_THRESHOLD;
            *bit = if closes { 1.0 } else { 0.0 };
        }
    }

    /// Denormalises row `b` of the MLP output into absolute predictions and the WM frames.
    fn decode(&self, b: usize, state: &RawState, out: &mut AdapterOutput) {
        let bo = &self.bounds;
        let y = &self.y[b * OUTPUT_DIM..(b + 1) * OUTPUT_DIM];
        // The reference re-derives g0 from its normalised input; keep that round trip.
        let g_n = AdapterBounds::to_unit(state.gripper, bo.gripper_pos_lo, bo.gripper_pos_hi);
        let g0 = AdapterBounds::from_unit(g_n, bo.gripper_pos_lo, bo.gripper_pos_hi);
        for k in 0..CHUNK_STEPS {
            let o = &y[k * 8..(k + 1) * 8];
            let base = (b * CHUNK_STEPS + k) * ARM_JOINTS;
            for j in 0..ARM_JOINTS {
                let dq = AdapterBounds::from_unit(
                    o[j],
                    bo.joint_delta_lo_rad[j],
                    bo.joint_delta_hi_rad[j],
                );
                out.future_joints_rad[base + j] = state.q_rad[j] + dq;
            }
            let dg = AdapterBounds::from_unit(o[7], bo.gripper_delta_lo, bo.gripper_delta_hi);
            out.future_gripper[b * CHUNK_STEPS + k] = g0 + dg;
        }
        let mut prev = [0.0f64; STATE_DIM];
        prev[..ARM_JOINTS].copy_from_slice(&state.q_rad);
        prev[ARM_JOINTS] = state.gripper;
        for i in 0..WM_FRAMES {
            let k = (i + 1) * STEPS_PER_FRAME - 1;
            let mut s = [0.0f64; STATE_DIM];
            s[..ARM_JOINTS].copy_from_slice(out.joints(b, k));
            s[ARM_JOINTS] = out.future_gripper[b * CHUNK_STEPS + k];
            let base = (b * WM_FRAMES + i) * STATE_DIM;
            let n = &self.norm;
            for c in 0..STATE_DIM {
                let a = s[c] - prev[c];
                out.wm_states[base + c] = s[c];
                out.wm_actions[base + c] = a;
                out.wm_states_norm[base + c] = n.state_norm(c, s[c]);
                out.wm_actions_norm[base + c] = n.action_norm(c, a);
            }
            prev = s;
        }
    }
}
