//! Assembling the daemon from its configuration: load and check everything, warm up, start the
//! compute and logger threads, serve until stopped.

use core::sync::atomic::AtomicBool;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use shm_types::limits::STATE_DIM;
use shm_types::services::{monotonic_ns, WeaverIpc};
use shm_types::wire::WireMessage;
use shm_types::{CandidateBatch, Status};
use weaver_motion::adapter::{ActionAdapter, NormStats};

use crate::config::{DaemonConfig, ModelBackend};
use crate::observer::{LogObserver, RecordSettings};
use crate::planner::backend::{PlanBackend, PlanJob, PlanResult};
use crate::planner::cycle::{Planner, PlannerSettings};
use crate::planner::handoff::ComputeHandle;
use crate::planner::outbox::DecisionStamp;
use crate::planner::weaver::{SamplerSettings, WeaverBackend};
use weaver_decision::executor::ChunkExecutor;
use weaver_decision::executor::{AdapterExecutor, ExecutorError};
use weaver_decision::layout::{plan_layout, PlanLayout};
use weaver_log::{Logger, LoggerConfig};
use weaver_model::{ModelConfig, WeaverModel};

/// Why the daemon could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error("{0}")]
    Config(#[from] crate::config::ConfigError),
    #[error("model config {path}: {message}")]
    ModelConfig { path: String, message: String },
    #[error("model weights {path}: {message}")]
    Weights { path: String, message: String },
    #[error("action adapter: {0}")]
    Adapter(String),
    #[error("setpoint generator: {0}")]
    Smoothing(String),
    #[error("planner layout: {0}")]
    Layout(String),
    #[error("capacity: {0}")]
    Capacity(#[from] weaver_decision::layout::CapacityError),
    /// `[model] backend` names a backend this binary was built without.
    #[error("model.backend = \"{backend}\" is not in this build: rebuild with `--features {backend}` (cargo build --release -p daemon --features {backend})")]
    BackendNotBuilt { backend: &'static str },
    /// The CUDA backend could not start (no driver, no GPU, out of memory, …).
    #[error("cuda backend: {0}")]
    Device(String),
    #[error("warm-up decision failed: {0}")]
    WarmUp(String),
    #[error("logger: {0}")]
    Logger(String),
    #[error("iceoryx2: {0}")]
    Ipc(String),
    #[error("serving: {0}")]
    Serve(String),
    #[error("threads: {0}")]
    Thread(String),
    /// The CPU backend on a CPU where faer's products allocate on every call and round
    /// differently (`[runtime] allow_allocating_gemm = true` runs it anyway).
    #[error("model.backend = \"cpu\": {0}; its matrix products would allocate on every call and give other bits than an AVX2+FMA host (set [runtime] allow_allocating_gemm = true to run anyway)")]
    AllocatingGemm(weaver_model::gemm::AllocatingGemm),
}

impl StartError {
    /// Whether starting again may succeed without a change to the configuration or the files
    /// (weaverd exits 1 then, 2 otherwise, and the systemd unit restarts only on the former): a
    /// GPU not ready at boot or held by another process, a failed warm-up, the iceoryx2 ports or
    /// the log at start, a thread. A configuration, model or weights file that does not load is
    /// the same at every try.
    pub fn restart_may_cure(&self) -> bool {
        matches!(
            self,
            Self::Device(_)
                | Self::WarmUp(_)
                | Self::Logger(_)
                | Self::Ipc(_)
                | Self::Serve(_)
                | Self::Thread(_)
        )
    }
}

/// The model config with the daemon's sampler overrides applied (steps, schedule, stagger),
/// parsed through the same reference-layout reader.
pub fn model_config(config: &DaemonConfig) -> Result<(ModelConfig, String), StartError> {
    let path = &config.model.config;
    let err = |message: String| StartError::ModelConfig {
        path: path.display().to_string(),
        message,
    };
    let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
    let mut file: serde_yaml::Value =
        serde_yaml::from_str(&text).map_err(|e| err(e.to_string()))?;
    // The settings go into the namespace the model reads (under `defaults:` when the file nests
    // it there: written at the top level they were ignored, and the checkpoint's S = 16, w = 1
    // planned 4.5 times the compute).
    let yaml = weaver_model::config::namespace_mut(&mut file).map_err(err)?;
    let p = &config.planner;
    // The reference planner's steering writes its S and w over every checkpoint config.
    set_setting(yaml, "model", "val_steps", (p.denoise_steps as u64).into()).map_err(err)?;
    if let Some(s) = &p.schedule {
        set_setting(yaml, "inference", "pyramid_schedule", s.as_str().into()).map_err(err)?;
    }
    set_setting(
        yaml,
        "inference",
        "pyramid_stagger_width",
        (p.stagger_width as u64).into(),
    )
    .map_err(err)?;
    let resolved = serde_yaml::to_string(&*yaml).map_err(|e| err(e.to_string()))?;
    let cfg = ModelConfig::from_yaml_str(&resolved).map_err(|e| err(e.to_string()))?;
    Ok((cfg, resolved))
}

/// Writes `section.key = value` into a config namespace. An empty section (`inference:` with
/// nothing under it, YAML null) becomes a mapping; it was skipped, and the reference's default
/// stagger 1 applied instead of the planner's 0. A section that is neither is refused.
fn set_setting(
    namespace: &mut serde_yaml::Value,
    section: &str,
    key: &str,
    value: serde_yaml::Value,
) -> Result<(), String> {
    let map = namespace
        .as_mapping_mut()
        .ok_or_else(|| "the config namespace is not a mapping".to_string())?;
    let entry = map.entry(section.into()).or_insert(serde_yaml::Value::Null);
    if entry.is_null() {
        *entry = serde_yaml::Value::Mapping(Default::default());
    }
    let m = entry
        .as_mapping_mut()
        .ok_or_else(|| format!("`{section}` is not a mapping"))?;
    m.insert(key.into(), value);
    Ok(())
}

/// Everything loaded and checked, before any thread or port exists.
pub struct Loaded {
    pub config: DaemonConfig,
    pub model: Arc<WeaverModel>,
    pub model_yaml: String,
    /// The norm stats' JSON the adapter normalises with (the log attaches it).
    pub norm_stats_json: String,
    pub layout: PlanLayout,
    pub sampler: SamplerSettings,
    /// The configured backend (`[model] backend`).
    pub backend: Box<dyn PlanBackend>,
    pub executor: AdapterExecutor,
    pub state_mean: [f32; STATE_DIM],
    pub state_std: [f32; STATE_DIM],
}

impl Loaded {
    /// The I/O thread's planner settings of this configuration (deadline policy, context,
    /// choice rule, normalisation, and what every decision is stamped with).
    pub fn planner_settings(&self) -> PlannerSettings {
        let p = &self.config.planner;
        PlannerSettings {
            margin_ns: (p.deadline_margin_ms * 1e6) as u64,
            max_frame_age_ns: (p.max_frame_age_ms * 1e6) as u64,
            max_robot_state_age_ns: (p.max_robot_state_age_ms * 1e6) as u64,
            max_deadline_ahead_ns: (p.max_deadline_ahead_ms * 1e6) as u64,
            advantage_threshold: p.advantage_threshold,
            allow_degrade: p.allow_degrade,
            action_alignment: self.sampler.alignment,
            state_mean: self.state_mean,
            state_std: self.state_std,
            stamp: DecisionStamp {
                model_id: self.model.model_id(),
                base_seed: p.noise_seed,
                denoise_steps: self.sampler.denoise_steps,
                horizon_frames: self.layout.horizon_frames,
                activation_delay_ns: crate::planner::activation::MIN_LEAD_NS,
            },
        }
    }
}

/// Loads and checks every file and setting (what `--check-config` runs).
pub fn load(config: DaemonConfig) -> Result<Loaded, StartError> {
    // Before anything is loaded: a backend missing from this build is a configuration error.
    if config.model.backend == ModelBackend::Cuda && !cfg!(feature = "cuda") {
        return Err(StartError::BackendNotBuilt { backend: "cuda" });
    }
    if config.model.backend == ModelBackend::Cpu {
        crate::cpus::check_gemm_cpu(&config.runtime, weaver_model::gemm::GemmCpu::detect())?;
    }
    let (cfg, model_yaml) = model_config(&config)?;
    // Before the weights: a size over a compile-time capacity is named here, not found as an
    // index panic on the first batch.
    weaver_decision::layout::check_capacities(&weaver_decision::layout::ConfiguredSizes {
        memory_frames: cfg.n_memory,
        history_frames: cfg.n_history,
        horizon_frames: config.planner.horizon_frames,
        max_candidates: config.planner.max_candidates,
        state_dim: cfg.n_states,
        action_dim: cfg.n_actions,
    })?;
    let weights = &config.model.weights;
    let model = WeaverModel::load(cfg, weights).map_err(|e| StartError::Weights {
        path: weights.display().to_string(),
        message: e.to_string(),
    })?;
    let model = Arc::new(model);
    let p = &config.planner;
    let layout = plan_layout(&model, p.max_candidates, p.horizon_frames);
    layout.check().map_err(StartError::Layout)?;
    // 0 = one per compute CPU; results are bit-identical at any count, so this is a speed
    // setting only.
    let threads = crate::cpus::pool_threads(&config.runtime);
    let sampler = SamplerSettings {
        horizon_frames: p.horizon_frames,
        denoise_steps: model.cfg.val_steps,
        stagger_width: model.cfg.stagger,
        schedule: model.cfg.schedule,
        threads,
        alignment: p.action_alignment,
    };
    // Read once: the adapter normalises with these bytes, and the log attaches the same ones.
    let norm_stats_json = NormStats::read_json_file(&config.model.norm_stats)
        .map_err(|e| StartError::Adapter(e.to_string()))?;
    let backend_adapter = ActionAdapter::from_weights_and_norm_json(
        &config.adapter.weights,
        &norm_stats_json,
        &config.model.norm_stats,
    )
    .map_err(|e| StartError::Adapter(e.to_string()))?;
    let (state_mean, state_std) =
        weaver_decision::layout::state_normalisation(backend_adapter.norm_stats());
    let executor = AdapterExecutor::from_section_with(&config.adapter, backend_adapter.clone())
        .map_err(executor_error)?;
    let backend: Box<dyn PlanBackend> = match config.model.backend {
        ModelBackend::Cpu => Box::new(WeaverBackend::new(
            model.clone(),
            backend_adapter,
            layout,
            sampler,
        )),
        ModelBackend::Cuda => cuda_backend(&config, &model, backend_adapter, layout, sampler)?,
    };
    Ok(Loaded {
        config,
        model,
        model_yaml,
        norm_stats_json,
        layout,
        sampler,
        backend,
        executor,
        state_mean,
        state_std,
    })
}

/// The robot-side executor of a configuration (adapter, command model, smoother): what the
/// daemon turns a chosen candidate into setpoints with; a simulator that needs the same
/// setpoints for its own choices (e.g. a base policy) builds it from the same file.
pub fn executor(config: &DaemonConfig) -> Result<AdapterExecutor, StartError> {
    AdapterExecutor::from_section(&config.adapter, &config.model.norm_stats).map_err(executor_error)
}

fn executor_error(e: ExecutorError) -> StartError {
    match e {
        ExecutorError::Adapter(m) => StartError::Adapter(m),
        ExecutorError::Smoothing(m) => StartError::Smoothing(m),
    }
}

#[cfg(feature = "cuda")]
fn cuda_backend(
    config: &DaemonConfig,
    model: &Arc<WeaverModel>,
    adapter: ActionAdapter,
    layout: PlanLayout,
    sampler: SamplerSettings,
) -> Result<Box<dyn PlanBackend>, StartError> {
    let precision = match config.model.precision {
        crate::config::ModelPrecision::Bf16 => weaver_cuda::Precision::Bf16,
        crate::config::ModelPrecision::F32 => weaver_cuda::Precision::F32,
    };
    let b = crate::planner::cuda::CudaBackend::new(
        model,
        &config.model.weights,
        adapter,
        layout,
        sampler,
        precision,
    )
    .map_err(StartError::Device)?;
    Ok(Box::new(b))
}

#[cfg(not(feature = "cuda"))]
fn cuda_backend(
    _: &DaemonConfig,
    _: &Arc<WeaverModel>,
    _: ActionAdapter,
    _: PlanLayout,
    _: SamplerSettings,
) -> Result<Box<dyn PlanBackend>, StartError> {
    Err(StartError::BackendNotBuilt { backend: "cuda" })
}

/// Runs one full decision on a synthetic context so every buffer is touched (first-call
/// allocations happen here, not on the first real batch). Returns the elapsed time [ns].
pub fn warm_up(backend: &mut dyn PlanBackend, layout: &PlanLayout) -> Result<u64, StartError> {
    use shm_types::header::{MessageHeader, MessageKind};
    let mut job = PlanJob::new(layout);
    job.batch.header = MessageHeader::new(MessageKind::CandidateBatch, 1, 0);
    job.batch.n_candidates = layout.max_candidates as u32;
    job.batch.n_steps = 15;
    job.candidates = layout.max_candidates;
    job.denoise_steps = backend.default_steps();
    // A plausible Panda pose, so the adapter sees in-range inputs.
    job.start_state = [0.09, 0.07, -0.03, -2.17, -0.02, 2.26, 0.07, 0.0];
    let mut result = PlanResult::default();
    let start = monotonic_ns();
    backend
        .plan(&job, &AtomicBool::new(false), &mut result)
        .map_err(|e| StartError::WarmUp(e.to_string()))?;
    // Weights with a NaN or an overflow show here, at start (and in `--check-config`), rather
    // than as a daemon whose every decision is `fallback_non_finite`.
    let n = result.candidates.min(result.advantages.len());
    if let Some(c) = result.advantages[..n].iter().position(|a| !a.is_finite()) {
        return Err(StartError::WarmUp(format!(
            "non-finite scores (advantage of candidate {c} = {}): check the weights",
            result.advantages[c]
        )));
    }
    Ok(monotonic_ns() - start)
}

/// Times what every decision's publication costs on this machine before the first batch: the
/// executor (adapter, command model, smoother with its validation) on a moving synthetic chunk,
/// the slowest of three runs [ns]. This also makes the smoother's first-call allocation happen
/// here. The executor forgets the runs afterwards (the first real trajectory starts at rest).
/// An executor that cannot execute the chunk is an error (its message).
pub fn time_publication<E: ChunkExecutor>(executor: &mut E) -> Result<u64, String> {
    use shm_types::header::{MessageHeader, MessageKind};
    use shm_types::limits::ACTION_DIM;
    let mut batch = CandidateBatch::boxed_zeroed();
    batch.header = MessageHeader::new(MessageKind::CandidateBatch, 1, 0);
    batch.n_candidates = 1;
    batch.n_steps = 15;
    for step in 0..15 {
        // Every joint moving, one reversing half way: the smoother plans a pass-through and
        // a stop, as for a real chunk.
        let s = batch.step_mut(0, step);
        s[..ACTION_DIM - 1].fill(0.3);
        s[0] = if step < 7 { 0.5 } else { -0.5 };
    }
    let start = [0.09, 0.07, -0.03, -2.17, -0.02, 2.26, 0.07, 0.0];
    // The trajectory inside a decision, as the outbox writes it.
    let mut decision = shm_types::PlanDecision::boxed_zeroed();
    let mut slowest = 0;
    for _ in 0..3 {
        executor.forget_previous();
        let began = monotonic_ns();
        let done = executor.trajectory(&batch, 0, &start, began, &mut decision.trajectory);
        slowest = slowest.max(monotonic_ns() - began);
        if let Err(e) = done {
            executor.forget_previous();
            return Err(e.to_string());
        }
    }
    executor.forget_previous();
    Ok(slowest)
}

/// Final counters of a run.
#[derive(Debug, Clone, Copy)]
pub struct RunReport {
    pub status: Status,
    pub log_records_dropped: u64,
}

fn pin_current_thread(cpus: &[usize]) {
    if cpus.is_empty() {
        return;
    }
    // SAFETY: a zeroed cpu_set_t filled with CPU_SET; sched_setaffinity on the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        for &c in cpus {
            libc::CPU_SET(c, &mut set);
        }
        if libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            tracing::warn!(
                ?cpus,
                "sched_setaffinity failed: {}",
                std::io::Error::last_os_error()
            );
        }
    }
}

fn apply_realtime(config: &DaemonConfig) {
    let r = &config.runtime;
    if let Some(cpu) = r.io_cpu {
        pin_current_thread(&[cpu]);
    }
    if let Some(priority) = r.sched_fifo_priority {
        // SAFETY: sched_setscheduler on the calling thread with a valid param struct.
        let rc = unsafe {
            let param = libc::sched_param {
                sched_priority: priority,
            };
            libc::sched_setscheduler(0, libc::SCHED_FIFO, &param)
        };
        if rc != 0 {
            tracing::warn!(
                priority,
                "SCHED_FIFO refused: {}",
                std::io::Error::last_os_error()
            );
        }
    }
    if r.mlockall {
        // SAFETY: plain mlockall call.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
            tracing::warn!("mlockall refused: {}", std::io::Error::last_os_error());
        }
    }
}

/// The decision log's file prefix of a domain: `weaver` for the default domain (the names every
/// earlier release wrote, so an upgraded daemon still prunes and recovers them), `weaver-<domain>`
/// for any other. Daemons of several domains share one log directory (`/var/log/weaver` under the
/// unit), and retention and crash recovery take only their own prefix's files.
pub fn log_file_prefix(domain: &str) -> String {
    if domain == shm_types::services::DEFAULT_DOMAIN {
        "weaver".to_string()
    } else {
        format!("weaver-{domain}")
    }
}

/// Starts the threads and serves until SIGINT/SIGTERM (or `stop`).
pub fn run(
    loaded: Loaded,
    config_path: Option<&Path>,
    stop: &AtomicBool,
) -> Result<RunReport, StartError> {
    let settings = loaded.planner_settings();
    let Loaded {
        config,
        model,
        model_yaml,
        norm_stats_json,
        layout,
        sampler,
        mut backend,
        executor,
        ..
    } = loaded;
    // A stop during the warm-up sets the flag (the serve loop then ends at once, the log
    // finished) instead of killing the process.
    crate::io::signals::install();
    let warm_ns = warm_up(&mut backend, &layout)?;
    tracing::info!(
        warm_up_ms = warm_ns as f64 / 1e6,
        candidates = layout.max_candidates,
        horizon_frames = config.planner.horizon_frames,
        denoise_steps = config.planner.denoise_steps,
        stagger = config.planner.stagger_width,
        "model warmed up"
    );
    if config.adapter.simulated_clock {
        tracing::warn!(
            setpoint_period_ns = config.adapter.setpoint_period_ns,
            "[adapter] simulated_clock: setpoints for a lockstep simulator, not the control-loop plugin"
        );
    }
    let mut ipc = WeaverIpc::new(&config.ipc.domain).map_err(|e| StartError::Ipc(e.to_string()))?;
    if let Some(root) = &config.ipc.root {
        crate::io::root::prepare_root(root, config.ipc.root_mode)
            .map_err(|e| StartError::Ipc(e.to_string()))?;
        ipc = ipc
            .with_root(root)
            .map_err(|e| StartError::Ipc(e.to_string()))?;
    }
    // iceoryx2 installs its own capture handler while it creates the node and ports, and a stop
    // it captured would be lost: hold the signals from here until the serve loop has put ours
    // back (`signals::install_and_release`).
    crate::io::signals::hold();
    let node = ipc
        .node::<iceoryx2::prelude::ipc::Service>("weaverd")
        .map_err(|e| StartError::Ipc(e.to_string()))?;
    // Node creation already removed dead nodes; a second explicit pass covers services whose
    // peers died while we were loading.
    let _ = node.try_cleanup_dead_nodes();
    // Before the logger: a daemon that cannot serve (the domain already served) fails without
    // a log session of its own (a restarting unit added an empty file per try).
    let ports = crate::io::ServePorts::open(&ipc, &node).map_err(|e| StartError::Ipc(e.0))?;

    let logger = match &config.log.dir {
        None => {
            // The product's contract is every decision logged: say so when it is off.
            tracing::warn!(
                "[log] dir is not set: decisions are NOT logged (set it, or pass --log-dir)"
            );
            None
        }
        Some(dir) => {
            tracing::info!("decisions logged to {}", dir.display());
            let mut lc = LoggerConfig::new(dir.clone());
            lc.file_prefix = log_file_prefix(&config.ipc.domain);
            lc.log_frames = config.log.log_latents;
            // Every frame a decision not yet logged can still name (its own frame may lag the
            // newest by as much as the ring holds): each rotated file repeats them.
            lc.memory_window_frames = crate::planner::context::FrameRing::capacity_for(layout);
            lc.rotate_bytes = config.log.rotate_mib.saturating_mul(1 << 20);
            lc.rotate_interval = Duration::from_secs(config.log.rotate_s.max(1));
            lc.retain_bytes =
                (config.log.retain_mib > 0).then(|| config.log.retain_mib.saturating_mul(1 << 20));
            lc.retain_age = (config.log.retain_hours > 0)
                .then(|| Duration::from_secs(config.log.retain_hours.saturating_mul(3600)));
            lc.queues.decisions = config.log.queue_capacity;
            if config.log.simulate_write_delay_ms > 0
                || config.log.simulate_disk_full_after_bytes > 0
            {
                tracing::warn!(
                    simulate_write_delay_ms = config.log.simulate_write_delay_ms,
                    simulate_disk_full_after_bytes = config.log.simulate_disk_full_after_bytes,
                    "[log] simulate_*: fault injection for tests is on, the log loses records"
                );
            }
            lc.simulate_write_delay = Duration::from_millis(config.log.simulate_write_delay_ms);
            lc.simulate_disk_full_after_bytes = (config.log.simulate_disk_full_after_bytes > 0)
                .then_some(config.log.simulate_disk_full_after_bytes);
            let context = crate::provenance::log_context(
                &config,
                &model.model_id(),
                &model_yaml,
                &norm_stats_json,
                config_path,
            );
            Some(Logger::start(lc, context).map_err(|e| StartError::Logger(e.to_string()))?)
        }
    };
    let (logger, producers) = match logger {
        Some((l, p)) => (Some(l), Some(p)),
        None => (None, None),
    };
    let mut observer = LogObserver::new(
        producers,
        RecordSettings {
            n_memory: layout.memory_frames,
            n_history: layout.history_frames,
            horizon_frames: layout.horizon_frames,
            stagger_width: sampler.stagger_width,
            schedule: sampler.schedule,
            discount: model.cfg.discount as f32,
            action_alignment: sampler.alignment,
        },
    );

    let compute_ipc = ipc.clone();
    let compute_cpus = config.runtime.compute_cpus.clone();
    let compute_nice = config.runtime.compute_nice;
    let job = PlanJob::new(&layout);
    let compute = ComputeHandle::spawn(backend, job, move || {
        pin_current_thread(&compute_cpus);
        // SAFETY: setpriority on the calling thread's own tid.
        let rc = unsafe {
            libc::setpriority(
                libc::PRIO_PROCESS,
                libc::gettid() as libc::id_t,
                compute_nice,
            )
        };
        if rc != 0 {
            tracing::warn!(
                compute_nice,
                "setpriority refused: {}",
                std::io::Error::last_os_error()
            );
        }
        match crate::io::compute_done_notifier(&compute_ipc) {
            Ok(notify) => notify,
            Err(e) => {
                // Without the wake-up the I/O thread still polls at its deadline timer.
                tracing::error!("compute notifier: {e}");
                Box::new(|| {})
            }
        }
    })
    .map_err(|e| StartError::Thread(e.to_string()))?;
    let mut executor = executor;
    let publish = time_publication(&mut executor);
    let mut planner = Planner::new(layout, settings, compute, executor, monotonic_ns());
    planner.observe_cost(layout.max_candidates, warm_ns);
    match publish {
        Ok(ns) => {
            tracing::info!(
                publish_ms = ns as f64 / 1e6,
                "publication timed (reserved before deadline - margin)"
            );
            planner.observe_publish_cost(ns);
        }
        // Not fatal: the first decisions measure it.
        Err(e) => tracing::warn!("could not time a publication at start: {e}"),
    }
    apply_realtime(&config);
    let status_period_ns = config.ipc.status_period_ms * 1_000_000;
    let served = crate::io::serve(ports, &mut planner, &mut observer, status_period_ns, stop);
    let mut log_records_dropped = observer.dropped();
    drop(planner);
    drop(observer);
    // The log is finished even when serving failed (e.g. repeated compute faults).
    if let Some(logger) = logger {
        match logger.shutdown() {
            Ok(report) => {
                // The final drain can still lose records: the report has the last word.
                log_records_dropped = report.lost_records();
                crate::observer::log_shutdown_report(&report);
            }
            // Only a panic of the logger thread (I/O failures are counted in the report): said,
            // and it does not hide a serve error, which is the run's first fault.
            Err(e) => {
                tracing::error!("decision log: {e}");
                if served.is_ok() {
                    return Err(StartError::Logger(e.to_string()));
                }
            }
        }
    }
    let status = served.map_err(|e| StartError::Serve(e.to_string()))?;
    Ok(RunReport {
        status,
        log_records_dropped,
    })
}
