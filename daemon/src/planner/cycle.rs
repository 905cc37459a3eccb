//! One planning cycle per batch: validate → context → compute (or fallback) → decision, on time.
//!
//! [`Planner`] is driven by the I/O thread: it hands messages in (`on_*`), calls [`Planner::pump`]
//! after every wake-up, and sleeps at most [`Planner::next_wake_ns`]. Everything it needs is
//! allocated in [`Planner::new`]; the steady-state cycle allocates nothing.

use heapless::Deque;
use shm_types::header::{MessageHeader, MessageKind, SequenceTracker};
use shm_types::limits::STATE_DIM;
use shm_types::wire::WireMessage;
use shm_types::{
    CandidateBatch, DaemonState, DecisionReason, LatentFrame, RobotState, Status, TaskEmbedding,
    ValidationError,
};

use super::alignment::ActionAlignment;
use super::backend::{BackendError, PlanResult};
use super::context::{Commit, ContextSelection, FrameRing};
use super::executor::ChunkExecutor;
use super::handoff::{ComputeHandle, Poll};
use super::layout::{PlanLayout, MAX_HISTORY_FRAMES, MAX_MEMORY_FRAMES};
use super::outbox::{DecisionObserver, DecisionSink, DecisionStamp, Outbox, Provenance};
use super::scheduler::{anytime_stop_ns, decision_seed, fallback_time_ns, CostModel};
use super::self_check::measured_state;

/// Largest measured joint position accepted from `RobotState` [rad] (one turn).
pub const MAX_MEASURED_JOINT_RAD: f64 = core::f64::consts::TAU;
/// Slack around [0, 1] accepted for the measured gripper closedness (sensor noise).
pub const MEASURED_GRIPPER_SLACK: f64 = 0.1;

/// Batches waiting for the compute thread, at most.
pub const MAX_PENDING: usize = 16;

/// Planner settings (from the daemon config).
#[derive(Debug, Clone, Copy)]
pub struct PlannerSettings {
    /// Publish by `deadline − margin` [ns].
    pub margin_ns: u64,
    /// Maximum age of the batch's frame [ns].
    pub max_frame_age_ns: u64,
    /// A batch whose deadline lies further ahead than this is refused [ns].
    pub max_deadline_ahead_ns: u64,
    /// Choose candidate 0 unless the best beats it by more than this.
    pub advantage_threshold: Option<f32>,
    /// Degrade to fewer candidates when the measured cost says the batch cannot fit.
    pub allow_degrade: bool,
    /// Action-slot convention of the model inputs (how history slots are staged).
    pub action_alignment: ActionAlignment,
    /// World-model state normalisation `[8]` (reference: (x − μ)/(σ + 1e−8)).
    pub state_mean: [f32; STATE_DIM],
    pub state_std: [f32; STATE_DIM],
    /// What is stamped into every decision.
    pub stamp: DecisionStamp,
}

struct Pending {
    batch: Box<CandidateBatch>,
    received_ns: u64,
    /// Trial generation at receipt (see [`FrameRing::start_executing`]).
    generation: u64,
}

#[derive(Debug, Clone, Copy)]
struct InFlight {
    frame_seq: u64,
    dispatched_ns: u64,
    candidates: usize,
    fallback_at_ns: u64,
    received_ns: u64,
    degraded: bool,
    published: bool,
    memory_seqs: [u64; MAX_MEMORY_FRAMES],
    history_seqs: [u64; MAX_HISTORY_FRAMES],
    generation: u64,
}

/// The planner state machine of the I/O thread.
pub struct Planner<E: ChunkExecutor> {
    layout: PlanLayout,
    settings: PlannerSettings,
    ring: FrameRing,
    task_id: Option<u64>,
    task: Vec<f32>,
    robot: Option<RobotState>,
    compute: ComputeHandle,
    in_flight: Option<InFlight>,
    pending: Deque<Pending, MAX_PENDING>,
    pool: Vec<Box<CandidateBatch>>,
    outbox: Outbox<E>,
    cost: CostModel,
    status: Status,
    frame_seq: SequenceTracker,
    frame_origin: u64,
    batch_seq: SequenceTracker,
    batch_origin: u64,
    /// `header.stamp_ns` of the newest accepted batch, over every publisher: a batch not newer
    /// is a replay even from a fresh publisher port (whose sequence starts again).
    batch_stamp: Option<u64>,
    /// Compute panics since the last successful job.
    consecutive_faults: u32,
}

/// Result of handing a message to the planner.
pub type Accepted = Result<(), ValidationError>;

impl<E: ChunkExecutor> Planner<E> {
    /// A planner over a running compute thread. `now_ns` stamps the start in the status.
    pub fn new(
        layout: PlanLayout,
        settings: PlannerSettings,
        compute: ComputeHandle,
        executor: E,
        now_ns: u64,
    ) -> Self {
        let mut status = *Status::boxed_zeroed();
        status.header = MessageHeader::new(MessageKind::Status, 0, now_ns);
        status.state = DaemonState::WaitingForContext as u32;
        status.started_ns = now_ns;
        let pool = (0..MAX_PENDING)
            .map(|_| CandidateBatch::boxed_zeroed())
            .collect();
        Self {
            ring: FrameRing::new(layout),
            task: vec![0.0; layout.task_dim],
            layout,
            outbox: Outbox::new(executor, settings.stamp),
            settings,
            task_id: None,
            robot: None,
            compute,
            in_flight: None,
            pending: Deque::new(),
            pool,
            cost: CostModel::new(),
            status,
            frame_seq: SequenceTracker::default(),
            frame_origin: 0,
            batch_seq: SequenceTracker::default(),
            batch_origin: 0,
            batch_stamp: None,
            consecutive_faults: 0,
        }
    }

    /// Counters and state, as published in `Status`.
    pub fn status(&self) -> &Status {
        &self.status
    }

    /// The executor (tests and tools inspect what was executed).
    pub fn executor(&self) -> &E {
        &self.outbox.executor
    }

    /// Compute panics in a row (0 after any job that completed): the I/O thread gives up and
    /// exits non-zero when this passes its limit, so a supervisor restarts a clean daemon.
    pub fn consecutive_compute_faults(&self) -> u32 {
        self.consecutive_faults
    }

    /// Mutable status (the I/O thread adds transport-level counters).
    pub fn status_mut(&mut self) -> &mut Status {
        &mut self.status
    }

    /// A frame from the camera encoder (a private copy, never shared memory). `origin` identifies
    /// the publisher port: a new publisher (restarted encoder) starts a new sequence. A frame
    /// stamped ahead of `now_ns` is refused: it would pass every age check.
    pub fn on_frame(&mut self, frame: &LatentFrame, origin: u64, now_ns: u64) -> Accepted {
        self.status.frames_received += 1;
        let layout = self.layout;
        let checked = frame
            .validate()
            .and_then(|_| frame.header.validate_stamp(now_ns))
            .and_then(|_| {
                frame.validate_layout(
                    layout.views,
                    layout.tokens_per_view,
                    layout.features_per_token,
                )
            })
            .and_then(|_| {
                if origin != self.frame_origin {
                    self.frame_origin = origin;
                    self.frame_seq.reset();
                }
                self.frame_seq.accept(frame.header.seq)
            });
        match checked {
            Ok(()) => {
                if self.ring.commit(frame) == Commit::NewTrial {
                    // A new trial starts wherever the robot was put (reset, moved by hand):
                    // neither the last trajectory nor the last measured state of the earlier
                    // trial may shape its first trajectory. Until a new robot state arrives,
                    // the trial's first frame is the start state.
                    self.robot = None;
                    self.outbox.new_trial();
                }
                self.refresh_state();
                Ok(())
            }
            Err(e) => {
                self.status.frames_rejected += 1;
                Err(e)
            }
        }
    }

    /// The instruction embedding; its width must match the heads.
    pub fn on_task(&mut self, task: &TaskEmbedding) -> Accepted {
        task.validate()?;
        if task.embedding_len as usize != self.layout.task_dim {
            return Err(ValidationError::LayoutMismatch {
                field: "embedding_len",
                expected: self.layout.task_dim as u64,
                found: task.embedding_len as u64,
            });
        }
        self.task.copy_from_slice(task.embedding());
        self.task_id = Some(task.instruction_id);
        self.status.tasks_received += 1;
        self.refresh_state();
        Ok(())
    }

    /// The measured robot state (latest wins).
    pub fn on_robot_state(&mut self, state: &RobotState) -> Accepted {
        state.validate()?;
        // The planner works in f32: a finite f64 such as 1e300 would become ±inf in every
        // trajectory built from it (found by the mutation fuzzer). No revolute joint of the arm
        // reaches beyond one turn, and the gripper reports closedness in [0, 1].
        for (j, q) in state.q.iter().enumerate() {
            if q.abs() > MAX_MEASURED_JOINT_RAD {
                return Err(ValidationError::OutOfRange {
                    field: "q",
                    index: j,
                });
            }
        }
        if !(-MEASURED_GRIPPER_SLACK..=1.0 + MEASURED_GRIPPER_SLACK).contains(&state.gripper) {
            return Err(ValidationError::OutOfRange {
                field: "gripper",
                index: 0,
            });
        }
        self.robot = Some(*state);
        self.outbox.on_robot_state(state);
        self.status.robot_states_received += 1;
        Ok(())
    }

    fn refresh_state(&mut self) {
        let ready = self.ring.committed() > 0 && self.task_id.is_some();
        self.status.state = if ready {
            DaemonState::Ready
        } else {
            DaemonState::WaitingForContext
        } as u32;
    }

    /// Marks the daemon as stopping (reported in the next status).
    pub fn shutting_down(&mut self) {
        self.status.state = DaemonState::ShuttingDown as u32;
    }

    /// The raw state a candidate starts from: the measured robot state if we have one, else
    /// the newest frame's state.
    fn start_state(&self) -> Option<[f32; STATE_DIM]> {
        if let Some(r) = &self.robot {
            return Some(measured_state(r));
        }
        let committed = self.ring.committed();
        (committed > 0).then(|| *self.ring.raw_state(committed - 1))
    }

    /// Executes candidate 0 without model output (every candidate-0 fallback).
    #[allow(clippy::too_many_arguments)]
    fn fallback(
        &mut self,
        batch: &CandidateBatch,
        generation: u64,
        received_ns: u64,
        reason: DecisionReason,
        now_ns: u64,
        sink: &mut dyn DecisionSink,
        observer: &mut dyn DecisionObserver,
    ) {
        let start = self.start_state();
        let wm = self.outbox.publish_candidate(
            batch,
            received_ns,
            0,
            reason,
            start,
            Provenance::NONE,
            now_ns,
            sink,
            observer,
            &mut self.status,
        );
        self.ring.start_executing(generation, &wm);
    }

    /// A batch from the policy. Every batch gets exactly one decision: invalid ones at once,
    /// valid ones by `deadline − margin`.
    pub fn on_batch(
        &mut self,
        batch: &CandidateBatch,
        origin: u64,
        now_ns: u64,
        sink: &mut dyn DecisionSink,
        observer: &mut dyn DecisionObserver,
    ) -> Accepted {
        self.status.batches_received += 1;
        let mut slot = match self.pool.pop() {
            Some(slot) => slot,
            None => {
                // Queue full: the oldest waiting batch cannot be served in time; answer it now.
                let oldest = self
                    .pending
                    .pop_front()
                    .expect("empty pool means a full queue");
                self.fallback(
                    &oldest.batch,
                    oldest.generation,
                    oldest.received_ns,
                    DecisionReason::FallbackDeadline,
                    now_ns,
                    sink,
                    observer,
                );
                oldest.batch
            }
        };
        *slot = *batch;
        let checked = self.admit(&slot, origin, now_ns);
        if let Err(error) = checked {
            self.status.batches_rejected += 1;
            match error {
                // The commands are fine, only time ran out: execute the policy's default.
                ValidationError::DeadlineInPast { .. } => self.fallback(
                    &slot,
                    self.ring.generation(),
                    now_ns,
                    DecisionReason::FallbackDeadline,
                    now_ns,
                    sink,
                    observer,
                ),
                // A replay is answered, but nothing of it is executed, not even a hold: the
                // plugin keeps doing what it does and the action history stays as it is.
                ValidationError::SequenceRegression { .. } | ValidationError::StaleStamp { .. } => {
                    self.outbox.publish_nothing(
                        &slot,
                        now_ns,
                        DecisionReason::FallbackReplayedBatch,
                        sink,
                        observer,
                        &mut self.status,
                    )
                }
                _ => {
                    let start = self.start_state();
                    self.outbox.publish_rejection(
                        &slot,
                        now_ns,
                        start,
                        now_ns,
                        sink,
                        observer,
                        &mut self.status,
                    );
                    self.ring
                        .start_executing(self.ring.generation(), &Default::default());
                }
            }
            self.pool.push(slot);
            return Err(error);
        }
        if self
            .pending
            .push_back(Pending {
                batch: slot,
                received_ns: now_ns,
                generation: self.ring.generation(),
            })
            .is_err()
        {
            unreachable!("the pool bounds the pending queue");
        }
        self.pump(now_ns, sink, observer);
        Ok(())
    }

    /// Admission of a (copied) batch, in the order that keeps a replay from ever executing:
    /// header, stamp not in the future, then sequence and freshness (before any deadline rule, so
    /// an old replayed batch cannot earn a deadline fallback that moves the arm), then the
    /// content, then the deadline window. The sequence and stamp are used up by any batch with a
    /// valid header and a plausible stamp, even if its content is then refused.
    fn admit(&mut self, batch: &CandidateBatch, origin: u64, now_ns: u64) -> Accepted {
        batch.header.validate(MessageKind::CandidateBatch)?;
        batch.header.validate_stamp(now_ns)?;
        if origin != self.batch_origin {
            self.batch_origin = origin;
            self.batch_seq.reset();
        }
        self.batch_seq.accept(batch.header.seq)?;
        let stamp = batch.header.stamp_ns;
        if let Some(previous) = self.batch_stamp {
            if stamp <= previous {
                return Err(ValidationError::StaleStamp {
                    previous_ns: previous,
                    found_ns: stamp,
                });
            }
        }
        self.batch_stamp = Some(stamp);
        batch.validate()?;
        batch.validate_deadline_window(now_ns, self.settings.max_deadline_ahead_ns)
    }

    /// Advances everything time- or completion-driven. Call after every wake-up.
    pub fn pump(
        &mut self,
        now_ns: u64,
        sink: &mut dyn DecisionSink,
        observer: &mut dyn DecisionObserver,
    ) {
        self.collect_result(now_ns, sink, observer);
        self.enforce_deadline(now_ns, sink, observer);
        self.expire_pending(now_ns, sink, observer);
        self.dispatch(now_ns, sink, observer);
    }

    /// Nanoseconds until the planner must act again (`u64::MAX` when idle).
    pub fn next_wake_ns(&self, now_ns: u64) -> u64 {
        let mut at = u64::MAX;
        if let Some(f) = &self.in_flight {
            if !f.published {
                at = at.min(f.fallback_at_ns);
            }
        }
        for p in self.pending.iter() {
            at = at.min(fallback_time_ns(
                p.batch.deadline_ns,
                self.settings.margin_ns,
            ));
        }
        at.saturating_sub(now_ns)
    }

    fn collect_result(
        &mut self,
        now_ns: u64,
        sink: &mut dyn DecisionSink,
        observer: &mut dyn DecisionObserver,
    ) {
        let Some(flight) = self.in_flight else { return };
        let (outcome, result) = match self.compute.poll() {
            Poll::Done(outcome, result) => (outcome.clone(), result),
            _ => return,
        };
        let job = self.compute.job().expect("the job is readable once done");
        let start = Some(job.start_state);
        let provenance = Provenance {
            computed: Some((job, result)),
            frame_seq: flight.frame_seq,
            memory_frame_seqs: &flight.memory_seqs[..self.layout.memory_frames],
            history_frame_seqs: &flight.history_seqs[..self.layout.history_frames],
        };
        match &outcome {
            Ok(()) => self.consecutive_faults = 0,
            Err(BackendError::Panicked(message)) => {
                self.status.compute_faults += 1;
                self.status.last_fault_ns = now_ns;
                self.consecutive_faults += 1;
                tracing::error!(
                    batch_seq = job.batch.header.seq,
                    consecutive = self.consecutive_faults,
                    "compute thread panicked: {message}"
                );
            }
            Err(_) => {}
        }
        let mut executed = None;
        match outcome {
            Ok(()) => {
                let elapsed = result
                    .compute_end_ns
                    .saturating_sub(result.compute_start_ns);
                self.cost.observe(result.candidates, elapsed);
                self.status.last_compute_ns = elapsed;
                // Anytime planning: fewer scored than dispatched is a degraded choice too.
                let degraded = flight.degraded || result.candidates < flight.candidates;
                let (chosen, reason) = choose(result, degraded, self.settings.advantage_threshold);
                // Non-finite scores are not published (a decision never carries NaN advantages).
                let provenance = if reason == DecisionReason::FallbackNonFinite {
                    Provenance {
                        computed: None,
                        ..provenance
                    }
                } else {
                    provenance
                };
                if flight.published {
                    self.status.late_results += 1;
                    self.outbox.record_late(
                        &job.batch,
                        flight.received_ns,
                        chosen,
                        reason,
                        provenance,
                        observer,
                    );
                } else {
                    executed = Some(self.outbox.publish_candidate(
                        &job.batch,
                        flight.received_ns,
                        chosen,
                        reason,
                        start,
                        provenance,
                        now_ns,
                        sink,
                        observer,
                        &mut self.status,
                    ));
                }
            }
            Err(error) if !flight.published => {
                if error == BackendError::Cancelled {
                    // Not even the first group finished by the deadline: what the machine
                    // delivers now is slower than the estimate, so raise it before the next fit.
                    self.cost.observe_unfinished(
                        flight.candidates,
                        now_ns.saturating_sub(flight.dispatched_ns),
                    );
                }
                let reason = match error {
                    BackendError::Cancelled => DecisionReason::FallbackDeadline,
                    BackendError::Model(_) => DecisionReason::FallbackModelError,
                    BackendError::Panicked(_) => DecisionReason::FallbackComputeFault,
                };
                let context = Provenance {
                    computed: None,
                    ..provenance
                };
                executed = Some(self.outbox.publish_candidate(
                    &job.batch,
                    flight.received_ns,
                    0,
                    reason,
                    start,
                    context,
                    now_ns,
                    sink,
                    observer,
                    &mut self.status,
                ));
            }
            Err(_) => {}
        }
        if let Some(wm) = executed {
            self.ring.start_executing(flight.generation, &wm);
        }
        self.compute.release();
        self.in_flight = None;
    }

    fn enforce_deadline(
        &mut self,
        now_ns: u64,
        sink: &mut dyn DecisionSink,
        observer: &mut dyn DecisionObserver,
    ) {
        let Some(flight) = self.in_flight else { return };
        if flight.published || now_ns < flight.fallback_at_ns {
            return;
        }
        self.compute.cancel();
        let start = self.start_state();
        // The compute thread only reads the job's batch, so reading it here is fine.
        let batch = self.compute.batch_in_flight();
        let wm = self.outbox.publish_candidate(
            batch,
            flight.received_ns,
            0,
            DecisionReason::FallbackDeadline,
            start,
            Provenance {
                frame_seq: flight.frame_seq,
                ..Provenance::NONE
            },
            now_ns,
            sink,
            observer,
            &mut self.status,
        );
        self.ring.start_executing(flight.generation, &wm);
        if let Some(f) = &mut self.in_flight {
            f.published = true;
        }
    }

    fn expire_pending(
        &mut self,
        now_ns: u64,
        sink: &mut dyn DecisionSink,
        observer: &mut dyn DecisionObserver,
    ) {
        // A queued batch that cannot even start in time (behind the job in flight and the ones
        // ahead of it, at one candidate each) is answered now rather than at its deadline:
        // otherwise the fallbacks of a burst, which share one deadline, would all fall due in the
        // same instant and queue up behind each other past it.
        let one = self.cost.predict_ns(1) as u64;
        let mut free_at = match &self.in_flight {
            Some(f) if !f.published => (f.dispatched_ns
                + self.cost.predict_ns(f.candidates) as u64)
                .min(f.fallback_at_ns)
                .max(now_ns),
            _ => now_ns,
        };
        let mut i = 0;
        while i < self.pending.len() {
            let fallback_at = fallback_time_ns(
                self.pending
                    .iter()
                    .nth(i)
                    .expect("index in range")
                    .batch
                    .deadline_ns,
                self.settings.margin_ns,
            );
            let hopeless = i > 0 || self.in_flight.is_some();
            if now_ns >= fallback_at || (hopeless && free_at + one > fallback_at) {
                let p = self.remove_pending(i);
                self.fallback(
                    &p.batch,
                    p.generation,
                    p.received_ns,
                    DecisionReason::FallbackDeadline,
                    now_ns,
                    sink,
                    observer,
                );
                self.pool.push(p.batch);
            } else {
                free_at += one;
                i += 1;
            }
        }
    }

    /// Removes pending batch `i`, keeping the others in order (bounded queue: no allocation).
    fn remove_pending(&mut self, i: usize) -> Pending {
        for _ in 0..i {
            let p = self.pending.pop_front().expect("i < len");
            let _ = self.pending.push_back(p);
        }
        let taken = self.pending.pop_front().expect("i < len");
        for _ in i..self.pending.len() {
            let p = self.pending.pop_front().expect("rotating");
            let _ = self.pending.push_back(p);
        }
        taken
    }

    fn dispatch(
        &mut self,
        now_ns: u64,
        sink: &mut dyn DecisionSink,
        observer: &mut dyn DecisionObserver,
    ) {
        while self.in_flight.is_none() {
            let Some(p) = self.pending.pop_front() else {
                return;
            };
            match self.prepare_job(&p, now_ns) {
                Ok(flight) => {
                    self.compute.submit();
                    self.in_flight = Some(flight);
                }
                Err(reason) => self.fallback(
                    &p.batch,
                    p.generation,
                    p.received_ns,
                    reason,
                    now_ns,
                    sink,
                    observer,
                ),
            }
            self.pool.push(p.batch);
        }
    }

    fn prepare_job(&mut self, p: &Pending, now_ns: u64) -> Result<InFlight, DecisionReason> {
        let batch = &*p.batch;
        let selection: ContextSelection = self
            .ring
            .select(batch.frame_seq, now_ns, self.settings.max_frame_age_ns)
            .map_err(|_| DecisionReason::FallbackNoContext)?;
        if self.task_id != Some(batch.instruction_id) {
            return Err(DecisionReason::FallbackNoTask);
        }
        let fallback_at_ns = fallback_time_ns(batch.deadline_ns, self.settings.margin_ns);
        let requested = (batch.n_candidates as usize).min(self.layout.max_candidates);
        let candidates = if self.settings.allow_degrade {
            self.cost
                .fit(requested, fallback_at_ns.saturating_sub(now_ns))
        } else {
            requested
        };
        let l = self.layout;
        let n = l.frame_latents();
        let (mean, std) = (self.settings.state_mean, self.settings.state_std);
        let normalise = |raw: &[f32; STATE_DIM], out: &mut [f32]| {
            for k in 0..STATE_DIM {
                out[k] = (raw[k] - mean[k]) / (std[k] + 1e-8);
            }
        };
        let mut flight = InFlight {
            frame_seq: batch.frame_seq,
            dispatched_ns: now_ns,
            candidates,
            fallback_at_ns,
            received_ns: p.received_ns,
            degraded: candidates < batch.n_candidates as usize,
            published: false,
            memory_seqs: [0; MAX_MEMORY_FRAMES],
            history_seqs: [0; MAX_HISTORY_FRAMES],
            generation: p.generation,
        };
        let ring = &self.ring;
        let job = self
            .compute
            .job_mut()
            .expect("compute is idle when nothing is in flight");
        *job.batch = *batch;
        for j in 0..l.memory_frames {
            let index = selection.memory[j];
            flight.memory_seqs[j] = ring.seq(index);
            job.memory_latents[j * n..(j + 1) * n].copy_from_slice(ring.latents(index));
            normalise(
                ring.raw_state(index),
                &mut job.memory_states[j * STATE_DIM..(j + 1) * STATE_DIM],
            );
        }
        for j in 0..l.history_frames {
            let index = selection.history[j];
            flight.history_seqs[j] = ring.seq(index);
            job.history_latents[j * n..(j + 1) * n].copy_from_slice(ring.latents(index));
            normalise(
                ring.raw_state(index),
                &mut job.history_states[j * STATE_DIM..(j + 1) * STATE_DIM],
            );
            // Reference: the action into history frame j. Training: the action out of it, i.e.
            // into history frame j + 1; the last slot (out of the newest frame) is each
            // candidate's first WM action, filled by the backend (zero here).
            let action = match self.settings.action_alignment {
                ActionAlignment::Reference => *ring.action_in(index),
                ActionAlignment::Training if j + 1 < l.history_frames => {
                    *ring.action_in(selection.history[j + 1])
                }
                ActionAlignment::Training => [0.0; STATE_DIM],
            };
            job.history_actions[j * STATE_DIM..(j + 1) * STATE_DIM].copy_from_slice(&action);
        }
        job.task.copy_from_slice(&self.task);
        // The candidates start from the frame the policy was conditioned on (what it saw).
        job.start_state = *ring.raw_state(selection.history[l.history_frames - 1]);
        job.seed = decision_seed(self.settings.stamp.base_seed, batch.header.seq);
        job.candidates = candidates;
        job.denoise_steps = self.settings.stamp.denoise_steps;
        job.stop_by_ns = anytime_stop_ns(now_ns, fallback_at_ns);
        Ok(flight)
    }
}

/// The model's choice, or candidate 0 when the advantage threshold is not beaten. Scores that
/// are not all finite never produce `best`: the argmax over a NaN is meaningless.
pub(crate) fn choose(
    result: &PlanResult,
    degraded: bool,
    threshold: Option<f32>,
) -> (usize, DecisionReason) {
    let n = result.candidates.min(result.advantages.len());
    if n == 0 || result.best >= n || result.advantages[..n].iter().any(|a| !a.is_finite()) {
        return (0, DecisionReason::FallbackNonFinite);
    }
    if let Some(threshold) = threshold {
        if result.advantages[result.best] - result.advantages[0] <= threshold {
            return (0, DecisionReason::FallbackLowAdvantage);
        }
    }
    (
        result.best,
        if degraded {
            DecisionReason::BestDegraded
        } else {
            DecisionReason::Best
        },
    )
}

impl<E: ChunkExecutor> Planner<E> {
    /// Seeds the cost model (e.g. with the warm-up decision's time).
    pub fn observe_cost(&mut self, candidates: usize, elapsed_ns: u64) {
        self.cost.observe(candidates, elapsed_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(advantages: &[f32], best: usize) -> PlanResult {
        let mut r = PlanResult {
            candidates: advantages.len(),
            best,
            ..PlanResult::default()
        };
        r.advantages[..advantages.len()].copy_from_slice(advantages);
        r
    }

    #[test]
    fn without_a_threshold_the_best_candidate_is_chosen() {
        assert_eq!(
            choose(&result(&[0.1, 0.5, 0.2], 1), false, None),
            (1, DecisionReason::Best)
        );
        assert_eq!(
            choose(&result(&[0.1, 0.5], 1), true, None),
            (1, DecisionReason::BestDegraded)
        );
    }

    #[test]
    fn a_best_that_does_not_beat_candidate_zero_by_the_threshold_falls_back_to_zero() {
        let r = result(&[0.40, 0.45, 0.1], 1);
        assert_eq!(
            choose(&r, false, Some(0.1)),
            (0, DecisionReason::FallbackLowAdvantage)
        );
        assert_eq!(choose(&r, false, Some(0.01)), (1, DecisionReason::Best));
        // Candidate 0 itself best: margin 0 never beats a non-negative threshold.
        assert_eq!(
            choose(&result(&[0.9, 0.1], 0), false, Some(0.0)),
            (0, DecisionReason::FallbackLowAdvantage)
        );
    }
}
