//! Admission of a batch from the policy: every batch gets exactly one decision, an invalid one at
//! once (a hold, or candidate 0 when only its deadline has passed), a valid one queued for the
//! compute thread and answered by `deadline − margin`.

use shm_types::header::MessageKind;
use shm_types::{CandidateBatch, DecisionReason, ValidationError};

use super::cycle::Planner;
use super::intake::Accepted;
use super::outbox::{
    DecisionContext, DecisionObserver, DecisionSink, NoSetpoints, Provenance, Standing,
};
use super::pending::Pending;
use weaver_decision::executor::ChunkExecutor;

impl<E: ChunkExecutor> Planner<E> {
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
        let cx = &mut DecisionContext {
            now_ns,
            sink,
            observer,
        };
        self.status.batches_received += 1;
        // Admission first, on the caller's private copy: a refused batch (a replay, garbage)
        // must not cost a queued honest batch its place.
        if let Err(error) = self.admit(batch, origin, now_ns) {
            self.status.batches_rejected += 1;
            self.refuse(batch, error, cx);
            return Err(error);
        }
        if self.stopping {
            self.answer_stopping(batch, now_ns, Standing::Accepted, cx);
            return Ok(());
        }
        let mut slot = match self.queue.free_buffer() {
            Some(slot) => slot,
            None => {
                // Queue full: the batch received first (its observation the stalest, the longest
                // kept from its compute) is answered now with candidate 0.
                let oldest = self
                    .queue
                    .pop_stalest()
                    .expect("empty pool means a full queue");
                self.fallback(
                    &oldest.batch,
                    oldest.generation,
                    oldest.received_ns,
                    DecisionReason::FallbackDeadline,
                    cx,
                );
                oldest.batch
            }
        };
        *slot = *batch;
        self.queue.push(Pending {
            batch: slot,
            received_ns: now_ns,
            generation: self.ring.generation(),
        });
        self.cycle(cx);
        Ok(())
    }

    /// Answers a refused batch at once.
    fn refuse(
        &mut self,
        batch: &CandidateBatch,
        error: ValidationError,
        cx: &mut DecisionContext<'_>,
    ) {
        let replay = matches!(
            error,
            ValidationError::SequenceRegression { .. }
                | ValidationError::StaleStamp { .. }
                | ValidationError::StampTooOld { .. }
        );
        if self.stopping && !replay {
            // Nothing new starts moving while the daemon stops: no candidate 0 for a deadline
            // already past, no hold for a malformed batch (the error is still counted).
            self.answer_stopping(batch, cx.now_ns, Standing::Refused, cx);
            return;
        }
        match error {
            // Stamped longer ago than a frame may be old to plan from: a batch the policy sent to
            // an earlier daemon (re-sent after a restart, where no stamp order exists yet) or one
            // that sat in the buffer through a stall. Its chunk was meant for a robot state long
            // gone: answered, but nothing executed.
            ValidationError::DeadlineInPast { .. } | ValidationError::DeadlineTooClose { .. }
                if cx.now_ns.saturating_sub(batch.header.stamp_ns)
                    > self.settings.max_frame_age_ns =>
            {
                self.outbox.publish_nothing(
                    batch,
                    cx.now_ns,
                    NoSetpoints {
                        reason: DecisionReason::FallbackDeadline,
                        standing: Standing::Refused,
                    },
                    Provenance::NONE,
                    cx,
                    &mut self.status,
                )
            }
            // The commands are fine, only time ran out: execute the policy's default.
            ValidationError::DeadlineInPast { .. } | ValidationError::DeadlineTooClose { .. } => {
                self.fallback(
                    batch,
                    self.ring.generation(),
                    cx.now_ns,
                    DecisionReason::FallbackDeadline,
                    cx,
                )
            }
            // A replay, or a batch stamped too long ago, is answered, but nothing of it is
            // executed, not even a hold: the plugin keeps doing what it does and the action
            // history stays as it is.
            ValidationError::SequenceRegression { .. }
            | ValidationError::StaleStamp { .. }
            | ValidationError::StampTooOld { .. } => self.outbox.publish_nothing(
                batch,
                cx.now_ns,
                NoSetpoints {
                    reason: DecisionReason::FallbackReplayedBatch,
                    standing: Standing::Refused,
                },
                Provenance::NONE,
                cx,
                &mut self.status,
            ),
            _ => {
                let start = self.start_state(cx.now_ns);
                let executed = self
                    .outbox
                    .publish_rejection(batch, start, cx, &mut self.status);
                if let Some(execution) = executed {
                    self.ring.start_executing(self.ring.generation(), execution);
                }
            }
        }
    }

    /// Admission of a (copied) batch, in the order that keeps a replay from ever executing:
    /// header, stamp not in the future, then sequence and freshness (before any deadline rule, so
    /// an old replayed batch cannot earn a deadline fallback that moves the arm), then the
    /// content, then the deadline window. The sequence and stamp are used up by any batch with a
    /// valid header and a plausible, fresh stamp, even if its content is then refused; both are
    /// checked before either is recorded, so a stale batch with a seq far ahead cannot lock its
    /// port out (as for frames and robot states), and a replay is named by its seq first.
    fn admit(&mut self, batch: &CandidateBatch, origin: u64, now_ns: u64) -> Accepted {
        batch.header.validate(MessageKind::CandidateBatch)?;
        batch.header.validate_stamp(now_ns)?;
        self.batch_seq.check(origin, batch.header.seq)?;
        self.batch_stamp.check(batch.header.stamp_ns)?;
        self.batch_seq.accept(origin, batch.header.seq)?;
        self.batch_stamp.accept(batch.header.stamp_ns)?;
        batch.validate()?;
        batch.validate_deadline_window(now_ns, self.settings.max_deadline_ahead_ns)?;
        // Closer than the margin: nothing can be planned by `deadline − margin`. Answered like a
        // deadline just past (candidate 0 at once), and not counted as the daemon's miss.
        let min_ahead_ns = self.settings.margin_ns;
        if batch.deadline_ns - now_ns < min_ahead_ns {
            return Err(ValidationError::DeadlineTooClose {
                deadline_ns: batch.deadline_ns,
                now_ns,
                min_ahead_ns,
            });
        }
        // Stamped longer ago than a frame may be old to plan from, its deadline still ahead: a
        // batch the policy sent to an earlier daemon (re-sent after a restart, where no stamp
        // order exists yet) or one held in a buffer through a stall. Its chunks were meant for a
        // robot state long gone: answered, nothing executed, as the same batch past its deadline
        // is (`refuse`).
        let max_age_ns = self.settings.max_frame_age_ns;
        if now_ns.saturating_sub(batch.header.stamp_ns) > max_age_ns {
            return Err(ValidationError::StampTooOld {
                stamp_ns: batch.header.stamp_ns,
                now_ns,
                max_age_ns,
            });
        }
        Ok(())
    }
}
