//! The I/O side of the plugin for one received decision: copy it out of the sender's memory,
//! check the message, its sequence and the whole trajectory's shape
//! ([`weaver_limits::safety::validate_shape`]), then hand it to the loop. Runs on the I/O thread (or
//! inline in [`super::PluginCore`]); never on the real-time thread.

use std::sync::atomic::Ordering;

use shm_types::header::{MessageKind, SequenceTracker};
use shm_types::limits::{MAX_SETPOINT_SAMPLES, SETPOINT_CHANNELS};
use shm_types::PlanDecision;

use super::exchange::ExchangeWriter;
use super::shared::{counter, Shared};
use super::PluginConfig;
use weaver_limits::safety::{validate_shape, RefusalReason, TrajectoryRefusal};

/// Sequence bookkeeping and the exchange's writer side.
pub(crate) struct Intake {
    writer: ExchangeWriter,
    sequence: SequenceTracker,
    last_accepted_ns: u64,
    /// The publisher port of the last decision whose sequence was tracked (`None` before).
    publisher: Option<u128>,
}

impl Intake {
    pub(crate) fn new(shared: &Shared) -> Self {
        Self {
            writer: shared.exchange.writer(),
            sequence: SequenceTracker::default(),
            last_accepted_ns: 0,
            publisher: None,
        }
    }

    /// Processes one decision received at `now_ns` from publisher port `publisher`: forwards its
    /// trajectory to the loop, or
    /// refuses it whole (counted per reason; the loop keeps doing what it does). A valid decision
    /// without setpoints (`n_samples == 0`) is accepted and forwards nothing: no refusal, the loop
    /// keeps doing what it does.
    pub(crate) fn deliver(
        &mut self,
        shared: &Shared,
        config: &PluginConfig,
        d: &PlanDecision,
        publisher: u128,
        now_ns: u64,
    ) -> Result<(), TrajectoryRefusal> {
        shared.bump(counter::RECEIVED);
        // Copy first, validate the copy: a sender rewriting its sample meanwhile cannot bypass a
        // check. The count is clamped before it sizes the copy.
        // SAFETY: this is the exchange's only writer.
        let slot = unsafe { shared.exchange.writer_slot(&self.writer) };
        let header = d.header;
        let src = &d.trajectory;
        let n_samples = src.n_samples;
        let n = (n_samples as usize).min(MAX_SETPOINT_SAMPLES) * SETPOINT_CHANNELS;
        slot.decision_seq = header.seq;
        slot.trajectory.activation_ns = src.activation_ns;
        slot.trajectory.period_ns = src.period_ns;
        slot.trajectory.n_samples = n_samples;
        slot.trajectory._pad0 = 0;
        slot.trajectory.positions[..n].copy_from_slice(&src.positions[..n]);
        slot.trajectory.velocities[..n].copy_from_slice(&src.velocities[..n]);

        let seq = header.seq;
        let refuse = |reason: TrajectoryRefusal| {
            shared.bump(counter::REJECTED);
            shared.refuse(reason.reason, seq);
            Err(reason)
        };
        if header.validate(MessageKind::PlanDecision).is_err() {
            return refuse(TrajectoryRefusal::new(RefusalReason::InvalidMessage));
        }
        // A daemon restarted (`systemctl restart`) numbers from 1 again on a new publisher port
        // (the service takes one publisher: the old one is gone): its sequence starts afresh.
        // Its decisions were refused as stale for the stale timeout after the old daemon's last.
        if self.publisher != Some(publisher) {
            self.publisher = Some(publisher);
            self.sequence.reset();
        }
        // The same port numbering from 1 again: accept a regression only from a daemon gone
        // stale.
        if self.sequence.check(seq).is_err()
            && now_ns.saturating_sub(self.last_accepted_ns) > config.stale_timeout_ns
        {
            self.sequence.reset();
        }
        if self.sequence.check(seq).is_err() {
            return refuse(TrajectoryRefusal::new(RefusalReason::StaleSequence));
        }
        if n_samples == 0 {
            // Deliberately no setpoints (a replayed batch's `fallback_replayed_batch`, a fallback
            // before any robot state): nothing to execute, so the loop keeps what it executes or
            // will activate. Not a refusal: counting it would overwrite
            // `last_refused_decision_seq`, the daemon's signal to re-plan from the measured state
            // when the trajectory it chains onto was refused. `active_decision_seq` stays the
            // executed trajectory's. The message itself is valid and in sequence: it advances
            // the sequence and shows the daemon alive.
            self.accept(shared, seq, now_ns);
            shared.bump(counter::NO_SETPOINTS);
            return Ok(());
        }
        if let Err(r) = validate_shape(&slot.trajectory, &config.trajectory) {
            return refuse(r);
        }
        self.accept(shared, seq, now_ns);
        if shared.exchange.publish(&mut self.writer) {
            // The one forwarded before was never taken by the loop: replaced like a pending one.
            shared.bump(counter::SUPERSEDED);
        }
        shared.bump(counter::FORWARDED);
        Ok(())
    }

    /// Records decision `seq`, received at `now_ns`, as accepted (in sequence, daemon alive).
    fn accept(&mut self, shared: &Shared, seq: u64, now_ns: u64) {
        let _ = self.sequence.accept(seq);
        self.last_accepted_ns = now_ns;
        shared.last_decision_ns.store(now_ns, Ordering::Relaxed);
    }
}
