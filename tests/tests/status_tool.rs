//! `weaver-status` against real processes over real iceoryx2 services: a serving daemon (exit
//! 0), none or a killed one (exit 1), one whose log cannot write (exit 3), and the control-loop
//! plugin's robot state (weaver-sim's simulated robot) that `--require-plugin` asks for.

use std::process::Command;
use std::time::{Duration, Instant};

use shm_types::services::WeaverIpc;
use tests::{assets, program, scratch_dir, spawn_daemon, Client, Proc};

/// Runs weaver-status on `domain`: its exit code and stdout.
fn status(domain: &str, args: &[&str]) -> (i32, String) {
    let out = Command::new(program("weaver-status"))
        .args(["--domain", domain])
        .args(args)
        .output()
        .expect("weaver-status runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
    )
}

fn json(stdout: &str) -> serde_json::Value {
    serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

/// Polls weaver-status until `done` holds for its result (bounded: a hang is a failure).
fn wait_status(
    domain: &str,
    args: &[&str],
    what: &str,
    done: impl Fn(i32, &str) -> bool,
) -> (i32, String) {
    let end = Instant::now() + Duration::from_secs(60);
    loop {
        let (code, out) = status(domain, args);
        if done(code, &out) {
            return (code, out);
        }
        assert!(Instant::now() < end, "never {what}: exit {code}\n{out}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn it_tells_a_serving_daemon_from_none_and_from_a_killed_one() {
    let ipc = WeaverIpc::unique_for_test("status_tool");
    let (code, out) = status(&ipc.domain, &["--timeout-s", "1"]);
    assert_eq!(code, 1, "{out}");
    assert!(out.contains("health: no_daemon"), "{out}");

    let dir = scratch_dir("status_tool");
    let log_dir = dir.join("log");
    let watcher = Client::watch(&ipc);
    let mut daemon = spawn_daemon(
        &ipc.domain,
        &dir,
        "weaverd",
        &["--log-dir", log_dir.to_str().unwrap()],
    );
    assert!(
        watcher.wait_for_daemon(Duration::from_secs(60)),
        "{}",
        daemon.stderr()
    );
    let (code, out) = status(&ipc.domain, &["--json"]);
    assert_eq!(code, 0, "{out}");
    let v = json(&out);
    assert_eq!(v["health"], "serving", "{v}");
    assert_eq!(v["status"]["log_state"], "writing", "{v}");
    assert!(
        ["ready", "waiting_for_context"].contains(&v["status"]["state"].as_str().unwrap()),
        "{v}"
    );
    assert!(v["status_age_ms"].as_f64().unwrap() < 3000.0, "{v}");

    // The daemon publishes a status every 500 ms (weaverd-tiny.toml): one object per status.
    let (code, out) = status(&ipc.domain, &["--watch", "--json", "--seconds", "2.5"]);
    assert_eq!(code, 0, "{out}");
    let seqs: Vec<u64> = out
        .lines()
        .map(|l| json(l)["status"]["seq"].as_u64().unwrap())
        .collect();
    assert!(seqs.len() >= 2, "{out}");
    assert!(seqs.windows(2).all(|w| w[0] < w[1]), "{seqs:?}");

    // SIGKILL: no status comes any more; whatever the service still holds is too old.
    daemon.crash();
    let (code, out) = wait_status(
        &ipc.domain,
        &["--timeout-s", "1.5", "--max-age-ms", "1000"],
        "no daemon after the kill",
        |code, _| code != 0,
    );
    assert_eq!(code, 1, "{out}");
    assert!(out.contains("health: no_daemon"), "{out}");
}

#[test]
fn a_log_that_cannot_write_is_degraded() {
    let ipc = WeaverIpc::unique_for_test("status_tool_log");
    let dir = scratch_dir("status_tool_log");
    // The tiny config beside its assets, with a log disk that is full from its first byte.
    let assets_dir = assets().display().to_string();
    let text = std::fs::read_to_string(assets().join("weaverd-tiny.toml")).unwrap();
    let config = text
        .replace("= \"weaver-", &format!("= \"{assets_dir}/weaver-"))
        .replace(
            "log_latents = true",
            "log_latents = true\nsimulate_disk_full_after_bytes = 1",
        );
    assert!(config.contains("simulate_disk_full_after_bytes"));
    let config_path = dir.join("weaverd.toml");
    std::fs::write(&config_path, config).unwrap();
    let args: Vec<String> = [
        "--config",
        config_path.to_str().unwrap(),
        "--domain",
        &ipc.domain,
        "--log-dir",
        dir.join("log").to_str().unwrap(),
    ]
    .map(String::from)
    .to_vec();
    let _daemon = Proc::spawn(&program("weaverd"), &args, &dir, "weaverd");
    let (code, out) = wait_status(&ipc.domain, &[], "degraded", |code, _| code == 3);
    assert!(
        out.contains("decision log no_file: decisions are not reaching a file"),
        "exit {code}\n{out}"
    );
}

#[test]
fn require_plugin_reads_the_control_loops_robot_state() {
    let ipc = WeaverIpc::unique_for_test("status_tool_plugin");
    let dir = scratch_dir("status_tool_plugin");
    let watcher = Client::watch(&ipc);
    let daemon = spawn_daemon(&ipc.domain, &dir, "weaverd", &["--max-candidates", "2"]);
    assert!(
        watcher.wait_for_daemon(Duration::from_secs(60)),
        "{}",
        daemon.stderr()
    );
    let (code, out) = status(&ipc.domain, &["--require-plugin"]);
    assert_eq!(code, 3, "{out}");
    assert!(
        out.contains("no robot state from a control-loop plugin"),
        "{out}"
    );

    // weaver-sim's robot runs a 1 kHz loop through the control-loop plugin.
    let sim_args = [
        "--domain",
        &ipc.domain,
        "--seconds",
        "8",
        "--candidates",
        "2",
    ]
    .map(String::from);
    let mut sim = Proc::spawn(&program("weaver-sim"), &sim_args, &dir, "weaver-sim");
    let (_, out) = wait_status(
        &ipc.domain,
        &["--require-plugin", "--json"],
        "a live plugin",
        |code, _| code == 0,
    );
    let v = json(&out);
    let name = v["robot_state"]["plugin_status_name"].as_str().unwrap();
    assert!(
        ["no_trajectory", "tracking", "holding_end"].contains(&name),
        "{v}"
    );
    assert!(v["robot_state"]["refusals"].is_u64(), "{v}");
    assert_eq!(
        sim.wait_timeout(Duration::from_secs(60)),
        Some(0),
        "{}",
        sim.stderr()
    );
    // The loop has stopped: its robot state is gone or goes stale.
    let (_, out) = wait_status(
        &ipc.domain,
        &["--require-plugin"],
        "the plugin missed",
        |code, _| code == 3,
    );
    assert!(
        out.contains("no robot state") || out.contains("stopped publishing"),
        "{out}"
    );
}
