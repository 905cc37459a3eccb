//! One planning cycle per batch: validate → context → compute (or fallback) → decision, on time.
//!
//! [`Planner`] is driven by the I/O thread: it hands messages in (`on_*`), calls [`Planner::pump`]
//! after every wake-up, and sleeps at most [`Planner::next_wake_ns`]. Everything it needs is
//! allocated in [`Planner::new`]; the steady-state cycle allocates nothing.
//!
//! This module holds the planner's state and its cycle; each concern of the cycle lives in its
//! own module, as further `impl` blocks of [`Planner`]:
//! - `intake`: frames, task and robot state in, readiness;
//! - `sequence`: per-publisher sequences and the batch stamp order;
//! - `admission`: a batch in, refused at once or queued;
//! - `pending`: the bounded queue of batches waiting for the compute thread;
//! - `staging`: a queued batch's context copied into the compute job, dispatch;
//! - `collect`: a finished (or failed) compute job turned into its decision;
//! - `deadline`: fallbacks when time runs out, the next wake-up;
//! - `shutdown`: every accepted batch answered once while the daemon stops;
//! - `choice`: the choice rule over the scored candidates.
//!
//! Every step that may answer a batch gets the call's [`DecisionContext`] (time, publisher,
//! recorder) instead of separate parameters.

use shm_types::header::{validate_age, MessageHeader, MessageKind};
use shm_types::limits::STATE_DIM;
use shm_types::wire::WireMessage;
use shm_types::{CandidateBatch, DaemonState, DecisionReason, RobotState, Status};

use super::context::FrameRing;
use super::handoff::ComputeHandle;
use super::log_limit::LogLimit;
use super::outbox::{
    Answer, DecisionContext, DecisionObserver, DecisionSink, DecisionStamp, Outbox, StagedContext,
};
use super::pending::PendingQueue;
use super::scheduler::CostModel;
use super::self_check;
use super::sequence::{PublisherSequence, StampOrder};
use weaver_decision::alignment::ActionAlignment;
use weaver_decision::executor::ChunkExecutor;
use weaver_decision::layout::{PlanLayout, MAX_HISTORY_FRAMES, MAX_MEMORY_FRAMES};

pub use super::intake::Accepted;
pub use super::intake::{MAX_MEASURED_JOINT_RAD, MEASURED_GRIPPER_SLACK};
pub use super::pending::MAX_PENDING;

/// Planner settings (from the daemon config).
#[derive(Debug, Clone, Copy)]
pub struct PlannerSettings {
    /// Publish by `deadline − margin` [ns].
    pub margin_ns: u64,
    /// Maximum age of the batch's frame [ns].
    pub max_frame_age_ns: u64,
    /// Maximum age of the newest robot state, on receipt and whenever a decision is built [ns].
    pub max_robot_state_age_ns: u64,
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

/// How long a job cancelled at its deadline may take to end before the compute thread counts as
/// hung [ns]. The CPU backend checks its cancel between blocks (milliseconds), a device backend
/// between launches; a job still running seconds after its cancel will not end.
pub const COMPUTE_HUNG_AFTER_NS: u64 = 5_000_000_000;

/// The job on the compute thread, as the I/O thread tracks it.
#[derive(Debug, Clone, Copy)]
pub(super) struct InFlight {
    pub frame_seq: u64,
    pub dispatched_ns: u64,
    pub candidates: usize,
    /// The fallback instant planned at dispatch (the job's anytime stop follows it); the
    /// fallback goes out at the earlier of this and what the current reserve gives
    /// ([`Planner::flight_fallback_at_ns`]).
    pub fallback_at_ns: u64,
    /// The batch's deadline [ns].
    pub deadline_ns: u64,
    pub received_ns: u64,
    pub degraded: bool,
    /// Its decision (a deadline fallback) went out already; a result now is late.
    pub published: bool,
    /// When its deadline fallback cancelled it [ns]: if it ends `Cancelled`, it was unfinished
    /// for that long, which the cost model learns (a shutdown's cancel says nothing of the cost).
    pub deadline_cancel_ns: Option<u64>,
    pub memory_seqs: [u64; MAX_MEMORY_FRAMES],
    pub history_seqs: [u64; MAX_HISTORY_FRAMES],
    pub generation: u64,
    /// The task and trial the job was staged with.
    pub staged: StagedContext,
}

/// The planner state machine of the I/O thread.
pub struct Planner<E: ChunkExecutor> {
    pub(super) layout: PlanLayout,
    pub(super) settings: PlannerSettings,
    pub(super) ring: FrameRing,
    pub(super) task_id: Option<u64>,
    pub(super) task: Vec<f32>,
    /// `header.seq` of the task message `task` came from.
    pub(super) task_seq: u64,
    pub(super) robot: Option<RobotState>,
    pub(super) compute: ComputeHandle,
    pub(super) in_flight: Option<InFlight>,
    pub(super) queue: PendingQueue,
    pub(super) outbox: Outbox<E>,
    pub(super) cost: CostModel,
    pub(super) status: Status,
    pub(super) frame_seq: PublisherSequence,
    /// Stamp order of the frames, over every publisher.
    pub(super) frame_stamp: StampOrder,
    pub(super) batch_seq: PublisherSequence,
    /// `header.stamp_ns` of the newest accepted batch, over every publisher: a batch not newer
    /// is a replay even from a fresh publisher port (whose sequence starts again).
    pub(super) batch_stamp: StampOrder,
    /// Sequence per port and stamp order of the measured robot states.
    pub(super) robot_seq: PublisherSequence,
    pub(super) robot_stamp: StampOrder,
    /// Stamp order of the task messages, over every publisher.
    pub(super) task_stamp: StampOrder,
    /// Compute panics since the last successful job.
    pub(super) consecutive_faults: u32,
    /// [`Planner::shut_down`] ran: admitted batches are answered, not planned.
    pub(super) stopping: bool,
    /// The job in flight ignored its cancel for [`COMPUTE_HUNG_AFTER_NS`] (see
    /// [`Planner::compute_hung`]).
    pub(super) compute_hung: bool,
    /// A decision found the newest robot state too old ([`Planner::start_state`]); cleared, and
    /// logged, by the next accepted one.
    pub(super) robot_state_lost: bool,
    /// Lines about robot states lost (at most one a second: a loop whose gaps flap around the
    /// maximum age would log one every cycle, on the I/O thread), and whether the current loss
    /// was logged (then its end is too, so every logged loss has its end).
    pub(super) robot_state_logged: LogLimit,
    pub(super) robot_state_loss_logged: bool,
}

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
        Self {
            ring: FrameRing::new(layout, executor.execution_clock()),
            task: vec![0.0; layout.task_dim],
            layout,
            outbox: Outbox::new(executor, settings.stamp, settings.margin_ns),
            settings,
            task_id: None,
            task_seq: 0,
            robot: None,
            compute,
            in_flight: None,
            queue: PendingQueue::new(),
            cost: CostModel::new(),
            status,
            frame_seq: PublisherSequence::default(),
            frame_stamp: StampOrder::default(),
            batch_seq: PublisherSequence::default(),
            batch_stamp: StampOrder::default(),
            robot_seq: PublisherSequence::default(),
            robot_stamp: StampOrder::default(),
            task_stamp: StampOrder::default(),
            consecutive_faults: 0,
            stopping: false,
            compute_hung: false,
            robot_state_lost: false,
            robot_state_logged: LogLimit::default(),
            robot_state_loss_logged: false,
        }
    }

    /// Counters and state, as published in `Status` (a copy, with the counters kept where they
    /// arise filled in).
    pub fn status(&self) -> Status {
        let mut status = self.status;
        self.fill_kept_counters(&mut status);
        status
    }

    /// The `Status` fields whose counts live where they arise (sequence tracking, outbox,
    /// reserve), copied in.
    fn fill_kept_counters(&self, status: &mut Status) {
        status.batches_missed = self.batch_seq.skipped();
        status.replans = self.outbox.replans();
        status.late_activations = self.outbox.late_activations();
        status.reserve_publish_ns = self.outbox.reserve.publish_part_ns();
        status.reserve_wake_ns = self.outbox.reserve.wake_part_ns();
    }

    /// The executor (tests and tools inspect what was executed).
    pub fn executor(&self) -> &E {
        &self.outbox.executor
    }

    /// A finished compute job waits to be collected by the next [`Planner::pump`] (tests and tools
    /// inspect the handoff; the planner itself never waits on it).
    pub fn result_waiting(&self) -> bool {
        matches!(self.compute.poll(), super::handoff::Poll::Done(..))
    }

    /// Compute panics in a row (0 after any job that completed): the I/O thread gives up and
    /// exits non-zero when this passes its limit, so a supervisor restarts a clean daemon.
    pub fn consecutive_compute_faults(&self) -> u32 {
        self.consecutive_faults
    }

    /// The compute thread stopped responding: a job cancelled at its deadline had not ended
    /// [`COMPUTE_HUNG_AFTER_NS`] later (a backend call that ignores the cancel, e.g. a hung
    /// device). Every batch is still answered on time, but nothing is planned any more and
    /// a thread cannot be stopped from outside: the I/O thread answers what is accepted and
    /// exits non-zero, so a supervisor restarts a clean daemon. Counted in
    /// `Status.compute_faults`.
    pub fn compute_hung(&self) -> bool {
        self.compute_hung
    }

    /// Decisions published less than one plugin loop tick before their trajectory's activation,
    /// which the plugin is likely to refuse as late (logged; not in `Status`).
    pub fn late_activations(&self) -> u64 {
        self.outbox.late_activations()
    }

    /// Refused trajectories whose successor continued the one the plugin executes instead
    /// (logged; not in `Status`, whose `replans` counts re-plans from the measured state only).
    pub fn rechains(&self) -> u64 {
        self.outbox.rechains()
    }

    /// Mutable status (the I/O thread adds transport-level counters).
    pub fn status_mut(&mut self) -> &mut Status {
        let mut status = self.status;
        self.fill_kept_counters(&mut status);
        self.status = status;
        &mut self.status
    }

    /// Seeds the cost model (e.g. with the warm-up decision's time).
    pub fn observe_cost(&mut self, candidates: usize, elapsed_ns: u64) {
        self.cost.observe(candidates, elapsed_ns);
    }

    /// Seeds the publication reserve (e.g. with [`crate::app::time_publication`]).
    pub fn observe_publish_cost(&mut self, elapsed_ns: u64) {
        self.outbox.reserve.observe_publish(elapsed_ns);
    }

    /// Advances everything time- or completion-driven. Call after every wake-up.
    pub fn pump(
        &mut self,
        now_ns: u64,
        sink: &mut dyn DecisionSink,
        observer: &mut dyn DecisionObserver,
    ) {
        self.cycle(&mut DecisionContext {
            now_ns,
            sink,
            observer,
        });
    }

    /// One cycle, in the order that answers on time: a finished job first (it may free the
    /// compute thread), then the deadline of the job in flight, then queued batches that can no
    /// longer be served, then the next job.
    pub(super) fn cycle(&mut self, cx: &mut DecisionContext<'_>) {
        // With time, not with answers: a reserve that answers every batch at once acts on no
        // deadline that could lower it.
        self.outbox.reserve.decay_to(cx.now_ns);
        self.collect_result(cx);
        self.detect_hung_compute(cx.now_ns);
        self.enforce_deadline(cx);
        self.expire_pending(cx);
        self.dispatch(cx);
    }

    /// Flags the compute as hung once the job cancelled at its deadline has outlived its cancel
    /// by [`COMPUTE_HUNG_AFTER_NS`] (once: one fault).
    fn detect_hung_compute(&mut self, now_ns: u64) {
        let Some(cancelled_ns) = self.in_flight.and_then(|f| f.deadline_cancel_ns) else {
            return;
        };
        if self.compute_hung || now_ns.saturating_sub(cancelled_ns) < COMPUTE_HUNG_AFTER_NS {
            return;
        }
        self.compute_hung = true;
        self.status.compute_faults += 1;
        self.status.last_fault_ns = now_ns;
        tracing::error!(
            cancelled_ms_ago = now_ns.saturating_sub(cancelled_ns) / 1_000_000,
            "the compute job ignores its cancel: the compute thread is hung"
        );
    }

    /// Whether the newest accepted robot state (of any trial: a new trial forgets the state, not
    /// that a control loop reports) is older than `max_robot_state_age` at `now_ns`: the loop
    /// stopped publishing or its stream broke, and where the arm is, and whether it executes
    /// what the daemon sends, is unknown. Never true before the first robot state.
    pub(super) fn robot_state_too_old(&self, now_ns: u64) -> bool {
        self.robot_stamp.newest_ns().is_some_and(|stamp_ns| {
            validate_age(stamp_ns, now_ns, self.settings.max_robot_state_age_ns).is_err()
        })
    }

    /// The raw state the decision built at `now_ns` starts from: the robot state's, what the
    /// plugin commands ([`self_check::start_state`]), if we have one, else the newest frame's
    /// state. `None` (the decision carries no setpoints) when nothing is known about the robot,
    /// or when the newest robot state is too old ([`Self::robot_state_too_old`]): counted per
    /// decision in `Status.decisions_robot_state_too_old`, logged once until states come back.
    pub(super) fn start_state(&mut self, now_ns: u64) -> Option<[f32; STATE_DIM]> {
        if self.robot_state_too_old(now_ns) {
            self.count_robot_state_too_old(now_ns);
            return None;
        }
        if let Some(r) = &self.robot {
            return Some(self_check::start_state(r));
        }
        let committed = self.ring.committed();
        (committed > 0).then(|| *self.ring.raw_state(committed - 1))
    }

    /// A decision goes out without setpoints because the newest robot state is too old.
    pub(super) fn count_robot_state_too_old(&mut self, now_ns: u64) {
        self.status.decisions_robot_state_too_old += 1;
        if !std::mem::replace(&mut self.robot_state_lost, true)
            && self.robot_state_logged.due(now_ns)
        {
            self.robot_state_loss_logged = true;
            let newest_ns = self.robot_stamp.newest_ns().unwrap_or(0);
            tracing::warn!(
                age_ms = now_ns.saturating_sub(newest_ns) / 1_000_000,
                max_age_ms = self.settings.max_robot_state_age_ns / 1_000_000,
                "the newest robot state is too old (the control loop stopped publishing?): \
                 decisions carry no setpoints until one arrives"
            );
        }
    }

    /// Executes candidate 0 without model output (every candidate-0 fallback) for a batch
    /// received at `received_ns` in trial generation `generation`.
    pub(super) fn fallback(
        &mut self,
        batch: &CandidateBatch,
        generation: u64,
        received_ns: u64,
        reason: DecisionReason,
        cx: &mut DecisionContext<'_>,
    ) {
        let start = self.start_state(cx.now_ns);
        let executed = self.outbox.publish_candidate(
            Answer::candidate_zero(batch, received_ns, reason, start),
            cx,
            &mut self.status,
        );
        if let Some(execution) = executed {
            self.ring.start_executing(generation, execution);
        }
    }
}
