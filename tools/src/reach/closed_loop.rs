//! The reach world in closed loop with a running `weaverd` over iceoryx2, in lockstep: the world
//! publishes a frame, the arm's measured state, then the batch of candidates conditioned on
//! them, waits for the decision (no wall-clock pacing), executes the decision's setpoints at the
//! control steps and publishes the 5 Hz frames of that motion. Each episode is one trial
//! (`LatentFrame::trial_id`).
//!
//! Lockstep time is not wall-clock time: the arm reports that it holds where it stopped after
//! each executed chunk, a position no trajectory defines (`RobotState.active_decision_seq = 0`,
//! `plugin_status = NoTrajectory`, stamped one setpoint period after the trajectory's activation),
//! so the daemon plans the next trajectory from the measured state at rest instead of chaining it
//! onto the previous one in wall-clock time. (`HoldingEnd` would say it holds the trajectory's last
//! sample, which the daemon then continues.)

use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::limits::{ACTION_DIM, ARM_JOINTS, MAX_CHUNK_STEPS, STATE_DIM};
use shm_types::services::{monotonic_ns, Stream, WeaverIpc};
use shm_types::wire::WireMessage;
use shm_types::{
    CandidateBatch, DecisionReason, LatentFrame, PlanDecision, RobotState, TaskEmbedding,
};

use crate::sim::stats::DecisionTiming;

use super::episode::{Episode, ReachWorld, CANDIDATES, MAX_DECISIONS};
use super::policy::CHUNK_STEPS;
use super::render::{FEATURES, FRAME_LATENTS, PATCHES};
use super::robot::{execute_decision, DecisionTrace, TrackingStats};

type Svc = ipc::Service;

/// Instruction id of the one reach task.
pub const INSTRUCTION_ID: u64 = 1;

/// The batch seq of decision `decision` (0-based) of episode `seed`: `seed · MAX_DECISIONS +
/// decision + 1`. The daemon draws each decision's noise from its batch seq
/// (`decision_seed(base, seq)`), so numbering the batches by episode makes a planned episode
/// depend on its seed alone: `--seed S --episodes 1` plans what episode S of a longer run
/// planned. Strictly increasing over a run (its seeds increase), as intake requires of one
/// port; an episode that ends in fewer than `MAX_DECISIONS` decisions leaves numbers unused,
/// which the daemon counts in `Status.batches_missed`. `None` past u64.
pub fn batch_seq(seed: u64, decision: usize) -> Option<u64> {
    seed.checked_mul(MAX_DECISIONS as u64)?
        .checked_add(decision as u64 + 1)
}

/// What one planned episode saw of the daemon.
#[derive(Debug, Clone, Default)]
pub struct DaemonStats {
    pub decisions: u64,
    /// Decisions that were not the model's choice (fallbacks of any kind).
    pub fallbacks: u64,
    /// Decisions received after their deadline (judged at this client's receipt, as
    /// [`crate::sim::stats::DecisionTiming::late`]).
    pub late: u64,
    /// published − received per decision [ms].
    pub latency_ms: Vec<f64>,
    /// How often each candidate index was executed.
    pub chosen: [u64; CANDIDATES],
    /// Executed steps against the adapter's predicted positions.
    pub tracking: TrackingStats,
}

/// Fills `b` with the `[B][MAX_CHUNK_STEPS][8]` candidate chunks `chunks` (15 valid steps).
pub fn fill_batch(
    b: &mut CandidateBatch,
    chunks: &[f32],
    seq: u64,
    frame_seq: u64,
    stamp_ns: u64,
    deadline_ns: u64,
) {
    b.header = MessageHeader::new(MessageKind::CandidateBatch, seq, stamp_ns);
    b.frame_seq = frame_seq;
    b.deadline_ns = deadline_ns;
    b.instruction_id = INSTRUCTION_ID;
    b.n_candidates = CANDIDATES as u32;
    b.n_steps = CHUNK_STEPS as u32;
    for c in 0..CANDIDATES {
        for k in 0..CHUNK_STEPS {
            b.step_mut(c, k)
                .copy_from_slice(&chunks[(c * MAX_CHUNK_STEPS + k) * ACTION_DIM..][..ACTION_DIM]);
        }
    }
}

/// Fills `f` with the episode's current frame: `latents` `[2][15][256]`, the state (q, g) in f32.
pub fn fill_frame(
    f: &mut LatentFrame,
    ep: &Episode,
    trial_id: u64,
    seq: u64,
    stamp_ns: u64,
    latents: &[f32],
) {
    f.header = MessageHeader::new(MessageKind::LatentFrame, seq, stamp_ns);
    f.trial_id = trial_id;
    f.n_views = 2;
    f.tokens_per_view = PATCHES as u32;
    f.features_per_token = FEATURES as u32;
    for (s, q) in f.state.iter_mut().zip(ep.q_rad.iter()) {
        *s = *q as f32;
    }
    f.state[STATE_DIM - 1] = ep.gripper as f32;
    f.latents[..FRAME_LATENTS].copy_from_slice(latents);
}

/// Fills `r` with the arm holding at the episode's state with measured velocities `dq`, so the
/// daemon plans the next trajectory from there at rest (the world reports zero: it holds).
pub fn fill_robot_state(
    r: &mut RobotState,
    ep: &Episode,
    dq_rad_s: &[f64; ARM_JOINTS],
    seq: u64,
    stamp_ns: u64,
) {
    r.header = MessageHeader::new(MessageKind::RobotState, seq, stamp_ns);
    r.q = ep.q_rad;
    // The simulated arm tracks its command exactly: it holds the measured position.
    r.commanded_q = ep.q_rad;
    r.dq = *dq_rad_s;
    r.gripper = ep.gripper;
    // The simulated gripper follows its command exactly.
    r.commanded_gripper = ep.gripper;
    // Holding the measured position, not the last sample of the daemon's trajectory.
    r.plugin_status = adapters::PluginStatus::NoTrajectory as u32;
    r.active_decision_seq = 0;
}

/// iceoryx2 ports of the world process.
pub struct Link {
    frames: Publisher<Svc, LatentFrame, ()>,
    frames_ev: Notifier<Svc>,
    batches: Publisher<Svc, CandidateBatch, ()>,
    batches_ev: Notifier<Svc>,
    robot: Publisher<Svc, RobotState, ()>,
    robot_ev: Notifier<Svc>,
    decisions: Subscriber<Svc, PlanDecision, ()>,
    decisions_ev: Listener<Svc>,
    frame: Box<LatentFrame>,
    batch: Box<CandidateBatch>,
    frame_seq: u64,
    batch_seq: u64,
    robot_seq: u64,
    /// Deadline given with every batch (generous: lockstep, decisions must never be fallbacks).
    pub deadline: Duration,
    _node: Node<Svc>,
}

impl Link {
    /// Opens the ports in `domain` and announces the task embedding `task`.
    pub fn open(domain: &str, task: &[f32], deadline: Duration) -> Result<Self, String> {
        let ipc = WeaverIpc::new(domain).map_err(|e| e.to_string())?;
        let node = ipc.node::<Svc>("reach-world").map_err(|e| e.to_string())?;
        let tasks = ipc
            .publisher::<Svc, TaskEmbedding>(&node, Stream::Task)
            .map_err(|e| e.to_string())?;
        let tasks_ev = ipc
            .notifier(&node, Stream::Task)
            .map_err(|e| e.to_string())?;
        let (decisions, decisions_ev) = crate::sim::decision_ports(&ipc, &node)?;
        let mut t = TaskEmbedding::boxed_zeroed();
        crate::sim::synth::fill_task(
            &mut t,
            1,
            INSTRUCTION_ID,
            "reach the object",
            task.len(),
            monotonic_ns(),
        );
        t.embedding[..task.len()].copy_from_slice(task);
        tasks.send_copy(*t).map_err(|e| format!("task: {e:?}"))?;
        let _ = tasks_ev.notify();
        Ok(Self {
            frames: ipc
                .publisher::<Svc, LatentFrame>(&node, Stream::Frames)
                .map_err(|e| e.to_string())?,
            frames_ev: ipc
                .notifier(&node, Stream::Frames)
                .map_err(|e| e.to_string())?,
            batches: ipc
                .publisher::<Svc, CandidateBatch>(&node, Stream::Batches)
                .map_err(|e| e.to_string())?,
            batches_ev: ipc
                .notifier(&node, Stream::Batches)
                .map_err(|e| e.to_string())?,
            robot: ipc
                .publisher::<Svc, RobotState>(&node, Stream::RobotState)
                .map_err(|e| e.to_string())?,
            robot_ev: ipc
                .notifier(&node, Stream::RobotState)
                .map_err(|e| e.to_string())?,
            decisions,
            decisions_ev,
            frame: LatentFrame::boxed_zeroed(),
            batch: CandidateBatch::boxed_zeroed(),
            frame_seq: 0,
            batch_seq: 0,
            robot_seq: 0,
            deadline,
            _node: node,
        })
    }

    fn publish_frame(
        &mut self,
        ep: &Episode,
        trial_id: u64,
        latents: &[f32],
    ) -> Result<(), String> {
        self.frame_seq += 1;
        fill_frame(
            &mut self.frame,
            ep,
            trial_id,
            self.frame_seq,
            monotonic_ns(),
            latents,
        );
        let mut sample = self
            .frames
            .loan_uninit()
            .map_err(|e| format!("frame loan: {e:?}"))?;
        *LatentFrame::zeroed_in(sample.payload_mut()) = *self.frame;
        unsafe { sample.assume_init() }
            .send()
            .map_err(|e| format!("frame send: {e:?}"))?;
        let _ = self.frames_ev.notify();
        Ok(())
    }

    /// Publishes the arm's measured state: holding at `(q, g)` after the executed part of the
    /// last trajectory, stamped no earlier than `active_from_ns` (one period after its
    /// activation), so the daemon plans the next trajectory from here at rest.
    fn publish_robot_state(&mut self, ep: &Episode, active_from_ns: u64) -> Result<(), String> {
        let mut now = monotonic_ns();
        while now < active_from_ns {
            // At most the daemon's activation lead (a few ms, at most 50 ms).
            std::thread::sleep(Duration::from_nanos(active_from_ns - now));
            now = monotonic_ns();
        }
        self.robot_seq += 1;
        let mut r = RobotState::boxed_zeroed();
        // Zero velocity: the report says the arm holds (`NoTrajectory`), and a holding arm is at
        // rest; the last executed sample's velocity would describe a motion that has stopped.
        fill_robot_state(&mut r, ep, &[0.0; ARM_JOINTS], self.robot_seq, now);
        self.robot
            .send_copy(*r)
            .map_err(|e| format!("robot state send: {e:?}"))?;
        let _ = self.robot_ev.notify();
        Ok(())
    }

    /// Publishes the candidates as batch `seq` (above every earlier one) and waits for their
    /// decision.
    fn decide(
        &mut self,
        seq: u64,
        chunks: &[f32],
        stats: &mut DaemonStats,
    ) -> Result<Box<PlanDecision>, String> {
        if seq <= self.batch_seq {
            return Err(format!(
                "batch seq {seq} after {}: seeds must increase",
                self.batch_seq
            ));
        }
        self.batch_seq = seq;
        let stamp = monotonic_ns();
        let deadline = stamp + self.deadline.as_nanos() as u64;
        fill_batch(
            &mut self.batch,
            chunks,
            self.batch_seq,
            self.frame_seq,
            stamp,
            deadline,
        );
        let mut sample = self
            .batches
            .loan_uninit()
            .map_err(|e| format!("batch loan: {e:?}"))?;
        *CandidateBatch::zeroed_in(sample.payload_mut()) = *self.batch;
        unsafe { sample.assume_init() }
            .send()
            .map_err(|e| format!("batch send: {e:?}"))?;
        let _ = self.batches_ev.notify();
        let give_up = Instant::now() + self.deadline + Duration::from_secs(10);
        loop {
            while let Ok(Some(d)) = self.decisions.receive() {
                let arrived_ns = monotonic_ns();
                if d.batch_seq != self.batch_seq {
                    continue;
                }
                d.validate().map_err(|e| format!("decision: {e}"))?;
                stats.decisions += 1;
                if !DecisionReason::from_u32(d.reason).is_some_and(|r| r.is_model_choice()) {
                    stats.fallbacks += 1;
                }
                let timing = DecisionTiming::of(&d, arrived_ns);
                if timing.late() {
                    stats.late += 1;
                }
                stats.latency_ms.push(timing.latency_ms);
                let mut copy = PlanDecision::boxed_zeroed();
                *copy = *d;
                return Ok(copy);
            }
            if Instant::now() > give_up {
                return Err(format!("no decision for batch {}", self.batch_seq));
            }
            // Woken by the daemon's notification: the arrival stamp is the receipt, not a poll.
            let _ = self
                .decisions_ev
                .timed_wait(|_| {}, Duration::from_millis(50));
        }
    }
}

/// Runs episode `seed` as trial `trial_id` with the daemon choosing; the arm executes each
/// decision's setpoints at control steps `control_step_ns` apart (the daemon's
/// `[adapter] control_step_ns`). Returns the episode and its decisions.
pub fn run_planned(
    world: &mut ReachWorld,
    link: &mut Link,
    seed: u64,
    trial_id: u64,
    control_step_ns: u64,
    stats: &mut DaemonStats,
) -> Result<(Episode, Vec<DecisionTrace>), String> {
    let mut ep = Episode::new(seed);
    let mut latents = vec![0.0f32; FRAME_LATENTS];
    let mut chunks = vec![0.0f32; CANDIDATES * MAX_CHUNK_STEPS * ACTION_DIM];
    let mut traces = Vec::new();
    // The trial's first frame before its state: the frame starts the trial (the daemon forgets
    // the earlier trial's motion and measured state), the state then sets the start.
    ep.render(world, &mut latents);
    link.publish_frame(&ep, trial_id, &latents)?;
    link.publish_robot_state(&ep, 0)?;
    while !ep.done() {
        let seq = batch_seq(seed, ep.decisions).ok_or_else(|| format!("seed {seed}: too large"))?;
        ep.candidates(MAX_CHUNK_STEPS, &mut chunks);
        let d = link.decide(seq, &chunks, stats)?;
        let c = (d.chosen_index as usize).min(CANDIDATES - 1);
        stats.chosen[c] += 1;
        let mut publish_error = None;
        let (trace, _executed) = execute_decision(
            world,
            &mut ep,
            &chunks,
            c,
            Some((&d.trajectory, control_step_ns)),
            &mut stats.tracking,
            |ep, world| {
                ep.render(world, &mut latents);
                if let Err(e) = link.publish_frame(ep, trial_id, &latents) {
                    publish_error = Some(e);
                }
            },
        )?;
        if let Some(e) = publish_error {
            return Err(e);
        }
        // A report one period after the activation reflects the command at it.
        let active_from = d.trajectory.activation_ns + d.trajectory.period_ns;
        link.publish_robot_state(&ep, active_from)?;
        traces.push(trace);
    }
    Ok((ep, traces))
}

#[cfg(test)]
mod tests {
    use super::*;

    // The report after an executed chunk says the arm holds (`NoTrajectory`): a holding arm is
    // at rest, whatever velocity the chunk's last sample had.
    #[test]
    fn the_world_reports_a_holding_arm_at_rest() {
        let domain = format!("reach_hold_{}", std::process::id());
        let mut link = Link::open(&domain, &[0.0; 32], Duration::from_secs(1)).unwrap();
        let ipc = WeaverIpc::new(&domain).unwrap();
        let node = ipc.node::<Svc>("reach-hold-test").unwrap();
        let states = ipc
            .subscriber::<Svc, RobotState>(&node, Stream::RobotState)
            .unwrap();
        let mut ep = Episode::new(1000);
        ep.q_rad[1] += 0.25;
        link.publish_robot_state(&ep, 0).unwrap();
        let r = states.receive().unwrap().expect("the state just published");
        assert_eq!(r.plugin_status, adapters::PluginStatus::NoTrajectory as u32);
        assert_eq!(r.q, ep.q_rad);
        assert_eq!(r.dq, [0.0; ARM_JOINTS]);
    }
}
