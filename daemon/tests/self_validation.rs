//! The daemon checks every trajectory it publishes with the plugin's validator, and re-plans from
//! the measured state when the plugin reports that it refused (or stopped executing) the
//! trajectory the daemon chained onto.

mod safety_common;

use core::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::Duration;

use daemon::planner::backend::PlanJob;
use daemon::planner::cycle::Planner;
use daemon::planner::handoff::ComputeHandle;
use safety_common::*;
use shm_types::limits::{ARM_JOINTS, STATE_DIM};
use shm_types::{CandidateBatch, DecisionReason, PlanDecision, RobotState, SetpointTrajectory};
use weaver_decision::executor::{ChunkExecutor, ExecuteError};
use weaver_decision::layout::ADAPTER_FRAMES;
use weaver_limits::safety::{validate_trajectory, JoinState, TrajectoryLimits};

const SECOND: u64 = 1_000_000_000;
const PERIOD_NS: u64 = 1_000_000;
/// Samples of the smooth move, then samples at rest at its end.
const MOVE_SAMPLES: usize = 100;
const REST_SAMPLES: usize = 3;
/// Each trajectory moves joint 0 by this much [rad]: far more than the join tolerance (2e-3).
const STEP_RAD: f64 = 0.01;

/// Executor that chains like the real one: each trajectory starts where the previous one ended
/// (or at the given state when it has none), on its 1 ms grid, and moves joint 0 by `STEP_RAD`
/// with a quintic smoothstep ending at rest. With `bad` set it jumps instead (violates the
/// velocity limit).
struct ChainingExecutor {
    prev_end: Option<[f64; 8]>,
    /// The previous trajectory's activation (its grid).
    prev_activation_ns: Option<u64>,
    bad: Arc<AtomicBool>,
    forgets: Arc<AtomicU8>,
}

impl ChunkExecutor for ChainingExecutor {
    fn wm_actions(
        &mut self,
        _batch: &CandidateBatch,
        _candidate: usize,
        _start: &[f32; STATE_DIM],
        out: &mut [[f32; STATE_DIM]; ADAPTER_FRAMES],
    ) -> Result<(), ExecuteError> {
        *out = [[0.0; STATE_DIM]; ADAPTER_FRAMES];
        Ok(())
    }

    fn trajectory(
        &mut self,
        _batch: &CandidateBatch,
        _candidate: usize,
        start: &[f32; STATE_DIM],
        activation_ns: u64,
        out: &mut SetpointTrajectory,
    ) -> Result<usize, ExecuteError> {
        let from = self
            .prev_end
            .unwrap_or_else(|| std::array::from_fn(|j| start[j] as f64));
        let bad = self.bad.load(Ordering::Acquire);
        out.activation_ns = on_grid(self.prev_activation_ns, PERIOD_NS, activation_ns);
        self.prev_activation_ns = Some(out.activation_ns);
        out.period_ns = PERIOD_NS;
        let n = MOVE_SAMPLES + REST_SAMPLES;
        out.n_samples = n as u32;
        let t_s = MOVE_SAMPLES as f64 * PERIOD_NS as f64 * 1e-9;
        for k in 0..n {
            let u = (k as f64 / MOVE_SAMPLES as f64).min(1.0);
            let (s, ds) = if bad {
                (if k == 0 { 0.0 } else { 10.0 }, 0.0)
            } else {
                (
                    u * u * u * (10.0 - 15.0 * u + 6.0 * u * u),
                    30.0 * u * u * (1.0 - u) * (1.0 - u) / t_s,
                )
            };
            out.positions[k * 8..(k + 1) * 8].copy_from_slice(&from);
            out.velocities[k * 8..(k + 1) * 8].fill(0.0);
            out.positions[k * 8] += STEP_RAD * s;
            out.velocities[k * 8] = STEP_RAD * ds;
        }
        self.prev_end = Some(std::array::from_fn(|j| out.positions[(n - 1) * 8 + j]));
        Ok(9)
    }

    fn hold(&mut self, start: &[f32; STATE_DIM], activation_ns: u64, out: &mut SetpointTrajectory) {
        let at = self
            .prev_end
            .unwrap_or_else(|| std::array::from_fn(|j| start[j] as f64));
        out.activation_ns = on_grid(self.prev_activation_ns, PERIOD_NS, activation_ns);
        self.prev_activation_ns = Some(out.activation_ns);
        out.period_ns = PERIOD_NS;
        out.n_samples = 1;
        out.positions[..8].copy_from_slice(&at);
        out.velocities[..8].fill(0.0);
        self.prev_end = Some(at);
    }

    fn forget_previous(&mut self) {
        self.prev_end = None;
        self.prev_activation_ns = None;
        self.forgets.fetch_add(1, Ordering::AcqRel);
    }
}

struct Rig {
    planner: Planner<ChainingExecutor>,
    bad: Arc<AtomicBool>,
    sink: Capture,
    records: Records,
}

impl Rig {
    fn new() -> Self {
        let backend = ScriptedBackend {
            script: Arc::new(AtomicU8::new(Script::Score as u8)),
        };
        let compute =
            ComputeHandle::spawn(backend, PlanJob::new(&layout()), || Box::new(|| {})).unwrap();
        let bad = Arc::new(AtomicBool::new(false));
        let executor = ChainingExecutor {
            prev_end: None,
            prev_activation_ns: None,
            bad: bad.clone(),
            forgets: Arc::new(AtomicU8::new(0)),
        };
        let mut planner = Planner::new(layout(), settings(), compute, executor, now());
        planner.on_task(&task(), now()).unwrap();
        for seq in 1..=3 {
            planner.on_frame(&frame(seq, now()), 1, now()).unwrap();
        }
        Self {
            planner,
            bad,
            sink: Capture {
                decisions: Vec::new(),
                send_delay_ns: 0,
            },
            records: Records::default(),
        }
    }

    /// Sends batch `seq` and returns its decision.
    fn decide(&mut self, seq: u64) -> Box<PlanDecision> {
        let n = self.sink.decisions.len() + 1;
        self.planner
            .on_batch(
                &batch(seq, 3, 2, 5 * SECOND),
                1,
                now(),
                &mut self.sink,
                &mut self.records,
            )
            .unwrap();
        for _ in 0..10_000 {
            if self.sink.decisions.len() >= n {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
            self.planner.pump(now(), &mut self.sink, &mut self.records);
        }
        assert_eq!(self.sink.decisions.len(), n, "one decision per batch");
        let mut d = PlanDecision::boxed_zeroed_copy();
        *d = *self.sink.decisions[n - 1];
        d
    }

    fn robot(&mut self, seq: u64, q0_offset_rad: f64, active: u64, refused: u64) {
        self.robot_at(seq, now(), q0_offset_rad, active, refused);
    }

    /// A robot state stamped `stamp_ns` (plugin clock = CLOCK_MONOTONIC).
    /// A state the plugin measured at `stamp_ns`, delivered no earlier than that (a state
    /// stamped ahead of the daemon's clock is refused).
    fn robot_at(&mut self, seq: u64, stamp_ns: u64, q0_offset_rad: f64, active: u64, refused: u64) {
        while now() < stamp_ns {
            std::thread::sleep(std::time::Duration::from_nanos(
                stamp_ns - now().min(stamp_ns),
            ));
        }
        let mut r: Box<RobotState> = robot_state(seq);
        r.header.stamp_ns = stamp_ns;
        r.q[0] += q0_offset_rad;
        // The arm tracks its command exactly: commanded where it is measured.
        r.commanded_q = r.q;
        r.active_decision_seq = active;
        r.last_refused_decision_seq = refused;
        if refused != 0 {
            r.refusals = 1;
            r.last_refusal_code = 8;
        }
        self.planner.on_robot_state(&r, 1, now()).unwrap();
    }
}

trait BoxedCopy {
    fn boxed_zeroed_copy() -> Box<PlanDecision>;
}
impl BoxedCopy for PlanDecision {
    fn boxed_zeroed_copy() -> Box<PlanDecision> {
        <PlanDecision as shm_types::wire::WireMessage>::boxed_zeroed()
    }
}

fn ready_q(offset0: f64) -> [f64; ARM_JOINTS] {
    let mut q = READY_Q;
    q[0] += offset0;
    q
}

fn first_q0(d: &PlanDecision) -> f64 {
    d.trajectory.position(0)[0]
}

/// Waits until every published trajectory has run out (they end at rest).
fn let_it_finish() {
    std::thread::sleep(Duration::from_millis(
        (MOVE_SAMPLES + REST_SAMPLES) as u64 + 50,
    ));
}

#[test]
fn a_decision_whose_trajectory_violates_the_limits_is_replaced_by_a_validated_hold() {
    let limits = TrajectoryLimits::default();
    let mut rig = Rig::new();
    rig.robot(1, 0.0, 0, 0);
    let first = rig.decide(1);
    assert_eq!(first.reason(), Some(DecisionReason::Best));
    assert_eq!(
        first.trajectory.n_samples as usize,
        MOVE_SAMPLES + REST_SAMPLES
    );
    validate_trajectory(&first.trajectory, &JoinState::at_rest(READY_Q), &limits)
        .expect("a good trajectory goes out as built");
    assert_eq!(rig.planner.status().decisions_self_refused, 0);

    // The plugin executes it (active = its seq) and the arm follows to its end.
    let_it_finish();
    rig.robot(2, STEP_RAD, first.header.seq, 0);
    rig.bad.store(true, Ordering::Release);
    let d = rig.decide(2);
    assert_eq!(
        d.reason(),
        Some(DecisionReason::FallbackComputeFault),
        "declared as a fallback, not as the model's choice"
    );
    assert_eq!(d.chosen_index, 0);
    assert_eq!(rig.planner.status().decisions_self_refused, 1);
    assert_eq!(
        rig.planner.status().decisions_by_reason[DecisionReason::FallbackComputeFault as usize],
        1
    );
    // What went out is a hold at the end of what the plugin executes, and passes the check.
    assert_eq!(d.trajectory.n_samples, 1, "a hold");
    for (j, q) in ready_q(STEP_RAD).iter().enumerate() {
        assert!((d.trajectory.position(0)[j] - q).abs() < 1e-6, "joint {j}");
    }
    let join = JoinState::from_trajectory(&first.trajectory, d.trajectory.activation_ns);
    validate_trajectory(&d.trajectory, &join, &limits).expect("the fallback passes");
    // The jump is nowhere in it.
    let n = d.trajectory.n_samples as usize;
    assert!((0..n).all(|k| d.trajectory.position(k)[0] < READY_Q[0] + 1.0));

    // Good trajectories go out again afterwards.
    rig.bad.store(false, Ordering::Release);
    let again = rig.decide(3);
    assert_eq!(again.reason(), Some(DecisionReason::Best));
    let join = JoinState::from_trajectory(&d.trajectory, again.trajectory.activation_ns);
    validate_trajectory(&again.trajectory, &join, &limits).expect("passes");
    assert_eq!(rig.planner.status().decisions_self_refused, 1);
}

#[test]
fn after_the_plugin_refuses_the_last_decision_the_next_one_starts_from_the_measured_state() {
    let limits = TrajectoryLimits::default();
    let mut rig = Rig::new();
    rig.robot(1, 0.0, 0, 0);
    let first = rig.decide(1);
    assert_eq!(first.reason(), Some(DecisionReason::Best));
    let end = first.trajectory.n_samples as usize - 1;
    assert!((first.trajectory.position(end)[0] - (READY_Q[0] + STEP_RAD)).abs() < 1e-9);

    // The plugin refused it: the arm stayed where it was, holding.
    rig.robot(2, 0.0, 0, first.header.seq);
    let d = rig.decide(2);
    assert_eq!(d.reason(), Some(DecisionReason::Best));
    let tol = limits.max_join_offset_rad;
    assert!(
        (first_q0(&d) - READY_Q[0]).abs() <= tol,
        "starts at the measured q ({}), not at the refused trajectory's end ({}): {}",
        READY_Q[0],
        READY_Q[0] + STEP_RAD,
        first_q0(&d)
    );
    validate_trajectory(&d.trajectory, &JoinState::at_rest(READY_Q), &limits)
        .expect("joins the measured state at rest");
    assert_eq!(rig.planner.status().decisions_self_refused, 0);
}

#[test]
fn holding_is_a_reason_to_replan_only_once_our_trajectory_should_be_active() {
    let limits = TrajectoryLimits::default();
    let mut rig = Rig::new();
    rig.robot(1, 0.0, 0, 0);
    let first = rig.decide(1);
    // Reported before the first trajectory's activation: the plugin has not switched yet, so
    // holding says nothing; the next trajectory chains onto the first.
    rig.robot_at(2, first.trajectory.activation_ns - 1, 0.0, 0, 0);
    let_it_finish();
    let chained = rig.decide(2);
    assert!(
        (first_q0(&chained) - (READY_Q[0] + STEP_RAD)).abs() < 1e-9,
        "chains onto the first: {}",
        first_q0(&chained)
    );
    let join = JoinState::from_trajectory(&first.trajectory, chained.trajectory.activation_ns);
    validate_trajectory(&chained.trajectory, &join, &limits).expect("chains");

    // Later the plugin reports holding (it stopped, e.g. stale) at a measured q short of the end.
    let_it_finish();
    let measured = STEP_RAD * 1.5;
    rig.robot(3, measured, 0, 0);
    let d = rig.decide(3);
    assert!(
        (first_q0(&d) - (READY_Q[0] + measured)).abs() <= limits.max_join_offset_rad,
        "starts at the measured q, not at the chained end ({}): {}",
        READY_Q[0] + 2.0 * STEP_RAD,
        first_q0(&d)
    );
    validate_trajectory(
        &d.trajectory,
        &JoinState::at_rest(ready_q(measured)),
        &limits,
    )
    .expect("joins the measured state");
    assert_eq!(rig.planner.status().decisions_self_refused, 0);
}

// Re-planning from the measured state happens once per trajectory the plugin stops executing,
// i.e. up to once per decision; its log line is written from the I/O thread, whose stderr write
// can block. Five re-plans within a second give one line (carrying the running total).
#[test]
fn re_plan_log_lines_from_the_io_thread_are_rate_limited() {
    let mut rig = Rig::new();
    rig.robot(1, 0.0, 0, 0);
    let started = std::time::Instant::now();
    let lines = logged_lines(|| {
        for k in 1..=5u64 {
            let d = rig.decide(k);
            // The plugin reports holding a measured position (status NoTrajectory) once our
            // trajectory should be active (its report one period after the activation reflects
            // the command at it): a re-plan.
            rig.robot_at(
                k + 1,
                d.trajectory.activation_ns + d.trajectory.period_ns,
                0.0,
                0,
                0,
            );
        }
    });
    // At most one line per started second however slow the machine is (the elapsed time only
    // bounds the count; the re-plans usually take far less than a second: one line).
    let allowed = 1 + started.elapsed().as_secs() as usize;
    let replans: Vec<&String> = lines.iter().filter(|l| l.contains("re-planning")).collect();
    assert!(
        !replans.is_empty() && replans.len() <= allowed.min(4),
        "{} lines for 5 re-plans: {lines:#?}",
        replans.len()
    );
    assert!(replans[0].contains("total=1"), "{}", replans[0]);
}

// A trajectory of our own that fails the validator is logged from the I/O thread too, and can
// fail on every decision (a robot resting inside a joint-limit margin makes every hold fail):
// five within a second give one line, with the running total. (Before: one line each.)
#[test]
fn self_refusal_log_lines_from_the_io_thread_are_rate_limited() {
    let mut rig = Rig::new();
    rig.robot(1, 0.0, 0, 0);
    rig.bad.store(true, Ordering::Release);
    let started = std::time::Instant::now();
    let lines = logged_lines(|| {
        for k in 1..=5u64 {
            rig.decide(k);
        }
    });
    assert_eq!(rig.planner.status().decisions_self_refused, 5);
    let allowed = 1 + started.elapsed().as_secs() as usize;
    let refusals: Vec<&String> = lines
        .iter()
        .filter(|l| l.contains("own trajectory failed validation"))
        .collect();
    assert!(
        !refusals.is_empty() && refusals.len() <= allowed.min(4),
        "{} lines for 5 self-refusals: {lines:#?}",
        refusals.len()
    );
    assert!(refusals[0].contains("total=1"), "{}", refusals[0]);
}

/// Executor whose candidates can never be planned (a start the smoother cannot plan from): its
/// WM actions are non-zero, `trajectory` fails, and `hold` writes a valid one-sample hold.
#[derive(Default)]
struct UnplannableExecutor {
    holds: usize,
}

impl ChunkExecutor for UnplannableExecutor {
    fn wm_actions(
        &mut self,
        _batch: &CandidateBatch,
        _candidate: usize,
        _start: &[f32; STATE_DIM],
        out: &mut [[f32; STATE_DIM]; ADAPTER_FRAMES],
    ) -> Result<(), ExecuteError> {
        *out = [[0.5; STATE_DIM]; ADAPTER_FRAMES];
        Ok(())
    }

    fn trajectory(
        &mut self,
        _batch: &CandidateBatch,
        _candidate: usize,
        _start: &[f32; STATE_DIM],
        _activation_ns: u64,
        _out: &mut SetpointTrajectory,
    ) -> Result<usize, ExecuteError> {
        Err(ExecuteError::NoTargetKept { n_targets: 9 })
    }

    fn hold(&mut self, start: &[f32; STATE_DIM], activation_ns: u64, out: &mut SetpointTrajectory) {
        self.holds += 1;
        one_sample_at(start, activation_ns, out);
    }
}

/// The model chose candidate 2, but its trajectory cannot be built: the hold that goes out is
/// not the model's choice (reason `FallbackUnplannable`, candidate 0), the candidate's actions
/// do not enter the executed history, and the status counts it.
#[test]
fn an_unplannable_choice_is_counted_and_not_recorded_as_executed() {
    use daemon::planner::outbox::{Answer, DecisionContext, Outbox, Provenance};
    let mut outbox = Outbox::new(
        UnplannableExecutor::default(),
        settings().stamp,
        settings().margin_ns,
    );
    let mut status = *<shm_types::Status as shm_types::wire::WireMessage>::boxed_zeroed();
    let mut sink = Capture {
        decisions: Vec::new(),
        send_delay_ns: 0,
    };
    let mut records = Records::default();
    let b = batch(1, 3, 4, 5 * SECOND);
    let mut start = [0.0f32; STATE_DIM];
    for (s, q) in start.iter_mut().zip(READY_Q) {
        *s = q as f32;
    }
    start[ARM_JOINTS] = 0.7;
    for (k, reason) in [DecisionReason::Best, DecisionReason::BestDegraded]
        .into_iter()
        .enumerate()
    {
        let mut cx = DecisionContext {
            now_ns: now(),
            sink: &mut sink,
            observer: &mut records,
        };
        let wm = outbox.publish_candidate(
            Answer {
                batch: &b,
                received_ns: now(),
                chosen: 2,
                reason,
                start_state: Some(start),
                provenance: Provenance::NONE,
            },
            &mut cx,
            &mut status,
        );
        let d = sink.decisions.last().unwrap();
        assert_eq!(
            d.reason(),
            Some(DecisionReason::FallbackUnplannable),
            "{reason:?}"
        );
        assert_eq!(d.chosen_index, 0);
        assert_eq!(d.trajectory.n_samples, 1, "the hold goes out");
        assert_eq!(wm.map(|e| e.frames), Some(0), "nothing executed");
        assert_eq!(status.decisions_unplannable, k as u64 + 1);
        assert_eq!(
            status.decisions_by_reason[DecisionReason::FallbackUnplannable as usize],
            k as u64 + 1
        );
        assert_eq!(status.decisions_self_refused, 0, "the hold itself is valid");
        // The log keeps the model's choice beside the hold, for replay to check, and says the
        // trajectory is a hold (this executor keeps no report: the kind alone).
        assert_eq!(
            records.choices.last(),
            Some(&(DecisionReason::FallbackUnplannable as u32, reason as u32, 2)),
            "{reason:?}"
        );
        let motion = records.motions.last().unwrap();
        assert_eq!(
            motion.kind,
            weaver_log::record::motion_kind::HOLD,
            "{motion:?}"
        );
        assert_eq!(motion.targets_used, 0);
    }
    assert_eq!(outbox.executor.holds, 2);

    // A candidate-0 fallback whose trajectory cannot be built keeps its reason, and is counted.
    let mut cx = DecisionContext {
        now_ns: now(),
        sink: &mut sink,
        observer: &mut records,
    };
    let wm = outbox.publish_candidate(
        Answer::candidate_zero(&b, now(), DecisionReason::FallbackDeadline, Some(start)),
        &mut cx,
        &mut status,
    );
    let d = sink.decisions.last().unwrap();
    assert_eq!(d.reason(), Some(DecisionReason::FallbackDeadline));
    assert_eq!(wm.map(|e| e.frames), Some(0));
    assert_eq!(status.decisions_unplannable, 3);
}

/// A sink whose sends fail (every loan taken, a broken service).
struct Unsent;

impl daemon::planner::outbox::DecisionSink for Unsent {
    fn publish(&mut self, _: &mut PlanDecision) -> Option<u64> {
        None
    }
}

/// A decision the plugin never got executes nothing: the history must not label the next frames
/// with its motion while the arm goes on with what it runs (the same decision sent labels them).
#[test]
fn a_decision_that_was_not_sent_executes_nothing() {
    use daemon::planner::outbox::{Answer, DecisionContext, Outbox, Provenance};
    let executor = || ChainingExecutor {
        prev_end: None,
        prev_activation_ns: None,
        bad: Arc::new(AtomicBool::new(false)),
        forgets: Arc::new(AtomicU8::new(0)),
    };
    let mut status = *<shm_types::Status as shm_types::wire::WireMessage>::boxed_zeroed();
    let mut records = Records::default();
    let b = batch(1, 3, 4, 5 * SECOND);
    let mut start = [0.0f32; STATE_DIM];
    for (s, q) in start.iter_mut().zip(READY_Q) {
        *s = q as f32;
    }
    let mut sent = Capture {
        decisions: Vec::new(),
        send_delay_ns: 0,
    };
    let sinks: [&mut dyn daemon::planner::outbox::DecisionSink; 2] = [&mut Unsent, &mut sent];
    let mut executions = Vec::new();
    for sink in sinks {
        let mut outbox = Outbox::new(executor(), settings().stamp, settings().margin_ns);
        let mut cx = DecisionContext {
            now_ns: now(),
            sink,
            observer: &mut records,
        };
        let answer = Answer {
            batch: &b,
            received_ns: now(),
            chosen: 1,
            reason: DecisionReason::Best,
            start_state: Some(start),
            provenance: Provenance::NONE,
        };
        executions.push(outbox.publish_candidate(answer, &mut cx, &mut status));
    }
    assert_eq!(executions[0], None, "not sent");
    assert_eq!(
        executions[1].map(|e| e.frames),
        Some(3),
        "sent: 9 control steps"
    );
}

/// Executor whose chunks the smoother shortened and braked (its report says so) and whose
/// trajectories are one-sample holds at the start state (valid unless `jump0` moves joint 0
/// away from it); its holds report nothing.
struct ShortenedExecutor {
    last: Option<weaver_log::MotionRecord>,
    /// Added to joint 0 of every chunk's sample [rad]: non-zero, the validator refuses it.
    jump0: f64,
}

/// The report [`ShortenedExecutor`] gives for every chunk.
fn shortened_report() -> weaver_log::MotionRecord {
    weaver_log::MotionRecord {
        activation_pushed_ns: 123_000,
        kind: weaver_log::record::motion_kind::CHUNK,
        targets_used: 9,
        targets_dropped: 6,
        braked: 1,
        ..Default::default()
    }
}

/// A valid one-sample hold at `start` from `activation_ns` (the test executors' trajectory).
fn one_sample_at(start: &[f32; STATE_DIM], activation_ns: u64, out: &mut SetpointTrajectory) {
    at_rest(start, activation_ns, PERIOD_NS, 1, out);
}

impl ChunkExecutor for ShortenedExecutor {
    fn wm_actions(
        &mut self,
        _batch: &CandidateBatch,
        _candidate: usize,
        _start: &[f32; STATE_DIM],
        out: &mut [[f32; STATE_DIM]; ADAPTER_FRAMES],
    ) -> Result<(), ExecuteError> {
        *out = [[0.5; STATE_DIM]; ADAPTER_FRAMES];
        Ok(())
    }

    fn trajectory(
        &mut self,
        _batch: &CandidateBatch,
        _candidate: usize,
        start: &[f32; STATE_DIM],
        activation_ns: u64,
        out: &mut SetpointTrajectory,
    ) -> Result<usize, ExecuteError> {
        one_sample_at(start, activation_ns, out);
        out.positions[0] += self.jump0;
        self.last = Some(shortened_report());
        Ok(9)
    }

    fn last_motion(&self) -> Option<weaver_log::MotionRecord> {
        self.last
    }

    fn hold(&mut self, start: &[f32; STATE_DIM], activation_ns: u64, out: &mut SetpointTrajectory) {
        one_sample_at(start, activation_ns, out);
        self.last = None;
    }
}

/// An outbox over a [`ShortenedExecutor`] (its chunks moved by `jump0` on joint 0), with the
/// status, sink and records it publishes to.
struct ShortenedRig {
    outbox: daemon::planner::outbox::Outbox<ShortenedExecutor>,
    status: shm_types::Status,
    sink: Capture,
    records: Records,
    batch: Box<CandidateBatch>,
    start: [f32; STATE_DIM],
}

impl ShortenedRig {
    fn new(jump0: f64) -> Self {
        let mut start = [0.0f32; STATE_DIM];
        for (s, q) in start.iter_mut().zip(READY_Q) {
            *s = q as f32;
        }
        Self {
            outbox: daemon::planner::outbox::Outbox::new(
                ShortenedExecutor { last: None, jump0 },
                settings().stamp,
                settings().margin_ns,
            ),
            status: *<shm_types::Status as shm_types::wire::WireMessage>::boxed_zeroed(),
            sink: Capture {
                decisions: Vec::new(),
                send_delay_ns: 0,
            },
            records: Records::default(),
            batch: batch(1, 3, 4, 5 * SECOND),
            start,
        }
    }

    /// Publishes candidate 1 as the model's best choice; the decision that went out.
    fn publish_best(&mut self) -> &PlanDecision {
        use daemon::planner::outbox::{Answer, DecisionContext, Provenance};
        let mut cx = DecisionContext {
            now_ns: now(),
            sink: &mut self.sink,
            observer: &mut self.records,
        };
        self.outbox.publish_candidate(
            Answer {
                batch: &self.batch,
                received_ns: now(),
                chosen: 1,
                reason: DecisionReason::Best,
                start_state: Some(self.start),
                provenance: Provenance::NONE,
            },
            &mut cx,
            &mut self.status,
        );
        self.sink.decisions.last().unwrap()
    }
}

/// What the setpoint planner did to each published chunk reaches the operator live, in `Status`
/// (v5), and the decision log, record by record: shortened and braked chunks are counted, the
/// last activation push is shown; a hold counts as neither.
#[test]
fn shortened_and_braked_chunks_are_counted_in_status_and_logged() {
    use daemon::planner::outbox::DecisionContext;
    let mut rig = ShortenedRig::new(0.0);
    for k in 1..=2u64 {
        assert_eq!(rig.publish_best().reason(), Some(DecisionReason::Best));
        let status = &rig.status;
        assert_eq!((status.chunks_shortened, status.chunks_braked), (k, k));
        assert_eq!(status.last_activation_pushed_ns, 123_000);
        assert_eq!(rig.records.motions.last(), Some(&shortened_report()));
    }
    // A rejected batch's hold: no chunk to count, and its (absent) report's push shows.
    let mut cx = DecisionContext {
        now_ns: now(),
        sink: &mut rig.sink,
        observer: &mut rig.records,
    };
    rig.outbox
        .publish_rejection(&rig.batch, Some(rig.start), &mut cx, &mut rig.status);
    assert_eq!(
        (rig.status.chunks_shortened, rig.status.chunks_braked),
        (2, 2)
    );
    assert_eq!(rig.status.last_activation_pushed_ns, 0);
    let hold = rig.records.motions.last().unwrap();
    assert_eq!(hold.kind, weaver_log::record::motion_kind::HOLD);
}

/// A chunk the validator refuses is replaced by a hold before it is counted: the operator sees
/// the self-refusal, not a shortened or braked chunk the arm never got, and the log records the
/// hold that went out instead of the refused chunk's report.
#[test]
fn a_self_refused_chunk_counts_as_its_hold_not_as_the_refused_report() {
    let mut rig = ShortenedRig::new(0.5);
    let d = rig.publish_best();
    assert_eq!(d.reason(), Some(DecisionReason::FallbackComputeFault));
    assert_eq!(d.trajectory.n_samples, 1, "the hold went out");
    assert_eq!(d.trajectory.positions[0], READY_Q[0] as f32 as f64);
    let status = &rig.status;
    assert_eq!(status.decisions_self_refused, 1);
    assert_eq!((status.chunks_shortened, status.chunks_braked), (0, 0));
    assert_eq!(status.last_activation_pushed_ns, 0);
    let hold = rig.records.motions.last().unwrap();
    assert_eq!(
        *hold,
        weaver_log::MotionRecord {
            kind: weaver_log::record::motion_kind::HOLD,
            ..Default::default()
        }
    );
}
