//! The reach world's simulated arm: it executes a decision's setpoint trajectory, sampled at the
//! world's control steps (reach-world README, *Time and dynamics*: steps 1…9 of each decision),
//! and tracks it exactly. Setpoints for the base policy's choices come from the daemon's own
//! executor (`weaver_decision::executor::AdapterExecutor`, built from the same configuration file), so both policies
//! move under the same dynamics and differ only in the candidate chosen.
//!
//! The README's dynamics are the adapter's predicted positions; in the adapter command mode the
//! setpoints pass through them when the arm's limits allow. At the real 15 Hz they do not from
//! rest (the adapter predicts the motion of an arm already moving), so the demo slows the
//! simulated arm's clock (`time_scale`, targets `time_scale / 15` s apart in trajectory time);
//! [`TrackingStats`] measures how far the executed steps are from the predictions either way.

use std::path::Path;

use serde::{Deserialize, Serialize};
use shm_types::limits::{ACTION_DIM, ARM_JOINTS, MAX_CHUNK_STEPS, STATE_DIM};
use shm_types::wire::WireMessage;
use shm_types::{CandidateBatch, PlanDecision, SetpointTrajectory};
use weaver_decision::executor::{AdapterExecutor, AdapterSection, ChunkExecutor};
use weaver_limits::limits::{JointLimits, PlanningLimits};

use super::episode::{Episode, ReachWorld, EXECUTED_STEPS};
use super::policy::CHUNK_STEPS;

/// How far the executed steps may lie from the adapter's predicted positions (clamped to the
/// planned range) at the demo's clock. The smoother reaches nearly every target on time; what is
/// left is the daemon planning from the state in f32 (≈ 1e-7 rad) and the rare target that is
/// reached late (measured over 100 base episodes, 5 767 steps: mean 2e-6 rad, 3 steps above
/// 1e-4 rad, the largest 5.6 mrad).
pub const TRACKING_TOLERANCE_RAD: f64 = 0.01;
/// Bound on the mean gap per step at the demo's clock [rad].
pub const TRACKING_MEAN_TOLERANCE_RAD: f64 = 1e-4;

/// One decision's executed control steps 1…9.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExecutedSteps {
    /// Joint positions `[9][7]` [rad].
    pub q_rad: [[f64; ARM_JOINTS]; EXECUTED_STEPS],
    /// Joint velocities `[9][7]` [rad/s] (of the setpoints; zero for predictions).
    pub dq_rad_s: [[f64; ARM_JOINTS]; EXECUTED_STEPS],
    /// Gripper closedness `[9]` in [0, 1].
    pub gripper: [f64; EXECUTED_STEPS],
}

impl ExecutedSteps {
    /// Every step at rest at `(q, g)`: what the arm does with a decision that carries no
    /// setpoints (it keeps holding).
    pub fn holding(q_rad: &[f64; ARM_JOINTS], gripper: f64) -> Self {
        Self {
            q_rad: [*q_rad; EXECUTED_STEPS],
            dq_rad_s: [[0.0; ARM_JOINTS]; EXECUTED_STEPS],
            gripper: [gripper; EXECUTED_STEPS],
        }
    }
}

/// The setpoint sample that is due at control step `k` (1-based): the first sample at or after
/// `k · control_step_ns` from activation, rounded to the nearest sample as the smoother places
/// its targets.
pub fn control_step_sample(k: usize, control_step_ns: u64, period_ns: u64) -> usize {
    let ns = k as u128 * control_step_ns as u128;
    let period = period_ns.max(1) as u128;
    ((ns + period / 2) / period) as usize
}

/// The arm's state at control steps 1…9 of `t` (exactly the setpoints there; after the last
/// sample the arm holds it). A trajectory without samples leaves the arm holding at
/// `(q_rad, gripper)`.
pub fn sample_control_steps(
    t: &SetpointTrajectory,
    control_step_ns: u64,
    q_rad: &[f64; ARM_JOINTS],
    gripper: f64,
) -> ExecutedSteps {
    let n = t.n_samples as usize;
    if n == 0 {
        return ExecutedSteps::holding(q_rad, gripper);
    }
    let mut out = ExecutedSteps::holding(q_rad, gripper);
    for k in 0..EXECUTED_STEPS {
        let i = control_step_sample(k + 1, control_step_ns, t.period_ns).min(n - 1);
        out.q_rad[k].copy_from_slice(&t.position(i)[..ARM_JOINTS]);
        if i + 1 < n {
            out.dq_rad_s[k].copy_from_slice(&t.velocity(i)[..ARM_JOINTS]);
        }
        out.gripper[k] = t.position(i)[ARM_JOINTS].clamp(0.0, 1.0);
    }
    out
}

/// One decision as executed (a line of `outcomes.jsonl`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DecisionTrace {
    /// Executed candidate.
    pub chosen: u32,
    /// The state the decision started from `[7]` [rad].
    pub start_q_rad: [f64; ARM_JOINTS],
    /// Control steps executed (9, fewer when the object was reached).
    pub steps: usize,
    /// The state after the last executed step `[7]` [rad].
    pub end_q_rad: [f64; ARM_JOINTS],
    /// Largest gap to the adapter's predicted positions over the executed steps [rad]
    /// (see [`TrackingStats`]).
    pub max_gap_rad: f64,
}

/// Executes candidate `chosen` of `chunks` `[B][MAX_CHUNK_STEPS][8]` for one decision: the arm
/// follows `setpoints` (trajectory, target spacing [ns]) or, without, the adapter's predictions;
/// `tracking` compares the executed steps with the predictions; `on_frame` as in
/// [`Episode::follow`]. Returns the trace and the executed steps.
pub fn execute_decision(
    world: &mut ReachWorld,
    ep: &mut Episode,
    chunks: &[f32],
    chosen: usize,
    setpoints: Option<(&SetpointTrajectory, u64)>,
    tracking: &mut TrackingStats,
    on_frame: impl FnMut(&mut Episode, &mut ReachWorld),
) -> Result<(DecisionTrace, ExecutedSteps), String> {
    let chunk = &chunks[chosen * MAX_CHUNK_STEPS * ACTION_DIM..][..CHUNK_STEPS * ACTION_DIM];
    let predicted = world.predict(ep, chunk)?;
    let executed = match setpoints {
        Some((t, step_ns)) => sample_control_steps(t, step_ns, &ep.q_rad, ep.gripper),
        None => predicted,
    };
    let start_q_rad = ep.q_rad;
    let steps = ep.follow(&executed, world, on_frame);
    let max_gap_rad = tracking.add(&executed, &predicted, steps);
    let trace = DecisionTrace {
        chosen: chosen as u32,
        start_q_rad,
        steps,
        end_q_rad: ep.q_rad,
        max_gap_rad,
    };
    Ok((trace, executed))
}

/// How closely the executed steps follow the adapter's predicted positions, over a run.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct TrackingStats {
    /// Executed control steps compared.
    pub steps: u64,
    /// Largest `max_j |q_exec − q̂|` over the steps [rad], with q̂ the prediction clamped to the
    /// planned position range (the smoother keeps 0.05 rad from the hard limits).
    pub max_gap_rad: f64,
    /// Sum of the per-step gaps [rad] (mean = sum / steps).
    pub sum_gap_rad: f64,
    /// Steps whose prediction lay outside the planned position range (clamped before comparing).
    pub clamped_steps: u64,
    /// Largest distance of a prediction outside the planned range [rad].
    pub max_clamp_rad: f64,
}

impl TrackingStats {
    /// Adds one decision's first `n` executed steps against its predictions; returns that
    /// decision's largest gap [rad].
    pub fn add(&mut self, executed: &ExecutedSteps, predicted: &ExecutedSteps, n: usize) -> f64 {
        let limits = planned_positions();
        let mut worst = 0.0f64;
        for k in 0..n.min(EXECUTED_STEPS) {
            let mut gap = 0.0f64;
            let mut clamp = 0.0f64;
            for j in 0..ARM_JOINTS {
                let p = predicted.q_rad[k][j];
                let inside = p.clamp(limits.q_min_rad[j], limits.q_max_rad[j]);
                clamp = clamp.max((p - inside).abs());
                gap = gap.max((executed.q_rad[k][j] - inside).abs());
            }
            if clamp > 0.0 {
                self.clamped_steps += 1;
                self.max_clamp_rad = self.max_clamp_rad.max(clamp);
            }
            self.steps += 1;
            self.sum_gap_rad += gap;
            self.max_gap_rad = self.max_gap_rad.max(gap);
            worst = worst.max(gap);
        }
        worst
    }

    /// Mean gap per step [rad].
    pub fn mean_gap_rad(&self) -> f64 {
        self.sum_gap_rad / self.steps.max(1) as f64
    }

    pub fn merge(&mut self, other: &TrackingStats) {
        self.steps += other.steps;
        self.sum_gap_rad += other.sum_gap_rad;
        self.max_gap_rad = self.max_gap_rad.max(other.max_gap_rad);
        self.clamped_steps += other.clamped_steps;
        self.max_clamp_rad = self.max_clamp_rad.max(other.max_clamp_rad);
    }
}

/// The position range the smoother plans in (hard limits shrunk by its margin).
fn planned_positions() -> JointLimits {
    PlanningLimits::default()
        .planned()
        .unwrap_or_else(JointLimits::franka_panda)
}

/// The sections of a weaverd configuration file the executor is built from (`[model] norm_stats`
/// and `[adapter]`, the types weaverd reads them with); weaverd itself reads and checks the whole
/// file, the other sections are ignored here.
#[derive(Deserialize)]
struct ExecutorFile {
    model: NormStatsPath,
    adapter: AdapterSection,
}

#[derive(Deserialize)]
struct NormStatsPath {
    norm_stats: std::path::PathBuf,
}

impl ExecutorFile {
    /// Reads `path`; relative paths resolve against its directory (as weaverd resolves them).
    fn from_file(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let mut cfg: Self =
            toml::from_str(&text).map_err(|e| format!("parsing {}: {e}", path.display()))?;
        cfg.adapter.check().map_err(|e| e.to_string())?;
        let base = path.parent().unwrap_or(Path::new("."));
        for p in [&mut cfg.model.norm_stats, &mut cfg.adapter.weights] {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        }
        Ok(cfg)
    }
}

/// The daemon's executor in-process, for the choices the world makes itself (the base policy):
/// the same adapter, command mode and smoother as the daemon configured by the same file, each
/// trajectory planned from the measured state at rest as the daemon does after the arm reports
/// that it holds.
pub struct LocalSetpoints {
    executor: AdapterExecutor,
    batch: Box<CandidateBatch>,
    decision: Box<PlanDecision>,
    /// Target spacing in trajectory time [ns] (the configuration's `control_step_ns`).
    pub control_step_ns: u64,
    /// Decisions whose trajectory could not be planned, executed as a hold: the base side's
    /// `fallback_unplannable` (the daemon's outbox counts the planned side's).
    unplannable: u64,
}

impl LocalSetpoints {
    /// Builds the executor of the daemon configuration at `config`.
    pub fn from_config(config: &Path) -> Result<Self, String> {
        let cfg = ExecutorFile::from_file(config)?;
        let executor = AdapterExecutor::from_section(&cfg.adapter, &cfg.model.norm_stats)
            .map_err(|e| e.to_string())?;
        Ok(Self {
            executor,
            batch: CandidateBatch::boxed_zeroed(),
            decision: PlanDecision::boxed_zeroed(),
            control_step_ns: cfg.adapter.control_step_ns,
            unplannable: 0,
        })
    }

    /// The batch the setpoints are planned from (filled by the caller like the one published).
    pub fn batch_mut(&mut self) -> &mut CandidateBatch {
        &mut self.batch
    }

    /// Decisions so far whose trajectory could not be planned (each executed as a hold).
    pub fn unplannable(&self) -> u64 {
        self.unplannable
    }

    /// Setpoints for executing candidate `chosen` of the batch from `(q, g)` at rest; the
    /// state goes through f32 as in the daemon (the planner's state type). A candidate the
    /// executor cannot plan becomes a hold, as the daemon's `fallback_unplannable` does, and is
    /// counted ([`Self::unplannable`]).
    pub fn plan(
        &mut self,
        chosen: usize,
        q_rad: &[f64; ARM_JOINTS],
        gripper: f64,
    ) -> &SetpointTrajectory {
        let mut s = [0.0f32; STATE_DIM];
        for (x, q) in s.iter_mut().zip(q_rad) {
            *x = *q as f32;
        }
        s[ARM_JOINTS] = gripper as f32;
        self.executor.forget_previous();
        let t = &mut self.decision.trajectory;
        if self
            .executor
            .trajectory(&self.batch, chosen, &s, 0, t)
            .is_err()
        {
            self.unplannable += 1;
            self.executor.hold(&s, 0, t);
        }
        &self.decision.trajectory
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::limits::SETPOINT_CHANNELS;

    #[test]
    fn control_steps_are_the_samples_due_at_each_step_and_hold_after_the_end() {
        // The 15 Hz grid at 1 kHz: steps due at samples 67, 133, 200, …, 600.
        let due: Vec<usize> = (1..=9)
            .map(|k| control_step_sample(k, 66_666_667, 1_000_000))
            .collect();
        assert_eq!(due, vec![67, 133, 200, 267, 333, 400, 467, 533, 600]);
        // Four times slower with 4 ms samples: the same indices.
        assert_eq!(control_step_sample(9, 266_666_668, 4_000_000), 600);

        let mut d = PlanDecision::boxed_zeroed();
        let t = &mut d.trajectory;
        t.period_ns = 1_000_000;
        t.n_samples = 300;
        for i in 0..300 {
            for j in 0..ARM_JOINTS {
                t.positions[i * SETPOINT_CHANNELS + j] = i as f64 * 1e-3 + j as f64;
                t.velocities[i * SETPOINT_CHANNELS + j] = 1.0;
            }
            t.positions[i * SETPOINT_CHANNELS + ARM_JOINTS] = 2.0; // clamped to closed
        }
        let steps = sample_control_steps(t, 66_666_667, &[9.0; ARM_JOINTS], 0.5);
        assert_eq!(steps.q_rad[0][0], 0.067);
        assert_eq!(steps.q_rad[2][3], 0.2 + 3.0);
        // Steps 5…9 lie past the last sample (299): the arm holds it, at rest.
        for k in 4..9 {
            assert_eq!(steps.q_rad[k][1], 0.299 + 1.0);
            assert_eq!(steps.dq_rad_s[k][1], 0.0);
        }
        assert_eq!(steps.dq_rad_s[0][1], 1.0);
        assert_eq!(steps.gripper[0], 1.0);

        t.n_samples = 0;
        let held = sample_control_steps(t, 66_666_667, &[9.0; ARM_JOINTS], 0.5);
        assert_eq!(held, ExecutedSteps::holding(&[9.0; ARM_JOINTS], 0.5));
    }

    /// The executor of the demo's own configuration (arm clock ×4), written to a scratch file.
    fn demo_setpoints(tag: &str) -> (LocalSetpoints, std::path::PathBuf) {
        let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
        let dir = std::env::temp_dir().join(format!("reach-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let demo = crate::reach::demo::ReachDemo {
            weaverd: "weaverd".into(),
            episodes: 1,
            seed: 1000,
            alignment: "training".into(),
            out: dir.clone(),
            reach_dir: root.join("../../shared/reach-world"),
            adapter: root.join("assets/weaver-action-adapter/model2_15_14.pth"),
            deadline_s: 60.0,
            threads: 1,
            time_scale: crate::reach::demo::DEFAULT_TIME_SCALE,
        };
        let path = dir.join("weaverd-reach.toml");
        std::fs::write(&path, crate::reach::demo::daemon_config(&demo, &dir)).unwrap();
        (LocalSetpoints::from_config(&path).unwrap(), dir)
    }

    /// A base-policy candidate the executor cannot plan (the start 0.02 rad from joint 4's
    /// upper limit, inside the validator's 0.03 margin: review-deadline #12's case) becomes a
    /// hold, as on the planned side, and is counted so that the demo reports it and fails.
    #[test]
    fn a_base_policy_hold_is_counted() {
        let (mut arm, dir) = demo_setpoints("hold");
        let mut ep = Episode::new(1000);
        let mut chunks =
            vec![0.0f32; crate::reach::episode::CANDIDATES * MAX_CHUNK_STEPS * ACTION_DIM];
        ep.candidates(MAX_CHUNK_STEPS, &mut chunks);
        crate::reach::closed_loop::fill_batch(arm.batch_mut(), &chunks, 1, 0, 0, 0);
        let home = crate::reach::kinematics::HOME_Q_RAD;
        let n = arm.plan(0, &home, 0.0).n_samples;
        assert!(n > 1, "from home the candidate is planned ({n} samples)");
        assert_eq!(arm.unplannable(), 0);
        let mut q = home;
        q[3] = JointLimits::franka_panda().q_max_rad[3] - 0.02;
        let held = arm.plan(0, &q, 0.0);
        assert_eq!(held.n_samples, 1, "a hold");
        assert!((held.position(0)[3] - q[3]).abs() < 1e-6);
        assert_eq!(arm.unplannable(), 1, "the hold is counted");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn tracking_compares_inside_the_planned_range_and_counts_clamps() {
        let planned = planned_positions();
        let home = crate::reach::kinematics::HOME_Q_RAD;
        let mut predicted = ExecutedSteps::holding(&home, 0.0);
        let mut executed = predicted;
        executed.q_rad[1][2] += 0.01;
        // A prediction beyond joint 6's upper limit: compared at the planned limit.
        predicted.q_rad[2][5] = planned.q_max_rad[5] + 0.03;
        executed.q_rad[2][5] = planned.q_max_rad[5];
        let mut stats = TrackingStats::default();
        let worst = stats.add(&executed, &predicted, 3);
        assert!((worst - 0.01).abs() < 1e-12);
        assert_eq!(stats.steps, 3);
        assert_eq!(stats.clamped_steps, 1);
        assert!((stats.max_clamp_rad - 0.03).abs() < 1e-9);
        assert!((stats.mean_gap_rad() - 0.01 / 3.0).abs() < 1e-12);
    }
}
