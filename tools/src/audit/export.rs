//! `weaver-audit decisions`: one row per decision record, as CSV or JSON lines.

use std::io::Write;

use shm_types::DecisionReason;
use weaver_log::read::LogFile;
use weaver_log::record::schedule;
use weaver_log::DecisionRecord;

/// Output format of the export.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Csv,
    Jsonl,
}

const CSV_HEADER: &str = "file_index,batch_seq,frame_seq,reason,chosen_index,late,n_candidates,evaluated_candidates,\
deadline_ns,received_ns,compute_start_ns,compute_end_ns,published_ns,latency_ms,slack_ms,chosen_advantage,\
advantage_margin,denoise_steps,horizon_frames,stagger_width,schedule,noise_seed,advantages";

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
        "advantages": r.advantages(),
    })
}

/// Writes every decision of `files` to `out`.
pub fn write_decisions(
    files: &[LogFile],
    format: Format,
    out: &mut dyn Write,
) -> std::io::Result<()> {
    if format == Format::Csv {
        writeln!(out, "{CSV_HEADER}")?;
    }
    for (i, file) in files.iter().enumerate() {
        for r in &file.decisions {
            match format {
                Format::Jsonl => writeln!(out, "{}", row(i, r))?,
                Format::Csv => {
                    let advantages: Vec<String> =
                        r.advantages().iter().map(|a| a.to_string()).collect();
                    writeln!(
                        out,
                        "{i},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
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
                        // Semicolons keep the list in one CSV field without quoting.
                        advantages.join(";"),
                    )?
                }
            }
        }
    }
    Ok(())
}
