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
    #[command(flatten)]
    reach: tools::reach::demo::ReachArgs,
    /// Where `diagnose-<alignment>.jsonl` (one line per decision) goes.
    #[arg(long, default_value = "weaver-reach-diagnose-out")]
    out: PathBuf,
}

fn run(cli: Cli) -> Result<(), String> {
    std::fs::create_dir_all(&cli.out).map_err(|e| format!("{}: {e}", cli.out.display()))?;
    // `weaverd` is not started: the planner runs in this process.
    let demo = cli.reach.demo(PathBuf::from("weaverd"), cli.out)?;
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
