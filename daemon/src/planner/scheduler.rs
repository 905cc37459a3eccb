//! Deadline bookkeeping: when each batch must be answered, and how many candidates fit.

/// Measured compute cost, used to degrade (fewer candidates) before a deadline would be missed.
#[derive(Debug, Clone, Copy)]
pub struct CostModel {
    /// Fixed cost per decision (prefix, heads) [ns], estimated.
    fixed_ns: f64,
    /// Cost per candidate [ns], estimated.
    per_candidate_ns: f64,
    observations: u32,
}

impl Default for CostModel {
    fn default() -> Self {
        Self::new()
    }
}

impl CostModel {
    /// No observations yet: everything is assumed to fit (the first decision measures).
    pub fn new() -> Self {
        Self {
            fixed_ns: 0.0,
            per_candidate_ns: 0.0,
            observations: 0,
        }
    }

    /// Records one finished decision of `candidates` candidates that took `elapsed_ns`.
    ///
    /// The estimate is split 1/4 fixed, 3/4 per candidate and follows rises at once but falls
    /// slowly, so a single fast run does not talk the planner into a miss.
    pub fn observe(&mut self, candidates: usize, elapsed_ns: u64) {
        let candidates = candidates.max(1) as f64;
        let elapsed = elapsed_ns as f64;
        let fixed = 0.25 * elapsed;
        let per = 0.75 * elapsed / candidates;
        if self.observations == 0 {
            self.fixed_ns = fixed;
            self.per_candidate_ns = per;
        } else {
            let follow = |old: f64, new: f64| {
                if new > old {
                    new
                } else {
                    0.8 * old + 0.2 * new
                }
            };
            self.fixed_ns = follow(self.fixed_ns, fixed);
            self.per_candidate_ns = follow(self.per_candidate_ns, per);
        }
        self.observations = self.observations.saturating_add(1);
    }

    /// Records a decision of `candidates` that was still unfinished after `elapsed_ns` (cancelled
    /// at the deadline). Its real cost is unknown but larger: counted as 1.5 × `elapsed_ns`, so
    /// the estimate rises at once and the next [`fit`](Self::fit) asks for fewer candidates.
    /// Without this, a machine that became slower (CPU hogs) after a fast warm-up kept being
    /// predicted fast, and every decision was cancelled.
    pub fn observe_unfinished(&mut self, candidates: usize, elapsed_ns: u64) {
        self.observe(candidates, elapsed_ns.saturating_add(elapsed_ns / 2));
    }

    /// Predicted cost of `candidates` [ns] (0 before any observation).
    pub fn predict_ns(&self, candidates: usize) -> f64 {
        self.fixed_ns + self.per_candidate_ns * candidates as f64
    }

    /// The most candidates (≤ `requested`, ≥ 1) predicted to finish within `available_ns`.
    pub fn fit(&self, requested: usize, available_ns: u64) -> usize {
        if self.observations == 0 || self.predict_ns(requested) <= available_ns as f64 {
            return requested;
        }
        let room = available_ns as f64 - self.fixed_ns;
        if room <= 0.0 || self.per_candidate_ns <= 0.0 {
            return 1;
        }
        ((room / self.per_candidate_ns).floor() as usize).clamp(1, requested)
    }
}

/// How far past the instant the I/O thread means to publish a decision it really goes out, so
/// the fallback instant can be moved that much earlier. Two parts, each × [`PublishReserve::SAFETY`]
/// and each at most [`PublishReserve::MAX_NS`]:
/// - the time to build and send a decision (the smoother with its retries, the self-check, the
///   copy into shared memory: a few ms on a busy 2-core machine, more than the default 5 ms
///   margin). It rises at once to a new worst and decays by 2 % per decision that executes a
///   candidate (only those take the fallback's path), so one slow answer moves the next
///   fallbacks earlier and a quiet machine gets its budget back gradually;
/// - how late the I/O thread woke for a deadline (preempted by a loaded machine). It is observed
///   only when a deadline is acted on late, which a reserve that answers every batch at once
///   never lets happen again, so it decays with time instead: it halves every
///   [`PublishReserve::WAKE_HALF_LIFE_NS`], whatever the planner does.
///
/// A batch's own budget bounds the wake part ([`PublishReserve::for_slack_ns`]): one stall must
/// not make every batch hopeless.
#[derive(Debug, Clone, Copy, Default)]
pub struct PublishReserve {
    publish_ns: f64,
    wake_ns: f64,
    /// The clock the wake part has been decayed to [ns].
    wake_decayed_to_ns: u64,
}

impl PublishReserve {
    /// Headroom over the worst observed: the next one may be somewhat worse.
    pub const SAFETY: f64 = 1.5;
    /// Upper bound of each part and of the reserve [ns]: one pathological stall (a page fault
    /// storm, a debugger, a SIGSTOP) must not leave a part that takes hundreds of decisions or
    /// minutes to come down.
    pub const MAX_NS: u64 = 50_000_000;
    /// Half-life of the wake part [ns]. A load that makes wake-ups late keeps it up: every late
    /// fallback raises it again, and it stays above the last lateness for 0.58 half-lives
    /// (1.5 × 2^(−t/h) ≥ 1: 2.9 s). One stall costs the tight batches little (see
    /// [`PublishReserve::for_slack_ns`]) and the long ones 50 ms, under 1 ms after 30 s.
    pub const WAKE_HALF_LIFE_NS: u64 = 5_000_000_000;

    fn follow(old: f64, observed_ns: u64) -> f64 {
        let new = (observed_ns as f64 * Self::SAFETY).min(Self::MAX_NS as f64);
        if new > old {
            new
        } else {
            0.98 * old + 0.02 * new
        }
    }

    /// One decision that executes a candidate (what a fallback does: the executor's trajectory,
    /// the self-check, the send) took `elapsed_ns` from the start of its publication to its send.
    pub fn observe_publish(&mut self, elapsed_ns: u64) {
        self.publish_ns = Self::follow(self.publish_ns, elapsed_ns);
    }

    /// One decision that executes nothing (a replay answered without setpoints, a malformed
    /// batch answered with a hold) took `elapsed_ns`. It may only raise the publication part: a
    /// slow send is slow for every answer, but a fast cheap one says nothing about the executor,
    /// and any peer can have as many of those as it likes (100 took a 12 ms part to 1.6 ms).
    pub fn observe_cheap_publish(&mut self, elapsed_ns: u64) {
        let new = (elapsed_ns as f64 * Self::SAFETY).min(Self::MAX_NS as f64);
        self.publish_ns = self.publish_ns.max(new);
    }

    /// The I/O thread acted on a fallback `late_ns` after its planned instant. Only raises the
    /// wake part: on time is no evidence that the machine stopped preempting it (time lowers it,
    /// [`Self::decay_to`]), and a peer's tight batches cannot talk it down.
    pub fn observe_wake(&mut self, late_ns: u64) {
        let new = (late_ns as f64 * Self::SAFETY).min(Self::MAX_NS as f64);
        self.wake_ns = self.wake_ns.max(new);
    }

    /// Decays the wake part to `now_ns` (a clock that went backwards decays nothing).
    pub fn decay_to(&mut self, now_ns: u64) {
        if now_ns <= self.wake_decayed_to_ns {
            return;
        }
        let elapsed = (now_ns - self.wake_decayed_to_ns) as f64;
        self.wake_decayed_to_ns = now_ns;
        self.wake_ns *= (-elapsed / Self::WAKE_HALF_LIFE_NS as f64).exp2();
    }

    /// The publication part now [ns] (`Status::reserve_publish_ns`).
    pub fn publish_part_ns(&self) -> u64 {
        self.publish_ns as u64
    }

    /// The wake part, as last decayed [ns] (`Status::reserve_wake_ns`).
    pub fn wake_part_ns(&self) -> u64 {
        self.wake_ns as u64
    }

    /// What to subtract from `deadline − margin` [ns], for a batch with a long budget.
    pub fn reserve_ns(&self) -> u64 {
        ((self.publish_ns + self.wake_ns) as u64).min(Self::MAX_NS)
    }

    /// What to subtract from `deadline − margin` [ns] for a batch whose budget leaves `slack_ns`
    /// after the margin (`deadline − received − margin`). The wake part takes at most half of
    /// what the publication part leaves: a late wake-up matters only to a fallback the I/O thread
    /// sleeps for, and one that made the fallback instant precede the receipt would answer every
    /// batch at once, without planning, and without ever acting on a deadline again to learn
    /// that the machine recovered. So a batch whose budget is longer than the margin plus the
    /// publication estimate is always planned, for at least half that excess. The publication
    /// part is not bounded so: if it leaves nothing, answering at once is what gets the answer
    /// out in time, and every such answer measures it again (and lowers it if it was an outlier).
    pub fn for_slack_ns(&self, slack_ns: u64) -> u64 {
        let room = (slack_ns as f64 - self.publish_ns).max(0.0);
        ((self.publish_ns + self.wake_ns.min(room / 2.0)) as u64).min(Self::MAX_NS)
    }
}

/// Anytime planning: when the compute thread should stop starting candidate groups, so that its
/// result reaches the I/O thread before `fallback_at_ns`: 5 % of the budget (at least 2 ms)
/// earlier, the slack for handing the result over and waking the I/O thread on a busy machine.
pub fn anytime_stop_ns(now_ns: u64, fallback_at_ns: u64) -> u64 {
    let budget = fallback_at_ns.saturating_sub(now_ns);
    let slack = (budget / 20).max(2_000_000);
    fallback_at_ns.saturating_sub(slack).max(1)
}

/// When the I/O thread must publish, whatever the compute state: `deadline − margin − reserve`
/// (the configured margin plus the measured [`PublishReserve`]).
pub fn fallback_time_ns(deadline_ns: u64, margin_ns: u64, reserve_ns: u64) -> u64 {
    deadline_ns.saturating_sub(margin_ns.saturating_add(reserve_ns))
}

/// Per-decision noise seed from the configured base seed and the batch sequence number
/// (SplitMix64 finaliser: consecutive batches get unrelated seeds).
pub fn decision_seed(base_seed: u64, batch_seq: u64) -> u64 {
    let mut z = base_seed ^ batch_seq.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn everything_fits_before_the_first_measurement() {
        assert_eq!(CostModel::new().fit(8, 1), 8);
    }

    #[test]
    fn degrades_to_what_the_measured_cost_allows() {
        let mut cost = CostModel::new();
        cost.observe(8, 80_000_000); // 80 ms for 8: fixed 20 ms, 7.5 ms per candidate
        assert_eq!(cost.fit(8, 100_000_000), 8);
        assert_eq!(cost.fit(8, 50_000_000), 4); // (50 − 20) / 7.5 = 4
        assert_eq!(cost.fit(8, 1_000_000), 1);
    }

    #[test]
    fn cost_rises_at_once_and_falls_slowly() {
        let mut cost = CostModel::new();
        cost.observe(4, 40_000_000);
        cost.observe(4, 80_000_000);
        assert_eq!(cost.predict_ns(4), 80_000_000.0);
        cost.observe(4, 40_000_000);
        assert!(cost.predict_ns(4) > 70_000_000.0);
    }

    #[test]
    fn a_cancelled_decision_raises_the_estimate_and_the_next_fit_degrades() {
        let mut cost = CostModel::new();
        cost.observe(8, 80_000_000); // warm-up on an idle machine: 80 ms for 8
        assert_eq!(cost.fit(8, 100_000_000), 8);
        // Under load the same 8 were still running when cancelled after 100 ms.
        cost.observe_unfinished(8, 100_000_000);
        assert_eq!(cost.predict_ns(8), 150_000_000.0);
        assert!(cost.fit(8, 100_000_000) < 8);
    }

    #[test]
    fn the_anytime_stop_leaves_slack_before_the_fallback_time() {
        // 200 ms budget: 10 ms slack; 20 ms budget: the 2 ms floor.
        assert_eq!(anytime_stop_ns(0, 200_000_000), 190_000_000);
        assert_eq!(anytime_stop_ns(100, 20_000_100), 18_000_100);
        assert_eq!(anytime_stop_ns(5, 1_000_000), 1);
    }

    #[test]
    fn the_publish_reserve_rises_at_once_decays_slowly_and_is_bounded() {
        let mut r = PublishReserve::default();
        assert_eq!(r.reserve_ns(), 0);
        r.observe_publish(4_000_000);
        assert_eq!(r.reserve_ns(), 6_000_000, "4 ms publish × 1.5");
        r.observe_wake(2_000_000);
        assert_eq!(r.reserve_ns(), 9_000_000, "plus 2 ms late wake × 1.5");
        // Fast publications bring it down only gradually.
        r.observe_publish(0);
        assert!(r.reserve_ns() > 8_800_000 && r.reserve_ns() < 9_000_000);
        for _ in 0..200 {
            r.observe_publish(0);
        }
        assert!(r.reserve_ns() < 4_000_000, "{}", r.reserve_ns());
        r.observe_wake(10_000_000_000);
        assert_eq!(r.reserve_ns(), PublishReserve::MAX_NS);
    }

    #[test]
    fn the_wake_reserve_halves_with_time_and_leaves_a_tight_budget_half_its_room() {
        const MAX: u64 = PublishReserve::MAX_NS;
        let mut r = PublishReserve::default();
        r.observe_publish(2_000_000); // 3 ms
        r.decay_to(1_000);
        r.observe_wake(40_000_000); // 60 ms, capped
        assert_eq!(r.reserve_ns(), MAX);
        // A 50 ms budget with a 1 ms margin: the wake part gets (49 − 3) / 2 ms at most.
        assert_eq!(r.for_slack_ns(49_000_000), 26_000_000);
        // Nothing left after the publication part: that part alone.
        assert_eq!(r.for_slack_ns(2_000_000), 3_000_000);
        assert_eq!(r.for_slack_ns(5_000_000_000), MAX);
        // Acting on time is no evidence: only time brings the wake part down.
        r.observe_wake(0);
        assert_eq!(r.reserve_ns(), MAX);
        r.decay_to(1_000 + PublishReserve::WAKE_HALF_LIFE_NS);
        assert_eq!(r.reserve_ns(), 28_000_000, "3 ms + 50 ms / 2");
        r.decay_to(1_000);
        assert_eq!(
            r.reserve_ns(),
            28_000_000,
            "a clock going backwards decays nothing"
        );
    }

    #[test]
    fn a_long_stall_leaves_each_part_at_its_cap_not_above() {
        let mut r = PublishReserve::default();
        r.observe_publish(10_000_000_000); // a 10 s stall in one publication
        assert_eq!(r.reserve_ns(), PublishReserve::MAX_NS);
        for _ in 0..25 {
            r.observe_publish(0);
        }
        // From the cap, not from 15 s: 50 ms × 0.98^25 ≈ 30 ms.
        assert!(r.reserve_ns() < 31_000_000, "{}", r.reserve_ns());
    }

    #[test]
    fn a_cheap_answer_raises_the_publication_part_but_never_lowers_it() {
        let mut r = PublishReserve::default();
        r.observe_publish(8_000_000);
        for _ in 0..100 {
            r.observe_cheap_publish(0);
        }
        assert_eq!(r.reserve_ns(), 12_000_000);
        r.observe_cheap_publish(10_000_000);
        assert_eq!(
            r.reserve_ns(),
            15_000_000,
            "a slow send is slow for every answer"
        );
        r.observe_publish(0);
        assert!(r.reserve_ns() < 15_000_000);
    }

    #[test]
    fn seeds_differ_per_batch_and_repeat_per_input() {
        assert_eq!(decision_seed(1, 2), decision_seed(1, 2));
        assert_ne!(decision_seed(1, 2), decision_seed(1, 3));
        assert_ne!(decision_seed(1, 2), decision_seed(2, 2));
        assert_eq!(fallback_time_ns(100, 30, 0), 70);
        assert_eq!(fallback_time_ns(100, 30, 20), 50);
        assert_eq!(fallback_time_ns(10, 30, 5), 0);
    }
}
