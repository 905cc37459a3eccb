//! `weaver-sim`: synthetic camera, policy and 1 kHz robot for the weaver planner daemon.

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
    /// Seconds to publish.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Candidates per batch.
    #[arg(long, default_value_t = 4)]
    candidates: usize,
    /// Deadline after each batch's stamp [ms] (reference: 9 control steps at 15 Hz = 600 ms).
    #[arg(long, default_value_t = 600.0)]
    deadline_ms: f64,
    /// Camera rate [Hz].
    #[arg(long, default_value_t = 5.0)]
    frame_hz: f64,
    /// A batch every this many frames.
    #[arg(long, default_value_t = 3)]
    frames_per_batch: u64,
    /// Batches per policy tick (burst).
    #[arg(long, default_value_t = 1)]
    burst: u64,
    /// Every n-th batch malformed (0 = none).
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
        frames_per_batch: cli.frames_per_batch.max(1),
        burst: cli.burst.max(1),
        malformed_every: cli.malformed_every,
        task_dim: cli.task_dim,
        seed: cli.seed,
        robot: !cli.no_robot,
        json: cli.json,
        ..SimConfig::default()
    };
    match run(&config, |_| {}) {
        Ok(report) => {
            let s = &report.stats;
            let [p50, p99, p999, max] = s.latency_percentiles();
            println!(
                "{}",
                serde_json::json!({
                    "summary": {
                        "frames": report.frames_sent,
                        "batches": s.batches_sent,
                        "malformed": s.malformed_sent,
                        "decisions": s.decisions,
                        "late": s.late,
                        "lost": s.lost(),
                        "unexpected": s.unexpected,
                        "on_time_percent": s.on_time_percent(),
                        "latency_ms": {"p50": p50, "p99": p99, "p99_9": p999, "max": max},
                        "fallbacks": s.fallbacks().into_iter().collect::<std::collections::BTreeMap<_, _>>(),
                    }
                })
            );
            if s.late > 0 || s.lost() > 0 {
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
