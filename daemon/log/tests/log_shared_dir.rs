//! Two daemons writing into one log directory (the shipped systemd unit gives every
//! `--domain` instance `/var/log/weaver`): the second one's start-up recovery must take only
//! partials a crashed writer left, never the live file of a running one.

mod log_common;

use std::time::Duration;

use log_common::*;
use weaver_log::read::{read_log, ReadOptions};
use weaver_log::{LogContext, Logger, LoggerConfig, RecoveryState};

fn config(dir: &std::path::Path) -> LoggerConfig {
    let mut config = LoggerConfig::new(dir);
    config.flush_interval = Duration::from_millis(5);
    config
}

fn push(p: &mut weaver_log::LogProducers, seqs: std::ops::RangeInclusive<u64>) {
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    for seq in seqs {
        fill_decision(&mut record, seq);
        assert!(p.decisions.push(&record));
    }
}

fn partials(dir: &std::path::Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.ends_with(".mcap.partial"))
        .collect();
    names.sort();
    names
}

#[test]
fn a_second_logger_leaves_the_live_file_of_the_first_alone() {
    let dir = temp_dir("log-shared-dir");
    let (a, mut pa) = Logger::start(config(&dir), LogContext::default()).unwrap();
    push(&mut pa, 1..=5);
    // A's file exists, flushed at least once, when B starts.
    let live = partials(&dir);
    assert_eq!(live.len(), 1, "logger A has its file open: {live:?}");
    std::thread::sleep(Duration::from_millis(50));

    let (mut b, mut pb) = Logger::start(config(&dir), LogContext::default()).unwrap();
    assert_eq!(
        b.wait_for_recovery(),
        RecoveryState::Finished(&[]),
        "logger B found nothing crashed"
    );
    let now = partials(&dir);
    assert!(
        now.contains(&live[0]),
        "logger B's start-up recovery took logger A's live file {live:?}: {now:?}"
    );
    push(&mut pa, 6..=10);
    push(&mut pb, 101..=102);

    let ra = a.shutdown().expect("logger A finishes its file");
    let rb = b.shutdown().expect("logger B finishes its file");
    let seqs = |files: &[std::path::PathBuf]| -> Vec<u64> {
        files
            .iter()
            .flat_map(|f| read_log(f, ReadOptions::strict()).unwrap().decisions)
            .map(|d| d.batch_seq)
            .collect()
    };
    assert_eq!(
        seqs(&ra.files),
        (1..=10).collect::<Vec<_>>(),
        "A lost decisions"
    );
    assert_eq!(seqs(&rb.files), [101, 102]);
    let recovered: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.contains(".recovered"))
        .collect();
    assert!(recovered.is_empty(), "nothing had crashed: {recovered:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The bytes of a finished log of `n` decisions: what a crashed writer's partial holds and more,
/// so recovery would take it.
fn finished_log_bytes(dir: &std::path::Path, n: u64) -> Vec<u8> {
    let mut config = config(dir);
    config.recover_on_start = false;
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    push(&mut p, 1..=n);
    let files = logger.shutdown().unwrap().files;
    std::fs::read(&files[0]).unwrap()
}

// A start-up recovery took every `*.mcap.partial` in the directory, whatever its name: another
// program's unlocked partial, or a crashed partial of another `--domain`'s daemon (prefix
// `weaver-arm3`), which that daemon's own recovery then never found. Only partials named by this
// logger's prefix and name grammar are its to recover.
#[test]
fn start_up_recovery_takes_only_partials_of_its_own_prefix() {
    let dir = temp_dir("log-shared-dir-prefix");
    let bytes = finished_log_bytes(&dir.join("src"), 3);
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    let foreign = [
        "x.mcap.partial",
        "weaver-arm3-20261225T080000Z-p300-0000.mcap.partial",
        "weaver-.mcap.partial",
    ]
    .map(|name| logs.join(name));
    for path in &foreign {
        std::fs::write(path, &bytes).unwrap();
    }
    let ours = logs.join("weaver-20261225T080000Z-p301-0000.mcap.partial");
    std::fs::write(&ours, &bytes).unwrap();

    let (mut logger, _p) = Logger::start(config(&logs), LogContext::default()).unwrap();
    let RecoveryState::Finished(outcomes) = logger.wait_for_recovery() else {
        panic!("the start-up recovery finishes: {:?}", logger.recovery());
    };
    let taken: Vec<_> = outcomes.iter().map(|(p, _)| p.clone()).collect();
    assert_eq!(taken, [ours], "recovered {taken:?}");
    assert!(logs
        .join("weaver-20261225T080000Z-p301-0000.recovered.mcap")
        .exists());
    logger.shutdown().unwrap();
    for path in &foreign {
        assert_eq!(
            std::fs::read(path).unwrap(),
            bytes,
            "{} was touched",
            path.display()
        );
    }

    // The other daemon's logger recovers its own partial.
    let mut arm3 = config(&logs);
    arm3.file_prefix = "weaver-arm3".into();
    let (mut logger, _p) = Logger::start(arm3, LogContext::default()).unwrap();
    let RecoveryState::Finished(outcomes) = logger.wait_for_recovery() else {
        panic!("the start-up recovery finishes: {:?}", logger.recovery());
    };
    let taken: Vec<_> = outcomes.iter().map(|(p, _)| p.clone()).collect();
    assert_eq!(taken, std::slice::from_ref(&foreign[1]));
    logger.shutdown().unwrap();
    assert!(foreign[0].exists() && foreign[2].exists());
    let _ = std::fs::remove_dir_all(&dir);
}
