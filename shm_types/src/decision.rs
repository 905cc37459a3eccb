//! `PlanDecision`: the daemon's answer to one batch, with the setpoint trajectory to execute.

use iceoryx2::prelude::ZeroCopySend;

use crate::error::{check_count, check_finite, check_finite_f64, ValidationError};
use crate::header::{MessageHeader, MessageKind};
use crate::limits::*;
use crate::wire::{PlainData, WireMessage};

/// Why the daemon chose what it chose. Stored as `u32` in [`PlanDecision::reason`].
///
/// A new value is a new version of [`PlanDecision`]'s type name: a peer built before it opens
/// the service only while the names agree, and would otherwise refuse the value at run time
/// (`shm_types/tests/type_names.rs` lists each name's reason count).
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DecisionReason {
    /// Highest advantage over all candidates at full settings.
    Best = 0,
    /// Compute did not finish by `deadline − margin − reserve` (the measured publication and
    /// wake-up reserve): candidate 0.
    FallbackDeadline = 1,
    /// The batch (or the context it refers to) failed validation: candidate 0.
    FallbackInvalidInput = 2,
    /// No usable context (unknown or too old frame, no frames yet): candidate 0. Or the newest
    /// robot state is older than the daemon's `max_robot_state_age`: **nothing is executed** (no
    /// setpoints) until robot states arrive again.
    FallbackNoContext = 3,
    /// Best advantage did not beat candidate 0's by the configured margin: candidate 0.
    FallbackLowAdvantage = 4,
    /// No task embedding of the batch's instruction: candidate 0.
    FallbackNoTask = 5,
    /// The model failed internally (numerics): candidate 0.
    FallbackModelError = 6,
    /// Highest advantage, but computed with degraded settings (fewer candidates or steps, see
    /// `evaluated_candidates` and `denoise_steps`) to fit the deadline.
    BestDegraded = 7,
    /// The model's scores (advantages) were not all finite: candidate 0, never `best`.
    FallbackNonFinite = 8,
    /// The batch's sequence number was not above the last one of its publisher, or its stamp not
    /// newer than the last accepted batch's, or older than the daemon's `max_frame_age` with its
    /// deadline still ahead (a replay or a stale resend): **nothing is executed**
    /// (the decision carries no setpoints, the plugin keeps doing what it does).
    FallbackReplayedBatch = 9,
    /// The compute thread faulted (panicked) on this batch: candidate 0, counted in
    /// `Status::compute_faults`; or the decision the daemon built failed its own trajectory
    /// validation: a hold instead, counted in `Status::decisions_self_refused`.
    FallbackComputeFault = 10,
    /// The daemon was stopping (a stop signal, or its exit after repeated compute faults) before
    /// it planned this batch, queued or computing: **nothing is executed** (no setpoints); the
    /// plugin finishes what it runs and holds. Every accepted batch is still answered once.
    FallbackShutdown = 11,
    /// The model's choice could not be planned into a trajectory (the smoother refused every
    /// attempt from the start state, or kept none of its targets): a hold from the start state
    /// instead, chosen index 0, counted in `Status::decisions_unplannable`; its actions do not
    /// enter the executed history.
    FallbackUnplannable = 12,
}

impl DecisionReason {
    /// All variants, in code order.
    ///
    /// cbindgen:ignore
    pub const ALL: [DecisionReason; REASON_COUNT] = [
        Self::Best,
        Self::FallbackDeadline,
        Self::FallbackInvalidInput,
        Self::FallbackNoContext,
        Self::FallbackLowAdvantage,
        Self::FallbackNoTask,
        Self::FallbackModelError,
        Self::BestDegraded,
        Self::FallbackNonFinite,
        Self::FallbackReplayedBatch,
        Self::FallbackComputeFault,
        Self::FallbackShutdown,
        Self::FallbackUnplannable,
    ];

    /// Decodes the wire value.
    pub fn from_u32(value: u32) -> Option<Self> {
        Self::ALL.get(value as usize).copied()
    }

    /// Stable snake-case name for logs and reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Best => "best",
            Self::FallbackDeadline => "fallback_deadline",
            Self::FallbackInvalidInput => "fallback_invalid_input",
            Self::FallbackNoContext => "fallback_no_context",
            Self::FallbackLowAdvantage => "fallback_low_advantage",
            Self::FallbackNoTask => "fallback_no_task",
            Self::FallbackModelError => "fallback_model_error",
            Self::BestDegraded => "best_degraded",
            Self::FallbackNonFinite => "fallback_non_finite",
            Self::FallbackReplayedBatch => "fallback_replayed_batch",
            Self::FallbackComputeFault => "fallback_compute_fault",
            Self::FallbackShutdown => "fallback_shutdown",
            Self::FallbackUnplannable => "fallback_unplannable",
        }
    }

    /// True for the reasons where the model's choice was executed.
    pub fn is_model_choice(self) -> bool {
        matches!(self, Self::Best | Self::BestDegraded)
    }
}

/// Dense joint-position setpoints for the control loop, sampled every `period_ns` from
/// `activation_ns`. After the last sample the plugin holds the last position.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("weaver.SetpointTrajectory.v1")]
pub struct SetpointTrajectory {
    /// Time of sample 0 [ns, CLOCK_MONOTONIC]; the plugin switches to this trajectory then.
    pub activation_ns: u64,
    /// Sample period [ns] (default 1 000 000 = 1 kHz).
    pub period_ns: u64,
    /// Valid samples, 1 ..= [`MAX_SETPOINT_SAMPLES`] (0 only in a decision that carries none).
    pub n_samples: u32,
    /// Explicit padding, zero.
    pub _pad0: u32,
    /// Positions `[MAX_SETPOINT_SAMPLES][SETPOINT_CHANNELS]`: 7 joints [rad], gripper closedness.
    pub positions: [f64; MAX_SETPOINT_ELEMENTS],
    /// Velocities `[MAX_SETPOINT_SAMPLES][SETPOINT_CHANNELS]`: [rad/s], gripper [1/s].
    pub velocities: [f64; MAX_SETPOINT_ELEMENTS],
}

crate::assert_layout!(SetpointTrajectory, size = 131_096, align = 8);
// SAFETY: only fixed-width numbers and arrays of them, `_pad0` explicit (layout asserted above).
unsafe impl PlainData for SetpointTrajectory {}

impl SetpointTrajectory {
    /// Sample `k`'s positions `[SETPOINT_CHANNELS]`.
    pub fn position(&self, k: usize) -> &[f64] {
        &self.positions[k * SETPOINT_CHANNELS..(k + 1) * SETPOINT_CHANNELS]
    }

    /// Sample `k`'s velocities `[SETPOINT_CHANNELS]`.
    pub fn velocity(&self, k: usize) -> &[f64] {
        &self.velocities[k * SETPOINT_CHANNELS..(k + 1) * SETPOINT_CHANNELS]
    }

    /// Counts, period and finiteness of the valid samples.
    pub fn validate(&self) -> Result<(), ValidationError> {
        if self.n_samples as usize > MAX_SETPOINT_SAMPLES {
            return Err(ValidationError::CountOverCapacity {
                field: "trajectory.n_samples",
                count: self.n_samples as u64,
                capacity: MAX_SETPOINT_SAMPLES as u64,
            });
        }
        if self.n_samples > 0 && self.period_ns == 0 {
            return Err(ValidationError::OutOfRange {
                field: "trajectory.period_ns",
                index: 0,
            });
        }
        let n = self.n_samples as usize * SETPOINT_CHANNELS;
        check_finite_f64("trajectory.positions", &self.positions[..n])?;
        check_finite_f64("trajectory.velocities", &self.velocities[..n])
    }
}

/// The decision for one [`crate::CandidateBatch`].
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("weaver.PlanDecision.v3")]
pub struct PlanDecision {
    /// Kind [`MessageKind::PlanDecision`]; `stamp_ns` = publication time [ns].
    pub header: MessageHeader,
    /// `header.seq` of the batch this answers.
    pub batch_seq: u64,
    /// `header.seq` of the newest frame in the context used (0 if none).
    pub frame_seq: u64,
    /// The batch's deadline [ns].
    pub deadline_ns: u64,
    /// When the I/O thread took the batch from shared memory [ns].
    pub received_ns: u64,
    /// When imagination started [ns] (0 if it never ran).
    pub compute_start_ns: u64,
    /// When imagination finished [ns] (0 if it did not finish in time).
    pub compute_end_ns: u64,
    /// When the decision was handed to iceoryx2 [ns].
    pub published_ns: u64,
    /// Seed of the sampler's noise for this decision (replay input).
    pub noise_seed: u64,
    /// Index of the chosen candidate (0 for every fallback).
    pub chosen_index: u32,
    /// [`DecisionReason`] as `u32`.
    pub reason: u32,
    /// Candidates in the batch.
    pub n_candidates: u32,
    /// Candidates actually imagined (< `n_candidates` when degraded; 0 for input fallbacks).
    pub evaluated_candidates: u32,
    /// Euler steps S actually used.
    pub denoise_steps: u32,
    /// Imagined frames h.
    pub horizon_frames: u32,
    /// SHA-256 of the weights and config that produced the decision.
    pub model_id: [u8; MODEL_ID_BYTES],
    /// Advantage per candidate `[MAX_CANDIDATES]` (valid `[evaluated_candidates]`; NaN never).
    pub advantages: [f32; MAX_CANDIDATES],
    /// The setpoints the control loop executes for this decision.
    pub trajectory: SetpointTrajectory,
}

crate::assert_layout!(PlanDecision, size = 131_304, align = 8);
// SAFETY: only fixed-width numbers and arrays of them, no padding (layout asserted above).
unsafe impl PlainData for PlanDecision {}
// SAFETY: as above; the layout tests check it against the C header.
unsafe impl WireMessage for PlanDecision {}

impl PlanDecision {
    /// The decoded reason, `None` for an unknown wire value.
    pub fn reason(&self) -> Option<DecisionReason> {
        DecisionReason::from_u32(self.reason)
    }

    /// Intrinsic checks: header, enum value, counts, index in range, finite values.
    pub fn validate(&self) -> Result<(), ValidationError> {
        self.header.validate(MessageKind::PlanDecision)?;
        if self.reason().is_none() {
            return Err(ValidationError::UnknownEnumValue {
                field: "reason",
                value: self.reason,
            });
        }
        check_count("n_candidates", self.n_candidates, MAX_CANDIDATES)?;
        if self.evaluated_candidates > self.n_candidates {
            return Err(ValidationError::CountOverCapacity {
                field: "evaluated_candidates",
                count: self.evaluated_candidates as u64,
                capacity: self.n_candidates as u64,
            });
        }
        if self.chosen_index >= self.n_candidates {
            return Err(ValidationError::OutOfRange {
                field: "chosen_index",
                index: 0,
            });
        }
        check_finite(
            "advantages",
            &self.advantages[..self.evaluated_candidates as usize],
        )?;
        self.trajectory.validate()
    }
}
