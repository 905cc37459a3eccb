//! Deterministic synthetic inputs: camera latents, robot motion and policy candidates.
//!
//! Everything derives from a seed through SplitMix64, so a run (and a test) is reproducible, and
//! the daemon's decisions can be recomputed in-process from the same generator.

use shm_types::header::{MessageHeader, MessageKind};
use shm_types::limits::{ACTION_DIM, ARM_JOINTS, STATE_DIM};
use shm_types::{CandidateBatch, LatentFrame, TaskEmbedding};

/// SplitMix64: tiny, fast, good enough for test signals.
#[derive(Debug, Clone, Copy)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [−1, 1).
    pub fn signed(&mut self) -> f32 {
        ((self.next_u64() >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
}

/// The reference planner's start pose (doc §8.1) [rad].
pub const HOME_Q_RAD: [f64; ARM_JOINTS] = [
    0.0933692,
    0.07232527,
    -0.03192432,
    -2.17384338,
    -0.01927867,
    2.26411851,
    0.07160476,
];

/// Latent layout of the frames the camera publishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameLayout {
    pub views: usize,
    pub tokens_per_view: usize,
    pub features_per_token: usize,
}

impl Default for FrameLayout {
    /// The tiny fixture model's layout (`spatial_size` 4: 60 × 256 per view).
    fn default() -> Self {
        Self {
            views: 2,
            tokens_per_view: 60,
            features_per_token: 256,
        }
    }
}

/// Fills `frame` with a smooth, seed-determined latent field that drifts with `seq` and the
/// robot pose, plus the raw state.
pub fn fill_frame(
    frame: &mut LatentFrame,
    layout: FrameLayout,
    seed: u64,
    seq: u64,
    stamp_ns: u64,
    q_rad: &[f64; ARM_JOINTS],
    gripper: f64,
) {
    frame.header = MessageHeader::new(MessageKind::LatentFrame, seq, stamp_ns);
    frame.n_views = layout.views as u32;
    frame.tokens_per_view = layout.tokens_per_view as u32;
    frame.features_per_token = layout.features_per_token as u32;
    frame._pad0 = 0;
    for (j, q) in q_rad.iter().enumerate() {
        frame.state[j] = *q as f32;
    }
    frame.state[ARM_JOINTS] = gripper as f32;
    let n = layout.views * layout.tokens_per_view * layout.features_per_token;
    let mut rng = SplitMix64(seed);
    let phase = seq as f32 * 0.05 + q_rad[0] as f32;
    for (i, v) in frame.latents[..n].iter_mut().enumerate() {
        let base = rng.signed();
        *v = base + 0.3 * (phase + i as f32 * 0.01).sin();
    }
}

/// A task embedding of `task_dim` values for `instruction_id`.
pub fn fill_task(
    task: &mut TaskEmbedding,
    seq: u64,
    instruction_id: u64,
    text: &str,
    task_dim: usize,
    stamp_ns: u64,
) {
    task.header = MessageHeader::new(MessageKind::TaskEmbedding, seq, stamp_ns);
    task.instruction_id = instruction_id;
    let bytes = text.as_bytes();
    let n = bytes.len().min(task.text.len());
    task.text[..n].copy_from_slice(&bytes[..n]);
    task.text_len = n as u32;
    task.embedding_len = task_dim as u32;
    let mut rng = SplitMix64(instruction_id ^ 0x7A5C);
    for v in task.embedding[..task_dim].iter_mut() {
        *v = rng.signed();
    }
}

/// Policy candidates: smooth joint-velocity chunks around a pull towards the home pose, one
/// distinct wave per candidate, the gripper closing in some.
#[allow(clippy::too_many_arguments)]
pub fn fill_batch(
    batch: &mut CandidateBatch,
    seq: u64,
    frame_seq: u64,
    instruction_id: u64,
    n_candidates: usize,
    n_steps: usize,
    deadline_ns: u64,
    stamp_ns: u64,
    q_rad: &[f64; ARM_JOINTS],
    seed: u64,
) {
    batch.header = MessageHeader::new(MessageKind::CandidateBatch, seq, stamp_ns);
    batch.frame_seq = frame_seq;
    batch.instruction_id = instruction_id;
    batch.deadline_ns = deadline_ns;
    batch.n_candidates = n_candidates as u32;
    batch.n_steps = n_steps as u32;
    let mut rng = SplitMix64(seed ^ seq.wrapping_mul(0xD6E8_FEB8_6659_FD93));
    for c in 0..n_candidates {
        let amplitude = 0.15 + 0.1 * rng.signed().abs();
        let phase = rng.signed() * 3.0;
        let closes = rng.signed() > 0.3;
        for k in 0..n_steps {
            let step = batch.step_mut(c, k);
            for j in 0..ARM_JOINTS {
                // 1 command unit = 0.2 rad per step: pull back gently, plus the candidate's wave.
                let pull = ((HOME_Q_RAD[j] - q_rad[j]) / 0.2 * 0.3) as f32;
                let wave = amplitude * (phase + 0.4 * k as f32 + j as f32).sin();
                step[j] = (pull + wave).clamp(-1.0, 1.0);
            }
            step[ACTION_DIM - 1] = if closes && k >= n_steps / 2 { 0.9 } else { 0.1 };
        }
    }
}

/// The simulated robot's state as the world model sees it (joints + gripper closedness).
pub fn raw_state(q_rad: &[f64; ARM_JOINTS], gripper: f64) -> [f32; STATE_DIM] {
    let mut s = [0.0f32; STATE_DIM];
    for (j, q) in q_rad.iter().enumerate() {
        s[j] = *q as f32;
    }
    s[ARM_JOINTS] = gripper as f32;
    s
}

/// What is wrong with a malformed batch: the kinds of damage a broken policy could publish.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Damage {
    /// A NaN in the candidate chunks.
    NanChunk,
    /// More candidates than the batch can hold.
    CandidateCount,
    /// A header that is not a `CandidateBatch`'s.
    BadMagic,
}

impl Damage {
    pub const ALL: [Damage; 3] = [Damage::NanChunk, Damage::CandidateCount, Damage::BadMagic];

    pub fn name(self) -> &'static str {
        match self {
            Damage::NanChunk => "nan_chunk",
            Damage::CandidateCount => "candidate_count",
            Damage::BadMagic => "bad_magic",
        }
    }

    /// The damage of the `n`-th malformed batch (0-based): each kind in turn, so any three
    /// malformed batches in a row show all of them, whatever the spacing between them.
    pub fn nth(n: u64) -> Damage {
        Self::ALL[(n % Self::ALL.len() as u64) as usize]
    }

    pub fn apply(self, batch: &mut CandidateBatch) {
        match self {
            Damage::NanChunk => batch.chunks[3] = f32::NAN,
            Damage::CandidateCount => batch.n_candidates = 99,
            Damage::BadMagic => batch.header.magic = 0xDEAD_BEEF,
        }
    }
}
