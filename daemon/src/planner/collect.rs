//! Result collection: a finished compute job becomes its decision (the model's choice, or
//! candidate 0 when the model failed), or a late record when its deadline fallback went out.

use shm_types::DecisionReason;

use super::backend::BackendError;
use super::cycle::Planner;
use super::handoff::Poll;
use super::outbox::{Answer, DecisionContext, Provenance};
use weaver_decision::choice::choose;
use weaver_decision::executor::ChunkExecutor;

impl<E: ChunkExecutor> Planner<E> {
    /// Publishes (or records as late) the decision of the job in flight once it is done, and
    /// frees the compute slot.
    pub(super) fn collect_result(&mut self, cx: &mut DecisionContext<'_>) {
        let Some(flight) = self.in_flight else { return };
        if !self.result_waiting() {
            return;
        }
        let now_ns = cx.now_ns;
        // Done, and the decision is built now: a robot state that went too old while the job
        // computed is not planned from (no setpoints, counted), as at dispatch.
        let robot_too_old = !flight.published && self.robot_state_too_old(now_ns);
        if robot_too_old {
            self.count_robot_state_too_old(now_ns);
        }
        let (outcome, result) = match self.compute.poll() {
            Poll::Done(outcome, result) => (outcome.clone(), result),
            _ => return,
        };
        // Collected after the fallback instant with the fallback not yet out: the I/O thread
        // woke late, which the reserve learns as the deadline path would have.
        if !flight.published {
            let due_ns = self.flight_fallback_at_ns(&flight);
            if now_ns > due_ns {
                self.outbox.reserve.observe_wake(now_ns - due_ns);
            }
        }
        let job = self.compute.job().expect("the job is readable once done");
        let answer = Answer {
            batch: &job.batch,
            received_ns: flight.received_ns,
            chosen: 0,
            reason: DecisionReason::FallbackDeadline,
            start_state: (!robot_too_old).then_some(job.start_state),
            provenance: Provenance {
                computed: Some((job, result)),
                frame_seq: flight.frame_seq,
                memory_frame_seqs: &flight.memory_seqs[..self.layout.memory_frames],
                history_frame_seqs: &flight.history_seqs[..self.layout.history_frames],
                staged: Some(flight.staged),
            },
        };
        if outcome == Err(BackendError::Cancelled) {
            // Not even the first group finished by the cancel at its deadline (or, unanswered, by
            // now): what the machine delivers now is slower than the estimate, so raise it before
            // the next fit. Every deadline cancel answers the batch first, so this must not
            // depend on `published`, or a sustained overload is never learned.
            let unanswered = (!flight.published).then_some(now_ns);
            if let Some(until_ns) = flight.deadline_cancel_ns.or(unanswered) {
                self.cost.observe_unfinished(
                    flight.candidates,
                    until_ns.saturating_sub(flight.dispatched_ns),
                );
            }
        }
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
                let scored = &result.advantages[..result.candidates.min(result.advantages.len())];
                let (chosen, reason) = choose(
                    scored,
                    result.best,
                    degraded,
                    self.settings.advantage_threshold,
                );
                let mut answer = Answer {
                    chosen,
                    reason,
                    ..answer
                };
                // Non-finite scores are not published (a decision never carries NaN advantages).
                if reason == DecisionReason::FallbackNonFinite {
                    answer.provenance.computed = None;
                }
                // Answered as the batch would have been had it been dispatched now: nothing of
                // the model's choice is executed or enters the action history.
                if robot_too_old {
                    answer.reason = DecisionReason::FallbackNoContext;
                    answer.chosen = 0;
                    answer.provenance.computed = None;
                }
                if flight.published {
                    self.status.late_results += 1;
                    self.outbox.record_late(answer, cx.observer);
                } else {
                    executed = self.outbox.publish_candidate(answer, cx, &mut self.status);
                }
            }
            Err(error) if !flight.published => {
                let reason = match error {
                    BackendError::Cancelled => DecisionReason::FallbackDeadline,
                    BackendError::Model(_) => DecisionReason::FallbackModelError,
                    BackendError::Panicked(_) => DecisionReason::FallbackComputeFault,
                };
                let mut answer = Answer { reason, ..answer };
                answer.provenance.computed = None;
                executed = self.outbox.publish_candidate(answer, cx, &mut self.status);
            }
            Err(_) => {}
        }
        if let Some(execution) = executed {
            self.ring.start_executing(flight.generation, execution);
        }
        self.compute.release();
        self.in_flight = None;
    }
}
