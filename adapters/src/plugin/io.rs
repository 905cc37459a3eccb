//! The plugin's background I/O thread: owns the iceoryx2 ports, validates decisions, forwards
//! trajectories to the RT side and publishes the reported robot state.

use std::sync::atomic::Ordering;
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::Duration;

use iceoryx2::prelude::*;
use shm_types::header::{MessageHeader, MessageKind, SequenceTracker};
use shm_types::limits::{ARM_JOINTS, SETPOINT_CHANNELS};
use shm_types::services::{monotonic_ns, Stream, EVENT_SAMPLE_READY};
use shm_types::{PlanDecision, RobotState, WeaverIpc};

use super::{counter, PluginConfig, PluginError, Shared};
use crate::limits::JointLimits;

/// Longest wait for a decision event before the loop checks stop and state publication.
const POLL: Duration = Duration::from_millis(2);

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
        let d = |e: &dyn std::fmt::Debug| format!("{e:?}");
        let node = ipc
            .node::<ipc::Service>("weaver-control-plugin")
            .map_err(|e| s(&e))?;
        let decisions = ipc
            .data_service::<_, PlanDecision>(&node, Stream::Decisions)
            .map_err(|e| s(&e))?;
        let decision_events = ipc
            .event_service(&node, Stream::Decisions)
            .map_err(|e| s(&e))?;
        let states = ipc
            .data_service::<_, RobotState>(&node, Stream::RobotState)
            .map_err(|e| s(&e))?;
        let state_events = ipc
            .event_service(&node, Stream::RobotState)
            .map_err(|e| s(&e))?;
        let subscriber = decisions.subscriber_builder().create().map_err(|e| d(&e))?;
        let listener = decision_events
            .listener_builder()
            .create()
            .map_err(|e| d(&e))?;
        let publisher = states.publisher_builder().create().map_err(|e| d(&e))?;
        let notifier = state_events
            .notifier_builder()
            .create()
            .map_err(|e| d(&e))?;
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
    let mut writer = shared.exchange.writer();
    let mut sequence = SequenceTracker::default();
    let mut last_accepted_ns = 0u64;
    let mut published_reports = 0u64;
    let mut last_publish_ns = 0u64;
    let mut state_seq = 0u64;
    while !shared.stop.load(Ordering::Relaxed) {
        let _ = listener.timed_wait(|_| {}, POLL);
        // Drain everything: a WaitSet/listener wakes again immediately otherwise.
        while let Ok(Some(sample)) = subscriber.receive() {
            shared.bump(counter::RECEIVED);
            let now = monotonic_ns();
            let decision: &PlanDecision = sample.payload();
            // A publisher restarts at seq 1: accept a regression only from a daemon gone stale.
            if sequence.check(decision.header.seq).is_err()
                && now.saturating_sub(last_accepted_ns) > config.stale_timeout_ns
            {
                sequence.reset();
            }
            if validate(decision, &config.limits, now).is_err()
                || sequence.accept(decision.header.seq).is_err()
            {
                shared.bump(counter::REJECTED);
                continue;
            }
            last_accepted_ns = now;
            shared.last_decision_ns.store(now, Ordering::Relaxed);
            // SAFETY: this thread is the exchange's only writer.
            let slot = unsafe { shared.exchange.writer_slot(&writer) };
            slot.decision_seq = decision.header.seq;
            let t = &decision.trajectory;
            let n = t.n_samples as usize * SETPOINT_CHANNELS;
            slot.trajectory.activation_ns = t.activation_ns;
            slot.trajectory.period_ns = t.period_ns;
            slot.trajectory.n_samples = t.n_samples;
            slot.trajectory.positions[..n].copy_from_slice(&t.positions[..n]);
            slot.trajectory.velocities[..n].copy_from_slice(&t.velocities[..n]);
            shared.exchange.publish(&mut writer);
            shared.bump(counter::FORWARDED);
        }
        let now = monotonic_ns();
        if now.saturating_sub(last_publish_ns) >= config.state_publish_period_ns {
            if let Some((reports, s)) = shared.state.read() {
                if reports > published_reports {
                    published_reports = reports;
                    last_publish_ns = now;
                    state_seq += 1;
                    let msg = RobotState {
                        header: MessageHeader::new(MessageKind::RobotState, state_seq, s.stamp_ns),
                        q: s.q_rad,
                        dq: s.dq_rad_s,
                        gripper: s.gripper,
                        plugin_status: s.status,
                        _pad0: 0,
                    };
                    if msg.validate().is_ok() && publisher.send_copy(msg).is_ok() {
                        let _ =
                            notifier.notify_with_custom_event_id(EventId::new(EVENT_SAMPLE_READY));
                        shared.bump(counter::PUBLISHED);
                    }
                }
            }
        }
    }
}

/// Why a decision was not forwarded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DecisionRejection {
    /// Failed the message's own checks.
    Invalid(shm_types::ValidationError),
    /// Carries no samples.
    Empty,
    /// A sample is outside the joint limits (sample, joint).
    OutsideLimits { sample: usize, joint: usize },
    /// The whole trajectory lies in the past.
    Expired,
}

/// Every check a decision passes before its trajectory may reach the loop.
pub fn validate(
    d: &PlanDecision,
    limits: &JointLimits,
    now_ns: u64,
) -> Result<(), DecisionRejection> {
    d.validate().map_err(DecisionRejection::Invalid)?;
    let t = &d.trajectory;
    if t.n_samples == 0 {
        return Err(DecisionRejection::Empty);
    }
    let end = t
        .activation_ns
        .saturating_add(t.period_ns.saturating_mul(t.n_samples as u64));
    if end < now_ns {
        return Err(DecisionRejection::Expired);
    }
    for k in 0..t.n_samples as usize {
        let (p, v) = (t.position(k), t.velocity(k));
        for j in 0..ARM_JOINTS {
            let inside = p[j] > limits.q_min_rad[j]
                && p[j] < limits.q_max_rad[j]
                && v[j].abs() < limits.dq_max_rad_s[j];
            if !inside {
                return Err(DecisionRejection::OutsideLimits {
                    sample: k,
                    joint: j,
                });
            }
        }
        if !(0.0..=1.0).contains(&p[ARM_JOINTS]) {
            return Err(DecisionRejection::OutsideLimits {
                sample: k,
                joint: ARM_JOINTS,
            });
        }
    }
    Ok(())
}
