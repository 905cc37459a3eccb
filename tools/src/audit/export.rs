//! `weaver-audit decisions`: one row per decision record, as CSV or JSON lines.

use std::io::Write;
use std::path::PathBuf;

use shm_types::DecisionReason;
use weaver_log::read::{stream_log, ReadOptions};
use weaver_log::record::{motion_kind, schedule};
use weaver_log::DecisionRecord;

use super::AuditError;

/// Output format of the export.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Csv,
    Jsonl,
}

const CSV_HEADER: &str = "file_index,batch_seq,frame_seq,reason,chosen_index,late,n_candidates,evaluated_candidates,\
deadline_ns,received_ns,compute_start_ns,compute_end_ns,published_ns,latency_ms,slack_ms,chosen_advantage,\
advantage_margin,denoise_steps,horizon_frames,stagger_width,schedule,noise_seed,motion,targets_used,\
targets_dropped,braked,activation_pushed_ms,advantages";

fn opt<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or(String::new(), |v| v.to_string())
}

fn row(file_index: usize, r: &DecisionRecord) -> serde_json::Value {
    serde_json::json!({
        "file_index": file_index,
        "batch_seq": r.batch_seq,
        "frame_seq": r.frame_seq,
        "reason": r.reason().map_or("unknown", DecisionReason::name),
        "chosen_index": r.chosen_index,
        "late": r.late != 0,
        "n_candidates": r.n_candidates,
        "evaluated_candidates": r.evaluated_candidates,
        "deadline_ns": r.deadline_ns,
        "received_ns": r.received_ns,
        "compute_start_ns": r.compute_start_ns,
        "compute_end_ns": r.compute_end_ns,
        "published_ns": r.published_ns,
        "latency_ms": r.latency_ns().map(|ns| ns as f64 * 1e-6),
        "slack_ms": r.slack_ns().map(|ns| ns as f64 * 1e-6),
        "chosen_advantage": r.advantages().get(r.chosen_index as usize),
        "advantage_margin": r.advantage_margin(),
        "denoise_steps": r.denoise_steps,
        "horizon_frames": r.horizon_frames,
        "stagger_width": r.stagger_width,
        "schedule": schedule::name(r.schedule),
        "noise_seed": r.noise_seed,
        "motion": motion_kind::name(r.motion.kind),
        "targets_used": r.motion.targets_used,
        "targets_dropped": r.motion.targets_dropped,
        "braked": r.motion.braked != 0,
        "activation_pushed_ms": r.motion.activation_pushed_ns as f64 * 1e-6,
        "advantages": r.advantages(),
    })
}

/// Writes every decision of the logs at `paths` (directories expanded) to `out`, each row as
/// its record is decoded: memory holds one record, however long the logs are. `out_name` names
/// the output in an I/O error.
pub fn write_decisions(
    paths: &[PathBuf],
    options: ReadOptions,
    format: Format,
    out: &mut dyn Write,
    out_name: &std::path::Path,
) -> Result<(), AuditError> {
    let io = |source| AuditError::Io {
        path: out_name.to_path_buf(),
        source,
    };
    if format == Format::Csv {
        writeln!(out, "{CSV_HEADER}").map_err(io)?;
    }
    let mut written = Ok(());
    let mut file_index = 0;
    super::load_with(paths, |path| {
        let read = stream_log(path, options, &mut |r| {
            if written.is_ok() {
                written = write_row(file_index, r, format, out);
            }
        });
        if let Ok(file) = &read {
            super::warn_if_torn(path, file.tail_error.as_deref());
        }
        file_index += 1;
        read
    })?;
    written.map_err(io)
}

fn write_row(
    i: usize,
    r: &DecisionRecord,
    format: Format,
    out: &mut dyn Write,
) -> std::io::Result<()> {
    match format {
        Format::Jsonl => writeln!(out, "{}", row(i, r)),
        Format::Csv => {
            let advantages: Vec<String> = r.advantages().iter().map(|a| a.to_string()).collect();
            writeln!(
                out,
                "{i},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                r.batch_seq,
                r.frame_seq,
                r.reason().map_or("unknown", DecisionReason::name),
                r.chosen_index,
                r.late,
                r.n_candidates,
                r.evaluated_candidates,
                r.deadline_ns,
                r.received_ns,
                r.compute_start_ns,
                r.compute_end_ns,
                r.published_ns,
                opt(r.latency_ns().map(|ns| ns as f64 * 1e-6)),
                opt(r.slack_ns().map(|ns| ns as f64 * 1e-6)),
                opt(r.advantages().get(r.chosen_index as usize)),
                opt(r.advantage_margin()),
                r.denoise_steps,
                r.horizon_frames,
                r.stagger_width,
                schedule::name(r.schedule),
                r.noise_seed,
                motion_kind::name(r.motion.kind),
                r.motion.targets_used,
                r.motion.targets_dropped,
                r.motion.braked,
                r.motion.activation_pushed_ns as f64 * 1e-6,
                // Semicolons keep the list in one CSV field without quoting.
                advantages.join(";"),
            )
        }
    }
}
