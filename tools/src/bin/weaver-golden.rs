//! weaver-golden DIR: run the CPU port on a folder in the fixture layout and compare with the
//! reference outputs. Prints the max absolute error per expected tensor and whether `best`
//! agrees; exits 1 above the tolerances, 2 if the folder cannot be run.
//!
//! A folder holding `adapter_golden.safetensors` is an action-adapter fixture instead and is
//! checked with `weaver_motion::golden::check_adapter_fixture`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Parser;

#[derive(Parser, Debug)]
#[command(about = "Compare the WEAVER CPU port with a reference fixture folder")]
struct Args {
    /// Fixture folder (config.yaml, model.safetensors, inputs.safetensors, expected.safetensors),
    /// or an adapter fixture folder (adapter_golden.safetensors, norm_stats_relabel.json).
    dir: PathBuf,
    /// Threads for the model's GEMMs and attention (1 = sequential).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Adapter weights (torch zip or safetensors) for an adapter fixture; default: DIR/model2_15_14.pth,
    /// else DIR/../../weights/weaver-action-adapter/model2_15_14.pth.
    #[arg(long)]
    adapter_weights: Option<PathBuf>,
}

fn adapter_weights(dir: &Path, given: Option<PathBuf>) -> PathBuf {
    given.unwrap_or_else(|| {
        let local = dir.join("model2_15_14.pth");
        if local.exists() {
            local
        } else {
            dir.join("../../weights/weaver-action-adapter/model2_15_14.pth")
        }
    })
}

fn run_adapter(dir: &Path, weights: &Path) -> ExitCode {
    match weaver_motion::golden::check_adapter_fixture(dir, weights) {
        Ok(r) => {
            println!(
                "adapter fixture {} ({} cases, {} values compared, weights {})",
                dir.display(),
                r.cases,
                r.values_compared,
                weights.display()
            );
            println!("  future_joints    max abs {:.3e}", r.future_joints_max_abs);
            println!(
                "  future_gripper   max abs {:.3e}",
                r.future_gripper_max_abs
            );
            println!(
                "  wm_actions_norm  max abs {:.3e}",
                r.wm_actions_norm_max_abs
            );
            println!(
                "  wm_states_norm   max abs {:.3e}",
                r.wm_states_norm_max_abs
            );
            println!(
                "  norm stats json vs tensors {:.3e}",
                r.norm_stats_json_vs_tensors_max_abs
            );
            if r.passed() {
                println!("PASS");
                ExitCode::SUCCESS
            } else {
                println!("FAIL");
                ExitCode::from(1)
            }
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

fn main() -> ExitCode {
    let args = Args::parse();
    if args.dir.join("adapter_golden.safetensors").exists() {
        let w = adapter_weights(&args.dir, args.adapter_weights);
        return run_adapter(&args.dir, &w);
    }
    let report = match weaver_model::golden::run_golden(&args.dir, args.threads) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    println!("fixture {}", args.dir.display());
    for c in &report.comparisons {
        let verdict = if c.ok() { "ok" } else { "FAIL" };
        println!(
            "  {:32} max abs {:.3e}  tol {:.0e}  {verdict}",
            c.name, c.max_abs, c.tol
        );
    }
    let best_ok = report.best == report.expected_best;
    println!(
        "  best {} (expected {}) {}",
        report.best,
        report.expected_best,
        if best_ok { "ok" } else { "FAIL" }
    );
    println!(
        "  cached vs uncached (port) max abs {:.3e}",
        report.cached_vs_uncached
    );
    println!(
        "  {} tensors ({} values) compared; {:?} used as inputs; every expected tensor checked",
        report.comparisons.len(),
        report.comparisons.iter().map(|c| c.values).sum::<usize>(),
        report.used_as_inputs
    );
    if report.passed() {
        println!("PASS");
        ExitCode::SUCCESS
    } else {
        println!("FAIL");
        ExitCode::from(1)
    }
}
