//! Does the planner's ranking of the candidates carry information about their true outcome?
//! The reach demo's paired success difference needs ~1 500 episodes to resolve; per decision the
//! signal is much stronger: the Spearman correlation of the advantages with −(true hand–object
//! distance after the chunk) has SD √(1/3) ≈ 0.58 under a random ranking of 4 candidates, so its
//! mean over a few hundred decisions separates a ranking that helps from one that does not.
//! Equal advantages (every pick candidate 0), a ranking anti-correlated with the outcome, or a
//! zeroed task embedding all look like planning to every other test (they replay exactly).

use serde::Serialize;
use shm_types::limits::{ACTION_DIM, MAX_CHUNK_STEPS};
use tools::reach::demo::ReachDemo;
use tools::reach::episode::EXECUTED_STEPS;
use tools::reach::policy::CHUNK_STEPS;

use super::rig::Rig;
use super::{distance_m, each_decision, spearman};

/// How the planner ranked the candidates against their true outcome.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RankingSummary {
    pub episodes: usize,
    pub reached: usize,
    pub decisions: usize,
    /// Decisions whose advantages or true distances were all equal (Spearman undefined).
    pub undefined: usize,
    /// Mean over the other decisions of Spearman(advantage, −true end distance).
    pub spearman_mean: f64,
    /// Its standard error over those decisions.
    pub spearman_se: f64,
    /// Mean true end distance [m] of the pick, of candidate 0 (the base policy's), of the best.
    pub picked_distance_m: f64,
    pub base_distance_m: f64,
    pub oracle_distance_m: f64,
}

/// Plans and executes `demo`'s episodes with the daemon's planner in-process and measures, per
/// decision, the candidates' true end distances (the adapter dynamics from the episode's state).
pub fn ranking(demo: &ReachDemo) -> Result<RankingSummary, String> {
    let mut rig = Rig::new(demo)?;
    let mut summary = RankingSummary {
        episodes: demo.episodes,
        ..Default::default()
    };
    let mut rhos = Vec::new();
    let (mut picked, mut base, mut oracle) = (0.0, 0.0, 0.0);
    let mut tracking = Default::default();
    summary.reached = each_decision(&mut rig, demo, |rig, ep, _seed, trial_id| {
        let (d, staged) = rig.decide(ep)?;
        let mut distances = Vec::with_capacity(staged.candidates);
        for c in 0..staged.candidates {
            let chunk = &rig.chunks[c * MAX_CHUNK_STEPS * ACTION_DIM..][..CHUNK_STEPS * ACTION_DIM];
            let truth = rig.world.predict(ep, chunk)?;
            distances.push(distance_m(&truth.q_rad[EXECUTED_STEPS - 1], &ep.object_m));
        }
        let chosen = d.chosen_index as usize;
        picked += distances[chosen];
        base += distances[0];
        oracle += distances.iter().copied().fold(f64::INFINITY, f64::min);
        let neg: Vec<f64> = distances.iter().map(|x| -x).collect();
        let advantages: Vec<f64> = staged.advantages.iter().map(|a| *a as f64).collect();
        let rho = spearman(&advantages, &neg);
        if rho.is_finite() {
            rhos.push(rho);
        } else {
            summary.undefined += 1;
        }
        summary.decisions += 1;
        Rig::execute(rig, ep, &d, chosen, trial_id, &mut tracking)
    })?;
    let n = summary.decisions.max(1) as f64;
    (
        summary.picked_distance_m,
        summary.base_distance_m,
        summary.oracle_distance_m,
    ) = (picked / n, base / n, oracle / n);
    let m = rhos.len().max(1) as f64;
    summary.spearman_mean = rhos.iter().sum::<f64>() / m;
    let var = rhos
        .iter()
        .map(|r| (r - summary.spearman_mean).powi(2))
        .sum::<f64>()
        / (m - 1.0).max(1.0);
    summary.spearman_se = (var / m).sqrt();
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 30 episodes from seed 1000 with the training slots (the README's recommended setting):
    /// the advantages rank the candidates better than chance, and the picks end nearer the
    /// object than the base policy's candidate 0. Deterministic (fixed seeds, seeded noise), so
    /// a pass or a failure is a property of the build, not of the machine.
    #[test]
    fn the_planner_ranks_the_reach_candidates_better_than_chance() {
        let demo = super::super::tests::test_demo("reach-ranking", 30);
        let out = demo.out.clone();
        let s = ranking(&demo).unwrap();
        let _ = std::fs::remove_dir_all(&out);
        println!("{s:?}");
        assert!(s.decisions >= 100, "{s:?}");
        assert!(
            s.undefined * 10 < s.decisions,
            "advantages carry no ranking: {s:?}"
        );
        // A random ranking: mean 0, SE ≈ 0.58/√n.
        assert!(
            s.spearman_mean > 2.0 * s.spearman_se && s.spearman_mean > 0.05,
            "{s:?}"
        );
        assert!(s.picked_distance_m < s.base_distance_m, "{s:?}");
    }
}
