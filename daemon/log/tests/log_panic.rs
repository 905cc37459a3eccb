//! A panic in the logger thread (a bug in the writer; no input is known to cause one) must not
//! go unnoticed while the daemon serves, nor lose records uncounted: the producers' state says
//! `Failed` at once (the daemon puts it in `Status::log_state`), every record pushed afterwards
//! is counted lost, the file flushed before the panic is left for recovery, and the shutdown
//! still names the panic.

mod log_common;

use std::time::{Duration, Instant};

use log_common::*;
use shm_types::LogState;
use weaver_log::{LogContext, LogError, Logger, LoggerConfig};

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
    let partials: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".mcap.partial"))
        .collect();
    assert_eq!(partials.len(), 1, "{partials:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
