//! Decision statistics seen from the client side (simulator, demo, stress).

use shm_types::{DecisionReason, PlanDecision};

/// Nearest-rank percentile `p` in (0, 100] of sorted `values` (0 for none).
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// `a − b` [ns] in milliseconds, exact for any two stamps of one clock (as f64 the stamps
/// themselves lose nanoseconds after about 100 days of uptime).
fn diff_ms(a: u64, b: u64) -> f64 {
    (i128::from(a) - i128::from(b)) as f64 / 1e6
}

/// One decision's timing. It is on time when the client has it by the deadline: the daemon's
/// `published_ns` is stamped before the copy, the send and the wake-up, so a delivery that is
/// slow after it would still look on time by that stamp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecisionTiming {
    /// `published − received` by the daemon [ms].
    pub latency_ms: f64,
    /// `deadline − arrival` at the client [ms]; negative = late.
    pub slack_ms: f64,
    /// `deadline − published` by the daemon's stamp [ms].
    pub published_slack_ms: f64,
}

impl DecisionTiming {
    /// From the daemon's stamps and `arrived_ns`, when the client received the decision (all
    /// on `CLOCK_MONOTONIC`, which every process on the machine shares).
    pub fn new(deadline_ns: u64, received_ns: u64, published_ns: u64, arrived_ns: u64) -> Self {
        Self {
            latency_ms: diff_ms(published_ns, received_ns).max(0.0),
            slack_ms: diff_ms(deadline_ns, arrived_ns),
            published_slack_ms: diff_ms(deadline_ns, published_ns),
        }
    }

    /// The timing of decision `d` received at `arrived_ns`.
    pub fn of(d: &PlanDecision, arrived_ns: u64) -> Self {
        Self::new(d.deadline_ns, d.received_ns, d.published_ns, arrived_ns)
    }

    /// Arrived after its deadline (an unknown slack, NaN, counts as late).
    pub fn late(&self) -> bool {
        self.slack_ms.is_nan() || self.slack_ms < 0.0
    }

    /// Published after its deadline by the daemon's own stamp.
    pub fn published_late(&self) -> bool {
        self.published_slack_ms.is_nan() || self.published_slack_ms < 0.0
    }
}

/// Counters of decisions received for the batches sent.
#[derive(Debug, Clone, Default)]
pub struct DecisionStats {
    pub batches_sent: u64,
    pub malformed_sent: u64,
    /// Malformed batches sent per kind of damage (`synth::Damage::ALL` order).
    pub malformed_by_kind: [u64; 3],
    /// Decisions for this client's batches, `unexpected` ones included.
    pub decisions: u64,
    /// Received after their deadline ([`DecisionTiming::late`]).
    pub late: u64,
    /// Published after their deadline by the daemon's stamp (a subset of `late`).
    pub late_published: u64,
    /// Invalid decisions, and decisions for batch seqs this client never sent or twice for one
    /// batch.
    pub unexpected: u64,
    /// Decisions for batches the daemon received before this client's first one: a dead
    /// predecessor's (the stream has one publisher port). Not this client's, not counted above.
    pub foreign: u64,
    pub by_reason: [u64; shm_types::limits::REASON_COUNT],
    /// Publish latency: `published_ns − received_ns`, from the daemon's receipt of the batch [ms]
    /// (the deadline counts from the batch's stamp: the slacks are measured against it).
    pub latency_ms: Vec<f64>,
    /// Slack to the deadline at the client's receipt: `deadline − arrival` [ms].
    pub slack_ms: Vec<f64>,
    /// Slack to the deadline at publication by the daemon's stamp: `deadline − published` [ms].
    pub published_slack_ms: Vec<f64>,
}

impl DecisionStats {
    /// Malformed batches sent per kind of damage, by the kind's name (the reports' JSON).
    pub fn malformed_kinds_json(&self) -> serde_json::Map<String, serde_json::Value> {
        super::synth::Damage::ALL
            .iter()
            .map(|k| {
                (
                    k.name().to_string(),
                    self.malformed_by_kind[*k as usize].into(),
                )
            })
            .collect()
    }

    /// Counts one decision for one of this client's batches.
    pub fn record(&mut self, reason: Option<DecisionReason>, t: &DecisionTiming) {
        self.decisions += 1;
        if let Some(r) = reason {
            self.by_reason[r as usize] += 1;
        }
        self.late += t.late() as u64;
        self.late_published += t.published_late() as u64;
        self.latency_ms.push(t.latency_ms);
        self.slack_ms.push(t.slack_ms);
        self.published_slack_ms.push(t.published_slack_ms);
    }

    /// Batches that got no decision.
    pub fn lost(&self) -> u64 {
        self.batches_sent
            .saturating_sub(self.decisions.saturating_sub(self.unexpected))
    }

    /// Share of decisions received by their deadline [%].
    pub fn on_time_percent(&self) -> f64 {
        if self.decisions == 0 {
            return 0.0;
        }
        100.0 * self.decisions.saturating_sub(self.late) as f64 / self.decisions as f64
    }

    /// Smallest slack at the client's receipt and by the daemon's stamp [ms] (`None`: no
    /// decision).
    pub fn min_slack_ms(&self) -> (Option<f64>, Option<f64>) {
        let min = |v: &[f64]| v.iter().copied().reduce(f64::min);
        (min(&self.slack_ms), min(&self.published_slack_ms))
    }

    /// Latency percentiles [ms]: p50, p99, p99.9, max.
    pub fn latency_percentiles(&self) -> [f64; 4] {
        let mut v = self.latency_ms.clone();
        v.sort_by(f64::total_cmp);
        [
            percentile(&v, 50.0),
            percentile(&v, 99.0),
            percentile(&v, 99.9),
            v.last().copied().unwrap_or(0.0),
        ]
    }

    /// Fallbacks by reason name (reasons other than `best`).
    pub fn fallbacks(&self) -> Vec<(&'static str, u64)> {
        DecisionReason::ALL
            .iter()
            .filter(|r| !r.is_model_choice())
            .map(|r| (r.name(), self.by_reason[*r as usize]))
            .filter(|(_, n)| *n > 0)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // The daemon stamps `published_ns` before the decision leaves it: a delivery that reaches
    // the client after the deadline is late even though the stamp is in time.
    #[test]
    fn a_decision_stamped_in_time_but_received_after_the_deadline_is_late() {
        let deadline = 5_000_000_000;
        let t = DecisionTiming::new(deadline, deadline - 40_000_000, deadline - 1, deadline + 1);
        assert!(t.late());
        assert!(!t.published_late());
        assert_eq!(t.slack_ms, -1e-6);
        let mut s = DecisionStats::default();
        s.record(Some(DecisionReason::Best), &t);
        assert_eq!((s.decisions, s.late, s.late_published), (1, 1, 0));
        assert_eq!(s.on_time_percent(), 0.0);
        let on_time = DecisionTiming::new(deadline, 0, deadline - 2, deadline);
        assert!(!on_time.late());
    }
}
