//! NVRTC sources of the device kernels, one translation unit per precision.
//!
//! The kernel bodies live in `weaver_kernels.cu` and are written against a two-line precision
//! prelude: `act_t` with `ld_act` / `st_act` (f32, or bf16 stored as u16 bits with
//! round-to-nearest-even, so no CUDA header is needed at run time), and `KNAME(x)` which appends
//! the precision suffix (`rms_norm_f32`, `rms_norm_bf16`, …). NVRTC supplies the CUDA built-ins;
//! [`CLANG_CHECK_PRELUDE`] supplies the few of them clang needs to compile the same text to PTX
//! without a CUDA installation (the `kernel_sources_compile_to_ptx` test).

use crate::dims::Precision;

/// The kernel bodies (CUDA C).
pub const KERNELS_CU: &str = include_str!("weaver_kernels.cu");

/// Every kernel of the device path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum KernelId {
    /// Row RMSNorm (f32 in, act out).
    RmsNorm,
    /// QK-norm + 2-D RoPE (patch tokens) for spatial blocks.
    QkNormRopeSpatial,
    /// QK-norm + 1-D RoPE for temporal blocks (+ K/V cache write in the prefix).
    QkNormRopeTemporal,
    /// Attention within a frame.
    SpatialAttention,
    /// Causal attention over frames, prefix K/V from the cache.
    TemporalAttention,
    /// a · SiLU(b).
    SwiGlu,
    /// GELU(tanh) of an f32 pre-activation.
    GeluTanh,
    /// Sinusoidal time token.
    TimeToken,
    /// Stage the prefix frames.
    StagePrefix,
    /// Stage the future frames at the current schedule row.
    StageFuture,
    /// Masked Euler update.
    Euler,
    /// Schedule-row counter := 0.
    StepReset,
    /// Schedule-row counter += 1.
    StepAdvance,
    /// [x_enc | x] for the fusion projection.
    FusionConcat,
    /// Head inputs: patch means, states, actions, task.
    PoolPatches,
    /// Head concat with the broadcast task embedding.
    HeadConcat,
    /// Advantage per candidate.
    Advantage,
    /// Sampler state: history slots from the context, future slots from the noise.
    InitRollout,
}

impl KernelId {
    /// All kernels (the NVRTC module must export each, in both precisions).
    pub const ALL: [KernelId; 18] = [
        Self::RmsNorm,
        Self::QkNormRopeSpatial,
        Self::QkNormRopeTemporal,
        Self::SpatialAttention,
        Self::TemporalAttention,
        Self::SwiGlu,
        Self::GeluTanh,
        Self::TimeToken,
        Self::StagePrefix,
        Self::StageFuture,
        Self::Euler,
        Self::StepReset,
        Self::StepAdvance,
        Self::FusionConcat,
        Self::PoolPatches,
        Self::HeadConcat,
        Self::Advantage,
        Self::InitRollout,
    ];

    /// Base name in the source (before the precision suffix).
    pub fn base_name(self) -> &'static str {
        match self {
            Self::RmsNorm => "rms_norm",
            Self::QkNormRopeSpatial => "qk_norm_rope_spatial",
            Self::QkNormRopeTemporal => "qk_norm_rope_temporal",
            Self::SpatialAttention => "spatial_attention",
            Self::TemporalAttention => "temporal_attention",
            Self::SwiGlu => "swiglu",
            Self::GeluTanh => "gelu_tanh",
            Self::TimeToken => "time_token",
            Self::StagePrefix => "stage_prefix",
            Self::StageFuture => "stage_future",
            Self::Euler => "euler",
            Self::StepReset => "step_reset",
            Self::StepAdvance => "step_advance",
            Self::FusionConcat => "fusion_concat",
            Self::PoolPatches => "pool_patches",
            Self::HeadConcat => "head_concat",
            Self::Advantage => "advantage",
            Self::InitRollout => "init_rollout",
        }
    }

    /// Exported (extern "C") name of its `precision` variant.
    pub fn symbol(self, precision: Precision) -> String {
        format!("{}_{}", self.base_name(), precision.suffix())
    }
}

/// f32 → bf16 bits, round to nearest even, NaN kept a quiet NaN: the host side of the kernels'
/// `f32_to_bf16` (same integer steps), used to upload bf16 weights.
pub fn f32_to_bf16_bits(v: f32) -> u16 {
    let u = v.to_bits();
    if (u & 0x7fff_ffff) > 0x7f80_0000 {
        return ((u >> 16) | 0x40) as u16;
    }
    ((u + 0x7fff + ((u >> 16) & 1)) >> 16) as u16
}

/// bf16 bits → f32 (exact).
pub fn bf16_bits_to_f32(h: u16) -> f32 {
    f32::from_bits((h as u32) << 16)
}

/// bf16 <-> f32 by bit manipulation (round to nearest even, NaN kept quiet): no cuda_bf16.h.
const BF16_HELPERS: &str = r#"
typedef unsigned short bf16_t;
__device__ __forceinline__ float bf16_to_f32(bf16_t h) { return __uint_as_float(((unsigned)h) << 16); }
__device__ __forceinline__ bf16_t f32_to_bf16(float f) {
    const unsigned u = __float_as_uint(f);
    if ((u & 0x7fffffffu) > 0x7f800000u) return (bf16_t)((u >> 16) | 0x40u);
    return (bf16_t)((u + 0x7fffu + ((u >> 16) & 1u)) >> 16);
}
"#;

const F32_PRELUDE: &str = r#"
typedef float act_t;
#define KNAME(x) x##_f32
__device__ __forceinline__ float ld_act(const act_t* p, long i) { return p[i]; }
__device__ __forceinline__ void st_act(act_t* p, long i, float v) { p[i] = v; }
"#;

const BF16_PRELUDE: &str = r#"
typedef bf16_t act_t;
#define KNAME(x) x##_bf16
__device__ __forceinline__ float ld_act(const act_t* p, long i) { return bf16_to_f32(p[i]); }
__device__ __forceinline__ void st_act(act_t* p, long i, float v) { p[i] = f32_to_bf16(v); }
"#;

/// The translation unit NVRTC compiles for `precision`.
pub fn source(precision: Precision) -> String {
    let prelude = match precision {
        Precision::F32 => F32_PRELUDE,
        Precision::Bf16 => BF16_PRELUDE,
    };
    format!("{BF16_HELPERS}{prelude}{KERNELS_CU}")
}

/// NVRTC options. The f32 variants are compiled without FMA contraction so the element-wise
/// products round as the CPU port's do (the fixtures are checked at the CPU tolerances).
pub fn nvrtc_options(precision: Precision, arch: &str) -> Vec<String> {
    let mut o = vec![format!("--gpu-architecture={arch}"), "--std=c++17".into()];
    if precision == Precision::F32 {
        o.push("--fmad=false".into());
    }
    o
}

/// Dynamic shared memory of the spatial attention kernel [bytes]: 16 query rows, 32 key rows
/// (padded to d_h + 1) and 32 value rows, f32.
pub fn spatial_shared_bytes(head_dim: usize) -> u32 {
    ((16 * head_dim + 32 * (head_dim + 1) + 32 * head_dim) * 4) as u32
}

/// What NVRTC provides implicitly, spelled out for `clang -x cuda -nocudainc -nocudalib`
/// (used only to compile the sources to PTX in tests on machines without CUDA; the math
/// functions stay unresolved libdevice externs, which is fine for PTX).
pub const CLANG_CHECK_PRELUDE: &str = r#"
#define __global__ __attribute__((global))
#define __device__ __attribute__((device))
#define __shared__ __attribute__((shared))
#define __forceinline__ __inline__ __attribute__((always_inline))
#include <__clang_cuda_builtin_vars.h>
extern "C" __device__ float __nv_expf(float);
extern "C" __device__ float __nv_sqrtf(float);
extern "C" __device__ float __nv_tanhf(float);
extern "C" __device__ float __nv_sinf(float);
extern "C" __device__ float __nv_cosf(float);
extern "C" __device__ float __nv_fmaxf(float, float);
#define expf __nv_expf
#define sqrtf __nv_sqrtf
#define tanhf __nv_tanhf
#define sinf __nv_sinf
#define cosf __nv_cosf
#define fmaxf __nv_fmaxf
__device__ __forceinline__ float __shfl_xor_sync(unsigned m, float v, int o) { return __nvvm_shfl_sync_bfly_f32(m, v, o, 0x1f); }
__device__ __forceinline__ float __shfl_sync(unsigned m, float v, int l) { return __nvvm_shfl_sync_idx_f32(m, v, l, 0x1f); }
__device__ __forceinline__ float __uint_as_float(unsigned u) { return __nvvm_bitcast_i2f((int)u); }
__device__ __forceinline__ float __int_as_float(int u) { return __nvvm_bitcast_i2f(u); }
__device__ __forceinline__ unsigned __float_as_uint(float f) { return (unsigned)__nvvm_bitcast_f2i(f); }
"#;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bf16_rounds_to_nearest_even_and_keeps_specials() {
        assert_eq!(f32_to_bf16_bits(1.0), 0x3f80);
        // Exactly half an ulp above 1.0: ties to the even mantissa (down).
        assert_eq!(f32_to_bf16_bits(f32::from_bits(0x3f80_8000)), 0x3f80);
        // Half an ulp above 1.0078125 (odd mantissa): ties up to even.
        assert_eq!(f32_to_bf16_bits(f32::from_bits(0x3f81_8000)), 0x3f82);
        // Just above half: up.
        assert_eq!(f32_to_bf16_bits(f32::from_bits(0x3f80_8001)), 0x3f81);
        assert_eq!(f32_to_bf16_bits(-2.0), 0xc000);
        assert_eq!(f32_to_bf16_bits(f32::INFINITY), 0x7f80);
        assert!(bf16_bits_to_f32(f32_to_bf16_bits(f32::NAN)).is_nan());
        // The largest f32 rounds to infinity in bf16, as round-to-nearest requires.
        assert_eq!(f32_to_bf16_bits(f32::MAX), 0x7f80);
        // Relative error ≤ 2⁻⁹ on ordinary values.
        for i in 1..2000 {
            let x = (i as f32 * 0.7315).sin() * 37.0;
            let y = bf16_bits_to_f32(f32_to_bf16_bits(x));
            assert!((x - y).abs() <= x.abs() / 256.0, "{x} {y}");
        }
    }

    #[test]
    fn the_kernel_source_converts_with_the_same_integer_steps() {
        let src = source(Precision::Bf16);
        assert!(src.contains("(u & 0x7fffffffu) > 0x7f800000u"));
        assert!(src.contains("(u + 0x7fffu + ((u >> 16) & 1u)) >> 16"));
    }
}
