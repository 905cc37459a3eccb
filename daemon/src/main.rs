//! `weaverd`: the WEAVER planner daemon.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use core::sync::atomic::AtomicBool;
use daemon::config::DaemonConfig;

/// Real-time WEAVER planner: imagines and scores candidate action chunks within each batch's
/// deadline and publishes jerk-limited joint setpoints over iceoryx2.
#[derive(Debug, Parser)]
#[command(name = "weaverd", version)]
struct Cli {
    /// Daemon configuration (TOML).
    #[arg(long, short)]
    config: Option<PathBuf>,
    /// Validate the configuration (loading every file, one warm-up decision) and exit.
    #[arg(long, value_name = "FILE")]
    check_config: Option<PathBuf>,
    /// iceoryx2 domain (overrides `ipc.domain`).
    #[arg(long)]
    domain: Option<String>,
    /// MCAP output directory (overrides `log.dir`).
    #[arg(long)]
    log_dir: Option<PathBuf>,
    /// Candidates preallocated for (overrides `planner.max_candidates`).
    #[arg(long)]
    max_candidates: Option<usize>,
    /// Imagined frames h (overrides `planner.horizon_frames`).
    #[arg(long)]
    horizon: Option<usize>,
    /// Euler steps S (overrides `planner.denoise_steps`).
    #[arg(long)]
    steps: Option<usize>,
    /// Schedule: linear, cosine, power, sigmoid (overrides `planner.schedule`).
    #[arg(long)]
    schedule: Option<String>,
    /// Stagger width w (overrides `planner.stagger`).
    #[arg(long)]
    stagger: Option<usize>,
    /// Deadline safety margin [ms] (overrides `planner.deadline_margin_ms`).
    #[arg(long)]
    margin_ms: Option<f64>,
    /// Compute threads (overrides `runtime.worker_threads`).
    #[arg(long)]
    threads: Option<usize>,
    /// Compute backend `cpu` or `cuda` (overrides `model.backend`; `cuda` needs a build with
    /// `--features cuda`).
    #[arg(long, value_parser = daemon::config::ModelBackend::parse)]
    backend: Option<daemon::config::ModelBackend>,
    /// Precision of the cuda backend, `bf16` or `f32` (overrides `model.precision`).
    #[arg(long, value_parser = daemon::config::ModelPrecision::parse)]
    precision: Option<daemon::config::ModelPrecision>,
    /// Base noise seed (overrides `planner.noise_seed`).
    #[arg(long)]
    seed: Option<u64>,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    // iceoryx2 warns about the missing config file on every start: we never use one.
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let cli = Cli::parse();
    let (path, check_only) = match (&cli.check_config, &cli.config) {
        (Some(p), _) => (p.clone(), true),
        (None, Some(p)) => (p.clone(), false),
        (None, None) => {
            eprintln!("weaverd: give --config FILE (or --check-config FILE)");
            return ExitCode::from(2);
        }
    };
    let mut config = match DaemonConfig::from_file(&path) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("weaverd: {e}");
            return ExitCode::from(2);
        }
    };
    let p = &mut config.planner;
    if let Some(v) = cli.max_candidates {
        p.max_candidates = v;
    }
    if let Some(v) = cli.horizon {
        p.horizon_frames = v;
    }
    if let Some(v) = cli.steps {
        p.denoise_steps = v;
    }
    if let Some(v) = cli.schedule.clone() {
        p.schedule = Some(v);
    }
    if let Some(v) = cli.stagger {
        p.stagger_width = v;
    }
    if let Some(v) = cli.margin_ms {
        p.deadline_margin_ms = v;
    }
    if let Some(v) = cli.seed {
        p.noise_seed = v;
    }
    if let Some(v) = cli.backend {
        config.model.backend = v;
    }
    if let Some(v) = cli.precision {
        config.model.precision = v;
    }
    if let Some(v) = cli.threads {
        config.runtime.worker_threads = v;
    }
    if let Some(v) = cli.domain.clone() {
        config.ipc.domain = v;
    }
    if let Some(v) = cli.log_dir.clone() {
        config.log.dir = Some(v);
    }
    if let Err(e) = config.check() {
        eprintln!("weaverd: {e}");
        return ExitCode::from(2);
    }
    // What the host must offer (CPUs, a writable log dir, the iceoryx2 root): refused before
    // the model loads and warms up (exit 2: a restart changes nothing); a check elsewhere (a
    // robot PC's configuration on a build machine) only warns.
    let host = config.host_problems();
    if check_only {
        for p in &host {
            eprintln!("weaverd: warning: on this host, {p}");
        }
    } else if let Some(p) = host.first() {
        eprintln!("weaverd: {p}");
        return ExitCode::from(2);
    }
    let mut loaded = match daemon::app::load(config) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("weaverd: {e}");
            return ExitCode::from(if e.restart_may_cure() { 1 } else { 2 });
        }
    };
    if check_only {
        return match daemon::app::warm_up(&mut loaded.backend, &loaded.layout) {
            Ok(ns) => {
                println!(
                    "weaverd: configuration OK (model {}, layout {:?}, warm-up decision {:.1} ms)",
                    loaded
                        .model
                        .model_id()
                        .iter()
                        .take(6)
                        .map(|b| format!("{b:02x}"))
                        .collect::<String>(),
                    loaded.layout,
                    ns as f64 / 1e6
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("weaverd: {e}");
                ExitCode::from(2)
            }
        };
    }
    let stop = AtomicBool::new(false);
    match daemon::app::run(loaded, Some(&path), &stop) {
        Ok(report) => {
            let s = report.status;
            tracing::info!(
                decisions = s.decisions_published,
                late = s.decisions_late,
                late_results = s.late_results,
                batches_rejected = s.batches_rejected,
                log_dropped = report.log_records_dropped,
                "weaverd stopped"
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("weaverd: {e}");
            ExitCode::FAILURE
        }
    }
}
