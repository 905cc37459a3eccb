//! Preallocated buffers for one planning call: every activation, the KV cache, the sampler state
//! and the head outputs, sized once from (config, B_max, h_max). A call never allocates.
//!
//! Legend: D width, N tokens per frame, K views, P patches/view, F features/patch, n_s/n_a state
//! and action dims, M memory frames, n_h history frames, h imagined frames, T = n_h + h main frames,
//! Tp = M + n_h prefix frames, rows = frames in one pass × N.

use super::blocks::tile_max_rows;
use super::config::WM_MLP_HIDDEN;
use super::pool::{PerWorker, WorkerPool};
use super::WeaverModel;

/// Scratch of one worker: everything a tile or frame task needs beyond the shared buffers,
/// small enough to stay in cache between the fused steps.
#[derive(Debug)]
pub struct TileScratch {
    /// Normed rows [N][D] (a tile uses its first rows; decode a whole frame).
    pub h: Vec<f32>,
    /// FFN pre-activation of one (frame, column part) task [N][2·hidden / parts].
    pub ffn: Vec<f32>,
    /// Spatial attention scores [N][N].
    pub scores: Vec<f32>,
    /// Embedding MLP hidden [WM_MLP_HIDDEN].
    pub mlp: Vec<f32>,
}

/// The model sizes a workspace's buffers were derived from (`WeaverModel::shape_key`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShapeKey {
    pub(crate) width: usize,
    pub(crate) tokens_per_frame: usize,
    pub(crate) latent_per_frame: usize,
    pub(crate) views: usize,
    pub(crate) n_memory: usize,
    pub(crate) n_history: usize,
    pub(crate) n_states: usize,
    pub(crate) n_actions: usize,
    pub(crate) n_units: usize,
    pub(crate) ffn_hidden: usize,
    pub(crate) head_hidden: usize,
    /// (reward, critic) embedding widths E.
    pub(crate) head_embed: (usize, usize),
    pub(crate) task_dim: usize,
}

/// All mutable state of a planning call. `Send`: owned by the compute thread.
#[derive(Debug)]
pub struct Workspace {
    pub(crate) shape_key: ShapeKey,
    /// Largest batch B this workspace serves.
    pub b_max: usize,
    /// Largest imagined horizon h this workspace serves.
    pub h_max: usize,
    /// Whether buffers are large enough for the uncached path (B·(Tp+h) frames per pass).
    pub uncached: bool,
    pub(crate) max_frames: usize,
    /// Residual stream [rows][D].
    pub(crate) x: Vec<f32>,
    /// SPRINT encoder output kept for the fusion [rows][D].
    pub(crate) x_enc: Vec<f32>,
    /// `ln_f` output for the debugging tap [rows][D].
    pub(crate) h: Vec<f32>,
    /// FFN gated activation [rows][hidden].
    pub(crate) gated: Vec<f32>,
    /// q | k | v [rows][3D].
    pub(crate) qkv: Vec<f32>,
    /// Merged attention heads [rows][D].
    pub(crate) att: Vec<f32>,
    /// Threads of the pool and its per-worker scratch (rebuilt only when the count changes).
    pub(crate) pool: WorkerPool,
    pub(crate) scratch: PerWorker<TileScratch>,
    scratch_dims: (usize, usize, usize),
    /// Temporal KV cache of the prefix, [units][Tp][N][D] each, batch 1 (shared by all candidates).
    pub(crate) k_cache: Vec<f32>,
    pub(crate) v_cache: Vec<f32>,
    /// Temporal K/V of each candidate's own last prefix frame (`KvMode::WriteTail`),
    /// [units][B][N][D] each; empty unless [`Workspace::with_candidate_tails`].
    pub(crate) k_tail: Vec<f32>,
    pub(crate) v_tail: Vec<f32>,
    /// Staged per-frame inputs of one pass: latents [frames][K·P·F], states [frames][n_s],
    /// actions [frames][n_a], flow time [frames].
    pub(crate) st_lat: Vec<f32>,
    pub(crate) st_state: Vec<f32>,
    pub(crate) st_action: Vec<f32>,
    pub(crate) st_tau: Vec<f32>,
    /// Sampler state: latents [B][T][K·P·F], states [B][T][n_s].
    pub(crate) roll_lat: Vec<f32>,
    pub(crate) roll_state: Vec<f32>,
    /// Network velocity output of the last pass: [B][frames out][K·P·F], [B][frames out][n_s].
    pub(crate) vel_lat: Vec<f32>,
    pub(crate) vel_state: Vec<f32>,
    /// Head scratch: patch means [B·T][K·F], concat [B·T][(K+3)·E], hidden [B·T][hidden],
    /// actions of every main frame [B·T][n_a], task embedding [E] and its hidden [hidden].
    pub(crate) head_pool: Vec<f32>,
    pub(crate) head_z: Vec<f32>,
    pub(crate) head_hid: Vec<f32>,
    pub(crate) head_actions: Vec<f32>,
    pub(crate) head_task: Vec<f32>,
    pub(crate) head_task_hid: Vec<f32>,
    /// Scores [B][T].
    pub(crate) rewards: Vec<f32>,
    pub(crate) values: Vec<f32>,
    /// Advantage per candidate [B].
    pub(crate) advantages: Vec<f32>,
    /// Batch and horizon of the last completed call.
    pub(crate) last: (usize, usize),
}

impl Workspace {
    /// Size for the cached (production) path only.
    pub fn new(model: &WeaverModel, b_max: usize, h_max: usize) -> Self {
        Self::build(model, b_max, h_max, false)
    }

    /// Size for both the cached and the uncached path (the uncached one runs the whole
    /// sequence per candidate: tests, `weaver-golden`).
    pub fn with_uncached(model: &WeaverModel, b_max: usize, h_max: usize) -> Self {
        Self::build(model, b_max, h_max, true)
    }

    /// Adds the per-candidate tail K/V cache the cached path needs for
    /// `PlanInputs::last_history_actions` (the training action slots): [units][B_max][N][D]
    /// twice, as large as the prefix cache times B_max / (M + n_h), so only workspaces that plan
    /// with those slots carry it.
    pub fn with_candidate_tails(mut self, model: &WeaverModel) -> Self {
        let c = &model.cfg;
        let len = c.n_units * self.b_max * c.tokens_per_frame() * c.width;
        self.k_tail = vec![0.0; len];
        self.v_tail = vec![0.0; len];
        self
    }

    /// Whether [`Workspace::with_candidate_tails`] sized this workspace.
    pub fn has_candidate_tails(&self) -> bool {
        !self.k_tail.is_empty()
    }

    fn build(model: &WeaverModel, b_max: usize, h_max: usize, uncached: bool) -> Self {
        let c = &model.cfg;
        let (b_max, h_max) = (b_max.max(1), h_max.max(1));
        let (d, n, kpf) = (c.width, c.tokens_per_frame(), c.latent_per_frame());
        let tp = c.prefix_frames();
        let t_main = c.n_history + h_max;
        let mut max_frames = tp.max(b_max * h_max);
        if uncached {
            max_frames = max_frames.max(b_max * (tp + h_max));
        }
        let rows = max_frames * n;
        let scratch_dims = (d, n, c.ffn_hidden);
        let e = model
            .weights
            .reward
            .embed()
            .max(model.weights.critic.embed());
        let hid = c.head_hidden;
        let bt = b_max * t_main;
        let k = c.views.len();
        Self {
            shape_key: model.shape_key(),
            b_max,
            h_max,
            uncached,
            max_frames,
            x: vec![0.0; rows * d],
            x_enc: vec![0.0; rows * d],
            h: vec![0.0; rows * d],
            gated: vec![0.0; rows * c.ffn_hidden],
            qkv: vec![0.0; rows * 3 * d],
            att: vec![0.0; rows * d],
            pool: WorkerPool::new(1),
            scratch: worker_scratch(1, scratch_dims),
            scratch_dims,
            k_cache: vec![0.0; c.n_units * tp * n * d],
            v_cache: vec![0.0; c.n_units * tp * n * d],
            k_tail: Vec::new(),
            v_tail: Vec::new(),
            st_lat: vec![0.0; max_frames * kpf],
            st_state: vec![0.0; max_frames * c.n_states],
            st_action: vec![0.0; max_frames * c.n_actions],
            st_tau: vec![0.0; max_frames],
            roll_lat: vec![0.0; b_max * t_main * kpf],
            roll_state: vec![0.0; b_max * t_main * c.n_states],
            vel_lat: vec![0.0; b_max * t_main * kpf],
            vel_state: vec![0.0; b_max * t_main * c.n_states],
            head_pool: vec![0.0; bt * k * c.features],
            head_z: vec![0.0; bt * (k + 3) * e],
            head_hid: vec![0.0; bt * hid],
            head_actions: vec![0.0; bt * c.n_actions],
            head_task: vec![0.0; e],
            head_task_hid: vec![0.0; hid],
            rewards: vec![0.0; bt],
            values: vec![0.0; bt],
            advantages: vec![0.0; b_max],
            last: (0, 0),
        }
    }

    /// Rewards of the last call, [B][n_h + h] row-major.
    pub fn rewards(&self) -> &[f32] {
        &self.rewards[..self.last.0 * self.t_last()]
    }
    /// Critic values of the last call, [B][n_h + h].
    pub fn values(&self) -> &[f32] {
        &self.values[..self.last.0 * self.t_last()]
    }
    /// Advantages of the last call, [B].
    pub fn advantages(&self) -> &[f32] {
        &self.advantages[..self.last.0]
    }
    /// Imagined rollout latents of the last call, [B][n_h + h][K][P][F] (history slots = inputs).
    pub fn rollout_latents(&self) -> &[f32] {
        &self.roll_lat[..self.last.0 * self.t_last() * self.kpf()]
    }
    /// Imagined rollout states of the last call (normalised), [B][n_h + h][n_s].
    pub fn rollout_states(&self) -> &[f32] {
        &self.roll_state[..self.last.0 * self.t_last() * self.shape_key.n_states]
    }
    /// Velocities of the last uncached evaluation ([`super::evaluate_uncached`]),
    /// [B][n_h + h][K][P][F] and [B][n_h + h][n_s].
    pub fn velocities(&self) -> (&[f32], &[f32]) {
        let t = self.t_last();
        (
            &self.vel_lat[..self.last.0 * t * self.kpf()],
            &self.vel_state[..self.last.0 * t * self.shape_key.n_states],
        )
    }
    fn t_last(&self) -> usize {
        self.shape_key.n_history + self.last.1
    }
    fn kpf(&self) -> usize {
        self.shape_key.latent_per_frame
    }
}

impl Workspace {
    /// Replaces the pool's threads by new ones spawned from the calling thread, so they inherit
    /// its priority and CPU affinity (the daemon calls this on its compute thread). Allocates;
    /// call before the hot path.
    pub fn respawn_pool(&mut self) {
        let threads = self.pool.threads();
        self.pool = WorkerPool::new(1);
        self.pool = WorkerPool::new(threads);
    }

    /// Makes the pool run `threads` threads (0 = one per CPU). Spawns and allocates only when
    /// the count changes, so calls at a fixed thread count stay allocation-free.
    pub fn set_threads(&mut self, threads: usize) {
        let threads = resolve_threads(threads);
        if self.pool.threads() != threads {
            self.pool = WorkerPool::new(threads);
            self.scratch = worker_scratch(threads, self.scratch_dims);
        }
    }

    /// Threads the pool runs now.
    pub fn threads(&self) -> usize {
        self.pool.threads()
    }
}

/// Most threads a planning call may ask for (0 = one per CPU, resolved below this too): each
/// is an OS thread with its own scratch, and a count beyond any machine's cores buys nothing.
pub const MAX_THREADS: usize = 256;

/// `threads`, with 0 meaning one per CPU this process may run on ([`affinity_cpus`], asked
/// once per process: a planning call with `threads = 0` resolves the count each time).
pub fn resolve_threads(threads: usize) -> usize {
    static CPUS: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    if threads == 0 {
        *CPUS.get_or_init(|| affinity_cpus().min(MAX_THREADS))
    } else {
        threads
    }
}

/// CPUs in the calling thread's affinity mask (`sched_getaffinity`): where the pool's threads,
/// which inherit that mask, can run. `available_parallelism` also divides by a cgroup CPU quota,
/// which limits time, not the cores a region's tasks can run on at once.
pub fn affinity_cpus() -> usize {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: a zeroed cpu_set_t filled by sched_getaffinity for the calling thread.
        unsafe {
            let mut set: libc::cpu_set_t = core::mem::zeroed();
            if libc::sched_getaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &mut set) == 0 {
                return (libc::CPU_COUNT(&set) as usize).max(1);
            }
        }
    }
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn worker_scratch(workers: usize, (d, n, hidden): (usize, usize, usize)) -> PerWorker<TileScratch> {
    let tr = tile_max_rows(n);
    PerWorker::new(workers, || TileScratch {
        h: vec![0.0; n * d],
        ffn: vec![0.0; tr * 2 * hidden],
        scores: vec![0.0; n * n],
        mlp: vec![0.0; WM_MLP_HIDDEN],
    })
}
