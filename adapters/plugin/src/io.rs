//! The plugin's background I/O thread: owns the iceoryx2 ports, passes each decision through
//! [`super::intake`] (which forwards valid trajectories to the RT side) and publishes the reported
//! robot state with the plugin's feedback.

use std::sync::atomic::Ordering;
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::Duration;

use iceoryx2::prelude::*;
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::services::{monotonic_ns, Stream, EVENT_SAMPLE_READY};
use shm_types::{PlanDecision, RobotState, ValidationError, WeaverIpc};

use super::exchange::MeasuredState;
use super::intake::Intake;
use super::{counter, PluginConfig, PluginError, Shared, StateFault};

/// Longest wait for a decision event before the loop checks stop and state publication.
const POLL: Duration = Duration::from_millis(2);

/// Decisions the I/O thread takes per pass before it publishes the robot state and looks at
/// `stop` again (the subscriber's buffer holds 16).
const MAX_DECISIONS_PER_PASS: usize = 64;

pub(super) fn spawn(
    ipc: WeaverIpc,
    config: PluginConfig,
    shared: Arc<Shared>,
) -> Result<JoinHandle<()>, PluginError> {
    let (ready_tx, ready_rx) = mpsc::channel::<Result<(), String>>();
    let handle = std::thread::Builder::new()
        .name("weaver-plugin-io".into())
        .spawn(move || run(ipc, config, shared, ready_tx))
        .map_err(|e| PluginError::Thread(e.to_string()))?;
    match ready_rx.recv() {
        Ok(Ok(())) => Ok(handle),
        Ok(Err(e)) => {
            let _ = handle.join();
            Err(PluginError::Ipc(e))
        }
        Err(_) => {
            let _ = handle.join();
            Err(PluginError::Thread("I/O thread exited during setup".into()))
        }
    }
}

fn run(
    ipc: WeaverIpc,
    config: PluginConfig,
    shared: Arc<Shared>,
    ready: mpsc::Sender<Result<(), String>>,
) {
    let setup = || -> Result<_, String> {
        let s = |e: &dyn std::fmt::Display| e.to_string();
        let node = ipc
            .node::<ipc::Service>("weaver-control-plugin")
            .map_err(|e| s(&e))?;
        let subscriber = ipc
            .subscriber::<_, PlanDecision>(&node, Stream::Decisions)
            .map_err(|e| s(&e))?;
        let listener = ipc.listener(&node, Stream::Decisions).map_err(|e| s(&e))?;
        let publisher = ipc
            .publisher::<_, RobotState>(&node, Stream::RobotState)
            .map_err(|e| s(&e))?;
        let notifier = ipc.notifier(&node, Stream::RobotState).map_err(|e| s(&e))?;
        Ok((node, subscriber, listener, publisher, notifier))
    };
    let (_node, subscriber, listener, publisher, notifier) = match setup() {
        Ok(ports) => {
            let _ = ready.send(Ok(()));
            ports
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let mut intake = Intake::new(&shared);
    let mut published_reports = 0u64;
    let mut last_publish_ns = 0u64;
    let mut state_seq = 0u64;
    let mut backlog = false;
    while !shared.stop.load(Ordering::Relaxed) {
        // With decisions still waiting, no wait: they are taken at once after the state below.
        if !backlog {
            let _ = listener.timed_wait(|_| {}, POLL);
        }
        let drained = drain_pass(|| {
            let Ok(Some(sample)) = subscriber.receive() else {
                return false;
            };
            // Refusals are counted and reported inside; nothing else to do with them here.
            let publisher = sample.header().publisher_id().value();
            let _ = intake.deliver(
                &shared,
                &config,
                sample.payload(),
                publisher,
                monotonic_ns(),
            );
            true
        });
        backlog = drained == Drained::Backlog;
        let now = monotonic_ns();
        if now.saturating_sub(last_publish_ns) >= config.state_publish_period_ns {
            if let Some((reports, s)) = shared.state.read() {
                if reports > published_reports {
                    published_reports = reports;
                    last_publish_ns = now;
                    state_seq += 1;
                    let msg = publishable(&shared, robot_state_message(&shared, &s, state_seq));
                    if msg.is_some_and(|msg| publisher.send_copy(msg).is_ok()) {
                        let _ =
                            notifier.notify_with_custom_event_id(EventId::new(EVENT_SAMPLE_READY));
                        shared.bump(counter::PUBLISHED);
                    }
                }
            }
        }
    }
}

/// Whether decisions may still be waiting after a pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Drained {
    Empty,
    Backlog,
}

/// One pass over the waiting decisions: `take_one` takes and delivers one (false: none was
/// waiting), at most [`MAX_DECISIONS_PER_PASS`] times. Drained to the end instead, a publisher
/// sending faster than this thread copies and validates (its sends never block, and a
/// 1024-sample decision is 128 KiB to copy) kept the thread here for good: it published no robot
/// state and never saw a close.
fn drain_pass(mut take_one: impl FnMut() -> bool) -> Drained {
    for _ in 0..MAX_DECISIONS_PER_PASS {
        if !take_one() {
            return Drained::Empty;
        }
    }
    Drained::Backlog
}

/// The `RobotState` the I/O thread publishes for the loop's report `s`, with the plugin's
/// feedback (what it executes, what it refused) as of now.
pub(crate) fn robot_state_message(shared: &Shared, s: &MeasuredState, seq: u64) -> RobotState {
    let feedback = shared.feedback();
    RobotState {
        header: MessageHeader::new(MessageKind::RobotState, seq, s.stamp_ns),
        q: s.q_rad,
        dq: s.dq_rad_s,
        gripper: s.gripper,
        commanded_gripper: s.commanded_gripper,
        plugin_status: s.status,
        last_refusal_code: feedback.last_refusal.map_or(0, |(r, _)| r.code()),
        active_decision_seq: feedback.active_decision_seq,
        last_refused_decision_seq: feedback.last_refusal.map_or(0, |(_, q)| q),
        refusals: feedback.refusals,
        commanded_q: s.commanded_q,
    }
}

/// `msg` as it may be published, or `None`; counts what it changed or refused. The daemon needs
/// the plugin's feedback (status, refusals, `commanded_q`) to re-plan, so a message is not dropped
/// for a field the daemon does not plan from: a `dq` that `RobotState::validate` refuses
/// (non-finite, or beyond shm_types' bound) is published as zeros and counted
/// (`states_dq_zeroed`). A non-finite `q` or gripper is a measurement the daemon reads: replaced,
/// it would be an invented arm state; the report is refused and counted (`states_refused`).
/// Either way the field is kept in `last_state_fault`.
pub(crate) fn publishable(shared: &Shared, mut msg: RobotState) -> Option<RobotState> {
    let mut fault = msg.validate().err().map(|e| fault_of(&e));
    if fault == Some(StateFault::Velocity) {
        msg.dq = [0.0; shm_types::limits::ARM_JOINTS];
        shared.bump(counter::STATES_DQ_ZEROED);
        shared
            .last_state_fault
            .store(StateFault::Velocity as u32, Ordering::Relaxed);
        // Another field may fail too.
        fault = msg.validate().err().map(|e| fault_of(&e));
    }
    match fault {
        None => Some(msg),
        Some(f) => {
            shared.bump(counter::STATES_REFUSED);
            shared.last_state_fault.store(f as u32, Ordering::Relaxed);
            None
        }
    }
}

/// The field of a report that `RobotState::validate` refused.
fn fault_of(e: &ValidationError) -> StateFault {
    let field = match e {
        ValidationError::NonFinite { field, .. } | ValidationError::OutOfRange { field, .. } => {
            *field
        }
        _ => "",
    };
    match field {
        "dq" => StateFault::Velocity,
        "q" => StateFault::Position,
        "gripper" | "commanded_gripper" => StateFault::Gripper,
        _ => StateFault::Message,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pass_takes_what_waits_and_at_most_its_bound_of_an_endless_flood() {
        let mut taken = 0;
        assert_eq!(
            drain_pass(|| {
                taken += 1;
                true
            }),
            Drained::Backlog
        );
        assert_eq!(taken, MAX_DECISIONS_PER_PASS);
        let mut waiting = 3;
        let mut calls = 0;
        let drained = drain_pass(|| {
            calls += 1;
            if waiting == 0 {
                return false;
            }
            waiting -= 1;
            true
        });
        assert_eq!((drained, waiting, calls), (Drained::Empty, 0, 4));
    }
}
