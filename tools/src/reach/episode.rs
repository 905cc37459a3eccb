//! One reach episode: sampling, the adapter as the robot's dynamics, the 5 Hz frames and success
//! detection (reach-world README, *The task* and *Time and dynamics*).

use std::path::Path;

use shm_types::limits::{ACTION_DIM, ARM_JOINTS, MAX_CHUNK_STEPS};
use weaver_motion::adapter::{ActionAdapter, AdapterOutput, ChunkView, RawState};

use super::closed_loop::fill_batch;
use super::kinematics::{clip_to_limits, ee_position, HOME_Q_RAD};
use super::policy::{self, CHUNK_STEPS};
use super::render::{Renderer, Scene, Textures};
use super::rng::Rng;
use super::robot::{execute_decision, DecisionTrace, ExecutedSteps, LocalSetpoints, TrackingStats};
#[cfg(test)]
use super::robot::{TRACKING_MEAN_TOLERANCE_RAD, TRACKING_TOLERANCE_RAD};

/// Standard deviation of the start pose around HOME, per joint [rad].
pub const START_STD_RAD: f64 = 0.15;
/// Object offset from ee(HOME): uniform in these ranges per axis [m].
pub const OBJECT_RANGE_M: [(f64, f64); 3] = [(-0.25, 0.25), (-0.30, 0.30), (-0.25, 0.05)];
/// Reached when the hand is closer than this to the object [m].
pub const SUCCESS_RADIUS_M: f64 = 0.04;
/// Decisions per episode.
pub const MAX_DECISIONS: usize = 8;
/// Control steps executed per decision (of the 15-step chunk).
pub const EXECUTED_STEPS: usize = 9;
/// A camera frame every this many control steps (15 Hz → 5 Hz).
pub const STEPS_PER_FRAME: usize = 3;
/// Candidates per decision.
pub const CANDIDATES: usize = 4;

/// The world's fixed parts: the adapter (the robot's dynamics) and the cameras.
pub struct ReachWorld {
    adapter: ActionAdapter,
    adapted: AdapterOutput,
    renderer: Renderer,
}

impl ReachWorld {
    /// The released adapter (`weights`, torch zip or safetensors), `norm_stats` (only its
    /// normalisation of WM actions is unused here) and the shipped textures.
    pub fn load(
        adapter_weights: &Path,
        norm_stats: &Path,
        textures: &Path,
    ) -> Result<Self, String> {
        Ok(Self {
            adapter: ActionAdapter::from_files(adapter_weights, norm_stats)
                .map_err(|e| e.to_string())?,
            adapted: AdapterOutput::default(),
            renderer: Renderer::new(Textures::load(textures)?),
        })
    }
}

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Reached the object during decision `decision` (0-based).
    Reached { decision: usize },
    /// Not reached within [`MAX_DECISIONS`].
    Missed,
}

impl Outcome {
    pub fn reached(&self) -> bool {
        matches!(self, Self::Reached { .. })
    }
}

/// The state of one episode.
#[derive(Debug, Clone)]
pub struct Episode {
    pub seed: u64,
    pub q_rad: [f64; ARM_JOINTS],
    pub gripper: f64,
    pub object_m: [f64; 3],
    /// Decisions executed so far.
    pub decisions: usize,
    /// Closest hand–object distance over the executed steps [m].
    pub min_distance_m: f64,
    pub outcome: Option<Outcome>,
    frame_noise: Rng,
    candidate_noise: Rng,
}

impl Episode {
    /// Samples the start pose and the object from `seed` (stream 0); frame noise and candidates
    /// use streams 1 and 2, so both policies see the same start and object for a seed.
    pub fn new(seed: u64) -> Self {
        let mut start = Rng::derived(seed, 0);
        let mut q = HOME_Q_RAD;
        for qj in q.iter_mut() {
            *qj += START_STD_RAD * start.normal();
        }
        clip_to_limits(&mut q);
        let home = ee_position(&HOME_Q_RAD);
        let mut object_m = home;
        for (k, (lo, hi)) in OBJECT_RANGE_M.iter().enumerate() {
            object_m[k] += start.uniform(*lo, *hi);
        }
        let ee = ee_position(&q);
        Self {
            seed,
            q_rad: q,
            gripper: 0.0,
            object_m,
            decisions: 0,
            min_distance_m: distance(&ee, &object_m),
            outcome: None,
            frame_noise: Rng::derived(seed, 1),
            candidate_noise: Rng::derived(seed, 2),
        }
    }

    /// True once reached or out of decisions.
    pub fn done(&self) -> bool {
        self.outcome.is_some()
    }

    /// The current camera frame `[2][15][256]` (noisy) into `out`.
    pub fn render(&mut self, world: &mut ReachWorld, out: &mut [f32]) {
        let scene = Scene {
            ee_m: ee_position(&self.q_rad),
            object_m: self.object_m,
            gripper: self.gripper,
        };
        world
            .renderer
            .render(&scene, Some(&mut self.frame_noise), out);
    }

    /// The noise-free frame `[2][15][256]` of the arm at `(q, g)` with this episode's object.
    pub fn render_clean(
        &self,
        world: &mut ReachWorld,
        q_rad: &[f64; ARM_JOINTS],
        gripper: f64,
        out: &mut [f32],
    ) {
        let scene = Scene {
            ee_m: ee_position(q_rad),
            object_m: self.object_m,
            gripper,
        };
        world.renderer.render(&scene, None, out);
    }

    /// [`CANDIDATES`] candidate chunks `[B][step_stride][8]` from the current state.
    pub fn candidates(&mut self, step_stride: usize, out: &mut [f32]) {
        policy::candidates(
            &self.q_rad,
            &self.object_m,
            CANDIDATES,
            &mut self.candidate_noise,
            step_stride,
            out,
        );
    }

    /// Moves through one decision's executed control steps 1…9 (each clipped to the joint
    /// limits, the gripper to [0, 1]); calls `on_frame` after steps 3, 6 and 9 (the 5 Hz frames).
    /// Stops early at success (the episode ends there, later frames are not produced). Returns
    /// the number of steps executed.
    pub fn follow(
        &mut self,
        steps: &ExecutedSteps,
        world: &mut ReachWorld,
        mut on_frame: impl FnMut(&mut Self, &mut ReachWorld),
    ) -> usize {
        let decision = self.decisions;
        self.decisions += 1;
        for k in 0..EXECUTED_STEPS {
            let mut q = steps.q_rad[k];
            clip_to_limits(&mut q);
            self.q_rad = q;
            self.gripper = steps.gripper[k].clamp(0.0, 1.0);
            let d = distance(&ee_position(&q), &self.object_m);
            self.min_distance_m = self.min_distance_m.min(d);
            if d < SUCCESS_RADIUS_M {
                self.outcome = Some(Outcome::Reached { decision });
                return k + 1;
            }
            if (k + 1) % STEPS_PER_FRAME == 0 {
                on_frame(self, world);
            }
        }
        if self.decisions >= MAX_DECISIONS {
            self.outcome = Some(Outcome::Missed);
        }
        EXECUTED_STEPS
    }
}

impl ReachWorld {
    /// The README's dynamics for `chunk` `[15][8]` from the episode's state: the adapter's
    /// predicted q₁…q₉ (clipped to the joint limits) and g₁…g₉ (clipped to [0, 1]).
    pub fn predict(&mut self, ep: &Episode, chunk: &[f32]) -> Result<ExecutedSteps, String> {
        let view = ChunkView::new(chunk, 1, CHUNK_STEPS, CHUNK_STEPS).map_err(|e| e.to_string())?;
        let state = RawState {
            q_rad: ep.q_rad,
            gripper: ep.gripper,
        };
        self.adapter
            .convert(view, std::slice::from_ref(&state), &mut self.adapted)
            .map_err(|e| e.to_string())?;
        let mut out = ExecutedSteps::holding(&ep.q_rad, ep.gripper);
        for k in 0..EXECUTED_STEPS {
            out.q_rad[k].copy_from_slice(self.adapted.joints(0, k));
            clip_to_limits(&mut out.q_rad[k]);
            out.gripper[k] = self.adapted.future_gripper[k].clamp(0.0, 1.0);
        }
        Ok(out)
    }
}

fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Runs one episode in-process, choosing with `choose(episode, candidates) -> index`; the arm
/// follows `arm`'s setpoints for each choice, or the adapter's predictions (the README's
/// kinematic ideal) without one. Returns the episode and its decisions.
pub fn run_local(
    world: &mut ReachWorld,
    mut arm: Option<&mut LocalSetpoints>,
    seed: u64,
    tracking: &mut TrackingStats,
    mut choose: impl FnMut(&Episode, &[f32]) -> usize,
) -> Result<(Episode, Vec<DecisionTrace>), String> {
    let mut ep = Episode::new(seed);
    let mut chunks = vec![0.0f32; CANDIDATES * MAX_CHUNK_STEPS * ACTION_DIM];
    let mut traces = Vec::with_capacity(MAX_DECISIONS);
    while !ep.done() {
        ep.candidates(MAX_CHUNK_STEPS, &mut chunks);
        let c = choose(&ep, &chunks).min(CANDIDATES - 1);
        let trace = match arm.as_deref_mut() {
            Some(arm) => {
                fill_batch(arm.batch_mut(), &chunks, 1, 0, 0, 0);
                let step_ns = arm.control_step_ns;
                let (q, g) = (ep.q_rad, ep.gripper);
                let t = arm.plan(c, &q, g);
                execute_decision(
                    world,
                    &mut ep,
                    &chunks,
                    c,
                    Some((t, step_ns)),
                    tracking,
                    |_, _| {},
                )?
            }
            None => execute_decision(world, &mut ep, &chunks, c, None, tracking, |_, _| {})?,
        };
        traces.push(trace.0);
    }
    Ok((ep, traces))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world() -> ReachWorld {
        let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
        ReachWorld::load(
            &root.join("assets/weaver-action-adapter/model2_15_14.pth"),
            &root.join("../../shared/reach-world/model/norm_stats_relabel.json"),
            &root.join("../../shared/reach-world/texture.safetensors"),
        )
        .unwrap()
    }

    #[test]
    fn episodes_sample_within_the_ranges_and_are_reproducible() {
        let home = ee_position(&HOME_Q_RAD);
        for seed in 0..50 {
            let (a, b) = (Episode::new(seed), Episode::new(seed));
            assert_eq!(a.q_rad, b.q_rad);
            assert_eq!(a.object_m, b.object_m);
            for k in 0..3 {
                let off = a.object_m[k] - home[k];
                assert!(off >= OBJECT_RANGE_M[k].0 && off < OBJECT_RANGE_M[k].1);
            }
        }
        assert_ne!(Episode::new(1).q_rad, Episode::new(2).q_rad);
    }

    #[test]
    fn execution_follows_the_adapter_and_emits_three_frames_per_decision() {
        let mut w = world();
        let mut ep = Episode::new(7);
        let mut chunks = vec![0.0f32; CANDIDATES * CHUNK_STEPS * ACTION_DIM];
        ep.candidates(CHUNK_STEPS, &mut chunks);
        let q0 = ep.q_rad;
        let predicted = w.predict(&ep, &chunks[..CHUNK_STEPS * ACTION_DIM]).unwrap();
        let mut frames = 0;
        let steps = ep.follow(&predicted, &mut w, |_, _| frames += 1);
        if !ep.done() {
            assert_eq!((frames, steps), (3, EXECUTED_STEPS));
            assert_eq!(ep.q_rad, predicted.q_rad[EXECUTED_STEPS - 1]);
        }
        assert_ne!(ep.q_rad, q0);
        assert_eq!(ep.decisions, 1);
    }

    #[test]
    fn the_base_policy_reaches_sometimes_and_misses_sometimes() {
        let mut w = world();
        let mut tracking = TrackingStats::default();
        let outcomes: Vec<bool> = (0..20)
            .map(|s| {
                run_local(&mut w, None, 1000 + s, &mut tracking, |_, _| 0)
                    .unwrap()
                    .0
                    .outcome
                    .unwrap()
                    .reached()
            })
            .collect();
        let hits = outcomes.iter().filter(|r| **r).count();
        // The README measures 33.5 % for the base policy; 20 episodes land well inside (1, 19).
        assert!((1..=19).contains(&hits), "{hits}/20");
        // Following the predictions themselves: no gap.
        assert_eq!(tracking.max_gap_rad, 0.0);
    }

    /// The README's ceiling: best-of-4 scored with the true dynamics reaches 95.0 %. Choosing
    /// by the closest approach over the executed steps (the success criterion itself) must land
    /// there too, far above the base policy: if the candidates were narrower than the README's
    /// (bias, random walk) or the dynamics differed, the ceiling would drop towards the base rate
    /// and planning could not gain what the reference measured.
    #[test]
    fn the_oracle_best_of_four_reaches_the_readme_ceiling() {
        let (mut w, mut truth) = (world(), world());
        let mut tracking = TrackingStats::default();
        let chunk_len = CHUNK_STEPS * ACTION_DIM;
        let (mut oracle, mut base, n) = (0, 0, 60);
        for seed in 1000..1000 + n {
            let (ep, _) = run_local(&mut w, None, seed, &mut tracking, |ep, chunks| {
                let mut closest = [f64::INFINITY; CANDIDATES];
                for (c, d) in closest.iter_mut().enumerate() {
                    let steps = truth
                        .predict(ep, &chunks[c * MAX_CHUNK_STEPS * ACTION_DIM..][..chunk_len])
                        .unwrap();
                    for q in &steps.q_rad {
                        *d = d.min(distance(&ee_position(q), &ep.object_m));
                    }
                }
                (0..CANDIDATES)
                    .min_by(|a, b| closest[*a].total_cmp(&closest[*b]))
                    .unwrap()
            })
            .unwrap();
            oracle += ep.outcome.unwrap().reached() as usize;
            let (ep, _) = run_local(&mut w, None, seed, &mut tracking, |_, _| 0).unwrap();
            base += ep.outcome.unwrap().reached() as usize;
        }
        // 95 % of 60 is 57; P(≤ 51 | p = 0.95) < 0.5 %. Here 58/60 (seeds 1000–1199: 191/200).
        assert!(oracle >= 52, "oracle {oracle}/{n}, base {base}/{n}");
        // The base policy: 39.4 % of 2 400 seeds here, 33.5 % in the README; 28/60 on these.
        assert!((12..=36).contains(&base), "base {base}/{n}");
    }

    /// The daemon's executor for the reach demo's configuration at `time_scale`.
    fn arm(time_scale: u64) -> LocalSetpoints {
        let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
        let dir =
            std::env::temp_dir().join(format!("reach-arm-{}-{time_scale}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let demo = crate::reach::demo::ReachDemo {
            weaverd: "weaverd".into(),
            episodes: 1,
            seed: 0,
            alignment: "training".into(),
            out: dir.clone(),
            reach_dir: root.join("../../shared/reach-world"),
            adapter: root.join("assets/weaver-action-adapter/model2_15_14.pth"),
            deadline_s: 1.0,
            threads: 1,
            time_scale,
        };
        let path = dir.join("weaverd-reach.toml");
        std::fs::write(&path, crate::reach::demo::daemon_config(&demo, &dir)).unwrap();
        let arm = LocalSetpoints::from_config(&path).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        arm
    }

    #[test]
    fn at_the_demo_time_scale_the_setpoints_pass_through_the_adapter_predictions() {
        let mut w = world();
        let mut slow = arm(crate::reach::demo::DEFAULT_TIME_SCALE);
        let mut real = arm(1);
        let (mut at_demo, mut at_15hz) = (TrackingStats::default(), TrackingStats::default());
        for seed in 1000..1012 {
            run_local(&mut w, Some(&mut slow), seed, &mut at_demo, |_, _| 0).unwrap();
            run_local(&mut w, Some(&mut real), seed, &mut at_15hz, |_, _| 0).unwrap();
        }
        assert!(at_demo.steps > 200, "{at_demo:?}");
        assert!(
            at_demo.max_gap_rad <= TRACKING_TOLERANCE_RAD
                && at_demo.mean_gap_rad() <= TRACKING_MEAN_TOLERANCE_RAD,
            "demo clock: {at_demo:?}"
        );
        // At the real 15 Hz the limits cannot follow the predictions from rest: the arm lags.
        assert!(at_15hz.mean_gap_rad() > 0.05, "15 Hz: {at_15hz:?}");
    }
}
