//! In-process planner harness for the safety tests: a scripted compute backend (scores, NaN
//! scores, panics), a recording executor, a capturing decision sink, and message builders for a
//! tiny layout. No model, no iceoryx2: what is tested is the planner's intake and decision path.
#![allow(dead_code)]

use core::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::Duration;

use daemon::planner::backend::{BackendError, PlanBackend, PlanJob, PlanResult};
use daemon::planner::cycle::{Planner, PlannerSettings};
use daemon::planner::handoff::ComputeHandle;
use daemon::planner::outbox::{DecisionInfo, DecisionObserver, DecisionSink, DecisionStamp};
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::limits::{ACTION_DIM, ARM_JOINTS, STATE_DIM};
use shm_types::wire::WireMessage;
use shm_types::{
    CandidateBatch, LatentFrame, PlanDecision, RobotState, SetpointTrajectory, TaskEmbedding,
};
use weaver_decision::executor::{ChunkExecutor, ExecuteError};
use weaver_decision::layout::{PlanLayout, ADAPTER_FRAMES};

pub const INSTRUCTION: u64 = 7;

/// A pose inside the Franka Panda joint limits (its "ready" pose) [rad]: frames and robot states
/// report it, so the executor's trajectories pass the daemon's own trajectory check.
pub const READY_Q: [f64; ARM_JOINTS] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];

pub fn layout() -> PlanLayout {
    PlanLayout {
        views: 1,
        tokens_per_view: 4,
        features_per_token: 2,
        memory_frames: 2,
        memory_stride: 1,
        history_frames: 1,
        horizon_frames: 1,
        task_dim: 4,
        max_candidates: 4,
    }
}

/// What the scripted backend does with the next job.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Script {
    /// Finite advantages, the last candidate best.
    Score = 0,
    /// Advantages with a NaN (a model whose weights or numerics went bad).
    NaN = 1,
    /// Panics inside `plan`.
    Panic = 2,
    /// +inf advantage on the best candidate.
    Inf = 3,
    /// Computes until cancelled (a job still in flight when the daemon stops).
    Stall = 4,
    /// Ignores its cancel (a hung backend call): the next job switches the script to `Hung`
    /// and stays in `plan` until the script is changed.
    Hang = 5,
    /// A job is inside its hang (set by the backend).
    Hung = 6,
    /// This job computes until cancelled, the next ones score (`Score`).
    StallOnce = 7,
}

pub struct ScriptedBackend {
    pub script: Arc<AtomicU8>,
}

impl PlanBackend for ScriptedBackend {
    fn model_id(&self) -> [u8; 32] {
        [3; 32]
    }
    fn default_steps(&self) -> usize {
        1
    }
    fn plan(
        &mut self,
        job: &PlanJob,
        cancel: &AtomicBool,
        out: &mut PlanResult,
    ) -> Result<(), BackendError> {
        if self.script.load(Ordering::Acquire) == Script::Hang as u8 {
            self.script.store(Script::Hung as u8, Ordering::Release);
            while self.script.load(Ordering::Acquire) == Script::Hung as u8 {
                std::thread::sleep(Duration::from_millis(1));
            }
            return Err(BackendError::Cancelled);
        }
        let script = self.script.load(Ordering::Acquire);
        if script == Script::StallOnce as u8 {
            self.script.store(Script::Score as u8, Ordering::Release);
        }
        if script == Script::Stall as u8 || script == Script::StallOnce as u8 {
            while !cancel.load(Ordering::Acquire) {
                std::thread::sleep(Duration::from_millis(1));
            }
            return Err(BackendError::Cancelled);
        }
        let b = job.candidates;
        out.candidates = b;
        out.scored_frames = 2;
        for c in 0..b {
            out.advantages[c] = c as f32;
        }
        out.best = b - 1;
        match self.script.load(Ordering::Acquire) {
            1 => out.advantages[0] = f32::NAN,
            2 => panic!("injected compute fault"),
            3 => out.advantages[b - 1] = f32::INFINITY,
            _ => {}
        }
        out.compute_start_ns = 1;
        out.compute_end_ns = 2;
        Ok(())
    }
}

/// Executor that holds still at the start state for 4 samples (a valid trajectory: inside the
/// limits, at rest) and holds with one sample; it counts what it was asked to execute. Like the
/// real executor it activates on its previous trajectory's 1 ms grid (the first instant at or
/// after the one asked for): off it, within three periods of that one's end, the plugin (and the
/// self-check) refuses it `OffGrid`.
#[derive(Default)]
pub struct RecordingExecutor {
    pub trajectories: usize,
    pub holds: usize,
    /// The last trajectory's activation [ns], until `forget_previous`.
    last_activation_ns: Option<u64>,
}

impl RecordingExecutor {
    const PERIOD_NS: u64 = 1_000_000;

    fn on_grid(&mut self, activation_ns: u64) -> u64 {
        let t = on_grid(self.last_activation_ns, Self::PERIOD_NS, activation_ns);
        self.last_activation_ns = Some(t);
        t
    }
}

/// `activation_ns` moved onto the grid of a trajectory activated at `last_ns` with `period_ns`
/// (the first instant at or after it, never before `last_ns`), as the real executor activates;
/// itself without one.
pub fn on_grid(last_ns: Option<u64>, period_ns: u64, activation_ns: u64) -> u64 {
    match last_ns {
        Some(last) => last + activation_ns.saturating_sub(last).div_ceil(period_ns) * period_ns,
        None => activation_ns,
    }
}

/// `n` samples at rest at `start` from `activation_ns`, `period_ns` apart: the test executors'
/// trajectories and holds.
pub fn at_rest(
    start: &[f32; STATE_DIM],
    activation_ns: u64,
    period_ns: u64,
    n: usize,
    out: &mut SetpointTrajectory,
) {
    out.activation_ns = activation_ns;
    out.period_ns = period_ns;
    out.n_samples = n as u32;
    for k in 0..n {
        for (p, s) in out.positions[k * 8..(k + 1) * 8].iter_mut().zip(start) {
            *p = *s as f64;
        }
        out.velocities[k * 8..(k + 1) * 8].fill(0.0);
    }
}

impl ChunkExecutor for RecordingExecutor {
    fn wm_actions(
        &mut self,
        _batch: &CandidateBatch,
        _candidate: usize,
        _start: &[f32; STATE_DIM],
        out: &mut [[f32; STATE_DIM]; ADAPTER_FRAMES],
    ) -> Result<(), ExecuteError> {
        *out = [[0.0; STATE_DIM]; ADAPTER_FRAMES];
        Ok(())
    }
    fn trajectory(
        &mut self,
        batch: &CandidateBatch,
        candidate: usize,
        start: &[f32; STATE_DIM],
        activation_ns: u64,
        out: &mut SetpointTrajectory,
    ) -> Result<usize, ExecuteError> {
        self.trajectories += 1;
        let _ = (batch, candidate);
        at_rest(start, self.on_grid(activation_ns), Self::PERIOD_NS, 4, out);
        Ok(9)
    }
    fn hold(&mut self, start: &[f32; STATE_DIM], activation_ns: u64, out: &mut SetpointTrajectory) {
        self.holds += 1;
        at_rest(start, self.on_grid(activation_ns), Self::PERIOD_NS, 1, out);
    }
    fn forget_previous(&mut self) {
        self.last_activation_ns = None;
    }
}

/// Captures every published decision.
pub struct Capture {
    pub decisions: Vec<Box<PlanDecision>>,
    /// How long each send takes on the sink's clock [ns] (a slow shared-memory peer, a
    /// preempted I/O thread): the publication is stamped that much after it began.
    pub send_delay_ns: u64,
}

impl DecisionSink for Capture {
    fn publish(&mut self, d: &mut PlanDecision) -> Option<u64> {
        let now = shm_types::services::monotonic_ns() + self.send_delay_ns;
        d.published_ns = now;
        d.header.stamp_ns = now;
        let mut copy = PlanDecision::boxed_zeroed();
        *copy = *d;
        self.decisions.push(copy);
        Some(now)
    }
}

/// Counts decision records (and late ones).
#[derive(Default)]
pub struct Records {
    pub decisions: usize,
    pub late: usize,
    /// `DecisionInfo::staged` of every record, in order.
    pub staged: Vec<Option<daemon::planner::outbox::StagedContext>>,
    /// (published reason, built reason, built candidate) of every record, in order.
    pub choices: Vec<(u32, u32, u32)>,
    /// `DecisionInfo::motion` of every record, in order.
    pub motions: Vec<weaver_log::MotionRecord>,
}

impl DecisionObserver for Records {
    fn on_decision(&mut self, info: &DecisionInfo<'_>) {
        self.staged.push(info.staged);
        self.motions.push(info.motion);
        self.choices.push((
            info.decision.reason,
            info.built.reason,
            info.built.chosen_index,
        ));
        if info.late {
            self.late += 1;
        } else {
            self.decisions += 1;
        }
    }
}

/// A publisher on the test's own clock: the planner reads `now_ns`, and every send takes
/// `send_ns` of it (the build-and-send cost, injected; no wall time involved).
pub struct ClockSink {
    pub now_ns: u64,
    pub send_ns: u64,
    /// Each send moves the clock on by `send_ns` (sends back to back queue up on it).
    pub sends_take_time: bool,
    pub decisions: Vec<Box<PlanDecision>>,
}

impl ClockSink {
    pub fn at(now_ns: u64) -> Self {
        Self {
            now_ns,
            send_ns: 0,
            sends_take_time: false,
            decisions: Vec::new(),
        }
    }
}

impl DecisionSink for ClockSink {
    fn publish(&mut self, d: &mut PlanDecision) -> Option<u64> {
        let t = self.now_ns + self.send_ns;
        if self.sends_take_time {
            self.now_ns = t;
        }
        d.published_ns = t;
        d.header.stamp_ns = t;
        let mut copy = PlanDecision::boxed_zeroed();
        *copy = *d;
        self.decisions.push(copy);
        Some(t)
    }

    fn now_ns(&self) -> u64 {
        self.now_ns
    }
}

pub struct Harness {
    pub planner: Planner<RecordingExecutor>,
    pub script: Arc<AtomicU8>,
    pub sink: Capture,
    pub records: Records,
}

pub fn settings() -> PlannerSettings {
    PlannerSettings {
        margin_ns: 1_000_000,
        max_frame_age_ns: 60_000_000_000,
        max_robot_state_age_ns: 60_000_000_000,
        max_deadline_ahead_ns: 10_000_000_000,
        advantage_threshold: None,
        allow_degrade: false,
        action_alignment: Default::default(),
        state_mean: [0.0; STATE_DIM],
        state_std: [1.0; STATE_DIM],
        stamp: DecisionStamp {
            model_id: [3; 32],
            base_seed: 1,
            denoise_steps: 1,
            horizon_frames: 1,
            activation_delay_ns: 2_000_000,
        },
    }
}

impl Default for Harness {
    fn default() -> Self {
        Self::new()
    }
}

impl Harness {
    pub fn new() -> Self {
        Self::with_settings(settings())
    }

    pub fn with_settings(settings: PlannerSettings) -> Self {
        let script = Arc::new(AtomicU8::new(Script::Score as u8));
        let backend = ScriptedBackend {
            script: script.clone(),
        };
        let compute =
            ComputeHandle::spawn(backend, PlanJob::new(&layout()), || Box::new(|| {})).unwrap();
        let planner = Planner::new(
            layout(),
            settings,
            compute,
            RecordingExecutor::default(),
            now(),
        );
        Self {
            planner,
            script,
            sink: Capture {
                decisions: Vec::new(),
                send_delay_ns: 0,
            },
            records: Records::default(),
        }
    }

    pub fn set_script(&self, s: Script) {
        self.script.store(s as u8, Ordering::Release);
    }

    /// Task + frames 1..=n, all accepted.
    pub fn context(&mut self, frames: u64) {
        self.planner.on_task(&task(), now()).unwrap();
        for seq in 1..=frames {
            self.planner.on_frame(&frame(seq, now()), 1, now()).unwrap();
        }
    }

    pub fn batch(
        &mut self,
        b: &CandidateBatch,
        origin: u64,
    ) -> Result<(), shm_types::ValidationError> {
        self.planner
            .on_batch(b, origin, now(), &mut self.sink, &mut self.records)
    }

    /// Pumps until `n` decisions have been published in total (bounded: 10 s).
    pub fn until_decisions(&mut self, n: usize) -> &PlanDecision {
        for _ in 0..10_000 {
            if self.sink.decisions.len() >= n {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
            self.planner.pump(now(), &mut self.sink, &mut self.records);
        }
        assert!(
            self.sink.decisions.len() >= n,
            "only {} decisions",
            self.sink.decisions.len()
        );
        &self.sink.decisions[n - 1]
    }

    pub fn last(&self) -> &PlanDecision {
        self.sink.decisions.last().expect("a decision")
    }
}

pub fn now() -> u64 {
    shm_types::services::monotonic_ns()
}

pub fn frame(seq: u64, stamp_ns: u64) -> Box<LatentFrame> {
    let mut f = LatentFrame::boxed_zeroed();
    f.header = MessageHeader::new(MessageKind::LatentFrame, seq, stamp_ns);
    f.n_views = 1;
    f.tokens_per_view = 4;
    f.features_per_token = 2;
    for (s, q) in f.state.iter_mut().zip(READY_Q) {
        *s = q as f32;
    }
    f.state[ARM_JOINTS] = 0.7;
    for k in 0..8 {
        f.latents[k] = (seq + k as u64) as f32 * 0.01;
    }
    f
}

pub fn task() -> Box<TaskEmbedding> {
    let mut t = TaskEmbedding::boxed_zeroed();
    t.header = MessageHeader::new(MessageKind::TaskEmbedding, 1, now());
    t.instruction_id = INSTRUCTION;
    t.text_len = 4;
    t.text[..4].copy_from_slice(b"pick");
    t.embedding_len = 4;
    t.embedding[..4].copy_from_slice(&[0.5, -0.5, 0.25, 0.0]);
    t
}

pub fn robot_state(seq: u64) -> Box<RobotState> {
    let mut r = RobotState::boxed_zeroed();
    r.header = MessageHeader::new(MessageKind::RobotState, seq, now());
    r.q[..ARM_JOINTS].copy_from_slice(&READY_Q);
    // Commanded where it is measured: an arm that tracks exactly.
    r.commanded_q = r.q;
    // The frames' gripper: the recording executor starts trajectories at the frame's state and
    // holds at the measured one, and a gripper step between the two is refused at the join.
    r.gripper = 0.7;
    r.commanded_gripper = 0.7;
    r
}

/// A valid batch conditioned on `frame_seq`, stamped now, deadline `deadline_in_ns` ahead.
pub fn batch(
    seq: u64,
    frame_seq: u64,
    candidates: usize,
    deadline_in_ns: u64,
) -> Box<CandidateBatch> {
    let mut b = CandidateBatch::boxed_zeroed();
    let t = now();
    b.header = MessageHeader::new(MessageKind::CandidateBatch, seq, t);
    b.frame_seq = frame_seq;
    b.deadline_ns = t + deadline_in_ns;
    b.instruction_id = INSTRUCTION;
    b.n_candidates = candidates as u32;
    b.n_steps = 15;
    for c in 0..candidates {
        for k in 0..15 {
            let step = b.step_mut(c, k);
            for (j, v) in step.iter_mut().enumerate().take(ARM_JOINTS) {
                *v = 0.5 * ((c + k + j) as f32 * 0.7).sin();
            }
            step[ACTION_DIM - 1] = 0.2;
        }
    }
    b
}

/// Log lines written while `f` runs on this thread.
pub fn logged_lines(f: impl FnOnce()) -> Vec<String> {
    use std::sync::{Arc, Mutex};
    #[derive(Clone)]
    struct Buf(Arc<Mutex<Vec<u8>>>);
    impl std::io::Write for Buf {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    let buf = Buf(Arc::new(Mutex::new(Vec::new())));
    let writer = buf.clone();
    let subscriber = tracing_subscriber::fmt()
        .with_writer(move || writer.clone())
        .with_ansi(false)
        .finish();
    tracing::subscriber::with_default(subscriber, f);
    let text = String::from_utf8(buf.0.lock().unwrap().clone()).unwrap();
    text.lines().map(str::to_owned).collect()
}
