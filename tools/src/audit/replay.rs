//! `weaver-audit replay`: re-run the model on each decision's logged inputs and compare bit for bit.
//!
//! The read side (inputs by seq, comparison) is [`weaver_log::replay`]; the model side is a
//! [`DecisionReplayer`] the planner provides (`weaver_decision::replay`). Without the logged
//! setup or loadable weights it refuses (exit 2); it never reports agreement it did not check.

use std::path::Path;

use weaver_decision::replay::{LoggedSetup, ModelReplayer};
use weaver_log::read::LogFile;
use weaver_log::replay::{replay_logs, DecisionReplayer, InputIndex, ReplayReport};

use super::AuditError;

/// The planner's replayer (`weaver_decision::replay::ModelReplayer`) for the weights at `model`,
/// set up from the model config, norm stats and threshold the logs carry.
pub fn planner_replayer(
    model: &Path,
    files: &[LogFile],
) -> Result<Box<dyn DecisionReplayer>, AuditError> {
    let setup = LoggedSetup::from_logs(files).map_err(AuditError::ReplayUnavailable)?;
    let replayer = ModelReplayer::new(&setup, model)
        .map_err(|e| AuditError::ReplayUnavailable(format!("{}: {e}", model.display())))?;
    Ok(Box::new(replayer))
}

/// Replays `files` session by session (`weaver.log` metadata `session`; files written before it
/// was recorded form one group), each with a replayer set up from its own session's logged
/// model config, norm stats and threshold: two daemon runs in one folder may differ in them
/// (another `advantage_threshold`, `--steps`), and one setup for all would report the other
/// run's decisions as mismatches or as another model's.
pub fn replay_by_session(model: &Path, files: Vec<LogFile>) -> Result<ReplayReport, AuditError> {
    let mut sessions: Vec<(Option<String>, Vec<LogFile>)> = Vec::new();
    for file in files {
        let key = file.session().map(str::to_string);
        match sessions.iter_mut().find(|(k, _)| *k == key) {
            Some((_, group)) => group.push(file),
            None => sessions.push((key, vec![file])),
        }
    }
    let mut report = ReplayReport::default();
    for (_, group) in &sessions {
        let mut replayer = planner_replayer(model, group)?;
        let part = replay_logs(group, replayer.as_mut());
        report.checked += part.checked;
        report.skipped += part.skipped;
        report.relabelled += part.relabelled;
        report.not_replayable.extend(part.not_replayable);
        report.mismatches.extend(part.mismatches);
    }
    Ok(report)
}

/// Decisions whose inputs are all in the logs, and (batch_seq, why) for the others.
pub fn check_inputs(files: &[LogFile]) -> (u64, Vec<(u64, String)>) {
    let index = InputIndex::new(files);
    let mut ready = 0;
    let mut missing = Vec::new();
    for (file, decision, record) in index.decisions() {
        if record.evaluated_candidates == 0 {
            continue;
        }
        match index.inputs(file, decision) {
            Ok(_) => ready += 1,
            Err(why) => missing.push((record.batch_seq, why)),
        }
    }
    (ready, missing)
}

/// Human-readable replay report.
pub fn render(report: &ReplayReport) -> String {
    let mut out = format!(
        "replayed {} decisions, skipped {} without model output, {} not replayable, {} mismatches\n",
        report.checked,
        report.skipped,
        report.not_replayable.len(),
        report.mismatches.len()
    );
    if report.relabelled > 0 {
        out.push_str(&format!(
            "{} relabelled: the model's choice replayed, a hold went out instead (fallback_unplannable or fallback_compute_fault)\n",
            report.relabelled
        ));
    }
    out.push_str(
        "checked per decision: every advantage bit for bit, the model's reason and candidate; the candidate count is the record's\n",
    );
    for (seq, why) in &report.not_replayable {
        out.push_str(&format!("not replayable: batch {seq}: {why}\n"));
    }
    for m in &report.mismatches {
        out.push_str(&format!(
            "MISMATCH batch {} {}: logged {} replayed {}\n",
            m.batch_seq, m.field, m.logged, m.replayed
        ));
    }
    out
}
