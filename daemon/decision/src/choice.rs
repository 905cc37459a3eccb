//! The choice rule: which scored candidate a decision executes, and why.

use shm_types::DecisionReason;

/// The model's choice `best` among the scored candidates' `advantages` `[n]`, or candidate 0
/// when the advantage threshold is not beaten. Scores that are not all finite never produce
/// `best`: the argmax over a NaN is meaningless.
pub fn choose(
    advantages: &[f32],
    best: usize,
    degraded: bool,
    threshold: Option<f32>,
) -> (usize, DecisionReason) {
    let n = advantages.len();
    if n == 0 || best >= n || advantages.iter().any(|a| !a.is_finite()) {
        return (0, DecisionReason::FallbackNonFinite);
    }
    if let Some(threshold) = threshold {
        if advantages[best] - advantages[0] <= threshold {
            return (0, DecisionReason::FallbackLowAdvantage);
        }
    }
    (
        best,
        if degraded {
            DecisionReason::BestDegraded
        } else {
            DecisionReason::Best
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn without_a_threshold_the_best_candidate_is_chosen() {
        assert_eq!(
            choose(&[0.1, 0.5, 0.2], 1, false, None),
            (1, DecisionReason::Best)
        );
        assert_eq!(
            choose(&[0.1, 0.5], 1, true, None),
            (1, DecisionReason::BestDegraded)
        );
    }

    #[test]
    fn a_best_that_does_not_beat_candidate_zero_by_the_threshold_falls_back_to_zero() {
        let r = [0.40, 0.45, 0.1];
        assert_eq!(
            choose(&r, 1, false, Some(0.1)),
            (0, DecisionReason::FallbackLowAdvantage)
        );
        assert_eq!(choose(&r, 1, false, Some(0.01)), (1, DecisionReason::Best));
        // Candidate 0 itself best: margin 0 never beats a non-negative threshold.
        assert_eq!(
            choose(&[0.9, 0.1], 0, false, Some(0.0)),
            (0, DecisionReason::FallbackLowAdvantage)
        );
    }
}
