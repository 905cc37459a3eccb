//! `weaver-audit replay`: re-run the model on each decision's logged inputs and compare bit for bit.
//!
//! The read side (inputs by seq, comparison) is [`weaver_log::replay`]; the model side is a
//! [`DecisionReplayer`] the planner provides (`weaver_decision::replay`). Without the logged
//! setup or loadable weights it refuses (exit 2); it never reports agreement it did not check:
//! decisions the logs know of without a record, or counted lost by the logger, are not
//! replayable (exit 1), as is a replay of logs with decisions that verified none, and the report
//! says whether the fed actions were derived from the chunks (with the action adapter) or taken
//! as logged.

use std::path::Path;

use weaver_decision::replay::{load_adapter, LoggedSetup, ModelReplayer};
use weaver_log::read::LogFile;
use weaver_log::replay::{
    replay_decisions, DecisionReplayer, InputIndex, LoggerLosses, ReplayReport,
};

use super::AuditError;

/// The planner's replayer (`weaver_decision::replay::ModelReplayer`) for the weights at `model`,
/// set up from the model config, norm stats and threshold the logs carry. With the action
/// adapter's weights (`adapter`, else the file the logs name if it is on this machine) it also
/// derives every decision's fed actions from its chunks and compares them; an `adapter` that
/// does not load makes replay unavailable.
pub fn planner_replayer(
    model: &Path,
    adapter: Option<&Path>,
    files: &[LogFile],
) -> Result<Box<dyn DecisionReplayer>, AuditError> {
    let setup = LoggedSetup::from_logs(files).map_err(AuditError::ReplayUnavailable)?;
    let mut replayer = ModelReplayer::new(&setup, model)
        .map_err(|e| AuditError::ReplayUnavailable(format!("{}: {e}", model.display())))?;
    let logged = setup.adapter_weights.as_deref().filter(|p| p.is_file());
    if let Some(weights) = adapter.or(logged) {
        let adapter = load_adapter(weights, &setup.norm_stats_json).map_err(|e| {
            AuditError::ReplayUnavailable(format!("action adapter {}: {e}", weights.display()))
        })?;
        replayer = replayer.with_adapter(adapter);
    }
    Ok(Box::new(replayer))
}

/// What a replay of several files found.
#[derive(Debug, Default)]
pub struct FilesReplay {
    pub report: ReplayReport,
    /// Decisions whose inputs are all in their file.
    pub ready: u64,
    /// (batch_seq, why) of those whose inputs are not.
    pub missing: Vec<(u64, String)>,
    /// Why replay stopped: no replayer for a session (its logged setup or the weights could not
    /// be loaded). The counts cover the files up to and including that session's first.
    pub unavailable: Option<AuditError>,
}

/// Replays the logs at `paths` one file at a time: each file holds its decisions' inputs (the
/// logger starts every rotated file with the frame window and the task), so only one file's
/// frames and records are in memory, not a day of them. Each session (`weaver.log` metadata
/// `session`; files written before it was recorded form one) replays with a replayer set up by
/// `replayer_for` from its own first file's logged model config, norm stats and threshold: two
/// daemon runs in one folder may differ in them (another `advantage_threshold`, `--steps`), and
/// one setup for all would report the other run's decisions as mismatches or another model's.
pub fn replay_files(
    paths: &[std::path::PathBuf],
    options: weaver_log::read::ReadOptions,
    mut replayer_for: impl FnMut(&LogFile) -> Result<Box<dyn DecisionReplayer>, AuditError>,
) -> Result<FilesReplay, AuditError> {
    let files = super::expand(paths)?;
    let mut progress = crate::progress::Progress::new("weaver-audit", "files", files.len() as u64);
    let mut out = FilesReplay::default();
    let mut losses = LoggerLosses::default();
    let mut current: Option<(Option<String>, Box<dyn DecisionReplayer>)> = None;
    for path in &files {
        let name = path
            .file_name()
            .map_or(String::new(), |n| n.to_string_lossy().into_owned());
        progress.start(&name);
        let file =
            weaver_log::read::read_log(path, options).map_err(|source| AuditError::Read {
                path: path.clone(),
                source,
            })?;
        let logs = std::slice::from_ref(&file);
        losses.add(&file);
        let (ready, missing) = check_inputs(logs);
        out.ready += ready;
        out.missing.extend(missing);
        let session = file.session().map(str::to_string);
        let replayer = match &mut current {
            Some((s, r)) if *s == session => r,
            _ => match replayer_for(&file) {
                Ok(r) => &mut current.insert((session, r)).1,
                Err(e) => {
                    out.unavailable = Some(e);
                    break;
                }
            },
        };
        out.report.absorb(replay_decisions(logs, replayer.as_mut()));
        progress.step(&name);
    }
    progress.finish();
    out.report.unrecorded.extend(losses.unrecorded());
    Ok(out)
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
    let unrecorded: u64 = report.unrecorded.iter().map(|u| u.decisions).sum();
    let mut out = format!(
        "replayed {} decisions, skipped {} without model output, {} not replayable, {} mismatches\n",
        report.checked,
        report.skipped,
        report.not_replayable.len() as u64 + unrecorded,
        report.mismatches.len()
    );
    if report.nothing_verified() {
        out.push_str(&format!(
            "NOTHING VERIFIED: the logs hold {} decisions and none of them was replayed\n",
            report.logged
        ));
    }
    if report.relabelled > 0 {
        out.push_str(&format!(
            "{} relabelled: the model's choice replayed, a hold went out instead (fallback_unplannable or fallback_compute_fault)\n",
            report.relabelled
        ));
    }
    out.push_str(
        "checked per decision: every advantage bit for bit, the model's reason and candidate; the candidate count is the record's\n",
    );
    if report.actions_checked > 0 {
        out.push_str(&format!(
            "fed world-model actions derived from the logged chunks (action adapter) and compared bit for bit: {} decisions\n",
            report.actions_checked
        ));
    }
    if report.actions_unchecked > 0 {
        out.push_str(&format!(
            "fed world-model actions taken as logged, not checked against the chunks: {} decisions (no action adapter: pass --adapter WEIGHTS)\n",
            report.actions_unchecked
        ));
    }
    for (seq, why) in &report.not_replayable {
        out.push_str(&format!("not replayable: batch {seq}: {why}\n"));
    }
    for u in &report.unrecorded {
        out.push_str(&format!(
            "not replayable: {} decisions of {} have no record: {}\n",
            u.decisions, u.source, u.why
        ));
    }
    for m in &report.mismatches {
        out.push_str(&format!(
            "MISMATCH batch {} {}: logged {} replayed {}\n",
            m.batch_seq, m.field, m.logged, m.replayed
        ));
    }
    out
}
