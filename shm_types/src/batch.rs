//! `CandidateBatch`: B candidate action chunks from the policy, with the deadline for the answer.

use iceoryx2::prelude::ZeroCopySend;

use crate::error::{check_count, check_finite, ValidationError};
use crate::header::{MessageHeader, MessageKind};
use crate::limits::*;
use crate::wire::{PlainData, WireMessage};

/// Candidates to imagine and score; the daemon answers with one [`crate::PlanDecision`].
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("weaver.CandidateBatch.v1")]
pub struct CandidateBatch {
    /// Kind [`MessageKind::CandidateBatch`]; `stamp_ns` = when the policy produced it [ns].
    pub header: MessageHeader,
    /// `header.seq` of the [`crate::LatentFrame`] the policy was conditioned on.
    pub frame_seq: u64,
    /// Absolute deadline for the decision [ns, CLOCK_MONOTONIC]: after receipt, and not further
    /// ahead than the daemon's `planner.max_deadline_ahead_ms`.
    pub deadline_ns: u64,
    /// Instruction the candidates were sampled for (see [`crate::TaskEmbedding`]).
    pub instruction_id: u64,
    /// Candidates in the batch, 1 ..= [`MAX_CANDIDATES`]. Candidate 0 is the fallback.
    pub n_candidates: u32,
    /// 15 Hz control steps per candidate, 1 ..= [`MAX_CHUNK_STEPS`].
    pub n_steps: u32,
    /// Commands `[MAX_CANDIDATES][MAX_CHUNK_STEPS][ACTION_DIM]`: per step 7 joint-velocity
    /// commands, normalised, in [−[`CHUNK_JOINT_COMMAND_MAX`], +[`CHUNK_JOINT_COMMAND_MAX`]]
    /// = [−1, 1] (1 ≙ 0.2 rad per step), then the gripper command in
    /// [[`CHUNK_GRIPPER_MIN`], [`CHUNK_GRIPPER_MAX`]] = [0, 1] (≥ 0.5 closes). Only
    /// `[n_candidates][n_steps]` is valid; a valid element outside its range is refused
    /// ([`ValidationError::OutOfRange`] with its flat index), never clamped.
    pub chunks: [f32; MAX_CHUNK_ELEMENTS],
}

crate::assert_layout!(CandidateBatch, size = 16_440, align = 8);
// SAFETY: only fixed-width numbers and arrays of them, no padding (layout asserted above).
unsafe impl PlainData for CandidateBatch {}
// SAFETY: as above; the layout tests check it against the C header.
unsafe impl WireMessage for CandidateBatch {}

impl CandidateBatch {
    /// Flat index of `(candidate, step, channel)` in [`Self::chunks`].
    pub const fn index(candidate: usize, step: usize, channel: usize) -> usize {
        (candidate * MAX_CHUNK_STEPS + step) * ACTION_DIM + channel
    }

    /// One control step of one candidate: `[ACTION_DIM]`.
    pub fn step(&self, candidate: usize, step: usize) -> &[f32] {
        let i = Self::index(candidate, step, 0);
        &self.chunks[i..i + ACTION_DIM]
    }

    /// Mutable control step (publisher side).
    pub fn step_mut(&mut self, candidate: usize, step: usize) -> &mut [f32] {
        let i = Self::index(candidate, step, 0);
        &mut self.chunks[i..i + ACTION_DIM]
    }

    /// Intrinsic checks: header, counts, every used command finite and inside its documented
    /// range (see [`Self::chunks`]).
    pub fn validate(&self) -> Result<(), ValidationError> {
        self.header.validate(MessageKind::CandidateBatch)?;
        check_count("n_candidates", self.n_candidates, MAX_CANDIDATES)?;
        check_count("n_steps", self.n_steps, MAX_CHUNK_STEPS)?;
        for c in 0..self.n_candidates as usize {
            let start = Self::index(c, 0, 0);
            let valid = &self.chunks[start..start + self.n_steps as usize * ACTION_DIM];
            if let Err(ValidationError::NonFinite { field, index }) = check_finite("chunks", valid)
            {
                return Err(ValidationError::NonFinite {
                    field,
                    index: start + index,
                });
            }
            for (k, v) in valid.iter().enumerate() {
                let in_range = if k % ACTION_DIM < ARM_JOINTS {
                    v.abs() <= CHUNK_JOINT_COMMAND_MAX
                } else {
                    (CHUNK_GRIPPER_MIN..=CHUNK_GRIPPER_MAX).contains(v)
                };
                if !in_range {
                    return Err(ValidationError::OutOfRange {
                        field: "chunks",
                        index: start + k,
                    });
                }
            }
        }
        Ok(())
    }

    /// Rejects a deadline that has passed at `now_ns` ([`ValidationError::DeadlineInPast`]) or
    /// lies more than `max_ahead_ns` after it ([`ValidationError::DeadlineTooFar`]).
    pub fn validate_deadline_window(
        &self,
        now_ns: u64,
        max_ahead_ns: u64,
    ) -> Result<(), ValidationError> {
        self.validate_deadline(now_ns)?;
        if self.deadline_ns - now_ns > max_ahead_ns {
            return Err(ValidationError::DeadlineTooFar {
                deadline_ns: self.deadline_ns,
                now_ns,
                max_ahead_ns,
            });
        }
        Ok(())
    }

    /// Rejects a batch whose deadline has already passed at `now_ns`.
    pub fn validate_deadline(&self, now_ns: u64) -> Result<(), ValidationError> {
        if self.deadline_ns <= now_ns {
            return Err(ValidationError::DeadlineInPast {
                deadline_ns: self.deadline_ns,
                now_ns,
            });
        }
        Ok(())
    }
}
