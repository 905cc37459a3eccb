//! The device runtime (feature `cuda`): driver, NVRTC and cuBLASLt through cudarc, all loaded at
//! run time, so this builds on machines without CUDA and fails with [`CudaError`] (never a
//! panic) where the driver, the libraries or a GPU are missing.
//!
//! **Never run on a GPU.** This code was written and compiled where no GPU was available; the
//! first run of `tools/gpu-check.sh` on a GPU machine is its first execution.
//!
//! * [`probe`] — is there a usable driver and device, and what is it;
//! * [`CudaPlanner`] — allocates every buffer of the [`crate::BufferPlan`] at start, uploads the
//!   weights and tables, compiles the kernels with NVRTC, prepares every cuBLASLt matmul, captures
//!   the graphs of the [`crate::LaunchPlan`] for every batch size, then runs decisions with no
//!   allocation: one pinned upload, graph replays, one pinned download.

mod device;
mod lt;
mod planner;

pub use lt::gemm_roofline;
pub use planner::{CudaPlanner, DecisionInputs, DecisionScores, PlannerSetup};

use thiserror::Error;

/// Why the device path is unavailable or failed.
#[derive(Debug, Error)]
pub enum CudaError {
    /// `libcuda.so` (the NVIDIA driver) could not be loaded.
    #[error(
        "the NVIDIA driver library (libcuda.so) is not loadable: no GPU driver on this machine"
    )]
    NoDriver,
    /// A CUDA runtime library could not be loaded.
    #[error("the CUDA library {0} is not loadable (install the CUDA 12 runtime libraries)")]
    NoLibrary(&'static str),
    /// The driver loaded but reports no usable device.
    #[error("no CUDA device: {0}")]
    NoDevice(String),
    /// A driver call failed.
    #[error("CUDA driver: {0}")]
    Driver(String),
    /// NVRTC could not compile the kernels.
    #[error("NVRTC: {0}")]
    Nvrtc(String),
    /// A cuBLASLt call failed (or no algorithm for a shape).
    #[error("cuBLASLt: {0}")]
    Blas(String),
    /// The model or maxima do not fit the kernels.
    #[error(transparent)]
    Dims(#[from] crate::DimsError),
    /// A weight is missing or mis-sized.
    #[error("weight {name}: {why}")]
    Weight {
        /// Reference name.
        name: String,
        /// What is wrong.
        why: String,
    },
    /// Not enough device memory for the buffer plan.
    #[error("device memory: the plan needs {need} B, {free} B are free")]
    OutOfMemory {
        /// Bytes the plan allocates.
        need: usize,
        /// Bytes free on the device.
        free: usize,
    },
    /// A decision's inputs do not match the setup.
    #[error("input {what}: expected {expected} values, got {got}")]
    Input {
        /// Which input.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// The cancel flag was raised; the decision was abandoned between steps.
    #[error("cancelled")]
    Cancelled,
}

pub(crate) fn drv(e: cudarc::driver::DriverError) -> CudaError {
    CudaError::Driver(format!("{e:?}"))
}

/// What [`probe`] found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeviceInfo {
    /// Device name.
    pub name: String,
    /// Compute capability (major, minor).
    pub compute_capability: (i32, i32),
    /// Total device memory [bytes].
    pub total_bytes: usize,
}

/// Whether the NVIDIA driver library can be loaded here (no other check).
pub fn driver_present() -> bool {
    // SAFETY: only attempts to dlopen libcuda.
    unsafe { cudarc::driver::sys::is_culib_present() }
}

/// Checks the driver and the libraries are loadable and device 0 exists. Never panics.
pub fn probe() -> Result<DeviceInfo, CudaError> {
    // SAFETY: only attempts to dlopen the libraries.
    unsafe {
        if !cudarc::driver::sys::is_culib_present() {
            return Err(CudaError::NoDriver);
        }
        if !cudarc::nvrtc::sys::is_culib_present() {
            return Err(CudaError::NoLibrary("libnvrtc.so"));
        }
        if !cudarc::cublaslt::sys::is_culib_present() {
            return Err(CudaError::NoLibrary("libcublasLt.so"));
        }
    }
    cudarc::driver::result::init().map_err(|e| CudaError::NoDevice(format!("cuInit: {e:?}")))?;
    let n = cudarc::driver::CudaContext::device_count()
        .map_err(|e| CudaError::NoDevice(format!("{e:?}")))?;
    if n < 1 {
        return Err(CudaError::NoDevice("the driver reports 0 devices".into()));
    }
    let ctx = cudarc::driver::CudaContext::new(0).map_err(drv)?;
    Ok(DeviceInfo {
        name: ctx.name().map_err(drv)?,
        compute_capability: ctx.compute_capability().map_err(drv)?,
        total_bytes: ctx.total_mem().map_err(drv)?,
    })
}
