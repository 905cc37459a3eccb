//! Typed errors of the action adapter: loading weights and norm stats, and bad call arguments.

use std::path::PathBuf;

/// Why weights, normalisation statistics or a conversion request were rejected.
#[derive(Debug, thiserror::Error)]
pub enum AdapterError {
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The weights file is not a readable safetensors / torch checkpoint.
    #[error("{path}: malformed weights file: {reason}")]
    MalformedWeights { path: PathBuf, reason: String },
    /// A required tensor is absent.
    #[error("adapter weights: tensor {name:?} missing")]
    MissingTensor { name: &'static str },
    /// A tensor has the wrong shape.
    #[error("adapter weights: tensor {name:?} has shape {found:?}, expected {expected:?}")]
    TensorShape {
        name: &'static str,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    /// A tensor is not float32 (or a dtype we can widen to it).
    #[error("adapter weights: tensor {name:?} has dtype {found}, expected F32")]
    TensorDtype { name: &'static str, found: String },
    /// A weight is NaN or infinite.
    #[error("adapter weights: tensor {name:?} element {index} is not finite")]
    NonFiniteWeight { name: &'static str, index: usize },
    /// The normalisation statistics JSON is malformed.
    #[error("{path}: malformed norm stats: {reason}")]
    MalformedNormStats { path: PathBuf, reason: String },
    /// Percentile bounds with `hi <= lo` or a non-finite value.
    #[error("adapter bounds: {field}[{index}] is not a valid (finite, lo < hi) bound")]
    InvalidBounds { field: &'static str, index: usize },
    /// A conversion argument is outside the supported range.
    #[error("adapter input: {field} = {value} outside 1..={max}")]
    CountOutOfRange {
        field: &'static str,
        value: usize,
        max: usize,
    },
    /// A conversion argument does not fit the buffer it describes.
    #[error("adapter input: {field} needs {needed} elements, slice has {found}")]
    SliceTooShort {
        field: &'static str,
        needed: usize,
        found: usize,
    },
    /// A state or command value is NaN or infinite.
    #[error("adapter input: {field}[{index}] is not finite")]
    NonFiniteInput { field: &'static str, index: usize },
}
