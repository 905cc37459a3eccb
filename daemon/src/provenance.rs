//! What every decision log says about the run that wrote it: the code, the machine and boot,
//! the model, and the configuration as it was applied.
//!
//! An audit has to tell which code made a decision, on which machine and in which boot
//! (CLOCK_MONOTONIC stamps of two boots overlap), and with which settings: the TOML file is
//! only where they started, since the command line overrides it (`--margin-ms`, `--threads`,
//! `--precision`, …) and the file may change on disk while the daemon runs.

use std::path::Path;

use weaver_log::{attachment_names, LogAttachment, LogContext};

use crate::config::DaemonConfig;

/// Attachment holding the effective configuration, after the command line's overrides and the
/// path resolution (Rust `Debug` form of `DaemonConfig`: every field, by name).
pub const EFFECTIVE_CONFIG: &str = "daemon/config.effective.txt";

/// The `weaver.context` metadata and the attachments of every log file of this run.
pub fn log_context(
    config: &DaemonConfig,
    model_id: &[u8; 32],
    model_yaml: &str,
    norm_stats_json: &str,
    config_path: Option<&Path>,
) -> LogContext {
    let mut context = LogContext::default();
    let mut put = |key: &str, value: String| {
        context.metadata.insert(key.into(), value);
    };
    put(
        "model_id",
        model_id.iter().map(|b| format!("{b:02x}")).collect(),
    );
    put("model_weights", config.model.weights.display().to_string());
    put("model_config", config.model.config.display().to_string());
    put(
        "advantage_threshold",
        config
            .planner
            .advantage_threshold
            .map_or("none".into(), |t| t.to_string()),
    );
    put("daemon_version", env!("CARGO_PKG_VERSION").into());
    put("git_sha", env!("WEAVER_GIT_SHA").into());
    // Replay reproduces the CPU backend bit for bit and refuses the others' logs.
    put("backend", config.model.backend.name().into());
    put("precision", format!("{:?}", config.model.precision));
    put(
        "deadline_margin_ms",
        config.planner.deadline_margin_ms.to_string(),
    );
    put("worker_threads", config.runtime.worker_threads.to_string());
    put("ipc_domain", config.ipc.domain.clone());
    // Where replay finds the adapter to derive the scored actions from the logged chunks again.
    // Absolute: a path relative to where weaverd started would resolve against the auditor's
    // working directory.
    let adapter = std::path::absolute(&config.adapter.weights)
        .unwrap_or_else(|_| config.adapter.weights.clone());
    put("adapter_weights", adapter.display().to_string());
    put("pid", std::process::id().to_string());
    put("hostname", hostname());
    put("boot_id", boot_id());
    context.attachments.push(LogAttachment {
        name: attachment_names::MODEL_CONFIG.into(),
        media_type: "application/yaml".into(),
        data: model_yaml.as_bytes().to_vec(),
    });
    context.attachments.push(LogAttachment {
        name: attachment_names::NORM_STATS.into(),
        media_type: "application/json".into(),
        data: norm_stats_json.as_bytes().to_vec(),
    });
    if let Some(Ok(text)) = config_path.map(std::fs::read) {
        context.attachments.push(LogAttachment {
            name: attachment_names::DAEMON_CONFIG.into(),
            media_type: "application/toml".into(),
            data: text,
        });
    }
    context.attachments.push(LogAttachment {
        name: EFFECTIVE_CONFIG.into(),
        media_type: "text/plain".into(),
        data: format!("{config:#?}\n").into_bytes(),
    });
    context
}

/// The kernel's id of this boot: CLOCK_MONOTONIC stamps compare only within one.
fn boot_id() -> String {
    std::fs::read_to_string("/proc/sys/kernel/random/boot_id")
        .map_or_else(|_| "unknown".into(), |s| s.trim().to_string())
}

fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer is valid for its length; gethostname NUL-terminates within it on
    // success (truncation is cut at the first NUL below).
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len() - 1) };
    if rc != 0 {
        return "unknown".into();
    }
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}
