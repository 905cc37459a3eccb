//! `weaver-sim`: synthetic camera, policy and 1 kHz robot for the weaver planner daemon.
//!
//! Exit status: 0 every batch got one decision, received by its deadline; 1 a decision was
//! late, missing or unexpected (see the summary line); 2 an option out of range or an error.

use std::process::ExitCode;

use clap::Parser;
use tools::sim::{run, SimConfig};

#[derive(Debug, Parser)]
#[command(
    name = "weaver-sim",
    version,
    about = "Synthetic camera encoder, policy and 1 kHz robot for weaverd"
)]
struct Cli {
    /// iceoryx2 domain shared with weaverd.
    #[arg(long, default_value = shm_types::services::DEFAULT_DOMAIN)]
    domain: String,
    /// Seconds to publish (> 0, at most 1e7).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Candidates per batch.
    #[arg(long, default_value_t = 4)]
    candidates: usize,
    /// Deadline after each batch's stamp [ms], above 0 and at most one hour (reference: 9
    /// control steps at 15 Hz = 600 ms). A decision reaching this client after it is late.
    #[arg(long, default_value_t = 600.0)]
    deadline_ms: f64,
    /// Camera rate [Hz] (> 0, at most 1000).
    #[arg(long, default_value_t = 5.0)]
    frame_hz: f64,
    /// A batch every this many frames (≥ 1).
    #[arg(long, default_value_t = 3)]
    frames_per_batch: u64,
    /// Batches per policy tick (burst, ≥ 1).
    #[arg(long, default_value_t = 1)]
    burst: u64,
    /// Every n-th batch malformed (0 = none), each kind of damage in turn.
    #[arg(long, default_value_t = 0)]
    malformed_every: u64,
    /// Task embedding width (must match the model's heads).
    #[arg(long, default_value_t = 32)]
    task_dim: usize,
    /// Seed of the synthetic signals.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Do not run the simulated robot.
    #[arg(long)]
    no_robot: bool,
    /// Print every decision as a JSON line.
    #[arg(long)]
    json: bool,
}

fn main() -> ExitCode {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let cli = Cli::parse();
    let config = SimConfig {
        domain: cli.domain,
        seconds: cli.seconds,
        candidates: cli.candidates,
        deadline_ms: cli.deadline_ms,
        frame_hz: cli.frame_hz,
        frames_per_batch: cli.frames_per_batch,
        burst: cli.burst,
        malformed_every: cli.malformed_every,
        task_dim: cli.task_dim,
        seed: cli.seed,
        robot: !cli.no_robot,
        json: cli.json,
        ..SimConfig::default()
    };
    if let Err(e) = config.validate() {
        eprintln!("weaver-sim: {e}");
        return ExitCode::from(2);
    }
    match run(&config, |_| {}) {
        Ok(report) => {
            let s = &report.stats;
            let [p50, p99, p999, max] = s.latency_percentiles();
            let (min_slack, min_published_slack) = s.min_slack_ms();
            let kinds = s.malformed_kinds_json();
            println!(
                "{}",
                serde_json::json!({
                    "summary": {
                        "frames": report.frames_sent,
                        "batches": s.batches_sent,
                        "malformed": s.malformed_sent,
                        "malformed_kinds": kinds,
                        "decisions": s.decisions,
                        "late": s.late,
                        "late_published": s.late_published,
                        "lost": s.lost(),
                        "unexpected": s.unexpected,
                        "foreign": s.foreign,
                        "on_time_percent": s.on_time_percent(),
                        "min_slack_ms": min_slack,
                        "min_published_slack_ms": min_published_slack,
                        "latency_ms": {"p50": p50, "p99": p99, "p99_9": p999, "max": max},
                        "fallbacks": s.fallbacks().into_iter().collect::<std::collections::BTreeMap<_, _>>(),
                    }
                })
            );
            if s.late > 0 || s.lost() > 0 || s.unexpected > 0 {
                ExitCode::FAILURE
            } else {
                ExitCode::SUCCESS
            }
        }
        Err(e) => {
            eprintln!("weaver-sim: {e}");
            ExitCode::from(2)
        }
    }
}
