//! weaverd configuration: a TOML file, overridable from the command line.
//!
//! Every size the daemon preallocates comes from here (B_max, horizon, steps), so the whole
//! footprint is fixed at start.
//!
//! `sections` holds the TOML schema with its defaults, `check` the range checks that run after
//! parsing.

mod check;
mod sections;
#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};

use serde::Deserialize;

pub use sections::*;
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
}
