//! Error types of the world model: one enum per fallible operation.

use thiserror::Error;

/// Why a `config.yaml` could not be turned into a [`super::ModelConfig`].
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Io {
        /// Path that was opened.
        path: String,
        /// Underlying I/O error.
        source: std::io::Error,
    },
    /// The YAML did not parse or lacks a required key.
    #[error("config.yaml does not match the reference layout: {0}")]
    Parse(#[from] serde_yaml::Error),
    /// The file's namespace is ambiguous or malformed (see
    /// `weaver_checkpoint::config::namespace_mut`).
    #[error("config.yaml layout: {0}")]
    Layout(String),
    /// A field holds a value the reference allows but this port does not implement,
    /// or a value the reference itself would reject.
    #[error("unsupported config value {field} = {value}: {reason}")]
    Unsupported {
        /// Dotted config key, e.g. `model.n_spatial`.
        field: &'static str,
        /// The offending value, printed.
        value: String,
        /// What would be accepted instead.
        reason: &'static str,
    },
}

/// Why a weights file could not be loaded into a [`super::WeaverModel`].
#[derive(Debug, Error)]
pub enum LoadError {
    /// The file could not be read.
    #[error("cannot read weights file {path}: {source}")]
    Io {
        /// Path that was opened.
        path: String,
        /// Underlying I/O error.
        source: std::io::Error,
    },
    /// The safetensors header is malformed.
    #[error("invalid safetensors file: {0}")]
    Format(String),
    /// A tensor has a dtype we do not convert (only f32, bf16, f16 are accepted).
    #[error("tensor {name} has unsupported dtype {dtype}")]
    Dtype {
        /// State-dict name.
        name: String,
        /// Dtype as safetensors spells it.
        dtype: String,
    },
    /// The tensor set does not match the configuration; every offending name is listed.
    #[error(
        "weights do not match the config: missing {missing:?}; unexpected {unexpected:?}; mis-shaped {mis_shaped:?}"
    )]
    Mismatch {
        /// Expected names that are absent.
        missing: Vec<String>,
        /// Names present in the file that the model does not use.
        unexpected: Vec<String>,
        /// (name, expected shape, found shape).
        mis_shaped: Vec<(String, Vec<usize>, Vec<usize>)>,
    },
    /// A tensor holds NaN or an infinity (after widening to f32): refused per tensor at load,
    /// not left to show as non-finite scores.
    #[error("tensor {name} holds the non-finite value {value} at flat index {index}")]
    NonFinite {
        /// State-dict name.
        name: String,
        /// Flat index of the first non-finite value.
        index: usize,
        /// That value.
        value: f32,
    },
    /// Shapes disagree with each other in a way no single tensor name explains
    /// (e.g. the reward head's concat width).
    #[error("inconsistent weights: {0}")]
    Inconsistent(String),
}

/// Why one planning call failed. `Copy`, allocation-free: it is produced on the hot path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum ModelError {
    /// The cancel flag was raised; the call stopped between two blocks.
    #[error("cancelled")]
    Cancelled,
    /// An input slice has the wrong length for the configured shapes.
    #[error("input {what} has {got} elements, expected {expected}")]
    InputLength {
        /// Which input.
        what: &'static str,
        /// Elements required by config and settings.
        expected: usize,
        /// Elements provided.
        got: usize,
    },
    /// An input holds NaN or infinity.
    #[error("input {what} holds a non-finite value at index {index}")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// Flat index of the first bad value.
        index: usize,
    },
    /// The settings exceed what the workspace was sized for, or are meaningless.
    #[error("setting {what} = {got} is outside [{min}, {max}]")]
    Setting {
        /// Which setting.
        what: &'static str,
        /// Value requested.
        got: usize,
        /// Smallest allowed.
        min: usize,
        /// Largest allowed (workspace capacity or model limit).
        max: usize,
    },
    /// The workspace was built for a different model shape.
    #[error("workspace does not belong to this model")]
    WorkspaceMismatch,
    /// The settings' flow-time schedule has parameters that give no usable schedule.
    #[error("schedule {field} {reason}")]
    Schedule {
        /// Which parameter.
        field: &'static str,
        /// What it must satisfy.
        reason: &'static str,
    },
}
