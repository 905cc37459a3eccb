//! Staging: the next queued batch's (earliest deadline) context (memory and history frames, their states and
//! actions, the task) is copied out of the context ring into the compute job, which is then
//! dispatched; a batch without usable context is answered with candidate 0 instead.

use shm_types::limits::STATE_DIM;
use shm_types::DecisionReason;

use super::context::ContextSelection;
use super::cycle::{InFlight, Planner};
use super::outbox::{DecisionContext, StagedContext};
use super::pending::Pending;
use super::scheduler::{anytime_stop_ns, decision_seed};
use weaver_decision::alignment::ActionAlignment;
use weaver_decision::executor::ChunkExecutor;
use weaver_decision::layout::{normalise_state, MAX_HISTORY_FRAMES, MAX_MEMORY_FRAMES};

impl<E: ChunkExecutor> Planner<E> {
    /// Hands queued batches to the compute thread while it is idle.
    pub(super) fn dispatch(&mut self, cx: &mut DecisionContext<'_>) {
        while self.in_flight.is_none() {
            let Some(p) = self.queue.pop_next() else {
                return;
            };
            match self.prepare_job(&p, cx.now_ns) {
                Ok(flight) => {
                    self.compute.submit();
                    self.in_flight = Some(flight);
                }
                Err(reason) => {
                    self.fallback(&p.batch, p.generation, p.received_ns, reason, cx);
                }
            }
            self.queue.recycle(p.batch);
        }
    }

    /// Stages `p` into the idle compute job: context selection, degrade decision, normalised
    /// states, action slots, seed and stop time.
    fn prepare_job(&mut self, p: &Pending, now_ns: u64) -> Result<InFlight, DecisionReason> {
        let batch = &*p.batch;
        // Nothing is planned from a robot state that old: the caller's fallback carries no
        // setpoints ([`Planner::start_state`]).
        if self.robot_state_too_old(now_ns) {
            return Err(DecisionReason::FallbackNoContext);
        }
        let selection: ContextSelection = self
            .ring
            .select(batch.frame_seq, now_ns, self.settings.max_frame_age_ns)
            .map_err(|_| DecisionReason::FallbackNoContext)?;
        if self.task_id != Some(batch.instruction_id) {
            return Err(DecisionReason::FallbackNoTask);
        }
        let fallback_at_ns = self.fallback_at_ns(batch.deadline_ns, p.received_ns);
        let requested = (batch.n_candidates as usize).min(self.layout.max_candidates);
        let candidates = if self.settings.allow_degrade {
            self.cost
                .fit(requested, fallback_at_ns.saturating_sub(now_ns))
        } else {
            requested
        };
        let l = self.layout;
        let n = l.frame_latents();
        let (mean, std) = (&self.settings.state_mean, &self.settings.state_std);
        let normalise =
            |raw: &[f32; STATE_DIM], out: &mut [f32]| normalise_state(raw, mean, std, out);
        let mut flight = InFlight {
            frame_seq: batch.frame_seq,
            dispatched_ns: now_ns,
            candidates,
            fallback_at_ns,
            deadline_ns: batch.deadline_ns,
            received_ns: p.received_ns,
            degraded: candidates < batch.n_candidates as usize,
            published: false,
            deadline_cancel_ns: None,
            memory_seqs: [0; MAX_MEMORY_FRAMES],
            history_seqs: [0; MAX_HISTORY_FRAMES],
            generation: p.generation,
            staged: StagedContext {
                task_seq: self.task_seq,
                trial_id: self.ring.trial_id(),
            },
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
        // Anytime planning scores fewer candidates the more loaded the machine is, which is
        // degrading: without `allow_degrade` the same inputs must give the same decision, so
        // the job scores every candidate or is cancelled into the deadline fallback.
        job.stop_by_ns = if self.settings.allow_degrade {
            anytime_stop_ns(now_ns, fallback_at_ns)
        } else {
            0
        };
        Ok(flight)
    }
}
