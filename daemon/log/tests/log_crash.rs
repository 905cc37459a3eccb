//! SIGKILL while logging: everything flushed before the kill is recovered into a valid, indexed
//! file that both readers accept; a crashed file is refused by the strict reader with a typed error.

mod log_common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use log_common::*;
use weaver_log::read::{read_log, LogReadError, ReadOptions};
use weaver_log::recover::{recover_file, recover_partials};
use weaver_log::schema::TOPIC_DECISION_RECORD;
use weaver_log::{LogContext, Logger, LoggerConfig, RecoveryState};

const CHILD_ENV: &str = "WEAVER_LOG_CRASH_CHILD_DIR";

/// The child: logs decisions forever and reports on stdout how many are durable after each flush.
/// Run only by `killed_writer_loses_at_most_the_last_flush_interval`.
#[test]
#[ignore = "child process of the crash test"]
fn crash_child() {
    let Ok(dir) = std::env::var(CHILD_ENV) else {
        return;
    };
    let mut config = LoggerConfig::new(dir);
    config.flush_interval = Duration::from_millis(100);
    config.chunk_bytes = 256 * 1024;
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    let mut reported = 0;
    for seq in 1.. {
        fill_decision(&mut record, seq);
        while !p.decisions.push(&record) {
            std::thread::sleep(Duration::from_millis(1));
        }
        std::thread::sleep(Duration::from_millis(2));
        let flushed = logger.stats().flushed[0];
        if flushed != reported {
            reported = flushed;
            println!("flushed {flushed}");
        }
    }
}

#[test]
fn killed_writer_loses_at_most_the_last_flush_interval() {
    let dir = temp_dir("log-crash");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--ignored",
            "--exact",
            "crash_child",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, &dir)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut flushes = 0;
    let mut durable = 0u64;
    while flushes < 4 {
        let line = lines.next().expect("child exited early").unwrap();
        if let Some(n) = line.strip_prefix("flushed ") {
            durable = n.parse().unwrap();
            flushes += 1;
        }
    }
    // Kill mid-interval, so the file most likely ends inside an open chunk with placeholder lengths.
    std::thread::sleep(Duration::from_millis(50));
    child.kill().unwrap(); // SIGKILL: no destructor, no finish()
    child.wait().unwrap();
    assert!(durable > 0);

    let partials: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".mcap.partial"))
        .collect();
    assert_eq!(
        partials.len(),
        1,
        "the killed writer leaves its file unfinished"
    );
    let err = read_log(&partials[0], ReadOptions::strict()).unwrap_err();
    assert!(
        matches!(err, LogReadError::Unfinished | LogReadError::Mcap(_)),
        "{err}"
    );

    let out = dir.join("recovered.mcap");
    let report = recover_file(&partials[0], &out).unwrap();
    let file = read_log(&out, ReadOptions::strict()).unwrap();
    let seqs: Vec<u64> = file.decisions.iter().map(|d| d.batch_seq).collect();
    let n = seqs.len() as u64;
    // Everything durable at the last flush the child reported is back, without holes.
    eprintln!(
        "recovered {n}, durable at last report {durable}, stopped by {:?}",
        report.stopped_by
    );
    assert!(
        n >= durable,
        "recovered {n} decisions, {durable} were flushed before the kill"
    );
    assert_eq!(seqs, (1..=n).collect::<Vec<_>>());
    let mut expected = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    for d in &file.decisions {
        fill_decision(&mut expected, d.batch_seq);
        assert!(weaver_log::bytes_of(&**d) == weaver_log::bytes_of(&*expected));
    }
    assert_eq!(report.messages, file.topic_counts.values().sum::<u64>());
    let py = python_read(std::slice::from_ref(&out));
    assert_eq!(py_count(&py, TOPIC_DECISION_RECORD), n);

    // A logger started in the same directory recovers the partial (beside its own first file).
    let (mut logger, _p) = Logger::start(LoggerConfig::new(&dir), LogContext::default()).unwrap();
    let RecoveryState::Finished(at_start) = logger.wait_for_recovery() else {
        panic!("the start-up recovery finishes: {:?}", logger.recovery());
    };
    assert_eq!(at_start.len(), 1);
    assert_eq!(at_start[0].1.as_ref().unwrap().messages, report.messages);
    assert!(!partials[0].exists(), "a recovered partial is removed");
    logger.shutdown().unwrap();
    assert!(
        recover_partials(&dir, "weaver").is_empty(),
        "nothing left to recover"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
