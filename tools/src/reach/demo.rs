//! `weaver-demo --world reach`: weaverd plans the reach world over iceoryx2 (adapter command mode,
//! lockstep), then the same seeds run with the base policy; success rates with 95 % intervals,
//! the paired difference, decisions/s, latency percentiles, and the MCAP log per trial.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use serde::Serialize;
use shm_types::services::{Stream, WeaverIpc};
use shm_types::Status;
use weaver_log::read::ReadOptions;

use super::closed_loop::{batch_seq, run_planned, DaemonStats, Link};
use super::episode::{run_local, Episode, ReachWorld, MAX_DECISIONS};
use super::outcomes::{
    file_sha256, paired_difference, rate_with_interval, standard_error_text, RunCheck, RunSettings,
};
use super::robot::{DecisionTrace, LocalSetpoints, TrackingStats};
use crate::harness::Proc;
use crate::sim::stats::percentile;

/// Settings of one reach demo run.
#[derive(Debug, Clone)]
pub struct ReachDemo {
    pub weaverd: PathBuf,
    pub episodes: usize,
    /// Episode e uses seed `seed + e`.
    pub seed: u64,
    /// `reference` or `training` (`[planner] action_alignment`).
    pub alignment: String,
    pub out: PathBuf,
    /// The reach-world folder (`model/`, `texture.safetensors`).
    pub reach_dir: PathBuf,
    /// The released adapter weights.
    pub adapter: PathBuf,
    /// Deadline per batch [s] (lockstep: generous, decisions are never deadline fallbacks).
    pub deadline_s: f64,
    pub threads: usize,
    /// The simulated arm's clock: joint targets `time_scale / 15` s apart in trajectory time
    /// (setpoints every `time_scale` ms). 1 is the real 15 Hz, at which the smoother's limits
    /// cannot realise the adapter's predictions from rest (see [`super::robot`]).
    pub time_scale: u64,
}

/// The reach world's command-line options, shared by `weaver-demo --world reach` and
/// `weaver-reach-diagnose` (flattened into each program's own options).
#[derive(Debug, Clone, clap::Args)]
pub struct ReachArgs {
    /// Reach world: episodes per policy.
    #[arg(long, default_value_t = 50)]
    pub episodes: usize,
    /// Reach world: episode e uses seed SEED + e.
    #[arg(long, default_value_t = 1000)]
    pub seed: u64,
    /// Reach world: `[planner] action_alignment` (`reference` or `training`).
    #[arg(long, default_value = "training")]
    pub alignment: String,
    /// Reach world: the folder with `model/` and `texture.safetensors`.
    #[arg(long)]
    pub reach_dir: Option<PathBuf>,
    /// Reach world: model worker threads.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Reach world: the simulated arm's clock, joint targets TIME_SCALE/15 s apart (1 = real
    /// 15 Hz, where the Panda limits cannot realise the adapter's predictions from rest); 1 to
    /// 10, others are refused.
    #[arg(long, default_value_t = DEFAULT_TIME_SCALE)]
    pub time_scale: u64,
    /// Reach world: run nothing; pool these `outcomes.jsonl` files of earlier runs (paired by
    /// seed) and print the paired difference over all of them; files of runs with different
    /// settings (alignment, arm clock, deadline, model, adapter, weaverd build) are refused.
    #[arg(long, num_args = 1..)]
    pub pool: Vec<PathBuf>,
    /// With --pool: also take lines that do not record whether their run passed its checks
    /// (files written before `run_valid` existed); a run recorded as failed is refused anyway.
    #[arg(long, requires = "pool")]
    pub pool_unchecked: bool,
}

impl ReachArgs {
    /// The run these options describe, with `weaverd` and output folder `out`; the shipped
    /// reach world and adapter weights unless `--reach-dir` says otherwise.
    pub fn demo(&self, weaverd: PathBuf, out: PathBuf) -> Result<ReachDemo, String> {
        if !matches!(self.alignment.as_str(), "reference" | "training") {
            return Err(format!(
                "--alignment {}: expected reference or training",
                self.alignment
            ));
        }
        if self.episodes == 0 {
            return Err("--episodes 0: expected at least 1".into());
        }
        if !TIME_SCALES.contains(&self.time_scale) {
            return Err(format!(
                "--time-scale {}: expected {} to {}",
                self.time_scale,
                TIME_SCALES.start(),
                TIME_SCALES.end()
            ));
        }
        let last_seed = self.seed.checked_add(self.episodes as u64 - 1);
        if last_seed
            .and_then(|s| batch_seq(s, MAX_DECISIONS))
            .is_none()
        {
            return Err(format!(
                "--seed {} with {} episodes: the batch seqs (seed · {MAX_DECISIONS} + decision) pass u64",
                self.seed, self.episodes
            ));
        }
        let tools_dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
        Ok(ReachDemo {
            weaverd,
            episodes: self.episodes,
            seed: self.seed,
            alignment: self.alignment.clone(),
            out,
            reach_dir: self
                .reach_dir
                .clone()
                .unwrap_or_else(|| tools_dir.join("../../shared/reach-world")),
            adapter: tools_dir.join("assets/weaver-action-adapter/model2_15_14.pth"),
            deadline_s: 60.0,
            threads: self.threads.max(1),
            time_scale: self.time_scale,
        })
    }
}

/// One 15 Hz control step [ns].
pub const CONTROL_STEP_NS: u64 = 66_666_667;
/// The arm clocks `--time-scale` accepts (refused outside, not clamped: the run would not be
/// the one asked for).
pub const TIME_SCALES: std::ops::RangeInclusive<u64> = 1..=10;
/// Default [`ReachDemo::time_scale`]: the smallest at which the setpoints pass through the
/// adapter's predictions (measured: mean gap at step 9 0.26 rad at 1, 0.027 at 2, 0.004 at 3;
/// at 4 only where the position margin clamps a prediction).
pub const DEFAULT_TIME_SCALE: u64 = 4;

/// One episode's outcome, as written to `outcomes.jsonl`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct EpisodeRecord {
    pub policy: &'static str,
    pub seed: u64,
    /// Trial id on the wire (planned runs; 0 for the in-process base runs).
    pub trial_id: u64,
    pub reached: bool,
    pub decisions: usize,
    pub min_distance_m: f64,
    /// Executed candidate per decision.
    pub chosen: Vec<u32>,
    /// Each decision as executed.
    pub trace: Vec<DecisionTrace>,
    /// The run's settings (the same in every line of a run; `--pool` refuses to mix them).
    pub settings: RunSettings,
    /// Whether the run passed its check ([`RunCheck::verdict`], the demo's exit status), and
    /// what decided it (the same in every line of a run; `--pool` refuses a failed run's).
    pub run_valid: bool,
    pub run_check: RunCheck,
}

impl EpisodeRecord {
    fn of(
        policy: &'static str,
        trial_id: u64,
        ep: &Episode,
        trace: Vec<DecisionTrace>,
        settings: &RunSettings,
        check: &RunCheck,
    ) -> Self {
        Self {
            policy,
            seed: ep.seed,
            trial_id,
            reached: ep.outcome.is_some_and(|o| o.reached()),
            decisions: ep.decisions,
            min_distance_m: ep.min_distance_m,
            chosen: trace.iter().map(|t| t.chosen).collect(),
            trace,
            settings: settings.clone(),
            run_valid: check.verdict().is_ok(),
            run_check: *check,
        }
    }
}

impl ReachDemo {
    /// The settings its outcomes depend on; `log_dir` holds the finished log of the run
    /// (weaverd's build).
    pub fn settings(&self, log_dir: &Path) -> Result<RunSettings, String> {
        Ok(RunSettings {
            alignment: self.alignment.clone(),
            time_scale: self.time_scale,
            deadline_s: self.deadline_s,
            model_sha256: file_sha256(&self.reach_dir.join("model/model.safetensors"))?,
            adapter_sha256: file_sha256(&self.adapter)?,
            weaverd_git_sha: logged_git_sha(log_dir).unwrap_or_else(|| "unknown".into()),
        })
    }
}

/// The `git_sha` of the `weaver.context` metadata of the first log file in `log_dir` (the
/// build of the weaverd that wrote it); read up to that record only.
pub fn logged_git_sha(log_dir: &Path) -> Option<String> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(log_dir)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    let mut file = std::io::BufReader::new(std::fs::File::open(files.first()?).ok()?);
    let mut sha = None;
    let _ = weaver_log::read::visit_reader(&mut file, false, &mut |r| match r {
        mcap::records::Record::Metadata(m) if m.name == "weaver.context" => {
            sha = m.metadata.get("git_sha").cloned();
            Err(weaver_log::read::LogReadError::Aborted("found".into()))
        }
        _ => Ok(()),
    });
    sha
}

/// The daemon configuration of a run (TOML), logging into `log_dir`.
pub fn daemon_config(demo: &ReachDemo, log_dir: &Path) -> String {
    let m = demo.reach_dir.join("model");
    format!(
        r#"# Written by weaver-demo --world reach.
[model]
config = "{config}"
weights = "{weights}"
norm_stats = "{norm}"

[adapter]
weights = "{adapter}"
command_mode = "adapter-positions"
# The simulated arm's clock (time scale {scale}): targets {step} ns apart, setpoints every {period} ns.
control_step_ns = {step}
setpoint_period_ns = {period}
# Its robot takes each setpoint at that period: not the 1 ms control-loop plugin.
simulated_clock = true

[planner]
max_candidates = 4
horizon_frames = 3
denoise_steps = 4
stagger = 0
deadline_margin_ms = 25.0
max_frame_age_ms = 600000.0
# The world reports one robot state per executed chunk, then waits for the next decision.
max_robot_state_age_ms = 600000.0
allow_degrade = false
action_alignment = "{alignment}"

[runtime]
worker_threads = {threads}

[log]
dir = "{log}"
log_latents = true
"#,
        config = m.join("config.yaml").display(),
        weights = m.join("model.safetensors").display(),
        norm = m.join("norm_stats_relabel.json").display(),
        adapter = demo.adapter.display(),
        scale = demo.time_scale,
        step = CONTROL_STEP_NS * demo.time_scale,
        period = 1_000_000 * demo.time_scale,
        alignment = demo.alignment,
        threads = demo.threads,
        log = log_dir.display(),
    )
}

/// The task embedding `task` `(1, 32)` of `task.safetensors`.
pub fn load_task(path: &Path) -> Result<Vec<f32>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let set = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let t = set
        .tensor("task")
        .map_err(|e| format!("{}: task: {e}", path.display()))?;
    if t.dtype() != safetensors::Dtype::F32 {
        return Err(format!(
            "{}: task is {:?}, expected F32",
            path.display(),
            t.dtype()
        ));
    }
    Ok(weaver_checkpoint::tensor::f32s_from_le(t.data()))
}

/// What a run measured.
#[derive(Debug, Clone)]
pub struct ReachReport {
    pub planned: Vec<EpisodeRecord>,
    pub base: Vec<EpisodeRecord>,
    pub daemon: DaemonStats,
    /// The base policy's executed steps against the adapter's predictions.
    pub base_tracking: TrackingStats,
    /// Base-policy decisions whose trajectory could not be planned, executed as a hold (the
    /// planned side's `fallback_unplannable`, which counts among `daemon.fallbacks`).
    pub base_unplannable: u64,
    pub planned_wall_s: f64,
    pub log_dir: PathBuf,
    pub daemon_exit: Option<i32>,
}

/// Runs the demo; prints progress and the result table to stdout.
pub fn run(demo: &ReachDemo) -> Result<ReachReport, String> {
    std::fs::create_dir_all(&demo.out).map_err(|e| format!("{}: {e}", demo.out.display()))?;
    // An earlier run's outcomes must not stay beside this run's log, to be pooled as if they
    // were this run's, when this run fails before writing its own.
    let outcomes = demo.out.join("outcomes.jsonl");
    match std::fs::remove_file(&outcomes) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            return Err(format!("{}: {e}", outcomes.display()))
        }
        _ => {}
    }
    let log_dir = demo.out.join("mcap");
    crate::fresh_log_dir(&log_dir)?;
    let config_path = demo.out.join("weaverd-reach.toml");
    std::fs::write(&config_path, daemon_config(demo, &log_dir))
        .map_err(|e| format!("{}: {e}", config_path.display()))?;
    let mut world = ReachWorld::load(
        &demo.adapter,
        &demo.reach_dir.join("model/norm_stats_relabel.json"),
        &demo.reach_dir.join("texture.safetensors"),
    )?;
    let task = load_task(&demo.reach_dir.join("model/task.safetensors"))?;
    // The base policy's setpoints: the daemon's executor from the same file.
    let mut arm = LocalSetpoints::from_config(&config_path)?;
    let control_step_ns = arm.control_step_ns;
    let domain = format!("reach_{}", std::process::id());
    let ipc = WeaverIpc::new(&domain).map_err(|e| e.to_string())?;
    let node = ipc
        .node::<ipc::Service>("weaver-demo")
        .map_err(|e| e.to_string())?;
    let status = ipc
        .subscriber::<ipc::Service, Status>(&node, Stream::Status)
        .map_err(|e| e.to_string())?;
    println!(
        "weaver-demo --world reach: {} episodes from seed {}, action_alignment {}, domain {domain}, log {}",
        demo.episodes,
        demo.seed,
        demo.alignment,
        log_dir.display()
    );
    let mut daemon = Proc::spawn(
        &demo.weaverd,
        &[
            "--config".into(),
            config_path.display().to_string(),
            "--domain".into(),
            domain.clone(),
        ],
        &demo.out,
        "weaverd",
    );
    let up = Instant::now();
    loop {
        if up.elapsed() > Duration::from_secs(180) {
            return Err(format!("weaverd did not come up:\n{}", daemon.stderr()));
        }
        if let Ok(Some(code)) = daemon.child.try_wait() {
            return Err(format!("weaverd exited ({code}):\n{}", daemon.stderr()));
        }
        if let Ok(Some(_)) = status.receive() {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut link = Link::open(&domain, &task, Duration::from_secs_f64(demo.deadline_s))?;
    // Let the daemon take the task before the first batch refers to it.
    std::thread::sleep(Duration::from_millis(200));
    let mut stats = DaemonStats::default();
    let mut planned = Vec::with_capacity(demo.episodes);
    let start = Instant::now();
    for e in 0..demo.episodes {
        let seed = demo.seed + e as u64;
        let trial_id = e as u64 + 1;
        let planned_run = run_planned(
            &mut world,
            &mut link,
            seed,
            trial_id,
            control_step_ns,
            &mut stats,
        );
        let (ep, trace) = match planned_run {
            Ok(r) => r,
            Err(err) => {
                daemon.signal(libc::SIGTERM);
                let _ = daemon.wait_timeout(Duration::from_secs(30));
                return Err(format!("episode {e}: {err}\n{}", daemon.stderr()));
            }
        };
        planned.push((trial_id, ep, trace));
        let hits = planned
            .iter()
            .filter(|r| r.1.outcome.is_some_and(|o| o.reached()))
            .count();
        print!(
            "\r planned: episode {:4}/{} | reached {hits:4} ({:5.1} %) | decisions {} ({:.1}/s) | fallbacks {}   ",
            e + 1,
            demo.episodes,
            100.0 * hits as f64 / planned.len() as f64,
            stats.decisions,
            stats.decisions as f64 / start.elapsed().as_secs_f64().max(1e-3),
            stats.fallbacks
        );
        let _ = std::io::stdout().flush();
    }
    let planned_wall_s = start.elapsed().as_secs_f64();
    println!();
    drop(link);
    daemon.signal(libc::SIGTERM);
    let daemon_exit = daemon.wait_timeout(Duration::from_secs(60));
    let settings = demo.settings(&log_dir)?;
    let mut base_runs = Vec::with_capacity(demo.episodes);
    let mut base_tracking = TrackingStats::default();
    for e in 0..demo.episodes {
        let seed = demo.seed + e as u64;
        let (ep, trace) = run_local(
            &mut world,
            Some(&mut arm),
            seed,
            &mut base_tracking,
            |_, _| 0,
        )?;
        base_runs.push((ep, trace));
    }
    // Every line says whether the run it belongs to is valid, decided before it is written.
    let check = RunCheck {
        daemon_exit,
        fallbacks: stats.fallbacks,
        late: stats.late,
        base_unplannable: arm.unplannable(),
    };
    let planned: Vec<EpisodeRecord> = planned
        .into_iter()
        .map(|(trial_id, ep, trace)| {
            EpisodeRecord::of("planned", trial_id, &ep, trace, &settings, &check)
        })
        .collect();
    let base: Vec<EpisodeRecord> = base_runs
        .into_iter()
        .map(|(ep, trace)| EpisodeRecord::of("base", 0, &ep, trace, &settings, &check))
        .collect();
    let mut file = std::fs::File::create(&outcomes).map_err(|e| e.to_string())?;
    for r in planned.iter().chain(&base) {
        writeln!(file, "{}", serde_json::to_string(r).unwrap_or_default())
            .map_err(|e| e.to_string())?;
    }
    Ok(ReachReport {
        planned,
        base,
        daemon: stats,
        base_tracking,
        base_unplannable: arm.unplannable(),
        planned_wall_s,
        log_dir,
        daemon_exit,
    })
}

impl ReachReport {
    /// Whether the run is a valid comparison (the demo's exit status): the daemon exited
    /// cleanly and neither side executed anything but its policy's choice, on time: no planned
    /// decision was a fallback or late, and no base decision became a hold. Otherwise what
    /// went wrong.
    pub fn check(&self) -> Result<(), String> {
        self.run_check().verdict()
    }

    /// The counters [`Self::check`] decides by.
    pub fn run_check(&self) -> RunCheck {
        RunCheck {
            daemon_exit: self.daemon_exit,
            fallbacks: self.daemon.fallbacks,
            late: self.daemon.late,
            base_unplannable: self.base_unplannable,
        }
    }
}

/// The result table.
pub fn render(demo: &ReachDemo, r: &ReachReport) -> String {
    let n = r.planned.len();
    let hits = |v: &[EpisodeRecord]| v.iter().filter(|e| e.reached).count();
    let (pp, pi) = rate_with_interval(hits(&r.planned), n);
    let (bp, bi) = rate_with_interval(hits(&r.base), n);
    let flags = |v: &[EpisodeRecord]| v.iter().map(|e| e.reached).collect::<Vec<_>>();
    let (diff, se) = paired_difference(&flags(&r.planned), &flags(&r.base));
    let mut lat = r.daemon.latency_ms.clone();
    lat.sort_by(f64::total_cmp);
    let p = |q: f64| {
        if lat.is_empty() {
            f64::NAN
        } else {
            percentile(&lat, q)
        }
    };
    let d = &r.daemon;
    format!(
        "reach world, {n} episodes (seeds {}..={}), best of 4, action_alignment {}\n\
         | policy | reached | success (95 % interval) |\n\
         |---|---|---|\n\
         | base policy (candidate 0) | {}/{n} | {:.1} % (±{:.1}) |\n\
         | weaverd planning over iceoryx2 | {}/{n} | {:.1} % (±{:.1}) |\n\
         difference planned − base (paired): {:+.1} points, {}\n\
         decisions: {} ({:.1}/s in lockstep), fallbacks {}, late {}, chosen index 0:{} 1:{} 2:{} 3:{}; \
         base policy: {} decisions, unplannable (held) {}\n\
         decision latency (received → published): p50 {:.1} ms, p90 {:.1} ms, p99 {:.1} ms, max {:.1} ms\n\
         arm clock ×{} (targets {:.1} ms apart): executed setpoints vs the adapter's predicted positions, max over joints per step: \
         planned max {:.2e} rad, mean {:.2e} rad; base max {:.2e} rad, mean {:.2e} rad; \
         predictions clamped to the planned range in {} + {} of {} + {} steps (by ≤ {:.3} rad)\n",
        demo.seed,
        demo.seed + n.saturating_sub(1) as u64,
        demo.alignment,
        hits(&r.base),
        100.0 * bp,
        100.0 * bi,
        hits(&r.planned),
        100.0 * pp,
        100.0 * pi,
        100.0 * diff,
        standard_error_text(diff, se, 1),
        d.decisions,
        d.decisions as f64 / r.planned_wall_s.max(1e-9),
        d.fallbacks,
        d.late,
        d.chosen[0],
        d.chosen[1],
        d.chosen[2],
        d.chosen[3],
        r.base.iter().map(|e| e.decisions).sum::<usize>(),
        r.base_unplannable,
        p(50.0),
        p(90.0),
        p(99.0),
        lat.last().copied().unwrap_or(f64::NAN),
        demo.time_scale,
        (CONTROL_STEP_NS * demo.time_scale) as f64 / 1e6,
        d.tracking.max_gap_rad,
        d.tracking.mean_gap_rad(),
        r.base_tracking.max_gap_rad,
        r.base_tracking.mean_gap_rad(),
        d.tracking.clamped_steps,
        r.base_tracking.clamped_steps,
        d.tracking.steps,
        r.base_tracking.steps,
        d.tracking.max_clamp_rad.max(r.base_tracking.max_clamp_rad),
    )
}

/// The audit summary of the run's log (per trial).
pub fn audit(log_dir: &Path) -> Result<String, String> {
    let files = crate::audit::load_digests(&[log_dir.to_path_buf()], ReadOptions::strict())
        .map_err(|e| format!("reading the log: {e}"))?;
    Ok(crate::audit::summary::render(
        &crate::audit::summary::summarize(&files),
    ))
}

#[cfg(test)]
#[path = "demo_tests.rs"]
mod tests;
