//! cuBLASLt matmuls prepared once at start: descriptors, layouts and the chosen algorithm per
//! launch of the plan, so a decision (a graph replay) never creates a descriptor.
//!
//! Row-major D[m × n] = A[m × k] · W[n × k]ᵀ is, column-major, Dᵀ[n × m] = W·Aᵀ: cuBLASLt's
//! "A" is the weight (a k × n column-major matrix with ld k, transposed), its "B" the activation
//! (k × m, ld = lda, not transposed), C = D (n × m, ld = ldd). Batched GEMMs broadcast the weight
//! (stride 0). The bias epilogue adds bias[n] along cuBLASLt's rows, i.e. per output feature.

use std::ffi::c_void;
use std::mem::size_of;

use cudarc::cublaslt::{result as lt, sys as ls};
use cudarc::driver::sys as ds;

use super::device::DeviceBuffers;
use super::CudaError;
use crate::buffers::DType;
use crate::gemm::{Epilogue, Gemm};

fn blas(e: lt::CublasError) -> CudaError {
    CudaError::Blas(format!("{e:?}"))
}

/// The cuBLASLt handle and its workspace (32 MiB, NVIDIA's recommendation for Hopper).
pub(crate) struct LtHandle {
    pub handle: ls::cublasLtHandle_t,
    pub workspace: u64,
    pub workspace_bytes: usize,
}

impl LtHandle {
    pub fn new() -> Result<Self, CudaError> {
        let handle = lt::create_handle().map_err(blas)?;
        let workspace_bytes = 32 << 20;
        // SAFETY: a plain device allocation, freed in Drop.
        let workspace =
            unsafe { cudarc::driver::result::malloc_sync(workspace_bytes) }.map_err(super::drv)?;
        Ok(Self {
            handle,
            workspace,
            workspace_bytes,
        })
    }
}

impl Drop for LtHandle {
    fn drop(&mut self) {
        // SAFETY: created in new, destroyed once.
        unsafe {
            let _ = lt::destroy_handle(self.handle);
            let _ = cudarc::driver::result::free_sync(self.workspace);
        }
    }
}

fn data_type(t: DType) -> ls::cudaDataType {
    match t {
        DType::F32 | DType::U32 => ls::cudaDataType::CUDA_R_32F,
        DType::Bf16 => ls::cudaDataType::CUDA_R_16BF,
    }
}

/// One prepared matmul with resolved pointers.
pub(crate) struct PreparedGemm {
    desc: ls::cublasLtMatmulDesc_t,
    layouts: [ls::cublasLtMatrixLayout_t; 3],
    algo: ls::cublasLtMatmulAlgo_t,
    w: u64,
    a: u64,
    d: u64,
    beta: f32,
}

unsafe fn layout(
    t: DType,
    rows: usize,
    cols: usize,
    ld: usize,
    batch: usize,
    stride: usize,
) -> Result<ls::cublasLtMatrixLayout_t, CudaError> {
    let l = lt::create_matrix_layout(data_type(t), rows as u64, cols as u64, ld as i64)
        .map_err(blas)?;
    if batch > 1 {
        let count = batch as i32;
        let stride = stride as i64;
        lt::set_matrix_layout_attribute(
            l,
            ls::cublasLtMatrixLayoutAttribute_t::CUBLASLT_MATRIX_LAYOUT_BATCH_COUNT,
            &count as *const i32 as *const c_void,
            size_of::<i32>(),
        )
        .map_err(blas)?;
        lt::set_matrix_layout_attribute(
            l,
            ls::cublasLtMatrixLayoutAttribute_t::CUBLASLT_MATRIX_LAYOUT_STRIDED_BATCH_OFFSET,
            &stride as *const i64 as *const c_void,
            size_of::<i64>(),
        )
        .map_err(blas)?;
    }
    Ok(l)
}

impl PreparedGemm {
    /// Descriptors, layouts and the heuristic's best algorithm for `g` on `bufs`.
    pub fn new(lth: &LtHandle, g: &Gemm, bufs: &DeviceBuffers) -> Result<Self, CudaError> {
        let w_name = &g.w;
        let w = bufs.addr(w_name, 0)?;
        let a = bufs.addr(g.a.buf, g.a.off)?;
        let d = bufs.addr(g.d.buf, g.d.off)?;
        let bias = match g.epilogue {
            Epilogue::None => None,
            Epilogue::Bias | Epilogue::BiasAccumulate => {
                let name = w_name.strip_suffix(".weight").unwrap_or(w_name).to_string() + ".bias";
                Some(bufs.addr(&name, 0)?)
            }
        };
        // SAFETY: descriptor calls on objects created here; pointers reference live buffers.
        unsafe {
            let desc = lt::create_matmul_desc(
                ls::cublasComputeType_t::CUBLAS_COMPUTE_32F,
                ls::cudaDataType::CUDA_R_32F,
            )
            .map_err(blas)?;
            let trans: i32 = 1; // CUBLAS_OP_T on the weight
            lt::set_matmul_desc_attribute(
                desc,
                ls::cublasLtMatmulDescAttributes_t::CUBLASLT_MATMUL_DESC_TRANSA,
                &trans as *const i32 as *const c_void,
                size_of::<i32>(),
            )
            .map_err(blas)?;
            if let Some(bias) = bias {
                let epi = ls::cublasLtEpilogue_t::CUBLASLT_EPILOGUE_BIAS;
                lt::set_matmul_desc_attribute(
                    desc,
                    ls::cublasLtMatmulDescAttributes_t::CUBLASLT_MATMUL_DESC_EPILOGUE,
                    &epi as *const ls::cublasLtEpilogue_t as *const c_void,
                    size_of::<ls::cublasLtEpilogue_t>(),
                )
                .map_err(blas)?;
                lt::set_matmul_desc_attribute(
                    desc,
                    ls::cublasLtMatmulDescAttributes_t::CUBLASLT_MATMUL_DESC_BIAS_POINTER,
                    &bias as *const u64 as *const c_void,
                    size_of::<u64>(),
                )
                .map_err(blas)?;
            }
            let lw = layout(g.ab, g.k, g.n, g.k, g.batch, 0)?;
            let la = layout(g.ab, g.k, g.m, g.a.ld, g.batch, g.a.stride)?;
            let ld = layout(g.out, g.n, g.m, g.d.ld, g.batch, g.d.stride)?;
            let pref = lt::create_matmul_pref().map_err(blas)?;
            let ws = lth.workspace_bytes;
            lt::set_matmul_pref_attribute(
                pref,
                ls::cublasLtMatmulPreferenceAttributes_t::CUBLASLT_MATMUL_PREF_MAX_WORKSPACE_BYTES,
                &ws as *const usize as *const c_void,
                size_of::<usize>(),
            )
            .map_err(blas)?;
            let heur = lt::get_matmul_algo_heuristic(lth.handle, desc, lw, la, ld, ld, pref);
            let _ = lt::destroy_matmul_pref(pref);
            let heur = heur.map_err(|e| {
                CudaError::Blas(format!("no algorithm for {:?} ({}): {e:?}", g.shape(), g.w))
            })?;
            Ok(Self {
                desc,
                layouts: [lw, la, ld],
                algo: heur.algo,
                w,
                a,
                d,
                beta: if g.epilogue == Epilogue::BiasAccumulate {
                    1.0
                } else {
                    0.0
                },
            })
        }
    }

    /// Enqueue on `stream` (also inside a graph capture).
    pub fn launch(&self, lth: &LtHandle, stream: ds::CUstream) -> Result<(), CudaError> {
        let alpha = 1.0f32;
        // SAFETY: every object was prepared for these pointers; the workspace is lth's.
        unsafe {
            lt::matmul(
                lth.handle,
                self.desc,
                &alpha as *const f32 as *const c_void,
                &self.beta as *const f32 as *const c_void,
                self.w as *const c_void,
                self.layouts[0],
                self.a as *const c_void,
                self.layouts[1],
                self.d as *const c_void,
                self.layouts[2],
                self.d as *mut c_void,
                self.layouts[2],
                &self.algo,
                lth.workspace as *mut c_void,
                lth.workspace_bytes,
                stream as _,
            )
            .map_err(blas)
        }
    }
}

impl Drop for PreparedGemm {
    fn drop(&mut self) {
        // SAFETY: created in new, destroyed once.
        unsafe {
            let _ = lt::destroy_matmul_desc(self.desc);
            for l in self.layouts {
                let _ = lt::destroy_matrix_layout(l);
            }
        }
    }
}

/// Achieved TFLOP/s of one cuBLASLt matmul of shape (m × k)·(k × n) with A/W in `precision`,
/// f32 output and f32 accumulation, as the plan's GEMMs are issued: the best of repeated timed
/// launches (≥ `min_seconds` in total). A roofline is a peak: the best, not the median.
pub fn gemm_roofline(
    m: usize,
    n: usize,
    k: usize,
    precision: crate::Precision,
    min_seconds: f64,
) -> Result<f64, CudaError> {
    use crate::buffers::{BufferKind, BufferSpec};
    use crate::gemm::Operand;
    let ab = match precision {
        crate::Precision::F32 => DType::F32,
        crate::Precision::Bf16 => DType::Bf16,
    };
    let spec = |name: &str, dtype, elems| BufferSpec {
        name: name.into(),
        kind: BufferKind::Activations,
        dtype,
        elems,
    };
    super::probe()?;
    let ctx = cudarc::driver::CudaContext::new(0).map_err(super::drv)?;
    let stream = ctx.new_stream().map_err(super::drv)?;
    let bufs = DeviceBuffers::allocate_specs(&[
        spec("a", ab, m * k),
        spec("w", ab, n * k),
        spec("d", DType::F32, m * n),
    ])?;
    let fill =
        |len: usize| -> Vec<f32> { (0..len).map(|i| ((i % 13) as f32 - 6.0) * 0.01).collect() };
    bufs.upload_f32("a", &fill(m * k))?;
    bufs.upload_f32("w", &fill(n * k))?;
    let g = Gemm {
        m,
        n,
        k,
        batch: 1,
        a: Operand::rows("a", 0, k),
        w: "w".into(),
        d: Operand::rows("d", 0, n),
        epilogue: Epilogue::None,
        ab,
        out: DType::F32,
    };
    let lth = LtHandle::new()?;
    let prepared = PreparedGemm::new(&lth, &g, &bufs)?;
    let timing = Some(ds::CUevent_flags::CU_EVENT_DEFAULT);
    let (start, end) = (
        ctx.new_event(timing).map_err(super::drv)?,
        ctx.new_event(timing).map_err(super::drv)?,
    );
    prepared.launch(&lth, stream.cu_stream())?;
    stream.synchronize().map_err(super::drv)?;
    let mut best = 0.0f64;
    let mut total = 0.0f64;
    let mut runs = 0;
    while runs < 10 || total < min_seconds {
        start.record(&stream).map_err(super::drv)?;
        prepared.launch(&lth, stream.cu_stream())?;
        end.record(&stream).map_err(super::drv)?;
        end.synchronize().map_err(super::drv)?;
        let s = start.elapsed_ms(&end).map_err(super::drv)? as f64 / 1e3;
        total += s;
        runs += 1;
        best = best.max(g.flops() / s / 1e12);
    }
    Ok(best)
}
