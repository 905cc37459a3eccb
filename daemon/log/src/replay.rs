//! The read side of decision replay: find each logged decision's inputs, hand them to a
//! [`DecisionReplayer`] (the planner's model, provided by `weaver_decision::replay`), and compare
//! what it computes with what was logged, bit for bit.
//!
//! Which decisions are replayed: every record with `evaluated_candidates > 0` (the model ran,
//! published or late). Fallbacks that never computed (invalid input, no context, no task) have
//! nothing to verify and are counted as skipped.
//!
//! A decision the log knows of but holds no record of cannot be replayed, and says so: a
//! `/planner/decision` summary without its `/planner/decision_record`, and the decisions the
//! logger's own counters (`/log/stats`) say it dropped (queue full) or lost (I/O). A replay that
//! verified nothing while the logs hold decisions does not agree either.

use std::collections::BTreeMap;

use shm_types::limits::{MAX_CANDIDATES, MAX_STAMP_AHEAD_NS, MODEL_ID_BYTES};
use shm_types::{LatentFrame, TaskEmbedding};

use super::read::{LogFile, Logged};
use super::record::DecisionRecord;
use super::schema::TOPIC_DECISION;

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

    /// Derives the world-model actions the record says were fed (`wm_actions`) from what they
    /// were made of: its candidate chunks, through the planner's action adapter, from the start
    /// state of its newest history frame. Without it [`Self::replay`] takes `wm_actions` as
    /// logged, and a record whose chunks do not match them replays as agreeing. The default (a
    /// replayer without an adapter) checks nothing and says so.
    fn check_actions(&mut self, _inputs: &ReplayInputs<'_>) -> Result<ActionsCheck, String> {
        Ok(ActionsCheck::NotChecked)
    }
}

/// What [`DecisionReplayer::check_actions`] found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ActionsCheck {
    /// The replayer cannot derive the actions (no action adapter).
    NotChecked,
    /// Every fed action value equals the derived one, bit for bit.
    Agree,
    /// `count` values differ; the first at `wm_actions[candidate][frame][dim]`.
    Differ {
        candidate: usize,
        frame: usize,
        dim: usize,
        logged: f32,
        derived: f32,
        count: usize,
    },
}

/// A replayed value that differs from the logged one.
#[derive(Debug, Clone, PartialEq)]
pub struct Mismatch {
    pub batch_seq: u64,
    /// `model_chosen_index`, `model_reason`, `reason` (a relabel the outbox never makes),
    /// `advantages[i]` or `wm_actions[c][f][k]` (a fed action its chunks do not give).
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
    /// another model, a replayer error, chunks the adapter refuses, or a summary without its
    /// record.
    pub not_replayable: Vec<(u64, String)>,
    pub mismatches: Vec<Mismatch>,
    /// Checked decisions whose model choice went out as a hold ([`Relabel::Hold`]): their
    /// scores and the model's choice are compared, the hold is what the executor made of it.
    pub relabelled: u64,
    /// Decisions the logs hold a record or a summary of.
    pub logged: u64,
    /// Decisions the logs count but hold no record of, without a `batch_seq` to name them by.
    pub unrecorded: Vec<Unrecorded>,
    /// Checked decisions whose fed actions were derived from their chunks and compared
    /// ([`DecisionReplayer::check_actions`]), and those whose were taken as logged.
    pub actions_checked: u64,
    pub actions_unchecked: u64,
}

/// Decisions the logs count but hold no record of.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Unrecorded {
    /// The session (`weaver.log` metadata `session`) or file they belong to.
    pub source: String,
    pub decisions: u64,
    pub why: String,
}

impl ReplayReport {
    /// True only if every replayable decision was checked and agreed, none was unreplayable or
    /// missing, and something was verified if the logs hold decisions at all.
    pub fn all_agree(&self) -> bool {
        self.mismatches.is_empty()
            && self.not_replayable.is_empty()
            && self.unrecorded.is_empty()
            && !self.nothing_verified()
    }

    /// The logs hold decisions, and none was replayed: an agreement of nothing.
    pub fn nothing_verified(&self) -> bool {
        self.checked == 0 && self.logged > 0
    }

    /// Adds `other`'s counts and findings to this report.
    pub fn absorb(&mut self, other: ReplayReport) {
        self.checked += other.checked;
        self.skipped += other.skipped;
        self.relabelled += other.relabelled;
        self.logged += other.logged;
        self.actions_checked += other.actions_checked;
        self.actions_unchecked += other.actions_unchecked;
        self.not_replayable.extend(other.not_replayable);
        self.mismatches.extend(other.mismatches);
        self.unrecorded.extend(other.unrecorded);
    }
}

/// The decisions the logger's counters (`/log/stats`) say it dropped (queue full) or lost (I/O
/// failures), per session: they have no record to replay. The counters are cumulative over a
/// session and repeated in each of its files, so the highest over the files seen counts.
#[derive(Debug, Default)]
pub struct LoggerLosses {
    /// Session (or file, without one) → (dropped, lost) decisions.
    by_session: BTreeMap<String, (u64, u64)>,
}

impl LoggerLosses {
    /// Takes `file`'s last `/log/stats` into account.
    pub fn add(&mut self, file: &LogFile) {
        let Some(stats) = file.last_log_stats.as_ref() else {
            return;
        };
        let count = |key: &str| stats[key]["decisions"].as_u64().unwrap_or(0);
        let source = match (file.session(), &file.path) {
            (Some(s), _) => format!("session {s}"),
            (None, Some(p)) => p.display().to_string(),
            (None, None) => "a file without a session".into(),
        };
        let seen = self.by_session.entry(source).or_default();
        seen.0 = seen.0.max(count("dropped"));
        seen.1 = seen.1.max(count("lost"));
    }

    /// One [`Unrecorded`] per session that lost decisions.
    pub fn unrecorded(&self) -> Vec<Unrecorded> {
        let mut out = Vec::new();
        for (source, &(dropped, lost)) in &self.by_session {
            if dropped > 0 {
                out.push(Unrecorded {
                    source: source.clone(),
                    decisions: dropped,
                    why: "dropped by the logger (its queue was full, /log/stats dropped.decisions)"
                        .into(),
                });
            }
            if lost > 0 {
                out.push(Unrecorded {
                    source: source.clone(),
                    decisions: lost,
                    why: "lost by the logger to I/O failures (/log/stats lost.decisions; an \
                          abandoned file's recovered copy may hold some)"
                        .into(),
                });
            }
        }
        out
    }
}

/// The decisions of `file` with a `/planner/decision` summary but no `/planner/decision_record`
/// (matched by `batch_seq`, which may repeat after a publisher restart).
fn summaries_without_records(file: &LogFile, report: &mut ReplayReport) {
    let mut recorded: BTreeMap<u64, usize> = BTreeMap::new();
    for r in &file.decisions {
        *recorded.entry(r.batch_seq).or_default() += 1;
    }
    let mut named = 0;
    for &seq in &file.decision_summary_seqs {
        match recorded.get_mut(&seq) {
            Some(n) if *n > 0 => *n -= 1,
            _ => {
                named += 1;
                report.not_replayable.push((
                    seq,
                    "the log has its /planner/decision summary but not its \
                     /planner/decision_record"
                        .into(),
                ));
            }
        }
    }
    let (summaries, records) = (file.count(TOPIC_DECISION), file.decisions.len() as u64);
    let unmatched = summaries.saturating_sub(records).saturating_sub(named);
    if unmatched > 0 {
        report.unrecorded.push(Unrecorded {
            source: file
                .path
                .as_ref()
                .map_or_else(|| "a file".into(), |p| p.display().to_string()),
            decisions: unmatched,
            why: "/planner/decision summaries without a readable batch_seq or a record".into(),
        });
    }
    report.logged += records.max(summaries);
}

/// Where a message sits in its session's log: (the file's rotation index, decision records
/// before it in that file). A decision at `(file, i)` comes after every message at `≤ (file, i)`.
type Place = (u32, usize);

/// One logged frame or task, with what identifies it beyond its (repeating) seq.
struct Entry<'a, T> {
    place: Place,
    /// `header.stamp_ns` [ns, CLOCK_MONOTONIC of the session's machine].
    stamp_ns: u64,
    record: &'a T,
}

/// Frame or task messages by (session, seq), each list in log order.
type ByKey<'a, T> = BTreeMap<(usize, u64), Vec<Entry<'a, T>>>;

/// Adds one file's logged `records` of `session` (its rotation index `rotation`) to `map`, keyed
/// by (session, seq), each with its place in the log and its stamp.
fn index_logged<'a, T>(
    map: &mut ByKey<'a, T>,
    session: usize,
    rotation: u32,
    records: &'a [Logged<T>],
    header: impl Fn(&T) -> &shm_types::header::MessageHeader,
) {
    for r in records {
        let h = header(&r.record);
        map.entry((session, h.seq)).or_default().push(Entry {
            place: (rotation, r.decisions_before),
            stamp_ns: h.stamp_ns,
            record: &*r.record,
        });
    }
}

/// Frames and tasks of several files, indexed so that each decision finds the records it used.
///
/// A seq does not identify a record: a restarted publisher (camera encoder, policy) counts from 1
/// again, and another daemon run's files repeat the same seqs. A decision's input is the record
/// with its seq, from the *same session* (`weaver.log` metadata `session`), stamped no later than
/// the decision's compute start (plus the stamp skew the daemon tolerates) and logged *last
/// before* the decision; if none was logged before it (the logger drains frames before
/// decisions, but a frame that arrives mid-pass can trail), the first such record logged after.
pub struct InputIndex<'a> {
    files: &'a [LogFile],
    /// Per file of `files`: (session key, rotation index).
    file_keys: Vec<(usize, u32)>,
    frames: ByKey<'a, LatentFrame>,
    tasks: ByKey<'a, TaskEmbedding>,
}

impl<'a> InputIndex<'a> {
    /// Indexes the frames and tasks of `files` (read with frames and tasks kept), which may mix
    /// sessions and come in any order.
    pub fn new(files: &'a [LogFile]) -> Self {
        let mut sessions: BTreeMap<&str, usize> = BTreeMap::new();
        let mut file_keys = Vec::with_capacity(files.len());
        for file in files {
            let next = sessions.len() + file_keys.len();
            let key = match file.session() {
                Some(s) => *sessions.entry(s).or_insert(next),
                // No session recorded: the file is a session of its own.
                None => next,
            };
            file_keys.push((key, file.file_index().unwrap_or(0)));
        }
        let mut frames: ByKey<'a, LatentFrame> = BTreeMap::new();
        let mut tasks: ByKey<'a, TaskEmbedding> = BTreeMap::new();
        for (file, &(session, rotation)) in files.iter().zip(&file_keys) {
            index_logged(&mut frames, session, rotation, &file.frames, |f| &f.header);
            index_logged(&mut tasks, session, rotation, &file.tasks, |t| &t.header);
        }
        // Files may come in any order; a stable sort keeps a file's own order among equal places.
        for list in frames.values_mut() {
            list.sort_by_key(|e| e.place);
        }
        for list in tasks.values_mut() {
            list.sort_by_key(|e| e.place);
        }
        Self {
            files,
            file_keys,
            frames,
            tasks,
        }
    }

    /// The record with `seq` that the decision at `at` used (rule in the type's doc).
    fn find<T>(
        map: &ByKey<'a, T>,
        session: usize,
        seq: u64,
        at: Place,
        latest_stamp_ns: u64,
    ) -> Option<&'a T> {
        let list = map.get(&(session, seq))?;
        let split = list.partition_point(|e| e.place <= at);
        let fits = |e: &&Entry<'a, T>| e.stamp_ns <= latest_stamp_ns;
        list[..split]
            .iter()
            .rev()
            .find(fits)
            .or_else(|| list[split..].iter().find(fits))
            .map(|e| e.record)
    }

    /// Collects the inputs of decision `decision` of file `file` (indices into the `files` the
    /// index was built from and that file's `decisions`), or says which one is missing.
    ///
    /// # Panics
    /// If either index is out of range (a caller bug, not bad input).
    pub fn inputs(&self, file: usize, decision: usize) -> Result<ReplayInputs<'a>, String> {
        let record: &'a DecisionRecord = &self.files[file].decisions[decision];
        let (session, rotation) = self.file_keys[file];
        let at = (rotation, decision);
        // The context was built before compute started; a publisher's stamp may run ahead of
        // the daemon's clock by as much as the daemon accepts.
        let started = [record.compute_start_ns, record.received_ns]
            .into_iter()
            .find(|&t| t != 0)
            .unwrap_or(u64::MAX);
        let latest_stamp_ns = started.saturating_add(MAX_STAMP_AHEAD_NS);
        let frame = |seq: &u64| {
            Self::find(&self.frames, session, *seq, at, latest_stamp_ns).ok_or_else(|| {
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
        let task = Self::find(&self.tasks, session, record.task_seq, at, latest_stamp_ns)
            .ok_or_else(|| format!("task embedding seq {} not in the log", record.task_seq))?;
        Ok(ReplayInputs {
            record,
            memory_frames,
            history_frames,
            task,
        })
    }

    /// Every decision of the indexed files as (file, decision) indices for [`Self::inputs`],
    /// with its record, in file order.
    pub fn decisions(&self) -> impl Iterator<Item = (usize, usize, &'a DecisionRecord)> + 'a {
        self.files.iter().enumerate().flat_map(|(f, file)| {
            file.decisions
                .iter()
                .enumerate()
                .map(move |(d, r)| (f, d, &**r))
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
    // The model's choice, as the selection rule made it from these scores.
    if outcome.chosen_index != record.model_chosen_index {
        push(
            "model_chosen_index".into(),
            record.model_chosen_index.to_string(),
            outcome.chosen_index.to_string(),
        );
    }
    if outcome.reason != record.model_reason {
        push(
            "model_reason".into(),
            record.model_reason.to_string(),
            outcome.reason.to_string(),
        );
    }
    // What went out: that choice, or the candidate-0 hold the outbox puts in place of a model
    // choice it cannot execute, and nothing else.
    match relabel(record) {
        Relabel::None | Relabel::Hold => {}
        Relabel::Impossible => push(
            "reason".into(),
            format!("{} (candidate {})", record.reason, record.chosen_index),
            format!(
                "{} (candidate {}) or a hold",
                record.model_reason, record.model_chosen_index
            ),
        ),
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

/// How what went out relates to the choice the decision was built with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Relabel {
    /// Sent as built.
    None,
    /// A model choice replaced by the candidate-0 hold: the smoother could not plan it
    /// (`fallback_unplannable`) or its trajectory failed the self-check
    /// (`fallback_compute_fault`).
    Hold,
    /// A difference the outbox never makes.
    Impossible,
}

/// How `record`'s published reason and candidate relate to its built ones.
pub fn relabel(record: &DecisionRecord) -> Relabel {
    use shm_types::DecisionReason as R;
    if record.reason == record.model_reason && record.chosen_index == record.model_chosen_index {
        return Relabel::None;
    }
    let built_a_model_choice = R::from_u32(record.model_reason).is_some_and(R::is_model_choice);
    let hold = [
        R::FallbackUnplannable as u32,
        R::FallbackComputeFault as u32,
    ];
    if built_a_model_choice && hold.contains(&record.reason) && record.chosen_index == 0 {
        Relabel::Hold
    } else {
        Relabel::Impossible
    }
}

/// Replays every decision of `files` with `replayer`, and reports those the logs count but hold
/// no record of (see the module doc).
pub fn replay_logs(files: &[LogFile], replayer: &mut dyn DecisionReplayer) -> ReplayReport {
    let mut report = replay_decisions(files, replayer);
    let mut losses = LoggerLosses::default();
    files.iter().for_each(|f| losses.add(f));
    report.unrecorded.extend(losses.unrecorded());
    report
}

/// [`replay_logs`] without the logger's loss counters, for a caller that sees a session's files
/// one at a time and sums those itself ([`LoggerLosses`]).
pub fn replay_decisions(files: &[LogFile], replayer: &mut dyn DecisionReplayer) -> ReplayReport {
    let index = InputIndex::new(files);
    let model = replayer.model_id();
    let mut report = ReplayReport::default();
    for file in files {
        summaries_without_records(file, &mut report);
    }
    for (file, decision, record) in index.decisions() {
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
        let inputs = match index.inputs(file, decision) {
            Ok(inputs) => inputs,
            Err(why) => {
                report.not_replayable.push((record.batch_seq, why));
                continue;
            }
        };
        match replayer.replay(&inputs) {
            Ok(outcome) => {
                report.checked += 1;
                if relabel(record) == Relabel::Hold {
                    report.relabelled += 1;
                }
                report.mismatches.extend(compare(record, &outcome));
            }
            Err(why) => {
                report
                    .not_replayable
                    .push((record.batch_seq, format!("replayer failed: {why}")));
                continue;
            }
        }
        match replayer.check_actions(&inputs) {
            Ok(ActionsCheck::NotChecked) => report.actions_unchecked += 1,
            Ok(ActionsCheck::Agree) => report.actions_checked += 1,
            Ok(ActionsCheck::Differ {
                candidate,
                frame,
                dim,
                logged,
                derived,
                count,
            }) => {
                report.actions_checked += 1;
                report.mismatches.push(Mismatch {
                    batch_seq: record.batch_seq,
                    field: format!("wm_actions[{candidate}][{frame}][{dim}]"),
                    logged: format!("{logged:e} ({:#010x})", logged.to_bits()),
                    replayed: format!(
                        "{derived:e} ({:#010x}) from the logged chunks; {count} values differ",
                        derived.to_bits()
                    ),
                });
            }
            Err(why) => report.not_replayable.push((
                record.batch_seq,
                format!("its chunks do not convert to world-model actions: {why}"),
            )),
        }
    }
    report
}
