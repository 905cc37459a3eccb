//! Reader for PyTorch zip checkpoints (`torch.save` format ≥ 1.6) without Python or torch.
//!
//! # API summary
//!
//! ```no_run
//! use weaver_checkpoint::{TorchArchive, DType};
//! # fn main() -> Result<(), weaver_checkpoint::CheckpointError> {
//! // Open: parses the zip directory and unpickles `<prefix>/data.pkl` with a restricted VM.
//! let mut ar = TorchArchive::open("model2_15_14.pth")?;
//!
//! // The whole pickled object as a tree (dicts keep insertion order).
//! let root: &weaver_checkpoint::Value = ar.root();
//!
//! // A state dict at a key path ("" or [] = the root object itself; ["model"] for checkpoint.pt).
//! // Tensors are materialised contiguous, row-major, little-endian.
//! let sd: Vec<(String, weaver_checkpoint::Tensor)> = ar.state_dict(&[])?;
//! for (name, t) in &sd {
//!     assert_eq!(t.dtype, DType::F32);
//!     let values: Vec<f32> = t.to_f32_vec()?; // f32/bf16/f16/f64 widened or narrowed to f32
//!     println!("{name} {:?} {}", t.shape, values.len());
//! }
//!
//! // Anything else in the tree: tensors appear as `Value::Tensor(TensorRef)`, loaded on demand.
//! if let Some(list) = root.get("ema").and_then(|e| e.get("shadow_params")).and_then(|v| v.as_list()) {
//!     let refs: Vec<_> = list.iter().filter_map(|v| v.as_tensor().cloned()).collect();
//!     for r in &refs {
//!         let t = ar.load(r)?;
//!         let _ = t.shape;
//!     }
//! }
//! # Ok(()) }
//! ```
//!
//! * [`TorchArchive::open`], [`TorchArchive::root`], [`TorchArchive::load`], [`TorchArchive::state_dict`],
//!   [`TorchArchive::tensor_list`] (a list of tensors at a key path, e.g. `["ema", "shadow_params"]`).
//! * [`Value`]: `None | Bool | Int(i64) | Float(f64) | Str | Bytes | List | Tuple | Dict(Vec<(Value, Value)>) |
//!   Tensor(TensorRef)`, with `get(&str)`, `as_dict`, `as_list`, `as_tensor`, `as_int`, `as_float`, `as_str`.
//! * [`Tensor`] `{ dtype: DType, shape: Vec<usize>, data: Vec<u8> }` (raw LE bytes), `to_f32_vec()`,
//!   `numel()`; [`DType`]: `F32 | BF16 | F16 | F64 | I64 | I32 | I16 | I8 | U8 | Bool`.
//! * [`layout`]: the WEAVER trainable-parameter order (EMA order, reference §10.4) for a config;
//!   [`convert`]: checkpoint → named safetensors conversion used by `weaver-convert`.
//! * Every failure is a [`CheckpointError`]; no input makes the reader panic.
//!
//! # Why a self-written unpickler
//!
//! A torch checkpoint needs ~35 pickle opcodes, a persistent-id hook and four globals. The restricted VM
//! here never calls anything: each allow-listed global maps to a fixed Rust constructor, everything else
//! is an error naming the global. It is small enough to audit and to fuzz exhaustively, compiles in
//! seconds, and avoids pulling candle-core's tensor stack into the daemon.

pub mod archive;
pub mod config;
pub mod convert;
pub mod error;
pub mod layout;
pub mod pickle;
pub mod tensor;
pub mod value;

pub use archive::TorchArchive;
pub use error::CheckpointError;
pub use tensor::{DType, Tensor, TensorRef};
pub use value::Value;
