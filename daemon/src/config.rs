//! weaverd configuration: a TOML file, overridable from the command line.
//!
//! Every size the daemon preallocates comes from here (B_max, horizon, steps), so the whole
//! footprint is fixed at start.

use std::path::{Path, PathBuf};

use serde::Deserialize;

pub use weaver_decision::executor::AdapterSection;

/// The whole daemon configuration.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaemonConfig {
    pub model: ModelSection,
    pub adapter: AdapterSection,
    #[serde(default)]
    pub planner: PlannerSection,
    #[serde(default)]
    pub runtime: RuntimeSection,
    #[serde(default)]
    pub log: LogSection,
    #[serde(default)]
    pub ipc: IpcSection,
}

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
    /// Euler steps S override (reference planner: 4); `None` = the config's `val_steps`.
    pub denoise_steps: Option<usize>,
    /// Schedule override (`linear`, `cosine`, `power`, `sigmoid`); `None` = config's.
    pub schedule: Option<String>,
    /// Stagger override w, TOML key `stagger` (reference planner: 0); `None` = config's.
    #[serde(rename = "stagger")]
    pub stagger_width: Option<usize>,
    /// Publish by `deadline − margin` whatever happens [ms].
    pub deadline_margin_ms: f64,
    /// A batch whose frame is older than this gets `FallbackNoContext` [ms].
    pub max_frame_age_ms: f64,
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

impl Default for PlannerSection {
    fn default() -> Self {
        Self {
            max_candidates: 16,
            horizon_frames: 3,
            denoise_steps: Some(4),
            schedule: None,
            stagger_width: Some(0),
            deadline_margin_ms: 5.0,
            max_frame_age_ms: 2_000.0,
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
    /// Fault injection for stress tests only (0 = off): the logger thread sleeps this long before
    /// each periodic flush, simulating a throttled disk so its queues fill and drop records.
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

/// A configuration error naming the setting.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("reading {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("parsing {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{field}: {message}")]
    Invalid {
        field: &'static str,
        message: String,
    },
    /// More pool threads than CPUs to run them on: they would take turns on those CPUs.
    #[error("runtime.worker_threads = {worker_threads} exceeds the {compute_cpus} CPUs of runtime.compute_cpus (the pool runs pinned to them; 0 = one per CPU)")]
    ThreadsExceedComputeCpus {
        worker_threads: usize,
        compute_cpus: usize,
    },
}

impl DaemonConfig {
    /// Reads and checks a TOML file; relative paths inside resolve against the file's directory.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let mut config: DaemonConfig = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        config.resolve_paths(base);
        config.check()?;
        Ok(config)
    }

    fn resolve_paths(&mut self, base: &Path) {
        let fix = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        };
        fix(&mut self.model.config);
        fix(&mut self.model.weights);
        fix(&mut self.model.norm_stats);
        fix(&mut self.adapter.weights);
        if let Some(dir) = &mut self.log.dir {
            fix(dir);
        }
    }

    /// Range checks of every setting that sizes something or bounds time.
    pub fn check(&self) -> Result<(), ConfigError> {
        let invalid = |field, message: &str| ConfigError::Invalid {
            field,
            message: message.into(),
        };
        let p = &self.planner;
        if !(1..=shm_types::limits::MAX_CANDIDATES).contains(&p.max_candidates) {
            return Err(invalid("planner.max_candidates", "must be 1..=16"));
        }
        if !(1..=weaver_decision::layout::ADAPTER_FRAMES).contains(&p.horizon_frames) {
            return Err(invalid("planner.horizon_frames", "must be 1..=5"));
        }
        if matches!(p.denoise_steps, Some(0)) || matches!(p.denoise_steps, Some(s) if s > 64) {
            return Err(invalid("planner.denoise_steps", "must be 1..=64"));
        }
        // The time settings become nanoseconds by a saturating cast: a value below 1 ms
        // rounds towards 0 ns (every batch too old, or too far ahead), and a margin as long as
        // the furthest deadline publishes every decision as a fallback at once.
        let ms_invalid = |field, value: f64, range: &str| ConfigError::Invalid {
            field,
            message: format!("{value} ms is outside {range}"),
        };
        if !(p.max_deadline_ahead_ms.is_finite()
            && (1.0..=3_600_000.0).contains(&p.max_deadline_ahead_ms))
        {
            return Err(ms_invalid(
                "planner.max_deadline_ahead_ms",
                p.max_deadline_ahead_ms,
                "[1, 3 600 000] (1 ms to one hour)",
            ));
        }
        if !(p.deadline_margin_ms.is_finite()
            && p.deadline_margin_ms >= 0.0
            && p.deadline_margin_ms < p.max_deadline_ahead_ms)
        {
            return Err(ms_invalid(
                "planner.deadline_margin_ms",
                p.deadline_margin_ms,
                "[0, planner.max_deadline_ahead_ms)",
            ));
        }
        if !(p.max_frame_age_ms.is_finite() && (1.0..=86_400_000.0).contains(&p.max_frame_age_ms)) {
            return Err(ms_invalid(
                "planner.max_frame_age_ms",
                p.max_frame_age_ms,
                "[1, 86 400 000] (1 ms to one day)",
            ));
        }
        if p.horizon_frames > p.action_alignment.max_horizon() {
            return Err(invalid(
                "planner.horizon_frames",
                "action_alignment = \"training\" needs horizon_frames <= 4 (a_h must exist)",
            ));
        }
        if matches!(p.advantage_threshold, Some(t) if !t.is_finite()) {
            return Err(invalid("planner.advantage_threshold", "must be finite"));
        }
        self.adapter.check().map_err(|e| ConfigError::Invalid {
            field: e.field,
            message: e.message,
        })?;
        if self.log.queue_capacity == 0 || self.log.queue_capacity > 4096 {
            return Err(invalid("log.queue_capacity", "must be 1..=4096"));
        }
        // An hour at most: the period is added to monotonic nanoseconds.
        if self.ipc.status_period_ms == 0 || self.ipc.status_period_ms > 3_600_000 {
            return Err(invalid(
                "ipc.status_period_ms",
                "must be 1..=3 600 000 (one hour)",
            ));
        }
        if self.runtime.worker_threads > weaver_model::workspace::MAX_THREADS {
            return Err(invalid(
                "runtime.worker_threads",
                "must be 0 (one per compute CPU) ..= 256",
            ));
        }
        let compute_cpus = crate::cpus::distinct_compute_cpus(&self.runtime);
        if compute_cpus > 0 && self.runtime.worker_threads > compute_cpus {
            return Err(ConfigError::ThreadsExceedComputeCpus {
                worker_threads: self.runtime.worker_threads,
                compute_cpus,
            });
        }
        // `libc::CPU_SET` indexes a fixed CPU_SETSIZE-bit mask without a bound check.
        let cpu_setsize = libc::CPU_SETSIZE as usize;
        let cpu_invalid = |field, cpu: usize| ConfigError::Invalid {
            field,
            message: format!("CPU {cpu} is not below CPU_SETSIZE = {cpu_setsize}"),
        };
        if let Some(cpu) = self.runtime.io_cpu.filter(|&c| c >= cpu_setsize) {
            return Err(cpu_invalid("runtime.io_cpu", cpu));
        }
        if let Some(&cpu) = self
            .runtime
            .compute_cpus
            .iter()
            .find(|&&c| c >= cpu_setsize)
        {
            return Err(cpu_invalid("runtime.compute_cpus", cpu));
        }
        shm_types::WeaverIpc::new(&self.ipc.domain)
            .map_err(|e| invalid("ipc.domain", &e.to_string()))?;
        if self.ipc.root_mode & !0o777 != 0 || self.ipc.root_mode & 0o022 != 0 {
            return Err(invalid(
                "ipc.root_mode",
                "must be a permission mode without group/other write (e.g. 0o700 or 0o750)",
            ));
        }
        if self.ipc.root_mode & 0o700 != 0o700 {
            return Err(invalid("ipc.root_mode", "the owner needs rwx (0o700)"));
        }
        if let Some(root) = &self.ipc.root {
            if !root.is_absolute() {
                return Err(invalid("ipc.root", "must be an absolute path"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
        [model]
        config = "m/config.yaml"
        weights = "m/model.safetensors"
        norm_stats = "m/norm.json"
        [adapter]
        weights = "a/adapter.pth"
    "#;

    fn parse(text: &str) -> Result<DaemonConfig, ConfigError> {
        let dir = std::env::temp_dir().join(format!("weaverd-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // Tests run in parallel threads of one process: each parse gets its own file.
        static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let path = dir.join(format!("c{n}.toml"));
        std::fs::write(&path, text).unwrap();
        DaemonConfig::from_file(&path)
    }

    #[test]
    fn a_minimal_file_gets_the_documented_defaults_and_paths_resolve_beside_it() {
        let c = parse(MINIMAL).unwrap();
        assert_eq!(c.planner.max_candidates, 16);
        assert_eq!(c.planner.horizon_frames, 3);
        assert_eq!(c.planner.denoise_steps, Some(4));
        assert_eq!(c.planner.advantage_threshold, None);
        assert_eq!(c.adapter.setpoint_period_ns, 1_000_000);
        assert!(!c.runtime.mlockall && c.runtime.sched_fifo_priority.is_none());
        assert!(c.model.weights.is_absolute() && c.model.weights.ends_with("m/model.safetensors"));
    }

    #[test]
    fn log_retention_is_off_by_default_and_parses() {
        let c = parse(MINIMAL).unwrap();
        assert_eq!((c.log.retain_mib, c.log.retain_hours), (0, 0));
        let c = parse(&format!(
            "{MINIMAL}\n[log]\nretain_mib = 100\nretain_hours = 24\n"
        ))
        .unwrap();
        assert_eq!((c.log.retain_mib, c.log.retain_hours), (100, 24));
    }

    #[test]
    fn backend_defaults_to_cpu_and_parses_cuda_and_precision() {
        assert_eq!(parse(MINIMAL).unwrap().model.backend, ModelBackend::Cpu);
        let cuda = MINIMAL.replace(
            "norm_stats = \"m/norm.json\"",
            "norm_stats = \"m/norm.json\"\nbackend = \"cuda\"\nprecision = \"f32\"",
        );
        let c = parse(&cuda).unwrap();
        assert_eq!(c.model.backend, ModelBackend::Cuda);
        assert_eq!(c.model.precision, ModelPrecision::F32);
        let bad = MINIMAL.replace(
            "norm_stats = \"m/norm.json\"",
            "norm_stats = \"m/norm.json\"\nbackend = \"gpu\"",
        );
        let e = parse(&bad).unwrap_err().to_string();
        assert!(e.contains("gpu") && e.contains("cuda"), "{e}");
        assert_eq!(ModelBackend::parse("cuda"), Ok(ModelBackend::Cuda));
        assert!(ModelBackend::parse("rocm").is_err());
    }

    #[test]
    fn out_of_range_settings_name_the_field() {
        let bad = format!("{MINIMAL}\n[planner]\nmax_candidates = 40\n");
        match parse(&bad) {
            Err(ConfigError::Invalid { field, .. }) => assert_eq!(field, "planner.max_candidates"),
            other => panic!("{other:?}"),
        }
        for (section, key, value) in [
            ("ipc", "status_period_ms", "0"),
            ("ipc", "status_period_ms", "9223372036854775807"),
            ("runtime", "worker_threads", "1000000"),
        ] {
            match parse(&format!("{MINIMAL}\n[{section}]\n{key} = {value}\n")) {
                Err(ConfigError::Invalid { field, .. }) => {
                    assert_eq!(field, format!("{section}.{key}"))
                }
                other => panic!("{key} = {value}: {other:?}"),
            }
        }
        parse(&format!("{MINIMAL}\n[runtime]\nworker_threads = 256\n")).unwrap();
        let bad = format!("{MINIMAL}\n[ipc]\ndomain = \"no spaces allowed\"\n");
        assert!(matches!(
            parse(&bad),
            Err(ConfigError::Invalid {
                field: "ipc.domain",
                ..
            })
        ));
    }

    fn invalid_field(text: &str) -> (&'static str, String) {
        match parse(text) {
            Err(ConfigError::Invalid { field, message }) => (field, message),
            other => panic!("expected Invalid, got {other:?}"),
        }
    }

    // CPU_SET panics (index out of bounds) on a CPU >= CPU_SETSIZE, in the running daemon
    // after --check-config passed.
    #[test]
    fn cpus_beyond_the_affinity_mask_are_refused_by_the_check() {
        for (key, value) in [("io_cpu", "1024"), ("compute_cpus", "[2, 1024]")] {
            let (field, message) =
                invalid_field(&format!("{MINIMAL}\n[runtime]\n{key} = {value}\n"));
            assert_eq!(field, format!("runtime.{key}"));
            assert!(message.contains("1024"), "{message}");
        }
        let c = parse(&format!(
            "{MINIMAL}\n[runtime]\nio_cpu = 1023\ncompute_cpus = [0, 1023]\n"
        ))
        .unwrap();
        assert_eq!(c.runtime.io_cpu, Some(1023));
    }

    // Each of these passed the check and then planned nothing: 1e300 ms saturated the margin to
    // u64::MAX ns (every decision a fallback at once), 1e-7 ms rounded an age or a window to 0 ns.
    #[test]
    fn time_settings_that_round_to_zero_or_saturate_are_refused() {
        for (key, value) in [
            ("deadline_margin_ms", "1e300"),
            ("deadline_margin_ms", "60000.0"),
            ("max_frame_age_ms", "1e-7"),
            ("max_frame_age_ms", "1e300"),
            ("max_deadline_ahead_ms", "1e-7"),
        ] {
            let (field, message) =
                invalid_field(&format!("{MINIMAL}\n[planner]\n{key} = {value}\n"));
            assert_eq!(field, format!("planner.{key}"), "{key} = {value}");
            assert!(message.contains(" ms is outside"), "{message}");
        }
        parse(&format!(
            "{MINIMAL}\n[planner]\ndeadline_margin_ms = 0.0\nmax_frame_age_ms = 1.0\n"
        ))
        .unwrap();
    }

    #[test]
    fn the_stagger_key_keeps_its_toml_name() {
        // The Rust field is `stagger_width` (one name across model, planner and log); the TOML
        // key stays `stagger`, so existing configuration files keep working.
        let c = parse(&format!("{MINIMAL}\n[planner]\nstagger = 2\n")).unwrap();
        assert_eq!(c.planner.stagger_width, Some(2));
        let renamed = format!("{MINIMAL}\n[planner]\nstagger_width = 2\n");
        assert!(matches!(parse(&renamed), Err(ConfigError::Parse { .. })));
    }

    #[test]
    fn unknown_keys_are_rejected_not_ignored() {
        let bad = format!("{MINIMAL}\n[planner]\nmax_candidate = 4\n");
        assert!(matches!(parse(&bad), Err(ConfigError::Parse { .. })));
    }
}
