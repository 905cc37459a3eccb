//! What `summary`, `report` and `plot` aggregate from each decision record: a few numbers
//! (~150 bytes) instead of the record (~160 KiB).
//!
//! They read with [`weaver_log::read::stream_log`], which decodes one record at a time into a
//! reused buffer: each record is digested as it is read and dropped, so an audit of a long run
//! holds its digests, never its records.

use std::path::Path;

use shm_types::limits::MAX_CANDIDATES;
use shm_types::DecisionReason;
use weaver_log::read::{stream_log, LogFile, LogReadError, ReadOptions};
use weaver_log::DecisionRecord;

/// The aggregated numbers of one decision record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecisionDigest {
    pub batch_seq: u64,
    /// Trial (episode) of the context frames, 0 = unmarked.
    pub trial_id: u64,
    /// [ns, CLOCK_MONOTONIC], as in the record.
    pub received_ns: u64,
    pub deadline_ns: u64,
    /// 0 if never published.
    pub published_ns: u64,
    pub compute_start_ns: u64,
    pub compute_end_ns: u64,
    /// `DecisionReason` as `u32`.
    pub reason: u32,
    pub chosen_index: u32,
    /// A compute result that arrived after the fallback was sent.
    pub late: bool,
    /// [`DecisionRecord::latency_ns`].
    pub latency_ns: Option<u64>,
    /// [`DecisionRecord::advantage_margin`].
    pub advantage_margin: Option<f32>,
    n_advantages: u32,
    advantages: [f32; MAX_CANDIDATES],
}

impl DecisionDigest {
    pub fn of(r: &DecisionRecord) -> Self {
        let valid = r.advantages();
        let mut advantages = [0.0; MAX_CANDIDATES];
        advantages[..valid.len()].copy_from_slice(valid);
        Self {
            batch_seq: r.batch_seq,
            trial_id: r.trial_id,
            received_ns: r.received_ns,
            deadline_ns: r.deadline_ns,
            published_ns: r.published_ns,
            compute_start_ns: r.compute_start_ns,
            compute_end_ns: r.compute_end_ns,
            reason: r.reason,
            chosen_index: r.chosen_index,
            late: r.late != 0,
            latency_ns: r.latency_ns(),
            advantage_margin: r.advantage_margin(),
            n_advantages: valid.len() as u32,
            advantages,
        }
    }

    /// The decoded reason, `None` for an unknown code.
    pub fn reason(&self) -> Option<DecisionReason> {
        DecisionReason::from_u32(self.reason)
    }

    /// Advantages of the evaluated candidates `[evaluated_candidates]`.
    pub fn advantages(&self) -> &[f32] {
        &self.advantages[..self.n_advantages as usize]
    }

    /// Sent to the arm (not a late result that was never sent).
    pub fn is_published(&self) -> bool {
        !self.late && self.published_ns != 0
    }
}

/// One log file read for aggregation: everything [`LogFile`] holds except its decision
/// records, which are digested in file order.
#[derive(Debug, Default)]
pub struct DigestedLog {
    /// `file.decisions` is empty.
    pub file: LogFile,
    pub decisions: Vec<DecisionDigest>,
}

impl DigestedLog {
    /// Reads `path`, digesting each decision record as it is decoded (frames and tasks as
    /// `options` say; aggregation needs neither).
    pub fn read(path: &Path, options: ReadOptions) -> Result<Self, LogReadError> {
        let mut decisions = Vec::new();
        let file = stream_log(path, options, &mut |r| {
            decisions.push(DecisionDigest::of(r))
        })?;
        Ok(Self { file, decisions })
    }

    /// Digests a file already read whole (its records are dropped).
    pub fn of(mut file: LogFile) -> Self {
        let decisions = file
            .decisions
            .drain(..)
            .map(|r| DecisionDigest::of(&r))
            .collect();
        Self { file, decisions }
    }

    /// All decisions of `logs`, in file order.
    pub fn all(logs: &[DigestedLog]) -> impl Iterator<Item = &DecisionDigest> {
        logs.iter().flat_map(|l| l.decisions.iter())
    }
}
