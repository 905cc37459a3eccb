//! How long the smoother takes per decision, nominal and worst case (a benchmark program; run
//! `cargo run --release -p weaver-motion --example smoother_timing`).
//!
//! `SetpointGenerator::generate` first tries all n targets; when the sampled result fails the
//! plugin's validator it retries with n − 1, …, down to a plain stop (0 targets). The worst case
//! is therefore one attempt at every target count plus a validation after each. This program
//! times one successful attempt at each count (the targets truncated to that count), so the sum
//! over counts is the cost of the worst-case retry path, and prints it next to the nominal
//! (first attempt succeeds) time. Smoothing runs after the model, before publishing, so both
//! count against the batch's deadline margin (`--margin-ms`), which the ratio line states.

use std::time::Instant;

use shm_types::SetpointTrajectory;
use weaver_motion::command::JointTargets;
use weaver_motion::smoothing::{CommandedState, SetpointGenerator, SmoothingConfig};

const RUNS: usize = 200;
const HOME: [f64; 7] = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8];

/// A chunk of 9 targets 15 Hz apart moving every joint by up to ~0.02 rad per step, with a
/// reversal half way (the smoother must pass through and stop on time).
fn chunk(case: usize) -> JointTargets {
    let mut targets = JointTargets {
        n_targets: 9,
        ..Default::default()
    };
    let mut q = HOME;
    for k in 0..9 {
        for (j, qj) in q.iter_mut().enumerate() {
            let dir = if k < 5 { 1.0 } else { -0.5 };
            *qj += dir * 0.02 * (((case * 7 + j * 3 + k) % 5) as f64 - 1.5) / 1.5;
        }
        targets.q_rad[k] = q;
    }
    targets
}

fn median_and_max(xs: &mut [f64]) -> (f64, f64) {
    xs.sort_by(f64::total_cmp);
    (xs[xs.len() / 2], xs[xs.len() - 1])
}

fn main() {
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).expect("default config");
    // SAFETY: plain numbers; all-zero is a valid (empty) trajectory.
    let mut out: Box<SetpointTrajectory> = shm_types::wire::boxed_zeroed();
    let start = CommandedState::at_rest(HOME, 0.0);
    let mut per_count_us: Vec<Vec<f64>> = (0..10).map(|_| Vec::with_capacity(RUNS)).collect();
    let mut retries_seen = 0usize;
    for run in 0..RUNS {
        let full = chunk(run % 16);
        for (used, times) in per_count_us.iter_mut().enumerate() {
            let mut targets = full;
            targets.n_targets = used;
            gen.reset();
            let t = Instant::now();
            let report = gen
                .generate(&start, &targets, 0, &mut out)
                .expect("a reachable chunk");
            times.push(t.elapsed().as_secs_f64() * 1e6);
            retries_seen += report.validator_retries;
        }
    }
    println!("smoother: {RUNS} chunks of 9 targets from rest, 1 ms grid, release build");
    println!("| targets | median [us] | max [us] |");
    println!("|---:|---:|---:|");
    let mut worst_median = 0.0;
    let mut worst_max = 0.0;
    for (used, times) in per_count_us.iter_mut().enumerate().rev() {
        let (m, x) = median_and_max(times);
        worst_median += m;
        worst_max += x;
        println!("| {used} | {m:.1} | {x:.1} |");
    }
    let (nominal_median, nominal_max) = median_and_max(&mut per_count_us[9]);
    println!(
        "nominal (9 targets, first attempt valid): median {nominal_median:.1} us, max {nominal_max:.1} us"
    );
    println!(
        "worst-case retry path (one attempt at 9, 8, …, 0 targets): median sum {worst_median:.1} us, \
         max sum {worst_max:.1} us = {:.1}x nominal median; the median sum is {:.1} % of a 50 ms margin",
        worst_median / nominal_median,
        worst_median / 50_000.0 * 100.0
    );
    println!(
        "validator retries during the measurement (0 expected for these chunks): {retries_seen}"
    );
}
