//! `weaver-reach-diagnose` (this package's program): why does planning gain (or not)? In-process, no
//! iceoryx2: the daemon's own [`Planner`] (context ring, staging, backend, outbox) plans each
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

use core::sync::atomic::AtomicBool;
use std::path::Path;
use std::time::Duration;

use daemon::config::DaemonConfig;
use daemon::planner::backend::PlanJob;
use daemon::planner::cycle::Planner;

use crate::LastDecision;
use daemon::planner::handoff::ComputeHandle;
use daemon::planner::outbox::{DecisionInfo, DecisionObserver};
use serde::Serialize;
use shm_types::limits::{ACTION_DIM, ARM_JOINTS, MAX_CHUNK_STEPS, STATE_DIM};
use shm_types::services::monotonic_ns;
use shm_types::wire::WireMessage;
use shm_types::{CandidateBatch, LatentFrame, RobotState, TaskEmbedding};
use weaver_decision::alignment::{imagine_aligned, AlignedScores, AlignedScratch};
use weaver_decision::executor::AdapterExecutor;
use weaver_decision::layout::ADAPTER_FRAMES;
use weaver_limits::limits::PlanningLimits;
use weaver_model::{GroupControl, PlanInputs, PlanSettings, Workspace};

use tools::reach::closed_loop::{fill_batch, fill_frame, fill_robot_state, INSTRUCTION_ID};
use tools::reach::demo::{daemon_config, load_task, ReachDemo, CONTROL_STEP_NS};
use tools::reach::episode::{Episode, ReachWorld, CANDIDATES, EXECUTED_STEPS, STEPS_PER_FRAME};
use tools::reach::kinematics::ee_position;
use tools::reach::policy::CHUNK_STEPS;
use tools::reach::render::FRAME_LATENTS;
use tools::reach::robot::{execute_decision, TrackingStats};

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

/// Summary over a run.
#[derive(Debug, Clone, Default, Serialize)]
pub struct DiagnosisSummary {
    pub alignment: String,
    pub episodes: usize,
    pub reached: usize,
    pub decisions: usize,
    pub replay_exact: usize,
    /// Mean over decisions and candidates of the end-of-chunk joint MAE [rad].
    pub end_joint_mae_rad: f64,
    /// Same, per imagined frame.
    pub frame_joint_mae_rad: Vec<f64>,
    /// Same, for the chosen candidate only.
    pub chosen_end_joint_mae_rad: f64,
    /// Same if the model imagined no motion.
    pub no_motion_mae_rad: f64,
    /// Mean Spearman over decisions where it is defined.
    pub spearman_mean: f64,
    /// Mean Spearman of the ranking by the imagined end joints' FK distance.
    pub spearman_imagined_state_mean: f64,
    /// Mean |predicted − true| reward over the imagined frames.
    pub reward_mae: f64,
    /// Spearman over candidates of the predicted reward of the last imagined frame with the
    /// true one, mean over decisions.
    pub spearman_end_reward_mean: f64,
    /// Mean |predicted − true| reward of the newest real frame (candidate 0).
    pub history_reward_mae: f64,
    /// Mean latent RMS per imagined frame (imagined vs noise-free truth) and of the newest real
    /// frame vs the truth (no change); the frame noise alone is 0.05.
    pub latent_rms: Vec<f64>,
    pub latent_rms_no_change: Vec<f64>,
    /// Fraction of decisions whose pick is the oracle's (chance: 1/4).
    pub pick_is_oracle: f64,
    /// Mean true end distance [m]: of the pick, of candidate 0, of the oracle.
    pub picked_distance_m: f64,
    pub base_distance_m: f64,
    pub oracle_distance_m: f64,
    /// Fraction of decisions whose chosen first step is feasible from rest at 15 Hz under the
    /// hard limits (acceleration and jerk), and under the smoother's planned limits.
    pub first_step_feasible_hard: f64,
    pub first_step_feasible_planned: f64,
    /// The arm against the adapter's predictions.
    pub tracking: TrackingStats,
}

/// The staged job and result of the last computed decision (copied out of the observer).
struct Staged {
    memory_latents: Vec<f32>,
    memory_states: Vec<f32>,
    history_latents: Vec<f32>,
    history_states: Vec<f32>,
    history_actions: Vec<f32>,
    task: Vec<f32>,
    seed: u64,
    candidates: usize,
    denoise_steps: usize,
    advantages: Vec<f32>,
    wm_actions: Vec<[[f32; STATE_DIM]; ADAPTER_FRAMES]>,
}

#[derive(Default)]
struct Observer {
    staged: Option<Staged>,
}

impl DecisionObserver for Observer {
    fn on_decision(&mut self, info: &DecisionInfo<'_>) {
        self.staged = info.computed.map(|(job, result): (&PlanJob, _)| Staged {
            memory_latents: job.memory_latents.clone(),
            memory_states: job.memory_states.clone(),
            history_latents: job.history_latents.clone(),
            history_states: job.history_states.clone(),
            history_actions: job.history_actions.clone(),
            task: job.task.clone(),
            seed: job.seed,
            candidates: result.candidates,
            denoise_steps: job.denoise_steps,
            advantages: result.advantages[..result.candidates].to_vec(),
            wm_actions: result.wm_actions[..result.candidates].to_vec(),
        });
    }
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
fn first_step_need(
    dq: &[f64; ARM_JOINTS],
    limits: &weaver_limits::limits::JointLimits,
) -> (f64, f64) {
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

/// Runs `episodes` episodes from `seed` with the daemon's planner in-process under `demo`'s
/// configuration (alignment, time scale) and measures every decision.
pub fn run(demo: &ReachDemo) -> Result<(DiagnosisSummary, Vec<DecisionDiagnosis>), String> {
    std::fs::create_dir_all(&demo.out).map_err(|e| format!("{}: {e}", demo.out.display()))?;
    let config_path = demo.out.join("weaverd-reach-diagnose.toml");
    std::fs::write(&config_path, daemon_config(demo, &demo.out.join("mcap")))
        .map_err(|e| format!("{}: {e}", config_path.display()))?;
    let config = DaemonConfig::from_file(&config_path).map_err(|e| e.to_string())?;
    let mut loaded = daemon::app::load(config.clone()).map_err(|e| e.to_string())?;
    let settings = loaded.planner_settings();
    let layout = loaded.layout;
    let model = loaded.model.clone();
    daemon::app::warm_up(&mut *loaded.backend, &layout).map_err(|e| e.to_string())?;
    let compute = ComputeHandle::spawn(loaded.backend, PlanJob::new(&layout), || Box::new(|| {}))
        .map_err(|e| e.to_string())?;
    let alignment = loaded.sampler.alignment;
    let (mean, std) = (loaded.state_mean, loaded.state_std);
    let mut planner: Planner<AdapterExecutor> =
        Planner::new(layout, settings, compute, loaded.executor, monotonic_ns());
    let task = load_task(&demo.reach_dir.join("model/task.safetensors"))?;
    let mut t = TaskEmbedding::boxed_zeroed();
    tools::sim::synth::fill_task(
        &mut t,
        1,
        INSTRUCTION_ID,
        "reach",
        task.len(),
        monotonic_ns(),
    );
    t.embedding[..task.len()].copy_from_slice(&task);
    planner.on_task(&t).map_err(|e| format!("task: {e:?}"))?;

    let mut world = ReachWorld::load(
        &demo.adapter,
        &demo.reach_dir.join("model/norm_stats_relabel.json"),
        &demo.reach_dir.join("texture.safetensors"),
    )?;
    let control_step_ns = config.adapter.control_step_ns;
    let (nh, h, ns) = (
        layout.history_frames,
        layout.horizon_frames,
        model.cfg.n_states,
    );
    let tf = nh + h;
    let mut ws = Workspace::new(&model, CANDIDATES, h);
    let mut scratch = AlignedScratch::new(&model, CANDIDATES, h);
    let (mut rewards, mut values, mut adv) = (
        vec![0.0f32; CANDIDATES * tf],
        vec![0.0f32; CANDIDATES * tf],
        vec![0.0f32; CANDIDATES],
    );
    let mut states = vec![0.0f32; CANDIDATES * tf * ns];
    let mut cand_actions = vec![0.0f32; CANDIDATES * h * STATE_DIM];
    let hard = PlanningLimits::default().hard;
    let planned = PlanningLimits {
        velocity_scale: PlanningLimits::default().velocity_scale * config.adapter.limit_scale,
        acceleration_scale: PlanningLimits::default().acceleration_scale
            * config.adapter.limit_scale,
        jerk_scale: PlanningLimits::default().jerk_scale * config.adapter.limit_scale,
        ..PlanningLimits::default()
    }
    .planned()
    .ok_or("planned limits")?;

    let mut sink = LastDecision::new();
    let mut obs = Observer::default();
    let mut frame = LatentFrame::boxed_zeroed();
    let mut robot = RobotState::boxed_zeroed();
    let mut batch = CandidateBatch::boxed_zeroed();
    let mut latents = vec![0.0f32; FRAME_LATENTS];
    let mut clean = vec![0.0f32; FRAME_LATENTS];
    let mut chunks = vec![0.0f32; CANDIDATES * MAX_CHUNK_STEPS * ACTION_DIM];
    let (mut frame_seq, mut batch_seq, mut robot_seq) = (0u64, 0u64, 0u64);
    let mut out = Vec::new();
    let mut summary = DiagnosisSummary {
        alignment: alignment.name().to_string(),
        episodes: demo.episodes,
        ..Default::default()
    };
    for e in 0..demo.episodes {
        let seed = demo.seed + e as u64;
        let trial_id = e as u64 + 1;
        let mut ep = Episode::new(seed);
        ep.render(&mut world, &mut latents);
        frame_seq += 1;
        fill_frame(
            &mut frame,
            &ep,
            trial_id,
            frame_seq,
            monotonic_ns(),
            &latents,
        );
        planner
            .on_frame(&frame, 1, monotonic_ns())
            .map_err(|e| format!("frame: {e:?}"))?;
        robot_seq += 1;
        fill_robot_state(
            &mut robot,
            &ep,
            &[0.0; ARM_JOINTS],
            robot_seq,
            monotonic_ns(),
        );
        planner
            .on_robot_state(&robot)
            .map_err(|e| format!("robot state: {e:?}"))?;
        while !ep.done() {
            ep.candidates(MAX_CHUNK_STEPS, &mut chunks);
            batch_seq += 1;
            let now = monotonic_ns();
            fill_batch(
                &mut batch,
                &chunks,
                batch_seq,
                frame_seq,
                now,
                now + 60_000_000_000,
            );
            let before = sink.published;
            obs.staged = None;
            planner
                .on_batch(&batch, 1, now, &mut sink, &mut obs)
                .map_err(|e| format!("batch: {e:?}"))?;
            while sink.published == before {
                std::thread::sleep(Duration::from_millis(1));
                planner.pump(monotonic_ns(), &mut sink, &mut obs);
            }
            let d = sink.last.clone();
            let staged = obs.staged.take().ok_or_else(|| {
                format!(
                    "decision {} was not computed: {:?}",
                    d.batch_seq,
                    d.reason()
                )
            })?;
            let b = staged.candidates;
            // Re-run the imagination on the staged job, keeping the imagined states.
            for c in 0..b {
                for f in 0..h {
                    cand_actions[(c * h + f) * STATE_DIM..][..STATE_DIM]
                        .copy_from_slice(&staged.wm_actions[c][f]);
                }
            }
            let inputs = PlanInputs {
                memory_latents: &staged.memory_latents,
                memory_states: &staged.memory_states,
                history_latents: &staged.history_latents,
                history_states: &staged.history_states,
                history_actions: &staged.history_actions,
                task: &staged.task,
                candidate_actions: &cand_actions[..b * h * STATE_DIM],
            };
            let fed = |c: usize, f: usize| {
                let mut a = [0.0f32; STATE_DIM];
                a.copy_from_slice(alignment.fed_action(
                    &staged.history_actions,
                    &staged.wm_actions[c],
                    nh,
                    f,
                ));
                a
            };
            let ps = PlanSettings {
                batch: b,
                horizon_frames: h,
                denoise_steps: staged.denoise_steps,
                stagger_width: loaded.sampler.stagger_width,
                schedule: loaded.sampler.schedule,
                use_kv_cache: true,
                threads: loaded.sampler.threads,
            };
            imagine_aligned(
                alignment,
                &model,
                &mut ws,
                &mut scratch,
                &inputs,
                &fed,
                staged.seed,
                &ps,
                b,
                &AtomicBool::new(false),
                AlignedScores {
                    rewards: &mut rewards[..b * tf],
                    values: &mut values[..b * tf],
                    advantages: &mut adv[..b],
                    states: Some(&mut states[..b * tf * ns]),
                },
                &mut |_| GroupControl::Continue,
            )
            .map_err(|e| e.to_string())?;
            let replay_exact = adv[..b] == staged.advantages[..];
            // The truth per candidate: the adapter dynamics from the episode's state.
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
                    rewards[nh - 1],
                    -(distance_m(&ep.q_rad, &ep.object_m) / 0.4).min(1.0),
                ),
                latent_rms: Vec::new(),
                latent_rms_no_change: Vec::new(),
                all_rewards: (0..b)
                    .map(|c| rewards[c * tf..(c + 1) * tf].to_vec())
                    .collect(),
                all_values: (0..b)
                    .map(|c| values[c * tf..(c + 1) * tf].to_vec())
                    .collect(),
                end_gripper: Vec::new(),
                advantages_shared_noise: Vec::new(),
                advantages_reseeded: Vec::new(),
                spearman: f64::NAN,
                oracle: 0,
                replay_exact,
                first_step_accel_vs_hard: 0.0,
                first_step_jerk_vs_hard: 0.0,
            };
            for c in 0..b {
                let chunk = &chunks[c * MAX_CHUNK_STEPS * ACTION_DIM..][..CHUNK_STEPS * ACTION_DIM];
                let truth = world.predict(&ep, chunk)?;
                let mut per_frame = Vec::with_capacity(h);
                let mut imagined_end = [0.0f64; ARM_JOINTS];
                let (mut r_hat, mut r_true) = (Vec::new(), Vec::new());
                for i in 0..h {
                    let s = &states[(c * tf + nh + i) * ns..][..ns];
                    let imagined: Vec<f64> = (0..ARM_JOINTS)
                        .map(|j| s[j] as f64 * (std[j] as f64 + 1e-8) + mean[j] as f64)
                        .collect();
                    let k = ((i + 1) * STEPS_PER_FRAME).min(EXECUTED_STEPS) - 1;
                    per_frame.push(mae(&imagined, &truth.q_rad[k]));
                    imagined_end.copy_from_slice(&imagined);
                    r_hat.push(rewards[c * tf + nh + i]);
                    r_true.push(-(distance_m(&truth.q_rad[k], &ep.object_m) / 0.4).min(1.0));
                }
                diag.imagined_end_distance_m
                    .push(distance_m(&imagined_end, &ep.object_m));
                let g = states[(c * tf + tf - 1) * ns + ARM_JOINTS] as f64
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
                    let lat = ws.rollout_latents();
                    let off = if lat.len() >= b * tf * kpf { c * tf } else { 0 };
                    for i in 0..h {
                        let k = ((i + 1) * STEPS_PER_FRAME).min(EXECUTED_STEPS) - 1;
                        ep.render_clean(&mut world, &truth.q_rad[k], truth.gripper[k], &mut clean);
                        let imagined = &lat[(off + nh + i) * kpf..][..kpf];
                        diag.latent_rms.push(rms(imagined, &clean));
                        diag.latent_rms_no_change.push(rms(newest, &clean));
                    }
                }
                if c == diag.chosen {
                    let mut dq = [0.0; ARM_JOINTS];
                    for j in 0..ARM_JOINTS {
                        dq[j] = truth.q_rad[0][j] - ep.q_rad[j];
                    }
                    let need = first_step_need(&dq, &hard);
                    diag.first_step_accel_vs_hard = need.0;
                    diag.first_step_jerk_vs_hard = need.1;
                    let planned_need = first_step_need(&dq, &planned);
                    if planned_need.0 <= 1.0 && planned_need.1 <= 1.0 {
                        summary.first_step_feasible_planned += 1.0;
                    }
                    if need.0 <= 1.0 && need.1 <= 1.0 {
                        summary.first_step_feasible_hard += 1.0;
                    }
                }
            }
            // The same decision re-scored: shared x₀ (one candidate per call, same seed), and
            // another seed.
            let mut one = |k: Option<usize>, seed: u64, out: &mut [f32]| -> Result<(), String> {
                let (first, n) = k.map_or((0, b), |k| (k, 1));
                let inputs_k = PlanInputs {
                    candidate_actions: &cand_actions
                        [first * h * STATE_DIM..(first + n) * h * STATE_DIM],
                    ..inputs
                };
                let fed_k = |c: usize, f: usize| fed(first + c, f);
                let (mut r, mut v) = (vec![0.0f32; n * tf], vec![0.0f32; n * tf]);
                imagine_aligned(
                    alignment,
                    &model,
                    &mut ws,
                    &mut scratch,
                    &inputs_k,
                    &fed_k,
                    seed,
                    &PlanSettings { batch: n, ..ps },
                    n,
                    &AtomicBool::new(false),
                    AlignedScores {
                        rewards: &mut r,
                        values: &mut v,
                        advantages: &mut out[..n],
                        states: None,
                    },
                    &mut |_| GroupControl::Continue,
                )
                .map(|_| ())
                .map_err(|e| e.to_string())
            };
            let mut shared = vec![0.0f32; b];
            for (k, a) in shared.iter_mut().enumerate() {
                one(Some(k), staged.seed, std::slice::from_mut(a))?;
            }
            let mut reseeded = vec![0.0f32; b];
            one(None, staged.seed ^ 0x5EED_D1A6, &mut reseeded)?;
            diag.advantages_shared_noise = shared;
            diag.advantages_reseeded = reseeded;
            let neg: Vec<f64> = diag.true_end_distance_m.iter().map(|x| -x).collect();
            let a64: Vec<f64> = diag.advantages.iter().map(|x| *x as f64).collect();
            diag.spearman = spearman(&a64, &neg);
            let neg_imagined: Vec<f64> = diag.imagined_end_distance_m.iter().map(|x| -x).collect();
            diag.spearman_imagined_state = spearman(&neg_imagined, &neg);
            diag.oracle = weaver_model::heads::argmax_first(
                &neg.iter().map(|x| *x as f32).collect::<Vec<_>>(),
            );
            // Execute the decision's setpoints as the demo does; frames to the planner.
            let mut publish_error = None;
            let (trace, executed) = execute_decision(
                &mut world,
                &mut ep,
                &chunks,
                diag.chosen.min(CANDIDATES - 1),
                Some((&d.trajectory, control_step_ns)),
                &mut summary.tracking,
                |ep, world| {
                    ep.render(world, &mut latents);
                    frame_seq += 1;
                    fill_frame(
                        &mut frame,
                        ep,
                        trial_id,
                        frame_seq,
                        monotonic_ns(),
                        &latents,
                    );
                    if let Err(e) = planner.on_frame(&frame, 1, monotonic_ns()) {
                        publish_error = Some(format!("frame: {e:?}"));
                    }
                },
            )?;
            if let Some(e) = publish_error {
                return Err(e);
            }
            let last = trace.steps.max(1) - 1;
            robot_seq += 1;
            let mut stamp = monotonic_ns();
            while stamp < d.trajectory.activation_ns {
                std::thread::sleep(Duration::from_nanos(d.trajectory.activation_ns - stamp));
                stamp = monotonic_ns();
            }
            fill_robot_state(&mut robot, &ep, &executed.dq_rad_s[last], robot_seq, stamp);
            planner
                .on_robot_state(&robot)
                .map_err(|e| format!("robot state: {e:?}"))?;
            out.push(diag);
        }
        if ep.outcome.is_some_and(|o| o.reached()) {
            summary.reached += 1;
        }
        eprint!("\rdiagnose: episode {}/{}", e + 1, demo.episodes);
    }
    eprintln!();
    summarise(&mut summary, &out);
    Ok((summary, out))
}

fn summarise(s: &mut DiagnosisSummary, out: &[DecisionDiagnosis]) {
    let n = out.len().max(1) as f64;
    s.decisions = out.len();
    s.replay_exact = out.iter().filter(|d| d.replay_exact).count();
    let all = |f: &dyn Fn(&DecisionDiagnosis) -> Vec<f64>| {
        let v: Vec<f64> = out.iter().flat_map(f).collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    };
    s.end_joint_mae_rad = all(&|d| d.end_joint_mae_rad.clone());
    s.no_motion_mae_rad = all(&|d| d.no_motion_mae_rad.clone());
    s.chosen_end_joint_mae_rad = all(&|d| vec![d.end_joint_mae_rad[d.chosen]]);
    let frames = out.first().map_or(0, |d| d.frame_joint_mae_rad[0].len());
    s.frame_joint_mae_rad = (0..frames)
        .map(|i| all(&|d| d.frame_joint_mae_rad.iter().map(|f| f[i]).collect()))
        .collect();
    let defined: Vec<f64> = out
        .iter()
        .map(|d| d.spearman)
        .filter(|x| x.is_finite())
        .collect();
    s.spearman_mean = defined.iter().sum::<f64>() / defined.len().max(1) as f64;
    let mean_finite = |v: Vec<f64>| {
        let v: Vec<f64> = v.into_iter().filter(|x| x.is_finite()).collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    };
    s.spearman_imagined_state_mean =
        mean_finite(out.iter().map(|d| d.spearman_imagined_state).collect());
    s.reward_mae = all(&|d| {
        d.predicted_rewards
            .iter()
            .flatten()
            .zip(d.true_rewards.iter().flatten())
            .map(|(p, t)| (*p as f64 - t).abs())
            .collect()
    });
    s.history_reward_mae = all(&|d| vec![(d.history_reward.0 as f64 - d.history_reward.1).abs()]);
    s.latent_rms = (0..frames)
        .map(|i| all(&|d| d.latent_rms.get(i).copied().into_iter().collect()))
        .collect();
    s.latent_rms_no_change = (0..frames)
        .map(|i| all(&|d| d.latent_rms_no_change.get(i).copied().into_iter().collect()))
        .collect();
    s.spearman_end_reward_mean = mean_finite(
        out.iter()
            .map(|d| {
                let p: Vec<f64> = d
                    .predicted_rewards
                    .iter()
                    .map(|r| *r.last().unwrap_or(&0.0) as f64)
                    .collect();
                let t: Vec<f64> = d
                    .true_rewards
                    .iter()
                    .map(|r| *r.last().unwrap_or(&0.0))
                    .collect();
                spearman(&p, &t)
            })
            .collect(),
    );
    s.pick_is_oracle = out.iter().filter(|d| d.chosen == d.oracle).count() as f64 / n;
    s.picked_distance_m = all(&|d| vec![d.true_end_distance_m[d.chosen]]);
    s.base_distance_m = all(&|d| vec![d.true_end_distance_m[0]]);
    s.oracle_distance_m = all(&|d| vec![d.true_end_distance_m[d.oracle]]);
    s.first_step_feasible_hard /= n;
    s.first_step_feasible_planned /= n;
}

fn fmt(xs: &[f64]) -> String {
    xs.iter()
        .map(|x| format!("{x:.4}"))
        .collect::<Vec<_>>()
        .join(" / ")
}

/// The summary as text.
pub fn render(s: &DiagnosisSummary) -> String {
    let frames: Vec<String> = s
        .frame_joint_mae_rad
        .iter()
        .map(|x| format!("{x:.4}"))
        .collect();
    format!(
        "diagnose ({}): {} episodes, {} reached, {} decisions ({} replayed bit-exact)\n\
         imagined joints vs the adapter dynamics, mean |error| per joint: end of chunk {:.4} rad \
         (per frame {}; chosen {:.4}; a model imagining no motion: {:.4})\n\
         ranking: Spearman(advantage, −true end distance) {:.3}; pick = oracle {:.1} % (chance 25 %); \
         by the imagined joints' FK distance {:.3}\n\
         reward head: mean |r̂ − r| {:.4} over imagined frames, {:.4} on the newest real frame; \
         Spearman(r̂, r) of the last frame {:.3}\n\
         latents: RMS imagined vs noise-free truth {} (newest real frame vs truth {})\n\
         true end distance: picked {:.4} m, candidate 0 {:.4} m, oracle {:.4} m\n\
         chosen first step feasible from rest at 15 Hz: {:.1} % under the hard limits, {:.1} % under the planned ones\n\
         arm vs predictions: mean gap {:.2e} rad, max {:.2e} rad over {} steps",
        s.alignment,
        s.episodes,
        s.reached,
        s.decisions,
        s.replay_exact,
        s.end_joint_mae_rad,
        frames.join(" / "),
        s.chosen_end_joint_mae_rad,
        s.no_motion_mae_rad,
        s.spearman_mean,
        100.0 * s.pick_is_oracle,
        s.spearman_imagined_state_mean,
        s.reward_mae,
        s.history_reward_mae,
        s.spearman_end_reward_mean,
        fmt(&s.latent_rms),
        fmt(&s.latent_rms_no_change),
        s.picked_distance_m,
        s.base_distance_m,
        s.oracle_distance_m,
        100.0 * s.first_step_feasible_hard,
        100.0 * s.first_step_feasible_planned,
        s.tracking.mean_gap_rad(),
        s.tracking.max_gap_rad,
        s.tracking.steps,
    )
}

/// Writes the per-decision lines as JSON.
pub fn write_jsonl(path: &Path, out: &[DecisionDiagnosis]) -> Result<(), String> {
    let mut text = String::new();
    for d in out {
        text.push_str(&serde_json::to_string(d).map_err(|e| e.to_string())?);
        text.push('\n');
    }
    std::fs::write(path, text).map_err(|e| format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
        let out = std::env::temp_dir().join(format!("reach-diagnose-{}", std::process::id()));
        let demo = ReachDemo {
            weaverd: "weaverd".into(),
            episodes: 1,
            seed: 1000,
            alignment: "training".into(),
            out: out.clone(),
            reach_dir: root.join("../../shared/reach-world"),
            adapter: root.join("../tools/assets/weaver-action-adapter/model2_15_14.pth"),
            deadline_s: 60.0,
            threads: 1,
            time_scale: tools::reach::demo::DEFAULT_TIME_SCALE,
        };
        let (s, decisions) = run(&demo).unwrap();
        let _ = std::fs::remove_dir_all(&out);
        assert!(!decisions.is_empty());
        assert_eq!(s.replay_exact, decisions.len(), "{s:?}");
        for d in &decisions {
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
