//! An idle daemon (up, no policy sending batches, no camera) still logs robot states and status,
//! but rotating by age then starts file after file that repeats the frame window and the task
//! and holds nothing new to audit. The age rotation waits for something to log; the size bound
//! still applies.

mod log_common;

use std::time::{Duration, Instant};

use log_common::*;
use weaver_log::{LogContext, Logger, LoggerConfig};

#[test]
fn an_idle_logger_does_not_rotate_by_age_until_something_new_arrives() {
    let dir = temp_dir("log-idle");
    let mut config = LoggerConfig::new(&dir);
    config.flush_interval = Duration::from_millis(2);
    config.rotate_interval = Duration::from_millis(20);
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    assert!(p.tasks.push(&task(1)));
    for seq in 1..=4 {
        assert!(p.frames.push(&frame(seq)));
    }
    // 400 ms idle: robot states and status only (20 rotation intervals).
    let end = Instant::now() + Duration::from_millis(400);
    let mut seq = 0;
    while Instant::now() < end {
        seq += 1;
        let _ = p.robot_states.push(&robot_state(seq));
        std::thread::sleep(Duration::from_millis(2));
    }
    let idle_files = logger.stats().files_finished;
    assert!(
        idle_files <= 1,
        "{idle_files} files finished while idle, each repeating the frame window"
    );
    // Activity again: the age rotation resumes.
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    let end = Instant::now() + Duration::from_secs(30);
    let mut k = 0;
    while logger.stats().files_finished < idle_files + 2 {
        assert!(Instant::now() < end, "no rotation after decisions resumed");
        k += 1;
        fill_decision(&mut record, k);
        let _ = p.decisions.push(&record);
        std::thread::sleep(Duration::from_millis(5));
    }
    logger.shutdown().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}
