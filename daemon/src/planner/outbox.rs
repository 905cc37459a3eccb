//! Building, publishing and recording decisions. Kept apart from the planner's context and
//! compute state so a decision can be built while the compute slot's job and result are borrowed.

use shm_types::header::{MessageHeader, MessageKind};
use shm_types::limits::{ARM_JOINTS, MAX_CANDIDATES, STATE_DIM};
use shm_types::wire::WireMessage;
use shm_types::{CandidateBatch, DecisionReason, PlanDecision, RobotState, Status};
use weaver_limits::safety::{TrajectoryLimits, TrajectoryRefusal};

use super::activation::ActivationLead;
use super::backend::{PlanJob, PlanResult};
use super::executed::Execution;
use super::log_limit::LogLimit;
use super::rejoin::RejoinLog;
use super::scheduler::{decision_seed, PublishReserve};
use super::self_check::{JoinBase, Replan, SelfCheck};
use weaver_decision::executor::{ChunkExecutor, ExecuteError};
use weaver_decision::layout::ADAPTER_FRAMES;
use weaver_log::record::motion_kind;
use weaver_log::MotionRecord;

pub use super::answer::{
    Answer, BuiltChoice, DecisionContext, DecisionInfo, DecisionObserver, DecisionSink,
    DecisionStamp, Provenance, StagedContext,
};

/// Whether a decision went out with the trajectory it was built with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SendOutcome {
    /// Published as built (or not sent at all by the sink).
    AsBuilt,
    /// Its trajectory failed the daemon's own check: a validated hold (or no setpoints) went out
    /// instead, as `FallbackComputeFault`, counted in `Status::decisions_self_refused`.
    SelfRefused,
}

/// What a publication cost, for the reserve: only an answer that executes a candidate takes the
/// path a deadline fallback takes, so only such an answer may lower the publication estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Path {
    /// The executor built the candidate's trajectory (or tried to, then a hold).
    Executes,
    /// A hold, or no setpoints at all.
    Cheap,
}

/// Whether the batch answered passed admission: the answer to a refused one (malformed, a
/// replay, stale) is never the daemon's miss (`Status::decisions_late`), its rejection counts it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Standing {
    Accepted,
    Refused,
}

/// Why a batch is answered without setpoints ([`Outbox::publish_nothing`]), and whether it
/// passed admission.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NoSetpoints {
    pub reason: DecisionReason,
    pub standing: Standing,
}

/// When a publication began [ns, the sink's clock], and what it costs.
#[derive(Debug, Clone, Copy)]
struct Began {
    ns: u64,
    path: Path,
    /// Whether the batch answered passed admission.
    standing: Standing,
}

/// Decision builder + publisher with one preallocated decision buffer.
pub struct Outbox<E: ChunkExecutor> {
    pub executor: E,
    stamp: DecisionStamp,
    /// The planner's margin [ns]: a batch received at least this before its deadline and
    /// answered after it is the daemon's miss (`Status::decisions_late`).
    margin_ns: u64,
    decision: Box<PlanDecision>,
    /// The reason and candidate `decision` was built with (it may go out with others).
    built: BuiltChoice,
    decision_seq: u64,
    wm_scratch: [[f32; STATE_DIM]; ADAPTER_FRAMES],
    check: SelfCheck,
    /// When each trajectory activates, and the decisions published too close to it.
    lead: ActivationLead,
    /// The executor has no previous trajectory (it starts at rest from the state it is given),
    /// so it is given the measured state when one is known.
    executor_fresh: bool,
    /// When the last [`Self::send`] published a decision carrying setpoints [ns]; `None` when it
    /// carried none or could not be sent (the plugin goes on with what it runs).
    delivered_ns: Option<u64>,
    /// How late publications go out past their planned instant (the deadline policy reads it).
    pub reserve: PublishReserve,
    /// Re-plans from the measured state and continuations of an earlier trajectory, counted and
    /// logged at most once a second each (from the I/O thread).
    rejoin: RejoinLog,
    /// Self-refusal lines (a limit of their own; a robot resting just inside a
    /// joint-limit margin makes every hold fail, one line per decision).
    self_refusal_logged: LogLimit,
    /// Unplannable-candidate lines (a limit of their own: a start the smoother
    /// cannot plan from makes every decision unplannable).
    unplannable_logged: LogLimit,
    /// What the setpoint planner reported for `decision`'s trajectory, for the log.
    motion: MotionRecord,
}

impl<E: ChunkExecutor> Outbox<E> {
    pub fn new(executor: E, stamp: DecisionStamp, margin_ns: u64) -> Self {
        // Our own trajectories are checked on the grid we write them on (the configured
        // setpoint period; the plugin's default accepts only the 1 kHz loop's).
        let limits = TrajectoryLimits::on_grid(executor.setpoint_period_ns());
        Self {
            executor,
            stamp,
            margin_ns,
            decision: PlanDecision::boxed_zeroed(),
            built: BuiltChoice {
                reason: 0,
                chosen_index: 0,
            },
            decision_seq: 0,
            wm_scratch: [[0.0; STATE_DIM]; ADAPTER_FRAMES],
            check: SelfCheck::new(limits),
            lead: ActivationLead::new(stamp.activation_delay_ns),
            executor_fresh: true,
            delivered_ns: None,
            reserve: PublishReserve::default(),
            rejoin: RejoinLog::default(),
            self_refusal_logged: LogLimit::default(),
            unplannable_logged: LogLimit::default(),
            motion: MotionRecord::default(),
        }
    }

    /// The record of a hold the executor just planned: its report, or the kind alone.
    fn held_motion(&self) -> MotionRecord {
        self.executor.last_motion().unwrap_or(MotionRecord {
            kind: motion_kind::HOLD,
            ..MotionRecord::default()
        })
    }

    /// A validated robot state: when the plugin refused the trajectory we chain onto and executes
    /// the one before it, the executor continues that one; when it executes nothing of ours, the
    /// executor forgets it and the next trajectory starts from the measured state at rest.
    pub fn on_robot_state(&mut self, r: &RobotState) {
        match self.check.on_robot_state(r) {
            Replan::Chain => {}
            Replan::OntoPrevious if self.executor.rewind(self.check.last_trajectory()) => {
                self.rejoin.rechained(r);
            }
            // An executor that does not hold that trajectory exactly cannot continue it.
            Replan::OntoPrevious | Replan::FromMeasured => {
                self.check.to_measured();
                self.rejoin.replanned(r);
                self.forget_previous();
            }
        }
    }

    /// A new trial: forget the last trajectory and the last measured state, so the next
    /// trajectory starts at rest from the state it is given (or a robot state that arrives
    /// after this call), never chained onto the earlier trial's motion.
    pub fn new_trial(&mut self) {
        self.check.new_trial();
        self.forget_previous();
    }

    fn forget_previous(&mut self) {
        self.executor.forget_previous();
        self.executor_fresh = true;
    }

    /// The state a trajectory is planned from: the robot state at rest (what the plugin
    /// commands, [`super::self_check::start_state`]) whenever the executor starts at rest (nothing
    /// to chain onto) or the plugin is not executing our last trajectory.
    fn plan_from(&self, start: [f32; STATE_DIM]) -> [f32; STATE_DIM] {
        if self.executor_fresh || self.check.base() == JoinBase::Measured {
            self.check.rest_state().unwrap_or(start)
        } else {
            start
        }
    }

    fn begin(
        &mut self,
        batch: &CandidateBatch,
        received_ns: u64,
        reason: DecisionReason,
        chosen: usize,
    ) {
        self.motion = MotionRecord::default();
        let d = &mut *self.decision;
        // The executor overwrites the samples it uses; n_samples bounds what is valid.
        d.trajectory.n_samples = 0;
        self.decision_seq += 1;
        d.header = MessageHeader::new(MessageKind::PlanDecision, self.decision_seq, 0);
        d.batch_seq = batch.header.seq;
        d.frame_seq = 0;
        d.deadline_ns = batch.deadline_ns;
        d.received_ns = received_ns;
        d.compute_start_ns = 0;
        d.compute_end_ns = 0;
        d.published_ns = 0;
        d.noise_seed = decision_seed(self.stamp.base_seed, batch.header.seq);
        d.chosen_index = chosen as u32;
        d.reason = reason as u32;
        self.built = BuiltChoice {
            reason: d.reason,
            chosen_index: d.chosen_index,
        };
        d.n_candidates = (batch.n_candidates as usize).clamp(1, MAX_CANDIDATES) as u32;
        d.evaluated_candidates = 0;
        d.denoise_steps = self.stamp.denoise_steps as u32;
        d.horizon_frames = self.stamp.horizon_frames as u32;
        d.model_id = self.stamp.model_id;
        d.advantages = [0.0; MAX_CANDIDATES];
    }

    /// The model's part of the decision: compute stamps, evaluated count, advantages, steps.
    fn fill_computed(&mut self, job: &PlanJob, result: &PlanResult) {
        let d = &mut *self.decision;
        d.compute_start_ns = result.compute_start_ns;
        d.compute_end_ns = result.compute_end_ns;
        d.evaluated_candidates = result.candidates as u32;
        d.advantages[..result.candidates].copy_from_slice(&result.advantages[..result.candidates]);
        d.denoise_steps = job.denoise_steps as u32;
    }

    /// When the trajectory of a decision whose build began at `began_ns` activates: late enough
    /// for the publication the reserve predicts and one loop tick; or, while the trajectory it
    /// chains onto is still pending in the plugin, at that one's activation.
    fn activation_ns(&self, began_ns: u64) -> u64 {
        match self.check.pending_activation(began_ns) {
            // The plugin keeps one pending trajectory, and a newer one replaces it. Activating
            // later, the newer one would join what the loop commands before the replaced one,
            // not the replaced one it was planned from (refused: a velocity step when that one
            // moves). At the same instant it joins exactly what the replaced one would have, as
            // the executor and the join model chain it; reaching the loop after that instant, it
            // is refused late and the pending one executes.
            Some(pending_ns) if !self.executor_fresh && self.lead.last_in_time() => pending_ns,
            _ => self.lead.activation_ns(began_ns, self.reserve.reserve_ns()),
        }
    }

    /// Decisions published less than one plugin loop tick before their trajectory's activation
    /// (the plugin is likely to refuse them as late).
    pub fn late_activations(&self) -> u64 {
        self.lead.late()
    }

    /// Times the plugin was found executing nothing of ours (re-planned from the measured
    /// state).
    pub fn replans(&self) -> u64 {
        self.rejoin.replans()
    }

    /// Times the plugin refused our last trajectory while executing, holding or about to
    /// activate the one published before it, which the next trajectory then continued.
    pub fn rechains(&self) -> u64 {
        self.rejoin.rechains()
    }

    /// Publishes the execution of `answer.chosen` (model choice or candidate-0 fallback).
    /// Returns what the published trajectory executes, for the context's action history (`None`
    /// when the decision carries no setpoints or could not be sent: the plugin goes on with what
    /// it runs).
    pub fn publish_candidate(
        &mut self,
        answer: Answer<'_>,
        cx: &mut DecisionContext<'_>,
        status: &mut Status,
    ) -> Option<Execution> {
        let Answer {
            batch,
            received_ns,
            chosen,
            reason,
            start_state,
            provenance,
        } = answer;
        let began_ns = cx.sink.now_ns();
        self.begin(batch, received_ns, reason, chosen);
        let mut wm = [[0.0f32; STATE_DIM]; ADAPTER_FRAMES];
        if let Some((job, result)) = provenance.computed {
            self.fill_computed(job, result);
            wm = result.wm_actions[chosen];
        } else if let Some(s) = start_state {
            if self
                .executor
                .wm_actions(batch, chosen, &s, &mut self.wm_scratch)
                .is_ok()
            {
                wm = self.wm_scratch;
            }
        }
        self.decision.frame_seq = provenance.frame_seq;
        // From the clock read just before this decision is built, not the cycle's start: the
        // cycle may have published other decisions since, and a trajectory whose activation has
        // passed when it reaches the plugin is refused as late.
        let activation_ns = self.activation_ns(began_ns);
        let start_state = start_state.map(|s| self.plan_from(s));
        let mut executed = true;
        let mut control_steps = 0;
        match start_state {
            Some(s) => {
                let d = &mut *self.decision;
                match self
                    .executor
                    .trajectory(batch, chosen, &s, activation_ns, &mut d.trajectory)
                {
                    Ok(steps) => {
                        control_steps = steps;
                        self.motion = self.executor.last_motion().unwrap_or(MotionRecord {
                            kind: motion_kind::CHUNK,
                            targets_used: steps as u32,
                            ..MotionRecord::default()
                        });
                    }
                    Err(e) => {
                        self.executor.hold(&s, activation_ns, &mut d.trajectory);
                        self.motion = self.held_motion();
                        self.unplannable(&e, status);
                        executed = false;
                    }
                }
                self.executor_fresh = false;
            }
            // Nothing known about the robot yet: carry no setpoints, the plugin keeps holding.
            None => self.decision.trajectory.n_samples = 0,
        }
        // Without a start state nothing is executed: the decision carries no setpoints.
        let path = match start_state {
            Some(_) => Path::Executes,
            None => Path::Cheap,
        };
        let began = Began {
            ns: began_ns,
            path,
            standing: Standing::Accepted,
        };
        let outcome = self.send(batch, start_state, provenance, began, cx, status);
        let published_ns = self.delivered_ns?;
        let seq = self.decision.header.seq;
        // The trajectory's own activation (the executor places it on the plugin's grid).
        let activation_ns = self.decision.trajectory.activation_ns;
        let mut execution = Execution::nothing(activation_ns, published_ns, seq);
        // Otherwise nothing of the candidate is executed: a hold went out.
        if outcome == SendOutcome::AsBuilt && executed {
            execution.actions = wm;
            execution.frames = Execution::frames_of(control_steps);
        }
        Some(execution)
    }

    /// The candidate's trajectory could not be planned and a hold replaces it: counted, logged
    /// at most once a second, and a model choice is relabelled (what goes out is not the
    /// model's choice); a fallback keeps its reason, as in [`Self::self_refuse`].
    fn unplannable(&mut self, e: &ExecuteError, status: &mut Status) {
        status.decisions_unplannable += 1;
        let d = &mut *self.decision;
        let now = shm_types::services::monotonic_ns();
        if self.unplannable_logged.due(now) {
            tracing::warn!(
                decision_seq = d.header.seq,
                batch_seq = d.batch_seq,
                chosen = d.chosen_index,
                error = %e,
                total = status.decisions_unplannable,
                "chosen candidate cannot be planned: publishing a hold instead"
            );
        }
        if DecisionReason::from_u32(d.reason).is_none_or(|r| r.is_model_choice()) {
            d.reason = DecisionReason::FallbackUnplannable as u32;
        }
        d.chosen_index = 0;
    }

    /// Publishes a hold for a batch that failed validation (the error itself is counted and
    /// logged by the I/O thread through `IoObserver::on_rejection`).
    /// Returns the hold's execution for the history (`None` without setpoints, as in
    /// [`Self::publish_candidate`]).
    pub fn publish_rejection(
        &mut self,
        batch: &CandidateBatch,
        start_state: Option<[f32; STATE_DIM]>,
        cx: &mut DecisionContext<'_>,
        status: &mut Status,
    ) -> Option<Execution> {
        // A rejected batch is answered in the call that received it.
        let began_ns = cx.sink.now_ns();
        self.begin(batch, cx.now_ns, DecisionReason::FallbackInvalidInput, 0);
        let activation_ns = self.activation_ns(began_ns);
        let start_state = start_state.map(|s| self.plan_from(s));
        match start_state {
            Some(s) => {
                self.executor
                    .hold(&s, activation_ns, &mut self.decision.trajectory);
                self.motion = self.held_motion();
                self.executor_fresh = false;
            }
            None => self.decision.trajectory.n_samples = 0,
        }
        let began = Began {
            ns: began_ns,
            path: Path::Cheap,
            standing: Standing::Refused,
        };
        self.send(batch, start_state, Provenance::NONE, began, cx, status);
        Some(Execution::nothing(
            self.decision.trajectory.activation_ns,
            self.delivered_ns?,
            self.decision.header.seq,
        ))
    }

    /// Answers a batch without executing anything: a decision that carries no setpoints (the
    /// plugin keeps what it is doing), for a replayed or stale batch (received now), or for a
    /// batch the daemon stopped before planning (`provenance` names a staged job's context).
    pub fn publish_nothing(
        &mut self,
        batch: &CandidateBatch,
        received_ns: u64,
        why: NoSetpoints,
        provenance: Provenance<'_>,
        cx: &mut DecisionContext<'_>,
        status: &mut Status,
    ) {
        let NoSetpoints { reason, standing } = why;
        let began_ns = cx.sink.now_ns();
        self.begin(batch, received_ns, reason, 0);
        self.decision.trajectory.n_samples = 0;
        self.decision.frame_seq = provenance.frame_seq;
        let began = Began {
            ns: began_ns,
            path: Path::Cheap,
            standing,
        };
        self.send(batch, None, provenance, began, cx, status);
    }

    /// Records a result that came too late: never sent, logged as late (`answer.start_state`
    /// is not used: nothing is executed).
    pub fn record_late(&mut self, answer: Answer<'_>, observer: &mut dyn DecisionObserver) {
        let Answer {
            batch,
            received_ns,
            chosen,
            reason,
            provenance,
            ..
        } = answer;
        self.begin(batch, received_ns, reason, chosen);
        self.decision_seq -= 1; // not published: does not consume a sequence number
        if let Some((job, result)) = provenance.computed {
            self.fill_computed(job, result);
        }
        self.decision.frame_seq = provenance.frame_seq;
        observer.on_decision(&DecisionInfo {
            decision: &self.decision,
            batch,
            built: self.built,
            computed: provenance.computed,
            memory_frame_seqs: provenance.memory_frame_seqs,
            history_frame_seqs: provenance.history_frame_seqs,
            late: true,
            staged: provenance.staged,
            motion: self.motion,
        });
    }

    /// Checks the decision's trajectory with the plugin's validator, replaces it by a validated
    /// hold from `start_state` (or no setpoints) if it fails, and publishes.
    fn send(
        &mut self,
        batch: &CandidateBatch,
        start_state: Option<[f32; STATE_DIM]>,
        provenance: Provenance<'_>,
        began: Began,
        cx: &mut DecisionContext<'_>,
        status: &mut Status,
    ) -> SendOutcome {
        let mut outcome = SendOutcome::AsBuilt;
        let planned_q = arm_q(start_state);
        if self.decision.trajectory.n_samples > 0 {
            if let Err(refusal) = self.check.check(&self.decision.trajectory, &planned_q) {
                self.self_refuse(&refusal, start_state, &planned_q, status);
                outcome = SendOutcome::SelfRefused;
            }
        }
        let carries = self.decision.trajectory.n_samples > 0;
        let reason = self.decision.reason as usize;
        let sent = cx.sink.publish(&mut self.decision);
        self.delivered_ns = sent.filter(|_| carries);
        if carries {
            match sent {
                Some(published_ns) => {
                    let t = &self.decision.trajectory;
                    self.lead
                        .on_published(self.decision.header.seq, published_ns, t.activation_ns);
                    self.check
                        .record_published(t, self.decision.header.seq, &planned_q);
                }
                // The plugin never gets it: the executor must not chain onto it.
                None => self.forget_previous(),
            }
        }
        if let Some(published_ns) = sent {
            let elapsed_ns = published_ns.saturating_sub(began.ns);
            match began.path {
                Path::Executes => self.reserve.observe_publish(elapsed_ns),
                Path::Cheap => self.reserve.observe_cheap_publish(elapsed_ns),
            }
            status.decisions_published += 1;
            status.decisions_by_reason[reason] += 1;
            // What went out (a self-refusal above replaced a refused chunk by its hold).
            if carries {
                let m = &self.motion;
                if m.kind == motion_kind::CHUNK {
                    status.chunks_shortened += u64::from(m.targets_dropped > 0);
                    status.chunks_braked += u64::from(m.braked != 0);
                }
                if m.kind != motion_kind::NOT_RECORDED {
                    status.last_activation_pushed_ns = m.activation_pushed_ns;
                }
            }
            status.last_latency_ns = published_ns.saturating_sub(self.decision.received_ns);
            // Late is the daemon's miss: the batch was accepted and arrived at least the margin
            // before its deadline. An answer to one already past it or closer (a malformed
            // deadline, one that came too late), to a replay or to a malformed batch is counted
            // by its rejection instead, whatever its deadline says.
            let d = &self.decision;
            if began.standing == Standing::Accepted
                && published_ns > d.deadline_ns
                && d.received_ns.saturating_add(self.margin_ns) <= d.deadline_ns
            {
                status.decisions_late += 1;
            }
        }
        cx.observer.on_decision(&DecisionInfo {
            decision: &self.decision,
            batch,
            built: self.built,
            computed: provenance.computed,
            memory_frame_seqs: provenance.memory_frame_seqs,
            history_frame_seqs: provenance.history_frame_seqs,
            late: false,
            staged: provenance.staged,
            motion: self.motion,
        });
        outcome
    }

    /// The built trajectory failed the plugin's validator: never send it. The executor forgets it
    /// (it would chain onto it), and a hold from `start_state` goes out if it passes itself,
    /// otherwise no setpoints (the plugin keeps executing what it has, which ends at rest).
    fn self_refuse(
        &mut self,
        refusal: &TrajectoryRefusal,
        start_state: Option<[f32; STATE_DIM]>,
        planned_q: &[f64; ARM_JOINTS],
        status: &mut Status,
    ) {
        status.decisions_self_refused += 1;
        let now = shm_types::services::monotonic_ns();
        if self.self_refusal_logged.due(now) {
            tracing::warn!(
                decision_seq = self.decision.header.seq,
                batch_seq = self.decision.batch_seq,
                reason = refusal.reason.name(),
                sample = refusal.sample,
                joint = refusal.joint,
                value = refusal.value,
                total = status.decisions_self_refused,
                "own trajectory failed validation: publishing a hold instead"
            );
        }
        let activation_ns = self.decision.trajectory.activation_ns;
        self.forget_previous();
        let d = &mut *self.decision;
        // A model choice that cannot be executed is a fault of our own; a fallback keeps the
        // reason it already had (e.g. invalid input) and only its hold is replaced: the
        // self-refusal itself is visible in `Status.decisions_self_refused`.
        if DecisionReason::from_u32(d.reason).is_none_or(|r| r.is_model_choice()) {
            d.reason = DecisionReason::FallbackComputeFault as u32;
        }
        d.chosen_index = 0;
        d.trajectory.n_samples = 0;
        self.motion = MotionRecord::default();
        let Some(start) = start_state.map(|s| self.check.rest_state().unwrap_or(s)) else {
            return;
        };
        self.executor.hold(&start, activation_ns, &mut d.trajectory);
        if self.check.check(&d.trajectory, planned_q).is_err() {
            d.trajectory.n_samples = 0;
            self.executor.forget_previous();
            self.executor_fresh = true;
        } else {
            self.motion = self.held_motion();
            self.executor_fresh = false;
        }
    }
}

/// The arm joints `[7]` [rad] of a raw state (zeros when unknown: only used as the at-rest join
/// when no robot state arrived, and then a trajectory exists only if a state was known).
fn arm_q(state: Option<[f32; STATE_DIM]>) -> [f64; ARM_JOINTS] {
    let mut q = [0.0; ARM_JOINTS];
    if let Some(s) = state {
        for (q, s) in q.iter_mut().zip(s.iter()) {
            *q = *s as f64;
        }
    }
    q
}
