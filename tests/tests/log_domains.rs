//! Daemons of several domains share one log directory (`/var/log/weaver` under the unit): each
//! writes its own prefix (`weaver` for the default domain, `weaver-<domain>` for another), and
//! retention at start deletes only its own prefix's files. With one prefix for every domain, a
//! daemon's retention deleted the other domains' logs.

use std::time::{Duration, SystemTime};

use shm_types::services::WeaverIpc;
use tests::{assets, program, scratch_dir, Client, Proc};

fn finished_file(path: &std::path::Path, age: Duration) {
    std::fs::write(path, vec![0u8; 3 << 19]).unwrap(); // 1.5 MiB
    let f = std::fs::File::options().write(true).open(path).unwrap();
    f.set_modified(SystemTime::now() - age).unwrap();
}

#[test]
fn retention_keeps_the_files_of_other_domains() {
    let ipc = WeaverIpc::unique_for_test("log_domains");
    let dir = scratch_dir("log_domains");
    let log_dir = dir.join("log");
    std::fs::create_dir_all(&log_dir).unwrap();
    let own = |stamp: &str| log_dir.join(format!("weaver-{}-{stamp}-p11-0000.mcap", ipc.domain));
    let (older, newer) = (own("20261201T000000Z"), own("20261202T000000Z"));
    let default_domain = log_dir.join("weaver-20261130T000000Z-p12-0000.mcap");
    finished_file(&older, Duration::from_secs(3 * 86_400));
    finished_file(&newer, Duration::from_secs(2 * 86_400));
    finished_file(&default_domain, Duration::from_secs(4 * 86_400));

    let assets_dir = assets().display().to_string();
    let text = std::fs::read_to_string(assets().join("weaverd-tiny.toml")).unwrap();
    let config = text
        .replace("= \"weaver-", &format!("= \"{assets_dir}/weaver-"))
        .replace("log_latents = true", "log_latents = true\nretain_mib = 1");
    assert!(config.contains("retain_mib = 1"));
    let config_path = dir.join("weaverd.toml");
    std::fs::write(&config_path, config).unwrap();
    let args = [
        "--config",
        config_path.to_str().unwrap(),
        "--domain",
        &ipc.domain,
        "--log-dir",
        log_dir.to_str().unwrap(),
    ]
    .map(String::from);
    let watcher = Client::watch(&ipc);
    let mut daemon = Proc::spawn(&program("weaverd"), &args, &dir, "weaverd");
    assert!(
        watcher.wait_for_daemon(Duration::from_secs(60)),
        "{}",
        daemon.stderr()
    );
    daemon.signal(libc::SIGTERM);
    assert_eq!(
        daemon.wait_timeout(Duration::from_secs(30)),
        Some(0),
        "{}",
        daemon.stderr()
    );

    assert!(
        default_domain.exists(),
        "the default domain's log was deleted by another domain's retention"
    );
    assert!(
        !older.exists(),
        "the own domain's oldest file is over the bound"
    );
    let names: Vec<String> = std::fs::read_dir(&log_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    let prefix = format!("weaver-{}-", ipc.domain);
    assert!(
        names
            .iter()
            .any(|n| n.starts_with(&prefix) && n != newer.file_name().unwrap().to_str().unwrap()),
        "the daemon's own session is named with its domain: {names:?}"
    );
}
