//! A decision log says which code, machine, boot and settings made it: the command line's
//! overrides included, since the TOML file is only where the settings started.

use std::collections::BTreeMap;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use shm_types::services::WeaverIpc;
use tests::{repo_root, scratch_dir, spawn_daemon, Client};
use weaver_log::read::{read_log, ReadOptions};

fn metadata<'a>(file: &'a weaver_log::read::LogFile, name: &str) -> &'a BTreeMap<String, String> {
    &file
        .metadata
        .iter()
        .find(|(n, _)| n == name)
        .unwrap_or_else(|| panic!("no {name} metadata"))
        .1
}

#[test]
fn the_log_records_the_effective_settings_the_commit_the_boot_and_a_clock_anchor() {
    let label = "provenance";
    let dir = scratch_dir(label);
    let log_dir = dir.join("log");
    let ipc = WeaverIpc::unique_for_test(label);
    let client = Client::open(&ipc);
    // weaverd-tiny.toml says 25 ms and 2 threads; the command line overrides both.
    let mut daemon = spawn_daemon(
        &ipc.domain,
        &dir,
        "weaverd",
        &[
            "--log-dir",
            &log_dir.display().to_string(),
            "--margin-ms",
            "7",
            "--threads",
            "1",
        ],
    );
    assert!(
        client.wait_for_daemon(Duration::from_secs(60)),
        "daemon did not come up: {}",
        daemon.stderr()
    );
    daemon.signal(15);
    assert_eq!(
        daemon.wait_timeout(Duration::from_secs(60)),
        Some(0),
        "{}",
        daemon.stderr()
    );
    let files: Vec<_> = std::fs::read_dir(&log_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let log = read_log(&files[0], ReadOptions::strict()).unwrap();

    let context = metadata(&log, "weaver.context");
    assert_eq!(context["deadline_margin_ms"], "7");
    assert_eq!(context["worker_threads"], "1");
    assert_eq!(context["ipc_domain"], ipc.domain);
    let head = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .current_dir(repo_root())
        .output()
        .unwrap();
    assert_eq!(
        context["git_sha"],
        String::from_utf8_lossy(&head.stdout).trim(),
        "the commit weaverd was built from"
    );
    let boot = std::fs::read_to_string("/proc/sys/kernel/random/boot_id").unwrap();
    assert_eq!(context["boot_id"], boot.trim());
    assert_eq!(context["pid"], daemon.child.id().to_string());

    let effective = String::from_utf8_lossy(
        log.attachment(daemon::provenance::EFFECTIVE_CONFIG)
            .expect("the effective configuration is attached"),
    )
    .into_owned();
    assert!(
        effective.contains("deadline_margin_ms: 7.0"),
        "the override is in the effective config: {effective}"
    );
    assert!(effective.contains("worker_threads: 1,"), "{effective}");
    // The file as written stays attached too: it is where the settings came from.
    let toml = log
        .attachment(weaver_log::attachment_names::DAEMON_CONFIG)
        .expect("the TOML file");
    assert!(String::from_utf8_lossy(toml).contains("deadline_margin_ms = 25.0"));

    let info = metadata(&log, "weaver.log");
    let anchor_real: u64 = info["clock_anchor_realtime_ns"].parse().unwrap();
    let anchor_mono: u64 = info["clock_anchor_monotonic_ns"].parse().unwrap();
    let now_real = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    let now_mono = shm_types::services::monotonic_ns();
    assert!(anchor_mono < now_mono && anchor_real < now_real);
    // The pair maps monotonic to wall-clock time: the offsets now and at the file's open agree
    // (to the seconds a clock step or a slow machine could move them).
    let offset = |real: u64, mono: u64| real as i128 - mono as i128;
    assert!(
        (offset(anchor_real, anchor_mono) - offset(now_real, now_mono)).abs() < 5_000_000_000,
        "anchor {anchor_real} / {anchor_mono}, now {now_real} / {now_mono}"
    );
}
