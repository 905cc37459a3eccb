//! Two runs that start in the same UTC second (a fast supervisor restart, two loggers in one
//! process) get different session ids: neither overwrites the other's finished file, and each
//! file holds its own run's decisions.

mod log_common;

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use log_common::*;
use weaver_log::read::{read_log, ReadOptions};
use weaver_log::{LogContext, Logger, LoggerConfig};

fn run(dir: &std::path::Path, seq: u64) -> std::path::PathBuf {
    let mut config = LoggerConfig::new(dir);
    config.flush_interval = Duration::from_millis(5);
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    fill_decision(&mut record, seq);
    assert!(p.decisions.push(&record));
    let report = logger.shutdown().unwrap();
    assert_eq!(report.files.len(), 1);
    report.files[0].clone()
}

#[test]
fn two_runs_in_one_second_keep_their_own_files() {
    let dir = temp_dir("log-session");
    // Start at the beginning of a second, so both runs fall in it (each takes milliseconds).
    let now = || SystemTime::now().duration_since(UNIX_EPOCH).unwrap();
    let second = now().as_secs();
    while now().as_secs() == second {
        std::thread::sleep(Duration::from_millis(1));
    }
    let a = run(&dir, 1);
    let b = run(&dir, 2);
    assert_ne!(a, b, "the second run reused the first run's file name");
    let seqs = |path: &std::path::Path| -> Vec<u64> {
        read_log(path, ReadOptions::strict())
            .unwrap()
            .decisions
            .iter()
            .map(|d| d.batch_seq)
            .collect()
    };
    assert_eq!(seqs(&a), [1], "the first run's log was overwritten");
    assert_eq!(seqs(&b), [2]);
    let session = |path: &std::path::Path| {
        read_log(path, ReadOptions::strict())
            .unwrap()
            .session()
            .map(str::to_string)
    };
    assert_ne!(session(&a), session(&b));
    // Names still sort in start order: the second run's id extends the first's.
    let mut names = vec![b.clone(), a.clone()];
    names.sort();
    assert_eq!(names, [a, b]);
    let _ = std::fs::remove_dir_all(&dir);
}
