//! The compute backend behind the planner: anything that can imagine and score a batch.
//!
//! The CPU WEAVER model implements it ([`super::weaver::WeaverBackend`]); a GPU backend can join
//! later without touching the I/O, scheduling or decision logic.

use core::sync::atomic::AtomicBool;

use shm_types::limits::{MAX_CANDIDATES, STATE_DIM};
use shm_types::CandidateBatch;

use weaver_decision::layout::{PlanLayout, ADAPTER_FRAMES};

pub use weaver_decision::layout::MAX_SCORED_FRAMES;

/// Everything one decision needs, copied out of the context ring into preallocated buffers.
pub struct PlanJob {
    /// The batch as received (validated).
    pub batch: Box<CandidateBatch>,
    /// Memory latents `[M][views][P][F]`, oldest first.
    pub memory_latents: Vec<f32>,
    /// Normalised memory states `[M][8]`.
    pub memory_states: Vec<f32>,
    /// History latents `[n_h][views][P][F]`, oldest first.
    pub history_latents: Vec<f32>,
    /// Normalised history states `[n_h][8]`.
    pub history_states: Vec<f32>,
    /// Normalised executed WM actions in the history slots `[n_h][8]`.
    pub history_actions: Vec<f32>,
    /// Task embedding `[task_dim]`.
    pub task: Vec<f32>,
    /// Raw state the candidates start from (7 joints [rad], gripper closedness).
    pub start_state: [f32; STATE_DIM],
    /// Seed of this decision's sampler noise.
    pub seed: u64,
    /// Candidates to evaluate (≤ batch.n_candidates; fewer when degraded).
    pub candidates: usize,
    /// Euler steps S to use.
    pub denoise_steps: usize,
    /// Anytime planning: stop imagining further candidate groups when the next one would end
    /// after this time [ns, monotonic] and return the ones scored (0 = no limit).
    pub stop_by_ns: u64,
}

impl PlanJob {
    /// Buffers sized for `layout`.
    pub fn new(layout: &PlanLayout) -> Self {
        use shm_types::wire::WireMessage;
        Self {
            batch: CandidateBatch::boxed_zeroed(),
            memory_latents: vec![0.0; layout.memory_frames * layout.frame_latents()],
            memory_states: vec![0.0; layout.memory_frames * STATE_DIM],
            history_latents: vec![0.0; layout.history_frames * layout.frame_latents()],
            history_states: vec![0.0; layout.history_frames * STATE_DIM],
            history_actions: vec![0.0; layout.history_frames * STATE_DIM],
            task: vec![0.0; layout.task_dim],
            start_state: [0.0; STATE_DIM],
            seed: 0,
            candidates: 0,
            denoise_steps: 0,
            stop_by_ns: 0,
        }
    }
}

/// What the backend computed for a job.
#[derive(Debug, Clone)]
pub struct PlanResult {
    /// Candidates imagined and scored (`job.candidates`, or fewer when the backend stopped at
    /// `job.stop_by_ns`; then `best` is the best of these).
    pub candidates: usize,
    /// Frames scored per candidate (n_h + h).
    pub scored_frames: usize,
    /// Reward per candidate and scored frame `[B_MAX][MAX_SCORED_FRAMES]`.
    pub rewards: [[f32; MAX_SCORED_FRAMES]; MAX_CANDIDATES],
    /// Critic value per candidate and scored frame.
    pub values: [[f32; MAX_SCORED_FRAMES]; MAX_CANDIDATES],
    /// Advantage per candidate (doc §6.2).
    pub advantages: [f32; MAX_CANDIDATES],
    /// Normalised WM actions of every candidate `[B][5][8]` (the first h were fed to the model).
    pub wm_actions: [[[f32; STATE_DIM]; ADAPTER_FRAMES]; MAX_CANDIDATES],
    /// argmax of the advantages (first index on ties).
    pub best: usize,
    /// Imagination start/end [ns].
    pub compute_start_ns: u64,
    pub compute_end_ns: u64,
}

impl Default for PlanResult {
    fn default() -> Self {
        Self {
            candidates: 0,
            scored_frames: 0,
            rewards: [[0.0; MAX_SCORED_FRAMES]; MAX_CANDIDATES],
            values: [[0.0; MAX_SCORED_FRAMES]; MAX_CANDIDATES],
            advantages: [0.0; MAX_CANDIDATES],
            wm_actions: [[[0.0; STATE_DIM]; ADAPTER_FRAMES]; MAX_CANDIDATES],
            best: 0,
            compute_start_ns: 0,
            compute_end_ns: 0,
        }
    }
}

/// Why a backend did not produce a result.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BackendError {
    /// The cancellation flag was raised (deadline); the partial work is discarded.
    Cancelled,
    /// The model produced non-finite values or failed internally.
    Model(String),
    /// The backend panicked; the compute thread caught it (message of the panic).
    Panicked(String),
}

impl core::fmt::Display for BackendError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Cancelled => write!(f, "cancelled"),
            Self::Model(m) => write!(f, "model: {m}"),
            Self::Panicked(m) => write!(f, "compute panicked: {m}"),
        }
    }
}

/// A planner compute backend. Owned by the compute thread.
pub trait PlanBackend: Send {
    /// Identity of weights + config (goes into every decision).
    fn model_id(&self) -> [u8; 32];
    /// Default Euler steps S.
    fn default_steps(&self) -> usize;
    /// Imagines and scores `job.candidates` candidates (or, anytime, the first groups of them
    /// that fit before `job.stop_by_ns`). Must not allocate after the first call, and must
    /// check `cancel` between blocks.
    fn plan(
        &mut self,
        job: &PlanJob,
        cancel: &AtomicBool,
        out: &mut PlanResult,
    ) -> Result<(), BackendError>;
    /// Called once on the compute thread before its first job, after its priority and CPU
    /// affinity are set: a backend with helper threads (re)creates them here so they inherit
    /// both (Linux threads inherit nice value and affinity from their creator).
    fn on_compute_thread(&mut self) {}
}

/// The daemon holds its configured backend boxed (`[model] backend` picks it at start).
impl<B: PlanBackend + ?Sized> PlanBackend for Box<B> {
    fn model_id(&self) -> [u8; 32] {
        (**self).model_id()
    }
    fn default_steps(&self) -> usize {
        (**self).default_steps()
    }
    fn plan(
        &mut self,
        job: &PlanJob,
        cancel: &AtomicBool,
        out: &mut PlanResult,
    ) -> Result<(), BackendError> {
        (**self).plan(job, cancel, out)
    }
    fn on_compute_thread(&mut self) {
        (**self).on_compute_thread()
    }
}
