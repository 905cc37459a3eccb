//! A panic in the logger thread (a bug in the writer; no input is known to cause one) must not
//! go unnoticed while the daemon serves, nor lose records uncounted: the producers' state says
//! `Failed` at once (the daemon puts it in `Status::log_state`), every record pushed afterwards
//! is counted lost, the file flushed before the panic is left for recovery, and the shutdown
//! still names the panic.

mod log_common;

use std::time::{Duration, Instant};

use log_common::*;
use shm_types::LogState;
use weaver_log::read::{read_log, ReadOptions};
use weaver_log::{LogContext, LogError, Logger, LoggerConfig, RecoveryState};

/// The `.mcap.partial` files in `dir`.
fn partials(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".mcap.partial"))
        .collect()
}

#[test]
fn a_panicking_writer_is_visible_and_every_record_after_it_is_counted_lost() {
    let dir = temp_dir("log-panic");
    let mut config = LoggerConfig::new(&dir);
    config.flush_interval = Duration::from_millis(5);
    config.log_frames = false;
    config.recover_on_start = false;
    config.simulate_panic_at_decision = Some(3);
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    const PUSHED: u64 = 40;
    for seq in 1..=PUSHED {
        fill_decision(&mut record, seq);
        assert!(p.decisions.push(&record), "push {seq} refused");
        // Pushed one at a time, so none is refused by a full queue: each is written or lost.
        let end = Instant::now() + Duration::from_secs(30);
        while {
            let s = logger.stats();
            s.written[0] + s.lost[0] < seq
        } {
            assert!(
                Instant::now() < end,
                "decision {seq} was never taken off its queue: {:?} (state {:?})",
                logger.stats(),
                p.state()
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        if seq == 3 {
            // Flushed before the panic, so they stay in the file: what a flush confirmed is
            // not lost (otherwise the panic would take them too, as unflushed).
            while logger.stats().flushed[0] < 3 {
                assert!(Instant::now() < end, "never flushed: {:?}", logger.stats());
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        if seq == 4 {
            assert_eq!(
                p.state(),
                LogState::Failed,
                "the panic is visible while serving"
            );
        }
    }
    let s = logger.stats();
    assert_eq!(s.written[0], 3, "{s:?}");
    assert_eq!(s.lost[0], PUSHED - 3, "{s:?}");
    assert_eq!(p.decisions.dropped(), 0);
    assert_eq!(
        p.lost_records(),
        PUSHED - 3 + s.lost[1..].iter().sum::<u64>()
    );
    assert!(matches!(logger.shutdown(), Err(LogError::ThreadPanicked)));
    // What was flushed before the panic stays on disk for the next start's recovery.
    let partials = partials(&dir);
    assert_eq!(partials.len(), 1, "{partials:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A panic below the MCAP writer, in the middle of its work (a chunk being written out, its
/// stream taken out of it): as visible and as accounted as the one above, with no second panic
/// on the way out (that would abort the daemon; this test process would die with it), and the
/// file it leaves holds, recoverably, every decision flushed before it.
#[test]
fn a_panic_inside_the_mcap_writer_leaves_a_recoverable_file() {
    let dir = temp_dir("log-panic-inside");
    let mut config = LoggerConfig::new(&dir);
    config.flush_interval = Duration::from_millis(5);
    config.log_frames = false;
    config.recover_on_start = false;
    config.simulate_panic_after_bytes = Some(256 * 1024);
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    let mut flushed_before = 0;
    let mut pushed = 0;
    let mut lost_after = 0;
    while lost_after < 5 {
        pushed += 1;
        assert!(
            pushed < 10_000,
            "the writer never reached its fault: {:?}",
            logger.stats()
        );
        fill_decision(&mut record, pushed);
        assert!(p.decisions.push(&record), "push {pushed} refused");
        let end = Instant::now() + Duration::from_secs(30);
        while {
            let s = logger.stats();
            s.written[0] + s.lost[0] - s.abandoned[0] < pushed
        } {
            assert!(
                Instant::now() < end,
                "decision {pushed} never taken: {:?}",
                logger.stats()
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        // One flush per decision, so the fault hits a flush with a decision in it.
        let end = Instant::now() + Duration::from_secs(30);
        while p.state() == LogState::Writing && logger.stats().flushed[0] < pushed {
            assert!(Instant::now() < end, "never flushed: {:?}", logger.stats());
            std::thread::sleep(Duration::from_millis(1));
        }
        match p.state() {
            LogState::Writing => flushed_before = logger.stats().flushed[0],
            LogState::Failed => lost_after += 1,
            other => panic!("log state {other:?}"),
        }
    }
    let s = logger.stats();
    // `lost` holds the written ones the fault took before a flush confirmed them (`abandoned`)
    // and those taken off the queue after it.
    assert_eq!(
        s.written[0] + s.lost[0] - s.abandoned[0],
        pushed,
        "every decision taken once: {s:?}"
    );
    assert!(
        flushed_before > 0,
        "some decisions were flushed before the fault: {s:?}"
    );
    assert_eq!(
        s.flushed[0], flushed_before,
        "no flush after the fault: {s:?}"
    );
    assert_eq!(
        s.lost[0],
        pushed - flushed_before,
        "every decision no flush confirmed is counted lost: {s:?}"
    );
    assert!(matches!(logger.shutdown(), Err(LogError::ThreadPanicked)));

    let partials = partials(&dir);
    assert_eq!(partials.len(), 1, "{partials:?}");
    // The dead writer's lock is gone with it: a logger started again in this process (the
    // failed one's descriptor is still open) recovers the file at once.
    let (mut again, _p) = Logger::start(LoggerConfig::new(&dir), LogContext::default()).unwrap();
    let RecoveryState::Finished(outcomes) = again.wait_for_recovery() else {
        panic!("the recovery finishes: {:?}", again.recovery());
    };
    assert_eq!(outcomes.len(), 1, "the failed writer's file: {outcomes:?}");
    assert_eq!(outcomes[0].0, partials[0]);
    let report = outcomes[0].1.as_ref().unwrap().clone();
    let name = partials[0].file_name().unwrap().to_str().unwrap();
    let out = dir.join(name.replace(".mcap.partial", ".recovered.mcap"));
    let file = read_log(&out, ReadOptions::strict()).unwrap();
    let seqs: Vec<u64> = file.decisions.iter().map(|d| d.batch_seq).collect();
    let n = seqs.len() as u64;
    assert!(
        n >= flushed_before,
        "{n} decisions recovered, {flushed_before} were flushed before the fault ({report:?})"
    );
    assert_eq!(seqs, (1..=n).collect::<Vec<_>>());
    again.shutdown().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}
