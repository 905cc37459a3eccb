//! Stopping: every batch the daemon accepted is still answered exactly once. The job in flight
//! and the queued batches get `FallbackShutdown` decisions without setpoints (nothing new starts
//! moving while the planner goes away: the plugin finishes what it runs and holds), and a batch
//! that arrives while stopping is admitted as usual and answered the same way.

use shm_types::{DaemonState, DecisionReason};

use super::cycle::Planner;
use super::outbox::{
    DecisionContext, DecisionObserver, DecisionSink, NoSetpoints, Provenance, Standing,
};
use weaver_decision::executor::ChunkExecutor;

impl<E: ChunkExecutor> Planner<E> {
    /// Stops planning: answers the job in flight (unless its fallback went out already) and every
    /// queued batch with `FallbackShutdown`, and reports `ShuttingDown` in the status. From now on
    /// [`Planner::on_batch`] answers each admitted batch the same way instead of queueing it.
    pub fn shut_down(
        &mut self,
        now_ns: u64,
        sink: &mut dyn DecisionSink,
        observer: &mut dyn DecisionObserver,
    ) {
        let cx = &mut DecisionContext {
            now_ns,
            sink,
            observer,
        };
        self.status.state = DaemonState::ShuttingDown as u32;
        self.stopping = true;
        if let Some(flight) = self.in_flight {
            if !flight.published {
                self.compute.cancel();
                // The compute thread only reads the job's batch, so reading it here is fine.
                let batch = self.compute.batch_in_flight();
                self.outbox.publish_nothing(
                    batch,
                    flight.received_ns,
                    NoSetpoints {
                        reason: DecisionReason::FallbackShutdown,
                        standing: Standing::Accepted,
                    },
                    Provenance {
                        frame_seq: flight.frame_seq,
                        staged: Some(flight.staged),
                        ..Provenance::NONE
                    },
                    cx,
                    &mut self.status,
                );
                if let Some(f) = &mut self.in_flight {
                    f.published = true;
                }
            }
        }
        while let Some(p) = self.queue.pop_next() {
            self.answer_stopping(&p.batch, p.received_ns, Standing::Accepted, cx);
            self.queue.recycle(p.batch);
        }
    }

    /// True once [`Planner::shut_down`] ran.
    pub fn is_stopping(&self) -> bool {
        self.stopping
    }

    /// A batch the stopping daemon will not plan (`standing`: whether it passed admission):
    /// answered without setpoints.
    pub(super) fn answer_stopping(
        &mut self,
        batch: &shm_types::CandidateBatch,
        received_ns: u64,
        standing: Standing,
        cx: &mut DecisionContext<'_>,
    ) {
        self.outbox.publish_nothing(
            batch,
            received_ns,
            NoSetpoints {
                reason: DecisionReason::FallbackShutdown,
                standing,
            },
            Provenance::NONE,
            cx,
            &mut self.status,
        );
    }
}
