//! `weaver-stress`: deadline-miss stress harness for weaverd (see `tools::stress`).
//!
//! Short run (part of the test suite): `weaver-stress --scenario all --seconds 3 --candidates 2`.
//! Long run (weaverd and weaver-sim are found next to this program, so build all three):
//! `cargo build --release -p daemon -p tools --bins && target/release/weaver-stress --scenario all --seconds 120`.
//!
//! Exit status: 0 every scenario passed; 1 one failed (its problems are listed under the table);
//! 2 an option out of range, or a program not found.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use tools::stress::{run_scenario, table, Scenario, StressConfig};

#[derive(Debug, Parser)]
#[command(
    name = "weaver-stress",
    version,
    about = "Runs weaverd + weaver-sim under faults and checks every decision is on time and logged"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// Scenario to run, or `all`: nominal, cpu-hogs, burst, tight-deadlines, slow-log-disk,
    /// client-restart, daemon-restart, malformed.
    #[arg(long, default_value = "all")]
    scenario: String,
    /// Simulator run time per scenario [s] (> 0, at most 1e6).
    #[arg(long, default_value_t = 20.0)]
    seconds: f64,
    /// Output directory (one folder per scenario: config, process output, MCAP files;
    /// summary.json with every row).
    #[arg(long, default_value = "target/weaver-stress")]
    out: PathBuf,
    /// Candidates per batch (and the daemon's --max-candidates).
    #[arg(long, default_value_t = 4)]
    candidates: usize,
    /// Batch deadline after its stamp [ms] (tight-deadlines uses 50 ms).
    #[arg(long, default_value_t = 600.0)]
    deadline_ms: f64,
    /// weaverd deadline margin [ms] (default: the config's).
    #[arg(long)]
    margin_ms: Option<f64>,
    /// weaverd compute threads (default: the config's).
    #[arg(long)]
    threads: Option<usize>,
    /// Daemon configuration (default: the repository's tiny-model config).
    #[arg(long)]
    config: Option<PathBuf>,
    /// weaverd program (default: next to this one).
    #[arg(long)]
    weaverd: Option<PathBuf>,
    /// weaver-sim program (default: next to this one).
    #[arg(long)]
    sim: Option<PathBuf>,
    /// Longest wait for a daemon to load and warm up [s] (> 0, at most a day; below 1 s: 1 s).
    #[arg(long, default_value_t = 120.0)]
    startup_timeout_s: f64,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Busy-loop on one core (the cpu-hogs load; started and killed by weaver-stress).
    #[command(hide = true)]
    Hog {
        #[arg(long, default_value_t = 3600.0)]
        seconds: f64,
        /// Pin to this CPU.
        #[arg(long)]
        cpu: Option<usize>,
    },
}

fn program(explicit: Option<PathBuf>, name: &str) -> Result<PathBuf, String> {
    explicit
        .or_else(|| tools::harness::sibling_program(name))
        .ok_or_else(|| {
            format!("{name} not found next to weaver-stress; build it (cargo build -p daemon -p tools --bins) or pass --{}",
                name.trim_start_matches("weaver-"))
        })
}

fn main() -> ExitCode {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let cli = Cli::parse();
    if let Some(Command::Hog { seconds, cpu }) = cli.command {
        tools::stress::hog(seconds, cpu);
        return ExitCode::SUCCESS;
    }
    let scenarios: Vec<Scenario> = if cli.scenario == "all" {
        Scenario::ALL.to_vec()
    } else {
        match cli
            .scenario
            .split(',')
            .map(|n| Scenario::from_name(n.trim()).ok_or(n))
            .collect::<Result<Vec<_>, _>>()
        {
            Ok(v) => v,
            Err(n) => {
                eprintln!("weaver-stress: unknown scenario {n:?}");
                return ExitCode::from(2);
            }
        }
    };
    let startup_timeout = match tools::stress::check_options(
        cli.seconds,
        cli.candidates,
        cli.deadline_ms,
        cli.margin_ms,
        cli.startup_timeout_s,
    ) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("weaver-stress: {e}");
            return ExitCode::from(2);
        }
    };
    let setup = || -> Result<StressConfig, String> {
        let exe = std::env::current_exe().map_err(|e| e.to_string())?;
        Ok(StressConfig {
            weaverd: program(cli.weaverd.clone(), "weaverd")?,
            sim: program(cli.sim.clone(), "weaver-sim")?,
            // Hogs outlive a crashed parent by at most the run they were meant for.
            hog: (
                exe,
                vec![
                    "hog".into(),
                    "--seconds".into(),
                    (cli.seconds * 3.0 + 120.0).to_string(),
                ],
            ),
            daemon_config: cli.config.clone().unwrap_or_else(|| {
                PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/weaverd-tiny.toml")
            }),
            out: cli.out.clone(),
            seconds: cli.seconds,
            candidates: cli.candidates,
            deadline_ms: cli.deadline_ms,
            margin_ms: cli.margin_ms,
            threads: cli.threads,
            startup_timeout,
        })
    };
    let cfg = match setup() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("weaver-stress: {e}");
            return ExitCode::from(2);
        }
    };
    if let Err(e) = std::fs::create_dir_all(&cfg.out) {
        eprintln!("weaver-stress: {}: {e}", cfg.out.display());
        return ExitCode::from(2);
    }
    let mut rows = Vec::new();
    let mut failed = false;
    // Each scenario runs for --seconds plus start-up: show where a long run is.
    let mut progress =
        tools::progress::Progress::new("weaver-stress", "scenarios", scenarios.len() as u64);
    for &scenario in &scenarios {
        progress.start(scenario.name());
        let result = run_scenario(&cfg, scenario).map_err(|e| (scenario, e));
        progress.step(scenario.name());
        match result {
            Ok(row) => {
                progress.message(&format!(
                    "weaver-stress: {} {}",
                    row.scenario,
                    if row.passed() { "passed" } else { "FAILED" }
                ));
                failed |= !row.passed();
                rows.push(row);
            }
            Err((s, e)) => {
                progress.message(&format!("weaver-stress: {} could not run: {e}", s.name()));
                failed = true;
                let mut row = table::Row {
                    scenario: s.name().into(),
                    log_error: Some("not run".into()),
                    ..table::Row::default()
                };
                row.problems.push(format!("could not run: {e}"));
                rows.push(row);
            }
        }
    }
    progress.finish();
    print!("{}", table::markdown(&rows));
    let json = serde_json::json!({
        "seconds": cfg.seconds,
        "candidates": cfg.candidates,
        "passed": !failed,
        "rows": rows.iter().map(|r| r.to_json()).collect::<Vec<_>>(),
    });
    let path = cfg.out.join("summary.json");
    if let Err(e) = std::fs::write(&path, format!("{json:#}\n")) {
        eprintln!("weaver-stress: {}: {e}", path.display());
        failed = true;
    }
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
