//! Range checks of the parsed configuration.

use super::{ConfigError, DaemonConfig};

// The CUDA backend's maxima refuse what the model config and the CPU planner refuse.
const _: () = assert!(
    weaver_cuda::dims::MAX_STAGGER_WIDTH == weaver_model::config::MAX_STAGGER_WIDTH
        && weaver_cuda::dims::MAX_DENOISE_STEPS == weaver_model::config::MAX_DENOISE_STEPS
);

/// Largest `log.rotate_mib` (1 TiB).
const MAX_ROTATE_MIB: u64 = 1 << 20;

impl DaemonConfig {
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
        if !(1..=64).contains(&p.denoise_steps) {
            return Err(invalid("planner.denoise_steps", "must be 1..=64"));
        }
        // It replaces the model config's value, and the CUDA backend sizes its host schedule
        // rows S + w·(h − 1) + 1 from it at start.
        let max_stagger = weaver_model::config::MAX_STAGGER_WIDTH;
        if let Some(w) = Some(p.stagger_width).filter(|&w| w > max_stagger) {
            return Err(ConfigError::Invalid {
                field: "planner.stagger",
                message: format!("{w} is outside 0..={max_stagger}"),
            });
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
        for (field, value) in [
            ("planner.max_frame_age_ms", p.max_frame_age_ms),
            ("planner.max_robot_state_age_ms", p.max_robot_state_age_ms),
        ] {
            if !(value.is_finite() && (1.0..=86_400_000.0).contains(&value)) {
                return Err(ms_invalid(
                    field,
                    value,
                    "[1, 86 400 000] (1 ms to one day)",
                ));
            }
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
        let frames = weaver_motion::adapter::STEPS_PER_FRAME;
        if self.adapter.executed_steps != frames * p.horizon_frames {
            return Err(ConfigError::Invalid {
                field: "planner.horizon_frames",
                message: format!(
                    "{} imagined frames are scored, but [adapter] executed_steps = {} executes \
                     {:.1} frames ({frames} control steps each): set executed_steps = {} or \
                     horizon_frames = {}",
                    p.horizon_frames,
                    self.adapter.executed_steps,
                    self.adapter.executed_steps as f64 / frames as f64,
                    frames * p.horizon_frames,
                    (self.adapter.executed_steps / frames).max(1),
                ),
            });
        }
        // The control-loop plugin checks every trajectory against its default limits (the C ABI
        // takes no configuration): a period they refuse passes the daemon's own checks, and the
        // plugin then refuses every trajectory and hold PERIOD_OUT_OF_RANGE.
        let plugin = weaver_limits::safety::TrajectoryLimits::default();
        let period = self.adapter.setpoint_period_ns;
        if !self.adapter.simulated_clock
            && !(plugin.period_min_ns..=plugin.period_max_ns).contains(&period)
        {
            return Err(ConfigError::Invalid {
                field: "adapter.setpoint_period_ns",
                message: format!(
                    "{period} ns is not a period the control-loop plugin accepts ({}..={} ns): it \
                     would refuse every trajectory; only a lockstep simulator sets \
                     [adapter] simulated_clock = true",
                    plugin.period_min_ns, plugin.period_max_ns
                ),
            });
        }
        // The logger gets rotate_mib · 2^20 bytes: a tebibyte at most keeps that exact.
        if !(1..=MAX_ROTATE_MIB).contains(&self.log.rotate_mib) {
            return Err(ConfigError::Invalid {
                field: "log.rotate_mib",
                message: format!(
                    "{} MiB is outside 1..={MAX_ROTATE_MIB} (1 MiB to 1 TiB)",
                    self.log.rotate_mib
                ),
            });
        }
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
