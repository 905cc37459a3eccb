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
        // Written into the model config at load, a typo was reported as that file's.
        let names = weaver_model::config::SCHEDULE_NAMES;
        if let Some(s) = p.schedule.as_deref().filter(|s| !names.contains(s)) {
            return Err(ConfigError::Invalid {
                field: "planner.schedule",
                message: format!("\"{s}\" is not one of {}", names.join(", ")),
            });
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
        // 0 became 1 s: a new file (each repeating the frame window) every second.
        if self.log.rotate_s == 0 {
            return Err(invalid("log.rotate_s", "must be >= 1 (seconds per file)"));
        }
        // Fault injection for tests: an hour of sleep per flush made a stop hang past systemd's
        // stop timeout.
        if self.log.simulate_write_delay_ms > 10_000 {
            return Err(invalid(
                "log.simulate_write_delay_ms",
                "must be 0 (off) ..= 10 000 (fault injection for tests)",
            ));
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
        // The kernel clamps a nice value outside -20..=19 without a word, and refuses a
        // SCHED_FIFO priority outside 1..=99 (the daemon only warned and ran without it).
        if !(-20..=19).contains(&self.runtime.compute_nice) {
            return Err(invalid("runtime.compute_nice", "must be -20..=19"));
        }
        if let Some(prio) = self
            .runtime
            .sched_fifo_priority
            .filter(|p| !(1..=99).contains(p))
        {
            return Err(ConfigError::Invalid {
                field: "runtime.sched_fifo_priority",
                message: format!("{prio} is outside 1..=99"),
            });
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

    /// What this configuration needs of the host it starts on, beyond its own consistency:
    /// the CPUs it pins to are online on this host (the kernel pinned silently to what was left,
    /// e.g. `compute_cpus = [2, 7]` on a 4-CPU PC to {2}, and a pool sized for two threads
    /// shared one core); the log directory is one this user can write (or create); the
    /// iceoryx2 root, if it exists, is a directory of this user (or can be created). weaverd
    /// refuses to start on the first (exit 2, before the model's warm-up); `--check-config`
    /// reports them as warnings, since a robot PC's configuration is often checked elsewhere.
    pub fn host_problems(&self) -> Vec<ConfigError> {
        let mut problems = Vec::new();
        let invalid = |field, message: String| ConfigError::Invalid { field, message };
        let allowed = allowed_cpus();
        let r = &self.runtime;
        if let Some(allowed) = &allowed {
            let missing: Vec<usize> = r
                .compute_cpus
                .iter()
                .copied()
                .filter(|c| !allowed.contains(c))
                .collect();
            if !missing.is_empty() {
                problems.push(invalid(
                    "runtime.compute_cpus",
                    format!("CPUs {missing:?} are not among this host's online CPUs {allowed:?}"),
                ));
            }
            if let Some(cpu) = r.io_cpu.filter(|c| !allowed.contains(c)) {
                problems.push(invalid(
                    "runtime.io_cpu",
                    format!("CPU {cpu} is not among this host's online CPUs {allowed:?}"),
                ));
            }
        }
        if let Some(dir) = &self.log.dir {
            if let Err(why) = writable_or_creatable(dir) {
                problems.push(invalid("log.dir", format!("{}: {why}", dir.display())));
            }
        }
        if let Some(root) = &self.ipc.root {
            if let Err(why) = own_dir_or_creatable(root) {
                problems.push(invalid("ipc.root", format!("{}: {why}", root.display())));
            }
        }
        problems
    }
}

/// The CPUs this host has online (`/sys/devices/system/cpu/online`; `None` when unreadable).
/// Not the process's current affinity: pinning may widen that to any CPU of its cpuset (a shell
/// on a PC with `isolcpus=1` inherits {0, 2, 3}, and `io_cpu = 1` is still where the I/O
/// thread runs).
fn allowed_cpus() -> Option<Vec<usize>> {
    let text = std::fs::read_to_string("/sys/devices/system/cpu/online").ok()?;
    parse_cpu_list(text.trim())
}

/// A kernel CPU list (`0-3,8,10-11`).
fn parse_cpu_list(text: &str) -> Option<Vec<usize>> {
    let mut cpus = Vec::new();
    for part in text.split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => cpus.extend(a.parse::<usize>().ok()?..=b.parse::<usize>().ok()?),
            None => cpus.push(part.parse().ok()?),
        }
    }
    Some(cpus)
}

/// `path` is a directory this user may write into, or the nearest existing ancestor is (so it
/// can be created).
fn writable_or_creatable(path: &std::path::Path) -> Result<(), String> {
    // A bare relative name's last ancestor is "": the working directory.
    let existing = path
        .ancestors()
        .map(|p| {
            if p.as_os_str().is_empty() {
                std::path::Path::new(".")
            } else {
                p
            }
        })
        .find(|p| p.exists())
        .unwrap_or(path);
    if !existing.is_dir() {
        return Err(format!("{} is not a directory", existing.display()));
    }
    let c = std::ffi::CString::new(existing.as_os_str().as_encoded_bytes())
        .map_err(|_| "contains a NUL byte".to_string())?;
    // SAFETY: a NUL-terminated path; access has no other memory arguments.
    if unsafe { libc::access(c.as_ptr(), libc::W_OK | libc::X_OK) } != 0 {
        let what = if existing == path {
            "is not writable by this user".to_string()
        } else {
            format!(
                "cannot be created: {} is not writable by this user",
                existing.display()
            )
        };
        return Err(what);
    }
    Ok(())
}

/// `path` is a directory (not a symlink) owned by this user, or can be created.
fn own_dir_or_creatable(path: &std::path::Path) -> Result<(), String> {
    use std::os::unix::fs::MetadataExt;
    match std::fs::symlink_metadata(path) {
        Ok(meta) if !meta.is_dir() => Err("is not a directory (a symlink is refused too)".into()),
        Ok(meta) => {
            // SAFETY: geteuid has no preconditions.
            let uid = unsafe { libc::geteuid() };
            if meta.uid() == uid {
                Ok(())
            } else {
                Err(format!(
                    "is owned by uid {}, not by this user's uid {uid}",
                    meta.uid()
                ))
            }
        }
        Err(_) => writable_or_creatable(path),
    }
}

#[cfg(test)]
mod host_tests {
    use super::*;

    #[test]
    fn kernel_cpu_lists_parse_and_a_bare_relative_dir_is_creatable() {
        assert_eq!(
            parse_cpu_list("0-3,8,10-11"),
            Some(vec![0, 1, 2, 3, 8, 10, 11])
        );
        assert_eq!(parse_cpu_list("0"), Some(vec![0]));
        assert_eq!(parse_cpu_list("0-x"), None);
        // A bare name's nearest existing ancestor is the working directory (was "": refused
        // as "not a directory").
        let name = format!("weaverd-no-such-dir-{}", std::process::id());
        assert_eq!(writable_or_creatable(std::path::Path::new(&name)), Ok(()));
    }
}
