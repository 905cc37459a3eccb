//! What an operator running weaverd by hand sees: whether decisions are logged, and where; and a
//! hang-up (a closed terminal, a dropped SSH session) stops it cleanly, like SIGTERM.

use std::time::Duration;

use shm_types::services::WeaverIpc;
use tests::{scratch_dir, spawn_daemon, Client, Proc};

fn started(label: &str, extra: &[&str]) -> (Client, Proc, std::path::PathBuf) {
    let dir = scratch_dir(label);
    let ipc = WeaverIpc::unique_for_test(label);
    let client = Client::open(&ipc);
    let daemon = spawn_daemon(&ipc.domain, &dir, "weaverd", extra);
    assert!(
        client.wait_for_daemon(Duration::from_secs(60)),
        "daemon did not come up: {}",
        daemon.stderr()
    );
    (client, daemon, dir)
}

#[test]
fn a_daemon_without_a_log_dir_says_its_decisions_are_not_logged() {
    let (_client, mut daemon, _) = started("no-log-dir", &[]);
    daemon.signal(libc::SIGTERM);
    assert_eq!(daemon.wait_timeout(Duration::from_secs(60)), Some(0));
    assert!(
        daemon.stderr().contains("decisions are NOT logged"),
        "{}",
        daemon.stderr()
    );
}

#[test]
fn a_hang_up_stops_the_daemon_cleanly_with_its_log_finished() {
    let dir = scratch_dir("sighup-log");
    let log_dir = dir.join("log");
    let (_client, mut daemon, _) =
        started("sighup", &["--log-dir", &log_dir.display().to_string()]);
    assert!(
        daemon
            .stderr()
            .contains(&format!("decisions logged to {}", log_dir.display())),
        "{}",
        daemon.stderr()
    );
    daemon.signal(libc::SIGHUP);
    assert_eq!(
        daemon.wait_timeout(Duration::from_secs(60)),
        Some(0),
        "a hang-up is a clean stop: {}",
        daemon.stderr()
    );
    let names: Vec<String> = std::fs::read_dir(&log_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert!(
        names.iter().any(|n| n.ends_with(".mcap"))
            && !names.iter().any(|n| n.ends_with(".partial")),
        "the log is finished: {names:?}"
    );
}
