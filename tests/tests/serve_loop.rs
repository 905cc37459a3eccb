//! The I/O loop (`daemon::io::serve`) in-process, with the scripted backend and real iceoryx2
//! services between threads:
//! * a compute thread that panics on every batch: each batch still gets a decision
//!   (`fallback_compute_fault`), `Status` counts the faults, and after
//!   `MAX_CONSECUTIVE_COMPUTE_FAULTS` in a row the loop ends with an error (weaverd then exits
//!   non-zero for its supervisor) instead of serving fallbacks forever;
//! * a frame published after the loop drained the frames and before it took the batch that
//!   refers to it (the race a preempted I/O thread meets) still reaches the planner first.

#[path = "../../daemon/tests/safety_common/mod.rs"]
mod safety_common;

use std::time::Duration;

use core::sync::atomic::{AtomicBool, Ordering};
use daemon::io::{IoObserver, MAX_CONSECUTIVE_COMPUTE_FAULTS, MAX_SAMPLES_PER_DRAIN};
use daemon::planner::outbox::{DecisionInfo, DecisionObserver};
use safety_common::*;
use shm_types::services::{Stream, WeaverIpc};
use shm_types::{DecisionReason, LatentFrame, RobotState, Status, TaskEmbedding, ValidationError};
use std::sync::Arc;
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

/// The serve loop's ports, as the daemon opens them.
fn ports(ipc: &WeaverIpc, node: &iceoryx2::node::Node<Svc>) -> daemon::io::ServePorts {
    daemon::io::ServePorts::open(ipc, node).expect("serve ports")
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
    let served = daemon::io::serve(
        ports(&ipc, &node),
        &mut h.planner,
        &mut Quiet,
        50_000_000,
        &stop,
    );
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

/// The peer's opening, published by the observer's own client from the loop's status callback
/// (each stream admits one publisher, so the observer that publishes from inside the drains is the
/// whole peer): frames 1 and 2 at the first status, the task at the first status that counts both
/// frames. The frames are taken in a wake-up of their own; the task then wakes the loop with no
/// frame queued.
#[derive(Default)]
struct Opening {
    frames_sent: bool,
    task_sent: bool,
}
impl Opening {
    fn on_status(&mut self, client: &Client, status: &Status) {
        if !self.frames_sent {
            self.frames_sent = true;
            for seq in 1..=2 {
                client.send_frame(&frame(seq, now()));
            }
        } else if !self.task_sent && status.frames_received >= 2 {
            self.task_sent = true;
            client.send_task(&task());
        }
    }
}

/// An observer that is also the peer: it publishes through its client, and at each decision the
/// loop publishes, takes it from the client's subscriber (read while the loop's publisher exists).
trait Peer: IoObserver {
    fn take_answers(&mut self) -> Vec<Box<shm_types::PlanDecision>>;
}

/// What `client` received of the decision just published.
fn receive_answer(client: &Client, answers: &mut Vec<Box<shm_types::PlanDecision>>) {
    answers.extend(client.next_decision(Duration::from_secs(5)));
}

/// Runs the serve loop (until `stop`) against the observer as peer, which opens with
/// [`Opening`] and drives the rest (publishing from inside the loop's drains) and raises `stop`.
/// Returns the first decision its client received.
fn serve_until_answered(
    ipc: &WeaverIpc,
    h: &mut Harness,
    observer: &mut impl Peer,
    stop: &AtomicBool,
) -> Box<shm_types::PlanDecision> {
    let node = ipc.node::<Svc>("weaverd-test").unwrap();
    let served = daemon::io::serve(
        ports(ipc, &node),
        &mut h.planner,
        observer,
        50_000_000,
        stop,
    );
    served.expect("the loop ends at the stop flag");
    observer
        .take_answers()
        .into_iter()
        .next()
        .expect("the batch was answered")
}

/// Publishes, from inside the loop's context drain (at the task, which is drained after the
/// frames), the frame a batch refers to and then that batch: the interleaving of a peer that
/// publishes frame then batch while the I/O thread is between its frame drain and its batch
/// drain, made deterministic. Stops the loop at the first decision.
struct PublishesBetweenDrains {
    client: Client,
    answers: Vec<Box<shm_types::PlanDecision>>,
    opening: Opening,
    fired: bool,
    reasons: Vec<Option<DecisionReason>>,
    stop: Arc<AtomicBool>,
}
impl DecisionObserver for PublishesBetweenDrains {
    fn on_decision(&mut self, info: &DecisionInfo<'_>) {
        self.reasons.push(info.decision.reason());
        receive_answer(&self.client, &mut self.answers);
        self.stop.store(true, Ordering::Relaxed);
    }
}
impl IoObserver for PublishesBetweenDrains {
    fn on_frame(&mut self, _: &LatentFrame) {}
    fn on_task(&mut self, _: &TaskEmbedding) {
        if !self.fired {
            self.fired = true;
            self.client.send_frame(&frame(3, now()));
            self.client.send_batch(&batch(1, 3, 2, 5_000_000_000));
        }
    }
    fn on_robot_state(&mut self, _: &RobotState) {}
    fn on_status(&mut self, status: &Status) {
        self.opening.on_status(&self.client, status);
    }
    fn on_rejection(&mut self, _: Stream, _: &ValidationError) {}
    fn log_records_dropped(&self) -> u64 {
        0
    }
}
impl Peer for PublishesBetweenDrains {
    fn take_answers(&mut self) -> Vec<Box<shm_types::PlanDecision>> {
        std::mem::take(&mut self.answers)
    }
}

#[test]
fn a_frame_published_between_the_frame_drain_and_its_batch_reaches_the_planner_first() {
    let ipc = WeaverIpc::unique_for_test("drain_race");
    let mut h = Harness::new();
    let stop = Arc::new(AtomicBool::new(false));
    let mut observer = PublishesBetweenDrains {
        client: Client::open(&ipc),
        answers: Vec::new(),
        opening: Opening::default(),
        fired: false,
        reasons: Vec::new(),
        stop: stop.clone(),
    };
    // Frames 1 and 2 are taken in a wake-up of their own; the task then wakes the loop with no
    // frame queued, and the observer publishes from inside that drain.
    let published = serve_until_answered(&ipc, &mut h, &mut observer, &stop);
    assert!(observer.fired, "the task reached the observer");
    assert_eq!(published.batch_seq, 1);
    assert_eq!(published.frame_seq, 3);
    // Without the second drain the batch finds no frame 3 in the ring: fallback_no_context.
    assert_eq!(
        published.reason(),
        Some(DecisionReason::Best),
        "{:?}",
        published.reason()
    );
    assert_eq!(observer.reasons, vec![Some(DecisionReason::Best)]);
    assert_eq!(h.planner.status().frames_received, 3);
}

/// A peer that publishes frames as fast as the loop takes them: every frame the loop accepts
/// publishes the next one, so the frame queue never empties. At the task it publishes a batch
/// due `deadline_in_ns` later. Stops flooding at the first decision or after `flood_for`. Each
/// frame costs the loop `frame_cost` more (a big frame copied, checked and logged on a loaded
/// machine).
struct FloodsFrames {
    client: Client,
    answers: Vec<Box<shm_types::PlanDecision>>,
    opening: Opening,
    next_seq: u64,
    deadline_in_ns: u64,
    frame_cost: Duration,
    /// Start the flood at the first status after the batch (the batch then computes with its
    /// frame, which the flood would otherwise push out of the ring first), not at the task.
    flood_after_status: bool,
    batch_deadline_ns: Option<u64>,
    decisions: Vec<(Option<DecisionReason>, u64)>,
    /// Whether the flood was still running when the first decision arrived.
    flooding_at_decision: Option<bool>,
    started: std::time::Instant,
    flood_for: Duration,
    stop: Arc<AtomicBool>,
}
impl DecisionObserver for FloodsFrames {
    fn on_decision(&mut self, info: &DecisionInfo<'_>) {
        self.flooding_at_decision
            .get_or_insert(self.started.elapsed() < self.flood_for);
        self.decisions
            .push((info.decision.reason(), info.decision.published_ns));
        receive_answer(&self.client, &mut self.answers);
        self.stop.store(true, Ordering::Relaxed);
    }
}
impl IoObserver for FloodsFrames {
    fn on_frame(&mut self, _: &LatentFrame) {
        if self.batch_deadline_ns.is_some()
            && self.decisions.is_empty()
            && self.started.elapsed() < self.flood_for
        {
            std::thread::sleep(self.frame_cost);
            self.next_seq += 1;
            self.client.send_frame(&frame(self.next_seq, now()));
        }
    }
    fn on_task(&mut self, _: &TaskEmbedding) {
        if self.batch_deadline_ns.is_none() {
            let b = batch(1, 2, 2, self.deadline_in_ns);
            self.batch_deadline_ns = Some(b.deadline_ns);
            self.client.send_batch(&b);
            if !self.flood_after_status {
                self.next_seq += 1;
                self.client.send_frame(&frame(self.next_seq, now()));
            }
        }
    }
    fn on_robot_state(&mut self, _: &RobotState) {}
    fn on_status(&mut self, status: &Status) {
        self.opening.on_status(&self.client, status);
        if self.flood_after_status && self.next_seq == 2 && status.batches_received == 1 {
            self.next_seq += 1;
            self.client.send_frame(&frame(self.next_seq, now()));
        }
    }
    fn on_rejection(&mut self, _: Stream, _: &ValidationError) {}
    fn log_records_dropped(&self) -> u64 {
        0
    }
}
impl Peer for FloodsFrames {
    fn take_answers(&mut self) -> Vec<Box<shm_types::PlanDecision>> {
        std::mem::take(&mut self.answers)
    }
}

// A flooding publisher must not keep the loop inside its input drain: each drain takes at most
// MAX_SAMPLES_PER_DRAIN samples per stream, so the batch gets its decision while the frames keep
// coming. (Before, the drain ran until the queue was empty, which it never was: no decision
// until the flood stopped.)
#[test]
fn a_peer_flooding_frames_does_not_starve_the_deadline() {
    let ipc = WeaverIpc::unique_for_test("frame_flood");
    let mut h = Harness::new();
    let stop = Arc::new(AtomicBool::new(false));
    let mut observer = FloodsFrames {
        client: Client::open(&ipc),
        answers: Vec::new(),
        opening: Opening::default(),
        next_seq: 2,
        deadline_in_ns: 3_000_000_000,
        frame_cost: Duration::ZERO,
        flood_after_status: false,
        batch_deadline_ns: None,
        decisions: Vec::new(),
        flooding_at_decision: None,
        started: std::time::Instant::now(),
        flood_for: Duration::from_secs(8),
        stop: stop.clone(),
    };
    let published = serve_until_answered(&ipc, &mut h, &mut observer, &stop);
    assert_eq!(published.batch_seq, 1);
    let deadline = observer.batch_deadline_ns.expect("the batch went out");
    let (reason, published_ns) = observer.decisions[0];
    // Answered while the frames still kept coming, and not by the deadline rule: the batch was
    // taken while its deadline lay ahead (the old loop took it only once the flood stopped, 8 s
    // in: a `fallback_deadline` for a deadline already past). Its frame 2 has left the ring by
    // then (the flood's frames are newer), so the answer is `fallback_no_context`.
    assert_eq!(observer.flooding_at_decision, Some(true));
    assert_ne!(reason, Some(DecisionReason::FallbackDeadline));
    assert!(published_ns <= deadline);
    assert!(
        h.planner.status().frames_received >= 2 + MAX_SAMPLES_PER_DRAIN as u64,
        "the flood ran ({} frames)",
        h.planner.status().frames_received
    );
}

// The flood again, with frames that cost the loop 0.3 ms each and a compute that never finishes:
// the batch's deadline fallback must go out by its deadline while the frames keep coming. The
// fallback is served between two samples of a drain; before, it waited for the drains to end (64
// frames of 0.3 ms, ~19 ms: 13-19 ms after the deadline), and went out after the deadline. The
// margin is weaverd's default (5 ms), not the harness's 1 ms: one 0.3 ms frame plus a wake-up on
// a loaded 2-core machine took more than 1 ms (358 µs late once, while a build ran beside it),
// and 5 ms is still far below what the drains held the fallback back.
#[test]
fn a_flood_of_costly_frames_does_not_hold_back_a_deadline_fallback() {
    let ipc = WeaverIpc::unique_for_test("costly_flood");
    let mut h = Harness::with_settings(daemon::planner::cycle::PlannerSettings {
        margin_ns: 5_000_000,
        ..settings()
    });
    h.set_script(Script::Stall);
    let stop = Arc::new(AtomicBool::new(false));
    let mut observer = FloodsFrames {
        client: Client::open(&ipc),
        answers: Vec::new(),
        opening: Opening::default(),
        next_seq: 2,
        deadline_in_ns: 150_000_000,
        frame_cost: Duration::from_micros(300),
        flood_after_status: true,
        batch_deadline_ns: None,
        decisions: Vec::new(),
        flooding_at_decision: None,
        started: std::time::Instant::now(),
        flood_for: Duration::from_secs(8),
        stop: stop.clone(),
    };
    let published = serve_until_answered(&ipc, &mut h, &mut observer, &stop);
    assert_eq!(published.batch_seq, 1);
    let deadline = observer.batch_deadline_ns.expect("the batch went out");
    let (reason, published_ns) = observer.decisions[0];
    assert_eq!(observer.flooding_at_decision, Some(true));
    assert_eq!(reason, Some(DecisionReason::FallbackDeadline));
    assert!(
        published_ns <= deadline,
        "the fallback went out {} µs after the deadline",
        (published_ns - deadline) / 1000
    );
    assert!(
        h.planner.status().frames_received >= 2 + MAX_SAMPLES_PER_DRAIN as u64,
        "the flood ran ({} frames)",
        h.planner.status().frames_received
    );
}

/// The whole peer, driven from the loop's status callback: the task and frames 1 and 2 at the
/// first status, batches 1 and 2 once the frames are taken, and at the first status after the
/// loop has taken both batches a third, then it raises `stop`: the third is still in the
/// subscriber's buffer when the loop ends.
struct StopsWithABatchWaiting {
    client: Client,
    answers: Vec<Box<shm_types::PlanDecision>>,
    step: u32,
    stop: Arc<AtomicBool>,
}
impl DecisionObserver for StopsWithABatchWaiting {
    fn on_decision(&mut self, _: &DecisionInfo<'_>) {
        receive_answer(&self.client, &mut self.answers);
    }
}
impl IoObserver for StopsWithABatchWaiting {
    fn on_frame(&mut self, _: &LatentFrame) {}
    fn on_task(&mut self, _: &TaskEmbedding) {}
    fn on_robot_state(&mut self, _: &RobotState) {}
    fn on_status(&mut self, status: &Status) {
        match self.step {
            0 => {
                self.client.send_task(&task());
                for seq in 1..=2 {
                    self.client.send_frame(&frame(seq, now()));
                }
            }
            1 if status.frames_received >= 2 && status.tasks_received >= 1 => {
                for seq in 1..=2 {
                    self.client.send_batch(&batch(seq, 2, 2, 10_000_000_000));
                }
            }
            2 if status.batches_received >= 2 => {
                self.client.send_batch(&batch(3, 2, 2, 10_000_000_000));
                self.stop.store(true, Ordering::Relaxed);
            }
            _ => return,
        }
        self.step += 1;
    }
    fn on_rejection(&mut self, _: Stream, _: &ValidationError) {}
    fn log_records_dropped(&self) -> u64 {
        0
    }
}

// A stop answers what the daemon accepted: the job computing (batch 1), the queued batch (2) and
// the batch still in the subscriber's buffer (3) each get one `fallback_shutdown` decision
// without setpoints, so the policy is told instead of waiting out its deadlines. (Before, the
// loop just ended: none of the three was answered.)
#[test]
fn a_stop_answers_the_computing_queued_and_buffered_batches_without_setpoints() {
    let ipc = WeaverIpc::unique_for_test("stop_answers");
    let mut h = Harness::new();
    h.set_script(Script::Stall);
    let stop = Arc::new(AtomicBool::new(false));
    let mut observer = StopsWithABatchWaiting {
        client: Client::open(&ipc),
        answers: Vec::new(),
        step: 0,
        stop: stop.clone(),
    };
    let node = ipc.node::<Svc>("weaverd-test").unwrap();
    let served = daemon::io::serve(
        ports(&ipc, &node),
        &mut h.planner,
        &mut observer,
        50_000_000,
        &stop,
    );
    let status = served.expect("the loop ends at the stop flag");
    let answers: Vec<_> = observer
        .answers
        .iter()
        .map(|d| (d.batch_seq, d.reason(), d.trajectory.n_samples))
        .collect();
    let shutdown = Some(DecisionReason::FallbackShutdown);
    assert_eq!(
        answers,
        [(1, shutdown, 0), (2, shutdown, 0), (3, shutdown, 0)]
    );
    assert_eq!(
        status.decisions_by_reason[DecisionReason::FallbackShutdown as usize],
        3
    );
    assert_eq!(status.state, shm_types::DaemonState::ShuttingDown as u32);
}
