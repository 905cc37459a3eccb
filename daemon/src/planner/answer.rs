//! The outbox's vocabulary: what a decision answers and how ([`Answer`], [`Provenance`]), where it
//! goes ([`DecisionSink`], [`DecisionObserver`] with [`DecisionInfo`]), the context it is built in
//! ([`DecisionContext`]) and what every decision is stamped with ([`DecisionStamp`]). Re-exported
//! by [`super::outbox`], which builds and publishes decisions with them.

use shm_types::limits::STATE_DIM;
use shm_types::{CandidateBatch, DecisionReason, PlanDecision};

use super::backend::{PlanJob, PlanResult};

/// Publishes decisions (the I/O thread's iceoryx2 publisher, or a test double).
pub trait DecisionSink {
    /// Stamps `header.stamp_ns` and `published_ns` into `decision`, copies it into a loaned
    /// sample and sends it. Returns the publication time [ns], or `None` if it was not sent.
    fn publish(&mut self, decision: &mut PlanDecision) -> Option<u64>;

    /// The clock `publish` stamps with [ns] (the publication cost is measured on it).
    fn now_ns(&self) -> u64 {
        shm_types::services::monotonic_ns()
    }
}

/// What the logger gets for every decision (and for every late result).
pub struct DecisionInfo<'a> {
    /// The decision as published (for a late result: as it would have been; never sent).
    pub decision: &'a PlanDecision,
    /// The batch answered (as received; for `FallbackInvalidInput` it failed validation).
    pub batch: &'a CandidateBatch,
    /// The choice the decision was built with. `decision` carries what went out: a model choice
    /// the executor could not plan or the self-check refused goes out as a candidate-0 hold with
    /// its own reason, and the log keeps this one beside it for replay to check.
    pub built: BuiltChoice,
    /// The compute job and result, when the model ran to completion.
    pub computed: Option<(&'a PlanJob, &'a PlanResult)>,
    /// Sequence numbers of the memory frames `[M]` and history frames `[n_h]` used.
    pub memory_frame_seqs: &'a [u64],
    pub history_frame_seqs: &'a [u64],
    /// True for a result that arrived after its fallback had been published.
    pub late: bool,
    /// The task and trial the job was staged with, for a decision about a staged job (a result,
    /// or its deadline fallback); `None`: no job was staged, the current ones apply. A task or
    /// a trial can change while the job computes, so the record must not take the newest.
    pub staged: Option<StagedContext>,
    /// What the setpoint planner reported for `decision.trajectory` (kind `NOT_RECORDED` when
    /// it carries no setpoints).
    pub motion: weaver_log::MotionRecord,
}

/// A decision's reason and candidate as the planner chose them, before the executor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BuiltChoice {
    /// `DecisionReason` as `u32`.
    pub reason: u32,
    pub chosen_index: u32,
}

/// The task message and trial a job was staged with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StagedContext {
    /// `header.seq` of the `TaskEmbedding` whose embedding the job carries.
    pub task_seq: u64,
    /// The trial of the job's frames.
    pub trial_id: u64,
}

/// Receives every decision record (the MCAP logger's queue, or a test double). Must not block.
pub trait DecisionObserver {
    fn on_decision(&mut self, info: &DecisionInfo<'_>);
}

/// Context a decision was computed in, for the record.
#[derive(Clone, Copy)]
pub struct Provenance<'a> {
    pub computed: Option<(&'a PlanJob, &'a PlanResult)>,
    pub frame_seq: u64,
    pub memory_frame_seqs: &'a [u64],
    pub history_frame_seqs: &'a [u64],
    pub staged: Option<StagedContext>,
}

impl Provenance<'_> {
    /// No model result, no context.
    pub const NONE: Provenance<'static> = Provenance {
        computed: None,
        frame_seq: 0,
        memory_frame_seqs: &[],
        history_frame_seqs: &[],
        staged: None,
    };
}

/// Where and when the decisions of one planner call go: the time of the call, the publisher and
/// the recorder. Built once by each entry point ([`Planner::on_batch`], [`Planner::pump`]) and
/// handed to every step that may answer a batch.
///
/// [`Planner::on_batch`]: super::cycle::Planner::on_batch
/// [`Planner::pump`]: super::cycle::Planner::pump
pub struct DecisionContext<'a> {
    /// Monotonic time of the call [ns]: decisions are built (activation, latency) against it.
    pub now_ns: u64,
    /// Publishes each decision.
    pub sink: &'a mut dyn DecisionSink,
    /// Records each decision (and each late result).
    pub observer: &'a mut dyn DecisionObserver,
}

/// One decision to build: the batch it answers, the candidate executed and why, the state it
/// starts from and the context it was computed in.
#[derive(Clone, Copy)]
pub struct Answer<'a> {
    /// The batch answered.
    pub batch: &'a CandidateBatch,
    /// When the batch was received [ns, monotonic].
    pub received_ns: u64,
    /// Index of the executed candidate (0 for every fallback).
    pub chosen: usize,
    pub reason: DecisionReason,
    /// Raw state the trajectory starts from (`None`: nothing known about the robot yet).
    pub start_state: Option<[f32; STATE_DIM]>,
    pub provenance: Provenance<'a>,
}

impl<'a> Answer<'a> {
    /// Candidate 0 without model output (every candidate-0 fallback).
    pub fn candidate_zero(
        batch: &'a CandidateBatch,
        received_ns: u64,
        reason: DecisionReason,
        start_state: Option<[f32; STATE_DIM]>,
    ) -> Self {
        Self {
            batch,
            received_ns,
            chosen: 0,
            reason,
            start_state,
            provenance: Provenance::NONE,
        }
    }
}

/// Fixed settings stamped into decisions.
#[derive(Debug, Clone, Copy)]
pub struct DecisionStamp {
    pub model_id: [u8; 32],
    pub base_seed: u64,
    pub denoise_steps: usize,
    pub horizon_frames: usize,
    /// Shortest lead from the start of a decision's build to its trajectory's activation [ns];
    /// longer when the measured publication reserve says a publication takes longer
    /// ([`ActivationLead`]).
    pub activation_delay_ns: u64,
}
