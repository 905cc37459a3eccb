//! The log directory removed under a running logger (`rm -rf`, a lazy unmount): writes through
//! the open descriptor keep succeeding, into a file nobody can read. The logger must notice at
//! its next flush, count every record of that file lost, say so in its state, recreate the
//! directory and go on in a new file — not report them written and flushed.

mod log_common;

use std::time::{Duration, Instant};

use log_common::*;
use shm_types::LogState;
use weaver_log::read::{read_log, ReadOptions};
use weaver_log::{LogContext, LogProducers, Logger, LoggerConfig, LoggerStats};

fn wait_for(logger: &Logger, what: &str, done: impl Fn(&LoggerStats) -> bool) {
    let end = Instant::now() + Duration::from_secs(30);
    while !done(&logger.stats()) {
        assert!(Instant::now() < end, "{what}: {:?}", logger.stats());
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn a_removed_log_directory_counts_its_records_lost_and_logging_resumes() {
    let dir = temp_dir("log-lost-dir");
    let mut config = LoggerConfig::new(&dir);
    config.flush_interval = Duration::from_millis(5);
    config.log_frames = false;
    config.recover_on_start = false;
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    assert_eq!(p.state(), LogState::Writing);
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    let push = |p: &mut LogProducers, record: &mut weaver_log::DecisionRecord, seq| {
        fill_decision(record, seq);
        assert!(p.decisions.push(record), "push {seq} refused");
    };
    for seq in 1..=3 {
        push(&mut p, &mut record, seq);
    }
    wait_for(&logger, "three decisions flushed", |s| s.flushed[0] >= 3);

    std::fs::remove_dir_all(&dir).unwrap();
    for seq in 4..=8 {
        push(&mut p, &mut record, seq);
    }
    wait_for(&logger, "the removed file noticed", |s| s.files_lost >= 1);
    wait_for(&logger, "a new file opened", |_| {
        p.state() == LogState::Writing
    });
    for seq in 9..=10 {
        push(&mut p, &mut record, seq);
    }
    wait_for(&logger, "ten decisions taken", |s| s.written[0] >= 10);
    let report = logger
        .shutdown()
        .expect("a removed directory is no logger failure");
    let s = report.stats;
    println!("{s:?}");

    // Nothing pushed vanished uncounted: each decision is in a readable file or counted lost.
    let readable: u64 = report
        .files
        .iter()
        .map(|f| read_log(f, ReadOptions::strict()).unwrap().decisions.len() as u64)
        .sum();
    assert_eq!(readable + s.lost[0], 10, "readable {readable}, {s:?}");
    // The three flushed before the removal were in the removed file.
    assert!(s.lost[0] >= 3, "{s:?}");
    assert_eq!(s.files_lost, 1, "{s:?}");
    // Logging resumed in the recreated directory.
    assert!(
        readable >= 2,
        "decisions 9 and 10 are in the new file: {readable}"
    );
    assert!(report.files.iter().all(|f| f.starts_with(&dir)));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Removed between two flushes, right before the stop: finishing it then fails at its rename,
/// which counted only the unflushed records lost, and the flushed ones as written into a file
/// that no longer exists.
#[test]
fn a_directory_removed_just_before_the_stop_counts_the_whole_file_lost() {
    let dir = temp_dir("log-lost-dir-stop");
    let mut config = LoggerConfig::new(&dir);
    config.flush_interval = Duration::from_millis(5);
    config.log_frames = false;
    config.recover_on_start = false;
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    for seq in 1..=3 {
        fill_decision(&mut record, seq);
        assert!(p.decisions.push(&record));
    }
    wait_for(&logger, "three decisions flushed", |s| s.flushed[0] >= 3);
    std::fs::remove_dir_all(&dir).unwrap();
    let report = logger.shutdown().expect("no logger failure");
    let s = report.stats;
    assert_eq!(s.lost[0], 3, "{s:?}");
    assert_eq!(s.files_lost, 1, "{s:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
