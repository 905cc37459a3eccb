//! GEMMs of the device path and the shape list behind the cuBLASLt roofline.
//!
//! Convention (the reference's Linear): D[m × n] = A[m × k] · W[n × k]ᵀ (+ bias[n]) (+ C[m × n]),
//! A row-major with leading dimension `lda`, W the (out, in) weight, f32 accumulation always.
//! `batch > 1` is a strided batched GEMM (one per frame: the view projections write their P rows
//! straight into each frame's token rows).

use std::collections::BTreeMap;

use crate::buffers::DType;

/// Epilogue fused into the GEMM (cuBLASLt `CUBLASLT_EPILOGUE_BIAS`, β = 1 for the residual add).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Epilogue {
    /// D = A·Wᵀ.
    None,
    /// D = A·Wᵀ + bias.
    Bias,
    /// D = A·Wᵀ + bias + D (residual add in f32).
    BiasAccumulate,
}

/// Where a GEMM operand lives: buffer, offset, leading dimension and batch stride [elements].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Operand {
    /// Buffer name (see [`crate::buffers`]).
    pub buf: &'static str,
    /// Offset of the first element.
    pub off: usize,
    /// Leading dimension (row stride).
    pub ld: usize,
    /// Stride between batch items (0 when `batch == 1`).
    pub stride: usize,
}

impl Operand {
    /// Rows at `off` with row stride `ld`, not batched.
    pub fn rows(buf: &'static str, off: usize, ld: usize) -> Self {
        Self {
            buf,
            off,
            ld,
            stride: 0,
        }
    }
    /// Batched: item i starts at `off + i · stride`.
    pub fn batched(buf: &'static str, off: usize, ld: usize, stride: usize) -> Self {
        Self {
            buf,
            off,
            ld,
            stride,
        }
    }
}

/// One GEMM launch.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Gemm {
    /// Rows of A and D (token rows, frames or scored frames).
    pub m: usize,
    /// Output features (rows of W).
    pub n: usize,
    /// Input features.
    pub k: usize,
    /// Strided-batch count (1 = plain GEMM).
    pub batch: usize,
    /// Input A.
    pub a: Operand,
    /// Weight tensor (reference name).
    pub w: String,
    /// Output D (also C when accumulating).
    pub d: Operand,
    /// Fused epilogue.
    pub epilogue: Epilogue,
    /// A and W element type (the run's precision).
    pub ab: DType,
    /// D element type (always f32: the residual stream and the pre-activations stay f32).
    pub out: DType,
}

impl Gemm {
    /// FLOP of the launch, 2·m·n·k·batch.
    pub fn flops(&self) -> f64 {
        2.0 * (self.m * self.n * self.k * self.batch) as f64
    }
    /// The shape key (m, n, k, batch) the roofline and the algorithm cache use.
    pub fn shape(&self) -> GemmShape {
        GemmShape {
            m: self.m,
            n: self.n,
            k: self.k,
            batch: self.batch,
        }
    }
}

/// A GEMM shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct GemmShape {
    /// Rows.
    pub m: usize,
    /// Output features.
    pub n: usize,
    /// Input features.
    pub k: usize,
    /// Strided-batch count.
    pub batch: usize,
}

/// Distinct shapes of a set of GEMM launches with how often each runs and its share of the FLOP.
#[derive(Debug, Clone, PartialEq)]
pub struct ShapeEntry {
    /// The shape.
    pub shape: GemmShape,
    /// Launches per decision.
    pub launches: usize,
    /// FLOP per decision at this shape.
    pub flops: f64,
}

/// Group `(gemm, times)` pairs by shape, largest FLOP share first (ties: shape order).
pub fn shape_list<'a>(gemms: impl IntoIterator<Item = (&'a Gemm, usize)>) -> Vec<ShapeEntry> {
    let mut by: BTreeMap<GemmShape, (usize, f64)> = BTreeMap::new();
    for (g, times) in gemms {
        let e = by.entry(g.shape()).or_default();
        e.0 += times;
        e.1 += g.flops() * times as f64;
    }
    let mut v: Vec<ShapeEntry> = by
        .into_iter()
        .map(|(shape, (launches, flops))| ShapeEntry {
            shape,
            launches,
            flops,
        })
        .collect();
    v.sort_by(|a, b| b.flops.total_cmp(&a.flops).then(a.shape.cmp(&b.shape)));
    v
}
