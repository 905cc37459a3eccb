//! `weaver-stress`: runs `weaverd` and `weaver-sim` as separate processes under one fault at a
//! time (CPU hogs, bursts, deadlines shorter than the compute, a throttled log disk, client and
//! daemon SIGKILLs, malformed batches) and judges each run by the deadline contract: every batch
//! gets exactly one decision, in the simulator's hands by its deadline, while a daemon is up, and
//! every decision record handed to the logger is in the MCAP file or counted as dropped; a run
//! must have sent batches and produced its fault ([`judge`]).
//!
//! Each scenario gets its own iceoryx2 domain (`stress_<pid>_<scenario>`), so runs never see each
//! other's services, and its own output directory `<out>/<scenario>/` (daemon config, process
//! output, MCAP files per daemon instance in `daemon-<n>/`).

pub mod hogs;
pub mod judge;
pub mod logcheck;
pub mod observe;
pub mod options;
pub mod table;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::harness::{rss_kib, Proc};
use crate::sim::stats::DecisionStats;
pub use hogs::hog;
use observe::{accumulate, missing_seqs, parse_sim_output, SimOutput, StatusWatch};
pub use options::check_options;
use table::Row;

/// One fault (or none) applied during a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scenario {
    Nominal,
    CpuHogs,
    Burst,
    TightDeadlines,
    SlowLogDisk,
    ClientRestart,
    DaemonRestart,
    Malformed,
}

impl Scenario {
    pub const ALL: [Scenario; 8] = [
        Scenario::Nominal,
        Scenario::CpuHogs,
        Scenario::Burst,
        Scenario::TightDeadlines,
        Scenario::SlowLogDisk,
        Scenario::ClientRestart,
        Scenario::DaemonRestart,
        Scenario::Malformed,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Scenario::Nominal => "nominal",
            Scenario::CpuHogs => "cpu-hogs",
            Scenario::Burst => "burst",
            Scenario::TightDeadlines => "tight-deadlines",
            Scenario::SlowLogDisk => "slow-log-disk",
            Scenario::ClientRestart => "client-restart",
            Scenario::DaemonRestart => "daemon-restart",
            Scenario::Malformed => "malformed",
        }
    }

    pub fn from_name(name: &str) -> Option<Scenario> {
        Scenario::ALL.iter().copied().find(|s| s.name() == name)
    }
}

/// Batches per policy tick in `burst`.
pub const BURST_BATCHES: u64 = 10;
/// Deadline of `tight-deadlines` [ms]: far below one decision's compute.
pub const TIGHT_DEADLINE_MS: f64 = 50.0;
/// Every n-th batch malformed in `malformed` …
pub const MALFORMED_EVERY: u64 = 2;
/// … at a batch per frame (5 Hz): a 3 s run sends 7, so every kind of damage at least twice.
pub const MALFORMED_FRAMES_PER_BATCH: u64 = 1;
/// `slow-log-disk`: the logger stalls this long before each flush [ms] …
pub const SLOW_LOG_DELAY_MS: u64 = 3000;
/// … with this few decision slots, so a stall overflows the queues within seconds.
pub const SLOW_LOG_QUEUE: u64 = 2;

/// How a stress run is set up.
#[derive(Debug, Clone)]
pub struct StressConfig {
    pub weaverd: PathBuf,
    pub sim: PathBuf,
    /// Program and arguments of one CPU hog (a busy loop that exits on its own eventually).
    pub hog: (PathBuf, Vec<String>),
    /// Base daemon configuration (TOML); each scenario writes an adjusted copy.
    pub daemon_config: PathBuf,
    pub out: PathBuf,
    /// Simulator run time per scenario [s].
    pub seconds: f64,
    pub candidates: usize,
    /// Batch deadline [ms] (all scenarios except tight-deadlines).
    pub deadline_ms: f64,
    /// weaverd `--margin-ms` / `--threads` overrides.
    pub margin_ms: Option<f64>,
    pub threads: Option<usize>,
    /// Longest wait for a daemon to load and warm up.
    pub startup_timeout: Duration,
}

/// Writes the daemon config of `scenario` into `dir`: the base file with its relative paths made
/// absolute and the scenario's log settings.
fn write_daemon_config(base: &Path, dir: &Path, scenario: Scenario) -> Result<PathBuf, String> {
    let text = std::fs::read_to_string(base).map_err(|e| format!("{}: {e}", base.display()))?;
    let mut table: toml::Table = text
        .parse()
        .map_err(|e| format!("{}: {e}", base.display()))?;
    let base_dir = base.parent().unwrap_or(Path::new("."));
    for (section, key) in [
        ("model", "config"),
        ("model", "weights"),
        ("model", "norm_stats"),
        ("adapter", "weights"),
    ] {
        if let Some(toml::Value::String(p)) = table.get_mut(section).and_then(|s| s.get_mut(key)) {
            if Path::new(p.as_str()).is_relative() {
                *p = base_dir.join(&*p).display().to_string();
            }
        }
    }
    if scenario == Scenario::SlowLogDisk {
        let log = table
            .entry("log")
            .or_insert_with(|| toml::Value::Table(Default::default()));
        if let Some(log) = log.as_table_mut() {
            log.insert(
                "simulate_write_delay_ms".into(),
                (SLOW_LOG_DELAY_MS as i64).into(),
            );
            log.insert("queue_capacity".into(), (SLOW_LOG_QUEUE as i64).into());
        }
    }
    let path = dir.join("weaverd.toml");
    std::fs::write(&path, table.to_string()).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(path)
}

/// A running daemon instance and where its log goes.
struct Daemon {
    proc: Proc,
    log_dir: PathBuf,
    started_ns: u64,
    rss_start_kib: u64,
}

struct Run<'a> {
    cfg: &'a StressConfig,
    scenario: Scenario,
    dir: PathBuf,
    domain: String,
    config_path: PathBuf,
    watch: StatusWatch,
    daemons_started: usize,
}

impl Run<'_> {
    fn start_daemon(&mut self, previous_started_ns: Option<u64>) -> Result<Daemon, String> {
        self.daemons_started += 1;
        let n = self.daemons_started;
        let log_dir = self.dir.join(format!("daemon-{n}"));
        let mut args = vec![
            "--config".to_string(),
            self.config_path.display().to_string(),
            "--domain".into(),
            self.domain.clone(),
            "--log-dir".into(),
            log_dir.display().to_string(),
            "--max-candidates".into(),
            self.cfg.candidates.to_string(),
        ];
        if let Some(m) = self.cfg.margin_ms {
            args.extend(["--margin-ms".into(), m.to_string()]);
        }
        if let Some(t) = self.cfg.threads {
            args.extend(["--threads".into(), t.to_string()]);
        }
        let mut proc = Proc::spawn(&self.cfg.weaverd, &args, &self.dir, &format!("weaverd-{n}"));
        let status =
            self.watch
                .wait_for_daemon(previous_started_ns, self.cfg.startup_timeout, || {
                    matches!(proc.child.try_wait(), Ok(Some(_)))
                });
        let Some(status) = status else {
            let err = proc.stderr();
            proc.crash();
            return Err(format!("weaverd #{n} did not come up: {err}"));
        };
        let rss_start_kib = rss_kib(proc.child.id()).unwrap_or(0);
        Ok(Daemon {
            proc,
            log_dir,
            started_ns: status.started_ns,
            rss_start_kib,
        })
    }

    fn sim_args(&self, seconds: f64) -> Vec<String> {
        let deadline = if self.scenario == Scenario::TightDeadlines {
            TIGHT_DEADLINE_MS
        } else {
            self.cfg.deadline_ms
        };
        let mut args = vec![
            "--domain".to_string(),
            self.domain.clone(),
            "--seconds".into(),
            seconds.to_string(),
            "--candidates".into(),
            self.cfg.candidates.to_string(),
            "--deadline-ms".into(),
            deadline.to_string(),
            "--json".into(),
        ];
        match self.scenario {
            Scenario::Burst => args.extend(["--burst".into(), BURST_BATCHES.to_string()]),
            Scenario::Malformed => args.extend([
                "--malformed-every".into(),
                MALFORMED_EVERY.to_string(),
                "--frames-per-batch".into(),
                MALFORMED_FRAMES_PER_BATCH.to_string(),
            ]),
            _ => {}
        }
        args
    }

    fn spawn_sim(&self, seconds: f64, label: &str) -> Proc {
        Proc::spawn(&self.cfg.sim, &self.sim_args(seconds), &self.dir, label)
    }

    /// Waits for a simulator that runs for `seconds`, showing the scenario's progress (elapsed
    /// seconds and what the daemon's status stream says so far) on stderr while it runs, the
    /// way [`crate::progress`] decides; a long scenario would otherwise show nothing for minutes.
    fn wait_sim(&mut self, sim: &mut Proc, seconds: f64) -> Option<i32> {
        let label = format!("weaver-stress {}", self.scenario.name());
        let mut progress =
            crate::progress::Progress::new(&label, "s", seconds.ceil().max(1.0) as u64);
        let started = Instant::now();
        let timeout = self.sim_timeout(seconds);
        let watch = &mut self.watch;
        let code = sim.wait_timeout_ticking(timeout, || {
            let item = watch
                .latest()
                .map(|s| observe::progress_item(&s))
                .unwrap_or_default();
            progress.set(started.elapsed().as_secs(), &item);
        });
        progress.finish();
        code
    }

    /// How long a simulator of `seconds` may take before it counts as hung.
    fn sim_timeout(&self, seconds: f64) -> Duration {
        Duration::from_secs_f64(seconds + 60.0)
    }
}

/// Sleeps until `deadline`.
fn sleep_until(deadline: Instant) {
    let now = Instant::now();
    if deadline > now {
        std::thread::sleep(deadline - now);
    }
}

/// Checks a simulator's exit: 0 = all served, 1 = it saw late, lost or unexpected decisions
/// (judged from its output here), anything else is a failure of its own.
fn sim_exit(code: Option<i32>, label: &str, stderr: &str, row: &mut Row) {
    match code {
        Some(0) | Some(1) => {}
        Some(c) => row
            .problems
            .push(format!("{label} exited {c}: {}", stderr.trim())),
        None => row.problems.push(format!("{label} hung (killed)")),
    }
}

/// Runs one scenario to completion. `Err` = it could not be set up (a daemon that never came up).
pub fn run_scenario(cfg: &StressConfig, scenario: Scenario) -> Result<Row, String> {
    let dir = cfg.out.join(scenario.name());
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let domain = format!(
        "stress_{}_{}",
        std::process::id(),
        scenario.name().replace('-', "_")
    );
    let config_path = write_daemon_config(&cfg.daemon_config, &dir, scenario)?;
    let watch = StatusWatch::open(&domain)?;
    let mut run = Run {
        cfg,
        scenario,
        dir,
        domain,
        config_path,
        watch,
        daemons_started: 0,
    };
    let mut row = Row {
        scenario: scenario.name().into(),
        deadline_ms: if scenario == Scenario::TightDeadlines {
            TIGHT_DEADLINE_MS
        } else {
            cfg.deadline_ms
        },
        ..Row::default()
    };
    let mut daemon = run.start_daemon(None)?;
    // One busy loop pinned to every CPU this process may use, so the daemon's compute CPUs
    // (`[runtime] compute_cpus`, a subset of them) are contended whatever the machine's size:
    // two unpinned loops loaded them only on a machine of two CPUs.
    let hog_cpus: Vec<usize> = if scenario == Scenario::CpuHogs {
        crate::cpuload::allowed_cpus()
    } else {
        Vec::new()
    };
    let hogs_started = Instant::now();
    let mut hogs: Vec<Proc> = hog_cpus
        .iter()
        .map(|cpu| {
            let mut args = cfg.hog.1.clone();
            args.extend(["--cpu".to_string(), cpu.to_string()]);
            Proc::spawn(&cfg.hog.0, &args, &run.dir, &format!("hog-{cpu}"))
        })
        .collect();
    let mut stderrs: Vec<(String, String)> = Vec::new();
    let mut stats = DecisionStats::default();
    match scenario {
        Scenario::ClientRestart => {
            client_restart(&mut run, &mut row, &mut stats, &mut stderrs);
        }
        Scenario::DaemonRestart => {
            daemon = daemon_restart(&mut run, daemon, &mut row, &mut stats, &mut stderrs)?;
        }
        _ => {
            let mut sim = run.spawn_sim(cfg.seconds, "sim");
            let code = run.wait_sim(&mut sim, cfg.seconds);
            sim_exit(code, "weaver-sim", &sim.stderr(), &mut row);
            let out = parse_sim_output(&sim.stdout());
            count_served(&out, &mut row, &mut stats);
            stderrs.push(("weaver-sim".into(), sim.stderr()));
        }
    }
    row.rss_start_kib = daemon.rss_start_kib;
    row.rss_end_kib = rss_kib(daemon.proc.child.id()).unwrap_or(0);
    hogs::check_hogs(&mut hogs, &hog_cpus, hogs_started.elapsed(), &mut row);
    drop(hogs);
    for cpu in hog_cpus {
        let err = std::fs::read_to_string(run.dir.join(format!("hog-{cpu}.stderr")));
        stderrs.push((format!("hog-{cpu}"), err.unwrap_or_default()));
    }
    finish_daemon(&mut daemon, &mut row);
    stderrs.push((
        format!("weaverd-{}", run.daemons_started),
        daemon.proc.stderr(),
    ));
    for (label, err) in &stderrs {
        if observe::panicked(err) {
            row.panicked = true;
            row.problems.push(format!("{label} panicked"));
        }
    }
    row.stats = stats;
    judge::judge(scenario, &mut row);
    Ok(row)
}

/// Adds one simulator's decisions and its batches without one (as lost) to the row.
fn count_served(out: &SimOutput, row: &mut Row, stats: &mut DecisionStats) {
    accumulate(stats, &out.decisions);
    match out.summary {
        Some(s) => {
            stats.batches_sent += s.batches;
            stats.malformed_sent += s.malformed;
            for (total, n) in stats.malformed_by_kind.iter_mut().zip(s.malformed_kinds) {
                *total += n;
            }
            stats.unexpected += s.unexpected;
            stats.foreign += s.foreign;
            row.lost += missing_seqs(s.batches, &out.decisions).len() as u64;
        }
        None => row
            .problems
            .push("weaver-sim printed no summary".to_string()),
    }
}

/// SIGKILLs the first client halfway, starts a second one for the rest of the time.
fn client_restart(
    run: &mut Run<'_>,
    row: &mut Row,
    stats: &mut DecisionStats,
    stderrs: &mut Vec<(String, String)>,
) {
    let seconds = run.cfg.seconds;
    let start = Instant::now();
    // The first client runs "forever": it dies by SIGKILL, not by its own end.
    let mut first = run.spawn_sim(seconds + 600.0, "sim-1");
    sleep_until(start + Duration::from_secs_f64(seconds / 2.0));
    first.crash();
    let killed = parse_sim_output(&first.stdout());
    accumulate(stats, &killed.decisions);
    stats.batches_sent += killed.decisions.len() as u64;
    stderrs.push(("weaver-sim-1".into(), first.stderr()));
    row.notes.push(format!(
        "client SIGKILLed after {:.1} s with {} decisions received; the batches it had in flight \
         cannot be accounted (their decisions went to a dead client)",
        start.elapsed().as_secs_f64(),
        killed.decisions.len()
    ));
    let rest = (seconds / 2.0).max(1.0);
    let mut second = run.spawn_sim(rest, "sim-2");
    let code = run.wait_sim(&mut second, rest);
    sim_exit(code, "weaver-sim-2", &second.stderr(), row);
    let out = parse_sim_output(&second.stdout());
    if out.decisions.is_empty() {
        row.problems
            .push("the restarted client got no decision".into());
    }
    count_served(&out, row, stats);
    stderrs.push(("weaver-sim-2".into(), second.stderr()));
}

/// SIGKILLs the daemon a third of the way in and starts a fresh one while the simulator keeps
/// publishing. Batches between the last decision of the killed daemon and the first of the new
/// one (the one in flight at the kill and those sent while it was down) are lost *while the
/// daemon was down*: reported apart, not a failure. Any other batch without a decision is.
fn daemon_restart(
    run: &mut Run<'_>,
    mut first: Daemon,
    row: &mut Row,
    stats: &mut DecisionStats,
    stderrs: &mut Vec<(String, String)>,
) -> Result<Daemon, String> {
    let seconds = run.cfg.seconds;
    // Room for the restart (model load and warm-up) on top of the nominal run time.
    let sim_seconds = seconds + run.cfg.startup_timeout.as_secs_f64().min(8.0);
    let start = Instant::now();
    let mut sim = run.spawn_sim(sim_seconds, "sim");
    // Kill only once the first daemon has served something (so "before" is not empty).
    let kill_at = start + Duration::from_secs_f64(seconds / 3.0);
    while Instant::now() < kill_at + Duration::from_secs(30)
        && (Instant::now() < kill_at || observe::decisions_so_far(&sim.stdout()) == 0)
    {
        std::thread::sleep(Duration::from_millis(20));
    }
    first.proc.crash();
    let killed_at = start.elapsed().as_secs_f64();
    stderrs.push(("weaverd-1".into(), first.proc.stderr()));
    // Let the simulator take (and print) what the dead daemon had already published before a
    // new daemon exists: every decision printed by now is the old daemon's.
    std::thread::sleep(Duration::from_millis(300));
    let before = observe::decisions_so_far(&sim.stdout());
    let second = run.start_daemon(Some(first.started_ns))?;
    row.notes.push(crashed_log_note(&first.log_dir));
    let up_at = start.elapsed().as_secs_f64();
    let code = run.wait_sim(&mut sim, sim_seconds);
    sim_exit(code, "weaver-sim", &sim.stderr(), row);
    let out = parse_sim_output(&sim.stdout());
    stderrs.push(("weaver-sim".into(), sim.stderr()));
    accumulate(stats, &out.decisions);
    let (old, new) = out.decisions.split_at(before.min(out.decisions.len()));
    let last_old = old.iter().map(|d| d.batch_seq).max().unwrap_or(0);
    let first_new = new.iter().map(|d| d.batch_seq).min();
    if first_new.is_none() {
        row.problems
            .push("the restarted daemon published no decision".into());
    }
    match out.summary {
        Some(s) => {
            stats.batches_sent += s.batches;
            stats.unexpected += s.unexpected;
            stats.foreign += s.foreign;
            for seq in missing_seqs(s.batches, &out.decisions) {
                if seq > last_old && first_new.is_none_or(|f| seq < f) {
                    row.lost_daemon_down += 1;
                } else {
                    row.lost += 1;
                }
            }
        }
        None => row.problems.push("weaver-sim printed no summary".into()),
    }
    row.notes.push(format!(
        "weaverd SIGKILLed at {killed_at:.1} s, the new one served from {up_at:.1} s; {} batches \
         lost while the daemon was down (in flight at the kill or sent before the restart) are \
         not failures, lost batches of a running daemon are",
        row.lost_daemon_down
    ));
    Ok(second)
}

/// What a SIGKILLed daemon's unfinished log still holds (read leniently, up to its torn tail).
fn crashed_log_note(dir: &Path) -> String {
    use weaver_log::read::{read_log, ReadOptions};
    let lenient = ReadOptions {
        strict: false,
        frames: false,
        tasks: false,
    };
    let mut records = 0;
    let mut files = 0;
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        if path.to_string_lossy().ends_with(".mcap.partial") {
            files += 1;
            if let Ok(f) = read_log(&path, lenient) {
                records += f.decisions.len();
            }
        }
    }
    format!(
        "the killed daemon left {files} unfinished log file(s) holding {records} decision records \
         up to its last flush (not part of the log balance)"
    )
}

/// SIGTERM, wait for a clean exit, then balance the daemon's counters against its MCAP files.
fn finish_daemon(daemon: &mut Daemon, row: &mut Row) {
    daemon.proc.signal(libc::SIGTERM);
    let code = daemon.proc.wait_timeout(Duration::from_secs(60));
    if code != Some(0) {
        row.problems.push(format!(
            "weaverd did not stop cleanly on SIGTERM (exit {code:?})"
        ));
    }
    let check = logcheck::check_log_dir(&daemon.log_dir);
    row.log_records = check.records;
    row.log_dropped_decisions = check.dropped_decisions.unwrap_or(0);
    match observe::daemon_final(&daemon.proc.stderr()) {
        Some(fin) => {
            row.log_dropped = fin.log_dropped;
            if fin.late > 0 {
                row.problems
                    .push(format!("weaverd reports {} late decisions", fin.late));
            }
            row.log_error = check.verdict(&fin).err();
        }
        None => row.log_error = Some("weaverd printed no final counters".into()),
    }
    if let Some(e) = &row.log_error {
        row.problems.push(format!("decision log: {e}"));
    }
}
