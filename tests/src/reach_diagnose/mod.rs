//! `weaver-reach-diagnose` (this package's program): why does planning gain (or not)? In-process, no//! iceoryx2: the daemon's own [`Planner`] (context ring, staging, backend, outbox) plans each
//! decision of the reach world, the arm follows its setpoints as in the demo, and per decision
//! the diagnostic compares what the model imagined with what the adapter dynamics really do:
//!
//! * imagined end-of-chunk joints (the state of the last imagined frame, de-normalised) against
//!   the joints each candidate really reaches after 9 control steps (the reach README measured
//!   0.035 rad with the training slots, 0.090 rad with the planner's slots);
//! * how the predicted advantages rank the candidates against their true outcome (distance to
//!   the object after the chunk): Spearman rank correlation, how often the pick is the oracle's;
//! * whether the adapter's predicted first step is feasible from rest at the real 15 Hz under
//!   the Panda's hard limits and the smoother's planned ones (the `--time-scale` question).
//!
//! The imagination is re-run on the staged job with the same model, seed and settings (through
//! [`imagine_aligned`], which then also returns the imagined states); its advantages must equal
//! the planner's bit for bit, which the diagnostic checks for every decision.

pub mod effective;
pub mod ranking;
mod rig;
mod summary;

use summary::summarise;
pub use summary::{render, write_jsonl, DiagnosisSummary};

use serde::Serialize;
use shm_types::limits::{ACTION_DIM, ARM_JOINTS, MAX_CHUNK_STEPS};
use shm_types::services::monotonic_ns;
use tools::reach::demo::{ReachDemo, CONTROL_STEP_NS};
use tools::reach::episode::{Episode, EXECUTED_STEPS, STEPS_PER_FRAME};
use tools::reach::kinematics::ee_position;
use tools::reach::policy::CHUNK_STEPS;
use tools::reach::render::FRAME_LATENTS;
use weaver_limits::limits::JointLimits;

use rig::{LastSlot, Rig, Scores, Staged};

/// One decision, as the diagnostic measured it.
#[derive(Debug, Clone, Serialize)]
pub struct DecisionDiagnosis {
    pub seed: u64,
    pub decision: usize,
    /// Candidates the planner scored.
    pub candidates: usize,
    /// Executed candidate.
    pub chosen: usize,
    /// Per candidate: mean over the 7 joints of |imagined − true| at the last imagined frame
    /// (after 9 control steps) [rad].
    pub end_joint_mae_rad: Vec<f64>,
    /// Per candidate: the same at each imagined frame (after 3, 6, 9 steps) [rad].
    pub frame_joint_mae_rad: Vec<Vec<f64>>,
    /// Per candidate: the same error if the model had imagined no motion (imagined = start)
    /// [rad] — how much of the true motion the model captured.
    pub no_motion_mae_rad: Vec<f64>,
    /// Per candidate: true hand–object distance after the chunk [m].
    pub true_end_distance_m: Vec<f64>,
    /// Per candidate: the planner's advantage.
    pub advantages: Vec<f32>,
    /// Per candidate: hand–object distance of the imagined end-of-chunk joints (FK) [m].
    pub imagined_end_distance_m: Vec<f64>,
    /// Per candidate and imagined frame: predicted reward and the true one
    /// −min(1, d/0.4) of the state the adapter dynamics reach there.
    pub predicted_rewards: Vec<Vec<f32>>,
    pub true_rewards: Vec<Vec<f64>>,
    /// Spearman of −(imagined FK distance) with −(true distance): the ranking the imagined
    /// states alone would give.
    pub spearman_imagined_state: f64,
    /// Per candidate: the advantage when every candidate gets the same x₀ (candidate 0's draw
    /// for this decision's seed): the candidates' scores then differ only by their actions.
    pub advantages_shared_noise: Vec<f32>,
    /// Per candidate: the advantage under another seed (how much of the score is the draw).
    pub advantages_reseeded: Vec<f32>,
    /// Per candidate: the advantage, rewards and values with a zero action at the last imagined
    /// frame's slot instead of the planner's (training slots; see `rig::LastSlot`).
    pub advantages_last_slot_zero: Vec<f32>,
    pub rewards_last_slot_zero: Vec<Vec<f32>>,
    pub values_last_slot_zero: Vec<Vec<f32>>,
    /// The staged memory frames are R[max(0, |R| − (M − j)·t_mem)] of this trial's frames,
    /// latents and states bit for bit (doc §4.1, the reference planner's rule).
    pub memory_is_reference: bool,
    /// Per candidate: the advantage with the memory picked as in training, relative to the
    /// newest frame (|R| − 1: one frame earlier).
    pub advantages_memory_training: Vec<f32>,
    /// Per candidate: every scored frame's predicted reward and critic value `[n_h + h]`.
    pub all_rewards: Vec<Vec<f32>>,
    pub all_values: Vec<Vec<f32>>,
    /// Per candidate: imagined and true gripper closedness at the end of the chunk.
    pub end_gripper: Vec<(f64, f64)>,
    /// Predicted reward of the newest real (history) frame, candidate 0, and its true reward.
    pub history_reward: (f32, f64),
    /// Last scored candidate, per imagined frame: RMS of (imagined − noise-free true) latents,
    /// and the same for the newest real frame's latents (a model imagining no change).
    pub latent_rms: Vec<f64>,
    pub latent_rms_no_change: Vec<f64>,
    /// Spearman rank correlation of advantage with −(true distance); NaN when undefined.
    pub spearman: f64,
    /// The candidate with the smallest true end distance.
    pub oracle: usize,
    /// The re-run imagination reproduced the planner's advantages bit for bit.
    pub replay_exact: bool,
    /// Largest first-step acceleration the chosen prediction needs from rest at 15 Hz, as a
    /// multiple of the hard Panda limit (max over joints).
    pub first_step_accel_vs_hard: f64,
    /// The same for the jerk needed (6 Δq / T³ from rest, zero acceleration).
    pub first_step_jerk_vs_hard: f64,
}

/// Spearman rank correlation (average ranks on ties); NaN when either side is constant.
pub fn spearman(a: &[f64], b: &[f64]) -> f64 {
    fn ranks(x: &[f64]) -> Vec<f64> {
        let mut idx: Vec<usize> = (0..x.len()).collect();
        idx.sort_by(|&i, &j| x[i].total_cmp(&x[j]));
        let mut r = vec![0.0; x.len()];
        let mut i = 0;
        while i < idx.len() {
            let mut j = i;
            while j + 1 < idx.len() && x[idx[j + 1]] == x[idx[i]] {
                j += 1;
            }
            for k in i..=j {
                r[idx[k]] = (i + j) as f64 / 2.0;
            }
            i = j + 1;
        }
        r
    }
    let (ra, rb) = (ranks(a), ranks(b));
    let n = a.len() as f64;
    let (ma, mb) = (ra.iter().sum::<f64>() / n, rb.iter().sum::<f64>() / n);
    let cov: f64 = ra.iter().zip(&rb).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = ra.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = rb.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

fn distance_m(q_rad: &[f64; ARM_JOINTS], object_m: &[f64; 3]) -> f64 {
    let ee = ee_position(q_rad);
    (0..3)
        .map(|k| (ee[k] - object_m[k]).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn mae(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>() / a.len() as f64
}

/// Acceleration and jerk (as multiples of `limits`, max over joints) needed to move `dq` [rad]
/// from rest in one 15 Hz step: constant acceleration 2Δq/T², or constant jerk 6Δq/T³.
fn first_step_need(dq: &[f64; ARM_JOINTS], limits: &JointLimits) -> (f64, f64) {
    let t = CONTROL_STEP_NS as f64 * 1e-9;
    let mut need = (0.0f64, 0.0f64);
    for j in 0..ARM_JOINTS {
        need.0 = need
            .0
            .max(2.0 * dq[j].abs() / (t * t) / limits.ddq_max_rad_s2[j]);
        need.1 = need
            .1
            .max(6.0 * dq[j].abs() / (t * t * t) / limits.dddq_max_rad_s3[j]);
    }
    need
}

/// Compares every candidate's imagination (`scores`, `rig`'s workspace still holding the last
/// candidate's rollout) with what the adapter dynamics really do from the episode's state.
fn measure_candidates(
    rig: &mut Rig,
    ep: &Episode,
    staged: &Staged,
    scores: &Scores,
    diag: &mut DecisionDiagnosis,
    summary: &mut DiagnosisSummary,
) -> Result<(), String> {
    let (nh, h) = (rig.model.cfg.n_history, rig.sampler.horizon_frames);
    let (tf, ns) = (nh + h, rig.model.cfg.n_states);
    let (mean, std) = (&rig.state_mean, &rig.state_std);
    let b = diag.candidates;
    for c in 0..b {
        let chunk = &rig.chunks[c * MAX_CHUNK_STEPS * ACTION_DIM..][..CHUNK_STEPS * ACTION_DIM];
        let truth = rig.world.predict(ep, chunk)?;
        let mut per_frame = Vec::with_capacity(h);
        let mut imagined_end = [0.0f64; ARM_JOINTS];
        let (mut r_hat, mut r_true) = (Vec::new(), Vec::new());
        for i in 0..h {
            let s = &scores.states[(c * tf + nh + i) * ns..][..ns];
            let imagined: Vec<f64> = (0..ARM_JOINTS)
                .map(|j| s[j] as f64 * (std[j] as f64 + 1e-8) + mean[j] as f64)
                .collect();
            let k = ((i + 1) * STEPS_PER_FRAME).min(EXECUTED_STEPS) - 1;
            per_frame.push(mae(&imagined, &truth.q_rad[k]));
            imagined_end.copy_from_slice(&imagined);
            r_hat.push(scores.rewards[c * tf + nh + i]);
            r_true.push(-(distance_m(&truth.q_rad[k], &ep.object_m) / 0.4).min(1.0));
        }
        diag.imagined_end_distance_m
            .push(distance_m(&imagined_end, &ep.object_m));
        let g = scores.states[(c * tf + tf - 1) * ns + ARM_JOINTS] as f64
            * (std[ARM_JOINTS] as f64 + 1e-8)
            + mean[ARM_JOINTS] as f64;
        diag.end_gripper
            .push((g, truth.gripper[EXECUTED_STEPS - 1]));
        diag.predicted_rewards.push(r_hat);
        diag.true_rewards.push(r_true);
        let end = truth.q_rad[EXECUTED_STEPS - 1];
        diag.end_joint_mae_rad
            .push(*per_frame.last().unwrap_or(&f64::NAN));
        diag.frame_joint_mae_rad.push(per_frame);
        diag.no_motion_mae_rad.push(mae(&ep.q_rad, &end));
        diag.true_end_distance_m
            .push(distance_m(&end, &ep.object_m));
        if c + 1 == b {
            // The workspace holds this candidate's rollout under both conventions.
            let kpf = FRAME_LATENTS;
            let newest = &staged.history_latents[(nh - 1) * kpf..nh * kpf];
            let rms = |a: &[f32], b: &[f32]| {
                (a.iter()
                    .zip(b)
                    .map(|(x, y)| ((x - y) as f64).powi(2))
                    .sum::<f64>()
                    / a.len() as f64)
                    .sqrt()
            };
            let lat = rig.ws.rollout_latents();
            let off = if lat.len() >= b * tf * kpf { c * tf } else { 0 };
            for i in 0..h {
                let k = ((i + 1) * STEPS_PER_FRAME).min(EXECUTED_STEPS) - 1;
                ep.render_clean(
                    &mut rig.world,
                    &truth.q_rad[k],
                    truth.gripper[k],
                    &mut rig.clean,
                );
                let imagined = &lat[(off + nh + i) * kpf..][..kpf];
                diag.latent_rms.push(rms(imagined, &rig.clean));
                diag.latent_rms_no_change.push(rms(newest, &rig.clean));
            }
        }
        if c == diag.chosen {
            let mut dq = [0.0; ARM_JOINTS];
            for j in 0..ARM_JOINTS {
                dq[j] = truth.q_rad[0][j] - ep.q_rad[j];
            }
            let need = first_step_need(&dq, &rig.hard);
            diag.first_step_accel_vs_hard = need.0;
            diag.first_step_jerk_vs_hard = need.1;
            let planned_need = first_step_need(&dq, &rig.planned);
            if planned_need.0 <= 1.0 && planned_need.1 <= 1.0 {
                summary.first_step_feasible_planned += 1.0;
            }
            if need.0 <= 1.0 && need.1 <= 1.0 {
                summary.first_step_feasible_hard += 1.0;
            }
        }
    }
    Ok(())
}

/// One decision: plan it, re-run and measure it, execute it.
fn diagnose_decision(
    rig: &mut Rig,
    ep: &mut Episode,
    seed: u64,
    trial_id: u64,
    summary: &mut DiagnosisSummary,
) -> Result<DecisionDiagnosis, String> {
    let (d, staged) = rig.decide(ep)?;
    let b = staged.candidates;
    let nh = rig.model.cfg.n_history;
    let tf = nh + rig.sampler.horizon_frames;
    let scores = rig.score(&staged, 0, b, staged.seed, true, LastSlot::Planner)?;
    let mut diag = DecisionDiagnosis {
        seed,
        decision: ep.decisions,
        candidates: b,
        chosen: d.chosen_index as usize,
        end_joint_mae_rad: Vec::new(),
        frame_joint_mae_rad: Vec::new(),
        no_motion_mae_rad: Vec::new(),
        true_end_distance_m: Vec::new(),
        advantages: staged.advantages.clone(),
        imagined_end_distance_m: Vec::new(),
        predicted_rewards: Vec::new(),
        true_rewards: Vec::new(),
        spearman_imagined_state: f64::NAN,
        history_reward: (
            scores.rewards[nh - 1],
            -(distance_m(&ep.q_rad, &ep.object_m) / 0.4).min(1.0),
        ),
        latent_rms: Vec::new(),
        latent_rms_no_change: Vec::new(),
        all_rewards: scores.rewards.chunks(tf).map(<[f32]>::to_vec).collect(),
        all_values: scores.values.chunks(tf).map(<[f32]>::to_vec).collect(),
        end_gripper: Vec::new(),
        advantages_shared_noise: Vec::new(),
        advantages_reseeded: Vec::new(),
        advantages_last_slot_zero: Vec::new(),
        rewards_last_slot_zero: Vec::new(),
        values_last_slot_zero: Vec::new(),
        memory_is_reference: false,
        advantages_memory_training: Vec::new(),
        spearman: f64::NAN,
        oracle: 0,
        replay_exact: scores.advantages[..] == staged.advantages[..],
        first_step_accel_vs_hard: 0.0,
        first_step_jerk_vs_hard: 0.0,
    };
    measure_candidates(rig, ep, &staged, &scores, &mut diag, summary)?;
    // The same decision re-scored: every candidate with candidate 0's x₀ (one per call, same
    // seed), and all of them under another seed.
    for k in 0..b {
        let one = rig.score(&staged, k, 1, staged.seed, false, LastSlot::Planner)?;
        diag.advantages_shared_noise.push(one.advantages[0]);
    }
    diag.advantages_reseeded = rig
        .score(
            &staged,
            0,
            b,
            staged.seed ^ 0x5EED_D1A6,
            false,
            LastSlot::Planner,
        )?
        .advantages;
    let zero = rig.score(&staged, 0, b, staged.seed, false, LastSlot::Zero)?;
    diag.advantages_last_slot_zero = zero.advantages;
    diag.values_last_slot_zero = zero.values.chunks(tf).map(<[f32]>::to_vec).collect();
    diag.rewards_last_slot_zero = zero.rewards.chunks(tf).map(<[f32]>::to_vec).collect();
    let head = rig.frames.trial.len();
    let (latents, states) = rig.memory_from_trial(head);
    diag.memory_is_reference = latents == staged.memory_latents && states == staged.memory_states;
    let (memory_latents, memory_states) = rig.memory_from_trial(head - 1);
    let training_memory = Staged {
        memory_latents,
        memory_states,
        ..staged.clone()
    };
    diag.advantages_memory_training = rig
        .score(
            &training_memory,
            0,
            b,
            staged.seed,
            false,
            LastSlot::Planner,
        )?
        .advantages;
    let neg: Vec<f64> = diag.true_end_distance_m.iter().map(|x| -x).collect();
    let a64: Vec<f64> = diag.advantages.iter().map(|x| *x as f64).collect();
    diag.spearman = spearman(&a64, &neg);
    let neg_imagined: Vec<f64> = diag.imagined_end_distance_m.iter().map(|x| -x).collect();
    diag.spearman_imagined_state = spearman(&neg_imagined, &neg);
    diag.oracle =
        weaver_model::heads::argmax_first(&neg.iter().map(|x| *x as f32).collect::<Vec<_>>());
    rig.execute(ep, &d, diag.chosen, trial_id, &mut summary.tracking)?;
    Ok(diag)
}

/// Runs `episodes` episodes from `seed` with the daemon's planner in-process under `demo`'s
/// configuration (alignment, time scale) and measures every decision.
pub fn run(demo: &ReachDemo) -> Result<(DiagnosisSummary, Vec<DecisionDiagnosis>), String> {
    let mut rig = Rig::new(demo)?;
    let mut out = Vec::new();
    let mut summary = DiagnosisSummary {
        alignment: rig.sampler.alignment.name().to_string(),
        episodes: demo.episodes,
        ..Default::default()
    };
    summary.reached = each_decision(&mut rig, demo, |rig, ep, seed, trial_id| {
        out.push(diagnose_decision(rig, ep, seed, trial_id, &mut summary)?);
        Ok(())
    })?;
    summarise(&mut summary, &out);
    let discounting = effective::Discounting {
        n_history: rig.model.cfg.n_history,
        horizon: rig.sampler.horizon_frames,
        gamma: rig.model.cfg.discount,
    };
    summary.effective = effective::summarise(&out, discounting);
    Ok((summary, out))
}

/// Runs `demo`'s episodes through `rig`, calling `decide` for every decision (which must plan
/// and execute it); returns how many episodes reached the object.
fn each_decision(
    rig: &mut Rig,
    demo: &ReachDemo,
    mut decide: impl FnMut(&mut Rig, &mut Episode, u64, u64) -> Result<(), String>,
) -> Result<usize, String> {
    let mut reached = 0;
    for e in 0..demo.episodes {
        let seed = demo.seed + e as u64;
        let trial_id = e as u64 + 1;
        let mut ep = Episode::new(seed);
        rig.frames.trial.clear();
        rig.send_frame(&mut ep, trial_id)?;
        rig.send_robot_state(&ep, &[0.0; ARM_JOINTS], monotonic_ns())?;
        while !ep.done() {
            decide(rig, &mut ep, seed, trial_id)?;
        }
        if ep.outcome.is_some_and(|o| o.reached()) {
            reached += 1;
        }
        eprint!("\rreach: episode {}/{}", e + 1, demo.episodes);
    }
    eprintln!();
    Ok(reached)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `episodes` from seed 1000 with the training slots, one worker, the demo's clock; the
    /// output folder is `<tmp>/<label>-<pid>`.
    pub(crate) fn test_demo(label: &str, episodes: usize) -> ReachDemo {
        let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
        ReachDemo {
            weaverd: "weaverd".into(),
            episodes,
            seed: 1000,
            alignment: "training".into(),
            out: std::env::temp_dir().join(format!("{label}-{}", std::process::id())),
            reach_dir: root.join("../../shared/reach-world"),
            adapter: root.join("../tools/assets/weaver-action-adapter/model2_15_14.pth"),
            deadline_s: 60.0,
            threads: 1,
            time_scale: tools::reach::demo::DEFAULT_TIME_SCALE,
        }
    }
    use tools::reach::episode::CANDIDATES;
    use weaver_limits::limits::PlanningLimits;

    #[test]
    fn spearman_ranks_agreement_disagreement_and_ties() {
        assert!((spearman(&[1.0, 2.0, 3.0, 4.0], &[10.0, 20.0, 30.0, 40.0]) - 1.0).abs() < 1e-12);
        assert!((spearman(&[1.0, 2.0, 3.0, 4.0], &[4.0, 3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
        assert!(spearman(&[1.0, 1.0, 1.0, 1.0], &[1.0, 2.0, 3.0, 4.0]).is_nan());
        // Ties share the average rank: ranks (0.5, 0.5, 2, 3) against (0, 1, 2, 3).
        let r = spearman(&[1.0, 1.0, 2.0, 3.0], &[1.0, 2.0, 3.0, 4.0]);
        assert!((r - 0.9486832980505138).abs() < 1e-12, "{r}");
    }

    /// One episode through the daemon's planner: every decision's re-run reproduces the planner's
    /// advantages bit for bit, and the imagined end-of-chunk joints are far closer to the truth
    /// than "no motion" (the reach README: 0.035 rad with the training slots).
    #[test]
    fn the_diagnostic_replays_the_planner_and_measures_the_imagined_motion() {
        let demo = test_demo("reach-diagnose", 1);
        let out = demo.out.clone();
        let (s, decisions) = run(&demo).unwrap();
        let _ = std::fs::remove_dir_all(&out);
        assert!(!decisions.is_empty());
        assert_eq!(s.replay_exact, decisions.len(), "{s:?}");
        // The per-frame scores are the ones the planner ranked by.
        assert_eq!(s.effective.a_recomputed_exact, decisions.len(), "{s:?}");
        for d in &decisions {
            assert!(
                d.memory_is_reference,
                "decision {}: memory picks",
                d.decision
            );
            assert_eq!(d.candidates, CANDIDATES);
            assert_eq!(d.end_joint_mae_rad.len(), CANDIDATES);
            assert!(d.end_joint_mae_rad.iter().all(|e| e.is_finite()));
        }
        assert!(
            s.end_joint_mae_rad < 0.1 && s.end_joint_mae_rad < 0.5 * s.no_motion_mae_rad,
            "{s:?}"
        );
        // The arm followed the setpoints, which pass through the adapter's predictions.
        assert!(s.tracking.max_gap_rad < tools::reach::robot::TRACKING_TOLERANCE_RAD);
    }

    #[test]
    fn a_first_step_at_the_limits_needs_exactly_them() {
        let hard = PlanningLimits::default().hard;
        let t = CONTROL_STEP_NS as f64 * 1e-9;
        let mut dq = [0.0; ARM_JOINTS];
        // Joint 1 moves what its acceleration limit allows in one step from rest.
        dq[1] = 0.5 * hard.ddq_max_rad_s2[1] * t * t;
        let (a, j) = first_step_need(&dq, &hard);
        assert!((a - 1.0).abs() < 1e-12, "{a}");
        assert!(j > 0.0 && j < 1.0, "{j}");
    }
}
