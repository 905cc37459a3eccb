//! `DecisionRecord`: everything the planner knew and computed for one decision, as one fixed-size
//! plain struct so the planning thread can copy it into a preallocated queue slot.
//!
//! The record is written verbatim (its `repr(C)` bytes) on `/planner/decision_record`; the audit
//! tool reads it back bit-for-bit, which is what makes replay comparisons exact. Every array has a
//! capacity and a count field; only the counted prefix is meaningful.

use shm_types::limits::{ACTION_DIM, MAX_CANDIDATES, MAX_CHUNK_STEPS, MODEL_ID_BYTES};
use shm_types::{DecisionReason, SetpointTrajectory};

use shm_types::wire::PlainData;

/// Layout version of [`DecisionRecord`]; the MCAP schema names it (`weaver.DecisionRecord.v4`; v2 added
/// `trial_id` and `action_alignment`, v3 `model_reason` and `model_chosen_index`, v4 appended
/// [`MotionRecord`]). v3 records are still read: their bytes are v4's without the motion block,
/// which reads as all zero ([`MotionRecord::kind`] [`motion_kind::NOT_RECORDED`]).
pub const DECISION_RECORD_VERSION: u32 = 4;

/// The version before [`DECISION_RECORD_VERSION`], which the reader still takes.
pub const DECISION_RECORD_VERSION_V3: u32 = 3;

/// What [`MotionRecord::kind`] says the trajectory is.
pub mod motion_kind {
    /// No trajectory was planned (a decision without setpoints: no robot state yet, a replayed
    /// batch), or the record is v3.
    pub const NOT_RECORDED: u32 = 0;
    /// The chosen candidate's chunk, as much of it as the limits allowed.
    pub const CHUNK: u32 = 1;
    /// A hold (a fallback, or a chunk that could not be planned): the commanded motion brought
    /// to rest.
    pub const HOLD: u32 = 2;

    /// Whether `code` is one of the kinds above.
    pub fn is_known(code: u32) -> bool {
        matches!(code, NOT_RECORDED | CHUNK | HOLD)
    }

    /// Stable name of a code, `"unknown"` for anything else.
    pub fn name(code: u32) -> &'static str {
        match code {
            NOT_RECORDED => "not_recorded",
            CHUNK => "chunk",
            HOLD => "hold",
            _ => "unknown",
        }
    }
}

/// What the setpoint planner reported for a decision's trajectory (v4): how much of the chosen
/// chunk the arm executes, what shortened it, and what the limit guard changed. An audit reads
/// here why the arm stopped short of a chunk, not only that it did.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MotionRecord {
    /// How far the activation was moved past the earliest one asked for [ns]: onto the previous
    /// trajectory's sample grid, and on to where that motion can still stop inside the limits.
    pub activation_pushed_ns: u64,
    /// See [`motion_kind`].
    pub kind: u32,
    /// Control-step targets of the chunk the trajectory executes.
    pub targets_used: u32,
    /// Trailing targets dropped so that the trajectory comes to rest within its sample capacity.
    pub targets_dropped: u32,
    /// Segments re-planned with zero target velocity after the first plan failed.
    pub segments_replanned: u32,
    /// Attempts the trajectory validator refused before this one (each with fewer targets).
    pub validator_retries: u32,
    /// 1 if a velocity-interface brake replaced the rest of the targets.
    pub braked: u32,
    /// Sample at which the joints reach rest.
    pub joints_at_rest_sample: u32,
    /// 1 if the gripper reaches its last commanded closedness inside the trajectory.
    pub gripper_at_target: u32,
    /// Limit-guard findings: joint positions clamped into their range.
    pub position_clamped: u32,
    /// Joint velocities clamped to their bound.
    pub velocity_clamped: u32,
    /// Joint accelerations beyond their bound (flagged only).
    pub acceleration_flagged: u32,
    /// Joint jerks beyond their bound (flagged only).
    pub jerk_flagged: u32,
    /// Always 0 (keeps the struct a multiple of 8 bytes without padding).
    pub reserved: [u32; 2],
}

const _: () = assert!(core::mem::size_of::<MotionRecord>() == 8 + 14 * 4);

/// Scored frames per candidate capacity: history frames n_h plus imagined frames h.
pub const MAX_FRAMES: usize = 16;

/// History-frame capacity n_h (the reference uses 2).
pub const MAX_HISTORY_FRAMES: usize = 4;

/// Memory-frame capacity M (the reference uses 6).
pub const MAX_MEMORY_FRAMES: usize = 8;

/// Sampler schedule codes stored in [`DecisionRecord::schedule`] (config `inference.pyramid_schedule`).
pub mod schedule {
    /// τ linear in the row index.
    pub const LINEAR: u32 = 0;
    /// Cosine schedule.
    pub const COSINE: u32 = 1;
    /// Power schedule τ = (1 − u)^p.
    pub const POWER: u32 = 2;
    /// Sigmoid schedule (its parameters are in the attached model config).
    pub const SIGMOID: u32 = 3;

    /// Stable name of a schedule code, `"unknown"` for anything else.
    pub fn name(code: u32) -> &'static str {
        match code {
            LINEAR => "linear",
            COSINE => "cosine",
            POWER => "power",
            SIGMOID => "sigmoid",
            _ => "unknown",
        }
    }

    /// Code of a config name, `None` if the name is not a known schedule.
    pub fn from_name(name: &str) -> Option<u32> {
        match name {
            "linear" => Some(LINEAR),
            "cosine" => Some(COSINE),
            "power" => Some(POWER),
            "sigmoid" => Some(SIGMOID),
            _ => None,
        }
    }
}

/// Action-slot convention codes stored in [`DecisionRecord::action_alignment`]
/// (`[planner] action_alignment`).
pub mod alignment {
    /// The reference planner: each history slot holds the executed action that led into its
    /// frame; the candidate's first WM action drives the first future slot.
    pub const REFERENCE: u32 = 0;
    /// The reference's training data: each slot holds the action that leaves its frame; the
    /// candidate's first WM action sits in the last history slot.
    pub const TRAINING: u32 = 1;

    /// Stable name of a code, `"unknown"` for anything else.
    pub fn name(code: u32) -> &'static str {
        match code {
            REFERENCE => "reference",
            TRAINING => "training",
            _ => "unknown",
        }
    }
}

/// One planner decision (published or late), with its inputs referenced by sequence number and
/// its outputs copied in full.
///
/// Field groups are ordered u64 → u32 → bytes → f32 arrays → trajectory, then the v4 motion
/// block (appended, so a v3 record's bytes are this layout's prefix), and every array length
/// keeps 8-byte alignment, so the struct has no padding (asserted below) and its bytes are a
/// stable file format.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct DecisionRecord {
    /// `header.seq` of the [`shm_types::CandidateBatch`] answered.
    pub batch_seq: u64,
    /// `header.seq` of the newest frame in the context (0 if none).
    pub frame_seq: u64,
    /// `header.stamp_ns` of the batch: when the policy produced it [ns].
    pub batch_stamp_ns: u64,
    /// The batch's deadline [ns, CLOCK_MONOTONIC].
    pub deadline_ns: u64,
    /// When the I/O thread took the batch from shared memory [ns].
    pub received_ns: u64,
    /// When imagination started [ns] (0 if it never ran).
    pub compute_start_ns: u64,
    /// When imagination finished [ns] (0 if it did not finish).
    pub compute_end_ns: u64,
    /// When the decision was handed to iceoryx2 [ns] (0 for a late result that was never sent).
    pub published_ns: u64,
    /// Seed of the sampler noise (replay input).
    pub noise_seed: u64,
    /// Instruction the batch was sampled for.
    pub instruction_id: u64,
    /// `header.seq` of the [`shm_types::TaskEmbedding`] used (0 if none); replay finds it on `/planner/task`.
    pub task_seq: u64,
    /// `trial_id` of the [`shm_types::LatentFrame`]s the context came from (0 = unmarked).
    pub trial_id: u64,
    /// `header.seq` of each memory frame, oldest first, `[n_memory]` valid (replay input).
    pub memory_frame_seqs: [u64; MAX_MEMORY_FRAMES],
    /// `header.seq` of each history frame, oldest first, `[n_history]` valid (replay input).
    pub history_frame_seqs: [u64; MAX_HISTORY_FRAMES],
    /// Always [`DECISION_RECORD_VERSION`].
    pub version: u32,
    /// [`DecisionReason`] as `u32`.
    pub reason: u32,
    /// Index of the executed candidate (0 for every fallback).
    pub chosen_index: u32,
    /// The reason the decision was built with, before the executor replaced it: a model choice
    /// that could not be planned (`fallback_unplannable`) or failed the self-check
    /// (`fallback_compute_fault`) goes out as a candidate-0 hold, and replay checks this, the
    /// model's own choice. Equal to `reason` when nothing was replaced.
    pub model_reason: u32,
    /// The candidate the decision was built with (see `model_reason`).
    pub model_chosen_index: u32,
    /// 1 if this is a compute result that arrived after the fallback was sent (never published).
    pub late: u32,
    /// Candidates in the batch.
    pub n_candidates: u32,
    /// Candidates actually imagined and scored.
    pub evaluated_candidates: u32,
    /// Control steps per candidate chunk (valid rows of [`Self::chunks`]).
    pub n_steps: u32,
    /// Memory frames M used.
    pub n_memory: u32,
    /// History frames n_h used.
    pub n_history: u32,
    /// Imagined frames h.
    pub horizon_frames: u32,
    /// Scored frames per candidate, n_h + h (valid columns of rewards, values, wm_actions).
    pub n_frames: u32,
    /// Euler steps S used.
    pub denoise_steps: u32,
    /// Pyramid stagger width w.
    pub stagger_width: u32,
    /// Sampler schedule, see [`schedule`].
    pub schedule: u32,
    /// Discount γ of the advantage.
    pub discount: f32,
    /// Action-slot convention the model inputs were staged with, see [`alignment`].
    pub action_alignment: u32,
    /// SHA-256 of the weights and config that produced the decision.
    pub model_id: [u8; MODEL_ID_BYTES],
    /// Advantage per candidate `[MAX_CANDIDATES]`, `[evaluated_candidates]` valid.
    pub advantages: [f32; MAX_CANDIDATES],
    /// Reward head output `[MAX_CANDIDATES][MAX_FRAMES]`, `[evaluated_candidates][n_frames]` valid.
    pub rewards: [f32; MAX_CANDIDATES * MAX_FRAMES],
    /// Critic output `[MAX_CANDIDATES][MAX_FRAMES]`, `[evaluated_candidates][n_frames]` valid.
    pub values: [f32; MAX_CANDIDATES * MAX_FRAMES],
    /// Normalised WM actions of the history slots `[MAX_HISTORY_FRAMES][ACTION_DIM]`, `[n_history]` valid.
    pub history_actions: [f32; MAX_HISTORY_FRAMES * ACTION_DIM],
    /// Normalised WM actions fed to the model per candidate and frame (history slots first)
    /// `[MAX_CANDIDATES][MAX_FRAMES][ACTION_DIM]`, `[evaluated_candidates][n_frames]` valid.
    pub wm_actions: [f32; MAX_CANDIDATES * MAX_FRAMES * ACTION_DIM],
    /// The batch's candidate chunks, copied: `[MAX_CANDIDATES][MAX_CHUNK_STEPS][ACTION_DIM]`
    /// (same layout as [`shm_types::CandidateBatch::chunks`]), `[n_candidates][n_steps]` valid.
    pub chunks: [f32; MAX_CANDIDATES * MAX_CHUNK_STEPS * ACTION_DIM],
    /// The setpoints sent with the decision.
    pub trajectory: SetpointTrajectory,
    /// What the setpoint planner reported for [`Self::trajectory`] (v4).
    pub motion: MotionRecord,
}

/// Sum of the field sizes; equal to `size_of` exactly when there is no padding.
const DECISION_RECORD_FIELD_BYTES: usize = 12 * 8
    + (MAX_MEMORY_FRAMES + MAX_HISTORY_FRAMES) * 8
    + 18 * 4
    + MODEL_ID_BYTES
    + (MAX_CANDIDATES
        + 2 * MAX_CANDIDATES * MAX_FRAMES
        + MAX_HISTORY_FRAMES * ACTION_DIM
        + MAX_CANDIDATES * MAX_FRAMES * ACTION_DIM
        + MAX_CANDIDATES * MAX_CHUNK_STEPS * ACTION_DIM)
        * 4
    + core::mem::size_of::<SetpointTrajectory>()
    + core::mem::size_of::<MotionRecord>();

/// Bytes of one [`DecisionRecord`] on the wire and in the file.
pub const DECISION_RECORD_BYTES: usize = core::mem::size_of::<DecisionRecord>();

/// Bytes of a v3 record: the v4 layout up to, not including, [`DecisionRecord::motion`].
pub const DECISION_RECORD_V3_BYTES: usize =
    DECISION_RECORD_BYTES - core::mem::size_of::<MotionRecord>();

const _: () = assert!(core::mem::offset_of!(DecisionRecord, motion) == DECISION_RECORD_V3_BYTES);

const _: () = assert!(DECISION_RECORD_BYTES == DECISION_RECORD_FIELD_BYTES);
const _: () = assert!(core::mem::align_of::<DecisionRecord>() == 8);

// SAFETY: only fixed-width numbers and arrays of them, no padding (asserted above).
unsafe impl PlainData for DecisionRecord {}

/// A record read back from a file violates its own counts.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RecordError {
    #[error(
        "decision record version {found}, this build reads {DECISION_RECORD_VERSION_V3} and {DECISION_RECORD_VERSION}"
    )]
    Version { found: u32 },
    #[error("decision record field {field} = {value} exceeds its capacity {capacity}")]
    Count {
        field: &'static str,
        value: u64,
        capacity: u64,
    },
    #[error("decision record reason code {0} is unknown")]
    Reason(u32),
    #[error("decision record motion kind {0} is unknown")]
    MotionKind(u32),
}

impl DecisionRecord {
    /// Flat index of `(candidate, frame)` in rewards/values.
    pub const fn frame_index(candidate: usize, frame: usize) -> usize {
        candidate * MAX_FRAMES + frame
    }

    /// Flat index of `(candidate, frame, channel)` in [`Self::wm_actions`].
    pub const fn wm_action_index(candidate: usize, frame: usize, channel: usize) -> usize {
        (candidate * MAX_FRAMES + frame) * ACTION_DIM + channel
    }

    /// Fills `self` from a record's bytes as a file holds them: the v4 layout, or a v3 record
    /// (v4 without the motion block, which then reads as zero). `Err(len)` for any other
    /// length, or for a payload of v3's length whose version field is not 3.
    pub fn copy_from_file_bytes(&mut self, bytes: &[u8]) -> Result<(), usize> {
        match bytes.len() {
            DECISION_RECORD_BYTES => shm_types::wire::copy_from_bytes(self, bytes),
            DECISION_RECORD_V3_BYTES => {
                // SAFETY: any bit pattern is a valid record (PlainData); v3's bytes are v4's
                // prefix up to `motion` (offset asserted above), so each lands in the field it was
                // written from; copied as bytes, so the source need not be aligned.
                unsafe {
                    core::ptr::copy_nonoverlapping(
                        bytes.as_ptr(),
                        self as *mut Self as *mut u8,
                        DECISION_RECORD_V3_BYTES,
                    )
                };
                self.motion = MotionRecord::default();
                if self.version == DECISION_RECORD_VERSION_V3 {
                    Ok(())
                } else {
                    Err(bytes.len())
                }
            }
            n => Err(n),
        }
    }

    /// Resets to the all-zero record with the current version: the state a planner starts filling.
    pub fn clear(&mut self) {
        // SAFETY: all-zero is a valid value (PlainData contract); writing in place avoids
        // building a 160 KiB temporary on the stack.
        unsafe { core::ptr::write_bytes(self as *mut Self, 0, 1) };
        self.version = DECISION_RECORD_VERSION;
    }

    /// The decoded reason, `None` for an unknown code.
    pub fn reason(&self) -> Option<DecisionReason> {
        DecisionReason::from_u32(self.reason)
    }

    /// Valid advantages `[evaluated_candidates]`.
    pub fn advantages(&self) -> &[f32] {
        &self.advantages[..(self.evaluated_candidates as usize).min(MAX_CANDIDATES)]
    }

    /// Valid memory-frame seqs `[n_memory]`.
    pub fn memory_frame_seqs(&self) -> &[u64] {
        &self.memory_frame_seqs[..(self.n_memory as usize).min(MAX_MEMORY_FRAMES)]
    }

    /// Valid history-frame seqs `[n_history]`.
    pub fn history_frame_seqs(&self) -> &[u64] {
        &self.history_frame_seqs[..(self.n_history as usize).min(MAX_HISTORY_FRAMES)]
    }

    /// Receive-to-publish latency [ns]; `None` if never published.
    pub fn latency_ns(&self) -> Option<u64> {
        (self.published_ns != 0).then(|| self.published_ns.saturating_sub(self.received_ns))
    }

    /// Deadline minus publication [ns], negative when the deadline was missed; `None` if never
    /// published. Saturates at the i64 range: the stamps come from a file, which may be crafted.
    pub fn slack_ns(&self) -> Option<i64> {
        (self.published_ns != 0).then(|| {
            let slack = i128::from(self.deadline_ns) - i128::from(self.published_ns);
            slack.clamp(i128::from(i64::MIN), i128::from(i64::MAX)) as i64
        })
    }

    /// Best minus second-best advantage over the evaluated candidates (`None` with fewer than 2).
    pub fn advantage_margin(&self) -> Option<f32> {
        let a = self.advantages();
        if a.len() < 2 {
            return None;
        }
        let (mut best, mut second) = (f32::NEG_INFINITY, f32::NEG_INFINITY);
        for &x in a {
            if x > best {
                second = best;
                best = x;
            } else if x > second {
                second = x;
            }
        }
        Some(best - second)
    }

    /// Checks every count against its capacity and the enum codes, so later indexing cannot go out
    /// of range. Call on every record read from a file.
    pub fn validate(&self) -> Result<(), RecordError> {
        let motion_absent = self.motion == MotionRecord::default();
        match self.version {
            DECISION_RECORD_VERSION => {}
            // Read from a shorter payload: the motion block was zero-filled by the reader.
            DECISION_RECORD_VERSION_V3 if motion_absent => {}
            found => return Err(RecordError::Version { found }),
        }
        if !motion_kind::is_known(self.motion.kind) {
            return Err(RecordError::MotionKind(self.motion.kind));
        }
        if self.reason().is_none() {
            return Err(RecordError::Reason(self.reason));
        }
        if DecisionReason::from_u32(self.model_reason).is_none() {
            return Err(RecordError::Reason(self.model_reason));
        }
        let counts = [
            ("n_candidates", self.n_candidates, MAX_CANDIDATES),
            (
                "evaluated_candidates",
                self.evaluated_candidates,
                self.n_candidates as usize,
            ),
            (
                "chosen_index",
                self.chosen_index,
                (self.n_candidates as usize).saturating_sub(1),
            ),
            (
                "model_chosen_index",
                self.model_chosen_index,
                (self.n_candidates as usize).saturating_sub(1),
            ),
            ("n_steps", self.n_steps, MAX_CHUNK_STEPS),
            ("n_memory", self.n_memory, MAX_MEMORY_FRAMES),
            ("n_history", self.n_history, MAX_HISTORY_FRAMES),
            ("n_frames", self.n_frames, MAX_FRAMES),
            (
                "trajectory.n_samples",
                self.trajectory.n_samples,
                shm_types::limits::MAX_SETPOINT_SAMPLES,
            ),
        ];
        for (field, value, capacity) in counts {
            if value as usize > capacity {
                return Err(RecordError::Count {
                    field,
                    value: value as u64,
                    capacity: capacity as u64,
                });
            }
        }
        Ok(())
    }
}
