//! The diagnostic's harness: the daemon's own [`Planner`] in-process (context ring, staging,
//! backend, outbox, executor; no iceoryx2), the reach world it plans for, and the re-run of a
//! decision's imagination on the job the planner staged (with the same model, seed and settings).

use core::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use daemon::config::DaemonConfig;
use daemon::planner::backend::PlanJob;
use daemon::planner::cycle::Planner;
use daemon::planner::handoff::ComputeHandle;
use daemon::planner::outbox::{DecisionInfo, DecisionObserver};
use daemon::planner::weaver::SamplerSettings;
use shm_types::limits::{ACTION_DIM, ARM_JOINTS, MAX_CHUNK_STEPS, STATE_DIM};
use shm_types::services::monotonic_ns;
use shm_types::wire::WireMessage;
use shm_types::{CandidateBatch, LatentFrame, PlanDecision, RobotState, TaskEmbedding};
use tools::reach::closed_loop::{
    batch_seq, fill_batch, fill_frame, fill_robot_state, INSTRUCTION_ID,
};
use tools::reach::demo::{daemon_config, load_task, ReachDemo};
use tools::reach::episode::{Episode, ReachWorld, CANDIDATES};
use tools::reach::render::FRAME_LATENTS;
use tools::reach::robot::{execute_decision, TrackingStats};
use weaver_decision::alignment::{imagine_aligned, ActionAlignment, AlignedScores, AlignedScratch};
use weaver_decision::executor::AdapterExecutor;
use weaver_decision::layout::{normalise_state, ADAPTER_FRAMES};
use weaver_limits::limits::{JointLimits, PlanningLimits};
use weaver_model::{GroupControl, PlanInputs, PlanSettings, WeaverModel, Workspace};

use crate::LastDecision;

/// The staged job and result of the last computed decision (copied out of the observer).
#[derive(Clone)]
pub(super) struct Staged {
    pub(super) memory_latents: Vec<f32>,
    pub(super) memory_states: Vec<f32>,
    pub(super) history_latents: Vec<f32>,
    pub(super) history_states: Vec<f32>,
    pub(super) history_actions: Vec<f32>,
    pub(super) task: Vec<f32>,
    pub(super) seed: u64,
    pub(super) candidates: usize,
    pub(super) denoise_steps: usize,
    pub(super) advantages: Vec<f32>,
    pub(super) wm_actions: Vec<[[f32; STATE_DIM]; ADAPTER_FRAMES]>,
}

#[derive(Default)]
pub(super) struct Observer {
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

/// The action fed at the last imagined frame's slot. Under the training slots that is the
/// action *leaving* the last frame, a_h, which the reference planner never computes (it keeps
/// a₀ … a_{h−1}); a harness that shifts its actions by one slot may leave it zero (the
/// normalised mean action) instead. The daemon feeds the adapter's a_h. Under the reference
/// slots the last slot holds a_{h−1}, which every harness feeds: `Zero` changes nothing there.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum LastSlot {
    /// What the planner feeds.
    Planner,
    /// Zero (normalised: the mean action).
    Zero,
}

/// Per-candidate results of one re-run imagination: rewards and values `[B][n_h + h]`,
/// advantages `[B]`, imagined normalised states `[B][n_h + h][n_s]` (empty unless asked for).
pub(super) struct Scores {
    pub(super) rewards: Vec<f32>,
    pub(super) values: Vec<f32>,
    pub(super) advantages: Vec<f32>,
    pub(super) states: Vec<f32>,
}

/// The daemon's planner in-process, the reach world it plans for, and what the diagnostic
/// re-runs the model with; the wire messages are built in reused buffers, as the demo does.
pub(super) struct Rig {
    pub(super) planner: Planner<AdapterExecutor>,
    pub(super) world: ReachWorld,
    pub(super) model: Arc<WeaverModel>,
    pub(super) sampler: SamplerSettings,
    pub(super) state_mean: [f32; STATE_DIM],
    pub(super) state_std: [f32; STATE_DIM],
    pub(super) control_step_ns: u64,
    pub(super) ws: Workspace,
    pub(super) scratch: AlignedScratch,
    pub(super) hard: JointLimits,
    pub(super) planned: JointLimits,
    pub(super) sink: LastDecision,
    pub(super) obs: Observer,
    pub(super) frames: FrameLink,
    pub(super) robot: Box<RobotState>,
    pub(super) batch: Box<CandidateBatch>,
    pub(super) clean: Vec<f32>,
    /// The current decision's candidate chunks `[B][MAX_CHUNK_STEPS][ACTION_DIM]`.
    pub(super) chunks: Vec<f32>,
    pub(super) batch_seq: u64,
    pub(super) robot_seq: u64,
}

/// Camera frames to the planner: the episode's latents rendered into a reused message.
pub(super) struct FrameLink {
    frame: Box<LatentFrame>,
    latents: Vec<f32>,
    frame_seq: u64,
    /// Every frame sent in the current trial, oldest first (the reference's R): latents
    /// `[views][P][F]` and the raw state.
    pub(super) trial: Vec<(Vec<f32>, [f32; STATE_DIM])>,
}

impl FrameLink {
    /// Renders the episode's current frame and hands it to the planner.
    fn send(
        &mut self,
        planner: &mut Planner<AdapterExecutor>,
        world: &mut ReachWorld,
        ep: &mut Episode,
        trial_id: u64,
    ) -> Result<(), String> {
        ep.render(world, &mut self.latents);
        self.frame_seq += 1;
        fill_frame(
            &mut self.frame,
            ep,
            trial_id,
            self.frame_seq,
            monotonic_ns(),
            &self.latents,
        );
        self.trial.push((self.latents.clone(), self.frame.state));
        planner
            .on_frame(&self.frame, 1, monotonic_ns())
            .map_err(|e| format!("frame: {e:?}"))
    }
}

impl Rig {
    /// Loads the daemon's configuration for `demo` (written to its output folder), warms the
    /// backend and hands the planner the reach task.
    pub(super) fn new(demo: &ReachDemo) -> Result<Self, String> {
        std::fs::create_dir_all(&demo.out).map_err(|e| format!("{}: {e}", demo.out.display()))?;
        let config_path = demo.out.join("weaverd-reach-diagnose.toml");
        std::fs::write(&config_path, daemon_config(demo, &demo.out.join("mcap")))
            .map_err(|e| format!("{}: {e}", config_path.display()))?;
        let config = DaemonConfig::from_file(&config_path).map_err(|e| e.to_string())?;
        let mut loaded = daemon::app::load(config.clone()).map_err(|e| e.to_string())?;
        let settings = loaded.planner_settings();
        let layout = loaded.layout;
        daemon::app::warm_up(&mut *loaded.backend, &layout).map_err(|e| e.to_string())?;
        let compute =
            ComputeHandle::spawn(loaded.backend, PlanJob::new(&layout), || Box::new(|| {}))
                .map_err(|e| e.to_string())?;
        let mut planner = Planner::new(layout, settings, compute, loaded.executor, monotonic_ns());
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
        planner
            .on_task(&t, monotonic_ns())
            .map_err(|e| format!("task: {e:?}"))?;
        let world = ReachWorld::load(
            &demo.adapter,
            &demo.reach_dir.join("model/norm_stats_relabel.json"),
            &demo.reach_dir.join("texture.safetensors"),
        )?;
        let model = loaded.model.clone();
        let h = layout.horizon_frames;
        let scale = config.adapter.limit_scale;
        let defaults = PlanningLimits::default();
        let planned = PlanningLimits {
            velocity_scale: defaults.velocity_scale * scale,
            acceleration_scale: defaults.acceleration_scale * scale,
            jerk_scale: defaults.jerk_scale * scale,
            ..defaults
        }
        .planned()
        .ok_or("planned limits")?;
        Ok(Self {
            planner,
            world,
            ws: Workspace::new(&model, CANDIDATES, h).with_candidate_tails(&model),
            scratch: AlignedScratch::new(&model, CANDIDATES, h),
            model,
            sampler: loaded.sampler,
            state_mean: loaded.state_mean,
            state_std: loaded.state_std,
            control_step_ns: config.adapter.control_step_ns,
            hard: defaults.hard,
            planned,
            sink: LastDecision::new(),
            obs: Observer::default(),
            frames: FrameLink {
                frame: LatentFrame::boxed_zeroed(),
                latents: vec![0.0; FRAME_LATENTS],
                frame_seq: 0,
                trial: Vec::new(),
            },
            robot: RobotState::boxed_zeroed(),
            batch: CandidateBatch::boxed_zeroed(),
            clean: vec![0.0; FRAME_LATENTS],
            chunks: vec![0.0; CANDIDATES * MAX_CHUNK_STEPS * ACTION_DIM],
            batch_seq: 0,
            robot_seq: 0,
        })
    }

    /// The memory frames of the reference's rule R[max(0, head − (M − j)·t_mem)], j = 0 … M−1,
    /// from the frames this trial sent: latents `[M][views][P][F]` and normalised states `[M][8]`.
    /// `head` = |R| is what the reference planner uses (doc §4.1); its training used the
    /// index of the newest frame, |R| − 1.
    pub(super) fn memory_from_trial(&self, head: usize) -> (Vec<f32>, Vec<f32>) {
        let (m, stride) = (self.model.cfg.n_memory, self.model.cfg.t_memory);
        let (mut latents, mut states) = (Vec::new(), vec![0.0f32; m * STATE_DIM]);
        for j in 0..m {
            let index = head.saturating_sub((m - j) * stride);
            let (l, raw) = &self.frames.trial[index];
            latents.extend_from_slice(l);
            normalise_state(
                raw,
                &self.state_mean,
                &self.state_std,
                &mut states[j * STATE_DIM..(j + 1) * STATE_DIM],
            );
        }
        (latents, states)
    }

    pub(super) fn send_frame(&mut self, ep: &mut Episode, trial_id: u64) -> Result<(), String> {
        self.frames
            .send(&mut self.planner, &mut self.world, ep, trial_id)
    }

    /// The episode's measured state, moving at `dq_rad_s`, stamped `stamp_ns`.
    pub(super) fn send_robot_state(
        &mut self,
        ep: &Episode,
        dq_rad_s: &[f64; ARM_JOINTS],
        stamp_ns: u64,
    ) -> Result<(), String> {
        self.robot_seq += 1;
        fill_robot_state(&mut self.robot, ep, dq_rad_s, self.robot_seq, stamp_ns);
        self.planner
            .on_robot_state(&self.robot, 1, monotonic_ns())
            .map_err(|e| format!("robot state: {e:?}"))
    }

    /// Draws the decision's candidates, plans them and waits for the published decision; also
    /// returns the job the planner staged for it.
    pub(super) fn decide(
        &mut self,
        ep: &mut Episode,
    ) -> Result<(Box<PlanDecision>, Staged), String> {
        // Numbered by episode as the demo numbers them: the noise, and so the decision, of an
        // episode depend on its seed alone.
        self.batch_seq = batch_seq(ep.seed, ep.decisions).ok_or("seed too large")?;
        ep.candidates(MAX_CHUNK_STEPS, &mut self.chunks);
        let now = monotonic_ns();
        fill_batch(
            &mut self.batch,
            &self.chunks,
            self.batch_seq,
            self.frames.frame_seq,
            now,
            now + 60_000_000_000,
        );
        let before = self.sink.published;
        self.obs.staged = None;
        self.planner
            .on_batch(&self.batch, 1, now, &mut self.sink, &mut self.obs)
            .map_err(|e| format!("batch: {e:?}"))?;
        while self.sink.published == before {
            std::thread::sleep(Duration::from_millis(1));
            self.planner
                .pump(monotonic_ns(), &mut self.sink, &mut self.obs);
        }
        let d = self.sink.last.clone();
        let staged = self.obs.staged.take().ok_or_else(|| {
            format!(
                "decision {} was not computed: {:?}",
                d.batch_seq,
                d.reason()
            )
        })?;
        Ok((d, staged))
    }

    /// Re-runs the imagination of candidates `first .. first + n` of the staged job with the
    /// planner's model and settings under `seed` (`first = 0, n = B` and the job's seed is what
    /// the planner ran; the advantages must then be its own bit for bit).
    pub(super) fn score(
        &mut self,
        staged: &Staged,
        first: usize,
        n: usize,
        seed: u64,
        want_states: bool,
        last_slot: LastSlot,
    ) -> Result<Scores, String> {
        let (nh, h) = (self.model.cfg.n_history, self.sampler.horizon_frames);
        let (tf, ns) = (nh + h, self.model.cfg.n_states);
        let alignment = self.sampler.alignment;
        let mut candidate_actions = vec![0.0f32; n * h * STATE_DIM];
        for c in 0..n {
            for f in 0..h {
                candidate_actions[(c * h + f) * STATE_DIM..][..STATE_DIM]
                    .copy_from_slice(&staged.wm_actions[first + c][f]);
            }
        }
        let inputs = PlanInputs {
            memory_latents: &staged.memory_latents,
            memory_states: &staged.memory_states,
            history_latents: &staged.history_latents,
            history_states: &staged.history_states,
            history_actions: &staged.history_actions,
            task: &staged.task,
            candidate_actions: &candidate_actions,
            last_history_actions: None,
        };
        let fed = |c: usize, f: usize| {
            let mut a = [0.0f32; STATE_DIM];
            if f + 1 == tf && last_slot == LastSlot::Zero && alignment == ActionAlignment::Training
            {
                return a;
            }
            a.copy_from_slice(alignment.fed_action(
                &staged.history_actions,
                &staged.wm_actions[first + c],
                nh,
                f,
            ));
            a
        };
        let settings = PlanSettings {
            batch: n,
            horizon_frames: h,
            denoise_steps: staged.denoise_steps,
            stagger_width: self.sampler.stagger_width,
            schedule: self.sampler.schedule,
            use_kv_cache: true,
            threads: self.sampler.threads,
        };
        let mut s = Scores {
            rewards: vec![0.0; n * tf],
            values: vec![0.0; n * tf],
            advantages: vec![0.0; n],
            states: vec![0.0; if want_states { n * tf * ns } else { 0 }],
        };
        imagine_aligned(
            alignment,
            &self.model,
            &mut self.ws,
            &mut self.scratch,
            &inputs,
            &fed,
            seed,
            &settings,
            n,
            &AtomicBool::new(false),
            AlignedScores {
                rewards: &mut s.rewards,
                values: &mut s.values,
                advantages: &mut s.advantages,
                states: want_states.then_some(&mut s.states[..]),
            },
            &mut |_| GroupControl::Continue,
        )
        .map_err(|e| e.to_string())?;
        Ok(s)
    }

    /// The arm executes the decision's setpoints as in the demo; the frames it passes and its
    /// state once the trajectory is active go to the planner.
    pub(super) fn execute(
        &mut self,
        ep: &mut Episode,
        d: &PlanDecision,
        chosen: usize,
        trial_id: u64,
        tracking: &mut TrackingStats,
    ) -> Result<(), String> {
        let mut frame_error = None;
        let Self {
            planner,
            world,
            frames,
            chunks,
            control_step_ns,
            ..
        } = self;
        let (trace, executed) = execute_decision(
            world,
            ep,
            chunks,
            chosen.min(CANDIDATES - 1),
            Some((&d.trajectory, *control_step_ns)),
            tracking,
            |ep, world| {
                if let Err(e) = frames.send(planner, world, ep, trial_id) {
                    frame_error.get_or_insert(e);
                }
            },
        )?;
        if let Some(e) = frame_error {
            return Err(e);
        }
        let last = trace.steps.max(1) - 1;
        // A report one period after the activation reflects the command at it (the daemon reads
        // the lockstep arm's hold as the trajectory's only from then on).
        let active_from = d.trajectory.activation_ns + d.trajectory.period_ns;
        let mut stamp = monotonic_ns();
        while stamp < active_from {
            std::thread::sleep(Duration::from_nanos(active_from - stamp));
            stamp = monotonic_ns();
        }
        self.send_robot_state(ep, &executed.dq_rad_s[last], stamp)
    }
}
