//! `weaver-reach-diagnose`: why does planning on the reach world gain (or not)? Runs weaverd's
//! own planner in-process (no iceoryx2) on the reach world and compares, per decision, what the
//! model imagined with what the adapter dynamics really do (see `tests::reach_diagnose`).
//! It lives in the `tests` package because it drives the daemon's planner with the tools' reach
//! world: the one place that links both (tools itself does not link the daemon).
//!
//! `cargo run --release -p tests --bin weaver-reach-diagnose -- --episodes 30 --alignment training`

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;

#[derive(Debug, Parser)]
#[command(
    name = "weaver-reach-diagnose",
    version,
    about = "In-process diagnostic of planning on the reach world"
)]
struct Cli {
    /// Episodes to run.
    #[arg(long, default_value_t = 30)]
    episodes: usize,
    /// Episode e uses seed SEED + e.
    #[arg(long, default_value_t = 1000)]
    seed: u64,
    /// `[planner] action_alignment` (`reference` or `training`).
    #[arg(long, default_value = "training")]
    alignment: String,
    /// The folder with `model/` and `texture.safetensors`.
    #[arg(long)]
    reach_dir: Option<PathBuf>,
    /// Model worker threads.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// The simulated arm's clock (as `weaver-demo --world reach --time-scale`).
    #[arg(long, default_value_t = tools::reach::demo::DEFAULT_TIME_SCALE)]
    time_scale: u64,
    /// Where `diagnose-<alignment>.jsonl` (one line per decision) goes.
    #[arg(long, default_value = "weaver-reach-diagnose-out")]
    out: PathBuf,
}

fn run(cli: Cli) -> Result<(), String> {
    if !matches!(cli.alignment.as_str(), "reference" | "training") {
        return Err(format!(
            "--alignment {}: expected reference or training",
            cli.alignment
        ));
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    std::fs::create_dir_all(&cli.out).map_err(|e| format!("{}: {e}", cli.out.display()))?;
    let demo = tools::reach::demo::ReachDemo {
        // Not started: the planner runs in this process.
        weaverd: PathBuf::from("weaverd"),
        episodes: cli.episodes.max(1),
        seed: cli.seed,
        alignment: cli.alignment,
        out: cli.out,
        reach_dir: cli
            .reach_dir
            .unwrap_or_else(|| root.join("../../shared/reach-world")),
        adapter: root.join("../tools/assets/weaver-action-adapter/model2_15_14.pth"),
        deadline_s: 60.0,
        threads: cli.threads.max(1),
        time_scale: cli.time_scale.clamp(1, 10),
    };
    let (summary, decisions) = tests::reach_diagnose::run(&demo)?;
    println!("{}", tests::reach_diagnose::render(&summary));
    let path = demo.out.join(format!("diagnose-{}.jsonl", demo.alignment));
    tests::reach_diagnose::write_jsonl(&path, &decisions)?;
    println!("per decision: {}", path.display());
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("weaver-reach-diagnose: {e}");
            ExitCode::from(2)
        }
    }
}
