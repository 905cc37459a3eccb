//! The read side of decision replay: find each logged decision's inputs, hand them to a
//! [`DecisionReplayer`] (the planner's model, provided by `weaver_decision::replay`), and compare
//! what it computes with what was logged, bit for bit.
//!
//! Which decisions are replayed: every record with `evaluated_candidates > 0` (the model ran,
//! published or late). Fallbacks that never computed (invalid input, no context, no task) have
//! nothing to verify and are counted as skipped.

use std::collections::BTreeMap;

use shm_types::limits::{MAX_CANDIDATES, MODEL_ID_BYTES};
use shm_types::{LatentFrame, TaskEmbedding};

use super::read::LogFile;
use super::record::DecisionRecord;

/// One decision's inputs, as the daemon had them.
pub struct ReplayInputs<'a> {
    /// The logged record: candidate wm actions, history actions, seed, sampler settings
    /// (`denoise_steps`, `stagger_width`, `schedule`, `horizon_frames`, `discount`), counts.
    pub record: &'a DecisionRecord,
    /// Memory frames `[n_memory]`, oldest first (by `record.memory_frame_seqs`).
    pub memory_frames: Vec<&'a LatentFrame>,
    /// History frames `[n_history]`, oldest first (by `record.history_frame_seqs`).
    pub history_frames: Vec<&'a LatentFrame>,
    /// The task embedding of `record.task_seq`.
    pub task: &'a TaskEmbedding,
}

/// What the replayer computed for one decision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayOutcome {
    /// `DecisionReason` as `u32` the planner's selection rule gives for these scores.
    pub reason: u32,
    pub chosen_index: u32,
    pub evaluated_candidates: u32,
    /// `[evaluated_candidates]` valid.
    pub advantages: [f32; MAX_CANDIDATES],
}

/// Re-runs the world model and the selection rule on logged inputs. Implemented by the planner
/// (`weaver_decision::replay`), with the weights the audit tool was pointed at.
pub trait DecisionReplayer {
    /// SHA-256 identity of the loaded weights and config; records of another model are reported
    /// as not replayable instead of as mismatches.
    fn model_id(&self) -> [u8; MODEL_ID_BYTES];

    /// Imagines and scores the record's candidates with its settings and seed.
    fn replay(&mut self, inputs: &ReplayInputs<'_>) -> Result<ReplayOutcome, String>;
}

/// A replayed value that differs from the logged one.
#[derive(Debug, Clone, PartialEq)]
pub struct Mismatch {
    pub batch_seq: u64,
    /// `chosen_index`, `reason`, `evaluated_candidates` or `advantages[i]`.
    pub field: String,
    pub logged: String,
    pub replayed: String,
}

/// Result of replaying a set of logs.
#[derive(Debug, Default)]
pub struct ReplayReport {
    /// Decisions replayed and compared.
    pub checked: u64,
    /// Decisions without model output (input fallbacks).
    pub skipped: u64,
    /// (batch_seq, why) for decisions that could not be replayed: missing frames or task,
    /// another model, or a replayer error.
    pub not_replayable: Vec<(u64, String)>,
    pub mismatches: Vec<Mismatch>,
}

impl ReplayReport {
    /// True only if every replayable decision was checked and agreed, and none was unreplayable.
    pub fn all_agree(&self) -> bool {
        self.mismatches.is_empty() && self.not_replayable.is_empty()
    }
}

/// Frames and tasks of several files (one session, e.g. rotated files), indexed by seq.
pub struct InputIndex<'a> {
    frames: BTreeMap<u64, &'a LatentFrame>,
    tasks: BTreeMap<u64, &'a TaskEmbedding>,
}

impl<'a> InputIndex<'a> {
    /// Indexes the frames and tasks of `files` (read with frames and tasks kept).
    pub fn new(files: &'a [LogFile]) -> Self {
        let mut frames = BTreeMap::new();
        let mut tasks = BTreeMap::new();
        for file in files {
            for (seq, frame) in &file.frames {
                frames.insert(*seq, &**frame);
            }
            for task in &file.tasks {
                tasks.insert(task.header.seq, &**task);
            }
        }
        Self { frames, tasks }
    }

    /// Collects `record`'s inputs, or says which one is missing.
    pub fn inputs(&self, record: &'a DecisionRecord) -> Result<ReplayInputs<'a>, String> {
        let frame = |seq: &u64| {
            self.frames.get(seq).copied().ok_or_else(|| {
                format!("frame {seq} not in the log (bulk channel /camera/latents off, or an earlier file missing)")
            })
        };
        let memory_frames = record
            .memory_frame_seqs()
            .iter()
            .map(frame)
            .collect::<Result<_, _>>()?;
        let history_frames = record
            .history_frame_seqs()
            .iter()
            .map(frame)
            .collect::<Result<_, _>>()?;
        let task = self
            .tasks
            .get(&record.task_seq)
            .copied()
            .ok_or_else(|| format!("task embedding seq {} not in the log", record.task_seq))?;
        Ok(ReplayInputs {
            record,
            memory_frames,
            history_frames,
            task,
        })
    }
}

/// Bit-exact comparison of a replay with its record.
pub fn compare(record: &DecisionRecord, outcome: &ReplayOutcome) -> Vec<Mismatch> {
    let mut out = Vec::new();
    let mut push = |field: String, logged: String, replayed: String| {
        out.push(Mismatch {
            batch_seq: record.batch_seq,
            field,
            logged,
            replayed,
        })
    };
    if outcome.chosen_index != record.chosen_index {
        push(
            "chosen_index".into(),
            record.chosen_index.to_string(),
            outcome.chosen_index.to_string(),
        );
    }
    if outcome.reason != record.reason {
        push(
            "reason".into(),
            record.reason.to_string(),
            outcome.reason.to_string(),
        );
    }
    if outcome.evaluated_candidates != record.evaluated_candidates {
        push(
            "evaluated_candidates".into(),
            record.evaluated_candidates.to_string(),
            outcome.evaluated_candidates.to_string(),
        );
    }
    let n = (record
        .evaluated_candidates
        .max(outcome.evaluated_candidates) as usize)
        .min(MAX_CANDIDATES);
    for i in 0..n {
        let (a, b) = (record.advantages[i], outcome.advantages[i]);
        if a.to_bits() != b.to_bits() {
            push(
                format!("advantages[{i}]"),
                format!("{a:e} ({:#010x})", a.to_bits()),
                format!("{b:e} ({:#010x})", b.to_bits()),
            );
        }
    }
    out
}

/// Replays every decision of `files` with `replayer`.
pub fn replay_logs(files: &[LogFile], replayer: &mut dyn DecisionReplayer) -> ReplayReport {
    let index = InputIndex::new(files);
    let model = replayer.model_id();
    let mut report = ReplayReport::default();
    for record in files.iter().flat_map(|f| f.decisions.iter()) {
        if record.evaluated_candidates == 0 {
            report.skipped += 1;
            continue;
        }
        if record.model_id != model {
            report.not_replayable.push((
                record.batch_seq,
                "decision made by another model (model_id differs)".into(),
            ));
            continue;
        }
        let inputs = match index.inputs(record) {
            Ok(inputs) => inputs,
            Err(why) => {
                report.not_replayable.push((record.batch_seq, why));
                continue;
            }
        };
        match replayer.replay(&inputs) {
            Ok(outcome) => {
                report.checked += 1;
                report.mismatches.extend(compare(record, &outcome));
            }
            Err(why) => report
                .not_replayable
                .push((record.batch_seq, format!("replayer failed: {why}"))),
        }
    }
    report
}
