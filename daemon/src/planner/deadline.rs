//! Deadline policy: every batch is answered by `deadline − margin` whatever the compute does.
//! The job in flight gets its candidate-0 fallback at that time (its result, if it still comes,
//! is recorded as late), a queued batch that can no longer be served is answered early, and the
//! I/O thread sleeps until the next of these instants.

use shm_types::DecisionReason;

use super::cycle::Planner;
use super::outbox::{Answer, DecisionContext, Provenance};
use super::scheduler::fallback_time_ns;
use weaver_decision::executor::ChunkExecutor;

impl<E: ChunkExecutor> Planner<E> {
    /// Nanoseconds until the planner must act again (`u64::MAX` when idle).
    pub fn next_wake_ns(&self, now_ns: u64) -> u64 {
        let mut at = u64::MAX;
        if let Some(f) = &self.in_flight {
            if !f.published {
                at = at.min(self.flight_fallback_at_ns(f));
            }
        }
        let one = self.queue_step_ns();
        let busy = self.in_flight.is_some();
        for (i, p) in self.queue.iter().enumerate() {
            let fallback_at = self.fallback_at_ns(p.batch.deadline_ns, p.received_ns);
            at = at.min(fallback_at);
            if i > 0 || busy {
                // The instant [`Planner::expire_pending`] finds it hopeless (it could no longer
                // start in time behind the ones ahead of it, even with the compute free now):
                // the fallbacks of batches that share one instant then go out one at a time
                // before it, instead of all together at it and past the deadline. Just after
                // the instant, as the rule is strict.
                let hopeless_at = fallback_at.saturating_sub((i as u64 + 1).saturating_mul(one));
                at = at.min(hopeless_at.saturating_add(1));
            }
        }
        at.saturating_sub(now_ns)
    }

    /// What each queued batch ahead of another takes of the time before their fallbacks [ns]:
    /// its compute at one candidate if it is served, its publication if it is answered instead
    /// (the I/O thread sends one at a time), whichever is longer. Spaced by the compute alone,
    /// a model cheaper per candidate than a publication had a burst sharing one deadline all
    /// found hopeless in one cycle, its fallbacks sent back to back, the job in flight's after
    /// them and past the deadline.
    fn queue_step_ns(&self) -> u64 {
        (self.cost.predict_ns(1) as u64).max(self.outbox.reserve.publish_part_ns())
    }

    /// When a batch due at `deadline_ns` and received at `received_ns` is answered whatever the
    /// compute does: the configured margin and the measured publication reserve before its
    /// deadline (the reserve's wake part bounded by the batch's budget,
    /// [`PublishReserve::for_slack_ns`](super::scheduler::PublishReserve::for_slack_ns)).
    pub fn fallback_at_ns(&self, deadline_ns: u64, received_ns: u64) -> u64 {
        let margin_ns = self.settings.margin_ns;
        let slack_ns = deadline_ns.saturating_sub(received_ns.saturating_add(margin_ns));
        fallback_time_ns(
            deadline_ns,
            margin_ns,
            self.outbox.reserve.for_slack_ns(slack_ns),
        )
    }

    /// When the job in flight is answered whatever the compute does: the instant planned at its
    /// dispatch, or earlier if the reserve has grown since (publications that got slower while it
    /// computed would otherwise make its own fallback miss the deadline).
    pub(super) fn flight_fallback_at_ns(&self, f: &super::cycle::InFlight) -> u64 {
        f.fallback_at_ns
            .min(self.fallback_at_ns(f.deadline_ns, f.received_ns))
    }

    /// Publishes the fallback of the job in flight once its time has come (and cancels it).
    pub(super) fn enforce_deadline(&mut self, cx: &mut DecisionContext<'_>) {
        let Some(flight) = self.in_flight else { return };
        let due_ns = self.flight_fallback_at_ns(&flight);
        if flight.published || cx.now_ns < due_ns {
            return;
        }
        // Woken late (a loaded machine): the next fallbacks are planned that much earlier.
        self.outbox.reserve.observe_wake(cx.now_ns - due_ns);
        self.compute.cancel();
        let start = self.start_state(cx.now_ns);
        // The compute thread only reads the job's batch, so reading it here is fine.
        let batch = self.compute.batch_in_flight();
        let answer = Answer {
            provenance: Provenance {
                frame_seq: flight.frame_seq,
                staged: Some(flight.staged),
                ..Provenance::NONE
            },
            ..Answer::candidate_zero(
                batch,
                flight.received_ns,
                DecisionReason::FallbackDeadline,
                start,
            )
        };
        if let Some(execution) = self.outbox.publish_candidate(answer, cx, &mut self.status) {
            self.ring.start_executing(flight.generation, execution);
        }
        if let Some(f) = &mut self.in_flight {
            f.published = true;
            f.deadline_cancel_ns = Some(cx.now_ns);
        }
    }

    /// Answers the queued batches that cannot be served in time.
    pub(super) fn expire_pending(&mut self, cx: &mut DecisionContext<'_>) {
        // A queued batch that cannot even start in time (behind the job in flight and the ones
        // ahead of it, one queue step each) is answered now rather than at its deadline:
        // otherwise the fallbacks of a burst, which share one deadline, would all fall due in the
        // same instant and queue up behind each other past it.
        let now_ns = cx.now_ns;
        let one = self.queue_step_ns();
        let mut free_at = match &self.in_flight {
            Some(f) if !f.published => (f.dispatched_ns
                + self.cost.predict_ns(f.candidates) as u64)
                .min(self.flight_fallback_at_ns(f))
                .max(now_ns),
            _ => now_ns,
        };
        let mut i = 0;
        while i < self.queue.len() {
            let p = self.queue.get(i).expect("index in range");
            let fallback_at = self.fallback_at_ns(p.batch.deadline_ns, p.received_ns);
            let hopeless = i > 0 || self.in_flight.is_some();
            if now_ns >= fallback_at || (hopeless && free_at + one > fallback_at) {
                let p = self.queue.remove(i);
                self.fallback(
                    &p.batch,
                    p.generation,
                    p.received_ns,
                    DecisionReason::FallbackDeadline,
                    cx,
                );
                self.queue.recycle(p.batch);
            } else {
                free_at += one;
                i += 1;
            }
        }
    }
}
