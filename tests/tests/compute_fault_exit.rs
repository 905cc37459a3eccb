//! A compute thread that panics on every batch: each batch still gets a decision
//! (`fallback_compute_fault`), `Status` counts the faults, and after
//! `MAX_CONSECUTIVE_COMPUTE_FAULTS` in a row the I/O loop ends with an error (weaverd then exits
//! non-zero for its supervisor) instead of serving fallbacks forever.

#[path = "../../daemon/tests/safety_common/mod.rs"]
mod safety_common;

use std::time::Duration;

use core::sync::atomic::AtomicBool;
use daemon::io::{IoObserver, MAX_CONSECUTIVE_COMPUTE_FAULTS};
use daemon::planner::outbox::{DecisionInfo, DecisionObserver};
use safety_common::*;
use shm_types::services::{Stream, WeaverIpc};
use shm_types::{DecisionReason, LatentFrame, RobotState, Status, TaskEmbedding, ValidationError};
use tests::{Client, Svc};

struct Quiet;
impl DecisionObserver for Quiet {
    fn on_decision(&mut self, _: &DecisionInfo<'_>) {}
}
impl IoObserver for Quiet {
    fn on_frame(&mut self, _: &LatentFrame) {}
    fn on_task(&mut self, _: &TaskEmbedding) {}
    fn on_robot_state(&mut self, _: &RobotState) {}
    fn on_status(&mut self, _: &Status) {}
    fn on_rejection(&mut self, _: Stream, _: &ValidationError) {}
    fn log_records_dropped(&self) -> u64 {
        0
    }
}

#[test]
fn repeated_compute_panics_are_counted_answered_and_end_the_serve_loop_with_an_error() {
    let ipc = WeaverIpc::unique_for_test("fault_exit");
    let mut h = Harness::new();
    h.set_script(Script::Panic);
    let peer_ipc = ipc.clone();
    let peer = std::thread::spawn(move || {
        let client = Client::open(&peer_ipc);
        assert!(client.wait_for_daemon(Duration::from_secs(30)));
        client.send_task(&task());
        for seq in 1..=2 {
            client.send_frame(&frame(seq, now()));
        }
        std::thread::sleep(Duration::from_millis(200));
        let mut reasons = Vec::new();
        for seq in 1..=MAX_CONSECUTIVE_COMPUTE_FAULTS as u64 {
            client.send_batch(&batch(seq, 2, 2, 5_000_000_000));
            let d = client
                .next_decision(Duration::from_secs(30))
                .expect("a decision for every batch");
            reasons.push((d.batch_seq, d.reason()));
        }
        reasons
    });
    let node = ipc.node::<Svc>("weaverd-test").unwrap();
    let stop = AtomicBool::new(false);
    let served = daemon::io::serve(&ipc, &node, &mut h.planner, &mut Quiet, 50_000_000, &stop);
    let err = served.expect_err("the serve loop gives up on a broken compute thread");
    assert!(err.to_string().contains("panicked"), "{err}");
    assert_eq!(
        h.planner.status().compute_faults,
        MAX_CONSECUTIVE_COMPUTE_FAULTS as u64
    );
    let reasons = peer.join().unwrap();
    for (k, (seq, reason)) in reasons.iter().enumerate() {
        assert_eq!(*seq, k as u64 + 1);
        assert_eq!(*reason, Some(DecisionReason::FallbackComputeFault));
    }
    assert_eq!(reasons.len(), MAX_CONSECUTIVE_COMPUTE_FAULTS as usize);
}
