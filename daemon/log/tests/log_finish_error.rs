//! An error finishing a file (the summary written onto a full disk, the directory renamed or
//! removed under the logger) is what a full disk during a write already is: counted, logged, the
//! file left for recovery, and the logger goes on. It must not turn the daemon's clean stop,
//! hours later, into an error exit that hides the run's report.

mod log_common;

use std::time::{Duration, Instant};

use log_common::*;
use weaver_log::{LogContext, Logger, LoggerConfig};

#[test]
fn a_failed_rotation_is_counted_and_the_shutdown_still_reports() {
    let root = temp_dir("log-finish-error");
    let dir = root.join("log");
    let mut config = LoggerConfig::new(&dir);
    config.flush_interval = Duration::from_millis(5);
    config.rotate_interval = Duration::from_millis(30);
    config.log_frames = false;
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    fill_decision(&mut record, 1);
    assert!(p.decisions.push(&record));
    // The directory goes away under the open file: its rename at the rotation fails.
    let moved = root.join("moved");
    std::fs::rename(&dir, &moved).unwrap();
    let end = Instant::now() + Duration::from_secs(30);
    while logger.stats().write_errors == 0 {
        assert!(
            Instant::now() < end,
            "the failed rotation was never counted"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let report = logger
        .shutdown()
        .expect("a failed rotation hours ago does not fail the clean stop");
    assert!(report.stats.write_errors >= 1, "{:?}", report.stats);
    // The decision flushed before the failure is in the moved file, for recovery.
    let partials: Vec<_> = std::fs::read_dir(&moved)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".mcap.partial"))
        .collect();
    assert_eq!(partials.len(), 1, "{partials:?}");
    let _ = std::fs::remove_dir_all(&root);
}
