//! Start-up recovery runs beside the logger: a restart after a crash serves (and logs) at once
//! while the crashed file is recovered on a low-priority thread, a shutdown in the middle loses
//! nothing (the partial waits for the next start), and retention applies to the recovered files.

mod log_common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use log_common::*;
use weaver_log::read::{read_log, ReadOptions};
use weaver_log::{LogContext, Logger, LoggerConfig, RecoveryState, RECOVERY_THREAD_NAME};

/// A crashed session's file: `decisions` decisions, finished, then cut before its summary and
/// left as `<name>.mcap.partial`, as a kill leaves it. Returns its path.
fn crashed_partial(dir: &Path, name: &str, decisions: std::ops::RangeInclusive<u64>) -> PathBuf {
    let scratch = dir.join(format!("scratch-{name}"));
    let mut config = LoggerConfig::new(&scratch);
    config.recover_on_start = false;
    config.log_frames = false;
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    for seq in decisions {
        fill_decision(&mut record, seq);
        while !p.decisions.push(&record) {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    let report = logger.shutdown().unwrap();
    let finished = std::fs::read(&report.files[0]).unwrap();
    let partial = dir.join(format!("{name}.mcap.partial"));
    std::fs::write(&partial, &finished[..finished.len() - 4096]).unwrap();
    std::fs::remove_dir_all(&scratch).unwrap();
    partial
}

fn names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .collect();
    names.sort();
    names
}

/// Waits (bounded: a hang becomes a failure) until `done`.
fn wait_until(what: &str, mut done: impl FnMut() -> bool) {
    let end = Instant::now() + Duration::from_secs(20);
    while !done() {
        assert!(Instant::now() < end, "timed out waiting until {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Nice values of this process's threads named `name` (from `/proc/self/task/*/stat`).
fn nice_of_threads(name: &str) -> Vec<i64> {
    let mut nice = Vec::new();
    for task in std::fs::read_dir("/proc/self/task").unwrap().flatten() {
        let comm = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
        if comm.trim_end() != name {
            continue;
        }
        let Ok(stat) = std::fs::read_to_string(task.path().join("stat")) else {
            continue;
        };
        // Fields after the parenthesised command name; nice is the 19th field of the line.
        let after = &stat[stat.rfind(')').unwrap() + 2..];
        let field: i64 = after.split(' ').nth(16).unwrap().parse().unwrap();
        nice.push(field);
    }
    nice
}

#[test]
fn the_logger_serves_while_a_crashed_file_waits_for_its_recovery() {
    let dir = temp_dir("log-recover-background");
    let partial = crashed_partial(&dir, "weaver-20261224T000000Z-p1-0000", 1..=200);
    let partial_bytes = std::fs::metadata(&partial).unwrap().len();

    // The recovery is held back (a slow disk); the new session must log regardless.
    let mut config = LoggerConfig::new(&dir);
    config.flush_interval = Duration::from_millis(5);
    config.log_frames = false;
    config.simulate_recovery_delay = Duration::from_secs(3600);
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    assert_eq!(logger.recovery(), RecoveryState::Running);
    // Bounded wait: a just-spawned thread lowers its priority as its first step (and the other
    // test's recovery thread may be that young).
    wait_until("the recovery thread runs at nice RECOVERY_NICE", || {
        let nice = nice_of_threads(RECOVERY_THREAD_NAME);
        !nice.is_empty()
            && nice
                .iter()
                .all(|&n| n == i64::from(weaver_log::RECOVERY_NICE))
    });
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    for seq in 1001..=1010 {
        fill_decision(&mut record, seq);
        assert!(p.decisions.push(&record));
    }
    wait_until("the new session's decisions are flushed", || {
        logger.stats().flushed[0] >= 10
    });
    assert_eq!(logger.recovery(), RecoveryState::Running);
    assert!(partial.exists(), "the crashed file is not recovered yet");

    // A shutdown ends the wait: nothing of the crashed file is lost or half written.
    let report = logger.shutdown().unwrap();
    let seqs: Vec<u64> = read_log(&report.files[0], ReadOptions::strict())
        .unwrap()
        .decisions
        .iter()
        .map(|d| d.batch_seq)
        .collect();
    assert_eq!(seqs, (1001..=1010).collect::<Vec<_>>());
    assert_eq!(std::fs::metadata(&partial).unwrap().len(), partial_bytes);
    let left = names(&dir);
    assert!(
        !left
            .iter()
            .any(|n| n.contains(".recovered") || n.ends_with(".recovering")),
        "a stopped recovery leaves no output: {left:?}"
    );

    // The next start recovers it.
    let (mut logger, _p) = Logger::start(LoggerConfig::new(&dir), LogContext::default()).unwrap();
    let RecoveryState::Finished(outcomes) = logger.wait_for_recovery() else {
        panic!("the recovery finishes: {:?}", logger.recovery());
    };
    assert_eq!(outcomes.len(), 1, "{outcomes:?}");
    assert_eq!(outcomes[0].0, partial);
    let recovered_messages = outcomes[0].1.as_ref().unwrap().messages;
    assert!(!partial.exists(), "a recovered partial is removed");
    let recovered = dir.join("weaver-20261224T000000Z-p1-0000.recovered.mcap");
    let file = read_log(&recovered, ReadOptions::strict()).unwrap();
    let n = file.decisions.len() as u64;
    assert!(n > 100, "most of the crashed decisions are back: {n}");
    assert!(file.decisions.iter().map(|d| d.batch_seq).eq(1..=n));
    assert_eq!(recovered_messages, file.topic_counts.values().sum::<u64>());
    logger.shutdown().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn retention_applies_to_the_recovered_files() {
    let dir = temp_dir("log-recover-retain");
    let older = crashed_partial(&dir, "weaver-20261224T000000Z-p1-0000", 1..=300);
    let newer = crashed_partial(&dir, "weaver-20261224T010000Z-p2-0000", 301..=600);
    let one = std::fs::metadata(&older).unwrap().len();
    let mut config = LoggerConfig::new(&dir);
    config.flush_interval = Duration::from_millis(5);
    config.log_frames = false;
    // Room for one recovered file (and the new session's), not for two.
    config.retain_bytes = Some(one * 3 / 2);
    let (mut logger, _p) = Logger::start(config, LogContext::default()).unwrap();
    let RecoveryState::Finished(outcomes) = logger.wait_for_recovery() else {
        panic!("the recovery finishes: {:?}", logger.recovery());
    };
    assert_eq!(outcomes.len(), 2, "{outcomes:?}");
    let older_out = dir.join("weaver-20261224T000000Z-p1-0000.recovered.mcap");
    let newer_out = dir.join("weaver-20261224T010000Z-p2-0000.recovered.mcap");
    wait_until("the older recovered file is pruned", || !older_out.exists());
    assert!(
        newer_out.exists(),
        "the newest finished file stays: {:?}",
        names(&dir)
    );
    assert!(!older.exists() && !newer.exists());
    let report = logger.shutdown().unwrap();
    assert!(report.files[0].exists());
    let _ = std::fs::remove_dir_all(&dir);
}
