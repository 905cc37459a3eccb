//! The robot-PC service files (`tools/systemd/`) against what weaverd really accepts: the unit's
//! ExecStart command line (with the drop-in's environment) passes weaverd's argument parsing and
//! `--check-config` on the shipped robot-PC configuration; the unit's limits cover the real-time
//! settings that configuration asks for; `systemd-analyze verify` accepts the unit where it
//! exists. Also `weaverd --version`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use daemon::config::DaemonConfig;
use tests::{assets, program, repo_root, scratch_dir};

fn systemd_dir() -> PathBuf {
    repo_root().join("tools/systemd")
}

/// The `[Service]` settings of the unit with its drop-ins applied in order: later assignments
/// replace earlier ones, except `Environment=`, which is merged per variable.
struct Service {
    settings: BTreeMap<String, String>,
    env: BTreeMap<String, String>,
}

fn parse_into(text: &str, service: &mut Service) {
    let mut section = String::new();
    for line in text.lines().map(str::trim) {
        if line.is_empty() || line.starts_with('#') || line.starts_with(';') {
            continue;
        }
        if line.starts_with('[') {
            section = line.to_string();
            continue;
        }
        let (key, value) = line.split_once('=').expect("Key=Value line");
        let (key, value) = (key.trim(), value.trim());
        if section != "[Service]" {
            service
                .settings
                .insert(format!("{section}{key}"), value.to_string());
        } else if key == "Environment" {
            let (var, val) = value.split_once('=').expect("Environment=VAR=value");
            service.env.insert(var.to_string(), val.to_string());
        } else {
            service.settings.insert(key.to_string(), value.to_string());
        }
    }
}

fn load_service() -> Service {
    let mut service = Service {
        settings: BTreeMap::new(),
        env: BTreeMap::new(),
    };
    parse_into(
        &std::fs::read_to_string(systemd_dir().join("weaverd.service")).unwrap(),
        &mut service,
    );
    let mut dropins: Vec<PathBuf> = std::fs::read_dir(systemd_dir().join("weaverd.service.d"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "conf"))
        .collect();
    dropins.sort();
    assert!(!dropins.is_empty(), "the robot-PC drop-in exists");
    for d in dropins {
        parse_into(&std::fs::read_to_string(d).unwrap(), &mut service);
    }
    service
}

impl Service {
    fn get(&self, key: &str) -> &str {
        self.settings
            .get(key)
            .unwrap_or_else(|| panic!("{key}= is not set"))
    }

    /// ExecStart split into words with `${VAR}` / `$VAR` replaced from Environment=.
    fn exec_start(&self) -> Vec<String> {
        self.get("ExecStart")
            .split_whitespace()
            .map(|word| {
                let mut w = word.to_string();
                for (var, val) in &self.env {
                    w = w
                        .replace(&format!("${{{var}}}"), val)
                        .replace(&format!("${var}"), val);
                }
                assert!(!w.contains('$'), "unexpanded variable in {word}");
                w
            })
            .collect()
    }
}

/// The robot-PC configuration with its model files pointed at the tiny test model.
fn robot_config_for_test(dir: &Path) -> PathBuf {
    let robot = std::fs::read_to_string(systemd_dir().join("weaverd.toml")).unwrap();
    let a = assets();
    let mut text = String::new();
    for line in robot.lines() {
        let key = line.split('=').next().unwrap_or("").trim();
        let replaced = match key {
            "config" => format!(
                "config = \"{}\"",
                a.join("weaver-tiny-steer/config.yaml").display()
            ),
            "weights" if text.contains("[adapter]") => format!(
                "weights = \"{}\"",
                a.join("weaver-action-adapter/model2_15_14.pth").display()
            ),
            "weights" => format!(
                "weights = \"{}\"",
                a.join("weaver-tiny-steer/model.safetensors").display()
            ),
            "norm_stats" => format!(
                "norm_stats = \"{}\"",
                a.join("weaver-tiny-steer/norm_stats_relabel.json")
                    .display()
            ),
            _ => line.to_string(),
        };
        text.push_str(&replaced);
        text.push('\n');
    }
    let path = dir.join("weaverd.toml");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn weaverd_version_prints_the_package_version() {
    let out = Command::new(program("weaverd"))
        .arg("--version")
        .output()
        .unwrap();
    assert!(out.status.success());
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).trim(),
        format!("weaverd {}", env!("CARGO_PKG_VERSION"))
    );
}

#[test]
fn unit_command_line_and_limits_match_what_weaverd_accepts() {
    let service = load_service();
    let dir = scratch_dir("service_unit");

    // ExecStart: weaverd with the robot config, the domain from the drop-in, the log directory.
    let args = service.exec_start();
    assert!(args[0].ends_with("/weaverd"), "{args:?}");
    let flag = |name: &str| -> &str {
        let i = args
            .iter()
            .position(|a| a == name)
            .unwrap_or_else(|| panic!("{name} in ExecStart"));
        &args[i + 1]
    };
    assert_eq!(flag("--config"), "/etc/weaver/weaverd.toml");
    assert_eq!(
        flag("--domain"),
        "panda1",
        "the drop-in's WEAVER_DOMAIN wins"
    );
    assert_eq!(
        flag("--log-dir"),
        format!("/var/log/{}", service.get("LogsDirectory")),
        "--log-dir is the unit's LogsDirectory"
    );

    // weaverd parses exactly these arguments and checks the shipped robot configuration with
    // them (--check-config takes precedence over --config; the log dir is redirected only so the
    // check runs unprivileged).
    let config = robot_config_for_test(&dir);
    let mut cli: Vec<String> = args[1..].to_vec();
    let log_i = cli.iter().position(|a| a == "--log-dir").unwrap();
    cli[log_i + 1] = dir.join("log").display().to_string();
    let out = Command::new(program("weaverd"))
        .args(&cli)
        .arg("--check-config")
        .arg(&config)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "weaverd {cli:?} --check-config failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("configuration OK"));

    // The unit's limits cover the real-time settings the configuration asks for.
    let c = DaemonConfig::from_file(&config).unwrap();
    let rt = &c.runtime;
    let prio = rt
        .sched_fifo_priority
        .expect("robot config uses SCHED_FIFO");
    let rtprio: i32 = service.get("LimitRTPRIO").parse().unwrap();
    assert!(
        (1..=rtprio).contains(&prio),
        "sched_fifo_priority {prio} needs LimitRTPRIO >= it (is {rtprio})"
    );
    if rt.mlockall {
        assert_eq!(service.get("LimitMEMLOCK"), "infinity");
    }
    if rt.compute_nice < 0 {
        assert!(service.settings.contains_key("LimitNICE"));
    }
    let affinity: Vec<usize> = service
        .get("CPUAffinity")
        .split_whitespace()
        .map(|c| c.parse().unwrap())
        .collect();
    for cpu in rt.io_cpu.iter().chain(&rt.compute_cpus) {
        assert!(
            affinity.contains(cpu),
            "CPU {cpu} of the config is outside CPUAffinity {affinity:?}"
        );
    }

    // Service behaviour a robot PC needs.
    // Restarted after any exit but a configuration weaverd refuses (exit 2): a SIGHUP's clean
    // stop (exit 0) was never restarted under on-failure.
    assert_eq!(service.get("Restart"), "always");
    assert_eq!(service.get("RestartPreventExitStatus"), "2");
    assert_eq!(
        service.get("KillSignal"),
        "SIGTERM",
        "SIGTERM finishes the MCAP file"
    );
    assert!(!service.get("User").is_empty() && !service.get("Group").is_empty());
    // iceoryx2 peers share /dev/shm and the configured root with the daemon: the root lies in
    // the unit's RuntimeDirectory, which survives restarts and is writable under
    // ProtectSystem=strict, and systemd leaves the user's IPC objects alone.
    assert_ne!(
        service.settings.get("PrivateDevices").map(String::as_str),
        Some("yes")
    );
    assert_eq!(service.get("RemoveIPC"), "no");
    // The logger creates its MCAP files with the default mode 0666 under the unit's umask:
    // group members may read them (the README's log readers), nobody else anything.
    let umask = u32::from_str_radix(service.get("UMask"), 8).unwrap();
    let log_file_mode = 0o666 & !umask;
    assert_eq!(log_file_mode & 0o060, 0o040, "MCAP files {log_file_mode:o}");
    assert_eq!(log_file_mode & 0o007, 0, "MCAP files {log_file_mode:o}");
    let logs_mode = u32::from_str_radix(service.get("LogsDirectoryMode"), 8).unwrap();
    assert_eq!(logs_mode & 0o077, 0o050, "LogsDirectoryMode {logs_mode:o}");
    let runtime = format!("/run/{}", service.get("RuntimeDirectory"));
    let root = c.ipc.root.as_ref().expect("robot config sets [ipc] root");
    assert!(
        root.starts_with(&runtime),
        "ipc.root {} outside the unit's RuntimeDirectory {runtime}",
        root.display()
    );
    assert_eq!(service.get("RuntimeDirectoryPreserve"), "yes");
    let rw: Vec<&str> = service.get("ReadWritePaths").split_whitespace().collect();
    assert!(
        rw.contains(&"/dev/shm") && rw.contains(&runtime.as_str()),
        "{rw:?}"
    );
    // The runtime directory lets group members enter at most; the root itself is owner-only or
    // group-readable, never writable by anyone else.
    let dir_mode = u32::from_str_radix(service.get("RuntimeDirectoryMode"), 8).unwrap();
    assert_eq!(dir_mode & 0o027, 0, "RuntimeDirectoryMode {dir_mode:o}");
    assert_eq!(
        c.ipc.root_mode & 0o027,
        0,
        "root_mode {:o}",
        c.ipc.root_mode
    );
}

#[test]
fn systemd_analyze_verifies_the_unit_where_available() {
    let Ok(probe) = Command::new("systemd-analyze").arg("--version").output() else {
        eprintln!(
            "systemd-analyze not installed: unit syntax not verified (the settings test still ran)"
        );
        return;
    };
    assert!(probe.status.success());
    let dir = scratch_dir("systemd_verify");
    // The unit as installed, with ExecStart pointing at the built weaverd (verify checks it).
    let weaverd = program("weaverd");
    let unit = std::fs::read_to_string(systemd_dir().join("weaverd.service"))
        .unwrap()
        .replace("/usr/local/bin/weaverd", &weaverd.display().to_string());
    std::fs::write(dir.join("weaverd.service"), unit).unwrap();
    std::fs::create_dir_all(dir.join("weaverd.service.d")).unwrap();
    std::fs::copy(
        systemd_dir().join("weaverd.service.d/10-robot-pc.conf"),
        dir.join("weaverd.service.d/10-robot-pc.conf"),
    )
    .unwrap();
    let out = Command::new("systemd-analyze")
        .args(["verify", "--man=no"])
        .arg(dir.join("weaverd.service"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    // Only problems with this unit count (the host may have unrelated broken units).
    let ours: Vec<&str> = stderr.lines().filter(|l| l.contains("weaverd")).collect();
    assert!(ours.is_empty(), "systemd-analyze verify: {stderr}");
}
