//! CUDA backend of the WEAVER world model.
//!
//! GPU-independent parts, always built and tested:
//! * [`dims`] — model dimensions, planner maxima, precision;
//! * [`weights`] — every uploaded tensor by reference name;
//! * [`buffers`] — the device buffer plan (all allocations, sized at start);
//! * [`launch`] — the per-decision launch plan (kernels, GEMMs, copies; what runs as a graph);
//! * [`gemm`] — GEMM launches and the shape list behind the cuBLASLt roofline;
//! * [`kernels`] — the NVRTC kernel sources (f32 and bf16 variants).
//!
//! The device runtime is behind the `cuda` feature (cudarc, dynamically loaded). **It has never
//! run on a GPU**: this crate was written where none was available (see the crate README section
//! in the repository README and `tools/gpu-check.sh`).

pub mod buffers;
pub mod dims;
pub mod gemm;
pub mod kernels;
pub mod launch;
pub mod weights;

#[cfg(feature = "cuda")]
pub mod runtime;

pub use buffers::{BufferKind, BufferPlan, DType};
pub use dims::{DimsError, Maxima, ModelDims, Precision};
pub use launch::{DecisionShape, LaunchPlan};
