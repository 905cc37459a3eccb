//! weaverd as a real process, when things go wrong around it: a client and the daemon killed with
//! SIGKILL and restarted are served again, `--check-config` names what is wrong, and a full log
//! disk never stops the decisions. Bounded waits on the daemon's own counters, never a fixed time.

mod daemon_common;

use std::time::Duration;

use shm_types::services::WeaverIpc;
use shm_types::{DecisionReason, LogState};
use tests::{assets, program, scratch_dir, spawn_daemon, Client, Proc};

use daemon_common::*;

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

/// Files in `dir` whose names end with `suffix`.
fn files_ending(dir: &std::path::Path, suffix: &str) -> Vec<std::path::PathBuf> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(suffix))
        .collect();
    files.sort();
    files
}

/// A daemon killed with SIGKILL leaves its decision log unfinished; the one started in its place
/// (same log directory, as under systemd) serves and recovers that file beside its own.
#[test]
fn a_daemon_killed_with_sigkill_and_restarted_serves_again() {
    let _serial = serial();
    let log_dir = scratch_dir("daemon_kill_log");
    let log_args = [
        "--log-dir",
        log_dir.to_str().unwrap(),
        "--max-candidates",
        "2",
    ];
    let (ipc, client, mut first) = start("daemon_kill", &log_args);
    send_context(&client, 2);
    client.send_batch(&batch(1, 2, 2, Duration::from_secs(60)));
    let d = client
        .next_decision(Duration::from_secs(60))
        .unwrap_or_else(|| panic!("no decision: {}", first.stderr()));
    assert_eq!(d.reason(), Some(DecisionReason::Best));
    let status = client.latest_status(Duration::from_secs(2)).unwrap();
    assert_eq!(status.log_state, LogState::Writing as u32);
    let started_first = status.started_ns;
    // Kill only once a periodic flush has put batch 1's decision on disk, so the check of the
    // recovered file below is about recovery, not about when the kill came (bounded wait).
    let crashed = files_ending(&log_dir, ".mcap.partial");
    assert_eq!(crashed.len(), 1, "the live daemon's file: {crashed:?}");
    let lenient = weaver_log::read::ReadOptions {
        strict: false,
        ..weaver_log::read::ReadOptions::strict()
    };
    let on_disk = |path: &std::path::Path| {
        weaver_log::read::read_log(path, lenient)
            .map(|f| f.decisions.iter().map(|r| r.batch_seq).collect::<Vec<_>>())
            .unwrap_or_default()
    };
    let end = std::time::Instant::now() + Duration::from_secs(30);
    while on_disk(&crashed[0]).is_empty() {
        assert!(
            std::time::Instant::now() < end,
            "batch 1's decision never reached the disk: {}",
            first.stderr()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    first.crash();
    assert_eq!(files_ending(&log_dir, ".mcap.partial"), crashed);

    let dir = scratch_dir("daemon_kill_2");
    let second = spawn_daemon(&ipc.domain, &dir, "weaverd2", &log_args);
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

    // The crashed file is recovered (bounded wait: a hang becomes a failure), the live one
    // of the new daemon left alone.
    let end = std::time::Instant::now() + Duration::from_secs(60);
    while crashed[0].exists() {
        assert!(
            std::time::Instant::now() < end,
            "the crashed log was never recovered: {}",
            second.stderr()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let recovered = files_ending(&log_dir, ".recovered.mcap");
    assert_eq!(recovered.len(), 1, "{:?}", files_ending(&log_dir, ""));
    let file = weaver_log::read::read_log(&recovered[0], weaver_log::read::ReadOptions::strict())
        .unwrap_or_else(|e| panic!("the recovered log reads: {e}"));
    assert_eq!(
        file.decisions
            .iter()
            .map(|r| r.batch_seq)
            .collect::<Vec<_>>(),
        [1],
        "the first daemon's flushed decision, and only it, is in its recovered file"
    );
    let live = files_ending(&log_dir, ".mcap.partial");
    assert_eq!(
        live.len(),
        1,
        "the new daemon writes its own file: {live:?}"
    );
    assert_ne!(live, crashed);
    assert!(
        second.stderr().contains("recovered a crashed decision log"),
        "{}",
        second.stderr()
    );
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
        // Reported against the model's config file before.
        (
            absolute.replace(
                "horizon_frames = 3",
                "horizon_frames = 3\nschedule = \"cosin\"",
            ),
            "planner.schedule",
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

    // What the host lacks: a warning in the check (a robot PC's configuration checked on
    // another machine), a refusal with exit 2 at start, before the model loads (the unit does not
    // restart on 2). Before, CPUs the host lacked were pinned to what was left, and an unusable
    // log directory failed after the warm-up with exit 1, restarted every second.
    let not_a_dir = dir.join("a-file");
    std::fs::write(&not_a_dir, b"x").unwrap();
    let host = absolute.replace(
        "worker_threads = 2",
        "worker_threads = 2\ncompute_cpus = [0, 1023]",
    );
    let path = dir.join("host.toml");
    std::fs::write(&path, &host).unwrap();
    let checked = std::process::Command::new(&weaverd)
        .arg("--check-config")
        .arg(&path)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&checked.stderr);
    assert!(checked.status.success(), "{stderr}");
    assert!(
        stderr.contains("warning: on this host, runtime.compute_cpus"),
        "{stderr}"
    );
    for (extra, field) in [
        (vec![], "runtime.compute_cpus"),
        (
            vec![
                "--log-dir".to_string(),
                not_a_dir.join("log").display().to_string(),
            ],
            "log.dir",
        ),
    ] {
        let config = if field == "log.dir" { &absolute } else { &host };
        std::fs::write(&path, config).unwrap();
        let started = std::process::Command::new(&weaverd)
            .arg("--config")
            .arg(&path)
            .args(&extra)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&started.stderr);
        assert_eq!(started.status.code(), Some(2), "{field}: {stderr}");
        assert!(stderr.contains(field), "{field}: {stderr}");
        assert!(
            !stderr.contains("warmed up"),
            "refused before the warm-up: {stderr}"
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
