//! Decision statistics seen from the client side (simulator, demo, stress).

use shm_types::DecisionReason;

/// Nearest-rank percentile `p` in (0, 100] of sorted `values` (0 for none).
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Counters of decisions received for the batches sent.
#[derive(Debug, Clone, Default)]
pub struct DecisionStats {
    pub batches_sent: u64,
    pub malformed_sent: u64,
    pub decisions: u64,
    /// Published after their deadline.
    pub late: u64,
    /// Decisions for batch seqs never sent, or twice for one batch.
    pub unexpected: u64,
    pub by_reason: [u64; shm_types::limits::REASON_COUNT],
    /// Publish latency: `published_ns − received_ns`, from the daemon's receipt of the batch [ms]
    /// (the deadline counts from the batch's stamp: `slack_ms` is measured against it).
    pub latency_ms: Vec<f64>,
    /// Slack to the deadline at publication: `deadline − published` [ms].
    pub slack_ms: Vec<f64>,
}

impl DecisionStats {
    /// Batches that got no decision.
    pub fn lost(&self) -> u64 {
        self.batches_sent
            .saturating_sub(self.decisions.saturating_sub(self.unexpected))
    }

    /// Share of decisions published by their deadline [%].
    pub fn on_time_percent(&self) -> f64 {
        if self.decisions == 0 {
            return 0.0;
        }
        100.0 * (self.decisions - self.late) as f64 / self.decisions as f64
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
