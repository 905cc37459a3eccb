//! The robot-side conversions the planner needs for whichever candidate it executes: the
//! WM actions that go into the history, and the setpoint trajectory the control loop follows
//! ([`ChunkExecutor`]); implemented over `weaver-motion` by [`AdapterExecutor`], configured by
//! the daemon configuration's `[adapter]` section ([`AdapterSection`]).

use std::path::{Path, PathBuf};

use serde::Deserialize;
use shm_types::limits::{ARM_JOINTS, MAX_CANDIDATES, MAX_CHUNK_STEPS, STATE_DIM};
use shm_types::{CandidateBatch, SetpointTrajectory};
use weaver_limits::limits::PlanningLimits;
use weaver_limits::safety::TrajectoryLimits;
use weaver_log::record::motion_kind;
use weaver_log::MotionRecord;
use weaver_motion::adapter::{
    ActionAdapter, AdapterError, AdapterOutput, ChunkView, RawState, STEPS_PER_FRAME,
};
use weaver_motion::command::{CommandConfig, CommandMode};
use weaver_motion::planner::SetpointPlanner;
use weaver_motion::smoothing::{SmoothingConfig, SmoothingError, SmoothingReport};

use crate::layout::ADAPTER_FRAMES;

/// `[adapter]`: action adapter and command model.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdapterSection {
    /// Adapter weights (`model2_15_14.pth` torch zip or converted safetensors).
    pub weights: PathBuf,
    /// `reference-executor` (target = q + 0.2·clip(v)) or `adapter-positions`.
    #[serde(default = "default_command_mode")]
    pub command_mode: String,
    /// Per-15 Hz-step joint delta limit [rad].
    #[serde(default = "default_step_delta")]
    pub max_step_delta_rad: f64,
    /// Setpoint period [ns].
    #[serde(default = "default_period")]
    pub setpoint_period_ns: u64,
    /// Scale applied to the Franka velocity/acceleration/jerk limits (0 < s ≤ 1).
    #[serde(default = "default_limit_scale")]
    pub limit_scale: f64,
    /// Spacing of the joint targets in trajectory time [ns]: one policy control step (15 Hz:
    /// 66 666 667). A lockstep simulation may slow its robot's clock down (a multiple of the
    /// 15 Hz step) so that the limits can realise targets a real arm could not reach from rest.
    #[serde(default = "default_control_step")]
    pub control_step_ns: u64,
    /// The robot is a lockstep simulation that takes each setpoint at the trajectory's own
    /// period (the reach demo's slowed clock), not the control-loop plugin, whose default limits
    /// (the C ABI takes no configuration) accept one period only: without it, a
    /// `setpoint_period_ns` other than that one is a configuration error.
    #[serde(default)]
    pub simulated_clock: bool,
    /// Control steps of each chosen chunk the trajectory executes (the reference executes 9 of
    /// the policy's 15: three 5 Hz WM frames). It must be 3 × `[planner] horizon_frames`: the
    /// advantage scores the imagined frames, so scoring more than are executed ranks motion
    /// that never happens, and fewer ignores motion that does.
    #[serde(default = "default_executed_steps")]
    pub executed_steps: usize,
}

fn default_executed_steps() -> usize {
    CommandConfig::default().max_steps
}

fn default_command_mode() -> String {
    "reference-executor".into()
}
fn default_step_delta() -> f64 {
    0.2
}
fn default_period() -> u64 {
    1_000_000
}
fn default_limit_scale() -> f64 {
    1.0
}
fn default_control_step() -> u64 {
    SmoothingConfig::default().control_step_ns
}

/// A setting out of range: the configuration key and what it must be.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct SettingError {
    pub field: &'static str,
    pub message: String,
}

impl SettingError {
    fn new(field: &'static str, message: &str) -> Self {
        Self {
            field,
            message: message.into(),
        }
    }
}

impl AdapterSection {
    /// Range checks of every `[adapter]` setting; the error names the key.
    pub fn check(&self) -> Result<(), SettingError> {
        let a = self;
        if !matches!(
            a.command_mode.as_str(),
            "reference-executor" | "adapter-positions"
        ) {
            return Err(SettingError::new(
                "adapter.command_mode",
                "must be reference-executor or adapter-positions",
            ));
        }
        if !(a.max_step_delta_rad.is_finite() && a.max_step_delta_rad > 0.0) {
            return Err(SettingError::new(
                "adapter.max_step_delta_rad",
                "must be > 0",
            ));
        }
        if !(100_000..=100_000_000).contains(&a.setpoint_period_ns) {
            return Err(SettingError::new(
                "adapter.setpoint_period_ns",
                "must be 0.1 ms ..= 100 ms",
            ));
        }
        if !(a.limit_scale > 0.0 && a.limit_scale <= 1.0) {
            return Err(SettingError::new(
                "adapter.limit_scale",
                "must be in (0, 1]",
            ));
        }
        if !(1..=weaver_motion::adapter::CHUNK_STEPS).contains(&a.executed_steps) {
            return Err(SettingError::new(
                "adapter.executed_steps",
                "must be 1..=15 (the adapter's chunk)",
            ));
        }
        // The executed targets of one chunk, and the stop after them, must fit in one trajectory.
        let executed = a.executed_steps as u64;
        let samples = a.control_step_ns.saturating_mul(executed) / a.setpoint_period_ns.max(1);
        if a.control_step_ns < a.setpoint_period_ns
            || samples >= shm_types::limits::MAX_SETPOINT_SAMPLES as u64 * 9 / 10
        {
            return Err(SettingError {
                field: "adapter.control_step_ns",
                message: format!(
                    "must be >= setpoint_period_ns, and executed_steps ({}) steps must span < 90 % of the 1024 setpoint samples",
                    a.executed_steps
                ),
            });
        }
        Ok(())
    }
}

/// Why an executor could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ExecutorError {
    /// The adapter weights or norm stats did not load.
    #[error("action adapter: {0}")]
    Adapter(String),
    /// The smoother refused its configuration.
    #[error("setpoint generator: {0}")]
    Smoothing(String),
}

/// Why a candidate could not be converted (its WM actions) or planned (its setpoints). `Copy`:
/// it is built on the I/O thread for every unplannable choice, so it carries no heap data
/// (its `Display` formats only where it is logged).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ExecuteError {
    /// The adapter refused a conversion argument (a count, a slice length, a non-finite value).
    #[error("action adapter input: {field} ({value})")]
    AdapterInput { field: &'static str, value: usize },
    /// The smoother produced no trajectory (see [`SmoothingError`]).
    #[error("setpoints: {0}")]
    Smoothing(#[from] SmoothingError),
    /// The smoother kept none of the chunk's targets (only a stop passed the validator): the
    /// candidate is not what is executed.
    #[error("setpoints: none of the chunk's {n_targets} targets could be planned")]
    NoTargetKept { n_targets: usize },
}

impl From<AdapterError> for ExecuteError {
    /// The conversion-time variants, without their heap parts (the loading variants cannot
    /// occur in a conversion).
    fn from(e: AdapterError) -> Self {
        let (field, value) = match e {
            AdapterError::CountOutOfRange { field, value, .. } => (field, value),
            AdapterError::SliceTooShort { field, found, .. } => (field, found),
            AdapterError::NonFiniteInput { field, index } => (field, index),
            _ => ("adapter", 0),
        };
        Self::AdapterInput { field, value }
    }
}

/// How the frames that follow a published decision relate to its execution: what the context's
/// action history needs to label them (see the daemon's `planner::executed`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExecutionClock {
    /// Trajectory time of one WM frame of a chunk, 3 control steps [ns].
    pub frame_period_ns: u64,
    /// The normalised WM action `[8]` of a frame in which the arm did not move.
    pub no_motion: [f32; STATE_DIM],
    /// The robot is a lockstep simulation: it publishes the frames of each executed chunk in
    /// order after the decision, stamped by wall clock, which says nothing of the trajectory's
    /// time. With the control-loop plugin (false) a frame's capture stamp places it on the
    /// trajectory's clock.
    pub lockstep: bool,
}

impl Default for ExecutionClock {
    /// The 15 Hz control step, zeros for no motion (an executor without norm stats), real clock.
    fn default() -> Self {
        Self {
            frame_period_ns: 3 * default_control_step(),
            no_motion: [0.0; STATE_DIM],
            lockstep: false,
        }
    }
}

/// Converts a chosen candidate into what is executed and remembered.
pub trait ChunkExecutor {
    /// Normalised WM actions `[5][8]` of `candidate`, starting from the raw `start_state`.
    fn wm_actions(
        &mut self,
        batch: &CandidateBatch,
        candidate: usize,
        start_state: &[f32; STATE_DIM],
        out: &mut [[f32; STATE_DIM]; ADAPTER_FRAMES],
    ) -> Result<(), ExecuteError>;

    /// Setpoints for executing `candidate`, activated at `activation_ns`, continuous with the
    /// previously issued trajectory; returns how many of the chunk's control steps it executes
    /// (the targets kept). An error when none could be planned, or only a stop that keeps none
    /// of the candidate's targets ([`ExecuteError::NoTargetKept`]): the candidate is then not
    /// executed (the caller sends a hold).
    fn trajectory(
        &mut self,
        batch: &CandidateBatch,
        candidate: usize,
        start_state: &[f32; STATE_DIM],
        activation_ns: u64,
        out: &mut SetpointTrajectory,
    ) -> Result<usize, ExecuteError>;

    /// What the setpoint planner reported for the trajectory of the last [`Self::trajectory`]
    /// or [`Self::hold`] call, as the decision log records it; `None` when that call planned
    /// nothing (it failed) or this executor keeps no report (the caller then records the kind
    /// and the targets it knows).
    fn last_motion(&self) -> Option<MotionRecord> {
        None
    }

    /// How frames relate to this executor's trajectories (fixed for its life).
    fn execution_clock(&self) -> ExecutionClock {
        ExecutionClock::default()
    }

    /// A trajectory that holds the current commanded position from `activation_ns` (used when
    /// the batch itself is unusable).
    fn hold(
        &mut self,
        start_state: &[f32; STATE_DIM],
        activation_ns: u64,
        out: &mut SetpointTrajectory,
    );

    /// Period of the setpoints this executor writes [ns]; the daemon validates its own
    /// trajectories on this grid.
    fn setpoint_period_ns(&self) -> u64 {
        1_000_000
    }

    /// Forgets the previous trajectory: the next one starts at rest from the state it is given
    /// (the plugin refused or stopped executing the previous one). Executors that do not chain
    /// need nothing.
    fn forget_previous(&mut self) {}

    /// The next trajectory continues `to`, the one issued before the last (the plugin refused the
    /// last one and executes or holds `to`). False, changing nothing, when this executor does not
    /// hold `to` exactly (it does not chain, or it forgot it): the caller re-plans from the
    /// measured state instead.
    fn rewind(&mut self, _to: &SetpointTrajectory) -> bool {
        false
    }
}

/// Converts a candidate batch into each candidate's normalised WM actions (adapter §7.2).
pub fn adapt(
    adapter: &mut ActionAdapter,
    batch: &CandidateBatch,
    start_state: &[f32; STATE_DIM],
    out: &mut AdapterOutput,
) -> Result<(), String> {
    adapter
        .convert_batch(batch, &measured(start_state), out)
        .map_err(|e| e.to_string())
}

/// Executes candidates on the robot side: adapter (history actions) and the adapters crate's
/// setpoint planner (command model + Ruckig smoothing, continuous with the previous trajectory).
pub struct AdapterExecutor {
    adapter: ActionAdapter,
    adapted: AdapterOutput,
    follow_adapter: bool,
    setpoints: SetpointPlanner,
    /// `[adapter] simulated_clock`: see [`ExecutionClock::lockstep`].
    lockstep: bool,
    /// The report of the last trajectory planned ([`ChunkExecutor::last_motion`]).
    last_motion: Option<MotionRecord>,
}

/// A setpoint planner's report as the decision log records it.
pub fn motion_record(kind: u32, r: &SmoothingReport) -> MotionRecord {
    MotionRecord {
        activation_pushed_ns: r.activation_pushed_ns,
        kind,
        targets_used: r.targets_used as u32,
        targets_dropped: r.targets_dropped as u32,
        segments_replanned: r.segments_replanned as u32,
        validator_retries: r.validator_retries as u32,
        braked: r.braked as u32,
        joints_at_rest_sample: r.joints_at_rest_sample as u32,
        gripper_at_target: r.gripper_at_target as u32,
        position_clamped: r.guard.position_clamped,
        velocity_clamped: r.guard.velocity_clamped,
        acceleration_flagged: r.guard.acceleration_flagged,
        jerk_flagged: r.guard.jerk_flagged,
        reserved: [0; 2],
    }
}

impl AdapterExecutor {
    pub fn new(adapter: ActionAdapter, follow_adapter: bool, setpoints: SetpointPlanner) -> Self {
        Self {
            adapter,
            adapted: AdapterOutput::default(),
            follow_adapter,
            setpoints,
            lockstep: false,
            last_motion: None,
        }
    }

    /// The robot is a lockstep simulation (see [`ExecutionClock::lockstep`]).
    pub fn lockstep(mut self, lockstep: bool) -> Self {
        self.lockstep = lockstep;
        self
    }

    /// The executor of an `[adapter]` section with the norm stats at `norm_stats` (adapter,
    /// command model, smoother): what weaverd executes chosen candidates with.
    pub fn from_section(a: &AdapterSection, norm_stats: &Path) -> Result<Self, ExecutorError> {
        let adapter = ActionAdapter::from_files(&a.weights, norm_stats)
            .map_err(|e| ExecutorError::Adapter(e.to_string()))?;
        Self::from_section_with(a, adapter)
    }

    /// As [`Self::from_section`], with the adapter already loaded from the section's files: a
    /// daemon scores candidates and executes the chosen one with the same adapter, read once (a
    /// second read could find another file there, and the robot follow positions from an adapter
    /// the choice was not scored with).
    pub fn from_section_with(
        a: &AdapterSection,
        adapter: ActionAdapter,
    ) -> Result<Self, ExecutorError> {
        let follow_adapter = a.command_mode == "adapter-positions";
        let command = CommandConfig {
            mode: if follow_adapter {
                CommandMode::FollowAdapter
            } else {
                CommandMode::ReferenceExecutor
            },
            max_step_delta_rad: a.max_step_delta_rad,
            max_steps: a.executed_steps,
        };
        let mut limits = PlanningLimits::default();
        limits.velocity_scale *= a.limit_scale;
        limits.acceleration_scale *= a.limit_scale;
        limits.jerk_scale *= a.limit_scale;
        let setpoints = SetpointPlanner::new(
            command,
            SmoothingConfig {
                limits,
                period_ns: a.setpoint_period_ns,
                control_step_ns: a.control_step_ns,
                // Validated on the grid it writes (as the outbox's self-check does): the plugin's
                // default period range is the 1 kHz loop's only.
                validator: TrajectoryLimits::on_grid(a.setpoint_period_ns),
                ..SmoothingConfig::default()
            },
        )
        .map_err(|e| ExecutorError::Smoothing(e.to_string()))?;
        Ok(Self::new(adapter, follow_adapter, setpoints).lockstep(a.simulated_clock))
    }

    /// Adapts the candidates of `chunks` from `start_state` into `self.adapted`.
    fn convert(
        &mut self,
        chunks: ChunkView<'_>,
        start_state: &[f32; STATE_DIM],
    ) -> Result<(), ExecuteError> {
        self.adapter
            .convert(
                chunks,
                std::slice::from_ref(&measured(start_state)),
                &mut self.adapted,
            )
            .map_err(ExecuteError::from)
    }
}

/// Candidate `candidate` of `batch` (clamped to the batch, and to the wire's capacity whatever
/// the batch claims) as a one-candidate view.
fn one_candidate(batch: &CandidateBatch, candidate: usize) -> Result<ChunkView<'_>, ExecuteError> {
    let n = (batch.n_candidates as usize).clamp(1, MAX_CANDIDATES);
    let candidate = candidate.min(n - 1);
    let start = CandidateBatch::index(candidate, 0, 0);
    ChunkView::new(
        &batch.chunks[start..],
        1,
        batch.n_steps as usize,
        MAX_CHUNK_STEPS,
    )
    .map_err(ExecuteError::from)
}

/// The planner's raw state `[8]` (7 joints [rad], gripper closedness) as the measured state
/// the adapter and the setpoint planner start from.
pub fn measured(start_state: &[f32; STATE_DIM]) -> RawState {
    let mut q_rad = [0.0f64; ARM_JOINTS];
    for (q, s) in q_rad.iter_mut().zip(start_state.iter()) {
        *q = *s as f64;
    }
    RawState {
        q_rad,
        gripper: start_state[ARM_JOINTS] as f64,
    }
}

impl ChunkExecutor for AdapterExecutor {
    fn wm_actions(
        &mut self,
        batch: &CandidateBatch,
        candidate: usize,
        start_state: &[f32; STATE_DIM],
        out: &mut [[f32; STATE_DIM]; ADAPTER_FRAMES],
    ) -> Result<(), ExecuteError> {
        // Only the executed candidate: this runs on the I/O thread for fallbacks, inside the
        // deadline margin, so it must not pay for all B.
        let one = one_candidate(batch, candidate)?;
        self.convert(one, start_state)?;
        let actions = self.adapted.candidate_actions_norm(0);
        for (f, frame) in out.iter_mut().enumerate() {
            frame.copy_from_slice(&actions[f * STATE_DIM..(f + 1) * STATE_DIM]);
        }
        Ok(())
    }

    fn trajectory(
        &mut self,
        batch: &CandidateBatch,
        candidate: usize,
        start_state: &[f32; STATE_DIM],
        activation_ns: u64,
        out: &mut SetpointTrajectory,
    ) -> Result<usize, ExecuteError> {
        // The chosen candidate alone, as in `wm_actions`: the adapter converts each candidate
        // independently, so this is what converting all B gave for it, at 1/B of the cost on
        // the I/O thread.
        let one = one_candidate(batch, candidate)?;
        self.last_motion = None;
        if self.follow_adapter {
            self.convert(one, start_state)?;
        }
        let report = self.setpoints.plan(
            &one,
            &self.adapted,
            0,
            activation_ns,
            &measured(start_state),
            out,
        )?;
        if report.targets_used == 0 && report.targets_dropped > 0 {
            return Err(ExecuteError::NoTargetKept {
                n_targets: report.targets_dropped,
            });
        }
        self.last_motion = Some(motion_record(motion_kind::CHUNK, &report));
        Ok(report.targets_used)
    }

    fn last_motion(&self) -> Option<MotionRecord> {
        self.last_motion
    }

    fn execution_clock(&self) -> ExecutionClock {
        ExecutionClock {
            frame_period_ns: self
                .setpoints
                .generator()
                .config()
                .control_step_ns
                .saturating_mul(STEPS_PER_FRAME as u64),
            no_motion: self.adapter.norm_stats().no_motion_action_norm(),
            lockstep: self.lockstep,
        }
    }

    fn hold(
        &mut self,
        start_state: &[f32; STATE_DIM],
        activation_ns: u64,
        out: &mut SetpointTrajectory,
    ) {
        let at_rest = measured(start_state);
        let planned = self.setpoints.hold(activation_ns, &at_rest, out);
        self.last_motion = planned
            .as_ref()
            .ok()
            .map(|r| motion_record(motion_kind::HOLD, r));
        if planned.is_err() {
            // Cannot plan even a stop (inconsistent state): a single sample at the commanded (or
            // measured) position; the plugin holds it.
            let q = self
                .setpoints
                .commanded_state_at(activation_ns)
                .map_or(at_rest.q_rad, |s| s.q_rad);
            out.activation_ns = activation_ns;
            out.period_ns = self.setpoints.generator().config().period_ns;
            out.n_samples = 1;
            out.positions[..ARM_JOINTS].copy_from_slice(&q);
            out.positions[ARM_JOINTS] = at_rest.gripper;
            out.velocities[..ARM_JOINTS + 1].fill(0.0);
        }
    }

    fn setpoint_period_ns(&self) -> u64 {
        self.setpoints.generator().config().period_ns
    }

    fn forget_previous(&mut self) {
        self.setpoints.reset();
    }

    fn rewind(&mut self, to: &SetpointTrajectory) -> bool {
        self.setpoints.rewind(to)
    }
}
