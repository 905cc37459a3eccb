//! `weaver-demo`: the whole stack in one command. Starts `weaverd` (tiny WEAVER model) and
//! `weaver-sim` (camera, policy, 1 kHz robot) as separate processes over iceoryx2, shows a live
//! status line, writes the MCAP decision log and prints its audit summary.
//!
//! `--world reach` instead runs the reach world (`shared/reach-world`): weaverd with the trained
//! reach model plans best-of-4 over iceoryx2 in lockstep with the simulated arm, then the same
//! seeds run with the base policy; prints both success rates (see `tools::reach::demo`).

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::Parser;
use iceoryx2::prelude::*;
use shm_types::services::{Stream, WeaverIpc};
use shm_types::{DaemonState, DecisionReason, PlanDecision, Status};
use tools::harness::{sibling_program, Proc};
use tools::sim::stats::percentile;
use weaver_log::read::ReadOptions;

type Svc = ipc::Service;

#[derive(Debug, Parser)]
#[command(
    name = "weaver-demo",
    version,
    about = "Run weaverd + weaver-sim for N seconds and audit the log"
)]
struct Cli {
    /// How long the simulator publishes [s].
    #[arg(long, default_value_t = 20.0)]
    seconds: f64,
    /// Where the MCAP files (and the processes' output) go.
    #[arg(long, default_value = "weaver-demo-out")]
    out: PathBuf,
    /// Candidates per batch.
    #[arg(long, default_value_t = 4)]
    candidates: usize,
    /// Deadline per batch [ms] (reference execution window: 600).
    #[arg(long, default_value_t = 600.0)]
    deadline_ms: f64,
    /// Daemon configuration (default: the tiny model in tools/assets).
    #[arg(long)]
    config: Option<PathBuf>,
    /// `synthetic` (weaver-sim, tiny model) or `reach` (the reach world, its trained model).
    #[arg(long, default_value = "synthetic")]
    world: String,
    #[command(flatten)]
    reach: tools::reach::demo::ReachArgs,
}

fn assets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets")
}

fn main() -> ExitCode {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("weaver-demo: {e}");
            ExitCode::from(2)
        }
    }
}

fn run_reach(cli: &Cli) -> Result<ExitCode, String> {
    if !cli.reach.pool.is_empty() {
        let pooled = tools::reach::outcomes::pool_with(&cli.reach.pool, cli.reach.pool_unchecked)
            .map_err(|e| e.to_string())?;
        println!(
            "{}",
            tools::reach::outcomes::render(&pooled, cli.reach.pool.len())
        );
        return Ok(ExitCode::SUCCESS);
    }
    let weaverd = match sibling_program("weaverd") {
        Some(p) => p,
        None => return Err(
            "weaverd is not built next to weaver-demo; run tools/demo.sh (it builds every program first)".into(),
        ),
    };
    let demo = cli.reach.demo(weaverd, cli.out.clone())?;
    let report = tools::reach::demo::run(&demo)?;
    println!("\n{}", tools::reach::demo::render(&demo, &report));
    println!("{}", tools::reach::demo::audit(&report.log_dir)?);
    println!(
        "outcomes: {} | log: {} (weaver-audit summary|replay --model {} {})",
        demo.out.join("outcomes.jsonl").display(),
        report.log_dir.display(),
        demo.reach_dir.join("model/model.safetensors").display(),
        report.log_dir.display()
    );
    Ok(match report.check() {
        Ok(()) => ExitCode::SUCCESS,
        Err(why) => {
            eprintln!("weaver-demo: {why}");
            ExitCode::FAILURE
        }
    })
}

fn run(cli: Cli) -> Result<ExitCode, String> {
    match cli.world.as_str() {
        "synthetic" if !cli.reach.pool.is_empty() => {
            return Err("--pool pools reach-world outcomes: add --world reach".into())
        }
        "synthetic" => {}
        "reach" => return run_reach(&cli),
        other => return Err(format!("--world {other}: expected synthetic or reach")),
    }
    let need = |name: &str| {
        sibling_program(name).ok_or_else(|| {
            format!("{name} is not built next to weaver-demo; run tools/demo.sh (it builds every program first)")
        })
    };
    let (weaverd, sim) = (need("weaverd")?, need("weaver-sim")?);
    let config = cli
        .config
        .clone()
        .unwrap_or_else(|| assets().join("weaverd-tiny.toml"));
    let domain = format!("demo_{}", std::process::id());
    let log_dir = cli.out.join("mcap");
    let removed = tools::fresh_log_dir(&log_dir)?;
    if removed > 0 {
        println!(
            "removed {removed} log file(s) of an earlier run from {}",
            log_dir.display()
        );
    }
    let ipc = WeaverIpc::new(&domain).map_err(|e| e.to_string())?;
    let node = ipc.node::<Svc>("weaver-demo").map_err(|e| e.to_string())?;
    let decisions = ipc
        .subscriber::<Svc, PlanDecision>(&node, Stream::Decisions)
        .map_err(|e| e.to_string())?;
    let status = ipc
        .subscriber::<Svc, Status>(&node, Stream::Status)
        .map_err(|e| e.to_string())?;

    println!(
        "weaver-demo: domain {domain}, log {}, {} s",
        log_dir.display(),
        cli.seconds
    );
    let arg = |s: &str| s.to_string();
    let mut daemon = Proc::spawn(
        &weaverd,
        &[
            arg("--config"),
            config.display().to_string(),
            arg("--domain"),
            domain.clone(),
            arg("--log-dir"),
            log_dir.display().to_string(),
            arg("--max-candidates"),
            cli.candidates.to_string(),
        ],
        &cli.out,
        "weaverd",
    );
    // Wait for the daemon's first status (weights loaded, warm-up done, ports up).
    let up = Instant::now();
    let mut last_status: Option<Status> = None;
    while last_status.is_none() {
        if up.elapsed() > Duration::from_secs(120) {
            return Err(format!("weaverd did not come up:\n{}", daemon.stderr()));
        }
        if let Ok(Some(code)) = daemon.child.try_wait() {
            return Err(format!("weaverd exited ({code}):\n{}", daemon.stderr()));
        }
        while let Ok(Some(s)) = status.receive() {
            last_status = Some(*s);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut simulator = Proc::spawn(
        &sim,
        &[
            arg("--domain"),
            domain.clone(),
            arg("--seconds"),
            cli.seconds.to_string(),
            arg("--candidates"),
            cli.candidates.to_string(),
            arg("--deadline-ms"),
            cli.deadline_ms.to_string(),
        ],
        &cli.out,
        "weaver-sim",
    );

    let start = Instant::now();
    let (mut n, mut fallbacks, mut late) = (0u64, 0u64, 0u64);
    let mut latencies: Vec<f64> = Vec::with_capacity(4096);
    let mut last_latency = 0.0;
    let mut next_print = Instant::now();
    let sim_exit = loop {
        while let Ok(Some(d)) = decisions.receive() {
            n += 1;
            last_latency = d.published_ns.saturating_sub(d.received_ns) as f64 / 1e6;
            latencies.push(last_latency);
            if !DecisionReason::from_u32(d.reason).is_some_and(|r| r.is_model_choice()) {
                fallbacks += 1;
            }
            // By the daemon's own stamp: this loop polls, so its receipt would add up to a poll
            // period. weaver-sim judges each decision at its arrival (it waits on the daemon's
            // notification) and exits 1 on a late one, which fails the demo below.
            if d.published_ns > d.deadline_ns {
                late += 1;
            }
        }
        while let Ok(Some(s)) = status.receive() {
            last_status = Some(*s);
        }
        if Instant::now() >= next_print {
            let mut sorted = latencies.clone();
            sorted.sort_by(f64::total_cmp);
            let t = start.elapsed().as_secs_f64();
            let state = last_status
                .and_then(|s| DaemonState::from_u32(s.state))
                .map_or("?".to_string(), |s| format!("{s:?}"));
            print!(
                "\r t {t:5.1} s | decisions {n:4} ({:4.2}/s) | last {last_latency:6.1} ms | p99 {:6.1} ms | fallbacks {fallbacks} | late (by stamp) {late} | daemon {state}   ",
                n as f64 / t.max(1e-3),
                percentile(&sorted, 99.0),
            );
            let _ = std::io::stdout().flush();
            next_print += Duration::from_millis(500);
        }
        if let Ok(Some(status)) = simulator.child.try_wait() {
            break status.code();
        }
        if start.elapsed().as_secs_f64() > cli.seconds + 60.0 {
            simulator.crash();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    println!();
    daemon.signal(libc::SIGTERM);
    let daemon_exit = daemon.wait_timeout(Duration::from_secs(30));
    println!(
        "weaver-sim: {}",
        simulator.stdout().lines().last().unwrap_or("(no summary)")
    );
    let files = tools::audit::load_digests(std::slice::from_ref(&log_dir), ReadOptions::strict())
        .map_err(|e| format!("reading the log: {e}"))?;
    println!(
        "\n{}",
        tools::audit::summary::render(&tools::audit::summary::summarize(&files))
    );
    println!(
        "log: {} (inspect with `weaver-audit summary|decisions|plot|replay {}`)",
        log_dir.display(),
        log_dir.display()
    );
    let ok = sim_exit == Some(0) && daemon_exit == Some(0) && late == 0;
    if !ok {
        eprintln!(
            "weaver-demo: weaver-sim exit {sim_exit:?}, weaverd exit {daemon_exit:?}, late {late}\n{}",
            daemon.stderr()
        );
    }
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
