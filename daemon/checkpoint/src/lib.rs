//! Reader for PyTorch zip checkpoints (`torch.save` format ≥ 1.6) without Python or torch.
//!
//! # API summary
//!
//! ```no_run
//! use weaver_checkpoint::{DType, TensorRef, TorchArchive};
//! # fn main() -> Result<(), weaver_checkpoint::CheckpointError> {
//! // Open: parses the zip directory and unpickles `<prefix>/data.pkl` with a restricted VM.
//! let mut ar = TorchArchive::open("model2_15_14.pth")?;
//!
//! // The whole pickled object as a tree (dicts keep insertion order).
//! let step: Option<i64> = ar.root().get("step").and_then(|v| v.as_int());
//!
//! // A state dict at a key path ([] = the root object itself; ["model"] for checkpoint.pt).
//! // Tensors are materialised contiguous, row-major, little-endian.
//! let sd: Vec<(String, weaver_checkpoint::Tensor)> = ar.state_dict(&[])?;
//! for (name, t) in &sd {
//!     assert_eq!(t.dtype, DType::F32);
//!     let values: Vec<f32> = t.to_f32_vec()?; // f32/bf16/f16/f64 widened or narrowed to f32
//!     println!("{name} {:?} {}", t.shape, values.len());
//! }
//!
//! // Anything else in the tree: tensors appear as `Value::Tensor(TensorRef)`, loaded on demand.
//! let refs: Vec<TensorRef> = ar
//!     .root()
//!     .get_path(&["ema", "shadow_params"])
//!     .and_then(|v| v.as_list())
//!     .map(|l| l.iter().filter_map(|v| v.as_tensor().cloned()).collect())
//!     .unwrap_or_default();
//! for r in &refs {
//!     let t = ar.load(r)?; // or ar.tensor_list(&["ema", "shadow_params"])? for all at once
//!     let _ = (t.shape, step);
//! }
//! # Ok(()) }
//! ```
//!
//! * [`TorchArchive::open`] (file) / [`TorchArchive::from_bytes`] (memory), [`TorchArchive::root`],
//!   [`TorchArchive::load`] (one [`TensorRef`]), [`TorchArchive::load_many`],
//!   [`TorchArchive::state_dict`], [`TorchArchive::state_dict_filtered`] (load only names you keep),
//!   [`TorchArchive::named_tensor_refs`] (names + shapes without reading data),
//!   [`TorchArchive::tensor_list`] (a list of tensors at a key path, e.g. `["ema", "shadow_params"]`).
//! * [`Value`]: `None | Bool | Int(i64) | Float(f64) | Str | Bytes | List | Tuple | Dict(Vec<(Value, Value)>) |
//!   Tensor(TensorRef)`, with `get(&str)`, `get_path`, `as_dict`, `as_list`, `as_tensor`, `as_int`,
//!   `as_float`, `as_bool`, `as_str`.
//! * [`Tensor`] `{ dtype: DType, shape: Vec<usize>, data: Vec<u8> }` (raw LE bytes, contiguous row-major),
//!   `to_f32_vec()`, `to_f32()`, `to_bf16()`, `numel()`; [`DType`]: `F32 | BF16 | F16 | F64 | I64 | I32 |
//!   I16 | I8 | U8 | Bool`.
//! * [`layout`]: the WEAVER trainable-parameter order (EMA order, reference §10.4) and config-implied
//!   shapes; [`config::ReferenceConfig`]: `config.yaml` → architecture facts and fixture-style JSON;
//!   [`convert`]: `convert_file(path, &ConvertOptions { ema, dtype })` → [`convert::Conversion`]
//!   (`tensors`, `write_safetensors`, `summary`), the logic behind `weaver-convert`.
//! * [`compare`]: [`compare::max_abs_error`] / [`compare::MaxAbsError`], the one max-abs-error helper of
//!   every fixture check and cross-check (a non-finite value or a length mismatch is `+∞`).
//! * Every failure is a [`CheckpointError`] (one variant per defect kind); no input makes the reader panic.
//!
//! # Why a self-written unpickler
//!
//! A torch checkpoint needs ~35 pickle opcodes, a persistent-id hook and four globals. The restricted VM
//! here never calls anything: each allow-listed global maps to a fixed Rust constructor, everything else
//! is an error naming the global. It is small enough to audit and to mutation-test cheaply, compiles in
//! seconds, and avoids pulling candle-core's tensor stack into the daemon.

pub mod archive;
pub mod compare;
pub mod config;
pub mod convert;
pub mod error;
pub mod layout;
pub mod pickle;
pub mod safetensors_file;
pub mod tensor;
pub mod value;
mod zip_directory;

pub use archive::TorchArchive;
pub use error::CheckpointError;
pub use tensor::{DType, Tensor, TensorRef};
pub use value::Value;
