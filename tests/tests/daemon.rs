//! weaverd as a real process over real iceoryx2 services: decisions equal the in-process model's,
//! deadlines are honoured with on-time fallbacks, bad batches get typed fallbacks while later ones
//! are served, and both a client and the daemon recover from SIGKILL.
//!
//! Robust on a loaded machine by construction: the tests wait for the daemon's own counters
//! (bounded waits that only turn a hang into a failure), never for a fixed time, and the deadline
//! test derives its window from the compute time the daemon reports, with a margin of seconds.

use std::time::Duration;

use core::sync::atomic::AtomicBool;
use daemon::config::DaemonConfig;
use daemon::planner::backend::{PlanBackend, PlanJob, PlanResult};
use daemon::planner::scheduler::decision_seed;
use shm_types::limits::STATE_DIM;
use shm_types::services::{monotonic_ns, WeaverIpc};
use shm_types::wire::WireMessage;
use shm_types::{CandidateBatch, DecisionReason, LatentFrame, LogState, Status, TaskEmbedding};
use tests::{assets, program, scratch_dir, spawn_daemon, Client, Proc};
use tools::sim::synth::{fill_batch, fill_frame, fill_task, FrameLayout, HOME_Q_RAD};

const TASK_DIM: usize = 32;
const INSTRUCTION: u64 = 11;
const SEED: u64 = 99;

fn frame(seq: u64) -> Box<LatentFrame> {
    let mut f = LatentFrame::boxed_zeroed();
    let mut q = HOME_Q_RAD;
    q[0] += 0.01 * seq as f64; // distinct states per frame
    fill_frame(
        &mut f,
        FrameLayout::default(),
        SEED,
        seq,
        monotonic_ns(),
        &q,
        0.1 * seq as f64,
    );
    f
}

fn task() -> Box<TaskEmbedding> {
    let mut t = TaskEmbedding::boxed_zeroed();
    fill_task(
        &mut t,
        1,
        INSTRUCTION,
        "stack the blocks",
        TASK_DIM,
        monotonic_ns(),
    );
    t
}

fn batch(
    seq: u64,
    frame_seq: u64,
    candidates: usize,
    deadline_in: Duration,
) -> Box<CandidateBatch> {
    let mut b = CandidateBatch::boxed_zeroed();
    let now = monotonic_ns();
    fill_batch(
        &mut b,
        seq,
        frame_seq,
        INSTRUCTION,
        candidates,
        15,
        now + deadline_in.as_nanos() as u64,
        now,
        &HOME_Q_RAD,
        SEED,
    );
    b
}

/// Waits until the daemon's status satisfies `done` and returns it. The bound turns a hang into a
/// failure; nothing is asserted about how long it took.
fn wait_status(client: &Client, what: &str, done: impl Fn(&Status) -> bool) -> Status {
    let end = std::time::Instant::now() + Duration::from_secs(120);
    loop {
        if let Some(s) = client.latest_status(Duration::from_millis(200)) {
            if done(&s) {
                return s;
            }
        }
        assert!(
            std::time::Instant::now() < end,
            "daemon status never showed {what}"
        );
    }
}

/// Publishes task + frames `first..=last` (the frame buffer holds 4) and waits until the daemon
/// has taken all of them (`frames` counted by a daemon started `already` frames ago).
fn send_frames(client: &Client, first: u64, last: u64, already: u64) {
    client.send_task(&task());
    for seq in first..=last {
        client.send_frame(&frame(seq));
    }
    let n = already + last + 1 - first;
    wait_status(client, "the frames and the task taken", |s| {
        s.frames_received >= n && s.tasks_received >= 1
    });
}

/// Publishes task + frames 1..=n and waits until the daemon has taken them.
fn send_context(client: &Client, frames: u64) {
    send_frames(client, 1, frames, 0);
}

/// Each test runs its own daemon; run them one at a time so one test's compute does not eat the
/// others' deadline margins on a 2-core machine.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn start(label: &str, extra: &[&str]) -> (WeaverIpc, Client, Proc) {
    start_as(label, extra, Client::open)
}

/// [`start`] with the test's client opened by `open` ([`Client::watch`] when another process
/// publishes the inputs: each stream admits one publisher).
fn start_as(
    label: &str,
    extra: &[&str],
    open: fn(&WeaverIpc) -> Client,
) -> (WeaverIpc, Client, Proc) {
    let ipc = WeaverIpc::unique_for_test(label);
    let client = open(&ipc);
    let dir = scratch_dir(label);
    let daemon = spawn_daemon(&ipc.domain, &dir, "weaverd", extra);
    assert!(
        client.wait_for_daemon(Duration::from_secs(60)),
        "daemon did not come up: {}",
        daemon.stderr()
    );
    (ipc, client, daemon)
}

#[test]
fn decisions_across_processes_equal_the_in_process_model_on_the_same_inputs() {
    let _serial = serial();
    let (_ipc, client, daemon) = start("equal", &["--max-candidates", "2"]);
    send_context(&client, 3);
    client.send_batch(&batch(1, 3, 2, Duration::from_secs(60)));
    let d = client
        .next_decision(Duration::from_secs(60))
        .unwrap_or_else(|| panic!("no decision: {}", daemon.stderr()));
    assert_eq!(d.reason(), Some(DecisionReason::Best));
    assert_eq!(
        (d.batch_seq, d.frame_seq, d.evaluated_candidates),
        (1, 3, 2)
    );

    // The same decision in this process, with the context the reference planner picks for head = 3
    // committed frames: memory R[max(0, 3 − (6 − j)·5)] = R[0] ×6, history R[1], R[2], zero
    // executed actions, candidates starting from the conditioned frame's state.
    let mut config = DaemonConfig::from_file(&assets().join("weaverd-tiny.toml")).unwrap();
    config.planner.max_candidates = 2;
    let seed = decision_seed(config.planner.noise_seed, 1);
    let mut loaded = daemon::app::load(config).unwrap();
    let layout = loaded.layout;
    let n = layout.frame_latents();
    let mut job = PlanJob::new(&layout);
    *job.batch = *batch(1, 3, 2, Duration::from_secs(60));
    let normalise = |s: &[f32; STATE_DIM], out: &mut [f32]| {
        for k in 0..STATE_DIM {
            out[k] = (s[k] - loaded.state_mean[k]) / (loaded.state_std[k] + 1e-8);
        }
    };
    let frames: Vec<Box<LatentFrame>> = (1..=3).map(frame).collect();
    for j in 0..6 {
        job.memory_latents[j * n..(j + 1) * n].copy_from_slice(&frames[0].latents[..n]);
        normalise(&frames[0].state, &mut job.memory_states[j * 8..(j + 1) * 8]);
    }
    for (j, f) in frames[1..].iter().enumerate() {
        job.history_latents[j * n..(j + 1) * n].copy_from_slice(&f.latents[..n]);
        normalise(&f.state, &mut job.history_states[j * 8..(j + 1) * 8]);
    }
    job.task.copy_from_slice(task().embedding());
    job.start_state = frames[2].state;
    job.seed = seed;
    job.candidates = 2;
    job.denoise_steps = 4;
    let mut expected = PlanResult::default();
    loaded
        .backend
        .plan(&job, &AtomicBool::new(false), &mut expected)
        .unwrap();
    assert_eq!(d.noise_seed, seed);
    assert_eq!(d.chosen_index as usize, expected.best);
    for c in 0..2 {
        assert_eq!(
            d.advantages[c].to_bits(),
            expected.advantages[c].to_bits(),
            "advantage {c}"
        );
    }
    assert!(d.trajectory.n_samples > 0);

    // Anchors independent of the backend call above:
    // 1. The daemon's weights and config are the reference fixture's, whose forward, rollouts,
    //    heads and advantages `model_golden` checks against the reference's own numbers.
    let fixture = tests::repo_root().join("../shared/fixtures/weaver-tiny-steer");
    for f in ["model.safetensors", "config.yaml"] {
        assert!(
            std::fs::read(assets().join("weaver-tiny-steer").join(f)).unwrap()
                == std::fs::read(fixture.join(f)).unwrap(),
            "tools/assets/weaver-tiny-steer/{f} is not the reference fixture's"
        );
    }
    // 2. The published advantages follow the reference planner's formula (doc §6.2), written out
    //    here for n_h = 2, H = 3 on the rewards and critic values of the scored frames:
    //    A = r[1] + γ r[2] + γ² r[3] + γ³ V[4] − V[1].
    let gamma = 0.995f64; // config.yaml model.discount_factor
    assert_eq!(expected.scored_frames, 5);
    for c in 0..2 {
        let (r, v) = (&expected.rewards[c], &expected.values[c]);
        let a = r[1] as f64
            + gamma * r[2] as f64
            + gamma * gamma * r[3] as f64
            + gamma.powi(3) * v[4] as f64
            - v[1] as f64;
        assert!(
            (d.advantages[c] as f64 - a).abs() <= 1e-5 * (1.0 + a.abs()),
            "candidate {c}: advantage {} vs the formula's {a}",
            d.advantages[c]
        );
        assert!(r[..5].iter().chain(&v[..5]).all(|x| x.is_finite()));
    }
    // 3. The choice is the first largest advantage.
    let best = if d.advantages[1] > d.advantages[0] {
        1
    } else {
        0
    };
    assert_eq!(d.chosen_index, best);
    // The candidates differ, so the choice above is not vacuous.
    assert_ne!(d.advantages[0].to_bits(), d.advantages[1].to_bits());
}

#[test]
fn a_deadline_shorter_than_the_compute_gives_an_on_time_fallback_and_nothing_late() {
    let _serial = serial();
    // A margin of seconds: the I/O thread has that long to publish the fallback, however loaded
    // the machine is. The window the compute gets (deadline − margin) is derived below from the
    // compute time the daemon itself measured, never assumed.
    let margin = Duration::from_secs(3);
    let margin_ms = margin.as_millis().to_string();
    let (_ipc, client, daemon) = start(
        "deadline",
        &["--max-candidates", "8", "--margin-ms", &margin_ms],
    );
    send_context(&client, 2);
    // Warm-up: one-candidate decisions (the least the degrading planner would run) measure the
    // compute; keep the fastest.
    let mut one_candidate_ns = u64::MAX;
    for seq in 1..=2 {
        // A fresh frame (seqs 3, 4) each time: under load one warm-up decision can outlast
        // max_frame_age, and the next would be a `fallback_no_context`.
        send_frames(&client, seq + 2, seq + 2, seq + 1);
        client.send_batch(&batch(seq, seq + 2, 1, margin + Duration::from_secs(30)));
        let d = client
            .next_decision(Duration::from_secs(60))
            .unwrap_or_else(|| panic!("no warm-up decision: {}", daemon.stderr()));
        assert_eq!(d.reason(), Some(DecisionReason::Best), "warm-up {seq}");
        let s = wait_status(&client, "the warm-up decision", |s| {
            s.decisions_published >= seq && s.last_compute_ns > 0
        });
        one_candidate_ns = one_candidate_ns.min(s.last_compute_ns);
    }
    // A tenth of the cheapest decision: no candidate count fits, the compute is in flight when
    // the fallback falls due.
    let window = Duration::from_nanos(one_candidate_ns / 10);
    for seq in 3..=5 {
        // A fresh frame each time: on a loaded machine the warm-up can outlast max_frame_age.
        send_frames(&client, seq + 2, seq + 2, seq + 1);
        client.send_batch(&batch(seq, seq + 2, 8, margin + window));
        let d = client
            .next_decision(Duration::from_secs(60))
            .unwrap_or_else(|| panic!("no decision: {}", daemon.stderr()));
        assert_eq!(d.batch_seq, seq);
        assert_eq!(
            d.reason(),
            Some(DecisionReason::FallbackDeadline),
            "batch {seq} (window {window:?}, one candidate {one_candidate_ns} ns)"
        );
        assert_eq!(d.chosen_index, 0);
        // Seconds of slack: a behaviour check (published by the I/O thread, not the compute).
        assert!(
            d.published_ns <= d.deadline_ns,
            "published {} ns after the deadline",
            d.published_ns - d.deadline_ns
        );
        // Candidate 0 is still executed: a real trajectory, not an empty decision.
        assert!(d.trajectory.n_samples > 1);
    }
    // Whatever the compute finished later was never published.
    assert!(
        client.next_decision(Duration::from_secs(3)).is_none(),
        "a late result was published"
    );
    let status = wait_status(&client, "the three fallbacks", |s| {
        s.decisions_by_reason[DecisionReason::FallbackDeadline as usize] >= 3
    });
    assert_eq!(status.decisions_late, 0);
    assert_eq!(status.decisions_published, 5);
    assert_eq!(
        status.decisions_by_reason[DecisionReason::FallbackDeadline as usize],
        3
    );
}

#[test]
fn an_invalid_batch_gets_a_typed_fallback_and_later_batches_are_served() {
    let _serial = serial();
    let (_ipc, client, daemon) = start("invalid", &["--max-candidates", "2"]);
    send_context(&client, 2);
    let mut bad = batch(1, 2, 2, Duration::from_secs(60));
    bad.chunks[5] = f32::NAN;
    client.send_batch(&bad);
    let d = client
        .next_decision(Duration::from_secs(30))
        .unwrap_or_else(|| panic!("no decision: {}", daemon.stderr()));
    assert_eq!(
        (d.batch_seq, d.reason()),
        (1, Some(DecisionReason::FallbackInvalidInput))
    );
    assert_eq!(d.evaluated_candidates, 0);

    let mut wrong_count = batch(2, 2, 2, Duration::from_secs(60));
    wrong_count.n_candidates = 40;
    client.send_batch(&wrong_count);
    let d = client.next_decision(Duration::from_secs(30)).unwrap();
    assert_eq!(
        (d.batch_seq, d.reason()),
        (2, Some(DecisionReason::FallbackInvalidInput))
    );

    // Unknown frame: a valid batch conditioned on a frame the daemon never saw.
    client.send_batch(&batch(3, 77, 2, Duration::from_secs(60)));
    let d = client.next_decision(Duration::from_secs(30)).unwrap();
    assert_eq!(
        (d.batch_seq, d.reason()),
        (3, Some(DecisionReason::FallbackNoContext))
    );

    client.send_batch(&batch(4, 2, 2, Duration::from_secs(60)));
    let d = client.next_decision(Duration::from_secs(60)).unwrap();
    assert_eq!((d.batch_seq, d.reason()), (4, Some(DecisionReason::Best)));
    let status = client.latest_status(Duration::from_secs(3)).unwrap();
    assert_eq!(status.batches_rejected, 2);
}

fn sim_args(domain: &str, seconds: f64) -> Vec<String> {
    [
        "--domain",
        domain,
        "--seconds",
        &seconds.to_string(),
        "--candidates",
        "2",
        "--deadline-ms",
        "8000",
        "--frames-per-batch",
        "5",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

fn summary(stdout: &str) -> serde_json::Value {
    let line = stdout
        .lines()
        .rev()
        .find(|l| l.contains("\"summary\""))
        .unwrap_or_else(|| panic!("no summary in {stdout}"));
    serde_json::from_str::<serde_json::Value>(line).unwrap()["summary"].clone()
}

#[test]
fn a_client_killed_with_sigkill_and_restarted_is_served_again() {
    let _serial = serial();
    let (ipc, client, daemon) = start_as("client_kill", &["--max-candidates", "2"], Client::watch);
    let dir = scratch_dir("client_kill_sim");
    let mut first = Proc::spawn(
        &program("weaver-sim"),
        &sim_args(&ipc.domain, 60.0),
        &dir,
        "sim1",
    );
    let served = (0..600).any(|_| {
        std::thread::sleep(Duration::from_millis(100));
        client
            .latest_status(Duration::from_millis(10))
            .is_some_and(|s| s.decisions_published >= 1)
    });
    assert!(served, "first client never served: {}", daemon.stderr());
    first.crash();
    let mut second = Proc::spawn(
        &program("weaver-sim"),
        &sim_args(&ipc.domain, 6.0),
        &dir,
        "sim2",
    );
    let code = second.wait_timeout(Duration::from_secs(120));
    let s = summary(&second.stdout());
    assert!(
        s["decisions"].as_u64().unwrap() >= 1,
        "restarted client not served: {s} / {}",
        daemon.stderr()
    );
    assert_eq!(s["lost"].as_u64(), Some(0), "{s}");
    assert_eq!(s["late"].as_u64(), Some(0), "{s}");
    assert_eq!(code, Some(0), "{}", second.stderr());
}

#[test]
fn a_daemon_killed_with_sigkill_and_restarted_serves_again() {
    let _serial = serial();
    let (ipc, client, mut first) = start("daemon_kill", &["--max-candidates", "2"]);
    send_context(&client, 2);
    client.send_batch(&batch(1, 2, 2, Duration::from_secs(60)));
    let d = client
        .next_decision(Duration::from_secs(60))
        .unwrap_or_else(|| panic!("no decision: {}", first.stderr()));
    assert_eq!(d.reason(), Some(DecisionReason::Best));
    let started_first = client
        .latest_status(Duration::from_secs(2))
        .unwrap()
        .started_ns;
    first.crash();

    let dir = scratch_dir("daemon_kill_2");
    let second = spawn_daemon(&ipc.domain, &dir, "weaverd2", &["--max-candidates", "2"]);
    let restarted = (0..600).any(|_| {
        std::thread::sleep(Duration::from_millis(100));
        client
            .latest_status(Duration::from_millis(10))
            .is_some_and(|s| s.started_ns != started_first)
    });
    assert!(
        restarted,
        "restarted daemon never came up: {}",
        second.stderr()
    );
    // The new daemon has an empty context: frames again, then batches continue the sequence.
    wait_status(&client, "the restarted daemon", |s| {
        s.started_ns != started_first
    });
    send_frames(&client, 3, 4, 0);
    client.send_batch(&batch(2, 4, 2, Duration::from_secs(60)));
    let d = client
        .next_decision(Duration::from_secs(60))
        .unwrap_or_else(|| panic!("restarted daemon silent: {}", second.stderr()));
    assert_eq!((d.batch_seq, d.reason()), (2, Some(DecisionReason::Best)));
}

#[test]
fn check_config_loads_everything_and_names_what_is_wrong() {
    let _serial = serial();
    let dir = scratch_dir("check_config");
    let weaverd = program("weaverd");
    let good = std::process::Command::new(&weaverd)
        .arg("--check-config")
        .arg(assets().join("weaverd-tiny.toml"))
        .output()
        .unwrap();
    assert!(
        good.status.success(),
        "{}",
        String::from_utf8_lossy(&good.stderr)
    );
    assert!(String::from_utf8_lossy(&good.stdout).contains("configuration OK"));

    let text = std::fs::read_to_string(assets().join("weaverd-tiny.toml")).unwrap();
    let assets_dir = assets().display().to_string();
    let absolute = text.replace("= \"weaver-", &format!("= \"{assets_dir}/weaver-"));
    let cases = [
        (
            absolute.replace("model.safetensors", "missing.safetensors"),
            "missing.safetensors",
        ),
        (
            absolute.replace("max_candidates = 8", "max_candidates = 0"),
            "planner.max_candidates",
        ),
        (
            absolute.replace("horizon_frames = 3", "horizon_frames = 3\nbogus = 1"),
            "bogus",
        ),
    ];
    for (i, (config, expected)) in cases.iter().enumerate() {
        let path = dir.join(format!("bad{i}.toml"));
        std::fs::write(&path, config).unwrap();
        let out = std::process::Command::new(&weaverd)
            .arg("--check-config")
            .arg(&path)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "case {i}: {stderr}");
        assert!(
            stderr.contains(expected),
            "case {i} should name {expected}: {stderr}"
        );
    }
}

/// The log disk fills up (simulated: writes fail with ENOSPC past 256 KiB): the logger abandons the
/// file, which stays `.partial` for recovery, and the planner keeps serving every batch, because it
/// never waits for the logger.
#[test]
fn a_full_log_disk_never_stops_the_decisions() {
    let _serial = serial();
    let label = "disk_full";
    let dir = scratch_dir(label);
    let text = std::fs::read_to_string(assets().join("weaverd-tiny.toml")).unwrap();
    let assets_dir = assets().display().to_string();
    let config = text
        .replace("= \"weaver-", &format!("= \"{assets_dir}/weaver-"))
        .replace(
            "log_latents = true",
            "log_latents = true\nsimulate_disk_full_after_bytes = 262144",
        );
    assert!(config.contains("simulate_disk_full_after_bytes"));
    let config_path = dir.join("weaverd.toml");
    std::fs::write(&config_path, config).unwrap();
    let log_dir = dir.join("log");
    let ipc = WeaverIpc::unique_for_test(label);
    let client = Client::open(&ipc);
    let args: Vec<String> = [
        "--config",
        &config_path.display().to_string(),
        "--domain",
        &ipc.domain,
        "--log-dir",
        &log_dir.display().to_string(),
        "--max-candidates",
        "2",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut daemon = Proc::spawn(&program("weaverd"), &args, &dir, "weaverd");
    assert!(
        client.wait_for_daemon(Duration::from_secs(60)),
        "daemon did not come up: {}",
        daemon.stderr()
    );
    wait_status(&client, "a log file open", |s| {
        s.log_state == LogState::Writing as u32
    });
    // Frames are logged (120 KiB each): the disk is full after the first two.
    send_context(&client, 3);
    for seq in 1..=4 {
        // A fresh frame each time: on a loaded machine decisions can outlast max_frame_age.
        send_frames(&client, 3 + seq, 3 + seq, 2 + seq);
        client.send_batch(&batch(seq, 3 + seq, 2, Duration::from_secs(60)));
        let d = client
            .next_decision(Duration::from_secs(60))
            .unwrap_or_else(|| panic!("no decision {seq}: {}", daemon.stderr()));
        assert_eq!((d.batch_seq, d.reason()), (seq, Some(DecisionReason::Best)));
    }
    let status = wait_status(&client, "four decisions", |s| s.decisions_published >= 4);
    assert_eq!(status.decisions_late, 0);
    // The operator sees that no file is open while the disk stays full, not only the losses.
    wait_status(&client, "the log state without a file", |s| {
        s.log_state == LogState::NoFile as u32
    });
    // The logger notices at its next flush (bounded wait: a hang becomes a failure).
    let end = std::time::Instant::now() + Duration::from_secs(60);
    while !daemon.stderr().contains("abandoning the file") {
        assert!(
            std::time::Instant::now() < end,
            "the write failure was never reported: {}",
            daemon.stderr()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // One abandoned file with content (a reopen attempt's empty file is removed at once).
    let partials: Vec<_> = std::fs::read_dir(&log_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".mcap.partial"))
        .filter(|p| std::fs::metadata(p).is_ok_and(|m| m.len() > 0))
        .collect();
    assert_eq!(partials.len(), 1, "the abandoned file: {partials:?}");
    // The loss is visible to the operator: in Status (records the logger lost, queue full or
    // I/O failure) and in the logger's report when weaverd stops.
    let status = wait_status(&client, "the log loss in Status", |s| {
        s.log_records_dropped > 0
    });
    assert!(status.log_records_dropped > 0);
    daemon.signal(15); // SIGTERM: the clean stop that finishes the log
    assert_eq!(
        daemon.wait_timeout(Duration::from_secs(60)),
        Some(0),
        "{}",
        daemon.stderr()
    );
    assert!(
        daemon
            .stderr()
            .contains("decision log finished with lost records"),
        "no shutdown report: {}",
        daemon.stderr()
    );
}
