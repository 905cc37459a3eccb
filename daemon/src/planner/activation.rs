//! When a decision's trajectory activates, relative to the instant its build began.
//!
//! The trajectory is planned for its activation before it is built and sent, so the lead must be
//! chosen from what publications cost so far: a decision that reaches the plugin's loop after its
//! activation is refused `LATE` (the loop never joins a motion mid-way), the arm holds and the
//! daemon re-plans. A fixed 2 ms lead was shorter than a publication under load (a few ms on a
//! busy 2-core machine), so on-time decisions were refused. Every ms of lead beyond what is needed
//! delays what the decision executes, so the lead follows the measured cost instead of a worst case.

use super::log_limit::LogLimit;

/// One tick of the plugin's 1 kHz loop [ns]: a trajectory handed to the loop is taken at its next
/// tick, which must not be past the activation.
pub const LOOP_TICK_NS: u64 = 1_000_000;

/// The lead when publications are fast [ns] (weaverd's setting).
pub const MIN_LEAD_NS: u64 = 2_000_000;

/// The longest lead [ns]. Below one 15 Hz policy step (66.7 ms), so a trajectory normally
/// activates before the next decision arrives: the plugin keeps one pending trajectory, and a
/// newer one replacing it at a later instant joins what the loop commands then, not the pending
/// one the daemon chained it onto. Far below the plugin's `max_activation_lead_ns` (2 s), and the
/// publication reserve's own bound: a publication slower than that is pathological, and its
/// decision is counted as [`ActivationLead::late`].
pub const MAX_LEAD_NS: u64 = 50_000_000;

/// The activation lead and the decisions whose publication used it up.
#[derive(Debug, Clone, Copy)]
pub struct ActivationLead {
    min_lead_ns: u64,
    late: u64,
    /// The last trajectory published left the loop at least one tick before its activation.
    last_in_time: bool,
    /// Lines about late activations (I/O thread).
    logged: LogLimit,
}

impl ActivationLead {
    /// `min_lead_ns`: the lead however fast publications are (`DecisionStamp`).
    pub fn new(min_lead_ns: u64) -> Self {
        Self {
            min_lead_ns,
            late: 0,
            last_in_time: false,
            logged: LogLimit::default(),
        }
    }

    /// From the start of a decision's build to its trajectory's activation [ns]: the publication
    /// reserve (the measured build-and-send cost and how late this machine wakes its threads,
    /// which the plugin's I/O thread on the same machine suffers alike; each with its safety
    /// factor) plus one loop tick, within [`MIN_LEAD_NS`]..=[`MAX_LEAD_NS`] (the configured
    /// minimum wins over the bound).
    pub fn lead_ns(&self, reserve_ns: u64) -> u64 {
        reserve_ns
            .saturating_add(LOOP_TICK_NS)
            .min(MAX_LEAD_NS)
            .max(self.min_lead_ns)
    }

    /// The activation of a decision whose build began at `began_ns`.
    pub fn activation_ns(&self, began_ns: u64, reserve_ns: u64) -> u64 {
        began_ns.saturating_add(self.lead_ns(reserve_ns))
    }

    /// A trajectory activating at `activation_ns` was published at `published_ns`: counted (and
    /// logged, at most once a second) when it left the loop less than one tick before its
    /// activation, where the plugin is likely to refuse it `LATE`.
    pub fn on_published(&mut self, decision_seq: u64, published_ns: u64, activation_ns: u64) {
        self.last_in_time = published_ns.saturating_add(LOOP_TICK_NS) <= activation_ns;
        if self.last_in_time {
            return;
        }
        self.late += 1;
        if self.logged.due(published_ns) {
            tracing::warn!(
                decision_seq,
                ahead_ms = (activation_ns as f64 - published_ns as f64) / 1e6,
                total = self.late,
                "decision published less than one loop tick before its trajectory's activation: \
                 the plugin may refuse it as late (the next lead covers this publication's cost)"
            );
        }
    }

    /// Decisions published less than one loop tick before their trajectory's activation.
    pub fn late(&self) -> u64 {
        self.late
    }

    /// Whether the last trajectory published reached the loop in time (so it is pending there
    /// until its activation).
    pub fn last_in_time(&self) -> bool {
        self.last_in_time
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn the_lead_covers_the_reserve_and_one_tick_within_its_bounds() {
        let lead = ActivationLead::new(MIN_LEAD_NS);
        assert_eq!(lead.lead_ns(0), 2 * MS, "fast publications: the minimum");
        assert_eq!(
            lead.lead_ns(6 * MS),
            7 * MS,
            "a 4 ms publication × 1.5, plus a tick"
        );
        assert_eq!(lead.lead_ns(u64::MAX), MAX_LEAD_NS);
        assert_eq!(ActivationLead::new(80 * MS).lead_ns(0), 80 * MS);
        assert_eq!(lead.activation_ns(u64::MAX - 1, 0), u64::MAX);
    }

    #[test]
    fn a_publication_within_one_tick_of_its_activation_is_counted() {
        let mut lead = ActivationLead::new(MIN_LEAD_NS);
        lead.on_published(1, 10 * MS, 11 * MS);
        assert_eq!(lead.late(), 0, "exactly one tick ahead");
        lead.on_published(2, 10 * MS + 1, 11 * MS);
        lead.on_published(3, 12 * MS, 11 * MS);
        assert_eq!(lead.late(), 2);
    }
}
