//! The reference's effective ranking under the training slots (review-reach finding 2).
//!
//! The planner ranks by A = Σ_{i<H} γ^i·r[n_h−1+i] + γ^H·V[T−1] − V[n_h−1] (doc §6.2). The
//! reference derives that r[n_h−1] and V[n_h−1] are shared by all candidates (real frame, shared
//! action), so it ranks by A′ = A − r[n_h−1] + V[n_h−1] in effect. With the training slots each
//! candidate's own first action sits in slot n_h−1, so both differ per candidate and A ≠ A′ as
//! a ranking: V[n_h−1] ≈ Q(s_t, a₀ᶜ) is subtracted. This module measures, from the rewards and
//! values the planner's scoring produced (no model re-run), how A′ ranks the candidates next to
//! A, and the two terms on their own. It changes nothing in the planner.

use serde::Serialize;

use super::{spearman, DecisionDiagnosis};

/// Where the rewards and values of a decision sit and how they are discounted.
#[derive(Debug, Clone, Copy)]
pub struct Discounting {
    pub n_history: usize,
    pub horizon: usize,
    pub gamma: f64,
}

/// Per candidate, the rankings compared (f64, from the f32 head outputs).
#[derive(Debug, Clone, PartialEq)]
pub struct Rankings {
    /// A recomputed with the planner's own formula (`weaver_model::heads::advantage`).
    pub a: Vec<f32>,
    /// A′ = A − r[n_h−1] + V[n_h−1]: the future only, Σ_{1≤i<H} γ^i·r[n_h−1+i] + γ^H·V[T−1].
    pub a_prime: Vec<f64>,
    /// A + V[n_h−1]: the baseline dropped, the current frame's reward kept.
    pub no_baseline: Vec<f64>,
    /// V[n_h−1] alone: the critic's value of the current frame with the candidate's a₀.
    pub current_value: Vec<f64>,
}

/// The rankings of one decision from its per-candidate rewards and values `[n_h + H]`.
pub fn rankings(rewards: &[Vec<f32>], values: &[Vec<f32>], d: Discounting) -> Rankings {
    let (nh, h) = (d.n_history, d.horizon);
    let mut out = Rankings {
        a: Vec::new(),
        a_prime: Vec::new(),
        no_baseline: Vec::new(),
        current_value: Vec::new(),
    };
    for (r, v) in rewards.iter().zip(values) {
        out.a
            .push(weaver_model::heads::advantage(r, v, nh, h, d.gamma));
        let mut future = 0.0f64;
        let mut g = 1.0f64;
        for i in 0..h {
            if i > 0 {
                future += g * r[nh - 1 + i] as f64;
            }
            g *= d.gamma;
        }
        future += g * v[nh + h - 1] as f64;
        let (r0, v0) = (r[nh - 1] as f64, v[nh - 1] as f64);
        out.a_prime.push(future);
        out.no_baseline.push(future + r0);
        out.current_value.push(v0);
    }
    out
}

/// Mean and standard error over the decisions of one per-decision quantity.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct MeanSe {
    pub mean: f64,
    pub se: f64,
    /// Values it is taken over (the finite ones).
    pub n: usize,
}

impl MeanSe {
    pub fn of(xs: impl IntoIterator<Item = f64>) -> Self {
        let v: Vec<f64> = xs.into_iter().filter(|x| x.is_finite()).collect();
        let n = v.len();
        let m = n.max(1) as f64;
        let mean = v.iter().sum::<f64>() / m;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (m - 1.0).max(1.0);
        Self {
            mean,
            se: (var / m).sqrt(),
            n,
        }
    }
}

/// One ranking over a run: Spearman with −(true end distance) and the true end distance of its
/// pick (the first of the largest, as the planner picks).
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct RankingQuality {
    pub spearman: MeanSe,
    pub picked_distance_m: MeanSe,
}

/// A and A′ (and the two terms that separate them) over a run.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct EffectiveSummary {
    /// Decisions whose recomputed A equals the planner's advantages bit for bit (all of them,
    /// or the per-frame scores are not the ones the planner ranked by).
    pub a_recomputed_exact: usize,
    pub decisions: usize,
    pub a: RankingQuality,
    pub a_prime: RankingQuality,
    pub no_baseline: RankingQuality,
    pub current_value: RankingQuality,
    /// Per decision Spearman(A′) − Spearman(A), and picked distance under A′ − under A [m]
    /// (paired over the same decisions).
    pub spearman_gain: MeanSe,
    pub distance_gain_m: MeanSe,
    /// Decisions where A′ picks another candidate than A.
    pub picks_differ: usize,
}

fn argmax_first(xs: &[f64]) -> usize {
    let mut best = 0;
    for (i, x) in xs.iter().enumerate() {
        if *x > xs[best] {
            best = i;
        }
    }
    best
}

/// The rankings of every measured decision against its true end distances.
pub fn summarise(out: &[DecisionDiagnosis], d: Discounting) -> EffectiveSummary {
    let mut s = EffectiveSummary {
        decisions: out.len(),
        ..Default::default()
    };
    // Per decision: (Spearman, picked distance) for A, A′, no baseline, V[n_h−1].
    let mut per: [Vec<(f64, f64)>; 4] = Default::default();
    for dd in out {
        let r = rankings(&dd.all_rewards, &dd.all_values, d);
        if r.a[..] == dd.advantages[..] {
            s.a_recomputed_exact += 1;
        }
        let neg: Vec<f64> = dd.true_end_distance_m.iter().map(|x| -x).collect();
        let a64: Vec<f64> = r.a.iter().map(|x| *x as f64).collect();
        let picks = [
            weaver_model::heads::argmax_first(&r.a),
            argmax_first(&r.a_prime),
            argmax_first(&r.no_baseline),
            argmax_first(&r.current_value),
        ];
        if picks[1] != picks[0] {
            s.picks_differ += 1;
        }
        for (k, ranking) in [&a64, &r.a_prime, &r.no_baseline, &r.current_value]
            .into_iter()
            .enumerate()
        {
            per[k].push((spearman(ranking, &neg), dd.true_end_distance_m[picks[k]]));
        }
    }
    let quality = |v: &[(f64, f64)]| RankingQuality {
        spearman: MeanSe::of(v.iter().map(|x| x.0)),
        picked_distance_m: MeanSe::of(v.iter().map(|x| x.1)),
    };
    s.a = quality(&per[0]);
    s.a_prime = quality(&per[1]);
    s.no_baseline = quality(&per[2]);
    s.current_value = quality(&per[3]);
    s.spearman_gain = MeanSe::of(per[1].iter().zip(&per[0]).map(|(p, a)| p.0 - a.0));
    s.distance_gain_m = MeanSe::of(per[1].iter().zip(&per[0]).map(|(p, a)| p.1 - a.1));
    s
}

/// The comparison as text (appended to the diagnostic's summary).
pub fn render(s: &EffectiveSummary) -> String {
    let q = |name: &str, r: &RankingQuality| {
        format!(
            "  {name}: Spearman {:.3} (SE {:.3}, n {}), picked true end distance {:.4} m (SE {:.4})\n",
            r.spearman.mean, r.spearman.se, r.spearman.n, r.picked_distance_m.mean, r.picked_distance_m.se
        )
    };
    format!(
        "effective ranking (review-reach 2; A recomputed from the per-frame scores bit-exact in {} of {}):\n{}{}{}{}  \
         A′ − A paired: Spearman {:+.3} (SE {:.3}), picked distance {:+.4} m (SE {:.4}); picks differ in {} of {}",
        s.a_recomputed_exact,
        s.decisions,
        q("A  = planner (Σγ^i r[n_h−1+i] + γ^H V[T−1] − V[n_h−1])", &s.a),
        q("A′ = A − r[n_h−1] + V[n_h−1] (reference's effective)", &s.a_prime),
        q("A + V[n_h−1] (baseline dropped, r[n_h−1] kept)", &s.no_baseline),
        q("V[n_h−1] alone (critic of the current frame with a₀ᶜ)", &s.current_value),
        s.spearman_gain.mean,
        s.spearman_gain.se,
        s.distance_gain_m.mean,
        s.distance_gain_m.se,
        s.picks_differ,
        s.decisions,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The review's sharp case: two candidates with equal imagined futures, V[n_h−1] = −5 and −9
    /// (and r[n_h−1] −0.3 and −0.8). A picks the candidate whose current value is lower (by
    /// 4.0 − 0.5); A′ ties them.
    #[test]
    fn the_effective_ranking_ignores_the_current_frames_reward_and_value() {
        let d = Discounting {
            n_history: 2,
            horizon: 3,
            gamma: 0.5,
        };
        // Frames 0, 1 (history; slot 1 = n_h − 1), 2, 3, 4 (imagined).
        let rewards = vec![
            vec![9.0, -0.3, -0.2, -0.1, 7.0],
            vec![9.0, -0.8, -0.2, -0.1, 7.0],
        ];
        let values = vec![
            vec![3.0, -5.0, 1.0, 1.0, -2.0],
            vec![3.0, -9.0, 1.0, 1.0, -2.0],
        ];
        let r = rankings(&rewards, &values, d);
        // A = r1 + γ r2 + γ² r3 + γ³ V4 − V1.
        let a0 = -0.3 + 0.5 * -0.2 + 0.25 * -0.1 + 0.125 * -2.0 + 5.0;
        assert!((r.a[0] as f64 - a0).abs() < 1e-6, "{r:?}");
        assert!((r.a[1] - r.a[0] - 3.5).abs() < 1e-6, "{r:?}");
        assert_eq!(r.a_prime[0], r.a_prime[1]);
        assert!((r.a_prime[0] - (0.5 * -0.2 + 0.25 * -0.1 + 0.125 * -2.0)).abs() < 1e-6);
        for c in 0..2 {
            let a_minus = r.a[c] as f64 - rewards[c][1] as f64 + values[c][1] as f64;
            assert!((a_minus - r.a_prime[c]).abs() < 1e-6);
        }
        assert_eq!(r.current_value, vec![-5.0, -9.0]);
        assert_eq!(argmax_first(&r.a_prime), 0, "ties go to the first");
        assert_eq!(weaver_model::heads::argmax_first(&r.a), 1);
    }

    #[test]
    fn mean_and_standard_error_skip_undefined_values() {
        let m = MeanSe::of([1.0, f64::NAN, 3.0]);
        assert_eq!((m.mean, m.n), (2.0, 2));
        assert!((m.se - 1.0).abs() < 1e-12);
    }
}
