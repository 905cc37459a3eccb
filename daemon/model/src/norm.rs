//! Element-wise and row-wise ops: RMSNorm, GELU(tanh), SiLU gating, softmax; the loops are
//! dispatched to AVX2 or AVX-512 at run time ([`super::simd`]), bit-identical to the portable path.

use super::simd::{self, multiversion};

/// torch `nn.RMSNorm` epsilon used everywhere in the reference.
pub const RMS_EPS: f32 = 1e-6;

/// 1 / sqrt(mean(x²) + eps), the sum over [`LANES`](super::simd::LANES) accumulators.
#[inline(always)]
fn rms_scale(x: &[f32]) -> f32 {
    1.0 / (simd::sum_sq(x) / x.len() as f32 + RMS_EPS).sqrt()
}

/// y = x / sqrt(mean(x²) + eps) ⊙ w for one row, in place; the building block of the fused
/// per-tile kernels (inlined into their dispatched variants).
#[inline(always)]
pub fn rms_norm_row(x: &mut [f32], w: &[f32]) {
    let inv = rms_scale(x);
    simd::update_lanes(x, w, |v, g| v * inv * g);
}

multiversion! {
    /// RMSNorm of `n_rows` rows of width `w.len()`: out[r] = norm(inp[r]) (row strides given).
    pub fn rms_norm_rows(
        out: &mut [f32],
        out_stride: usize,
        inp: &[f32],
        in_stride: usize,
        n_rows: usize,
        w: &[f32],
    ) {
        let d = w.len();
        for r in 0..n_rows {
            let src = &inp[r * in_stride..r * in_stride + d];
            let dst = &mut out[r * out_stride..r * out_stride + d];
            let inv = rms_scale(src);
            for ((y, x), g) in dst.iter_mut().zip(src).zip(w) {
                *y = *x * inv * g;
            }
        }
    }
}

/// GELU, tanh approximation (torch `approximate='tanh'`).
#[inline]
pub fn gelu_tanh(x: f32) -> f32 {
    const C: f32 = 0.797_884_6; // sqrt(2/pi)
    0.5 * x * (1.0 + (C * (x + 0.044_715 * x * x * x)).tanh())
}

/// e^x for f32, branch-free so loops over it vectorise (libm `expf` does not, and dominated
/// the profile). Cephes `expf` scheme: x = n·ln2 + r, |r| ≤ ln2/2, degree-6 polynomial;
/// relative error ≈ 1 ulp on the clamped range. Inputs below −87.3 return the smallest normal
/// (≈1.2e-38) instead of a subnormal, which keeps later products off the slow subnormal path.
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const C1: f32 = 0.693_359_4;
    const C2: f32 = -2.121_944_4e-4;
    // Round-to-nearest by the 1.5·2²³ trick instead of `floor`: on the baseline x86-64 target
    // `floor` is a libm call that blocks vectorisation; the low mantissa bits of `big` are n.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.336_55, 88.722_83);
    let big = x * LOG2E + ROUND;
    let n = big - ROUND;
    let n_int = (big.to_bits() as i32).wrapping_sub(0x4b40_0000);
    let r = x - n * C1 - n * C2;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_2e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    y * f32::from_bits((n_int.wrapping_add(127) as u32) << 23)
}

/// SiLU(x) = x·σ(x).
#[inline(always)]
pub fn silu(x: f32) -> f32 {
    x / (1.0 + exp_f32(-x))
}

multiversion! {
    /// SwiGLU gate of the reference FFN: out[r][j] = a[j] · SiLU(b[j]) where the row of `inp` is
    /// [a (hidden) | b (hidden)] — the **second** half is the gated one. With `bias` = (b_a, b_b),
    /// the FFN's up-projection bias is added here (a = inp_a + b_a first, as the projection would).
    pub fn swiglu_rows(
        out: &mut [f32],
        inp: &[f32],
        n_rows: usize,
        hidden: usize,
        bias: Option<(&[f32], &[f32])>,
    ) {
        for r in 0..n_rows {
            let g = &inp[r * 2 * hidden..(r + 1) * 2 * hidden];
            let (a, b) = g.split_at(hidden);
            let dst = &mut out[r * hidden..(r + 1) * hidden];
            match bias {
                Some((ba, bb)) => {
                    for ((((y, a), b), ba), bb) in dst.iter_mut().zip(a).zip(b).zip(ba).zip(bb) {
                        *y = (a + ba) * silu(b + bb);
                    }
                }
                None => {
                    for ((y, a), b) in dst.iter_mut().zip(a).zip(b) {
                        *y = a * silu(*b);
                    }
                }
            }
        }
    }
}

/// In-place softmax of one row of `scale`·x (inlined into the dispatched attention kernels).
#[inline(always)]
pub fn scaled_softmax(x: &mut [f32], scale: f32) {
    let max = simd::max(x) * scale;
    for v in x.iter_mut() {
        *v = exp_f32(*v * scale - max);
    }
    let inv = 1.0 / simd::sum(x);
    for v in x.iter_mut() {
        *v *= inv;
    }
}

multiversion! {
    /// Softmax of each of `n_rows` rows of length `n` of `scale`·x, in place.
    pub fn scaled_softmax_rows(x: &mut [f32], n_rows: usize, n: usize, scale: f32) {
        for row in x[..n_rows * n].chunks_exact_mut(n) {
            scaled_softmax(row, scale);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // The chunked scale loop and its tail: each element x·inv·w, for widths with and without
    // a tail (cpu-small's head 48, a 13-wide one).
    #[test]
    fn rms_norm_row_scales_every_element_in_place() {
        for d in [1usize, 8, 13, 48] {
            let x0: Vec<f32> = (0..d).map(|i| (i as f32 * 0.9).cos() * 2.0).collect();
            let w: Vec<f32> = (0..d).map(|i| 0.5 + i as f32 * 0.01).collect();
            let mut x = x0.clone();
            rms_norm_row(&mut x, &w);
            let inv = rms_scale(&x0);
            for i in 0..d {
                assert_eq!(x[i].to_bits(), (x0[i] * inv * w[i]).to_bits(), "{d}/{i}");
            }
        }
    }

    #[test]
    fn fast_exp_agrees_with_libm_to_a_few_ulp() {
        let mut x = -87.0f32;
        while x < 88.0 {
            let (got, want) = (exp_f32(x), x.exp());
            assert!(
                ((got - want) / want).abs() < 4e-7,
                "exp({x}) = {got}, libm {want}"
            );
            x += 0.0137;
        }
        assert_eq!(exp_f32(0.0), 1.0);
        assert!(exp_f32(-1000.0) > 0.0 && exp_f32(-1000.0) < 1.2e-38);
        assert!(exp_f32(1000.0).is_infinite());
    }

    /// The fused bias is the projection's: a = Σ + b_a and b = Σ + b_b rounded first, then
    /// the gate, exactly as adding the bias in its own pass and gating without one.
    #[test]
    fn swiglu_with_the_bias_fused_equals_bias_then_gate() {
        let (rows, hidden) = (3, 37);
        let inp: Vec<f32> = (0..rows * 2 * hidden)
            .map(|i| ((i * 7919 % 1000) as f32 - 500.0) * 0.013)
            .collect();
        let bias: Vec<f32> = (0..2 * hidden)
            .map(|i| ((i * 104_729 % 997) as f32 - 498.0) * 0.0071)
            .collect();
        let (ba, bb) = bias.split_at(hidden);
        let mut biased = inp.clone();
        for row in biased.chunks_exact_mut(2 * hidden) {
            for (y, b) in row.iter_mut().zip(&bias) {
                *y += b;
            }
        }
        let mut want = vec![0.0; rows * hidden];
        swiglu_rows(&mut want, &biased, rows, hidden, None);
        let mut got = vec![0.0; rows * hidden];
        swiglu_rows(&mut got, &inp, rows, hidden, Some((ba, bb)));
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&got), bits(&want));
        // And the bias matters: without it the gate differs.
        let mut unbiased = vec![0.0; rows * hidden];
        swiglu_rows(&mut unbiased, &inp, rows, hidden, None);
        assert_ne!(bits(&unbiased), bits(&want));
    }
}
