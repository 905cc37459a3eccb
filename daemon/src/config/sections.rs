//! The TOML sections of `weaverd.toml` and their defaults.

use std::path::PathBuf;

use serde::Deserialize;

/// World-model files.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSection {
    /// Reference `config.yaml`.
    pub config: PathBuf,
    /// Weights (safetensors, reference state-dict names).
    pub weights: PathBuf,
    /// Reference-layout `norm_stats_relabel.json`.
    pub norm_stats: PathBuf,
    /// Compute backend: `cpu` (default) or `cuda` (a binary built with `--features cuda`).
    #[serde(default)]
    pub backend: ModelBackend,
    /// Numerics of the `cuda` backend: `bf16` (default; the reference's autocast) or `f32`.
    /// The CPU backend is always f32.
    #[serde(default)]
    pub precision: ModelPrecision,
}

/// `[model] backend`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelBackend {
    /// The CPU port (always built).
    #[default]
    Cpu,
    /// The CUDA backend (`weaver-cuda`, feature `cuda`).
    Cuda,
}

impl ModelBackend {
    /// Parse a `--backend` value.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda),
            other => Err(format!("unknown backend {other:?} (expected cpu or cuda)")),
        }
    }
    /// The name used in the config and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Cpu => "cpu",
            Self::Cuda => "cuda",
        }
    }
}

/// `[model] precision` (used by the `cuda` backend).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelPrecision {
    /// bf16 weights and GEMM inputs, f32 accumulation, norms and sampler state.
    #[default]
    Bf16,
    /// f32 throughout (matches the CPU fixtures).
    F32,
}

impl ModelPrecision {
    /// Parse a `--precision` value.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "bf16" => Ok(Self::Bf16),
            "f32" => Ok(Self::F32),
            other => Err(format!(
                "unknown precision {other:?} (expected bf16 or f32)"
            )),
        }
    }
}

/// Planning settings.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerSection {
    /// Candidates preallocated for (B_max ≤ 16).
    pub max_candidates: usize,
    /// Imagined frames h (reference planner: 3).
    pub horizon_frames: usize,
    /// Euler steps S (default 4: the reference planner's steering forces `val_steps = 4` for
    /// every checkpoint; a checkpoint config's own `val_steps`, 16 in the package config, is a
    /// training and evaluation setting the planner never uses).
    pub denoise_steps: usize,
    /// Schedule override (`linear`, `cosine`, `power`, `sigmoid`); `None` = config's.
    pub schedule: Option<String>,
    /// Stagger w, TOML key `stagger` (default 0: lockstep, which the reference planner's
    /// steering forces for every checkpoint over its `pyramid_stagger_width`).
    #[serde(rename = "stagger")]
    pub stagger_width: usize,
    /// Publish by `deadline − margin` whatever happens [ms].
    pub deadline_margin_ms: f64,
    /// A batch whose frame is older than this gets `FallbackNoContext` [ms].
    pub max_frame_age_ms: f64,
    /// A robot state older than this is refused on receipt (`stamp_too_old`), and while the
    /// newest one is older than this, nothing is planned: every decision carries no setpoints
    /// and a batch that would be planned gets `FallbackNoContext` [ms]. The control-loop plugin
    /// publishes every 10 ms: the default is twenty of its periods.
    pub max_robot_state_age_ms: f64,
    /// A batch whose deadline lies further ahead of its receipt than this is refused
    /// (`fallback_invalid_input`, error `deadline_too_far`) [ms]. On a robot set it to a little
    /// more than the policy's real deadline (the reference planner's window is 600 ms).
    pub max_deadline_ahead_ms: f64,
    /// Choose candidate 0 unless the best advantage beats it by more than this (off = `None`).
    pub advantage_threshold: Option<f32>,
    /// Allow fewer candidates: when the measured cost says the full batch cannot fit, and
    /// anytime planning (candidates imagined two at a time; the best of those scored is
    /// published when the next group would miss the deadline). Both depend on the machine's
    /// load, so with `false` a batch gets all its candidates scored or the deadline fallback.
    pub allow_degrade: bool,
    /// Base seed of the sampler noise; each decision's seed derives from it and the batch seq.
    pub noise_seed: u64,
    /// Action-slot convention: `reference` (the reference planner's slots, default) or
    /// `training` (the training data's slots); see `weaver_decision::alignment`.
    pub action_alignment: weaver_decision::alignment::ActionAlignment,
}

/// Euler steps S of the reference planner (`steer_pi_policy.py`: `build_model(val_steps=4, …)`).
pub const REFERENCE_PLANNER_STEPS: usize = 4;
/// Stagger w of the reference planner (`inference_overrides={pyramid_stagger_width: 0}`).
pub const REFERENCE_PLANNER_STAGGER: usize = 0;

impl Default for PlannerSection {
    fn default() -> Self {
        Self {
            max_candidates: 16,
            horizon_frames: 3,
            denoise_steps: REFERENCE_PLANNER_STEPS,
            schedule: None,
            stagger_width: REFERENCE_PLANNER_STAGGER,
            deadline_margin_ms: 5.0,
            max_frame_age_ms: 2_000.0,
            max_robot_state_age_ms: 200.0,
            max_deadline_ahead_ms: 60_000.0,
            advantage_threshold: None,
            allow_degrade: true,
            noise_seed: 0x5EED_0000_0000_0001,
            action_alignment: Default::default(),
        }
    }
}

fn default_compute_nice() -> i32 {
    0
}

/// Threads and real-time settings. All privileged settings are off by default.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RuntimeSection {
    /// Worker threads of the compute pool (0 = one per CPU of `compute_cpus`, or of the
    /// process's affinity without it); at most as many as `compute_cpus` lists.
    #[serde(default)]
    pub worker_threads: usize,
    /// CPU the I/O thread is pinned to.
    pub io_cpu: Option<usize>,
    /// CPUs the compute thread may run on.
    #[serde(default)]
    pub compute_cpus: Vec<usize>,
    /// Nice value of the compute thread and its pool (default 0, the I/O thread's). A positive
    /// value lets the I/O thread win a contended core over imagination, but it also loses the
    /// core to every other process: under two nice-0 CPU hogs, nice 5 left imagination a quarter
    /// of a core and no decision carried a model choice (`weaver-stress --scenario cpu-hogs`:
    /// 33 of 33 `fallback_deadline`), at nice 0 every one did, on time — the I/O thread's
    /// lateness is covered by the measured publication reserve. Raising priority (negative
    /// values) needs CAP_SYS_NICE.
    #[serde(default = "default_compute_nice")]
    pub compute_nice: i32,
    /// SCHED_FIFO priority of the I/O thread (needs CAP_SYS_NICE / rtprio limits).
    pub sched_fifo_priority: Option<i32>,
    /// Lock all pages in memory after preallocation (needs RLIMIT_MEMLOCK).
    #[serde(default)]
    pub mlockall: bool,
    /// Run the CPU backend on a CPU without AVX2+FMA or AVX-512 (or off x86-64), where every
    /// matrix product allocates and the bits differ from AVX2 hosts; refused unless set.
    #[serde(default)]
    pub allow_allocating_gemm: bool,
}

impl Default for RuntimeSection {
    fn default() -> Self {
        Self {
            worker_threads: 0,
            io_cpu: None,
            compute_cpus: Vec::new(),
            compute_nice: default_compute_nice(),
            sched_fifo_priority: None,
            mlockall: false,
            allow_allocating_gemm: false,
        }
    }
}

/// MCAP decision log.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogSection {
    /// Output directory; `None` disables logging.
    pub dir: Option<PathBuf>,
    /// Log every frame's latents on the bulk channel (needed for replay).
    pub log_latents: bool,
    /// Rotate files at this size [MiB].
    pub rotate_mib: u64,
    /// Rotate files after this long [s].
    pub rotate_s: u64,
    /// Retention (0 = off, the default): delete the oldest finished log files of this daemon
    /// while its files in `dir` hold more than this [MiB]; the newest file stays.
    pub retain_mib: u64,
    /// Retention (0 = off, the default): delete finished log files older than this [h], except
    /// the newest.
    pub retain_hours: u64,
    /// Decision records the queue holds before dropping.
    pub queue_capacity: usize,
    /// Fault injection for stress tests only (0 = off, at most 10 000): the logger thread sleeps
    /// this long before each periodic flush, simulating a throttled disk so its queues fill and
    /// drop records.
    pub simulate_write_delay_ms: u64,
    /// Fault injection for tests only (0 = off): the session's log files may hold this many
    /// bytes in all, then every write fails with ENOSPC, as on a full disk.
    pub simulate_disk_full_after_bytes: u64,
}

impl Default for LogSection {
    fn default() -> Self {
        Self {
            dir: None,
            log_latents: true,
            rotate_mib: 512,
            rotate_s: 600,
            retain_mib: 0,
            retain_hours: 0,
            queue_capacity: 64,
            simulate_write_delay_ms: 0,
            simulate_disk_full_after_bytes: 0,
        }
    }
}

/// iceoryx2 domain, root and who may talk (see README, *Who may talk*).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpcSection {
    /// Domain (service prefix) shared with the peers.
    pub domain: String,
    /// Status publication period [ms].
    pub status_period_ms: u64,
    /// iceoryx2 root directory (service, node and socket files; `None` = iceoryx2's
    /// `/tmp/iceoryx2/`). Every peer must use the same root. When set, the daemon creates it,
    /// applies `root_mode` and refuses to start if another user owns it.
    pub root: Option<PathBuf>,
    /// Mode of `root` (TOML octal, e.g. `0o700`): group/others may at most read and enter it
    /// (no write bit), so no other account can plant or delete service files. Only with `root`.
    pub root_mode: u32,
}

impl Default for IpcSection {
    fn default() -> Self {
        Self {
            domain: shm_types::services::DEFAULT_DOMAIN.into(),
            status_period_ms: 1_000,
            root: None,
            root_mode: 0o700,
        }
    }
}
