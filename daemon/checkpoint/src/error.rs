//! One error type for the whole crate, so callers (CLI, daemon, adapter loader) can print a single
//! clear message and tests can match on the failure kind.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// The file is not a readable zip (truncated, corrupted, or a legacy non-zip `torch.save`).
    #[error("not a valid torch zip archive ({detail})")]
    Zip { detail: String },

    #[error("archive has no data.pkl member (not a torch.save checkpoint)")]
    MissingDataPkl,

    /// `data.pkl` both at the top and in a folder, or in two folders: torch reads the folder of
    /// the first member, other tools another, so the archive holds two objects.
    #[error("archive has more than one data.pkl ({first}data.pkl and {second}data.pkl)")]
    MultipleDataPkl { first: String, second: String },

    /// A member larger than its limit (the archive, or for `data.pkl`
    /// [`crate::archive::MAX_PICKLE_BYTES`]), refused before it is read.
    #[error("{what} is {size} bytes, more than the {limit}-byte limit")]
    TooLarge { what: String, size: u64, limit: u64 },

    #[error("archive member {name} is missing")]
    MissingMember { name: String },

    #[error("archive byte order is {0:?}; only little-endian checkpoints are supported")]
    ByteOrder(String),

    /// Malformed pickle stream: bad opcode, truncated argument, stack underflow, …
    #[error("pickle error at byte {offset}: {detail}")]
    Pickle { offset: usize, detail: String },

    /// A `GLOBAL` outside the allow-list; nothing is ever called for it.
    #[error("pickle references global {module}.{name}, which is not allowed (refusing to execute pickle content)")]
    UnknownGlobal { module: String, name: String },

    #[error("unsupported storage type {0}")]
    UnsupportedStorage(String),

    /// Sizes/strides/offset that address elements outside the storage, or inconsistent metadata.
    #[error("tensor {context}: {detail}")]
    BadTensor { context: String, detail: String },

    #[error("storage {key} holds {have} bytes but the tensor needs {need} bytes")]
    StorageTooShort { key: String, have: u64, need: u64 },

    /// A key path into the pickled object did not lead where the caller expected.
    #[error("object structure: {0}")]
    Structure(String),

    #[error("EMA shadow_params: {0}")]
    EmaMismatch(String),

    #[error("config: {0}")]
    Config(String),

    /// One name twice where the format keeps only one (a zip member, a pickled dict key): the
    /// readers would silently keep the last, where other tools may take the first.
    #[error("{what} {name:?} appears more than once")]
    DuplicateName { what: &'static str, name: String },

    /// A size the converter would derive the parameter layout from (a config value, or a unit or
    /// block index in a tensor name) beyond its limit: refused before anything is sized from it.
    #[error("{field} = {value} exceeds the layout limit {limit}")]
    LayoutLimit {
        field: String,
        value: u64,
        limit: usize,
    },

    #[error("safetensors: {0}")]
    Safetensors(String),
}

impl CheckpointError {
    pub(crate) fn pickle(offset: usize, detail: impl Into<String>) -> Self {
        CheckpointError::Pickle {
            offset,
            detail: detail.into(),
        }
    }

    pub(crate) fn bad_tensor(context: impl Into<String>, detail: impl Into<String>) -> Self {
        CheckpointError::BadTensor {
            context: context.into(),
            detail: detail.into(),
        }
    }
}
